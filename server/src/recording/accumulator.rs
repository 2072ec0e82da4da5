//! A run's metrics as its cycles come (the manifest's summary; the fleet's running RMS too).

use trident_runtime::{Mode, Sample};

use super::manifest::RunSummary;
use crate::run_row::RunRow;

/// A run's metrics as its cycles come: RMS and largest error over the running cycles, peak
/// torques, duration (the manifest's summary; the fleet's running RMS too).
#[derive(Debug, Default)]
pub struct Accumulator {
    sum_sq: [f64; 2],
    max_abs: [f64; 2],
    running: u64,
    peak_torque: [f64; 3],
    first_t: f64,
    last_t: f64,
}

impl Accumulator {
    /// A run that starts with the cycle at `t_s` [s].
    pub fn starting_at(t_s: f64) -> Self {
        Self {
            first_t: t_s,
            ..Self::default()
        }
    }

    /// Cycles in `running` mode so far.
    pub fn running(&self) -> u64 {
        self.running
    }

    /// Add a cycle.
    pub fn add(&mut self, s: &Sample) {
        if s.mode == Mode::Running {
            for i in 0..2 {
                self.sum_sq[i] += s.error_m[i] * s.error_m[i];
                self.max_abs[i] = self.max_abs[i].max(s.error_m[i].abs());
            }
            self.running += 1;
        }
        for i in 0..3 {
            self.peak_torque[i] = self.peak_torque[i].max(s.torque_nm[i].abs());
        }
        self.last_t = s.time_s;
    }

    /// Add a cycle read back from a run's CSV.
    pub(super) fn add_row(&mut self, r: &RunRow) {
        if r.mode == Mode::Running {
            let e = [r.ex, r.ey];
            for i in 0..2 {
                self.sum_sq[i] += e[i] * e[i];
                self.max_abs[i] = self.max_abs[i].max(e[i].abs());
            }
            self.running += 1;
        }
        for (i, tau) in [r.tau1, r.tau2, r.tau3].into_iter().enumerate() {
            self.peak_torque[i] = self.peak_torque[i].max(tau.abs());
        }
        self.last_t = r.t;
    }

    /// The summary so far.
    pub fn summary(&self) -> RunSummary {
        let n = self.running.max(1) as f64;
        RunSummary {
            rms_error_m: [(self.sum_sq[0] / n).sqrt(), (self.sum_sq[1] / n).sqrt()],
            max_error_m: self.max_abs,
            peak_torque_nm: self.peak_torque,
            duration_s: self.last_t - self.first_t,
        }
    }
}
