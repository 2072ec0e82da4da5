//! The registry of gains and trajectories by version: what the API loaded, kept so a manifest
//! (and a view) can say which gains and which trajectory produced which cycles; and points
//! along a planned motion or a recorded request, for the views that draw the path.

use std::collections::BTreeMap;
use std::sync::Mutex;

use trident_control::ControllerGains;
use trident_runtime::LoadedTrajectory;

use crate::requests::TrajectoryBody;

/// A trajectory as the API took it: the request (what the manifest records), and the motion it
/// planned (the path and its approach move, validated) — kept as values, never re-parsed.
#[derive(Debug, Clone)]
pub struct RegisteredTrajectory {
    /// The request.
    pub request: TrajectoryBody,
    /// The planned motion.
    pub planned: LoadedTrajectory,
}

/// What the API remembers about versions, so a manifest can say which gains and which
/// trajectory produced which cycles.
#[derive(Debug, Default)]
pub struct Registry {
    /// Gains by gains version.
    pub gains: Mutex<BTreeMap<u64, ControllerGains>>,
    /// Trajectories by trajectory version.
    pub trajectories: Mutex<BTreeMap<u64, RegisteredTrajectory>>,
}

/// Versions of gains, and of trajectories, the registry remembers: the newest ones (the one in
/// effect is always among them: versions only grow, and each load or switch makes the newest).
pub const REMEMBERED_VERSIONS: usize = 64;

fn remember<T>(map: &Mutex<BTreeMap<u64, T>>, version: u64, value: T) {
    if let Ok(mut m) = map.lock() {
        m.insert(version, value);
        while m.len() > REMEMBERED_VERSIONS {
            m.pop_first();
        }
    }
}

impl Registry {
    /// Remember gains `version` (forgetting the oldest beyond [`REMEMBERED_VERSIONS`]).
    pub fn remember_gains(&self, version: u64, gains: ControllerGains) {
        remember(&self.gains, version, gains);
    }

    /// Remember trajectory `version` (forgetting the oldest beyond [`REMEMBERED_VERSIONS`]).
    pub fn remember_trajectory(&self, version: u64, trajectory: RegisteredTrajectory) {
        remember(&self.trajectories, version, trajectory);
    }

    /// `n + 1` points along trajectory `version`'s planned motion (its approach move
    /// included), if that version is known.
    pub fn path_points(&self, version: u64, n: usize) -> Option<Vec<[f64; 2]>> {
        let planned = self
            .trajectories
            .lock()
            .ok()?
            .get(&version)?
            .planned
            .clone();
        Some(motion_points(&planned, n))
    }

    /// The request that made trajectory `version`, if known.
    pub fn trajectory_request(&self, version: u64) -> Option<TrajectoryBody> {
        Some(
            self.trajectories
                .lock()
                .ok()?
                .get(&version)?
                .request
                .clone(),
        )
    }

    /// Gains `version`, if known.
    pub fn gains_of(&self, version: u64) -> Option<ControllerGains> {
        self.gains.lock().ok()?.get(&version).copied()
    }

    /// The path of trajectory `version` (400 segments) when it is not `shown` (the version
    /// whose path a view shows now) and is registered; `shown` becomes it. A trajectory the
    /// API has not registered yet (the loop answers first) is found on a later call.
    pub fn new_path(&self, shown: &mut u64, version: u64) -> Option<Vec<[f64; 2]>> {
        if version == 0 || version == *shown {
            return None;
        }
        let points = self.path_points(version, 400)?;
        *shown = version;
        Some(points)
    }
}

/// `n + 1` points evenly in time along approach and path.
pub fn motion_points(motion: &LoadedTrajectory, n: usize) -> Vec<[f64; 2]> {
    let approach_s = motion.approach.map_or(0.0, |a| a.duration_s());
    let d = approach_s + motion.trajectory.duration_s();
    let n = n.max(1);
    (0..=n)
        .map(|k| {
            let t = d * k as f64 / n as f64;
            let p = match &motion.approach {
                Some(a) if t < approach_s => a.sample(t).position_m,
                _ => motion.trajectory.sample(t - approach_s).position_m,
            };
            [p.x, p.y]
        })
        .collect()
}

/// `n + 1` points along the path of a trajectory request (as a manifest records it), if it
/// still builds.
pub fn request_points(request: &TrajectoryBody, n: usize) -> Option<Vec<[f64; 2]>> {
    let trajectory = request.to_trajectory().ok()?;
    Some(motion_points(
        &LoadedTrajectory {
            trajectory,
            approach: None,
        },
        n,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 14, defect 10: a thousand loads leave the registry at its bound, holding the
    /// newest versions.
    #[test]
    fn regression_the_registry_does_not_grow_without_bound() {
        let registry = Registry::default();
        for version in 1..=1000 {
            registry.remember_gains(version, ControllerGains::NCT_PAPER_1);
        }
        let gains = registry.gains.lock().unwrap();
        assert_eq!(gains.len(), REMEMBERED_VERSIONS);
        assert_eq!(gains.keys().next_back(), Some(&1000));
        assert_eq!(
            gains.keys().next(),
            Some(&(1000 - REMEMBERED_VERSIONS as u64 + 1))
        );
    }
}
