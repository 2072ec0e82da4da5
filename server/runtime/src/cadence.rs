//! [`Cadence`]: the loop's beat on any [`Clock`]: absolute deadlines, period error, compute
//! time, overruns and skipped deadlines.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use crate::clock::Clock;
use crate::control_loop::{ControlLoop, CycleTiming};
use crate::drive::CycleTime;
use crate::timing::LoopStats;

/// Keeps the beat: sleeps to each absolute deadline, measures period error and compute time,
/// counts overruns and skips deadlines that have already passed.
pub struct Cadence {
    pub(crate) period_ns: u64,
    deadline_ns: Option<u64>,
    previous_deadline_ns: Option<u64>,
    consecutive_overruns: u64,
    previous_compute_s: f64,
    previous_period_error_s: f64,
    stats: Arc<LoopStats>,
}

impl Cadence {
    /// A cadence for `period_s`, recording into `stats`.
    pub fn new(period_s: f64, stats: Arc<LoopStats>) -> Self {
        Self {
            period_ns: (period_s * 1e9).round() as u64,
            deadline_ns: None,
            previous_deadline_ns: None,
            consecutive_overruns: 0,
            previous_compute_s: 0.0,
            previous_period_error_s: 0.0,
            stats,
        }
    }

    /// Wait for the next deadline and run one cycle.
    pub fn run_cycle<C: Clock>(&mut self, clock: &mut C, control: &mut ControlLoop) {
        let deadline = *self
            .deadline_ns
            .get_or_insert_with(|| clock.now_ns() + self.period_ns);
        clock.sleep_until_ns(deadline);
        let start = clock.now_ns();
        let period_error_ns = start.saturating_sub(deadline);
        self.stats.period_error.record(period_error_ns);
        let dt_s = self
            .previous_deadline_ns
            .map_or(0.0, |p| (deadline - p) as f64 * 1e-9);
        self.previous_period_error_s = period_error_ns as f64 * 1e-9;
        control.cycle(
            &CycleTime {
                now_ns: start,
                dt_s,
            },
            &CycleTiming {
                period_error_s: self.previous_period_error_s,
                previous_compute_s: self.previous_compute_s,
                consecutive_overruns: self.consecutive_overruns,
            },
        );
        let end = clock.now_ns();
        let compute_ns = end.saturating_sub(start);
        self.stats.compute.record(compute_ns);
        self.stats.cycles.fetch_add(1, Ordering::Relaxed);
        self.previous_compute_s = compute_ns as f64 * 1e-9;
        let mut next = deadline + self.period_ns;
        if end > next {
            self.stats.overruns.fetch_add(1, Ordering::Relaxed);
            self.consecutive_overruns += 1;
            self.stats
                .max_consecutive_overruns
                .fetch_max(self.consecutive_overruns, Ordering::Relaxed);
            // Skip the deadlines already gone: catching up in a burst helps nobody.
            let missed = (end - next) / self.period_ns + 1;
            next += missed * self.period_ns;
            self.stats
                .missed_deadlines
                .fetch_add(missed, Ordering::Relaxed);
        } else {
            self.consecutive_overruns = 0;
        }
        self.previous_deadline_ns = Some(deadline);
        self.deadline_ns = Some(next);
    }
}
