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

use crate::runtime::{Mode, ReadOutcome, RingReader, Sample};

/// The CSV header of `samples.csv` (and of the API's CSV export).
pub const CSV_HEADER: &str = "seq,t,mode,xd,yd,x,y,ex,ey,tau1,tau2,tau3,V,gains_version,trajectory_version,vxd,vyd,axd,ayd,vx,vy,qa1,qa2,qa3,fault,flags,period_error_us";

/// One CSV row for `s` (no newline).
pub fn csv_row(s: &Sample, out: &mut String) {
    use std::fmt::Write as _;
    let _ = write!(
        out,
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        s.seq,
        s.time_s,
        s.mode.name(),
        s.reference_m.x,
        s.reference_m.y,
        s.position_m.x,
        s.position_m.y,
        s.error_m.x,
        s.error_m.y,
        s.torque_nm[0],
        s.torque_nm[1],
        s.torque_nm[2],
        s.lyapunov,
        s.gains_version,
        s.trajectory_version,
        s.reference_velocity_m_s.x,
        s.reference_velocity_m_s.y,
        s.reference_acceleration_m_s2.x,
        s.reference_acceleration_m_s2.y,
        s.velocity_m_s.x,
        s.velocity_m_s.y,
        s.joint_angles_rad[0],
        s.joint_angles_rad[1],
        s.joint_angles_rad[2],
        s.fault.name(),
        s.flags,
        s.period_error_s * 1e6,
    );
}

/// What the API remembers about versions, so a manifest can say which gains and which
/// trajectory produced which cycles.
#[derive(Debug, Default)]
pub struct Registry {
    /// Gains by gains version.
    pub gains: Mutex<BTreeMap<u64, ControllerGains>>,
    /// Trajectory requests (as JSON) by trajectory version.
    pub trajectories: Mutex<BTreeMap<u64, serde_json::Value>>,
}

impl Registry {
    /// `n + 1` points along trajectory `version`'s desired path (its approach included), if that
    /// version is known and still builds.
    pub fn path_points(&self, version: u64, n: usize) -> Option<Vec<[f64; 2]>> {
        let body = self.trajectories.lock().ok()?.get(&version).cloned()?;
        path_points_of(&body, n)
    }
}

/// `n + 1` points along the path of a trajectory request (as the API took it).
pub fn path_points_of(body: &serde_json::Value, n: usize) -> Option<Vec<[f64; 2]>> {
    let trajectory = serde_json::from_value::<crate::api::requests::TrajectoryBody>(body.clone())
        .ok()?
        .to_trajectory()
        .ok()?;
    let d = trajectory.duration_s();
    let n = n.max(1);
    Some(
        (0..=n)
            .map(|k| {
                let p = trajectory.sample(d * k as f64 / n as f64).position_m;
                [p.x, p.y]
            })
            .collect(),
    )
}

/// Summary metrics of a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// The server configuration in effect.
    pub configuration: serde_json::Value,
    /// Gains versions that ran, with their gains.
    pub gains: BTreeMap<u64, ControllerGains>,
    /// Trajectory versions that ran, with their requests.
    pub trajectories: BTreeMap<u64, serde_json::Value>,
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
    /// The runs directory.
    pub runs_dir: PathBuf,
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

struct OpenRun {
    dir: PathBuf,
    manifest: Manifest,
    csv: BufWriter<File>,
    hash: Fnv1a,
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
    open: Option<OpenRun>,
    line: String,
    counter: u64,
}

impl Writer {
    fn open_run(&mut self, s: &Sample, lost: u64) -> std::io::Result<()> {
        let started = unix_ms();
        self.counter += 1;
        let id = format!("run-{started}-{:03}", self.counter % 1000);
        let dir = self.settings.runs_dir.join(&id);
        std::fs::create_dir_all(&dir)?;
        let mut csv = BufWriter::with_capacity(1 << 16, File::create(dir.join("samples.csv"))?);
        let mut hash = Fnv1a::default();
        let header = format!("{CSV_HEADER}\n");
        csv.write_all(header.as_bytes())?;
        hash.update(header.as_bytes());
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
        self.announce(serde_json::json!({"type": "event", "event": "run-started", "id": manifest.id, "seq": s.seq, "t": s.time_s}));
        self.open = Some(OpenRun {
            dir,
            manifest,
            csv,
            hash,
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
        self.line.clear();
        csv_row(s, &mut self.line);
        self.line.push('\n');
        run.csv.write_all(self.line.as_bytes())?;
        run.hash.update(self.line.as_bytes());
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
            && let Some(body) = t.get(&s.trajectory_version)
        {
            run.manifest
                .trajectories
                .entry(s.trajectory_version)
                .or_insert_with(|| body.clone());
        }
        if !recording {
            let reason = if s.fault == crate::runtime::FaultKind::None {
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
            run.csv.get_ref().sync_data()?;
            run.last_sync = Instant::now();
        }
        Ok(())
    }

    fn close(&mut self, reason: &str) -> std::io::Result<()> {
        if let Some(mut run) = self.open.take() {
            run.csv.flush()?;
            run.csv.get_ref().sync_all()?;
            run.manifest.status = "complete".into();
            run.manifest.ended_unix_ms = Some(unix_ms());
            run.manifest.end_reason = Some(reason.to_string());
            run.manifest.checksum_fnv1a64 = Some(run.hash.hex());
            run.manifest.summary = Some(run.acc.summary());
            write_manifest(&run.dir, &run.manifest)?;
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
    /// Start recording from `reader`.
    pub fn spawn(
        mut reader: RingReader<Sample>,
        settings: RecorderSettings,
        registry: Arc<Registry>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(&settings.runs_dir)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let thread = std::thread::Builder::new()
            .name("trident-recorder".into())
            .spawn(move || {
                let mut writer = Writer {
                    settings,
                    registry,
                    open: None,
                    line: String::with_capacity(512),
                    counter: 0,
                };
                let mut s = Sample::default();
                loop {
                    // Read the stop flag before draining: everything published before it was
                    // set is written.
                    let last_round = stopping.load(Ordering::Acquire);
                    while reader.next(&mut s) == ReadOutcome::Record {
                        if let Err(e) = writer.write(&s, reader.lost()) {
                            eprintln!("trident: recorder: {e}");
                        }
                    }
                    if let Err(e) = writer.sync_if_due(last_round) {
                        eprintln!("trident: recorder: {e}");
                    }
                    if last_round {
                        if let Err(e) = writer.close("shutdown") {
                            eprintln!("trident: recorder: {e}");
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

/// A run as listed: its manifest, with the sample count recovered from the CSV for a run that
/// never closed (a crash).
pub fn read_run(runs_dir: &Path, id: &str) -> Option<Manifest> {
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
        return None;
    }
    let dir = runs_dir.join(id);
    let mut manifest: Manifest =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).ok()?).ok()?;
    if manifest.status != "complete"
        && let Ok(text) = std::fs::read_to_string(dir.join("samples.csv"))
    {
        // Whole lines only: the last one may have been cut by the crash.
        let complete_lines = text.matches('\n').count() as u64;
        manifest.samples = complete_lines.saturating_sub(1);
    }
    Some(manifest)
}

/// Every run, newest first.
pub fn list_runs(runs_dir: &Path) -> Vec<Manifest> {
    let mut runs: Vec<Manifest> = std::fs::read_dir(runs_dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| read_run(runs_dir, &e.file_name().to_string_lossy()))
        .collect();
    runs.sort_by(|a, b| {
        b.started_unix_ms
            .cmp(&a.started_unix_ms)
            .then(b.id.cmp(&a.id))
    });
    runs
}

/// The complete lines of a run's `samples.csv`.
pub fn read_samples_csv(runs_dir: &Path, id: &str) -> Option<String> {
    read_run(runs_dir, id)?;
    let text = std::fs::read_to_string(runs_dir.join(id).join("samples.csv")).ok()?;
    let end = text.rfind('\n').map_or(0, |i| i + 1);
    Some(text[..end].to_string())
}
