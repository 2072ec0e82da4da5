//! The runtime's per-cycle costs: one whole loop cycle (drive simulation included) and one
//! sample published into the ring.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trident_control::ControllerGains;
use trident_runtime::ring::broadcast_ring;
use trident_runtime::{Command, RuntimeConfig, Sample, SimRig, Stepper};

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
}

criterion_group!(benches, bench);
criterion_main!(benches);
