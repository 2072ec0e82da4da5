//! Identification on the live robot, started by an operator (`POST /api/identify`): friction
//! (`"kind": "friction"`, the default) or the whole dynamics (`"kind": "dynamics"`: the
//! optimized Fourier excitation of [`dynamics`], one segment, fitted by
//! [`dynamics::fit_report`]). The excitation's segments run one after the other like any other motion (loaded with an
//! approach move, started, supervised, recorded), a thread of its own collects their cycles
//! from the sample ring, and the fit runs when the last one completes. It is a station job
//! ([`crate::station::jobs`]): a stop, e-stop, fault or disable during a segment, or a cancel,
//! ends it, and none starts the next segment; `GET /api/identify` reports where the newest one
//! is in this route's own shape, `GET /api/jobs/{id}` in every job's.

pub mod dynamics;
pub mod recordings;

use std::time::Instant;

use serde::{Deserialize, Serialize};
use trident_control::identification::{FitConfig, Recording, excitation, fit_recordings};
use trident_control::inertial::excitation::{ExcitationConfig, design_excitation};
use trident_control::{RobotDescription, Trajectory};

use trident_control::identification::FrictionFit;
use trident_runtime::RuntimeHandle;

use crate::station::jobs::{JobContext, JobError, JobOutcome, JobState, JobStep, JobView};

/// What an identification identifies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum IdentifyKind {
    /// The joints' friction from out-and-back sweeps (what this route always did).
    #[default]
    Friction,
    /// Per-chain inertial base parameters, the end-effector mass and the friction from one
    /// optimized excitation (its result a [`dynamics::DynamicsReport`]).
    Dynamics,
}

/// What an operator may choose (`POST /api/identify` body; every field optional). `radius_m`,
/// `speeds_m_s` and `max_acceleration_m_s2` are the friction sweeps'; `torque_share`,
/// `speed_share`, `max_excursion_m` and `periods` the dynamics excitation's; `centre_m` both.
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct IdentifyRequest {
    /// What to identify (default `friction`).
    pub kind: IdentifyKind,
    /// Centre of the sweeps or of the excitation (default: the robot's home) [m].
    pub centre_m: Option<[f64; 2]>,
    /// Reach of the sweeps from the centre [m] (friction).
    pub radius_m: f64,
    /// One sweep pattern per speed [m/s] (friction).
    pub speeds_m_s: Vec<f64>,
    /// Acceleration limit [m/s²] (friction).
    pub max_acceleration_m_s2: f64,
    /// Share of the torque limit the excitation's feed-forward may use, in (0, 1] (dynamics;
    /// default 0.5).
    pub torque_share: Option<f64>,
    /// Share of the path speed limit the excitation may reach, in (0, 1] (dynamics; default
    /// 0.5).
    pub speed_share: Option<f64>,
    /// Largest distance of the excitation from its centre [m], at most 0.25 (dynamics; default
    /// 0.07).
    pub max_excursion_m: Option<f64>,
    /// Periods of 2 s the excitation repeats, 1 to 20 (dynamics; default 4).
    pub periods: Option<usize>,
}

impl Default for IdentifyRequest {
    fn default() -> Self {
        let d = trident_control::identification::IdentifyConfig::default();
        Self {
            kind: IdentifyKind::Friction,
            centre_m: None,
            radius_m: d.radius_m,
            speeds_m_s: d.speeds_m_s,
            max_acceleration_m_s2: d.max_acceleration_m_s2,
            torque_share: None,
            speed_share: None,
            max_excursion_m: None,
            periods: None,
        }
    }
}

/// The dynamics excitation's default periods on the live robot (10 × 2 s, as `trident identify
/// --dynamics` runs it: fewer leave β poorly determined).
pub const DEFAULT_DYNAMICS_PERIODS: usize = 10;
/// The most periods a live dynamics excitation may repeat.
pub const MAX_DYNAMICS_PERIODS: usize = 20;

/// The fastest sweep an identification may ask for [m/s]: well above what the excitation's
/// short sweeps reach on this robot, far below a value that only a typo gives.
pub const MAX_SWEEP_SPEED_M_S: f64 = 5.0;
/// The longest reach of a sweep from its centre [m].
pub const MAX_SWEEP_RADIUS_M: f64 = 0.25;
/// The largest acceleration limit an identification may ask for [m/s²].
pub const MAX_SWEEP_ACCELERATION_M_S2: f64 = 100.0;

impl IdentifyRequest {
    /// The request's own values in range: finite, positive, within the limits above (a
    /// negative radius or a speed of 1e308 m/s used to be planned). Whether the sweeps fit the
    /// robot is planning's to say.
    pub fn check(&self) -> Result<(), String> {
        if let Some(c) = self.centre_m
            && !c.iter().all(|v| v.is_finite())
        {
            return Err("centre_m must be finite".into());
        }
        match self.kind {
            IdentifyKind::Friction => self.check_friction(),
            IdentifyKind::Dynamics => self.excitation().map(|_| ()),
        }
    }

    /// The dynamics excitation's design limits of this request (checked: each value finite and
    /// in range, and no friction sweep field given).
    pub fn excitation(&self) -> Result<ExcitationConfig, String> {
        let d = Self::default();
        for (name, given) in [
            ("radius_m", self.radius_m != d.radius_m),
            ("speeds_m_s", self.speeds_m_s != d.speeds_m_s),
            (
                "max_acceleration_m_s2",
                self.max_acceleration_m_s2 != d.max_acceleration_m_s2,
            ),
        ] {
            if given {
                return Err(format!(
                    "{name} is a friction sweep's; a dynamics identification does not take it"
                ));
            }
        }
        let share = |name: &str, v: Option<f64>, default: f64| match v {
            None => Ok(default),
            Some(v) if v.is_finite() && v > 0.0 && v <= 1.0 => Ok(v),
            Some(v) => Err(format!("{name} must be above 0 and at most 1, got {v}")),
        };
        let defaults = ExcitationConfig::default();
        let torque_share = share("torque_share", self.torque_share, defaults.torque_share)?;
        let speed_share = share("speed_share", self.speed_share, defaults.speed_share)?;
        let max_excursion_m = match self.max_excursion_m {
            None => defaults.max_excursion_m,
            Some(v) if v.is_finite() && v > 0.0 && v <= MAX_SWEEP_RADIUS_M => v,
            Some(v) => {
                return Err(format!(
                    "max_excursion_m must be above 0 and at most {MAX_SWEEP_RADIUS_M} m, got {v}"
                ));
            }
        };
        let periods = match self.periods {
            None => DEFAULT_DYNAMICS_PERIODS,
            Some(n) if (1..=MAX_DYNAMICS_PERIODS).contains(&n) => n,
            Some(n) => {
                return Err(format!(
                    "periods must be between 1 and {MAX_DYNAMICS_PERIODS}, got {n}"
                ));
            }
        };
        Ok(ExcitationConfig {
            centre_m: self.centre_m,
            torque_share,
            speed_share,
            max_excursion_m,
            periods,
            ..defaults
        })
    }

    fn check_friction(&self) -> Result<(), String> {
        for (name, given) in [
            ("torque_share", self.torque_share.is_some()),
            ("speed_share", self.speed_share.is_some()),
            ("max_excursion_m", self.max_excursion_m.is_some()),
            ("periods", self.periods.is_some()),
        ] {
            if given {
                return Err(format!(
                    "{name} is a dynamics excitation's; set \"kind\": \"dynamics\" to use it"
                ));
            }
        }
        let within = |name: &str, v: f64, max: f64, unit: &str| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err(format!(
                    "{name} must be above 0 and at most {max} {unit}, got {v}"
                ))
            }
        };
        if self.speeds_m_s.is_empty() || self.speeds_m_s.len() > 8 {
            return Err("speeds_m_s needs 1 to 8 speeds".into());
        }
        for &speed in &self.speeds_m_s {
            within("each of speeds_m_s", speed, MAX_SWEEP_SPEED_M_S, "m/s")?;
        }
        within("radius_m", self.radius_m, MAX_SWEEP_RADIUS_M, "m")?;
        within(
            "max_acceleration_m_s2",
            self.max_acceleration_m_s2,
            MAX_SWEEP_ACCELERATION_M_S2,
            "m/s²",
        )?;
        Ok(())
    }
}

/// `GET /api/identify`: where the newest identification is, in the shape this route has
/// always had (the job itself is at `/api/jobs/{id}`).
#[derive(Debug, Clone, Serialize, Default, utoipa::ToSchema)]
#[serde(tag = "state", rename_all = "lowercase")]
pub enum IdentifyState {
    /// None started yet.
    #[default]
    Idle,
    /// Running segment `segment` (from 1) of `segments`.
    Running {
        /// Current segment.
        segment: usize,
        /// All segments.
        segments: usize,
    },
    /// Finished with a fit.
    Done {
        /// The result, as `trident identify --json` prints it.
        #[schema(value_type = IdentifyReport)]
        result: Box<serde_json::Value>,
    },
    /// Stopped before the end (stop, e-stop, fault, disable, a cancel).
    Cancelled {
        /// Why.
        reason: String,
    },
    /// The data did not determine the friction, or a segment could not run.
    Failed {
        /// Why.
        reason: String,
    },
}

impl IdentifyState {
    /// The state of the identification job `job` (`None`: none started).
    pub fn of(job: Option<JobView>) -> Self {
        let Some(job) = job else {
            return Self::Idle;
        };
        let reason = || {
            job.error
                .as_ref()
                .map_or_else(|| job.message.clone(), |e| e.message.clone())
        };
        match job.state {
            JobState::Queued | JobState::Running => {
                let step = job.step.unwrap_or(JobStep {
                    current: 1,
                    total: 1,
                });
                Self::Running {
                    segment: step.current,
                    segments: step.total,
                }
            }
            JobState::Done => Self::Done {
                result: Box::new(job.result.clone().unwrap_or_default()),
            },
            JobState::Cancelled => Self::Cancelled { reason: reason() },
            JobState::Failed => Self::Failed { reason: reason() },
        }
    }
}

/// The excitation of `request`, each segment planned (and so checked against the robot's
/// limits) from where the robot holds: a bad request is refused before anything moves.
pub fn prepare(
    handle: &RuntimeHandle,
    request: &IdentifyRequest,
) -> Result<Vec<trident_control::Trajectory>, String> {
    let model = handle.model();
    let centre = request
        .centre_m
        .map_or(model.home_m, nalgebra::Vector2::from);
    request.check()?;
    let segments = excitation(
        centre,
        request.radius_m,
        &request.speeds_m_s,
        request.max_acceleration_m_s2,
    )
    .map_err(|e| e.to_string())?;
    for t in &segments {
        handle.plan(t.clone(), true).map_err(|e| e.to_string())?;
    }
    Ok(segments)
}

fn cancelled(reason: String) -> JobError {
    JobError::new("cancelled", reason)
}

/// The job's body: run every segment, then fit. A cancel between segments ends it before the
/// next one moves; a cancel during one stops the robot under control.
pub fn run(
    handle: &RuntimeHandle,
    segments: Vec<trident_control::Trajectory>,
    job: &JobContext,
) -> JobOutcome {
    let n = segments.len();
    let mut recordings = Vec::with_capacity(n);
    let started = Instant::now();
    for (k, trajectory) in segments.into_iter().enumerate() {
        if job.cancelled() {
            return Err(cancelled(format!(
                "cancelled before segment {} of {n}",
                k + 1
            )));
        }
        job.step(k + 1, n, format!("segment {} of {n}", k + 1));
        let label = format!("segment {}", k + 1);
        recordings.push(run_segment(handle, trajectory, job, &label, |_| {})?);
    }
    job.progress(1.0, "fitting");
    // The inertial torques the fit takes away are the model's the controllers cancel now.
    let model = handle.control_model();
    let (fit, delay) = fit_recordings(&model.dynamics, &recordings, 3, &FitConfig::default())
        .map_err(|e| JobError::new("fit", e.to_string()))?;
    let result = report(
        &fit,
        delay,
        started.elapsed().as_secs_f64(),
        "the robot (live)".into(),
        [None; 3],
    );
    serde_json::to_value(result).map_err(|e| JobError::new("internal", e.to_string()))
}

/// Run `trajectory` ([`crate::job_motion::follow`]) and record its cycles (the approach left
/// out); `moved(s)` is told how far into the path it is [s].
fn run_segment(
    handle: &RuntimeHandle,
    trajectory: Trajectory,
    job: &JobContext,
    label: &str,
    mut moved: impl FnMut(f64),
) -> Result<Recording, JobError> {
    let mut recording = Recording::default();
    let mut first_s: Option<f64> = None;
    crate::job_motion::follow(handle, trajectory, job, label, |sample| {
        let t0 = *first_s.get_or_insert(sample.time_s);
        recording.push(
            sample.time_s,
            sample.position_m,
            sample.velocity_m_s,
            sample.torque_nm,
        );
        moved(sample.time_s - t0);
    })?;
    Ok(recording)
}

/// The dynamics excitation of `request` (its kind `dynamics`), designed on the model the
/// controllers use now and planned (so checked against the robot's limits, with its approach
/// move) from where the robot holds: a bad request is refused before anything moves.
pub fn prepare_dynamics(
    handle: &RuntimeHandle,
    request: &IdentifyRequest,
) -> Result<Trajectory, String> {
    request.check()?;
    let config = request.excitation()?;
    let designed =
        design_excitation(&handle.control_model(), &config).map_err(|e| e.to_string())?;
    let trajectory = Trajectory::Fourier(designed.path);
    handle
        .plan(trajectory.clone(), true)
        .map_err(|e| e.to_string())?;
    Ok(trajectory)
}

/// The dynamics job's body: run the excitation (progress by the time it has moved), then fit
/// it for `description` (the description of the model in effect: its values are the prior and
/// the report's nominal).
pub fn run_dynamics(
    handle: &RuntimeHandle,
    description: &RobotDescription,
    trajectory: Trajectory,
    job: &JobContext,
) -> Result<dynamics::DynamicsReport, JobError> {
    if job.cancelled() {
        return Err(cancelled("cancelled before the excitation".into()));
    }
    let duration = trajectory.duration_s().max(1e-9);
    job.step(1, 1, "approaching the excitation's start");
    let mut last = -1.0;
    let recording = run_segment(handle, trajectory, job, "the excitation", |t| {
        // Reported every tenth of a second of motion, not every poll.
        if t - last >= 0.1 {
            last = t;
            job.progress(
                0.95 * (t / duration),
                format!("exciting: {t:.1} of {duration:.1} s"),
            );
        }
    })?;
    job.progress(0.95, "fitting");
    dynamics::fit_report(
        description,
        std::slice::from_ref(&recording),
        "the robot (live)".into(),
        None,
    )
    .map_err(|e| JobError::new("fit", e.to_string()))
}

/// The plant's own friction, where it has Coulomb + viscous parts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TrueFriction {
    /// Coulomb level [N·m].
    pub coulomb_nm: f64,
    /// Viscous coefficient [N·m·s/rad].
    pub viscous_nm_s_per_rad: f64,
}

/// One joint in `--json`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct JointReport {
    /// Fitted Coulomb level [N·m].
    pub coulomb_nm: f64,
    /// Fitted viscous coefficient [N·m·s/rad].
    pub viscous_nm_s_per_rad: f64,
    /// RMS residual as joint torque [N·m].
    pub residual_rms_nm: f64,
    /// Standard error of the Coulomb level [N·m].
    pub coulomb_std_nm: f64,
    /// Standard error of the viscous coefficient [N·m·s/rad].
    pub viscous_std_nm_s_per_rad: f64,
    /// The simulated plant's values (absent for a recorded run).
    #[serde(rename = "true", skip_serializing_if = "Option::is_none")]
    pub truth: Option<TrueFriction>,
}

/// What `--json` prints.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct IdentifyReport {
    /// Per active joint.
    pub joints: Vec<JointReport>,
    /// Where the data came from: `plant:NAME` or the run's path.
    pub source: String,
    /// The torque delay that explained the data best [cycles].
    pub delay_cycles: usize,
    /// Cycles used by the fit, and offered.
    pub samples_used: usize,
    /// Cycles offered.
    pub samples_total: usize,
    /// Excitation time [s] (the run's length for a recorded run).
    pub duration_s: f64,
}

/// Build the report from a fit.
pub fn report(
    fit: &FrictionFit,
    delay_cycles: usize,
    duration_s: f64,
    source: String,
    truth: [Option<TrueFriction>; 3],
) -> IdentifyReport {
    IdentifyReport {
        joints: (0..3)
            .map(|i| {
                let j = &fit.joints[i];
                JointReport {
                    coulomb_nm: j.coulomb_nm,
                    viscous_nm_s_per_rad: j.viscous_nm_s_per_rad,
                    residual_rms_nm: j.residual_rms_nm,
                    coulomb_std_nm: j.coulomb_std_nm,
                    viscous_std_nm_s_per_rad: j.viscous_std_nm_s_per_rad,
                    truth: truth[i],
                }
            })
            .collect(),
        source,
        delay_cycles,
        samples_used: fit.samples_used,
        samples_total: fit.samples_total,
        duration_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A negative radius and a speed of 1e308 m/s were planned and run; now they are refused
    /// before anything is planned, as are NaN, zero and an empty or long list of speeds.
    #[test]
    fn regression_a_negative_radius_and_an_absurd_speed_were_accepted() {
        let ok = IdentifyRequest::default();
        assert_eq!(ok.check(), Ok(()));
        let bad = [
            IdentifyRequest {
                radius_m: -0.06,
                ..ok.clone()
            },
            IdentifyRequest {
                radius_m: 0.0,
                ..ok.clone()
            },
            IdentifyRequest {
                speeds_m_s: vec![1e308],
                ..ok.clone()
            },
            IdentifyRequest {
                speeds_m_s: vec![0.1, f64::NAN],
                ..ok.clone()
            },
            IdentifyRequest {
                speeds_m_s: vec![],
                ..ok.clone()
            },
            IdentifyRequest {
                speeds_m_s: vec![0.1; 9],
                ..ok.clone()
            },
            IdentifyRequest {
                max_acceleration_m_s2: f64::INFINITY,
                ..ok.clone()
            },
            IdentifyRequest {
                centre_m: Some([f64::NAN, 0.2]),
                ..ok.clone()
            },
        ];
        for request in bad {
            assert!(request.check().is_err(), "{request:?}");
        }
    }

    /// The dynamics kind: its own fields checked (finite, in range, the field named), the
    /// friction sweep's refused on it and its own refused on a friction request; a body without
    /// `kind` is the friction request it always was.
    #[test]
    fn a_dynamics_request_is_checked_field_by_field() {
        let plain: IdentifyRequest = serde_json::from_str("{}").unwrap();
        assert_eq!(plain, IdentifyRequest::default());
        assert_eq!(plain.kind, IdentifyKind::Friction);
        let dynamics: IdentifyRequest = serde_json::from_str(r#"{"kind": "dynamics"}"#).unwrap();
        assert_eq!(dynamics.check(), Ok(()));
        let config = dynamics.excitation().unwrap();
        assert_eq!(config.torque_share, 0.5);
        assert_eq!(config.speed_share, 0.5);
        assert_eq!(config.max_excursion_m, 0.07);
        assert_eq!(config.periods, DEFAULT_DYNAMICS_PERIODS);
        let chosen: IdentifyRequest = serde_json::from_str(
            r#"{"kind": "dynamics", "torque_share": 0.3, "speed_share": 1.0,
                "max_excursion_m": 0.05, "periods": 2, "centre_m": [0.0, 0.01]}"#,
        )
        .unwrap();
        let config = chosen.excitation().unwrap();
        assert_eq!(
            (
                config.torque_share,
                config.speed_share,
                config.max_excursion_m
            ),
            (0.3, 1.0, 0.05)
        );
        assert_eq!((config.periods, config.centre_m), (2, Some([0.0, 0.01])));
        assert!(serde_json::from_str::<IdentifyRequest>(r#"{"kind": "inertia"}"#).is_err());
        let bad = |json: &str, field: &str| {
            let request: IdentifyRequest = serde_json::from_str(json).unwrap();
            let error = request.check().expect_err(json);
            assert!(error.contains(field), "{json}: {error}");
        };
        bad(r#"{"kind": "dynamics", "torque_share": 0}"#, "torque_share");
        bad(
            r#"{"kind": "dynamics", "torque_share": 1.5}"#,
            "torque_share",
        );
        bad(
            r#"{"kind": "dynamics", "speed_share": -0.1}"#,
            "speed_share",
        );
        bad(
            r#"{"kind": "dynamics", "max_excursion_m": 0.5}"#,
            "max_excursion_m",
        );
        bad(
            r#"{"kind": "dynamics", "max_excursion_m": 0}"#,
            "max_excursion_m",
        );
        bad(r#"{"kind": "dynamics", "periods": 0}"#, "periods");
        bad(r#"{"kind": "dynamics", "periods": 21}"#, "periods");
        bad(r#"{"kind": "dynamics", "radius_m": 0.05}"#, "radius_m");
        bad(r#"{"kind": "dynamics", "speeds_m_s": [0.1]}"#, "speeds_m_s");
        bad(r#"{"torque_share": 0.5}"#, "torque_share");
        bad(r#"{"kind": "friction", "periods": 4}"#, "periods");
        let nan = IdentifyRequest {
            kind: IdentifyKind::Dynamics,
            speed_share: Some(f64::NAN),
            ..IdentifyRequest::default()
        };
        assert!(nan.check().unwrap_err().contains("speed_share"));
        let centre = IdentifyRequest {
            kind: IdentifyKind::Dynamics,
            centre_m: Some([f64::INFINITY, 0.0]),
            ..IdentifyRequest::default()
        };
        assert!(centre.check().unwrap_err().contains("centre_m"));
    }
}
