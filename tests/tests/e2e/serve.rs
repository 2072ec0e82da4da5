//! `trident serve` as a process: its banner and tokens, host names, SIGKILL and SIGTERM in
//! the middle of a run, the API fuzzed by schemathesis, and a live identification against the
//! same one from the recorded runs.

use std::time::{Duration, Instant};

use trident_tests::json;
use trident_tests::serve::{
    OPERATOR_TOKEN, PAPER_CIRCLE, PAPER_LINE, ServerProcess, VIEWER_TOKEN, only_run, run_id,
    start_circle, wait_for_complete_run,
};

/// A loop thread that panics used to leave the process up, the fleet publishing the last mode
/// and nothing saying so: now the server says why on standard error and exits with a failure
/// status (for its service manager to restart it), having stopped the drive.
#[test]
fn regression_a_panicking_loop_left_the_server_running() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = ServerProcess::start_with_env(
        dir.path(),
        &[],
        std::process::Stdio::piped(),
        &[("TRIDENT_TEST_LOOP_PANIC_AFTER_S", "0.5")],
    );
    let started = Instant::now();
    let status = loop {
        if let Some(status) = server.child.try_wait().unwrap() {
            break status;
        }
        assert!(
            started.elapsed() < Duration::from_secs(15),
            "the server is still up after its loop died"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(server.child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "exited with {status}:\n{stderr}");
    assert!(
        stderr.contains("the control loop panicked: injected panic"),
        "{stderr}"
    );
    assert!(stderr.contains("torque off"), "{stderr}");
}

/// The served OpenAPI document is valid OpenAPI 3.1 by an independent validator (schemathesis
/// refused it once, for an operation id used twice).
#[test]
fn the_openapi_document_validates() {
    let validator = trident_tests::openapi_validator();
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    let (status, doc) = server.http("GET", "/api/openapi.json", None, None);
    assert_eq!(status, 200);
    let path = dir.path().join("openapi.json");
    std::fs::write(&path, doc).unwrap();
    let out = std::process::Command::new(&validator)
        .args(["--schema", "3.1", "--errors", "all"])
        .arg(&path)
        .output()
        .expect("running openapi-spec-validator");
    assert!(
        out.status.success(),
        "openapi-spec-validator refused the document:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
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
    let lease = start_circle(&server, PAPER_LINE);
    let run_id = run_id(&wait_for_complete_run(&server, Duration::from_secs(20)));
    let (status, doc) = server.http("GET", "/api/openapi.json", None, None);
    assert_eq!(status, 200);
    std::fs::write(dir.path().join("openapi.json"), doc).unwrap();
    std::fs::write(
        dir.path().join("schemathesis.toml"),
        format!("[parameters]\nid = \"{run_id}\"\nfile = \"app.js\"\n"),
    )
    .unwrap();
    // In the test's own directory: schemathesis keeps a cache where it runs.
    let out = std::process::Command::new(&schemathesis)
        .current_dir(dir.path())
        .arg("--config-file")
        .arg(dir.path().join("schemathesis.toml"))
        .arg("run")
        .arg(dir.path().join("openapi.json"))
        .args(["--url", &format!("http://{}", server.addr)])
        .args(["-H", &format!("Authorization: Bearer {}", OPERATOR_TOKEN)])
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
    assert!(report.contains("51 selected / 51 total"), "{report}");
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
    assert!(!server.banner.contains(OPERATOR_TOKEN));
    assert!(!server.banner.contains(VIEWER_TOKEN));
    let (status, body) = server.http("GET", "/api/state", None, None);
    assert_eq!(status, 200, "{body}");
    assert!(json(&body)["mode"].is_string());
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

/// A run cut by SIGKILL is readable up to its last flush, and the next start-up closes it
/// as `interrupted` with what survived (issue 14, defect 10).
#[test]
fn a_run_killed_with_sigkill_is_readable_up_to_its_last_flush() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = ServerProcess::start(dir.path());
    let seq_at_kill = server.kill_mid_run(Duration::from_millis(2500));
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
    let status = server.terminate_within(Duration::from_secs(10));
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
    for run in trident_tests::serve::run_folders(&server.runs_dir) {
        args.push("--run".into());
        args.push(run.display().to_string());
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

/// The dynamic identification live (issue 27): on the asymmetric plant the job designs the
/// excitation on the model in effect, runs it and fits it; its α per chain lie within 5 % of
/// the plant's truth (what `trident identify --dynamics --plant asymmetric --json` reports as
/// `true`). Applied, it is model version 2 and stays through a gains change; reverted, version 1
/// is back; a stop during a second identification ends that job as cancelled, and a cancelled
/// job cannot be applied.
#[test]
fn a_live_dynamics_identification_applies_survives_a_gains_change_and_reverts() {
    let dir = tempfile::tempdir().unwrap();
    let offline: serde_json::Value = serde_json::from_str(
        trident_tests::trident_ok(
            dir.path(),
            &["identify", "--dynamics", "--plant", "asymmetric", "--json"],
        )
        .trim(),
    )
    .unwrap();
    let truth = offline["true"].clone();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--plant", "asymmetric"],
        std::process::Stdio::inherit(),
    );
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, _) = server.http("POST", "/api/motion/enable", Some(&lease), None);
    assert_eq!(status, 200);
    std::thread::sleep(Duration::from_millis(200));
    let (status, body) = server.http("GET", "/api/model", None, None);
    assert_eq!(status, 200, "{body}");
    assert_eq!(json(&body)["version"], 1, "{body}");
    // A bad value is refused, naming the field, before anything moves.
    let (status, body) = server.http(
        "POST",
        "/api/identify",
        Some(&lease),
        Some(r#"{"kind":"dynamics","torque_share":1.5}"#),
    );
    assert_eq!(status, 422, "{body}");
    assert!(body.contains("torque_share"), "{body}");
    let start = |server: &ServerProcess| {
        let (status, body) = server.http(
            "POST",
            "/api/identify",
            Some(&lease),
            Some(r#"{"kind":"dynamics"}"#),
        );
        assert_eq!(status, 200, "{body}");
        json(&body)["job"].as_str().unwrap().to_string()
    };
    let job = start(&server);
    let started = Instant::now();
    let mut saw_progress = false;
    let report = loop {
        let (_, body) = server.http("GET", &format!("/api/jobs/{job}"), None, None);
        let view = json(&body);
        assert_eq!(view["kind"], "identify-dynamics", "{view}");
        match view["state"].as_str().unwrap() {
            "queued" | "running" => {
                let p = view["progress"].as_f64().unwrap();
                saw_progress |= p > 0.05 && p < 0.95;
            }
            "done" => break view["result"].clone(),
            other => panic!("{other}: {view}"),
        }
        assert!(started.elapsed() < Duration::from_secs(120), "{view}");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(saw_progress, "no progress while it moved");
    assert_eq!(
        report["identifiable"].as_array().unwrap().len(),
        13,
        "{report}"
    );
    assert_eq!(report["source"], "the robot (live)");
    for i in 0..3 {
        let (got, want) = (
            report["chains"][i]["alpha_kg_m2"].as_f64().unwrap(),
            truth["chains"][i]["alpha_kg_m2"].as_f64().unwrap(),
        );
        assert!(
            (got / want - 1.0).abs() < 0.05,
            "chain {}: α {got} vs the plant's {want}",
            i + 1
        );
    }
    let (got, want) = (
        report["mu_kg"].as_f64().unwrap(),
        truth["mu_kg"].as_f64().unwrap(),
    );
    assert!((got / want - 1.0).abs() < 0.05, "μ {got} vs {want}");
    // Applied: version 2, its parameters the identified ones.
    let apply = format!(r#"{{"job":"{job}"}}"#);
    let (status, body) = server.http("POST", "/api/model", Some(&lease), Some(&apply));
    assert_eq!(status, 200, "{body}");
    assert_eq!(json(&body)["version"], 2, "{body}");
    let model = |server: &ServerProcess| {
        let (status, body) = server.http("GET", "/api/model", None, None);
        assert_eq!(status, 200, "{body}");
        json(&body)
    };
    let applied = model(&server);
    assert_eq!(applied["version"], 2, "{applied}");
    assert!(
        applied["source"].as_str().unwrap().contains(&job),
        "{applied}"
    );
    for i in 0..3 {
        let (shown, fitted) = (
            applied["parameters"]["chains"][i]["alpha_kg_m2"]
                .as_f64()
                .unwrap(),
            report["chains"][i]["alpha_kg_m2"].as_f64().unwrap(),
        );
        assert!((shown - fitted).abs() < 1e-9, "{shown} vs {fitted}");
    }
    assert!(
        applied["description_toml"]
            .as_str()
            .unwrap()
            .contains("a1_kg_m2"),
        "{applied}"
    );
    // A gains change keeps the model.
    let (status, body) = server.http(
        "PUT",
        "/api/controller",
        Some(&lease),
        Some(r#"{"kind":"ct","gains":{"klp":20000,"kld":150}}"#),
    );
    assert_eq!(status, 200, "{body}");
    assert_eq!(model(&server)["version"], 2);
    // Reverted: version 1 again, every application in the history.
    let (status, body) = server.http("POST", "/api/model", Some(&lease), Some(r#"{"version":1}"#));
    assert_eq!(status, 200, "{body}");
    let reverted = model(&server);
    assert_eq!(reverted["version"], 1, "{reverted}");
    let history: Vec<u64> = reverted["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["version"].as_u64().unwrap())
        .collect();
    assert_eq!(history, [1, 2, 1], "{reverted}");
    let (_, events) = server.http("GET", "/api/events", None, None);
    assert!(
        events.contains("model-applied") && events.contains("model-reverted"),
        "{events}"
    );
    let (status, body) = server.http("POST", "/api/model", Some(&lease), Some(r#"{"version":9}"#));
    assert_eq!(status, 404, "{body}");
    // A stop while it moves ends the job as cancelled.
    let second = start(&server);
    let started = Instant::now();
    loop {
        let (_, body) = server.http("GET", &format!("/api/jobs/{second}"), None, None);
        let view = json(&body);
        if view["progress"].as_f64().unwrap() > 0.1 {
            break;
        }
        assert!(
            ["queued", "running"].contains(&view["state"].as_str().unwrap()),
            "{view}"
        );
        assert!(started.elapsed() < Duration::from_secs(30), "{view}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let (status, body) = server.http("POST", "/api/motion/stop", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    let started = Instant::now();
    loop {
        let (_, body) = server.http("GET", &format!("/api/jobs/{second}"), None, None);
        let view = json(&body);
        match view["state"].as_str().unwrap() {
            "running" => {}
            "cancelled" => {
                let reason = &view["error"]["message"];
                assert!(reason.as_str().unwrap().contains("stopping"), "{view}");
                break;
            }
            other => panic!("{other}: {view}"),
        }
        assert!(started.elapsed() < Duration::from_secs(10), "{view}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let apply = format!(r#"{{"job":"{second}"}}"#);
    let (status, body) = server.http("POST", "/api/model", Some(&lease), Some(&apply));
    assert_eq!(status, 409, "{body}");
    assert!(body.contains("job_not_done"), "{body}");
}
