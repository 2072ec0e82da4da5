//! Friction identification on the live robot, started by an operator (`POST /api/identify`):
//! the excitation's segments run one after the other like any other motion (loaded with an
//! approach move, started, supervised, recorded), a thread of its own collects their cycles
//! from the sample ring, and the fit runs when the last one completes. A stop, e-stop, fault or
//! disable during a segment cancels the job; `GET /api/identify` reports where it is.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use trident_control::identification::{FitConfig, Recording, excitation, fit_recordings};

use trident_control::identification::FrictionFit;
use trident_runtime::sample::flags;
use trident_runtime::{Command, Mode, ReadOutcome, RuntimeHandle, Sample};

/// What an operator may choose (`POST /api/identify` body; every field optional).
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct IdentifyRequest {
    /// Centre of the sweeps (default: the robot's home) [m].
    pub centre_m: Option<[f64; 2]>,
    /// Reach of the sweeps from the centre [m].
    pub radius_m: f64,
    /// One sweep pattern per speed [m/s].
    pub speeds_m_s: Vec<f64>,
    /// Acceleration limit [m/s²].
    pub max_acceleration_m_s2: f64,
}

impl Default for IdentifyRequest {
    fn default() -> Self {
        let d = trident_control::identification::IdentifyConfig::default();
        Self {
            centre_m: None,
            radius_m: d.radius_m,
            speeds_m_s: d.speeds_m_s,
            max_acceleration_m_s2: d.max_acceleration_m_s2,
        }
    }
}

/// Where a job is.
#[derive(Debug, Clone, Serialize, Default, utoipa::ToSchema)]
#[serde(tag = "state", rename_all = "lowercase")]
pub enum JobState {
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
        result: Box<IdentifyReport>,
    },
    /// Stopped before the end (stop, e-stop, fault, disable).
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

/// The one identification job a server runs at a time.
#[derive(Debug, Default)]
pub struct IdentificationJob {
    state: Arc<Mutex<JobState>>,
}

impl IdentificationJob {
    /// Where it is now.
    pub fn state(&self) -> JobState {
        self.state.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Start one (unless one is running): checks the excitation against the robot's limits
    /// first, so a bad request is refused before anything moves.
    pub fn start(&self, handle: RuntimeHandle, request: IdentifyRequest) -> Result<usize, String> {
        let mut state = self.state.lock().map_err(|e| e.to_string())?;
        if matches!(*state, JobState::Running { .. }) {
            return Err("an identification is already running".into());
        }
        let model = handle.model();
        let centre = request
            .centre_m
            .map_or(model.home_m, nalgebra::Vector2::from);
        if request.speeds_m_s.is_empty() || request.speeds_m_s.len() > 8 {
            return Err("speeds_m_s needs 1 to 8 speeds".into());
        }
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
        let n = segments.len();
        *state = JobState::Running {
            segment: 1,
            segments: n,
        };
        let shared = self.state.clone();
        std::thread::Builder::new()
            .name("trident-identify".into())
            .spawn(move || {
                let outcome = run(&handle, segments, &shared);
                if let Ok(mut s) = shared.lock() {
                    *s = outcome;
                }
            })
            .map_err(|e| e.to_string())?;
        Ok(n)
    }
}

/// Run every segment, then fit.
fn run(
    handle: &RuntimeHandle,
    segments: Vec<trident_control::Trajectory>,
    state: &Mutex<JobState>,
) -> JobState {
    let n = segments.len();
    let mut recordings = Vec::with_capacity(n);
    let started = Instant::now();
    for (k, trajectory) in segments.into_iter().enumerate() {
        if let Ok(mut s) = state.lock() {
            *s = JobState::Running {
                segment: k + 1,
                segments: n,
            };
        }
        let duration = trajectory.duration_s();
        let mut reader = handle.subscribe();
        if let Err(e) = handle.load(trajectory, true) {
            return JobState::Failed {
                reason: format!("segment {}: {e}", k + 1),
            };
        }
        if let Err(e) = handle.command(Command::Start, trident_runtime::ANSWER_TIMEOUT) {
            return JobState::Failed {
                reason: format!("segment {}: {e}", k + 1),
            };
        }
        let mut recording = Recording::default();
        let mut sample = Sample::default();
        let mut running = false;
        let deadline = Instant::now() + Duration::from_secs_f64(duration + 30.0);
        loop {
            while reader.next(&mut sample) == ReadOutcome::Record {
                match sample.mode {
                    Mode::Running => {
                        running = true;
                        // The approach move is not part of the excitation.
                        if sample.flags & flags::APPROACH == 0 {
                            recording.push(
                                sample.time_s,
                                sample.position_m,
                                sample.velocity_m_s,
                                sample.torque_nm,
                            );
                        }
                    }
                    Mode::Enabled if running => break,
                    Mode::Stopping | Mode::EStop | Mode::Fault | Mode::Disabled if running => {
                        return JobState::Cancelled {
                            reason: format!(
                                "segment {} ended in {}{}",
                                k + 1,
                                sample.mode.name(),
                                if sample.fault == trident_runtime::FaultKind::None {
                                    String::new()
                                } else {
                                    format!(" ({})", sample.fault.name())
                                }
                            ),
                        };
                    }
                    _ => {}
                }
            }
            if running && sample.mode == Mode::Enabled {
                break;
            }
            if reader.lost() > 0 {
                return JobState::Failed {
                    reason: "fell behind the sample ring".into(),
                };
            }
            if Instant::now() > deadline {
                return JobState::Failed {
                    reason: format!("segment {} did not finish", k + 1),
                };
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        recordings.push(recording);
    }
    let model = handle.model();
    match fit_recordings(&model.dynamics, &recordings, 3, &FitConfig::default()) {
        Ok((fit, delay)) => JobState::Done {
            result: Box::new(report(
                &fit,
                delay,
                started.elapsed().as_secs_f64(),
                "the robot (live)".into(),
                [None; 3],
            )),
        },
        Err(e) => JobState::Failed {
            reason: e.to_string(),
        },
    }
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
