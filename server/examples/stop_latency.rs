//! How long an e-stop takes to be answered by `trident serve`, idle and under the loads of
//! issue 14: eight worst-case previews from a viewer with a request flood, and 200 slowloris
//! connections with a flood of silent ones past the connection cap.
//!
//! ```sh
//! cargo build --release -p trident --example stop_latency
//! target/release/examples/stop_latency [TRIALS] [--bin PATH]
//! ```
//! `--bin` measures another build (e.g. an older one, for comparison; default
//! `target/release/trident`). Prints per phase the median, 90th percentile and largest answer
//! time. (That the e-stop's row is within two cycles of its arrival is a test's:
//! `regression_a_viewer_cannot_delay_the_estop`.) A benchmark, not a test: these VMs stall at times.

use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const CIRCLE: &str =
    r#"{"kind":"circle","center":[0.29,0.25],"start":[0.29,0.31],"speed":0.5,"turns":50}"#;
const WORST: &str =
    r#"{"kind":"line","from":[0.29,0.25],"to":[0.29,0.30],"vmax":8.5e-5,"amax":1.0,"jmax":10.0}"#;

#[path = "support/mod.rs"]
mod support;

use support::{OPERATOR, Server, VIEWER};

fn start(bin: &str) -> Server {
    support::start_server_with(
        bin,
        false,
        "[http]\nrate_limit_per_s = 100000.0\nrate_limit_burst = 100000.0\n[lease]\nttl_s = 3600.0\n",
    )
}

/// Where `server` listens.
fn addr(server: &Server) -> SocketAddr {
    server.addr.parse().expect("a socket address")
}

fn connect_from(from: IpAddr, addr: SocketAddr) -> TcpStream {
    let socket =
        socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).expect("socket");
    socket.bind(&SocketAddr::new(from, 0).into()).expect("bind");
    socket.connect(&addr.into()).expect("connect");
    socket.into()
}

fn request(
    from: IpAddr,
    addr: SocketAddr,
    token: &str,
    lease: &str,
    line: &str,
    body: &str,
) -> (u16, String) {
    let Ok(mut s) = std::panic::catch_unwind(|| connect_from(from, addr)) else {
        return (0, String::new());
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(60)));
    let lease = if lease.is_empty() {
        String::new()
    } else {
        format!("X-Lease-Id: {lease}\r\n")
    };
    let text = format!(
        "{line} HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {token}\r\n{lease}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    if s.write_all(text.as_bytes()).is_err() {
        return (0, String::new());
    }
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    let status = out
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = out.split_once("\r\n\r\n").map_or("", |b| b.1).to_string();
    (status, body)
}

fn ip(last: u8) -> IpAddr {
    IpAddr::from([127, 0, 0, last])
}

fn lease(server: &Server) -> String {
    let (_, body) = request(ip(1), addr(server), OPERATOR, "", "POST /api/lease", "{}");
    let start = body.find('{').unwrap();
    let v: serde_json::Value = serde_json::from_str(&body[start..]).unwrap();
    v["lease_id"].as_str().unwrap().to_string()
}

fn run_circle(server: &Server, lease: &str) {
    for (line, body) in [
        ("POST /api/motion/reset", ""),
        ("POST /api/motion/enable", ""),
        ("POST /api/trajectory", CIRCLE),
        ("POST /api/motion/start", ""),
    ] {
        let (status, answer) = request(ip(1), addr(server), OPERATOR, lease, line, body);
        if line.ends_with("enable") {
            std::thread::sleep(Duration::from_millis(100));
        }
        assert!(
            status == 200 || line.ends_with("reset"),
            "{line}: {status} {answer}"
        );
    }
    std::thread::sleep(Duration::from_millis(200));
}

/// A load running until dropped.
struct Load {
    running: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    _held: Vec<TcpStream>,
}

impl Drop for Load {
    fn drop(&mut self) {
        self.running.store(false, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn previews(addr: SocketAddr) -> Load {
    let running = Arc::new(AtomicBool::new(true));
    let mut threads = Vec::new();
    for i in 0..10 {
        let running = running.clone();
        threads.push(std::thread::spawn(move || {
            while running.load(Ordering::Relaxed) {
                if i < 8 {
                    request(
                        ip(1),
                        addr,
                        VIEWER,
                        "",
                        "POST /api/trajectory?dry_run=true",
                        WORST,
                    );
                } else {
                    request(ip(3), addr, VIEWER, "", "GET /api/state", "");
                }
            }
        }));
    }
    std::thread::sleep(Duration::from_millis(500));
    Load {
        running,
        threads,
        _held: Vec::new(),
    }
}

fn connections(addr: SocketAddr) -> Load {
    let mut held = Vec::new();
    for _ in 0..200 {
        let mut s = connect_from(ip(1), addr);
        let _ = s.write_all(b"GET /api/state HTTP/1.1\r\nHost: localhost\r\nX-Slow: ");
        held.push(s);
    }
    for k in 0..1000 {
        held.push(connect_from(ip(10 + (k / 200) as u8), addr));
    }
    std::thread::sleep(Duration::from_millis(300));
    Load {
        running: Arc::new(AtomicBool::new(false)),
        threads: Vec::new(),
        _held: held,
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let trials: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(10);
    let bin = args
        .iter()
        .position(|a| a == "--bin")
        .and_then(|i| args.get(i + 1).cloned())
        .unwrap_or_else(|| "target/release/trident".into());
    println!("e-stop answer time over {trials} trials per phase ({bin})");
    println!(
        "{:<44} {:>10} {:>10} {:>10}",
        "phase", "median ms", "p90 ms", "max ms"
    );
    for phase in [
        "idle",
        "8 worst-case previews + flood",
        "slowloris + connection flood",
    ] {
        let server = start(&bin);
        let id = lease(&server);
        let mut times = Vec::new();
        for _ in 0..trials {
            run_circle(&server, &id);
            let load = match phase {
                "idle" => None,
                p if p.starts_with('8') => Some(previews(addr(&server))),
                _ => Some(connections(addr(&server))),
            };
            let started = Instant::now();
            let (status, body) = request(
                ip(2),
                addr(&server),
                VIEWER,
                "",
                "POST /api/motion/estop",
                "",
            );
            let took = started.elapsed().as_secs_f64() * 1e3;
            drop(load);
            if status != 200 {
                println!("  e-stop answered {status} after {took:.1} ms");
                continue;
            }
            times.push(took);
            let _ = body;
        }
        times.sort_by(f64::total_cmp);
        if times.is_empty() {
            println!("{phase:<44} no e-stop answered");
            continue;
        }
        println!(
            "{phase:<44} {:>10.1} {:>10.1} {:>10.1}",
            percentile(&times, 0.5),
            percentile(&times, 0.9),
            times[times.len() - 1]
        );
    }
}
