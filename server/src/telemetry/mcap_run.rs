//! Runs as MCAP files: the live view's channels and schemas ([`super`]) written with the `mcap`
//! crate in LZ4-compressed, indexed chunks, with metadata and attachments, and read back.
//!
//! Crash tolerance: the writer closes a chunk whenever [`McapFile::flush`] is called (the
//! recorder does it at least every `recorder.flush_interval_s`, then fsyncs), so a file cut by
//! a crash holds every chunk closed before it; its summary and footer are missing, which MCAP
//! readers handle by reading the chunks in order ([`read_states`] does the same).
//!
//! One file can hold several channel sets: [`McapFile::channels`] with a topic prefix
//! (`trident experiment paper --mcap` puts each run under `/<trajectory>/<controller>`).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{Seek, Write};

use foxglove::Encode;
use trident_control::Mechanism;

use super::scene::SceneBuilder;
use super::{
    EVENTS_TOPIC, Level, ROBOT_SCHEMA, ROBOT_SCHEMA_NAME, ROBOT_TOPIC, SCENE_TOPIC, STATE_TOPIC,
    state,
};
use crate::run_row::RunRow;

/// The MCAP profile field: none of the registered ROS profiles applies.
const PROFILE: &str = "";

/// Writing or reading an MCAP file failed.
#[derive(Debug, thiserror::Error)]
#[error("MCAP: {0}")]
pub struct McapError(String);

impl McapError {
    /// An error that says `why`.
    pub fn new(why: impl Into<String>) -> Self {
        Self(why.into())
    }
}

impl From<mcap::McapError> for McapError {
    fn from(e: mcap::McapError) -> Self {
        Self(e.to_string())
    }
}

impl From<std::io::Error> for McapError {
    fn from(e: std::io::Error) -> Self {
        Self(e.to_string())
    }
}

/// One channel set's ids and sequence counters.
#[derive(Debug, Clone)]
pub struct Channels {
    ids: [u16; 4],
    sequence: [u32; 4],
}

const STATE: usize = 0;
const SCENE: usize = 1;
const EVENTS: usize = 2;
const ROBOT: usize = 3;

/// An MCAP file being written.
pub struct McapFile<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: [u16; 4],
    scene: SceneBuilder,
    buf: Vec<u8>,
}

impl<W: Write + Seek> McapFile<W> {
    /// A new file on `w` for `mechanism`'s scene. `chunk_bytes`: close a chunk when it holds
    /// this much uncompressed data (besides every [`McapFile::flush`]).
    pub fn new(w: W, mechanism: Mechanism, chunk_bytes: u64) -> Result<Self, McapError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(chunk_bytes))
            .profile(PROFILE)
            .library(format!("trident {}", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        let protobuf = |schema: Option<foxglove::Schema>| {
            schema.ok_or_else(|| McapError("a Foxglove schema is missing".into()))
        };
        let scene = protobuf(foxglove::messages::SceneUpdate::get_schema())?;
        let log = protobuf(foxglove::messages::Log::get_schema())?;
        let state_schema = state::schema();
        let schemas = [
            writer.add_schema(state::SCHEMA_NAME, "jsonschema", state_schema.as_bytes())?,
            writer.add_schema(&scene.name, &scene.encoding, &scene.data)?,
            writer.add_schema(&log.name, &log.encoding, &log.data)?,
            writer.add_schema(ROBOT_SCHEMA_NAME, "jsonschema", ROBOT_SCHEMA.as_bytes())?,
        ];
        Ok(Self {
            writer,
            schemas,
            scene: SceneBuilder::new(mechanism),
            buf: Vec::with_capacity(1024),
        })
    }

    /// Add the four channels under `prefix` (`""` for the live topics themselves).
    pub fn channels(&mut self, prefix: &str) -> Result<Channels, McapError> {
        let none = BTreeMap::new();
        let mut ids = [0; 4];
        for (k, (topic, encoding)) in [
            (STATE_TOPIC, "json"),
            (SCENE_TOPIC, "protobuf"),
            (EVENTS_TOPIC, "protobuf"),
            (ROBOT_TOPIC, "json"),
        ]
        .into_iter()
        .enumerate()
        {
            ids[k] = self.writer.add_channel(
                self.schemas[k],
                &format!("{prefix}{topic}"),
                encoding,
                &none,
            )?;
        }
        Ok(Channels {
            ids,
            sequence: [0; 4],
        })
    }

    fn write(&mut self, ch: &mut Channels, k: usize, log_time_ns: u64) -> Result<(), McapError> {
        ch.sequence[k] = ch.sequence[k].wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch.ids[k],
                sequence: ch.sequence[k],
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &self.buf,
        )?;
        Ok(())
    }

    /// Encode `message` (a Foxglove protobuf message) and write it on channel `k`.
    fn write_message(
        &mut self,
        ch: &mut Channels,
        k: usize,
        message: &impl Encode,
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        self.buf.clear();
        message
            .encode(&mut self.buf)
            .map_err(|e| McapError(e.to_string()))?;
        self.write(ch, k, log_time_ns)
    }

    /// One cycle: its state and its scene.
    pub fn cycle(
        &mut self,
        ch: &mut Channels,
        row: &RunRow,
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        state::encode(row, &mut self.buf);
        self.write(ch, STATE, log_time_ns)?;
        let update = self.scene.cycle(row, log_time_ns);
        self.scene(ch, &update, log_time_ns)
    }

    /// A scene update that is not a cycle (the layout, a new path).
    pub fn scene(
        &mut self,
        ch: &mut Channels,
        update: &foxglove::messages::SceneUpdate,
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        self.write_message(ch, SCENE, update, log_time_ns)
    }

    /// The layout (bases and workspace outline).
    pub fn layout(
        &mut self,
        ch: &mut Channels,
        outline_m: &[[f64; 2]],
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        let update = self.scene.layout(outline_m, log_time_ns);
        self.scene(ch, &update, log_time_ns)
    }

    /// An event's text.
    pub fn event(
        &mut self,
        ch: &mut Channels,
        level: Level,
        text: &str,
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        let message = super::log_message(level, text, log_time_ns);
        self.write_message(ch, EVENTS, &message, log_time_ns)
    }

    /// The robot channel's message ([`super::robot_message`]).
    pub fn robot(
        &mut self,
        ch: &mut Channels,
        message: &[u8],
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        self.buf.clear();
        self.buf.extend_from_slice(message);
        self.write(ch, ROBOT, log_time_ns)
    }

    /// A channel of its own (`topic`, with a schema of `schema_encoding` when named, messages
    /// in `message_encoding`): the replay record's ([`super::loop_record`]). Its id.
    pub fn raw_channel(
        &mut self,
        topic: &str,
        schema: Option<(&str, &str, &[u8])>,
        message_encoding: &str,
    ) -> Result<u16, McapError> {
        let schema_id = match schema {
            Some((name, encoding, data)) => self.writer.add_schema(name, encoding, data)?,
            None => 0,
        };
        Ok(self
            .writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())?)
    }

    /// A message of `data` on channel `channel_id` (from [`raw_channel`](Self::raw_channel)).
    pub fn raw_message(
        &mut self,
        channel_id: u16,
        sequence: u32,
        data: &[u8],
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            data,
        )?;
        Ok(())
    }

    /// A metadata record (`name` with string values).
    pub fn metadata(
        &mut self,
        name: &str,
        values: BTreeMap<String, String>,
    ) -> Result<(), McapError> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.into(),
            metadata: values,
        })?;
        Ok(())
    }

    /// An attachment (a file carried in the recording).
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
        time_ns: u64,
    ) -> Result<(), McapError> {
        self.writer.attach(&mcap::Attachment {
            log_time: time_ns,
            create_time: time_ns,
            name: name.into(),
            media_type: media_type.into(),
            data: Cow::Borrowed(data),
        })?;
        Ok(())
    }

    /// Close the chunk under way and flush it to the writer (then fsync the file, for a
    /// crash to lose nothing before this point).
    pub fn flush(&mut self) -> Result<(), McapError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Write the summary and the footer: the file is complete.
    pub fn finish(mut self) -> Result<W, McapError> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

/// The offline experiment's runs as one MCAP file's bytes: each run's channel set under the
/// topic prefix `/<trajectory>/<controller>` (`/circle/nct-p1/trident/state`, …), all on one
/// time axis from 0 so Foxglove overlays them; the layout, the desired path, a summary event,
/// the robot, and the experiment as metadata.
pub fn experiment_to_mcap(
    robot: &trident_control::RobotDescription,
    period_s: f64,
    outline_m: &[[f64; 2]],
    runs: &[(&str, &str, &trident_control::experiment::Run)],
) -> Result<Vec<u8>, McapError> {
    let mechanism = robot.mechanism();
    let mut file = McapFile::new(std::io::Cursor::new(Vec::new()), mechanism, 1 << 20)?;
    file.metadata(
        "experiment",
        BTreeMap::from([
            ("software_version".into(), env!("CARGO_PKG_VERSION").into()),
            ("period_s".into(), period_s.to_string()),
            (
                "runs".into(),
                runs.iter()
                    .map(|(t, c, _)| format!("/{t}/{c}"))
                    .collect::<Vec<_>>()
                    .join(","),
            ),
        ]),
    )?;
    let robot_toml = toml::to_string(robot).unwrap_or_default();
    file.attach("robot.toml", "application/toml", robot_toml.as_bytes(), 0)?;
    let robot_message = super::robot_message(robot, period_s, outline_m);
    for (trajectory, controller, run) in runs {
        let mut ch = file.channels(&format!("/{trajectory}/{controller}"))?;
        file.robot(&mut ch, &robot_message, 0)?;
        file.layout(&mut ch, outline_m, 0)?;
        let path: Vec<[f64; 2]> = run
            .samples
            .iter()
            .map(|s| [s.reference.position_m.x, s.reference.position_m.y])
            .collect();
        file.scene(&mut ch, &SceneBuilder::path(&path, 0), 0)?;
        let m = &run.metrics;
        let summary = format!(
            "/{trajectory}/{controller}: RMS error {:.4} / {:.4} mm, peak torque {:.2} / {:.2} / {:.2} N·m",
            m.rms_error_m[0] * 1e3,
            m.rms_error_m[1] * 1e3,
            m.peak_torque_nm[0],
            m.peak_torque_nm[1],
            m.peak_torque_nm[2]
        );
        file.event(&mut ch, Level::Info, &summary, 0)?;
        let mut angles = None;
        for (k, s) in run.samples.iter().enumerate() {
            // The experiment keeps the plant's true position; the chains follow from it.
            angles = mechanism
                .joint_angles(&s.position_m, angles.as_ref())
                .ok()
                .or(angles);
            let q = angles.map_or(nalgebra::Vector3::zeros(), |a| a.active_rad);
            let row = RunRow::from_experiment(k as u64, s, q);
            file.cycle(&mut ch, &row, (s.t_s.max(0.0) * 1e9) as u64)?;
        }
    }
    Ok(file.finish()?.into_inner())
}

/// What a state channel of an MCAP file holds.
#[derive(Debug, Clone, Default)]
pub struct StatesRead {
    /// Every cycle, in order.
    pub rows: Vec<RunRow>,
    /// Why the reading stopped before the file's end, if it did (a file cut by a crash ends in
    /// a chunk that was being written: what comes before it is whole).
    pub cut_short: Option<String>,
}

/// The rows of the state channel `topic` (e.g. [`STATE_TOPIC`]) of an MCAP file, read in
/// order without its summary (so a file cut by a crash reads up to its last whole chunk).
pub fn read_states(bytes: &[u8], topic: &str) -> Result<StatesRead, McapError> {
    let mut out = StatesRead::default();
    for message in mcap::MessageStream::new(bytes)? {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                out.cut_short = Some(e.to_string());
                break;
            }
        };
        if message.channel.topic == topic {
            out.rows
                .push(state::decode(&message.data).map_err(|e| {
                    McapError(format!("{topic} message {}: {e}", message.sequence))
                })?);
        }
    }
    Ok(out)
}

/// Whether `bytes` start like an MCAP file.
pub fn is_mcap(bytes: &[u8]) -> bool {
    bytes.starts_with(mcap::MAGIC)
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::RobotDescription;
    use trident_runtime::{Mode, Sample};

    fn rows(n: u64) -> Vec<RunRow> {
        (0..n)
            .map(|k| {
                RunRow::from_sample(&Sample {
                    seq: 100 + k,
                    time_s: k as f64 * 0.002,
                    mode: Mode::Running,
                    lyapunov: k as f64 / 7.0,
                    ..Sample::default()
                })
            })
            .collect()
    }

    fn write(rows: &[RunRow], flush_every: usize) -> Vec<u8> {
        let mechanism = RobotDescription::default_robot().mechanism();
        let mut file = McapFile::new(std::io::Cursor::new(Vec::new()), mechanism, 1 << 22).unwrap();
        let mut ch = file.channels("").unwrap();
        file.metadata("run", BTreeMap::from([("id".into(), "run-1".into())]))
            .unwrap();
        file.layout(&mut ch, &[[0.0, 0.0], [0.1, 0.0]], 0).unwrap();
        for (k, r) in rows.iter().enumerate() {
            file.cycle(&mut ch, r, (r.t * 1e9) as u64).unwrap();
            if k % flush_every == flush_every - 1 {
                file.flush().unwrap();
            }
        }
        file.event(&mut ch, Level::Info, "done", 7).unwrap();
        file.finish().unwrap().into_inner()
    }

    #[test]
    fn a_complete_file_reads_back_every_row_exactly() {
        let rows = rows(500);
        let bytes = write(&rows, 50);
        assert!(is_mcap(&bytes));
        let read = read_states(&bytes, STATE_TOPIC).unwrap();
        assert_eq!(read.rows, rows);
        assert!(read.cut_short.is_none(), "{:?}", read.cut_short);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let stats = summary.stats.unwrap();
        assert_eq!(stats.message_count, 500 * 2 + 2);
        assert!(
            summary.chunk_indexes.len() >= 10,
            "{}",
            summary.chunk_indexes.len()
        );
    }

    #[test]
    fn a_file_cut_anywhere_reads_up_to_its_last_whole_chunk() {
        let rows = rows(500);
        let bytes = write(&rows, 50);
        // Cut inside the summary, inside a chunk, and just after the first chunks.
        for cut in [bytes.len() - 30, bytes.len() / 2, bytes.len() / 5] {
            let read = read_states(&bytes[..cut], STATE_TOPIC).unwrap();
            assert!(read.cut_short.is_some() || read.rows.len() == 500, "{cut}");
            assert!(!read.rows.is_empty(), "{cut}");
            assert_eq!(read.rows.len() % 50, 0, "whole chunks only ({cut})");
            assert_eq!(read.rows, rows[..read.rows.len()]);
        }
    }
}
