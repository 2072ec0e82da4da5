//! The nonlinear PD law of the paper (eqs. 3–6) and the Lyapunov function of its Theorem 1.
//!
//! fun(x, a, d) = |x|^a·sign(x) for |x| > d and x/d^(1−a) inside, continuous at |x| = d. With
//! a1 < 1 the stiffness grows as the error shrinks (large gain for small error); with a2 > 1 the
//! damping grows with the error rate. a = 1 is the linear PD exactly.

use serde::{Deserialize, Serialize};

/// fun(x, a, d) of paper eq. (4).
pub fn fun(x: f64, a: f64, d: f64) -> f64 {
    if x.abs() > d {
        x.abs().powf(a) * x.signum()
    } else {
        x / d.powf(1.0 - a)
    }
}

/// The error-dependent gain k·fun(x, a, d)/x: k|x|^(a−1) outside d, k·d^(a−1) inside.
pub fn gain(k: f64, x: f64, a: f64, d: f64) -> f64 {
    if x.abs() > d {
        k * x.abs().powf(a - 1.0)
    } else {
        k * d.powf(a - 1.0)
    }
}

/// ∫₀^e ξ·kp(ξ) dξ for one axis (the potential term of V) [m²/s² for task-space gains].
pub fn potential(kp: f64, e: f64, a1: f64, d1: f64) -> f64 {
    let x = e.abs();
    if x <= d1 {
        0.5 * kp * d1.powf(a1 - 1.0) * x * x
    } else {
        0.5 * kp * d1.powf(a1 + 1.0) + kp * (x.powf(a1 + 1.0) - d1.powf(a1 + 1.0)) / (a1 + 1.0)
    }
}

/// Nonlinear PD gains of one axis.
///
/// Units depend on where the law is applied: for the task-space NCT, kp [m^(1−a1)/s²] and
/// kd [(m/s)^(1−a2)/s] multiply Me (an acceleration law); for the joint-space NPD they are
/// torques per rad^a1 and per (rad/s)^a2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NpdAxis {
    /// Proportional coefficient kp.
    pub kp: f64,
    /// Derivative coefficient kd.
    pub kd: f64,
    /// Linear zone of the position error d1 (> 0), in the error's unit.
    pub d1: f64,
    /// Linear zone of the error rate d2 (> 0), in the rate's unit.
    pub d2: f64,
    /// Position exponent a1 ∈ [0.5, 1].
    pub a1: f64,
    /// Rate exponent a2 ∈ [1, 1.5].
    pub a2: f64,
}

/// Why gains were rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("gain `{field}` {reason}")]
pub struct GainError {
    /// Name of the gain, e.g. `kp[1]` or `a1`.
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

/// Allowed range of each NPD gain: `(name, min, max)`, inclusive. The gains are positive: a zero
/// kp or kd (an empty field read as 0, say) cannot be meant.
pub const NPD_BOUNDS: [(&str, f64, f64); 6] = [
    ("kp", 1e-3, 1e9),
    ("kd", 1e-3, 1e7),
    ("d1", 1e-9, 1.0),
    ("d2", 1e-9, 100.0),
    ("a1", 0.5, 1.0),
    ("a2", 1.0, 1.5),
];

pub(crate) fn check_range(field: String, value: f64, min: f64, max: f64) -> Result<(), GainError> {
    if !value.is_finite() {
        return Err(GainError {
            field,
            reason: format!("must be finite, got {value}"),
        });
    }
    if value < min || value > max {
        return Err(GainError {
            field,
            reason: format!("must be within [{min}, {max}], got {value}"),
        });
    }
    Ok(())
}

impl NpdAxis {
    /// The linear PD with these gains (a1 = a2 = 1; d1, d2 then have no effect).
    pub fn linear(kp: f64, kd: f64) -> Self {
        Self {
            kp,
            kd,
            d1: 1.0,
            d2: 1.0,
            a1: 1.0,
            a2: 1.0,
        }
    }

    /// The paper's NCT parameters 1.
    pub const PAPER_1: Self = Self {
        kp: 2400.0,
        kd: 240.0,
        d1: 3e-4,
        d2: 3e-3,
        a1: 0.7,
        a2: 1.1,
    };
    /// The paper's NCT parameters 2 (kp·d1^(a1−1) ≈ 20000, kd·d2^(a2−1) ≈ 150).
    pub const PAPER_2: Self = Self {
        kp: 1755.0,
        kd: 268.0,
        d1: 3e-4,
        d2: 3e-3,
        a1: 0.7,
        a2: 1.1,
    };

    /// Check each gain against [`NPD_BOUNDS`]; `axis` labels the error (e.g. `[0]`).
    pub fn validate(&self, axis: &str) -> Result<(), GainError> {
        let values = [self.kp, self.kd, self.d1, self.d2, self.a1, self.a2];
        for ((name, min, max), value) in NPD_BOUNDS.iter().zip(values) {
            check_range(format!("{name}{axis}"), value, *min, *max)?;
        }
        Ok(())
    }

    /// kp·fun(e, a1, d1) + kd·fun(ė, a2, d2).
    pub fn control(&self, e: f64, e_rate: f64) -> f64 {
        self.kp * fun(e, self.a1, self.d1) + self.kd * fun(e_rate, self.a2, self.d2)
    }

    /// The stiffness kp(e).
    pub fn stiffness(&self, e: f64) -> f64 {
        gain(self.kp, e, self.a1, self.d1)
    }

    /// The damping kd(ė).
    pub fn damping(&self, e_rate: f64) -> f64 {
        gain(self.kd, e_rate, self.a2, self.d2)
    }

    /// The small-error (linear-zone) gains (kp·d1^(a1−1), kd·d2^(a2−1)).
    pub fn small_error_gains(&self) -> (f64, f64) {
        (self.stiffness(0.0), self.damping(0.0))
    }

    /// This axis' share of V: ½ė² + ∫₀^e ξ·kp(ξ) dξ.
    pub fn lyapunov(&self, e: f64, e_rate: f64) -> f64 {
        0.5 * e_rate * e_rate + potential(self.kp, e, self.a1, self.d1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fun_is_continuous_at_plus_and_minus_d() {
        for (a, d) in [(0.7, 3e-4), (1.1, 3e-3), (0.5, 1.0), (1.5, 0.2)] {
            for side in [1.0, -1.0] {
                let x = side * d;
                let inside = fun(x * (1.0 - 1e-12), a, d);
                let outside = fun(x * (1.0 + 1e-12), a, d);
                assert!(
                    (inside - outside).abs() < 1e-9 * x.abs().powf(a),
                    "a={a} d={d} {inside} {outside}"
                );
                assert!((fun(x, a, d) - side * d.powf(a)).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn a_equal_one_is_exactly_linear_pd() {
        let axis = NpdAxis {
            kp: 2400.0,
            kd: 240.0,
            d1: 3e-4,
            d2: 3e-3,
            a1: 1.0,
            a2: 1.0,
        };
        for &(e, ed) in &[(1e-6, -2e-5), (0.01, 0.3), (-0.2, 5.0), (3e-4, 3e-3)] {
            assert_eq!(axis.control(e, ed), 2400.0 * e + 240.0 * ed);
        }
    }

    #[test]
    fn parameters_2_match_the_linear_gains_of_ct() {
        let (kp, kd) = NpdAxis::PAPER_2.small_error_gains();
        assert!((kp / 20000.0 - 1.0).abs() < 1e-3, "kp·d1^(a1−1) = {kp}");
        assert!((kd / 150.0 - 1.0).abs() < 1e-3, "kd·d2^(a2−1) = {kd}");
    }

    #[test]
    fn potential_is_the_integral_of_the_spring_force() {
        let axis = NpdAxis::PAPER_1;
        for &e in &[1e-4, 3e-4, 1e-3, -5e-3, 0.02] {
            // Midpoint rule on ξ·kp(ξ) = kp·fun(ξ).
            let n = 200_000;
            let h = e / n as f64;
            let integral: f64 = (0..n)
                .map(|k| axis.kp * fun((k as f64 + 0.5) * h, axis.a1, axis.d1) * h)
                .sum();
            let closed = potential(axis.kp, e, axis.a1, axis.d1);
            assert!(
                (integral - closed).abs() < 1e-6 * closed,
                "e={e}: {integral} vs {closed}"
            );
        }
    }

    #[test]
    fn out_of_range_gains_are_named() {
        let mut axis = NpdAxis::PAPER_1;
        axis.a1 = 1.2;
        assert_eq!(axis.validate("[1]").unwrap_err().field, "a1[1]");
        axis = NpdAxis::PAPER_1;
        axis.kd = f64::NAN;
        assert_eq!(axis.validate("").unwrap_err().field, "kd");
        assert!(NpdAxis::PAPER_1.validate("").is_ok());
    }
}
