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

/// What is wrong with `holder` as a lease holder's name, which every viewer is shown: too
/// long, or carrying markup or control characters (a name is text, never a page fragment).
fn holder_problem(holder: &str) -> Option<&'static str> {
    if holder.len() > 64 {
        Some("`holder` is at most 64 characters")
    } else if holder.chars().any(char::is_control) {
        Some("`holder` may not contain control characters")
    } else if holder.contains(['<', '>']) {
        // Tags; quotes and ampersands stay (O'Brien, R&D), they are text once escaped.
        Some("`holder` may not contain markup (< or >)")
    } else {
        None
    }
}

/// `POST /api/lease`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseBody {
    /// A name for the holder, shown to others (at most 64 bytes; no control characters, no `<`
    /// or `>`).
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
        (status = 422, description = "holder too long, or with markup or control characters", body = ErrorBody),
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
    if let Some(problem) = holder_problem(&holder) {
        return Err(ApiError::unprocessable("invalid_body", problem).with_field("holder"));
    }
    let ttl = Duration::from_secs_f64(state.station.config.lease.ttl_s);
    let (lease, renewed, previous) = {
        let mut book = state.lease.lock().map_err(ApiError::internal)?;
        let now = Instant::now();
        let renewed = book.holder_of(caller.lease_id.as_deref(), now).is_some();
        let previous = book.view(now).map(|v| v.holder);
        let lease = book.acquire(
            caller.lease_id.as_deref(),
            &holder,
            body.take_over,
            ttl,
            now,
        )?;
        (lease, renewed, previous)
    };
    // Renewals (every 10 s from the dashboard) are not events; taking it and taking it over are.
    if !renewed {
        let (kind, text) = match &previous {
            Some(from) => (
                "lease-taken-over",
                format!("{} took the control lease over from {from:?}", lease.holder),
            ),
            None => (
                "lease-taken",
                format!("{} took the control lease", lease.holder),
            ),
        };
        state.station.log_event(
            kind,
            Some(&lease.holder),
            text,
            serde_json::json!({"holder": lease.holder, "from": previous, "ttl_s": ttl.as_secs_f64()}),
        );
    }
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
    let released = {
        let mut book = state.lease.lock().map_err(ApiError::internal)?;
        let now = Instant::now();
        let holder = book.holder_of(caller.lease_id.as_deref(), now);
        book.release(caller.lease_id.as_deref(), now)?;
        holder
    };
    if let Some(holder) = released {
        state.station.log_event(
            "lease-released",
            Some(&holder),
            format!("{holder} gave the control lease back"),
            serde_json::json!({"holder": holder}),
        );
    }
    let _ = state.station.events.send(
        serde_json::json!({"type": "event", "event": "lease-changed", "holder": null}).to_string(),
    );
    Ok(Json(Ack { ok: true }))
}

#[cfg(test)]
mod tests {
    use super::holder_problem;

    /// Holder names took markup and control characters and showed them to every viewer.
    #[test]
    fn regression_a_lease_holder_named_itself_in_markup() {
        for ok in [
            "Ada",
            "cell 3 · night shift",
            "127.0.0.1:53312",
            "Zoë",
            "O'Brien",
            "R&D \"2\"",
        ] {
            assert_eq!(holder_problem(ok), None, "{ok}");
        }
        for bad in [
            "<img src=x onerror=alert(1)>",
            "a > b",
            "line\nbreak",
            "bell\u{7}",
            &"x".repeat(65),
        ] {
            assert!(holder_problem(bad).is_some(), "{bad:?}");
        }
    }
}
