//! The real-time runtime on a virtual clock (deterministic, as fast as possible), plus one
//! wall-clock run of the real thread.

use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Vector2, Vector3};
use trident_control::experiment::{self, ExperimentConfig};
use trident_control::trajectory::{CirclePath, CircleStart, Direction, LinePath, Trajectory};
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, MeasuredState,
    PlantConfig, Reference, RobotDescription, RobotModel,
};
use trident_runtime::sample::flags;
use trident_runtime::{
    self as runtime, Answer, Command, CommandError, FaultInjector, FaultKind, Mode, MonotonicClock,
    ReadOutcome, Refusal, RingReader, Runtime, RuntimeConfig, RuntimeHandle, SIM_WATCHDOG, Sample,
    SimDrive, SimDriveConfig, SimRig, StartAwayReason, Stepper, VirtualClock,
};

struct Rig {
    handle: RuntimeHandle,
    stepper: Stepper,
    faults: Arc<FaultInjector>,
    reader: RingReader<Sample>,
    samples: Vec<Sample>,
    config: RuntimeConfig,
}

impl Rig {
    fn new(plant: &str, config: RuntimeConfig, gains: ControllerGains) -> Self {
        Self::with_sim_drive(plant, config, gains, SimDriveConfig::default())
    }

    /// The same with the simulated drive's own settings `sim` (its watchdog).
    fn with_sim_drive(
        plant: &str,
        config: RuntimeConfig,
        gains: ControllerGains,
        sim: SimDriveConfig,
    ) -> Self {
        Self::with_plant_config(PlantConfig::load(plant).unwrap(), config, gains, sim)
    }

    /// The same on the plant `plant`.
    fn with_plant_config(
        plant: PlantConfig,
        config: RuntimeConfig,
        gains: ControllerGains,
        sim: SimDriveConfig,
    ) -> Self {
        let SimRig {
            handle,
            stepper,
            faults,
            ..
        } = SimRig::with_sim_drive(
            &RobotDescription::default_robot(),
            &plant,
            config,
            ControllerConfig::new(gains),
            sim,
        )
        .unwrap();
        let reader = handle.subscribe();
        Self {
            handle,
            stepper,
            faults,
            reader,
            samples: Vec::new(),
            config,
        }
    }

    fn paper(gains: ControllerGains) -> Self {
        Self::new("paper", RuntimeConfig::default(), gains)
    }

    /// Run `n` cycles and collect their samples.
    fn run(&mut self, n: usize) {
        self.stepper.run(n);
        self.collect();
    }

    fn collect(&mut self) {
        let mut s = Sample::default();
        while self.reader.next(&mut s) == ReadOutcome::Record {
            self.samples.push(s);
        }
        assert_eq!(self.reader.lost(), 0, "the test reader fell behind");
    }

    /// Send, run one cycle, return the answer.
    fn cmd(&mut self, command: Command) -> Answer {
        let pending = self.handle.send(command).unwrap();
        self.run(1);
        pending.try_answer().expect("answered within the cycle")
    }

    fn last(&self) -> Sample {
        *self.samples.last().expect("a sample")
    }

    /// Run until `done` holds for the last sample, at most `max_s` of control time.
    fn run_until(&mut self, max_s: f64, done: impl Fn(&Sample) -> bool) -> f64 {
        let cycles = (max_s / self.config.period_s) as usize;
        for _ in 0..cycles {
            self.run(1);
            if done(&self.last()) {
                return self.last().time_s;
            }
        }
        panic!(
            "condition not reached in {max_s} s; last sample {:?}",
            self.last()
        );
    }

    fn enable(&mut self) {
        assert_eq!(self.cmd(Command::Enable), Answer::Accepted(0));
        self.run_until(0.1, |s| s.mode == Mode::Enabled);
    }

    /// Enable, load `trajectory` with an approach, start, and wait until the approach is over.
    fn start_on_path(&mut self, trajectory: Trajectory) {
        self.enable();
        self.handle_load(trajectory, true);
        assert!(matches!(self.cmd(Command::Start), Answer::Accepted(_)));
        self.run_until(5.0, |s| s.flags & flags::APPROACH == 0);
    }

    /// Plan on the caller's side (validated, from where the robot is now), then load.
    fn handle_load(&mut self, trajectory: Trajectory, approach: bool) -> Answer {
        let planned = self.handle.plan(trajectory, approach).unwrap();
        self.cmd(Command::Load(Box::new(planned.loaded)))
    }
}

fn circle() -> Trajectory {
    Trajectory::Circle(CirclePath::paper())
}

fn max_abs(samples: &[Sample], f: impl Fn(&Sample) -> f64) -> f64 {
    samples.iter().map(|s| f(s).abs()).fold(0.0, f64::max)
}

fn rms(samples: &[Sample], f: impl Fn(&Sample) -> f64) -> f64 {
    (samples.iter().map(|s| f(s).powi(2)).sum::<f64>() / samples.len() as f64).sqrt()
}

#[test]
fn the_robot_starts_disabled_at_home_and_enables_holding_there() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.run(5);
    let s = rig.last();
    assert_eq!(s.mode, Mode::Disabled);
    assert!((s.position_m - Vector2::new(0.29, 0.25)).norm() < 1e-5);
    assert_eq!(s.torque_nm, Vector3::zeros());
    rig.enable();
    rig.run(500);
    let s = rig.last();
    assert_eq!(s.mode, Mode::Enabled);
    assert!(
        s.error_m.norm() < 1e-4,
        "holding error {}",
        s.error_m.norm()
    );
    assert!(s.flags & flags::TORQUE_ON != 0);
}

/// The paper's circle through the runtime gives the same tracking as the offline experiment
/// (a second method over the same plant and controller).
#[test]
fn a_trajectory_runs_to_completion_with_the_offline_metrics() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    let path_start = rig.samples.len();
    let done = rig.run_until(3.0, |s| s.mode == Mode::Enabled);
    let on_path: Vec<Sample> = rig.samples[path_start..]
        .iter()
        .filter(|s| s.mode == Mode::Running)
        .copied()
        .collect();
    assert!(done > 0.0);
    let offline = experiment::run(
        &RobotDescription::default_robot(),
        &PlantConfig::preset("paper").unwrap(),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        &circle(),
        &ExperimentConfig::default(),
    )
    .unwrap()
    .metrics;
    let duration = CirclePath::paper().duration_s();
    assert!(
        (on_path.len() as f64 * 0.002 - duration).abs() < 0.01,
        "{} cycles on the path for {duration} s",
        on_path.len()
    );
    for axis in 0..2 {
        let max = max_abs(&on_path, |s| s.error_m[axis]);
        let r = rms(&on_path, |s| s.error_m[axis]);
        let (offline_max, offline_rms) = (offline.max_error_m[axis], offline.rms_error_m[axis]);
        assert!(max < 1e-3, "axis {axis}: max {max}");
        assert!(
            (max / offline_max - 1.0).abs() < 0.3,
            "axis {axis}: max {max} vs offline {offline_max}"
        );
        assert!(
            (r / offline_rms - 1.0).abs() < 0.2,
            "axis {axis}: rms {r} vs offline {offline_rms}"
        );
    }
    // It holds the circle's end afterwards.
    let end = CirclePath::paper().sample(duration).position_m;
    assert!((rig.last().reference_m - end).norm() < 1e-9);
    // Every cycle is there, numbered without gaps.
    for (k, s) in rig.samples.iter().enumerate() {
        assert_eq!(s.seq, k as u64);
    }
}

#[test]
fn stop_reaches_standstill_within_its_planned_time_and_distance() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.run(200);
    let before = rig.last();
    let speed = before.reference_velocity_m_s.norm();
    assert!(speed > 0.45, "at speed: {speed}");
    let plan = runtime::motion::brake_plan(speed, &rig.config.stop);
    assert_eq!(rig.cmd(Command::Stop), Answer::Accepted(0));
    assert_eq!(rig.last().mode, Mode::Stopping);
    let stop_index = rig.samples.len() - 1;
    let stopped_at = rig.run_until(1.0, |s| s.mode == Mode::Enabled);
    let elapsed = stopped_at - before.time_s;
    assert!(
        elapsed <= plan.duration_s + 0.05,
        "standstill after {elapsed} s, planned {}",
        plan.duration_s
    );
    assert!(elapsed <= rig.config.stop.time_limit_s);
    let path: f64 = rig.samples[stop_index..]
        .windows(2)
        .map(|w| (w[1].reference_m - w[0].reference_m).norm())
        .sum();
    assert!(path <= plan.distance_m + 1e-3, "{path} vs {plan:?}");
    let travelled = (rig.last().position_m - before.position_m).norm();
    assert!(
        travelled <= plan.distance_m + 2e-3,
        "robot moved {travelled} m"
    );
    // Deceleration stayed within the configured limit (plus the path's own curvature).
    let peak_decel = rig.samples[stop_index..]
        .iter()
        .map(|s| s.reference_acceleration_m_s2.norm())
        .fold(0.0, f64::max);
    assert!(
        peak_decel < rig.config.stop.deceleration_m_s2 + 5.0,
        "{peak_decel}"
    );
    rig.run(100);
    assert_eq!(rig.last().mode, Mode::Enabled);
    assert!(rig.last().velocity_m_s.norm() < 0.01);
}

#[test]
fn estop_gives_zero_torque_on_the_very_next_cycle() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.run(100);
    assert!(rig.last().torque_nm.norm() > 0.1);
    assert_eq!(rig.cmd(Command::EStop), Answer::Accepted(0));
    let s = rig.last();
    assert_eq!(s.mode, Mode::EStop);
    assert_eq!(s.torque_nm, Vector3::zeros());
    rig.run(50);
    assert!(
        rig.samples
            .iter()
            .rev()
            .take(50)
            .all(|s| s.torque_nm == Vector3::zeros())
    );
    // Latched: enabling is refused until a reset.
    assert_eq!(
        rig.cmd(Command::Enable),
        Answer::Refused(Refusal::NotAllowed { mode: Mode::EStop })
    );
}

/// Seen from the dashboard: after the simulated robot ran off, a `drive` fault 0xFF01 latched
/// and Reset answered ok while the mode stayed `fault` (the drive cleared its code, the plant
/// was still gone, the next read faulted again). A reset now puts the simulated arm back at
/// home at rest, and the robot stays disabled and can be enabled again.
#[test]
fn regression_reset_after_the_plant_ran_off_answers_ok_and_stays_in_fault() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.run(5);
    // Torque off and a shove far beyond the actuators: the arm leaves the workspace.
    rig.faults.set_external_force(Vector2::new(2000.0, 0.0));
    rig.run(200);
    let s = rig.last();
    assert_eq!(s.mode, Mode::Fault, "the plant ran off");
    assert_eq!(s.fault, FaultKind::Drive);
    rig.faults.set_external_force(Vector2::zeros());
    assert_eq!(rig.cmd(Command::Reset), Answer::Accepted(0));
    rig.run(100);
    let s = rig.last();
    assert_eq!(s.mode, Mode::Disabled, "the reset held: {:?}", s.fault);
    assert!((s.position_m - Vector2::new(0.29, 0.25)).norm() < 1e-3);
    rig.enable();
    rig.run(200);
    assert_eq!(rig.last().mode, Mode::Enabled);
}

#[test]
fn reset_leads_to_disabled_and_start_without_enable_is_refused() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.cmd(Command::EStop);
    assert_eq!(rig.cmd(Command::Reset), Answer::Accepted(0));
    assert_eq!(rig.last().mode, Mode::Disabled);
    rig.run(100);
    assert_eq!(
        rig.last().mode,
        Mode::Disabled,
        "a reset never starts motion"
    );
    assert_eq!(
        rig.cmd(Command::Start),
        Answer::Refused(Refusal::NotEnabled {
            mode: Mode::Disabled
        })
    );
    // Resetting when nothing is latched is harmless; while enabled it is refused.
    assert_eq!(rig.cmd(Command::Reset), Answer::Accepted(0));
    rig.enable();
    assert_eq!(
        rig.cmd(Command::Reset),
        Answer::Refused(Refusal::NotAllowed {
            mode: Mode::Enabled
        })
    );
}

#[test]
fn a_path_that_starts_away_is_refused_without_an_approach() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.enable();
    let line = Trajectory::Line(LinePath::paper());
    let err = rig.handle.plan(line.clone(), false).unwrap_err();
    assert!(
        matches!(err, CommandError::Refused(Refusal::StartAway { distance_m, cause: StartAwayReason::NoApproach }) if (distance_m - 0.0922).abs() < 1e-3),
        "{err:?}"
    );
    // The loop checks it too, whatever the caller did.
    let answer = rig.cmd(Command::Load(Box::new(runtime::LoadedTrajectory {
        trajectory: line.clone(),
        approach: None,
    })));
    assert!(
        matches!(answer, Answer::Refused(Refusal::StartAway { .. })),
        "{answer:?}"
    );
    assert_eq!(
        rig.cmd(Command::Start),
        Answer::Refused(Refusal::NoTrajectory)
    );
    assert!(matches!(rig.handle_load(line, true), Answer::Accepted(1)));
}

/// The approach move that runs is the one validated: load (planned from the hold position),
/// jog 3 cm, Start. It used to be planned again in the loop from wherever the robot was, never
/// validated, and a failed plan became a step in the reference.
#[test]
fn regression_load_jog_3cm_start_runs_no_unvalidated_approach() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.enable();
    assert!(matches!(
        rig.handle_load(Trajectory::Line(LinePath::paper()), true),
        Answer::Accepted(1)
    ));
    // Jog 3 cm in +y at 0.1 m/s, then let the jog brake to a stop.
    let before = rig.last().reference_m;
    while (rig.last().reference_m - before).norm() < 0.03 {
        rig.cmd(Command::Jog {
            velocity_m_s: Vector2::new(0.0, 0.1),
        });
        rig.run(4);
    }
    rig.run_until(2.0, |s| s.mode == Mode::Enabled);
    let held = rig.last().reference_m;
    let moved = (held - before).norm();
    assert!(moved > 0.03, "jogged {moved} m");
    let answer = rig.cmd(Command::Start);
    let Answer::Refused(Refusal::StartAway { distance_m, cause }) = answer else {
        panic!("Start after a jog must be refused, got {answer:?}");
    };
    assert_eq!(cause, StartAwayReason::MovedSinceLoad);
    assert!((distance_m - moved).abs() < 1e-6, "{distance_m} vs {moved}");
    assert!(answer_text(answer).contains("load it again"));
    // Nothing moved: still holding where the jog ended.
    rig.run(10);
    assert_eq!(rig.last().mode, Mode::Enabled);
    assert!((rig.last().reference_m - held).norm() < 1e-12);
    // Loaded again, the approach is planned from here, and it is exactly what runs.
    let planned = rig
        .handle
        .plan(Trajectory::Line(LinePath::paper()), true)
        .unwrap();
    let approach = planned
        .loaded
        .approach
        .expect("an approach from the jogged position");
    assert!((approach.from_m() - held).norm() < 1e-12);
    assert!(matches!(
        rig.cmd(Command::Load(Box::new(planned.loaded))),
        Answer::Accepted(2)
    ));
    assert!(matches!(rig.cmd(Command::Start), Answer::Accepted(2)));
    let start = rig.samples.len() - 1;
    rig.run_until(5.0, |s| s.flags & flags::APPROACH == 0);
    let t0 = rig.samples[start].time_s;
    for s in &rig.samples[start..rig.samples.len() - 1] {
        let expected = approach.sample(s.time_s - t0);
        assert!(
            (s.reference_m - expected.position_m).norm() < 1e-9,
            "reference off the planned approach at {}",
            s.time_s - t0
        );
    }
}

fn answer_text(answer: Answer) -> String {
    match answer {
        Answer::Refused(r) => r.to_string(),
        Answer::Accepted(v) => format!("accepted {v}"),
    }
}

/// A replacement planned from a reference the robot has long left is refused while running,
/// instead of blending across the gap.
#[test]
fn a_stale_replacement_is_refused_while_running() {
    let config = RuntimeConfig {
        replace_tolerance_m: 0.01,
        ..RuntimeConfig::default()
    };
    let mut rig = Rig::new("paper", config, ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    let planned = rig.handle.plan(circle(), true).unwrap();
    let begins = planned.loaded.begins_at_m();
    // Later the reference is well away from where the replacement was planned to begin.
    rig.run_until(5.0, |s| (s.reference_m - begins).norm() > 0.02);
    let answer = rig.cmd(Command::Load(Box::new(planned.loaded)));
    assert!(
        matches!(
            answer,
            Answer::Refused(Refusal::StartAway {
                cause: StartAwayReason::MovedSinceLoad,
                ..
            })
        ),
        "{answer:?}"
    );
    assert_eq!(rig.last().mode, Mode::Running);
    assert_eq!(rig.last().flags & flags::BLEND, 0);
}

/// Drive writes that fail are counted; the third failed cycle in a row latches the
/// communication fault and takes torque off. Two in a row do not.
#[test]
fn failed_drive_writes_latch_a_communication_fault_after_three_in_a_row() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.faults.fail_writes(2);
    rig.run(20);
    assert_eq!(rig.last().mode, Mode::Running, "two failures are tolerated");
    assert_eq!(rig.handle.stats().drive_write_errors, 2);
    let from = rig.samples.len();
    rig.faults.fail_writes(3);
    rig.run(5);
    let after = &rig.samples[from..];
    let tripped = after
        .iter()
        .position(|s| s.mode == Mode::Fault)
        .expect("a fault");
    assert_eq!(tripped, 2, "the third failed cycle latches");
    assert_eq!(after[tripped].fault, FaultKind::Communication);
    assert_torque_off_at_once(&after[tripped..]);
    assert_eq!(rig.handle.stats().drive_write_errors, 5);
    // The event carries the error's code (1: communication).
    let mut events = rig.handle.subscribe_events();
    let mut e = runtime::Event::default();
    let mut detail = None;
    while events.next(&mut e) == ReadOutcome::Record {
        if let runtime::EventKind::Fault {
            kind, detail: d, ..
        } = e.kind
        {
            assert_eq!(kind, FaultKind::Communication);
            detail = Some(d);
        }
    }
    assert_eq!(detail, Some(1.0));
}

#[test]
fn failed_drive_reads_latch_a_communication_fault_after_three_in_a_row() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.faults.fail_reads(3);
    let from = rig.samples.len();
    rig.run(5);
    let after = &rig.samples[from..];
    assert!(
        after[..2]
            .iter()
            .all(|s| s.mode == Mode::Running && s.flags & flags::STALE != 0)
    );
    assert_eq!(after[2].mode, Mode::Fault);
    assert_eq!(after[2].fault, FaultKind::Communication);
    assert_torque_off_at_once(&after[2..]);
    assert_eq!(rig.handle.stats().drive_read_errors, 3);
}

/// A drive that refuses to enable: the request's error is a fault (torque stays off), the
/// answer says why, and a reset that the drive also refuses keeps the fault latched.
#[test]
fn a_refused_drive_request_latches_a_fault_and_is_answered() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.run(2);
    rig.faults.set_refuse_requests(true);
    let answer = rig.cmd(Command::Enable);
    assert_eq!(answer, Answer::Refused(Refusal::Drive { code: 2 }));
    assert_eq!(rig.last().mode, Mode::Fault);
    assert_eq!(rig.last().fault, FaultKind::Communication);
    assert!(matches!(
        rig.cmd(Command::Reset),
        Answer::Refused(Refusal::Drive { .. })
    ));
    assert_eq!(rig.last().mode, Mode::Fault);
    assert!(rig.handle.stats().drive_request_errors >= 2);
    rig.faults.set_refuse_requests(false);
    assert_eq!(rig.cmd(Command::Reset), Answer::Accepted(0));
    assert_eq!(rig.last().mode, Mode::Disabled);
    rig.enable();
}

/// Injects `inject` once the robot runs the circle; returns the samples from the injection on.
fn run_with_fault(
    inject: impl FnOnce(&FaultInjector),
    config: RuntimeConfig,
    within_s: f64,
    expected: FaultKind,
) -> (Rig, Vec<Sample>, f64) {
    run_with_fault_on(
        SimDriveConfig::default(),
        inject,
        config,
        within_s,
        expected,
    )
}

/// [`run_with_fault`] with the simulated drive's settings `sim`.
fn run_with_fault_on(
    sim: SimDriveConfig,
    inject: impl FnOnce(&FaultInjector),
    config: RuntimeConfig,
    within_s: f64,
    expected: FaultKind,
) -> (Rig, Vec<Sample>, f64) {
    let mut rig = Rig::with_sim_drive("paper", config, ControllerGains::NCT_PAPER_1, sim);
    rig.start_on_path(circle());
    rig.run(100);
    let injected_at = rig.last().time_s;
    let from = rig.samples.len();
    inject(&rig.faults);
    let faulted_at = rig.run_until(within_s, |s| s.mode == Mode::Fault);
    assert_eq!(rig.last().fault, expected, "{:?}", rig.last());
    let after = rig.samples[from..].to_vec();
    (rig, after, faulted_at - injected_at)
}

fn assert_torque_off_at_once(after: &[Sample]) {
    let first = after.iter().position(|s| s.mode == Mode::Fault).unwrap();
    assert_eq!(after[first].torque_nm, Vector3::zeros());
    assert!(after[first].flags & flags::TORQUE_ON == 0);
}

#[test]
fn stale_feedback_faults_within_the_watchdog() {
    let config = RuntimeConfig::default();
    let (_, after, latency) = run_with_fault(
        |f| f.set_stale_feedback(true),
        config,
        0.2,
        FaultKind::StaleFeedback,
    );
    assert!(
        latency <= config.limits.feedback_watchdog_s + 2.0 * config.period_s,
        "{latency}"
    );
    assert_torque_off_at_once(&after);
}

#[test]
fn a_drive_fault_takes_torque_off_in_the_next_cycle() {
    let (rig, after, latency) = run_with_fault(
        |f| f.trigger_drive_fault(0x2310),
        RuntimeConfig::default(),
        0.1,
        FaultKind::Drive,
    );
    assert!(latency <= rig.config.period_s + 1e-9, "{latency}");
    assert_torque_off_at_once(&after);
    let mut events = rig.handle.subscribe_events();
    let mut e = runtime::Event::default();
    let mut fault_detail = None;
    while events.next(&mut e) == ReadOutcome::Record {
        if let runtime::EventKind::Fault { kind, detail, .. } = e.kind {
            fault_detail = Some((kind, detail));
        }
    }
    assert_eq!(fault_detail, Some((FaultKind::Drive, 0x2310 as f64)));
}

#[test]
fn nan_feedback_faults_in_the_same_cycle_with_zero_torque() {
    let (rig, after, latency) = run_with_fault(
        |f| f.set_nan_feedback(true),
        RuntimeConfig::default(),
        0.1,
        FaultKind::NonFinite,
    );
    assert!(latency <= rig.config.period_s + 1e-9, "{latency}");
    assert_torque_off_at_once(&after);
    assert!(
        after
            .iter()
            .all(|s| s.position_m.iter().all(|v| v.is_finite()))
    );
}

#[test]
fn a_frozen_encoder_is_caught_by_the_following_error() {
    let config = RuntimeConfig::default();
    let (_, after, latency) = run_with_fault(
        |f| f.set_frozen_encoder(true),
        config,
        0.5,
        FaultKind::FollowingError,
    );
    // The error passes 3 mm within ~6 ms at 0.5 m/s, then the 20 ms timeout runs.
    assert!(latency < 0.06, "{latency}");
    // Its reaction is a controlled stop, then torque off.
    let first = after.iter().position(|s| s.mode == Mode::Fault).unwrap();
    assert!(after[first].flags & flags::FAULT_STOP != 0);
}

#[test]
fn a_stalled_write_overruns_until_the_overrun_fault() {
    // A stall of 2.5 periods per write makes each cycle late; the robot degrades under the
    // longer effective period, so the overrun limit here is short enough to trip first.
    let mut config = RuntimeConfig::default();
    config.limits.max_consecutive_overruns = 4;
    // Each late cycle leaves 3.5 periods between writes: the drive's watchdog (3 periods by
    // default) would trip first; this test is about the loop's own count.
    let (rig, after, _) = run_with_fault_on(
        SimDriveConfig {
            watchdog_periods: 10,
        },
        |f| f.set_stalled_write(0.005),
        config,
        1.0,
        FaultKind::Overruns,
    );
    let overruns = after.iter().take_while(|s| s.mode != Mode::Fault).count();
    assert!(
        overruns as u32 <= config.limits.max_consecutive_overruns + 2,
        "{overruns} cycles before the fault"
    );
    let stats = rig.handle.stats();
    assert!(stats.overruns > config.limits.max_consecutive_overruns as u64);
    assert!(stats.missed_deadlines >= stats.overruns);
}

#[test]
fn a_clamped_actuator_is_caught() {
    let (_, after, latency) = run_with_fault(
        |f| f.set_clamped_joint(Some(0)),
        RuntimeConfig::default(),
        1.0,
        FaultKind::FollowingError,
    );
    assert!(latency < 0.3, "{latency}");
    assert!(after.iter().any(|s| s.flags & flags::FAULT_STOP != 0));
}

#[test]
fn a_small_external_force_deflects_and_a_large_one_faults() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.enable();
    rig.run(100);
    rig.faults.set_external_force(Vector2::new(20.0, 0.0));
    rig.run(500);
    let s = rig.last();
    assert_eq!(s.mode, Mode::Enabled);
    assert!(s.error_m.x.abs() > 1e-6, "deflected {:?}", s.error_m);
    rig.faults.set_external_force(Vector2::new(800.0, 0.0));
    rig.run_until(1.0, |s| s.mode == Mode::Fault);
    assert!(matches!(
        rig.last().fault,
        FaultKind::FollowingError | FaultKind::TorqueLimit | FaultKind::Workspace
    ));
}

#[test]
fn a_fault_stop_ends_with_torque_off_within_the_stop_time_limit() {
    let (mut rig, _, _) = run_with_fault(
        |f| f.set_frozen_encoder(true),
        RuntimeConfig::default(),
        0.5,
        FaultKind::FollowingError,
    );
    let limit = rig.config.stop.time_limit_s;
    let start = rig.last().time_s;
    let off = rig.run_until(limit + 0.1, |s| s.flags & flags::TORQUE_ON == 0);
    assert!(off - start <= limit + 0.01);
    assert_eq!(rig.last().torque_nm, Vector3::zeros());
    assert_eq!(rig.last().mode, Mode::Fault);
}

/// Every fault event since the rig started: (kind, whether it began a controlled stop).
fn fault_events(rig: &Rig) -> Vec<(FaultKind, bool)> {
    let mut events = rig.handle.subscribe_events();
    let mut e = runtime::Event::default();
    let mut faults = Vec::new();
    while events.next(&mut e) == ReadOutcome::Record {
        if let runtime::EventKind::Fault {
            kind,
            controlled_stop,
            ..
        } = e.kind
        {
            faults.push((kind, controlled_stop));
        }
    }
    faults
}

/// During a controlled fault stop every check used to be skipped: a drive fault, lost
/// communication, stale or non-finite feedback, or a robot the brake did not slow, went
/// unnoticed until the stop's time limit, torque on. Now each ends the stop with torque off
/// within a cycle or two, recorded as a second fault event (no controlled stop) while the first
/// stays latched.
#[test]
fn regression_a_second_fault_during_a_fault_stop_was_ignored() {
    type Inject = fn(&FaultInjector);
    // The first fault: a frozen encoder (the following error's reaction is a controlled stop),
    // or a hard push (the same, from a robot that really moves).
    let frozen: Inject = |f| f.set_frozen_encoder(true);
    let push: Inject = |f| f.set_external_force(Vector2::new(300.0, 0.0));
    let cases: [(&str, Inject, Inject, FaultKind, usize); 5] = [
        (
            "drive fault",
            frozen,
            |f| f.trigger_drive_fault(0x2310),
            FaultKind::Drive,
            2,
        ),
        (
            "stale feedback",
            frozen,
            |f| f.set_stale_feedback(true),
            FaultKind::StaleFeedback,
            30,
        ),
        (
            "lost communication",
            frozen,
            |f| f.fail_reads(50),
            FaultKind::Communication,
            10,
        ),
        (
            "non-finite feedback",
            frozen,
            |f| f.set_nan_feedback(true),
            FaultKind::NonFinite,
            2,
        ),
        (
            "a push the brake cannot hold",
            push,
            |_| {},
            FaultKind::StopTimeout,
            100,
        ),
    ];
    for (name, first, inject, expected, within_cycles) in cases {
        let (mut rig, _, _) = run_with_fault(
            first,
            RuntimeConfig::default(),
            0.5,
            FaultKind::FollowingError,
        );
        let s = rig.last();
        assert!(
            s.flags & flags::FAULT_STOP != 0 && s.flags & flags::TORQUE_ON != 0,
            "{name}: no fault stop to escalate: {s:?}"
        );
        inject(&rig.faults);
        rig.run(within_cycles);
        let s = rig.last();
        assert_eq!(s.torque_nm, Vector3::zeros(), "{name}: {s:?}");
        assert_eq!(s.flags & flags::TORQUE_ON, 0, "{name}");
        assert_eq!(s.mode, Mode::Fault, "{name}");
        assert_eq!(
            s.fault,
            FaultKind::FollowingError,
            "{name}: the first fault stays latched"
        );
        let faults = fault_events(&rig);
        assert_eq!(
            faults.last(),
            Some(&(expected, false)),
            "{name}: {faults:?}"
        );
    }
}

fn torque_of(controller: &mut Controller, s: &Sample) -> Vector3<f64> {
    let input = ControlInput {
        reference: Reference {
            position_m: s.reference_m,
            velocity_m_s: s.reference_velocity_m_s,
            acceleration_m_s2: s.reference_acceleration_m_s2,
            ..Reference::default()
        },
        measured: MeasuredState {
            position_m: s.position_m,
            velocity_m_s: s.velocity_m_s,
        },
    };
    let mut out = ControlOutput::default();
    controller.update(&input, &mut out);
    out.torque_nm
}

/// Every sample's torque is exactly what the gains of its own version compute: changes never
/// mix within a cycle.
#[test]
fn gain_changes_never_mix_within_a_cycle() {
    let config = RuntimeConfig {
        transfer_s: 0.0,
        ..RuntimeConfig::default()
    };
    let mut rig = Rig::new("paper", config, ControllerGains::CT_PAPER);
    rig.start_on_path(circle());
    let model = RobotModel::new(&RobotDescription::default_robot());
    let mut versions = vec![(1u64, ControllerGains::CT_PAPER)];
    let choices = [
        ControllerGains::NCT_PAPER_1,
        ControllerGains::NCT_PAPER_2,
        ControllerGains::CT_PAPER,
    ];
    for k in 0..12 {
        let gains = choices[k % 3];
        let controller = Controller::new(&model, ControllerConfig::new(gains)).unwrap();
        let version = rig.cmd(Command::SetController(Box::new(controller)));
        versions.push((versions.len() as u64 + 1, gains));
        assert_eq!(version, Answer::Accepted(versions.len() as u64));
        rig.run(17 + k);
    }
    let mut controllers: Vec<(u64, Controller)> = versions
        .iter()
        .map(|(v, g)| {
            (
                *v,
                Controller::new(&model, ControllerConfig::new(*g)).unwrap(),
            )
        })
        .collect();
    let mut checked = 0;
    for s in rig
        .samples
        .iter()
        .filter(|s| s.flags & flags::TORQUE_ON != 0)
    {
        let (_, c) = controllers
            .iter_mut()
            .find(|(v, _)| *v == s.gains_version)
            .expect("known version");
        assert_eq!(torque_of(c, s), s.torque_nm, "sample {}", s.seq);
        checked += 1;
    }
    assert!(checked > 300);
    let seen: std::collections::BTreeSet<u64> =
        rig.samples.iter().map(|s| s.gains_version).collect();
    assert!(seen.len() >= 10, "{seen:?}");
}

/// With the default transfer time the switch is bumpless: the torque moves over the transfer
/// instead of stepping.
#[test]
fn controller_switches_are_bumpless() {
    let step_at_switch = |transfer_s: f64| {
        let config = RuntimeConfig {
            transfer_s,
            ..RuntimeConfig::default()
        };
        let mut rig = Rig::new("paper", config, ControllerGains::CT_PAPER);
        rig.start_on_path(circle());
        rig.run(200);
        let controller = Controller::new(
            rig.handle.model(),
            ControllerConfig::new(ControllerGains::default_for(
                trident_control::ControllerKind::Pd,
            )),
        )
        .unwrap();
        let answer = rig.cmd(Command::SetController(Box::new(controller)));
        assert_eq!(answer, Answer::Accepted(2));
        rig.run(30);
        let n = rig.samples.len();
        let w = &rig.samples[n - 32..];
        let steps: Vec<f64> = w
            .windows(2)
            .map(|p| (p[1].torque_nm - p[0].torque_nm).amax())
            .collect();
        let transferred = w.iter().filter(|s| s.flags & flags::TRANSFER != 0).count();
        (steps.iter().cloned().fold(0.0, f64::max), transferred)
    };
    let (abrupt, none) = step_at_switch(0.0);
    let (smooth, transfer_cycles) = step_at_switch(0.02);
    assert_eq!(none, 0);
    assert_eq!(transfer_cycles, 10);
    assert!(
        smooth < abrupt / 3.0,
        "largest torque step {smooth} vs {abrupt} N·m"
    );
}

#[test]
fn losing_jog_heartbeats_stops_the_robot() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.enable();
    let v = Vector2::new(0.1, 0.0);
    let mut last_heartbeat = 0.0;
    for k in 0..25 {
        let pending = rig.handle.send(Command::Jog { velocity_m_s: v }).unwrap();
        rig.run(1);
        assert_eq!(
            pending.try_answer(),
            Some(Answer::Accepted(0)),
            "heartbeat {k}"
        );
        last_heartbeat = rig.last().time_s;
        rig.run(9);
    }
    assert_eq!(rig.last().mode, Mode::Jogging);
    assert!((rig.last().reference_velocity_m_s - v).norm() < 1e-9);
    let braking = rig.run_until(1.0, |s| s.mode == Mode::Stopping);
    let timeout = rig.config.jog.heartbeat_timeout_s;
    assert!(
        braking - last_heartbeat <= timeout + rig.config.period_s + 1e-9,
        "braking began {} s after the last heartbeat",
        braking - last_heartbeat
    );
    // It had kept going until then, and stops within a jerk-limited braking time after it.
    let standstill = rig.run_until(1.0, |s| s.mode == Mode::Enabled);
    assert!(standstill - braking < 0.15, "{}", standstill - braking);
    let too_fast = rig.cmd(Command::Jog {
        velocity_m_s: Vector2::new(0.3, 0.0),
    });
    assert!(matches!(
        too_fast,
        Answer::Refused(Refusal::JogTooFast { .. })
    ));
}

/// Replacing the running trajectory blends: no jump in the reference's position or velocity.
#[test]
fn a_replaced_trajectory_blends_without_a_jump() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.run(300);
    let from = rig.samples.len();
    let other = Trajectory::Circle(
        CirclePath::new(
            Vector2::new(0.29, 0.25),
            Vector2::new(0.32, 0.25),
            0.3,
            1.0,
            Direction::Cw,
            CircleStart::Ramp {
                max_acceleration: 5.0,
                max_jerk: 200.0,
            },
        )
        .unwrap(),
    );
    assert!(matches!(rig.handle_load(other, true), Answer::Accepted(2)));
    rig.run(400);
    let window = &rig.samples[from - 1..];
    assert!(window.iter().any(|s| s.flags & flags::BLEND != 0));
    let dt = rig.config.period_s;
    for w in window.windows(2) {
        let dp = (w[1].reference_m - w[0].reference_m).norm();
        let dv = (w[1].reference_velocity_m_s - w[0].reference_velocity_m_s).norm();
        assert!(dp <= 0.7 * dt, "position step {dp} at {}", w[1].seq);
        assert!(dv <= 20.0 * dt, "velocity step {dv} at {}", w[1].seq);
    }
    assert!(window.iter().all(|s| s.mode == Mode::Running));
    assert!(max_abs(window, |s| s.error_m.norm()) < 1e-3);
}

/// The loop and its handle on the paper plant with NCT p1, for the threaded runs.
fn built(config: RuntimeConfig) -> (runtime::ControlLoop, RuntimeHandle) {
    let robot = RobotDescription::default_robot();
    let drive = SimDrive::new(
        &robot,
        &PlantConfig::preset("paper").unwrap(),
        config.period_s,
    )
    .unwrap();
    runtime::build(
        config,
        &robot,
        Box::new(drive),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
    )
    .unwrap()
}

/// The simulated drive, watched: whether `stop` (torque off, communication down) was called,
/// and whether anything was written after it.
struct WatchedDrive {
    inner: SimDrive,
    stopped: Arc<std::sync::atomic::AtomicBool>,
    written_after_stop: Arc<std::sync::atomic::AtomicBool>,
}

impl runtime::Drive for WatchedDrive {
    fn start(&mut self) -> Result<runtime::DriveInfo, runtime::DriveStartError> {
        self.inner.start()
    }
    fn read(
        &mut self,
        time: &runtime::CycleTime,
        feedback: &mut runtime::DriveFeedback,
    ) -> Result<(), runtime::DriveError> {
        self.inner.read(time, feedback)
    }
    fn write(&mut self, torque_nm: &Vector3<f64>) -> Result<(), runtime::DriveError> {
        if self.stopped.load(std::sync::atomic::Ordering::Acquire) {
            self.written_after_stop
                .store(true, std::sync::atomic::Ordering::Release);
        }
        self.inner.write(torque_nm)
    }
    fn enable(&mut self) -> Result<(), runtime::DriveError> {
        self.inner.enable()
    }
    fn disable(&mut self) -> Result<(), runtime::DriveError> {
        self.inner.disable()
    }
    fn reset_fault(&mut self) -> Result<(), runtime::DriveError> {
        self.inner.reset_fault()
    }
    fn stop(&mut self) {
        self.stopped
            .store(true, std::sync::atomic::Ordering::Release);
        self.inner.stop();
    }
    fn monitor(&self) -> Arc<runtime::DriveMonitor> {
        self.inner.monitor()
    }
    fn between_cycles(&mut self, period_s: f64) {
        self.inner.between_cycles(period_s);
    }
}

/// A panic on the loop thread used to skip the torque-off frame and leave nothing behind to
/// say so: now the drive is stopped on the way out, the handle says why the loop died, and the
/// thread still joins.
#[test]
fn regression_a_panic_on_the_loop_thread_skipped_torque_off() {
    let config = RuntimeConfig::default();
    let robot = RobotDescription::default_robot();
    let inner = SimDrive::new(
        &robot,
        &PlantConfig::preset("paper").unwrap(),
        config.period_s,
    )
    .unwrap();
    let faults = inner.faults();
    let stopped = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let written_after_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let drive = WatchedDrive {
        inner,
        stopped: stopped.clone(),
        written_after_stop: written_after_stop.clone(),
    };
    let (control_loop, handle) = runtime::build(
        config,
        &robot,
        Box::new(drive),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
    )
    .unwrap();
    let runtime = Runtime::spawn(control_loop, handle.clone(), VirtualClock::new()).unwrap();
    handle
        .command(Command::Enable, Duration::from_secs(2))
        .unwrap();
    assert_eq!(handle.loop_failure(), None);
    assert!(!stopped.load(std::sync::atomic::Ordering::Acquire));
    faults.inject_panic();
    let started = std::time::Instant::now();
    while handle.loop_failure().is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "the loop never died"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let why = handle.loop_failure().unwrap().to_string();
    assert!(why.contains("injected panic"), "{why}");
    assert!(
        stopped.load(std::sync::atomic::Ordering::Acquire),
        "torque was not taken off"
    );
    assert!(!written_after_stop.load(std::sync::atomic::Ordering::Acquire));
    // Nothing answers commands any more, and the thread still joins.
    assert!(
        handle
            .command(Command::Enable, Duration::from_millis(50))
            .is_err()
    );
    let cycles = runtime.shutdown().cycles;
    assert!(cycles > 0);
    assert_eq!(handle.loop_failure(), Some(why.as_str()));
}

/// An orderly shutdown is no failure.
#[test]
fn a_shutdown_is_not_a_loop_failure() {
    let (control_loop, handle) = built(RuntimeConfig::default());
    let runtime = Runtime::spawn(control_loop, handle.clone(), VirtualClock::new()).unwrap();
    runtime.shutdown();
    assert_eq!(handle.loop_failure(), None);
}

/// A reader that never reads only loses samples; the loop runs all its cycles regardless.
#[test]
fn a_slow_consumer_never_delays_the_loop() {
    let (control_loop, handle) = built(RuntimeConfig {
        sample_ring_capacity: 1024,
        ..RuntimeConfig::default()
    });
    let mut slow = handle.subscribe();
    let runtime = Runtime::spawn(control_loop, handle.clone(), VirtualClock::new()).unwrap();
    let consumer = std::thread::spawn(move || {
        let mut s = Sample::default();
        let mut read = Vec::new();
        for _ in 0..5 {
            std::thread::sleep(Duration::from_millis(40));
            for _ in 0..10 {
                if slow.next(&mut s) == ReadOutcome::Record {
                    read.push(s.seq);
                }
            }
        }
        (read, slow.lost())
    });
    let (read, lost) = consumer.join().unwrap();
    let stats = runtime.shutdown();
    assert!(
        stats.cycles > 5 * 1024,
        "the loop ran only {} cycles",
        stats.cycles
    );
    assert!(
        lost > 0 && read.len() as u64 + lost <= stats.cycles,
        "lost {lost}"
    );
    assert!(read.windows(2).all(|w| w[1] > w[0]));
    assert_eq!(stats.overruns, 0);
}

/// The real thread on the real clock for two seconds: the statistics are sane. Nothing here
/// depends on how busy the machine is (no timing assertion: these machines are shared and
/// stall at times; `scripts/rt-bench` measures the timing): deadlines are absolute, so the loop
/// can never run more cycles than periods have passed.
#[test]
fn the_real_loop_thread_keeps_sane_statistics() {
    let config = RuntimeConfig::default();
    let (control_loop, handle) = built(config);
    let mut reader = handle.subscribe();
    let started = std::time::Instant::now();
    let runtime = Runtime::spawn(control_loop, handle.clone(), MonotonicClock).unwrap();
    handle
        .command(Command::Enable, Duration::from_secs(2))
        .unwrap();
    let mut samples = Vec::new();
    let t0 = std::time::Instant::now();
    let mut s = Sample::default();
    while t0.elapsed() < Duration::from_secs(2) {
        while reader.next(&mut s) == ReadOutcome::Record {
            samples.push(s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let stats = runtime.shutdown();
    let periods = started.elapsed().as_secs_f64() / config.period_s;
    assert!(
        stats.cycles > 0 && (stats.cycles as f64) <= periods + 2.0,
        "{} cycles in {periods:.0} periods",
        stats.cycles
    );
    let p = stats.period_error_us;
    assert_eq!(p.count, stats.cycles);
    assert!(p.p50 <= p.p99 && p.p99 <= p.p999 && p.p999 <= p.max);
    assert!(stats.compute_us.p50 > 0.0);
    assert!(stats.missed_deadlines >= stats.overruns);
    assert!(
        samples
            .windows(2)
            .all(|w| w[1].seq == w[0].seq + 1 || reader.lost() > 0)
    );
    assert!(samples.iter().any(|s| s.mode == Mode::Enabled));
}

#[test]
fn disable_takes_torque_off_and_the_robot_can_be_enabled_again() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.run(50);
    assert_eq!(rig.cmd(Command::Disable), Answer::Accepted(0));
    let s = rig.last();
    assert_eq!((s.mode, s.torque_nm), (Mode::Disabled, Vector3::zeros()));
    // Coasting with torque off does not fault; enabling again holds wherever it is then.
    rig.run(200);
    assert_eq!(rig.last().mode, Mode::Disabled);
    rig.enable();
    rig.run(300);
    let s = rig.last();
    assert_eq!(s.mode, Mode::Enabled);
    assert!(
        s.velocity_m_s.norm() < 0.01 && s.error_m.norm() < 1e-3,
        "{s:?}"
    );
}

/// Reactions are configuration: the same fault with `torque-off` removes torque in the cycle
/// it is found instead of stopping first.
#[test]
fn a_fault_reaction_can_be_torque_off_at_once() {
    let mut config = RuntimeConfig::default();
    config.reactions.following_error = runtime::FaultReaction::TorqueOff;
    let (_, after, _) = run_with_fault(
        |f| f.set_frozen_encoder(true),
        config,
        0.5,
        FaultKind::FollowingError,
    );
    assert_torque_off_at_once(&after);
    assert!(after.iter().all(|s| s.flags & flags::FAULT_STOP == 0));
}

/// Issue 32, §1: overspeed defaults to torque off at once (it was a controlled stop, braking
/// with the controller and feedback that let the joint run too fast).
#[test]
fn overspeed_takes_torque_off_at_once_by_default() {
    let mut config = RuntimeConfig::default();
    config.limits.max_joint_speed_rad_s = 1.0;
    let mut rig = Rig::with_sim_drive(
        "paper",
        config,
        ControllerGains::NCT_PAPER_1,
        SimDriveConfig::default(),
    );
    rig.start_on_path(circle());
    rig.run_until(5.0, |s| s.mode == Mode::Fault);
    let first = rig
        .samples
        .iter()
        .position(|s| s.fault != FaultKind::None)
        .expect("a fault");
    let s = &rig.samples[first];
    assert_eq!(s.fault, FaultKind::JointSpeed, "{s:?}");
    assert_eq!(s.mode, Mode::Fault, "no controlled stop first: {s:?}");
    assert_eq!(s.torque_nm, Vector3::zeros());
    assert!(rig.samples.iter().all(|s| s.flags & flags::FAULT_STOP == 0));
}

/// Issue 32, §3: against drives with 2048 counts per motor revolution (here 20 480 per joint
/// revolution, as through a 10:1 gear) a slow move differenced the encoders into steps of
/// 0.15 rad/s, and the controller's damping turned each into a torque step. The loop now
/// filters the rates by the encoders' resolution (and says so in the drive's details, with a
/// warning that they stay coarse): a 0.02 m/s move tracks without a fault and its largest
/// cycle-to-cycle torque step is about half that of raw differences (3.6 against 6.8 N·m).
#[test]
fn coarse_encoders_get_rates_filtered_by_their_resolution() {
    let mut plant = PlantConfig::load("paper").unwrap();
    plant.encoder.counts_per_rev = 20_480;
    plant.encoder.noise_counts = 0.0;
    plant.encoder.joint_rate_feedback = false;
    let slow = Trajectory::Circle(
        CirclePath::new(
            Vector2::new(0.29, 0.25),
            Vector2::new(0.29, 0.31),
            0.02,
            0.05,
            Direction::Ccw,
            CircleStart::PAPER_RAMP,
        )
        .unwrap(),
    );
    let steps = |config: RuntimeConfig| {
        let mut rig = Rig::with_plant_config(
            plant.clone(),
            config,
            ControllerGains::NCT_PAPER_1,
            SimDriveConfig::default(),
        );
        let details = rig.handle.drive_info().details.join("; ");
        rig.start_on_path(slow.clone());
        let from = rig.samples.len();
        rig.run(1000);
        let moving = &rig.samples[from..];
        assert!(
            moving.iter().all(|s| s.fault == FaultKind::None),
            "cut-off {:?}: {:?}",
            config.velocity_cutoff_hz,
            rig.last()
        );
        let step = moving
            .windows(2)
            .map(|w| (w[1].torque_nm - w[0].torque_nm).amax())
            .fold(0.0, f64::max);
        (step, details)
    };
    let (filtered, details) = steps(RuntimeConfig::default());
    let raw_config = RuntimeConfig {
        velocity_cutoff_hz: Some(0.0),
        ..RuntimeConfig::default()
    };
    let (raw, raw_details) = steps(raw_config);
    eprintln!("largest torque step per cycle: {filtered:.3} N·m filtered, {raw:.3} N·m raw");
    assert!(
        details.contains("low-pass filtered at 40.0 Hz") && details.contains("warning: still"),
        "{details}"
    );
    assert!(
        raw_details.contains("warning: joint rates are raw"),
        "{raw_details}"
    );
    assert!(
        raw > 1.5 * filtered,
        "{filtered:.3} N·m filtered against {raw:.3} N·m raw"
    );
}

/// The fault event's (kind, detail) of the last fault `rig` published.
fn last_fault_event(rig: &Rig) -> Option<(FaultKind, f64)> {
    let mut events = rig.handle.subscribe_events();
    let mut e = runtime::Event::default();
    let mut fault = None;
    while events.next(&mut e) == ReadOutcome::Record {
        if let runtime::EventKind::Fault { kind, detail, .. } = e.kind {
            fault = Some((kind, detail));
        }
    }
    fault
}

/// A loop that stalls for 100 ms (50 periods) mid-circle, on the simulated drive with a strict
/// watchdog (3 periods, a real drive's) and without: `SimDrive` used to integrate the plant over
/// the whole stall under the last torque, 50 cycles of open-loop torque. With the watchdog the
/// held torque applies for at most 3 periods, then the drive faults (0x8130) and coasts
/// torque-off.
#[test]
fn a_stalled_loop_trips_the_simulated_drives_watchdog_and_torque_goes_off() {
    let jump_over_stall = |sim: SimDriveConfig| {
        let mut rig = Rig::with_sim_drive(
            "paper",
            RuntimeConfig::default(),
            ControllerGains::NCT_PAPER_1,
            sim,
        );
        rig.start_on_path(circle());
        rig.run(100);
        let before = rig.last();
        rig.faults.set_stalled_write(0.1);
        rig.run(1);
        rig.faults.set_stalled_write(0.0);
        rig.run(3);
        let after = rig.samples[rig.samples.len() - 3];
        (rig, before, after)
    };
    let (rig, before, after) = jump_over_stall(SimDriveConfig::STRICT);
    assert_eq!(after.mode, Mode::Fault, "{after:?}");
    assert_eq!(after.fault, FaultKind::Drive);
    assert_eq!(after.torque_nm, Vector3::zeros());
    assert_eq!(
        last_fault_event(&rig),
        Some((FaultKind::Drive, f64::from(SIM_WATCHDOG)))
    );
    // Reset clears it: the cause is gone once the loop writes again.
    let mut rig = rig;
    assert!(matches!(rig.cmd(Command::Reset), Answer::Accepted(_)));
    rig.run(2);
    assert_eq!(rig.last().mode, Mode::Disabled);

    let (_, before_off, after_off) = jump_over_stall(SimDriveConfig {
        watchdog_periods: 0,
    });
    // Without it the torque of one cycle pushed the arm on for the whole stall: faster than
    // before it. With it the arm coasts torque-off (friction slows it) after 3 periods.
    let speeds = |b: &Sample, a: &Sample| (b.velocity_m_s.norm(), a.velocity_m_s.norm());
    let (v0, v1) = speeds(&before, &after);
    let (v0_off, v1_off) = speeds(&before_off, &after_off);
    assert!(v1 < v0, "{v0} → {v1} m/s with the watchdog");
    assert!(v1_off > v0_off, "{v0_off} → {v1_off} m/s without");
}

/// Issue 33: a host stall that tripped the simulated drive's watchdog read like a real drive's
/// fault ("0x8130 life guard or heartbeat error … remove the cause at the drive"). The fault's
/// words now say the loop stalled, by how much (a 43 ms stall at 2 ms: 22 silent periods, the
/// stall and the period the drive had stepped ahead), against which watchdog, and name
/// `--sim-watchdog-periods`; the remedy too; a reset forgets it.
#[test]
fn regression_the_simulated_watchdogs_fault_read_like_a_real_drives() {
    let mut rig = Rig::with_sim_drive(
        "paper",
        RuntimeConfig::default(),
        ControllerGains::NCT_PAPER_1,
        SimDriveConfig::STRICT,
    );
    rig.start_on_path(circle());
    rig.run(100);
    rig.faults.set_stalled_write(0.042);
    rig.run(1);
    rig.faults.set_stalled_write(0.0);
    rig.run(3);
    let (kind, detail) = last_fault_event(&rig).expect("a fault event");
    assert_eq!((kind, detail), (FaultKind::Drive, f64::from(SIM_WATCHDOG)));
    let monitor = rig.handle.drive_monitor().clone();
    let text = monitor.describe_fault(kind, detail);
    assert!(
        text.contains("0x8130")
            && text.contains("the loop wrote no torque for 44 ms")
            && text.contains("(watchdog 6.0 ms = 3 periods)")
            && text.contains("the host stalled")
            && text.contains("--sim-watchdog-periods"),
        "{text}"
    );
    assert!(!text.contains("life guard"), "{text}");
    let remedy = monitor.fault_remedy(kind, detail);
    assert!(
        remedy.contains("--sim-watchdog-periods") && !remedy.contains("at the drive"),
        "{remedy}"
    );
    let axis = &monitor.axes()[0];
    assert!(axis.error_text.contains("the host stalled"), "{axis:?}");
    assert!(matches!(rig.cmd(Command::Reset), Answer::Accepted(_)));
    assert!(monitor.sim_watchdog_trip().is_none());
    assert!(monitor.describe_fault(kind, detail).contains("life guard"));
}

/// Issue 33: the simulated drive's default watchdog is 125 periods (250 ms at 2 ms), so that
/// a shared host's ordinary stalls (up to about 100 ms) do not trip it as three periods did: a
/// 100 ms stall while the robot holds goes by without a fault (the strict watchdog faults), and
/// so does a 30 ms stall mid-circle. (A longer stall mid-motion moves the arm open-loop under
/// the held torque: the following-error check, not the watchdog, answers that.)
#[test]
fn the_simulated_drives_default_watchdog_rides_out_a_shared_hosts_stalls() {
    assert_eq!(runtime::sim_drive::DEFAULT_WATCHDOG_PERIODS, 125);
    assert_eq!(SimDriveConfig::default().watchdog_periods, 125);
    assert_eq!(SimDriveConfig::STRICT.watchdog_periods, 3);
    let stall = |sim: SimDriveConfig, moving: bool, stall_s: f64| {
        let mut rig = Rig::with_sim_drive(
            "paper",
            RuntimeConfig::default(),
            ControllerGains::NCT_PAPER_1,
            sim,
        );
        if moving {
            rig.start_on_path(circle());
            rig.run(100);
        } else {
            rig.enable();
            rig.run(50);
        }
        rig.faults.set_stalled_write(stall_s);
        rig.run(1);
        rig.faults.set_stalled_write(0.0);
        rig.run(100);
        rig
    };
    let holding = stall(SimDriveConfig::default(), false, 0.1);
    assert!(last_fault_event(&holding).is_none(), "{:?}", holding.last());
    assert_eq!(holding.last().mode, Mode::Enabled);
    assert!(holding.handle.drive_monitor().sim_watchdog_trip().is_none());
    let strict = stall(SimDriveConfig::STRICT, false, 0.1);
    assert_eq!(
        last_fault_event(&strict),
        Some((FaultKind::Drive, f64::from(SIM_WATCHDOG)))
    );
    let running = stall(SimDriveConfig::default(), true, 0.03);
    assert!(last_fault_event(&running).is_none(), "{:?}", running.last());
    assert_eq!(running.last().mode, Mode::Running);
}

/// Overruns on a stalled machine are counted and flagged, and below the limit the loop goes on
/// running the path.
#[test]
fn occasional_overruns_are_counted_without_a_fault() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(circle());
    rig.faults.set_stalled_write(0.003);
    rig.run(3);
    rig.faults.set_stalled_write(0.0);
    rig.run(100);
    let stats = rig.handle.stats();
    assert_eq!(stats.overruns, 3);
    assert_eq!(stats.max_consecutive_overruns, 3);
    assert!(stats.missed_deadlines >= 3);
    assert!(rig.samples.iter().any(|s| s.flags & flags::OVERRUN != 0));
    assert_eq!(rig.last().mode, Mode::Running);
}

/// A stop or e-stop overtakes the command queue and cancels the motion queued before it.
#[test]
fn stop_requests_overtake_and_cancel_queued_motion() {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.enable();
    rig.handle_load(circle(), true);
    let start = rig.handle.send(Command::Start).unwrap();
    // The e-stop is raised after the start was queued: the start must not run.
    let handle = rig.handle.clone();
    let estop = std::thread::spawn(move || handle.estop(Duration::from_secs(5)));
    std::thread::sleep(Duration::from_millis(50));
    rig.run(1);
    assert!(estop.join().unwrap().is_ok());
    assert_eq!(
        start.try_answer(),
        Some(Answer::Refused(Refusal::Cancelled))
    );
    assert_eq!(rig.last().mode, Mode::EStop);
    // Commands queued after it are handled normally.
    assert_eq!(rig.cmd(Command::Reset), Answer::Accepted(0));
    assert_eq!(rig.last().mode, Mode::Disabled);
}

/// Every fault event of `rig`'s loop so far, in order.
fn fault_event_kinds(rig: &Rig) -> Vec<runtime::EventKind> {
    let mut events = rig.handle.subscribe_events();
    let mut e = runtime::Event::default();
    let mut faults = Vec::new();
    while events.next(&mut e) == ReadOutcome::Record {
        if matches!(e.kind, runtime::EventKind::Fault { .. }) {
            faults.push(e.kind);
        }
    }
    faults
}

/// Issue 33: a fault event carries what its alarm says in engineering terms — the value, the
/// limit it crossed, how long the condition held, which joint, and the controller and gains
/// version in effect — as fixed-size fields (the cycle allocates nothing for it).
#[test]
fn a_fault_event_carries_its_limit_how_long_and_the_gains_in_effect() {
    let config = RuntimeConfig::default();
    let (rig, _, _) = run_with_fault(
        |f| f.set_frozen_encoder(true),
        config,
        0.5,
        FaultKind::FollowingError,
    );
    let Some(runtime::EventKind::Fault {
        kind,
        detail,
        limit,
        duration_s,
        controller,
        gains_version,
        ..
    }) = fault_event_kinds(&rig).first().copied()
    else {
        panic!("no fault event");
    };
    assert_eq!(kind, FaultKind::FollowingError);
    assert_eq!(limit, config.limits.following_error_m);
    assert!(detail > limit, "{detail} > {limit}");
    assert!(
        duration_s >= config.limits.following_error_timeout_s && duration_s < 0.1,
        "{duration_s}"
    );
    assert_eq!(controller, trident_control::ControllerKind::Nct);
    assert_eq!(gains_version, 1);

    // Overspeed: the joint, its speed against the limit.
    let mut config = RuntimeConfig::default();
    config.limits.max_joint_speed_rad_s = 1.0;
    let mut rig = Rig::with_sim_drive(
        "paper",
        config,
        ControllerGains::NCT_PAPER_1,
        SimDriveConfig::default(),
    );
    rig.start_on_path(circle());
    rig.run_until(5.0, |s| s.mode == Mode::Fault);
    let Some(runtime::EventKind::Fault {
        kind,
        detail,
        limit,
        which,
        ..
    }) = fault_event_kinds(&rig).first().copied()
    else {
        panic!("no fault event");
    };
    assert_eq!(kind, FaultKind::JointSpeed);
    assert_eq!(limit, 1.0);
    assert!(detail > 1.0, "{detail}");
    assert!((1..=3).contains(&which), "joint {which}");
    let rates = rig
        .samples
        .iter()
        .find(|s| s.mode == Mode::Fault)
        .unwrap()
        .joint_rates_rad_s;
    assert_eq!(rates.iamax() + 1, which as usize, "{rates:?}");
}

/// A G-code program timed by `timing` on the shipped robot (origin 0,0: robot frame in mm).
fn program(text: &str, timing: trident_control::program::Timing) -> Trajectory {
    let model = RobotModel::new(&RobotDescription::default_robot());
    let options = trident_control::program::PlanOptions {
        timing,
        ..Default::default()
    };
    let planned = trident_control::program::plan_text(
        text,
        trident_control::program::ProgramFormat::Gcode,
        [0.0, 0.0],
        &model,
        &options,
    )
    .unwrap_or_else(|e| panic!("{:?}", e.errors));
    Trajectory::Program(planned.path)
}

#[test]
fn an_m0_pause_holds_the_program_until_resumed_and_resume_is_refused_elsewhere() {
    let text = "G21 G90\nG0 X260 Y250\nG1 X300 F30000\nM0\nG1 Y280\nM2\n";
    let trajectory = program(text, trident_control::program::Timing::Profile);
    let Trajectory::Program(path) = &trajectory else {
        unreachable!()
    };
    let first_move_s = path.pauses_s()[0];
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.enable();
    assert_eq!(
        rig.cmd(Command::Resume),
        Answer::Refused(Refusal::NotPaused),
        "nothing runs"
    );
    rig.start_on_path(trajectory.clone());
    rig.run_until(2.0, |s| s.flags & flags::PAUSED != 0);
    let paused = rig.last();
    assert!((paused.reference_m - Vector2::new(0.30, 0.25)).norm() < 1e-9);
    assert_eq!(paused.mode, Mode::Running);
    // It holds there: the path time does not move on, whatever the wait.
    rig.run(500);
    let still = rig.last();
    assert!(still.flags & flags::PAUSED != 0);
    assert_eq!(still.trajectory_time_s, paused.trajectory_time_s);
    assert!((still.reference_m - paused.reference_m).norm() == 0.0);
    assert!(still.position_m.x > 0.2995, "{:?}", still.position_m);
    let approach_s = paused.trajectory_time_s - first_move_s;
    assert!(approach_s >= 0.0);
    assert!(matches!(rig.cmd(Command::Resume), Answer::Accepted(_)));
    rig.run_until(2.0, |s| s.mode == Mode::Enabled);
    assert!((rig.last().reference_m - Vector2::new(0.30, 0.28)).norm() < 1e-9);
    assert_eq!(
        rig.cmd(Command::Resume),
        Answer::Refused(Refusal::NotPaused),
        "done"
    );
}

#[test]
fn a_stop_at_an_m0_pause_ends_the_program_there() {
    let text = "G21 G90\nG0 X260 Y250\nG1 X300 F30000\nM0\nG1 Y280\nM2\n";
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    rig.start_on_path(program(text, trident_control::program::Timing::Profile));
    rig.run_until(2.0, |s| s.flags & flags::PAUSED != 0);
    assert_eq!(rig.cmd(Command::Stop), Answer::Accepted(0));
    rig.run_until(1.0, |s| s.mode == Mode::Enabled);
    assert!((rig.last().reference_m - Vector2::new(0.30, 0.25)).norm() < 1e-9);
}

/// Run `trajectory` under NCT on the paper plant: (duration of the path [s], max tracking
/// error [m], peak torque [N·m], saturated cycles, longest saturated streak [cycles]).
fn run_on_paper_plant(trajectory: Trajectory) -> (f64, f64, f64, usize, usize) {
    let mut rig = Rig::paper(ControllerGains::NCT_PAPER_1);
    let duration_s = trajectory.duration_s();
    rig.start_on_path(trajectory);
    let from = rig.samples.len();
    rig.run_until(10.0, |s| s.mode != Mode::Running);
    let last = rig.last();
    assert_eq!(last.mode, Mode::Enabled, "no fault: {:?}", last.fault);
    let on_path = &rig.samples[from..];
    let (mut saturated, mut streak, mut longest) = (0, 0, 0);
    for s in on_path {
        if s.flags & 7 != 0 {
            saturated += 1;
            streak += 1;
            longest = longest.max(streak);
        } else {
            streak = 0;
        }
    }
    let error = max_abs(on_path, |s| s.error_m.norm());
    let peak = max_abs(on_path, |s| s.torque_nm.amax());
    (duration_s, error, peak, saturated, longest)
}

#[test]
fn a_time_optimal_program_runs_under_nct_on_the_paper_plant_without_a_saturation_fault() {
    // The paper's circle: at the paper's speed by the profile, and time-optimal with the feed
    // at the path speed limit (the timing decides) within the default torque margin 0.8. The
    // paper plant is 20 % heavier with a 0.3 kg payload than the model NCT cancels, so the
    // feedback's share is spent in places; the supervisor's saturation window is not.
    let circle = |f: u32| format!("G21 G90\nG0 X290 Y310\nG3 X290 Y310 I0 J-60 F{f}\nM2\n");
    let timing = trident_control::program::Timing::Profile;
    let profile = run_on_paper_plant(program(&circle(30000), timing));
    let timing = trident_control::program::Timing::TimeOptimal;
    let optimal = run_on_paper_plant(program(&circle(120000), timing));
    for (name, (d, e, p, n, longest)) in [("profile", profile), ("time-optimal", optimal)] {
        println!(
            "{name:>12}: {d:.4} s, max tracking error {:.3} mm, peak torque {p:.2} N·m, {n} saturated cycles (longest {longest})",
            e * 1e3
        );
    }
    assert!(
        optimal.0 < 0.5 * profile.0,
        "{} vs {}",
        optimal.0,
        profile.0
    );
    let window_cycles =
        (RuntimeConfig::default().limits.torque_saturation_timeout_s / 0.002) as usize;
    assert!(
        optimal.4 < window_cycles,
        "longest saturation {} cycles",
        optimal.4
    );
    assert_eq!(profile.3, 0, "the paper's speed never saturates");
}
