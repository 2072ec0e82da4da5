//! The replay: a run's recorded cycles through a [`Replica`] of the loop, every sample compared
//! with the recorded one bit for bit.

use std::path::Path;

use serde::Serialize;
use trident_runtime::ring::Record;
use trident_runtime::{Mode, Replica, Sample};

use super::record::{RecordError, RunRecord};
use crate::recording::{EndKind, Manifest};
use crate::run_row::RunRow;
use crate::telemetry::loop_record::Build;

/// The first field whose value differs.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Mismatch {
    /// The cycle (its sample's sequence number).
    pub cycle: u64,
    /// The field (`torque_nm[1]`, `mode`, …).
    pub field: String,
    /// Its recorded value.
    pub recorded: serde_json::Value,
    /// Its replayed value.
    pub replayed: serde_json::Value,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ReplayReport {
    /// The run.
    pub run: String,
    /// Cycles replayed.
    pub cycles: u64,
    /// Cycles whose sample differs from the recorded one.
    pub mismatches: u64,
    /// The first of them.
    pub first_mismatch: Option<Mismatch>,
    /// The run was recorded by this build (version and commit).
    pub build_matches: bool,
    /// The recording ends before the run did (a crash cut it): replayed to its last whole
    /// cycle.
    pub truncated: bool,
    /// The run's first cycle.
    pub first_cycle: u64,
    /// What the replay wants the reader to know (another build, a truncated file).
    pub warnings: Vec<String>,
}

/// The names of a sample's words ([`Sample`]'s record layout); word 3 packs four fields.
const WORD_FIELDS: [&str; 33] = [
    "seq",
    "time_s",
    "timestamp_ns",
    "mode",
    "gains_version",
    "trajectory_version",
    "trajectory_time_s",
    "reference_m[0]",
    "reference_m[1]",
    "reference_velocity_m_s[0]",
    "reference_velocity_m_s[1]",
    "reference_acceleration_m_s2[0]",
    "reference_acceleration_m_s2[1]",
    "position_m[0]",
    "position_m[1]",
    "velocity_m_s[0]",
    "velocity_m_s[1]",
    "error_m[0]",
    "error_m[1]",
    "error_rate_m_s[0]",
    "error_rate_m_s[1]",
    "torque_nm[0]",
    "torque_nm[1]",
    "torque_nm[2]",
    "lyapunov",
    "joint_angles_rad[0]",
    "joint_angles_rad[1]",
    "joint_angles_rad[2]",
    "joint_rates_rad_s[0]",
    "joint_rates_rad_s[1]",
    "joint_rates_rad_s[2]",
    "period_error_s",
    "compute_s",
];

fn number(x: f64) -> serde_json::Value {
    serde_json::Number::from_f64(x)
        .map(serde_json::Value::Number)
        .unwrap_or_else(|| serde_json::Value::String(x.to_string()))
}

/// The first field where `replayed` differs from `recorded`, bit for bit.
pub fn first_difference(recorded: &Sample, replayed: &Sample) -> Option<Mismatch> {
    let (a, b) = (recorded.to_words(), replayed.to_words());
    let k = (0..Sample::WORDS).find(|&k| a[k] != b[k])?;
    let (field, ra, rb) = match k {
        3 => {
            if recorded.mode != replayed.mode {
                (
                    "mode",
                    recorded.mode.name().into(),
                    replayed.mode.name().into(),
                )
            } else if recorded.fault != replayed.fault {
                (
                    "fault",
                    recorded.fault.name().into(),
                    replayed.fault.name().into(),
                )
            } else if recorded.controller != replayed.controller {
                (
                    "controller",
                    recorded.controller.name().into(),
                    replayed.controller.name().into(),
                )
            } else {
                ("flags", recorded.flags.into(), replayed.flags.into())
            }
        }
        0 | 2 | 4 | 5 => (WORD_FIELDS[k], a[k].into(), b[k].into()),
        _ => (
            WORD_FIELDS[k],
            number(f64::from_bits(a[k])),
            number(f64::from_bits(b[k])),
        ),
    };
    Some(Mismatch {
        cycle: recorded.seq,
        field: field.into(),
        recorded: ra,
        replayed: rb,
    })
}

/// Replay `record` (run `run`) through the loop, up to cycle `until` (a sample's sequence
/// number, inclusive) when given; `each` sees every replayed sample. `truncated`: the run's
/// manifest says it was cut short (a crash) even where its file now reads whole (recovered).
pub fn replay(
    record: &RunRecord,
    run: &str,
    until: Option<u64>,
    truncated: bool,
    mut each: impl FnMut(&Sample),
) -> Result<ReplayReport, RecordError> {
    let mut replica = Replica::new(record.loop_state.clone());
    let mut report = ReplayReport {
        run: run.into(),
        cycles: 0,
        mismatches: 0,
        first_mismatch: None,
        build_matches: record.header.build == Build::this(),
        truncated: truncated || record.cut_short.is_some(),
        first_cycle: record.header.first_cycle,
        warnings: Vec::new(),
    };
    if !report.build_matches {
        let b = &record.header.build;
        report.warnings.push(format!(
            "recorded by trident {} ({}), replayed by {} ({}): a difference may be the build's",
            b.version,
            b.commit,
            Build::this().version,
            Build::this().commit
        ));
    }
    if report.truncated {
        report.warnings.push(
            "the recording was cut short (the server was killed): replayed up to its last whole cycle"
                .into(),
        );
    }
    for cycle in &record.cycles {
        if until.is_some_and(|u| cycle.input.cycle > u) {
            break;
        }
        let stepped = replica
            .step(
                &cycle.input,
                &mut |c| record.payloads.get(&c.ticket).cloned(),
                None,
            )
            .map_err(|e| RecordError::Format(format!("run {run}: {e}")))?;
        report.cycles += 1;
        let calls = || {
            stepped
                .calls_differ(&cycle.input)
                .map(|(field, recorded, replayed)| Mismatch {
                    cycle: cycle.input.cycle,
                    field: field.into(),
                    recorded: recorded.into(),
                    replayed: replayed.into(),
                })
        };
        if let Some(m) = first_difference(&cycle.sample, &stepped.sample).or_else(calls) {
            report.mismatches += 1;
            report.first_mismatch.get_or_insert(m);
        }
        each(&stepped.sample);
    }
    Ok(report)
}

/// Write replayed samples as a run's CSV (the `samples.csv` schema) to `path`.
pub fn write_csv(path: &Path, samples: &[Sample]) -> std::io::Result<()> {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_path(path)?;
    w.write_record(crate::run_row::COLUMNS)?;
    for s in samples {
        w.serialize(RunRow::from_sample(s))
            .map_err(std::io::Error::other)?;
    }
    w.flush()
}

/// The mode of a loop state, for what a what-if starts from.
pub(crate) fn torque_on(mode: Mode) -> bool {
    mode.is_controlled() || mode == Mode::Enabling
}

/// Whether the manifest says the run was cut short (a crash), its file since recovered.
pub fn cut_by_crash(manifest: Option<&Manifest>) -> bool {
    manifest.is_some_and(|m| {
        m.header.end_kind == EndKind::Interrupted
            || m.header.status == "interrupted"
            || m.header.status == "recording"
            || m.mcap_recovered.is_some()
    })
}

/// Why a what-if's run is not replayed: it is a re-simulation, recorded without a replay
/// record of its own.
pub fn derived_text(run: &str, origin: &str) -> String {
    format!(
        "run {run} is a what-if of run {origin}: a re-simulation, recorded without a replay record of its own; replay {origin}, or run the what-if again"
    )
}
