//! The live rerun sink: a thread of its own that reads the sample ring and the event ring and
//! logs every control cycle, in batches, with the columnar API.
//!
//! The control loop never waits for it: the thread reads the rings like any other consumer, and
//! what it cannot keep up with the ring overwrites (counted as dropped). Toward a viewer, the
//! thread sends only while the gRPC connection is up: an unreachable viewer is reported once and
//! tried again (the SDK keeps dialling while it connects; a dropped connection is replaced by a
//! new one every retry interval), and the cycles meanwhile are dropped and counted rather than
//! piled up in memory. When a viewer (re)connects it first gets the static layout and the path of
//! the trajectory in use, so a viewer started late still shows the whole scene.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use rerun::sink::{GrpcSink, LogSink, SinkFlushError};
use rerun::{RecordingStream, RecordingStreamBuilder};
use trident_control::Mechanism;

use super::cycles::{CycleBatch, CycleRow};
use super::entities;
use super::{RerunTarget, SinkStats, ViewerError};
use crate::config::RerunConfig;
use crate::recording::Registry;
use crate::worker::{StopFlag, StoppableThread};
use trident_runtime::{Event, EventKind, ReadOutcome, RingReader, RuntimeHandle, Sample};

/// Shares one gRPC sink between the recording (which sends through it) and the sink thread
/// (which watches its connection state).
struct WatchedGrpc(Arc<GrpcSink>);

impl LogSink for WatchedGrpc {
    fn send(&self, msg: rerun::log::LogMsg) {
        // Never queue data toward a viewer that is not there: the SDK would buffer, then block.
        // The store's identity (sent once per sink, when it is swapped in, i.e. while it is
        // still connecting) must get through, or the viewer cannot tell what the data is.
        let connected = matches!(
            self.0.status(),
            rerun::sink::GrpcSinkConnectionState::Connected
        );
        if connected || !matches!(msg, rerun::log::LogMsg::ArrowMsg(..)) {
            self.0.send(msg);
        }
    }
    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        self.0.flush_blocking(timeout)
    }
}

enum Link {
    File,
    Grpc {
        url: String,
        sink: Arc<GrpcSink>,
        dialled: Instant,
        reported_unreachable: bool,
        was_connected: bool,
    },
}

fn proxy_uri(url: &str) -> Result<rerun::external::re_uri::ProxyUri, ViewerError> {
    url.parse()
        .map_err(|e| ViewerError(format!("rerun URL {url:?}: {e}")))
}

fn grpc_link(url: &str) -> Result<Link, ViewerError> {
    Ok(Link::Grpc {
        url: url.to_string(),
        sink: Arc::new(GrpcSink::new(proxy_uri(url)?)),
        dialled: Instant::now(),
        reported_unreachable: false,
        was_connected: false,
    })
}

/// What changed on the link this round.
enum LinkChange {
    None,
    /// Data may flow from now on: send the static layout first.
    Up,
}

impl Link {
    fn connected(&self) -> bool {
        match self {
            Link::File => true,
            Link::Grpc { sink, .. } => matches!(
                sink.status(),
                rerun::sink::GrpcSinkConnectionState::Connected
            ),
        }
    }

    /// Report changes once, redial a lost connection every `retry`.
    fn watch(&mut self, rec: &RecordingStream, retry: Duration) -> LinkChange {
        let Link::Grpc {
            url,
            sink,
            dialled,
            reported_unreachable,
            was_connected,
        } = self
        else {
            return LinkChange::None;
        };
        use rerun::sink::GrpcSinkConnectionState as State;
        match sink.status() {
            State::Connected => {
                if !*was_connected {
                    *was_connected = true;
                    *reported_unreachable = false;
                    tracing::info!(target: "trident::rerun", "streaming every cycle to {url}");
                    return LinkChange::Up;
                }
            }
            State::Connecting { .. } => {
                // The SDK keeps dialling by itself; say so once.
                if !*reported_unreachable && dialled.elapsed() >= retry {
                    *reported_unreachable = true;
                    tracing::warn!(
                        target: "trident::rerun",
                        "no viewer at {url} yet; still trying (cycles are dropped meanwhile, the loop is unaffected)"
                    );
                }
            }
            State::Disconnected(reason) => {
                if *was_connected {
                    *was_connected = false;
                    let why = reason.err().map_or("closed".to_string(), |e| e.to_string());
                    tracing::warn!(
                        target: "trident::rerun",
                        "viewer at {url} went away ({why}); redialling every {:.0} s",
                        retry.as_secs_f64()
                    );
                    *reported_unreachable = true;
                }
                if dialled.elapsed() >= retry {
                    let fresh = Arc::new(GrpcSink::new(
                        url.parse().expect("parsed when the link was made"),
                    ));
                    *sink = fresh.clone();
                    *dialled = Instant::now();
                    rec.set_sink(Box::new(WatchedGrpc(fresh)));
                }
            }
        }
        LinkChange::None
    }
}

/// The sink thread's handle.
pub struct RerunSink {
    stats: Arc<SinkStats>,
    thread: StoppableThread,
}

struct Worker {
    rec: RecordingStream,
    link: Link,
    settings: RerunConfig,
    outline_m: Vec<[f64; 2]>,
    registry: Arc<Registry>,
    stats: Arc<SinkStats>,
    batch: CycleBatch,
    batch_started: Instant,
    /// The path of the trajectory in use, re-sent to a viewer that connects later.
    current_path: Option<(u64, Vec<[f64; 2]>)>,
    /// A trajectory whose load event came before the API registered its request (the loop
    /// answers first): version, cycle, control time, when first seen.
    pending_path: Option<(u64, u64, f64, Instant)>,
}

impl Worker {
    fn send_batch(&mut self) {
        if self.batch.is_empty() {
            return;
        }
        let started = Instant::now();
        let n = self.batch.len() as u64;
        match self.batch.send(&self.rec) {
            Ok(()) => {
                self.stats.cycles_logged.fetch_add(n, Ordering::Relaxed);
                self.stats.batches.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                self.stats.cycles_dropped.fetch_add(n, Ordering::Relaxed);
                tracing::error!(target: "trident::rerun", "{e}");
            }
        }
        self.stats
            .send_ns
            .fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
        self.batch_started = Instant::now();
    }

    fn send_layout(&mut self) {
        if let Err(e) =
            entities::log_static_layout(&self.rec, self.batch.mechanism(), &self.outline_m)
        {
            tracing::error!(target: "trident::rerun", "{e}");
        }
        if let Some((_, path)) = &self.current_path {
            let _ = entities::log_path(&self.rec, path);
        }
    }

    fn event(&mut self, e: &Event, sending: bool) {
        if let EventKind::TrajectoryLoaded { version, .. } = e.kind {
            self.pending_path = Some((version, e.seq, e.time_s, Instant::now()));
        }
        let registry = &self.registry;
        let Some((level, text)) = crate::telemetry::event_text(e, |v| registry.gains_of(v)) else {
            return;
        };
        if !sending {
            return;
        }
        entities::set_cycle(&self.rec, e.seq, e.time_s);
        match entities::log_event(&self.rec, level, &text) {
            Ok(()) => {
                self.stats.events_logged.fetch_add(1, Ordering::Relaxed);
            }
            Err(err) => tracing::error!(target: "trident::rerun", "{err}"),
        }
    }

    /// Log the path of a newly loaded trajectory once the API has registered it (given up
    /// after a few seconds: a trajectory loaded by other means has no registered request).
    fn resolve_path(&mut self, sending: bool) {
        let Some((version, seq, time_s, seen)) = self.pending_path else {
            return;
        };
        if let Some(points) = self.registry.path_points(version, 400) {
            if sending {
                entities::set_cycle(&self.rec, seq, time_s);
                let _ = entities::log_path(&self.rec, &points);
            }
            self.current_path = Some((version, points));
            self.pending_path = None;
        } else if seen.elapsed() > Duration::from_secs(5) {
            self.pending_path = None;
        }
    }

    fn run(
        mut self,
        mut samples: RingReader<Sample>,
        mut events: RingReader<Event>,
        stop: &StopFlag,
    ) {
        let retry = Duration::from_secs_f64(self.settings.retry_interval_s);
        let interval = Duration::from_secs_f64(self.settings.batch_interval_s);
        let mut sample = Sample::default();
        let mut event = Event::default();
        let mut lost_before = samples.lost();
        if self.link.connected() {
            self.send_layout();
        }
        loop {
            // Read the flag before draining: everything published before it is logged.
            let last_round = stop.is_set();
            if let LinkChange::Up = self.link.watch(&self.rec, retry) {
                self.send_layout();
            }
            let sending = self.link.connected();
            self.stats.connected.store(sending, Ordering::Relaxed);
            while events.next(&mut event) == ReadOutcome::Record {
                self.event(&event, sending);
            }
            self.resolve_path(sending);
            while samples.next(&mut sample) == ReadOutcome::Record {
                if !sending {
                    self.stats.cycles_dropped.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                self.batch.push(&CycleRow::from(&sample));
                if self.batch.is_full() {
                    self.send_batch();
                }
            }
            let lost = samples.lost();
            self.stats
                .cycles_dropped
                .fetch_add(lost - lost_before, Ordering::Relaxed);
            lost_before = lost;
            if last_round || self.batch_started.elapsed() >= interval {
                self.send_batch();
            }
            if last_round {
                break;
            }
            std::thread::sleep(Duration::from_millis(5).min(interval));
        }
        self.finish();
    }

    fn finish(self) {
        match self.link {
            Link::File => {
                if let Err(e) = self.rec.flush_blocking() {
                    tracing::error!(target: "trident::rerun", "writing the recording: {e}");
                }
                // Dropping the stream writes the file's footer.
                drop(self.rec);
            }
            Link::Grpc { sink, .. } => {
                if matches!(
                    sink.status(),
                    rerun::sink::GrpcSinkConnectionState::Connected
                ) && let Err(e) = self.rec.flush_with_timeout(Duration::from_secs(2))
                {
                    tracing::warn!(target: "trident::rerun", "the viewer did not take the last data: {e}");
                }
                // A slow viewer may still hold the SDK's drop (it flushes): not our shutdown's
                // problem.
                let rec = self.rec;
                let _ = std::thread::Builder::new()
                    .name("trident-rerun-close".into())
                    .spawn(move || drop(rec));
            }
        }
    }
}

impl RerunSink {
    /// Start the sink thread for `settings.target` (which must not be `Off`).
    ///
    /// `spawn` starts the viewer process first; when it cannot (no `rerun` on `PATH`), that is
    /// reported and the sink waits for a viewer on the default address, like `connect`.
    pub fn spawn(
        settings: RerunConfig,
        mechanism: Mechanism,
        outline_m: Vec<[f64; 2]>,
        samples: RingReader<Sample>,
        events: RingReader<Event>,
        registry: Arc<Registry>,
    ) -> Result<Self, ViewerError> {
        let builder = RecordingStreamBuilder::new("trident")
            .recording_name("trident serve")
            .batcher_config(rerun::log::ChunkBatcherConfig {
                flush_tick: Duration::from_secs_f64(settings.batch_interval_s),
                max_bytes_in_flight: settings.max_bytes_in_flight,
                ..rerun::log::ChunkBatcherConfig::DEFAULT
            });
        let (rec, link) = match &settings.target {
            RerunTarget::Off => return Err(ViewerError("the rerun sink is off".into())),
            RerunTarget::Save { path } => (
                builder
                    .save(path)
                    .map_err(|e| ViewerError(format!("rerun file {}: {e}", path.display())))?,
                Link::File,
            ),
            RerunTarget::Connect { url } => {
                let link = grpc_link(url)?;
                (buffered_with(builder, &link)?, link)
            }
            RerunTarget::Spawn => {
                let options = rerun::SpawnOptions::default();
                let url = format!("rerun+http://{}/proxy", options.connect_addr());
                if let Err(e) = rerun::spawn(&options) {
                    tracing::error!(
                        target: "trident::rerun",
                        "cannot start the viewer ({e}); install it with `pip install rerun-sdk==0.36.3`. Waiting for one at {url}"
                    );
                }
                let link = grpc_link(&url)?;
                (buffered_with(builder, &link)?, link)
            }
        };
        let stats = Arc::new(SinkStats::default());
        let worker = Worker {
            rec,
            link,
            outline_m,
            registry,
            stats: stats.clone(),
            batch: CycleBatch::new(mechanism, settings.batch_cycles),
            batch_started: Instant::now(),
            current_path: None,
            pending_path: None,
            settings,
        };
        let thread = StoppableThread::spawn("trident-rerun", move |stop| {
            worker.run(samples, events, stop)
        })
        .map_err(|e| ViewerError(format!("rerun sink thread: {e}")))?;
        Ok(Self { stats, thread })
    }

    /// The sink for a runtime: its mechanism and workspace outline, readers on its sample and
    /// event rings. Make it before the loop starts to see the loop's first cycle.
    pub fn for_runtime(
        settings: RerunConfig,
        handle: &RuntimeHandle,
        registry: Arc<Registry>,
    ) -> Result<Self, ViewerError> {
        let model = handle.model();
        Self::spawn(
            settings,
            model.dynamics.mechanism,
            handle.workspace_outline().to_vec(),
            handle.subscribe(),
            handle.subscribe_events(),
            registry,
        )
    }

    /// What it has done so far.
    pub fn stats(&self) -> Arc<SinkStats> {
        self.stats.clone()
    }

    /// Log what is left, close the file or the connection, stop the thread (dropping it does
    /// the same).
    pub fn finish(self) {
        self.thread.finish();
    }
}

fn buffered_with(
    builder: RecordingStreamBuilder,
    link: &Link,
) -> Result<RecordingStream, ViewerError> {
    let rec = builder
        .buffered()
        .map_err(|e| ViewerError(format!("rerun recording: {e}")))?;
    if let Link::Grpc { sink, .. } = link {
        rec.set_sink(Box::new(WatchedGrpc(sink.clone())));
    }
    Ok(rec)
}
