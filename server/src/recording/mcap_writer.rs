//! A run's `run.mcap`, written beside its CSV: the live Foxglove view's channels and schemas
//! ([`crate::telemetry`]) with the run's events, the manifest as metadata, the robot
//! description and the configuration as attachments.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::Path;

use trident_control::{PlantConfig, RobotDescription};
use trident_runtime::{Event, Sample};

use super::loop_track::{Snapshot, TrackedCycle};
use super::manifest::Manifest;
use super::registry::Registry;
use super::whole_records::WholeRecords;
use crate::run_row::RunRow;
use crate::telemetry::loop_record::{self, ReplayChannels, ReplayHeader};
use crate::telemetry::{self, mcap_run};

/// What a run's MCAP file carries besides its cycles and events.
#[derive(Debug, Clone)]
pub struct McapContext {
    /// The robot (attached, and on `/trident/robot`).
    pub robot: RobotDescription,
    /// The loop's period [s].
    pub period_s: f64,
    /// The workspace outline [m] (the scene's layout).
    pub outline_m: Vec<[f64; 2]>,
    /// The simulated plant, for a simulated drive (attached with the replay record).
    pub plant: Option<PlantConfig>,
}

/// The replay record's start: the header and the snapshot (or why there is none).
pub(super) struct ReplayStart {
    pub header: ReplayHeader,
    pub snapshot: Option<Snapshot>,
}

/// A run's MCAP file being written.
pub(super) struct OpenMcap {
    /// Written at record boundaries only, so a kill leaves whole records ([`WholeRecords`]).
    file: mcap_run::McapFile<WholeRecords>,
    /// The same file, to fsync it.
    sync: File,
    channels: mcap_run::Channels,
    /// Unix time of the run's first cycle's control time 0 [ns].
    anchor_ns: u64,
    /// The trajectory whose path the scene shows (0: none yet).
    path_version: u64,
    /// The replay record's channels, when the run has one.
    replay: Option<ReplayChannels>,
}

impl OpenMcap {
    /// Create `run.mcap` in run folder `dir`, starting with `first`'s cycle: the manifest as
    /// metadata, the robot and the configuration attached, the robot and the layout logged.
    pub(super) fn create(
        dir: &Path,
        manifest: &Manifest,
        context: &McapContext,
        first: &Sample,
        replay: Option<ReplayStart>,
    ) -> Result<Self, mcap_run::McapError> {
        let path = dir.join("run.mcap");
        let handle = File::create(&path)?;
        let sync = handle.try_clone()?;
        let mechanism = context.robot.mechanism();
        let mut file =
            mcap_run::McapFile::new(WholeRecords::new(handle), mechanism, MCAP_CHUNK_BYTES)?;
        let mut channels = file.channels("")?;
        let now_ns = manifest.header.started_unix_ms * 1_000_000;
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
        let replay = match replay {
            None => None,
            Some(start) => Some(replay_record(&mut file, context, start, now_ns)?),
        };
        // The header, metadata, attachments and the first chunk on the disk at once.
        file.flush()?;
        Ok(Self {
            file,
            sync,
            channels,
            anchor_ns,
            path_version: 0,
            replay,
        })
    }

    /// One cycle (and the path first, when the trajectory in use changed).
    pub(super) fn cycle(
        &mut self,
        row: &RunRow,
        registry: &Registry,
        tracked: Option<(&TrackedCycle, &Sample)>,
    ) -> Result<(), mcap_run::McapError> {
        let log_time = telemetry::log_time_ns(self.anchor_ns, row.t);
        if let (Some(channels), Some((cycle, sample))) = (&mut self.replay, tracked) {
            channels.cycle(
                &mut self.file,
                &cycle.input,
                sample,
                &cycle.payloads,
                log_time,
            )?;
        }
        if let Some(points) = registry.new_path(&mut self.path_version, row.trajectory_version) {
            let update = telemetry::scene::SceneBuilder::path(&points, log_time);
            self.file.scene(&mut self.channels, &update, log_time)?;
        }
        self.file.cycle(&mut self.channels, row, log_time)
    }

    /// One of the loop's events, if it is one the view shows.
    pub(super) fn event(
        &mut self,
        e: &Event,
        registry: &Registry,
    ) -> Result<(), mcap_run::McapError> {
        let Some((level, text)) = telemetry::event_text(e, |v| registry.gains_of(v)) else {
            return Ok(());
        };
        let log_time = telemetry::log_time_ns(self.anchor_ns, e.time_s);
        self.file.event(&mut self.channels, level, &text, log_time)
    }

    /// Close the chunk under way and put it on the disk (in one write, length first).
    pub(super) fn sync(&mut self) -> Result<(), mcap_run::McapError> {
        self.file.flush()?;
        self.sync.sync_data()?;
        Ok(())
    }

    /// The closing manifest as metadata, the summary, the footer, on the disk.
    pub(super) fn finish(mut self, manifest: &Manifest) -> Result<(), mcap_run::McapError> {
        self.file
            .metadata("manifest", manifest_metadata(manifest))?;
        let mut w = self.file.finish()?;
        w.flush()?;
        self.sync.sync_all()?;
        Ok(())
    }
}

/// The replay record's header, attachments and channels into `file`.
fn replay_record(
    file: &mut mcap_run::McapFile<WholeRecords>,
    context: &McapContext,
    start: ReplayStart,
    now_ns: u64,
) -> Result<ReplayChannels, mcap_run::McapError> {
    file.metadata(loop_record::HEADER_METADATA, start.header.to_metadata())?;
    if let Some(snapshot) = &start.snapshot {
        let cbor = "application/cbor";
        file.attach(
            loop_record::LOOP_STATE_ATTACHMENT,
            cbor,
            &snapshot.loop_state,
            now_ns,
        )?;
        if let Some(sim) = &snapshot.sim_state {
            file.attach(loop_record::SIM_STATE_ATTACHMENT, cbor, sim, now_ns)?;
        }
    }
    if let Some(plant) = &context.plant {
        let text = toml::to_string(plant).unwrap_or_default();
        file.attach(
            loop_record::PLANT_ATTACHMENT,
            "application/toml",
            text.as_bytes(),
            now_ns,
        )?;
    }
    ReplayChannels::add(file)
}

/// An MCAP chunk is closed at every sync, and also when it holds this much [bytes].
const MCAP_CHUNK_BYTES: u64 = 4 << 20;

/// A manifest as MCAP metadata: each field as text (objects as JSON).
pub(super) fn manifest_metadata(manifest: &Manifest) -> BTreeMap<String, String> {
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
