//! A fault event of the loop in engineering terms: the value measured against the limit it
//! crossed, for how long, on which joint, and the controller and gains version in effect —
//! "following error 4.8 mm > 3 mm limit for 20 ms, on NCT gains v3". The alarm list, the event
//! log, the rerun sink and the Foxglove feed all say it so. Off the loop (it allocates).

use serde::Serialize;
use trident_control::ControllerKind;
use trident_runtime::{EventKind, FaultKind};

/// What a fault event of the loop carries, as plain values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FaultFacts {
    /// Which fault.
    pub kind: FaultKind,
    /// Whether the reaction stopped under control before torque off.
    pub controlled_stop: bool,
    /// The measured value (see [`FaultKind::detail_meaning`]).
    pub detail: f64,
    /// The limit it crossed, in the same unit (NaN: none).
    pub limit: f64,
    /// How long the condition had held [s].
    pub duration_s: f64,
    /// Which joint, actuator, margin or way of failing (see the event's `which`; 0: none).
    pub which: u8,
    /// The law in effect.
    pub controller: ControllerKind,
    /// The gains version in effect (0: unknown).
    pub gains_version: u64,
}

impl FaultFacts {
    /// The facts of a fault event; `None` for any other event.
    pub fn of(event: &EventKind) -> Option<Self> {
        match *event {
            EventKind::Fault {
                kind,
                controlled_stop,
                detail,
                limit,
                duration_s,
                which,
                controller,
                gains_version,
            } => Some(Self {
                kind,
                controlled_stop,
                detail,
                limit,
                duration_s,
                which,
                controller,
                gains_version,
            }),
            _ => None,
        }
    }

    /// A fault known only by its kind and detail value (no limit, no controller).
    pub fn bare(kind: FaultKind, controlled_stop: bool, detail: f64) -> Self {
        Self {
            kind,
            controlled_stop,
            detail,
            limit: f64::NAN,
            duration_s: 0.0,
            which: 0,
            controller: ControllerKind::Nct,
            gains_version: 0,
        }
    }

    /// The measurement against its limit, in engineering units ("following error 4.8 mm > 3 mm
    /// limit for 20 ms"); `None` for the faults whose detail is a code, a flag, or has no limit
    /// (a drive's fault code, a value that was not a number, a communication failure): those
    /// are the drive's words ([`FaultKind::describe_detail`] or the drive monitor's).
    pub fn measured_text(&self) -> Option<String> {
        let (d, limit, held) = (self.detail, self.limit, self.duration_s);
        let has_limit = limit.is_finite();
        let which = self.which;
        Some(match self.kind {
            FaultKind::FollowingError if has_limit => format!(
                "following error {} > {} limit for {}",
                mm(d),
                mm(limit),
                seconds(held)
            ),
            FaultKind::JointSpeed if has_limit => format!(
                "{}speed {} rad/s > {} rad/s limit",
                if which > 0 {
                    format!("joint {which} ")
                } else {
                    "joint ".to_string()
                },
                number(d, 2),
                number(limit, 2)
            ),
            FaultKind::TorqueLimit if has_limit => format!(
                "{} at the torque limit for {} (allowed {})",
                if which > 0 {
                    format!("actuator {which}")
                } else {
                    "an actuator".to_string()
                },
                seconds(held),
                seconds(limit)
            ),
            FaultKind::StaleFeedback if has_limit => format!(
                "drive feedback {} old > {} limit",
                seconds(d),
                seconds(limit)
            ),
            FaultKind::Workspace if !d.is_finite() => {
                "the estimate left the reachable workspace".to_string()
            }
            FaultKind::Workspace if has_limit => format!(
                "{} {} < {} limit",
                if which == 2 {
                    "parallel-singularity margin σmin(U)"
                } else {
                    "serial-singularity margin min |sin θb|"
                },
                number(d, 3),
                number(limit, 3)
            ),
            FaultKind::Overruns if has_limit => format!(
                "{} consecutive overruns > {} allowed",
                number(d, 0),
                number(limit, 0)
            ),
            FaultKind::EnableTimeout if has_limit => format!(
                "the drive did not enable within {} (waited {})",
                seconds(limit),
                seconds(d)
            ),
            FaultKind::StopTimeout if has_limit && which == 2 => format!(
                "{} m/s > {} m/s during the fault stop, {} into it: the stop was not slowing the \
                 robot",
                number(d, 3),
                number(limit, 3),
                seconds(held)
            ),
            FaultKind::StopTimeout if has_limit => format!(
                "still moving at {} m/s (standstill below {} m/s) after {} of stopping",
                number(d, 3),
                number(limit, 3),
                seconds(held)
            ),
            _ => return None,
        })
    }

    /// The controller and gains in effect (", on NCT gains v3"); empty when unknown.
    pub fn context_text(&self) -> String {
        if self.gains_version == 0 {
            return String::new();
        }
        format!(
            ", on {} gains v{}",
            self.controller.name().to_uppercase(),
            self.gains_version
        )
    }

    /// The whole detail: [`measured_text`](Self::measured_text), or else the detail value in
    /// words ([`FaultKind::describe_detail`]), then the controller in effect.
    pub fn text(&self) -> String {
        self.text_with(|kind, detail| kind.describe_detail(detail))
    }

    /// [`text`](Self::text) with the words of a code or flag from `describe` (the drive's own
    /// explanation, e.g. the drive monitor's).
    pub fn text_with(&self, describe: impl FnOnce(FaultKind, f64) -> String) -> String {
        let measured = self
            .measured_text()
            .unwrap_or_else(|| describe(self.kind, self.detail));
        format!("{measured}{}", self.context_text())
    }
}

/// `x` with at most `decimals` decimals, trailing zeros dropped ("4.8", "3", "0.25").
fn number(x: f64, decimals: usize) -> String {
    if !x.is_finite() {
        return "none".to_string();
    }
    let text = format!("{x:.decimals$}");
    let text = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    };
    if text == "-0" { "0".to_string() } else { text }
}

/// A length in millimetres (`x` in metres), to 0.1 mm (0.01 mm below 1 mm).
fn mm(x_m: f64) -> String {
    let v = x_m * 1e3;
    format!("{} mm", number(v, if v.abs() < 1.0 { 2 } else { 1 }))
}

/// A duration in ms below 1 s (to 0.1 ms below 10 ms), else in s.
fn seconds(s: f64) -> String {
    if !s.is_finite() {
        return "an unknown time".to_string();
    }
    if s.abs() < 1.0 {
        let ms = s * 1e3;
        format!("{} ms", number(ms, if ms.abs() < 10.0 { 1 } else { 0 }))
    } else {
        format!("{} s", number(s, 2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fault(kind: FaultKind, detail: f64, limit: f64, duration_s: f64, which: u8) -> FaultFacts {
        FaultFacts {
            limit,
            duration_s,
            which,
            gains_version: 3,
            ..FaultFacts::bare(kind, true, detail)
        }
    }

    #[test]
    fn a_fault_reads_in_engineering_terms() {
        assert_eq!(
            fault(FaultKind::FollowingError, 0.0048, 0.003, 0.02, 0).text(),
            "following error 4.8 mm > 3 mm limit for 20 ms, on NCT gains v3"
        );
        assert_eq!(
            fault(FaultKind::JointSpeed, 13.04, 12.0, 0.0, 2).text(),
            "joint 2 speed 13.04 rad/s > 12 rad/s limit, on NCT gains v3"
        );
        assert_eq!(
            fault(FaultKind::TorqueLimit, 0.2, 0.2, 0.2, 1).text(),
            "actuator 1 at the torque limit for 200 ms (allowed 200 ms), on NCT gains v3"
        );
        assert_eq!(
            fault(FaultKind::StaleFeedback, 0.0253, 0.02, 0.0253, 0).text(),
            "drive feedback 25 ms old > 20 ms limit, on NCT gains v3"
        );
        assert_eq!(
            fault(FaultKind::Workspace, 0.0412, 0.05, 0.0, 1).text(),
            "serial-singularity margin min |sin θb| 0.041 < 0.05 limit, on NCT gains v3"
        );
        assert_eq!(
            fault(FaultKind::StopTimeout, 0.12, 0.01, 1.02, 1).text(),
            "still moving at 0.12 m/s (standstill below 0.01 m/s) after 1.02 s of stopping, on \
             NCT gains v3"
        );
        // A drive's code keeps the drive's words.
        assert_eq!(
            FaultFacts::bare(FaultKind::Drive, false, 65281.0).text(),
            "drive fault code 0xFF01: device specific: the simulated plant cannot continue"
        );
        assert_eq!(number(-0.0001, 2), "0");
        assert_eq!(mm(0.00025), "0.25 mm");
        assert_eq!(seconds(0.0046), "4.6 ms");
    }
}
