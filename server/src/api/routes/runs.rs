//! The recorded runs: `GET /api/runs` (a page of them), `/api/runs/{id}` (a manifest), a
//! run's files — its samples as CSV, its MCAP recording, and a rerun recording made from it —
//! and `POST /api/runs/{id}/replay` (a job: the run replayed through the loop, or a what-if).
//! Files are streamed, never read whole into memory.

use axum::Json;
use axum::body::Body;
use axum::extract::{Path, Query, State};
#[cfg(not(feature = "rerun"))]
use axum::http::StatusCode;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa::IntoParams;

use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors, BusyErrors, RunErrors};
use crate::api::extract::{Caller, JsonBody, no_run};
use crate::api::responses::RunsResponse;
use crate::http::auth::{Role, require};
use crate::recording::Manifest;
use crate::replay::ReplayRequest;
use crate::station::jobs::JobView;

/// `?offset=&limit=` of `/api/runs`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub(super) struct RunsQuery {
    /// Runs to skip, newest first (default 0).
    #[serde(default)]
    offset: usize,
    /// Runs in this page: 1 to 1000 (default 100).
    #[param(minimum = 1, maximum = 1000)]
    limit: Option<usize>,
}

/// The most runs one page of `/api/runs` holds.
pub const MAX_RUNS_PAGE: usize = 1000;

/// Recorded runs, newest first, a page at a time, with their metrics (from the recorder's
/// index: no file is read).
#[utoipa::path(get, path = "/api/runs", tag = "runs", params(RunsQuery),
    responses(
        (status = 200, description = "a page of runs; `next_offset` asks for the next", body = RunsResponse),
        (status = 400, description = "a bad offset or limit", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn runs(
    State(state): State<SharedState>,
    _caller: Caller,
    query: Result<Query<RunsQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<RunsResponse>, ApiError> {
    let Query(query) = query.map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?;
    let limit = query.limit.unwrap_or(100);
    if !(1..=MAX_RUNS_PAGE).contains(&limit) {
        return Err(ApiError::bad_request(
            "invalid_query",
            format!("limit must be 1 to {MAX_RUNS_PAGE}"),
        )
        .with_field("limit"));
    }
    Ok(Json(state.station.runs_page(query.offset, limit)))
}

/// One run's manifest.
#[utoipa::path(get, path = "/api/runs/{id}", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "the manifest", body = Manifest),
        RunErrors, AuthErrors,
    ))]
pub(super) async fn run(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<Manifest>, ApiError> {
    state
        .station
        .runs
        .get(&id)
        .map(Json)
        .ok_or_else(|| no_run(&id))
}

/// A run's every cycle as CSV, streamed from the file (complete rows only).
#[utoipa::path(get, path = "/api/runs/{id}/samples.csv", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "one row per control cycle (the run schema's columns)", content_type = "text/csv", body = String),
        RunErrors, AuthErrors, BusyErrors,
    ))]
pub(super) async fn run_csv(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let path = state
        .station
        .runs
        .samples_path(&id)
        .ok_or_else(|| no_run(&id))?;
    let file = tokio::fs::File::open(&path)
        .await
        .map_err(|_| no_run(&id))?;
    // Complete rows only: a run still recording (or cut by a crash) may end mid-line.
    let complete = complete_length(&state, &path).await?;
    let body = Body::from_stream(file_body::first_bytes(file, complete));
    Ok(attachment(
        "text/csv; charset=utf-8",
        &format!("{id}.csv"),
        None,
        body,
    ))
}

const OCTET_STREAM: &str = "application/octet-stream";

/// `body` as a download named `filename`, of `length` bytes where known.
pub(super) fn attachment(
    content_type: &str,
    filename: &str,
    length: Option<u64>,
    body: Body,
) -> Response {
    let mut response = (
        [
            (header::CONTENT_TYPE, content_type.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{filename}\""),
            ),
        ],
        body,
    )
        .into_response();
    if let Some(length) = length {
        response
            .headers_mut()
            .insert(header::CONTENT_LENGTH, length.into());
    }
    response
}

/// The length of `path` up to and including its last newline.
async fn complete_length(state: &SharedState, path: &std::path::Path) -> Result<u64, ApiError> {
    let path = path.to_path_buf();
    state
        .pool
        .run(move || -> std::io::Result<u64> {
            use std::io::{Read, Seek, SeekFrom};
            let mut f = std::fs::File::open(&path)?;
            let len = f.metadata()?.len();
            // Look back from the end for the last newline, a block at a time.
            let mut end = len;
            let mut block = [0u8; 4096];
            while end > 0 {
                let start = end.saturating_sub(block.len() as u64);
                f.seek(SeekFrom::Start(start))?;
                let chunk = &mut block[..(end - start) as usize];
                f.read_exact(chunk)?;
                if let Some(i) = chunk.iter().rposition(|b| *b == b'\n') {
                    return Ok(start + i as u64 + 1);
                }
                end = start;
            }
            Ok(0)
        })
        .await?
        .map_err(ApiError::internal)
}

/// A file's first bytes as a response body, in chunks (never the whole file in memory).
mod file_body {
    use futures_util::Stream;
    use tokio::io::AsyncReadExt;

    /// The first `limit` bytes of `file`, 64 KiB at a time.
    pub fn first_bytes(
        file: tokio::fs::File,
        limit: u64,
    ) -> impl Stream<Item = std::io::Result<Vec<u8>>> + Send {
        futures_util::stream::unfold((file.take(limit), false), |(mut f, done)| async move {
            if done {
                return None;
            }
            let mut buf = vec![0u8; 64 * 1024];
            match f.read(&mut buf).await {
                Ok(0) => None,
                Ok(n) => {
                    buf.truncate(n);
                    Some((Ok(buf), (f, false)))
                }
                Err(e) => Some((Err(e), (f, true))),
            }
        })
    }
}

/// A run as MCAP (`run.mcap`: the live Foxglove view's channels), streamed from the file; a
/// run still recording (or cut by a crash) is served as far as it is written, which MCAP
/// readers read without its summary.
#[utoipa::path(get, path = "/api/runs/{id}/recording.mcap", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "open in Foxglove, or read with the `mcap` libraries", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 404, description = "no such run, or it was recorded without MCAP", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn run_mcap(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let path = state
        .station
        .runs
        .mcap_path(&id)
        .ok_or_else(|| no_run(&id))?;
    let file = tokio::fs::File::open(&path)
        .await
        .map_err(|_| ApiError::not_found(format!("run {id:?} has no MCAP recording")))?;
    let len = file.metadata().await.map_err(ApiError::internal)?.len();
    let body = Body::from_stream(file_body::first_bytes(file, len));
    Ok(attachment(
        OCTET_STREAM,
        &format!("{id}.mcap"),
        Some(len),
        body,
    ))
}

/// A run as a rerun recording (`.rrd`).
#[utoipa::path(get, path = "/api/runs/{id}/recording.rrd", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "open with `rerun FILE.rrd`", content_type = "application/octet-stream", body = Vec<u8>),
        RunErrors,
        (status = 422, description = "the run's CSV cannot be read", body = ErrorBody),
        (status = 501, description = "built without rerun", body = ErrorBody),
        AuthErrors, BusyErrors,
    ))]
pub(super) async fn run_rrd(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let manifest = state.station.runs.get(&id).ok_or_else(|| no_run(&id))?;
    let bytes = export_rrd(state.clone(), manifest).await?;
    Ok(attachment(
        OCTET_STREAM,
        &format!("{id}.rrd"),
        None,
        Body::from(bytes),
    ))
}

#[cfg(feature = "rerun")]
async fn export_rrd(state: SharedState, manifest: Manifest) -> Result<Vec<u8>, ApiError> {
    let outline = crate::api::snapshot::outline(&state);
    let path = state
        .station
        .runs
        .samples_path(&manifest.header.id)
        .ok_or_else(|| no_run(&manifest.header.id))?;
    // Reading and encoding a long run takes a while: off the async workers.
    let jobs = state.pool.clone();
    jobs.run(move || {
        let rows = crate::run_row::read_rows_file(&path)
            .map_err(|e| ApiError::unprocessable("unreadable_run", e.to_string()))?;
        crate::viewer::export::run_to_rrd(&state.station.robot, &outline, &manifest, &rows)
            .map_err(|e| ApiError::unprocessable("unreadable_run", e.0))
    })
    .await?
}

#[cfg(not(feature = "rerun"))]
async fn export_rrd(_state: SharedState, _manifest: Manifest) -> Result<Vec<u8>, ApiError> {
    Err(ApiError::new(
        StatusCode::NOT_IMPLEMENTED,
        "rerun_unavailable",
        crate::viewer::unavailable().0,
    ))
}

/// Replay run `id` through the loop — the same loop code fed the recorded inputs, every
/// cycle's sample compared bit for bit — or, with `what_if`, re-simulate its commands with
/// other gains, another controller, model or plant (a new run, `derived_from` this one), as a
/// computing job (operator; it moves nothing). The job's result: `{kind: "replay", cycles,
/// mismatches, first_mismatch, build_matches, truncated, …}` or `{kind: "what-if", run,
/// recorded, what_if, …}`.
#[utoipa::path(post, path = "/api/runs/{id}/replay", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    request_body = ReplayRequest,
    responses(
        (status = 202, description = "accepted (it may wait for another computing job)", body = JobView,
            headers(("location" = String, description = "the job"))),
        (status = 422, description = "the run has no MCAP file, or the what-if's changes do not fit", body = ErrorBody),
        RunErrors, AuthErrors, BodyErrors, BusyErrors,
    ))]
pub(super) async fn replay(
    State(state): State<SharedState>,
    caller: Caller,
    Path(id): Path<String>,
    JsonBody(request): JsonBody<ReplayRequest>,
) -> Result<Response, ApiError> {
    require(caller.role, Role::Operator)?;
    caller.within_rate(&state)?;
    if state.station.runs.get(&id).is_none() {
        return Err(no_run(&id));
    }
    let station = state.station.clone();
    let job = state
        .pool
        .run(move || station.start_replay(id, request))
        .await?
        .map_err(super::jobs::start_refusal)?;
    super::jobs::log_started(&state, &caller, &job);
    Ok(super::jobs::accepted(job))
}
