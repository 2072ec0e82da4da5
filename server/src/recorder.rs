//! Every run recorded every cycle, crash-tolerant: one folder per run under the runs directory
//! with `samples.csv` (appended, flushed and fsynced at least every flush interval, so a crash
//! loses at most that much) and `manifest.json` (written when the run starts with status
//! `recording`, rewritten when it ends with the counts, the summary and a checksum).
//!
//! A run starts when the loop enters `running` and ends when it leaves running and stopping
//! (completion, stop, fault, e-stop, disable); the sample that ends it is the run's last row.
//! The recorder is a thread of its own reading the sample ring; if it falls behind, the ring
//! overwrites and the manifest counts the dropped samples.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use trident_control::ControllerGains;
use trident_runtime::{LoadedTrajectory, Mode, ReadOutcome, RingReader, Sample};
use utoipa::ToSchema;

use crate::requests::TrajectoryBody;
use crate::run_row::{COLUMNS, RunRow};

/// A trajectory as the API took it: the request (what the manifest records), and the motion it
/// planned (the path and its approach move, validated) — kept as values, never re-parsed.
#[derive(Debug, Clone)]
pub struct RegisteredTrajectory {
    /// The request.
    pub request: TrajectoryBody,
    /// The planned motion.
    pub planned: LoadedTrajectory,
}

/// What the API remembers about versions, so a manifest can say which gains and which
/// trajectory produced which cycles.
#[derive(Debug, Default)]
pub struct Registry {
    /// Gains by gains version.
    pub gains: Mutex<BTreeMap<u64, ControllerGains>>,
    /// Trajectories by trajectory version.
    pub trajectories: Mutex<BTreeMap<u64, RegisteredTrajectory>>,
}

impl Registry {
    /// `n + 1` points along trajectory `version`'s planned motion (its approach move
    /// included), if that version is known.
    pub fn path_points(&self, version: u64, n: usize) -> Option<Vec<[f64; 2]>> {
        let planned = self
            .trajectories
            .lock()
            .ok()?
            .get(&version)?
            .planned
            .clone();
        Some(motion_points(&planned, n))
    }
}

/// `n + 1` points evenly in time along approach and path.
pub fn motion_points(motion: &LoadedTrajectory, n: usize) -> Vec<[f64; 2]> {
    let approach_s = motion.approach.map_or(0.0, |a| a.duration_s());
    let d = approach_s + motion.trajectory.duration_s();
    let n = n.max(1);
    (0..=n)
        .map(|k| {
            let t = d * k as f64 / n as f64;
            let p = match &motion.approach {
                Some(a) if t < approach_s => a.sample(t).position_m,
                _ => motion.trajectory.sample(t - approach_s).position_m,
            };
            [p.x, p.y]
        })
        .collect()
}

/// `n + 1` points along the path of a trajectory request (as a manifest records it), if it
/// still builds.
pub fn request_points(request: &TrajectoryBody, n: usize) -> Option<Vec<[f64; 2]>> {
    let trajectory = request.to_trajectory().ok()?;
    Some(motion_points(
        &LoadedTrajectory {
            trajectory,
            approach: None,
        },
        n,
    ))
}

/// Summary metrics of a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, ToSchema)]
pub struct RunSummary {
    /// RMS tracking error x, y over the running cycles [m].
    pub rms_error_m: [f64; 2],
    /// Largest |error| x, y over the running cycles [m].
    pub max_error_m: [f64; 2],
    /// Largest |torque| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Control time from first to last sample [s].
    pub duration_s: f64,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Manifest {
    /// The run's id (its folder name).
    pub id: String,
    /// `recording` while it runs (and after a crash), `complete` once closed.
    pub status: String,
    /// Wall-clock start [ms since the Unix epoch].
    pub started_unix_ms: u64,
    /// Wall-clock end, when complete.
    pub ended_unix_ms: Option<u64>,
    /// Why it ended: the mode it went to, and the fault if one.
    pub end_reason: Option<String>,
    /// The software that recorded it.
    pub software_version: String,
    /// The server configuration in effect (tokens removed).
    #[schema(value_type = Object)]
    pub configuration: serde_json::Value,
    /// Gains versions that ran, with their gains.
    #[schema(value_type = BTreeMap<String, Object>)]
    pub gains: BTreeMap<u64, ControllerGains>,
    /// Trajectory versions that ran, with their requests.
    #[schema(value_type = BTreeMap<String, TrajectoryBody>)]
    pub trajectories: BTreeMap<u64, TrajectoryBody>,
    /// First and last sample sequence numbers.
    pub first_seq: u64,
    /// Last sample's sequence number.
    pub last_seq: u64,
    /// Samples written.
    pub samples: u64,
    /// Samples lost because the recorder fell behind.
    pub dropped_samples: u64,
    /// FNV-1a 64 of `samples.csv`, hex, when complete.
    pub checksum_fnv1a64: Option<String>,
    /// Metrics, when complete.
    pub summary: Option<RunSummary>,
}

/// FNV-1a, 64 bit.
#[derive(Debug, Clone, Copy)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    /// Feed bytes.
    pub fn update(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
    /// The hash, hex.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// What the recorder needs to know.
#[derive(Debug, Clone)]
pub struct RecorderSettings {
    /// Longest time data may sit in memory [s].
    pub flush_interval_s: f64,
    /// The configuration to record in each manifest.
    pub configuration: serde_json::Value,
    /// Where to announce runs starting and ending (the stream's event channel), if anywhere.
    pub events: Option<tokio::sync::broadcast::Sender<String>>,
}

#[derive(Default)]
struct Accumulator {
    sum_sq: [f64; 2],
    max_abs: [f64; 2],
    running: u64,
    peak_torque: [f64; 3],
    first_t: f64,
    last_t: f64,
}

impl Accumulator {
    fn add(&mut self, s: &Sample) {
        if s.mode == Mode::Running {
            for i in 0..2 {
                self.sum_sq[i] += s.error_m[i] * s.error_m[i];
                self.max_abs[i] = self.max_abs[i].max(s.error_m[i].abs());
            }
            self.running += 1;
        }
        for i in 0..3 {
            self.peak_torque[i] = self.peak_torque[i].max(s.torque_nm[i].abs());
        }
        self.last_t = s.time_s;
    }

    fn summary(&self) -> RunSummary {
        let n = self.running.max(1) as f64;
        RunSummary {
            rms_error_m: [(self.sum_sq[0] / n).sqrt(), (self.sum_sq[1] / n).sqrt()],
            max_error_m: self.max_abs,
            peak_torque_nm: self.peak_torque,
            duration_s: self.last_t - self.first_t,
        }
    }
}

/// The file under the CSV writer: every byte written is hashed on its way to disk.
struct HashingFile {
    file: BufWriter<File>,
    hash: Fnv1a,
}

impl Write for HashingFile {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(bytes)?;
        self.hash.update(&bytes[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

struct OpenRun {
    dir: PathBuf,
    manifest: Manifest,
    csv: csv::Writer<HashingFile>,
    acc: Accumulator,
    lost_at_start: u64,
    last_sync: Instant,
}

fn write_manifest(dir: &Path, manifest: &Manifest) -> std::io::Result<()> {
    // Write aside, then rename: a crash leaves the old manifest or the new, never half of one.
    let tmp = dir.join("manifest.json.tmp");
    let text = serde_json::to_vec_pretty(manifest).map_err(std::io::Error::other)?;
    {
        let mut f = File::create(&tmp)?;
        f.write_all(&text)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, dir.join("manifest.json"))
}

struct Writer {
    settings: RecorderSettings,
    registry: Arc<Registry>,
    index: Arc<RunIndex>,
    open: Option<OpenRun>,
    counter: u64,
}

impl Writer {
    fn open_run(&mut self, s: &Sample, lost: u64) -> std::io::Result<()> {
        let started = unix_ms();
        self.counter += 1;
        let id = format!("run-{started}-{:03}", self.counter % 1000);
        let dir = self.index.dir().join(&id);
        std::fs::create_dir_all(&dir)?;
        let file = HashingFile {
            file: BufWriter::with_capacity(1 << 16, File::create(dir.join("samples.csv"))?),
            hash: Fnv1a::default(),
        };
        let mut csv = csv::WriterBuilder::new()
            .has_headers(false)
            .buffer_capacity(1 << 14)
            .from_writer(file);
        csv.write_record(COLUMNS)?;
        let manifest = Manifest {
            id,
            status: "recording".into(),
            started_unix_ms: started,
            ended_unix_ms: None,
            end_reason: None,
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
        };
        write_manifest(&dir, &manifest)?;
        self.index.put(&manifest);
        self.announce(serde_json::json!({"type": "event", "event": "run-started", "id": manifest.id, "seq": s.seq, "t": s.time_s}));
        self.open = Some(OpenRun {
            dir,
            manifest,
            csv,
            acc: Accumulator {
                first_t: s.time_s,
                ..Accumulator::default()
            },
            lost_at_start: lost,
            last_sync: Instant::now(),
        });
        Ok(())
    }

    fn write(&mut self, s: &Sample, lost: u64) -> std::io::Result<()> {
        let recording = matches!(s.mode, Mode::Running | Mode::Stopping);
        if self.open.is_none() {
            if s.mode != Mode::Running {
                return Ok(());
            }
            self.open_run(s, lost)?;
        }
        let Some(run) = self.open.as_mut() else {
            return Ok(());
        };
        run.csv.serialize(RunRow::from_sample(s))?;
        run.acc.add(s);
        run.manifest.samples += 1;
        run.manifest.last_seq = s.seq;
        run.manifest.dropped_samples = lost - run.lost_at_start;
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
            let reason = if s.fault == trident_runtime::FaultKind::None {
                s.mode.name().to_string()
            } else {
                format!("{}: {}", s.mode.name(), s.fault.name())
            };
            self.close(&reason)?;
        }
        Ok(())
    }

    fn sync_if_due(&mut self, force: bool) -> std::io::Result<()> {
        let interval = Duration::from_secs_f64(self.settings.flush_interval_s);
        if let Some(run) = self.open.as_mut()
            && (force || run.last_sync.elapsed() >= interval)
        {
            run.csv.flush()?;
            run.csv.get_ref().file.get_ref().sync_data()?;
            run.last_sync = Instant::now();
            // What is on disk now is what the listing says.
            self.index.put(&run.manifest);
        }
        Ok(())
    }

    fn close(&mut self, reason: &str) -> std::io::Result<()> {
        if let Some(mut run) = self.open.take() {
            run.csv.flush()?;
            run.csv.get_ref().file.get_ref().sync_all()?;
            run.manifest.status = "complete".into();
            run.manifest.ended_unix_ms = Some(unix_ms());
            run.manifest.end_reason = Some(reason.to_string());
            run.manifest.checksum_fnv1a64 = Some(run.csv.get_ref().hash.hex());
            run.manifest.summary = Some(run.acc.summary());
            write_manifest(&run.dir, &run.manifest)?;
            self.index.put(&run.manifest);
            self.announce(serde_json::json!({
                "type": "event",
                "event": "run-ended",
                "id": run.manifest.id,
                "reason": reason,
                "samples": run.manifest.samples,
                "summary": run.manifest.summary,
            }));
        }
        Ok(())
    }

    fn announce(&self, event: serde_json::Value) {
        if let Some(tx) = &self.settings.events {
            let _ = tx.send(event.to_string());
        }
    }
}

/// The recorder thread.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Recorder {
    /// Start recording from `reader` into `index`'s directory, keeping `index` up to date.
    pub fn spawn(
        mut reader: RingReader<Sample>,
        settings: RecorderSettings,
        registry: Arc<Registry>,
        index: Arc<RunIndex>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(index.dir())?;
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let thread = std::thread::Builder::new()
            .name("trident-recorder".into())
            .spawn(move || {
                let mut writer = Writer {
                    settings,
                    registry,
                    index,
                    open: None,
                    counter: 0,
                };
                let mut s = Sample::default();
                loop {
                    // Read the stop flag before draining: everything published before it was
                    // set is written.
                    let last_round = stopping.load(Ordering::Acquire);
                    while reader.next(&mut s) == ReadOutcome::Record {
                        if let Err(e) = writer.write(&s, reader.lost()) {
                            tracing::error!(target: "trident::recorder", error = %e, "recording failed");
                        }
                    }
                    if let Err(e) = writer.sync_if_due(last_round) {
                        tracing::error!(target: "trident::recorder", error = %e, "recording failed");
                    }
                    if last_round {
                        if let Err(e) = writer.close("shutdown") {
                            tracing::error!(target: "trident::recorder", error = %e, "recording failed");
                        }
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Write what is left, close an open run, stop.
    pub fn finish(mut self) {
        self.finish_inner();
    }

    fn finish_inner(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.finish_inner();
    }
}

/// The runs directory's manifests, read once at start-up and then kept up to date by the
/// recorder, so listing runs reads no file.
#[derive(Debug)]
pub struct RunIndex {
    dir: PathBuf,
    runs: Mutex<BTreeMap<String, Manifest>>,
}

/// Whether `id` can name a run folder (no separators, no dots: never a path elsewhere).
pub fn valid_run_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
}

impl RunIndex {
    /// Read every run's manifest in `dir` (a run that never closed — a crash — has its sample
    /// count recovered from the complete lines of its CSV, once).
    pub fn load(dir: &Path) -> Self {
        let runs = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| read_manifest(dir, &e.file_name().to_string_lossy()))
            .map(|m| (m.id.clone(), m))
            .collect();
        Self {
            dir: dir.to_path_buf(),
            runs: Mutex::new(runs),
        }
    }

    /// The runs directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Every run, newest first.
    pub fn list(&self) -> Vec<Manifest> {
        let mut runs: Vec<Manifest> = self
            .runs
            .lock()
            .map(|r| r.values().cloned().collect())
            .unwrap_or_default();
        runs.sort_by(|a, b| {
            b.started_unix_ms
                .cmp(&a.started_unix_ms)
                .then(b.id.cmp(&a.id))
        });
        runs
    }

    /// One run's manifest.
    pub fn get(&self, id: &str) -> Option<Manifest> {
        if !valid_run_id(id) {
            return None;
        }
        self.runs.lock().ok()?.get(id).cloned()
    }

    /// The path of a known run's `samples.csv`.
    pub fn samples_path(&self, id: &str) -> Option<PathBuf> {
        self.get(id)
            .map(|m| self.dir.join(m.id).join("samples.csv"))
    }

    fn put(&self, manifest: &Manifest) {
        if let Ok(mut runs) = self.runs.lock() {
            runs.insert(manifest.id.clone(), manifest.clone());
        }
    }
}

/// A run's manifest from disk, with the sample count recovered from the CSV for a run that
/// never closed.
fn read_manifest(runs_dir: &Path, id: &str) -> Option<Manifest> {
    if !valid_run_id(id) {
        return None;
    }
    let dir = runs_dir.join(id);
    let mut manifest: Manifest =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).ok()?).ok()?;
    if manifest.status != "complete"
        && let Ok(file) = File::open(dir.join("samples.csv"))
    {
        // Whole lines only (the last one may have been cut by the crash), counted while
        // streaming the file.
        let mut lines = 0u64;
        let mut reader = std::io::BufReader::new(file);
        let mut buf = Vec::with_capacity(512);
        while std::io::BufRead::read_until(&mut reader, b'\n', &mut buf).is_ok_and(|n| n > 0) {
            if buf.last() == Some(&b'\n') {
                lines += 1;
            }
            buf.clear();
        }
        manifest.samples = lines.saturating_sub(1);
    }
    Some(manifest)
}
