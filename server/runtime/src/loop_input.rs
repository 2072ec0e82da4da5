//! What the loop consumed in one cycle, bit for bit: the record that makes a cycle replayable.
//!
//! [`ControlLoop::cycle`](crate::ControlLoop::cycle) fills one [`LoopInput`] as it goes — the
//! cycle's clock values, the stop and e-stop tickets it read, every command it took from the
//! queue, the drive's reading and the outcome of every drive call — and publishes it on its own
//! ring beside the cycle's [`Sample`](crate::Sample), with the same sequence number. Fed back
//! through the same loop code (see [`crate::replay`]) the record gives the same sample.
//!
//! A command's payload (a trajectory, a controller) does not fit a fixed record: the record
//! holds its ticket, and the payload itself travels beside it ([`crate::replay::Payload`],
//! journaled by the caller's side as it sends the command).
//!
//! The record is written in the word format of [`crate::words`] (its layout is this file's
//! field order); [`LOOP_INPUT_VERSION`] changes whenever that order or a field's meaning does.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::cadence::CycleTiming;
use super::control_loop::MAX_COMMANDS_PER_CYCLE;
use super::drive::{CycleTime, DriveError, DriveFeedback};
use super::ring::Record;
use super::words;

/// The version of [`LoopInput`]'s layout.
pub const LOOP_INPUT_VERSION: u32 = 1;

/// Drive requests (enable, disable, reset) one cycle records at most; more are counted in
/// [`LoopInput::requests_dropped`] (a replay of such a cycle says so).
pub const MAX_DRIVE_REQUESTS: usize = 4;

/// Which command a [`CommandInput`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum CommandKind {
    /// No command (an unused slot).
    #[default]
    None,
    /// [`Command::Enable`](crate::Command::Enable).
    Enable,
    /// [`Command::Disable`](crate::Command::Disable).
    Disable,
    /// [`Command::Start`](crate::Command::Start).
    Start,
    /// [`Command::Stop`](crate::Command::Stop).
    Stop,
    /// [`Command::EStop`](crate::Command::EStop).
    EStop,
    /// [`Command::Reset`](crate::Command::Reset).
    Reset,
    /// [`Command::Load`](crate::Command::Load): the payload is journaled under the ticket.
    Load,
    /// [`Command::SetController`](crate::Command::SetController): the payload is journaled
    /// under the ticket.
    SetController,
    /// [`Command::Jog`](crate::Command::Jog), with [`CommandInput::velocity_m_s`].
    Jog,
    /// [`Command::Taken`](crate::Command::Taken).
    Taken,
    /// [`Command::Resume`](crate::Command::Resume) (added after layout 1's other kinds, so
    /// earlier records read the same).
    Resume,
}

impl CommandKind {
    /// The command's kind.
    pub fn of(command: &crate::Command) -> Self {
        use crate::Command as C;
        match command {
            C::Enable => Self::Enable,
            C::Disable => Self::Disable,
            C::Start => Self::Start,
            C::Stop => Self::Stop,
            C::EStop => Self::EStop,
            C::Reset => Self::Reset,
            C::Load(_) => Self::Load,
            C::SetController(_) => Self::SetController,
            C::Jog { .. } => Self::Jog,
            C::Taken => Self::Taken,
            C::Resume => Self::Resume,
        }
    }

    /// The command's name (what [`Command::name`](crate::Command::name) says).
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Enable => "enable",
            Self::Disable => "disable",
            Self::Start => "start",
            Self::Stop => "stop",
            Self::EStop => "estop",
            Self::Reset => "reset",
            Self::Load => "load",
            Self::SetController => "set-controller",
            Self::Jog => "jog",
            Self::Taken => "taken",
            Self::Resume => "resume",
        }
    }
}

/// One command the loop took from its queue.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CommandInput {
    /// Its ticket (unique; orders it against stops and e-stops).
    pub ticket: u64,
    /// Which command.
    pub kind: CommandKind,
    /// A jog's velocity [m/s]; zero for the others.
    pub velocity_m_s: Vector2<f64>,
}

/// Which drive request a [`RequestInput`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum RequestKind {
    /// `Drive::enable`.
    #[default]
    Enable,
    /// `Drive::disable`.
    Disable,
    /// `Drive::reset_fault`.
    Reset,
}

/// A drive request and its outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RequestInput {
    /// The request.
    pub kind: RequestKind,
    /// 0 when it went through, else [`DriveError::code`].
    pub outcome: u32,
}

/// What one cycle consumed.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopInput {
    /// The cycle (the sequence number of its sample).
    pub cycle: u64,
    /// The cycle's clock values.
    pub time: CycleTime,
    /// What the scheduler measured.
    pub timing: CycleTiming,
    /// The newest stop ticket the loop read.
    pub stop_ticket: u64,
    /// The newest e-stop ticket the loop read.
    pub estop_ticket: u64,
    /// Commands taken from the queue, in order (the first [`command_count`](Self::command_count)).
    pub commands: [CommandInput; MAX_COMMANDS_PER_CYCLE],
    /// How many of `commands` are used.
    pub command_count: u8,
    /// The read's outcome: 0, or [`DriveError::code`].
    pub read: u32,
    /// The drive's reading (left as it was when the read failed).
    pub feedback: DriveFeedback,
    /// Drive requests in the order made (the first [`request_count`](Self::request_count)).
    pub requests: [RequestInput; MAX_DRIVE_REQUESTS],
    /// How many of `requests` are used.
    pub request_count: u8,
    /// Requests beyond [`MAX_DRIVE_REQUESTS`] (not recorded).
    pub requests_dropped: u8,
    /// The write's outcome: 0, or [`DriveError::code`].
    pub write: u32,
    /// Each axis's CiA 402 statusword as the drive's monitor had it after the read (the raw
    /// words behind [`DriveFeedback::state`]; for the post-mortem, not read by the loop).
    pub statuswords: [u16; 3],
}

/// A drive call's outcome as recorded.
pub fn outcome(result: Result<(), DriveError>) -> u32 {
    result.err().map_or(0, DriveError::code)
}

/// A recorded outcome as the call's result.
pub fn result_of(outcome: u32) -> Result<(), DriveError> {
    match outcome {
        0 => Ok(()),
        code => Err(DriveError::from_code(code).unwrap_or(DriveError::Communication)),
    }
}

impl LoopInput {
    /// The commands taken.
    pub fn commands(&self) -> &[CommandInput] {
        &self.commands[..usize::from(self.command_count).min(MAX_COMMANDS_PER_CYCLE)]
    }

    /// The drive requests made.
    pub fn requests(&self) -> &[RequestInput] {
        &self.requests[..usize::from(self.request_count).min(MAX_DRIVE_REQUESTS)]
    }

    /// Note a command taken.
    pub(crate) fn take_command(&mut self, command: CommandInput) {
        if let Some(slot) = self.commands.get_mut(usize::from(self.command_count)) {
            *slot = command;
            self.command_count += 1;
        }
    }

    /// Note a drive request and its result (passed through).
    pub(crate) fn request(
        &mut self,
        kind: RequestKind,
        result: Result<(), DriveError>,
    ) -> Result<(), DriveError> {
        match self.requests.get_mut(usize::from(self.request_count)) {
            Some(slot) => {
                *slot = RequestInput {
                    kind,
                    outcome: outcome(result),
                };
                self.request_count += 1;
            }
            None => self.requests_dropped = self.requests_dropped.saturating_add(1),
        }
        result
    }
}

/// Words a [`LoopInput`] takes at most (feedback with rates).
pub const LOOP_INPUT_WORDS: usize = 72;

impl Record for LoopInput {
    const WORDS: usize = LOOP_INPUT_WORDS;

    fn encode(&self, out: &mut [u64]) {
        // The layout fits by construction (a test checks the largest case); on the loop thread
        // a failure must not panic, so the slot would then read back as an empty record.
        let used = words::to_words(self, out).unwrap_or(0);
        out[used..].fill(0);
    }

    fn decode(from: &[u64]) -> Self {
        words::from_words(from).map(|(v, _)| v).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveState;
    use nalgebra::Vector3;

    fn full() -> LoopInput {
        let mut input = LoopInput {
            cycle: 12,
            time: CycleTime {
                now_ns: 5,
                deadline_ns: 4,
                dt_s: 0.002,
            },
            timing: CycleTiming {
                period_error_s: 1e-6,
                previous_compute_s: 2e-5,
                consecutive_overruns: 1,
            },
            stop_ticket: 3,
            estop_ticket: 9,
            read: 1,
            feedback: DriveFeedback {
                timestamp_ns: 5,
                angles_rad: Vector3::new(0.1, 0.2, f64::NAN),
                rates_rad_s: Some(Vector3::new(1.0, 2.0, 3.0)),
                torque_actual_nm: Vector3::new(-1.0, 0.5, 0.0),
                state: DriveState::Fault,
                fault_code: 0x8130,
            },
            write: DriveError::Fault { code: 0xFF01 }.code(),
            statuswords: [0x0237, 0x0208, 0xFFFF],
            ..LoopInput::default()
        };
        for k in 0..MAX_COMMANDS_PER_CYCLE + 1 {
            input.take_command(CommandInput {
                ticket: k as u64,
                kind: CommandKind::Jog,
                velocity_m_s: Vector2::new(0.01, -0.02),
            });
        }
        for _ in 0..MAX_DRIVE_REQUESTS + 2 {
            let _ = input.request(RequestKind::Reset, Err(DriveError::Refused { code: 7 }));
        }
        input
    }

    #[test]
    fn the_largest_record_fits_its_slot_and_reads_back_bit_for_bit() {
        let input = full();
        assert_eq!(input.commands().len(), MAX_COMMANDS_PER_CYCLE);
        assert_eq!(input.requests_dropped, 2);
        assert!(words::word_count(&input).unwrap() <= LOOP_INPUT_WORDS);
        let mut slot = [0u64; LOOP_INPUT_WORDS];
        input.encode(&mut slot);
        let back = LoopInput::decode(&slot);
        assert_eq!(
            words::to_vec(&back).unwrap(),
            words::to_vec(&input).unwrap()
        );
        assert_eq!(
            result_of(back.write),
            Err(DriveError::Fault { code: 0xFF01 })
        );
    }

    #[test]
    fn every_drive_error_code_maps_back() {
        for e in [
            DriveError::Communication,
            DriveError::Refused { code: 0 },
            DriveError::Refused { code: 0xFFFF },
            DriveError::Fault { code: 0x2310 },
            DriveError::Timeout,
            DriveError::NotStarted,
        ] {
            assert_eq!(result_of(outcome(Err(e))), Err(e));
        }
        assert_eq!(result_of(0), Ok(()));
    }
}
