//! The `trident serve` harness: a server on a free loopback port with its own runs directory
//! and the harness's tokens, its banner read, HTTP to it, and the steps the tests share —
//! lease, enable and start a trajectory, wait for the run to complete, read a metric, stop the
//! server with a signal.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::http::{connect_from, exchange};
use crate::{json, trident_bin};

/// The operator token the harness starts servers with.
pub const OPERATOR_TOKEN: &str = "e2e-operator-token";
/// The viewer token the harness starts servers with.
pub const VIEWER_TOKEN: &str = "e2e-viewer-token";

/// The paper's circle.
pub const PAPER_CIRCLE: &str = r#"{"kind":"paper-circle"}"#;
/// The paper's line.
pub const PAPER_LINE: &str = r#"{"kind":"paper-line"}"#;
/// The paper's circle, five times round (a run long enough to be killed in the middle).
pub const LONG_CIRCLE: &str =
    r#"{"kind":"circle","center":[0.29,0.25],"start":[0.29,0.31],"speed":0.5,"turns":5}"#;

/// A `trident serve` process on a free port, with its own runs directory.
pub struct ServerProcess {
    /// The child.
    pub child: Child,
    /// Where it listens.
    pub addr: std::net::SocketAddr,
    /// Its runs directory.
    pub runs_dir: PathBuf,
    /// What it printed at start-up.
    pub banner: String,
}

impl ServerProcess {
    /// Start `trident serve` in `dir` on 127.0.0.1:0 and wait for its banner.
    pub fn start(dir: &Path) -> Self {
        Self::start_with(dir, &[], Stdio::inherit())
    }

    /// The same with more arguments, and standard error going to `stderr`.
    pub fn start_with(dir: &Path, extra: &[&str], stderr: Stdio) -> Self {
        Self::spawn(dir, extra, stderr, true, &[])
    }

    /// [`start_with`](Self::start_with), with `envs` set in the server's environment.
    pub fn start_with_env(
        dir: &Path,
        extra: &[&str],
        stderr: Stdio,
        envs: &[(&str, &str)],
    ) -> Self {
        Self::spawn(dir, extra, stderr, true, envs)
    }

    /// [`start`](Self::start), then standard output closed once the banner is read (as when
    /// it is piped into a program that exits): the server's later prints meet a broken pipe.
    pub fn start_then_close_stdout(dir: &Path) -> Self {
        Self::spawn(dir, &[], Stdio::inherit(), false, &[])
    }

    fn spawn(
        dir: &Path,
        extra: &[&str],
        stderr: Stdio,
        keep_stdout: bool,
        envs: &[(&str, &str)],
    ) -> Self {
        use std::io::{BufRead, BufReader};
        // The harness's choice for `flag`, unless the test gives its own.
        let default = |flag: &'static str, value: &'static str| {
            (!extra.contains(&flag))
                .then_some([flag, value])
                .into_iter()
                .flatten()
        };
        let runs_dir = dir.join("runs");
        let mut child = Command::new(trident_bin())
            .args(["serve", "--listen", "127.0.0.1:0", "--runs-dir"])
            .arg(&runs_dir)
            .args(default("--operator-token", OPERATOR_TOKEN))
            .args(default("--viewer-token", VIEWER_TOKEN))
            .args(extra)
            // Twice the simulated drive's default watchdog (125 periods, 250 ms): many servers
            // and tests share the machine here, so stalls run longer than on a quiet host; the
            // tests of the watchdog set their own.
            .args(default("--sim-watchdog-periods", "250"))
            // Many servers run at once: each one's Foxglove view on a port of its own.
            .args(default("--foxglove", "127.0.0.1:0"))
            .envs(envs.iter().copied())
            .current_dir(dir)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("starting trident serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let mut banner = String::new();
        let mut addr = None;
        // The banner ends with the "try:" line.
        loop {
            let line = lines
                .next()
                .expect("trident serve exited before printing its banner")
                .expect("reading stdout");
            banner.push_str(&line);
            banner.push('\n');
            if let Some(rest) = line
                .strip_prefix("Trident on http://")
                .or_else(|| line.strip_prefix("Trident on https://"))
            {
                let a = rest.split_whitespace().next().expect("address");
                addr = Some(a.parse().expect("a socket address"));
            }
            if line.trim_start().starts_with("try:") {
                break;
            }
        }
        let addr = addr.expect("the banner names the address");
        if keep_stdout {
            // Keep draining stdout so the server never blocks on a full pipe.
            std::thread::spawn(move || for _ in lines {});
        } else {
            drop(lines);
        }
        Self {
            child,
            addr,
            runs_dir,
            banner,
        }
    }

    /// Where its Foxglove WebSocket server listens (`ws://` this), from the banner.
    pub fn foxglove_addr(&self) -> std::net::SocketAddr {
        self.banner
            .lines()
            .find_map(|l| l.trim_start().strip_prefix("foxglove: ws://"))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|a| a.parse().ok())
            .unwrap_or_else(|| panic!("the banner names no Foxglove server:\n{}", self.banner))
    }

    /// One HTTP/1.1 request; (status, body).
    pub fn http(
        &self,
        method: &str,
        path: &str,
        lease: Option<&str>,
        body: Option<&str>,
    ) -> (u16, String) {
        let (status, bytes) = self.http_bytes(method, path, lease, body);
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }

    /// One HTTP/1.1 request; (status, body bytes).
    pub fn http_bytes(
        &self,
        method: &str,
        path: &str,
        lease: Option<&str>,
        body: Option<&str>,
    ) -> (u16, Vec<u8>) {
        let stream = std::net::TcpStream::connect(self.addr).expect("connect");
        let lease = lease.map_or(String::new(), |l| format!("X-Lease-Id: {l}\r\n"));
        exchange(
            stream,
            OPERATOR_TOKEN,
            method,
            path,
            &lease,
            body.unwrap_or(""),
        )
    }

    /// One request on a fresh connection from the loopback address `from` (tests play
    /// several clients: 127.0.0.2, 127.0.0.3, …) with `token`; (status, body).
    pub fn http_from(
        &self,
        from: std::net::IpAddr,
        token: &str,
        method: &str,
        path: &str,
        body: Option<&str>,
    ) -> (u16, String) {
        let stream = connect_from(from, self.addr);
        let (status, bytes) = exchange(stream, token, method, path, "", body.unwrap_or(""));
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }

    /// `GET /api/state`, parsed.
    pub fn state(&self) -> serde_json::Value {
        let (_, body) = self.http("GET", "/api/state", None, None);
        json(&body)
    }

    /// The server's resident memory now and at its peak [bytes] (`VmRSS`, `VmHWM`).
    pub fn memory(&self) -> (u64, u64) {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .expect("/proc/PID/status");
        let field = |name: &str| -> u64 {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|kb| kb.parse::<u64>().ok())
                .map(|kb| kb * 1024)
                .unwrap_or_else(|| panic!("no {name} in /proc/PID/status"))
        };
        (field("VmRSS:"), field("VmHWM:"))
    }

    /// Send a signal to the process (e.g. "TERM", "KILL").
    pub fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([&format!("-{name}"), &self.child.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
    }

    /// Send SIGTERM and wait up to `max` for the process to exit; how it exited.
    pub fn terminate_within(&mut self, max: Duration) -> ExitStatus {
        self.signal("TERM");
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(started.elapsed() < max, "did not exit after SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stop the server the way an operator would (SIGTERM) and wait for it to exit cleanly.
    pub fn terminate(&mut self) {
        let status = self.terminate_within(Duration::from_secs(20));
        assert!(status.success(), "{status:?}");
    }

    /// Start the long circle, let it run for `after`, and kill the server (SIGKILL) in the
    /// middle of the run; the cycle the state showed just before.
    pub fn kill_mid_run(&mut self, after: Duration) -> u64 {
        start_circle(self, LONG_CIRCLE);
        std::thread::sleep(after);
        let seq_at_kill = self.state()["seq"].as_u64().unwrap();
        self.signal("KILL");
        let _ = self.child.wait();
        seq_at_kill
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Lease, enable, load `trajectory` and start it; the lease.
pub fn start_circle(server: &ServerProcess, trajectory: &str) -> String {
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

/// Wait until the only run in `runs_dir` is complete; its manifest.
pub fn wait_for_complete_run(server: &ServerProcess, max: Duration) -> serde_json::Value {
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

/// A run's id, from its manifest.
pub fn run_id(manifest: &serde_json::Value) -> String {
    manifest["id"].as_str().unwrap().to_string()
}

/// A server in `dir` records one run of `trajectory` to its end and goes; the run's id.
pub fn record_one_run(dir: &Path, trajectory: &str) -> String {
    let server = ServerProcess::start(dir);
    start_circle(&server, trajectory);
    run_id(&wait_for_complete_run(&server, Duration::from_secs(20)))
}

/// The run folders in `runs_dir`, as the directory lists them (not the event log beside them,
/// nor the scope's `captures/` folder, which a fault or an e-stop creates there).
pub fn run_folders(runs_dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(runs_dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("run-"))
        })
        .collect()
}

/// The folder of the first run in `runs_dir` (as the directory lists it).
pub fn first_run(runs_dir: &Path) -> PathBuf {
    run_folders(runs_dir).into_iter().next().expect("a run")
}

/// The folder of the only run in `runs_dir`.
pub fn only_run(runs_dir: &Path) -> PathBuf {
    let runs = run_folders(runs_dir);
    assert_eq!(runs.len(), 1, "one run recorded");
    runs[0].clone()
}

/// The value of the metric `name` in the server's `/metrics` now.
pub fn metric(server: &ServerProcess, name: &str) -> f64 {
    let (_, text) = server.http("GET", "/metrics", None, None);
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .unwrap_or_else(|| panic!("no {name} in {text}"))
        .trim()
        .parse()
        .unwrap()
}

/// Wait up to 20 s until the metric `name` is `value`.
pub fn wait_for_metric(server: &ServerProcess, name: &str, value: f64) {
    wait_for_metric_within(server, name, value, Duration::from_secs(20));
}

/// Wait up to `limit` until the metric `name` is `value`.
pub fn wait_for_metric_within(server: &ServerProcess, name: &str, value: f64, limit: Duration) {
    let started = Instant::now();
    while metric(server, name) != value {
        assert!(
            started.elapsed() < limit,
            "{name} never became {value} in {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
