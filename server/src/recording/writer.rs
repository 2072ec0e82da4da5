//! The recorder thread: [`Recorder::spawn`] starts it on the loop's sample (and event) rings,
//! [`Recorder::finish`] closes the open run and stops it.

use std::sync::Arc;

use trident_runtime::{Event, ReadOutcome, RingReader, Sample};

use super::health::RecorderHealth;
use super::registry::Registry;
use super::run_index::RunIndex;
use super::run_writer::{POLL, RecorderSettings, RunWriter};
use crate::worker::StoppableThread;

/// The recorder thread.
pub struct Recorder {
    thread: StoppableThread,
    health: Arc<RecorderHealth>,
}

impl Recorder {
    /// Start recording from `reader` (and the loop's events from `events`, for the MCAP
    /// files) into `index`'s directory, keeping `index` up to date.
    pub fn spawn(
        mut reader: RingReader<Sample>,
        mut events: Option<RingReader<Event>>,
        settings: RecorderSettings,
        registry: Arc<Registry>,
        index: Arc<RunIndex>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(index.dir())?;
        let health = Arc::new(RecorderHealth::default());
        let mut writer = RunWriter::new(settings, registry, index, health.clone());
        let thread = StoppableThread::spawn("trident-recorder", move |stop| {
            let mut s = Sample::default();
            let mut e = Event::default();
            loop {
                // Read the stop flag before draining: everything published before it was
                // set is written. Events first: an event comes before its cycle's sample.
                let last_round = stop.is_set();
                if let Some(events) = &mut events {
                    while events.next(&mut e) == ReadOutcome::Record {
                        writer.queue_event(&e);
                    }
                }
                while reader.next(&mut s) == ReadOutcome::Record {
                    writer.write(&s, reader.lost());
                    writer.forget_events_up_to(s.seq);
                }
                writer.sync_if_due(last_round);
                if last_round {
                    writer.close(super::run_writer::Ending::shutdown());
                    writer.retry_pending();
                    return;
                }
                std::thread::sleep(POLL);
            }
        })?;
        Ok(Self { thread, health })
    }

    /// The recorder's counters and alarm.
    pub fn health(&self) -> Arc<RecorderHealth> {
        self.health.clone()
    }

    /// Write what is left, close an open run, stop (dropping it does the same).
    pub fn finish(self) {
        self.thread.finish();
    }
}
