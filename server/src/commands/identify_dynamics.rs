//! `trident identify --dynamics`: the robot's inertial base parameters per chain, the
//! end-effector mass and the friction, from an optimized excitation on a simulated plant or from
//! recorded runs (Trident's own or another tool's CSV), with confidence and validation; `--out`
//! writes a complete robot description, `--excitation-out` the excitation to run on a rig.

use std::fmt::Write as _;

use trident_control::inertial::excitation::{ExcitationConfig, design_excitation};
use trident_control::trajectory::FourierPath;
use trident_control::{PlantConfig, RobotDescription, RobotModel};

use super::CliError;
use crate::identification::dynamics::{
    DynamicsReport, fit_report_keeping_rows, identified_description, identify_on_plant, write_whole,
};
use crate::identification::recordings::read_recording;

/// The excitation as a file: a `POST /api/trajectory` body (`{"kind":"fourier", …}`), or for a
/// `.csv` path the sampled reference every 2 ms.
pub fn excitation_file(path: &std::path::Path, fourier: &FourierPath) -> Result<String, CliError> {
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
    {
        let mut out = String::from("t,x,y,vx,vy,ax,ay\n");
        let steps = (fourier.duration_s() / 0.002).round() as usize;
        for k in 0..=steps {
            let t = k as f64 * 0.002;
            let r = fourier.sample(t);
            let _ = writeln!(
                out,
                "{t:.3},{},{},{},{},{},{}",
                r.position_m.x,
                r.position_m.y,
                r.velocity_m_s.x,
                r.velocity_m_s.y,
                r.acceleration_m_s2.x,
                r.acceleration_m_s2.y
            );
        }
        Ok(out)
    } else {
        let mut body =
            serde_json::to_value(fourier.parameters()).map_err(|e| CliError::Failure(e.into()))?;
        body["kind"] = "fourier".into();
        serde_json::to_string_pretty(&body).map_err(|e| CliError::Failure(e.into()))
    }
}

fn pct(value: f64, reference: f64) -> String {
    if reference.abs() > 1e-12 {
        format!("{:+.1} %", 100.0 * (value / reference - 1.0))
    } else {
        "—".into()
    }
}

/// The human-readable report: value ± 2σ, nominal and change, and the truth for a plant.
pub fn print_report(r: &DynamicsReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "dynamics from {}: {} cycles fitted, {} held out, torque delay {} cycles, {:.1} s",
        r.source, r.samples, r.validation_samples, r.delay_cycles, r.duration_s
    );
    let _ = writeln!(
        out,
        "condition number {:.1}, residual {:.4} N·m RMS, validation relative RMS {:.4}",
        r.condition_number, r.residual_rms_nm, r.validation_relative_rms
    );
    let _ = writeln!(
        out,
        "{:<14} {:>24} {:>11} {:>9}{}",
        "parameter",
        "identified ± 2σ",
        "nominal",
        "change",
        if r.truth.is_some() {
            "        true   error"
        } else {
            ""
        }
    );
    let base = r.identified.base();
    let nominal = r.nominal.base();
    let truth = r.truth.as_ref().map(|t| t.base());
    let stderr: Vec<f64> = (0..3)
        .map(|i| r.identified.chains[i].alpha_stderr_kg_m2.unwrap_or(0.0))
        .chain((0..3).map(|i| r.identified.chains[i].beta_stderr_kg_m2.unwrap_or(0.0)))
        .chain([r.identified.mu_stderr_kg.unwrap_or(0.0)])
        .chain((0..3).map(|i| r.identified.joints[i].coulomb_stderr_nm.unwrap_or(0.0)))
        .chain((0..3).map(|i| {
            r.identified.joints[i]
                .viscous_stderr_nm_s_per_rad
                .unwrap_or(0.0)
        }))
        .collect();
    let units = [
        "kg·m²", "kg·m²", "kg·m²", "kg·m²", "kg·m²", "kg·m²", "kg", "N·m", "N·m", "N·m", "N·m·s",
        "N·m·s", "N·m·s",
    ];
    for k in 0..13 {
        let name = trident_control::inertial::regressor::BASE_NAMES[k];
        let _ = write!(
            out,
            "{name:<14} {:>10.5} ± {:<8.5} {:<5} {:>9.5} {:>9}",
            base[k],
            2.0 * stderr[k],
            units[k],
            nominal[k],
            pct(base[k], nominal[k])
        );
        if let Some(t) = truth {
            let _ = write!(out, " {:>11.5} {:>7}", t[k], pct(base[k], t[k]));
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "split ({}): a1 a2 a3 per chain [kg·m²] = {}; end-effector mass {:.4} kg",
        r.split_convention.split(" (").next().unwrap_or(""),
        r.identified
            .chains
            .iter()
            .map(|c| format!("({:.5}, {:.5}, {:.5})", c.a1_kg_m2, c.a2_kg_m2, c.a3_kg_m2))
            .collect::<Vec<_>>()
            .join(" "),
        r.identified.end_effector_mass_kg
    );
    if !r.split_note.is_empty() {
        let _ = writeln!(out, "split: {}", r.split_note);
    }
    let _ = writeln!(
        out,
        "active constraints: {}",
        if r.active_constraints.is_empty() {
            "none".into()
        } else {
            r.active_constraints.join(", ")
        }
    );
    out
}

/// What `trident identify --dynamics` was asked (the `identify` arguments it uses).
#[derive(Debug, Clone)]
pub struct DynamicsOptions {
    /// Plant preset or file (`None` with no runs and an excitation file: design only).
    pub plant: Option<String>,
    /// Recorded runs to fit instead.
    pub run: Vec<std::path::PathBuf>,
    /// Where to write the identified description.
    pub out: Option<std::path::PathBuf>,
    /// Print JSON.
    pub json: bool,
    /// Where to write the excitation.
    pub excitation_out: Option<std::path::PathBuf>,
    /// Where to write the fit's equations.
    pub regressor_out: Option<std::path::PathBuf>,
    /// Share of the torque limit [-].
    pub torque_share: f64,
    /// Share of the speed limit [-].
    pub speed_share: f64,
}

/// `trident identify --dynamics`.
pub fn run(args: &DynamicsOptions, robot: &RobotDescription) -> Result<(), CliError> {
    let excitation = ExcitationConfig {
        torque_share: args.torque_share,
        speed_share: args.speed_share,
        ..ExcitationConfig::default()
    };
    let mut progress = super::progress::Progress::new("identify");
    if let Some(path) = &args.excitation_out {
        progress.update("designing the excitation (condition number of the regressor)…");
        let designed = design_excitation(&RobotModel::new(robot), &excitation)
            .map_err(|e| CliError::bad(format!("the excitation: {e}")))?;
        let text = excitation_file(path, &designed.path)?;
        write_whole(path, &text).map_err(|e| CliError::bad(format!("{}: {e}", path.display())))?;
        if args.run.is_empty() && args.plant.is_none() {
            progress.finish();
            println!(
                "wrote {} ({:.1} s, condition number {:.1}, peak torque {:.1} N·m, peak speed {:.2} m/s)",
                path.display(),
                designed.path.duration_s(),
                designed.condition_number,
                designed.peak_torque_nm,
                designed.peak_speed_m_s
            );
            return Ok(());
        }
    }
    let report = if !args.run.is_empty() {
        let mechanism = robot.mechanism();
        let mut recordings = Vec::with_capacity(args.run.len());
        for path in &args.run {
            progress.update(&format!("reading {}…", path.display()));
            recordings.push(
                read_recording(path, &mechanism)
                    .map_err(CliError::bad)?
                    .recording,
            );
        }
        progress.update("fitting the base parameters…");
        let source = args
            .run
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" + ");
        let (report, rows) = fit_report_keeping_rows(
            robot,
            &recordings,
            source,
            None,
            args.regressor_out.is_some(),
        )
        .map_err(CliError::bad)?;
        if let Some(path) = &args.regressor_out {
            let mut text = trident_control::inertial::regressor::BASE_NAMES.join(",");
            text.push_str(",y\n");
            for row in &rows {
                let cells: Vec<String> = row.iter().map(|v| format!("{v:e}")).collect();
                text.push_str(&cells.join(","));
                text.push('\n');
            }
            write_whole(path, &text)
                .map_err(|e| CliError::bad(format!("{}: {e}", path.display())))?;
        }
        report
    } else {
        let plant =
            PlantConfig::load(args.plant.as_deref().unwrap_or("paper")).map_err(CliError::bad)?;
        progress.update(&format!(
            "designing the excitation and running it on the simulated plant `{}`…",
            plant.name
        ));
        identify_on_plant(robot, &plant, &excitation)
            .map_err(CliError::bad)?
            .report
    };
    progress.finish();
    if let Some(out) = &args.out {
        let text = identified_description(robot, &report).map_err(CliError::bad)?;
        write_whole(out, &text).map_err(|e| CliError::bad(format!("{}: {e}", out.display())))?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| CliError::Failure(e.into()))?
        );
    } else {
        print!("{}", print_report(&report));
        if let Some(out) = &args.out {
            println!(
                "wrote {} (serve --robot {} loads it)",
                out.display(),
                out.display()
            );
        }
    }
    Ok(())
}
