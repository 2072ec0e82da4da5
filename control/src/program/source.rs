//! What a motion program says, once parsed: its moves in robot-frame metres with the line and
//! column each came from, and the diagnostics found on the way. The formats' parsers
//! ([`super::gcode`], [`super::waypoint_file`]) produce it; planning ([`super::plan`]) takes it.

use serde::{Deserialize, Serialize};

/// Largest program accepted [bytes] (the API's and the CLI's bound).
pub const MAX_PROGRAM_BYTES: usize = 512 * 1024;
/// Longest line accepted [characters].
pub const MAX_LINE_CHARS: usize = 1024;
/// Most moves (motion, dwell and pause blocks) in one program.
pub const MAX_PROGRAM_MOVES: usize = 20_000;

/// One finding about a program, where it was found (1-based line and column).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Diagnostic {
    /// Line, 1-based.
    pub line: u32,
    /// Column (characters), 1-based.
    pub column: u32,
    /// What is wrong, in words.
    pub message: String,
}

impl Diagnostic {
    /// A diagnostic at `line`, `column`.
    pub fn new(line: u32, column: u32, message: impl Into<String>) -> Self {
        Self {
            line,
            column,
            message: message.into(),
        }
    }
}

impl std::fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "line {}, column {}: {}",
            self.line, self.column, self.message
        )
    }
}

/// The program's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ProgramFormat {
    /// The G-code subset of [`super::gcode`].
    Gcode,
    /// CSV waypoints `x_m,y_m[,speed_m_s][,dwell_s]` with a header.
    Waypoints,
}

/// How corners between moves are passed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Corner {
    /// Stop exactly at the corner (G61, and every waypoint file corner).
    ExactStop,
    /// Round the corner within this distance of the programmed point [m] (G64 P).
    Blend {
        /// The tolerance [m] (> 0).
        tolerance_m: f64,
    },
}

/// What one block asks for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum MoveKind {
    /// G0: to `to_m` as fast as the limits allow.
    Rapid {
        /// End point in the robot frame [m].
        to_m: [f64; 2],
    },
    /// G1 (and a waypoint row): straight to `to_m`, no faster than `feed_m_s`.
    Line {
        /// End point in the robot frame [m].
        to_m: [f64; 2],
        /// Speed cap [m/s] (> 0); `None`: only the limits (a waypoint row without a speed).
        feed_m_s: Option<f64>,
    },
    /// G2 (clockwise) or G3: a circular arc about `center_m` to `to_m`.
    Arc {
        /// End point in the robot frame [m].
        to_m: [f64; 2],
        /// Centre in the robot frame [m].
        center_m: [f64; 2],
        /// G2.
        clockwise: bool,
        /// Speed cap [m/s] (> 0).
        feed_m_s: f64,
    },
    /// G4 P (and a waypoint row's dwell): hold still for `duration_s` [s] (≥ 0).
    Dwell {
        /// How long [s].
        duration_s: f64,
    },
    /// M0: stop and wait until the operator resumes.
    Pause,
    /// G61 / G64 P: how the corners after this block are passed.
    SetCorner(Corner),
}

/// One block with where it came from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Move {
    /// Line of the block, 1-based.
    pub line: u32,
    /// Column of the word that asked for it, 1-based.
    pub column: u32,
    /// What it asks for.
    pub kind: MoveKind,
}

/// A parsed program: the first point, the moves after it, warnings.
///
/// The first point is where timing starts: the end of the program's first positioning move
/// (G-code) or the first row (waypoints). The robot gets there by the loop's approach move, as
/// for any trajectory; every later move is part of the program.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParsedProgram {
    /// Where the program starts in the robot frame [m].
    pub start_m: [f64; 2],
    /// Line and column of the block that set the start.
    pub start_line: u32,
    /// The moves after the start, in order (ended by M2/M30 or the end of the text).
    pub moves: Vec<Move>,
    /// Things worth knowing that do not stop the program (e.g. no G20/G21: millimetres assumed).
    pub warnings: Vec<Diagnostic>,
}
