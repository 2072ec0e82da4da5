//! Kinematics of the three-chain planar mechanism: inverse and forward kinematics, the velocity
//! map S, passive-joint rates, singularity margins and the workspace (nct.md section 1).
//!
//! The per-chain inverse kinematics works on unit vectors rather than angles: the direction of
//! the active link is the direction A→O rotated by the law-of-cosines angle β, so the hot path
//! (dynamics evaluation, every RK4 stage of the simulator) needs one square root per chain and no
//! trigonometric call. Angles are produced only when asked for ([`Mechanism::joint_angles`]).

use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix2, Matrix3x2, Vector2, Vector3};

/// Unit vector u(θ) = (cos θ, sin θ).
pub fn unit(theta: f64) -> Vector2<f64> {
    let (s, c) = theta.sin_cos();
    Vector2::new(c, s)
}

/// n(θ) = (−sin θ, cos θ), u rotated by +90°.
pub fn normal(u: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-u.y, u.x)
}

/// z-component of the planar cross product a × b.
pub fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Why a kinematic computation has no answer.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub enum KinematicsError {
    /// The point is out of reach of one chain.
    #[error("point ({x:.4}, {y:.4}) m is out of reach of chain {chain}: distance {distance_m:.4} m, reach [{min_m:.4}, {max_m:.4}] m", chain = chain + 1)]
    Unreachable {
        /// Chain index, 0-based.
        chain: usize,
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// |O − A| [m].
        distance_m: f64,
        /// |l1 − l2| [m].
        min_m: f64,
        /// l1 + l2 [m].
        max_m: f64,
    },
    /// A chain is at a serial singularity (sin θb = 0): S is unbounded there.
    #[error("chain {chain} is at a serial singularity (sin θb = {sin_passive:.2e})", chain = chain + 1)]
    Singular {
        /// Chain index, 0-based.
        chain: usize,
        /// sin θb of that chain.
        sin_passive: f64,
    },
    /// An input was NaN or infinite.
    #[error("non-finite input to the kinematics")]
    NonFinite,
    /// Forward kinematics found no consistent end-effector position.
    #[error("forward kinematics did not converge (residual {residual_m:.2e} m)")]
    NoSolution {
        /// Largest |‖O − Bi‖ − l2,i| at the last iterate [m].
        residual_m: f64,
    },
}

/// The pose of one chain for a given end-effector position, as unit vectors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChainPose {
    /// u(θa): direction of the active link.
    pub u_active: Vector2<f64>,
    /// u(φ): direction of the passive link (absolute).
    pub u_passive: Vector2<f64>,
    /// Position of the passive joint B [m].
    pub passive_joint_m: Vector2<f64>,
    /// sin θb, θb = φ − θa.
    pub sin_passive: f64,
    /// cos θb.
    pub cos_passive: f64,
}

impl ChainPose {
    /// The active angle θa in (−π, π] [rad].
    pub fn active_angle(&self) -> f64 {
        self.u_active.y.atan2(self.u_active.x)
    }
    /// The absolute passive-link angle φ in (−π, π] [rad].
    pub fn passive_angle(&self) -> f64 {
        self.u_passive.y.atan2(self.u_passive.x)
    }
}

/// All joint angles of the mechanism [rad].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct JointAngles {
    /// Active angles θa,i (absolute from +x).
    pub active_rad: Vector3<f64>,
    /// Absolute passive-link angles φi.
    pub passive_abs_rad: Vector3<f64>,
    /// Relative passive angles θb,i = φi − θa,i.
    pub passive_rel_rad: Vector3<f64>,
}

/// Singularity margins a configuration must keep.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SingularityMargins {
    /// min over chains of |sin θb| (serial singularities) [-].
    pub min_sin_passive: f64,
    /// σmin(U), U = [u(φ1)ᵀ; u(φ2)ᵀ; u(φ3)ᵀ] (parallel singularity) [-], at most √1.5.
    pub sigma_min_u: f64,
}

impl SingularityMargins {
    /// Whether `self` (measured) respects `required`.
    pub fn satisfies(&self, required: &SingularityMargins) -> bool {
        self.min_sin_passive >= required.min_sin_passive && self.sigma_min_u >= required.sigma_min_u
    }
}

/// A forward-kinematics solution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForwardSolution {
    /// End-effector position [m].
    pub position_m: Vector2<f64>,
    /// Consistency residual max |‖O − Bi‖ − l2,i| [m]: zero for consistent encoders.
    pub residual_m: f64,
    /// Gauss–Newton iterations used (0 for the closed form).
    pub iterations: u32,
}

/// Smallest value of |sin θb| treated as non-singular when dividing.
const SINGULAR_EPS: f64 = 1e-9;

/// The geometry of the three chains. Small and `Copy`: every part of the system may own one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mechanism {
    /// Actuated joints A1..A3 [m].
    pub base_m: [Vector2<f64>; 3],
    /// Active link lengths l1 [m].
    pub active_link_m: [f64; 3],
    /// Passive link lengths l2 [m].
    pub passive_link_m: [f64; 3],
    /// Working modes σ (±1).
    pub working_mode: [f64; 3],
}

impl Mechanism {
    /// Whether all passive links have the same length (then forward kinematics is closed form).
    pub fn equal_passive_links(&self) -> bool {
        let l = self.passive_link_m;
        (l[0] - l[1]).abs() < 1e-12 && (l[0] - l[2]).abs() < 1e-12
    }

    /// Inverse kinematics of chain `i` at `o`.
    pub fn chain_pose(&self, i: usize, o: &Vector2<f64>) -> Result<ChainPose, KinematicsError> {
        let (l1, l2) = (self.active_link_m[i], self.passive_link_m[i]);
        let d = o - self.base_m[i];
        let rho = d.norm();
        let (min_m, max_m) = ((l1 - l2).abs(), l1 + l2);
        if !rho.is_finite() {
            return Err(KinematicsError::NonFinite);
        }
        // A tiny tolerance keeps the exact boundary reachable despite rounding.
        if rho > max_m * (1.0 + 1e-12) || rho < min_m * (1.0 - 1e-12) || rho == 0.0 {
            return Err(KinematicsError::Unreachable {
                chain: i,
                x: o.x,
                y: o.y,
                distance_m: rho,
                min_m,
                max_m,
            });
        }
        let d_hat = d / rho;
        // β: angle between A→O and A→B (law of cosines), θa = γ + σβ.
        let cos_beta = ((l1 * l1 + rho * rho - l2 * l2) / (2.0 * l1 * rho)).clamp(-1.0, 1.0);
        let sin_beta = self.working_mode[i] * (1.0 - cos_beta * cos_beta).max(0.0).sqrt();
        let u_active = Vector2::new(
            d_hat.x * cos_beta - d_hat.y * sin_beta,
            d_hat.x * sin_beta + d_hat.y * cos_beta,
        );
        let passive_joint_m = self.base_m[i] + l1 * u_active;
        let u_passive = (o - passive_joint_m) / l2;
        Ok(ChainPose {
            u_active,
            u_passive,
            passive_joint_m,
            sin_passive: cross(&u_active, &u_passive),
            cos_passive: u_active.dot(&u_passive),
        })
    }

    /// Inverse kinematics of all three chains.
    pub fn poses(&self, o: &Vector2<f64>) -> Result<[ChainPose; 3], KinematicsError> {
        Ok([
            self.chain_pose(0, o)?,
            self.chain_pose(1, o)?,
            self.chain_pose(2, o)?,
        ])
    }

    /// Joint angles at `o`. With `previous`, each angle is unwrapped to the branch nearest the
    /// previous one, so angles stay continuous along a motion (θa crosses ±π on the paper's paths).
    pub fn joint_angles(
        &self,
        o: &Vector2<f64>,
        previous: Option<&JointAngles>,
    ) -> Result<JointAngles, KinematicsError> {
        let poses = self.poses(o)?;
        let mut angles = JointAngles::default();
        for (i, pose) in poses.iter().enumerate() {
            let mut active = pose.active_angle();
            let mut passive = pose.passive_angle();
            if let Some(prev) = previous {
                active = unwrap_near(active, prev.active_rad[i]);
                passive = unwrap_near(passive, prev.passive_abs_rad[i]);
            }
            angles.active_rad[i] = active;
            angles.passive_abs_rad[i] = passive;
            angles.passive_rel_rad[i] = wrap_to_pi(passive - active);
        }
        Ok(angles)
    }

    /// Passive joints B from the active angles [m].
    pub fn passive_joints(&self, active_rad: &Vector3<f64>) -> [Vector2<f64>; 3] {
        [0, 1, 2].map(|i| self.base_m[i] + self.active_link_m[i] * unit(active_rad[i]))
    }

    /// Forward kinematics from the three active (encoder) angles.
    ///
    /// With equal passive links O is the circumcentre of B1B2B3 (a 2×2 linear solve); otherwise
    /// Gauss–Newton on Σ(‖O − Bi‖ − l2,i)² from `guess` (or the circumcentre). The residual is a
    /// consistency check of the three encoders.
    pub fn forward(
        &self,
        active_rad: &Vector3<f64>,
        guess: Option<&Vector2<f64>>,
    ) -> Result<ForwardSolution, KinematicsError> {
        if !active_rad.iter().all(|a| a.is_finite()) {
            return Err(KinematicsError::NonFinite);
        }
        let b = self.passive_joints(active_rad);
        let residual = |o: &Vector2<f64>| {
            (0..3)
                .map(|i| ((o - b[i]).norm() - self.passive_link_m[i]).abs())
                .fold(0.0, f64::max)
        };
        let circumcentre = circumcentre(&b);
        if self.equal_passive_links() {
            let o = circumcentre.ok_or(KinematicsError::NoSolution {
                residual_m: f64::INFINITY,
            })?;
            return Ok(ForwardSolution {
                position_m: o,
                residual_m: residual(&o),
                iterations: 0,
            });
        }
        let mut o = match (guess, circumcentre) {
            (Some(g), _) if g.iter().all(|v| v.is_finite()) => *g,
            (_, Some(c)) => c,
            _ => (b[0] + b[1] + b[2]) / 3.0,
        };
        for iteration in 1..=50 {
            // r_i = ‖O − B_i‖ − l2,i ; ∂r_i/∂O = (O − B_i)ᵀ / ‖O − B_i‖
            let mut jtj = Matrix2::zeros();
            let mut jtr = Vector2::zeros();
            for i in 0..3 {
                let d = o - b[i];
                let n = d.norm().max(1e-12);
                let g = d / n;
                let r = n - self.passive_link_m[i];
                jtj += g * g.transpose();
                jtr += g * r;
            }
            let step = jtj.try_inverse().ok_or(KinematicsError::NoSolution {
                residual_m: residual(&o),
            })? * jtr;
            o -= step;
            if step.norm() < 1e-14 {
                return Ok(ForwardSolution {
                    position_m: o,
                    residual_m: residual(&o),
                    iterations: iteration,
                });
            }
        }
        Ok(ForwardSolution {
            position_m: o,
            residual_m: residual(&o),
            iterations: 50,
        })
    }

    /// The velocity map S (3×2): q̇a = S·q̇e, rows u(φi)ᵀ/(l1 sin θb,i).
    pub fn velocity_map(&self, poses: &[ChainPose; 3]) -> Result<Matrix3x2<f64>, KinematicsError> {
        let mut s = Matrix3x2::zeros();
        for (i, pose) in poses.iter().enumerate() {
            if pose.sin_passive.abs() < SINGULAR_EPS {
                return Err(KinematicsError::Singular {
                    chain: i,
                    sin_passive: pose.sin_passive,
                });
            }
            let row = pose.u_passive / (self.active_link_m[i] * pose.sin_passive);
            s[(i, 0)] = row.x;
            s[(i, 1)] = row.y;
        }
        Ok(s)
    }

    /// Absolute passive-link rates φ̇i = −u(θa,i)·ẋ / (l2 sin θb,i) [rad/s].
    pub fn passive_rates(&self, poses: &[ChainPose; 3], velocity: &Vector2<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            -poses[i].u_active.dot(velocity) / (self.passive_link_m[i] * poses[i].sin_passive)
        })
    }

    /// Singularity margins at a pose.
    pub fn margins(&self, poses: &[ChainPose; 3]) -> SingularityMargins {
        let min_sin_passive = poses
            .iter()
            .map(|p| p.sin_passive.abs())
            .fold(f64::INFINITY, f64::min);
        // σmin(U)² is the smaller eigenvalue of UᵀU = Σ u uᵀ (2×2, symmetric).
        let mut utu = Matrix2::zeros();
        for p in poses {
            utu += p.u_passive * p.u_passive.transpose();
        }
        let half_trace = 0.5 * (utu[(0, 0)] + utu[(1, 1)]);
        let det = utu.determinant();
        let lambda_min = half_trace - (half_trace * half_trace - det).max(0.0).sqrt();
        SingularityMargins {
            min_sin_passive,
            sigma_min_u: lambda_min.max(0.0).sqrt(),
        }
    }

    /// Whether every chain reaches `o`.
    pub fn contains(&self, o: &Vector2<f64>) -> bool {
        self.poses(o).is_ok()
    }

    /// Whether every chain reaches `o` and the margins there satisfy `required`.
    pub fn contains_with_margins(&self, o: &Vector2<f64>, required: &SingularityMargins) -> bool {
        self.poses(o)
            .map(|p| self.margins(&p).satisfies(required))
            .unwrap_or(false)
    }

    /// Some point reachable by all chains, found on a grid over the bases' reach; `None` if the
    /// bases and links leave no workspace. Construction-time only (it samples ~10⁴ points).
    pub fn find_workspace_point(&self) -> Option<Vector2<f64>> {
        let reach = (0..3)
            .map(|i| self.active_link_m[i] + self.passive_link_m[i])
            .fold(0.0, f64::max);
        let (mut lo, mut hi) = (self.base_m[0], self.base_m[0]);
        for b in &self.base_m {
            lo = lo.inf(b);
            hi = hi.sup(b);
        }
        lo -= Vector2::repeat(reach);
        hi += Vector2::repeat(reach);
        let n = 120;
        for ix in 0..=n {
            for iy in 0..=n {
                let p = Vector2::new(
                    lo.x + (hi.x - lo.x) * ix as f64 / n as f64,
                    lo.y + (hi.y - lo.y) * iy as f64 / n as f64,
                );
                if self.contains(&p) {
                    return Some(p);
                }
            }
        }
        None
    }
}

/// Circumcentre of three points, or `None` when they are collinear.
fn circumcentre(b: &[Vector2<f64>; 3]) -> Option<Vector2<f64>> {
    // 2(Bj − B1)·O = |Bj|² − |B1|², j = 2, 3
    let a = Matrix2::new(
        2.0 * (b[1].x - b[0].x),
        2.0 * (b[1].y - b[0].y),
        2.0 * (b[2].x - b[0].x),
        2.0 * (b[2].y - b[0].y),
    );
    let rhs = Vector2::new(
        b[1].norm_squared() - b[0].norm_squared(),
        b[2].norm_squared() - b[0].norm_squared(),
    );
    let det = a.determinant();
    if det.abs() < 1e-15 {
        return None;
    }
    Some(Vector2::new(
        (rhs.x * a[(1, 1)] - a[(0, 1)] * rhs.y) / det,
        (a[(0, 0)] * rhs.y - a[(1, 0)] * rhs.x) / det,
    ))
}

/// Wrap an angle to (−π, π].
pub fn wrap_to_pi(angle: f64) -> f64 {
    let wrapped = angle - TAU * ((angle + PI) / TAU).floor();
    if wrapped <= -PI {
        wrapped + TAU
    } else {
        wrapped
    }
}

/// The branch of `angle` (± 2πk) nearest `reference`.
pub fn unwrap_near(angle: f64, reference: f64) -> f64 {
    angle + TAU * ((reference - angle) / TAU).round()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::robot::RobotDescription;

    fn mechanism() -> Mechanism {
        RobotDescription::default_robot().mechanism()
    }

    fn random_reachable(m: &Mechanism, rng: &mut SplitMix64) -> Vector2<f64> {
        loop {
            let p = Vector2::new(rng.range(0.0, 0.433), rng.range(0.0, 0.5));
            if let Ok(poses) = m.poses(&p)
                && m.margins(&poses).min_sin_passive > 0.05
            {
                return p;
            }
        }
    }

    fn both_modes() -> [Mechanism; 2] {
        let plus = mechanism();
        let mut minus = plus;
        minus.working_mode = [-1.0; 3];
        [plus, minus]
    }

    #[test]
    fn ik_matches_the_closed_angle_form() {
        // θb = −σ acos(cos θb), θa = γ − atan2(l2 sin θb, l1 + l2 cos θb) (nct.md).
        let mut rng = SplitMix64::new(3);
        for m in both_modes() {
            for _ in 0..1000 {
                let o = random_reachable(&m, &mut rng);
                let angles = m.joint_angles(&o, None).unwrap();
                for i in 0..3 {
                    let (l1, l2) = (m.active_link_m[i], m.passive_link_m[i]);
                    let d = o - m.base_m[i];
                    let cos_b = (d.norm_squared() - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
                    let theta_b = -m.working_mode[i] * cos_b.acos();
                    let theta_a =
                        d.y.atan2(d.x) - (l2 * theta_b.sin()).atan2(l1 + l2 * theta_b.cos());
                    assert!(wrap_to_pi(angles.active_rad[i] - theta_a).abs() < 1e-9);
                    assert!(wrap_to_pi(angles.passive_rel_rad[i] - theta_b).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn ik_fk_round_trip_in_both_symmetric_modes() {
        let mut rng = SplitMix64::new(11);
        for m in both_modes() {
            for _ in 0..10_000 {
                let o = random_reachable(&m, &mut rng);
                let angles = m.joint_angles(&o, None).unwrap();
                let fk = m.forward(&angles.active_rad, None).unwrap();
                assert!(
                    (fk.position_m - o).norm() < 1e-9,
                    "{o:?} -> {:?}",
                    fk.position_m
                );
                assert!(fk.residual_m < 1e-9);
            }
        }
    }

    #[test]
    fn gauss_newton_fk_for_unequal_passive_links() {
        let mut m = mechanism();
        m.passive_link_m = [0.244, 0.26, 0.23];
        assert!(!m.equal_passive_links());
        let mut rng = SplitMix64::new(5);
        for _ in 0..2000 {
            let o = random_reachable(&m, &mut rng);
            let angles = m.joint_angles(&o, None).unwrap();
            let guess = o + Vector2::new(rng.range(-0.01, 0.01), rng.range(-0.01, 0.01));
            let fk = m.forward(&angles.active_rad, Some(&guess)).unwrap();
            assert!((fk.position_m - o).norm() < 1e-9, "{o:?} -> {fk:?}");
            assert!(fk.iterations > 0);
        }
    }

    #[test]
    fn fk_residual_flags_inconsistent_encoders() {
        let m = mechanism();
        let o = Vector2::new(0.29, 0.25);
        let mut angles = m.joint_angles(&o, None).unwrap();
        assert!(m.forward(&angles.active_rad, None).unwrap().residual_m < 1e-12);
        angles.active_rad[1] += 0.01;
        assert!(m.forward(&angles.active_rad, None).unwrap().residual_m > 1e-4);
    }

    #[test]
    fn velocity_map_matches_finite_differences_of_ik() {
        let mut rng = SplitMix64::new(17);
        for m in both_modes() {
            let mut previous = None;
            for _ in 0..2000 {
                let o = random_reachable(&m, &mut rng);
                let poses = m.poses(&o).unwrap();
                let s = m.velocity_map(&poses).unwrap();
                let v = Vector2::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
                let h = 1e-6;
                let plus = m.joint_angles(&(o + h * v), None).unwrap();
                let minus = m.joint_angles(&(o - h * v), None).unwrap();
                let fd_active = (plus.active_rad - minus.active_rad).map(wrap_to_pi) / (2.0 * h);
                let fd_passive =
                    (plus.passive_abs_rad - minus.passive_abs_rad).map(wrap_to_pi) / (2.0 * h);
                let scale = 1.0 + fd_active.norm();
                assert!(
                    (s * v - fd_active).norm() < 1e-5 * scale,
                    "S·v {:?} fd {:?}",
                    s * v,
                    fd_active
                );
                let passive = m.passive_rates(&poses, &v);
                assert!((passive - fd_passive).norm() < 1e-5 * (1.0 + fd_passive.norm()));
                previous = Some(o);
            }
            assert!(previous.is_some());
        }
    }

    #[test]
    fn angles_stay_continuous_across_pi() {
        // Chain 3's base is above the paper's circle; walk a circle around the workspace centre
        // and check that no unwrapped angle jumps.
        let m = mechanism();
        let mut prev = m.joint_angles(&Vector2::new(0.35, 0.25), None).unwrap();
        let mut crossed = false;
        for k in 1..=2000 {
            let t = TAU * k as f64 / 2000.0;
            let o = Vector2::new(0.29, 0.25) + 0.06 * unit(t);
            let next = m.joint_angles(&o, Some(&prev)).unwrap();
            for i in 0..3 {
                assert!((next.active_rad[i] - prev.active_rad[i]).abs() < 0.01);
                assert!((next.passive_abs_rad[i] - prev.passive_abs_rad[i]).abs() < 0.02);
                crossed |= next.active_rad[i].abs() > PI || next.passive_abs_rad[i].abs() > PI;
            }
            prev = next;
        }
        assert!(crossed, "the test path should take an angle across ±π");
    }

    #[test]
    fn margins_are_best_near_the_centroid() {
        let m = mechanism();
        let centre = m.margins(&m.poses(&Vector2::new(0.29, 0.25)).unwrap());
        assert!(centre.sigma_min_u > 1.1, "{centre:?}");
        assert!(centre.min_sin_passive > 0.8, "{centre:?}");
        // Near the boundary of chain 1's reach the serial margin collapses.
        let edge = m.margins(&m.poses(&Vector2::new(0.4879, 0.25)).unwrap());
        assert!(edge.min_sin_passive < 0.05, "{edge:?}");
    }

    #[test]
    fn unreachable_point_names_the_chain() {
        let m = mechanism();
        match m.poses(&Vector2::new(-0.3, 0.25)) {
            Err(KinematicsError::Unreachable { chain, .. }) => assert!(chain == 1 || chain == 2),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            m.poses(&Vector2::new(f64::NAN, 0.0)).unwrap_err(),
            KinematicsError::NonFinite
        );
    }

    #[test]
    fn wrap_and_unwrap() {
        assert!((wrap_to_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_to_pi(-PI) - PI).abs() < 1e-12);
        assert!((unwrap_near(-3.1, 3.1) - (-3.1 + TAU)).abs() < 1e-12);
    }
}
