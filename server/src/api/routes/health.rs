//! The `health` operations: liveness and readiness (no token: probes send none), the
//! Prometheus metrics and the OpenAPI document.

use std::time::Duration;

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

use crate::api::SharedState;
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::api::responses::{Health, Readiness};

/// The process answers (no token: liveness probes send none, and it reveals nothing).
#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, description = "alive", body = Health)),
    security(()))]
pub(super) async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
    })
}

/// Whether the control loop is running: it must complete cycles while the probe watches (no
/// token needed).
#[utoipa::path(get, path = "/readyz", tag = "health",
    responses(
        (status = 200, description = "the loop is running", body = Readiness),
        (status = 503, description = "the loop is not running", body = Readiness),
    ),
    security(()))]
pub(super) async fn readyz(State(state): State<SharedState>) -> Response {
    let before = state.station.runtime.stats().cycles;
    // A few periods, at least 20 ms: long enough for a running loop to tick, short for a probe.
    let wait = Duration::from_secs_f64((5.0 * state.station.config.runtime.period_s).max(0.02));
    tokio::time::sleep(wait).await;
    let after = state.station.runtime.stats().cycles;
    let loop_failure = state.station.runtime.loop_failure().map(str::to_string);
    let ready = after > before && loop_failure.is_none();
    let body = Readiness {
        ready,
        loop_cycles: after,
        mode: state.station.runtime.latest().map(|s| s.mode),
        loop_failure,
    };
    let status = if ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (status, Json(body)).into_response()
}

/// Prometheus metrics: the loop's histograms and counters, the API's requests, the sinks.
#[utoipa::path(get, path = "/metrics", tag = "health",
    responses(
        (status = 200, description = "Prometheus text format 0.0.4", content_type = "text/plain", body = String),
        AuthErrors,
    ))]
pub(super) async fn metrics(State(state): State<SharedState>, _caller: Caller) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        crate::api::metrics::render(&state),
    )
        .into_response()
}

/// This document (OpenAPI 3.1, generated from the handlers and their types).
#[utoipa::path(get, path = "/api/openapi.json", tag = "health",
    responses(
        (status = 200, description = "the OpenAPI document", body = Object),
        AuthErrors,
    ))]
pub(super) async fn openapi(_caller: Caller) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        super::document_json(),
    )
        .into_response()
}
