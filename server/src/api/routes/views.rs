//! The robot's views and its refusals, as the API and the fleet bus show them: the robot
//! ([`robot_view`]), the controller ([`controller_view`]), a page of runs ([`runs_page`]), the
//! drive ([`drive_view`]), and what a refused runtime command means ([`command_refusal`]).
//!
//! Each takes the services it reads (the runtime, the registry, the run index, the
//! configuration), not the HTTP layer's state, and answers with the response bodies of
//! [`crate::api::responses`]; nothing here speaks HTTP.

use trident_control::{ControllerGains, ControllerKind, RobotDescription};
use trident_runtime::{AxisStatus, CommandError, FaultKind, Refusal, RuntimeHandle};

use crate::api::responses::{
    ControllerKindInfo, ControllerResponse, DriveView, GainBound, RobotResponse, RunsResponse,
};
use crate::config::ServerConfig;
use crate::recording::{Registry, RunIndex};
use crate::requests::{ControllerBody, gain_bounds};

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
    RunsResponse {
        runs: page,
        total,
        next_offset: (end < total).then_some(end),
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
                    trident_ethercat::frozen::FROZEN_CYCLES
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
        CommandError::Refused(r) => refusal(RefusalClass::Conflict, "refused", r.to_string()),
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
