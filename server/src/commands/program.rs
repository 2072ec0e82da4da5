//! `trident program check|time|model`: a motion program (G-code or waypoint CSV) checked whole
//! against the robot, timed (profile or time-optimal under the torque limits) with its figures
//! and sampled states, and the model's torques for given states.
//!
//! Exit codes: 0 valid, 1 invalid (every error on stdout with its line and column), 2 usage.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use clap::{Subcommand, ValueEnum};
use nalgebra::Vector2;
use serde::Serialize;
use trident_control::RobotModel;
use trident_control::dynamics::Evaluation;
use trident_control::program::{
    self, Diagnostic, PlanOptions, PlannedProgram, ProgramFormat, Rejection, Smoothing, Timing,
    model_torque,
};
use trident_runtime::RuntimeConfig;

use super::{CliError, load_robot};
use crate::csv::{parse_point, write_table};
use crate::station::programs::program_limits;

/// `trident program`.
#[derive(Debug, clap::Args)]
pub struct ProgramArgs {
    /// What to do.
    #[command(subcommand)]
    pub action: ProgramAction,
}

/// The program subcommands.
#[derive(Debug, Subcommand)]
pub enum ProgramAction {
    /// Check a program whole: `{valid, errors: [{line, column, message}], warnings}`.
    Check(CheckArgs),
    /// Time a program: duration, length, peak torques and speed; `--csv` its sampled states.
    Time(TimeArgs),
    /// The model's actuator torques for states read as CSV `x,y,vx,vy,ax,ay` on stdin
    /// (`tau1,tau2,tau3` on stdout): what timing and checking use.
    Model(ModelArgs),
}

/// The program's format, by its file name unless given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// G-code.
    Gcode,
    /// CSV waypoints.
    Waypoints,
}

/// The timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TimingArg {
    /// The jerk-limited S-curve at the feed.
    Profile,
    /// As fast as the actuators allow.
    #[value(name = "time_optimal", alias = "time-optimal")]
    TimeOptimal,
}

/// The time-optimal timing's smoothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SmoothingArg {
    /// Jerk-limited.
    Jerk,
    /// None: the bang-bang optimum.
    None,
}

/// What `check` and `time` share.
#[derive(Debug, clap::Args)]
pub struct ProgramInput {
    /// The program file (`.csv`: waypoints; anything else: G-code).
    pub file: PathBuf,
    /// Where the G-code's zero is in the robot frame: X,Y [m].
    #[arg(long, allow_hyphen_values = true)]
    pub origin: Option<String>,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// The format (default: by the file name).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// The timing.
    #[arg(long, value_enum, default_value = "profile")]
    pub timing: TimingArg,
    /// The time-optimal timing's smoothing.
    #[arg(long, value_enum, default_value = "jerk")]
    pub smoothing: SmoothingArg,
    /// The share of the torque limit the program may use, (0, 1].
    #[arg(long, default_value_t = 0.8)]
    pub torque_margin: f64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `trident program check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The program and how to time it.
    #[command(flatten)]
    pub input: ProgramInput,
}

/// `trident program time`.
#[derive(Debug, clap::Args)]
pub struct TimeArgs {
    /// The program and how to time it.
    #[command(flatten)]
    pub input: ProgramInput,
    /// Write `t,x,y,vx,vy,ax,ay,tau1,tau2,tau3` every `--dt` to this file.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// The CSV's step [s] (at most 0.002).
    #[arg(long, default_value_t = 0.001)]
    pub dt: f64,
}

/// `trident program model`.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
}

/// Run `trident program`.
pub fn run(args: &ProgramArgs) -> Result<(), CliError> {
    match &args.action {
        ProgramAction::Check(a) => check(a),
        ProgramAction::Time(a) => time(a),
        ProgramAction::Model(a) => model(a),
    }
}

/// What `check` prints as JSON.
#[derive(Debug, Serialize)]
struct CheckReport<'a> {
    valid: bool,
    errors: &'a [Diagnostic],
    warnings: &'a [Diagnostic],
}

fn format_of(input: &ProgramInput) -> ProgramFormat {
    match input.format {
        Some(FormatArg::Gcode) => ProgramFormat::Gcode,
        Some(FormatArg::Waypoints) => ProgramFormat::Waypoints,
        None if has_extension(&input.file, "csv") => ProgramFormat::Waypoints,
        None => ProgramFormat::Gcode,
    }
}

fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// Parse, time and check the input: (the model, the result, how long it took [ms]).
fn planned(
    input: &ProgramInput,
) -> Result<(RobotModel, Result<PlannedProgram, Rejection>, f64), CliError> {
    if !(input.torque_margin > 0.0 && input.torque_margin <= 1.0) {
        return Err(CliError::bad(format!(
            "--torque-margin must be in (0, 1], got {}",
            input.torque_margin
        )));
    }
    let origin_m = match &input.origin {
        Some(text) => parse_point("--origin", text).map_err(CliError::bad)?,
        None => [0.0, 0.0],
    };
    let bytes = std::fs::read(&input.file)
        .map_err(|e| CliError::bad(format!("{}: {e}", input.file.display())))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        CliError::bad(format!(
            "{}: not UTF-8 text (byte {})",
            input.file.display(),
            e.utf8_error().valid_up_to()
        ))
    })?;
    let robot = load_robot(input.robot.as_ref())?;
    let model = RobotModel::new(&robot);
    let options = PlanOptions {
        timing: match input.timing {
            TimingArg::Profile => Timing::Profile,
            TimingArg::TimeOptimal => Timing::TimeOptimal,
        },
        smoothing: match input.smoothing {
            SmoothingArg::Jerk => Smoothing::Jerk,
            SmoothingArg::None => Smoothing::None,
        },
        limits: program_limits(&RuntimeConfig::default(), input.torque_margin),
    };
    let started = std::time::Instant::now();
    let result = program::plan_text(&text, format_of(input), origin_m, &model, &options);
    Ok((model, result, started.elapsed().as_secs_f64() * 1e3))
}

fn print_diagnostics(file: &Path, kind: &str, list: &[Diagnostic]) {
    for d in list {
        println!(
            "{}:{}:{}: {kind}: {}",
            file.display(),
            d.line,
            d.column,
            d.message
        );
    }
}

fn invalid(rejection: &Rejection, input: &ProgramInput) -> CliError {
    if input.json {
        let report = CheckReport {
            valid: false,
            errors: &rejection.errors,
            warnings: &rejection.warnings,
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        print_diagnostics(&input.file, "error", &rejection.errors);
        print_diagnostics(&input.file, "warning", &rejection.warnings);
    }
    CliError::Failure(anyhow::anyhow!(
        "{} is not valid: {} error(s)",
        input.file.display(),
        rejection.errors.len()
    ))
}

fn check(args: &CheckArgs) -> Result<(), CliError> {
    let input = &args.input;
    let (_, result, _) = planned(input)?;
    let planned = result.map_err(|r| invalid(&r, input))?;
    if input.json {
        let report = CheckReport {
            valid: true,
            errors: &[],
            warnings: &planned.warnings,
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        print_diagnostics(&input.file, "warning", &planned.warnings);
        let s = &planned.summary;
        println!(
            "{}: valid: {} move(s), {:.3} m, {:.3} s; peak torque {:.2} N·m of {:.2}",
            input.file.display(),
            s.moves,
            s.length_m,
            s.duration_s,
            s.peak_torque_nm.iter().copied().fold(0.0, f64::max),
            s.torque_bound_nm
        );
    }
    Ok(())
}

/// What `time` prints as JSON.
#[derive(Debug, Serialize)]
struct TimeReport<'a> {
    duration_s: f64,
    length_m: f64,
    peak_torque_nm: [f64; 3],
    peak_speed_m_s: f64,
    peak_acceleration_m_s2: f64,
    torque_bound_nm: f64,
    smoothing_cost_s: f64,
    moves: usize,
    timing: &'static str,
    smoothing: &'static str,
    torque_margin: f64,
    compute_ms: f64,
    warnings: &'a [Diagnostic],
}

fn time(args: &TimeArgs) -> Result<(), CliError> {
    let input = &args.input;
    if !(args.dt > 0.0 && args.dt <= 0.002) {
        return Err(CliError::bad(format!(
            "--dt must be in (0, 0.002] s, got {}",
            args.dt
        )));
    }
    let (model, result, compute_ms) = planned(input)?;
    let planned = result.map_err(|r| invalid(&r, input))?;
    let s = &planned.summary;
    if let Some(path) = &args.csv {
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        let rows = program::samples(&planned.path, &model, args.dt)
            .into_iter()
            .map(|p| {
                vec![
                    p.t_s,
                    p.position_m.x,
                    p.position_m.y,
                    p.velocity_m_s.x,
                    p.velocity_m_s.y,
                    p.acceleration_m_s2.x,
                    p.acceleration_m_s2.y,
                    p.torque_nm[0],
                    p.torque_nm[1],
                    p.torque_nm[2],
                ]
            });
        write_table(
            &mut out,
            &[
                "t", "x", "y", "vx", "vy", "ax", "ay", "tau1", "tau2", "tau3",
            ],
            rows,
        )?;
        out.flush()?;
    }
    let report = TimeReport {
        duration_s: s.duration_s,
        length_m: s.length_m,
        peak_torque_nm: s.peak_torque_nm,
        peak_speed_m_s: s.peak_speed_m_s,
        peak_acceleration_m_s2: s.peak_acceleration_m_s2,
        torque_bound_nm: s.torque_bound_nm,
        smoothing_cost_s: s.smoothing_cost_s,
        moves: s.moves,
        timing: match input.timing {
            TimingArg::Profile => "profile",
            TimingArg::TimeOptimal => "time_optimal",
        },
        smoothing: match input.smoothing {
            SmoothingArg::Jerk => "jerk",
            SmoothingArg::None => "none",
        },
        torque_margin: input.torque_margin,
        compute_ms,
        warnings: &planned.warnings,
    };
    if input.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        print_diagnostics(&input.file, "warning", &planned.warnings);
        println!(
            "{}: {:.4} s over {:.4} m ({} move(s), {} timing); peak torque [{:.2}, {:.2}, {:.2}] N·m of {:.2}; peak speed {:.3} m/s; smoothing cost {:.4} s; computed in {:.1} ms",
            input.file.display(),
            s.duration_s,
            s.length_m,
            s.moves,
            report.timing,
            s.peak_torque_nm[0],
            s.peak_torque_nm[1],
            s.peak_torque_nm[2],
            s.torque_bound_nm,
            s.peak_speed_m_s,
            s.smoothing_cost_s,
            compute_ms
        );
    }
    Ok(())
}

fn model(args: &ModelArgs) -> Result<(), CliError> {
    let robot = load_robot(args.robot.as_ref())?;
    let model = RobotModel::new(&robot);
    let stdin = std::io::stdin();
    let mut lines = stdin.lock().lines();
    let header = lines
        .next()
        .transpose()?
        .ok_or_else(|| CliError::bad("stdin: expected the header x,y,vx,vy,ax,ay"))?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    if names != ["x", "y", "vx", "vy", "ax", "ay"] {
        return Err(CliError::bad(format!(
            "stdin line 1: the header must be x,y,vx,vy,ax,ay, got {header:?}"
        )));
    }
    let out = std::io::stdout();
    let mut out = std::io::BufWriter::new(out.lock());
    writeln!(out, "tau1,tau2,tau3")?;
    let mut eval = Evaluation::default();
    for (k, line) in lines.enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|f| f.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| CliError::bad(format!("stdin line {}: {e}", k + 2)))?;
        if v.len() != 6 || !v.iter().all(|x| x.is_finite()) {
            return Err(CliError::bad(format!(
                "stdin line {}: six finite numbers expected",
                k + 2
            )));
        }
        let tau = model_torque(
            &model,
            &Vector2::new(v[0], v[1]),
            &Vector2::new(v[2], v[3]),
            &Vector2::new(v[4], v[5]),
            &mut eval,
        )
        .map_err(|e| CliError::bad(format!("stdin line {}: {e}", k + 2)))?;
        writeln!(out, "{},{},{}", tau[0], tau[1], tau[2])?;
    }
    out.flush()?;
    Ok(())
}
