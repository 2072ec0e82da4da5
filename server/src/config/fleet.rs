//! `[fleet]`: this robot on a Zenoh bus (off unless `robot` is set).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{ConfigFileError, invalid};

/// The Zenoh node's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Through a router (the fleet page's, by default): it reconnects when the router returns.
    #[default]
    Client,
    /// A peer: talks to the peers and routers it connects to or that connect to it.
    Peer,
    /// A router others connect to: the fleet page's role (a robot's `[fleet]` refuses it).
    Router,
}

impl ZenohMode {
    /// Zenoh's name for it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Client => "client",
            Self::Peer => "peer",
            Self::Router => "router",
        }
    }
}

impl std::str::FromStr for ZenohMode {
    type Err = String;

    /// The mode Zenoh calls `name`.
    fn from_str(name: &str) -> Result<Self, String> {
        [Self::Client, Self::Peer, Self::Router]
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| format!("{name:?} is not a Zenoh mode: client, peer or router"))
    }
}

/// How a node joins the Zenoh bus: a robot's (in its `[fleet]` table, whose defaults these
/// are: a client of a router on this machine) and the fleet page's (from its command line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusOptions {
    /// `client`, `peer` (or, the fleet page only, `router`).
    pub mode: ZenohMode,
    /// Zenoh endpoints to connect to (`tcp/HOST:PORT`, `tls/HOST:PORT`).
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (a peer or router others connect to); none by default.
    pub listen: Vec<String>,
    /// Find routers and peers by UDP multicast on the LAN. Off: only `connect` is used.
    pub multicast_scouting: bool,
    /// PEM file of the CA that signed the other side's certificate (for `tls/` endpoints).
    pub tls_root_ca: Option<PathBuf>,
    /// PEM certificate this node shows: to its clients when it listens, to a router that asks
    /// for mutual TLS when it connects (with `tls_key`).
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of `tls_cert`.
    pub tls_key: Option<PathBuf>,
}

impl Default for BusOptions {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Client,
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: Vec::new(),
            multicast_scouting: false,
            tls_root_ca: None,
            tls_cert: None,
            tls_key: None,
        }
    }
}

/// This robot on the fleet bus (`--fleet-robot` and `--fleet-connect` override `robot` and
/// `connect`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FleetConfig {
    /// Its name on the bus, `trident/<robot>/…`: one key-expression chunk (letters, digits,
    /// `-`, `_`). None: on no fleet.
    pub robot: Option<String>,
    /// How it joins the bus: the `mode`, `connect`, `listen`, `multicast_scouting` and `tls_*`
    /// keys of the same table.
    #[serde(flatten)]
    pub bus: BusOptions,
    /// Cycles are sent in batches this often [s] (0.01: five cycles at 2 ms).
    pub batch_interval_s: f64,
    /// The status is sent this often [s].
    pub status_interval_s: f64,
    /// The robot's dashboard as the fleet page links to it; none: this server's own address.
    pub dashboard_url: Option<String>,
    /// The fleet's key: a file of at least 32 bytes shared by the robots and the fleet page
    /// (`trident fleet --key-file FILE` writes one). Bus requests and replies are signed with
    /// it and everything the robot publishes is sealed with it ([`crate::fleet::seal`]);
    /// required on a fleet.
    pub key_file: Option<PathBuf>,
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            robot: None,
            bus: BusOptions::default(),
            batch_interval_s: 0.01,
            status_interval_s: 0.1,
            dashboard_url: None,
            key_file: None,
        }
    }
}

/// Whether `name` can be a robot's name: one key-expression chunk of letters, digits, `-` and
/// `_` (no `/`, no wildcard or reserved character `*$?#@`), at most 64 bytes.
pub fn valid_robot_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_')
}

/// Whether `endpoint` is a Zenoh endpoint this build can use (`tcp/…` or `tls/…`).
pub fn valid_endpoint(endpoint: &str) -> bool {
    endpoint
        .parse::<zenoh::config::EndPoint>()
        .is_ok_and(|e| matches!(e.protocol().as_str(), "tcp" | "tls"))
}

impl FleetConfig {
    /// Whether the robot is on a fleet.
    pub fn enabled(&self) -> bool {
        self.robot.is_some()
    }

    /// Check every value; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigFileError> {
        if let Some(name) = &self.robot
            && !valid_robot_name(name)
        {
            return Err(invalid(
                "fleet.robot",
                format!(
                    "must be letters, digits, `-` and `_` (at most 64), got {name:?}: it is one \
                     chunk of the bus's keys trident/<robot>/…"
                ),
            ));
        }
        if self.robot.is_some() && self.key_file.is_none() {
            return Err(invalid(
                "fleet.key_file",
                "a robot on a fleet needs the fleet's key file (the one `trident fleet --key-file \
                 FILE` writes; --fleet-key-file FILE): bus commands are signed with it",
            ));
        }
        if self.bus.mode == ZenohMode::Router {
            return Err(invalid(
                "fleet.mode",
                "must be client or peer (a robot is not a router: the fleet page is)",
            ));
        }
        for (key, endpoints) in [
            ("fleet.connect", &self.bus.connect),
            ("fleet.listen", &self.bus.listen),
        ] {
            if let Some(bad) = endpoints.iter().find(|e| !valid_endpoint(e)) {
                return Err(invalid(
                    key,
                    format!("{bad:?} is not a Zenoh endpoint: tcp/HOST:PORT or tls/HOST:PORT"),
                ));
            }
        }
        if self.bus.tls_cert.is_some() != self.bus.tls_key.is_some() {
            return Err(invalid(
                "fleet.tls_cert",
                "tls_cert and tls_key go together",
            ));
        }
        if !(0.001..=0.1).contains(&self.batch_interval_s) {
            return Err(invalid(
                "fleet.batch_interval_s",
                "must be between 0.001 and 0.1",
            ));
        }
        if !(0.01..=10.0).contains(&self.status_interval_s) {
            return Err(invalid(
                "fleet.status_interval_s",
                "must be between 0.01 and 10",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fleet_table_is_flat_and_refuses_unknown_keys() {
        let text = "robot = \"r1\"\nmode = \"peer\"\nlisten = [\"tcp/0.0.0.0:7448\"]\n\
                    tls_root_ca = \"ca.pem\"\nbatch_interval_s = 0.02\n";
        let c: FleetConfig = toml::from_str(text).unwrap();
        assert_eq!(c.robot.as_deref(), Some("r1"));
        assert_eq!(c.bus.mode, ZenohMode::Peer);
        assert_eq!(c.bus.listen, vec!["tcp/0.0.0.0:7448".to_string()]);
        assert_eq!(c.bus.connect, BusOptions::default().connect);
        assert_eq!(c.bus.tls_root_ca, Some(PathBuf::from("ca.pem")));
        assert_eq!(c.batch_interval_s, 0.02);
        assert_eq!(
            toml::from_str::<FleetConfig>("").unwrap(),
            FleetConfig::default()
        );
        let e = toml::from_str::<FleetConfig>("robot = \"r1\"\nconect = []\n").unwrap_err();
        assert!(e.to_string().contains("conect"), "{e}");
        assert_eq!("router".parse::<ZenohMode>(), Ok(ZenohMode::Router));
        assert!("server".parse::<ZenohMode>().is_err());
    }

    #[test]
    fn robot_names_are_single_key_expression_chunks() {
        for good in ["cell-1", "r_2", "A9"] {
            assert!(valid_robot_name(good), "{good}");
            assert!(zenoh::key_expr::KeyExpr::try_from(format!("trident/{good}/status")).is_ok());
        }
        for bad in [
            "",
            "a/b",
            "*",
            "r*",
            "$x",
            "a?b",
            "a#b",
            "a b",
            "é",
            &"x".repeat(65),
        ] {
            assert!(!valid_robot_name(bad), "{bad}");
        }
    }

    #[test]
    fn fleet_errors_name_the_key() {
        let bad = |f: FleetConfig| f.validate().unwrap_err().to_string();
        let on = FleetConfig {
            robot: Some("r1".into()),
            key_file: Some("fleet.key".into()),
            ..FleetConfig::default()
        };
        on.validate().unwrap();
        assert!(
            bad(FleetConfig {
                key_file: None,
                ..on.clone()
            })
            .contains("fleet.key_file"),
            "a robot on a fleet without its key"
        );
        // `on` with other bus options.
        let bad_bus = |bus: BusOptions| bad(FleetConfig { bus, ..on.clone() });
        assert!(
            bad(FleetConfig {
                robot: Some("a/b".into()),
                ..on.clone()
            })
            .contains("fleet.robot")
        );
        assert!(
            bad_bus(BusOptions {
                connect: vec!["127.0.0.1:7447".into()],
                ..on.bus.clone()
            })
            .contains("fleet.connect")
        );
        assert!(
            bad_bus(BusOptions {
                listen: vec!["udp/127.0.0.1:7447".into()],
                ..on.bus.clone()
            })
            .contains("fleet.listen")
        );
        assert!(
            bad_bus(BusOptions {
                tls_cert: Some("c.pem".into()),
                ..on.bus.clone()
            })
            .contains("fleet.tls_cert")
        );
        assert!(
            bad(FleetConfig {
                batch_interval_s: 0.5,
                ..on.clone()
            })
            .contains("fleet.batch_interval_s")
        );
        assert!(
            bad(FleetConfig {
                bus: BusOptions {
                    mode: ZenohMode::Router,
                    ..BusOptions::default()
                },
                ..on.clone()
            })
            .contains("fleet.mode")
        );
        assert!(valid_endpoint("tls/localhost:7447"));
    }
}
