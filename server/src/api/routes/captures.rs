//! `/api/captures`: the triggered scope (arm a capture, force its trigger, re-arm it, delete
//! it) and the flight recorder's captures of faults and e-stops, with their windows as JSON,
//! CSV and MCAP.

use std::collections::BTreeMap;
use std::sync::Arc;

use axum::Json;
use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use super::runs::attachment;
use crate::api::SharedState;
use crate::api::access::{Role, require};
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::capture::scope::{CaptureView, ScopeError};
use crate::capture::spec::CaptureRequest;
use crate::capture::{CaptureBook, CaptureError, store};

/// `GET /api/captures`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct CapturesResponse {
    /// Every capture kept, newest first (the scope's and the flight recorder's).
    pub captures: Vec<CaptureView>,
    /// The history the flight recorder keeps [s] (the longest pre-trigger part).
    pub history_s: f64,
    /// The history's memory bound [bytes].
    pub history_bytes: usize,
}

/// `GET /api/captures/{id}`: the capture and, once it holds a window, its data.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct CaptureData {
    /// The capture.
    #[serde(flatten)]
    pub capture: CaptureView,
    /// Columns of the window: `seq`, `t` [s] and each signal (null until a window is held).
    #[schema(value_type = Option<Object>)]
    pub data: Option<BTreeMap<String, serde_json::Value>>,
}

fn book(state: &SharedState) -> Result<Arc<CaptureBook>, ApiError> {
    state.station.captures.clone().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "scope_off",
            "the scope is off on this server (scope.off)",
        )
    })
}

fn capture_error(e: CaptureError) -> ApiError {
    match e {
        CaptureError::Invalid(m) => ApiError::unprocessable("invalid_capture", m),
        CaptureError::Scope(ScopeError::NotFound(id)) => {
            ApiError::not_found(format!("no capture {id:?}"))
        }
        CaptureError::Scope(e @ ScopeError::TooManyArmed) => {
            ApiError::conflict("too_many_armed", e.to_string())
        }
        CaptureError::Scope(ScopeError::State(m)) => ApiError::conflict("capture_state", m),
        CaptureError::Storage(m) => ApiError::new(StatusCode::GONE, "capture_gone", m),
    }
}

fn operator(caller: &Caller, state: &SharedState) -> Result<(), ApiError> {
    require(caller.role, Role::Operator)?;
    caller.within_rate(state)
}

/// Every capture kept: armed, triggered, done or cancelled, the scope's (`c…`) and the flight
/// recorder's (`f…`, triggered `{on: fault|estop}`), newest first.
#[utoipa::path(get, path = "/api/captures", tag = "scope",
    responses(
        (status = 200, description = "the captures", body = CapturesResponse),
        (status = 503, description = "the scope is off (`scope_off`)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn list_captures(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<CapturesResponse>, ApiError> {
    let book = book(&state)?;
    let (rows, period_s) = book.history();
    Ok(Json(CapturesResponse {
        captures: book.list(),
        history_s: rows as f64 * period_s,
        history_bytes: book.history_bytes(),
    }))
}

/// Arm a capture (operator; no lease: a capture moves nothing). Its window is taken from
/// every cycle: the trigger cycle is row round(pre_trigger_percent/100 · duration_s/period).
/// 422 `invalid_capture` names the field; 409 `too_many_armed` beyond 8 armed at once.
#[utoipa::path(post, path = "/api/captures", tag = "scope",
    request_body = CaptureRequest,
    responses(
        (status = 201, description = "armed", body = CaptureView),
        (status = 403, description = "needs the operator token (`forbidden`)", body = ErrorBody),
        (status = 409, description = "too many armed (`too_many_armed`)", body = ErrorBody),
        (status = 422, description = "a bad request (`invalid_capture`)", body = ErrorBody),
        (status = 429, description = "rate limit (`rate_limited`)", body = ErrorBody),
        (status = 503, description = "the scope is off (`scope_off`)", body = ErrorBody),
        AuthErrors, BodyErrors,
    ))]
pub(super) async fn arm_capture(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<CaptureRequest>,
) -> Result<(StatusCode, Json<CaptureView>), ApiError> {
    operator(&caller, &state)?;
    let view = book(&state)?.arm(&body).map_err(capture_error)?;
    Ok((StatusCode::CREATED, Json(view)))
}

/// One capture: `GET /api/captures/c3` (JSON with its window's columns), `c3.csv`
/// (`seq,t,<signals>`) or `c3.mcap` (the live view's channels, every column).
#[utoipa::path(get, path = "/api/captures/{id}", tag = "scope",
    params(("id" = String, Path, description = "the capture's id, `.csv` or `.mcap` for a file")),
    responses(
        (status = 200, description = "the capture", content(
            (CaptureData = "application/json"),
            (String = "text/csv"),
            (Vec<u8> = "application/octet-stream"),
        )),
        (status = 404, description = "no such capture, or a file asked for before a window is held", body = ErrorBody),
        (status = 410, description = "its stored window cannot be read (`capture_gone`)", body = ErrorBody),
        (status = 503, description = "the scope is off (`scope_off`)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn get_capture(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let book = book(&state)?;
    tokio::task::spawn_blocking(move || {
        if let Some(id) = id.strip_suffix(".mcap") {
            let bytes = book.mcap(id).map_err(capture_error)?.ok_or_else(|| {
                ApiError::not_found(format!("capture {id:?} holds no window yet"))
            })?;
            let len = bytes.len() as u64;
            return Ok(attachment(
                "application/octet-stream",
                &format!("{id}.mcap"),
                Some(len),
                Body::from(bytes),
            ));
        }
        let csv = id.strip_suffix(".csv");
        let (view, window) = book.window(csv.unwrap_or(&id)).map_err(capture_error)?;
        if let Some(id) = csv {
            let window = window.ok_or_else(|| {
                ApiError::not_found(format!("capture {id:?} holds no window yet"))
            })?;
            let text = store::window_csv(&view, &window);
            let len = text.len() as u64;
            return Ok(attachment(
                "text/csv",
                &format!("{id}.csv"),
                Some(len),
                Body::from(text),
            ));
        }
        let data = window.map(|w| {
            let mut columns = BTreeMap::new();
            columns.insert(
                "seq".to_string(),
                serde_json::json!(w.rows.iter().map(|r| r.seq).collect::<Vec<_>>()),
            );
            columns.insert(
                "t".to_string(),
                serde_json::json!(w.rows.iter().map(|r| r.t).collect::<Vec<_>>()),
            );
            for s in &view.signals {
                // JSON has no NaN: a value that is not finite is null.
                let values: Vec<Option<f64>> = w
                    .rows
                    .iter()
                    .map(|r| Some(s.of(r)).filter(|v| v.is_finite()))
                    .collect();
                columns.insert(s.name().to_string(), serde_json::json!(values));
            }
            columns
        });
        Ok(Json(CaptureData {
            capture: view,
            data,
        })
        .into_response())
    })
    .await
    .map_err(ApiError::internal)?
}

/// Delete a capture and its files (operator); an armed one stops waiting.
#[utoipa::path(delete, path = "/api/captures/{id}", tag = "scope",
    params(("id" = String, Path, description = "the capture's id")),
    responses(
        (status = 204, description = "deleted"),
        (status = 403, description = "needs the operator token (`forbidden`)", body = ErrorBody),
        (status = 404, description = "no such capture", body = ErrorBody),
        (status = 429, description = "rate limit (`rate_limited`)", body = ErrorBody),
        (status = 503, description = "the scope is off (`scope_off`)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn delete_capture(
    State(state): State<SharedState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    operator(&caller, &state)?;
    let book = book(&state)?;
    tokio::task::spawn_blocking(move || book.remove(&id))
        .await
        .map_err(ApiError::internal)?
        .map_err(capture_error)?;
    Ok(StatusCode::NO_CONTENT)
}

/// Trigger an armed capture at the next cycle (operator): the manual trigger.
#[utoipa::path(post, path = "/api/captures/{id}/trigger", tag = "scope",
    params(("id" = String, Path, description = "the capture's id")),
    responses(
        (status = 200, description = "it triggers at the next cycle", body = CaptureView),
        (status = 403, description = "needs the operator token (`forbidden`)", body = ErrorBody),
        (status = 404, description = "no such capture", body = ErrorBody),
        (status = 409, description = "not armed (`capture_state`)", body = ErrorBody),
        (status = 429, description = "rate limit (`rate_limited`)", body = ErrorBody),
        (status = 503, description = "the scope is off (`scope_off`)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn trigger_capture(
    State(state): State<SharedState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<CaptureView>, ApiError> {
    operator(&caller, &state)?;
    Ok(Json(book(&state)?.force(&id).map_err(capture_error)?))
}

/// Arm a done or cancelled capture again (operator); its last window stays until the next.
#[utoipa::path(post, path = "/api/captures/{id}/arm", tag = "scope",
    params(("id" = String, Path, description = "the capture's id")),
    responses(
        (status = 200, description = "armed", body = CaptureView),
        (status = 403, description = "needs the operator token (`forbidden`)", body = ErrorBody),
        (status = 404, description = "no such capture", body = ErrorBody),
        (status = 409, description = "a flight recorder capture, or too many armed (`capture_state`, `too_many_armed`)", body = ErrorBody),
        (status = 429, description = "rate limit (`rate_limited`)", body = ErrorBody),
        (status = 503, description = "the scope is off (`scope_off`)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn rearm_capture(
    State(state): State<SharedState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<CaptureView>, ApiError> {
    operator(&caller, &state)?;
    Ok(Json(book(&state)?.rearm(&id).map_err(capture_error)?))
}
