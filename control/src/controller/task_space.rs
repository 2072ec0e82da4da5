//! The task-space laws: CT and NCT (model at the measured state), APD (model along the
//! desired trajectory).

use nalgebra::{Matrix3x2, Vector2, Vector3};

use super::{ControlInput, ControlOutput, FrictionPlacement, evaluate_desired_and_measured};
use crate::dynamics::Evaluation;
use crate::kinematics::KinematicsError;
use crate::npd::NpdAxis;
use crate::robot::RobotModel;

/// Friction compensation as actuator torques, placed as configured; `distribution` is
/// `eval`'s (Sᵀ)⁺.
fn friction_part(
    model: &RobotModel,
    eval: &Evaluation,
    distribution: &Matrix3x2<f64>,
    placement: FrictionPlacement,
) -> Vector3<f64> {
    let fa = model.friction.torque(&eval.active_rates_rad_s);
    match placement {
        FrictionPlacement::PseudoInverse => distribution * (eval.velocity_map.transpose() * fa),
        FrictionPlacement::Direct => fa,
        FrictionPlacement::Off => Vector3::zeros(),
    }
}

/// NCT (eq. 9) and CT (eq. 21; linear axes):
/// τa = (Sᵀ)⁺(Me q̈d + Ce q̇e + Me(Kp(e)e + Kd(ė)ė)) + friction.
pub(super) fn computed_torque(
    model: &RobotModel,
    axes: &[NpdAxis; 2],
    placement: FrictionPlacement,
    input: &ControlInput,
    eval: &mut Evaluation,
    output: &mut ControlOutput,
) -> Result<(), KinematicsError> {
    let measured = &input.measured;
    model
        .dynamics
        .evaluate(&measured.position_m, &measured.velocity_m_s, eval)?;
    let (e, ed) = (output.error_m, output.error_rate_m_s);
    let feedback_acc = Vector2::new(axes[0].control(e.x, ed.x), axes[1].control(e.y, ed.y));
    let dynamics =
        eval.mass * input.reference.acceleration_m_s2 + eval.coriolis * measured.velocity_m_s;
    let distribution = eval.torque_distribution();
    output.parts.dynamics_nm = distribution * dynamics;
    output.parts.feedback_nm = distribution * (eval.mass * feedback_acc);
    output.parts.friction_nm = friction_part(model, eval, &distribution, placement);
    output.lyapunov = axes[0].lyapunov(e.x, ed.x) + axes[1].lyapunov(e.y, ed.y);
    Ok(())
}

/// APD: τa = (Sᵀ)⁺(Me(qd) q̈d + Ce(qd, q̇d) q̇d + Kp e + Kd ė) + friction at the desired rates.
pub(super) fn augmented_pd(
    model: &RobotModel,
    axes: &[NpdAxis; 2],
    placement: FrictionPlacement,
    input: &ControlInput,
    measured_eval: &mut Evaluation,
    desired_eval: &mut Evaluation,
    output: &mut ControlOutput,
) -> Result<(), KinematicsError> {
    let reference = &input.reference;
    evaluate_desired_and_measured(model, input, desired_eval, measured_eval)?;
    let (e, ed) = (output.error_m, output.error_rate_m_s);
    let force = Vector2::new(axes[0].control(e.x, ed.x), axes[1].control(e.y, ed.y));
    let dynamics = desired_eval.mass * reference.acceleration_m_s2
        + desired_eval.coriolis * reference.velocity_m_s;
    let distribution = desired_eval.torque_distribution();
    output.parts.dynamics_nm = distribution * dynamics;
    output.parts.feedback_nm = distribution * force;
    output.parts.friction_nm = friction_part(model, desired_eval, &distribution, placement);
    output.lyapunov = 0.5 * ed.dot(&(measured_eval.mass * ed))
        + crate::npd::potential(axes[0].kp, e.x, axes[0].a1, axes[0].d1)
        + crate::npd::potential(axes[1].kp, e.y, axes[1].a1, axes[1].d1);
    Ok(())
}
