//! `/trident/scene`: the mechanism as `foxglove.SceneUpdate` entities in the plane z = 0 of
//! frame [`super::FRAME_ID`], metres.
//!
//! Every cycle: `chains` (base → passive joint → end-effector for each chain, from the measured
//! joint angles, so the chains show what the encoders say; the end-effector at the estimate)
//! and `reference` (the desired position). When they change: `layout` (the bases and the
//! workspace outline) and `path` (the desired path of the trajectory in use). Entities have no
//! lifetime: each replaces the one of the same id, so the static ones are sent only when they
//! change (and to a client that subscribes later).

use foxglove::messages::{
    Color, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive,
    Vector3, line_primitive,
};
use trident_control::Mechanism;

use super::{FRAME_ID, timestamp};
use crate::run_row::RunRow;

/// A colour from its red, green, blue and alpha (opacity) channels, each from 0 to 1.
const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

const CHAIN: Color = rgba(0.16, 0.38, 0.70, 1.0);
const END_EFFECTOR: Color = rgba(0.10, 0.10, 0.12, 1.0);
const REFERENCE: Color = rgba(0.84, 0.15, 0.16, 0.9);
const OUTLINE: Color = rgba(0.45, 0.45, 0.50, 0.8);
const PATH: Color = rgba(0.84, 0.15, 0.16, 0.5);

fn p3(p: [f64; 2]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: 0.0,
    }
}

fn sphere(at: [f64; 2], diameter_m: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(Pose {
            position: Some(Vector3 {
                x: at[0],
                y: at[1],
                z: 0.0,
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        size: Some(Vector3 {
            x: diameter_m,
            y: diameter_m,
            z: diameter_m,
        }),
        color: Some(color),
    }
}

fn line(
    kind: line_primitive::Type,
    points: &[[f64; 2]],
    thickness_m: f64,
    color: Color,
) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: None,
        thickness: thickness_m,
        scale_invariant: false,
        points: points.iter().copied().map(p3).collect(),
        color: Some(color),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn entity(id: &str, log_time_ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(log_time_ns)),
        frame_id: FRAME_ID.into(),
        id: id.into(),
        ..SceneEntity::default()
    }
}

/// Builds the scene's updates for one mechanism.
#[derive(Debug, Clone)]
pub struct SceneBuilder {
    mechanism: Mechanism,
}

impl SceneBuilder {
    /// For `mechanism` (which places the bases and the passive joints).
    pub fn new(mechanism: Mechanism) -> Self {
        Self { mechanism }
    }

    /// One cycle: the chains from the row's joint angles, the end-effector, the reference.
    pub fn cycle(&self, row: &RunRow, log_time_ns: u64) -> SceneUpdate {
        let elbows = self.mechanism.passive_joints(&row.joint_angles_rad());
        let end = [row.x, row.y];
        let mut chains = entity("chains", log_time_ns);
        for i in 0..3 {
            let base = self.mechanism.base_m[i];
            let elbow = [elbows[i].x, elbows[i].y];
            chains.lines.push(line(
                line_primitive::Type::LineStrip,
                &[[base.x, base.y], elbow, end],
                0.006,
                CHAIN,
            ));
            chains.spheres.push(sphere(elbow, 0.012, CHAIN));
        }
        chains.spheres.push(sphere(end, 0.016, END_EFFECTOR));
        let mut reference = entity("reference", log_time_ns);
        reference
            .spheres
            .push(sphere([row.xd, row.yd], 0.010, REFERENCE));
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![chains, reference],
        }
    }

    /// The bases and the workspace outline.
    pub fn layout(&self, outline_m: &[[f64; 2]], log_time_ns: u64) -> SceneUpdate {
        let mut layout = entity("layout", log_time_ns);
        for base in self.mechanism.base_m {
            layout
                .spheres
                .push(sphere([base.x, base.y], 0.024, END_EFFECTOR));
        }
        if !outline_m.is_empty() {
            layout.lines.push(line(
                line_primitive::Type::LineLoop,
                outline_m,
                0.002,
                OUTLINE,
            ));
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![layout],
        }
    }

    /// The desired path of the trajectory in use.
    pub fn path(points_m: &[[f64; 2]], log_time_ns: u64) -> SceneUpdate {
        let mut path = entity("path", log_time_ns);
        path.lines
            .push(line(line_primitive::Type::LineStrip, points_m, 0.003, PATH));
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![path],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::RobotDescription;
    use trident_runtime::Sample;

    #[test]
    fn the_chains_meet_at_the_end_effector_from_the_measured_angles() {
        let robot = RobotDescription::default_robot();
        let mechanism = robot.mechanism();
        let model = trident_control::RobotModel::new(&robot);
        let at = nalgebra::Vector2::new(0.29, 0.25);
        let angles = model
            .dynamics
            .mechanism
            .joint_angles(&at, None)
            .unwrap()
            .active_rad;
        let row = RunRow::from_sample(&Sample {
            position_m: at,
            joint_angles_rad: angles,
            ..Sample::default()
        });
        let update = SceneBuilder::new(mechanism).cycle(&row, 5);
        let chains = &update.entities[0];
        assert_eq!(chains.lines.len(), 3);
        for (i, l) in chains.lines.iter().enumerate() {
            assert_eq!(l.points.len(), 3);
            assert_eq!(l.points[0].x, mechanism.base_m[i].x);
            assert_eq!((l.points[2].x, l.points[2].y), (0.29, 0.25));
            // The passive link keeps its length: the elbow is where the angles put it.
            let (e, p) = (&l.points[1], &l.points[2]);
            let passive = ((p.x - e.x).powi(2) + (p.y - e.y).powi(2)).sqrt();
            assert!(
                (passive - mechanism.passive_link_m[i]).abs() < 1e-9,
                "{passive}"
            );
        }
        assert_eq!(update.entities[1].id, "reference");
    }
}
