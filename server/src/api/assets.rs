//! The dashboard's files (`web/`), embedded into the binary so it runs from any folder.
//! Served without a token: the page itself holds no data; everything it shows comes from the
//! authenticated API.

use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use super::error::ApiError;

/// (path, content type, bytes).
pub const FILES: [(&str, &str, &[u8]); 6] = [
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
        "style.css",
        "text/css; charset=utf-8",
        include_bytes!("../../../web/style.css"),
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
    let (_, content_type, bytes) = FILES
        .iter()
        .find(|(p, _, _)| *p == path)
        .ok_or_else(|| ApiError::not_found(format!("no file {path:?}")))?;
    let mut response = (*bytes).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    Ok(response)
}

/// `GET /`.
pub async fn index() -> Result<Response, ApiError> {
    serve("index.html")
}

/// `GET /{file}` and `GET /vendor/{file}`.
pub async fn file(Path(path): Path<String>) -> Result<Response, ApiError> {
    serve(&path)
}

/// `GET /vendor/{file}`.
pub async fn vendor(Path(path): Path<String>) -> Result<Response, ApiError> {
    serve(&format!("vendor/{path}"))
}
