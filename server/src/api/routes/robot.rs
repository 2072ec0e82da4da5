//! `GET /api/robot`: the robot's geometry, limits and workspace outline, for drawing.

use axum::Json;
use axum::extract::State;

use crate::api::SharedState;
use crate::api::error::ApiError;
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::api::responses::RobotResponse;

/// Geometry, limits and the workspace outline, for drawing.
#[utoipa::path(get, path = "/api/robot", tag = "state",
    responses(
        (status = 200, description = "the robot", body = RobotResponse),
        AuthErrors,
    ))]
pub(super) async fn robot(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<RobotResponse>, ApiError> {
    state
        .station
        .robot_view()
        .map(Json)
        .map_err(ApiError::internal)
}
