//! Identification of the robot's inertial base parameters and friction from recorded motion.
//!
//! # Layout
//! - [`regressor`]: the joint equation linear in the parameters; the base set and its names.

pub mod regressor;
