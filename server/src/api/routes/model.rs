//! `GET` and `POST /api/model`: the model the controllers cancel, by version. `POST` applies a
//! done dynamics identification's values (`{"job": "j3"}`, a new version) or goes back to a
//! version applied before (`{"version": 1}`); each builds the gains in effect on that model
//! and switches bumplessly (a new gains version). See [`crate::station::model`].

use axum::Json;
use axum::extract::State;
use serde::Deserialize;

use super::command_error;
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, LeaseErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::station::jobs::JobRefusal;
use crate::station::model::{ModelApplied, ModelChoice, ModelRefusal, ModelView};

/// `POST /api/model`: exactly one of `job` and `version`.
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelRequest {
    /// A done dynamics identification job whose values to apply (a new version).
    #[serde(default)]
    pub job: Option<String>,
    /// A version applied before, to go back to.
    #[serde(default)]
    pub version: Option<u64>,
}

fn refusal(e: ModelRefusal) -> ApiError {
    let message = e.to_string();
    match e {
        ModelRefusal::Body => ApiError::unprocessable("invalid_model_request", message),
        ModelRefusal::NotFound(_) => ApiError::not_found(message),
        ModelRefusal::NotDynamics(..) => {
            ApiError::unprocessable("not_dynamics", message).with_field("job")
        }
        ModelRefusal::NotDone(..) => ApiError::conflict("job_not_done", message),
        ModelRefusal::Invalid(_) => ApiError::unprocessable("invalid_model", message),
        ModelRefusal::Busy(JobRefusal::RobotBusy(_)) => ApiError::conflict("robot_busy", message),
        ModelRefusal::Busy(other) => ApiError::internal(other),
        ModelRefusal::Runtime(e) => command_error(e),
    }
}

/// The model in effect: its version, where its values came from, its parameters and whole
/// description, and every application (newest first).
#[utoipa::path(get, path = "/api/model", tag = "model",
    responses(
        (status = 200, description = "the model in effect", body = ModelView),
        AuthErrors,
    ))]
pub(super) async fn get_model(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<ModelView> {
    Json(state.station.models.view())
}

/// Apply a done dynamics identification's values, or revert to a version applied before
/// (operator + lease). The gains in effect are rebuilt on the model and switched bumplessly.
///
/// A job that moves the robot answers 409 `robot_busy`; an identification not yet done, 409
/// `job_not_done`; a job of another kind, 422 `not_dynamics`; both or neither of `job` and
/// `version`, 422 `invalid_model_request`; values the runtime will not take, 422
/// `invalid_model` or `model_mismatch`.
#[utoipa::path(post, path = "/api/model", tag = "model",
    request_body = ModelRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "applied", body = ModelApplied),
        (status = 404, description = "no such job or version", body = ErrorBody),
        (status = 422, description = "not a dynamics identification, or values the robot cannot use", body = ErrorBody),
        AuthErrors, LeaseErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn post_model(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<ModelRequest>,
) -> Result<Json<ModelApplied>, ApiError> {
    caller.commanding(&state)?;
    let who = caller.name(&state);
    let station = state.station.clone();
    let applied = tokio::task::spawn_blocking(move || {
        let choice = match (&body.job, body.version) {
            (Some(job), None) => ModelChoice::Job(job),
            (None, Some(version)) => ModelChoice::Version(version),
            _ => return Err(ModelRefusal::Body),
        };
        station.apply_model(choice, &who)
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(refusal)?;
    Ok(Json(applied))
}

#[cfg(test)]
mod tests {
    use axum::http::StatusCode;

    use super::*;

    /// Every refusal answers in the API's error shape with a status a client can act on.
    #[test]
    fn refusals_map_onto_client_statuses() {
        let cases = [
            (ModelRefusal::Body, StatusCode::UNPROCESSABLE_ENTITY),
            (ModelRefusal::NotFound("x".into()), StatusCode::NOT_FOUND),
            (
                ModelRefusal::NotDynamics("j1".into(), "tune"),
                StatusCode::UNPROCESSABLE_ENTITY,
            ),
            (
                ModelRefusal::NotDone("j1".into(), "running"),
                StatusCode::CONFLICT,
            ),
            (
                ModelRefusal::Busy(JobRefusal::RobotBusy("identify")),
                StatusCode::CONFLICT,
            ),
            (
                ModelRefusal::Runtime(trident_runtime::CommandError::ModelMismatch("geometry")),
                StatusCode::UNPROCESSABLE_ENTITY,
            ),
        ];
        for (refused, status) in cases {
            assert_eq!(refusal(refused).status, status);
        }
    }
}
