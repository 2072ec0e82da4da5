//! The station: one home for the robot's services and their lifetimes.
//!
//! A [`Station`] owns everything that runs beside the loop for one robot: the drive, the
//! loop's [`RuntimeHandle`], the [`Registry`] of gains and paths and the [`RunIndex`], the
//! recorder, the rerun sink, the Foxglove feed, the fleet node, the alarm log and the
//! [jobs](jobs) that do long work. [`Station::start`] starts them in the one order that is
//! right (every reader of the rings made before the loop's first cycle) and
//! [`Station::stop`] stops them in the one order that is right (the robot brought to a stop
//! before the recording closes); `serve` and `rt-check` both use it, so the wiring exists once.
//!
//! The robot's views and commands ([`views`]) are the station's too: the HTTP handlers and the
//! fleet node only translate their requests and replies. Nothing here imports [`crate::api`]
//! or [`crate::fleet::page`] (a test checks it).
//!
//! # Layout
//! - [`drive`]: the drive the loop runs (simulated or EtherCAT).
//! - [`jobs`]: long work — one shape for identification, tuning and what comes after.
//! - [`alarms`]: every fault and e-stop latched since start, and who cleared it.
//! - [`history`]: what goes into the event log (the loop's events, what callers did and who,
//!   the server starting and stopping) and how it reads.
//! - [`model`]: the model the controllers cancel, by version (identified, applied, reverted).
//! - [`views`]: the robot, the controller, the drive, the runs and events as the API and the
//!   fleet show them; command errors in the station's own terms.
//! - [`work`]: the bodies of the station's jobs (live identification, tuning).
//!
//! # Example
//! ```no_run
//! use trident::config::ServerConfig;
//! use trident::station::{Station, StationOptions};
//!
//! let config = ServerConfig::default();
//! let work = tokio::runtime::Runtime::new().unwrap();
//! let station = Station::start(config, StationOptions::serve(work.handle().clone())).unwrap();
//! println!("{} cycles so far", station.runtime.stats().cycles);
//! let stats = station.stop();
//! ```

pub mod alarms;
pub mod drive;
pub mod history;
pub mod jobs;
pub mod model;
pub mod programs;
pub mod views;
pub mod work;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::broadcast;
use trident_control::{ControllerConfig, ControllerGains, PlantConfig, RobotDescription};
use trident_runtime::{
    self as runtime, Command, CommandError, FaultInjector, Mode, MonotonicClock, RealtimeReport,
    Runtime, RuntimeHandle, StatsSnapshot,
};

use crate::capture::store::{CaptureContext, CaptureStore};
use crate::capture::{CaptureBook, CaptureService};
use crate::config::ServerConfig;
use crate::fleet::FleetStats;
use crate::fleet::node::{FleetAccess, FleetNode};
use crate::foxglove::{FoxgloveFeed, FoxgloveStats};
use crate::recording::{
    EventLog, McapContext, Recorder, RecorderHealth, RecorderSettings, Registry, ReplaySource,
    Retention, RunIndex,
};
use crate::telemetry::FeedReaders;
use crate::viewer::sink::RerunSink;
use crate::viewer::{RerunTarget, SinkStats};
use crate::worker::StoppableThread;
use alarms::AlarmLog;
use jobs::JobBook;

/// The simulated drive's states kept for the recorder at most (it reads them every 20 ms:
/// 4096 are 8 s at 2 ms, 1 s at 0.25 ms).
const SIM_STATES_RING: usize = 4096;

/// The station could not start.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// A configuration or a file that does not fit (bad input).
    #[error("{0}")]
    Config(String),
    /// Anything else (a thread, the drive's bus).
    #[error("{0}")]
    Failure(String),
}

impl StationError {
    /// A configuration error from anything that prints.
    pub fn config(e: impl std::fmt::Display) -> Self {
        Self::Config(e.to_string())
    }
}

/// What the station starts beyond the loop (the rest comes from the [`ServerConfig`]).
#[derive(Debug, Clone)]
pub struct StationOptions {
    /// Record every run under `runs_dir` (the server always does; `rt-check` on request).
    pub record: bool,
    /// The configuration recorded in each run's manifest (tokens already removed).
    pub recorded_configuration: serde_json::Value,
    /// The gains the loop starts with (default: the configured controller's defaults).
    pub gains: Option<ControllerGains>,
    /// The async runtime the Foxglove feed's WebSocket server runs on (needed when the
    /// configuration has the feed on).
    pub work: Option<tokio::runtime::Handle>,
    /// The plant of the simulated drive (default: the configuration's `plant`).
    pub plant: Option<PlantConfig>,
    /// The robot (default: the configuration's `robot` file, else the shipped one).
    pub robot: Option<RobotDescription>,
}

impl StationOptions {
    /// What `trident serve` starts: every run recorded, the feed on `work`.
    pub fn serve(work: tokio::runtime::Handle) -> Self {
        Self {
            record: true,
            recorded_configuration: serde_json::Value::Null,
            gains: None,
            work: Some(work),
            plant: None,
            robot: None,
        }
    }
}

/// The services the station owns until it stops, in the order they stop.
#[derive(Default)]
struct Services {
    event_follower: Option<StoppableThread>,
    fleet_readers: Option<FeedReaders>,
    fleet: Option<FleetNode>,
    foxglove: Option<FoxgloveFeed>,
    recorder: Option<Recorder>,
    capture: Option<CaptureService>,
    viewer: Option<RerunSink>,
    runtime: Option<Runtime>,
}

/// The robot's services (see the module docs). Its fields are what the API and the fleet
/// read; the services themselves are stopped by [`Station::stop`].
pub struct Station {
    /// The configuration in effect.
    pub config: ServerConfig,
    /// The robot.
    pub robot: RobotDescription,
    /// The loop.
    pub runtime: RuntimeHandle,
    /// Gains and trajectories by version (shared with the recorder and the views).
    pub registry: Arc<Registry>,
    /// The motion programs kept, checked, by id.
    pub programs: programs::ProgramStore,
    /// The recorded runs (kept up to date by the recorder).
    pub runs: Arc<RunIndex>,
    /// The simulated drive's fault injector, when the drive is simulated.
    pub faults: Option<Arc<FaultInjector>>,
    /// The simulated drive's plant, when the drive is simulated.
    pub plant: Option<PlantConfig>,
    /// What the OS granted the loop thread.
    pub realtime: RealtimeReport,
    /// The loop's events as the stream's JSON text, for whoever listens.
    pub events: broadcast::Sender<String>,
    /// Every fault latched since start, and who cleared it.
    pub alarms: Arc<AlarmLog>,
    /// What happened and who did it, kept with the runs across restarts (in memory only when
    /// nothing is recorded).
    pub event_log: Arc<EventLog>,
    /// Faults latched since start, by kind name (for `/metrics`).
    pub fault_counts: Arc<Mutex<std::collections::HashMap<&'static str, u64>>>,
    /// Long work: identification, tuning.
    pub jobs: JobBook,
    /// The model the controllers cancel, by version.
    pub models: Arc<model::ModelBook>,
    /// The recorder's counters and alarm (all zero when nothing is recorded).
    pub recorder: Arc<RecorderHealth>,
    /// The rerun sink's counters, when one runs.
    pub viewer: Option<Arc<SinkStats>>,
    /// The Foxglove feed's counters, when it runs.
    pub foxglove: Option<Arc<FoxgloveStats>>,
    /// Where the Foxglove feed listens, when it runs.
    pub foxglove_addr: Option<SocketAddr>,
    /// The fleet node's counters, when the robot is on a fleet.
    pub fleet: Option<Arc<FleetStats>>,
    /// The triggered scope's and the flight recorder's captures (none with `scope.off`).
    pub captures: Option<Arc<CaptureBook>>,
    services: Mutex<Services>,
}

impl std::fmt::Debug for Station {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Station")
            .field("drive", &self.runtime.drive_info().kind)
            .field("runs_dir", &self.config.runs_dir)
            .finish_non_exhaustive()
    }
}

impl Station {
    /// Start every service of `config`, in order: the drive and the loop's parts, the registry
    /// and run index, the readers of the rings (recorder, rerun sink, Foxglove feed, fleet),
    /// then the loop thread, then the Foxglove server. The fleet node joins later
    /// ([`Station::join_fleet`]), once the dashboard's address is known.
    ///
    /// The Foxglove feed is an aid, not a condition of control: one that cannot listen is
    /// reported in the log and the station runs without it.
    pub fn start(config: ServerConfig, options: StationOptions) -> Result<Self, StationError> {
        let robot = match options.robot {
            Some(r) => r,
            None => match &config.robot {
                Some(p) => RobotDescription::from_file(p).map_err(StationError::config)?,
                None => RobotDescription::default_robot(),
            },
        };
        let plant = match options.plant {
            Some(p) => p,
            None => PlantConfig::load(&config.plant).map_err(StationError::config)?,
        };
        // The simulated drive's states for the replay record, as long as the loop's inputs are
        // kept (the recorder reads both as often).
        let states = options
            .record
            .then_some(SIM_STATES_RING.min(config.runtime.sample_ring_capacity));
        let drive::OpenedDrive {
            drive,
            faults,
            sim_states,
        } = drive::open_drive(&config.drive, &robot, &plant, &config.runtime, states)?;
        let plant = faults.is_some().then_some(plant);
        let gains = options
            .gains
            .unwrap_or_else(|| ControllerGains::default_for(config.controller));
        let (control_loop, handle) =
            runtime::build(config.runtime, &robot, drive, ControllerConfig::new(gains))
                .map_err(StationError::config)?;
        let registry = Arc::new(Registry::default());
        registry
            .gains
            .lock()
            .map_err(|e| StationError::Failure(e.to_string()))?
            .insert(1, gains);
        let runs = Arc::new(RunIndex::load(
            &config.runs_dir,
            Retention {
                max_runs: config.recorder.max_runs,
                max_total_bytes: config.recorder.max_total_bytes,
            },
        ));
        let events = broadcast::channel(1024).0;
        let event_log = Arc::new(if options.record {
            EventLog::open(&config.runs_dir, EventLog::CAPACITY)
        } else {
            EventLog::in_memory(EventLog::CAPACITY)
        });
        history::server_started(&event_log, &robot.name, handle.drive_info().kind, &gains);
        let mut services = Services::default();
        // Every reader of the rings before the loop starts, so each sees its first cycle.
        let mut recorder = Arc::new(RecorderHealth::default());
        if options.record {
            let started = Recorder::spawn(
                handle.subscribe(),
                Some(handle.subscribe_events()),
                RecorderSettings {
                    flush_interval_s: config.recorder.flush_interval_s,
                    configuration: options.recorded_configuration,
                    events: Some(events.clone()),
                    min_free_bytes: config.recorder.min_free_bytes,
                    mcap: config.recorder.mcap.then(|| McapContext {
                        robot: robot.clone(),
                        period_s: handle.config().period_s,
                        outline_m: handle.workspace_outline().to_vec(),
                        plant: plant.clone(),
                    }),
                    event_log: Some(event_log.clone()),
                    drive: Some(handle.drive_monitor().clone()),
                    derived_from: None,
                },
                registry.clone(),
                runs.clone(),
                config.recorder.mcap.then(|| ReplaySource {
                    feed: handle.replay_feed(),
                    sim_states,
                    drive: handle.drive_info().kind.to_string(),
                }),
            )
            .map_err(|e| {
                StationError::Config(format!("runs directory {}: {e}", config.runs_dir.display()))
            })?;
            recorder = started.health();
            services.recorder = Some(started);
        }
        if config.rerun.target != RerunTarget::Off {
            let sink = RerunSink::for_runtime(config.rerun.clone(), &handle, registry.clone())
                .map_err(|e| StationError::Config(e.0))?;
            services.viewer = Some(sink);
        }
        let captures = (!config.scope.off).then(|| {
            Arc::new(CaptureBook::new(
                &config.scope,
                handle.config().period_s,
                options.record.then(|| CaptureStore::new(&config.runs_dir)),
                CaptureContext {
                    robot: robot.clone(),
                    outline_m: handle.workspace_outline().to_vec(),
                },
            ))
        });
        if let Some(book) = &captures {
            services.capture = Some(
                CaptureService::spawn(book.clone(), handle.subscribe())
                    .map_err(|e| StationError::Failure(format!("the scope thread: {e}")))?,
            );
        }
        let foxglove_readers = (!config.foxglove.off).then(|| FeedReaders::new(&handle));
        let fleet = config.fleet.enabled().then(|| {
            services.fleet_readers = Some(FeedReaders::new(&handle));
            Arc::new(FleetStats::default())
        });
        // The loop's events are followed from its first cycle on: a fault latched before the
        // API serves is in the alarm list too.
        let alarms = Arc::new(AlarmLog::default());
        let fault_counts = Arc::new(Mutex::new(std::collections::HashMap::new()));
        services.event_follower = Some(
            follow_loop(
                handle.clone(),
                Followers {
                    alarms: alarms.clone(),
                    fault_counts: fault_counts.clone(),
                    events: events.clone(),
                    event_log: event_log.clone(),
                    registry: registry.clone(),
                },
            )
            .map_err(|e| StationError::Failure(format!("the loop's event follower: {e}")))?,
        );
        let loop_thread = Runtime::spawn(control_loop, handle.clone(), MonotonicClock)
            .map_err(|e| StationError::Failure(format!("the loop thread could not start: {e}")))?;
        let realtime = loop_thread.realtime().clone();
        services.runtime = Some(loop_thread);
        if let Some(faults) = &faults {
            panic_on_request(faults.clone());
        }
        if let Some(readers) = foxglove_readers {
            let work = options.work.as_ref().ok_or_else(|| {
                StationError::Failure("the Foxglove feed needs an async runtime".into())
            })?;
            match FoxgloveFeed::start(
                &config.foxglove.listen,
                config.foxglove.backlog_messages,
                work,
                readers,
                &handle,
                &robot,
                registry.clone(),
            ) {
                Ok(feed) => services.foxglove = Some(feed),
                Err(e) => {
                    tracing::error!(target: "trident::foxglove", "{e}; the live Foxglove view is off")
                }
            }
        }
        Ok(Self {
            viewer: services.viewer.as_ref().map(|v| v.stats()),
            foxglove: services.foxglove.as_ref().map(|f| f.stats()),
            foxglove_addr: services.foxglove.as_ref().map(|f| f.local_addr()),
            config,
            runtime: handle,
            registry,
            programs: programs::ProgramStore::default(),
            runs,
            faults,
            plant,
            realtime,
            events,
            alarms,
            fault_counts,
            jobs: JobBook::observed({
                let log = event_log.clone();
                Arc::new(move |job| {
                    let (text, details) = history::job_ended(job);
                    log.record("job-ended", None, text, details);
                })
            }),
            models: Arc::new(model::ModelBook::new(&robot)),
            robot,
            event_log,
            recorder,
            fleet,
            captures,
            services: Mutex::new(services),
        })
    }

    /// Put the robot on its fleet (`[fleet]`), with `dashboard_url` in its info and commands
    /// checked against `access`. The fleet node is an aid, not a condition of control: one
    /// that cannot start is reported in the log and the robot runs without it.
    pub fn join_fleet(self: &Arc<Self>, access: FleetAccess, dashboard_url: String) {
        let (Some(stats), Some(readers)) =
            (self.fleet.clone(), self.services().fleet_readers.take())
        else {
            return;
        };
        match FleetNode::start(
            &self.config.fleet,
            dashboard_url,
            readers,
            self.clone(),
            access,
            stats,
        ) {
            Ok(node) => self.services().fleet = Some(node),
            Err(e) => tracing::error!(target: "trident::fleet", "{e}; this robot is on no fleet"),
        }
    }

    fn services(&self) -> std::sync::MutexGuard<'_, Services> {
        self.services.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A controlled stop (any job that moves the robot is cancelled first, so none starts the
    /// next motion): the loop's answer.
    pub fn stop_motion(&self, timeout: Duration) -> Result<(), CommandError> {
        self.jobs.cancel_moving();
        self.runtime.stop(timeout)
    }

    /// An e-stop: torque off in the next cycle, any job that moves the robot cancelled.
    pub fn estop(&self, timeout: Duration) -> Result<(), CommandError> {
        // The loop first: nothing may delay the e-stop.
        let answer = self.runtime.estop(timeout);
        self.jobs.cancel_moving();
        answer
    }

    /// A stop or e-stop raised now, without waiting (any moving job cancelled); its ticket for
    /// [`RuntimeHandle::wait_applied`]. The fleet bus raises a genuine command this way the
    /// moment it is checked, so nothing queued can delay it.
    pub fn raise_stop(&self, estop: bool) -> u64 {
        let ticket = if estop {
            self.runtime.request_estop()
        } else {
            self.runtime.request_stop()
        };
        self.jobs.cancel_moving();
        ticket
    }

    /// Stop the robot under control, then take torque off; waits at most the stop time limit.
    /// A run it ends says the server stopped it.
    pub fn stop_robot(&self) {
        self.event_log
            .note("stop", Some("the server (shutting down)"));
        self.jobs.cancel_moving();
        if self.runtime.loop_failure().is_some() {
            // The loop stopped the drive as it died; nothing would answer.
            return;
        }
        let handle = &self.runtime;
        let _ = handle.stop(runtime::ANSWER_TIMEOUT);
        let limit = Duration::from_secs_f64(handle.config().stop.time_limit_s + 0.5);
        let started = Instant::now();
        while handle
            .latest()
            .is_some_and(|s| matches!(s.mode, Mode::Running | Mode::Stopping | Mode::Jogging))
            && started.elapsed() < limit
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = handle.command(Command::Disable, runtime::ANSWER_TIMEOUT);
    }

    /// Stop every service, in order: the robot (under control, then torque off), the fleet
    /// node (its last status says the robot stopped), the Foxglove feed, the recording (after
    /// the last samples), the rerun sink, the loop thread. The loop's statistics, the first
    /// time it is called.
    pub fn stop(&self) -> Option<StatsSnapshot> {
        self.stop_robot();
        if self.services().runtime.is_some() {
            self.event_log.record(
                "server-stopping",
                None,
                "the server is stopping: the robot was stopped and disabled".into(),
                serde_json::json!({}),
            );
        }
        let mut services = std::mem::take(&mut *self.services());
        if let Some(follower) = services.event_follower.take() {
            follower.finish();
        }
        if let Some(node) = services.fleet.take() {
            node.finish();
        }
        if let Some(feed) = services.foxglove.take() {
            feed.finish();
        }
        if services.recorder.is_some() || services.capture.is_some() {
            // Let the recorder and the scope see the last samples before they finish.
            std::thread::sleep(Duration::from_millis(50));
        }
        if let Some(capture) = services.capture.take() {
            capture.finish();
        }
        if let Some(recorder) = services.recorder.take() {
            recorder.finish();
        }
        if let Some(viewer) = services.viewer.take() {
            viewer.finish();
        }
        services.runtime.take().map(Runtime::shutdown)
    }
}

/// Where the event follower puts what it reads.
struct Followers {
    alarms: Arc<AlarmLog>,
    fault_counts: Arc<Mutex<std::collections::HashMap<&'static str, u64>>>,
    events: broadcast::Sender<String>,
    event_log: Arc<EventLog>,
    registry: Arc<Registry>,
}

/// Follow the loop (the `trident-events` thread, its reader made before the loop starts):
/// every fault and e-stop into the alarm list and the fault counts, mode changes, faults and
/// finished trajectories into the event log, every event to the stream's clients as JSON; and
/// the loop's death, the moment it is reported (a panic; the
/// drive already stopped), said once — the log, the alarm list, the stream — after which the
/// thread ends. Polling every 10 ms costs nothing and keeps the loop free of notification work.
fn follow_loop(handle: RuntimeHandle, to: Followers) -> std::io::Result<StoppableThread> {
    use trident_runtime::{Event, EventKind, ReadOutcome};
    let Followers {
        alarms,
        fault_counts,
        events,
        event_log,
        registry,
    } = to;
    let mut reader = handle.subscribe_events();
    StoppableThread::spawn("trident-events", move |stop| {
        let mut e = Event::default();
        loop {
            let last_round = stop.is_set();
            while reader.next(&mut e) == ReadOutcome::Record {
                match e.kind {
                    EventKind::Fault { kind, .. } => {
                        if let Some(fault) = crate::telemetry::FaultFacts::of(&e.kind) {
                            alarms.raise_fault(&fault, e.time_s, handle.drive_monitor());
                        }
                        if let Ok(mut counts) = fault_counts.lock() {
                            *counts.entry(kind.name()).or_insert(0) += 1;
                        }
                    }
                    EventKind::ModeChanged {
                        to: Mode::EStop, ..
                    } => alarms.raise_estop(e.time_s),
                    _ => {}
                }
                if let Some((kind, text, details)) =
                    history::loop_entry(&e, &registry, handle.drive_monitor())
                {
                    event_log.record(kind, None, text, details);
                }
                let _ = events.send(views::event_json(&e, handle.drive_monitor()).to_string());
            }
            if let Some(why) = handle.loop_failure() {
                tracing::error!(target: "trident::loop", "{why}; the drive was stopped (torque off)");
                let loop_time_s = handle.latest().map_or(0.0, |s| s.time_s);
                alarms.raise_loop_died(why, loop_time_s);
                event_log.record(
                    "loop-died",
                    None,
                    format!("the control loop died: {why}; the drive was stopped (torque off)"),
                    serde_json::json!({"reason": why, "loop_time_s": loop_time_s}),
                );
                let _ = events.send(
                    serde_json::json!({"type": "event", "event": "loop-died", "reason": why})
                        .to_string(),
                );
                return;
            }
            if last_round {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    })
}

/// The test hook for a dying loop: with `TRIDENT_TEST_LOOP_PANIC_AFTER_S` set (seconds), the
/// simulated drive panics on the loop thread that long after start. Only the simulated drive
/// has it; the end-to-end tests use it to check what a server does when its loop dies.
fn panic_on_request(faults: Arc<FaultInjector>) {
    let Some(after_s) = std::env::var("TRIDENT_TEST_LOOP_PANIC_AFTER_S")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
    else {
        return;
    };
    tracing::warn!(target: "trident::loop", "TRIDENT_TEST_LOOP_PANIC_AFTER_S: the loop will panic in {after_s} s (a test)");
    let _ = std::thread::Builder::new()
        .name("trident-test-panic".into())
        .spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(after_s));
            faults.inject_panic();
        });
}
