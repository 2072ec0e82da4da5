//! The recorder's health, shared with the API: counters for `/metrics` and the recording
//! alarm.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// The recorder's health, shared with the API: counters for `/metrics` and the alarm.
#[derive(Debug, Default)]
pub struct RecorderHealth {
    /// Writes that failed (rows, flushes, manifests, run folders).
    pub write_errors: AtomicU64,
    /// Runs that failed (or could not start) being recorded.
    pub runs_failed: AtomicU64,
    /// Samples of failed or unrecorded runs that were not written.
    pub samples_not_recorded: AtomicU64,
    /// Old runs deleted to keep `recorder.max_runs` and `recorder.max_total_bytes`.
    pub runs_pruned: AtomicU64,
    /// Cycles written to MCAP files.
    pub mcap_cycles: AtomicU64,
    /// The recorder thread's CPU time writing them: events, cycles, closing (compressing)
    /// and syncing chunks (waiting for the disk is not CPU time) [ns].
    pub mcap_write_ns: AtomicU64,
    /// Cycles the recorder's replica of the loop replayed to another sample than the loop's
    /// (0 while every cycle replays bit for bit).
    pub replay_mismatches: AtomicU64,
    /// Cycles the replica replayed (and compared).
    pub replay_cycles: AtomicU64,
    /// The recorder thread's CPU time stepping the replica [ns].
    pub replay_ns: AtomicU64,
    alarm: Mutex<Option<String>>,
}

impl RecorderHealth {
    /// The recording alarm, while one is raised: what failed. Cleared when a run is recorded
    /// whole again.
    pub fn alarm(&self) -> Option<String> {
        self.alarm.lock().ok().and_then(|a| a.clone())
    }

    /// Raise the alarm: `message` says what failed.
    pub(super) fn raise(&self, message: String) {
        if let Ok(mut a) = self.alarm.lock() {
            *a = Some(message);
        }
    }

    /// Clear the alarm (a run was recorded whole).
    pub(super) fn clear(&self) {
        if let Ok(mut a) = self.alarm.lock() {
            *a = None;
        }
    }

    /// Add `n` to `counter`.
    pub(super) fn count(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}
