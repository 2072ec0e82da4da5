//! # trident
//!
//! The Trident server and command-line tool for the three-chain planar parallel manipulator.
//! This crate is the edge around [`trident_control`] (the mathematics): argument parsing, files,
//! figures. The real-time loop, drives and the web server build on it.
//!
//! # Layout
//! - [`cli`]: argument parsing and dispatch, exit codes (0 success, 2 bad input, 1 failure).
//! - [`commands`]: one module per subcommand: `experiment`, `simulate`, `trajectory`.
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
pub mod cli;
pub mod commands;
pub mod config;
pub mod csv;
pub mod figures;
pub mod recorder;
pub mod runtime;
