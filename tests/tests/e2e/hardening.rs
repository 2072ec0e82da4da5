//! The server under attack and on bad days (issue 14), each test named after the defect it
//! guards against. Everything talks to `trident serve` on loopback; the several clients are
//! loopback source addresses (127.0.0.1, .2, .3).
//!
//! Latencies are printed, and asserted only far above what a stalled VM shows (1 s; the
//! defects took 8–15 s): `scripts/stop-latency` prints the medians and tails.

use std::io::{Read, Write};
use std::net::{IpAddr, TcpStream};
use std::time::{Duration, Instant};

use trident_tests::http::{connect_from, exchange, parse_response};
use trident_tests::json;
use trident_tests::serve::{
    LONG_CIRCLE, OPERATOR_TOKEN, PAPER_LINE, ServerProcess, VIEWER_TOKEN, first_run, metric,
    record_one_run, start_circle,
};

fn ip(last: u8) -> IpAddr {
    IpAddr::from([127, 0, 0, last])
}

/// The longest a stop may take here and still pass: far above a loaded VM's stalls, far below
/// what the defects caused.
const STOP_ANSWER_BOUND: Duration = Duration::from_secs(1);

fn server_with(dir: &std::path::Path, config: &str) -> ServerProcess {
    std::fs::write(dir.join("hardening.toml"), config).unwrap();
    ServerProcess::start_with(
        dir,
        &["--config", "hardening.toml"],
        std::process::Stdio::inherit(),
    )
}

/// E-stop as a viewer from `from`: (status, body, how long the answer took).
fn estop_from(server: &ServerProcess, from: IpAddr) -> (u16, serde_json::Value, Duration) {
    let started = Instant::now();
    let (status, body) = server.http_from(from, VIEWER_TOKEN, "POST", "/api/motion/estop", None);
    let took = started.elapsed();
    (status, json(&body), took)
}

/// The recorded rows of the only run: (seq, mode, torques).
fn recorded_rows(server: &ServerProcess) -> Vec<(u64, String, [f64; 3])> {
    trident_tests::run_rows(&first_run(&server.runs_dir))
}

/// Issue 14, defect 1: eight worst-case previews (600-s paths with an approach, validated
/// and previewed in full) from a viewer, and a flood of reads and small previews from another
/// client, then an e-stop from a third: it is answered at once, and the recording shows torque
/// off within two cycles of the cycle the request arrived in.
#[test]
fn regression_a_viewer_cannot_delay_the_estop() {
    let dir = tempfile::tempdir().unwrap();
    let server = server_with(
        dir.path(),
        "[http]\nrate_limit_per_s = 100000.0\nrate_limit_burst = 100000.0\n[recorder]\nflush_interval_s = 0.2\n",
    );
    start_circle(&server, LONG_CIRCLE);
    std::thread::sleep(Duration::from_millis(300));
    // 0.05 m at 8.5e-5 m/s: 590 s, just inside the 600-s cap; every sample checked and
    // previewed.
    let worst = r#"{"kind":"line","from":[0.29,0.25],"to":[0.29,0.30],"vmax":8.5e-5,"amax":1.0,"jmax":10.0}"#;
    let addr = server.addr;
    let previews: Vec<_> = (0..8)
        .map(|_| {
            std::thread::spawn(move || {
                let stream = connect_from(ip(1), addr);
                let (status, body) = exchange(
                    stream,
                    VIEWER_TOKEN,
                    "POST",
                    "/api/trajectory?dry_run=true",
                    "",
                    worst,
                );
                (status, String::from_utf8_lossy(&body).into_owned())
            })
        })
        .collect();
    let flooding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let floods: Vec<_> = (0..2)
        .map(|i| {
            let flooding = flooding.clone();
            std::thread::spawn(move || {
                let mut answered = 0u32;
                while flooding.load(std::sync::atomic::Ordering::Relaxed) {
                    let (path, body) = if i == 0 {
                        ("/api/state", "")
                    } else {
                        ("/api/trajectory?dry_run=true", PAPER_LINE)
                    };
                    let method = if i == 0 { "GET" } else { "POST" };
                    let stream = connect_from(ip(3), addr);
                    let (status, _) = exchange(stream, VIEWER_TOKEN, method, path, "", body);
                    assert!(status == 200 || status == 503, "flood: {status}");
                    answered += 1;
                }
                answered
            })
        })
        .collect();
    // The previews are queued or running now.
    std::thread::sleep(Duration::from_millis(500));
    let (status, body, took) = estop_from(&server, ip(2));
    flooding.store(false, std::sync::atomic::Ordering::Relaxed);
    eprintln!("e-stop answered in {took:?} under 8 worst-case previews and a flood");
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["mode"], "estop", "{body}");
    assert!(
        took < STOP_ANSWER_BOUND,
        "the e-stop took {took:?} behind the previews"
    );
    let received = body["received_cycle"].as_u64().expect("received_cycle");
    let mut outcomes = Vec::new();
    for p in previews {
        outcomes.push(p.join().unwrap());
    }
    for f in floods {
        assert!(f.join().unwrap() > 0);
    }
    // Every preview was either done or told the server is busy: none failed.
    for (status, body) in &outcomes {
        assert!(*status == 200 || *status == 503, "{status}: {body}");
        if *status == 503 {
            assert_eq!(json(body)["error"]["code"], "busy", "{body}");
        }
    }
    assert!(
        outcomes.iter().any(|(s, _)| *s == 200),
        "at least the first two previews ran: {outcomes:?}"
    );
    // The recording: the first e-stop row, torque off, within two cycles of the arrival.
    std::thread::sleep(Duration::from_millis(800));
    trident_tests::assert_estop_recorded(&recorded_rows(&server), received);
}

/// An open connection that sent part of a request's headers and then nothing.
fn slowloris(from: IpAddr, server: &ServerProcess) -> TcpStream {
    let mut s = connect_from(from, server.addr);
    s.write_all(b"GET /api/state HTTP/1.1\r\nHost: localhost\r\nX-Slow: ")
        .unwrap();
    s
}

/// Whether the server has closed `s` (reads end or fail) within `within`.
fn closed_by_server(s: &mut TcpStream, within: Duration) -> bool {
    s.set_read_timeout(Some(within)).unwrap();
    let mut buf = [0u8; 512];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue, // e.g. a 408 before the close
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => return true,
            Err(_) => return false,
        }
    }
}

/// Issue 14, defect 2: 200 slowloris connections and a flood of silent ones to the connection
/// cap, then an e-stop from another client: answered at once on the stop reserve; other
/// requests on the reserve are told the server is full; the slow connections are closed by the
/// header timeout, a slow body by the body timeout, and the server serves again afterwards.
#[test]
fn regression_slow_and_silent_clients_cannot_hold_the_server() {
    let dir = tempfile::tempdir().unwrap();
    let server = server_with(
        dir.path(),
        "[http]\nheader_read_timeout_s = 3.0\nbody_read_timeout_s = 1.0\nmax_connections = 300\nmax_connections_per_client = 250\nstop_reserve_connections = 8\n",
    );
    // The soft limit on open files was raised to the hard one.
    let hard = std::process::Command::new("sh")
        .args(["-c", "ulimit -Hn"])
        .output()
        .unwrap();
    let hard = String::from_utf8_lossy(&hard.stdout).trim().to_string();
    assert!(
        server.banner.contains(&format!("open-file limit {hard}")),
        "{}",
        server.banner
    );
    let mut slow: Vec<TcpStream> = (0..200).map(|_| slowloris(ip(1), &server)).collect();
    // Silent connections from another client, to the cap and beyond (its 4 reserve places,
    // then refused).
    let mut silent: Vec<TcpStream> = (0..104).map(|_| connect_from(ip(3), server.addr)).collect();
    std::thread::sleep(Duration::from_millis(300));
    let (status, body, took) = estop_from(&server, ip(2));
    eprintln!("e-stop answered in {took:?} with the server at its connection cap");
    assert_eq!(status, 200, "{body}");
    assert!(took < STOP_ANSWER_BOUND, "the e-stop took {took:?}");
    let (status, body) = server.http_from(ip(2), VIEWER_TOKEN, "GET", "/api/state", None);
    assert_eq!(status, 503, "{body}");
    assert_eq!(json(&body)["error"]["code"], "too_many_connections");
    // Past the reserve, newcomers take the places of the oldest connections without a token.
    silent.extend((0..10).map(|_| connect_from(ip(3), server.addr)));
    std::thread::sleep(Duration::from_millis(300));
    // The header timeout (3 s) closes every slow and silent connection.
    let closed = slow
        .iter_mut()
        .chain(silent.iter_mut())
        .filter_map(|s| closed_by_server(s, Duration::from_secs(8)).then_some(()))
        .count();
    assert_eq!(closed, 314, "connections the server closed");
    let (status, body) = server.http("GET", "/api/state", None, None);
    assert_eq!(status, 200, "serving again: {body}");
    // (An evicted connection's place, once it closes, takes the next newcomer in full.)
    let evicted = metric(&server, "trident_connections_evicted_total");
    assert!((1.0..=10.0).contains(&evicted), "{evicted} evicted");
    assert!(metric(&server, "trident_connections_reserve_total") >= 4.0);
    assert_eq!(
        metric(&server, "trident_connections_open"),
        1.0,
        "only /metrics'"
    );

    // A body that never comes: 400 after the body timeout (1 s), not a held connection.
    let mut s = connect_from(ip(1), server.addr);
    let started = Instant::now();
    s.write_all(
        format!("POST /api/lease HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {OPERATOR_TOKEN}\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{{").as_bytes(),
    )
    .unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    eprintln!("a stalled body was answered after {:?}", started.elapsed());
    assert!(
        answer.starts_with(b"HTTP/1.1 "),
        "{}",
        String::from_utf8_lossy(&answer)
    );
    let (status, body) = parse_response(&answer);
    let body = json(&String::from_utf8_lossy(&body));
    assert_eq!(status, 400, "{body}");
    let message = body["error"]["message"].as_str().unwrap_or_default();
    assert!(message.contains("did not arrive within"), "{body}");
}

/// Issue 14, defect 8 (what hyper answered itself): a long URI and large headers answer in
/// the one JSON shape.
#[test]
fn regression_414_and_431_come_in_the_error_shape() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    let long = format!("/api/state?{}", "a".repeat(9000));
    let (status, body) = server.http("GET", &long, None, None);
    assert_eq!(status, 414, "{body}");
    assert_eq!(json(&body)["error"]["code"], "uri_too_long");
    let stream = TcpStream::connect(server.addr).unwrap();
    let filler: String = (0..20)
        .map(|i| format!("X-Filler-{i}: {}\r\n", "b".repeat(1000)))
        .collect();
    let (status, body) = exchange(stream, VIEWER_TOKEN, "GET", "/api/state", &filler, "");
    let body = String::from_utf8_lossy(&body);
    assert_eq!(status, 431, "{body}");
    assert_eq!(json(&body)["error"]["code"], "headers_too_large");
}

fn curl(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new("curl")
        .args(["--silent", "--show-error", "--max-time", "20"])
        .args(args)
        .output()
        .expect("running curl (apt-get install curl)");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// TLS: `--tls-self-signed` serves HTTPS with a certificate curl trusts through `--cacert`
/// (and only then), prints its fingerprint, and tells a plain-HTTP client to use HTTPS.
#[test]
fn https_serves_the_api_with_a_self_signed_certificate_and_refuses_plain_http() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--tls-self-signed", "lab-cert.pem"],
        std::process::Stdio::inherit(),
    );
    assert!(
        server.banner.contains("Trident on https://"),
        "{}",
        server.banner
    );
    let cert = dir.path().join("lab-cert.pem");
    let pem = std::fs::read_to_string(&cert).unwrap();
    assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
    assert!(!pem.contains("PRIVATE KEY"), "the key never leaves memory");
    // The fingerprint printed is the certificate's, as openssl computes it.
    let out = std::process::Command::new("openssl")
        .args(["x509", "-noout", "-fingerprint", "-sha256", "-in"])
        .arg(&cert)
        .output()
        .expect("openssl");
    let openssl = String::from_utf8_lossy(&out.stdout);
    let fingerprint = openssl.trim().rsplit('=').next().unwrap().to_string();
    assert!(
        server
            .banner
            .contains(&format!("certificate SHA-256 {fingerprint}")),
        "{openssl} vs {}",
        server.banner
    );
    let url = format!("https://localhost:{}/api/state", server.addr.port());
    let auth = format!("Authorization: Bearer {VIEWER_TOKEN}");
    let (code, body, err) = curl(&["--cacert", cert.to_str().unwrap(), "-H", &auth, &url]);
    assert_eq!(code, 0, "curl over HTTPS: {err}");
    assert!(json(&body)["mode"].is_string(), "{body}");
    let (code, _, err) = curl(&["-H", &auth, &url]);
    assert_eq!(
        code, 60,
        "an untrusted certificate is refused by curl: {err}"
    );
    // Plain HTTP to the TLS port: told so, in the error shape, and closed.
    let (status, body) = server.http("GET", "/api/state", None, None);
    assert_eq!(status, 400, "{body}");
    assert_eq!(json(&body)["error"]["code"], "https_required");
    assert!(metric_https(&server, &cert) >= 1.0);
}

fn metric_https(server: &ServerProcess, cert: &std::path::Path) -> f64 {
    let url = format!("https://localhost:{}/metrics", server.addr.port());
    let auth = format!("Authorization: Bearer {VIEWER_TOKEN}");
    let (_, text, _) = curl(&["--cacert", cert.to_str().unwrap(), "-H", &auth, &url]);
    text.lines()
        .find_map(|l| l.strip_prefix("trident_connections_tls_failed_total "))
        .unwrap_or_else(|| panic!("no TLS counter in {text}"))
        .trim()
        .parse()
        .unwrap()
}

/// TLS files that cannot be used stop start-up with the file named.
#[test]
fn unusable_tls_files_stop_start_up_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("cert.pem"), "not a certificate").unwrap();
    std::fs::write(dir.path().join("key.pem"), "not a key").unwrap();
    let o = trident_tests::trident_line(
        dir.path(),
        "serve --listen 127.0.0.1:0 --tls-cert cert.pem --tls-key key.pem",
    );
    assert_eq!(o.code, 2, "{o:?}");
    assert!(o.stderr.contains("cert.pem"), "{}", o.stderr);
    // A real certificate with another certificate's key.
    let openssl = |args: &[&str]| {
        let s = std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(s.status.success(), "{s:?}");
    };
    for name in ["a", "b"] {
        openssl(&[
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-subj",
            "/CN=localhost",
            "-days",
            "1",
            "-keyout",
            &format!("{name}.key"),
            "-out",
            &format!("{name}.pem"),
        ]);
    }
    let o = trident_tests::trident_line(
        dir.path(),
        "serve --listen 127.0.0.1:0 --tls-cert a.pem --tls-key b.key",
    );
    assert_eq!(o.code, 2, "{o:?}");
    assert!(
        o.stderr.contains("a.pem")
            && o.stderr.contains("b.key")
            && o.stderr.contains("do not go together"),
        "{}",
        o.stderr
    );
}

/// Unmounts a file system when dropped (after the server using it).
struct Mounted(std::path::PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

/// FNV-1a 64 of `bytes`, hex (the manifest's checksum).
fn fnv1a64(bytes: &[u8]) -> String {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Issue 14, defect 4: the runs directory on a 512 KiB tmpfs that fills during a run. The run
/// is marked `failed: disk full` with exactly the rows on disk (whole, contiguous, their
/// checksum) and the rest counted as dropped; an alarm, an event, `/metrics` and one log line
/// say so; Start is refused while there is too little room; once space returns, the next run
/// is recorded whole and the alarm clears.
#[test]
fn regression_a_full_disk_never_loses_a_run_silently() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    std::fs::create_dir(&runs).unwrap();
    let mount = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1024k", "tmpfs"])
        .arg(&runs)
        .output()
        .expect("running mount");
    assert!(
        mount.status.success(),
        "this test mounts a 1 MiB tmpfs as the runs directory, which needs root (CI runs as root): {}",
        String::from_utf8_lossy(&mount.stderr)
    );
    let _mounted = Mounted(runs.clone());
    // Room for the run to start (over min_free_bytes), not for it to finish; freed, room for
    // the next run's CSV and MCAP file.
    std::fs::write(runs.join("filler.bin"), vec![0u8; 812 * 1024]).unwrap();
    std::fs::write(
        dir.path().join("disk.toml"),
        "[recorder]\nmin_free_bytes = 100000\nflush_interval_s = 0.2\n",
    )
    .unwrap();
    let log = std::fs::File::create(dir.path().join("stderr.log")).unwrap();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--config", "disk.toml"],
        std::process::Stdio::from(log),
    );
    let lease = start_circle(&server, LONG_CIRCLE);
    let started = Instant::now();
    // The MCAP file (the larger, with its replay record) may meet the full disk first: it is
    // given up with an alarm of its own and the CSV goes on, until it meets it too.
    let alarm = loop {
        let (_, state) = server.http("GET", "/api/state", None, None);
        let state = json(&state);
        if let Some(a) = state["alarms"].as_array().and_then(|a| {
            a.iter().find(|a| {
                a["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("disk full"))
            })
        }) {
            break a.clone();
        }
        assert!(
            started.elapsed() < Duration::from_secs(15),
            "no alarm: {state}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(alarm["code"], "recording_failed", "{alarm}");
    assert!(
        alarm["message"].as_str().unwrap().contains("disk full"),
        "{alarm}"
    );
    let (status, body) = server.http("POST", "/api/motion/stop", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    // The run closes as failed.
    let started = Instant::now();
    let manifest = loop {
        let (_, listed) = server.http("GET", "/api/runs", None, None);
        let listed = json(&listed);
        let run = listed["runs"][0].clone();
        if run["status"] == "failed" {
            break run;
        }
        assert!(started.elapsed() < Duration::from_secs(15), "{listed}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let id = manifest["id"].as_str().unwrap().to_string();
    let (_, full) = server.http("GET", &format!("/api/runs/{id}"), None, None);
    let full = json(&full);
    assert_eq!(full["failure"], "disk full", "{full}");
    // The manifest on disk says the same, and is true to the CSV.
    let on_disk = json(&std::fs::read_to_string(runs.join(&id).join("manifest.json")).unwrap());
    assert_eq!(on_disk["status"], "failed");
    let csv = std::fs::read(runs.join(&id).join("samples.csv")).unwrap();
    assert!(csv.ends_with(b"\n"), "cut to its last whole row");
    let text = String::from_utf8(csv.clone()).unwrap();
    let seqs: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(!seqs.is_empty());
    assert_eq!(on_disk["samples"].as_u64(), Some(seqs.len() as u64));
    assert_eq!(on_disk["first_seq"].as_u64(), Some(seqs[0]));
    assert_eq!(on_disk["last_seq"].as_u64(), seqs.last().copied());
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "no gap in what is kept"
    );
    assert_eq!(
        on_disk["checksum_fnv1a64"].as_str(),
        Some(fnv1a64(&csv).as_str())
    );
    assert!(
        on_disk["dropped_samples"].as_u64().unwrap() > 0,
        "{on_disk}"
    );
    assert!(metric(&server, "trident_recorder_write_errors_total") >= 1.0);
    assert_eq!(metric(&server, "trident_recorder_runs_failed_total"), 1.0);
    assert!(metric(&server, "trident_recorder_samples_not_recorded_total") > 0.0);
    assert!(metric(&server, "trident_recorder_free_bytes") < 100_000.0);
    assert_eq!(metric(&server, "trident_recorder_alarm"), 1.0);
    // No room: Start is refused, saying why.
    let line =
        r#"{"kind":"line","from":[0.29,0.25],"to":[0.29,0.27],"vmax":0.2,"amax":5.0,"jmax":200.0}"#;
    let (status, body) = server.http("POST", "/api/trajectory", Some(&lease), Some(line));
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http("POST", "/api/motion/start", Some(&lease), None);
    assert_eq!(status, 507, "{body}");
    assert_eq!(json(&body)["error"]["code"], "insufficient_storage");
    // Space returns: the next run is recorded whole and the alarm clears.
    std::fs::remove_file(runs.join("filler.bin")).unwrap();
    let (status, body) = server.http("POST", "/api/motion/start", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    let started = Instant::now();
    loop {
        let (_, listed) = server.http("GET", "/api/runs", None, None);
        let listed = json(&listed);
        if listed["runs"][0]["status"] == "complete" {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(15), "{listed}");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(metric(&server, "trident_recorder_alarm"), 0.0);
    let (_, state) = server.http("GET", "/api/state", None, None);
    assert_eq!(json(&state)["alarms"], serde_json::json!([]));
    // The log said it once, not once per sample.
    let log = std::fs::read_to_string(dir.path().join("stderr.log")).unwrap();
    let said = log.matches("is no longer being recorded").count();
    assert_eq!(said, 1, "{log}");
    assert!(log.lines().count() < 20, "{log}");
}

/// Issue 14, defect 6: four parallel downloads of a 200 MB run keep the server's resident
/// memory within 100 MB of what it was before them (the file is streamed, never held).
#[test]
fn regression_four_downloads_of_a_200_mb_run_do_not_hold_it_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    // A real run, lengthened on disk to 200 MB (its rows again and again, numbered on).
    let id = record_one_run(dir.path(), PAPER_LINE);
    let csv_path = dir.path().join("runs").join(&id).join("samples.csv");
    let text = std::fs::read_to_string(&csv_path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows: Vec<&str> = lines.collect();
    {
        let mut out = std::io::BufWriter::new(std::fs::File::create(&csv_path).unwrap());
        writeln!(out, "{header}").unwrap();
        let (mut written, mut seq) = (0usize, 0usize);
        while written < 200_000_000 {
            let row = rows[seq % rows.len()];
            let line = format!("{seq}{}\n", &row[row.find(',').unwrap()..]);
            out.write_all(line.as_bytes()).unwrap();
            written += line.len();
            seq += 1;
        }
    }
    let size = std::fs::metadata(&csv_path).unwrap().len();
    let server = ServerProcess::start(dir.path());
    let (baseline, _) = server.memory();
    let addr = server.addr;
    let path = format!("/api/runs/{id}/samples.csv");
    let downloads: Vec<_> = (0..4)
        .map(|_| {
            let path = path.clone();
            std::thread::spawn(move || {
                let mut s = TcpStream::connect(addr).unwrap();
                s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
                write!(
                    s,
                    "GET {path} HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {VIEWER_TOKEN}\r\nConnection: close\r\n\r\n"
                )
                .unwrap();
                let mut buf = vec![0u8; 1 << 16];
                let mut total = 0u64;
                loop {
                    match s.read(&mut buf) {
                        Ok(0) => break total,
                        Ok(n) => total += n as u64,
                        Err(e) => panic!("download: {e}"),
                    }
                }
            })
        })
        .collect();
    for d in downloads {
        let received = d.join().unwrap();
        assert!(received >= size, "{received} of {size} bytes");
    }
    let (_, peak) = server.memory();
    let growth_mb = (peak.saturating_sub(baseline)) as f64 / 1e6;
    eprintln!(
        "RSS before {:.1} MB, peak {:.1} MB: +{growth_mb:.1} MB for 4 × {:.0} MB",
        baseline as f64 / 1e6,
        peak as f64 / 1e6,
        size as f64 / 1e6
    );
    assert!(growth_mb <= 100.0, "the peak grew {growth_mb:.1} MB");
}

/// Issue 14, defect 10: `/api/runs` comes in pages, and `recorder.max_runs` keeps the runs
/// directory bounded (the oldest deleted when a run ends).
#[test]
fn regression_runs_are_paged_and_pruned() {
    let dir = tempfile::tempdir().unwrap();
    let id = record_one_run(dir.path(), PAPER_LINE);
    // Five older copies of it.
    let runs = dir.path().join("runs");
    let manifest = json(&std::fs::read_to_string(runs.join(&id).join("manifest.json")).unwrap());
    for k in 1..=5u64 {
        let copy = format!("run-{k}-000");
        std::fs::create_dir(runs.join(&copy)).unwrap();
        std::fs::copy(
            runs.join(&id).join("samples.csv"),
            runs.join(&copy).join("samples.csv"),
        )
        .unwrap();
        let mut m = manifest.clone();
        m["id"] = copy.clone().into();
        m["started_unix_ms"] = k.into();
        std::fs::write(runs.join(&copy).join("manifest.json"), m.to_string()).unwrap();
    }
    std::fs::write(dir.path().join("keep.toml"), "[recorder]\nmax_runs = 6\n").unwrap();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--config", "keep.toml"],
        std::process::Stdio::inherit(),
    );
    let page = |query: &str| {
        let (status, body) = server.http("GET", &format!("/api/runs{query}"), None, None);
        (status, json(&body))
    };
    let (status, first) = page("?limit=2");
    assert_eq!(status, 200, "{first}");
    assert_eq!(first["total"], 6);
    assert_eq!(first["retention"]["max_runs"], 6);
    assert_eq!(
        first["retention"]["max_total_bytes"],
        2u64 << 30,
        "the default"
    );
    assert!(first["retention"]["total_bytes"].as_u64().unwrap() > 0);
    assert!(first["runs"][0]["bytes"].as_u64().unwrap() > 0);
    assert_eq!(first["runs"].as_array().unwrap().len(), 2);
    assert_eq!(first["runs"][0]["id"], id.as_str(), "newest first");
    assert_eq!(first["next_offset"], 2);
    let (_, last) = page("?offset=4&limit=2");
    assert_eq!(last["runs"][1]["id"], "run-1-000");
    assert!(last["next_offset"].is_null(), "{last}");
    for bad in ["?limit=0", "?limit=5000", "?offset=-1", "?page=2"] {
        let (status, body) = page(bad);
        assert_eq!(status, 400, "{bad}: {body}");
    }
    // One more run ends: only the newest six remain, on disk and listed.
    start_circle(&server, PAPER_LINE);
    let started = Instant::now();
    loop {
        let (_, listed) = page("");
        let newest = &listed["runs"][0];
        if listed["total"] == 6 && newest["id"] != id.as_str() && newest["status"] == "complete" {
            let ids: Vec<&str> = listed["runs"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["id"].as_str().unwrap())
                .collect();
            assert_eq!(ids[1], id.as_str(), "{ids:?}");
            assert_eq!(ids[2], "run-5-000", "{ids:?}");
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(20), "{listed}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let on_disk = trident_tests::serve::run_folders(&runs).len();
    assert_eq!(on_disk, 6);
    assert!(!runs.join("run-1-000").exists(), "the oldest went");
    assert_eq!(metric(&server, "trident_recorder_runs_pruned_total"), 1.0);
}

/// Issue 32: the runs directory grew without bound by default. By default it keeps 1000 runs
/// and 2 GiB; at start-up, runs beyond `recorder.max_total_bytes` go, oldest first, never the
/// newest.
#[test]
fn regression_the_runs_directory_is_bounded_by_size_at_start_up() {
    let dir = tempfile::tempdir().unwrap();
    let id = record_one_run(dir.path(), PAPER_LINE);
    let runs = dir.path().join("runs");
    let one_run: u64 = std::fs::read_dir(runs.join(&id))
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    let manifest = json(&std::fs::read_to_string(runs.join(&id).join("manifest.json")).unwrap());
    for k in 1..=5u64 {
        let copy = format!("run-{k}-000");
        std::fs::create_dir(runs.join(&copy)).unwrap();
        for file in ["samples.csv", "run.mcap"] {
            std::fs::copy(runs.join(&id).join(file), runs.join(&copy).join(file)).unwrap();
        }
        let mut m = manifest.clone();
        m["id"] = copy.clone().into();
        m["started_unix_ms"] = k.into();
        std::fs::write(runs.join(&copy).join("manifest.json"), m.to_string()).unwrap();
    }
    // Room for two and a half runs: the newest (the recorded one) and the two copies after it.
    let budget = one_run * 5 / 2;
    std::fs::write(
        dir.path().join("keep.toml"),
        format!("[recorder]\nmax_total_bytes = {budget}\n"),
    )
    .unwrap();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--config", "keep.toml"],
        std::process::Stdio::inherit(),
    );
    let (status, body) = server.http("GET", "/api/runs", None, None);
    assert_eq!(status, 200, "{body}");
    let listed = json(&body);
    let ids: Vec<&str> = listed["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, [id.as_str(), "run-5-000"], "{listed}");
    assert_eq!(listed["retention"]["max_runs"], 1000, "the default");
    assert_eq!(listed["retention"]["max_total_bytes"], budget);
    assert!(listed["retention"]["total_bytes"].as_u64().unwrap() <= budget);
    assert_eq!(trident_tests::serve::run_folders(&runs).len(), 2);
}

/// Issue 16: `SimDrive` integrated the plant over a host stall under the last torque (50
/// cycles of open-loop torque for 100 ms). Its watchdog (strict here: 3 periods, a real
/// drive's) now faults the drive with torque off, as a CiA 402 drive's sync-manager watchdog
/// does. The loop is stalled from outside: the whole server is stopped with SIGSTOP for 200 ms
/// mid-circle. Issue 33: the alarm says the host stalled and names `--sim-watchdog-periods`
/// (not "remove the cause at the drive"), and the server's log has one line for the fault and
/// one for an e-stop after it.
#[test]
fn regression_a_stalled_loop_ran_the_simulated_robot_on_under_held_torque() {
    use std::io::BufRead as _;
    let dir = tempfile::tempdir().unwrap();
    let mut server = ServerProcess::start_with(
        dir.path(),
        &["--sim-watchdog-periods", "3"],
        std::process::Stdio::piped(),
    );
    let stderr = server.child.stderr.take().expect("stderr");
    let log = std::thread::spawn(move || {
        std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });
    let lease = start_circle(&server, LONG_CIRCLE);
    std::thread::sleep(Duration::from_millis(600));
    server.signal("STOP");
    std::thread::sleep(Duration::from_millis(200));
    server.signal("CONT");
    let deadline = Instant::now() + Duration::from_secs(5);
    let state = loop {
        let (_, body) = server.http("GET", "/api/state", None, None);
        let state = json(&body);
        if state["mode"] == "fault" || Instant::now() > deadline {
            break state;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(state["mode"], "fault", "{state}");
    assert_eq!(state["fault"], "drive", "{state}");
    let detail = state["drive"]["fault_detail"].as_str().unwrap_or_default();
    assert!(
        detail.contains("0x8130") && detail.contains("watchdog"),
        "{state}"
    );
    // The alarm list has it (written by the event pump, so shortly after the state shows the
    // fault: a clean clone once read the list in between), and Reset clears it.
    let deadline = Instant::now() + Duration::from_secs(5);
    let alarm = loop {
        let (_, body) = server.http("GET", "/api/alarms", None, None);
        let alarms = json(&body);
        let listed = alarms["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["detail"].as_str().unwrap_or_default().contains("0x8130"))
            .cloned();
        if let Some(alarm) = listed {
            break alarm;
        }
        assert!(Instant::now() < deadline, "{alarms}");
        std::thread::sleep(Duration::from_millis(20));
    };
    let detail = alarm["detail"].as_str().unwrap();
    assert!(
        detail.contains("the simulated drive's watchdog: the loop wrote no torque for ")
            && detail.contains("(watchdog 6.0 ms = 3 periods)")
            && detail.contains("the host stalled")
            && detail.contains("--sim-watchdog-periods"),
        "{alarm}"
    );
    let remedy = alarm["remedy"].as_str().unwrap();
    assert!(
        remedy.contains("--sim-watchdog-periods") && !remedy.contains("at the drive"),
        "{alarm}"
    );
    let (status, body) = server.http("POST", "/api/motion/reset", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    let (_, body) = server.http("GET", "/api/state", None, None);
    assert_ne!(json(&body)["mode"], "fault", "{body}");
    let (status, body) = server.http("POST", "/api/motion/estop", None, None);
    assert_eq!(status, 200, "{body}");
    // Past the event pump's next round (10 ms), then the log as the server leaves it.
    std::thread::sleep(Duration::from_millis(300));
    server.terminate();
    let log = log.join().unwrap();
    let count = |needle: &str| log.iter().filter(|l| l.contains(needle)).count();
    assert_eq!(count("fault drive at "), 1, "{log:#?}");
    assert_eq!(count("the host stalled"), 1, "{log:#?}");
    assert_eq!(count("e-stop at "), 1, "{log:#?}");
}

/// Write a keep-alive request with `token` on `stream` and read its answer; its status.
fn keep_alive_request(stream: &mut TcpStream, token: &str, path: &str) -> u16 {
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {token}\r\n\r\n"
    )
    .unwrap();
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        if stream.read(&mut byte).unwrap_or(0) == 0 {
            return 0;
        }
        head.push(byte[0]);
    }
    let head = String::from_utf8_lossy(&head).to_string();
    let length: usize = head
        .lines()
        .find_map(|l| {
            l.to_ascii_lowercase()
                .strip_prefix("content-length:")
                .map(|v| v.trim().parse().unwrap_or(0))
        })
        .unwrap_or(0);
    let mut body = vec![0u8; length];
    stream.read_exact(&mut body).unwrap();
    head.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// Issue 32, §6: a client with no token holding slow connections from ten addresses filled the
/// caps and the 4-per-address stop reserve, and e-stops on fresh connections were refused (2 of
/// 20 got through). Now a newcomer with every place taken evicts the oldest connection that
/// never showed a token: 20 of 20 e-stops on fresh connections are answered while the flood
/// goes on, and a connection that showed a token is never evicted.
#[test]
fn regression_unauthenticated_slow_connections_cannot_exhaust_the_stop_reserve() {
    let dir = tempfile::tempdir().unwrap();
    let server = server_with(
        dir.path(),
        "[http]\nheader_read_timeout_s = 60.0\nmax_connections = 200\nmax_connections_per_client = 30\nstop_reserve_connections = 8\n",
    );
    // A viewer's connection that showed its token, kept open through the flood.
    let mut trusted = connect_from(ip(3), server.addr);
    assert_eq!(
        keep_alive_request(&mut trusted, VIEWER_TOKEN, "/api/state"),
        200
    );
    // Ten addresses, 34 slow connections each: past the caps and the reserve.
    let mut slow: Vec<TcpStream> = (10..20)
        .flat_map(|a| (0..34).map(move |_| a))
        .map(|a| slowloris(ip(a), &server))
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let mut answered = 0;
    for round in 0..20u8 {
        // The flood goes on: more slow connections, from the same addresses.
        slow.extend((0..10).map(|k| slowloris(ip(10 + (round + k) % 10), &server)));
        let (status, body, took) = estop_from(&server, ip(2));
        if status == 200 {
            answered += 1;
        } else {
            eprintln!("round {round}: {status} {body} after {took:?}");
        }
    }
    assert_eq!(answered, 20, "e-stops answered on fresh connections");
    assert_eq!(
        keep_alive_request(&mut trusted, VIEWER_TOKEN, "/api/state"),
        200,
        "the connection that showed a token was evicted"
    );
    drop(slow);
    std::thread::sleep(Duration::from_millis(500));
    assert!(metric(&server, "trident_connections_evicted_total") >= 20.0);
}

/// A thread's CPU time so far, from `/proc` (`schedstat`: nanoseconds on the CPU).
fn thread_cpu_ns(pid: u32, tid: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/schedstat"))
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// CPU time of `pid`'s threads whose name starts with `prefix` [ns].
fn threads_cpu_ns(pid: u32, prefix: &str) -> u64 {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
        .filter(|t| {
            std::fs::read_to_string(t.path().join("comm"))
                .is_ok_and(|c| c.trim_end().starts_with(prefix))
        })
        .map(|t| thread_cpu_ns(pid, &t.file_name().to_string_lossy()))
        .sum()
}

/// Issue 32, §6: a flood of completed TLS handshakes delayed the e-stop up to 1.1 s, because
/// the handshakes ran on the thread that answers stops (`trident-http`). Now they run on the
/// work runtime: over 150 HTTPS requests (each a full handshake), the stop thread spends a
/// small share of the CPU the work runtime does (measured in CPU time, not wall time).
#[test]
fn regression_tls_handshakes_run_off_the_thread_that_answers_stops() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--tls-self-signed", "lab-cert.pem"],
        std::process::Stdio::inherit(),
    );
    let pid = server.child.id();
    let url = format!("https://127.0.0.1:{}/healthz", server.addr.port());
    let (front_before, work_before) = (
        threads_cpu_ns(pid, "trident-http"),
        threads_cpu_ns(pid, "tokio-rt-worker"),
    );
    let clients: Vec<_> = (0..3)
        .map(|_| {
            let url = url.clone();
            std::thread::spawn(move || {
                for _ in 0..50 {
                    let out = std::process::Command::new("curl")
                        .args(["--silent", "--insecure", "--max-time", "10", &url])
                        .output()
                        .expect("running curl (apt-get install curl)");
                    assert!(out.status.success(), "{out:?}");
                }
            })
        })
        .collect();
    for c in clients {
        c.join().unwrap();
    }
    let front = threads_cpu_ns(pid, "trident-http") - front_before;
    let work = threads_cpu_ns(pid, "tokio-rt-worker") - work_before;
    let share = front as f64 / (front + work).max(1) as f64;
    eprintln!(
        "150 TLS handshakes: the stop thread {:.1} ms of CPU, the work runtime {:.1} ms (share {share:.2})",
        front as f64 / 1e6,
        work as f64 / 1e6
    );
    assert!(
        share < 0.5,
        "the stop thread did {share:.2} of the TLS work"
    );
}
