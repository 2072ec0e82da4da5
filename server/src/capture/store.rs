//! Captures on disk, so that they survive a restart: `<runs_dir>/captures/<id>/` holds
//! `capture.json` (the [`CaptureView`]), `samples.csv` (every column of the run CSV, one row
//! per cycle of the window) and `capture.mcap` (the live view's channels, as a run's).
//! [`capture_mcap`] and [`window_csv`] make the download formats from a window in memory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use trident_control::RobotDescription;

use super::scope::{CaptureView, Window};
use crate::run_row::RunRow;
use crate::telemetry::Level;
use crate::telemetry::mcap_run::{McapError, McapFile};
use crate::telemetry::scene::SceneBuilder;

/// The folder of every capture.
#[derive(Debug, Clone)]
pub struct CaptureStore {
    dir: PathBuf,
}

const VIEW_FILE: &str = "capture.json";
const CSV_FILE: &str = "samples.csv";
const MCAP_FILE: &str = "capture.mcap";

/// What the download formats need of the robot.
#[derive(Debug, Clone)]
pub struct CaptureContext {
    /// The robot.
    pub robot: RobotDescription,
    /// The workspace outline [m].
    pub outline_m: Vec<[f64; 2]>,
}

impl CaptureStore {
    /// Captures under `runs_dir/captures`.
    pub fn new(runs_dir: &Path) -> Self {
        Self {
            dir: runs_dir.join("captures"),
        }
    }

    /// Its folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn folder(&self, id: &str) -> Option<PathBuf> {
        // Ids are the scope's own (`c12`, `f3`); anything else never names a folder.
        let valid = id.len() > 1
            && matches!(id.as_bytes()[0], b'c' | b'f')
            && id[1..].bytes().all(|b| b.is_ascii_digit());
        valid.then(|| self.dir.join(id))
    }

    /// Every capture found, oldest first; a folder that cannot be read is skipped (and said).
    pub fn load(&self) -> Vec<CaptureView> {
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return Vec::new();
        };
        let mut views = Vec::new();
        for entry in entries.flatten() {
            let path = entry.path().join(VIEW_FILE);
            match std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<CaptureView>(&b).map_err(|e| e.to_string()))
            {
                Ok(view) => views.push(view),
                Err(e) => {
                    tracing::warn!(target: "trident::capture", "{}: {e}; skipped", path.display())
                }
            }
        }
        views.sort_by_key(|v| v.created_unix_ms);
        views
    }

    /// Write the window of `view` (the view last, atomically: a folder without it is torn).
    pub fn write(
        &self,
        view: &CaptureView,
        window: &Window,
        context: &CaptureContext,
    ) -> Result<(), String> {
        let folder = self
            .folder(&view.id)
            .ok_or_else(|| format!("bad capture id {}", view.id))?;
        std::fs::create_dir_all(&folder).map_err(|e| format!("{}: {e}", folder.display()))?;
        let mut csv = RunRow::header_line();
        for row in &window.rows {
            row.append_to(&mut csv).map_err(|e| e.to_string())?;
        }
        std::fs::write(folder.join(CSV_FILE), csv).map_err(|e| e.to_string())?;
        let mcap = capture_mcap(view, window, context).map_err(|e| e.to_string())?;
        std::fs::write(folder.join(MCAP_FILE), mcap).map_err(|e| e.to_string())?;
        let mut stored = view.clone();
        stored.stored = true;
        let json = serde_json::to_vec_pretty(&stored).map_err(|e| e.to_string())?;
        let temp = folder.join(format!("{VIEW_FILE}.tmp"));
        std::fs::write(&temp, json).map_err(|e| e.to_string())?;
        std::fs::rename(&temp, folder.join(VIEW_FILE)).map_err(|e| e.to_string())
    }

    /// The stored window of `id`.
    pub fn read_window(&self, id: &str, trigger_row: usize) -> Result<Window, String> {
        let folder = self.folder(id).ok_or_else(|| format!("no capture {id}"))?;
        let rows =
            crate::run_row::read_rows_file(&folder.join(CSV_FILE)).map_err(|e| e.to_string())?;
        Ok(Window { rows, trigger_row })
    }

    /// The stored MCAP file of `id`.
    pub fn read_mcap(&self, id: &str) -> Result<Vec<u8>, String> {
        let folder = self.folder(id).ok_or_else(|| format!("no capture {id}"))?;
        std::fs::read(folder.join(MCAP_FILE)).map_err(|e| e.to_string())
    }

    /// Delete the folder of `id` (nothing when there is none).
    pub fn delete(&self, id: &str) {
        if let Some(folder) = self.folder(id)
            && folder.exists()
            && let Err(e) = std::fs::remove_dir_all(&folder)
        {
            tracing::warn!(target: "trident::capture", "{}: {e}", folder.display());
        }
    }

    /// The ids of every folder on disk.
    pub fn ids(&self) -> Vec<String> {
        std::fs::read_dir(&self.dir)
            .map(|entries| {
                entries
                    .flatten()
                    .filter_map(|e| e.file_name().to_str().map(str::to_owned))
                    .filter(|name| self.folder(name).is_some())
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// The CSV download: `seq,t,<signals>`.
pub fn window_csv(view: &CaptureView, window: &Window) -> String {
    let mut out = String::with_capacity(32 * (window.rows.len() + 1) * (view.signals.len() + 2));
    out.push_str("seq,t");
    for s in &view.signals {
        out.push(',');
        out.push_str(s.name());
    }
    out.push('\n');
    for row in &window.rows {
        use std::fmt::Write;
        let _ = write!(out, "{},{}", row.seq, row.t);
        for s in &view.signals {
            let _ = write!(out, ",{}", s.of(row));
        }
        out.push('\n');
    }
    out
}

/// The MCAP download: the live view's channels (`/trident/state` with every column,
/// `/trident/scene`, `/trident/events` with the trigger, `/trident/robot`), the capture as
/// metadata, on the loop's clock anchored at the trigger's wall time.
pub fn capture_mcap(
    view: &CaptureView,
    window: &Window,
    context: &CaptureContext,
) -> Result<Vec<u8>, McapError> {
    let mechanism = context.robot.mechanism();
    let mut file = McapFile::new(std::io::Cursor::new(Vec::new()), mechanism, 1 << 20)?;
    let trigger_t = view.trigger_t_s.unwrap_or(0.0);
    let anchor_ns = (view.triggered_unix_ms.unwrap_or(0) as f64 * 1e6 - trigger_t * 1e9).max(0.0);
    let at = |t_s: f64| (anchor_ns + t_s * 1e9).max(0.0) as u64;
    file.metadata(
        "capture",
        BTreeMap::from([
            ("id".into(), view.id.clone()),
            ("source".into(), format!("{:?}", view.source).to_lowercase()),
            ("trigger".into(), view.trigger_text.clone()),
            (
                "trigger_seq".into(),
                view.trigger_seq.map(|s| s.to_string()).unwrap_or_default(),
            ),
            ("trigger_row".into(), window.trigger_row.to_string()),
            ("period_s".into(), view.period_s.to_string()),
            ("software_version".into(), env!("CARGO_PKG_VERSION").into()),
        ]),
    )?;
    let mut ch = file.channels("")?;
    let first_t = window.rows.first().map_or(trigger_t, |r| r.t);
    let robot = crate::telemetry::robot_message(&context.robot, view.period_s, &context.outline_m);
    file.robot(&mut ch, &robot, at(first_t))?;
    file.layout(&mut ch, &context.outline_m, at(first_t))?;
    let path: Vec<[f64; 2]> = window.rows.iter().map(|r| [r.xd, r.yd]).collect();
    file.scene(
        &mut ch,
        &SceneBuilder::path(&path, at(first_t)),
        at(first_t),
    )?;
    for (k, row) in window.rows.iter().enumerate() {
        if k == window.trigger_row {
            let text = format!(
                "capture {}: {} at cycle {}",
                view.id, view.trigger_text, row.seq
            );
            file.event(&mut ch, Level::Warn, &text, at(row.t))?;
        }
        file.cycle(&mut ch, row, at(row.t))?;
    }
    Ok(file.finish()?.into_inner())
}
