//! Timing statistics of the loop, kept every cycle without locks.
//!
//! [`Histogram`] is log-linear over nanoseconds (32 sub-buckets per power of two: every value is
//! placed within 3.2 % of itself), with atomic counters, so the loop records into it while any
//! other thread reads quantiles. [`LoopStats`] holds the loop's histograms and counters.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

const SUB_BITS: u32 = 5;
const SUB: u64 = 1 << SUB_BITS;
/// Values up to 2^37 ns (137 s) get their own bucket; larger ones share the last.
const MAX_EXPONENT: u32 = 37;
const BUCKETS: usize = (SUB + (MAX_EXPONENT - SUB_BITS + 1) as u64 * SUB) as usize;

/// The bucket of `value_ns`.
fn bucket_of(value_ns: u64) -> usize {
    if value_ns < SUB {
        return value_ns as usize;
    }
    let exponent = 63 - value_ns.leading_zeros();
    if exponent > MAX_EXPONENT {
        return BUCKETS - 1;
    }
    let mantissa = (value_ns >> (exponent - SUB_BITS)) & (SUB - 1);
    (SUB + (exponent - SUB_BITS) as u64 * SUB + mantissa) as usize
}

/// The smallest and largest value that land in `bucket`.
fn bucket_range(bucket: usize) -> (u64, u64) {
    let b = bucket as u64;
    if b < SUB {
        return (b, b);
    }
    let exponent = (b - SUB) / SUB + SUB_BITS as u64;
    let mantissa = (b - SUB) % SUB;
    let width = 1u64 << (exponent - SUB_BITS as u64);
    let low = (1u64 << exponent) + mantissa * width;
    (low, low + width - 1)
}

/// A concurrent histogram of durations in nanoseconds.
pub struct Histogram {
    counts: Box<[AtomicU64]>,
    total: AtomicU64,
    max_ns: AtomicU64,
    sum_ns: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            total: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }
}

/// Quantiles of a histogram [µs].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Quantiles {
    /// Values recorded.
    pub count: u64,
    /// Median [µs].
    pub p50: f64,
    /// 99th percentile [µs].
    pub p99: f64,
    /// 99.9th percentile [µs].
    pub p999: f64,
    /// Largest value, exact [µs].
    pub max: f64,
    /// Mean, exact [µs].
    pub mean: f64,
}

impl Histogram {
    /// Record one value. Lock-free and allocation-free.
    pub fn record(&self, value_ns: u64) {
        self.counts[bucket_of(value_ns)].fetch_add(1, Ordering::Relaxed);
        self.total.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(value_ns, Ordering::Relaxed);
        self.max_ns.fetch_max(value_ns, Ordering::Relaxed);
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }

    /// The value at quantile `q` (0..=1) [ns]: the midpoint of the bucket that holds it, never
    /// above the exact maximum.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        let counts: Vec<u64> = self
            .counts
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        if total == 0 {
            return 0;
        }
        // The rank of the q-quantile, 1-based (nearest-rank definition).
        let rank = ((q.clamp(0.0, 1.0) * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (bucket, c) in counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let (low, high) = bucket_range(bucket);
                return (low + (high - low) / 2).min(self.max_ns.load(Ordering::Relaxed));
            }
        }
        self.max_ns.load(Ordering::Relaxed)
    }

    /// p50, p99, p99.9, max and mean [µs].
    pub fn quantiles(&self) -> Quantiles {
        let count = self.count();
        let us = |ns: u64| ns as f64 / 1000.0;
        Quantiles {
            count,
            p50: us(self.quantile_ns(0.5)),
            p99: us(self.quantile_ns(0.99)),
            p999: us(self.quantile_ns(0.999)),
            max: us(self.max_ns.load(Ordering::Relaxed)),
            mean: if count == 0 {
                0.0
            } else {
                self.sum_ns.load(Ordering::Relaxed) as f64 / count as f64 / 1000.0
            },
        }
    }

    /// Values recorded at or below `le_ns` (bucket resolution: a bucket counts once its upper
    /// bound is ≤ `le_ns`), for Prometheus-style cumulative buckets.
    pub fn cumulative_at(&self, le_ns: u64) -> u64 {
        self.counts
            .iter()
            .enumerate()
            .take_while(|(b, _)| bucket_range(*b).1 <= le_ns)
            .map(|(_, c)| c.load(Ordering::Relaxed))
            .sum()
    }

    /// The sum of all values [ns].
    pub fn sum_ns(&self) -> u64 {
        self.sum_ns.load(Ordering::Relaxed)
    }

    /// Non-empty buckets as (upper bound [ns], count), for Prometheus-style export.
    pub fn buckets(&self) -> Vec<(u64, u64)> {
        self.counts
            .iter()
            .enumerate()
            .filter_map(|(b, c)| {
                let c = c.load(Ordering::Relaxed);
                (c > 0).then(|| (bucket_range(b).1, c))
            })
            .collect()
    }
}

/// The stages of one cycle, in order, each timed on its own (so that a tail of the compute
/// time can be attributed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Stop requests and queued commands.
    Commands = 0,
    /// `Drive::read` (the simulated drive steps its plant here; a bus returns the last
    /// exchange's inputs).
    DriveRead = 1,
    /// The estimator: kinematics, velocity, margins.
    Estimate = 2,
    /// The supervisor's checks and verdicts.
    Supervise = 3,
    /// The motion: path cursor, blend, jog, the reference.
    Motion = 4,
    /// The controller (and a transfer's previous one), the limits.
    Controller = 5,
    /// `Drive::write` (on a bus, the exchange), and the supervisor's count of failed cycles.
    DriveWrite = 6,
    /// The sample into the ring.
    Publish = 7,
}

impl Stage {
    /// Every stage, in cycle order.
    pub const ALL: [Stage; 8] = [
        Stage::Commands,
        Stage::DriveRead,
        Stage::Estimate,
        Stage::Supervise,
        Stage::Motion,
        Stage::Controller,
        Stage::DriveWrite,
        Stage::Publish,
    ];

    /// The stage's name in reports (`snake_case`).
    pub fn name(self) -> &'static str {
        match self {
            Stage::Commands => "commands",
            Stage::DriveRead => "drive_read",
            Stage::Estimate => "estimate",
            Stage::Supervise => "supervise",
            Stage::Motion => "motion",
            Stage::Controller => "controller",
            Stage::DriveWrite => "drive_write",
            Stage::Publish => "publish",
        }
    }
}

/// Per stage of the cycle, its time's quantiles [µs].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StageQuantiles {
    /// Stop requests and queued commands.
    pub commands: Quantiles,
    /// `Drive::read` (the simulated drive's plant step).
    pub drive_read: Quantiles,
    /// The estimator.
    pub estimate: Quantiles,
    /// The supervisor.
    pub supervise: Quantiles,
    /// The motion and its reference.
    pub motion: Quantiles,
    /// The controller and the limits.
    pub controller: Quantiles,
    /// `Drive::write` (a bus's exchange).
    pub drive_write: Quantiles,
    /// Publishing the sample.
    pub publish: Quantiles,
}

impl StageQuantiles {
    /// The quantiles of `stage`.
    pub fn get(&self, stage: Stage) -> &Quantiles {
        match stage {
            Stage::Commands => &self.commands,
            Stage::DriveRead => &self.drive_read,
            Stage::Estimate => &self.estimate,
            Stage::Supervise => &self.supervise,
            Stage::Motion => &self.motion,
            Stage::Controller => &self.controller,
            Stage::DriveWrite => &self.drive_write,
            Stage::Publish => &self.publish,
        }
    }
}

/// The loop's own accounting, shared with every reader.
#[derive(Default)]
pub struct LoopStats {
    /// Per [`Stage`] (indexed by its value), the time it took in each cycle [ns].
    pub stages: [Histogram; 8],
    /// Actual cycle start minus its scheduled deadline (cyclictest's "latency") [ns].
    pub period_error: Histogram,
    /// Time from the start of a cycle to the end of its publish [ns].
    pub compute: Histogram,
    /// The drive's work between cycles, after the compute time is taken (the simulated
    /// robot's plant step) [ns].
    pub drive_between_cycles: Histogram,
    /// What the loop thread cost the OS from its first cycle to its last (set when it ends).
    pub thread_usage: ThreadUsageCounters,
    /// Cycles run.
    pub cycles: AtomicU64,
    /// Cycles that ended after the next deadline.
    pub overruns: AtomicU64,
    /// Deadlines skipped because a cycle ran past them.
    pub missed_deadlines: AtomicU64,
    /// The longest run of consecutive overruns.
    pub max_consecutive_overruns: AtomicU64,
    /// Commands refused because the command queue was full (counted by senders).
    pub commands_dropped: AtomicU64,
    /// Retired objects the loop had to drop itself because the garbage queue was full.
    pub garbage_overflow: AtomicU64,
    /// The newest stop or e-stop ticket the loop has applied (a stop's answer waits on it: an
    /// e-stop applied after it stops the robot too).
    pub stop_ticket_applied: AtomicU64,
    /// The newest e-stop ticket the loop has applied (an e-stop's answer waits on this one:
    /// a stop with a newer ticket applied first must not report the e-stop done).
    pub estop_ticket_applied: AtomicU64,
    /// `Drive::read` calls that failed.
    pub drive_read_errors: AtomicU64,
    /// `Drive::write` calls that failed.
    pub drive_write_errors: AtomicU64,
    /// `Drive::enable`, `disable` and `reset_fault` calls that failed.
    pub drive_request_errors: AtomicU64,
}

/// Page faults and context switches of one thread over a stretch of its life (getrusage's
/// `RUSAGE_THREAD`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ThreadUsage {
    /// Page faults served without I/O (a page first touched, or copied on write).
    pub minor_faults: u64,
    /// Page faults that waited for I/O.
    pub major_faults: u64,
    /// Times the thread gave up the CPU itself (its sleeps, a lock or I/O it waited on).
    pub voluntary_switches: u64,
    /// Times the scheduler took the CPU from it.
    pub involuntary_switches: u64,
}

impl ThreadUsage {
    /// The calling thread's counts since it started.
    pub fn of_this_thread() -> Self {
        use nix::sys::resource::{UsageWho, getrusage};
        match getrusage(UsageWho::RUSAGE_THREAD) {
            Ok(u) => Self {
                minor_faults: u.minor_page_faults() as u64,
                major_faults: u.major_page_faults() as u64,
                voluntary_switches: u.voluntary_context_switches() as u64,
                involuntary_switches: u.involuntary_context_switches() as u64,
            },
            Err(_) => Self::default(),
        }
    }

    /// The counts from `earlier` to `self`.
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            minor_faults: self.minor_faults.saturating_sub(earlier.minor_faults),
            major_faults: self.major_faults.saturating_sub(earlier.major_faults),
            voluntary_switches: self
                .voluntary_switches
                .saturating_sub(earlier.voluntary_switches),
            involuntary_switches: self
                .involuntary_switches
                .saturating_sub(earlier.involuntary_switches),
        }
    }
}

/// [`ThreadUsage`] shared with readers.
#[derive(Debug, Default)]
pub struct ThreadUsageCounters([AtomicU64; 4]);

impl ThreadUsageCounters {
    /// Store `usage`.
    pub fn set(&self, usage: &ThreadUsage) {
        for (cell, v) in self.0.iter().zip([
            usage.minor_faults,
            usage.major_faults,
            usage.voluntary_switches,
            usage.involuntary_switches,
        ]) {
            cell.store(v, Ordering::Relaxed);
        }
    }

    /// What was stored.
    pub fn get(&self) -> ThreadUsage {
        let v = |k: usize| self.0[k].load(Ordering::Relaxed);
        ThreadUsage {
            minor_faults: v(0),
            major_faults: v(1),
            voluntary_switches: v(2),
            involuntary_switches: v(3),
        }
    }
}

/// A plain copy of [`LoopStats`] at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StatsSnapshot {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped.
    pub missed_deadlines: u64,
    /// Longest run of consecutive overruns.
    pub max_consecutive_overruns: u64,
    /// Period error quantiles [µs].
    pub period_error_us: Quantiles,
    /// Compute time quantiles [µs].
    pub compute_us: Quantiles,
    /// The compute time per stage of the cycle [µs].
    pub stages_us: StageQuantiles,
    /// The drive's work between cycles (the simulated robot's plant step), outside the
    /// compute time [µs].
    pub drive_between_cycles_us: Quantiles,
    /// Page faults and context switches of the loop thread over its run (zero until it ends).
    pub thread_usage: ThreadUsage,
    /// Failed drive reads.
    pub drive_read_errors: u64,
    /// Failed drive writes.
    pub drive_write_errors: u64,
    /// Failed drive requests (enable, disable, reset).
    pub drive_request_errors: u64,
}

impl LoopStats {
    /// Counters and quantiles now.
    pub fn snapshot(&self) -> StatsSnapshot {
        StatsSnapshot {
            cycles: self.cycles.load(Ordering::Relaxed),
            overruns: self.overruns.load(Ordering::Relaxed),
            missed_deadlines: self.missed_deadlines.load(Ordering::Relaxed),
            max_consecutive_overruns: self.max_consecutive_overruns.load(Ordering::Relaxed),
            period_error_us: self.period_error.quantiles(),
            compute_us: self.compute.quantiles(),
            drive_between_cycles_us: self.drive_between_cycles.quantiles(),
            thread_usage: self.thread_usage.get(),
            stages_us: {
                let q = |stage: Stage| self.stages[stage as usize].quantiles();
                StageQuantiles {
                    commands: q(Stage::Commands),
                    drive_read: q(Stage::DriveRead),
                    estimate: q(Stage::Estimate),
                    supervise: q(Stage::Supervise),
                    motion: q(Stage::Motion),
                    controller: q(Stage::Controller),
                    drive_write: q(Stage::DriveWrite),
                    publish: q(Stage::Publish),
                }
            },
            drive_read_errors: self.drive_read_errors.load(Ordering::Relaxed),
            drive_write_errors: self.drive_write_errors.load(Ordering::Relaxed),
            drive_request_errors: self.drive_request_errors.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::rng::SplitMix64;

    #[test]
    fn buckets_cover_every_value_within_their_width() {
        for v in (0..5000u64).chain([1 << 20, (1 << 37) - 1, 123_456_789]) {
            let (lo, hi) = bucket_range(bucket_of(v));
            assert!(lo <= v && v <= hi, "{v} not in [{lo}, {hi}]");
            assert!(
                (hi - lo) as f64 <= (v as f64 / 32.0).max(1.0),
                "{v}: [{lo}, {hi}]"
            );
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    /// Seeded random samples from a heavy-tailed distribution: each quantile is within the
    /// bucket precision of the exact nearest-rank quantile of the sorted values.
    #[test]
    fn quantiles_match_sorted_samples() {
        let mut rng = SplitMix64::new(7);
        for case in 0..20 {
            let h = Histogram::default();
            let n = 1000 + case * 500;
            let mut values: Vec<u64> = (0..n)
                .map(|_| {
                    let u = rng.uniform().max(1e-12);
                    (20_000.0 * u.powf(-0.7)) as u64
                })
                .collect();
            for v in &values {
                h.record(*v);
            }
            values.sort_unstable();
            for q in [0.5, 0.9, 0.99, 0.999] {
                let rank = ((q * n as f64).ceil() as usize).max(1);
                let exact = values[rank - 1] as f64;
                let got = h.quantile_ns(q) as f64;
                assert!(
                    (got - exact).abs() <= exact / 32.0 + 1.0,
                    "q {q}: {got} vs {exact}"
                );
            }
            assert_eq!(h.quantiles().max, *values.last().unwrap() as f64 / 1000.0);
        }
    }
}
