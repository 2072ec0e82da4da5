//! The rerun viewer as a sink for every control cycle, live or to a file, and `.rrd` exports.
//!
//! # Layout
//! - Where to send (`off | spawn | connect[=URL] | save=FILE`) is part of the configuration:
//!   [`crate::config::RerunTarget`], parsed with or without the `rerun` feature.
//! - `entities`: the recording's entity paths, timelines and static layout.
//! - `cycles`: a control cycle as a row of columns; batches sent with `send_columns`.
//! - `sink`: the live sink thread on the sample and event rings (`trident serve --rerun`).
//! - `export`: a recorded run or the offline experiment as `.rrd` bytes.
//!
//! Everything here needs the `rerun` cargo feature (on by default); without it,
//! asking for a sink or an export is an error that says how to get it.

#[cfg(feature = "rerun")]
pub mod cycles;
#[cfg(feature = "rerun")]
pub mod entities;
#[cfg(feature = "rerun")]
pub mod export;
#[cfg(feature = "rerun")]
pub mod sink;

/// Without the `rerun` feature the sink never starts; it says how to get it.
#[cfg(not(feature = "rerun"))]
pub mod sink {
    use std::sync::Arc;

    use super::{SinkStats, ViewerError, unavailable};
    use crate::config::RerunConfig;
    use crate::recording::Registry;
    use trident_runtime::RuntimeHandle;

    /// Stands in for the rerun sink in a build without it.
    #[derive(Debug)]
    pub struct RerunSink;

    impl RerunSink {
        /// Always the error that says rerun is not built in.
        pub fn for_runtime(
            _settings: RerunConfig,
            _handle: &RuntimeHandle,
            _registry: Arc<Registry>,
        ) -> Result<Self, ViewerError> {
            Err(unavailable())
        }

        /// Nothing done.
        pub fn stats(&self) -> Arc<SinkStats> {
            Arc::default()
        }

        /// Nothing to stop.
        pub fn finish(self) {}
    }
}

use std::sync::atomic::{AtomicBool, AtomicU64};

pub use crate::config::{DEFAULT_VIEWER_URL, RerunTarget, TargetError};

/// What the sink has done, readable from any thread (for `/api/metrics` and the tests).
#[derive(Debug, Default)]
pub struct SinkStats {
    /// Cycles handed to the SDK.
    pub cycles_logged: AtomicU64,
    /// Cycles not logged: overwritten in the ring before the sink read them, or read while no
    /// viewer was connected.
    pub cycles_dropped: AtomicU64,
    /// Batches sent.
    pub batches: AtomicU64,
    /// Time spent turning cycles into columns and handing them to the SDK [ns].
    pub send_ns: AtomicU64,
    /// Events logged.
    pub events_logged: AtomicU64,
    /// Whether data is flowing now (a file is always "connected").
    pub connected: AtomicBool,
}

/// The rerun sink or an export failed; the message says what and where.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ViewerError(pub String);

/// Whether this build has the rerun sink (the `rerun` cargo feature).
pub const AVAILABLE: bool = crate::config::RERUN_AVAILABLE;

/// The error for a build without the `rerun` feature.
pub fn unavailable() -> ViewerError {
    ViewerError(crate::config::RERUN_UNAVAILABLE.into())
}
