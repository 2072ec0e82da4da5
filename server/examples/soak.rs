//! Soak test of `trident serve` (run by hand: `scripts/soak MINUTES`; not part of CI).
//!
//! Circles back to back for MINUTES, with 20 stream clients at 50 Hz, a snapshot every 5 s, a
//! run download every 15 s and a bounded mix of reads and previews (10 requests/s); the loop
//! under SCHED_FIFO 80 as deployed (`--no-fifo`: the normal scheduler). At the end: the
//! server's resident memory growth after warm-up (a sixth of the soak, at most 5 min),
//! faults, frames lost to the stream clients, the loop's overruns, request failures, and every
//! recorded run's manifest checked against its CSV (rows, first and last sequence numbers, no
//! gap, checksum). Exits 1 if RSS grew more than 1 MB after warm-up, a fault latched, or a
//! manifest is not true.

#[path = "support/mod.rs"]
mod support;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;
use support::{
    PAPER_CIRCLE, VIEWER, get_bytes, http, json, operator_post, start_server_with, take_lease,
};

/// Whether `SOAK_SKIP` (a comma-separated list: circles, streams, snapshots, downloads,
/// requests) leaves `part` out — for finding what a growth comes from.
fn skipped(part: &str) -> bool {
    std::env::var("SOAK_SKIP").is_ok_and(|s| s.split(',').any(|p| p.trim() == part))
}

/// Resident memory of `pid` [bytes].
fn rss_bytes(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

#[derive(Default)]
struct Counters {
    frames: AtomicU64,
    lost_frames: AtomicU64,
    reconnects: AtomicU64,
    requests: AtomicU64,
    failed: AtomicU64,
    snapshots: AtomicU64,
    downloads: AtomicU64,
    downloaded_bytes: AtomicU64,
}

fn count(c: &AtomicU64, n: u64) {
    c.fetch_add(n, Ordering::Relaxed);
}

/// A stream client at 50 Hz until `until`, reconnecting if cut; counts frames and what the
/// server reports it dropped for this client or lost from the ring.
async fn stream_client(addr: String, until: Instant, counters: Arc<Counters>) {
    while Instant::now() < until {
        let url = format!("ws://{addr}/api/stream?token={VIEWER}&rate_hz=50");
        let Ok((mut ws, _)) = tokio_tungstenite::connect_async(url).await else {
            count(&counters.reconnects, 1);
            tokio::time::sleep(Duration::from_millis(500)).await;
            continue;
        };
        let mut last = (0u64, 0u64);
        while Instant::now() < until {
            match tokio::time::timeout(Duration::from_secs(2), ws.next()).await {
                Ok(Some(Ok(m))) => {
                    let Ok(text) = m.to_text() else { continue };
                    let v: Value = serde_json::from_str(text).unwrap_or(Value::Null);
                    if v["type"] == "state" {
                        count(&counters.frames, 1);
                        last = (
                            v["dropped"].as_u64().unwrap_or(0),
                            v["lost"].as_u64().unwrap_or(0),
                        );
                    }
                }
                Ok(_) => {
                    count(&counters.reconnects, 1);
                    break;
                }
                Err(_) => {}
            }
        }
        count(&counters.lost_frames, last.0 + last.1);
    }
}

/// Circles back to back until `until`: each one loaded and started as soon as the last has
/// ended (a fault or e-stop is reset and counted by the server's fault counters).
async fn circles(addr: String, until: Instant) {
    let lease = take_lease(&addr).await;
    operator_post(&addr, &lease, "/api/motion/enable", "").await;
    while Instant::now() < until {
        let state = json(&http(&addr, "GET", "/api/state", VIEWER, None, "").await.1);
        match state["mode"].as_str() {
            Some("enabled") => {
                operator_post(&addr, &lease, "/api/trajectory", PAPER_CIRCLE).await;
                operator_post(&addr, &lease, "/api/motion/start", "").await;
            }
            Some("fault") | Some("estop") | Some("disabled") => {
                operator_post(&addr, &lease, "/api/motion/reset", "").await;
                operator_post(&addr, &lease, "/api/motion/enable", "").await;
            }
            _ => {}
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    operator_post(&addr, &lease, "/api/motion/stop", "").await;
}

/// One request; counted, a status of 500 or more (or none) as a failure.
async fn request(addr: &str, method: &str, path: &str, body: &str, counters: &Counters) -> String {
    let (status, text) = http(addr, method, path, VIEWER, None, body).await;
    count(&counters.requests, 1);
    if status == 0 || status >= 500 {
        count(&counters.failed, 1);
        eprintln!("soak: {method} {path} answered {status}");
    }
    text
}

async fn request_mix(addr: String, until: Instant, counters: Arc<Counters>) {
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut k = 0u64;
    while Instant::now() < until {
        tick.tick().await;
        k += 1;
        let (method, path, body) = match k % 20 {
            0 => (
                "POST",
                "/api/trajectory?dry_run=true",
                r#"{"kind":"paper-line"}"#,
            ),
            1..=8 => ("GET", "/api/state", ""),
            9 | 10 => ("GET", "/api/robot", ""),
            11 | 12 => ("GET", "/api/controller", ""),
            13 | 14 => ("GET", "/api/runs?limit=10", ""),
            _ => ("GET", "/metrics", ""),
        };
        request(&addr, method, path, body, &counters).await;
        if k.is_multiple_of(50) && !skipped("snapshots") {
            let (status, _) =
                get_bytes(&addr, "/api/snapshot.png?width=400&height=400", VIEWER).await;
            count(&counters.requests, 1);
            if status == 200 {
                count(&counters.snapshots, 1);
            } else {
                count(&counters.failed, 1);
                eprintln!("soak: a snapshot answered {status}");
            }
        }
        if k.is_multiple_of(150) && !skipped("downloads") {
            let runs = json(&request(&addr, "GET", "/api/runs?limit=5", "", &counters).await);
            let complete = runs["runs"]
                .as_array()
                .and_then(|r| r.iter().find(|m| m["status"] == "complete"))
                .and_then(|m| m["id"].as_str().map(str::to_string));
            if let Some(id) = complete {
                let path = format!("/api/runs/{id}/samples.csv");
                let (status, bytes) = get_bytes(&addr, &path, VIEWER).await;
                count(&counters.requests, 1);
                if status == 200 {
                    count(&counters.downloads, 1);
                    count(&counters.downloaded_bytes, bytes as u64);
                } else {
                    count(&counters.failed, 1);
                    eprintln!("soak: a download answered {status}");
                }
            }
        }
    }
}

/// The manifest's checksum of `bytes` (the recorder's own FNV-1a).
fn fnv1a64(bytes: &[u8]) -> String {
    let mut hash = trident::recording::Fnv1a::default();
    hash.update(bytes);
    hash.hex()
}

/// Runs checked so far: each run's manifest against its CSV, once it has closed (the server
/// prunes old runs, so they are checked while they are on disk).
#[derive(Default)]
struct Checker {
    seen: std::collections::HashSet<String>,
    checked: usize,
    wrong: Vec<String>,
}

impl Checker {
    /// Check the runs in `runs_dir` not checked yet; with `all`, those still `recording` too.
    fn scan(&mut self, runs_dir: &std::path::Path, all: bool) {
        for entry in std::fs::read_dir(runs_dir).into_iter().flatten().flatten() {
            let id = entry.file_name().to_string_lossy().to_string();
            if self.seen.contains(&id) {
                continue;
            }
            let Ok(text) = std::fs::read_to_string(entry.path().join("manifest.json")) else {
                continue;
            };
            let m: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
            if m["status"] == "recording" && !all {
                continue;
            }
            self.seen.insert(id.clone());
            if let Some(problem) = check_run(&entry.path(), &m) {
                self.wrong.push(format!("{id}: {problem}"));
            }
            self.checked += 1;
        }
    }
}

/// What is wrong with a closed run's manifest `m`, measured against its CSV.
fn check_run(dir: &std::path::Path, m: &Value) -> Option<String> {
    let csv = std::fs::read(dir.join("samples.csv")).unwrap_or_default();
    let body = String::from_utf8_lossy(&csv);
    let seqs: Vec<u64> = body
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .collect();
    let mut problems = Vec::new();
    if m["status"] != "complete" {
        problems.push(format!("status {}", m["status"]));
    }
    if m["samples"].as_u64() != Some(seqs.len() as u64) {
        problems.push(format!("samples {} but {} rows", m["samples"], seqs.len()));
    }
    if m["first_seq"].as_u64() != seqs.first().copied()
        || m["last_seq"].as_u64() != seqs.last().copied()
    {
        problems.push("first/last seq differ from the rows".into());
    }
    if !seqs.windows(2).all(|w| w[1] == w[0] + 1) {
        problems.push("a gap in the rows".into());
    }
    if m["dropped_samples"].as_u64() != Some(0) {
        problems.push(format!("{} dropped samples", m["dropped_samples"]));
    }
    if m["checksum_fnv1a64"].as_str() != Some(fnv1a64(&csv).as_str()) {
        problems.push("checksum differs".into());
    }
    if problems.is_empty() {
        return None;
    }
    Some(problems.join(", "))
}

#[tokio::main]
async fn main() {
    let minutes: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(30.0);
    let bin = std::env::var("TRIDENT_BIN").unwrap_or_else(|_| "target/release/trident".into());
    // A long-running deployment bounds its runs directory; the run index (and so the memory)
    // is proportional to the runs kept.
    let max_runs: usize = std::env::var("SOAK_MAX_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    // The loop as a deployment runs it: SCHED_FIFO 80 (`--no-fifo` for the normal scheduler).
    let fifo = !std::env::args().any(|a| a == "--no-fifo");
    let server = start_server_with(
        &bin,
        fifo,
        &format!(
            "[http]\nrate_limit_per_s = 1000.0\nrate_limit_burst = 1000.0\n[lease]\nttl_s = 36000.0\n[recorder]\nmax_runs = {max_runs}\n"
        ),
    );
    let pid = server.child.id();
    let addr = server.addr.clone();
    let total = Duration::from_secs_f64(minutes * 60.0);
    // Warm-up: until the bounded parts are full (the run index holds max_runs after ~3 min
    // of back-to-back circles) — a sixth of the soak, at most 5 min.
    let warm_up = (total / 6).min(Duration::from_secs(300));
    let started = Instant::now();
    let until = started + total;
    eprintln!("soak: {minutes} min on {addr}; warm-up {warm_up:?}");
    let counters = Arc::new(Counters::default());
    let mut tasks = Vec::new();
    if !skipped("circles") {
        tasks.push(tokio::spawn(circles(addr.clone(), until)));
    }
    if !skipped("requests") {
        tasks.push(tokio::spawn(request_mix(
            addr.clone(),
            until,
            counters.clone(),
        )));
    }
    for _ in 0..if skipped("streams") { 0 } else { 20 } {
        tasks.push(tokio::spawn(stream_client(
            addr.clone(),
            until,
            counters.clone(),
        )));
    }
    let runs_dir = server.dir.path().join("runs");
    let mut checker = Checker::default();
    let mut rss = Vec::new();
    while Instant::now() < until {
        rss.push((started.elapsed(), rss_bytes(pid)));
        checker.scan(&runs_dir, false);
        tokio::time::sleep(Duration::from_secs(5)).await;
    }
    for t in tasks {
        let _ = t.await;
    }
    let end_rss = rss_bytes(pid);
    let warm_rss = rss
        .iter()
        .find(|(t, _)| *t >= warm_up)
        .map_or(end_rss, |r| r.1);
    let peak_rss = rss.iter().map(|r| r.1).max().unwrap_or(end_rss);
    let state = json(&http(&addr, "GET", "/api/state", VIEWER, None, "").await.1);
    let metrics = http(&addr, "GET", "/metrics", VIEWER, None, "").await.1;
    let fault_lines: Vec<(String, f64)> = metrics
        .lines()
        .filter(|l| l.starts_with("trident_faults_total{"))
        .filter_map(|l| {
            let (name, n) = l.rsplit_once(' ')?;
            Some((name.to_string(), n.parse::<f64>().ok()?))
        })
        .filter(|(_, n)| *n > 0.0)
        .collect();
    let faults: f64 = fault_lines.iter().map(|f| f.1).sum();
    // Let the last run close, then stop the server and check every run.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let mut server = server;
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let _ = server.child.wait();
    checker.scan(&runs_dir, true);
    let (checked, wrong) = (checker.checked, checker.wrong);
    let growth_mb = (end_rss as f64 - warm_rss as f64) / 1e6;
    let c = &counters;
    let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
    println!(
        "soak: {minutes} min ({bin}), recorder.max_runs = {max_runs}, loop {}",
        if fifo {
            "SCHED_FIFO 80"
        } else {
            "normal scheduler"
        }
    );
    println!(
        "  RSS after warm-up {:.1} MB, at the end {:.1} MB (growth {growth_mb:+.2} MB), peak {:.1} MB",
        warm_rss as f64 / 1e6,
        end_rss as f64 / 1e6,
        peak_rss as f64 / 1e6
    );
    let at = |f: f64| {
        let t = warm_up + (total - warm_up).mul_f64(f);
        rss.iter()
            .find(|(when, _)| *when >= t)
            .map_or(end_rss, |r| r.1) as f64
            / 1e6
    };
    println!(
        "  RSS after warm-up at 25 / 50 / 75 % of the rest: {:.1} / {:.1} / {:.1} MB",
        at(0.25),
        at(0.5),
        at(0.75)
    );
    println!("  faults latched: {faults} {fault_lines:?}");
    println!(
        "  loop: {} cycles, {} overruns, period error p99 {} µs, max {} µs",
        state["loop"]["cycles"],
        state["loop"]["overruns"],
        state["loop"]["period_error_us"]["p99"],
        state["loop"]["period_error_us"]["max"]
    );
    println!(
        "  stream: {} frames to 20 clients, {} lost (dropped for slow clients or overwritten), {} reconnects",
        load(&c.frames),
        load(&c.lost_frames),
        load(&c.reconnects)
    );
    println!(
        "  requests: {} ({} failed), {} snapshots, {} downloads ({:.1} MB)",
        load(&c.requests),
        load(&c.failed),
        load(&c.snapshots),
        load(&c.downloads),
        load(&c.downloaded_bytes) as f64 / 1e6
    );
    println!(
        "  runs: {checked} recorded, {} with a manifest not true to its CSV",
        wrong.len()
    );
    for w in &wrong {
        println!("    {w}");
    }
    let ok = growth_mb <= 1.0 && faults == 0.0 && wrong.is_empty() && load(&c.failed) == 0;
    println!("  {}", if ok { "PASS" } else { "FAIL" });
    std::process::exit(if ok { 0 } else { 1 });
}
