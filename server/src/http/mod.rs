//! The HTTP pieces that the robot's API ([`crate::api`]) and the fleet page
//! ([`crate::fleet::page`]) both use, so neither imports the other.
//!
//! # Layout
//! - [`auth`]: bearer tokens of two roles, compared in constant time.
//! - [`error`]: the one error shape `{"error": {"code", "message", "field"?}}` and the layer
//!   that rewrites axum's own errors into it.
//! - [`assets`]: the embedded web files, served with a strict Content-Security-Policy.

pub mod assets;
pub mod auth;
pub mod error;
