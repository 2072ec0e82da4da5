//! The runtime's configuration: period, real-time requests, safety limits, fault reactions,
//! stopping, jogging. Plain data with `Default`; every field carries its unit.

use serde::{Deserialize, Serialize};
use trident_control::trajectory::MotionLimits;

/// How a fault takes the robot down.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultReaction {
    /// Torque off in the cycle the fault is found.
    TorqueOff,
    /// Decelerate along the path under control, then torque off.
    StopThenTorqueOff,
}

/// Which CPU the loop thread runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LoopCpu {
    /// The highest-numbered CPU the process may use, when it may use two or more; not pinned
    /// on a machine (or cpuset) of one CPU. Written `"auto"`. Resolved by
    /// [`crate::realtime::partition`], which the binary calls first thing (moving the process's
    /// threads is the program's decision, not the library's); a loop started without it is not
    /// pinned.
    #[default]
    Auto,
    /// Not pinned: the loop shares every CPU with the other threads. Written `"none"`.
    Unpinned,
    /// This CPU. Written as its number.
    Cpu(usize),
}

impl LoopCpu {
    /// The CPU, once resolved (`Auto` resolves at start-up, see
    /// [`crate::realtime::partition`]).
    pub fn index(self) -> Option<usize> {
        match self {
            LoopCpu::Cpu(c) => Some(c),
            _ => None,
        }
    }
}

impl std::fmt::Display for LoopCpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LoopCpu::Auto => write!(f, "auto"),
            LoopCpu::Unpinned => write!(f, "none"),
            LoopCpu::Cpu(c) => write!(f, "{c}"),
        }
    }
}

impl std::str::FromStr for LoopCpu {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(LoopCpu::Auto),
            "none" => Ok(LoopCpu::Unpinned),
            n => n
                .parse()
                .map(LoopCpu::Cpu)
                .map_err(|_| format!("expected auto, none or a CPU number, got {n:?}")),
        }
    }
}

impl Serialize for LoopCpu {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            LoopCpu::Cpu(c) => s.serialize_u64(*c as u64),
            other => s.serialize_str(&other.to_string()),
        }
    }
}

impl<'de> Deserialize<'de> for LoopCpu {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Index(usize),
            Word(String),
        }
        match Repr::deserialize(d)? {
            Repr::Index(c) => Ok(LoopCpu::Cpu(c)),
            Repr::Word(w) => w.parse().map_err(serde::de::Error::custom),
        }
    }
}

/// Requests for the loop thread's scheduling and memory. Each is tried; a refusal is
/// reported, not fatal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority (1–99; 0 stays in the normal scheduler). Default
    /// [`DEFAULT_FIFO_PRIORITY`], asked for whenever the process runs; granted to root,
    /// CAP_SYS_NICE or an `ulimit -r` (RLIMIT_RTPRIO) that high, reported as refused otherwise.
    /// The drive's own I/O thread (EtherCAT's TX/RX) gets the same.
    pub fifo_priority: Option<u8>,
    /// The loop thread's CPU: `"auto"` (default), `"none"` or a CPU number. The drive's I/O
    /// thread runs on the same CPU.
    pub cpu: LoopCpu,
    /// Keep every other thread of the process off the loop's CPU (when it has one and the
    /// process may use two CPUs or more). Default on.
    pub exclusive_cpu: bool,
    /// Lock the memory mapped when the loop starts (mlockall, current pages: the loop allocates
    /// nothing later), so the loop never waits on a page fault. Default on; without
    /// CAP_IPC_LOCK or a large enough `ulimit -l` it is refused and reported.
    pub lock_memory: bool,
    /// Stack the loop thread touches before its first cycle, so that its first deep call does
    /// not fault [KiB].
    pub prefault_stack_kib: u32,
    /// Hybrid wait: sleep until this long before each deadline, then spin to it [µs]; 0 sleeps
    /// all the way. Only used when the loop has a CPU of its own (pinned, others kept off);
    /// otherwise it sleeps all the way. Default 50 µs: past this machine's median wake-up
    /// latency, about 1 % of a 2 ms period spent spinning. Under half the period: a SCHED_FIFO
    /// thread that never sleeps is throttled by the kernel (`sched_rt_runtime_us`).
    pub spin_margin_us: u32,
    /// Hold a PM QoS request on `/dev/cpu_dma_latency` with this bound [µs] while the loop
    /// runs, keeping CPUs out of deep idle states (what cyclictest does by default, with 0).
    pub cpu_dma_latency_us: Option<u32>,
}

/// The loop's SCHED_FIFO priority unless configured: above the threads of a PREEMPT_RT
/// kernel's interrupts (50) and below the kernel's own watchdogs (99).
pub const DEFAULT_FIFO_PRIORITY: u8 = 80;

impl RealtimeConfig {
    /// The SCHED_FIFO priority asked for, if any (0 means none).
    pub fn fifo(&self) -> Option<u8> {
        self.fifo_priority.filter(|&p| p > 0)
    }

    /// Opt out of real-time treatment (`--no-realtime`): no SCHED_FIFO, no memory lock. The
    /// loop keeps its CPU and its prefaulted pages.
    pub fn without_realtime(mut self) -> Self {
        self.fifo_priority = None;
        self.lock_memory = false;
        self
    }
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            fifo_priority: Some(DEFAULT_FIFO_PRIORITY),
            cpu: LoopCpu::Auto,
            exclusive_cpu: true,
            lock_memory: true,
            prefault_stack_kib: 256,
            spin_margin_us: 50,
            cpu_dma_latency_us: None,
        }
    }
}

/// Limits the supervisor enforces.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyLimits {
    /// Following-error window [m].
    pub following_error_m: f64,
    /// How long the error may stay outside the window [s].
    pub following_error_timeout_s: f64,
    /// Oldest drive feedback accepted [s].
    pub feedback_watchdog_s: f64,
    /// Highest active joint speed [rad/s].
    pub max_joint_speed_rad_s: f64,
    /// Torque limit below the robot's own, if any [N·m].
    pub torque_limit_nm: Option<f64>,
    /// How long the torque may stay saturated [s].
    pub torque_saturation_timeout_s: f64,
    /// The runtime singularity margins as a fraction of the robot's path margins [-]: motion
    /// is planned with the full margins; the fault trips only well inside them.
    pub margin_fraction: f64,
    /// Consecutive overruns tolerated before the overrun fault.
    pub max_consecutive_overruns: u32,
    /// How long the drive may take to report enabled [s].
    pub enable_timeout_s: f64,
    /// Failed drive exchanges (a read or a write) in a row before the communication fault
    /// takes torque off.
    pub max_consecutive_drive_errors: u32,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            following_error_m: 0.003,
            following_error_timeout_s: 0.02,
            feedback_watchdog_s: 0.02,
            max_joint_speed_rad_s: 12.0,
            torque_limit_nm: None,
            torque_saturation_timeout_s: 0.2,
            margin_fraction: 0.5,
            max_consecutive_overruns: 20,
            enable_timeout_s: 1.0,
            max_consecutive_drive_errors: 3,
        }
    }
}

/// The configurable reactions (non-finite values, drive faults and stale feedback always take
/// torque off at once: without trustworthy feedback there is nothing to control with).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultReactions {
    /// Following error.
    pub following_error: FaultReaction,
    /// Joint speed.
    pub joint_speed: FaultReaction,
    /// Torque saturation.
    pub torque_limit: FaultReaction,
    /// Workspace or singularity margin.
    pub workspace: FaultReaction,
    /// Consecutive overruns.
    pub overruns: FaultReaction,
}

impl Default for FaultReactions {
    /// Overspeed takes torque off at once: the controller and feedback that let a joint run
    /// too fast are not trusted to brake it (drives treat overspeed the same way). A following
    /// error is more often a collision or a path too fast for the payload, where a monitored
    /// controlled stop (SS1) stops a fast robot shorter than letting it coast; the monitoring
    /// ends that stop with torque off at the first sign of bad feedback.
    fn default() -> Self {
        Self {
            following_error: FaultReaction::StopThenTorqueOff,
            joint_speed: FaultReaction::TorqueOff,
            torque_limit: FaultReaction::StopThenTorqueOff,
            workspace: FaultReaction::TorqueOff,
            overruns: FaultReaction::StopThenTorqueOff,
        }
    }
}

/// Controlled stops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopConfig {
    /// Peak deceleration along the path [m/s²].
    pub deceleration_m_s2: f64,
    /// Peak jerk of the braking [m/s³].
    pub jerk_m_s3: f64,
    /// A stop must reach standstill within this time, or it faults [s].
    pub time_limit_s: f64,
    /// Speed below which the robot counts as standing still [m/s].
    pub standstill_speed_m_s: f64,
}

impl Default for StopConfig {
    fn default() -> Self {
        Self {
            deceleration_m_s2: 10.0,
            jerk_m_s3: 400.0,
            time_limit_s: 1.0,
            standstill_speed_m_s: 0.01,
        }
    }
}

/// Jogging.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JogConfig {
    /// Highest jog speed [m/s] (at most 0.25).
    pub max_speed_m_s: f64,
    /// Peak acceleration [m/s²].
    pub acceleration_m_s2: f64,
    /// Peak jerk [m/s³].
    pub jerk_m_s3: f64,
    /// Without a heartbeat for this long the jog stops [s].
    pub heartbeat_timeout_s: f64,
}

impl Default for JogConfig {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.25,
            acceleration_m_s2: 2.0,
            jerk_m_s3: 50.0,
            heartbeat_timeout_s: 0.25,
        }
    }
}

/// Everything the runtime needs besides the robot, the drive and the first controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Control period [s] (0.25–10 ms).
    pub period_s: f64,
    /// Scheduling requests.
    pub realtime: RealtimeConfig,
    /// Safety limits.
    pub limits: SafetyLimits,
    /// Fault reactions.
    pub reactions: FaultReactions,
    /// Controlled stops.
    pub stop: StopConfig,
    /// Jogging.
    pub jog: JogConfig,
    /// Limits of the approach move prepended to a path.
    pub approach: ApproachLimits,
    /// Torque blend time when the controller or its gains change [s] (0 = switch in one cycle).
    pub transfer_s: f64,
    /// Blend time when a running trajectory is replaced [s].
    pub blend_s: f64,
    /// How far a path may start from the current position without an approach move [m].
    pub start_tolerance_m: f64,
    /// How far a replacement for a running trajectory may begin from the reference when the
    /// loop takes it [m]: the caller plans its approach from the reference it last saw, which
    /// moves on while it validates; the blend (`blend_s`) absorbs this much, beyond it the
    /// load is refused.
    pub replace_tolerance_m: f64,
    /// Velocity filter cut-off for encoder differences [Hz]: unset chooses one from the
    /// encoders' resolution ([`crate::velocity_filter`]: none for fine encoders or drives that
    /// report rates); 0: raw differences.
    pub velocity_cutoff_hz: Option<f64>,
    /// Samples the ring keeps for slow readers.
    pub sample_ring_capacity: usize,
    /// Events the event ring keeps.
    pub event_ring_capacity: usize,
    /// Commands that can wait in the queue.
    pub command_queue_capacity: usize,
}

/// S-curve limits of approach moves (a copy of [`MotionLimits`] that TOML can carry).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ApproachLimits {
    /// [m/s].
    pub max_velocity_m_s: f64,
    /// [m/s²].
    pub max_acceleration_m_s2: f64,
    /// [m/s³].
    pub max_jerk_m_s3: f64,
}

impl Default for ApproachLimits {
    fn default() -> Self {
        Self {
            max_velocity_m_s: 0.1,
            max_acceleration_m_s2: 1.0,
            max_jerk_m_s3: 20.0,
        }
    }
}

impl ApproachLimits {
    /// As the trajectory module's limits.
    pub fn motion_limits(&self) -> MotionLimits {
        MotionLimits {
            max_velocity: self.max_velocity_m_s,
            max_acceleration: self.max_acceleration_m_s2,
            max_jerk: self.max_jerk_m_s3,
        }
    }
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            period_s: 0.002,
            realtime: RealtimeConfig::default(),
            limits: SafetyLimits::default(),
            reactions: FaultReactions::default(),
            stop: StopConfig::default(),
            jog: JogConfig::default(),
            approach: ApproachLimits::default(),
            transfer_s: 0.02,
            blend_s: 0.2,
            start_tolerance_m: 1e-3,
            replace_tolerance_m: 0.05,
            velocity_cutoff_hz: None,
            sample_ring_capacity: 16_384,
            event_ring_capacity: 1024,
            command_queue_capacity: 64,
        }
    }
}

/// A configuration value out of range; names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{key}` {reason}")]
pub struct ConfigError {
    /// The key, e.g. `limits.following_error_m`.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError {
            key: key.into(),
            reason: format!("must be finite and positive, got {v}"),
        })
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError {
            key: key.into(),
            reason: format!("must be finite and non-negative, got {v}"),
        })
    }
}

impl RuntimeConfig {
    /// Check every value; the error names the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.period_s.is_finite() && (0.000_25..=0.010).contains(&self.period_s)) {
            return Err(ConfigError {
                key: "period_s".into(),
                reason: format!("must be between 0.00025 and 0.01 s, got {}", self.period_s),
            });
        }
        if let Some(p) = self.realtime.fifo_priority
            && p > 99
        {
            return Err(ConfigError {
                key: "realtime.fifo_priority".into(),
                reason: format!("must be 1–99 (0: the normal scheduler), got {p}"),
            });
        }
        if self.realtime.spin_margin_us as f64 * 1e-6 >= self.period_s / 2.0 {
            return Err(ConfigError {
                key: "realtime.spin_margin_us".into(),
                reason: format!(
                    "must be under half the period ({} µs), got {}",
                    self.period_s * 1e6 / 2.0,
                    self.realtime.spin_margin_us
                ),
            });
        }
        let l = &self.limits;
        positive("limits.following_error_m", l.following_error_m)?;
        non_negative(
            "limits.following_error_timeout_s",
            l.following_error_timeout_s,
        )?;
        positive("limits.feedback_watchdog_s", l.feedback_watchdog_s)?;
        positive("limits.max_joint_speed_rad_s", l.max_joint_speed_rad_s)?;
        if let Some(t) = l.torque_limit_nm {
            positive("limits.torque_limit_nm", t)?;
        }
        non_negative(
            "limits.torque_saturation_timeout_s",
            l.torque_saturation_timeout_s,
        )?;
        if !(l.margin_fraction.is_finite() && (0.0..=1.0).contains(&l.margin_fraction)) {
            return Err(ConfigError {
                key: "limits.margin_fraction".into(),
                reason: format!("must be in [0, 1], got {}", l.margin_fraction),
            });
        }
        positive("limits.enable_timeout_s", l.enable_timeout_s)?;
        if l.max_consecutive_drive_errors == 0 {
            return Err(ConfigError {
                key: "limits.max_consecutive_drive_errors".into(),
                reason: "must be at least 1".into(),
            });
        }
        positive("stop.deceleration_m_s2", self.stop.deceleration_m_s2)?;
        positive("stop.jerk_m_s3", self.stop.jerk_m_s3)?;
        positive("stop.time_limit_s", self.stop.time_limit_s)?;
        positive("stop.standstill_speed_m_s", self.stop.standstill_speed_m_s)?;
        positive("jog.max_speed_m_s", self.jog.max_speed_m_s)?;
        if self.jog.max_speed_m_s > 0.25 {
            return Err(ConfigError {
                key: "jog.max_speed_m_s".into(),
                reason: format!("must be at most 0.25 m/s, got {}", self.jog.max_speed_m_s),
            });
        }
        positive("jog.acceleration_m_s2", self.jog.acceleration_m_s2)?;
        positive("jog.jerk_m_s3", self.jog.jerk_m_s3)?;
        positive("jog.heartbeat_timeout_s", self.jog.heartbeat_timeout_s)?;
        positive("approach.max_velocity_m_s", self.approach.max_velocity_m_s)?;
        positive(
            "approach.max_acceleration_m_s2",
            self.approach.max_acceleration_m_s2,
        )?;
        positive("approach.max_jerk_m_s3", self.approach.max_jerk_m_s3)?;
        non_negative("transfer_s", self.transfer_s)?;
        non_negative("blend_s", self.blend_s)?;
        positive("start_tolerance_m", self.start_tolerance_m)?;
        positive("replace_tolerance_m", self.replace_tolerance_m)?;
        if let Some(hz) = self.velocity_cutoff_hz {
            non_negative("velocity_cutoff_hz", hz)?;
        }
        for (key, n) in [
            ("sample_ring_capacity", self.sample_ring_capacity),
            ("event_ring_capacity", self.event_ring_capacity),
            ("command_queue_capacity", self.command_queue_capacity),
        ] {
            if n < 2 {
                return Err(ConfigError {
                    key: key.into(),
                    reason: format!("must be at least 2, got {n}"),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_valid_and_bad_values_name_their_key() {
        RuntimeConfig::default().validate().unwrap();
        let mut c = RuntimeConfig {
            period_s: 0.02,
            ..RuntimeConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "period_s");
        c.period_s = 0.00025;
        c.validate().unwrap();
        c.limits.following_error_m = f64::NAN;
        assert_eq!(c.validate().unwrap_err().key, "limits.following_error_m");
        c.limits.following_error_m = 0.003;
        c.jog.max_speed_m_s = 0.3;
        assert_eq!(c.validate().unwrap_err().key, "jog.max_speed_m_s");
        c.jog.max_speed_m_s = 0.25;
        // A spin over half the 0.25 ms period would keep a SCHED_FIFO thread from sleeping.
        c.realtime.spin_margin_us = 125;
        assert_eq!(c.validate().unwrap_err().key, "realtime.spin_margin_us");
        c.realtime.spin_margin_us = 124;
        c.validate().unwrap();
        // SCHED_FIFO by default; 0 opts out, over 99 is refused.
        assert_eq!(c.realtime.fifo(), Some(DEFAULT_FIFO_PRIORITY));
        c.realtime.fifo_priority = Some(0);
        c.validate().unwrap();
        assert_eq!(c.realtime.fifo(), None);
        c.realtime.fifo_priority = Some(100);
        assert_eq!(c.validate().unwrap_err().key, "realtime.fifo_priority");
        let plain = RealtimeConfig::default().without_realtime();
        assert_eq!((plain.fifo(), plain.lock_memory), (None, false));
    }

    #[test]
    fn the_loops_cpu_reads_auto_none_or_a_number() {
        let read = |text: &str| toml_value(text).map(|c| c.cpu);
        assert_eq!(read(r#"cpu = "auto""#), Ok(LoopCpu::Auto));
        assert_eq!(read(r#"cpu = "none""#), Ok(LoopCpu::Unpinned));
        assert_eq!(read("cpu = 3"), Ok(LoopCpu::Cpu(3)));
        assert_eq!(read(""), Ok(LoopCpu::Auto));
        assert!(read(r#"cpu = "fast""#).is_err());
        assert!(read("cpu = -1").is_err());
        assert_eq!("2".parse::<LoopCpu>(), Ok(LoopCpu::Cpu(2)));
        assert_eq!(LoopCpu::Unpinned.to_string(), "none");
    }

    fn toml_value(text: &str) -> Result<RealtimeConfig, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }
}
