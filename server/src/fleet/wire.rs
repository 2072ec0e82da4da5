//! What travels on the fleet bus, as pure encoding and decoding (no I/O): the cycle batches of
//! `trident/<robot>/cycles`, the status of `trident/<robot>/status`, and the commands and
//! replies of `trident/<robot>/cmd/*`.
//!
//! # The cycle batch (`trident/<robot>/cycles`)
//! Little-endian throughout. A 32-byte header, then `rows × columns` `f64` values, row by row:
//!
//! | bytes | field |
//! | --- | --- |
//! | 0..4 | magic `TRCY` |
//! | 4..6 | `u16` layout version, [`LAYOUT_VERSION`] |
//! | 6..8 | `u16` columns, 27: [`crate::run_row::COLUMNS`], the run CSV's columns in order |
//! | 8..12 | `u32` rows (cycles in this batch, consecutive) |
//! | 12..16 | `u32` cycles the publisher lost just before this batch (its ring overwrote them) |
//! | 16..24 | `u64` Unix time of control time 0 [ns]: cycle `t` ran at this + `t`·10⁹ |
//! | 24..32 | `u64` Unix time the batch was published [ns] |
//!
//! Every column is an `f64`: `seq`, the versions and `flags` are integers below 2⁵³ (exact),
//! `mode` and `fault` are their codes ([`Mode`]'s and [`FaultKind`]'s order), and a value that
//! is not finite is written as it is (NaN). In Python:
//! `struct.unpack_from("<4sHHIIQQ", b)` then `numpy.frombuffer(b, "<f8", offset=32)`.

use serde::{Deserialize, Serialize};

use super::seal::FleetKey;
use trident_runtime::{FaultKind, Mode};

use crate::run_row::{COLUMNS, RunRow};

/// The cycle batch layout's version.
pub const LAYOUT_VERSION: u16 = 1;
/// The batch header [bytes].
pub const HEADER_BYTES: usize = 32;
/// Values per row.
pub const ROW_VALUES: usize = COLUMNS.len();
const MAGIC: &[u8; 4] = b"TRCY";

/// A batch's header fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BatchHeader {
    /// Cycles in the batch.
    pub rows: u32,
    /// Cycles the publisher lost just before it.
    pub lost_before: u32,
    /// Unix time of control time 0 [ns].
    pub anchor_unix_ns: u64,
    /// Unix time it was published [ns].
    pub published_unix_ns: u64,
}

/// A batch that does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// Shorter than its header says.
    #[error("cycle batch: {0} bytes, too short")]
    Short(usize),
    /// Not `TRCY`.
    #[error("cycle batch: no TRCY magic")]
    Magic,
    /// A layout this build does not know.
    #[error(
        "cycle batch: layout {version} with {columns} columns (this build reads {LAYOUT_VERSION} with {ROW_VALUES})"
    )]
    Layout {
        /// The version it says.
        version: u16,
        /// Its columns.
        columns: u16,
    },
}

/// The row's values in [`COLUMNS`] order.
pub fn row_values(r: &RunRow) -> [f64; ROW_VALUES] {
    [
        r.seq as f64,
        r.t,
        r.mode as u8 as f64,
        r.xd,
        r.yd,
        r.x,
        r.y,
        r.ex,
        r.ey,
        r.tau1,
        r.tau2,
        r.tau3,
        r.lyapunov,
        r.gains_version as f64,
        r.trajectory_version as f64,
        r.vxd,
        r.vyd,
        r.axd,
        r.ayd,
        r.vx,
        r.vy,
        r.qa1,
        r.qa2,
        r.qa3,
        r.fault as u8 as f64,
        r.flags as f64,
        r.period_error_us,
    ]
}

/// The row of `v` (the inverse of [`row_values`]).
pub fn row_of(v: &[f64; ROW_VALUES]) -> RunRow {
    RunRow {
        seq: v[0] as u64,
        t: v[1],
        mode: Mode::from_code(v[2] as u8),
        xd: v[3],
        yd: v[4],
        x: v[5],
        y: v[6],
        ex: v[7],
        ey: v[8],
        tau1: v[9],
        tau2: v[10],
        tau3: v[11],
        lyapunov: v[12],
        gains_version: v[13] as u64,
        trajectory_version: v[14] as u64,
        vxd: v[15],
        vyd: v[16],
        axd: v[17],
        ayd: v[18],
        vx: v[19],
        vy: v[20],
        qa1: v[21],
        qa2: v[22],
        qa3: v[23],
        fault: FaultKind::from_code(v[24] as u8),
        flags: v[25] as u32,
        period_error_us: v[26],
    }
}

/// Builds batches in a buffer allocated once.
#[derive(Debug)]
pub struct BatchWriter {
    buf: Vec<u8>,
    rows: u32,
}

impl BatchWriter {
    /// Room for `rows` cycles before the buffer grows.
    pub fn with_capacity(rows: usize) -> Self {
        let mut w = Self {
            buf: Vec::with_capacity(HEADER_BYTES + rows * ROW_VALUES * 8),
            rows: 0,
        };
        w.clear();
        w
    }

    /// Start a new batch.
    pub fn clear(&mut self) {
        self.buf.clear();
        self.buf.resize(HEADER_BYTES, 0);
        self.rows = 0;
    }

    /// Add a cycle.
    pub fn push(&mut self, row: &RunRow) {
        for v in row_values(row) {
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
        self.rows += 1;
    }

    /// Cycles in the batch so far.
    pub fn rows(&self) -> u32 {
        self.rows
    }

    /// The finished batch, its header written from `header` (whose `rows` is ignored).
    pub fn finish(&mut self, header: BatchHeader) -> &[u8] {
        let h = &mut self.buf[..HEADER_BYTES];
        h[0..4].copy_from_slice(MAGIC);
        h[4..6].copy_from_slice(&LAYOUT_VERSION.to_le_bytes());
        h[6..8].copy_from_slice(&(ROW_VALUES as u16).to_le_bytes());
        h[8..12].copy_from_slice(&self.rows.to_le_bytes());
        h[12..16].copy_from_slice(&header.lost_before.to_le_bytes());
        h[16..24].copy_from_slice(&header.anchor_unix_ns.to_le_bytes());
        h[24..32].copy_from_slice(&header.published_unix_ns.to_le_bytes());
        &self.buf
    }
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Decode a batch: its header and rows.
pub fn decode_batch(b: &[u8]) -> Result<(BatchHeader, Vec<RunRow>), BatchError> {
    let (header, values) = decode_values(b)?;
    let rows = values.map(|v| row_of(&v)).collect();
    Ok((header, rows))
}

/// Decode a batch's header, and an iterator over its rows' values (no row is built: what the
/// fleet page needs from each cycle is two columns).
pub fn decode_values(
    b: &[u8],
) -> Result<(BatchHeader, impl Iterator<Item = [f64; ROW_VALUES]> + '_), BatchError> {
    if b.len() < HEADER_BYTES {
        return Err(BatchError::Short(b.len()));
    }
    if &b[0..4] != MAGIC {
        return Err(BatchError::Magic);
    }
    let (version, columns) = (u16_at(b, 4), u16_at(b, 6));
    if version != LAYOUT_VERSION || columns as usize != ROW_VALUES {
        return Err(BatchError::Layout { version, columns });
    }
    let header = BatchHeader {
        rows: u32_at(b, 8),
        lost_before: u32_at(b, 12),
        anchor_unix_ns: u64_at(b, 16),
        published_unix_ns: u64_at(b, 24),
    };
    let row_bytes = ROW_VALUES * 8;
    if b.len() != HEADER_BYTES + header.rows as usize * row_bytes {
        return Err(BatchError::Short(b.len()));
    }
    let rows = b[HEADER_BYTES..].chunks_exact(row_bytes).map(|row| {
        let mut v = [0.0; ROW_VALUES];
        for (k, x) in v.iter_mut().enumerate() {
            *x = f64::from_le_bytes(row[k * 8..k * 8 + 8].try_into().unwrap_or_default());
        }
        v
    });
    Ok((header, rows))
}

/// Indices of the columns the fleet page reads from each row (checked against [`COLUMNS`]).
pub mod col {
    /// `seq`.
    pub const SEQ: usize = 0;
    /// `t` [s].
    pub const T: usize = 1;
    /// `ex` [m].
    pub const EX: usize = 7;
    /// `ey` [m].
    pub const EY: usize = 8;
}

/// `trident/<robot>/status`, JSON, at 10 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// The robot's name on the bus.
    pub robot: String,
    /// The supervisor's mode (`disabled`, `running`, `estop`, `fault`, …).
    pub mode: String,
    /// The latched fault (`none`).
    pub fault: String,
    /// The fault's detail in words (a drive's code in hex with its meaning), while one is latched.
    pub fault_detail: Option<String>,
    /// Who holds the control lease.
    pub lease_holder: Option<String>,
    /// The active law (`nct`, `pd`, …).
    pub controller: String,
    /// Its gains version.
    pub gains_version: u64,
    /// The trajectory in use (`circle`, `line`, …), if any.
    pub trajectory: Option<String>,
    /// Its version (0: none).
    pub trajectory_version: u64,
    /// The run being recorded, if any.
    pub run_id: Option<String>,
    /// The RMS tracking error |e| over the current run's running cycles so far [m] (the last
    /// run's, once it has ended).
    pub run_rms_error_m: Option<f64>,
    /// The loop's period error, 99th percentile since start [µs].
    pub period_error_p99_us: f64,
    /// Overruns since start.
    pub overruns: u64,
    /// Cycles since start.
    pub cycles: u64,
    /// The robot's own dashboard.
    pub dashboard_url: String,
    /// The loop's control time [s].
    pub t: f64,
    /// Unix time of this status [ms].
    pub unix_ms: u64,
    /// Why the robot's control loop died, if it did (then `mode` is `loop-died` and the robot's
    /// server is exiting).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_failure: Option<String>,
}

/// A request on the bus (`cmd/stop`, `cmd/estop`, `info`, `runs`; JSON), signed with the
/// fleet's key ([`super::seal`]): no reusable secret travels, a replay is refused, and a
/// request for one robot or command cannot be used for another.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignedRequest {
    /// The robot it is for (`*`: every robot), as in its key `trident/<robot>/…`.
    pub robot: String,
    /// What it asks, as in its key after the robot: `cmd/stop`, `cmd/estop`, `info`, `runs`.
    pub command: String,
    /// When it was made [ms since the Unix epoch]: refused outside the robot's replay window.
    pub unix_ms: u64,
    /// 16 random bytes, hex: taken once.
    pub nonce: String,
    /// HMAC-SHA256 of the fields above, hex.
    pub mac: String,
}

impl SignedRequest {
    fn parts(&self) -> [String; 5] {
        [
            "trident-request-v1".into(),
            self.robot.clone(),
            self.command.clone(),
            self.unix_ms.to_string(),
            self.nonce.clone(),
        ]
    }

    /// A new request for `robot` (or `*`) asking `command`, made at `unix_ms`.
    pub fn new(key: &FleetKey, robot: &str, command: &str, unix_ms: u64) -> Result<Self, String> {
        let mut r = Self {
            robot: robot.into(),
            command: command.into(),
            unix_ms,
            nonce: super::seal::new_nonce()?,
            mac: String::new(),
        };
        let parts = r.parts();
        r.mac = key.sign(&parts.each_ref().map(String::as_str));
        Ok(r)
    }

    /// Whether it was signed with `key`.
    pub fn verify(&self, key: &FleetKey) -> bool {
        let parts = self.parts();
        key.verify(&parts.each_ref().map(String::as_str), &self.mac)
    }
}

/// A command's reply (JSON), on the robot's own key `trident/<robot>/cmd/<command>`, signed
/// over the request's nonce and what it says ([`CommandReply::sign`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandReply {
    /// The robot that answers.
    pub robot: String,
    /// `stop` or `estop`.
    pub command: String,
    /// Whether the loop took it.
    pub accepted: bool,
    /// Why not: the API's error codes (`unauthorized`, `invalid_body`, `loop_not_answering`, …;
    /// on the bus also `stale` and `replayed`).
    pub error: Option<CommandRefusal>,
    /// The mode after it.
    pub mode: Option<String>,
    /// The cycle that was the latest when the command arrived.
    pub received_cycle: Option<u64>,
    /// The nonce of the request it answers (empty when that did not parse).
    #[serde(default)]
    pub nonce: String,
    /// When it was sent [ms since the Unix epoch].
    #[serde(default)]
    pub unix_ms: u64,
    /// HMAC-SHA256 of the fields above with the fleet's key, hex.
    #[serde(default)]
    pub mac: String,
}

impl CommandReply {
    fn parts(&self) -> [String; 9] {
        [
            "trident-reply-v1".into(),
            self.robot.clone(),
            self.command.clone(),
            self.nonce.clone(),
            self.accepted.to_string(),
            self.error
                .as_ref()
                .map_or(String::new(), |e| e.code.clone()),
            self.mode.clone().unwrap_or_default(),
            self.received_cycle.map_or(String::new(), |c| c.to_string()),
            self.unix_ms.to_string(),
        ]
    }

    /// Sign it (answering the request of `nonce`, now).
    pub fn sign(mut self, key: &FleetKey, nonce: &str, unix_ms: u64) -> Self {
        self.nonce = nonce.into();
        self.unix_ms = unix_ms;
        let parts = self.parts();
        self.mac = key.sign(&parts.each_ref().map(String::as_str));
        self
    }

    /// Whether it was signed with `key`.
    pub fn verify(&self, key: &FleetKey) -> bool {
        let parts = self.parts();
        key.verify(&parts.each_ref().map(String::as_str), &self.mac)
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandRefusal {
    /// A stable code.
    pub code: String,
    /// In words.
    pub message: String,
}

/// The commands the bus carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusCommand {
    /// A controlled stop along the path.
    Stop,
    /// Torque off at once, latched.
    Estop,
}

impl BusCommand {
    /// From the last chunk of its key.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "stop" => Some(Self::Stop),
            "estop" => Some(Self::Estop),
            _ => None,
        }
    }

    /// The last chunk of its key.
    pub fn name(self) -> &'static str {
        match self {
            Self::Stop => "stop",
            Self::Estop => "estop",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::rng::SplitMix64;

    fn random_row(rng: &mut SplitMix64, seq: u64) -> RunRow {
        let mut v = [0.0; ROW_VALUES];
        for x in v.iter_mut() {
            *x = (rng.uniform() - 0.5) * 10f64.powi((rng.next_u64() % 12) as i32 - 6);
        }
        v[0] = seq as f64;
        v[2] = (rng.next_u64() % 8) as f64;
        v[13] = (rng.next_u64() % 1000) as f64;
        v[14] = (rng.next_u64() % 1000) as f64;
        v[24] = (rng.next_u64() % 12) as f64;
        v[25] = (rng.next_u64() % 1024) as f64;
        if rng.next_u64().is_multiple_of(7) {
            v[7] = f64::NAN;
        }
        row_of(&v)
    }

    fn same_row(a: &RunRow, b: &RunRow) -> bool {
        row_values(a)
            .iter()
            .zip(row_values(b))
            .all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn batches_round_trip_bit_for_bit_over_seeded_random_rows() {
        let mut rng = SplitMix64::new(18);
        let mut w = BatchWriter::with_capacity(8);
        let mut seq = 0;
        for _ in 0..20_000 {
            w.clear();
            let n = (rng.next_u64() % 12) as usize;
            let rows: Vec<RunRow> = (0..n)
                .map(|_| {
                    seq += 1;
                    random_row(&mut rng, seq)
                })
                .collect();
            for r in &rows {
                w.push(r);
            }
            let header = BatchHeader {
                rows: 0,
                lost_before: (rng.next_u64() % 5) as u32,
                anchor_unix_ns: rng.next_u64(),
                published_unix_ns: rng.next_u64(),
            };
            let bytes = w.finish(header).to_vec();
            assert_eq!(bytes.len(), HEADER_BYTES + n * ROW_VALUES * 8);
            let (h, back) = decode_batch(&bytes).unwrap();
            assert_eq!(
                h,
                BatchHeader {
                    rows: n as u32,
                    ..header
                }
            );
            assert_eq!(back.len(), n);
            for (a, b) in rows.iter().zip(&back) {
                assert!(same_row(a, b), "{a:?} != {b:?}");
            }
        }
    }

    #[test]
    fn truncated_or_foreign_batches_are_refused_not_misread() {
        let mut w = BatchWriter::with_capacity(2);
        w.push(&RunRow::from_sample(&trident_runtime::Sample::default()));
        let good = w.finish(BatchHeader::default()).to_vec();
        for cut in 0..good.len() {
            assert!(decode_batch(&good[..cut]).is_err(), "cut at {cut}");
        }
        let mut foreign = good.clone();
        foreign[0] = b'X';
        assert_eq!(decode_batch(&foreign).unwrap_err(), BatchError::Magic);
        let mut newer = good.clone();
        newer[4] = 2;
        assert!(matches!(
            decode_batch(&newer),
            Err(BatchError::Layout { version: 2, .. })
        ));
    }

    #[test]
    fn the_column_index_follows_the_csv_header() {
        for (index, name) in [
            (col::SEQ, "seq"),
            (col::T, "t"),
            (col::EX, "ex"),
            (col::EY, "ey"),
        ] {
            assert_eq!(COLUMNS[index], name);
        }
        assert_eq!(COLUMNS[ROW_VALUES - 1], "period_error_us");
    }
}
