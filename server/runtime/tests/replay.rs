//! Replay through the same loop code: a 20 s session with every kind of command replays bit for
//! bit from the loop's first state and from a state taken mid-session (through CBOR, as a run's
//! header carries it); one flipped bit in one recorded input shows at exactly that cycle; the
//! simulated drive's recorded state re-simulates the session on the plant, identical.

use std::collections::HashMap;

use nalgebra::Vector2;
use trident_control::trajectory::{
    CirclePath, CircleStart, Direction, LinePath, MotionLimits, Trajectory,
};
use trident_control::{
    Controller, ControllerConfig, ControllerGains, PlantConfig, RobotDescription, RobotModel,
};
use trident_runtime::replay::Payload;
use trident_runtime::ring::Record;
use trident_runtime::{
    Command, LoopInput, LoopState, Mode, ReadOutcome, Replica, RingReader, RuntimeConfig, Sample,
    SimDrive, SimRig, SimState, SimStateRecord,
};

/// What a session left: every cycle's inputs and sample, the payloads by ticket, the drive's
/// state before every cycle.
struct Session {
    initial: LoopState,
    inputs: Vec<LoopInput>,
    samples: Vec<Sample>,
    payloads: HashMap<u64, Payload>,
    sim_states: Vec<SimState>,
}

fn drain<T: Record>(reader: &mut RingReader<T>, out: &mut Vec<T>) {
    let mut record = T::default();
    while let ReadOutcome::Record = reader.next(&mut record) {
        out.push(record);
    }
    assert_eq!(reader.lost(), 0, "the test reads every record");
}

fn circle() -> Trajectory {
    Trajectory::Circle(CirclePath::paper_turns(
        2.0,
        Direction::Ccw,
        CircleStart::PAPER_RAMP,
    ))
}

/// Enable, a circle, a gain change mid-run, a trajectory change mid-run, a stop, a jog that
/// ends by losing its heartbeat, an e-stop, a reset, enable and a circle again: 20 s.
fn session() -> Session {
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::load("paper").unwrap();
    let mut rig = SimRig::with_sim_states(
        &robot,
        &plant,
        RuntimeConfig::default(),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        16_384,
    )
    .unwrap();
    let feed = rig.handle.replay_feed();
    let mut input_reader = feed.inputs;
    let mut sample_reader = rig.handle.subscribe();
    let mut state_reader = rig.sim_states.take().unwrap();
    let (mut inputs, mut samples, mut records) = (Vec::new(), Vec::new(), Vec::new());
    macro_rules! collect {
        () => {{
            drain(&mut input_reader, &mut inputs);
            drain(&mut sample_reader, &mut samples);
            drain(&mut state_reader, &mut records);
        }};
    }
    let model = RobotModel::new(&robot);

    rig.command(Command::Enable).unwrap();
    rig.stepper.run_for(0.2);
    rig.load(circle(), true).unwrap();
    rig.command(Command::Start).unwrap();
    rig.stepper.run_for(3.0);
    let other =
        Controller::new(&model, ControllerConfig::new(ControllerGains::NCT_PAPER_2)).unwrap();
    rig.command(Command::SetController(Box::new(other)))
        .unwrap();
    rig.stepper.run_for(2.0);
    let centre = Vector2::from(robot.home_m);
    let line = LinePath::new(
        centre,
        centre + Vector2::new(0.03, 0.02),
        &MotionLimits::PAPER,
    )
    .unwrap();
    let _ = rig.load(Trajectory::Line(line), true);
    rig.stepper.run_for(2.0);
    rig.handle.request_stop();
    rig.stepper.run_for(1.5);
    collect!();
    for _ in 0..20 {
        rig.command(Command::Jog {
            velocity_m_s: Vector2::new(0.02, -0.01),
        })
        .unwrap();
        rig.stepper.run(9);
    }
    rig.stepper.run_for(1.5);
    rig.handle.request_estop();
    rig.stepper.run_for(0.5);
    assert_eq!(rig.stepper.mode(), Mode::EStop);
    rig.command(Command::Reset).unwrap();
    rig.stepper.run_for(0.2);
    rig.command(Command::Enable).unwrap();
    rig.stepper.run_for(0.2);
    rig.load(circle(), true).unwrap();
    rig.command(Command::Start).unwrap();
    collect!();
    let so_far = samples.len() as f64 * 0.002;
    rig.stepper.run_for(20.0 - so_far);
    collect!();

    let mut payloads = HashMap::new();
    for input in &inputs {
        for c in input.commands() {
            if let Some(p) = feed.journal.take(c.ticket) {
                payloads.insert(c.ticket, p);
            }
        }
    }
    Session {
        initial: feed.initial,
        inputs,
        samples,
        payloads,
        sim_states: records.iter().map(|r| r.state().unwrap()).collect(),
    }
}

/// Replay `inputs` from `state` through a replica; the first cycle whose sample differs from
/// `samples`' (matched by cycle), and how many cycles ran.
fn replay(
    replica: &mut Replica,
    inputs: &[LoopInput],
    samples: &[Sample],
    payloads: &HashMap<u64, Payload>,
) -> (Option<u64>, usize) {
    let mut first = None;
    for (input, recorded) in inputs.iter().zip(samples) {
        assert_eq!(input.cycle, recorded.seq);
        let stepped = replica
            .step(input, &mut |c| payloads.get(&c.ticket).cloned(), None)
            .unwrap();
        if first.is_none() && stepped.sample.to_words() != recorded.to_words() {
            first = Some(input.cycle);
        }
    }
    (first, inputs.len())
}

#[test]
fn a_twenty_second_session_with_every_command_replays_bit_for_bit() {
    let s = session();
    assert_eq!(s.inputs.len(), s.samples.len());
    assert!(s.samples.len() >= 9_900, "{} cycles", s.samples.len());
    let kinds: Vec<&str> = s
        .inputs
        .iter()
        .flat_map(|i| i.commands().iter().map(|c| c.kind.name()))
        .collect();
    for kind in ["enable", "load", "start", "set-controller", "jog", "reset"] {
        assert!(kinds.contains(&kind), "the session sends {kind}: {kinds:?}");
    }
    assert!(s.inputs.iter().any(|i| i.estop_ticket > 0));
    assert!(s.samples.iter().any(|x| x.mode == Mode::Jogging));
    assert!(s.samples.iter().any(|x| x.gains_version == 2));
    assert!(s.samples.iter().any(|x| x.trajectory_version >= 2));

    let mut replica = Replica::new(s.initial.clone());
    let (first, cycles) = replay(&mut replica, &s.inputs, &s.samples, &s.payloads);
    assert_eq!(first, None, "0 mismatches over {cycles} cycles");
}

#[test]
fn one_flipped_bit_in_one_recorded_input_shows_at_exactly_that_cycle() {
    let s = session();
    let k = 4_321;
    let mut inputs = s.inputs.clone();
    let a = &mut inputs[k].feedback.angles_rad[1];
    *a = f64::from_bits(a.to_bits() ^ 1);
    let mut replica = Replica::new(s.initial.clone());
    let (first, _) = replay(&mut replica, &inputs, &s.samples, &s.payloads);
    assert_eq!(first, Some(inputs[k].cycle));
}

#[test]
fn a_state_taken_mid_session_replays_the_rest_through_cbor() {
    let s = session();
    let k = 6_000;
    let mut replica = Replica::new(s.initial.clone());
    let (first, _) = replay(&mut replica, &s.inputs[..k], &s.samples[..k], &s.payloads);
    assert_eq!(first, None);
    let mut bytes = Vec::new();
    ciborium::into_writer(&replica.state(), &mut bytes).unwrap();
    let state: LoopState = ciborium::from_reader(bytes.as_slice()).unwrap();
    assert_eq!(state.next_cycle(), s.inputs[k].cycle);
    let mut resumed = Replica::new(state);
    let (first, cycles) = replay(&mut resumed, &s.inputs[k..], &s.samples[k..], &s.payloads);
    assert_eq!(first, None, "0 mismatches over the last {cycles} cycles");
}

#[test]
fn the_simulated_drives_state_re_simulates_the_session_on_the_plant() {
    let s = session();
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::load("paper").unwrap();
    let k = 2_000;
    let mut replica = Replica::new(s.initial.clone());
    replay(&mut replica, &s.inputs[..k], &s.samples[..k], &s.payloads);
    let sim = s
        .sim_states
        .iter()
        .find(|x| x.before_cycle == s.inputs[k].cycle)
        .unwrap()
        .clone();
    let drive = SimDrive::resume(&robot, &plant, 0.002, sim).unwrap();
    let mut what_if = Replica::with_drive(replica.state(), Box::new(drive));
    let (first, cycles) = replay(&mut what_if, &s.inputs[k..], &s.samples[k..], &s.payloads);
    assert_eq!(first, None, "identical over {cycles} cycles");
}

#[test]
fn the_simulated_drive_state_fits_its_ring_slot() {
    let robot = RobotDescription::default_robot();
    for plant in ["ideal", "paper", "asymmetric"] {
        let plant = PlantConfig::load(plant).unwrap();
        let drive = SimDrive::new(&robot, &plant, 0.002).unwrap();
        let n = trident_runtime::words::word_count(&drive.state(0)).unwrap();
        assert!(n <= SimStateRecord::WORDS, "{n} words");
    }
}

#[test]
fn a_drive_request_the_record_lacks_is_reported_at_its_cycle() {
    let s = session();
    let k = s
        .inputs
        .iter()
        .position(|i| i.request_count > 0)
        .expect("the session enables the drive");
    let mut inputs = s.inputs.clone();
    inputs[k].request_count = 0;
    let mut replica = Replica::new(s.initial.clone());
    let mut first = None;
    for input in &inputs {
        let stepped = replica
            .step(input, &mut |c| s.payloads.get(&c.ticket).cloned(), None)
            .unwrap();
        if first.is_none() && stepped.calls_differ(input).is_some() {
            first = Some(input.cycle);
        }
    }
    assert_eq!(first, Some(inputs[k].cycle));
}
