//! Every run recorded every cycle, crash-tolerant: one folder per run under the runs directory
//! with `samples.csv` (appended, flushed and fsynced at least every flush interval, so a crash
//! loses at most that much) and `manifest.json` (written when the run starts with status
//! `recording`, rewritten when it ends with the counts, the summary and a checksum).
//!
//! A run starts when the loop enters `running` and ends when it leaves running and stopping
//! (completion, stop, fault, e-stop, disable); the sample that ends it is the run's last row.
//! The recorder is a thread of its own reading the sample ring; if it falls behind, the ring
//! overwrites and the manifest counts the dropped samples.
//!
//! A run that cannot be written (a full disk, any I/O error) is never lost silently: the
//! recorder stops writing it, counts every later sample as dropped, raises an alarm, sends a
//! `run-failed` event and logs once; when the run ends its CSV is cut to its last whole row and
//! the manifest says `failed` with the reason, the rows that survived and their checksum (room
//! for that manifest is reserved when the run starts). A run cut by a crash is closed as
//! `interrupted` the same way at the next start-up. [`RecorderHealth`] holds the counters and
//! the alarm.
//!
//! Each run is also written as `run.mcap` (when [`RecorderSettings::mcap`] says what to put in
//! it): the live Foxglove view's channels and schemas ([`crate::telemetry`]) with the run's
//! events, the manifest as metadata, the robot description and the configuration as
//! attachments. Its chunks are closed and fsynced with the CSV, so a crash loses the same few
//! cycles from both; a file cut by a crash lacks only its summary (readers scan its chunks).
//! An MCAP file that cannot be written is given up on its own (the manifest's `mcap_failure`
//! says why, an alarm is raised): the CSV, the run's record of truth, goes on.

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use trident_control::{ControllerGains, Mechanism, RobotDescription};
use trident_runtime::{Event, LoadedTrajectory, Mode, ReadOutcome, RingReader, Sample};
use utoipa::ToSchema;

use crate::requests::TrajectoryBody;
use crate::run_row::{COLUMNS, RunRow};
use crate::telemetry::{self, mcap_run};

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

/// Versions of gains, and of trajectories, the registry remembers: the newest ones (the one in
/// effect is always among them: versions only grow, and each load or switch makes the newest).
pub const REMEMBERED_VERSIONS: usize = 64;

fn remember<T>(map: &Mutex<BTreeMap<u64, T>>, version: u64, value: T) {
    if let Ok(mut m) = map.lock() {
        m.insert(version, value);
        while m.len() > REMEMBERED_VERSIONS {
            m.pop_first();
        }
    }
}

impl Registry {
    /// Remember gains `version` (forgetting the oldest beyond [`REMEMBERED_VERSIONS`]).
    pub fn remember_gains(&self, version: u64, gains: ControllerGains) {
        remember(&self.gains, version, gains);
    }

    /// Remember trajectory `version` (forgetting the oldest beyond [`REMEMBERED_VERSIONS`]).
    pub fn remember_trajectory(&self, version: u64, trajectory: RegisteredTrajectory) {
        remember(&self.trajectories, version, trajectory);
    }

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

    /// The request that made trajectory `version`, if known.
    pub fn trajectory_request(&self, version: u64) -> Option<TrajectoryBody> {
        Some(
            self.trajectories
                .lock()
                .ok()?
                .get(&version)?
                .request
                .clone(),
        )
    }

    /// Gains `version`, if known.
    pub fn gains_of(&self, version: u64) -> Option<ControllerGains> {
        self.gains.lock().ok()?.get(&version).copied()
    }

    /// The path of trajectory `version` (400 segments) when it is not `shown` (the version
    /// whose path a view shows now) and is registered; `shown` becomes it. A trajectory the
    /// API has not registered yet (the loop answers first) is found on a later call.
    pub fn new_path(&self, shown: &mut u64, version: u64) -> Option<Vec<[f64; 2]>> {
        if version == 0 || version == *shown {
            return None;
        }
        let points = self.path_points(version, 400)?;
        *shown = version;
        Some(points)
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
    /// `recording` while it runs; `complete` once closed whole; `failed` when it could not be
    /// written to the end (see `failure`); `interrupted` when the server stopped without
    /// closing it (closed at the next start-up with what survived).
    pub status: String,
    /// Wall-clock start [ms since the Unix epoch].
    pub started_unix_ms: u64,
    /// Wall-clock end, when complete.
    pub ended_unix_ms: Option<u64>,
    /// Why it ended: the mode it went to, and the fault if one.
    pub end_reason: Option<String>,
    /// Why it is not whole (`failed`: e.g. "disk full"; `interrupted`: the server stopped
    /// without closing it); the rows before it are intact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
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
    /// Why `run.mcap` stopped being written, if it did (the CSV is unaffected).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcap_failure: Option<String>,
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
    /// A run starts being recorded only with this much free space [bytes].
    pub min_free_bytes: u64,
    /// Runs kept (0: all); see [`crate::config::RecorderConfig::max_runs`].
    pub max_runs: usize,
    /// What each run's `run.mcap` carries besides its cycles; `None`: no MCAP files.
    pub mcap: Option<McapContext>,
}

/// What a run's MCAP file carries besides its cycles and events.
#[derive(Debug, Clone)]
pub struct McapContext {
    /// The robot (attached, and on `/trident/robot`).
    pub robot: RobotDescription,
    /// The loop's period [s].
    pub period_s: f64,
    /// The workspace outline [m] (the scene's layout).
    pub outline_m: Vec<[f64; 2]>,
}

/// A run's MCAP file being written.
struct OpenMcap {
    file: mcap_run::McapFile<BufWriter<File>>,
    /// The same file, to fsync it.
    sync: File,
    channels: mcap_run::Channels,
    /// Unix time of the run's first cycle's control time 0 [ns].
    anchor_ns: u64,
    /// The trajectory whose path the scene shows (0: none yet).
    path_version: u64,
}

impl OpenMcap {
    fn create(
        dir: &Path,
        manifest: &Manifest,
        context: &McapContext,
        first: &Sample,
    ) -> Result<Self, mcap_run::McapError> {
        let path = dir.join("run.mcap");
        let handle = File::create(&path)?;
        let sync = handle.try_clone()?;
        let mechanism = context.robot.mechanism();
        let mut file = mcap_run::McapFile::new(
            BufWriter::with_capacity(1 << 16, handle),
            mechanism,
            MCAP_CHUNK_BYTES,
        )?;
        let mut channels = file.channels("")?;
        let now_ns = manifest.started_unix_ms * 1_000_000;
        let anchor_ns = telemetry::anchor_ns(first);
        file.metadata("run", manifest_metadata(manifest))?;
        let robot_toml = toml::to_string(&context.robot).unwrap_or_default();
        file.attach(
            "robot.toml",
            "application/toml",
            robot_toml.as_bytes(),
            now_ns,
        )?;
        let configuration = serde_json::to_vec_pretty(&manifest.configuration).unwrap_or_default();
        file.attach(
            "configuration.json",
            "application/json",
            &configuration,
            now_ns,
        )?;
        let robot = telemetry::robot_message(&context.robot, context.period_s, &context.outline_m);
        file.robot(&mut channels, &robot, now_ns)?;
        file.layout(&mut channels, &context.outline_m, now_ns)?;
        Ok(Self {
            file,
            sync,
            channels,
            anchor_ns,
            path_version: 0,
        })
    }

    fn cycle(&mut self, row: &RunRow, registry: &Registry) -> Result<(), mcap_run::McapError> {
        let log_time = telemetry::log_time_ns(self.anchor_ns, row.t);
        if let Some(points) = registry.new_path(&mut self.path_version, row.trajectory_version) {
            let update = telemetry::scene::SceneBuilder::path(&points, log_time);
            self.file.scene(&mut self.channels, &update, log_time)?;
        }
        self.file.cycle(&mut self.channels, row, log_time)
    }

    fn event(&mut self, e: &Event, registry: &Registry) -> Result<(), mcap_run::McapError> {
        let Some((level, text)) = telemetry::event_text(e, |v| registry.gains_of(v)) else {
            return Ok(());
        };
        let log_time = telemetry::log_time_ns(self.anchor_ns, e.time_s);
        self.file.event(&mut self.channels, level, &text, log_time)
    }

    /// Close the chunk under way and put it on the disk.
    fn sync(&mut self) -> Result<(), mcap_run::McapError> {
        self.file.flush()?;
        self.sync.sync_data()?;
        Ok(())
    }

    /// The closing manifest as metadata, the summary, the footer, on the disk.
    fn finish(mut self, manifest: &Manifest) -> Result<(), mcap_run::McapError> {
        self.file
            .metadata("manifest", manifest_metadata(manifest))?;
        let mut w = self.file.finish()?;
        w.flush()?;
        self.sync.sync_all()?;
        Ok(())
    }
}

/// An MCAP chunk is closed at every sync, and also when it holds this much [bytes].
const MCAP_CHUNK_BYTES: u64 = 4 << 20;

/// A manifest as MCAP metadata: each field as text (objects as JSON).
fn manifest_metadata(manifest: &Manifest) -> BTreeMap<String, String> {
    let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(manifest) else {
        return BTreeMap::new();
    };
    fields
        .into_iter()
        .map(|(k, v)| {
            let text = match v {
                serde_json::Value::String(s) => s,
                other => other.to_string(),
            };
            (k, text)
        })
        .collect()
}

/// A run's metrics as its cycles come: RMS and largest error over the running cycles, peak
/// torques, duration (the manifest's summary; the fleet's running RMS too).
#[derive(Debug, Default)]
pub struct Accumulator {
    sum_sq: [f64; 2],
    max_abs: [f64; 2],
    running: u64,
    peak_torque: [f64; 3],
    first_t: f64,
    last_t: f64,
}

impl Accumulator {
    /// A run that starts with the cycle at `t_s` [s].
    pub fn starting_at(t_s: f64) -> Self {
        Self {
            first_t: t_s,
            ..Self::default()
        }
    }

    /// Cycles in `running` mode so far.
    pub fn running(&self) -> u64 {
        self.running
    }

    /// Add a cycle.
    pub fn add(&mut self, s: &Sample) {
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

    fn add_row(&mut self, r: &RunRow) {
        if r.mode == Mode::Running {
            let e = [r.ex, r.ey];
            for i in 0..2 {
                self.sum_sq[i] += e[i] * e[i];
                self.max_abs[i] = self.max_abs[i].max(e[i].abs());
            }
            self.running += 1;
        }
        for (i, tau) in [r.tau1, r.tau2, r.tau3].into_iter().enumerate() {
            self.peak_torque[i] = self.peak_torque[i].max(tau.abs());
        }
        self.last_t = r.t;
    }

    /// The summary so far.
    pub fn summary(&self) -> RunSummary {
        let n = self.running.max(1) as f64;
        RunSummary {
            rms_error_m: [(self.sum_sq[0] / n).sqrt(), (self.sum_sq[1] / n).sqrt()],
            max_error_m: self.max_abs,
            peak_torque_nm: self.peak_torque,
            duration_s: self.last_t - self.first_t,
        }
    }
}

/// The file under the CSV writer: every byte written is hashed on its way to disk. Once
/// abandoned (after a failed write) it discards everything, so no buffered bytes reach the
/// file later, after its end was cut to the last whole row.
struct HashingFile {
    file: Option<BufWriter<File>>,
    hash: Fnv1a,
    /// Set when the run is abandoned; shared with [`OpenRun`] (the CSV writer owns this).
    abandoned: Arc<AtomicBool>,
}

impl HashingFile {
    fn file(&self) -> std::io::Result<&File> {
        self.file
            .as_ref()
            .map(BufWriter::get_ref)
            .ok_or_else(|| std::io::Error::other("the run's file was abandoned"))
    }

    /// After abandonment: drop the buffered bytes and the file, without writing them.
    fn discard_if_abandoned(&mut self) -> bool {
        if self.abandoned.load(Ordering::Relaxed) {
            if let Some(w) = self.file.take() {
                let _ = w.into_parts();
            }
            return true;
        }
        false
    }
}

impl Write for HashingFile {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        if self.discard_if_abandoned() {
            return Ok(bytes.len());
        }
        let Some(file) = self.file.as_mut() else {
            return Ok(bytes.len());
        };
        let n = file.write(bytes)?;
        self.hash.update(&bytes[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if self.discard_if_abandoned() {
            return Ok(());
        }
        self.file.as_mut().map_or(Ok(()), Write::flush)
    }
}

impl Drop for HashingFile {
    fn drop(&mut self) {
        self.discard_if_abandoned();
    }
}

/// Space set aside when a run starts for its closing manifest, so a full disk cannot keep it
/// from being written [bytes].
const MANIFEST_RESERVE_BYTES: usize = 64 * 1024;

/// The recorder's health, shared with the API: counters for `/metrics` and the alarm.
#[derive(Debug, Default)]
pub struct RecorderHealth {
    /// Writes that failed (rows, flushes, manifests, run folders).
    pub write_errors: std::sync::atomic::AtomicU64,
    /// Runs that failed (or could not start) being recorded.
    pub runs_failed: std::sync::atomic::AtomicU64,
    /// Samples of failed or unrecorded runs that were not written.
    pub samples_not_recorded: std::sync::atomic::AtomicU64,
    /// Old runs deleted to keep `recorder.max_runs`.
    pub runs_pruned: std::sync::atomic::AtomicU64,
    /// Cycles written to MCAP files.
    pub mcap_cycles: std::sync::atomic::AtomicU64,
    /// The recorder thread's CPU time writing them: events, cycles, closing (compressing)
    /// and syncing chunks (waiting for the disk is not CPU time) [ns].
    pub mcap_write_ns: std::sync::atomic::AtomicU64,
    alarm: Mutex<Option<String>>,
}

impl RecorderHealth {
    /// The recording alarm, while one is raised: what failed. Cleared when a run is recorded
    /// whole again.
    pub fn alarm(&self) -> Option<String> {
        self.alarm.lock().ok().and_then(|a| a.clone())
    }

    fn raise(&self, message: String) {
        if let Ok(mut a) = self.alarm.lock() {
            *a = Some(message);
        }
    }

    fn clear(&self) {
        if let Ok(mut a) = self.alarm.lock() {
            *a = None;
        }
    }

    fn count(counter: &std::sync::atomic::AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// Free space for an unprivileged writer in the file system holding `dir` [bytes].
pub fn free_bytes(dir: &Path) -> Option<u64> {
    let s = nix::sys::statvfs::statvfs(dir).ok()?;
    Some(s.blocks_available() as u64 * s.fragment_size() as u64)
}

/// A short reason for an I/O error: "disk full" for ENOSPC (and quota), else the error.
fn reason(e: &std::io::Error) -> String {
    match e.raw_os_error() {
        Some(code) if code == nix::errno::Errno::ENOSPC as i32 => "disk full".into(),
        Some(code) if code == nix::errno::Errno::EDQUOT as i32 => "disk quota exceeded".into(),
        _ => e.to_string(),
    }
}

/// Close a run from what its folder holds: cut `samples.csv` to its last whole row, and set
/// the manifest's rows, last sequence number, checksum and summary from the file.
fn close_from_disk(dir: &Path, manifest: &mut Manifest) -> std::io::Result<()> {
    use std::io::{BufRead, BufReader};
    let path = dir.join("samples.csv");
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)?;
    let mut reader = BufReader::with_capacity(1 << 16, &file);
    let (mut whole, mut rows, mut hash) = (0u64, 0u64, Fnv1a::default());
    let mut last_row = Vec::new();
    let mut line = Vec::with_capacity(512);
    loop {
        line.clear();
        let n = reader.read_until(b'\n', &mut line)?;
        if n == 0 || line.last() != Some(&b'\n') {
            break;
        }
        if whole > 0 {
            rows += 1;
        }
        whole += n as u64;
        hash.update(&line);
        std::mem::swap(&mut last_row, &mut line);
    }
    // The summary from the whole rows, streamed.
    let mut acc: Option<Accumulator> = None;
    {
        use std::io::{Read, Seek};
        let mut f = &file;
        f.seek(std::io::SeekFrom::Start(0))?;
        let mut csv = csv::Reader::from_reader(BufReader::new(f.take(whole)));
        for r in csv.deserialize::<RunRow>().flatten() {
            acc.get_or_insert_with(|| Accumulator::starting_at(r.t))
                .add_row(&r);
        }
    }
    drop(reader);
    file.set_len(whole)?;
    file.sync_all()?;
    manifest.samples = rows;
    if let Some(seq) = std::str::from_utf8(&last_row)
        .ok()
        .and_then(|l| l.split(',').next())
        .and_then(|s| s.parse().ok())
    {
        manifest.last_seq = seq;
    }
    manifest.checksum_fnv1a64 = Some(hash.hex());
    manifest.summary = acc.map(|a| a.summary());
    Ok(())
}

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
    /// `run.mcap`, while it is being written.
    mcap: Option<OpenMcap>,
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

/// Set aside room for the run's closing manifest (see [`MANIFEST_RESERVE_BYTES`]).
fn reserve_room(dir: &Path) -> std::io::Result<()> {
    let mut f = File::create(dir.join("manifest.reserve"))?;
    f.write_all(&[0u8; MANIFEST_RESERVE_BYTES])?;
    f.sync_all()
}

/// Give the reserved room back, just before the closing manifest is written.
fn release_room(dir: &Path) {
    let _ = std::fs::remove_file(dir.join("manifest.reserve"));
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
        written = m.cycle(row, registry);
    }
    let why = written.err()?.to_string();
    run.mcap = None;
    run.manifest.mcap_failure = Some(why.clone());
    Some(why)
}

/// How often the recorder thread reads the ring.
const POLL: Duration = Duration::from_millis(20);

/// Events kept while waiting for their cycle's sample.
const EVENTS_QUEUED: usize = 1024;

struct Writer {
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
}

impl Writer {
    fn open_run(&mut self, s: &Sample, lost: u64) -> Result<OpenRun, String> {
        let started = unix_ms();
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
            let file = HashingFile {
                file: Some(BufWriter::with_capacity(
                    1 << 16,
                    File::create(dir.join("samples.csv"))?,
                )),
                hash: Fnv1a::default(),
                abandoned: abandoned.clone(),
            };
            let mut csv = csv::WriterBuilder::new()
                .has_headers(false)
                .buffer_capacity(1 << 14)
                .from_writer(file);
            csv.write_record(COLUMNS)?;
            let manifest = Manifest {
                id: id.clone(),
                status: "recording".into(),
                started_unix_ms: started,
                ended_unix_ms: None,
                end_reason: None,
                failure: None,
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
                mcap: None,
            })
        })();
        made.map_err(|e| {
            // Nothing of it is worth keeping: no manifest, no rows.
            let _ = std::fs::remove_dir_all(&dir);
            io(e)
        })
    }

    fn write(&mut self, s: &Sample, lost: u64) {
        let recording = matches!(s.mode, Mode::Running | Mode::Stopping);
        if matches!(self.recording, Recording::Idle) {
            if s.mode != Mode::Running {
                return;
            }
            self.recording = match self.open_run(s, lost) {
                Ok(mut run) => {
                    if let Some(context) = &self.settings.mcap {
                        match OpenMcap::create(&run.dir, &run.manifest, context, s) {
                            Ok(m) => run.mcap = Some(m),
                            Err(e) => {
                                let why = e.to_string();
                                run.manifest.mcap_failure = Some(why.clone());
                                self.mcap_failed(&run.manifest.id, &why);
                            }
                        }
                    }
                    self.index.put(&run.manifest);
                    self.announce(serde_json::json!({"type": "event", "event": "run-started", "id": run.manifest.id, "seq": s.seq, "t": s.time_s}));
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
                let row = RunRow::from_sample(s);
                let cpu_before = telemetry::thread_cpu_ns();
                let failed = write_mcap(run, &mut self.events, &self.registry, &row);
                if run.mcap.is_some() {
                    RecorderHealth::count(&self.health.mcap_cycles, 1);
                    RecorderHealth::count(
                        &self.health.mcap_write_ns,
                        telemetry::thread_cpu_ns().saturating_sub(cpu_before),
                    );
                }
                if let Some(why) = failed {
                    let id = run.manifest.id.clone();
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
                    let reason = if s.fault == trident_runtime::FaultKind::None {
                        s.mode.name().to_string()
                    } else {
                        format!("{}: {}", s.mode.name(), s.fault.name())
                    };
                    self.close(&reason);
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

    /// An event of the loop, kept until its cycle's sample is written.
    fn queue_event(&mut self, e: &Event) {
        if self.events.len() == EVENTS_QUEUED {
            self.events.pop_front();
        }
        self.events.push_back(*e);
    }

    /// Events of cycles already written (or never part of a run) are let go.
    fn forget_events_up_to(&mut self, seq: u64) {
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
        run.manifest.failure = Some(why.clone());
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
        let id = run.manifest.id.clone();
        let message = format!("run {id} is no longer being recorded: {why}");
        tracing::error!(target: "trident::recorder", run = %id, error = %e, "{message}");
        self.health.raise(message.clone());
        self.announce(serde_json::json!({"type": "event", "event": "run-failed", "level": "error", "id": id, "reason": why}));
        self.announce(serde_json::json!({"type": "event", "event": "alarm", "level": "error", "message": message}));
    }

    fn sync_if_due(&mut self, force: bool) {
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
            let id = run.manifest.id.clone();
            self.mcap_failed(&id, &why);
        }
    }

    fn close(&mut self, reason: &str) {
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
        run.manifest.ended_unix_ms = Some(unix_ms());
        run.manifest.end_reason = Some(reason.to_string());
        match run.failure.clone() {
            None => {
                run.manifest.status = "complete".into();
                run.manifest.checksum_fnv1a64 = Some(run.csv.get_ref().hash.hex());
                run.manifest.summary = Some(run.acc.summary());
            }
            Some(why) => {
                run.abandoned.store(true, Ordering::Relaxed);
                run.manifest.status = "failed".into();
                run.manifest.failure = Some(why);
                // The file is the truth: its whole rows, their checksum and summary.
                if let Err(e) = close_from_disk(&run.dir, &mut run.manifest) {
                    RecorderHealth::count(&self.health.write_errors, 1);
                    tracing::error!(target: "trident::recorder", run = %run.manifest.id, error = %e, "cannot read the failed run back");
                }
                run.manifest.dropped_samples = run.seen.saturating_sub(run.manifest.samples);
                tracing::error!(target: "trident::recorder", run = %run.manifest.id, samples = run.manifest.samples, dropped = run.manifest.dropped_samples, "the run ended with part of it unrecorded");
            }
        }
        if let Some(m) = run.mcap.take()
            && let Err(e) = m.finish(&run.manifest)
        {
            let why = e.to_string();
            run.manifest.mcap_failure = Some(why.clone());
            let id = run.manifest.id.clone();
            self.mcap_failed(&id, &why);
        }
        release_room(&run.dir);
        let written = write_manifest(&run.dir, &run.manifest);
        if let Err(e) = &written {
            RecorderHealth::count(&self.health.write_errors, 1);
            tracing::error!(target: "trident::recorder", run = %run.manifest.id, error = %e, "cannot write the closing manifest; retrying");
            self.pending.push((run.dir.clone(), run.manifest.clone()));
        }
        self.index.put_closed(&run.manifest, written.is_ok());
        if run.manifest.status == "complete" {
            self.health.clear();
        }
        self.announce(serde_json::json!({
            "type": "event",
            "event": "run-ended",
            "id": run.manifest.id,
            "status": run.manifest.status,
            "reason": reason,
            "samples": run.manifest.samples,
            "dropped_samples": run.manifest.dropped_samples,
            "summary": run.manifest.summary,
        }));
        self.prune();
    }

    fn retry_pending(&mut self) {
        let index = &self.index;
        self.pending.retain(|(dir, manifest)| {
            let failed = write_manifest(dir, manifest).is_err();
            if !failed {
                index.put_closed(manifest, true);
            }
            failed
        });
    }

    /// Keep at most `max_runs` closed runs: delete the oldest.
    fn prune(&mut self) {
        let keep = self.settings.max_runs;
        if keep == 0 {
            return;
        }
        let runs = self.index.list();
        for old in runs.iter().filter(|m| m.status != "recording").skip(keep) {
            if std::fs::remove_dir_all(self.index.dir().join(&old.id)).is_ok() {
                self.index.remove(&old.id);
                RecorderHealth::count(&self.health.runs_pruned, 1);
            }
        }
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
    health: Arc<RecorderHealth>,
}

impl Recorder {
    /// Start recording from `reader` (and the loop's events from `events`, for the MCAP
    /// files) into `index`'s directory, keeping `index` up to date.
    pub fn spawn(
        mut reader: RingReader<Sample>,
        mut events: Option<RingReader<Event>>,
        settings: RecorderSettings,
        registry: Arc<Registry>,
        index: Arc<RunIndex>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(index.dir())?;
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let health = Arc::new(RecorderHealth::default());
        let shared = health.clone();
        let thread = std::thread::Builder::new()
            .name("trident-recorder".into())
            .spawn(move || {
                let mut writer = Writer {
                    settings,
                    registry,
                    index,
                    health,
                    recording: Recording::Idle,
                    pending: Vec::new(),
                    counter: 0,
                    events: VecDeque::with_capacity(EVENTS_QUEUED),
                };
                let mut s = Sample::default();
                let mut e = Event::default();
                loop {
                    // Read the stop flag before draining: everything published before it was
                    // set is written. Events first: an event comes before its cycle's sample.
                    let last_round = stopping.load(Ordering::Acquire);
                    if let Some(events) = &mut events {
                        while events.next(&mut e) == ReadOutcome::Record {
                            writer.queue_event(&e);
                        }
                    }
                    while reader.next(&mut s) == ReadOutcome::Record {
                        writer.write(&s, reader.lost());
                        writer.forget_events_up_to(s.seq);
                    }
                    writer.sync_if_due(last_round);
                    if last_round {
                        writer.close("shutdown");
                        writer.retry_pending();
                        return;
                    }
                    std::thread::sleep(POLL);
                }
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
            health: shared,
        })
    }

    /// The recorder's counters and alarm.
    pub fn health(&self) -> Arc<RecorderHealth> {
        self.health.clone()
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

/// What the index keeps of a run: what a listing shows (a few hundred bytes; the manifest
/// itself is read from its file when asked for).
#[derive(Debug, Clone, PartialEq)]
pub struct RunEntry {
    /// The run's id.
    pub id: String,
    /// See [`Manifest::status`].
    pub status: String,
    /// Start [ms since the Unix epoch].
    pub started_unix_ms: u64,
    /// End, once closed.
    pub ended_unix_ms: Option<u64>,
    /// Why it ended.
    pub end_reason: Option<String>,
    /// Why it is not whole, if it is not.
    pub failure: Option<String>,
    /// Samples written.
    pub samples: u64,
    /// Samples lost.
    pub dropped_samples: u64,
    /// Metrics, once closed.
    pub summary: Option<RunSummary>,
    /// The laws that ran, in gains-version order.
    pub controllers: Vec<&'static str>,
    /// The trajectory kinds that ran, in version order.
    pub trajectories: Vec<&'static str>,
}

impl From<&Manifest> for RunEntry {
    fn from(m: &Manifest) -> Self {
        Self {
            id: m.id.clone(),
            status: m.status.clone(),
            started_unix_ms: m.started_unix_ms,
            ended_unix_ms: m.ended_unix_ms,
            end_reason: m.end_reason.clone(),
            failure: m.failure.clone(),
            samples: m.samples,
            dropped_samples: m.dropped_samples,
            summary: m.summary.clone(),
            controllers: m.gains.values().map(|g| g.kind().name()).collect(),
            trajectories: m.trajectories.values().map(TrajectoryBody::name).collect(),
        }
    }
}

/// The recorded runs, read once at start-up and then kept up to date by the recorder, so
/// listing runs reads no file. It holds a [`RunEntry`] per run, and whole manifests only where
/// the file is not current (the run being recorded, a closing manifest the disk refused).
#[derive(Debug)]
pub struct RunIndex {
    dir: PathBuf,
    runs: Mutex<BTreeMap<String, RunEntry>>,
    not_on_disk: Mutex<BTreeMap<String, Manifest>>,
}

/// Whether `id` can name a run folder (no separators, no dots: never a path elsewhere).
pub fn valid_run_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
}

impl RunIndex {
    /// Read every run's manifest in `dir`; a run that never closed (a crash) is closed as
    /// `interrupted` with the whole rows that survived.
    pub fn load(dir: &Path) -> Self {
        let runs = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| read_manifest(dir, &e.file_name().to_string_lossy()))
            .map(|m| (m.id.clone(), RunEntry::from(&m)))
            .collect();
        Self {
            dir: dir.to_path_buf(),
            runs: Mutex::new(runs),
            not_on_disk: Mutex::new(BTreeMap::new()),
        }
    }

    /// The runs directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Every run, newest first.
    pub fn list(&self) -> Vec<RunEntry> {
        let mut runs: Vec<RunEntry> = self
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

    /// The id of the run being recorded now, if any.
    pub fn recording(&self) -> Option<String> {
        let runs = self.runs.lock().ok()?;
        runs.values()
            .filter(|r| r.status == "recording")
            .max_by_key(|r| r.started_unix_ms)
            .map(|r| r.id.clone())
    }

    /// One run's manifest: the current one where its file is not (a run being recorded),
    /// else its file.
    pub fn get(&self, id: &str) -> Option<Manifest> {
        if !valid_run_id(id) || !self.runs.lock().ok()?.contains_key(id) {
            return None;
        }
        if let Some(m) = self.not_on_disk.lock().ok()?.get(id) {
            return Some(m.clone());
        }
        std::fs::read(self.dir.join(id).join("manifest.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Manifest>(&b).ok())
    }

    /// The path of a known run's `samples.csv`.
    pub fn samples_path(&self, id: &str) -> Option<PathBuf> {
        (valid_run_id(id) && self.runs.lock().ok()?.contains_key(id))
            .then(|| self.dir.join(id).join("samples.csv"))
    }

    /// Where a known run's `run.mcap` is (it may not exist: recorded without MCAP).
    pub fn mcap_path(&self, id: &str) -> Option<PathBuf> {
        self.samples_path(id).map(|p| p.with_file_name("run.mcap"))
    }

    fn remove(&self, id: &str) {
        if let Ok(mut runs) = self.runs.lock() {
            runs.remove(id);
        }
        if let Ok(mut m) = self.not_on_disk.lock() {
            m.remove(id);
        }
    }

    /// A run being recorded (its file holds the manifest as it started).
    fn put(&self, manifest: &Manifest) {
        self.put_closed(manifest, false);
    }

    /// A run's manifest, `on_disk` when its file now says the same.
    fn put_closed(&self, manifest: &Manifest, on_disk: bool) {
        if let Ok(mut runs) = self.runs.lock() {
            runs.insert(manifest.id.clone(), RunEntry::from(manifest));
        }
        if let Ok(mut m) = self.not_on_disk.lock() {
            if on_disk {
                m.remove(&manifest.id);
            } else {
                m.insert(manifest.id.clone(), manifest.clone());
            }
        }
    }
}

/// A run's manifest from disk. A run left `recording` (the server stopped without closing
/// it) is closed now as `interrupted`: its CSV cut to the last whole row, the manifest
/// rewritten with what survived.
fn read_manifest(runs_dir: &Path, id: &str) -> Option<Manifest> {
    if !valid_run_id(id) {
        return None;
    }
    let dir = runs_dir.join(id);
    let mut manifest: Manifest =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).ok()?).ok()?;
    if manifest.status == "recording" {
        manifest.status = "interrupted".into();
        manifest.failure = Some("the server stopped without closing the run".into());
        if close_from_disk(&dir, &mut manifest).is_err() {
            manifest.samples = 0;
        }
        release_room(&dir);
        if let Err(e) = write_manifest(&dir, &manifest) {
            tracing::error!(target: "trident::recorder", run = %id, error = %e, "cannot close the interrupted run's manifest");
        }
    }
    Some(manifest)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 14, defect 10: a thousand loads leave the registry at its bound, holding the
    /// newest versions.
    #[test]
    fn regression_the_registry_does_not_grow_without_bound() {
        let registry = Registry::default();
        for version in 1..=1000 {
            registry.remember_gains(version, ControllerGains::NCT_PAPER_1);
        }
        let gains = registry.gains.lock().unwrap();
        assert_eq!(gains.len(), REMEMBERED_VERSIONS);
        assert_eq!(gains.keys().next_back(), Some(&1000));
        assert_eq!(
            gains.keys().next(),
            Some(&(1000 - REMEMBERED_VERSIONS as u64 + 1))
        );
    }
}
