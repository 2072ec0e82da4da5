//! Foxglove and MCAP (issue 17), checked with independent implementations: the protocol's own
//! TypeScript client (`@foxglove/ws-protocol`) against the live server, and the PyPI `mcap`
//! libraries against the recorded files.

use std::time::Duration;

use trident_tests::serve::{
    OPERATOR_TOKEN, PAPER_CIRCLE, ServerProcess, first_run, metric, run_id, start_circle,
    wait_for_complete_run,
};
use trident_tests::{foxglove_watch, foxglove_watch_result, read_mcap};

fn topics(client: &serde_json::Value) -> Vec<(String, String, String, String)> {
    let mut t: Vec<_> = client["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let s = |k: &str| c[k].as_str().unwrap_or_default().to_string();
            (
                s("topic"),
                s("encoding"),
                s("schemaName"),
                s("schemaEncoding"),
            )
        })
        .collect();
    t.sort();
    t
}

fn events(client: &serde_json::Value) -> Vec<String> {
    client["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["message"].as_str().unwrap_or_default().to_string())
        .collect()
}

/// Two Foxglove clients on a live server over the paper circle: the protocol and channels
/// advertised, every cycle of `/trident/state` to the client that reads (no sequence number
/// missing), the scene, the events of start and done, the robot on subscribing; the second
/// client stops reading and neither slows the first nor the loop. Then the run's MCAP file
/// read with the PyPI `mcap` libraries equals its CSV row for row.
#[test]
fn foxglove_clients_get_every_cycle_and_the_run_reads_back_from_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    let watch = foxglove_watch(server.foxglove_addr(), 120.0, 2, true);
    // Let the clients connect and subscribe before the motion starts (the stalled one stops
    // reading 0.3 s after subscribing).
    std::thread::sleep(Duration::from_millis(1500));
    start_circle(&server, PAPER_CIRCLE);
    let manifest = wait_for_complete_run(&server, Duration::from_secs(60));
    // A few cycles after the run, so the reader's window holds the whole run.
    std::thread::sleep(Duration::from_millis(300));
    let clients = foxglove_watch_result(watch);
    let (reader, stalled) = (&clients[0], &clients[1]);
    eprintln!(
        "foxglove: reader {} states (latency {}), stalled {} states",
        reader["state"]["count"], reader["latency_ms"], stalled["state"]["count"]
    );

    assert_eq!(reader["protocol"], "foxglove.sdk.v1", "{reader}");
    assert!(reader["errors"].as_array().unwrap().is_empty(), "{reader}");
    // Read-only: no capability advertised (no publishing, parameters or services).
    assert_eq!(
        reader["server"]["capabilities"],
        serde_json::json!([]),
        "{reader}"
    );
    let expected = vec![
        (
            "/trident/events".into(),
            "protobuf".into(),
            "foxglove.Log".into(),
            "protobuf".into(),
        ),
        (
            "/trident/robot".into(),
            "json".into(),
            "trident.Robot".into(),
            "jsonschema".into(),
        ),
        (
            "/trident/scene".into(),
            "protobuf".into(),
            "foxglove.SceneUpdate".into(),
            "protobuf".into(),
        ),
        (
            "/trident/state".into(),
            "json".into(),
            "trident.State".into(),
            "jsonschema".into(),
        ),
    ];
    assert_eq!(topics(reader), expected);

    // Every cycle from the first the reader got to the last, none missing, the run among them.
    let state = &reader["state"];
    assert_eq!(state["gaps"], 0, "{state}");
    let (first, last) = (
        state["first"].as_u64().unwrap(),
        state["last"].as_u64().unwrap(),
    );
    assert_eq!(state["count"].as_u64().unwrap(), last - first + 1);
    let (run_first, run_last) = (
        manifest["first_seq"].as_u64().unwrap(),
        manifest["last_seq"].as_u64().unwrap(),
    );
    assert!(
        first < run_first && run_last < last,
        "{state} vs {manifest}"
    );
    assert!(
        state["modes"]["running"].as_u64().unwrap() >= manifest["samples"].as_u64().unwrap() - 10
    );

    // The scene, the robot, the events.
    let scene = &reader["scene"];
    assert_eq!(scene["chains"]["lines"], 3, "{scene}");
    assert_eq!(scene["chains"]["frame"], "trident", "{scene}");
    for id in ["reference", "layout", "path"] {
        assert!(scene[id].is_object(), "no {id} entity: {scene}");
    }
    assert!(
        reader["robot"]["description"]["chain"].is_array(),
        "{}",
        reader["robot"]
    );
    assert!(reader["robot"]["period_s"].as_f64().unwrap() > 0.0);
    let texts = events(reader);
    assert!(texts.iter().any(|t| t.contains("→ running")), "{texts:?}");
    assert!(texts.iter().any(|t| t.contains("loaded")), "{texts:?}");
    assert!(texts.iter().any(|t| t.ends_with("done")), "{texts:?}");

    // The stalled client got its subscriptions, then fell behind; the reader and the loop did
    // not notice (the run above is whole and complete).
    assert_eq!(topics(stalled), expected);
    assert!(
        stalled["state"]["count"].as_u64().unwrap() < state["count"].as_u64().unwrap(),
        "{}",
        stalled["state"]
    );
    assert_eq!(manifest["dropped_samples"], 0, "{manifest}");
    assert!(
        metric(&server, "trident_foxglove_cycles_sent_total") >= state["count"].as_f64().unwrap()
    );
    assert_eq!(
        metric(&server, "trident_foxglove_cycles_dropped_total"),
        0.0
    );
    assert_eq!(metric(&server, "trident_foxglove_connections_total"), 2.0);

    // The MCAP file, from the API, read back with the mcap libraries.
    let id = run_id(&manifest);
    let (status, bytes) =
        server.http_bytes("GET", &format!("/api/runs/{id}/recording.mcap"), None, None);
    assert_eq!(status, 200);
    let file = dir.path().join("run.mcap");
    std::fs::write(&file, &bytes).unwrap();
    let run_dir = server.runs_dir.join(&id);
    assert_eq!(bytes, std::fs::read(run_dir.join("run.mcap")).unwrap());
    let read = read_mcap(&file, Some(&run_dir.join("samples.csv")));
    assert_eq!(read["summary"], true, "{read}");
    assert!(read["cut_short"].is_null(), "{read}");
    let samples = manifest["samples"].as_u64().unwrap();
    for topic in ["/trident/state", "/trident/scene"] {
        let counts = &read["summary_channel_counts"][topic];
        assert!(counts.as_u64().unwrap() >= samples, "{topic}: {read}");
    }
    assert_eq!(read["channels"]["/trident/state"]["count"], samples);
    assert_eq!(
        read["channels"]["/trident/state"]["schema"],
        "trident.State"
    );
    assert_eq!(
        read["channels"]["/trident/scene"]["schema"],
        "foxglove.SceneUpdate"
    );
    assert_eq!(read["state"]["gaps"], 0);
    assert_eq!(read["state"]["first"], manifest["first_seq"]);
    assert_eq!(read["state"]["last"], manifest["last_seq"]);
    let csv = &read["csv"];
    assert_eq!(csv["rows"], samples, "{csv}");
    assert_eq!(csv["compared"], samples, "{csv}");
    assert_eq!(csv["mismatches"], 0, "{csv}");
    // Events decoded alike by the schema in the file and by the official package.
    assert_eq!(read["events"], read["events_official"]);
    let texts: Vec<&str> = read["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    assert!(texts.iter().any(|t| t.ends_with("done")), "{texts:?}");
    let entities = read["scene_entities"].to_string();
    for id in ["chains", "reference", "layout", "path"] {
        assert!(entities.contains(id), "{entities}");
    }
    // The manifest as metadata (at the start and closed), the robot and configuration attached
    // (without tokens).
    assert_eq!(
        read["metadata"]["run"]["id"],
        id.as_str(),
        "{}",
        read["metadata"]
    );
    assert_eq!(read["metadata"]["manifest"]["status"], "complete");
    assert_eq!(read["metadata"]["manifest"]["samples"], samples.to_string());
    let attachments = read["attachments"].as_array().unwrap();
    let names: Vec<&str> = attachments
        .iter()
        .filter_map(|a| a["name"].as_str())
        .collect();
    // Then the replay record's: the loop's and the simulated drive's state at the first cycle,
    // and the plant (see `trident replay`).
    assert_eq!(
        names,
        [
            "robot.toml",
            "configuration.json",
            "loop_state.cbor",
            "sim_state.cbor",
            "plant.toml"
        ]
    );
    assert_eq!(read["metadata"]["replay"]["format_version"], "1", "{read}");
    assert!(
        attachments[0]["text"]
            .as_str()
            .unwrap()
            .contains("[[chain]]")
    );
    assert!(
        !attachments[1]["text"]
            .as_str()
            .unwrap()
            .contains(OPERATOR_TOKEN)
    );

    // `identify --run` reads the MCAP file like the CSV.
    let from_csv = trident_tests::trident(
        dir.path(),
        &[
            "identify",
            "--json",
            "--run",
            run_dir.join("samples.csv").to_str().unwrap(),
        ],
    );
    let from_mcap = trident_tests::trident(
        dir.path(),
        &["identify", "--json", "--run", file.to_str().unwrap()],
    );
    assert_eq!(from_csv.stdout, from_mcap.stdout, "{}", from_mcap.stderr);
}

/// SIGKILL mid-run: the MCAP file ends at a record boundary (each chunk reached the file
/// whole, length first) and reads without its summary, whole chunks only, with every cycle up
/// to at most a flush interval (100 ms, 50 cycles at 2 ms) before the kill. The next start-up
/// recovers it as `mcap recover` does: the library's default, log-time-ordered iteration then
/// yields every message, with the summary and the closing manifest (issue 32: a placeholder
/// chunk length made the readers yield nothing).
#[test]
fn a_run_killed_with_sigkill_leaves_a_readable_mcap_file_recovered_at_start_up() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = ServerProcess::start(dir.path());
    let seq_at_kill = server.kill_mid_run(Duration::from_millis(1800));
    let run = first_run(&server.runs_dir);
    let read = read_mcap(&run.join("run.mcap"), Some(&run.join("samples.csv")));
    assert_eq!(
        read["summary"], false,
        "killed before it could close: {read}"
    );
    // Read record by record, the file ends where a record ends: at the end of the data, not
    // at a record whose length says more than the file holds.
    assert_eq!(read["cut_short"], "EndOfFile: ", "{read}");
    assert_eq!(read["state"]["gaps"], 0, "{read}");
    let last = read["state"]["last"].as_u64().unwrap();
    let lost = seq_at_kill.saturating_sub(last);
    eprintln!("SIGKILL at cycle {seq_at_kill}: the MCAP file ends at {last}, {lost} cycles lost");
    // Asserted far above what a stalled VM adds (`scripts/kill-trials` prints the spread).
    assert!(lost <= 250, "{lost} cycles lost (chunks closed every 50)");
    assert_eq!(read["csv"]["mismatches"], 0, "{}", read["csv"]);
    assert_eq!(read["metadata"]["run"]["status"], "recording");
    assert!(read["metadata"].get("manifest").is_none());
    let messages: u64 = read["channels"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c["count"].as_u64().unwrap())
        .sum();

    // Started again on the same runs directory: the torn file is recovered.
    drop(server);
    let server = ServerProcess::start(dir.path());
    let recovered = read_mcap(&run.join("run.mcap"), Some(&run.join("samples.csv")));
    assert_eq!(recovered["summary"], true, "{recovered}");
    assert_eq!(recovered["summary_message_count"], messages);
    assert_eq!(recovered["default_order"]["count"], messages, "{recovered}");
    assert_eq!(recovered["default_order"]["error"], serde_json::Value::Null);
    assert_eq!(recovered["state"]["last"], last);
    assert_eq!(recovered["csv"]["mismatches"], 0);
    assert_eq!(recovered["metadata"]["manifest"]["status"], "interrupted");
    assert_eq!(recovered["attachments"].as_array().unwrap().len(), 5);
    assert_eq!(
        recovered["metadata"]["replay"]["first_cycle"],
        read["metadata"]["replay"]["first_cycle"]
    );
    let id = run.file_name().unwrap().to_string_lossy().to_string();
    let (status, body) = server.http("GET", &format!("/api/runs/{id}"), None, None);
    assert_eq!(status, 200, "{body}");
    let manifest = trident_tests::json(&body);
    let said = manifest["mcap_recovered"].as_str().unwrap_or_default();
    assert!(
        said.contains(&format!("its {messages} whole messages")),
        "{manifest}"
    );
}

/// `trident experiment paper --mcap FILE`: one file, each run's channels under
/// `/<trajectory>/<controller>`, read back with the mcap libraries: every cycle of each run (the
/// run's CSV row count, its last time and its largest |ex|), with the layout, path and summary.
#[test]
fn experiment_mcap_holds_every_run_under_its_own_prefix() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = trident_tests::trident_line_ok(
        dir.path(),
        "experiment paper --out out --no-figures --mcap paper.mcap",
    );
    assert!(stdout.contains("paper.mcap"), "{stdout}");
    let read = read_mcap(&dir.path().join("paper.mcap"), None);
    assert_eq!(read["summary"], true, "{read}");
    let by_topic = read["states_by_topic"].as_object().unwrap();
    assert_eq!(by_topic.len(), 6, "one state channel per run: {by_topic:?}");
    for (topic, states) in by_topic {
        let run = topic
            .strip_prefix('/')
            .and_then(|t| t.strip_suffix("/trident/state"))
            .unwrap_or_else(|| panic!("{topic}"));
        let (trajectory, controller) = run.split_once('/').unwrap();
        let table = trident_tests::Table::read(
            &dir.path()
                .join(format!("out/{trajectory}-{controller}.csv")),
        );
        assert_eq!(
            states["count"].as_u64(),
            Some(table.rows.len() as u64),
            "{topic}"
        );
        assert_eq!(states["gaps"], 0, "{topic}");
        let t = table.column("t");
        assert!(
            (states["last_t"].as_f64().unwrap() - t[t.len() - 1]).abs() < 1e-9,
            "{topic}"
        );
        let max_ex = table
            .column("ex")
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        assert!(
            (states["max_abs_ex"].as_f64().unwrap() - max_ex).abs() <= 1e-9 * max_ex.max(1e-9),
            "{topic}: {} vs {max_ex}",
            states["max_abs_ex"]
        );
        for channel in ["scene", "events", "robot"] {
            let key = format!("/{run}/trident/{channel}");
            assert!(
                read["channels"][&key]["count"].as_u64().unwrap() >= 1,
                "{key}"
            );
        }
    }
    let texts = read["events"].to_string();
    assert!(texts.contains("/circle/nct-p1: RMS error"), "{texts}");
    assert_eq!(read["attachments"][0]["name"], "robot.toml");
}
