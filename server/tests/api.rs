//! The web API in-process (`app(state)` with `oneshot`) and over a real socket on port 0,
//! against the real loop thread on the simulated robot.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use serde_json::{Value, json};
use tower::ServiceExt;
use trident::api::access::Tokens;
use trident::api::{self, AppState, SharedState};
use trident::config::ServerConfig;
use trident::station::{Station, StationOptions};
use trident_control::{ControllerGains, PlantConfig, RobotDescription};

const OPERATOR: &str = "operator-secret";
const VIEWER: &str = "viewer-secret";

struct Server {
    state: SharedState,
    station: Arc<Station>,
    _dir: tempfile::TempDir,
    _shutdown: tokio::sync::watch::Sender<bool>,
}

impl Drop for Server {
    fn drop(&mut self) {
        self.station.stop();
    }
}

fn server_with(config: ServerConfig) -> Server {
    server_with_snapshots(config, Default::default())
}

fn server_with_snapshots(
    config: ServerConfig,
    snapshots: trident::api::snapshot::Snapshots,
) -> Server {
    server_with_tokens(config, snapshots, OPERATOR)
}

fn server_with_tokens(
    config: ServerConfig,
    snapshots: trident::api::snapshot::Snapshots,
    operator_token: &str,
) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    server_in(config, snapshots, operator_token, dir, runs)
}

/// A server recording into `runs` (a second server on the same folder is a restart).
fn server_on(runs: &std::path::Path) -> Server {
    server_in(
        ServerConfig::default(),
        Default::default(),
        OPERATOR,
        tempfile::tempdir().unwrap(),
        runs.to_path_buf(),
    )
}

fn server_in(
    mut config: ServerConfig,
    snapshots: trident::api::snapshot::Snapshots,
    operator_token: &str,
    dir: tempfile::TempDir,
    runs: std::path::PathBuf,
) -> Server {
    config.runs_dir = runs;
    // These loops run without real-time priority on shared CI machines, whose stalls of up to
    // 100 ms would trip the default watchdog of three periods; its own tests are in the
    // runtime's tests and the e2e suite.
    config.drive.sim_watchdog_periods = 500;
    // Several loops run in this one test process, each of which would lock the whole
    // process's memory and take SCHED_FIFO: they would wait on each other's page population
    // and crowd each other off the two CPUs. The server has one loop per process.
    config.runtime.realtime = config.runtime.realtime.without_realtime();
    config.recorder.flush_interval_s = 0.2;
    config.foxglove.off = true;
    let station = Arc::new(
        Station::start(
            config,
            StationOptions {
                record: true,
                recorded_configuration: json!({}),
                gains: Some(ControllerGains::NCT_PAPER_1),
                work: None,
                plant: Some(PlantConfig::preset("paper").unwrap()),
                robot: Some(RobotDescription::default_robot()),
            },
        )
        .unwrap(),
    );
    let (shutdown_tx, shutdown_rx) = tokio::sync::watch::channel(false);
    let mut state = AppState::new(
        station.clone(),
        Tokens {
            operator: operator_token.into(),
            viewer: VIEWER.into(),
        },
        None,
        shutdown_rx,
    );
    state.snapshots = snapshots;
    Server {
        state: Arc::new(state),
        station,
        _dir: dir,
        _shutdown: shutdown_tx,
    }
}

fn server() -> Server {
    server_with(ServerConfig::default())
}

/// One request through the router.
async fn call(
    s: &Server,
    method: &str,
    uri: &str,
    token: Option<&str>,
    lease: Option<&str>,
    body: Option<&str>,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    if let Some(l) = lease {
        req = req.header("x-lease-id", l);
    }
    let req = match body {
        Some(b) => req
            .header("content-type", "application/json")
            .body(Body::from(b.to_string())),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let response = api::app(s.state.clone()).oneshot(req).await.unwrap();
    let status = response.status();
    let bytes = response.into_body().collect().await.unwrap().to_bytes();
    let value = serde_json::from_slice(&bytes)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&bytes).into_owned()));
    (status, value)
}

/// One request through the router as the operator holding `lease`.
async fn operate(
    s: &Server,
    lease: &str,
    method: &str,
    uri: &str,
    body: Option<&str>,
) -> (StatusCode, Value) {
    call(s, method, uri, Some(OPERATOR), Some(lease), body).await
}

/// `GET uri` as a viewer.
async fn view(s: &Server, uri: &str) -> (StatusCode, Value) {
    call(s, "GET", uri, Some(VIEWER), None, None).await
}

/// Load `trajectory` as the operator holding `lease`.
async fn load(s: &Server, lease: &str, trajectory: &str) -> (StatusCode, Value) {
    operate(s, lease, "POST", "/api/trajectory", Some(trajectory)).await
}

async fn lease(s: &Server) -> String {
    let (status, body) = call(
        s,
        "POST",
        "/api/lease",
        Some(OPERATOR),
        None,
        Some(r#"{"holder":"test"}"#),
    )
    .await;
    assert_eq!(status, 200, "{body}");
    body["lease_id"].as_str().unwrap().to_string()
}

/// Load `trajectory` and start it; returns once the loop is running.
async fn load_and_start(s: &Server, lease: &str, trajectory: &str) {
    let (st, body) = load(s, lease, trajectory).await;
    assert_eq!(st, 200, "{body}");
    let (st, body) = operate(s, lease, "POST", "/api/motion/start", None).await;
    assert_eq!(st, 200, "{body}");
    wait_mode(s, "running", Duration::from_secs(1)).await;
}

/// Take the lease and enable; returns the lease id.
async fn enabled_with_lease(s: &Server) -> String {
    let id = lease(s).await;
    let (st, body) = operate(s, &id, "POST", "/api/motion/enable", None).await;
    assert_eq!(st, 200, "{body}");
    wait_mode(s, "enabled", Duration::from_secs(1)).await;
    id
}

async fn wait_mode(s: &Server, mode: &str, within: Duration) {
    let start = std::time::Instant::now();
    loop {
        let (_, state) = view(s, "/api/state").await;
        if state["mode"] == mode {
            return;
        }
        assert!(
            start.elapsed() < within,
            "mode {} after {within:?}, wanted {mode}",
            state["mode"]
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_answers_its_happy_path() {
    let s = server();
    let (st, health) = call(&s, "GET", "/healthz", None, None, None).await;
    assert_eq!(
        (st, health["status"].as_str()),
        (StatusCode::OK, Some("ok"))
    );
    let (st, state) = view(&s, "/api/state").await;
    assert_eq!(st, 200);
    assert_eq!(state["mode"], "disabled");
    assert!(state["loop"]["cycles"].as_u64().is_some());
    let (st, robot) = view(&s, "/api/robot").await;
    assert_eq!(st, 200);
    assert_eq!(robot["chains"].as_array().unwrap().len(), 3);
    assert!(robot["workspace_outline_m"].as_array().unwrap().len() > 100);
    let (st, controller) = view(&s, "/api/controller").await;
    assert_eq!(st, 200);
    assert_eq!(
        (controller["kind"].as_str(), controller["version"].as_u64()),
        (Some("nct"), Some(1))
    );
    assert_eq!(controller["kinds"].as_array().unwrap().len(), 5);
    let (st, doc) = view(&s, "/api/openapi.json").await;
    assert_eq!(st, 200);
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    assert!(doc["paths"]["/api/trajectory"]["post"].is_object());

    let id = enabled_with_lease(&s).await;
    let (st, preview) = call(
        &s,
        "POST",
        "/api/trajectory?dry_run=true",
        Some(VIEWER),
        None,
        Some(r#"{"kind":"paper-circle"}"#),
    )
    .await;
    assert_eq!(st, 200, "{preview}");
    assert!(preview["points_m"].as_array().unwrap().len() > 50);
    assert!(preview["peak_torque_nm"][0].as_f64().unwrap() > 1.0);
    assert!(preview["approach_m"].as_f64().unwrap() > 0.05);
    let (st, loaded) = load(&s, &id, r#"{"kind":"paper-circle"}"#).await;
    assert_eq!(st, 200, "{loaded}");
    assert_eq!(loaded["version"], 1);
    let (st, _) = operate(
        &s,
        &id,
        "PUT",
        "/api/controller",
        Some(r#"{"kind":"ct","gains":{"klp":20000,"kld":150}}"#),
    )
    .await;
    assert_eq!(st, 200);
    let (st, _) = operate(&s, &id, "POST", "/api/motion/start", None).await;
    assert_eq!(st, 200);
    wait_mode(&s, "running", Duration::from_secs(1)).await;
    tokio::time::sleep(Duration::from_millis(900)).await;
    let (st, _) = call(&s, "POST", "/api/motion/stop", Some(VIEWER), None, None).await;
    assert_eq!(st, 200);
    wait_mode(&s, "enabled", Duration::from_secs(2)).await;
    let (st, _) = operate(
        &s,
        &id,
        "POST",
        "/api/jog",
        Some(r#"{"velocity":[0.02,0]}"#),
    )
    .await;
    assert_eq!(st, 200);
    wait_mode(&s, "enabled", Duration::from_secs(2)).await;

    // The run was recorded.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (st, runs) = view(&s, "/api/runs").await;
    assert_eq!(st, 200);
    let runs = runs["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let run_id = runs[0]["id"].as_str().unwrap();
    assert_eq!(runs[0]["status"], "complete");
    assert!(runs[0]["summary"]["rms_error_m"][0].as_f64().unwrap() > 0.0);
    let (st, manifest) = view(&s, &format!("/api/runs/{run_id}")).await;
    assert_eq!(st, 200);
    assert_eq!(manifest["gains"]["2"]["kind"], "ct", "{manifest}");
    assert_eq!(manifest["trajectories"]["1"]["kind"], "paper-circle");
    let (st, csv) = view(&s, &format!("/api/runs/{run_id}/samples.csv")).await;
    assert_eq!(st, 200);
    let csv = csv.as_str().unwrap();
    // Streamed from the file: byte for byte its complete lines.
    let on_disk =
        std::fs::read_to_string(s.state.station.runs.samples_path(run_id).unwrap()).unwrap();
    assert_eq!(csv, &on_disk[..on_disk.rfind('\n').unwrap() + 1]);
    let header = csv.lines().next().unwrap();
    for column in "seq t mode xd yd x y ex ey tau1 tau2 tau3 V gains_version".split(' ') {
        assert!(
            header.split(',').any(|h| h == column),
            "{column} in {header}"
        );
    }
    assert!(csv.lines().nth(1).unwrap().contains(",running,"));
    assert_eq!(
        csv.lines().count() as u64,
        manifest["samples"].as_u64().unwrap() + 1
    );

    let (st, metrics) = view(&s, "/metrics").await;
    assert_eq!(st, 200);
    let text = metrics.as_str().unwrap();
    for name in [
        "trident_loop_period_error_seconds_bucket",
        "trident_loop_compute_seconds_count",
        "trident_loop_overruns_total",
        "trident_mode{mode=\"enabled\"} 1",
        "trident_faults_total{kind=\"following-error\"}",
        "trident_tracking_error_meters{axis=\"x\"}",
        "trident_stream_clients",
        "trident_stream_dropped_frames_total",
        "trident_http_requests_total{route=\"/api/state\",status=\"200\"}",
    ] {
        assert!(text.contains(name), "{name} missing from /metrics");
    }
    let (st, _) = operate(&s, &id, "POST", "/api/motion/disable", None).await;
    assert_eq!(st, 200);
    wait_mode(&s, "disabled", Duration::from_secs(1)).await;
    let (st, _) = operate(&s, &id, "DELETE", "/api/lease", None).await;
    assert_eq!(st, 200);
}

/// The paper's line, as a trajectory request.
const PAPER_LINE: &str = r#"{"kind":"paper-line"}"#;
/// Computed-torque gains, as a controller request.
const CT_GAINS: &str = r#"{"kind":"ct","gains":{"klp":20000,"kld":150}}"#;

/// (method, path, body, needs): 0 = any token, 1 = operator, 2 = operator with the lease,
/// 3 = any token, but the thing does not exist.
const ROUTES: [(&str, &str, Option<&str>, u8); 37] = [
    ("GET", "/metrics", None, 0),
    ("GET", "/api/openapi.json", None, 0),
    ("GET", "/api/state", None, 0),
    ("GET", "/api/alarms", None, 0),
    ("GET", "/api/events?kind=fault,reset&limit=10", None, 0),
    ("GET", "/api/events.csv", None, 0),
    ("GET", "/api/events.jsonl?q=lease", None, 0),
    ("GET", "/api/robot", None, 0),
    ("GET", "/api/connect", None, 0),
    ("GET", "/api/controller", None, 0),
    ("GET", "/api/model", None, 0),
    ("GET", "/api/runs", None, 0),
    // Runs that do not exist: 404 for a viewer, 401 without a token.
    ("GET", "/api/runs/run-0-000", None, 3),
    ("GET", "/api/runs/run-0-000/samples.csv", None, 3),
    ("POST", "/api/runs/run-0-000/replay", Some("{}"), 1),
    ("POST", "/api/trajectory?dry_run=true", Some(PAPER_LINE), 0),
    ("POST", "/api/motion/stop", None, 0),
    ("POST", "/api/motion/estop", None, 0),
    ("POST", "/api/lease", None, 1),
    ("PUT", "/api/controller", Some(CT_GAINS), 2),
    ("POST", "/api/trajectory", Some(PAPER_LINE), 2),
    ("POST", "/api/motion/enable", None, 2),
    ("POST", "/api/motion/disable", None, 2),
    ("POST", "/api/motion/start", None, 2),
    ("POST", "/api/motion/reset", None, 2),
    ("POST", "/api/jog", Some(r#"{"velocity":[0,0]}"#), 2),
    ("POST", "/api/model", Some(r#"{"version":1}"#), 2),
    ("GET", "/api/frf", None, 0),
    (
        "POST",
        "/api/frf",
        Some(r#"{"input":"reference","axis":"x"}"#),
        2,
    ),
    ("GET", "/api/captures", None, 0),
    (
        "POST",
        "/api/captures",
        Some(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":0.1}"#),
        1,
    ),
    ("GET", "/api/captures/c999", None, 3),
    ("DELETE", "/api/captures/c999", None, 1),
    ("GET", "/api/programs", None, 0),
    (
        "POST",
        "/api/programs",
        Some(r#"{"name":"p","format":"waypoints","text":"x_m,y_m\n0.28,0.25\n0.3,0.25\n"}"#),
        1,
    ),
    ("GET", "/api/programs/prog-999", None, 3),
    ("DELETE", "/api/programs/prog-999", None, 1),
];

async fn get_png(s: &Server, uri: &str) -> (StatusCode, Vec<u8>, Option<String>) {
    let req = Request::builder()
        .uri(uri)
        .header("authorization", format!("Bearer {VIEWER}"))
        .body(Body::empty())
        .unwrap();
    let response = api::app(s.state.clone()).oneshot(req).await.unwrap();
    let status = response.status();
    let kind = response
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string());
    let bytes = response
        .into_body()
        .collect()
        .await
        .unwrap()
        .to_bytes()
        .to_vec();
    (status, bytes, kind)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn snapshots_have_the_requested_size_and_bad_sizes_get_400() {
    let s = server();
    let (st, png, kind) = get_png(&s, "/api/snapshot.png?width=320&height=200").await;
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&png));
    assert_eq!(kind.as_deref(), Some("image/png"));
    let (w, h, _) = trident::render::decode_png(&png).unwrap();
    assert_eq!((w, h), (320, 200));
    let (_, png, _) = get_png(&s, "/api/snapshot.png").await;
    assert_eq!(
        trident::render::decode_png(&png).unwrap().0,
        800,
        "default 800×800"
    );
    for bad in [
        "width=0",
        "width=4097",
        "height=100000",
        "width=-5",
        "width=abc",
    ] {
        let (st, body, _) = get_png(&s, &format!("/api/snapshot.png?{bad}")).await;
        assert_eq!(st, 400, "{bad}: {}", String::from_utf8_lossy(&body));
    }
    let (st, _, _) = get_png(&s, "/api/runs/run-0-000/snapshot.png").await;
    assert_eq!(st, 404);
    // A recorded run draws its whole path.
    let id = enabled_with_lease(&s).await;
    load_and_start(&s, &id, r#"{"kind":"paper-line"}"#).await;
    wait_mode(&s, "enabled", Duration::from_secs(5)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (_, runs) = view(&s, "/api/runs").await;
    let run_id = runs["runs"][0]["id"].as_str().unwrap().to_string();
    let (st, png, _) = get_png(
        &s,
        &format!("/api/runs/{run_id}/snapshot.png?width=400&height=400"),
    )
    .await;
    assert_eq!(st, 200);
    assert_eq!(trident::render::decode_png(&png).unwrap().0, 400);
}

/// Issue 14, defect 3: a snapshot of a 100 000-row run renders (its path and trail thinned to
/// what the image shows), and a render that fails as a driver crash would (a panic on the
/// render thread) is followed by a working snapshot from a rebuilt renderer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_a_long_run_or_a_failed_render_does_not_kill_the_renderer() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    load_and_start(&s, &id, r#"{"kind":"paper-line"}"#).await;
    wait_mode(&s, "enabled", Duration::from_secs(5)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (_, runs) = view(&s, "/api/runs").await;
    let run_id = runs["runs"][0]["id"].as_str().unwrap().to_string();
    // Lengthen the run to 100 000 rows: its recorded cycles again and again, numbered on.
    let csv_path = s.state.station.runs.samples_path(&run_id).unwrap();
    let text = std::fs::read_to_string(&csv_path).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).filter(|l| !l.is_empty()).collect();
    let mut out = String::from(text.lines().next().unwrap());
    out.push('\n');
    for seq in 0..100_000usize {
        let row = rows[seq % rows.len()];
        let rest = &row[row.find(',').unwrap()..];
        out.push_str(&format!("{seq}{rest}\n"));
    }
    std::fs::write(&csv_path, out).unwrap();
    let url = format!("/api/runs/{run_id}/snapshot.png?width=800&height=800");
    let (st, png, _) = get_png(&s, &url).await;
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&png));
    assert_eq!(trident::render::decode_png(&png).unwrap().0, 800);
    assert_eq!(s.state.snapshots.renderers_built(), 1);

    s.state.snapshots.inject_failure();
    let (st, body, _) = get_png(&s, "/api/snapshot.png").await;
    assert_eq!(st, 500, "{}", String::from_utf8_lossy(&body));
    for _ in 0..2 {
        let (st, png, _) = get_png(&s, &url).await;
        assert_eq!(st, 200, "{}", String::from_utf8_lossy(&png));
    }
    assert_eq!(s.state.snapshots.renderers_built(), 2, "rebuilt once");
}

/// Snapshots eight at a time (the queue's size) while the robot runs: every one answers, the
/// render thread runs under SCHED_IDLE (so it only gets the CPU the loop does not want), and the
/// loop goes on running without a fault. How much the loop's timing moves with and without
/// snapshots is a benchmark's question (`cargo bench -p trident --bench snapshot_load`), not a
/// test's: these machines stall at times.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_snapshots_answer_and_the_loop_keeps_running() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    let long =
        r#"{"kind":"circle","center":[0.29,0.25],"start":[0.29,0.31],"speed":0.5,"turns":8}"#;
    load_and_start(&s, &id, long).await;
    let before = s.state.station.runtime.stats();
    let mut rendered = 0;
    for _ in 0..3 {
        let requests: Vec<_> = (0..trident::api::snapshot::MAX_QUEUED_RENDERS)
            .map(|_| get_png(&s, "/api/snapshot.png"))
            .collect();
        for (st, png, _) in futures_util::future::join_all(requests).await {
            assert_eq!(st, 200);
            assert!(trident::render::decode_png(&png).is_ok());
            rendered += 1;
        }
    }
    assert_eq!(rendered, 3 * trident::api::snapshot::MAX_QUEUED_RENDERS);
    assert_eq!(
        thread_policy("trident-render"),
        Some(5),
        "the render thread runs under SCHED_IDLE (policy 5)"
    );
    let after = s.state.station.runtime.stats();
    assert!(after.cycles > before.cycles, "the loop kept cycling");
    let (_, state) = view(&s, "/api/state").await;
    assert_eq!(state["mode"], "running", "{state}");
    assert!(state["fault"].is_null());
}

/// The scheduling policy of this process's thread named `name` (from /proc: 0 normal,
/// 1 FIFO, 3 batch, 5 idle).
fn thread_policy(name: &str) -> Option<u32> {
    std::fs::read_dir("/proc/self/task")
        .ok()?
        .flatten()
        .find_map(|task| {
            let comm = std::fs::read_to_string(task.path().join("comm")).ok()?;
            if comm.trim() != name {
                return None;
            }
            let sched = std::fs::read_to_string(task.path().join("sched")).ok()?;
            sched
                .lines()
                .find(|l| l.starts_with("policy"))?
                .split(':')
                .nth(1)?
                .trim()
                .parse()
                .ok()
        })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_an_adapter_snapshots_answer_503_and_the_server_keeps_running() {
    let s = server_with_snapshots(
        ServerConfig::default(),
        trident::api::snapshot::Snapshots::unavailable(
            "snapshots unavailable: no graphics adapter (test)",
        ),
    );
    let (st, body, _) = get_png(&s, "/api/snapshot.png").await;
    assert_eq!(st, 503);
    let e: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(e["error"]["code"], "snapshots_unavailable");
    assert!(
        e["error"]["message"]
            .as_str()
            .unwrap()
            .contains("no graphics adapter")
    );
    let (st, _) = view(&s, "/api/state").await;
    assert_eq!(st, 200);
}

/// The dashboard's files are public (they hold no data) and carry a strict CSP.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_is_served_without_a_token() {
    let s = server();
    for (path, kind) in [
        ("/", "text/html"),
        ("/app.js", "text/javascript"),
        ("/style.css", "text/css"),
        ("/vendor/uPlot.iife.min.js", "text/javascript"),
        ("/vendor/uPlot-LICENSE", "text/plain"),
    ] {
        let req = Request::builder().uri(path).body(Body::empty()).unwrap();
        let response = api::app(s.state.clone()).oneshot(req).await.unwrap();
        assert_eq!(response.status(), 200, "{path}");
        let headers = response.headers();
        assert!(
            headers["content-type"].to_str().unwrap().starts_with(kind),
            "{path}"
        );
        assert!(
            headers["content-security-policy"]
                .to_str()
                .unwrap()
                .contains("default-src 'self'")
        );
    }
    let (st, e) = call(&s, "GET", "/nonesuch.js", None, None, None).await;
    assert_eq!(
        (st, e["error"]["code"].as_str()),
        (StatusCode::NOT_FOUND, Some("not_found"))
    );
    let (_, html) = call(&s, "GET", "/", None, None, None).await;
    let html = html.as_str().unwrap();
    for needle in [
        "role=\"status\"",
        "aria-label=\"E-stop\"",
        "<label for=\"token\">Token</label>",
    ] {
        assert!(html.contains(needle), "{needle}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_auth_matrix_holds_on_every_route() {
    let s = server();
    for (method, path, body, needs) in ROUTES {
        let (st, e) = call(&s, method, path, None, None, body).await;
        assert_eq!(st, 401, "{method} {path} without a token: {e}");
        assert!(e["error"]["code"].is_string());
        let (st, _) = call(&s, method, path, Some("not-a-token"), None, body).await;
        assert_eq!(st, 401, "{method} {path} with a bad token");
        let (st, e) = call(&s, method, path, Some(VIEWER), None, body).await;
        if needs == 0 {
            assert!(st.is_success(), "{method} {path} as viewer: {st} {e}");
        } else if needs == 3 {
            assert_eq!(st, 404, "{method} {path} as viewer: {e}");
        } else {
            assert_eq!(st, 403, "{method} {path} as viewer: {e}");
        }
        if needs == 2 {
            let (st, e) = call(&s, method, path, Some(OPERATOR), None, body).await;
            assert_eq!(st, 409, "{method} {path} without the lease: {e}");
            assert_eq!(e["error"]["code"], "no_lease");
        }
    }
    // Someone else's lease.
    let id = lease(&s).await;
    let (st, e) = call(&s, "POST", "/api/lease", Some(OPERATOR), None, None).await;
    assert_eq!(
        (st, e["error"]["code"].as_str()),
        (StatusCode::CONFLICT, Some("lease_held"))
    );
    for (method, path, body, needs) in ROUTES {
        if needs == 2 {
            let (st, e) = call(&s, method, path, Some(OPERATOR), Some("wrong"), body).await;
            assert_eq!(st, 409, "{method} {path} with a wrong lease: {e}");
            assert_eq!(e["error"]["code"], "lease_held");
        }
    }
    let (st, _) = operate(&s, &id, "POST", "/api/motion/reset", None).await;
    assert_eq!(st, 200);
    // A route that does not exist answers in the same error shape.
    let (st, e) = view(&s, "/api/nonesuch").await;
    assert_eq!(
        (st, e["error"]["code"].as_str()),
        (StatusCode::NOT_FOUND, Some("not_found"))
    );
}

async fn snapshot(s: &Server) -> (Value, Value) {
    let (_, c) = view(s, "/api/controller").await;
    let (_, st) = view(s, "/api/state").await;
    (
        json!([c["version"], c["kind"]]),
        json!([st["mode"], st["trajectory_version"], st["gains_version"]]),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_get_their_status_and_change_nothing() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    let before = snapshot(&s).await;
    let huge = format!(
        r#"{{"kind":"waypoints","points":[{}],"vmax":1,"amax":1,"jmax":1}}"#,
        vec!["[0.3,0.25]"; 8000].join(",")
    );
    let cases: Vec<(&str, &str, String, u16, &str)> = vec![
        (
            "PUT",
            "/api/controller",
            "{not json".into(),
            400,
            "invalid_body",
        ),
        (
            "PUT",
            "/api/controller",
            r#"{"kind":"ct","gains":{"klp":1,"kld":1,"kx":1}}"#.into(),
            400,
            "invalid_body",
        ),
        (
            "PUT",
            "/api/controller",
            r#"{"kind":"ct","gains":{"klp":NaN,"kld":1}}"#.into(),
            400,
            "invalid_body",
        ),
        (
            "PUT",
            "/api/controller",
            r#"{"kind":"ct","gains":{"klp":1e999,"kld":1}}"#.into(),
            400,
            "invalid_body",
        ),
        (
            "PUT",
            "/api/controller",
            r#"{"kind":"nct","gains":{"kp":4000,"kd":30,"d1":0.001,"d2":0.01,"a1":2,"a2":1.2}}"#
                .into(),
            422,
            "invalid_gains",
        ),
        (
            "PUT",
            "/api/controller",
            r#"{"kind":"warp","gains":{}}"#.into(),
            400,
            "invalid_body",
        ),
        (
            "POST",
            "/api/trajectory",
            r#"{"kind":"line","from":[0.29,0.25],"to":[0.9,0.25],"vmax":0.5,"amax":10,"jmax":400}"#
                .into(),
            422,
            "invalid_trajectory",
        ),
        (
            "POST",
            "/api/trajectory",
            r#"{"kind":"circle","center":[0.29,0.25],"start":[0.29,0.5],"speed":0.5}"#.into(),
            422,
            "invalid_trajectory",
        ),
        (
            "POST",
            "/api/trajectory",
            r#"{"kind":"paper-line","approach":false}"#.into(),
            422,
            "start_away",
        ),
        ("POST", "/api/trajectory", huge, 413, "body_too_large"),
        (
            "POST",
            "/api/jog",
            r#"{"velocity":[0.3,0]}"#.into(),
            422,
            "jog_too_fast",
        ),
    ];
    for (method, path, body, status, code) in &cases {
        let (st, e) = call(&s, method, path, Some(OPERATOR), Some(&id), Some(body)).await;
        assert_eq!(
            st.as_u16(),
            *status,
            "{method} {path} {}: {e}",
            &body[..body.len().min(80)]
        );
        assert_eq!(e["error"]["code"], *code, "{e}");
        assert!(!e["error"]["message"].as_str().unwrap().is_empty());
    }
    let (_, e) = operate(
        &s,
        &id,
        "PUT",
        "/api/controller",
        Some(r#"{"kind":"nct","gains":{"kp":4000,"kd":30,"d1":0.001,"d2":0.01,"a1":2,"a2":1.2}}"#),
    )
    .await;
    assert_eq!(e["error"]["field"], "gains.a1");
    let (_, e) = load(
        &s,
        &id,
        r#"{"kind":"line","from":[0.29,0.25],"to":[0.9,0.25],"vmax":0.5,"amax":10,"jmax":400}"#,
    )
    .await;
    let message = e["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("t =") && message.contains('('),
        "names time and point: {message}"
    );
    // Not JSON at all.
    let req = Request::builder()
        .method("PUT")
        .uri("/api/controller")
        .header("authorization", format!("Bearer {OPERATOR}"))
        .header("x-lease-id", &id)
        .header("content-type", "text/plain")
        .body(Body::from("kind=ct"))
        .unwrap();
    let response = api::app(s.state.clone()).oneshot(req).await.unwrap();
    assert_eq!(response.status(), 415);
    assert_eq!(
        snapshot(&s).await,
        before,
        "a refused request changed something"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutating_routes_are_rate_limited_but_stop_is_not() {
    let mut config = ServerConfig::default();
    config.http.rate_limit_per_s = 1.0;
    config.http.rate_limit_burst = 3.0;
    let s = server_with(config);
    let id = lease(&s).await;
    let mut statuses = Vec::new();
    for _ in 0..4 {
        let (st, _) = operate(
            &s,
            &id,
            "POST",
            "/api/trajectory?dry_run=true",
            Some(r#"{"kind":"paper-line"}"#),
        )
        .await;
        statuses.push(st.as_u16());
    }
    assert_eq!(
        statuses,
        [200, 200, 429, 429],
        "the lease took one of the burst"
    );
    for _ in 0..10 {
        let (st, _) = call(&s, "POST", "/api/motion/stop", Some(OPERATOR), None, None).await;
        assert_eq!(st, 200);
    }
}

/// E-stop over REST: in the recorded run, the first e-stop cycle already has zero torque and
/// follows a running cycle directly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estop_shows_zero_torque_in_the_recording_within_one_cycle() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    load_and_start(&s, &id, r#"{"kind":"paper-circle"}"#).await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let (st, _) = call(&s, "POST", "/api/motion/estop", Some(VIEWER), None, None).await;
    assert_eq!(st, 200);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (_, runs) = view(&s, "/api/runs").await;
    let run_id = runs["runs"][0]["id"].as_str().unwrap().to_string();
    let path = s.state.station.runs.samples_path(&run_id).unwrap();
    let rows = trident::run_row::read_rows_file(&path).unwrap();
    let first = rows
        .iter()
        .position(|r| r.mode == trident_runtime::Mode::EStop)
        .expect("an estop row");
    assert_eq!(rows[first - 1].mode, trident_runtime::Mode::Running);
    assert_eq!(
        rows[first].torque_nm(),
        nalgebra::Vector3::zeros(),
        "{:?}",
        rows[first]
    );
    assert!(rows[first - 1].torque_nm() != nalgebra::Vector3::zeros());
}

mod socket {
    use super::*;
    use futures_util::StreamExt;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;

    async fn serve(s: &Server) -> std::net::SocketAddr {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let state = s.state.clone();
        tokio::spawn(api::run(listener, state, std::future::pending()));
        addr
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_stream_delivers_at_the_chosen_rate() {
        let s = server();
        let addr = serve(&s).await;
        let url = format!("ws://{addr}/api/stream?token={VIEWER}&rate_hz=100");
        let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        // Fifty frames (a hang guard, not a timing assertion, bounds the wait).
        let start = std::time::Instant::now();
        let mut frames = 0u64;
        let mut previous_seq: Option<u64> = None;
        while frames < 50 {
            assert!(start.elapsed() < Duration::from_secs(60), "{frames} frames");
            let Some(Ok(m)) = ws.next().await else { break };
            let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
            if v["type"] == "state" {
                frames += 1;
                assert!(
                    v["error_min_m"][0].as_f64().unwrap() <= v["error_max_m"][0].as_f64().unwrap()
                );
                // Every cycle is accounted for in some frame: a frame's samples are exactly
                // the cycles since the previous frame's last one.
                let seq = v["seq"].as_u64().unwrap();
                let samples = v["samples"].as_u64().unwrap();
                assert!(samples >= 1);
                if let Some(p) = previous_seq
                    && v["dropped"] == 0
                {
                    assert_eq!(samples, seq - p, "frame at {seq}");
                }
                previous_seq = Some(seq);
            }
        }
        // Never faster than the rate asked for (ticks cannot come early).
        let elapsed = start.elapsed().as_secs_f64();
        assert!(
            frames as f64 <= 100.0 * elapsed + 2.0,
            "{frames} frames in {elapsed:.2} s at 100 Hz"
        );
        // A plain HTTP request on the same server works too, and a bad Origin is refused.
        let mut request = format!("ws://{addr}/api/stream?token={VIEWER}")
            .into_client_request()
            .unwrap();
        request
            .headers_mut()
            .insert("origin", "http://evil.example".parse().unwrap());
        let refused = tokio_tungstenite::connect_async(request).await;
        assert!(refused.is_err(), "bad Origin accepted");
        let no_token = tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream")).await;
        assert!(no_token.is_err());
        let too_fast = tokio_tungstenite::connect_async(format!(
            "ws://{addr}/api/stream?token={VIEWER}&rate_hz=5000"
        ))
        .await;
        assert!(too_fast.is_err());
        // A rate that passed `(0, max]` and then panicked turning 1/rate into an interval.
        let too_slow = tokio_tungstenite::connect_async(format!(
            "ws://{addr}/api/stream?token={VIEWER}&rate_hz=1e-300"
        ))
        .await;
        assert!(too_slow.is_err());
        let (_, state) = view(&s, "/api/state").await;
        assert!(state["mode"].is_string());
    }

    /// Issue 14, defect 6: a stream client's message over 64 KiB closes its connection (the
    /// server never buffers 64 MiB for one), and the server goes on serving others.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn regression_a_stream_message_over_64_kib_closes_the_connection() {
        use futures_util::SinkExt;
        use tokio_tungstenite::tungstenite::Message;
        let s = server();
        let addr = serve(&s).await;
        let url = format!("ws://{addr}/api/stream?token={VIEWER}");
        let (mut ws, _) = tokio_tungstenite::connect_async(url.clone()).await.unwrap();
        let huge = format!(
            r#"{{"type":"ping","pad":"{}"}}"#,
            "x".repeat(trident::api::stream::MAX_CLIENT_MESSAGE_BYTES)
        );
        let _ = ws.send(Message::Text(huge.into())).await;
        let closed = tokio::time::timeout(Duration::from_secs(20), async {
            loop {
                match ws.next().await {
                    None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return true,
                    Some(Ok(_)) => {}
                }
            }
        })
        .await;
        assert_eq!(closed, Ok(true), "the connection stayed open");
        // Small messages are fine, on a new connection.
        let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        ws.send(Message::Text(r#"{"type":"ping"}"#.into()))
            .await
            .unwrap();
        let Some(Ok(m)) = ws.next().await else {
            panic!("no frame")
        };
        assert!(m.is_text());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_client_that_stops_reading_is_told_how_many_frames_it_lost() {
        let s = server();
        let addr = serve(&s).await;
        let url = format!("ws://{addr}/api/stream?token={VIEWER}&rate_hz=500");
        // A small receive buffer, so that the kernel does not absorb what the client leaves
        // unread and the server's per-client queue backs up.
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.set_recv_buffer_size(4096).unwrap();
        let stream = socket.connect(addr).await.unwrap();
        let (mut slow, _) = tokio_tungstenite::client_async(url.clone(), stream)
            .await
            .unwrap();
        let (mut fast, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        // The fast client keeps reading while the slow one sleeps; it reports what it lost.
        let reader = tokio::spawn(async move {
            let start = std::time::Instant::now();
            let (mut n, mut lost) = (0u64, 0u64);
            while start.elapsed() < Duration::from_secs(3) {
                if let Some(Ok(m)) = fast.next().await {
                    let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
                    if v["type"] == "state" {
                        n += 1;
                        lost = v["dropped"].as_u64().unwrap();
                    }
                }
            }
            (n, lost)
        });
        tokio::time::sleep(Duration::from_secs(3)).await;
        let (fast_frames, fast_lost) = reader.await.unwrap();
        let mut dropped = 0;
        for _ in 0..5000 {
            let Some(Ok(m)) = slow.next().await else {
                break;
            };
            let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
            if v["type"] == "state" {
                dropped = v["dropped"].as_u64().unwrap();
                if dropped > 0 {
                    break;
                }
            }
        }
        assert!(dropped > 0, "the slow client was not told of drops");
        // The slow client's backlog is its own: the fast one got frames throughout and lost
        // far fewer (none on a quiet machine; a stall of this test's own thread costs a few).
        assert!(fast_frames > 0);
        assert!(
            fast_lost * 2 < dropped,
            "the fast client lost {fast_lost} frames, the slow one {dropped}"
        );
        let (_, metrics) = view(&s, "/metrics").await;
        assert!(
            !metrics
                .as_str()
                .unwrap()
                .contains("trident_stream_dropped_frames_total 0\n")
        );
    }

    /// Issue 33: a lease that ran out (a tab closed without giving it back) left no trace in
    /// the event log; the server now logs who held it.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_lease_that_ran_out_is_in_the_event_log() {
        let mut config = ServerConfig::default();
        config.lease.ttl_s = 0.5;
        let s = server_with(config);
        let _addr = serve(&s).await;
        let _id = lease(&s).await;
        let start = std::time::Instant::now();
        loop {
            let (st, page) = view(&s, "/api/events?kind=lease-expired").await;
            assert_eq!(st, 200, "{page}");
            let events = page["events"].as_array().unwrap();
            if let Some(e) = events.first() {
                assert_eq!(e["who"], "test", "{e}");
                assert!(e["text"].as_str().unwrap().contains("ran out"), "{e}");
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "not logged: {page}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Issue 33: the stream's fault event read the simulated watchdog like a real drive's
    /// 0x8130; its text is the drive's own now, as in the alarm list: the host stalled, and
    /// --sim-watchdog-periods. (A write that blocks past the watchdog — 500 periods here —
    /// stands in for the host's stall.)
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn regression_the_streams_watchdog_fault_read_like_a_real_drives() {
        let s = server();
        let addr = serve(&s).await;
        let _id = enabled_with_lease(&s).await;
        let url = format!("ws://{addr}/api/stream?token={VIEWER}");
        let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        let faults = s
            .station
            .faults
            .clone()
            .expect("the simulated drive's fault injector");
        faults.set_stalled_write(1.2);
        let start = std::time::Instant::now();
        let event = loop {
            assert!(start.elapsed() < Duration::from_secs(30), "no fault event");
            let Some(Ok(m)) = ws.next().await else {
                panic!("the stream ended")
            };
            let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
            if v["type"] == "event" && v["event"] == "fault" {
                break v;
            }
        };
        faults.set_stalled_write(0.0);
        let text = event["detail_text"].as_str().unwrap_or_default();
        assert!(
            text.contains("the simulated drive's watchdog")
                && text.contains("the host stalled")
                && text.contains("--sim-watchdog-periods"),
            "{event}"
        );
    }
}

/// Start the identification with `request` under lease `id`; its answer (200 asserted).
async fn start_identification(s: &Server, id: &str, request: &str) -> serde_json::Value {
    let (st, body) = operate(s, id, "POST", "/api/identify", Some(request)).await;
    assert_eq!(st, 200, "{body}");
    body
}

/// Wait for the running identification's end: its result, or its state and whether the loop
/// had stalled by then (a wake-up a period late or more, or an overrun).
async fn identification_outcome(
    s: &Server,
) -> Result<serde_json::Value, (serde_json::Value, bool)> {
    let started = std::time::Instant::now();
    loop {
        let (_, state) = view(s, "/api/identify").await;
        match state["state"].as_str().unwrap() {
            "running" => {}
            "done" => return Ok(state["result"].clone()),
            _ => {
                let (_, now) = view(s, "/api/state").await;
                let stats = &now["loop"];
                let stalled = stats["overruns"].as_u64().unwrap_or(0) > 0
                    || stats["period_error_us"]["max"].as_f64().unwrap_or(0.0) > 2000.0;
                return Err((json!({"identify": state, "loop": stats}), stalled));
            }
        }
        assert!(started.elapsed() < Duration::from_secs(90), "{state}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The friction identification started over the API runs its segments under the supervisor
/// and reports the paper plant's friction; a stop cancels it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identification_runs_as_motion_and_reports_the_friction() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    // Two speeds (15 s of motion) instead of the CLI's four.
    let request = r#"{"speeds_m_s":[0.1,0.3],"radius_m":0.06,"max_acceleration_m_s2":5}"#;
    // A viewer may not start it.
    let (st, _) = call(
        &s,
        "POST",
        "/api/identify",
        Some(VIEWER),
        None,
        Some(request),
    )
    .await;
    assert_eq!(st, 403);
    let (st, body) = operate(
        &s,
        &id,
        "POST",
        "/api/identify",
        Some(r#"{"speeds_m_s":[]}"#),
    )
    .await;
    assert_eq!(st, 422, "{body}");
    let body = start_identification(&s, &id, request).await;
    assert_eq!(body["segments"], 2);
    // The loop runs on the real clock beside the other tests of this process (renderers among
    // them): a segment that a stall of the host made fault is run again, up to three times; a
    // fault without a stall fails the test.
    let mut attempt = 1;
    let result = loop {
        match identification_outcome(&s).await {
            Ok(result) => break result,
            Err((state, stalled)) if stalled && attempt < 3 => {
                eprintln!("identification, attempt {attempt}: {state}; the loop stalled: again");
                attempt += 1;
                for action in ["reset", "enable"] {
                    let (st, body) =
                        operate(&s, &id, "POST", &format!("/api/motion/{action}"), None).await;
                    assert_eq!(st, 200, "{action}: {body}");
                }
                wait_mode(&s, "enabled", Duration::from_secs(2)).await;
                start_identification(&s, &id, request).await;
            }
            Err((state, stalled)) => panic!("{state} (the loop stalled: {stalled})"),
        }
    };
    // The paper plant's Coulomb 1.6 N·m and viscous 0.7 N·m·s/rad, within 10 %.
    for j in result["joints"].as_array().unwrap() {
        let (c, v) = (
            j["coulomb_nm"].as_f64().unwrap(),
            j["viscous_nm_s_per_rad"].as_f64().unwrap(),
        );
        assert!((c / 1.6 - 1.0).abs() < 0.1, "Coulomb {c}: {result}");
        assert!((v / 0.7 - 1.0).abs() < 0.1, "viscous {v}: {result}");
    }
    // Each segment was a recorded run.
    let (_, runs) = view(&s, "/api/runs").await;
    assert!(runs["runs"].as_array().unwrap().len() >= 2, "{runs}");

    // Started again and stopped: cancelled, and the robot holds.
    start_identification(&s, &id, request).await;
    wait_mode(&s, "running", Duration::from_secs(2)).await;
    let (st, _) = call(&s, "POST", "/api/motion/stop", Some(VIEWER), None, None).await;
    assert_eq!(st, 200);
    let started = std::time::Instant::now();
    loop {
        let (_, state) = view(&s, "/api/identify").await;
        if state["state"] == "cancelled" {
            assert!(
                state["reason"].as_str().unwrap().contains("stopping"),
                "{state}"
            );
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(10), "{state}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Wait for job `id` to end; its last view.
async fn job_outcome(s: &Server, id: &str, within: Duration) -> Value {
    let started = std::time::Instant::now();
    loop {
        let (st, job) = view(s, &format!("/api/jobs/{id}")).await;
        assert_eq!(st, 200, "{job}");
        let progress = job["progress"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&progress), "{job}");
        if ["done", "failed", "cancelled"].contains(&job["state"].as_str().unwrap()) {
            assert!(job["finished_unix_ms"].as_u64().is_some(), "{job}");
            return job;
        }
        assert!(started.elapsed() < within, "{job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Long work is one kind of thing: a tuning job and an identification job start with `202`
/// and a `Location`, report progress under `/api/jobs/{id}`, are listed, and end cancelled by
/// `DELETE` (the tuning) or by a stop or e-stop (any job that moves the robot); a viewer reads
/// them but may neither start nor cancel one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_start_report_progress_and_cancel() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    let (st, jobs) = view(&s, "/api/jobs").await;
    assert_eq!(st, 200);
    assert_eq!(jobs, json!({"jobs": []}));
    let (st, _) = call(&s, "POST", "/api/jobs/tune", Some(VIEWER), None, Some("{}")).await;
    assert_eq!(st, 403);
    let (st, body) = operate(&s, &id, "POST", "/api/jobs/tune", Some(r#"{"threads":0}"#)).await;
    assert_eq!(st, 422, "{body}");
    assert_eq!(body["error"]["code"], "invalid_tuning");

    // A tuning job (it moves nothing): accepted with where to follow it.
    let request = Request::builder()
        .method("POST")
        .uri("/api/jobs/tune")
        .header("authorization", format!("Bearer {OPERATOR}"))
        .header("x-lease-id", &id)
        .header("content-type", "application/json")
        .body(Body::from(r#"{"plant":"paper","max_evaluations":500}"#))
        .unwrap();
    let response = api::app(s.state.clone()).oneshot(request).await.unwrap();
    assert_eq!(response.status(), StatusCode::ACCEPTED);
    let location = response.headers()["location"].to_str().unwrap().to_string();
    let bytes = response.into_body().collect().await.unwrap().to_bytes();
    let tune: Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(
        location,
        format!("/api/jobs/{}", tune["id"].as_str().unwrap())
    );
    assert_eq!(tune["kind"], "tune");
    assert_eq!(tune["moves_robot"], false);
    assert!(
        ["queued", "running"].contains(&tune["state"].as_str().unwrap()),
        "{tune}"
    );
    // It reports its steps while it runs.
    let started = std::time::Instant::now();
    loop {
        let (_, job) = view(&s, &location).await;
        if job["step"]["current"].as_u64().unwrap_or(0) >= 1 && job["state"] == "running" {
            assert!(job["step"]["total"].as_u64().unwrap() >= 7, "{job}");
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(30), "{job}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (st, jobs) = view(&s, "/api/jobs").await;
    assert_eq!(st, 200);
    assert_eq!(jobs["jobs"][0]["id"], tune["id"], "{jobs}");
    // A viewer may not cancel it; the operator may.
    let (st, _) = call(&s, "DELETE", &location, Some(VIEWER), None, None).await;
    assert_eq!(st, 403);
    let (st, body) = operate(&s, &id, "DELETE", &location, None).await;
    assert_eq!(st, 202, "{body}");
    let tune = job_outcome(&s, tune["id"].as_str().unwrap(), Duration::from_secs(60)).await;
    assert_eq!(tune["state"], "cancelled", "{tune}");
    assert_eq!(tune["error"]["code"], "cancelled", "{tune}");
    let (st, _) = view(&s, "/api/jobs/j999").await;
    assert_eq!(st, 404);

    // An identification job moves the robot: one at a time, and an e-stop cancels it.
    let request = r#"{"speeds_m_s":[0.1,0.3],"radius_m":0.06,"max_acceleration_m_s2":5}"#;
    let (st, identify) = operate(&s, &id, "POST", "/api/jobs/identify", Some(request)).await;
    assert_eq!(st, 202, "{identify}");
    assert_eq!(identify["kind"], "identify");
    assert_eq!(identify["moves_robot"], true);
    let (st, body) = operate(&s, &id, "POST", "/api/jobs/identify", Some(request)).await;
    assert_eq!(st, 409, "{body}");
    assert_eq!(body["error"]["code"], "robot_busy");
    wait_mode(&s, "running", Duration::from_secs(2)).await;
    let (_, legacy) = view(&s, "/api/identify").await;
    assert_eq!(legacy["state"], "running", "{legacy}");
    let (st, _) = call(&s, "POST", "/api/motion/estop", Some(VIEWER), None, None).await;
    assert_eq!(st, 200);
    let identify = job_outcome(
        &s,
        identify["id"].as_str().unwrap(),
        Duration::from_secs(10),
    )
    .await;
    assert_eq!(identify["state"], "cancelled", "{identify}");
    let (_, legacy) = view(&s, "/api/identify").await;
    assert_eq!(legacy["state"], "cancelled", "{legacy}");
}

/// A loop that dies is never silent: the drive is stopped, `/readyz` answers 503 with why,
/// `/api/state` says so and the alarm list has it (the server process then exits: the e2e
/// suite checks that).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_a_dead_loop_left_the_api_saying_all_was_well() {
    let s = server();
    let _id = enabled_with_lease(&s).await;
    s.station.faults.as_ref().unwrap().inject_panic();
    let started = std::time::Instant::now();
    let alarms = loop {
        let (_, alarms) = view(&s, "/api/alarms").await;
        if alarms["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["kind"] == "loop-died")
        {
            break alarms;
        }
        assert!(started.elapsed() < Duration::from_secs(5), "{alarms}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let alarm = alarms["alarms"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["kind"] == "loop-died")
        .unwrap();
    assert!(
        alarm["detail"].as_str().unwrap().contains("injected panic"),
        "{alarm}"
    );
    let (st, ready) = call(&s, "GET", "/readyz", None, None, None).await;
    assert_eq!(st, 503, "{ready}");
    assert_eq!(ready["ready"], false);
    assert!(
        ready["loop_failure"].as_str().unwrap().contains("panicked"),
        "{ready}"
    );
    let (st, state) = view(&s, "/api/state").await;
    assert_eq!(st, 200);
    assert!(
        state["loop_failure"].as_str().unwrap().contains("panicked"),
        "{state}"
    );
}

/// A stream URL whose query did not parse answered 401 even with a valid token in it: the
/// token is read first and alone, so a bad parameter is a 400 and only a bad token a 401.
/// Lease holder names with markup or control characters are refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_a_bad_stream_query_said_the_token_was_missing() {
    let s = server();
    let (st, body) = call(
        &s,
        "GET",
        &format!("/api/stream?token={VIEWER}&rate_hz=fast"),
        None,
        None,
        None,
    )
    .await;
    assert_eq!(st, 400, "{body}");
    assert_eq!(body["error"]["code"], "invalid_query");
    let (st, _) = call(
        &s,
        "GET",
        "/api/stream?token=nope&rate_hz=fast",
        None,
        None,
        None,
    )
    .await;
    assert_eq!(st, 401);
    let (st, body) = call(
        &s,
        "POST",
        "/api/lease",
        Some(OPERATOR),
        None,
        Some(r#"{"holder":"<b>Ada</b>"}"#),
    )
    .await;
    assert_eq!(st, 422, "{body}");
    assert_eq!(body["error"]["field"], "holder");
    let (st, _) = view(&s, "/api/state").await;
    assert_eq!(st, 200);
}

/// The identification refuses a negative radius and absurd speeds before planning anything.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_the_identification_took_a_negative_radius() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    for body in [
        r#"{"speeds_m_s":[0.1],"radius_m":-0.06}"#,
        r#"{"speeds_m_s":[1e308]}"#,
    ] {
        let (st, answer) = operate(&s, &id, "POST", "/api/jobs/identify", Some(body)).await;
        assert_eq!(st, 422, "{body}: {answer}");
        assert_eq!(answer["error"]["code"], "invalid_identification");
    }
    let (_, jobs) = view(&s, "/api/jobs").await;
    assert_eq!(jobs, json!({"jobs": []}));
}

/// The alarm list followed the loop's events only once the HTTP server ran: a fault latched
/// before (at start-up, or with no HTTP side at all) was missing. The station follows them
/// from the loop's first cycle.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_the_alarm_list_missed_faults_from_before_the_api_started() {
    let s = server();
    // Straight to the station, no request: as a fault the loop latched before the API served.
    s.station.estop(trident_runtime::ANSWER_TIMEOUT).unwrap();
    let started = std::time::Instant::now();
    loop {
        let (_, alarms) = view(&s, "/api/alarms").await;
        if alarms["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["kind"] == "e-stop")
        {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(3), "{alarms}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Every operation of the API, as a client sees it.
const OPERATIONS: [(&str, &str); 51] = [
    ("get", "/"),
    ("get", "/{file}"),
    ("get", "/vendor/{file}"),
    ("get", "/healthz"),
    ("get", "/readyz"),
    ("get", "/metrics"),
    ("get", "/api/openapi.json"),
    ("get", "/api/state"),
    ("get", "/api/alarms"),
    ("get", "/api/events"),
    ("get", "/api/events.csv"),
    ("get", "/api/events.jsonl"),
    ("get", "/api/robot"),
    ("get", "/api/connect"),
    ("get", "/api/controller"),
    ("put", "/api/controller"),
    ("post", "/api/trajectory"),
    ("get", "/api/programs"),
    ("post", "/api/programs"),
    ("get", "/api/programs/{id}"),
    ("delete", "/api/programs/{id}"),
    ("post", "/api/motion/{action}"),
    ("post", "/api/jog"),
    ("get", "/api/identify"),
    ("post", "/api/identify"),
    ("get", "/api/jobs"),
    ("get", "/api/jobs/{id}"),
    ("delete", "/api/jobs/{id}"),
    ("post", "/api/jobs/identify"),
    ("post", "/api/jobs/tune"),
    ("get", "/api/model"),
    ("post", "/api/model"),
    ("get", "/api/frf"),
    ("post", "/api/frf"),
    ("get", "/api/captures"),
    ("post", "/api/captures"),
    ("get", "/api/captures/{id}"),
    ("delete", "/api/captures/{id}"),
    ("post", "/api/captures/{id}/trigger"),
    ("post", "/api/captures/{id}/arm"),
    ("post", "/api/lease"),
    ("delete", "/api/lease"),
    ("get", "/api/runs"),
    ("get", "/api/runs/{id}"),
    ("get", "/api/runs/{id}/samples.csv"),
    ("get", "/api/runs/{id}/snapshot.png"),
    ("get", "/api/runs/{id}/recording.rrd"),
    ("get", "/api/runs/{id}/recording.mcap"),
    ("post", "/api/runs/{id}/replay"),
    ("get", "/api/snapshot.png"),
    ("get", "/api/stream"),
];

/// The OpenAPI document is generated from the router's own registrations: every operation
/// the router serves is documented with typed responses, and every documented operation is
/// served (a request reaches its handler, not the fallback).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_is_documented_and_every_documented_route_is_served() {
    let s = server();
    let (st, doc) = view(&s, "/api/openapi.json").await;
    assert_eq!(st, 200);
    assert_eq!(doc["openapi"], "3.1.0");
    let mut documented: Vec<(String, String)> = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            if !["get", "put", "post", "delete", "patch"].contains(&method.as_str()) {
                continue;
            }
            documented.push((method.clone(), path.clone()));
            let ok = &op["responses"]["200"];
            if !ok.is_null() {
                let json = &ok["content"]["application/json"]["schema"];
                assert!(
                    json.is_null() || json.get("$ref").is_some() || json.get("type").is_some(),
                    "{method} {path}: a typed 200 response"
                );
            }
            // Reach the handler: fill the path's parameters with plausible values.
            let uri = path
                .replace("{file}", "app.js")
                .replace("{id}", "run-0-000")
                .replace("{action}", "stop");
            let (_, body) =
                call(&s, &method.to_uppercase(), &uri, Some(OPERATOR), None, None).await;
            let message = body["error"]["message"].as_str().unwrap_or("");
            assert!(
                !message.starts_with("no such route"),
                "{method} {path} is documented but not routed"
            );
        }
    }
    let mut expected: Vec<(String, String)> = OPERATIONS
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    expected.sort();
    documented.sort();
    assert_eq!(documented, expected, "the documented operations");
    // Routes reach the router only through utoipa-axum's `routes!` (documented where they are
    // registered); a plain `.route(` would add an undocumented one.
    let routes = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/api/routes");
    for file in std::fs::read_dir(&routes).unwrap() {
        let path = file.unwrap().path();
        let source = std::fs::read_to_string(&path).unwrap();
        assert!(
            !source.contains(".route(\""),
            "an undocumented route in {}",
            path.display()
        );
    }
    // Request bodies and errors are documented as schemas.
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    for name in "ControllerBody TrajectoryBody JogBody ErrorBody StateResponse Manifest".split(' ')
    {
        assert!(schemas.contains_key(name), "schema {name}");
    }
}

/// Liveness and readiness answer without a token (probes send none) and reveal nothing else.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_readiness_need_no_token() {
    let s = server();
    let (st, health) = call(&s, "GET", "/healthz", None, None, None).await;
    assert_eq!(st, 200);
    assert_eq!(health, json!({"status": "ok"}));
    let (st, ready) = call(&s, "GET", "/readyz", None, None, None).await;
    assert_eq!(st, 200, "{ready}");
    assert_eq!(ready["ready"], true);
    assert!(ready["loop_cycles"].as_u64().unwrap() > 0);
    assert_eq!(ready["mode"], "disabled");
}

/// Over the API: load (its approach planned and validated from where the robot holds), jog
/// 3 cm, Start. The loop used to plan a new, unvalidated approach from wherever the robot was;
/// now Start is refused naming the distance, and the preview of a reload is what runs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_load_jog_3cm_start_is_refused_over_the_api() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    let (st, body) = load(&s, &id, r#"{"kind":"paper-line"}"#).await;
    assert_eq!(st, 200, "{body}");
    let (_, before) = view(&s, "/api/state").await;
    let y0 = before["reference_m"][1].as_f64().unwrap();
    // Jog +y at 0.1 m/s with heartbeats until the reference has moved 3 cm.
    loop {
        let (st, body) =
            operate(&s, &id, "POST", "/api/jog", Some(r#"{"velocity":[0,0.1]}"#)).await;
        assert_eq!(st, 200, "{body}");
        let (_, now) = view(&s, "/api/state").await;
        if now["reference_m"][1].as_f64().unwrap() - y0 > 0.03 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    wait_mode(&s, "enabled", Duration::from_secs(3)).await;
    let (st, body) = operate(&s, &id, "POST", "/api/motion/start", None).await;
    assert_eq!(st, 422, "{body}");
    assert_eq!(body["error"]["code"], "start_away");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("load it again"),
        "{body}"
    );
    let (_, state) = view(&s, "/api/state").await;
    assert_eq!(state["mode"], "enabled");
    // Loaded again: the preview starts where the robot is, and Start runs it.
    let (st, preview) = load(&s, &id, r#"{"kind":"paper-line"}"#).await;
    assert_eq!(st, 200, "{preview}");
    let first = &preview["points_m"][0];
    let here = &state["reference_m"];
    let gap = (first[0].as_f64().unwrap() - here[0].as_f64().unwrap())
        .hypot(first[1].as_f64().unwrap() - here[1].as_f64().unwrap());
    assert!(gap < 1e-9, "the preview begins {gap} m from the robot");
    let (st, body) = operate(&s, &id, "POST", "/api/motion/start", None).await;
    assert_eq!(st, 200, "{body}");
}

/// Errors from any layer come in the one JSON shape: axum's own 405 (with `Allow`), a query it
/// cannot parse, and the body limit's 413 on `/api/lease` used to answer empty or as plain text.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_errors_outside_the_documented_shape() {
    let s = server();
    let req = Request::builder()
        .method("DELETE")
        .uri("/api/state")
        .header("authorization", format!("Bearer {VIEWER}"))
        .body(Body::empty())
        .unwrap();
    let response = api::app(s.state.clone()).oneshot(req).await.unwrap();
    assert_eq!(response.status(), 405);
    assert!(response.headers().contains_key("allow"));
    let body: Value =
        serde_json::from_slice(&response.into_body().collect().await.unwrap().to_bytes()).unwrap();
    assert_eq!(body["error"]["code"], "method_not_allowed", "{body}");
    let (st, body) = view(&s, "/api/snapshot.png?width=wide").await;
    assert_eq!(st, 400);
    assert_eq!(body["error"]["code"], "bad_request", "{body}");
    assert!(body["error"]["message"].as_str().unwrap().contains("width"));
    let huge = format!(r#"{{"holder":"{}"}}"#, "x".repeat(100_000));
    let (st, body) = call(&s, "POST", "/api/lease", Some(OPERATOR), None, Some(&huge)).await;
    assert_eq!(st, 413);
    assert_eq!(body["error"]["code"], "body_too_large", "{body}");
}

/// A lease taken without a holder name used to show the operator token's first 8 characters
/// (`"holder":"operator@…"` now) to every viewer in `/api/state`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_the_default_lease_holder_leaks_nothing_of_the_token() {
    const TOKEN: &str = "Zq7XkP2mW9vR4tLc";
    let s = server_with_tokens(ServerConfig::default(), Default::default(), TOKEN);
    let (st, lease) = call(&s, "POST", "/api/lease", Some(TOKEN), None, None).await;
    assert_eq!(st, 200, "{lease}");
    let (_, state) = view(&s, "/api/state").await;
    let holder = state["lease"]["holder"].as_str().unwrap().to_string();
    assert!(holder.starts_with("operator@"), "{holder}");
    for shown in [holder.as_str(), lease["holder"].as_str().unwrap()] {
        assert!(!shown.contains(&TOKEN[..4]), "{shown}");
    }
    // The lease id is compared like a token: a prefix of it is not the lease.
    let id = lease["lease_id"].as_str().unwrap();
    let (st, _) = call(
        &s,
        "POST",
        "/api/motion/enable",
        Some(TOKEN),
        Some(&id[..8]),
        None,
    )
    .await;
    assert_eq!(st, 409);
}

/// Issue 16: Reset answered `ok` while the mode went straight back to `fault` (the cause was
/// still there: here an encoder that reads NaN, checked in every mode). Now such a reset is a
/// 409 that names the fault and what to do, and once the cause is gone the next reset goes
/// through.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_a_reset_answered_ok_while_the_fault_came_back() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    let faults = s
        .station
        .faults
        .clone()
        .expect("the simulated drive's fault injector");
    faults.set_nan_feedback(true);
    wait_mode(&s, "fault", Duration::from_secs(2)).await;
    let reset = || operate(&s, &id, "POST", "/api/motion/reset", None);
    let (st, body) = reset().await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert_eq!(body["error"]["code"], "fault_not_cleared", "{body}");
    let message = body["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("non-finite") && message.contains("check the encoder feedback"),
        "{message}"
    );

    faults.set_nan_feedback(false);
    let (st, body) = reset().await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["mode"], "disabled", "{body}");
}

/// A bus command is taken only signed with the fleet's key, for this robot and the command
/// its key names, within the replay window and once (a replay, a forgery, another robot's or
/// command's request, a stale one, or a bad body is refused, signed, and changes nothing); a
/// genuine e-stop is raised before anything else and its reply is signed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_commands_are_taken_only_signed_once_and_fresh() {
    use std::sync::Arc;
    use trident::fleet::node::execute;
    use trident::fleet::seal::{FleetKey, ReplayGuard};
    use trident::fleet::wire::SignedRequest;
    let s = server();
    let id = enabled_with_lease(&s).await;
    load_and_start(&s, &id, r#"{"kind":"paper-circle"}"#).await;
    let key = Arc::new(FleetKey::from_secret(b"the fleet's own secret, 32 bytes+").unwrap());
    let outsider = FleetKey::from_secret(b"somebody else's secret, 32 bytes+").unwrap();
    let replays = Arc::new(ReplayGuard::default());
    let now = trident::telemetry::unix_now_ms();
    let signed = |k: &FleetKey, robot: &str, command: &str, at: u64| {
        serde_json::to_string(&SignedRequest::new(k, robot, command, at).unwrap()).unwrap()
    };
    let state = s.state.clone();
    let run = |key_expr: &'static str, body: String| {
        let (state, key, replays) = (state.clone(), key.clone(), replays.clone());
        tokio::task::spawn_blocking(move || {
            execute(
                &state.station,
                &key,
                &replays,
                "r1",
                key_expr,
                body.as_bytes(),
            )
        })
    };
    let genuine = signed(&key, "r1", "cmd/estop", now);
    for (key_expr, body, code) in [
        (
            "trident/r1/cmd/estop",
            signed(&outsider, "r1", "cmd/estop", now),
            "unauthorized",
        ),
        (
            "trident/r1/cmd/estop",
            signed(&key, "r2", "cmd/estop", now),
            "unauthorized",
        ),
        (
            "trident/r1/cmd/estop",
            signed(&key, "r1", "cmd/stop", now),
            "unauthorized",
        ),
        (
            "trident/r1/cmd/estop",
            signed(&key, "r1", "cmd/estop", now - 60_000),
            "stale",
        ),
        (
            "trident/r1/cmd/estop",
            r#"{"token":"viewer-secret"}"#.to_string(),
            "invalid_body",
        ),
        (
            "trident/r1/cmd/estop",
            "not json".to_string(),
            "invalid_body",
        ),
        (
            "trident/r1/cmd/enable",
            signed(&key, "r1", "cmd/enable", now),
            "not_found",
        ),
    ] {
        let reply = run(key_expr, body.clone()).await.unwrap();
        assert!(!reply.accepted, "{reply:?}");
        assert_eq!(
            reply.error.as_ref().unwrap().code,
            code,
            "{key_expr} {body}"
        );
        assert!(reply.verify(&key), "refusals are signed too: {reply:?}");
    }
    wait_mode(&s, "running", Duration::from_secs(1)).await;
    let reply = run("trident/r1/cmd/estop", genuine.clone()).await.unwrap();
    assert!(reply.accepted, "{reply:?}");
    assert_eq!(reply.robot, "r1");
    assert_eq!(reply.mode.as_deref(), Some("estop"));
    assert!(reply.received_cycle.is_some());
    assert!(reply.verify(&key));
    assert!(!reply.verify(&outsider));
    let request: SignedRequest = serde_json::from_str(&genuine).unwrap();
    assert_eq!(reply.nonce, request.nonce, "it answers this request");
    let again = run("trident/r1/cmd/estop", genuine).await.unwrap();
    assert_eq!(again.error.unwrap().code, "replayed");
    // Every robot's stop (`trident/*/…`) is signed for `*`.
    let all = run("trident/*/cmd/stop", signed(&key, "*", "cmd/stop", now))
        .await
        .unwrap();
    assert!(all.accepted, "{all:?}");
}

/// One request through the router: status, headers and the body's bytes.
async fn call_raw(
    s: &Server,
    uri: &str,
    token: &str,
) -> (StatusCode, axum::http::HeaderMap, Vec<u8>) {
    let req = Request::builder()
        .uri(uri)
        .header("authorization", format!("Bearer {token}"))
        .body(Body::empty())
        .unwrap();
    let response = api::app(s.state.clone()).oneshot(req).await.unwrap();
    let (parts, body) = response.into_parts();
    let bytes = body.collect().await.unwrap().to_bytes().to_vec();
    (parts.status, parts.headers, bytes)
}

/// Take the lease as `holder`; its id.
async fn lease_as(s: &Server, holder: &str) -> String {
    let (status, body) = call(
        s,
        "POST",
        "/api/lease",
        Some(OPERATOR),
        None,
        Some(&json!({ "holder": holder }).to_string()),
    )
    .await;
    assert_eq!(status, 200, "{body}");
    body["lease_id"].as_str().unwrap().to_string()
}

/// The events of `kind` in the log now (newest last).
async fn events_of(s: &Server, query: &str) -> Vec<Value> {
    let (st, page) = view(s, &format!("/api/events?{query}")).await;
    assert_eq!(st, 200, "{page}");
    page["events"].as_array().unwrap().clone()
}

/// Wait until an event of `kind` is in the log (the event follower writes the loop's within
/// 10 ms); the newest.
async fn wait_event(s: &Server, kind: &str, within: Duration) -> Value {
    let start = std::time::Instant::now();
    loop {
        if let Some(e) = events_of(s, &format!("kind={kind}")).await.pop() {
            return e;
        }
        assert!(
            start.elapsed() < within,
            "no {kind} event within {within:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Issue 33: the event log says who changed the gains (the lease holder's name, never the
/// lease id), the law and the version, and each gain from → to; a reset with the person's
/// name (the alarm's `cleared_by` too); the lease taken; filtered by kind, text and seq; and
/// exported as CSV and JSON lines (downloads).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_event_log_says_who_changed_the_gains_and_who_reset() {
    let s = server();
    let id = lease_as(&s, "Ada Lovelace").await;
    let taken = wait_event(&s, "lease-taken", Duration::from_secs(1)).await;
    assert_eq!(taken["who"], "Ada Lovelace", "{taken}");
    // A law change (NCT → CT), then one gain of the same law.
    let (st, body) = operate(&s, &id, "PUT", "/api/controller", Some(CT_GAINS)).await;
    assert_eq!(st, 200, "{body}");
    let (st, body) = operate(
        &s,
        &id,
        "PUT",
        "/api/controller",
        Some(r#"{"kind":"ct","gains":{"klp":25000,"kld":150}}"#),
    )
    .await;
    assert_eq!(st, 200, "{body}");
    let changes = events_of(&s, "kind=gains-changed").await;
    assert_eq!(changes.len(), 2, "{changes:?}");
    let (law, gain) = (&changes[0], &changes[1]);
    assert_eq!(law["who"], "Ada Lovelace");
    assert_eq!(law["details"]["from_controller"], "nct", "{law}");
    assert_eq!(law["details"]["from_version"], 1, "{law}");
    assert_eq!(law["details"]["controller"], "ct", "{law}");
    assert_eq!(law["details"]["version"], 2, "{law}");
    assert!(
        law["text"]
            .as_str()
            .unwrap()
            .starts_with("Ada Lovelace changed the gains: NCT v1 → CT v2"),
        "{law}"
    );
    let text = gain["text"].as_str().unwrap();
    assert!(text.contains("CT v2 → CT v3: klp 20000 → 25000"), "{gain}");
    let klp = gain["details"]["changes"].as_array().unwrap();
    assert_eq!(klp.len(), 1, "only klp changed: {gain}");
    assert_eq!(klp[0]["gain"], "klp");
    assert_eq!(klp[0]["from"], json!([20000.0, 20000.0]));
    assert_eq!(klp[0]["to"], json!([25000.0, 25000.0]));
    // An e-stop, then a reset: who did each, by name.
    let (st, _) = operate(&s, &id, "POST", "/api/motion/estop", None).await;
    assert_eq!(st, 200);
    wait_mode(&s, "estop", Duration::from_secs(1)).await;
    let (st, body) = operate(&s, &id, "POST", "/api/motion/reset", None).await;
    assert_eq!(st, 200, "{body}");
    let reset = wait_event(&s, "reset", Duration::from_secs(1)).await;
    assert_eq!(reset["who"], "Ada Lovelace", "{reset}");
    assert_eq!(reset["details"]["cleared"], true, "{reset}");
    let estop = wait_event(&s, "estop", Duration::from_secs(1)).await;
    assert_eq!(estop["who"], "Ada Lovelace", "{estop}");
    let (_, alarms) = view(&s, "/api/alarms").await;
    let cleared = alarms["alarms"][0]["cleared_by"].as_str().unwrap();
    assert!(cleared.contains("Ada Lovelace"), "{alarms}");
    // The loop's own events are there too: the mode changes, in order.
    let modes = events_of(&s, "kind=mode-changed").await;
    assert!(
        modes.iter().any(|e| e["details"]["to"] == "estop"),
        "{modes:?}"
    );
    // Never the lease id, anywhere in the log.
    let (_, all) = view(&s, "/api/events").await;
    assert!(!all.to_string().contains(&id), "the lease id leaked: {all}");

    // Filters: kinds (a prefix takes its family), text in any case, after a seq, a limit.
    let kinds = |events: &[Value]| -> Vec<String> {
        events
            .iter()
            .map(|e| e["kind"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        kinds(&events_of(&s, "kind=reset,lease").await),
        ["lease-taken", "reset"]
    );
    assert_eq!(kinds(&events_of(&s, "q=25000").await), ["gains-changed"]);
    assert_eq!(
        kinds(&events_of(&s, "q=LOVELACE%20TOOK").await),
        ["lease-taken"]
    );
    let all = events_of(&s, "").await;
    let seqs: Vec<u64> = all.iter().map(|e| e["seq"].as_u64().unwrap()).collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "newest last: {seqs:?}"
    );
    let (_, page) = view(&s, &format!("/api/events?since_seq={}&limit=2", seqs[0])).await;
    assert_eq!(page["events"].as_array().unwrap().len(), 2, "{page}");
    assert_eq!(page["events"][0]["seq"], seqs[1]);
    assert_eq!(page["truncated"], true, "{page}");
    assert_eq!(page["next_seq"], seqs[2], "{page}");
    let (_, tail) = view(&s, "/api/events?limit=1").await;
    assert_eq!(tail["events"][0]["seq"], *seqs.last().unwrap(), "{tail}");
    for bad in ["limit=0", "limit=10001", "since_seq=-1", "nonesuch=1"] {
        let (st, e) = view(&s, &format!("/api/events?{bad}")).await;
        assert_eq!(st, 400, "{bad}: {e}");
        assert_eq!(e["error"]["code"], "invalid_query", "{bad}: {e}");
    }

    // Exports: the same filters, as downloads.
    let (st, headers, csv) = call_raw(&s, "/api/events.csv?kind=gains-changed", VIEWER).await;
    assert_eq!(st, 200);
    assert!(
        headers["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/csv")
    );
    let disposition = headers["content-disposition"].to_str().unwrap();
    assert!(disposition.starts_with("attachment"), "{disposition}");
    assert!(disposition.contains("trident-events.csv"), "{disposition}");
    let mut reader = csv::Reader::from_reader(csv.as_slice());
    assert_eq!(
        reader.headers().unwrap(),
        vec![
            "seq", "unix_ms", "time_utc", "kind", "who", "text", "details"
        ]
    );
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 2);
    assert_eq!(&rows[1][3], "gains-changed");
    assert_eq!(&rows[1][4], "Ada Lovelace");
    assert!(rows[1][2].ends_with('Z'), "{:?}", rows[1]);
    let details: Value = serde_json::from_str(&rows[1][6]).unwrap();
    assert_eq!(details["changes"][0]["gain"], "klp");
    let (st, headers, jsonl) = call_raw(&s, "/api/events.jsonl?kind=reset", VIEWER).await;
    assert_eq!(st, 200);
    assert!(
        headers["content-disposition"]
            .to_str()
            .unwrap()
            .contains("trident-events.jsonl")
    );
    let lines: Vec<Value> = String::from_utf8(jsonl)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0]["who"], "Ada Lovelace");
}

/// Issue 33: the event log is kept with the runs: a second server on the same runs directory
/// (a restart) lists the first one's events, in order, and numbers on after them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_event_log_is_kept_across_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let first = server_on(&runs);
    let id = lease_as(&first, "Grace Hopper").await;
    let (st, body) = operate(&first, &id, "PUT", "/api/controller", Some(CT_GAINS)).await;
    assert_eq!(st, 200, "{body}");
    let before = events_of(&first, "").await;
    let last_seq = before.last().unwrap()["seq"].as_u64().unwrap();
    drop(first);
    assert!(runs.join(trident::recording::EVENTS_FILE).exists());

    let second = server_on(&runs);
    let after = events_of(&second, "").await;
    let change = after
        .iter()
        .find(|e| e["kind"] == "gains-changed")
        .expect("the first server's gain change");
    assert_eq!(change["who"], "Grace Hopper", "{change}");
    assert_eq!(change["details"]["controller"], "ct");
    // The first server's events as they were, then the second's, numbered on.
    assert_eq!(after[..before.len()], before[..]);
    assert!(
        after.iter().any(|e| e["kind"] == "server-stopping"),
        "{after:?}"
    );
    let started: Vec<&Value> = after
        .iter()
        .filter(|e| e["kind"] == "server-started")
        .collect();
    assert_eq!(started.len(), 2, "{after:?}");
    assert!(started[1]["seq"].as_u64().unwrap() > last_seq);
}

/// Wait until the newest run is closed and there are `n` runs in all; the newest.
async fn closed_run(s: &Server, n: usize, within: Duration) -> Value {
    let start = std::time::Instant::now();
    loop {
        let (_, runs) = view(s, "/api/runs").await;
        let newest = &runs["runs"][0];
        if runs["total"] == n && newest["status"] != "recording" {
            return newest.clone();
        }
        assert!(start.elapsed() < within, "{runs}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Issue 33: the runs list told "enabled" for a run that completed and for one an operator
/// stopped. Each end is told apart, in `end_kind` (stable words) and `end_reason` (words):
/// completed, stopped (by whom), disabled mid-run (by whom), e-stop (by whom), and a fault
/// with its kind and the engineering detail; the event log has each run's start and end.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_runs_end_is_told_apart() {
    let s = server();
    let id = lease_as(&s, "Ada").await;
    let enable = || async {
        let (st, body) = operate(&s, &id, "POST", "/api/motion/enable", None).await;
        assert_eq!(st, 200, "{body}");
        wait_mode(&s, "enabled", Duration::from_secs(2)).await;
    };
    let circle = r#"{"kind":"paper-circle"}"#;
    enable().await;

    // Completed: the paper's line runs to its end.
    load_and_start(&s, &id, PAPER_LINE).await;
    let run = closed_run(&s, 1, Duration::from_secs(10)).await;
    assert_eq!(run["end_kind"], "completed", "{run}");
    assert!(run["end_reason"].as_str().unwrap().starts_with("completed"));
    assert!(
        run.get("end_by").is_none() || run["end_by"].is_null(),
        "{run}"
    );

    // Stopped by the operator.
    load_and_start(&s, &id, circle).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (st, _) = operate(&s, &id, "POST", "/api/motion/stop", None).await;
    assert_eq!(st, 200);
    let run = closed_run(&s, 2, Duration::from_secs(5)).await;
    assert_eq!(run["end_kind"], "stopped", "{run}");
    assert_eq!(run["end_reason"], "stopped by Ada", "{run}");
    assert_eq!(run["end_by"], "Ada", "{run}");

    // Disabled mid-run.
    wait_mode(&s, "enabled", Duration::from_secs(2)).await;
    load_and_start(&s, &id, circle).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (st, _) = operate(&s, &id, "POST", "/api/motion/disable", None).await;
    assert_eq!(st, 200);
    let run = closed_run(&s, 3, Duration::from_secs(5)).await;
    assert_eq!(run["end_kind"], "disabled", "{run}");
    assert_eq!(run["end_reason"], "disabled mid-run by Ada", "{run}");

    // E-stop (a viewer's: its role and address, no lease).
    enable().await;
    load_and_start(&s, &id, circle).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (st, _) = call(&s, "POST", "/api/motion/estop", Some(VIEWER), None, None).await;
    assert_eq!(st, 200);
    let run = closed_run(&s, 4, Duration::from_secs(5)).await;
    assert_eq!(run["end_kind"], "estop", "{run}");
    assert_eq!(run["end_by"], "viewer@local", "{run}");
    assert_eq!(run["end_reason"], "e-stop by viewer@local", "{run}");
    let (st, body) = operate(&s, &id, "POST", "/api/motion/reset", None).await;
    assert_eq!(st, 200, "{body}");

    // A fault: a frozen encoder makes a following error.
    enable().await;
    load_and_start(&s, &id, circle).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let faults = s.station.faults.clone().expect("the simulated drive");
    faults.set_frozen_encoder(true);
    wait_mode(&s, "fault", Duration::from_secs(2)).await;
    let run = closed_run(&s, 5, Duration::from_secs(5)).await;
    faults.set_frozen_encoder(false);
    assert_eq!(run["end_kind"], "fault", "{run}");
    assert_eq!(run["end_fault"], "following-error", "{run}");
    let reason = run["end_reason"].as_str().unwrap();
    assert!(
        reason.starts_with("fault: following-error (following error ")
            && reason.contains(" mm > 3 mm limit for ")
            && reason.contains(", on NCT gains v1)"),
        "{reason}"
    );
    // The manifest says the same.
    let (_, manifest) = view(&s, &format!("/api/runs/{}", run["id"].as_str().unwrap())).await;
    assert_eq!(manifest["end_kind"], "fault", "{manifest}");
    assert_eq!(manifest["end_fault"], "following-error", "{manifest}");
    // The event log has every run's start and end, and how it ended.
    let ended = events_of(&s, "kind=run-ended").await;
    let ends: Vec<&str> = ended
        .iter()
        .map(|e| e["details"]["end_kind"].as_str().unwrap())
        .collect();
    assert_eq!(ends, ["completed", "stopped", "disabled", "estop", "fault"]);
    assert_eq!(events_of(&s, "kind=run-started").await.len(), 5);
}

/// Issue 33: an alarm reads in engineering terms — the value against its limit, for how
/// long, the controller and gains version in effect — with the same as values; the fault's
/// event in the log carries them too; and `GET /api/alarms` has the safety limits in effect.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_alarm_says_the_value_the_limit_how_long_and_the_gains() {
    let s = server();
    let id = enabled_with_lease(&s).await;
    load_and_start(&s, &id, r#"{"kind":"paper-circle"}"#).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let faults = s.station.faults.clone().expect("the simulated drive");
    faults.set_frozen_encoder(true);
    wait_mode(&s, "fault", Duration::from_secs(2)).await;
    wait_event(&s, "fault", Duration::from_secs(1)).await;
    faults.set_frozen_encoder(false);
    // The first fault (a second one may end the controlled stop).
    let fault = events_of(&s, "kind=fault").await[0].clone();
    let (st, alarms) = view(&s, "/api/alarms").await;
    assert_eq!(st, 200);
    let alarm = alarms["alarms"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["kind"] == "following-error")
        .unwrap_or_else(|| panic!("{alarms}"));
    let detail = alarm["detail"].as_str().unwrap();
    assert!(
        detail.starts_with("following error ")
            && detail.contains(" mm > 3 mm limit for ")
            && detail.ends_with(" ms, on NCT gains v1"),
        "{alarm}"
    );
    assert!(alarm["value"].as_f64().unwrap() > 0.003, "{alarm}");
    assert_eq!(alarm["limit"], 0.003, "{alarm}");
    assert!(alarm["held_s"].as_f64().unwrap() >= 0.02, "{alarm}");
    assert_eq!(alarm["value_meaning"], "error norm [m]", "{alarm}");
    assert_eq!(alarm["controller"], "nct", "{alarm}");
    assert_eq!(alarm["gains_version"], 1, "{alarm}");
    // The log's fault event: the same words and values.
    assert_eq!(fault["details"]["limit"], 0.003, "{fault}");
    assert_eq!(fault["details"]["fault"], "following-error", "{fault}");
    assert!(fault["text"].as_str().unwrap().contains(detail), "{fault}");
    // The limits in effect (the defaults), resolved against the robot and the drive.
    let limits = &alarms["limits"];
    assert_eq!(limits["following_error_m"], 0.003, "{limits}");
    assert_eq!(limits["following_error_timeout_s"], 0.02, "{limits}");
    assert_eq!(limits["max_joint_speed_rad_s"], 12.0, "{limits}");
    assert_eq!(limits["stop_time_limit_s"], 1.0, "{limits}");
    let torque = limits["torque_limit_nm"].as_f64().unwrap();
    assert!(
        torque > 0.0 && torque <= limits["robot_torque_limit_nm"].as_f64().unwrap(),
        "{limits}"
    );
    let fraction = limits["margin_fraction"].as_f64().unwrap();
    let serial = limits["min_sin_passive"].as_f64().unwrap();
    let path = limits["path_min_sin_passive"].as_f64().unwrap();
    assert!((serial - path * fraction).abs() < 1e-12, "{limits}");
    assert_eq!(
        limits["reactions"]["following-error"], "stop-then-torque-off",
        "{limits}"
    );
    assert_eq!(limits["reactions"]["joint-speed"], "torque-off", "{limits}");
}

/// Issue 33: the dashboard showed neither Foxglove's address nor the layout to import.
/// `GET /api/connect` says where Foxglove connects (nothing when the feed is off, as here) and
/// the shipped layout is served beside the dashboard, without a token (a plain link).
#[tokio::test]
async fn the_connect_panel_learns_foxglove_and_the_layout_is_served() {
    let s = server();
    let (st, connect) = view(&s, "/api/connect").await;
    assert_eq!(st, 200, "{connect}");
    assert!(connect["foxglove"].is_null(), "{connect}");
    assert!(connect["rerun"].is_null(), "{connect}");
    let (st, layout) = call(&s, "GET", "/trident-layout.json", None, None, None).await;
    assert_eq!(st, 200);
    assert!(layout.is_object(), "the layout is not JSON: {layout}");
    let shipped: Value =
        serde_json::from_str(include_str!("../../assets/foxglove/trident-layout.json")).unwrap();
    assert_eq!(layout, shipped);
}
