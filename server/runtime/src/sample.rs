//! What the loop publishes: one [`Sample`] per cycle and an [`Event`] per notable change.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use trident_control::ControllerKind;

use super::ring::Record;

/// The supervisor's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u8)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Mode {
    /// Torque off.
    #[default]
    Disabled = 0,
    /// Drive asked to enable; waiting for it to report enabled.
    Enabling = 1,
    /// Holding position under control.
    Enabled = 2,
    /// Following a trajectory.
    Running = 3,
    /// Decelerating along the path, then holding.
    Stopping = 4,
    /// Following a jog velocity command.
    Jogging = 5,
    /// Emergency stop: torque off, latched until reset.
    #[serde(rename = "estop")]
    EStop = 6,
    /// A fault latched; torque off (after a controlled stop if its reaction says so).
    Fault = 7,
}

impl Mode {
    /// Every mode, in code order.
    pub const ALL: [Mode; 8] = [
        Mode::Disabled,
        Mode::Enabling,
        Mode::Enabled,
        Mode::Running,
        Mode::Stopping,
        Mode::Jogging,
        Mode::EStop,
        Mode::Fault,
    ];

    /// From its code; unknown codes read as `Disabled`.
    pub fn from_code(code: u8) -> Self {
        Self::ALL.get(code as usize).copied().unwrap_or_default()
    }

    /// From its [`name`](Self::name).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The name used in the API and logs.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Disabled => "disabled",
            Mode::Enabling => "enabling",
            Mode::Enabled => "enabled",
            Mode::Running => "running",
            Mode::Stopping => "stopping",
            Mode::Jogging => "jogging",
            Mode::EStop => "estop",
            Mode::Fault => "fault",
        }
    }

    /// Whether the controller drives the actuators in this mode (fault stops aside).
    pub fn is_controlled(self) -> bool {
        matches!(
            self,
            Mode::Enabled | Mode::Running | Mode::Stopping | Mode::Jogging
        )
    }
}

/// Why the supervisor latched a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u8)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum FaultKind {
    /// No fault.
    #[default]
    None = 0,
    /// Following error above the window for longer than the timeout.
    FollowingError = 1,
    /// The estimate or the torque is NaN or infinite, or the estimate could not be computed.
    NonFinite = 2,
    /// The drive reports a fault.
    Drive = 3,
    /// Drive feedback older than the watchdog limit.
    StaleFeedback = 4,
    /// A joint faster than its limit.
    JointSpeed = 5,
    /// Torque saturated for longer than allowed.
    TorqueLimit = 6,
    /// The end-effector left the workspace or crossed a singularity margin.
    Workspace = 7,
    /// More than the allowed number of consecutive overruns.
    Overruns = 8,
    /// The drive did not report enabled in time.
    EnableTimeout = 9,
    /// A controlled stop did not reach standstill in time.
    StopTimeout = 10,
    /// Drive calls failed: several exchanges in a row, or a request (enable, disable, reset).
    Communication = 11,
}

impl FaultKind {
    /// Every kind, in code order.
    pub const ALL: [FaultKind; 12] = [
        FaultKind::None,
        FaultKind::FollowingError,
        FaultKind::NonFinite,
        FaultKind::Drive,
        FaultKind::StaleFeedback,
        FaultKind::JointSpeed,
        FaultKind::TorqueLimit,
        FaultKind::Workspace,
        FaultKind::Overruns,
        FaultKind::EnableTimeout,
        FaultKind::StopTimeout,
        FaultKind::Communication,
    ];

    /// From its code; unknown codes read as `None`.
    pub fn from_code(code: u8) -> Self {
        Self::ALL.get(code as usize).copied().unwrap_or_default()
    }

    /// From its [`name`](Self::name).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The name used in the API and logs.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::None => "none",
            FaultKind::FollowingError => "following-error",
            FaultKind::NonFinite => "non-finite",
            FaultKind::Drive => "drive",
            FaultKind::StaleFeedback => "stale-feedback",
            FaultKind::JointSpeed => "joint-speed",
            FaultKind::TorqueLimit => "torque-limit",
            FaultKind::Workspace => "workspace",
            FaultKind::Overruns => "overruns",
            FaultKind::EnableTimeout => "enable-timeout",
            FaultKind::StopTimeout => "stop-timeout",
            FaultKind::Communication => "communication",
        }
    }

    /// The detail value of this fault's event in words: a drive's fault code in hex with its
    /// CiA 402 meaning (`drive fault code 0xFF01: device specific: …`), anything else as its
    /// meaning and the number. Off the loop (it allocates).
    pub fn describe_detail(self, detail: f64) -> String {
        match self {
            FaultKind::None => String::new(),
            FaultKind::Drive if detail.is_finite() && (0.0..=65535.0).contains(&detail) => {
                let code = detail as u16;
                format!(
                    "drive fault code {code:#06X}: {}",
                    crate::cia402::error_text(code)
                )
            }
            _ if !detail.is_finite() => format!("{}: none", self.detail_meaning()),
            _ => format!("{} {detail:.4}", self.detail_meaning()),
        }
    }

    /// How the robot went down, in words: a fault event's `controlled_stop` flag.
    pub fn reaction_text(controlled_stop: bool) -> &'static str {
        if controlled_stop {
            "controlled stop, then torque off"
        } else {
            "torque off"
        }
    }

    /// What an operator does about this fault before a reset, in words.
    pub fn remedy(self) -> &'static str {
        match self {
            FaultKind::None => "",
            FaultKind::FollowingError => {
                "the arm could not follow its reference: look for a collision or a blocked \
                 joint, and check the gains; then reset and enable"
            }
            FaultKind::NonFinite => {
                "the estimate or the torque was not a number: check the encoder feedback (Drive \
                 panel) and the gains"
            }
            FaultKind::Drive => {
                "a drive reports a fault: the Drive panel names the axis, its code and meaning; \
                 remove the cause at the drive, then reset"
            }
            FaultKind::StaleFeedback => {
                "the drive's feedback stopped updating: check the drive and its connection"
            }
            FaultKind::JointSpeed => {
                "a joint ran faster than its limit: slow the trajectory or soften the gains"
            }
            FaultKind::TorqueLimit => {
                "the actuators saturated for too long: slow the trajectory or lower the gains"
            }
            FaultKind::Workspace => {
                "the arm left the workspace or came near a singularity: with torque off, move it \
                 back inside, then reset"
            }
            FaultKind::Overruns => {
                "the loop missed its deadlines: see the period error; run serve with real-time \
                 priority (its default) on a quieter machine, or a longer period"
            }
            FaultKind::EnableTimeout => {
                "the drive did not enable: check its power and safe torque off, and the state \
                 the Drive panel shows"
            }
            FaultKind::StopTimeout => {
                "the controlled stop did not reach standstill in time: check for an external \
                 force or a slipping joint"
            }
            FaultKind::Communication => {
                "calls to the drive failed: check the bus cable and the drives' states (Drive \
                 panel)"
            }
        }
    }

    /// What the detail value of this fault's event means, with its unit.
    pub fn detail_meaning(self) -> &'static str {
        match self {
            FaultKind::None => "",
            FaultKind::FollowingError => "error norm [m]",
            FaultKind::NonFinite => "0 = estimate, 1 = torque",
            FaultKind::Drive => "drive fault code",
            FaultKind::StaleFeedback => "feedback age [s]",
            FaultKind::JointSpeed => "joint speed [rad/s]",
            FaultKind::TorqueLimit => "saturated time [s]",
            FaultKind::Workspace => {
                "min |sin θb| (which 1) or σmin(U) (which 2); NaN when out of reach"
            }
            FaultKind::Overruns => "consecutive overruns",
            FaultKind::EnableTimeout => "waited [s]",
            FaultKind::StopTimeout => "speed at timeout [m/s]",
            FaultKind::Communication => "DriveError::code of the last failure",
        }
    }
}

/// Sample flag bits.
pub mod flags {
    /// Actuator 1, 2, 3 clamped at the torque limit (bits 0–2).
    pub const SATURATED: [u32; 3] = [1, 2, 4];
    /// Torque is being blended from the previous controller to the new one.
    pub const TRANSFER: u32 = 1 << 3;
    /// The reference is blending from a replaced trajectory into the new one.
    pub const BLEND: u32 = 1 << 4;
    /// The reference is on the approach move before the path.
    pub const APPROACH: u32 = 1 << 5;
    /// A fault reaction is stopping the robot under control.
    pub const FAULT_STOP: u32 = 1 << 6;
    /// The previous cycle ended after this cycle's deadline.
    pub const OVERRUN: u32 = 1 << 7;
    /// Torque is applied this cycle.
    pub const TORQUE_ON: u32 = 1 << 8;
    /// The drive's feedback was stale this cycle.
    pub const STALE: u32 = 1 << 9;
    /// The running program holds at an M0 pause until resumed.
    pub const PAUSED: u32 = 1 << 10;
}

/// Everything about one control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Cycle number since the loop started (0, 1, 2, … with no gaps).
    pub seq: u64,
    /// Control time: the cycle's scheduled start since the loop started [s].
    pub time_s: f64,
    /// The loop clock (`CLOCK_MONOTONIC` for the real thread) at the cycle's start [ns], for
    /// end-to-end latency measurements.
    pub timestamp_ns: u64,
    /// Mode during this cycle (after this cycle's commands and checks).
    pub mode: Mode,
    /// The latched fault, if any.
    pub fault: FaultKind,
    /// The controller law in effect.
    pub controller: ControllerKind,
    /// Version of the controller and gains that computed this cycle's torque.
    pub gains_version: u64,
    /// Version of the trajectory in use (0 = none loaded).
    pub trajectory_version: u64,
    /// Time along the loaded trajectory (including its approach) [s].
    pub trajectory_time_s: f64,
    /// Desired position [m].
    pub reference_m: Vector2<f64>,
    /// Desired velocity [m/s].
    pub reference_velocity_m_s: Vector2<f64>,
    /// Desired acceleration [m/s²].
    pub reference_acceleration_m_s2: Vector2<f64>,
    /// Estimated position [m].
    pub position_m: Vector2<f64>,
    /// Estimated velocity [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// Tracking error, desired − estimated [m].
    pub error_m: Vector2<f64>,
    /// Error rate [m/s].
    pub error_rate_m_s: Vector2<f64>,
    /// Torques written to the drive [N·m].
    pub torque_nm: Vector3<f64>,
    /// Theorem 1's V of the NCT error (0 for other laws or with torque off).
    pub lyapunov: f64,
    /// Active joint angles as read [rad].
    pub joint_angles_rad: Vector3<f64>,
    /// Active joint rates used by the estimator [rad/s].
    pub joint_rates_rad_s: Vector3<f64>,
    /// This cycle's start minus its deadline [s].
    pub period_error_s: f64,
    /// The previous cycle's compute time [s].
    pub compute_s: f64,
    /// [`flags`] bits.
    pub flags: u32,
}

fn kind_code(kind: ControllerKind) -> u8 {
    match kind {
        ControllerKind::Pd => 0,
        ControllerKind::Npd => 1,
        ControllerKind::Apd => 2,
        ControllerKind::Ct => 3,
        ControllerKind::Nct => 4,
    }
}

fn kind_from_code(code: u8) -> ControllerKind {
    match code {
        0 => ControllerKind::Pd,
        1 => ControllerKind::Npd,
        2 => ControllerKind::Apd,
        3 => ControllerKind::Ct,
        _ => ControllerKind::Nct,
    }
}

/// Writes f64 and u64 fields into consecutive words.
struct Words<'a> {
    words: &'a mut [u64],
    at: usize,
}

impl Words<'_> {
    fn u(&mut self, v: u64) {
        self.words[self.at] = v;
        self.at += 1;
    }
    fn f(&mut self, v: f64) {
        self.u(v.to_bits());
    }
    fn vec<const N: usize>(&mut self, v: &nalgebra::SVector<f64, N>) {
        for x in v.iter() {
            self.f(*x);
        }
    }
}

/// Reads fields back in the same order.
struct Fields<'a> {
    words: &'a [u64],
    at: usize,
}

impl Fields<'_> {
    fn u(&mut self) -> u64 {
        self.at += 1;
        self.words[self.at - 1]
    }
    fn f(&mut self) -> f64 {
        f64::from_bits(self.u())
    }
    fn vec<const N: usize>(&mut self) -> nalgebra::SVector<f64, N> {
        nalgebra::SVector::<f64, N>::from_fn(|_, _| self.f())
    }
}

impl Sample {
    /// The sample as its ring carries it: equal words are the same sample bit for bit (what
    /// a replay compares).
    pub fn to_words(&self) -> [u64; Sample::WORDS] {
        let mut words = [0; Sample::WORDS];
        self.encode(&mut words);
        words
    }
}

impl Record for Sample {
    const WORDS: usize = 33;

    fn encode(&self, words: &mut [u64]) {
        let mut w = Words { words, at: 0 };
        w.u(self.seq);
        w.f(self.time_s);
        w.u(self.timestamp_ns);
        w.u(self.mode as u64
            | (self.fault as u64) << 8
            | (kind_code(self.controller) as u64) << 16
            | (self.flags as u64) << 32);
        w.u(self.gains_version);
        w.u(self.trajectory_version);
        w.f(self.trajectory_time_s);
        w.vec(&self.reference_m);
        w.vec(&self.reference_velocity_m_s);
        w.vec(&self.reference_acceleration_m_s2);
        w.vec(&self.position_m);
        w.vec(&self.velocity_m_s);
        w.vec(&self.error_m);
        w.vec(&self.error_rate_m_s);
        w.vec(&self.torque_nm);
        w.f(self.lyapunov);
        w.vec(&self.joint_angles_rad);
        w.vec(&self.joint_rates_rad_s);
        w.f(self.period_error_s);
        w.f(self.compute_s);
        debug_assert_eq!(w.at, Self::WORDS);
    }

    fn decode(words: &[u64]) -> Self {
        let mut r = Fields { words, at: 0 };
        let seq = r.u();
        let time_s = r.f();
        let timestamp_ns = r.u();
        let packed = r.u();
        Self {
            seq,
            time_s,
            timestamp_ns,
            mode: Mode::from_code(packed as u8),
            fault: FaultKind::from_code((packed >> 8) as u8),
            controller: kind_from_code((packed >> 16) as u8),
            flags: (packed >> 32) as u32,
            gains_version: r.u(),
            trajectory_version: r.u(),
            trajectory_time_s: r.f(),
            reference_m: r.vec(),
            reference_velocity_m_s: r.vec(),
            reference_acceleration_m_s2: r.vec(),
            position_m: r.vec(),
            velocity_m_s: r.vec(),
            error_m: r.vec(),
            error_rate_m_s: r.vec(),
            torque_nm: r.vec(),
            lyapunov: r.f(),
            joint_angles_rad: r.vec(),
            joint_rates_rad_s: r.vec(),
            period_error_s: r.f(),
            compute_s: r.f(),
        }
    }
}

/// What happened, for the event log.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum EventKind {
    /// Nothing (the default record).
    #[default]
    None,
    /// The mode changed.
    ModeChanged {
        /// Before.
        from: Mode,
        /// After.
        to: Mode,
    },
    /// A fault latched.
    Fault {
        /// Which.
        kind: FaultKind,
        /// Whether the reaction stops under control before torque off.
        controlled_stop: bool,
        /// A number that says how bad (see [`FaultKind::detail_meaning`]).
        detail: f64,
        /// The limit `detail` crossed, in the same unit (NaN where the check has none: a
        /// drive's code, a value that is not a number).
        limit: f64,
        /// How long the condition had held when it tripped [s]: the time outside the window
        /// of a windowed check, the time stopping or enabling; 0 for a check that trips in the
        /// cycle it sees the condition.
        duration_s: f64,
        /// Which one, from 1: the joint (joint speed), the actuator (torque limit), the margin
        /// crossed (workspace: 1 |sin θb|, 2 σmin(U)), how a stop failed (stop timeout: 1 the
        /// time ran out, 2 it sped up during a fault stop); 0: none in particular.
        which: u8,
        /// The control law in effect.
        controller: ControllerKind,
        /// The gains version in effect.
        gains_version: u64,
    },
    /// New controller or gains in effect.
    GainsChanged {
        /// The new version.
        version: u64,
        /// The law.
        kind: ControllerKind,
    },
    /// A trajectory was loaded.
    TrajectoryLoaded {
        /// Its version.
        version: u64,
        /// Duration including the approach [s].
        duration_s: f64,
    },
    /// A running trajectory completed.
    TrajectoryDone {
        /// Its version.
        version: u64,
    },
}

/// An event with its time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Event {
    /// The cycle it happened in.
    pub seq: u64,
    /// Control time [s].
    pub time_s: f64,
    /// What.
    pub kind: EventKind,
}

impl Record for Event {
    const WORDS: usize = 8;

    fn encode(&self, words: &mut [u64]) {
        let (tag, a, b, c, d, e) = match self.kind {
            EventKind::None => (0, 0, 0, 0.0, 0.0, 0.0),
            EventKind::ModeChanged { from, to } => (1, from as u64, to as u64, 0.0, 0.0, 0.0),
            EventKind::Fault {
                kind,
                controlled_stop,
                detail,
                limit,
                duration_s,
                which,
                controller,
                gains_version,
            } => (
                2,
                kind as u64
                    | (controlled_stop as u64) << 8
                    | (which as u64) << 16
                    | (kind_code(controller) as u64) << 24,
                gains_version,
                detail,
                limit,
                duration_s,
            ),
            EventKind::GainsChanged { version, kind } => {
                (3, version, kind_code(kind) as u64, 0.0, 0.0, 0.0)
            }
            EventKind::TrajectoryLoaded {
                version,
                duration_s,
            } => (4, version, 0, duration_s, 0.0, 0.0),
            EventKind::TrajectoryDone { version } => (5, version, 0, 0.0, 0.0, 0.0),
        };
        words.copy_from_slice(&[
            self.seq,
            self.time_s.to_bits(),
            tag,
            a,
            b,
            c.to_bits(),
            d.to_bits(),
            e.to_bits(),
        ]);
    }

    fn decode(w: &[u64]) -> Self {
        let c = f64::from_bits(w[5]);
        let kind = match w[2] {
            1 => EventKind::ModeChanged {
                from: Mode::from_code(w[3] as u8),
                to: Mode::from_code(w[4] as u8),
            },
            2 => EventKind::Fault {
                kind: FaultKind::from_code(w[3] as u8),
                controlled_stop: (w[3] >> 8) & 1 != 0,
                detail: c,
                limit: f64::from_bits(w[6]),
                duration_s: f64::from_bits(w[7]),
                which: (w[3] >> 16) as u8,
                controller: kind_from_code((w[3] >> 24) as u8),
                gains_version: w[4],
            },
            3 => EventKind::GainsChanged {
                version: w[3],
                kind: kind_from_code(w[4] as u8),
            },
            4 => EventKind::TrajectoryLoaded {
                version: w[3],
                duration_s: c,
            },
            5 => EventKind::TrajectoryDone { version: w[3] },
            _ => EventKind::None,
        };
        Self {
            seq: w[0],
            time_s: f64::from_bits(w[1]),
            kind,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::rng::SplitMix64;

    #[test]
    fn samples_round_trip_through_words() {
        let mut rng = SplitMix64::new(3);
        let mut r = || rng.range(-10.0, 10.0);
        for k in 0..200u64 {
            let s = Sample {
                seq: k,
                time_s: r(),
                timestamp_ns: k * 1_000_003,
                mode: Mode::from_code((k % 8) as u8),
                fault: FaultKind::from_code((k % 11) as u8),
                controller: kind_from_code((k % 5) as u8),
                gains_version: k * 3,
                trajectory_version: k * 7,
                trajectory_time_s: r(),
                reference_m: Vector2::new(r(), r()),
                reference_velocity_m_s: Vector2::new(r(), r()),
                reference_acceleration_m_s2: Vector2::new(r(), r()),
                position_m: Vector2::new(r(), r()),
                velocity_m_s: Vector2::new(r(), r()),
                error_m: Vector2::new(r(), r()),
                error_rate_m_s: Vector2::new(r(), r()),
                torque_nm: Vector3::new(r(), r(), r()),
                lyapunov: r(),
                joint_angles_rad: Vector3::new(r(), r(), r()),
                joint_rates_rad_s: Vector3::new(r(), r(), r()),
                period_error_s: r(),
                compute_s: r(),
                flags: (k as u32).wrapping_mul(2_654_435_761),
            };
            let mut words = [0u64; Sample::WORDS];
            s.encode(&mut words);
            assert_eq!(Sample::decode(&words), s);
        }
    }

    #[test]
    fn events_round_trip_through_words() {
        let events = [
            EventKind::ModeChanged {
                from: Mode::Enabled,
                to: Mode::Running,
            },
            EventKind::Fault {
                kind: FaultKind::Workspace,
                controlled_stop: true,
                detail: 0.12,
                limit: 0.2,
                duration_s: 0.0,
                which: 2,
                controller: ControllerKind::Ct,
                gains_version: 7,
            },
            EventKind::Fault {
                kind: FaultKind::FollowingError,
                controlled_stop: false,
                detail: 0.0048,
                limit: 0.003,
                duration_s: 0.02,
                which: 0,
                controller: ControllerKind::Nct,
                gains_version: u64::MAX,
            },
            EventKind::GainsChanged {
                version: 9,
                kind: ControllerKind::Ct,
            },
            EventKind::TrajectoryLoaded {
                version: 4,
                duration_s: 1.25,
            },
            EventKind::TrajectoryDone { version: 4 },
        ];
        for (i, kind) in events.into_iter().enumerate() {
            let e = Event {
                seq: i as u64,
                time_s: 0.5,
                kind,
            };
            let mut words = [0u64; Event::WORDS];
            e.encode(&mut words);
            assert_eq!(Event::decode(&words), e);
        }
    }

    #[test]
    fn a_drive_fault_code_reads_in_hex_with_its_meaning() {
        assert_eq!(
            FaultKind::Drive.describe_detail(65281.0),
            "drive fault code 0xFF01: device specific: the simulated plant cannot continue"
        );
        assert_eq!(
            FaultKind::Drive.describe_detail(f64::from(0x2310u16)),
            "drive fault code 0x2310: continuous over-current"
        );
        assert_eq!(
            FaultKind::JointSpeed.describe_detail(12.5),
            "joint speed [rad/s] 12.5000"
        );
    }
}
