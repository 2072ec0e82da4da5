//! The rerun sink of `trident serve`: every cycle saved to a file, runs exported as `.rrd`,
//! a viewer that is unreachable, and a live viewer that goes and comes back — all read back
//! with rerun's own Python SDK.

use std::time::{Duration, Instant};

use trident_tests::http::free_port;
use trident_tests::serve::{
    PAPER_CIRCLE, ServerProcess, metric, run_id, start_circle, wait_for_complete_run,
    wait_for_metric, wait_for_metric_within,
};

/// The entities every source logs once per cycle (the sink's `entities::PER_CYCLE`).
pub(crate) const PER_CYCLE: [&str; 7] = [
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

/// `entity`'s count `field` ("rows", "static_rows") in `recording`.
fn entity_count(recording: &serde_json::Value, entity: &str, field: &str) -> u64 {
    recording["entities"][entity][field].as_u64().unwrap()
}

/// The one recording in the `.rrd` file at `path` (`expected` says why there is only one).
fn only_recording(path: &std::path::Path, expected: &str) -> serde_json::Value {
    let mut summary = trident_tests::read_rrd(path);
    assert_eq!(
        summary["recordings"].as_array().map(Vec::len),
        Some(1),
        "{expected}: {summary}"
    );
    summary["recordings"][0].take()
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
    server.terminate();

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
            entity_count(recording, entity, "static_rows") >= 1,
            "{entity} static"
        );
    }
    assert!(entity_count(recording, "robot/path", "rows") >= 1);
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
        assert_eq!(entity_count(recording, entity, "rows"), samples, "{entity}");
    }
    assert!(entity_count(recording, "robot/path", "rows") >= 1);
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
    plain_server.terminate();
    let err_dir = tempfile::tempdir().unwrap();
    let err_path = err_dir.path().join("stderr.log");
    let target = format!("connect=rerun+http://127.0.0.1:{}/proxy", free_port());
    let (with, missed, mut server, _d2) = circle_run(
        &["--rerun", &target],
        std::fs::File::create(&err_path).unwrap().into(),
    );
    // Nothing reached a viewer, everything was dropped and counted, the loop never waited.
    assert_eq!(metric(&server, "trident_rerun_cycles_logged_total"), 0.0);
    assert!(metric(&server, "trident_rerun_cycles_dropped_total") > 500.0);
    assert_eq!(metric(&server, "trident_rerun_connected"), 0.0);
    server.terminate();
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

/// A headless rerun receiver on `port` that saves what it gets to `file`, in a process group of
/// its own: the `rerun` command is a Python wrapper around the viewer binary, and the binary
/// must go with it.
fn receiver(port: u16, file: &std::path::Path) -> std::process::Child {
    use std::os::unix::process::CommandExt as _;
    let child = std::process::Command::new(rerun_cli())
        .process_group(0)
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

/// Stop the receiver's whole process group: SIGINT (it saves its file), then after the wrapper
/// exits SIGKILL to whatever of the group is left. Regression: signalling the Python wrapper
/// alone sometimes left the viewer binary running, still connected, and the server never saw
/// the viewer go (`trident_rerun_connected never became 0`).
fn stop_receiver(mut child: std::process::Child) {
    let group = format!("-{}", child.id());
    let _ = std::process::Command::new("kill")
        .args(["-INT", "--", &group])
        .status();
    let started = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // Give the binary a moment to finish its file after the wrapper, then end the group.
    let started = Instant::now();
    while std::process::Command::new("kill")
        .args(["-0", "--", &group])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
    {
        if started.elapsed() > Duration::from_secs(10) {
            let _ = std::process::Command::new("kill")
                .args(["-KILL", "--", &group])
                .status();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_live_viewer_gets_every_cycle_and_one_that_comes_back_gets_the_scene_again() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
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
    // The SDK notices a viewer gone on its next write; on a loaded machine that took over 20 s
    // once (a full clean-clone run beside two builds), so allow a minute.
    wait_for_metric_within(
        &server,
        "trident_rerun_connected",
        0.0,
        Duration::from_secs(60),
    );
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
    server.terminate();
    stop_receiver(viewer);

    let recording = &only_recording(&first_file, "one recording");
    let (a, b) = (
        manifest["first_seq"].as_u64().unwrap(),
        manifest["last_seq"].as_u64().unwrap(),
    );
    for entity in PER_CYCLE {
        assert_every_cycle(recording, entity, a, b);
    }
    let recording = &only_recording(&second_file, "one recording after reconnecting");
    assert!(
        entity_count(recording, "robot/bases", "static_rows") >= 1,
        "the layout again: {}",
        recording["entities"]
    );
    assert!(entity_count(recording, "robot/path", "rows") >= 1);
    let rows = entity_count(recording, "robot/chains", "rows");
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
