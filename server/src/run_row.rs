//! The one schema of a recorded run: [`RunRow`], a row of `samples.csv` (one control cycle),
//! written by the recorder and read by the `.rrd` export, the snapshot of a run, the
//! identification from recorded runs and the tests — all through serde and the `csv` crate.
//!
//! # Example
//! ```
//! use trident::run_row::{RunRow, read_rows};
//! use trident_runtime::{Mode, Sample};
//!
//! let mut text = RunRow::header_line();
//! let sample = Sample { seq: 7, mode: Mode::Running, ..Sample::default() };
//! RunRow::from_sample(&sample).append_to(&mut text).unwrap();
//! let rows = read_rows(text.as_bytes()).unwrap();
//! assert_eq!(rows[0].seq, 7);
//! assert_eq!(rows[0].mode, Mode::Running);
//! ```

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use trident_runtime::{FaultKind, Mode, Sample};

/// One control cycle of a recorded run, in `samples.csv`'s column order. Units: metres,
/// seconds, newton-metres, radians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    /// Cycle number.
    pub seq: u64,
    /// Control time [s].
    #[serde(deserialize_with = "nan_if_null")]
    pub t: f64,
    /// The supervisor's mode.
    pub mode: Mode,
    /// Reference x [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub xd: f64,
    /// Reference y [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub yd: f64,
    /// Estimated x [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub x: f64,
    /// Estimated y [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub y: f64,
    /// Tracking error x [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub ex: f64,
    /// Tracking error y [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub ey: f64,
    /// Torque, actuator 1 [N·m].
    #[serde(deserialize_with = "nan_if_null")]
    pub tau1: f64,
    /// Torque, actuator 2 [N·m].
    #[serde(deserialize_with = "nan_if_null")]
    pub tau2: f64,
    /// Torque, actuator 3 [N·m].
    #[serde(deserialize_with = "nan_if_null")]
    pub tau3: f64,
    /// Theorem 1's V.
    #[serde(rename = "V")]
    #[serde(deserialize_with = "nan_if_null")]
    pub lyapunov: f64,
    /// Gains version.
    pub gains_version: u64,
    /// Trajectory version.
    pub trajectory_version: u64,
    /// Reference velocity x [m/s].
    #[serde(deserialize_with = "nan_if_null")]
    pub vxd: f64,
    /// Reference velocity y [m/s].
    #[serde(deserialize_with = "nan_if_null")]
    pub vyd: f64,
    /// Reference acceleration x [m/s²].
    #[serde(deserialize_with = "nan_if_null")]
    pub axd: f64,
    /// Reference acceleration y [m/s²].
    #[serde(deserialize_with = "nan_if_null")]
    pub ayd: f64,
    /// Estimated velocity x [m/s].
    #[serde(deserialize_with = "nan_if_null")]
    pub vx: f64,
    /// Estimated velocity y [m/s].
    #[serde(deserialize_with = "nan_if_null")]
    pub vy: f64,
    /// Active joint angle 1 [rad].
    #[serde(deserialize_with = "nan_if_null")]
    pub qa1: f64,
    /// Active joint angle 2 [rad].
    #[serde(deserialize_with = "nan_if_null")]
    pub qa2: f64,
    /// Active joint angle 3 [rad].
    #[serde(deserialize_with = "nan_if_null")]
    pub qa3: f64,
    /// The latched fault (`none`).
    pub fault: FaultKind,
    /// Sample flag bits.
    pub flags: u32,
    /// Period error [µs].
    #[serde(deserialize_with = "nan_if_null")]
    pub period_error_us: f64,
}

/// A number, or NaN where the source has none: JSON (the state message) writes a value that
/// is not finite as `null`; CSV writes `NaN`, which parses as it is.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The column names, in order (what the header line says).
pub const COLUMNS: [&str; 27] = [
    "seq",
    "t",
    "mode",
    "xd",
    "yd",
    "x",
    "y",
    "ex",
    "ey",
    "tau1",
    "tau2",
    "tau3",
    "V",
    "gains_version",
    "trajectory_version",
    "vxd",
    "vyd",
    "axd",
    "ayd",
    "vx",
    "vy",
    "qa1",
    "qa2",
    "qa3",
    "fault",
    "flags",
    "period_error_us",
];

/// A run's CSV could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RowError {
    /// The header is not [`COLUMNS`].
    #[error("the run's CSV header is not the recorder's (expected {expected}, got {got})")]
    Header {
        /// What the recorder writes.
        expected: String,
        /// What the file says.
        got: String,
    },
    /// A row did not parse.
    #[error("the run's CSV, line {line}: {source}")]
    Row {
        /// 1-based line number.
        line: u64,
        /// What the csv reader said.
        source: csv::Error,
    },
    /// Reading failed.
    #[error("the run's CSV: {0}")]
    Io(#[from] std::io::Error),
}

impl RunRow {
    /// The row of `s`.
    pub fn from_sample(s: &Sample) -> Self {
        Self {
            seq: s.seq,
            t: s.time_s,
            mode: s.mode,
            xd: s.reference_m.x,
            yd: s.reference_m.y,
            x: s.position_m.x,
            y: s.position_m.y,
            ex: s.error_m.x,
            ey: s.error_m.y,
            tau1: s.torque_nm[0],
            tau2: s.torque_nm[1],
            tau3: s.torque_nm[2],
            lyapunov: s.lyapunov,
            gains_version: s.gains_version,
            trajectory_version: s.trajectory_version,
            vxd: s.reference_velocity_m_s.x,
            vyd: s.reference_velocity_m_s.y,
            axd: s.reference_acceleration_m_s2.x,
            ayd: s.reference_acceleration_m_s2.y,
            vx: s.velocity_m_s.x,
            vy: s.velocity_m_s.y,
            qa1: s.joint_angles_rad[0],
            qa2: s.joint_angles_rad[1],
            qa3: s.joint_angles_rad[2],
            fault: s.fault,
            flags: s.flags,
            period_error_us: s.period_error_s * 1e6,
        }
    }

    /// Cycle `seq` of an offline experiment (`trident experiment`): the plant's true position,
    /// the joint angles that put the chains there, running, versions 1, no timing.
    pub fn from_experiment(
        seq: u64,
        s: &trident_control::experiment::RunSample,
        joint_angles_rad: Vector3<f64>,
    ) -> Self {
        Self {
            seq,
            t: s.t_s,
            mode: Mode::Running,
            xd: s.reference.position_m.x,
            yd: s.reference.position_m.y,
            x: s.position_m.x,
            y: s.position_m.y,
            ex: s.error_m.x,
            ey: s.error_m.y,
            tau1: s.torque_nm[0],
            tau2: s.torque_nm[1],
            tau3: s.torque_nm[2],
            lyapunov: s.control.lyapunov,
            gains_version: 1,
            trajectory_version: 1,
            vxd: s.reference.velocity_m_s.x,
            vyd: s.reference.velocity_m_s.y,
            axd: s.reference.acceleration_m_s2.x,
            ayd: s.reference.acceleration_m_s2.y,
            vx: s.velocity_m_s.x,
            vy: s.velocity_m_s.y,
            qa1: joint_angles_rad[0],
            qa2: joint_angles_rad[1],
            qa3: joint_angles_rad[2],
            fault: FaultKind::None,
            flags: 0,
            period_error_us: 0.0,
        }
    }

    /// The header line, with its newline.
    pub fn header_line() -> String {
        let mut line = COLUMNS.join(",");
        line.push('\n');
        line
    }

    /// Append this row as one CSV line (with its newline) to `out`.
    pub fn append_to(&self, out: &mut String) -> Result<(), csv::Error> {
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(Vec::with_capacity(256));
        w.serialize(self)?;
        let bytes = w.into_inner().map_err(|e| e.into_error())?;
        out.push_str(&String::from_utf8_lossy(&bytes));
        Ok(())
    }

    /// Reference position [m].
    pub fn reference_m(&self) -> Vector2<f64> {
        Vector2::new(self.xd, self.yd)
    }
    /// Estimated position [m].
    pub fn position_m(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }
    /// Estimated velocity [m/s].
    pub fn velocity_m_s(&self) -> Vector2<f64> {
        Vector2::new(self.vx, self.vy)
    }
    /// Tracking error [m].
    pub fn error_m(&self) -> Vector2<f64> {
        Vector2::new(self.ex, self.ey)
    }
    /// Torques [N·m].
    pub fn torque_nm(&self) -> Vector3<f64> {
        Vector3::new(self.tau1, self.tau2, self.tau3)
    }
    /// Active joint angles [rad].
    pub fn joint_angles_rad(&self) -> Vector3<f64> {
        Vector3::new(self.qa1, self.qa2, self.qa3)
    }
}

/// Every complete row of a run's CSV: a last line that a crash cut short (no newline) is not
/// a row.
pub fn read_rows(text: &[u8]) -> Result<Vec<RunRow>, RowError> {
    let complete = text
        .iter()
        .rposition(|b| *b == b'\n')
        .map_or(&text[..0], |i| &text[..=i]);
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(complete);
    let header = reader
        .headers()
        .map_err(|source| RowError::Row { line: 1, source })?;
    if header.iter().ne(COLUMNS.iter().copied()) {
        return Err(RowError::Header {
            expected: COLUMNS.join(","),
            got: header.iter().collect::<Vec<_>>().join(","),
        });
    }
    reader
        .deserialize()
        .enumerate()
        .map(|(k, row)| {
            row.map_err(|source| RowError::Row {
                line: k as u64 + 2,
                source,
            })
        })
        .collect()
}

/// [`read_rows`] of a file.
pub fn read_rows_file(path: &std::path::Path) -> Result<Vec<RunRow>, RowError> {
    read_rows(&std::fs::read(path)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u64) -> Sample {
        Sample {
            seq,
            time_s: seq as f64 * 0.002,
            mode: Mode::Running,
            fault: FaultKind::Communication,
            reference_m: Vector2::new(0.29, 0.25 + 1e-7 * seq as f64),
            error_m: Vector2::new(-1.25e-6, f64::MIN_POSITIVE),
            torque_nm: Vector3::new(1.0 / 3.0, -2.5, 29.999),
            lyapunov: 1e300,
            flags: 0b1_0010_0001,
            period_error_s: 12.5e-6,
            ..Sample::default()
        }
    }

    #[test]
    fn rows_round_trip_exactly_and_a_cut_last_line_is_dropped() {
        let mut text = RunRow::header_line();
        let rows: Vec<RunRow> = (0..50).map(|k| RunRow::from_sample(&sample(k))).collect();
        for r in &rows {
            r.append_to(&mut text).unwrap();
        }
        assert_eq!(read_rows(text.as_bytes()).unwrap(), rows);
        // A crash in the middle of the last line.
        let cut = &text.as_bytes()[..text.len() - 7];
        assert_eq!(read_rows(cut).unwrap(), rows[..49]);
    }

    #[test]
    fn serde_writes_the_columns_in_order() {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(RunRow::from_sample(&sample(0))).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(text.lines().next().unwrap(), COLUMNS.join(","));
        assert!(text.lines().nth(1).unwrap().contains(",running,"));
        assert!(text.lines().nth(1).unwrap().contains(",communication,"));
    }

    #[test]
    fn a_foreign_header_is_refused() {
        let err = read_rows(b"seq,t\n1,2\n").unwrap_err();
        assert!(err.to_string().contains("header"), "{err}");
    }
}
