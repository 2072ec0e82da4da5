//! The event log: what happened to the robot and who did it — mode changes, gain changes with
//! their values before and after, trajectories loaded, faults, stops and e-stops, resets, the
//! lease, jobs, runs — kept with the runs, across restarts, as JSON lines in
//! `<runs dir>/events.jsonl` ([`EVENTS_FILE`]).
//!
//! Each event is one line, appended with one write (a crash tears at most the last line, which
//! the next start-up drops). The log keeps the newest [`EventLog::CAPACITY`] events: at
//! start-up a longer file is cut to them (rewritten aside, then renamed over), and while the
//! server runs the file is rewritten the same way whenever it has grown a quarter beyond them.
//! The events are also kept in memory, so a query reads no file.
//!
//! Nobody on the loop's thread writes here: the station's event follower writes what the loop
//! did, the HTTP handlers what a caller did, the recorder the runs, the job threads the jobs.
//!
//! # Example
//! ```
//! use trident::recording::{EventFilter, EventLog};
//!
//! let dir = tempfile::tempdir().unwrap();
//! let log = EventLog::open(dir.path(), 100);
//! log.record("reset", Some("Ada"), "Ada reset the fault".into(), serde_json::json!({}));
//! drop(log);
//! // A second log on the same directory (a restart) has it.
//! let log = EventLog::open(dir.path(), 100);
//! let page = log.query(&EventFilter::default());
//! assert_eq!(page.events[0].who.as_deref(), Some("Ada"));
//! assert_eq!(page.next_seq, 1);
//! ```

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::telemetry::unix_now_ms;

/// The log's file in the runs directory.
pub const EVENTS_FILE: &str = "events.jsonl";

/// One event of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LoggedEvent {
    /// Its number: from 1, in the order logged, never reused (across restarts too).
    pub seq: u64,
    /// When it was logged [ms since the Unix epoch].
    pub unix_ms: u64,
    /// What happened (`mode-changed`, `gains-changed`, `trajectory-loaded`, `fault`, `estop`,
    /// `stop`, `reset`, `lease-taken`, `job-ended`, `run-ended`, …).
    pub kind: String,
    /// Who did it: the lease holder's name, or the caller's role and address when it held no
    /// lease; null for what the robot or the server did by itself.
    pub who: Option<String>,
    /// What happened, in one line.
    pub text: String,
    /// The same as data; its fields depend on the kind (a gain change: `from` and `to` per
    /// gain, the versions and laws; a fault: the value, the limit, how long, …).
    #[schema(value_type = Object)]
    pub details: serde_json::Value,
}

/// Which events a query wants.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EventFilter {
    /// Only these kinds; a name also takes the kinds it begins (`lease` takes `lease-taken`,
    /// `lease-released`, `lease-taken-over`). Empty: every kind.
    pub kinds: Vec<String>,
    /// Only events after this one (its `seq`); then the oldest `limit` of them. Without it
    /// the newest `limit`.
    pub since_seq: Option<u64>,
    /// At most this many (0: [`EventLog::CAPACITY`]).
    pub limit: usize,
    /// Only events whose kind, who or text contains this, in any case.
    pub text: Option<String>,
}

impl EventFilter {
    fn matches(&self, e: &LoggedEvent, text: Option<&str>) -> bool {
        let kind_ok = self.kinds.is_empty()
            || self.kinds.iter().any(|k| {
                e.kind == *k
                    || e.kind
                        .strip_prefix(k.as_str())
                        .is_some_and(|rest| rest.starts_with('-'))
            });
        kind_ok
            && text.is_none_or(|t| {
                e.text.to_lowercase().contains(t)
                    || e.kind.contains(t)
                    || e.who.as_ref().is_some_and(|w| w.to_lowercase().contains(t))
            })
    }
}

/// What a query found.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct EventPage {
    /// The events, oldest first (newest last).
    pub events: Vec<LoggedEvent>,
    /// Ask with `since_seq` set to this for what comes after this answer: the last event's
    /// `seq` when `limit` cut the answer short of later events, else the newest event logged
    /// (0 for an empty log).
    pub next_seq: u64,
    /// Whether `limit` cut the answer: older matching events are left out (without
    /// `since_seq`), or later ones (with it: ask again from `next_seq`).
    pub truncated: bool,
}

struct Inner {
    events: VecDeque<LoggedEvent>,
    next_seq: u64,
    file: Option<File>,
    lines_in_file: usize,
    /// The file's length after its last whole line [bytes] (a failed write is cut back to it).
    file_len: u64,
    /// The last write failed (said once in the server's log until one succeeds again).
    failing: bool,
    /// Commands noted before they are sent (kind, who, when [ms since the Unix epoch]), the
    /// newest per kind: who e-stopped a run is known before the e-stop's event is written.
    intents: Vec<(String, Option<String>, u64)>,
}

/// The event log (see the module docs): shared by whoever writes, and the handlers that read.
pub struct EventLog {
    path: Option<PathBuf>,
    capacity: usize,
    inner: Mutex<Inner>,
}

impl std::fmt::Debug for EventLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventLog")
            .field("path", &self.path)
            .field("capacity", &self.capacity)
            .finish_non_exhaustive()
    }
}

impl EventLog {
    /// Events kept (the file and the memory).
    pub const CAPACITY: usize = 10_000;

    /// A log kept in memory only (nothing recorded: `rt-check` without `--record`).
    pub fn in_memory(capacity: usize) -> Self {
        Self {
            path: None,
            capacity: capacity.max(1),
            inner: Mutex::new(Inner {
                events: VecDeque::new(),
                next_seq: 1,
                file: None,
                lines_in_file: 0,
                file_len: 0,
                failing: false,
                intents: Vec::new(),
            }),
        }
    }

    /// The log of the runs directory `dir`, keeping the newest `capacity` events: the file read
    /// (a torn or unreadable line dropped), cut to `capacity` if longer, and opened to append.
    /// A file that cannot be read or written leaves the log in memory, said in the server's
    /// log; it is never a reason not to start.
    pub fn open(dir: &Path, capacity: usize) -> Self {
        let path = dir.join(EVENTS_FILE);
        let log = Self {
            path: Some(path.clone()),
            ..Self::in_memory(capacity)
        };
        {
            let mut inner = log.lock();
            let (events, lines) = read_events(&path, log.capacity);
            inner.next_seq = events.back().map_or(1, |e| e.seq + 1);
            inner.events = events;
            inner.lines_in_file = lines;
            if lines > inner.events.len() {
                // Longer than kept, or with lines that did not read: rewrite it.
                log.rewrite(&mut inner);
            }
            if inner.file.is_none() {
                let opened = std::fs::create_dir_all(dir).and_then(|()| append_to(&path));
                match opened {
                    Ok(f) => {
                        inner.file_len = f.metadata().map_or(0, |m| m.len());
                        inner.file = Some(f);
                    }
                    Err(e) => {
                        tracing::error!(target: "trident::events", path = %path.display(), error = %e, "the event log cannot be written; it is kept in memory only");
                        inner.failing = true;
                    }
                }
            }
        }
        log
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Log an event of `kind` by `who` (a name; `None`: the robot or the server itself) with
    /// its one-line `text` and its `details`; its `seq`.
    pub fn record(
        &self,
        kind: &str,
        who: Option<&str>,
        text: String,
        details: serde_json::Value,
    ) -> u64 {
        let mut guard = self.lock();
        let inner = &mut *guard;
        let event = LoggedEvent {
            seq: inner.next_seq,
            unix_ms: unix_now_ms(),
            kind: kind.to_string(),
            who: who.map(str::to_string),
            text,
            details,
        };
        inner.next_seq += 1;
        if let Some(file) = inner.file.as_mut() {
            let mut line = serde_json::to_vec(&event).unwrap_or_default();
            line.push(b'\n');
            // One write per line: a crash leaves whole lines and at most one torn one; a
            // failed write (a full disk) is cut back, so the next line starts clean.
            let written = file.write_all(&line);
            if written.is_err() {
                let _ = file.set_len(inner.file_len);
            }
            match written {
                Ok(()) => {
                    inner.lines_in_file += 1;
                    inner.file_len += line.len() as u64;
                    if inner.failing {
                        inner.failing = false;
                        tracing::info!(target: "trident::events", "the event log is written again");
                    }
                }
                Err(e) => {
                    if !inner.failing {
                        tracing::error!(target: "trident::events", error = %e, "an event could not be written to the event log (kept in memory)");
                    }
                    inner.failing = true;
                }
            }
        }
        let seq = event.seq;
        if inner.events.len() == self.capacity {
            inner.events.pop_front();
        }
        inner.events.push_back(event);
        if inner.lines_in_file >= self.capacity + self.capacity / 4 {
            self.rewrite(inner);
        }
        seq
    }

    /// The file rewritten with the events kept (aside, synced, then renamed over), and opened
    /// again to append.
    fn rewrite(&self, inner: &mut Inner) {
        let Some(path) = &self.path else { return };
        let tmp = path.with_extension("jsonl.tmp");
        let written = (|| -> std::io::Result<()> {
            let mut out = std::io::BufWriter::new(File::create(&tmp)?);
            for e in &inner.events {
                serde_json::to_writer(&mut out, e).map_err(std::io::Error::other)?;
                out.write_all(b"\n")?;
            }
            out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
            std::fs::rename(&tmp, path)
        })();
        match written {
            Ok(()) => {
                inner.lines_in_file = inner.events.len();
                inner.file = append_to(path).ok();
                inner.file_len = inner
                    .file
                    .as_ref()
                    .and_then(|f| f.metadata().ok())
                    .map_or(0, |m| m.len());
            }
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                tracing::error!(target: "trident::events", error = %e, "the event log could not be cut to its newest events");
            }
        }
    }

    /// The events `filter` asks for (see [`EventFilter`]).
    pub fn query(&self, filter: &EventFilter) -> EventPage {
        let limit = if filter.limit == 0 {
            self.capacity
        } else {
            filter.limit
        };
        let text = filter.text.as_ref().map(|t| t.to_lowercase());
        let text = text.as_deref().filter(|t| !t.is_empty());
        let inner = self.lock();
        let newest = inner.events.back().map_or(0, |e| e.seq);
        let matching = |e: &&LoggedEvent| filter.matches(e, text);
        match filter.since_seq {
            Some(since) => {
                let mut after = inner
                    .events
                    .iter()
                    .filter(|e| e.seq > since)
                    .filter(matching);
                let events: Vec<LoggedEvent> = after.by_ref().take(limit).cloned().collect();
                let truncated = after.next().is_some();
                let next_seq = match events.last() {
                    Some(last) if truncated => last.seq,
                    _ => newest.max(since),
                };
                EventPage {
                    events,
                    next_seq,
                    truncated,
                }
            }
            None => {
                let mut before = inner.events.iter().rev().filter(matching);
                let mut events: Vec<LoggedEvent> = before.by_ref().take(limit).cloned().collect();
                let truncated = before.next().is_some();
                events.reverse();
                EventPage {
                    events,
                    next_seq: newest,
                    truncated,
                }
            }
        }
    }

    /// Note that `who` is about to do `kind` (memory only, no file): what a command that must
    /// not wait for a write (the e-stop) leaves before it is sent, so that the run it ends
    /// knows who ended it. The event itself is [`record`](Self::record)ed after.
    pub fn note(&self, kind: &str, who: Option<&str>) {
        let mut inner = self.lock();
        inner.intents.retain(|(k, _, _)| k != kind);
        inner
            .intents
            .push((kind.to_string(), who.map(str::to_string), unix_now_ms()));
    }

    /// Who did the newest event of `kind` (logged, or [`note`](Self::note)d) at or after
    /// `since_unix_ms`, when there was one: `Some(None)` when it has no name.
    pub fn who_last(&self, kind: &str, since_unix_ms: u64) -> Option<Option<String>> {
        let inner = self.lock();
        let logged = inner
            .events
            .iter()
            .rev()
            .take_while(|e| e.unix_ms >= since_unix_ms)
            .find(|e| e.kind == kind)
            .map(|e| (e.unix_ms, e.who.clone()));
        let noted = inner
            .intents
            .iter()
            .find(|(k, _, at)| k == kind && *at >= since_unix_ms)
            .map(|(_, who, at)| (*at, who.clone()));
        match (logged, noted) {
            (Some(l), Some(n)) => Some(if n.0 > l.0 { n.1 } else { l.1 }),
            (l, n) => l.or(n).map(|(_, who)| who),
        }
    }

    /// Where the log is kept (`None`: in memory only).
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }
}

fn append_to(path: &Path) -> std::io::Result<File> {
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
}

/// The newest `capacity` events of the file at `path`, and how many lines it has (every line,
/// read or not; 0 without a file).
fn read_events(path: &Path, capacity: usize) -> (VecDeque<LoggedEvent>, usize) {
    let mut events = VecDeque::with_capacity(capacity.min(1 << 14));
    let Ok(file) = File::open(path) else {
        return (events, 0);
    };
    let mut lines = 0;
    let mut last_seq = 0;
    for line in BufReader::new(file).split(b'\n') {
        let Ok(line) = line else { break };
        lines += 1;
        // Only whole lines of events in order: a torn last line or a stray one is dropped.
        let Ok(e) = serde_json::from_slice::<LoggedEvent>(&line) else {
            continue;
        };
        if e.seq <= last_seq {
            continue;
        }
        last_seq = e.seq;
        if events.len() == capacity {
            events.pop_front();
        }
        events.push_back(e);
    }
    (events, lines)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn kinds(page: &EventPage) -> Vec<&str> {
        page.events.iter().map(|e| e.kind.as_str()).collect()
    }

    #[test]
    fn events_are_filtered_by_kind_text_and_seq() {
        let log = EventLog::in_memory(100);
        log.record(
            "lease-taken",
            Some("Ada"),
            "Ada took the lease".into(),
            json!({}),
        );
        log.record("gains-changed", Some("Ada"), "kp 1 → 2".into(), json!({}));
        log.record("fault", None, "following error 4 mm".into(), json!({}));
        log.record(
            "lease-released",
            Some("Bob"),
            "Bob gave it back".into(),
            json!({}),
        );
        let all = log.query(&EventFilter::default());
        assert_eq!(all.events.len(), 4);
        assert_eq!((all.next_seq, all.truncated), (4, false));
        let lease = log.query(&EventFilter {
            kinds: vec!["lease".into()],
            ..Default::default()
        });
        assert_eq!(kinds(&lease), ["lease-taken", "lease-released"]);
        let by_text = log.query(&EventFilter {
            text: Some("BOB".into()),
            ..Default::default()
        });
        assert_eq!(kinds(&by_text), ["lease-released"]);
        // The newest `limit`, newest last.
        let tail = log.query(&EventFilter {
            limit: 2,
            ..Default::default()
        });
        assert_eq!(kinds(&tail), ["fault", "lease-released"]);
        assert!(tail.truncated);
        // After a seq: the oldest `limit`, and where to go on from.
        let page = log.query(&EventFilter {
            since_seq: Some(1),
            limit: 2,
            ..Default::default()
        });
        assert_eq!(kinds(&page), ["gains-changed", "fault"]);
        assert_eq!((page.next_seq, page.truncated), (3, true));
        let rest = log.query(&EventFilter {
            since_seq: Some(page.next_seq),
            ..Default::default()
        });
        assert_eq!(kinds(&rest), ["lease-released"]);
        assert_eq!((rest.next_seq, rest.truncated), (4, false));
        let none = log.query(&EventFilter {
            since_seq: Some(9),
            ..Default::default()
        });
        assert!(none.events.is_empty());
        assert_eq!(none.next_seq, 9);
        assert_eq!(
            log.who_last("lease-released", 0),
            Some(Some("Bob".to_string()))
        );
        assert_eq!(log.who_last("stop", 0), None);
        log.note("estop", Some("Cy"));
        assert_eq!(log.who_last("estop", 0), Some(Some("Cy".to_string())));
        assert_eq!(log.who_last("estop", u64::MAX), None);
    }

    #[test]
    fn the_file_is_kept_across_restarts_bounded_and_a_torn_line_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let log = EventLog::open(dir.path(), 8);
        for k in 0..9 {
            log.record("stop", Some("Ada"), format!("stop {k}"), json!({"k": k}));
        }
        // Grown a quarter beyond 8 (10 lines) it is cut; 9 lines so far.
        let path = dir.path().join(EVENTS_FILE);
        let lines = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count();
        assert_eq!(lines(&path), 9);
        log.record("stop", None, "stop 9".into(), json!({}));
        assert_eq!(lines(&path), 8);
        log.record("stop", None, "stop 10".into(), json!({}));
        drop(log);
        // A torn line, as a crash mid-write leaves it.
        let mut f = append_to(&path).unwrap();
        f.write_all(br#"{"seq":12,"unix_ms":1,"ki"#).unwrap();
        drop(f);
        let log = EventLog::open(dir.path(), 8);
        let page = log.query(&EventFilter::default());
        assert_eq!(page.events.len(), 8);
        assert_eq!(page.events.first().unwrap().seq, 4);
        assert_eq!(page.next_seq, 11);
        assert_eq!(page.events.last().unwrap().text, "stop 10");
        // The torn line is gone, and numbering goes on.
        assert_eq!(lines(&path), 8);
        assert_eq!(log.record("reset", None, "r".into(), json!({})), 12);
    }
}
