//! One control cycle: read the drive → estimate → supervise → reference → controller → limits →
//! write → publish. [`ControlLoop::cycle`] allocates nothing, takes no lock, logs nothing and
//! does no I/O beyond the drive; the supervisor's state machine lives here too.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use crossbeam_queue::ArrayQueue;
use nalgebra::{Vector2, Vector3};
use trident_control::estimation::{Estimate, Estimator};
use trident_control::kinematics::{Mechanism, SingularityMargins};
use trident_control::plant::EncoderReading;
use trident_control::trajectory::LinePath;
use trident_control::{
    ControlInput, ControlOutput, Controller, MeasuredState, Reference, Status,
    controller::ControlFault,
};

use super::command::{Answer, Command, Envelope, Garbage, LoadedTrajectory, Refusal, StopRequests};
use super::config::{FaultReaction, RuntimeConfig};
use super::drive::{CycleTime, Drive, DriveFeedback, DriveState};
use super::motion::{Blend, Jog, PathCursor, blend};
use super::ring::RingWriter;
use super::sample::{Event, EventKind, FaultKind, Mode, Sample, flags};
use super::timing::LoopStats;

/// Commands taken from the queue per cycle at most (the rest wait for the next cycle).
pub const MAX_COMMANDS_PER_CYCLE: usize = 8;

/// What the scheduler measured about the cycle that is starting.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleTiming {
    /// This cycle's start minus its deadline [s].
    pub period_error_s: f64,
    /// The previous cycle's compute time [s].
    pub previous_compute_s: f64,
    /// Overruns in a row up to the previous cycle.
    pub consecutive_overruns: u64,
}

// Fixed-size on purpose: boxing the path variant would allocate on the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    Hold,
    Path {
        cursor: PathCursor,
        blend: Option<Blend>,
    },
    Jog(Jog),
}

/// The loop's whole state. Built by [`super::build`]; run by [`super::Runtime`] on its own
/// thread or stepped by [`super::Stepper`] on a virtual clock.
pub struct ControlLoop {
    config: RuntimeConfig,
    mechanism: Mechanism,
    runtime_margins: SingularityMargins,
    path_margins: SingularityMargins,
    torque_limit_nm: f64,
    drive: Box<dyn Drive>,
    estimator: Estimator,
    controller: Box<Controller>,
    previous_controller: Option<Box<Controller>>,
    transfer_elapsed_s: f64,
    gains_version: u64,
    loaded: Option<Box<LoadedTrajectory>>,
    trajectory_version: u64,
    replaced: Option<Box<LoadedTrajectory>>,
    motion: Motion,
    motion_fresh: bool,
    mode: Mode,
    fault: FaultKind,
    fault_stop: bool,
    stop_started_s: f64,
    enable_started_s: f64,
    following_since_s: Option<f64>,
    saturated_since_s: Option<f64>,
    hold_m: Vector2<f64>,
    feedback: DriveFeedback,
    previous_timestamp_ns: u64,
    estimate: Estimate,
    output: ControlOutput,
    transfer_output: ControlOutput,
    time_s: f64,
    seq: u64,
    queue: Arc<ArrayQueue<Envelope>>,
    garbage: Arc<ArrayQueue<Garbage>>,
    stops: Arc<StopRequests>,
    applied_stop: u64,
    applied_estop: u64,
    samples: RingWriter<Sample>,
    events: RingWriter<Event>,
    stats: Arc<LoopStats>,
}

/// The parts [`ControlLoop::new`] takes.
pub(crate) struct LoopParts {
    pub config: RuntimeConfig,
    pub mechanism: Mechanism,
    pub path_margins: SingularityMargins,
    pub torque_limit_nm: f64,
    pub drive: Box<dyn Drive>,
    pub estimator: Estimator,
    pub controller: Box<Controller>,
    pub home_m: Vector2<f64>,
    pub queue: Arc<ArrayQueue<Envelope>>,
    pub garbage: Arc<ArrayQueue<Garbage>>,
    pub stops: Arc<StopRequests>,
    pub samples: RingWriter<Sample>,
    pub events: RingWriter<Event>,
    pub stats: Arc<LoopStats>,
}

fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

impl ControlLoop {
    pub(crate) fn new(p: LoopParts) -> Self {
        let f = p.config.limits.margin_fraction;
        let mut controller = p.controller;
        controller.set_torque_limit(p.torque_limit_nm);
        Self {
            runtime_margins: SingularityMargins {
                min_sin_passive: p.path_margins.min_sin_passive * f,
                sigma_min_u: p.path_margins.sigma_min_u * f,
            },
            path_margins: p.path_margins,
            config: p.config,
            mechanism: p.mechanism,
            torque_limit_nm: p.torque_limit_nm,
            drive: p.drive,
            estimator: p.estimator,
            controller,
            previous_controller: None,
            transfer_elapsed_s: 0.0,
            gains_version: 1,
            loaded: None,
            trajectory_version: 0,
            replaced: None,
            motion: Motion::Hold,
            motion_fresh: false,
            mode: Mode::Disabled,
            fault: FaultKind::None,
            fault_stop: false,
            stop_started_s: 0.0,
            enable_started_s: 0.0,
            following_since_s: None,
            saturated_since_s: None,
            hold_m: p.home_m,
            feedback: DriveFeedback::default(),
            previous_timestamp_ns: 0,
            estimate: Estimate {
                position_m: p.home_m,
                ..Estimate::default()
            },
            output: ControlOutput::default(),
            transfer_output: ControlOutput::default(),
            time_s: 0.0,
            seq: 0,
            queue: p.queue,
            garbage: p.garbage,
            stops: p.stops,
            applied_stop: 0,
            applied_estop: 0,
            samples: p.samples,
            events: p.events,
            stats: p.stats,
        }
    }

    /// The mode now.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The drive (to stop it when the loop ends).
    pub fn drive_mut(&mut self) -> &mut dyn Drive {
        self.drive.as_mut()
    }

    fn event(&mut self, kind: EventKind) {
        self.events.push(&Event {
            seq: self.seq,
            time_s: self.time_s,
            kind,
        });
    }

    fn set_mode(&mut self, mode: Mode) {
        if mode != self.mode {
            let from = self.mode;
            self.mode = mode;
            self.event(EventKind::ModeChanged { from, to: mode });
        }
    }

    /// Hand `garbage` back to be dropped off this thread.
    fn retire(&mut self, garbage: Garbage) {
        if let Err(garbage) = self.garbage.push(garbage) {
            // The caller side has not collected for a long time; dropping here is the lesser evil.
            self.stats.garbage_overflow.fetch_add(1, Ordering::Relaxed);
            drop(garbage);
        }
    }

    fn torque_on(&self) -> bool {
        self.mode.is_controlled() || (self.mode == Mode::Fault && self.fault_stop)
    }

    /// The reference the robot is following now (or would hold).
    fn current_reference(&self) -> Reference {
        match &self.motion {
            Motion::Hold => Reference::hold(self.hold_m),
            Motion::Path { cursor, blend: b } => {
                let Some(loaded) = &self.loaded else {
                    return Reference::hold(self.hold_m);
                };
                let to = cursor.sample(&loaded.trajectory);
                match (b, &self.replaced) {
                    (Some(b), Some(old)) => {
                        let from = b.from.sample(&old.trajectory);
                        blend(&from, &to, b.elapsed_s, b.duration_s)
                    }
                    _ => to,
                }
            }
            Motion::Jog(jog) => jog.reference(),
        }
    }

    /// Latch `kind`. A controlled-stop reaction only applies while under control.
    fn latch(&mut self, kind: FaultKind, detail: f64, reaction: FaultReaction) {
        if matches!(self.mode, Mode::Fault | Mode::EStop) {
            return;
        }
        let controlled = reaction == FaultReaction::StopThenTorqueOff && self.mode.is_controlled();
        self.fault = kind;
        self.set_mode(Mode::Fault);
        self.event(EventKind::Fault {
            kind,
            controlled_stop: controlled,
            detail,
        });
        if controlled {
            self.fault_stop = true;
            self.begin_stop();
        } else {
            self.torque_off();
        }
    }

    fn torque_off(&mut self) {
        self.fault_stop = false;
        self.drive.disable();
        self.hold_m = self.estimate.position_m;
        self.end_motion();
    }

    /// Drop the current motion (the loaded trajectory stays loaded).
    fn end_motion(&mut self) {
        self.motion = Motion::Hold;
        if let Some(old) = self.replaced.take() {
            self.retire(Garbage::Trajectory(old));
        }
    }

    fn begin_stop(&mut self) {
        self.stop_started_s = self.time_s;
        let stop = self.config.stop;
        match &mut self.motion {
            Motion::Hold => {}
            Motion::Path { cursor, blend: b } => {
                if let Some(loaded) = &self.loaded {
                    cursor.brake(&loaded.trajectory, &stop);
                }
                if let (Some(b), Some(old)) = (b, &self.replaced) {
                    b.from.brake(&old.trajectory, &stop);
                }
            }
            Motion::Jog(jog) => jog.stop(),
        }
    }

    fn start_motion(&mut self) -> Answer {
        let Some(loaded) = &self.loaded else {
            return Answer::Refused(Refusal::NoTrajectory);
        };
        let start = loaded.trajectory.start_m();
        let distance_m = (start - self.hold_m).norm();
        let approach = if distance_m > self.config.start_tolerance_m {
            if !loaded.approach {
                return Answer::Refused(Refusal::StartAway { distance_m });
            }
            LinePath::new(self.hold_m, start, &self.config.approach.motion_limits()).ok()
        } else {
            None
        };
        self.motion = Motion::Path {
            cursor: PathCursor::new(approach),
            blend: None,
        };
        self.motion_fresh = true;
        self.set_mode(Mode::Running);
        Answer::Accepted(self.trajectory_version)
    }

    fn load(&mut self, new: Box<LoadedTrajectory>) -> Answer {
        let start = new.trajectory.start_m();
        match self.mode {
            Mode::Stopping | Mode::Jogging => {
                self.retire(Garbage::Trajectory(new));
                Answer::Refused(Refusal::NotAllowed { mode: self.mode })
            }
            Mode::Running => {
                if matches!(self.motion, Motion::Path { blend: Some(_), .. }) {
                    self.retire(Garbage::Trajectory(new));
                    return Answer::Refused(Refusal::Blending);
                }
                let here = self.current_reference().position_m;
                let distance_m = (start - here).norm();
                let approach = if distance_m > self.config.start_tolerance_m {
                    if !new.approach {
                        self.retire(Garbage::Trajectory(new));
                        return Answer::Refused(Refusal::StartAway { distance_m });
                    }
                    LinePath::new(here, start, &self.config.approach.motion_limits()).ok()
                } else {
                    None
                };
                let Motion::Path { cursor, .. } = self.motion else {
                    self.retire(Garbage::Trajectory(new));
                    return Answer::Refused(Refusal::NotAllowed { mode: self.mode });
                };
                let old = self.loaded.replace(new);
                self.replaced = old;
                self.motion = Motion::Path {
                    cursor: PathCursor::new(approach),
                    blend: Some(Blend {
                        from: cursor,
                        elapsed_s: 0.0,
                        duration_s: self.config.blend_s,
                    }),
                };
                self.motion_fresh = true;
                self.trajectory_loaded()
            }
            _ => {
                if self.mode == Mode::Enabled && !new.approach {
                    let distance_m = (start - self.hold_m).norm();
                    if distance_m > self.config.start_tolerance_m {
                        self.retire(Garbage::Trajectory(new));
                        return Answer::Refused(Refusal::StartAway { distance_m });
                    }
                }
                if let Some(old) = self.loaded.replace(new) {
                    self.retire(Garbage::Trajectory(old));
                }
                self.trajectory_loaded()
            }
        }
    }

    fn trajectory_loaded(&mut self) -> Answer {
        self.trajectory_version += 1;
        let duration_s = self
            .loaded
            .as_ref()
            .map_or(0.0, |l| l.trajectory.duration_s());
        self.event(EventKind::TrajectoryLoaded {
            version: self.trajectory_version,
            duration_s,
        });
        Answer::Accepted(self.trajectory_version)
    }

    fn set_controller(&mut self, mut new: Box<Controller>) -> Answer {
        new.set_torque_limit(self.torque_limit_nm);
        let old = std::mem::replace(&mut self.controller, new);
        if self.config.transfer_s > 0.0 && self.torque_on() {
            if let Some(oldest) = self.previous_controller.replace(old) {
                self.retire(Garbage::Controller(oldest));
            }
            self.transfer_elapsed_s = 0.0;
        } else {
            self.retire(Garbage::Controller(old));
        }
        self.gains_version += 1;
        self.event(EventKind::GainsChanged {
            version: self.gains_version,
            kind: self.controller.kind(),
        });
        Answer::Accepted(self.gains_version)
    }

    fn handle(&mut self, mut envelope: Envelope) {
        let mode = self.mode;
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
                    self.retire(Garbage::Trajectory(t));
                }
                Answer::Refused(Refusal::Cancelled)
            }
            Command::Enable => match mode {
                Mode::Disabled => {
                    self.drive.enable();
                    self.enable_started_s = self.time_s;
                    self.set_mode(Mode::Enabling);
                    Answer::Accepted(0)
                }
                Mode::Fault | Mode::EStop => Answer::Refused(Refusal::NotAllowed { mode }),
                _ => Answer::Accepted(0),
            },
            Command::Disable => {
                if self.torque_on() || mode == Mode::Enabling {
                    self.torque_off();
                }
                if !matches!(mode, Mode::Fault | Mode::EStop) {
                    self.set_mode(Mode::Disabled);
                }
                Answer::Accepted(0)
            }
            Command::Start => match mode {
                Mode::Enabled => self.start_motion(),
                Mode::Disabled | Mode::Enabling | Mode::Fault | Mode::EStop => {
                    Answer::Refused(Refusal::NotEnabled { mode })
                }
                _ => Answer::Refused(Refusal::NotAllowed { mode }),
            },
            Command::Stop => {
                self.apply_stop();
                Answer::Accepted(0)
            }
            Command::EStop => {
                self.apply_estop();
                Answer::Accepted(0)
            }
            Command::Reset => match mode {
                Mode::Fault | Mode::EStop => {
                    if self.fault_stop {
                        self.torque_off();
                    }
                    self.drive.reset_fault();
                    self.fault = FaultKind::None;
                    self.set_mode(Mode::Disabled);
                    Answer::Accepted(0)
                }
                Mode::Disabled => Answer::Accepted(0),
                _ => Answer::Refused(Refusal::NotAllowed { mode }),
            },
            Command::Load(_) => {
                let Command::Load(new) = std::mem::replace(&mut envelope.command, Command::Taken)
                else {
                    unreachable!("matched Load above")
                };
                self.load(new)
            }
            Command::SetController(_) => {
                let Command::SetController(new) =
                    std::mem::replace(&mut envelope.command, Command::Taken)
                else {
                    unreachable!("matched SetController above")
                };
                self.set_controller(new)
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
                            let mut jog = Jog::new(self.hold_m, self.time_s);
                            jog.command(*velocity_m_s, self.time_s);
                            self.motion = Motion::Jog(jog);
                            self.motion_fresh = true;
                            self.set_mode(Mode::Jogging);
                            Answer::Accepted(0)
                        }
                        Mode::Jogging => {
                            if let Motion::Jog(jog) = &mut self.motion {
                                jog.command(*velocity_m_s, self.time_s);
                            }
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
        self.retire(Garbage::Envelope(envelope));
    }

    fn apply_stop(&mut self) {
        if matches!(self.mode, Mode::Running | Mode::Jogging) {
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
        if estop > self.applied_estop {
            self.applied_estop = estop;
            self.apply_estop();
        }
        if stop > self.applied_stop {
            self.applied_stop = stop;
            self.apply_stop();
        }
        self.stats
            .stop_ticket_applied
            .fetch_max(stop.max(estop), Ordering::Release);
    }

    /// Checks on the feedback and the estimate, before the reference is computed.
    fn supervise(&mut self, time: &CycleTime, timing: &CycleTiming, estimate_ok: bool) {
        if matches!(self.mode, Mode::Fault | Mode::EStop) {
            return;
        }
        let fb = self.feedback;
        if fb.state == DriveState::Fault {
            return self.latch(
                FaultKind::Drive,
                fb.fault_code as f64,
                FaultReaction::TorqueOff,
            );
        }
        if !estimate_ok {
            return self.latch(FaultKind::NonFinite, 0.0, FaultReaction::TorqueOff);
        }
        let watched = self.mode.is_controlled() || self.mode == Mode::Enabling;
        let age_s = time.now_ns.saturating_sub(fb.timestamp_ns) as f64 * 1e-9;
        if watched && age_s > self.config.limits.feedback_watchdog_s {
            return self.latch(FaultKind::StaleFeedback, age_s, FaultReaction::TorqueOff);
        }
        if self.mode == Mode::Enabling {
            if fb.state == DriveState::Enabled {
                self.hold_m = self.estimate.position_m;
                self.motion = Motion::Hold;
                self.following_since_s = None;
                self.saturated_since_s = None;
                self.set_mode(Mode::Enabled);
            } else if self.time_s - self.enable_started_s > self.config.limits.enable_timeout_s {
                let waited = self.time_s - self.enable_started_s;
                self.latch(FaultKind::EnableTimeout, waited, FaultReaction::TorqueOff);
            }
            return;
        }
        if !self.mode.is_controlled() {
            return;
        }
        if fb.state != DriveState::Enabled {
            // The drive dropped torque by itself (safe torque off, power loss).
            return self.latch(
                FaultKind::Drive,
                fb.fault_code as f64,
                FaultReaction::TorqueOff,
            );
        }
        let reactions = self.config.reactions;
        let limits = self.config.limits;
        if timing.consecutive_overruns > limits.max_consecutive_overruns as u64 {
            return self.latch(
                FaultKind::Overruns,
                timing.consecutive_overruns as f64,
                reactions.overruns,
            );
        }
        // The estimator evaluated the margins at this position already (an unreachable
        // position never gets here: the estimate itself fails).
        let margins = self.estimate.margins;
        if !margins.satisfies(&self.runtime_margins) {
            return self.latch(
                FaultKind::Workspace,
                margins.min_sin_passive,
                reactions.workspace,
            );
        }
        let joint_speed = self.estimate.joint_rates_rad_s.amax();
        if joint_speed > limits.max_joint_speed_rad_s {
            self.latch(FaultKind::JointSpeed, joint_speed, reactions.joint_speed);
        }
    }

    /// Move the motion on by `dt_s` and handle its completion.
    fn advance_motion(&mut self, dt_s: f64) {
        let dt_s = if self.motion_fresh { 0.0 } else { dt_s };
        self.motion_fresh = false;
        let now = self.time_s;
        let jog_config = self.config.jog;
        let margins = self.path_margins;
        match &mut self.motion {
            Motion::Hold => {}
            Motion::Path { cursor, blend: b } => {
                cursor.advance(dt_s);
                if let Some(b) = b {
                    b.from.advance(dt_s);
                    b.elapsed_s += dt_s;
                }
            }
            Motion::Jog(jog) => jog.advance(dt_s, now, &jog_config, &self.mechanism, &margins),
        }
        // Blend finished: the replaced trajectory can go.
        if let Motion::Path { blend: b, .. } = &mut self.motion
            && b.is_some_and(|b| b.elapsed_s >= b.duration_s)
        {
            *b = None;
            if let Some(old) = self.replaced.take() {
                self.retire(Garbage::Trajectory(old));
            }
        }
        let speed = self.estimate.velocity_m_s.norm();
        let standstill = speed < self.config.stop.standstill_speed_m_s;
        let done = match (&self.motion, &self.loaded) {
            (Motion::Path { cursor, blend: b }, Some(loaded)) => {
                b.is_none() && cursor.is_done(&loaded.trajectory)
            }
            (Motion::Jog(jog), _) => jog.is_stopping() && jog.is_at_rest(),
            (Motion::Hold, _) | (Motion::Path { .. }, None) => true,
        };
        let stopping_too_long = now - self.stop_started_s > self.config.stop.time_limit_s;
        let jog_braking = matches!(&self.motion, Motion::Jog(jog) if jog.is_stopping());
        match self.mode {
            Mode::Running if done => {
                self.hold_m = self.current_reference().position_m;
                self.motion = Motion::Hold;
                let version = self.trajectory_version;
                self.event(EventKind::TrajectoryDone { version });
                self.set_mode(Mode::Enabled);
            }
            Mode::Jogging if jog_braking => {
                // Heartbeats stopped: the jog is braking by itself.
                self.stop_started_s = now;
                self.set_mode(Mode::Stopping);
            }
            Mode::Stopping if done && standstill => {
                self.hold_m = self.current_reference().position_m;
                self.motion = Motion::Hold;
                self.set_mode(Mode::Enabled);
            }
            Mode::Stopping if stopping_too_long => {
                self.latch(FaultKind::StopTimeout, speed, FaultReaction::TorqueOff);
            }
            Mode::Fault if self.fault_stop && ((done && standstill) || stopping_too_long) => {
                self.torque_off();
            }
            _ => {}
        }
    }

    /// One control cycle at `time`.
    pub fn cycle(&mut self, time: &CycleTime, timing: &CycleTiming) {
        self.time_s += time.dt_s;
        self.take_stop_requests();
        for _ in 0..MAX_COMMANDS_PER_CYCLE {
            match self.queue.pop() {
                Some(envelope) => self.handle(envelope),
                None => break,
            }
        }
        let mut sample_flags = 0;
        if timing.consecutive_overruns > 0 {
            sample_flags |= flags::OVERRUN;
        }

        // Read and estimate.
        let read_ok = self.drive.read(time, &mut self.feedback).is_ok();
        if read_ok && self.feedback.timestamp_ns == self.previous_timestamp_ns {
            sample_flags |= flags::STALE;
        }
        self.previous_timestamp_ns = self.feedback.timestamp_ns;
        let mut estimate_ok = true;
        if read_ok {
            let reading = EncoderReading {
                time_s: self.time_s,
                angles_rad: self.feedback.angles_rad,
                rates_rad_s: self.feedback.rates_rad_s,
            };
            let mut estimate = Estimate::default();
            match self.estimator.update(&reading, &mut estimate) {
                Ok(()) if estimate.position_m.iter().all(|v| v.is_finite()) => {
                    self.estimate = estimate;
                }
                _ => estimate_ok = false,
            }
        } else {
            sample_flags |= flags::STALE;
        }

        // Supervise, then the reference.
        self.supervise(time, timing, estimate_ok);
        self.advance_motion(time.dt_s);
        if !self.torque_on() && !matches!(self.mode, Mode::Enabling) {
            // Torque off: the reference follows the robot so that enabling starts from here.
            self.hold_m = self.estimate.position_m;
        }
        let reference = self.current_reference();
        if let Motion::Path { cursor, blend: b } = &self.motion {
            if cursor.in_approach() {
                sample_flags |= flags::APPROACH;
            }
            if b.is_some() {
                sample_flags |= flags::BLEND;
            }
        }

        // Controller and limits.
        let measured = MeasuredState {
            position_m: self.estimate.position_m,
            velocity_m_s: self.estimate.velocity_m_s,
        };
        let input = ControlInput {
            reference,
            measured,
        };
        let mut torque = Vector3::zeros();
        if self.torque_on() {
            let status = self.controller.update(&input, &mut self.output);
            torque = self.output.torque_nm;
            if let Some(previous) = &mut self.previous_controller {
                previous.update(&input, &mut self.transfer_output);
                let w = smoothstep(self.transfer_elapsed_s / self.config.transfer_s);
                torque = self.transfer_output.torque_nm * (1.0 - w) + torque * w;
                sample_flags |= flags::TRANSFER;
                self.transfer_elapsed_s += time.dt_s;
                if self.transfer_elapsed_s >= self.config.transfer_s {
                    let previous = self.previous_controller.take();
                    if let Some(p) = previous {
                        self.retire(Garbage::Controller(p));
                    }
                }
            }
            match status {
                Status::Fault(ControlFault::Kinematics(_)) => {
                    torque = Vector3::zeros();
                    self.latch(FaultKind::Workspace, f64::NAN, FaultReaction::TorqueOff);
                }
                Status::Fault(_) => {
                    torque = Vector3::zeros();
                    self.latch(FaultKind::NonFinite, 1.0, FaultReaction::TorqueOff);
                }
                Status::Ok | Status::Saturated => {}
            }
            if !torque.iter().all(|t| t.is_finite()) {
                torque = Vector3::zeros();
                self.latch(FaultKind::NonFinite, 1.0, FaultReaction::TorqueOff);
            }
            self.check_tracking();
            if !self.torque_on() {
                torque = Vector3::zeros();
            }
        } else {
            self.output = ControlOutput {
                error_m: reference.position_m - measured.position_m,
                error_rate_m_s: reference.velocity_m_s - measured.velocity_m_s,
                ..ControlOutput::default()
            };
            if let Some(p) = self.previous_controller.take() {
                self.retire(Garbage::Controller(p));
            }
        }
        for i in 0..3 {
            if self.output.saturated[i] && torque != Vector3::zeros() {
                sample_flags |= flags::SATURATED[i];
            }
        }
        if self.torque_on() {
            sample_flags |= flags::TORQUE_ON;
        }
        if self.mode == Mode::Fault && self.fault_stop {
            sample_flags |= flags::FAULT_STOP;
        }

        // Write, then publish.
        let _ = self.drive.write(&torque);
        let sample = Sample {
            seq: self.seq,
            time_s: self.time_s,
            timestamp_ns: time.now_ns,
            mode: self.mode,
            fault: self.fault,
            controller: self.controller.kind(),
            gains_version: self.gains_version,
            trajectory_version: self.trajectory_version,
            trajectory_time_s: match &self.motion {
                Motion::Path { cursor, .. } => cursor.time_s(),
                _ => 0.0,
            },
            reference_m: reference.position_m,
            reference_velocity_m_s: reference.velocity_m_s,
            reference_acceleration_m_s2: reference.acceleration_m_s2,
            position_m: measured.position_m,
            velocity_m_s: measured.velocity_m_s,
            error_m: self.output.error_m,
            error_rate_m_s: self.output.error_rate_m_s,
            torque_nm: torque,
            lyapunov: if torque == Vector3::zeros() {
                0.0
            } else {
                self.output.lyapunov
            },
            joint_angles_rad: self.feedback.angles_rad,
            joint_rates_rad_s: self.estimate.joint_rates_rad_s,
            period_error_s: timing.period_error_s,
            compute_s: timing.previous_compute_s,
            flags: sample_flags,
        };
        self.samples.push(&sample);
        self.seq += 1;
    }

    /// Following error and torque saturation, which need this cycle's controller output.
    fn check_tracking(&mut self) {
        if !self.mode.is_controlled() {
            return;
        }
        let now = self.time_s;
        let limits = self.config.limits;
        let reactions = self.config.reactions;
        let error = self.output.error_m.norm();
        if error > limits.following_error_m {
            let since = *self.following_since_s.get_or_insert(now);
            if now - since >= limits.following_error_timeout_s {
                self.following_since_s = None;
                return self.latch(FaultKind::FollowingError, error, reactions.following_error);
            }
        } else {
            self.following_since_s = None;
        }
        if self.output.saturated.iter().any(|s| *s) {
            let since = *self.saturated_since_s.get_or_insert(now);
            if now - since >= limits.torque_saturation_timeout_s {
                self.saturated_since_s = None;
                self.latch(FaultKind::TorqueLimit, now - since, reactions.torque_limit);
            }
        } else {
            self.saturated_since_s = None;
        }
    }
}
