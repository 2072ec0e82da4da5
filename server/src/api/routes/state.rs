//! `GET /api/state`: the latest cycle, the lease, the loop's statistics, the stream's
//! counters, what the OS granted the loop, the alarms and the drive.

use std::time::Instant;

use axum::Json;
use axum::extract::State;

use crate::api::SharedState;
use crate::api::error::ApiError;
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::api::responses::{Alarm, ProgramProgress, SampleView, StateResponse, StreamCounters};
use crate::requests::TrajectoryBody;
use trident_control::Trajectory;
use trident_runtime::sample::flags;
use trident_runtime::{Mode, Sample};

/// The latest cycle, the lease, the loop's statistics and what the OS granted it.
#[utoipa::path(get, path = "/api/state", tag = "state",
    responses(
        (status = 200, description = "the latest cycle", body = StateResponse),
        AuthErrors,
    ))]
pub(super) async fn state(
    State(state): State<SharedState>,
    caller: Caller,
) -> Result<Json<StateResponse>, ApiError> {
    let latest = state.station.runtime.latest().unwrap_or_default();
    let lease = state
        .lease
        .lock()
        .map_err(ApiError::internal)?
        .view(Instant::now());
    let passive_joints_m = state
        .station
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
        loop_stats: state.station.runtime.stats(),
        stream: StreamCounters {
            clients: state.counters.stream_clients.load(Relaxed),
            dropped_frames: state.counters.stream_dropped_frames.load(Relaxed),
        },
        realtime: Some(state.station.realtime.clone()),
        alarms: state
            .station
            .recorder
            .alarm()
            .map(|message| Alarm {
                code: "recording_failed".into(),
                message,
            })
            .into_iter()
            .collect(),
        drive: state.station.drive_view(latest.fault),
        loop_failure: state.station.runtime.loop_failure().map(str::to_string),
        program: program_progress(&state, &latest),
    }))
}

/// Which line of the loaded program the sample is on: its path time less the approach.
fn program_progress(state: &SharedState, latest: &Sample) -> Option<ProgramProgress> {
    let trajectories = state.station.registry.trajectories.lock().ok()?;
    let registered = trajectories.get(&latest.trajectory_version)?;
    let (TrajectoryBody::Program { program, .. }, Trajectory::Program(path)) =
        (&registered.request, &registered.planned.trajectory)
    else {
        return None;
    };
    let approach_s = registered.planned.approach.map_or(0.0, |a| a.duration_s());
    let running = matches!(latest.mode, Mode::Running | Mode::Stopping);
    let path_s = if running {
        latest.trajectory_time_s - approach_s
    } else {
        0.0
    };
    Some(ProgramProgress {
        id: program.clone(),
        line: path.line_at(path_s),
        paused: latest.flags & flags::PAUSED != 0,
        running,
    })
}
