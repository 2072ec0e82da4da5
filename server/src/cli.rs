//! Command-line parsing and dispatch.
//!
//! Exit codes: 0 success; 2 bad input (a one-line reason on stderr; clap's own usage errors
//! also exit 2); 1 any other failure (e.g. a file that cannot be written).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use trident_control::RobotDescription;

use crate::commands;

/// Trident: control, monitoring and teleoperation of a three-chain planar parallel manipulator.
#[derive(Debug, Parser)]
#[command(name = "trident", version, about)]
pub struct Cli {
    /// What to do (default: `serve` with its defaults).
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the control loop on the simulated robot and the web server (the default).
    Serve(ServeArgs),
    /// Reproduce an experiment offline, with CSVs, a summary and figures.
    Experiment(ExperimentArgs),
    /// Open-loop replay of a torque recording through a plant.
    Simulate(SimulateArgs),
    /// Sample a reference trajectory to CSV after validating it.
    Trajectory(TrajectoryArgs),
    /// Run the real-time loop on the simulated robot and print its timing statistics.
    RtCheck(RtCheckArgs),
    /// Draw the robot (or a recorded run) to a PNG with the GPU (or the software driver).
    Snapshot(SnapshotArgs),
    /// Identify Coulomb and viscous friction per joint by least squares.
    Identify(IdentifyArgs),
    /// Tune the controller's gains by the paper's procedure (and an optimizer).
    Tune(TuneArgs),
}

/// `trident identify`.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// Plant preset (ideal, frictionless, paper) or plant TOML file to run the excitation on.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// Fit recorded runs instead: a run's folder (with samples.csv) or the CSV itself; repeat
    /// for several runs (e.g. the segments of a live identification).
    #[arg(long)]
    pub run: Vec<PathBuf>,
    /// Write the result as a robot-description fragment (`[friction]`) to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of a report.
    #[arg(long)]
    pub json: bool,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
}

/// `trident tune`.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// Plant preset (ideal, frictionless, paper) or plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// `paper-line`, `paper-circle`, or a trajectory request JSON file (as the API takes).
    #[arg(long, default_value = "paper-circle")]
    pub trajectory: String,
    /// The law to tune.
    #[arg(long, value_enum, default_value_t = TuneController::Nct)]
    pub controller: TuneController,
    /// After the procedure, refine with Nelder–Mead (robust over perturbed plants).
    #[arg(long)]
    pub optimize: bool,
    /// Output folder for the gains (gains.json), the report and its figures.
    #[arg(long, default_value = "out/tune")]
    pub out: PathBuf,
    /// Print one JSON object instead of the step-by-step report.
    #[arg(long)]
    pub json: bool,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Worker threads for the simulations (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Laws `trident tune` tunes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TuneController {
    /// Nonlinear computed torque (kp, kd, d1, d2, a1, a2).
    Nct,
    /// Computed torque (Klp, Kld).
    Ct,
}

/// `trident snapshot`.
#[derive(Debug, clap::Args)]
pub struct SnapshotArgs {
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// A recorded run's folder (with samples.csv); without it, the robot at rest at home.
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Width [px] (1–4096).
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Height [px] (1–4096).
    #[arg(long, default_value_t = 800)]
    pub height: u32,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
}

/// `trident serve`.
#[derive(Debug, Default, clap::Args)]
pub struct ServeArgs {
    /// Configuration file (TOML; see assets/trident.toml). Flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Listen address, ADDRESS:PORT (port 0 picks a free one).
    #[arg(long)]
    pub listen: Option<String>,
    /// Where recorded runs go.
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// Operator token (else TRIDENT_OPERATOR_TOKEN, the file, or generated).
    #[arg(long)]
    pub operator_token: Option<String>,
    /// Viewer token (else TRIDENT_VIEWER_TOKEN, the file, or generated).
    #[arg(long)]
    pub viewer_token: Option<String>,
    /// Plant preset or file for the simulated robot.
    #[arg(long)]
    pub plant: Option<String>,
    /// Robot description TOML.
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Control period [s].
    #[arg(long)]
    pub period_s: Option<f64>,
    /// Every control cycle to rerun: off, spawn, connect, connect=URL or save=FILE.rrd.
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<crate::viewer::RerunTarget>,
}

/// `trident rt-check`.
#[derive(Debug, clap::Args)]
pub struct RtCheckArgs {
    /// Control period [µs] (250–10000).
    #[arg(long, default_value_t = 2000)]
    pub period_us: u32,
    /// How long to run [s].
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Plant preset (ideal, frictionless, paper) or a plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// Ask for SCHED_FIFO at this priority (1–99).
    #[arg(long)]
    pub fifo_priority: Option<u8>,
    /// Pin the loop thread to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Lock the process's memory.
    #[arg(long)]
    pub lock_memory: bool,
    /// Hold a CPU latency request on /dev/cpu_dma_latency [µs] (cyclictest holds 0 by default).
    #[arg(long)]
    pub cpu_dma_latency_us: Option<u32>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Run the rerun sink beside the loop (off, spawn, connect[=URL], save=FILE), to see what
    /// it costs the loop.
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<crate::viewer::RerunTarget>,
}

/// Which experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExperimentName {
    /// The paper's comparison: line and circle × CT, NCT parameters 1, NCT parameters 2.
    Paper,
}

/// `trident experiment`.
#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment.
    pub name: ExperimentName,
    /// Plant preset (ideal, frictionless, paper) or a plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// Output folder.
    #[arg(long, default_value = "out/experiment-paper")]
    pub out: PathBuf,
    /// Control period [s].
    #[arg(long, default_value_t = 0.002)]
    pub period_s: f64,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Skip the PNG figures.
    #[arg(long)]
    pub no_figures: bool,
    /// Also write every run as a rerun recording (one per run) into this `.rrd` file.
    #[arg(long, value_name = "FILE")]
    pub rerun_save: Option<PathBuf>,
}

/// `trident simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Plant preset (ideal, frictionless, paper) or a plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// Start position X,Y [m], at rest.
    #[arg(long, allow_hyphen_values = true)]
    pub start: String,
    /// Torque recording: CSV with columns t,tau1,tau2,tau3; each row is held until the next.
    #[arg(long)]
    pub torques: PathBuf,
    /// Output CSV: t,x,y,vx,vy,qa1,qa2,qa3 at every input row.
    #[arg(long)]
    pub out: PathBuf,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
}

/// `trident trajectory`.
#[derive(Debug, clap::Args)]
pub struct TrajectoryArgs {
    /// The path.
    #[command(subcommand)]
    pub path: TrajectoryPath,
    /// Sampling period [s].
    #[arg(long, default_value_t = 0.002, global = true)]
    pub dt: f64,
    /// Output CSV: t,x,y,vx,vy,ax,ay.
    #[arg(long, global = true)]
    pub out: Option<PathBuf>,
    /// Robot description TOML (default: the shipped one).
    #[arg(long, global = true)]
    pub robot: Option<PathBuf>,
}

/// The trajectory kinds.
#[derive(Debug, Subcommand)]
pub enum TrajectoryPath {
    /// A straight S-curve move.
    Line {
        /// Start X,Y [m].
        #[arg(long, allow_hyphen_values = true)]
        from: String,
        /// End X,Y [m].
        #[arg(long, allow_hyphen_values = true)]
        to: String,
        /// Speed limit [m/s].
        #[arg(long, default_value_t = 0.5)]
        vmax: f64,
        /// Acceleration limit [m/s²].
        #[arg(long, default_value_t = 10.0)]
        amax: f64,
        /// Jerk limit [m/s³].
        #[arg(long, default_value_t = 400.0)]
        jmax: f64,
    },
    /// A circle at constant speed, ramped in and out.
    Circle {
        /// Centre X,Y [m].
        #[arg(long, allow_hyphen_values = true)]
        center: String,
        /// Start point X,Y [m] (sets the radius).
        #[arg(long, allow_hyphen_values = true)]
        start: String,
        /// Speed [m/s].
        #[arg(long, default_value_t = 0.5)]
        speed: f64,
        /// Counter-clockwise (the default).
        #[arg(long, conflicts_with = "cw")]
        ccw: bool,
        /// Clockwise.
        #[arg(long)]
        cw: bool,
        /// Revolutions (fractional allowed).
        #[arg(long, default_value_t = 1.0)]
        turns: f64,
        /// Ramp acceleration limit [m/s²].
        #[arg(long, default_value_t = 10.0)]
        amax: f64,
        /// Ramp jerk limit [m/s³].
        #[arg(long, default_value_t = 400.0)]
        jmax: f64,
        /// Start at full speed (the paper's literal experiment) instead of ramping.
        #[arg(long)]
        step_start: bool,
    },
}

/// A failure, classified for the exit code.
#[derive(Debug)]
pub enum CliError {
    /// Bad input: exit 2.
    BadInput(String),
    /// Anything else: exit 1.
    Failure(anyhow::Error),
}

impl CliError {
    /// Bad input with this reason.
    pub fn bad(reason: impl std::fmt::Display) -> Self {
        Self::BadInput(reason.to_string())
    }
}

impl From<anyhow::Error> for CliError {
    fn from(e: anyhow::Error) -> Self {
        Self::Failure(e)
    }
}

impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> Self {
        Self::Failure(e.into())
    }
}

/// The robot of `--robot`, or the shipped one.
pub fn load_robot(path: Option<&PathBuf>) -> Result<RobotDescription, CliError> {
    match path {
        Some(p) => RobotDescription::from_file(p).map_err(CliError::bad),
        None => Ok(RobotDescription::default_robot()),
    }
}

/// Run a parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command.unwrap_or(Command::Serve(ServeArgs::default())) {
        Command::Serve(args) => commands::serve::run(&args),
        Command::Experiment(args) => commands::experiment::run(&args),
        Command::Simulate(args) => commands::simulate::run(&args),
        Command::Trajectory(args) => commands::trajectory::run(&args),
        Command::RtCheck(args) => commands::rt_check::run(&args),
        Command::Snapshot(args) => commands::snapshot::run(&args),
        Command::Identify(args) => commands::identify::run(&args),
        Command::Tune(args) => commands::tune::run(&args),
    }
}

/// Parse the process arguments, run, and turn the outcome into an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(CliError::BadInput(reason)) => {
            eprintln!("trident: {}", reason.replace('\n', " "));
            ExitCode::from(2)
        }
        Err(CliError::Failure(e)) => {
            eprintln!("trident: {e:#}");
            ExitCode::from(1)
        }
    }
}
