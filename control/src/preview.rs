//! A motion's preview before it is loaded: sampled points, duration, peak speed and the
//! feed-forward torque along it (CT with the measured state on the reference), for the operator
//! to judge it and for the API's dry run.

use serde::Serialize;

use crate::controller::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains,
};
use crate::robot::RobotModel;
use crate::state::{MeasuredState, Reference};
use crate::trajectory::{LinePath, Trajectory};

/// Sampling step of the preview [s] (the default control period).
pub const PREVIEW_STEP_S: f64 = 0.002;
/// Points kept for drawing, at most (plus the end point).
pub const PREVIEW_POINTS: usize = 400;

/// What a preview found.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Preview {
    /// Approach plus path [s].
    pub duration_s: f64,
    /// The approach move's share [s] (0 without one).
    pub approach_s: f64,
    /// The path's start [m].
    pub start_m: [f64; 2],
    /// The path's end [m].
    pub end_m: [f64; 2],
    /// Highest reference speed [m/s].
    pub peak_speed_m_s: f64,
    /// Highest feed-forward torque per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// The robot's torque limit [N·m].
    pub torque_limit_nm: f64,
    /// Points along approach and path, evenly in time [m].
    pub points_m: Vec<[f64; 2]>,
}

/// Preview `trajectory` after `approach` (if any) on `model`.
pub fn preview(
    model: &RobotModel,
    trajectory: &Trajectory,
    approach: Option<&LinePath>,
) -> Preview {
    let approach_s = approach.map_or(0.0, |a| a.duration_s());
    let duration_s = approach_s + trajectory.duration_s();
    let sample = |t: f64| -> Reference {
        match approach {
            Some(a) if t < approach_s => a.sample(t),
            _ => trajectory.sample(t - approach_s),
        }
    };
    let mut controller = Controller::new(model, ControllerConfig::new(ControllerGains::CT_PAPER))
        .expect("the paper's CT gains are valid");
    let mut out = ControlOutput::default();
    let mut peak_torque_nm = [0.0f64; 3];
    let mut peak_speed_m_s = 0.0f64;
    let n = (duration_s / PREVIEW_STEP_S).ceil() as usize + 1;
    let stride = n.div_ceil(PREVIEW_POINTS).max(1);
    let mut points_m = Vec::with_capacity(n / stride + 2);
    for k in 0..n {
        let r = sample((k as f64 * PREVIEW_STEP_S).min(duration_s));
        peak_speed_m_s = peak_speed_m_s.max(r.velocity_m_s.norm());
        let input = ControlInput {
            reference: r,
            measured: MeasuredState {
                position_m: r.position_m,
                velocity_m_s: r.velocity_m_s,
            },
        };
        controller.update(&input, &mut out);
        for i in 0..3 {
            peak_torque_nm[i] = peak_torque_nm[i].max(out.torque_nm[i].abs());
        }
        if k % stride == 0 || k + 1 == n {
            points_m.push([r.position_m.x, r.position_m.y]);
        }
    }
    let (start, end) = (trajectory.start_m(), trajectory.end_m());
    Preview {
        duration_s,
        approach_s,
        start_m: [start.x, start.y],
        end_m: [end.x, end.y],
        peak_speed_m_s,
        peak_torque_nm,
        torque_limit_nm: model.torque_limit_nm,
        points_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RobotDescription;
    use crate::trajectory::CirclePath;
    use nalgebra::Vector2;

    #[test]
    fn the_preview_covers_approach_and_path() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let circle = Trajectory::Circle(CirclePath::paper());
        let approach = LinePath::new(
            model.home_m,
            circle.start_m(),
            &crate::trajectory::MotionLimits::PAPER,
        )
        .unwrap();
        let p = preview(&model, &circle, Some(&approach));
        assert!((p.duration_s - approach.duration_s() - circle.duration_s()).abs() < 1e-12);
        assert_eq!(p.points_m[0], [model.home_m.x, model.home_m.y]);
        let last = Vector2::from(*p.points_m.last().unwrap());
        assert!((last - circle.end_m()).norm() < 1e-9);
        assert!(p.points_m.len() <= PREVIEW_POINTS + 2);
        assert!(
            p.peak_torque_nm
                .iter()
                .all(|t| *t > 0.0 && *t < p.torque_limit_nm)
        );
        assert!(p.peak_speed_m_s > 0.0);
    }
}
