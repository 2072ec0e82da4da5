//! `POST /api/motion/{action}`: the supervisor's commands (enable, disable, start, stop,
//! e-stop, reset), and resume past a program's M0 pause.

use axum::Json;
use axum::extract::{Path, State};
use serde::Deserialize;
use serde_json::json;
use trident_runtime::Command;
use utoipa::ToSchema;

use super::blocking;
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BusyErrors, LeaseErrors};
use crate::api::extract::Caller;
use crate::api::responses::MotionResponse;

/// A supervisor command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
enum MotionAction {
    Enable,
    Disable,
    Start,
    Stop,
    Estop,
    Reset,
    Resume,
}

/// Enable, disable, start, reset (operator + lease); stop and e-stop (any token, never
/// rate-limited: they overtake the command queue and cancel motion queued before them).
///
/// A reset whose fault latches again at once, because its cause is still there, answers 409
/// `fault_not_cleared` with what to do. Resume (operator + lease) goes on past the M0 pause a
/// running program holds at; 409 `not_paused` when none holds.
#[utoipa::path(post, path = "/api/motion/{action}", tag = "motion",
    params(("action" = inline(MotionAction), Path, description = "what to do"),
        ("x-lease-id" = Option<String>, Header, description = "the control lease (not for stop and estop)")),
    responses(
        (status = 200, description = "applied", body = MotionResponse),
        (status = 404, description = "no such action", body = ErrorBody),
        (status = 409, description = "resume: no program holds at an M0 pause (`not_paused`)", body = ErrorBody),
        (status = 422, description = "start: the robot is not where the loaded motion begins", body = ErrorBody),
        (status = 507, description = "start: too little free space to record the run", body = ErrorBody),
        AuthErrors, LeaseErrors, BusyErrors,
    ))]
pub(super) async fn motion(
    State(state): State<SharedState>,
    caller: Caller,
    Path(action): Path<String>,
) -> Result<Json<MotionResponse>, ApiError> {
    let received_cycle = state.station.runtime.latest().map(|s| s.seq);
    let Ok(parsed) =
        serde_json::from_value::<MotionAction>(serde_json::Value::String(action.clone()))
    else {
        return Err(ApiError::not_found(format!(
            "no motion command {action:?}: enable, disable, start, stop, estop, reset, resume"
        )));
    };
    let handle = state.station.runtime.clone();
    let timeout = trident_runtime::ANSWER_TIMEOUT;
    let mode_before = state.station.runtime.latest().map(|s| s.mode);
    let log = state.station.event_log.clone();
    match parsed {
        // Through the station: a stop or an e-stop also cancels any job that moves the robot.
        // Who is noted first (memory only: a run the command ends knows who ended it), the
        // event written once the loop has it.
        MotionAction::Stop => {
            let who = caller.name(&state);
            log.note("stop", Some(&who));
            let station = state.station.clone();
            blocking(move || station.stop_motion(timeout)).await?;
            state
                .station
                .log_command("stop", &who, mode_before, json!({}));
        }
        MotionAction::Estop => {
            let who = caller.name(&state);
            log.note("estop", Some(&who));
            let station = state.station.clone();
            blocking(move || station.estop(timeout)).await?;
            state
                .station
                .log_command("estop", &who, mode_before, json!({}));
        }
        MotionAction::Reset => {
            caller.commanding(&state)?;
            let who = caller.name(&state);
            if let Some(kind) = blocking(move || handle.reset_confirmed(timeout)).await? {
                state.station.log_command(
                    "reset",
                    &who,
                    mode_before,
                    json!({"cleared": false, "fault_not_cleared": kind.name()}),
                );
                return Err(ApiError::conflict(
                    "fault_not_cleared",
                    format!(
                        "the reset went through, but the fault ({}) latched again at once: its \
                         cause is still there. {}",
                        kind.name(),
                        kind.remedy()
                    ),
                ));
            }
            let alarms = state.station.alarms.snapshot().active;
            state
                .station
                .alarms
                .clear(&format!("{who} ({})", caller.role.name()));
            state.station.log_command(
                "reset",
                &who,
                mode_before,
                json!({"cleared": true, "alarms_cleared": alarms}),
            );
        }
        other => {
            caller.commanding(&state)?;
            if other == MotionAction::Start {
                state
                    .station
                    .room_to_record()
                    .map_err(super::jobs::start_refusal)?;
            }
            let (command, name) = match other {
                MotionAction::Enable => (Command::Enable, "enable"),
                MotionAction::Disable => (Command::Disable, "disable"),
                MotionAction::Resume => (Command::Resume, "resume"),
                _ => (Command::Start, "start"),
            };
            let who = caller.name(&state);
            log.note(name, Some(&who));
            blocking(move || handle.command(command, timeout).map(|_| ())).await?;
            state
                .station
                .log_command(name, &who, mode_before, json!({}));
        }
    }
    Ok(Json(MotionResponse {
        ok: true,
        command: action,
        mode: state.station.runtime.latest().map(|s| s.mode),
        received_cycle,
    }))
}
