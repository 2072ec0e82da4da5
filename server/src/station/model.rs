//! The model the controllers cancel, versioned like the gains: version 1 is the robot
//! description the station started with; applying a done dynamics identification
//! (`POST /api/model {"job": …}`) makes the next version, and any version can be applied again
//! (`{"version": N}`, a revert). Each application builds a controller of the gains in effect
//! on the new model and switches to it bumplessly ([`RuntimeHandle::apply_model`], a new gains
//! version); the geometry, limits and margins stay the boot description's (the runtime refuses
//! anything else).
//!
//! Applying is refused while a job moves the robot (409 `robot_busy`): an identification
//! running on the model being replaced would report a nominal that is no longer in effect,
//! and a change of the cancelled inertia mid-excitation would mix two controllers in one fit.
//! A plain motion may run: the switch is bumpless, as a gains change is.
//!
//! [`RuntimeHandle::apply_model`]: trident_runtime::RuntimeHandle::apply_model

use std::collections::VecDeque;
use std::sync::Mutex;

use serde::Serialize;
use trident_control::{RobotDescription, RobotModel};

use super::Station;
use super::jobs::{JobKind, JobRefusal, JobState};
use crate::identification::dynamics::{DynamicsReport, ParameterSet, identified_description};
use crate::telemetry::unix_now_ms;

/// One version of the model.
#[derive(Debug, Clone)]
struct ModelVersion {
    version: u64,
    source: String,
    description: RobotDescription,
    description_toml: String,
}

/// One application of a version (the first, a later revert to it).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ModelApplication {
    /// The version applied.
    pub version: u64,
    /// Where its values came from (`the robot description at start`, `identification jN: …`).
    pub source: String,
    /// When it was applied [ms since the Unix epoch].
    pub applied_unix_ms: u64,
    /// Who applied it (`the server` for version 1 at start).
    pub by: String,
}

/// `GET /api/model`: the model the controllers cancel now and its history.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ModelView {
    /// The version in effect.
    pub version: u64,
    /// Where its values came from.
    pub source: String,
    /// Its parameters (no standard errors: what the controllers use).
    pub parameters: ParameterSet,
    /// The whole robot description of this version, as TOML.
    pub description_toml: String,
    /// Every application, newest first (a revert repeats the version it went back to).
    pub history: Vec<ModelApplication>,
}

/// `POST /api/model`'s answer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ModelApplied {
    /// Always true.
    pub ok: bool,
    /// The model version now in effect.
    pub version: u64,
    /// The gains version of the controller built on it.
    pub gains_version: u64,
}

/// What a dynamics identification job left to apply: its description, or why it has none.
type Identified = (String, Result<(RobotDescription, String), String>);

#[derive(Debug, Default)]
struct Book {
    versions: Vec<ModelVersion>,
    current: u64,
    history: VecDeque<ModelApplication>,
    /// By job id, the newest last.
    identified: VecDeque<Identified>,
}

/// The model versions of one station.
#[derive(Debug, Default)]
pub struct ModelBook {
    book: Mutex<Book>,
    /// Held across an application (build, send, record), so two never interleave.
    applying: Mutex<()>,
}

/// Applications kept in the history.
const KEPT_APPLICATIONS: usize = 64;
/// Identification results kept for applying.
const KEPT_IDENTIFIED: usize = 16;

/// Why a model was not applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelRefusal {
    /// The body names both a job and a version, or neither.
    #[error("give either \"job\" (a done dynamics identification) or \"version\" (to revert to)")]
    Body,
    /// No such job, or no such version.
    #[error("{0}")]
    NotFound(String),
    /// The job is no dynamics identification.
    #[error("job {0} is not a dynamics identification (kind {1})")]
    NotDynamics(String, &'static str),
    /// The job has not ended with a result.
    #[error("job {0} is {1}, not done: only a finished identification's values can be applied")]
    NotDone(String, &'static str),
    /// The identified values do not make a description this robot can use.
    #[error("{0}")]
    Invalid(String),
    /// A job moves the robot.
    #[error(transparent)]
    Busy(#[from] JobRefusal),
    /// The runtime refused the model or did not answer.
    #[error("{0}")]
    Runtime(#[from] trident_runtime::CommandError),
}

fn state_name(state: JobState) -> &'static str {
    match state {
        JobState::Queued => "queued",
        JobState::Running => "running",
        JobState::Done => "done",
        JobState::Failed => "failed",
        JobState::Cancelled => "cancelled",
    }
}

impl ModelBook {
    fn book(&self) -> std::sync::MutexGuard<'_, Book> {
        self.book.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A book whose version 1 is `robot`, applied at start.
    pub fn new(robot: &RobotDescription) -> Self {
        let book = Self::default();
        {
            let mut b = book.book();
            let source = "the robot description at start".to_string();
            b.versions.push(ModelVersion {
                version: 1,
                source: source.clone(),
                description: robot.clone(),
                description_toml: toml::to_string(robot)
                    .unwrap_or_else(|e| format!("# the description does not print: {e}\n")),
            });
            b.current = 1;
            b.history.push_front(ModelApplication {
                version: 1,
                source,
                applied_unix_ms: unix_now_ms(),
                by: "the server".into(),
            });
        }
        book
    }

    /// The description of the version in effect (what an identification fits against).
    pub fn current_description(&self) -> Option<RobotDescription> {
        let b = self.book();
        b.versions
            .iter()
            .find(|v| v.version == b.current)
            .map(|v| v.description.clone())
    }

    /// Keep what job `id` identified against `robot`, for applying it later.
    pub fn remember_identified(
        &self,
        id: String,
        robot: &RobotDescription,
        report: &DynamicsReport,
    ) {
        let text = identified_description(robot, report).and_then(|text| {
            RobotDescription::from_toml_str(&text)
                .map(|d| (d, text))
                .map_err(|e| e.to_string())
        });
        let mut b = self.book();
        b.identified.retain(|(job, _)| *job != id);
        b.identified.push_back((id, text));
        while b.identified.len() > KEPT_IDENTIFIED {
            b.identified.pop_front();
        }
    }

    /// The view of the version in effect.
    pub fn view(&self) -> ModelView {
        let b = self.book();
        let current = b.versions.iter().find(|v| v.version == b.current);
        ModelView {
            version: b.current,
            source: current.map(|v| v.source.clone()).unwrap_or_default(),
            parameters: current.map_or_else(
                || ParameterSet::of_description(&RobotDescription::default_robot()),
                |v| ParameterSet::of_description(&v.description),
            ),
            description_toml: current
                .map(|v| v.description_toml.clone())
                .unwrap_or_default(),
            history: b.history.iter().cloned().collect(),
        }
    }
}

/// What `POST /api/model` asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ModelChoice<'a> {
    /// The values a done dynamics identification job found.
    Job(&'a str),
    /// A version applied before.
    Version(u64),
}

impl Station {
    /// Apply `choice` for `who`: build its model, switch the controllers to it (bumpless; a
    /// new gains version, registered), record the version and log who did it, from which
    /// version to which. Blocks for the loop's answer: call it off the async workers.
    pub fn apply_model(
        &self,
        choice: ModelChoice<'_>,
        who: &str,
    ) -> Result<ModelApplied, ModelRefusal> {
        let book = &self.models;
        let _one_at_a_time = book.applying.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(kind) = self.jobs.moving() {
            return Err(JobRefusal::RobotBusy(kind.name()).into());
        }
        // What to apply: an existing version, or a new one from the job's values.
        let (existing, description, toml_text, source) = match choice {
            ModelChoice::Version(n) => {
                let b = book.book();
                let v = b.versions.iter().find(|v| v.version == n).ok_or_else(|| {
                    ModelRefusal::NotFound(format!(
                        "no model version {n}: GET /api/model lists them"
                    ))
                })?;
                (
                    Some(n),
                    v.description.clone(),
                    v.description_toml.clone(),
                    v.source.clone(),
                )
            }
            ModelChoice::Job(id) => {
                let job = self.jobs.get(id).ok_or_else(|| {
                    ModelRefusal::NotFound(format!("no job {id:?}: GET /api/jobs lists them"))
                })?;
                if job.kind != JobKind::IdentifyDynamics {
                    return Err(ModelRefusal::NotDynamics(id.into(), job.kind.name()));
                }
                if job.state != JobState::Done {
                    return Err(ModelRefusal::NotDone(id.into(), state_name(job.state)));
                }
                let b = book.book();
                let (_, found) = b.identified.iter().find(|(j, _)| j == id).ok_or_else(|| {
                    ModelRefusal::NotFound(format!(
                        "job {id}'s values are no longer kept; identify again"
                    ))
                })?;
                let (description, text) = found.clone().map_err(ModelRefusal::Invalid)?;
                let source = format!(
                    "identification {id}: {}",
                    job.result
                        .as_ref()
                        .and_then(|r| r["source"].as_str())
                        .unwrap_or("the robot (live)")
                );
                (None, description, text, source)
            }
        };
        let from = book.book().current;
        let gains_version = self.runtime.apply_model(RobotModel::new(&description))?;
        let gains = self.runtime.controller_config().gains;
        self.registry.remember_gains(gains_version, gains);
        let mut b = book.book();
        let version =
            existing.unwrap_or_else(|| b.versions.iter().map(|v| v.version).max().unwrap_or(0) + 1);
        if existing.is_none() {
            b.versions.push(ModelVersion {
                version,
                source: source.clone(),
                description,
                description_toml: toml_text,
            });
        }
        b.current = version;
        b.history.push_front(ModelApplication {
            version,
            source: source.clone(),
            applied_unix_ms: unix_now_ms(),
            by: who.to_string(),
        });
        b.history.truncate(KEPT_APPLICATIONS);
        drop(b);
        let (kind, verb) = if existing.is_some() {
            ("model-reverted", "reverted")
        } else {
            ("model-applied", "applied")
        };
        self.log_event(
            kind,
            Some(who),
            format!(
                "{who} {verb} model v{from} → v{version} ({source}); the gains in effect rebuilt on it as gains v{gains_version}"
            ),
            serde_json::json!({
                "from_version": from,
                "to_version": version,
                "source": source,
                "gains_version": gains_version,
            }),
        );
        Ok(ModelApplied {
            ok: true,
            version,
            gains_version,
        })
    }
}
