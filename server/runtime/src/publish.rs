//! Where each cycle's [`Sample`] and the loop's [`Event`]s go: the two broadcast rings, with the
//! cycle counter that numbers both.

use super::ring::RingWriter;
use super::sample::{Event, EventKind, Sample};

/// The loop's outputs to every reader.
pub(crate) struct Publisher {
    seq: u64,
    samples: RingWriter<Sample>,
    events: RingWriter<Event>,
}

impl Publisher {
    /// Numbering from cycle `seq`.
    pub fn new(samples: RingWriter<Sample>, events: RingWriter<Event>, seq: u64) -> Self {
        Self {
            seq,
            samples,
            events,
        }
    }

    /// An event of this cycle, at control time `time_s`.
    pub fn event(&mut self, time_s: f64, kind: EventKind) {
        self.events.push(&Event {
            seq: self.seq,
            time_s,
            kind,
        });
    }

    /// The next sample's sequence number.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// This cycle's sample (its `seq` is set here); the next cycle begins.
    pub fn publish(&mut self, mut sample: Sample) {
        sample.seq = self.seq;
        self.samples.push(&sample);
        self.seq += 1;
    }
}
