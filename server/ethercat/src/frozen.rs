//! [`FrozenInputs`]: a drive whose inputs stopped changing while its torque target moved.
//!
//! A drive whose application hangs may leave its slave controller answering with the last
//! inputs: the working counter is right, the statusword says "operation enabled", and the
//! position stands still, so the master sees a robot that does not move however hard it is
//! pushed. In cyclic synchronous torque a live drive's torque actual (a measured current)
//! follows its target within a cycle or two and is never bit-for-bit constant while the target
//! changes; inputs identical for [`FROZEN_CYCLES`] exchanges while the target moved by more
//! than [`FROZEN_TARGET_SPAN_PERMILLE`] mean the inputs are frozen. A robot at rest under a
//! constant target is not flagged.

use crate::pdo::TX_BYTES;

/// Exchanges with identical inputs that make an axis frozen (10 ms at 2 ms).
pub const FROZEN_CYCLES: u8 = 5;
/// How far the target torque must have moved meanwhile [per-mille of rated].
pub const FROZEN_TARGET_SPAN_PERMILLE: i16 = 10;

/// Per bus position: the inputs last seen, how many exchanges they stayed, and the span of
/// the target torque meanwhile.
#[derive(Debug, Clone)]
pub struct FrozenInputs {
    previous: [[u8; TX_BYTES]; 3],
    unchanged: [u8; 3],
    target_span: [(i16, i16); 3],
}

impl Default for FrozenInputs {
    fn default() -> Self {
        Self {
            previous: [[0; TX_BYTES]; 3],
            unchanged: [0; 3],
            target_span: [(0, 0); 3],
        }
    }
}

impl FrozenInputs {
    /// One exchange of the drive at `position`: its `inputs`, and the `target_permille` that
    /// went out with it while it was `enabled`. True: the drive's inputs are frozen.
    pub fn update(
        &mut self,
        position: usize,
        inputs: &[u8; TX_BYTES],
        target_permille: i16,
        enabled: bool,
    ) -> bool {
        if !enabled || *inputs != self.previous[position] {
            self.previous[position] = *inputs;
            self.unchanged[position] = 0;
            self.target_span[position] = (target_permille, target_permille);
            return false;
        }
        let (lo, hi) = &mut self.target_span[position];
        *lo = (*lo).min(target_permille);
        *hi = (*hi).max(target_permille);
        self.unchanged[position] = self.unchanged[position].saturating_add(1);
        self.unchanged[position] >= FROZEN_CYCLES
            && hi.saturating_sub(*lo) > FROZEN_TARGET_SPAN_PERMILLE
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_that_stand_still_under_a_moving_target_are_frozen() {
        let mut w = FrozenInputs::default();
        let inputs = [7u8; TX_BYTES];
        let frozen: Vec<bool> = (0..8)
            .map(|k| w.update(1, &inputs, 100 + 5 * k, true))
            .collect();
        // The first exchange only records; five more identical ones with the target 25 ‰ on.
        assert_eq!(
            frozen,
            [false, false, false, false, false, true, true, true]
        );
    }

    #[test]
    fn a_robot_at_rest_under_a_constant_target_is_not_frozen() {
        let mut w = FrozenInputs::default();
        let inputs = [7u8; TX_BYTES];
        assert!((0..100).all(|_| !w.update(0, &inputs, 300, true)));
        // Nor one whose target wanders less than the span.
        assert!((0..100).all(|k| !w.update(0, &inputs, 300 + (k % 2) as i16 * 5, true)));
    }

    #[test]
    fn changing_inputs_or_a_disabled_axis_start_over() {
        let mut w = FrozenInputs::default();
        let mut inputs = [7u8; TX_BYTES];
        for k in 0..20 {
            inputs[0] = (k % 2) as u8;
            assert!(!w.update(2, &inputs, 20 * k, true));
        }
        assert!((0..20).all(|k| !w.update(2, &[1; TX_BYTES], 20 * k, false)));
    }
}
