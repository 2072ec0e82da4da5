//! Task-space rigid-body dynamics (paper eq. 7): Me(qe)·q̈e + Ce(qe, q̇e)·q̇e + Sᵀ·fa = Sᵀ·τa.
//!
//! Each chain is a two-link serial arm in absolute coordinates q = (θa, φ) with the closed-form
//! mass matrix M and Coriolis matrix C of nct.md section 2. The chains are mapped to the
//! end-effector by G = J⁻¹ (q̇ = G·q̇e) and summed by virtual work:
//! Me = Σ GᵀMG + me·I, Ce = Σ Gᵀ(MĠ + CG). One [`Dynamics::evaluate`] call produces Me, Ce, S
//! and the joint rates together, into a caller-owned [`Evaluation`], with no allocation.

use nalgebra::{Matrix2, Matrix3x2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::{ChainPose, KinematicsError, Mechanism};

/// Physical inertial parameters of one chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InertialParameters {
    /// m1 [kg].
    pub active_link_mass_kg: f64,
    /// r1, from A [m].
    pub active_link_com_m: f64,
    /// I1, centroidal [kg·m²].
    pub active_link_inertia_kg_m2: f64,
    /// m2 [kg].
    pub passive_link_mass_kg: f64,
    /// r2, from B [m].
    pub passive_link_com_m: f64,
    /// I2, centroidal [kg·m²].
    pub passive_link_inertia_kg_m2: f64,
    /// Jr = N²·J_rotor, at the joint [kg·m²].
    pub reflected_rotor_inertia_kg_m2: f64,
}

/// The base (identifiable) parameters of one chain [kg·m²].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseParameters {
    /// a1 = I1 + m1 r1² + Jr + m2 l1².
    pub a1: f64,
    /// a2 = I2 + m2 r2².
    pub a2: f64,
    /// a3 = m2 l1 r2.
    pub a3: f64,
}

impl BaseParameters {
    /// Convert physical parameters for an active link of length `active_link_m`.
    pub fn from_physical(p: &InertialParameters, active_link_m: f64) -> Self {
        Self {
            a1: p.active_link_inertia_kg_m2
                + p.active_link_mass_kg * p.active_link_com_m.powi(2)
                + p.reflected_rotor_inertia_kg_m2
                + p.passive_link_mass_kg * active_link_m.powi(2),
            a2: p.passive_link_inertia_kg_m2
                + p.passive_link_mass_kg * p.passive_link_com_m.powi(2),
            a3: p.passive_link_mass_kg * active_link_m * p.passive_link_com_m,
        }
    }
}

/// Everything the controllers and the simulator need at one state, evaluated together.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Per-chain pose.
    pub poses: [ChainPose; 3],
    /// Task-space mass matrix Me [kg].
    pub mass: Matrix2<f64>,
    /// Task-space Coriolis/centrifugal matrix Ce [kg/s].
    pub coriolis: Matrix2<f64>,
    /// Velocity map S (q̇a = S·q̇e) [rad/m].
    pub velocity_map: Matrix3x2<f64>,
    /// Active joint rates θ̇a [rad/s].
    pub active_rates_rad_s: Vector3<f64>,
    /// Absolute passive-link rates φ̇ [rad/s].
    pub passive_rates_rad_s: Vector3<f64>,
}

impl Default for Evaluation {
    fn default() -> Self {
        let pose = ChainPose {
            u_active: Vector2::x(),
            u_passive: Vector2::y(),
            passive_joint_m: Vector2::zeros(),
            sin_passive: 1.0,
            cos_passive: 0.0,
        };
        Self {
            poses: [pose; 3],
            mass: Matrix2::identity(),
            coriolis: Matrix2::zeros(),
            velocity_map: Matrix3x2::zeros(),
            active_rates_rad_s: Vector3::zeros(),
            passive_rates_rad_s: Vector3::zeros(),
        }
    }
}

impl Evaluation {
    /// Kinetic energy ½ q̇eᵀ Me q̇e [J] at velocity `v`.
    pub fn kinetic_energy(&self, v: &Vector2<f64>) -> f64 {
        0.5 * v.dot(&(self.mass * v))
    }

    /// The minimum-norm distribution (Sᵀ)⁺ = S(SᵀS)⁻¹ (3×2): τa = (Sᵀ)⁺·f solves Sᵀτa = f.
    /// Compute it once per cycle when several forces are distributed.
    pub fn torque_distribution(&self) -> Matrix3x2<f64> {
        let s = &self.velocity_map;
        let sts = s.transpose() * s;
        let det = sts.determinant();
        let inv = Matrix2::new(sts[(1, 1)], -sts[(0, 1)], -sts[(1, 0)], sts[(0, 0)]) / det;
        s * inv
    }

    /// Minimum-norm actuator torques for a task-space force: τa = (Sᵀ)⁺·f = S(SᵀS)⁻¹f.
    pub fn distribute(&self, task_force: &Vector2<f64>) -> Vector3<f64> {
        self.torque_distribution() * task_force
    }

    /// Unit vector spanning the null space of Sᵀ (internal forces): n with Sᵀn = 0, |n| = 1.
    pub fn internal_force_direction(&self) -> Vector3<f64> {
        let s = &self.velocity_map;
        let n = s.column(0).cross(&s.column(1));
        n / n.norm()
    }
}

/// The task-space dynamics of a mechanism with given base parameters. Small and `Copy`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Dynamics {
    /// The kinematics.
    pub mechanism: Mechanism,
    /// Base parameters per chain.
    pub chains: [BaseParameters; 3],
    /// Point mass at the end-effector [kg].
    pub end_effector_mass_kg: f64,
}

impl Dynamics {
    /// Dynamics from geometry and parameters.
    pub fn new(
        mechanism: Mechanism,
        chains: [BaseParameters; 3],
        end_effector_mass_kg: f64,
    ) -> Self {
        Self {
            mechanism,
            chains,
            end_effector_mass_kg,
        }
    }

    /// Evaluate Me, Ce, S and the joint rates at position `q` [m] and velocity `qd` [m/s].
    pub fn evaluate(
        &self,
        q: &Vector2<f64>,
        qd: &Vector2<f64>,
        out: &mut Evaluation,
    ) -> Result<(), KinematicsError> {
        let m = &self.mechanism;
        out.poses = m.poses(q)?;
        out.velocity_map = m.velocity_map(&out.poses)?;
        let mut mass = Matrix2::identity() * self.end_effector_mass_kg;
        let mut coriolis = Matrix2::zeros();
        for i in 0..3 {
            let pose = &out.poses[i];
            let (l1, l2) = (m.active_link_m[i], m.passive_link_m[i]);
            let p = &self.chains[i];
            let sb = pose.sin_passive;
            // G = J⁻¹, J = [l1 n(θa), l2 n(φ)]: rows u(φ)ᵀ/(l1 sb) and −u(θa)ᵀ/(l2 sb).
            let g = Matrix2::new(
                pose.u_passive.x / (l1 * sb),
                pose.u_passive.y / (l1 * sb),
                -pose.u_active.x / (l2 * sb),
                -pose.u_active.y / (l2 * sb),
            );
            let rates = g * qd;
            let (ta_dot, phi_dot) = (rates.x, rates.y);
            // J̇ = [−l1 u(θa) θ̇a, −l2 u(φ) φ̇];  Ġ = −G J̇ G.
            let j_dot = Matrix2::from_columns(&[
                -l1 * ta_dot * pose.u_active,
                -l2 * phi_dot * pose.u_passive,
            ]);
            let g_dot = -g * j_dot * g;
            let cb = pose.cos_passive;
            let chain_mass = Matrix2::new(p.a1, p.a3 * cb, p.a3 * cb, p.a2);
            let chain_coriolis = Matrix2::new(0.0, -phi_dot, ta_dot, 0.0) * (p.a3 * sb);
            let gt = g.transpose();
            mass += gt * chain_mass * g;
            coriolis += gt * (chain_mass * g_dot + chain_coriolis * g);
            out.active_rates_rad_s[i] = ta_dot;
            out.passive_rates_rad_s[i] = phi_dot;
        }
        // Symmetrize away rounding so downstream Cholesky-like uses see an exactly symmetric Me.
        let off = 0.5 * (mass[(0, 1)] + mass[(1, 0)]);
        mass[(0, 1)] = off;
        mass[(1, 0)] = off;
        out.mass = mass;
        out.coriolis = coriolis;
        Ok(())
    }

    /// Forward dynamics: q̈e = Me⁻¹(Sᵀ·τnet − Ce·q̇e) for net joint torques τnet = τa − fa [N·m],
    /// plus an external force at the end-effector `external_n` [N].
    pub fn acceleration(
        &self,
        eval: &Evaluation,
        qd: &Vector2<f64>,
        net_torque_nm: &Vector3<f64>,
        external_n: &Vector2<f64>,
    ) -> Vector2<f64> {
        let rhs = eval.velocity_map.transpose() * net_torque_nm - eval.coriolis * qd + external_n;
        let m = &eval.mass;
        let det = m.determinant();
        Vector2::new(
            m[(1, 1)] * rhs.x - m[(0, 1)] * rhs.y,
            m[(0, 0)] * rhs.y - m[(1, 0)] * rhs.x,
        ) / det
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::robot::{RobotDescription, RobotModel};

    fn dynamics() -> Dynamics {
        RobotModel::new(&RobotDescription::default_robot()).dynamics
    }

    fn eval(d: &Dynamics, q: Vector2<f64>, qd: Vector2<f64>) -> Evaluation {
        let mut e = Evaluation::default();
        d.evaluate(&q, &qd, &mut e).unwrap();
        e
    }

    /// A position within 8 cm of the centre (0.29, 0.25) and a velocity up to 1 m/s per axis.
    fn random_state(rng: &mut SplitMix64) -> (Vector2<f64>, Vector2<f64>) {
        let q =
            Vector2::new(0.29, 0.25) + Vector2::new(rng.range(-0.08, 0.08), rng.range(-0.08, 0.08));
        let qd = Vector2::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
        (q, qd)
    }

    /// Ṁe along the motion q̇e, by a central difference of step `h` in time.
    fn mass_derivative(d: &Dynamics, q: Vector2<f64>, qd: Vector2<f64>, h: f64) -> Matrix2<f64> {
        (eval(d, q + h * qd, qd).mass - eval(d, q - h * qd, qd).mass) / (2.0 * h)
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_on_a_grid() {
        let d = dynamics();
        let mut checked = 0;
        for ix in 0..=60 {
            for iy in 0..=60 {
                let q = Vector2::new(0.433 * ix as f64 / 60.0, 0.5 * iy as f64 / 60.0);
                let Ok(poses) = d.mechanism.poses(&q) else {
                    continue;
                };
                if d.mechanism.margins(&poses).min_sin_passive < 1e-3 {
                    continue;
                }
                let e = eval(&d, q, Vector2::zeros());
                assert_eq!(e.mass[(0, 1)], e.mass[(1, 0)]);
                assert!(
                    e.mass[(0, 0)] > 0.0 && e.mass.determinant() > 0.0,
                    "{q:?}: {}",
                    e.mass
                );
                checked += 1;
            }
        }
        assert!(
            checked > 500,
            "only {checked} grid points were in the workspace"
        );
    }

    #[test]
    fn apparent_mass_near_the_centre_is_about_four_kg() {
        let e = eval(&dynamics(), Vector2::new(0.29, 0.25), Vector2::zeros());
        let eig = e.mass.symmetric_eigenvalues();
        for l in eig.iter() {
            assert!((2.5..6.0).contains(l), "eigenvalues {eig:?}");
        }
    }

    /// Ṁe − 2Ce is skew-symmetric along a motion (Ṁe by central differences in time).
    #[test]
    fn mass_derivative_minus_twice_coriolis_is_skew_symmetric() {
        let d = dynamics();
        let mut rng = SplitMix64::new(23);
        for _ in 0..500 {
            let (q, qd) = random_state(&mut rng);
            let m_dot = mass_derivative(&d, q, qd, 1e-6);
            let e = eval(&d, q, qd);
            let n = m_dot - 2.0 * e.coriolis;
            let sym = n + n.transpose();
            assert!(
                sym.norm() < 1e-5 * (1.0 + m_dot.norm()),
                "Ṁ−2C not skew at {q:?}: {n}"
            );
        }
    }

    /// Ce·q̇e = Ṁe·q̇e − ½∇(q̇eᵀMe q̇e): the Coriolis vector from the Lagrangian directly.
    #[test]
    fn coriolis_vector_matches_the_lagrangian() {
        let d = dynamics();
        let mut rng = SplitMix64::new(29);
        for _ in 0..500 {
            let (q, qd) = random_state(&mut rng);
            let h = 1e-6;
            let m_dot = mass_derivative(&d, q, qd, h);
            let energy = |p: Vector2<f64>| qd.dot(&(eval(&d, p, qd).mass * qd));
            let grad = Vector2::new(
                (energy(q + Vector2::x() * h) - energy(q - Vector2::x() * h)) / (2.0 * h),
                (energy(q + Vector2::y() * h) - energy(q - Vector2::y() * h)) / (2.0 * h),
            );
            let expected = m_dot * qd - 0.5 * grad;
            let got = eval(&d, q, qd).coriolis * qd;
            assert!(
                (got - expected).norm() < 1e-5 * (1.0 + expected.norm()),
                "{got} vs {expected}"
            );
        }
    }

    #[test]
    fn distribution_is_a_right_inverse_of_s_transpose_with_minimum_norm() {
        let d = dynamics();
        let e = eval(&d, Vector2::new(0.30, 0.27), Vector2::zeros());
        let f = Vector2::new(3.0, -2.0);
        let tau = e.distribute(&f);
        assert!((e.velocity_map.transpose() * tau - f).norm() < 1e-12);
        let n = e.internal_force_direction();
        assert!((e.velocity_map.transpose() * n).norm() < 1e-12);
        // Minimum norm: no component along the null space.
        assert!(tau.dot(&n).abs() < 1e-12);
    }
}
