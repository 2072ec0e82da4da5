//! How many runs, and how many bytes of them, the runs directory keeps: the oldest closed runs
//! are deleted when a run ends and at start-up, never the run being recorded and never the
//! newest closed run (a run bigger than the whole budget stays until the next one ends).

use std::path::Path;

use serde::Serialize;
use utoipa::ToSchema;

/// The runs directory's limits (see [`crate::config::RecorderConfig`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
pub struct Retention {
    /// Closed runs kept (0: no limit).
    pub max_runs: usize,
    /// Total size of the runs kept, the one being recorded included [bytes] (0: no limit).
    pub max_total_bytes: u64,
}

impl Retention {
    /// No limit at all.
    pub const UNLIMITED: Self = Self {
        max_runs: 0,
        max_total_bytes: 0,
    };
}

/// What retention needs to know of a run.
#[derive(Debug, Clone, Copy)]
pub(super) struct RunSize<'a> {
    /// Its id.
    pub id: &'a str,
    /// Whether it is being recorded (never deleted).
    pub recording: bool,
    /// Its files' size [bytes].
    pub bytes: u64,
}

/// The ids of the runs to delete from `runs` (newest first, as [`super::RunIndex::list`]
/// gives them) to keep within `retention`: the oldest closed runs first.
pub(super) fn runs_to_delete(runs: &[RunSize], retention: Retention) -> Vec<String> {
    let mut closed = runs.iter().filter(|r| !r.recording).count();
    let mut total: u64 = runs.iter().map(|r| r.bytes).sum();
    let over = |closed: usize, total: u64| {
        (retention.max_runs > 0 && closed > retention.max_runs)
            || (retention.max_total_bytes > 0 && total > retention.max_total_bytes)
    };
    let mut doomed = Vec::new();
    // Oldest first; the newest closed run is never a candidate.
    let candidates = runs
        .iter()
        .filter(|r| !r.recording)
        .skip(1)
        .collect::<Vec<_>>();
    for run in candidates.into_iter().rev() {
        if !over(closed, total) {
            break;
        }
        doomed.push(run.id.to_string());
        closed -= 1;
        total = total.saturating_sub(run.bytes);
    }
    doomed
}

/// The size of the files in run folder `dir` [bytes].
pub(super) fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.metadata().ok())
        .filter(|m| m.is_file())
        .map(|m| m.len())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDS: [&str; 9] = [
        "run-9", "run-8", "run-7", "run-6", "run-5", "run-4", "run-3", "run-2", "run-1",
    ];

    /// Newest first, like the index's list: run-9 recording (500 bytes), run-8 … run-1 closed
    /// (100 each).
    fn runs() -> Vec<RunSize<'static>> {
        IDS.iter()
            .enumerate()
            .map(|(k, id)| RunSize {
                id,
                recording: k == 0,
                bytes: if k == 0 { 500 } else { 100 },
            })
            .collect()
    }

    #[test]
    fn the_oldest_closed_runs_go_first_by_count() {
        let limit = Retention {
            max_runs: 5,
            max_total_bytes: 0,
        };
        assert_eq!(runs_to_delete(&runs(), limit), ["run-1", "run-2", "run-3"]);
    }

    #[test]
    fn the_total_counts_the_run_being_recorded_which_is_never_deleted() {
        let limit = Retention {
            max_runs: 0,
            max_total_bytes: 900,
        };
        // 1300 bytes: four closed runs of 100 go.
        assert_eq!(
            runs_to_delete(&runs(), limit),
            ["run-1", "run-2", "run-3", "run-4"]
        );
        let tiny = Retention {
            max_runs: 1,
            max_total_bytes: 1,
        };
        let kept: Vec<String> = runs_to_delete(&runs(), tiny);
        assert_eq!(kept.len(), 7, "all but the newest closed run");
        assert!(!kept.contains(&"run-8".to_string()));
        assert!(!kept.contains(&"run-9".to_string()));
    }

    #[test]
    fn no_limit_deletes_nothing() {
        assert!(runs_to_delete(&runs(), Retention::UNLIMITED).is_empty());
    }
}
