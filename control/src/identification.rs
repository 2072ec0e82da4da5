//! Friction identification by least squares, from torques and motion recorded on the robot
//! (or a plant), using the model's rigid-body dynamics for everything but friction.
//!
//! The task-space model (nct.md section 2) is Sᵀ(τ − fa(θ̇)) = Me·q̈e + Ce·q̇e, with
//! fa,i = fc,i·sgn(θ̇i) + fv,i·θ̇i on each active joint. For every recorded cycle that is two
//! equations linear in the six unknowns (fc, fv per joint):
//!
//! ```text
//! Sᵀτ − Me·q̈e − Ce·q̇e = Σi S[i,:]ᵀ·(sgn(θ̇i)·fc,i + θ̇i·fv,i)
//! ```
//! The redundant actuation shows: one cycle cannot separate the joints (only Sᵀ of the joint
//! torques is seen), but S changes along a motion over the workspace and the stacked system has
//! full rank. Cycles are used only while every joint moves faster than
//! [`FitConfig::min_joint_rate_rad_s`] (a Stribeck plant's breakaway excess, which this model
//! does not have, decays as exp(−(θ̇/vs)²); below the threshold it would read as extra Coulomb
//! friction) and while the end-effector barely accelerates (an error in the model's inertia
//! then costs little). The fit reports standard errors from the residual and, per joint, the
//! RMS of the residual as the smallest joint torques that would explain it.

use nalgebra::{SMatrix, SVector, Vector2, Vector3};
use serde::Serialize;

use crate::dynamics::{Dynamics, Evaluation};
use crate::experiment::RunSample;
use crate::trajectory::{MotionLimits, Trajectory, TrajectoryError, WaypointPath};

/// One recorded cycle, as the fit needs it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotionSample {
    /// End-effector position [m].
    pub position_m: Vector2<f64>,
    /// End-effector velocity [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// End-effector acceleration [m/s²].
    pub acceleration_m_s2: Vector2<f64>,
    /// Torques applied to the joints in this cycle [N·m].
    pub torque_nm: Vector3<f64>,
}

/// Which cycles the fit uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Every joint at least this fast [rad/s].
    pub min_joint_rate_rad_s: f64,
    /// The end-effector's acceleration at most this [m/s²].
    pub max_acceleration_m_s2: f64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            min_joint_rate_rad_s: 0.1,
            max_acceleration_m_s2: 0.3,
        }
    }
}

/// One joint's fitted friction.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct JointFit {
    /// Coulomb level fc [N·m].
    pub coulomb_nm: f64,
    /// Viscous coefficient fv [N·m·s/rad].
    pub viscous_nm_s_per_rad: f64,
    /// Standard error of fc [N·m] (the 95 % interval is about ±2 of these).
    pub coulomb_std_nm: f64,
    /// Standard error of fv [N·m·s/rad].
    pub viscous_std_nm_s_per_rad: f64,
    /// RMS over the used cycles of the residual, as this joint's share of the smallest joint
    /// torques that explain it [N·m].
    pub residual_rms_nm: f64,
}

/// The whole fit.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct FrictionFit {
    /// Per active joint.
    pub joints: [JointFit; 3],
    /// Cycles used.
    pub samples_used: usize,
    /// Cycles offered.
    pub samples_total: usize,
    /// RMS of the task-space residual [N].
    pub residual_rms_n: f64,
}

/// Why no fit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentificationError {
    /// Too few usable cycles, or motion that does not separate the joints.
    #[error("the motion does not determine the friction: {0}")]
    Insufficient(String),
    /// The excitation could not be built or run.
    #[error("excitation: {0}")]
    Excitation(String),
}

type Normal = SMatrix<f64, 6, 6>;

/// Fit Coulomb and viscous friction per joint to `samples` through `dynamics`.
pub fn fit_friction(
    dynamics: &Dynamics,
    samples: &[MotionSample],
    config: &FitConfig,
) -> Result<FrictionFit, IdentificationError> {
    let mut eval = Evaluation::default();
    let mut rows: Vec<(SMatrix<f64, 2, 6>, Vector2<f64>, SMatrix<f64, 3, 2>)> = Vec::new();
    for s in samples {
        let a = s.acceleration_m_s2.norm();
        if a.is_nan() || a > config.max_acceleration_m_s2 {
            continue;
        }
        if dynamics
            .evaluate(&s.position_m, &s.velocity_m_s, &mut eval)
            .is_err()
        {
            continue;
        }
        let rates = eval.velocity_map * s.velocity_m_s;
        if rates
            .iter()
            .any(|r| r.is_nan() || r.abs() < config.min_joint_rate_rad_s)
        {
            continue;
        }
        let st = eval.velocity_map.transpose();
        let y = st * s.torque_nm - eval.mass * s.acceleration_m_s2 - eval.coriolis * s.velocity_m_s;
        let mut phi = SMatrix::<f64, 2, 6>::zeros();
        for i in 0..3 {
            let column = st.column(i);
            phi.set_column(i, &(column * rates[i].signum()));
            phi.set_column(3 + i, &(column * rates[i]));
        }
        if y.iter().all(|v| v.is_finite()) && phi.iter().all(|v| v.is_finite()) {
            rows.push((phi, y, eval.velocity_map));
        }
    }
    if rows.len() < 50 {
        return Err(IdentificationError::Insufficient(format!(
            "{} usable cycles (every joint faster than {} rad/s, acceleration below {} m/s²); need 50",
            rows.len(),
            config.min_joint_rate_rad_s,
            config.max_acceleration_m_s2
        )));
    }
    // Scale the columns so that Coulomb (≈1) and viscous (θ̇ up to ≈10) weigh alike.
    let mut ata = Normal::zeros();
    let mut aty = SVector::<f64, 6>::zeros();
    for (phi, y, _) in &rows {
        ata += phi.transpose() * phi;
        aty += phi.transpose() * y;
    }
    let scale = SVector::<f64, 6>::from_fn(|i, _| ata[(i, i)].sqrt().max(1e-12));
    let scaled = Normal::from_fn(|i, j| ata[(i, j)] / (scale[i] * scale[j]));
    let svd = scaled.svd(false, false);
    let condition = svd.singular_values.max() / svd.singular_values.min();
    if condition.is_nan() || condition >= 1e8 {
        return Err(IdentificationError::Insufficient(format!(
            "the joints' contributions cannot be told apart (condition number {condition:.1e}); move over more of the workspace"
        )));
    }
    let inverse_scaled = scaled
        .try_inverse()
        .ok_or_else(|| IdentificationError::Insufficient("singular normal equations".into()))?;
    let inverse = Normal::from_fn(|i, j| inverse_scaled[(i, j)] / (scale[i] * scale[j]));
    let theta = inverse * aty;
    let mut rss = 0.0;
    let mut joint_sq = Vector3::zeros();
    for (phi, y, s) in &rows {
        let r = y - phi * theta;
        rss += r.norm_squared();
        // The smallest joint torques with Sᵀτ = r: τ = S (SᵀS)⁻¹ r.
        if let Some(inv) = (s.transpose() * s).try_inverse() {
            let tau = s * inv * r;
            joint_sq += tau.component_mul(&tau);
        }
    }
    let n = rows.len();
    let sigma2 = rss / (2 * n - 6) as f64;
    let joints = [0, 1, 2].map(|i| JointFit {
        coulomb_nm: theta[i],
        viscous_nm_s_per_rad: theta[3 + i],
        coulomb_std_nm: (sigma2 * inverse[(i, i)]).sqrt(),
        viscous_std_nm_s_per_rad: (sigma2 * inverse[(3 + i, 3 + i)]).sqrt(),
        residual_rms_nm: (joint_sq[i] / n as f64).sqrt(),
    });
    Ok(FrictionFit {
        joints,
        samples_used: n,
        samples_total: samples.len(),
        residual_rms_n: (rss / n as f64).sqrt(),
    })
}

/// Motion samples from recorded cycles: velocity as estimated, acceleration by central
/// differences of it over ±`half_window` cycles, torque as commanded `delay_cycles` earlier
/// (the torque that acted during the cycle).
pub fn motion_samples(
    time_s: &[f64],
    position_m: &[Vector2<f64>],
    velocity_m_s: &[Vector2<f64>],
    torque_nm: &[Vector3<f64>],
    delay_cycles: usize,
    half_window: usize,
) -> Vec<MotionSample> {
    let n = time_s
        .len()
        .min(position_m.len())
        .min(velocity_m_s.len())
        .min(torque_nm.len());
    let h = half_window.max(1);
    (delay_cycles.max(h)..n.saturating_sub(h))
        .filter_map(|k| {
            let dt = time_s[k + h] - time_s[k - h];
            (dt > 0.0).then(|| MotionSample {
                position_m: position_m[k],
                velocity_m_s: velocity_m_s[k],
                acceleration_m_s2: (velocity_m_s[k + h] - velocity_m_s[k - h]) / dt,
                torque_nm: torque_nm[k - delay_cycles],
            })
        })
        .collect()
}

/// Cycles recorded in one continuous stretch (one excitation segment, one run).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// Time of each cycle [s].
    pub time_s: Vec<f64>,
    /// Estimated position [m].
    pub position_m: Vec<Vector2<f64>>,
    /// Estimated velocity [m/s].
    pub velocity_m_s: Vec<Vector2<f64>>,
    /// Commanded torque [N·m].
    pub torque_nm: Vec<Vector3<f64>>,
}

impl Recording {
    /// Add one cycle.
    pub fn push(&mut self, t_s: f64, p: Vector2<f64>, v: Vector2<f64>, tau: Vector3<f64>) {
        self.time_s.push(t_s);
        self.position_m.push(p);
        self.velocity_m_s.push(v);
        self.torque_nm.push(tau);
    }

    /// Cycles held.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// From its first cycle to its last [s] (0 when empty).
    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(first), Some(last)) => last - first,
            _ => 0.0,
        }
    }

    /// From an offline run (estimated position and velocity, commanded torque).
    pub fn of_run(samples: &[RunSample]) -> Self {
        let mut r = Self::default();
        for s in samples {
            r.push(
                s.t_s,
                s.estimate.position_m,
                s.estimate.velocity_m_s,
                s.torque_nm,
            );
        }
        r
    }
}

/// The fit over `recordings` with the torque delay (0 to `max_delay_cycles`) that explains the
/// data best; accelerations are differenced within each recording, never across two.
pub fn fit_recordings(
    dynamics: &Dynamics,
    recordings: &[Recording],
    max_delay_cycles: usize,
    config: &FitConfig,
) -> Result<(FrictionFit, usize), IdentificationError> {
    let mut best: Option<(FrictionFit, usize)> = None;
    let mut last_error = None;
    for delay in 0..=max_delay_cycles {
        let samples: Vec<MotionSample> = recordings
            .iter()
            .flat_map(|r| {
                motion_samples(
                    &r.time_s,
                    &r.position_m,
                    &r.velocity_m_s,
                    &r.torque_nm,
                    delay,
                    5,
                )
            })
            .collect();
        match fit_friction(dynamics, &samples, config) {
            Ok(fit) => {
                if best
                    .as_ref()
                    .is_none_or(|(b, _)| fit.residual_rms_n < b.residual_rms_n)
                {
                    best = Some((fit, delay));
                }
            }
            Err(e) => last_error = Some(e),
        }
    }
    best.ok_or_else(|| last_error.expect("at least one delay tried"))
}

/// The excitation: from `centre`, out and back along eight directions (both ways along four
/// lines through the centre), reaching `radius_m`, once per speed. Each speed is one waypoint
/// path (rest to rest at every waypoint), so the cruise phases give constant-speed cycles at
/// that speed in every direction.
pub fn excitation(
    centre_m: Vector2<f64>,
    radius_m: f64,
    speeds_m_s: &[f64],
    max_acceleration_m_s2: f64,
) -> Result<Vec<Trajectory>, IdentificationError> {
    speeds_m_s
        .iter()
        .map(|&speed| {
            let mut points = vec![centre_m];
            for k in 0..8 {
                let angle = std::f64::consts::TAU * k as f64 / 8.0 + 0.2;
                points.push(centre_m + radius_m * Vector2::new(angle.cos(), angle.sin()));
                points.push(centre_m);
            }
            let limits = MotionLimits {
                max_velocity: speed,
                max_acceleration: max_acceleration_m_s2,
                max_jerk: 50.0 * max_acceleration_m_s2,
            };
            WaypointPath::new(&points, &limits)
                .map(Trajectory::Waypoints)
                .map_err(|e: TrajectoryError| IdentificationError::Excitation(e.to_string()))
        })
        .collect()
}

/// How to run an identification on a plant.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyConfig {
    /// Centre of the excitation (none: the robot's home) [m].
    pub centre_m: Option<Vector2<f64>>,
    /// How far out each sweep goes [m].
    pub radius_m: f64,
    /// One sweep pattern per speed [m/s].
    pub speeds_m_s: Vec<f64>,
    /// Acceleration limit of the sweeps [m/s²].
    pub max_acceleration_m_s2: f64,
    /// Largest torque delay to consider [cycles].
    pub max_delay_cycles: usize,
    /// Which cycles the fit uses.
    pub fit: FitConfig,
    /// Control period [s].
    pub period_s: f64,
}

impl Default for IdentifyConfig {
    fn default() -> Self {
        Self {
            centre_m: None,
            radius_m: 0.06,
            speeds_m_s: vec![0.05, 0.1, 0.2, 0.35],
            max_acceleration_m_s2: 2.0,
            max_delay_cycles: 3,
            fit: FitConfig::default(),
            period_s: 0.002,
        }
    }
}

/// An identification's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Identification {
    /// The fit.
    pub fit: FrictionFit,
    /// The torque delay that explained the data best [cycles].
    pub delay_cycles: usize,
    /// Excitation time [s].
    pub duration_s: f64,
}

/// Run the excitation on `plant` under `controller` (offline, closed loop) and fit.
pub fn identify_on_plant(
    robot: &crate::RobotDescription,
    plant: &crate::PlantConfig,
    controller: crate::ControllerConfig,
    config: &IdentifyConfig,
) -> Result<Identification, IdentificationError> {
    let model = crate::RobotModel::new(robot);
    let centre = config.centre_m.unwrap_or(model.home_m);
    let experiment = crate::experiment::ExperimentConfig {
        period_s: config.period_s,
        extra_time_s: 0.1,
        ..crate::experiment::ExperimentConfig::default()
    };
    let mut runs = Vec::new();
    let limits = crate::trajectory::PathLimits::with_margins(model.margins);
    for trajectory in excitation(
        centre,
        config.radius_m,
        &config.speeds_m_s,
        config.max_acceleration_m_s2,
    )? {
        // Within the robot's reach and singularity margins, like any motion.
        crate::trajectory::validate(&trajectory, &model.dynamics.mechanism, &limits, None)
            .map_err(|e| IdentificationError::Excitation(e.to_string()))?;
        let run = crate::experiment::run(robot, plant, controller, &trajectory, &experiment)
            .map_err(|e| IdentificationError::Excitation(e.to_string()))?;
        runs.push(run);
    }
    let duration_s = runs
        .iter()
        .map(|r| r.samples.last().map_or(0.0, |s| s.t_s))
        .sum();
    let recordings: Vec<Recording> = runs.iter().map(|r| Recording::of_run(&r.samples)).collect();
    let (fit, delay_cycles) = fit_recordings(
        &model.dynamics,
        &recordings,
        config.max_delay_cycles,
        &config.fit,
    )?;
    Ok(Identification {
        fit,
        delay_cycles,
        duration_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{RobotDescription, RobotModel};

    /// Synthetic cycles from the model itself with known friction: the fit recovers it.
    #[test]
    fn the_fit_recovers_friction_from_exact_data() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let d = &model.dynamics;
        let (fc, fv) = ([1.2, 1.5, 0.9], [0.6, 0.8, 1.1]);
        let mut samples = Vec::new();
        let mut eval = Evaluation::default();
        for k in 0..2000 {
            let a = k as f64 * 0.013;
            let q = model.home_m + 0.05 * Vector2::new(a.cos(), (1.7 * a).sin());
            let v = 0.3 * Vector2::new((0.7 * a).cos(), (0.4 * a).sin() + 0.5);
            d.evaluate(&q, &v, &mut eval).unwrap();
            let rates = eval.velocity_map * v;
            let friction = Vector3::from_fn(|i, _| fc[i] * rates[i].signum() + fv[i] * rates[i]);
            // The minimum-norm torques for Ce v, plus friction (any internal force is invisible).
            let task = eval.coriolis * v;
            let tau = eval.distribute(&task) + friction + eval.internal_force_direction() * 0.3;
            samples.push(MotionSample {
                position_m: q,
                velocity_m_s: v,
                acceleration_m_s2: Vector2::zeros(),
                torque_nm: tau,
            });
        }
        let fit = fit_friction(d, &samples, &FitConfig::default()).unwrap();
        for i in 0..3 {
            assert!((fit.joints[i].coulomb_nm - fc[i]).abs() < 1e-6, "{fit:?}");
            assert!(
                (fit.joints[i].viscous_nm_s_per_rad - fv[i]).abs() < 1e-6,
                "{fit:?}"
            );
        }
        assert!(fit.residual_rms_n < 1e-6);
    }

    #[test]
    fn too_little_motion_is_refused_with_the_reason() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let still = vec![
            MotionSample {
                position_m: model.home_m,
                ..MotionSample::default()
            };
            500
        ];
        let e = fit_friction(&model.dynamics, &still, &FitConfig::default()).unwrap_err();
        assert!(e.to_string().contains("usable cycles"), "{e}");
    }
}
