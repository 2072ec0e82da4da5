//! The scope's state, pure: the history of the last cycles (the flight recorder's memory and
//! every capture's pre-trigger part), the captures and their triggers, cycle by cycle.
//! [`Scope::process`] takes one cycle; the thread that feeds it is [`super::service`].

use std::collections::VecDeque;
use std::sync::Arc;

use serde::Serialize;

use super::signal::Signal;
use super::spec::{CaptureMode, CaptureSpec};
use super::trigger::{Occasion, Trigger};
use crate::run_row::RunRow;

/// Where a capture came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// An operator's (`POST /api/captures`).
    Scope,
    /// The flight recorder's, on a fault or an e-stop.
    Flight,
}

/// Where a capture is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum CaptureState {
    /// Waiting for its trigger (a normal or auto capture also holds its last window).
    Armed,
    /// Triggered, taking the cycles after the trigger.
    Triggered,
    /// Its window is complete.
    Done,
    /// Stopped before a window completed (the loop's cycles stopped, or cancelled).
    Cancelled,
}

/// A capture as the API lists it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct CaptureView {
    /// `c1`, `c2`, … (the scope's) or `f1`, `f2`, … (the flight recorder's).
    pub id: String,
    /// Scope or flight recorder.
    pub source: Source,
    /// Where it is.
    pub state: CaptureState,
    /// The columns it holds (besides `seq` and `t`).
    pub signals: Vec<Signal>,
    /// What triggers it.
    pub trigger: Trigger,
    /// The trigger in words.
    pub trigger_text: String,
    /// Share of the window before the trigger cycle [%].
    pub pre_trigger_percent: f64,
    /// The window's length [s].
    pub duration_s: f64,
    /// How it re-arms.
    pub mode: CaptureMode,
    /// The loop's period [s].
    pub period_s: f64,
    /// Cycles in the window held (null until one is).
    pub rows: Option<usize>,
    /// When it was armed [ms since the Unix epoch].
    pub created_unix_ms: u64,
    /// When the window held was triggered [ms since the Unix epoch].
    pub triggered_unix_ms: Option<u64>,
    /// The trigger cycle's number.
    pub trigger_seq: Option<u64>,
    /// The trigger cycle's control time [s].
    pub trigger_t_s: Option<f64>,
    /// The trigger cycle's row in the window (round(pre/100 · duration/period), fewer when the
    /// history held less).
    pub trigger_row: Option<usize>,
    /// Windows taken (a normal or auto capture takes one per trigger).
    pub windows: u64,
    /// Whether the window held was taken without its trigger (auto mode's timeout, or a
    /// manual trigger).
    pub forced: bool,
    /// Cycles missing inside the window held (the reader fell behind the ring; 0 normally).
    pub lost_cycles: u64,
    /// Whether the window held is on disk (and so survives a restart).
    pub stored: bool,
}

/// A complete window: the rows and where the trigger is.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    /// Every cycle of the window, in order.
    pub rows: Vec<RunRow>,
    /// The trigger cycle's index in `rows`.
    pub trigger_row: usize,
}

/// A window just completed: what the writer stores.
#[derive(Debug, Clone)]
pub struct Completed {
    /// The capture as it is now.
    pub view: CaptureView,
    /// Its window.
    pub window: Arc<Window>,
}

/// The scope's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScopeSettings {
    /// The loop's period [s].
    pub period_s: f64,
    /// Cycles the history keeps (the flight recorder's seconds over the period).
    pub history_rows: usize,
    /// Cycles the flight recorder keeps after a fault or e-stop.
    pub flight_post_rows: usize,
    /// Whether faults and e-stops are captured.
    pub flight_recorder: bool,
    /// Captures kept (the oldest finished ones go first).
    pub max_captures: usize,
    /// Windows kept in memory (older ones are read from disk when asked for).
    pub windows_in_memory: usize,
}

/// Captures armed at once, at most.
pub const MAX_ARMED: usize = 8;

#[derive(Debug)]
enum Live {
    /// Nothing to do (done, cancelled, or the flight recorder's once written).
    Idle,
    /// Waiting for the trigger; `waited` cycles so far (auto mode), `force` a manual trigger
    /// asked for.
    Armed { waited: usize, force: bool },
    /// Taking the window: `rows` so far, the trigger's row.
    Taking {
        rows: Vec<RunRow>,
        trigger_row: usize,
        lost: u64,
        forced: bool,
    },
}

#[derive(Debug)]
struct Entry {
    view: CaptureView,
    spec: CaptureSpec,
    live: Live,
    window: Option<Arc<Window>>,
}

impl Entry {
    /// Whether the window under way has all its rows: the pre-trigger part it got, the
    /// trigger cycle and the rest of the window after it.
    fn is_full(&self) -> bool {
        match &self.live {
            Live::Taking {
                rows, trigger_row, ..
            } => rows.len() >= trigger_row + (self.spec.rows - self.spec.pre_rows),
            _ => false,
        }
    }

    /// End the window under way (whole, or cut short) and re-arm as the mode says: the
    /// window and the view for the writer.
    fn finish_window(&mut self) -> Completed {
        let Live::Taking {
            rows,
            trigger_row,
            lost,
            forced,
        } = std::mem::replace(&mut self.live, Live::Idle)
        else {
            unreachable!("finish_window without a window under way")
        };
        let window = Arc::new(Window { rows, trigger_row });
        self.view.rows = Some(window.rows.len());
        self.view.lost_cycles = lost;
        self.view.forced = forced;
        self.view.windows += 1;
        self.view.stored = false;
        if self.spec.mode == CaptureMode::Single || self.view.source == Source::Flight {
            self.view.state = CaptureState::Done;
        } else {
            self.view.state = CaptureState::Armed;
            self.live = Live::Armed {
                waited: 0,
                force: false,
            };
        }
        self.window = Some(window.clone());
        Completed {
            view: self.view.clone(),
            window,
        }
    }
}

/// A capture the API asked about that is not there, or not in a state for it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScopeError {
    /// No capture has that id.
    #[error("no capture {0}")]
    NotFound(String),
    /// Too many armed at once.
    #[error("{MAX_ARMED} captures are armed already; delete one first")]
    TooManyArmed,
    /// The request does not fit its state.
    #[error("{0}")]
    State(String),
}

/// The scope (see the module docs).
#[derive(Debug)]
pub struct Scope {
    settings: ScopeSettings,
    history: VecDeque<RunRow>,
    last: Option<RunRow>,
    entries: Vec<Entry>,
    next_scope: u64,
    next_flight: u64,
    lost_cycles: u64,
}

impl Scope {
    /// An empty scope; `stored` are the captures found on disk (ids continue after theirs).
    pub fn new(settings: ScopeSettings, stored: Vec<CaptureView>) -> Self {
        let number = |prefix: char| {
            stored
                .iter()
                .filter_map(|v| v.id.strip_prefix(prefix)?.parse::<u64>().ok())
                .max()
                .unwrap_or(0)
                + 1
        };
        let (next_scope, next_flight) = (number('c'), number('f'));
        let entries = stored
            .into_iter()
            .map(|view| Entry {
                spec: spec_of(&view),
                view,
                live: Live::Idle,
                window: None,
            })
            .collect();
        Self {
            settings,
            // Allocated once: the history never grows past it.
            history: VecDeque::with_capacity(settings.history_rows + 1),
            last: None,
            entries,
            next_scope,
            next_flight,
            lost_cycles: 0,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &ScopeSettings {
        &self.settings
    }

    /// Cycles missing from the sequence since start (the reader fell behind the ring).
    pub fn lost_cycles(&self) -> u64 {
        self.lost_cycles
    }

    /// Cycles in the history now.
    pub fn history_len(&self) -> usize {
        self.history.len()
    }

    /// Arm a new capture.
    pub fn arm(&mut self, spec: CaptureSpec, now_unix_ms: u64) -> Result<CaptureView, ScopeError> {
        if self.armed() >= MAX_ARMED {
            return Err(ScopeError::TooManyArmed);
        }
        let id = format!("c{}", self.next_scope);
        self.next_scope += 1;
        let view = CaptureView {
            id,
            source: Source::Scope,
            state: CaptureState::Armed,
            signals: spec.signals.clone(),
            trigger: spec.trigger,
            trigger_text: spec.trigger.describe(),
            pre_trigger_percent: spec.pre_trigger_percent,
            duration_s: spec.duration_s,
            mode: spec.mode,
            period_s: self.settings.period_s,
            rows: None,
            created_unix_ms: now_unix_ms,
            triggered_unix_ms: None,
            trigger_seq: None,
            trigger_t_s: None,
            trigger_row: None,
            windows: 0,
            forced: false,
            lost_cycles: 0,
            stored: false,
        };
        self.entries.push(Entry {
            view: view.clone(),
            spec,
            live: Live::Armed {
                waited: 0,
                force: false,
            },
            window: None,
        });
        self.prune();
        Ok(view)
    }

    fn armed(&self) -> usize {
        self.entries
            .iter()
            .filter(|e| !matches!(e.live, Live::Idle) && e.view.source == Source::Scope)
            .count()
    }

    fn entry(&mut self, id: &str) -> Result<&mut Entry, ScopeError> {
        self.entries
            .iter_mut()
            .find(|e| e.view.id == id)
            .ok_or_else(|| ScopeError::NotFound(id.into()))
    }

    /// Trigger an armed capture at the next cycle (the manual trigger).
    pub fn force(&mut self, id: &str) -> Result<CaptureView, ScopeError> {
        let entry = self.entry(id)?;
        match &mut entry.live {
            Live::Armed { force, .. } => {
                *force = true;
                Ok(entry.view.clone())
            }
            _ => Err(ScopeError::State(format!(
                "capture {id} is {}, not armed",
                state_name(entry.view.state)
            ))),
        }
    }

    /// Arm a done or cancelled capture again (its last window kept until the next).
    pub fn rearm(&mut self, id: &str) -> Result<CaptureView, ScopeError> {
        let armed = self.armed();
        let entry = self.entry(id)?;
        if entry.view.source == Source::Flight {
            return Err(ScopeError::State(format!(
                "capture {id} is the flight recorder's; arm a new capture instead"
            )));
        }
        if !matches!(entry.live, Live::Idle) {
            return Ok(entry.view.clone());
        }
        if armed >= MAX_ARMED {
            return Err(ScopeError::TooManyArmed);
        }
        entry.live = Live::Armed {
            waited: 0,
            force: false,
        };
        entry.view.state = CaptureState::Armed;
        Ok(entry.view.clone())
    }

    /// Remove a capture (an armed one stops waiting).
    pub fn remove(&mut self, id: &str) -> Result<CaptureView, ScopeError> {
        let k = self
            .entries
            .iter()
            .position(|e| e.view.id == id)
            .ok_or_else(|| ScopeError::NotFound(id.into()))?;
        Ok(self.entries.remove(k).view)
    }

    /// Every capture, newest first.
    pub fn list(&self) -> Vec<CaptureView> {
        let mut views: Vec<CaptureView> = self.entries.iter().map(|e| e.view.clone()).collect();
        views.sort_by(|a, b| {
            b.created_unix_ms
                .cmp(&a.created_unix_ms)
                .then_with(|| b.id.cmp(&a.id))
        });
        views
    }

    /// One capture and its window when it is in memory.
    pub fn get(&self, id: &str) -> Option<(CaptureView, Option<Arc<Window>>)> {
        self.entries
            .iter()
            .find(|e| e.view.id == id)
            .map(|e| (e.view.clone(), e.window.clone()))
    }

    /// The writer stored the window of `id` taken as window number `windows`.
    pub fn mark_stored(&mut self, id: &str, windows: u64) {
        if let Ok(e) = self.entry(id)
            && e.view.windows == windows
        {
            e.view.stored = true;
        }
    }

    /// The flight recorder's capture of the fault or e-stop at control time `t_s` (within
    /// two periods), if it took one.
    pub fn flight_capture_at(&self, t_s: f64) -> Option<String> {
        let tolerance = 2.0 * self.settings.period_s + 1e-9;
        self.entries
            .iter()
            .filter(|e| e.view.source == Source::Flight)
            .find(|e| {
                e.view
                    .trigger_t_s
                    .is_some_and(|t| (t - t_s).abs() <= tolerance)
            })
            .map(|e| e.view.id.clone())
    }

    /// Every capture still waiting or taking a window is cancelled (the loop stopped).
    pub fn cancel_all(&mut self) {
        for e in &mut self.entries {
            if !matches!(e.live, Live::Idle) {
                e.live = Live::Idle;
                e.view.state = CaptureState::Cancelled;
            }
        }
    }

    /// One cycle: the triggers checked against the previous cycle, windows advanced, the
    /// flight recorder started on a fault or e-stop; windows that completed are appended to
    /// `completed`. Allocates only when a trigger fires (a window's rows).
    pub fn process(&mut self, row: &RunRow, now_unix_ms: u64, completed: &mut Vec<Completed>) {
        let gap = match &self.last {
            Some(last) if row.seq > last.seq + 1 => row.seq - last.seq - 1,
            _ => 0,
        };
        self.lost_cycles += gap;
        let previous = self.last;
        for k in 0..self.entries.len() {
            self.step_entry(k, previous.as_ref(), row, gap, now_unix_ms, completed);
        }
        if self.settings.flight_recorder
            && let Some(previous) = &previous
        {
            let fault = Trigger::On {
                on: Occasion::Fault,
            };
            let estop = Trigger::On {
                on: Occasion::Estop,
            };
            for trigger in [fault, estop] {
                if trigger.fires(previous, row) {
                    self.start_flight(trigger, row, now_unix_ms, completed);
                }
            }
        }
        if self.history.len() == self.settings.history_rows {
            self.history.pop_front();
        }
        if self.settings.history_rows > 0 {
            self.history.push_back(*row);
        }
        self.last = Some(*row);
    }

    fn step_entry(
        &mut self,
        k: usize,
        previous: Option<&RunRow>,
        row: &RunRow,
        gap: u64,
        now_unix_ms: u64,
        completed: &mut Vec<Completed>,
    ) {
        let entry = &mut self.entries[k];
        match &mut entry.live {
            Live::Idle => {}
            Live::Armed { waited, force } => {
                let fired = previous.is_some_and(|p| entry.spec.trigger.fires(p, row));
                let timed_out = entry.spec.mode == CaptureMode::Auto && *waited >= entry.spec.rows;
                if fired || *force || timed_out {
                    let forced = !fired;
                    let pre = entry.spec.pre_rows.min(self.history.len());
                    let mut rows = Vec::with_capacity(entry.spec.rows);
                    rows.extend(self.history.range(self.history.len() - pre..));
                    rows.push(*row);
                    entry.view.state = CaptureState::Triggered;
                    entry.view.triggered_unix_ms = Some(now_unix_ms);
                    entry.view.trigger_seq = Some(row.seq);
                    entry.view.trigger_t_s = Some(row.t);
                    entry.view.trigger_row = Some(pre);
                    entry.view.forced = forced;
                    entry.live = Live::Taking {
                        rows,
                        trigger_row: pre,
                        lost: 0,
                        forced,
                    };
                } else {
                    *waited += 1;
                    return;
                }
            }
            Live::Taking { rows, lost, .. } => {
                *lost += gap;
                rows.push(*row);
            }
        }
        if entry.is_full() {
            completed.push(entry.finish_window());
            self.evict_windows();
        }
    }

    fn start_flight(
        &mut self,
        trigger: Trigger,
        row: &RunRow,
        now_unix_ms: u64,
        completed: &mut Vec<Completed>,
    ) {
        let id = format!("f{}", self.next_flight);
        self.next_flight += 1;
        let pre = self.history.len();
        let post = self.settings.flight_post_rows.max(1);
        let spec = CaptureSpec {
            signals: Signal::ALL.to_vec(),
            trigger,
            pre_trigger_percent: 100.0 * pre as f64 / (pre + post) as f64,
            duration_s: (pre + post) as f64 * self.settings.period_s,
            mode: CaptureMode::Single,
            rows: pre + post,
            pre_rows: pre,
        };
        let mut rows = Vec::with_capacity(pre + post);
        rows.extend(self.history.iter());
        rows.push(*row);
        let view = CaptureView {
            id,
            source: Source::Flight,
            state: CaptureState::Triggered,
            signals: spec.signals.clone(),
            trigger,
            trigger_text: match row.fault {
                trident_runtime::FaultKind::None => trigger.describe(),
                fault => format!("{} ({})", trigger.describe(), fault.name()),
            },
            pre_trigger_percent: spec.pre_trigger_percent,
            duration_s: spec.duration_s,
            mode: CaptureMode::Single,
            period_s: self.settings.period_s,
            rows: None,
            created_unix_ms: now_unix_ms,
            triggered_unix_ms: Some(now_unix_ms),
            trigger_seq: Some(row.seq),
            trigger_t_s: Some(row.t),
            trigger_row: Some(pre),
            windows: 0,
            forced: false,
            lost_cycles: 0,
            stored: false,
        };
        self.entries.push(Entry {
            view,
            spec,
            live: Live::Taking {
                rows,
                trigger_row: pre,
                lost: 0,
                forced: false,
            },
            window: None,
        });
        // A flight window of one cycle after the trigger is complete already.
        let entry = self.entries.last_mut().expect("just pushed");
        if entry.is_full() {
            completed.push(entry.finish_window());
        }
        self.prune();
    }

    /// Close every flight window under way with the cycles it has (the loop's cycles stopped:
    /// it died, or the server is stopping). Called when no cycle came for a while.
    pub fn close_flight(&mut self, completed: &mut Vec<Completed>) {
        let period_s = self.settings.period_s;
        for entry in &mut self.entries {
            if entry.view.source == Source::Flight && matches!(entry.live, Live::Taking { .. }) {
                let done = entry.finish_window();
                entry.view.duration_s = done.window.rows.len() as f64 * period_s;
                completed.push(Completed {
                    view: entry.view.clone(),
                    window: done.window,
                });
            }
        }
        self.evict_windows();
    }

    /// At most `max_captures`: the oldest finished go first.
    fn prune(&mut self) {
        while self.entries.len() > self.settings.max_captures {
            let Some(k) = self
                .entries
                .iter()
                .position(|e| matches!(e.live, Live::Idle))
            else {
                return;
            };
            self.entries.remove(k);
        }
    }

    /// Windows in memory for the newest `windows_in_memory` captures only.
    fn evict_windows(&mut self) {
        let mut held = 0;
        for e in self.entries.iter_mut().rev() {
            if e.window.is_some() {
                held += 1;
                if held > self.settings.windows_in_memory && e.view.stored {
                    e.window = None;
                }
            }
        }
    }

    /// Ids the scope no longer keeps, among `ids` (what the store may delete).
    pub fn forgotten<'a>(&self, ids: impl Iterator<Item = &'a str>) -> Vec<String> {
        ids.filter(|id| !self.entries.iter().any(|e| e.view.id == *id))
            .map(str::to_owned)
            .collect()
    }
}

fn state_name(s: CaptureState) -> &'static str {
    match s {
        CaptureState::Armed => "armed",
        CaptureState::Triggered => "triggered",
        CaptureState::Done => "done",
        CaptureState::Cancelled => "cancelled",
    }
}

/// A stored capture's spec, from its view (what re-arming needs).
fn spec_of(view: &CaptureView) -> CaptureSpec {
    let rows = view
        .rows
        .unwrap_or((view.duration_s / view.period_s).round() as usize);
    CaptureSpec {
        signals: view.signals.clone(),
        trigger: view.trigger,
        pre_trigger_percent: view.pre_trigger_percent,
        duration_s: view.duration_s,
        mode: view.mode,
        rows,
        pre_rows: view.trigger_row.unwrap_or(0).min(rows.saturating_sub(1)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::spec::CaptureRequest;
    use trident_runtime::{FaultKind, Mode};

    const PERIOD: f64 = 0.002;

    fn settings() -> ScopeSettings {
        ScopeSettings {
            period_s: PERIOD,
            history_rows: 1000,
            flight_post_rows: 50,
            flight_recorder: true,
            max_captures: 64,
            windows_in_memory: 8,
        }
    }

    fn row(seq: u64) -> RunRow {
        let mut r = RunRow::from_sample(&trident_runtime::Sample::default());
        r.seq = seq;
        r.t = seq as f64 * PERIOD;
        r.mode = Mode::Running;
        // A step of the reference at cycle 700.
        r.xd = if seq >= 700 { 0.3 } else { 0.29 };
        r
    }

    fn spec(json: &str) -> CaptureSpec {
        serde_json::from_str::<CaptureRequest>(json)
            .unwrap()
            .check(PERIOD, 1000)
            .unwrap()
    }

    fn run(scope: &mut Scope, seqs: std::ops::Range<u64>) -> Vec<Completed> {
        let mut done = Vec::new();
        for seq in seqs {
            scope.process(&row(seq), 1, &mut done);
        }
        done
    }

    #[test]
    fn a_level_capture_holds_the_crossing_cycle_at_the_pre_trigger_row_with_every_cycle_around_it()
    {
        let mut scope = Scope::new(settings(), Vec::new());
        run(&mut scope, 0..600);
        let view = scope
            .arm(
                spec(r#"{"signals":["xd"],"trigger":{"signal":"xd","level":0.295},"pre_trigger_percent":30,"duration_s":0.5}"#),
                1,
            )
            .unwrap();
        assert_eq!(view.state, CaptureState::Armed);
        let done = run(&mut scope, 600..2000);
        assert_eq!(done.len(), 1);
        let w = &done[0].window;
        assert_eq!(w.rows.len(), 250);
        assert_eq!(w.trigger_row, 75, "round(0.3 * 0.5 / 0.002)");
        assert_eq!(w.rows[75].seq, 700, "the crossing cycle");
        assert!(w.rows[74].xd < 0.295 && w.rows[75].xd >= 0.295);
        for pair in w.rows.windows(2) {
            assert_eq!(pair[1].seq, pair[0].seq + 1, "contiguous");
        }
        let (v, _) = scope.get(&view.id).unwrap();
        assert_eq!(v.state, CaptureState::Done);
        assert_eq!(
            (v.trigger_seq, v.trigger_row, v.rows),
            (Some(700), Some(75), Some(250))
        );
    }

    #[test]
    fn normal_mode_rearms_and_auto_mode_takes_a_window_without_a_trigger() {
        let mut scope = Scope::new(settings(), Vec::new());
        let normal = scope
            .arm(spec(r#"{"signals":["x"],"trigger":{"signal":"xd","level":0.295,"edge":"either"},"duration_s":0.1,"mode":"normal"}"#), 1)
            .unwrap();
        let auto = scope
            .arm(
                spec(
                    r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":0.1,"mode":"auto"}"#,
                ),
                1,
            )
            .unwrap();
        let done = run(&mut scope, 0..1000);
        let normal_windows = done.iter().filter(|c| c.view.id == normal.id).count();
        let auto_windows: Vec<_> = done.iter().filter(|c| c.view.id == auto.id).collect();
        assert_eq!(normal_windows, 1, "one crossing");
        assert_eq!(scope.get(&normal.id).unwrap().0.state, CaptureState::Armed);
        // Auto: waits one window (50 cycles), then takes one (50): every 101 cycles or so.
        assert!(auto_windows.len() >= 9, "{}", auto_windows.len());
        assert!(auto_windows.iter().all(|c| c.view.forced));
    }

    #[test]
    fn a_manual_trigger_fires_on_the_next_cycle_and_a_done_capture_rearms() {
        let mut scope = Scope::new(settings(), Vec::new());
        run(&mut scope, 0..100);
        let v = scope
            .arm(
                spec(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":0.02}"#),
                1,
            )
            .unwrap();
        assert!(run(&mut scope, 100..200).is_empty());
        scope.force(&v.id).unwrap();
        let done = run(&mut scope, 200..300);
        assert_eq!(done.len(), 1);
        assert_eq!(done[0].window.rows[done[0].window.trigger_row].seq, 200);
        assert!(scope.force(&v.id).is_err(), "done, not armed");
        scope.rearm(&v.id).unwrap();
        scope.force(&v.id).unwrap();
        assert_eq!(run(&mut scope, 300..400).len(), 1);
        assert_eq!(scope.get(&v.id).unwrap().0.windows, 2);
        scope.remove(&v.id).unwrap();
        assert!(scope.get(&v.id).is_none());
    }

    #[test]
    fn the_flight_recorder_keeps_the_history_before_a_fault_and_the_cycles_after() {
        let mut scope = Scope::new(settings(), Vec::new());
        let mut done = Vec::new();
        for seq in 0..3000 {
            let mut r = row(seq);
            if seq >= 2500 {
                r.mode = Mode::Fault;
                r.fault = FaultKind::FollowingError;
            }
            scope.process(&r, 1, &mut done);
        }
        assert_eq!(done.len(), 1);
        let c = &done[0];
        assert_eq!(c.view.source, Source::Flight);
        assert_eq!(c.view.id, "f1");
        assert_eq!(c.window.rows.len(), 1050);
        assert_eq!(c.window.rows[c.window.trigger_row].seq, 2500);
        assert_eq!(c.window.trigger_row, 1000, "the whole history before it");
        assert_eq!(c.window.rows[0].seq, 1500);
        assert_eq!(
            scope.flight_capture_at(2500.0 * PERIOD).as_deref(),
            Some("f1")
        );
        assert_eq!(scope.flight_capture_at(2400.0 * PERIOD), None);
    }

    #[test]
    fn lost_cycles_are_counted_in_the_window() {
        let mut scope = Scope::new(settings(), Vec::new());
        run(&mut scope, 0..650);
        scope
            .arm(
                spec(
                    r#"{"signals":["x"],"trigger":{"signal":"xd","level":0.295},"duration_s":0.2}"#,
                ),
                1,
            )
            .unwrap();
        let mut done = run(&mut scope, 650..720);
        done.extend(run(&mut scope, 730..900));
        assert_eq!(done.len(), 1);
        assert_eq!(done[0].view.lost_cycles, 10);
        assert_eq!(scope.lost_cycles(), 10);
    }

    #[test]
    fn ids_continue_after_the_stored_captures() {
        let mut scope = Scope::new(settings(), Vec::new());
        run(&mut scope, 0..10);
        let v = scope
            .arm(
                spec(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":0.02}"#),
                1,
            )
            .unwrap();
        let mut stored = v.clone();
        stored.id = "c7".into();
        let mut flight = v;
        flight.id = "f3".into();
        flight.source = Source::Flight;
        let mut scope = Scope::new(settings(), vec![stored, flight]);
        let v = scope
            .arm(
                spec(r#"{"signals":["x"],"trigger":{"on":"manual"},"duration_s":0.02}"#),
                1,
            )
            .unwrap();
        assert_eq!(v.id, "c8");
        assert_eq!(scope.list().len(), 3);
    }
}
