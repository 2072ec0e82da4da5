//! `trident snapshot`: the robot, or a recorded run, drawn offscreen to a PNG.

use std::path::PathBuf;
use trident_control::RobotModel;

use super::{CliError, load_robot};
use crate::render::{self, Renderer, Scene};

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

/// Run the command.
pub fn run(args: &SnapshotArgs) -> Result<(), CliError> {
    render::check_size(args.width, args.height).map_err(CliError::bad)?;
    let robot = load_robot(args.robot.as_ref())?;
    let model = RobotModel::new(&robot);
    let outline = model.workspace_outline();
    let scene = match &args.run {
        None => Scene::at_rest(&robot, outline, robot.home_m),
        Some(dir) => {
            let path = dir.join("samples.csv");
            let rows = crate::run_row::read_rows_file(&path)
                .map_err(|e| CliError::bad(format!("cannot read {}: {e}", path.display())))?;
            let mut scene = Scene::from_run(&robot, outline, &rows)
                .map_err(|e| CliError::bad(format!("{}: {e}", path.display())))?;
            let name = dir
                .file_name()
                .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into());
            scene.caption = Some(format!(
                "{name} · {}",
                scene.caption.as_deref().unwrap_or_default()
            ));
            scene
        }
    };
    let renderer = Renderer::new().map_err(|e| CliError::Failure(e.into()))?;
    let png = renderer
        .render_png(&scene, args.width, args.height)
        .map_err(|e| CliError::Failure(e.into()))?;
    std::fs::write(&args.out, png)
        .map_err(|e| CliError::bad(format!("cannot write {}: {e}", args.out.display())))?;
    eprintln!(
        "trident: {} ({}×{}) drawn on {}",
        args.out.display(),
        args.width,
        args.height,
        renderer.adapter()
    );
    Ok(())
}
