//! Gain tuning: the paper's seven-step procedure (section 5), automated, then an optional
//! Nelder–Mead refinement that is robust over perturbed plants.
//!
//! # Layout
//! - [`evaluate`]: one closed-loop run → a [`Score`](evaluate::Score) (RMS and max error, peak
//!   torque, ringing share of the error's spectrum, V, stability); batches over worker threads;
//!   perturbed plants.
//! - [`procedure`]: steps 1–3 (raise kp until slight ringing, raise kd until damped, trade them
//!   at a constant damping ratio), 4–5 (d1, d2 = half the largest error and error rate), 6–7
//!   (lower a1 with kp, raise a2 with kd, keeping the small-error stiffness and damping).
//! - [`optimizer`]: the Nelder–Mead simplex method.
//!
//! The procedure keeps both axes' kp, kd, a1, a2 equal (as the paper's parameter sets do) and
//! sets d1, d2 per axis.

pub mod evaluate;
pub mod optimizer;
pub mod procedure;

pub use evaluate::{Evaluator, Score};
pub use procedure::{
    StepReport, TuneOptions, TuneProgress, TuneResult, tune, tune_reporting, tune_with_progress,
};
