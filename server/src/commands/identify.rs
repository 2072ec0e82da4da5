//! `trident identify`: Coulomb and viscous friction per joint, by least squares, from an
//! excitation run on a plant or from a recorded run of the robot; with `--dynamics`, every
//! chain's inertial base parameters, the end-effector mass and the friction, physically
//! consistent and with confidence, written as a complete robot description.

use std::fmt::Write as _;
use std::path::Path;
use std::path::PathBuf;

use anyhow::Context;
use trident_control::identification::{
    FitConfig, IdentifyConfig, Recording, fit_recordings, identify_on_plant,
};
use trident_control::{
    ControllerConfig, ControllerGains, PlantConfig, RobotDescription, RobotModel,
};

use super::{CliError, load_robot};
use crate::identification::{IdentifyReport, JointReport, TrueFriction, report};
use trident_runtime::Mode;

/// `trident identify`.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// Plant preset (ideal, frictionless, paper, asymmetric) or plant TOML file to run the
    /// excitation on [default: paper].
    #[arg(long)]
    pub plant: Option<String>,
    /// Identify the dynamics: per-chain inertial base parameters, the end-effector mass and
    /// friction (an optimized Fourier excitation on a plant, or recorded runs); `--out` then
    /// writes a complete robot description.
    #[arg(long)]
    pub dynamics: bool,
    /// With --dynamics: write the optimized excitation to this file (JSON: a trajectory body for
    /// POST /api/trajectory; .csv: t,x,y,vx,vy,ax,ay every 2 ms) to run on a rig and fit its
    /// recording. Without --plant and --run it only designs and writes it.
    #[arg(long)]
    pub excitation_out: Option<PathBuf>,
    /// With --dynamics and --run: write the equations the fit solved (13 base regressor
    /// columns, then y = Sᵀτ̄; one row per equation) as CSV, for an independent check.
    #[arg(long)]
    pub regressor_out: Option<PathBuf>,
    /// With --dynamics: the share of the torque limit the excitation's nominal torque may use.
    #[arg(long, default_value_t = 0.5)]
    pub torque_share: f64,
    /// With --dynamics: the share of the largest speed (2 m/s) the excitation may reach.
    #[arg(long, default_value_t = 0.5)]
    pub speed_share: f64,
    /// Fit recorded runs instead: a run's folder, its samples.csv or its run.mcap; repeat
    /// for several runs (e.g. the segments of a live identification).
    #[arg(long)]
    pub run: Vec<PathBuf>,
    /// Write the result to this file: a robot-description fragment (`[friction]`), or with
    /// --dynamics a complete robot description that `serve --robot FILE` loads.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of a report.
    #[arg(long)]
    pub json: bool,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
}

/// The true Coulomb and viscous values of a simulated plant.
pub fn plant_truth(plant: &PlantConfig, robot: &RobotDescription) -> [Option<TrueFriction>; 3] {
    let (coulomb, viscous) = plant.true_friction(robot);
    [0, 1, 2].map(|i| {
        Some(TrueFriction {
            coulomb_nm: coulomb[i],
            viscous_nm_s_per_rad: viscous[i],
        })
    })
}

/// The result as a robot-description fragment: a `[friction]` table that replaces the one in
/// `assets/robots/*.toml` (the smooth-sign width is kept from `robot`).
pub fn friction_fragment(r: &IdentifyReport, robot: &RobotDescription) -> String {
    let list = |f: &dyn Fn(&JointReport) -> f64| {
        r.joints
            .iter()
            .map(|j| format!("{:.4}", f(j).max(0.0)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Friction identified by `trident identify` from {} ({} of {} cycles, torque delay {} cycles).",
        r.source, r.samples_used, r.samples_total, r.delay_cycles
    );
    let _ = writeln!(
        out,
        "# Replace the [friction] table of a robot description with this one."
    );
    let _ = writeln!(out, "[friction]");
    let _ = writeln!(out, "coulomb_nm = [{}]", list(&|j| j.coulomb_nm));
    let _ = writeln!(
        out,
        "viscous_nm_s_per_rad = [{}]",
        list(&|j| j.viscous_nm_s_per_rad)
    );
    let _ = writeln!(
        out,
        "sign_smoothing_rad_s = {}",
        robot.friction.sign_smoothing_rad_s
    );
    out
}

/// Replace the `[friction]` table of a robot description's TOML text with `fragment`.
pub fn with_friction(description_toml: &str, fragment: &str) -> Result<String, String> {
    let mut doc: toml::Table = description_toml.parse().map_err(|e| format!("{e}"))?;
    let friction: toml::Table = fragment.parse().map_err(|e| format!("{e}"))?;
    doc.insert(
        "friction".into(),
        friction
            .get("friction")
            .cloned()
            .ok_or("no [friction] table")?,
    );
    toml::to_string(&doc).map_err(|e| e.to_string())
}

/// A recorded run (its folder, its `samples.csv` or its `run.mcap`) as a recording; only
/// cycles under control count (with torque off the torques say nothing about friction). A
/// folder is read from its CSV, or from its MCAP file where it has no CSV.
pub fn read_run_csv(path: &Path) -> Result<Recording, CliError> {
    let file = crate::identification::recordings::run_file(path);
    let bad = |e: &dyn std::fmt::Display| CliError::bad(format!("{}: {e}", file.display()));
    let bytes = std::fs::read(&file).map_err(|e| bad(&e))?;
    let rows = if crate::telemetry::mcap_run::is_mcap(&bytes) {
        crate::telemetry::mcap_run::read_states(&bytes, crate::telemetry::STATE_TOPIC)
            .map_err(|e| bad(&e))?
            .rows
    } else {
        crate::run_row::read_rows(&bytes).map_err(|e| bad(&e))?
    };
    let mut recording = Recording::default();
    for r in rows.iter().filter(|r| {
        matches!(
            r.mode,
            Mode::Running | Mode::Stopping | Mode::Enabled | Mode::Jogging
        )
    }) {
        recording.push(r.t, r.position_m(), r.velocity_m_s(), r.torque_nm());
    }
    Ok(recording)
}

/// Human-readable report.
pub fn print_report(r: &IdentifyReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "friction from {}: {} of {} cycles used, torque delay {} cycles, {:.1} s of motion",
        r.source, r.samples_used, r.samples_total, r.delay_cycles, r.duration_s
    );
    let _ = writeln!(
        out,
        "{:<6} {:>18} {:>24} {:>13} {:>22}",
        "joint", "Coulomb [N·m]", "viscous [N·m·s/rad]", "residual", "true (error)"
    );
    for (i, j) in r.joints.iter().enumerate() {
        let truth = j.truth.map_or(String::from("—"), |t| {
            let pct = |fit: f64, t: f64| {
                if t.abs() > 0.0 {
                    format!("{:+.1} %", 100.0 * (fit / t - 1.0))
                } else {
                    format!("{fit:+.3}")
                }
            };
            format!(
                "{:.3} ({}), {:.3} ({})",
                t.coulomb_nm,
                pct(j.coulomb_nm, t.coulomb_nm),
                t.viscous_nm_s_per_rad,
                pct(j.viscous_nm_s_per_rad, t.viscous_nm_s_per_rad)
            )
        });
        let _ = writeln!(
            out,
            "{:<6} {:>8.4} ± {:<7.4} {:>12.4} ± {:<9.4} {:>9.4} N·m   {truth}",
            i + 1,
            j.coulomb_nm,
            2.0 * j.coulomb_std_nm,
            j.viscous_nm_s_per_rad,
            2.0 * j.viscous_std_nm_s_per_rad,
            j.residual_rms_nm
        );
    }
    let _ = writeln!(
        out,
        "(± two standard errors; cycles slower than {} rad/s on any joint are left out, so a Stribeck \
breakaway excess does not read as Coulomb friction)",
        FitConfig::default().min_joint_rate_rad_s
    );
    out
}

/// Run the command.
pub fn run(args: &IdentifyArgs) -> Result<(), CliError> {
    let robot = load_robot(args.robot.as_ref())?;
    if args.dynamics {
        return super::identify_dynamics::run(
            &super::identify_dynamics::DynamicsOptions {
                plant: args.plant.clone(),
                run: args.run.clone(),
                out: args.out.clone(),
                json: args.json,
                excitation_out: args.excitation_out.clone(),
                regressor_out: args.regressor_out.clone(),
                torque_share: args.torque_share,
                speed_share: args.speed_share,
            },
            &robot,
        );
    }
    if args.excitation_out.is_some() {
        return Err(CliError::bad("--excitation-out needs --dynamics"));
    }
    let report = if !args.run.is_empty() {
        let recordings = args
            .run
            .iter()
            .map(|p| read_run_csv(p))
            .collect::<Result<Vec<_>, _>>()?;
        let model = RobotModel::new(&robot);
        let (fit, delay) = fit_recordings(&model.dynamics, &recordings, 3, &FitConfig::default())
            .map_err(CliError::bad)?;
        let duration = recordings.iter().map(Recording::duration_s).sum();
        let source = args
            .run
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" + ");
        report(&fit, delay, duration, source, [None; 3])
    } else {
        let plant =
            PlantConfig::load(args.plant.as_deref().unwrap_or("paper")).map_err(CliError::bad)?;
        let mut progress = super::progress::Progress::new("identify");
        progress.update(&format!(
            "exciting each joint on the simulated plant `{}` and fitting the friction…",
            plant.name
        ));
        let id = identify_on_plant(
            &robot,
            &plant,
            ControllerConfig::new(ControllerGains::NCT_PAPER_1),
            &IdentifyConfig::default(),
        )
        .map_err(|e| CliError::Failure(anyhow::anyhow!("{e}")))?;
        progress.finish();
        report(
            &id.fit,
            id.delay_cycles,
            id.duration_s,
            format!("plant:{}", plant.name),
            plant_truth(&plant, &robot),
        )
    };
    if let Some(out) = &args.out {
        std::fs::write(out, friction_fragment(&report, &robot))
            .with_context(|| format!("writing {}", out.display()))?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| CliError::Failure(e.into()))?
        );
    } else {
        print!("{}", print_report(&report));
        if let Some(out) = &args.out {
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fragment_replaces_the_friction_of_a_description_that_then_loads() {
        let robot = RobotDescription::default_robot();
        let r = IdentifyReport {
            joints: (0..3)
                .map(|i| JointReport {
                    coulomb_nm: 1.5 + 0.1 * i as f64,
                    viscous_nm_s_per_rad: 0.7,
                    residual_rms_nm: 0.1,
                    coulomb_std_nm: 0.01,
                    viscous_std_nm_s_per_rad: 0.01,
                    truth: None,
                })
                .collect(),
            source: "test".into(),
            delay_cycles: 2,
            samples_used: 100,
            samples_total: 200,
            duration_s: 1.0,
        };
        let fragment = friction_fragment(&r, &robot);
        let text = with_friction(
            include_str!("../../../assets/robots/default.toml"),
            &fragment,
        )
        .unwrap();
        let loaded = RobotDescription::from_toml_str(&text).unwrap();
        assert_eq!(loaded.friction.coulomb_nm.values(), [1.5, 1.6, 1.7]);
        assert_eq!(loaded.friction.viscous_nm_s_per_rad.values(), [0.7; 3]);
    }
}
