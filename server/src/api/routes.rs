//! The REST handlers.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use axum::Json;
use axum::extract::{
    ConnectInfo, FromRequest, FromRequestParts, MatchedPath, Path, Query, Request, State,
};
use axum::http::{HeaderMap, StatusCode, header, request::Parts};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use nalgebra::Vector2;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use serde_json::{Value, json};
use trident_control::kinematics::{Mechanism, SingularityMargins};
use trident_control::trajectory::{LinePath, Trajectory};
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, ControllerKind,
    MeasuredState,
};

use super::access::{LEASE_HEADER, Role, require};
use super::error::ApiError;
use super::requests::{ControllerBody, TrajectoryBody, gain_bounds};
use super::{SharedState, count, stream};
use crate::recorder;
use crate::runtime::{Command, CommandError, Refusal, Sample};

/// All routes.
pub fn router() -> axum::Router<SharedState> {
    axum::Router::new()
        .route("/", get(super::assets::index))
        .route("/{file}", get(super::assets::file))
        .route("/vendor/{file}", get(super::assets::vendor))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/api/openapi.json", get(openapi))
        .route("/api/state", get(state))
        .route("/api/robot", get(robot))
        .route("/api/controller", get(get_controller).put(put_controller))
        .route("/api/trajectory", post(post_trajectory))
        .route("/api/motion/{action}", post(motion))
        .route("/api/jog", post(jog))
        .route("/api/identify", get(get_identify).post(post_identify))
        .route("/api/lease", post(acquire_lease).delete(release_lease))
        .route("/api/runs", get(runs))
        .route("/api/runs/{id}", get(run))
        .route("/api/runs/{id}/samples.csv", get(run_csv))
        .route("/api/runs/{id}/snapshot.png", get(super::snapshot::run))
        .route("/api/runs/{id}/recording.rrd", get(run_rrd))
        .route("/api/snapshot.png", get(super::snapshot::live))
        .route("/api/stream", get(stream::upgrade))
        .fallback(not_found)
}

async fn not_found() -> ApiError {
    ApiError::not_found("no such route; see /api/openapi.json")
}

/// Count every request by matched route and status, for `/metrics`.
pub async fn count_requests(
    State(state): State<SharedState>,
    request: Request,
    next: Next,
) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let response = next.run(request).await;
    count(&state, &route, response.status().as_u16());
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
        let (role, token) = state.tokens.authenticate(&parts.headers, None)?;
        let peer = parts
            .extensions
            .get::<ConnectInfo<SocketAddr>>()
            .map_or_else(|| "local".to_string(), |c| c.0.ip().to_string());
        Ok(Self {
            role,
            client: format!("{}@{peer}", &token[..token.len().min(8)]),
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

fn v2(v: &Vector2<f64>) -> [f64; 2] {
    [v.x, v.y]
}

/// The state as JSON.
pub fn sample_json(s: &Sample) -> Value {
    json!({
        "seq": s.seq,
        "t": s.time_s,
        "mode": s.mode.name(),
        "fault": if s.fault == crate::runtime::FaultKind::None { Value::Null } else { json!(s.fault.name()) },
        "controller": s.controller.name(),
        "gains_version": s.gains_version,
        "trajectory_version": s.trajectory_version,
        "trajectory_time_s": s.trajectory_time_s,
        "reference_m": v2(&s.reference_m),
        "reference_velocity_m_s": v2(&s.reference_velocity_m_s),
        "position_m": v2(&s.position_m),
        "velocity_m_s": v2(&s.velocity_m_s),
        "error_m": v2(&s.error_m),
        "torque_nm": [s.torque_nm[0], s.torque_nm[1], s.torque_nm[2]],
        "lyapunov": s.lyapunov,
        "joint_angles_rad": [s.joint_angles_rad[0], s.joint_angles_rad[1], s.joint_angles_rad[2]],
        "period_error_us": s.period_error_s * 1e6,
        "flags": s.flags,
    })
}

async fn healthz(State(state): State<SharedState>, _caller: Caller) -> Json<Value> {
    let stats = state.runtime.stats();
    Json(json!({"status": "ok", "loop_cycles": stats.cycles}))
}

async fn state(State(state): State<SharedState>, caller: Caller) -> Result<Json<Value>, ApiError> {
    let latest = state.runtime.latest();
    let lease = state
        .lease
        .lock()
        .map_err(ApiError::internal)?
        .view(Instant::now());
    let stats = state.runtime.stats();
    let mut body = latest
        .as_ref()
        .map_or_else(|| json!({"mode": "disabled"}), sample_json);
    if let Some(s) = &latest
        && let Ok(poses) = state
            .runtime
            .model()
            .dynamics
            .mechanism
            .poses(&s.position_m)
    {
        body["passive_joints_m"] = json!(
            poses
                .iter()
                .map(|p| v2(&p.passive_joint_m))
                .collect::<Vec<_>>()
        );
    }
    body["lease"] = json!(lease);
    body["role"] = json!(caller.role);
    body["loop"] = json!(stats);
    body["stream"] = json!({
        "clients": state.counters.stream_clients.load(std::sync::atomic::Ordering::Relaxed),
        "dropped_frames": state.counters.stream_dropped_frames.load(std::sync::atomic::Ordering::Relaxed),
    });
    body["realtime"] = json!(state.realtime);
    Ok(Json(body))
}

/// The workspace outline of `model` (its margins, seen from its home) for drawing.
pub fn outline_of(model: &trident_control::RobotModel) -> Vec<[f64; 2]> {
    workspace_outline(&model.dynamics.mechanism, &model.margins, model.home_m)
}

/// Points on the boundary of the region that keeps `margins`, on rays from `centre`.
pub fn workspace_outline(
    mechanism: &Mechanism,
    margins: &SingularityMargins,
    centre: Vector2<f64>,
) -> Vec<[f64; 2]> {
    (0..180)
        .map(|k| {
            let angle = std::f64::consts::TAU * k as f64 / 180.0;
            let dir = Vector2::new(angle.cos(), angle.sin());
            let (mut inside, mut outside) = (0.0, 0.6);
            // Coarse march first (the region need not be convex), then bisect.
            let mut r = 0.0;
            while r < 0.6 {
                if !mechanism.contains_with_margins(&(centre + dir * (r + 0.002)), margins) {
                    outside = r + 0.002;
                    break;
                }
                r += 0.002;
                inside = r;
            }
            for _ in 0..20 {
                let mid = (inside + outside) / 2.0;
                if mechanism.contains_with_margins(&(centre + dir * mid), margins) {
                    inside = mid;
                } else {
                    outside = mid;
                }
            }
            v2(&(centre + dir * inside))
        })
        .collect()
}

async fn robot(State(state): State<SharedState>, _caller: Caller) -> Json<Value> {
    let r = &state.robot;
    let model = state.runtime.model();
    Json(json!({
        "name": r.name,
        "home_m": r.home_m,
        "chains": r.chain,
        "limits": r.limits,
        "workspace_outline_m": outline_of(model),
    }))
}

fn controller_json(state: &SharedState) -> Result<Value, ApiError> {
    let version = state.runtime.latest().map_or(1, |s| s.gains_version);
    let gains = state
        .registry
        .gains
        .lock()
        .map_err(ApiError::internal)?
        .get(&version)
        .copied()
        .unwrap_or(ControllerGains::default_for(state.config.controller));
    let kinds: Vec<Value> = ControllerKind::ALL
        .iter()
        .map(|k| {
            let bounds: serde_json::Map<String, Value> = gain_bounds(*k)
                .into_iter()
                .map(|(n, lo, hi)| (n.to_string(), json!({"min": lo, "max": hi})))
                .collect();
            json!({
                "kind": k.name(),
                "default": ControllerBody::from_gains(&ControllerGains::default_for(*k)),
                "bounds": bounds,
            })
        })
        .collect();
    let mut body = json!(ControllerBody::from_gains(&gains));
    body["version"] = json!(version);
    body["kinds"] = json!(kinds);
    Ok(body)
}

async fn get_controller(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<Value>, ApiError> {
    controller_json(&state).map(Json)
}

async fn put_controller(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<ControllerBody>,
) -> Result<Json<Value>, ApiError> {
    caller.commanding(&state)?;
    let gains = body.to_gains()?;
    let handle = state.runtime.clone();
    let version = blocking(move || handle.set_controller(ControllerConfig::new(gains))).await?;
    state
        .registry
        .gains
        .lock()
        .map_err(ApiError::internal)?
        .insert(version, gains);
    // The loop announces the change itself (a gains-changed event with the version).
    let mut out = json!(ControllerBody::from_gains(&gains));
    out["version"] = json!(version);
    Ok(Json(out))
}

#[derive(Debug, Deserialize)]
struct TrajectoryQuery {
    #[serde(default)]
    dry_run: bool,
}

/// Sampled points, duration and the feed-forward torque along `trajectory` after the approach
/// from `from` (if any).
fn preview(
    state: &SharedState,
    trajectory: &Trajectory,
    approach_from: Option<Vector2<f64>>,
) -> Value {
    let model = state.runtime.model();
    let approach = approach_from.and_then(|from| {
        LinePath::new(
            from,
            trajectory.start_m(),
            &state.config.runtime.approach.motion_limits(),
        )
        .ok()
    });
    let approach_s = approach.as_ref().map_or(0.0, |a| a.duration_s());
    let duration = approach_s + trajectory.duration_s();
    let sample = |t: f64| match &approach {
        Some(a) if t < approach_s => a.sample(t),
        _ => trajectory.sample(t - approach_s),
    };
    // The feed-forward alone: CT with the measured state on the reference.
    let mut controller = Controller::new(model, ControllerConfig::new(ControllerGains::CT_PAPER))
        .expect("the paper's gains are valid");
    let mut out = ControlOutput::default();
    let mut peak = [0.0f64; 3];
    let mut peak_speed = 0.0f64;
    let step = 0.002;
    let n = (duration / step).ceil() as usize + 1;
    let stride = (n / 400).max(1);
    let mut points = Vec::new();
    for k in 0..n {
        let t = (k as f64 * step).min(duration);
        let r = sample(t);
        peak_speed = peak_speed.max(r.velocity_m_s.norm());
        let input = ControlInput {
            reference: r,
            measured: MeasuredState {
                position_m: r.position_m,
                velocity_m_s: r.velocity_m_s,
            },
        };
        controller.update(&input, &mut out);
        for i in 0..3 {
            peak[i] = peak[i].max(out.torque_nm[i].abs());
        }
        if k % stride == 0 || k + 1 == n {
            points.push(v2(&r.position_m));
        }
    }
    json!({
        "duration_s": duration,
        "approach_s": approach_s,
        "start_m": v2(&trajectory.start_m()),
        "end_m": v2(&trajectory.end_m()),
        "peak_speed_m_s": peak_speed,
        "peak_torque_nm": peak,
        "torque_limit_nm": model.torque_limit_nm,
        "points_m": points,
    })
}

async fn post_trajectory(
    State(state): State<SharedState>,
    caller: Caller,
    Query(query): Query<TrajectoryQuery>,
    JsonBody(body): JsonBody<TrajectoryBody>,
) -> Result<Json<Value>, ApiError> {
    if query.dry_run {
        caller.within_rate(&state)?;
    } else {
        caller.commanding(&state)?;
    }
    let trajectory = body.to_trajectory()?;
    let approach = body.approach();
    let (_summary, approach_m) = state
        .runtime
        .check_trajectory(&trajectory, approach)
        .map_err(command_error)?;
    let from = approach_m.map(|_| state.runtime.current_position());
    let mut out = preview(&state, &trajectory, from);
    out["kind"] = json!(body.name());
    out["approach_m"] = json!(approach_m);
    if query.dry_run {
        out["dry_run"] = json!(true);
        return Ok(Json(out));
    }
    let handle = state.runtime.clone();
    let t = trajectory.clone();
    let report = blocking(move || handle.load(t, approach)).await?;
    state
        .registry
        .trajectories
        .lock()
        .map_err(ApiError::internal)?
        .insert(report.version, json!(body));
    out["version"] = json!(report.version);
    Ok(Json(out))
}

async fn motion(
    State(state): State<SharedState>,
    caller: Caller,
    Path(action): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let handle = state.runtime.clone();
    let timeout = crate::runtime::ANSWER_TIMEOUT;
    match action.as_str() {
        // Any authenticated client, never rate-limited; they overtake queued motion.
        "stop" => blocking(move || handle.stop(timeout)).await?,
        "estop" => blocking(move || handle.estop(timeout)).await?,
        "enable" | "disable" | "start" | "reset" => {
            caller.commanding(&state)?;
            let command = match action.as_str() {
                "enable" => Command::Enable,
                "disable" => Command::Disable,
                "start" => Command::Start,
                _ => Command::Reset,
            };
            blocking(move || handle.command(command, timeout).map(|_| ())).await?;
        }
        _ => {
            return Err(ApiError::not_found(format!(
                "no motion command {action:?}: enable, disable, start, stop, estop, reset"
            )));
        }
    }
    let mode = state.runtime.latest().map(|s| s.mode.name());
    Ok(Json(json!({"ok": true, "command": action, "mode": mode})))
}

/// `POST /api/identify`: start the friction identification (operator + lease, robot enabled).
async fn post_identify(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(request): JsonBody<crate::identification::IdentifyRequest>,
) -> Result<Json<Value>, ApiError> {
    caller.commanding(&state)?;
    if state.runtime.latest().map(|s| s.mode) != Some(crate::runtime::Mode::Enabled) {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_enabled",
            "enable the robot (and let it stand still) before identifying",
        ));
    }
    let handle = state.runtime.clone();
    let segments = state
        .identification
        .start(handle, request)
        .map_err(|e| ApiError::unprocessable("invalid_identification", e))?;
    let _ = state.events.send(
        json!({"type": "event", "event": "identify-started", "segments": segments}).to_string(),
    );
    Ok(Json(json!({"ok": true, "segments": segments})))
}

/// `GET /api/identify`: the identification's state and, once done, its result.
async fn get_identify(State(state): State<SharedState>, _caller: Caller) -> Json<Value> {
    Json(json!(state.identification.state()))
}

/// `POST /api/jog`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JogBody {
    /// Task-space velocity [m/s], at most 0.25 m/s; zero to stop.
    pub velocity: [f64; 2],
}

async fn jog(
    State(state): State<SharedState>,
    caller: Caller,
    JsonBody(body): JsonBody<JogBody>,
) -> Result<Json<Value>, ApiError> {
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
    Ok(Json(
        json!({"ok": true, "heartbeat_timeout_s": state.config.runtime.jog.heartbeat_timeout_s}),
    ))
}

/// `POST /api/lease`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaseBody {
    /// A name for the holder, shown to others.
    #[serde(default)]
    pub holder: Option<String>,
}

async fn acquire_lease(
    State(state): State<SharedState>,
    caller: Caller,
    body: axum::body::Bytes,
) -> Result<Json<Value>, ApiError> {
    require(caller.role, Role::Operator)?;
    caller.within_rate(&state)?;
    // The body is optional: an empty one takes the defaults.
    let body: LeaseBody = if body.iter().all(u8::is_ascii_whitespace) {
        LeaseBody::default()
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?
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
        ttl,
        Instant::now(),
    )?;
    let _ = state.events.send(
        json!({"type": "event", "event": "lease-changed", "holder": lease.holder}).to_string(),
    );
    Ok(Json(json!({
        "lease_id": lease.id,
        "holder": lease.holder,
        "expires_in_s": ttl.as_secs_f64(),
    })))
}

async fn release_lease(
    State(state): State<SharedState>,
    caller: Caller,
) -> Result<Json<Value>, ApiError> {
    require(caller.role, Role::Operator)?;
    state
        .lease
        .lock()
        .map_err(ApiError::internal)?
        .release(caller.lease_id.as_deref(), Instant::now())?;
    let _ = state
        .events
        .send(json!({"type": "event", "event": "lease-changed", "holder": null}).to_string());
    Ok(Json(json!({"ok": true})))
}

async fn runs(State(state): State<SharedState>, _caller: Caller) -> Json<Value> {
    let runs: Vec<Value> = recorder::list_runs(&state.config.runs_dir)
        .into_iter()
        .map(|m| {
            json!({
                "id": m.id,
                "status": m.status,
                "started_unix_ms": m.started_unix_ms,
                "ended_unix_ms": m.ended_unix_ms,
                "end_reason": m.end_reason,
                "samples": m.samples,
                "dropped_samples": m.dropped_samples,
                "summary": m.summary,
                "controllers": m.gains.values().map(|g| g.kind().name()).collect::<Vec<_>>(),
                "trajectories": m.trajectories.values().filter_map(|t| t["kind"].as_str().map(str::to_string)).collect::<Vec<_>>(),
            })
        })
        .collect();
    Json(json!({"runs": runs}))
}

async fn run(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    recorder::read_run(&state.config.runs_dir, &id)
        .map(|m| Json(json!(m)))
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))
}

async fn run_csv(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let text = recorder::read_samples_csv(&state.config.runs_dir, &id)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))?;
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.csv\""),
            ),
        ],
        text,
    )
        .into_response())
}

/// `GET /api/runs/{id}/recording.rrd`: the run as a rerun recording.
async fn run_rrd(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let manifest = recorder::read_run(&state.config.runs_dir, &id)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))?;
    let text = recorder::read_samples_csv(&state.config.runs_dir, &id)
        .ok_or_else(|| ApiError::not_found(format!("no run {id:?}")))?;
    let bytes = export_rrd(state.clone(), manifest, text).await?;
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
async fn export_rrd(
    state: SharedState,
    manifest: recorder::Manifest,
    text: String,
) -> Result<Vec<u8>, ApiError> {
    let outline = super::snapshot::outline(&state);
    // Encoding a long run takes a while: off the async workers.
    tokio::task::spawn_blocking(move || {
        crate::viewer::export::run_to_rrd(&state.robot, &outline, &manifest, &text)
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(|e| ApiError::unprocessable("unreadable_run", e.0))
}

#[cfg(not(feature = "rerun"))]
async fn export_rrd(
    _state: SharedState,
    _manifest: recorder::Manifest,
    _text: String,
) -> Result<Vec<u8>, ApiError> {
    Err(ApiError::new(
        StatusCode::NOT_IMPLEMENTED,
        "rerun_unavailable",
        crate::viewer::unavailable().0,
    ))
}

async fn metrics(State(state): State<SharedState>, _caller: Caller) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        super::metrics::render(&state),
    )
        .into_response()
}

async fn openapi(_caller: Caller) -> Json<Value> {
    Json(super::openapi::document())
}
