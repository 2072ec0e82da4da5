//! # trident
//!
//! The Trident server and command-line tool for the three-chain planar parallel manipulator.
//! This crate is everything around [`trident_control`] (the mathematics): the real-time loop and
//! its drives, the web server, the run recorder, argument parsing, files, figures.
//!
//! # Layout
//! - [`cli`]: argument parsing and dispatch, exit codes (0 success, 2 bad input, 1 failure).
//! - [`commands`]: one module per subcommand: `serve` (the default), `experiment`, `simulate`,
//!   `trajectory`, `rt-check`, `snapshot`, `identify`, `tune`, `frf`, `replay`, `drive`,
//!   `fleet`.
//! - The real-time loop itself is the [`trident_runtime`] crate (the `Drive` boundary, the
//!   simulated drive, the supervisor, the lock-free command queue and sample ring).
//! - [`station`]: the robot's services and their lifetimes (drive, loop, recorder, sinks,
//!   fleet node, alarms, jobs), started and stopped in one order; the robot's views and
//!   commands that the API and the fleet translate.
//! - [`api`]: the axum REST and WebSocket API (`app(state)`, `run(listener, state, shutdown)`).
//! - [`http`]: what the API and the fleet page share (tokens, the error shape, embedded files).
//! - [`recording`]: every run recorded every cycle, crash-tolerant, with its replay record
//!   (the recorder's replica of the loop); the run index and the registry of gains and
//!   trajectories by version (one file per concept).
//! - [`replay`]: a recorded run re-run through the loop bit for bit, and the what-if.
//! - [`worker`]: a named thread with a stop flag, stopped and joined once (the recorder, the
//!   rerun sink and the Foxglove feed run on one).
//! - [`run_row`]: the one schema of a run's CSV ([`run_row::RunRow`]).
//! - [`requests`]: the API's request bodies (also the manifest's record of what ran), parsed
//!   into the core's types.
//! - [`logging`]: `tracing` to standard error, human or JSON.
//! - [`render`]: headless wgpu snapshots (PNG) of the robot and of recorded runs.
//! - [`viewer`]: the rerun sink (every cycle, live or to a file) and `.rrd` exports.
//! - [`telemetry`]: the channels and schemas of the live Foxglove view and of every run's MCAP
//!   file; the MCAP writer and reader.
//! - [`foxglove`]: the live Foxglove view (the SDK's WebSocket server, fed from the rings).
//! - [`config`]: the server's TOML configuration.
//! - [`identification`]: the live friction identification, a station job (`/api/identify`).
//! - [`tuning`]: the paper's gain-tuning procedure and its robust Nelder–Mead refinement.
//! - [`csv`]: reading and writing the CSV files of runs, torques and references (pure parsing
//!   separate from I/O).
//! - [`figures`]: PNG figures drawn with plotters (embedded font, no system fonts needed).
//!
//! # Example
//! ```
//! // Parse a torque recording the way `trident simulate` does.
//! let rows = trident::csv::parse_torques("t,tau1,tau2,tau3\n0,1,0,0\n0.002,0,0,0\n").unwrap();
//! assert_eq!(rows.len(), 2);
//! assert_eq!(rows[0].torque_nm[0], 1.0);
//! ```

#![forbid(unsafe_code)]

pub mod api;
pub mod capture;
pub mod cli;
pub mod commands;
pub mod config;
pub mod csv;
pub mod figures;
pub mod fleet;
pub mod foxglove;
pub mod frf;
pub mod http;
pub mod identification;
pub mod job_motion;
pub mod logging;
pub mod recording;
pub mod render;
pub mod replay;
pub mod requests;
pub mod run_row;
pub mod station;
pub mod telemetry;
pub mod tuning;
pub mod viewer;
pub mod worker;

#[cfg(test)]
mod layering;
