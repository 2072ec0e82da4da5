//! The live Foxglove view: the official Foxglove SDK's WebSocket server (protocol
//! `foxglove.sdk.v1`) beside the HTTP API, fed every cycle by a thread of its own from the
//! sample and event rings (`trident serve --foxglove HOST:PORT`, `[foxglove]`).
//!
//! The control loop never waits for it: the feed thread reads the rings like any other
//! consumer (what it does not keep up with, the ring overwrites and this counts), and the SDK
//! gives each client a bounded queue that drops its oldest messages for a client that does not
//! read, so one slow client slows neither the others nor the loop. Messages are encoded only
//! while some client subscribes to their channel.
//!
//! The channels are [`crate::telemetry`]'s, the same as every run's MCAP file. A client that
//! subscribes to `/trident/robot` gets the robot description at once (a latched channel), and
//! one that subscribes to `/trident/scene` gets the layout and the current path first.
//!
//! The Foxglove protocol has no authentication, so the server is read-only: it advertises no
//! capability (no client publishing, no parameters, no services), and it binds loopback by
//! default. Gains change only through the authenticated HTTP API.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, Encode, PartialMetadata, RawChannel, Schema};
use trident_control::RobotDescription;

use crate::recording::Registry;
use crate::run_row::RunRow;
pub use crate::telemetry::FeedReaders;
use crate::telemetry::{self, scene::SceneBuilder, state};
use crate::worker::{StopFlag, StoppableThread};
use trident_runtime::{Event, ReadOutcome, RuntimeHandle, Sample};

/// What the feed has done, readable from any thread (for `/metrics` and the tests).
#[derive(Debug, Default)]
pub struct FoxgloveStats {
    /// Cycles sent on `/trident/state` (each also on `/trident/scene`).
    pub cycles_sent: AtomicU64,
    /// Cycles the feed thread did not read before the sample ring overwrote them.
    pub cycles_dropped: AtomicU64,
    /// Cycles read while no client subscribed to the state or the scene (not encoded).
    pub cycles_unsubscribed: AtomicU64,
    /// Events sent on `/trident/events`.
    pub events_sent: AtomicU64,
    /// The feed thread's CPU time in the rounds that sent cycles: reading the ring, encoding,
    /// handing messages to the SDK [ns].
    pub send_ns: AtomicU64,
    /// Clients connected now.
    pub clients: AtomicU64,
    /// Clients that connected since the start.
    pub connections: AtomicU64,
    /// Each client's queue in the SDK [messages]: beyond it, its oldest are dropped.
    pub backlog_messages: AtomicU64,
}

/// What the listener needs to answer a new subscription.
struct Latched {
    robot_channel: Arc<RawChannel>,
    scene_channel: Arc<RawChannel>,
    robot_message: Vec<u8>,
    layout: Vec<u8>,
    /// The current path's scene update, once a trajectory is in use.
    path: Mutex<Option<Vec<u8>>>,
    stats: Arc<FoxgloveStats>,
}

impl ServerListener for Latched {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        // Only to the client that subscribed: the others have it already.
        let sink = client.sink_id();
        if channel.topic() == telemetry::ROBOT_TOPIC {
            self.robot_channel.log_to_sink(&self.robot_message, sink);
        } else if channel.topic() == telemetry::SCENE_TOPIC {
            self.scene_channel.log_to_sink(&self.layout, sink);
            if let Some(path) = self.path.lock().ok().and_then(|p| p.clone()) {
                self.scene_channel.log_to_sink(&path, sink);
            }
        }
    }

    fn on_client_connect(&self) {
        self.stats.clients.fetch_add(1, Ordering::Relaxed);
        self.stats.connections.fetch_add(1, Ordering::Relaxed);
    }

    fn on_client_disconnect(&self) {
        self.stats.clients.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The Foxglove server and its feed thread.
pub struct FoxgloveFeed {
    thread: StoppableThread,
    server: Option<foxglove::WebSocketServerHandle>,
    stats: Arc<FoxgloveStats>,
    addr: SocketAddr,
    /// The SDK's context: its server and channels hold it only weakly.
    _context: Arc<Context>,
}

/// The feed could not start (the address is taken, or not an address).
#[derive(Debug, thiserror::Error)]
#[error("Foxglove server on {listen}: {reason}")]
pub struct FoxgloveError {
    listen: String,
    reason: String,
}

fn raw_channel(
    ctx: &Arc<Context>,
    topic: &str,
    encoding: &str,
    schema: Schema,
) -> Result<Arc<RawChannel>, String> {
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding(encoding)
        .schema(schema)
        .build_raw()
        .map_err(|e| e.to_string())
}

struct Channels {
    state: Arc<RawChannel>,
    scene: Arc<RawChannel>,
    events: Arc<RawChannel>,
}

fn channels(ctx: &Arc<Context>) -> Result<(Channels, Arc<RawChannel>), String> {
    let missing = || "a Foxglove schema is missing".to_string();
    let scene_schema = foxglove::messages::SceneUpdate::get_schema().ok_or_else(missing)?;
    let log_schema = foxglove::messages::Log::get_schema().ok_or_else(missing)?;
    let channels = Channels {
        state: raw_channel(
            ctx,
            telemetry::STATE_TOPIC,
            "json",
            Schema::new(
                state::SCHEMA_NAME,
                "jsonschema",
                state::schema().into_bytes(),
            ),
        )?,
        scene: raw_channel(ctx, telemetry::SCENE_TOPIC, "protobuf", scene_schema)?,
        events: raw_channel(ctx, telemetry::EVENTS_TOPIC, "protobuf", log_schema)?,
    };
    let robot = raw_channel(
        ctx,
        telemetry::ROBOT_TOPIC,
        "json",
        Schema::new(
            telemetry::ROBOT_SCHEMA_NAME,
            "jsonschema",
            telemetry::ROBOT_SCHEMA.as_bytes().to_vec(),
        ),
    )?;
    Ok((channels, robot))
}

struct Worker {
    channels: Channels,
    latched: Arc<Latched>,
    registry: Arc<Registry>,
    stats: Arc<FoxgloveStats>,
    scene: SceneBuilder,
    /// Unix time of control time 0 [ns], fixed by the first sample sent.
    anchor_ns: Option<u64>,
    /// The trajectory whose path the scene shows (0: none yet).
    path_version: u64,
    buf: Vec<u8>,
}

impl Worker {
    /// The log-time anchor, once a sample has fixed it (events before the first sample are
    /// stamped as now).
    fn anchor(&self, time_s: f64) -> u64 {
        self.anchor_ns.unwrap_or_else(|| {
            telemetry::unix_now_ns().saturating_sub((time_s.max(0.0) * 1e9) as u64)
        })
    }

    fn event(&mut self, e: &Event) {
        let registry = &self.registry;
        let Some((level, text)) = telemetry::event_text(e, |v| registry.gains_of(v)) else {
            return;
        };
        let log_time = telemetry::log_time_ns(self.anchor(e.time_s), e.time_s);
        self.buf.clear();
        if telemetry::log_message(level, &text, log_time)
            .encode(&mut self.buf)
            .is_ok()
        {
            self.channels
                .events
                .log_with_meta(&self.buf, PartialMetadata::with_log_time(log_time));
            self.stats.events_sent.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Send the path of the trajectory a cycle uses when it is new, and keep it for clients
    /// that subscribe later.
    fn path(&mut self, trajectory_version: u64) {
        let Some(points) = self
            .registry
            .new_path(&mut self.path_version, trajectory_version)
        else {
            return;
        };
        self.buf.clear();
        if SceneBuilder::path(&points, telemetry::unix_now_ns())
            .encode(&mut self.buf)
            .is_ok()
        {
            self.channels.scene.log(&self.buf);
            if let Ok(mut p) = self.latched.path.lock() {
                *p = Some(self.buf.clone());
            }
        }
    }

    fn cycle(&mut self, s: &Sample) {
        self.path(s.trajectory_version);
        let state_wanted = self.channels.state.has_sinks();
        let scene_wanted = self.channels.scene.has_sinks();
        if !(state_wanted || scene_wanted) {
            self.stats
                .cycles_unsubscribed
                .fetch_add(1, Ordering::Relaxed);
            return;
        }
        let anchor = *self
            .anchor_ns
            .get_or_insert_with(|| telemetry::anchor_ns(s));
        let log_time = telemetry::log_time_ns(anchor, s.time_s);
        let meta = PartialMetadata::with_log_time(log_time);
        let row = RunRow::from_sample(s);
        if state_wanted {
            state::encode(&row, &mut self.buf);
            self.channels.state.log_with_meta(&self.buf, meta);
        }
        if scene_wanted {
            self.buf.clear();
            if self
                .scene
                .cycle(&row, log_time)
                .encode(&mut self.buf)
                .is_ok()
            {
                self.channels.scene.log_with_meta(&self.buf, meta);
            }
        }
        self.stats.cycles_sent.fetch_add(1, Ordering::Relaxed);
    }

    fn run(mut self, mut readers: FeedReaders, stop: &StopFlag) {
        let mut sample = Sample::default();
        let mut event = Event::default();
        let mut lost_before = readers.samples.lost();
        loop {
            let last_round = stop.is_set();
            while readers.events.next(&mut event) == ReadOutcome::Record {
                self.event(&event);
            }
            let (cpu_before, sent_before) = (
                telemetry::thread_cpu_ns(),
                self.stats.cycles_sent.load(Ordering::Relaxed),
            );
            while readers.samples.next(&mut sample) == ReadOutcome::Record {
                self.cycle(&sample);
            }
            if self.stats.cycles_sent.load(Ordering::Relaxed) > sent_before {
                let cpu = telemetry::thread_cpu_ns().saturating_sub(cpu_before);
                self.stats.send_ns.fetch_add(cpu, Ordering::Relaxed);
            }
            let lost = readers.samples.lost();
            self.stats
                .cycles_dropped
                .fetch_add(lost - lost_before, Ordering::Relaxed);
            lost_before = lost;
            if last_round {
                return;
            }
            // A cycle reaches a client within about this long of the ring.
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

impl FoxgloveFeed {
    /// Start the server on `listen` (HOST:PORT; port 0 picks one) on `runtime`, and the feed
    /// thread on `readers`. `backlog_messages`: each client's queue in the SDK.
    pub fn start(
        listen: &str,
        backlog_messages: usize,
        runtime: &tokio::runtime::Handle,
        readers: FeedReaders,
        handle: &RuntimeHandle,
        robot: &RobotDescription,
        registry: Arc<Registry>,
    ) -> Result<Self, FoxgloveError> {
        let error = |reason: String| FoxgloveError {
            listen: listen.to_string(),
            reason,
        };
        let addr: SocketAddr = std::net::ToSocketAddrs::to_socket_addrs(listen)
            .ok()
            .and_then(|mut a| a.next())
            .ok_or_else(|| error("not HOST:PORT".into()))?;
        let ctx = Context::new();
        let (channels, robot_channel) = channels(&ctx).map_err(error)?;
        let model = handle.model();
        let mechanism = model.dynamics.mechanism;
        let outline = handle.workspace_outline();
        let scene = SceneBuilder::new(mechanism);
        let mut layout = Vec::new();
        scene
            .layout(outline, telemetry::unix_now_ns())
            .encode(&mut layout)
            .map_err(|e| error(e.to_string()))?;
        let stats = Arc::new(FoxgloveStats::default());
        stats
            .backlog_messages
            .store(backlog_messages as u64, Ordering::Relaxed);
        let latched = Arc::new(Latched {
            scene_channel: channels.scene.clone(),
            robot_channel,
            robot_message: telemetry::robot_message(robot, handle.config().period_s, outline),
            layout,
            path: Mutex::new(None),
            stats: stats.clone(),
        });
        let server = foxglove::WebSocketServer::new()
            .name(format!("trident {}", env!("CARGO_PKG_VERSION")))
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx)
            .listener(latched.clone())
            .message_backlog_size(backlog_messages)
            .tokio_runtime(runtime)
            .start_blocking()
            .map_err(|e| error(e.to_string()))?;
        let bound = SocketAddr::new(addr.ip(), server.port());
        let worker = Worker {
            channels,
            latched,
            registry,
            stats: stats.clone(),
            scene,
            anchor_ns: None,
            path_version: 0,
            buf: Vec::with_capacity(2048),
        };
        let thread =
            StoppableThread::spawn("trident-foxglove", move |stop| worker.run(readers, stop))
                .map_err(|e| error(format!("feed thread: {e}")))?;
        Ok(Self {
            thread,
            server: Some(server),
            stats,
            addr: bound,
            _context: ctx,
        })
    }

    /// Where clients connect (`ws://` this).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Its counters.
    pub fn stats(&self) -> Arc<FoxgloveStats> {
        self.stats.clone()
    }

    /// Send what is left, stop the thread and the server.
    pub fn finish(mut self) {
        self.finish_inner();
    }

    fn finish_inner(&mut self) {
        // The feed first: it sends what is left through the server.
        self.thread.stop_and_join();
        if let Some(server) = self.server.take() {
            // Closing the connections needs the runtime; dropping the handle aborts them.
            drop(server.stop());
        }
    }
}

impl Drop for FoxgloveFeed {
    fn drop(&mut self) {
        self.finish_inner();
    }
}
