//! The alarm list: every fault the loop latched since the server started — when, what, how the
//! robot reacted — and who cleared it and when. Kept for the server's life (the newest
//! [`AlarmLog::CAPACITY`]; older ones are counted, not kept) and served at `GET /api/alarms`.
//! Each fault and e-stop is also one line in the server's log (standard error), written here on
//! the event follower's thread, never on the loop's.

use std::collections::VecDeque;
use std::sync::Mutex;

use serde::Serialize;
use trident_runtime::{DriveMonitor, FaultKind};

use crate::telemetry::{FaultFacts, unix_now_ms};

/// One latched fault.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Alarm {
    /// Its number, from 1 in the order raised.
    pub id: u64,
    /// When it latched [ms since the Unix epoch].
    pub raised_unix_ms: u64,
    /// When it latched, on the loop's clock [s].
    pub loop_time_s: f64,
    /// The fault's kind (`drive`, `joint-speed`, …) or `e-stop`.
    pub kind: String,
    /// Its detail in engineering terms: the value against its limit, for how long, and the
    /// controller and gains in effect ("following error 4.8 mm > 3 mm limit for 20 ms, on NCT
    /// gains v3"); a drive's code in hex with its meaning.
    pub detail: String,
    /// The value measured (`value_meaning` says what, with its unit); null for an e-stop, or
    /// when it was not a number.
    pub value: Option<f64>,
    /// What `value` is, with its unit (`error norm [m]`, `joint speed [rad/s]`, …).
    pub value_meaning: Option<String>,
    /// The limit `value` crossed, in the same unit; null where the check has none.
    pub limit: Option<f64>,
    /// How long the condition had held when it tripped [s]; null where it trips at once.
    pub held_s: Option<f64>,
    /// The control law in effect (`nct`, `ct`, …).
    pub controller: Option<String>,
    /// The gains version in effect.
    pub gains_version: Option<u64>,
    /// What the robot did: `controlled stop, then torque off` or `torque off`.
    pub reaction: String,
    /// What an operator does about it before a reset.
    pub remedy: String,
    /// Who cleared it (the lease holder's name and the role), once a reset went through.
    pub cleared_by: Option<String>,
    /// When it was cleared [ms since the Unix epoch].
    pub cleared_unix_ms: Option<u64>,
    /// The flight recorder's capture of it (`GET /api/captures/{id}`), once it is taken.
    pub capture: Option<String>,
}

/// `GET /api/alarms`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct AlarmsResponse {
    /// The alarms kept, oldest first.
    pub alarms: Vec<Alarm>,
    /// Alarms raised since the server started.
    pub raised: u64,
    /// Of those, the oldest ones no longer kept.
    pub dropped: u64,
    /// How many are not cleared yet.
    pub active: usize,
}

#[derive(Debug, Default)]
struct Log {
    alarms: VecDeque<Alarm>,
    raised: u64,
}

/// The list, shared by the event follower (which raises) and the handlers (which clear and
/// read). Never touched by the loop.
#[derive(Debug, Default)]
pub struct AlarmLog(Mutex<Log>);

impl AlarmLog {
    /// Alarms kept.
    pub const CAPACITY: usize = 1000;

    /// A fault the loop latched at `loop_time_s`, in the words of the drive that ran (`drive`
    /// explains its own faults: the simulated drive's watchdog is a host stall), and one line
    /// in the server's log.
    pub fn raise(
        &self,
        kind: FaultKind,
        controlled_stop: bool,
        detail: f64,
        loop_time_s: f64,
        drive: &DriveMonitor,
    ) {
        self.raise_fault(
            &FaultFacts::bare(kind, controlled_stop, detail),
            loop_time_s,
            drive,
        );
    }

    /// [`raise`](Self::raise) with everything the loop's fault event carries: the detail in
    /// engineering terms (the value against its limit, for how long, the controller and gains
    /// in effect) and as values.
    pub fn raise_fault(&self, fault: &FaultFacts, loop_time_s: f64, drive: &DriveMonitor) {
        let kind = fault.kind;
        let text = fault.text_with(|k, d| drive.describe_fault(k, d));
        let reaction = FaultKind::reaction_text(fault.controlled_stop);
        let remedy = drive.fault_remedy(kind, fault.detail);
        tracing::error!(target: "trident::alarm", "fault {} at {loop_time_s:.3} s: {text}; {reaction}. To do: {remedy}", kind.name());
        self.push(
            kind.name(),
            text,
            reaction,
            remedy,
            loop_time_s,
            Some(fault),
        );
    }

    /// The loop went into e-stop at `loop_time_s` (it latches like a fault: a reset clears it),
    /// and one line in the server's log.
    pub fn raise_estop(&self, loop_time_s: f64) {
        tracing::warn!(target: "trident::alarm", "e-stop at {loop_time_s:.3} s: torque off, latched until a reset");
        self.push(
            "e-stop",
            "e-stop requested".into(),
            "torque off",
            "make sure it is safe to move, then reset and enable",
            loop_time_s,
            None,
        );
    }

    /// The loop thread died (`why`) at `loop_time_s`; its drive was stopped on the way out.
    pub fn raise_loop_died(&self, why: &str, loop_time_s: f64) {
        self.push(
            "loop-died",
            why.to_string(),
            "torque off; the server exits",
            "the server exits with a failure status for its service manager to restart it; report the message (it is a bug)",
            loop_time_s,
            None,
        );
    }

    fn push(
        &self,
        kind: &str,
        detail: String,
        reaction: &str,
        remedy: &str,
        loop_time_s: f64,
        fault: Option<&FaultFacts>,
    ) {
        let finite = |x: f64| x.is_finite().then_some(x);
        let Ok(mut log) = self.0.lock() else {
            return;
        };
        log.raised += 1;
        let alarm = Alarm {
            id: log.raised,
            raised_unix_ms: unix_now_ms(),
            loop_time_s,
            kind: kind.to_string(),
            detail,
            value: fault.and_then(|f| finite(f.detail)),
            value_meaning: fault.map(|f| f.kind.detail_meaning().to_string()),
            limit: fault.and_then(|f| finite(f.limit)),
            held_s: fault.and_then(|f| finite(f.duration_s).filter(|d| *d > 0.0)),
            controller: fault
                .filter(|f| f.gains_version > 0)
                .map(|f| f.controller.name().to_string()),
            gains_version: fault.map(|f| f.gains_version).filter(|v| *v > 0),
            reaction: reaction.to_string(),
            remedy: remedy.to_string(),
            cleared_by: None,
            cleared_unix_ms: None,
            capture: None,
        };
        if log.alarms.len() == Self::CAPACITY {
            log.alarms.pop_front();
        }
        log.alarms.push_back(alarm);
    }

    /// A reset went through: every alarm not yet cleared is cleared `by`.
    pub fn clear(&self, by: &str) {
        let Ok(mut log) = self.0.lock() else {
            return;
        };
        let now = unix_now_ms();
        for a in log.alarms.iter_mut().filter(|a| a.cleared_by.is_none()) {
            a.cleared_by = Some(by.to_string());
            a.cleared_unix_ms = Some(now);
        }
    }

    /// The newest alarm not yet cleared, if any.
    pub fn latest_active(&self) -> Option<Alarm> {
        let log = self.0.lock().ok()?;
        log.alarms
            .iter()
            .rev()
            .find(|a| a.cleared_by.is_none())
            .cloned()
    }

    /// The list now.
    pub fn snapshot(&self) -> AlarmsResponse {
        let Ok(log) = self.0.lock() else {
            return AlarmsResponse {
                alarms: Vec::new(),
                raised: 0,
                dropped: 0,
                active: 0,
            };
        };
        AlarmsResponse {
            alarms: log.alarms.iter().cloned().collect(),
            raised: log.raised,
            dropped: log.raised - log.alarms.len() as u64,
            active: log.alarms.iter().filter(|a| a.cleared_by.is_none()).count(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alarms_are_kept_cleared_by_whom_and_the_oldest_dropped() {
        let log = AlarmLog::default();
        let drive = DriveMonitor::new(false);
        log.raise(FaultKind::Drive, false, 65281.0, 1.5, &drive);
        log.raise(FaultKind::JointSpeed, true, 13.0, 2.0, &drive);
        let s = log.snapshot();
        assert_eq!((s.raised, s.dropped, s.active), (2, 0, 2));
        assert_eq!(s.alarms[0].id, 1);
        assert_eq!(
            s.alarms[0].detail,
            "drive fault code 0xFF01: device specific: the simulated plant cannot continue"
        );
        assert_eq!(s.alarms[0].reaction, "torque off");
        assert_eq!(s.alarms[1].reaction, "controlled stop, then torque off");
        log.raise_estop(2.5);
        assert_eq!(log.snapshot().alarms[2].kind, "e-stop");
        log.clear("operator (lease abc)");
        log.raise(FaultKind::Overruns, true, 21.0, 3.0, &drive);
        let s = log.snapshot();
        assert_eq!(s.active, 1);
        assert_eq!(
            s.alarms[2].cleared_by.as_deref(),
            Some("operator (lease abc)")
        );
        assert!(s.alarms[2].cleared_unix_ms.is_some());
        assert!(s.alarms[3].cleared_by.is_none());
        for _ in 0..AlarmLog::CAPACITY {
            log.raise(FaultKind::Workspace, false, 0.01, 4.0, &drive);
        }
        let s = log.snapshot();
        assert_eq!(s.alarms.len(), AlarmLog::CAPACITY);
        assert_eq!(s.dropped, 4);
        assert_eq!(s.alarms[0].id, 5);
    }

    /// The simulated drive's watchdog is raised as the host stall it is, with its remedy.
    #[test]
    fn a_simulated_watchdog_alarm_says_the_loop_stalled() {
        let log = AlarmLog::default();
        let drive = DriveMonitor::new(false);
        drive.publish_sim_watchdog(0.043, 0.006, 3);
        log.raise(
            FaultKind::Drive,
            false,
            f64::from(trident_runtime::SIM_WATCHDOG),
            1.0,
            &drive,
        );
        let alarm = &log.snapshot().alarms[0];
        assert!(
            alarm.detail.contains("0x8130")
                && alarm.detail.contains("no torque for 43 ms")
                && alarm.detail.contains("--sim-watchdog-periods"),
            "{alarm:?}"
        );
        assert!(alarm.remedy.contains("--sim-watchdog-periods"), "{alarm:?}");
    }
}
