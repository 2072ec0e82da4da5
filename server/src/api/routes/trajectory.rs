//! `POST /api/trajectory`: validate a trajectory with its approach, preview it, and load
//! exactly that motion (or only validate and preview, `?dry_run=true`).

use axum::Json;
use axum::extract::{Query, State};
use serde::Deserialize;
use trident_control::Trajectory;
use trident_control::preview::preview;
use utoipa::IntoParams;

use super::{blocking, command_error};
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::api::responses::TrajectoryResponse;
use crate::recording::RegisteredTrajectory;
use crate::requests::{MAX_TRAJECTORY_DURATION_S, TrajectoryBody, TrajectoryRequest};

/// `?dry_run=true`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct TrajectoryQuery {
    /// Validate and preview only; nothing is loaded (any token may).
    #[serde(default)]
    dry_run: bool,
}

/// A kept program's timed path, if it is valid and not too long.
fn program_trajectory(state: &SharedState, id: &str) -> Result<Trajectory, ApiError> {
    let program = state.station.programs.get(id).ok_or_else(|| {
        ApiError::unprocessable("invalid_trajectory", format!("no program {id:?}"))
            .with_field("program")
    })?;
    let Some(path) = &program.path else {
        let first = program
            .errors
            .first()
            .map(|e| e.to_string())
            .unwrap_or_default();
        return Err(ApiError::unprocessable(
            "invalid_program",
            format!(
                "program {id:?} is not valid ({} errors; the first: {first}); nothing moves until it is",
                program.errors.len()
            ),
        )
        .with_field("program"));
    };
    if path.duration_s() > MAX_TRAJECTORY_DURATION_S {
        return Err(ApiError::unprocessable(
            "invalid_program",
            format!(
                "program {id:?} takes {:.1} s; a trajectory takes at most {MAX_TRAJECTORY_DURATION_S} s",
                path.duration_s()
            ),
        ));
    }
    Ok(Trajectory::Program(path.as_ref().clone()))
}

/// Validate a trajectory (with its approach move from where the robot is), preview it, and
/// load exactly that motion. A kept program loads by `{"program": id}`.
#[utoipa::path(post, path = "/api/trajectory", tag = "motion",
    request_body = TrajectoryBody, params(TrajectoryQuery,
        ("x-lease-id" = Option<String>, Header, description = "the control lease (not for a dry run)")),
    responses(
        (status = 200, description = "validated (and loaded unless a dry run)", body = TrajectoryResponse),
        (status = 422, description = "the path is invalid: the message names the time and point, or the field", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn post_trajectory(
    State(state): State<SharedState>,
    caller: Caller,
    Query(query): Query<TrajectoryQuery>,
    JsonBody(TrajectoryRequest(body)): JsonBody<TrajectoryRequest>,
) -> Result<Json<TrajectoryResponse>, ApiError> {
    if query.dry_run {
        caller.within_rate(&state)?;
    } else {
        caller.commanding(&state)?;
    }
    let trajectory = match &body {
        TrajectoryBody::Program { program, .. } => program_trajectory(&state, program)?,
        shape => shape.to_trajectory()?,
    };
    let approach = body.approach();
    // Planning, validation and the preview are CPU work: off the async workers.
    let handle = state.station.runtime.clone();
    let (planned, shown) = state
        .pool
        .run(move || {
            let planned = handle.plan(trajectory, approach)?;
            // The feed-forward torque is the model's the controllers cancel now.
            let shown = preview(
                &handle.control_model(),
                &planned.loaded.trajectory,
                planned.loaded.approach.as_ref(),
            );
            Ok((planned, shown))
        })
        .await?
        .map_err(command_error)?;
    let mut out = TrajectoryResponse {
        preview: shown,
        kind: body.name().to_string(),
        approach_m: planned.approach_m(),
        dry_run: None,
        version: None,
    };
    if query.dry_run {
        out.dry_run = Some(true);
        return Ok(Json(out));
    }
    let handle = state.station.runtime.clone();
    let request = body.clone();
    let registered = RegisteredTrajectory {
        request: body,
        planned: planned.loaded.clone(),
    };
    let who = caller.name(&state);
    let report = blocking(move || handle.load_planned(planned)).await?;
    state
        .station
        .registry
        .remember_trajectory(report.version, registered);
    out.version = Some(report.version);
    state.station.log_trajectory_loaded(
        &who,
        report.version,
        &request,
        &out.preview,
        out.approach_m,
    );
    Ok(Json(out))
}
