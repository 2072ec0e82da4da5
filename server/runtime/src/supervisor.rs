//! The supervisor: the loop's mode, its latched fault, and the checks that trip it. It decides;
//! the loop acts on its verdicts (torque off, controlled stop), so every check is a plain
//! function of this cycle's data, without side effects beyond the supervisor's own timers.

use serde::{Deserialize, Serialize};
use trident_control::ControlOutput;
use trident_control::estimation::Estimate;
use trident_control::kinematics::SingularityMargins;

use super::cadence::CycleTiming;
use super::config::{FaultReaction, FaultReactions, SafetyLimits};
use super::drive::{CycleTime, DriveError, DriveFeedback, DriveState};
use super::sample::{FaultKind, Mode};

/// A fault the supervisor found: what, the detail value its event carries (see
/// [`FaultKind::detail_meaning`]), the limit it crossed (same unit; NaN: none), how long the
/// condition had held [s], which joint, actuator, margin or way of failing it concerns (from
/// 1; 0: none; see the event's `which`), and how to react.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Trip {
    pub kind: FaultKind,
    pub detail: f64,
    pub limit: f64,
    pub duration_s: f64,
    pub which: u8,
    pub reaction: FaultReaction,
}

impl Trip {
    /// `kind` with `detail` and no limit, taking torque off at once.
    pub fn torque_off(kind: FaultKind, detail: f64) -> Self {
        Self::new(kind, detail, FaultReaction::TorqueOff)
    }

    /// `kind` with `detail` and no limit, reacting with `reaction`.
    pub fn new(kind: FaultKind, detail: f64, reaction: FaultReaction) -> Self {
        Self {
            kind,
            detail,
            limit: f64::NAN,
            duration_s: 0.0,
            which: 0,
            reaction,
        }
    }

    /// The same, with the limit `detail` crossed.
    fn over(self, limit: f64) -> Self {
        Self { limit, ..self }
    }

    /// The same, the condition having held for `duration_s`.
    fn held(self, duration_s: f64) -> Self {
        Self { duration_s, ..self }
    }

    /// The same, about joint or actuator `index` (from 0), or the margin or way of failing
    /// numbered `index + 1`.
    fn at(self, index: usize) -> Self {
        Self {
            which: (index + 1).min(u8::MAX as usize) as u8,
            ..self
        }
    }

    /// The fault a failed drive call stands for: a drive fault with its code, else a
    /// communication fault; either takes torque off at once.
    pub fn drive(error: DriveError) -> Self {
        match error {
            DriveError::Fault { code } => Self::torque_off(FaultKind::Drive, code as f64),
            e => Self::torque_off(FaultKind::Communication, e.code() as f64),
        }
    }
}

/// What the feedback checks found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Verdict {
    /// Nothing to do.
    Continue,
    /// The drive reported "operation enabled": start holding.
    DriveEnabled,
    /// Latch this fault.
    Trip(Trip),
}

/// Mode, fault and the timers of the time-windowed checks.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Supervisor {
    /// The mode now.
    pub mode: Mode,
    /// The latched fault (`None` outside [`Mode::Fault`]).
    pub fault: FaultKind,
    /// A fault reaction is braking under control before torque off.
    pub fault_stop: bool,
    /// When the current stop began [s of control time].
    pub stop_started_s: f64,
    /// The fastest the robot may move during a fault stop [m/s]: its speed when the stop
    /// began, with a margin; faster means the stop is not slowing it.
    pub stop_speed_bound_m_s: f64,
    /// When enabling began [s of control time].
    pub enable_started_s: f64,
    following_since_s: Option<f64>,
    saturated_since_s: Option<f64>,
    exchange_errors_in_row: u32,
    runtime_margins: SingularityMargins,
    limits: SafetyLimits,
    reactions: FaultReactions,
}

impl Supervisor {
    /// Disabled, with the runtime margins a fraction of the path margins.
    pub fn new(
        limits: SafetyLimits,
        reactions: FaultReactions,
        path_margins: SingularityMargins,
    ) -> Self {
        let f = limits.margin_fraction;
        Self {
            mode: Mode::Disabled,
            fault: FaultKind::None,
            fault_stop: false,
            stop_started_s: 0.0,
            stop_speed_bound_m_s: f64::INFINITY,
            enable_started_s: 0.0,
            following_since_s: None,
            saturated_since_s: None,
            exchange_errors_in_row: 0,
            runtime_margins: SingularityMargins {
                min_sin_passive: path_margins.min_sin_passive * f,
                sigma_min_u: path_margins.sigma_min_u * f,
            },
            limits,
            reactions,
        }
    }

    /// Torque is commanded this cycle.
    pub fn torque_on(&self) -> bool {
        self.mode.is_controlled() || (self.mode == Mode::Fault && self.fault_stop)
    }

    /// Whether a new fault can latch (not while one, or an e-stop, already is).
    pub fn can_latch(&self) -> bool {
        !matches!(self.mode, Mode::Fault | Mode::EStop)
    }

    /// A fault stop is braking under control: a second fault ends it with torque off (it
    /// escalates) instead of being ignored.
    pub fn in_fault_stop(&self) -> bool {
        self.mode == Mode::Fault && self.fault_stop
    }

    /// A fault stop begins with the robot at `speed_m_s`: from now on it must not go faster
    /// than that, with a margin of 10 % and the standstill speed (`standstill_m_s`) for noise.
    pub fn begin_fault_stop(&mut self, speed_m_s: f64, standstill_m_s: f64) {
        self.stop_speed_bound_m_s = 1.1 * speed_m_s + standstill_m_s;
    }

    /// The drive reached "operation enabled": the windowed checks start afresh.
    pub fn enabled(&mut self) {
        self.following_since_s = None;
        self.saturated_since_s = None;
    }

    /// One cycle's drive exchange (its read and its write) succeeded or failed: after
    /// `limits.max_consecutive_drive_errors` failed cycles in a row, the communication fault (a
    /// drive fault code trips at once).
    pub fn exchange(&mut self, result: Result<(), DriveError>) -> Option<Trip> {
        match result {
            Ok(()) => {
                self.exchange_errors_in_row = 0;
                None
            }
            Err(e @ DriveError::Fault { .. }) => Some(Trip::drive(e)),
            Err(e) => {
                self.exchange_errors_in_row += 1;
                (self.exchange_errors_in_row >= self.limits.max_consecutive_drive_errors)
                    .then(|| Trip::drive(e))
            }
        }
    }

    /// Checks on the feedback and the estimate, before the reference is computed.
    pub fn check_feedback(
        &self,
        time: &CycleTime,
        timing: &CycleTiming,
        time_s: f64,
        feedback: &DriveFeedback,
        estimate: Option<&Estimate>,
    ) -> Verdict {
        use Verdict::{Continue, DriveEnabled};
        let trip = |t: Trip| Verdict::Trip(t);
        // A fault stop (a controlled stop, IEC 60204-1 category 1) is monitored like a drive's
        // SS1: what would make the braking blind or unpowered, or a robot that does not slow
        // down, ends it with torque off in this cycle. Other faults latch only once.
        let in_fault_stop = self.in_fault_stop();
        if !in_fault_stop && !self.can_latch() {
            return Continue;
        }
        if feedback.state == DriveState::Fault {
            return trip(Trip::torque_off(
                FaultKind::Drive,
                feedback.fault_code as f64,
            ));
        }
        let Some(estimate) = estimate else {
            return trip(Trip::torque_off(FaultKind::NonFinite, 0.0));
        };
        let watched = in_fault_stop || self.mode.is_controlled() || self.mode == Mode::Enabling;
        let age_s = time.now_ns.saturating_sub(feedback.timestamp_ns) as f64 * 1e-9;
        if watched && age_s > self.limits.feedback_watchdog_s {
            return trip(
                Trip::torque_off(FaultKind::StaleFeedback, age_s)
                    .over(self.limits.feedback_watchdog_s)
                    .held(age_s),
            );
        }
        if in_fault_stop {
            if feedback.state != DriveState::Enabled {
                return trip(Trip::torque_off(
                    FaultKind::Drive,
                    feedback.fault_code as f64,
                ));
            }
            let speed = estimate.velocity_m_s.norm();
            if speed > self.stop_speed_bound_m_s {
                return trip(
                    Trip::torque_off(FaultKind::StopTimeout, speed)
                        .over(self.stop_speed_bound_m_s)
                        .held(time_s - self.stop_started_s)
                        .at(1),
                );
            }
            return Continue;
        }
        if self.mode == Mode::Enabling {
            if feedback.state == DriveState::Enabled {
                return DriveEnabled;
            }
            let waited = time_s - self.enable_started_s;
            if waited > self.limits.enable_timeout_s {
                return trip(
                    Trip::torque_off(FaultKind::EnableTimeout, waited)
                        .over(self.limits.enable_timeout_s)
                        .held(waited),
                );
            }
            return Continue;
        }
        if !self.mode.is_controlled() {
            return Continue;
        }
        if feedback.state != DriveState::Enabled {
            // The drive dropped torque by itself (safe torque off, power loss).
            return trip(Trip::torque_off(
                FaultKind::Drive,
                feedback.fault_code as f64,
            ));
        }
        let (limits, reactions) = (self.limits, self.reactions);
        if timing.consecutive_overruns > limits.max_consecutive_overruns as u64 {
            return trip(
                Trip::new(
                    FaultKind::Overruns,
                    timing.consecutive_overruns as f64,
                    reactions.overruns,
                )
                .over(limits.max_consecutive_overruns as f64),
            );
        }
        // The estimator evaluated the margins at this position already (an unreachable
        // position never gets here: the estimate itself fails). The serial margin (|sin θb|)
        // is the event's detail, `which` 1; a parallel singularity (σmin(U) too small with
        // |sin θb| fine) carries σmin(U) and its limit, `which` 2.
        let margins = estimate.margins;
        if !margins.satisfies(&self.runtime_margins) {
            let required = self.runtime_margins;
            let workspace = |detail| Trip::new(FaultKind::Workspace, detail, reactions.workspace);
            return trip(if margins.min_sin_passive < required.min_sin_passive {
                workspace(margins.min_sin_passive)
                    .over(required.min_sin_passive)
                    .at(0)
            } else {
                workspace(margins.sigma_min_u)
                    .over(required.sigma_min_u)
                    .at(1)
            });
        }
        let joint_speed = estimate.joint_rates_rad_s.amax();
        if joint_speed > limits.max_joint_speed_rad_s {
            let fastest = estimate.joint_rates_rad_s.iamax();
            return trip(
                Trip::new(FaultKind::JointSpeed, joint_speed, reactions.joint_speed)
                    .over(limits.max_joint_speed_rad_s)
                    .at(fastest),
            );
        }
        Continue
    }

    /// Following error and torque saturation, which need this cycle's controller output.
    pub fn check_tracking(&mut self, time_s: f64, output: &ControlOutput) -> Option<Trip> {
        if !self.mode.is_controlled() {
            return None;
        }
        let (limits, reactions) = (self.limits, self.reactions);
        let error = output.error_m.norm();
        if error > limits.following_error_m {
            let since = *self.following_since_s.get_or_insert(time_s);
            if time_s - since >= limits.following_error_timeout_s {
                self.following_since_s = None;
                return Some(
                    Trip::new(FaultKind::FollowingError, error, reactions.following_error)
                        .over(limits.following_error_m)
                        .held(time_s - since),
                );
            }
        } else {
            self.following_since_s = None;
        }
        if output.saturated.iter().any(|s| *s) {
            let since = *self.saturated_since_s.get_or_insert(time_s);
            if time_s - since >= limits.torque_saturation_timeout_s {
                self.saturated_since_s = None;
                let actuator = output.saturated.iter().position(|s| *s).unwrap_or(0);
                return Some(
                    Trip::new(
                        FaultKind::TorqueLimit,
                        time_s - since,
                        reactions.torque_limit,
                    )
                    .over(limits.torque_saturation_timeout_s)
                    .held(time_s - since)
                    .at(actuator),
                );
            }
        } else {
            self.saturated_since_s = None;
        }
        None
    }
}
