//! The seven-segment jerk-limited ("S-curve") rest-to-rest profile along a distance.
//!
//! Segments: jerk +j, 0, −j (accelerate), cruise, −j, 0, +j (decelerate). The profile is the
//! time-optimal one under |v| ≤ vmax, |a| ≤ amax, |j| ≤ jmax; short moves that never reach vmax
//! (or amax) shorten the cruise (or the constant-acceleration segments) to zero. Each segment is
//! an exact cubic; sampling evaluates one of them.

use serde::{Deserialize, Serialize};

use super::TrajectoryError;

/// Velocity, acceleration and jerk limits of a motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionLimits {
    /// vmax [m/s] (or the path parameter's unit per second).
    pub max_velocity: f64,
    /// amax [m/s²].
    pub max_acceleration: f64,
    /// jmax [m/s³].
    pub max_jerk: f64,
}

impl MotionLimits {
    /// The paper's line: 0.5 m/s, 10 m/s², 400 m/s³.
    pub const PAPER: Self = Self {
        max_velocity: 0.5,
        max_acceleration: 10.0,
        max_jerk: 400.0,
    };

    /// Each limit finite and positive; errors name `vmax`, `amax`, `jmax`.
    pub fn validate(&self) -> Result<(), TrajectoryError> {
        for (field, v) in [
            ("vmax", self.max_velocity),
            ("amax", self.max_acceleration),
            ("jmax", self.max_jerk),
        ] {
            if !v.is_finite() || v <= 0.0 {
                return Err(TrajectoryError::invalid(
                    field,
                    format!("must be finite and positive, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// A state along the profile.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ProfileState {
    /// Position s.
    pub position: f64,
    /// ṡ.
    pub velocity: f64,
    /// s̈.
    pub acceleration: f64,
    /// The jerk of the segment.
    pub jerk: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
struct Segment {
    start_s: f64,
    duration_s: f64,
    start: ProfileState,
}

/// A rest-to-rest S-curve over `distance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScurveProfile {
    segments: [Segment; 7],
    distance: f64,
    duration_s: f64,
    peak_velocity: f64,
    peak_acceleration: f64,
}

/// Jerk time and constant-acceleration time to go from rest to velocity `v`.
fn ramp_times(v: f64, a: f64, j: f64) -> (f64, f64) {
    if v * j >= a * a {
        (a / j, v / a - a / j)
    } else {
        ((v / j).sqrt(), 0.0)
    }
}

impl ScurveProfile {
    /// The time-optimal profile over `distance` (≥ 0) within `limits`.
    pub fn new(distance: f64, limits: &MotionLimits) -> Result<Self, TrajectoryError> {
        limits.validate()?;
        if !distance.is_finite() || distance < 0.0 {
            return Err(TrajectoryError::invalid(
                "distance",
                format!("must be finite and non-negative, got {distance}"),
            ));
        }
        let (v, a, j) = (
            limits.max_velocity,
            limits.max_acceleration,
            limits.max_jerk,
        );
        let (mut tj, mut ta) = ramp_times(v, a, j);
        let mut peak = v;
        let mut cruise = 0.0;
        let ramp_distance = v * (2.0 * tj + ta); // accelerate and decelerate
        if ramp_distance <= distance {
            cruise = (distance - ramp_distance) / v;
        } else {
            // vmax is not reached. With amax reached: v²/a + v·a/j = L.
            let q = a / j;
            peak = 0.5 * a * (-q + (q * q + 4.0 * distance / a).sqrt());
            if peak * j >= a * a {
                tj = q;
                ta = peak / a - q;
            } else {
                // Neither: L = 2·j·tj³.
                tj = (distance / (2.0 * j)).cbrt();
                ta = 0.0;
                peak = j * tj * tj;
            }
        }
        let jerks = [j, 0.0, -j, 0.0, -j, 0.0, j];
        let durations = [tj, ta, tj, cruise, tj, ta, tj];
        let mut segments = [Segment::default(); 7];
        let mut state = ProfileState::default();
        let mut t = 0.0;
        for k in 0..7 {
            state.jerk = jerks[k];
            segments[k] = Segment {
                start_s: t,
                duration_s: durations[k],
                start: state,
            };
            state = advance(&state, durations[k]);
            // Segments that end at zero acceleration end there exactly (no drift into the next).
            if k == 2 || k == 6 {
                state.acceleration = 0.0;
            }
            t += durations[k];
        }
        Ok(Self {
            segments,
            distance,
            duration_s: t,
            peak_velocity: if distance > 0.0 { peak } else { 0.0 },
            peak_acceleration: if distance > 0.0 { j * tj } else { 0.0 },
        })
    }

    /// Total duration [s].
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The distance covered.
    pub fn distance(&self) -> f64 {
        self.distance
    }

    /// The highest velocity reached (vmax unless the move is short).
    pub fn peak_velocity(&self) -> f64 {
        self.peak_velocity
    }

    /// The highest |acceleration| reached.
    pub fn peak_acceleration(&self) -> f64 {
        self.peak_acceleration
    }

    /// The state at time `t_s`; before 0 at rest at 0, after the end at rest at `distance`.
    pub fn sample(&self, t_s: f64) -> ProfileState {
        if t_s <= 0.0 || self.distance == 0.0 {
            return ProfileState::default();
        }
        if t_s >= self.duration_s {
            return ProfileState {
                position: self.distance,
                ..ProfileState::default()
            };
        }
        let mut k = 6;
        while k > 0 && t_s < self.segments[k].start_s {
            k -= 1;
        }
        let segment = &self.segments[k];
        advance(&segment.start, t_s - segment.start_s)
    }
}

/// The state after `dt` of constant jerk.
fn advance(s: &ProfileState, dt: f64) -> ProfileState {
    ProfileState {
        position: s.position + dt * (s.velocity + dt * (s.acceleration / 2.0 + dt * s.jerk / 6.0)),
        velocity: s.velocity + dt * (s.acceleration + dt * s.jerk / 2.0),
        acceleration: s.acceleration + dt * s.jerk,
        jerk: s.jerk,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Second method: the optimum over symmetric profiles parametrized by their peak velocity,
    /// T(vp) = 2·Tramp(vp) + (L − vp·Tramp(vp))/vp, minimized on a fine grid of vp.
    fn grid_optimum(distance: f64, l: &MotionLimits) -> f64 {
        let n = 200_000;
        let mut best = f64::INFINITY;
        for k in 1..=n {
            let vp = l.max_velocity * k as f64 / n as f64;
            let (tj, ta) = ramp_times(vp, l.max_acceleration, l.max_jerk);
            let ramp = 2.0 * tj + ta;
            let ramp_distance = vp * ramp;
            if ramp_distance <= distance {
                best = best.min(2.0 * ramp + (distance - ramp_distance) / vp);
            }
        }
        best
    }

    fn random_case(rng: &mut SplitMix64) -> (f64, MotionLimits) {
        let limits = MotionLimits {
            max_velocity: rng.range(0.05, 2.0),
            max_acceleration: rng.range(0.5, 40.0),
            max_jerk: rng.range(10.0, 2000.0),
        };
        let distance = 10f64.powf(rng.range(-5.0, 0.0));
        (distance, limits)
    }

    #[test]
    fn paper_line_lasts_0_403_s() {
        let p = ScurveProfile::new(0.164, &MotionLimits::PAPER).unwrap();
        assert!((p.duration_s() - 0.403).abs() < 1e-9, "{}", p.duration_s());
    }

    #[test]
    fn limits_never_exceeded_and_boundaries_exact() {
        let mut rng = SplitMix64::new(41);
        for _ in 0..20_000 {
            let (distance, l) = random_case(&mut rng);
            let p = ScurveProfile::new(distance, &l).unwrap();
            assert_eq!(p.sample(0.0), ProfileState::default());
            let end = p.sample(p.duration_s());
            assert_eq!(
                (end.position, end.velocity, end.acceleration),
                (distance, 0.0, 0.0)
            );
            let tol = 1e-9;
            let mut previous = 0.0;
            for k in 0..=200 {
                let s = p.sample(p.duration_s() * k as f64 / 200.0);
                assert!(
                    s.velocity <= l.max_velocity * (1.0 + tol)
                        && s.velocity >= -tol * l.max_velocity
                );
                assert!(s.acceleration.abs() <= l.max_acceleration * (1.0 + tol));
                assert!(s.jerk.abs() <= l.max_jerk);
                assert!(s.position >= previous - tol * distance, "monotone");
                assert!(s.position <= distance * (1.0 + tol));
                previous = s.position;
            }
            // Just before the end the state is continuous with the exact end.
            let before = p.sample(p.duration_s() * (1.0 - 1e-12));
            assert!((before.position - distance).abs() < 1e-9 * (1.0 + distance));
        }
    }

    #[test]
    fn duration_equals_the_analytic_optimum() {
        let mut rng = SplitMix64::new(43);
        for _ in 0..200 {
            let (distance, l) = random_case(&mut rng);
            let p = ScurveProfile::new(distance, &l).unwrap();
            let grid = grid_optimum(distance, &l);
            // The grid can only be slower than the true optimum, by its resolution.
            assert!(
                p.duration_s() <= grid * (1.0 + 1e-9),
                "{} > grid {grid}",
                p.duration_s()
            );
            assert!(
                p.duration_s() >= grid * (1.0 - 1e-3),
                "{} << grid {grid}",
                p.duration_s()
            );
        }
    }

    #[test]
    fn short_moves_reach_neither_vmax_nor_amax() {
        let l = MotionLimits::PAPER;
        // amax reached only for moves longer than 2·amax³/jmax² = 0.0125 m.
        let p = ScurveProfile::new(0.005, &l).unwrap();
        assert!(p.peak_velocity() < l.max_velocity);
        assert!(p.peak_acceleration() < l.max_acceleration);
        let p = ScurveProfile::new(0.02, &l).unwrap();
        assert!(p.peak_velocity() < l.max_velocity);
        assert!((p.peak_acceleration() - l.max_acceleration).abs() < 1e-12);
    }

    #[test]
    fn zero_distance_is_an_empty_profile() {
        let p = ScurveProfile::new(0.0, &MotionLimits::PAPER).unwrap();
        assert_eq!(p.duration_s(), 0.0);
        assert_eq!(p.sample(1.0), ProfileState::default());
    }

    #[test]
    fn bad_limits_are_named() {
        let mut l = MotionLimits::PAPER;
        l.max_jerk = 0.0;
        assert!(
            ScurveProfile::new(0.1, &l)
                .unwrap_err()
                .to_string()
                .contains("jmax")
        );
    }
}
