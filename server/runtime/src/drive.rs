//! The drive interface: what the loop needs from the actuators and encoders.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The time of one cycle, as the loop sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CycleTime {
    /// The loop clock now [ns].
    pub now_ns: u64,
    /// This cycle's deadline, its scheduled start, on the loop clock (`now_ns` minus the
    /// wake-up's lateness) [ns].
    pub deadline_ns: u64,
    /// Scheduled time since the previous cycle (one period, more after missed deadlines; 0 on
    /// the first cycle) [s].
    pub dt_s: f64,
}

/// The drive's power state, as CiA 402's state machine reduces to for the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriveState {
    /// Power stage off ("switch on disabled" / "ready to switch on" / "switched on").
    #[default]
    Disabled,
    /// Asked to enable, on the way to "operation enabled".
    Enabling,
    /// "Operation enabled": torque commands are applied.
    Enabled,
    /// "Fault": the drive removed torque itself; see the fault code.
    Fault,
}

/// One cycle's feedback from the drive.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DriveFeedback {
    /// When the encoders were latched, on the loop clock [ns]. Feedback that stops advancing
    /// is stale.
    pub timestamp_ns: u64,
    /// Active joint angles [rad] (absolute, from +x).
    pub angles_rad: Vector3<f64>,
    /// Joint rates if the drive measures them [rad/s].
    pub rates_rad_s: Option<Vector3<f64>>,
    /// Torque the drive reports applying [N·m].
    pub torque_actual_nm: Vector3<f64>,
    /// Power state.
    pub state: DriveState,
    /// The drive's fault code (CiA 402 object 0x603F), 0 when none.
    pub fault_code: u16,
}

/// Why a drive call failed (plain data: nothing to allocate, so the loop can hold and count it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DriveError {
    /// The bus exchange failed: the frame was lost or timed out, or a working counter was
    /// wrong.
    #[error("drive communication failed")]
    Communication,
    /// The drive refused the request (a state transition it does not allow now); the code is
    /// the drive's own (CiA 402: its error code, 0 when it gives none).
    #[error("the drive refused the request (code {code:#06x})")]
    Refused {
        /// The drive's code.
        code: u16,
    },
    /// The drive is in fault with this code (CiA 402 object 0x603F).
    #[error("the drive is in fault (code {code:#06x})")]
    Fault {
        /// The drive's fault code.
        code: u16,
    },
    /// The drive did not answer or complete the request in time.
    #[error("the drive did not answer in time")]
    Timeout,
    /// Used before `start` or after `stop`.
    #[error("drive not started")]
    NotStarted,
}

impl DriveError {
    /// A number for the error, carried as the detail of a communication fault: 1
    /// communication, 2 refused, 3 fault, 4 timeout, 5 not started; plus the drive's code
    /// × 16 where there is one.
    pub fn code(self) -> u32 {
        match self {
            DriveError::Communication => 1,
            DriveError::Refused { code } => 2 + 16 * code as u32,
            DriveError::Fault { code } => 3 + 16 * code as u32,
            DriveError::Timeout => 4,
            DriveError::NotStarted => 5,
        }
    }

    /// The error of a [`code`](Self::code) (a recorded cycle's, for replay); `None` for 0 and
    /// codes no error has.
    pub fn from_code(code: u32) -> Option<Self> {
        let drive = u16::try_from(code / 16).ok()?;
        match (code % 16, drive) {
            (1, 0) => Some(DriveError::Communication),
            (2, code) => Some(DriveError::Refused { code }),
            (3, code) => Some(DriveError::Fault { code }),
            (4, 0) => Some(DriveError::Timeout),
            (5, 0) => Some(DriveError::NotStarted),
            _ => None,
        }
    }
}

/// Why a drive did not start: the kind, and what the drive said (off the cycle, so it may
/// allocate).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{error}: {detail}")]
pub struct DriveStartError {
    /// What kind of failure.
    pub error: DriveError,
    /// The drive's own description (which device, which object).
    pub detail: String,
}

/// What a drive reports when it starts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveInfo {
    /// Human-readable name.
    pub name: String,
    /// Its own torque limit [N·m].
    pub torque_limit_nm: f64,
    /// Whether it reports joint rates.
    pub rate_feedback: bool,
    /// `sim` or `ethercat`.
    pub kind: &'static str,
    /// The encoders' resolution at each joint [rad per count], when the drive knows it: the
    /// loop filters differenced rates by it ([`crate::velocity_filter`]).
    pub joint_rad_per_count: Option<[f64; 3]>,
    /// How long after a reset a drive may take to fault again when the cause is still there
    /// (a real drive re-checks its power stage and encoder before it reports ready): a reset
    /// is reported cleared only once this long has passed without the fault [s].
    pub reset_settle_s: f64,
    /// What it said about itself at start-up, a line each (identities, distributed clocks,
    /// scalings), for the log and the API.
    pub details: Vec<String>,
}

/// A set of three servo drives on the active joints, as the loop uses them.
///
/// Per-cycle calls (`read`, `write`, `enable`, `disable`, `reset_fault`) run on the real-time
/// thread: they must not allocate, lock, log or block beyond the bus transfer itself.
/// `start` and `stop` run once, off the cycle, and may do anything.
///
/// # Fitting a real drive: EtherCAT, CiA 402, cyclic synchronous torque
/// The trait is shaped so that an EtherCAT master (e.g. ethercrab) with three CiA 402 drives in
/// cyclic synchronous torque mode (CST, mode of operation 10) fits behind it:
/// - `start`: bring the bus to OP, map the PDOs (RxPDO: controlword 0x6040, target torque 0x6071;
///   TxPDO: statusword 0x6041, position actual 0x6064, velocity actual 0x606C, torque actual
///   0x6077, error code 0x603F), configure distributed clocks with the loop's period, set 0x6060 = 10.
/// - `read`: the process data of the last exchange: scale position counts to radians (through the
///   gear), velocity likewise, torque in per-mille of rated torque to N·m; the timestamp is the DC
///   latch time mapped onto the loop clock; `state` from the statusword; a wrong working
///   counter is [`DriveError::Communication`].
/// - `write`: the target torque into the RxPDO; the exchange itself happens once per cycle.
/// - `enable`: step the controlword through shutdown (6) → switch on (7) → enable operation (15),
///   one step per cycle, reporting [`DriveState::Enabling`] until the statusword says
///   "operation enabled". `disable`: controlword 0 (power stage off). `reset_fault`: the
///   controlword's fault-reset edge (0x80).
/// - `stop`: disable, then take the bus back to INIT.
///
/// A drive's own watchdog (the sync manager watchdog) removes torque if the loop stops writing;
/// the loop's watchdog on `timestamp_ns` catches the other direction.
///
/// # Errors are never dropped
/// Every per-cycle call returns a [`DriveError`]. The loop counts each failed call in
/// [`LoopStats`](crate::LoopStats) (`drive_read_errors`, `drive_write_errors`,
/// `drive_request_errors`), latches a `communication` fault (torque off) once
/// `limits.max_consecutive_drive_errors` exchanges in a row have failed, and latches it at once
/// when a request (enable, disable, reset) fails; [`DriveError::Fault`] latches a `drive` fault
/// with the drive's code.
pub trait Drive: Send {
    /// Bring the drive up; torque stays off.
    fn start(&mut self) -> Result<DriveInfo, DriveStartError>;
    /// This cycle's feedback into `feedback`.
    fn read(&mut self, time: &CycleTime, feedback: &mut DriveFeedback) -> Result<(), DriveError>;
    /// This cycle's torque command [N·m]; ignored by the drive unless it is enabled.
    fn write(&mut self, torque_nm: &Vector3<f64>) -> Result<(), DriveError>;
    /// Ask for torque on; `read` reports when it is.
    fn enable(&mut self) -> Result<(), DriveError>;
    /// Torque off now.
    fn disable(&mut self) -> Result<(), DriveError>;
    /// Clear a latched drive fault (torque stays off).
    fn reset_fault(&mut self) -> Result<(), DriveError>;
    /// Torque off and shut down communication.
    fn stop(&mut self);
    /// What the drive publishes per axis (and per bus) for operators; the same monitor for the
    /// drive's whole life.
    fn monitor(&self) -> std::sync::Arc<crate::DriveMonitor>;
    /// A moment one of the loop's deadlines should fall on (the loop keeps whole periods from
    /// it), for a drive with a cycle of its own: a bus on distributed clocks wants its frames a
    /// fixed time after its sync pulses. `None` (the default): the loop's beat starts when the
    /// loop does. Read once, before the first cycle; keeping the loop on the drive's clock for
    /// hours is the cadence's job, not this anchor's.
    fn deadline_anchor(&self) -> Option<std::time::Instant> {
        None
    }
    /// How far to move the next deadline to stay at its phase on the drive's clock, once per
    /// cycle (on the loop thread, after `write`) [ns]: a drive with a clock of its own (EtherCAT
    /// distributed clocks) steers the loop's host-clock grid by the phase it measures, since
    /// the two crystals differ by tens of ppm. Bounded by the drive; 0 (the default): the host
    /// grid.
    fn deadline_shift_ns(&mut self) -> i64 {
        0
    }
    /// Work of the drive's own between cycles, on the loop thread after the cycle's compute
    /// time is taken and before it sleeps: the simulated robot moves its plant on through the
    /// next `period_s` here, so that `read` only reads — as a real drive's would — and neither
    /// the wake-up nor the compute time carries the plant. The same rules as `read`. The
    /// default does nothing.
    fn between_cycles(&mut self, period_s: f64) {
        let _ = period_s;
    }
}
