//! `trident frf`: the loop's frequency response on the simulated plant — the excitation
//! superimposed on a hold point, the recorded cycles estimated (H1, Welch, coherence), the
//! loop's linear model beside them, the bandwidth and margins of both. Checked first: a
//! request that would cross a limit is refused saying which.

use std::path::PathBuf;

use clap::ValueEnum;
use trident_control::experiment::ExperimentConfig;
use trident_control::frequency::{self, InjectionInput, SignalKind, TaskAxis, VelocityModel};
use trident_control::trajectory::PathLimits;
use trident_control::{ControllerConfig, ControllerGains, ControllerKind, PlantConfig, RobotModel};

use super::{CliError, load_robot};
use crate::frf::{self, FrfRequest};
use crate::requests::ControllerBody;

/// `trident frf`.
#[derive(Debug, clap::Args)]
pub struct FrfArgs {
    /// Where the excitation enters: the position reference (T = x/r, and the margins of
    /// L = T/(1 − T)) or the task-space force (the disturbance response x/d).
    #[arg(long, value_enum)]
    pub input: InputArg,
    /// The excited task axis.
    #[arg(long, value_enum)]
    pub axis: AxisArg,
    /// Plant preset (ideal, frictionless, paper, asymmetric) or plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// The control law (with its default gains unless --gains).
    #[arg(long, value_enum, default_value_t = ControllerArg::Nct)]
    pub controller: ControllerArg,
    /// Gains as JSON, in the form `PUT /api/controller` takes (e.g. `trident tune`'s
    /// gains.json); its kind wins over --controller.
    #[arg(long)]
    pub gains: Option<PathBuf>,
    /// The excitation: a logarithmic chirp or a Schroeder multisine.
    #[arg(long, value_enum, default_value_t = SignalArg::Chirp)]
    pub signal: SignalArg,
    /// Its peak [m for --input reference, N for force] (default 0.3 mm / 15 N).
    #[arg(long)]
    pub amplitude: Option<f64>,
    /// Lowest frequency [Hz].
    #[arg(long, default_value_t = frequency::DEFAULT_F_MIN_HZ)]
    pub f_min: f64,
    /// Highest frequency [Hz] (at most 0.4 / period).
    #[arg(long, default_value_t = frequency::DEFAULT_F_MAX_HZ)]
    pub f_max: f64,
    /// One average (one sweep, or one multisine period) [s].
    #[arg(long, default_value_t = frequency::DEFAULT_DURATION_S)]
    pub duration: f64,
    /// Averages, one after the other.
    #[arg(long, default_value_t = frequency::DEFAULT_AVERAGES)]
    pub averages: usize,
    /// The hold point `X,Y` [m] (default: the robot's home).
    #[arg(long)]
    pub at: Option<String>,
    /// Control period [ms].
    #[arg(long, default_value_t = 2.0)]
    pub period_ms: f64,
    /// Print the report as one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write the response as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write the Bode plot (magnitude, phase, coherence) as PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

/// `--input`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum InputArg {
    /// The position reference, without its derivatives.
    Reference,
    /// The task-space force, distributed like the controller's.
    Force,
}

/// `--axis`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AxisArg {
    /// x.
    X,
    /// y.
    Y,
}

/// `--signal`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SignalArg {
    /// Logarithmic chirp.
    Chirp,
    /// Schroeder-phased multisine.
    Multisine,
}

/// `--controller`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerArg {
    /// Joint-space PD.
    Pd,
    /// Joint-space nonlinear PD.
    Npd,
    /// APD.
    Apd,
    /// Computed torque.
    Ct,
    /// Nonlinear computed torque (the paper's parameters 1).
    Nct,
}

impl ControllerArg {
    /// The law.
    pub fn kind(self) -> ControllerKind {
        match self {
            Self::Pd => ControllerKind::Pd,
            Self::Npd => ControllerKind::Npd,
            Self::Apd => ControllerKind::Apd,
            Self::Ct => ControllerKind::Ct,
            Self::Nct => ControllerKind::Nct,
        }
    }
}

fn gains_of(args: &FrfArgs) -> Result<ControllerGains, CliError> {
    match &args.gains {
        Some(path) => super::gains_file(path),
        None => Ok(ControllerGains::default_for(args.controller.kind())),
    }
}

/// Run it.
pub fn run(args: &FrfArgs) -> Result<(), CliError> {
    let robot = load_robot(args.robot.as_ref())?;
    let plant = PlantConfig::load(&args.plant).map_err(CliError::bad)?;
    let gains = gains_of(args)?;
    let at_m = args
        .at
        .as_deref()
        .map(|t| crate::csv::parse_point("--at", t))
        .transpose()
        .map_err(CliError::bad)?;
    if !(args.period_ms.is_finite() && (0.25..=10.0).contains(&args.period_ms)) {
        return Err(CliError::bad(format!(
            "--period-ms must be between 0.25 and 10, got {}",
            args.period_ms
        )));
    }
    let request = FrfRequest {
        input: match args.input {
            InputArg::Reference => InjectionInput::Reference,
            InputArg::Force => InjectionInput::Force,
        },
        axis: match args.axis {
            AxisArg::X => TaskAxis::X,
            AxisArg::Y => TaskAxis::Y,
        },
        signal: Some(match args.signal {
            SignalArg::Chirp => SignalKind::Chirp,
            SignalArg::Multisine => SignalKind::Multisine,
        }),
        amplitude: args.amplitude,
        f_min_hz: Some(args.f_min),
        f_max_hz: Some(args.f_max),
        duration_s: Some(args.duration),
        averages: Some(args.averages),
        at_m,
    };
    let config = ExperimentConfig {
        period_s: args.period_ms * 1e-3,
        ..ExperimentConfig::default()
    };
    let model = RobotModel::new(&robot);
    let controller = ControllerConfig::new(gains);
    let velocity = VelocityModel::of(&plant, &config.estimator);
    let prepared = frf::prepare(
        &request,
        &frf::LoopSetup {
            model: &model,
            controller: &controller,
            period_s: config.period_s,
            delay_cycles: plant.actuation.delay_cycles,
            velocity,
            limits: PathLimits::with_margins(robot.margins()),
            following_error_m: trident_runtime::RuntimeConfig::default()
                .limits
                .following_error_m,
        },
    )
    .map_err(CliError::bad)?;
    let mut progress = super::progress::Progress::new("frf");
    progress.update(&format!(
        "simulating {:.0} s of excitation on the {} plant…",
        prepared.path.signal.total_duration_s(),
        plant.name
    ));
    let measurement =
        frequency::measure_on_plant(&robot, &plant, controller, &prepared.path, &config)
            .map_err(|e| CliError::Failure(anyhow::anyhow!("the simulation: {e}")))?;
    progress.advance(0.9, "estimating…");
    let report = frf::report(
        &prepared,
        &measurement,
        frf::Context {
            controller: gains.kind().name().to_string(),
            gains: serde_json::to_value(ControllerBody::from_gains(&gains)).unwrap_or_default(),
            gains_version: None,
            plant: format!("simulated: {}", plant.name),
            id: None,
        },
    )
    .map_err(|e| CliError::Failure(anyhow::anyhow!(e)))?;
    if let Some(path) = &args.csv {
        std::fs::write(path, report.csv())
            .map_err(|e| CliError::Failure(anyhow::anyhow!("{}: {e}", path.display())))?;
    }
    if let Some(path) = &args.png {
        frf::figure::write_png(&report, path)?;
    }
    progress.finish();
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| CliError::Failure(e.into()))?
        );
    } else {
        print!("{}", report.summary());
    }
    Ok(())
}
