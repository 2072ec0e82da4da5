//! The request extractors every handler shares, and how their rejections answer: the
//! [`Caller`] (authenticated from the headers before any body is read, with its lease and rate
//! checks) and [`JsonBody`] (a JSON body whose rejections take the API's error shape).

use std::net::SocketAddr;
use std::time::Instant;

use axum::Json;
use axum::extract::{ConnectInfo, FromRequest, FromRequestParts, Request};
use axum::http::{HeaderMap, StatusCode, request::Parts};
use serde::de::DeserializeOwned;

use super::SharedState;
use super::access::{LEASE_HEADER, Role, require};
use super::error::ApiError;

/// An authenticated caller (401 without a valid token). Runs before any body is read.
pub struct Caller {
    /// Its role.
    pub role: Role,
    /// Rate-limit key: token and peer address.
    pub client: String,
    /// The lease id it sent, if any.
    pub lease_id: Option<String>,
}

impl FromRequestParts<SharedState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &SharedState) -> Result<Self, ApiError> {
        let (role, _token) = state.tokens.authenticate(&parts.headers, None)?;
        let peer = parts
            .extensions
            .get::<ConnectInfo<SocketAddr>>()
            .map_or_else(|| "local".to_string(), |c| c.0.ip().to_string());
        Ok(Self {
            role,
            // Never derived from the secret: the role and the peer (the rate limit keys on
            // this, and it is the default lease holder others see).
            client: format!("{}@{peer}", role.name()),
            lease_id: lease_id(&parts.headers),
        })
    }
}

fn lease_id(headers: &HeaderMap) -> Option<String> {
    headers
        .get(LEASE_HEADER)
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim().to_string())
}

impl Caller {
    /// An operator holding the lease, within the rate limit: what motion needs.
    pub fn commanding(&self, state: &SharedState) -> Result<(), ApiError> {
        require(self.role, Role::Operator)?;
        state
            .lease
            .lock()
            .map_err(ApiError::internal)?
            .check(self.lease_id.as_deref(), Instant::now())?;
        self.within_rate(state)
    }

    /// Who the caller is in the event log and the alarm list: the lease holder's name when it
    /// sent the live lease's id, else its role and address (`viewer@10.0.0.7`); never the
    /// lease id or the token.
    pub fn name(&self, state: &SharedState) -> String {
        state
            .lease
            .lock()
            .ok()
            .and_then(|mut l| l.holder_of(self.lease_id.as_deref(), Instant::now()))
            .unwrap_or_else(|| self.client.clone())
    }

    /// Within the rate limit (429 with Retry-After beyond it).
    pub fn within_rate(&self, state: &SharedState) -> Result<(), ApiError> {
        state
            .limiter
            .lock()
            .map_err(ApiError::internal)?
            .take(&self.client, Instant::now())
    }
}

/// A JSON body whose rejections use the API's error shape: 400 malformed or unknown fields,
/// 413 too large, 415 not JSON.
pub struct JsonBody<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(v)) => Ok(Self(v)),
            Err(rejection) => {
                let status = rejection.status();
                let text = rejection.body_text();
                Err(match status {
                    StatusCode::PAYLOAD_TOO_LARGE => {
                        ApiError::new(status, "body_too_large", "the request body is too large")
                    }
                    StatusCode::UNSUPPORTED_MEDIA_TYPE => ApiError::new(
                        status,
                        "unsupported_media_type",
                        "send `Content-Type: application/json`",
                    ),
                    _ => ApiError::bad_request("invalid_body", text),
                })
            }
        }
    }
}

/// A run that is not in the index (404 `not_found`, the API's words for it).
pub fn no_run(id: &str) -> ApiError {
    ApiError::not_found(format!("no run {id:?}"))
}
