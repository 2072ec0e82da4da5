//! The recorder thread: [`Recorder::spawn`] starts it on the loop's sample (and event) rings,
//! [`Recorder::finish`] closes the open run and stops it.

use std::sync::Arc;

use trident_runtime::{Event, ReadOutcome, RingReader, Sample};

use super::health::RecorderHealth;
use super::loop_track::ReplaySource;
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
    /// With `replay`, each run also carries its replay record (the recorder follows the loop
    /// with a replica of it).
    pub fn spawn(
        mut reader: RingReader<Sample>,
        mut events: Option<RingReader<Event>>,
        settings: RecorderSettings,
        registry: Arc<Registry>,
        index: Arc<RunIndex>,
        replay: Option<ReplaySource>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(index.dir())?;
        let health = Arc::new(RecorderHealth::default());
        let mut writer = RunWriter::new(settings, registry, index, health.clone());
        if let Some(source) = replay {
            writer.follow(source);
        }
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

    /// Record `samples` and `events` (a what-if's, computed off line) as the recorder thread
    /// would, into `index`'s directory; the id of the first run they opened.
    pub fn record_samples(
        samples: &[Sample],
        events: &[Event],
        settings: RecorderSettings,
        registry: Arc<Registry>,
        index: Arc<RunIndex>,
    ) -> std::io::Result<Option<String>> {
        std::fs::create_dir_all(index.dir())?;
        let before: std::collections::HashSet<String> =
            index.list().into_iter().map(|e| e.header.id).collect();
        let health = Arc::new(RecorderHealth::default());
        let mut writer = RunWriter::new(settings, registry, index.clone(), health);
        let mut next_event = 0;
        for s in samples {
            while let Some(e) = events.get(next_event).filter(|e| e.seq <= s.seq) {
                writer.queue_event(e);
                next_event += 1;
            }
            writer.write(s, 0);
            writer.forget_events_up_to(s.seq);
        }
        writer.close(super::run_writer::Ending::what_if_end());
        writer.retry_pending();
        Ok(index
            .list()
            .into_iter()
            .map(|e| e.header.id)
            .find(|id| !before.contains(id)))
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
