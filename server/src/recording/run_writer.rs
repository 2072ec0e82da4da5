//! The writer of runs on the recorder thread: it opens a run when the loop starts running,
//! writes each cycle (CSV and MCAP), syncs them on time, fails a run that cannot be written
//! (once, loudly), closes it when the loop stops, and prunes old runs.

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use trident_runtime::{DriveMonitor, Event, EventKind, Mode, Sample};

use super::accumulator::Accumulator;
use super::disk::{close_from_disk, free_bytes, reason, release_room, reserve_room};
use super::event_log::EventLog;
use super::hashing_file::HashingFile;
use super::health::RecorderHealth;
use super::loop_track::{LoopTrack, ReplaySource, TrackedCycle};
use super::manifest::{EndKind, Manifest, RunHeader, write_manifest};
use super::mcap_writer::{McapContext, OpenMcap, ReplayStart};
use super::registry::Registry;
use super::run_index::RunIndex;
use crate::run_row::{COLUMNS, RunRow};
use crate::telemetry::loop_record::ReplayHeader;
use crate::telemetry::{self, FaultFacts};

/// What the recorder needs to know.
#[derive(Debug, Clone)]
pub struct RecorderSettings {
    /// Longest time data may sit in memory [s].
    pub flush_interval_s: f64,
    /// The configuration to record in each manifest.
    pub configuration: serde_json::Value,
    /// Where to announce runs starting and ending (the stream's event channel), if anywhere.
    pub events: Option<tokio::sync::broadcast::Sender<String>>,
    /// A run starts being recorded only with this much free space [bytes].
    pub min_free_bytes: u64,
    /// What each run's `run.mcap` carries besides its cycles; `None`: no MCAP files.
    pub mcap: Option<McapContext>,
    /// Where runs starting and ending are logged, and who stopped one is looked up, if
    /// anywhere.
    pub event_log: Option<Arc<EventLog>>,
    /// The drive's monitor, whose words explain a drive fault that ends a run (the simulated
    /// drive's watchdog is a host stall), if known.
    pub drive: Option<Arc<DriveMonitor>>,
    /// The run these samples re-simulate (a what-if's), for its manifest.
    pub derived_from: Option<String>,
}

/// How a run ended: its [`EndKind`], the words, who and which fault.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Ending {
    kind: EndKind,
    reason: String,
    by: Option<String>,
    fault: Option<String>,
}

impl Ending {
    /// A what-if's cycles ended (with the recorded run's) while it still ran.
    pub(super) fn what_if_end() -> Self {
        Self {
            kind: EndKind::Shutdown,
            reason: "the what-if ended with the recorded run's last cycle while it still ran"
                .into(),
            by: None,
            fault: None,
        }
    }

    /// The recorder closed the run as the server stopped.
    pub(super) fn shutdown() -> Self {
        Self {
            kind: EndKind::Shutdown,
            reason: "shutdown: the server stopped while the robot ran".into(),
            by: None,
            fault: None,
        }
    }
}

/// A run being written.
struct OpenRun {
    dir: PathBuf,
    manifest: Manifest,
    csv: csv::Writer<HashingFile>,
    acc: Accumulator,
    lost_at_start: u64,
    last_sync: Instant,
    /// Samples of this run seen (written or not).
    seen: u64,
    /// Why the run stopped being written, once it has.
    failure: Option<String>,
    /// Tells the file under the CSV writer to write nothing more.
    abandoned: Arc<AtomicBool>,
    /// The loop went through `stopping` during the run (a stop, not the path's end).
    stopped: bool,
    /// `run.mcap`, while it is being written.
    mcap: Option<OpenMcap>,
}

/// What the recorder is doing with the run under way.
enum Recording {
    /// No run.
    Idle,
    /// A run being written.
    Open(Box<OpenRun>),
    /// A run that could not even start being recorded (no room, or its folder could not be
    /// made): its samples are counted until it ends.
    Unrecorded {
        /// Why.
        reason: String,
        /// Samples not recorded.
        samples: u64,
    },
}

/// The run's events up to `row`'s cycle, then the cycle, into its MCAP file; the reason when
/// that failed (the file is then given up, the CSV goes on).
fn write_mcap(
    run: &mut OpenRun,
    events: &mut VecDeque<Event>,
    registry: &Registry,
    row: &RunRow,
    tracked: Option<(&TrackedCycle, &Sample)>,
) -> Option<String> {
    let mut written = Ok(());
    while events.front().is_some_and(|e| e.seq <= row.seq) {
        let Some(e) = events.pop_front() else { break };
        if let Some(m) = &mut run.mcap
            && e.seq >= run.manifest.first_seq
            && written.is_ok()
        {
            written = m.event(&e, registry);
        }
    }
    if let Some(m) = &mut run.mcap
        && written.is_ok()
        && run.failure.is_none()
    {
        written = m.cycle(row, registry, tracked);
    }
    let why = written.err()?.to_string();
    run.mcap = None;
    run.manifest.mcap_failure = Some(why.clone());
    Some(why)
}

/// How often the recorder thread reads the ring.
pub(super) const POLL: Duration = Duration::from_millis(20);

/// Fault events kept for the end of a run.
const FAULTS_KEPT: usize = 8;

/// Events kept while waiting for their cycle's sample.
const EVENTS_QUEUED: usize = 1024;

/// What the recorder thread does with each sample and event it reads.
pub(super) struct RunWriter {
    settings: RecorderSettings,
    registry: Arc<Registry>,
    index: Arc<RunIndex>,
    health: Arc<RecorderHealth>,
    recording: Recording,
    /// Closing manifests the disk refused, retried until written.
    pending: Vec<(PathBuf, Manifest)>,
    counter: u64,
    /// The loop's events not yet matched with their cycle's sample.
    events: VecDeque<Event>,
    /// The newest fault events seen, oldest first (what a run that ends in a fault says about
    /// it: the one of its closing cycle, not an escalation read in the same round).
    faults: VecDeque<Event>,
    /// The cycle of the loop's newest change into `stopping` (0: none): a stop the ring
    /// overwrote before the recorder read its samples still counts.
    stopping_seq: u64,
    /// The replica of the loop that gives each run its replay record, if the loop is followed.
    track: Option<LoopTrack>,
}

impl RunWriter {
    /// Nothing recorded yet; runs go into `index`'s directory.
    pub(super) fn new(
        settings: RecorderSettings,
        registry: Arc<Registry>,
        index: Arc<RunIndex>,
        health: Arc<RecorderHealth>,
    ) -> Self {
        Self {
            settings,
            registry,
            index,
            health,
            recording: Recording::Idle,
            pending: Vec::new(),
            counter: 0,
            events: VecDeque::with_capacity(EVENTS_QUEUED),
            faults: VecDeque::with_capacity(FAULTS_KEPT),
            stopping_seq: 0,
            track: None,
        }
    }

    /// Follow the loop with a replica, for each run's replay record.
    pub(super) fn follow(&mut self, source: ReplaySource) {
        self.track = Some(LoopTrack::new(source));
    }

    /// The replay record's start of a run opening at `s`.
    fn replay_start(&mut self, s: &Sample) -> Option<ReplayStart> {
        let track = self.track.as_mut()?;
        let snapshot = track.snapshot(s.seq);
        let why = snapshot.as_ref().err().cloned();
        Some(ReplayStart {
            header: ReplayHeader::new(s.seq, &track.drive, why),
            snapshot: snapshot.ok(),
        })
    }

    fn open_run(&mut self, s: &Sample, lost: u64) -> Result<OpenRun, String> {
        let started = telemetry::unix_now_ms();
        self.counter += 1;
        let id = format!("run-{started}-{:03}", self.counter % 1000);
        let dir = self.index.dir().join(&id);
        if let Some(free) = free_bytes(self.index.dir())
            && free < self.settings.min_free_bytes
        {
            return Err(format!(
                "only {free} bytes free in the runs directory (recorder.min_free_bytes is {})",
                self.settings.min_free_bytes
            ));
        }
        let io = |e: std::io::Error| reason(&e);
        std::fs::create_dir_all(&dir).map_err(io)?;
        let made = (|| -> std::io::Result<OpenRun> {
            reserve_room(&dir)?;
            let abandoned = Arc::new(AtomicBool::new(false));
            let file = HashingFile::new(File::create(dir.join("samples.csv"))?, abandoned.clone());
            let mut csv = csv::WriterBuilder::new()
                .has_headers(false)
                .buffer_capacity(1 << 14)
                .from_writer(file);
            csv.write_record(COLUMNS)?;
            let manifest = Manifest {
                header: RunHeader::recording(id.clone(), started),
                software_version: env!("CARGO_PKG_VERSION").into(),
                configuration: self.settings.configuration.clone(),
                gains: BTreeMap::new(),
                trajectories: BTreeMap::new(),
                first_seq: s.seq,
                last_seq: s.seq,
                samples: 0,
                dropped_samples: 0,
                checksum_fnv1a64: None,
                summary: None,
                mcap_failure: None,
                mcap_recovered: None,
                derived_from: self.settings.derived_from.clone(),
            };
            write_manifest(&dir, &manifest)?;
            Ok(OpenRun {
                dir: dir.clone(),
                manifest,
                csv,
                acc: Accumulator::starting_at(s.time_s),
                lost_at_start: lost,
                last_sync: Instant::now(),
                seen: 0,
                failure: None,
                abandoned,
                stopped: false,
                mcap: None,
            })
        })();
        made.map_err(|e| {
            // Nothing of it is worth keeping: no manifest, no rows.
            let _ = std::fs::remove_dir_all(&dir);
            io(e)
        })
    }

    /// Sample `s` (`lost`: samples the ring overwrote so far): opens, writes or closes a run.
    pub(super) fn write(&mut self, s: &Sample, lost: u64) {
        let recording = matches!(s.mode, Mode::Running | Mode::Stopping);
        let opening = matches!(self.recording, Recording::Idle) && s.mode == Mode::Running;
        // The snapshot before this cycle, then the replica through it.
        let start = if opening { self.replay_start(s) } else { None };
        let cpu_before = self.track.is_some().then(telemetry::thread_cpu_ns);
        let tracked = self.track.as_mut().and_then(|t| t.cycle(s));
        if let Some(before) = cpu_before {
            RecorderHealth::count(
                &self.health.replay_ns,
                telemetry::thread_cpu_ns().saturating_sub(before),
            );
        }
        if let Some(track) = &self.track {
            self.health
                .replay_mismatches
                .store(track.mismatches, std::sync::atomic::Ordering::Relaxed);
            if tracked.is_some() {
                RecorderHealth::count(&self.health.replay_cycles, 1);
            }
        }
        if matches!(self.recording, Recording::Idle) {
            if s.mode != Mode::Running {
                return;
            }
            self.recording = match self.open_run(s, lost) {
                Ok(mut run) => {
                    if let Some(context) = &self.settings.mcap {
                        match OpenMcap::create(&run.dir, &run.manifest, context, s, start) {
                            Ok(m) => run.mcap = Some(m),
                            Err(e) => {
                                let why = e.to_string();
                                run.manifest.mcap_failure = Some(why.clone());
                                self.mcap_failed(&run.manifest.header.id, &why);
                            }
                        }
                    }
                    self.index.put(&run.manifest);
                    self.announce(serde_json::json!({"type": "event", "event": "run-started", "id": run.manifest.header.id, "seq": s.seq, "t": s.time_s}));
                    self.log_run_started(&run.manifest.header.id, s);
                    Recording::Open(Box::new(run))
                }
                Err(why) => {
                    let message = format!("a run is not being recorded: {why}");
                    tracing::error!(target: "trident::recorder", "{message}");
                    RecorderHealth::count(&self.health.runs_failed, 1);
                    RecorderHealth::count(&self.health.write_errors, 1);
                    self.health.raise(message.clone());
                    self.announce(serde_json::json!({"type": "event", "event": "run-unrecorded", "level": "error", "reason": why, "seq": s.seq}));
                    self.announce(serde_json::json!({"type": "event", "event": "alarm", "level": "error", "message": message}));
                    Recording::Unrecorded {
                        reason: why,
                        samples: 0,
                    }
                }
            };
        }
        match &mut self.recording {
            Recording::Idle => {}
            Recording::Unrecorded { samples, reason } => {
                *samples += 1;
                RecorderHealth::count(&self.health.samples_not_recorded, 1);
                if !recording {
                    let (samples, reason) = (*samples, reason.clone());
                    tracing::error!(target: "trident::recorder", samples, %reason, "the run ended unrecorded");
                    self.recording = Recording::Idle;
                }
            }
            Recording::Open(run) => {
                run.seen += 1;
                run.stopped |= s.mode == Mode::Stopping;
                let row = RunRow::from_sample(s);
                let cpu_before = telemetry::thread_cpu_ns();
                let failed = write_mcap(
                    run,
                    &mut self.events,
                    &self.registry,
                    &row,
                    tracked.as_ref().map(|t| (t, s)),
                );
                if run.mcap.is_some() {
                    RecorderHealth::count(&self.health.mcap_cycles, 1);
                    RecorderHealth::count(
                        &self.health.mcap_write_ns,
                        telemetry::thread_cpu_ns().saturating_sub(cpu_before),
                    );
                }
                if let Some(why) = failed {
                    let id = run.manifest.header.id.clone();
                    self.mcap_failed(&id, &why);
                }
                let Recording::Open(run) = &mut self.recording else {
                    return;
                };
                if run.failure.is_none() {
                    if let Err(e) = run.csv.serialize(row) {
                        let e = match e.into_kind() {
                            csv::ErrorKind::Io(e) => e,
                            other => std::io::Error::other(format!("{other:?}")),
                        };
                        self.fail(&e);
                    } else if let Recording::Open(run) = &mut self.recording {
                        run.acc.add(s);
                        run.manifest.samples += 1;
                        run.manifest.last_seq = s.seq;
                    }
                } else {
                    RecorderHealth::count(&self.health.samples_not_recorded, 1);
                }
                let Recording::Open(run) = &mut self.recording else {
                    return;
                };
                // Lost in the ring, and (after a failure) not written.
                run.manifest.dropped_samples =
                    (lost - run.lost_at_start) + (run.seen - run.manifest.samples);
                if let Ok(g) = self.registry.gains.lock()
                    && let Some(gains) = g.get(&s.gains_version)
                {
                    run.manifest.gains.entry(s.gains_version).or_insert(*gains);
                }
                if s.trajectory_version > 0
                    && let Ok(t) = self.registry.trajectories.lock()
                    && let Some(registered) = t.get(&s.trajectory_version)
                {
                    run.manifest
                        .trajectories
                        .entry(s.trajectory_version)
                        .or_insert_with(|| registered.request.clone());
                }
                if !recording {
                    let ending = self.ending(s);
                    self.close(ending);
                }
            }
        }
    }

    /// A run's MCAP file was given up (`why`): counted, an alarm, an event, a log line. The
    /// CSV goes on.
    fn mcap_failed(&mut self, id: &str, why: &str) {
        RecorderHealth::count(&self.health.write_errors, 1);
        let message = format!("run {id}: its MCAP file was given up ({why}); the CSV goes on");
        tracing::error!(target: "trident::recorder", run = %id, "{message}");
        self.health.raise(message.clone());
        self.announce(serde_json::json!({"type": "event", "event": "alarm", "level": "error", "message": message}));
    }

    /// How the open run ends with sample `s`, the first out of running and stopping: the mode
    /// it went to, whether it went through stopping, the fault event, and who stopped,
    /// disabled or e-stopped it (the event log's, since the run started).
    fn ending(&self, s: &Sample) -> Ending {
        let Recording::Open(run) = &self.recording else {
            return Ending::shutdown();
        };
        let since = run.manifest.header.started_unix_ms;
        let by = |kind: &str| {
            self.settings
                .event_log
                .as_ref()
                .and_then(|log| log.who_last(kind, since))
                .flatten()
        };
        let with_by = |words: &str, by: &Option<String>| match by {
            Some(who) => format!("{words} by {who}"),
            None => words.to_string(),
        };
        let ending = |kind, reason: String, by| Ending {
            kind,
            reason,
            by,
            fault: None,
        };
        match s.mode {
            Mode::Fault => {
                let facts = self
                    .faults
                    .iter()
                    .rev()
                    .filter(|e| (run.manifest.first_seq..=s.seq).contains(&e.seq))
                    .filter_map(|e| FaultFacts::of(&e.kind))
                    .find(|f| f.kind == s.fault);
                let text = facts.map(|f| match &self.settings.drive {
                    Some(drive) => f.text_with(|k, d| drive.describe_fault(k, d)),
                    None => f.text(),
                });
                let reason = match text {
                    Some(t) => format!("fault: {} ({t})", s.fault.name()),
                    None => format!("fault: {}", s.fault.name()),
                };
                Ending {
                    fault: Some(s.fault.name().to_string()),
                    ..ending(EndKind::Fault, reason, None)
                }
            }
            Mode::EStop => {
                let by = by("estop");
                ending(EndKind::Estop, with_by("e-stop", &by), by)
            }
            Mode::Disabled => {
                let by = by("disable");
                ending(EndKind::Disabled, with_by("disabled mid-run", &by), by)
            }
            Mode::Enabled
                if run.stopped || (run.manifest.first_seq..=s.seq).contains(&self.stopping_seq) =>
            {
                let by = by("stop");
                ending(EndKind::Stopped, with_by("stopped", &by), by)
            }
            Mode::Enabled => ending(
                EndKind::Completed,
                format!(
                    "completed: trajectory v{} ran to its end",
                    s.trajectory_version
                ),
                None,
            ),
            other => ending(EndKind::Unknown, other.name().to_string(), None),
        }
    }

    /// A run began: the event log says so.
    fn log_run_started(&self, id: &str, s: &Sample) {
        let Some(log) = &self.settings.event_log else {
            return;
        };
        let trajectory = self
            .registry
            .trajectories
            .lock()
            .ok()
            .and_then(|t| t.get(&s.trajectory_version).map(|r| r.request.name()));
        log.record(
            "run-started",
            None,
            format!(
                "run {id} started: {} v{} on {} gains v{}",
                trajectory.unwrap_or("trajectory"),
                s.trajectory_version,
                s.controller.name().to_uppercase(),
                s.gains_version
            ),
            serde_json::json!({
                "id": id,
                "trajectory_version": s.trajectory_version,
                "trajectory": trajectory,
                "controller": s.controller.name(),
                "gains_version": s.gains_version,
            }),
        );
    }

    /// A run ended: the event log says how, with its metrics.
    fn log_run_ended(&self, manifest: &Manifest) {
        let Some(log) = &self.settings.event_log else {
            return;
        };
        let h = &manifest.header;
        let reason = h.end_reason.as_deref().unwrap_or("ended");
        let metrics = manifest.summary.as_ref().map_or_else(String::new, |m| {
            format!(
                "; RMS error {:.0}/{:.0} µm, peak torque {:.2} N·m, {:.2} s",
                m.rms_error_m[0] * 1e6,
                m.rms_error_m[1] * 1e6,
                m.peak_torque_nm.iter().fold(0.0_f64, |a, t| a.max(t.abs())),
                m.duration_s
            )
        });
        log.record(
            "run-ended",
            h.end_by.as_deref(),
            format!("run {} ended ({}): {reason}{metrics}", h.id, h.status),
            serde_json::json!({
                "id": h.id,
                "status": h.status,
                "end_kind": h.end_kind,
                "end_reason": h.end_reason,
                "end_by": h.end_by,
                "end_fault": h.end_fault,
                "samples": manifest.samples,
                "dropped_samples": manifest.dropped_samples,
                "summary": manifest.summary,
            }),
        );
    }

    /// An event of the loop, kept until its cycle's sample is written.
    pub(super) fn queue_event(&mut self, e: &Event) {
        if let EventKind::ModeChanged {
            to: Mode::Stopping, ..
        } = e.kind
        {
            self.stopping_seq = e.seq;
        }
        if matches!(e.kind, EventKind::Fault { .. }) {
            if self.faults.len() == FAULTS_KEPT {
                self.faults.pop_front();
            }
            self.faults.push_back(*e);
        }
        if self.events.len() == EVENTS_QUEUED {
            self.events.pop_front();
        }
        self.events.push_back(*e);
    }

    /// Events of cycles already written (or never part of a run) are let go.
    pub(super) fn forget_events_up_to(&mut self, seq: u64) {
        while self.events.front().is_some_and(|e| e.seq <= seq) {
            self.events.pop_front();
        }
    }

    /// The open run cannot be written: stop writing it (once), and say so once.
    fn fail(&mut self, e: &std::io::Error) {
        let Recording::Open(run) = &mut self.recording else {
            return;
        };
        RecorderHealth::count(&self.health.write_errors, 1);
        if run.failure.is_some() {
            return;
        }
        let why = reason(e);
        run.abandoned.store(true, Ordering::Relaxed);
        run.failure = Some(why.clone());
        run.manifest.header.failure = Some(why.clone());
        // The run failed as a whole: its MCAP file stops where it is too (its whole chunks
        // read), under the run's one alarm.
        if run.mcap.take().is_some() {
            run.manifest.mcap_failure = Some(why.clone());
        }
        self.index.put(&run.manifest);
        // The samples from here on are not written.
        let unwritten = run.seen - run.manifest.samples;
        RecorderHealth::count(&self.health.samples_not_recorded, unwritten);
        RecorderHealth::count(&self.health.runs_failed, 1);
        let id = run.manifest.header.id.clone();
        let message = format!("run {id} is no longer being recorded: {why}");
        tracing::error!(target: "trident::recorder", run = %id, error = %e, "{message}");
        self.health.raise(message.clone());
        self.announce(serde_json::json!({"type": "event", "event": "run-failed", "level": "error", "id": id, "reason": why}));
        self.announce(serde_json::json!({"type": "event", "event": "alarm", "level": "error", "message": message}));
    }

    /// Flush and sync the open run when due (`force`: now), and retry refused manifests.
    pub(super) fn sync_if_due(&mut self, force: bool) {
        let interval = Duration::from_secs_f64(self.settings.flush_interval_s);
        self.retry_pending();
        let Recording::Open(run) = &mut self.recording else {
            return;
        };
        // Due when the next round would be late: what reaches the disk is then never older
        // than the interval (a sync takes the rows read in its own round).
        if run.failure.is_some() || !(force || run.last_sync.elapsed() + POLL >= interval) {
            return;
        }
        let synced = run
            .csv
            .flush()
            .and_then(|()| run.csv.get_ref().file()?.sync_data());
        match synced {
            Ok(()) => {
                run.last_sync = Instant::now();
                // What is on disk now is what the listing says.
                self.index.put(&run.manifest);
            }
            Err(e) => return self.fail(&e),
        }
        let cpu_before = telemetry::thread_cpu_ns();
        let synced = run.mcap.as_mut().map(OpenMcap::sync);
        RecorderHealth::count(
            &self.health.mcap_write_ns,
            telemetry::thread_cpu_ns().saturating_sub(cpu_before),
        );
        if let Some(Err(e)) = synced {
            let why = e.to_string();
            run.mcap = None;
            run.manifest.mcap_failure = Some(why.clone());
            let id = run.manifest.header.id.clone();
            self.mcap_failed(&id, &why);
        }
    }

    /// Close the open run, ended as `ending` says.
    pub(super) fn close(&mut self, ending: Ending) {
        let reason = ending.reason.as_str();
        let Recording::Open(run) = std::mem::replace(&mut self.recording, Recording::Idle) else {
            return;
        };
        let mut run = *run;
        if run.failure.is_none() {
            let synced = run
                .csv
                .flush()
                .and_then(|()| run.csv.get_ref().file()?.sync_all());
            if let Err(e) = synced {
                self.recording = Recording::Open(Box::new(run));
                self.fail(&e);
                let Recording::Open(back) = std::mem::replace(&mut self.recording, Recording::Idle)
                else {
                    return;
                };
                run = *back;
            }
        }
        run.manifest.header.ended_unix_ms = Some(telemetry::unix_now_ms());
        run.manifest.header.end_kind = ending.kind;
        run.manifest.header.end_reason = Some(reason.to_string());
        run.manifest.header.end_by = ending.by.clone();
        run.manifest.header.end_fault = ending.fault.clone();
        match run.failure.clone() {
            None => {
                run.manifest.header.status = "complete".into();
                run.manifest.checksum_fnv1a64 = Some(run.csv.get_ref().hash().hex());
                run.manifest.summary = Some(run.acc.summary());
            }
            Some(why) => {
                run.abandoned.store(true, Ordering::Relaxed);
                run.manifest.header.status = "failed".into();
                run.manifest.header.failure = Some(why);
                // The file is the truth: its whole rows, their checksum and summary.
                if let Err(e) = close_from_disk(&run.dir, &mut run.manifest) {
                    RecorderHealth::count(&self.health.write_errors, 1);
                    tracing::error!(target: "trident::recorder", run = %run.manifest.header.id, error = %e, "cannot read the failed run back");
                }
                run.manifest.dropped_samples = run.seen.saturating_sub(run.manifest.samples);
                tracing::error!(target: "trident::recorder", run = %run.manifest.header.id, samples = run.manifest.samples, dropped = run.manifest.dropped_samples, "the run ended with part of it unrecorded");
            }
        }
        if let Some(m) = run.mcap.take()
            && let Err(e) = m.finish(&run.manifest)
        {
            let why = e.to_string();
            run.manifest.mcap_failure = Some(why.clone());
            let id = run.manifest.header.id.clone();
            self.mcap_failed(&id, &why);
        }
        release_room(&run.dir);
        let written = write_manifest(&run.dir, &run.manifest);
        if let Err(e) = &written {
            RecorderHealth::count(&self.health.write_errors, 1);
            tracing::error!(target: "trident::recorder", run = %run.manifest.header.id, error = %e, "cannot write the closing manifest; retrying");
            self.pending.push((run.dir.clone(), run.manifest.clone()));
        }
        self.index.put_closed(&run.manifest, written.is_ok());
        if run.manifest.header.status == "complete" {
            self.health.clear();
        }
        self.announce(serde_json::json!({
            "type": "event",
            "event": "run-ended",
            "id": run.manifest.header.id,
            "status": run.manifest.header.status,
            "reason": reason,
            "end_kind": ending.kind,
            "end_by": ending.by,
            "end_fault": ending.fault,
            "samples": run.manifest.samples,
            "dropped_samples": run.manifest.dropped_samples,
            "summary": run.manifest.summary,
        }));
        self.log_run_ended(&run.manifest);
        self.prune();
    }

    /// Write the closing manifests the disk refused before, if it takes them now.
    pub(super) fn retry_pending(&mut self) {
        let index = &self.index;
        self.pending.retain(|(dir, manifest)| {
            let failed = write_manifest(dir, manifest).is_err();
            if !failed {
                index.put_closed(manifest, true);
            }
            failed
        });
    }

    /// Keep the runs directory within its retention: delete the oldest runs.
    fn prune(&mut self) {
        RecorderHealth::count(&self.health.runs_pruned, self.index.prune());
    }

    fn announce(&self, event: serde_json::Value) {
        if let Some(tx) = &self.settings.events {
            let _ = tx.send(event.to_string());
        }
    }
}
