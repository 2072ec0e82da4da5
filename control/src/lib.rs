//! # trident-control
//!
//! The mathematics of Trident: kinematics, task-space dynamics and the nonlinear computed-torque
//! (NCT) controller of Shang & Cong (Mechatronics 19, 2009) for a planar parallel manipulator with
//! three actuated RR chains and one redundant actuator, plus the comparison controllers, reference
//! trajectories, a simulated plant and closed-loop experiments.
//!
//! The crate is pure: no I/O (beyond loading a description file when asked), no threads, no
//! clocks (time is an argument). Per-cycle calls — [`Controller::update`],
//! [`Trajectory::sample`], [`Dynamics::evaluate`], [`Plant::step`] — work on fixed-size nalgebra
//! types, allocate nothing and take no lock.
//!
//! # Layout
//! - [`robot`]: the robot description (TOML), its validation, the evaluated [`RobotModel`].
//! - [`kinematics`]: inverse/forward kinematics, S, singularity margins, workspace.
//! - [`dynamics`]: base parameters, Me, Ce, S at one evaluation, forward dynamics.
//! - [`friction`]: Coulomb + viscous (smooth sign) and Stribeck.
//! - [`npd`]: the nonlinear PD `fun`, its gains and Theorem 1's V.
//! - [`controller`]: PD, NPD, APD, CT, NCT behind one `update`; distribution, preload, saturation.
//! - [`trajectory`]: S-curve line, circle, waypoints, hold; validation against the robot.
//! - [`plant`]: the simulated robot; [`estimation`]: encoders → position and velocity.
//! - [`experiment`]: closed-loop runs and metrics; the paper's comparison.
//! - [`frequency`]: frequency-response measurement: the excitation (chirp, multisine), H1 with
//!   Welch averaging and coherence, the loop's linear model, margins and bandwidth, the check
//!   of a request against the limits.
//! - [`identification`]: friction by least squares from recorded motion, and its excitation.
//! - [`program`]: G-code and waypoint programs: parsed, timed (profile or time-optimal under the
//!   torque limits) and checked whole.
//! - [`workspace`]: the outline of the region that keeps the margins; [`preview`]: a motion's
//!   points, duration and feed-forward torque before it is loaded.
//!
//! # Example
//! NCT with the paper's parameters 1 tracking the paper's line on the `ideal` plant:
//! ```
//! use trident_control::{experiment, ControllerConfig, ControllerGains, PlantConfig, RobotDescription};
//! use trident_control::trajectory::{LinePath, Trajectory};
//!
//! let robot = RobotDescription::default_robot();
//! let plant = PlantConfig::preset("ideal").unwrap();
//! let run = experiment::run(
//!     &robot,
//!     &plant,
//!     ControllerConfig::new(ControllerGains::NCT_PAPER_1),
//!     &Trajectory::Line(LinePath::paper()),
//!     &experiment::ExperimentConfig::default(),
//! )
//! .unwrap();
//! assert!(run.metrics.max_error_m[0] < 5e-5 && run.metrics.max_error_m[1] < 5e-5);
//! ```

#![forbid(unsafe_code)]

pub mod controller;
pub mod dynamics;
pub mod estimation;
pub mod experiment;
pub mod frequency;
pub mod friction;
pub mod identification;
pub mod inertial;
pub mod kinematics;
pub mod npd;
pub mod plant;
pub mod preview;
pub mod program;
pub mod rng;
pub mod robot;
pub mod state;
pub mod trajectory;
pub mod workspace;

pub use controller::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, ControllerKind,
    Status,
};
pub use dynamics::{Dynamics, Evaluation};
pub use kinematics::Mechanism;
pub use plant::{Plant, PlantConfig};
pub use robot::{RobotDescription, RobotModel};
pub use state::{MeasuredState, Reference};
pub use trajectory::Trajectory;
