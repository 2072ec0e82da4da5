//! [`FeedbackPredictor`]: the drives' positions carried from their latch to the time the
//! controller uses them.
//!
//! Feedback on a bus is about a period old when the loop reads it (see the drive module's docs).
//! Carried forward linearly with the rate of the last two latches, a position on a curved path
//! is still off by about `a·age·(age + period/2)` (a few 10⁻⁵ m on the paper's circle at 2 ms, of
//! the order of the tracking error itself); through the last three latches (a parabola in
//! time) the remainder is of third order. Latch times may be uneven (a lost frame, a late
//! cycle): the Newton form takes them as they are.

/// The last three latches of three axes' positions, and the prediction from them.
#[derive(Debug, Clone, Default)]
pub struct FeedbackPredictor {
    /// Newest first: (latch time [ns], positions [counts]).
    latches: [Option<(u64, [i32; 3])>; 3],
}

impl FeedbackPredictor {
    /// Forget every latch (a bus restarted, feedback lost for long).
    pub fn clear(&mut self) {
        self.latches = [None; 3];
    }

    /// The positions `positions` [counts], latched at `time_ns`. A latch not after the newest
    /// one replaces it (a repeated time carries no rate).
    pub fn latch(&mut self, time_ns: u64, positions: [i32; 3]) {
        match self.latches[0] {
            Some((t, _)) if time_ns <= t => self.latches[0] = Some((time_ns.max(t), positions)),
            _ => {
                self.latches.rotate_right(1);
                self.latches[0] = Some((time_ns, positions));
            }
        }
    }

    /// How far axis `axis` moves from its newest latch to `at_ns`, at most `max_age_ns` ahead
    /// [counts]; 0 before two latches.
    pub fn ahead_counts(&self, axis: usize, at_ns: u64, max_age_ns: u64) -> f64 {
        let [Some((t0, x0)), Some((t1, x1)), older] = self.latches else {
            return 0.0;
        };
        let age = at_ns.saturating_sub(t0).min(max_age_ns) as f64;
        let h1 = t0.saturating_sub(t1) as f64;
        if h1 <= 0.0 {
            return 0.0;
        }
        // Differences as counts moved (wrapping: a multi-turn counter may roll over).
        let v = f64::from(x0[axis].wrapping_sub(x1[axis])) / h1;
        let curvature = match older {
            Some((t2, x2)) if t1 > t2 => {
                let h0 = (t1 - t2) as f64;
                let v_before = f64::from(x1[axis].wrapping_sub(x2[axis])) / h0;
                (v - v_before) / (h1 + h0)
            }
            _ => 0.0,
        };
        v * age + curvature * age * (age + h1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn latched(path: impl Fn(f64) -> f64, times: &[u64]) -> FeedbackPredictor {
        let mut p = FeedbackPredictor::default();
        for &t in times {
            p.latch(t, [path(t as f64).round() as i32, 0, 0]);
        }
        p
    }

    #[test]
    fn nothing_is_predicted_from_one_latch() {
        let p = latched(|t| t, &[1_000]);
        assert_eq!(p.ahead_counts(0, 3_000, 10_000), 0.0);
    }

    #[test]
    fn a_parabola_is_predicted_exactly_also_from_uneven_latches() {
        // x = 3 + 2e-3 t + 1e-9 t² (counts, t in ns), latched at uneven times.
        let path = |t: f64| 3.0 + 2e-3 * t + 1e-9 * t * t;
        let times = [1_000_000, 3_000_000, 4_000_000];
        let p = latched(path, &times);
        for at in [4_000_000u64, 5_000_000, 7_000_000] {
            let want = path(at as f64) - path(4_000_000.0);
            let got = p.ahead_counts(0, at, 10_000_000);
            assert!((got - want).abs() < 5.0, "at {at}: {got} vs {want}");
        }
    }

    #[test]
    fn a_straight_line_from_two_latches_and_the_age_is_bounded() {
        let p = latched(|t| 1e-3 * t, &[0, 2_000_000]);
        assert!((p.ahead_counts(0, 4_000_000, 10_000_000) - 2_000.0).abs() < 1e-9);
        assert!((p.ahead_counts(0, 40_000_000, 6_000_000) - 6_000.0).abs() < 1e-9);
    }

    #[test]
    fn a_counter_that_rolls_over_is_followed() {
        let mut p = FeedbackPredictor::default();
        p.latch(0, [i32::MAX - 999, 0, 0]);
        p.latch(1_000, [i32::MIN + 1, 0, 0]);
        assert!((p.ahead_counts(0, 2_000, 10_000) - 1_001.0).abs() < 1e-9);
    }

    #[test]
    fn a_repeated_latch_time_replaces_the_newest() {
        let mut p = latched(|t| t, &[0, 1_000]);
        p.latch(1_000, [1_000, 0, 0]);
        assert!((p.ahead_counts(0, 2_000, 10_000) - 1_000.0).abs() < 1e-9);
    }
}
