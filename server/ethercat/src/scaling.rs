//! Drive units to joint units: encoder increments through the gear to joint radians, per-mille
//! of rated motor torque to joint N·m, with the axis's direction and zero offset.

use std::f64::consts::{PI, TAU};

/// A drive's 32-bit position counter, unwrapped: the counter rolls over from 2³¹ − 1 to −2³¹
/// (after 2¹⁵ motor turns at 2¹⁷ counts each), and unless 2³² counts are whole joint turns the
/// angle computed from it would jump there. Each read adds the wrapped difference from the
/// last one (a drive moves far less than 2³¹ counts between two reads).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct CountUnwrap {
    last: Option<i32>,
    total: i64,
}

impl CountUnwrap {
    /// The count read now, unwrapped.
    pub fn update(&mut self, counts: i32) -> i64 {
        self.total = match self.last {
            None => i64::from(counts),
            Some(last) => self.total + i64::from(counts.wrapping_sub(last)),
        };
        self.last = Some(counts);
        self.total
    }
}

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
        self.angle_rad_of(i64::from(counts))
    }

    /// [`angle_rad`](Self::angle_rad) of a count past the 32-bit range (see [`CountUnwrap`]).
    pub fn angle_rad_of(&self, counts: i64) -> f64 {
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

    /// The joint angle jumped where the drive's 32-bit position counter rolled over.
    #[test]
    fn regression_the_angle_jumped_where_the_position_counter_wrapped() {
        let axis = AxisScaling {
            counts_per_revolution: 131_072.0 * 3.0,
            gear_ratio: 10.0,
            rated_torque_nm: 1.0,
            direction: 1.0,
            zero_offset_rad: 0.0,
        };
        let mut unwrap = CountUnwrap::default();
        let mut previous: Option<f64> = None;
        let mut counts = i32::MAX - 5_000;
        for _ in 0..10 {
            let angle = axis.angle_rad_of(unwrap.update(counts));
            if let Some(p) = previous {
                let step = (angle - p + PI).rem_euclid(TAU) - PI;
                assert!(
                    (step - 1_000.0 * axis.rad_per_count()).abs() < 1e-9,
                    "{step}"
                );
            }
            previous = Some(angle);
            counts = counts.wrapping_add(1_000);
        }
        // Without unwrapping, the step across the wrap is not one of 1000 counts.
        let across = axis.angle_rad(i32::MIN + 500) - axis.angle_rad(i32::MAX - 499);
        let across = (across + PI).rem_euclid(TAU) - PI;
        assert!(
            (across - 1_000.0 * axis.rad_per_count()).abs() > 1e-3,
            "{across}"
        );
    }
}
