//! Motion programs: G-code and waypoint files, parsed, timed and checked whole before they run.
//!
//! - [`source`]: what a parsed program says ([`ParsedProgram`], [`Diagnostic`]) and the bounds
//!   on its size.
//! - [`gcode`]: the G-code subset for the plane (a small parser of our own: f64 coordinates,
//!   every other code refused by name with its line and column).
//! - [`waypoint_file`]: CSV waypoints `x_m,y_m[,speed_m_s][,dwell_s]`.
//! - [`geometry`]: moves of lines and arcs between stops; G64 blending as fillets.
//! - [`topp`]: the time-optimal parametrization under the torque limits (TOPP-RA).
//! - [`plan`]: profile or time-optimal timing, the jerk-limiting window, the whole check.
//!
//! # Example
//! ```
//! use trident_control::program::{self, PlanOptions, ProgramFormat, Timing};
//! use trident_control::{RobotDescription, RobotModel};
//!
//! let text = "G21 G90\nG0 X290 Y310\nG3 X290 Y310 I0 J-60 F30000\nM2\n";
//! let model = RobotModel::new(&RobotDescription::default_robot());
//! let options = PlanOptions { timing: Timing::TimeOptimal, ..PlanOptions::default() };
//! let planned = program::plan_text(text, ProgramFormat::Gcode, [0.0, 0.0], &model, &options)
//!     .unwrap();
//! // One turn of the paper's circle, capped at F = 0.5 m/s: a little over 2πr/v.
//! let one_turn = std::f64::consts::TAU * 0.06 / 0.5;
//! assert!(planned.summary.duration_s > one_turn && planned.summary.duration_s < one_turn + 0.2);
//! assert_eq!(planned.path.line_at(0.3), 3);
//! ```

pub mod gcode;
pub mod geometry;
pub mod plan;
pub mod source;
pub mod topp;
pub mod waypoint_file;

pub use plan::{
    PlanOptions, PlannedProgram, ProgramLimits, ProgramSample, ProgramSummary, Rejection,
    Smoothing, Timing, check, plan, samples,
};
pub use source::{
    Corner, Diagnostic, MAX_LINE_CHARS, MAX_PROGRAM_BYTES, MAX_PROGRAM_MOVES, Move, MoveKind,
    ParsedProgram, ProgramFormat,
};
pub use topp::model_torque;

/// Parse `text` in `format`; `origin_m` places a G-code program's zero in the robot frame [m].
pub fn parse(
    text: &str,
    format: ProgramFormat,
    origin_m: [f64; 2],
) -> Result<ParsedProgram, Vec<Diagnostic>> {
    match format {
        ProgramFormat::Gcode => gcode::parse_gcode(text, origin_m),
        ProgramFormat::Waypoints => waypoint_file::parse_waypoints(text),
    }
}

/// Parse, time and check a program: the timed path or every error found.
pub fn plan_text(
    text: &str,
    format: ProgramFormat,
    origin_m: [f64; 2],
    model: &crate::RobotModel,
    options: &PlanOptions,
) -> Result<PlannedProgram, Rejection> {
    let rejected = |errors| Rejection {
        errors,
        warnings: Vec::new(),
    };
    if !origin_m.iter().all(|v| v.is_finite()) {
        return Err(rejected(vec![Diagnostic::new(
            1,
            1,
            "the origin must be finite",
        )]));
    }
    let parsed = parse(text, format, origin_m).map_err(rejected)?;
    plan(&parsed, model, options)
}
