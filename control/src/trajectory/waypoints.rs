//! A waypoint path: straight segments, each with its own S-curve, stopping at every waypoint.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::TrajectoryError;
use super::line::LinePath;
use super::scurve::MotionLimits;
use crate::state::Reference;

/// Largest number of waypoints accepted.
pub const MAX_WAYPOINTS: usize = 1024;

/// Straight segments through the given points, rest to rest on each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WaypointPath {
    /// (start time [s], segment), in order. Built once; sampling does not allocate.
    segments: Vec<(f64, LinePath)>,
    duration_s: f64,
}

impl WaypointPath {
    /// A path through `points` (at least 2, consecutive points distinct).
    pub fn new(points: &[Vector2<f64>], limits: &MotionLimits) -> Result<Self, TrajectoryError> {
        if points.len() < 2 || points.len() > MAX_WAYPOINTS {
            return Err(TrajectoryError::invalid(
                "points",
                format!(
                    "needs between 2 and {MAX_WAYPOINTS} waypoints, got {}",
                    points.len()
                ),
            ));
        }
        let mut segments = Vec::with_capacity(points.len() - 1);
        let mut t = 0.0;
        for (k, pair) in points.windows(2).enumerate() {
            if (pair[1] - pair[0]).norm() < 1e-9 {
                return Err(TrajectoryError::invalid(
                    format!("points[{}]", k + 1),
                    "repeats the previous waypoint",
                ));
            }
            let line = LinePath::new(pair[0], pair[1], limits)
                .map_err(|e| e.in_field(&format!("points[{}]", k + 1)))?;
            segments.push((t, line));
            t += line.duration_s();
        }
        Ok(Self {
            segments,
            duration_s: t,
        })
    }

    /// Duration [s].
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The segments with their start times.
    pub fn segments(&self) -> &[(f64, LinePath)] {
        &self.segments
    }

    /// The reference at `t_s`.
    pub fn sample(&self, t_s: f64) -> Reference {
        // Binary search: the last segment starting at or before t.
        let k = self
            .segments
            .partition_point(|(start, _)| *start <= t_s)
            .saturating_sub(1);
        let (start, line) = &self.segments[k];
        line.sample(t_s - start)
    }
}
