//! Load benchmark of `trident serve`: the loop's timing with and without 50 WebSocket viewers
//! at 50 Hz plus 200 REST requests/s, while the robot runs the paper's circle over and over.
//!
//! ```sh
//! cargo build --release -p trident && cargo run --release -p trident --example load -- [SECONDS] [--fifo]
//! ```
//! `--fifo` runs the servers' loop thread under SCHED_FIFO (priority 80) with a 0 µs CPU latency
//! request — the configuration for a machine that also serves viewers.
//! Each phase starts a fresh server process (so its loop statistics cover that phase only),
//! drives circles through the API, and reports the loop's period error, end-to-end latency from
//! a sample's cycle to the viewer (both on this machine's CLOCK_MONOTONIC), REST latency, and
//! the server's CPU time.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;
use tokio::sync::Mutex;

#[path = "support/mod.rs"]
mod support;

use support::{VIEWER, cpu_s, drive_circles, http, json, monotonic_ns, start_server};

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

struct Phase {
    loop_stats: Value,
    cpu_percent: f64,
    frame_latency_ms: Vec<f64>,
    frames: u64,
    dropped: u64,
    rest_latency_ms: Vec<f64>,
    rest_errors: u64,
}

/// 50 viewers at 50 Hz, each recording its frames' latency.
fn spawn_viewers(
    addr: &str,
    until: Instant,
    latencies: &Arc<Mutex<Vec<f64>>>,
    frames: &Arc<AtomicU64>,
    dropped: &Arc<AtomicU64>,
) -> Vec<tokio::task::JoinHandle<()>> {
    (0..50)
        .map(|_| {
            let (addr, latencies, frames, dropped) = (
                addr.to_string(),
                latencies.clone(),
                frames.clone(),
                dropped.clone(),
            );
            tokio::spawn(async move {
                let url = format!("ws://{addr}/api/stream?token={VIEWER}&rate_hz=50");
                let Ok((mut ws, _)) = tokio_tungstenite::connect_async(url).await else {
                    return;
                };
                let mut mine = Vec::new();
                let mut last_dropped = 0;
                while Instant::now() < until {
                    let Ok(Some(Ok(m))) =
                        tokio::time::timeout(Duration::from_secs(1), ws.next()).await
                    else {
                        continue;
                    };
                    let Ok(text) = m.to_text() else { continue };
                    let v: Value = serde_json::from_str(text).unwrap_or(Value::Null);
                    if v["type"] == "state" {
                        if let Some(ts) = v["timestamp_ns"].as_u64() {
                            mine.push(monotonic_ns().saturating_sub(ts) as f64 / 1e6);
                        }
                        frames.fetch_add(1, Ordering::Relaxed);
                        last_dropped = v["dropped"].as_u64().unwrap_or(0);
                    }
                }
                dropped.fetch_add(last_dropped, Ordering::Relaxed);
                latencies.lock().await.extend(mine);
            })
        })
        .collect()
}

/// 200 GET requests per second, each timed.
fn spawn_rest(
    addr: &str,
    until: Instant,
    rest: &Arc<Mutex<Vec<f64>>>,
    errors: &Arc<AtomicU64>,
) -> tokio::task::JoinHandle<()> {
    let (addr, rest, errors) = (addr.to_string(), rest.clone(), errors.clone());
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(5));
        let mut inflight = Vec::new();
        let mut k = 0u64;
        while Instant::now() < until {
            tick.tick().await;
            k += 1;
            let (addr, rest, errors) = (addr.clone(), rest.clone(), errors.clone());
            let path = if k.is_multiple_of(4) {
                "/api/controller"
            } else {
                "/api/state"
            };
            inflight.push(tokio::spawn(async move {
                let start = Instant::now();
                let (status, _) = http(&addr, "GET", path, VIEWER, None, "").await;
                if status == 200 {
                    rest.lock().await.push(start.elapsed().as_secs_f64() * 1e3);
                } else {
                    errors.fetch_add(1, Ordering::Relaxed);
                }
            }));
        }
        for t in inflight {
            let _ = t.await;
        }
    })
}

async fn phase(bin: &str, seconds: f64, load: bool, fifo: bool) -> Phase {
    let server = start_server(bin, fifo);
    let addr = server.addr.clone();
    let pid = server.child.id();
    let cpu0 = cpu_s(pid);
    let t0 = Instant::now();
    let until = t0 + Duration::from_secs_f64(seconds);
    let driver = tokio::spawn(drive_circles(addr.clone(), until));
    let latencies = Arc::new(Mutex::new(Vec::new()));
    let rest = Arc::new(Mutex::new(Vec::new()));
    let frames = Arc::new(AtomicU64::new(0));
    let dropped = Arc::new(AtomicU64::new(0));
    let rest_errors = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    if load {
        tasks = spawn_viewers(&addr, until, &latencies, &frames, &dropped);
        tasks.push(spawn_rest(&addr, until, &rest, &rest_errors));
    }
    let _ = driver.await;
    for t in tasks {
        let _ = t.await;
    }
    let (_, body) = http(&addr, "GET", "/api/state", VIEWER, None, "").await;
    let loop_stats = json(&body)["loop"].clone();
    let cpu_percent = (cpu_s(pid) - cpu0) / t0.elapsed().as_secs_f64() * 100.0;
    let mut frame_latency_ms = latencies.lock().await.clone();
    frame_latency_ms.sort_by(f64::total_cmp);
    let mut rest_latency_ms = rest.lock().await.clone();
    rest_latency_ms.sort_by(f64::total_cmp);
    Phase {
        loop_stats,
        cpu_percent,
        frame_latency_ms,
        frames: frames.load(Ordering::Relaxed),
        dropped: dropped.load(Ordering::Relaxed),
        rest_latency_ms,
        rest_errors: rest_errors.load(Ordering::Relaxed),
    }
}

#[tokio::main]
async fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let fifo = args.iter().any(|a| a == "--fifo");
    let seconds: f64 = args.iter().find_map(|a| a.parse().ok()).unwrap_or(60.0);
    let bin = std::env::var("TRIDENT_BIN").unwrap_or_else(|_| "target/release/trident".into());
    eprintln!(
        "load: {seconds} s without load, then {seconds} s with 50 viewers at 50 Hz + 200 REST requests/s"
    );
    let idle = phase(&bin, seconds, false, fifo).await;
    let loaded = phase(&bin, seconds, true, fifo).await;
    println!(
        "loop thread: {}\n",
        if fifo {
            "SCHED_FIFO 80, CPU latency request 0 µs"
        } else {
            "normal scheduler"
        }
    );
    let pe = |p: &Phase, key: &str| {
        p.loop_stats["period_error_us"][key]
            .as_f64()
            .unwrap_or(f64::NAN)
    };
    println!("| | no load | load |");
    println!("| --- | ---: | ---: |");
    for (name, key) in [
        ("p50", "p50"),
        ("p99", "p99"),
        ("p99.9", "p999"),
        ("max", "max"),
    ] {
        println!(
            "| loop period error {name} [µs] | {:.0} | {:.0} |",
            pe(&idle, key),
            pe(&loaded, key)
        );
    }
    println!(
        "| loop cycles / overruns | {} / {} | {} / {} |",
        idle.loop_stats["cycles"],
        idle.loop_stats["overruns"],
        loaded.loop_stats["cycles"],
        loaded.loop_stats["overruns"]
    );
    println!(
        "| server CPU [% of one core] | {:.0} | {:.0} |",
        idle.cpu_percent, loaded.cpu_percent
    );
    let l = &loaded.frame_latency_ms;
    println!(
        "| sample → viewer latency p50 / p99 [ms] | — | {:.2} / {:.2} |",
        quantile(l, 0.5),
        quantile(l, 0.99)
    );
    println!(
        "| frames received / dropped | — | {} / {} |",
        loaded.frames, loaded.dropped
    );
    let r = &loaded.rest_latency_ms;
    println!(
        "| REST p50 / p99 [ms] (ok / failed) | — | {:.2} / {:.2} ({} / {}) |",
        quantile(r, 0.5),
        quantile(r, 0.99),
        r.len(),
        loaded.rest_errors
    );
    println!(
        "\nloop p99.9 with load / without: {:.2} (goal ≤ 1.1); sample → viewer p99 goal < 20 ms",
        pe(&loaded, "p999") / pe(&idle, "p999")
    );
}
