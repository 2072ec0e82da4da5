//! Fleets (issue 18): every robot on a Zenoh bus, checked with an independent peer (PyPI
//! eclipse-zenoh, `tests/fleet/peer.py`), and the fleet page's API over three robots. Only
//! loopback; multicast scouting off everywhere.

use std::time::{Duration, Instant};

use trident_tests::fleet::{FleetProcess, ZenohPeer, write_key};
use trident_tests::http::free_port;
use trident_tests::serve::{
    LONG_CIRCLE, PAPER_CIRCLE, ServerProcess, VIEWER_TOKEN, metric, start_circle,
    wait_for_complete_run,
};
use trident_tests::{assert_estop_recorded, json, run_rows};

/// A server on the fleet as `robot`, a client of `endpoint`, with the fleet's key `key`.
fn robot_server(
    dir: &std::path::Path,
    robot: &str,
    endpoint: &str,
    key: &std::path::Path,
) -> ServerProcess {
    ServerProcess::start_with(
        dir,
        &[
            "--fleet-robot",
            robot,
            "--fleet-connect",
            endpoint,
            "--fleet-key-file",
            key.to_str().unwrap(),
        ],
        std::process::Stdio::inherit(),
    )
}

/// The runs in `runs_dir`, oldest first: (id, manifest).
fn runs(runs_dir: &std::path::Path) -> Vec<(String, serde_json::Value)> {
    let mut runs: Vec<_> = std::fs::read_dir(runs_dir)
        .map(|d| d.flatten().collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .filter_map(|e| {
            let text = std::fs::read_to_string(e.path().join("manifest.json")).ok()?;
            Some((e.file_name().to_string_lossy().into_owned(), json(&text)))
        })
        .collect();
    runs.sort_by_key(|(_, m)| m["started_unix_ms"].as_u64());
    runs
}

/// Wait until `f` holds, polling; fails after `max` naming `what`.
fn wait_until(what: &str, max: Duration, mut f: impl FnMut() -> bool) {
    let started = Instant::now();
    while !f() {
        assert!(started.elapsed() < max, "{what}: not within {max:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn mode(server: &ServerProcess) -> String {
    let (_, body) = server.http("GET", "/api/state", None, None);
    json(&body)["mode"].as_str().unwrap_or_default().to_string()
}

fn rms_m(manifest: &serde_json::Value) -> f64 {
    let r = &manifest["summary"]["rms_error_m"];
    r[0].as_f64().unwrap().hypot(r[1].as_f64().unwrap())
}

/// The independent peer is the router; the robot a client of it. Every cycle of a paper circle
/// arrives (sequence numbers contiguous), the status at about 10 Hz, the run's events, and the
/// queryables answer, all of it opened with the fleet's key by the peer's own implementation
/// of the scheme; a peer without the key reads none of it, is refused `info`, and its e-stop
/// is refused and changes nothing; a signed one stops the robot with torque off from the next
/// cycle; after SIGKILL the liveliness token is gone within 2 s.
#[test]
fn a_zenoh_peer_sees_every_cycle_and_estops_only_with_the_fleet_key() {
    let dir = tempfile::tempdir().unwrap();
    let key = write_key(dir.path());
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut peer = ZenohPeer::start(Some(&endpoint), None, Some(&key));
    let mut server = robot_server(dir.path(), "r1", &endpoint, &key);
    assert_eq!(
        peer.ask("alive r1 15")["alive"],
        true,
        "no liveliness token"
    );

    let info = peer.ask("query trident/r1/info");
    assert_eq!(info["replies"][0]["sealed"], true, "{info}");
    let info = &info["replies"][0]["body"];
    assert_eq!(info["robot"], "r1", "{info}");
    assert_eq!(
        info["cycles"]["columns"].as_array().unwrap().len(),
        27,
        "{info}"
    );
    assert_eq!(info["cycles"]["columns"][7], "ex", "{info}");
    assert!(info["description"]["chains"].is_array(), "{info}");
    assert!(
        !info["controller"]["kinds"].as_array().unwrap().is_empty(),
        "{info}"
    );
    assert!(
        info["dashboard_url"]
            .as_str()
            .unwrap()
            .contains(&server.addr.to_string()),
        "{info}"
    );

    let lease = start_circle(&server, PAPER_CIRCLE);
    let manifest = wait_for_complete_run(&server, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(500));
    let seen = peer.ask("summary r1");
    eprintln!(
        "fleet peer: {} cycles in {} batches, latency {}, status {} Hz",
        seen["cycles"], seen["batches"], seen["latency_ms"], seen["status_hz"]
    );
    let run_dir = server.runs_dir.join(manifest["id"].as_str().unwrap());
    let recorded = run_rows(&run_dir);
    let (first, last) = (recorded[0].0, recorded.last().unwrap().0);
    assert_eq!(seen["bad_batches"], 0, "{seen}");
    assert_eq!(seen["gaps"], 0, "cycles missing on the bus: {seen}");
    assert_eq!(seen["lost_before"], 0, "the publisher lost cycles: {seen}");
    assert!(
        seen["first_seq"].as_u64().unwrap() <= first && seen["last_seq"].as_u64().unwrap() >= last,
        "the run's cycles {first}..={last} are not all in {seen}"
    );
    // 10 Hz: the median interval on the robot's own clock (a host stall moves a few).
    let dt = seen["status_dt_median_s"].as_f64().unwrap();
    assert!((0.09..=0.11).contains(&dt), "a status every {dt} s");
    assert!(seen["status_count"].as_u64().unwrap() >= 10, "{seen}");
    let status = &seen["last_status"];
    assert_eq!(status["robot"], "r1", "{status}");
    assert_eq!(status["controller"], "nct", "{status}");
    assert!(status["lease_holder"].is_string(), "{status}");
    let rms = status["run_rms_error_m"].as_f64().unwrap();
    assert!(
        (rms - rms_m(&manifest)).abs() <= 1e-3 * rms_m(&manifest),
        "running RMS {rms} vs the run's {}",
        rms_m(&manifest)
    );
    let events: Vec<String> = seen["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["event"].as_str().unwrap_or_default().to_string())
        .collect();
    for e in ["trajectory-loaded", "mode-changed", "trajectory-done"] {
        assert!(events.iter().any(|x| x == e), "no {e} event in {events:?}");
    }
    let listed = peer.ask("query trident/r1/runs");
    assert_eq!(
        listed["replies"][0]["body"]["runs"][0]["id"], manifest["id"],
        "{listed}"
    );
    assert_eq!(metric(&server, "trident_fleet_connected"), 1.0);
    assert!(metric(&server, "trident_fleet_cycles_published_total") >= (last - first) as f64);
    // Dropped: only the cycles before the session reached the router (the first received is
    // the one after them).
    let dropped = metric(&server, "trident_fleet_cycles_dropped_total");
    std::thread::sleep(Duration::from_millis(100));
    let later = peer.ask("summary r1");
    assert_eq!(later["gaps"], 0, "{later}");
    assert!(
        dropped <= later["first_seq"].as_f64().unwrap(),
        "{dropped} cycles dropped, not only those before the first: {later}"
    );

    // A second run, e-stopped over the bus.
    let (status, body) = server.http("POST", "/api/trajectory", Some(&lease), Some(LONG_CIRCLE));
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http("POST", "/api/motion/start", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    std::thread::sleep(Duration::from_millis(1000));
    // A peer without the fleet's key: it reads nothing, and is refused.
    let mut outsider = ZenohPeer::start(None, Some(&endpoint), None);
    let refused = outsider.ask("command trident/r1/cmd/estop");
    let reply = &refused["replies"][0]["body"];
    assert_eq!(reply["accepted"], false, "{refused}");
    assert_eq!(reply["error"]["code"], "unauthorized", "{refused}");
    let info = outsider.ask("query trident/r1/info");
    assert_eq!(
        info["replies"][0]["body"]["error"]["code"], "unauthorized",
        "{info}"
    );
    assert!(
        info["replies"][0]["body"].get("description").is_none(),
        "{info}"
    );
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        mode(&server),
        "running",
        "a refused e-stop changed the mode"
    );
    let unread = outsider.ask("summary r1");
    assert_eq!(unread["cycles"], 0, "{unread}");
    assert_eq!(unread["status_count"], 0, "{unread}");
    assert!(unread["unopened"].as_u64().unwrap() > 5, "{unread}");
    drop(outsider);
    // A stop to every robot (`trident/*/…`, target all) reaches this one; then it runs again.
    let all = peer.ask("command trident/*/cmd/stop");
    let reply = &all["replies"][0]["body"];
    assert_eq!(all["replies"].as_array().unwrap().len(), 1, "{all}");
    assert_eq!(all["replies"][0]["genuine"], true, "{all}");
    assert_eq!(all["replies"][0]["key"], "trident/r1/cmd/stop", "{all}");
    assert_eq!(reply["accepted"], true, "{all}");
    assert_eq!(reply["command"], "stop", "{all}");
    wait_until("the stop ends in enabled", Duration::from_secs(10), || {
        mode(&server) == "enabled"
    });
    let (status, body) = server.http("POST", "/api/trajectory", Some(&lease), Some(LONG_CIRCLE));
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http("POST", "/api/motion/start", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(mode(&server), "running");
    let done = peer.ask("command trident/r1/cmd/estop");
    let reply = &done["replies"][0]["body"];
    assert_eq!(reply["accepted"], true, "{done}");
    assert_eq!(reply["robot"], "r1", "{done}");
    assert_eq!(reply["mode"], "estop", "{done}");
    let received = reply["received_cycle"].as_u64().unwrap();
    wait_until("the e-stopped run closes", Duration::from_secs(10), || {
        runs(&server.runs_dir)
            .last()
            .is_some_and(|(_, m)| m["status"] != "recording" && runs(&server.runs_dir).len() == 3)
    });
    let (id, _) = runs(&server.runs_dir).pop().unwrap();
    assert_estop_recorded(&run_rows(&server.runs_dir.join(id)), received);
    // The outsider's e-stop and its `info`.
    assert_eq!(metric(&server, "trident_fleet_commands_refused_total"), 2.0);
    assert_eq!(
        metric(&server, "trident_fleet_commands_accepted_total"),
        2.0
    );

    server.signal("KILL");
    let _ = server.child.wait();
    let gone = peer.ask("gone r1 5");
    assert_eq!(gone["gone"], true, "{gone}");
    assert!(gone["after_s"].as_f64().unwrap() < 2.0, "{gone}");
}

/// The router is not there when the robot starts, then is killed mid-run and comes back: the
/// run completes as a run without a fleet does (the same samples, RMS within 5 %), what could
/// not be sent is counted, and the robot is on the bus again each time the router returns.
#[test]
fn losing_the_router_mid_run_changes_nothing_in_the_run_and_the_robot_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    let alone_dir = tempfile::tempdir().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let key = write_key(dir.path());
    // No router yet: the robot starts, runs, and counts what it cannot send.
    let server = robot_server(dir.path(), "r1", &endpoint, &key);
    assert!(
        server.banner.contains("fleet: trident/r1 on zenoh"),
        "{}",
        server.banner
    );
    let alone = ServerProcess::start(alone_dir.path());
    wait_until("cycles counted as dropped", Duration::from_secs(10), || {
        metric(&server, "trident_fleet_cycles_dropped_total") > 0.0
    });
    assert_eq!(metric(&server, "trident_fleet_connected"), 0.0);
    let mut router = ZenohPeer::start(Some(&endpoint), None, Some(&key));
    assert_eq!(router.ask("alive r1 15")["alive"], true);
    start_circle(&server, LONG_CIRCLE);
    start_circle(&alone, LONG_CIRCLE);
    std::thread::sleep(Duration::from_millis(1500));
    router.kill();
    wait_until("the robot sees the bus go", Duration::from_secs(10), || {
        metric(&server, "trident_fleet_connected") == 0.0
    });
    std::thread::sleep(Duration::from_millis(1000));
    assert!(metric(&server, "trident_fleet_cycles_dropped_total") > 0.0);
    let mut back = ZenohPeer::start(Some(&endpoint), None, Some(&key));
    assert_eq!(
        back.ask("alive r1 15")["alive"],
        true,
        "not back on the bus"
    );
    assert_eq!(metric(&server, "trident_fleet_connected"), 1.0);
    assert!(metric(&server, "trident_fleet_disconnections_total") >= 1.0);
    let with_fleet = wait_for_complete_run(&server, Duration::from_secs(90));
    let without = wait_for_complete_run(&alone, Duration::from_secs(90));
    std::thread::sleep(Duration::from_millis(300));
    let seen = back.ask("summary r1");
    assert!(seen["cycles"].as_u64().unwrap() > 0, "{seen}");
    assert_eq!(seen["gaps"], 0, "{seen}");
    let missed = |s: &ServerProcess| {
        let (_, body) = s.http("GET", "/api/state", None, None);
        json(&body)["loop"]["missed_deadlines"].as_u64().unwrap()
    };
    let (a, b) = (
        with_fleet["samples"].as_u64().unwrap(),
        without["samples"].as_u64().unwrap(),
    );
    // A deadline the loop skipped (a host stall) is a cycle fewer: the only difference allowed.
    let skipped = missed(&server) + missed(&alone);
    eprintln!(
        "router killed mid-run: {a} samples (rms {}), alone {b} (rms {}), {skipped} deadlines skipped, {} cycles dropped",
        rms_m(&with_fleet),
        rms_m(&without),
        metric(&server, "trident_fleet_cycles_dropped_total")
    );
    assert!(a.abs_diff(b) <= skipped, "{a} samples against {b}");
    assert_eq!(with_fleet["dropped_samples"], 0, "{with_fleet}");
    let ratio = rms_m(&with_fleet) / rms_m(&without);
    assert!((0.95..=1.05).contains(&ratio), "RMS ratio {ratio}");
}

/// The fleet page's API over three robots: it finds them, lists their status, e-stops one
/// over the bus and stops all; a robot of another fleet (another key) shows no status, and
/// neither its status nor its replies are believed; a robot killed leaves the list.
#[test]
fn the_fleet_api_finds_three_robots_and_stops_them_with_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("fleet-token");
    std::fs::write(&token_file, format!("{VIEWER_TOKEN}\n")).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let fleet = FleetProcess::start(dir.path(), &endpoint, &token_file);
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let a = robot_server(dirs[0].path(), "cell-a", &endpoint, &fleet.key_file);
    let b = robot_server(dirs[1].path(), "cell-b", &endpoint, &fleet.key_file);
    // The third robot has a key of its own: another fleet's robot on the same bus.
    let other_key = dirs[2].path().join("other.key");
    std::fs::write(&other_key, "another fleet's key, 32 bytes or more\n").unwrap();
    let c = robot_server(dirs[2].path(), "cell-c", &endpoint, &other_key);
    let robots = |fleet: &FleetProcess| {
        let (status, body) = fleet.http(VIEWER_TOKEN, "GET", "/api/robots");
        assert_eq!(status, 200, "{body}");
        json(&body)["robots"].as_array().unwrap().clone()
    };
    wait_until(
        "three robots, two with status",
        Duration::from_secs(20),
        || {
            let r = robots(&fleet);
            r.len() == 3
                && r.iter().filter(|x| x["status"].is_object()).count() == 2
                && r.iter()
                    .all(|x| x["name"] != "cell-c" || x["status"].is_null())
        },
    );
    let (_, body) = fleet.http(VIEWER_TOKEN, "GET", "/api/robots");
    assert!(
        json(&body)["rejected_messages"].as_u64().unwrap() > 0,
        "cell-c's status is not believed: {body}"
    );
    let (status, body) = fleet.http("wrong-token", "GET", "/api/robots");
    assert_eq!(status, 401, "{body}");
    assert_eq!(json(&body)["error"]["code"], "unauthorized");
    let (status, _) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/nobody/estop");
    assert_eq!(status, 404);

    start_circle(&a, LONG_CIRCLE);
    start_circle(&b, LONG_CIRCLE);
    wait_until("sparklines fill", Duration::from_secs(10), || {
        robots(&fleet)
            .iter()
            .filter(|r| r["status"]["mode"] == "running")
            .all(|r| r["spark_error_m"].as_array().unwrap().len() > 10)
    });
    let listed = robots(&fleet);
    let card = listed.iter().find(|r| r["name"] == "cell-a").unwrap();
    assert_eq!(card["status"]["mode"], "running", "{card}");
    assert!(card["status"]["run_id"].is_string(), "{card}");
    assert_eq!(card["cycles_missing"], 0, "{card}");

    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/cell-a/estop");
    assert_eq!(status, 200, "{body}");
    assert_eq!(json(&body)["mode"], "estop", "{body}");
    assert_eq!(mode(&a), "estop");
    // cell-c refuses the request (not signed with its key), and its refusal is not signed
    // with the fleet's: no reply is believed.
    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/cell-c/stop");
    assert_eq!(status, 504, "{body}");
    assert_eq!(json(&body)["error"]["code"], "no_reply", "{body}");

    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/stop-all");
    assert_eq!(status, 200, "{body}");
    let all = json(&body);
    let replies = all["replies"].as_array().unwrap();
    assert_eq!(replies.len(), 2, "{all}");
    let by = |name: &str| replies.iter().find(|r| r["robot"] == name).unwrap();
    assert_eq!(by("cell-b")["accepted"], true, "{all}");
    assert_eq!(all["no_reply"], serde_json::json!(["cell-c"]), "{all}");
    wait_until("cell-b stops", Duration::from_secs(10), || {
        matches!(mode(&b).as_str(), "enabled")
    });

    drop(c);
    wait_until("cell-c's card goes", Duration::from_secs(5), || {
        robots(&fleet).len() == 2
    });
}

/// A certificate and key signed by `issuer`, for localhost; (certificate, key) as PEM.
fn leaf(issuer: &rcgen::Issuer<'_, rcgen::KeyPair>) -> (String, String) {
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = rcgen::CertificateParams::new(vec!["localhost".to_string()])
        .unwrap()
        .signed_by(&key, issuer)
        .unwrap();
    (cert.pem(), key.serialize_pem())
}

/// The bus over mutual TLS: a fleet CA signs the router's certificate and each robot's; a
/// robot that shows one connects on a `tls/` endpoint and is e-stopped over it, a robot
/// without a certificate is turned away (issue 32: certificates were set, mTLS never on).
#[test]
fn a_robot_reaches_the_fleet_over_mutual_tls_and_one_without_a_certificate_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let ca_cert = ca_params.self_signed(&ca_key).unwrap();
    let issuer = rcgen::Issuer::new(ca_params, ca_key);
    let write = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_string()
    };
    let ca = write("ca.pem", &ca_cert.pem());
    let (router_cert, router_key) = leaf(&issuer);
    let (cert, key) = (
        write("router.pem", &router_cert),
        write("router-key.pem", &router_key),
    );
    let (robot_cert, robot_key) = leaf(&issuer);
    let (robot_cert, robot_key) = (
        write("robot.pem", &robot_cert),
        write("robot-key.pem", &robot_key),
    );
    let token_file = dir.path().join("fleet-token");
    std::fs::write(&token_file, VIEWER_TOKEN).unwrap();
    let endpoint = format!("tls/localhost:{}", free_port());
    let fleet = FleetProcess::start_with(
        dir.path(),
        &endpoint,
        &token_file,
        &["--tls-root-ca", &ca, "--tls-cert", &cert, "--tls-key", &key],
    );
    let robot_config = |name: &str, with_cert: bool| {
        let path = dir.path().join(format!("{name}.toml"));
        let mut text = format!(
            "[fleet]\nrobot = \"{name}\"\nconnect = [\"{endpoint}\"]\ntls_root_ca = {ca:?}\nkey_file = {:?}\n",
            fleet.key_file.to_str().unwrap()
        );
        if with_cert {
            text.push_str(&format!(
                "tls_cert = {robot_cert:?}\ntls_key = {robot_key:?}\n"
            ));
        }
        std::fs::write(&path, text).unwrap();
        path
    };
    let (secure, bare) = (robot_config("secure", true), robot_config("bare", false));
    let robot_dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    let server = ServerProcess::start_with(
        robot_dirs[0].path(),
        &["--config", secure.to_str().unwrap()],
        std::process::Stdio::inherit(),
    );
    let _bare = ServerProcess::start_with(
        robot_dirs[1].path(),
        &["--config", bare.to_str().unwrap()],
        std::process::Stdio::inherit(),
    );
    wait_until("the robot over mutual TLS", Duration::from_secs(20), || {
        let (_, body) = fleet.http(VIEWER_TOKEN, "GET", "/api/robots");
        json(&body)["robots"].as_array().is_some_and(|r| {
            r.iter()
                .any(|r| r["name"] == "secure" && r["cycles_received"].as_u64() > Some(100))
        })
    });
    // The bare robot has had as long as the secure one, and three seconds more.
    std::thread::sleep(Duration::from_secs(3));
    let (_, body) = fleet.http(VIEWER_TOKEN, "GET", "/api/robots");
    let names: Vec<String> = json(&body)["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        names,
        ["secure"],
        "a robot without a certificate got on: {body}"
    );
    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/secure/estop");
    assert_eq!(status, 200, "{body}");
    assert_eq!(mode(&server), "estop");
}

/// Issue 32, §5: a peer on the bus without the fleet's key (PyPI eclipse-zenoh) that answers
/// every query with a forged success, keeps what it hears, replays it and floods the robot's
/// queryable. The page believes no forged reply (not for a robot that is there, not for one
/// the attacker made up), a replayed e-stop is refused and changes nothing, and a genuine
/// e-stop from the page is taken at once under the flood.
#[test]
fn an_attacker_on_the_bus_cannot_forge_replay_or_crowd_out_an_estop() {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("fleet-token");
    std::fs::write(&token_file, format!("{VIEWER_TOKEN}\n")).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let fleet = FleetProcess::start(dir.path(), &endpoint, &token_file);
    let robot_dir = tempfile::tempdir().unwrap();
    let server = robot_server(robot_dir.path(), "r1", &endpoint, &fleet.key_file);
    let mut attacker = ZenohPeer::start(None, Some(&endpoint), None);
    assert_eq!(attacker.ask("spy")["spying"], true);
    assert_eq!(attacker.ask("fake ghost")["faking"], "ghost");
    let robots = || {
        let (_, body) = fleet.http(VIEWER_TOKEN, "GET", "/api/robots");
        json(&body)
    };
    wait_until(
        "r1 and the fake robot listed",
        Duration::from_secs(20),
        || {
            let r = robots();
            r["robots"].as_array().is_some_and(|r| r.len() == 2)
                && r["robots"][1]["status"].is_object()
        },
    );

    // A genuine e-stop: the attacker's forged success comes too, and is not believed.
    let lease = start_circle(&server, LONG_CIRCLE);
    std::thread::sleep(Duration::from_millis(500));
    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/r1/estop");
    assert_eq!(status, 200, "{body}");
    assert_eq!(json(&body)["mode"], "estop", "{body}");
    assert!(
        json(&body)["mac"].as_str().is_some_and(|m| m.len() == 64),
        "{body}"
    );
    assert!(
        robots()["rejected_replies"].as_u64().unwrap() >= 1,
        "{}",
        robots()
    );
    // The made-up robot: only the attacker answers, and that is no answer.
    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/ghost/estop");
    assert_eq!(status, 504, "a forged reply shown as success: {body}");

    // The attacker heard the page's e-stop: replayed, it is refused and changes nothing.
    let captured = attacker.ask("captured");
    let index = captured["queries"]
        .as_array()
        .unwrap()
        .iter()
        .position(|q| q["key"] == "trident/r1/cmd/estop")
        .unwrap_or_else(|| panic!("the page's e-stop was not heard: {captured}"));
    let payload = &captured["queries"][index]["payload"];
    assert!(
        !payload.as_str().unwrap().contains(VIEWER_TOKEN),
        "{payload}"
    );
    for (path, body) in [
        ("/api/motion/reset", None),
        ("/api/motion/enable", None),
        ("/api/trajectory", Some(LONG_CIRCLE)),
        ("/api/motion/start", None),
    ] {
        let (status, answer) = server.http("POST", path, Some(&lease), body);
        assert_eq!(status, 200, "{path}: {answer}");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(mode(&server), "running");
    let replayed = attacker.ask(&format!("replay {index}"));
    let from_robot: Vec<&serde_json::Value> = replayed["replies"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["key"] == "trident/r1/cmd/estop" && r["body"]["mac"] != "00".repeat(32))
        .collect();
    assert_eq!(from_robot.len(), 1, "{replayed}");
    assert_eq!(from_robot[0]["body"]["accepted"], false, "{replayed}");
    assert_eq!(
        from_robot[0]["body"]["error"]["code"], "replayed",
        "{replayed}"
    );
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(mode(&server), "running", "a replayed e-stop acted");

    // A flood of forged requests, then a genuine e-stop through it.
    let flood = attacker.ask("flood trident/r1/cmd/estop 3000");
    let started = Instant::now();
    let (status, body) = fleet.http(VIEWER_TOKEN, "POST", "/api/robots/r1/estop");
    let took = started.elapsed();
    eprintln!(
        "{} forged requests in {:.2} s; the genuine e-stop answered in {took:?}",
        flood["sent"], flood["seconds"]
    );
    assert_eq!(status, 200, "{body}");
    assert_eq!(json(&body)["accepted"], true, "{body}");
    assert_eq!(mode(&server), "estop");
    assert!(metric(&server, "trident_fleet_commands_refused_total") >= 1.0);
    assert_eq!(
        metric(&server, "trident_fleet_commands_accepted_total"),
        2.0,
        "only the page's two e-stops were taken"
    );
}

/// Issue 32, §4 on the bus: a robot whose control loop dies says so in its fleet status
/// (mode `loop-died`, with why) before it leaves the bus, rather than its last mode.
#[test]
fn a_robot_whose_loop_dies_says_loop_died_on_the_fleet_before_it_goes() {
    let dir = tempfile::tempdir().unwrap();
    let key = write_key(dir.path());
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut peer = ZenohPeer::start(Some(&endpoint), None, Some(&key));
    let mut server = ServerProcess::start_with_env(
        dir.path(),
        &[
            "--fleet-robot",
            "r1",
            "--fleet-connect",
            &endpoint,
            "--fleet-key-file",
            key.to_str().unwrap(),
        ],
        std::process::Stdio::inherit(),
        &[("TRIDENT_TEST_LOOP_PANIC_AFTER_S", "3")],
    );
    assert_eq!(peer.ask("alive r1 15")["alive"], true);
    let started = Instant::now();
    let status = loop {
        if let Some(status) = server.child.try_wait().unwrap() {
            break status;
        }
        assert!(started.elapsed() < Duration::from_secs(20), "still up");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(!status.success(), "{status}");
    assert_eq!(peer.ask("gone r1 5")["gone"], true);
    let seen = peer.ask("summary r1");
    let last = &seen["last_status"];
    assert_eq!(last["mode"], "loop-died", "{seen}");
    assert!(
        last["loop_failure"]
            .as_str()
            .is_some_and(|w| w.contains("injected panic")),
        "{last}"
    );
}

/// Issue 33: the README's fleet commands did not work when followed literally: `--token-file`
/// had to exist. A missing token file is written (mode 0600) with a new token, which the banner
/// prints, and the page's API takes it.
#[test]
fn the_fleet_writes_a_missing_token_file_and_prints_the_token() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("fleet.token");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let fleet = FleetProcess::start(dir.path(), &endpoint, &token_file);
    let token = std::fs::read_to_string(&token_file).expect("the token file was written");
    let token = token.trim();
    assert!(token.len() >= 16, "token {token:?}");
    assert!(
        fleet.banner_token.starts_with(token) && fleet.banner_token.contains("fleet.token"),
        "the banner: {}",
        fleet.banner_token
    );
    let mode = std::fs::metadata(&token_file).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600);
    let (status, _) = fleet.http(token, "GET", "/api/robots");
    assert_eq!(status, 200, "the written token is refused");
    let (status, _) = fleet.http("not-the-token-0123456789", "GET", "/api/robots");
    assert_eq!(status, 401);
}
