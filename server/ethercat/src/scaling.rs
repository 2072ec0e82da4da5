//! Drive units to joint units: encoder increments through the gear to joint radians, per-mille
//! of rated motor torque to joint N·m, with the axis's direction and zero offset.

use std::f64::consts::{PI, TAU};

/// One axis's conversion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScaling {
    /// Encoder increments per motor revolution.
    pub counts_per_revolution: f64,
    /// Motor revolutions per joint revolution.
    pub gear_ratio: f64,
    /// Motor rated torque (0x6076) [N·m].
    pub rated_torque_nm: f64,
    /// +1 or −1.
    pub direction: f64,
    /// Joint angle at count 0 [rad].
    pub zero_offset_rad: f64,
}

impl AxisScaling {
    /// Joint radians per increment, signed.
    pub fn rad_per_count(&self) -> f64 {
        self.direction * TAU / (self.counts_per_revolution * self.gear_ratio)
    }

    /// Joint N·m per per-mille, signed.
    pub fn nm_per_permille(&self) -> f64 {
        self.direction * self.rated_torque_nm * self.gear_ratio / 1000.0
    }

    /// The absolute joint angle, wrapped to (−π, π] as the robot measures it [rad].
    pub fn angle_rad(&self, counts: i32) -> f64 {
        let a = self.zero_offset_rad + counts as f64 * self.rad_per_count();
        let wrapped = (a + PI).rem_euclid(TAU) - PI;
        if wrapped <= -PI {
            wrapped + TAU
        } else {
            wrapped
        }
    }

    /// Joint rate [rad/s] from increments per second.
    pub fn rate_rad_s(&self, counts_per_s: i32) -> f64 {
        counts_per_s as f64 * self.rad_per_count()
    }

    /// Joint torque [N·m] from per-mille of rated torque.
    pub fn torque_nm(&self, permille: i16) -> f64 {
        permille as f64 * self.nm_per_permille()
    }

    /// The target torque for `torque_nm` at the joint, rounded and saturated to the i16 range
    /// (non-finite: 0) [per mille].
    pub fn target_torque(&self, torque_nm: f64) -> i16 {
        let permille = torque_nm / self.nm_per_permille();
        if permille.is_finite() {
            permille.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis(direction: f64) -> AxisScaling {
        AxisScaling {
            counts_per_revolution: 131_072.0,
            gear_ratio: 50.0,
            rated_torque_nm: 0.64,
            direction,
            zero_offset_rad: 1.0,
        }
    }

    #[test]
    fn units_convert_through_the_gear_with_direction_and_offset() {
        let a = axis(-1.0);
        // A quarter joint turn the negative way is +1 638 400 counts.
        assert!((a.angle_rad(1_638_400) - (1.0 - PI / 2.0)).abs() < 1e-12);
        assert!((a.torque_nm(1000) + 32.0).abs() < 1e-12);
        assert_eq!(a.target_torque(-16.0), 500);
        assert_eq!(a.target_torque(f64::NAN), 0);
        assert_eq!(a.target_torque(1e9), i16::MIN);
        // Angles wrap to (−π, π].
        let b = axis(1.0);
        let half_turn = 3_276_800;
        assert!(b.angle_rad(half_turn) < 0.0 && b.angle_rad(half_turn) > -PI);
    }

    #[test]
    fn torque_round_trips_within_half_a_step() {
        let a = axis(1.0);
        let mut t = -30.0;
        while t <= 30.0 {
            let back = a.torque_nm(a.target_torque(t));
            assert!((back - t).abs() <= a.nm_per_permille().abs() / 2.0 + 1e-12);
            t += 0.0137;
        }
    }
}
