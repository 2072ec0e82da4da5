//! The robot's side of the fleet: a Zenoh session on threads of Trident's own (never the
//! control thread), publishing what the loop does and answering stop and e-stop.
//!
//! - `trident-fleet` reads the sample and event rings like any other consumer (what it does
//!   not keep up with, the ring overwrites and this counts) and publishes every cycle in
//!   batches ([`super::wire`]), each event, and the status at 10 Hz. While the bus is not
//!   reachable it drops what it would have sent and counts it; the session reconnects by
//!   itself, and each loss and return is logged once.
//! - Every request (`cmd/stop`, `cmd/estop`, `info`, `runs`) is checked on the Zenoh thread
//!   that receives it, before anything is queued: signed with the fleet's key, for this robot
//!   (or `*`) and the command its key names, within the replay window, its nonce never seen
//!   ([`authenticate`]). A genuine stop or e-stop is raised there and then (it overtakes the
//!   loop's queue as over HTTP), so nothing queued can delay or refuse it; `trident-fleet-cmd`
//!   only waits for the loop to apply it and sends the signed reply. Anything else is answered
//!   with a signed refusal and changes nothing.
//! - What is published (status, events, cycles) and the `info`/`runs` replies are sealed with
//!   the fleet's key ([`super::seal`]): a peer without it reads none of it.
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
use super::seal::{FleetKey, Replay, ReplayGuard, Sealer};
use super::wire::{
    BatchHeader, BatchWriter, BusCommand, CommandRefusal, CommandReply, SignedRequest, Status,
};
use crate::config::FleetConfig;
use crate::recording::Accumulator;
use crate::run_row::{COLUMNS, RunRow};
use crate::station::Station;
use crate::station::views::{command_refusal, event_json};
use crate::telemetry::{self, FeedReaders};
use trident_runtime::{Event, Mode, ReadOutcome, Sample};

/// How long the bus may take to be reached before the log says it is not.
const NOT_YET_REACHED: Duration = Duration::from_secs(3);

/// How long a Zenoh thread waits for the loop to apply a raised command when the reply queue
/// is full (a few cycles).
const FULL_QUEUE_WAIT: Duration = Duration::from_millis(10);

/// Genuine commands waiting for their reply at most; beyond, one is answered at once (it has
/// been raised already: the queue only holds replies).
const COMMAND_QUEUE: usize = 64;

/// The fleet node could not start.
#[derive(Debug, thiserror::Error)]
#[error("fleet: {0}")]
pub struct FleetError(String);

/// Who may command the robot over the bus, and what the status says of the control lease
/// (the HTTP side's: the fleet never imports it; `serve` hands this over).
pub struct FleetAccess {
    /// The fleet's key: requests must be signed with it.
    pub key: Arc<FleetKey>,
    /// The control lease's holder now, if any.
    pub lease_holder: Box<dyn Fn() -> Option<String> + Send + Sync>,
}

impl FleetAccess {
    /// The key only, with no lease to show (tests, tools).
    pub fn key(key: FleetKey) -> Self {
        Self {
            key: Arc::new(key),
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

/// What the bus side of the node shares between Zenoh's callbacks and its threads.
struct Gate {
    robot: String,
    station: Arc<Station>,
    key: Arc<FleetKey>,
    sealer: Arc<Sealer>,
    replays: ReplayGuard,
    stats: Arc<FleetStats>,
}

/// A genuine stop or e-stop, raised, waiting for the loop to apply it.
pub struct Raised {
    query: Option<Query>,
    request: SignedRequest,
    command: BusCommand,
    ticket: u64,
    received_cycle: Option<u64>,
}

impl Gate {
    fn signed(&self, reply: CommandReply, nonce: &str) -> CommandReply {
        reply.sign(&self.key, nonce, telemetry::unix_now_ms())
    }

    fn refusal(&self, command: &str, code: &str, message: &str, nonce: &str) -> CommandReply {
        self.stats.commands_refused.fetch_add(1, Ordering::Relaxed);
        self.signed(refused(&self.robot, command, code, message), nonce)
    }

    /// The reply to a raised command once the loop applied it (or did not within `timeout`),
    /// counted.
    fn applied(&self, raised: &Raised, timeout: Duration) -> CommandReply {
        let reply = applied(&self.station, &self.key, &self.robot, raised, timeout);
        let counter = if reply.accepted {
            &self.stats.commands_accepted
        } else {
            &self.stats.commands_refused
        };
        counter.fetch_add(1, Ordering::Relaxed);
        reply
    }
}

/// The signed reply to `raised` once the loop applied it (or did not within `timeout`).
fn applied(
    station: &Station,
    key: &FleetKey,
    robot: &str,
    raised: &Raised,
    timeout: Duration,
) -> CommandReply {
    let name = raised.command.name();
    let estop = raised.command == BusCommand::Estop;
    let reply = match station.runtime.wait_applied(raised.ticket, estop, timeout) {
        Ok(()) => CommandReply {
            robot: robot.to_string(),
            command: name.to_string(),
            accepted: true,
            error: None,
            mode: station.runtime.latest().map(|s| s.mode.name().to_string()),
            received_cycle: raised.received_cycle,
            nonce: String::new(),
            unix_ms: 0,
            mac: String::new(),
        },
        Err(e) => {
            let e = command_refusal(e);
            refused(robot, name, e.code, &e.message)
        }
    };
    reply.sign(key, &raised.request.nonce, telemetry::unix_now_ms())
}

/// Check a request on key expression `key_expr` before anything is queued or done: it must be
/// signed with `key`, name this robot (or `*`) and the command its key names, lie within the
/// replay window of `now_ms`, and carry a nonce not seen before. The request, or the refusal
/// (its code and message).
pub fn authenticate(
    key: &FleetKey,
    replays: &ReplayGuard,
    robot: &str,
    key_expr: &str,
    payload: &[u8],
    now_ms: u64,
) -> Result<SignedRequest, (&'static str, String, String)> {
    let request: SignedRequest = serde_json::from_slice(payload).map_err(|e| {
        (
            "invalid_body",
            format!("send a request signed with the fleet's key (see the README): {e}"),
            String::new(),
        )
    })?;
    let nonce = request.nonce.clone();
    let refuse = |code, message: &str| (code, message.to_string(), nonce.clone());
    let for_robot = bus::robot_of(key_expr).unwrap_or_default();
    let what = key_expr
        .strip_prefix(&format!("trident/{for_robot}/"))
        .unwrap_or_default();
    if (for_robot != robot && for_robot != "*")
        || request.robot != for_robot
        || request.command != what
    {
        return Err(refuse(
            "unauthorized",
            "the request names another robot or command than its key",
        ));
    }
    if !request.verify(key) {
        return Err(refuse("unauthorized", "not signed with this fleet's key"));
    }
    match replays.take(&request.nonce, request.unix_ms, now_ms) {
        Ok(()) => Ok(request),
        Err(Replay::Stale) => Err(refuse(
            "stale",
            "the request's time is outside the replay window of the robot's clock (are the clocks synchronised?)",
        )),
        Err(Replay::Replayed) => Err(refuse("replayed", "this request was taken already")),
        Err(Replay::Full) => Err(refuse("busy", "too many requests in the replay window")),
    }
}

/// Who a command from the fleet bus is in the event log.
const FLEET_CALLER: &str = "the fleet (signed bus command)";

/// Check a command request and, when it is genuine, raise the stop or e-stop now: what to
/// answer at once (a refusal), or the raised command to wait for.
pub fn take_command(
    station: &Station,
    key: &FleetKey,
    replays: &ReplayGuard,
    robot: &str,
    key_expr: &str,
    payload: &[u8],
) -> Result<Raised, Box<CommandReply>> {
    let now_ms = telemetry::unix_now_ms();
    let name = key_expr.rsplit('/').next().unwrap_or("");
    let refuse = |code: &str, message: &str, nonce: &str| {
        Box::new(refused(robot, name, code, message).sign(key, nonce, now_ms))
    };
    let Some(command) = BusCommand::from_name(name) else {
        return Err(refuse(
            "not_found",
            "the bus takes cmd/stop and cmd/estop only",
            "",
        ));
    };
    let request = authenticate(key, replays, robot, key_expr, payload, now_ms)
        .map_err(|(code, message, nonce)| refuse(code, &message, &nonce))?;
    let received_cycle = station.runtime.latest().map(|s| s.seq);
    let estop = command == BusCommand::Estop;
    let kind = if estop { "estop" } else { "stop" };
    // Who ended a run it ends: noted before the command (memory only), logged after it.
    station.event_log.note(kind, Some(FLEET_CALLER));
    let ticket = station.raise_stop(estop);
    station.log_command(
        kind,
        FLEET_CALLER,
        station.runtime.latest().map(|s| s.mode),
        serde_json::json!({"via": "fleet bus", "received_cycle": received_cycle}),
    );
    Ok(Raised {
        query: None,
        request,
        command,
        ticket,
        received_cycle,
    })
}

/// Check and carry out one bus command, waiting for the loop: the answer to send back.
pub fn execute(
    station: &Station,
    key: &FleetKey,
    replays: &ReplayGuard,
    robot: &str,
    key_expr: &str,
    payload: &[u8],
) -> CommandReply {
    match take_command(station, key, replays, robot, key_expr, payload) {
        Ok(raised) => applied(
            station,
            key,
            robot,
            &raised,
            trident_runtime::ANSWER_TIMEOUT,
        ),
        Err(reply) => *reply,
    }
}

fn reply_json(query: &Query, reply_key: &str, value: &impl serde::Serialize) {
    let text = serde_json::to_string(value).unwrap_or_default();
    let _ = query.reply(reply_key, text).wait();
}

/// Open the session and declare everything (on the opener's thread: Zenoh may wait here for
/// a router that is not there yet).
fn open_bus(
    options: &BusOptions,
    gate: &Arc<Gate>,
    dashboard_url: &str,
    commands: mpsc::SyncSender<Raised>,
) -> Result<Bus, String> {
    let robot = gate.robot.as_str();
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
    // `info` and `runs`: answered only to a signed request, sealed.
    let answer_sealed = |what: &'static str,
                         body: Box<dyn Fn(&Query) -> serde_json::Value + Send + Sync>|
     -> Box<dyn Fn(Query) + Send + Sync> {
        let gate = gate.clone();
        Box::new(move |query: Query| {
            let reply_key = bus::key(&gate.robot, what);
            let payload = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            match authenticate(
                &gate.key,
                &gate.replays,
                &gate.robot,
                query.key_expr().as_str(),
                &payload,
                telemetry::unix_now_ms(),
            ) {
                Ok(_) => {
                    let text = body(&query).to_string();
                    let sealed = gate.sealer.seal(&reply_key, text.as_bytes());
                    let _ = query.reply(&reply_key, sealed).wait();
                    gate.stats.queries_answered.fetch_add(1, Ordering::Relaxed);
                }
                Err((code, message, nonce)) => {
                    let refusal = gate.refusal(what, code, &message, &nonce);
                    reply_json(&query, &reply_key, &refusal);
                }
            }
        })
    };
    let (answering, url) = (gate.station.clone(), dashboard_url.to_string());
    let name = gate.robot.clone();
    let info_queryable = queryable(
        "info",
        answer_sealed("info", Box::new(move |_| info(&answering, &name, &url))),
    )?;
    let answering = gate.station.clone();
    let runs_queryable = queryable(
        "runs",
        answer_sealed(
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
                serde_json::to_value(answering.runs_page(offset, limit)).unwrap_or_default()
            }),
        ),
    )?;
    let checking = gate.clone();
    let commands_queryable = queryable(
        "cmd/*",
        Box::new(move |query| {
            let gate = &checking;
            let payload = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            let key_expr = query.key_expr().as_str().to_string();
            let name = key_expr.rsplit('/').next().unwrap_or("").to_string();
            let reply_key = bus::key(&gate.robot, &format!("cmd/{name}"));
            match take_command(
                &gate.station,
                &gate.key,
                &gate.replays,
                &gate.robot,
                &key_expr,
                &payload,
            ) {
                Ok(mut raised) => {
                    raised.query = Some(query);
                    // Raised already: the queue only holds the wait for the reply. Full, it
                    // is answered now with what the loop says so far.
                    if let Err(mpsc::TrySendError::Full(raised)) = commands.try_send(raised) {
                        let reply = gate.applied(&raised, FULL_QUEUE_WAIT);
                        if let Some(query) = &raised.query {
                            reply_json(query, &reply_key, &reply);
                        }
                    }
                }
                Err(refusal) => {
                    gate.stats.commands_refused.fetch_add(1, Ordering::Relaxed);
                    reply_json(&query, &reply_key, &refusal);
                }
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
        nonce: String::new(),
        unix_ms: 0,
        mac: String::new(),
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
    /// Seals everything published.
    sealer: Arc<Sealer>,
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

    /// Send `text` sealed on one of the bus's publishers, counting it as `sent` or dropped.
    fn publish_message(
        &self,
        publisher: fn(&Bus) -> &zenoh::pubsub::Publisher<'static>,
        text: Vec<u8>,
        sent: &std::sync::atomic::AtomicU64,
    ) {
        let ok = self.reachable
            && self.bus.as_ref().is_some_and(|b| {
                let p = publisher(b);
                let sealed = self.sealer.seal(p.key_expr().as_str(), &text);
                p.put(sealed).wait().is_ok()
            });
        let counter = if ok {
            sent
        } else {
            &self.stats.messages_dropped
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn event(&mut self, e: &Event) {
        let mut v = event_json(e, self.station.runtime.drive_monitor());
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
        let ok = self.reachable
            && self.bus.as_ref().is_some_and(|b| {
                let bytes = self.batch.finish(header);
                let sealed = self.sealer.seal(b.cycles.key_expr().as_str(), bytes);
                b.cycles.put(sealed).wait().is_ok()
            });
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
        let sealer = Arc::new(Sealer::new(&access.key).map_err(FleetError)?);
        let gate = Arc::new(Gate {
            robot: robot.clone(),
            station: station.clone(),
            key: access.key.clone(),
            sealer: sealer.clone(),
            replays: ReplayGuard::default(),
            stats: stats.clone(),
        });
        let (commands_tx, commands_rx) = mpsc::sync_channel::<Raised>(COMMAND_QUEUE);
        let (opened_tx, opened_rx) = mpsc::channel();
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|e| FleetError(format!("{name} thread: {e}")))
        };
        let mut threads = Vec::new();
        {
            let (gate, url) = (gate.clone(), dashboard_url.clone());
            // Not joined: Zenoh may wait here for a router that never comes; the thread ends
            // with the process.
            spawn(
                "trident-fleet-open",
                Box::new(move || {
                    let _ = opened_tx.send(open_bus(&options, &gate, &url, commands_tx));
                }),
            )?;
        }
        {
            let (gate, stop) = (gate.clone(), stop.clone());
            threads.push(spawn(
                "trident-fleet-cmd",
                Box::new(move || {
                    while !stop.load(Ordering::Acquire) {
                        let Ok(raised) = commands_rx.recv_timeout(Duration::from_millis(100))
                        else {
                            continue;
                        };
                        let reply = gate.applied(&raised, trident_runtime::ANSWER_TIMEOUT);
                        if let Some(query) = &raised.query {
                            let key =
                                bus::key(&gate.robot, &format!("cmd/{}", raised.command.name()));
                            reply_json(query, &key, &reply);
                        }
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
            sealer,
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
