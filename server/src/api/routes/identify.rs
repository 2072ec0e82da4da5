//! `POST` and `GET /api/identify`: the identification on the live robot (friction, in the shape
//! these routes have always had; or with `"kind": "dynamics"` the whole dynamics, whose job's
//! result is a `DynamicsReport`). It runs as a station job (`/api/jobs/{id}`, which
//! `POST /api/jobs/identify` starts with a `202`); this `POST` answers `200` with the job's id
//! and its `Location`, and `GET` shows the newest identification job.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::jobs::{identify, location};
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::api::responses::IdentifyStarted;
use crate::identification::{IdentifyRequest, IdentifyState};
use crate::station::jobs::JobKind;

/// Start the friction identification, or with `"kind": "dynamics"` the dynamic identification
/// (operator + lease, robot enabled). The dynamics job (`identify-dynamics`) designs the
/// optimized excitation on the model in effect, runs it (about 8 s with its default 4
/// periods, after the approach move) and fits it; its result is for `POST /api/model`.
///
/// A robot that is not enabled answers 409 `not_enabled`; another job moving it, 409
/// `robot_busy`.
#[utoipa::path(post, path = "/api/identify", tag = "identification",
    request_body = IdentifyRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "started", body = IdentifyStarted,
            headers(("location" = String, description = "the job that runs it"))),
        (status = 422, description = "the excitation does not fit the robot", body = ErrorBody),
        (status = 507, description = "too little free space to record the runs", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn post_identify(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<IdentifyRequest>,
) -> Result<Response, ApiError> {
    caller.commanding(&state)?;
    let (job, segments) = identify(&state, request).await?;
    super::jobs::log_started(&state, &caller, &job);
    Ok((
        [(header::LOCATION, location(&job))],
        Json(IdentifyStarted {
            ok: true,
            segments,
            job: job.id,
        }),
    )
        .into_response())
}

/// The newest friction identification's state and, once done, its result (a dynamics
/// identification is followed at `/api/jobs/{id}`).
#[utoipa::path(get, path = "/api/identify", tag = "identification",
    responses(
        (status = 200, description = "where it is", body = IdentifyState),
        AuthErrors,
    ))]
pub(super) async fn get_identify(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<IdentifyState> {
    Json(IdentifyState::of(
        state.station.jobs.latest(JobKind::Identify),
    ))
}
