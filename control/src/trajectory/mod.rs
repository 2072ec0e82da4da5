//! Reference trajectories sampled by time: position, velocity and acceleration.
//!
//! [`Trajectory`] is one of a line ([`LinePath`]), a circle ([`CirclePath`]), a waypoint path
//! ([`WaypointPath`]), a rest-to-rest Fourier series ([`FourierPath`], the excitation for
//! dynamic identification), a hold, or a frequency-response excitation around a hold
//! ([`InjectionPath`]), or a timed motion program ([`ProgramPath`]). Construction checks the parameters; [`validate`] then
//! checks the whole motion against the robot (reachability, singularity margins, speed and
//! acceleration limits, the start near the current position) before anything moves. Sampling is
//! allocation-free.

mod circle;
mod fourier;
mod injection;
mod line;
mod program;
mod scurve;
mod validation;
mod waypoints;

pub use circle::{CirclePath, CircleStart, Direction};
pub use fourier::{FourierParameters, FourierPath, MAX_HARMONICS, MAX_PERIODS};
pub use injection::InjectionPath;
pub use line::LinePath;
pub use program::{
    GridTiming, MoveTiming, PathPoint, PathState, Piece, PlacedPiece, ProgramMove, ProgramPath,
    Span,
};
pub use scurve::{MotionLimits, ProfileState, ScurveProfile};
pub use validation::{PathLimits, PathSummary, validate};
pub use waypoints::{MAX_WAYPOINTS, WaypointPath};

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::state::Reference;

/// Why a trajectory was rejected. Failures along the path name the time and the point.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    /// A parameter is out of range.
    #[error("`{field}` {reason}")]
    Invalid {
        /// The parameter, e.g. `vmax` or `points[3]`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The path leaves the workspace.
    #[error("at t = {t_s:.4} s the point ({x:.4}, {y:.4}) m is out of reach of chain {chain}", chain = chain + 1)]
    Unreachable {
        /// Time along the trajectory [s].
        t_s: f64,
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// Chain index, 0-based.
        chain: usize,
    },
    /// The path comes too close to a singularity.
    #[error(
        "at t = {t_s:.4} s the point ({x:.4}, {y:.4}) m is too close to a singularity: min |sin θb| = {min_sin_passive:.3} (required {required_sin_passive:.3}), σmin(U) = {sigma_min_u:.3} (required {required_sigma_u:.3})"
    )]
    Singularity {
        /// Time [s].
        t_s: f64,
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// min |sin θb| there.
        min_sin_passive: f64,
        /// σmin(U) there.
        sigma_min_u: f64,
        /// The required serial margin.
        required_sin_passive: f64,
        /// The required parallel margin.
        required_sigma_u: f64,
    },
    /// Speed above the limit.
    #[error(
        "at t = {t_s:.4} s at ({x:.4}, {y:.4}) m the speed {speed_m_s:.4} m/s exceeds the limit {limit_m_s:.4} m/s"
    )]
    Speed {
        /// Time [s].
        t_s: f64,
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// |v| [m/s].
        speed_m_s: f64,
        /// The limit [m/s].
        limit_m_s: f64,
    },
    /// Acceleration above the limit.
    #[error(
        "at t = {t_s:.4} s at ({x:.4}, {y:.4}) m the acceleration {acceleration_m_s2:.3} m/s² exceeds the limit {limit_m_s2:.3} m/s²"
    )]
    Acceleration {
        /// Time [s].
        t_s: f64,
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// |a| [m/s²].
        acceleration_m_s2: f64,
        /// The limit [m/s²].
        limit_m_s2: f64,
    },
    /// The path starts away from where the robot is.
    #[error(
        "the path starts at ({sx:.4}, {sy:.4}) m, {distance_m:.4} m from the current position ({cx:.4}, {cy:.4}) m (tolerance {tolerance_m:.4} m)"
    )]
    StartTooFar {
        /// Start [m].
        sx: f64,
        /// Start [m].
        sy: f64,
        /// Current position [m].
        cx: f64,
        /// Current position [m].
        cy: f64,
        /// Distance [m].
        distance_m: f64,
        /// Allowed distance [m].
        tolerance_m: f64,
    },
    /// A sample is NaN or infinite.
    #[error("at t = {t_s:.4} s the reference is not finite")]
    NonFinite {
        /// Time [s].
        t_s: f64,
    },
}

impl TrajectoryError {
    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Prefix the field of an `Invalid` error (e.g. with the waypoint it came from).
    pub(crate) fn in_field(self, prefix: &str) -> Self {
        match self {
            Self::Invalid { field, reason } => Self::Invalid {
                field: format!("{prefix}.{field}"),
                reason,
            },
            other => other,
        }
    }
}

pub(crate) fn check_point(field: &str, p: &Vector2<f64>) -> Result<(), TrajectoryError> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(TrajectoryError::invalid(field, "must be finite"))
    }
}

/// A reference trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Trajectory {
    /// Hold a point for a duration (possibly infinite).
    Hold {
        /// The point [m].
        position_m: Vector2<f64>,
        /// How long [s].
        duration_s: f64,
    },
    /// A straight S-curve move.
    Line(LinePath),
    /// A circle.
    Circle(CirclePath),
    /// Straight segments through waypoints.
    Waypoints(WaypointPath),
    /// A rest-to-rest Fourier series around a centre (identification excitation).
    Fourier(FourierPath),
    /// A frequency-response excitation on one axis around a hold point.
    Injection(InjectionPath),
    /// A motion program (G-code or waypoints), timed (see [`crate::program`]).
    Program(ProgramPath),
}

impl Trajectory {
    /// The reference at `t_s` [s] since the start; before 0 the start, after the end the end, at
    /// rest.
    pub fn sample(&self, t_s: f64) -> Reference {
        match self {
            Self::Hold { position_m, .. } => Reference::hold(*position_m),
            Self::Line(l) => l.sample(t_s),
            Self::Circle(c) => c.sample(t_s),
            Self::Waypoints(w) => w.sample(t_s),
            Self::Fourier(f) => f.sample(t_s),
            Self::Injection(i) => i.sample(t_s),
            Self::Program(p) => p.sample(t_s),
        }
    }

    /// Duration [s].
    pub fn duration_s(&self) -> f64 {
        match self {
            Self::Hold { duration_s, .. } => *duration_s,
            Self::Line(l) => l.duration_s(),
            Self::Circle(c) => c.duration_s(),
            Self::Waypoints(w) => w.duration_s(),
            Self::Fourier(f) => f.duration_s(),
            Self::Injection(i) => i.duration_s(),
            Self::Program(p) => p.duration_s(),
        }
    }

    /// Where it starts [m].
    pub fn start_m(&self) -> Vector2<f64> {
        self.sample(0.0).position_m
    }

    /// Where it ends [m].
    pub fn end_m(&self) -> Vector2<f64> {
        match self {
            Self::Hold { position_m, .. } => *position_m,
            Self::Injection(i) => i.hold_m,
            _ => self.sample(self.duration_s()).position_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_circle_ramps_in_about_75_ms_and_keeps_its_speed() {
        let c = CirclePath::paper();
        // Ramp-in time with 0.5 m/s, 10 m/s², 400 m/s³: 0.075 s.
        let v = |t: f64| c.sample(t).velocity_m_s.norm();
        assert!(v(0.0) == 0.0);
        assert!(v(0.074) < 0.5 && (v(0.076) - 0.5).abs() < 1e-12);
        let one_turn = std::f64::consts::TAU * 0.06 / 0.5;
        assert!(
            (c.duration_s() - (one_turn + 0.075)).abs() < 1e-9,
            "{}",
            c.duration_s()
        );
        // Constant speed: centripetal acceleration v²/r, on the radius.
        let r = c.sample(0.4);
        assert!((r.acceleration_m_s2.norm() - 0.25 / 0.06).abs() < 1e-9);
        assert!(((r.position_m - c.center_m()).norm() - 0.06).abs() < 1e-12);
        assert!((c.sample(c.duration_s()).position_m - Vector2::new(0.29, 0.31)).norm() < 1e-12);
    }

    #[test]
    fn ccw_goes_left_first_from_the_top_and_cw_right() {
        let ccw = CirclePath::paper();
        assert!(ccw.sample(0.1).position_m.x < 0.29);
        let cw = CirclePath::paper_turns(0.25, Direction::Cw, CircleStart::Step);
        assert!(cw.sample(0.01).position_m.x > 0.29);
        // A quarter turn clockwise from the top ends on the right.
        assert!((cw.sample(cw.duration_s()).position_m - Vector2::new(0.35, 0.25)).norm() < 1e-12);
    }

    #[test]
    fn step_start_is_at_full_speed_immediately() {
        let c = CirclePath::paper_with(CircleStart::Step);
        assert!((c.sample(0.0).velocity_m_s.norm() - 0.5).abs() < 1e-12);
        assert!((c.duration_s() - std::f64::consts::TAU * 0.06 / 0.5).abs() < 1e-12);
    }

    #[test]
    fn circle_velocity_and_acceleration_are_derivatives_of_position() {
        let c = CirclePath::new(
            Vector2::new(0.3, 0.25),
            Vector2::new(0.34, 0.25),
            0.4,
            1.5,
            Direction::Cw,
            CircleStart::Ramp {
                max_acceleration: 5.0,
                max_jerk: 200.0,
            },
        )
        .unwrap();
        let h = 1e-6;
        for k in 1..100 {
            let t = c.duration_s() * k as f64 / 100.0;
            let (a, b, m) = (c.sample(t - h), c.sample(t + h), c.sample(t));
            assert!(((b.position_m - a.position_m) / (2.0 * h) - m.velocity_m_s).norm() < 1e-6);
            assert!(
                ((b.velocity_m_s - a.velocity_m_s) / (2.0 * h) - m.acceleration_m_s2).norm() < 1e-4
            );
        }
    }

    #[test]
    fn waypoints_stop_at_each_point() {
        let pts = [
            Vector2::new(0.25, 0.22),
            Vector2::new(0.32, 0.22),
            Vector2::new(0.32, 0.29),
        ];
        let w = WaypointPath::new(&pts, &MotionLimits::PAPER).unwrap();
        let t1 = w.segments()[1].0;
        let at = w.sample(t1);
        assert!((at.position_m - pts[1]).norm() < 1e-12 && at.velocity_m_s.norm() < 1e-12);
        assert!((w.sample(w.duration_s()).position_m - pts[2]).norm() < 1e-12);
        assert!(w.sample(t1 + 0.05).position_m.y > 0.22);
    }

    #[test]
    fn waypoint_errors_name_the_point() {
        let pts = [Vector2::new(0.25, 0.22), Vector2::new(0.25, 0.22)];
        let e = WaypointPath::new(&pts, &MotionLimits::PAPER).unwrap_err();
        assert!(e.to_string().contains("points[1]"), "{e}");
    }
}
