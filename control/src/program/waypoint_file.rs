//! Waypoint files: CSV rows of robot-frame points, the format scripts write.
//!
//! ```text
//! # comment lines start with '#'
//! x_m,y_m,speed_m_s,dwell_s
//! 0.29,0.25,,0.5
//! 0.31,0.25,0.02,
//! 0.31,0.27,,1
//! ```
//!
//! The header is required (the first line that is neither blank nor a comment): `x_m,y_m`,
//! optionally followed by `speed_m_s` and then `dwell_s` (either may be left out). The first row
//! is the program's start; every later row is a straight move to its point (at most its speed,
//! when given), then a dwell when `dwell_s > 0`. Points are in the robot frame (metres), with no
//! origin or units to apply: a file means the same wherever it is loaded.
//!
//! Numbers are read as f64 from their exact text like G-code's, but an exponent is allowed
//! (`1e-3`), as scripts print them; `nan` and `inf` are refused. Every error is collected, with
//! its line and column; the size bounds of [`super::source`] apply.

use super::gcode::{line_too_long, parse_number, program_lines, program_too_large};
use super::source::{Diagnostic, MAX_PROGRAM_MOVES, Move, MoveKind, ParsedProgram};

/// The header the file must start with, in words.
const EXPECTED_HEADER: &str =
    "the header must be `x_m,y_m`, optionally followed by `speed_m_s` and then `dwell_s`";

/// Where the optional columns are.
#[derive(Debug, Clone, Copy)]
struct Columns {
    /// Number of fields of every row.
    count: usize,
    /// Index of `speed_m_s`.
    speed: Option<usize>,
    /// Index of `dwell_s`.
    dwell: Option<usize>,
}

/// Parses a waypoint file (the format of the module doc).
///
/// The first row is `start_m` (its dwell, if > 0, the first move; its speed unused, with a
/// warning); every later row a [`MoveKind::Line`] at column 1, followed by a
/// [`MoveKind::Dwell`] (at the dwell field's column) when its dwell is > 0. `Err` holds every
/// error found, sorted by line and column.
pub fn parse_waypoints(text: &str) -> Result<ParsedProgram, Vec<Diagnostic>> {
    if let Some(error) = program_too_large(text) {
        return Err(vec![error]);
    }
    let mut errors = Vec::new();
    let mut warnings = Vec::new();
    let mut moves: Vec<Move> = Vec::new();
    let mut header: Option<(u32, Columns)> = None;
    let mut start: Option<([f64; 2], u32)> = None;
    let mut previous: Option<[f64; 2]> = None;
    let mut rows = 0_usize;
    let mut last_row_line = 0;
    'lines: for (line_no, line) in program_lines(text) {
        if let Some(error) = line_too_long(line, line_no) {
            errors.push(error);
            if header.is_none() {
                // Without its header no row can be read.
                return Err(errors);
            }
            continue;
        }
        let trimmed = line.trim_matches([' ', '\t']);
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let fields = split_fields(line);
        let Some((_, columns)) = header else {
            match parse_header(&fields) {
                Some(columns) => header = Some((line_no, columns)),
                None => {
                    errors.push(Diagnostic::new(
                        line_no,
                        1,
                        format!("{EXPECTED_HEADER} (found `{trimmed}`)"),
                    ));
                    return Err(errors);
                }
            }
            continue;
        };
        rows += 1;
        last_row_line = line_no;
        if fields.len() != columns.count {
            errors.push(Diagnostic::new(
                line_no,
                1,
                format!(
                    "the row has {} fields; the header has {}",
                    fields.len(),
                    columns.count
                ),
            ));
            previous = None;
            continue;
        }
        let row_errors = errors.len();
        let mut number = |index: usize, name: &str| -> Option<f64> {
            let (column, field) = fields[index];
            if field.is_empty() {
                errors.push(Diagnostic::new(line_no, column, format!("{name} is empty")));
                return None;
            }
            match parse_number(field, true) {
                Ok(value) => Some(value),
                Err(message) => {
                    errors.push(Diagnostic::new(
                        line_no,
                        column,
                        format!("{name}: {message}"),
                    ));
                    None
                }
            }
        };
        let x = number(0, "x_m");
        let y = number(1, "y_m");
        let speed = columns.speed.and_then(|index| {
            let (column, field) = fields[index];
            if field.is_empty() {
                return None;
            }
            let speed = number(index, "speed_m_s")?;
            Some((speed, column))
        });
        let dwell = columns.dwell.and_then(|index| {
            let (column, field) = fields[index];
            if field.is_empty() {
                return None;
            }
            let dwell = number(index, "dwell_s")?;
            Some((dwell, column))
        });
        if let Some((speed, column)) = speed
            && speed <= 0.0
        {
            errors.push(Diagnostic::new(
                line_no,
                column,
                format!("speed_m_s must be positive (got {speed})"),
            ));
        }
        if let Some((dwell, column)) = dwell
            && dwell < 0.0
        {
            errors.push(Diagnostic::new(
                line_no,
                column,
                format!("dwell_s must not be negative (got {dwell})"),
            ));
        }
        let (Some(x), Some(y)) = (x, y) else {
            previous = None;
            continue;
        };
        let point = [x, y];
        let mut row_moves = Vec::new();
        if start.is_none() {
            start = Some((point, line_no));
            if let Some((_, column)) = speed {
                warnings.push(Diagnostic::new(
                    line_no,
                    column,
                    "the first row's speed_m_s is not used: the first row is where the program starts",
                ));
            }
        } else if previous == Some(point) {
            errors.push(Diagnostic::new(
                line_no,
                1,
                "the row repeats the previous waypoint",
            ));
        } else {
            row_moves.push(Move {
                line: line_no,
                column: 1,
                kind: MoveKind::Line {
                    to_m: point,
                    feed_m_s: speed.map(|(speed, _)| speed),
                },
            });
        }
        previous = Some(point);
        if let Some((dwell, column)) = dwell
            && dwell > 0.0
        {
            row_moves.push(Move {
                line: line_no,
                column,
                kind: MoveKind::Dwell { duration_s: dwell },
            });
        }
        if errors.len() != row_errors {
            continue;
        }
        for mv in row_moves {
            if moves.len() >= MAX_PROGRAM_MOVES {
                errors.push(Diagnostic::new(
                    line_no,
                    mv.column,
                    format!("the program has more than {MAX_PROGRAM_MOVES} moves; at most {MAX_PROGRAM_MOVES}"),
                ));
                break 'lines;
            }
            moves.push(mv);
        }
    }
    match header {
        None => errors.push(Diagnostic::new(
            1,
            1,
            format!("the file has no header: {EXPECTED_HEADER}"),
        )),
        Some((header_line, _)) if rows < 2 => errors.push(Diagnostic::new(
            if rows == 0 {
                header_line
            } else {
                last_row_line
            },
            1,
            format!(
                "a waypoint file needs at least 2 rows (the start and one move); it has {rows}"
            ),
        )),
        Some(_) => {}
    }
    if !errors.is_empty() {
        errors.sort_by_key(|d| (d.line, d.column));
        return Err(errors);
    }
    let Some((start_m, start_line)) = start else {
        return Err(vec![Diagnostic::new(1, 1, "the file has no waypoint")]);
    };
    Ok(ParsedProgram {
        start_m,
        start_line,
        moves,
        warnings,
    })
}

/// The comma-separated fields of `line`, trimmed of spaces and tabs, each with the column of its
/// first character (of where it would be, if empty).
fn split_fields(line: &str) -> Vec<(u32, &str)> {
    let mut fields = Vec::new();
    let mut column = 1_usize;
    for field in line.split(',') {
        let lead = field.chars().take_while(|&c| c == ' ' || c == '\t').count();
        let trimmed = field.trim_matches([' ', '\t']);
        let at = if trimmed.is_empty() {
            column
        } else {
            column + lead
        };
        fields.push((u32::try_from(at).unwrap_or(u32::MAX), trimmed));
        column += field.chars().count() + 1;
    }
    fields
}

/// The header's columns, or `None` if it is not one of the accepted headers.
fn parse_header(fields: &[(u32, &str)]) -> Option<Columns> {
    let names: Vec<&str> = fields.iter().map(|&(_, name)| name).collect();
    let (speed, dwell) = match names.as_slice() {
        ["x_m", "y_m"] => (None, None),
        ["x_m", "y_m", "speed_m_s"] => (Some(2), None),
        ["x_m", "y_m", "dwell_s"] => (None, Some(2)),
        ["x_m", "y_m", "speed_m_s", "dwell_s"] => (Some(2), Some(3)),
        _ => return None,
    };
    Some(Columns {
        count: names.len(),
        speed,
        dwell,
    })
}

#[cfg(test)]
mod tests {
    use super::super::source::{MAX_LINE_CHARS, MAX_PROGRAM_BYTES};
    use super::*;

    fn ok(text: &str) -> ParsedProgram {
        parse_waypoints(text).unwrap_or_else(|e| panic!("{text:?}: {e:?}"))
    }

    fn errors(text: &str) -> Vec<Diagnostic> {
        match parse_waypoints(text) {
            Ok(p) => panic!("{text:?} parsed: {p:?}"),
            Err(e) => e,
        }
    }

    fn assert_error(text: &str, line: u32, column: u32, message: &str) {
        assert_eq!(
            errors(text),
            vec![Diagnostic::new(line, column, message)],
            "{text:?}"
        );
    }

    fn line(line: u32, to_m: [f64; 2], feed_m_s: Option<f64>) -> Move {
        Move {
            line,
            column: 1,
            kind: MoveKind::Line { to_m, feed_m_s },
        }
    }

    fn dwell(line: u32, column: u32, duration_s: f64) -> Move {
        Move {
            line,
            column,
            kind: MoveKind::Dwell { duration_s },
        }
    }

    #[test]
    fn the_first_row_is_the_start_and_each_later_row_a_line() {
        let p = ok("x_m,y_m\n0.29,0.25\n0.31,0.25\n0.31,0.27");
        assert_eq!(p.start_m, [0.29, 0.25]);
        assert_eq!(p.start_line, 2);
        assert_eq!(
            p.moves,
            vec![line(3, [0.31, 0.25], None), line(4, [0.31, 0.27], None)]
        );
        assert!(p.warnings.is_empty());
    }

    #[test]
    fn speeds_and_dwells() {
        let text = " x_m , y_m , speed_m_s , dwell_s \n0.1,0.2,,0.5\n0.3,0.2,0.05,\n0.3,0.4, ,2\n";
        let p = ok(text);
        assert_eq!(p.start_m, [0.1, 0.2]);
        assert_eq!(
            p.moves,
            vec![
                dwell(2, 10, 0.5),
                line(3, [0.3, 0.2], Some(0.05)),
                line(4, [0.3, 0.4], None),
                dwell(4, 11, 2.0),
            ]
        );
        assert!(p.warnings.is_empty());
        // A dwell column without a speed column; a zero dwell is no move.
        let p = ok("x_m,y_m,dwell_s\n0,0,0\n1,0,1.5\n");
        assert_eq!(p.moves, vec![line(3, [1.0, 0.0], None), dwell(3, 5, 1.5)]);
    }

    #[test]
    fn the_first_rows_speed_is_unused_with_a_warning() {
        let p = ok("x_m,y_m,speed_m_s\n0,0,0.1\n1,0,0.2\n");
        assert_eq!(
            p.warnings,
            vec![Diagnostic::new(
                2,
                5,
                "the first row's speed_m_s is not used: the first row is where the program starts"
            )]
        );
        assert_eq!(p.moves, vec![line(3, [1.0, 0.0], Some(0.2))]);
    }

    #[test]
    fn numbers_may_have_exponents_but_must_be_finite() {
        let p = ok("x_m,y_m\n1e-3,2.5E-1\n-3e-2,+4\n.5,-.5\n");
        assert_eq!(p.start_m, [0.001, 0.25]);
        assert_eq!(
            p.moves,
            vec![line(3, [-0.03, 4.0], None), line(4, [0.5, -0.5], None)]
        );
        let e = errors("x_m,y_m\nnan,0\n0,inf\n1e999,1\n0x10,1\n1.,2\n1,2 # c\n,3\n");
        assert_eq!(
            e,
            vec![
                Diagnostic::new(2, 1, "x_m: `nan` is not a number"),
                Diagnostic::new(3, 3, "y_m: `inf` is not a number"),
                Diagnostic::new(4, 1, "x_m: `1e999` is out of range"),
                Diagnostic::new(5, 1, "x_m: `0x10` is not a number"),
                Diagnostic::new(6, 1, "x_m: `1.` is not a number: write `1` or `1.0`"),
                Diagnostic::new(7, 3, "y_m: `2 # c` is not a number"),
                Diagnostic::new(8, 1, "x_m is empty"),
            ]
        );
    }

    #[test]
    fn speeds_must_be_positive_and_dwells_not_negative() {
        let e = errors(
            "x_m,y_m,speed_m_s,dwell_s\n0,0,,\n1,0,0,\n2,0,-1,\n3,0,nan,\n4,0,,-1\n5,0,1,inf\n",
        );
        assert_eq!(
            e,
            vec![
                Diagnostic::new(3, 5, "speed_m_s must be positive (got 0)"),
                Diagnostic::new(4, 5, "speed_m_s must be positive (got -1)"),
                Diagnostic::new(5, 5, "speed_m_s: `nan` is not a number"),
                Diagnostic::new(6, 6, "dwell_s must not be negative (got -1)"),
                Diagnostic::new(7, 7, "dwell_s: `inf` is not a number"),
            ]
        );
    }

    #[test]
    fn the_header_is_required_and_exact() {
        for header in [
            "x,y",
            "y_m,x_m",
            "x_m,y_m,dwell_s,speed_m_s",
            "x_m,y_m,foo",
            "X_M,Y_M",
            "x_m",
            "0,0",
            "x_m;y_m",
        ] {
            let text = format!("{header}\n0,0\n1,1\n");
            assert_error(
                &text,
                1,
                1,
                &format!("{EXPECTED_HEADER} (found `{header}`)"),
            );
        }
        assert_error(
            "",
            1,
            1,
            &format!("the file has no header: {EXPECTED_HEADER}"),
        );
        assert_error(
            "# only a comment\n\n",
            1,
            1,
            &format!("the file has no header: {EXPECTED_HEADER}"),
        );
        // Comments and blank lines may come first, and between rows; CRLF is fine.
        let p = ok("# made by a script\r\n\r\nx_m,y_m\r\n0,0\r\n  # halfway\r\n\r\n1,1\r\n");
        assert_eq!(p.start_line, 4);
        assert_eq!(p.moves, vec![line(7, [1.0, 1.0], None)]);
    }

    #[test]
    fn rows_must_match_the_header() {
        assert_eq!(
            errors("x_m,y_m\n0,0\n1,1,1\n2\n3,3\n"),
            vec![
                Diagnostic::new(3, 1, "the row has 3 fields; the header has 2"),
                Diagnostic::new(4, 1, "the row has 1 fields; the header has 2"),
            ]
        );
    }

    #[test]
    fn a_row_may_not_repeat_the_previous_point() {
        assert_error(
            "x_m,y_m\n0,0\n0.0,0\n",
            3,
            1,
            "the row repeats the previous waypoint",
        );
        // Coming back later is fine.
        assert_eq!(ok("x_m,y_m\n0,0\n1,0\n0,0\n").moves.len(), 2);
    }

    #[test]
    fn at_least_two_rows() {
        assert_error(
            "x_m,y_m\n0,0\n",
            2,
            1,
            "a waypoint file needs at least 2 rows (the start and one move); it has 1",
        );
        assert_error(
            "x_m,y_m\n",
            1,
            1,
            "a waypoint file needs at least 2 rows (the start and one move); it has 0",
        );
    }

    #[test]
    fn size_bounds() {
        let row = "0.25,0.25\n0.30,0.25\n";
        let text = format!("x_m,y_m\n{}", row.repeat(1_000_000 / row.len()));
        let e = errors(&text);
        assert_eq!(e.len(), 1);
        assert_eq!(
            e[0].message,
            format!(
                "the program is {} bytes; at most {MAX_PROGRAM_BYTES}",
                text.len()
            )
        );
        let n = "0.25,0.25\n".len();
        let crossed = MAX_PROGRAM_BYTES - "x_m,y_m\n".len();
        assert_eq!(e[0].line as usize, 2 + crossed / n);
        // A long row is an error; the rows after it are read.
        let text = format!("x_m,y_m\n0,0\n1,{}\n2,2\n3,x\n", "0".repeat(100_000));
        assert_eq!(
            errors(&text),
            vec![
                Diagnostic::new(
                    3,
                    MAX_LINE_CHARS as u32 + 1,
                    format!("line is 100002 characters long; at most {MAX_LINE_CHARS}")
                ),
                Diagnostic::new(5, 3, "y_m: `x` is not a number"),
            ]
        );
        // A long header: nothing more can be read.
        let text = format!("x_m,y_m{}\n0,0\n1,1\n", " ".repeat(2000));
        assert_eq!(errors(&text).len(), 1);
    }

    #[test]
    fn more_moves_than_the_bound_is_an_error_at_that_line() {
        let mut text = String::from("x_m,y_m\n");
        for k in 0..=MAX_PROGRAM_MOVES {
            text.push_str(&format!("{k},0\n"));
        }
        assert_eq!(ok(&text).moves.len(), MAX_PROGRAM_MOVES);
        text.push_str("0,1\n0,2\n");
        assert_eq!(
            errors(&text),
            vec![Diagnostic::new(
                MAX_PROGRAM_MOVES as u32 + 3,
                1,
                format!(
                    "the program has more than {MAX_PROGRAM_MOVES} moves; at most {MAX_PROGRAM_MOVES}"
                )
            )]
        );
    }

    #[test]
    fn random_input_never_panics() {
        const TOKENS: &[&str] = &[
            "x_m",
            "y_m",
            "speed_m_s",
            "dwell_s",
            ",",
            ",",
            ",",
            "\n",
            "\n",
            "\r\n",
            "#",
            " ",
            "0",
            "1",
            "-2.5",
            ".5",
            "1e-3",
            "1e999",
            "nan",
            "inf",
            "-",
            "+",
            ".",
            "e",
            "é",
            "0,0",
            "x_m,y_m,speed_m_s,dwell_s\n",
        ];
        let mut state = 0x5eed_u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) as usize
        };
        for round in 0..4000_u32 {
            let mut text = String::new();
            if round.is_multiple_of(2) {
                text.push_str("x_m,y_m,speed_m_s,dwell_s\n0,0,,\n");
            }
            for _ in 0..next() % 80 {
                if next().is_multiple_of(5) {
                    text.push(char::from(b' ' + (next() % 95) as u8));
                } else {
                    text.push_str(TOKENS[next() % TOKENS.len()]);
                }
            }
            match parse_waypoints(&text) {
                Ok(p) => {
                    assert!(p.start_m.iter().all(|v| v.is_finite()));
                    assert!(!p.moves.is_empty());
                }
                Err(e) => {
                    assert!(!e.is_empty());
                    assert!(e.iter().all(|d| d.line >= 1 && d.column >= 1), "{e:?}");
                }
            }
        }
    }
}
