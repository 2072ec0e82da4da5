//! The robot as the API and the fleet show it: its description, controller, drive, runs and
//! events, and the loop's refusals in the station's own terms (a stable code, the words, and
//! what kind of refusal it is, which the HTTP side turns into a status).

use serde_json::{Value, json};
use trident_runtime::{Event, EventKind};

/// An event as a stream message.
pub fn event_json(e: &Event) -> Value {
    let mut v = match e.kind {
        EventKind::None => json!({"event": "none"}),
        EventKind::ModeChanged { from, to } => {
            json!({"event": "mode-changed", "from": from.name(), "to": to.name()})
        }
        EventKind::Fault {
            kind,
            controlled_stop,
            detail,
        } => json!({
            "event": "fault",
            "kind": kind.name(),
            "controlled_stop": controlled_stop,
            "detail": if detail.is_finite() { json!(detail) } else { Value::Null },
            "detail_meaning": kind.detail_meaning(),
            "detail_text": kind.describe_detail(detail),
        }),
        EventKind::GainsChanged { version, kind } => {
            json!({"event": "gains-changed", "version": version, "kind": kind.name()})
        }
        EventKind::TrajectoryLoaded {
            version,
            duration_s,
        } => json!({"event": "trajectory-loaded", "version": version, "duration_s": duration_s}),
        EventKind::TrajectoryDone { version } => {
            json!({"event": "trajectory-done", "version": version})
        }
    };
    v["type"] = json!("event");
    v["seq"] = json!(e.seq);
    v["t"] = json!(e.time_s);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drive fault's code went to the page as a float ("drive fault code 6.53e+4"); the event
    /// now carries it in hex with the drive's meaning.
    #[test]
    fn regression_a_drive_fault_code_showed_as_a_float() {
        let e = Event {
            kind: EventKind::Fault {
                kind: trident_runtime::FaultKind::Drive,
                controlled_stop: false,
                detail: 65281.0,
            },
            ..Event::default()
        };
        let v = event_json(&e);
        assert_eq!(v["event"], "fault");
        assert_eq!(
            v["detail_text"],
            "drive fault code 0xFF01: device specific: the simulated plant cannot continue"
        );
    }
}
