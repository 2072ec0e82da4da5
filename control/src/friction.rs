//! Active-joint friction: Coulomb + viscous with a smooth sign for compensation, and the
//! Stribeck model for simulated plants (nct.md section 2).
//!
//! The passive joints carry no friction. Both models use a smooth sign tanh(θ̇/ε): for the
//! controller it avoids chattering on noisy velocity estimates, for the plant it stands in for
//! the discontinuous sign, which a fixed-step integrator cannot resolve without event detection.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// sgn(v) smoothed over a width ε: tanh(v/ε), or the plain sign for ε = 0.
pub fn smooth_sign(v: f64, smoothing: f64) -> f64 {
    if smoothing > 0.0 {
        (v / smoothing).tanh()
    } else if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Coulomb + viscous friction per active joint: fa,i = fc,i·sgnε(θ̇i) + fv,i·θ̇i.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointFriction {
    /// Coulomb level fc per joint [N·m].
    pub coulomb_nm: [f64; 3],
    /// Viscous coefficient fv per joint [N·m·s/rad].
    pub viscous_nm_s_per_rad: [f64; 3],
    /// Smooth-sign width ε [rad/s].
    pub sign_smoothing_rad_s: f64,
}

impl JointFriction {
    /// No friction at all.
    pub const NONE: Self = Self {
        coulomb_nm: [0.0; 3],
        viscous_nm_s_per_rad: [0.0; 3],
        sign_smoothing_rad_s: 0.01,
    };

    /// Friction torques at joint rates `rates` [rad/s] → [N·m].
    pub fn torque(&self, rates: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            self.coulomb_nm[i] * smooth_sign(rates[i], self.sign_smoothing_rad_s)
                + self.viscous_nm_s_per_rad[i] * rates[i]
        })
    }
}

/// Stribeck friction for plants: (fc + (fs − fc)·exp(−(θ̇/vs)²))·sgnε(θ̇) + fv·θ̇.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StribeckFriction {
    /// Coulomb level fc [N·m].
    pub coulomb_nm: f64,
    /// Static (breakaway) level fs ≥ fc [N·m].
    pub static_nm: f64,
    /// Stribeck velocity vs [rad/s].
    pub stribeck_velocity_rad_s: f64,
    /// Viscous coefficient fv [N·m·s/rad].
    pub viscous_nm_s_per_rad: f64,
    /// Smooth-sign width ε [rad/s]; small compared to vs.
    pub sign_smoothing_rad_s: f64,
}

impl StribeckFriction {
    /// Friction torques at joint rates [rad/s] → [N·m] (same model on each joint).
    pub fn torque(&self, rates: &Vector3<f64>) -> Vector3<f64> {
        rates.map(|v| {
            let level = self.coulomb_nm
                + (self.static_nm - self.coulomb_nm)
                    * (-(v / self.stribeck_velocity_rad_s).powi(2)).exp();
            level * smooth_sign(v, self.sign_smoothing_rad_s) + self.viscous_nm_s_per_rad * v
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_sign_approaches_sign() {
        assert_eq!(smooth_sign(0.0, 0.01), 0.0);
        assert!((smooth_sign(1.0, 0.01) - 1.0).abs() < 1e-12);
        assert_eq!(smooth_sign(-2.0, 0.0), -1.0);
    }

    #[test]
    fn stribeck_peaks_near_zero_and_tends_to_coulomb_plus_viscous() {
        let f = StribeckFriction {
            coulomb_nm: 1.6,
            static_nm: 3.2,
            stribeck_velocity_rad_s: 0.02,
            viscous_nm_s_per_rad: 0.7,
            sign_smoothing_rad_s: 0.001,
        };
        let near = f.torque(&Vector3::repeat(0.005))[0];
        assert!(near > 2.5, "{near}");
        let fast = f.torque(&Vector3::repeat(-2.0))[0];
        assert!((fast - (-1.6 - 1.4)).abs() < 1e-9, "{fast}");
    }

    #[test]
    fn coulomb_viscous_is_odd() {
        let f = JointFriction {
            coulomb_nm: [1.0, 2.0, 3.0],
            viscous_nm_s_per_rad: [1.0; 3],
            sign_smoothing_rad_s: 0.01,
        };
        let r = Vector3::new(0.3, -0.2, 1.0);
        assert!((f.torque(&r) + f.torque(&(-r))).norm() < 1e-15);
    }
}
