//! Friction identification on the `paper` plant: the fitted Coulomb and viscous values are
//! within 10 % of the plant's own (its Stribeck excess is kept out by the joint-rate threshold).

use trident_control::identification::{FitConfig, IdentifyConfig, identify_on_plant};
use trident_control::plant::PlantFriction;
use trident_control::{ControllerConfig, ControllerGains, PlantConfig, RobotDescription};

#[test]
fn friction_on_the_paper_plant_is_found_within_ten_percent() {
    let plant = PlantConfig::preset("paper").unwrap();
    let PlantFriction::Stribeck(truth) = plant.friction else {
        panic!("the paper plant has Stribeck friction");
    };
    let id = identify_on_plant(
        &RobotDescription::default_robot(),
        &plant,
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        &IdentifyConfig::default(),
    )
    .unwrap();
    println!("{id:#?}");
    // The effective delay: the plant's actuation delay, plus about a cycle of lag of the
    // velocity estimate (a backward difference of the encoders) and the zero-order hold.
    assert!(
        (plant.actuation.delay_cycles..=plant.actuation.delay_cycles + 1)
            .contains(&id.delay_cycles),
        "delay {} cycles",
        id.delay_cycles
    );
    for (i, j) in id.fit.joints.iter().enumerate() {
        let c = j.coulomb_nm / truth.coulomb_nm - 1.0;
        let v = j.viscous_nm_s_per_rad / truth.viscous_nm_s_per_rad - 1.0;
        assert!(
            c.abs() < 0.1,
            "joint {i}: Coulomb {} vs {}",
            j.coulomb_nm,
            truth.coulomb_nm
        );
        assert!(
            v.abs() < 0.1,
            "joint {i}: viscous {} vs {}",
            j.viscous_nm_s_per_rad,
            truth.viscous_nm_s_per_rad
        );
    }
}

/// What the Stribeck part does to a fit that keeps slow cycles: the breakaway excess near zero
/// speed reads as extra Coulomb friction.
#[test]
fn slow_cycles_bias_the_coulomb_level_upward() {
    let plant = PlantConfig::preset("paper").unwrap();
    let robot = RobotDescription::default_robot();
    let controller = ControllerConfig::new(ControllerGains::NCT_PAPER_1);
    let strict = identify_on_plant(&robot, &plant, controller, &IdentifyConfig::default()).unwrap();
    let loose = identify_on_plant(
        &robot,
        &plant,
        controller,
        &IdentifyConfig {
            fit: FitConfig {
                min_joint_rate_rad_s: 0.005,
                ..FitConfig::default()
            },
            ..IdentifyConfig::default()
        },
    )
    .unwrap();
    println!("strict {strict:#?}\nloose {loose:#?}");
    let mean = |id: &trident_control::identification::Identification| {
        id.fit.joints.iter().map(|j| j.coulomb_nm).sum::<f64>() / 3.0
    };
    assert!(
        mean(&loose) > mean(&strict),
        "{} vs {}",
        mean(&loose),
        mean(&strict)
    );
}
