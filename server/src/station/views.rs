//! The robot as the API and the fleet show it: the robot ([`robot_view`]), the controller
//! ([`controller_view`]), a page of runs ([`runs_page`]), the drive ([`drive_view`]), an event
//! ([`event_json`]), and what a refused runtime command means ([`command_refusal`]) in the
//! station's own terms (a stable code, the words, and what kind of refusal it is, which the
//! HTTP side turns into a status and the fleet bus reports).
//!
//! Each function takes the services it reads (the runtime, the registry, the run index, the
//! configuration); [`Station`](super::Station) offers them over its own services. Nothing here
//! speaks HTTP: the bodies are plain serializable types that the API documents.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::{Value, json};
use trident_control::{ControllerGains, ControllerKind, RobotDescription};
use trident_runtime::{
    AxisStatus, CommandError, DriveMonitor, Event, EventKind, FaultKind, Refusal, RuntimeHandle,
};
use utoipa::ToSchema;

use crate::config::ServerConfig;
use crate::recording::{Registry, RunEntry, RunHeader, RunIndex, RunSummary};
use crate::requests::{ControllerBody, gain_bounds};

/// The drive as `/api/state` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct DriveView {
    /// `sim` or `ethercat`.
    pub kind: String,
    /// What the drive is.
    pub name: String,
    /// What it reported at start-up, a line each.
    pub details: Vec<String>,
    /// The three axes in bus order.
    pub axes: Vec<trident_runtime::AxisStatus>,
    /// Frames, working-counter errors, lost frames and exchange times (EtherCAT only).
    pub bus: Option<trident_runtime::BusSnapshot>,
    /// Where the latched fault comes from, for a human: the axis, its CiA 402 state and code
    /// (null without a drive-related fault).
    pub fault_detail: Option<String>,
}

/// `GET /api/robot`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RobotResponse {
    /// The robot's name.
    pub name: String,
    /// Home position [m].
    pub home_m: [f64; 2],
    /// The three chains as the robot description gives them (base, link lengths [m], working
    /// mode).
    #[schema(value_type = Vec<Object>)]
    pub chains: serde_json::Value,
    /// The description's limits (torque [N·m], joint speed, margins).
    #[schema(value_type = Object)]
    pub limits: serde_json::Value,
    /// The outline of the region that keeps the singularity margins [m].
    pub workspace_outline_m: Vec<[f64; 2]>,
    /// The fastest jog the server accepts (`[runtime.jog] max_speed_m_s`) [m/s].
    pub jog_max_speed_m_s: f64,
    /// The control loop's period [s].
    pub period_s: f64,
}

/// The safety limits in effect (`GET /api/alarms`' `limits`): what the supervisor trips on,
/// the stop it makes, and the reaction to each fault — `[runtime.limits]`, `[runtime.stop]`
/// and `[runtime.reactions]` as the loop runs them, with the torque limit and the margins
/// resolved against the robot and the drive.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ActiveLimits {
    /// The control period [s].
    pub period_s: f64,
    /// Following-error window: |error| above it for `following_error_timeout_s` faults [m].
    pub following_error_m: f64,
    /// How long the error may stay outside its window [s].
    pub following_error_timeout_s: f64,
    /// Highest active joint speed [rad/s].
    pub max_joint_speed_rad_s: f64,
    /// The torque the controllers clamp at: the smallest of the configured limit, the robot's
    /// and the drive's [N·m].
    pub torque_limit_nm: f64,
    /// The robot description's torque limit [N·m].
    pub robot_torque_limit_nm: f64,
    /// How long the torque may stay saturated at its limit [s].
    pub torque_saturation_timeout_s: f64,
    /// Oldest drive feedback accepted [s].
    pub feedback_watchdog_s: f64,
    /// The serial-singularity margin the supervisor trips on: min |sin θb| over the chains
    /// (the robot's path margin × `margin_fraction`) [-].
    pub min_sin_passive: f64,
    /// The parallel-singularity margin the supervisor trips on: σmin(U) (the robot's path
    /// margin × `margin_fraction`) [-].
    pub min_sigma_u: f64,
    /// The serial-singularity margin paths are planned and checked with [-].
    pub path_min_sin_passive: f64,
    /// The parallel-singularity margin paths are planned and checked with [-].
    pub path_min_sigma_u: f64,
    /// The supervisor's margins as a fraction of the path margins [-].
    pub margin_fraction: f64,
    /// Consecutive overruns tolerated before the overrun fault.
    pub max_consecutive_overruns: u32,
    /// Failed drive exchanges in a row before the communication fault.
    pub max_consecutive_drive_errors: u32,
    /// How long the drive may take to report enabled [s].
    pub enable_timeout_s: f64,
    /// A controlled stop must reach standstill within this [s].
    pub stop_time_limit_s: f64,
    /// Peak deceleration of a controlled stop along the path [m/s²].
    pub stop_deceleration_m_s2: f64,
    /// Peak jerk of a controlled stop [m/s³].
    pub stop_jerk_m_s3: f64,
    /// Below this speed the robot counts as standing still [m/s].
    pub standstill_speed_m_s: f64,
    /// The fastest jog [m/s].
    pub jog_max_speed_m_s: f64,
    /// How the robot goes down on each configurable fault, by fault kind
    /// (`following-error`: `stop-then-torque-off` or `torque-off`, …); the others (drive,
    /// non-finite, stale feedback, communication) always take torque off at once.
    pub reactions: BTreeMap<String, String>,
}

/// The limits `runtime` runs with (see [`ActiveLimits`]).
pub fn limits_view(runtime: &RuntimeHandle, robot: &RobotDescription) -> ActiveLimits {
    let config = runtime.config();
    let (limits, stop) = (config.limits, config.stop);
    let margins = runtime.model().margins;
    let reaction = |r| {
        serde_json::to_value(r)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default()
    };
    let reactions = [
        (FaultKind::FollowingError, config.reactions.following_error),
        (FaultKind::JointSpeed, config.reactions.joint_speed),
        (FaultKind::TorqueLimit, config.reactions.torque_limit),
        (FaultKind::Workspace, config.reactions.workspace),
        (FaultKind::Overruns, config.reactions.overruns),
    ]
    .into_iter()
    .map(|(k, r)| (k.name().to_string(), reaction(r)))
    .collect();
    ActiveLimits {
        period_s: config.period_s,
        following_error_m: limits.following_error_m,
        following_error_timeout_s: limits.following_error_timeout_s,
        max_joint_speed_rad_s: limits.max_joint_speed_rad_s,
        torque_limit_nm: runtime.torque_limit_nm(),
        robot_torque_limit_nm: robot.limits.torque_nm,
        torque_saturation_timeout_s: limits.torque_saturation_timeout_s,
        feedback_watchdog_s: limits.feedback_watchdog_s,
        min_sin_passive: margins.min_sin_passive * limits.margin_fraction,
        min_sigma_u: margins.sigma_min_u * limits.margin_fraction,
        path_min_sin_passive: margins.min_sin_passive,
        path_min_sigma_u: margins.sigma_min_u,
        margin_fraction: limits.margin_fraction,
        max_consecutive_overruns: limits.max_consecutive_overruns,
        max_consecutive_drive_errors: limits.max_consecutive_drive_errors,
        enable_timeout_s: limits.enable_timeout_s,
        stop_time_limit_s: stop.time_limit_s,
        stop_deceleration_m_s2: stop.deceleration_m_s2,
        stop_jerk_m_s3: stop.jerk_m_s3,
        standstill_speed_m_s: stop.standstill_speed_m_s,
        jog_max_speed_m_s: config.jog.max_speed_m_s,
        reactions,
    }
}

/// A gain's allowed range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct GainBound {
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

/// One control law the server offers.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ControllerKindInfo {
    /// Its name.
    pub kind: String,
    /// Its default gains, in the body form `PUT /api/controller` takes.
    pub default: ControllerBody,
    /// Every gain's bounds, by name.
    pub bounds: BTreeMap<String, GainBound>,
}

/// The controller in effect (`GET`, and the answer to `PUT /api/controller`).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ControllerResponse {
    /// Law and gains.
    #[serde(flatten)]
    pub controller: ControllerBody,
    /// The gains version.
    pub version: u64,
    /// Every law with its default gains and bounds (`GET` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kinds: Option<Vec<ControllerKindInfo>>,
}

impl ControllerResponse {
    /// `gains` as version `version`.
    pub fn new(gains: &ControllerGains, version: u64) -> Self {
        Self {
            controller: ControllerBody::from_gains(gains),
            version,
            kinds: None,
        }
    }
}

/// A run in the list.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RunListItem {
    /// The run's id, status, start and end, and why it is not whole if it is not.
    #[serde(flatten)]
    pub header: RunHeader,
    /// Samples written.
    pub samples: u64,
    /// Samples lost.
    pub dropped_samples: u64,
    /// Metrics, when complete.
    pub summary: Option<RunSummary>,
    /// The laws that ran, in gains-version order.
    pub controllers: Vec<String>,
    /// The trajectory kinds that ran, in version order.
    pub trajectories: Vec<String>,
    /// The size of its files as of its closing (0 while it records) [bytes].
    pub bytes: u64,
    /// The run a what-if re-simulated to make this one (a what-if's run has no replay record
    /// of its own: replay the run it derives from).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub derived_from: Option<String>,
}

impl From<&RunEntry> for RunListItem {
    fn from(m: &RunEntry) -> Self {
        Self {
            header: m.header.clone(),
            samples: m.samples,
            dropped_samples: m.dropped_samples,
            summary: m.summary.clone(),
            controllers: m.controllers.iter().map(|c| c.to_string()).collect(),
            trajectories: m.trajectories.iter().map(|t| t.to_string()).collect(),
            bytes: m.bytes,
            derived_from: m.derived_from.clone(),
        }
    }
}

/// `GET /api/runs`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RunsResponse {
    /// Newest first.
    pub runs: Vec<RunListItem>,
    /// Runs recorded in all.
    pub total: usize,
    /// The `offset` of the next page; null on the last.
    pub next_offset: Option<usize>,
    /// What the runs directory keeps, and what it holds now.
    pub retention: RetentionView,
}

/// The runs directory's retention (`recorder.max_runs`, `recorder.max_total_bytes`): the
/// oldest closed runs are deleted beyond it, never the run being recorded nor the newest
/// closed one.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RetentionView {
    /// Closed runs kept (0: no limit).
    pub max_runs: usize,
    /// Total size kept [bytes] (0: no limit).
    pub max_total_bytes: u64,
    /// The runs' size now [bytes].
    pub total_bytes: u64,
}

/// A view that could not be built: a lock poisoned by a panic, or a value that would not
/// serialize. Nothing the caller did; the detail is for the log.
#[derive(Debug)]
pub struct ViewError(String);

impl std::fmt::Display for ViewError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ViewError {}

fn view_error(e: impl std::fmt::Display) -> ViewError {
    ViewError(e.to_string())
}

/// The robot as `GET /api/robot` shows it (also the fleet bus's `info`).
pub fn robot_view(
    robot: &RobotDescription,
    runtime: &RuntimeHandle,
    config: &ServerConfig,
) -> Result<RobotResponse, ViewError> {
    Ok(RobotResponse {
        name: robot.name.clone(),
        home_m: robot.home_m,
        chains: serde_json::to_value(&robot.chain).map_err(view_error)?,
        limits: serde_json::to_value(robot.limits).map_err(view_error)?,
        workspace_outline_m: runtime.workspace_outline().to_vec(),
        jog_max_speed_m_s: config.runtime.jog.max_speed_m_s,
        period_s: config.runtime.period_s,
    })
}

/// The controller as `GET /api/controller` shows it (also the fleet bus's `info`): the gains
/// of the version in effect (`configured`'s defaults before any is registered), and every law
/// with its default gains and bounds.
pub fn controller_view(
    runtime: &RuntimeHandle,
    registry: &Registry,
    configured: ControllerKind,
) -> Result<ControllerResponse, ViewError> {
    let version = runtime.latest().map_or(1, |s| s.gains_version);
    let gains = registry
        .gains
        .lock()
        .map_err(view_error)?
        .get(&version)
        .copied()
        .unwrap_or(ControllerGains::default_for(configured));
    let kinds = ControllerKind::ALL
        .iter()
        .map(|k| ControllerKindInfo {
            kind: k.name().to_string(),
            default: ControllerBody::from_gains(&ControllerGains::default_for(*k)),
            bounds: gain_bounds(*k)
                .into_iter()
                .map(|(n, min, max)| (n.to_string(), GainBound { min, max }))
                .collect(),
        })
        .collect();
    Ok(ControllerResponse {
        kinds: Some(kinds),
        ..ControllerResponse::new(&gains, version)
    })
}

/// A page of the run list, newest first (also the fleet bus's `runs`).
pub fn runs_page(runs: &RunIndex, offset: usize, limit: usize) -> RunsResponse {
    let all = runs.list();
    let total = all.len();
    let page: Vec<_> = all
        .iter()
        .skip(offset)
        .take(limit)
        .map(Into::into)
        .collect();
    let end = offset.saturating_add(page.len());
    let retention = runs.retention();
    RunsResponse {
        runs: page,
        total,
        next_offset: (end < total).then_some(end),
        retention: RetentionView {
            max_runs: retention.max_runs,
            max_total_bytes: retention.max_total_bytes,
            total_bytes: runs.total_bytes(),
        },
    }
}

/// The drive's axes and bus for `/api/state`, with the axis behind a drive-related fault.
pub fn drive_view(runtime: &RuntimeHandle, fault: FaultKind) -> DriveView {
    let monitor = runtime.drive_monitor();
    let info = runtime.drive_info();
    let axes = monitor.axes();
    let describe = |a: &AxisStatus| {
        format!(
            "axis {} (joint {}): {} (statusword {:#06x}), error {:#06x} {}",
            a.axis,
            a.joint,
            a.state.name(),
            a.statusword,
            a.error_code,
            a.error_text
        )
    };
    let fault_detail = match fault {
        FaultKind::Drive => axes
            .iter()
            .find(|a| a.state.is_fault() || a.error_code != 0)
            .map(describe),
        FaultKind::EnableTimeout => monitor.first_axis_not_enabled().map(|a| {
            format!(
                "axis {} (joint {}) stuck in {} (statusword {:#06x})",
                a.axis,
                a.joint,
                a.state.name(),
                a.statusword
            )
        }),
        FaultKind::Communication if monitor.frozen_axis().is_some() => {
            monitor.frozen_axis().map(|a| {
                format!(
                    "axis {} (joint {}): inputs frozen (unchanged for {} exchanges while its \
                     torque target moved: the drive stopped updating them)",
                    a.axis,
                    a.joint,
                    monitor.frozen_cycles()
                )
            })
        }
        FaultKind::Communication if monitor.has_bus() => {
            let b = monitor.bus.snapshot();
            Some(format!(
                "bus: {} working-counter errors, {} lost frames, {} exchanges with a drive not in OP",
                b.working_counter_errors, b.lost_frames, b.state_errors
            ))
        }
        _ => None,
    };
    DriveView {
        kind: info.kind.to_string(),
        name: info.name.clone(),
        details: info.details.clone(),
        axes,
        bus: monitor.has_bus().then(|| monitor.bus.snapshot()),
        fault_detail,
    }
}

/// What kind of refusal a [`CommandRefusal`] is, for the transport to answer with (HTTP maps
/// it onto a status; the fleet bus reports the code).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefusalClass {
    /// The request's values are unacceptable (HTTP 422).
    Invalid,
    /// The robot's mode or state does not allow it (HTTP 409).
    Conflict,
    /// The loop or the drive could not take it now; retrying may succeed (HTTP 503).
    Unavailable,
}

/// A runtime command refused, as its caller is told: the class, a machine-readable code, a
/// message for a human and the request field at fault where there is one.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandRefusal {
    /// What kind of refusal.
    pub class: RefusalClass,
    /// Machine-readable, e.g. `invalid_gains`, `start_away`, `busy`.
    pub code: &'static str,
    /// What was wrong, for a human.
    pub message: String,
    /// The request field at fault (e.g. `gains.a1`, `velocity`).
    pub field: Option<String>,
}

/// The runtime's [`CommandError`] as its caller is told.
pub fn command_refusal(e: CommandError) -> CommandRefusal {
    let refusal = |class, code, message: String| CommandRefusal {
        class,
        code,
        message,
        field: None,
    };
    match e {
        CommandError::Trajectory(t) => {
            refusal(RefusalClass::Invalid, "invalid_trajectory", t.to_string())
        }
        CommandError::Gains(g) => {
            let name = g.field.split('[').next().unwrap_or(&g.field).to_string();
            CommandRefusal {
                field: Some(format!("gains.{name}")),
                ..refusal(RefusalClass::Invalid, "invalid_gains", g.to_string())
            }
        }
        CommandError::Refused(r @ Refusal::JogTooFast { .. }) => CommandRefusal {
            field: Some("velocity".to_string()),
            ..refusal(RefusalClass::Invalid, "jog_too_fast", r.to_string())
        },
        CommandError::Refused(r @ Refusal::StartAway { .. }) => {
            refusal(RefusalClass::Invalid, "start_away", r.to_string())
        }
        CommandError::Refused(r @ Refusal::Drive { .. }) => {
            refusal(RefusalClass::Unavailable, "drive_error", r.to_string())
        }
        CommandError::Refused(r @ Refusal::NotPaused) => {
            refusal(RefusalClass::Conflict, "not_paused", r.to_string())
        }
        CommandError::Refused(r) => refusal(RefusalClass::Conflict, "refused", r.to_string()),
        e @ CommandError::ModelMismatch(_) => {
            refusal(RefusalClass::Invalid, "model_mismatch", e.to_string())
        }
        CommandError::QueueFull => refusal(
            RefusalClass::Unavailable,
            "busy",
            "the command queue is full; retry".to_string(),
        ),
        CommandError::Timeout(_) => refusal(
            RefusalClass::Unavailable,
            "loop_unresponsive",
            "the control loop did not answer in time".to_string(),
        ),
    }
}

impl super::Station {
    /// [`robot_view`] of this station's robot.
    pub fn robot_view(&self) -> Result<RobotResponse, ViewError> {
        robot_view(&self.robot, &self.runtime, &self.config)
    }

    /// [`controller_view`] of this station's controller.
    pub fn controller_view(&self) -> Result<ControllerResponse, ViewError> {
        controller_view(&self.runtime, &self.registry, self.config.controller)
    }

    /// [`runs_page`] of this station's runs.
    pub fn runs_page(&self, offset: usize, limit: usize) -> RunsResponse {
        runs_page(&self.runs, offset, limit)
    }

    /// [`limits_view`] of this station's loop.
    pub fn limits_view(&self) -> ActiveLimits {
        limits_view(&self.runtime, &self.robot)
    }

    /// [`drive_view`] of this station's drive, explaining `fault`.
    pub fn drive_view(&self, fault: FaultKind) -> DriveView {
        drive_view(&self.runtime, fault)
    }
}

/// An event as a stream message; a fault in the words of the drive behind it (`monitor`: the
/// simulated watchdog's expiry reads as the host's stall, not a drive's 0x8130), as the alarm
/// list and the event log have them.
pub fn event_json(e: &Event, monitor: &DriveMonitor) -> Value {
    let finite = |x: f64| if x.is_finite() { json!(x) } else { Value::Null };
    let mut v = match (crate::telemetry::FaultFacts::of(&e.kind), e.kind) {
        (Some(f), _) => json!({
            "event": "fault",
            "kind": f.kind.name(),
            "controlled_stop": f.controlled_stop,
            "detail": finite(f.detail),
            "detail_meaning": f.kind.detail_meaning(),
            "detail_text": f.text_with(|k, d| monitor.describe_fault(k, d)),
            "limit": finite(f.limit),
            "held_s": f.duration_s,
            "which": f.which,
            "controller": f.controller.name(),
            "gains_version": f.gains_version,
        }),
        (None, EventKind::None | EventKind::Fault { .. }) => json!({"event": "none"}),
        (None, EventKind::ModeChanged { from, to }) => {
            json!({"event": "mode-changed", "from": from.name(), "to": to.name()})
        }
        (None, EventKind::GainsChanged { version, kind }) => {
            json!({"event": "gains-changed", "version": version, "kind": kind.name()})
        }
        (
            None,
            EventKind::TrajectoryLoaded {
                version,
                duration_s,
            },
        ) => json!({"event": "trajectory-loaded", "version": version, "duration_s": duration_s}),
        (None, EventKind::TrajectoryDone { version }) => {
            json!({"event": "trajectory-done", "version": version})
        }
    };
    v["type"] = json!("event");
    v["seq"] = json!(e.seq);
    v["t"] = json!(e.time_s);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drive fault's code went to the page as a float ("drive fault code 6.53e+4"); the event
    /// now carries it in hex with the drive's meaning.
    #[test]
    fn regression_a_drive_fault_code_showed_as_a_float() {
        let e = Event {
            kind: EventKind::Fault {
                kind: trident_runtime::FaultKind::Drive,
                controlled_stop: false,
                detail: 65281.0,
                limit: f64::NAN,
                duration_s: 0.0,
                which: 0,
                controller: ControllerKind::Nct,
                gains_version: 0,
            },
            ..Event::default()
        };
        let v = event_json(&e, &DriveMonitor::default());
        assert_eq!(v["event"], "fault");
        assert_eq!(
            v["detail_text"],
            "drive fault code 0xFF01: device specific: the simulated plant cannot continue"
        );
    }
}
