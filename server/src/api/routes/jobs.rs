//! `/api/jobs`: the station's long work as one kind of thing. Starting one answers `202` with
//! the job and `Location: /api/jobs/{id}`; any token lists and reads them; an operator holding
//! the lease starts and cancels them (stop and e-stop cancel any job that moves the robot).

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::identification::IdentifyRequest;
use crate::station::jobs::{JobRefusal, JobView, JobsResponse};
use crate::station::work::{StartRefusal, TuneRequest};

/// A job the station would not start, as an API error.
pub(super) fn start_refusal(e: StartRefusal) -> ApiError {
    let message = e.to_string();
    match e {
        StartRefusal::NotEnabled => ApiError::conflict("not_enabled", message),
        StartRefusal::Invalid { code, .. } => ApiError::unprocessable(code, message),
        StartRefusal::NoRoomToRecord(_) => ApiError::new(
            StatusCode::INSUFFICIENT_STORAGE,
            "insufficient_storage",
            message,
        ),
        StartRefusal::Refused(JobRefusal::RobotBusy(_)) => {
            ApiError::conflict("robot_busy", message)
        }
        // Too many requests, not a server error: the client retries once a job has ended.
        StartRefusal::Refused(JobRefusal::QueueFull(_)) => {
            ApiError::new(StatusCode::TOO_MANY_REQUESTS, "queue_full", message)
        }
        StartRefusal::Refused(JobRefusal::Spawn(detail)) => ApiError::internal(detail),
    }
}

/// Where job `job` is followed: its `Location`.
pub(super) fn location(job: &JobView) -> String {
    format!("/api/jobs/{}", job.id)
}

/// `202 Accepted`, the job, and where to follow it.
pub(super) fn accepted(job: JobView) -> Response {
    let location = location(&job);
    (
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(job),
    )
        .into_response()
}

fn no_job(id: &str) -> ApiError {
    ApiError::not_found(format!("no job {id:?}: GET /api/jobs lists them"))
}

/// Every job kept: those queued and running, and the newest finished (newest first).
#[utoipa::path(get, path = "/api/jobs", tag = "jobs",
    responses((status = 200, description = "the jobs", body = JobsResponse), AuthErrors))]
pub(super) async fn list_jobs(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<JobsResponse> {
    Json(JobsResponse {
        jobs: state.station.jobs.list(),
    })
}

/// One job: where it is, how far, and its result or error once it has ended.
#[utoipa::path(get, path = "/api/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "the job's id")),
    responses(
        (status = 200, description = "the job", body = JobView),
        (status = 404, description = "no such job", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn get_job(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    state
        .station
        .jobs
        .get(&id)
        .map(Json)
        .ok_or_else(|| no_job(&id))
}

/// Cancel a job (operator + lease). It ends at its next check: a job that moves the robot
/// stops it under control first. A job that has ended already is answered as it ended.
#[utoipa::path(delete, path = "/api/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "the job's id"),
        ("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 202, description = "asked to stop; it ends shortly", body = JobView),
        (status = 404, description = "no such job", body = ErrorBody),
        AuthErrors, LeaseErrors,
    ))]
pub(super) async fn cancel_job(
    State(state): State<SharedState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    caller.commanding(&state)?;
    let job = state.station.jobs.cancel(&id).ok_or_else(|| no_job(&id))?;
    Ok((StatusCode::ACCEPTED, Json(job)).into_response())
}

/// Start the friction identification (or, with `"kind": "dynamics"`, the dynamic one) on the
/// live robot as a job (operator + lease, the robot enabled and standing still).
///
/// A robot that is not enabled answers 409 `not_enabled`; another job moving it, 409
/// `robot_busy`.
#[utoipa::path(post, path = "/api/jobs/identify", tag = "jobs",
    request_body = IdentifyRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 202, description = "started", body = JobView,
            headers(("location" = String, description = "the job"))),
        (status = 422, description = "the excitation does not fit the robot", body = ErrorBody),
        (status = 507, description = "too little free space to record the runs", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn start_identify(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<IdentifyRequest>,
) -> Result<Response, ApiError> {
    caller.commanding(&state)?;
    let (job, _segments) = identify(&state, request).await?;
    log_started(&state, &caller, &job);
    Ok(accepted(job))
}

/// The event log's entry of a job `caller` started.
pub(super) fn log_started(state: &SharedState, caller: &Caller, job: &JobView) {
    let who = caller.name(state);
    state.station.log_event(
        "job-started",
        Some(&who),
        format!("{who} started job {} ({})", job.id, job.kind.name()),
        serde_json::json!({"id": job.id, "job": job.kind.name(), "moves_robot": job.moves_robot}),
    );
}

/// Start the identification: planning every segment is CPU work, off the async workers.
pub(super) async fn identify(
    state: &SharedState,
    request: IdentifyRequest,
) -> Result<(JobView, usize), ApiError> {
    let station = state.station.clone();
    state
        .pool
        .run(move || station.start_identification(request))
        .await?
        .map_err(start_refusal)
}

/// Start the paper's gain tuning (then the robust refinement) on the simulated plant as a job
/// (operator + lease). It moves nothing; its result's `gains` are for `PUT /api/controller`.
///
/// With four computing jobs waiting already it answers 429 `queue_full`.
#[utoipa::path(post, path = "/api/jobs/tune", tag = "jobs",
    request_body = TuneRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 202, description = "accepted (it may wait for another computing job)", body = JobView,
            headers(("location" = String, description = "the job"))),
        (status = 422, description = "the plant, trajectory or threads do not fit", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn start_tune(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<TuneRequest>,
) -> Result<Response, ApiError> {
    caller.commanding(&state)?;
    let station = state.station.clone();
    let job = state
        .pool
        .run(move || station.start_tuning(request))
        .await?
        .map_err(start_refusal)?;
    log_started(&state, &caller, &job);
    Ok(accepted(job))
}
