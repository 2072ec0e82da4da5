//! The inertial and friction base parameters by physically consistent least squares, with
//! their confidence.
//!
//! # The fit
//! [`fit_dynamics`] turns each recording into samples ([`super::filter`]), and stacks per
//! sample the two rows of the base regressor Y (13 columns, [`super::regressor`]) and
//! y = Sᵀτ̄. The last [`DynamicFitConfig::validation_share`] of every recording is held out.
//! For every torque delay 0..=[`DynamicFitConfig::max_delay_cycles`] the same rows are used
//! (only y changes); the delay whose unconstrained least-squares residual is smallest wins.
//!
//! **Identifiability.** The columns of Y are scaled to unit norm (the parameters have
//! different units) and the singular values σ of the scaled matrix computed. A direction with
//! σ ≤ [`DynamicFitConfig::rank_tolerance`]·σmax, or σ < σmax/[`DynamicFitConfig::max_condition_number`],
//! is not excited: the fit is refused with [`FitError::Unidentifiable`], naming the parameters
//! with a component above 0.3 in those right-singular vectors (at least the largest one of
//! each). A combination that is not excited is never reported as a number. Before scaling, a
//! column whose contribution at a typical magnitude of its parameter (from the prior for the
//! inertial ones, 1 N·m or 1 N·m·s/rad for friction) is below 10⁻⁶ of ‖y‖, or below an RMS
//! of 10⁻⁹ N per equation, is taken as zero (e.g. μ's column ẍ on a constant-velocity
//! motion, round-off only): unit scaling would otherwise blow round-off up to a full column.
//!
//! **Physical consistency.** The base parameters alone do not say whether real links exist;
//! with the a3ᵢ as three more unknowns (16 in all) they must satisfy:
//!
//! | name | constraint |
//! | --- | --- |
//! | `chain_i.a3_ge_0` | a3ᵢ ≥ 0 |
//! | `chain_i.a1_ge_0`, `chain_i.a2_ge_0` | a1ᵢ = αᵢ + a3ᵢ·l1/l2 ≥ 0, a2ᵢ = βᵢ + a3ᵢ·l2/l1 ≥ 0 |
//! | `chain_i.a1_a2_ge_a3_squared` | a1ᵢ·a2ᵢ ≥ a3ᵢ²: the cone ‖(2a3ᵢ, a1ᵢ − a2ᵢ)‖ ≤ a1ᵢ + a2ᵢ |
//! | `end_effector_mass_ge_0` | mₑ = μ − Σ a3ᵢ/(l1ᵢl2ᵢ) ≥ 0 |
//! | `joint_i.coulomb_ge_0`, `joint_i.viscous_ge_0` | fcᵢ ≥ 0, fvᵢ ≥ 0 |
//!
//! (i = 1, 2, 3; a1ᵢ·a2ᵢ ≥ a3ᵢ² holds for every real link pair: a1 ≥ m2·l1², a2 ≥ m2·r2²,
//! a3 = m2·l1·r2.) The constrained problem min ½‖Y·θ − y‖² over them is a second-order cone
//! program, solved by Clarabel on scaled variables (θ̂ⱼ = θⱼ·‖Yⱼ‖/‖y‖; the objective written
//! as ½‖Ỹ(θ̂ − θ̂ᵤ)‖², equal up to a constant, so that a feasible unconstrained solution θ̂ᵤ is
//! exactly the optimum). A solver that does not report `Solved` is an error, never a silent
//! fallback. A constraint is **active** when its slack at the constrained optimum, in those
//! scaled units (the constraint's value divided by the parameter scale ‖y‖/‖Yⱼ‖ of its first
//! parameter; for the cone, a1 + a2 − ‖(2a3, a1 − a2)‖ in units of α's scale), is at most
//! 10⁻⁶ (the solver's own tolerance is 10⁻¹⁰): the unconstrained solution violated it, or
//! lies exactly on it.
//!
//! **Confidence.** σ̂² = RSS/(2N − 13) of the unconstrained fit over the N fit samples,
//! cov = σ̂²(YᵀY)⁻¹, and the standard errors are the square roots of its diagonal. They assume
//! independent rows: filtered neighbours are correlated, which the default decimation (rows at
//! twice the cutoff) undoes; in the tests, with white noise, the errors normalized by them had
//! an RMS of about 1 at decimation 10 but 1.5 at decimation 4 (optimistic by about
//! √(2·cutoff·row spacing)⁻¹ when rows are denser). The residual of the reported (constrained)
//! parameters, r = Sᵀτ̄ − Yθ per sample, is mapped to the smallest joint torques that explain
//! it, S(SᵀS)⁻¹r, and its RMS over joints and samples reported in N·m. On the held-out part,
//! ‖Yθ − y‖/‖y‖ is reported.
//!
//! **A robot description** needs a1, a2, a3 per chain and mₑ, which the base parameters do
//! not fix (a point mass at O is a mass at any passive link's tip). [`split_base`] keeps each
//! a3ᵢ at the prior's value and derives the rest: a1ᵢ = αᵢ + a3ᵢ·l1/l2,
//! a2ᵢ = βᵢ + a3ᵢ·l2/l1, mₑ = μ − Σ a3ᵢ/(l1ᵢl2ᵢ). Since a1a2 − a3² = αβ + a3(α·l2/l1 + β·l1/l2)
//! (the a3² cancels), every constraint is linear in a3: each chain's feasible a3 is an
//! interval, and mₑ ≥ 0 bounds their weighted sum. A prior outside that set is moved to the
//! nearest feasible point (least squares in a3), and [`DynamicFit::split_note`] says so.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, Matrix2, Matrix3x2, SMatrix, SVector};
use serde::Serialize;

use crate::dynamics::{BaseParameters, Dynamics};
use crate::identification::Recording;
use crate::inertial::filter::{FilterConfig, Prepared};
use crate::inertial::regressor::{
    BASE, BASE_NAMES, MU, RegressorRow, alpha, base_of_full, beta, coulomb, full_parameters,
    regressor, viscous,
};
use crate::kinematics::Mechanism;

/// Fewest fit samples (after decimation and the reversal window) a fit accepts.
pub const MIN_SAMPLES: usize = 50;
/// A right-singular vector's component above this names its parameter as unidentifiable.
const NAMED_COMPONENT: f64 = 0.3;
/// A column contributing less than this share of ‖y‖ at its parameter's typical magnitude is
/// not excited.
const EXCITATION_FLOOR: f64 = 1e-6;
/// A column whose contribution at its parameter's typical magnitude is below this RMS force
/// per equation [N] is not excited, whatever the torques (a robot at rest has y ≈ 0 too).
const ABSOLUTE_FLOOR_N: f64 = 1e-9;
/// Slack (scaled units) at or below which a constraint is active.
const ACTIVE_SLACK: f64 = 1e-6;
/// Clarabel's gap and feasibility tolerances.
const SOLVER_TOLERANCE: f64 = 1e-10;

/// How the inertial fit runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicFitConfig {
    /// From recordings to samples.
    pub filter: FilterConfig,
    /// Largest torque delay tried [cycles]: 0..=this.
    pub max_delay_cycles: usize,
    /// Share of each recording, at its end, held out for validation [-], in [0, 1).
    pub validation_share: f64,
    /// A singular value of the column-scaled base regressor at or below this times the
    /// largest marks an unidentifiable direction [-] (numerical rank).
    pub rank_tolerance: f64,
    /// Largest condition number σmax/σmin of the column-scaled base regressor accepted [-];
    /// above it the excitation is too poor and the fit is refused.
    pub max_condition_number: f64,
    /// Keep the stacked rows of the fit in [`DynamicFit::rows`] (for an independent check of the
    /// solve; off by default).
    pub keep_rows: bool,
}

impl Default for DynamicFitConfig {
    /// 3 cycles of delay, a quarter held out, rank tolerance 10⁻⁶ and at most a condition
    /// number of 10³ (the tests' 20 s multi-sine gives about 20; a condition number of 10³
    /// already multiplies the relative noise of y by up to 10³ in the worst direction).
    fn default() -> Self {
        Self {
            filter: FilterConfig::default(),
            max_delay_cycles: 3,
            validation_share: 0.25,
            rank_tolerance: 1e-6,
            max_condition_number: 1e3,
            keep_rows: false,
        }
    }
}

/// The fit's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DynamicFit {
    /// Physically consistent base parameters [α1..3, β1..3 (kg·m²), μ (kg), fc1..3 (N·m),
    /// fv1..3 (N·m·s/rad)], in the order of [`BASE_NAMES`].
    pub base: [f64; BASE],
    /// Standard error of each unconstrained base parameter, same units.
    pub stderr: [f64; BASE],
    /// The unconstrained least-squares base parameters, same units.
    pub unconstrained: [f64; BASE],
    /// Names of the active consistency constraints (module docs), in a fixed order.
    pub active_constraints: Vec<String>,
    /// Condition number of the column-scaled base regressor [-].
    pub condition_number: f64,
    /// RMS over joints and fit samples of the residual as smallest joint torques [N·m].
    pub residual_rms_nm: f64,
    /// ‖Yθ − y‖/‖y‖ over the held-out samples [-] (NaN when none is held out).
    pub validation_relative_rms: f64,
    /// Samples in the fit part (two equations each).
    pub samples: usize,
    /// Samples held out.
    pub validation_samples: usize,
    /// The torque delay chosen [cycles].
    pub delay_cycles: usize,
    /// a1, a2, a3 per chain [kg·m²] (split convention: [`split_base`]).
    #[serde(serialize_with = "serialize_chains")]
    pub chains: [BaseParameters; 3],
    /// End-effector point mass of the split [kg].
    pub end_effector_mass_kg: f64,
    /// How the split chose the a3 (kept at the prior, or moved and why).
    pub split_note: String,
    /// With [`DynamicFitConfig::keep_rows`]: every equation of the fit part, its 13 base
    /// regressor columns and then y = Sᵀτ̄ at the chosen delay.
    #[serde(skip)]
    pub rows: Vec<[f64; BASE + 1]>,
}

fn serialize_chains<S: serde::Serializer>(
    chains: &[BaseParameters; 3],
    serializer: S,
) -> Result<S::Ok, S::Error> {
    #[derive(Serialize)]
    struct Chain {
        a1: f64,
        a2: f64,
        a3: f64,
    }
    serializer.collect_seq(chains.iter().map(|c| Chain {
        a1: c.a1,
        a2: c.a2,
        a3: c.a3,
    }))
}

/// Why no fit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// The motion does not excite these base parameters (or combinations of them).
    #[error(
        "too little excitation: {} cannot be identified (condition number {condition_number:.3e})",
        parameters.join(", ")
    )]
    Unidentifiable {
        /// Names from [`BASE_NAMES`] of the parameters in the directions that are lost.
        parameters: Vec<String>,
        /// σmax/σmin of the column-scaled base regressor (infinite when a column is zero).
        condition_number: f64,
    },
    /// A cycle holds a non-finite time, position or torque.
    #[error("recording {recording}, cycle {row}: a time, position or torque is not finite")]
    NonFinite {
        /// Index of the recording (0 from [`super::filter::dynamic_samples`]).
        recording: usize,
        /// 0-based cycle within the recording.
        row: usize,
    },
    /// Too few samples to fit.
    #[error("too few samples: {samples} usable, {needed} needed (record longer)")]
    TooShort {
        /// Samples available in the fit part.
        samples: usize,
        /// Samples needed.
        needed: usize,
    },
    /// The convex solver failed.
    #[error("the constrained fit failed: {0}")]
    Solver(String),
    /// A recorded position is out of reach or singular.
    #[error("recording {recording}, cycle {row}: {reason}")]
    Kinematics {
        /// Index of the recording.
        recording: usize,
        /// 0-based cycle within the recording.
        row: usize,
        /// The kinematic error.
        reason: String,
    },
    /// A recording's columns differ in length, or its time steps are not increasing and
    /// nearly uniform.
    #[error("recording {recording}: {reason}")]
    Malformed {
        /// Index of the recording.
        recording: usize,
        /// What is wrong.
        reason: String,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
}

impl FitError {
    /// The same error, naming recording `index`.
    fn in_recording(self, index: usize) -> Self {
        match self {
            FitError::NonFinite { row, .. } => FitError::NonFinite {
                recording: index,
                row,
            },
            FitError::Kinematics { row, reason, .. } => FitError::Kinematics {
                recording: index,
                row,
                reason,
            },
            FitError::Malformed { reason, .. } => FitError::Malformed {
                recording: index,
                reason,
            },
            other => other,
        }
    }
}

/// Stacked equations of one part (fit or validation).
#[derive(Debug, Default)]
struct Rows {
    /// Base regressor rows, two per sample.
    regressor: Vec<[f64; BASE]>,
    /// y = Sᵀτ̄ per equation, one vector per delay.
    rhs: Vec<Vec<f64>>,
    /// S per sample.
    maps: Vec<Matrix3x2<f64>>,
}

impl Rows {
    fn new(delays: usize, capacity: usize) -> Self {
        Self {
            regressor: Vec::with_capacity(2 * capacity),
            rhs: (0..delays)
                .map(|_| Vec::with_capacity(2 * capacity))
                .collect(),
            maps: Vec::with_capacity(capacity),
        }
    }

    fn samples(&self) -> usize {
        self.maps.len()
    }

    /// Σ ‖(S(SᵀS)⁻¹ r)‖² and Σ ‖r‖², Σ ‖y‖² over the samples, for parameters `theta` and the
    /// right-hand side of delay `d`.
    fn residual(&self, theta: &[f64; BASE], d: usize) -> (f64, f64, f64) {
        let (mut joint_sq, mut rss, mut yy) = (0.0, 0.0, 0.0);
        for (s, map) in self.maps.iter().enumerate() {
            let mut r = nalgebra::Vector2::zeros();
            for e in 0..2 {
                let row = &self.regressor[2 * s + e];
                let predicted: f64 = row.iter().zip(theta).map(|(a, b)| a * b).sum();
                let y = self.rhs[d][2 * s + e];
                r[e] = y - predicted;
                yy += y * y;
            }
            rss += r.norm_squared();
            let sts: Matrix2<f64> = map.transpose() * map;
            if let Some(inv) = sts.try_inverse() {
                joint_sq += (map * (inv * r)).norm_squared();
            }
        }
        (joint_sq, rss, yy)
    }
}

/// The base parameters split into a robot description's a1, a2, a3 per chain and mₑ.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// a1, a2, a3 per chain [kg·m²].
    pub chains: [BaseParameters; 3],
    /// End-effector point mass [kg].
    pub end_effector_mass_kg: f64,
    /// Whether the prior's a3 were kept, and if not which moved and why.
    pub note: String,
}

/// Split `base` (in [`BASE_NAMES`] order) on `mechanism` keeping each a3ᵢ at
/// `prior.chains[i].a3` where that is feasible (module docs). Otherwise the a3 are moved to the
/// feasible point nearest the prior's (least squares over the three a3): each clipped to its
/// chain's interval, then, if mₑ would be negative, all lowered along their weights
/// 1/(l1ᵢl2ᵢ) until mₑ = 0. Base parameters that admit no feasible a3 at all (not the case for
/// a constrained fit's result, up to round-off) get the nearest bound and say so in the note.
pub fn split_base(mechanism: &Mechanism, base: &[f64; BASE], prior: &Dynamics) -> Split {
    let mut lo = [0.0_f64; 3];
    let mut hi = [f64::INFINITY; 3];
    let mut weight = [0.0; 3];
    let mut notes: Vec<String> = Vec::new();
    for i in 0..3 {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        let r = l1 / l2;
        let (a, b) = (base[alpha(i)], base[beta(i)]);
        weight[i] = 1.0 / (l1 * l2);
        // a1 = a + r·a3 ≥ 0, a2 = b + a3/r ≥ 0.
        lo[i] = lo[i].max(-a / r).max(-b * r);
        // a1·a2 − a3² = a·b + a3·(a/r + b·r) ≥ 0.
        let (c0, c1) = (a * b, a / r + b * r);
        if c1 > 0.0 {
            lo[i] = lo[i].max(-c0 / c1);
        } else if c1 < 0.0 {
            hi[i] = hi[i].min(-c0 / c1);
        } else if c0 < 0.0 {
            hi[i] = -1.0;
        }
    }
    let prior_a3 = [0, 1, 2].map(|i| prior.chains[i].a3);
    let reasons = |i: usize, a3: f64| -> Vec<&'static str> {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        let r = l1 / l2;
        let (a1, a2) = (base[alpha(i)] + a3 * r, base[beta(i)] + a3 / r);
        let mut v = Vec::new();
        if !a3.is_finite() {
            v.push("a3 not finite");
        }
        if a3 < 0.0 {
            v.push("a3 < 0");
        }
        if a1 < 0.0 {
            v.push("a1 < 0");
        }
        if a2 < 0.0 {
            v.push("a2 < 0");
        }
        if a1 * a2 < a3 * a3 {
            v.push("a1·a2 < a3²");
        }
        v
    };
    let mut a3 = [0.0; 3];
    for i in 0..3 {
        if lo[i] > hi[i] {
            a3[i] = if prior_a3[i] > hi[i] {
                hi[i].max(0.0)
            } else {
                lo[i]
            };
            notes.push(format!(
                "chain {}: no a3 makes a1, a2 ≥ 0 and a1·a2 ≥ a3² (interval [{:.6e}, {:.6e}]); a3 set to {:.6e}",
                i + 1,
                lo[i],
                hi[i],
                a3[i]
            ));
        } else if prior_a3[i].is_finite() {
            a3[i] = prior_a3[i].max(lo[i]).min(hi[i]);
        } else {
            a3[i] = lo[i];
        }
    }
    let clipped = a3;
    let mu = base[MU];
    let sum = |v: &[f64; 3]| -> f64 { (0..3).map(|i| weight[i] * v[i]).sum() };
    if sum(&a3) > mu {
        let min_sum = (0..3).map(|i| weight[i] * lo[i].min(hi[i])).sum::<f64>();
        if min_sum > mu {
            for i in 0..3 {
                a3[i] = lo[i].min(hi[i]);
            }
            notes.push(format!(
                "no a3 keeps the end-effector mass ≥ 0 (μ = {mu:.6e} kg); a3 at their lower bounds"
            ));
        } else {
            // a3ᵢ(λ) = max(a3ᵢ − λ·wᵢ, loᵢ): Σ wᵢ a3ᵢ(λ) falls with λ; find Σ = μ, from the
            // side where mₑ ≥ 0.
            let start = a3;
            let at = |lambda: f64| -> [f64; 3] {
                [0, 1, 2].map(|i| (start[i] - lambda * weight[i]).max(lo[i]))
            };
            let mut low = 0.0;
            let mut high = (0..3)
                .map(|i| (start[i] - lo[i]) / weight[i])
                .fold(0.0, f64::max);
            for _ in 0..200 {
                let mid = 0.5 * (low + high);
                if sum(&at(mid)) > mu {
                    low = mid;
                } else {
                    high = mid;
                }
            }
            a3 = at(high);
        }
    }
    for i in 0..3 {
        if a3[i] != prior_a3[i] {
            let mut why = reasons(i, prior_a3[i]);
            if a3[i] != clipped[i] {
                why.push("mₑ < 0");
            }
            notes.push(format!(
                "chain {}: a3 moved from the prior's {:.6e} to {:.6e} kg·m² (the prior gave {})",
                i + 1,
                prior_a3[i],
                a3[i],
                why.join(", ")
            ));
        }
    }
    let mut chains = [BaseParameters {
        a1: 0.0,
        a2: 0.0,
        a3: 0.0,
    }; 3];
    let mut me = mu;
    for i in 0..3 {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        chains[i] = BaseParameters {
            a1: base[alpha(i)] + a3[i] * l1 / l2,
            a2: base[beta(i)] + a3[i] * l2 / l1,
            a3: a3[i],
        };
        me -= weight[i] * a3[i];
    }
    let note = if notes.is_empty() {
        "a3 kept at the prior's value on every chain".to_string()
    } else {
        notes.join("; ")
    };
    Split {
        chains,
        end_effector_mass_kg: me,
        note,
    }
}

/// A named constraint row or cone of the program: `g·x` (per row) on the 16 scaled variables.
struct Constraint {
    name: String,
    rows: Vec<[f64; 16]>,
}

/// Fit the 13 base parameters to `recordings` on `mechanism`, physically consistent, with
/// the prior `prior` (its a3ᵢ for the split, its magnitudes for the excitation test). See the
/// module docs for every step.
pub fn fit_dynamics(
    mechanism: &Mechanism,
    recordings: &[Recording],
    prior: &Dynamics,
    config: &DynamicFitConfig,
) -> Result<DynamicFit, FitError> {
    check_config(config)?;
    let delays = config.max_delay_cycles + 1;
    let total: usize = recordings.iter().map(Recording::len).sum();
    let capacity = total / config.filter.decimation.max(1) + 1;
    let mut fit = Rows::new(delays, capacity);
    let mut validation = Rows::new(delays, capacity / 3 + 1);
    let mut prepared = Prepared::default();
    let mut row = RegressorRow::default();
    let mut candidates = 0;
    for (index, recording) in recordings.iter().enumerate() {
        prepared
            .process(
                recording,
                &config.filter,
                mechanism,
                config.max_delay_cycles,
                config.validation_share,
            )
            .map_err(|e| e.in_recording(index))?;
        candidates += prepared.candidates;
        for (n, &k) in prepared.kept.iter().enumerate() {
            let sample = prepared.sample(k, 0);
            regressor(
                mechanism,
                &sample.position_m,
                &sample.velocity_m_s,
                &sample.acceleration_m_s2,
                Some(&sample.sign),
                &mut row,
            )
            .map_err(|e| FitError::Kinematics {
                recording: index,
                row: k,
                reason: e.to_string(),
            })?;
            let rows = if n < prepared.validation_start {
                &mut fit
            } else {
                &mut validation
            };
            for e in 0..2 {
                rows.regressor
                    .push(std::array::from_fn(|j| row.base[(e, j)]));
            }
            let st = row.velocity_map.transpose();
            for d in 0..delays {
                let y = st * prepared.torque(k, d);
                rows.rhs[d].push(y.x);
                rows.rhs[d].push(y.y);
            }
            rows.maps.push(row.velocity_map);
        }
    }
    let n = fit.samples();
    if n < MIN_SAMPLES {
        if candidates >= MIN_SAMPLES {
            // Long enough, but the joints were never all moving.
            return Err(FitError::Unidentifiable {
                parameters: BASE_NAMES.iter().map(|s| s.to_string()).collect(),
                condition_number: f64::INFINITY,
            });
        }
        return Err(FitError::TooShort {
            samples: n,
            needed: MIN_SAMPLES,
        });
    }
    let equations = 2 * n;
    // Column norms; unexcited inertial columns (module docs) count as zero.
    let mut norm = [0.0_f64; BASE];
    for r in &fit.regressor {
        for j in 0..BASE {
            norm[j] += r[j] * r[j];
        }
    }
    norm.iter_mut().for_each(|v| *v = v.sqrt());
    let y_norm_max = (0..delays)
        .map(|d| fit.rhs[d].iter().map(|v| v * v).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    let magnitude = prior_magnitudes(mechanism, prior);
    let floor = (EXCITATION_FLOOR * y_norm_max).max(ABSOLUTE_FLOOR_N * (equations as f64).sqrt());
    let mut zeroed = [false; BASE];
    for j in 0..BASE {
        let contribution = norm[j] * magnitude[j];
        if contribution.is_nan() || contribution <= floor {
            zeroed[j] = true;
        }
    }
    let scale: [f64; BASE] = std::array::from_fn(|j| if zeroed[j] { 1.0 } else { norm[j] });
    let scaled = DMatrix::from_fn(equations, BASE, |i, j| {
        if zeroed[j] {
            0.0
        } else {
            fit.regressor[i][j] / scale[j]
        }
    });
    if scaled.iter().any(|v| !v.is_finite()) {
        return Err(FitError::Solver(
            "the regressor is not finite (a position too close to a singularity?)".into(),
        ));
    }
    let gram = scaled.tr_mul(&scaled);
    let svd = scaled.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u.as_ref(), svd.v_t.as_ref()) else {
        return Err(FitError::Solver("the SVD did not converge".into()));
    };
    let sigma = &svd.singular_values;
    let sigma_max = sigma.iter().copied().fold(0.0, f64::max);
    let sigma_min = sigma.iter().copied().fold(f64::INFINITY, f64::min);
    let condition_number = if sigma_min > 0.0 {
        sigma_max / sigma_min
    } else {
        f64::INFINITY
    };
    let mut lost = [false; BASE];
    let mut any_lost = false;
    for k in 0..BASE {
        let s = sigma[k];
        if sigma_max == 0.0
            || s <= config.rank_tolerance * sigma_max
            || s * config.max_condition_number < sigma_max
        {
            any_lost = true;
            let v = v_t.row(k);
            let mut largest = 0;
            for j in 0..BASE {
                if v[j].abs() > NAMED_COMPONENT {
                    lost[j] = true;
                }
                if v[j].abs() > v[largest].abs() {
                    largest = j;
                }
            }
            lost[largest] = true;
        }
    }
    if any_lost {
        return Err(FitError::Unidentifiable {
            parameters: (0..BASE)
                .filter(|&j| lost[j])
                .map(|j| BASE_NAMES[j].to_string())
                .collect(),
            condition_number,
        });
    }
    // Unconstrained least squares per delay: θ̃ = V Σ⁻¹ Uᵀ y.
    let solve = |y: &[f64]| -> [f64; BASE] {
        let mut uty = [0.0; BASE];
        for k in 0..BASE {
            uty[k] = u.column(k).iter().zip(y).map(|(a, b)| a * b).sum::<f64>() / sigma[k];
        }
        std::array::from_fn(|j| (0..BASE).map(|k| v_t[(k, j)] * uty[k]).sum::<f64>() / scale[j])
    };
    let mut best: Option<(usize, [f64; BASE], f64)> = None;
    for d in 0..delays {
        let theta = solve(&fit.rhs[d]);
        let (_, rss, _) = fit.residual(&theta, d);
        if best.as_ref().is_none_or(|b| rss < b.2) {
            best = Some((d, theta, rss));
        }
    }
    let Some((delay, unconstrained, rss)) = best else {
        return Err(FitError::InvalidConfig("no delay to try".into()));
    };
    // The filtered, decimated rows are still correlated in time: inflate the variance by the
    // lag-one autocorrelation ρ of the residual, (1 + ρ)/(1 − ρ) (the effective number of
    // independent samples is n·(1 − ρ)/(1 + ρ)), so that ±3σ holds the truth as often as it
    // should. Lag one sample is two equations (x and y alternate).
    let autocorrelation = {
        let y = &fit.rhs[delay];
        let residual: Vec<f64> = fit
            .regressor
            .iter()
            .zip(y)
            .map(|(row, y)| {
                y - row
                    .iter()
                    .zip(&unconstrained)
                    .map(|(a, t)| a * t)
                    .sum::<f64>()
            })
            .collect();
        let energy: f64 = residual.iter().map(|r| r * r).sum();
        let lagged: f64 = residual.windows(3).map(|w| w[0] * w[2]).sum();
        if energy > 0.0 {
            (lagged / energy).clamp(0.0, 0.95)
        } else {
            0.0
        }
    };
    let sigma2 =
        rss / (equations - BASE) as f64 * (1.0 + autocorrelation) / (1.0 - autocorrelation);
    let stderr: [f64; BASE] = std::array::from_fn(|j| {
        let var: f64 = (0..BASE).map(|k| (v_t[(k, j)] / sigma[k]).powi(2)).sum();
        (sigma2 * var).sqrt() / scale[j]
    });
    let y_norm = fit.rhs[delay].iter().map(|v| v * v).sum::<f64>().sqrt();
    let y_norm = if y_norm > 0.0 { y_norm } else { 1.0 };
    let base = constrained(mechanism, &gram, &unconstrained, &scale, y_norm)?;
    let (active_constraints, theta) = base;
    let (joint_sq, _, _) = fit.residual(&theta, delay);
    let residual_rms_nm = (joint_sq / (3 * n) as f64).sqrt();
    let validation_relative_rms = if validation.samples() == 0 {
        f64::NAN
    } else {
        let (_, rss_v, yy_v) = validation.residual(&theta, delay);
        if yy_v > 0.0 {
            (rss_v / yy_v).sqrt()
        } else if rss_v == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    };
    let split = split_base(mechanism, &theta, prior);
    let rows = if config.keep_rows {
        fit.regressor
            .iter()
            .zip(&fit.rhs[delay])
            .map(|(columns, y)| std::array::from_fn(|k| if k < BASE { columns[k] } else { *y }))
            .collect()
    } else {
        Vec::new()
    };
    Ok(DynamicFit {
        base: theta,
        stderr,
        unconstrained,
        active_constraints,
        condition_number,
        residual_rms_nm,
        validation_relative_rms,
        samples: n,
        validation_samples: validation.samples(),
        delay_cycles: delay,
        chains: split.chains,
        end_effector_mass_kg: split.end_effector_mass_kg,
        split_note: split.note,
        rows,
    })
}

fn check_config(config: &DynamicFitConfig) -> Result<(), FitError> {
    let c = config;
    if !(c.validation_share >= 0.0 && c.validation_share < 1.0) {
        return Err(FitError::InvalidConfig(format!(
            "validation share {} must be in [0, 1)",
            c.validation_share
        )));
    }
    if !(c.rank_tolerance > 0.0 && c.rank_tolerance < 1.0) {
        return Err(FitError::InvalidConfig(format!(
            "rank tolerance {} must be in (0, 1)",
            c.rank_tolerance
        )));
    }
    if c.max_condition_number.is_nan() || c.max_condition_number <= 1.0 {
        return Err(FitError::InvalidConfig(format!(
            "largest condition number {} must exceed 1",
            c.max_condition_number
        )));
    }
    if c.filter.decimation == 0 {
        return Err(FitError::InvalidConfig(
            "decimation must be at least 1".into(),
        ));
    }
    Ok(())
}

/// Typical magnitude of each base parameter, for the excitation test: α, β: a1 + a2 of the
/// prior's chain [kg·m²]; μ: the prior's μ [kg]; friction: 1 N·m and 1 N·m·s/rad (a prior
/// with zero or non-finite values falls back to 1 in its unit).
fn prior_magnitudes(mechanism: &Mechanism, prior: &Dynamics) -> [f64; BASE] {
    let theta = base_of_full(mechanism, &full_parameters(prior, &[0.0; 3], &[0.0; 3]));
    let mut m = [1.0; BASE];
    let positive = |v: f64| if v.is_finite() && v > 0.0 { v } else { 1.0 };
    for i in 0..3 {
        let c = &prior.chains[i];
        let typical = positive(c.a1.abs() + c.a2.abs());
        m[alpha(i)] = typical;
        m[beta(i)] = typical;
    }
    m[MU] = positive(theta[MU].abs());
    m
}

/// The constrained fit (module docs). Returns the active constraints' names and the
/// constrained base parameters (unscaled).
fn constrained(
    mechanism: &Mechanism,
    gram: &DMatrix<f64>,
    unconstrained: &[f64; BASE],
    scale: &[f64; BASE],
    y_norm: f64,
) -> Result<(Vec<String>, [f64; BASE]), FitError> {
    const N: usize = BASE + 3;
    // θⱼ = kⱼ·θ̂ⱼ; a3ᵢ = k_αᵢ·(l2/l1)·â3ᵢ.
    let k: [f64; BASE] = std::array::from_fn(|j| y_norm / scale[j]);
    let hat_u: SVector<f64, BASE> = SVector::from_fn(|j, _| unconstrained[j] / k[j]);
    let p = SMatrix::<f64, BASE, BASE>::from_fn(|i, j| gram[(i, j)]);
    let q_hat = -(p * hat_u);
    let mut constraints: Vec<Constraint> = Vec::new();
    let one = |entries: &[(usize, f64)]| -> [f64; N] {
        let mut g = [0.0; N];
        for &(j, v) in entries {
            g[j] += v;
        }
        g
    };
    let mut mass = vec![(MU, 1.0)];
    for i in 0..3 {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        let ratio2 = (l2 / l1).powi(2);
        let (ia, ib, i3) = (alpha(i), beta(i), BASE + i);
        let ab = scale[ib] / scale[ia];
        constraints.push(Constraint {
            name: format!("chain_{}.a3_ge_0", i + 1),
            rows: vec![one(&[(i3, 1.0)])],
        });
        constraints.push(Constraint {
            name: format!("chain_{}.a1_ge_0", i + 1),
            rows: vec![one(&[(ia, 1.0), (i3, 1.0)])],
        });
        constraints.push(Constraint {
            name: format!("chain_{}.a2_ge_0", i + 1),
            rows: vec![one(&[(ib, 1.0), (i3, ab * ratio2)])],
        });
        mass.push((i3, -(scale[MU] / scale[ia]) / (l1 * l1)));
    }
    constraints.push(Constraint {
        name: "end_effector_mass_ge_0".into(),
        rows: vec![one(&mass)],
    });
    for i in 0..3 {
        constraints.push(Constraint {
            name: format!("joint_{}.coulomb_ge_0", i + 1),
            rows: vec![one(&[(coulomb(i), 1.0)])],
        });
    }
    for i in 0..3 {
        constraints.push(Constraint {
            name: format!("joint_{}.viscous_ge_0", i + 1),
            rows: vec![one(&[(viscous(i), 1.0)])],
        });
    }
    let nonnegative = constraints.len();
    for i in 0..3 {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        let ratio = l2 / l1;
        let (ia, ib, i3) = (alpha(i), beta(i), BASE + i);
        // In units of α's scale: a1 = α̂ + â3, a2 = (c_α/c_β)·β̂ + (l2/l1)²·â3, 2·a3 = 2(l2/l1)·â3.
        let ba = scale[ia] / scale[ib];
        constraints.push(Constraint {
            name: format!("chain_{}.a1_a2_ge_a3_squared", i + 1),
            rows: vec![
                one(&[(ia, 1.0), (i3, 1.0 + ratio * ratio), (ib, ba)]),
                one(&[(i3, 2.0 * ratio)]),
                one(&[(ia, 1.0), (i3, 1.0 - ratio * ratio), (ib, -ba)]),
            ],
        });
    }
    let g: Vec<[f64; N]> = constraints
        .iter()
        .flat_map(|c| c.rows.iter().copied())
        .collect();
    let m = g.len();
    // P: the upper triangle of the 13×13 Gram block; the a3 columns are empty.
    let mut colptr = vec![0];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for j in 0..N {
        if j < BASE {
            for i in 0..=j {
                rowval.push(i);
                nzval.push(p[(i, j)]);
            }
        }
        colptr.push(rowval.len());
    }
    let p_csc = CscMatrix::new(N, N, colptr, rowval, nzval);
    // A = −G, b = 0: s = G·x in the cones.
    let mut colptr = vec![0];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for j in 0..N {
        for (i, row) in g.iter().enumerate() {
            if row[j] != 0.0 {
                rowval.push(i);
                nzval.push(-row[j]);
            }
        }
        colptr.push(rowval.len());
    }
    let a_csc = CscMatrix::new(m, N, colptr, rowval, nzval);
    let b = vec![0.0; m];
    let mut q = vec![0.0; N];
    q[..BASE].copy_from_slice(q_hat.as_slice());
    let mut cones = vec![SupportedConeT::NonnegativeConeT(nonnegative)];
    cones.extend((0..3).map(|_| SupportedConeT::SecondOrderConeT(3)));
    let settings = DefaultSettings {
        verbose: false,
        tol_gap_abs: SOLVER_TOLERANCE,
        tol_gap_rel: SOLVER_TOLERANCE,
        tol_feas: SOLVER_TOLERANCE,
        max_iter: 200,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p_csc, &q, &a_csc, &b, &cones, settings)
        .map_err(|e| FitError::Solver(e.to_string()))?;
    solver.solve();
    let solution = &solver.solution;
    if solution.status != SolverStatus::Solved {
        return Err(FitError::Solver(format!(
            "Clarabel stopped with status {:?} after {} iterations",
            solution.status, solution.iterations
        )));
    }
    let x = &solution.x;
    if x.len() != N || x.iter().any(|v| !v.is_finite()) {
        return Err(FitError::Solver(
            "Clarabel returned no finite solution".into(),
        ));
    }
    let value = |row: &[f64; N]| -> f64 { row.iter().zip(x).map(|(a, b)| a * b).sum() };
    let mut active = Vec::new();
    for c in &constraints {
        let slack = match c.rows.as_slice() {
            [row] => value(row),
            [t, u1, u2] => value(t) - value(u1).hypot(value(u2)),
            _ => f64::INFINITY,
        };
        if slack <= ACTIVE_SLACK {
            active.push(c.name.clone());
        }
    }
    let theta: [f64; BASE] = std::array::from_fn(|j| x[j] * k[j]);
    Ok((active, theta))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::Evaluation;
    use crate::robot::{RobotDescription, RobotModel};
    use nalgebra::{Vector2, Vector3};
    use std::f64::consts::TAU;

    const DT: f64 = 0.002;
    const FC: [f64; 3] = [1.2, 1.5, 0.9];
    const FV: [f64; 3] = [0.6, 0.8, 1.1];

    fn shipped() -> Dynamics {
        RobotModel::new(&RobotDescription::default_robot()).dynamics
    }

    /// The true robot: chains scaled asymmetrically around the shipped one, mₑ = 0.9 kg.
    fn truth() -> Dynamics {
        let mut d = shipped();
        let (s1, s2, s3) = ([1.3, 0.8, 1.0], [1.0, 1.2, 0.9], [0.9, 1.1, 1.0]);
        for i in 0..3 {
            d.chains[i].a1 *= s1[i];
            d.chains[i].a2 *= s2[i];
            d.chains[i].a3 *= s3[i];
        }
        d.end_effector_mass_kg = 0.9;
        d
    }

    /// A multi-sine around (0.29, 0.25), at most 5 cm per axis, 0.3–3 Hz: position, velocity,
    /// acceleration.
    fn multisine(t: f64) -> [Vector2<f64>; 3] {
        let x = [
            (0.02, 0.31, 0.0),
            (0.012, 0.97, 1.1),
            (0.011, 1.73, 2.3),
            (0.007, 2.9, 0.4),
        ];
        let y = [
            (0.018, 0.43, 0.7),
            (0.013, 1.21, 2.0),
            (0.012, 2.17, 0.2),
            (0.007, 2.63, 1.5),
        ];
        let mut out = [Vector2::new(0.29, 0.25), Vector2::zeros(), Vector2::zeros()];
        for (axis, terms) in [x, y].iter().enumerate() {
            for &(a, f, phase) in terms {
                let w = TAU * f;
                let arg = w * t + phase;
                out[0][axis] += a * arg.sin();
                out[1][axis] += a * w * arg.cos();
                out[2][axis] -= a * w * w * arg.sin();
            }
        }
        out
    }

    /// The torques of the model `d` with friction `fc`, `fv` along `motion` at `t`: the smooth
    /// part (rigid body, viscous, an internal force which Sᵀ does not see) and the Coulomb part.
    fn model_torque(
        d: &Dynamics,
        fc: &[f64; 3],
        fv: &[f64; 3],
        motion: &dyn Fn(f64) -> [Vector2<f64>; 3],
        t: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let [q, v, a] = motion(t);
        let mut eval = Evaluation::default();
        d.evaluate(&q, &v, &mut eval).unwrap();
        let rates = eval.velocity_map * v;
        let sgn = |r: f64| {
            if r > 0.0 {
                1.0
            } else if r < 0.0 {
                -1.0
            } else {
                0.0
            }
        };
        let coulomb = Vector3::from_fn(|i, _| fc[i] * sgn(rates[i]));
        let viscous = Vector3::from_fn(|i, _| fv[i] * rates[i]);
        let task = eval.mass * a + eval.coriolis * v;
        let internal = eval.internal_force_direction() * (2.0 * (0.7 * t).sin());
        (eval.distribute(&task) + viscous + internal, coulomb)
    }

    /// A recording of `seconds` at 500 Hz: exact positions; the torque of row k is the one the
    /// model needs at the middle of the interval in which it acts, [t_{k+delay}, t_{k+delay+1}]
    /// (zero-order hold, applied `delay` cycles late). Its smooth part is corrected by
    /// −h²/24·τ̈ so that the pair ½(τₖ₋₁ + τₖ) is τ + h²/12·τ̈, the triangle-weighted mean that
    /// the second difference of the positions also is (as for a plant that holds its torque).
    fn record(
        d: &Dynamics,
        fc: &[f64; 3],
        fv: &[f64; 3],
        motion: &dyn Fn(f64) -> [Vector2<f64>; 3],
        seconds: f64,
        delay: usize,
    ) -> Recording {
        let mut r = Recording::default();
        let n = (seconds / DT).round() as usize;
        for k in 0..n {
            let t = k as f64 * DT;
            let [q, v, _] = motion(t);
            let mid = t + (delay as f64 + 0.5) * DT;
            let (smooth, coulomb) = model_torque(d, fc, fv, motion, mid);
            let e = 1e-4;
            let (before, _) = model_torque(d, fc, fv, motion, mid - e);
            let (after, _) = model_torque(d, fc, fv, motion, mid + e);
            let curvature = (after - 2.0 * smooth + before) / (e * e);
            let tau = smooth - DT * DT / 24.0 * curvature + coulomb;
            r.push(t, q, v, tau);
        }
        r
    }

    fn true_base(d: &Dynamics, fc: &[f64; 3], fv: &[f64; 3]) -> SVector<f64, BASE> {
        base_of_full(&d.mechanism, &full_parameters(d, fc, fv))
    }

    /// Exact synthetic data: every base parameter within 0.5 % (friction 1 %), the delay
    /// found, full rank, the validation close, nothing active and the constrained fit equal to
    /// the unconstrained one. (With exact data the standard errors are only the discretization
    /// residual, about 10⁻⁵ relative, smaller than the discretization bias of about 10⁻⁴: the
    /// ±3σ test is on noisy data below.)
    #[test]
    fn exact_data_gives_the_true_base_parameters() {
        let d = truth();
        let rec = record(&d, &FC, &FV, &multisine, 20.0, 2);
        let start = std::time::Instant::now();
        let fit = fit_dynamics(
            &d.mechanism,
            &[rec],
            &shipped(),
            &DynamicFitConfig::default(),
        )
        .unwrap();
        println!("fit of 20 s at 500 Hz, 4 delays: {:?}", start.elapsed());
        let expected = true_base(&d, &FC, &FV);
        for j in 0..BASE {
            let tolerance = if j >= coulomb(0) { 1e-2 } else { 5e-3 };
            let error = fit.base[j] - expected[j];
            assert!(
                error.abs() <= tolerance * expected[j].abs(),
                "{}: {} vs {} ({:.2e} relative)",
                BASE_NAMES[j],
                fit.base[j],
                expected[j],
                error / expected[j]
            );
            let gap = (fit.base[j] - fit.unconstrained[j]).abs();
            assert!(
                gap <= 1e-6 * fit.unconstrained[j].abs(),
                "{}: {gap:.2e}",
                BASE_NAMES[j]
            );
        }
        assert_eq!(fit.delay_cycles, 2);
        assert!(
            fit.active_constraints.is_empty(),
            "{:?}",
            fit.active_constraints
        );
        assert!(
            fit.validation_relative_rms < 1e-2,
            "{}",
            fit.validation_relative_rms
        );
        assert!(fit.residual_rms_nm < 1e-3, "{}", fit.residual_rms_nm);
        assert!(fit.condition_number < 100.0, "{}", fit.condition_number);
        assert!(fit.samples > 300 && fit.validation_samples > 100, "{fit:?}");
        // The split keeps the prior's a3 (feasible) and derives a1, a2, mₑ from them.
        assert!(fit.split_note.contains("kept"), "{}", fit.split_note);
        let prior = shipped();
        let mut me = fit.base[MU];
        for i in 0..3 {
            let c = fit.chains[i];
            assert_eq!(c.a3, prior.chains[i].a3);
            assert!((c.a1 - c.a3 - fit.base[alpha(i)]).abs() < 1e-15);
            assert!((c.a2 - c.a3 - fit.base[beta(i)]).abs() < 1e-15);
            me -= c.a3 / (0.244 * 0.244);
        }
        assert!((fit.end_effector_mass_kg - me).abs() < 1e-12);
    }

    /// The same recording plus noise (0.05 N·m on every torque, 1 µm on the positions): the
    /// truth within ±3 standard errors on every parameter, and over several noise draws the
    /// normalized errors have an RMS near 1 (the standard errors are neither optimistic nor
    /// pessimistic).
    #[test]
    fn noisy_data_lies_within_three_standard_errors() {
        let d = truth();
        let clean = record(&d, &FC, &FV, &multisine, 20.0, 1);
        let expected = true_base(&d, &FC, &FV);
        let mut z2 = 0.0;
        let draws = 8;
        for seed in 1..=draws {
            let mut rng = crate::rng::SplitMix64::new(seed);
            let mut rec = clean.clone();
            for k in 0..rec.len() {
                rec.torque_nm[k] += 0.05 * Vector3::new(rng.normal(), rng.normal(), rng.normal());
                rec.position_m[k] += 1e-6 * Vector2::new(rng.normal(), rng.normal());
            }
            let fit = fit_dynamics(
                &d.mechanism,
                &[rec],
                &shipped(),
                &DynamicFitConfig::default(),
            )
            .unwrap();
            assert_eq!(fit.delay_cycles, 1);
            for j in 0..BASE {
                let z = (fit.unconstrained[j] - expected[j]) / fit.stderr[j];
                z2 += z * z;
                if seed == 1 {
                    assert!(z.abs() <= 3.0, "{}: {z:.2} σ", BASE_NAMES[j]);
                }
            }
            if seed == 1 {
                assert!(fit.validation_relative_rms < 2e-2, "{fit:?}");
                // The torque noise, 0.05 N·m, filtered to 25 of 250 Hz: about 0.05·√0.1.
                assert!((0.005..0.03).contains(&fit.residual_rms_nm), "{fit:?}");
            }
        }
        let rms = (z2 / (draws as usize * BASE) as f64).sqrt();
        assert!(
            (0.7..1.3).contains(&rms),
            "RMS of the normalized errors {rms:.2}"
        );
    }

    /// Data with a negative Coulomb level on joint 2 (unphysical): the constraint is active,
    /// fc₂ is 0 and the rest stays close.
    #[test]
    fn an_unphysical_coulomb_level_is_held_at_zero() {
        let d = truth();
        let fc = [1.2, -0.4, 0.9];
        let rec = record(&d, &fc, &FV, &multisine, 20.0, 0);
        let fit = fit_dynamics(
            &d.mechanism,
            &[rec],
            &shipped(),
            &DynamicFitConfig::default(),
        )
        .unwrap();
        assert!(fit.unconstrained[coulomb(1)] < -0.3, "{fit:?}");
        assert!(
            fit.active_constraints == vec!["joint_2.coulomb_ge_0".to_string()],
            "{:?}",
            fit.active_constraints
        );
        assert!(
            fit.base[coulomb(1)] >= -1e-9 && fit.base[coulomb(1)] < 1e-6,
            "{fit:?}"
        );
        assert!((fit.base[coulomb(0)] - 1.2).abs() < 0.1, "{fit:?}");
    }

    /// Motion along one line at constant speed (0.07 m/s, all joints faster than the reversal
    /// window): ẍ = 0 leaves μ unexcited; the fit refuses, naming it.
    #[test]
    fn a_constant_speed_line_is_refused_naming_mu() {
        let d = truth();
        let line = |t: f64| {
            let dir = Vector2::new(0.6, 0.8);
            [
                Vector2::new(0.24, 0.18) + 0.07 * t * dir,
                0.07 * dir,
                Vector2::zeros(),
            ]
        };
        let rec = record(&d, &FC, &FV, &line, 2.0, 0);
        let result = fit_dynamics(
            &d.mechanism,
            &[rec],
            &shipped(),
            &DynamicFitConfig::default(),
        );
        if let Err(e) = &result {
            println!("{e}");
        }
        match result {
            Err(FitError::Unidentifiable {
                parameters,
                condition_number,
            }) => {
                // Every joint moves (the rows are kept): refused by the rank, μ's column zero.
                assert!(parameters.len() < BASE, "{parameters:?}");
                assert!(parameters.contains(&"mu".to_string()), "{parameters:?}");
                assert!(condition_number.is_infinite());
            }
            other => panic!("{other:?}"),
        }
    }

    /// The robot at rest: nothing can be identified.
    #[test]
    fn a_robot_at_rest_is_refused() {
        let d = truth();
        let rest = |_: f64| [Vector2::new(0.29, 0.25), Vector2::zeros(), Vector2::zeros()];
        let rec = record(&d, &FC, &FV, &rest, 2.0, 0);
        let e = fit_dynamics(
            &d.mechanism,
            &[rec],
            &shipped(),
            &DynamicFitConfig::default(),
        )
        .unwrap_err();
        match &e {
            FitError::Unidentifiable {
                parameters,
                condition_number,
            } => {
                assert_eq!(parameters.len(), BASE);
                assert!(condition_number.is_infinite());
            }
            other => panic!("{other:?}"),
        }
        assert!(
            e.to_string().starts_with("too little excitation: alpha_1"),
            "{e}"
        );
        // With no reversal window the rows stay, all columns are zero: still refused.
        let config = DynamicFitConfig {
            filter: FilterConfig {
                reversal_window_rad_s: 0.0,
                ..FilterConfig::default()
            },
            ..DynamicFitConfig::default()
        };
        let rec = record(&d, &FC, &FV, &rest, 2.0, 0);
        match fit_dynamics(&d.mechanism, &[rec], &shipped(), &config) {
            Err(FitError::Unidentifiable { parameters, .. }) => {
                println!("at rest, no reversal window: {parameters:?}");
                for name in ["alpha_1", "beta_2", "mu", "viscous_3"] {
                    assert!(parameters.contains(&name.to_string()), "{parameters:?}");
                }
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_non_finite_row_is_named_with_its_recording() {
        let d = truth();
        let good = record(&d, &FC, &FV, &multisine, 2.0, 0);
        let mut bad = good.clone();
        bad.position_m[777].x = f64::NAN;
        assert_eq!(
            fit_dynamics(
                &d.mechanism,
                &[good.clone(), bad],
                &shipped(),
                &DynamicFitConfig::default()
            ),
            Err(FitError::NonFinite {
                recording: 1,
                row: 777
            })
        );
        let short = record(&d, &FC, &FV, &multisine, 0.3, 0);
        assert!(matches!(
            fit_dynamics(
                &d.mechanism,
                &[short],
                &shipped(),
                &DynamicFitConfig::default()
            ),
            Err(FitError::TooShort {
                needed: MIN_SAMPLES,
                ..
            })
        ));
    }

    /// Feasible prior a3: kept. Infeasible ones: moved to the nearest feasible value, noted.
    #[test]
    fn the_split_keeps_a_feasible_prior_and_moves_an_infeasible_one() {
        let d = truth();
        let m = d.mechanism;
        let theta = true_base(&d, &FC, &FV);
        let base: [f64; BASE] = std::array::from_fn(|j| theta[j]);
        let split = split_base(&m, &base, &d);
        for i in 0..3 {
            assert!((split.chains[i].a1 - d.chains[i].a1).abs() < 1e-12);
            assert!((split.chains[i].a2 - d.chains[i].a2).abs() < 1e-12);
            assert_eq!(split.chains[i].a3, d.chains[i].a3);
        }
        assert!((split.end_effector_mass_kg - 0.9).abs() < 1e-12);
        assert!(split.note.contains("kept"), "{}", split.note);
        let consistent = |s: &Split| {
            s.end_effector_mass_kg >= 0.0
                && s.chains.iter().all(|c| {
                    c.a3 >= 0.0 && c.a1 >= 0.0 && c.a2 >= 0.0 && c.a1 * c.a2 - c.a3 * c.a3 >= -1e-15
                })
        };

        // Chain 1 has β < 0: a prior a3 = 0 gives a2 < 0 and a1·a2 < a3². The nearest
        // feasible a3 is the smallest one, where a1·a2 = a3².
        assert!(base[beta(0)] < 0.0);
        let mut prior = d;
        prior.chains[0].a3 = 0.0;
        let split = split_base(&m, &base, &prior);
        let c = split.chains[0];
        assert!(consistent(&split), "{split:?}");
        assert!(
            c.a3 > 0.0 && (c.a1 * c.a2 - c.a3 * c.a3).abs() < 1e-15,
            "{split:?}"
        );
        assert!(
            split.note.contains("chain 1") && split.note.contains("a1·a2 < a3²"),
            "{}",
            split.note
        );
        assert_eq!(split.chains[1].a3, d.chains[1].a3);
        assert_eq!(split.chains[2].a3, d.chains[2].a3);

        // A negative prior a3 on chain 3 is noted as such and moved up.
        let mut prior = d;
        prior.chains[2].a3 = -0.01;
        let split = split_base(&m, &base, &prior);
        assert!(consistent(&split), "{split:?}");
        assert!(
            split.note.contains("chain 3") && split.note.contains("a3 < 0"),
            "{}",
            split.note
        );

        // A prior a3 far too large on chain 2: mₑ < 0. All a3 come down along their weights
        // until mₑ = 0 (least squares, equal weights here), which is then exactly 0.
        let mut prior = d;
        prior.chains[1].a3 = 0.5;
        let split = split_base(&m, &base, &prior);
        assert!(consistent(&split), "{split:?}");
        assert!(split.end_effector_mass_kg < 1e-12, "{split:?}");
        assert!(split.chains[1].a3 < 0.5);
        assert!(
            split.note.contains("chain 2") && split.note.contains("mₑ < 0"),
            "{}",
            split.note
        );
        // Nearest: the chains not held at a bound of their own come down by the same amount.
        let free: Vec<f64> = (0..3)
            .filter(|&i| {
                let c = split.chains[i];
                c.a1 * c.a2 - c.a3 * c.a3 > 1e-12 && c.a2 > 1e-12 && c.a3 > 1e-12
            })
            .map(|i| prior.chains[i].a3 - split.chains[i].a3)
            .collect();
        assert!(!free.is_empty(), "{split:?}");
        assert!(
            free.iter().all(|v| (v - free[0]).abs() < 1e-12 && *v > 0.0),
            "{free:?}"
        );
    }
}
