//! Every run recorded every cycle, crash-tolerant: one folder per run under the runs directory
//! with `samples.csv` (appended, flushed and fsynced at least every flush interval, so a crash
//! loses at most that much) and `manifest.json` (written when the run starts with status
//! `recording`, rewritten when it ends with the counts, the summary and a checksum).
//!
//! A run starts when the loop enters `running` and ends when it leaves running and stopping
//! (completion, stop, fault, e-stop, disable); the sample that ends it is the run's last row.
//! How it ended is the manifest's `end_kind` (`completed`, `stopped`, `disabled`, `estop`,
//! `fault`, …), with `end_reason` in words, `end_by` (who stopped, disabled or e-stopped it,
//! from the event log) and `end_fault` (the fault's kind).
//! The recorder is a thread of its own reading the sample ring; if it falls behind, the ring
//! overwrites and the manifest counts the dropped samples.
//!
//! A run that cannot be written (a full disk, any I/O error) is never lost silently: the
//! recorder stops writing it, counts every later sample as dropped, raises an alarm, sends a
//! `run-failed` event and logs once; when the run ends its CSV is cut to its last whole row and
//! the manifest says `failed` with the reason, the rows that survived and their checksum (room
//! for that manifest is reserved when the run starts). A run cut by a crash is closed as
//! `interrupted` the same way at the next start-up. [`RecorderHealth`] holds the counters and
//! the alarm.
//!
//! Each run is also written as `run.mcap` (when [`RecorderSettings::mcap`] says what to put in
//! it): the live Foxglove view's channels and schemas ([`crate::telemetry`]) with the run's
//! events, the manifest as metadata, the robot description and the configuration as
//! attachments. Its chunks are closed and fsynced with the CSV, so a crash loses the same few
//! cycles from both; each chunk reaches the file whole, length first, in one write, so a file
//! cut by a crash ends at a record boundary and lacks only its summary. At the next start-up
//! such a file is rewritten complete (its whole records, the closing manifest, a summary: what
//! `mcap recover` does), and the manifest's `mcap_recovered` says so.
//! An MCAP file that cannot be written is given up on its own (the manifest's `mcap_failure`
//! says why, an alarm is raised): the CSV, the run's record of truth, goes on.
//!
//! # Layout
//! - `registry`: the [`Registry`] of gains and planned trajectories by version, and points
//!   along a motion or a recorded request.
//! - `manifest`: [`Manifest`] (`manifest.json`), its [`RunHeader`] (shared with the run
//!   index and the API's run list), [`RunSummary`], the [`Fnv1a`] checksum.
//! - `accumulator`: [`Accumulator`], a run's metrics as its cycles come.
//! - `mcap_writer`: a run's `run.mcap` being written, and the [`McapContext`] it carries.
//! - `loop_track`: the replica of the loop the recorder keeps one cycle behind it: each run's
//!   snapshot and replay record ([`ReplaySource`]; see [`crate::telemetry::loop_record`]).
//! - `whole_records`: the file under it, written at record boundaries only, one write each.
//! - `mcap_recover`: a torn `run.mcap` rewritten complete at start-up (as `mcap recover`).
//! - `health`: [`RecorderHealth`], the counters and the alarm.
//! - `disk`: free space ([`free_bytes`]), the room reserved for a closing manifest, closing
//!   a run from what its folder holds.
//! - `hashing_file`: the file under the CSV writer (hashed, abandoned on failure).
//! - `run_writer`: the run under way: opened, written, synced, failed, closed; pruning.
//! - `writer`: the recorder thread ([`Recorder`]) and its [`RecorderSettings`].
//! - `run_index`: [`RunIndex`] and its [`RunEntry`] per run.
//! - `event_log`: [`EventLog`], what happened and who did it, as JSON lines beside the runs
//!   (`events.jsonl`), kept across restarts and bounded.
//! - `retention`: [`Retention`], the runs and bytes the directory keeps (oldest deleted first).

mod accumulator;
mod disk;
mod event_log;
mod hashing_file;
mod health;
mod loop_track;
mod manifest;
mod mcap_recover;
mod mcap_writer;
mod registry;
mod retention;
mod run_index;
mod run_writer;
mod whole_records;
mod writer;

pub use accumulator::Accumulator;
pub use disk::free_bytes;
pub use event_log::{EVENTS_FILE, EventFilter, EventLog, EventPage, LoggedEvent};
pub use health::RecorderHealth;
pub use loop_track::ReplaySource;
pub use manifest::{EndKind, Fnv1a, Manifest, RunHeader, RunSummary};
pub use mcap_writer::McapContext;
pub use registry::{
    REMEMBERED_VERSIONS, RegisteredTrajectory, Registry, motion_points, request_points,
};
pub use retention::Retention;
pub use run_index::{RunEntry, RunIndex, valid_run_id};
pub use run_writer::RecorderSettings;
pub use writer::Recorder;
