//! The REST handlers: authenticate, check role, lease and rate, hand the work to the runtime
//! or the library modules, and answer with a typed body. Every route is registered through
//! [`utoipa_axum`], so registering a route and documenting it are one act: the OpenAPI
//! document is generated from these handlers' annotations and their types.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use axum::Json;
use axum::body::Body;
use axum::extract::{
    ConnectInfo, FromRequest, FromRequestParts, MatchedPath, Path, Query, Request, State,
};
use axum::http::{HeaderMap, StatusCode, header, request::Parts};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use nalgebra::Vector2;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use trident_control::preview::preview;
use trident_control::{ControllerConfig, ControllerGains, ControllerKind};
use trident_runtime::{Command, CommandError, Mode, Refusal};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::access::{LEASE_HEADER, Role, require};
use super::error::{ApiError, ErrorBody};
use super::responses::{
    Ack, Alarm, ControllerKindInfo, ControllerResponse, DriveView, GainBound, Health,
    IdentifyStarted, JogResponse, LeaseGranted, MotionResponse, Readiness, RobotResponse,
    RunsResponse, SampleView, StateResponse, StreamCounters, TrajectoryResponse,
};
use super::{AppState, SharedState, count, stream};
use crate::identification::{IdentifyRequest, JobState};
use crate::recording::{Manifest, RegisteredTrajectory};
use crate::requests::{ControllerBody, TrajectoryBody, gain_bounds};

/// Every route, with its documentation.
pub fn router() -> OpenApiRouter<SharedState> {
    OpenApiRouter::with_openapi(super::openapi::base())
        .routes(routes!(super::assets::index))
        .routes(routes!(super::assets::file))
        .routes(routes!(super::assets::vendor))
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics))
        .routes(routes!(openapi))
        .routes(routes!(state))
        .routes(routes!(alarms))
        .routes(routes!(robot))
        .routes(routes!(get_controller, put_controller))
        .routes(routes!(post_trajectory))
        .routes(routes!(motion))
        .routes(routes!(jog))
        .routes(routes!(get_identify, post_identify))
        .routes(routes!(acquire_lease, release_lease))
        .routes(routes!(runs))
        .routes(routes!(run))
        .routes(routes!(run_csv))
        .routes(routes!(super::snapshot::run))
        .routes(routes!(run_rrd))
        .routes(routes!(run_mcap))
        .routes(routes!(super::snapshot::live))
        .routes(routes!(stream::upgrade))
        .fallback(not_found)
}

async fn not_found() -> ApiError {
    ApiError::not_found("no such route; see /api/openapi.json")
}

/// Every request in a span of its own (method and route), counted by route and status for
/// `/metrics`, and logged when it ends (debug; warnings for server errors).
pub async fn count_requests(
    State(state): State<SharedState>,
    request: Request,
    next: Next,
) -> Response {
    use tracing::Instrument;
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let span = tracing::info_span!("request", method = %request.method(), route = %route);
    let started = Instant::now();
    let response = next.run(request).instrument(span.clone()).await;
    let status = response.status().as_u16();
    let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
    span.in_scope(|| {
        if status >= 500 {
            tracing::warn!(status, elapsed_ms, "request failed");
        } else {
            tracing::debug!(status, elapsed_ms, "request");
        }
    });
    count(&state, &route, status);
    response
}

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
    fn commanding(&self, state: &SharedState) -> Result<(), ApiError> {
        require(self.role, Role::Operator)?;
        state
            .lease
            .lock()
            .map_err(ApiError::internal)?
            .check(self.lease_id.as_deref(), Instant::now())?;
        self.within_rate(state)
    }

    fn within_rate(&self, state: &SharedState) -> Result<(), ApiError> {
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

/// Run a blocking runtime call off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, CommandError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
        .map_err(command_error)
}

/// A runtime refusal as an API error.
pub fn command_error(e: CommandError) -> ApiError {
    match e {
        CommandError::Trajectory(t) => ApiError::unprocessable("invalid_trajectory", t.to_string()),
        CommandError::Gains(g) => {
            let name = g.field.split('[').next().unwrap_or(&g.field).to_string();
            ApiError::unprocessable("invalid_gains", g.to_string())
                .with_field(format!("gains.{name}"))
        }
        CommandError::Refused(r @ Refusal::JogTooFast { .. }) => {
            ApiError::unprocessable("jog_too_fast", r.to_string()).with_field("velocity")
        }
        CommandError::Refused(r @ Refusal::StartAway { .. }) => {
            ApiError::unprocessable("start_away", r.to_string())
        }
        CommandError::Refused(r @ Refusal::Drive { .. }) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "drive_error",
            r.to_string(),
        ),
        CommandError::Refused(r) => ApiError::conflict("refused", r.to_string()),
        CommandError::QueueFull => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "busy",
            "the command queue is full; retry",
        ),
        CommandError::Timeout(_) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "loop_unresponsive",
            "the control loop did not answer in time",
        ),
    }
}

/// The process answers (no token: liveness probes send none, and it reveals nothing).
#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, description = "alive", body = Health)))]
async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
    })
}

/// Whether the control loop is running: it must complete cycles while the probe watches (no
/// token needed).
#[utoipa::path(get, path = "/readyz", tag = "health",
    responses(
        (status = 200, description = "the loop is running", body = Readiness),
        (status = 503, description = "the loop is not running", body = Readiness),
    ))]
async fn readyz(State(state): State<SharedState>) -> Response {
    let before = state.runtime.stats().cycles;
    // A few periods, at least 20 ms: long enough for a running loop to tick, short for a probe.
    let wait = Duration::from_secs_f64((5.0 * state.config.runtime.period_s).max(0.02));
    tokio::time::sleep(wait).await;
    let after = state.runtime.stats().cycles;
    let ready = after > before;
    let body = Readiness {
        ready,
        loop_cycles: after,
        mode: state.runtime.latest().map(|s| s.mode),
    };
    let status = if ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (status, Json(body)).into_response()
}

/// Every fault latched since the server started (the newest 1000): when, what, the reaction,
/// and who cleared it when.
#[utoipa::path(get, path = "/api/alarms", tag = "state",
    responses(
        (status = 200, description = "the alarm list, oldest first", body = super::alarms::AlarmsResponse),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn alarms(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<super::alarms::AlarmsResponse> {
    Json(state.alarms.snapshot())
}

/// The latest cycle, the lease, the loop's statistics and what the OS granted it.
#[utoipa::path(get, path = "/api/state", tag = "state",
    responses(
        (status = 200, description = "the latest cycle", body = StateResponse),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn state(
    State(state): State<SharedState>,
    caller: Caller,
) -> Result<Json<StateResponse>, ApiError> {
    let latest = state.runtime.latest().unwrap_or_default();
    let lease = state
        .lease
        .lock()
        .map_err(ApiError::internal)?
        .view(Instant::now());
    let passive_joints_m = state
        .runtime
        .model()
        .dynamics
        .mechanism
        .poses(&latest.position_m)
        .ok()
        .map(|poses| {
            poses
                .iter()
                .map(|p| [p.passive_joint_m.x, p.passive_joint_m.y])
                .collect()
        });
    use std::sync::atomic::Ordering::Relaxed;
    Ok(Json(StateResponse {
        latest: SampleView::from(&latest),
        passive_joints_m,
        lease,
        role: caller.role,
        loop_stats: state.runtime.stats(),
        stream: StreamCounters {
            clients: state.counters.stream_clients.load(Relaxed),
            dropped_frames: state.counters.stream_dropped_frames.load(Relaxed),
        },
        realtime: state.realtime.clone(),
        alarms: state
            .recorder
            .alarm()
            .map(|message| Alarm {
                code: "recording_failed".into(),
                message,
            })
            .into_iter()
            .collect(),
        drive: drive_view(&state.runtime, latest.fault),
    }))
}

/// The drive's axes and bus for `/api/state`, with the axis behind a drive-related fault.
fn drive_view(
    runtime: &trident_runtime::RuntimeHandle,
    fault: trident_runtime::FaultKind,
) -> DriveView {
    let monitor = runtime.drive_monitor();
    let info = runtime.drive_info();
    let axes = monitor.axes();
    let describe = |a: &trident_runtime::AxisStatus| {
        format!(
            "axis {} (joint {}): {} (statusword {:#06x}), error {:#06x} {}",
            a.axis,
            a.joint,
            a.state.name(),
            a.statusword,
            a.error_code,
            a.error_text
        )
    };
    let fault_detail = match fault {
        trident_runtime::FaultKind::Drive => axes
            .iter()
            .find(|a| a.state.is_fault() || a.error_code != 0)
            .map(describe),
        trident_runtime::FaultKind::EnableTimeout => monitor.first_axis_not_enabled().map(|a| {
            format!(
                "axis {} (joint {}) stuck in {} (statusword {:#06x})",
                a.axis,
                a.joint,
                a.state.name(),
                a.statusword
            )
        }),
        trident_runtime::FaultKind::Communication if monitor.frozen_axis().is_some() => {
            monitor.frozen_axis().map(|a| {
                format!(
                    "axis {} (joint {}): inputs frozen (unchanged for {} exchanges while its \
                     torque target moved: the drive stopped updating them)",
                    a.axis,
                    a.joint,
                    trident_ethercat::frozen::FROZEN_CYCLES
                )
            })
        }
        trident_runtime::FaultKind::Communication if monitor.has_bus() => {
            let b = monitor.bus.snapshot();
            Some(format!(
                "bus: {} working-counter errors, {} lost frames, {} exchanges with a drive not in OP",
                b.working_counter_errors, b.lost_frames, b.state_errors
            ))
        }
        _ => None,
    };
    DriveView {
        kind: info.kind.to_string(),
        name: info.name.clone(),
        details: info.details.clone(),
        axes,
        bus: monitor.has_bus().then(|| monitor.bus.snapshot()),
        fault_detail,
    }
}

/// Geometry, limits and the workspace outline, for drawing.
#[utoipa::path(get, path = "/api/robot", tag = "state",
    responses(
        (status = 200, description = "the robot", body = RobotResponse),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn robot(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<RobotResponse>, ApiError> {
    robot_view(&state).map(Json)
}

/// The robot as `GET /api/robot` shows it (also the fleet bus's `info`).
pub fn robot_view(state: &AppState) -> Result<RobotResponse, ApiError> {
    let r = &state.robot;
    Ok(RobotResponse {
        name: r.name.clone(),
        home_m: r.home_m,
        chains: serde_json::to_value(&r.chain).map_err(ApiError::internal)?,
        limits: serde_json::to_value(r.limits).map_err(ApiError::internal)?,
        workspace_outline_m: state.runtime.workspace_outline().to_vec(),
        jog_max_speed_m_s: state.config.runtime.jog.max_speed_m_s,
        period_s: state.config.runtime.period_s,
    })
}

/// The active law, its gains and version, and every law with default gains and bounds.
#[utoipa::path(get, path = "/api/controller", tag = "controller",
    responses(
        (status = 200, description = "the controller in effect", body = ControllerResponse),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn get_controller(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<ControllerResponse>, ApiError> {
    controller_view(&state).map(Json)
}

/// The controller as `GET /api/controller` shows it (also the fleet bus's `info`).
pub fn controller_view(state: &AppState) -> Result<ControllerResponse, ApiError> {
    let version = state.runtime.latest().map_or(1, |s| s.gains_version);
    let gains = state
        .registry
        .gains
        .lock()
        .map_err(ApiError::internal)?
        .get(&version)
        .copied()
        .unwrap_or(ControllerGains::default_for(state.config.controller));
    let kinds = ControllerKind::ALL
        .iter()
        .map(|k| ControllerKindInfo {
            kind: k.name().to_string(),
            default: ControllerBody::from_gains(&ControllerGains::default_for(*k)),
            bounds: gain_bounds(*k)
                .into_iter()
                .map(|(n, min, max)| (n.to_string(), GainBound { min, max }))
                .collect(),
        })
        .collect();
    Ok(ControllerResponse {
        kinds: Some(kinds),
        ..ControllerResponse::new(&gains, version)
    })
}

/// Replace the law or its gains atomically (bumpless, at a cycle boundary; a new version).
#[utoipa::path(put, path = "/api/controller", tag = "controller",
    request_body = ControllerBody,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "switched", body = ControllerResponse),
        (status = 400, description = "malformed body", body = ErrorBody),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "the lease is held by another client", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 415, description = "not JSON", body = ErrorBody),
        (status = 422, description = "a gain out of its bounds (the field names it)", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
        (status = 503, description = "the loop did not answer", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn put_controller(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<ControllerBody>,
) -> Result<Json<ControllerResponse>, ApiError> {
    caller.commanding(&state)?;
    let gains = body.to_gains()?;
    let handle = state.runtime.clone();
    let version = blocking(move || handle.set_controller(ControllerConfig::new(gains))).await?;
    state.registry.remember_gains(version, gains);
    // The loop announces the change itself (a gains-changed event with the version).
    Ok(Json(ControllerResponse::new(&gains, version)))
}

/// `?dry_run=true`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
struct TrajectoryQuery {
    /// Validate and preview only; nothing is loaded (any token may).
    #[serde(default)]
    dry_run: bool,
}

/// Validate a trajectory (with its approach move from where the robot is), preview it, and
/// load exactly that motion.
#[utoipa::path(post, path = "/api/trajectory", tag = "motion",
    request_body = TrajectoryBody, params(TrajectoryQuery,
        ("x-lease-id" = Option<String>, Header, description = "the control lease (not for a dry run)")),
    responses(
        (status = 200, description = "validated (and loaded unless a dry run)", body = TrajectoryResponse),
        (status = 400, description = "malformed body", body = ErrorBody),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "the lease is held by another client, or the mode does not allow it", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 415, description = "not JSON", body = ErrorBody),
        (status = 422, description = "the path is invalid: the message names the time and point, or the field", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
        (status = 503, description = "the loop did not answer", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn post_trajectory(
    State(state): State<SharedState>,
    caller: Caller,
    Query(query): Query<TrajectoryQuery>,
    JsonBody(body): JsonBody<TrajectoryBody>,
) -> Result<Json<TrajectoryResponse>, ApiError> {
    if query.dry_run {
        caller.within_rate(&state)?;
    } else {
        caller.commanding(&state)?;
    }
    let trajectory = body.to_trajectory()?;
    let approach = body.approach();
    // Planning, validation and the preview are CPU work: off the async workers.
    let handle = state.runtime.clone();
    let (planned, shown) = state
        .jobs
        .run(move || {
            let planned = handle.plan(trajectory, approach)?;
            let shown = preview(
                handle.model(),
                &planned.loaded.trajectory,
                planned.loaded.approach.as_ref(),
            );
            Ok((planned, shown))
        })
        .await?
        .map_err(command_error)?;
    let mut out = TrajectoryResponse {
        preview: shown,
        kind: body.name().to_string(),
        approach_m: planned.approach_m(),
        dry_run: None,
        version: None,
    };
    if query.dry_run {
        out.dry_run = Some(true);
        return Ok(Json(out));
    }
    let handle = state.runtime.clone();
    let registered = RegisteredTrajectory {
        request: body,
        planned: planned.loaded.clone(),
    };
    let report = blocking(move || handle.load_planned(planned)).await?;
    state
        .registry
        .remember_trajectory(report.version, registered);
    out.version = Some(report.version);
    Ok(Json(out))
}

/// A supervisor command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
enum MotionAction {
    Enable,
    Disable,
    Start,
    Stop,
    Estop,
    Reset,
}

/// Enable, disable, start, reset (operator + lease); stop and e-stop (any token, never
/// rate-limited: they overtake the command queue and cancel motion queued before them).
#[utoipa::path(post, path = "/api/motion/{action}", tag = "motion",
    params(("action" = inline(MotionAction), Path, description = "what to do"),
        ("x-lease-id" = Option<String>, Header, description = "the control lease (not for stop and estop)")),
    responses(
        (status = 200, description = "applied", body = MotionResponse),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 404, description = "no such action", body = ErrorBody),
        (status = 409, description = "the lease is held by another client, or the mode does not allow it, or (reset) the fault latched again because its cause is still there (`fault_not_cleared`, with what to do)", body = ErrorBody),
        (status = 422, description = "start: the robot is not where the loaded motion begins", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
        (status = 503, description = "the loop did not answer, or the drive failed the request", body = ErrorBody),
        (status = 507, description = "start: too little free space to record the run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn motion(
    State(state): State<SharedState>,
    caller: Caller,
    Path(action): Path<String>,
) -> Result<Json<MotionResponse>, ApiError> {
    let received_cycle = state.runtime.latest().map(|s| s.seq);
    let Ok(parsed) =
        serde_json::from_value::<MotionAction>(serde_json::Value::String(action.clone()))
    else {
        return Err(ApiError::not_found(format!(
            "no motion command {action:?}: enable, disable, start, stop, estop, reset"
        )));
    };
    let handle = state.runtime.clone();
    let timeout = trident_runtime::ANSWER_TIMEOUT;
    match parsed {
        MotionAction::Stop => blocking(move || handle.stop(timeout)).await?,
        MotionAction::Estop => blocking(move || handle.estop(timeout)).await?,
        MotionAction::Reset => {
            caller.commanding(&state)?;
            if let Some(kind) = blocking(move || handle.reset_confirmed(timeout)).await? {
                return Err(ApiError::conflict(
                    "fault_not_cleared",
                    format!(
                        "the reset went through, but the fault ({}) latched again at once: its \
                         cause is still there. {}",
                        kind.name(),
                        kind.remedy()
                    ),
                ));
            }
            state.alarms.clear(&format!(
                "{} (lease {})",
                caller.role.name(),
                caller.lease_id.as_deref().unwrap_or("none")
            ));
        }
        other => {
            caller.commanding(&state)?;
            if other == MotionAction::Start {
                room_to_record(&state)?;
            }
            let command = match other {
                MotionAction::Enable => Command::Enable,
                MotionAction::Disable => Command::Disable,
                _ => Command::Start,
            };
            blocking(move || handle.command(command, timeout).map(|_| ())).await?;
        }
    }
    Ok(Json(MotionResponse {
        ok: true,
        command: action,
        mode: state.runtime.latest().map(|s| s.mode),
        received_cycle,
    }))
}

/// Start only with room to record the run (`recorder.min_free_bytes`), unless the
/// configuration allows unrecorded runs: 507 saying how much is free.
fn room_to_record(state: &SharedState) -> Result<(), ApiError> {
    let needed = state.config.recorder.min_free_bytes;
    match crate::recording::free_bytes(state.runs.dir()) {
        Some(free) if free < needed && !state.config.recorder.allow_unrecorded => {
            Err(ApiError::new(
                StatusCode::INSUFFICIENT_STORAGE,
                "insufficient_storage",
                format!(
                    "the runs directory has {free} bytes free; recording a run needs {needed} (recorder.min_free_bytes): free some space, or set recorder.allow_unrecorded to run without a recording"
                ),
            ))
        }
        _ => Ok(()),
    }
}

/// Start the friction identification (operator + lease, robot enabled).
#[utoipa::path(post, path = "/api/identify", tag = "identification",
    request_body = IdentifyRequest,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "started", body = IdentifyStarted),
        (status = 400, description = "malformed body", body = ErrorBody),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "the lease is held by another client, or the robot is not enabled", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 415, description = "not JSON", body = ErrorBody),
        (status = 422, description = "the excitation does not fit the robot", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
        (status = 507, description = "too little free space to record the runs", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn post_identify(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<IdentifyRequest>,
) -> Result<Json<IdentifyStarted>, ApiError> {
    caller.commanding(&state)?;
    if state.runtime.latest().map(|s| s.mode) != Some(Mode::Enabled) {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_enabled",
            "enable the robot (and let it stand still) before identifying",
        ));
    }
    room_to_record(&state)?;
    let handle = state.runtime.clone();
    let job = state.clone();
    // Validating the excitation plans every segment: CPU work, off the async workers.
    let segments = state
        .jobs
        .run(move || job.identification.start(handle, request))
        .await?
        .map_err(|e| ApiError::unprocessable("invalid_identification", e))?;
    let _ = state.events.send(
        serde_json::json!({"type": "event", "event": "identify-started", "segments": segments})
            .to_string(),
    );
    Ok(Json(IdentifyStarted { ok: true, segments }))
}

/// The identification's state and, once done, its result.
#[utoipa::path(get, path = "/api/identify", tag = "identification",
    responses(
        (status = 200, description = "where it is", body = JobState),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn get_identify(State(state): State<SharedState>, _caller: Caller) -> Json<JobState> {
    Json(state.identification.state())
}

/// `POST /api/jog`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JogBody {
    /// Task-space velocity [m/s], at most 0.25 m/s; zero to stop.
    pub velocity: [f64; 2],
}

/// Jog at a task-space velocity; each jog is also the heartbeat that keeps it going.
#[utoipa::path(post, path = "/api/jog", tag = "motion",
    request_body = JogBody,
    params(("x-lease-id" = String, Header, description = "the control lease")),
    responses(
        (status = 200, description = "jogging", body = JogResponse),
        (status = 400, description = "malformed body", body = ErrorBody),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "the lease is held by another client, or the mode does not allow it", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 415, description = "not JSON", body = ErrorBody),
        (status = 422, description = "too fast, or not finite", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
        (status = 503, description = "the loop did not answer", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn jog(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<JogBody>,
) -> Result<Json<JogResponse>, ApiError> {
    caller.commanding(&state)?;
    let v = Vector2::from(body.velocity);
    if !v.iter().all(|c| c.is_finite()) {
        return Err(
            ApiError::unprocessable("jog_too_fast", "velocity must be finite")
                .with_field("velocity"),
        );
    }
    let handle = state.runtime.clone();
    blocking(move || handle.jog(v)).await?;
    Ok(Json(JogResponse {
        ok: true,
        heartbeat_timeout_s: state.config.runtime.jog.heartbeat_timeout_s,
    }))
}

/// `POST /api/lease`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseBody {
    /// A name for the holder, shown to others (at most 64 characters).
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
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "held by another client", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 422, description = "holder too long", body = ErrorBody),
        (status = 429, description = "rate limit; see Retry-After", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn acquire_lease(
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
    if holder.len() > 64 {
        return Err(
            ApiError::unprocessable("invalid_body", "`holder` is at most 64 characters")
                .with_field("holder"),
        );
    }
    let ttl = Duration::from_secs_f64(state.config.lease.ttl_s);
    let lease = state.lease.lock().map_err(ApiError::internal)?.acquire(
        caller.lease_id.as_deref(),
        &holder,
        body.take_over,
        ttl,
        Instant::now(),
    )?;
    let _ = state.events.send(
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
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 403, description = "needs the operator token", body = ErrorBody),
        (status = 409, description = "held by another client", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn release_lease(
    State(state): State<SharedState>,
    caller: Caller,
) -> Result<Json<Ack>, ApiError> {
    require(caller.role, Role::Operator)?;
    state
        .lease
        .lock()
        .map_err(ApiError::internal)?
        .release(caller.lease_id.as_deref(), Instant::now())?;
    let _ = state.events.send(
        serde_json::json!({"type": "event", "event": "lease-changed", "holder": null}).to_string(),
    );
    Ok(Json(Ack { ok: true }))
}

/// `?offset=&limit=` of `/api/runs`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
struct RunsQuery {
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
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn runs(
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
    Ok(Json(runs_page(&state, query.offset, limit)))
}

/// A page of the run list, newest first (also the fleet bus's `runs`).
pub fn runs_page(state: &AppState, offset: usize, limit: usize) -> RunsResponse {
    let all = state.runs.list();
    let total = all.len();
    let page: Vec<_> = all
        .iter()
        .skip(offset)
        .take(limit)
        .map(Into::into)
        .collect();
    let end = offset.saturating_add(page.len());
    RunsResponse {
        runs: page,
        total,
        next_offset: (end < total).then_some(end),
    }
}

/// One run's manifest.
#[utoipa::path(get, path = "/api/runs/{id}", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "the manifest", body = Manifest),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 404, description = "no such run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn run(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<Manifest>, ApiError> {
    state
        .runs
        .get(&id)
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))
}

/// A run's every cycle as CSV, streamed from the file (complete rows only).
#[utoipa::path(get, path = "/api/runs/{id}/samples.csv", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "one row per control cycle (the run schema's columns)", content_type = "text/csv", body = String),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 404, description = "no such run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn run_csv(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let path = state
        .runs
        .samples_path(&id)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))?;
    let file = tokio::fs::File::open(&path)
        .await
        .map_err(|_| ApiError::not_found(format!("no run {id:?}")))?;
    // Complete rows only: a run still recording (or cut by a crash) may end mid-line.
    let complete = complete_length(&state, &path).await?;
    let body = Body::from_stream(file_body::first_bytes(file, complete));
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.csv\""),
            ),
        ],
        body,
    )
        .into_response())
}

/// The length of `path` up to and including its last newline.
async fn complete_length(state: &SharedState, path: &std::path::Path) -> Result<u64, ApiError> {
    let path = path.to_path_buf();
    state
        .jobs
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
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 404, description = "no such run, or it was recorded without MCAP", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn run_mcap(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let path = state
        .runs
        .mcap_path(&id)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))?;
    let file = tokio::fs::File::open(&path)
        .await
        .map_err(|_| ApiError::not_found(format!("run {id:?} has no MCAP recording")))?;
    let len = file.metadata().await.map_err(ApiError::internal)?.len();
    let body = Body::from_stream(file_body::first_bytes(file, len));
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.mcap\""),
            ),
            (header::CONTENT_LENGTH, len.to_string()),
        ],
        body,
    )
        .into_response())
}

/// A run as a rerun recording (`.rrd`).
#[utoipa::path(get, path = "/api/runs/{id}/recording.rrd", tag = "runs",
    params(("id" = String, Path, description = "the run's id")),
    responses(
        (status = 200, description = "open with `rerun FILE.rrd`", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 401, description = "no or unknown token", body = ErrorBody),
        (status = 404, description = "no such run", body = ErrorBody),
        (status = 422, description = "the run's CSV cannot be read", body = ErrorBody),
        (status = 501, description = "built without rerun", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn run_rrd(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let manifest = state
        .runs
        .get(&id)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))?;
    let bytes = export_rrd(state.clone(), manifest).await?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.rrd\""),
            ),
        ],
        bytes,
    )
        .into_response())
}

#[cfg(feature = "rerun")]
async fn export_rrd(state: SharedState, manifest: Manifest) -> Result<Vec<u8>, ApiError> {
    let outline = super::snapshot::outline(&state);
    let path = state
        .runs
        .samples_path(&manifest.header.id)
        .ok_or_else(|| ApiError::not_found(format!("no run {:?}", manifest.header.id)))?;
    // Reading and encoding a long run takes a while: off the async workers.
    let jobs = state.jobs.clone();
    jobs.run(move || {
        let rows = crate::run_row::read_rows_file(&path)
            .map_err(|e| ApiError::unprocessable("unreadable_run", e.to_string()))?;
        crate::viewer::export::run_to_rrd(&state.robot, &outline, &manifest, &rows)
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

/// Prometheus metrics: the loop's histograms and counters, the API's requests, the sinks.
#[utoipa::path(get, path = "/metrics", tag = "health",
    responses(
        (status = 200, description = "Prometheus text format 0.0.4", content_type = "text/plain", body = String),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn metrics(State(state): State<SharedState>, _caller: Caller) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        super::metrics::render(&state),
    )
        .into_response()
}

/// This document (OpenAPI 3.1, generated from the handlers and their types).
#[utoipa::path(get, path = "/api/openapi.json", tag = "health",
    responses(
        (status = 200, description = "the OpenAPI document", body = Object),
        (status = 401, description = "no or unknown token", body = ErrorBody),
    ),
    security(("bearer" = [])))]
async fn openapi(_caller: Caller) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        super::openapi::document_json(),
    )
        .into_response()
}
