//! A circle (whole or partial turns, either direction) at constant speed, entered and left
//! with a jerk-limited ramp, or with the paper's literal step start.
//!
//! With the ramp, the arc length follows an S-curve whose cruise velocity is the circle's speed,
//! so the robot starts and ends at rest. The step start jumps to full speed at t = 0 and stops
//! dead at the end, as the paper's experiment literally describes.

use std::f64::consts::TAU;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::scurve::{MotionLimits, ScurveProfile};
use super::{TrajectoryError, check_point};
use crate::kinematics::{normal, unit};
use crate::state::Reference;

/// Sense of rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Counter-clockwise (the default).
    #[default]
    Ccw,
    /// Clockwise.
    Cw,
}

/// How the speed is reached.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CircleStart {
    /// Jerk-limited ramp in and out within these acceleration and jerk limits.
    Ramp {
        /// Tangential acceleration limit [m/s²].
        max_acceleration: f64,
        /// Tangential jerk limit [m/s³].
        max_jerk: f64,
    },
    /// Full speed from t = 0 to the end (the paper's literal experiment).
    Step,
}

impl CircleStart {
    /// The paper's ramp: the line's limits, 10 m/s² and 400 m/s³.
    pub const PAPER_RAMP: Self = Self::Ramp {
        max_acceleration: MotionLimits::PAPER.max_acceleration,
        max_jerk: MotionLimits::PAPER.max_jerk,
    };
}

// Both variants live inline: a trajectory is built once and sampled in place, never moved per cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Timing {
    Ramp(ScurveProfile),
    Step { speed_m_s: f64, duration_s: f64 },
}

/// A circular path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CirclePath {
    center_m: Vector2<f64>,
    radius_m: f64,
    start_angle_rad: f64,
    sign: f64,
    arc_length_m: f64,
    timing: Timing,
}

impl CirclePath {
    /// A circle around `center` through `start`, at `speed_m_s`, for `turns` (> 0, fractional
    /// allowed) revolutions.
    pub fn new(
        center_m: Vector2<f64>,
        start_m: Vector2<f64>,
        speed_m_s: f64,
        turns: f64,
        direction: Direction,
        start: CircleStart,
    ) -> Result<Self, TrajectoryError> {
        check_point("center", &center_m)?;
        check_point("start", &start_m)?;
        let radius_m = (start_m - center_m).norm();
        if radius_m < 1e-6 {
            return Err(TrajectoryError::invalid(
                "start",
                "must differ from the centre (zero radius)",
            ));
        }
        if !speed_m_s.is_finite() || speed_m_s <= 0.0 {
            return Err(TrajectoryError::invalid(
                "speed",
                format!("must be finite and positive, got {speed_m_s}"),
            ));
        }
        if !turns.is_finite() || turns <= 0.0 || turns > 1000.0 {
            return Err(TrajectoryError::invalid(
                "turns",
                format!("must be in (0, 1000], got {turns}"),
            ));
        }
        let arc_length_m = TAU * radius_m * turns;
        let timing = match start {
            CircleStart::Ramp {
                max_acceleration,
                max_jerk,
            } => Timing::Ramp(ScurveProfile::new(
                arc_length_m,
                &MotionLimits {
                    max_velocity: speed_m_s,
                    max_acceleration,
                    max_jerk,
                },
            )?),
            CircleStart::Step => Timing::Step {
                speed_m_s,
                duration_s: arc_length_m / speed_m_s,
            },
        };
        let d = start_m - center_m;
        Ok(Self {
            center_m,
            radius_m,
            start_angle_rad: d.y.atan2(d.x),
            sign: if direction == Direction::Ccw {
                1.0
            } else {
                -1.0
            },
            arc_length_m,
            timing,
        })
    }

    /// The paper's circle: centre (0.29, 0.25), start (0.29, 0.31), 0.5 m/s, one turn,
    /// counter-clockwise, ramped with the line's limits (10 m/s², 400 m/s³).
    pub fn paper() -> Self {
        Self::paper_with(CircleStart::PAPER_RAMP)
    }

    /// The paper's circle with a chosen start.
    pub fn paper_with(start: CircleStart) -> Self {
        Self::paper_turns(1.0, Direction::Ccw, start)
    }

    /// The paper's circle (centre (0.29, 0.25), start (0.29, 0.31), 0.5 m/s) for `turns`
    /// (> 0) revolutions in `direction`, with a chosen start.
    pub fn paper_turns(turns: f64, direction: Direction, start: CircleStart) -> Self {
        Self::new(
            Vector2::new(0.29, 0.25),
            Vector2::new(0.29, 0.31),
            0.5,
            turns,
            direction,
            start,
        )
        .expect("valid")
    }

    /// Centre [m].
    pub fn center_m(&self) -> Vector2<f64> {
        self.center_m
    }
    /// Radius [m].
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }
    /// Duration [s].
    pub fn duration_s(&self) -> f64 {
        match self.timing {
            Timing::Ramp(p) => p.duration_s(),
            Timing::Step { duration_s, .. } => duration_s,
        }
    }

    fn point(&self, arc_m: f64) -> (Vector2<f64>, Vector2<f64>) {
        let u = unit(self.start_angle_rad + self.sign * arc_m / self.radius_m);
        (u, normal(&u) * self.sign)
    }

    /// The reference at `t_s`.
    pub fn sample(&self, t_s: f64) -> Reference {
        let (s, s_dot, s_ddot) = match self.timing {
            Timing::Ramp(p) => {
                let st = p.sample(t_s);
                (st.position, st.velocity, st.acceleration)
            }
            Timing::Step {
                speed_m_s,
                duration_s,
            } => {
                if t_s < 0.0 {
                    (0.0, 0.0, 0.0)
                } else if t_s >= duration_s {
                    (self.arc_length_m, 0.0, 0.0)
                } else {
                    (speed_m_s * t_s, speed_m_s, 0.0)
                }
            }
        };
        let (radial, tangent) = self.point(s);
        Reference {
            position_m: self.center_m + self.radius_m * radial,
            velocity_m_s: tangent * s_dot,
            acceleration_m_s2: tangent * s_ddot - radial * (s_dot * s_dot / self.radius_m),
            disturbance_n: Vector2::zeros(),
        }
    }
}
