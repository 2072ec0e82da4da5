//! `trident fleet`: one page over every robot on the bus.
//!
//! The fleet's Zenoh session (a router by default, so robots connect to it with no other
//! process) finds robots by their liveliness tokens, follows their status, cycles and events
//! (sealed with the fleet's key: what does not open, or opens out of order, is dropped and
//! counted), and sends stop and e-stop signed with that key; a reply counts only when it is
//! signed, answers this very request (its nonce) and comes on the key of the robot it names. `app(state)` is the HTTP side (tested
//! with `oneshot`), `run(listener, state, shutdown)` serves it.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::Response;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Serialize;
use zenoh::Wait;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::sample::SampleKind;

use super::bus::{self, BusOptions};
use super::seal::{self, FleetKey, Freshness, REPLAY_WINDOW_MS};
use super::wire::{self, CommandReply, SignedRequest, Status};
use crate::config::valid_robot_name;
use crate::http::auth::{bearer_token, same};
use crate::http::error::ApiError;

/// Points kept per robot for the error sparkline (about 10 s at [`SPARK_HZ`]).
pub const SPARK_POINTS: usize = 250;
/// Sparkline points per second.
pub const SPARK_HZ: f64 = 25.0;
/// How long the fleet waits for a robot's reply to a command.
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// The last reply a robot gave the fleet, for its card.
#[derive(Debug, Clone, Serialize)]
pub struct LastReply {
    /// The reply.
    #[serde(flatten)]
    pub reply: CommandReply,
    /// When it came [ms since the Unix epoch].
    pub unix_ms: u64,
}

/// What the fleet knows of one robot.
#[derive(Debug, Default)]
struct RobotEntry {
    status: Option<Status>,
    status_at: Option<Instant>,
    statuses: u64,
    /// (control time [s], |e| [m]).
    spark: VecDeque<(f64, f64)>,
    last_spark_t: Option<f64>,
    cycles_received: u64,
    last_seq: Option<u64>,
    cycles_missing: u64,
    events: VecDeque<serde_json::Value>,
    last_reply: Option<LastReply>,
}

/// A robot as `GET /api/robots` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct RobotView {
    /// Its name on the bus.
    pub name: String,
    /// Its last status (none until the first arrives).
    pub status: Option<Status>,
    /// How old that status is [s].
    pub status_age_s: Option<f64>,
    /// Status messages received.
    pub statuses: u64,
    /// The error sparkline: control times [s].
    pub spark_t: Vec<f64>,
    /// The error sparkline: |e| [m].
    pub spark_error_m: Vec<f64>,
    /// Cycles received on its cycles channel.
    pub cycles_received: u64,
    /// Cycles missing between those received (gaps in `seq`).
    pub cycles_missing: u64,
    /// Its last events, newest last.
    pub events: Vec<serde_json::Value>,
    /// The last reply to a command from this page.
    pub last_reply: Option<LastReply>,
}

/// `GET /api/robots`.
#[derive(Debug, Clone, Serialize)]
pub struct RobotsResponse {
    /// The robots alive on the bus, by name.
    pub robots: Vec<RobotView>,
    /// Messages dropped: not sealed with the fleet's key, replayed, out of order or stale.
    pub rejected_messages: u64,
    /// Command replies not believed: unsigned, answering another request, or on another key.
    pub rejected_replies: u64,
}

/// `POST /api/stop-all`.
#[derive(Debug, Clone, Serialize)]
pub struct StopAllResponse {
    /// Every reply, one per robot that answered.
    pub replies: Vec<CommandReply>,
    /// Robots the fleet knew that did not answer within the timeout.
    pub no_reply: Vec<String>,
}

/// The fleet's robots, updated by the bus's callbacks.
#[derive(Debug, Default)]
pub struct Robots {
    robots: Mutex<BTreeMap<String, RobotEntry>>,
    fresh: Mutex<Freshness>,
    rejected_messages: std::sync::atomic::AtomicU64,
    rejected_replies: std::sync::atomic::AtomicU64,
}

impl Robots {
    /// A sealed message on `key_expr`: opened with `key`, taken once and in order, then
    /// handed to `handler`; anything else dropped and counted.
    pub fn sealed(
        &self,
        key: &FleetKey,
        key_expr: &str,
        payload: &[u8],
        handler: fn(&Self, &str, &[u8]),
    ) {
        let Some(robot) = bus::robot_of(key_expr) else {
            return;
        };
        let taken = seal::open(key, key_expr, payload).filter(|opened| {
            self.fresh
                .lock()
                .is_ok_and(|mut f| f.take(key_expr, opened))
        });
        match taken {
            Some(opened) => handler(self, robot, &opened.plaintext),
            None => {
                self.rejected_messages
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }
    }

    fn with<T>(&self, f: impl FnOnce(&mut BTreeMap<String, RobotEntry>) -> T) -> Option<T> {
        self.robots.lock().ok().map(|mut m| f(&mut m))
    }

    /// A robot's token appeared (`alive`) or went (its card goes with it).
    pub fn liveliness(&self, robot: &str, alive: bool) {
        self.with(|m| {
            if alive {
                m.entry(robot.to_string()).or_default();
            } else {
                m.remove(robot);
            }
        });
    }

    /// A status message (one older than the replay window is dropped: a sender session
    /// replayed from before).
    pub fn status(&self, robot: &str, payload: &[u8]) {
        let Ok(status) = serde_json::from_slice::<Status>(payload) else {
            return;
        };
        if status.unix_ms.abs_diff(crate::telemetry::unix_now_ms()) > REPLAY_WINDOW_MS {
            self.rejected_messages
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            return;
        }
        self.with(|m| {
            if let Some(e) = m.get_mut(robot) {
                e.status = Some(status);
                e.status_at = Some(Instant::now());
                e.statuses += 1;
            }
        });
    }

    /// A cycle batch: counted, gaps found, and |e| kept at [`SPARK_HZ`].
    pub fn cycles(&self, robot: &str, payload: &[u8]) {
        let Ok((_, rows)) = wire::decode_values(payload) else {
            return;
        };
        use wire::col;
        self.with(|m| {
            let Some(e) = m.get_mut(robot) else {
                return;
            };
            for v in rows {
                let s = v[col::SEQ] as u64;
                if let Some(last) = e.last_seq
                    && s > last + 1
                {
                    e.cycles_missing += s - last - 1;
                }
                e.last_seq = Some(s);
                e.cycles_received += 1;
                // A little under the interval, so that float steps never skip a cycle more.
                let t = v[col::T];
                let due = e
                    .last_spark_t
                    .is_none_or(|last| t < last || t - last >= 0.999 / SPARK_HZ);
                if due {
                    e.last_spark_t = Some(t);
                    e.spark.push_back((t, v[col::EX].hypot(v[col::EY])));
                    if e.spark.len() > SPARK_POINTS {
                        e.spark.pop_front();
                    }
                }
            }
        });
    }

    /// An event.
    pub fn event(&self, robot: &str, payload: &[u8]) {
        let Ok(event) = serde_json::from_slice::<serde_json::Value>(payload) else {
            return;
        };
        self.with(|m| {
            if let Some(e) = m.get_mut(robot) {
                e.events.push_back(event);
                if e.events.len() > 5 {
                    e.events.pop_front();
                }
            }
        });
    }

    fn reply(&self, reply: &CommandReply) {
        self.with(|m| {
            if let Some(e) = m.get_mut(&reply.robot) {
                e.last_reply = Some(LastReply {
                    reply: reply.clone(),
                    unix_ms: crate::telemetry::unix_now_ms(),
                });
            }
        });
    }

    /// The names known now.
    pub fn names(&self) -> Vec<String> {
        self.with(|m| m.keys().cloned().collect())
            .unwrap_or_default()
    }

    /// Every robot, by name.
    pub fn view(&self) -> RobotsResponse {
        let now = Instant::now();
        let robots = self
            .with(|m| {
                m.iter()
                    .map(|(name, e)| RobotView {
                        name: name.clone(),
                        status: e.status.clone(),
                        status_age_s: e.status_at.map(|at| now.duration_since(at).as_secs_f64()),
                        statuses: e.statuses,
                        spark_t: e.spark.iter().map(|p| p.0).collect(),
                        spark_error_m: e.spark.iter().map(|p| p.1).collect(),
                        cycles_received: e.cycles_received,
                        cycles_missing: e.cycles_missing,
                        events: e.events.iter().cloned().collect(),
                        last_reply: e.last_reply.clone(),
                    })
                    .collect()
            })
            .unwrap_or_default();
        let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
        RobotsResponse {
            robots,
            rejected_messages: load(&self.rejected_messages),
            rejected_replies: load(&self.rejected_replies),
        }
    }
}

/// The fleet page's state.
pub struct FleetState {
    /// The robots.
    pub robots: Arc<Robots>,
    /// The token callers of this API show.
    pub token: String,
    /// The fleet's key: requests signed, replies checked, messages opened with it.
    key: Arc<FleetKey>,
    session: zenoh::Session,
    listen: Vec<String>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// The bus could not be joined.
#[derive(Debug, thiserror::Error)]
#[error("fleet bus: {0}")]
pub struct BusError(String);

impl FleetState {
    /// Join the bus with `options` and follow every robot on it with `key`; callers of the
    /// API show `token`.
    pub fn open(options: &BusOptions, token: String, key: FleetKey) -> Result<Self, BusError> {
        let key = Arc::new(key);
        let config = bus::zenoh_config(options).map_err(BusError)?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| BusError(e.to_string()))?;
        let robots = Arc::new(Robots::default());
        let mut subscribers = Vec::new();
        let err = |e: zenoh::Error| BusError(e.to_string());
        {
            let robots = robots.clone();
            subscribers.push(
                session
                    .liveliness()
                    .declare_subscriber("trident/*")
                    .history(true)
                    .callback(move |s| {
                        if let Some(r) = bus::robot_of(s.key_expr().as_str()) {
                            robots.liveliness(r, s.kind() == SampleKind::Put);
                        }
                    })
                    .wait()
                    .map_err(err)?,
            );
        }
        type Handler = fn(&Robots, &str, &[u8]);
        let channels: [(&str, Handler); 3] = [
            ("trident/*/status", Robots::status),
            ("trident/*/cycles", Robots::cycles),
            ("trident/*/events", Robots::event),
        ];
        for (channel, handler) in channels {
            let (robots, key) = (robots.clone(), key.clone());
            subscribers.push(
                session
                    .declare_subscriber(channel)
                    .callback(move |s| {
                        robots.sealed(
                            &key,
                            s.key_expr().as_str(),
                            &s.payload().to_bytes(),
                            handler,
                        );
                    })
                    .wait()
                    .map_err(err)?,
            );
        }
        Ok(Self {
            robots,
            token,
            key,
            session,
            listen: options.listen.clone(),
            _subscribers: subscribers,
        })
    }

    /// Where this session listens (what robots connect to).
    pub fn listening(&self) -> &[String] {
        &self.listen
    }

    /// Send `command` (`stop`, `estop`) to `robot` (or `*`: every robot), signed with the
    /// fleet's key, and collect the replies that are genuine: signed, answering this request's
    /// nonce, on the key of the robot they name (and that robot the one asked).
    pub async fn command(&self, robot: &str, command: &str) -> Result<Vec<CommandReply>, ApiError> {
        let what = format!("cmd/{command}");
        let request = SignedRequest::new(&self.key, robot, &what, crate::telemetry::unix_now_ms())
            .map_err(ApiError::internal)?;
        let body = serde_json::to_vec(&request).map_err(ApiError::internal)?;
        let replies = self
            .session
            .get(bus::key(robot, &what))
            .payload(body)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(REPLY_TIMEOUT)
            .await
            .map_err(ApiError::internal)?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.into_result() else {
                continue;
            };
            let genuine = serde_json::from_slice::<CommandReply>(&sample.payload().to_bytes())
                .ok()
                .filter(|r| {
                    r.verify(&self.key)
                        && r.nonce == request.nonce
                        && r.command == command
                        && (robot == "*" || r.robot == robot)
                        && sample.key_expr().as_str() == bus::key(&r.robot, &what)
                });
            match genuine {
                Some(r) => {
                    self.robots.reply(&r);
                    out.push(r);
                }
                None => {
                    self.robots
                        .rejected_replies
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }
        Ok(out)
    }

    /// Leave the bus.
    pub fn close(&self) {
        let _ = self.session.close().wait();
    }
}

/// Shared state.
pub type SharedFleet = Arc<FleetState>;

fn authorize(state: &FleetState, headers: &HeaderMap) -> Result<(), ApiError> {
    let token = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(bearer_token)
        .map(str::trim);
    match token {
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "send `Authorization: Bearer TOKEN` (the fleet's token: --token-file)",
        )),
        Some(t) if same(t, &state.token) => Ok(()),
        Some(_) => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "unknown token",
        )),
    }
}

async fn robots(
    State(state): State<SharedFleet>,
    headers: HeaderMap,
) -> Result<Json<RobotsResponse>, ApiError> {
    authorize(&state, &headers)?;
    Ok(Json(state.robots.view()))
}

/// A robot's reply as this API's answer: 200 when it took the command, else the robot's
/// refusal (its code, 409).
fn one_reply(robot: &str, replies: Vec<CommandReply>) -> Result<Json<CommandReply>, ApiError> {
    let Some(reply) = replies.into_iter().find(|r| r.robot == robot) else {
        return Err(ApiError::new(
            StatusCode::GATEWAY_TIMEOUT,
            "no_reply",
            format!(
                "{robot} did not answer within {} s: use its own E-stop",
                REPLY_TIMEOUT.as_secs()
            ),
        ));
    };
    if reply.accepted {
        return Ok(Json(reply));
    }
    let (code, message) = reply
        .error
        .map(|e| (e.code, e.message))
        .unwrap_or_else(|| ("refused".into(), "refused".into()));
    Err(ApiError::conflict(
        "robot_refused",
        format!("{robot} refused ({code}): {message}"),
    ))
}

async fn robot_command(
    State(state): State<SharedFleet>,
    headers: HeaderMap,
    Path((name, command)): Path<(String, String)>,
) -> Result<Json<CommandReply>, ApiError> {
    authorize(&state, &headers)?;
    if wire::BusCommand::from_name(&command).is_none() {
        return Err(ApiError::not_found(format!(
            "no command {command:?}: stop, estop"
        )));
    }
    if !valid_robot_name(&name) || !state.robots.names().contains(&name) {
        return Err(ApiError::not_found(format!("no robot {name:?} on the bus")));
    }
    let replies = state.command(&name, &command).await?;
    one_reply(&name, replies)
}

async fn stop_all(
    State(state): State<SharedFleet>,
    headers: HeaderMap,
) -> Result<Json<StopAllResponse>, ApiError> {
    authorize(&state, &headers)?;
    let known = state.robots.names();
    let replies = state.command("*", "stop").await?;
    let no_reply = known
        .into_iter()
        .filter(|n| !replies.iter().any(|r| &r.robot == n))
        .collect();
    Ok(Json(StopAllResponse { replies, no_reply }))
}

/// The page's files, embedded (`fleet.js` an ES module that imports the dashboard's `api.js`).
const FILES: [(&str, &str, &[u8]); 4] = [
    (
        "fleet.html",
        "text/html; charset=utf-8",
        include_bytes!("../../../web/fleet.html"),
    ),
    (
        "fleet.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/fleet.js"),
    ),
    (
        "api.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../../web/api.js"),
    ),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_bytes!("../../../web/style.css"),
    ),
];

const CSP: &str = "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; \
     object-src 'none'; frame-ancestors 'none'";

fn file(name: &str) -> Result<Response, ApiError> {
    crate::http::assets::serve_from(&FILES, name, CSP)
}

/// The router.
pub fn app(state: SharedFleet) -> Router {
    Router::new()
        .route("/", get(|| async { file("fleet.html") }))
        .route("/fleet.js", get(|| async { file("fleet.js") }))
        .route("/api.js", get(|| async { file("api.js") }))
        .route("/style.css", get(|| async { file("style.css") }))
        .route(
            "/healthz",
            get(|| async { Json(serde_json::json!({"ok": true})) }),
        )
        .route("/api/robots", get(robots))
        .route("/api/robots/{name}/{command}", post(robot_command))
        .route("/api/stop-all", post(stop_all))
        .fallback(|| async { ApiError::not_found("no such route") })
        .layer(axum::middleware::from_fn(crate::http::error::one_shape))
        .with_state(state)
}

/// Serve `state` on `listener` until `shutdown` resolves.
pub async fn run(
    listener: tokio::net::TcpListener,
    state: SharedFleet,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, app(state))
        .with_graceful_shutdown(shutdown)
        .await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_row::RunRow;
    use trident_runtime::Sample;

    fn batch(seqs: impl Iterator<Item = u64>, error_m: f64) -> Vec<u8> {
        let mut w = wire::BatchWriter::with_capacity(8);
        for seq in seqs {
            let mut s = Sample {
                seq,
                time_s: seq as f64 * 0.002,
                ..Sample::default()
            };
            s.error_m.x = error_m;
            w.push(&RunRow::from_sample(&s));
        }
        w.finish(wire::BatchHeader::default()).to_vec()
    }

    #[test]
    fn cards_follow_liveliness_and_count_the_cycles_that_did_not_arrive() {
        let robots = Robots::default();
        robots.cycles("r1", &batch(1..=5, 0.001));
        assert!(robots.view().robots.is_empty(), "no card before the token");
        robots.liveliness("r1", true);
        robots.cycles("r1", &batch(1..=5, 0.001));
        robots.cycles("r1", &batch(9..=10, 0.002));
        let v = robots.view();
        assert_eq!(v.robots.len(), 1);
        assert_eq!(v.robots[0].cycles_received, 7);
        assert_eq!(v.robots[0].cycles_missing, 3);
        // 25 Hz of 500 Hz: the first cycle, then one every 20 cycles at most.
        assert_eq!(v.robots[0].spark_error_m, vec![0.001]);
        robots.liveliness("r1", false);
        assert!(robots.view().robots.is_empty());
    }

    #[test]
    fn the_sparkline_keeps_25_points_a_second_for_10_seconds() {
        let robots = Robots::default();
        robots.liveliness("r", true);
        for k in 0..100 {
            robots.cycles("r", &batch(k * 50 + 1..=(k + 1) * 50, 0.001));
        }
        let v = &robots.view().robots[0];
        assert_eq!(v.cycles_received, 5000);
        assert_eq!(v.cycles_missing, 0);
        assert_eq!(v.spark_t.len(), SPARK_POINTS);
        let dt = v.spark_t[1] - v.spark_t[0];
        assert!((dt - 0.04).abs() < 1e-9, "{dt}");
    }

    #[test]
    fn a_refusal_keeps_the_robots_code_and_no_reply_says_so() {
        let refused = CommandReply {
            robot: "r1".into(),
            command: "estop".into(),
            accepted: false,
            error: Some(wire::CommandRefusal {
                code: "unauthorized".into(),
                message: "unknown token".into(),
            }),
            mode: None,
            received_cycle: None,
            nonce: String::new(),
            unix_ms: 0,
            mac: String::new(),
        };
        let e = one_reply("r1", vec![refused]).unwrap_err();
        assert_eq!(e.status, StatusCode::CONFLICT);
        assert!(e.message.contains("unauthorized"), "{}", e.message);
        let e = one_reply("r2", vec![]).unwrap_err();
        assert_eq!(e.status, StatusCode::GATEWAY_TIMEOUT);
    }
}
