//! Closed-loop properties of the controllers on the simulated plants.

use nalgebra::Vector2;
use trident_control::experiment::{self, ExperimentConfig, Run};
use trident_control::trajectory::{CirclePath, LinePath, Trajectory};
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, Evaluation,
    MeasuredState, PlantConfig, Reference, RobotDescription, RobotModel, Status,
};

fn run(plant: &PlantConfig, gains: ControllerGains, trajectory: &Trajectory, period_s: f64) -> Run {
    let config = ExperimentConfig {
        period_s,
        ..ExperimentConfig::default()
    };
    experiment::run(
        &RobotDescription::default_robot(),
        plant,
        ControllerConfig::new(gains),
        trajectory,
        &config,
    )
    .unwrap()
}

fn max_error(run: &Run) -> f64 {
    run.metrics.max_error_m[0].max(run.metrics.max_error_m[1])
}

/// On the ideal plant only the zero-order hold leaves an error, so it scales with the period.
#[test]
fn ideal_plant_error_shrinks_with_the_control_period() {
    let plant = PlantConfig::preset("ideal").unwrap();
    let line = Trajectory::Line(LinePath::paper());
    for gains in [ControllerGains::CT_PAPER, ControllerGains::NCT_PAPER_1] {
        let coarse = max_error(&run(&plant, gains, &line, 0.002));
        let fine = max_error(&run(&plant, gains, &line, 0.0001));
        assert!(coarse < 5e-5, "{gains:?}: {coarse:.3e} m at 2 ms");
        assert!(fine < 2e-6, "{gains:?}: {fine:.3e} m at 0.1 ms");
        assert!(
            coarse / fine >= 10.0,
            "{gains:?}: only {:.1}x smaller",
            coarse / fine
        );
    }
}

/// The paper's claim: NCT with parameters 1 tracks better than CT, on both trajectories.
#[test]
fn on_the_paper_plant_nct_p1_beats_ct_on_both_trajectories() {
    let plant = PlantConfig::preset("paper").unwrap();
    for trajectory in [
        Trajectory::Line(LinePath::paper()),
        Trajectory::Circle(CirclePath::paper()),
    ] {
        let ct = run(&plant, ControllerGains::CT_PAPER, &trajectory, 0.002).metrics;
        let nct = run(&plant, ControllerGains::NCT_PAPER_1, &trajectory, 0.002).metrics;
        for axis in 0..2 {
            assert!(
                nct.rms_error_m[axis] < ct.rms_error_m[axis],
                "axis {axis}: NCT {:?} vs CT {:?}",
                nct.rms_error_m,
                ct.rms_error_m
            );
        }
        // The errors are of the order the paper reports (1e-4 .. 1e-3 m for CT).
        let ct_max = ct.max_error_m[0].max(ct.max_error_m[1]);
        assert!(
            (1e-4..1e-3).contains(&ct_max),
            "CT max error {ct_max:.2e} m"
        );
        assert!(ct.peak_torque_nm.iter().all(|t| *t < 30.0));
    }
}

/// Theorem 1 as stated, in continuous time: the controller acts at every RK4 stage of the
/// ideal plant (model = plant), holding a point from ~1 mm of error. V = ½ėᵀė + Σ∫ξkp(ξ)dξ must
/// decrease at every 0.5 ms sample and the error converge to zero.
#[test]
fn theorem_1_lyapunov_function_decreases_in_continuous_time() {
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let target = Vector2::new(0.29, 0.25);
    for gains in [
        ControllerGains::NCT_PAPER_1,
        ControllerGains::NCT_PAPER_2,
        ControllerGains::CT_PAPER,
    ] {
        let mut controller = Controller::new(&model, ControllerConfig::new(gains)).unwrap();
        let mut eval = Evaluation::default();
        let mut out = ControlOutput::default();
        // The closed loop's state derivative, with the torque recomputed at the state itself.
        let mut derivative = |q: Vector2<f64>, v: Vector2<f64>| -> (Vector2<f64>, f64) {
            let input = ControlInput {
                reference: Reference::hold(target),
                measured: MeasuredState {
                    position_m: q,
                    velocity_m_s: v,
                },
            };
            assert!(matches!(controller.update(&input, &mut out), Status::Ok));
            model.dynamics.evaluate(&q, &v, &mut eval).unwrap();
            let net = out.torque_nm - model.friction.torque(&eval.active_rates_rad_s);
            (
                model
                    .dynamics
                    .acceleration(&eval, &v, &net, &Vector2::zeros()),
                out.lyapunov,
            )
        };
        let (mut q, mut v) = (target + Vector2::new(7e-4, -7e-4), Vector2::zeros());
        let h = 0.0005;
        let (_, mut previous_v) = derivative(q, v);
        for k in 1..=1000 {
            let (a1, _) = derivative(q, v);
            let (a2, _) = derivative(q + v * h / 2.0, v + a1 * h / 2.0);
            let (a3, _) = derivative(q + (v + a1 * h / 2.0) * h / 2.0, v + a2 * h / 2.0);
            let (a4, _) = derivative(q + (v + a2 * h / 2.0) * h, v + a3 * h);
            q += (v * 6.0 + (a1 + a2 + a3) * h) * (h / 6.0);
            v += (a1 + 2.0 * a2 + 2.0 * a3 + a4) * (h / 6.0);
            let (_, lyapunov) = derivative(q, v);
            // Down to V ~ 1e-18 (errors ~ 1e-11 m); below, rounding in qd − q dominates.
            if previous_v > 1e-18 {
                assert!(
                    lyapunov < previous_v,
                    "{gains:?}: V rose at sample {k}: {previous_v:e} -> {lyapunov:e}"
                );
            }
            previous_v = lyapunov;
        }
        assert!(
            (q - target).norm() < 1e-9,
            "{gains:?}: final error {:.2e} m",
            (q - target).norm()
        );
    }
}

/// Theorem 1 in the sampled loop (torque held over each 0.5 ms period) on the ideal plant.
/// A zero-order hold can raise V slightly where ė ≈ 0: from rest, the first held step of a linear
/// loop multiplies V by exactly 1 + (ωT)⁴/4, and the held friction compensation lags the plant's
/// smooth-sign friction inside the period. So V is checked to fall over every 10 ms, never to rise
/// by more than 0.1 % in one sample, and the error to converge to zero.
#[test]
fn theorem_1_holds_in_the_sampled_loop_up_to_the_zero_order_hold() {
    let plant = PlantConfig::preset("ideal").unwrap();
    let target = Vector2::new(0.29, 0.25);
    let hold = Trajectory::Hold {
        position_m: target,
        duration_s: 0.5,
    };
    for gains in [
        ControllerGains::NCT_PAPER_1,
        ControllerGains::NCT_PAPER_2,
        ControllerGains::CT_PAPER,
    ] {
        let period_s = 0.0005;
        let config = ExperimentConfig {
            period_s,
            start_m: Some(target + Vector2::new(7e-4, -7e-4)),
            ..ExperimentConfig::default()
        };
        let r = experiment::run(
            &RobotDescription::default_robot(),
            &plant,
            ControllerConfig::new(gains),
            &hold,
            &config,
        )
        .unwrap();
        let v: Vec<f64> = r.samples.iter().map(|s| s.control.lyapunov).collect();
        for k in 1..v.len() {
            if v[k - 1] > 1e-18 {
                assert!(
                    v[k] <= v[k - 1] * 1.001,
                    "{gains:?}: V rose by {:.2e} at sample {k}",
                    v[k] / v[k - 1] - 1.0
                );
            }
        }
        let window = (0.01 / period_s) as usize;
        for k in (window..v.len()).step_by(window) {
            if v[k - window] > 1e-18 {
                assert!(
                    v[k] < v[k - window],
                    "{gains:?}: V did not fall over 10 ms before sample {k}"
                );
            }
        }
        let last = r.samples.last().unwrap();
        assert!(
            last.error_m.norm() < 1e-9,
            "{gains:?}: final error {:.2e} m",
            last.error_m.norm()
        );
    }
}

/// A frictionless plant coasting without torque conserves kinetic energy.
#[test]
fn frictionless_plant_conserves_kinetic_energy() {
    let robot = RobotDescription::default_robot();
    let config = PlantConfig::preset("frictionless").unwrap();
    let mut plant =
        trident_control::Plant::new(&robot, &config, 0.002, Vector2::new(0.29, 0.25)).unwrap();
    plant.set_velocity(Vector2::new(0.04, 0.03));
    let e0 = plant.kinetic_energy_j().unwrap();
    let mut worst: f64 = 0.0;
    for _ in 0..500 {
        plant.step(&nalgebra::Vector3::zeros()).unwrap();
        worst = worst.max((plant.kinetic_energy_j().unwrap() - e0).abs() / e0);
    }
    assert!(
        (plant.position_m() - Vector2::new(0.29, 0.25)).norm() > 0.02,
        "it moved"
    );
    assert!(worst < 1e-6, "relative energy drift {worst:.2e}");
}

/// Halving the RK4 sub-step changes a run on the paper plant (Stribeck friction, delay) by < 1 %.
#[test]
fn halving_the_plant_substep_changes_a_run_by_less_than_one_percent() {
    let mut plant = PlantConfig::preset("paper").unwrap();
    let circle = Trajectory::Circle(CirclePath::paper());
    let base = run(&plant, ControllerGains::NCT_PAPER_1, &circle, 0.002);
    plant.substep_s /= 2.0;
    let fine = run(&plant, ControllerGains::NCT_PAPER_1, &circle, 0.002);
    let scale = max_error(&base);
    let mut worst_error: f64 = 0.0;
    for (a, b) in base.samples.iter().zip(&fine.samples) {
        worst_error = worst_error.max((a.error_m - b.error_m).norm());
    }
    // (The commanded torque is not compared: it sees 2^20-count encoder differences, so a change
    // below one count flips the velocity estimate by a count per period; that is the estimator's
    // sensitivity, not the integrator's.)
    assert!(
        worst_error < 0.01 * scale,
        "error changed by {:.2} %",
        100.0 * worst_error / scale
    );
}
