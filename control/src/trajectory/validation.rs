//! Checking a whole trajectory against the robot before it runs.

use nalgebra::Vector2;

use super::{Trajectory, TrajectoryError};
use crate::kinematics::{KinematicsError, Mechanism, SingularityMargins};

/// What a motion must respect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathLimits {
    /// Largest end-effector speed [m/s].
    pub max_speed_m_s: f64,
    /// Largest end-effector acceleration magnitude [m/s²].
    pub max_acceleration_m_s2: f64,
    /// Singularity margins to keep.
    pub margins: SingularityMargins,
    /// How far the start may be from the current position [m].
    pub start_tolerance_m: f64,
    /// Sampling period of the check [s].
    pub check_period_s: f64,
}

impl PathLimits {
    /// Defaults for a robot with these margins: 2 m/s, 60 m/s², start within 1 mm, checked
    /// every 1 ms.
    pub fn with_margins(margins: SingularityMargins) -> Self {
        Self {
            max_speed_m_s: 2.0,
            max_acceleration_m_s2: 60.0,
            margins,
            start_tolerance_m: 1e-3,
            check_period_s: 1e-3,
        }
    }
}

/// What validation found along an accepted path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathSummary {
    /// Duration [s].
    pub duration_s: f64,
    /// Peak speed [m/s].
    pub peak_speed_m_s: f64,
    /// Peak acceleration magnitude [m/s²].
    pub peak_acceleration_m_s2: f64,
    /// The worst margins met along the path.
    pub worst_margins: SingularityMargins,
    /// Samples checked.
    pub samples: usize,
}

/// Check `trajectory` every `limits.check_period_s` (and at its end); with `current`, also that
/// it starts within `limits.start_tolerance_m` of it. The first failure names time and point.
pub fn validate(
    trajectory: &Trajectory,
    mechanism: &Mechanism,
    limits: &PathLimits,
    current: Option<&Vector2<f64>>,
) -> Result<PathSummary, TrajectoryError> {
    if let Some(current) = current {
        let start = trajectory.start_m();
        let distance_m = (start - current).norm();
        if distance_m.is_nan() || distance_m > limits.start_tolerance_m {
            return Err(TrajectoryError::StartTooFar {
                sx: start.x,
                sy: start.y,
                cx: current.x,
                cy: current.y,
                distance_m,
                tolerance_m: limits.start_tolerance_m,
            });
        }
    }
    let duration = trajectory.duration_s();
    // A hold of unbounded duration is checked at its point only.
    let checked_duration = if duration.is_finite() { duration } else { 0.0 };
    let steps = (checked_duration / limits.check_period_s).ceil() as usize;
    let mut summary = PathSummary {
        duration_s: duration,
        peak_speed_m_s: 0.0,
        peak_acceleration_m_s2: 0.0,
        worst_margins: SingularityMargins {
            min_sin_passive: f64::INFINITY,
            sigma_min_u: f64::INFINITY,
        },
        samples: 0,
    };
    for k in 0..=steps {
        let t_s = (k as f64 * limits.check_period_s).min(checked_duration);
        let r = trajectory.sample(t_s);
        if !r.is_finite() {
            return Err(TrajectoryError::NonFinite { t_s });
        }
        let (x, y) = (r.position_m.x, r.position_m.y);
        let poses = mechanism.poses(&r.position_m).map_err(|e| match e {
            KinematicsError::Unreachable { chain, .. } => {
                TrajectoryError::Unreachable { t_s, x, y, chain }
            }
            _ => TrajectoryError::NonFinite { t_s },
        })?;
        let m = mechanism.margins(&poses);
        if !m.satisfies(&limits.margins) {
            return Err(TrajectoryError::Singularity {
                t_s,
                x,
                y,
                min_sin_passive: m.min_sin_passive,
                sigma_min_u: m.sigma_min_u,
                required_sin_passive: limits.margins.min_sin_passive,
                required_sigma_u: limits.margins.sigma_min_u,
            });
        }
        let speed = r.velocity_m_s.norm();
        if speed > limits.max_speed_m_s * (1.0 + 1e-9) {
            return Err(TrajectoryError::Speed {
                t_s,
                x,
                y,
                speed_m_s: speed,
                limit_m_s: limits.max_speed_m_s,
            });
        }
        let acceleration = r.acceleration_m_s2.norm();
        if acceleration > limits.max_acceleration_m_s2 * (1.0 + 1e-9) {
            return Err(TrajectoryError::Acceleration {
                t_s,
                x,
                y,
                acceleration_m_s2: acceleration,
                limit_m_s2: limits.max_acceleration_m_s2,
            });
        }
        summary.peak_speed_m_s = summary.peak_speed_m_s.max(speed);
        summary.peak_acceleration_m_s2 = summary.peak_acceleration_m_s2.max(acceleration);
        summary.worst_margins.min_sin_passive =
            summary.worst_margins.min_sin_passive.min(m.min_sin_passive);
        summary.worst_margins.sigma_min_u = summary.worst_margins.sigma_min_u.min(m.sigma_min_u);
        summary.samples += 1;
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::RobotDescription;
    use crate::trajectory::{CirclePath, CircleStart, LinePath, MotionLimits};

    fn setup() -> (Mechanism, PathLimits) {
        let d = RobotDescription::default_robot();
        (d.mechanism(), PathLimits::with_margins(d.margins()))
    }

    /// The paper's line validated with the default limits for a robot standing at `current_m`.
    fn validate_paper_line(current_m: Vector2<f64>) -> Result<PathSummary, TrajectoryError> {
        let (m, l) = setup();
        validate(
            &Trajectory::Line(LinePath::paper()),
            &m,
            &l,
            Some(&current_m),
        )
    }

    /// A line at the paper's limits from the workspace centre (0.29, 0.25) to `end_m`.
    fn line_from_centre(end_m: Vector2<f64>) -> Trajectory {
        let centre_m = Vector2::new(0.29, 0.25);
        Trajectory::Line(LinePath::new(centre_m, end_m, &MotionLimits::PAPER).unwrap())
    }

    #[test]
    fn paper_paths_are_valid() {
        let (m, l) = setup();
        let line = validate_paper_line(Vector2::new(0.22, 0.19)).unwrap();
        assert!((line.peak_speed_m_s - 0.5).abs() < 1e-9);
        let circle = validate(&Trajectory::Circle(CirclePath::paper()), &m, &l, None).unwrap();
        assert!(circle.worst_margins.sigma_min_u > 1.0);
    }

    #[test]
    fn unreachable_names_time_and_point() {
        let (m, l) = setup();
        let line = line_from_centre(Vector2::new(0.29, 0.9));
        match validate(&line, &m, &l, None).unwrap_err() {
            TrajectoryError::Unreachable { t_s, y, .. }
            | TrajectoryError::Singularity { t_s, y, .. } => {
                assert!(t_s > 0.0 && y > 0.3, "t {t_s} y {y}");
            }
            e => panic!("{e}"),
        }
    }

    #[test]
    fn singularity_margin_is_enforced() {
        let (m, l) = setup();
        // Towards chain 1's full stretch (distance 0.488 m from A1 = (0, 0.25)).
        let line = line_from_centre(Vector2::new(0.487, 0.25));
        let e = validate(&line, &m, &l, None).unwrap_err();
        assert!(matches!(e, TrajectoryError::Singularity { .. }), "{e}");
        assert!(e.to_string().contains("t = "), "{e}");
    }

    #[test]
    fn speed_and_acceleration_limits_are_enforced() {
        let (m, mut l) = setup();
        l.max_speed_m_s = 0.4;
        let e = validate(&Trajectory::Line(LinePath::paper()), &m, &l, None).unwrap_err();
        assert!(matches!(e, TrajectoryError::Speed { .. }), "{e}");
        let (_, mut l) = setup();
        l.max_acceleration_m_s2 = 4.0;
        let c = CirclePath::paper_with(CircleStart::Step);
        let e = validate(&Trajectory::Circle(c), &m, &l, None).unwrap_err();
        assert!(matches!(e, TrajectoryError::Acceleration { .. }), "{e}");
    }

    #[test]
    fn start_far_from_current_position_is_rejected() {
        let e = validate_paper_line(Vector2::new(0.29, 0.25)).unwrap_err();
        assert!(matches!(e, TrajectoryError::StartTooFar { .. }), "{e}");
    }
}
