//! `trident replay RUN`: a recorded run re-run through the same loop code, every cycle compared
//! bit for bit (exit 0: no mismatch, 1: a mismatch, 2: it cannot be replayed); with
//! `--what-if`, its commands re-simulated with other gains, another controller, model or plant,
//! written as a new run and compared with the recorded one.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use clap::Args;

use super::CliError;
use super::frf::ControllerArg;
use super::progress::Progress;
use crate::config::ServerConfig;
use crate::recording::{Manifest, Retention, RunIndex, valid_run_id};
use crate::replay::what_if::{self, WhatIfOutput};
use crate::replay::{self, RecordError, ReplayReport, WhatIf, WhatIfReport, record};

/// `trident replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run: its folder, or its id in the runs directory.
    pub run: String,
    /// The runs directory [default: the configuration's `runs_dir`, else `runs`].
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// The server's configuration file (for its `runs_dir` and retention).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object on standard output.
    #[arg(long)]
    pub json: bool,
    /// Stop after this cycle (a sample's sequence number, as a mismatch names it).
    #[arg(long)]
    pub until: Option<u64>,
    /// Write the replayed cycles as CSV (the `samples.csv` columns).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Re-simulate the run's commands in closed loop with the changes below; writes a new run.
    #[arg(long)]
    pub what_if: bool,
    /// Gains from the first cycle: a JSON file of the body `PUT /api/controller` takes (e.g.
    /// `trident tune`'s gains.json); replaces the run's gain changes.
    #[arg(long, requires = "what_if")]
    pub gains: Option<PathBuf>,
    /// Another law, with its default gains unless --gains.
    #[arg(long, value_enum, requires = "what_if")]
    pub controller: Option<ControllerArg>,
    /// A robot description the controllers are built on (an identified model).
    #[arg(long, requires = "what_if")]
    pub robot: Option<PathBuf>,
    /// Another simulated plant: a preset (ideal, frictionless, paper, asymmetric) or a plant
    /// file [default: the run's own].
    #[arg(long, requires = "what_if")]
    pub plant: Option<String>,
}

/// The run's folder and id.
fn locate(args: &ReplayArgs) -> Result<(PathBuf, String), CliError> {
    let given = Path::new(&args.run);
    if given.is_dir() {
        let id = given
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        return Ok((given.to_path_buf(), id));
    }
    if !valid_run_id(&args.run) {
        return Err(CliError::bad(format!(
            "{}: neither a run folder nor a run id",
            args.run
        )));
    }
    let dir = runs_dir(args)?.join(&args.run);
    if !dir.is_dir() {
        return Err(CliError::bad(format!(
            "run {} is not in {}",
            args.run,
            dir.parent().unwrap_or(&dir).display()
        )));
    }
    Ok((dir, args.run.clone()))
}

fn config_of(args: &ReplayArgs) -> Result<ServerConfig, CliError> {
    match &args.config {
        Some(path) => ServerConfig::from_file(path).map_err(CliError::bad),
        None => Ok(ServerConfig::default()),
    }
}

fn runs_dir(args: &ReplayArgs) -> Result<PathBuf, CliError> {
    Ok(match &args.runs_dir {
        Some(d) => d.clone(),
        None => config_of(args)?.runs_dir,
    })
}

/// The run's manifest, if it has a readable one.
fn manifest_of(dir: &Path) -> Option<Manifest> {
    let text = std::fs::read_to_string(dir.join("manifest.json")).ok()?;
    serde_json::from_str(&text).ok()
}

fn what_if_of(args: &ReplayArgs) -> Result<WhatIf, CliError> {
    let gains = args.gains.as_deref().map(super::gains_file).transpose()?;
    let robot = args
        .robot
        .as_ref()
        .map(|p| super::load_robot(Some(p)))
        .transpose()?;
    let plant = match &args.plant {
        None => None,
        Some(p) if Path::new(p).is_file() => {
            let text =
                std::fs::read_to_string(p).map_err(|e| CliError::bad(format!("{p}: {e}")))?;
            let (_, plant) = replay::request::plant_of(&text).map_err(CliError::bad)?;
            Some((p.clone(), plant))
        }
        Some(p) => Some(replay::request::plant_of(p).map_err(CliError::bad)?),
    };
    Ok(WhatIf {
        gains,
        controller: args.controller.map(ControllerArg::kind),
        robot,
        plant,
    })
}

fn print_replay(report: &ReplayReport, json: bool) {
    for w in &report.warnings {
        eprintln!("trident: warning: {w}");
    }
    if json {
        println!("{}", serde_json::to_string(report).unwrap_or_default());
        return;
    }
    let last = report.first_cycle + report.cycles.saturating_sub(1);
    match &report.first_mismatch {
        None => println!(
            "run {}: 0 mismatches over {} cycles (cycles {}–{}){}",
            report.run,
            report.cycles,
            report.first_cycle,
            last,
            if report.truncated { ", truncated" } else { "" }
        ),
        Some(m) => println!(
            "run {}: {} mismatching cycles over {}; the first at cycle {}: {} recorded {}, replayed {}",
            report.run, report.mismatches, report.cycles, m.cycle, m.field, m.recorded, m.replayed
        ),
    }
}

fn mm(x: f64) -> String {
    format!("{:.4}", x * 1e3)
}

fn print_what_if(report: &WhatIfReport, json: bool) {
    if json {
        println!("{}", serde_json::to_string(report).unwrap_or_default());
        return;
    }
    let changes = if report.changes.is_empty() {
        "nothing changed".to_string()
    } else {
        report.changes.join(", ")
    };
    println!(
        "what if ({changes}) on {}: run {} from {}",
        report.plant,
        report.run.as_deref().unwrap_or("(not recorded)"),
        report.derived_from
    );
    let (r, w) = (&report.recorded, &report.what_if);
    println!("{:<28} {:>14} {:>14}", "", "recorded", "what-if");
    let row = |name: &str, a: String, b: String| println!("{name:<28} {a:>14} {b:>14}");
    for axis in 0..2 {
        let n = ["x", "y"][axis];
        row(
            &format!("RMS error {n} [mm]"),
            mm(r.rms_error_m[axis]),
            mm(w.rms_error_m[axis]),
        );
        row(
            &format!("max error {n} [mm]"),
            mm(r.max_error_m[axis]),
            mm(w.max_error_m[axis]),
        );
    }
    for k in 0..3 {
        row(
            &format!("peak torque {} [N·m]", k + 1),
            format!("{:.3}", r.peak_torque_nm[k]),
            format!("{:.3}", w.peak_torque_nm[k]),
        );
    }
    row("final mode", r.final_mode.clone(), w.final_mode.clone());
    for (a, b) in r.segments.iter().zip(&w.segments) {
        row(
            &format!("trajectory {} RMS x/y [mm]", a.trajectory_version),
            format!("{}/{}", mm(a.rms_error_m[0]), mm(a.rms_error_m[1])),
            format!("{}/{}", mm(b.rms_error_m[0]), mm(b.rms_error_m[1])),
        );
    }
}

/// Run it.
pub fn run(args: &ReplayArgs) -> Result<(), CliError> {
    let (dir, id) = locate(args)?;
    let manifest = manifest_of(&dir);
    if let Some(origin) = manifest.as_ref().and_then(|m| m.derived_from.clone()) {
        return Err(CliError::bad(replay::engine::derived_text(&id, &origin)));
    }
    let mcap = dir.join("run.mcap");
    if !mcap.is_file() {
        return Err(CliError::bad(format!(
            "run {id} has no run.mcap (recorded with [recorder] mcap = false): nothing to replay"
        )));
    }
    let record = record::read(&mcap, &id).map_err(|e| match e {
        RecordError::Io(why) => CliError::Failure(anyhow::anyhow!(why)),
        other => CliError::bad(other),
    })?;
    if args.what_if {
        let change = what_if_of(args)?;
        let config = config_of(args)?;
        let retention = Retention {
            max_runs: config.recorder.max_runs,
            max_total_bytes: config.recorder.max_total_bytes,
        };
        let parent = dir.parent().unwrap_or(Path::new(".")).to_path_buf();
        let index = Arc::new(RunIndex::load(&parent, retention));
        let mut progress = Progress::new("what-if");
        let (report, samples) = what_if::what_if(
            &record,
            &id,
            &change,
            Some(WhatIfOutput {
                index,
                manifest: manifest.clone(),
            }),
            &mut |f| progress.advance(f, "re-simulating"),
        )
        .map_err(CliError::bad)?;
        progress.finish();
        if let Some(path) = &args.csv {
            replay::write_csv(path, &samples)?;
        }
        print_what_if(&report, args.json);
        return Ok(());
    }
    let mut samples = Vec::new();
    let keep = args.csv.is_some();
    let report = replay::replay(
        &record,
        &id,
        args.until,
        replay::engine::cut_by_crash(manifest.as_ref()),
        |s| {
            if keep {
                samples.push(*s);
            }
        },
    )
    .map_err(CliError::bad)?;
    if let Some(path) = &args.csv {
        replay::write_csv(path, &samples)?;
    }
    print_replay(&report, args.json);
    if report.mismatches > 0 {
        return Err(CliError::Failure(anyhow::anyhow!(
            "{} of {} cycles did not replay",
            report.mismatches,
            report.cycles
        )));
    }
    Ok(())
}
