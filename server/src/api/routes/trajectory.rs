//! `POST /api/trajectory`: validate a trajectory with its approach, preview it, and load
//! exactly that motion (or only validate and preview, `?dry_run=true`).

use axum::Json;
use axum::extract::{Query, State};
use serde::Deserialize;
use trident_control::preview::preview;
use utoipa::IntoParams;

use super::{blocking, command_error};
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::api::responses::TrajectoryResponse;
use crate::recording::RegisteredTrajectory;
use crate::requests::TrajectoryBody;

/// `?dry_run=true`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct TrajectoryQuery {
    /// Validate and preview only; nothing is loaded (any token may).
    #[serde(default)]
    dry_run: bool,
}

/// Validate a trajectory (with its approach move from where the robot is), preview it, and
/// load exactly that motion.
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
    JsonBody(body): JsonBody<TrajectoryBody>,
) -> Result<Json<TrajectoryResponse>, ApiError> {
    if query.dry_run {
        caller.within_rate(&state)?;
    } else {
        caller.commanding(&state)?;
    }
    let trajectory = body.to_trajectory()?;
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
