//! Controllers behind one per-cycle interface:
//! [`Controller::update`]`(&ControlInput, &mut ControlOutput) -> Status`.
//!
//! | kind | law | model evaluated at |
//! | --- | --- | --- |
//! | PD, NPD | per-actuator (N)PD on joint errors; no model | — |
//! | APD | (Sᵀ)⁺(Me q̈d + Ce q̇d + Sᵀfa) + PD force | the desired state |
//! | CT (eq. 21) | (Sᵀ)⁺(Me q̈d + Ce q̇e + Me(Klp e + Kld ė)) + fa | the measured state |
//! | NCT (eq. 9) | (Sᵀ)⁺(Me q̈d + Ce q̇e + Sᵀfa + Me(Kp(e) e + Kd(ė) ė)) | the measured state |
//!
//! CT is NCT with unit exponents (then Kp(e) = Klp exactly), so both run the same code; only the
//! friction placement differs by default, as in the paper.
//!
//! Every law adds the reference's injected task-space force d ([`Reference::disturbance_n`],
//! zero unless a frequency-response measurement injects a force) to its task force before the
//! distribution: τa += (Sᵀ)⁺d with S at the measured state, the same minimum-norm distribution
//! the task-space laws use (for the joint-space PD and NPD too, which otherwise use no model), so
//! that Sᵀτa gains exactly d on the robot as it stands ([`TorqueParts::disturbance_nm`]). All of it is fixed-size: an update
//! allocates nothing, takes no lock and never returns a non-finite torque (it returns zero torque
//! and [`Status::Fault`] instead).

mod distribution;
mod gains;
mod joint_space;
mod task_space;

pub use distribution::{null_space_preload, saturate};
pub use gains::{ApdGains, ControllerGains, ControllerKind, CtGains, JointPdGains, LINEAR_BOUNDS};

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::dynamics::Evaluation;
use crate::kinematics::KinematicsError;
use crate::npd::{GainError, NpdAxis};
use crate::robot::RobotModel;
use crate::state::{MeasuredState, Reference};

/// Where the friction compensation goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FrictionPlacement {
    /// Inside the task-space force, through the pseudo-inverse: (Sᵀ)⁺Sᵀfa (NCT, eq. 9).
    PseudoInverse,
    /// Added to the actuator torques directly: + fa (CT, eq. 21).
    Direct,
    /// No friction compensation.
    Off,
}

/// A controller's whole configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControllerConfig {
    /// Gains, which also select the law.
    pub gains: ControllerGains,
    /// Friction placement; `None` takes the law's default (NCT and APD: pseudo-inverse, CT:
    /// direct, PD and NPD: off).
    pub friction: Option<FrictionPlacement>,
    /// Null-space preload τ0 per actuator [N·m]; only its internal-force part is applied.
    pub preload_nm: [f64; 3],
}

impl ControllerConfig {
    /// Configuration with these gains and the law's default friction placement, no preload.
    pub fn new(gains: ControllerGains) -> Self {
        Self {
            gains,
            friction: None,
            preload_nm: [0.0; 3],
        }
    }

    /// The friction placement in effect.
    pub fn friction_placement(&self) -> FrictionPlacement {
        self.friction.unwrap_or(match self.gains.kind() {
            ControllerKind::Nct | ControllerKind::Apd => FrictionPlacement::PseudoInverse,
            ControllerKind::Ct => FrictionPlacement::Direct,
            ControllerKind::Pd | ControllerKind::Npd => FrictionPlacement::Off,
        })
    }

    /// Validate gains and preload.
    pub fn validate(&self) -> Result<(), GainError> {
        self.gains.validate()?;
        for (i, p) in self.preload_nm.iter().enumerate() {
            if !p.is_finite() {
                return Err(GainError {
                    field: format!("preload_nm[{i}]"),
                    reason: format!("must be finite, got {p}"),
                });
            }
        }
        Ok(())
    }
}

/// One cycle's input.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ControlInput {
    /// The reference sample for this cycle.
    pub reference: Reference,
    /// The measured (estimated) state.
    pub measured: MeasuredState,
}

/// The torque split into the paper's three parts (plus the preload), as actuator torques [N·m].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TorqueParts {
    /// Dynamics compensation (Sᵀ)⁺(Me q̈d + Ce q̇).
    pub dynamics_nm: Vector3<f64>,
    /// Friction compensation.
    pub friction_nm: Vector3<f64>,
    /// Error elimination (the feedback).
    pub feedback_nm: Vector3<f64>,
    /// Null-space preload.
    pub preload_nm: Vector3<f64>,
    /// The injected task-space force (Sᵀ)⁺d ([`Reference::disturbance_n`]).
    pub disturbance_nm: Vector3<f64>,
}

/// One cycle's output, owned by the caller and overwritten by each update.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ControlOutput {
    /// Actuator torques to apply, after saturation [N·m].
    pub torque_nm: Vector3<f64>,
    /// Task-space error e = qd − q [m].
    pub error_m: Vector2<f64>,
    /// Task-space error rate ė [m/s].
    pub error_rate_m_s: Vector2<f64>,
    /// The controller's Lyapunov function: Theorem 1's V [m²/s²] for CT and NCT; for PD, NPD
    /// and APD the error energy ½ėᵀMeė + spring potential [J].
    pub lyapunov: f64,
    /// The torque's parts, before saturation.
    pub parts: TorqueParts,
    /// Which actuators were clamped.
    pub saturated: [bool; 3],
}

/// Why an update produced no torque.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub enum ControlFault {
    /// The input holds NaN or infinity.
    #[error("non-finite controller input")]
    NonFiniteInput,
    /// The computed torque was NaN or infinite.
    #[error("non-finite torque")]
    NonFiniteTorque,
    /// The model could not be evaluated at the measured or desired state.
    #[error("{0}")]
    Kinematics(KinematicsError),
}

/// The outcome of one update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Status {
    /// Torques computed within limits.
    Ok,
    /// Torques computed; at least one actuator clamped (see `saturated`).
    Saturated,
    /// No torque: the output torque is zero.
    Fault(ControlFault),
}

/// A controller ready to run: law, gains and scratch space, built once.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Controller {
    model: RobotModel,
    config: ControllerConfig,
    law: Law,
    torque_limit_nm: f64,
    measured_eval: Evaluation,
    desired_eval: Evaluation,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
enum Law {
    JointSpace([NpdAxis; 3]),
    Apd([NpdAxis; 2]),
    ComputedTorque([NpdAxis; 2]),
}

impl Law {
    fn from_gains(gains: &ControllerGains) -> Self {
        match *gains {
            ControllerGains::Pd(g) => {
                Law::JointSpace([0, 1, 2].map(|i| NpdAxis::linear(g.kp[i], g.kd[i])))
            }
            ControllerGains::Npd(axes) => Law::JointSpace(axes),
            ControllerGains::Apd(g) => Law::Apd([0, 1].map(|i| NpdAxis::linear(g.kp[i], g.kd[i]))),
            ControllerGains::Ct(g) => {
                Law::ComputedTorque([0, 1].map(|i| NpdAxis::linear(g.klp[i], g.kld[i])))
            }
            ControllerGains::Nct(axes) => Law::ComputedTorque(axes),
        }
    }
}

impl Controller {
    /// A controller for `model` with a validated configuration; torques are limited to the
    /// model's actuator limit.
    pub fn new(model: &RobotModel, config: ControllerConfig) -> Result<Self, GainError> {
        config.validate()?;
        Ok(Self {
            model: *model,
            law: Law::from_gains(&config.gains),
            config,
            torque_limit_nm: model.torque_limit_nm,
            measured_eval: Evaluation::default(),
            desired_eval: Evaluation::default(),
        })
    }

    /// The configuration in effect.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The law's kind.
    pub fn kind(&self) -> ControllerKind {
        self.config.gains.kind()
    }

    /// Replace the configuration (all or nothing: an invalid one leaves the controller as it was).
    pub fn reconfigure(&mut self, config: ControllerConfig) -> Result<(), GainError> {
        config.validate()?;
        self.law = Law::from_gains(&config.gains);
        self.config = config;
        Ok(())
    }

    /// Lower the torque limit below the model's (e.g. a drive's own limit) [N·m].
    pub fn set_torque_limit(&mut self, limit_nm: f64) {
        self.torque_limit_nm = limit_nm.min(self.model.torque_limit_nm);
    }

    /// The model evaluated at the measured state during the last update.
    pub fn last_evaluation(&self) -> &Evaluation {
        &self.measured_eval
    }

    /// One control cycle.
    pub fn update(&mut self, input: &ControlInput, output: &mut ControlOutput) -> Status {
        output.saturated = [false; 3];
        if !input.reference.is_finite() || !input.measured.is_finite() {
            return fault(output, ControlFault::NonFiniteInput);
        }
        output.error_m = input.reference.position_m - input.measured.position_m;
        output.error_rate_m_s = input.reference.velocity_m_s - input.measured.velocity_m_s;
        let placement = self.config.friction_placement();
        let result = match &self.law {
            Law::ComputedTorque(axes) => task_space::computed_torque(
                &self.model,
                axes,
                placement,
                input,
                &mut self.measured_eval,
                output,
            ),
            Law::Apd(axes) => task_space::augmented_pd(
                &self.model,
                axes,
                placement,
                input,
                &mut self.measured_eval,
                &mut self.desired_eval,
                output,
            ),
            Law::JointSpace(axes) => joint_space::joint_pd(
                &self.model,
                axes,
                placement,
                input,
                &mut self.measured_eval,
                &mut self.desired_eval,
                output,
            ),
        };
        if let Err(e) = result {
            return fault(output, ControlFault::Kinematics(e));
        }
        let preload = Vector3::from(self.config.preload_nm);
        output.parts.preload_nm = if preload == Vector3::zeros() {
            Vector3::zeros()
        } else {
            null_space_preload(&self.measured_eval, &preload)
        };
        let disturbance = input.reference.disturbance_n;
        output.parts.disturbance_nm = if disturbance == Vector2::zeros() {
            Vector3::zeros()
        } else {
            self.measured_eval.distribute(&disturbance)
        };
        output.torque_nm = output.parts.dynamics_nm
            + output.parts.friction_nm
            + output.parts.feedback_nm
            + output.parts.preload_nm
            + output.parts.disturbance_nm;
        if !output.torque_nm.iter().all(|t| t.is_finite()) || !output.lyapunov.is_finite() {
            return fault(output, ControlFault::NonFiniteTorque);
        }
        if saturate(
            &mut output.torque_nm,
            self.torque_limit_nm,
            &mut output.saturated,
        ) {
            Status::Saturated
        } else {
            Status::Ok
        }
    }
}

fn fault(output: &mut ControlOutput, fault: ControlFault) -> Status {
    output.torque_nm = Vector3::zeros();
    output.parts = TorqueParts::default();
    output.lyapunov = 0.0;
    Status::Fault(fault)
}

/// The model along the reference into `desired_eval` and at the measured state into
/// `measured_eval`: for the laws that compensate along the desired trajectory, which still
/// need the measured evaluation (the error energy, the preload's null space, diagnostics).
fn evaluate_desired_and_measured(
    model: &RobotModel,
    input: &ControlInput,
    desired_eval: &mut Evaluation,
    measured_eval: &mut Evaluation,
) -> Result<(), KinematicsError> {
    let (reference, measured) = (&input.reference, &input.measured);
    model
        .dynamics
        .evaluate(&reference.position_m, &reference.velocity_m_s, desired_eval)?;
    model
        .dynamics
        .evaluate(&measured.position_m, &measured.velocity_m_s, measured_eval)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::RobotDescription;

    /// The torque of `gains` at a state near the centre with and without an injected force `d`:
    /// the change is exactly (Sᵀ)⁺d at the measured state, and Sᵀ maps it back to d.
    fn disturbance_adds_exactly_the_distributed_force(gains: ControllerGains) {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let mut controller = Controller::new(&model, ControllerConfig::new(gains)).unwrap();
        let measured = MeasuredState {
            position_m: Vector2::new(0.291, 0.249),
            velocity_m_s: Vector2::new(0.01, -0.02),
        };
        let reference = Reference {
            position_m: Vector2::new(0.2912, 0.2491),
            velocity_m_s: Vector2::new(0.011, -0.019),
            acceleration_m_s2: Vector2::new(0.3, -0.2),
            disturbance_n: Vector2::zeros(),
        };
        let d = Vector2::new(3.0, -2.0);
        let mut without = ControlOutput::default();
        let status = controller.update(
            &ControlInput {
                reference,
                measured,
            },
            &mut without,
        );
        assert_eq!(status, Status::Ok, "{gains:?}");
        assert_eq!(without.parts.disturbance_nm, Vector3::zeros());
        let mut with = ControlOutput::default();
        let disturbed = Reference {
            disturbance_n: d,
            ..reference
        };
        let status = controller.update(
            &ControlInput {
                reference: disturbed,
                measured,
            },
            &mut with,
        );
        assert_eq!(status, Status::Ok, "{gains:?}");
        let mut eval = Evaluation::default();
        model
            .dynamics
            .evaluate(&measured.position_m, &measured.velocity_m_s, &mut eval)
            .unwrap();
        let expected = eval.distribute(&d);
        let change = with.torque_nm - without.torque_nm;
        assert!(
            (change - expected).norm() < 1e-12,
            "{gains:?}: {change} vs {expected}"
        );
        assert!((with.parts.disturbance_nm - expected).norm() < 1e-12);
        assert!((eval.velocity_map.transpose() * change - d).norm() < 1e-9);
        // Nothing else moved.
        assert_eq!(with.parts.feedback_nm, without.parts.feedback_nm);
        assert_eq!(with.parts.dynamics_nm, without.parts.dynamics_nm);
    }

    #[test]
    fn pd_adds_the_distributed_disturbance() {
        disturbance_adds_exactly_the_distributed_force(ControllerGains::default_for(
            ControllerKind::Pd,
        ));
    }

    #[test]
    fn npd_adds_the_distributed_disturbance() {
        disturbance_adds_exactly_the_distributed_force(ControllerGains::default_for(
            ControllerKind::Npd,
        ));
    }

    #[test]
    fn apd_adds_the_distributed_disturbance() {
        disturbance_adds_exactly_the_distributed_force(ControllerGains::default_for(
            ControllerKind::Apd,
        ));
    }

    #[test]
    fn ct_adds_the_distributed_disturbance() {
        disturbance_adds_exactly_the_distributed_force(ControllerGains::CT_PAPER);
    }

    #[test]
    fn nct_adds_the_distributed_disturbance() {
        disturbance_adds_exactly_the_distributed_force(ControllerGains::NCT_PAPER_1);
    }

    #[test]
    fn a_non_finite_disturbance_is_a_fault() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let mut controller =
            Controller::new(&model, ControllerConfig::new(ControllerGains::CT_PAPER)).unwrap();
        let mut reference = Reference::hold(Vector2::new(0.29, 0.25));
        reference.disturbance_n.x = f64::NAN;
        let input = ControlInput {
            reference,
            measured: MeasuredState {
                position_m: Vector2::new(0.29, 0.25),
                velocity_m_s: Vector2::zeros(),
            },
        };
        let mut out = ControlOutput::default();
        assert_eq!(
            controller.update(&input, &mut out),
            Status::Fault(ControlFault::NonFiniteInput)
        );
        assert_eq!(out.torque_nm, Vector3::zeros());
    }
}
