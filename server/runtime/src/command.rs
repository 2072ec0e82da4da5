//! Commands into the loop and their answers.
//!
//! A command travels in an [`Envelope`] through a bounded lock-free queue; the loop drains the
//! queue at the start of each cycle and answers every command through its [`AnswerSlot`]
//! (atomics only: the loop never wakes, locks or allocates to answer). Whatever the loop lets go
//! of — envelopes, replaced trajectories and controllers — goes back through a second queue and
//! is dropped on the caller's side, so no deallocation happens on the control thread either.

use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam_queue::ArrayQueue;
use nalgebra::Vector2;
use trident_control::Controller;
use trident_control::trajectory::{LinePath, Trajectory};

use super::sample::Mode;
use super::timing::LoopStats;

/// A trajectory and the approach move to it, both validated on the caller's side against
/// reach, singularity margins and limits (see [`RuntimeHandle::plan`](crate::RuntimeHandle::plan)).
/// The loop runs exactly this motion, or refuses: it never plans a move of its own.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoadedTrajectory {
    /// The path.
    pub trajectory: Trajectory,
    /// The jerk-limited move from where the loop held the robot when this was planned to the
    /// path's start; `None` when the path starts there.
    pub approach: Option<LinePath>,
}

impl LoadedTrajectory {
    /// Where this motion begins: the approach's start, or the path's.
    pub fn begins_at_m(&self) -> Vector2<f64> {
        match &self.approach {
            Some(a) => a.from_m(),
            None => self.trajectory.start_m(),
        }
    }
}

/// What the loop can be asked to do.
#[derive(Debug)]
pub enum Command {
    /// Torque on, holding the current position.
    Enable,
    /// Torque off.
    Disable,
    /// Run the loaded trajectory.
    Start,
    /// Decelerate along the path (or end a jog), then hold.
    Stop,
    /// Torque off at once, latched until reset.
    EStop,
    /// Clear a fault or e-stop; leads to disabled, never to motion.
    Reset,
    /// Load a trajectory (blends into it when one is running).
    Load(Box<LoadedTrajectory>),
    /// Switch controller or gains (bumpless, at a cycle boundary).
    SetController(Box<Controller>),
    /// Jog at a task-space velocity; each jog command is also a heartbeat [m/s].
    Jog {
        /// Velocity [m/s].
        velocity_m_s: Vector2<f64>,
    },
    /// Go on past the M0 pause the running program holds at.
    Resume,
    /// Placeholder left behind once the loop took a command's payload.
    Taken,
}

impl Command {
    /// A short name for logs and errors.
    pub fn name(&self) -> &'static str {
        crate::loop_input::CommandKind::of(self).name()
    }
}

/// Why the loop refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, thiserror::Error)]
#[serde(tag = "reason", rename_all = "kebab-case")]
pub enum Refusal {
    /// The command needs the robot enabled.
    #[error("the robot is not enabled (mode {mode})", mode = mode.name())]
    NotEnabled {
        /// The mode it is in.
        mode: Mode,
    },
    /// The command is not allowed in this mode.
    #[error("not allowed in mode {mode}", mode = mode.name())]
    NotAllowed {
        /// The mode it is in.
        mode: Mode,
    },
    /// Start with no trajectory loaded.
    #[error("no trajectory is loaded")]
    NoTrajectory,
    /// The motion does not begin where the robot is.
    #[error("{}", start_away_text(*distance_m, *cause))]
    StartAway {
        /// How far [m].
        distance_m: f64,
        /// Why that stops it.
        cause: StartAwayReason,
    },
    /// A jog faster than allowed.
    #[error("jog speed {speed_m_s:.3} m/s is above the limit {limit_m_s:.3} m/s")]
    JogTooFast {
        /// Asked [m/s].
        speed_m_s: f64,
        /// Allowed [m/s].
        limit_m_s: f64,
    },
    /// A trajectory replacement is still blending in.
    #[error("the previous trajectory change is still blending in; retry shortly")]
    Blending,
    /// A stop or e-stop requested after this command was queued cancelled it.
    #[error("cancelled by a stop requested after it")]
    Cancelled,
    /// Resume with no program holding at an M0 pause.
    #[error("no program is paused at an M0")]
    NotPaused,
    /// The drive refused or failed the request (a fault is latched where it must be).
    #[error("the drive failed the request (drive error {code})")]
    Drive {
        /// [`DriveError::code`](crate::DriveError::code).
        code: u32,
    },
}

/// Why a motion that begins away from the robot was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartAwayReason {
    /// The path starts away from the robot and no approach move was asked for.
    NoApproach,
    /// The robot is no longer where the loaded motion (its approach move, or the path)
    /// was planned to begin: it moved (jog, stop, fault) since the trajectory was loaded.
    MovedSinceLoad,
}

fn start_away_text(distance_m: f64, cause: StartAwayReason) -> String {
    match cause {
        StartAwayReason::NoApproach => format!(
            "the path starts {distance_m:.4} m from the current position; load it with an approach move"
        ),
        StartAwayReason::MovedSinceLoad => format!(
            "the robot is {distance_m:.4} m from where the loaded motion was planned to begin (it moved since the trajectory was loaded); load it again"
        ),
    }
}

const ACCEPTED: u8 = 1;
const REFUSED: u8 = 2;

/// Where the loop puts its answer to one command.
#[derive(Debug, Default)]
pub struct AnswerSlot {
    state: AtomicU8,
    code: AtomicU8,
    mode: AtomicU8,
    value: AtomicU64,
}

/// The loop's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// Done; the value is the new version number where the command makes one (gains,
    /// trajectory), else 0.
    Accepted(u64),
    /// Refused; nothing changed.
    Refused(Refusal),
}

impl AnswerSlot {
    /// Accept (called by the loop).
    pub fn accept(&self, value: u64) {
        self.value.store(value, Ordering::Relaxed);
        self.state.store(ACCEPTED, Ordering::Release);
    }

    /// Refuse (called by the loop).
    pub fn refuse(&self, refusal: Refusal) {
        let (code, mode, value) = match refusal {
            Refusal::NotEnabled { mode } => (0, mode as u8, 0.0),
            Refusal::NotAllowed { mode } => (1, mode as u8, 0.0),
            Refusal::NoTrajectory => (2, 0, 0.0),
            Refusal::StartAway { distance_m, cause } => (3, cause as u8, distance_m),
            // The limit is the configured one; the caller knows it, only the speed travels.
            Refusal::JogTooFast {
                speed_m_s,
                limit_m_s,
            } => (
                4,
                (limit_m_s * 100.0).round().clamp(0.0, 255.0) as u8,
                speed_m_s,
            ),
            Refusal::Blending => (5, 0, 0.0),
            Refusal::Cancelled => (6, 0, 0.0),
            Refusal::Drive { code } => (7, 0, code as f64),
            Refusal::NotPaused => (8, 0, 0.0),
        };
        self.code.store(code, Ordering::Relaxed);
        self.mode.store(mode, Ordering::Relaxed);
        self.value.store(f64::to_bits(value), Ordering::Relaxed);
        self.state.store(REFUSED, Ordering::Release);
    }

    /// The answer, if the loop has given it.
    pub fn get(&self) -> Option<Answer> {
        match self.state.load(Ordering::Acquire) {
            ACCEPTED => Some(Answer::Accepted(self.value.load(Ordering::Relaxed))),
            REFUSED => {
                let mode = Mode::from_code(self.mode.load(Ordering::Relaxed));
                let value = f64::from_bits(self.value.load(Ordering::Relaxed));
                Some(Answer::Refused(match self.code.load(Ordering::Relaxed) {
                    0 => Refusal::NotEnabled { mode },
                    1 => Refusal::NotAllowed { mode },
                    2 => Refusal::NoTrajectory,
                    3 => Refusal::StartAway {
                        distance_m: value,
                        cause: if self.mode.load(Ordering::Relaxed) == 0 {
                            StartAwayReason::NoApproach
                        } else {
                            StartAwayReason::MovedSinceLoad
                        },
                    },
                    4 => Refusal::JogTooFast {
                        speed_m_s: value,
                        limit_m_s: self.mode.load(Ordering::Relaxed) as f64 / 100.0,
                    },
                    5 => Refusal::Blending,
                    7 => Refusal::Drive { code: value as u32 },
                    8 => Refusal::NotPaused,
                    _ => Refusal::Cancelled,
                }))
            }
            _ => None,
        }
    }
}

/// A command with the slot for its answer.
#[derive(Debug)]
pub struct Envelope {
    /// The command (the loop takes its payload, leaving [`Command::Taken`]).
    pub command: Command,
    /// Its place in the order of requests (see [`StopRequests`]).
    pub ticket: u64,
    /// Where the answer goes.
    pub answer: Arc<AnswerSlot>,
}

/// Stop and e-stop requests that overtake the command queue: a sender raises the flag with a
/// ticket newer than every command queued so far, the loop applies it at the start of its next
/// cycle (even if the queue is full) and refuses the motion commands queued before it.
#[derive(Debug, Default)]
pub struct StopRequests {
    next_ticket: AtomicU64,
    stop: AtomicU64,
    estop: AtomicU64,
}

impl StopRequests {
    /// Raise the newest stop and e-stop tickets to at least these (a replica's recorded ones).
    pub(crate) fn raise_to(&self, stop: u64, estop: u64) {
        self.stop.fetch_max(stop, Ordering::AcqRel);
        self.estop.fetch_max(estop, Ordering::AcqRel);
    }

    /// A ticket for a new request.
    pub fn ticket(&self) -> u64 {
        self.next_ticket.fetch_add(1, Ordering::AcqRel) + 1
    }
    /// Ask for a stop; returns its ticket.
    pub fn request_stop(&self) -> u64 {
        let t = self.ticket();
        self.stop.fetch_max(t, Ordering::AcqRel);
        t
    }
    /// Ask for an e-stop; returns its ticket.
    pub fn request_estop(&self) -> u64 {
        let t = self.ticket();
        self.raise_estop(t);
        t
    }
    /// Raise the e-stop of ticket `t` (taken with [`ticket`](Self::ticket)).
    pub(crate) fn raise_estop(&self, t: u64) {
        self.estop.fetch_max(t, Ordering::AcqRel);
    }
    /// The newest stop and e-stop tickets (0 = none yet).
    pub fn latest(&self) -> (u64, u64) {
        (
            self.stop.load(Ordering::Acquire),
            self.estop.load(Ordering::Acquire),
        )
    }
}

/// What the loop hands back to be dropped off the control thread.
#[derive(Debug)]
pub enum Garbage {
    /// An answered command.
    Envelope(Envelope),
    /// A trajectory that was replaced.
    Trajectory(Box<LoadedTrajectory>),
    /// A controller that was replaced.
    Controller(Box<Controller>),
}

/// The loop's way out for what it lets go of: pushed onto the garbage queue, dropped by the
/// callers ([`RuntimeHandle::collect_garbage`](crate::RuntimeHandle::collect_garbage)).
pub(crate) struct Retirer {
    pub garbage: Arc<ArrayQueue<Garbage>>,
    pub stats: Arc<LoopStats>,
}

impl Retirer {
    /// Hand `garbage` back to be dropped off the control thread.
    pub fn retire(&self, garbage: Garbage) {
        if let Err(garbage) = self.garbage.push(garbage) {
            // The caller side has not collected for a long time; dropping here is the lesser evil.
            self.stats.garbage_overflow.fetch_add(1, Ordering::Relaxed);
            drop(garbage);
        }
    }

    /// Retire a trajectory, if there is one.
    pub fn retire_trajectory(&self, trajectory: Option<Box<LoadedTrajectory>>) {
        if let Some(t) = trajectory {
            self.retire(Garbage::Trajectory(t));
        }
    }
}

/// A command in flight: wait for its answer.
#[derive(Debug, Clone)]
pub struct PendingAnswer {
    slot: Arc<AnswerSlot>,
}

impl PendingAnswer {
    pub(crate) fn new(slot: Arc<AnswerSlot>) -> Self {
        Self { slot }
    }

    /// The answer if it is there.
    pub fn try_answer(&self) -> Option<Answer> {
        self.slot.get()
    }

    /// Block (polling, off the control thread) until the answer comes or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Option<Answer> {
        let deadline = Instant::now() + timeout;
        let mut pause = Duration::from_micros(20);
        loop {
            if let Some(a) = self.slot.get() {
                return Some(a);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_micros(500));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_refusal_survives_the_slot() {
        let refusals = [
            Refusal::NotEnabled {
                mode: Mode::Disabled,
            },
            Refusal::NotAllowed {
                mode: Mode::Running,
            },
            Refusal::NoTrajectory,
            Refusal::StartAway {
                distance_m: 0.0125,
                cause: StartAwayReason::NoApproach,
            },
            Refusal::StartAway {
                distance_m: 0.03,
                cause: StartAwayReason::MovedSinceLoad,
            },
            Refusal::JogTooFast {
                speed_m_s: 0.4,
                limit_m_s: 0.25,
            },
            Refusal::Blending,
            Refusal::Cancelled,
            Refusal::NotPaused,
            Refusal::Drive {
                code: 2 + 16 * 0x8130,
            },
        ];
        for r in refusals {
            let slot = AnswerSlot::default();
            assert_eq!(slot.get(), None);
            slot.refuse(r);
            assert_eq!(slot.get(), Some(Answer::Refused(r)));
        }
        let slot = AnswerSlot::default();
        slot.accept(42);
        assert_eq!(slot.get(), Some(Answer::Accepted(42)));
    }
}
