//! `trident tune`: the paper's tuning procedure on a plant, step by step, then optionally a
//! robust Nelder–Mead refinement. Writes `gains.json` (the body `PUT /api/controller` takes),
//! `report.md` and `errors.png` (the error before and after) under `--out`.

use clap::ValueEnum;
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;
use trident_control::{ControllerGains, PlantConfig, Trajectory};

use super::{CliError, load_robot};
use crate::figures::{self, PALETTE, Panel, Series};
use crate::requests::{ControllerBody, TrajectoryBody};
use crate::tuning::{
    Evaluator, Score, StepReport, TuneOptions, TuneProgress, TuneResult, tune_reporting,
};

/// `trident tune`.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// Plant preset (ideal, frictionless, paper, asymmetric) or plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// `paper-line`, `paper-circle`, or a trajectory request JSON file (as the API takes, e.g.
    /// `{"kind":"line","from":[0.25,0.22],"to":[0.33,0.28]}`).
    #[arg(long, default_value = "paper-circle")]
    pub trajectory: String,
    /// The law to tune.
    #[arg(long, value_enum, default_value_t = TuneController::Nct)]
    pub controller: TuneController,
    /// The paper's steps alone, without the robust Nelder–Mead refinement that follows them by
    /// default (the procedure alone does not beat the paper's parameters 1; refined, it does).
    #[arg(long)]
    pub procedure_only: bool,
    /// Refine with Nelder–Mead after the procedure (the default; kept for old scripts).
    #[arg(long, hide = true, conflicts_with = "procedure_only")]
    pub optimize: bool,
    /// Output folder for the gains (gains.json), the report and its figures.
    #[arg(long, default_value = "out/tune")]
    pub out: PathBuf,
    /// Print one JSON object instead of the step-by-step report.
    #[arg(long)]
    pub json: bool,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Worker threads for the simulations, at least 1 (default: every core).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub threads: Option<u64>,
    /// Objective evaluations the optimizer may spend, 1–500 (each is 1 + 4 runs; as the tuning
    /// job's `max_evaluations`).
    #[arg(long, default_value_t = TuneOptions::default().max_evaluations as u64,
        value_parser = clap::value_parser!(u64).range(1..=500))]
    pub max_evaluations: u64,
}

/// Laws `trident tune` tunes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TuneController {
    /// Nonlinear computed torque (kp, kd, d1, d2, a1, a2).
    Nct,
    /// Computed torque (Klp, Kld).
    Ct,
}

/// What `--json` prints.
#[derive(Debug, Serialize)]
pub struct TuneReport {
    /// The tuned gains, in the API's request form.
    pub gains: ControllerBody,
    /// RMS error per axis with them [m].
    pub rms_error_m: [f64; 2],
    /// The same with the paper's gains (NCT parameters 1, or the paper's CT) [m].
    pub baseline_rms_error_m: [f64; 2],
    /// Peak torque per actuator with the tuned gains [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Simulated runs used.
    pub runs: usize,
    /// Wall time [s].
    pub seconds: f64,
    /// Worker threads.
    pub threads: usize,
    /// Each step.
    pub steps: Vec<StepReport>,
    /// The tuned gains on the plants perturbed by ±20 % in inertia and friction.
    pub robustness: Vec<RobustnessReport>,
}

/// One perturbed plant.
#[derive(Debug, Serialize)]
pub struct RobustnessReport {
    /// Which.
    pub plant: String,
    /// Stable (no fault, bounded errors and V).
    pub stable: bool,
    /// RMS error per axis [m].
    pub rms_error_m: [f64; 2],
    /// Peak torque per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Largest V.
    pub max_lyapunov: f64,
}

/// `paper-line`, `paper-circle`, or a trajectory request file.
pub fn parse_trajectory(text: &str) -> Result<Trajectory, CliError> {
    let body: TrajectoryBody = match text {
        "paper-line" | "paper-circle" => {
            serde_json::from_value(serde_json::json!({ "kind": text })).map_err(CliError::bad)?
        }
        path => {
            let json = std::fs::read_to_string(path).map_err(|e| {
                CliError::bad(format!(
                    "--trajectory {path}: {e}; give paper-line, paper-circle, or a trajectory \
                     request JSON file"
                ))
            })?;
            serde_json::from_str(&json)
                .map_err(|e| CliError::bad(format!("--trajectory {path}: {e}")))?
        }
    };
    body.to_trajectory()
        .map_err(|e| CliError::bad(format!("--trajectory: {}", e.message)))
}

/// The progress line while the optimizer runs: `evaluation 12 of 60, ETA 8 s`.
fn evaluation_text(progress: &TuneProgress<'_>) -> Option<String> {
    let TuneProgress::Evaluation { done, budget, .. } = *progress else {
        return None;
    };
    let eta = progress
        .eta_s()
        .map_or_else(String::new, |s| format!(", ETA {}", duration_text(s)));
    // The last move may take the optimizer a few points past its budget.
    Some(format!("evaluation {done} of {}{eta}", budget.max(done)))
}

/// `8 s`, `2 min 05 s`.
fn duration_text(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s < 60 {
        format!("{s} s")
    } else {
        format!("{} min {:02} s", s / 60, s % 60)
    }
}

/// One step of the report, as printed when it finishes.
fn step_line(s: &StepReport) -> String {
    format!(
        "step {:<9} {}  → RMS {} mm, peak τ {:.2} N·m, ringing {:.3} ({} runs)",
        s.step,
        s.detail,
        mm(s.rms_error_m),
        s.peak_torque_max_nm(),
        s.oscillation,
        s.runs
    )
}

fn mm(v: [f64; 2]) -> String {
    format!("{:.4} / {:.4}", v[0] * 1e3, v[1] * 1e3)
}

fn gains_text(g: &ControllerGains) -> String {
    serde_json::to_string(&ControllerBody::from_gains(g)).unwrap_or_default()
}

fn markdown(args: &TuneArgs, r: &TuneResult) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Tuning on plant `{}`, trajectory `{}`\n",
        args.plant, args.trajectory
    );
    md.push_str("| step | what | RMS error x / y [mm] | peak τ [N·m] | ringing | runs |\n");
    md.push_str("| --- | --- | ---: | ---: | ---: | ---: |\n");
    for s in &r.steps {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.2} | {:.3} | {} |",
            s.step,
            s.detail,
            mm(s.rms_error_m),
            s.peak_torque_max_nm(),
            s.oscillation,
            s.runs
        );
    }
    let _ = writeln!(
        md,
        "\nBaseline (the paper's gains): RMS {} mm. Tuned: RMS {} mm, peak torque {:.2} N·m.\n",
        mm(r.baseline.rms_error_m),
        mm(r.tuned.rms_error_m),
        r.tuned.peak_torque_max_nm()
    );
    let _ = writeln!(md, "Tuned gains: `{}`\n", gains_text(&r.tuned.gains));
    md.push_str("| perturbed plant | stable | RMS error x / y [mm] | peak τ [N·m] | max V |\n");
    md.push_str("| --- | --- | ---: | ---: | ---: |\n");
    for (name, s) in &r.robustness {
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {:.2} | {:.3e} |",
            s.stable,
            mm(s.rms_error_m),
            s.peak_torque_max_nm(),
            s.max_lyapunov
        );
    }
    let _ = writeln!(
        md,
        "\n{} simulated runs in {:.1} s. Figure: `errors.png` (before = the paper's gains, after = tuned).",
        r.runs, r.seconds
    );
    md
}

fn error_figure(path: &std::path::Path, before: &Score, after: &Score) -> anyhow::Result<()> {
    let series = |s: &Score, axis: usize, label: &str, k: usize| Series {
        label: label.into(),
        color: PALETTE[k],
        dashed: false,
        points: s
            .errors_m
            .iter()
            .map(|(t, e)| (*t, e[axis] * 1e3))
            .collect(),
    };
    let panel = |axis: usize, name: &str| Panel {
        title: format!("error {name}"),
        x_label: "t [s]".into(),
        y_label: format!("e{name} [mm]"),
        series: vec![
            series(before, axis, "before (paper's gains)", 1),
            series(after, axis, "after (tuned)", 2),
        ],
        equal_aspect: false,
    };
    figures::draw(
        path,
        (1100, 800),
        "tracking error before and after tuning",
        2,
        1,
        &[panel(0, "x"), panel(1, "y")],
    )
}

/// Run the command.
pub fn run(args: &TuneArgs) -> Result<(), CliError> {
    let robot = load_robot(args.robot.as_ref())?;
    let plant = PlantConfig::load(&args.plant).map_err(CliError::bad)?;
    let trajectory = parse_trajectory(&args.trajectory)?;
    let threads = args
        .threads
        .map(|n| n as usize)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let evaluator = Evaluator::new(robot, trajectory, threads);
    let options = TuneOptions {
        nct: args.controller == TuneController::Nct,
        optimize: !args.procedure_only,
        max_evaluations: args.max_evaluations as usize,
    };
    // Each step prints as it finishes (the report, not extra output); on a terminal a live line
    // says which step is running, and in the optimizer (the longest step) which evaluation of
    // how many and the time left.
    let mut progress = super::progress::Progress::new("tune");
    let steps = if options.nct { 7 } else { 3 } + usize::from(options.optimize);
    progress.advance(0.0, "step 1 (raise kp until it rings)…");
    let json = args.json;
    let mut done = 0;
    let result = tune_reporting(&evaluator, &plant, &options, &mut |p| match p {
        TuneProgress::Step(s) => {
            if !json {
                progress.suspend(|| println!("{}", step_line(s)));
            }
            done += 1;
            progress.advance(
                done as f64 / steps as f64,
                &format!("step {} done; next…", s.step),
            );
        }
        TuneProgress::Evaluation {
            done: k, budget, ..
        } => {
            let within = (k as f64 / budget as f64).min(1.0);
            progress.advance(
                (done as f64 + within) / steps as f64,
                &evaluation_text(&p).unwrap_or_default(),
            );
        }
    });
    progress.finish();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let body = ControllerBody::from_gains(&result.tuned.gains);
    std::fs::write(
        args.out.join("gains.json"),
        serde_json::to_string_pretty(&body).map_err(anyhow::Error::from)? + "\n",
    )?;
    let md = markdown(args, &result);
    std::fs::write(args.out.join("report.md"), &md)?;
    error_figure(
        &args.out.join("errors.png"),
        &result.baseline,
        &result.tuned,
    )?;
    if args.json {
        let report = TuneReport {
            gains: body,
            rms_error_m: result.tuned.rms_error_m,
            baseline_rms_error_m: result.baseline.rms_error_m,
            peak_torque_nm: result.tuned.peak_torque_nm,
            runs: result.runs,
            seconds: result.seconds,
            threads,
            steps: result.steps.clone(),
            robustness: result
                .robustness
                .iter()
                .map(|(name, s)| RobustnessReport {
                    plant: name.clone(),
                    stable: s.stable,
                    rms_error_m: s.rms_error_m,
                    peak_torque_nm: s.peak_torque_nm,
                    max_lyapunov: s.max_lyapunov,
                })
                .collect(),
        };
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| CliError::Failure(e.into()))?
        );
    } else {
        println!(
            "baseline (paper's gains): RMS {} mm, peak τ {:.2} N·m, ringing {:.3}; tuned: RMS {} mm",
            mm(result.baseline.rms_error_m),
            result.baseline.peak_torque_max_nm(),
            result.baseline.oscillation,
            mm(result.tuned.rms_error_m)
        );
        println!("gains: {}", gains_text(&result.tuned.gains));
        println!(
            "{} runs in {:.1} s on {threads} threads; wrote {}",
            result.runs,
            result.seconds,
            args.out.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_optimizers_progress_reads_evaluation_k_of_n_with_an_eta() {
        let p = TuneProgress::Evaluation {
            done: 12,
            budget: 60,
            elapsed_s: 2.0,
        };
        assert_eq!(
            evaluation_text(&p).as_deref(),
            Some("evaluation 12 of 60, ETA 8 s")
        );
        let slow = TuneProgress::Evaluation {
            done: 10,
            budget: 60,
            elapsed_s: 25.0,
        };
        assert_eq!(
            evaluation_text(&slow).as_deref(),
            Some("evaluation 10 of 60, ETA 2 min 05 s")
        );
        let past = TuneProgress::Evaluation {
            done: 63,
            budget: 60,
            elapsed_s: 3.0,
        };
        assert_eq!(
            evaluation_text(&past).as_deref(),
            Some("evaluation 63 of 63, ETA 0 s")
        );
    }
}
