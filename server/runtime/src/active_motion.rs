//! What the robot is doing: holding, following the loaded trajectory (after its approach move,
//! possibly blending in from a replaced one), or jogging. Fixed-size: the loaded trajectories
//! arrive boxed from the callers and leave through the [`Retirer`].

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trident_control::Reference;
use trident_control::kinematics::{Mechanism, SingularityMargins};

use super::command::{Garbage, LoadedTrajectory, Refusal, Retirer, StartAwayReason};
use super::config::{JogConfig, StopConfig};
use super::motion::{Blend, Jog, PathCursor, blend};
use super::sample::{Mode, flags};

// Fixed-size on purpose: boxing the path variant would allocate on the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Motion {
    Hold,
    Path {
        cursor: PathCursor,
        blend: Option<Blend>,
    },
    Jog(Jog),
}

/// How far a loaded motion may begin from the robot [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Tolerances {
    /// At Start, or loading while enabled: the robot holds still, so only the start tolerance.
    pub start_m: f64,
    /// Replacing a running trajectory: the reference moved on while the caller planned.
    pub replace_m: f64,
}

/// The motion in progress and the trajectories it uses.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct ActiveMotion {
    motion: Motion,
    /// Set when a motion begins, so that its first cycle samples it at time 0.
    fresh: bool,
    loaded: Option<Box<LoadedTrajectory>>,
    replaced: Option<Box<LoadedTrajectory>>,
    version: u64,
    /// Where the robot is held when not moving [m].
    pub hold_m: Vector2<f64>,
}

impl ActiveMotion {
    /// Holding at `home_m`, nothing loaded.
    pub fn new(home_m: Vector2<f64>) -> Self {
        Self {
            motion: Motion::Hold,
            fresh: false,
            loaded: None,
            replaced: None,
            version: 0,
            hold_m: home_m,
        }
    }

    /// The trajectory version the samples carry.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The loaded trajectory's duration [s] (0 when none).
    pub fn loaded_duration_s(&self) -> f64 {
        self.loaded
            .as_ref()
            .map_or(0.0, |l| l.trajectory.duration_s())
    }

    /// The reference the robot is following now (or would hold).
    pub fn reference(&self) -> Reference {
        match &self.motion {
            Motion::Hold => Reference::hold(self.hold_m),
            Motion::Path { cursor, blend: b } => {
                let Some(loaded) = &self.loaded else {
                    return Reference::hold(self.hold_m);
                };
                let to = cursor.sample(&loaded.trajectory);
                match (b, &self.replaced) {
                    (Some(b), Some(old)) => {
                        let from = b.from.sample(&old.trajectory);
                        blend(&from, &to, b.elapsed_s, b.duration_s)
                    }
                    _ => to,
                }
            }
            Motion::Jog(jog) => jog.reference(),
        }
    }

    /// Path time of the motion [s] (0 unless on a path).
    pub fn trajectory_time_s(&self) -> f64 {
        match &self.motion {
            Motion::Path { cursor, .. } => cursor.time_s(),
            _ => 0.0,
        }
    }

    /// The sample flags of the motion (approach, blend).
    pub fn flags(&self) -> u32 {
        let mut f = 0;
        if let Motion::Path { cursor, blend: b } = &self.motion {
            if cursor.in_approach() {
                f |= flags::APPROACH;
            }
            if b.is_some() {
                f |= flags::BLEND;
            }
            if cursor.is_paused() {
                f |= flags::PAUSED;
            }
        }
        f
    }

    /// Go on past the M0 pause the path holds at; false when it holds at none.
    pub fn resume(&mut self) -> bool {
        match &mut self.motion {
            Motion::Path { cursor, .. } => cursor.resume(),
            _ => false,
        }
    }

    /// Hold at `position_m` from now on (the loaded trajectory stays loaded).
    pub fn hold_at(&mut self, position_m: Vector2<f64>, out: &Retirer) {
        self.hold_m = position_m;
        self.end(out);
    }

    /// Drop the current motion (the loaded trajectory stays loaded).
    pub fn end(&mut self, out: &Retirer) {
        self.motion = Motion::Hold;
        out.retire_trajectory(self.replaced.take());
    }

    /// Brake along the path (or end the jog).
    pub fn brake(&mut self, stop: &StopConfig) {
        match &mut self.motion {
            Motion::Hold => {}
            Motion::Path { cursor, blend: b } => {
                if let Some(loaded) = &self.loaded {
                    cursor.brake(&loaded.trajectory, stop);
                }
                if let (Some(b), Some(old)) = (b, &self.replaced) {
                    b.from.brake(&old.trajectory, stop);
                }
            }
            Motion::Jog(jog) => jog.stop(),
        }
    }

    /// Begin the loaded motion — exactly the one validated when it was loaded — if the robot
    /// is still where it begins.
    pub fn start(&mut self, tolerance: &Tolerances) -> Result<u64, Refusal> {
        let Some(loaded) = &self.loaded else {
            return Err(Refusal::NoTrajectory);
        };
        let distance_m = (loaded.begins_at_m() - self.hold_m).norm();
        if distance_m > tolerance.start_m {
            return Err(Refusal::StartAway {
                distance_m,
                cause: StartAwayReason::MovedSinceLoad,
            });
        }
        self.motion = Motion::Path {
            cursor: PathCursor::new(loaded.approach),
            blend: None,
        };
        self.fresh = true;
        Ok(self.version)
    }

    /// Load `new` in `mode`: while running, blend into it over `blend_s`; while enabled, it must
    /// begin where the robot holds. A refused trajectory is retired.
    pub fn load(
        &mut self,
        new: Box<LoadedTrajectory>,
        mode: Mode,
        tolerance: &Tolerances,
        blend_s: f64,
        out: &Retirer,
    ) -> Result<u64, Refusal> {
        let refuse = |new: Box<LoadedTrajectory>, refusal: Refusal| {
            out.retire(Garbage::Trajectory(new));
            Err(refusal)
        };
        let away = |distance_m: f64| Refusal::StartAway {
            distance_m,
            cause: StartAwayReason::MovedSinceLoad,
        };
        match mode {
            Mode::Stopping | Mode::Jogging => refuse(new, Refusal::NotAllowed { mode }),
            Mode::Running => {
                let Motion::Path { cursor, blend: b } = self.motion else {
                    return refuse(new, Refusal::NotAllowed { mode });
                };
                if b.is_some() {
                    return refuse(new, Refusal::Blending);
                }
                let distance_m = (new.begins_at_m() - self.reference().position_m).norm();
                if distance_m > tolerance.replace_m {
                    return refuse(new, away(distance_m));
                }
                self.replaced = self.loaded.replace(new);
                self.motion = Motion::Path {
                    cursor: PathCursor::new(self.loaded.as_ref().and_then(|l| l.approach)),
                    blend: Some(Blend {
                        from: cursor,
                        elapsed_s: 0.0,
                        duration_s: blend_s,
                    }),
                };
                self.fresh = true;
                Ok(self.loaded_new())
            }
            _ => {
                let distance_m = (new.begins_at_m() - self.hold_m).norm();
                if mode == Mode::Enabled && distance_m > tolerance.start_m {
                    return refuse(new, away(distance_m));
                }
                out.retire_trajectory(self.loaded.replace(new));
                Ok(self.loaded_new())
            }
        }
    }

    fn loaded_new(&mut self) -> u64 {
        self.version += 1;
        self.version
    }

    /// Start jogging from the hold position at `velocity_m_s`.
    pub fn start_jog(&mut self, velocity_m_s: Vector2<f64>, now_s: f64) {
        let mut jog = Jog::new(self.hold_m, now_s);
        jog.command(velocity_m_s, now_s);
        self.motion = Motion::Jog(jog);
        self.fresh = true;
    }

    /// A new jog velocity (and heartbeat), if jogging.
    pub fn command_jog(&mut self, velocity_m_s: Vector2<f64>, now_s: f64) {
        if let Motion::Jog(jog) = &mut self.motion {
            jog.command(velocity_m_s, now_s);
        }
    }

    /// Move on by `dt_s` (0 on a motion's first cycle); a finished blend lets the replaced
    /// trajectory go.
    pub fn advance(
        &mut self,
        dt_s: f64,
        now_s: f64,
        jog: &JogConfig,
        mechanism: &Mechanism,
        margins: &SingularityMargins,
        out: &Retirer,
    ) {
        let dt_s = if self.fresh { 0.0 } else { dt_s };
        self.fresh = false;
        match &mut self.motion {
            Motion::Hold => {}
            Motion::Path { cursor, blend: b } => {
                let before_s = cursor.time_s();
                cursor.advance(dt_s);
                if let Some(loaded) = &self.loaded {
                    cursor.hold_at_pauses(before_s, &loaded.trajectory);
                }
                if let Some(b) = b {
                    b.from.advance(dt_s);
                    b.elapsed_s += dt_s;
                }
            }
            Motion::Jog(j) => j.advance(dt_s, now_s, jog, mechanism, margins),
        }
        if let Motion::Path { blend: b, .. } = &mut self.motion
            && b.is_some_and(|b| b.elapsed_s >= b.duration_s)
        {
            *b = None;
            out.retire_trajectory(self.replaced.take());
        }
    }

    /// The motion has come to its end: the path (with no blend left) is done, a braking jog
    /// is at rest, or there is nothing to do.
    pub fn is_done(&self) -> bool {
        match (&self.motion, &self.loaded) {
            (Motion::Path { cursor, blend: b }, Some(loaded)) => {
                b.is_none() && cursor.is_done(&loaded.trajectory)
            }
            (Motion::Jog(jog), _) => jog.is_stopping() && jog.is_at_rest(),
            (Motion::Hold, _) | (Motion::Path { .. }, None) => true,
        }
    }

    /// A jog whose heartbeats stopped is braking by itself.
    pub fn jog_braking(&self) -> bool {
        matches!(&self.motion, Motion::Jog(jog) if jog.is_stopping())
    }
}
