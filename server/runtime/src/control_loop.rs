//! One control cycle: read the drive → estimate → supervise → reference → controller → limits →
//! write → publish. [`ControlLoop::cycle`] allocates nothing, takes no lock, logs nothing and
//! does no I/O beyond the drive.
//!
//! The loop is made of its parts: the [`Supervisor`] (mode, fault, checks), the
//! [`ActiveMotion`] (hold, path, jog and the loaded trajectories), the [`ControllerSlot`]
//! (controller and bumpless transfer), the [`Publisher`] (sample and event rings), and the drive
//! with the estimator. This file wires them in the cycle's order and applies the supervisor's
//! verdicts.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use crossbeam_queue::ArrayQueue;
use nalgebra::{Vector2, Vector3};
use trident_control::estimation::{Estimate, Estimator};
use trident_control::kinematics::{Mechanism, SingularityMargins};
use trident_control::plant::EncoderReading;
use trident_control::{ControlInput, Controller, MeasuredState, Status, controller::ControlFault};

use super::active_motion::{ActiveMotion, Tolerances};
use super::cadence::Beat;
pub use super::cadence::CycleTiming;
use super::command::{Answer, Command, Envelope, Garbage, Refusal, Retirer, StopRequests};
use super::config::{FaultReaction, RuntimeConfig};
use super::controller_slot::ControllerSlot;
use super::drive::{CycleTime, Drive, DriveError, DriveFeedback};
use super::drive_monitor::DriveMonitor;
use super::loop_input::{CommandInput, CommandKind, LoopInput, RequestKind, outcome};
use super::publish::Publisher;
use super::ring::{RingReader, RingWriter, broadcast_ring};
use super::sample::{Event, EventKind, FaultKind, Mode, Sample, flags};
use super::supervisor::{Supervisor, Trip, Verdict};
use super::timing::{LoopStats, Stage};

/// Commands taken from the queue per cycle at most (the rest wait for the next cycle).
pub const MAX_COMMANDS_PER_CYCLE: usize = 8;

/// The loop's whole state. Built by [`crate::build`]; run by [`crate::Runtime`] on its own
/// thread or stepped by [`crate::Stepper`] on a virtual clock.
pub struct ControlLoop {
    config: RuntimeConfig,
    mechanism: Mechanism,
    path_margins: SingularityMargins,
    drive: Box<dyn Drive>,
    estimator: Estimator,
    feedback: DriveFeedback,
    previous_timestamp_ns: u64,
    estimate: Estimate,
    supervisor: Supervisor,
    motion: ActiveMotion,
    controller: ControllerSlot,
    publisher: Publisher,
    time_s: f64,
    queue: Arc<ArrayQueue<Envelope>>,
    stops: Arc<StopRequests>,
    applied_stop: u64,
    applied_estop: u64,
    out: Retirer,
    /// What this cycle consumed, filled in as it goes and published at its end.
    input: LoopInput,
    inputs: RingWriter<LoopInput>,
    monitor: Arc<DriveMonitor>,
}

/// The loop's whole state between two cycles: what [`ControlLoop::state`] copies out and
/// [`ControlLoop::from_state`] builds a loop from, so that a recorded stretch of the loop's
/// life replays on its own (see [`crate::replay`]). Everything but the wiring (drive, queues,
/// rings, counters).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct LoopState {
    pub(crate) config: RuntimeConfig,
    pub(crate) mechanism: Mechanism,
    pub(crate) path_margins: SingularityMargins,
    pub(crate) estimator: Estimator,
    pub(crate) feedback: DriveFeedback,
    pub(crate) previous_timestamp_ns: u64,
    pub(crate) estimate: Estimate,
    pub(crate) supervisor: Supervisor,
    pub(crate) motion: ActiveMotion,
    pub(crate) controller: ControllerSlot,
    pub(crate) time_s: f64,
    pub(crate) applied_stop: u64,
    pub(crate) applied_estop: u64,
    /// The next cycle's sequence number.
    pub(crate) next_cycle: u64,
}

impl LoopState {
    /// The configuration the loop runs with.
    pub fn config(&self) -> &RuntimeConfig {
        &self.config
    }

    /// The next cycle's sequence number (the first cycle a loop built from this state runs).
    pub fn next_cycle(&self) -> u64 {
        self.next_cycle
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.supervisor.mode
    }

    /// The estimated end-effector position [m] and velocity [m/s].
    pub fn estimate(&self) -> (nalgebra::Vector2<f64>, nalgebra::Vector2<f64>) {
        (self.estimate.position_m, self.estimate.velocity_m_s)
    }

    /// The active controller and its gains version.
    pub fn controller(&self) -> (&Controller, u64) {
        (self.controller.active(), self.controller.version())
    }

    /// Replace the active controller (a what-if's gains from the first cycle), keeping the
    /// version; a transfer under way is dropped.
    pub fn set_controller(&mut self, controller: Controller) {
        self.controller.install(Box::new(controller));
    }
}

/// What connects a loop to the rest: the drive, the queues, the rings and the counters.
pub(crate) struct LoopWiring {
    pub drive: Box<dyn Drive>,
    pub queue: Arc<ArrayQueue<Envelope>>,
    pub garbage: Arc<ArrayQueue<Garbage>>,
    pub stops: Arc<StopRequests>,
    pub samples: RingWriter<Sample>,
    pub events: RingWriter<Event>,
    pub inputs: RingWriter<LoopInput>,
    pub stats: Arc<LoopStats>,
}

/// The other side's ends of a [`LoopWiring`]: the queues to send on and collect from, the
/// stop tickets, the counters, and a reader of each ring from its first record.
pub(crate) struct LoopEnds {
    pub queue: Arc<ArrayQueue<Envelope>>,
    pub garbage: Arc<ArrayQueue<Garbage>>,
    pub stops: Arc<StopRequests>,
    pub stats: Arc<LoopStats>,
    pub samples: RingReader<Sample>,
    pub events: RingReader<Event>,
    pub inputs: RingReader<LoopInput>,
}

impl LoopWiring {
    /// New queues (commands: `queue_capacity`), rings (samples and inputs: `ring_capacity`,
    /// events: `event_capacity`) and counters around `drive`; the loop's side and the other's.
    pub(crate) fn new(
        drive: Box<dyn Drive>,
        queue_capacity: usize,
        ring_capacity: usize,
        event_capacity: usize,
    ) -> (Self, LoopEnds) {
        let queue = Arc::new(ArrayQueue::new(queue_capacity));
        // Room for every queued command plus the objects each can retire.
        let garbage = Arc::new(ArrayQueue::new(4 * queue_capacity + 16));
        let stops = Arc::new(StopRequests::default());
        let stats = Arc::new(LoopStats::default());
        let (samples, sample_reader) = broadcast_ring(ring_capacity);
        let (events, event_reader) = broadcast_ring(event_capacity);
        let (inputs, input_reader) = broadcast_ring(ring_capacity);
        let ends = LoopEnds {
            queue: queue.clone(),
            garbage: garbage.clone(),
            stops: stops.clone(),
            stats: stats.clone(),
            samples: sample_reader,
            events: event_reader,
            inputs: input_reader,
        };
        let wiring = Self {
            drive,
            queue,
            garbage,
            stops,
            samples,
            events,
            inputs,
            stats,
        };
        (wiring, ends)
    }
}

/// The parts [`ControlLoop::new`] takes.
pub(crate) struct LoopParts {
    pub config: RuntimeConfig,
    pub mechanism: Mechanism,
    pub path_margins: SingularityMargins,
    pub torque_limit_nm: f64,
    pub estimator: Estimator,
    pub controller: Box<Controller>,
    pub home_m: Vector2<f64>,
    pub wiring: LoopWiring,
}

impl ControlLoop {
    pub(crate) fn new(p: LoopParts) -> Self {
        let state = LoopState {
            supervisor: Supervisor::new(p.config.limits, p.config.reactions, p.path_margins),
            motion: ActiveMotion::new(p.home_m),
            controller: ControllerSlot::new(p.controller, p.torque_limit_nm, p.config.transfer_s),
            path_margins: p.path_margins,
            config: p.config,
            mechanism: p.mechanism,
            estimator: p.estimator,
            feedback: DriveFeedback::default(),
            previous_timestamp_ns: 0,
            estimate: Estimate {
                position_m: p.home_m,
                ..Estimate::default()
            },
            time_s: 0.0,
            applied_stop: 0,
            applied_estop: 0,
            next_cycle: 0,
        };
        Self::from_state(state, p.wiring)
    }

    /// A loop in `state`, connected by `wiring`.
    pub(crate) fn from_state(state: LoopState, w: LoopWiring) -> Self {
        let monitor = w.drive.monitor();
        Self {
            supervisor: state.supervisor,
            motion: state.motion,
            controller: state.controller,
            publisher: Publisher::new(w.samples, w.events, state.next_cycle),
            path_margins: state.path_margins,
            config: state.config,
            mechanism: state.mechanism,
            drive: w.drive,
            estimator: state.estimator,
            feedback: state.feedback,
            previous_timestamp_ns: state.previous_timestamp_ns,
            estimate: state.estimate,
            time_s: state.time_s,
            queue: w.queue,
            stops: w.stops,
            applied_stop: state.applied_stop,
            applied_estop: state.applied_estop,
            out: Retirer {
                garbage: w.garbage,
                stats: w.stats,
            },
            input: LoopInput::default(),
            inputs: w.inputs,
            monitor,
        }
    }

    /// The loop's state now, between cycles (a copy: allocates, so never on the loop thread
    /// while it runs; [`crate::build`] takes the first one before the thread starts).
    pub fn state(&self) -> LoopState {
        LoopState {
            config: self.config,
            mechanism: self.mechanism,
            path_margins: self.path_margins,
            estimator: self.estimator.clone(),
            feedback: self.feedback,
            previous_timestamp_ns: self.previous_timestamp_ns,
            estimate: self.estimate,
            supervisor: self.supervisor.clone(),
            motion: self.motion.clone(),
            controller: self.controller.clone(),
            time_s: self.time_s,
            applied_stop: self.applied_stop,
            applied_estop: self.applied_estop,
            next_cycle: self.publisher.next_seq(),
        }
    }

    /// The mode now.
    pub fn mode(&self) -> Mode {
        self.supervisor.mode
    }

    /// The drive (to stop it when the loop ends).
    pub fn drive_mut(&mut self) -> &mut dyn Drive {
        self.drive.as_mut()
    }

    fn stats(&self) -> &LoopStats {
        &self.out.stats
    }

    fn event(&mut self, kind: EventKind) {
        self.publisher.event(self.time_s, kind);
    }

    fn set_mode(&mut self, mode: Mode) {
        let from = self.supervisor.mode;
        if mode != from {
            self.supervisor.mode = mode;
            self.event(EventKind::ModeChanged { from, to: mode });
        }
    }

    fn tolerances(&self) -> Tolerances {
        Tolerances {
            start_m: self.config.start_tolerance_m,
            replace_m: self.config.replace_tolerance_m,
        }
    }

    /// The event of `trip`, with the controller and gains version in effect.
    fn fault_event(&self, trip: &Trip, controlled_stop: bool) -> EventKind {
        EventKind::Fault {
            kind: trip.kind,
            controlled_stop,
            detail: trip.detail,
            limit: trip.limit,
            duration_s: trip.duration_s,
            which: trip.which,
            controller: self.controller.kind(),
            gains_version: self.controller.version(),
        }
    }

    /// Latch `trip`. A controlled-stop reaction only applies while under control.
    fn latch(&mut self, trip: Trip) {
        if self.supervisor.in_fault_stop() {
            // A second fault during a fault stop escalates it: torque off in this cycle, and
            // the second fault recorded (a fault event without a controlled stop) beside the
            // first, which stays the latched one.
            self.event(self.fault_event(&trip, false));
            self.torque_off();
            return;
        }
        if !self.supervisor.can_latch() {
            return;
        }
        let controlled = trip.reaction == FaultReaction::StopThenTorqueOff
            && self.supervisor.mode.is_controlled();
        self.supervisor.fault = trip.kind;
        self.set_mode(Mode::Fault);
        self.event(self.fault_event(&trip, controlled));
        if controlled {
            self.supervisor.fault_stop = true;
            self.supervisor.begin_fault_stop(
                self.estimate.velocity_m_s.norm(),
                self.config.stop.standstill_speed_m_s,
            );
            self.begin_stop();
        } else {
            self.torque_off();
        }
    }

    /// A drive request (enable, disable, reset) failed: counted, and the fault it stands for
    /// is latched (torque off).
    fn request_failed(&mut self, error: DriveError) {
        self.stats()
            .drive_request_errors
            .fetch_add(1, Ordering::Relaxed);
        self.latch(Trip::drive(error));
    }

    fn torque_off(&mut self) {
        self.supervisor.fault_stop = false;
        let disabled = self
            .input
            .request(RequestKind::Disable, self.drive.disable());
        self.motion.hold_at(self.estimate.position_m, &self.out);
        if let Err(e) = disabled {
            self.request_failed(e);
        }
    }

    fn begin_stop(&mut self) {
        self.supervisor.stop_started_s = self.time_s;
        self.motion.brake(&self.config.stop);
    }

    fn answer(result: Result<u64, Refusal>) -> Answer {
        match result {
            Ok(v) => Answer::Accepted(v),
            Err(r) => Answer::Refused(r),
        }
    }

    fn handle(&mut self, mut envelope: Envelope) {
        let mode = self.supervisor.mode;
        let cancelled = envelope.ticket < self.applied_stop.max(self.applied_estop)
            && matches!(
                envelope.command,
                Command::Enable | Command::Start | Command::Load(_) | Command::Jog { .. }
            );
        let answer = match &envelope.command {
            _ if cancelled => {
                if let Command::Load(_) = &envelope.command
                    && let Command::Load(t) =
                        std::mem::replace(&mut envelope.command, Command::Taken)
                {
                    self.out.retire(Garbage::Trajectory(t));
                }
                Answer::Refused(Refusal::Cancelled)
            }
            Command::Enable => match mode {
                Mode::Disabled => {
                    match self.input.request(RequestKind::Enable, self.drive.enable()) {
                        Ok(()) => {
                            self.supervisor.enable_started_s = self.time_s;
                            self.set_mode(Mode::Enabling);
                            Answer::Accepted(0)
                        }
                        Err(e) => {
                            self.request_failed(e);
                            Answer::Refused(Refusal::Drive { code: e.code() })
                        }
                    }
                }
                Mode::Fault | Mode::EStop => Answer::Refused(Refusal::NotAllowed { mode }),
                _ => Answer::Accepted(0),
            },
            Command::Disable => {
                if self.supervisor.torque_on() || mode == Mode::Enabling {
                    self.torque_off();
                }
                if self.supervisor.can_latch() {
                    self.set_mode(Mode::Disabled);
                }
                Answer::Accepted(0)
            }
            Command::Start => match mode {
                Mode::Enabled => {
                    let started = self.motion.start(&self.tolerances());
                    if started.is_ok() {
                        self.set_mode(Mode::Running);
                    }
                    Self::answer(started)
                }
                Mode::Disabled | Mode::Enabling | Mode::Fault | Mode::EStop => {
                    Answer::Refused(Refusal::NotEnabled { mode })
                }
                _ => Answer::Refused(Refusal::NotAllowed { mode }),
            },
            Command::Stop => {
                self.apply_stop();
                Answer::Accepted(0)
            }
            Command::Resume => {
                if mode == Mode::Running && self.motion.resume() {
                    Answer::Accepted(0)
                } else {
                    Answer::Refused(Refusal::NotPaused)
                }
            }
            Command::EStop => {
                self.apply_estop();
                Answer::Accepted(0)
            }
            Command::Reset => match mode {
                Mode::Fault | Mode::EStop => {
                    if self.supervisor.fault_stop {
                        self.torque_off();
                    }
                    match self
                        .input
                        .request(RequestKind::Reset, self.drive.reset_fault())
                    {
                        Ok(()) => {
                            self.supervisor.fault = FaultKind::None;
                            self.set_mode(Mode::Disabled);
                            Answer::Accepted(0)
                        }
                        Err(e) => {
                            // Counted; the fault stays latched until a reset goes through.
                            self.stats()
                                .drive_request_errors
                                .fetch_add(1, Ordering::Relaxed);
                            Answer::Refused(Refusal::Drive { code: e.code() })
                        }
                    }
                }
                Mode::Disabled => Answer::Accepted(0),
                _ => Answer::Refused(Refusal::NotAllowed { mode }),
            },
            Command::Load(_) => {
                let Command::Load(new) = std::mem::replace(&mut envelope.command, Command::Taken)
                else {
                    unreachable!("matched Load above")
                };
                let tolerances = self.tolerances();
                let loaded =
                    self.motion
                        .load(new, mode, &tolerances, self.config.blend_s, &self.out);
                if let Ok(version) = loaded {
                    self.event(EventKind::TrajectoryLoaded {
                        version,
                        duration_s: self.motion.loaded_duration_s(),
                    });
                }
                Self::answer(loaded)
            }
            Command::SetController(_) => {
                let Command::SetController(new) =
                    std::mem::replace(&mut envelope.command, Command::Taken)
                else {
                    unreachable!("matched SetController above")
                };
                let version = self
                    .controller
                    .replace(new, self.supervisor.torque_on(), &self.out);
                self.event(EventKind::GainsChanged {
                    version,
                    kind: self.controller.kind(),
                });
                Answer::Accepted(version)
            }
            Command::Jog { velocity_m_s } => {
                let speed_m_s = velocity_m_s.norm();
                let limit_m_s = self.config.jog.max_speed_m_s;
                if speed_m_s.is_nan() || speed_m_s > limit_m_s {
                    Answer::Refused(Refusal::JogTooFast {
                        speed_m_s,
                        limit_m_s,
                    })
                } else {
                    match mode {
                        Mode::Enabled => {
                            self.motion.start_jog(*velocity_m_s, self.time_s);
                            self.set_mode(Mode::Jogging);
                            Answer::Accepted(0)
                        }
                        Mode::Jogging => {
                            self.motion.command_jog(*velocity_m_s, self.time_s);
                            Answer::Accepted(0)
                        }
                        Mode::Disabled | Mode::Enabling | Mode::Fault | Mode::EStop => {
                            Answer::Refused(Refusal::NotEnabled { mode })
                        }
                        _ => Answer::Refused(Refusal::NotAllowed { mode }),
                    }
                }
            }
            Command::Taken => Answer::Refused(Refusal::NotAllowed { mode }),
        };
        match answer {
            Answer::Accepted(v) => envelope.answer.accept(v),
            Answer::Refused(r) => envelope.answer.refuse(r),
        }
        self.out.retire(Garbage::Envelope(envelope));
    }

    fn apply_stop(&mut self) {
        if matches!(self.supervisor.mode, Mode::Running | Mode::Jogging) {
            self.begin_stop();
            self.set_mode(Mode::Stopping);
        }
    }

    fn apply_estop(&mut self) {
        self.torque_off();
        self.set_mode(Mode::EStop);
    }

    /// Stop and e-stop requests that overtook the queue.
    fn take_stop_requests(&mut self) {
        let (stop, estop) = self.stops.latest();
        self.input.stop_ticket = stop;
        self.input.estop_ticket = estop;
        if estop > self.applied_estop {
            self.applied_estop = estop;
            self.apply_estop();
        }
        if stop > self.applied_stop {
            self.applied_stop = stop;
            self.apply_stop();
        }
        let stats = self.stats();
        stats
            .estop_ticket_applied
            .fetch_max(estop, Ordering::Release);
        stats
            .stop_ticket_applied
            .fetch_max(stop.max(estop), Ordering::Release);
    }

    /// Checks on the feedback and the estimate, applied.
    fn supervise(&mut self, time: &CycleTime, timing: &CycleTiming, estimate_ok: bool) {
        let estimate = estimate_ok.then_some(&self.estimate);
        match self
            .supervisor
            .check_feedback(time, timing, self.time_s, &self.feedback, estimate)
        {
            Verdict::Continue => {}
            Verdict::Trip(trip) => self.latch(trip),
            Verdict::DriveEnabled => {
                self.motion.hold_at(self.estimate.position_m, &self.out);
                self.supervisor.enabled();
                self.set_mode(Mode::Enabled);
            }
        }
    }

    /// Move the motion on by `dt_s` and handle its completion.
    fn advance_motion(&mut self, dt_s: f64) {
        let now = self.time_s;
        self.motion.advance(
            dt_s,
            now,
            &self.config.jog,
            &self.mechanism,
            &self.path_margins,
            &self.out,
        );
        let speed = self.estimate.velocity_m_s.norm();
        let standstill = speed < self.config.stop.standstill_speed_m_s;
        let done = self.motion.is_done();
        let stopping_too_long =
            now - self.supervisor.stop_started_s > self.config.stop.time_limit_s;
        match self.supervisor.mode {
            Mode::Running if done => {
                self.motion
                    .hold_at(self.motion.reference().position_m, &self.out);
                let version = self.motion.version();
                self.event(EventKind::TrajectoryDone { version });
                self.set_mode(Mode::Enabled);
            }
            Mode::Jogging if self.motion.jog_braking() => {
                // Heartbeats stopped: the jog is braking by itself.
                self.supervisor.stop_started_s = now;
                self.set_mode(Mode::Stopping);
            }
            Mode::Stopping if done && standstill => {
                self.motion
                    .hold_at(self.motion.reference().position_m, &self.out);
                self.set_mode(Mode::Enabled);
            }
            Mode::Stopping if stopping_too_long => {
                // Still moving when the time was up: the speed against the standstill speed
                // it had to get under, after the time stopping.
                let mut trip = Trip::torque_off(FaultKind::StopTimeout, speed);
                trip.limit = self.config.stop.standstill_speed_m_s;
                trip.duration_s = now - self.supervisor.stop_started_s;
                trip.which = 1;
                self.latch(trip);
            }
            Mode::Fault
                if self.supervisor.fault_stop && ((done && standstill) || stopping_too_long) =>
            {
                self.torque_off();
            }
            _ => {}
        }
    }

    /// Read the drive and update the estimate; the read's result, the sample flags it sets and
    /// whether the estimate is usable.
    fn sense(
        &mut self,
        time: &CycleTime,
        laps: &mut StageClock,
    ) -> (Result<(), DriveError>, u32, bool) {
        let mut sample_flags = 0;
        let read = self.drive.read(time, &mut self.feedback);
        self.input.read = outcome(read);
        self.input.feedback = self.feedback;
        laps.lap(self.stats(), Stage::DriveRead);
        if read.is_err() {
            self.stats()
                .drive_read_errors
                .fetch_add(1, Ordering::Relaxed);
            return (read, flags::STALE, true);
        }
        if self.feedback.timestamp_ns == self.previous_timestamp_ns {
            sample_flags |= flags::STALE;
        }
        self.previous_timestamp_ns = self.feedback.timestamp_ns;
        let reading = EncoderReading {
            time_s: self.time_s,
            angles_rad: self.feedback.angles_rad,
            rates_rad_s: self.feedback.rates_rad_s,
        };
        let mut estimate = Estimate::default();
        let updated = self.estimator.update(&reading, &mut estimate);
        laps.lap(self.stats(), Stage::Estimate);
        match updated {
            Ok(()) if estimate.position_m.iter().all(|v| v.is_finite()) => {
                self.estimate = estimate;
                (read, sample_flags, true)
            }
            _ => (read, sample_flags, false),
        }
    }

    /// The controller's torque for `input` with torque on, zero (and latched faults) when it
    /// fails; the flags it sets.
    fn control(&mut self, input: &ControlInput, dt_s: f64) -> (Vector3<f64>, u32) {
        let mut sample_flags = 0;
        if !self.supervisor.torque_on() {
            self.controller.idle(input, &self.out);
            return (Vector3::zeros(), 0);
        }
        let slot = self.controller.update(input, dt_s, &self.out);
        let mut torque = slot.torque_nm;
        if slot.transferring {
            sample_flags |= flags::TRANSFER;
        }
        let fault = match slot.status {
            Status::Fault(ControlFault::Kinematics(_)) => Some((FaultKind::Workspace, f64::NAN)),
            Status::Fault(_) => Some((FaultKind::NonFinite, 1.0)),
            Status::Ok | Status::Saturated => None,
        };
        let fault = fault
            .or((!torque.iter().all(|t| t.is_finite())).then_some((FaultKind::NonFinite, 1.0)));
        if let Some((kind, detail)) = fault {
            torque = Vector3::zeros();
            self.latch(Trip::torque_off(kind, detail));
        }
        if let Some(trip) = self
            .supervisor
            .check_tracking(self.time_s, self.controller.output())
        {
            self.latch(trip);
        }
        if !self.supervisor.torque_on() {
            torque = Vector3::zeros();
        }
        (torque, sample_flags)
    }

    /// One control cycle at `time`.
    pub fn cycle(&mut self, time: &CycleTime, timing: &CycleTiming) {
        let mut laps = StageClock::start();
        self.input = LoopInput {
            cycle: self.publisher.next_seq(),
            time: *time,
            timing: *timing,
            ..LoopInput::default()
        };
        self.time_s += time.dt_s;
        self.take_stop_requests();
        for _ in 0..MAX_COMMANDS_PER_CYCLE {
            match self.queue.pop() {
                Some(envelope) => {
                    let velocity_m_s = match envelope.command {
                        Command::Jog { velocity_m_s } => velocity_m_s,
                        _ => nalgebra::Vector2::zeros(),
                    };
                    self.input.take_command(CommandInput {
                        ticket: envelope.ticket,
                        kind: CommandKind::of(&envelope.command),
                        velocity_m_s,
                    });
                    self.handle(envelope)
                }
                None => break,
            }
        }
        laps.lap(self.stats(), Stage::Commands);
        let mut sample_flags = 0;
        if timing.consecutive_overruns > 0 {
            sample_flags |= flags::OVERRUN;
        }

        // Read and estimate.
        let (read, sensed_flags, estimate_ok) = self.sense(time, &mut laps);
        sample_flags |= sensed_flags;

        // Supervise, then the reference.
        self.supervise(time, timing, estimate_ok);
        laps.lap(self.stats(), Stage::Supervise);
        self.advance_motion(time.dt_s);
        if !self.supervisor.torque_on() && self.supervisor.mode != Mode::Enabling {
            // Torque off: the reference follows the robot so that enabling starts from here.
            self.motion.hold_m = self.estimate.position_m;
        }
        let reference = self.motion.reference();
        sample_flags |= self.motion.flags();
        laps.lap(self.stats(), Stage::Motion);

        // Controller and limits.
        let measured = MeasuredState {
            position_m: self.estimate.position_m,
            velocity_m_s: self.estimate.velocity_m_s,
        };
        let input = ControlInput {
            reference,
            measured,
        };
        let (torque, control_flags) = self.control(&input, time.dt_s);
        sample_flags |= control_flags;
        let output = *self.controller.output();
        for i in 0..3 {
            if output.saturated[i] && torque != Vector3::zeros() {
                sample_flags |= flags::SATURATED[i];
            }
        }

        laps.lap(self.stats(), Stage::Controller);

        // Write; a cycle whose read or write failed counts towards the communication fault.
        let written = self.drive.write(&torque);
        self.input.write = outcome(written);
        if written.is_err() {
            self.stats()
                .drive_write_errors
                .fetch_add(1, Ordering::Relaxed);
        }
        if let Some(trip) = self.supervisor.exchange(read.and(written)) {
            self.latch(trip);
        }
        let torque = if self.supervisor.torque_on() {
            torque
        } else {
            Vector3::zeros()
        };
        if self.supervisor.torque_on() {
            sample_flags |= flags::TORQUE_ON;
        }
        if self.supervisor.mode == Mode::Fault && self.supervisor.fault_stop {
            sample_flags |= flags::FAULT_STOP;
        }
        laps.lap(self.stats(), Stage::DriveWrite);

        // Publish: what the cycle consumed first, so that a reader who sees the sample finds it.
        self.input.statuswords = self.monitor.statuswords();
        self.inputs.push(&self.input);
        self.publisher.publish(Sample {
            seq: 0,
            time_s: self.time_s,
            timestamp_ns: time.now_ns,
            mode: self.supervisor.mode,
            fault: self.supervisor.fault,
            controller: self.controller.kind(),
            gains_version: self.controller.version(),
            trajectory_version: self.motion.version(),
            trajectory_time_s: self.motion.trajectory_time_s(),
            reference_m: reference.position_m,
            reference_velocity_m_s: reference.velocity_m_s,
            reference_acceleration_m_s2: reference.acceleration_m_s2,
            position_m: measured.position_m,
            velocity_m_s: measured.velocity_m_s,
            error_m: output.error_m,
            error_rate_m_s: output.error_rate_m_s,
            torque_nm: torque,
            lyapunov: if torque == Vector3::zeros() {
                0.0
            } else {
                output.lyapunov
            },
            joint_angles_rad: self.feedback.angles_rad,
            joint_rates_rad_s: self.estimate.joint_rates_rad_s,
            period_error_s: timing.period_error_s,
            compute_s: timing.previous_compute_s,
            flags: sample_flags,
        });
        laps.lap(self.stats(), Stage::Publish);
    }
}

/// Times the cycle's stages into [`LoopStats::stages`]: one monotonic clock read per stage
/// (a vDSO call, no allocation, no lock).
struct StageClock {
    last: Instant,
}

impl StageClock {
    fn start() -> Self {
        Self {
            last: Instant::now(),
        }
    }

    /// The time since the last lap goes to `stage`.
    fn lap(&mut self, stats: &LoopStats, stage: Stage) {
        let now = Instant::now();
        stats.stages[stage as usize].record(now.duration_since(self.last).as_nanos() as u64);
        self.last = now;
    }
}

/// The cadence beats the loop: the drive's deadline anchor, one cycle, the drive's work between
/// cycles.
impl Beat for ControlLoop {
    /// Where the drive wants a deadline (see [`Drive::deadline_anchor`]).
    fn deadline_anchor(&self) -> Option<std::time::Instant> {
        self.drive.deadline_anchor()
    }

    fn cycle(&mut self, time: &CycleTime, timing: &CycleTiming) {
        ControlLoop::cycle(self, time, timing);
    }

    /// The drive's steering of the grid ([`Drive::deadline_shift_ns`]).
    fn deadline_shift_ns(&mut self) -> i64 {
        self.drive.deadline_shift_ns()
    }

    /// The drive's work between cycles ([`Drive::between_cycles`]), over the next period.
    fn between_cycles(&mut self) {
        let period_s = self.config.period_s;
        self.drive.between_cycles(period_s);
    }
}
