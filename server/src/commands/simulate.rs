//! `trident simulate`: open-loop replay of recorded torques through a plant.

use nalgebra::Vector2;
use std::path::PathBuf;
use trident_control::{Plant, PlantConfig};

use super::{CliError, load_robot};
use crate::csv::{TorqueRow, parse_point, parse_torques, write_table};

/// `trident simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Plant preset (ideal, frictionless, paper, asymmetric) or a plant TOML file.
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

/// Replay `rows` through `plant` from rest; one output row `t,x,y,vx,vy,qa1,qa2,qa3` per input
/// row, the state at that row's time (before its torque is applied).
pub fn replay(plant: &mut Plant, rows: &[TorqueRow]) -> Result<Vec<Vec<f64>>, CliError> {
    let mechanism = plant.dynamics().mechanism;
    let mut out = Vec::with_capacity(rows.len());
    let mut previous_angles = None;
    for (k, row) in rows.iter().enumerate() {
        let p = plant.position_m();
        let v = plant.velocity_m_s();
        let angles = mechanism
            .joint_angles(&p, previous_angles.as_ref())
            .map_err(|e| CliError::bad(format!("at t = {:.4} s: {e}", row.t_s)))?;
        previous_angles = Some(angles);
        let a = angles.active_rad;
        out.push(vec![row.t_s, p.x, p.y, v.x, v.y, a[0], a[1], a[2]]);
        if let Some(next) = rows.get(k + 1) {
            plant
                .step_for(&row.torque_nm, next.t_s - row.t_s)
                .map_err(CliError::bad)?;
        }
    }
    Ok(out)
}

/// Run the command.
pub fn run(args: &SimulateArgs) -> Result<(), CliError> {
    let robot = load_robot(args.robot.as_ref())?;
    let config = PlantConfig::load(&args.plant).map_err(CliError::bad)?;
    let start = Vector2::from(parse_point("start", &args.start).map_err(CliError::bad)?);
    let text = std::fs::read_to_string(&args.torques)
        .map_err(|e| CliError::bad(format!("cannot read {}: {e}", args.torques.display())))?;
    let rows = parse_torques(&text)
        .map_err(|e| CliError::bad(format!("{}: {e}", args.torques.display())))?;
    // The plant's nominal period is the recording's first interval (only the delay counts in it).
    let period_s = rows.get(1).map_or(0.002, |r| r.t_s - rows[0].t_s);
    let mut plant = Plant::new(&robot, &config, period_s, start).map_err(CliError::bad)?;
    let table = replay(&mut plant, &rows)?;
    let mut file = std::io::BufWriter::new(std::fs::File::create(&args.out)?);
    write_table(
        &mut file,
        &["t", "x", "y", "vx", "vy", "qa1", "qa2", "qa3"],
        table,
    )?;
    eprintln!(
        "trident: replayed {} rows through plant `{}` → {}",
        rows.len(),
        config.name,
        args.out.display()
    );
    Ok(())
}
