//! The workspace outline: where the end-effector can go while keeping the singularity margins,
//! as a closed polygon for drawing (dashboard, snapshots, the rerun viewer).

use nalgebra::Vector2;

use crate::kinematics::{Mechanism, SingularityMargins};
use crate::robot::RobotModel;

/// Rays the outline is sampled on.
pub const OUTLINE_RAYS: usize = 180;

/// Points on the boundary of the region that keeps `margins`, on [`OUTLINE_RAYS`] rays from
/// `centre` [m]. The region need not be convex: each ray marches out in 2 mm steps to the first
/// point that fails, then bisects to 0.01 µm.
pub fn outline(
    mechanism: &Mechanism,
    margins: &SingularityMargins,
    centre: Vector2<f64>,
) -> Vec<[f64; 2]> {
    const STEP_M: f64 = 0.002;
    const REACH_M: f64 = 0.6;
    (0..OUTLINE_RAYS)
        .map(|k| {
            let angle = std::f64::consts::TAU * k as f64 / OUTLINE_RAYS as f64;
            let dir = Vector2::new(angle.cos(), angle.sin());
            let (mut inside, mut outside) = (0.0, REACH_M);
            let mut r = 0.0;
            while r < REACH_M {
                if !mechanism.contains_with_margins(&(centre + dir * (r + STEP_M)), margins) {
                    outside = r + STEP_M;
                    break;
                }
                r += STEP_M;
                inside = r;
            }
            for _ in 0..20 {
                let mid = (inside + outside) / 2.0;
                if mechanism.contains_with_margins(&(centre + dir * mid), margins) {
                    inside = mid;
                } else {
                    outside = mid;
                }
            }
            let p = centre + dir * inside;
            [p.x, p.y]
        })
        .collect()
}

impl RobotModel {
    /// The outline of the region that keeps this model's margins, seen from its home.
    pub fn workspace_outline(&self) -> Vec<[f64; 2]> {
        outline(&self.dynamics.mechanism, &self.margins, self.home_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RobotDescription;

    #[test]
    fn every_outline_point_is_on_the_boundary() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let points = model.workspace_outline();
        assert_eq!(points.len(), OUTLINE_RAYS);
        let mechanism = &model.dynamics.mechanism;
        for p in &points {
            let p = Vector2::from(*p);
            let dir = (p - model.home_m).normalize();
            assert!(mechanism.contains_with_margins(&p, &model.margins));
            assert!(!mechanism.contains_with_margins(&(p + dir * 1e-6), &model.margins));
        }
    }
}
