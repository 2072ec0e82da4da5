//! The joint equation Sᵀ(τ − τf) = Me·ẍ + Ce·ẋ written linear in the inertial and friction
//! parameters (nct.md section 2), one cycle at a time.
//!
//! Chain i contributes Gᵢᵀ(Mᵢ·q̈ᵢ + Cᵢ·q̇ᵢ) with q̇ᵢ = Gᵢẋ and q̈ᵢ = Gᵢẍ + Ġᵢẋ; Mᵢ and Cᵢ are
//! linear in (a1ᵢ, a2ᵢ, a3ᵢ), so with gᵢ₁, gᵢ₂ the rows of Gᵢ (gᵢ₁ is the row sᵢᵀ of S):
//!
//! ```text
//! column of a1ᵢ = gᵢ₁·θ̈a          column of a2ᵢ = gᵢ₂·φ̈
//! column of a3ᵢ = gᵢ₁·(cos θb·φ̈ − sin θb·φ̇²) + gᵢ₂·(cos θb·θ̈a + sin θb·θ̇a²)
//! column of mₑ = ẍ                 columns of fcᵢ, fvᵢ = sᵢ·sgn(θ̇ᵢ), sᵢ·θ̇ᵢ
//! ```
//! These [`FULL`] = 16 columns have rank 13 whatever the motion: a point mass at O is the same
//! as a mass at the tip of any passive link (a1 += m·l1², a2 += m·l2², a3 += m·l1·l2 is
//! mₑ += m), so column(a3ᵢ) = (column(mₑ) − l1²·column(a1ᵢ) − l2²·column(a2ᵢ))/(l1·l2). The
//! [`BASE`] = 13 identifiable combinations are αᵢ = a1ᵢ − a3ᵢ·l1/l2, βᵢ = a2ᵢ − a3ᵢ·l2/l1,
//! μ = mₑ + Σ a3ᵢ/(l1·l2) and the six friction values; their columns are those of a1ᵢ, a2ᵢ, mₑ
//! and the friction.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2, Vector3};

use crate::dynamics::Dynamics;
use crate::kinematics::{KinematicsError, Mechanism};

/// Columns of the full regressor: a1ᵢ, a2ᵢ, a3ᵢ per chain, mₑ, fcᵢ, fvᵢ.
pub const FULL: usize = 16;
/// Identifiable base parameters: αᵢ, βᵢ, μ, fcᵢ, fvᵢ.
pub const BASE: usize = 13;

/// Names of the full parameters, in column order.
pub const FULL_NAMES: [&str; FULL] = [
    "a1_1",
    "a2_1",
    "a3_1",
    "a1_2",
    "a2_2",
    "a3_2",
    "a1_3",
    "a2_3",
    "a3_3",
    "end_effector_mass",
    "coulomb_1",
    "coulomb_2",
    "coulomb_3",
    "viscous_1",
    "viscous_2",
    "viscous_3",
];

/// Names of the base parameters, in column order: [α1, α2, α3, β1, β2, β3, μ, fc1..3, fv1..3].
pub const BASE_NAMES: [&str; BASE] = [
    "alpha_1",
    "alpha_2",
    "alpha_3",
    "beta_1",
    "beta_2",
    "beta_3",
    "mu",
    "coulomb_1",
    "coulomb_2",
    "coulomb_3",
    "viscous_1",
    "viscous_2",
    "viscous_3",
];

/// Index of α of chain `i` in the base vector.
pub const fn alpha(i: usize) -> usize {
    i
}
/// Index of β of chain `i` in the base vector.
pub const fn beta(i: usize) -> usize {
    3 + i
}
/// Index of μ in the base vector.
pub const MU: usize = 6;
/// Index of the Coulomb level of joint `i` in the base vector.
pub const fn coulomb(i: usize) -> usize {
    7 + i
}
/// Index of the viscous coefficient of joint `i` in the base vector.
pub const fn viscous(i: usize) -> usize {
    10 + i
}

/// The regressor of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegressorRow {
    /// The two task-space equations in the 16 full parameters.
    pub full: SMatrix<f64, 2, FULL>,
    /// The same equations in the 13 base parameters.
    pub base: SMatrix<f64, 2, BASE>,
    /// The velocity map S at this cycle (q̇a = S·ẋ) [rad/m].
    pub velocity_map: nalgebra::Matrix3x2<f64>,
    /// Active joint rates θ̇a [rad/s].
    pub joint_rates_rad_s: Vector3<f64>,
}

impl Default for RegressorRow {
    fn default() -> Self {
        Self {
            full: SMatrix::zeros(),
            base: SMatrix::zeros(),
            velocity_map: nalgebra::Matrix3x2::zeros(),
            joint_rates_rad_s: Vector3::zeros(),
        }
    }
}

/// The regressor at position `q` [m], velocity `qd` [m/s] and acceleration `qdd` [m/s²]; the
/// Coulomb columns take `sign` (sgn θ̇ᵢ, or a filtered version of it) and the viscous ones the
/// joint rates. Writes into `out`; allocates nothing.
pub fn regressor(
    mechanism: &Mechanism,
    q: &Vector2<f64>,
    qd: &Vector2<f64>,
    qdd: &Vector2<f64>,
    sign: Option<&Vector3<f64>>,
    out: &mut RegressorRow,
) -> Result<(), KinematicsError> {
    if !(q.iter().chain(qd.iter()).chain(qdd.iter())).all(|v| v.is_finite()) {
        return Err(KinematicsError::NonFinite);
    }
    let poses = mechanism.poses(q)?;
    let s = mechanism.velocity_map(&poses)?;
    let rates = s * qd;
    let mut full = SMatrix::<f64, 2, FULL>::zeros();
    for (i, pose) in poses.iter().enumerate() {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        let sb = pose.sin_passive;
        let cb = pose.cos_passive;
        let g = Matrix2::new(
            pose.u_passive.x / (l1 * sb),
            pose.u_passive.y / (l1 * sb),
            -pose.u_active.x / (l2 * sb),
            -pose.u_active.y / (l2 * sb),
        );
        let chain_rates = g * qd;
        let (ta_dot, phi_dot) = (chain_rates.x, chain_rates.y);
        let j_dot =
            Matrix2::from_columns(&[-l1 * ta_dot * pose.u_active, -l2 * phi_dot * pose.u_passive]);
        let g_dot = -g * j_dot * g;
        let chain_acc = g * qdd + g_dot * qd;
        let (ta_ddot, phi_ddot) = (chain_acc.x, chain_acc.y);
        let g1 = Vector2::new(g[(0, 0)], g[(0, 1)]);
        let g2 = Vector2::new(g[(1, 0)], g[(1, 1)]);
        full.set_column(3 * i, &(g1 * ta_ddot));
        full.set_column(3 * i + 1, &(g2 * phi_ddot));
        full.set_column(
            3 * i + 2,
            &(g1 * (cb * phi_ddot - sb * phi_dot * phi_dot)
                + g2 * (cb * ta_ddot + sb * ta_dot * ta_dot)),
        );
    }
    full.set_column(9, qdd);
    for i in 0..3 {
        let si = Vector2::new(s[(i, 0)], s[(i, 1)]);
        let sgn = sign.map_or_else(|| rates[i].signum(), |v| v[i]);
        full.set_column(10 + i, &(si * sgn));
        full.set_column(13 + i, &(si * rates[i]));
    }
    let mut base = SMatrix::<f64, 2, BASE>::zeros();
    for i in 0..3 {
        base.set_column(alpha(i), &full.column(3 * i));
        base.set_column(beta(i), &full.column(3 * i + 1));
    }
    base.set_column(MU, &full.column(9));
    for k in 0..6 {
        base.set_column(7 + k, &full.column(10 + k));
    }
    out.full = full;
    out.base = base;
    out.velocity_map = s;
    out.joint_rates_rad_s = rates;
    Ok(())
}

/// The 16 full parameters of a model and friction: [a1ᵢ, a2ᵢ, a3ᵢ]ᵢ, mₑ, fcᵢ, fvᵢ.
pub fn full_parameters(
    dynamics: &Dynamics,
    coulomb_nm: &[f64; 3],
    viscous_nm_s_per_rad: &[f64; 3],
) -> SVector<f64, FULL> {
    let mut theta = SVector::<f64, FULL>::zeros();
    for (i, c) in dynamics.chains.iter().enumerate() {
        theta[3 * i] = c.a1;
        theta[3 * i + 1] = c.a2;
        theta[3 * i + 2] = c.a3;
    }
    theta[9] = dynamics.end_effector_mass_kg;
    for i in 0..3 {
        theta[10 + i] = coulomb_nm[i];
        theta[13 + i] = viscous_nm_s_per_rad[i];
    }
    theta
}

/// The base parameters of full parameters `theta` on `mechanism`.
pub fn base_of_full(mechanism: &Mechanism, theta: &SVector<f64, FULL>) -> SVector<f64, BASE> {
    let mut base = SVector::<f64, BASE>::zeros();
    let mut mu = theta[9];
    for i in 0..3 {
        let (l1, l2) = (mechanism.active_link_m[i], mechanism.passive_link_m[i]);
        let a3 = theta[3 * i + 2];
        base[alpha(i)] = theta[3 * i] - a3 * l1 / l2;
        base[beta(i)] = theta[3 * i + 1] - a3 * l2 / l1;
        mu += a3 / (l1 * l2);
    }
    base[MU] = mu;
    for k in 0..6 {
        base[7 + k] = theta[10 + k];
    }
    base
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::Evaluation;
    use crate::rng::SplitMix64;
    use crate::robot::{RobotDescription, RobotModel};

    fn random_state(rng: &mut SplitMix64) -> [Vector2<f64>; 3] {
        let q =
            Vector2::new(0.29, 0.25) + Vector2::new(rng.range(-0.07, 0.07), rng.range(-0.07, 0.07));
        let qd = Vector2::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
        let qdd = Vector2::new(rng.range(-10.0, 10.0), rng.range(-10.0, 10.0));
        [q, qd, qdd]
    }

    /// Y(q, q̇, q̈)·θ equals Me·q̈ + Ce·q̇ + Sᵀ·f from the dynamics, for random states, and the
    /// base regressor with the base parameters gives the same.
    #[test]
    fn the_regressor_times_the_parameters_is_the_dynamics() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let d = model.dynamics;
        let (fc, fv) = ([1.1, 0.9, 1.3], [0.5, 0.7, 0.6]);
        let theta = full_parameters(&d, &fc, &fv);
        let base = base_of_full(&d.mechanism, &theta);
        let mut rng = SplitMix64::new(5);
        let mut row = RegressorRow::default();
        let mut eval = Evaluation::default();
        for _ in 0..2000 {
            let [q, qd, qdd] = random_state(&mut rng);
            regressor(&d.mechanism, &q, &qd, &qdd, None, &mut row).unwrap();
            d.evaluate(&q, &qd, &mut eval).unwrap();
            let rates = eval.velocity_map * qd;
            let friction = Vector3::from_fn(|i, _| fc[i] * rates[i].signum() + fv[i] * rates[i]);
            let expected =
                eval.mass * qdd + eval.coriolis * qd + eval.velocity_map.transpose() * friction;
            let scale = 1.0 + expected.norm();
            assert!((row.full * theta - expected).norm() < 1e-9 * scale, "{q:?}");
            assert!((row.base * base - expected).norm() < 1e-9 * scale, "{q:?}");
        }
    }

    /// Three singular values of the stacked 16-column regressor are at round-off, whatever the
    /// motion: the base set has 13 parameters.
    #[test]
    fn the_full_regressor_has_rank_thirteen() {
        let model = RobotModel::new(&RobotDescription::default_robot());
        let mut rng = SplitMix64::new(9);
        let mut row = RegressorRow::default();
        let mut ata = SMatrix::<f64, FULL, FULL>::zeros();
        for _ in 0..500 {
            let [q, qd, qdd] = random_state(&mut rng);
            regressor(&model.dynamics.mechanism, &q, &qd, &qdd, None, &mut row).unwrap();
            ata += row.full.transpose() * row.full;
        }
        let scale = SVector::<f64, FULL>::from_fn(|i, _| ata[(i, i)].sqrt());
        let scaled =
            SMatrix::<f64, FULL, FULL>::from_fn(|i, j| ata[(i, j)] / (scale[i] * scale[j]));
        let mut sv: Vec<f64> = scaled
            .symmetric_eigenvalues()
            .iter()
            .map(|v| v.abs().sqrt())
            .collect();
        sv.sort_by(f64::total_cmp);
        assert!(sv[2] < 1e-6 * sv[15], "{sv:?}");
        assert!(sv[3] > 1e-3 * sv[15], "{sv:?}");
    }
}
