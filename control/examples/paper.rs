//! Prints the paper's comparison on a plant: `cargo run -p trident-control --example paper -- [plant]`.
use trident_control::experiment::{self, ExperimentConfig};
use trident_control::{PlantConfig, RobotDescription};

fn main() {
    let plant_name = std::env::args().nth(1).unwrap_or_else(|| "paper".into());
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::load(&plant_name).expect("plant");
    for r in experiment::paper_runs() {
        match experiment::run(
            &robot,
            &plant,
            r.controller,
            &r.trajectory,
            &ExperimentConfig::default(),
        ) {
            Ok(run) => {
                let m = run.metrics;
                println!(
                    "{:6} {:7} rms [{:.2e}, {:.2e}] max [{:.2e}, {:.2e}] peak torque [{:.2}, {:.2}, {:.2}]",
                    r.trajectory_name,
                    r.controller_name,
                    m.rms_error_m[0],
                    m.rms_error_m[1],
                    m.max_error_m[0],
                    m.max_error_m[1],
                    m.peak_torque_nm[0],
                    m.peak_torque_nm[1],
                    m.peak_torque_nm[2]
                );
            }
            Err(e) => println!("{} {}: {e}", r.trajectory_name, r.controller_name),
        }
    }
}
