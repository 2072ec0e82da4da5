//! Gain tuning on the `paper` plant: the tuned NCT gains beat the paper's parameters 1 on both
//! of the paper's trajectories, within the torque limit, and stay stable on plants perturbed by
//! ±20 % in inertia and friction.

use trident::tuning::evaluate::corners;
use trident::tuning::{Evaluator, TuneOptions, TuneProgress, tune, tune_reporting};
use trident_control::trajectory::{CirclePath, LinePath};
use trident_control::{ControllerGains, PlantConfig, RobotDescription, Trajectory};

fn check(trajectory: Trajectory, name: &str) {
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::preset("paper").unwrap();
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let evaluator = Evaluator::new(robot.clone(), trajectory, threads);
    let result = tune(
        &evaluator,
        &plant,
        &TuneOptions {
            optimize: true,
            ..TuneOptions::default()
        },
    );
    let (tuned, baseline) = (&result.tuned, &result.baseline);
    assert_eq!(baseline.gains, ControllerGains::NCT_PAPER_1);
    assert!(matches!(tuned.gains, ControllerGains::Nct(_)));
    for axis in 0..2 {
        assert!(
            tuned.rms_error_m[axis] < baseline.rms_error_m[axis],
            "{name} axis {axis}: tuned {} m vs the paper's parameters 1 {} m",
            tuned.rms_error_m[axis],
            baseline.rms_error_m[axis]
        );
    }
    let limit = robot.limits.torque_nm;
    assert!(
        tuned.peak_torque_max_nm() < limit,
        "{name}: {:?}",
        tuned.peak_torque_nm
    );
    assert_eq!(result.robustness.len(), 4);
    for (plant, s) in &result.robustness {
        assert!(s.stable, "{name} on {plant}: {:?}", s.failure);
        assert!(
            s.max_lyapunov.is_finite() && s.max_lyapunov < 1e3,
            "{name} on {plant}: V {}",
            s.max_lyapunov
        );
        assert!(s.peak_torque_max_nm() < limit, "{name} on {plant}");
    }
    // Every step is reported, in the paper's order.
    let steps: Vec<&str> = result.steps.iter().map(|s| s.step.as_str()).collect();
    assert_eq!(steps, ["1", "2", "3", "4-5", "6", "7", "optimizer"]);
    assert!(result.runs > 100, "{} runs", result.runs);
}

#[test]
fn tuned_nct_beats_the_papers_parameters_on_the_line() {
    check(Trajectory::Line(LinePath::paper()), "line");
}

#[test]
fn tuned_nct_beats_the_papers_parameters_on_the_circle() {
    check(Trajectory::Circle(CirclePath::paper()), "circle");
}

#[test]
fn perturbed_plants_scale_inertia_and_friction() {
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::preset("paper").unwrap();
    let c = corners(&plant, 0.2, &robot);
    assert_eq!(c.len(), 4);
    assert!((c[0].inertia.payload_kg - 0.8 * plant.inertia.payload_kg).abs() < 1e-12);
    assert!(
        (c[3].inertia.rotor_inertia_scale - 1.2 * plant.inertia.rotor_inertia_scale).abs() < 1e-12
    );
    let (
        trident_control::plant::PlantFriction::Stribeck(a),
        trident_control::plant::PlantFriction::Stribeck(b),
    ) = (c[0].friction, plant.friction)
    else {
        panic!("Stribeck kept");
    };
    assert!((a.coulomb_nm - 0.8 * b.coulomb_nm).abs() < 1e-12);
}

/// Issue 33: the optimizer's progress, evaluation k of n with an estimate of the time left, as
/// `trident tune` shows it: every evaluation counted, in order, within the budget but for the
/// last move's few points, after the procedure's steps and before the optimizer's own step.
#[test]
fn the_optimizer_reports_each_evaluation_of_its_budget() {
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::preset("paper").unwrap();
    let evaluator = Evaluator::new(robot, Trajectory::Line(LinePath::paper()), 2);
    let budget = 12;
    let mut seen = Vec::new();
    let result = tune_reporting(
        &evaluator,
        &plant,
        &TuneOptions {
            max_evaluations: budget,
            ..TuneOptions::default()
        },
        &mut |p| match p {
            TuneProgress::Step(s) => seen.push(format!("step {}", s.step)),
            TuneProgress::Evaluation {
                done,
                budget: of,
                elapsed_s,
            } => {
                assert_eq!(of, budget);
                assert!(elapsed_s >= 0.0);
                let eta_s = p.eta_s().expect("an ETA");
                assert!(eta_s >= 0.0 && eta_s.is_finite(), "{eta_s}");
                if done >= budget {
                    assert_eq!(eta_s, 0.0);
                }
                seen.push(format!("evaluation {done} of {of}"));
            }
        },
    );
    let steps: Vec<&str> = result.steps.iter().map(|s| s.step.as_str()).collect();
    assert_eq!(steps, ["1", "2", "3", "4-5", "6", "7", "optimizer"]);
    // The initial simplex (7 points for NCT's 6 dimensions) is one batch, then one or two
    // points a move; a shrink is 6 more.
    let done: Vec<usize> = seen
        .iter()
        .filter_map(|s| s.strip_prefix("evaluation "))
        .map(|s| s.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(done[0], 7, "{seen:?}");
    assert!(done.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    let last = *done.last().unwrap();
    assert!((budget..budget + 7).contains(&last), "{seen:?}");
    let first = seen
        .iter()
        .position(|s| s.starts_with("evaluation"))
        .unwrap();
    assert_eq!(seen[first - 1], "step 7", "{seen:?}");
    assert_eq!(seen.last().unwrap(), "step optimizer", "{seen:?}");
    assert!(
        seen[first..seen.len() - 1]
            .iter()
            .all(|s| s.starts_with("evaluation")),
        "{seen:?}"
    );
}
