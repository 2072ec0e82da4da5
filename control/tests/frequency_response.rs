//! Frequency-response measurements on the simulated plant against Trident's own linear model
//! of the loop (control/src/frequency), CT with the paper's gains at 2 ms, from rest at home:
//!
//! - `ideal` plant, reference injection on x and on y with the defaults (chirp 0.5–50 Hz,
//!   3 × 20 s, 0.5 mm): T within 1 dB and 5° of the model wherever γ² ≥ 0.95, and γ² ≥ 0.95
//!   on the whole band; with the band to 100 Hz (the phase crossover is near 63 Hz) the measured
//!   margins within 0.5 dB / 2° of the model's;
//! - `paper` plant (one period of delay, differenced 2^20-count encoders, Stribeck friction
//!   1.6/3.2 N·m against the model's 1.0, +20 % inertia and a payload): the model with the delay
//!   and the differenced velocity still predicts T within 2.5 dB and 30° up to the crossover,
//!   and better than the same model without the delay and with exact velocity;
//! - force injection on the `ideal` plant: x/d against the model within 1 dB and 5°.
//!
//! Each prints its gaps (`cargo test --release -p trident-control --test frequency_response --
//! --nocapture`).

use nalgebra::Complex;
use trident_control::experiment::ExperimentConfig;
use trident_control::frequency::{
    self, COHERENCE_THRESHOLD, ExcitationSignal, FrequencyResponse, InjectionInput, LoopModel,
    Measurement, TaskAxis, VelocityModel, loop_figures,
};
use trident_control::trajectory::{InjectionPath, PathLimits};
use trident_control::{
    ControllerConfig, ControllerGains, PlantConfig, RobotDescription, RobotModel,
};

const PERIOD_S: f64 = 0.002;

struct Outcome {
    response: FrequencyResponse,
    predicted: Vec<Complex<f64>>,
    model: LoopModel,
    measurement: Measurement,
}

/// Measure `input` on `axis` of `plant` with `signal` and CT with the paper's gains, after
/// `check`; the model with the plant's delay and the estimator's velocity.
fn measure(
    plant_name: &str,
    input: InjectionInput,
    axis: TaskAxis,
    signal: ExcitationSignal,
    points_per_decade: usize,
) -> Outcome {
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let plant = PlantConfig::preset(plant_name).unwrap();
    let controller = ControllerConfig::new(ControllerGains::CT_PAPER);
    let config = ExperimentConfig::default();
    let path = InjectionPath::new(model.home_m, input, axis, signal).unwrap();
    let loop_model = LoopModel::for_injection(
        &model,
        &controller,
        &path,
        PERIOD_S,
        plant.actuation.delay_cycles,
        VelocityModel::of(&plant, &config.estimator),
    )
    .unwrap();
    let prediction = frequency::check(
        &model,
        &path,
        &loop_model,
        &PathLimits::with_margins(robot.margins()),
    )
    .unwrap();
    let measurement =
        frequency::measure_on_plant(&robot, &plant, controller, &path, &config).unwrap();
    println!(
        "{plant_name} {} on {}: peak torque {:.2?} N·m (predicted {:.2?}), excursion {:.2e} m (predicted {:.2e})",
        input.name(),
        axis.name(),
        measurement.peak_torque_nm,
        prediction.peak_torque_nm,
        measurement.peak_excursion_m[axis.index()],
        prediction.peak_excursion_m[axis.index()],
    );
    assert_eq!(measurement.saturated_cycles, 0);
    let response = frequency::analyse(&measurement, &signal, points_per_decade).unwrap();
    let predicted = loop_model.responses(input, axis, &response.frequencies_hz);
    Outcome {
        response,
        predicted,
        model: loop_model,
        measurement,
    }
}

/// What a comparison found over a band.
#[derive(Debug)]
struct Gaps {
    /// Largest |20·log₁₀|H/Ĥ|| over the points with γ² ≥ 0.95 [dB].
    db: f64,
    /// Largest |∠(H/Ĥ)| there [°].
    deg: f64,
    /// Share of the band's points with γ² ≥ 0.95.
    share: f64,
    /// Smallest γ² in the band.
    min_coherence: f64,
}

fn gaps(response: &FrequencyResponse, predicted: &[Complex<f64>], f_lo: f64, f_hi: f64) -> Gaps {
    let r = response;
    let mut g = Gaps {
        db: 0.0,
        deg: 0.0,
        share: 0.0,
        min_coherence: 1.0,
    };
    let (mut good, mut all) = (0, 0);
    for i in 0..r.frequencies_hz.len() {
        let f = r.frequencies_hz[i];
        if f < f_lo * (1.0 - 1e-9) || f > f_hi * (1.0 + 1e-9) {
            continue;
        }
        all += 1;
        g.min_coherence = g.min_coherence.min(r.coherence[i]);
        let ratio = r.response[i] / predicted[i];
        let (db, deg) = (20.0 * ratio.norm().log10(), ratio.arg().to_degrees());
        println!(
            "{f:8.3} Hz  γ² {:.4}  gap {db:+7.3} dB {deg:+7.2}°   model {:+7.2} dB {:+8.2}°",
            r.coherence[i],
            20.0 * predicted[i].norm().log10(),
            predicted[i].arg().to_degrees(),
        );
        if r.coherence[i] >= COHERENCE_THRESHOLD {
            good += 1;
            g.db = g.db.max(db.abs());
            g.deg = g.deg.max(deg.abs());
        }
    }
    g.share = good as f64 / all.max(1) as f64;
    g
}

fn reference_on_ideal(axis: TaskAxis) {
    let o = measure(
        "ideal",
        InjectionInput::Reference,
        axis,
        ExcitationSignal::default(),
        20,
    );
    assert_eq!(o.measurement.cycles(), 30_001);
    let g = gaps(&o.response, &o.predicted, 0.5, 50.0);
    println!("ideal, reference on {}: {g:?}", axis.name());
    assert!(g.db < 1.0 && g.deg < 5.0, "{g:?}");
    assert!(g.share == 1.0 && g.min_coherence >= 0.95, "{g:?}");
    assert!(!o.model.amplitude_dependent());
}

#[test]
fn ct_on_the_ideal_plant_matches_the_model_on_x() {
    reference_on_ideal(TaskAxis::X);
}

#[test]
fn ct_on_the_ideal_plant_matches_the_model_on_y() {
    reference_on_ideal(TaskAxis::Y);
}

/// The margins read off the measurement (γ² ≥ 0.95 points, 40 per decade, band to 100 Hz so
/// that the phase crossover near 63 Hz is inside) against the model's on its dense grid. The
/// gain margin is read where |T| is about −17 dB, the smallest motion of the band, where the
/// friction reversing inside the hold weighs most: 1 mm keeps it within 0.3 dB there (0.5 mm,
/// the default, gives 0.2–0.55 dB depending on the grid).
#[test]
fn measured_margins_match_the_model() {
    let signal = ExcitationSignal {
        f_max_hz: 100.0,
        amplitude: 1e-3,
        ..ExcitationSignal::default()
    };
    let o = measure("ideal", InjectionInput::Reference, TaskAxis::X, signal, 40);
    let usable = o.response.usable(COHERENCE_THRESHOLD);
    let measured = loop_figures(&o.response.frequencies_hz, &o.response.response, &usable);
    let model = o.model.figures(TaskAxis::X);
    println!("measured {measured:?}\nmodel    {model:?}");
    let gap = |a: Option<f64>, b: Option<f64>| (a.unwrap() - b.unwrap()).abs();
    let ratio = |a: Option<f64>, b: Option<f64>| (a.unwrap() / b.unwrap() - 1.0).abs();
    assert!(
        gap(measured.gain_margin_db, model.gain_margin_db) < 0.5,
        "GM"
    );
    assert!(
        gap(measured.phase_margin_deg, model.phase_margin_deg) < 2.0,
        "PM"
    );
    assert!(
        ratio(measured.crossover_hz, model.crossover_hz) < 0.03,
        "crossover"
    );
    assert!(
        ratio(measured.phase_crossover_hz, model.phase_crossover_hz) < 0.08,
        "phase crossover"
    );
    assert!(
        ratio(measured.bandwidth_hz, model.bandwidth_hz) < 0.03,
        "bandwidth"
    );
    assert!(
        gap(measured.resonance_peak_db, model.resonance_peak_db) < 0.5,
        "peak"
    );
    // The model's own figures for CT with the paper's gains at 2 ms (the report's numbers).
    assert!(
        (model.bandwidth_hz.unwrap() - 31.0).abs() < 0.1,
        "{model:?}"
    );
    assert!(
        (model.gain_margin_db.unwrap() - 17.5).abs() < 0.1,
        "{model:?}"
    );
    assert!(
        (model.phase_margin_deg.unwrap() - 50.9).abs() < 0.1,
        "{model:?}"
    );
}

/// The paper plant: the measured T against the model with the plant's delay (1 period) and the
/// estimator's differenced velocity, and against the same gains on the ideal loop.
#[test]
fn the_paper_plant_is_predicted_within_a_looser_tolerance() {
    let o = measure(
        "paper",
        InjectionInput::Reference,
        TaskAxis::X,
        ExcitationSignal::default(),
        20,
    );
    assert_eq!(o.model.delay_cycles(), 1);
    assert_eq!(
        o.model.velocity(),
        VelocityModel::Differenced { cutoff_hz: None }
    );
    let low = gaps(&o.response, &o.predicted, 0.5, 20.0);
    println!("paper, 0.5–20 Hz: {low:?}");
    let all = gaps(&o.response, &o.predicted, 0.5, 50.0);
    println!("paper, 0.5–50 Hz: {all:?}");
    assert!(low.db < 2.5 && low.deg < 30.0, "{low:?}");
    assert!(low.share > 0.8, "{low:?}");
    // Above the crossover the plant's heavier inertia (+20 %, 0.3 kg), which the controller's
    // model does not know, moves the resonance: the same model on the plant's true mass at the
    // hold comes closer there; the delay and the differencing still matter (the ideal loop's
    // model, without them, is further off in phase).
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let truth = PlantConfig::preset("paper")
        .unwrap()
        .true_dynamics(&robot)
        .unwrap();
    let mut eval = trident_control::Evaluation::default();
    truth
        .evaluate(&model.home_m, &nalgebra::Vector2::zeros(), &mut eval)
        .unwrap();
    let f = &o.response.frequencies_hz;
    let heavy = o.model.with_plant_mass(eval.mass);
    let heavy = heavy.responses(InjectionInput::Reference, TaskAxis::X, f);
    let ideal_loop = LoopModel::new(
        &model,
        &ControllerConfig::new(ControllerGains::CT_PAPER),
        model.home_m,
        PERIOD_S,
        0,
        VelocityModel::Exact,
        0.0,
    )
    .unwrap()
    .with_plant_mass(eval.mass);
    let naive = ideal_loop.responses(InjectionInput::Reference, TaskAxis::X, f);
    let high = gaps(&o.response, &o.predicted, 20.0, 50.0);
    let high_heavy = gaps(&o.response, &heavy, 20.0, 50.0);
    let high_naive = gaps(&o.response, &naive, 20.0, 50.0);
    println!(
        "paper, 20–50 Hz: model {high:?}\n  on the true mass {high_heavy:?}\n  without delay and differencing {high_naive:?}"
    );
    assert!(high_heavy.db < high.db, "{high_heavy:?} {high:?}");
    assert!(
        high_heavy.deg < high_naive.deg,
        "{high_heavy:?} {high_naive:?}"
    );
    // The default request passes the check on y too (the model, with its resonance near
    // 30 Hz, predicts more torque than the heavier plant takes: on the safe side).
    let plant = PlantConfig::preset("paper").unwrap();
    let path = InjectionPath::new(
        model.home_m,
        InjectionInput::Reference,
        TaskAxis::Y,
        ExcitationSignal::default(),
    )
    .unwrap();
    let loop_model = LoopModel::for_injection(
        &model,
        &ControllerConfig::new(ControllerGains::CT_PAPER),
        &path,
        PERIOD_S,
        plant.actuation.delay_cycles,
        VelocityModel::of(&plant, &ExperimentConfig::default().estimator),
    )
    .unwrap();
    let p = frequency::check(
        &model,
        &path,
        &loop_model,
        &PathLimits::with_margins(robot.margins()),
    )
    .unwrap();
    println!(
        "paper, default on y: predicted peak torque {:.2?} N·m",
        p.peak_torque_nm
    );
}

/// Force injection on the ideal plant: x/d [m/N] against the model.
#[test]
fn force_injection_matches_the_disturbance_model() {
    let o = measure(
        "ideal",
        InjectionInput::Force,
        TaskAxis::Y,
        ExcitationSignal::default_for(InjectionInput::Force),
        20,
    );
    let g = gaps(&o.response, &o.predicted, 0.5, 50.0);
    println!("ideal, force on y: {g:?}");
    assert!(g.db < 1.0 && g.deg < 5.0, "{g:?}");
    assert!(g.share == 1.0, "{g:?}");
    // Low frequency: the compliance of the loop, K⁻¹ on the diagonal.
    let k_inv = o.model.stiffness().try_inverse().unwrap();
    let low = o.response.response[0];
    assert!(
        (low.norm() / k_inv[(1, 1)] - 1.0).abs() < 0.05,
        "{low} vs {}",
        k_inv[(1, 1)]
    );
}

/// Regression: one short sweep (1–20 Hz in 5 s) was cut into a single 4 s segment, so the last
/// second of the sweep (about 11–20 Hz) lay outside every segment, and the estimate there was
/// the ratio of two leaked powers — +40 dB — with γ² = 1 by construction. Now at least three
/// overlapping segments cover the record and the whole band is measured.
#[test]
fn a_short_single_sweep_is_covered_by_its_segments_to_the_end_of_the_band() {
    let signal = ExcitationSignal {
        f_min_hz: 1.0,
        f_max_hz: 20.0,
        duration_s: 5.0,
        averages: 1,
        ..ExcitationSignal::default()
    };
    let o = measure("ideal", InjectionInput::Reference, TaskAxis::X, signal, 12);
    assert!(o.response.segments >= 3, "{} segments", o.response.segments);
    let g = gaps(&o.response, &o.predicted, 1.0, 20.0);
    println!("one 5 s sweep: {g:?}");
    // Short and with few segments: looser than the defaults' 1 dB / 5°, but no +40 dB.
    for i in 0..o.response.frequencies_hz.len() {
        let ratio = o.response.response[i] / o.predicted[i];
        assert!(
            (20.0 * ratio.norm().log10()).abs() < 3.0,
            "{} Hz: {} dB off the model",
            o.response.frequencies_hz[i],
            20.0 * ratio.norm().log10()
        );
    }
}
