//! The server's configuration file (TOML), its defaults and its validation.
//!
//! Every key is optional; a missing key takes its default (see `assets/trident.toml`, the
//! commented default). Unknown keys and out-of-range values stop start-up with the key's name.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trident_control::ControllerKind;

use trident_runtime::RuntimeConfig;
mod fleet;
mod rerun_target;

pub use fleet::{BusOptions, FleetConfig, ZenohMode, valid_endpoint, valid_robot_name};

pub use rerun_target::{
    DEFAULT_VIEWER_URL, RERUN_AVAILABLE, RERUN_UNAVAILABLE, RerunTarget, TargetError,
};

/// Tokens of the two roles.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// Operator token (none: generated at start-up and printed).
    pub operator_token: Option<String>,
    /// Viewer token (none: generated at start-up and printed).
    pub viewer_token: Option<String>,
}

/// The live stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamConfig {
    /// Origins allowed to open the WebSocket besides the server's own (e.g.
    /// `http://localhost:5173`). Clients that send no Origin (scripts) are allowed.
    pub allowed_origins: Vec<String>,
    /// Frame rate when the client asks for none [Hz].
    pub default_rate_hz: f64,
    /// Highest frame rate a client may ask for [Hz].
    pub max_rate_hz: f64,
    /// Frames queued per client before new ones are dropped.
    pub client_queue_frames: usize,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            allowed_origins: Vec::new(),
            default_rate_hz: 50.0,
            max_rate_hz: 500.0,
            client_queue_frames: 64,
        }
    }
}

/// HTTP limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Largest request body [bytes].
    pub body_limit_bytes: usize,
    /// Sustained mutating requests per client [1/s].
    pub rate_limit_per_s: f64,
    /// Burst of mutating requests per client.
    pub rate_limit_burst: f64,
    /// A request's headers must arrive within this long of the connection opening or of the
    /// previous response (also the keep-alive idle limit) [s].
    pub header_read_timeout_s: f64,
    /// A request's body must arrive within this long of its headers [s].
    pub body_read_timeout_s: f64,
    /// A connection on which no byte moved either way for this long is closed (downloads and
    /// WebSockets included: a client that stops reading) [s].
    pub idle_timeout_s: f64,
    /// Connections served at once, at most; lowered at start-up to fit the file-descriptor
    /// limit.
    pub max_connections: usize,
    /// Connections from one client address served at once, at most.
    pub max_connections_per_client: usize,
    /// Connections beyond the caps that are still read, but only to stop or e-stop (the rest
    /// answer 503), so the robot can be stopped while the server is full; at most 4 of them
    /// per client address.
    pub stop_reserve_connections: usize,
    /// CPU-bound and file jobs (validation and preview, snapshots, run files) running at once.
    pub max_jobs: usize,
    /// Jobs waiting for one of those slots; beyond them a request answers 503 at once.
    pub max_queued_jobs: usize,
    /// PEM certificate chain: serve HTTPS and WSS (with `tls_key`).
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of `tls_cert`.
    pub tls_key: Option<PathBuf>,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            body_limit_bytes: 64 * 1024,
            rate_limit_per_s: 50.0,
            rate_limit_burst: 100.0,
            header_read_timeout_s: 10.0,
            body_read_timeout_s: 10.0,
            idle_timeout_s: 60.0,
            max_connections: 1024,
            max_connections_per_client: 256,
            stop_reserve_connections: 32,
            max_jobs: 2,
            max_queued_jobs: 16,
            tls_cert: None,
            tls_key: None,
        }
    }
}

/// The control lease.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LeaseConfig {
    /// A lease expires this long after it was taken or last renewed [s].
    pub ttl_s: f64,
}

impl Default for LeaseConfig {
    fn default() -> Self {
        Self { ttl_s: 30.0 }
    }
}

/// The run recorder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Data reaches the disk (flushed and fsynced) at least this often [s]: a server killed
    /// mid-run loses at most about this much of the run (0.1 s, 50 cycles at 2 ms, by default;
    /// it was 1 s).
    pub flush_interval_s: f64,
    /// Free space the runs directory must have for a run to start [bytes].
    pub min_free_bytes: u64,
    /// With less than that free: `false` refuses Start (507, saying why); `true` lets the robot
    /// run without a recording (an alarm and an event say so).
    pub allow_unrecorded: bool,
    /// Recorded runs kept: when a run ends (and at start-up) beyond this many closed runs,
    /// the oldest are deleted (0: no limit). 1000 by default.
    pub max_runs: usize,
    /// The runs directory kept under this size: when a run ends (and at start-up) the oldest
    /// runs are deleted until it fits, never the run being recorded nor the newest closed one
    /// [bytes] (0: no limit). 2 GiB by default: about an hour of back-to-back 2 ms circles
    /// (a circle run is about 0.5 MB of CSV and MCAP).
    pub max_total_bytes: u64,
    /// Also record each run as `run.mcap` (the live Foxglove view's channels).
    pub mcap: bool,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            flush_interval_s: 0.1,
            min_free_bytes: 64 << 20,
            allow_unrecorded: false,
            max_runs: 1000,
            max_total_bytes: 2 << 30,
            mcap: true,
        }
    }
}

/// The rerun sink (`--rerun` on the command line overrides `target`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RerunConfig {
    /// `off`, `spawn`, `connect`, `connect=URL` or `save=FILE`.
    pub target: RerunTarget,
    /// Cycles reach the viewer at least this often [s].
    pub batch_interval_s: f64,
    /// Most cycles per batch.
    pub batch_cycles: usize,
    /// Data the rerun SDK may hold for a slow viewer before the sink waits and the sample ring
    /// drops for it [bytes].
    pub max_bytes_in_flight: u64,
    /// A lost viewer is dialled again this often, and an unreachable one reported after this
    /// long [s].
    pub retry_interval_s: f64,
}

impl Default for RerunConfig {
    fn default() -> Self {
        Self {
            target: RerunTarget::Off,
            batch_interval_s: 0.05,
            batch_cycles: 500,
            max_bytes_in_flight: 16 << 20,
            retry_interval_s: 2.0,
        }
    }
}

/// The live Foxglove view (`--foxglove` on the command line overrides `listen` and `off`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FoxgloveConfig {
    /// HOST:PORT of the Foxglove WebSocket server (port 0 picks a free one). The protocol has
    /// no authentication: keep it on loopback and reach it over SSH (see the README).
    pub listen: String,
    /// No Foxglove server at all.
    pub off: bool,
    /// Each client's queue [messages] (two per cycle): beyond it, that client's oldest
    /// messages are dropped (1024 holds about 1 s at 2 ms).
    pub backlog_messages: usize,
}

impl Default for FoxgloveConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8765".into(),
            off: false,
            backlog_messages: 1024,
        }
    }
}

/// The triggered scope and the flight recorder (`[scope]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScopeConfig {
    /// The history kept in memory of every cycle [s]: what the flight recorder writes before
    /// a fault or e-stop, and the longest pre-trigger part of a capture; 0 turns the flight
    /// recorder off (captures then have no pre-trigger part). 10 s by default: at 2 ms, 5000
    /// cycles of `size_of::<RunRow>()` bytes each (README: the memory bound).
    pub flight_recorder_s: f64,
    /// What the flight recorder keeps after the fault or e-stop [s].
    pub flight_post_s: f64,
    /// Captures kept, on disk and listed (the oldest finished go first).
    pub max_captures: usize,
    /// No scope thread at all: no captures, no flight recorder.
    pub off: bool,
}

impl Default for ScopeConfig {
    fn default() -> Self {
        Self {
            flight_recorder_s: 10.0,
            flight_post_s: 1.0,
            max_captures: 64,
            off: false,
        }
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Address to listen on (loopback by default).
    pub listen: String,
    /// Robot description file (none: the shipped one).
    pub robot: Option<PathBuf>,
    /// Plant preset (`ideal`, `frictionless`, `paper`) or plant file for the simulated robot.
    pub plant: String,
    /// Where recorded runs go.
    pub runs_dir: PathBuf,
    /// The controller at start-up (with its default gains).
    pub controller: ControllerKind,
    /// The real-time runtime: period, limits, fault reactions, stop, jog.
    pub runtime: RuntimeConfig,
    /// Tokens.
    pub auth: AuthConfig,
    /// The WebSocket stream.
    pub stream: StreamConfig,
    /// HTTP limits.
    pub http: HttpConfig,
    /// The control lease.
    pub lease: LeaseConfig,
    /// The run recorder.
    pub recorder: RecorderConfig,
    /// The rerun sink.
    pub rerun: RerunConfig,
    /// The live Foxglove view.
    pub foxglove: FoxgloveConfig,
    /// The triggered scope and the flight recorder.
    pub scope: ScopeConfig,
    /// The drive: the simulated robot or EtherCAT servo drives.
    pub drive: trident_ethercat::DriveConfig,
    /// This robot on a fleet's Zenoh bus.
    pub fleet: FleetConfig,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
            robot: None,
            plant: "paper".into(),
            runs_dir: "runs".into(),
            controller: ControllerKind::Nct,
            runtime: RuntimeConfig::default(),
            auth: AuthConfig::default(),
            stream: StreamConfig::default(),
            http: HttpConfig::default(),
            lease: LeaseConfig::default(),
            recorder: RecorderConfig::default(),
            rerun: RerunConfig::default(),
            foxglove: FoxgloveConfig::default(),
            scope: ScopeConfig::default(),
            drive: trident_ethercat::DriveConfig::default(),
            fleet: FleetConfig::default(),
        }
    }
}

/// The configuration is unusable; the message names the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// The file could not be read.
    #[error("cannot read configuration {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid TOML for this schema (unknown key, wrong type); toml's message names the key.
    #[error("configuration {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message.
        message: String,
    },
    /// A value is out of range.
    #[error("configuration: `{key}` {reason}")]
    Invalid {
        /// The key, e.g. `http.rate_limit_per_s`.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

/// What a token must be (the robots' and the fleet page's alike).
pub const TOKEN_RULE: &str = "must be at least 8 characters without spaces";

/// Whether `token` follows [`TOKEN_RULE`].
pub fn usable_token(token: &str) -> bool {
    token.len() >= 8 && !token.chars().any(|c| c.is_whitespace() || c.is_control())
}

/// Lowest stream rate [Hz]: slower clients poll `/api/state` (and `1 / rate` stays a sane
/// interval).
pub const MIN_STREAM_RATE_HZ: f64 = 1.0;

fn invalid(key: &str, reason: impl Into<String>) -> ConfigFileError {
    ConfigFileError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigFileError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("must be finite and positive, got {v}"),
        ))
    }
}

impl ServerConfig {
    /// Parse TOML text (`path` only names the source in errors).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigFileError> {
        toml::from_str(text).map_err(|e| ConfigFileError::Parse {
            path: path.into(),
            // toml's message is several lines (the line at fault, a caret under the spot):
            // kept as they are, never flattened into one.
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// Read and parse a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.into(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Check every value; the error names the first bad key.
    pub fn validate(&self) -> Result<(), ConfigFileError> {
        // HOST:PORT, where HOST is an address or a name the resolver knows (`localhost:8080`).
        let resolves = std::net::ToSocketAddrs::to_socket_addrs(self.listen.as_str())
            .is_ok_and(|mut addrs| addrs.next().is_some());
        if !resolves {
            return Err(invalid(
                "listen",
                format!(
                    "must be HOST:PORT (an address or a known name, e.g. 127.0.0.1:8080 or \
                     localhost:8080), got {:?}",
                    self.listen
                ),
            ));
        }
        self.runtime
            .validate()
            .map_err(|e| invalid(&format!("runtime.{}", e.key), e.reason))?;
        for (key, token) in [
            ("auth.operator_token", &self.auth.operator_token),
            ("auth.viewer_token", &self.auth.viewer_token),
        ] {
            if let Some(t) = token
                && !usable_token(t)
            {
                return Err(invalid(key, TOKEN_RULE));
            }
        }
        if self.auth.operator_token.is_some() && self.auth.operator_token == self.auth.viewer_token
        {
            return Err(invalid(
                "auth.viewer_token",
                "must differ from the operator token",
            ));
        }
        for (key, hz) in [
            ("stream.default_rate_hz", self.stream.default_rate_hz),
            ("stream.max_rate_hz", self.stream.max_rate_hz),
        ] {
            if !(hz.is_finite() && hz >= MIN_STREAM_RATE_HZ) {
                return Err(invalid(
                    key,
                    format!("must be at least {} Hz, got {hz}", MIN_STREAM_RATE_HZ),
                ));
            }
        }
        if self.stream.default_rate_hz > self.stream.max_rate_hz {
            return Err(invalid(
                "stream.default_rate_hz",
                "must not exceed stream.max_rate_hz",
            ));
        }
        if self.stream.client_queue_frames == 0 {
            return Err(invalid("stream.client_queue_frames", "must be at least 1"));
        }
        for (i, origin) in self.stream.allowed_origins.iter().enumerate() {
            if !(origin.starts_with("http://") || origin.starts_with("https://")) {
                return Err(invalid(
                    &format!("stream.allowed_origins[{i}]"),
                    format!("must start with http:// or https://, got {origin:?}"),
                ));
            }
        }
        if self.http.body_limit_bytes < 1024 {
            return Err(invalid("http.body_limit_bytes", "must be at least 1024"));
        }
        positive("http.rate_limit_per_s", self.http.rate_limit_per_s)?;
        if !(self.http.rate_limit_burst.is_finite() && self.http.rate_limit_burst >= 1.0) {
            return Err(invalid("http.rate_limit_burst", "must be at least 1"));
        }
        for (key, s) in [
            (
                "http.header_read_timeout_s",
                self.http.header_read_timeout_s,
            ),
            ("http.body_read_timeout_s", self.http.body_read_timeout_s),
            ("http.idle_timeout_s", self.http.idle_timeout_s),
        ] {
            if !(s.is_finite() && (0.1..=3600.0).contains(&s)) {
                return Err(invalid(
                    key,
                    format!("must be between 0.1 and 3600 s, got {s}"),
                ));
            }
        }
        for (key, n) in [
            ("http.max_connections", self.http.max_connections),
            (
                "http.max_connections_per_client",
                self.http.max_connections_per_client,
            ),
            ("http.max_jobs", self.http.max_jobs),
        ] {
            if n == 0 {
                return Err(invalid(key, "must be at least 1"));
            }
        }
        if self.http.tls_cert.is_some() != self.http.tls_key.is_some() {
            return Err(invalid(
                if self.http.tls_cert.is_some() {
                    "http.tls_key"
                } else {
                    "http.tls_cert"
                },
                "HTTPS needs both tls_cert and tls_key",
            ));
        }
        positive("lease.ttl_s", self.lease.ttl_s)?;
        positive("recorder.flush_interval_s", self.recorder.flush_interval_s)?;
        if !(self.scope.flight_recorder_s.is_finite()
            && (0.0..=120.0).contains(&self.scope.flight_recorder_s))
        {
            return Err(invalid(
                "scope.flight_recorder_s",
                format!(
                    "must be between 0 and 120 s, got {}",
                    self.scope.flight_recorder_s
                ),
            ));
        }
        if !(self.scope.flight_post_s.is_finite()
            && (0.0..=60.0).contains(&self.scope.flight_post_s))
        {
            return Err(invalid(
                "scope.flight_post_s",
                format!(
                    "must be between 0 and 60 s, got {}",
                    self.scope.flight_post_s
                ),
            ));
        }
        if self.scope.max_captures == 0 {
            return Err(invalid("scope.max_captures", "must be at least 1"));
        }
        if !(self.rerun.batch_interval_s.is_finite()
            && (0.001..=1.0).contains(&self.rerun.batch_interval_s))
        {
            return Err(invalid(
                "rerun.batch_interval_s",
                format!(
                    "must be between 0.001 and 1 s, got {}",
                    self.rerun.batch_interval_s
                ),
            ));
        }
        if !(1..=100_000).contains(&self.rerun.batch_cycles) {
            return Err(invalid(
                "rerun.batch_cycles",
                "must be between 1 and 100000",
            ));
        }
        self.drive
            .validate()
            .map_err(|e| invalid(&format!("drive.{}", e.key), e.reason))?;
        if self.rerun.max_bytes_in_flight < 1 << 20 {
            return Err(invalid(
                "rerun.max_bytes_in_flight",
                "must be at least 1 MiB",
            ));
        }
        positive("rerun.retry_interval_s", self.rerun.retry_interval_s)?;
        if self.rerun.target != RerunTarget::Off && !RERUN_AVAILABLE {
            return Err(invalid("rerun.target", RERUN_UNAVAILABLE));
        }
        if !self.foxglove.off {
            let resolves = std::net::ToSocketAddrs::to_socket_addrs(self.foxglove.listen.as_str())
                .is_ok_and(|mut addrs| addrs.next().is_some());
            if !resolves {
                return Err(invalid(
                    "foxglove.listen",
                    format!("must be HOST:PORT, got {:?}", self.foxglove.listen),
                ));
            }
        }
        if !(16..=1 << 20).contains(&self.foxglove.backlog_messages) {
            return Err(invalid(
                "foxglove.backlog_messages",
                "must be between 16 and 1048576",
            ));
        }
        self.fleet.validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_default_file_parses_to_the_defaults() {
        let text = include_str!("../../../assets/trident.toml");
        let c = ServerConfig::from_toml_str(text, Path::new("trident.toml")).unwrap();
        c.validate().unwrap();
        assert_eq!(c, ServerConfig::default());
    }

    /// Issue 33: the simulated drive's watchdog defaults to 125 periods (250 ms at the default
    /// 2 ms), in the code and in the shipped file, so that a shared host's stalls (up to about
    /// 100 ms) do not fault the simulated robot; 3 (a real drive's) is still accepted.
    #[test]
    fn the_simulated_drives_default_watchdog_is_250_ms_of_periods() {
        let c = ServerConfig::default();
        assert_eq!(c.drive.sim_watchdog_periods, 125);
        let watchdog_s = f64::from(c.drive.sim_watchdog_periods) * c.runtime.period_s;
        assert!((watchdog_s - 0.25).abs() < 1e-12, "{watchdog_s}");
        let text = include_str!("../../../assets/trident.toml");
        assert!(text.contains("\nsim_watchdog_periods = 125\n"));
        let strict =
            ServerConfig::from_toml_str("[drive]\nsim_watchdog_periods = 3\n", Path::new("x.toml"))
                .unwrap();
        strict.validate().unwrap();
        assert_eq!(strict.drive.sim_watchdog_periods, 3);
    }

    /// Issue 33: a file that is not TOML keeps toml's lines: where, the line at fault with a
    /// caret under the spot, what is wrong.
    #[test]
    fn regression_toml_errors_kept_their_line_breaks() {
        let e = ServerConfig::from_toml_str("[http]\nrate_limit_per_s = \n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("configuration x.toml: TOML parse error at line 2"),
            "{e}"
        );
        assert!(e.lines().count() >= 4, "{e}");
        assert!(
            e.lines().any(|l| l.starts_with("2 | rate_limit_per_s =")),
            "{e}"
        );
        assert!(
            e.lines()
                .any(|l| l.trim_start().starts_with('|') && l.trim_end().ends_with('^')),
            "{e}"
        );
        assert!(!e.ends_with('\n'), "{e:?}");
    }

    #[test]
    fn errors_name_the_key() {
        let p = Path::new("x.toml");
        let e = ServerConfig::from_toml_str("[http]\nrate_limit = 5\n", p).unwrap_err();
        assert!(e.to_string().contains("rate_limit"), "{e}");
        let c =
            ServerConfig::from_toml_str("[runtime.limits]\nfollowing_error_m = -1\n", p).unwrap();
        let e = c.validate().unwrap_err();
        assert!(
            e.to_string().contains("runtime.limits.following_error_m"),
            "{e}"
        );
        let c = ServerConfig::from_toml_str("listen = \"localhost\"\n", p).unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("`listen`"));
        let e = ServerConfig::from_toml_str("[rerun]\ntarget = \"safe=x.rrd\"\n", p).unwrap_err();
        assert!(e.to_string().contains("save=FILE"), "{e}");
        let c = ServerConfig::from_toml_str("[rerun]\ntarget = \"save=x.rrd\"\n", p).unwrap();
        assert_eq!(
            c.rerun.target,
            RerunTarget::Save {
                path: "x.rrd".into()
            }
        );
    }
}
