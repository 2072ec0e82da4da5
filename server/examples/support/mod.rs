//! What the benchmarks share: a `trident serve` process on a free port, one-shot HTTP
//! requests, and a driver that keeps the robot on the paper's circle.
#![allow(dead_code)] // each example uses its own part

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

pub const OPERATOR: &str = "load-operator-token";
pub const VIEWER: &str = "load-viewer-token";
/// The request body that loads the paper's circle.
pub const PAPER_CIRCLE: &str = r#"{"kind":"paper-circle"}"#;

pub fn monotonic_ns() -> u64 {
    let t = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).expect("clock");
    t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64
}

pub struct Server {
    /// The process.
    pub child: Child,
    /// Where it listens.
    pub addr: String,
    /// Its configuration and runs.
    pub dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Start `bin serve` on a free port with `fifo` (SCHED_FIFO) and more `config` lines.
pub fn start_server_with(bin: &str, fifo: bool, config_text: &str) -> Server {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("trident.toml");
    let realtime = if fifo {
        "[runtime.realtime]\nfifo_priority = 80\ncpu_dma_latency_us = 0\n"
    } else {
        ""
    };
    std::fs::write(&config, format!("{config_text}\n{realtime}")).expect("write config");
    let mut child = Command::new(bin)
        .arg("serve")
        .arg("--config")
        .arg(&config)
        .args([
            "--listen",
            "127.0.0.1:0",
            // The Foxglove view as by default, on a port of its own.
            "--foxglove",
            "127.0.0.1:0",
            "--operator-token",
            OPERATOR,
            "--viewer-token",
            VIEWER,
            "--runs-dir",
        ])
        .arg(dir.path().join("runs"))
        .stdout(Stdio::piped())
        .spawn()
        .expect("start trident serve");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
    let addr = loop {
        let line = lines.next().expect("banner").expect("read");
        if let Some(rest) = line.strip_prefix("Trident on http://") {
            break rest.split_whitespace().next().expect("addr").to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    Server { child, addr, dir }
}

/// Start `bin serve` on a free port.
pub fn start_server(bin: &str, fifo: bool) -> Server {
    start_server_with(bin, fifo, "")
}

/// CPU time of `pid` so far [s] (user + system, from /proc).
pub fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = after.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 11 and 12 after the name.
    let ticks: f64 = [11, 12]
        .iter()
        .filter_map(|i| fields.get(*i)?.parse::<f64>().ok())
        .sum();
    ticks / 100.0
}

pub async fn http(
    addr: &str,
    method: &str,
    path: &str,
    token: &str,
    lease: Option<&str>,
    body: &str,
) -> (u16, String) {
    let Ok(mut stream) = tokio::net::TcpStream::connect(addr).await else {
        return (0, String::new());
    };
    let lease = lease.map_or(String::new(), |l| format!("X-Lease-Id: {l}\r\n"));
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {token}\r\n{lease}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    if stream.write_all(request.as_bytes()).await.is_err() {
        return (0, String::new());
    }
    let mut response = String::new();
    let _ = stream.read_to_string(&mut response).await;
    let status = response
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let body = response
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// A GET whose body may be binary: (status, body length).
pub async fn get_bytes(addr: &str, path: &str, token: &str) -> (u16, usize) {
    let Ok(mut stream) = tokio::net::TcpStream::connect(addr).await else {
        return (0, 0);
    };
    let request = format!(
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {token}\r\nConnection: close\r\n\r\n"
    );
    if stream.write_all(request.as_bytes()).await.is_err() {
        return (0, 0);
    }
    let mut response = Vec::new();
    let _ = stream.read_to_end(&mut response).await;
    let head_end = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(response.len(), |i| i + 4);
    let status = String::from_utf8_lossy(&response[..head_end])
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, response.len() - head_end)
}

pub fn json(text: &str) -> Value {
    let start = text.find('{').unwrap_or(0);
    let end = text.rfind('}').map_or(text.len(), |i| i + 1);
    serde_json::from_str(text.get(start..end).unwrap_or("")).unwrap_or(Value::Null)
}

/// Take the operator's lease: its id ("" where none was granted).
pub async fn take_lease(addr: &str) -> String {
    let (_, body) = http(addr, "POST", "/api/lease", OPERATOR, None, "{}").await;
    json(&body)["lease_id"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// A POST of the operator's under `lease`.
pub async fn operator_post(addr: &str, lease: &str, path: &str, body: &str) -> (u16, String) {
    http(addr, "POST", path, OPERATOR, Some(lease), body).await
}

/// Keep the robot on the paper's circle until `until`.
pub async fn drive_circles(addr: String, until: Instant) {
    let lease = take_lease(&addr).await;
    operator_post(&addr, &lease, "/api/motion/enable", "").await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    operator_post(&addr, &lease, "/api/trajectory", PAPER_CIRCLE).await;
    while Instant::now() < until {
        let (_, body) = http(&addr, "GET", "/api/state", VIEWER, None, "").await;
        let state = json(&body);
        match state["mode"].as_str() {
            Some("enabled") => {
                operator_post(&addr, &lease, "/api/motion/start", "").await;
            }
            Some("fault") | Some("estop") => {
                operator_post(&addr, &lease, "/api/motion/reset", "").await;
                operator_post(&addr, &lease, "/api/motion/enable", "").await;
            }
            _ => {}
        }
        if state["lease"].is_null() {
            operator_post(&addr, &lease, "/api/lease", "{}").await;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    http(&addr, "POST", "/api/motion/stop", VIEWER, None, "").await;
}
