//! `trident snapshot`: the robot, or a recorded run, drawn offscreen to a PNG.

use trident_control::RobotModel;

use crate::api::routes::outline_of;
use crate::cli::{CliError, SnapshotArgs, load_robot};
use crate::render::{self, Renderer, Scene};

/// Run the command.
pub fn run(args: &SnapshotArgs) -> Result<(), CliError> {
    render::check_size(args.width, args.height).map_err(CliError::bad)?;
    let robot = load_robot(args.robot.as_ref())?;
    let model = RobotModel::new(&robot);
    let outline = outline_of(&model);
    let scene = match &args.run {
        None => Scene::at_rest(&robot, outline, robot.home_m),
        Some(dir) => {
            let path = dir.join("samples.csv");
            let text = std::fs::read_to_string(&path)
                .map_err(|e| CliError::bad(format!("cannot read {}: {e}", path.display())))?;
            Scene::from_run_csv(&robot, outline, &text)
                .map_err(|e| CliError::bad(format!("{}: {e}", path.display())))?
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
