//! `trident serve`: the loop on the simulated robot, the recorder, and the web server.

use std::path::PathBuf;

/// `println!` that never panics: a closed standard output (the banner piped into a program
/// that has exited) made the SIGTERM handler panic before it stopped the robot.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

use std::sync::Arc;
use std::time::Duration;

use super::CliError;
use crate::api::tls::{self, Tls};
use crate::api::{self, AppState, connections};
use crate::config::ServerConfig;
use crate::fleet::node::FleetAccess;
use crate::http::auth::{Tokens, generate_token};
use crate::station::{Station, StationOptions};
use crate::viewer::RerunTarget;
use trident_runtime as runtime;

/// `trident serve`.
#[derive(Debug, Default, clap::Args)]
pub struct ServeArgs {
    /// Configuration file (TOML; see assets/trident.toml). Flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Listen address, HOST:PORT (port 0 picks a free one) [default: 127.0.0.1:8080, `listen`].
    #[arg(long)]
    pub listen: Option<String>,
    /// Where recorded runs go [default: runs, `runs_dir`].
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// Operator token, at least 8 characters (else TRIDENT_OPERATOR_TOKEN, the file, or
    /// generated).
    #[arg(long)]
    pub operator_token: Option<String>,
    /// Viewer token, at least 8 characters (else TRIDENT_VIEWER_TOKEN, the file, or
    /// generated).
    #[arg(long)]
    pub viewer_token: Option<String>,
    /// Plant preset (ideal, frictionless, paper, asymmetric) or plant TOML file for the simulated robot
    /// [default: paper, `plant`].
    #[arg(long)]
    pub plant: Option<String>,
    /// Robot description TOML [default: the shipped robot, `robot`].
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Control period [s] (0.00025–0.01) [default: 0.002, `[runtime] period_s`].
    #[arg(long)]
    pub period_s: Option<f64>,
    /// Every control cycle to rerun: off, spawn, connect, connect=URL or save=FILE.rrd
    /// [default: off, `[rerun] target`].
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<crate::viewer::RerunTarget>,
    /// The live Foxglove view: HOST:PORT of its WebSocket server (port 0 picks one), or off
    /// [default: 127.0.0.1:8765, `[foxglove] listen`].
    #[arg(long, value_name = "HOST:PORT|off")]
    pub foxglove: Option<String>,
    /// PEM certificate chain: serve HTTPS and WSS (with --tls-key).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Serve HTTPS with a certificate generated now, for a lab: it is written (without its
    /// key) to FILE for clients to trust, and its fingerprint is printed.
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "trident-cert.pem",
        conflicts_with_all = ["tls_cert", "tls_key"])]
    pub tls_self_signed: Option<PathBuf>,
    /// This robot's name on the fleet's Zenoh bus (trident/<NAME>/…): puts it on the fleet
    /// [default: on no fleet, `[fleet] robot`].
    #[arg(long, value_name = "NAME")]
    pub fleet_robot: Option<String>,
    /// A Zenoh endpoint to reach the fleet by, e.g. tcp/127.0.0.1:7447 (the fleet page's
    /// router); repeatable [default: tcp/127.0.0.1:7447, `[fleet] connect`].
    #[arg(long, value_name = "ENDPOINT")]
    pub fleet_connect: Vec<String>,
    /// The fleet's key file (the one `trident fleet --key-file FILE` writes) [default:
    /// `[fleet] key_file`].
    #[arg(long, value_name = "FILE")]
    pub fleet_key_file: Option<PathBuf>,
    /// The drive (--drive sim|ethercat, --interface IFACE); flags override `[drive]`.
    #[command(flatten)]
    pub drive: super::drive::DriveFlags,
    /// Log lines on standard error: human or json (one object per line).
    #[arg(long, value_name = "FORMAT", default_value = "human")]
    pub log_format: crate::logging::LogFormat,
    /// Run the loop in the normal scheduler with its memory not locked (by default it asks
    /// for SCHED_FIFO and locked memory, which the OS grants to root or CAP_SYS_NICE and
    /// CAP_IPC_LOCK).
    #[arg(long)]
    pub no_realtime: bool,
}

/// The configuration from the file (if any), then the flags and the environment.
pub fn resolve_config(args: &ServeArgs) -> Result<ServerConfig, CliError> {
    let mut config = match &args.config {
        Some(path) => ServerConfig::from_file(path).map_err(CliError::bad)?,
        None => ServerConfig::default(),
    };
    if let Some(l) = &args.listen {
        config.listen = l.clone();
    }
    if let Some(d) = &args.runs_dir {
        config.runs_dir = d.clone();
    }
    if let Some(p) = &args.plant {
        config.plant = p.clone();
    }
    if let Some(r) = &args.robot {
        config.robot = Some(r.clone());
    }
    if let Some(p) = args.period_s {
        config.runtime.period_s = p;
    }
    if let Some(t) = &args.rerun {
        config.rerun.target = t.clone();
    }
    match args.foxglove.as_deref() {
        Some("off") => config.foxglove.off = true,
        Some(listen) => {
            config.foxglove.listen = listen.to_string();
            config.foxglove.off = false;
        }
        None => {}
    }
    if let Some(name) = &args.fleet_robot {
        config.fleet.robot = Some(name.clone());
    }
    if !args.fleet_connect.is_empty() {
        config.fleet.bus.connect = args.fleet_connect.clone();
    }
    if let Some(file) = &args.fleet_key_file {
        config.fleet.key_file = Some(file.clone());
    }
    args.drive.apply(&mut config.drive);
    if args.no_realtime {
        config.runtime.realtime = config.runtime.realtime.without_realtime();
    }
    if let (Some(cert), Some(key)) = (&args.tls_cert, &args.tls_key) {
        config.http.tls_cert = Some(cert.clone());
        config.http.tls_key = Some(key.clone());
    }
    if args.tls_self_signed.is_some() {
        config.http.tls_cert = None;
        config.http.tls_key = None;
    }
    let env = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
    if let Some(t) = args
        .operator_token
        .clone()
        .or_else(|| env("TRIDENT_OPERATOR_TOKEN"))
    {
        config.auth.operator_token = Some(t);
    }
    if let Some(t) = args
        .viewer_token
        .clone()
        .or_else(|| env("TRIDENT_VIEWER_TOKEN"))
    {
        config.auth.viewer_token = Some(t);
    }
    config.validate().map_err(CliError::bad)?;
    Ok(config)
}

/// Resolves once the loop thread has died (checked every 50 ms), with why.
async fn loop_death(station: &Station) -> String {
    loop {
        if let Some(why) = station.runtime.loop_failure() {
            return why.to_string();
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn shutdown_signal() {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = terminate => {}
    }
}

/// HTTPS from the configured files, or a certificate generated for `--tls-self-signed` (its
/// PEM written to the file named, for clients to trust); `None` for plain HTTP.
fn tls_setup(args: &ServeArgs, config: &ServerConfig) -> Result<Option<Tls>, CliError> {
    if let Some(file) = &args.tls_self_signed {
        let host = config
            .listen
            .parse::<std::net::SocketAddr>()
            .map(|a| a.ip().to_string())
            .or_else(|_| {
                config
                    .listen
                    .rsplit_once(':')
                    .map(|(h, _)| h.to_string())
                    .ok_or(())
            })
            .unwrap_or_default();
        let mut names = vec!["localhost".to_string(), "127.0.0.1".into(), "::1".into()];
        if !host.is_empty() && !names.contains(&host) && host != "0.0.0.0" && host != "::" {
            names.push(host);
        }
        let (tls, pem) = tls::self_signed(&names).map_err(CliError::bad)?;
        std::fs::write(file, pem)
            .map_err(|e| CliError::bad(format!("cannot write {}: {e}", file.display())))?;
        return Ok(Some(tls));
    }
    match (&config.http.tls_cert, &config.http.tls_key) {
        (Some(cert), Some(key)) => tls::load(cert, key).map(Some).map_err(CliError::bad),
        _ => Ok(None),
    }
}

/// Why `listen` cannot be listened on, in the operator's terms (bad input: exit 2).
fn listen_error(listen: &str, e: &std::io::Error) -> CliError {
    match e.kind() {
        std::io::ErrorKind::AddrInUse => CliError::bad(format!(
            "{listen} is in use: another program listens there ({e}); stop it, or give \
             --listen another port (port 0 picks a free one)"
        )),
        _ => CliError::bad(format!("cannot listen on {listen}: {e}")),
    }
}

/// The work runtime: handlers and their blocking jobs. Its threads are SCHED_BATCH, so the
/// accept thread (which also answers stop and e-stop) wins every wake-up against them.
fn work_runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .on_thread_start(|| {
            use thread_priority::unix::{
                NormalThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
                thread_native_id,
            };
            let _ = set_thread_priority_and_policy(
                thread_native_id(),
                thread_priority::ThreadPriority::Crossplatform(0u8.try_into().unwrap_or_default()),
                ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Batch),
            );
        })
        .build()
}

/// Run the command: configuration → the listener (a port in use stops it here, before the loop
/// starts) → [`Station::start`] → [`api::run`] → [`Station::stop`].
pub fn run(args: &ServeArgs) -> Result<(), CliError> {
    crate::logging::init(args.log_format);
    let mut config = resolve_config(args)?;
    // First, before the threads that must stay off the loop's CPU start (they inherit it).
    runtime::realtime::partition(&mut config.runtime.realtime);
    let tls = tls_setup(args, &config)?;
    // Every connection holds a descriptor: room for the connection caps (which are lowered to
    // fit whatever limit remains).
    let fd_limit = connections::raise_fd_limit();
    // A token given in the configuration, on the command line or in the environment is the
    // operator's own secret: never printed back. Generated ones are printed once, below.
    let token = |given: &Option<String>| -> Result<(String, bool), CliError> {
        match given {
            Some(t) => Ok((t.clone(), false)),
            None => generate_token()
                .map(|t| (t, true))
                .map_err(|e| CliError::Failure(anyhow::anyhow!("no random tokens: {e}"))),
        }
    };
    let (operator, operator_generated) = token(&config.auth.operator_token)?;
    let (viewer, viewer_generated) = token(&config.auth.viewer_token)?;
    let tokens = Tokens { operator, viewer };
    // The fleet's key, read before anything starts: a robot on a fleet without it is refused.
    let fleet_key = match (&config.fleet.robot, &config.fleet.key_file) {
        (Some(_), Some(file)) => Some(Arc::new(
            crate::fleet::seal::FleetKey::load(file).map_err(CliError::bad)?,
        )),
        _ => None,
    };
    let shown = |t: &str, generated: bool| {
        if generated {
            t.to_string()
        } else {
            "(as configured)".to_string()
        }
    };
    let tokio_runtime = work_runtime()?;
    // The address first: a port in use is said before the loop starts and the drive enables.
    let listener = tokio_runtime
        .block_on(tokio::net::TcpListener::bind(&config.listen))
        .map_err(|e| listen_error(&config.listen, &e))?;
    let mut options = StationOptions::serve(tokio_runtime.handle().clone());
    options.recorded_configuration = serde_json::to_value(&config)
        .map(|mut v| {
            // Never write the tokens to disk.
            v["auth"] = serde_json::json!({});
            v
        })
        .unwrap_or_default();
    let station = Arc::new(Station::start(config.clone(), options)?);
    let handle = station.runtime.clone();
    let served = tokio_runtime.block_on(async {
        let addr = listener.local_addr()?;
        let (shutdown_tx, shutdown_rx) = tokio::sync::watch::channel(false);
        let scheme = if tls.is_some() { "https" } else { "http" };
        let info = handle.drive_info();
        if info.kind == "sim" {
            say!(
                "Trident on {scheme}://{addr} — simulated robot, plant {}",
                config.plant
            );
        } else {
            say!("Trident on {scheme}://{addr} — {}", info.name);
            for line in &info.details {
                say!("  drive: {line}");
            }
        }
        if let Some(t) = &tls {
            say!("  tls: certificate SHA-256 {}", t.fingerprint);
            if let Some(file) = &args.tls_self_signed {
                say!(
                    "  tls: self-signed; trust {} (e.g. curl --cacert {})",
                    file.display(),
                    file.display()
                );
            }
        }
        if let Some(limit) = fd_limit {
            let limits = connections::Limits::new(&config.http, Some(limit));
            say!(
                "  connections: at most {} ({} per client, {} more to stop); open-file limit {limit}",
                limits.caps.total, limits.caps.per_client, limits.caps.stop_reserve
            );
        }
        say!(
            "  operator token: {}",
            shown(&tokens.operator, operator_generated)
        );
        say!(
            "  viewer token:   {}",
            shown(&tokens.viewer, viewer_generated)
        );
        say!("  loop thread: {}", station.realtime);
        if config.rerun.target != RerunTarget::Off {
            say!("  rerun: {} (every cycle)", config.rerun.target);
        }
        match station.foxglove_addr {
            Some(addr) => say!(
                "  foxglove: ws://{addr} (every cycle; read-only, no authentication: keep it on loopback)"
            ),
            None if config.foxglove.off => {}
            None => say!(
                "  foxglove: off (cannot listen on {})",
                config.foxglove.listen
            ),
        }
        if let Some(robot) = &config.fleet.robot {
            say!(
                "  fleet: trident/{robot} on zenoh ({}, {}; reconnects by itself)",
                config.fleet.bus.mode.name(),
                config.fleet.bus.connect.join(", ")
            );
        }
        say!(
            "  try: curl -H 'Authorization: Bearer {}' {scheme}://{addr}/api/state",
            if viewer_generated {
                tokens.viewer.as_str()
            } else {
                "$VIEWER_TOKEN"
            }
        );
        let state = Arc::new(AppState::new(station.clone(), tokens.clone(), tls, shutdown_rx));
        let stopping = station.clone();
        let dying = station.clone();
        let shutdown = async move {
            tokio::select! {
                () = shutdown_signal() => {
                    say!("trident: stopping the robot");
                    let _ = tokio::task::spawn_blocking(move || stopping.stop_robot()).await;
                }
                why = loop_death(&dying) => {
                    eprintln!("trident: {why}; the drive was stopped (torque off); exiting");
                    // Long enough for the fleet's next status and the stream to say so.
                    tokio::time::sleep(Duration::from_millis(300)).await;
                }
            }
            let _ = shutdown_tx.send(true);
        };
        if let (true, Some(fleet_key)) = (config.fleet.enabled(), &fleet_key) {
            let url = config
                .fleet
                .dashboard_url
                .clone()
                .unwrap_or_else(|| format!("{scheme}://{addr}/"));
            let leases = state.clone();
            let access = FleetAccess {
                key: fleet_key.clone(),
                lease_holder: Box::new(move || leases.lease_holder()),
            };
            station.join_fleet(access, url);
        }
        api::run(listener, state, shutdown).await?;
        Ok::<(), CliError>(())
    });
    // The fleet's last status, the feed (on the work runtime: closed before it), the
    // recording, the sinks, the loop.
    let stats = station.stop();
    if let Some(why) = station.runtime.loop_failure() {
        // A non-zero status, so that a service manager restarts the server.
        tokio_runtime.shutdown_timeout(Duration::from_secs(2));
        return Err(CliError::Failure(anyhow::anyhow!("{why}")));
    }
    tokio_runtime.shutdown_timeout(Duration::from_secs(2));
    if let Some(stats) = stats {
        say!(
            "trident: stopped after {} cycles ({} overruns)",
            stats.cycles,
            stats.overruns
        );
    }
    served
}
