//! Command-line parsing and dispatch.
//!
//! Exit codes: 0 success; 2 bad input (a one-line reason on stderr; clap's own usage errors
//! also exit 2); 1 any other failure (e.g. a file that cannot be written).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::commands;
pub use crate::commands::CliError;
use crate::commands::drive::DriveArgs;
use crate::commands::experiment::ExperimentArgs;
use crate::commands::fleet::FleetArgs;
use crate::commands::frf::FrfArgs;
use crate::commands::identify::IdentifyArgs;
use crate::commands::program::ProgramArgs;
use crate::commands::replay::ReplayArgs;
use crate::commands::rt_check::RtCheckArgs;
use crate::commands::serve::ServeArgs;
use crate::commands::simulate::SimulateArgs;
use crate::commands::snapshot::SnapshotArgs;
use crate::commands::trajectory::TrajectoryArgs;
use crate::commands::tune::TuneArgs;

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
    /// Run the control loop (on the simulated robot, or EtherCAT drives) and the web server
    /// (the default).
    Serve(ServeArgs),
    /// EtherCAT drives: `drive scan --interface IFACE` lists the slaves on a bus.
    Drive(DriveArgs),
    /// Reproduce an experiment offline, with CSVs, a summary and figures.
    Experiment(ExperimentArgs),
    /// Open-loop replay of a torque recording through a plant.
    Simulate(SimulateArgs),
    /// Sample a reference trajectory to CSV after validating it.
    Trajectory(TrajectoryArgs),
    /// Run the real-time loop (simulated robot or EtherCAT drives) and print its timing
    /// statistics.
    RtCheck(RtCheckArgs),
    /// Draw the robot (or a recorded run) to a PNG with the GPU (or the software driver).
    Snapshot(SnapshotArgs),
    /// Identify Coulomb and viscous friction per joint by least squares.
    Identify(IdentifyArgs),
    /// Tune the controller's gains by the paper's procedure (and an optimizer).
    Tune(TuneArgs),
    /// Measure the loop's frequency response (Bode plot, bandwidth, margins) on the simulator.
    Frf(FrfArgs),
    /// The fleet page: finds every robot on the Zenoh bus, watches them, stops them.
    Fleet(FleetArgs),
    /// Replay a recorded run through the same loop code, bit for bit (exit 1 on a mismatch,
    /// 2 when it cannot be replayed); `--what-if` re-simulates it with other gains, another
    /// controller, model or plant.
    Replay(ReplayArgs),
    /// Motion programs (G-code, waypoint CSV): `check` one whole against the robot, `time`
    /// it (profile or time-optimal under the torque limits), `model` the torques of states.
    Program(ProgramArgs),
}

/// Run a parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command.unwrap_or(Command::Serve(ServeArgs::default())) {
        Command::Serve(args) => commands::serve::run(&args),
        Command::Drive(args) => commands::drive::run(&args),
        Command::Experiment(args) => commands::experiment::run(&args),
        Command::Simulate(args) => commands::simulate::run(&args),
        Command::Trajectory(args) => commands::trajectory::run(&args),
        Command::RtCheck(args) => commands::rt_check::run(&args),
        Command::Snapshot(args) => commands::snapshot::run(&args),
        Command::Identify(args) => commands::identify::run(&args),
        Command::Tune(args) => commands::tune::run(&args),
        Command::Frf(args) => commands::frf::run(&args),
        Command::Fleet(args) => commands::fleet::run(&args),
        Command::Replay(args) => commands::replay::run(&args),
        Command::Program(args) => commands::program::run(&args),
    }
}

/// Parse the process arguments, run, and turn the outcome into an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(CliError::BadInput(reason)) => {
            // As written: most reasons are one line, and a TOML error's lines (the line at
            // fault, a caret under the spot) only read as lines.
            eprintln!("trident: {}", reason.trim_end());
            ExitCode::from(2)
        }
        Err(CliError::Failure(e)) => {
            eprintln!("trident: {e:#}");
            ExitCode::from(1)
        }
    }
}
