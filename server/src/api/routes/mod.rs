//! The REST handlers, one file per resource: authenticate, check role, lease and rate, hand
//! the work to the runtime or the library modules, and answer with a typed body. Every route
//! is registered through [`utoipa_axum`] in [`router`], so registering a route and documenting
//! it are one act: the OpenAPI document is generated from the handlers' annotations and their
//! types, with the error responses many share written once in [`super::error_sets`].
//!
//! - `health`: liveness, readiness, metrics and the OpenAPI document.
//! - `state`, `alarms`, `robot`: what the robot is doing and what it is; `connect`: where
//!   other tools (Foxglove, rerun) reach it.
//! - `events`: the event log (what happened and who did it), filtered and exported.
//! - `controller`, `trajectory`, `motion`, `jog`, `identify`: commands; `programs`: motion
//!   programs (G-code, waypoints) checked, timed and kept, loaded through `trajectory`.
//! - `jobs`: long work (identification, tuning), started, followed and cancelled; `frf`: the
//!   loop's frequency response, measured as a job.
//! - `model`: the model the controllers cancel, by version (identified values applied,
//!   reverted).
//! - `lease`: the control lease.
//! - `runs`: the recorded runs and their files.
//! - `captures`: the triggered scope and the flight recorder's captures.
//!
//! The robot's views and refusals are the station's ([`crate::station::views`]): a handler
//! translates them.

mod alarms;
mod captures;
mod connect;
mod controller;
mod events;
mod frf;
mod health;
mod identify;
mod jobs;
mod jog;
mod lease;
mod model;
mod motion;
mod programs;
mod robot;
mod runs;
mod state;
mod trajectory;

use std::sync::OnceLock;
use std::time::Instant;

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::StatusCode;
use axum::middleware::Next;
use axum::response::Response;
use trident_runtime::CommandError;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ApiError;
use super::{SharedState, count};
use crate::station::views::{self, RefusalClass};

/// Every route, with its documentation.
pub fn router() -> OpenApiRouter<SharedState> {
    OpenApiRouter::with_openapi(super::openapi::base())
        .routes(routes!(super::assets::index))
        .routes(routes!(super::assets::file))
        .routes(routes!(super::assets::vendor))
        .routes(routes!(health::healthz))
        .routes(routes!(health::readyz))
        .routes(routes!(health::metrics))
        .routes(routes!(health::openapi))
        .routes(routes!(state::state))
        .routes(routes!(alarms::alarms))
        .routes(routes!(events::events))
        .routes(routes!(events::events_csv))
        .routes(routes!(events::events_jsonl))
        .routes(routes!(robot::robot))
        .routes(routes!(connect::connect))
        .routes(routes!(
            controller::get_controller,
            controller::put_controller
        ))
        .routes(routes!(trajectory::post_trajectory))
        // A program's text may be larger than other bodies (its own bound, with JSON escapes).
        .merge(
            OpenApiRouter::new()
                .routes(routes!(programs::list_programs, programs::post_program))
                .layer(DefaultBodyLimit::max(programs::PROGRAM_BODY_LIMIT_BYTES)),
        )
        .routes(routes!(programs::get_program, programs::delete_program))
        .routes(routes!(motion::motion))
        .routes(routes!(jog::jog))
        .routes(routes!(identify::get_identify, identify::post_identify))
        .routes(routes!(jobs::list_jobs))
        .routes(routes!(jobs::get_job, jobs::cancel_job))
        .routes(routes!(jobs::start_identify))
        .routes(routes!(jobs::start_tune))
        .routes(routes!(model::get_model, model::post_model))
        .routes(routes!(frf::list_frf, frf::start_frf))
        .routes(routes!(captures::list_captures, captures::arm_capture))
        .routes(routes!(captures::get_capture, captures::delete_capture))
        .routes(routes!(captures::trigger_capture))
        .routes(routes!(captures::rearm_capture))
        .routes(routes!(lease::acquire_lease, lease::release_lease))
        .routes(routes!(runs::runs))
        .routes(routes!(runs::run))
        .routes(routes!(runs::run_csv))
        .routes(routes!(super::snapshot::run))
        .routes(routes!(runs::run_rrd))
        .routes(routes!(runs::run_mcap))
        .routes(routes!(runs::replay))
        .routes(routes!(super::snapshot::live))
        .routes(routes!(super::stream::upgrade))
        .fallback(not_found)
}

/// The whole document: the base with every route of the router.
pub fn document() -> utoipa::openapi::OpenApi {
    router().split_for_parts().1
}

/// [`document`] as JSON text, generated once.
pub fn document_json() -> &'static str {
    static JSON: OnceLock<String> = OnceLock::new();
    JSON.get_or_init(|| {
        document()
            .to_pretty_json()
            .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    })
}

async fn not_found() -> ApiError {
    ApiError::not_found("no such route; see /api/openapi.json")
}

/// Every request in a span of its own (method and route), counted by route and status for
/// `/metrics`, and logged when it ends (debug; warnings for server errors).
pub async fn count_requests(
    State(state): State<SharedState>,
    request: Request,
    next: Next,
) -> Response {
    use tracing::Instrument;
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let span = tracing::info_span!("request", method = %request.method(), route = %route);
    let started = Instant::now();
    let response = next.run(request).instrument(span.clone()).await;
    let status = response.status().as_u16();
    let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
    span.in_scope(|| {
        if status >= 500 {
            tracing::warn!(status, elapsed_ms, "request failed");
        } else {
            tracing::debug!(status, elapsed_ms, "request");
        }
    });
    count(&state, &route, status);
    response
}

/// Run a blocking runtime call off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, CommandError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
        .map_err(command_error)
}

/// A runtime refusal as an API error: [`views::command_refusal`] with its class as the HTTP
/// status.
pub fn command_error(e: CommandError) -> ApiError {
    let refusal = views::command_refusal(e);
    let status = match refusal.class {
        RefusalClass::Invalid => StatusCode::UNPROCESSABLE_ENTITY,
        RefusalClass::Conflict => StatusCode::CONFLICT,
        RefusalClass::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
    };
    ApiError {
        field: refusal.field,
        ..ApiError::new(status, refusal.code, refusal.message)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    /// Every operation of the document has an `operationId`, and no two share one (OpenAPI
    /// requires them unique; validators and schemathesis refuse a document that repeats one).
    #[test]
    fn every_operation_has_an_operation_id_of_its_own() {
        let doc = serde_json::to_value(document()).unwrap();
        let mut ids: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let mut operations = 0;
        for (path, item) in doc["paths"].as_object().unwrap() {
            for (method, operation) in item.as_object().unwrap() {
                let Some(operation) = operation.as_object() else {
                    continue;
                };
                operations += 1;
                let id = operation
                    .get("operationId")
                    .and_then(|id| id.as_str())
                    .unwrap_or_else(|| panic!("{method} {path} has no operationId"));
                ids.entry(id.to_string())
                    .or_default()
                    .push(format!("{method} {path}"));
            }
        }
        assert!(operations >= 27, "only {operations} operations");
        // The token is required once, for the whole document; the probes and the dashboard's
        // files say they need none.
        assert_eq!(doc["security"], serde_json::json!([{"bearer": []}]));
        for path in ["/healthz", "/readyz", "/", "/{file}", "/vendor/{file}"] {
            assert_eq!(
                doc["paths"][path]["get"]["security"],
                serde_json::json!([{}]),
                "{path}"
            );
        }
        let repeated: Vec<_> = ids.iter().filter(|(_, ops)| ops.len() > 1).collect();
        assert!(repeated.is_empty(), "operationIds used twice: {repeated:?}");
    }
}
