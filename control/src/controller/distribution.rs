//! Turning a task-space force into three actuator torques: the minimum-norm solution of
//! Sᵀτa = τe, an optional null-space preload, and per-actuator saturation.
//!
//! The mechanism has one redundant actuator, so Sᵀ (2×3) has a one-dimensional null space: the
//! internal forces that squeeze the closed chain without moving it. The minimum-norm solution
//! τa = S(SᵀS)⁻¹τe has no component there ([`Evaluation::distribute`]); a preload adds a chosen
//! one, e.g. to keep gear backlash closed.

use nalgebra::Vector3;

use crate::dynamics::Evaluation;

/// (I − (Sᵀ)⁺Sᵀ)·τ0: the part of `preload_nm` that is an internal force (moves nothing) [N·m].
pub fn null_space_preload(eval: &Evaluation, preload_nm: &Vector3<f64>) -> Vector3<f64> {
    let n = eval.internal_force_direction();
    n * n.dot(preload_nm)
}

/// Clamp each torque to ±`limit_nm`; returns whether any was clamped and marks which.
pub fn saturate(torque_nm: &mut Vector3<f64>, limit_nm: f64, saturated: &mut [bool; 3]) -> bool {
    let mut any = false;
    for i in 0..3 {
        let clamped = torque_nm[i].clamp(-limit_nm, limit_nm);
        saturated[i] = clamped != torque_nm[i];
        any |= saturated[i];
        torque_nm[i] = clamped;
    }
    any
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{RobotDescription, RobotModel};
    use nalgebra::Vector2;

    #[test]
    fn preload_moves_nothing() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let mut eval = Evaluation::default();
        model
            .dynamics
            .evaluate(&Vector2::new(0.27, 0.22), &Vector2::zeros(), &mut eval)
            .unwrap();
        let p = null_space_preload(&eval, &Vector3::new(2.0, 2.0, 2.0));
        assert!(p.norm() > 0.1);
        assert!((eval.velocity_map.transpose() * p).norm() < 1e-12);
    }

    #[test]
    fn saturation_clamps_and_flags() {
        let mut t = Vector3::new(40.0, -5.0, -31.0);
        let mut flags = [false; 3];
        assert!(saturate(&mut t, 30.0, &mut flags));
        assert_eq!(t, Vector3::new(30.0, -5.0, -30.0));
        assert_eq!(flags, [true, false, true]);
    }
}
