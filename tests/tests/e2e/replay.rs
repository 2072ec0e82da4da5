//! Replay and what-if against the server's own recordings: a run with a mid-run gain change, a
//! trajectory change, a jog (refused while running: an input all the same), an e-stop and a
//! reset replays through `trident replay` with 0 mismatches over exactly the manifest's cycles;
//! one bit flipped in one recorded input (rewritten with the PyPI `mcap` library) is reported
//! at exactly that cycle; a run without a replay record is refused naming the format; a
//! SIGKILLed run replays to its last whole cycle; a what-if with nothing changed reproduces the
//! run and one with other gains does not; the API's job does the same.

use std::path::Path;
use std::time::{Duration, Instant};

use trident_tests::serve::{
    LONG_CIRCLE, PAPER_CIRCLE, ServerProcess, first_run, start_circle, wait_for_complete_run,
};
use trident_tests::{json, rewrite_mcap, trident};

/// NCT with the paper's second parameter set, as `PUT /api/controller` takes it.
const NCT_P2: &str =
    r#"{"kind":"nct","gains":{"kp":1755,"kd":268,"d1":0.0003,"d2":0.003,"a1":0.7,"a2":1.1}}"#;
/// CT gains.
const CT_GAINS: &str = r#"{"kind":"ct","gains":{"klp":20000,"kld":150}}"#;

/// The word of a [`LoopInput`] that holds `feedback.angles_rad[1]` (cycle, time ×3, timing ×3,
/// two tickets, eight commands of four words, the count, the read, the timestamp, angle 0).
const ANGLE_1_WORD: &str = "45";

/// Wait until run folder `run` has a closed manifest (`complete`); the manifest.
fn wait_closed(run: &Path, max: Duration) -> serde_json::Value {
    let started = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(run.join("manifest.json")) {
            let m = json(&text);
            if m["status"] == "complete" {
                return m;
            }
        }
        assert!(started.elapsed() < max, "run {} not closed", run.display());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `trident replay ARGS… --json`: exit code and the JSON it printed.
fn replay(dir: &Path, args: &[&str]) -> (i32, serde_json::Value, String) {
    let mut all = vec!["replay"];
    all.extend_from_slice(args);
    all.push("--json");
    let o = trident(dir, &all);
    let value = serde_json::from_str(o.stdout.trim()).unwrap_or(serde_json::Value::Null);
    (o.code, value, o.stderr)
}

/// Record a run with every kind of command in it; the server, its run folder, the manifest.
fn record_busy_run(dir: &Path) -> (ServerProcess, std::path::PathBuf, serde_json::Value) {
    let server = ServerProcess::start(dir);
    let lease = start_circle(&server, LONG_CIRCLE);
    std::thread::sleep(Duration::from_millis(700));
    let (status, body) = server.http("PUT", "/api/controller", Some(&lease), Some(NCT_P2));
    assert_eq!(status, 200, "{body}");
    std::thread::sleep(Duration::from_millis(500));
    let (status, body) = server.http("POST", "/api/trajectory", Some(&lease), Some(PAPER_CIRCLE));
    assert!(status == 200 || status == 409, "{status} {body}");
    std::thread::sleep(Duration::from_millis(500));
    // Refused while running; an input of the cycle that took it all the same.
    let (status, body) = server.http(
        "POST",
        "/api/jog",
        Some(&lease),
        Some(r#"{"velocity":[0.01,0]}"#),
    );
    assert_ne!(status, 200, "{body}");
    std::thread::sleep(Duration::from_millis(300));
    let (status, body) = server.http("POST", "/api/motion/estop", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    let run = first_run(&server.runs_dir);
    let manifest = wait_closed(&run, Duration::from_secs(10));
    assert_eq!(manifest["end_kind"], "estop", "{manifest}");
    let (status, body) = server.http("POST", "/api/motion/reset", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    (server, run, manifest)
}

#[test]
fn a_run_with_gain_and_trajectory_changes_and_an_estop_replays_bit_for_bit_and_a_flipped_bit_shows_at_its_cycle()
 {
    let dir = tempfile::tempdir().unwrap();
    let (server, run, manifest) = record_busy_run(dir.path());
    let id = manifest["id"].as_str().unwrap().to_string();
    let runs = server.runs_dir.to_str().unwrap().to_string();
    let samples = manifest["samples"].as_u64().unwrap();
    assert!(
        manifest["gains"].as_object().unwrap().len() >= 2,
        "{manifest}"
    );

    // By id in the runs directory, and by folder.
    let (code, report, stderr) = replay(dir.path(), &[&id, "--runs-dir", &runs]);
    assert_eq!(code, 0, "{report} {stderr}");
    assert_eq!(report["mismatches"], 0, "{report}");
    assert_eq!(report["first_mismatch"], serde_json::Value::Null);
    assert_eq!(
        report["cycles"], samples,
        "every cycle of the manifest: {report}"
    );
    assert_eq!(report["build_matches"], true);
    assert_eq!(report["truncated"], false);
    let (code, by_folder, _) = replay(dir.path(), &[run.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert_eq!(by_folder["cycles"], samples);
    // The text form says it in words.
    let o = trident(dir.path(), &["replay", run.to_str().unwrap()]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(
        o.stdout
            .contains(&format!("0 mismatches over {samples} cycles")),
        "{}",
        o.stdout
    );

    // --until and --csv: the replayed cycles up to one.
    let first = report["first_cycle"].as_u64().unwrap();
    let until = (first + 99).to_string();
    let csv = dir.path().join("replayed.csv");
    let (code, part, _) = replay(
        dir.path(),
        &[
            &id,
            "--runs-dir",
            &runs,
            "--until",
            &until,
            "--csv",
            csv.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 0);
    assert_eq!(part["cycles"], 100);
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("seq,t,mode,"));
    assert_eq!(text.lines().count(), 101);
    let recorded = std::fs::read_to_string(run.join("samples.csv")).unwrap();
    for (a, b) in text.lines().zip(recorded.lines()).skip(1) {
        assert_eq!(a, b, "a replayed row is the recorded row");
    }

    // One bit of one recorded input flipped (the file rewritten by the PyPI mcap library).
    let cycle = first + samples / 2;
    let copy = dir.path().join("flipped").join(&id);
    std::fs::create_dir_all(&copy).unwrap();
    std::fs::copy(run.join("manifest.json"), copy.join("manifest.json")).unwrap();
    let flipped = rewrite_mcap(
        &run.join("run.mcap"),
        &copy.join("run.mcap"),
        &["flip", &cycle.to_string(), ANGLE_1_WORD, "0"],
    );
    assert_eq!(flipped["flipped"], true, "{flipped}");
    let (code, report, _) = replay(dir.path(), &[copy.to_str().unwrap()]);
    assert_eq!(code, 1, "a mismatch exits 1: {report}");
    assert_eq!(report["first_mismatch"]["cycle"], cycle, "{report}");
    assert!(report["mismatches"].as_u64().unwrap() >= 1);

    // A recording of another build replays, with a warning.
    let other = dir.path().join("other").join(&id);
    std::fs::create_dir_all(&other).unwrap();
    rewrite_mcap(
        &run.join("run.mcap"),
        &other.join("run.mcap"),
        &["build", "0123abc"],
    );
    let (code, report, stderr) = replay(dir.path(), &[other.to_str().unwrap()]);
    assert_eq!(code, 0, "{report} {stderr}");
    assert_eq!(report["build_matches"], false, "{report}");
    assert_eq!(report["mismatches"], 0, "{report}");
    assert!(
        stderr.contains("0123abc"),
        "the warning names the build: {stderr}"
    );

    // A run without a replay record (as recorded before it existed) is refused by name.
    let old = dir.path().join("old").join(&id);
    std::fs::create_dir_all(&old).unwrap();
    rewrite_mcap(&run.join("run.mcap"), &old.join("run.mcap"), &["strip"]);
    let o = trident(dir.path(), &["replay", old.to_str().unwrap()]);
    assert_eq!(o.code, 2, "{o:?}");
    assert!(
        o.stderr.contains("no loop inputs") && o.stderr.contains("format 1"),
        "{}",
        o.stderr
    );
    drop(server);
}

#[test]
fn a_sigkilled_run_replays_to_its_last_whole_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = ServerProcess::start(dir.path());
    let seq_at_kill = server.kill_mid_run(Duration::from_millis(2000));
    let run = first_run(&server.runs_dir);
    // The torn file, as the kill left it.
    let (code, report, stderr) = replay(dir.path(), &[run.to_str().unwrap()]);
    assert_eq!(code, 0, "{report} {stderr}");
    assert_eq!(report["truncated"], true, "{report}");
    assert_eq!(report["mismatches"], 0, "{report}");
    let cycles = report["cycles"].as_u64().unwrap();
    let first = report["first_cycle"].as_u64().unwrap();
    eprintln!("killed at cycle {seq_at_kill}: replayed {cycles} cycles from {first}");
    // About a second and a half of the run had reached the disk (the state read before the
    // kill is only a marker: the loop ran on until the signal landed).
    assert!(cycles > 100, "{report}");
    // Recovered at the next start: still truncated, still every cycle it has.
    drop(server);
    let server = ServerProcess::start(dir.path());
    let (code, again, _) = replay(dir.path(), &[run.to_str().unwrap()]);
    assert_eq!(code, 0, "{again}");
    assert_eq!(again["truncated"], true, "{again}");
    assert!(again["cycles"].as_u64().unwrap() >= cycles, "{again}");
    drop(server);
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

#[test]
fn a_what_if_with_nothing_changed_reproduces_the_run_and_other_gains_change_it() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    let lease = start_circle(&server, PAPER_CIRCLE);
    let manifest = wait_for_complete_run(&server, Duration::from_secs(20));
    let id = manifest["id"].as_str().unwrap().to_string();
    let runs = server.runs_dir.to_str().unwrap().to_string();

    let (code, same, stderr) = replay(dir.path(), &[&id, "--runs-dir", &runs, "--what-if"]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(same["derived_from"], id.as_str());
    for key in ["rms_error_m", "max_error_m", "peak_torque_nm"] {
        let (r, w) = (&same["recorded"][key], &same["what_if"][key]);
        for k in 0..r.as_array().unwrap().len() {
            let (a, b) = (r[k].as_f64().unwrap(), w[k].as_f64().unwrap());
            assert!(relative(a, b) <= 1e-12, "{key}[{k}]: {a} against {b}");
        }
    }
    let derived = same["run"].as_str().unwrap().to_string();
    let m = json(
        &std::fs::read_to_string(server.runs_dir.join(&derived).join("manifest.json")).unwrap(),
    );
    assert_eq!(m["derived_from"], id.as_str(), "{m}");
    // A what-if's run is a re-simulation: it has no replay record of its own, and says whose
    // run to replay.
    let o = trident(dir.path(), &["replay", &derived, "--runs-dir", &runs]);
    assert_eq!(o.code, 2, "{o:?}");
    assert!(
        o.stderr.contains(&format!("what-if of run {id}")),
        "{}",
        o.stderr
    );
    // Gains of one law with another law named are refused, not silently taken.
    let nct = dir.path().join("nct.json");
    std::fs::write(&nct, NCT_P2).unwrap();
    let o = trident(
        dir.path(),
        &[
            "replay",
            &id,
            "--runs-dir",
            &runs,
            "--what-if",
            "--controller",
            "ct",
            "--gains",
            nct.to_str().unwrap(),
        ],
    );
    assert_eq!(o.code, 2, "{o:?}");
    assert!(o.stderr.contains("disagree"), "{}", o.stderr);

    let gains = dir.path().join("ct.json");
    std::fs::write(&gains, CT_GAINS).unwrap();
    let (code, other, stderr) = replay(
        dir.path(),
        &[
            &id,
            "--runs-dir",
            &runs,
            "--what-if",
            "--gains",
            gains.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 0, "{stderr}");
    let (a, b) = (
        other["recorded"]["rms_error_m"][0].as_f64().unwrap(),
        other["what_if"]["rms_error_m"][0].as_f64().unwrap(),
    );
    assert!(
        relative(a, b) > 1e-3,
        "CT instead of NCT changes the run: {a} against {b}"
    );
    assert_ne!(other["run"], same["run"]);
    // Another plant, by preset.
    let (code, ideal, stderr) = replay(
        dir.path(),
        &[&id, "--runs-dir", &runs, "--what-if", "--plant", "ideal"],
    );
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(ideal["plant"], "ideal");

    // The API: a replay job and a what-if job.
    let start = |body: &str| {
        let (status, job) =
            server.http("POST", &format!("/api/runs/{id}/replay"), None, Some(body));
        assert_eq!(status, 202, "{job}");
        let job = json(&job)["id"].as_str().unwrap().to_string();
        let started = Instant::now();
        loop {
            let (_, view) = server.http("GET", &format!("/api/jobs/{job}"), None, None);
            let view = json(&view);
            if view["state"] == "done" || view["state"] == "failed" {
                return view;
            }
            assert!(started.elapsed() < Duration::from_secs(60), "{view}");
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let view = start("{}");
    assert_eq!(view["state"], "done", "{view}");
    assert_eq!(view["result"]["kind"], "replay");
    assert_eq!(view["result"]["mismatches"], 0, "{view}");
    assert_eq!(view["result"]["cycles"], manifest["samples"]);
    let view = start(&format!(r#"{{"what_if":{{"gains":{CT_GAINS}}}}}"#));
    assert_eq!(view["state"], "done", "{view}");
    assert_eq!(view["result"]["kind"], "what-if");
    let new_run = view["result"]["run"].as_str().unwrap();
    let (status, body) = server.http("GET", &format!("/api/runs/{new_run}"), None, None);
    assert_eq!(status, 200, "{body}");
    assert_eq!(json(&body)["derived_from"], id.as_str());
    let (status, body) = server.http(
        "POST",
        &format!("/api/runs/{id}/replay"),
        None,
        Some(r#"{"what_if":{"plant":"no-such-plant"}}"#),
    );
    assert_eq!(status, 422, "{body}");
    let (status, _) = server.http("POST", "/api/runs/run-0-000/replay", None, Some("{}"));
    assert_eq!(status, 404);
    drop(lease);
}
