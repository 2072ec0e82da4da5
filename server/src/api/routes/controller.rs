//! `GET` and `PUT /api/controller`: the control law in effect, and replacing it or its gains.

use axum::Json;
use axum::extract::State;
use trident_control::ControllerConfig;

use super::blocking;

use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::api::responses::ControllerResponse;
use crate::requests::ControllerBody;

/// The active law, its gains and version, and every law with default gains and bounds.
#[utoipa::path(get, path = "/api/controller", tag = "controller",
    responses(
        (status = 200, description = "the controller in effect", body = ControllerResponse),
        AuthErrors,
    ))]
pub(super) async fn get_controller(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<ControllerResponse>, ApiError> {
    state
        .station
        .controller_view()
        .map(Json)
        .map_err(ApiError::internal)
}

/// Replace the law or its gains atomically (bumpless, at a cycle boundary; a new version).
#[utoipa::path(put, path = "/api/controller", tag = "controller",
    request_body = ControllerBody,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "switched", body = ControllerResponse),
        (status = 422, description = "a gain out of its bounds (the field names it)", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn put_controller(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<ControllerBody>,
) -> Result<Json<ControllerResponse>, ApiError> {
    caller.commanding(&state)?;
    let gains = body.to_gains()?;
    let who = caller.name(&state);
    // What is in effect now, for the event log's from → to.
    let before = state.station.runtime.latest().map(|s| s.gains_version);
    let from = before.and_then(|v| {
        let registered = state.station.registry.gains.lock().ok()?;
        registered.get(&v).copied().map(|g| (v, g))
    });
    let handle = state.station.runtime.clone();
    let version = blocking(move || handle.set_controller(ControllerConfig::new(gains))).await?;
    state.station.registry.remember_gains(version, gains);
    // The loop announces the change itself (a gains-changed event with the version); the
    // event log has who made it and what changed.
    state
        .station
        .log_gains_changed(&who, from.as_ref().map(|(v, g)| (*v, g)), version, &gains);
    Ok(Json(ControllerResponse::new(&gains, version)))
}
