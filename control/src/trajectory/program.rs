//! A motion program as the loop follows it: spans in time — moves along a geometric path of
//! lines and arcs (each timed by an S-curve or by the time-optimal parametrization), dwells,
//! and M0 pauses — sampled without allocating. [`crate::program`] builds it from a G-code or
//! waypoint file.
//!
//! A move's timing is a parametrization s(t) of its arc length: the reference is p(s),
//! p′(s)·ṡ and p′(s)·s̈ + p″(s)·ṡ². The time-optimal one is a grid of (s, ṡ) with constant s̈ in
//! each interval (exact quadratics in t); its jerk-limited version is the same s(t) averaged
//! over a sliding window of `window_s` (a box filter: ṡ, s̈ continuous, jerk bounded by
//! Δs̈/window), computed exactly from the grid's running integral of s.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::scurve::ScurveProfile;
use crate::state::Reference;

/// One piece of a move's geometric path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Piece {
    /// A straight piece.
    Line {
        /// Start [m].
        from_m: Vector2<f64>,
        /// Unit direction.
        direction: Vector2<f64>,
        /// Length [m].
        length_m: f64,
    },
    /// A circular arc.
    Arc {
        /// Centre [m].
        center_m: Vector2<f64>,
        /// Radius [m].
        radius_m: f64,
        /// Angle of the start point about the centre [rad].
        start_rad: f64,
        /// +1 counter-clockwise, −1 clockwise.
        turn: f64,
        /// Length [m].
        length_m: f64,
    },
}

/// A point of a geometric path: position and its first and second derivatives by arc length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    /// p(s) [m].
    pub position_m: Vector2<f64>,
    /// p′(s): the unit tangent.
    pub tangent: Vector2<f64>,
    /// p″(s): the curvature vector [1/m].
    pub curvature_per_m: Vector2<f64>,
}

impl Piece {
    /// A straight piece from `from_m` to `to_m` (distinct).
    pub fn line(from_m: Vector2<f64>, to_m: Vector2<f64>) -> Self {
        let d = to_m - from_m;
        let length_m = d.norm();
        Self::Line {
            from_m,
            direction: d / length_m,
            length_m,
        }
    }

    /// An arc about `center_m` from `from_m` sweeping `sweep_rad` (signed, ccw positive).
    pub fn arc(center_m: Vector2<f64>, from_m: Vector2<f64>, sweep_rad: f64) -> Self {
        let r = from_m - center_m;
        let radius_m = r.norm();
        Self::Arc {
            center_m,
            radius_m,
            start_rad: r.y.atan2(r.x),
            turn: sweep_rad.signum(),
            length_m: radius_m * sweep_rad.abs(),
        }
    }

    /// Length [m].
    pub fn length_m(&self) -> f64 {
        match self {
            Self::Line { length_m, .. } | Self::Arc { length_m, .. } => *length_m,
        }
    }

    /// The point at arc length `u_m` from the piece's start (clamped to the piece).
    pub fn at(&self, u_m: f64) -> PathPoint {
        let u = u_m.clamp(0.0, self.length_m());
        match *self {
            Self::Line {
                from_m, direction, ..
            } => PathPoint {
                position_m: from_m + direction * u,
                tangent: direction,
                curvature_per_m: Vector2::zeros(),
            },
            Self::Arc {
                center_m,
                radius_m,
                start_rad,
                turn,
                ..
            } => {
                let phi = start_rad + turn * u / radius_m;
                let radial = Vector2::new(phi.cos(), phi.sin());
                PathPoint {
                    position_m: center_m + radial * radius_m,
                    tangent: Vector2::new(-radial.y, radial.x) * turn,
                    curvature_per_m: -radial / radius_m,
                }
            }
        }
    }

    /// The end point [m].
    pub fn end_m(&self) -> Vector2<f64> {
        self.at(self.length_m()).position_m
    }
}

/// One piece placed along a move, with the program line it came from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlacedPiece {
    /// Arc length at the piece's start, from the move's start [m].
    pub start_m: f64,
    /// The geometry.
    pub piece: Piece,
    /// Program line, 1-based.
    pub line: u32,
    /// Column of the block's word, 1-based.
    pub column: u32,
}

/// The time-optimal parametrization of one move on a grid: s̈ is constant in each interval.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GridTiming {
    /// Time at each grid point [s] (from the move's start).
    pub t_s: Vec<f64>,
    /// Arc length at each grid point [m].
    pub s_m: Vec<f64>,
    /// ṡ at each grid point [m/s].
    pub speed_m_s: Vec<f64>,
    /// s̈ over the interval that starts at each grid point [m/s²] (the last is 0).
    pub acceleration_m_s2: Vec<f64>,
    /// ∫₀ᵗ s dt at each grid point [m·s] (for the jerk-limiting window).
    pub integral_m_s: Vec<f64>,
}

/// (s, ṡ, s̈) at a time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PathState {
    /// Arc length [m].
    pub s_m: f64,
    /// ṡ [m/s].
    pub speed_m_s: f64,
    /// s̈ [m/s²].
    pub acceleration_m_s2: f64,
}

impl GridTiming {
    /// Build from grid points s and speeds ṡ (rest to rest): times and accelerations follow
    /// from constant s̈ per interval.
    pub fn from_speeds(s_m: Vec<f64>, speed_m_s: Vec<f64>) -> Self {
        let n = s_m.len();
        let mut t_s = Vec::with_capacity(n);
        let mut acceleration_m_s2 = Vec::with_capacity(n);
        let mut integral_m_s = Vec::with_capacity(n);
        let (mut t, mut integral) = (0.0, 0.0);
        for i in 0..n {
            t_s.push(t);
            integral_m_s.push(integral);
            if i + 1 == n {
                acceleration_m_s2.push(0.0);
                break;
            }
            let ds = s_m[i + 1] - s_m[i];
            let (v0, v1) = (speed_m_s[i], speed_m_s[i + 1]);
            let dt = if v0 + v1 > 0.0 {
                2.0 * ds / (v0 + v1)
            } else {
                0.0
            };
            let a = if dt > 0.0 { (v1 - v0) / dt } else { 0.0 };
            acceleration_m_s2.push(a);
            // ∫ s over the interval: s0·dt + v0·dt²/2 + a·dt³/6.
            integral += s_m[i] * dt + v0 * dt * dt / 2.0 + a * dt * dt * dt / 6.0;
            t += dt;
        }
        Self {
            t_s,
            s_m,
            speed_m_s,
            acceleration_m_s2,
            integral_m_s,
        }
    }

    /// Duration [s].
    pub fn duration_s(&self) -> f64 {
        self.t_s.last().copied().unwrap_or(0.0)
    }

    /// Length [m].
    pub fn length_m(&self) -> f64 {
        self.s_m.last().copied().unwrap_or(0.0)
    }

    /// (s, ṡ, s̈) and ∫s at `t` (before 0 at the start, after the end at the end, at rest).
    fn raw(&self, t: f64) -> (PathState, f64) {
        let end = self.duration_s();
        if t <= 0.0 {
            return (PathState::default(), 0.0);
        }
        if t >= end {
            let length = self.length_m();
            let integral = self.integral_m_s.last().copied().unwrap_or(0.0) + length * (t - end);
            return (
                PathState {
                    s_m: length,
                    ..PathState::default()
                },
                integral,
            );
        }
        let i = self.t_s.partition_point(|ti| *ti <= t).saturating_sub(1);
        let tau = t - self.t_s[i];
        let (s0, v0, a) = (self.s_m[i], self.speed_m_s[i], self.acceleration_m_s2[i]);
        (
            PathState {
                s_m: (s0 + v0 * tau + a * tau * tau / 2.0).min(self.s_m[i + 1]),
                speed_m_s: (v0 + a * tau).max(0.0),
                acceleration_m_s2: a,
            },
            self.integral_m_s[i] + s0 * tau + v0 * tau * tau / 2.0 + a * tau * tau * tau / 6.0,
        )
    }

    /// (s, ṡ, s̈) at `t`, averaged over the window `window_s` before it (0: the grid's own).
    pub fn state(&self, t: f64, window_s: f64) -> PathState {
        if window_s <= 0.0 {
            return self.raw(t).0;
        }
        let (now, i_now) = self.raw(t);
        let (then, i_then) = self.raw(t - window_s);
        PathState {
            s_m: ((i_now - i_then) / window_s).clamp(0.0, self.length_m()),
            speed_m_s: ((now.s_m - then.s_m) / window_s).max(0.0),
            acceleration_m_s2: (now.speed_m_s - then.speed_m_s) / window_s,
        }
    }
}

/// How a move is timed.
// Built once per move, off the loop's thread; boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum MoveTiming {
    /// A jerk-limited S-curve over the length at a fixed speed.
    Profile(ScurveProfile),
    /// The time-optimal parametrization, then a box filter of `window_s` (0: none).
    Optimal {
        /// The parametrization.
        grid: GridTiming,
        /// The smoothing window [s].
        window_s: f64,
    },
}

/// A move: pieces traversed from rest to rest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProgramMove {
    /// The pieces with their start along the move.
    pub pieces: Vec<PlacedPiece>,
    /// Length [m].
    pub length_m: f64,
    /// The timing.
    pub timing: MoveTiming,
}

impl ProgramMove {
    /// Duration [s].
    pub fn duration_s(&self) -> f64 {
        match &self.timing {
            MoveTiming::Profile(p) => p.duration_s(),
            MoveTiming::Optimal { grid, window_s } => grid.duration_s() + window_s,
        }
    }

    /// (s, ṡ, s̈) at `t` since the move's start.
    pub fn state(&self, t_s: f64) -> PathState {
        match &self.timing {
            MoveTiming::Profile(p) => {
                let st = p.sample(t_s);
                PathState {
                    s_m: st.position.clamp(0.0, self.length_m),
                    speed_m_s: st.velocity,
                    acceleration_m_s2: st.acceleration,
                }
            }
            MoveTiming::Optimal { grid, window_s } => grid.state(t_s, *window_s),
        }
    }

    fn piece_index(&self, s_m: f64) -> usize {
        self.pieces
            .partition_point(|p| p.start_m <= s_m)
            .saturating_sub(1)
    }

    /// The geometric point at arc length `s_m`.
    pub fn point(&self, s_m: f64) -> PathPoint {
        let p = &self.pieces[self.piece_index(s_m)];
        p.piece.at(s_m - p.start_m)
    }

    /// The program line and column at arc length `s_m`.
    pub fn source_at(&self, s_m: f64) -> (u32, u32) {
        let p = &self.pieces[self.piece_index(s_m)];
        (p.line, p.column)
    }

    /// The reference at `t_s` since the move's start.
    pub fn sample(&self, t_s: f64) -> Reference {
        let st = self.state(t_s);
        let p = self.point(st.s_m);
        Reference {
            position_m: p.position_m,
            velocity_m_s: p.tangent * st.speed_m_s,
            acceleration_m_s2: p.tangent * st.acceleration_m_s2
                + p.curvature_per_m * (st.speed_m_s * st.speed_m_s),
            disturbance_n: Vector2::zeros(),
        }
    }
}

/// One span of a program in time.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Span {
    /// A move.
    Move(ProgramMove),
    /// G4: hold still.
    Dwell {
        /// Where [m].
        position_m: Vector2<f64>,
        /// How long [s].
        duration_s: f64,
        /// Program line and column.
        source: (u32, u32),
    },
    /// M0: the loop holds here until the operator resumes (no time of its own).
    Pause {
        /// Where [m].
        position_m: Vector2<f64>,
        /// Program line and column.
        source: (u32, u32),
    },
}

impl Span {
    /// Duration [s] (a pause's is 0: the wait is the operator's).
    pub fn duration_s(&self) -> f64 {
        match self {
            Self::Move(m) => m.duration_s(),
            Self::Dwell { duration_s, .. } => *duration_s,
            Self::Pause { .. } => 0.0,
        }
    }
}

/// A whole timed program.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProgramPath {
    /// (start time [s], span), in order.
    spans: Vec<(f64, Span)>,
    /// Start times of the M0 pauses [s], ascending.
    pauses_s: Vec<f64>,
    start_m: Vector2<f64>,
    start_line: u32,
    duration_s: f64,
    length_m: f64,
}

impl ProgramPath {
    /// A program starting at `start_m` (set by line `start_line`) with these spans in order.
    pub fn new(start_m: Vector2<f64>, start_line: u32, spans: Vec<Span>) -> Self {
        let mut placed = Vec::with_capacity(spans.len());
        let mut pauses_s = Vec::new();
        let (mut t, mut length_m) = (0.0, 0.0);
        for span in spans {
            if matches!(span, Span::Pause { .. }) {
                pauses_s.push(t);
            }
            if let Span::Move(m) = &span {
                length_m += m.length_m;
            }
            let d = span.duration_s();
            placed.push((t, span));
            t += d;
        }
        Self {
            spans: placed,
            pauses_s,
            start_m,
            start_line,
            duration_s: t,
            length_m,
        }
    }

    /// Duration [s] (pauses not counted).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Path length [m].
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// The spans with their start times.
    pub fn spans(&self) -> &[(f64, Span)] {
        &self.spans
    }

    /// The times of the M0 pauses [s].
    pub fn pauses_s(&self) -> &[f64] {
        &self.pauses_s
    }

    /// The first pause in [`from_s`, `to_s`] later than `resumed_s` [s], if any.
    pub fn pause_within(&self, from_s: f64, to_s: f64, resumed_s: f64) -> Option<f64> {
        let k = self
            .pauses_s
            .partition_point(|p| *p < from_s || *p <= resumed_s);
        self.pauses_s.get(k).copied().filter(|p| *p <= to_s)
    }

    fn span_at(&self, t_s: f64) -> Option<&(f64, Span)> {
        let k = self.spans.partition_point(|(start, _)| *start <= t_s);
        self.spans.get(k.saturating_sub(1))
    }

    /// The reference at `t_s` (before 0 the start, after the end the end, at rest).
    pub fn sample(&self, t_s: f64) -> Reference {
        match self.span_at(t_s) {
            None => Reference::hold(self.start_m),
            Some((start, Span::Move(m))) => m.sample(t_s - start),
            Some((_, Span::Dwell { position_m, .. } | Span::Pause { position_m, .. })) => {
                Reference::hold(*position_m)
            }
        }
    }

    /// The program line and column being run at `t_s` (the start's before the first span; an
    /// M0's own while the path holds at it).
    pub fn source_at(&self, t_s: f64) -> (u32, u32) {
        // A path time read back as τ less the approach may be a rounding off the pause's own.
        let near = 1e-9 * (1.0 + t_s.abs());
        if let Some(pause) = self.pause_within(t_s - near, t_s + near, f64::NEG_INFINITY) {
            let first = self.spans.partition_point(|(start, _)| *start < pause);
            if let Some((_, Span::Pause { source, .. })) = self.spans[first..]
                .iter()
                .take_while(|(start, _)| *start == pause)
                .find(|(_, s)| matches!(s, Span::Pause { .. }))
            {
                return *source;
            }
        }
        match self.span_at(t_s) {
            None => (self.start_line, 1),
            Some((start, Span::Move(m))) => m.source_at(m.state(t_s - start).s_m),
            Some((_, Span::Dwell { source, .. } | Span::Pause { source, .. })) => *source,
        }
    }

    /// The program line being run at `t_s`.
    pub fn line_at(&self, t_s: f64) -> u32 {
        self.source_at(t_s).0
    }

    /// Where the program starts [m].
    pub fn start_m(&self) -> Vector2<f64> {
        self.start_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arc_piece_has_unit_tangent_and_inward_curvature() {
        let c = Vector2::new(0.29, 0.25);
        let arc = Piece::arc(c, Vector2::new(0.29, 0.31), std::f64::consts::TAU);
        assert!((arc.length_m() - std::f64::consts::TAU * 0.06).abs() < 1e-15);
        let p = arc.at(0.0);
        assert!((p.tangent - Vector2::new(-1.0, 0.0)).norm() < 1e-15);
        assert!((p.curvature_per_m - Vector2::new(0.0, -1.0 / 0.06)).norm() < 1e-12);
        assert!((arc.end_m() - Vector2::new(0.29, 0.31)).norm() < 1e-15);
        let h = 1e-6;
        for k in 1..20 {
            let u = arc.length_m() * k as f64 / 20.0;
            let (a, b, m) = (arc.at(u - h), arc.at(u + h), arc.at(u));
            assert!(((b.position_m - a.position_m) / (2.0 * h) - m.tangent).norm() < 1e-8);
            assert!(((b.tangent - a.tangent) / (2.0 * h) - m.curvature_per_m).norm() < 1e-6);
        }
    }

    #[test]
    fn regression_a_pause_read_back_a_rounding_off_named_the_move_before_it() {
        let hold = |source| Span::Dwell {
            position_m: Vector2::new(0.3, 0.25),
            duration_s: 0.1 + 0.2,
            source,
        };
        let pause = Span::Pause {
            position_m: Vector2::new(0.3, 0.25),
            source: (5, 1),
        };
        let p = ProgramPath::new(
            Vector2::new(0.3, 0.25),
            2,
            vec![hold((4, 1)), pause, hold((6, 1))],
        );
        let at = p.pauses_s()[0];
        // τ = approach + pause, read back less the approach: not always the pause's own time.
        let approach = 0.7123;
        let read_back = (approach + at) - approach;
        assert_ne!(read_back, at, "the rounding this test is about");
        assert_eq!(p.source_at(read_back), (5, 1));
        assert_eq!(p.source_at(at), (5, 1));
        assert_eq!(p.source_at(at + 0.01), (6, 1));
    }

    #[test]
    fn grid_timing_integrates_constant_acceleration_exactly() {
        // s = t²/2 up to t = 1 (ṡ = t), then down to rest at t = 2.
        let s: Vec<f64> = (0..=20).map(|k| 0.05 * k as f64).collect();
        let v: Vec<f64> = s
            .iter()
            .map(|s| {
                if *s <= 0.5 {
                    (2.0 * s).sqrt()
                } else {
                    (2.0 * (1.0 - s)).sqrt()
                }
            })
            .collect();
        let g = GridTiming::from_speeds(s, v);
        assert!((g.duration_s() - 2.0).abs() < 1e-12, "{}", g.duration_s());
        let mid = g.state(0.5, 0.0);
        assert!((mid.s_m - 0.125).abs() < 1e-12 && (mid.speed_m_s - 0.5).abs() < 1e-12);
        assert!((mid.acceleration_m_s2 - 1.0).abs() < 1e-9);
        // ∫₀² s dt of this profile: ∫₀¹ t²/2 + ∫₁² (1 − (2−t)²/2) = 1/6 + 5/6 = 1.
        assert!((g.integral_m_s.last().unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_window_keeps_the_ends_and_bounds_the_jerk() {
        let s: Vec<f64> = (0..=200).map(|k| 0.005 * k as f64).collect();
        let v: Vec<f64> = s
            .iter()
            .map(|s| (2.0 * 10.0 * s.min(1.0 - s)).sqrt().min(2.0))
            .collect();
        let g = GridTiming::from_speeds(s, v);
        let w = 2.0 * 10.0 / 1000.0;
        let end = g.duration_s() + w;
        let last = g.state(end, w);
        assert!((last.s_m - 1.0).abs() < 1e-12 && last.speed_m_s.abs() < 1e-12);
        let first = g.state(0.0, w);
        assert!(first.s_m == 0.0 && first.speed_m_s == 0.0);
        let h = 1e-4;
        let mut t = h;
        while t < end {
            let (a, b) = (g.state(t - h, w), g.state(t + h, w));
            let jerk = (b.acceleration_m_s2 - a.acceleration_m_s2) / (2.0 * h);
            assert!(jerk.abs() <= 1000.0 * 1.001, "jerk {jerk} at {t}");
            let m = g.state(t, w);
            assert!(((b.s_m - a.s_m) / (2.0 * h) - m.speed_m_s).abs() < 1e-6);
            t += 0.0013;
        }
    }
}
