//! A finite Fourier series per task coordinate (Swevers et al.), the usual excitation for
//! dynamic identification: periodic, smooth, band-limited, rest to rest.
//!
//! With ω = 2π/T and K harmonics, for each axis j:
//!
//! ```text
//! x_j(t) = c_j + Σ_{k=1..K} (a_jk/(ωk))·(1 − cos ωkt) + (b_jk/(ωk))·sin ωkt
//! ẋ_j(t) = Σ a_jk·sin ωkt + b_jk·cos ωkt
//! ẍ_j(t) = Σ ωk·(a_jk·cos ωkt − b_jk·sin ωkt)
//! ```
//! so x(0) = c and, after every whole period, x = c again (1 − cos 2πk = sin 2πk = 0). The
//! coefficients a, b are velocity amplitudes [m/s]. With Σ_k b_jk = 0 the velocity is zero at
//! t = 0 and at every whole period, with Σ_k k·a_jk = 0 the acceleration too: the robot starts
//! from standstill at c and stops there, and the repetitions join smoothly.
//! [`FourierPath::new`] checks both conditions (the error names `b_m_s` or `a_m_s`);
//! [`FourierParameters::with_rest_at_start`] enforces them by adjusting the last harmonic.

use std::f64::consts::TAU;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::{TrajectoryError, check_point};
use crate::state::Reference;

/// Largest number of harmonics K.
pub const MAX_HARMONICS: usize = 8;

/// Largest number of repetitions of the period.
pub const MAX_PERIODS: usize = 10_000;

/// The plain parameters of a [`FourierPath`], for files and requests (JSON, TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FourierParameters {
    /// Centre c: where the motion starts and ends, at rest [m].
    pub centre_m: [f64; 2],
    /// Period T of the fundamental [s] (> 0).
    pub period_s: f64,
    /// Repetitions of the period (1 to [`MAX_PERIODS`]); the duration is `periods`·T.
    pub periods: usize,
    /// Cosine-side velocity amplitudes a_k = (a_xk, a_yk) of harmonics k = 1..K [m/s], with
    /// Σ k·a_k = 0 on each axis.
    pub a_m_s: Vec<[f64; 2]>,
    /// Sine-side velocity amplitudes b_k = (b_xk, b_yk) of harmonics k = 1..K [m/s] (as many as
    /// `a_m_s`), with Σ b_k = 0 on each axis.
    pub b_m_s: Vec<[f64; 2]>,
}

impl FourierParameters {
    /// The same parameters with the last harmonic adjusted so that the motion starts and ends
    /// at rest: b_K −= Σ_k b_k and a_K −= (Σ_k k·a_k)/K on each axis. Does nothing without
    /// harmonics or when `a_m_s` and `b_m_s` differ in length (the constructor reports those).
    pub fn with_rest_at_start(mut self) -> Self {
        let k = self.a_m_s.len();
        if k == 0 || self.b_m_s.len() != k {
            return self;
        }
        for axis in 0..2 {
            let b_sum: f64 = self.b_m_s.iter().map(|b| b[axis]).sum();
            self.b_m_s[k - 1][axis] -= b_sum;
            let a_moment: f64 = self
                .a_m_s
                .iter()
                .enumerate()
                .map(|(i, a)| (i + 1) as f64 * a[axis])
                .sum();
            self.a_m_s[k - 1][axis] -= a_moment / k as f64;
        }
        self
    }
}

/// A rest-to-rest Fourier-series path around a centre, repeated a whole number of periods.
/// Fixed-size storage: `Copy`, and sampling allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FourierPath {
    centre_m: Vector2<f64>,
    period_s: f64,
    omega_rad_s: f64,
    periods: usize,
    harmonics: usize,
    /// a_k per harmonic [m/s]; unused entries are zero.
    a_m_s: [Vector2<f64>; MAX_HARMONICS],
    /// b_k per harmonic [m/s]; unused entries are zero.
    b_m_s: [Vector2<f64>; MAX_HARMONICS],
    duration_s: f64,
}

/// Relative tolerance of the rest conditions Σ b_k = 0 and Σ k·a_k = 0.
const REST_TOLERANCE: f64 = 1e-9;

impl FourierPath {
    /// A path from `parameters`. Errors name the field: `centre_m`, `period_s`, `periods`,
    /// `a_m_s` / `b_m_s` (count 1 to [`MAX_HARMONICS`], equal lengths, finite values, and the
    /// rest conditions Σ k·a_k = 0, Σ b_k = 0 per axis to a relative 10⁻⁹).
    pub fn new(parameters: &FourierParameters) -> Result<Self, TrajectoryError> {
        let p = parameters;
        let centre_m = Vector2::from(p.centre_m);
        check_point("centre_m", &centre_m)?;
        if !p.period_s.is_finite() || p.period_s <= 0.0 {
            return Err(TrajectoryError::invalid(
                "period_s",
                format!("must be finite and positive, got {}", p.period_s),
            ));
        }
        if p.periods == 0 || p.periods > MAX_PERIODS {
            return Err(TrajectoryError::invalid(
                "periods",
                format!("must be between 1 and {MAX_PERIODS}, got {}", p.periods),
            ));
        }
        let harmonics = p.a_m_s.len();
        if harmonics == 0 || harmonics > MAX_HARMONICS {
            return Err(TrajectoryError::invalid(
                "a_m_s",
                format!("needs between 1 and {MAX_HARMONICS} harmonics, got {harmonics}"),
            ));
        }
        if p.b_m_s.len() != harmonics {
            return Err(TrajectoryError::invalid(
                "b_m_s",
                format!(
                    "must list as many harmonics as `a_m_s` ({harmonics}), got {}",
                    p.b_m_s.len()
                ),
            ));
        }
        let mut a_m_s = [Vector2::zeros(); MAX_HARMONICS];
        let mut b_m_s = [Vector2::zeros(); MAX_HARMONICS];
        for k in 0..harmonics {
            a_m_s[k] = Vector2::from(p.a_m_s[k]);
            b_m_s[k] = Vector2::from(p.b_m_s[k]);
            check_point(&format!("a_m_s[{k}]"), &a_m_s[k])?;
            check_point(&format!("b_m_s[{k}]"), &b_m_s[k])?;
        }
        for (axis, name) in ["x", "y"].iter().enumerate() {
            let (mut b_sum, mut b_abs, mut a_moment, mut a_abs) = (0.0, 0.0, 0.0, 0.0);
            for k in 0..harmonics {
                let order = (k + 1) as f64;
                b_sum += b_m_s[k][axis];
                b_abs += b_m_s[k][axis].abs();
                a_moment += order * a_m_s[k][axis];
                a_abs += order * a_m_s[k][axis].abs();
            }
            if b_sum.abs() > REST_TOLERANCE * b_abs + 1e-15 {
                return Err(TrajectoryError::invalid(
                    "b_m_s",
                    format!(
                        "must sum to zero on each axis (zero velocity at the start); the {name} values sum to {b_sum:e} m/s"
                    ),
                ));
            }
            if a_moment.abs() > REST_TOLERANCE * a_abs + 1e-15 {
                return Err(TrajectoryError::invalid(
                    "a_m_s",
                    format!(
                        "must have Σ k·a_k = 0 on each axis (zero acceleration at the start); on {name} it is {a_moment:e} m/s"
                    ),
                ));
            }
        }
        Ok(Self {
            centre_m,
            period_s: p.period_s,
            omega_rad_s: TAU / p.period_s,
            periods: p.periods,
            harmonics,
            a_m_s,
            b_m_s,
            duration_s: p.period_s * p.periods as f64,
        })
    }

    /// The plain parameters (for a file or a request).
    pub fn parameters(&self) -> FourierParameters {
        let k = self.harmonics;
        FourierParameters {
            centre_m: self.centre_m.into(),
            period_s: self.period_s,
            periods: self.periods,
            a_m_s: self.a_m_s[..k].iter().map(|a| (*a).into()).collect(),
            b_m_s: self.b_m_s[..k].iter().map(|b| (*b).into()).collect(),
        }
    }

    /// Centre c: start and end, at rest [m].
    pub fn centre_m(&self) -> Vector2<f64> {
        self.centre_m
    }
    /// Period T [s].
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
    /// Repetitions of the period.
    pub fn periods(&self) -> usize {
        self.periods
    }
    /// Number of harmonics K.
    pub fn harmonics(&self) -> usize {
        self.harmonics
    }
    /// Duration `periods`·T [s].
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The reference at `t_s`: at rest at the centre before 0 and from the end on.
    pub fn sample(&self, t_s: f64) -> Reference {
        if t_s <= 0.0 || t_s >= self.duration_s {
            return Reference::hold(self.centre_m);
        }
        // The phase within the period keeps the repetitions identical to round-off.
        let tau = t_s % self.period_s;
        let mut r = Reference::hold(self.centre_m);
        for k in 0..self.harmonics {
            let wk = self.omega_rad_s * (k + 1) as f64;
            let (s, c) = (wk * tau).sin_cos();
            let (a, b) = (self.a_m_s[k], self.b_m_s[k]);
            r.position_m += (a * (1.0 - c) + b * s) / wk;
            r.velocity_m_s += a * s + b * c;
            r.acceleration_m_s2 += (a * c - b * s) * wk;
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parameters() -> FourierParameters {
        FourierParameters {
            centre_m: [0.29, 0.25],
            period_s: 2.0,
            periods: 3,
            a_m_s: vec![[0.1, -0.05], [0.02, 0.04], [-0.03, 0.01]],
            b_m_s: vec![[0.05, 0.08], [-0.07, 0.02], [0.04, -0.03]],
        }
        .with_rest_at_start()
    }

    #[test]
    fn velocity_and_acceleration_are_derivatives_of_position() {
        let f = FourierPath::new(&parameters()).unwrap();
        let h = 1e-6;
        for n in 1..300 {
            let t = f.duration_s() * n as f64 / 300.0;
            let (a, b, m) = (f.sample(t - h), f.sample(t + h), f.sample(t));
            let v = (b.position_m - a.position_m) / (2.0 * h);
            let acc = (b.velocity_m_s - a.velocity_m_s) / (2.0 * h);
            assert!((v - m.velocity_m_s).norm() < 1e-8, "t {t}");
            assert!((acc - m.acceleration_m_s2).norm() < 1e-6, "t {t}");
        }
    }

    #[test]
    fn it_starts_and_ends_at_rest_at_the_centre_and_every_period_joins() {
        let f = FourierPath::new(&parameters()).unwrap();
        let c = Vector2::new(0.29, 0.25);
        for t in [
            -1.0,
            0.0,
            1e-9,
            f.duration_s() - 1e-9,
            f.duration_s(),
            100.0,
        ] {
            let r = f.sample(t);
            assert!((r.position_m - c).norm() < 1e-9, "t {t}: {r:?}");
            assert!(r.velocity_m_s.norm() < 1e-8, "t {t}: {r:?}");
            assert!(r.acceleration_m_s2.norm() < 1e-7, "t {t}: {r:?}");
        }
        // Whole periods return to the centre at rest; the motion is periodic.
        for t in [2.0, 4.0] {
            let (a, b) = (f.sample(t - 1e-9), f.sample(t + 1e-9));
            assert!((a.position_m - c).norm() < 1e-9 && (b.position_m - c).norm() < 1e-9);
        }
        let (p, q) = (f.sample(0.7), f.sample(4.7));
        assert!((p.position_m - q.position_m).norm() < 1e-12);
        assert!((p.acceleration_m_s2 - q.acceleration_m_s2).norm() < 1e-9);
        // And it moves in between.
        assert!((f.sample(0.5).position_m - c).norm() > 1e-3);
        assert!((f.duration_s() - 6.0).abs() < 1e-12);
    }

    #[test]
    fn the_parameters_round_trip() {
        let p = parameters();
        let f = FourierPath::new(&p).unwrap();
        assert_eq!(f.parameters(), p);
        let text = toml::to_string(&p).unwrap();
        let back: FourierParameters = toml::from_str(&text).unwrap();
        assert_eq!(FourierPath::new(&back).unwrap(), f);
    }

    #[test]
    fn constructor_errors_name_the_field() {
        let field = |p: FourierParameters| match FourierPath::new(&p).unwrap_err() {
            TrajectoryError::Invalid { field, reason } => format!("{field}: {reason}"),
            e => panic!("{e}"),
        };
        let mut p = parameters();
        p.b_m_s[0][1] += 0.01;
        assert!(field(p).starts_with("b_m_s: "));
        let mut p = parameters();
        p.a_m_s[1][0] += 0.01;
        assert!(field(p).starts_with("a_m_s: "));
        let mut p = parameters();
        p.period_s = 0.0;
        assert!(field(p).starts_with("period_s"));
        let mut p = parameters();
        p.periods = 0;
        assert!(field(p).starts_with("periods"));
        let mut p = parameters();
        p.b_m_s.pop();
        assert!(field(p).starts_with("b_m_s"));
        let mut p = parameters();
        p.a_m_s = vec![[0.0; 2]; MAX_HARMONICS + 1];
        p.b_m_s = p.a_m_s.clone();
        assert!(field(p).starts_with("a_m_s"));
        let mut p = parameters();
        p.a_m_s[2][0] = f64::NAN;
        assert!(field(p).starts_with("a_m_s[2]"));
        let mut p = parameters();
        p.centre_m[0] = f64::INFINITY;
        assert!(field(p).starts_with("centre_m"));
    }
}
