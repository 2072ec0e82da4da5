//! `POST` and `DELETE /api/lease`: the operator's control lease, taken (or renewed) and given
//! back.

use std::time::{Duration, Instant};

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use utoipa::ToSchema;

use crate::api::SharedState;
use crate::api::access::{Role, require};
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::api::responses::{Ack, LeaseGranted};

/// `POST /api/lease`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseBody {
    /// A name for the holder, shown to others (at most 64 characters).
    #[serde(default)]
    pub holder: Option<String>,
    /// Take the lease over from a holder of the same name (its other tab, or one that closed
    /// without giving it back); 409 when someone else holds it.
    #[serde(default)]
    pub take_over: bool,
}

/// Take the control lease, or renew it with the same id (operator).
#[utoipa::path(post, path = "/api/lease", tag = "lease",
    request_body(content = Option<LeaseBody>, description = "optional; an empty body takes the defaults"),
    params(("x-lease-id" = Option<String>, Header, description = "renew this lease")),
    responses(
        (status = 200, description = "held", body = LeaseGranted),
        (status = 400, description = "malformed body", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "held by another client", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 422, description = "holder too long", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn acquire_lease(
    State(state): State<SharedState>,
    caller: Caller,
    body: axum::body::Bytes,
) -> Result<Json<LeaseGranted>, ApiError> {
    require(caller.role, Role::Operator)?;
    caller.within_rate(&state)?;
    // The body is optional: an empty one (or JSON null) takes the defaults.
    let body: LeaseBody = if body.iter().all(u8::is_ascii_whitespace) {
        LeaseBody::default()
    } else {
        serde_json::from_slice::<Option<LeaseBody>>(&body)
            .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?
            .unwrap_or_default()
    };
    let holder = body.holder.unwrap_or_else(|| caller.client.clone());
    if holder.len() > 64 {
        return Err(
            ApiError::unprocessable("invalid_body", "`holder` is at most 64 characters")
                .with_field("holder"),
        );
    }
    let ttl = Duration::from_secs_f64(state.station.config.lease.ttl_s);
    let lease = state.lease.lock().map_err(ApiError::internal)?.acquire(
        caller.lease_id.as_deref(),
        &holder,
        body.take_over,
        ttl,
        Instant::now(),
    )?;
    let _ = state.station.events.send(
        serde_json::json!({"type": "event", "event": "lease-changed", "holder": lease.holder})
            .to_string(),
    );
    Ok(Json(LeaseGranted {
        lease_id: lease.id,
        holder: lease.holder,
        expires_in_s: ttl.as_secs_f64(),
    }))
}

/// Give the lease back (its holder).
#[utoipa::path(delete, path = "/api/lease", tag = "lease",
    params(("x-lease-id" = Option<String>, Header, description = "the lease to release")),
    responses(
        (status = 200, description = "released (or none was held)", body = Ack),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "held by another client", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn release_lease(
    State(state): State<SharedState>,
    caller: Caller,
) -> Result<Json<Ack>, ApiError> {
    require(caller.role, Role::Operator)?;
    state
        .lease
        .lock()
        .map_err(ApiError::internal)?
        .release(caller.lease_id.as_deref(), Instant::now())?;
    let _ = state.station.events.send(
        serde_json::json!({"type": "event", "event": "lease-changed", "holder": null}).to_string(),
    );
    Ok(Json(Ack { ok: true }))
}
