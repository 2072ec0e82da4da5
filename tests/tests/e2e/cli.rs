//! The binary's commands and what they write: experiments, identification, tuning,
//! trajectories, simulation, snapshots, robot and plant files, and the exit codes and messages
//! of bad input.

use std::path::Path;

use trident_tests::{
    Table, trident, trident_bad_input, trident_json, trident_line, trident_line_ok, trident_ok,
};

use crate::rerun::PER_CYCLE;

fn is_png(path: &Path) -> bool {
    let bytes = std::fs::read(path).unwrap_or_default();
    bytes.len() > 20_000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

#[test]
fn experiment_paper_writes_runs_summary_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = trident_line_ok(dir.path(), "experiment paper --plant paper --out out");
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
    let stdout = trident_line_ok(
        dir.path(),
        "experiment paper --out out --no-figures --rerun-save paper.rrd",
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
        // Every per-cycle entity but the loop's mode: an experiment has no loop.
        for entity in PER_CYCLE.into_iter().filter(|e| *e != "loop/mode") {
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
    let report = trident_json(
        dir.path(),
        "identify --plant paper --json --out friction.toml",
    );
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
    let text = trident_line_ok(dir.path(), "identify --plant paper");
    assert!(
        text.contains("Coulomb") && text.contains("true (error)"),
        "{text}"
    );
}

#[test]
fn tune_prints_json_and_writes_gains_report_and_figure() {
    let dir = tempfile::tempdir().unwrap();
    let r = trident_json(
        dir.path(),
        "tune --plant paper --trajectory paper-line --json --out tuned",
    );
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
    let r = trident_json(
        dir.path(),
        "tune --trajectory paper-line --procedure-only --json --out p",
    );
    assert_eq!(
        r["steps"].as_array().unwrap().len(),
        6,
        "steps 1, 2, 3, 4-5, 6, 7"
    );
}

#[test]
fn trajectory_line_samples_the_paper_line() {
    let dir = tempfile::tempdir().unwrap();
    trident_line_ok(
        dir.path(),
        "trajectory line --from 0.22,0.19 --to 0.35,0.29 --dt 0.001 --out line.csv",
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
    let o = trident_line(
        dir.path(),
        "trajectory line --from 0.29,0.25 --to 0.29,0.9 --out x.csv",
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
    trident_line_ok(
        dir.path(),
        "experiment paper --plant ideal --out ideal --no-figures",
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
    let o = trident_line(
        dir.path(),
        "simulate --start 5,5 --torques ok.csv --out o.csv",
    );
    assert_eq!(o.code, 2, "{o:?}");
    trident_line_ok(
        dir.path(),
        "simulate --start 0.29,0.25 --torques ok.csv --out o.csv",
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
    let o = trident_line(dir.path(), "experiment paper --robot robot.toml --out o");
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
    let stdout = trident_line_ok(
        dir.path(),
        "experiment paper --plant heavy.toml --out o --no-figures",
    );
    assert!(stdout.contains("plant `heavy`"), "{stdout}");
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

/// Issue 33: `serve --listen` on a port in use started the loop and the simulated drive (the
/// runs directory made, the loop's statistics printed on the way out) before it found the port
/// taken. The address is bound first: the message names it as in use, the exit is bad input
/// (2), and nothing of the robot came up.
#[test]
fn regression_a_port_in_use_was_found_after_the_loop_had_started() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let o = trident(
        dir.path(),
        &[
            "serve",
            "--listen",
            &addr,
            "--runs-dir",
            "runs",
            "--operator-token",
            "e2e-operator-token",
            "--viewer-token",
            "e2e-viewer-token",
            "--foxglove",
            "off",
        ],
    );
    assert_eq!(o.code, 2, "{o:?}");
    assert!(
        o.stderr.contains(&format!("trident: {addr} is in use: ")),
        "{}",
        o.stderr
    );
    assert!(o.stderr.contains("--listen"), "{}", o.stderr);
    for started in ["Trident on", "loop thread", "stopped after", "cycles"] {
        assert!(!o.stdout.contains(started), "{started:?} in {o:?}");
    }
    assert!(
        !dir.path().join("runs").exists(),
        "the station started (it makes the runs directory)"
    );
    drop(taken);
}

/// Issue 33: a configuration, robot or plant file that is not TOML was reported on one line,
/// toml's snippet flattened into it ("| 2 | x = | ^ …"). Its lines are kept: where, the line
/// at fault, a caret under the spot, what is wrong.
#[test]
fn regression_toml_errors_were_flattened_into_one_line() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("broken.toml"),
        "[http]\nrate_limit_per_s = \n",
    )
    .unwrap();
    std::fs::write(dir.path().join("plant.toml"), "name = \"p\"\n[inertia\n").unwrap();
    std::fs::write(dir.path().join("robot.toml"), "[limits]\ntorque_nm = = 3\n").unwrap();
    for (command_line, at_fault) in [
        ("serve --config broken.toml", "2 | rate_limit_per_s ="),
        (
            "experiment paper --plant plant.toml --out o --no-figures",
            "2 | [inertia",
        ),
        (
            "experiment paper --robot robot.toml --out o --no-figures",
            "2 | torque_nm = = 3",
        ),
    ] {
        let o = trident_line(dir.path(), command_line);
        assert_eq!(o.code, 2, "{command_line}: {o:?}");
        let lines: Vec<&str> = o.stderr.lines().collect();
        assert!(lines.len() >= 4, "{command_line}: {}", o.stderr);
        assert!(
            lines[0].starts_with("trident: ") && lines[0].contains("TOML parse error at line 2"),
            "{command_line}: {}",
            o.stderr
        );
        assert!(
            lines.iter().any(|l| l.starts_with(at_fault)),
            "{command_line}: {}",
            o.stderr
        );
        assert!(
            lines
                .iter()
                .any(|l| l.trim_start().starts_with('|') && l.trim_end().ends_with('^')),
            "{command_line}: no caret line in {}",
            o.stderr
        );
    }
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
    let help = trident_line_ok(dir.path(), "serve --help");
    for default in [
        "[default: 127.0.0.1:8080",
        "[default: runs",
        "[default: paper",
        "[default: 0.002",
        "[default: 125 (250 ms at 2 ms)",
        "at least 8 characters",
    ] {
        assert!(help.contains(default), "serve --help lacks {default:?}");
    }
}

#[test]
fn snapshot_draws_the_robot_and_a_recorded_run_to_png() {
    let dir = tempfile::tempdir().unwrap();
    let o = trident_line(
        dir.path(),
        "snapshot --out home.png --width 640 --height 480",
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
    trident_line_ok(dir.path(), "snapshot --out run.png --run run");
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
