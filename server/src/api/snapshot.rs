//! `GET /api/snapshot.png` and `GET /api/runs/{id}/snapshot.png`: the renderer behind a small
//! concurrency limit, off the async threads, created on first use and then reused.

use std::sync::Mutex;
use std::time::Duration;

use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use tokio::sync::Semaphore;

use super::SharedState;
use super::error::ApiError;
use super::error::ErrorBody;
use super::error_sets::{AuthErrors, RunErrors};
use super::extract::Caller;
use crate::render::{RenderError, Renderer, Scene, TrailPoint};
use crate::run_row::read_rows_file;

use trident_runtime::{Mode, ReadOutcome, Sample};

/// Snapshot requests waiting or rendering at most; more get 503 "busy".
pub const MAX_QUEUED_RENDERS: usize = 8;
/// Trail points kept for the live snapshot (every second cycle of the current run).
const MAX_TRAIL: usize = 50_000;

struct Job {
    scene: Scene,
    width: u32,
    height: u32,
    reply: tokio::sync::oneshot::Sender<Result<Vec<u8>, RenderError>>,
}

/// The render thread (made on first use), the request limit and the live run's trail.
///
/// One thread renders, one snapshot at a time, under SCHED_IDLE: it and the software driver's
/// worker threads (which inherit its policy) only get the CPU the control loop and the server do
/// not want.
pub struct Snapshots {
    jobs: Mutex<Option<std::sync::mpsc::Sender<Job>>>,
    drill: std::sync::Arc<std::sync::atomic::AtomicBool>,
    built: std::sync::Arc<std::sync::atomic::AtomicU64>,
    unavailable: Option<String>,
    permits: Semaphore,
    trail: Mutex<Vec<TrailPoint>>,
}

impl Default for Snapshots {
    fn default() -> Self {
        Self {
            jobs: Mutex::new(None),
            drill: Default::default(),
            built: Default::default(),
            unavailable: None,
            permits: Semaphore::new(MAX_QUEUED_RENDERS),
            trail: Mutex::new(Vec::new()),
        }
    }
}

impl Snapshots {
    /// Snapshots that always answer 503 with `reason` (a machine without any adapter).
    pub fn unavailable(reason: &str) -> Self {
        Self {
            unavailable: Some(reason.to_string()),
            ..Self::default()
        }
    }

    fn sender(&self) -> Result<std::sync::mpsc::Sender<Job>, ApiError> {
        let unavailable = |reason: String| {
            ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "snapshots_unavailable",
                reason,
            )
        };
        if let Some(reason) = &self.unavailable {
            return Err(unavailable(reason.clone()));
        }
        let mut jobs = self.jobs.lock().map_err(ApiError::internal)?;
        if let Some(tx) = jobs.as_ref() {
            return Ok(tx.clone());
        }
        let (tx, rx) = std::sync::mpsc::channel::<Job>();
        let (drill, built) = (self.drill.clone(), self.built.clone());
        std::thread::Builder::new()
            .name("trident-render".into())
            .spawn(move || render_thread(rx, drill, built))
            .map_err(ApiError::internal)?;
        *jobs = Some(tx.clone());
        Ok(tx)
    }

    /// Send a job to the render thread, starting a new thread if the last one is gone.
    fn submit(&self, mut job: Job) -> Result<(), ApiError> {
        for _ in 0..2 {
            match self.sender()?.send(job) {
                Ok(()) => return Ok(()),
                Err(std::sync::mpsc::SendError(back)) => {
                    job = back;
                    *self.jobs.lock().map_err(ApiError::internal)? = None;
                }
            }
        }
        Err(ApiError::internal("the render thread cannot be started"))
    }

    /// Make the next render fail as a driver crash would (a panic on the render thread): for
    /// tests and drills of the recovery.
    pub fn inject_failure(&self) {
        self.drill.store(true, std::sync::atomic::Ordering::Relaxed);
    }

    /// Renderers built so far (1 after the first snapshot; one more after each failure).
    pub fn renderers_built(&self) -> u64 {
        self.built.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// The render thread: one job at a time; a renderer built on first use, and built again after
/// any failure of it (a panic inside wgpu or the driver, a lost device), so one bad snapshot
/// never takes the others down.
fn render_thread(
    jobs: std::sync::mpsc::Receiver<Job>,
    drill: std::sync::Arc<std::sync::atomic::AtomicBool>,
    built: std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    use std::panic::{AssertUnwindSafe, catch_unwind};
    trident_runtime::realtime::lower_to_idle();
    let mut renderer: Option<Result<Renderer, RenderError>> = None;
    for job in jobs {
        // Made here, so the driver's worker threads inherit the low priority.
        let r = renderer.get_or_insert_with(|| {
            built.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Renderer::new()
        });
        let result = match r {
            Ok(r) => catch_unwind(AssertUnwindSafe(|| {
                if drill.swap(false, std::sync::atomic::Ordering::Relaxed) {
                    panic!("injected render failure");
                }
                r.render_png(&job.scene, job.width, job.height)
            }))
            .unwrap_or_else(|panic| {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into());
                Err(RenderError::Failed(format!("the renderer failed: {what}")))
            }),
            Err(e) => Err(e.clone()),
        };
        // Anything but a bad size may have left the device unusable: start afresh.
        if !matches!(result, Ok(_) | Err(RenderError::Size { .. })) {
            tracing::warn!(error = %result.as_ref().err().map(ToString::to_string).unwrap_or_default(), "snapshot failed; the renderer is rebuilt for the next one");
            renderer = None;
        }
        let _ = job.reply.send(result);
    }
}

/// Keep the current run's trail for the live snapshot (a task beside the API).
pub async fn follow_trail(state: SharedState) {
    let mut samples = state.station.runtime.subscribe();
    let mut s = Sample::default();
    let mut previous = Mode::Disabled;
    loop {
        while samples.next(&mut s) == ReadOutcome::Record {
            let moving = matches!(s.mode, Mode::Running | Mode::Stopping);
            if let Ok(mut trail) = state.snapshots.trail.lock() {
                if s.mode == Mode::Running && !matches!(previous, Mode::Running | Mode::Stopping) {
                    trail.clear();
                }
                if moving && s.seq % 2 == 0 && trail.len() < MAX_TRAIL {
                    trail.push(TrailPoint {
                        position_m: [s.position_m.x, s.position_m.y],
                        error_m: s.error_m.norm(),
                    });
                }
            }
            previous = s.mode;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// `?width=&height=`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SizeQuery {
    /// [px], default 800.
    #[param(minimum = 1, maximum = 4096)]
    pub width: Option<u32>,
    /// [px], default 800.
    #[param(minimum = 1, maximum = 4096)]
    pub height: Option<u32>,
}

fn size(q: &SizeQuery) -> Result<(u32, u32), ApiError> {
    let (w, h) = (q.width.unwrap_or(800), q.height.unwrap_or(800));
    crate::render::check_size(w, h).map_err(|e| {
        ApiError::bad_request("invalid_size", e.to_string()).with_field(
            if (1..=4096).contains(&w) {
                "height"
            } else {
                "width"
            },
        )
    })?;
    Ok((w, h))
}

/// The workspace outline for drawing (computed once, with the runtime).
pub(crate) fn outline(state: &SharedState) -> Vec<[f64; 2]> {
    state.station.runtime.workspace_outline().to_vec()
}

async fn render(
    state: &SharedState,
    scene: Scene,
    width: u32,
    height: u32,
) -> Result<Response, ApiError> {
    let _permit = state.snapshots.permits.try_acquire().map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "busy",
            "too many snapshots at once; retry",
        )
    })?;
    let scale = scene.error_scale_m;
    let (reply, answer) = tokio::sync::oneshot::channel();
    state.snapshots.submit(Job {
        scene,
        width,
        height,
        reply,
    })?;
    let png = answer
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| match e {
            RenderError::Size { .. } => ApiError::bad_request("invalid_size", e.to_string()),
            RenderError::NoAdapter(_) | RenderError::NoDevice(_) => ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "snapshots_unavailable",
                e.to_string(),
            ),
            RenderError::Failed(_) => ApiError::internal(e),
        })?;
    let mut response = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("{scale}")) {
        // The trail's colour scale runs from 0 to this error [m] (the legend has no text).
        response.headers_mut().insert("x-trident-error-scale-m", v);
    }
    Ok(response)
}

/// The robot now, with the current run's trail and path, as a PNG.
#[utoipa::path(get, path = "/api/snapshot.png", tag = "snapshots", operation_id = "live_snapshot",
    params(SizeQuery),
    responses(
        (status = 200, description = "the picture; `X-Trident-Error-Scale-M` gives the trail colours' full scale [m]", content_type = "image/png", body = Vec<u8>),
        (status = 400, description = "size out of range (1–4096 px)", body = ErrorBody),
        (status = 503, description = "busy (more than 8 at once), or no graphics adapter", body = ErrorBody),
        AuthErrors,
    ))]
pub async fn live(
    State(state): State<SharedState>,
    _caller: Caller,
    Query(query): Query<SizeQuery>,
) -> Result<Response, ApiError> {
    let (width, height) = size(&query)?;
    let mut scene = Scene::at_rest(
        &state.station.robot,
        outline(&state),
        state.station.robot.home_m,
    );
    if let Some(s) = state.station.runtime.latest() {
        scene.angles_rad = [
            s.joint_angles_rad[0],
            s.joint_angles_rad[1],
            s.joint_angles_rad[2],
        ];
        scene.position_m = [s.position_m.x, s.position_m.y];
        scene.caption = Some(format!("live · {} · t = {:.2} s", s.mode.name(), s.time_s));
        if s.mode.is_controlled() {
            scene.reference_m = Some([s.reference_m.x, s.reference_m.y]);
            scene.error_m = [s.error_m.x, s.error_m.y];
        }
        if let Some(path) = state
            .station
            .registry
            .path_points(s.trajectory_version, 400)
        {
            scene.path_m = path;
        }
    }
    if let Ok(trail) = state.snapshots.trail.lock() {
        scene.trail = trail.clone();
    }
    scene.auto_error_scale();
    render(&state, scene, width, height).await
}

/// A recorded run, its whole path and trail, as a PNG.
#[utoipa::path(get, path = "/api/runs/{id}/snapshot.png", tag = "runs", operation_id = "run_snapshot",
    params(("id" = String, Path, description = "the run's id"), SizeQuery),
    responses(
        (status = 200, description = "the picture", content_type = "image/png", body = Vec<u8>),
        (status = 400, description = "size out of range (1–4096 px)", body = ErrorBody),
        RunErrors,
        (status = 422, description = "the run's CSV cannot be read", body = ErrorBody),
        (status = 503, description = "busy, or no graphics adapter", body = ErrorBody),
        AuthErrors,
    ))]
pub async fn run(
    State(state): State<SharedState>,
    _caller: Caller,
    Path(id): Path<String>,
    Query(query): Query<SizeQuery>,
) -> Result<Response, ApiError> {
    let (width, height) = size(&query)?;
    let path = state
        .station
        .runs
        .samples_path(&id)
        .ok_or_else(|| crate::api::extract::no_run(&id))?;
    let job = state.clone();
    // Reading the file and building the scene are CPU and file work: a job.
    let scene = state
        .pool
        .run(move || {
            let rows = read_rows_file(&path)
                .map_err(|e| ApiError::unprocessable("unreadable_run", e.to_string()))?;
            let mut scene = Scene::from_run(&job.station.robot, outline(&job), &rows)
                .map_err(|e| ApiError::unprocessable("unreadable_run", e))?;
            scene.caption = Some(format!(
                "{id} · {}",
                scene.caption.as_deref().unwrap_or_default()
            ));
            Ok::<_, ApiError>(scene)
        })
        .await??;
    render(&state, scene, width, height).await
}
