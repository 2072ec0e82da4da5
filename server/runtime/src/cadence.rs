//! [`Cadence`]: the loop's beat on any [`Clock`]: absolute deadlines, period error, compute
//! time, overruns and skipped deadlines, handed to each cycle as its [`CycleTiming`]. What it
//! beats is a [`Beat`] (the control loop), so the cadence sits below the loop.

use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::Ordering;

use crate::clock::Clock;
use crate::drive::CycleTime;
use crate::timing::LoopStats;

/// What the scheduler measured about the cycle that is starting.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CycleTiming {
    /// This cycle's start minus its deadline [s].
    pub period_error_s: f64,
    /// The previous cycle's compute time [s].
    pub previous_compute_s: f64,
    /// Overruns in a row up to the previous cycle.
    pub consecutive_overruns: u64,
}

/// What the cadence runs on each beat ([`ControlLoop`](crate::ControlLoop) is the one).
pub trait Beat {
    /// Where the drive wants a deadline: the first deadline lands on this instant's grid of
    /// periods (`None`: a period from now).
    fn deadline_anchor(&self) -> Option<std::time::Instant>;
    /// One cycle at `time`, with what the scheduler measured.
    fn cycle(&mut self, time: &CycleTime, timing: &CycleTiming);
    /// The work between cycles, after the cycle's compute time was taken.
    fn between_cycles(&mut self);
    /// How far to move the next deadline (the drive's clock steering the grid) [ns]; the
    /// cadence takes at most [`MAX_SHIFT_FRACTION`] of a period per cycle.
    fn deadline_shift_ns(&mut self) -> i64 {
        0
    }
}

/// The largest deadline shift the cadence takes in one cycle, as a fraction of the period
/// (0.5 %: 5000 ppm, far beyond any crystal's difference).
pub const MAX_SHIFT_FRACTION: f64 = 0.005;

/// Keeps the beat: sleeps to each absolute deadline, measures period error and compute time,
/// counts overruns and skips deadlines that have already passed.
pub struct Cadence {
    pub(crate) period_ns: u64,
    deadline_ns: Option<u64>,
    previous_deadline_ns: Option<u64>,
    consecutive_overruns: u64,
    previous_compute_s: f64,
    previous_period_error_s: f64,
    spin_margin_ns: Option<u64>,
    stats: Arc<LoopStats>,
}

/// The first deadline: a period from `now_ns`, or the first one on the drive's `anchor_ns`
/// grid (whole periods from it) at least that far (all on the loop clock) [ns].
fn first_deadline_ns(now_ns: u64, period_ns: u64, anchor_ns: Option<i128>) -> u64 {
    let earliest = (now_ns + period_ns) as i128;
    let Some(anchor) = anchor_ns else {
        return earliest as u64;
    };
    let period = period_ns.max(1) as i128;
    let periods = (earliest - anchor + period - 1).div_euclid(period);
    (anchor + periods * period) as u64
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
            spin_margin_ns: None,
            stats,
        }
    }

    /// Sleep until `margin_ns` before each deadline, then spin to it (`None`: sleep all the
    /// way). Only for a clock that moves while the loop spins — the real one.
    pub fn with_spin_margin_ns(mut self, margin_ns: Option<u64>) -> Self {
        self.spin_margin_ns = margin_ns.filter(|&m| m > 0);
        self
    }

    /// Wait for `deadline_ns`: a sleep, or a sleep to the spin margin and a spin.
    fn wait_until<C: Clock>(&self, clock: &mut C, deadline_ns: u64) {
        match self.spin_margin_ns {
            Some(margin) if deadline_ns > margin => {
                clock.sleep_until_ns(deadline_ns - margin);
                while clock.now_ns() < deadline_ns {
                    std::hint::spin_loop();
                }
            }
            _ => clock.sleep_until_ns(deadline_ns),
        }
    }

    /// Wait for the next deadline and run one cycle.
    pub fn run_cycle<C: Clock>(&mut self, clock: &mut C, control: &mut impl Beat) {
        let deadline = match self.deadline_ns {
            Some(d) => d,
            None => {
                let now = clock.now_ns();
                let anchor_ns = control.deadline_anchor().map(|anchor| {
                    let here = std::time::Instant::now();
                    if anchor <= here {
                        now as i128 - here.duration_since(anchor).as_nanos() as i128
                    } else {
                        now as i128 + anchor.duration_since(here).as_nanos() as i128
                    }
                });
                *self
                    .deadline_ns
                    .insert(first_deadline_ns(now, self.period_ns, anchor_ns))
            }
        };
        self.wait_until(clock, deadline);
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
                deadline_ns: deadline,
                dt_s,
            },
            &CycleTiming {
                period_error_s: self.previous_period_error_s,
                previous_compute_s: self.previous_compute_s,
                consecutive_overruns: self.consecutive_overruns,
            },
        );
        let computed = clock.now_ns();
        let compute_ns = computed.saturating_sub(start);
        self.stats.compute.record(compute_ns);
        control.between_cycles();
        let end = clock.now_ns();
        self.stats
            .drive_between_cycles
            .record(end.saturating_sub(computed));
        self.stats.cycles.fetch_add(1, Ordering::Relaxed);
        self.previous_compute_s = compute_ns as f64 * 1e-9;
        let bound = (self.period_ns as f64 * MAX_SHIFT_FRACTION) as i64;
        let shift = control.deadline_shift_ns().clamp(-bound, bound);
        let mut next = deadline.saturating_add_signed(shift) + self.period_ns;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A clock whose sleeps end exactly on time and whose every reading moves it on 1 µs, so a
    /// spin can be counted.
    #[derive(Default)]
    struct TickingClock {
        now_ns: std::cell::Cell<u64>,
        slept_until_ns: Vec<u64>,
    }

    impl Clock for TickingClock {
        fn now_ns(&self) -> u64 {
            let now = self.now_ns.get() + 1_000;
            self.now_ns.set(now);
            now
        }
        fn sleep_until_ns(&mut self, deadline_ns: u64) {
            self.slept_until_ns.push(deadline_ns);
            self.now_ns.set(self.now_ns.get().max(deadline_ns));
        }
    }

    #[test]
    fn the_hybrid_wait_sleeps_to_the_margin_and_spins_to_the_deadline() {
        let stats = Arc::new(LoopStats::default());
        let mut clock = TickingClock::default();
        let cadence = Cadence::new(0.002, stats.clone()).with_spin_margin_ns(Some(50_000));
        cadence.wait_until(&mut clock, 1_000_000);
        assert_eq!(clock.slept_until_ns, [950_000]);
        // It spun (50 readings of 1 µs) and returned at the deadline, not before.
        assert_eq!(clock.now_ns.get(), 1_000_000);
        // Without a margin: one sleep to the deadline, no spin.
        let mut clock = TickingClock::default();
        let cadence = Cadence::new(0.002, stats).with_spin_margin_ns(None);
        cadence.wait_until(&mut clock, 1_000_000);
        assert_eq!(clock.slept_until_ns, [1_000_000]);
        assert_eq!(clock.now_ns.get(), 1_000_000);
    }

    #[test]
    fn the_first_deadline_falls_on_the_drives_grid() {
        assert_eq!(first_deadline_ns(1_000, 2_000, None), 3_000);
        // Anchors in the past and in the future: the first grid point a period away or more.
        assert_eq!(first_deadline_ns(10_000, 2_000, Some(500)), 12_500);
        assert_eq!(first_deadline_ns(10_000, 2_000, Some(12_000)), 12_000);
        assert_eq!(first_deadline_ns(10_000, 2_000, Some(20_100)), 12_100);
        assert_eq!(first_deadline_ns(10_000, 2_000, Some(-3_900)), 12_100);
    }

    /// A beat whose drive asks for `shift_ns` every cycle, recording each cycle's deadline.
    struct Steered {
        shift_ns: i64,
        deadlines: Vec<u64>,
    }

    impl Beat for Steered {
        fn deadline_anchor(&self) -> Option<std::time::Instant> {
            None
        }
        fn cycle(&mut self, time: &CycleTime, _: &CycleTiming) {
            self.deadlines.push(time.deadline_ns);
        }
        fn between_cycles(&mut self) {}
        fn deadline_shift_ns(&mut self) -> i64 {
            self.shift_ns
        }
    }

    #[test]
    fn the_drive_steers_the_grid_within_the_bound() {
        let stats = Arc::new(LoopStats::default());
        for (asked, taken) in [(-200i64, -200i64), (300, 300), (1_000_000, 10_000)] {
            let mut clock = TickingClock::default();
            let mut cadence = Cadence::new(0.002, stats.clone());
            let mut beat = Steered {
                shift_ns: asked,
                deadlines: vec![],
            };
            for _ in 0..4 {
                cadence.run_cycle(&mut clock, &mut beat);
            }
            for w in beat.deadlines.windows(2) {
                assert_eq!(w[1] as i64 - w[0] as i64, 2_000_000 + taken, "{asked}");
            }
        }
    }
}
