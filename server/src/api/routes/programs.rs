//! `/api/programs`: motion programs (G-code or waypoint CSV) submitted as text, checked whole
//! (every error on its line and column), timed (profile or time-optimal under the torque
//! limits), kept by id, listed and deleted; `POST /api/trajectory {"program": id}` loads one.

use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use trident_control::program::{Diagnostic, ProgramFormat, ProgramSummary, Smoothing, Timing};
use utoipa::ToSchema;

use crate::api::SharedState;
use crate::api::access::{Role, require};
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::{AuthErrors, BodyErrors};
use crate::api::extract::{Caller, JsonBody};
use crate::station::programs::{self, PreviewPoint, ProgramText, StoreRefusal, StoredProgram};

/// The body a program route may take at most [bytes]: a program at its bound, JSON-escaped.
pub const PROGRAM_BODY_LIMIT_BYTES: usize = 4 * trident_control::program::MAX_PROGRAM_BYTES;

/// `POST /api/programs`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ProgramBody {
    /// A name for listings (1 to 100 characters).
    pub name: String,
    /// `gcode` or `waypoints` (CSV `x_m,y_m[,speed_m_s][,dwell_s]` with its header).
    pub format: ProgramFormat,
    /// The program (at most 512 KiB).
    pub text: String,
    /// Where the G-code's zero is in the robot frame [m] (default 0,0).
    #[serde(default)]
    pub origin_m: Option<[f64; 2]>,
    /// `profile` (default: the S-curve at the feed) or `time_optimal`.
    #[serde(default)]
    pub timing: Option<Timing>,
    /// `jerk` (default) or `none`: the time-optimal timing's smoothing.
    #[serde(default)]
    pub smoothing: Option<Smoothing>,
    /// The share of the torque limit the program may use, (0, 1] (default 0.8).
    #[serde(default)]
    pub torque_margin: Option<f64>,
}

/// A program as kept: what checking it found.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ProgramView {
    /// Its id (`prog-N`).
    pub id: String,
    /// Its name.
    pub name: String,
    /// Its format.
    pub format: ProgramFormat,
    /// The G-code's zero in the robot frame [m].
    pub origin_m: [f64; 2],
    /// Its timing.
    pub timing: Timing,
    /// Its smoothing.
    pub smoothing: Smoothing,
    /// Its torque margin.
    pub torque_margin: f64,
    /// Whether it may run: nothing moves until it is.
    pub valid: bool,
    /// Every error found, each on its line and column (1-based).
    pub errors: Vec<Diagnostic>,
    /// Warnings.
    pub warnings: Vec<Diagnostic>,
    /// Duration [s] (null when invalid).
    pub duration_s: Option<f64>,
    /// Path length [m] (null when invalid).
    pub length_m: Option<f64>,
    /// Highest |τᵢ| the model predicts per actuator [N·m] (null when invalid).
    pub peak_torque_nm: Option<[f64; 3]>,
    /// Highest path speed [m/s] (null when invalid).
    pub peak_speed_m_s: Option<f64>,
    /// The figures of a valid program.
    pub summary: Option<ProgramSummary>,
    /// How long checking took [ms].
    pub compute_ms: f64,
}

/// `GET /api/programs/{id}`: the program with its text and preview.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ProgramDetail {
    /// What checking found.
    #[serde(flatten)]
    pub program: ProgramView,
    /// The text as submitted.
    pub text: String,
    /// The path evenly in time, with how close the model's torque comes to the limit.
    pub preview: Vec<PreviewPoint>,
}

/// `GET /api/programs`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ProgramList {
    /// Every kept program, oldest first.
    pub programs: Vec<ProgramView>,
    /// Programs kept at most.
    pub max_programs: usize,
    /// Largest program text [bytes].
    pub max_program_bytes: usize,
}

fn view(p: &StoredProgram) -> ProgramView {
    ProgramView {
        id: p.id.clone(),
        name: p.source.name.clone(),
        format: p.source.format,
        origin_m: p.source.origin_m,
        timing: p.source.timing,
        smoothing: p.source.smoothing,
        torque_margin: p.source.torque_margin,
        valid: p.valid(),
        errors: p.errors.clone(),
        warnings: p.warnings.clone(),
        duration_s: p.summary.map(|s| s.duration_s),
        length_m: p.summary.map(|s| s.length_m),
        peak_torque_nm: p.summary.map(|s| s.peak_torque_nm),
        peak_speed_m_s: p.summary.map(|s| s.peak_speed_m_s),
        summary: p.summary,
        compute_ms: p.compute_ms,
    }
}

fn detail(p: &StoredProgram) -> ProgramDetail {
    ProgramDetail {
        program: view(p),
        text: p.source.text.clone(),
        preview: p.preview.clone(),
    }
}

fn refusal(e: StoreRefusal) -> ApiError {
    match e {
        // The caller's to resolve (delete one), not the server's fault: a 4xx.
        StoreRefusal::Full => ApiError::conflict("programs_full", e.to_string()),
        StoreRefusal::TooLarge(m) => {
            ApiError::new(StatusCode::PAYLOAD_TOO_LARGE, "program_too_large", m)
        }
    }
}

fn source(body: ProgramBody) -> Result<ProgramText, ApiError> {
    let name = body.name.trim().to_string();
    if name.is_empty() || name.chars().count() > 100 {
        return Err(ApiError::unprocessable(
            "invalid_program",
            "`name` must have 1 to 100 characters",
        )
        .with_field("name"));
    }
    let torque_margin = body.torque_margin.unwrap_or(0.8);
    if !(torque_margin > 0.0 && torque_margin <= 1.0) {
        return Err(ApiError::unprocessable(
            "invalid_program",
            format!("`torque_margin` must be in (0, 1], got {torque_margin}"),
        )
        .with_field("torque_margin"));
    }
    let origin_m = body.origin_m.unwrap_or([0.0, 0.0]);
    if !origin_m.iter().all(|v| v.is_finite()) {
        return Err(
            ApiError::unprocessable("invalid_program", "`origin_m` must be finite")
                .with_field("origin_m"),
        );
    }
    Ok(ProgramText {
        name,
        format: body.format,
        text: body.text,
        origin_m,
        timing: body.timing.unwrap_or_default(),
        smoothing: body.smoothing.unwrap_or_default(),
        torque_margin,
    })
}

/// Every kept program with what checking found (no text: `GET /api/programs/{id}` has it).
#[utoipa::path(get, path = "/api/programs", tag = "programs",
    responses((status = 200, description = "the programs", body = ProgramList), AuthErrors))]
pub(super) async fn list_programs(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<ProgramList> {
    Json(ProgramList {
        programs: state
            .station
            .programs
            .list()
            .iter()
            .map(|p| view(p))
            .collect(),
        max_programs: programs::MAX_PROGRAMS,
        max_program_bytes: trident_control::program::MAX_PROGRAM_BYTES,
    })
}

/// Submit a program (operator; no lease: it moves nothing): it is parsed, timed and checked
/// whole against the model the controllers cancel, and kept under a new id whether or not it
/// is valid — the errors name line and column, so the editor can mark them. 413
/// `program_too_large` above 512 KiB (naming the line that passes the bound), 409
/// `programs_full` beyond 32 kept.
#[utoipa::path(post, path = "/api/programs", tag = "programs",
    request_body = ProgramBody,
    responses(
        (status = 201, description = "checked and kept (see `valid`)", body = ProgramDetail),
        (status = 403, description = "needs the operator token (`forbidden`)", body = ErrorBody),
        (status = 413, description = "the program is too large (`program_too_large`)", body = ErrorBody),
        (status = 422, description = "a bad field (`invalid_program`)", body = ErrorBody),
        (status = 429, description = "rate limit (`rate_limited`)", body = ErrorBody),
        (status = 409, description = "the store is full (`programs_full`): delete one", body = ErrorBody),
        AuthErrors, BodyErrors,
    ))]
pub(super) async fn post_program(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<ProgramBody>,
) -> Result<(StatusCode, Json<ProgramDetail>), ApiError> {
    require(caller.role, Role::Operator)?;
    caller.within_rate(&state)?;
    let source = source(body)?;
    state
        .station
        .programs
        .admit(&source.text)
        .map_err(refusal)?;
    let model = state.station.runtime.control_model();
    let config = *state.station.runtime.config();
    // Timing a long program is CPU work: off the async workers.
    let checked = state
        .pool
        .run(move || programs::check(source, &model, &config))
        .await?;
    let kept = state.station.programs.insert(checked).map_err(refusal)?;
    Ok((StatusCode::CREATED, Json(detail(&kept))))
}

fn find(state: &SharedState, id: &str) -> Result<Arc<StoredProgram>, ApiError> {
    state
        .station
        .programs
        .get(id)
        .ok_or_else(|| ApiError::not_found(format!("no program {id:?}")))
}

/// One program with its text and its preview (the path, coloured by the torque ratio).
#[utoipa::path(get, path = "/api/programs/{id}", tag = "programs",
    params(("id" = String, Path, description = "the program's id")),
    responses(
        (status = 200, description = "the program", body = ProgramDetail),
        (status = 404, description = "no such program", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn get_program(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<ProgramDetail>, ApiError> {
    let program = find(&state, &id)?;
    Ok(Json(detail(&program)))
}

/// Forget a program (operator). A program already loaded keeps running: the loop has its
/// own copy.
#[utoipa::path(delete, path = "/api/programs/{id}", tag = "programs",
    params(("id" = String, Path, description = "the program's id")),
    responses(
        (status = 204, description = "deleted"),
        (status = 403, description = "needs the operator token (`forbidden`)", body = ErrorBody),
        (status = 404, description = "no such program", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn delete_program(
    State(state): State<SharedState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    require(caller.role, Role::Operator)?;
    if state.station.programs.remove(&id) {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::not_found(format!("no program {id:?}")))
    }
}
