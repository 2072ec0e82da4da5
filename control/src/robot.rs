//! The robot description: geometry, inertial parameters, friction and limits, loaded from TOML.
//!
//! A description is plain data ([`RobotDescription`]); [`RobotDescription::validate`] checks it
//! once, up front, and [`RobotModel::new`] turns it into the evaluated model that the per-cycle
//! code uses. Every error names the field that is wrong (`chain[1].active_link_m`, `home_m`, …).

use std::path::Path;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::dynamics::{BaseParameters, Dynamics, InertialParameters};
use crate::friction::JointFriction;
use crate::kinematics::{Mechanism, SingularityMargins};

/// One value for all three joints, or one per joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerJoint {
    /// The same value on every joint.
    All(f64),
    /// Joint 1, 2, 3.
    Each([f64; 3]),
}

impl PerJoint {
    /// The three values.
    pub fn values(&self) -> [f64; 3] {
        match *self {
            PerJoint::All(v) => [v; 3],
            PerJoint::Each(v) => v,
        }
    }
}

/// One RR chain: actuated joint at the base, passive joint, common end-effector joint, and
/// optionally its own base parameters (nct.md section 2), which the controllers' model then uses
/// instead of the shared `[inertia]` table (an identified robot whose chains differ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainDescription {
    /// Position of the actuated joint A [m].
    pub base_m: [f64; 2],
    /// Length of the active link A→B [m].
    pub active_link_m: f64,
    /// Length of the passive link B→O [m].
    pub passive_link_m: f64,
    /// Working mode σ (elbow sign) of the inverse kinematics: +1 or −1.
    pub working_mode: i8,
    /// a1 = I1 + m1·r1² + Jr + m2·l1² of this chain [kg·m²]; with `a2_kg_m2` and `a3_kg_m2`
    /// (all three or none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a1_kg_m2: Option<f64>,
    /// a2 = I2 + m2·r2² [kg·m²].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a2_kg_m2: Option<f64>,
    /// a3 = m2·l1·r2 [kg·m²].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a3_kg_m2: Option<f64>,
}

impl ChainDescription {
    /// This chain's own base parameters, where the description gives them.
    pub fn base_parameters(&self) -> Option<BaseParameters> {
        Some(BaseParameters {
            a1: self.a1_kg_m2?,
            a2: self.a2_kg_m2?,
            a3: self.a3_kg_m2?,
        })
    }
}

/// Physical inertial parameters, the same for every chain (the robot as designed). The model uses
/// them for every chain without base parameters of its own; simulated plants always start from
/// them (a plant's differences are physical: rotor, links, payload).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InertiaDescription {
    /// Mass of the active link m1 [kg].
    pub active_link_mass_kg: f64,
    /// Distance of the active link's centre of mass from A, r1 [m].
    pub active_link_com_m: f64,
    /// Centroidal moment of inertia of the active link I1 [kg·m²].
    pub active_link_inertia_kg_m2: f64,
    /// Mass of the passive link m2 [kg].
    pub passive_link_mass_kg: f64,
    /// Distance of the passive link's centre of mass from B, r2 [m].
    pub passive_link_com_m: f64,
    /// Centroidal moment of inertia of the passive link I2 [kg·m²].
    pub passive_link_inertia_kg_m2: f64,
    /// Gear ratio N (motor turns per joint turn) [-].
    pub gear_ratio: f64,
    /// Rotor (plus wave generator) inertia at the motor side [kg·m²]; reflected as N²·J.
    pub rotor_inertia_kg_m2: f64,
    /// Point mass at the end-effector joint O [kg] (may be zero).
    pub end_effector_mass_kg: f64,
}

/// Active-joint friction as the controller models it (Coulomb + viscous, smooth sign).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionDescription {
    /// Coulomb friction fc [N·m] (≥ 0).
    pub coulomb_nm: PerJoint,
    /// Viscous friction fv [N·m·s/rad] (≥ 0).
    pub viscous_nm_s_per_rad: PerJoint,
    /// Width ε of the smooth sign tanh(θ̇/ε) [rad/s] (> 0).
    pub sign_smoothing_rad_s: f64,
}

/// Limits and margins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsDescription {
    /// Actuator torque limit, symmetric [N·m].
    pub torque_nm: f64,
    /// Smallest allowed |sin θb| over the chains (serial-singularity margin) [-].
    pub min_sin_passive: f64,
    /// Smallest allowed σmin(U) (parallel-singularity margin) [-], at most √1.5.
    pub min_sigma_u: f64,
}

/// A whole robot description, as stored in `assets/robots/*.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    /// Human-readable name.
    pub name: String,
    /// Home (rest) position of the end-effector [m].
    pub home_m: [f64; 2],
    /// The three chains.
    pub chain: Vec<ChainDescription>,
    /// Point mass at the end-effector as the controllers' model has it [kg]; absent: the
    /// `[inertia]` table's. An identified description gives it with the chains' base parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_effector_mass_kg: Option<f64>,
    /// Physical inertial parameters; may be left out where every chain gives its own base
    /// parameters and `end_effector_mass_kg` is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inertia: Option<InertiaDescription>,
    /// Friction model used for compensation.
    pub friction: FrictionDescription,
    /// Limits and margins.
    pub limits: LimitsDescription,
}

/// Why a robot description was rejected.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The file could not be read.
    #[error("cannot read robot description {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, a missing key or a wrong type (the message names it).
    #[error("robot description: {0}")]
    Parse(String),
    /// A field holds a value outside its range.
    #[error("robot description: `{field}` {reason}")]
    Invalid {
        /// Path of the field, e.g. `chain[1].active_link_m`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> RobotError {
    RobotError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

fn positive(field: &str, value: f64) -> Result<(), RobotError> {
    if !value.is_finite() {
        Err(invalid(field, format!("must be finite, got {value}")))
    } else if value <= 0.0 {
        Err(invalid(field, format!("must be positive, got {value}")))
    } else {
        Ok(())
    }
}

fn non_negative(field: &str, value: f64) -> Result<(), RobotError> {
    if !value.is_finite() {
        Err(invalid(field, format!("must be finite, got {value}")))
    } else if value < 0.0 {
        Err(invalid(field, format!("must not be negative, got {value}")))
    } else {
        Ok(())
    }
}

impl RobotDescription {
    /// The description shipped in `assets/robots/default.toml`, embedded at build time.
    pub fn default_robot() -> Self {
        Self::from_toml_str(include_str!("../../assets/robots/default.toml"))
            .expect("the shipped robot description is valid")
    }

    /// Parse and validate a description from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, RobotError> {
        let description: Self =
            toml::from_str(text).map_err(|e| RobotError::Parse(e.to_string()))?;
        description.validate()?;
        Ok(description)
    }

    /// Read, parse and validate a description file.
    pub fn from_file(path: &Path) -> Result<Self, RobotError> {
        let text = std::fs::read_to_string(path).map_err(|source| RobotError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// Check every field; the first error names its field.
    pub fn validate(&self) -> Result<(), RobotError> {
        if self.chain.len() != 3 {
            return Err(invalid(
                "chain",
                format!("must list exactly 3 chains, got {}", self.chain.len()),
            ));
        }
        for (i, chain) in self.chain.iter().enumerate() {
            for (k, v) in chain.base_m.iter().enumerate() {
                if !v.is_finite() {
                    return Err(invalid(
                        format!("chain[{i}].base_m[{k}]"),
                        format!("must be finite, got {v}"),
                    ));
                }
            }
            positive(&format!("chain[{i}].active_link_m"), chain.active_link_m)?;
            positive(&format!("chain[{i}].passive_link_m"), chain.passive_link_m)?;
            if chain.working_mode != 1 && chain.working_mode != -1 {
                return Err(invalid(
                    format!("chain[{i}].working_mode"),
                    format!("must be +1 or -1, got {}", chain.working_mode),
                ));
            }
        }
        for (i, chain) in self.chain.iter().enumerate() {
            let given = [chain.a1_kg_m2, chain.a2_kg_m2, chain.a3_kg_m2];
            let count = given.iter().filter(|v| v.is_some()).count();
            if count == 0 {
                if self.inertia.is_none() {
                    return Err(invalid(
                        format!("chain[{i}]"),
                        "has no base parameters (a1_kg_m2, a2_kg_m2, a3_kg_m2) and there is no \
                         [inertia] table to take them from",
                    ));
                }
                continue;
            }
            if count < 3 {
                let missing = ["a1_kg_m2", "a2_kg_m2", "a3_kg_m2"]
                    .iter()
                    .zip(given)
                    .find(|(_, v)| v.is_none())
                    .map_or("", |(name, _)| name);
                return Err(invalid(
                    format!("chain[{i}].{missing}"),
                    "is missing: give a1_kg_m2, a2_kg_m2 and a3_kg_m2 together",
                ));
            }
            let p = chain.base_parameters().expect("all three given");
            positive(&format!("chain[{i}].a1_kg_m2"), p.a1)?;
            positive(&format!("chain[{i}].a2_kg_m2"), p.a2)?;
            non_negative(&format!("chain[{i}].a3_kg_m2"), p.a3)?;
            if p.a1 * p.a2 <= p.a3 * p.a3 {
                return Err(invalid(
                    format!("chain[{i}].a3_kg_m2"),
                    format!(
                        "{} leaves no real link: a1·a2 = {:.6} must exceed a3² = {:.6} (the chain's \
                         mass matrix must be positive definite)",
                        p.a3,
                        p.a1 * p.a2,
                        p.a3 * p.a3
                    ),
                ));
            }
        }
        match (self.end_effector_mass_kg, &self.inertia) {
            (Some(m), _) => non_negative("end_effector_mass_kg", m)?,
            (None, Some(_)) => {}
            (None, None) => {
                return Err(invalid(
                    "end_effector_mass_kg",
                    "is missing: without an [inertia] table the description must give it",
                ));
            }
        }
        if let Some(inertia) = &self.inertia {
            Self::validate_inertia(inertia)?;
        }
        self.validate_rest()
    }

    fn validate_inertia(inertia: &InertiaDescription) -> Result<(), RobotError> {
        positive("inertia.active_link_mass_kg", inertia.active_link_mass_kg)?;
        non_negative("inertia.active_link_com_m", inertia.active_link_com_m)?;
        non_negative(
            "inertia.active_link_inertia_kg_m2",
            inertia.active_link_inertia_kg_m2,
        )?;
        positive("inertia.passive_link_mass_kg", inertia.passive_link_mass_kg)?;
        non_negative("inertia.passive_link_com_m", inertia.passive_link_com_m)?;
        non_negative(
            "inertia.passive_link_inertia_kg_m2",
            inertia.passive_link_inertia_kg_m2,
        )?;
        positive("inertia.gear_ratio", inertia.gear_ratio)?;
        non_negative("inertia.rotor_inertia_kg_m2", inertia.rotor_inertia_kg_m2)?;
        non_negative("inertia.end_effector_mass_kg", inertia.end_effector_mass_kg)?;
        Ok(())
    }

    fn validate_rest(&self) -> Result<(), RobotError> {
        for (j, v) in self.friction.coulomb_nm.values().iter().enumerate() {
            non_negative(&format!("friction.coulomb_nm[{j}]"), *v)?;
        }
        for (j, v) in self
            .friction
            .viscous_nm_s_per_rad
            .values()
            .iter()
            .enumerate()
        {
            non_negative(&format!("friction.viscous_nm_s_per_rad[{j}]"), *v)?;
        }
        positive(
            "friction.sign_smoothing_rad_s",
            self.friction.sign_smoothing_rad_s,
        )?;
        positive("limits.torque_nm", self.limits.torque_nm)?;
        non_negative("limits.min_sin_passive", self.limits.min_sin_passive)?;
        if self.limits.min_sin_passive >= 1.0 {
            return Err(invalid("limits.min_sin_passive", "must be below 1"));
        }
        non_negative("limits.min_sigma_u", self.limits.min_sigma_u)?;
        if self.limits.min_sigma_u >= 1.5f64.sqrt() {
            return Err(invalid(
                "limits.min_sigma_u",
                "must be below sqrt(1.5) = 1.2247",
            ));
        }
        let mechanism = self.mechanism();
        if mechanism.find_workspace_point().is_none() {
            return Err(invalid(
                "chain",
                "the bases and link lengths leave no workspace: no point is reachable by all three chains",
            ));
        }
        for (k, v) in self.home_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(invalid(
                    format!("home_m[{k}]"),
                    format!("must be finite, got {v}"),
                ));
            }
        }
        let home = Vector2::from(self.home_m);
        if !mechanism.contains_with_margins(&home, &self.margins()) {
            return Err(invalid(
                "home_m",
                format!(
                    "({:.4}, {:.4}) m is outside the workspace or its singularity margins",
                    home.x, home.y
                ),
            ));
        }
        Ok(())
    }

    /// The geometry of the `[[chain]]` tables.
    pub fn mechanism(&self) -> Mechanism {
        let chain = |i: usize| self.chain[i];
        Mechanism {
            base_m: [0, 1, 2].map(|i| Vector2::from(chain(i).base_m)),
            active_link_m: [0, 1, 2].map(|i| chain(i).active_link_m),
            passive_link_m: [0, 1, 2].map(|i| chain(i).passive_link_m),
            working_mode: [0, 1, 2].map(|i| f64::from(chain(i).working_mode)),
        }
    }

    /// The singularity margins of `[limits]`.
    pub fn margins(&self) -> SingularityMargins {
        SingularityMargins {
            min_sin_passive: self.limits.min_sin_passive,
            sigma_min_u: self.limits.min_sigma_u,
        }
    }

    /// Physical inertial parameters of the chains (`None`: the description has no `[inertia]`).
    pub fn inertial_parameters(&self) -> Option<InertialParameters> {
        let i = self.inertia.as_ref()?;
        Some(InertialParameters {
            active_link_mass_kg: i.active_link_mass_kg,
            active_link_com_m: i.active_link_com_m,
            active_link_inertia_kg_m2: i.active_link_inertia_kg_m2,
            passive_link_mass_kg: i.passive_link_mass_kg,
            passive_link_com_m: i.passive_link_com_m,
            passive_link_inertia_kg_m2: i.passive_link_inertia_kg_m2,
            reflected_rotor_inertia_kg_m2: i.gear_ratio * i.gear_ratio * i.rotor_inertia_kg_m2,
        })
    }

    /// The base parameters the controllers' model uses per chain: the chain's own, else those of
    /// the `[inertia]` table (validation guarantees one of the two).
    pub fn base_parameters(&self) -> [BaseParameters; 3] {
        let physical = self.inertial_parameters();
        [0, 1, 2].map(|i| {
            let chain = &self.chain[i];
            chain.base_parameters().unwrap_or_else(|| {
                BaseParameters::from_physical(
                    &physical.expect("validated: a chain without base parameters has [inertia]"),
                    chain.active_link_m,
                )
            })
        })
    }

    /// The end-effector point mass of the controllers' model [kg].
    pub fn end_effector_mass_kg(&self) -> f64 {
        self.end_effector_mass_kg.unwrap_or_else(|| {
            self.inertia
                .as_ref()
                .map_or(0.0, |i| i.end_effector_mass_kg)
        })
    }

    /// Whether any chain gives its own base parameters (the model differs from `[inertia]`).
    pub fn has_chain_parameters(&self) -> bool {
        self.chain.iter().any(|c| c.base_parameters().is_some())
    }

    /// The friction model of `[friction]`.
    pub fn joint_friction(&self) -> JointFriction {
        JointFriction {
            coulomb_nm: self.friction.coulomb_nm.values(),
            viscous_nm_s_per_rad: self.friction.viscous_nm_s_per_rad.values(),
            sign_smoothing_rad_s: self.friction.sign_smoothing_rad_s,
        }
    }
}

/// The evaluated model the controllers use: kinematics, dynamics, friction and limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotModel {
    /// Dynamics (which holds the kinematics).
    pub dynamics: Dynamics,
    /// Friction compensation model.
    pub friction: JointFriction,
    /// Actuator torque limit [N·m].
    pub torque_limit_nm: f64,
    /// Singularity margins motions must keep.
    pub margins: SingularityMargins,
    /// Home position [m].
    pub home_m: Vector2<f64>,
}

impl RobotModel {
    /// Build the model from a validated description.
    pub fn new(description: &RobotDescription) -> Self {
        let mechanism = description.mechanism();
        Self {
            dynamics: Dynamics::new(
                mechanism,
                description.base_parameters(),
                description.end_effector_mass_kg(),
            ),
            friction: description.joint_friction(),
            torque_limit_nm: description.limits.torque_nm,
            margins: description.margins(),
            home_m: Vector2::from(description.home_m),
        }
    }

    /// The kinematics.
    pub fn mechanism(&self) -> &Mechanism {
        &self.dynamics.mechanism
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHIPPED: &str = include_str!("../../assets/robots/default.toml");

    #[test]
    fn shipped_description_is_valid_with_the_specs_base_parameters() {
        let description = RobotDescription::default_robot();
        let model = RobotModel::new(&description);
        let a = model.dynamics.chains[0];
        assert!((a.a1 - 0.1238).abs() < 1e-3, "a1 {}", a.a1);
        assert!((a.a2 - 0.0089).abs() < 1e-4, "a2 {}", a.a2);
        assert!((a.a3 - 0.0134).abs() < 1e-4, "a3 {}", a.a3);
    }

    fn expect_invalid(text: &str, field: &str) {
        match RobotDescription::from_toml_str(text) {
            Err(RobotError::Invalid { field: f, .. }) => assert_eq!(f, field),
            Err(RobotError::Parse(message)) => {
                assert!(message.contains(field), "{message} should name {field}")
            }
            other => panic!("expected an error naming {field}, got {other:?}"),
        }
    }

    #[test]
    fn unknown_key_is_named() {
        expect_invalid(
            &SHIPPED.replace("gear_ratio = 50.0", "gear_ratio = 50.0\ngear_ration = 3"),
            "gear_ration",
        );
    }

    #[test]
    fn non_positive_link_is_named() {
        let text = SHIPPED.replacen("active_link_m = 0.244", "active_link_m = -0.1", 1);
        expect_invalid(&text, "chain[0].active_link_m");
    }

    #[test]
    fn non_finite_value_is_named() {
        expect_invalid(
            &SHIPPED.replace("active_link_mass_kg = 0.8", "active_link_mass_kg = nan"),
            "inertia.active_link_mass_kg",
        );
        expect_invalid(
            &SHIPPED.replace("torque_nm = 30.0", "torque_nm = inf"),
            "limits.torque_nm",
        );
    }

    #[test]
    fn bad_working_mode_is_named() {
        expect_invalid(
            &SHIPPED.replacen("working_mode = 1", "working_mode = 0", 1),
            "chain[0].working_mode",
        );
    }

    #[test]
    fn bases_that_leave_no_workspace_are_rejected() {
        let text = SHIPPED.replace("base_m = [0.433, 0.5]", "base_m = [3.0, 3.0]");
        expect_invalid(&text, "chain");
    }

    #[test]
    fn home_outside_workspace_is_named() {
        expect_invalid(
            &SHIPPED.replace("home_m = [0.29, 0.25]", "home_m = [0.0, 0.0]"),
            "home_m",
        );
    }

    #[test]
    fn missing_key_is_named() {
        expect_invalid(
            &SHIPPED.replace("end_effector_mass_kg = 0.4", ""),
            "end_effector_mass_kg",
        );
    }

    /// The shipped description with its own base parameters on each chain.
    fn with_chain_parameters(a: [[f64; 3]; 3], tail: &str) -> String {
        let mut text = String::new();
        let mut k = 0;
        for line in SHIPPED.lines() {
            text.push_str(line);
            text.push('\n');
            if line.starts_with("working_mode") {
                let [a1, a2, a3] = a[k];
                text.push_str(&format!(
                    "a1_kg_m2 = {a1}\na2_kg_m2 = {a2}\na3_kg_m2 = {a3}\n"
                ));
                k += 1;
            }
        }
        format!("{tail}\n{text}")
    }

    #[test]
    fn chains_with_their_own_base_parameters_drive_the_model() {
        let a = [
            [0.15, 0.009, 0.013],
            [0.10, 0.008, 0.012],
            [0.13, 0.011, 0.016],
        ];
        let text = with_chain_parameters(a, "end_effector_mass_kg = 0.9");
        let d = RobotDescription::from_toml_str(&text).unwrap();
        let model = RobotModel::new(&d);
        for (i, [a1, a2, a3]) in a.iter().enumerate() {
            let c = model.dynamics.chains[i];
            assert_eq!((c.a1, c.a2, c.a3), (*a1, *a2, *a3));
        }
        assert_eq!(model.dynamics.end_effector_mass_kg, 0.9);
        // The [inertia] table stays the physical prior (what plants are built on).
        assert_eq!(d.inertia.unwrap().end_effector_mass_kg, 0.4);
        // Written back and read again, the same description.
        let again = RobotDescription::from_toml_str(&toml::to_string(&d).unwrap()).unwrap();
        assert_eq!(again, d);
    }

    #[test]
    fn without_an_inertia_table_every_chain_and_the_mass_must_be_given() {
        let a = [[0.15, 0.009, 0.013]; 3];
        let full = with_chain_parameters(a, "end_effector_mass_kg = 0.9");
        let start = full.find("[inertia]").unwrap();
        let end = full.find("[friction]").unwrap();
        let no_inertia = format!("{}{}", &full[..start], &full[end..]);
        let d = RobotDescription::from_toml_str(&no_inertia).unwrap();
        assert!(d.inertia.is_none());
        assert_eq!(RobotModel::new(&d).dynamics.chains[2].a1, 0.15);
        expect_invalid(
            &no_inertia.replace("end_effector_mass_kg = 0.9", ""),
            "end_effector_mass_kg",
        );
        expect_invalid(
            &no_inertia.replacen("a2_kg_m2 = 0.009\n", "", 1),
            "chain[0].a2_kg_m2",
        );
        let without_chain_1 = no_inertia.replacen(
            "a1_kg_m2 = 0.15\na2_kg_m2 = 0.009\na3_kg_m2 = 0.013\n",
            "",
            1,
        );
        expect_invalid(&without_chain_1, "chain[0]");
    }

    #[test]
    fn base_parameters_that_leave_no_real_link_are_refused() {
        // a1·a2 < a3²: no link has that mass matrix.
        let text = with_chain_parameters(
            [
                [0.15, 0.009, 0.013],
                [0.10, 0.001, 0.02],
                [0.13, 0.011, 0.016],
            ],
            "",
        );
        expect_invalid(&text, "chain[1].a3_kg_m2");
        let text = with_chain_parameters(
            [
                [0.15, 0.009, 0.013],
                [0.10, 0.008, 0.012],
                [-0.1, 0.011, 0.016],
            ],
            "",
        );
        expect_invalid(&text, "chain[2].a1_kg_m2");
    }

    #[test]
    fn per_joint_friction_values_are_accepted() {
        let text = SHIPPED.replace("coulomb_nm = 1.0", "coulomb_nm = [1.0, 1.1, 1.2]");
        let d = RobotDescription::from_toml_str(&text).unwrap();
        assert_eq!(d.joint_friction().coulomb_nm, [1.0, 1.1, 1.2]);
    }
}
