//! The index of recorded runs: read once at start-up (closing runs a crash interrupted), then
//! kept up to date by the recorder, so listing runs reads no file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use super::disk::{close_from_disk, release_room};
use super::manifest::{EndKind, Manifest, RunHeader, RunSummary, write_manifest};
use super::mcap_recover::recover;
use super::mcap_writer::manifest_metadata;
use super::retention::{Retention, RunSize, folder_bytes, runs_to_delete};
use crate::requests::TrajectoryBody;

/// What the index keeps of a run: what a listing shows (a few hundred bytes; the manifest
/// itself is read from its file when asked for).
#[derive(Debug, Clone, PartialEq)]
pub struct RunEntry {
    /// The run's id, status, start and end, and why it is not whole if it is not.
    pub header: RunHeader,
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
    /// The size of its folder's files, as of its closing (0 while it records) [bytes].
    pub bytes: u64,
    /// The run a what-if re-simulated to make this one.
    pub derived_from: Option<String>,
}

impl From<&Manifest> for RunEntry {
    fn from(m: &Manifest) -> Self {
        Self {
            header: m.header.clone(),
            samples: m.samples,
            dropped_samples: m.dropped_samples,
            summary: m.summary.clone(),
            controllers: m.gains.values().map(|g| g.kind().name()).collect(),
            trajectories: m.trajectories.values().map(TrajectoryBody::name).collect(),
            bytes: 0,
            derived_from: m.derived_from.clone(),
        }
    }
}

/// The recorded runs, read once at start-up and then kept up to date by the recorder, so
/// listing runs reads no file. It holds a [`RunEntry`] per run, and whole manifests only where
/// the file is not current (the run being recorded, a closing manifest the disk refused).
#[derive(Debug)]
pub struct RunIndex {
    dir: PathBuf,
    retention: Retention,
    runs: Mutex<BTreeMap<String, RunEntry>>,
    not_on_disk: Mutex<BTreeMap<String, Manifest>>,
}

/// Whether `id` can name a run folder (no separators, no dots: never a path elsewhere).
pub fn valid_run_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
}

impl RunIndex {
    /// Read every run's manifest in `dir`; a run that never closed (a crash) is closed as
    /// `interrupted` with the whole rows that survived. Then the oldest runs beyond
    /// `retention` are deleted.
    pub fn load(dir: &Path, retention: Retention) -> Self {
        let runs = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| read_manifest(dir, &e.file_name().to_string_lossy()))
            .map(|m| {
                let mut entry = RunEntry::from(&m);
                entry.bytes = folder_bytes(&dir.join(&m.header.id));
                (m.header.id.clone(), entry)
            })
            .collect();
        let index = Self {
            dir: dir.to_path_buf(),
            retention,
            runs: Mutex::new(runs),
            not_on_disk: Mutex::new(BTreeMap::new()),
        };
        let pruned = index.prune();
        if pruned > 0 {
            tracing::info!(target: "trident::recorder", pruned, ?retention, "old runs deleted at start-up to keep the retention");
        }
        index
    }

    /// The limits the runs directory is kept within.
    pub fn retention(&self) -> Retention {
        self.retention
    }

    /// The size of every run's files, the one being recorded included [bytes].
    pub fn total_bytes(&self) -> u64 {
        let recording = self.recording();
        self.runs.lock().map_or(0, |runs| {
            runs.values()
                .map(|r| match &recording {
                    Some(id) if *id == r.header.id => folder_bytes(&self.dir.join(id)),
                    _ => r.bytes,
                })
                .sum()
        })
    }

    /// Delete the oldest closed runs beyond the retention (never the run being recorded,
    /// never the newest closed one); how many were deleted.
    pub(super) fn prune(&self) -> u64 {
        let mut runs = self.list();
        if let Some(id) = self.recording() {
            for r in runs.iter_mut().filter(|r| r.header.id == id) {
                r.bytes = folder_bytes(&self.dir.join(&id));
            }
        }
        let sizes: Vec<RunSize> = runs
            .iter()
            .map(|r| RunSize {
                id: &r.header.id,
                recording: r.header.status == "recording",
                bytes: r.bytes,
            })
            .collect();
        let mut deleted = 0;
        for id in runs_to_delete(&sizes, self.retention) {
            if std::fs::remove_dir_all(self.dir.join(&id)).is_ok() {
                self.remove(&id);
                deleted += 1;
            }
        }
        deleted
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
            b.header
                .started_unix_ms
                .cmp(&a.header.started_unix_ms)
                .then(b.header.id.cmp(&a.header.id))
        });
        runs
    }

    /// The id of the run being recorded now, if any.
    pub fn recording(&self) -> Option<String> {
        let runs = self.runs.lock().ok()?;
        runs.values()
            .filter(|r| r.header.status == "recording")
            .max_by_key(|r| r.header.started_unix_ms)
            .map(|r| r.header.id.clone())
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

    /// Forget run `id` (its folder was deleted).
    pub(super) fn remove(&self, id: &str) {
        if let Ok(mut runs) = self.runs.lock() {
            runs.remove(id);
        }
        if let Ok(mut m) = self.not_on_disk.lock() {
            m.remove(id);
        }
    }

    /// A run being recorded (its file holds the manifest as it started).
    pub(super) fn put(&self, manifest: &Manifest) {
        self.put_closed(manifest, false);
    }

    /// A run's manifest, `on_disk` when its file now says the same.
    pub(super) fn put_closed(&self, manifest: &Manifest, on_disk: bool) {
        if let Ok(mut runs) = self.runs.lock() {
            let mut entry = RunEntry::from(manifest);
            if manifest.header.status != "recording" {
                entry.bytes = folder_bytes(&self.dir.join(&manifest.header.id));
            }
            runs.insert(manifest.header.id.clone(), entry);
        }
        if let Ok(mut m) = self.not_on_disk.lock() {
            if on_disk {
                m.remove(&manifest.header.id);
            } else {
                m.insert(manifest.header.id.clone(), manifest.clone());
            }
        }
    }
}

/// A torn `run.mcap` of an interrupted run rewritten complete, the manifest saying what was
/// done (or, when it cannot be, why in `mcap_failure`).
fn recover_mcap(dir: &Path, manifest: &mut Manifest) {
    let path = dir.join("run.mcap");
    if !path.exists() {
        return;
    }
    match recover(&path, manifest_metadata(manifest)) {
        Ok(None) => {}
        Ok(Some(done)) => {
            manifest.mcap_recovered = Some(format!(
                "cut short by the stop; rewritten complete at start-up with its {} whole messages and a summary ({} bytes of a torn record dropped)",
                done.messages, done.dropped_bytes
            ));
        }
        Err(e) => {
            tracing::error!(target: "trident::recorder", run = %manifest.header.id, error = %e, "cannot recover the interrupted run's MCAP file");
            manifest.mcap_failure = Some(format!("cut short by the stop and not recoverable: {e}"));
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
    if manifest.header.end_kind == EndKind::Unknown {
        // A manifest from before `end_kind`: what its status and reason say.
        manifest.header.end_kind = EndKind::implied_by(
            &manifest.header.status,
            manifest.header.end_reason.as_deref(),
        );
    }
    if manifest.header.status == "recording" {
        manifest.header.status = "interrupted".into();
        manifest.header.failure = Some("the server stopped without closing the run".into());
        manifest.header.end_kind = EndKind::Interrupted;
        manifest.header.end_reason = Some("interrupted: the server stopped mid-run".into());
        if close_from_disk(&dir, &mut manifest).is_err() {
            manifest.samples = 0;
        }
        release_room(&dir);
        recover_mcap(&dir, &mut manifest);
        if let Err(e) = write_manifest(&dir, &manifest) {
            tracing::error!(target: "trident::recorder", run = %id, error = %e, "cannot close the interrupted run's manifest");
        }
    }
    Some(manifest)
}
