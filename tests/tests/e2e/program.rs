//! Motion programs through the binary: `trident program check` and `time` on valid and bad
//! G-code and waypoint files (every error on its line and column, exit 0/1/2), the CSV of
//! sampled states, and the API: a program kept, listed, fetched, loaded by id, paused at its
//! M0 with the running line in `/api/state`, resumed to its end; bad input refused clearly
//! (1 MB program, a 100 kB line, NaN, a feed of 0, an arc that misses its end); the store
//! bounded.

use std::time::{Duration, Instant};

use trident_tests::serve::ServerProcess;
use trident_tests::{Table, json, trident};

/// A square at the robot's home with an M0 after its second side.
const SQUARE_WITH_PAUSE: &str = "; a square, paused once\nG21 G90 G17\nG0 X260 Y220\nG1 X320 F6000\nG1 Y280\nM0\nG1 X260\nG1 Y220\nM2\n";

fn write(dir: &std::path::Path, name: &str, text: &str) -> String {
    std::fs::write(dir.join(name), text).unwrap();
    name.to_string()
}

/// `trident program check FILE ARGS… --json`: exit code and JSON.
fn check(dir: &std::path::Path, file: &str, args: &[&str]) -> (i32, serde_json::Value) {
    let mut all = vec!["program", "check", file, "--json"];
    all.extend_from_slice(args);
    let o = trident(dir, &all);
    let value = serde_json::from_str(o.stdout.trim())
        .unwrap_or_else(|_| panic!("no JSON from {all:?}: {}\n{}", o.stdout, o.stderr));
    (o.code, value)
}

fn error_on(report: &serde_json::Value, line: u64) -> String {
    report["errors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["line"] == line)
        .unwrap_or_else(|| panic!("no error on line {line}: {report}"))["message"]
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn program_check_names_every_error_by_line_and_column_and_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let valid = write(d, "square.ngc", SQUARE_WITH_PAUSE);
    let (code, report) = check(d, &valid, &[]);
    assert_eq!(code, 0, "{report}");
    assert_eq!(report["valid"], true);
    // Every kind of bad input, each a clear error on its own line, none a panic.
    let long_line = format!("G1 X300 Y250 ({})\n", "x".repeat(100_000));
    let bad = format!(
        "G21 G90\nG0 X260 Y250\nG41 X270\nG1 Xnan Y250 F6000\nG1 X280 Y250 F0\nG2 X300 Y250 I5 J0 F6000\n{long_line}G1 X700 Y250 F6000\nM2\n"
    );
    let bad = write(d, "bad.ngc", &bad);
    let (code, report) = check(d, &bad, &[]);
    assert_eq!(code, 1, "{report}");
    assert_eq!(report["valid"], false);
    let g41 = &report["errors"].as_array().unwrap()[0];
    assert_eq!(
        (g41["line"].as_u64(), g41["column"].as_u64()),
        (Some(3), Some(1))
    );
    assert!(error_on(&report, 3).contains("G41"), "{report}");
    assert!(error_on(&report, 4).contains("nan"), "{report}");
    assert!(error_on(&report, 5).contains("feed"), "{report}");
    assert!(error_on(&report, 6).contains("circle"), "{report}");
    assert!(error_on(&report, 7).contains("characters long"), "{report}");
    // A 1 MB program: one error naming the line where it passes the bound.
    let huge = "G1 X300 Y250\n".repeat(1024 * 1024 / 13 + 1);
    let huge = write(d, "huge.ngc", &format!("G21 G90\nF6000\n{huge}"));
    let (code, report) = check(d, &huge, &[]);
    assert_eq!(code, 1);
    let e = &report["errors"][0];
    assert!(e["message"].as_str().unwrap().contains("bytes"), "{report}");
    assert!(e["line"].as_u64().unwrap() > 40_000, "{report}");
    // The path itself: a point out of reach is named on its line, with the point.
    let reach = write(
        d,
        "reach.ngc",
        "G21 G90\nG0 X290 Y250\nG1 X290 Y270 F6000\nG1 X700 Y250\nM2\n",
    );
    let (code, report) = check(d, &reach, &[]);
    assert_eq!(code, 1);
    let on_4: Vec<&str> = report["errors"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["line"] == 4)
        .map(|e| e["message"].as_str().unwrap())
        .collect();
    assert!(
        on_4.iter()
            .any(|m| m.contains("out of reach") && m.contains(" m ")),
        "{report}"
    );
    // Usage errors exit 2.
    let o = trident(d, &["program", "check", &valid, "--torque-margin", "1.5"]);
    assert_eq!(o.code, 2, "{}", o.stderr);
    let o = trident(d, &["program", "check", "missing.ngc"]);
    assert_eq!(o.code, 2, "{}", o.stderr);
}

#[test]
fn program_time_is_faster_time_optimally_and_its_csv_keeps_the_torque_bound() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The paper's circle with the feed at the path speed limit.
    let circle = write(
        d,
        "circle.ngc",
        "G21 G90\nG0 X290 Y310\nG3 X290 Y310 I0 J-60 F120000\nM2\n",
    );
    let slow = write(
        d,
        "slow.ngc",
        "G21 G90\nG0 X290 Y310\nG3 X290 Y310 I0 J-60 F30000\nM2\n",
    );
    let time = |file: &str, args: &[&str]| {
        let mut all = vec!["program", "time", file, "--json"];
        all.extend_from_slice(args);
        let o = trident(d, &all);
        assert_eq!(o.code, 0, "{all:?}: {}\n{}", o.stdout, o.stderr);
        json(&o.stdout)
    };
    let profile = time(&slow, &["--timing", "profile"]);
    let optimal = time(
        &circle,
        &["--timing", "time_optimal", "--csv", "circle.csv"],
    );
    let (p, o) = (
        profile["duration_s"].as_f64().unwrap(),
        optimal["duration_s"].as_f64().unwrap(),
    );
    assert!(
        o < 0.5 * p,
        "time-optimal {o} s against the profile's {p} s"
    );
    assert!((optimal["length_m"].as_f64().unwrap() - std::f64::consts::TAU * 0.06).abs() < 1e-9);
    let bound = optimal["torque_bound_nm"].as_f64().unwrap();
    assert_eq!(bound, 30.0 * 0.8);
    let csv = Table::read(&d.join("circle.csv"));
    let t = csv.column("t");
    assert!(t.windows(2).all(|w| w[1] - w[0] <= 0.002 + 1e-12));
    assert!((t.last().unwrap() - o).abs() < 1e-9);
    for name in ["tau1", "tau2", "tau3"] {
        let peak = csv.column(name).iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(peak <= bound * (1.0 + 1e-6), "{name} {peak}");
    }
    // The profile at the path speed limit needs more torque than the margin allows.
    let o = trident(d, &["program", "time", &circle, "--timing", "profile"]);
    assert_eq!(o.code, 1);
    assert!(
        o.stdout.contains(":3:1: error") && o.stdout.contains("N·m"),
        "{}",
        o.stdout
    );
    // Waypoints time too (by the file name).
    let points = write(
        d,
        "points.csv",
        "x_m,y_m,speed_m_s,dwell_s\n0.26,0.22,,\n0.32,0.22,0.3,0.2\n0.32,0.28,0.3,\n",
    );
    let w = time(&points, &[]);
    assert!(w["peak_speed_m_s"].as_f64().unwrap() <= 0.3 + 1e-9);
    assert!(w["duration_s"].as_f64().unwrap() > 0.2);
}

fn post_program(server: &ServerProcess, body: &serde_json::Value) -> (u16, serde_json::Value) {
    let (status, text) = server.http("POST", "/api/programs", None, Some(&body.to_string()));
    (
        status,
        serde_json::from_str(&text).unwrap_or(serde_json::Value::Null),
    )
}

fn wait_state(
    server: &ServerProcess,
    what: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let started = Instant::now();
    loop {
        let s = server.state();
        if done(&s) {
            return s;
        }
        assert!(started.elapsed() < Duration::from_secs(15), "{what}: {s}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_program_is_kept_loaded_by_id_paused_at_m0_and_resumed_over_the_api() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    let body = serde_json::json!({
        "name": "square", "format": "gcode", "text": SQUARE_WITH_PAUSE,
        "origin_m": [0.0, 0.0], "timing": "time_optimal",
    });
    let (status, program) = post_program(&server, &body);
    assert_eq!(status, 201, "{program}");
    assert_eq!(program["valid"], true, "{program}");
    let id = program["id"].as_str().unwrap().to_string();
    assert!(program["duration_s"].as_f64().unwrap() > 0.0);
    assert!(program["peak_torque_nm"].as_array().unwrap().len() == 3);
    let preview = program["preview"].as_array().unwrap();
    assert!(
        preview.len() > 50
            && preview
                .iter()
                .all(|p| p["torque_ratio"].as_f64().unwrap() < 0.81)
    );
    // An invalid one is kept too, with its errors for the editor.
    let bad = serde_json::json!({"name": "bad", "format": "gcode", "text": "G21\nG0 X290 Y250\nG1 X300 Y250 F0\nM2\n"});
    let (status, invalid) = post_program(&server, &bad);
    assert_eq!(status, 201);
    assert_eq!(invalid["valid"], false);
    assert_eq!(invalid["errors"][0]["line"], 3, "{invalid}");
    let (_, list) = server.http("GET", "/api/programs", None, None);
    let list = json(&list);
    assert_eq!(list["programs"].as_array().unwrap().len(), 2);
    assert_eq!(list["max_programs"], 32);
    let (status, got) = server.http("GET", &format!("/api/programs/{id}"), None, None);
    assert_eq!(status, 200);
    assert_eq!(json(&got)["text"], SQUARE_WITH_PAUSE);

    // Nothing moves while a program is invalid.
    let (status, lease) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200);
    let lease = json(&lease)["lease_id"].as_str().unwrap().to_string();
    let (status, _) = server.http("POST", "/api/motion/enable", Some(&lease), None);
    assert_eq!(status, 200);
    wait_state(&server, "enabled", |s| s["mode"] == "enabled");
    let load_bad = format!(r#"{{"program":"{}"}}"#, invalid["id"].as_str().unwrap());
    let (status, text) = server.http("POST", "/api/trajectory", Some(&lease), Some(&load_bad));
    assert_eq!(status, 422, "{text}");
    assert!(
        text.contains("invalid_program") && text.contains("line 3"),
        "{text}"
    );

    // Load by id (`kind` left out), start, pause at the M0 on line 6.
    let load = format!(r#"{{"program":"{id}"}}"#);
    let (status, text) = server.http("POST", "/api/trajectory", Some(&lease), Some(&load));
    assert_eq!(status, 200, "{text}");
    assert_eq!(json(&text)["kind"], "program");
    let (status, text) = server.http("POST", "/api/motion/start", Some(&lease), None);
    assert_eq!(status, 200, "{text}");
    let running = wait_state(&server, "on line 4", |s| s["program"]["line"] == 4);
    assert_eq!(running["program"]["id"], id.as_str());
    assert_eq!(running["program"]["running"], true);
    let paused = wait_state(&server, "paused", |s| s["program"]["paused"] == true);
    assert_eq!(paused["program"]["line"], 6, "{paused}");
    assert_eq!(paused["mode"], "running");
    let at = paused["reference_m"].clone();
    std::thread::sleep(Duration::from_millis(300));
    let still = server.state();
    assert_eq!(still["reference_m"], at, "it holds at the pause");
    assert_eq!(still["program"]["paused"], true);
    let (status, text) = server.http("POST", "/api/motion/resume", Some(&lease), None);
    assert_eq!(status, 200, "{text}");
    wait_state(&server, "done", |s| s["mode"] == "enabled");
    let (status, text) = server.http("POST", "/api/motion/resume", Some(&lease), None);
    assert_eq!(status, 409, "{text}");
    assert!(text.contains("not_paused"), "{text}");

    // Deleting forgets it.
    let (status, _) = server.http("DELETE", &format!("/api/programs/{id}"), None, None);
    assert_eq!(status, 204);
    let (status, _) = server.http("GET", &format!("/api/programs/{id}"), None, None);
    assert_eq!(status, 404);
}

#[test]
fn program_storage_is_bounded_in_count_and_size() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    // A 1 MB program: refused before it is kept, naming the line that passes the bound.
    let huge = format!(
        "G21 G90\nF6000\n{}",
        "G1 X300 Y250\n".repeat(1024 * 1024 / 13)
    );
    let body = serde_json::json!({"name": "huge", "format": "gcode", "text": huge});
    let (status, error) = post_program(&server, &body);
    assert_eq!(status, 413, "{error}");
    assert_eq!(error["error"]["code"], "program_too_large");
    assert!(
        error["error"]["message"].as_str().unwrap().contains("line"),
        "{error}"
    );
    let small = serde_json::json!({"name": "p", "format": "waypoints", "text": "x_m,y_m\n0.28,0.25\n0.30,0.25\n"});
    for k in 0..32 {
        let (status, p) = post_program(&server, &small);
        assert_eq!(status, 201, "program {k}: {p}");
    }
    let (status, error) = post_program(&server, &small);
    assert_eq!(status, 409, "{error}");
    assert_eq!(error["error"]["code"], "programs_full");
}
