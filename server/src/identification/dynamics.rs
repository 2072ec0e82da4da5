//! Dynamic identification — per-chain inertial base parameters and friction — from a simulated
//! plant, recorded runs or the live robot, all fitted by one function ([`fit_report`]) into one
//! report ([`DynamicsReport`], what `trident identify --dynamics --json` prints and the
//! identification job returns), and written as a complete robot description
//! ([`identified_description`]).
//!
//! The fit itself is pure code in the control crate (`trident_control::inertial`): the
//! regressor, the zero-phase filter, the physically consistent least squares and the optimized
//! excitation. The split of the identifiable base set into a1, a2, a3 per chain keeps each
//! a3ᵢ at the description's value (moved only where that would leave no real link), so a
//! written description says which values were measured and which were assumed.

use serde::Serialize;
use trident_control::dynamics::Dynamics;
use trident_control::identification::Recording;
use trident_control::inertial::excitation::{Excitation, ExcitationConfig, design_excitation};
use trident_control::inertial::fit::{DynamicFit, DynamicFitConfig, fit_dynamics};
use trident_control::inertial::regressor::{BASE_NAMES, MU, alpha, beta, coulomb, viscous};
use trident_control::{
    ControllerConfig, ControllerGains, PlantConfig, RobotDescription, RobotModel, Trajectory,
};

/// The convention by which the base set is split into a1, a2, a3 per chain.
pub const SPLIT_CONVENTION: &str = "a3 of each chain kept at the robot description's value \
(a3 is not identifiable: a mass at the tip of a passive link is one at the end-effector); \
a1 = alpha + a3*l1/l2, a2 = beta + a3*l2/l1, end-effector mass = mu - sum(a3/(l1*l2))";

/// One chain's inertial parameters [kg·m²]; standard errors where fitted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ChainParameters {
    /// α = a1 − a3·l1/l2 (identifiable) [kg·m²].
    pub alpha_kg_m2: f64,
    /// Standard error of α [kg·m²] (fitted values only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_stderr_kg_m2: Option<f64>,
    /// β = a2 − a3·l2/l1 (identifiable; negative on this robot) [kg·m²].
    pub beta_kg_m2: f64,
    /// Standard error of β [kg·m²] (fitted values only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beta_stderr_kg_m2: Option<f64>,
    /// a1 (split by [`SPLIT_CONVENTION`] for fitted values) [kg·m²].
    pub a1_kg_m2: f64,
    /// a2 [kg·m²].
    pub a2_kg_m2: f64,
    /// a3 [kg·m²].
    pub a3_kg_m2: f64,
}

/// One active joint's friction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JointParameters {
    /// Coulomb level fc [N·m].
    pub coulomb_nm: f64,
    /// Standard error of fc [N·m] (fitted values only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coulomb_stderr_nm: Option<f64>,
    /// Viscous coefficient fv [N·m·s/rad].
    pub viscous_nm_s_per_rad: f64,
    /// Standard error of fv [N·m·s/rad] (fitted values only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub viscous_stderr_nm_s_per_rad: Option<f64>,
}

/// A whole parameter set: the fitted one, a description's (`nominal`) or a plant's (`true`).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ParameterSet {
    /// Per chain.
    pub chains: Vec<ChainParameters>,
    /// μ = mₑ + Σ a3ᵢ/(l1·l2) (identifiable) [kg].
    pub mu_kg: f64,
    /// Standard error of μ [kg] (fitted values only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu_stderr_kg: Option<f64>,
    /// The end-effector point mass mₑ [kg] (split by [`SPLIT_CONVENTION`] for fitted values).
    pub end_effector_mass_kg: f64,
    /// Per active joint.
    pub joints: Vec<JointParameters>,
}

impl ParameterSet {
    /// The parameters of `dynamics` with friction `coulomb_nm`, `viscous_nm_s_per_rad`.
    pub fn of_dynamics(
        dynamics: &Dynamics,
        coulomb_nm: [f64; 3],
        viscous_nm_s_per_rad: [f64; 3],
    ) -> Self {
        let m = &dynamics.mechanism;
        let mut mu = dynamics.end_effector_mass_kg;
        let chains = (0..3)
            .map(|i| {
                let c = dynamics.chains[i];
                let (l1, l2) = (m.active_link_m[i], m.passive_link_m[i]);
                mu += c.a3 / (l1 * l2);
                ChainParameters {
                    alpha_kg_m2: c.a1 - c.a3 * l1 / l2,
                    alpha_stderr_kg_m2: None,
                    beta_kg_m2: c.a2 - c.a3 * l2 / l1,
                    beta_stderr_kg_m2: None,
                    a1_kg_m2: c.a1,
                    a2_kg_m2: c.a2,
                    a3_kg_m2: c.a3,
                }
            })
            .collect();
        Self {
            chains,
            mu_kg: mu,
            mu_stderr_kg: None,
            end_effector_mass_kg: dynamics.end_effector_mass_kg,
            joints: (0..3)
                .map(|i| JointParameters {
                    coulomb_nm: coulomb_nm[i],
                    coulomb_stderr_nm: None,
                    viscous_nm_s_per_rad: viscous_nm_s_per_rad[i],
                    viscous_stderr_nm_s_per_rad: None,
                })
                .collect(),
        }
    }

    /// A robot description's own parameters (what its model cancels).
    pub fn of_description(robot: &RobotDescription) -> Self {
        let model = RobotModel::new(robot);
        Self::of_dynamics(
            &model.dynamics,
            model.friction.coulomb_nm,
            model.friction.viscous_nm_s_per_rad,
        )
    }

    /// A fit's parameters with their standard errors.
    pub fn of_fit(fit: &DynamicFit) -> Self {
        let b = &fit.base;
        let se = &fit.stderr;
        Self {
            chains: (0..3)
                .map(|i| ChainParameters {
                    alpha_kg_m2: b[alpha(i)],
                    alpha_stderr_kg_m2: Some(se[alpha(i)]),
                    beta_kg_m2: b[beta(i)],
                    beta_stderr_kg_m2: Some(se[beta(i)]),
                    a1_kg_m2: fit.chains[i].a1,
                    a2_kg_m2: fit.chains[i].a2,
                    a3_kg_m2: fit.chains[i].a3,
                })
                .collect(),
            mu_kg: b[MU],
            mu_stderr_kg: Some(se[MU]),
            end_effector_mass_kg: fit.end_effector_mass_kg,
            joints: (0..3)
                .map(|i| JointParameters {
                    coulomb_nm: b[coulomb(i)],
                    coulomb_stderr_nm: Some(se[coulomb(i)]),
                    viscous_nm_s_per_rad: b[viscous(i)],
                    viscous_stderr_nm_s_per_rad: Some(se[viscous(i)]),
                })
                .collect(),
        }
    }

    /// The 13 base values in [`BASE_NAMES`] order.
    pub fn base(&self) -> [f64; 13] {
        let mut out = [0.0; 13];
        for i in 0..3 {
            out[alpha(i)] = self.chains[i].alpha_kg_m2;
            out[beta(i)] = self.chains[i].beta_kg_m2;
            out[coulomb(i)] = self.joints[i].coulomb_nm;
            out[viscous(i)] = self.joints[i].viscous_nm_s_per_rad;
        }
        out[MU] = self.mu_kg;
        out
    }
}

/// What `trident identify --dynamics --json` prints and the dynamics job returns.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct DynamicsReport {
    /// The identified parameters.
    #[serde(flatten)]
    pub identified: ParameterSet,
    /// The identifiable base parameters (all 13 on an accepted fit; a fit that cannot
    /// determine one is refused, never reported as a number).
    pub identifiable: Vec<String>,
    /// Constraints of physical consistency active at the solution (names as
    /// `chain_1.a1_a2_ge_a3_squared`, `joint_2.coulomb_ge_0`, …).
    pub active_constraints: Vec<String>,
    /// Condition number of the column-scaled base regressor [-].
    pub condition_number: f64,
    /// RMS of the residual as joint torques [N·m].
    pub residual_rms_nm: f64,
    /// ‖predicted − measured‖/‖measured‖ of the held-out part's torques [-].
    pub validation_relative_rms: f64,
    /// Cycles in the fit (after decimation).
    pub samples: usize,
    /// Cycles held out for validation.
    pub validation_samples: usize,
    /// The torque delay that explained the data best [cycles].
    pub delay_cycles: usize,
    /// `plant:NAME`, the runs' paths, or `the robot (live)`.
    pub source: String,
    /// Length of the data [s].
    pub duration_s: f64,
    /// How a1, a2, a3 and mₑ were split from the base set.
    pub split_convention: String,
    /// What the split had to change, if anything.
    pub split_note: String,
    /// The description's own values (what the model cancelled until now).
    pub nominal: ParameterSet,
    /// A simulated plant's true values.
    #[serde(rename = "true", skip_serializing_if = "Option::is_none")]
    pub truth: Option<ParameterSet>,
}

/// Why no report.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// Bad input: a file, a recording of another robot, a non-finite row, too little
    /// excitation.
    #[error("{0}")]
    Input(String),
    /// The excitation or the simulated run failed.
    #[error("{0}")]
    Run(String),
}

/// Fit `recordings` for `robot` (its geometry; its own values are the prior and the nominal).
/// The one function the CLI, the API and the live job fit with.
pub fn fit_report(
    robot: &RobotDescription,
    recordings: &[Recording],
    source: String,
    truth: Option<ParameterSet>,
) -> Result<DynamicsReport, DynamicsError> {
    fit_report_keeping_rows(robot, recordings, source, truth, false).map(|(report, _)| report)
}

/// [`fit_report`], and with `keep_rows` the fit's stacked equations (13 base regressor columns,
/// then Sᵀτ̄) for an independent check of the solve.
pub fn fit_report_keeping_rows(
    robot: &RobotDescription,
    recordings: &[Recording],
    source: String,
    truth: Option<ParameterSet>,
    keep_rows: bool,
) -> Result<(DynamicsReport, Vec<[f64; 14]>), DynamicsError> {
    let model = RobotModel::new(robot);
    let pieces: Vec<Recording> = recordings.iter().flat_map(split_at_gaps).collect();
    let mut fit = fit_dynamics(
        &model.dynamics.mechanism,
        &pieces,
        &model.dynamics,
        &DynamicFitConfig {
            keep_rows,
            ..DynamicFitConfig::default()
        },
    )
    .map_err(|e| DynamicsError::Input(e.to_string()))?;
    let rows = std::mem::take(&mut fit.rows);
    let duration_s = recordings.iter().map(Recording::duration_s).sum();
    let report = DynamicsReport {
        identified: ParameterSet::of_fit(&fit),
        identifiable: BASE_NAMES.iter().map(|s| s.to_string()).collect(),
        active_constraints: fit.active_constraints.clone(),
        condition_number: fit.condition_number,
        residual_rms_nm: fit.residual_rms_nm,
        validation_relative_rms: fit.validation_relative_rms,
        samples: fit.samples,
        validation_samples: fit.validation_samples,
        delay_cycles: fit.delay_cycles,
        source,
        duration_s,
        split_convention: SPLIT_CONVENTION.into(),
        split_note: fit.split_note.clone(),
        nominal: ParameterSet::of_description(robot),
        truth,
    };
    Ok((report, rows))
}

/// The shortest stretch between two gaps worth fitting [cycles]: the filter's edges (about
/// 40 cycles at each end) would leave too little of a shorter one.
pub const MIN_STRETCH_CYCLES: usize = 250;

/// `recording` cut where a cycle is missing (a step more than 1.5 times the median step: a
/// sample the recorder lost, a cycle the loop skipped), so that no filter or difference crosses
/// a gap; stretches shorter than [`MIN_STRETCH_CYCLES`] are left out.
pub fn split_at_gaps(recording: &Recording) -> Vec<Recording> {
    let t = &recording.time_s;
    if t.len() < 3 {
        return vec![recording.clone()];
    }
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    let mut pieces = Vec::new();
    let mut start = 0;
    for k in 1..=t.len() {
        // The end, a long step or a non-finite time (a NaN step is not within) ends a stretch.
        let within = k < t.len() && t[k] - t[k - 1] <= 1.5 * median;
        if !within {
            if k - start >= MIN_STRETCH_CYCLES {
                let mut piece = Recording::default();
                for j in start..k {
                    piece.push(
                        recording.time_s[j],
                        recording.position_m[j],
                        recording.velocity_m_s[j],
                        recording.torque_nm[j],
                    );
                }
                pieces.push(piece);
            }
            start = k;
        }
    }
    if pieces.is_empty() {
        // Nothing long enough: let the fit say why.
        pieces.push(recording.clone());
    }
    pieces
}

/// The plant's true parameters on `robot` (friction: its Coulomb and viscous parts; a Stribeck
/// plant's breakaway excess has no place in the model).
pub fn plant_truth(plant: &PlantConfig, robot: &RobotDescription) -> Option<ParameterSet> {
    let dynamics = plant.true_dynamics(robot).ok()?;
    let (coulomb, viscous) = plant.true_friction(robot);
    Some(ParameterSet::of_dynamics(&dynamics, coulomb, viscous))
}

/// A plant identification: the excitation it ran and the report.
#[derive(Debug, Clone)]
pub struct PlantIdentification {
    /// The optimized excitation.
    pub excitation: Excitation,
    /// The fit.
    pub report: DynamicsReport,
}

/// Design the excitation for `robot`, run it on `plant` under NCT (the paper's parameters 1,
/// the description's model), and fit the run.
pub fn identify_on_plant(
    robot: &RobotDescription,
    plant: &PlantConfig,
    excitation: &ExcitationConfig,
) -> Result<PlantIdentification, DynamicsError> {
    let model = RobotModel::new(robot);
    let designed =
        design_excitation(&model, excitation).map_err(|e| DynamicsError::Run(e.to_string()))?;
    let trajectory = Trajectory::Fourier(designed.path);
    let run = trident_control::experiment::run(
        robot,
        plant,
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
        &trajectory,
        &trident_control::experiment::ExperimentConfig {
            extra_time_s: 0.1,
            ..trident_control::experiment::ExperimentConfig::default()
        },
    )
    .map_err(|e| DynamicsError::Run(format!("the excitation on plant `{}`: {e}", plant.name)))?;
    let recording = Recording::of_run(&run.samples);
    let report = fit_report(
        robot,
        std::slice::from_ref(&recording),
        format!("plant:{}", plant.name),
        plant_truth(plant, robot),
    )?;
    Ok(PlantIdentification {
        excitation: designed,
        report,
    })
}

/// `robot` with the identified values of `report`: each chain's a1, a2, a3, the end-effector
/// mass and per-joint friction, as TOML text with a header saying where the values came from
/// and how they were split. The `[inertia]` table stays: the physical prior that simulated
/// plants start from. The text is checked to load before it is returned.
pub fn identified_description(
    robot: &RobotDescription,
    report: &DynamicsReport,
) -> Result<String, String> {
    let mut out = robot.clone();
    for (i, chain) in out.chain.iter_mut().enumerate() {
        let c = &report.identified.chains[i];
        chain.a1_kg_m2 = Some(c.a1_kg_m2);
        chain.a2_kg_m2 = Some(c.a2_kg_m2);
        chain.a3_kg_m2 = Some(c.a3_kg_m2);
    }
    out.end_effector_mass_kg = Some(report.identified.end_effector_mass_kg);
    let joints = &report.identified.joints;
    out.friction.coulomb_nm =
        trident_control::robot::PerJoint::Each([0, 1, 2].map(|i| joints[i].coulomb_nm.max(0.0)));
    out.friction.viscous_nm_s_per_rad = trident_control::robot::PerJoint::Each(
        [0, 1, 2].map(|i| joints[i].viscous_nm_s_per_rad.max(0.0)),
    );
    if !out.name.ends_with("-identified") {
        out.name = format!("{}-identified", out.name);
    }
    let body = toml::to_string(&out).map_err(|e| e.to_string())?;
    RobotDescription::from_toml_str(&body)
        .map_err(|e| format!("the identified values do not make a valid description: {e}"))?;
    let mut text = String::new();
    text.push_str(&format!(
        "# Identified by `trident identify --dynamics` from {} ({} cycles fitted, {} held out;\n\
         # validation relative RMS {:.4}, condition number {:.1}, residual {:.4} N·m RMS).\n",
        report.source,
        report.samples,
        report.validation_samples,
        report.validation_relative_rms,
        report.condition_number,
        report.residual_rms_nm
    ));
    text.push_str(
        "# Measured: per chain alpha = a1 - a3*l1/l2 and beta = a2 - a3*l2/l1, mu = end-effector\n\
         # mass + sum(a3/(l1*l2)), and the friction. Assumed: each chain's a3 (not identifiable),\n\
         # kept at the prior description's value; a1, a2 and end_effector_mass_kg follow from it.\n",
    );
    if !report.split_note.is_empty() {
        text.push_str(&format!("# Split: {}\n", report.split_note));
    }
    text.push_str(
        "# The controllers use the chains' a1/a2/a3_kg_m2 and the top-level end_effector_mass_kg;\n\
         # [inertia] is the physical prior the simulated plants are built on.\n\n",
    );
    text.push_str(&body);
    Ok(text)
}

/// Write `text` to `path` whole or not at all (a temporary file beside it, synced, then a
/// rename; on failure the temporary file is removed and `path` is untouched).
pub fn write_whole(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    let name = path
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
    let tmp = path.with_file_name(format!(".{name}.{}.partial", std::process::id()));
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        std::io::Write::write_all(&mut file, text.as_bytes())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};

    /// A live excitation lost one sample (a 4 ms step at cycle 7677) and the fit refused the
    /// whole recording; now it is cut there and both stretches are fitted.
    #[test]
    fn regression_a_lost_sample_failed_the_live_dynamics_fit() {
        let mut r = Recording::default();
        for k in 0..1000 {
            if k == 600 {
                continue;
            }
            let t = k as f64 * 0.002;
            r.push(t, Vector2::new(t, 0.0), Vector2::zeros(), Vector3::zeros());
        }
        let pieces = split_at_gaps(&r);
        assert_eq!(
            pieces.iter().map(Recording::len).collect::<Vec<_>>(),
            [600, 399]
        );
        // A short stretch is left out.
        let mut short = Recording::default();
        for k in (0..1000).filter(|k| *k != 100) {
            let t = k as f64 * 0.002;
            short.push(t, Vector2::zeros(), Vector2::zeros(), Vector3::zeros());
        }
        assert_eq!(split_at_gaps(&short).len(), 1);
        assert_eq!(split_at_gaps(&short)[0].len(), 899);
    }
}
