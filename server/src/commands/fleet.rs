//! `trident fleet`: the fleet page and its Zenoh router.

use std::path::PathBuf;
use std::sync::Arc;

use super::CliError;
use crate::api::access::generate_token;
use crate::config::{TOKEN_RULE, usable_token, valid_endpoint};
use crate::fleet::bus::BusOptions;
use crate::fleet::page::{self, FleetState};

/// `trident fleet`.
#[derive(Debug, clap::Args)]
pub struct FleetArgs {
    /// The page's HTTP address, HOST:PORT (port 0 picks one).
    #[arg(long, default_value = "127.0.0.1:8090")]
    pub listen: String,
    /// The Zenoh session's role: router (robots connect to it), peer, or client (of a router
    /// given by --zenoh-connect).
    #[arg(long, default_value = "router", value_parser = ["router", "peer", "client"])]
    pub zenoh_mode: String,
    /// Zenoh endpoints to listen on [default: tcp/127.0.0.1:7447 as a router, none otherwise].
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoints to connect to (another router, or peers).
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_connect: Vec<String>,
    /// UDP multicast scouting (finding robots and routers on the LAN without --zenoh-connect).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// A file holding the token callers of the page's API show: written (a new token, mode
    /// 0600) and printed when the file does not exist [else TRIDENT_FLEET_TOKEN, or generated
    /// and printed].
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// The fleet's key: stop and e-stop are signed with it and what the robots publish is
    /// opened with it. Written (32 random bytes, hex, mode 0600) when the file does not exist;
    /// give each robot the same file (`--fleet-key-file`, `[fleet] key_file`).
    #[arg(long, value_name = "FILE", default_value = "fleet.key")]
    pub key_file: PathBuf,
    /// PEM CA for `tls/` endpoints.
    #[arg(long, value_name = "FILE")]
    pub tls_root_ca: Option<PathBuf>,
    /// PEM certificate for `tls/` endpoints (with --tls-key).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Log lines on standard error: human or json.
    #[arg(long, value_name = "FORMAT", default_value = "human")]
    pub log_format: crate::logging::LogFormat,
}

/// The token of `--token-file` (written with a new token when the file does not exist),
/// TRIDENT_FLEET_TOKEN, or a new one (and whether it is new).
fn token(args: &FleetArgs) -> Result<(String, bool), CliError> {
    if let Some(file) = &args.token_file {
        if !file.exists() {
            let t = generate_token()
                .map_err(|e| CliError::Failure(anyhow::anyhow!("no random token: {e}")))?;
            crate::fleet::seal::write_private(file, format!("{t}\n").as_bytes())
                .map_err(|e| CliError::bad(format!("--token-file {}: {e}", file.display())))?;
            return Ok((t, true));
        }
        let text = std::fs::read_to_string(file)
            .map_err(|e| CliError::bad(format!("--token-file {}: {e}", file.display())))?;
        let t = text.trim().to_string();
        if !usable_token(&t) {
            return Err(CliError::bad(format!(
                "--token-file {}: the token {TOKEN_RULE}",
                file.display()
            )));
        }
        return Ok((t, false));
    }
    if let Some(t) = std::env::var("TRIDENT_FLEET_TOKEN")
        .ok()
        .filter(|t| !t.trim().is_empty())
    {
        return Ok((t.trim().to_string(), false));
    }
    generate_token()
        .map(|t| (t, true))
        .map_err(|e| CliError::Failure(anyhow::anyhow!("no random token: {e}")))
}

/// Run the command.
pub fn run(args: &FleetArgs) -> Result<(), CliError> {
    crate::logging::init(args.log_format);
    for e in args.zenoh_listen.iter().chain(&args.zenoh_connect) {
        if !valid_endpoint(e) {
            return Err(CliError::bad(format!(
                "{e:?} is not a Zenoh endpoint: tcp/HOST:PORT or tls/HOST:PORT"
            )));
        }
    }
    let listen = if args.zenoh_listen.is_empty() && args.zenoh_mode == "router" {
        vec!["tcp/127.0.0.1:7447".to_string()]
    } else {
        args.zenoh_listen.clone()
    };
    if args.zenoh_mode == "client" && args.zenoh_connect.is_empty() {
        return Err(CliError::bad(
            "--zenoh-mode client needs --zenoh-connect ENDPOINT (a router)",
        ));
    }
    let (token, generated) = token(args)?;
    let options = BusOptions {
        mode: args.zenoh_mode.parse().map_err(CliError::bad)?,
        connect: args.zenoh_connect.clone(),
        listen,
        multicast_scouting: args.multicast_scouting,
        tls_root_ca: args.tls_root_ca.clone(),
        tls_cert: args.tls_cert.clone(),
        tls_key: args.tls_key.clone(),
    };
    let (key, key_created) =
        crate::fleet::seal::FleetKey::load_or_create(&args.key_file).map_err(CliError::bad)?;
    let state = Arc::new(FleetState::open(&options, token.clone(), key).map_err(CliError::bad)?);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .build()?;
    let served = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(&args.listen)
            .await
            .map_err(|e| CliError::bad(format!("cannot listen on {}: {e}", args.listen)))?;
        let addr = listener.local_addr()?;
        let say = |line: String| {
            use std::io::Write as _;
            let _ = writeln!(std::io::stdout(), "{line}");
        };
        say(format!("Trident fleet on http://{addr}"));
        say(format!(
            "  zenoh: {} on {}",
            args.zenoh_mode,
            state.listening().join(", ")
        ));
        say(format!(
            "  fleet key: {}{} (give each robot this file: --fleet-key-file)",
            args.key_file.display(),
            if key_created { ", written now" } else { "" }
        ));
        say(format!(
            "  token: {}",
            match (generated, &args.token_file) {
                (true, Some(file)) => format!(
                    "{token} (generated, written to {}: give it to the page)",
                    file.display()
                ),
                (true, None) => format!("{token} (generated: give it to the page)"),
                (false, _) => "(as configured)".into(),
            }
        ));
        let shutdown = async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending::<()>().await } } => {}
            }
        };
        page::run(listener, state.clone(), shutdown).await?;
        Ok::<(), CliError>(())
    });
    state.close();
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    served
}
