//! Per-cycle costs, and the dynamic identification's fit of 20 s at 500 Hz (target: under
//! 2 s): `cargo bench -p trident-control --bench control`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector2;
use trident_control::experiment::{self, ExperimentConfig};
use trident_control::trajectory::{LinePath, Trajectory};
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, MeasuredState,
    PlantConfig, RobotDescription, RobotModel,
};

fn input(trajectory: &Trajectory) -> ControlInput {
    let reference = trajectory.sample(0.2);
    ControlInput {
        reference,
        measured: MeasuredState {
            position_m: reference.position_m + Vector2::new(1e-4, -2e-4),
            velocity_m_s: reference.velocity_m_s + Vector2::new(1e-3, 2e-3),
        },
    }
}

fn benches(c: &mut Criterion) {
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let line = Trajectory::Line(LinePath::paper());
    let input = input(&line);
    for (id, gains) in [
        ("nct_update", ControllerGains::NCT_PAPER_1),
        ("ct_update", ControllerGains::CT_PAPER),
    ] {
        let mut controller = Controller::new(&model, ControllerConfig::new(gains)).unwrap();
        let mut out = ControlOutput::default();
        c.bench_function(id, |b| {
            b.iter(|| black_box(controller.update(black_box(&input), &mut out)))
        });
    }
    let mut t = 0.0;
    c.bench_function("scurve_sample", |b| {
        b.iter(|| {
            t = if t > 0.403 { 0.0 } else { t + 1.3e-3 };
            black_box(line.sample(black_box(t)))
        })
    });
    let plant = PlantConfig::preset("paper").unwrap();
    let config = ExperimentConfig::default();
    c.bench_function("paper_line_closed_loop", |b| {
        b.iter(|| {
            experiment::run(
                &robot,
                &plant,
                ControllerConfig::new(ControllerGains::NCT_PAPER_1),
                black_box(&line),
                &config,
            )
            .unwrap()
        })
    });
}

/// The fit of a 20 s excitation recorded at 500 Hz on the asymmetric plant (10 000 cycles, four
/// torque delays tried), and the excitation's design.
fn identification(c: &mut Criterion) {
    use trident_control::identification::Recording;
    use trident_control::inertial::excitation::{ExcitationConfig, design_excitation};
    use trident_control::inertial::fit::{DynamicFitConfig, fit_dynamics};
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let designed = design_excitation(&model, &ExcitationConfig::default()).unwrap();
    let run = experiment::run(
        &robot,
        &PlantConfig::preset("asymmetric").unwrap(),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        &Trajectory::Fourier(designed.path),
        &ExperimentConfig::default(),
    )
    .unwrap();
    let recording = [Recording::of_run(&run.samples)];
    let mut group = c.benchmark_group("identification");
    group.sample_size(10);
    group.bench_function("fit_dynamics_20s_500hz", |b| {
        b.iter(|| {
            fit_dynamics(
                &model.dynamics.mechanism,
                black_box(&recording),
                &model.dynamics,
                &DynamicFitConfig::default(),
            )
            .unwrap()
        })
    });
    group.bench_function("design_excitation", |b| {
        b.iter(|| design_excitation(&model, black_box(&ExcitationConfig::default())).unwrap())
    });
    group.finish();
}

criterion_group!(control, benches, identification);
criterion_main!(control);
