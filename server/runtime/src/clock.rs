//! Time for the loop: the OS's monotonic clock, or a virtual clock for deterministic tests.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

/// A source of monotonic time that the loop can sleep on.
pub trait Clock: Send {
    /// Now [ns] on this clock's own epoch.
    fn now_ns(&self) -> u64;
    /// Sleep until `deadline_ns` (absolute, on this clock); returns at once if it has passed.
    fn sleep_until_ns(&mut self, deadline_ns: u64);
}

/// `CLOCK_MONOTONIC`, slept on with `clock_nanosleep(TIMER_ABSTIME)`: an absolute deadline, so
/// a late wake-up never shifts the following deadlines (what cyclictest measures too).
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        match clock_gettime(ClockId::CLOCK_MONOTONIC) {
            Ok(t) => t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64,
            // CLOCK_MONOTONIC cannot fail on Linux; fall back to std's monotonic clock anyway.
            Err(_) => std_now_ns(),
        }
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        let request = nix::sys::time::TimeSpec::new(
            (deadline_ns / 1_000_000_000) as _,
            (deadline_ns % 1_000_000_000) as _,
        );
        // EINTR: a signal woke us early; sleep again to the same absolute deadline.
        while let Err(nix::errno::Errno::EINTR) = clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &request,
        ) {}
    }
}

fn std_now_ns() -> u64 {
    use std::sync::OnceLock;
    static EPOCH: OnceLock<std::time::Instant> = OnceLock::new();
    EPOCH
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

/// A clock that only moves when told: sleeping to a deadline jumps to it. Clones share one
/// time, so a simulated drive can make time pass (a stalled write) on the loop's clock.
#[derive(Debug, Clone, Default)]
pub struct VirtualClock {
    now_ns: Arc<AtomicU64>,
}

impl VirtualClock {
    /// A virtual clock at 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Let `ns` pass.
    pub fn advance_ns(&self, ns: u64) {
        self.now_ns.fetch_add(ns, Ordering::AcqRel);
    }
}

impl Clock for VirtualClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(Ordering::Acquire)
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        self.now_ns.fetch_max(deadline_ns, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_sleep_reaches_its_absolute_deadline() {
        let mut clock = MonotonicClock;
        let start = clock.now_ns();
        let deadline = start + 2_000_000;
        clock.sleep_until_ns(deadline);
        assert!(clock.now_ns() >= deadline);
        // A deadline in the past returns at once.
        clock.sleep_until_ns(start);
    }

    #[test]
    fn virtual_time_jumps_to_deadlines_and_never_goes_back() {
        let mut clock = VirtualClock::new();
        clock.sleep_until_ns(500);
        assert_eq!(clock.now_ns(), 500);
        clock.advance_ns(100);
        clock.sleep_until_ns(550);
        assert_eq!(clock.now_ns(), 600);
    }
}
