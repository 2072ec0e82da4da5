//! The motion programs the station keeps: submitted as text (G-code or waypoints), parsed,
//! timed and checked against the model the controllers cancel, kept with their findings, and
//! loaded by id like any trajectory. Bounded: at most [`MAX_PROGRAMS`], each at most
//! [`MAX_PROGRAM_BYTES`] of text.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};
use trident_control::RobotModel;
use trident_control::program::{
    self, Diagnostic, MAX_PROGRAM_BYTES, PlanOptions, ProgramFormat, ProgramLimits, ProgramSummary,
    Smoothing, Timing,
};
use trident_control::trajectory::{PathLimits, ProgramPath};
use trident_runtime::RuntimeConfig;

/// Programs kept at most.
pub const MAX_PROGRAMS: usize = 32;
/// Points of a program's preview (evenly in time, plus the end).
pub const PREVIEW_POINTS: usize = 600;

/// The limits programs are timed and checked against on this station: the path limits every
/// trajectory is validated with, the supervisor's joint speed, and `torque_margin`.
pub fn program_limits(config: &RuntimeConfig, torque_margin: f64) -> ProgramLimits {
    let path = PathLimits::with_margins(Default::default());
    ProgramLimits {
        max_speed_m_s: path.max_speed_m_s,
        max_acceleration_m_s2: path.max_acceleration_m_s2,
        max_joint_speed_rad_s: config.limits.max_joint_speed_rad_s,
        torque_margin,
        ..ProgramLimits::default()
    }
}

/// A program as submitted.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramText {
    /// A name for listings.
    pub name: String,
    /// The format.
    pub format: ProgramFormat,
    /// The text.
    pub text: String,
    /// Where the G-code's zero is in the robot frame [m].
    pub origin_m: [f64; 2],
    /// The timing.
    pub timing: Timing,
    /// The smoothing of the time-optimal timing.
    pub smoothing: Smoothing,
    /// The share of the torque limit it may use.
    pub torque_margin: f64,
}

/// One point of a program's preview: where, when, on which line, and how close the model's
/// torque comes to the limit there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PreviewPoint {
    /// Time along the program [s].
    pub t_s: f64,
    /// Position [m].
    pub position_m: [f64; 2],
    /// max |τᵢ| / the torque limit (not the margin) [-].
    pub torque_ratio: f64,
    /// Program line.
    pub line: u32,
}

/// A kept program: what was submitted and what checking it found.
#[derive(Debug, Clone)]
pub struct StoredProgram {
    /// Its id (`prog-N`).
    pub id: String,
    /// As submitted.
    pub source: ProgramText,
    /// Every error, each on its line.
    pub errors: Vec<Diagnostic>,
    /// Warnings.
    pub warnings: Vec<Diagnostic>,
    /// The figures of a valid program.
    pub summary: Option<ProgramSummary>,
    /// The timed path of a valid program (none: it may not run).
    pub path: Option<Arc<ProgramPath>>,
    /// The preview of a valid program.
    pub preview: Vec<PreviewPoint>,
    /// How long checking took [ms].
    pub compute_ms: f64,
}

impl StoredProgram {
    /// Whether it may run: checking gave it a path.
    pub fn valid(&self) -> bool {
        self.path.is_some()
    }
}

/// Parse, time and check `source` on `model` within `limits`, as the store keeps it (no id yet).
pub fn check(source: ProgramText, model: &RobotModel, config: &RuntimeConfig) -> StoredProgram {
    let started = std::time::Instant::now();
    let options = PlanOptions {
        timing: source.timing,
        smoothing: source.smoothing,
        limits: program_limits(config, source.torque_margin),
    };
    let planned = program::plan_text(
        &source.text,
        source.format,
        source.origin_m,
        model,
        &options,
    );
    let compute_ms = started.elapsed().as_secs_f64() * 1e3;
    match planned {
        Ok(p) => {
            let preview = preview(&p.path, model);
            StoredProgram {
                id: String::new(),
                source,
                errors: Vec::new(),
                warnings: p.warnings,
                summary: Some(p.summary),
                path: Some(Arc::new(p.path)),
                preview,
                compute_ms,
            }
        }
        Err(rejection) => StoredProgram {
            id: String::new(),
            source,
            errors: rejection.errors,
            warnings: rejection.warnings,
            summary: None,
            path: None,
            preview: Vec::new(),
            compute_ms,
        },
    }
}

/// The program's path sampled evenly in time with the model's torque ratio at each point.
pub fn preview(path: &ProgramPath, model: &RobotModel) -> Vec<PreviewPoint> {
    let step = (path.duration_s() / PREVIEW_POINTS as f64).max(1e-3);
    program::samples(path, model, step)
        .into_iter()
        .map(|s| PreviewPoint {
            t_s: s.t_s,
            position_m: [s.position_m.x, s.position_m.y],
            torque_ratio: s.torque_nm.amax() / model.torque_limit_nm,
            line: path.line_at(s.t_s),
        })
        .collect()
}

/// Why a program was not stored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StoreRefusal {
    /// The store is full.
    #[error("at most {MAX_PROGRAMS} programs are kept; delete one first")]
    Full,
    /// The text is larger than a program may be.
    #[error("{0}")]
    TooLarge(String),
}

/// The kept programs.
#[derive(Debug, Default)]
pub struct ProgramStore {
    inner: Mutex<Store>,
}

#[derive(Debug, Default)]
struct Store {
    next: u64,
    programs: BTreeMap<u64, Arc<StoredProgram>>,
}

fn number(id: &str) -> Option<u64> {
    id.strip_prefix("prog-")?.parse().ok()
}

impl ProgramStore {
    /// Refuse what cannot be kept before it is checked: a full store, an oversized text
    /// (named by the line where it passes the bound).
    pub fn admit(&self, text: &str) -> Result<(), StoreRefusal> {
        if text.len() > MAX_PROGRAM_BYTES {
            let line = text[..MAX_PROGRAM_BYTES].matches('\n').count() + 1;
            return Err(StoreRefusal::TooLarge(format!(
                "the program is {} bytes; at most {MAX_PROGRAM_BYTES} (line {line} passes the bound)",
                text.len()
            )));
        }
        let store = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if store.programs.len() >= MAX_PROGRAMS {
            return Err(StoreRefusal::Full);
        }
        Ok(())
    }

    /// Keep a checked program under a new id.
    pub fn insert(&self, mut program: StoredProgram) -> Result<Arc<StoredProgram>, StoreRefusal> {
        let mut store = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if store.programs.len() >= MAX_PROGRAMS {
            return Err(StoreRefusal::Full);
        }
        store.next += 1;
        let n = store.next;
        program.id = format!("prog-{n}");
        let program = Arc::new(program);
        store.programs.insert(n, program.clone());
        Ok(program)
    }

    /// A kept program by id.
    pub fn get(&self, id: &str) -> Option<Arc<StoredProgram>> {
        let store = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        number(id).and_then(|n| store.programs.get(&n).cloned())
    }

    /// Every kept program, oldest first.
    pub fn list(&self) -> Vec<Arc<StoredProgram>> {
        let store = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        store.programs.values().cloned().collect()
    }

    /// Forget a program; false when there was none.
    pub fn remove(&self, id: &str) -> bool {
        let mut store = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        number(id).is_some_and(|n| store.programs.remove(&n).is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::RobotDescription;

    fn text(t: &str) -> ProgramText {
        ProgramText {
            name: "t".into(),
            format: ProgramFormat::Gcode,
            text: t.into(),
            origin_m: [0.0, 0.0],
            timing: Timing::TimeOptimal,
            smoothing: Smoothing::Jerk,
            torque_margin: 0.8,
        }
    }

    #[test]
    fn the_store_is_bounded_and_ids_are_not_reused() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let config = RuntimeConfig::default();
        let store = ProgramStore::default();
        let p = check(
            text("G21 G90\nG0 X260 Y250\nG1 X300 F6000\nM2\n"),
            &model,
            &config,
        );
        assert!(p.valid(), "{:?}", p.errors);
        assert!(p.preview.len() > 10 && p.preview.iter().all(|q| q.torque_ratio < 0.8));
        let first = store.insert(p.clone()).unwrap();
        assert_eq!(first.id, "prog-1");
        assert!(store.remove("prog-1") && !store.remove("prog-1"));
        for _ in 0..MAX_PROGRAMS {
            store.insert(p.clone()).unwrap();
        }
        assert_eq!(store.admit("G0 X1 Y1"), Err(StoreRefusal::Full));
        assert!(store.insert(p).is_err());
        assert_eq!(store.list()[0].id, "prog-2");
        let big = "G1 X1 Y1\n".repeat(MAX_PROGRAM_BYTES / 9 + 10);
        let empty = ProgramStore::default();
        let Err(StoreRefusal::TooLarge(why)) = empty.admit(&big) else {
            panic!()
        };
        assert!(why.contains("line 58255"), "{why}");
    }
}
