//! Where the rerun sink sends its data: pure parsing of `off | spawn | connect[=URL] | save=FILE`,
//! the same grammar on the command line (`--rerun`) and in the configuration file
//! (`[rerun] target`).

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Whether this build has the rerun sink (the `rerun` cargo feature).
pub const RERUN_AVAILABLE: bool = cfg!(feature = "rerun");

/// Why a target other than `off` is refused in a build without the `rerun` feature.
pub const RERUN_UNAVAILABLE: &str = "this trident was built without rerun support; rebuild with the default features (cargo build --release)";

/// rerun's own default: a viewer started with `rerun` listens here.
pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// The rerun sink's destination.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum RerunTarget {
    /// No sink.
    #[default]
    Off,
    /// Start a rerun viewer process (the `rerun` executable on `PATH`) and stream to it.
    Spawn,
    /// Stream to a running viewer (or any rerun gRPC proxy).
    Connect {
        /// `rerun+http://HOST:PORT/proxy`.
        url: String,
    },
    /// Write an `.rrd` file.
    Save {
        /// The file.
        path: PathBuf,
    },
}

/// Why a target does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct TargetError(String);

impl FromStr for RerunTarget {
    type Err = TargetError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let (word, value) = match text.split_once('=') {
            Some((w, v)) => (w, Some(v)),
            None => (text, None),
        };
        match (word, value) {
            ("off", None) => Ok(Self::Off),
            ("spawn", None) => Ok(Self::Spawn),
            ("connect", None) => Ok(Self::Connect {
                url: DEFAULT_VIEWER_URL.into(),
            }),
            ("connect", Some(url)) => {
                let scheme_ok = ["rerun://", "rerun+http://", "rerun+https://"]
                    .iter()
                    .any(|s| url.starts_with(s));
                if scheme_ok && url.len() > "rerun+http://".len() {
                    Ok(Self::Connect { url: url.into() })
                } else {
                    Err(TargetError(format!(
                        "connect=URL needs a rerun URL such as {DEFAULT_VIEWER_URL}, got {url:?}"
                    )))
                }
            }
            ("save", Some(path)) if !path.is_empty() => Ok(Self::Save { path: path.into() }),
            ("save", _) => Err(TargetError("save needs a file: save=FILE.rrd".into())),
            _ => Err(TargetError(format!(
                "expected off, spawn, connect, connect=URL or save=FILE, got {text:?}"
            ))),
        }
    }
}

impl fmt::Display for RerunTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Off => f.write_str("off"),
            Self::Spawn => f.write_str("spawn"),
            Self::Connect { url } => write!(f, "connect={url}"),
            Self::Save { path } => write!(f, "save={}", path.display()),
        }
    }
}

impl TryFrom<String> for RerunTarget {
    type Error = TargetError;
    fn try_from(text: String) -> Result<Self, Self::Error> {
        text.parse()
    }
}

impl From<RerunTarget> for String {
    fn from(target: RerunTarget) -> Self {
        target.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_parses_and_prints_back() {
        for (text, target) in [
            ("off", RerunTarget::Off),
            ("spawn", RerunTarget::Spawn),
            (
                "connect=rerun+http://10.0.0.2:9876/proxy",
                RerunTarget::Connect {
                    url: "rerun+http://10.0.0.2:9876/proxy".into(),
                },
            ),
            (
                "save=out/live.rrd",
                RerunTarget::Save {
                    path: "out/live.rrd".into(),
                },
            ),
        ] {
            assert_eq!(text.parse::<RerunTarget>().unwrap(), target);
            assert_eq!(target.to_string(), text);
        }
        assert_eq!(
            "connect".parse::<RerunTarget>().unwrap(),
            RerunTarget::Connect {
                url: DEFAULT_VIEWER_URL.into()
            }
        );
    }

    #[test]
    fn bad_forms_say_what_is_expected() {
        for text in ["", "on", "save", "save=", "connect=http://x:1", "spawn=1"] {
            let e = text.parse::<RerunTarget>().unwrap_err().to_string();
            assert!(
                e.contains("expected") || e.contains("needs"),
                "{text:?}: {e}"
            );
        }
    }
}
