//! What goes into the station's event log ([`EventLog`]) and how it reads: the loop's own
//! events as the event follower sees them (mode changes, faults in engineering terms,
//! trajectories that ran to their end), and what callers did, with who — gain changes from and
//! to per gain, trajectories loaded, the supervisor's commands, resets, the lease, jobs — and
//! the server starting and stopping. The recorder logs the runs itself.
//!
//! Each entry is a kind, who (a name, never a lease id), one line of text and its details as
//! data. Nothing here runs on the loop's thread.

use serde_json::{Value, json};
use trident_control::ControllerGains;
use trident_control::preview::Preview;
use trident_runtime::{DriveMonitor, Event, EventKind, FaultKind, Mode};

use super::Station;
use super::jobs::{JobState, JobView};
use crate::recording::{EventLog, Registry};
use crate::requests::{ControllerBody, TrajectoryBody};
use crate::telemetry::FaultFacts;

/// A gain set as a map of gain name → values (the request form's `gains` object).
fn gain_map(gains: &ControllerGains) -> serde_json::Map<String, Value> {
    match serde_json::to_value(ControllerBody::from_gains(gains)) {
        Ok(Value::Object(mut body)) => match body.remove("gains") {
            Some(Value::Object(map)) => map,
            _ => serde_json::Map::new(),
        },
        _ => serde_json::Map::new(),
    }
}

/// A gain's values for a human: one number when every axis has it, else the list
/// (`20000`, `[1.5, 2]`).
fn gain_text(v: &Value) -> String {
    let number = |x: &Value| x.as_f64().map_or_else(|| x.to_string(), |f| f.to_string());
    match v {
        Value::Array(items) if !items.is_empty() && items.iter().all(|x| *x == items[0]) => {
            number(&items[0])
        }
        Value::Array(items) => format!(
            "[{}]",
            items.iter().map(number).collect::<Vec<_>>().join(", ")
        ),
        Value::Null => "—".to_string(),
        other => number(other),
    }
}

/// The entry of a gain change from `from` (version and gains; `None`: unknown) to `to`: its
/// text and details (`changes`: each gain that differs, from → to).
pub fn gains_change(
    who: &str,
    from: Option<(u64, &ControllerGains)>,
    to_version: u64,
    to: &ControllerGains,
) -> (String, Value) {
    let new = gain_map(to);
    let old = from.map(|(_, g)| gain_map(g)).unwrap_or_default();
    let same_law = from.is_some_and(|(_, g)| g.kind() == to.kind());
    let mut names: Vec<&String> = new.keys().chain(old.keys()).collect();
    names.sort();
    names.dedup();
    let changes: Vec<Value> = names
        .into_iter()
        .filter(|n| old.get(*n) != new.get(*n))
        .map(|n| {
            json!({
                "gain": n,
                "from": old.get(n).cloned().unwrap_or(Value::Null),
                "to": new.get(n).cloned().unwrap_or(Value::Null),
            })
        })
        .collect();
    let law = to.kind().name().to_uppercase();
    let from_text = match from {
        Some((v, g)) => format!("{} v{v}", g.kind().name().to_uppercase()),
        None => "unknown gains".to_string(),
    };
    let listed: Vec<String> = changes
        .iter()
        .map(|c| {
            if same_law {
                format!(
                    "{} {} → {}",
                    c["gain"].as_str().unwrap_or_default(),
                    gain_text(&c["from"]),
                    gain_text(&c["to"])
                )
            } else {
                format!(
                    "{} {}",
                    c["gain"].as_str().unwrap_or_default(),
                    gain_text(&c["to"])
                )
            }
        })
        .collect();
    let what = if listed.is_empty() {
        "the same values".to_string()
    } else {
        listed.join(", ")
    };
    let text = format!("{who} changed the gains: {from_text} → {law} v{to_version}: {what}");
    let details = json!({
        "version": to_version,
        "controller": to.kind().name(),
        "from_version": from.map(|(v, _)| v),
        "from_controller": from.map(|(_, g)| g.kind().name()),
        "changes": changes,
        "gains": new,
        "from_gains": from.map(|(_, g)| Value::Object(gain_map(g))),
    });
    (text, details)
}

/// The entry of one of the loop's events: its kind, text and details; `None` for those the
/// log takes from their callers instead (gains and trajectories: who and what changed) and the
/// empty record.
pub fn loop_entry(
    e: &Event,
    registry: &Registry,
    drive: &DriveMonitor,
) -> Option<(&'static str, String, Value)> {
    Some(match e.kind {
        EventKind::ModeChanged { from, to } => (
            "mode-changed",
            format!("mode {} → {}", from.name(), to.name()),
            json!({"from": from.name(), "to": to.name(), "loop_time_s": e.time_s}),
        ),
        EventKind::Fault { .. } => {
            let fault = FaultFacts::of(&e.kind)?;
            let kind = fault.kind;
            let text = fault.text_with(|k, d| drive.describe_fault(k, d));
            let finite = |x: f64| x.is_finite().then_some(x);
            (
                "fault",
                format!(
                    "fault {}: {text}; {}",
                    kind.name(),
                    FaultKind::reaction_text(fault.controlled_stop)
                ),
                json!({
                    "fault": kind.name(),
                    "detail": text,
                    "value": finite(fault.detail),
                    "value_meaning": kind.detail_meaning(),
                    "limit": finite(fault.limit),
                    "held_s": fault.duration_s,
                    "which": fault.which,
                    "controller": fault.controller.name(),
                    "gains_version": fault.gains_version,
                    "controlled_stop": fault.controlled_stop,
                    "reaction": FaultKind::reaction_text(fault.controlled_stop),
                    "remedy": drive.fault_remedy(kind, fault.detail),
                    "loop_time_s": e.time_s,
                }),
            )
        }
        EventKind::TrajectoryDone { version } => {
            let kind = registry
                .trajectories
                .lock()
                .ok()
                .and_then(|t| t.get(&version).map(|r| r.request.name()));
            (
                "trajectory-done",
                format!(
                    "{} v{version} ran to its end",
                    kind.unwrap_or("the trajectory")
                ),
                json!({"version": version, "trajectory": kind, "loop_time_s": e.time_s}),
            )
        }
        EventKind::None | EventKind::GainsChanged { .. } | EventKind::TrajectoryLoaded { .. } => {
            return None;
        }
    })
}

/// The entry of a job that ended: its text and details.
pub fn job_ended(job: &JobView) -> (String, Value) {
    let state = match job.state {
        JobState::Done => "done",
        JobState::Failed => "failed",
        JobState::Cancelled => "cancelled",
        JobState::Queued => "queued",
        JobState::Running => "running",
    };
    let why = job
        .error
        .as_ref()
        .map_or_else(String::new, |e| format!(": {}", e.message));
    (
        format!("job {} ({}) {state}{why}", job.id, job.kind.name()),
        json!({
            "id": job.id,
            "job": job.kind.name(),
            "state": state,
            "error": job.error,
            "started_unix_ms": job.started_unix_ms,
            "finished_unix_ms": job.finished_unix_ms,
        }),
    )
}

/// The log's entry for the server starting on `station`'s robot and controller.
pub(super) fn server_started(log: &EventLog, robot: &str, drive: &str, gains: &ControllerGains) {
    log.record(
        "server-started",
        None,
        format!(
            "server {} started: {robot} on the {drive} drive, {} gains v1",
            env!("CARGO_PKG_VERSION"),
            gains.kind().name().to_uppercase()
        ),
        json!({
            "version": env!("CARGO_PKG_VERSION"),
            "robot": robot,
            "drive": drive,
            "controller": gains.kind().name(),
            "gains_version": 1,
            "gains": gain_map(gains),
        }),
    );
}

impl Station {
    /// Log an event of `kind` by `who` (a name; `None`: the robot or the server itself); its
    /// `seq`.
    pub fn log_event(&self, kind: &str, who: Option<&str>, text: String, details: Value) -> u64 {
        self.event_log.record(kind, who, text, details)
    }

    /// Log that `who` replaced the gains in effect (`from`, when known) with `to` as version
    /// `to_version`.
    pub fn log_gains_changed(
        &self,
        who: &str,
        from: Option<(u64, &ControllerGains)>,
        to_version: u64,
        to: &ControllerGains,
    ) {
        let (text, details) = gains_change(who, from, to_version, to);
        self.log_event("gains-changed", Some(who), text, details);
    }

    /// Log that `who` loaded `body` as trajectory `version` (`shown`: its preview; `approach_m`:
    /// the approach move's length, if any).
    pub fn log_trajectory_loaded(
        &self,
        who: &str,
        version: u64,
        body: &TrajectoryBody,
        shown: &Preview,
        approach_m: Option<f64>,
    ) {
        let approach = approach_m.map_or_else(
            || "no approach".to_string(),
            |m| format!("approach {:.1} cm", m * 100.0),
        );
        self.log_event(
            "trajectory-loaded",
            Some(who),
            format!(
                "{who} loaded {} as trajectory v{version}: {:.2} s, peak {:.3} m/s, {approach}",
                body.name(),
                shown.duration_s,
                shown.peak_speed_m_s
            ),
            json!({
                "version": version,
                "trajectory": body.name(),
                "request": body,
                "duration_s": shown.duration_s,
                "approach_s": shown.approach_s,
                "approach_m": approach_m,
                "start_m": shown.start_m,
                "end_m": shown.end_m,
                "peak_speed_m_s": shown.peak_speed_m_s,
                "peak_torque_nm": shown.peak_torque_nm,
            }),
        );
    }

    /// Log a supervisor command (`enable`, `disable`, `start`, `stop`, `estop`, `reset`) by
    /// `who`, with the mode it found and anything else in `details`.
    pub fn log_command(&self, command: &str, who: &str, mode: Option<Mode>, details: Value) {
        let words = match command {
            "enable" => "enabled the robot",
            "disable" => "disabled the robot",
            "start" => "started the motion",
            "stop" => "stopped the robot",
            "estop" => "e-stopped the robot",
            "reset" => "reset the fault",
            other => other,
        };
        let mut details = match details {
            Value::Object(map) => map,
            _ => serde_json::Map::new(),
        };
        details.insert("mode".into(), json!(mode.map(Mode::name)));
        self.log_event(
            command,
            Some(who),
            format!(
                "{who} {words}{}",
                mode.map_or_else(String::new, |m| format!(" (in {})", m.name()))
            ),
            Value::Object(details),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gain_change_says_who_and_each_gain_from_and_to() {
        let from = ControllerGains::NCT_PAPER_1;
        let mut to = from;
        if let ControllerGains::Nct(axes) = &mut to {
            for a in axes.iter_mut() {
                a.kp *= 2.0;
            }
        }
        let (text, details) = gains_change("Ada", Some((3, &from)), 4, &to);
        assert!(
            text.starts_with("Ada changed the gains: NCT v3 → NCT v4: kp "),
            "{text}"
        );
        let changes = details["changes"].as_array().unwrap();
        assert_eq!(changes.len(), 1, "{details}");
        assert_eq!(changes[0]["gain"], "kp");
        assert_eq!(
            changes[0]["to"][0].as_f64().unwrap(),
            2.0 * changes[0]["from"][0].as_f64().unwrap()
        );
        assert_eq!(details["from_version"], 3);
        assert_eq!(details["controller"], "nct");
        // Another law: its gains, and where it came from.
        let (text, details) = gains_change("Bob", Some((4, &to)), 5, &ControllerGains::CT_PAPER);
        assert!(
            text.starts_with("Bob changed the gains: NCT v4 → CT v5: "),
            "{text}"
        );
        assert_eq!(details["from_controller"], "nct");
    }
}
