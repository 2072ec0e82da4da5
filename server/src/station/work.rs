//! The station's jobs: what each checks before it is accepted, and its body.

use trident_runtime::Mode;

use super::Station;
use super::jobs::{JobError, JobKind, JobRefusal, JobView};
use crate::frf::{self, FrfRequest};
use crate::identification::{self, IdentifyKind, IdentifyRequest};
use crate::replay::{ReplayOutcome, ReplayRequest};

/// Why a job was not started.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartRefusal {
    /// The robot is not enabled and standing still (a job that moves it starts from there).
    #[error("enable the robot (and let it stand still) before starting a job that moves it")]
    NotEnabled,
    /// The request does not fit the robot (`code` names what).
    #[error("{message}")]
    Invalid {
        /// A stable code for the API.
        code: &'static str,
        /// What does not fit.
        message: String,
    },
    /// The runs directory has too little room to record the motion.
    #[error("{0}")]
    NoRoomToRecord(String),
    /// The job book refused it (another moving job, a full queue).
    #[error(transparent)]
    Refused(#[from] JobRefusal),
}

impl Station {
    /// Whether a run may start: only with room to record it (`recorder.min_free_bytes`),
    /// unless the configuration allows unrecorded runs.
    pub fn room_to_record(&self) -> Result<(), StartRefusal> {
        let needed = self.config.recorder.min_free_bytes;
        match crate::recording::free_bytes(self.runs.dir()) {
            Some(free) if free < needed && !self.config.recorder.allow_unrecorded => {
                Err(StartRefusal::NoRoomToRecord(format!(
                    "the runs directory has {free} bytes free; recording a run needs {needed} (recorder.min_free_bytes): free some space, or set recorder.allow_unrecorded to run without a recording"
                )))
            }
            _ => Ok(()),
        }
    }

    /// What a job that moves the robot needs before it is accepted: no other such job, the
    /// robot enabled and standing still, and room to record the motion.
    fn ready_to_move(&self) -> Result<(), StartRefusal> {
        // Another job moving the robot first: it is why the robot is not standing enabled
        // (the second of two requests otherwise read not_enabled once the first had started).
        if let Some(kind) = self.jobs.moving() {
            return Err(JobRefusal::RobotBusy(kind.name()).into());
        }
        if self.runtime.latest().map(|s| s.mode) != Some(Mode::Enabled) {
            return Err(StartRefusal::NotEnabled);
        }
        self.room_to_record()
    }

    /// Start the friction identification on the live robot: the robot enabled, room to record
    /// its segments, the excitation planned and checked (CPU work: call it off the async
    /// workers). Any stop or e-stop cancels it.
    pub fn start_identification(
        &self,
        request: IdentifyRequest,
    ) -> Result<(JobView, usize), StartRefusal> {
        self.ready_to_move()?;
        if request.kind == IdentifyKind::Dynamics {
            return self.start_dynamics_identification(&request);
        }
        let segments = identification::prepare(&self.runtime, &request).map_err(|message| {
            StartRefusal::Invalid {
                code: "invalid_identification",
                message,
            }
        })?;
        let n = segments.len();
        let handle = self.runtime.clone();
        let job = self.jobs.start(JobKind::Identify, true, move |job| {
            identification::run(&handle, segments, job)
        })?;
        let _ = self.events.send(
            serde_json::json!({"type": "event", "event": "identify-started", "segments": n, "job": job.id})
                .to_string(),
        );
        Ok((job, n))
    }

    /// The dynamics identification: the excitation designed on the model in effect and
    /// planned from where the robot holds, then run and fitted as a job; what it identifies is
    /// kept for `POST /api/model`.
    fn start_dynamics_identification(
        &self,
        request: &IdentifyRequest,
    ) -> Result<(JobView, usize), StartRefusal> {
        let trajectory =
            identification::prepare_dynamics(&self.runtime, request).map_err(|message| {
                StartRefusal::Invalid {
                    code: "invalid_identification",
                    message,
                }
            })?;
        let description = self
            .models
            .current_description()
            .unwrap_or_else(|| self.robot.clone());
        let handle = self.runtime.clone();
        let duration_s = trajectory.duration_s();
        let models = self.models.clone();
        let job = self
            .jobs
            .start(JobKind::IdentifyDynamics, true, move |job| {
                let report = identification::run_dynamics(&handle, &description, trajectory, job)?;
                models.remember_identified(job.id(), &description, &report);
                serde_json::to_value(&report).map_err(|e| JobError::new("internal", e.to_string()))
            })?;
        let _ = self.events.send(
            serde_json::json!({"type": "event", "event": "identify-started", "kind": "dynamics", "duration_s": duration_s, "job": job.id})
                .to_string(),
        );
        Ok((job, 1))
    }
}

impl Station {
    /// Start a frequency-response measurement on the live robot: the robot enabled, room to
    /// record it, the request checked on the model in effect (the prediction against the
    /// workspace, the margins, the torque and speed limits) and planned from where the robot
    /// holds (CPU work: call it off the async workers). Any stop or e-stop cancels it.
    pub fn start_frf(&self, request: FrfRequest) -> Result<JobView, StartRefusal> {
        self.ready_to_move()?;
        let prepared = frf::live::prepare(&self.runtime, &request, self.plant.as_ref()).map_err(
            |message| StartRefusal::Invalid {
                code: "invalid_frf",
                message,
            },
        )?;
        let handle = self.runtime.clone();
        let gains = self.runtime.controller_config().gains;
        let gains_version = self.runtime.latest().map(|s| s.gains_version);
        let plant = match &self.plant {
            Some(p) => format!("simulated: {}", p.name),
            None => self.runtime.drive_info().name.clone(),
        };
        let duration_s = prepared.path.signal.total_duration_s();
        let job = self.jobs.start(JobKind::Frf, true, move |job| {
            let context = frf::Context {
                controller: gains.kind().name().to_string(),
                gains: serde_json::to_value(crate::requests::ControllerBody::from_gains(&gains))
                    .unwrap_or_default(),
                gains_version,
                plant,
                id: Some(job.id().to_string()),
            };
            let report = frf::live::run(&handle, &prepared, context, job)?;
            serde_json::to_value(&report).map_err(|e| JobError::new("internal", e.to_string()))
        })?;
        let _ = self.events.send(
            serde_json::json!({"type": "event", "event": "frf-started", "duration_s": duration_s, "job": job.id})
                .to_string(),
        );
        Ok(job)
    }
}

/// Which law a tuning job tunes.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum TuneLaw {
    /// Nonlinear computed torque: the paper's seven steps.
    #[default]
    Nct,
    /// Computed torque: steps 1–3 (CT is NCT with a1 = a2 = 1).
    Ct,
}

/// `POST /api/jobs/tune`: the paper's tuning on the simulated plant (every field optional).
/// It moves nothing: the robot runs on while it computes, and the gains it finds are a
/// result to apply (`PUT /api/controller` takes `result.gains`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TuneRequest {
    /// Plant preset the simulations run on: `ideal`, `frictionless` or `paper`.
    pub plant: String,
    /// The trajectory tuned for (default: the paper's circle).
    pub trajectory: Option<crate::requests::TrajectoryBody>,
    /// The law to tune.
    pub controller: TuneLaw,
    /// The paper's steps alone, without the robust Nelder–Mead refinement after them.
    pub procedure_only: bool,
    /// Worker threads for the simulations, 1 to the machine's cores.
    pub threads: usize,
    /// Objective evaluations the refinement may spend, 1–500 (each is 1 + 4 runs).
    pub max_evaluations: usize,
}

impl Default for TuneRequest {
    fn default() -> Self {
        Self {
            plant: "paper".into(),
            trajectory: None,
            controller: TuneLaw::Nct,
            procedure_only: false,
            threads: 1,
            max_evaluations: crate::tuning::TuneOptions::default().max_evaluations,
        }
    }
}

/// A tuning job's result.
#[derive(Debug, Clone, serde::Serialize, utoipa::ToSchema)]
pub struct TuneOutcome {
    /// The tuned gains, in the form `PUT /api/controller` takes.
    #[schema(value_type = Object)]
    pub gains: crate::requests::ControllerBody,
    /// RMS error per axis with them [m].
    pub rms_error_m: [f64; 2],
    /// The same with the paper's gains [m].
    pub baseline_rms_error_m: [f64; 2],
    /// Peak torque per actuator with the tuned gains [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Simulated runs used.
    pub runs: usize,
    /// Wall time [s].
    pub seconds: f64,
    /// Each step: what it did and found.
    #[schema(value_type = Vec<Object>)]
    pub steps: Vec<crate::tuning::StepReport>,
}

impl Station {
    /// Start a tuning job (checked first: the plant preset, the trajectory, the threads).
    /// It computes only, waiting its turn behind another computing job.
    pub fn start_tuning(&self, request: TuneRequest) -> Result<JobView, StartRefusal> {
        let invalid = |message: String| StartRefusal::Invalid {
            code: "invalid_tuning",
            message,
        };
        let plant = trident_control::PlantConfig::preset(&request.plant)
            .map_err(|e| invalid(format!("plant: {e}")))?;
        let trajectory = match &request.trajectory {
            Some(body) => body
                .to_trajectory()
                .map_err(|e| invalid(format!("trajectory: {}", e.message)))?,
            None => {
                trident_control::Trajectory::Circle(trident_control::trajectory::CirclePath::paper())
            }
        };
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if !(1..=cores).contains(&request.threads) {
            return Err(invalid(format!(
                "threads must be 1 to {cores} (this machine's cores), got {}",
                request.threads
            )));
        }
        if !(1..=500).contains(&request.max_evaluations) {
            return Err(invalid(format!(
                "max_evaluations must be 1 to 500, got {}",
                request.max_evaluations
            )));
        }
        let robot = self.robot.clone();
        let job = self.jobs.start(JobKind::Tune, false, move |job| {
            let mut evaluator = crate::tuning::Evaluator::new(robot, trajectory, request.threads);
            evaluator.cancel = Some(job.cancel_flag());
            let options = crate::tuning::TuneOptions {
                nct: request.controller == TuneLaw::Nct,
                optimize: !request.procedure_only,
                max_evaluations: request.max_evaluations,
            };
            let steps = if options.nct { 7 } else { 3 } + usize::from(options.optimize);
            job.step(1, steps, "step 1");
            let mut done = 0;
            let result =
                crate::tuning::tune_with_progress(&evaluator, &plant, &options, &mut |s| {
                    done += 1;
                    job.step(
                        (done + 1).min(steps),
                        steps,
                        format!("step {} done: {}", s.step, s.detail),
                    );
                });
            if job.cancelled() {
                return Err(super::jobs::JobError::new("cancelled", "tuning cancelled"));
            }
            let outcome = TuneOutcome {
                gains: crate::requests::ControllerBody::from_gains(&result.tuned.gains),
                rms_error_m: result.tuned.rms_error_m,
                baseline_rms_error_m: result.baseline.rms_error_m,
                peak_torque_nm: result.tuned.peak_torque_nm,
                runs: result.runs,
                seconds: result.seconds,
                steps: result.steps,
            };
            serde_json::to_value(outcome)
                .map_err(|e| super::jobs::JobError::new("internal", e.to_string()))
        })?;
        Ok(job)
    }

    /// Replay run `id` through the loop, or re-simulate it with `request.what_if` (a new run
    /// in the runs directory), as a computing job; it moves nothing. Refused (422
    /// `not_replayable`) when the run has no MCAP file; a run recorded before the replay record
    /// (or one the recorder could not follow) fails the job with that code and the reason.
    pub fn start_replay(
        &self,
        id: String,
        request: ReplayRequest,
    ) -> Result<JobView, StartRefusal> {
        let invalid = |code: &'static str, message: String| StartRefusal::Invalid { code, message };
        let what_if = request
            .what_if
            .as_ref()
            .map(|w| w.to_what_if())
            .transpose()
            .map_err(|m| invalid("invalid_what_if", m))?;
        let mcap = self.runs.mcap_path(&id).ok_or_else(|| {
            invalid(
                "not_replayable",
                format!("run {id} has no run.mcap (recorded with [recorder] mcap = false)"),
            )
        })?;
        let manifest = self.runs.get(&id);
        if let Some(origin) = manifest.as_ref().and_then(|m| m.derived_from.clone()) {
            return Err(invalid(
                "not_replayable",
                crate::replay::engine::derived_text(&id, &origin),
            ));
        }
        let index = self.runs.clone();
        let job = self.jobs.start(JobKind::Replay, false, move |job| {
            let failed = |e: String| JobError::new("not_replayable", e);
            job.step(1, 2, "reading the run's record");
            let record =
                crate::replay::record::read(&mcap, &id).map_err(|e| failed(e.to_string()))?;
            job.step(2, 2, "replaying");
            let outcome = match what_if {
                None => {
                    let truncated = crate::replay::engine::cut_by_crash(manifest.as_ref());
                    let report = crate::replay::replay(&record, &id, None, truncated, |_| {})
                        .map_err(|e| failed(e.to_string()))?;
                    ReplayOutcome::Replay(report)
                }
                Some(change) => {
                    let (report, _) = crate::replay::what_if::what_if(
                        &record,
                        &id,
                        &change,
                        Some(crate::replay::what_if::WhatIfOutput { index, manifest }),
                        &mut |f| job.progress(f, "re-simulating"),
                    )
                    .map_err(failed)?;
                    ReplayOutcome::WhatIf(report)
                }
            };
            serde_json::to_value(outcome).map_err(|e| JobError::new("internal", e.to_string()))
        })?;
        Ok(job)
    }
}
