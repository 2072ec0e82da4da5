//! A regression pin on the controller's torques for the shipped robot.

use nalgebra::Vector2;
use trident_control::rng::SplitMix64;
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, MeasuredState,
    Reference, RobotDescription, RobotModel,
};

/// The shipped description's NCT torques are bit-identical to those before chains could carry
/// their own base parameters (the hash of 1000 cycles' torques, recorded from the code before the
/// change): the model of a description without per-chain values is computed exactly as before.
#[test]
fn nct_torques_on_the_shipped_description_are_bit_identical_to_before_per_chain_parameters() {
    let model = RobotModel::new(&RobotDescription::default_robot());
    let mut c =
        Controller::new(&model, ControllerConfig::new(ControllerGains::NCT_PAPER_1)).unwrap();
    let mut rng = SplitMix64::new(2027);
    let mut out = ControlOutput::default();
    let mut h: u64 = 0xcbf29ce484222325;
    for k in 0..1000 {
        let q =
            Vector2::new(0.29, 0.25) + Vector2::new(rng.range(-0.06, 0.06), rng.range(-0.06, 0.06));
        let v = Vector2::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5));
        let input = ControlInput {
            reference: Reference {
                position_m: q + Vector2::new(rng.range(-2e-4, 2e-4), rng.range(-2e-4, 2e-4)),
                velocity_m_s: v,
                acceleration_m_s2: Vector2::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0)),
                disturbance_n: Vector2::zeros(),
            },
            measured: MeasuredState {
                position_m: q,
                velocity_m_s: v + Vector2::new(rng.range(-0.01, 0.01), rng.range(-0.01, 0.01)),
            },
        };
        c.update(&input, &mut out);
        assert!(!out.saturated.iter().any(|s| *s), "saturated at {k}");
        for t in out.torque_nm.iter() {
            h = (h ^ t.to_bits()).wrapping_mul(0x100000001b3);
        }
    }
    assert_eq!(h, 0xef67e49c9db9d701, "hash {h:#018x}");
}
