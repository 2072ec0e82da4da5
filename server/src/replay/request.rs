//! What `POST /api/runs/{id}/replay` takes and answers: `{}` replays the run, `{"what_if":
//! {...}}` re-simulates it with the changes; both are jobs whose result is a [`ReplayOutcome`].

use serde::{Deserialize, Serialize};
use trident_control::{ControllerKind, PlantConfig, RobotDescription};
use utoipa::ToSchema;

use super::engine::ReplayReport;
use super::what_if::{WhatIf, WhatIfReport};
use crate::requests::ControllerBody;

/// The changes of a what-if, as the API takes them.
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WhatIfBody {
    /// Gains from the first cycle, the body `PUT /api/controller` takes.
    #[serde(default)]
    pub gains: Option<ControllerBody>,
    /// Another law (`pd`, `npd`, `apd`, `ct`, `nct`), with its default gains unless `gains`.
    #[serde(default)]
    #[schema(value_type = Option<String>, example = "ct")]
    pub controller: Option<ControllerKind>,
    /// A robot description (TOML text) the controllers are built on: an identified model.
    #[serde(default)]
    pub robot: Option<String>,
    /// Another simulated plant: a preset's name (`ideal`, `frictionless`, `paper`,
    /// `asymmetric`) or a plant file's TOML text.
    #[serde(default)]
    pub plant: Option<String>,
}

/// The body of `POST /api/runs/{id}/replay`.
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ReplayRequest {
    /// Re-simulate with these changes instead of replaying (`{}` changes nothing: the run
    /// reproduced on its own plant).
    #[serde(default)]
    pub what_if: Option<WhatIfBody>,
}

/// A replay job's result.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ReplayOutcome {
    /// The replay's report.
    Replay(ReplayReport),
    /// The what-if's report (its new run's id in `run`).
    WhatIf(WhatIfReport),
}

/// A plant by preset name or as TOML text.
pub fn plant_of(text: &str) -> Result<(String, PlantConfig), String> {
    let t = text.trim();
    if !t.contains('\n') && !t.contains('=') {
        return PlantConfig::preset(t)
            .map(|p| (t.to_string(), p))
            .map_err(|e| format!("plant: {e}"));
    }
    let plant: PlantConfig = toml::from_str(t).map_err(|e| format!("plant: {e}"))?;
    plant.validate().map_err(|e| format!("plant: {e}"))?;
    Ok(("a plant file".into(), plant))
}

impl WhatIfBody {
    /// The changes, checked; the message names the field.
    pub fn to_what_if(&self) -> Result<WhatIf, String> {
        let gains = self
            .gains
            .map(|b| b.to_gains().map_err(|e| format!("gains: {}", e.message)))
            .transpose()?;
        let robot = self
            .robot
            .as_deref()
            .map(|t| {
                let r: RobotDescription = toml::from_str(t).map_err(|e| format!("robot: {e}"))?;
                r.validate().map_err(|e| format!("robot: {e}"))?;
                Ok::<_, String>(r)
            })
            .transpose()?;
        let plant = self.plant.as_deref().map(plant_of).transpose()?;
        Ok(WhatIf {
            gains,
            controller: self.controller,
            robot,
            plant,
        })
    }
}
