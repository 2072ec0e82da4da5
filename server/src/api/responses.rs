//! The API's response bodies: every one a `Serialize` + [`ToSchema`] type, so the OpenAPI
//! document is generated from exactly what the handlers return (pure: no I/O).

use nalgebra::Vector2;
use serde::Serialize;
use trident_control::preview::Preview;
use trident_runtime::{FaultKind, Mode, RealtimeReport, Sample, StatsSnapshot};
use utoipa::ToSchema;

use super::access::{LeaseView, Role};
pub use crate::recording::{EndKind, EventPage, LoggedEvent};
pub use crate::station::views::{
    ActiveLimits, ControllerKindInfo, ControllerResponse, DriveView, GainBound, RobotResponse,
    RunListItem, RunsResponse,
};

/// `GET /api/alarms`: the alarm list and the safety limits in effect.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct AlarmsView {
    /// The alarms, their counts.
    #[serde(flatten)]
    pub list: crate::station::alarms::AlarmsResponse,
    /// The safety limits the supervisor enforces now (the dashboard shows them beside the
    /// alarms).
    pub limits: ActiveLimits,
}

fn v2(v: &Vector2<f64>) -> [f64; 2] {
    [v.x, v.y]
}

/// One control cycle as the API shows it (in `/api/state` and every stream frame).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct SampleView {
    /// Cycle number since the loop started.
    pub seq: u64,
    /// Control time [s].
    pub t: f64,
    /// The supervisor's mode.
    pub mode: Mode,
    /// The latched fault; null when none.
    pub fault: Option<FaultKind>,
    /// The active control law (`nct`, `ct`, `apd`, `pd`, `npd`).
    pub controller: String,
    /// Gains version in effect.
    pub gains_version: u64,
    /// Trajectory version loaded (0: none yet).
    pub trajectory_version: u64,
    /// Time along the current motion [s].
    pub trajectory_time_s: f64,
    /// Reference position [m].
    pub reference_m: [f64; 2],
    /// Reference velocity [m/s].
    pub reference_velocity_m_s: [f64; 2],
    /// Estimated position [m].
    pub position_m: [f64; 2],
    /// Estimated velocity [m/s].
    pub velocity_m_s: [f64; 2],
    /// Tracking error [m].
    pub error_m: [f64; 2],
    /// Commanded torques [N·m].
    pub torque_nm: [f64; 3],
    /// Theorem 1's V.
    pub lyapunov: f64,
    /// Active joint angles [rad].
    pub joint_angles_rad: [f64; 3],
    /// This cycle's start minus its deadline [µs].
    pub period_error_us: f64,
    /// Sample flag bits (see the runtime's `sample::flags`).
    pub flags: u32,
}

impl From<&Sample> for SampleView {
    fn from(s: &Sample) -> Self {
        Self {
            seq: s.seq,
            t: s.time_s,
            mode: s.mode,
            fault: (s.fault != FaultKind::None).then_some(s.fault),
            controller: s.controller.name().to_string(),
            gains_version: s.gains_version,
            trajectory_version: s.trajectory_version,
            trajectory_time_s: s.trajectory_time_s,
            reference_m: v2(&s.reference_m),
            reference_velocity_m_s: v2(&s.reference_velocity_m_s),
            position_m: v2(&s.position_m),
            velocity_m_s: v2(&s.velocity_m_s),
            error_m: v2(&s.error_m),
            torque_nm: [s.torque_nm[0], s.torque_nm[1], s.torque_nm[2]],
            lyapunov: s.lyapunov,
            joint_angles_rad: [
                s.joint_angles_rad[0],
                s.joint_angles_rad[1],
                s.joint_angles_rad[2],
            ],
            period_error_us: s.period_error_s * 1e6,
            flags: s.flags,
        }
    }
}

/// The loaded program's progress (`/api/state`).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ProgramProgress {
    /// The program's id.
    pub id: String,
    /// The line being run (the first point's line before it moves, on the approach too).
    pub line: u32,
    /// Whether it holds at an M0 pause (`POST /api/motion/resume` goes on).
    pub paused: bool,
    /// Whether it is running (or stopping).
    pub running: bool,
}

/// Stream clients and what they lost.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct StreamCounters {
    /// Connected now.
    pub clients: u64,
    /// Frames dropped for slow clients since start.
    pub dropped_frames: u64,
}

/// `GET /api/state`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct StateResponse {
    /// The latest cycle.
    #[serde(flatten)]
    pub latest: SampleView,
    /// The passive joints at the estimated position [m] (absent where it is out of reach).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub passive_joints_m: Option<Vec<[f64; 2]>>,
    /// The control lease; null when free.
    pub lease: Option<LeaseView>,
    /// The caller's role.
    pub role: Role,
    /// The loop's statistics.
    #[serde(rename = "loop")]
    pub loop_stats: StatsSnapshot,
    /// Stream clients.
    pub stream: StreamCounters,
    /// What the OS granted the loop thread (null when not known).
    pub realtime: Option<RealtimeReport>,
    /// Conditions an operator must see (e.g. runs not being recorded); empty when all is well.
    pub alarms: Vec<Alarm>,
    /// Why the control loop died, if it did: it panicked, took torque off and stopped, and the
    /// server is exiting; null while the loop runs.
    pub loop_failure: Option<String>,
    /// The drive: per axis its CiA 402 state, statusword, actual torque and error code; the
    /// bus counters for EtherCAT.
    pub drive: DriveView,
    /// The loaded program's progress; null when the loaded trajectory is not a program.
    pub program: Option<ProgramProgress>,
}

/// A condition an operator must see.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Alarm {
    /// Machine-readable: `recording_failed`.
    pub code: String,
    /// For a human.
    pub message: String,
}

/// `POST /api/trajectory`: the validated motion's preview, and its version once loaded.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrajectoryResponse {
    /// Points, duration and feed-forward torque of exactly the motion that runs.
    #[serde(flatten)]
    pub preview: Preview,
    /// The request's kind.
    pub kind: String,
    /// Length of the approach move from the current position [m]; null when none.
    pub approach_m: Option<f64>,
    /// True for a dry run (nothing was loaded).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dry_run: Option<bool>,
    /// The trajectory version samples will carry (when loaded).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
}

/// `POST /api/motion/{action}`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct MotionResponse {
    /// Always true (a refusal is an error).
    pub ok: bool,
    /// The action done.
    pub command: String,
    /// The mode right after.
    pub mode: Option<Mode>,
    /// The newest cycle the loop had completed when the request was received (the `seq` of
    /// recorded rows): a stop or e-stop shows in the recording within a cycle or two of it.
    pub received_cycle: Option<u64>,
}

/// `POST /api/jog`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct JogResponse {
    /// Always true.
    pub ok: bool,
    /// Send the next jog within this long or the robot brakes [s].
    pub heartbeat_timeout_s: f64,
}

/// `POST /api/identify`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct IdentifyStarted {
    /// Always true.
    pub ok: bool,
    /// Excitation segments that will run.
    pub segments: usize,
    /// The job that runs them (`GET /api/jobs/{id}`).
    pub job: String,
}

/// `POST /api/lease`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct LeaseGranted {
    /// Send it back as `X-Lease-Id`.
    pub lease_id: String,
    /// The holder's name, as others see it.
    pub holder: String,
    /// Renew before this [s].
    pub expires_in_s: f64,
}

/// A plain acknowledgement.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Ack {
    /// Always true.
    pub ok: bool,
}

/// `GET /healthz`: the process answers.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: String,
}

/// `GET /readyz`: whether the control loop is running.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Readiness {
    /// The loop ran cycles while the probe watched.
    pub ready: bool,
    /// Cycles run so far.
    pub loop_cycles: u64,
    /// The mode now.
    pub mode: Option<Mode>,
    /// Why the control loop died, if it did (the server then exits).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loop_failure: Option<String>,
}
