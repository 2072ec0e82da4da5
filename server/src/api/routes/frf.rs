//! `/api/frf`: the loop's frequency response on the live robot. `POST` starts the measurement
//! as a job that moves the robot (operator + lease; stop and e-stop end it at once); `GET`
//! lists the finished measurements, newest first, for the Bode panel to overlay.

use axum::Json;
use axum::extract::State;
use axum::response::Response;
use serde::Serialize;

use super::jobs::{accepted, log_started, start_refusal};
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::frf::{FrfReport, FrfRequest};
use crate::station::jobs::{JobKind, JobState};

/// `GET /api/frf`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct FrfList {
    /// The finished measurements the job book keeps, newest first.
    pub measurements: Vec<FrfReport>,
}

/// The finished frequency-response measurements (the job book keeps the newest 32 jobs of
/// every kind), newest first: each is the job's result.
#[utoipa::path(get, path = "/api/frf", tag = "jobs",
    responses(
        (status = 200, description = "the measurements", body = FrfList),
        AuthErrors,
    ))]
pub(super) async fn list_frf(State(state): State<SharedState>, _caller: Caller) -> Json<FrfList> {
    let measurements = state
        .station
        .jobs
        .list()
        .into_iter()
        .filter(|j| j.kind == JobKind::Frf && j.state == JobState::Done)
        .filter_map(|j| serde_json::from_value(j.result?).ok())
        .collect();
    Json(FrfList { measurements })
}

/// Measure the loop's frequency response on the live robot (operator + lease, the robot
/// enabled and standing still): the excitation on one axis's reference (T = x/r, with the
/// margins of L = T/(1 − T)) or force (x/d), beside the loop's linear model. Checked first on
/// the model in effect: a request whose predicted excursion, speed or torque would cross a
/// limit answers 422 `invalid_frf` saying which. 409 `not_enabled` or `robot_busy`.
#[utoipa::path(post, path = "/api/frf", tag = "jobs",
    request_body = FrfRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 202, description = "started: the job; its result is the report", body = crate::station::jobs::JobView,
            headers(("location" = String, description = "the job"))),
        (status = 422, description = "the request would cross a limit, or is out of range (`invalid_frf`)", body = ErrorBody),
        (status = 507, description = "too little free space to record the motion", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn start_frf(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<FrfRequest>,
) -> Result<Response, ApiError> {
    caller.commanding(&state)?;
    let station = state.station.clone();
    let job = state
        .pool
        .run(move || station.start_frf(request))
        .await?
        .map_err(start_refusal)?;
    log_started(&state, &caller, &job);
    Ok(accepted(job))
}
