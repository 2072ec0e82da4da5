//! The Zenoh session's configuration, for a robot and for the fleet page alike, and the keys.

use std::path::PathBuf;

pub use crate::config::BusOptions;

/// The key prefix of every robot: `trident/<robot>`, also its liveliness token.
pub fn robot_key(robot: &str) -> String {
    format!("trident/{robot}")
}

/// A key of a robot's: `trident/<robot>/<what>`.
pub fn key(robot: &str, what: &str) -> String {
    format!("trident/{robot}/{what}")
}

/// The robot name in a key `trident/<robot>[/…]`.
pub fn robot_of(key: &str) -> Option<&str> {
    let rest = key.strip_prefix("trident/")?;
    Some(rest.split('/').next().unwrap_or(rest)).filter(|r| !r.is_empty())
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

/// The Zenoh configuration of `options`.
pub fn zenoh_config(options: &BusOptions) -> Result<zenoh::Config, String> {
    let mut config = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| format!("zenoh configuration {key}: {e}"))
    };
    set("mode", json_string(options.mode.name()))?;
    set("connect/endpoints", json_list(&options.connect))?;
    set("listen/endpoints", json_list(&options.listen))?;
    set(
        "scouting/multicast/enabled",
        options.multicast_scouting.to_string(),
    )?;
    // Start without the router (the robot runs whether or not the bus is there) and keep
    // trying: every 0.5 s at first, then at most every 2 s, so a router that returns is
    // found again within about that long.
    // (A client's open then waits until its first router is reached: the caller opens the
    // session on a thread of its own.)
    set("connect/exit_on_failure", "false".into())?;
    set("connect/timeout_ms", "-1".into())?;
    set(
        "connect/retry",
        "{period_init_ms: 500, period_max_ms: 2000, period_increase_factor: 2}".into(),
    )?;
    let path = |p: &PathBuf| json_string(&p.to_string_lossy());
    if let Some(ca) = &options.tls_root_ca {
        set("transport/link/tls/root_ca_certificate", path(ca))?;
    }
    if let (Some(cert), Some(key)) = (&options.tls_cert, &options.tls_key) {
        set("transport/link/tls/listen_certificate", path(cert))?;
        set("transport/link/tls/listen_private_key", path(key))?;
        set("transport/link/tls/connect_certificate", path(cert))?;
        set("transport/link/tls/connect_private_key", path(key))?;
        // With certificates, each side proves itself: a router takes only clients whose
        // certificate the CA signed (mutual TLS), not anyone who can reach its port.
        set("transport/link/tls/enable_mtls", "true".into())?;
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_their_robot() {
        assert_eq!(robot_key("r1"), "trident/r1");
        assert_eq!(key("r1", "cmd/stop"), "trident/r1/cmd/stop");
        assert_eq!(robot_of("trident/r1/cmd/stop"), Some("r1"));
        assert_eq!(robot_of("trident/r1"), Some("r1"));
        assert_eq!(robot_of("trident/"), None);
        assert_eq!(robot_of("other/r1"), None);
    }

    #[test]
    fn the_configuration_takes_every_option() {
        let config = zenoh_config(&BusOptions {
            mode: crate::config::ZenohMode::Client,
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
            multicast_scouting: false,
            tls_root_ca: Some("ca.pem".into()),
            tls_cert: Some("c.pem".into()),
            tls_key: Some("k.pem".into()),
        })
        .unwrap();
        let text = config.to_string();
        assert!(text.contains("tcp/127.0.0.1:7447"), "{text}");
        assert!(text.contains("ca.pem"), "{text}");
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        // Certificates switch mutual TLS on (issue 32: they were set, mTLS never enabled).
        assert_eq!(
            config.get_json("transport/link/tls/enable_mtls").unwrap(),
            "true"
        );
    }
}
