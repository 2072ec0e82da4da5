//! Timing a parsed program and checking the whole of it against the robot before it runs.
//!
//! Each move (rest to rest, between stops) is timed either by the jerk-limited S-curve at one
//! speed (`profile`: the feed, capped by the path speed and by √(aₙ·r) on its arcs) or by
//! the time-optimal parametrization ([`super::topp`]) followed, by default, by the
//! jerk-limiting window. Smoothing can push a torque or an acceleration past its limit where
//! the optimum rode it; the move is then re-timed with every limit scaled down by the excess
//! (at most [`MAX_RETIMES`] times), so the result keeps the limits it was asked for.
//!
//! The check samples the timed program every `check_period_s` (and at each span's end): reach,
//! singularity margins, path speed and acceleration, the supervisor's joint speed, and the
//! torques the model predicts against the torque limit times the margin. Each violation is
//! reported once per move, on the program line where it happens, with the time and point.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::geometry::{self, CappedPiece, Draft};
use super::source::{Diagnostic, ParsedProgram};
use super::topp::{ConstraintLimits, model_torque, time_optimal};
use crate::dynamics::Evaluation;
use crate::robot::RobotModel;
use crate::trajectory::{
    MotionLimits, MoveTiming, Piece, ProgramMove, ProgramPath, ScurveProfile, Span,
};

/// Re-timings of one move whose smoothed result overshot a limit, at most.
pub const MAX_RETIMES: usize = 6;
/// Sampling step of the re-timing check [s].
const RETIME_CHECK_S: f64 = 1e-3;

/// The limits a program is timed and checked against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProgramLimits {
    /// Path speed |ẋ| [m/s].
    pub max_speed_m_s: f64,
    /// Path acceleration |ẍ| [m/s²].
    pub max_acceleration_m_s2: f64,
    /// Path jerk of the time-optimal timing's smoothing [m/s³].
    pub max_jerk_m_s3: f64,
    /// Active joint speed (the supervisor's limit) [rad/s].
    pub max_joint_speed_rad_s: f64,
    /// The share of the torque limit a program may use (the rest is the feedback's) [-].
    pub torque_margin: f64,
    /// The profile timing's acceleration [m/s²].
    pub profile_acceleration_m_s2: f64,
    /// The profile timing's jerk [m/s³].
    pub profile_jerk_m_s3: f64,
    /// Sampling period of the check [s].
    pub check_period_s: f64,
}

impl Default for ProgramLimits {
    /// The runtime's path limits (2 m/s, 60 m/s²) and joint speed (12 rad/s), jerk 4000 m/s³,
    /// margin 0.8; the profile at the paper's 10 m/s² and 400 m/s³; checked every 1 ms.
    fn default() -> Self {
        Self {
            max_speed_m_s: 2.0,
            max_acceleration_m_s2: 60.0,
            max_jerk_m_s3: 4000.0,
            max_joint_speed_rad_s: 12.0,
            torque_margin: 0.8,
            profile_acceleration_m_s2: 10.0,
            profile_jerk_m_s3: 400.0,
            check_period_s: 1e-3,
        }
    }
}

/// How moves are timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Timing {
    /// The S-curve at the feed.
    #[default]
    Profile,
    /// As fast as the actuators allow.
    TimeOptimal,
}

/// Whether the time-optimal timing is jerk-limited afterwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Smoothing {
    /// The box filter bounding the path jerk by `max_jerk_m_s3`.
    #[default]
    Jerk,
    /// The bang-bang optimum as it is.
    None,
}

/// What to time a program with.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanOptions {
    /// The timing.
    pub timing: Timing,
    /// The smoothing (time-optimal only).
    pub smoothing: Smoothing,
    /// The limits.
    pub limits: ProgramLimits,
}

/// What timing found.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ProgramSummary {
    /// Duration, dwells included, pauses not [s].
    pub duration_s: f64,
    /// Path length [m].
    pub length_m: f64,
    /// Highest |τᵢ| the model predicts per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Highest path speed [m/s].
    pub peak_speed_m_s: f64,
    /// Highest path acceleration [m/s²].
    pub peak_acceleration_m_s2: f64,
    /// The torque limit times the margin the program was held to [N·m].
    pub torque_bound_nm: f64,
    /// What the jerk-limiting smoothing added to the duration [s] (0 without it).
    pub smoothing_cost_s: f64,
    /// Moves (rest to rest).
    pub moves: usize,
}

/// Why a program was refused: every error found, and the warnings met on the way.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Rejection {
    /// The errors, each on its line.
    pub errors: Vec<Diagnostic>,
    /// The warnings.
    pub warnings: Vec<Diagnostic>,
}

/// A program timed and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedProgram {
    /// The trajectory the loop follows.
    pub path: ProgramPath,
    /// Its figures.
    pub summary: ProgramSummary,
    /// Warnings of the parse and the geometry.
    pub warnings: Vec<Diagnostic>,
}

fn profile_move(pieces: Vec<CappedPiece>, length_m: f64, l: &ProgramLimits) -> ProgramMove {
    let a_normal = (l.max_acceleration_m_s2.powi(2) - l.profile_acceleration_m_s2.powi(2))
        .max(0.0)
        .sqrt();
    let mut v = l.max_speed_m_s;
    for p in &pieces {
        if let Some(cap) = p.cap_m_s {
            v = v.min(cap);
        }
        if let Piece::Arc { radius_m, .. } = p.placed.piece {
            v = v.min((a_normal * radius_m).sqrt());
        }
    }
    let limits = MotionLimits {
        max_velocity: v,
        max_acceleration: l.profile_acceleration_m_s2,
        max_jerk: l.profile_jerk_m_s3,
    };
    let profile = ScurveProfile::new(length_m, &limits).expect("positive limits and length");
    ProgramMove {
        pieces: pieces.into_iter().map(|p| p.placed).collect(),
        length_m,
        timing: MoveTiming::Profile(profile),
    }
}

/// The worst of |τ|/τmax, |a|/amax, |v|/vmax and |θ̇|/ωmax over a move, sampled.
fn worst_ratio(m: &ProgramMove, model: &RobotModel, l: &ProgramLimits) -> f64 {
    let bound = model.torque_limit_nm * l.torque_margin;
    let mut eval = Evaluation::default();
    let mut worst = 0.0f64;
    let n = (m.duration_s() / RETIME_CHECK_S).ceil() as usize;
    for k in 0..=n {
        let r = m.sample((k as f64 * RETIME_CHECK_S).min(m.duration_s()));
        let Ok(tau) = model_torque(
            model,
            &r.position_m,
            &r.velocity_m_s,
            &r.acceleration_m_s2,
            &mut eval,
        ) else {
            return f64::INFINITY;
        };
        worst = worst
            .max(tau.amax() / bound)
            .max(r.acceleration_m_s2.norm() / l.max_acceleration_m_s2)
            .max(r.velocity_m_s.norm() / l.max_speed_m_s)
            .max(eval.active_rates_rad_s.amax() / l.max_joint_speed_rad_s);
    }
    worst
}

/// A time-optimal move and what its smoothing cost [s].
fn optimal_move(
    pieces: Vec<CappedPiece>,
    length_m: f64,
    model: &RobotModel,
    options: &PlanOptions,
) -> Result<(ProgramMove, f64), Diagnostic> {
    let l = &options.limits;
    let mut unsmoothed_s = None;
    let placed: Vec<_> = pieces.iter().map(|p| p.placed).collect();
    // The largest scale of the limits whose result keeps them: 1 first, then the excess's
    // guess, then halving the interval between the best kept and the least broken.
    let (mut kept, mut broken) = (None::<(f64, ProgramMove)>, 1.0f64);
    let mut scale = 1.0;
    for attempt in 0..=MAX_RETIMES {
        let limits = ConstraintLimits {
            torque_nm: model.torque_limit_nm * l.torque_margin * scale,
            // Just inside the limits the check applies: the grid keeps them at its points.
            acceleration_m_s2: l.max_acceleration_m_s2 * scale * 0.999,
            speed_m_s: l.max_speed_m_s * scale.sqrt() * 0.9999,
            joint_speed_rad_s: l.max_joint_speed_rad_s * scale.sqrt() * 0.9999,
        };
        let grid = time_optimal(model, &pieces, length_m, &limits).map_err(|e| {
            let p = &pieces[e.piece].placed;
            Diagnostic::new(
                p.line,
                p.column,
                format!(
                    "at ({:.4}, {:.4}) m: {}",
                    e.position_m.x, e.position_m.y, e.message
                ),
            )
        })?;
        unsmoothed_s.get_or_insert(grid.duration_s());
        let window_s = match options.smoothing {
            Smoothing::None => 0.0,
            Smoothing::Jerk => {
                let (lo, hi) = grid
                    .acceleration_m_s2
                    .iter()
                    .fold((0.0f64, 0.0f64), |(lo, hi), a| (lo.min(*a), hi.max(*a)));
                (hi - lo) / l.max_jerk_m_s3
            }
        };
        let m = ProgramMove {
            pieces: placed.clone(),
            length_m,
            timing: MoveTiming::Optimal { grid, window_s },
        };
        let ratio = worst_ratio(&m, model, l);
        if ratio <= 1.0 {
            if attempt == 0 {
                kept = Some((scale, m));
                break;
            }
            if kept.as_ref().is_none_or(|(s, _)| scale > *s) {
                kept = Some((scale, m));
            }
        } else {
            broken = broken.min(scale);
        }
        scale = match &kept {
            None => scale * 0.998 / ratio,
            Some((s, _)) => 0.5 * (s + broken),
        };
        if kept.as_ref().is_some_and(|(s, _)| broken - s < 0.005) {
            break;
        }
    }
    let Some((_, m)) = kept else {
        return Err(Diagnostic::new(
            placed[0].line,
            placed[0].column,
            "no timing of this move keeps the limits once smoothed (try --smoothing none)",
        ));
    };
    let cost = m.duration_s() - unsmoothed_s.unwrap_or(0.0);
    Ok((m, cost.max(0.0)))
}

/// Time `program` on `model`; any error stops it (every one found, each on its line).
pub fn plan(
    program: &ParsedProgram,
    model: &RobotModel,
    options: &PlanOptions,
) -> Result<PlannedProgram, Rejection> {
    let (drafts, mut warnings) = geometry::build(program);
    let mut warnings_all = program.warnings.clone();
    warnings_all.append(&mut warnings);
    warnings_all.sort_by_key(|w| (w.line, w.column));
    let reject = |errors: Vec<Diagnostic>, warnings: &[Diagnostic]| Rejection {
        errors,
        warnings: warnings.to_vec(),
    };
    let mut errors = Vec::new();
    let mut spans = Vec::with_capacity(drafts.len());
    let mut smoothing_cost_s = 0.0;
    let mut moves = 0;
    for d in drafts {
        match d {
            Draft::Move { pieces, length_m } => {
                moves += 1;
                match options.timing {
                    Timing::Profile => {
                        spans.push(Span::Move(profile_move(pieces, length_m, &options.limits)))
                    }
                    Timing::TimeOptimal => match optimal_move(pieces, length_m, model, options) {
                        Ok((m, cost)) => {
                            smoothing_cost_s += cost;
                            spans.push(Span::Move(m));
                        }
                        Err(e) => errors.push(e),
                    },
                }
            }
            Draft::Stop(span) => spans.push(span),
        }
    }
    if !errors.is_empty() {
        return Err(reject(errors, &warnings_all));
    }
    if moves == 0 {
        let e = Diagnostic::new(
            program.start_line,
            1,
            "the program does not move after its first point",
        );
        return Err(reject(vec![e], &warnings_all));
    }
    let path = ProgramPath::new(Vector2::from(program.start_m), program.start_line, spans);
    let mut summary = check(&path, model, &options.limits).map_err(|e| reject(e, &warnings_all))?;
    summary.smoothing_cost_s = smoothing_cost_s;
    summary.moves = moves;
    Ok(PlannedProgram {
        path,
        summary,
        warnings: warnings_all,
    })
}

/// What a violation is, so each is reported once per span.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Violation {
    Reach,
    Margins,
    Speed,
    Acceleration,
    JointSpeed,
    Torque,
}

/// Check a timed program against the robot; the figures when it keeps every limit.
pub fn check(
    path: &ProgramPath,
    model: &RobotModel,
    limits: &ProgramLimits,
) -> Result<ProgramSummary, Vec<Diagnostic>> {
    let bound = model.torque_limit_nm * limits.torque_margin;
    let mechanism = model.mechanism();
    let mut eval = Evaluation::default();
    let mut summary = ProgramSummary {
        duration_s: path.duration_s(),
        length_m: path.length_m(),
        torque_bound_nm: bound,
        ..ProgramSummary::default()
    };
    let mut errors: Vec<Diagnostic> = Vec::new();
    let mut seen: Vec<(usize, Violation)> = Vec::new();
    let spans = path.spans();
    // Every check period, and each span's end (where a move stops).
    let mut times: Vec<f64> = Vec::new();
    let steps = (path.duration_s() / limits.check_period_s).ceil() as usize;
    times.extend((0..=steps).map(|k| (k as f64 * limits.check_period_s).min(path.duration_s())));
    times.extend(spans.iter().map(|(start, s)| start + s.duration_s()));
    times.sort_by(f64::total_cmp);
    let tolerance = 1.0 + 1e-9;
    for t in times {
        let span = spans
            .partition_point(|(start, _)| *start <= t)
            .saturating_sub(1);
        let r = path.sample(t);
        let (line, column) = path.source_at(t);
        let (x, y) = (r.position_m.x, r.position_m.y);
        let mut report = |kind: Violation, message: String| {
            if !seen.contains(&(span, kind)) {
                seen.push((span, kind));
                errors.push(Diagnostic::new(
                    line,
                    column,
                    format!("at t = {t:.4} s at ({x:.4}, {y:.4}) m {message}"),
                ));
            }
        };
        let tau = match model_torque(
            model,
            &r.position_m,
            &r.velocity_m_s,
            &r.acceleration_m_s2,
            &mut eval,
        ) {
            Ok(tau) => tau,
            Err(e) => {
                report(Violation::Reach, format!("the path is out of reach: {e}"));
                continue;
            }
        };
        let m = mechanism.margins(&eval.poses);
        if !m.satisfies(&model.margins) {
            report(
                Violation::Margins,
                format!(
                    "the path comes too close to a singularity: min |sin θb| = {:.3} (required {:.3}), σmin(U) = {:.3} (required {:.3})",
                    m.min_sin_passive,
                    model.margins.min_sin_passive,
                    m.sigma_min_u,
                    model.margins.sigma_min_u
                ),
            );
        }
        let speed = r.velocity_m_s.norm();
        if speed > limits.max_speed_m_s * tolerance {
            report(
                Violation::Speed,
                format!(
                    "the speed {speed:.4} m/s exceeds the limit {:.4} m/s",
                    limits.max_speed_m_s
                ),
            );
        }
        let acceleration = r.acceleration_m_s2.norm();
        if acceleration > limits.max_acceleration_m_s2 * tolerance {
            report(
                Violation::Acceleration,
                format!(
                    "the acceleration {acceleration:.3} m/s² exceeds the limit {:.3} m/s² (lower the feed, or use time-optimal timing)",
                    limits.max_acceleration_m_s2
                ),
            );
        }
        let joint = eval.active_rates_rad_s.amax();
        if joint > limits.max_joint_speed_rad_s * tolerance {
            report(
                Violation::JointSpeed,
                format!(
                    "a joint turns at {joint:.3} rad/s, above the supervisor's {:.3} rad/s",
                    limits.max_joint_speed_rad_s
                ),
            );
        }
        if let Some(i) = (0..3).find(|&i| tau[i].abs() > bound * tolerance) {
            report(
                Violation::Torque,
                format!(
                    "actuator {} needs {:.2} N·m, above {:.2} N·m (the torque limit {:.1} N·m × margin {}); lower the feed, or use time-optimal timing",
                    i + 1,
                    tau[i].abs(),
                    bound,
                    model.torque_limit_nm,
                    limits.torque_margin
                ),
            );
        }
        for i in 0..3 {
            summary.peak_torque_nm[i] = summary.peak_torque_nm[i].max(tau[i].abs());
        }
        summary.peak_speed_m_s = summary.peak_speed_m_s.max(speed);
        summary.peak_acceleration_m_s2 = summary.peak_acceleration_m_s2.max(acceleration);
    }
    if errors.is_empty() {
        Ok(summary)
    } else {
        Err(errors)
    }
}

/// One sampled state of a timed program with the torques the model predicts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProgramSample {
    /// Time [s].
    pub t_s: f64,
    /// Position [m].
    pub position_m: Vector2<f64>,
    /// Velocity [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// Acceleration [m/s²].
    pub acceleration_m_s2: Vector2<f64>,
    /// The model's actuator torques [N·m] (NaN out of reach).
    pub torque_nm: Vector3<f64>,
}

/// The program sampled every `step_s` from 0 to its end (inclusive).
pub fn samples(path: &ProgramPath, model: &RobotModel, step_s: f64) -> Vec<ProgramSample> {
    let n = (path.duration_s() / step_s).ceil() as usize;
    let mut eval = Evaluation::default();
    (0..=n)
        .map(|k| {
            let t_s = (k as f64 * step_s).min(path.duration_s());
            let r = path.sample(t_s);
            let torque_nm = model_torque(
                model,
                &r.position_m,
                &r.velocity_m_s,
                &r.acceleration_m_s2,
                &mut eval,
            )
            .unwrap_or(Vector3::repeat(f64::NAN));
            ProgramSample {
                t_s,
                position_m: r.position_m,
                velocity_m_s: r.velocity_m_s,
                acceleration_m_s2: r.acceleration_m_s2,
                torque_nm,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RobotDescription;
    use crate::program::{ProgramFormat, plan_text};

    fn model() -> RobotModel {
        RobotModel::new(&RobotDescription::default_robot())
    }

    fn options(timing: Timing) -> PlanOptions {
        PlanOptions {
            timing,
            ..PlanOptions::default()
        }
    }

    const SQUARE: &str =
        "G21 G90 G17\nG0 X250 Y250\nG1 X330 F120000\nG1 Y330\nG1 X250\nG1 Y250\nM2\n";

    #[test]
    fn time_optimal_beats_the_profile_and_keeps_the_torque_bound() {
        let m = model();
        let slow = "G21 G90\nG0 X250 Y210\nG1 X330 F30000\nG1 Y290\nM2\n";
        let profile = plan_text(
            slow,
            ProgramFormat::Gcode,
            [0.0; 2],
            &m,
            &options(Timing::Profile),
        )
        .unwrap();
        let fast = plan_text(
            SQUARE,
            ProgramFormat::Gcode,
            [0.0; 2],
            &m,
            &options(Timing::TimeOptimal),
        )
        .unwrap();
        assert!(profile.summary.duration_s > 0.0 && fast.summary.moves == 4);
        let bound = 30.0 * 0.8;
        assert!(
            fast.summary
                .peak_torque_nm
                .iter()
                .all(|t| *t <= bound * (1.0 + 1e-9))
        );
        assert!(
            fast.summary.peak_torque_nm.iter().any(|t| *t > 0.9 * bound),
            "{:?}",
            fast.summary
        );
        assert!(fast.summary.smoothing_cost_s > 0.0);
        // The exact stops are at rest, and the line numbers follow the path.
        let spans = fast.path.spans();
        for (start, span) in spans.iter().skip(1) {
            assert!(
                fast.path.sample(*start).velocity_m_s.norm() < 1e-9,
                "{span:?}"
            );
        }
        assert_eq!(fast.path.line_at(spans[1].0 + 0.01), 4);
    }

    #[test]
    fn too_fast_a_feed_by_the_profile_is_an_error_on_its_line_naming_the_actuator() {
        // 2 m/s round a 1 cm radius needs far more than the torque bound.
        let text = "G21 G90\nG0 X290 Y260\nG1 X290 Y250 F6000\nG3 X290 Y250 I0 J10 F120000\nM2\n";
        let m = model();
        let e = plan_text(
            text,
            ProgramFormat::Gcode,
            [0.0; 2],
            &m,
            &options(Timing::Profile),
        )
        .unwrap_err();
        let torque = e
            .errors
            .iter()
            .find(|d| d.message.contains("N·m"))
            .expect("a torque error");
        assert_eq!(torque.line, 4, "{torque}");
        assert!(torque.message.contains("actuator"), "{torque}");
        // Time-optimal timing makes it fit.
        plan_text(
            text,
            ProgramFormat::Gcode,
            [0.0; 2],
            &m,
            &options(Timing::TimeOptimal),
        )
        .unwrap();
    }

    #[test]
    fn a_point_out_of_reach_is_an_error_on_its_line_with_the_point() {
        let text = "G21 G90\nG0 X290 Y250\nG1 X290 Y260 F3000\nG1 X700 Y250\nM2\n";
        let e = plan_text(
            text,
            ProgramFormat::Gcode,
            [0.0; 2],
            &model(),
            &options(Timing::Profile),
        )
        .unwrap_err();
        assert_eq!(e.errors[0].line, 4, "{:?}", e.errors);
        assert!(e.errors[0].message.contains("m "), "{}", e.errors[0]);
    }

    #[test]
    fn waypoints_time_with_their_speeds_and_dwells() {
        let text = "x_m,y_m,speed_m_s,dwell_s\n0.25,0.22,,\n0.32,0.22,0.2,0.5\n0.32,0.29,0.3,\n";
        let p = plan_text(
            text,
            ProgramFormat::Waypoints,
            [0.0; 2],
            &model(),
            &options(Timing::Profile),
        )
        .unwrap();
        assert!(
            p.summary.peak_speed_m_s <= 0.3 * (1.0 + 1e-9),
            "{}",
            p.summary.peak_speed_m_s
        );
        let first = p.path.spans()[0].1.duration_s();
        let speed = |k: usize| p.path.sample(first * k as f64 / 100.0).velocity_m_s.norm();
        assert!((0..=100).all(|k| speed(k) <= 0.2 + 1e-9));
        assert!(matches!(p.path.spans()[1].1, Span::Dwell { duration_s, .. } if duration_s == 0.5));
        assert_eq!(p.summary.moves, 2);
    }

    #[test]
    fn regression_a_speed_a_hair_outside_its_limits_took_the_full_reach_and_a_tiny_scale() {
        // The rounded square bang-bang at 6 N·m: the forward pass once took the next point's
        // whole reach where rounding left x a hair outside the set, a torque spike the
        // re-timing answered by scaling every limit down to an eighth (2.0 s, toppra 0.684 s).
        let mut m = model();
        m.friction = crate::friction::JointFriction::NONE;
        m.torque_limit_nm = 6.0;
        let text = "G21 G90\nG0 X290 Y210\nG1 X320 Y210 F120000\nG3 X330 Y220 I0 J10\nG1 X330 Y280\nG3 X320 Y290 I-10 J0\nG1 X260 Y290\nG3 X250 Y280 I0 J-10\nG1 X250 Y220\nG3 X260 Y210 I10 J0\nG1 X290 Y210\nM2\n";
        let mut o = options(Timing::TimeOptimal);
        o.smoothing = Smoothing::None;
        o.limits.torque_margin = 1.0;
        let p = plan_text(text, ProgramFormat::Gcode, [0.0; 2], &m, &o).unwrap();
        assert!(p.summary.duration_s < 0.684 * 1.02, "{:?}", p.summary);
        assert!(
            p.summary.peak_torque_nm.iter().any(|t| *t > 0.95 * 6.0),
            "{:?}",
            p.summary
        );
    }

    #[test]
    fn blending_with_g64_is_faster_than_exact_stops() {
        let m = model();
        let exact = plan_text(
            SQUARE,
            ProgramFormat::Gcode,
            [0.0; 2],
            &m,
            &options(Timing::TimeOptimal),
        )
        .unwrap();
        let blended = SQUARE.replace("G17\n", "G17 G64 P2\n");
        let blended = plan_text(
            &blended,
            ProgramFormat::Gcode,
            [0.0; 2],
            &m,
            &options(Timing::TimeOptimal),
        )
        .unwrap();
        assert_eq!(blended.summary.moves, 1);
        assert!(
            blended.summary.duration_s < exact.summary.duration_s,
            "{:?} vs {:?}",
            blended.summary,
            exact.summary
        );
        assert!(blended.summary.length_m < exact.summary.length_m);
    }
}
