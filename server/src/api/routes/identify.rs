//! `POST` and `GET /api/identify`: the friction identification on the live robot, started and
//! followed.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use trident_runtime::Mode;

use super::motion::room_to_record;
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::api::responses::IdentifyStarted;
use crate::identification::{IdentifyRequest, JobState};

/// Start the friction identification (operator + lease, robot enabled).
///
/// A robot that is not enabled answers 409 `not_enabled`.
#[utoipa::path(post, path = "/api/identify", tag = "identification",
    request_body = IdentifyRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "started", body = IdentifyStarted),
        (status = 422, description = "the excitation does not fit the robot", body = ErrorBody),
        (status = 507, description = "too little free space to record the runs", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ),
    security(("bearer" = [])))]
pub(super) async fn post_identify(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<IdentifyRequest>,
) -> Result<Json<IdentifyStarted>, ApiError> {
    caller.commanding(&state)?;
    if state.runtime.latest().map(|s| s.mode) != Some(Mode::Enabled) {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_enabled",
            "enable the robot (and let it stand still) before identifying",
        ));
    }
    room_to_record(&state)?;
    let handle = state.runtime.clone();
    let job = state.clone();
    // Validating the excitation plans every segment: CPU work, off the async workers.
    let segments = state
        .jobs
        .run(move || job.identification.start(handle, request))
        .await?
        .map_err(|e| ApiError::unprocessable("invalid_identification", e))?;
    let _ = state.events.send(
        serde_json::json!({"type": "event", "event": "identify-started", "segments": segments})
            .to_string(),
    );
    Ok(Json(IdentifyStarted { ok: true, segments }))
}

/// The identification's state and, once done, its result.
#[utoipa::path(get, path = "/api/identify", tag = "identification",
    responses(
        (status = 200, description = "where it is", body = JobState),
        AuthErrors,
    ),
    security(("bearer" = [])))]
pub(super) async fn get_identify(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<JobState> {
    Json(state.identification.state())
}
