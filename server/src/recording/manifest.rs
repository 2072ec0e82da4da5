//! What a run's `manifest.json` records: its header (also what a listing shows), the software
//! and configuration, the gains and trajectories that ran, the sample counts, the checksum of
//! `samples.csv` and the summary metrics; and the one way a manifest reaches the disk.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};
use trident_control::ControllerGains;
use utoipa::ToSchema;

use crate::requests::TrajectoryBody;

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

/// How a run ended, in one word a program can rely on (`end_kind`); `end_reason` says it in
/// words.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum EndKind {
    /// Still being recorded.
    Running,
    /// The trajectory ran to its end.
    Completed,
    /// Stopped under control before its end (an operator's stop, a cancelled job, the
    /// server's shutdown); `end_by` names who when known.
    Stopped,
    /// Torque taken off mid-run by a disable.
    Disabled,
    /// An e-stop.
    Estop,
    /// A fault latched; `end_fault` names its kind.
    Fault,
    /// The recorder closed it as the server stopped (the robot had not stopped yet).
    Shutdown,
    /// The server stopped without closing it (closed at the next start-up).
    Interrupted,
    /// Not known: a manifest from before `end_kind` whose `end_reason` does not say.
    #[default]
    Unknown,
}

impl EndKind {
    /// Its name in the API and the manifests.
    pub fn name(self) -> &'static str {
        match self {
            EndKind::Running => "running",
            EndKind::Completed => "completed",
            EndKind::Stopped => "stopped",
            EndKind::Disabled => "disabled",
            EndKind::Estop => "estop",
            EndKind::Fault => "fault",
            EndKind::Shutdown => "shutdown",
            EndKind::Interrupted => "interrupted",
            EndKind::Unknown => "unknown",
        }
    }

    /// The kind an older manifest's header implies (its status and its `end_reason`, which
    /// named the mode the run ended in).
    pub fn implied_by(status: &str, end_reason: Option<&str>) -> Self {
        match (status, end_reason) {
            ("recording", _) => EndKind::Running,
            ("interrupted", _) => EndKind::Interrupted,
            (_, Some("disabled")) => EndKind::Disabled,
            (_, Some("estop")) => EndKind::Estop,
            (_, Some("shutdown")) => EndKind::Shutdown,
            (_, Some(r)) if r.starts_with("fault") => EndKind::Fault,
            _ => EndKind::Unknown,
        }
    }
}

/// What says which run it is and how it went: the first fields of its manifest, of its
/// [`super::RunEntry`] in the index, and of its item in the API's run list (embedded in each
/// with `#[serde(flatten)]`, so each one's JSON has these fields at its top level).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunHeader {
    /// The run's id (its folder name).
    pub id: String,
    /// `recording` while it runs; `complete` once closed whole; `failed` when it could not be
    /// written to the end (see `failure`); `interrupted` when the server stopped without
    /// closing it (closed at the next start-up with what survived).
    pub status: String,
    /// Wall-clock start [ms since the Unix epoch].
    pub started_unix_ms: u64,
    /// Wall-clock end, once closed.
    pub ended_unix_ms: Option<u64>,
    /// How it ended: `running` while it records, then `completed`, `stopped`, `disabled`,
    /// `estop`, `fault`, `shutdown` or `interrupted` (`unknown` for an old manifest that does
    /// not say).
    #[serde(default)]
    pub end_kind: EndKind,
    /// How it ended, in words ("completed", "stopped by Ada", "disabled mid-run", "e-stop by
    /// Ada", "fault: following-error (following error 4.8 mm > 3 mm limit for 20 ms, on NCT
    /// gains v3)"); null while it records.
    pub end_reason: Option<String>,
    /// Who ended it, when known (the stop's, disable's or e-stop's caller: a lease holder's
    /// name, or a role and address).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_by: Option<String>,
    /// The fault's kind (`following-error`, `joint-speed`, …) when it ended in a fault.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_fault: Option<String>,
    /// Why it is not whole (`failed`: e.g. "disk full"; `interrupted`: the server stopped
    /// without closing it); the rows before it are intact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}

impl RunHeader {
    /// A run `id` starting now (`started_unix_ms`), being recorded.
    pub fn recording(id: String, started_unix_ms: u64) -> Self {
        Self {
            id,
            status: "recording".into(),
            started_unix_ms,
            ended_unix_ms: None,
            end_kind: EndKind::Running,
            end_reason: None,
            end_by: None,
            end_fault: None,
            failure: None,
        }
    }
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Manifest {
    /// The run's id, status, start and end, and why it is not whole if it is not.
    #[serde(flatten)]
    pub header: RunHeader,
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
    /// What start-up recovery did to a `run.mcap` a crash cut short (rewritten complete with
    /// its whole records and a summary), if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcap_recovered: Option<String>,
    /// The run a what-if re-simulated to make this one (`trident replay --what-if`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub derived_from: Option<String>,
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

/// Write `manifest` into run folder `dir`.
pub(super) fn write_manifest(dir: &Path, manifest: &Manifest) -> std::io::Result<()> {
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
