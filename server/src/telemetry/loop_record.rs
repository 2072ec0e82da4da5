//! The replay record a run's `run.mcap` carries beside the live view's channels: what the loop
//! consumed and produced every cycle, and the loop's state at the run's first cycle, so that
//! `trident replay` re-runs the run through the same loop code.
//!
//! - Metadata `replay`: [`ReplayHeader`] (format version, the [`LoopInput`] layout version,
//!   the first cycle, the build that recorded it, the drive, and why there is no snapshot if
//!   there is none).
//! - Attachments: `loop_state.cbor` (the loop's [`LoopState`](trident_runtime::LoopState) before
//!   the first cycle, CBOR), for a simulated drive `sim_state.cbor` (the drive's
//!   [`SimState`](trident_runtime::SimState), CBOR) and `plant.toml` (the plant it simulated).
//! - `/trident/loop_input`: one message per cycle, a [`LoopInput`] in the word format
//!   (`trident-words`: 64-bit little-endian words, fields in declaration order; see
//!   `trident_runtime::words`), schema `trident.LoopInput` whose text documents the layout.
//! - `/trident/loop_output`: one message per cycle, the cycle's [`Sample`] as the loop's sample
//!   ring carries it (33 little-endian words; schema `trident.Sample`): what a replay compares.
//! - `/trident/loop_payload`: a message per command that carried a payload (a trajectory, a
//!   controller), CBOR of [`PayloadRecord`] `{ticket, payload}`, in the cycle that took it.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use serde::{Deserialize, Serialize};
use trident_runtime::ring::Record;
use trident_runtime::{LOOP_INPUT_VERSION, LoopInput, Payload, Sample};

use super::mcap_run::{McapError, McapFile};

/// The loop's inputs, one message per cycle.
pub const INPUT_TOPIC: &str = "/trident/loop_input";
/// The loop's samples, bit for bit, one message per cycle.
pub const OUTPUT_TOPIC: &str = "/trident/loop_output";
/// Command payloads, in the cycle that took them.
pub const PAYLOAD_TOPIC: &str = "/trident/loop_payload";
/// The metadata record of the replay header.
pub const HEADER_METADATA: &str = "replay";
/// The loop's state before the first cycle.
pub const LOOP_STATE_ATTACHMENT: &str = "loop_state.cbor";
/// The simulated drive's state before the first cycle.
pub const SIM_STATE_ATTACHMENT: &str = "sim_state.cbor";
/// The simulated plant.
pub const PLANT_ATTACHMENT: &str = "plant.toml";
/// The message and schema encoding of word records.
pub const WORDS_ENCODING: &str = "trident-words";
/// The version of this record's format (topics, attachments, header).
pub const FORMAT_VERSION: u32 = 1;

const INPUT_SCHEMA: &str = "trident.LoopInput: 64-bit little-endian words in field order \
(trident_runtime::loop_input::LoopInput, layout version in the `replay` metadata's \
loop_input_version): cycle; time {now_ns, deadline_ns, dt_s (f64 bits)}; timing \
{period_error_s, previous_compute_s, consecutive_overruns}; stop_ticket; estop_ticket; \
8 x command {ticket, kind (0 none, 1 enable, 2 disable, 3 start, 4 stop, 5 estop, 6 reset, \
7 load, 8 set-controller, 9 jog, 10 taken), velocity_m_s x, y}; command_count; read (0 or the \
drive error code); feedback {timestamp_ns, angles_rad x3, rates_rad_s (0 | 1 then x3), \
torque_actual_nm x3, state (0 disabled, 1 enabling, 2 enabled, 3 fault), fault_code}; \
4 x request {kind (0 enable, 1 disable, 2 reset), outcome}; request_count; requests_dropped; \
write (0 or the drive error code); statuswords x3.";

const OUTPUT_SCHEMA: &str = "trident.Sample: 33 64-bit little-endian words, the loop's sample \
as its ring carries it (trident_runtime::sample::Sample's Record encoding): seq, time_s, \
timestamp_ns, mode | fault << 8 | controller << 16 | flags << 32, gains_version, \
trajectory_version, trajectory_time_s, reference_m x2, reference_velocity_m_s x2, \
reference_acceleration_m_s2 x2, position_m x2, velocity_m_s x2, error_m x2, error_rate_m_s x2, \
torque_nm x3, lyapunov, joint_angles_rad x3, joint_rates_rad_s x3, period_error_s, compute_s.";

/// The build that wrote a record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Build {
    /// The package version.
    pub version: String,
    /// The git commit ("unknown" outside a checkout).
    pub commit: String,
}

impl Build {
    /// This binary's.
    pub fn this() -> Self {
        Self {
            version: env!("CARGO_PKG_VERSION").into(),
            commit: env!("TRIDENT_GIT_COMMIT").into(),
        }
    }
}

/// The `replay` metadata of a run's MCAP file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayHeader {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// The [`LoopInput`] layout's version ([`LOOP_INPUT_VERSION`]).
    pub loop_input_version: u32,
    /// The run's first cycle.
    pub first_cycle: u64,
    /// Who recorded it.
    pub build: Build,
    /// The drive's kind (`sim`, `ethercat`).
    pub drive: String,
    /// Why the loop's state is not attached, when it is not (then the run cannot be replayed).
    pub no_snapshot: Option<String>,
}

impl ReplayHeader {
    /// As MCAP metadata: each field as text.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), self.format_version.to_string());
        m.insert(
            "loop_input_version".into(),
            self.loop_input_version.to_string(),
        );
        m.insert("first_cycle".into(), self.first_cycle.to_string());
        m.insert("build_version".into(), self.build.version.clone());
        m.insert("build_commit".into(), self.build.commit.clone());
        m.insert("drive".into(), self.drive.clone());
        if let Some(why) = &self.no_snapshot {
            m.insert("no_snapshot".into(), why.clone());
        }
        m
    }

    /// Back from MCAP metadata; `None` when a field is missing or not a number.
    pub fn from_metadata(m: &BTreeMap<String, String>) -> Option<Self> {
        Some(Self {
            format_version: m.get("format_version")?.parse().ok()?,
            loop_input_version: m.get("loop_input_version")?.parse().ok()?,
            first_cycle: m.get("first_cycle")?.parse().ok()?,
            build: Build {
                version: m.get("build_version")?.clone(),
                commit: m.get("build_commit")?.clone(),
            },
            drive: m.get("drive")?.clone(),
            no_snapshot: m.get("no_snapshot").cloned(),
        })
    }

    /// A header for a run starting at `first_cycle` on `drive`, written by this build.
    pub fn new(first_cycle: u64, drive: &str, no_snapshot: Option<String>) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            loop_input_version: LOOP_INPUT_VERSION,
            first_cycle,
            build: Build::this(),
            drive: drive.into(),
            no_snapshot,
        }
    }
}

/// A payload message: the command's ticket and its payload.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PayloadRecord {
    /// The command's ticket.
    pub ticket: u64,
    /// What it carried.
    pub payload: Payload,
}

/// The replay channels of one file and their sequence counters.
#[derive(Debug, Clone)]
pub struct ReplayChannels {
    ids: [u16; 3],
    sequence: [u32; 3],
    words: Vec<u64>,
    bytes: Vec<u8>,
}

impl ReplayChannels {
    /// Add the three channels to `file`.
    pub fn add<W: Write + Seek>(file: &mut McapFile<W>) -> Result<Self, McapError> {
        let input = file.raw_channel(
            INPUT_TOPIC,
            Some(("trident.LoopInput", WORDS_ENCODING, INPUT_SCHEMA.as_bytes())),
            WORDS_ENCODING,
        )?;
        let output = file.raw_channel(
            OUTPUT_TOPIC,
            Some(("trident.Sample", WORDS_ENCODING, OUTPUT_SCHEMA.as_bytes())),
            WORDS_ENCODING,
        )?;
        let payload = file.raw_channel(PAYLOAD_TOPIC, None, "cbor")?;
        Ok(Self {
            ids: [input, output, payload],
            sequence: [0; 3],
            words: vec![0; LoopInput::WORDS.max(Sample::WORDS)],
            bytes: Vec::with_capacity(8 * LoopInput::WORDS),
        })
    }

    fn write<W: Write + Seek>(
        &mut self,
        file: &mut McapFile<W>,
        k: usize,
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        self.sequence[k] = self.sequence[k].wrapping_add(1);
        file.raw_message(self.ids[k], self.sequence[k], &self.bytes, log_time_ns)
    }

    fn words<W: Write + Seek, R: Record>(
        &mut self,
        file: &mut McapFile<W>,
        k: usize,
        record: &R,
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        let words = &mut self.words[..R::WORDS];
        record.encode(words);
        self.bytes.clear();
        self.bytes
            .extend(words.iter().flat_map(|w| w.to_le_bytes()));
        self.write(file, k, log_time_ns)
    }

    /// One cycle: its payloads, its inputs, its sample.
    pub fn cycle<W: Write + Seek>(
        &mut self,
        file: &mut McapFile<W>,
        input: &LoopInput,
        sample: &Sample,
        payloads: &[PayloadRecord],
        log_time_ns: u64,
    ) -> Result<(), McapError> {
        for p in payloads {
            self.bytes.clear();
            ciborium::into_writer(p, &mut self.bytes)
                .map_err(|e| McapError::new(format!("a payload: {e}")))?;
            self.write(file, 2, log_time_ns)?;
        }
        self.words(file, 0, input, log_time_ns)?;
        self.words(file, 1, sample, log_time_ns)
    }
}

/// `value` as CBOR.
pub fn cbor<T: Serialize>(value: &T) -> Result<Vec<u8>, String> {
    let mut bytes = Vec::new();
    ciborium::into_writer(value, &mut bytes).map_err(|e| e.to_string())?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_survives_metadata() {
        let h = ReplayHeader::new(42, "sim", Some("why".into()));
        assert_eq!(ReplayHeader::from_metadata(&h.to_metadata()), Some(h));
        let mut m = ReplayHeader::new(1, "ethercat", None).to_metadata();
        m.remove("first_cycle");
        assert_eq!(ReplayHeader::from_metadata(&m), None);
    }
}
