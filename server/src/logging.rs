//! The server's log: `tracing` events to standard error, human-readable by default or one JSON
//! object per line (`--log-format json`) for log collectors. `RUST_LOG` filters it (default
//! `info`, without ethercrab's line per late frame). The control thread never logs: what it has
//! to say travels as events in its ring and is logged here, on other threads.

use std::str::FromStr;

use tracing_subscriber::EnvFilter;

/// How log lines look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// For a person at a terminal.
    #[default]
    Human,
    /// One JSON object per line.
    Json,
}

impl FromStr for LogFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "human" => Ok(Self::Human),
            "json" => Ok(Self::Json),
            other => Err(format!("log format must be human or json, got {other:?}")),
        }
    }
}

/// Install the global subscriber (once; later calls keep the first).
pub fn init(format: LogFormat) {
    // ethercrab logs each frame that comes back after its timeout at ERROR; Trident counts them
    // (`trident_bus_late_frames_total`) instead of printing a line per frame.
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new(
            // The Foxglove SDK logs every client's arrival at info and, after a client has
            // gone, every message it could not send: Trident reports its clients itself. Zenoh
            // logs its session id and each reconnection attempt: the fleet node says once that
            // the bus is lost, and again when it is back.
            "info,ethercrab::pdu_loop::frame_element=off,foxglove=warn,foxglove::websocket::connected_client=off,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn",
        ));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(true)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let _ = match format {
        LogFormat::Human => builder.try_init(),
        LogFormat::Json => builder.json().flatten_event(true).try_init(),
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_parse_by_name() {
        assert_eq!("json".parse::<LogFormat>(), Ok(LogFormat::Json));
        assert_eq!("human".parse::<LogFormat>(), Ok(LogFormat::Human));
        assert!("xml".parse::<LogFormat>().is_err());
    }
}
