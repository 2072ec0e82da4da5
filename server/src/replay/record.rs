//! A run's replay record read back from its `run.mcap` ([`crate::telemetry::loop_record`]):
//! the header, the loop's and the simulated drive's states, the plant and robot, and every
//! cycle's inputs and sample, in order, up to the last whole chunk of a file cut by a crash.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use trident_control::{PlantConfig, RobotDescription};
use trident_runtime::ring::Record;
use trident_runtime::{LOOP_INPUT_VERSION, LoopInput, LoopState, Payload, Sample, SimState};

use crate::telemetry::loop_record::{
    FORMAT_VERSION, HEADER_METADATA, INPUT_TOPIC, LOOP_STATE_ATTACHMENT, OUTPUT_TOPIC,
    PAYLOAD_TOPIC, PLANT_ATTACHMENT, PayloadRecord, ReplayHeader, SIM_STATE_ATTACHMENT,
};

/// Why a run cannot be replayed (exit status 2).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecordError {
    /// The file could not be read.
    #[error("{0}")]
    Io(String),
    /// The file is not a run's MCAP file, or is damaged before any cycle.
    #[error("{0}")]
    Format(String),
    /// The run has no replay record: recorded before it existed.
    #[error(
        "run {0} has no loop inputs: it was recorded in a format before replay (replay record format {FORMAT_VERSION} and loop input layout {LOOP_INPUT_VERSION} are what this build replays)"
    )]
    NoLoopInputs(String),
    /// The record is of a format this build does not read.
    #[error(
        "run {run}: its replay record is format {format} with loop input layout {layout}; this build replays format {FORMAT_VERSION}, layout {LOOP_INPUT_VERSION}"
    )]
    OtherFormat {
        /// The run.
        run: String,
        /// Its format version.
        format: u32,
        /// Its input layout version.
        layout: u32,
    },
    /// The run has a record but no snapshot of the loop (the recorder could not follow it).
    #[error("run {run} cannot be replayed: {why}")]
    NoSnapshot {
        /// The run.
        run: String,
        /// Why (the recorder's words).
        why: String,
    },
}

/// One recorded cycle.
#[derive(Debug, Clone, Copy)]
pub struct RecordedCycle {
    /// What the loop consumed.
    pub input: LoopInput,
    /// What it published.
    pub sample: Sample,
}

/// A run's replay record.
pub struct RunRecord {
    /// The header.
    pub header: ReplayHeader,
    /// The loop before the first cycle.
    pub loop_state: LoopState,
    /// The simulated drive before the first cycle (a run on the simulator).
    pub sim_state: Option<SimState>,
    /// The plant simulated (a run on the simulator).
    pub plant: Option<PlantConfig>,
    /// The robot description the run ran with.
    pub robot: Option<RobotDescription>,
    /// Every whole cycle, in order.
    pub cycles: Vec<RecordedCycle>,
    /// The payloads by ticket.
    pub payloads: HashMap<u64, Payload>,
    /// Why reading stopped before the file's end, if it did (a file cut by a crash).
    pub cut_short: Option<String>,
}

fn format(e: impl std::fmt::Display) -> RecordError {
    RecordError::Format(format!("MCAP: {e}"))
}

/// The record of run `run` from the MCAP file at `path`.
pub fn read(path: &Path, run: &str) -> Result<RunRecord, RecordError> {
    let bytes = std::fs::read(path)
        .map_err(|e| RecordError::Io(format!("cannot read {}: {e}", path.display())))?;
    parse(&bytes, run)
}

/// The record of run `run` from MCAP file `bytes`.
pub fn parse(bytes: &[u8], run: &str) -> Result<RunRecord, RecordError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::Format(format!(
            "run {run}: run.mcap is not an MCAP file"
        )));
    }
    // Metadata and attachments are records of their own, before the first chunk.
    let mut metadata: Option<BTreeMap<String, String>> = None;
    let mut attachments: HashMap<String, Vec<u8>> = HashMap::new();
    for record in mcap::read::LinearReader::new(bytes).map_err(format)? {
        let Ok(record) = record else { break };
        match record {
            mcap::records::Record::Metadata(m) if m.name == HEADER_METADATA => {
                metadata = Some(m.metadata);
            }
            mcap::records::Record::Attachment { header, data, .. } => {
                attachments.insert(header.name, data.into_owned());
            }
            _ => {}
        }
    }
    let header = metadata
        .as_ref()
        .map(|m| {
            ReplayHeader::from_metadata(m).ok_or_else(|| {
                RecordError::Format(format!("run {run}: its replay header is incomplete"))
            })
        })
        .transpose()?
        .ok_or_else(|| RecordError::NoLoopInputs(run.into()))?;
    if header.format_version != FORMAT_VERSION || header.loop_input_version != LOOP_INPUT_VERSION {
        return Err(RecordError::OtherFormat {
            run: run.into(),
            format: header.format_version,
            layout: header.loop_input_version,
        });
    }
    let cbor_of = |name: &str| attachments.get(name).map(|b| b.as_slice());
    let Some(state_bytes) = cbor_of(LOOP_STATE_ATTACHMENT) else {
        return Err(RecordError::NoSnapshot {
            run: run.into(),
            why: header
                .no_snapshot
                .clone()
                .unwrap_or_else(|| "the loop's state is not attached".into()),
        });
    };
    let loop_state: LoopState = ciborium::from_reader(state_bytes)
        .map_err(|e| RecordError::Format(format!("run {run}: {LOOP_STATE_ATTACHMENT}: {e}")))?;
    let sim_state = cbor_of(SIM_STATE_ATTACHMENT)
        .map(ciborium::from_reader::<SimState, _>)
        .transpose()
        .map_err(|e| RecordError::Format(format!("run {run}: {SIM_STATE_ATTACHMENT}: {e}")))?;
    let plant = cbor_of(PLANT_ATTACHMENT)
        .and_then(|b| std::str::from_utf8(b).ok())
        .and_then(|t| toml::from_str::<PlantConfig>(t).ok());
    let robot = cbor_of("robot.toml")
        .and_then(|b| std::str::from_utf8(b).ok())
        .and_then(|t| toml::from_str::<RobotDescription>(t).ok());

    let mut cycles = Vec::new();
    let mut payloads = HashMap::new();
    let mut pending_input: Option<LoopInput> = None;
    let mut cut_short = None;
    let words_of = |data: &[u8], n: usize| -> Option<Vec<u64>> {
        trident_runtime::words::from_le_bytes(data).filter(|w| w.len() == n)
    };
    for message in mcap::MessageStream::new(bytes).map_err(format)? {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                cut_short = Some(e.to_string());
                break;
            }
        };
        let bad = |what: &str| {
            RecordError::Format(format!(
                "run {run}: {what} message {} is malformed",
                message.sequence
            ))
        };
        match message.channel.topic.as_str() {
            INPUT_TOPIC => {
                let w = words_of(&message.data, LoopInput::WORDS).ok_or_else(|| bad("input"))?;
                pending_input = Some(LoopInput::decode(&w));
            }
            OUTPUT_TOPIC => {
                let w = words_of(&message.data, Sample::WORDS).ok_or_else(|| bad("output"))?;
                if let Some(input) = pending_input.take() {
                    cycles.push(RecordedCycle {
                        input,
                        sample: Sample::decode(&w),
                    });
                }
            }
            PAYLOAD_TOPIC => {
                let p: PayloadRecord =
                    ciborium::from_reader(&message.data[..]).map_err(|_| bad("payload"))?;
                payloads.insert(p.ticket, p.payload);
            }
            _ => {}
        }
    }
    if let (true, Some(why)) = (cycles.is_empty(), &cut_short) {
        return Err(RecordError::Format(format!(
            "run {run}: no cycle of its recording could be read ({why})"
        )));
    }
    Ok(RunRecord {
        header,
        loop_state,
        sim_state,
        plant,
        robot,
        cycles,
        payloads,
        cut_short,
    })
}
