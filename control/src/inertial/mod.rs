//! Identification of the robot's inertial base parameters and friction from recorded motion.
//!
//! # Layout
//! - [`regressor`]: the joint equation linear in the parameters; the base set and its names.
//! - [`excitation`]: an optimized rest-to-rest Fourier excitation (condition number of the
//!   stacked regressor) within the robot's limits.
//! - [`filter`]: recordings to samples: zero-phase low-pass, differentiation, torque pairing.
//! - [`fit`]: physically consistent least squares (Clarabel), confidence, the split to a1, a2, a3.

pub mod excitation;
pub mod filter;
pub mod fit;
pub mod regressor;
