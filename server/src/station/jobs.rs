//! Long work as one kind of thing: a job has an id, a kind, a state (`queued → running →
//! done | failed | cancelled`), a progress in 0–1 with a message, and a result or an error.
//! Identification, tuning and the work that comes after them run here, each on a thread of
//! its own, never on the loop's thread or the async workers.
//!
//! - A job that **moves the robot** runs alone (a second one is refused: two motions cannot
//!   share one robot), and any stop or e-stop cancels it ([`JobBook::cancel_moving`], called by
//!   the station's stop and e-stop).
//! - A job that only computes waits its turn behind the one computing job running
//!   ([`JobBook::MAX_WAITING`] may wait; more are refused), so a burst of tuning requests
//!   cannot take every core from the server.
//! - Cancelling is cooperative: the job's body polls [`JobContext::cancelled`] between its
//!   steps (and a moving job also watches the loop's mode); the book marks it cancelled when the
//!   body returns.
//!
//! The book keeps every job still queued or running and the newest [`JobBook::KEPT_FINISHED`]
//! finished ones.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};

use serde::Serialize;

use crate::telemetry::unix_now_ms;

/// What a job does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    /// Friction identification on the live robot (moves it).
    Identify,
    /// Dynamic identification (inertia and friction) on the live robot (moves it).
    #[serde(rename = "identify-dynamics")]
    IdentifyDynamics,
    /// The paper's gain tuning, then the robust refinement, on the simulated plant.
    Tune,
    /// The loop's frequency response on the live robot (moves it).
    Frf,
    /// A recorded run replayed through the loop, or re-simulated with changes (a what-if).
    Replay,
}

impl JobKind {
    /// Its name in the API and the thread's name.
    pub fn name(self) -> &'static str {
        match self {
            JobKind::Identify => "identify",
            JobKind::IdentifyDynamics => "identify-dynamics",
            JobKind::Tune => "tune",
            JobKind::Frf => "frf",
            JobKind::Replay => "replay",
        }
    }
}

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    /// Accepted, waiting for its turn.
    Queued,
    /// Working.
    Running,
    /// Finished with a result.
    Done,
    /// Ended with an error.
    Failed,
    /// Ended early: cancelled by a request, a stop or an e-stop.
    Cancelled,
}

impl JobState {
    /// Whether it has ended.
    pub fn is_finished(self) -> bool {
        matches!(
            self,
            JobState::Done | JobState::Failed | JobState::Cancelled
        )
    }
}

/// Why a job failed or was cancelled.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JobError {
    /// A stable code (`cancelled`, `invalid`, `motion`, `fit`, …).
    pub code: String,
    /// What happened, in words.
    pub message: String,
}

impl JobError {
    /// An error with `code` and `message`.
    pub fn new(code: &str, message: impl Into<String>) -> Self {
        Self {
            code: code.to_string(),
            message: message.into(),
        }
    }
}

/// A job as the API shows it (`GET /api/jobs/{id}`).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JobView {
    /// Its id, `j1`, `j2`, … in the order started.
    pub id: String,
    /// What it does.
    pub kind: JobKind,
    /// Where it is.
    pub state: JobState,
    /// How far it is, 0 to 1.
    pub progress: f64,
    /// What it is doing now, or how it ended, in words.
    pub message: String,
    /// The step it is on, for work done in steps (an identification's segments, the tuning's
    /// steps).
    pub step: Option<JobStep>,
    /// Whether it moves the robot (any stop or e-stop cancels it).
    pub moves_robot: bool,
    /// When it was accepted [ms since the Unix epoch].
    pub started_unix_ms: u64,
    /// When it ended [ms since the Unix epoch].
    pub finished_unix_ms: Option<u64>,
    /// Its result, once done.
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// Why it failed or was cancelled.
    pub error: Option<JobError>,
}

/// Step `current` (from 1) of `total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct JobStep {
    /// The step it is on, from 1.
    pub current: usize,
    /// Every step.
    pub total: usize,
}

/// `GET /api/jobs`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct JobsResponse {
    /// Newest first.
    pub jobs: Vec<JobView>,
}

/// Why a job was not accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JobRefusal {
    /// A job that moves the robot is running or queued: one at a time.
    #[error("a {0} job is already moving the robot; cancel it or wait for it to end")]
    RobotBusy(&'static str),
    /// Too many computing jobs wait already.
    #[error("{0} jobs are waiting already; try again when one has finished")]
    QueueFull(usize),
    /// The job's thread could not start.
    #[error("the job's thread could not start: {0}")]
    Spawn(String),
}

struct Entry {
    view: Mutex<JobView>,
    cancel: Arc<AtomicBool>,
}

impl Entry {
    fn view(&self) -> JobView {
        self.view
            .lock()
            .map(|v| v.clone())
            .unwrap_or_else(|p| p.into_inner().clone())
    }

    fn update(&self, f: impl FnOnce(&mut JobView)) {
        match self.view.lock() {
            Ok(mut v) => f(&mut v),
            Err(p) => f(&mut p.into_inner()),
        }
    }
}

/// Who is told when a job ends (the station's event log): called on the job's own thread with
/// its final view.
pub type JobObserver = Arc<dyn Fn(&JobView) + Send + Sync>;

/// What a job's body is given: its progress to report and its cancel flag to poll.
pub struct JobContext {
    entry: Arc<Entry>,
    observer: Option<JobObserver>,
}

impl JobContext {
    /// Report `fraction` (clamped to 0–1) done, with what it is doing in words.
    pub fn progress(&self, fraction: f64, message: impl Into<String>) {
        let fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let message = message.into();
        self.entry.update(|v| {
            v.progress = fraction;
            v.message = message;
        });
    }

    /// Report step `current` (from 1) of `total` begun: the progress is the steps before it.
    pub fn step(&self, current: usize, total: usize, message: impl Into<String>) {
        let total = total.max(1);
        let current = current.clamp(1, total);
        self.progress((current - 1) as f64 / total as f64, message);
        self.entry
            .update(|v| v.step = Some(JobStep { current, total }));
    }

    /// The job's id (`j1`, …).
    pub fn id(&self) -> String {
        self.entry.view().id
    }

    /// Whether it was asked to stop; the body returns soon after it reads `true`.
    pub fn cancelled(&self) -> bool {
        self.entry.cancel.load(Ordering::Acquire)
    }

    /// The cancel flag itself, for work that polls it deep inside (a tuning's simulations).
    pub fn cancel_flag(&self) -> Arc<AtomicBool> {
        self.entry.cancel.clone()
    }
}

/// How a job's body ended.
pub type JobOutcome = Result<serde_json::Value, JobError>;

#[derive(Default)]
struct Book {
    jobs: VecDeque<Arc<Entry>>,
}

/// Computing jobs: one runs, the others wait in the order accepted.
#[derive(Default)]
struct Turns {
    running: bool,
    waiting: VecDeque<u64>,
}

/// Every job of this station.
#[derive(Default)]
pub struct JobBook {
    book: Mutex<Book>,
    next_id: AtomicU64,
    turns: Arc<(Mutex<Turns>, Condvar)>,
    observer: Option<JobObserver>,
}

impl std::fmt::Debug for JobBook {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobBook")
            .field("jobs", &self.list().len())
            .finish()
    }
}

impl JobBook {
    /// Finished jobs kept for `GET /api/jobs`.
    pub const KEPT_FINISHED: usize = 32;
    /// Computing jobs that may wait behind the running one.
    pub const MAX_WAITING: usize = 4;

    /// An empty book that tells `observer` of every job that ends.
    pub fn observed(observer: JobObserver) -> Self {
        Self {
            observer: Some(observer),
            ..Self::default()
        }
    }

    /// Start `body` as a job of `kind` on a thread of its own. A job that moves the robot is
    /// refused while another one moves it; a computing job waits for its turn.
    pub fn start(
        &self,
        kind: JobKind,
        moves_robot: bool,
        body: impl FnOnce(&JobContext) -> JobOutcome + Send + 'static,
    ) -> Result<JobView, JobRefusal> {
        let mut book = self.book.lock().unwrap_or_else(|p| p.into_inner());
        if moves_robot && let Some(busy) = moving_job(&book) {
            return Err(JobRefusal::RobotBusy(busy.kind.name()));
        }
        let number = self.next_id.fetch_add(1, Ordering::Relaxed) + 1;
        if !moves_robot {
            let (turns, _) = &*self.turns;
            let mut turns = turns.lock().unwrap_or_else(|p| p.into_inner());
            if turns.waiting.len() >= Self::MAX_WAITING {
                return Err(JobRefusal::QueueFull(turns.waiting.len()));
            }
            turns.waiting.push_back(number);
        }
        let entry = Arc::new(Entry {
            view: Mutex::new(JobView {
                id: format!("j{number}"),
                kind,
                state: JobState::Queued,
                progress: 0.0,
                message: "queued".into(),
                step: None,
                moves_robot,
                started_unix_ms: unix_now_ms(),
                finished_unix_ms: None,
                result: None,
                error: None,
            }),
            cancel: Arc::new(AtomicBool::new(false)),
        });
        let context = JobContext {
            entry: entry.clone(),
            observer: self.observer.clone(),
        };
        let turns = (!moves_robot).then(|| self.turns.clone());
        let spawned = std::thread::Builder::new()
            .name(format!("trident-job-{}", kind.name()))
            .spawn(move || run(context, number, turns, body));
        if let Err(e) = spawned {
            self.leave_queue(number);
            return Err(JobRefusal::Spawn(e.to_string()));
        }
        let view = entry.view();
        book.jobs.push_back(entry);
        Self::prune(&mut book);
        Ok(view)
    }

    fn leave_queue(&self, number: u64) {
        let (turns, wake) = &*self.turns;
        let mut turns = turns.lock().unwrap_or_else(|p| p.into_inner());
        turns.waiting.retain(|n| *n != number);
        wake.notify_all();
    }

    /// Keep every unfinished job and the newest finished ones.
    fn prune(book: &mut Book) {
        let finished = book
            .jobs
            .iter()
            .filter(|e| e.view().state.is_finished())
            .count();
        let mut excess = finished.saturating_sub(Self::KEPT_FINISHED);
        book.jobs.retain(|e| {
            if excess > 0 && e.view().state.is_finished() {
                excess -= 1;
                false
            } else {
                true
            }
        });
    }

    /// The kind of the job moving the robot now (running or queued), if one is.
    pub fn moving(&self) -> Option<JobKind> {
        let book = self.book.lock().unwrap_or_else(|p| p.into_inner());
        moving_job(&book).map(|e| e.kind)
    }

    /// Every job kept, newest first.
    pub fn list(&self) -> Vec<JobView> {
        let book = self.book.lock().unwrap_or_else(|p| p.into_inner());
        book.jobs.iter().rev().map(|e| e.view()).collect()
    }

    /// The job `id`.
    pub fn get(&self, id: &str) -> Option<JobView> {
        self.entry(id).map(|e| e.view())
    }

    /// The newest job of `kind`.
    pub fn latest(&self, kind: JobKind) -> Option<JobView> {
        self.list().into_iter().find(|v| v.kind == kind)
    }

    fn entry(&self, id: &str) -> Option<Arc<Entry>> {
        let book = self.book.lock().unwrap_or_else(|p| p.into_inner());
        book.jobs.iter().find(|e| e.view().id == id).cloned()
    }

    /// Ask the job `id` to stop; its view as it is now (still running until the body returns;
    /// a job already finished is left as it ended).
    pub fn cancel(&self, id: &str) -> Option<JobView> {
        let entry = self.entry(id)?;
        entry.cancel.store(true, Ordering::Release);
        Some(entry.view())
    }

    /// Ask every job that moves the robot to stop (a stop or an e-stop was commanded): how many
    /// were still going.
    pub fn cancel_moving(&self) -> usize {
        let book = self.book.lock().unwrap_or_else(|p| p.into_inner());
        let mut going = 0;
        for e in &book.jobs {
            let v = e.view();
            if v.moves_robot && !v.state.is_finished() {
                e.cancel.store(true, Ordering::Release);
                going += 1;
            }
        }
        going
    }
}

/// The job that moves the robot, queued or running, if there is one.
fn moving_job(book: &Book) -> Option<JobView> {
    book.jobs
        .iter()
        .map(|e| e.view())
        .find(|v| v.moves_robot && !v.state.is_finished())
}

/// The job's thread: wait for its turn (computing jobs), run the body, record the outcome.
fn run(
    context: JobContext,
    number: u64,
    turns: Option<Arc<(Mutex<Turns>, Condvar)>>,
    body: impl FnOnce(&JobContext) -> JobOutcome,
) {
    if let Some(turns) = &turns {
        // A computing job (and its worker threads) yields the CPU to the loop and the server.
        trident_runtime::realtime::lower_to_idle();
        let (lock, wake) = &**turns;
        let mut t = lock.lock().unwrap_or_else(|p| p.into_inner());
        while (t.running || t.waiting.front() != Some(&number)) && !context.cancelled() {
            t = wake
                .wait_timeout(t, std::time::Duration::from_millis(100))
                .map(|(t, _)| t)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        t.waiting.retain(|n| *n != number);
        if context.cancelled() {
            drop(t);
            wake.notify_all();
            finish(&context, Err(cancelled_error()));
            return;
        }
        t.running = true;
    }
    context.entry.update(|v| {
        v.state = JobState::Running;
        v.message = "running".into();
    });
    // A panic in the body is the job's failure, never the server's.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(&context)))
        .unwrap_or_else(|_| Err(JobError::new("internal", "the job failed unexpectedly")));
    if let Some(turns) = &turns {
        let (lock, wake) = &**turns;
        lock.lock().unwrap_or_else(|p| p.into_inner()).running = false;
        wake.notify_all();
    }
    finish(&context, outcome);
}

fn cancelled_error() -> JobError {
    JobError::new("cancelled", "cancelled before it ended")
}

fn finish(context: &JobContext, outcome: JobOutcome) {
    let cancelled = context.cancelled();
    context.entry.update(|v| {
        v.finished_unix_ms = Some(unix_now_ms());
        match outcome {
            Ok(result) if !cancelled => {
                v.state = JobState::Done;
                v.progress = 1.0;
                v.message = "done".into();
                v.result = Some(result);
            }
            Ok(_) => {
                v.state = JobState::Cancelled;
                v.message = "cancelled".into();
                v.error = Some(cancelled_error());
            }
            Err(e) => {
                v.state = if cancelled || e.code == "cancelled" {
                    JobState::Cancelled
                } else {
                    JobState::Failed
                };
                v.message = e.message.clone();
                v.error = Some(e);
            }
        }
    });
    if let Some(observer) = &context.observer {
        observer(&context.entry.view());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    fn wait_for(book: &JobBook, id: &str, state: JobState) -> JobView {
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            let v = book.get(id).expect("job kept");
            if v.state == state || Instant::now() > until {
                return v;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn a_job_reports_progress_then_its_result() {
        let book = JobBook::default();
        let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
        let job = book
            .start(JobKind::Tune, false, move |ctx| {
                ctx.progress(0.5, "half way");
                let _ = go_rx.recv();
                Ok(serde_json::json!({"answer": 42}))
            })
            .unwrap();
        assert_eq!(job.id, "j1");
        let until = Instant::now() + Duration::from_secs(10);
        while book.get("j1").unwrap().progress < 0.5 && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(2));
        }
        let mid = book.get("j1").unwrap();
        assert_eq!(
            (mid.state, mid.progress, mid.message.as_str()),
            (JobState::Running, 0.5, "half way")
        );
        go_tx.send(()).unwrap();
        let done = wait_for(&book, "j1", JobState::Done);
        assert_eq!(done.state, JobState::Done);
        assert_eq!(done.progress, 1.0);
        assert_eq!(done.result, Some(serde_json::json!({"answer": 42})));
        assert!(done.finished_unix_ms.is_some() && done.error.is_none());
    }

    #[test]
    fn cancel_ends_a_job_as_cancelled_and_a_failure_is_failed() {
        let book = JobBook::default();
        let job = book
            .start(JobKind::Identify, true, |ctx| {
                while !ctx.cancelled() {
                    std::thread::sleep(Duration::from_millis(1));
                }
                Ok(serde_json::Value::Null)
            })
            .unwrap();
        assert!(book.moving().is_some());
        assert!(book.cancel(&job.id).is_some());
        let v = wait_for(&book, &job.id, JobState::Cancelled);
        assert_eq!(v.state, JobState::Cancelled);
        assert_eq!(v.error.unwrap().code, "cancelled");
        let failing = book
            .start(JobKind::Tune, false, |_| {
                Err(JobError::new("fit", "no fit"))
            })
            .unwrap();
        let v = wait_for(&book, &failing.id, JobState::Failed);
        assert_eq!((v.state, v.message.as_str()), (JobState::Failed, "no fit"));
        assert!(book.cancel("j99").is_none());
    }

    #[test]
    fn one_moving_job_at_a_time_and_stop_cancels_it() {
        let book = JobBook::default();
        let first = book
            .start(JobKind::Identify, true, |ctx| {
                while !ctx.cancelled() {
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(JobError::new("cancelled", "stopped"))
            })
            .unwrap();
        assert_eq!(
            book.start(JobKind::Identify, true, |_| Ok(serde_json::Value::Null)),
            Err(JobRefusal::RobotBusy("identify"))
        );
        // A computing job is not a motion: it may run beside it.
        let computing = book
            .start(JobKind::Tune, false, |_| Ok(serde_json::Value::Null))
            .unwrap();
        assert_eq!(book.cancel_moving(), 1);
        assert_eq!(
            wait_for(&book, &first.id, JobState::Cancelled).state,
            JobState::Cancelled
        );
        assert_eq!(
            wait_for(&book, &computing.id, JobState::Done).state,
            JobState::Done
        );
        assert_eq!(book.cancel_moving(), 0);
        assert!(book.moving().is_none());
    }

    #[test]
    fn computing_jobs_take_turns_and_the_queue_is_bounded() {
        let book = JobBook::default();
        let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
        let go_rx = Arc::new(Mutex::new(go_rx));
        // A computing job that runs until it is let go (one `go_tx` message each).
        let start_held = || {
            let rx = go_rx.clone();
            book.start(JobKind::Tune, false, move |_| {
                let _ = rx.lock().unwrap().recv();
                Ok(serde_json::Value::Null)
            })
            .unwrap()
            .id
        };
        let mut ids: Vec<String> = (0..JobBook::MAX_WAITING).map(|_| start_held()).collect();
        // The first runs and has left the queue: one more fits, then the queue is full.
        wait_for(&book, &ids[0], JobState::Running);
        std::thread::sleep(Duration::from_millis(20));
        assert!(
            ids[1..]
                .iter()
                .all(|id| book.get(id).unwrap().state == JobState::Queued)
        );
        ids.push(start_held());
        assert_eq!(
            book.start(JobKind::Tune, false, |_| Ok(serde_json::Value::Null)),
            Err(JobRefusal::QueueFull(JobBook::MAX_WAITING))
        );
        // A queued job cancelled never runs.
        book.cancel(&ids[2]);
        for _ in 0..JobBook::MAX_WAITING + 1 {
            let _ = go_tx.send(());
        }
        assert_eq!(
            wait_for(&book, &ids[2], JobState::Cancelled).state,
            JobState::Cancelled
        );
        for (k, id) in ids.iter().enumerate().filter(|(k, _)| *k != 2) {
            assert_eq!(
                wait_for(&book, id, JobState::Done).state,
                JobState::Done,
                "job {k}"
            );
        }
        assert_eq!(book.list()[0].id, ids[ids.len() - 1]);
    }

    #[test]
    fn a_panicking_body_fails_the_job_not_the_server() {
        let book = JobBook::default();
        let job = book
            .start(JobKind::Tune, false, |_| -> JobOutcome { panic!("boom") })
            .unwrap();
        let v = wait_for(&book, &job.id, JobState::Failed);
        assert_eq!(v.error.unwrap().code, "internal");
        // The turn was given back: the next one runs.
        let next = book
            .start(JobKind::Tune, false, |_| Ok(serde_json::Value::Null))
            .unwrap();
        assert_eq!(
            wait_for(&book, &next.id, JobState::Done).state,
            JobState::Done
        );
    }
}
