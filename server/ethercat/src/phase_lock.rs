//! The loop kept at its phase on the drives' distributed clock.
//!
//! The loop's deadlines are a grid on the host's monotonic clock; SYNC0 pulses come on the
//! EtherCAT reference clock. Crystals differ by 10–50 ppm (100 ppm at worst), so without
//! steering the frame drifts across SYNC0 within seconds (at 2 ms and 50 ppm, a whole period in
//! 40 s; half of it, where the frame meets the pulse, in 20). Each exchange reports where in the
//! SYNC0 cycle it passed the reference clock (ethercrab's `cycle_start_offset`); [`PhaseLock`]
//! learns the phase of the first [`LEARN_SAMPLES`] exchanges as its target and then returns a
//! PI correction of the next deadline that holds the measured phase there: a bounded shift per
//! cycle ([`MAX_SHIFT_NS`]), never a jump.

/// Exchanges averaged into the target phase before steering starts.
pub const LEARN_SAMPLES: u32 = 32;
/// Proportional gain [ns of shift per ns of phase error].
pub const KP: f64 = 0.05;
/// Integral gain [ns of shift per ns of accumulated phase error].
pub const KI: f64 = 0.002;
/// The largest shift one cycle asks for [ns] (2 µs: 1000 ppm at 2 ms).
pub const MAX_SHIFT_NS: f64 = 2_000.0;

/// The phase controller (see the module docs). No allocation; one `update` per exchange.
#[derive(Debug, Clone, Default)]
pub struct PhaseLock {
    period_ns: f64,
    target_ns: Option<f64>,
    learning: u32,
    learned_sum_ns: f64,
    integral_ns: f64,
    last_error_ns: f64,
}

impl PhaseLock {
    /// A lock for the loop's `period_s`.
    pub fn new(period_s: f64) -> Self {
        Self {
            period_ns: period_s * 1e9,
            ..Self::default()
        }
    }

    /// Start again (a new bus, a new anchor).
    pub fn clear(&mut self) {
        *self = Self::new(self.period_ns * 1e-9);
    }

    /// `a - b` wrapped into (−period/2, period/2] [ns].
    fn wrap(&self, d: f64) -> f64 {
        let p = self.period_ns;
        let w = d.rem_euclid(p);
        if w > p / 2.0 { w - p } else { w }
    }

    /// One exchange passed the reference clock `offset_ns` into the SYNC0 cycle: the shift of
    /// the next deadline [ns] (negative: earlier).
    pub fn update(&mut self, offset_ns: u64) -> i64 {
        if self.period_ns <= 0.0 {
            return 0;
        }
        let offset = offset_ns as f64;
        let Some(target) = self.target_ns else {
            self.target_ns = Some(offset);
            self.learning = 1;
            return 0;
        };
        let error = self.wrap(offset - target);
        if self.learning < LEARN_SAMPLES {
            // The target moves to the mean of what is measured before steering starts.
            self.learned_sum_ns += error;
            self.learning += 1;
            if self.learning == LEARN_SAMPLES {
                let mean = self.learned_sum_ns / (LEARN_SAMPLES - 1) as f64;
                self.target_ns = Some((target + mean).rem_euclid(self.period_ns));
            }
            return 0;
        }
        self.last_error_ns = error;
        self.integral_ns = (self.integral_ns + error).clamp(-MAX_SHIFT_NS / KI, MAX_SHIFT_NS / KI);
        let shift = -(KP * error + KI * self.integral_ns);
        shift.clamp(-MAX_SHIFT_NS, MAX_SHIFT_NS).round() as i64
    }

    /// The phase error at the last exchange [ns].
    pub fn error_ns(&self) -> f64 {
        self.last_error_ns
    }

    /// The phase the lock holds the exchanges at, once learned [ns into the SYNC0 cycle].
    pub fn target_ns(&self) -> Option<f64> {
        self.locked().then_some(self.target_ns).flatten()
    }

    /// Whether the target is learned and steering runs.
    pub fn locked(&self) -> bool {
        self.learning >= LEARN_SAMPLES
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The loop on a host clock against a reference clock `ppm` faster, in simulated time:
    /// each cycle the phase moves by the drift and by the shift the lock asked for, plus a
    /// seeded jitter of the frame's own timing (±`jitter_ns`). The largest |true phase error|
    /// once locked, and how many periods the phase would have drifted without the lock.
    fn run(ppm: f64, cycles: u32, jitter_ns: f64) -> (f64, f64) {
        let period_ns = 2_000_000.0;
        let mut lock = PhaseLock::new(0.002);
        let mut phase = 700_000.0; // into the SYNC0 cycle
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed as f64 / u64::MAX as f64 - 0.5) * 2.0 * jitter_ns
        };
        let mut worst: f64 = 0.0;
        for k in 0..cycles {
            let measured = (phase + noise()).rem_euclid(period_ns) as u64;
            let shift = lock.update(measured) as f64;
            if let Some(target) = lock.target_ns().filter(|_| k > 2_000) {
                // The true phase, not the jittered measurement.
                worst = worst.max(lock.wrap(phase - target).abs());
            }
            phase = (phase + period_ns * ppm * 1e-6 + shift).rem_euclid(period_ns);
        }
        (worst, cycles as f64 * ppm * 1e-6)
    }

    #[test]
    fn drift_of_100_ppm_either_way_is_held_within_one_percent_of_the_period_over_three_crossings() {
        for ppm in [100.0, -100.0, 10.0, -50.0] {
            // 30 000 periods of 2 ms: at 100 ppm the phase would cross SYNC0 three times.
            // With ±20 µs of jitter on every measurement.
            let (worst, periods_drifted) = run(ppm, 30_000, 20_000.0);
            if ppm.abs() == 100.0 {
                assert!(periods_drifted.abs() >= 3.0, "{periods_drifted}");
            }
            // Within 1 % of the period (20 µs), where SYNC0 is a whole period away.
            assert!(worst < 20_000.0, "{ppm} ppm: phase error up to {worst} ns");
        }
    }

    #[test]
    fn without_drift_the_lock_asks_for_almost_nothing() {
        let mut lock = PhaseLock::new(0.002);
        let mut total = 0i64;
        for _ in 0..1_000 {
            total += lock.update(500_000).abs();
        }
        assert_eq!(total, 0);
    }

    #[test]
    fn the_error_wraps_across_the_pulse() {
        let lock = PhaseLock::new(0.002);
        assert_eq!(lock.wrap(1_999_000.0), -1_000.0);
        assert_eq!(lock.wrap(-1_999_000.0), 1_000.0);
        assert_eq!(lock.wrap(1_000.0), 1_000.0);
    }
}
