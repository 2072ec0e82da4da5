//! The time-optimal parametrization of one move under the actuators' torque limits, by
//! reachability analysis (TOPP-RA, Pham & Pham 2018) on a grid of arc length.
//!
//! Along the path p(s), with u = s̈ and x = ṡ², the end-effector acceleration is
//! ẍ = p′u + p″x, and the task-space model gives the actuator torques through the controller's
//! minimum-norm distribution D = (Sᵀ)⁺: τ = D(Me p′)·u + D(Me p″ + Ce(p, p′)p′)·x + f, with Ce
//! linear in the velocity. Each limit is then linear in (u, x) at a grid point:
//! - |τᵢ| ≤ τmax for the three actuators;
//! - |ẍ| ≤ amax as the inscribed 32-gon of the disc (|⟨ẍ, dₖ⟩| ≤ amax·cos(π/32), 16 directions);
//! - ṡ ≤ the path speed and the feed, and |θ̇ᵢ| = |(S p′)ᵢ|·ṡ ≤ ωmax, as bounds on x.
//!
//! Friction: Coulomb fc·sgn(θ̇) is a constant (its sign is that of S p′, ṡ > 0), exact. Viscous
//! fv·θ̇ = fv(S p′)·√x is not linear in x; it is bounded from above by the tangent of √x at a
//! first pass's x̄ (√x ≤ (x + x̄)/(2√x̄), concave), so the second pass's limits are never
//! optimistic, and from below by 0.
//!
//! The backward pass finds at each grid point the largest x from which the rest of the move can
//! still stop at its end (the controllable set, [0, x̂ᵢ]); the forward pass then takes the
//! largest s̈ that stays within them, from rest. x = ṡ² changes linearly over an interval
//! (x_{i+1} = xᵢ + 2Δs·uᵢ); the time follows as Σ 2Δs/(√xᵢ + √x_{i+1}). The limits are kept
//! at both ends of each interval (the interpolation scheme).

use nalgebra::{Matrix3x2, Vector2, Vector3};

use super::geometry::CappedPiece;
use crate::dynamics::Evaluation;
use crate::robot::RobotModel;
use crate::trajectory::GridTiming;

/// Grid spacing aimed at [m].
pub const GRID_STEP_M: f64 = 5e-4;
/// Most grid intervals in one move.
pub const MAX_GRID_INTERVALS: usize = 40_000;
/// Directions of the acceleration polygon (each gives two half-planes).
const ACCEL_DIRECTIONS: usize = 16;

/// The limits one pass keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstraintLimits {
    /// |τᵢ| bound [N·m] (the torque limit times the margin).
    pub torque_nm: f64,
    /// |ẍ| bound [m/s²].
    pub acceleration_m_s2: f64,
    /// ṡ bound [m/s] (before the feed).
    pub speed_m_s: f64,
    /// |θ̇ᵢ| bound [rad/s].
    pub joint_speed_rad_s: f64,
}

/// Why a move cannot be timed.
#[derive(Debug, Clone, PartialEq)]
pub struct ToppError {
    /// Index of the piece where it happened.
    pub piece: usize,
    /// Arc length along the move [m].
    pub s_m: f64,
    /// The point [m].
    pub position_m: Vector2<f64>,
    /// In words.
    pub message: String,
}

/// `a·u + b·x ≤ c`.
#[derive(Debug, Clone, Copy)]
struct Row {
    a: f64,
    b: f64,
    c: f64,
}

/// Per grid point: its rows, the bound on x, and the viscous terms' data.
struct GridPoint {
    s_m: f64,
    rows: std::ops::Range<usize>,
    x_max: f64,
}

/// The actuator torques the model predicts at a task-space state: τ = D(Me·ẍ + Ce·ẋ) + f(θ̇),
/// with the minimum-norm distribution the controllers use and Coulomb's exact sign.
pub fn model_torque(
    model: &RobotModel,
    position_m: &Vector2<f64>,
    velocity_m_s: &Vector2<f64>,
    acceleration_m_s2: &Vector2<f64>,
    eval: &mut Evaluation,
) -> Result<Vector3<f64>, crate::kinematics::KinematicsError> {
    model.dynamics.evaluate(position_m, velocity_m_s, eval)?;
    let force = eval.mass * acceleration_m_s2 + eval.coriolis * velocity_m_s;
    let rates = eval.active_rates_rad_s;
    let f = &model.friction;
    let friction = Vector3::from_fn(|i, _| {
        let sign = if rates[i] > 0.0 {
            1.0
        } else if rates[i] < 0.0 {
            -1.0
        } else {
            0.0
        };
        f.coulomb_nm[i] * sign + f.viscous_nm_s_per_rad[i] * rates[i]
    });
    Ok(eval.torque_distribution() * force + friction)
}

struct Coefficients {
    a: Vector3<f64>,
    b: Vector3<f64>,
    coulomb: Vector3<f64>,
    /// fv·(S p′)ᵢ: the viscous torque per unit ṡ.
    viscous: Vector3<f64>,
    joint_rate: Vector3<f64>,
    tangent: Vector2<f64>,
    curvature: Vector2<f64>,
}

fn coefficients(
    model: &RobotModel,
    piece: &CappedPiece,
    u_m: f64,
    eval: &mut Evaluation,
) -> Result<(Coefficients, Vector2<f64>), String> {
    let p = piece.placed.piece.at(u_m);
    model
        .dynamics
        .evaluate(&p.position_m, &p.tangent, eval)
        .map_err(|e| format!("the path leaves the workspace: {e}"))?;
    let d: Matrix3x2<f64> = eval.torque_distribution();
    let me_t = eval.mass * p.tangent;
    let a = d * me_t;
    let b = d * (eval.mass * p.curvature_per_m + eval.coriolis * p.tangent);
    let rate = eval.active_rates_rad_s;
    let f = &model.friction;
    let coulomb = Vector3::from_fn(|i, _| {
        if rate[i].abs() < 1e-12 {
            0.0
        } else {
            f.coulomb_nm[i] * rate[i].signum()
        }
    });
    let viscous = Vector3::from_fn(|i, _| f.viscous_nm_s_per_rad[i] * rate[i]);
    Ok((
        Coefficients {
            a,
            b,
            coulomb,
            viscous,
            joint_rate: rate,
            tangent: p.tangent,
            curvature: p.curvature_per_m,
        },
        p.position_m,
    ))
}

/// The rows of one piece's limits at one point. `x_bar`: the first pass's x there, for the
/// viscous tangent (`None`: first pass, viscous left out).
fn push_rows(k: &Coefficients, limits: &ConstraintLimits, x_bar: Option<f64>, rows: &mut Vec<Row>) {
    for i in 0..3 {
        // Viscous magnitude ≤ m·(x + x̄)/(2√x̄) = m/(2√x̄)·x + m√x̄/2.
        let (vb, vc) = match x_bar {
            Some(xb) if k.viscous[i] != 0.0 => {
                let xb = xb.max(1e-4);
                let m = k.viscous[i].abs();
                (m / (2.0 * xb.sqrt()), m * xb.sqrt() / 2.0)
            }
            _ => (0.0, 0.0),
        };
        let up = k.viscous[i] > 0.0;
        let down = k.viscous[i] < 0.0;
        // τ ≤ T (the viscous term adds when positive).
        rows.push(Row {
            a: k.a[i],
            b: k.b[i] + if up { vb } else { 0.0 },
            c: limits.torque_nm - k.coulomb[i] - if up { vc } else { 0.0 },
        });
        // −τ ≤ T.
        rows.push(Row {
            a: -k.a[i],
            b: -k.b[i] + if down { vb } else { 0.0 },
            c: limits.torque_nm + k.coulomb[i] - if down { vc } else { 0.0 },
        });
    }
    let bound =
        limits.acceleration_m_s2 * (std::f64::consts::PI / (2 * ACCEL_DIRECTIONS) as f64).cos();
    for j in 0..ACCEL_DIRECTIONS {
        let angle = std::f64::consts::PI * j as f64 / ACCEL_DIRECTIONS as f64;
        let d = Vector2::new(angle.cos(), angle.sin());
        let (a, b) = (k.tangent.dot(&d), k.curvature.dot(&d));
        rows.push(Row { a, b, c: bound });
        rows.push(Row {
            a: -a,
            b: -b,
            c: bound,
        });
    }
}

fn x_bound(k: &Coefficients, limits: &ConstraintLimits, cap: Option<f64>) -> f64 {
    let v = cap.map_or(limits.speed_m_s, |c| c.min(limits.speed_m_s));
    let mut x = v * v;
    for i in 0..3 {
        let r = k.joint_rate[i].abs();
        if r > 0.0 {
            x = x.min((limits.joint_speed_rad_s / r).powi(2));
        }
    }
    x
}

/// The smallest upper bound the rows put on u at `x`.
fn upper_u(rows: &[Row], x: f64) -> f64 {
    rows.iter()
        .filter(|r| r.a > 1e-12)
        .map(|r| (r.c - r.b * x) / r.a)
        .fold(f64::INFINITY, f64::min)
}

struct Grid {
    points: Vec<GridPoint>,
    rows: Vec<Row>,
}

fn build_grid(
    model: &RobotModel,
    pieces: &[CappedPiece],
    length_m: f64,
    limits: &ConstraintLimits,
    x_bar: Option<&[f64]>,
) -> Result<Grid, ToppError> {
    let step = GRID_STEP_M.max(length_m / MAX_GRID_INTERVALS as f64);
    let mut points: Vec<GridPoint> = Vec::new();
    let mut rows = Vec::new();
    let mut eval = Evaluation::default();
    let mut add = |points: &mut Vec<GridPoint>,
                   rows: &mut Vec<Row>,
                   s_m: f64,
                   at: &[(usize, f64)]|
     -> Result<(), ToppError> {
        let start = rows.len();
        let mut x_max = f64::INFINITY;
        let xb = x_bar.map(|xb| xb[points.len()]);
        for &(k, u) in at {
            let (c, position_m) =
                coefficients(model, &pieces[k], u, &mut eval).map_err(|message| ToppError {
                    piece: k,
                    s_m,
                    position_m: pieces[k].placed.piece.at(u).position_m,
                    message,
                })?;
            if c.coulomb.iter().any(|f| f.abs() >= limits.torque_nm) {
                return Err(ToppError {
                    piece: k,
                    s_m,
                    position_m,
                    message: format!(
                        "the friction torque reaches the torque limit there ({:.3} N·m)",
                        limits.torque_nm
                    ),
                });
            }
            push_rows(&c, limits, xb, rows);
            x_max = x_max.min(x_bound(&c, limits, pieces[k].cap_m_s));
        }
        points.push(GridPoint {
            s_m,
            rows: start..rows.len(),
            x_max,
        });
        Ok(())
    };
    for (k, p) in pieces.iter().enumerate() {
        let len = p.placed.piece.length_m();
        let n = ((len / step).ceil() as usize).max(2);
        // The boundary with the previous piece carries both pieces' limits.
        let first = if k == 0 {
            add(&mut points, &mut rows, 0.0, &[(0, 0.0)])?;
            1
        } else {
            1
        };
        for j in first..=n {
            let u = len * j as f64 / n as f64;
            let s = p.placed.start_m + u;
            if j == n && k + 1 < pieces.len() {
                add(&mut points, &mut rows, s, &[(k, len), (k + 1, 0.0)])?;
            } else {
                add(&mut points, &mut rows, s.min(length_m), &[(k, u)])?;
            }
        }
    }
    // Interpolation (as toppra's default scheme): each interval's (u, x) also keeps the next
    // point's limits at the x it arrives with, x + 2Δs·u, so the limits hold at both ends of
    // every interval and not only where it starts.
    let mut interpolated = Vec::with_capacity(2 * rows.len());
    let mut ranges = Vec::with_capacity(points.len());
    for i in 0..points.len() {
        let start = interpolated.len();
        interpolated.extend_from_slice(&rows[points[i].rows.clone()]);
        if let Some(next) = points.get(i + 1) {
            let two_ds = 2.0 * (next.s_m - points[i].s_m);
            interpolated.extend(rows[next.rows.clone()].iter().map(|r| Row {
                a: r.a + two_ds * r.b,
                b: r.b,
                c: r.c,
            }));
        }
        ranges.push(start..interpolated.len());
    }
    for (p, r) in points.iter_mut().zip(ranges) {
        p.rows = r;
    }
    Ok(Grid {
        points,
        rows: interpolated,
    })
}

/// The largest x in [0, x_max] from which u exists with `rows` and x + 2Δs·u ∈ [0, next_hi].
///
/// For a given x the rows bound u between L(x) (the largest of the lower bounds, convex in x)
/// and U(x) (the smallest upper bound, concave); g = U − L is concave and piecewise linear, so
/// Newton's method from the right end of the interval falls monotonically onto its last root
/// in a few steps (each lands on a new piece). Bisection takes over should rounding stall it.
fn controllable_max(rows: &[Row], x_max: f64, ds: f64, next_hi: f64) -> Option<f64> {
    let two_ds = 2.0 * ds;
    // The transition to the next point: u ≤ (next_hi − x)/2Δs and u ≥ −x/2Δs.
    let transition = [
        Row {
            a: two_ds,
            b: 1.0,
            c: next_hi,
        },
        Row {
            a: -two_ds,
            b: -1.0,
            c: 0.0,
        },
    ];
    let (mut x_lo, mut x_hi) = (0.0f64, x_max);
    for r in rows {
        if r.a.abs() <= 1e-12 {
            if r.b > 0.0 {
                x_hi = x_hi.min(r.c / r.b);
            } else if r.b < 0.0 {
                x_lo = x_lo.max(r.c / r.b);
            } else if r.c < 0.0 {
                return None;
            }
        }
    }
    if x_lo > 0.0 || x_hi < 0.0 {
        return None;
    }
    // g(x) = U(x) − L(x) and its slope on the active pieces.
    let g = |x: f64| -> (f64, f64) {
        let (mut upper, mut upper_slope) = (f64::INFINITY, 0.0);
        let (mut lower, mut lower_slope) = (f64::NEG_INFINITY, 0.0);
        for r in rows.iter().chain(&transition) {
            if r.a > 1e-12 {
                let v = (r.c - r.b * x) / r.a;
                if v < upper {
                    upper = v;
                    upper_slope = -r.b / r.a;
                }
            } else if r.a < -1e-12 {
                let v = (r.c - r.b * x) / r.a;
                if v > lower {
                    lower = v;
                    lower_slope = -r.b / r.a;
                }
            }
        }
        (upper - lower, upper_slope - lower_slope)
    };
    let tolerance = |x: f64| -1e-12 * (1.0 + x.abs());
    if g(0.0).0 < tolerance(0.0) {
        return None;
    }
    let mut x = x_hi;
    for _ in 0..64 {
        let (value, slope) = g(x);
        if value >= tolerance(x) {
            return Some(x);
        }
        let next = x - value / slope;
        if !(slope < 0.0 && next < x && next.is_finite()) {
            break;
        }
        x = next.max(0.0);
    }
    // Rounding stalled Newton's steps: halve the interval instead.
    let (mut lo, mut hi) = (0.0, x);
    for _ in 0..44 {
        let mid = 0.5 * (lo + hi);
        if g(mid).0 >= tolerance(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

fn one_pass(grid: &Grid) -> Result<Vec<f64>, usize> {
    let n = grid.points.len();
    let mut hi = vec![0.0; n];
    for i in (0..n - 1).rev() {
        let p = &grid.points[i];
        let ds = grid.points[i + 1].s_m - p.s_m;
        hi[i] = controllable_max(&grid.rows[p.rows.clone()], p.x_max, ds, hi[i + 1]).ok_or(i)?;
    }
    let mut x = vec![0.0; n];
    for i in 0..n - 1 {
        let p = &grid.points[i];
        let ds = grid.points[i + 1].s_m - p.s_m;
        let reach = (hi[i + 1] - x[i]) / (2.0 * ds);
        // The rows' upper bound on u even where rounding leaves x a hair outside the set (a
        // lower bound a hair above it): never more acceleration than the limits allow.
        let u = upper_u(&grid.rows[p.rows.clone()], x[i]).min(reach);
        x[i + 1] = (x[i] + 2.0 * ds * u).clamp(0.0, hi[i + 1]);
    }
    Ok(x)
}

/// The time-optimal timing of a move (rest to rest) within `limits`.
pub fn time_optimal(
    model: &RobotModel,
    pieces: &[CappedPiece],
    length_m: f64,
    limits: &ConstraintLimits,
) -> Result<GridTiming, ToppError> {
    let infeasible = |grid: &Grid, i: usize| {
        let s_m = grid.points[i].s_m;
        let piece = pieces
            .partition_point(|p| p.placed.start_m <= s_m)
            .saturating_sub(1);
        let at = &pieces[piece].placed;
        ToppError {
            piece,
            s_m,
            position_m: at.piece.at(s_m - at.start_m).position_m,
            message: "no motion keeps the limits here (the torque limit cannot hold the robot on the path)"
                .into(),
        }
    };
    let grid = build_grid(model, pieces, length_m, limits, None)?;
    let mut x = one_pass(&grid).map_err(|i| infeasible(&grid, i))?;
    let viscous = model
        .friction
        .viscous_nm_s_per_rad
        .iter()
        .any(|v| *v != 0.0);
    let s: Vec<f64> = grid.points.iter().map(|p| p.s_m).collect();
    if viscous {
        let second = build_grid(model, pieces, length_m, limits, Some(&x))?;
        x = one_pass(&second).map_err(|i| infeasible(&second, i))?;
    }
    let speeds = x.iter().map(|x| x.max(0.0).sqrt()).collect();
    Ok(GridTiming::from_speeds(s, speeds))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::program::geometry::CappedPiece;
    use crate::robot::RobotDescription;
    use crate::trajectory::{Piece, PlacedPiece};

    fn piece(p: Piece, cap: Option<f64>) -> CappedPiece {
        CappedPiece {
            placed: PlacedPiece {
                start_m: 0.0,
                piece: p,
                line: 1,
                column: 1,
            },
            cap_m_s: cap,
        }
    }

    fn frictionless() -> RobotModel {
        let mut m = RobotModel::new(&RobotDescription::default_robot());
        m.friction = crate::friction::JointFriction::NONE;
        m
    }

    fn loose(torque_nm: f64) -> ConstraintLimits {
        ConstraintLimits {
            torque_nm,
            acceleration_m_s2: 1e6,
            speed_m_s: 1e3,
            joint_speed_rad_s: 1e6,
        }
    }

    #[test]
    fn a_speed_cap_alone_gives_the_bang_cruise_bang_of_the_acceleration_limit() {
        // Only the acceleration and the speed limit bind: the textbook trapezoid.
        let model = frictionless();
        let line = Piece::line(Vector2::new(0.22, 0.19), Vector2::new(0.35, 0.29));
        let len = line.length_m();
        let limits = ConstraintLimits {
            torque_nm: 1e6,
            acceleration_m_s2: 10.0 / (std::f64::consts::PI / 32.0).cos(),
            speed_m_s: 0.5,
            joint_speed_rad_s: 1e6,
        };
        let g = time_optimal(&model, &[piece(line, None)], len, &limits).unwrap();
        let expected = len / 0.5 + 0.5 / 10.0;
        assert!(
            (g.duration_s() - expected).abs() < 1e-3 * expected,
            "{} vs {expected}",
            g.duration_s()
        );
    }

    #[test]
    fn torque_limited_timing_keeps_every_torque_and_is_faster_with_more_torque() {
        let model = frictionless();
        let c = Vector2::new(0.29, 0.25);
        let arc = Piece::arc(c, Vector2::new(0.29, 0.31), std::f64::consts::TAU);
        let len = arc.length_m();
        let pieces = [piece(arc, None)];
        let slow = time_optimal(&model, &pieces, len, &loose(5.0)).unwrap();
        let fast = time_optimal(&model, &pieces, len, &loose(10.0)).unwrap();
        assert!(fast.duration_s() < slow.duration_s());
        // Sample in time: every torque within 1 % of the limit, and some near it.
        let mut eval = Evaluation::default();
        let mut peak = 0.0f64;
        let mut t = 0.0;
        while t <= slow.duration_s() {
            let st = slow.state(t, 0.0);
            let p = arc.at(st.s_m);
            let v = p.tangent * st.speed_m_s;
            let a = p.tangent * st.acceleration_m_s2 + p.curvature_per_m * st.speed_m_s.powi(2);
            let tau = model_torque(&model, &p.position_m, &v, &a, &mut eval).unwrap();
            peak = peak.max(tau.amax());
            t += 2e-4;
        }
        assert!(peak <= 5.0 * 1.01 && peak > 5.0 * 0.98, "peak {peak}");
    }

    #[test]
    fn viscous_friction_slows_the_move_and_coulomb_too() {
        let mut model = frictionless();
        let line = Piece::line(Vector2::new(0.22, 0.19), Vector2::new(0.35, 0.29));
        let len = line.length_m();
        let pieces = [piece(line, None)];
        let free = time_optimal(&model, &pieces, len, &loose(3.0)).unwrap();
        model.friction.coulomb_nm = [0.5; 3];
        let coulomb = time_optimal(&model, &pieces, len, &loose(3.0)).unwrap();
        model.friction.viscous_nm_s_per_rad = [0.2; 3];
        let both = time_optimal(&model, &pieces, len, &loose(3.0)).unwrap();
        assert!(free.duration_s() < coulomb.duration_s());
        assert!(coulomb.duration_s() < both.duration_s());
        // Conservative: the sampled torques, viscous included exactly, keep the limit.
        let mut eval = Evaluation::default();
        let mut t = 0.0;
        while t <= both.duration_s() {
            let st = both.state(t, 0.0);
            let p = line.at(st.s_m);
            let v = p.tangent * st.speed_m_s;
            let a = p.tangent * st.acceleration_m_s2;
            let tau = model_torque(&model, &p.position_m, &v, &a, &mut eval).unwrap();
            assert!(tau.amax() <= 3.0 * 1.01, "{} at {t}", tau.amax());
            t += 2e-4;
        }
    }

    #[test]
    fn friction_at_the_limit_is_reported_where() {
        let mut model = frictionless();
        model.friction.coulomb_nm = [4.0; 3];
        let line = Piece::line(Vector2::new(0.22, 0.19), Vector2::new(0.35, 0.29));
        let e =
            time_optimal(&model, &[piece(line, None)], line.length_m(), &loose(3.0)).unwrap_err();
        assert!(e.message.contains("friction"), "{}", e.message);
        assert_eq!(e.s_m, 0.0);
    }
}
