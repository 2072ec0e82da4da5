//! The real-time runtime: the control loop on its own thread, the drive interface, the
//! supervisor, and the lock-free channels to the rest of the system.
//!
//! # Layout
//! - [`drive`]: the [`Drive`] trait (shaped for EtherCAT CiA 402 drives) and its feedback types.
//! - [`sim_drive`]: [`SimDrive`], the control core's plant behind that trait, with
//!   [`FaultInjector`].
//! - [`clock`]: [`MonotonicClock`] (absolute-deadline sleeps) and [`VirtualClock`] for tests.
//! - [`config`]: [`RuntimeConfig`]: period, real-time requests, limits, reactions, stop, jog.
//! - [`control_loop`]: [`ControlLoop::cycle`], the per-cycle pipeline and the supervisor's
//!   state machine.
//! - [`motion`]: hold, time-scaled paths with braking and blending, jog.
//! - [`command`]: commands, answers, the garbage hand-back.
//! - [`ring`]: the broadcast sample ring (also the latest-value buffer).
//! - [`sample`]: [`Sample`], [`Event`], [`Mode`], [`FaultKind`].
//! - [`timing`]: lock-free histograms and loop counters.
//! - [`realtime`]: SCHED_FIFO, CPU pinning, mlockall, and the report of what was granted.
//!
//! Data flow: callers push [`Command`]s through a [`RuntimeHandle`] (validation happens on the
//! caller's side first); the loop drains them at the start of each cycle, answers each, and
//! publishes one [`Sample`] per cycle into the ring that any number of readers follow.

pub mod clock;
pub mod command;
pub mod config;
pub mod control_loop;
pub mod drive;
pub mod motion;
pub mod realtime;
pub mod ring;
pub mod sample;
pub mod sim_drive;
pub mod timing;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_queue::ArrayQueue;
use nalgebra::Vector2;
use trident_control::estimation::{Estimator, EstimatorConfig, VelocitySource};
use trident_control::kinematics::Mechanism;
use trident_control::npd::GainError;
use trident_control::trajectory::{
    LinePath, PathLimits, PathSummary, Trajectory, TrajectoryError, validate,
};
use trident_control::{Controller, ControllerConfig, RobotDescription, RobotModel};

pub use clock::{Clock, MonotonicClock, VirtualClock};
pub use command::{Answer, Command, LoadedTrajectory, PendingAnswer, Refusal};
pub use config::{FaultReaction, RuntimeConfig};
pub use control_loop::{ControlLoop, CycleTiming};
pub use drive::{CycleTime, Drive, DriveFeedback, DriveState};
pub use realtime::RealtimeReport;
pub use ring::{ReadOutcome, RingReader};
pub use sample::{Event, EventKind, FaultKind, Mode, Sample};
pub use sim_drive::{FaultInjector, SimDrive};
pub use timing::{LoopStats, StatsSnapshot};

use command::{AnswerSlot, Envelope, Garbage, StopRequests};
use control_loop::LoopParts;

/// Why the runtime could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// A configuration value is out of range.
    #[error("invalid runtime configuration: {0}")]
    Config(#[from] config::ConfigError),
    /// The robot description is invalid.
    #[error("{0}")]
    Robot(#[from] trident_control::robot::RobotError),
    /// The first controller's gains are invalid.
    #[error("invalid controller: {0}")]
    Gains(#[from] GainError),
    /// The drive did not start.
    #[error("the drive did not start: {0}")]
    Drive(String),
    /// The loop thread could not be spawned.
    #[error("cannot start the loop thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// Why a command did not take effect.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The trajectory failed validation (on the caller's side; nothing was sent).
    #[error("{0}")]
    Trajectory(#[from] TrajectoryError),
    /// The gains failed validation (nothing was sent).
    #[error("{0}")]
    Gains(#[from] GainError),
    /// The loop refused it; nothing changed.
    #[error("{0}")]
    Refused(Refusal),
    /// The command queue is full.
    #[error("the command queue is full")]
    QueueFull,
    /// No answer in time (the loop is not running?).
    #[error("no answer from the control loop within {0:?}")]
    Timeout(Duration),
}

/// A loaded trajectory's version and what validation found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadReport {
    /// The trajectory version the samples will carry.
    pub version: u64,
    /// Validation's summary of the path itself.
    pub summary: PathSummary,
    /// Length of the approach move that will be prepended, if any [m].
    pub approach_m: Option<f64>,
}

struct Shared {
    config: RuntimeConfig,
    model: RobotModel,
    mechanism: Mechanism,
    queue: Arc<ArrayQueue<Envelope>>,
    garbage: Arc<ArrayQueue<Garbage>>,
    stops: Arc<StopRequests>,
    stats: Arc<LoopStats>,
    samples: RingReader<Sample>,
    events: RingReader<Event>,
}

/// The rest of the system's side of the loop: send commands, read samples, events and
/// statistics. Cheap to clone; usable from any thread.
#[derive(Clone)]
pub struct RuntimeHandle {
    shared: Arc<Shared>,
}

/// How long the convenience methods wait for an answer.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

impl RuntimeHandle {
    /// The runtime's configuration.
    pub fn config(&self) -> &RuntimeConfig {
        &self.shared.config
    }

    /// The robot model the loop controls with.
    pub fn model(&self) -> &RobotModel {
        &self.shared.model
    }

    /// Drop whatever the loop handed back.
    pub fn collect_garbage(&self) {
        while self.shared.garbage.pop().is_some() {}
    }

    /// Queue `command`; the answer comes within a cycle or two.
    pub fn send(&self, command: Command) -> Result<PendingAnswer, CommandError> {
        self.collect_garbage();
        let answer = Arc::new(AnswerSlot::default());
        let envelope = Envelope {
            command,
            ticket: self.shared.stops.ticket(),
            answer: answer.clone(),
        };
        if self.shared.queue.push(envelope).is_err() {
            self.shared
                .stats
                .commands_dropped
                .fetch_add(1, Ordering::Relaxed);
            return Err(CommandError::QueueFull);
        }
        Ok(PendingAnswer::new(answer))
    }

    /// Send and wait; the accepted value (a version number where the command makes one).
    pub fn command(&self, command: Command, timeout: Duration) -> Result<u64, CommandError> {
        let pending = self.send(command)?;
        let answer = pending.wait(timeout);
        self.collect_garbage();
        match answer {
            Some(Answer::Accepted(v)) => Ok(v),
            Some(Answer::Refused(r)) => Err(CommandError::Refused(r)),
            None => Err(CommandError::Timeout(timeout)),
        }
    }

    /// Stop now: overtakes the queue (works even when it is full), cancels motion commands
    /// queued before it, and is never refused. Returns once the loop has applied it, or after
    /// `timeout`.
    pub fn stop(&self, timeout: Duration) -> Result<(), CommandError> {
        self.overtake(self.shared.stops.request_stop(), timeout)
    }

    /// E-stop now: torque off at the loop's next cycle, whatever is queued.
    pub fn estop(&self, timeout: Duration) -> Result<(), CommandError> {
        self.overtake(self.shared.stops.request_estop(), timeout)
    }

    fn overtake(&self, ticket: u64, timeout: Duration) -> Result<(), CommandError> {
        let deadline = std::time::Instant::now() + timeout;
        while self
            .shared
            .stats
            .stop_ticket_applied
            .load(Ordering::Acquire)
            < ticket
        {
            if std::time::Instant::now() >= deadline {
                return Err(CommandError::Timeout(timeout));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(())
    }

    /// Where the robot is or is being held: the reference while under control, else the
    /// estimate (home before the first cycle).
    pub fn current_position(&self) -> Vector2<f64> {
        match self.latest() {
            Some(s) if s.mode.is_controlled() => s.reference_m,
            Some(s) => s.position_m,
            None => self.shared.model.home_m,
        }
    }

    /// Validate `trajectory` against the robot (with the approach move from the current
    /// position when `approach`) without sending anything.
    pub fn check_trajectory(
        &self,
        trajectory: &Trajectory,
        approach: bool,
    ) -> Result<(PathSummary, Option<f64>), CommandError> {
        let limits = PathLimits {
            start_tolerance_m: self.shared.config.start_tolerance_m,
            ..PathLimits::with_margins(self.shared.model.margins)
        };
        let here = self.current_position();
        let summary = validate(trajectory, &self.shared.mechanism, &limits, None)?;
        let distance = (trajectory.start_m() - here).norm();
        if distance <= limits.start_tolerance_m {
            return Ok((summary, None));
        }
        if !approach {
            return Err(CommandError::Refused(Refusal::StartAway {
                distance_m: distance,
            }));
        }
        let line = LinePath::new(
            here,
            trajectory.start_m(),
            &self.shared.config.approach.motion_limits(),
        )?;
        validate(
            &Trajectory::Line(line),
            &self.shared.mechanism,
            &limits,
            None,
        )?;
        Ok((summary, Some(distance)))
    }

    /// Validate, then load `trajectory`.
    pub fn load(&self, trajectory: Trajectory, approach: bool) -> Result<LoadReport, CommandError> {
        let (summary, approach_m) = self.check_trajectory(&trajectory, approach)?;
        let version = self.command(
            Command::Load(Box::new(LoadedTrajectory {
                trajectory,
                approach,
            })),
            ANSWER_TIMEOUT,
        )?;
        Ok(LoadReport {
            version,
            summary,
            approach_m,
        })
    }

    /// Validate `config`, then switch to it; returns the new gains version.
    pub fn set_controller(&self, config: ControllerConfig) -> Result<u64, CommandError> {
        let controller = Controller::new(&self.shared.model, config)?;
        self.command(Command::SetController(Box::new(controller)), ANSWER_TIMEOUT)
    }

    /// A jog velocity (and heartbeat) [m/s].
    pub fn jog(&self, velocity_m_s: Vector2<f64>) -> Result<u64, CommandError> {
        self.command(Command::Jog { velocity_m_s }, ANSWER_TIMEOUT)
    }

    /// A sample reader that starts with the next sample.
    pub fn subscribe(&self) -> RingReader<Sample> {
        let mut r = self.shared.samples.clone();
        r.skip_to_latest();
        r
    }

    /// An event reader that starts with the oldest event still kept.
    pub fn subscribe_events(&self) -> RingReader<Event> {
        self.shared.events.clone()
    }

    /// The latest sample.
    pub fn latest(&self) -> Option<Sample> {
        self.shared.samples.clone().latest()
    }

    /// The loop's statistics now.
    pub fn stats(&self) -> StatsSnapshot {
        self.shared.stats.snapshot()
    }

    /// The live statistics (histogram buckets for export).
    pub fn loop_stats(&self) -> &LoopStats {
        &self.shared.stats
    }
}

/// Build the loop and its handle: validates the configuration, starts the drive, builds the
/// first controller. Nothing runs until [`Runtime::spawn`] or [`Stepper::new`].
pub fn build(
    config: RuntimeConfig,
    robot: &RobotDescription,
    mut drive: Box<dyn Drive>,
    controller: ControllerConfig,
) -> Result<(ControlLoop, RuntimeHandle), RuntimeError> {
    config.validate()?;
    robot.validate()?;
    let model = RobotModel::new(robot);
    let controller = Box::new(Controller::new(&model, controller)?);
    let info = drive.start().map_err(RuntimeError::Drive)?;
    let mechanism = Mechanism::from_description(robot);
    let estimator = Estimator::new(
        mechanism,
        config.period_s,
        EstimatorConfig {
            velocity: VelocitySource::Auto,
            cutoff_hz: config.velocity_cutoff_hz,
        },
    );
    let queue = Arc::new(ArrayQueue::new(config.command_queue_capacity));
    // Room for every queued command plus the objects each can retire.
    let garbage = Arc::new(ArrayQueue::new(4 * config.command_queue_capacity + 16));
    let stops = Arc::new(StopRequests::default());
    let stats = Arc::new(LoopStats::default());
    let (samples, sample_reader) = ring::broadcast_ring(config.sample_ring_capacity);
    let (events, event_reader) = ring::broadcast_ring(config.event_ring_capacity);
    let torque_limit_nm = config
        .limits
        .torque_limit_nm
        .unwrap_or(f64::INFINITY)
        .min(model.torque_limit_nm)
        .min(info.torque_limit_nm);
    let control_loop = ControlLoop::new(LoopParts {
        config,
        mechanism,
        path_margins: model.margins,
        torque_limit_nm,
        drive,
        estimator,
        controller,
        home_m: model.home_m,
        queue: queue.clone(),
        garbage: garbage.clone(),
        stops: stops.clone(),
        samples,
        events,
        stats: stats.clone(),
    });
    let handle = RuntimeHandle {
        shared: Arc::new(Shared {
            config,
            model,
            mechanism,
            queue,
            garbage,
            stops,
            stats,
            samples: sample_reader,
            events: event_reader,
        }),
    };
    Ok((control_loop, handle))
}

/// Keeps the beat: sleeps to each absolute deadline, measures period error and compute time,
/// counts overruns and skips deadlines that have already passed.
pub struct Cadence {
    period_ns: u64,
    deadline_ns: Option<u64>,
    previous_deadline_ns: Option<u64>,
    consecutive_overruns: u64,
    previous_compute_s: f64,
    previous_period_error_s: f64,
    stats: Arc<LoopStats>,
}

impl Cadence {
    /// A cadence for `period_s`, recording into `stats`.
    pub fn new(period_s: f64, stats: Arc<LoopStats>) -> Self {
        Self {
            period_ns: (period_s * 1e9).round() as u64,
            deadline_ns: None,
            previous_deadline_ns: None,
            consecutive_overruns: 0,
            previous_compute_s: 0.0,
            previous_period_error_s: 0.0,
            stats,
        }
    }

    /// Wait for the next deadline and run one cycle.
    pub fn run_cycle<C: Clock>(&mut self, clock: &mut C, control: &mut ControlLoop) {
        let deadline = *self
            .deadline_ns
            .get_or_insert_with(|| clock.now_ns() + self.period_ns);
        clock.sleep_until_ns(deadline);
        let start = clock.now_ns();
        let period_error_ns = start.saturating_sub(deadline);
        self.stats.period_error.record(period_error_ns);
        let dt_s = self
            .previous_deadline_ns
            .map_or(0.0, |p| (deadline - p) as f64 * 1e-9);
        self.previous_period_error_s = period_error_ns as f64 * 1e-9;
        control.cycle(
            &CycleTime {
                now_ns: start,
                dt_s,
            },
            &CycleTiming {
                period_error_s: self.previous_period_error_s,
                previous_compute_s: self.previous_compute_s,
                consecutive_overruns: self.consecutive_overruns,
            },
        );
        let end = clock.now_ns();
        let compute_ns = end.saturating_sub(start);
        self.stats.compute.record(compute_ns);
        self.stats.cycles.fetch_add(1, Ordering::Relaxed);
        self.previous_compute_s = compute_ns as f64 * 1e-9;
        let mut next = deadline + self.period_ns;
        if end > next {
            self.stats.overruns.fetch_add(1, Ordering::Relaxed);
            self.consecutive_overruns += 1;
            self.stats
                .max_consecutive_overruns
                .fetch_max(self.consecutive_overruns, Ordering::Relaxed);
            // Skip the deadlines already gone: catching up in a burst helps nobody.
            let missed = (end - next) / self.period_ns + 1;
            next += missed * self.period_ns;
            self.stats
                .missed_deadlines
                .fetch_add(missed, Ordering::Relaxed);
        } else {
            self.consecutive_overruns = 0;
        }
        self.previous_deadline_ns = Some(deadline);
        self.deadline_ns = Some(next);
    }
}

/// The loop run in the calling thread on a [`VirtualClock`]: deterministic, as fast as
/// possible. For tests and offline runs.
pub struct Stepper {
    control_loop: ControlLoop,
    cadence: Cadence,
    clock: VirtualClock,
}

impl Stepper {
    /// Step `control_loop` on `clock` (share the clock with a [`SimDrive`] so stalls count).
    pub fn new(control_loop: ControlLoop, handle: &RuntimeHandle, clock: VirtualClock) -> Self {
        Self {
            cadence: Cadence::new(handle.config().period_s, handle.shared.stats.clone()),
            control_loop,
            clock,
        }
    }

    /// Run `n` cycles.
    pub fn run(&mut self, n: usize) {
        for _ in 0..n {
            self.cadence
                .run_cycle(&mut self.clock, &mut self.control_loop);
        }
    }

    /// Run cycles for `seconds` of control time.
    pub fn run_for(&mut self, seconds: f64) {
        let n = (seconds / self.control_loop_period_s()).round() as usize;
        self.run(n);
    }

    fn control_loop_period_s(&self) -> f64 {
        self.cadence.period_ns as f64 * 1e-9
    }

    /// The loop's mode now.
    pub fn mode(&self) -> Mode {
        self.control_loop.mode()
    }

    /// The virtual clock.
    pub fn clock(&self) -> &VirtualClock {
        &self.clock
    }
}

/// The loop running on its own OS thread.
pub struct Runtime {
    handle: RuntimeHandle,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<ControlLoop>>,
    realtime: RealtimeReport,
}

impl Runtime {
    /// Start the loop thread on `clock`; returns once the thread has applied its real-time
    /// settings (see [`Runtime::realtime`]).
    pub fn spawn<C: Clock + 'static>(
        mut control_loop: ControlLoop,
        handle: RuntimeHandle,
        mut clock: C,
    ) -> Result<Self, RuntimeError> {
        let shutdown = Arc::new(AtomicBool::new(false));
        let stop = shutdown.clone();
        let config = *handle.config();
        let stats = handle.shared.stats.clone();
        let (report_tx, report_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("trident-rt".into())
            .spawn(move || {
                let (report, _guard) = realtime::apply(&config.realtime);
                let _ = report_tx.send(report);
                let mut cadence = Cadence::new(config.period_s, stats);
                while !stop.load(Ordering::Relaxed) {
                    cadence.run_cycle(&mut clock, &mut control_loop);
                }
                control_loop.drive_mut().stop();
                control_loop
            })?;
        let realtime = report_rx.recv().unwrap_or(RealtimeReport {
            fifo: realtime::Grant::Refused("loop thread ended early".into()),
            cpu: realtime::Grant::Refused("loop thread ended early".into()),
            memory_lock: realtime::Grant::Refused("loop thread ended early".into()),
            cpu_dma_latency: realtime::Grant::Refused("loop thread ended early".into()),
            timer_slack: realtime::Grant::Refused("loop thread ended early".into()),
        });
        Ok(Self {
            handle,
            shutdown,
            thread: Some(thread),
            realtime,
        })
    }

    /// The handle for commands and samples.
    pub fn handle(&self) -> &RuntimeHandle {
        &self.handle
    }

    /// What the OS granted the loop thread.
    pub fn realtime(&self) -> &RealtimeReport {
        &self.realtime
    }

    /// Stop the loop (the drive is disabled and stopped) and return its final statistics.
    pub fn shutdown(mut self) -> StatsSnapshot {
        self.stop_thread();
        self.handle.stats()
    }

    fn stop_thread(&mut self) {
        self.shutdown.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.handle.collect_garbage();
    }
}

impl Drop for Runtime {
    fn drop(&mut self) {
        self.stop_thread();
    }
}
