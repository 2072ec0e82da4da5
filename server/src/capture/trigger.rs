//! What starts a capture's window: a signal crossing a level, or an occasion (a fault, an
//! e-stop, a change of mode, the operator's request). Pure: [`Trigger::fires`] looks at two
//! consecutive cycles.

use serde::{Deserialize, Serialize};
use trident_runtime::{FaultKind, Mode};

use super::signal::Signal;
use crate::run_row::RunRow;

/// Which way a level must be crossed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Edge {
    /// previous < level ≤ current.
    #[default]
    Rising,
    /// previous > level ≥ current.
    Falling,
    /// Either of them.
    Either,
}

/// An occasion that triggers without a level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Occasion {
    /// The cycle a fault latches.
    Fault,
    /// The cycle the robot enters e-stop.
    Estop,
    /// Any change of the supervisor's mode.
    Mode,
    /// Only `POST /api/captures/{id}/trigger`.
    Manual,
}

/// A capture's trigger: `{signal, level, edge}` or `{on}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(untagged, deny_unknown_fields)]
pub enum Trigger {
    /// `signal` crossing `level` (in the signal's unit) on `edge`.
    Level {
        /// The column watched.
        signal: Signal,
        /// The level, in the signal's unit.
        level: f64,
        /// Which way (rising by default).
        #[serde(default)]
        edge: Edge,
    },
    /// An occasion.
    On {
        /// Which.
        on: Occasion,
    },
}

impl Trigger {
    /// Whether `current`, the cycle after `previous`, is the trigger's cycle. A level crossing
    /// needs both values finite.
    pub fn fires(&self, previous: &RunRow, current: &RunRow) -> bool {
        match *self {
            Trigger::Level {
                signal,
                level,
                edge,
            } => {
                let (a, b) = (signal.of(previous), signal.of(current));
                let rising = a < level && level <= b;
                let falling = a > level && level >= b;
                match edge {
                    Edge::Rising => rising,
                    Edge::Falling => falling,
                    Edge::Either => rising || falling,
                }
            }
            Trigger::On { on } => match on {
                Occasion::Fault => {
                    current.fault != FaultKind::None && previous.fault == FaultKind::None
                }
                Occasion::Estop => current.mode == Mode::EStop && previous.mode != Mode::EStop,
                Occasion::Mode => current.mode != previous.mode,
                Occasion::Manual => false,
            },
        }
    }

    /// What the trigger is, in words (`xd rising through 0.3`, `fault`).
    pub fn describe(&self) -> String {
        match self {
            Trigger::Level {
                signal,
                level,
                edge,
            } => format!(
                "{} {} through {level}",
                signal.name(),
                match edge {
                    Edge::Rising => "rising",
                    Edge::Falling => "falling",
                    Edge::Either => "crossing",
                }
            ),
            Trigger::On { on } => match on {
                Occasion::Fault => "fault".into(),
                Occasion::Estop => "e-stop".into(),
                Occasion::Mode => "mode change".into(),
                Occasion::Manual => "manual".into(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(xd: f64) -> RunRow {
        let mut r = RunRow::from_sample(&trident_runtime::Sample::default());
        r.xd = xd;
        r
    }

    fn level(level: f64, edge: Edge) -> Trigger {
        Trigger::Level {
            signal: Signal::Xd,
            level,
            edge,
        }
    }

    #[test]
    fn a_rising_edge_fires_on_the_cycle_that_reaches_the_level_and_not_before() {
        let t = level(1.0, Edge::Rising);
        assert!(!t.fires(&row(0.5), &row(0.9)));
        assert!(t.fires(&row(0.9), &row(1.0)), "previous < level <= current");
        assert!(t.fires(&row(0.9), &row(1.5)));
        assert!(!t.fires(&row(1.0), &row(1.5)), "already at the level");
        assert!(!t.fires(&row(1.5), &row(0.5)), "falling");
        assert!(!t.fires(&row(f64::NAN), &row(1.5)));
    }

    #[test]
    fn falling_and_either_edges_mirror_it() {
        let f = level(1.0, Edge::Falling);
        assert!(f.fires(&row(1.1), &row(1.0)));
        assert!(!f.fires(&row(1.0), &row(0.5)));
        assert!(!f.fires(&row(0.5), &row(1.5)));
        let e = level(1.0, Edge::Either);
        assert!(e.fires(&row(1.1), &row(1.0)));
        assert!(e.fires(&row(0.9), &row(1.0)));
        assert!(!e.fires(&row(0.9), &row(0.95)));
    }

    #[test]
    fn occasions_fire_on_the_cycle_of_the_change() {
        let mut a = row(0.0);
        let mut b = row(0.0);
        a.mode = Mode::Running;
        b.mode = Mode::Running;
        let fault = Trigger::On {
            on: Occasion::Fault,
        };
        let mode = Trigger::On { on: Occasion::Mode };
        let estop = Trigger::On {
            on: Occasion::Estop,
        };
        assert!(!fault.fires(&a, &b) && !mode.fires(&a, &b) && !estop.fires(&a, &b));
        b.mode = Mode::Fault;
        b.fault = FaultKind::FollowingError;
        assert!(fault.fires(&a, &b) && mode.fires(&a, &b) && !estop.fires(&a, &b));
        assert!(!fault.fires(&b, &b), "latched already");
        b.mode = Mode::EStop;
        b.fault = FaultKind::None;
        assert!(estop.fires(&a, &b));
        assert!(
            !Trigger::On {
                on: Occasion::Manual
            }
            .fires(&a, &b)
        );
    }

    #[test]
    fn the_json_shapes_of_the_issue_parse() {
        let t: Trigger =
            serde_json::from_str(r#"{"signal":"xd","level":0.3,"edge":"falling"}"#).unwrap();
        assert_eq!(t, level(0.3, Edge::Falling));
        let t: Trigger = serde_json::from_str(r#"{"signal":"ex","level":0.001}"#).unwrap();
        assert!(matches!(
            t,
            Trigger::Level {
                edge: Edge::Rising,
                ..
            }
        ));
        let t: Trigger = serde_json::from_str(r#"{"on":"estop"}"#).unwrap();
        assert_eq!(
            t,
            Trigger::On {
                on: Occasion::Estop
            }
        );
        assert!(serde_json::from_str::<Trigger>(r#"{"signal":"mode","level":1}"#).is_err());
        assert!(serde_json::from_str::<Trigger>(r#"{"on":"sometimes"}"#).is_err());
    }
}
