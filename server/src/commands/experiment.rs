//! `trident experiment paper`: the paper's comparison on a simulated plant.
//!
//! Writes, under `--out`: one CSV per run (`line-ct.csv`, …), `summary.json`, `summary.md` and
//! the figures (`line-path.png`, `line-errors.png`, `line-torques.png`, and the same for the
//! circle), and prints the summary table.

use clap::ValueEnum;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;
use trident_control::PlantConfig;
use trident_control::experiment::{self, ExperimentConfig, Run, paper_runs};

use super::{CliError, load_robot};
use crate::csv::write_table;
use crate::figures::{self, PALETTE, Panel, Series};

/// Which experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExperimentName {
    /// The paper's comparison: line and circle × CT, NCT parameters 1, NCT parameters 2.
    Paper,
}

/// `trident experiment`.
#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment.
    pub name: ExperimentName,
    /// Plant preset (ideal, frictionless, paper, asymmetric) or a plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// Output folder.
    #[arg(long, default_value = "out/experiment-paper")]
    pub out: PathBuf,
    /// Control period [s].
    #[arg(long, default_value_t = 0.002)]
    pub period_s: f64,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Skip the PNG figures.
    #[arg(long)]
    pub no_figures: bool,
    /// Also write every run as a rerun recording (one per run) into this `.rrd` file.
    #[arg(long, value_name = "FILE")]
    pub rerun_save: Option<PathBuf>,
    /// Also write every run into this MCAP file, each run's channels under
    /// `/<trajectory>/<controller>` (e.g. `/circle/nct-p1/trident/state`), on one time axis.
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
}

/// One line of `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// `line` or `circle`.
    pub trajectory: String,
    /// `ct`, `nct-p1` or `nct-p2`.
    pub controller: String,
    /// RMS error per axis [m].
    pub rms_error_m: [f64; 2],
    /// Max |error| per axis [m].
    pub max_error_m: [f64; 2],
    /// Peak |τ| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The plant's name.
    pub plant: String,
    /// Control period [s].
    pub period_s: f64,
    /// The runs.
    pub runs: Vec<RunSummary>,
}

/// The columns of a run's CSV.
pub const RUN_COLUMNS: [&str; 16] = [
    "t",
    "xd",
    "yd",
    "x",
    "y",
    "ex",
    "ey",
    "tau1",
    "tau2",
    "tau3",
    "V",
    "vxd",
    "vyd",
    "vx",
    "vy",
    "saturated",
];

fn write_run(path: &Path, run: &Run) -> anyhow::Result<()> {
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    let rows = run.samples.iter().map(|s| {
        vec![
            s.t_s,
            s.reference.position_m.x,
            s.reference.position_m.y,
            s.position_m.x,
            s.position_m.y,
            s.error_m.x,
            s.error_m.y,
            s.torque_nm[0],
            s.torque_nm[1],
            s.torque_nm[2],
            s.control.lyapunov,
            s.reference.velocity_m_s.x,
            s.reference.velocity_m_s.y,
            s.velocity_m_s.x,
            s.velocity_m_s.y,
            f64::from(u8::from(s.saturated)),
        ]
    });
    write_table(&mut file, &RUN_COLUMNS, rows)?;
    file.flush()?;
    Ok(())
}

/// The summary as a Markdown table.
pub fn markdown_table(summary: &Summary) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Paper comparison on plant `{}`, control period {} ms.\n",
        summary.plant,
        summary.period_s * 1e3
    );
    md.push_str("| trajectory | controller | RMS error x [mm] | RMS error y [mm] | max error x [mm] | max error y [mm] | peak τ1 [N·m] | peak τ2 [N·m] | peak τ3 [N·m] |\n");
    md.push_str("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
    for r in &summary.runs {
        let _ = writeln!(
            md,
            "| {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.2} | {:.2} | {:.2} |",
            r.trajectory,
            r.controller,
            r.rms_error_m[0] * 1e3,
            r.rms_error_m[1] * 1e3,
            r.max_error_m[0] * 1e3,
            r.max_error_m[1] * 1e3,
            r.peak_torque_nm[0],
            r.peak_torque_nm[1],
            r.peak_torque_nm[2]
        );
    }
    md
}

fn draw_figures(out: &Path, trajectory: &str, runs: &[(&str, &Run)]) -> anyhow::Result<()> {
    let color = |k: usize| PALETTE[k + 1];
    let mut path_series = vec![Series {
        label: "desired".into(),
        color: PALETTE[0],
        dashed: true,
        points: runs[0]
            .1
            .samples
            .iter()
            .map(|s| (s.reference.position_m.x, s.reference.position_m.y))
            .collect(),
    }];
    // One series per controller, drawing `f` of each sample.
    let per_run = |f: &dyn Fn(&experiment::RunSample) -> (f64, f64)| {
        runs.iter()
            .enumerate()
            .map(|(k, (name, run))| Series {
                label: name.to_string(),
                color: color(k),
                dashed: false,
                points: run.samples.iter().map(f).collect(),
            })
            .collect::<Vec<_>>()
    };
    path_series.extend(per_run(&|s| (s.position_m.x, s.position_m.y)));
    let deviation = per_run(&|s| (-s.error_m.x * 1e3, -s.error_m.y * 1e3));
    figures::draw(
        &out.join(format!("{trajectory}-path.png")),
        (1400, 700),
        &format!("{trajectory}: desired and actual path"),
        1,
        2,
        &[
            Panel {
                title: "path".into(),
                x_label: "x [m]".into(),
                y_label: "y [m]".into(),
                series: path_series,
                equal_aspect: true,
            },
            Panel {
                title: "actual − desired (magnified)".into(),
                x_label: "x − xd [mm]".into(),
                y_label: "y − yd [mm]".into(),
                series: deviation,
                equal_aspect: true,
            },
        ],
    )?;
    let per_axis = |f: &dyn Fn(&experiment::RunSample) -> f64| per_run(&|s| (s.t_s, f(s)));
    let panel = |title: &str, y_label: &str, series| Panel {
        title: title.into(),
        x_label: "t [s]".into(),
        y_label: y_label.into(),
        series,
        equal_aspect: false,
    };
    figures::draw(
        &out.join(format!("{trajectory}-errors.png")),
        (1100, 800),
        &format!("{trajectory}: tracking error"),
        2,
        1,
        &[
            panel("error x", "ex [mm]", per_axis(&|s| s.error_m.x * 1e3)),
            panel("error y", "ey [mm]", per_axis(&|s| s.error_m.y * 1e3)),
        ],
    )?;
    figures::draw(
        &out.join(format!("{trajectory}-torques.png")),
        (1100, 1000),
        &format!("{trajectory}: actuator torques"),
        3,
        1,
        &[
            panel("actuator 1", "τ1 [N·m]", per_axis(&|s| s.torque_nm[0])),
            panel("actuator 2", "τ2 [N·m]", per_axis(&|s| s.torque_nm[1])),
            panel("actuator 3", "τ3 [N·m]", per_axis(&|s| s.torque_nm[2])),
        ],
    )?;
    Ok(())
}

#[cfg(feature = "rerun")]
fn write_rerun(
    path: &Path,
    robot: &trident_control::RobotDescription,
    results: &[(&str, &str, Run)],
) -> Result<(), CliError> {
    let outline = trident_control::RobotModel::new(robot).workspace_outline();
    let runs: Vec<(String, &Run)> = results
        .iter()
        .map(|(t, c, run)| (format!("{t} · {c}"), run))
        .collect();
    let bytes = crate::viewer::export::experiment_to_rrd(robot, &outline, &runs)
        .map_err(|e| CliError::Failure(anyhow::anyhow!("rerun recording: {e}")))?;
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn write_rerun(
    _path: &Path,
    _robot: &trident_control::RobotDescription,
    _results: &[(&str, &str, Run)],
) -> Result<(), CliError> {
    Err(CliError::bad(crate::viewer::unavailable().0))
}

/// Run the command.
pub fn run(args: &ExperimentArgs) -> Result<(), CliError> {
    if args.rerun_save.is_some() && !crate::viewer::AVAILABLE {
        return Err(CliError::bad(crate::viewer::unavailable().0));
    }
    let robot = load_robot(args.robot.as_ref())?;
    let plant = PlantConfig::load(&args.plant).map_err(CliError::bad)?;
    if !(args.period_s.is_finite() && args.period_s > 0.0 && args.period_s <= 0.1) {
        return Err(CliError::bad(format!(
            "--period-s must be in (0, 0.1] s, got {}",
            args.period_s
        )));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let config = ExperimentConfig {
        period_s: args.period_s,
        ..ExperimentConfig::default()
    };
    let mut summary = Summary {
        plant: plant.name.clone(),
        period_s: args.period_s,
        runs: Vec::new(),
    };
    let mut results: Vec<(&'static str, &'static str, Run)> = Vec::new();
    let specs = paper_runs();
    let count = specs.len();
    let mut progress = super::progress::Progress::new("experiment");
    for (i, spec) in specs.into_iter().enumerate() {
        progress.advance(
            i as f64 / count as f64,
            &format!(
                "run {} of {count}: {} with {}",
                i + 1,
                spec.trajectory_name,
                spec.controller_name
            ),
        );
        let run = experiment::run(&robot, &plant, spec.controller, &spec.trajectory, &config)
            .map_err(|e| {
                CliError::bad(format!(
                    "{} with {}: {e}",
                    spec.trajectory_name, spec.controller_name
                ))
            })?;
        write_run(
            &args.out.join(format!(
                "{}-{}.csv",
                spec.trajectory_name, spec.controller_name
            )),
            &run,
        )?;
        summary.runs.push(RunSummary {
            trajectory: spec.trajectory_name.into(),
            controller: spec.controller_name.into(),
            rms_error_m: run.metrics.rms_error_m,
            max_error_m: run.metrics.max_error_m,
            peak_torque_nm: run.metrics.peak_torque_nm,
        });
        results.push((spec.trajectory_name, spec.controller_name, run));
    }
    progress.finish();
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&summary).map_err(anyhow::Error::from)? + "\n",
    )?;
    let table = markdown_table(&summary);
    std::fs::write(args.out.join("summary.md"), &table)?;
    if !args.no_figures {
        for trajectory in ["line", "circle"] {
            let runs: Vec<(&str, &Run)> = results
                .iter()
                .filter(|(t, _, _)| *t == trajectory)
                .map(|(_, c, r)| (*c, r))
                .collect();
            draw_figures(&args.out, trajectory, &runs)?;
        }
    }
    if let Some(path) = &args.mcap {
        let outline = trident_control::RobotModel::new(&robot).workspace_outline();
        let runs: Vec<(&str, &str, &Run)> =
            results.iter().map(|(t, c, run)| (*t, *c, run)).collect();
        let bytes =
            crate::telemetry::mcap_run::experiment_to_mcap(&robot, args.period_s, &outline, &runs)
                .map_err(|e| CliError::Failure(anyhow::anyhow!("{e}")))?;
        std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))?;
        println!(
            "MCAP (each run under /<trajectory>/<controller>): {}",
            path.display()
        );
    }
    if let Some(path) = &args.rerun_save {
        write_rerun(path, &robot, &results)?;
        println!("rerun recording (one per run): {}", path.display());
    }
    print!("{table}");
    println!("\nwrote {}", args.out.display());
    Ok(())
}
