//! `/api/stream`: state frames at the client's rate, decimated from the every-cycle ring with
//! the per-interval min/max of the errors, plus events. Each client has a bounded queue: a
//! client that stops reading loses frames (each frame says how many so far), never slows the
//! loop or the other clients. Jog commands and their heartbeats may come over the same socket.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, RawQuery, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use nalgebra::Vector2;
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::{broadcast, mpsc};

use super::access::{LEASE_HEADER, Role};
use super::error::ApiError;
use super::error::ErrorBody;
use super::responses::SampleView;
use super::{ClientGuard, SharedState};
use crate::config::MIN_STREAM_RATE_HZ;
use trident_runtime::{ReadOutcome, Sample};

/// Query parameters of the upgrade.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct StreamQuery {
    /// The token (browsers cannot set headers on a WebSocket).
    pub token: Option<String>,
    /// Frames per second, from 1 to the configured maximum.
    #[param(minimum = 1.0)]
    pub rate_hz: Option<f64>,
    /// The control lease, for jog over the socket.
    pub lease_id: Option<String>,
}

/// A stream rate the server accepts: at least [`MIN_STREAM_RATE_HZ`] (so `1 / rate` is a sane
/// interval), at most `max_hz`.
pub fn rate_ok(rate_hz: f64, max_hz: f64) -> bool {
    rate_hz.is_finite() && (MIN_STREAM_RATE_HZ..=max_hz).contains(&rate_hz)
}

/// Whether a browser at `origin` may open the stream: the server's own origin, or one allowed
/// by configuration. Clients without an Origin (scripts) are not browsers and pass.
pub fn origin_allowed(origin: Option<&str>, host: Option<&str>, allowed: &[String]) -> bool {
    let Some(origin) = origin else {
        return true;
    };
    let own =
        host.is_some_and(|h| origin == format!("http://{h}") || origin == format!("https://{h}"));
    own || allowed.iter().any(|a| a.trim_end_matches('/') == origin)
}

/// The `token` parameter of a query string, however its other parameters parse.
fn token_in_query(query: &str) -> Option<String> {
    serde_urlencoded::from_str::<Vec<(String, String)>>(query)
        .ok()?
        .into_iter()
        .find_map(|(k, v)| (k == "token").then_some(v))
}

/// The stream: state frames at the client's rate (each with the interval's error min/max and
/// the frames lost so far), events, and jog over the socket. Authenticates with the header or
/// `?token=` before anything else, then checks the Origin and the rate.
#[utoipa::path(get, path = "/api/stream", tag = "stream", params(StreamQuery),
    responses(
        (status = 101, description = "switching to the WebSocket protocol"),
        (status = 400, description = "a bad rate or query, or not a WebSocket upgrade", body = ErrorBody),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "origin not allowed", body = ErrorBody),
    ))]
pub async fn upgrade(
    State(state): State<SharedState>,
    headers: HeaderMap,
    RawQuery(raw_query): RawQuery,
    query: Result<Query<StreamQuery>, QueryRejection>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    // The token first: an unauthenticated caller learns nothing, not even what else is wrong.
    // It is read from the raw query, so that a valid token beside a bad parameter is told
    // about the parameter (400), not that it has no token (401).
    let query_token = raw_query.as_deref().and_then(token_in_query);
    let (role, _) = state
        .tokens
        .authenticate(&headers, query_token.as_deref())?;
    let Query(query) = query.map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?;
    let ws = ws.map_err(|e| ApiError::bad_request("not_a_websocket", e.body_text()))?;
    let origin = headers.get(header::ORIGIN).and_then(|v| v.to_str().ok());
    let host = headers.get(header::HOST).and_then(|v| v.to_str().ok());
    if !origin_allowed(origin, host, &state.station.config.stream.allowed_origins) {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "origin_not_allowed",
            format!(
                "origin {:?} is not allowed to open the stream",
                origin.unwrap_or("")
            ),
        ));
    }
    let max = state.station.config.stream.max_rate_hz;
    let rate = query
        .rate_hz
        .unwrap_or(state.station.config.stream.default_rate_hz);
    if !rate_ok(rate, max) {
        return Err(ApiError::bad_request(
            "invalid_rate",
            format!("rate_hz must be in [{MIN_STREAM_RATE_HZ}, {max}], got {rate}"),
        )
        .with_field("rate_hz"));
    }
    let lease_id = query.lease_id.or_else(|| {
        headers
            .get(LEASE_HEADER)
            .and_then(|v| v.to_str().ok())
            .map(str::to_string)
    });
    // A client's messages are a jog, a rate or a ping: tiny. Bounding them bounds what one
    // connection can make the server buffer.
    let ws = ws
        .max_message_size(MAX_CLIENT_MESSAGE_BYTES)
        .max_frame_size(MAX_CLIENT_MESSAGE_BYTES);
    Ok(ws.on_upgrade(move |socket| client(state, socket, role, rate, lease_id)))
}

/// The largest message or frame a stream client may send [bytes]; larger ones close the
/// connection.
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 64 * 1024;

/// Min/max of the errors and the newest sample over one frame interval.
#[derive(Debug, Clone, Copy)]
pub struct Decimator {
    min: Vector2<f64>,
    max: Vector2<f64>,
    count: u64,
    last: Option<Sample>,
}

impl Default for Decimator {
    fn default() -> Self {
        Self {
            min: Vector2::repeat(f64::INFINITY),
            max: Vector2::repeat(f64::NEG_INFINITY),
            count: 0,
            last: None,
        }
    }
}

impl Decimator {
    /// Take one sample.
    pub fn add(&mut self, s: &Sample) {
        self.min = self.min.inf(&s.error_m);
        self.max = self.max.sup(&s.error_m);
        self.count += 1;
        self.last = Some(*s);
    }

    /// The frame for the interval (None if no sample came), and reset.
    pub fn frame(&mut self) -> Option<Value> {
        let last = self.last?;
        let mut v = serde_json::to_value(SampleView::from(&last)).unwrap_or_default();
        v["type"] = json!("state");
        v["error_min_m"] = json!([self.min.x, self.min.y]);
        v["error_max_m"] = json!([self.max.x, self.max.y]);
        v["samples"] = json!(self.count);
        v["timestamp_ns"] = json!(last.timestamp_ns);
        *self = Self::default();
        Some(v)
    }
}

#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
enum Incoming {
    Jog { velocity: [f64; 2] },
    Rate { rate_hz: f64 },
    Ping,
}

async fn client(
    state: SharedState,
    socket: WebSocket,
    role: Role,
    rate_hz: f64,
    lease_id: Option<String>,
) {
    state
        .counters
        .stream_clients
        .fetch_add(1, Ordering::Relaxed);
    let _guard = ClientGuard(&state.counters.stream_clients);
    let (mut sink, mut source) = socket.split();
    let (tx, mut rx) = mpsc::channel::<Message>(state.station.config.stream.client_queue_frames);
    // A client that stops reading for the idle timeout is let go (its frames meanwhile are
    // dropped and counted, below).
    let idle = Duration::from_secs_f64(state.station.config.http.idle_timeout_s);
    let writer = tokio::spawn(async move {
        while let Some(m) = rx.recv().await {
            if !matches!(tokio::time::timeout(idle, sink.send(m)).await, Ok(Ok(()))) {
                return;
            }
        }
        let _ = tokio::time::timeout(idle, sink.close()).await;
    });
    let mut samples = state.station.runtime.subscribe();
    let mut events = state.station.events.subscribe();
    let mut interval = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut decimator = Decimator::default();
    let mut dropped = 0u64;
    let mut sample = Sample::default();
    let push = |tx: &mpsc::Sender<Message>, text: String, dropped: &mut u64| -> bool {
        match tx.try_send(Message::Text(text.into())) {
            Ok(()) => true,
            Err(mpsc::error::TrySendError::Full(_)) => {
                *dropped += 1;
                state
                    .counters
                    .stream_dropped_frames
                    .fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(mpsc::error::TrySendError::Closed(_)) => false,
        }
    };
    let hello = json!({"type": "hello", "role": role, "rate_hz": rate_hz, "max_rate_hz": state.station.config.stream.max_rate_hz});
    if !push(&tx, hello.to_string(), &mut dropped) {
        return;
    }
    let mut last_jog = Instant::now();
    let mut shutdown = state.shutdown.clone();
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            _ = interval.tick() => {
                while samples.next(&mut sample) == ReadOutcome::Record {
                    decimator.add(&sample);
                }
                if let Some(mut frame) = decimator.frame() {
                    frame["dropped"] = json!(dropped);
                    frame["lost"] = json!(samples.lost());
                    if !push(&tx, frame.to_string(), &mut dropped) {
                        break;
                    }
                }
            }
            event = events.recv() => match event {
                Ok(text) => {
                    if !push(&tx, text, &mut dropped) {
                        break;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => dropped += n,
                Err(broadcast::error::RecvError::Closed) => break,
            },
            incoming = source.next() => {
                let Some(Ok(message)) = incoming else { break };
                let text = match message {
                    Message::Text(t) => t.to_string(),
                    Message::Close(_) => break,
                    _ => continue,
                };
                let reply = match serde_json::from_str::<Incoming>(&text) {
                    Err(e) => json!({"type": "error", "code": "invalid_message", "message": e.to_string()}),
                    Ok(Incoming::Ping) => json!({"type": "pong"}),
                    Ok(Incoming::Rate { rate_hz }) => {
                        let max = state.station.config.stream.max_rate_hz;
                        if rate_ok(rate_hz, max) {
                            interval = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
                            interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                            json!({"type": "rate", "rate_hz": rate_hz})
                        } else {
                            json!({"type": "error", "code": "invalid_rate", "message": format!("rate_hz must be in [{MIN_STREAM_RATE_HZ}, {max}]")})
                        }
                    }
                    Ok(Incoming::Jog { velocity }) => {
                        last_jog = Instant::now();
                        jog(&state, role, lease_id.as_deref(), velocity).await
                    }
                };
                if !push(&tx, reply.to_string(), &mut dropped) {
                    break;
                }
            }
        }
    }
    // A jogging client that goes away stops its jog at once rather than after the heartbeat.
    if last_jog.elapsed() < Duration::from_secs(1) {
        let handle = state.station.runtime.clone();
        let _ = tokio::task::spawn_blocking(move || handle.jog(Vector2::zeros())).await;
    }
    drop(tx);
    let _ = writer.await;
}

async fn jog(state: &SharedState, role: Role, lease_id: Option<&str>, velocity: [f64; 2]) -> Value {
    let check = super::access::require(role, Role::Operator).and_then(|()| {
        state
            .lease
            .lock()
            .map_err(ApiError::internal)?
            .check(lease_id, Instant::now())
    });
    if let Err(e) = check {
        return json!({"type": "error", "code": e.code, "message": e.message});
    }
    let v = Vector2::from(velocity);
    let handle = state.station.runtime.clone();
    match tokio::task::spawn_blocking(move || handle.jog(v)).await {
        Ok(Ok(_)) => json!({"type": "jog", "ok": true}),
        Ok(Err(e)) => {
            let e = super::routes::command_error(e);
            json!({"type": "error", "code": e.code, "message": e.message})
        }
        Err(e) => json!({"type": "error", "code": "internal", "message": e.to_string()}),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origins_are_checked_against_the_host_and_the_list() {
        let allowed = vec!["http://localhost:5173".to_string()];
        assert!(origin_allowed(None, Some("127.0.0.1:8080"), &allowed));
        assert!(origin_allowed(
            Some("http://127.0.0.1:8080"),
            Some("127.0.0.1:8080"),
            &allowed
        ));
        assert!(origin_allowed(
            Some("http://localhost:5173"),
            Some("127.0.0.1:8080"),
            &allowed
        ));
        assert!(!origin_allowed(
            Some("http://evil.example"),
            Some("127.0.0.1:8080"),
            &allowed
        ));
    }

    #[test]
    fn frames_carry_the_interval_min_and_max() {
        let mut d = Decimator::default();
        assert!(d.frame().is_none());
        for (k, e) in [0.001, -0.002, 0.0005].into_iter().enumerate() {
            d.add(&Sample {
                seq: k as u64,
                error_m: Vector2::new(e, -e),
                ..Sample::default()
            });
        }
        let f = d.frame().unwrap();
        assert_eq!(f["seq"], 2);
        assert_eq!(f["samples"], 3);
        assert_eq!(f["error_min_m"][0], -0.002);
        assert_eq!(f["error_max_m"][0], 0.001);
        assert_eq!(f["error_max_m"][1], 0.002);
        assert!(d.frame().is_none());
    }
}
