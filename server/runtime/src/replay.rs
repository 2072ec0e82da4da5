//! Replay: the same [`ControlLoop`] code fed a recorded stretch of its life, cycle by cycle.
//!
//! The live loop publishes what each cycle consumed ([`LoopInput`]); the caller's side
//! journals every command payload as it sends it ([`Journal`], [`Payload`]). A [`Replica`] is a
//! `ControlLoop` built from a [`LoopState`] and connected to a [`ReplayDrive`] instead of a
//! drive: each [`Replica::step`] queues the cycle's recorded commands, sets the recorded stop
//! and e-stop tickets, hands the drive's recorded reading and call outcomes to the loop and
//! runs one `ControlLoop::cycle`; the sample it publishes is what the live loop published, bit
//! for bit, when nothing non-deterministic escaped the record. The server's recorder keeps a
//! replica one cycle behind the live loop (whose state at a run's first cycle is that run's
//! snapshot), and `trident replay` steps one through a recorded run. A replica can also run
//! on a real drive (a [`SimDrive`](crate::SimDrive) for a what-if): then only the commands and
//! the clock come from the record.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use crossbeam_queue::ArrayQueue;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use trident_control::Controller;

use super::cadence::Beat;
use super::command::{AnswerSlot, Command, Envelope, Garbage, LoadedTrajectory, StopRequests};
use super::control_loop::{ControlLoop, LoopState, LoopWiring, MAX_COMMANDS_PER_CYCLE};
use super::drive::{CycleTime, Drive, DriveError, DriveFeedback, DriveInfo, DriveStartError};
use super::drive_monitor::DriveMonitor;
use super::loop_input::{CommandInput, CommandKind, LoopInput, RequestKind, result_of};
use super::ring::{self, ReadOutcome, RingReader};
use super::sample::{Event, Sample};

/// A command's payload, as the loop received it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Payload {
    /// [`Command::Load`]'s trajectory and approach.
    Trajectory(Box<LoadedTrajectory>),
    /// [`Command::SetController`]'s controller.
    Controller(Box<Controller>),
}

impl Payload {
    /// The payload of `command`, if it carries one (a copy).
    pub fn of(command: &Command) -> Option<Self> {
        match command {
            Command::Load(t) => Some(Self::Trajectory(t.clone())),
            Command::SetController(c) => Some(Self::Controller(c.clone())),
            _ => None,
        }
    }

    /// The command that carries this payload.
    pub fn into_command(self) -> Command {
        match self {
            Self::Trajectory(t) => Command::Load(t),
            Self::Controller(c) => Command::SetController(c),
        }
    }

    /// The kind of command that carries it.
    pub fn kind(&self) -> CommandKind {
        match self {
            Self::Trajectory(_) => CommandKind::Load,
            Self::Controller(_) => CommandKind::SetController,
        }
    }
}

/// Payloads kept in the journal at most (a reader that fell this far behind lost some).
pub const JOURNAL_CAPACITY: usize = 256;

/// The payloads of the commands sent, by ticket, written on the caller's side as each command
/// is queued (before the loop can take it) and taken by the recorder. Bounded: the oldest go
/// when nobody takes them. Never touched by the loop thread.
#[derive(Debug, Default)]
pub struct Journal {
    entries: Mutex<VecDeque<(u64, Payload)>>,
}

impl Journal {
    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<(u64, Payload)>> {
        self.entries.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Note `command`'s payload under `ticket`.
    pub fn note(&self, ticket: u64, command: &Command) {
        if let Some(payload) = Payload::of(command) {
            let mut entries = self.lock();
            if entries.len() == JOURNAL_CAPACITY {
                entries.pop_front();
            }
            entries.push_back((ticket, payload));
        }
    }

    /// Take the payload of `ticket`. Searched, not popped from the front: two callers may
    /// note their tickets in the other order than they drew them, and a command refused
    /// before it was queued leaves an entry nobody takes (the capacity bounds those).
    pub fn take(&self, ticket: u64) -> Option<Payload> {
        let mut entries = self.lock();
        let at = entries.iter().position(|(t, _)| *t == ticket)?;
        entries.remove(at).map(|(_, p)| p)
    }
}

/// What the recorder needs to follow the loop with a replica: the loop's state before its
/// first cycle, a reader of the inputs from that cycle on, and the payload journal. Made by
/// [`crate::build`] before the loop runs ([`RuntimeHandle::replay_feed`](crate::RuntimeHandle::replay_feed)).
pub struct ReplayFeed {
    /// The loop's state before cycle 0.
    pub initial: LoopState,
    /// Every cycle's inputs from cycle 0.
    pub inputs: RingReader<LoopInput>,
    /// The payloads of the commands sent.
    pub journal: Arc<Journal>,
}

/// The recorded side of a [`ReplayDrive`]: the cycle's record, and what the loop did with it.
#[derive(Debug, Default)]
struct Feed {
    input: LoopInput,
    next_request: usize,
    /// A drive call the record does not have (a request of another kind, or one more).
    unrecorded_request: Option<RequestKind>,
    written_nm: Option<Vector3<f64>>,
}

/// A drive that answers from the record: the cycle's reading and the outcome of each call.
pub struct ReplayDrive {
    feed: Arc<Mutex<Feed>>,
    monitor: Arc<DriveMonitor>,
}

impl ReplayDrive {
    fn feed(&self) -> std::sync::MutexGuard<'_, Feed> {
        self.feed.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn request(&mut self, kind: RequestKind) -> Result<(), DriveError> {
        let mut feed = self.feed();
        let at = feed.next_request;
        feed.next_request += 1;
        match feed.input.requests().get(at) {
            Some(r) if r.kind == kind => result_of(r.outcome),
            _ => {
                feed.unrecorded_request.get_or_insert(kind);
                Ok(())
            }
        }
    }
}

impl Drive for ReplayDrive {
    fn start(&mut self) -> Result<DriveInfo, DriveStartError> {
        Ok(DriveInfo {
            reset_settle_s: 0.0,
            joint_rad_per_count: None,
            name: "replay".into(),
            torque_limit_nm: f64::INFINITY,
            rate_feedback: false,
            kind: "replay",
            details: Vec::new(),
        })
    }

    fn read(&mut self, _time: &CycleTime, feedback: &mut DriveFeedback) -> Result<(), DriveError> {
        let feed = self.feed();
        *feedback = feed.input.feedback;
        result_of(feed.input.read)
    }

    fn write(&mut self, torque_nm: &Vector3<f64>) -> Result<(), DriveError> {
        let mut feed = self.feed();
        feed.written_nm = Some(*torque_nm);
        result_of(feed.input.write)
    }

    fn enable(&mut self) -> Result<(), DriveError> {
        self.request(RequestKind::Enable)
    }

    fn disable(&mut self) -> Result<(), DriveError> {
        self.request(RequestKind::Disable)
    }

    fn reset_fault(&mut self) -> Result<(), DriveError> {
        self.request(RequestKind::Reset)
    }

    fn monitor(&self) -> Arc<DriveMonitor> {
        self.monitor.clone()
    }

    fn stop(&mut self) {}
}

/// Why a cycle could not be replayed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    /// A command's payload is missing from the record.
    #[error("cycle {cycle}: the payload of {kind} (ticket {ticket}) is not in the record")]
    MissingPayload {
        /// The cycle.
        cycle: u64,
        /// The command.
        kind: &'static str,
        /// Its ticket.
        ticket: u64,
    },
    /// The loop published no sample (it cannot happen: a cycle always publishes one).
    #[error("cycle {0}: the loop published no sample")]
    NoSample(u64),
}

/// One replayed cycle: the sample the loop published, and what it consumed doing so.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stepped {
    /// The sample.
    pub sample: Sample,
    /// The inputs as the replica's loop recorded them (its drive calls against the record's).
    pub input: LoopInput,
    /// A drive request the loop made that the record does not have.
    pub unrecorded_request: Option<RequestKind>,
}

/// What a what-if does with a recorded command: the command to send in its place, or `None`
/// to drop it.
pub type CommandHook<'a> = &'a mut dyn FnMut(&CommandInput, Command) -> Option<Command>;

impl Stepped {
    /// Where the loop's calls differed from the record's, though its sample may not show it
    /// yet: a drive request the record lacks, the requests made (kind and outcome, in order),
    /// the commands taken. The field and both sides in words; `None` when they agree.
    pub fn calls_differ(&self, recorded: &LoopInput) -> Option<(&'static str, String, String)> {
        if let Some(kind) = self.unrecorded_request {
            return Some((
                "drive_requests",
                format!("{:?}", recorded.requests()),
                format!("one more: {kind:?}"),
            ));
        }
        if self.input.requests() != recorded.requests() {
            return Some((
                "drive_requests",
                format!("{:?}", recorded.requests()),
                format!("{:?}", self.input.requests()),
            ));
        }
        if self.input.command_count != recorded.command_count {
            return Some((
                "commands",
                recorded.command_count.to_string(),
                self.input.command_count.to_string(),
            ));
        }
        None
    }
}

/// A [`ControlLoop`] fed from a record.
pub struct Replica {
    control: ControlLoop,
    feed: Option<Arc<Mutex<Feed>>>,
    queue: Arc<ArrayQueue<Envelope>>,
    garbage: Arc<ArrayQueue<Garbage>>,
    stops: Arc<StopRequests>,
    samples: RingReader<Sample>,
    events: RingReader<Event>,
    inputs: RingReader<LoopInput>,
    between_cycles: bool,
}

/// Commands a replica's queue holds (one cycle's at most are queued at once).
const QUEUE: usize = MAX_COMMANDS_PER_CYCLE;

impl Replica {
    /// A replica in `state` answered by the record ([`ReplayDrive`]).
    pub fn new(state: LoopState) -> Self {
        let feed = Arc::new(Mutex::new(Feed::default()));
        let drive = ReplayDrive {
            feed: feed.clone(),
            monitor: Arc::new(DriveMonitor::new(false)),
        };
        let mut replica = Self::with_drive(state, Box::new(drive));
        replica.feed = Some(feed);
        replica.between_cycles = false;
        replica
    }

    /// A replica in `state` on a real `drive` (started already): the record gives only the
    /// commands and the clock; the drive's work between cycles runs after each (a what-if).
    pub fn with_drive(state: LoopState, drive: Box<dyn Drive>) -> Self {
        // One cycle's worth of each: the replica is read after every cycle.
        let (wiring, ends) = LoopWiring::new(drive, QUEUE, 4, 64);
        Self {
            control: ControlLoop::from_state(state, wiring),
            feed: None,
            queue: ends.queue,
            garbage: ends.garbage,
            stops: ends.stops,
            samples: ends.samples,
            events: ends.events,
            inputs: ends.inputs,
            between_cycles: true,
        }
    }

    /// The loop's state now (between cycles).
    pub fn state(&self) -> LoopState {
        self.control.state()
    }

    /// Replay one cycle: `input`'s commands (their payloads from `payload`), tickets, clock,
    /// and — on the record's drive — its reading and call outcomes. `command` may replace a
    /// recorded command (a what-if's gains) or drop it (`None`); without it every command is
    /// the recorded one.
    pub fn step(
        &mut self,
        input: &LoopInput,
        payload: &mut dyn FnMut(&CommandInput) -> Option<Payload>,
        command: Option<CommandHook<'_>>,
    ) -> Result<Stepped, StepError> {
        let mut command = command;
        for c in input.commands() {
            let recorded = match c.kind {
                CommandKind::None => continue,
                CommandKind::Enable => Command::Enable,
                CommandKind::Disable => Command::Disable,
                CommandKind::Start => Command::Start,
                CommandKind::Stop => Command::Stop,
                CommandKind::EStop => Command::EStop,
                CommandKind::Reset => Command::Reset,
                CommandKind::Jog => Command::Jog {
                    velocity_m_s: c.velocity_m_s,
                },
                CommandKind::Taken => Command::Taken,
                CommandKind::Resume => Command::Resume,
                CommandKind::Load | CommandKind::SetController => match payload(c) {
                    Some(p) if p.kind() == c.kind => p.into_command(),
                    _ => {
                        return Err(StepError::MissingPayload {
                            cycle: input.cycle,
                            kind: c.kind.name(),
                            ticket: c.ticket,
                        });
                    }
                },
            };
            let chosen = match command.as_mut() {
                Some(f) => f(c, recorded),
                None => Some(recorded),
            };
            if let Some(cmd) = chosen {
                let envelope = Envelope {
                    command: cmd,
                    ticket: c.ticket,
                    answer: Arc::new(AnswerSlot::default()),
                };
                // The queue holds a cycle's commands; it is empty before each cycle.
                let _ = self.queue.push(envelope);
            }
        }
        self.stops.raise_to(input.stop_ticket, input.estop_ticket);
        if let Some(feed) = &self.feed {
            let mut f = feed.lock().unwrap_or_else(|e| e.into_inner());
            *f = Feed {
                input: *input,
                ..Feed::default()
            };
        }
        self.control.cycle(&input.time, &input.timing);
        if self.between_cycles {
            Beat::between_cycles(&mut self.control);
        }
        while self.garbage.pop().is_some() {}
        // Commands the loop left in the queue (more than a cycle takes) are the record's too.
        while self.queue.pop().is_some() {}
        let unrecorded_request = self.feed.as_ref().and_then(|feed| {
            feed.lock()
                .unwrap_or_else(|e| e.into_inner())
                .unrecorded_request
        });
        let sample = newest(&mut self.samples).ok_or(StepError::NoSample(input.cycle))?;
        let replayed = newest(&mut self.inputs).unwrap_or_default();
        Ok(Stepped {
            sample,
            input: replayed,
            unrecorded_request,
        })
    }

    /// The events the loop published since the last call, into `out`.
    pub fn drain_events(&mut self, out: &mut Vec<Event>) {
        self.events.drain_into(out, usize::MAX);
    }
}

fn newest<T: ring::Record>(reader: &mut RingReader<T>) -> Option<T> {
    let mut last = None;
    let mut record = T::default();
    while let ReadOutcome::Record = reader.next(&mut record) {
        last = Some(record);
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two callers drew tickets 5 and 6 and noted them the other way round: both found.
    #[test]
    fn regression_payloads_noted_out_of_ticket_order_are_all_found() {
        let journal = Journal::default();
        let controller = || {
            let robot = trident_control::RobotDescription::default_robot();
            let model = trident_control::RobotModel::new(&robot);
            Command::SetController(Box::new(
                Controller::new(
                    &model,
                    trident_control::ControllerConfig::new(
                        trident_control::ControllerGains::CT_PAPER,
                    ),
                )
                .unwrap(),
            ))
        };
        journal.note(6, &controller());
        journal.note(5, &controller());
        journal.note(7, &Command::Start);
        assert!(journal.take(5).is_some());
        assert!(journal.take(6).is_some());
        assert!(journal.take(6).is_none(), "taken once");
        assert!(journal.take(7).is_none(), "no payload for a start");
    }
}
