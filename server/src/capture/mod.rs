//! The triggered scope and the flight recorder: every cycle of the loop, off the loop's
//! thread, in windows around whatever happened.
//!
//! A thread of its own (`trident-scope`) reads every sample from the ring (not the decimated
//! stream), keeps the last `scope.flight_recorder_s` seconds of cycles in memory (the
//! history: allocated once), and checks each armed capture's trigger on every cycle: a
//! signal crossing a level (previous < level ≤ current on a rising edge) or an occasion (a
//! fault latching, an e-stop, a change of mode, the operator's manual trigger). The window
//! is the history's last `pre_trigger_percent` of it, the trigger cycle, and the cycles that
//! follow until it is complete; the trigger cycle is its row round(pre/100 · duration/period).
//! On every fault and e-stop the flight recorder takes the whole history, the fault's cycle
//! and `scope.flight_post_s` after it, whether a run is being recorded or not. Completed
//! windows go to a second thread (`trident-capture-write`) that stores them under
//! `<runs_dir>/captures/`, so they survive a restart; nothing here ever blocks the loop.
//!
//! # Layout
//! - [`signal`]: the columns a capture may hold and trigger on (the run CSV's).
//! - [`trigger`]: level crossings and occasions, on two consecutive cycles.
//! - [`spec`]: `POST /api/captures`'s body and its checks.
//! - [`scope`]: the captures' state and the history, cycle by cycle (pure).
//! - [`store`]: the files on disk, and the CSV and MCAP of a window.
//!
//! # Example
//! ```
//! use trident::capture::scope::{Scope, ScopeSettings};
//! use trident::capture::spec::CaptureRequest;
//! use trident::run_row::RunRow;
//!
//! let settings = ScopeSettings {
//!     period_s: 0.002,
//!     history_rows: 500,
//!     flight_post_rows: 50,
//!     flight_recorder: true,
//!     max_captures: 16,
//!     windows_in_memory: 4,
//! };
//! let mut scope = Scope::new(settings, Vec::new());
//! let request: CaptureRequest = serde_json::from_str(
//!     r#"{"signals": ["xd"], "trigger": {"signal": "xd", "level": 1.0}, "duration_s": 0.1}"#,
//! )
//! .unwrap();
//! scope.arm(request.check(0.002, 500).unwrap(), 0).unwrap();
//! let mut done = Vec::new();
//! for seq in 0..200 {
//!     let mut row = RunRow::from_sample(&trident_runtime::Sample::default());
//!     row.seq = seq;
//!     row.xd = if seq >= 100 { 1.0 } else { 0.0 };
//!     scope.process(&row, 0, &mut done);
//! }
//! let window = &done[0].window;
//! assert_eq!(window.rows[window.trigger_row].seq, 100);
//! assert_eq!(window.trigger_row, 10); // 20 % of 50 cycles
//! ```

pub mod scope;
pub mod signal;
pub mod spec;
pub mod store;
pub mod trigger;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use trident_runtime::{ReadOutcome, RingReader, Sample};

use crate::config::ScopeConfig;
use crate::run_row::RunRow;
use crate::worker::StoppableThread;
use scope::{CaptureView, Completed, Scope, ScopeError, ScopeSettings, Window};
use spec::CaptureRequest;
use store::{CaptureContext, CaptureStore};

/// What a capture request could not do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureError {
    /// The request is not valid (the message names the field).
    #[error("{0}")]
    Invalid(String),
    /// The scope refused it.
    #[error("{0}")]
    Scope(#[from] ScopeError),
    /// A stored window could not be read.
    #[error("{0}")]
    Storage(String),
}

/// The scope thread's counters (for `/metrics` and the benchmark).
#[derive(Debug, Default)]
pub struct CaptureStats {
    /// Cycles processed.
    pub cycles: AtomicU64,
    /// The scope thread's CPU time [ns].
    pub cpu_ns: AtomicU64,
    /// Windows completed.
    pub windows: AtomicU64,
    /// Windows stored on disk.
    pub stored: AtomicU64,
    /// Windows that could not be stored.
    pub store_errors: AtomicU64,
}

/// The captures: shared by the scope thread, the writer and the API. The lock is taken once
/// per batch of cycles by the scope thread and briefly by each request; the loop never
/// touches it.
#[derive(Debug)]
pub struct CaptureBook {
    scope: Mutex<Scope>,
    store: Option<CaptureStore>,
    context: CaptureContext,
    /// Counters.
    pub stats: CaptureStats,
}

impl CaptureBook {
    /// A book for a loop of `period_s` with `config`'s history; `store`: where windows are
    /// kept (none: in memory only), and what was kept there before is listed again.
    pub fn new(
        config: &ScopeConfig,
        period_s: f64,
        store: Option<CaptureStore>,
        context: CaptureContext,
    ) -> Self {
        let settings = ScopeSettings {
            period_s,
            history_rows: (config.flight_recorder_s / period_s).round() as usize,
            flight_post_rows: ((config.flight_post_s / period_s).round() as usize).max(1),
            flight_recorder: config.flight_recorder_s > 0.0,
            max_captures: config.max_captures,
            windows_in_memory: 8,
        };
        let stored = store.as_ref().map(CaptureStore::load).unwrap_or_default();
        Self {
            scope: Mutex::new(Scope::new(settings, stored)),
            store,
            context,
            stats: CaptureStats::default(),
        }
    }

    fn scope(&self) -> MutexGuard<'_, Scope> {
        self.scope.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The history's length [cycles] and the loop's period [s].
    pub fn history(&self) -> (usize, f64) {
        let s = *self.scope().settings();
        (s.history_rows, s.period_s)
    }

    /// The bytes the history holds at most (the flight recorder's memory bound).
    pub fn history_bytes(&self) -> usize {
        self.history().0 * std::mem::size_of::<RunRow>()
    }

    /// Arm a capture.
    pub fn arm(&self, request: &CaptureRequest) -> Result<CaptureView, CaptureError> {
        let (rows, period_s) = self.history();
        let spec = request
            .check(period_s, rows)
            .map_err(CaptureError::Invalid)?;
        Ok(self.scope().arm(spec, crate::telemetry::unix_now_ms())?)
    }

    /// Every capture, newest first.
    pub fn list(&self) -> Vec<CaptureView> {
        self.scope().list()
    }

    /// One capture.
    pub fn view(&self, id: &str) -> Result<CaptureView, CaptureError> {
        self.scope()
            .get(id)
            .map(|(v, _)| v)
            .ok_or_else(|| ScopeError::NotFound(id.into()).into())
    }

    /// One capture and the window it holds (from memory, else from disk; none yet: `None`).
    pub fn window(&self, id: &str) -> Result<(CaptureView, Option<Arc<Window>>), CaptureError> {
        let (view, window) = self
            .scope()
            .get(id)
            .ok_or_else(|| ScopeError::NotFound(id.into()))?;
        if window.is_some() || view.rows.is_none() {
            return Ok((view, window));
        }
        let store = self
            .store
            .as_ref()
            .ok_or_else(|| CaptureError::Storage(format!("capture {id}'s window is gone")))?;
        let window = store
            .read_window(id, view.trigger_row.unwrap_or(0))
            .map_err(CaptureError::Storage)?;
        Ok((view, Some(Arc::new(window))))
    }

    /// The MCAP file of a capture's window.
    pub fn mcap(&self, id: &str) -> Result<Option<Vec<u8>>, CaptureError> {
        let (view, in_memory) = self
            .scope()
            .get(id)
            .ok_or_else(|| ScopeError::NotFound(id.into()))?;
        match (in_memory, &self.store) {
            (Some(w), _) => store::capture_mcap(&view, &w, &self.context)
                .map(Some)
                .map_err(|e| CaptureError::Storage(e.to_string())),
            (None, _) if view.rows.is_none() => Ok(None),
            (None, Some(store)) => store.read_mcap(id).map(Some).map_err(CaptureError::Storage),
            (None, None) => Err(CaptureError::Storage(format!(
                "capture {id}'s window is gone"
            ))),
        }
    }

    /// Trigger an armed capture at the next cycle.
    pub fn force(&self, id: &str) -> Result<CaptureView, CaptureError> {
        Ok(self.scope().force(id)?)
    }

    /// Arm a done or cancelled capture again.
    pub fn rearm(&self, id: &str) -> Result<CaptureView, CaptureError> {
        Ok(self.scope().rearm(id)?)
    }

    /// Delete a capture, its files too.
    pub fn remove(&self, id: &str) -> Result<CaptureView, CaptureError> {
        let view = self.scope().remove(id)?;
        if let Some(store) = &self.store {
            store.delete(id);
        }
        Ok(view)
    }

    /// The flight recorder's capture of the fault or e-stop latched at control time `t_s`.
    pub fn flight_capture_at(&self, t_s: f64) -> Option<String> {
        self.scope().flight_capture_at(t_s)
    }

    /// Process cycles (the scope thread's work; public for the benchmark): windows that
    /// completed are appended to `completed`.
    pub fn process(&self, rows: &[RunRow], completed: &mut Vec<Completed>) {
        let now = crate::telemetry::unix_now_ms();
        let mut scope = self.scope();
        for row in rows {
            scope.process(row, now, completed);
        }
    }

    fn store(&self, done: &Completed) {
        let Some(store) = &self.store else {
            return;
        };
        match store.write(&done.view, &done.window, &self.context) {
            Ok(()) => {
                self.stats.stored.fetch_add(1, Ordering::Relaxed);
                let forgotten = {
                    let mut scope = self.scope();
                    scope.mark_stored(&done.view.id, done.view.windows);
                    let ids = store.ids();
                    scope.forgotten(ids.iter().map(String::as_str))
                };
                for id in forgotten {
                    store.delete(&id);
                }
            }
            Err(e) => {
                self.stats.store_errors.fetch_add(1, Ordering::Relaxed);
                tracing::error!(target: "trident::capture", "capture {} not stored: {e}", done.view.id);
            }
        }
    }
}

/// The scope's two threads (see the module docs).
#[derive(Debug)]
pub struct CaptureService {
    scope: Option<StoppableThread>,
    writer: Option<std::thread::JoinHandle<()>>,
}

/// How often the scope thread reads the ring: 10 cycles at 2 ms (the ring holds 32 s of them);
/// waking more often costs more than the cycles themselves.
const POLL: Duration = Duration::from_millis(20);

/// Cycles without a new sample after which a flight window is closed with what it has (the
/// loop died or stopped).
const SILENCE: Duration = Duration::from_millis(500);

impl CaptureService {
    /// Start the threads on `reader` (made before the loop starts, so the history has every
    /// cycle).
    pub fn spawn(book: Arc<CaptureBook>, mut reader: RingReader<Sample>) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel::<Completed>();
        let writer_book = book.clone();
        let writer = std::thread::Builder::new()
            .name("trident-capture-write".into())
            .spawn(move || {
                for done in rx {
                    writer_book.store(&done);
                }
            })?;
        let scope = StoppableThread::spawn("trident-scope", move |stop| {
            let cpu_start = crate::telemetry::thread_cpu_ns();
            let mut sample = Sample::default();
            let mut rows = Vec::with_capacity(4096);
            let mut completed = Vec::new();
            let mut last_new = Instant::now();
            loop {
                let stopping = stop.is_set();
                rows.clear();
                while rows.len() < rows.capacity()
                    && reader.next(&mut sample) == ReadOutcome::Record
                {
                    rows.push(RunRow::from_sample(&sample));
                }
                if !rows.is_empty() {
                    last_new = Instant::now();
                    book.process(&rows, &mut completed);
                    book.stats
                        .cycles
                        .fetch_add(rows.len() as u64, Ordering::Relaxed);
                } else if last_new.elapsed() > SILENCE || stopping {
                    book.scope().close_flight(&mut completed);
                }
                book.stats.cpu_ns.store(
                    crate::telemetry::thread_cpu_ns().saturating_sub(cpu_start),
                    Ordering::Relaxed,
                );
                for done in completed.drain(..) {
                    book.stats.windows.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.send(done);
                }
                if stopping {
                    break;
                }
                if rows.len() < rows.capacity() {
                    std::thread::sleep(POLL);
                }
            }
            book.scope().cancel_all();
        })?;
        Ok(Self {
            scope: Some(scope),
            writer: Some(writer),
        })
    }

    /// Stop the scope (a flight window under way is stored with what it has) and wait for
    /// the writer to store what it was given.
    pub fn finish(mut self) {
        if let Some(mut scope) = self.scope.take() {
            scope.stop_and_join();
        }
        if let Some(writer) = self.writer.take() {
            let _ = writer.join();
        }
    }
}
