//! Joint-space PD and NPD: one independent loop per actuator on the active-joint errors,
//! the kinematic control the paper's introduction starts from. No model is used, except to turn
//! the task-space reference into joint references (inverse kinematics and S).

use nalgebra::Vector3;

use super::{ControlInput, ControlOutput, FrictionPlacement, evaluate_desired_and_measured};
use crate::dynamics::Evaluation;
use crate::kinematics::{KinematicsError, wrap_to_pi};
use crate::npd::{NpdAxis, potential};
use crate::robot::RobotModel;

pub(super) fn joint_pd(
    model: &RobotModel,
    axes: &[NpdAxis; 3],
    placement: FrictionPlacement,
    input: &ControlInput,
    measured_eval: &mut Evaluation,
    desired_eval: &mut Evaluation,
    output: &mut ControlOutput,
) -> Result<(), KinematicsError> {
    evaluate_desired_and_measured(model, input, desired_eval, measured_eval)?;
    let mut torque = Vector3::zeros();
    let mut potential_energy = 0.0;
    for i in 0..3 {
        let e = wrap_to_pi(
            desired_eval.poses[i].active_angle() - measured_eval.poses[i].active_angle(),
        );
        let ed = desired_eval.active_rates_rad_s[i] - measured_eval.active_rates_rad_s[i];
        torque[i] = axes[i].control(e, ed);
        potential_energy += potential(axes[i].kp, e, axes[i].a1, axes[i].d1);
    }
    output.parts.dynamics_nm = Vector3::zeros();
    output.parts.feedback_nm = torque;
    output.parts.friction_nm = match placement {
        FrictionPlacement::Off => Vector3::zeros(),
        // Without a model there is no task-space force to route it through: both mean direct.
        FrictionPlacement::Direct | FrictionPlacement::PseudoInverse => {
            model.friction.torque(&desired_eval.active_rates_rad_s)
        }
    };
    let ed = output.error_rate_m_s;
    output.lyapunov = 0.5 * ed.dot(&(measured_eval.mass * ed)) + potential_energy;
    Ok(())
}
