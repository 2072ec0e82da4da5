//! How joint rates are filtered when the loop differences the encoders: chosen from their
//! resolution at start-up.
//!
//! Differenced encoder angles move in steps of one count per period: with 2048 counts per
//! motor revolution and a 10:1 gear at 2 ms that is 0.15 rad/s at the joint, and NCT's
//! derivative action turns each step into a torque step (a slow jog fell into a ±30 N·m
//! cycle-by-cycle oscillation and a torque-limit fault against such drives). Unless
//! `runtime.velocity_cutoff_hz` says otherwise, a rate quantum above
//! [`TARGET_RATE_QUANTUM_RAD_S`] gets a first-order low-pass whose time constant spreads one
//! count over enough periods to bring it down to that, but never slower than
//! [`MIN_AUTO_CUTOFF_HZ`]: the lag NCT's damping tolerates (with the paper's gains a 20 Hz
//! filter let a slow move run into a following-error fault, 40 Hz tracked it and halved the
//! torque steps of raw differences). The start-up details say so, and warn when even that
//! leaves the rates coarse (then an encoder of more counts, or the drive's own velocity, is the
//! remedy).

use crate::DriveInfo;

/// The joint-rate step the loop aims for after filtering [rad/s].
pub const TARGET_RATE_QUANTUM_RAD_S: f64 = 0.02;

/// The slowest automatic cut-off [Hz] (about 4 ms of time constant).
pub const MIN_AUTO_CUTOFF_HZ: f64 = 40.0;

/// The filter chosen, and what to tell the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityFilter {
    /// The low-pass cut-off on differenced rates [Hz]; `None`: raw differences.
    pub cutoff_hz: Option<f64>,
    /// A start-up line, when the choice is worth one.
    pub note: Option<String>,
}

/// The filter for differenced rates: `configured` (`runtime.velocity_cutoff_hz`; `Some(0)`
/// turns filtering off), else from the drive's resolution at `period_s`.
pub fn choose(configured: Option<f64>, period_s: f64, info: &DriveInfo) -> VelocityFilter {
    let quantum = info
        .joint_rad_per_count
        .map(|r| r.iter().fold(0.0f64, |m, v| m.max(v.abs())) / period_s)
        .filter(|q| q.is_finite() && *q > 0.0);
    let coarse = quantum.filter(|q| *q > TARGET_RATE_QUANTUM_RAD_S && !info.rate_feedback);
    match (configured, coarse) {
        (Some(hz), _) if hz > 0.0 => VelocityFilter {
            cutoff_hz: Some(hz),
            note: None,
        },
        (Some(_), Some(q)) => VelocityFilter {
            cutoff_hz: None,
            note: Some(format!(
                "warning: joint rates are raw encoder differences (runtime.velocity_cutoff_hz = 0) \
                 with a quantum of {q:.3} rad/s at the joints (one count per period): expect \
                 torque noise from the controller's damping"
            )),
        },
        (None, Some(q)) => {
            let tau_s = period_s * q / TARGET_RATE_QUANTUM_RAD_S;
            let hz = (1.0 / (std::f64::consts::TAU * tau_s)).max(MIN_AUTO_CUTOFF_HZ);
            let left = q * (std::f64::consts::TAU * hz * period_s).min(1.0);
            let still = if left > TARGET_RATE_QUANTUM_RAD_S * 1.01 {
                format!(
                    "; warning: still {left:.3} rad/s per count after it: an encoder of more \
                     counts, or the drive's own velocity (drive.use_velocity_actual), would do better"
                )
            } else {
                String::new()
            };
            VelocityFilter {
                cutoff_hz: Some(hz),
                note: Some(format!(
                    "coarse encoders: a velocity quantum of {q:.3} rad/s at the joints (one count \
                     per period), so joint rates are low-pass filtered at {hz:.1} Hz \
                     (runtime.velocity_cutoff_hz sets it, 0 turns it off){still}"
                )),
            }
        }
        _ => VelocityFilter {
            cutoff_hz: None,
            note: None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(counts_per_joint_rev: f64, rate_feedback: bool) -> DriveInfo {
        DriveInfo {
            name: "test".into(),
            torque_limit_nm: 10.0,
            rate_feedback,
            kind: "test",
            joint_rad_per_count: Some([std::f64::consts::TAU / counts_per_joint_rev; 3]),
            reset_settle_s: 0.0,
            details: vec![],
        }
    }

    #[test]
    fn fine_encoders_and_drives_that_report_rates_are_left_alone() {
        assert_eq!(
            choose(None, 0.002, &info(1_048_576.0, false)).cutoff_hz,
            None
        );
        assert_eq!(choose(None, 0.002, &info(20_480.0, true)).cutoff_hz, None);
    }

    #[test]
    fn coarse_encoders_get_a_filter_that_brings_the_quantum_down() {
        // A little coarse: 0.031 rad/s per count at 2 ms; a 51 Hz filter brings it to 0.02.
        let f = choose(None, 0.002, &info(100_000.0, false));
        let hz = f.cutoff_hz.unwrap();
        assert!((50.0..52.0).contains(&hz), "{hz}");
        let note = f.note.unwrap();
        assert!(note.contains("low-pass filtered at 50.7 Hz"), "{note}");
        assert!(!note.contains("warning"), "{note}");
        // 2048 counts per motor revolution, 10:1: 0.153 rad/s per count; the cut-off stops at
        // its floor, and says the rates stay coarse.
        let f = choose(None, 0.002, &info(20_480.0, false));
        assert_eq!(f.cutoff_hz, Some(MIN_AUTO_CUTOFF_HZ));
        assert!(f.note.unwrap().contains("warning: still"));
    }

    #[test]
    fn the_configuration_wins_and_zero_turns_it_off_with_a_warning() {
        let coarse = info(20_480.0, false);
        assert_eq!(choose(Some(50.0), 0.002, &coarse).cutoff_hz, Some(50.0));
        let off = choose(Some(0.0), 0.002, &coarse);
        assert_eq!(off.cutoff_hz, None);
        assert!(off.note.unwrap().starts_with("warning"));
    }
}
