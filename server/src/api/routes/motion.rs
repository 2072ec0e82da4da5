//! `POST /api/motion/{action}`: the supervisor's commands (enable, disable, start, stop,
//! e-stop, reset).

use axum::Json;
use axum::extract::{Path, State};
use serde::Deserialize;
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
}

/// Enable, disable, start, reset (operator + lease); stop and e-stop (any token, never
/// rate-limited: they overtake the command queue and cancel motion queued before them).
///
/// A reset whose fault latches again at once, because its cause is still there, answers 409
/// `fault_not_cleared` with what to do.
#[utoipa::path(post, path = "/api/motion/{action}", tag = "motion",
    params(("action" = inline(MotionAction), Path, description = "what to do"),
        ("x-lease-id" = Option<String>, Header, description = "the control lease (not for stop and estop)")),
    responses(
        (status = 200, description = "applied", body = MotionResponse),
        (status = 404, description = "no such action", body = ErrorBody),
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
            "no motion command {action:?}: enable, disable, start, stop, estop, reset"
        )));
    };
    let handle = state.station.runtime.clone();
    let timeout = trident_runtime::ANSWER_TIMEOUT;
    match parsed {
        // Through the station: a stop or an e-stop also cancels any job that moves the robot.
        MotionAction::Stop => {
            let station = state.station.clone();
            blocking(move || station.stop_motion(timeout)).await?
        }
        MotionAction::Estop => {
            let station = state.station.clone();
            blocking(move || station.estop(timeout)).await?
        }
        MotionAction::Reset => {
            caller.commanding(&state)?;
            if let Some(kind) = blocking(move || handle.reset_confirmed(timeout)).await? {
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
            state.station.alarms.clear(&format!(
                "{} (lease {})",
                caller.role.name(),
                caller.lease_id.as_deref().unwrap_or("none")
            ));
        }
        other => {
            caller.commanding(&state)?;
            if other == MotionAction::Start {
                state
                    .station
                    .room_to_record()
                    .map_err(super::jobs::start_refusal)?;
            }
            let command = match other {
                MotionAction::Enable => Command::Enable,
                MotionAction::Disable => Command::Disable,
                _ => Command::Start,
            };
            blocking(move || handle.command(command, timeout).map(|_| ())).await?;
        }
    }
    Ok(Json(MotionResponse {
        ok: true,
        command: action,
        mode: state.station.runtime.latest().map(|s| s.mode),
        received_cycle,
    }))
}
