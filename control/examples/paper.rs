//! Prints the paper's comparison on a plant, through the library alone:
//! `cargo run -p trident-control --example paper -- [plant] [period_s]`.
use trident_control::experiment::{self, ExperimentConfig};
use trident_control::{PlantConfig, RobotDescription};

fn main() {
    let plant_name = std::env::args().nth(1).unwrap_or_else(|| "paper".into());
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::load(&plant_name).expect("plant");
    let period_s: f64 = std::env::args()
        .nth(2)
        .map_or(0.002, |p| p.parse().expect("period in seconds"));
    let config = ExperimentConfig {
        period_s,
        ..ExperimentConfig::default()
    };
    for r in experiment::paper_runs() {
        match experiment::run(&robot, &plant, r.controller, &r.trajectory, &config) {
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
