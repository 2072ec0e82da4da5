//! The recorder's replica of the loop: a [`Replica`] fed every cycle's recorded inputs one
//! cycle behind the live loop, on the recorder's thread. Its state when a run begins is the
//! run's snapshot (the live loop never copies itself: that would allocate on its thread); its
//! sample, compared with the live one, proves every cycle replays (a mismatch is counted and
//! said once: something escaped the record). Each cycle's inputs and payloads go into the run's
//! MCAP file ([`crate::telemetry::loop_record`]).
//!
//! A replica that cannot follow (the recorder fell so far behind that the inputs' ring
//! overwrote some, or a payload is missing from the journal) stops: the runs after that carry
//! no snapshot and say why.

use std::collections::VecDeque;
use std::sync::Arc;

use trident_runtime::{
    Journal, LoopInput, ReadOutcome, ReplayFeed, Replica, RingReader, Sample, SimStateRecord,
};

use crate::telemetry::loop_record::{PayloadRecord, cbor};

/// What the recorder follows the loop with: the feed and, for a simulated drive, its states.
pub struct ReplaySource {
    /// The loop's first state, inputs and journal.
    pub feed: ReplayFeed,
    /// The simulated drive's state before every cycle.
    pub sim_states: Option<RingReader<SimStateRecord>>,
    /// The drive's kind (`sim`, `ethercat`), for the header.
    pub drive: String,
}

/// A run's snapshot: the loop's state before its first cycle and the simulated drive's, CBOR.
pub(super) struct Snapshot {
    pub loop_state: Vec<u8>,
    pub sim_state: Option<Vec<u8>>,
}

/// One cycle for the run's file: its inputs and the payloads its commands carried.
pub(super) struct TrackedCycle {
    pub input: LoopInput,
    pub payloads: Vec<PayloadRecord>,
}

/// Simulated-drive states kept while waiting for the cycle they precede.
const SIM_STATES_KEPT: usize = 4096;

pub(super) struct LoopTrack {
    replica: Option<Replica>,
    inputs: RingReader<LoopInput>,
    pending: VecDeque<LoopInput>,
    journal: Arc<Journal>,
    sim_states: Option<RingReader<SimStateRecord>>,
    sim_pending: VecDeque<SimStateRecord>,
    /// Why the replica stopped following, once it has.
    lost: Option<String>,
    /// Cycles whose replayed sample differed from the live one.
    pub mismatches: u64,
    pub drive: String,
}

impl LoopTrack {
    pub(super) fn new(source: ReplaySource) -> Self {
        Self {
            replica: Some(Replica::new(source.feed.initial)),
            inputs: source.feed.inputs,
            pending: VecDeque::new(),
            journal: source.feed.journal,
            sim_states: source.sim_states,
            sim_pending: VecDeque::new(),
            lost: None,
            mismatches: 0,
            drive: source.drive,
        }
    }

    fn lose(&mut self, why: String) {
        if self.lost.is_none() {
            tracing::error!(target: "trident::recorder", %why, "the recorder's replica of the loop stopped: later runs cannot be replayed");
            self.lost = Some(why);
        }
        self.replica = None;
        self.pending.clear();
    }

    /// Everything published so far, into the queues.
    fn fill(&mut self) {
        let mut input = LoopInput::default();
        while self.inputs.next(&mut input) == ReadOutcome::Record {
            self.pending.push_back(input);
        }
        if self.inputs.lost() > 0 && self.replica.is_some() {
            let lost = self.inputs.lost();
            self.lose(format!(
                "the recorder fell behind: the inputs of {lost} cycles were overwritten before it read them"
            ));
        }
        if let Some(states) = &mut self.sim_states {
            let mut record = SimStateRecord::default();
            while states.next(&mut record) == ReadOutcome::Record {
                if self.sim_pending.len() == SIM_STATES_KEPT {
                    self.sim_pending.pop_front();
                }
                self.sim_pending.push_back(record);
            }
        }
    }

    /// The snapshot before `cycle` (the first of a run), or why there is none.
    pub(super) fn snapshot(&mut self, cycle: u64) -> Result<Snapshot, String> {
        self.fill();
        // Catch up to just before `cycle` (samples the recorder lost still replay).
        self.advance_to(cycle)?;
        let replica = self
            .replica
            .as_ref()
            .ok_or_else(|| self.lost.clone().unwrap_or_default())?;
        let state = replica.state();
        if state.next_cycle() != cycle {
            return Err(format!(
                "the replica is at cycle {} and the run starts at cycle {cycle}",
                state.next_cycle()
            ));
        }
        let loop_state = cbor(&state)?;
        let sim_state = match &self.sim_states {
            None => None,
            Some(_) => {
                while self
                    .sim_pending
                    .front()
                    .is_some_and(|r| r.before_cycle() < cycle)
                {
                    self.sim_pending.pop_front();
                }
                let state = self
                    .sim_pending
                    .front()
                    .filter(|r| r.before_cycle() == cycle)
                    .and_then(|r| r.state());
                state.map(|s| cbor(&s)).transpose()?
            }
        };
        Ok(Snapshot {
            loop_state,
            sim_state,
        })
    }

    /// Step the replica through every pending cycle before `cycle`.
    fn advance_to(&mut self, cycle: u64) -> Result<(), String> {
        while self.pending.front().is_some_and(|i| i.cycle < cycle) {
            let Some(input) = self.pending.pop_front() else {
                break;
            };
            self.step(&input, None);
        }
        match &self.lost {
            Some(why) => Err(why.clone()),
            None => Ok(()),
        }
    }

    /// Step the replica with `input`, comparing with `live` when given; the payloads.
    fn step(&mut self, input: &LoopInput, live: Option<&Sample>) -> Vec<PayloadRecord> {
        let mut payloads = Vec::new();
        let Some(replica) = &mut self.replica else {
            return payloads;
        };
        let journal = &self.journal;
        let stepped = replica.step(
            input,
            &mut |c| {
                let p = journal.take(c.ticket)?;
                payloads.push(PayloadRecord {
                    ticket: c.ticket,
                    payload: p.clone(),
                });
                Some(p)
            },
            None,
        );
        match stepped {
            Err(e) => self.lose(e.to_string()),
            Ok(stepped) => {
                if let Some(live) = live
                    && (stepped.sample.to_words() != live.to_words()
                        || stepped.calls_differ(input).is_some())
                {
                    self.mismatches += 1;
                    if self.mismatches == 1 {
                        tracing::error!(target: "trident::recorder", cycle = input.cycle, "the replica of the loop gave another sample than the loop: a cycle did not replay (something escaped the record)");
                    }
                }
            }
        }
        payloads
    }

    /// The cycle of live sample `s`: the replica steps to it and through it; its inputs and
    /// payloads for the run's file (`None` when not followed).
    pub(super) fn cycle(&mut self, s: &Sample) -> Option<TrackedCycle> {
        self.fill();
        self.advance_to(s.seq).ok()?;
        let input = match self.pending.front() {
            Some(i) if i.cycle == s.seq => self.pending.pop_front()?,
            _ => return None,
        };
        let payloads = self.step(&input, Some(s));
        self.replica.as_ref()?;
        Some(TrackedCycle { input, payloads })
    }
}
