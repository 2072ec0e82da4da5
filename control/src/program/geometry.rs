//! From a parsed program to its geometry: moves of lines and arcs between stops, corners rounded
//! where G64 P allows, dwells and pauses between them.
//!
//! A junction whose tangents differ by at most [`TANGENT_RAD`] is passed without stopping (a
//! line into a tangent arc, CAM output's rounding). Any other corner stops exactly, unless
//! blending is on and both sides are straight: then a circular fillet replaces it, its middle
//! within the G64 P tolerance of the programmed corner, using at most half of each line (a
//! reversal, above [`MAX_BLEND_TURN_RAD`], still stops). An arc ends on its own circle (the
//! parser allows the programmed end a small tolerance off it), and the next move starts there.

use nalgebra::Vector2;

use super::source::{Corner, Diagnostic, MoveKind, ParsedProgram};
use crate::trajectory::{Piece, PlacedPiece, Span};

/// Junctions whose tangents differ by at most this are continuous [rad].
pub const TANGENT_RAD: f64 = 1e-3;
/// Corners turning more than this stop even when blending is on [rad] (170°).
pub const MAX_BLEND_TURN_RAD: f64 = 170.0 * std::f64::consts::PI / 180.0;
/// Moves shorter than this do not move [m].
const MIN_LENGTH_M: f64 = 1e-9;

/// A piece with its speed cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CappedPiece {
    /// The placed piece.
    pub placed: PlacedPiece,
    /// Its feed as a speed cap [m/s] (`None`: a rapid, the limits only).
    pub cap_m_s: Option<f64>,
}

/// What happens between two points in time, before timing.
// A stop is a whole `Span` (whose move variant is large); drafts are built once per program.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Draft {
    /// Pieces traversed from rest to rest.
    Move {
        /// The pieces (start along the move set).
        pieces: Vec<CappedPiece>,
        /// Length [m].
        length_m: f64,
    },
    /// A dwell or an M0 pause: a span as it will run.
    Stop(Span),
}

fn turn_rad(from: &Vector2<f64>, to: &Vector2<f64>) -> f64 {
    (from.x * to.y - from.y * to.x).atan2(from.dot(to))
}

/// The signed sweep of an arc about `c` from `a` to `b` (ccw positive; a full turn when the
/// ends coincide).
fn sweep_rad(c: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>, clockwise: bool) -> f64 {
    let tau = std::f64::consts::TAU;
    let (ra, rb) = (a - c, b - c);
    let a0 = ra.y.atan2(ra.x);
    let a1 = rb.y.atan2(rb.x);
    let same = (b - a).norm() <= 1e-9 * (1.0 + ra.norm());
    if clockwise {
        let d = (a0 - a1).rem_euclid(tau);
        -(if same || d == 0.0 { tau } else { d })
    } else {
        let d = (a1 - a0).rem_euclid(tau);
        if same || d == 0.0 { tau } else { d }
    }
}

struct Builder {
    drafts: Vec<Draft>,
    current: Vec<CappedPiece>,
    corner: Corner,
    here: Vector2<f64>,
    warnings: Vec<Diagnostic>,
}

impl Builder {
    fn close_move(&mut self) {
        if self.current.is_empty() {
            return;
        }
        let mut pieces = std::mem::take(&mut self.current);
        let mut s = 0.0;
        for p in &mut pieces {
            p.placed.start_m = s;
            s += p.placed.piece.length_m();
        }
        self.drafts.push(Draft::Move {
            pieces,
            length_m: s,
        });
    }

    fn push_piece(&mut self, piece: Piece, line: u32, column: u32, cap_m_s: Option<f64>) {
        let next = CappedPiece {
            placed: PlacedPiece {
                start_m: 0.0,
                piece,
                line,
                column,
            },
            cap_m_s,
        };
        let Some(prev) = self.current.last().copied() else {
            self.current.push(next);
            return;
        };
        let t1 = prev.placed.piece.at(prev.placed.piece.length_m()).tangent;
        let t2 = piece.at(0.0).tangent;
        let turn = turn_rad(&t1, &t2);
        if turn.abs() <= TANGENT_RAD {
            self.current.push(next);
            return;
        }
        if let (
            Corner::Blend { tolerance_m },
            Piece::Line {
                from_m: a,
                length_m: la,
                ..
            },
            Piece::Line {
                length_m: lb,
                direction: d2,
                ..
            },
        ) = (self.corner, prev.placed.piece, piece)
            && turn.abs() <= MAX_BLEND_TURN_RAD
        {
            let half = turn.abs() / 2.0;
            let mut radius = tolerance_m / (1.0 / half.cos() - 1.0);
            let mut cut = radius * half.tan();
            let most = 0.5 * la.min(lb);
            if cut > most {
                cut = most;
                radius = cut / half.tan();
            }
            let corner = prev.placed.piece.end_m();
            let p1 = corner - t1 * cut;
            let p2 = corner + d2 * cut;
            let normal = Vector2::new(-t1.y, t1.x) * turn.signum();
            let center = p1 + normal * radius;
            let last = self.current.len() - 1;
            if la - cut > MIN_LENGTH_M {
                self.current[last].placed.piece = Piece::line(a, p1);
            } else {
                self.current.pop();
            }
            let cap = match (prev.cap_m_s, cap_m_s) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
            self.current.push(CappedPiece {
                placed: PlacedPiece {
                    start_m: 0.0,
                    piece: Piece::arc(center, p1, turn),
                    line,
                    column,
                },
                cap_m_s: cap,
            });
            if lb - cut > MIN_LENGTH_M {
                let end = piece.end_m();
                self.current.push(CappedPiece {
                    placed: PlacedPiece {
                        start_m: 0.0,
                        piece: Piece::line(p2, end),
                        line,
                        column,
                    },
                    ..next
                });
            }
            return;
        }
        self.close_move();
        self.current.push(next);
    }
}

/// The program's moves and stops, in order; warnings for moves that do not move and for
/// corners G64 cannot round.
pub fn build(program: &ParsedProgram) -> (Vec<Draft>, Vec<Diagnostic>) {
    let mut b = Builder {
        drafts: Vec::new(),
        current: Vec::new(),
        corner: Corner::ExactStop,
        here: Vector2::from(program.start_m),
        warnings: Vec::new(),
    };
    for m in &program.moves {
        let (piece, cap) = match m.kind {
            MoveKind::Rapid { to_m } => (line_to(b.here, to_m), None),
            MoveKind::Line { to_m, feed_m_s } => (line_to(b.here, to_m), feed_m_s),
            MoveKind::Arc {
                to_m,
                center_m,
                clockwise,
                feed_m_s,
            } => {
                let (c, to) = (Vector2::from(center_m), Vector2::from(to_m));
                let sweep = sweep_rad(c, b.here, to, clockwise);
                let piece = Piece::arc(c, b.here, sweep);
                (
                    (piece.length_m() > MIN_LENGTH_M).then_some(piece),
                    Some(feed_m_s),
                )
            }
            MoveKind::Dwell { duration_s } => {
                b.close_move();
                if duration_s > 0.0 {
                    b.drafts.push(Draft::Stop(Span::Dwell {
                        position_m: b.here,
                        duration_s,
                        source: (m.line, m.column),
                    }));
                }
                continue;
            }
            MoveKind::Pause => {
                b.close_move();
                b.drafts.push(Draft::Stop(Span::Pause {
                    position_m: b.here,
                    source: (m.line, m.column),
                }));
                continue;
            }
            MoveKind::SetCorner(corner) => {
                b.corner = corner;
                continue;
            }
        };
        match piece {
            Some(piece) => {
                b.here = piece.end_m();
                b.push_piece(piece, m.line, m.column, cap);
            }
            None => b.warnings.push(Diagnostic::new(
                m.line,
                m.column,
                "this move does not move (its end is where it starts)",
            )),
        }
    }
    b.close_move();
    (b.drafts, b.warnings)
}

fn line_to(here: Vector2<f64>, to_m: [f64; 2]) -> Option<Piece> {
    let to = Vector2::from(to_m);
    ((to - here).norm() > MIN_LENGTH_M).then(|| Piece::line(here, to))
}

#[cfg(test)]
mod tests {
    use super::super::source::Move;
    use super::*;

    fn program(moves: &[MoveKind]) -> ParsedProgram {
        ParsedProgram {
            start_m: [0.25, 0.21],
            start_line: 1,
            moves: moves
                .iter()
                .enumerate()
                .map(|(k, kind)| Move {
                    line: k as u32 + 2,
                    column: 1,
                    kind: *kind,
                })
                .collect(),
            warnings: Vec::new(),
        }
    }

    fn feed(to: [f64; 2]) -> MoveKind {
        MoveKind::Line {
            to_m: to,
            feed_m_s: Some(0.5),
        }
    }

    #[test]
    fn a_corner_stops_exactly_unless_blending_rounds_it_within_the_tolerance() {
        let square = [feed([0.33, 0.21]), feed([0.33, 0.29]), feed([0.25, 0.29])];
        let (drafts, _) = build(&program(&square));
        assert_eq!(drafts.len(), 3, "three moves, a stop at each corner");
        let mut blended = vec![MoveKind::SetCorner(Corner::Blend { tolerance_m: 0.001 })];
        blended.extend(square);
        let (drafts, _) = build(&program(&blended));
        assert_eq!(drafts.len(), 1, "one move through both corners");
        let Draft::Move { pieces, length_m } = &drafts[0] else {
            panic!()
        };
        assert_eq!(pieces.len(), 5, "line, fillet, line, fillet, line");
        // A 90° fillet 1 mm from the corner: r = 1 mm / (√2 − 1).
        let Piece::Arc { radius_m, .. } = pieces[1].placed.piece else {
            panic!()
        };
        assert!((radius_m - 0.001 / (2f64.sqrt() - 1.0)).abs() < 1e-12);
        let mid = pieces[1]
            .placed
            .piece
            .at(pieces[1].placed.piece.length_m() / 2.0);
        let off = (mid.position_m - Vector2::new(0.33, 0.21)).norm();
        assert!((off - 0.001).abs() < 1e-12, "{off}");
        // Continuous: each piece starts where the previous ends, with the same tangent.
        for w in pieces.windows(2) {
            let (a, b) = (&w[0].placed, &w[1].placed);
            assert!((a.piece.end_m() - b.piece.at(0.0).position_m).norm() < 1e-12);
            let ta = a.piece.at(a.piece.length_m()).tangent;
            assert!((ta - b.piece.at(0.0).tangent).norm() < 1e-9);
            assert!((b.start_m - a.start_m - a.piece.length_m()).abs() < 1e-15);
        }
        assert!(*length_m < 0.24);
    }

    #[test]
    fn a_line_into_a_tangent_arc_does_not_stop_and_a_full_circle_turns_once() {
        let moves = [
            feed([0.29, 0.21]),
            MoveKind::Arc {
                to_m: [0.29, 0.21],
                center_m: [0.29, 0.25],
                clockwise: false,
                feed_m_s: 0.5,
            },
        ];
        let (drafts, _) = build(&program(&moves));
        assert_eq!(drafts.len(), 1);
        let Draft::Move { pieces, .. } = &drafts[0] else {
            panic!()
        };
        let len = pieces[1].placed.piece.length_m();
        assert!((len - std::f64::consts::TAU * 0.04).abs() < 1e-12);
    }

    #[test]
    fn clockwise_quarter_arc_sweeps_minus_a_quarter_turn() {
        let c = Vector2::new(0.0, 0.0);
        let s = sweep_rad(c, Vector2::new(0.0, 1.0), Vector2::new(1.0, 0.0), true);
        assert!((s + std::f64::consts::FRAC_PI_2).abs() < 1e-12, "{s}");
        let s = sweep_rad(c, Vector2::new(0.0, 1.0), Vector2::new(1.0, 0.0), false);
        assert!((s - 3.0 * std::f64::consts::FRAC_PI_2).abs() < 1e-12, "{s}");
    }

    #[test]
    fn dwells_and_pauses_split_moves_and_a_null_move_is_a_warning() {
        let moves = [
            feed([0.30, 0.21]),
            MoveKind::Dwell { duration_s: 0.5 },
            feed([0.30, 0.21]),
            MoveKind::Pause,
            feed([0.30, 0.25]),
        ];
        let (drafts, warnings) = build(&program(&moves));
        assert!(
            matches!(drafts[1], Draft::Stop(Span::Dwell { duration_s, source: (3, 1), .. }) if duration_s == 0.5)
        );
        assert!(matches!(
            drafts[2],
            Draft::Stop(Span::Pause { source: (5, 1), .. })
        ));
        assert_eq!(drafts.len(), 4);
        assert_eq!(warnings.len(), 1);
        assert_eq!(warnings[0].line, 4);
    }
}
