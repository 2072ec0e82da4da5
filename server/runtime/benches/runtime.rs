//! The runtime's per-cycle costs: one whole loop cycle (drive simulation included), one
//! sample published into the ring, and what recording a cycle for replay adds: the loop's
//! input record published (`ring_push_loop_input`) and the simulated drive's state written
//! in the word format (`sim_state_to_words`, between cycles while recording).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trident_control::ControllerGains;
use trident_control::{PlantConfig, RobotDescription};
use trident_runtime::ring::broadcast_ring;
use trident_runtime::{Command, LoopInput, RuntimeConfig, Sample, SimDrive, SimRig, Stepper};

fn running_stepper(plant: &str) -> Stepper {
    let mut rig = SimRig::with_plant(
        plant,
        RuntimeConfig::default(),
        ControllerGains::NCT_PAPER_1,
    );
    rig.command(Command::Enable).unwrap();
    rig.stepper.run(5);
    rig.load(trident_runtime::sim_rig::endless_circle(), true)
        .unwrap();
    rig.command(Command::Start).unwrap();
    rig.stepper.run(1000);
    rig.stepper
}

fn bench(c: &mut Criterion) {
    let mut stepper = running_stepper("paper");
    c.bench_function("loop_cycle_paper_plant", |b| b.iter(|| stepper.run(1)));
    let mut stepper = running_stepper("ideal");
    c.bench_function("loop_cycle_ideal_plant", |b| b.iter(|| stepper.run(1)));
    let (mut writer, _reader) = broadcast_ring::<Sample>(16_384);
    let sample = Sample::default();
    c.bench_function("ring_push", |b| b.iter(|| writer.push(black_box(&sample))));
    let (mut inputs, _reader) = broadcast_ring::<LoopInput>(16_384);
    let input = LoopInput::default();
    c.bench_function("ring_push_loop_input", |b| {
        b.iter(|| inputs.push(black_box(&input)))
    });
    let drive = SimDrive::new(
        &RobotDescription::default_robot(),
        &PlantConfig::load("paper").unwrap(),
        0.002,
    )
    .unwrap();
    let mut words = [0u64; trident_runtime::sim_drive::SIM_STATE_WORDS];
    c.bench_function("sim_state_to_words", |b| {
        b.iter(|| trident_runtime::words::to_words(&black_box(&drive).state(7), &mut words))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
