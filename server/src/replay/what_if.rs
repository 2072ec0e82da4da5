//! What if: a recorded run's commands re-simulated in closed loop with something changed.
//!
//! The loop starts from the run's snapshot; the same commands (trajectories, jogs, stops,
//! e-stops, resets) arrive at the same cycles on the same clock, and the loop runs on a
//! simulated drive: for a run on the simulator, its own plant in the state it had at the run's
//! first cycle (so that with nothing changed the what-if reproduces the run exactly), otherwise
//! the plant asked for (`--plant`) or one without differences from the robot, placed where the
//! run's estimate was. What may change:
//! - `gains`: from the first cycle, in place of the run's own and of every gain change it made;
//! - `controller`: another law (with `gains`, or its default gains), the same way;
//! - `robot`: the description the controllers are built on (an identified model), each
//!   recorded controller rebuilt on it; for a drive run also the plant's robot;
//! - `plant`: another simulated plant (a preset or a plant file).
//!
//! The result is written as a new run (its manifest's `derived_from` names the run) and put
//! beside the recorded one ([`super::compare`]).

use std::sync::Arc;

use serde::Serialize;
use trident_control::{
    Controller, ControllerConfig, ControllerGains, ControllerKind, PlantConfig, RobotDescription,
    RobotModel,
};
use trident_runtime::{Command, Event, Replica, Sample, SimDrive};

use super::compare::{self, RunFigures};
use super::record::RunRecord;
use crate::recording::{Manifest, McapContext, Recorder, RecorderSettings, Registry, RunIndex};

/// What to change.
#[derive(Debug, Clone, Default)]
pub struct WhatIf {
    /// Gains from the first cycle (their law too).
    pub gains: Option<ControllerGains>,
    /// Another law, with its default gains unless `gains`.
    pub controller: Option<ControllerKind>,
    /// The robot the controllers are built on.
    pub robot: Option<RobotDescription>,
    /// Another plant: its name (a preset's or a file's) and configuration.
    pub plant: Option<(String, PlantConfig)>,
}

impl WhatIf {
    /// Whether anything changes.
    pub fn changes_nothing(&self) -> bool {
        self.gains.is_none()
            && self.controller.is_none()
            && self.robot.is_none()
            && self.plant.is_none()
    }

    /// The changes in words.
    pub fn describe(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(g) = &self.gains {
            out.push(format!("{} gains from the first cycle", g.kind().name()));
        } else if let Some(k) = self.controller {
            out.push(format!("{} with its default gains", k.name()));
        }
        if let Some(r) = &self.robot {
            out.push(format!("the controllers built on robot {:?}", r.name));
        }
        if let Some((name, _)) = &self.plant {
            out.push(format!("plant {name}"));
        }
        out
    }
}

/// What a what-if did.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct WhatIfReport {
    /// The new run's id (`null` when it was not recorded: no runs directory).
    pub run: Option<String>,
    /// The run it re-simulates.
    pub derived_from: String,
    /// What changed, in words (empty: nothing).
    pub changes: Vec<String>,
    /// The plant it ran on.
    pub plant: String,
    /// The recorded run's figures.
    pub recorded: RunFigures,
    /// The what-if's.
    pub what_if: RunFigures,
}

/// Where the new run goes.
pub struct WhatIfOutput {
    /// The runs directory's index.
    pub index: Arc<RunIndex>,
    /// The recorded run's manifest (its gains and trajectories by version).
    pub manifest: Option<Manifest>,
}

/// The law's own friction placement unless the law stays.
fn config_for(old: &ControllerConfig, gains: ControllerGains) -> ControllerConfig {
    ControllerConfig {
        gains,
        friction: (old.gains.kind() == gains.kind())
            .then_some(old.friction)
            .flatten(),
        preload_nm: old.preload_nm,
    }
}

/// Re-simulate `record` (run `run`) with `what_if`; the new run into `output` when given.
pub fn what_if(
    record: &RunRecord,
    run: &str,
    what_if: &WhatIf,
    output: Option<WhatIfOutput>,
    progress: &mut dyn FnMut(f64),
) -> Result<(WhatIfReport, Vec<Sample>), String> {
    let recorded_robot = record
        .robot
        .clone()
        .unwrap_or_else(RobotDescription::default_robot);
    let control_robot = what_if.robot.clone().unwrap_or(recorded_robot.clone());
    control_robot
        .validate()
        .map_err(|e| format!("--robot: {e}"))?;
    let model = RobotModel::new(&control_robot);
    let mut state = record.loop_state.clone();
    let period_s = state.config().period_s;
    let (active, _) = state.controller();
    let old_config = *active.config();
    if let (Some(g), Some(k)) = (&what_if.gains, what_if.controller)
        && g.kind() != k
    {
        return Err(format!(
            "controller {} and gains of {} disagree: give one, or gains of that law",
            k.name(),
            g.kind().name()
        ));
    }
    let gains = what_if
        .gains
        .or_else(|| what_if.controller.map(ControllerGains::default_for));
    let replaces_gains = gains.is_some();
    if replaces_gains || what_if.robot.is_some() {
        let config = config_for(&old_config, gains.unwrap_or(old_config.gains));
        let controller = Controller::new(&model, config).map_err(|e| format!("gains: {e}"))?;
        state.set_controller(controller);
    }

    // The plant: the run's own where it was simulated and no other is asked for.
    let (drive, plant_name) = match (&what_if.plant, &record.sim_state, &record.plant) {
        (None, Some(sim), Some(plant)) => (
            SimDrive::resume(&recorded_robot, plant, period_s, sim.clone())
                .map_err(|e| e.to_string())?,
            "the run's own, from its state at the first cycle".to_string(),
        ),
        (asked, _, recorded) => {
            let (name, plant) = match (asked.clone(), recorded) {
                (Some(p), _) => p,
                // A simulator run whose drive state was not recorded: its plant, placed.
                (None, Some(p)) => ("the run's own, placed at its estimate".into(), p.clone()),
                (None, None) => (
                    "ideal".into(),
                    PlantConfig::preset("ideal").map_err(|e| e.to_string())?,
                ),
            };
            let (position_m, velocity_m_s) = state.estimate();
            let drive = SimDrive::resume_at(
                &control_robot,
                &plant,
                period_s,
                position_m,
                velocity_m_s,
                super::engine::torque_on(state.mode()),
            )
            .map_err(|e| e.to_string())?;
            (drive, name)
        }
    };

    let mut replica = Replica::with_drive(state, Box::new(drive));
    let mut samples = Vec::with_capacity(record.cycles.len());
    let mut events: Vec<Event> = Vec::new();
    let rebuild = what_if.robot.is_some() && !replaces_gains;
    let mut hook = |_: &trident_runtime::loop_input::CommandInput, command: Command| match command {
        Command::SetController(_) if replaces_gains => None,
        Command::SetController(c) if rebuild => Controller::new(&model, *c.config())
            .ok()
            .map(|c| Command::SetController(Box::new(c))),
        other => Some(other),
    };
    let total = record.cycles.len().max(1) as f64;
    for (k, cycle) in record.cycles.iter().enumerate() {
        let stepped = replica
            .step(
                &cycle.input,
                &mut |c| record.payloads.get(&c.ticket).cloned(),
                Some(&mut hook),
            )
            .map_err(|e| e.to_string())?;
        samples.push(stepped.sample);
        replica.drain_events(&mut events);
        if k % 5000 == 0 {
            progress(k as f64 / total);
        }
    }

    let recorded: Vec<Sample> = record.cycles.iter().map(|c| c.sample).collect();
    let new_run = match output {
        None => None,
        Some(out) => {
            let registry = Arc::new(Registry::default());
            if let Some(m) = &out.manifest {
                for (v, g) in &m.gains {
                    registry.remember_gains(*v, gains.unwrap_or(*g));
                }
            }
            let settings = RecorderSettings {
                flush_interval_s: 1.0,
                configuration: serde_json::json!({
                    "what_if": what_if.describe(),
                    "derived_from": run,
                    "plant": plant_name,
                }),
                events: None,
                min_free_bytes: 0,
                mcap: Some(McapContext {
                    robot: control_robot.clone(),
                    period_s,
                    outline_m: model.workspace_outline(),
                    plant: None,
                }),
                event_log: None,
                drive: None,
                derived_from: Some(run.to_string()),
            };
            Recorder::record_samples(&samples, &events, settings, registry, out.index)
                .map_err(|e| format!("the what-if's run: {e}"))?
        }
    };
    let report = WhatIfReport {
        run: new_run,
        derived_from: run.into(),
        changes: what_if.describe(),
        plant: plant_name,
        recorded: compare::figures(&recorded),
        what_if: compare::figures(&samples),
    };
    Ok((report, samples))
}
