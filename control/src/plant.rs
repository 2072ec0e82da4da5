//! The simulated robot: the nominal model plus declared differences (shared/spec/robot.md).
//!
//! A plant is data ([`PlantConfig`], a TOML file in `assets/plants/`): inertia scales and a
//! payload, its own friction (Stribeck), an actuation delay, torque limits, encoder quantization
//! and seeded noise. [`Plant::step`] holds the commanded torque for one control period (zero-order
//! hold) and integrates the task-space dynamics with fixed RK4 sub-steps; [`Plant::read`] returns
//! what the encoders would. Deterministic for a given seed; allocation-free per step.

use std::path::Path;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::dynamics::{BaseParameters, Dynamics, Evaluation};
use crate::friction::{JointFriction, StribeckFriction};
use crate::kinematics::KinematicsError;
use crate::rng::SplitMix64;
use crate::robot::RobotDescription;

/// Longest actuation delay supported [control periods].
pub const MAX_DELAY_CYCLES: usize = 16;

/// Differences of the plant's inertia from the nominal model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantInertia {
    /// Factor on the rotor inertia [-].
    pub rotor_inertia_scale: f64,
    /// Factor on the active link's mass and inertia [-].
    pub active_link_scale: f64,
    /// Factor on the passive link's mass and inertia [-].
    pub passive_link_scale: f64,
    /// Extra mass at the end-effector [kg].
    pub payload_kg: f64,
}

impl Default for PlantInertia {
    fn default() -> Self {
        Self {
            rotor_inertia_scale: 1.0,
            active_link_scale: 1.0,
            passive_link_scale: 1.0,
            payload_kg: 0.0,
        }
    }
}

/// One chain's differences, on top of [`PlantInertia`]'s (the factors multiply).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantChain {
    /// Factor on this chain's rotor inertia [-].
    pub rotor_inertia_scale: f64,
    /// Factor on this chain's active link's mass and inertia [-].
    pub active_link_scale: f64,
    /// Factor on this chain's passive link's mass and inertia [-].
    pub passive_link_scale: f64,
}

impl Default for PlantChain {
    fn default() -> Self {
        Self {
            rotor_inertia_scale: 1.0,
            active_link_scale: 1.0,
            passive_link_scale: 1.0,
        }
    }
}

/// The plant's friction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum PlantFriction {
    /// Exactly the nominal model's (Coulomb + viscous, same smooth sign).
    #[default]
    Nominal,
    /// No friction.
    None,
    /// Coulomb + viscous with given values.
    CoulombViscous(JointFriction),
    /// Stribeck friction on every joint.
    Stribeck(StribeckFriction),
}

/// Actuation: delay and torque limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PlantActuation {
    /// Control periods between a command and its application [-].
    pub delay_cycles: usize,
    /// Torque the actuators can deliver, symmetric [N·m]; `None`: the robot's limit.
    pub torque_limit_nm: Option<f64>,
}

/// Encoders on the active joints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantEncoder {
    /// Counts per joint revolution; 0 means exact angles [-].
    pub counts_per_rev: u64,
    /// Standard deviation of the reading noise [counts] (or of 1 µrad units when exact).
    pub noise_counts: f64,
    /// Whether the drive also reports exact joint rates (else velocity must be estimated).
    pub joint_rate_feedback: bool,
}

impl Default for PlantEncoder {
    fn default() -> Self {
        Self {
            counts_per_rev: 0,
            noise_counts: 0.0,
            joint_rate_feedback: true,
        }
    }
}

/// A whole plant description, as stored in `assets/plants/*.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Name.
    pub name: String,
    /// What this plant is for.
    #[serde(default)]
    pub description: String,
    /// Inertia differences.
    #[serde(default)]
    pub inertia: PlantInertia,
    /// Per-chain differences (`[[chain]]` tables: none, or one per chain).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub chain: Vec<PlantChain>,
    /// Friction.
    #[serde(default)]
    pub friction: PlantFriction,
    /// Delay and limits.
    #[serde(default)]
    pub actuation: PlantActuation,
    /// Encoders.
    #[serde(default)]
    pub encoder: PlantEncoder,
    /// RK4 sub-step [s]; the control period is split into ⌈period/substep⌉ equal steps.
    #[serde(default = "default_substep")]
    pub substep_s: f64,
    /// Seed of the noise.
    #[serde(default)]
    pub seed: u64,
}

fn default_substep() -> f64 {
    1e-4
}

/// The presets shipped in `assets/plants/`, embedded at build time.
pub const PRESETS: [(&str, &str); 4] = [
    ("ideal", include_str!("../../assets/plants/ideal.toml")),
    (
        "frictionless",
        include_str!("../../assets/plants/frictionless.toml"),
    ),
    ("paper", include_str!("../../assets/plants/paper.toml")),
    (
        "asymmetric",
        include_str!("../../assets/plants/asymmetric.toml"),
    ),
];

/// Why a plant could not be built or stepped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// The file could not be read.
    #[error("cannot read plant {path}: {reason}")]
    Io {
        /// File.
        path: String,
        /// OS error.
        reason: String,
    },
    /// Not valid TOML, an unknown or missing key (named in the message).
    #[error("plant description: {0}")]
    Parse(String),
    /// No preset of that name and no such file.
    #[error("unknown plant `{0}`: give a file or one of ideal, frictionless, paper, asymmetric")]
    Unknown(String),
    /// A value out of range.
    #[error("plant description: `{field}` {reason}")]
    Invalid {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The simulated robot left its workspace or hit a singularity.
    #[error("at t = {t_s:.4} s the simulated robot left its workspace: {error}")]
    Kinematics {
        /// Time [s].
        t_s: f64,
        /// Why.
        error: KinematicsError,
    },
    /// The state became non-finite.
    #[error("at t = {t_s:.4} s the simulated state became non-finite")]
    NonFinite {
        /// Time [s].
        t_s: f64,
    },
}

fn invalid(field: &str, reason: String) -> PlantError {
    PlantError::Invalid {
        field: field.to_string(),
        reason,
    }
}

impl PlantConfig {
    /// Parse and validate TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, PlantError> {
        let config: Self = toml::from_str(text).map_err(|e| PlantError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// A shipped preset by name (`ideal`, `frictionless`, `paper`, `asymmetric`).
    pub fn preset(name: &str) -> Result<Self, PlantError> {
        let (_, text) = PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| PlantError::Unknown(name.to_string()))?;
        Self::from_toml_str(text)
    }

    /// A file if `name_or_path` is one, else a preset.
    pub fn load(name_or_path: &str) -> Result<Self, PlantError> {
        let path = Path::new(name_or_path);
        if path.is_file() {
            let text = std::fs::read_to_string(path).map_err(|e| PlantError::Io {
                path: name_or_path.to_string(),
                reason: e.to_string(),
            })?;
            Self::from_toml_str(&text)
        } else if name_or_path.contains(['/', '\\', '.']) {
            // A path, not a preset name: say the file is missing rather than "unknown plant".
            Err(PlantError::Io {
                path: name_or_path.to_string(),
                reason: "no such file (a plant is a TOML file or one of ideal, frictionless, \
                         paper, asymmetric)"
                    .into(),
            })
        } else {
            Self::preset(name_or_path)
        }
    }

    /// Check every value.
    pub fn validate(&self) -> Result<(), PlantError> {
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be finite and positive, got {v}"),
                ))
            }
        };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be finite and non-negative, got {v}"),
                ))
            }
        };
        positive(
            "inertia.rotor_inertia_scale",
            self.inertia.rotor_inertia_scale,
        )?;
        positive("inertia.active_link_scale", self.inertia.active_link_scale)?;
        positive(
            "inertia.passive_link_scale",
            self.inertia.passive_link_scale,
        )?;
        non_negative("inertia.payload_kg", self.inertia.payload_kg)?;
        if !self.chain.is_empty() && self.chain.len() != 3 {
            return Err(invalid(
                "chain",
                format!(
                    "must list no chain or all 3 chains, got {}",
                    self.chain.len()
                ),
            ));
        }
        for (i, c) in self.chain.iter().enumerate() {
            positive(
                &format!("chain[{i}].rotor_inertia_scale"),
                c.rotor_inertia_scale,
            )?;
            positive(
                &format!("chain[{i}].active_link_scale"),
                c.active_link_scale,
            )?;
            positive(
                &format!("chain[{i}].passive_link_scale"),
                c.passive_link_scale,
            )?;
        }
        match &self.friction {
            PlantFriction::Nominal | PlantFriction::None => {}
            PlantFriction::CoulombViscous(f) => {
                for i in 0..3 {
                    non_negative("friction.coulomb_nm", f.coulomb_nm[i])?;
                    non_negative("friction.viscous_nm_s_per_rad", f.viscous_nm_s_per_rad[i])?;
                }
                positive("friction.sign_smoothing_rad_s", f.sign_smoothing_rad_s)?;
            }
            PlantFriction::Stribeck(f) => {
                non_negative("friction.coulomb_nm", f.coulomb_nm)?;
                non_negative("friction.static_nm", f.static_nm)?;
                positive(
                    "friction.stribeck_velocity_rad_s",
                    f.stribeck_velocity_rad_s,
                )?;
                non_negative("friction.viscous_nm_s_per_rad", f.viscous_nm_s_per_rad)?;
                positive("friction.sign_smoothing_rad_s", f.sign_smoothing_rad_s)?;
            }
        }
        if self.actuation.delay_cycles > MAX_DELAY_CYCLES {
            return Err(invalid(
                "actuation.delay_cycles",
                format!(
                    "must be at most {MAX_DELAY_CYCLES}, got {}",
                    self.actuation.delay_cycles
                ),
            ));
        }
        if let Some(limit) = self.actuation.torque_limit_nm {
            positive("actuation.torque_limit_nm", limit)?;
        }
        non_negative("encoder.noise_counts", self.encoder.noise_counts)?;
        positive("substep_s", self.substep_s)?;
        Ok(())
    }
}

impl PlantConfig {
    /// The factors on chain `i`'s rotor, active link and passive link: the plant-wide ones
    /// times the chain's own.
    pub fn chain_scales(&self, i: usize) -> PlantChain {
        let own = self.chain.get(i).copied().unwrap_or_default();
        PlantChain {
            rotor_inertia_scale: self.inertia.rotor_inertia_scale * own.rotor_inertia_scale,
            active_link_scale: self.inertia.active_link_scale * own.active_link_scale,
            passive_link_scale: self.inertia.passive_link_scale * own.passive_link_scale,
        }
    }

    /// The plant's own Coulomb and viscous friction per joint on `robot` [N·m], [N·m·s/rad]
    /// (a Stribeck plant's: its Coulomb level and viscous part, the breakaway excess having no
    /// place in a Coulomb + viscous model).
    pub fn true_friction(&self, robot: &RobotDescription) -> ([f64; 3], [f64; 3]) {
        match self.friction {
            PlantFriction::Nominal => {
                let f = robot.joint_friction();
                (f.coulomb_nm, f.viscous_nm_s_per_rad)
            }
            PlantFriction::None => ([0.0; 3], [0.0; 3]),
            PlantFriction::CoulombViscous(f) => (f.coulomb_nm, f.viscous_nm_s_per_rad),
            PlantFriction::Stribeck(f) => ([f.coulomb_nm; 3], [f.viscous_nm_s_per_rad; 3]),
        }
    }

    /// The plant's own rigid-body dynamics on `robot`: built on the description's physical
    /// `[inertia]` table (the robot as designed, so a description whose chains carry identified
    /// base parameters still simulates the same robot), each chain scaled, the payload added to
    /// the end-effector. A description without `[inertia]` gives the chains' base parameters,
    /// which only a plant without inertia factors can use.
    pub fn true_dynamics(&self, robot: &RobotDescription) -> Result<Dynamics, PlantError> {
        let mechanism = robot.mechanism();
        let (chains, end_effector_mass_kg) = match robot.inertial_parameters() {
            Some(nominal) => {
                let chains = [0, 1, 2].map(|i| {
                    let k = self.chain_scales(i);
                    let mut p = nominal;
                    p.reflected_rotor_inertia_kg_m2 *= k.rotor_inertia_scale;
                    p.active_link_mass_kg *= k.active_link_scale;
                    p.active_link_inertia_kg_m2 *= k.active_link_scale;
                    p.passive_link_mass_kg *= k.passive_link_scale;
                    p.passive_link_inertia_kg_m2 *= k.passive_link_scale;
                    BaseParameters::from_physical(&p, mechanism.active_link_m[i])
                });
                let me = robot
                    .inertia
                    .as_ref()
                    .map_or(0.0, |i| i.end_effector_mass_kg);
                (chains, me)
            }
            None => {
                if (0..3).any(|i| self.chain_scales(i) != PlantChain::default()) {
                    return Err(invalid(
                        "inertia",
                        "rotor and link factors need the robot description's [inertia] table \
                         (this description gives only base parameters)"
                            .into(),
                    ));
                }
                (robot.base_parameters(), robot.end_effector_mass_kg())
            }
        };
        Ok(Dynamics::new(
            mechanism,
            chains,
            end_effector_mass_kg + self.inertia.payload_kg,
        ))
    }
}

/// What the drive reports each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EncoderReading {
    /// Plant time of the reading [s].
    pub time_s: f64,
    /// Active-joint angles, wrapped to (−π, π] like an absolute encoder [rad].
    pub angles_rad: Vector3<f64>,
    /// Exact joint rates when the plant reports them [rad/s].
    pub rates_rad_s: Option<Vector3<f64>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum FrictionModel {
    None,
    CoulombViscous(JointFriction),
    Stribeck(StribeckFriction),
}

impl FrictionModel {
    fn torque(&self, rates: &Vector3<f64>) -> Vector3<f64> {
        match self {
            Self::None => Vector3::zeros(),
            Self::CoulombViscous(f) => f.torque(rates),
            Self::Stribeck(f) => f.torque(rates),
        }
    }
}

/// A simulated robot, stepped once per control period.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plant {
    dynamics: Dynamics,
    friction: FrictionModel,
    period_s: f64,
    max_substep_s: f64,
    torque_limit_nm: f64,
    delay_cycles: usize,
    delay_line: [Vector3<f64>; MAX_DELAY_CYCLES],
    delay_head: usize,
    encoder: PlantEncoder,
    rng: SplitMix64,
    position_m: Vector2<f64>,
    velocity_m_s: Vector2<f64>,
    time_s: f64,
    applied_torque_nm: Vector3<f64>,
    external_force_n: Vector2<f64>,
    joint_brake: Option<(usize, f64)>,
    eval: Evaluation,
}

impl Plant {
    /// A plant of `robot` with differences `config`, stepped every `period_s`, at rest at `start_m`.
    pub fn new(
        robot: &RobotDescription,
        config: &PlantConfig,
        period_s: f64,
        start_m: Vector2<f64>,
    ) -> Result<Self, PlantError> {
        config.validate()?;
        if !period_s.is_finite() || period_s <= 0.0 {
            return Err(invalid(
                "period_s",
                format!("must be finite and positive, got {period_s}"),
            ));
        }
        let dynamics = config.true_dynamics(robot)?;
        let friction = match config.friction {
            PlantFriction::Nominal => FrictionModel::CoulombViscous(robot.joint_friction()),
            PlantFriction::None => FrictionModel::None,
            PlantFriction::CoulombViscous(f) => FrictionModel::CoulombViscous(f),
            PlantFriction::Stribeck(f) => FrictionModel::Stribeck(f),
        };
        let mut plant = Self {
            dynamics,
            friction,
            period_s,
            max_substep_s: config.substep_s,
            torque_limit_nm: config
                .actuation
                .torque_limit_nm
                .unwrap_or(robot.limits.torque_nm),
            delay_cycles: config.actuation.delay_cycles,
            delay_line: [Vector3::zeros(); MAX_DELAY_CYCLES],
            delay_head: 0,
            encoder: config.encoder,
            rng: SplitMix64::new(config.seed),
            position_m: start_m,
            velocity_m_s: Vector2::zeros(),
            time_s: 0.0,
            applied_torque_nm: Vector3::zeros(),
            external_force_n: Vector2::zeros(),
            joint_brake: None,
            eval: Evaluation::default(),
        };
        plant
            .dynamics
            .evaluate(&start_m, &Vector2::zeros(), &mut plant.eval)
            .map_err(|error| PlantError::Kinematics { t_s: 0.0, error })?;
        Ok(plant)
    }

    /// Put the end-effector back at rest at `position_m`, nothing in the torque delay line — a
    /// hand moving the arm back after it ran off (allocates nothing). Fails, leaving the plant
    /// as it was, where `position_m` is not a pose of the mechanism.
    pub fn place_at_rest(&mut self, position_m: Vector2<f64>) -> Result<(), PlantError> {
        let mut eval = self.eval;
        self.dynamics
            .evaluate(&position_m, &Vector2::zeros(), &mut eval)
            .map_err(|error| PlantError::Kinematics {
                t_s: self.time_s,
                error,
            })?;
        self.eval = eval;
        self.position_m = position_m;
        self.velocity_m_s = Vector2::zeros();
        self.cut_torque();
        self.delay_head = 0;
        Ok(())
    }

    /// Torque off at the power stage: what the delay line still held is dropped, so nothing
    /// commanded before applies any more (a drive that faults, or whose watchdog expired).
    pub fn cut_torque(&mut self) {
        self.delay_line = [Vector3::zeros(); MAX_DELAY_CYCLES];
        self.applied_torque_nm = Vector3::zeros();
    }

    /// Set the velocity (e.g. to start a coasting test) [m/s].
    pub fn set_velocity(&mut self, velocity_m_s: Vector2<f64>) {
        self.velocity_m_s = velocity_m_s;
    }

    /// An external force on the end-effector from now on [N].
    pub fn set_external_force(&mut self, force_n: Vector2<f64>) {
        self.external_force_n = force_n;
    }

    /// Block active joint `joint` (0-based) with a viscous brake of `damping_nm_s_per_rad`
    /// (a clamped or jammed actuator), or release it with `None`. It acts inside the RK4
    /// sub-steps, so even a stiff brake stays numerically stable.
    pub fn set_joint_brake(&mut self, brake: Option<(usize, f64)>) {
        self.joint_brake = brake.filter(|(joint, _)| *joint < 3);
    }

    /// True end-effector position [m].
    pub fn position_m(&self) -> Vector2<f64> {
        self.position_m
    }
    /// True end-effector velocity [m/s].
    pub fn velocity_m_s(&self) -> Vector2<f64> {
        self.velocity_m_s
    }
    /// Plant time [s].
    pub fn time_s(&self) -> f64 {
        self.time_s
    }
    /// The control period [s].
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
    /// The RK4 sub-steps per period.
    pub fn substeps(&self) -> usize {
        self.substeps_for(self.period_s)
    }

    /// Equal RK4 sub-steps for `duration_s`, none longer than the configured sub-step.
    fn substeps_for(&self, duration_s: f64) -> usize {
        // The tolerance keeps an exact multiple (2 ms / 0.1 ms) from rounding up to one more.
        ((duration_s / self.max_substep_s) - 1e-9).ceil().max(1.0) as usize
    }
    /// The torque applied during the last period, after delay and limits [N·m].
    pub fn applied_torque_nm(&self) -> Vector3<f64> {
        self.applied_torque_nm
    }
    /// The plant's own dynamics (not the controller's model).
    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    /// Kinetic energy ½ q̇ᵀMe q̇ at the current state [J].
    pub fn kinetic_energy_j(&mut self) -> Result<f64, PlantError> {
        let t_s = self.time_s;
        self.dynamics
            .evaluate(&self.position_m, &self.velocity_m_s, &mut self.eval)
            .map_err(|error| PlantError::Kinematics { t_s, error })?;
        Ok(self.eval.kinetic_energy(&self.velocity_m_s))
    }

    fn acceleration(
        &mut self,
        q: &Vector2<f64>,
        qd: &Vector2<f64>,
        torque: &Vector3<f64>,
    ) -> Result<Vector2<f64>, PlantError> {
        let t_s = self.time_s;
        self.dynamics
            .evaluate(q, qd, &mut self.eval)
            .map_err(|error| PlantError::Kinematics { t_s, error })?;
        let mut net = torque - self.friction.torque(&self.eval.active_rates_rad_s);
        if let Some((joint, damping)) = self.joint_brake {
            net[joint] -= damping * self.eval.active_rates_rad_s[joint];
        }
        Ok(self
            .dynamics
            .acceleration(&self.eval, qd, &net, &self.external_force_n))
    }

    /// Apply `command_nm` (after the delay and the torque limit) for one period.
    pub fn step(&mut self, command_nm: &Vector3<f64>) -> Result<(), PlantError> {
        self.step_for(command_nm, self.period_s)
    }

    /// Apply `command_nm` for `duration_s` instead of one period (a replay of recorded torques
    /// with their own timing); the delay still counts in calls, and no sub-step exceeds the
    /// configured one. A bad duration is refused before anything changes.
    pub fn step_for(
        &mut self,
        command_nm: &Vector3<f64>,
        duration_s: f64,
    ) -> Result<(), PlantError> {
        if !(duration_s > 0.0 && duration_s.is_finite()) {
            return Err(invalid(
                "duration_s",
                format!("must be finite and positive, got {duration_s}"),
            ));
        }
        let mut torque = if self.delay_cycles == 0 {
            *command_nm
        } else {
            let delayed = self.delay_line[self.delay_head];
            self.delay_line[self.delay_head] = *command_nm;
            self.delay_head = (self.delay_head + 1) % self.delay_cycles;
            delayed
        };
        if !torque.iter().all(|t| t.is_finite()) {
            // A non-finite command is not a physical torque: the drive would refuse it.
            torque = Vector3::zeros();
        }
        torque = torque.map(|t| t.clamp(-self.torque_limit_nm, self.torque_limit_nm));
        self.applied_torque_nm = torque;
        let substeps = self.substeps_for(duration_s);
        let h = duration_s / substeps as f64;
        for _ in 0..substeps {
            let (q, v) = (self.position_m, self.velocity_m_s);
            let a1 = self.acceleration(&q, &v, &torque)?;
            let (q2, v2) = (q + v * (h / 2.0), v + a1 * (h / 2.0));
            let a2 = self.acceleration(&q2, &v2, &torque)?;
            let (q3, v3) = (q + v2 * (h / 2.0), v + a2 * (h / 2.0));
            let a3 = self.acceleration(&q3, &v3, &torque)?;
            let (q4, v4) = (q + v3 * h, v + a3 * h);
            let a4 = self.acceleration(&q4, &v4, &torque)?;
            self.position_m = q + (v + 2.0 * v2 + 2.0 * v3 + v4) * (h / 6.0);
            self.velocity_m_s = v + (a1 + 2.0 * a2 + 2.0 * a3 + a4) * (h / 6.0);
            self.time_s += h;
        }
        if !self
            .position_m
            .iter()
            .chain(self.velocity_m_s.iter())
            .all(|v| v.is_finite())
        {
            return Err(PlantError::NonFinite { t_s: self.time_s });
        }
        Ok(())
    }

    /// What the encoders read now.
    pub fn read(&mut self) -> Result<EncoderReading, PlantError> {
        let t_s = self.time_s;
        // Angles and rates need only the kinematics, not the whole dynamics evaluation.
        let kinematics = |error| PlantError::Kinematics { t_s, error };
        let mechanism = &self.dynamics.mechanism;
        let poses = mechanism.poses(&self.position_m).map_err(kinematics)?;
        let rates = if self.encoder.joint_rate_feedback {
            Some(mechanism.velocity_map(&poses).map_err(kinematics)? * self.velocity_m_s)
        } else {
            None
        };
        let mut angles = Vector3::zeros();
        let resolution = if self.encoder.counts_per_rev > 0 {
            std::f64::consts::TAU / self.encoder.counts_per_rev as f64
        } else {
            1e-6
        };
        for i in 0..3 {
            let mut angle = poses[i].active_angle();
            if self.encoder.noise_counts > 0.0 {
                angle += self.encoder.noise_counts * resolution * self.rng.normal();
            }
            if self.encoder.counts_per_rev > 0 {
                angle = (angle / resolution).round() * resolution;
            }
            angles[i] = crate::kinematics::wrap_to_pi(angle);
        }
        Ok(EncoderReading {
            time_s: t_s,
            angles_rad: angles,
            rates_rad_s: rates,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default robot under `config`, stepped every 2 ms, at rest at the centre (0.29, 0.25).
    fn plant_at_centre(config: &PlantConfig) -> Plant {
        let robot = RobotDescription::default_robot();
        Plant::new(&robot, config, 0.002, Vector2::new(0.29, 0.25)).unwrap()
    }

    #[test]
    fn presets_load() {
        for (name, _) in PRESETS {
            let p = PlantConfig::preset(name).unwrap();
            assert_eq!(p.name, name);
        }
        assert!(matches!(
            PlantConfig::load("nonesuch"),
            Err(PlantError::Unknown(_))
        ));
    }

    #[test]
    fn unknown_plant_key_is_named() {
        let text = PRESETS[2].1.replace("payload_kg", "payload_kgs");
        let e = PlantConfig::from_toml_str(&text).unwrap_err();
        assert!(e.to_string().contains("payload_kgs"), "{e}");
    }

    /// The asymmetric plant's chains differ as its file says: chain 1's rotor +30 %, chain 2's
    /// −20 %, chain 3's passive link +25 %, 0.5 kg of payload.
    #[test]
    fn the_asymmetric_plant_differs_per_chain() {
        let robot = RobotDescription::default_robot();
        let nominal = crate::RobotModel::new(&robot).dynamics;
        let plant = PlantConfig::preset("asymmetric").unwrap();
        let truth = plant.true_dynamics(&robot).unwrap();
        let inertia = robot.inertia.unwrap();
        let jr = inertia.gear_ratio.powi(2) * inertia.rotor_inertia_kg_m2;
        let (n, t) = (nominal.chains, truth.chains);
        assert!((t[0].a1 - n[0].a1 - 0.3 * jr).abs() < 1e-12);
        assert!((t[1].a1 - n[1].a1 + 0.2 * jr).abs() < 1e-12);
        assert_eq!((t[0].a2, t[0].a3), (n[0].a2, n[0].a3));
        assert!((t[2].a2 - 1.25 * n[2].a2).abs() < 1e-12);
        assert!((t[2].a3 - 1.25 * n[2].a3).abs() < 1e-12);
        assert!((truth.end_effector_mass_kg - 0.9).abs() < 1e-12);
        let built = plant_at_centre(&plant);
        assert_eq!(built.dynamics().chains, truth.chains);
        // One [[chain]] table is neither none nor all three.
        let text = PRESETS[3]
            .1
            .replacen("[[chain]]\nrotor_inertia_scale = 0.8", "", 1);
        let e = PlantConfig::from_toml_str(&text).unwrap_err();
        assert!(e.to_string().contains("`chain`"), "{e}");
    }

    #[test]
    fn delay_holds_the_command_back() {
        let mut config = PlantConfig::preset("frictionless").unwrap();
        config.actuation.delay_cycles = 2;
        let mut plant = plant_at_centre(&config);
        let cmd = Vector3::new(1.0, 0.0, 0.0);
        plant.step(&cmd).unwrap();
        assert_eq!(plant.applied_torque_nm(), Vector3::zeros());
        plant.step(&Vector3::zeros()).unwrap();
        assert_eq!(plant.applied_torque_nm(), Vector3::zeros());
        plant.step(&Vector3::zeros()).unwrap();
        assert_eq!(plant.applied_torque_nm(), cmd);
    }

    #[test]
    fn a_braked_joint_barely_moves_under_a_push() {
        let config = PlantConfig::preset("frictionless").unwrap();
        let push = Vector3::new(5.0, 0.0, 0.0);
        let run = |brake| {
            let mut plant = plant_at_centre(&config);
            plant.set_joint_brake(brake);
            let before = plant.read().unwrap().angles_rad[0];
            for _ in 0..50 {
                plant.step(&push).unwrap();
            }
            (plant.read().unwrap().angles_rad[0] - before).abs()
        };
        let free = run(None);
        let braked = run(Some((0, 500.0)));
        assert!(free > 0.05, "free joint moved {free} rad");
        assert!(braked < free / 20.0, "braked {braked} vs free {free}");
    }

    #[test]
    fn quantization_rounds_to_counts() {
        let mut config = PlantConfig::preset("ideal").unwrap();
        config.encoder.counts_per_rev = 4096;
        let mut plant = plant_at_centre(&config);
        let r = plant.read().unwrap();
        let res = std::f64::consts::TAU / 4096.0;
        for a in r.angles_rad.iter() {
            assert!(((a / res) - (a / res).round()).abs() < 1e-6);
        }
    }
}
