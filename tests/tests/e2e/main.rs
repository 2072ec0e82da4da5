//! End-to-end tests of the `trident` binary (one test binary; the harness is in `src/lib.rs`).

use std::path::Path;

use trident_tests::{Table, trident, trident_bad_input, trident_ok};

fn is_png(path: &Path) -> bool {
    let bytes = std::fs::read(path).unwrap_or_default();
    bytes.len() > 20_000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

#[test]
fn experiment_paper_writes_runs_summary_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = trident_ok(
        dir.path(),
        &["experiment", "paper", "--plant", "paper", "--out", "out"],
    );
    assert!(stdout.contains("| circle | nct-p1 |"), "{stdout}");
    let out = dir.path().join("out");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let runs = summary["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 6);
    let mut rms = std::collections::HashMap::new();
    for r in runs {
        let (t, c) = (
            r["trajectory"].as_str().unwrap(),
            r["controller"].as_str().unwrap(),
        );
        assert!(["line", "circle"].contains(&t) && ["ct", "nct-p1", "nct-p2"].contains(&c));
        assert_eq!(r["rms_error_m"].as_array().unwrap().len(), 2);
        assert_eq!(r["max_error_m"].as_array().unwrap().len(), 2);
        assert_eq!(r["peak_torque_nm"].as_array().unwrap().len(), 3);
        rms.insert(
            (t.to_string(), c.to_string()),
            r["rms_error_m"][0].as_f64().unwrap() + r["rms_error_m"][1].as_f64().unwrap(),
        );
        let table = Table::read(&out.join(format!("{t}-{c}.csv")));
        for column in [
            "t", "xd", "yd", "x", "y", "ex", "ey", "tau1", "tau2", "tau3", "V",
        ] {
            assert!(
                table.header.iter().any(|h| h == column),
                "{t}-{c}.csv lacks {column}"
            );
        }
        let time = table.column("t");
        assert!((time[1] - time[0] - 0.002).abs() < 1e-12);
        assert!(*time.last().unwrap() > 0.4);
    }
    for t in ["line", "circle"] {
        assert!(
            rms[&(t.to_string(), "nct-p1".to_string())] < rms[&(t.to_string(), "ct".to_string())]
        );
        for figure in ["path", "errors", "torques"] {
            assert!(
                is_png(&out.join(format!("{t}-{figure}.png"))),
                "{t}-{figure}.png"
            );
        }
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert_eq!(
        md.lines()
            .filter(|l| l.starts_with("| line") || l.starts_with("| circle"))
            .count(),
        6
    );
}

#[test]
fn experiment_rerun_save_writes_one_recording_per_run() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = trident_ok(
        dir.path(),
        &[
            "experiment",
            "paper",
            "--out",
            "out",
            "--no-figures",
            "--rerun-save",
            "paper.rrd",
        ],
    );
    assert!(stdout.contains("paper.rrd"), "{stdout}");
    let summary = trident_tests::read_rrd(&dir.path().join("paper.rrd"));
    let recordings = summary["recordings"].as_array().unwrap();
    assert_eq!(recordings.len(), 6, "one recording per run");
    for r in recordings {
        let name = r["name"].as_str().unwrap();
        let (trajectory, controller) = name.split_once(" · ").unwrap_or_else(|| panic!("{name}"));
        let rows = Table::read(
            &dir.path()
                .join(format!("out/{trajectory}-{controller}.csv")),
        )
        .rows
        .len() as u64;
        for entity in [
            "robot/chains",
            "robot/end_effector",
            "robot/reference",
            "tracking/error",
            "tracking/lyapunov",
            "torque",
        ] {
            let e = &r["entities"][entity];
            assert_eq!(e["rows"].as_u64(), Some(rows), "{name}: {entity}");
            assert_eq!(
                e["cycles"]["unique"].as_u64(),
                Some(rows),
                "{name}: {entity}"
            );
            assert_eq!(
                e["cycles"]["max"].as_u64(),
                Some(rows - 1),
                "{name}: {entity}"
            );
        }
        assert!(r["entities"]["robot/path"]["rows"].as_u64().unwrap() >= 1);
    }
}

#[test]
fn identify_finds_the_paper_plants_friction_and_writes_a_fragment() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = trident_ok(
        dir.path(),
        &[
            "identify",
            "--plant",
            "paper",
            "--json",
            "--out",
            "friction.toml",
        ],
    );
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let joints = report["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 3);
    for j in joints {
        for (fit, truth) in [
            ("coulomb_nm", "coulomb_nm"),
            ("viscous_nm_s_per_rad", "viscous_nm_s_per_rad"),
        ] {
            let (f, t) = (j[fit].as_f64().unwrap(), j["true"][truth].as_f64().unwrap());
            assert!((f / t - 1.0).abs() < 0.1, "{fit}: {f} vs {t}");
        }
        assert!(j["residual_rms_nm"].as_f64().unwrap() > 0.0);
    }
    let fragment = std::fs::read_to_string(dir.path().join("friction.toml")).unwrap();
    assert!(
        fragment.contains("[friction]") && fragment.contains("coulomb_nm = ["),
        "{fragment}"
    );
    // The human report says the same.
    let text = trident_ok(dir.path(), &["identify", "--plant", "paper"]);
    assert!(
        text.contains("Coulomb") && text.contains("true (error)"),
        "{text}"
    );
}

#[test]
fn tune_prints_json_and_writes_gains_report_and_figure() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = trident_ok(
        dir.path(),
        &[
            "tune",
            "--plant",
            "paper",
            "--trajectory",
            "paper-line",
            "--json",
            "--out",
            "tuned",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["gains"]["kind"], "nct");
    for key in ["rms_error_m", "baseline_rms_error_m"] {
        assert_eq!(r[key].as_array().unwrap().len(), 2, "{key}");
    }
    assert_eq!(r["peak_torque_nm"].as_array().unwrap().len(), 3);
    assert!(r["runs"].as_u64().unwrap() > 50);
    // The paper's steps and, by default, the robust optimizer after them: better than the
    // paper's parameters 1 on both axes (the procedure alone is not).
    let steps: Vec<&str> = r["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["step"].as_str().unwrap())
        .collect();
    assert_eq!(steps, ["1", "2", "3", "4-5", "6", "7", "optimizer"]);
    for axis in 0..2 {
        assert!(
            r["rms_error_m"][axis].as_f64() < r["baseline_rms_error_m"][axis].as_f64(),
            "{r}"
        );
    }
    let out = dir.path().join("tuned");
    let gains: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("gains.json")).unwrap()).unwrap();
    assert_eq!(gains, r["gains"]);
    assert!(
        std::fs::read_to_string(out.join("report.md"))
            .unwrap()
            .contains("| 6 |")
    );
    assert!(is_png(&out.join("errors.png")));
    // --procedure-only: the paper's steps alone.
    let stdout = trident_ok(
        dir.path(),
        &[
            "tune",
            "--trajectory",
            "paper-line",
            "--procedure-only",
            "--json",
            "--out",
            "p",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        r["steps"].as_array().unwrap().len(),
        6,
        "steps 1, 2, 3, 4-5, 6, 7"
    );
}

#[test]
fn trajectory_line_samples_the_paper_line() {
    let dir = tempfile::tempdir().unwrap();
    trident_ok(
        dir.path(),
        &[
            "trajectory",
            "line",
            "--from",
            "0.22,0.19",
            "--to",
            "0.35,0.29",
            "--dt",
            "0.001",
            "--out",
            "line.csv",
        ],
    );
    let table = Table::read(&dir.path().join("line.csv"));
    assert_eq!(table.header, ["t", "x", "y", "vx", "vy", "ax", "ay"]);
    let t = table.column("t");
    // 0.164 m at 0.5 m/s with 75 ms ramps (the paper's ≈ 0.403 s).
    let expected = 0.15 + (0.13f64.hypot(0.10) - 0.0375) / 0.5;
    assert!(
        (t.last().unwrap() - expected).abs() < 1e-9,
        "{} vs {expected}",
        t.last().unwrap()
    );
    let last = table.rows.last().unwrap();
    assert!((last[1] - 0.35).abs() < 1e-12 && (last[2] - 0.29).abs() < 1e-12);
    let speed: f64 = table
        .rows
        .iter()
        .map(|r| r[3].hypot(r[4]))
        .fold(0.0, f64::max);
    assert!((speed - 0.5).abs() < 1e-9);
}

#[test]
fn trajectory_circle_both_directions() {
    let dir = tempfile::tempdir().unwrap();
    for (flag, file) in [("--ccw", "ccw.csv"), ("--cw", "cw.csv")] {
        trident_ok(
            dir.path(),
            &[
                "trajectory",
                "circle",
                "--center",
                "0.29,0.25",
                "--start",
                "0.29,0.31",
                "--speed",
                "0.5",
                flag,
                "--turns",
                "0.5",
                "--out",
                file,
            ],
        );
    }
    let ccw = Table::read(&dir.path().join("ccw.csv"));
    let cw = Table::read(&dir.path().join("cw.csv"));
    let mid = ccw.rows.len() / 4;
    assert!(ccw.rows[mid][1] < 0.29 && cw.rows[mid][1] > 0.29);
}

#[test]
fn rejected_path_exits_2_with_a_one_line_reason() {
    let dir = tempfile::tempdir().unwrap();
    let o = trident(
        dir.path(),
        &[
            "trajectory",
            "line",
            "--from",
            "0.29,0.25",
            "--to",
            "0.29,0.9",
            "--out",
            "x.csv",
        ],
    );
    assert_eq!(o.code, 2, "{o:?}");
    assert_eq!(o.stderr.trim().lines().count(), 1, "{}", o.stderr);
    assert!(
        o.stderr.contains("t = ")
            && (o.stderr.contains("out of reach") || o.stderr.contains("singularity")),
        "{}",
        o.stderr
    );
    assert!(!dir.path().join("x.csv").exists());
    trident_bad_input(
        dir.path(),
        "trajectory line --from 0.29 --to 0.3,0.3 --out x.csv",
        "--from",
    );
    trident_bad_input(
        dir.path(),
        "trajectory line --from 0.25,0.25 --to 0.3,0.3 --vmax=-1 --out x.csv",
        "vmax",
    );
}

/// Replaying the torques of a closed-loop run on the ideal plant (no delay, exact) open-loop
/// through the same plant reproduces the run's motion.
#[test]
fn simulate_replays_recorded_torques() {
    let dir = tempfile::tempdir().unwrap();
    trident_ok(
        dir.path(),
        &[
            "experiment",
            "paper",
            "--plant",
            "ideal",
            "--out",
            "ideal",
            "--no-figures",
        ],
    );
    let recorded = dir.path().join("ideal/line-nct-p1.csv");
    trident_ok(
        dir.path(),
        &[
            "simulate",
            "--plant",
            "ideal",
            "--start",
            "0.22,0.19",
            "--torques",
            recorded.to_str().unwrap(),
            "--out",
            "replay.csv",
        ],
    );
    let run = Table::read(&recorded);
    let replay = Table::read(&dir.path().join("replay.csv"));
    assert_eq!(
        replay.header,
        ["t", "x", "y", "vx", "vy", "qa1", "qa2", "qa3"]
    );
    assert_eq!(replay.rows.len(), run.rows.len());
    let (x, y) = (run.column("x"), run.column("y"));
    for (k, row) in replay.rows.iter().enumerate() {
        assert!(
            (row[1] - x[k]).abs() < 1e-9 && (row[2] - y[k]).abs() < 1e-9,
            "row {k}: {row:?} vs ({}, {})",
            x[k],
            y[k]
        );
    }
}

#[test]
fn simulate_bad_inputs_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bad.csv"), "t,tau1,tau2\n0,1,2\n").unwrap();
    std::fs::write(
        dir.path().join("ok.csv"),
        "t,tau1,tau2,tau3\n0,0,0,0\n0.002,0,0,0\n",
    )
    .unwrap();
    trident_bad_input(
        dir.path(),
        "simulate --start 0.29,0.25 --torques bad.csv --out o.csv",
        "tau3",
    );
    trident_bad_input(
        dir.path(),
        "simulate --plant nonesuch --start 0.29,0.25 --torques ok.csv --out o.csv",
        "nonesuch",
    );
    let o = trident(
        dir.path(),
        &[
            "simulate",
            "--start",
            "5,5",
            "--torques",
            "ok.csv",
            "--out",
            "o.csv",
        ],
    );
    assert_eq!(o.code, 2, "{o:?}");
    trident_ok(
        dir.path(),
        &[
            "simulate",
            "--start",
            "0.29,0.25",
            "--torques",
            "ok.csv",
            "--out",
            "o.csv",
        ],
    );
    assert_eq!(Table::read(&dir.path().join("o.csv")).rows.len(), 2);
}

#[test]
fn invalid_robot_file_exits_2_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/default.toml"
    ))
    .unwrap();
    std::fs::write(
        dir.path().join("robot.toml"),
        shipped.replace("passive_link_m = 0.244", "passive_link_m = 0"),
    )
    .unwrap();
    let o = trident(
        dir.path(),
        &["experiment", "paper", "--robot", "robot.toml", "--out", "o"],
    );
    assert_eq!(o.code, 2);
    assert!(o.stderr.contains("chain[0].passive_link_m"), "{}", o.stderr);
}

#[test]
fn user_plant_file_is_accepted_without_recompiling() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("heavy.toml"),
        "name = \"heavy\"\n[inertia]\npayload_kg = 1.0\n[friction]\nkind = \"none\"\n",
    )
    .unwrap();
    let stdout = trident_ok(
        dir.path(),
        &[
            "experiment",
            "paper",
            "--plant",
            "heavy.toml",
            "--out",
            "o",
            "--no-figures",
        ],
    );
    assert!(stdout.contains("plant `heavy`"), "{stdout}");
}

/// `trident rt-check` at 1 ms for 1.5 s with `extra` flags; its `--json` report.
fn rt_check_json(extra: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec![
        "rt-check",
        "--period-us",
        "1000",
        "--seconds",
        "1.5",
        "--json",
    ];
    args.extend_from_slice(extra);
    let stdout = trident_ok(dir.path(), &args);
    serde_json::from_str(stdout.trim()).unwrap()
}

#[test]
fn rt_check_prints_its_timing_statistics_as_json() {
    let report = rt_check_json(&[]);
    assert_eq!(report["period_us"], 1000);
    let cycles = report["cycles"].as_u64().unwrap();
    // A sanity range, not a timing assertion: a stalled machine may lose some cycles.
    assert!((500..=1600).contains(&cycles), "{cycles} cycles");
    assert!(report["overruns"].as_u64().is_some());
    let period = &report["period_error_us"];
    let [p50, p99, p999, max] = ["p50", "p99", "p999", "max"].map(|k| period[k].as_f64().unwrap());
    assert!(p50 <= p99 && p99 <= p999 && p999 <= max, "{period}");
    for k in ["p50", "p99", "max"] {
        assert!(report["compute_us"][k].as_f64().unwrap() > 0.0);
    }
    // The compute time split into the cycle's stages: each timed in every cycle, and together
    // within the cycle's compute time (the stages are nested in it, on the same clock).
    let stages = report["stages_us"].as_object().unwrap();
    let names = [
        "commands",
        "drive_read",
        "estimate",
        "supervise",
        "motion",
        "controller",
        "drive_write",
        "publish",
    ];
    assert_eq!(stages.len(), names.len(), "{stages:?}");
    let compute_count = report["compute_us"]["count"].as_u64().unwrap();
    let mut stage_mean_sum = 0.0;
    for name in names {
        let q = &stages[name];
        assert_eq!(q["count"].as_u64(), Some(compute_count), "{name}: {q}");
        stage_mean_sum += q["mean"].as_f64().unwrap();
    }
    let compute_mean = report["compute_us"]["mean"].as_f64().unwrap();
    assert!(
        stage_mean_sum > 0.0 && stage_mean_sum <= compute_mean + 0.01,
        "stages {stage_mean_sum} µs vs compute {compute_mean} µs on average"
    );
    assert!(report["realtime"]["fifo"]["status"].is_string());
}

/// The rings the loop publishes into are allocated zeroed, and the kernel maps such pages on
/// first touch: the loop took a page fault every few cycles until its first lap (165 in 5 s at
/// 2 ms), each in a cycle's publish. They are written once before the first cycle now — checked
/// without the memory lock, which would hide it where it is granted.
#[test]
fn regression_the_loop_takes_page_faults_in_its_cycles() {
    let report = rt_check_json(&["--no-lock-memory"]);
    let cycles = report["cycles"].as_u64().unwrap();
    let usage = &report["thread_usage"];
    let faults = usage["minor_faults"].as_u64().unwrap() + usage["major_faults"].as_u64().unwrap();
    assert!(
        faults * 50 < cycles,
        "{faults} page faults in {cycles} cycles: {usage}"
    );
    // The loop sleeps between cycles (a voluntary switch each, where it woke in time).
    assert!(usage["voluntary_switches"].as_u64().unwrap() > 0, "{usage}");
    // The plant's step is the simulated drive's work between cycles, timed apart from the
    // cycle's compute time.
    let between = &report["drive_between_cycles_us"];
    assert!(
        between["count"].as_u64().unwrap() >= cycles - 1,
        "{between}"
    );
    assert!(between["mean"].as_f64().unwrap() > 0.0, "{between}");
}

/// The CPUs each thread of process `pid` may run on, by thread name.
fn thread_cpus(pid: u32) -> Vec<(String, Vec<usize>)> {
    let mut threads = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
    {
        let path = task.path();
        let (Ok(name), Ok(status)) = (
            std::fs::read_to_string(path.join("comm")),
            std::fs::read_to_string(path.join("status")),
        ) else {
            continue;
        };
        let list = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap()
            .trim()
            .to_string();
        threads.push((name.trim().to_string(), parse_cpu_list(&list)));
    }
    threads
}

/// "0-2,5" → [0, 1, 2, 5].
fn parse_cpu_list(list: &str) -> Vec<usize> {
    list.split(',')
        .flat_map(|part| {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap()
        })
        .collect()
}

/// By default the loop has a CPU to itself where there are two or more: it is pinned to the
/// last one the process may use, and every other thread of the server — HTTP, recorder, the
/// threads started after the loop — runs on the others. On one CPU nothing is pinned.
#[test]
fn serve_gives_the_loop_a_cpu_of_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let server = trident_tests::ServerProcess::start(dir.path());
    // Threads the handlers start on demand, too.
    let (status, _) = server.http("GET", "/api/state", None, None);
    assert_eq!(status, 200);
    let mine = thread_cpus(std::process::id())
        .into_iter()
        .next()
        .unwrap()
        .1;
    let threads = thread_cpus(server.child.id());
    let (_, loop_cpus) = threads
        .iter()
        .find(|(name, _)| name == "trident-rt")
        .unwrap_or_else(|| panic!("no loop thread among {threads:?}"));
    if mine.len() < 2 {
        assert_eq!(loop_cpus, &mine, "one CPU: nothing pinned");
        return;
    }
    let loop_cpu = *mine.last().unwrap();
    assert_eq!(loop_cpus, &vec![loop_cpu], "{threads:?}");
    for (name, cpus) in &threads {
        if name != "trident-rt" {
            assert!(
                !cpus.contains(&loop_cpu),
                "{name} may run on the loop's CPU: {threads:?}"
            );
            assert!(!cpus.is_empty());
        }
    }
    assert!(
        server.banner.contains("other threads off its CPU granted"),
        "{}",
        server.banner
    );
}

/// The scheduling policy of process `pid`'s thread `name` (0 normal, 1 SCHED_FIFO).
fn thread_policy(pid: u32, name: &str) -> u32 {
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
    {
        let path = task.path();
        if std::fs::read_to_string(path.join("comm")).is_ok_and(|c| c.trim() == name) {
            let sched = std::fs::read_to_string(path.join("sched")).unwrap();
            return sched
                .lines()
                .find_map(|l| l.strip_prefix("policy"))
                .and_then(|v| v.trim_start_matches([' ', ':']).trim().parse().ok())
                .unwrap_or_else(|| panic!("no policy in {sched}"));
        }
    }
    panic!("no thread {name} in process {pid}");
}

/// The loop asks for SCHED_FIFO (and locked memory) by default, and the banner says what it
/// got; `--no-realtime` keeps it in the normal scheduler.
#[test]
fn serve_asks_for_sched_fifo_by_default_and_no_realtime_opts_out() {
    let dir = tempfile::tempdir().unwrap();
    let server = trident_tests::ServerProcess::start(dir.path());
    let banner = &server.banner;
    let granted = banner.contains("SCHED_FIFO granted (priority 80)");
    assert!(
        granted || banner.contains("SCHED_FIFO refused ("),
        "not asked for: {banner}"
    );
    assert!(!banner.contains("memory lock not requested"), "{banner}");
    assert_eq!(
        thread_policy(server.child.id(), "trident-rt"),
        u32::from(granted)
    );
    drop(server);
    let plain = trident_tests::ServerProcess::start_with(
        dir.path(),
        &["--no-realtime"],
        std::process::Stdio::inherit(),
    );
    assert!(
        plain.banner.contains("SCHED_FIFO not requested")
            && plain.banner.contains("memory lock not requested"),
        "{}",
        plain.banner
    );
    assert_eq!(thread_policy(plain.child.id(), "trident-rt"), 0);
}

#[test]
fn rt_check_refuses_a_period_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    trident_bad_input(
        dir.path(),
        "rt-check --period-us 20000 --seconds 1",
        "is not in 250..=10000",
    );
}

/// Issue 16: each message names what is wrong in the user's terms — a missing plant file is
/// missing (not an "unknown plant"), a bad trajectory lists the presets, a period out of range
/// names its flag in µs, zero threads is refused, `serve --help` shows its defaults.
#[test]
fn cli_messages_name_the_problem_in_the_users_terms() {
    let dir = tempfile::tempdir().unwrap();
    trident_bad_input(
        dir.path(),
        "rt-check --plant missing.toml --seconds 0.1",
        "cannot read plant missing.toml: no such file",
    );
    trident_bad_input(
        dir.path(),
        "tune --trajectory nope",
        "give paper-line, paper-circle, or a trajectory request JSON file",
    );
    trident_bad_input(
        dir.path(),
        "rt-check --period-us 5",
        "'--period-us <PERIOD_US>': 5 is not in 250..=10000",
    );
    trident_bad_input(
        dir.path(),
        "tune --threads 0",
        "'--threads <THREADS>': 0 is not in 1..",
    );
    let help = trident_ok(dir.path(), &["serve", "--help"]);
    for default in [
        "[default: 127.0.0.1:8080",
        "[default: runs",
        "[default: paper",
        "[default: 0.002",
        "[default: 3",
        "at least 8 characters",
    ] {
        assert!(help.contains(default), "serve --help lacks {default:?}");
    }
}

/// `--listen localhost:PORT` was refused ("must be ADDRESS:PORT"): a host name resolves.
#[test]
fn serve_listens_on_a_host_name() {
    use std::io::{BufRead, BufReader};
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(trident_tests::trident_bin())
        .args([
            "serve",
            "--listen",
            "localhost:0",
            "--no-realtime",
            "--runs-dir",
            "runs",
        ])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let line = BufReader::new(child.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok)
        .find(|l| l.starts_with("Trident on http://"));
    let _ = child.kill();
    let _ = child.wait();
    let line = line.expect("serve --listen localhost:0 printed no banner");
    assert!(
        line.contains("127.0.0.1:") || line.contains("[::1]:"),
        "{line}"
    );
}

/// `snapshot` without a desktop session printed the Vulkan loader's "XDG_RUNTIME_DIR is invalid"
/// twice before its own line; a success prints one line.
#[test]
fn regression_snapshot_printed_loader_noise_without_a_session() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(trident_tests::trident_bin())
        .args([
            "snapshot", "--out", "s.png", "--width", "200", "--height", "200",
        ])
        .current_dir(dir.path())
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("NODEVICE_SELECT")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("drawn on"), "{stderr}");
}

/// Progress: live lines on a terminal (a pseudo-terminal from `script`), nothing extra when
/// the output is piped.
#[test]
fn long_commands_show_progress_on_a_terminal_and_nothing_when_piped() {
    let dir = tempfile::tempdir().unwrap();
    let command = format!(
        "{} rt-check --seconds 1.5 --period-us 2000 --no-realtime --json",
        trident_tests::trident_bin().display()
    );
    let tty = std::process::Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .current_dir(dir.path())
        .output()
        .expect("script (util-linux) runs a command on a pseudo-terminal; install util-linux");
    let text = String::from_utf8_lossy(&tty.stdout);
    assert!(tty.status.success(), "{text}");
    assert!(
        text.contains("rt-check: ") && text.contains(" cycles, "),
        "{text}"
    );
    let piped = trident(
        dir.path(),
        &[
            "rt-check",
            "--seconds",
            "1",
            "--period-us",
            "2000",
            "--no-realtime",
            "--json",
        ],
    );
    assert_eq!(piped.code, 0, "{}", piped.stderr);
    assert!(!piped.stderr.contains("rt-check: "), "{}", piped.stderr);
    serde_json::from_str::<serde_json::Value>(&piped.stdout).expect("only the JSON report");
}

mod ethercat;
mod fleet;
mod foxglove;
mod hardening;

mod serve {
    use std::time::{Duration, Instant};

    use trident_tests::ServerProcess;

    pub(crate) fn json(text: &str) -> serde_json::Value {
        // Bodies may come chunked: take the JSON object inside.
        let start = text.find('{').unwrap_or(0);
        let end = text.rfind('}').map_or(text.len(), |i| i + 1);
        serde_json::from_str(&text[start..end]).unwrap_or_else(|e| panic!("{e}: {text}"))
    }

    pub(crate) const PAPER_CIRCLE: &str = r#"{"kind":"paper-circle"}"#;
    /// The paper's circle, five times round (a run long enough to be killed in the middle).
    pub(crate) const LONG_CIRCLE: &str =
        r#"{"kind":"circle","center":[0.29,0.25],"start":[0.29,0.31],"speed":0.5,"turns":5}"#;

    /// Lease, enable, load `trajectory` and start it.
    pub(crate) fn start_circle(server: &ServerProcess, trajectory: &str) -> String {
        let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
        assert_eq!(status, 200, "{body}");
        let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
        let (status, body) = server.http("POST", "/api/motion/enable", Some(&lease), None);
        assert_eq!(status, 200, "{body}");
        std::thread::sleep(Duration::from_millis(100));
        let (status, body) = server.http("POST", "/api/trajectory", Some(&lease), Some(trajectory));
        assert_eq!(status, 200, "{body}");
        let (status, body) = server.http("POST", "/api/motion/start", Some(&lease), None);
        assert_eq!(status, 200, "{body}");
        lease
    }

    fn only_run(runs_dir: &std::path::Path) -> std::path::PathBuf {
        let runs: Vec<_> = std::fs::read_dir(runs_dir).unwrap().flatten().collect();
        assert_eq!(runs.len(), 1, "one run recorded");
        runs[0].path()
    }

    /// The API's contract, checked by an independent fuzzer against the live server: at least
    /// 1000 cases generated from the OpenAPI document over every operation, with the operator
    /// token and a lease; no response is a server error or outside its documented schema;
    /// afterwards the server answers and the loop has no fault.
    #[test]
    fn schemathesis_finds_no_server_error_and_no_undocumented_response() {
        let schemathesis = trident_tests::schemathesis();
        let dir = tempfile::tempdir().unwrap();
        // Generous rate limits and lease, so the generated requests reach the handlers.
        std::fs::write(
            dir.path().join("fuzz.toml"),
            "[http]\nrate_limit_per_s = 100000.0\nrate_limit_burst = 100000.0\n[lease]\nttl_s = 3600.0\n",
        )
        .unwrap();
        let server = ServerProcess::start_with(
            dir.path(),
            &["--config", "fuzz.toml"],
            std::process::Stdio::inherit(),
        );
        // One recorded run, so the run routes have something to find.
        let lease = start_circle(&server, r#"{"kind":"paper-line"}"#);
        let run_id = run_id(&wait_for_complete_run(&server, Duration::from_secs(20)));
        let (status, doc) = server.http("GET", "/api/openapi.json", None, None);
        assert_eq!(status, 200);
        std::fs::write(dir.path().join("openapi.json"), doc).unwrap();
        std::fs::write(
            dir.path().join("schemathesis.toml"),
            format!("[parameters]\nid = \"{run_id}\"\nfile = \"app.js\"\n"),
        )
        .unwrap();
        let out = std::process::Command::new(&schemathesis)
            .arg("--config-file")
            .arg(dir.path().join("schemathesis.toml"))
            .arg("run")
            .arg(dir.path().join("openapi.json"))
            .args(["--url", &format!("http://{}", server.addr)])
            .args([
                "-H",
                &format!("Authorization: Bearer {}", trident_tests::OPERATOR_TOKEN),
            ])
            .args(["-H", &format!("X-Lease-Id: {lease}")])
            .args(["--checks", "not_a_server_error,response_schema_conformance"])
            .args([
                "--max-examples",
                "60",
                "--seed",
                "20261215",
                "--workers",
                "2",
            ])
            .args(["--request-timeout", "30"])
            .env("NO_COLOR", "1")
            .output()
            .expect("running schemathesis");
        let report = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "schemathesis found failures:\n{report}"
        );
        let generated: u64 = report
            .lines()
            .skip_while(|l| !l.starts_with("Test cases:"))
            .nth(1)
            .and_then(|l| l.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no test case count in:\n{report}"));
        assert!(generated >= 1000, "only {generated} cases:\n{report}");
        assert!(report.contains("27 selected / 27 total"), "{report}");
        // The server survived and the loop never faulted.
        let (status, _) = server.http("GET", "/healthz", None, None);
        assert_eq!(status, 200);
        let (_, state) = server.http("GET", "/api/state", None, None);
        let state = json(&state);
        assert!(state["fault"].is_null(), "a fault after fuzzing: {state}");
        assert!(state["loop"]["cycles"].as_u64().unwrap() > 0);
    }

    /// A token the operator gave (flag, environment, file) is theirs: the banner says where
    /// it came from and never prints it back.
    #[test]
    fn serve_prints_how_to_log_in_and_answers_without_echoing_given_tokens() {
        let dir = tempfile::tempdir().unwrap();
        let server = ServerProcess::start(dir.path());
        assert!(
            server.banner.contains("operator token: (as configured)"),
            "{}",
            server.banner
        );
        assert!(server.banner.contains("viewer token:   (as configured)"));
        assert!(!server.banner.contains(trident_tests::OPERATOR_TOKEN));
        assert!(!server.banner.contains(trident_tests::VIEWER_TOKEN));
        let (status, body) = server.http("GET", "/api/state", None, None);
        assert_eq!(status, 200, "{body}");
        assert!(json(&body)["mode"].is_string());
    }

    /// A run cut by SIGKILL is readable up to its last flush, and the next start-up closes it
    /// as `interrupted` with what survived (issue 14, defect 10).
    #[test]
    fn a_run_killed_with_sigkill_is_readable_up_to_its_last_flush() {
        let dir = tempfile::tempdir().unwrap();
        let mut server = ServerProcess::start(dir.path());
        start_circle(&server, LONG_CIRCLE);
        std::thread::sleep(Duration::from_millis(2500));
        let (_, body) = server.http("GET", "/api/state", None, None);
        let seq_at_kill = json(&body)["seq"].as_u64().unwrap();
        server.signal("KILL");
        let _ = server.child.wait();
        let run = only_run(&server.runs_dir);
        let manifest = json(&std::fs::read_to_string(run.join("manifest.json")).unwrap());
        assert_eq!(
            manifest["status"], "recording",
            "killed before it could close"
        );
        let csv = std::fs::read_to_string(run.join("samples.csv")).unwrap();
        let complete: Vec<&str> = csv.lines().take(csv.matches('\n').count()).collect();
        assert!(complete[0].starts_with("seq,t,mode,"));
        // Flushed and fsynced every 100 ms (50 cycles): the cycles lost between the last state
        // read before the kill and the last row on disk. Printed; asserted far above what a
        // stalled VM adds (`scripts/kill-trials` prints the distribution over many kills).
        let last_on_disk: u64 = complete
            .last()
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap_or(0);
        let lost = seq_at_kill.saturating_sub(last_on_disk);
        eprintln!(
            "SIGKILL at cycle {seq_at_kill}: {lost} cycles lost (the last on disk {last_on_disk})"
        );
        assert!(lost <= 250, "{lost} cycles lost (flush every 50)");
        let columns = complete[0].split(',').count();
        let mut previous = None;
        for row in &complete[1..] {
            let fields: Vec<&str> = row.split(',').collect();
            assert_eq!(fields.len(), columns, "a whole row: {row}");
            let seq: u64 = fields[0].parse().unwrap();
            if let Some(p) = previous {
                assert_eq!(seq, p + 1, "no gaps");
            }
            previous = Some(seq);
        }
        // A server started again on the same runs directory lists it with what survived.
        drop(server);
        let server = ServerProcess::start(dir.path());
        let id = run.file_name().unwrap().to_string_lossy().to_string();
        let (status, body) = server.http("GET", &format!("/api/runs/{id}"), None, None);
        assert_eq!(status, 200, "{body}");
        let listed = json(&body);
        // Closed at start-up as interrupted, with exactly the whole rows that survived.
        assert_eq!(listed["status"], "interrupted", "{listed}");
        assert_eq!(
            listed["samples"].as_u64().unwrap() as usize,
            complete.len() - 1
        );
        let on_disk = json(&std::fs::read_to_string(run.join("manifest.json")).unwrap());
        assert_eq!(on_disk["status"], "interrupted");
        assert_eq!(on_disk["last_seq"].as_u64(), Some(last_on_disk));
        assert!(on_disk["checksum_fnv1a64"].is_string());
        assert!(
            std::fs::read(run.join("samples.csv"))
                .unwrap()
                .ends_with(b"\n"),
            "the cut row is gone"
        );
        let (status, csv) = server.http("GET", &format!("/api/runs/{id}/samples.csv"), None, None);
        assert_eq!(status, 200);
        assert!(csv.contains("seq,t,mode,"));
    }

    #[test]
    fn sigterm_during_motion_stops_the_robot_and_completes_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        sigterm_during_motion(ServerProcess::start(dir.path()));
    }

    /// With its standard output closed (the banner piped into a program that has exited), the
    /// SIGTERM handler's message panicked on the broken pipe before it stopped the robot.
    #[test]
    fn regression_sigterm_with_stdout_closed_panicked_before_stopping_the_robot() {
        let dir = tempfile::tempdir().unwrap();
        sigterm_during_motion(ServerProcess::start_then_close_stdout(dir.path()));
    }

    /// SIGTERM 1.2 s into the paper circle: the server stops the robot, completes the
    /// recording and exits 0.
    fn sigterm_during_motion(mut server: ServerProcess) {
        start_circle(&server, PAPER_CIRCLE);
        std::thread::sleep(Duration::from_millis(1200));
        server.signal("TERM");
        let started = Instant::now();
        let status = loop {
            if let Some(s) = server.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "did not exit after SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(status.success(), "{status:?}");
        let run = only_run(&server.runs_dir);
        let manifest = json(&std::fs::read_to_string(run.join("manifest.json")).unwrap());
        assert_eq!(manifest["status"], "complete");
        let csv = std::fs::read_to_string(run.join("samples.csv")).unwrap();
        assert_eq!(
            csv.lines().count() as u64,
            manifest["samples"].as_u64().unwrap() + 1
        );
        let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
        assert!(
            ["enabled", "disabled"].contains(&last[2]),
            "ended {}",
            last[2]
        );
        // Stopped: the robot's speed at the end is small.
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let speed = f64::hypot(
            last[col("vx")].parse().unwrap(),
            last[col("vy")].parse().unwrap(),
        );
        assert!(speed < 0.02, "still moving at {speed} m/s");
        assert!(manifest["end_reason"].as_str().is_some());
    }

    /// Wait until the only run in `runs_dir` is complete; its manifest.
    pub(crate) fn wait_for_complete_run(
        server: &ServerProcess,
        max: Duration,
    ) -> serde_json::Value {
        let started = Instant::now();
        loop {
            if let Ok(entries) = std::fs::read_dir(&server.runs_dir) {
                for e in entries.flatten() {
                    if let Ok(text) = std::fs::read_to_string(e.path().join("manifest.json")) {
                        let m = json(&text);
                        if m["status"] == "complete" {
                            return m;
                        }
                    }
                }
            }
            assert!(started.elapsed() < max, "no complete run within {max:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stop the server the way an operator would (SIGTERM) and wait for it to exit cleanly.
    fn terminate(server: &mut ServerProcess) {
        server.signal("TERM");
        let started = Instant::now();
        loop {
            if let Some(status) = server.child.try_wait().unwrap() {
                assert!(status.success(), "{status:?}");
                return;
            }
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "did not exit after SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The entities every source logs once per cycle (the sink's `entities::PER_CYCLE`).
    const PER_CYCLE: [&str; 7] = [
        "robot/chains",
        "robot/end_effector",
        "robot/reference",
        "tracking/error",
        "tracking/lyapunov",
        "torque",
        "loop/mode",
    ];

    /// `entity` holds one row per cycle from `first` to `last`, without gaps or repeats.
    fn assert_every_cycle(recording: &serde_json::Value, entity: &str, first: u64, last: u64) {
        let e = &recording["entities"][entity];
        assert!(
            e.is_object(),
            "no entity {entity}: {}",
            recording["entities"]
        );
        let rows = e["rows"].as_u64().unwrap();
        let cycles = &e["cycles"];
        assert_eq!(
            cycles["count"].as_u64().unwrap(),
            rows,
            "{entity}: a cycle per row"
        );
        assert_eq!(
            cycles["unique"].as_u64().unwrap(),
            rows,
            "{entity}: no cycle twice"
        );
        let (min, max) = (
            cycles["min"].as_u64().unwrap(),
            cycles["max"].as_u64().unwrap(),
        );
        assert_eq!(
            max - min + 1,
            rows,
            "{entity}: no gaps between {min} and {max}"
        );
        assert!(
            min <= first && last <= max,
            "{entity}: cycles {min}..={max} do not cover {first}..={last}"
        );
    }

    pub(crate) fn run_id(manifest: &serde_json::Value) -> String {
        manifest["id"].as_str().unwrap().to_string()
    }

    #[test]
    fn rerun_save_holds_every_cycle_of_the_paper_circle_and_runs_export_as_rrd() {
        let dir = tempfile::tempdir().unwrap();
        let live = dir.path().join("live.rrd");
        let target = format!("save={}", live.display());
        let mut server = ServerProcess::start_with(
            dir.path(),
            &["--rerun", &target],
            std::process::Stdio::inherit(),
        );
        assert!(server.banner.contains("rerun: save="), "{}", server.banner);
        start_circle(&server, PAPER_CIRCLE);
        let manifest = wait_for_complete_run(&server, Duration::from_secs(20));
        let (first, last) = (
            manifest["first_seq"].as_u64().unwrap(),
            manifest["last_seq"].as_u64().unwrap(),
        );
        // The same run, exported from the runs list.
        let (status, rrd) = server.http_bytes(
            "GET",
            &format!("/api/runs/{}/recording.rrd", run_id(&manifest)),
            None,
            None,
        );
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&rrd));
        let exported = dir.path().join("run.rrd");
        std::fs::write(&exported, &rrd).unwrap();
        let (status, _) = server.http("GET", "/api/runs/run-0-000/recording.rrd", None, None);
        assert_eq!(status, 404);
        let (_, metrics) = server.http("GET", "/metrics", None, None);
        assert!(metrics.contains("trident_rerun_connected 1"), "{metrics}");
        terminate(&mut server);

        // The live file: every cycle since the loop started, the run's among them.
        let summary = trident_tests::read_rrd(&live);
        let recording = &summary["recordings"][0];
        for entity in PER_CYCLE
            .iter()
            .chain(&["loop/period_error", "loop/compute"])
        {
            assert_every_cycle(recording, entity, first, last);
        }
        assert_eq!(recording["entities"]["robot/chains"]["cycles"]["min"], 0);
        for entity in ["robot/bases", "robot/workspace"] {
            assert!(
                recording["entities"][entity]["static_rows"]
                    .as_u64()
                    .unwrap()
                    >= 1,
                "{entity} static"
            );
        }
        assert!(
            recording["entities"]["robot/path"]["rows"]
                .as_u64()
                .unwrap()
                >= 1
        );
        let texts: Vec<&str> = recording["texts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_str().unwrap())
            .collect();
        for needle in [
            "mode enabled → running",
            "trajectory v1 loaded",
            "mode running → enabled",
        ] {
            assert!(
                texts.iter().any(|t| t.contains(needle)),
                "{needle:?} in {texts:?}"
            );
        }

        // The export: exactly the run's rows.
        let summary = trident_tests::read_rrd(&exported);
        let recording = &summary["recordings"][0];
        let samples = manifest["samples"].as_u64().unwrap();
        for entity in PER_CYCLE.iter().chain(&["loop/period_error"]) {
            assert_every_cycle(recording, entity, first, last);
            assert_eq!(
                recording["entities"][entity]["rows"].as_u64().unwrap(),
                samples,
                "{entity}"
            );
        }
        assert!(
            recording["entities"]["robot/path"]["rows"]
                .as_u64()
                .unwrap()
                >= 1
        );
    }

    #[test]
    fn a_live_identification_and_its_recorded_runs_give_the_same_friction() {
        let dir = tempfile::tempdir().unwrap();
        let server = ServerProcess::start(dir.path());
        let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
        assert_eq!(status, 200, "{body}");
        let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
        let (status, _) = server.http("POST", "/api/motion/enable", Some(&lease), None);
        assert_eq!(status, 200);
        std::thread::sleep(Duration::from_millis(200));
        let request = r#"{"speeds_m_s":[0.1,0.3],"radius_m":0.06,"max_acceleration_m_s2":5}"#;
        let (status, body) = server.http("POST", "/api/identify", Some(&lease), Some(request));
        assert_eq!(status, 200, "{body}");
        let started = Instant::now();
        let live = loop {
            let (_, body) = server.http("GET", "/api/identify", None, None);
            let state = json(&body);
            match state["state"].as_str().unwrap() {
                "running" => {}
                "done" => break state["result"].clone(),
                other => panic!("{other}: {state}"),
            }
            assert!(started.elapsed() < Duration::from_secs(90));
            std::thread::sleep(Duration::from_millis(200));
        };
        // The same from the recorder's CSVs of the segments, offline.
        let mut args: Vec<String> = vec!["identify".into(), "--json".into()];
        for run in std::fs::read_dir(&server.runs_dir).unwrap().flatten() {
            args.push("--run".into());
            args.push(run.path().display().to_string());
        }
        assert_eq!(args.len(), 2 + 2 * 2, "two segments recorded: {args:?}");
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let offline: serde_json::Value =
            serde_json::from_str(trident_tests::trident_ok(dir.path(), &args).trim()).unwrap();
        for (a, b) in live["joints"]
            .as_array()
            .unwrap()
            .iter()
            .zip(offline["joints"].as_array().unwrap())
        {
            for key in ["coulomb_nm", "viscous_nm_s_per_rad"] {
                let (a, b) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
                assert!(
                    (a / b - 1.0).abs() < 0.03,
                    "{key}: live {a} vs from the runs {b}"
                );
                let truth = if key == "coulomb_nm" { 1.6 } else { 0.7 };
                assert!(
                    (b / truth - 1.0).abs() < 0.1,
                    "{key}: {b} vs the plant's {truth}"
                );
            }
        }
        assert!(
            offline["joints"][0].get("true").is_none(),
            "no truth for a recorded run"
        );
    }

    fn unused_port() -> u16 {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    }

    pub(crate) fn metric(server: &ServerProcess, name: &str) -> f64 {
        let (_, text) = server.http("GET", "/metrics", None, None);
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .unwrap_or_else(|| panic!("no {name} in {text}"))
            .trim()
            .parse()
            .unwrap()
    }

    /// The paper's circle on a fresh server with `extra` arguments: its manifest, and the
    /// loop's missed deadlines over the run.
    fn circle_run(
        extra: &[&str],
        stderr: std::process::Stdio,
    ) -> (serde_json::Value, f64, ServerProcess, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let server = ServerProcess::start_with(dir.path(), extra, stderr);
        start_circle(&server, PAPER_CIRCLE);
        let manifest = wait_for_complete_run(&server, Duration::from_secs(20));
        let missed = metric(&server, "trident_loop_missed_deadlines_total");
        (manifest, missed, server, dir)
    }

    #[test]
    fn a_run_with_the_viewer_unreachable_completes_like_one_without_rerun() {
        let (plain, plain_missed, mut plain_server, _d1) =
            circle_run(&[], std::process::Stdio::inherit());
        terminate(&mut plain_server);
        let err_dir = tempfile::tempdir().unwrap();
        let err_path = err_dir.path().join("stderr.log");
        let target = format!("connect=rerun+http://127.0.0.1:{}/proxy", unused_port());
        let (with, missed, mut server, _d2) = circle_run(
            &["--rerun", &target],
            std::fs::File::create(&err_path).unwrap().into(),
        );
        // Nothing reached a viewer, everything was dropped and counted, the loop never waited.
        assert_eq!(metric(&server, "trident_rerun_cycles_logged_total"), 0.0);
        assert!(metric(&server, "trident_rerun_cycles_dropped_total") > 500.0);
        assert_eq!(metric(&server, "trident_rerun_connected"), 0.0);
        terminate(&mut server);
        let stderr = std::fs::read_to_string(&err_path).unwrap();
        assert_eq!(
            stderr.matches("no viewer at").count(),
            1,
            "reported once: {stderr}"
        );
        // The same run: it ends the same way with the same cycles on the path. That tracking
        // and timing are unchanged is asserted where it holds on any machine — bit-identical
        // samples on the virtual clock (`server/tests/viewer.rs`); the wall-clock comparison
        // (period error and overruns with the sink off, to a file, at an absent viewer) is
        // `scripts/rerun-bench`, a benchmark, since this machine's stalls move both runs.
        assert_eq!(with["end_reason"], plain["end_reason"]);
        let samples = |m: &serde_json::Value| m["samples"].as_f64().unwrap();
        assert!(
            (samples(&with) - samples(&plain)).abs() <= 2.0 + missed + plain_missed,
            "{} vs {} samples",
            samples(&with),
            samples(&plain)
        );
    }

    /// The `rerun` command beside the Python interpreter that has the SDK.
    fn rerun_cli() -> std::path::PathBuf {
        let python = std::path::PathBuf::from(trident_tests::python());
        match python.parent() {
            Some(bin) if bin.join("rerun").is_file() => bin.join("rerun"),
            _ => "rerun".into(),
        }
    }

    /// A headless rerun receiver on `port` that saves what it gets to `file`.
    fn receiver(port: u16, file: &std::path::Path) -> std::process::Child {
        let child = std::process::Command::new(rerun_cli())
            .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
            .arg(file)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cannot start `rerun` ({e}): ./scripts/test installs rerun-sdk=={}",
                    trident_tests::RERUN_VERSION
                )
            });
        let started = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "rerun did not listen"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        child
    }

    fn stop_receiver(mut child: std::process::Child) {
        let _ = std::process::Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status();
        let started = Instant::now();
        while child.try_wait().unwrap().is_none() {
            if started.elapsed() > Duration::from_secs(10) {
                let _ = child.kill();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_for_metric(server: &ServerProcess, name: &str, value: f64) {
        let started = Instant::now();
        while metric(server, name) != value {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "{name} never became {value}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    #[test]
    fn a_live_viewer_gets_every_cycle_and_one_that_comes_back_gets_the_scene_again() {
        let dir = tempfile::tempdir().unwrap();
        let port = unused_port();
        let first_file = dir.path().join("viewer-1.rrd");
        let viewer = receiver(port, &first_file);
        let target = format!("connect=rerun+http://127.0.0.1:{port}/proxy");
        let mut server = ServerProcess::start_with(
            dir.path(),
            &["--rerun", &target],
            std::process::Stdio::inherit(),
        );
        wait_for_metric(&server, "trident_rerun_connected", 1.0);
        start_circle(&server, PAPER_CIRCLE);
        let manifest = wait_for_complete_run(&server, Duration::from_secs(20));
        std::thread::sleep(Duration::from_millis(300));
        // The viewer goes away; the server carries on; a new one on the same port is found.
        stop_receiver(viewer);
        wait_for_metric(&server, "trident_rerun_connected", 0.0);
        let second_file = dir.path().join("viewer-2.rrd");
        let viewer = receiver(port, &second_file);
        wait_for_metric(&server, "trident_rerun_connected", 1.0);
        // Data flows again: a second's worth of cycles logged since the reconnection.
        let logged = metric(&server, "trident_rerun_cycles_logged_total");
        let started = Instant::now();
        while metric(&server, "trident_rerun_cycles_logged_total") < logged + 500.0 {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "no data after reconnecting"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        terminate(&mut server);
        stop_receiver(viewer);

        let first = trident_tests::read_rrd(&first_file);
        assert_eq!(
            first["recordings"].as_array().map(Vec::len),
            Some(1),
            "one recording: {first}"
        );
        let recording = &first["recordings"][0];
        let (a, b) = (
            manifest["first_seq"].as_u64().unwrap(),
            manifest["last_seq"].as_u64().unwrap(),
        );
        for entity in PER_CYCLE {
            assert_every_cycle(recording, entity, a, b);
        }
        let second = trident_tests::read_rrd(&second_file);
        assert_eq!(
            second["recordings"].as_array().map(Vec::len),
            Some(1),
            "one recording after reconnecting: {second}"
        );
        let recording = &second["recordings"][0];
        assert!(
            recording["entities"]["robot/bases"]["static_rows"]
                .as_u64()
                .unwrap()
                >= 1,
            "the layout again: {}",
            recording["entities"]
        );
        assert!(
            recording["entities"]["robot/path"]["rows"]
                .as_u64()
                .unwrap()
                >= 1
        );
        let rows = recording["entities"]["robot/chains"]["rows"]
            .as_u64()
            .unwrap();
        assert!(rows > 100, "{rows} cycles after reconnecting");
        assert_every_cycle(
            recording,
            "robot/chains",
            recording["entities"]["robot/chains"]["cycles"]["min"]
                .as_u64()
                .unwrap(),
            recording["entities"]["robot/chains"]["cycles"]["max"]
                .as_u64()
                .unwrap(),
        );
    }
}

#[test]
fn serve_refuses_a_bad_configuration_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("bad.toml"),
        "[runtime.limits]\nfollowing_error_m = -1\n",
    )
    .unwrap();
    trident_bad_input(
        dir.path(),
        "serve --config bad.toml --listen 127.0.0.1:0",
        "runtime.limits.following_error_m",
    );
    std::fs::write(
        dir.path().join("typo.toml"),
        "[http]\nrate_limt_per_s = 5\n",
    )
    .unwrap();
    trident_bad_input(dir.path(), "serve --config typo.toml", "rate_limt_per_s");
    trident_bad_input(dir.path(), "serve --listen nowhere", "listen");
}

#[test]
fn snapshot_draws_the_robot_and_a_recorded_run_to_png() {
    let dir = tempfile::tempdir().unwrap();
    let o = trident(
        dir.path(),
        &[
            "snapshot", "--out", "home.png", "--width", "640", "--height", "480",
        ],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let png = std::fs::read(dir.path().join("home.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
    // IHDR: width and height, big-endian, at bytes 16..24.
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 640);
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 480);
    // A run folder as the recorder writes it.
    let run = dir.path().join("run");
    std::fs::create_dir(&run).unwrap();
    let mut csv = String::from(
        "seq,t,mode,xd,yd,x,y,ex,ey,tau1,tau2,tau3,V,gains_version,trajectory_version,vxd,vyd,axd,ayd,vx,vy,qa1,qa2,qa3,fault,flags,period_error_us\n",
    );
    for k in 0..200 {
        let a = k as f64 / 200.0 * std::f64::consts::TAU;
        let (x, y) = (0.29 + 0.06 * a.sin(), 0.25 + 0.06 * a.cos());
        csv.push_str(&format!("{k},{},running,{x},{y},{x},{y},0.0001,0,0,0,0,0,1,1,0,0,0,0,0,0,0.9,3.0,-1.2,none,0,0\n", k as f64 * 0.002));
    }
    std::fs::write(run.join("samples.csv"), csv).unwrap();
    trident_ok(
        dir.path(),
        &["snapshot", "--out", "run.png", "--run", "run"],
    );
    assert!(std::fs::read(dir.path().join("run.png")).unwrap().len() > 10_000);
    trident_bad_input(dir.path(), "snapshot --out x.png --width 0", "out of range");
    trident_bad_input(
        dir.path(),
        "snapshot --out x.png --width 5000",
        "out of range",
    );
    trident_bad_input(
        dir.path(),
        "snapshot --out x.png --run nonesuch",
        "samples.csv",
    );
}
