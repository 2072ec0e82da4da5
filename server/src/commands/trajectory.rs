//! `trident trajectory line|circle`: validate a path against the robot, then sample it.

use clap::Subcommand;
use nalgebra::Vector2;
use std::path::PathBuf;
use trident_control::trajectory::{
    self, CirclePath, CircleStart, Direction, LinePath, MotionLimits, PathLimits, Trajectory,
};
use trident_control::{Mechanism, RobotModel};

use super::{CliError, load_robot};
use crate::csv::{parse_point, write_table};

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

/// Build the trajectory a command line describes.
pub fn build(path: &TrajectoryPath) -> Result<Trajectory, CliError> {
    let point = |flag: &str, text: &str| {
        parse_point(flag, text)
            .map(Vector2::from)
            .map_err(CliError::bad)
    };
    match path {
        TrajectoryPath::Line {
            from,
            to,
            vmax,
            amax,
            jmax,
        } => {
            let limits = MotionLimits {
                max_velocity: *vmax,
                max_acceleration: *amax,
                max_jerk: *jmax,
            };
            LinePath::new(point("from", from)?, point("to", to)?, &limits)
                .map(Trajectory::Line)
                .map_err(CliError::bad)
        }
        TrajectoryPath::Circle {
            center,
            start,
            speed,
            ccw: _,
            cw,
            turns,
            amax,
            jmax,
            step_start,
        } => {
            let direction = if *cw { Direction::Cw } else { Direction::Ccw };
            let start_kind = if *step_start {
                CircleStart::Step
            } else {
                CircleStart::Ramp {
                    max_acceleration: *amax,
                    max_jerk: *jmax,
                }
            };
            CirclePath::new(
                point("center", center)?,
                point("start", start)?,
                *speed,
                *turns,
                direction,
                start_kind,
            )
            .map(Trajectory::Circle)
            .map_err(CliError::bad)
        }
    }
}

/// Run the command.
pub fn run(args: &TrajectoryArgs) -> Result<(), CliError> {
    let robot = load_robot(args.robot.as_ref())?;
    if !(args.dt.is_finite() && args.dt > 0.0) {
        return Err(CliError::bad(format!(
            "--dt must be a positive number of seconds, got {}",
            args.dt
        )));
    }
    let out = args
        .out
        .as_ref()
        .ok_or_else(|| CliError::bad("--out FILE.csv is required"))?;
    let trajectory = build(&args.path)?;
    let model = RobotModel::new(&robot);
    let mechanism: &Mechanism = model.mechanism();
    let summary = trajectory::validate(
        &trajectory,
        mechanism,
        &PathLimits::with_margins(model.margins),
        None,
    )
    .map_err(|e| CliError::bad(format!("path rejected: {e}")))?;
    let steps = (trajectory.duration_s() / args.dt + 1e-9).ceil() as usize;
    let rows = (0..=steps).map(|k| {
        let t = (k as f64 * args.dt).min(trajectory.duration_s());
        let r = trajectory.sample(t);
        vec![
            t,
            r.position_m.x,
            r.position_m.y,
            r.velocity_m_s.x,
            r.velocity_m_s.y,
            r.acceleration_m_s2.x,
            r.acceleration_m_s2.y,
        ]
    });
    let mut file = std::io::BufWriter::new(std::fs::File::create(out)?);
    write_table(&mut file, &["t", "x", "y", "vx", "vy", "ax", "ay"], rows)?;
    eprintln!(
        "trident: {} samples, {:.4} s, peak speed {:.3} m/s, peak acceleration {:.2} m/s², min |sin θb| {:.3}, σmin(U) {:.3} → {}",
        steps + 1,
        summary.duration_s,
        summary.peak_speed_m_s,
        summary.peak_acceleration_m_s2,
        summary.worst_margins.min_sin_passive,
        summary.worst_margins.sigma_min_u,
        out.display()
    );
    Ok(())
}
