//! The `[drive]` table: which drive the loop runs, and for EtherCAT the bus, its timing, and each
//! axis's place and scaling. Every value is checked by [`DriveConfig::validate`], which names the
//! key.

use serde::{Deserialize, Serialize};

/// Which drive the loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriveKind {
    /// The built-in simulated robot.
    #[default]
    Sim,
    /// Three CiA 402 drives on an EtherCAT bus.
    Ethercat,
}

/// Distributed clocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DcMode {
    /// SYNC0 at the loop period where every drive has DC, free run (and a log line) otherwise.
    #[default]
    Auto,
    /// SYNC0 at the loop period; refuse to start where a drive lacks DC.
    On,
    /// Free run: each drive acts when the frame passes.
    Off,
}

/// How a fault, a disable or an e-stop takes torque off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TorqueOff {
    /// Controlword "disable voltage": the power stage off at once (the joint coasts).
    #[default]
    DisableVoltage,
    /// Controlword "quick stop": the drive brakes by its quick-stop option code, then turns off.
    QuickStop,
}

/// A drive's identity (object 0x1018) to match; revision and serial only where given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentityMatch {
    /// 0x1018:1.
    pub vendor_id: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1018:3, any when absent.
    pub revision: Option<u32>,
    /// 0x1018:4, any when absent.
    pub serial: Option<u32>,
}

/// One axis: which drive, which joint, and how its units convert.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AxisConfig {
    /// The active joint this drive turns (0, 1, 2).
    pub joint: usize,
    /// The drive's place on the bus (0 first); absent: found by `identity`, else the axis's
    /// index in the list.
    pub position: Option<u16>,
    /// The identity the drive must have (with `position`), or by which it is found.
    pub identity: Option<IdentityMatch>,
    /// Encoder increments per motor revolution; absent: read from 0x608F (must match when
    /// given).
    pub counts_per_revolution: Option<u32>,
    /// Motor revolutions per joint revolution; absent: read from 0x6091 (must match).
    pub gear_ratio: Option<f64>,
    /// Motor rated torque [N·m]; absent: read from 0x6076 (must match within 0.1 %).
    pub rated_torque_nm: Option<f64>,
    /// +1 when positive motor counts turn the joint counter-clockwise (as the robot measures
    /// angles), −1 otherwise.
    pub direction: i8,
    /// The joint angle at motor count 0 [rad].
    pub zero_offset_rad: f64,
}

impl Default for AxisConfig {
    fn default() -> Self {
        Self {
            joint: 0,
            position: None,
            identity: None,
            counts_per_revolution: None,
            gear_ratio: None,
            rated_torque_nm: None,
            direction: 1,
            zero_offset_rad: 0.0,
        }
    }
}

/// The `[drive]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveConfig {
    /// `sim` or `ethercat`.
    pub kind: DriveKind,
    /// The network interface of the EtherCAT bus (e.g. `enp2s0`).
    pub interface: Option<String>,
    /// Distributed clocks: `auto`, `on`, `off`.
    pub dc: DcMode,
    /// Each drive's process-data watchdog (its sync manager watchdog): torque off when no
    /// frame reached it for this long [s] (0.0001–6.5).
    pub watchdog_s: f64,
    /// How long the master waits for a frame to come back [s].
    pub frame_timeout_s: f64,
    /// How faults, disables and e-stops take torque off.
    pub torque_off: TorqueOff,
    /// Report the drives' velocity actual (0x606C, in increments per second) as joint rates;
    /// otherwise the loop differentiates the positions.
    pub use_velocity_actual: bool,
    /// Carry each position forward from its latch to the cycle's deadline through the last three
    /// latches (the feedback is about a period old: see `trident_ethercat::drive`).
    pub extrapolate_feedback: bool,
    /// Bring-up attempts before `serve` gives up (a bus that answers late on a loaded machine).
    pub startup_attempts: u32,
    /// The three axes.
    pub axes: Vec<AxisConfig>,
    /// The simulated drive's process-data watchdog [loop periods]: with `kind = "sim"`, torque
    /// applies for at most this long after the loop's last write, then the drive faults
    /// (0x8130) with torque off; 0 = off. The default (125: 250 ms at 2 ms) rides out a shared
    /// host's stalls ([`trident_runtime::sim_drive::DEFAULT_WATCHDOG_PERIODS`]); 3 is strict
    /// like a real drive's.
    pub sim_watchdog_periods: u32,
}

impl Default for DriveConfig {
    fn default() -> Self {
        Self {
            kind: DriveKind::Sim,
            interface: None,
            dc: DcMode::Auto,
            watchdog_s: 0.01,
            frame_timeout_s: 0.002,
            torque_off: TorqueOff::DisableVoltage,
            use_velocity_actual: false,
            extrapolate_feedback: true,
            startup_attempts: 3,
            sim_watchdog_periods: trident_runtime::sim_drive::DEFAULT_WATCHDOG_PERIODS,
            axes: (0..3)
                .map(|j| AxisConfig {
                    joint: j,
                    ..AxisConfig::default()
                })
                .collect(),
        }
    }
}

/// A bad value: the key (inside `[drive]`) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`drive.{key}` {reason}")]
pub struct DriveConfigError {
    /// The key, e.g. `axes[1].gear_ratio`.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

fn bad(key: impl Into<String>, reason: impl Into<String>) -> DriveConfigError {
    DriveConfigError {
        key: key.into(),
        reason: reason.into(),
    }
}

/// The longest a frame may be waited for, in loop periods (the e2e rig on a loaded 2-core VM
/// needs 20 ms at 2 ms).
pub const MAX_FRAME_TIMEOUT_PERIODS: f64 = 10.0;

impl DriveConfig {
    /// Check the timing against the loop's `period_s` (on EtherCAT): the loop waits for each
    /// frame, so a frame may be waited for at most [`MAX_FRAME_TIMEOUT_PERIODS`] periods; each
    /// drive's watchdog must outlast three periods (one late or lost frame must not trip it)
    /// and the frame timeout (else the drives take torque off before the master knows a frame
    /// is lost).
    pub fn validate_for_period(&self, period_s: f64) -> Result<(), DriveConfigError> {
        if self.kind != DriveKind::Ethercat {
            return Ok(());
        }
        let most = MAX_FRAME_TIMEOUT_PERIODS * period_s;
        if self.frame_timeout_s > most + 1e-12 {
            return Err(bad(
                "frame_timeout_s",
                format!(
                    "must be at most {MAX_FRAME_TIMEOUT_PERIODS} loop periods ({most} s), got {}",
                    self.frame_timeout_s
                ),
            ));
        }
        if self.watchdog_s <= self.frame_timeout_s {
            return Err(bad(
                "watchdog_s",
                format!(
                    "must be longer than frame_timeout_s ({} s), got {}",
                    self.frame_timeout_s, self.watchdog_s
                ),
            ));
        }
        if self.watchdog_s < 3.0 * period_s {
            return Err(bad(
                "watchdog_s",
                format!(
                    "must be at least three loop periods ({} s), got {}",
                    3.0 * period_s,
                    self.watchdog_s
                ),
            ));
        }
        Ok(())
    }

    /// Check every value; the error names the first bad key.
    pub fn validate(&self) -> Result<(), DriveConfigError> {
        if self.kind == DriveKind::Ethercat && self.interface.as_deref().unwrap_or("").is_empty() {
            return Err(bad("interface", "is needed for kind = \"ethercat\""));
        }
        if !(self.watchdog_s.is_finite() && (0.0001..=6.5).contains(&self.watchdog_s)) {
            return Err(bad(
                "watchdog_s",
                format!("must be between 0.0001 and 6.5 s, got {}", self.watchdog_s),
            ));
        }
        if !(self.frame_timeout_s.is_finite() && (0.0001..=1.0).contains(&self.frame_timeout_s)) {
            return Err(bad(
                "frame_timeout_s",
                format!(
                    "must be between 0.0001 and 1 s, got {}",
                    self.frame_timeout_s
                ),
            ));
        }
        if self.sim_watchdog_periods == 1 || self.sim_watchdog_periods > 100_000 {
            return Err(bad(
                "sim_watchdog_periods",
                format!(
                    "must be 0 (off) or 2–100000 periods (one period is the normal gap between \
                     writes), got {}",
                    self.sim_watchdog_periods
                ),
            ));
        }
        if !(1..=10).contains(&self.startup_attempts) {
            return Err(bad("startup_attempts", "must be 1–10"));
        }
        if self.axes.len() != 3 {
            return Err(bad(
                "axes",
                format!("must list the three axes, got {}", self.axes.len()),
            ));
        }
        let mut joints = [false; 3];
        let mut positions = Vec::new();
        for (i, a) in self.axes.iter().enumerate() {
            let key = |k: &str| format!("axes[{i}].{k}");
            if a.joint > 2 {
                return Err(bad(
                    key("joint"),
                    format!("must be 0, 1 or 2, got {}", a.joint),
                ));
            }
            if std::mem::replace(&mut joints[a.joint], true) {
                return Err(bad(
                    key("joint"),
                    format!("joint {} is given twice", a.joint),
                ));
            }
            if let Some(p) = a.position {
                if positions.contains(&p) {
                    return Err(bad(key("position"), format!("position {p} is given twice")));
                }
                positions.push(p);
            }
            if a.direction != 1 && a.direction != -1 {
                return Err(bad(key("direction"), "must be 1 or -1"));
            }
            if !(a.zero_offset_rad.is_finite()
                && a.zero_offset_rad.abs() <= 2.0 * std::f64::consts::PI)
            {
                return Err(bad(key("zero_offset_rad"), "must be within ±2π"));
            }
            if a.counts_per_revolution == Some(0) {
                return Err(bad(key("counts_per_revolution"), "must be at least 1"));
            }
            if let Some(g) = a.gear_ratio
                && !(g.is_finite() && g > 0.0)
            {
                return Err(bad(key("gear_ratio"), "must be positive"));
            }
            if let Some(t) = a.rated_torque_nm
                && !(t.is_finite() && t > 0.0)
            {
                return Err(bad(key("rated_torque_nm"), "must be positive"));
            }
        }
        Ok(())
    }

    /// The process-data watchdog in the ESC's units: (divider, time) with a 100 µs base
    /// (divider 2498 on the 25 MHz clock), as registers 0x0400 and 0x0420 take them.
    pub fn watchdog_registers(&self) -> (u16, u16) {
        (
            2498,
            (self.watchdog_s / 100e-6).round().clamp(1.0, 65535.0) as u16,
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_frame_timeout_and_the_watchdog_are_checked_against_the_period() {
        let ethercat = DriveConfig {
            kind: DriveKind::Ethercat,
            interface: Some("eth0".into()),
            ..DriveConfig::default()
        };
        ethercat.validate_for_period(0.002).unwrap();
        ethercat.validate_for_period(0.00025).unwrap();
        let e = ethercat.validate_for_period(0.0001).unwrap_err();
        assert_eq!(e.key, "frame_timeout_s", "2 ms is 20 periods of 0.1 ms");
        let short_watchdog = DriveConfig {
            watchdog_s: 0.004,
            ..ethercat.clone()
        };
        assert_eq!(
            short_watchdog.validate_for_period(0.002).unwrap_err().key,
            "watchdog_s"
        );
        let watchdog_before_timeout = DriveConfig {
            frame_timeout_s: 0.015,
            watchdog_s: 0.012,
            ..ethercat.clone()
        };
        assert_eq!(
            watchdog_before_timeout
                .validate_for_period(0.002)
                .unwrap_err()
                .key,
            "watchdog_s"
        );
        // The simulated drive has neither.
        DriveConfig::default().validate_for_period(0.0001).unwrap();
    }

    use super::*;

    #[test]
    fn a_drive_table_parses_and_validates() {
        let text = r#"
            kind = "ethercat"
            interface = "eth1"
            dc = "off"
            torque_off = "quick-stop"
            [[axes]]
            joint = 2
            position = 0
            identity = { vendor_id = 0xE51, product_code = 0x402, serial = 3 }
            direction = -1
            zero_offset_rad = 1.5
            [[axes]]
            joint = 0
            gear_ratio = 50.0
            [[axes]]
            joint = 1
        "#;
        let c: DriveConfig = toml::from_str(text).unwrap();
        c.validate().unwrap();
        assert_eq!(c.axes[0].identity.unwrap().serial, Some(3));
        assert_eq!(c.torque_off, TorqueOff::QuickStop);
        assert_eq!(c.watchdog_registers(), (2498, 100));
    }

    #[test]
    fn bad_values_name_their_key() {
        let mut c = DriveConfig {
            kind: DriveKind::Ethercat,
            ..DriveConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "interface");
        c.interface = Some("eth0".into());
        c.axes[1].joint = 0;
        assert_eq!(c.validate().unwrap_err().key, "axes[1].joint");
        c.axes[1].joint = 1;
        c.axes[2].direction = 0;
        assert_eq!(c.validate().unwrap_err().key, "axes[2].direction");
        c.axes[2].direction = 1;
        c.axes.pop();
        assert_eq!(c.validate().unwrap_err().key, "axes");
        assert!(toml::from_str::<DriveConfig>("kind = \"canopen\"").is_err());
    }
}
