//! Replay and what-if: a recorded run re-run through the same loop code.
//!
//! [`replay`] rebuilds the loop from the run's snapshot and feeds it every recorded cycle's
//! inputs through a [`Replica`] — the same `ControlLoop::cycle` that ran, answered by the
//! record instead of the drive — and compares every sample with the recorded one bit for bit:
//! torques, mode, fault, errors, every field. [`what_if`] re-simulates the run's commands in
//! closed loop on a plant with other gains, another controller, another model or another plant,
//! writes the result as a new run and compares the two ([`compare`]).
//!
//! # Layout
//! - `engine`: the replay itself ([`replay`], [`ReplayReport`], [`Mismatch`]).
//! - `record`: the replay record read back from a run's `run.mcap` ([`RunRecord`]).
//! - `compare`: tracking-error and torque figures of a run and per trajectory segment.
//! - `what_if`: the what-if ([`WhatIf`], [`WhatIfReport`]).
//! - `request`: what `POST /api/runs/{id}/replay` takes and answers ([`ReplayRequest`]).

pub mod compare;
pub mod engine;
pub mod record;
pub mod request;
pub mod what_if;

pub use engine::{Mismatch, ReplayReport, replay, write_csv};
pub use record::{RecordError, RunRecord};
pub use request::{ReplayOutcome, ReplayRequest, WhatIfBody};
pub use what_if::{WhatIf, WhatIfReport};
