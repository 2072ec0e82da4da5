//! Estimating the end-effector state from the encoders.
//!
//! Position: forward kinematics of the three active angles ([`Mechanism::forward`]), with its
//! consistency residual. Velocity: least squares over the three joint rates,
//! q̇e = (SᵀS)⁻¹Sᵀq̇a, where the joint rates are the drive's own when it reports them, or
//! backward differences of the (unwrapped) encoder angles, optionally low-pass filtered.

use nalgebra::{Matrix2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::{KinematicsError, Mechanism, SingularityMargins, wrap_to_pi};
use crate::plant::EncoderReading;

/// Where joint rates come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum VelocitySource {
    /// The drive's rates when reported, else differences.
    Auto,
    /// Always differences of the angles, even when the drive reports rates.
    Differences,
}

/// Estimator settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimatorConfig {
    /// Joint-rate source.
    pub velocity: VelocitySource,
    /// Cut-off of a first-order low-pass on differenced rates [Hz]; `None`: unfiltered.
    pub cutoff_hz: Option<f64>,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            velocity: VelocitySource::Auto,
            cutoff_hz: None,
        }
    }
}

/// The estimate of one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Estimate {
    /// Position [m].
    pub position_m: Vector2<f64>,
    /// Velocity [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// Forward-kinematics consistency residual [m].
    pub residual_m: f64,
    /// Joint rates used [rad/s].
    pub joint_rates_rad_s: Vector3<f64>,
    /// Singularity margins at the estimated position (from the poses the velocity needs anyway).
    pub margins: SingularityMargins,
}

/// Encoders → position and velocity, one reading per control period.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Estimator {
    mechanism: Mechanism,
    config: EstimatorConfig,
    period_s: f64,
    previous_angles: Option<Vector3<f64>>,
    previous_time_s: f64,
    filtered_rates: Vector3<f64>,
    last_position: Option<Vector2<f64>>,
}

impl Estimator {
    /// An estimator for readings every `period_s` (differences use the readings' own time
    /// stamps when they advance, so a late reading after missed deadlines is not mistaken for
    /// a fast motion).
    pub fn new(mechanism: Mechanism, period_s: f64, config: EstimatorConfig) -> Self {
        Self {
            mechanism,
            config,
            period_s,
            previous_angles: None,
            previous_time_s: 0.0,
            filtered_rates: Vector3::zeros(),
            last_position: None,
        }
    }

    /// Forget the history (e.g. after the drive was re-enabled).
    pub fn reset(&mut self) {
        self.previous_angles = None;
        self.filtered_rates = Vector3::zeros();
        self.last_position = None;
    }

    /// Process one reading.
    pub fn update(
        &mut self,
        reading: &EncoderReading,
        out: &mut Estimate,
    ) -> Result<(), KinematicsError> {
        let fk = self
            .mechanism
            .forward(&reading.angles_rad, self.last_position.as_ref())?;
        let position = fk.position_m;
        let elapsed = reading.time_s - self.previous_time_s;
        let dt = if self.previous_angles.is_some() && elapsed > 0.0 && elapsed.is_finite() {
            elapsed
        } else {
            self.period_s
        };
        let rates = match (reading.rates_rad_s, self.config.velocity) {
            (Some(rates), VelocitySource::Auto) => rates,
            _ => {
                let differenced = match self.previous_angles {
                    // The difference of absolute angles, wrapped: encoders wrap at ±π.
                    Some(prev) => (reading.angles_rad - prev).map(wrap_to_pi) / dt,
                    None => Vector3::zeros(),
                };
                match self.config.cutoff_hz {
                    Some(fc) if fc > 0.0 => {
                        let alpha = 1.0 - (-std::f64::consts::TAU * fc * dt).exp();
                        self.filtered_rates += alpha * (differenced - self.filtered_rates);
                        self.filtered_rates
                    }
                    _ => differenced,
                }
            }
        };
        self.previous_angles = Some(reading.angles_rad);
        self.previous_time_s = reading.time_s;
        let poses = self.mechanism.poses(&position)?;
        let s = self.mechanism.velocity_map(&poses)?;
        let sts: Matrix2<f64> = s.transpose() * s;
        let velocity = sts.try_inverse().ok_or(KinematicsError::Singular {
            chain: 0,
            sin_passive: 0.0,
        })? * (s.transpose() * rates);
        if !velocity.iter().all(|v| v.is_finite()) {
            return Err(KinematicsError::NonFinite);
        }
        self.last_position = Some(position);
        *out = Estimate {
            position_m: position,
            velocity_m_s: velocity,
            residual_m: fk.residual_m,
            joint_rates_rad_s: rates,
            margins: self.mechanism.margins(&poses),
        };
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Plant, PlantConfig};
    use crate::robot::RobotDescription;

    /// A frictionless plant stepped every `period_s`, at the centre (0.29, 0.25) moving at
    /// `velocity`.
    fn coasting_plant(robot: &RobotDescription, period_s: f64, velocity: Vector2<f64>) -> Plant {
        let frictionless = PlantConfig::preset("frictionless").unwrap();
        let mut plant =
            Plant::new(robot, &frictionless, period_s, Vector2::new(0.29, 0.25)).unwrap();
        plant.set_velocity(velocity);
        plant
    }

    #[test]
    fn exact_encoders_give_the_true_state() {
        let robot = RobotDescription::default_robot();
        let mut plant = coasting_plant(&robot, 0.002, Vector2::new(0.2, -0.1));
        let mut est = Estimator::new(robot.mechanism(), 0.002, EstimatorConfig::default());
        let mut out = Estimate::default();
        est.update(&plant.read().unwrap(), &mut out).unwrap();
        assert!((out.position_m - plant.position_m()).norm() < 1e-12);
        assert!((out.velocity_m_s - plant.velocity_m_s()).norm() < 1e-12);
    }

    /// A frictionless plant at 1 ms coasting at `velocity`, and an estimator on raw differences.
    fn differencing(velocity: Vector2<f64>) -> (Plant, Estimator) {
        let robot = RobotDescription::default_robot();
        let plant = coasting_plant(&robot, 0.001, velocity);
        let cfg = EstimatorConfig {
            velocity: VelocitySource::Differences,
            cutoff_hz: None,
        };
        (plant, Estimator::new(robot.mechanism(), 0.001, cfg))
    }

    /// Regression: after missed deadlines a reading arrives several periods late; differencing
    /// over the nominal period made the robot look several times faster than it was (and
    /// tripped the joint-speed limit).
    #[test]
    fn a_late_reading_is_differenced_over_its_real_interval() {
        let (mut plant, mut est) = differencing(Vector2::new(0.1, 0.0));
        let mut out = Estimate::default();
        est.update(&plant.read().unwrap(), &mut out).unwrap();
        plant.step_for(&Vector3::zeros(), 0.006).unwrap();
        est.update(&plant.read().unwrap(), &mut out).unwrap();
        assert!(
            (out.velocity_m_s.norm() - 0.1).abs() < 0.01,
            "{}",
            out.velocity_m_s
        );
    }

    #[test]
    fn differences_track_velocity_with_half_a_period_of_lag() {
        let (mut plant, mut est) = differencing(Vector2::new(0.1, 0.05));
        let mut out = Estimate::default();
        for _ in 0..20 {
            est.update(&plant.read().unwrap(), &mut out).unwrap();
            plant.step(&Vector3::zeros()).unwrap();
        }
        assert!(
            (out.velocity_m_s - plant.velocity_m_s()).norm() < 2e-3,
            "{} vs {}",
            out.velocity_m_s,
            plant.velocity_m_s()
        );
    }
}
