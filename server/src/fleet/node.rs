//! The robot's side of the fleet: a Zenoh session on threads of Trident's own (never the
//! control thread), publishing what the loop does and answering stop and e-stop.
//!
//! - `trident-fleet` reads the sample and event rings like any other consumer (what it does
//!   not keep up with, the ring overwrites and this counts) and publishes every cycle in
//!   batches ([`super::wire`]), each event, and the status at 10 Hz. While the bus is not
//!   reachable it drops what it would have sent and counts it; the session reconnects by
//!   itself, and each loss and return is logged once.
//! - `trident-fleet-cmd` answers `cmd/stop` and `cmd/estop`, which Zenoh's own threads hand
//!   it; the token is checked as the HTTP API checks it, and the stop overtakes the loop's
//!   queue as it does over HTTP.
//! - The session is opened on a thread of its own, so a robot whose router is not there yet
//!   starts and runs all the same.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::json;
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

use super::FleetStats;
use super::bus::{self, BusOptions};
use super::wire::{
    BatchHeader, BatchWriter, BusCommand, CommandRefusal, CommandReply, CommandRequest, Status,
};
use crate::config::FleetConfig;
use crate::http::auth::Tokens;
use crate::recording::Accumulator;
use crate::run_row::{COLUMNS, RunRow};
use crate::station::Station;
use crate::station::views::{command_refusal, event_json};
use crate::telemetry::{self, FeedReaders};
use trident_runtime::{Event, Mode, ReadOutcome, Sample};

/// How long the bus may take to be reached before the log says it is not.
const NOT_YET_REACHED: Duration = Duration::from_secs(3);

/// Queued bus commands at most; beyond, a command is answered `busy` at once.
const COMMAND_QUEUE: usize = 64;

/// The fleet node could not start.
#[derive(Debug, thiserror::Error)]
#[error("fleet: {0}")]
pub struct FleetError(String);

/// Who may command the robot over the bus, and what the status says of the control lease:
/// the HTTP side's (the fleet never imports it; `serve` hands this over).
pub struct FleetAccess {
    /// The tokens a bus command may carry (any valid one may stop).
    pub tokens: Tokens,
    /// The control lease's holder now, if any.
    pub lease_holder: Box<dyn Fn() -> Option<String> + Send + Sync>,
}

impl FleetAccess {
    /// Tokens only, with no lease to show (tests, tools).
    pub fn tokens(tokens: Tokens) -> Self {
        Self {
            tokens,
            lease_holder: Box::new(|| None),
        }
    }
}

/// The robot's fleet node and its threads.
pub struct FleetNode {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

/// The current (or last) run's metrics, from the cycles: a run starts on `running` and ends
/// when the loop leaves running and stopping, as the recorder's runs do, and its metrics are the
/// recorder's own [`Accumulator`].
#[derive(Debug, Default)]
struct RunTracker {
    active: bool,
    metrics: Accumulator,
}

impl RunTracker {
    fn add(&mut self, s: &Sample) {
        if !self.active && s.mode == Mode::Running {
            self.active = true;
            self.metrics = Accumulator::starting_at(s.time_s);
        }
        if self.active {
            self.metrics.add(s);
        }
        if !matches!(s.mode, Mode::Running | Mode::Stopping) {
            self.active = false;
        }
    }

    /// RMS of |e| over the running cycles [m].
    fn rms_m(&self) -> Option<f64> {
        let [x, y] = self.metrics.summary().rms_error_m;
        (self.metrics.running() > 0).then(|| x.hypot(y))
    }
}

/// The open session and what is declared on it.
struct Bus {
    session: zenoh::Session,
    cycles: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    events: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    _queryables: Vec<zenoh::query::Queryable<()>>,
}

impl Bus {
    fn connected(&self) -> bool {
        let info = self.session.info();
        info.routers_zid().wait().next().is_some() || info.peers_zid().wait().next().is_some()
    }
}

/// The `info` reply: the robot, the controller and its bounds, the trajectory, the cycles'
/// layout.
fn info(station: &Station, robot: &str, dashboard_url: &str) -> serde_json::Value {
    let latest = station.runtime.latest().unwrap_or_default();
    let trajectory = station
        .registry
        .trajectory_request(latest.trajectory_version);
    json!({
        "robot": robot,
        "software_version": env!("CARGO_PKG_VERSION"),
        "dashboard_url": dashboard_url,
        "period_s": station.runtime.config().period_s,
        "description": station.robot_view().ok(),
        "controller": station.controller_view().ok(),
        "trajectory": trajectory,
        "trajectory_version": latest.trajectory_version,
        "cycles": {
            "layout_version": super::wire::LAYOUT_VERSION,
            "header_bytes": super::wire::HEADER_BYTES,
            "columns": COLUMNS,
            "value": "f64 little-endian; mode and fault as their codes",
            "modes": Mode::ALL.map(Mode::name),
            "faults": trident_runtime::FaultKind::ALL.map(|k| k.name()),
        },
    })
}

fn reply_json(query: &Query, value: &serde_json::Value) {
    let _ = query
        .reply(query.key_expr().clone(), value.to_string())
        .wait();
}

/// Open the session and declare everything (on the opener's thread: Zenoh may wait here for
/// a router that is not there yet).
fn open_bus(
    options: &BusOptions,
    robot: &str,
    station: &Arc<Station>,
    dashboard_url: &str,
    commands: mpsc::SyncSender<Query>,
    stats: &Arc<FleetStats>,
) -> Result<Bus, String> {
    let config = bus::zenoh_config(options)?;
    let session = zenoh::open(config).wait().map_err(|e| e.to_string())?;
    let publisher = |what: &str| {
        session
            .declare_publisher(bus::key(robot, what))
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| e.to_string())
    };
    let (cycles, status, events) = (
        publisher("cycles")?,
        publisher("status")?,
        publisher("events")?,
    );
    let token = session
        .liveliness()
        .declare_token(bus::robot_key(robot))
        .wait()
        .map_err(|e| e.to_string())?;
    let queryable = |what: &str, answer: Box<dyn Fn(Query) + Send + Sync>| {
        session
            .declare_queryable(bus::key(robot, what))
            .callback(answer)
            .wait()
            .map_err(|e| e.to_string())
    };
    let (robot_name, url, answering) = (
        robot.to_string(),
        dashboard_url.to_string(),
        station.clone(),
    );
    let answered = stats.clone();
    let info_queryable = queryable(
        "info",
        Box::new(move |query| {
            reply_json(&query, &info(&answering, &robot_name, &url));
            answered.queries_answered.fetch_add(1, Ordering::Relaxed);
        }),
    )?;
    let (answering, answered) = (station.clone(), stats.clone());
    let runs_queryable = queryable(
        "runs",
        Box::new(move |query| {
            let params = query.parameters();
            let number = |k: &str, default: usize| {
                params
                    .get(k)
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(default)
            };
            let (offset, limit) = (number("offset", 0), number("limit", 100).clamp(1, 1000));
            let page = answering.runs_page(offset, limit);
            reply_json(&query, &serde_json::to_value(page).unwrap_or_default());
            answered.queries_answered.fetch_add(1, Ordering::Relaxed);
        }),
    )?;
    let (robot_name, refusing) = (robot.to_string(), stats.clone());
    let commands_queryable = queryable(
        "cmd/*",
        Box::new(move |query| {
            // Handed to trident-fleet-cmd; answered here only when its queue is full.
            if let Err(mpsc::TrySendError::Full(query)) = commands.try_send(query) {
                let command = query.key_expr().as_str().rsplit('/').next().unwrap_or("");
                refusing.commands_refused.fetch_add(1, Ordering::Relaxed);
                let refusal = refused(
                    &robot_name,
                    command,
                    "busy",
                    "too many bus commands queued; use the robot's HTTP API or its E-stop",
                );
                reply_json(&query, &serde_json::to_value(refusal).unwrap_or_default());
            }
        }),
    )?;
    let queryables = vec![info_queryable, runs_queryable, commands_queryable];
    Ok(Bus {
        session,
        cycles,
        status,
        events,
        _token: token,
        _queryables: queryables,
    })
}

fn refused(robot: &str, command: &str, code: &str, message: &str) -> CommandReply {
    CommandReply {
        robot: robot.to_string(),
        command: command.to_string(),
        accepted: false,
        error: Some(CommandRefusal {
            code: code.to_string(),
            message: message.to_string(),
        }),
        mode: None,
        received_cycle: None,
    }
}

/// Check and carry out one bus command: the answer to send back.
pub fn execute(
    station: &Station,
    tokens: &Tokens,
    robot: &str,
    key: &str,
    payload: &[u8],
) -> CommandReply {
    let name = key.rsplit('/').next().unwrap_or("");
    let Some(command) = BusCommand::from_name(name) else {
        return refused(
            robot,
            name,
            "not_found",
            "the bus takes cmd/stop and cmd/estop only",
        );
    };
    let request: CommandRequest = match serde_json::from_slice(payload) {
        Ok(r) => r,
        Err(e) => {
            return refused(
                robot,
                name,
                "invalid_body",
                &format!("send {{\"token\": \"…\"}}: {e}"),
            );
        }
    };
    // Any valid token may stop, as over HTTP.
    if tokens.role_of(request.token.trim()).is_none() {
        return refused(robot, name, "unauthorized", "unknown token");
    }
    let received_cycle = station.runtime.latest().map(|s| s.seq);
    let timeout = trident_runtime::ANSWER_TIMEOUT;
    let done = match command {
        BusCommand::Stop => station.stop_motion(timeout),
        BusCommand::Estop => station.estop(timeout),
    };
    match done {
        Ok(()) => CommandReply {
            robot: robot.to_string(),
            command: command.name().to_string(),
            accepted: true,
            error: None,
            mode: station.runtime.latest().map(|s| s.mode.name().to_string()),
            received_cycle,
        },
        Err(e) => {
            let e = command_refusal(e);
            refused(robot, name, e.code, &e.message)
        }
    }
}

struct Publishing {
    config: FleetConfig,
    robot: String,
    dashboard_url: String,
    station: Arc<Station>,
    access: Arc<FleetAccess>,
    stats: Arc<FleetStats>,
    bus: Option<Bus>,
    /// Whether the bus was reachable at the last look.
    reachable: bool,
    /// When the node started, and whether it said that the bus is not reached yet.
    started: Instant,
    said_unreached: bool,
    batch: BatchWriter,
    anchor_ns: Option<u64>,
    run: RunTracker,
}

impl Publishing {
    fn look_at_the_bus(&mut self) {
        let now_reachable = self.bus.as_ref().is_some_and(Bus::connected);
        let never_reached = !now_reachable
            && !self.reachable
            && self.stats.disconnections.load(Ordering::Relaxed) == 0;
        if never_reached && !self.said_unreached && self.started.elapsed() > NOT_YET_REACHED {
            self.said_unreached = true;
            tracing::warn!(target: "trident::fleet", robot = %self.robot,
                "fleet bus not reached yet ({}): what would be published is dropped and counted (/metrics) until it is; control is not affected",
                self.config.bus.connect.join(", "));
        }
        if now_reachable != self.reachable {
            if now_reachable {
                tracing::info!(target: "trident::fleet", robot = %self.robot, "fleet bus reached: publishing as trident/{}", self.robot);
            } else {
                self.stats.disconnections.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(target: "trident::fleet", robot = %self.robot,
                    "fleet bus lost: what would be published is dropped and counted (/metrics) until the session reconnects by itself; control is not affected");
            }
            self.reachable = now_reachable;
            self.stats
                .connected
                .store(now_reachable as u64, Ordering::Relaxed);
        }
    }

    /// Send `text` on one of the bus's publishers, counting it as `sent` or dropped.
    fn publish_message(
        &self,
        publisher: fn(&Bus) -> &zenoh::pubsub::Publisher<'static>,
        text: Vec<u8>,
        sent: &std::sync::atomic::AtomicU64,
    ) {
        let ok = self.reachable
            && self
                .bus
                .as_ref()
                .is_some_and(|b| publisher(b).put(text).wait().is_ok());
        let counter = if ok {
            sent
        } else {
            &self.stats.messages_dropped
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn event(&mut self, e: &Event) {
        let mut v = event_json(e);
        v["robot"] = json!(self.robot);
        self.publish_message(
            |b| &b.events,
            v.to_string().into_bytes(),
            &self.stats.events_published,
        );
    }

    fn cycle(&mut self, s: &Sample) {
        self.anchor_ns
            .get_or_insert_with(|| telemetry::anchor_ns(s));
        self.run.add(s);
        self.batch.push(&RunRow::from_sample(s));
    }

    fn send_batch(&mut self, lost_before: u64) {
        let rows = self.batch.rows() as u64;
        if rows == 0 && lost_before == 0 {
            return;
        }
        let header = BatchHeader {
            rows: 0,
            lost_before: lost_before.min(u32::MAX as u64) as u32,
            anchor_unix_ns: self.anchor_ns.unwrap_or(0),
            published_unix_ns: telemetry::unix_now_ns(),
        };
        let bytes = self.batch.finish(header).to_vec();
        let ok = self.reachable
            && self
                .bus
                .as_ref()
                .is_some_and(|b| b.cycles.put(bytes).wait().is_ok());
        if ok {
            self.stats
                .cycles_published
                .fetch_add(rows, Ordering::Relaxed);
            self.stats.batches_published.fetch_add(1, Ordering::Relaxed);
        } else {
            self.stats.cycles_dropped.fetch_add(rows, Ordering::Relaxed);
        }
        self.batch.clear();
    }

    fn status(&mut self) -> Status {
        let station = &self.station;
        let latest = station.runtime.latest().unwrap_or_default();
        let stats = station.runtime.stats();
        let fault_detail = (latest.fault != trident_runtime::FaultKind::None)
            .then(|| station.alarms.latest_active().map(|a| a.detail))
            .flatten();
        let lease_holder = (self.access.lease_holder)();
        let trajectory = station
            .registry
            .trajectory_request(latest.trajectory_version)
            .map(|r| r.name().to_string());
        let loop_failure = station.runtime.loop_failure().map(str::to_string);
        Status {
            robot: self.robot.clone(),
            // A dead loop's last sample still shows the mode it died in.
            mode: if loop_failure.is_some() {
                "loop-died".into()
            } else {
                latest.mode.name().into()
            },
            fault: latest.fault.name().into(),
            fault_detail,
            lease_holder,
            controller: latest.controller.name().into(),
            gains_version: latest.gains_version,
            trajectory,
            trajectory_version: latest.trajectory_version,
            run_id: station.runs.recording(),
            run_rms_error_m: self.run.rms_m(),
            period_error_p99_us: stats.period_error_us.p99,
            overruns: stats.overruns,
            cycles: stats.cycles,
            dashboard_url: self.dashboard_url.clone(),
            t: latest.time_s,
            unix_ms: telemetry::unix_now_ms(),
            loop_failure,
        }
    }

    fn send_status(&mut self) {
        let status = self.status();
        let text = serde_json::to_vec(&status).unwrap_or_default();
        self.publish_message(|b| &b.status, text, &self.stats.status_published);
    }

    fn run(
        mut self,
        mut readers: FeedReaders,
        opened: mpsc::Receiver<Result<Bus, String>>,
        stop: &AtomicBool,
    ) {
        let batch_interval = Duration::from_secs_f64(self.config.batch_interval_s);
        let status_interval = Duration::from_secs_f64(self.config.status_interval_s);
        let mut sample = Sample::default();
        let mut event = Event::default();
        let mut lost_before = readers.samples.lost();
        let mut next_batch = Instant::now();
        let mut next_status = Instant::now();
        loop {
            let last_round = stop.load(Ordering::Acquire);
            if self.bus.is_none() {
                match opened.try_recv() {
                    Ok(Ok(bus)) => self.bus = Some(bus),
                    Ok(Err(e)) => {
                        tracing::error!(target: "trident::fleet", "fleet bus: {e}; this robot is on no fleet");
                    }
                    Err(_) => {}
                }
            }
            self.look_at_the_bus();
            while readers.events.next(&mut event) == ReadOutcome::Record {
                self.event(&event);
            }
            while readers.samples.next(&mut sample) == ReadOutcome::Record {
                self.cycle(&sample);
            }
            let lost = readers.samples.lost();
            self.stats
                .cycles_lost_in_ring
                .fetch_add(lost - lost_before, Ordering::Relaxed);
            self.send_batch(lost - lost_before);
            lost_before = lost;
            let now = Instant::now();
            if now >= next_status || last_round {
                self.send_status();
                next_status = now.max(next_status + status_interval);
            }
            self.stats
                .thread_cpu_ns
                .store(telemetry::thread_cpu_ns(), Ordering::Relaxed);
            if last_round {
                if let Some(bus) = self.bus.take() {
                    let _ = bus.session.close().wait();
                }
                return;
            }
            next_batch += batch_interval;
            let now = Instant::now();
            if next_batch > now {
                std::thread::sleep(next_batch - now);
            } else {
                // Behind (the host stalled): start again from now, not with a burst.
                next_batch = now;
            }
        }
    }
}

impl FleetNode {
    /// Start the node for `config.robot` over `station`, reading `readers`; bus commands are
    /// checked against `access`, and `stats` is the `/metrics` view of it. `dashboard_url`: the
    /// link the fleet page shows.
    pub fn start(
        config: &FleetConfig,
        dashboard_url: String,
        readers: FeedReaders,
        station: Arc<Station>,
        access: FleetAccess,
        stats: Arc<FleetStats>,
    ) -> Result<Self, FleetError> {
        let access = Arc::new(access);
        let robot = config
            .robot
            .clone()
            .ok_or_else(|| FleetError("no robot name (fleet.robot)".into()))?;
        let options = config.bus.clone();
        // Fails now on a configuration Zenoh refuses, rather than later on a thread.
        bus::zenoh_config(&options).map_err(FleetError)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (commands_tx, commands_rx) = mpsc::sync_channel::<Query>(COMMAND_QUEUE);
        let (opened_tx, opened_rx) = mpsc::channel();
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|e| FleetError(format!("{name} thread: {e}")))
        };
        let mut threads = Vec::new();
        {
            let (robot, station, url, stats) = (
                robot.clone(),
                station.clone(),
                dashboard_url.clone(),
                stats.clone(),
            );
            // Not joined: Zenoh may wait here for a router that never comes; the thread ends
            // with the process.
            spawn(
                "trident-fleet-open",
                Box::new(move || {
                    let _ = opened_tx.send(open_bus(
                        &options,
                        &robot,
                        &station,
                        &url,
                        commands_tx,
                        &stats,
                    ));
                }),
            )?;
        }
        {
            let (robot, station, access, stats, stop) = (
                robot.clone(),
                station.clone(),
                access.clone(),
                stats.clone(),
                stop.clone(),
            );
            threads.push(spawn(
                "trident-fleet-cmd",
                Box::new(move || {
                    while !stop.load(Ordering::Acquire) {
                        let Ok(query) = commands_rx.recv_timeout(Duration::from_millis(100)) else {
                            continue;
                        };
                        let payload = query
                            .payload()
                            .map(|p| p.to_bytes().into_owned())
                            .unwrap_or_default();
                        let reply = execute(
                            &station,
                            &access.tokens,
                            &robot,
                            query.key_expr().as_str(),
                            &payload,
                        );
                        let counter = if reply.accepted {
                            &stats.commands_accepted
                        } else {
                            &stats.commands_refused
                        };
                        counter.fetch_add(1, Ordering::Relaxed);
                        reply_json(&query, &serde_json::to_value(&reply).unwrap_or_default());
                    }
                }),
            )?);
        }
        let publishing = Publishing {
            config: config.clone(),
            robot,
            dashboard_url,
            station,
            access,
            stats: stats.clone(),
            bus: None,
            reachable: false,
            started: Instant::now(),
            said_unreached: false,
            batch: BatchWriter::with_capacity(64),
            anchor_ns: None,
            run: RunTracker::default(),
        };
        let stopping = stop.clone();
        threads.push(spawn(
            "trident-fleet",
            Box::new(move || publishing.run(readers, opened_rx, &stopping)),
        )?);
        Ok(Self { stop, threads })
    }

    /// Send what is left and the last status, then leave the bus (the liveliness token goes
    /// with the session, so the fleet page drops the card at once).
    pub fn finish(mut self) {
        self.finish_inner();
    }

    fn finish_inner(&mut self) {
        self.stop.store(true, Ordering::Release);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for FleetNode {
    fn drop(&mut self) {
        self.finish_inner();
    }
}
