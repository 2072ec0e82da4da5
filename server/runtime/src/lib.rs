//! # trident-runtime
//!
//! The real-time runtime of the Trident manipulator: the control loop on its own thread, the
//! drive boundary, the supervisor, and the lock-free channels to the rest of the system. It
//! depends on the control core ([`trident_control`]) and on nothing of the server: no async
//! runtime, no web stack, no renderer.
//!
//! # Layout
//! - [`drive`]: the [`Drive`] trait (shaped for EtherCAT CiA 402 drives), its feedback and its
//!   typed [`DriveError`].
//! - [`cia402`]: CiA 402 states from the statusword, controlword commands, error-code texts.
//! - [`drive_monitor`]: [`DriveMonitor`], what a drive publishes per axis and per bus, in
//!   atomics.
//! - [`sim_drive`]: [`SimDrive`], the control core's plant behind that trait, with
//!   [`FaultInjector`].
//! - [`clock`]: [`MonotonicClock`] (absolute-deadline sleeps) and [`VirtualClock`] for tests.
//! - [`config`]: [`RuntimeConfig`]: period, real-time requests, limits, reactions, stop, jog.
//! - [`control_loop`]: [`ControlLoop::cycle`], the per-cycle pipeline over its parts:
//!   `supervisor` (mode, fault, checks), `active_motion` (hold, path, jog, the loaded
//!   trajectories), `controller_slot` (controller and bumpless transfer), `publish` (the
//!   sample and event rings).
//! - [`motion`]: the motion primitives: time-scaled paths with braking and blending, jog.
//! - [`command`]: commands, answers, the garbage hand-back.
//! - [`handle`]: [`RuntimeHandle`]: plan and validate on the caller's side, send, wait, read.
//! - [`cadence`], [`stepper`], [`loop_thread`]: the beat ([`Cadence`], each cycle's
//!   [`CycleTiming`]); the loop stepped on a virtual clock; the loop on its own OS thread.
//! - [`ring`]: the broadcast sample ring (also the latest-value buffer).
//! - [`sample`]: [`Sample`], [`Event`], [`Mode`], [`FaultKind`].
//! - [`timing`]: lock-free histograms and loop counters.
//! - [`realtime`]: SCHED_FIFO, CPU pinning, mlockall, and the report of what was granted.
//! - [`sim_rig`]: [`SimRig`], the simulated robot on a virtual clock in one call (tests,
//!   benchmarks, offline runs).
//! - [`loop_input`]: [`LoopInput`], what one cycle consumed (clock, tickets, commands, the
//!   drive's reading and every call's outcome), published beside its sample.
//! - [`replay`]: [`Replica`], the same [`ControlLoop`] built from a [`LoopState`] and fed a
//!   record; the payload [`Journal`]; [`ReplayFeed`].
//! - [`words`]: the bit-exact word format of the records.
//!
//! Data flow: callers push [`Command`]s through a [`RuntimeHandle`] (validation happens on the
//! caller's side first); the loop drains them at the start of each cycle, answers each, and
//! publishes one [`Sample`] per cycle into the ring that any number of readers follow, and
//! beside it the cycle's [`LoopInput`]: fed back through a [`Replica`], the inputs give the
//! same samples bit for bit.
//!
//! # Example
//! ```
//! use trident_control::ControllerGains;
//! use trident_control::trajectory::{CirclePath, Trajectory};
//! use trident_runtime::{Command, Mode, SimRig};
//!
//! // The simulated robot with the paper's plant, stepped on a virtual clock.
//! let mut rig = SimRig::paper(ControllerGains::NCT_PAPER_1);
//! rig.command(Command::Enable).unwrap();
//! rig.stepper.run(10);
//! assert_eq!(rig.stepper.mode(), Mode::Enabled);
//! // Plan the paper's circle with its approach move (validated on this side), load, start.
//! rig.load(Trajectory::Circle(CirclePath::paper()), true).unwrap();
//! rig.command(Command::Start).unwrap();
//! rig.stepper.run_for(1.0);
//! assert_eq!(rig.stepper.mode(), Mode::Running);
//! ```
//!
//! Replay: what the loop consumed, fed back through the same loop code.
//! ```
//! use trident_control::ControllerGains;
//! use trident_runtime::{Command, LoopInput, ReadOutcome, Replica, Sample, SimRig};
//!
//! let mut rig = SimRig::paper(ControllerGains::NCT_PAPER_1);
//! let feed = rig.handle.replay_feed();
//! let (mut inputs, mut samples) = (feed.inputs, rig.handle.subscribe());
//! rig.command(Command::Enable).unwrap();
//! rig.stepper.run(100);
//! let mut replica = Replica::new(feed.initial);
//! let (mut input, mut sample) = (LoopInput::default(), Sample::default());
//! while inputs.next(&mut input) == ReadOutcome::Record {
//!     assert_eq!(samples.next(&mut sample), ReadOutcome::Record);
//!     let replayed = replica.step(&input, &mut |c| feed.journal.take(c.ticket), None).unwrap();
//!     let same = replayed.sample.to_words() == sample.to_words();
//!     assert!(same, "cycle {} replays bit for bit", input.cycle);
//! }
//! ```

#![forbid(unsafe_code)]

mod active_motion;
pub mod cadence;
pub mod cia402;
pub mod clock;
pub mod command;
pub mod config;
pub mod control_loop;
mod controller_slot;
pub mod drive;
pub mod drive_monitor;
pub mod handle;
pub mod loop_input;
pub mod loop_thread;
pub mod motion;
mod publish;
pub mod realtime;
pub mod replay;
pub mod ring;
pub mod sample;
pub mod sim_drive;
pub mod sim_rig;
pub mod stepper;
mod supervisor;
pub mod timing;
pub mod velocity_filter;
pub mod words;

use std::sync::Arc;
use std::time::Duration;

use trident_control::estimation::{Estimator, EstimatorConfig, VelocitySource};
use trident_control::npd::GainError;
use trident_control::trajectory::TrajectoryError;
use trident_control::{Controller, ControllerConfig, RobotDescription, RobotModel};

pub use cadence::{Beat, Cadence, CycleTiming};
pub use cia402::Cia402State;
pub use clock::{Clock, MonotonicClock, VirtualClock};
pub use command::{Answer, Command, LoadedTrajectory, PendingAnswer, Refusal, StartAwayReason};
pub use config::{DEFAULT_FIFO_PRIORITY, FaultReaction, LoopCpu, RealtimeConfig, RuntimeConfig};
pub use control_loop::{ControlLoop, LoopState};
pub use drive::{
    CycleTime, Drive, DriveError, DriveFeedback, DriveInfo, DriveStartError, DriveState,
};
pub use drive_monitor::{AxisStatus, BusSnapshot, DriveMonitor, SimWatchdogTrip};
pub use handle::{ANSWER_TIMEOUT, LoadReport, PlannedMotion, RuntimeHandle};
pub use loop_input::{LOOP_INPUT_VERSION, LoopInput};
pub use loop_thread::Runtime;
pub use realtime::RealtimeReport;
pub use replay::{Journal, Payload, ReplayFeed, Replica};
pub use ring::{ReadOutcome, RingReader};
pub use sample::{Event, EventKind, FaultKind, Mode, Sample};
pub use sim_drive::{
    FaultInjector, SIM_WATCHDOG, SimDrive, SimDriveConfig, SimState, SimStateRecord,
};
pub use sim_rig::SimRig;
pub use stepper::Stepper;
pub use timing::{LoopStats, Stage, StageQuantiles, StatsSnapshot, ThreadUsage};

use control_loop::{LoopParts, LoopWiring};
use handle::Shared;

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
    Drive(#[from] DriveStartError),
    /// The simulated plant could not be built.
    #[error("{0}")]
    Plant(#[from] trident_control::plant::PlantError),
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
    /// A model to apply differs from the boot model in more than inertia and friction (the
    /// part named); nothing was sent.
    #[error("the model differs from the robot's in its {0}; only inertia and friction may change")]
    ModelMismatch(&'static str),
    /// The command queue is full.
    #[error("the command queue is full")]
    QueueFull,
    /// No answer in time (the loop is not running?).
    #[error("no answer from the control loop within {0:?}")]
    Timeout(Duration),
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
    let controller_config = controller;
    let controller = Box::new(Controller::new(&model, controller)?);
    let mut info = drive.start()?;
    let drive_monitor = drive.monitor();
    let mechanism = robot.mechanism();
    let filter = velocity_filter::choose(config.velocity_cutoff_hz, config.period_s, &info);
    info.details.extend(filter.note.clone());
    let estimator_config = EstimatorConfig {
        velocity: VelocitySource::Auto,
        cutoff_hz: filter.cutoff_hz,
    };
    let estimator = Estimator::new(mechanism, config.period_s, estimator_config);
    let (wiring, ends) = LoopWiring::new(
        drive,
        config.command_queue_capacity,
        config.sample_ring_capacity,
        config.event_ring_capacity,
    );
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
        estimator,
        controller,
        home_m: model.home_m,
        wiring,
    });
    let initial_state = control_loop.state();
    let handle = RuntimeHandle {
        shared: Arc::new(Shared {
            config,
            model,
            control: std::sync::Mutex::new(handle::ControlBasis {
                model,
                config: controller_config,
            }),
            mechanism,
            queue: ends.queue,
            garbage: ends.garbage,
            stops: ends.stops,
            stats: ends.stats,
            samples: ends.samples,
            events: ends.events,
            inputs: ends.inputs,
            journal: Arc::new(replay::Journal::default()),
            initial_state,
            outline_m: model.workspace_outline(),
            drive_monitor,
            drive_info: info.clone(),
            estimator: estimator_config,
            torque_limit_nm,
            loop_failure: std::sync::OnceLock::new(),
        }),
    };
    Ok((control_loop, handle))
}
