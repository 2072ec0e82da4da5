//! An optimized excitation for identifying the base parameters: a rest-to-rest Fourier series
//! ([`FourierPath`]) whose stacked, column-scaled base regressor is as well conditioned as the
//! robot's limits allow (Swevers et al.).
//!
//! # Cost
//! Over one period sampled at [`COST_SAMPLES`] points, the base rows Y(x, ẋ, ẍ) of
//! [`regressor`](super::regressor) are stacked into W (2·100 × 13) and its columns scaled to unit
//! norm; the cost is the condition number σmax/σmin of that matrix (computed from the 13×13
//! information matrix WᵀW). The Coulomb columns take tanh(θ̇/[`COST_SIGN_SMOOTHING_RAD_S`])
//! instead of sgn θ̇, which keeps the cost smooth in the coefficients.
//!
//! # Constraints
//! Checked on a finer grid over one period (at least 200 points and 50 per harmonic): every
//! point inside the workspace with the model's singularity margins; |x − c| at most
//! `max_excursion_m`; speed at most `speed_share` of [`PathLimits::with_margins`]'s 2 m/s;
//! acceleration at most `max_acceleration_m_s2`; the nominal feed-forward torque
//! τ = (Sᵀ)⁺(Me·ẍ + Ce·ẋ) + fa(S·ẋ) within `torque_share` of the model's torque limit. The
//! result passes [`validate`] over its whole duration (every 1 ms) and the torque check every
//! 2 ms.
//!
//! # Optimizer
//! Deterministic for a seed ([`SplitMix64`]), no external crates. The 4K coefficients (a, b per
//! axis and harmonic) are projected onto the rest-to-rest subspace (Σ b_k = 0, Σ k·a_k = 0 per
//! axis) and then *repaired*: scaled down to the largest amplitude that meets the linear limits
//! (excursion, speed, acceleration: exact, they scale with the amplitude) and, by bisection, the
//! torque and workspace limits. Every candidate the search compares is therefore feasible. The
//! search is a random multi-start (a tenth of the budget) followed by a (1+1) evolution strategy
//! with the 1/5 success rule from the best starts in turn, restarting when its step collapses.
//! Repaired candidates replace the parent (the amplitude stays at the limits).

use nalgebra::{SMatrix, Vector2};
use serde::{Deserialize, Serialize};

use super::regressor::{BASE, RegressorRow, coulomb, regressor};
use crate::dynamics::Evaluation;
use crate::kinematics::{KinematicsError, Mechanism, SingularityMargins};
use crate::rng::SplitMix64;
use crate::robot::RobotModel;
use crate::trajectory::{
    FourierParameters, FourierPath, MAX_HARMONICS, MAX_PERIODS, PathLimits, Trajectory, validate,
};

/// Samples per period of the cost (the rows of the stacked regressor are twice this).
pub const COST_SAMPLES: usize = 100;

/// Width ε of the smooth sign tanh(θ̇/ε) of the cost's Coulomb columns [rad/s].
pub const COST_SIGN_SMOOTHING_RAD_S: f64 = 0.05;

/// The linear limits are met with this much to spare, for the peaks between the grid points.
const SAFETY: f64 = 0.99;
/// Bisection steps of the torque and workspace repair (amplitude to 2⁻⁷ of the linear bound).
const BISECTIONS: usize = 7;
/// Sampling of the final torque check [s].
const FINAL_TORQUE_STEP_S: f64 = 2e-3;
/// Shrink steps tried when the final check fails between grid points (1 % each).
const FINAL_ATTEMPTS: usize = 20;

/// What the excitation must respect and how hard to search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExcitationConfig {
    /// Centre of the motion, where it starts and ends at rest [m]; `None`: the robot's home.
    pub centre_m: Option<[f64; 2]>,
    /// Period T of the fundamental [s] (default 2 s: harmonics up to 2.5 Hz with 5 of them,
    /// well inside the controller's bandwidth and gentler than the paper's circle, 0.75 s a
    /// turn). The condition number hardly depends on it (about 8–9 from 1 s to 5 s), but the
    /// size of the inertial torques does: within the default 0.07 m a 5 s period moves at
    /// 0.2 m/s and 0.6 m/s², where friction dominates and β is determined about 6 times less
    /// precisely under the same torque noise than at 2 s (0.4 m/s, 3 m/s², 4 N·m).
    pub period_s: f64,
    /// Number of harmonics K [-], 2 to [`MAX_HARMONICS`] (default 5: 20 coefficients, enough to
    /// decorrelate the 13 columns; K = 1 cannot move rest to rest).
    pub harmonics: usize,
    /// Repetitions of the period in the trajectory [-] (default 10, so 20 s: averaging over
    /// periods cuts noise, and the first may be discarded as a transient).
    pub periods: usize,
    /// Largest distance from the centre [m] (default 0.07: the paper's circle has radius
    /// 0.06 m and the margins hold well beyond it around the home).
    pub max_excursion_m: f64,
    /// Fraction of the model's torque limit the nominal feed-forward torque may use [-], in
    /// (0, 1] (default 0.5: the other half is headroom for the feedback and model errors).
    pub torque_share: f64,
    /// Fraction of the largest speed of [`PathLimits::with_margins`] (2 m/s) [-], in (0, 1]
    /// (default 0.5, so 1 m/s: twice the paper's speed).
    pub speed_share: f64,
    /// Largest end-effector acceleration [m/s²] (default 10 m/s², the paper's line limit).
    pub max_acceleration_m_s2: f64,
    /// Largest condition number accepted [-] (default 1000); a design above it is an error that
    /// names the limit that held the amplitude back.
    pub max_condition_number: f64,
    /// Seed of the random starts and mutations [-] (default 1); the design is a pure function
    /// of the model and the config.
    pub seed: u64,
    /// Budget of the optimizer: candidate evaluations [-] (default 3000, well under a second in
    /// release; each costs one regressor stack and up to eight torque/workspace checks).
    pub evaluations: usize,
}

impl Default for ExcitationConfig {
    fn default() -> Self {
        Self {
            centre_m: None,
            period_s: 2.0,
            harmonics: 5,
            periods: 10,
            max_excursion_m: 0.07,
            torque_share: 0.5,
            speed_share: 0.5,
            max_acceleration_m_s2: 10.0,
            max_condition_number: 1000.0,
            seed: 1,
            evaluations: 3000,
        }
    }
}

/// A limit of the design.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExcitationLimit {
    /// `max_excursion_m`.
    Excursion,
    /// `speed_share` of the path speed limit.
    Speed,
    /// `max_acceleration_m_s2`.
    Acceleration,
    /// `torque_share` of the actuator torque limit.
    Torque,
    /// The workspace and its singularity margins.
    Workspace,
}

impl std::fmt::Display for ExcitationLimit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Excursion => "excursion (max_excursion_m)",
            Self::Speed => "speed (speed_share)",
            Self::Acceleration => "acceleration (max_acceleration_m_s2)",
            Self::Torque => "torque (torque_share)",
            Self::Workspace => "workspace and singularity margin",
        })
    }
}

/// A designed excitation and what it achieves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Excitation {
    /// The path, `periods` repetitions, at rest at the centre at both ends.
    pub path: FourierPath,
    /// Condition number of the column-scaled stacked base regressor over one period at
    /// [`COST_SAMPLES`] points [-] (see [`condition_number`]).
    pub condition_number: f64,
    /// Peak |τ|∞ of the nominal feed-forward torque, checked every 2 ms [N·m].
    pub peak_torque_nm: f64,
    /// Peak end-effector speed [m/s].
    pub peak_speed_m_s: f64,
    /// Peak end-effector acceleration magnitude [m/s²].
    pub peak_acceleration_m_s2: f64,
    /// Largest distance from the centre [m].
    pub peak_excursion_m: f64,
    /// Smallest |sin θb| met along the path [-].
    pub min_sin_passive: f64,
    /// Smallest σmin(U) met along the path [-].
    pub min_sigma_u: f64,
    /// The limit the design uses the largest share of (peak over limit; for the workspace,
    /// required over smallest margin): the one that holds its amplitude back.
    pub binding_limit: ExcitationLimit,
    /// Candidates evaluated [-].
    pub evaluations: usize,
}

/// Why no excitation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExcitationError {
    /// A config field is out of range.
    #[error("excitation config: `{field}` {reason}")]
    Invalid {
        /// The field, e.g. `max_excursion_m`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The limits leave no motion that identifies the parameters.
    #[error(
        "no excitation within the limits identifies the parameters: {}; the {limit} limit holds its amplitude back",
        describe_best(*condition_number, *max_condition_number)
    )]
    Infeasible {
        /// The limit that held the best candidate back.
        limit: ExcitationLimit,
        /// Its condition number [-] (infinite: no motion at all).
        condition_number: f64,
        /// The config's `max_condition_number` [-].
        max_condition_number: f64,
    },
    /// The design failed the final check on the fine grid even after shrinking.
    #[error("the designed excitation failed its final check: {0}")]
    Validation(String),
}

fn describe_best(condition_number: f64, max_condition_number: f64) -> String {
    if condition_number.is_finite() {
        format!(
            "the best found has condition number {condition_number:.3e} (at most {max_condition_number} accepted)"
        )
    } else {
        "no motion at all meets them".into()
    }
}

fn invalid(field: &str, reason: impl Into<String>) -> ExcitationError {
    ExcitationError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

/// The information matrix WᵀW [13×13] of the base regressor over one period of `path` at
/// `samples` points tₙ = n·T/samples, the Coulomb columns with the smooth sign
/// tanh(θ̇/[`COST_SIGN_SMOOTHING_RAD_S`]).
pub fn information_matrix(
    mechanism: &Mechanism,
    path: &FourierPath,
    samples: usize,
) -> Result<SMatrix<f64, BASE, BASE>, KinematicsError> {
    let mut info = SMatrix::<f64, BASE, BASE>::zeros();
    let mut row = RegressorRow::default();
    for n in 0..samples {
        let r = path.sample(path.period_s() * n as f64 / samples as f64);
        add_row(
            mechanism,
            &r.position_m,
            &r.velocity_m_s,
            &r.acceleration_m_s2,
            &mut row,
            &mut info,
        )?;
    }
    Ok(info)
}

fn add_row(
    mechanism: &Mechanism,
    q: &Vector2<f64>,
    qd: &Vector2<f64>,
    qdd: &Vector2<f64>,
    row: &mut RegressorRow,
    info: &mut SMatrix<f64, BASE, BASE>,
) -> Result<(), KinematicsError> {
    regressor(mechanism, q, qd, qdd, None, row)?;
    for i in 0..3 {
        let s = Vector2::new(row.velocity_map[(i, 0)], row.velocity_map[(i, 1)]);
        let sign = (row.joint_rates_rad_s[i] / COST_SIGN_SMOOTHING_RAD_S).tanh();
        row.base.set_column(coulomb(i), &(s * sign));
    }
    *info += row.base.transpose() * row.base;
    Ok(())
}

/// Condition number of the column-scaled matrix W whose information matrix is `information`
/// (WᵀW): √(λmax/λmin) of D·WᵀW·D, D = diag(1/‖wⱼ‖). Infinite when W is rank deficient.
pub fn condition_number(information: &SMatrix<f64, BASE, BASE>) -> f64 {
    let d = information.diagonal().map(f64::sqrt);
    if d.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return f64::INFINITY;
    }
    let scaled = SMatrix::<f64, BASE, BASE>::from_fn(|i, j| information[(i, j)] / (d[i] * d[j]));
    let eig = scaled.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if lo.is_nan() || lo <= 1e-14 * hi {
        return f64::INFINITY;
    }
    (hi / lo).sqrt()
}

/// The coefficients: a of harmonic k on axis j at 4k + j, b at 4k + 2 + j.
type Coefficients = [f64; 4 * MAX_HARMONICS];

/// Position offset x − c, velocity and acceleration at one grid point, at unit amplitude.
#[derive(Debug, Clone, Copy, Default)]
struct Kinematics {
    offset: Vector2<f64>,
    velocity: Vector2<f64>,
    acceleration: Vector2<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    coefficients: Coefficients,
    cost: f64,
    binding: ExcitationLimit,
}

struct Design<'a> {
    model: &'a RobotModel,
    centre: Vector2<f64>,
    harmonics: usize,
    omega: f64,
    /// cos ωkt, sin ωkt at each grid point.
    grid: Vec<([f64; MAX_HARMONICS], [f64; MAX_HARMONICS])>,
    cost_every: usize,
    max_excursion: f64,
    max_speed: f64,
    max_acceleration: f64,
    max_torque: f64,
    margins: SingularityMargins,
}

/// Project onto Σ b_k = 0 and Σ k·a_k = 0 per axis (orthogonally).
fn project(p: &mut Coefficients, harmonics: usize) {
    let kk: f64 = (1..=harmonics).map(|k| (k * k) as f64).sum();
    for axis in 0..2 {
        let b_mean = (0..harmonics).map(|k| p[4 * k + 2 + axis]).sum::<f64>() / harmonics as f64;
        let a_moment = (0..harmonics)
            .map(|k| (k + 1) as f64 * p[4 * k + axis])
            .sum::<f64>();
        for k in 0..harmonics {
            p[4 * k + 2 + axis] -= b_mean;
            p[4 * k + axis] -= a_moment / kk * (k + 1) as f64;
        }
    }
}

impl Design<'_> {
    fn kinematics(&self, p: &Coefficients, out: &mut [Kinematics]) {
        for (kin, (cos, sin)) in out.iter_mut().zip(&self.grid) {
            *kin = Kinematics::default();
            for k in 0..self.harmonics {
                let wk = self.omega * (k + 1) as f64;
                let a = Vector2::new(p[4 * k], p[4 * k + 1]);
                let b = Vector2::new(p[4 * k + 2], p[4 * k + 3]);
                kin.offset += (a * (1.0 - cos[k]) + b * sin[k]) / wk;
                kin.velocity += a * sin[k] + b * cos[k];
                kin.acceleration += (a * cos[k] - b * sin[k]) * wk;
            }
        }
    }

    /// The largest ratio of a linear limit at unit amplitude, and which.
    fn linear_ratio(&self, kin: &[Kinematics]) -> (f64, ExcitationLimit) {
        let (mut x, mut v, mut a) = (0.0f64, 0.0f64, 0.0f64);
        for k in kin {
            x = x.max(k.offset.norm());
            v = v.max(k.velocity.norm());
            a = a.max(k.acceleration.norm());
        }
        let ratios = [
            (x / self.max_excursion, ExcitationLimit::Excursion),
            (v / self.max_speed, ExcitationLimit::Speed),
            (a / self.max_acceleration, ExcitationLimit::Acceleration),
        ];
        ratios
            .into_iter()
            .fold((0.0, ExcitationLimit::Excursion), |best, r| {
                if r.0 > best.0 { r } else { best }
            })
    }

    /// Nominal torque and margins at amplitude `scale`: the peak |τ|∞, or the limit broken.
    fn nonlinear_check(&self, kin: &[Kinematics], scale: f64) -> Result<f64, ExcitationLimit> {
        let mut eval = Evaluation::default();
        let mut peak = 0.0f64;
        for k in kin {
            let q = self.centre + k.offset * scale;
            let (qd, qdd) = (k.velocity * scale, k.acceleration * scale);
            peak = peak.max(self.torque_at(&q, &qd, &qdd, &mut eval)?);
        }
        Ok(peak)
    }

    fn torque_at(
        &self,
        q: &Vector2<f64>,
        qd: &Vector2<f64>,
        qdd: &Vector2<f64>,
        eval: &mut Evaluation,
    ) -> Result<f64, ExcitationLimit> {
        let dynamics = &self.model.dynamics;
        dynamics
            .evaluate(q, qd, eval)
            .map_err(|_| ExcitationLimit::Workspace)?;
        if !dynamics
            .mechanism
            .margins(&eval.poses)
            .satisfies(&self.margins)
        {
            return Err(ExcitationLimit::Workspace);
        }
        let tau = eval.distribute(&(eval.mass * qdd + eval.coriolis * qd))
            + self.model.friction.torque(&eval.active_rates_rad_s);
        let peak = tau.amax();
        if peak.is_finite() && peak <= self.max_torque {
            Ok(peak)
        } else {
            Err(ExcitationLimit::Torque)
        }
    }

    fn cost(&self, kin: &[Kinematics], scale: f64) -> f64 {
        if scale <= 0.0 {
            return f64::INFINITY;
        }
        let mut info = SMatrix::<f64, BASE, BASE>::zeros();
        let mut row = RegressorRow::default();
        for k in kin.iter().step_by(self.cost_every) {
            let q = self.centre + k.offset * scale;
            let (qd, qdd) = (k.velocity * scale, k.acceleration * scale);
            if add_row(
                &self.model.dynamics.mechanism,
                &q,
                &qd,
                &qdd,
                &mut row,
                &mut info,
            )
            .is_err()
            {
                return f64::INFINITY;
            }
        }
        condition_number(&info)
    }

    /// Project, repair (scale down to feasibility) and cost `raw`.
    fn evaluate(&self, raw: &Coefficients, kin: &mut [Kinematics]) -> Candidate {
        let mut p = *raw;
        project(&mut p, self.harmonics);
        self.kinematics(&p, kin);
        let (ratio, mut binding) = self.linear_ratio(kin);
        let mut scale = if ratio > 0.0 {
            (SAFETY / ratio).min(1.0)
        } else {
            0.0
        };
        if scale > 0.0
            && let Err(limit) = self.nonlinear_check(kin, scale)
        {
            binding = limit;
            let (mut lo, mut hi) = (0.0, scale);
            for _ in 0..BISECTIONS {
                let mid = 0.5 * (lo + hi);
                match self.nonlinear_check(kin, mid) {
                    Ok(_) => lo = mid,
                    Err(limit) => {
                        hi = mid;
                        binding = limit;
                    }
                }
            }
            scale = lo;
        }
        let cost = self.cost(kin, scale);
        for v in &mut p {
            *v *= scale;
        }
        Candidate {
            coefficients: p,
            cost,
            binding,
        }
    }

    fn parameters(&self, p: &Coefficients, periods: usize, scale: f64) -> FourierParameters {
        let k = self.harmonics;
        FourierParameters {
            centre_m: self.centre.into(),
            period_s: std::f64::consts::TAU / self.omega,
            periods,
            a_m_s: (0..k)
                .map(|i| [p[4 * i] * scale, p[4 * i + 1] * scale])
                .collect(),
            b_m_s: (0..k)
                .map(|i| [p[4 * i + 2] * scale, p[4 * i + 3] * scale])
                .collect(),
        }
        .with_rest_at_start()
    }
}

fn check_config(
    model: &RobotModel,
    config: &ExcitationConfig,
) -> Result<Vector2<f64>, ExcitationError> {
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
    let share = |field: &str, v: f64| {
        if v > 0.0 && v <= 1.0 {
            Ok(())
        } else {
            Err(invalid(field, format!("must be in (0, 1], got {v}")))
        }
    };
    positive("period_s", config.period_s)?;
    if !(2..=MAX_HARMONICS).contains(&config.harmonics) {
        return Err(invalid(
            "harmonics",
            format!(
                "must be between 2 and {MAX_HARMONICS} (one harmonic cannot move rest to rest), got {}",
                config.harmonics
            ),
        ));
    }
    if !(1..=MAX_PERIODS).contains(&config.periods) {
        return Err(invalid(
            "periods",
            format!(
                "must be between 1 and {MAX_PERIODS}, got {}",
                config.periods
            ),
        ));
    }
    positive("max_excursion_m", config.max_excursion_m)?;
    share("torque_share", config.torque_share)?;
    share("speed_share", config.speed_share)?;
    positive("max_acceleration_m_s2", config.max_acceleration_m_s2)?;
    if config.max_condition_number.is_nan() || config.max_condition_number < 1.0 {
        return Err(invalid(
            "max_condition_number",
            format!("must be at least 1, got {}", config.max_condition_number),
        ));
    }
    if config.evaluations < 10 {
        return Err(invalid(
            "evaluations",
            format!("must be at least 10, got {}", config.evaluations),
        ));
    }
    let centre = Vector2::from(config.centre_m.unwrap_or(model.home_m.into()));
    if !model
        .dynamics
        .mechanism
        .contains_with_margins(&centre, &model.margins)
    {
        return Err(invalid(
            "centre_m",
            format!(
                "({:.4}, {:.4}) m is outside the workspace or its singularity margins",
                centre.x, centre.y
            ),
        ));
    }
    Ok(centre)
}

/// Design an excitation for `model` within `config`'s limits (see the module docs).
pub fn design_excitation(
    model: &RobotModel,
    config: &ExcitationConfig,
) -> Result<Excitation, ExcitationError> {
    let centre = check_config(model, config)?;
    let harmonics = config.harmonics;
    let omega = std::f64::consts::TAU / config.period_s;
    let every = 2.max(harmonics.div_ceil(2));
    let points = COST_SAMPLES * every;
    let grid = (0..points)
        .map(|n| {
            let t = config.period_s * n as f64 / points as f64;
            let (mut cos, mut sin) = ([0.0; MAX_HARMONICS], [0.0; MAX_HARMONICS]);
            for k in 0..harmonics {
                (sin[k], cos[k]) = (omega * (k + 1) as f64 * t).sin_cos();
            }
            (cos, sin)
        })
        .collect();
    let path_limits = PathLimits::with_margins(model.margins);
    let design = Design {
        model,
        centre,
        harmonics,
        omega,
        grid,
        cost_every: every,
        max_excursion: config.max_excursion_m,
        max_speed: config.speed_share * path_limits.max_speed_m_s,
        max_acceleration: config.max_acceleration_m_s2,
        max_torque: config.torque_share * model.torque_limit_nm,
        margins: model.margins,
    };
    let mut kin = vec![Kinematics::default(); points];
    let n = 4 * harmonics;
    let mut rng = SplitMix64::new(config.seed);
    let budget = config.evaluations;
    let mut evaluations = 0;

    // Random starts, far beyond the limits: the repair scales them onto the boundary.
    let mut starts: Vec<Candidate> = (0..(budget / 10).max(2))
        .map(|_| {
            let mut p = [0.0; 4 * MAX_HARMONICS];
            for v in &mut p[..n] {
                *v = rng.range(-1.0, 1.0) * design.max_speed;
            }
            evaluations += 1;
            design.evaluate(&p, &mut kin)
        })
        .collect();
    starts.sort_by(|a, b| a.cost.total_cmp(&b.cost));
    let mut best = starts[0];

    // (1+1)-ES with the 1/5 success rule from each start in turn.
    let rms = |p: &Coefficients| (p[..n].iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
    let mut next_start = 0;
    while evaluations < budget && next_start < starts.len() {
        let mut parent = starts[next_start];
        next_start += 1;
        let mut sigma = 0.3 * rms(&parent.coefficients);
        while evaluations < budget && sigma > 1e-3 * rms(&parent.coefficients) {
            let mut child = parent.coefficients;
            for v in &mut child[..n] {
                *v += sigma * rng.normal();
            }
            evaluations += 1;
            let candidate = design.evaluate(&child, &mut kin);
            if candidate.cost < parent.cost {
                parent = candidate;
                sigma *= (1.0f64 / 3.0).exp();
            } else {
                sigma *= (-1.0f64 / 12.0).exp();
            }
        }
        if parent.cost < best.cost {
            best = parent;
        }
    }

    if best.cost.is_nan() || best.cost > config.max_condition_number {
        return Err(ExcitationError::Infeasible {
            limit: best.binding,
            condition_number: best.cost,
            max_condition_number: config.max_condition_number,
        });
    }

    // The final check on the fine grids; shrink a little if a peak fell between grid points.
    let limits = PathLimits {
        max_speed_m_s: design.max_speed,
        max_acceleration_m_s2: design.max_acceleration,
        ..path_limits
    };
    let mut last_error = String::new();
    let mut scale = 1.0;
    for _ in 0..FINAL_ATTEMPTS {
        let parameters = design.parameters(&best.coefficients, config.periods, scale);
        scale *= 0.99;
        let path = FourierPath::new(&parameters)
            .map_err(|e| ExcitationError::Validation(e.to_string()))?;
        let trajectory = Trajectory::Fourier(path);
        let summary = match validate(
            &trajectory,
            &model.dynamics.mechanism,
            &limits,
            Some(&centre),
        ) {
            Ok(s) => s,
            Err(e) => {
                last_error = e.to_string();
                continue;
            }
        };
        let steps = (path.period_s() / FINAL_TORQUE_STEP_S).ceil() as usize;
        let mut eval = Evaluation::default();
        let (mut peak_torque, mut peak_excursion) = (0.0f64, 0.0f64);
        let mut failed = None;
        for k in 0..=steps {
            let t = (k as f64 * FINAL_TORQUE_STEP_S).min(path.period_s());
            let r = path.sample(t);
            peak_excursion = peak_excursion.max((r.position_m - centre).norm());
            match design.torque_at(
                &r.position_m,
                &r.velocity_m_s,
                &r.acceleration_m_s2,
                &mut eval,
            ) {
                Ok(tau) => peak_torque = peak_torque.max(tau),
                Err(limit) => {
                    failed = Some(format!("the {limit} limit is broken at t = {t:.3} s"));
                    break;
                }
            }
        }
        if peak_excursion > config.max_excursion_m {
            failed = Some(format!(
                "the excursion {peak_excursion:.4} m exceeds {:.4} m",
                config.max_excursion_m
            ));
        }
        if let Some(reason) = failed {
            last_error = reason;
            continue;
        }
        let info = information_matrix(&model.dynamics.mechanism, &path, COST_SAMPLES)
            .map_err(|e| ExcitationError::Validation(e.to_string()))?;
        let m = &summary.worst_margins;
        let usage = [
            (
                peak_excursion / design.max_excursion,
                ExcitationLimit::Excursion,
            ),
            (
                summary.peak_speed_m_s / design.max_speed,
                ExcitationLimit::Speed,
            ),
            (
                summary.peak_acceleration_m_s2 / design.max_acceleration,
                ExcitationLimit::Acceleration,
            ),
            (peak_torque / design.max_torque, ExcitationLimit::Torque),
            (
                (model.margins.min_sin_passive / m.min_sin_passive)
                    .max(model.margins.sigma_min_u / m.sigma_min_u),
                ExcitationLimit::Workspace,
            ),
        ];
        let binding_limit = usage
            .into_iter()
            .fold((f64::NEG_INFINITY, best.binding), |b, u| {
                if u.0 > b.0 { u } else { b }
            })
            .1;
        return Ok(Excitation {
            path,
            condition_number: condition_number(&info),
            peak_torque_nm: peak_torque,
            peak_speed_m_s: summary.peak_speed_m_s,
            peak_acceleration_m_s2: summary.peak_acceleration_m_s2,
            peak_excursion_m: peak_excursion,
            min_sin_passive: summary.worst_margins.min_sin_passive,
            min_sigma_u: summary.worst_margins.sigma_min_u,
            binding_limit,
            evaluations,
        });
    }
    Err(ExcitationError::Validation(last_error))
}

/// [`design_excitation`] as a [`Trajectory::Fourier`], ready to load.
pub fn excitation_trajectory(
    model: &RobotModel,
    config: &ExcitationConfig,
) -> Result<Trajectory, ExcitationError> {
    design_excitation(model, config).map(|e| Trajectory::Fourier(e.path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::RobotDescription;

    fn model() -> RobotModel {
        RobotModel::new(&RobotDescription::default_robot())
    }

    /// A small budget for the debug test build.
    fn quick() -> ExcitationConfig {
        ExcitationConfig {
            evaluations: 400,
            ..ExcitationConfig::default()
        }
    }

    /// A hand-written multi-sine: x on harmonics 1 and 2 (b), y on harmonics 1 and 3 (a),
    /// scaled to a given peak excursion.
    fn multi_sine(centre: Vector2<f64>, period_s: f64, excursion_m: f64) -> FourierPath {
        let p = |s: f64| FourierParameters {
            centre_m: centre.into(),
            period_s,
            periods: 1,
            a_m_s: vec![[0.0, 3.0 * s], [0.0, 0.0], [0.0, -s]],
            b_m_s: vec![[s, 0.0], [-s, 0.0], [0.0, 0.0]],
        };
        let unit = FourierPath::new(&p(1.0)).unwrap();
        let peak = (0..1000)
            .map(|n| (unit.sample(period_s * n as f64 / 1000.0).position_m - centre).norm())
            .fold(0.0, f64::max);
        FourierPath::new(&p(excursion_m / peak)).unwrap()
    }

    #[test]
    fn the_design_is_feasible_well_conditioned_and_full_rank() {
        let model = model();
        let config = quick();
        let start = std::time::Instant::now();
        let e = design_excitation(&model, &config).unwrap();
        let elapsed = start.elapsed();
        let naive = multi_sine(model.home_m, config.period_s, e.peak_excursion_m);
        let naive_info = information_matrix(model.mechanism(), &naive, COST_SAMPLES).unwrap();
        let naive_cond = condition_number(&naive_info);
        println!(
            "designed: cond {:.2}, torque {:.2} N·m, speed {:.3} m/s, acc {:.2} m/s², excursion {:.4} m, sin {:.3}, σU {:.3}, binding {:?}, {} evaluations in {elapsed:?}; naive multi-sine of the same excursion: cond {naive_cond:.2}",
            e.condition_number,
            e.peak_torque_nm,
            e.peak_speed_m_s,
            e.peak_acceleration_m_s2,
            e.peak_excursion_m,
            e.min_sin_passive,
            e.min_sigma_u,
            e.binding_limit,
            e.evaluations,
        );
        // Feasible: validation with the robot's margins and the config's limits passes.
        let limits = PathLimits {
            max_speed_m_s: config.speed_share * 2.0,
            max_acceleration_m_s2: config.max_acceleration_m_s2,
            ..PathLimits::with_margins(model.margins)
        };
        let trajectory = Trajectory::Fourier(e.path);
        validate(&trajectory, model.mechanism(), &limits, Some(&model.home_m)).unwrap();
        assert!(e.peak_torque_nm <= config.torque_share * model.torque_limit_nm);
        assert!(e.peak_excursion_m <= config.max_excursion_m);
        assert!((trajectory.duration_s() - 20.0).abs() < 1e-12);
        assert!((trajectory.end_m() - model.home_m).norm() < 1e-12);
        // Well conditioned, and better than the hand-written multi-sine.
        assert!(e.condition_number < 50.0, "{}", e.condition_number);
        assert!(e.condition_number < naive_cond, "{naive_cond}");
        // Full rank 13, also with the plain sign in the Coulomb columns.
        let mut w = nalgebra::DMatrix::<f64>::zeros(2 * 500, BASE);
        let mut row = RegressorRow::default();
        for n in 0..500 {
            let r = e.path.sample(config.period_s * n as f64 / 500.0);
            let (q, qd, qdd) = (r.position_m, r.velocity_m_s, r.acceleration_m_s2);
            regressor(model.mechanism(), &q, &qd, &qdd, None, &mut row).unwrap();
            w.view_mut((2 * n, 0), (2, BASE)).copy_from(&row.base);
        }
        for mut c in w.column_iter_mut() {
            let norm = c.norm();
            c /= norm;
        }
        let sv = w.singular_values();
        let (lo, hi) = (sv.min(), sv.max());
        println!("plain sign: scaled singular values {lo:.4} .. {hi:.4}");
        assert!(lo > 1e-3 * hi, "{sv}");
    }

    #[test]
    fn the_design_is_deterministic_for_a_seed() {
        let model = model();
        let config = ExcitationConfig {
            evaluations: 120,
            ..ExcitationConfig::default()
        };
        let a = design_excitation(&model, &config).unwrap();
        let b = design_excitation(&model, &config).unwrap();
        assert_eq!(a, b);
        let c = design_excitation(&model, &ExcitationConfig { seed: 2, ..config }).unwrap();
        assert_ne!(a.path, c.path);
    }

    #[test]
    fn limits_that_cannot_be_met_are_named() {
        let model = model();
        let e = design_excitation(
            &model,
            &ExcitationConfig {
                torque_share: 0.001,
                evaluations: 60,
                ..ExcitationConfig::default()
            },
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                ExcitationError::Infeasible {
                    limit: ExcitationLimit::Torque,
                    ..
                }
            ),
            "{e}"
        );
        println!("{e}");
        assert!(e.to_string().contains("torque"), "{e}");
        for (config, field) in [
            (
                ExcitationConfig {
                    max_excursion_m: 0.0,
                    ..quick()
                },
                "max_excursion_m",
            ),
            (
                ExcitationConfig {
                    harmonics: 1,
                    ..quick()
                },
                "harmonics",
            ),
            (
                ExcitationConfig {
                    speed_share: 1.5,
                    ..quick()
                },
                "speed_share",
            ),
            (
                ExcitationConfig {
                    centre_m: Some([0.0, 0.0]),
                    ..quick()
                },
                "centre_m",
            ),
        ] {
            match design_excitation(&model, &config).unwrap_err() {
                ExcitationError::Invalid { field: f, .. } => assert_eq!(f, field),
                e => panic!("{field}: {e}"),
            }
        }
    }

    #[test]
    fn the_excitation_round_trips_through_its_parameters() {
        let model = model();
        let e = design_excitation(
            &model,
            &ExcitationConfig {
                evaluations: 60,
                ..ExcitationConfig::default()
            },
        )
        .unwrap();
        let text = toml::to_string(&e.path.parameters()).unwrap();
        let back: FourierParameters = toml::from_str(&text).unwrap();
        assert_eq!(FourierPath::new(&back).unwrap(), e.path);
        let Trajectory::Fourier(p) = excitation_trajectory(
            &model,
            &ExcitationConfig {
                evaluations: 60,
                ..ExcitationConfig::default()
            },
        )
        .unwrap() else {
            panic!("not a Fourier path")
        };
        assert_eq!(p, e.path);
    }
}
