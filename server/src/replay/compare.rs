//! A run's tracking and torque figures, whole and per trajectory segment: what a what-if puts
//! beside the recorded run. The same figures as a run's summary ([`Accumulator`]: RMS and
//! largest error over the running cycles, peak torques over all).

use std::collections::BTreeMap;

use serde::Serialize;
use trident_runtime::Sample;

use crate::recording::Accumulator;

/// One trajectory's share of a run.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SegmentFigures {
    /// The trajectory version.
    pub trajectory_version: u64,
    /// Cycles on it.
    pub cycles: u64,
    /// RMS tracking error per axis over its running cycles [m].
    pub rms_error_m: [f64; 2],
    /// Largest tracking error per axis [m].
    pub max_error_m: [f64; 2],
    /// Largest |torque| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
}

/// A run's figures.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct RunFigures {
    /// Cycles.
    pub cycles: u64,
    /// RMS tracking error per axis over the running cycles [m].
    pub rms_error_m: [f64; 2],
    /// Largest tracking error per axis over the running cycles [m].
    pub max_error_m: [f64; 2],
    /// Largest |torque| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// The same per trajectory, in version order.
    pub segments: Vec<SegmentFigures>,
    /// The mode of the last cycle.
    pub final_mode: String,
    /// The fault latched at the end, if any.
    pub fault: Option<String>,
}

/// The figures of `samples`.
pub fn figures(samples: &[Sample]) -> RunFigures {
    let first_t = samples.first().map_or(0.0, |s| s.time_s);
    let mut whole = Accumulator::starting_at(first_t);
    let mut segments: BTreeMap<u64, (u64, Accumulator)> = BTreeMap::new();
    for s in samples {
        whole.add(s);
        let (n, acc) = segments
            .entry(s.trajectory_version)
            .or_insert_with(|| (0, Accumulator::starting_at(s.time_s)));
        *n += 1;
        acc.add(s);
    }
    let summary = whole.summary();
    let last = samples.last();
    RunFigures {
        cycles: samples.len() as u64,
        rms_error_m: summary.rms_error_m,
        max_error_m: summary.max_error_m,
        peak_torque_nm: summary.peak_torque_nm,
        segments: segments
            .into_iter()
            .map(|(version, (cycles, acc))| {
                let s = acc.summary();
                SegmentFigures {
                    trajectory_version: version,
                    cycles,
                    rms_error_m: s.rms_error_m,
                    max_error_m: s.max_error_m,
                    peak_torque_nm: s.peak_torque_nm,
                }
            })
            .collect(),
        final_mode: last.map_or("none", |s| s.mode.name()).into(),
        fault: last
            .filter(|s| s.fault != trident_runtime::FaultKind::None)
            .map(|s| s.fault.name().into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};
    use trident_runtime::Mode;

    #[test]
    fn figures_split_by_trajectory_and_count_running_cycles_only() {
        let sample = |v: u64, mode: Mode, e: f64, tau: f64| Sample {
            trajectory_version: v,
            mode,
            error_m: Vector2::new(e, -e),
            torque_nm: Vector3::new(tau, 0.0, -2.0 * tau),
            ..Sample::default()
        };
        let samples = [
            sample(1, Mode::Running, 3e-3, 1.0),
            sample(1, Mode::Running, 4e-3, -2.0),
            sample(2, Mode::Running, 0.0, 0.5),
            sample(2, Mode::Stopping, 1.0, 0.0),
        ];
        let f = figures(&samples);
        assert_eq!(f.cycles, 4);
        let rms = ((9e-6 + 16e-6) / 3.0f64).sqrt();
        assert!((f.rms_error_m[0] - rms).abs() < 1e-15);
        assert_eq!(f.max_error_m, [4e-3, 4e-3]);
        assert_eq!(f.peak_torque_nm, [2.0, 0.0, 4.0]);
        assert_eq!(f.segments.len(), 2);
        assert_eq!(f.segments[0].rms_error_m[0], (12.5e-6f64).sqrt());
        assert_eq!(f.segments[1].cycles, 2);
        assert_eq!(f.final_mode, "stopping");
    }
}
