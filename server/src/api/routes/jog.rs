//! `POST /api/jog`: jog at a task-space velocity, each request also the heartbeat that keeps
//! the jog going.

use axum::Json;
use axum::extract::State;
use nalgebra::Vector2;
use serde::Deserialize;
use utoipa::ToSchema;

use super::blocking;
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::api::responses::JogResponse;

/// `POST /api/jog`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JogBody {
    /// Task-space velocity [m/s], at most 0.25 m/s; zero to stop.
    pub velocity: [f64; 2],
}

/// Jog at a task-space velocity; each jog is also the heartbeat that keeps it going.
#[utoipa::path(post, path = "/api/jog", tag = "motion",
    request_body = JogBody,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "jogging", body = JogResponse),
        (status = 422, description = "too fast, or not finite", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn jog(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<JogBody>,
) -> Result<Json<JogResponse>, ApiError> {
    caller.commanding(&state)?;
    let v = Vector2::from(body.velocity);
    if !v.iter().all(|c| c.is_finite()) {
        return Err(
            ApiError::unprocessable("jog_too_fast", "velocity must be finite")
                .with_field("velocity"),
        );
    }
    let handle = state.station.runtime.clone();
    blocking(move || handle.jog(v)).await?;
    Ok(Json(JogResponse {
        ok: true,
        heartbeat_timeout_s: state.station.config.runtime.jog.heartbeat_timeout_s,
    }))
}
