//! The web server: REST and WebSocket API over the runtime.
//!
//! `app(state)` is the whole router (tested in-process with `oneshot`); `run(listener, state,
//! shutdown)` serves it until `shutdown` resolves, so tests bind port 0.
//!
//! - [`connections`]: the accept loop on its own thread — timeouts, connection caps
//!   ([`admission`]; eviction of connections without a token when full, [`tenants`]), TLS
//!   ([`tls`]; handshakes on the work runtime), and stop/e-stop answered there, behind no
//!   other work.
//! - [`pool`]: CPU and file work, bounded, off the async workers.
//! - [`access`]: the control lease, the rate limit (tokens and roles, the error shape and the
//!   embedded files are [`crate::http`]'s, shared with the fleet page).
//! - [`responses`]: the response bodies (pure); request bodies are [`crate::requests`].
//! - [`routes`]: the handlers, each documented where it is registered.
//! - [`snapshot`]: PNG snapshots (the renderer behind a concurrency limit).
//! - [`stream`]: the `/api/stream` WebSocket.
//! - [`metrics`]: Prometheus text.
//! - [`openapi`]: the OpenAPI 3.1 document, generated from the handlers and their types.

pub mod access;
pub mod admission;
pub mod connections;
pub mod error_sets;
pub mod extract;
pub mod metrics;
pub mod openapi;
pub mod pool;
pub mod responses;
pub mod routes;
pub mod snapshot;
pub mod stream;
pub mod tenants;
pub mod tls;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::Router;
use axum::extract::DefaultBodyLimit;
use tokio::net::TcpListener;

pub use crate::http::{assets, error};
use crate::station::Station;
pub use crate::station::alarms;
use access::{LeaseBook, RateLimiter, Tokens};

/// Counters for `/metrics` that the API keeps itself.
#[derive(Debug, Default)]
pub struct ApiCounters {
    /// Requests by (route, status).
    pub requests: Mutex<HashMap<(String, u16), u64>>,
    /// WebSocket clients connected now.
    pub stream_clients: AtomicU64,
    /// Frames dropped for slow stream clients.
    pub stream_dropped_frames: AtomicU64,
}

/// Everything the handlers share: the HTTP side's own state, and the station whose views
/// and commands the handlers translate.
pub struct AppState {
    /// The robot's services.
    pub station: Arc<Station>,
    /// Tokens of the two roles.
    pub tokens: Tokens,
    /// The control lease.
    pub lease: Mutex<LeaseBook>,
    /// Per-client rate limit of mutating requests.
    pub limiter: Mutex<RateLimiter>,
    /// API-side counters.
    pub counters: ApiCounters,
    /// Becomes true when the server shuts down (stream clients close).
    pub shutdown: tokio::sync::watch::Receiver<bool>,
    /// The snapshot renderer and the live trail.
    pub snapshots: snapshot::Snapshots,
    /// CPU and file work: bounded slots off the async workers.
    pub pool: pool::WorkPool,
    /// The accept loop's counters.
    pub connections: Arc<connections::ConnectionStats>,
    /// HTTPS, when configured.
    pub tls: Option<tls::Tls>,
}

impl AppState {
    /// The HTTP side over `station`: its rate limit and work slots from the station's
    /// configuration, a free lease, no snapshot renderer yet.
    pub fn new(
        station: Arc<Station>,
        tokens: Tokens,
        tls: Option<tls::Tls>,
        shutdown: tokio::sync::watch::Receiver<bool>,
    ) -> Self {
        let http = &station.config.http;
        Self {
            limiter: Mutex::new(RateLimiter::new(
                http.rate_limit_per_s,
                http.rate_limit_burst,
            )),
            pool: pool::WorkPool::new(http.max_jobs, http.max_queued_jobs),
            station,
            tokens,
            lease: Mutex::new(LeaseBook::default()),
            counters: ApiCounters::default(),
            shutdown,
            snapshots: Default::default(),
            connections: Default::default(),
            tls,
        }
    }

    /// The control lease's holder now, if any (the fleet's status shows it).
    pub fn lease_holder(&self) -> Option<String> {
        self.lease
            .lock()
            .ok()
            .and_then(|mut l| l.view(std::time::Instant::now()))
            .map(|l| l.holder)
    }
}

/// Shared state.
pub type SharedState = Arc<AppState>;

/// The router.
pub fn app(state: SharedState) -> Router {
    let limit = state.station.config.http.body_limit_bytes;
    let (router, _doc) = routes::router().split_for_parts();
    router
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            routes::count_requests,
        ))
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::from_fn(error::one_shape))
        .with_state(state)
}

/// Serve `state` on `listener` until `shutdown` resolves.
///
/// Connections are accepted and read on a thread of their own ([`connections`]); requests
/// other than stop and e-stop are handled on the runtime this is awaited on.
pub async fn run(
    listener: TcpListener,
    state: SharedState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let trail = tokio::spawn(snapshot::follow_trail(state.clone()));
    let lapses = tokio::spawn(log_lapsed_leases(state.clone()));
    let limits = connections::Limits::new(&state.station.config.http, connections::fd_limit());
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let serving = connections::Serving {
        app: app(state.clone()),
        work: tokio::runtime::Handle::current(),
        limits,
        tls: state.tls.clone(),
        tokens: state.tokens.clone(),
        stats: state.connections.clone(),
    };
    connections::spawn(serving, listener.into_std()?, stop_rx, done_tx)?;
    shutdown.await;
    let _ = stop_tx.send(true);
    let result = done_rx.await.unwrap_or(Ok(()));
    trail.abort();
    lapses.abort();
    result
}

/// Every second: a control lease that ran out without being renewed or given back goes into
/// the event log (who held it), so the log says why the lease became free.
async fn log_lapsed_leases(state: SharedState) {
    let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
    loop {
        tick.tick().await;
        let lapsed = state
            .lease
            .lock()
            .ok()
            .and_then(|mut book| book.take_lapsed(std::time::Instant::now()));
        if let Some(lease) = lapsed {
            state.station.log_event(
                "lease-expired",
                Some(&lease.holder),
                format!(
                    "{}'s control lease ran out (not renewed or given back)",
                    lease.holder
                ),
                serde_json::json!({"holder": lease.holder}),
            );
        }
    }
}

/// Record a request for `/metrics`.
pub(crate) fn count(state: &AppState, route: &str, status: u16) {
    if let Ok(mut r) = state.counters.requests.lock() {
        *r.entry((route.to_string(), status)).or_insert(0) += 1;
    }
}

/// The stream clients counter, kept right even when a client task ends early.
pub(crate) struct ClientGuard<'a>(pub &'a AtomicU64);

impl Drop for ClientGuard<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}
