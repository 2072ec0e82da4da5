//! The control loop's cycle neither allocates nor frees: a counting global allocator watches
//! thousands of cycles that run a trajectory, take commands (a controller switch, a blended
//! trajectory replacement, a stop, a jog), and latch a fault.

use nalgebra::Vector2;
use trident_alloc_count::{Counting, calls};
use trident_control::trajectory::{CirclePath, CircleStart, Direction, Trajectory};
use trident_control::{Controller, ControllerConfig, ControllerGains};
use trident_runtime::{Command, Mode, SimRig, Stepper};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Run `n` cycles and return how many allocator calls they made.
fn counted(stepper: &mut Stepper, n: usize) -> u64 {
    let before = calls();
    stepper.run(n);
    calls() - before
}

#[test]
fn control_cycles_neither_allocate_nor_free() {
    let SimRig {
        handle,
        mut stepper,
        faults,
        ..
    } = SimRig::paper(ControllerGains::CT_PAPER);
    let send = |c: Command| handle.send(c).unwrap();
    // Planning and validation run on the caller's side (and may allocate there).
    let plan = |t: Trajectory| Command::Load(Box::new(handle.plan(t, true).unwrap().loaded));

    send(Command::Enable);
    assert_eq!(counted(&mut stepper, 10), 0, "enable and hold");
    let load = plan(Trajectory::Circle(CirclePath::paper()));
    send(load);
    send(Command::Start);
    assert_eq!(counted(&mut stepper, 600), 0, "approach and circle");
    assert_eq!(stepper.mode(), Mode::Running);

    // A controller switch (bumpless transfer) and a trajectory replacement (blend) at once.
    let model = handle.model();
    let nct = Controller::new(model, ControllerConfig::new(ControllerGains::NCT_PAPER_1)).unwrap();
    send(Command::SetController(Box::new(nct)));
    let other = CirclePath::new(
        Vector2::new(0.29, 0.25),
        Vector2::new(0.32, 0.25),
        0.3,
        2.0,
        Direction::Cw,
        CircleStart::Step,
    )
    .unwrap();
    let load = plan(Trajectory::Circle(other));
    send(load);
    assert_eq!(counted(&mut stepper, 300), 0, "transfer and blend");
    send(Command::Stop);
    assert_eq!(counted(&mut stepper, 300), 0, "stop");
    assert_eq!(stepper.mode(), Mode::Enabled);

    for _ in 0..20 {
        send(Command::Jog {
            velocity_m_s: Vector2::new(0.0, 0.05),
        });
        assert_eq!(counted(&mut stepper, 10), 0, "jog");
    }
    assert_eq!(
        counted(&mut stepper, 300),
        0,
        "jog stops without heartbeats"
    );

    faults.set_nan_feedback(true);
    assert_eq!(counted(&mut stepper, 50), 0, "fault");
    assert_eq!(stepper.mode(), Mode::Fault);
    // What the loop handed back is dropped here, off the control thread.
    handle.collect_garbage();
}

#[test]
fn the_simulated_drive_publishing_its_state_every_cycle_allocates_nothing() {
    use trident_control::{PlantConfig, RobotDescription};
    let mut rig = SimRig::with_sim_states(
        &RobotDescription::default_robot(),
        &PlantConfig::load("paper").unwrap(),
        trident_runtime::RuntimeConfig::default(),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        64,
    )
    .unwrap();
    let states = rig.sim_states.take().unwrap();
    rig.handle.send(Command::Enable).unwrap();
    assert_eq!(counted(&mut rig.stepper, 10), 0, "enable and hold");
    let load = Command::Load(Box::new(
        rig.handle
            .plan(Trajectory::Circle(CirclePath::paper()), true)
            .unwrap()
            .loaded,
    ));
    rig.handle.send(load).unwrap();
    rig.handle.send(Command::Start).unwrap();
    assert_eq!(
        counted(&mut rig.stepper, 600),
        0,
        "a circle, the state published"
    );
    assert!(states.published() >= 610, "{} states", states.published());
}
