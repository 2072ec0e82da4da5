//! End-to-end tests of the `trident` binary, one test binary with a module per topic; the
//! harness (the binary, `trident serve` as a process, HTTP, the independent readers) is the
//! `trident_tests` library in `src/`.

mod cli;
mod ethercat;
mod fleet;
mod foxglove;
mod frf;
mod hardening;
mod identify;
mod program;
mod realtime;
mod replay;
mod rerun;
mod scope;
mod serve;
mod toppra;
