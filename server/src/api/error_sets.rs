//! The error responses many operations share, written once for their OpenAPI tables: list a
//! set in a handler's `#[utoipa::path(responses(...))]` beside its own entries, e.g.
//! `responses((status = 200, body = X), AuthErrors, LeaseErrors)`. Each set says what one
//! check refuses; an operation's own codes under the same status are named in its description.
//!
//! The sets only document: the errors themselves are [`ApiError`](super::error::ApiError)s.

use utoipa::IntoResponses;

use super::error::ErrorBody;

/// What the [`Caller`](super::extract::Caller) extractor refuses: every operation that needs a
/// token.
#[derive(IntoResponses)]
pub enum AuthErrors {
    /// no or unknown token (`unauthorized`)
    #[response(status = 401)]
    Unauthorized(ErrorBody),
}

/// What [`Caller::commanding`](super::extract::Caller::commanding) refuses, and the runtime's
/// refusal of a command in the robot's present mode.
#[derive(IntoResponses)]
pub enum LeaseErrors {
    /// needs the operator token (`forbidden`)
    #[response(status = 403)]
    Forbidden(ErrorBody),
    /// the lease is held by another client or none is held (`lease_held`, `no_lease`), or the robot's mode does not allow the command (`refused`, and any code the operation names)
    #[response(status = 409)]
    Conflict(ErrorBody),
    /// rate limit; see Retry-After (`rate_limited`)
    #[response(status = 429)]
    TooManyRequests(ErrorBody),
}

/// What the [`JsonBody`](super::extract::JsonBody) extractor refuses.
#[derive(IntoResponses)]
pub enum BodyErrors {
    /// malformed body, or an unknown field (`invalid_body`)
    #[response(status = 400)]
    BadRequest(ErrorBody),
    /// body too large (`body_too_large`)
    #[response(status = 413)]
    PayloadTooLarge(ErrorBody),
    /// not JSON (`unsupported_media_type`)
    #[response(status = 415)]
    UnsupportedMediaType(ErrorBody),
}

/// Work the server could not take now: the command queue or the work slots were full, the
/// control loop did not answer, or the drive failed the request ([`command_error`] and
/// [`WorkPool::run`]).
///
/// [`command_error`]: super::routes::command_error
/// [`WorkPool::run`]: super::pool::WorkPool::run
#[derive(IntoResponses)]
pub enum BusyErrors {
    /// busy: the command queue or the work slots are full, retry (`busy`); or the loop did not answer in time (`loop_unresponsive`); or the drive failed the request (`drive_error`)
    #[response(status = 503)]
    Unavailable(ErrorBody),
}

/// What the routes of one recorded run refuse when the run is not in the index.
#[derive(IntoResponses)]
pub enum RunErrors {
    /// no such run (`not_found`)
    #[response(status = 404)]
    NotFound(ErrorBody),
}
