//! The station's jobs: what each checks before it is accepted, and its body.

use trident_runtime::Mode;

use super::Station;
use super::jobs::{JobKind, JobRefusal, JobView};
use crate::identification::{self, IdentifyRequest};

/// Why a job was not started.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartRefusal {
    /// The robot is not enabled and standing still (a job that moves it starts from there).
    #[error("enable the robot (and let it stand still) before identifying")]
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
        match crate::recorder::free_bytes(self.runs.dir()) {
            Some(free) if free < needed && !self.config.recorder.allow_unrecorded => {
                Err(StartRefusal::NoRoomToRecord(format!(
                    "the runs directory has {free} bytes free; recording a run needs {needed} (recorder.min_free_bytes): free some space, or set recorder.allow_unrecorded to run without a recording"
                )))
            }
            _ => Ok(()),
        }
    }

    /// Start the friction identification on the live robot: the robot enabled, room to record
    /// its segments, the excitation planned and checked (CPU work: call it off the async
    /// workers). Any stop or e-stop cancels it.
    pub fn start_identification(
        &self,
        request: IdentifyRequest,
    ) -> Result<(JobView, usize), StartRefusal> {
        if self.runtime.latest().map(|s| s.mode) != Some(Mode::Enabled) {
            return Err(StartRefusal::NotEnabled);
        }
        self.room_to_record()?;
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
}
