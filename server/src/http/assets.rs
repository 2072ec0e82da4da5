//! The dashboard's files (`web/`), embedded into the binary so it runs from any folder.
//! Served without a token: the page itself holds no data; everything it shows comes from the
//! authenticated API.

use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use super::error::{ApiError, ErrorBody};

/// (path, content type, bytes). The scripts are ES modules (`app.js` the entry, importing the
/// others), served as JavaScript so the browser runs them under the CSP's `'self'`.
pub const FILES: [(&str, &str, &[u8]); 33] = [
    (
        "index.html",
        "text/html; charset=utf-8",
        include_bytes!("../../../web/index.html"),
    ),
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/app.js"),
    ),
    (
        "a11y.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/a11y.js"),
    ),
    (
        "alarms.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/alarms.js"),
    ),
    (
        "api.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/api.js"),
    ),
    (
        "controller.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/controller.js"),
    ),
    (
        "dom.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/dom.js"),
    ),
    (
        "fields.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/fields.js"),
    ),
    (
        "jobs.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/jobs.js"),
    ),
    (
        "model.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/model.js"),
    ),
    (
        "bode.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/bode.js"),
    ),
    (
        "scope.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/scope.js"),
    ),
    (
        "jog.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/jog.js"),
    ),
    (
        "lease.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/lease.js"),
    ),
    (
        "motion.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/motion.js"),
    ),
    (
        "plots.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/plots.js"),
    ),
    (
        "runs.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/runs.js"),
    ),
    (
        "session.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/session.js"),
    ),
    (
        "state.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/state.js"),
    ),
    (
        "status.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/status.js"),
    ),
    (
        "stream.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/stream.js"),
    ),
    (
        "trajectory.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/trajectory.js"),
    ),
    (
        "program.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/program.js"),
    ),
    (
        "view.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/view.js"),
    ),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_bytes!("../../../web/style.css"),
    ),
    (
        "connect.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/connect.js"),
    ),
    (
        "events.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/events.js"),
    ),
    (
        "tabs.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/tabs.js"),
    ),
    (
        "toast.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/toast.js"),
    ),
    (
        "trident-layout.json",
        "application/json",
        include_bytes!("../../../assets/foxglove/trident-layout.json"),
    ),
    (
        "vendor/uPlot.iife.min.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/vendor/uPlot.iife.min.js"),
    ),
    (
        "vendor/uPlot.min.css",
        "text/css; charset=utf-8",
        include_bytes!("../../../web/vendor/uPlot.min.css"),
    ),
    (
        "vendor/uPlot-LICENSE",
        "text/plain; charset=utf-8",
        include_bytes!("../../../web/vendor/uPlot-LICENSE"),
    ),
];

/// Only our own scripts, styles and connections; nothing from elsewhere.
const CSP: &str = "default-src 'self'; connect-src 'self' ws: wss:; img-src 'self' data: blob:; \
     style-src 'self' 'unsafe-inline'; object-src 'none'; frame-ancestors 'none'";

fn serve(path: &str) -> Result<Response, ApiError> {
    serve_from(&FILES, path, CSP)
}

/// `path` from an embedded table of (path, content type, bytes), with `csp` as its
/// Content-Security-Policy; 404 in the API's shape when it is not there. (The fleet page's
/// files too.)
pub fn serve_from(
    files: &[(&str, &'static str, &'static [u8])],
    path: &str,
    csp: &'static str,
) -> Result<Response, ApiError> {
    let (_, content_type, bytes) = files
        .iter()
        .find(|(p, _, _)| *p == path)
        .ok_or_else(|| ApiError::not_found(format!("no file {path:?}")))?;
    let mut response = (*bytes).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(csp),
    );
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    Ok(response)
}

/// The dashboard (no token: it asks for one).
#[utoipa::path(get, path = "/", tag = "dashboard",
    responses((status = 200, description = "the dashboard's page", content_type = "text/html", body = String)),
    security(()))]
pub async fn index() -> Result<Response, ApiError> {
    serve("index.html")
}

/// One of the dashboard's files.
#[utoipa::path(get, path = "/{file}", tag = "dashboard",
    params(("file" = String, Path, description = "e.g. app.js, style.css")),
    responses(
        (status = 200, description = "the file", content_type = "text/plain", body = String),
        (status = 404, description = "no such file", body = ErrorBody),
    ),
    security(()))]
pub async fn file(Path(path): Path<String>) -> Result<Response, ApiError> {
    serve(&path)
}

/// One of the dashboard's third-party files.
#[utoipa::path(get, path = "/vendor/{file}", tag = "dashboard",
    params(("file" = String, Path, description = "e.g. uPlot.iife.min.js")),
    responses(
        (status = 200, description = "the file", content_type = "text/plain", body = String),
        (status = 404, description = "no such file", body = ErrorBody),
    ),
    security(()))]
pub async fn vendor(Path(path): Path<String>) -> Result<Response, ApiError> {
    serve(&format!("vendor/{path}"))
}
