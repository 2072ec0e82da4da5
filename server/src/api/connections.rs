//! The server's own accept loop, on a thread of its own (`trident-http`), so that stopping
//! the robot never waits behind other work.
//!
//! - Connections are accepted, read and written on that thread's runtime, whose only other
//!   work is answering stop and e-stop. Every other request is handed to the caller's runtime
//!   (the "work" runtime, where CPU and file work goes on to its bounded blocking pool, see
//!   [`super::pool`]). A stop is answered inline: no request, preview, download or flood on
//!   the work runtime can delay it.
//! - Each connection is admitted by [`Admission`]: in full up to the caps (in all and per
//!   client address), then a small reserve that may only stop or e-stop; beyond that it takes
//!   the place of the oldest connection that has not shown a valid token ([`Tenants`]), stop
//!   only, and is refused only when every open connection has shown one.
//! - TLS handshakes run on the work runtime, never on this thread: a flood of them costs the
//!   work runtime CPU, not the stop's answer.
//! - Timeouts: the headers of each request (and the keep-alive wait) within
//!   `header_read_timeout_s`, its body within `body_read_timeout_s`, and no connection on
//!   which nothing moved for `idle_timeout_s`.
//! - URIs over [`MAX_URI_BYTES`] answer 414, headers over [`MAX_HEADER_BYTES`] 431, both in
//!   the API's error shape.
//! - With TLS ([`super::tls`]) every connection is a TLS one; a plain-HTTP request is told so
//!   and closed.

use std::convert::Infallible;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::ConnectInfo;
use axum::http::{HeaderValue, Method, Request, StatusCode, header};
use axum::response::{IntoResponse, Response};
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::watch;
use tower::ServiceExt;

use super::admission::{Admission, Admit, Caps};
use super::error::ApiError;
use super::tenants::{Tenant, Tenants};
use super::tls::{HANDSHAKE_RECORD, Tls, plain_http_refusal};
use crate::config::HttpConfig;
use crate::http::auth::{Tokens, bearer_token};

/// The longest request target (path and query) served [bytes]; longer ones answer 414.
pub const MAX_URI_BYTES: usize = 8 * 1024;
/// The most header bytes (names and values) a request may carry; more answer 431.
pub const MAX_HEADER_BYTES: usize = 16 * 1024;
/// What hyper itself buffers per connection [bytes]: beyond it (4× the header limit) it
/// answers 431 on its own, without a body.
const READ_BUFFER_BYTES: usize = 64 * 1024;
/// File descriptors kept for run files, the renderer and the rest, below the limit.
pub const FD_RESERVE: u64 = 256;
/// A reserve connection (stop only) gets at most this long for its request's headers.
const RESERVE_HEADER_TIMEOUT: Duration = Duration::from_secs(2);
/// The kernel send buffer of each connection [bytes] (the kernel doubles it for bookkeeping):
/// a client that stops reading backs up into its own frame queue (where frames are dropped and
/// counted), not into megabytes of stale data in the kernel.
pub const SEND_BUFFER_BYTES: usize = 64 * 1024;

/// The timeouts and caps, from the configuration.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// See [`HttpConfig::header_read_timeout_s`].
    pub header_read_timeout: Duration,
    /// See [`HttpConfig::body_read_timeout_s`].
    pub body_read_timeout: Duration,
    /// See [`HttpConfig::idle_timeout_s`].
    pub idle_timeout: Duration,
    /// The connection caps, fitted to the file-descriptor limit.
    pub caps: Caps,
}

impl Limits {
    /// The configuration's limits, the caps lowered to fit `fd_limit` open files (less
    /// [`FD_RESERVE`]).
    pub fn new(http: &HttpConfig, fd_limit: Option<u64>) -> Self {
        let mut caps = Caps {
            total: http.max_connections,
            per_client: http.max_connections_per_client,
            stop_reserve: http.stop_reserve_connections,
        };
        if let Some(limit) = fd_limit {
            let room = limit.saturating_sub(FD_RESERVE) as usize;
            caps.stop_reserve = caps.stop_reserve.min(room / 2);
            caps.total = caps.total.min(room - caps.stop_reserve).max(1);
        }
        Self {
            header_read_timeout: Duration::from_secs_f64(http.header_read_timeout_s),
            body_read_timeout: Duration::from_secs_f64(http.body_read_timeout_s),
            idle_timeout: Duration::from_secs_f64(http.idle_timeout_s),
            caps,
        }
    }
}

/// Raise the soft limit on open files to the hard limit; the limit in effect afterwards.
pub fn raise_fd_limit() -> Option<u64> {
    use nix::sys::resource::{Resource, getrlimit, setrlimit};
    let (soft, hard) = getrlimit(Resource::RLIMIT_NOFILE).ok()?;
    if soft < hard && setrlimit(Resource::RLIMIT_NOFILE, hard, hard).is_ok() {
        return Some(hard);
    }
    Some(soft)
}

/// The soft limit on open files now.
pub fn fd_limit() -> Option<u64> {
    nix::sys::resource::getrlimit(nix::sys::resource::Resource::RLIMIT_NOFILE)
        .ok()
        .map(|(soft, _)| soft)
}

/// Counters for `/metrics`.
#[derive(Debug, Default)]
pub struct ConnectionStats {
    /// Connections accepted.
    pub accepted: AtomicU64,
    /// Connections closed at once: over every cap and the reserve, with nothing to evict.
    pub refused: AtomicU64,
    /// Connections without a valid token closed to make room for a newcomer.
    pub evicted: AtomicU64,
    /// Connections served only to stop (over a cap).
    pub reserve_admitted: AtomicU64,
    /// Connections closed for moving no byte for `idle_timeout_s`.
    pub idle_closed: AtomicU64,
    /// TLS handshakes that failed or did not finish in time, and plain HTTP on the TLS port.
    pub tls_failed: AtomicU64,
    /// `accept` failures (e.g. out of file descriptors).
    pub accept_errors: AtomicU64,
    /// Connections open now: served in full.
    pub open_full: AtomicU64,
    /// Connections open now: reserve (stop only).
    pub open_reserve: AtomicU64,
}

/// What the front thread needs.
struct Front {
    app: Router,
    work: tokio::runtime::Handle,
    limits: Limits,
    admission: Mutex<Admission>,
    tenants: Mutex<Tenants>,
    tls: Option<Tls>,
    tokens: Tokens,
    stats: Arc<ConnectionStats>,
}

/// What the front thread serves, and with what.
pub struct Serving {
    /// The whole router.
    pub app: Router,
    /// Where every request but stop and e-stop is handled.
    pub work: tokio::runtime::Handle,
    /// Timeouts and caps.
    pub limits: Limits,
    /// HTTPS, if configured.
    pub tls: Option<Tls>,
    /// The tokens: a connection that shows one is never evicted.
    pub tokens: Tokens,
    /// Counters for `/metrics`.
    pub stats: Arc<ConnectionStats>,
}

/// The front thread, serving until `stop` becomes true; `done` is sent when it has finished
/// (its connections closed or cut after a grace period).
pub fn spawn(
    serving: Serving,
    listener: std::net::TcpListener,
    stop: watch::Receiver<bool>,
    done: tokio::sync::oneshot::Sender<std::io::Result<()>>,
) -> std::io::Result<()> {
    let front = Arc::new(Front {
        app: serving.app,
        work: serving.work,
        limits: serving.limits,
        admission: Mutex::new(Admission::new(serving.limits.caps)),
        tenants: Mutex::new(Tenants::default()),
        tls: serving.tls,
        tokens: serving.tokens,
        stats: serving.stats,
    });
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .thread_name("trident-http-blocking")
        .build()?;
    std::thread::Builder::new()
        .name("trident-http".into())
        .spawn(move || {
            let result = runtime.block_on(accept_loop(listener, front, stop));
            // Connections still open after the grace period are cut here.
            runtime.shutdown_timeout(Duration::from_millis(100));
            let _ = done.send(result);
        })?;
    Ok(())
}

async fn accept_loop(
    listener: std::net::TcpListener,
    front: Arc<Front>,
    mut stop: watch::Receiver<bool>,
) -> std::io::Result<()> {
    listener.set_nonblocking(true)?;
    let listener = tokio::net::TcpListener::from_std(listener)?;
    let connections_stop = stop.clone();
    loop {
        tokio::select! {
            _ = stop.wait_for(|s| *s) => break,
            accepted = listener.accept() => match accepted {
                Ok((tcp, peer)) => admit(&front, tcp, peer, &connections_stop),
                Err(_) => {
                    // Out of file descriptors or similar: the connections that hold them
                    // time out; try again shortly rather than spin.
                    front.stats.accept_errors.fetch_add(1, Ordering::Relaxed);
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            },
        }
    }
    drop(listener);
    // Graceful: open connections finish their current request (they were told to stop).
    let grace = Instant::now() + Duration::from_secs(2);
    while Instant::now() < grace
        && front
            .admission
            .lock()
            .is_ok_and(|a| a.full() + a.stop_only() > 0)
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}

fn admit(front: &Arc<Front>, tcp: TcpStream, peer: SocketAddr, stop: &watch::Receiver<bool>) {
    front.stats.accepted.fetch_add(1, Ordering::Relaxed);
    let mut admit = front
        .admission
        .lock()
        .map_or(Admit::Refused, |mut a| a.admit(peer.ip()));
    if admit == Admit::Refused
        && front
            .tenants
            .lock()
            .is_ok_and(|mut t| t.evict_oldest_untrusted())
    {
        front.stats.evicted.fetch_add(1, Ordering::Relaxed);
        admit = Admit::InPlaceOfEvicted;
    }
    let open = match admit {
        Admit::Refused => {
            front.stats.refused.fetch_add(1, Ordering::Relaxed);
            return; // dropping `tcp` closes it
        }
        Admit::Full => &front.stats.open_full,
        Admit::StopOnly | Admit::InPlaceOfEvicted => {
            front.stats.reserve_admitted.fetch_add(1, Ordering::Relaxed);
            &front.stats.open_reserve
        }
    };
    open.fetch_add(1, Ordering::Relaxed);
    let _ = tcp.set_nodelay(true);
    let _ =
        nix::sys::socket::setsockopt(&tcp, nix::sys::socket::sockopt::SndBuf, &SEND_BUFFER_BYTES);
    let Ok((tenant_id, tenant)) = front.tenants.lock().map(|mut t| t.join()) else {
        return;
    };
    let slot = Slot {
        front: front.clone(),
        client: peer.ip(),
        admit,
        tenant_id,
    };
    let front = front.clone();
    let stop = stop.clone();
    tokio::spawn(async move {
        let activity = Arc::new(Activity::now());
        let io = Watched {
            io: tcp,
            activity: activity.clone(),
            _slot: slot,
        };
        match front.tls.clone() {
            None => serve(io, peer, admit, activity, &front, tenant, stop).await,
            Some(tls) => {
                // On the work runtime: the handshake's CPU never delays a stop here.
                let mut handshake =
                    front
                        .work
                        .spawn(handshake(io, tls, front.limits.header_read_timeout));
                let done = tokio::select! {
                    done = &mut handshake => done.ok().flatten(),
                    _ = tenant.evicted() => {
                        handshake.abort();
                        None
                    }
                };
                let Some(io) = done else {
                    front.stats.tls_failed.fetch_add(1, Ordering::Relaxed);
                    return;
                };
                serve(io, peer, admit, activity, &front, tenant, stop).await;
            }
        }
    });
}

/// The TLS handshake, within `timeout`; a client speaking plain HTTP is told to use HTTPS.
async fn handshake(
    mut io: Watched,
    tls: Tls,
    timeout: Duration,
) -> Option<tokio_rustls::server::TlsStream<Watched>> {
    let mut first = [0u8; 1];
    match tokio::time::timeout(timeout, io.io.peek(&mut first)).await {
        Ok(Ok(1)) if first[0] == HANDSHAKE_RECORD => {}
        Ok(Ok(1)) => {
            let _ = tokio::time::timeout(timeout, async {
                let _ = io.write_all(plain_http_refusal()).await;
                let _ = io.shutdown().await;
            })
            .await;
            return None;
        }
        _ => return None,
    }
    tokio::time::timeout(timeout, tls.acceptor.accept(io))
        .await
        .ok()?
        .ok()
}

async fn serve<I>(
    io: I,
    peer: SocketAddr,
    admit: Admit,
    activity: Arc<Activity>,
    front: &Arc<Front>,
    tenant: Arc<Tenant>,
    mut stop: watch::Receiver<bool>,
) where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let stop_only = admit != Admit::Full;
    let limits = front.limits;
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(if stop_only {
            limits.header_read_timeout.min(RESERVE_HEADER_TIMEOUT)
        } else {
            limits.header_read_timeout
        })
        .max_buf_size(READ_BUFFER_BYTES)
        .keep_alive(!stop_only);
    let dispatch = front.clone();
    let shown = tenant.clone();
    let service = hyper::service::service_fn(move |request: Request<Incoming>| {
        let front = dispatch.clone();
        if shows_a_token(&front.tokens, &request) {
            shown.trust();
        }
        async move { Ok::<_, Infallible>(dispatch_request(front, peer, stop_only, request).await) }
    });
    let connection = builder
        .serve_connection(TokioIo::new(io), service)
        .with_upgrades();
    tokio::pin!(connection);
    let mut watchdog = tokio::time::interval(Duration::from_millis(500));
    let mut stopping = false;
    loop {
        tokio::select! {
            _ = connection.as_mut() => break,
            _ = tenant.evicted() => break,
            _ = stop.wait_for(|s| *s), if !stopping => {
                connection.as_mut().graceful_shutdown();
                stopping = true;
            }
            _ = watchdog.tick() => {
                if activity.idle_for() > limits.idle_timeout {
                    front.stats.idle_closed.fetch_add(1, Ordering::Relaxed);
                    break;
                }
            }
        }
    }
}

/// Whether `request` carries a valid token (the bearer header, or a stream's `?token=`).
fn shows_a_token<B>(tokens: &Tokens, request: &Request<B>) -> bool {
    let header = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(bearer_token);
    let query = request
        .uri()
        .query()
        .and_then(|q| q.split('&').find_map(|pair| pair.strip_prefix("token=")));
    header
        .into_iter()
        .chain(query)
        .any(|t| tokens.role_of(t.trim()).is_some())
}

/// Whether a request is a stop or an e-stop (answered on the front thread).
pub fn is_stop(method: &Method, path: &str) -> bool {
    method == Method::POST && matches!(path, "/api/motion/stop" | "/api/motion/estop")
}

/// 414 or 431 for a request over the limits, in the API's shape.
pub fn oversized<B>(request: &Request<B>) -> Option<ApiError> {
    let target = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if target > MAX_URI_BYTES {
        return Some(ApiError::new(
            StatusCode::URI_TOO_LONG,
            "uri_too_long",
            format!("the request target is {target} bytes; at most {MAX_URI_BYTES}"),
        ));
    }
    let headers: usize = request
        .headers()
        .iter()
        .map(|(name, value)| name.as_str().len() + value.len())
        .sum();
    if headers > MAX_HEADER_BYTES {
        return Some(ApiError::new(
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "headers_too_large",
            format!("the headers are {headers} bytes; at most {MAX_HEADER_BYTES}"),
        ));
    }
    None
}

async fn dispatch_request(
    front: Arc<Front>,
    peer: SocketAddr,
    stop_only: bool,
    request: Request<Incoming>,
) -> Response {
    if let Some(e) = oversized(&request) {
        return e.into_response();
    }
    let stop = is_stop(request.method(), request.uri().path());
    if stop_only && !stop {
        let mut response = ApiError {
            retry_after_s: Some(1),
            ..ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "too_many_connections",
                "the server is at its connection limit: only stop and e-stop are served on this connection; retry",
            )
        }
        .into_response();
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        return response;
    }
    let (mut parts, body) = request.into_parts();
    parts.extensions.insert(ConnectInfo(peer));
    let body = axum::body::Body::new(DeadlineBody::new(body, front.limits.body_read_timeout));
    let request = Request::from_parts(parts, body);
    let app = front.app.clone();
    if stop {
        // Inline, on this thread: nothing else runs here.
        return app.oneshot(request).await.into_response();
    }
    match front.work.spawn(app.oneshot(request)).await {
        Ok(response) => response.into_response(),
        Err(e) => ApiError::internal(e).into_response(),
    }
}

/// A connection's slot in [`Admission`], given back when the connection (or the WebSocket it
/// became) closes.
struct Slot {
    front: Arc<Front>,
    client: IpAddr,
    admit: Admit,
    tenant_id: u64,
}

impl Drop for Slot {
    fn drop(&mut self) {
        if let Ok(mut a) = self.front.admission.lock() {
            a.release(self.client, self.admit);
        }
        if let Ok(mut t) = self.front.tenants.lock() {
            t.leave(self.tenant_id);
        }
        let open = match self.admit {
            Admit::Full => &self.front.stats.open_full,
            Admit::StopOnly | Admit::InPlaceOfEvicted => &self.front.stats.open_reserve,
            Admit::Refused => return,
        };
        open.fetch_sub(1, Ordering::Relaxed);
    }
}

fn epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// When a byte last moved on a connection [ms since the process's epoch].
#[derive(Debug)]
struct Activity(AtomicU64);

impl Activity {
    fn now() -> Self {
        let a = Self(AtomicU64::new(0));
        a.touch();
        a
    }

    fn touch(&self) {
        self.0
            .store(epoch().elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    fn idle_for(&self) -> Duration {
        let last = Duration::from_millis(self.0.load(Ordering::Relaxed));
        epoch().elapsed().saturating_sub(last)
    }
}

/// A connection's socket, noting every byte that moves and holding the connection's slot.
struct Watched {
    io: TcpStream,
    activity: Arc<Activity>,
    _slot: Slot,
}

impl AsyncRead for Watched {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let polled = Pin::new(&mut this.io).poll_read(cx, buf);
        if buf.filled().len() > before {
            this.activity.touch();
        }
        polled
    }
}

impl AsyncWrite for Watched {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.io).poll_write(cx, data);
        if matches!(polled, Poll::Ready(Ok(n)) if n > 0) {
            this.activity.touch();
        }
        polled
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_shutdown(cx)
    }
}

/// The request body must arrive by a deadline.
struct DeadlineBody {
    inner: Incoming,
    deadline: Pin<Box<tokio::time::Sleep>>,
    timeout: Duration,
}

impl DeadlineBody {
    fn new(inner: Incoming, timeout: Duration) -> Self {
        Self {
            inner,
            deadline: Box::pin(tokio::time::sleep(timeout)),
            timeout,
        }
    }
}

/// The body did not arrive in time.
#[derive(Debug, thiserror::Error)]
#[error("the request body did not arrive within {0:?}")]
struct BodyTimeout(Duration);

impl http_body::Body for DeadlineBody {
    type Data = axum::body::Bytes;
    type Error = axum::BoxError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        let this = self.get_mut();
        if let Poll::Ready(frame) = Pin::new(&mut this.inner).poll_frame(cx) {
            return Poll::Ready(frame.map(|f| f.map_err(Into::into)));
        }
        if this.deadline.as_mut().poll(cx).is_ready() {
            return Poll::Ready(Some(Err(BodyTimeout(this.timeout).into())));
        }
        Poll::Pending
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_posts_to_the_two_stop_routes_are_stops() {
        assert!(is_stop(&Method::POST, "/api/motion/estop"));
        assert!(is_stop(&Method::POST, "/api/motion/stop"));
        assert!(!is_stop(&Method::GET, "/api/motion/estop"));
        assert!(!is_stop(&Method::POST, "/api/motion/start"));
        assert!(!is_stop(&Method::POST, "/api/motion/estop/"));
    }

    #[test]
    fn long_targets_are_414_and_large_headers_431() {
        let long = format!("/api/state?{}", "a".repeat(MAX_URI_BYTES));
        let request = Request::get(long).body(()).unwrap();
        assert_eq!(
            oversized(&request).unwrap().status,
            StatusCode::URI_TOO_LONG
        );
        let mut request = Request::get("/api/state").body(()).unwrap();
        for i in 0..20 {
            request.headers_mut().insert(
                axum::http::HeaderName::try_from(format!("x-filler-{i}")).unwrap(),
                HeaderValue::from_str(&"b".repeat(1000)).unwrap(),
            );
        }
        assert_eq!(oversized(&request).unwrap().code, "headers_too_large");
        assert!(oversized(&Request::get("/api/state").body(()).unwrap()).is_none());
    }

    #[test]
    fn the_caps_fit_the_descriptor_limit() {
        let http = HttpConfig::default();
        let roomy = Limits::new(&http, Some(1 << 20));
        assert_eq!(roomy.caps.total, http.max_connections);
        assert_eq!(roomy.caps.stop_reserve, http.stop_reserve_connections);
        let tight = Limits::new(&http, Some(1024));
        assert!(
            tight.caps.total + tight.caps.stop_reserve <= (1024 - FD_RESERVE) as usize,
            "{:?}",
            tight.caps
        );
        assert!(tight.caps.stop_reserve > 0);
    }
}
