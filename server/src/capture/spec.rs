//! `POST /api/captures`'s body and its checks: pure, apart from the loop's period and how
//! much history the flight recorder keeps.

use serde::{Deserialize, Serialize};

use super::signal::Signal;
use super::trigger::Trigger;

/// How a capture re-arms, as on an oscilloscope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum CaptureMode {
    /// One window, then done (re-armed on request).
    #[default]
    Single,
    /// A window at every trigger: re-armed after each, the newest window kept.
    Normal,
    /// As normal, and a window taken anyway when no trigger came for one duration.
    Auto,
}

/// What an operator asks for (`POST /api/captures`).
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CaptureRequest {
    /// Column names of the run CSV (`xd`, `x`, `ex`, `tau1`, …), 1 to 20, each once.
    pub signals: Vec<String>,
    /// `{signal, level, edge}` or `{on: fault|estop|mode|manual}`.
    pub trigger: Trigger,
    /// Share of the window before the trigger cycle [%], 0 to 100 (default 20).
    #[serde(default = "default_pre_trigger")]
    pub pre_trigger_percent: f64,
    /// The window's length [s], above 0 and at most [`MAX_DURATION_S`].
    pub duration_s: f64,
    /// Single, normal or auto (default single).
    #[serde(default)]
    pub mode: CaptureMode,
}

fn default_pre_trigger() -> f64 {
    20.0
}

/// The longest window a capture may take [s].
pub const MAX_DURATION_S: f64 = 60.0;

/// A checked request, in cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSpec {
    /// The signals, in the order asked.
    pub signals: Vec<Signal>,
    /// The trigger.
    pub trigger: Trigger,
    /// Share before the trigger [%].
    pub pre_trigger_percent: f64,
    /// The window [s].
    pub duration_s: f64,
    /// How it re-arms.
    pub mode: CaptureMode,
    /// Cycles in the window: round(duration / period).
    pub rows: usize,
    /// Cycles before the trigger cycle: round(pre / 100 · duration / period); the trigger
    /// cycle is this row of the window (from 0).
    pub pre_rows: usize,
}

impl CaptureRequest {
    /// Check it for a loop of `period_s` whose history holds `history_rows` cycles (the
    /// pre-trigger part comes from there); the message names the field.
    pub fn check(&self, period_s: f64, history_rows: usize) -> Result<CaptureSpec, String> {
        if self.signals.is_empty() || self.signals.len() > Signal::ALL.len() {
            return Err(format!(
                "signals needs 1 to {} column names",
                Signal::ALL.len()
            ));
        }
        let mut signals = Vec::with_capacity(self.signals.len());
        for name in &self.signals {
            let Some(s) = Signal::parse(name) else {
                return Err(format!(
                    "signals: `{name}` is not a numeric column of the run CSV (one of {})",
                    Signal::ALL.map(Signal::name).join(", ")
                ));
            };
            if signals.contains(&s) {
                return Err(format!("signals: `{name}` is given twice"));
            }
            signals.push(s);
        }
        if let Trigger::Level { level, .. } = self.trigger
            && !level.is_finite()
        {
            return Err("trigger.level must be finite".into());
        }
        if !(self.pre_trigger_percent.is_finite()
            && (0.0..=100.0).contains(&self.pre_trigger_percent))
        {
            return Err(format!(
                "pre_trigger_percent must be between 0 and 100, got {}",
                self.pre_trigger_percent
            ));
        }
        if !(self.duration_s.is_finite()
            && self.duration_s > 0.0
            && self.duration_s <= MAX_DURATION_S)
        {
            return Err(format!(
                "duration_s must be above 0 and at most {MAX_DURATION_S} s, got {}",
                self.duration_s
            ));
        }
        let rows = (self.duration_s / period_s).round() as usize;
        if rows < 2 {
            return Err(format!(
                "duration_s must be at least two cycles ({} s), got {}",
                2.0 * period_s,
                self.duration_s
            ));
        }
        let pre_rows =
            ((self.pre_trigger_percent / 100.0) * self.duration_s / period_s).round() as usize;
        let pre_rows = pre_rows.min(rows - 1);
        if pre_rows > history_rows {
            return Err(format!(
                "the pre-trigger part ({:.3} s) is longer than the history kept ({:.3} s: \
                 scope.flight_recorder_s)",
                pre_rows as f64 * period_s,
                history_rows as f64 * period_s
            ));
        }
        Ok(CaptureSpec {
            signals,
            trigger: self.trigger,
            pre_trigger_percent: self.pre_trigger_percent,
            duration_s: self.duration_s,
            mode: self.mode,
            rows,
            pre_rows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::trigger::{Edge, Occasion};

    fn request(json: &str) -> CaptureRequest {
        serde_json::from_str(json).unwrap()
    }

    #[test]
    fn the_trigger_row_is_the_rounded_pre_trigger_share_of_the_window() {
        let r = request(
            r#"{"signals":["xd","x"],"trigger":{"signal":"xd","level":0.3},"pre_trigger_percent":25,"duration_s":1.0,"mode":"normal"}"#,
        );
        let s = r.check(0.002, 5000).unwrap();
        assert_eq!((s.rows, s.pre_rows), (500, 125));
        assert_eq!(s.signals, vec![Signal::Xd, Signal::X]);
        assert_eq!(s.mode, CaptureMode::Normal);
        assert!(matches!(
            s.trigger,
            Trigger::Level {
                edge: Edge::Rising,
                ..
            }
        ));
        let r = request(r#"{"signals":["ex"],"trigger":{"on":"fault"},"duration_s":0.1}"#);
        let s = r.check(0.002, 5000).unwrap();
        assert_eq!((s.rows, s.pre_rows, s.mode), (50, 10, CaptureMode::Single));
        assert_eq!(
            s.trigger,
            Trigger::On {
                on: Occasion::Fault
            }
        );
    }

    #[test]
    fn bad_requests_name_their_field() {
        let check = |json: &str| request(json).check(0.002, 500).unwrap_err();
        assert!(
            check(r#"{"signals":[],"trigger":{"on":"manual"},"duration_s":1}"#).contains("signals")
        );
        assert!(
            check(r#"{"signals":["mode"],"trigger":{"on":"manual"},"duration_s":1}"#)
                .contains("`mode`")
        );
        assert!(
            check(r#"{"signals":["x","x"],"trigger":{"on":"manual"},"duration_s":1}"#)
                .contains("twice")
        );
        assert!(
            check(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":61}"#)
                .contains("duration_s")
        );
        assert!(
            check(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":0.001}"#)
                .contains("two cycles")
        );
        assert!(check(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":1,"pre_trigger_percent":101}"#).contains("pre_trigger_percent"));
        assert!(check(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":10,"pre_trigger_percent":50}"#).contains("history"));
        assert!(
            serde_json::from_str::<CaptureRequest>(
                r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":1,"extra":1}"#
            )
            .is_err()
        );
    }
}
