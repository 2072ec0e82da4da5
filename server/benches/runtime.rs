//! The runtime's per-cycle costs: one whole loop cycle (drive simulation included) and one
//! sample published into the ring.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector2;
use std::hint::black_box;
use trident::runtime::ring::broadcast_ring;
use trident::runtime::{
    self, Command, LoadedTrajectory, RuntimeConfig, Sample, SimDrive, Stepper, VirtualClock,
};
use trident_control::trajectory::{CirclePath, CircleStart, Direction, Trajectory};
use trident_control::{ControllerConfig, ControllerGains, PlantConfig, RobotDescription};

fn running_stepper(plant: &str) -> Stepper {
    let robot = RobotDescription::default_robot();
    let clock = VirtualClock::new();
    let config = RuntimeConfig::default();
    let drive = SimDrive::new(
        &robot,
        &PlantConfig::preset(plant).unwrap(),
        config.period_s,
    )
    .unwrap()
    .with_virtual_time(clock.clone());
    let (control_loop, handle) = runtime::build(
        config,
        &robot,
        Box::new(drive),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
    )
    .unwrap();
    let mut stepper = Stepper::new(control_loop, &handle, clock);
    handle.send(Command::Enable).unwrap();
    stepper.run(5);
    handle
        .send(Command::Load(Box::new(LoadedTrajectory {
            // Many turns, so that every measured cycle runs on the circle.
            trajectory: Trajectory::Circle(
                CirclePath::new(
                    Vector2::new(0.29, 0.25),
                    Vector2::new(0.29, 0.31),
                    0.5,
                    1000.0,
                    Direction::Ccw,
                    CircleStart::Ramp {
                        max_acceleration: 10.0,
                        max_jerk: 400.0,
                    },
                )
                .unwrap(),
            ),
            approach: true,
        })))
        .unwrap();
    handle.send(Command::Start).unwrap();
    stepper.run(1000);
    stepper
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
