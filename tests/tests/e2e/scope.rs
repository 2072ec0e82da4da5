//! The triggered scope and the flight recorder against the running server: a level trigger
//! on a step of the reference captures the crossing cycle at its pre-trigger row with every
//! cycle around it (checked against the run the recorder wrote), and a fault leaves a capture
//! of the seconds before it, read back with the PyPI `mcap` package, linked from its alarm,
//! and still there after a restart.

use std::time::{Duration, Instant};

use trident_tests::json;
use trident_tests::serve::{PAPER_CIRCLE, ServerProcess, start_circle, wait_for_complete_run};

/// Poll `GET /api/captures/{id}` until its state is `state`.
fn wait_for_capture(
    server: &ServerProcess,
    id: &str,
    state: &str,
    max: Duration,
) -> serde_json::Value {
    let started = Instant::now();
    loop {
        let (status, body) = server.http("GET", &format!("/api/captures/{id}"), None, None);
        assert_eq!(status, 200, "{body}");
        let capture = json(&body);
        if capture["state"] == state {
            return capture;
        }
        assert!(
            started.elapsed() < max,
            "capture {id} not {state} within {max:?}: {}",
            capture["state"]
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Rows of a CSV text: the header and each line's fields.
fn csv_rows(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

#[test]
fn a_level_trigger_holds_the_crossing_cycle_at_the_pre_trigger_row_with_every_cycle_around_it() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    // A second of history, so that the pre-trigger part is all there.
    std::thread::sleep(Duration::from_millis(1200));
    let (_, robot) = server.http("GET", "/api/robot", None, None);
    let home = json(&robot)["home_m"].clone();
    let (x0, y0) = (home[0].as_f64().unwrap(), home[1].as_f64().unwrap());
    let level = x0 + 0.01;
    let (status, body) = server.http(
        "POST",
        "/api/captures",
        None,
        Some(&format!(
            r#"{{"signals":["xd","x","ex"],"trigger":{{"signal":"xd","level":{level},"edge":"rising"}},"pre_trigger_percent":25,"duration_s":0.4}}"#
        )),
    );
    assert_eq!(status, 201, "{body}");
    let armed = json(&body);
    assert_eq!(armed["state"], "armed", "{armed}");
    let id = armed["id"].as_str().unwrap().to_string();
    // A bad request names its field.
    let (status, body) = server.http(
        "POST",
        "/api/captures",
        None,
        Some(r#"{"signals":["mode"],"trigger":{"on":"manual"},"duration_s":1}"#),
    );
    assert_eq!(status, 422, "{body}");
    assert!(body.contains("`mode`"), "{body}");
    // A step of the reference: a 2 cm line along x, through the level.
    let line = format!(
        r#"{{"kind":"line","from":[{x0},{y0}],"to":[{},{y0}],"vmax":0.2,"amax":5,"jmax":500}}"#,
        x0 + 0.02
    );
    start_circle(&server, &line);
    let done = wait_for_capture(&server, &id, "done", Duration::from_secs(20));
    let period = done["period_s"].as_f64().unwrap();
    let rows = (0.4 / period).round() as usize;
    let trigger_row = (0.25 * 0.4 / period).round() as usize;
    assert_eq!(done["rows"], rows, "{done}");
    assert_eq!(done["trigger_row"], trigger_row, "{done}");
    let (status, csv) = server.http("GET", &format!("/api/captures/{id}.csv"), None, None);
    assert_eq!(status, 200, "{csv}");
    let (header, table) = csv_rows(&csv);
    assert_eq!(header, ["seq", "t", "xd", "x", "ex"]);
    assert_eq!(table.len(), rows);
    let seq: Vec<u64> = table.iter().map(|r| r[0].parse().unwrap()).collect();
    let xd: Vec<f64> = table.iter().map(|r| r[2].parse().unwrap()).collect();
    for pair in seq.windows(2) {
        assert_eq!(pair[1], pair[0] + 1, "sequence numbers not contiguous");
    }
    assert!(
        xd[trigger_row - 1] < level && level <= xd[trigger_row],
        "the crossing is not at row {trigger_row}: {} then {}",
        xd[trigger_row - 1],
        xd[trigger_row]
    );
    assert_eq!(done["trigger_seq"], seq[trigger_row]);
    // The JSON holds the same columns.
    let data = &done["data"];
    assert_eq!(data["seq"].as_array().unwrap().len(), rows);
    assert_eq!(data["xd"][trigger_row].as_f64().unwrap(), xd[trigger_row]);
    // The recorder's run, every cycle written independently: the first crossing of the
    // level is the capture's trigger cycle, with the same values around it.
    let manifest = wait_for_complete_run(&server, Duration::from_secs(20));
    let run = std::fs::read_to_string(
        server
            .runs_dir
            .join(manifest["id"].as_str().unwrap())
            .join("samples.csv"),
    )
    .unwrap();
    let (run_header, run_rows) = csv_rows(&run);
    let col = |name: &str| run_header.iter().position(|h| h == name).unwrap();
    let (seq_col, xd_col) = (col("seq"), col("xd"));
    let first = run_rows
        .windows(2)
        .find(|w| {
            let a: f64 = w[0][xd_col].parse().unwrap();
            let b: f64 = w[1][xd_col].parse().unwrap();
            a < level && level <= b
        })
        .expect("the run crosses the level");
    assert_eq!(first[1][seq_col].parse::<u64>().unwrap(), seq[trigger_row]);
    // Every cycle of the window while the run was recorded is the run's own.
    let run_seq = |row: &Vec<String>| row[seq_col].parse::<u64>().unwrap();
    let (run_first, run_last) = (run_seq(&run_rows[0]), run_seq(run_rows.last().unwrap()));
    let mut compared = 0;
    for r in &table {
        let s: u64 = r[0].parse().unwrap();
        if (run_first..=run_last).contains(&s) {
            let run_row = &run_rows[(s - run_first) as usize];
            assert_eq!(run_seq(run_row), s, "the run's cycles are not contiguous");
            assert_eq!(run_row[xd_col], r[2], "cycle {s} differs from the run");
            compared += 1;
        }
    }
    assert!(
        compared > 20,
        "only {compared} cycles of the window are in the run"
    );
    // Re-armed, a manual trigger takes a window at once; deleted, it is gone.
    let (status, body) = server.http("POST", &format!("/api/captures/{id}/arm"), None, None);
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http("POST", &format!("/api/captures/{id}/trigger"), None, None);
    assert_eq!(status, 200, "{body}");
    let again = wait_for_capture(&server, &id, "done", Duration::from_secs(5));
    assert_eq!(again["windows"], 2, "{again}");
    assert_eq!(again["forced"], true, "{again}");
    let (status, _) = server.http("DELETE", &format!("/api/captures/{id}"), None, None);
    assert_eq!(status, 204);
    let (status, _) = server.http("GET", &format!("/api/captures/{id}"), None, None);
    assert_eq!(status, 404);
}

#[test]
fn the_flight_recorder_keeps_the_seconds_before_a_fault_and_they_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = ServerProcess::start(dir.path());
    let (status, body) = server.http("GET", "/api/captures", None, None);
    assert_eq!(status, 200, "{body}");
    let history_s = json(&body)["history_s"].as_f64().unwrap();
    assert_eq!(history_s, 10.0, "{body}");
    // More than the history before the fault: the capture holds all of it.
    std::thread::sleep(Duration::from_secs_f64(history_s + 0.5));
    // CT far too soft for the paper circle: a following-error fault.
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, body) = server.http("POST", "/api/motion/enable", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http(
        "PUT",
        "/api/controller",
        Some(&lease),
        Some(r#"{"kind":"ct","gains":{"klp":1,"kld":1}}"#),
    );
    assert_eq!(status, 200, "{body}");
    std::thread::sleep(Duration::from_millis(300));
    let (status, body) = server.http("POST", "/api/trajectory", Some(&lease), Some(PAPER_CIRCLE));
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http("POST", "/api/motion/start", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    // The alarm links to the flight recorder's capture once it is taken.
    let started = Instant::now();
    let (alarm, capture_id) = loop {
        let (_, body) = server.http("GET", "/api/alarms", None, None);
        let alarms = json(&body);
        if let Some(a) = alarms["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["kind"] == "following-error" && a["capture"].is_string())
        {
            break (a.clone(), a["capture"].as_str().unwrap().to_string());
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no linked alarm: {alarms}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let capture = wait_for_capture(&server, &capture_id, "done", Duration::from_secs(10));
    assert_eq!(capture["source"], "flight", "{capture}");
    assert_eq!(capture["trigger"]["on"], "fault", "{capture}");
    assert!(
        (capture["trigger_t_s"].as_f64().unwrap() - alarm["loop_time_s"].as_f64().unwrap()).abs()
            < 0.01,
        "{capture} / {alarm}"
    );
    // Stored, then read back with the PyPI mcap package and compared row by row with its CSV.
    let started = Instant::now();
    while !wait_for_capture(&server, &capture_id, "done", Duration::from_secs(1))["stored"]
        .as_bool()
        .unwrap()
    {
        assert!(started.elapsed() < Duration::from_secs(10), "never stored");
        std::thread::sleep(Duration::from_millis(100));
    }
    let folder = server.runs_dir.join("captures").join(&capture_id);
    let read = trident_tests::read_mcap(
        &folder.join("capture.mcap"),
        Some(&folder.join("samples.csv")),
    );
    let state = &read["state"];
    assert_eq!(state["gaps"], 0, "{read}");
    assert_eq!(read["csv"]["mismatches"], 0, "{read}");
    assert_eq!(state["count"], capture["rows"], "{read}");
    assert_eq!(state["first_fault_seq"], capture["trigger_seq"], "{read}");
    let before_s = state["first_fault_t"].as_f64().unwrap() - state["first_t"].as_f64().unwrap();
    // The history is counted in cycles: a host stall (skipped deadlines) only lengthens it.
    assert!(
        before_s >= history_s - 0.01,
        "{before_s} s before the fault, not {history_s}: {read}"
    );
    let trigger_row = capture["trigger_row"].as_u64().unwrap() as f64;
    assert_eq!(
        trigger_row,
        (history_s / capture["period_s"].as_f64().unwrap()).round()
    );
    assert!(
        read["events"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e.as_str().unwrap().contains("fault")),
        "{read}"
    );
    // After a restart it is still listed, and its files download.
    server.terminate();
    drop(server);
    let server = ServerProcess::start(dir.path());
    let (status, body) = server.http("GET", "/api/captures", None, None);
    assert_eq!(status, 200, "{body}");
    let listed = json(&body);
    assert!(
        listed["captures"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["id"] == capture_id.as_str() && c["state"] == "done"),
        "{listed}"
    );
    let (status, bytes) = server.http_bytes(
        "GET",
        &format!("/api/captures/{capture_id}.mcap"),
        None,
        None,
    );
    assert_eq!(status, 200);
    assert!(bytes.starts_with(b"\x89MCAP0\r\n"), "not an MCAP file");
    let (status, csv) = server.http(
        "GET",
        &format!("/api/captures/{capture_id}.csv"),
        None,
        None,
    );
    assert_eq!(status, 200);
    assert_eq!(
        csv.lines().count() as u64,
        capture["rows"].as_u64().unwrap() + 1
    );
}
