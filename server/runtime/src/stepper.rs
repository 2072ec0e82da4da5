//! [`Stepper`]: the loop stepped in the caller's thread on a [`VirtualClock`] —
//! deterministic and as fast as the machine allows, for tests and offline runs.

use crate::cadence::Cadence;
use crate::clock::VirtualClock;
use crate::control_loop::ControlLoop;
use crate::handle::RuntimeHandle;
use crate::sample::Mode;

/// The loop run in the calling thread on a [`VirtualClock`]: deterministic, as fast as
/// possible. For tests and offline runs.
pub struct Stepper {
    control_loop: ControlLoop,
    cadence: Cadence,
    clock: VirtualClock,
}

impl Stepper {
    /// Step `control_loop` on `clock` (share the clock with a [`SimDrive`] so stalls count).
    pub fn new(control_loop: ControlLoop, handle: &RuntimeHandle, clock: VirtualClock) -> Self {
        Self {
            cadence: Cadence::new(handle.config().period_s, handle.shared.stats.clone()),
            control_loop,
            clock,
        }
    }

    /// Run `n` cycles.
    pub fn run(&mut self, n: usize) {
        for _ in 0..n {
            self.cadence
                .run_cycle(&mut self.clock, &mut self.control_loop);
        }
    }

    /// Run cycles for `seconds` of control time.
    pub fn run_for(&mut self, seconds: f64) {
        let n = (seconds / self.control_loop_period_s()).round() as usize;
        self.run(n);
    }

    fn control_loop_period_s(&self) -> f64 {
        self.cadence.period_ns as f64 * 1e-9
    }

    /// The loop's mode now.
    pub fn mode(&self) -> Mode {
        self.control_loop.mode()
    }

    /// The virtual clock.
    pub fn clock(&self) -> &VirtualClock {
        &self.clock
    }
}
