//! Recorded runs as identification data: Trident's own run folders, `samples.csv` and
//! `run.mcap`, and CSV files written by any other tool in the documented column layout.
//!
//! # The column layout (a header row, comma-separated, SI units)
//! - `t` [s], `x`, `y` [m] (end-effector position, as the robot estimated it), `tau1`, `tau2`,
//!   `tau3` [N·m] (the torque commanded in that cycle): required.
//! - `qa1`, `qa2`, `qa3` [rad] (active joint angles, as the encoders read them): optional; when
//!   present they are checked against the robot description's geometry (a recording of another
//!   robot is refused).
//! - `mode`: optional; where present only rows under control (`running`, `stopping`, `enabled`,
//!   `jogging`) are used (with torque off a torque says nothing about the robot).
//!
//! Other columns are ignored, so Trident's own `samples.csv` is a file of this layout.

use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};
use trident_control::Mechanism;
use trident_control::identification::Recording;
use trident_control::kinematics::wrap_to_pi;

/// The largest median difference between the recorded joint angles and the inverse kinematics
/// of the recorded position that a recording of this robot shows [rad]: far above the
/// forward-kinematics residual of real encoders, far below what another geometry gives.
pub const GEOMETRY_TOLERANCE_RAD: f64 = 2e-3;

/// A recording read from a file, and where it came from.
#[derive(Debug, Clone)]
pub struct ReadRecording {
    /// The cycles under control.
    pub recording: Recording,
    /// The file read.
    pub file: PathBuf,
    /// Rows in the file.
    pub rows: usize,
    /// Whether the geometry was checked (the file had joint angles).
    pub geometry_checked: bool,
}

/// One row as the reader needs it.
struct Row {
    line: usize,
    t: f64,
    x: f64,
    y: f64,
    tau: [f64; 3],
    qa: Option<[f64; 3]>,
}

fn under_control(mode: &str) -> bool {
    matches!(
        mode.trim(),
        "running" | "stopping" | "enabled" | "jogging" | "Running" | "Stopping" | "Enabled"
    )
}

/// The file a path names: a run folder's `samples.csv` (or its `run.mcap` where it has no CSV),
/// or the file itself.
pub fn run_file(path: &Path) -> PathBuf {
    if path.is_dir() {
        let csv = path.join("samples.csv");
        if csv.exists() {
            csv
        } else {
            path.join("run.mcap")
        }
    } else {
        path.to_path_buf()
    }
}

/// Read `path` (a run folder, a CSV of the layout above or a Trident `run.mcap`) for
/// `mechanism`: refused with the row (and file line) of a non-finite value, refused where the
/// joint angles say the robot's geometry differs.
pub fn read_recording(path: &Path, mechanism: &Mechanism) -> Result<ReadRecording, String> {
    let file = run_file(path);
    let shown = file.display().to_string();
    let bytes = std::fs::read(&file).map_err(|e| format!("{shown}: {e}"))?;
    let rows = if crate::telemetry::mcap_run::is_mcap(&bytes) {
        let states = crate::telemetry::mcap_run::read_states(&bytes, crate::telemetry::STATE_TOPIC)
            .map_err(|e| format!("{shown}: {e}"))?;
        states
            .rows
            .iter()
            .enumerate()
            .filter(|(_, r)| {
                matches!(
                    r.mode,
                    trident_runtime::Mode::Running
                        | trident_runtime::Mode::Stopping
                        | trident_runtime::Mode::Enabled
                        | trident_runtime::Mode::Jogging
                )
            })
            .map(|(k, r)| Row {
                line: k + 1,
                t: r.t,
                x: r.x,
                y: r.y,
                tau: [r.tau1, r.tau2, r.tau3],
                qa: Some([r.qa1, r.qa2, r.qa3]),
            })
            .collect::<Vec<_>>()
    } else {
        read_csv(&bytes).map_err(|e| format!("{shown}: {e}"))?
    };
    let total = rows.len();
    let mut recording = Recording::default();
    for (k, r) in rows.iter().enumerate() {
        let values = [r.t, r.x, r.y, r.tau[0], r.tau[1], r.tau[2]];
        if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
            let name = ["t", "x", "y", "tau1", "tau2", "tau3"][bad];
            return Err(format!(
                "{shown}: row {k} (line {}) has a non-finite {name} ({}); nothing was fitted",
                r.line + 1,
                values[bad]
            ));
        }
        recording.push(
            r.t,
            Vector2::new(r.x, r.y),
            Vector2::zeros(),
            Vector3::from(r.tau),
        );
    }
    let geometry_checked = rows.iter().any(|r| r.qa.is_some());
    if geometry_checked {
        check_geometry(&rows, mechanism).map_err(|e| format!("{shown}: {e}"))?;
    }
    Ok(ReadRecording {
        recording,
        file,
        rows: total,
        geometry_checked,
    })
}

fn read_csv(bytes: &[u8]) -> Result<Vec<Row>, String> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let headers = reader.headers().map_err(|e| e.to_string())?.clone();
    let column = |name: &str| headers.iter().position(|h| h == name);
    let required = |name: &str| {
        column(name).ok_or_else(|| {
            format!(
                "no `{name}` column (the layout: t, x, y, tau1, tau2, tau3; optional qa1..qa3, mode)"
            )
        })
    };
    let (t, x, y) = (required("t")?, required("x")?, required("y")?);
    let tau = [required("tau1")?, required("tau2")?, required("tau3")?];
    let qa = match (column("qa1"), column("qa2"), column("qa3")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let mode = column("mode");
    let mut rows = Vec::new();
    for (k, record) in reader.records().enumerate() {
        let record = record.map_err(|e| format!("row {k}: {e}"))?;
        if let Some(m) = mode
            && !under_control(record.get(m).unwrap_or(""))
        {
            continue;
        }
        // An empty or unparsable cell is NaN: refused below with its row.
        let value = |i: usize| {
            record
                .get(i)
                .and_then(|s| s.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        rows.push(Row {
            line: k + 1,
            t: value(t),
            x: value(x),
            y: value(y),
            tau: tau.map(value),
            qa: qa.map(|q| q.map(value)),
        });
    }
    Ok(rows)
}

fn check_geometry(rows: &[Row], mechanism: &Mechanism) -> Result<(), String> {
    let mut differences = Vec::with_capacity(rows.len());
    let mut unreachable = 0usize;
    for r in rows {
        let Some(qa) = r.qa else { continue };
        // A joint whose angle is missing (an empty cell) is left out, not the row.
        if !qa.iter().any(|v| v.is_finite()) {
            continue;
        }
        match mechanism.poses(&Vector2::new(r.x, r.y)) {
            Ok(poses) => {
                let worst = (0..3)
                    .filter(|&i| qa[i].is_finite())
                    .map(|i| wrap_to_pi(poses[i].active_angle() - qa[i]).abs())
                    .fold(0.0, f64::max);
                differences.push(worst);
            }
            Err(_) => unreachable += 1,
        }
    }
    let checked = differences.len() + unreachable;
    if checked == 0 {
        return Ok(());
    }
    if unreachable * 10 > checked {
        return Err(format!(
            "recorded on a robot whose geometry differs from this description's: {unreachable} of \
             {checked} recorded positions are out of this robot's reach"
        ));
    }
    differences.sort_by(f64::total_cmp);
    let median = differences[differences.len() / 2];
    if median > GEOMETRY_TOLERANCE_RAD {
        return Err(format!(
            "recorded on a robot whose geometry differs from this description's: the joint angles \
             differ from this robot's inverse kinematics of the recorded positions by {median:.4} \
             rad (median; at most {GEOMETRY_TOLERANCE_RAD} rad for the same robot)"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::RobotDescription;

    fn csv_of(robot: &RobotDescription, base_shift_m: f64) -> String {
        let m = robot.mechanism();
        let mut other = robot.clone();
        other.chain[0].base_m[0] += base_shift_m;
        let recorded_on = other.mechanism();
        let mut text = String::from("t,x,y,tau1,tau2,tau3,qa1,qa2,qa3\n");
        for k in 0..200 {
            let t = k as f64 * 0.002;
            let p = Vector2::new(0.29 + 0.03 * (3.0 * t).sin(), 0.25 + 0.02 * t);
            let poses = recorded_on.poses(&p).unwrap();
            let q: Vec<f64> = poses.iter().map(|p| p.active_angle()).collect();
            text.push_str(&format!(
                "{t},{},{},0.1,0.2,0.3,{},{},{}\n",
                p.x, p.y, q[0], q[1], q[2]
            ));
        }
        let _ = m;
        text
    }

    #[test]
    fn a_csv_of_another_tool_in_the_layout_reads_and_another_geometry_is_refused() {
        let robot = RobotDescription::default_robot();
        let dir = tempfile::tempdir().unwrap();
        let same = dir.path().join("same.csv");
        std::fs::write(&same, csv_of(&robot, 0.0)).unwrap();
        let read = read_recording(&same, &robot.mechanism()).unwrap();
        assert_eq!(read.recording.len(), 200);
        assert!(read.geometry_checked);
        let other = dir.path().join("other.csv");
        std::fs::write(&other, csv_of(&robot, 0.02)).unwrap();
        let e = read_recording(&other, &robot.mechanism()).unwrap_err();
        assert!(e.contains("geometry differs"), "{e}");
    }

    #[test]
    fn a_non_finite_row_is_refused_with_its_row_and_a_missing_column_named() {
        let robot = RobotDescription::default_robot();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.csv");
        std::fs::write(
            &path,
            "t,x,y,tau1,tau2,tau3\n0,0.29,0.25,0,0,0\n0.002,0.29,NaN,0,0,0\n",
        )
        .unwrap();
        let e = read_recording(&path, &robot.mechanism()).unwrap_err();
        assert!(e.contains("row 1") && e.contains("non-finite y"), "{e}");
        std::fs::write(&path, "t,x,y,tau1,tau2\n0,0.29,0.25,0,0\n").unwrap();
        let e = read_recording(&path, &robot.mechanism()).unwrap_err();
        assert!(e.contains("`tau3`"), "{e}");
    }
}
