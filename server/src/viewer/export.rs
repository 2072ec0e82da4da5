//! Whole recordings at once, into `.rrd` bytes: a recorded run (its `samples.csv` and manifest,
//! for `GET /api/runs/{id}/recording.rrd`) and the offline experiment's runs
//! (`trident experiment paper --rerun-save FILE`, one recording per run in one file).

use nalgebra::Vector3;
use rerun::sink::MemorySinkStorage;
use rerun::{RecordingStream, RecordingStreamBuilder};
use trident_control::RobotDescription;
use trident_control::experiment::Run;
use trident_control::kinematics::JointAngles;

use super::ViewerError;
use super::cycles::{CycleBatch, CycleRow, LoopTiming};
use super::entities::{self, Level};
use crate::recording::{Manifest, request_points};
use crate::run_row::RunRow;
use trident_runtime::{FaultKind, Mode};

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

/// A run's row as a cycle of the recording.
fn cycle_of(r: &RunRow) -> CycleRow {
    CycleRow {
        seq: r.seq,
        time_s: r.t,
        mode: r.mode,
        position_m: r.position_m(),
        reference_m: r.reference_m(),
        error_m: r.error_m(),
        torque_nm: r.torque_nm(),
        lyapunov: r.lyapunov,
        joint_angles_rad: r.joint_angles_rad(),
        timing: Some(LoopTiming {
            period_error_s: r.period_error_us * 1e-6,
            compute_s: f64::NAN,
        }),
    }
}

/// A recorded run as `.rrd` bytes: every row of its CSV as one cycle, its paths when their
/// trajectory comes into use, and as events the mode changes, faults and gains changes the rows
/// show.
pub fn run_to_rrd(
    robot: &RobotDescription,
    outline_m: &[[f64; 2]],
    manifest: &Manifest,
    rows: &[RunRow],
) -> Result<Vec<u8>, ViewerError> {
    let mechanism = robot.mechanism();
    let (rec, storage) = memory_recording("trident", &manifest.header.id)?;
    entities::log_static_layout(&rec, &mechanism, outline_m).map_err(err)?;
    let mut batch = CycleBatch::new(mechanism, BATCH_CYCLES);
    let mut previous: Option<&RunRow> = None;
    for row in rows {
        let c = &cycle_of(row);
        let (mode_before, gains_before, trajectory_before) = previous.map_or((None, 0, 0), |p| {
            (Some(p.mode), p.gains_version, p.trajectory_version)
        });
        if mode_before != Some(c.mode) || gains_before != row.gains_version {
            entities::set_cycle(&rec, c.seq, c.time_s);
        }
        if mode_before != Some(c.mode) {
            let text = match (mode_before, row.fault) {
                (None, _) => format!(
                    "run {} starts in mode {}",
                    manifest.header.id,
                    c.mode.name()
                ),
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
                .and_then(|request| request_points(request, 400))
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
    let mechanism = robot.mechanism();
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
