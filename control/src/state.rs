//! The plain state types that flow between trajectory, estimator, controller and plant.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// A reference sample: where the end-effector should be, how fast, with what acceleration, and
/// a task-space force to inject on top of the controller's (zero except during a
/// frequency-response measurement with force injection).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Reference {
    /// Desired position qde [m].
    pub position_m: Vector2<f64>,
    /// Desired velocity q̇de [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// Desired acceleration q̈de [m/s²].
    pub acceleration_m_s2: Vector2<f64>,
    /// A task-space force added to the controller's task force before it is distributed to the
    /// actuators [N] (every law: `τ += (Sᵀ)⁺ d`); zero by default.
    pub disturbance_n: Vector2<f64>,
}

impl Reference {
    /// At rest at `position`.
    pub fn hold(position_m: Vector2<f64>) -> Self {
        Self {
            position_m,
            ..Self::default()
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.position_m
            .iter()
            .chain(self.velocity_m_s.iter())
            .chain(self.acceleration_m_s2.iter())
            .chain(self.disturbance_n.iter())
            .all(|v| v.is_finite())
    }
}

/// The end-effector state as measured (estimated from the encoders).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MeasuredState {
    /// Position qe [m].
    pub position_m: Vector2<f64>,
    /// Velocity q̇e [m/s].
    pub velocity_m_s: Vector2<f64>,
}

impl MeasuredState {
    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.position_m
            .iter()
            .chain(self.velocity_m_s.iter())
            .all(|v| v.is_finite())
    }
}
