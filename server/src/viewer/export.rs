//! Whole recordings at once, into `.rrd` bytes: a recorded run (its `samples.csv` and manifest,
//! for `GET /api/runs/{id}/recording.rrd`) and the offline experiment's runs
//! (`trident experiment paper --rerun-save FILE`, one recording per run in one file).

use nalgebra::{Vector2, Vector3};
use rerun::sink::MemorySinkStorage;
use rerun::{RecordingStream, RecordingStreamBuilder};
use trident_control::experiment::Run;
use trident_control::kinematics::JointAngles;
use trident_control::{Mechanism, RobotDescription};

use super::ViewerError;
use super::cycles::{CycleBatch, CycleRow, LoopTiming};
use super::entities::{self, Level};
use crate::recorder::{Manifest, path_points_of};
use crate::runtime::{FaultKind, Mode};

const BATCH_CYCLES: usize = 2000;

fn err(e: impl std::fmt::Display) -> ViewerError {
    ViewerError(e.to_string())
}

fn memory_recording(
    application: &'static str,
    name: &str,
) -> Result<(RecordingStream, MemorySinkStorage), ViewerError> {
    RecordingStreamBuilder::new(application)
        .recording_name(name)
        .memory()
        .map_err(err)
}

/// The columns of a recorded run's CSV that a recording needs.
struct Columns {
    seq: usize,
    t: usize,
    mode: usize,
    fault: usize,
    x: [usize; 2],
    xd: [usize; 2],
    e: [usize; 2],
    tau: [usize; 3],
    v: usize,
    q: [usize; 3],
    gains: usize,
    trajectory: usize,
    period_error_us: usize,
    count: usize,
}

impl Columns {
    fn of(header: &str) -> Result<Self, ViewerError> {
        let names: Vec<&str> = header.split(',').collect();
        let col = |name: &str| {
            names
                .iter()
                .position(|h| *h == name)
                .ok_or_else(|| ViewerError(format!("the run's CSV has no column {name:?}")))
        };
        Ok(Self {
            seq: col("seq")?,
            t: col("t")?,
            mode: col("mode")?,
            fault: col("fault")?,
            x: [col("x")?, col("y")?],
            xd: [col("xd")?, col("yd")?],
            e: [col("ex")?, col("ey")?],
            tau: [col("tau1")?, col("tau2")?, col("tau3")?],
            v: col("V")?,
            q: [col("qa1")?, col("qa2")?, col("qa3")?],
            gains: col("gains_version")?,
            trajectory: col("trajectory_version")?,
            period_error_us: col("period_error_us")?,
            count: names.len(),
        })
    }
}

/// One parsed CSV row, with what the events need.
struct CsvRow {
    cycle: CycleRow,
    fault: FaultKind,
    gains_version: u64,
    trajectory_version: u64,
}

fn parse_row(c: &Columns, line: &str, line_no: usize) -> Result<Option<CsvRow>, ViewerError> {
    let f: Vec<&str> = line.split(',').collect();
    if f.len() < c.count {
        return Ok(None); // a row cut by a crash
    }
    let num = |i: usize| {
        f[i].parse::<f64>()
            .map_err(|e| ViewerError(format!("line {line_no}: column {i}: {e}")))
    };
    let int = |i: usize| {
        f[i].parse::<u64>()
            .map_err(|e| ViewerError(format!("line {line_no}: column {i}: {e}")))
    };
    let v2 = |i: [usize; 2]| -> Result<Vector2<f64>, ViewerError> {
        Ok(Vector2::new(num(i[0])?, num(i[1])?))
    };
    let v3 = |i: [usize; 3]| -> Result<Vector3<f64>, ViewerError> {
        Ok(Vector3::new(num(i[0])?, num(i[1])?, num(i[2])?))
    };
    let mode = Mode::from_name(f[c.mode])
        .ok_or_else(|| ViewerError(format!("line {line_no}: unknown mode {:?}", f[c.mode])))?;
    Ok(Some(CsvRow {
        cycle: CycleRow {
            seq: int(c.seq)?,
            time_s: num(c.t)?,
            mode,
            position_m: v2(c.x)?,
            reference_m: v2(c.xd)?,
            error_m: v2(c.e)?,
            torque_nm: v3(c.tau)?,
            lyapunov: num(c.v)?,
            joint_angles_rad: v3(c.q)?,
            timing: Some(LoopTiming {
                period_error_s: num(c.period_error_us)? * 1e-6,
                compute_s: f64::NAN,
            }),
        },
        fault: FaultKind::from_name(f[c.fault]).unwrap_or_default(),
        gains_version: int(c.gains)?,
        trajectory_version: int(c.trajectory)?,
    }))
}

/// A recorded run as `.rrd` bytes: every row of its CSV as one cycle, its paths when their
/// trajectory comes into use, and as events the mode changes, faults and gains changes the rows
/// show.
pub fn run_to_rrd(
    robot: &RobotDescription,
    outline_m: &[[f64; 2]],
    manifest: &Manifest,
    csv: &str,
) -> Result<Vec<u8>, ViewerError> {
    let mechanism = Mechanism::from_description(robot);
    let (rec, storage) = memory_recording("trident", &manifest.id)?;
    entities::log_static_layout(&rec, &mechanism, outline_m).map_err(err)?;
    let mut lines = csv.lines();
    let columns = Columns::of(lines.next().ok_or_else(|| err("the run's CSV is empty"))?)?;
    let mut batch = CycleBatch::new(mechanism, BATCH_CYCLES);
    let mut previous: Option<CsvRow> = None;
    for (k, line) in lines.enumerate() {
        let Some(row) = parse_row(&columns, line, k + 2)? else {
            continue;
        };
        let c = &row.cycle;
        let (mode_before, gains_before, trajectory_before) =
            previous.as_ref().map_or((None, 0, 0), |p| {
                (Some(p.cycle.mode), p.gains_version, p.trajectory_version)
            });
        if mode_before != Some(c.mode) || gains_before != row.gains_version {
            entities::set_cycle(&rec, c.seq, c.time_s);
        }
        if mode_before != Some(c.mode) {
            let text = match (mode_before, row.fault) {
                (None, _) => format!("run {} starts in mode {}", manifest.id, c.mode.name()),
                (Some(from), FaultKind::None) => {
                    format!("mode {} → {}", from.name(), c.mode.name())
                }
                (Some(from), fault) => {
                    format!(
                        "mode {} → {} (fault {})",
                        from.name(),
                        c.mode.name(),
                        fault.name()
                    )
                }
            };
            let level = entities::mode_level(c.mode);
            entities::log_event(&rec, level, &text).map_err(err)?;
        }
        if gains_before != row.gains_version
            && let Some(gains) = manifest.gains.get(&row.gains_version)
        {
            let text = entities::gains_text(row.gains_version, gains);
            entities::log_event(&rec, Level::Info, &text).map_err(err)?;
        }
        if trajectory_before != row.trajectory_version
            && let Some(path) = manifest
                .trajectories
                .get(&row.trajectory_version)
                .and_then(|body| path_points_of(body, 400))
        {
            entities::set_cycle(&rec, c.seq, c.time_s);
            entities::log_path(&rec, &path).map_err(err)?;
        }
        batch.push(c);
        if batch.is_full() {
            batch.send(&rec).map_err(err)?;
        }
        previous = Some(row);
    }
    batch.send(&rec).map_err(err)?;
    // The storage flushes its recording before it encodes.
    storage.drain_as_bytes().map_err(err)
}

/// The offline experiment's runs as one `.rrd` file's bytes: one recording per run (named like
/// `circle · nct-p1`, same entities), so the viewer switches between them.
pub fn experiment_to_rrd(
    robot: &RobotDescription,
    outline_m: &[[f64; 2]],
    runs: &[(String, &Run)],
) -> Result<Vec<u8>, ViewerError> {
    let mechanism = Mechanism::from_description(robot);
    let mut storages = Vec::with_capacity(runs.len());
    for (name, run) in runs {
        let (rec, storage) = memory_recording("trident-experiment", name)?;
        entities::log_static_layout(&rec, &mechanism, outline_m).map_err(err)?;
        let path: Vec<[f64; 2]> = run
            .samples
            .iter()
            .map(|s| [s.reference.position_m.x, s.reference.position_m.y])
            .collect();
        entities::set_cycle(&rec, 0, run.samples.first().map_or(0.0, |s| s.t_s));
        entities::log_path(&rec, &path).map_err(err)?;
        entities::log_event(
            &rec,
            Level::Info,
            &format!(
                "{name}: RMS error {:.4} / {:.4} mm, peak torque {:.2} / {:.2} / {:.2} N·m",
                run.metrics.rms_error_m[0] * 1e3,
                run.metrics.rms_error_m[1] * 1e3,
                run.metrics.peak_torque_nm[0],
                run.metrics.peak_torque_nm[1],
                run.metrics.peak_torque_nm[2]
            ),
        )
        .map_err(err)?;
        let mut batch = CycleBatch::new(mechanism, BATCH_CYCLES);
        let mut angles: Option<JointAngles> = None;
        for (k, s) in run.samples.iter().enumerate() {
            // The experiment keeps the plant's true position; the chains follow from it.
            angles = mechanism
                .joint_angles(&s.position_m, angles.as_ref())
                .ok()
                .or(angles);
            batch.push(&CycleRow {
                seq: k as u64,
                time_s: s.t_s,
                mode: Mode::Running,
                position_m: s.position_m,
                reference_m: s.reference.position_m,
                error_m: s.error_m,
                torque_nm: s.torque_nm,
                lyapunov: s.control.lyapunov,
                joint_angles_rad: angles.map_or(Vector3::zeros(), |a| a.active_rad),
                timing: None,
            });
            if batch.is_full() {
                batch.send(&rec).map_err(err)?;
            }
        }
        batch.send(&rec).map_err(err)?;
        storages.push(storage);
    }
    let refs: Vec<&MemorySinkStorage> = storages.iter().collect();
    MemorySinkStorage::concat_memory_sinks_as_bytes(&refs).map_err(err)
}
