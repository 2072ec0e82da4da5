//! The recording's layout: entity paths, timelines, and what is logged once (static).
//!
//! ```text
//! robot/bases  robot/workspace          static: where the chains stand, where they may go
//! robot/chains                          per cycle: three strips base → passive joint → end-effector
//! robot/end_effector  robot/reference   per cycle: actual (estimated) and desired position
//! robot/path                            each loaded trajectory's desired path, when loaded
//! tracking/error                        per cycle: x and y [mm], one plot
//! tracking/lyapunov                     per cycle: Theorem 1's V
//! torque                                per cycle: τ1, τ2, τ3 [N·m], one plot
//! loop/mode                             per cycle: the mode's code (0 disabled … 7 fault)
//! loop/period_error  loop/compute       per cycle [µs] (live and recorded runs)
//! events                                text log: mode changes, faults, gains, trajectories
//! ```
//! The viewer's default layout then gives one 2D view of `robot/**` and a time-series view per
//! group (`tracking`, `torque`, `loop`) and the text log, without a blueprint.

use nalgebra::Vector2;
use rerun::datatypes::Rgba32;
use rerun::{LineStrips2D, Points2D, RecordingStream, RecordingStreamError, SeriesLines, TextLog};
use trident_control::Mechanism;

/// The sequence timeline: the loop's cycle number.
pub const CYCLE_TIMELINE: &str = "cycle";
/// The duration timeline: control time since the loop started.
pub const TIME_TIMELINE: &str = "control_time";

/// The three chains, per cycle.
pub const CHAINS: &str = "robot/chains";
/// The estimated end-effector position, per cycle.
pub const END_EFFECTOR: &str = "robot/end_effector";
/// The desired position, per cycle.
pub const REFERENCE: &str = "robot/reference";
/// Bases (static).
pub const BASES: &str = "robot/bases";
/// The workspace outline (static).
pub const WORKSPACE: &str = "robot/workspace";
/// Each loaded trajectory's path.
pub const PATH: &str = "robot/path";
/// Tracking error x, y [mm] (two series in one entity, so one plot).
pub const ERROR: &str = "tracking/error";
/// V.
pub const LYAPUNOV: &str = "tracking/lyapunov";
/// Torques τ1, τ2, τ3 [N·m] (three series in one entity, so one plot).
pub const TORQUE: &str = "torque";
/// Mode code.
pub const MODE: &str = "loop/mode";
/// Period error [µs].
pub const PERIOD_ERROR: &str = "loop/period_error";
/// Compute time [µs].
pub const COMPUTE: &str = "loop/compute";
/// Events as text.
pub const EVENTS: &str = "events";

/// The entities that get one row per cycle from every source.
pub const PER_CYCLE: [&str; 7] = [
    CHAINS,
    END_EFFECTOR,
    REFERENCE,
    ERROR,
    LYAPUNOV,
    TORQUE,
    MODE,
];

const ACTUAL: Rgba32 = Rgba32::from_rgb(0x1f, 0x77, 0xb4);
const DESIRED: Rgba32 = Rgba32::from_rgb(0xd6, 0x27, 0x28);
const LINKS: Rgba32 = Rgba32::from_rgb(0x55, 0x5b, 0x66);

/// A position as rerun takes it.
pub(super) fn point(v: Vector2<f64>) -> [f32; 2] {
    [v.x as f32, v.y as f32]
}

/// Log what never changes: the bases, the workspace outline, the look of the points and
/// chains, and the name and colour of every time series.
pub fn log_static_layout(
    rec: &RecordingStream,
    mechanism: &Mechanism,
    outline_m: &[[f64; 2]],
) -> Result<(), RecordingStreamError> {
    rec.log_static(
        BASES,
        &Points2D::new(mechanism.base_m.map(point))
            .with_radii([0.008])
            .with_colors([LINKS])
            .with_labels(["A1", "A2", "A3"]),
    )?;
    let mut ring: Vec<[f32; 2]> = outline_m
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32])
        .collect();
    if let Some(first) = ring.first().copied() {
        ring.push(first);
    }
    rec.log_static(
        WORKSPACE,
        &LineStrips2D::new([ring])
            .with_radii([0.0008])
            .with_colors([Rgba32::from_rgb(0x9a, 0xa5, 0xb1)]),
    )?;
    // Static styles shadow nothing the cycles send (they send only positions and strips).
    rec.log_static(
        CHAINS,
        &LineStrips2D::update_fields()
            .with_radii([0.003])
            .with_colors([LINKS]),
    )?;
    rec.log_static(
        END_EFFECTOR,
        &Points2D::update_fields()
            .with_radii([0.004])
            .with_colors([ACTUAL]),
    )?;
    rec.log_static(
        REFERENCE,
        &Points2D::update_fields()
            .with_radii([0.0025])
            .with_colors([DESIRED]),
    )?;
    let series: [(&str, &[&str], &[Rgba32]); 6] = [
        (ERROR, &["error x [mm]", "error y [mm]"], &[ACTUAL, DESIRED]),
        (LYAPUNOV, &["V"], &[ACTUAL]),
        (
            TORQUE,
            &["τ1 [N·m]", "τ2 [N·m]", "τ3 [N·m]"],
            &[
                Rgba32::from_rgb(0x1f, 0x77, 0xb4),
                Rgba32::from_rgb(0xff, 0x7f, 0x0e),
                Rgba32::from_rgb(0x2c, 0xa0, 0x2c),
            ],
        ),
        (MODE, &["mode (0 disabled … 7 fault)"], &[LINKS]),
        (PERIOD_ERROR, &["period error [µs]"], &[ACTUAL]),
        (
            COMPUTE,
            &["compute [µs]"],
            &[Rgba32::from_rgb(0xff, 0x7f, 0x0e)],
        ),
    ];
    for (path, names, colours) in series {
        rec.log_static(
            path,
            &SeriesLines::new()
                .with_names(names.iter().copied())
                .with_colors(colours.iter().copied()),
        )?;
    }
    Ok(())
}

/// Put the recording's clock at a cycle (for what is logged row by row: paths, events).
pub fn set_cycle(rec: &RecordingStream, seq: u64, time_s: f64) {
    rec.set_time_sequence(CYCLE_TIMELINE, seq as i64);
    rec.set_duration_secs(TIME_TIMELINE, time_s);
}

/// Log a loaded trajectory's desired path at the current cycle.
pub fn log_path(rec: &RecordingStream, points_m: &[[f64; 2]]) -> Result<(), RecordingStreamError> {
    let strip: Vec<[f32; 2]> = points_m
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32])
        .collect();
    rec.log(
        PATH,
        &LineStrips2D::new([strip])
            .with_radii([0.0006])
            .with_colors([Rgba32::from_unmultiplied_rgba(0xd6, 0x27, 0x28, 0x99)]),
    )
}

pub use crate::telemetry::{Level, gains_text, mode_level};

/// Log one event's text at the current cycle.
pub fn log_event(
    rec: &RecordingStream,
    level: Level,
    text: &str,
) -> Result<(), RecordingStreamError> {
    let level = match level {
        Level::Info => rerun::TextLogLevel::INFO,
        Level::Warn => rerun::TextLogLevel::WARN,
        Level::Error => rerun::TextLogLevel::ERROR,
    };
    rec.log(EVENTS, &TextLog::new(text).with_level(level))
}
