//! One module per subcommand, each with its arguments (`XArgs`, parsed by [`crate::cli`]) and
//! its `run`; the shared [`CliError`] and [`load_robot`]. Commands never import from `cli`.

use std::path::PathBuf;

use trident_control::RobotDescription;

pub mod drive;
pub mod experiment;
pub mod fleet;
pub mod frf;
pub mod identify;
pub mod identify_dynamics;
pub mod program;
pub mod progress;
pub mod replay;
pub mod rt_check;
pub mod serve;
pub mod simulate;
pub mod snapshot;
pub mod trajectory;
pub mod tune;

/// A failure, classified for the exit code.
#[derive(Debug)]
pub enum CliError {
    /// Bad input: exit 2.
    BadInput(String),
    /// Anything else: exit 1.
    Failure(anyhow::Error),
}

impl CliError {
    /// Bad input with this reason.
    pub fn bad(reason: impl std::fmt::Display) -> Self {
        Self::BadInput(reason.to_string())
    }
}

impl From<anyhow::Error> for CliError {
    fn from(e: anyhow::Error) -> Self {
        Self::Failure(e)
    }
}

impl From<crate::station::StationError> for CliError {
    fn from(e: crate::station::StationError) -> Self {
        match e {
            crate::station::StationError::Config(reason) => Self::BadInput(reason),
            crate::station::StationError::Failure(reason) => Self::Failure(anyhow::anyhow!(reason)),
        }
    }
}

impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> Self {
        Self::Failure(e.into())
    }
}

/// The gains in a JSON file of the body `PUT /api/controller` takes (e.g. `trident tune`'s
/// gains.json), validated; errors name the file.
pub fn gains_file(path: &std::path::Path) -> Result<trident_control::ControllerGains, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::bad(format!("{}: {e}", path.display())))?;
    let body: crate::requests::ControllerBody = serde_json::from_str(&text)
        .map_err(|e| CliError::bad(format!("{}: {e}", path.display())))?;
    body.to_gains()
        .map_err(|e| CliError::bad(format!("{}: {}", path.display(), e.message)))
}

/// The robot of `--robot`, or the shipped one.
pub fn load_robot(path: Option<&PathBuf>) -> Result<RobotDescription, CliError> {
    match path {
        Some(p) => RobotDescription::from_file(p).map_err(CliError::bad),
        None => Ok(RobotDescription::default_robot()),
    }
}
