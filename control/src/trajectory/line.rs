//! A straight line traversed with an S-curve velocity profile, rest to rest.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::scurve::{MotionLimits, ScurveProfile};
use super::{TrajectoryError, check_point};
use crate::state::Reference;

/// A straight move from `from` to `to`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinePath {
    from_m: Vector2<f64>,
    to_m: Vector2<f64>,
    direction: Vector2<f64>,
    profile: ScurveProfile,
}

impl LinePath {
    /// A line within `limits` (along the path). A zero-length line is a valid empty move.
    pub fn new(
        from_m: Vector2<f64>,
        to_m: Vector2<f64>,
        limits: &MotionLimits,
    ) -> Result<Self, TrajectoryError> {
        check_point("from", &from_m)?;
        check_point("to", &to_m)?;
        let delta = to_m - from_m;
        let length = delta.norm();
        let direction = if length > 0.0 {
            delta / length
        } else {
            Vector2::x()
        };
        Ok(Self {
            from_m,
            to_m,
            direction,
            profile: ScurveProfile::new(length, limits)?,
        })
    }

    /// The paper's line: (0.22, 0.19) → (0.35, 0.29), 0.5 m/s, 10 m/s², 400 m/s³.
    pub fn paper() -> Self {
        Self::new(
            Vector2::new(0.22, 0.19),
            Vector2::new(0.35, 0.29),
            &MotionLimits::PAPER,
        )
        .expect("valid")
    }

    /// Start point [m].
    pub fn from_m(&self) -> Vector2<f64> {
        self.from_m
    }
    /// End point [m].
    pub fn to_m(&self) -> Vector2<f64> {
        self.to_m
    }
    /// Duration [s].
    pub fn duration_s(&self) -> f64 {
        self.profile.duration_s()
    }
    /// The profile along the line.
    pub fn profile(&self) -> &ScurveProfile {
        &self.profile
    }

    /// The reference at `t_s` (clamped to the motion).
    pub fn sample(&self, t_s: f64) -> Reference {
        if t_s >= self.profile.duration_s() {
            return Reference::hold(self.to_m);
        }
        let s = self.profile.sample(t_s);
        Reference {
            position_m: self.from_m + self.direction * s.position,
            velocity_m_s: self.direction * s.velocity,
            acceleration_m_s2: self.direction * s.acceleration,
            disturbance_n: Vector2::zeros(),
        }
    }
}
