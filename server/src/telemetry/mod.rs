//! The channels Trident publishes — one set, with one set of schemas, shared by the live
//! Foxglove view ([`crate::foxglove`]) and every run's MCAP recording ([`mcap_run`]).
//!
//! # Layout
//! - Topics: [`STATE_TOPIC`] (every cycle, JSON with a JSON schema: the recorded run's row, so
//!   Foxglove's Plot panel plots `/trident/state.ex` by field), [`SCENE_TOPIC`] (every cycle,
//!   `foxglove.SceneUpdate`), [`EVENTS_TOPIC`] (`foxglove.Log`), [`ROBOT_TOPIC`] (the robot
//!   description, once; latched in the live view).
//! - `state`: the state message and its JSON schema.
//! - `scene`: the mechanism as scene entities (per cycle: chains and reference; when they
//!   change: bases, workspace outline, desired path).
//! - [`event_text`]: what an event of the loop says, at which level (also the rerun sink's).
//! - `faults`: [`FaultFacts`], a fault event in engineering terms (the value against its limit,
//!   for how long, the controller and gains in effect).
//! - `mcap_run`: a run as an MCAP file, written chunk by chunk (crash-tolerant) and read back.
//!
//! # Example
//! ```
//! use trident::telemetry::{self, state};
//! use trident_runtime::{Mode, Sample};
//!
//! let sample = Sample { seq: 3, mode: Mode::Running, ..Sample::default() };
//! let mut buf = Vec::new();
//! state::encode(&trident::run_row::RunRow::from_sample(&sample), &mut buf);
//! let back: serde_json::Value = serde_json::from_slice(&buf).unwrap();
//! assert_eq!(back["seq"], 3);
//! assert_eq!(back["mode"], "running");
//! assert_eq!(telemetry::STATE_TOPIC, "/trident/state");
//! ```

pub mod faults;
pub mod loop_record;
pub mod mcap_run;
pub mod scene;
pub mod state;

use trident_control::ControllerGains;
use trident_runtime::{Event, EventKind, FaultKind, Mode};

pub use faults::FaultFacts;

/// Every cycle: the sample (JSON, schema [`state::SCHEMA_NAME`]).
pub const STATE_TOPIC: &str = "/trident/state";
/// Every cycle: the mechanism (`foxglove.SceneUpdate`, protobuf).
pub const SCENE_TOPIC: &str = "/trident/scene";
/// Mode changes, faults, gains changes, trajectories (`foxglove.Log`, protobuf).
pub const EVENTS_TOPIC: &str = "/trident/events";
/// The robot description and the loop's settings (JSON), once.
pub const ROBOT_TOPIC: &str = "/trident/robot";
/// The name every `foxglove.Log` message carries.
pub const LOG_NAME: &str = "trident";
/// The scene's frame.
pub const FRAME_ID: &str = "trident";

/// How serious an event is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Normal operation.
    Info,
    /// Needs attention (e-stop).
    Warn,
    /// A fault.
    Error,
}

impl Level {
    /// As `foxglove.Log`'s level.
    pub fn foxglove(self) -> foxglove::messages::log::Level {
        use foxglove::messages::log::Level as L;
        match self {
            Level::Info => L::Info,
            Level::Warn => L::Warning,
            Level::Error => L::Error,
        }
    }
}

/// The level a mode change deserves.
pub fn mode_level(to: Mode) -> Level {
    match to {
        Mode::Fault => Level::Error,
        Mode::EStop => Level::Warn,
        _ => Level::Info,
    }
}

/// The text of a gains change.
pub fn gains_text(version: u64, gains: &ControllerGains) -> String {
    format!(
        "gains v{version}: {}",
        serde_json::to_string(gains).unwrap_or_default()
    )
}

/// What an event of the loop says: mode changes, faults with kind, detail and reaction, gains
/// changes with their values (`gains_of` looks a version up), trajectories loaded and done.
/// `None` for the empty record.
pub fn event_text(
    e: &Event,
    gains_of: impl FnOnce(u64) -> Option<ControllerGains>,
) -> Option<(Level, String)> {
    Some(match e.kind {
        EventKind::None => return None,
        EventKind::ModeChanged { from, to } => (
            mode_level(to),
            format!("mode {} → {}", from.name(), to.name()),
        ),
        EventKind::Fault {
            kind,
            controlled_stop,
            ..
        } => (
            Level::Error,
            format!(
                "fault {}: {}; {}",
                kind.name(),
                FaultFacts::of(&e.kind).map_or_else(String::new, |f| f.text()),
                FaultKind::reaction_text(controlled_stop)
            ),
        ),
        EventKind::GainsChanged { version, kind } => (
            Level::Info,
            gains_of(version).map_or_else(
                || format!("gains v{version}: {}", kind.name()),
                |g| gains_text(version, &g),
            ),
        ),
        EventKind::TrajectoryLoaded {
            version,
            duration_s,
        } => (
            Level::Info,
            format!("trajectory v{version} loaded ({duration_s:.3} s with its approach)"),
        ),
        EventKind::TrajectoryDone { version } => {
            (Level::Info, format!("trajectory v{version} done"))
        }
    })
}

/// A `foxglove.Log` message.
pub fn log_message(level: Level, text: &str, log_time_ns: u64) -> foxglove::messages::Log {
    foxglove::messages::Log {
        timestamp: Some(timestamp(log_time_ns)),
        level: level.foxglove() as i32,
        message: text.to_string(),
        name: LOG_NAME.into(),
        file: String::new(),
        line: 0,
    }
}

/// A time in nanoseconds since the epoch as a Foxglove timestamp.
pub fn timestamp(ns: u64) -> foxglove::messages::Timestamp {
    foxglove::messages::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// The calling thread's CPU time [ns]: what a feed or writer costs, not counting the time
/// other threads had the CPU (0 where the clock cannot be read).
pub fn thread_cpu_ns() -> u64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID).map_or(0, |t| {
        t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64
    })
}

/// A feed's readers on the sample and event rings: made before the loop starts, a feed sees
/// its first cycle.
pub struct FeedReaders {
    /// Every cycle's sample.
    pub samples: trident_runtime::RingReader<trident_runtime::Sample>,
    /// The loop's events.
    pub events: trident_runtime::RingReader<trident_runtime::Event>,
}

impl FeedReaders {
    /// Readers on `handle`'s rings.
    pub fn new(handle: &trident_runtime::RuntimeHandle) -> Self {
        Self {
            samples: handle.subscribe(),
            events: handle.subscribe_events(),
        }
    }
}

/// Now, in nanoseconds since the Unix epoch.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Now, in milliseconds since the Unix epoch (the `*_unix_ms` fields of manifests, jobs,
/// alarms and the fleet's messages).
pub fn unix_now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The Unix time [ns] of control time 0 of the loop that produced `s`: the cycle's start on
/// `CLOCK_MONOTONIC` (its `timestamp_ns`) carried over to the Unix clock, so a message's log time
/// is when its cycle ran (what latency is measured from). A sample without a stamp (a virtual
/// clock) is taken as just read.
pub fn anchor_ns(s: &trident_runtime::Sample) -> u64 {
    let unix = unix_now_ns() as i128;
    let control_ns = (s.time_s.max(0.0) * 1e9) as i128;
    let monotonic = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as i128 * 1_000_000_000 + t.tv_nsec() as i128);
    let cycle_unix = match monotonic {
        Ok(now) if s.timestamp_ns > 0 && (s.timestamp_ns as i128) <= now => {
            unix - (now - s.timestamp_ns as i128)
        }
        _ => unix,
    };
    (cycle_unix - control_ns).max(0) as u64
}

/// A message's log time: the control time `t_s` on a clock anchored at `anchor_ns` (the Unix
/// time of control time 0), so a run's messages are in cycle order whatever the wall clock does.
pub fn log_time_ns(anchor_ns: u64, t_s: f64) -> u64 {
    anchor_ns.saturating_add((t_s.max(0.0) * 1e9).round() as u64)
}

/// The robot channel's message: the description and what the loop runs with.
pub fn robot_message(
    robot: &trident_control::RobotDescription,
    period_s: f64,
    outline_m: &[[f64; 2]],
) -> Vec<u8> {
    serde_json::to_vec(&serde_json::json!({
        "software_version": env!("CARGO_PKG_VERSION"),
        "period_s": period_s,
        "description": robot,
        "workspace_outline_m": outline_m,
    }))
    .unwrap_or_default()
}

/// The robot channel's JSON schema.
pub const ROBOT_SCHEMA: &str = r#"{"title":"trident.Robot","type":"object","properties":{"software_version":{"type":"string"},"period_s":{"type":"number","description":"control period [s]"},"description":{"type":"object","description":"the robot description (robots/default.toml's fields)"},"workspace_outline_m":{"type":"array","description":"the workspace boundary that keeps the singularity margins [m]","items":{"type":"array","items":{"type":"number"}}}}}"#;
/// The robot channel's schema name.
pub const ROBOT_SCHEMA_NAME: &str = "trident.Robot";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_event_kind_has_a_text_and_gains_carry_their_values() {
        let gains = ControllerGains::default_for(trident_control::ControllerKind::Nct);
        let event = |kind| Event {
            kind,
            ..Event::default()
        };
        let (level, text) = event_text(
            &event(EventKind::GainsChanged {
                version: 4,
                kind: trident_control::ControllerKind::Nct,
            }),
            |v| (v == 4).then_some(gains),
        )
        .unwrap();
        assert_eq!(level, Level::Info);
        assert!(text.starts_with("gains v4: {"), "{text}");
        let (level, text) = event_text(
            &event(EventKind::Fault {
                kind: FaultKind::Drive,
                controlled_stop: false,
                detail: 0x8130 as f64,
                limit: f64::NAN,
                duration_s: 0.0,
                which: 1,
                controller: trident_control::ControllerKind::Nct,
                gains_version: 1,
            }),
            |_| None,
        )
        .unwrap();
        assert_eq!(level, Level::Error);
        assert!(
            text.contains("fault drive") && text.contains("0x8130"),
            "{text}"
        );
        assert!(event_text(&event(EventKind::None), |_| None).is_none());
    }

    /// The shipped Foxglove layout (`assets/foxglove/trident-layout.json`) plots fields the
    /// state message has and shows topics Trident publishes.
    #[test]
    fn the_foxglove_layout_names_only_what_is_published() {
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../../../assets/foxglove/trident-layout.json"))
                .unwrap();
        let panels = layout["configById"].as_object().unwrap();
        let mut plotted = 0;
        for (id, config) in panels {
            for path in config["paths"].as_array().into_iter().flatten() {
                let value = path["value"].as_str().unwrap();
                let field = value
                    .strip_prefix("/trident/state.")
                    .unwrap_or_else(|| panic!("{id}: {value}"));
                assert!(crate::run_row::COLUMNS.contains(&field), "{id}: {field}");
                plotted += 1;
            }
        }
        assert_eq!(plotted, 7);
        assert_eq!(panels["RosOut!events"]["topicToRender"], EVENTS_TOPIC);
        assert!(
            panels["3D!trident"]["topics"][SCENE_TOPIC]["visible"]
                .as_bool()
                .unwrap()
        );
        assert_eq!(panels["3D!trident"]["followTf"], FRAME_ID);
        // Every panel the layout tree names is configured.
        let tree = layout["layout"].to_string();
        for id in panels.keys() {
            assert!(tree.contains(&format!("\"{id}\"")), "{id} is not placed");
        }
    }

    #[test]
    fn log_times_follow_control_time_from_the_anchor() {
        assert_eq!(log_time_ns(1_000, 0.002), 2_001_000);
        assert_eq!(log_time_ns(1_000, -1.0), 1_000);
        let ts = timestamp(3_000_000_007);
        assert_eq!((ts.sec(), ts.nsec()), (3, 7));
    }
}
