//! Issue 27's targets on the simulated asymmetric plant: the optimized excitation run under NCT,
//! the physically consistent fit, and NCT on the identified description.
//!
//! Figures are printed (`cargo test --release --test dynamic_identification -- --nocapture`);
//! the assertions are what holds on any machine (no timing).

use trident_control::experiment::{self, ExperimentConfig, RunMetrics};
use trident_control::identification::Recording;
use trident_control::inertial::excitation::{ExcitationConfig, design_excitation};
use trident_control::inertial::fit::{DynamicFit, DynamicFitConfig, fit_dynamics};
use trident_control::inertial::regressor::{BASE_NAMES, base_of_full, full_parameters};
use trident_control::robot::PerJoint;
use trident_control::trajectory::{CirclePath, LinePath};
use trident_control::{
    ControllerConfig, ControllerGains, PlantConfig, RobotDescription, RobotModel, Trajectory,
};

fn asymmetric(noise_counts: f64) -> PlantConfig {
    let mut plant = PlantConfig::preset("asymmetric").unwrap();
    plant.encoder.noise_counts = noise_counts;
    plant
}

/// The excitation on `plant` under NCT with the shipped model, and the fit.
fn identify(robot: &RobotDescription, plant: &PlantConfig) -> DynamicFit {
    let model = RobotModel::new(robot);
    let designed = design_excitation(&model, &ExcitationConfig::default()).unwrap();
    println!(
        "excitation: {:.1} s, condition number {:.1}, peak torque {:.1} N·m, peak speed {:.2} m/s",
        designed.path.duration_s(),
        designed.condition_number,
        designed.peak_torque_nm,
        designed.peak_speed_m_s
    );
    let run = experiment::run(
        robot,
        plant,
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        &Trajectory::Fourier(designed.path),
        &ExperimentConfig {
            extra_time_s: 0.1,
            ..ExperimentConfig::default()
        },
    )
    .unwrap();
    let recording = Recording::of_run(&run.samples);
    fit_dynamics(
        &model.dynamics.mechanism,
        &[recording],
        &model.dynamics,
        &DynamicFitConfig::default(),
    )
    .unwrap()
}

/// Each base parameter within its tolerance of the truth, and the truth within ±3σ.
fn check(
    fit: &DynamicFit,
    robot: &RobotDescription,
    plant: &PlantConfig,
    tolerance: [f64; 3],
    within_sigmas: Option<f64>,
) {
    let truth_dynamics = plant.true_dynamics(robot).unwrap();
    let (fc, fv) = plant.true_friction(robot);
    let truth = base_of_full(
        &truth_dynamics.mechanism,
        &full_parameters(&truth_dynamics, &fc, &fv),
    );
    let [inertial, beta, friction] = tolerance;
    println!(
        "condition {:.1}, residual {:.4} N·m, validation {:.4}, delay {}, active {:?}",
        fit.condition_number,
        fit.residual_rms_nm,
        fit.validation_relative_rms,
        fit.delay_cycles,
        fit.active_constraints
    );
    let mut failures = Vec::new();
    for k in 0..13 {
        let (value, t, se) = (fit.base[k], truth[k], fit.stderr[k]);
        let relative = (value - t).abs() / t.abs();
        let allowed = match BASE_NAMES[k] {
            n if n.starts_with("beta") => beta,
            n if n.starts_with("coulomb") || n.starts_with("viscous") => friction,
            _ => inertial,
        };
        println!(
            "{:<10} {:>10.6} ± {:<9.6} true {:>10.6} ({:+.2} %, {:.1}σ)",
            BASE_NAMES[k],
            value,
            2.0 * se,
            t,
            100.0 * (value / t - 1.0),
            (value - t) / se
        );
        if relative > allowed {
            failures.push(format!(
                "{} off by {:.2} %",
                BASE_NAMES[k],
                100.0 * relative
            ));
        }
        // The truth within ±3σ, with a little room: the plant's smoothed sign (tanh over
        // 5 mrad/s) against the fit's sign leaves a bias of about 0.1 % on Coulomb, 3.1σ at most.
        if let Some(sigmas) = within_sigmas
            && (value - t).abs() > sigmas * se
        {
            failures.push(format!(
                "{} is {:.1}σ from the truth",
                BASE_NAMES[k],
                (value - t) / se
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

#[test]
fn the_asymmetric_plants_base_parameters_are_found_within_two_percent() {
    let robot = RobotDescription::default_robot();
    let plant = asymmetric(0.0);
    let fit = identify(&robot, &plant);
    check(&fit, &robot, &plant, [0.02, 0.03, 0.02], Some(3.5));
    assert!(fit.validation_relative_rms < 0.05, "{fit:?}");
}

#[test]
fn with_encoder_noise_the_base_parameters_are_within_five_percent() {
    let robot = RobotDescription::default_robot();
    let plant = asymmetric(1.0);
    let fit = identify(&robot, &plant);
    check(&fit, &robot, &plant, [0.05, 0.05, 0.05], None);
}

/// The description with `fit`'s values for the controller (as `identify --out` writes it).
fn with_values(
    robot: &RobotDescription,
    chains: [trident_control::dynamics::BaseParameters; 3],
    end_effector_mass_kg: f64,
    coulomb: [f64; 3],
    viscous: [f64; 3],
) -> RobotDescription {
    let mut out = robot.clone();
    for (i, c) in out.chain.iter_mut().enumerate() {
        c.a1_kg_m2 = Some(chains[i].a1);
        c.a2_kg_m2 = Some(chains[i].a2);
        c.a3_kg_m2 = Some(chains[i].a3);
    }
    out.end_effector_mass_kg = Some(end_effector_mass_kg);
    out.friction.coulomb_nm = PerJoint::Each(coulomb);
    out.friction.viscous_nm_s_per_rad = PerJoint::Each(viscous);
    out.validate().unwrap();
    out
}

fn rms(robot: &RobotDescription, plant: &PlantConfig, trajectory: &Trajectory) -> f64 {
    let run = experiment::run(
        robot,
        plant,
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        trajectory,
        &ExperimentConfig::default(),
    )
    .unwrap();
    let RunMetrics { rms_error_m, .. } = run.metrics;
    (rms_error_m[0].powi(2) + rms_error_m[1].powi(2)).sqrt()
}

#[test]
fn nct_on_the_identified_description_recovers_nine_tenths_of_what_the_truth_gives() {
    let robot = RobotDescription::default_robot();
    let plant = asymmetric(0.0);
    let fit = identify(&robot, &plant);
    let identified = with_values(
        &robot,
        fit.chains,
        fit.end_effector_mass_kg,
        std::array::from_fn(|i| fit.base[7 + i].max(0.0)),
        std::array::from_fn(|i| fit.base[10 + i].max(0.0)),
    );
    let truth = plant.true_dynamics(&robot).unwrap();
    let (fc, fv) = plant.true_friction(&robot);
    let true_description = with_values(&robot, truth.chains, truth.end_effector_mass_kg, fc, fv);
    for (name, trajectory) in [
        ("circle", Trajectory::Circle(CirclePath::paper())),
        ("line", Trajectory::Line(LinePath::paper())),
    ] {
        let shipped = rms(&robot, &plant, &trajectory);
        let true_rms = rms(&true_description, &plant, &trajectory);
        let identified_rms = rms(&identified, &plant, &trajectory);
        println!(
            "{name}: RMS error shipped {:.3} µm, true {:.3} µm, identified {:.3} µm",
            shipped * 1e6,
            true_rms * 1e6,
            identified_rms * 1e6
        );
        assert!(true_rms < shipped, "{name}: the truth should help");
        assert!(
            identified_rms <= true_rms + 0.1 * (shipped - true_rms),
            "{name}: identified {identified_rms} vs true {true_rms}, shipped {shipped}"
        );
    }
}
