//! G-code: the subset a planar two-axis robot can run, read with LinuxCNC's semantics.
//!
//! The subset is what a path in the XY plane needs and nothing else: motion `G0` `G1` `G2` `G3`
//! (arcs by `I`/`J` or `R`), `G4 P` dwell, `G17` (the only plane), units `G20`/`G21`, distance
//! mode `G90`/`G91`, corners `G61`/`G64 P`, `M0` pause and `M2`/`M30` end, with `N` line numbers,
//! `;` and `( )` comments and `%` delimiter lines. Every other letter or code is refused by name
//! with its line and column, never skipped: a program that asks for something the robot cannot
//! do (a Z move, cutter compensation, a spindle) must not run as if it had not asked.
//!
//! Numbers are read as f64 from their exact text (`[+-]?digits[.digits]` or `[+-]?.digits`; no
//! exponents, `nan` or `inf`), not through a G-code crate's f32, so that a program's points are
//! the nearest f64 to what it says and a replay reproduces them bit for bit. Coordinates are
//! converted to robot-frame metres here: `robot = origin_m + value · unit`.
//!
//! The parser collects every error it finds (one line's error does not hide the next line's) and
//! never panics. A block whose words cannot be read (a bad number, an unclosed comment) or clash
//! (two codes of one modal group, a letter twice) is not run at all; a block with another error
//! still updates the modal state and the current point, so later lines are checked against what
//! the program meant rather than against a cascade of the first error.

use super::source::{
    Corner, Diagnostic, MAX_LINE_CHARS, MAX_PROGRAM_BYTES, MAX_PROGRAM_MOVES, Move, MoveKind,
    ParsedProgram,
};

/// One millimetre [m] (G21).
const MM: f64 = 0.001;
/// One inch [m] (G20).
const INCH: f64 = 0.0254;

/// The supported codes, quoted when refusing one.
const SUBSET: &str = "(the subset: G0 G1 G2 G3 G4 G17 G20 G21 G61 G64 G90 G91, M0 M2 M30)";
/// The warning of a program that moves before it names its units.
const UNITS_WARNING: &str = "no G20/G21 before the first move: millimetres assumed";
/// The error of a first move that does not fix the start.
const FIRST_MOVE: &str = "the first move must give X and Y in absolute coordinates (G90): it sets where the program starts";
/// The error of a feed move without a positive feed.
const FEED: &str = "feed rate F must be positive (set F before the first G1/G2/G3)";

/// Parses a G-code program (the subset of the module doc) into robot-frame metres.
///
/// `origin_m` is where the program's zero lies in the robot frame (metres): a point `(X, Y)` in
/// program units is `origin_m + (X, Y) · unit`. The end of the first motion block is the
/// program's start (`start_m`, `start_line`) and is not in `moves`; it must give X and Y in
/// absolute mode. `Err` holds every error found, sorted by line and column.
pub fn parse_gcode(text: &str, origin_m: [f64; 2]) -> Result<ParsedProgram, Vec<Diagnostic>> {
    if let Some(error) = program_too_large(text) {
        return Err(vec![error]);
    }
    let mut parser = Parser::new(origin_m);
    let mut after_end_warned = false;
    for (line_no, line) in program_lines(text) {
        if parser.stopped {
            break;
        }
        if let Some(code) = parser.ended {
            if !after_end_warned && !is_blank_gcode(line) {
                parser.warnings.push(Diagnostic::new(
                    line_no,
                    1,
                    format!("lines after M{code} are not run"),
                ));
                after_end_warned = true;
            }
            if after_end_warned {
                break;
            }
            continue;
        }
        if let Some(error) = line_too_long(line, line_no) {
            parser.errors.push(error);
            continue;
        }
        match lex_line(line, line_no, &mut parser.errors) {
            Some(words) => parser.run_block(line_no, &words),
            // The line's words are unknown: nothing of it runs; it may have been the first move.
            None => parser.first_move_attempted = true,
        }
    }
    parser.finish()
}

/// The lines of `text`, numbered from 1, without their `\r` (and without a leading byte-order
/// mark).
pub(super) fn program_lines(text: &str) -> impl Iterator<Item = (u32, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.split('\n').enumerate().map(|(index, line)| {
        (
            u32::try_from(index + 1).unwrap_or(u32::MAX),
            line.strip_suffix('\r').unwrap_or(line),
        )
    })
}

/// The error of a text over [`MAX_PROGRAM_BYTES`], at the line and column where the limit is
/// crossed; `None` when it is within the limit.
pub(super) fn program_too_large(text: &str) -> Option<Diagnostic> {
    if text.len() <= MAX_PROGRAM_BYTES {
        return None;
    }
    let head = &text.as_bytes()[..MAX_PROGRAM_BYTES];
    let line = head.iter().filter(|&&b| b == b'\n').count() + 1;
    let line_start = head.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    let mut cut = MAX_PROGRAM_BYTES;
    while !text.is_char_boundary(cut) {
        cut -= 1;
    }
    let column = text[line_start..cut].chars().count() + 1;
    Some(Diagnostic::new(
        u32::try_from(line).unwrap_or(u32::MAX),
        u32::try_from(column).unwrap_or(u32::MAX),
        format!(
            "the program is {} bytes; at most {MAX_PROGRAM_BYTES}",
            text.len()
        ),
    ))
}

/// The error of a line over [`MAX_LINE_CHARS`] characters (at column `MAX_LINE_CHARS + 1`);
/// `None` when it is within the limit.
pub(super) fn line_too_long(line: &str, line_no: u32) -> Option<Diagnostic> {
    if line.len() <= MAX_LINE_CHARS {
        return None;
    }
    let chars = line.chars().count();
    (chars > MAX_LINE_CHARS).then(|| {
        Diagnostic::new(
            line_no,
            u32::try_from(MAX_LINE_CHARS + 1).unwrap_or(u32::MAX),
            format!("line is {chars} characters long; at most {MAX_LINE_CHARS}"),
        )
    })
}

/// Parses a number from its exact text: `[+-]?digits[.digits]` or `[+-]?.digits`, followed by
/// an exponent `[eE][+-]?digits` only if `allow_exponent`. `Err`: why not, quoting the text.
pub(super) fn parse_number(text: &str, allow_exponent: bool) -> Result<f64, String> {
    if !strict_syntax(text.as_bytes(), allow_exponent) {
        let unsigned = text.trim_start_matches(['+', '-']).to_ascii_lowercase();
        let message = if matches!(unsigned.as_str(), "nan" | "inf" | "infinity") {
            format!("`{text}` is not a number")
        } else if !allow_exponent
            && text.contains(['e', 'E'])
            && strict_syntax(text.as_bytes(), true)
        {
            format!("`{text}` is not a number: G-code numbers take no exponent")
        } else if let Some(whole) = text.strip_suffix('.')
            && strict_syntax(whole.as_bytes(), allow_exponent)
        {
            format!("`{text}` is not a number: write `{whole}` or `{whole}.0`")
        } else {
            format!("`{text}` is not a number")
        };
        return Err(message);
    }
    match text.parse::<f64>() {
        Ok(value) if value.is_finite() => Ok(value),
        Ok(_) => Err(format!("`{text}` is out of range")),
        Err(_) => Err(format!("`{text}` is not a number")),
    }
}

/// Whether `s` is `[+-]?(digits[.digits]|.digits)`, with `([eE][+-]?digits)?` if `exponent`.
fn strict_syntax(s: &[u8], exponent: bool) -> bool {
    let mut i = 0;
    if i < s.len() && (s[i] == b'+' || s[i] == b'-') {
        i += 1;
    }
    let int_start = i;
    while i < s.len() && s[i].is_ascii_digit() {
        i += 1;
    }
    let int_digits = i - int_start;
    if i < s.len() && s[i] == b'.' {
        i += 1;
        let frac_start = i;
        while i < s.len() && s[i].is_ascii_digit() {
            i += 1;
        }
        if i == frac_start {
            return false;
        }
    } else if int_digits == 0 {
        return false;
    }
    if exponent && i < s.len() && (s[i] == b'e' || s[i] == b'E') {
        i += 1;
        if i < s.len() && (s[i] == b'+' || s[i] == b'-') {
            i += 1;
        }
        let exp_start = i;
        while i < s.len() && s[i].is_ascii_digit() {
            i += 1;
        }
        if i == exp_start {
            return false;
        }
    }
    i == s.len()
}

/// Whether a line after M2/M30 says nothing: blank, a `%` line, or only comments.
fn is_blank_gcode(line: &str) -> bool {
    let mut rest = line.trim_start_matches([' ', '\t']);
    if rest.starts_with('%') {
        return true;
    }
    loop {
        rest = rest.trim_start_matches([' ', '\t']);
        if rest.is_empty() || rest.starts_with(';') {
            return true;
        }
        match rest.strip_prefix('(') {
            Some(comment) => match comment.find(')') {
                Some(end) => rest = &comment[end + 1..],
                None => return true,
            },
            None => return false,
        }
    }
}

/// One word of a block: a letter (upper case) and its number.
#[derive(Debug, Clone)]
struct Word {
    /// The letter, upper case.
    letter: char,
    /// The number.
    value: f64,
    /// The number as written (for naming G and M codes).
    text: String,
    /// Column of the letter, 1-based.
    column: u32,
}

/// The letters the subset reads.
const LETTERS: &str = "GMNXYIJRFP";

/// Why a letter outside the subset is refused.
fn unsupported_letter(letter: char) -> String {
    match letter {
        'Z' => "Z is not supported: the robot is planar".to_owned(),
        'A' | 'B' | 'C' | 'U' | 'V' | 'W' => {
            format!("{letter} is not supported: the robot is planar, with X and Y only")
        }
        'K' => "K is not supported: arcs in the XY plane (G17) take I and J".to_owned(),
        'S' => "S is not supported: the robot has no spindle".to_owned(),
        'T' => "T is not supported: the robot has no tool changer".to_owned(),
        'O' => "O is not supported: no subroutines or control flow".to_owned(),
        _ => format!("{letter} is not supported (the words: G M N X Y I J R F P)"),
    }
}

/// Column (1-based) of the character at `index`.
fn column_of(index: usize) -> u32 {
    u32::try_from(index + 1).unwrap_or(u32::MAX)
}

/// Whether `c` separates words.
fn is_space(c: char) -> bool {
    c == ' ' || c == '\t'
}

/// Splits one line into its words. `None`: the line has an error that leaves its words unknown
/// (pushed to `errors`); a refused letter is an error too but leaves the other words known.
fn lex_line(line: &str, line_no: u32, errors: &mut Vec<Diagnostic>) -> Option<Vec<Word>> {
    let chars: Vec<char> = line.chars().collect();
    let n = chars.len();
    let mut words = Vec::new();
    let mut known = true;
    let mut i = 0;
    while i < n && is_space(chars[i]) {
        i += 1;
    }
    if i < n && chars[i] == '%' {
        return Some(words);
    }
    loop {
        while i < n && is_space(chars[i]) {
            i += 1;
        }
        if i >= n {
            break;
        }
        let c = chars[i];
        if c == ';' {
            break;
        }
        if c == '(' {
            match chars[i + 1..].iter().position(|&d| d == ')') {
                Some(k) => {
                    i += k + 2;
                    continue;
                }
                None => {
                    errors.push(Diagnostic::new(
                        line_no,
                        column_of(i),
                        "unclosed `(` comment: a comment ends with `)` on its line",
                    ));
                    return None;
                }
            }
        }
        if c.is_ascii_alphabetic() {
            let letter = c.to_ascii_uppercase();
            let column = column_of(i);
            i += 1;
            while i < n && is_space(chars[i]) {
                i += 1;
            }
            let start = i;
            i = scan_number(&chars, start);
            let text: String = chars[start..i].iter().collect();
            if !LETTERS.contains(letter) {
                errors.push(Diagnostic::new(line_no, column, unsupported_letter(letter)));
                continue;
            }
            if text.is_empty() {
                errors.push(Diagnostic::new(
                    line_no,
                    column,
                    format!("{letter} has no number"),
                ));
                known = false;
                continue;
            }
            match parse_number(&text, false) {
                Ok(value) => words.push(Word {
                    letter,
                    value,
                    text,
                    column,
                }),
                Err(message) => {
                    errors.push(Diagnostic::new(
                        line_no,
                        column,
                        format!("{letter}: {message}"),
                    ));
                    known = false;
                }
            }
            continue;
        }
        let message = match c {
            '/' => "`/` (block delete) is not supported".to_owned(),
            '#' => "`#` (parameters) is not supported".to_owned(),
            '[' | ']' => "`[` `]` (expressions) are not supported".to_owned(),
            '%' => "`%` is only allowed at the start of a line (a program delimiter)".to_owned(),
            _ => format!("unexpected character `{}`", c.escape_debug()),
        };
        errors.push(Diagnostic::new(line_no, column_of(i), message));
        return None;
    }
    known.then_some(words)
}

/// The end of the number text that starts at `start`: a sign, then digits and dots, and an
/// exponent if one follows (to refuse it by name); or a sign and `nan`/`inf`/`infinity`.
fn scan_number(chars: &[char], start: usize) -> usize {
    let n = chars.len();
    let mut i = start;
    if i < n && (chars[i] == '+' || chars[i] == '-') {
        i += 1;
    }
    if i < n && chars[i].is_ascii_alphabetic() {
        // At most "infinity" and one more letter: a longer run is words, read one by one.
        let mut j = i;
        while j < n && j - i < 9 && chars[j].is_ascii_alphabetic() {
            j += 1;
        }
        let word: String = chars[i..j].iter().collect::<String>().to_ascii_lowercase();
        let alone = j >= n || !chars[j].is_ascii_alphabetic();
        if alone && matches!(word.as_str(), "nan" | "inf" | "infinity") {
            return j;
        }
    }
    let digits_start = i;
    while i < n && (chars[i].is_ascii_digit() || chars[i] == '.') {
        i += 1;
    }
    let has_digit = chars[digits_start..i].iter().any(char::is_ascii_digit);
    if has_digit && i < n && (chars[i] == 'e' || chars[i] == 'E') {
        let mut j = i + 1;
        if j < n && (chars[j] == '+' || chars[j] == '-') {
            j += 1;
        }
        if j < n && chars[j].is_ascii_digit() {
            while j < n && chars[j].is_ascii_digit() {
                j += 1;
            }
            i = j;
        }
    }
    i
}

/// What a G or M code asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Code {
    /// G0 … G3.
    Motion(u8),
    /// G4.
    Dwell,
    /// G17.
    Plane,
    /// G20 / G21: the unit [m].
    Units(f64),
    /// G61.
    ExactStop,
    /// G64.
    Blend,
    /// G90 (false) / G91 (true).
    Incremental(bool),
    /// M0.
    Pause,
    /// M2 / M30.
    End(u8),
}

impl Code {
    /// The modal group (one code of a group per block).
    fn group(self) -> u8 {
        match self {
            Code::Motion(_) => 1,
            Code::Dwell => 0,
            Code::Plane => 2,
            Code::Units(_) => 6,
            Code::ExactStop | Code::Blend => 13,
            Code::Incremental(_) => 3,
            Code::Pause | Code::End(_) => 4,
        }
    }
}

/// The code's name as LinuxCNC reads it (`G01` is `G1`; `G91.1` stays `G91.1`), and its number
/// when it is a whole one.
fn code_name(word: &Word) -> (String, Option<u32>) {
    let whole = !word.text.starts_with(['+', '-'])
        && word.value.fract() == 0.0
        && (0.0..1e6).contains(&word.value);
    if whole {
        // Whole, non-negative and below 1e6: the cast is exact.
        let number = word.value as u32;
        (format!("{}{number}", word.letter), Some(number))
    } else {
        (format!("{}{}", word.letter, word.text), None)
    }
}

/// Classifies a G or M word; `Err`: why it is refused.
fn classify(word: &Word) -> Result<(Code, String), String> {
    let (name, number) = code_name(word);
    let code = match (word.letter, number) {
        ('G', Some(n @ 0..=3)) => Code::Motion(n as u8),
        ('G', Some(4)) => Code::Dwell,
        ('G', Some(17)) => Code::Plane,
        ('G', Some(18 | 19)) => {
            return Err(format!(
                "{name} is not supported: the robot works in the XY plane (G17)"
            ));
        }
        ('G', Some(20)) => Code::Units(INCH),
        ('G', Some(21)) => Code::Units(MM),
        ('G', Some(61)) => Code::ExactStop,
        ('G', Some(64)) => Code::Blend,
        ('G', Some(90)) => Code::Incremental(false),
        ('G', Some(91)) => Code::Incremental(true),
        ('M', Some(0)) => Code::Pause,
        ('M', Some(n @ (2 | 30))) => Code::End(n as u8),
        _ => return Err(format!("{name} is not supported {SUBSET}")),
    };
    Ok((code, name))
}

/// A word's value and column.
type Slot = Option<(f64, u32)>;

/// One block's words, sorted by meaning.
#[derive(Debug, Default)]
struct Block {
    /// G0 … G3 and its column.
    motion: Option<(u8, u32)>,
    /// G4's column.
    dwell: Option<u32>,
    /// G20/G21's unit [m].
    units: Option<f64>,
    /// G61 (true) or G64 (false), and its column.
    corner: Option<(bool, u32)>,
    /// G90 (false) / G91 (true).
    incremental: Option<bool>,
    /// M0 (0), M2 or M30, and its column.
    stop: Option<(u8, u32)>,
    x: Slot,
    y: Slot,
    i: Slot,
    j: Slot,
    r: Slot,
    f: Slot,
    p: Slot,
    n: Slot,
}

/// The interpreter's state between blocks.
struct Parser {
    /// The program's zero in the robot frame [m].
    origin: [f64; 2],
    /// The current unit [m].
    unit: f64,
    /// Whether a G20/G21 was seen.
    units_set: bool,
    /// G91 in effect.
    incremental: bool,
    /// The modal motion (G0 … G3).
    mode: Option<u8>,
    /// The feed as written [program units/min].
    feed: Option<f64>,
    /// The current point [m]; `None` before the start.
    pos: Option<[f64; 2]>,
    /// The start [m], once the first move has set it.
    start: Option<[f64; 2]>,
    /// The line of the start.
    start_line: u32,
    /// Whether a block tried to be the first move (so "no move" would be wrong).
    first_move_attempted: bool,
    moves: Vec<Move>,
    warnings: Vec<Diagnostic>,
    errors: Vec<Diagnostic>,
    /// The move bound was crossed: nothing more is read.
    stopped: bool,
    /// M2 or M30 was read.
    ended: Option<u8>,
}

impl Parser {
    /// The state before the program's first line.
    fn new(origin: [f64; 2]) -> Self {
        Self {
            origin,
            unit: MM,
            units_set: false,
            incremental: false,
            mode: None,
            feed: None,
            pos: None,
            start: None,
            start_line: 0,
            first_move_attempted: false,
            moves: Vec::new(),
            warnings: Vec::new(),
            errors: Vec::new(),
            stopped: false,
            ended: None,
        }
    }

    /// Records an error.
    fn error(&mut self, line: u32, column: u32, message: impl Into<String>) {
        self.errors.push(Diagnostic::new(line, column, message));
    }

    /// Appends a move, unless the program already has [`MAX_PROGRAM_MOVES`].
    fn push(&mut self, line: u32, column: u32, kind: MoveKind) {
        if self.stopped {
            return;
        }
        if self.moves.len() >= MAX_PROGRAM_MOVES {
            self.error(
                line,
                column,
                format!("the program has more than {MAX_PROGRAM_MOVES} moves; at most {MAX_PROGRAM_MOVES}"),
            );
            self.stopped = true;
            return;
        }
        self.moves.push(Move { line, column, kind });
    }

    /// Sorts a block's words; `None` if two of them clash (two codes of one modal group, a
    /// letter twice): the block is ambiguous and is not run (the errors are recorded). A refused
    /// code is an error and left out.
    fn sort_words(&mut self, line: u32, words: &[Word]) -> Option<Block> {
        let mut clash = false;
        let mut block = Block::default();
        let mut groups: Vec<(u8, String)> = Vec::new();
        for word in words {
            if word.letter == 'G' || word.letter == 'M' {
                let (code, name) = match classify(word) {
                    Ok(found) => found,
                    Err(message) => {
                        self.error(line, word.column, message);
                        continue;
                    }
                };
                if let Some((_, other)) = groups.iter().find(|(g, _)| *g == code.group()) {
                    let message =
                        format!("{name} and {other} are in the same modal group: one per block");
                    self.error(line, word.column, message);
                    clash = true;
                    continue;
                }
                groups.push((code.group(), name));
                match code {
                    Code::Motion(m) => block.motion = Some((m, word.column)),
                    Code::Dwell => block.dwell = Some(word.column),
                    Code::Plane => {}
                    Code::Units(unit) => block.units = Some(unit),
                    Code::ExactStop => block.corner = Some((true, word.column)),
                    Code::Blend => block.corner = Some((false, word.column)),
                    Code::Incremental(on) => block.incremental = Some(on),
                    Code::Pause => block.stop = Some((0, word.column)),
                    Code::End(m) => block.stop = Some((m, word.column)),
                }
                continue;
            }
            let slot = match word.letter {
                'X' => &mut block.x,
                'Y' => &mut block.y,
                'I' => &mut block.i,
                'J' => &mut block.j,
                'R' => &mut block.r,
                'F' => &mut block.f,
                'P' => &mut block.p,
                _ => &mut block.n,
            };
            if slot.is_some() {
                let message = format!("{} appears twice in the block", word.letter);
                self.error(line, word.column, message);
                clash = true;
            } else {
                *slot = Some((word.value, word.column));
            }
        }
        (!clash).then_some(block)
    }

    /// Runs one block, in LinuxCNC's order: feed, dwell, units, corners, distance mode, motion,
    /// stop.
    fn run_block(&mut self, line: u32, words: &[Word]) {
        let Some(b) = self.sort_words(line, words) else {
            self.first_move_attempted = true;
            return;
        };
        if let Some((f, _)) = b.f {
            self.feed = Some(f);
        }
        if let Some(unit) = b.units {
            self.unit = unit;
            self.units_set = true;
        }
        if let Some(on) = b.incremental {
            self.incremental = on;
        }
        // P belongs to G4 or G64, not both; `p_refused`: the P word was already an error.
        let blend = b.corner.is_some_and(|(exact, _)| !exact);
        let mut p = b.p;
        if let Some((_, column)) = b.p {
            if b.dwell.is_some() && blend {
                self.error(
                    line,
                    column,
                    "G4 and G64 both take P: put them in separate blocks",
                );
                p = None;
            } else if b.dwell.is_none() && !blend {
                self.error(
                    line,
                    column,
                    "P is only used by G4 (dwell) and G64 (blending tolerance)",
                );
            }
        }
        let p_refused = b.p.is_some() && p.is_none();
        if let Some(column) = b.dwell {
            match p {
                None if !p_refused => {
                    self.error(line, column, "G4 needs P: the dwell in seconds");
                }
                None => {}
                Some((seconds, p_column)) if seconds < 0.0 => self.error(
                    line,
                    p_column,
                    format!("G4 P must not be negative (got {seconds} s)"),
                ),
                Some((seconds, _)) => self.push(
                    line,
                    column,
                    MoveKind::Dwell {
                        duration_s: seconds,
                    },
                ),
            }
        }
        match b.corner {
            Some((true, column)) => {
                self.push(line, column, MoveKind::SetCorner(Corner::ExactStop));
            }
            Some((false, column)) => match p {
                None if !p_refused => self.error(
                    line,
                    column,
                    "G64 needs P: the blending tolerance (G64 without P is not supported)",
                ),
                None => {}
                Some((tolerance, p_column)) if tolerance <= 0.0 => self.error(
                    line,
                    p_column,
                    format!("G64 P must be positive (got {tolerance})"),
                ),
                Some((tolerance, _)) => self.push(
                    line,
                    column,
                    MoveKind::SetCorner(Corner::Blend {
                        tolerance_m: tolerance * self.unit,
                    }),
                ),
            },
            None => {}
        }
        self.run_motion(line, &b);
        match b.stop {
            Some((0, column)) => self.push(line, column, MoveKind::Pause),
            Some((code, _)) => self.ended = Some(code),
            None => {}
        }
    }

    /// The block's motion, if it moves.
    fn run_motion(&mut self, line: u32, b: &Block) {
        let xy_column = match (b.x, b.y) {
            (Some((_, x)), Some((_, y))) => Some(x.min(y)),
            (Some((_, c)), None) | (None, Some((_, c))) => Some(c),
            (None, None) => None,
        };
        let effective = match (b.motion, xy_column) {
            (Some(word), _) => {
                self.mode = Some(word.0);
                Some(word)
            }
            (None, Some(column)) => match self.mode {
                Some(mode) => Some((mode, column)),
                None => {
                    self.error(
                        line,
                        column,
                        "X/Y without a motion mode: give G0, G1, G2 or G3 first",
                    );
                    self.first_move_attempted = true;
                    None
                }
            },
            (None, None) => None,
        };
        let arc_words = b.i.is_some() || b.j.is_some() || b.r.is_some();
        let runs =
            effective.is_some_and(|(mode, _)| xy_column.is_some() || (mode >= 2 && arc_words));
        let is_arc = runs && effective.is_some_and(|(mode, _)| mode >= 2);
        if !is_arc {
            for (letter, slot) in [('I', b.i), ('J', b.j), ('R', b.r)] {
                if let Some((_, column)) = slot {
                    self.error(line, column, format!("{letter} is only used by G2/G3 arcs"));
                }
            }
        }
        let Some((mode, column)) = effective.filter(|_| runs) else {
            return;
        };
        let feed_m_s = if mode == 0 {
            None
        } else {
            match self.feed {
                Some(f) if f > 0.0 => Some(f * self.unit / 60.0),
                _ => {
                    self.error(line, b.f.map_or(column, |(_, c)| c), FEED);
                    None
                }
            }
        };
        let Some(pos) = self.pos else {
            self.first_move(line, column, mode, b);
            return;
        };
        let (unit, incremental, origin) = (self.unit, self.incremental, self.origin);
        let axis = |slot: Slot, k: usize| match slot {
            Some((v, _)) if incremental => pos[k] + v * unit,
            Some((v, _)) => origin[k] + v * unit,
            None => pos[k],
        };
        let to = [axis(b.x, 0), axis(b.y, 1)];
        if !(to[0].is_finite() && to[1].is_finite()) {
            self.error(line, column, "the end point is out of range");
            return;
        }
        self.pos = Some(to);
        if mode < 2 && to == pos {
            self.warnings.push(Diagnostic::new(
                line,
                column,
                format!("G{mode} ends where it starts: nothing to do, skipped"),
            ));
            return;
        }
        let kind = match mode {
            0 => MoveKind::Rapid { to_m: to },
            1 => {
                let Some(feed) = feed_m_s else { return };
                MoveKind::Line {
                    to_m: to,
                    feed_m_s: Some(feed),
                }
            }
            _ => {
                let center = match self.arc_center(pos, to, mode == 2, b) {
                    Ok(center) => center,
                    Err(message) => {
                        self.error(line, column, message);
                        return;
                    }
                };
                let Some(feed_m_s) = feed_m_s else { return };
                MoveKind::Arc {
                    to_m: to,
                    center_m: center,
                    clockwise: mode == 2,
                    feed_m_s,
                }
            }
        };
        self.push(line, column, kind);
    }

    /// The first motion block: it sets the start (and is not a move).
    fn first_move(&mut self, line: u32, column: u32, mode: u8, b: &Block) {
        self.first_move_attempted = true;
        if mode >= 2 {
            self.error(
                line,
                column,
                format!("the first move cannot be an arc (G{mode}): it sets where the program starts and has no start to arc from; use G0 or G1"),
            );
        }
        let missing = match (b.x, b.y) {
            (Some(_), Some(_)) => None,
            (None, Some(_)) => Some("X is missing"),
            (Some(_), None) => Some("Y is missing"),
            (None, None) => Some("X and Y are missing"),
        };
        if self.incremental {
            self.error(
                line,
                column,
                format!("{FIRST_MOVE}; G91 (incremental) is in effect"),
            );
            return;
        }
        let (Some((x, _)), Some((y, _))) = (b.x, b.y) else {
            let missing = missing.unwrap_or_default();
            self.error(line, column, format!("{FIRST_MOVE}; {missing}"));
            return;
        };
        let start = [
            self.origin[0] + x * self.unit,
            self.origin[1] + y * self.unit,
        ];
        if !(start[0].is_finite() && start[1].is_finite()) {
            self.error(line, column, "the start point is out of range");
            return;
        }
        if !self.units_set {
            self.warnings
                .push(Diagnostic::new(line, column, UNITS_WARNING));
        }
        self.pos = Some(start);
        self.start = Some(start);
        self.start_line = line;
    }

    /// The centre [m] of an arc from `start` to `end`, by I/J or by R.
    fn arc_center(
        &self,
        start: [f64; 2],
        end: [f64; 2],
        clockwise: bool,
        b: &Block,
    ) -> Result<[f64; 2], String> {
        let unit = self.unit;
        let has_ij = b.i.is_some() || b.j.is_some();
        match (has_ij, b.r) {
            (true, Some(_)) => {
                Err("give the arc's centre by I/J or its radius by R, not both".into())
            }
            (false, None) => Err(format!(
                "G{} needs I/J (the centre, from the start) or R (the radius)",
                if clockwise { 2 } else { 3 }
            )),
            (true, None) => {
                let i = b.i.map_or(0.0, |(v, _)| v);
                let j = b.j.map_or(0.0, |(v, _)| v);
                let center = [start[0] + i * unit, start[1] + j * unit];
                if !(center[0].is_finite() && center[1].is_finite()) {
                    return Err("the arc's centre is out of range".into());
                }
                let from_start = (start[0] - center[0]).hypot(start[1] - center[1]);
                let from_end = (end[0] - center[0]).hypot(end[1] - center[1]);
                if from_start == 0.0 {
                    return Err(
                        "the arc's centre is its start point (I and J are zero): radius zero"
                            .into(),
                    );
                }
                let off = (from_end - from_start).abs();
                let tolerance = (1e-3 * from_start).max(1e-5);
                if off.is_nan() || off > tolerance {
                    return Err(format!(
                        "the arc's end point is {:.3} mm off its circle (radius {:.3} mm from the start, {:.3} mm from the end)",
                        off / MM,
                        from_start / MM,
                        from_end / MM
                    ));
                }
                Ok(center)
            }
            (false, Some((r, _))) => {
                let radius = r * unit;
                if radius == 0.0 {
                    return Err("R = 0: radius zero".into());
                }
                if end == start {
                    return Err(
                        "an R arc must end away from its start (a full circle needs I/J)".into(),
                    );
                }
                let (dx, dy) = (end[0] - start[0], end[1] - start[1]);
                let chord = dx.hypot(dy);
                let half = chord / 2.0;
                let reach = radius.abs();
                if half.is_nan() || half > reach * (1.0 + 1e-9) {
                    return Err(format!(
                        "R = {:.3} mm does not reach: the end point is {:.3} mm away (at most 2·|R|)",
                        radius / MM,
                        chord / MM
                    ));
                }
                let offset = ((reach - half) * (reach + half)).max(0.0).sqrt();
                // The centre lies right of the chord (start → end) for G2 with R > 0 and G3 with
                // R < 0, left otherwise (LinuxCNC): positive R is the arc of at most 180°.
                let right = clockwise == (radius > 0.0);
                let sign = if right { -1.0 } else { 1.0 };
                let normal = [-dy / chord * sign, dx / chord * sign];
                let mid = [(start[0] + end[0]) / 2.0, (start[1] + end[1]) / 2.0];
                let center = [mid[0] + offset * normal[0], mid[1] + offset * normal[1]];
                if !(center[0].is_finite() && center[1].is_finite()) {
                    return Err("the arc's centre is out of range".into());
                }
                Ok(center)
            }
        }
    }

    /// The result: the program, or every error sorted by line and column.
    fn finish(mut self) -> Result<ParsedProgram, Vec<Diagnostic>> {
        if self.pos.is_none() && (!self.first_move_attempted || self.errors.is_empty()) {
            self.error(1, 1, "the program has no move");
        }
        if !self.errors.is_empty() {
            self.errors.sort_by_key(|d| (d.line, d.column));
            return Err(self.errors);
        }
        let Some(start_m) = self.start else {
            return Err(vec![Diagnostic::new(1, 1, "the program has no move")]);
        };
        Ok(ParsedProgram {
            start_m,
            start_line: self.start_line,
            moves: self.moves,
            warnings: self.warnings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses with the origin at zero and expects success.
    fn ok(text: &str) -> ParsedProgram {
        ok_at(text, [0.0, 0.0])
    }

    /// Parses with `origin` and expects success.
    fn ok_at(text: &str, origin: [f64; 2]) -> ParsedProgram {
        parse_gcode(text, origin).unwrap_or_else(|e| panic!("{text:?}: {e:?}"))
    }

    /// Parses and expects errors.
    fn errors(text: &str) -> Vec<Diagnostic> {
        match parse_gcode(text, [0.0, 0.0]) {
            Ok(p) => panic!("{text:?} parsed: {p:?}"),
            Err(e) => e,
        }
    }

    /// Parses and expects exactly one error.
    fn one_error(text: &str) -> Diagnostic {
        let e = errors(text);
        assert_eq!(e.len(), 1, "{text:?}: {e:?}");
        e.into_iter().next().unwrap()
    }

    /// Asserts one error at `line`, `column` with `message`.
    fn assert_error(text: &str, line: u32, column: u32, message: &str) {
        assert_eq!(
            one_error(text),
            Diagnostic::new(line, column, message),
            "{text:?}"
        );
    }

    /// The centre of the program's only arc.
    fn arc(text: &str) -> ([f64; 2], [f64; 2], bool, f64) {
        let p = ok(text);
        assert_eq!(p.moves.len(), 1, "{:?}", p.moves);
        match p.moves[0].kind {
            MoveKind::Arc {
                to_m,
                center_m,
                clockwise,
                feed_m_s,
            } => (to_m, center_m, clockwise, feed_m_s),
            other => panic!("not an arc: {other:?}"),
        }
    }

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12
    }

    #[test]
    fn the_first_motion_block_is_the_start_in_robot_metres() {
        let p = ok_at("G21 G90 G1 X10 Y-5 F600\nX20\n", [0.29, 0.25]);
        let start = [0.29 + 10.0 * 0.001, 0.25 + -5.0 * 0.001];
        assert_eq!(p.start_m, start);
        assert!((p.start_m[0] - 0.30).abs() < 1e-15 && (p.start_m[1] - 0.245).abs() < 1e-15);
        assert_eq!(p.start_line, 1);
        assert!(p.warnings.is_empty(), "{:?}", p.warnings);
        let feed: f64 = 600.0 * 0.001 / 60.0;
        assert!((feed - 0.01).abs() < 1e-15);
        assert_eq!(
            p.moves,
            vec![Move {
                line: 2,
                column: 1,
                kind: MoveKind::Line {
                    to_m: [0.29 + 20.0 * 0.001, start[1]],
                    feed_m_s: Some(feed),
                },
            }]
        );
    }

    #[test]
    fn inches_convert_coordinates_feed_and_tolerance() {
        let p = ok_at("G20 G90 G0 X1 Y2\nG1 X2 F10\nG64 P0.01\n", [0.1, 0.2]);
        let start = [0.1 + 1.0 * 0.0254, 0.2 + 2.0 * 0.0254];
        assert_eq!(p.start_m, start);
        assert_eq!(
            p.moves[0].kind,
            MoveKind::Line {
                to_m: [0.1 + 2.0 * 0.0254, start[1]],
                feed_m_s: Some(10.0 * 0.0254 / 60.0),
            }
        );
        assert_eq!(
            p.moves[1].kind,
            MoveKind::SetCorner(Corner::Blend {
                tolerance_m: 0.01 * 0.0254
            })
        );
    }

    #[test]
    fn units_may_switch_mid_program_and_f_keeps_its_number() {
        let p = ok("G21 G0 X0 Y0\nG20 G1 X1 F1\nG21 X1\n");
        assert_eq!(
            p.moves[0].kind,
            MoveKind::Line {
                to_m: [0.0254, 0.0],
                feed_m_s: Some(1.0 * 0.0254 / 60.0)
            }
        );
        // F1 is now 1 mm/min: the number is read in the units of the move.
        assert_eq!(
            p.moves[1].kind,
            MoveKind::Line {
                to_m: [0.001, 0.0],
                feed_m_s: Some(1.0 * 0.001 / 60.0)
            }
        );
    }

    #[test]
    fn millimetres_are_assumed_with_one_warning() {
        let p = ok("(no units)\nG0 X0 Y0\nG1 X1 F60\nG1 X2\n");
        assert_eq!(p.warnings, vec![Diagnostic::new(2, 1, UNITS_WARNING)]);
        assert_eq!(p.start_line, 2);
        assert!(ok("G21\nG0 X0 Y0\nX1\n").warnings.is_empty());
        // Units in the first move's block apply to it.
        let p = ok("G0 G20 X1 Y1\nX2\n");
        assert!(p.warnings.is_empty());
        assert_eq!(p.start_m, [0.0254, 0.0254]);
        // A dwell before the first move does not count as the first move.
        let p = ok("G4 P1\n  G0 X0 Y0\nX1\n");
        assert_eq!(p.warnings, vec![Diagnostic::new(2, 3, UNITS_WARNING)]);
    }

    #[test]
    fn modal_motion_continues_with_coordinates_only() {
        let p = ok("G21 G90\nG0 X0 Y0\nG1 X10 F600\n   Y5 X3\nG0 X1\nY2\n");
        let feed = Some(600.0 * 0.001 / 60.0);
        assert_eq!(
            p.moves,
            vec![
                Move {
                    line: 3,
                    column: 1,
                    kind: MoveKind::Line {
                        to_m: [0.01, 0.0],
                        feed_m_s: feed
                    }
                },
                Move {
                    line: 4,
                    column: 4,
                    kind: MoveKind::Line {
                        to_m: [0.003, 0.005],
                        feed_m_s: feed
                    }
                },
                Move {
                    line: 5,
                    column: 1,
                    kind: MoveKind::Rapid {
                        to_m: [0.001, 0.005]
                    }
                },
                Move {
                    line: 6,
                    column: 1,
                    kind: MoveKind::Rapid {
                        to_m: [0.001, 0.002]
                    }
                },
            ]
        );
        // A motion word alone sets the mode without moving.
        let p = ok("G21 G0 X0 Y0\nG1 F60\nX1\n");
        assert_eq!(p.moves.len(), 1);
        assert!(matches!(p.moves[0].kind, MoveKind::Line { .. }));
    }

    #[test]
    fn incremental_mode_adds_to_the_current_point() {
        let p = ok_at(
            "G21 G90 G0 X1 Y2\nG91 G1 X1 Y-1 F60\nX0.5\nG90 X0\n",
            [0.1, 0.2],
        );
        let s = [0.1 + 1.0 * 0.001, 0.2 + 2.0 * 0.001];
        assert_eq!(p.start_m, s);
        let m1 = [s[0] + 1.0 * 0.001, s[1] - 0.001];
        let m2 = [m1[0] + 0.5 * 0.001, m1[1]];
        let to = |m: &Move| match m.kind {
            MoveKind::Line { to_m, .. } => to_m,
            other => panic!("{other:?}"),
        };
        assert_eq!(to(&p.moves[0]), m1);
        assert_eq!(to(&p.moves[1]), m2);
        assert_eq!(to(&p.moves[2]), [0.1, m2[1]]);
    }

    #[test]
    fn r_arcs_take_the_centre_side_from_the_direction_and_the_sign() {
        // Chord (0,0) → (8,0) mm, |R| = 5 mm: the centre is 3 mm off the chord's middle.
        let cases = [
            ("G2", "R5", true, [0.004, -0.003]),
            ("G2", "R-5", true, [0.004, 0.003]),
            ("G3", "R5", false, [0.004, 0.003]),
            ("G3", "R-5", false, [0.004, -0.003]),
        ];
        for (g, r, cw, centre) in cases {
            let text = format!("G21 G0 X0 Y0\n{g} X8 Y0 {r} F60\n");
            let (to, c, clockwise, feed) = arc(&text);
            assert_eq!(to, [0.008, 0.0]);
            assert!(close(c, centre), "{text}: {c:?}");
            assert_eq!(clockwise, cw);
            assert_eq!(feed, 60.0 * 0.001 / 60.0);
        }
        // A half circle: the centre is the chord's middle.
        let (_, c, _, _) = arc("G21 G0 X0 Y0\nG3 X10 Y0 R5 F60\n");
        assert_eq!(c, [0.01 / 2.0, 0.0]);
        // The arc's line and column.
        let p = ok("G21 G0 X0 Y0\nF60 G2 X8 Y0 R5\n");
        assert_eq!((p.moves[0].line, p.moves[0].column), (2, 5));
    }

    #[test]
    fn ij_arcs_are_centred_from_the_start_and_may_be_full_circles() {
        let (to, c, clockwise, _) = arc("G21 G0 X1 Y1\nG3 X11 Y1 I5 J0 F60\n");
        assert_eq!(to, [0.011, 0.001]);
        assert_eq!(c, [0.001 + 5.0 * 0.001, 0.001 + 0.0 * 0.001]);
        assert!(!clockwise);
        // I/J with no end point, and with the end at the start: full circles.
        for text in [
            "G21 G0 X1 Y1\nG2 I5 F60\n",
            "G21 G0 X1 Y1\nG2 X1 Y1 J-5 F60\n",
        ] {
            let (to, c, clockwise, _) = arc(text);
            assert_eq!(to, [0.001, 0.001]);
            assert!(clockwise);
            assert_ne!(c, to);
        }
        // Within the tolerance of the circle.
        arc("G21 G0 X0 Y0\nG2 X10 Y0.001 I5 F60\n");
        // Modal arcs.
        let p = ok("G21 G0 X0 Y0\nG2 X10 Y0 I5 F60\nX0 I-5\n");
        assert_eq!(p.moves.len(), 2);
        assert_eq!(p.moves[1].column, 1);
    }

    #[test]
    fn arc_errors() {
        assert_error(
            "G21 G0 X0 Y0\nG2 X10 Y1 I5 F60\n",
            2,
            1,
            "the arc's end point is 0.099 mm off its circle (radius 5.000 mm from the start, 5.099 mm from the end)",
        );
        assert_error(
            "G21 G0 X0 Y0\nG2 X10 Y0 R4 F60\n",
            2,
            1,
            "R = 4.000 mm does not reach: the end point is 10.000 mm away (at most 2·|R|)",
        );
        assert_error(
            "G21 G0 X0 Y0\nG3 X10 Y0 R-4 F60\n",
            2,
            1,
            "R = -4.000 mm does not reach: the end point is 10.000 mm away (at most 2·|R|)",
        );
        assert_error(
            "G21 G0 X0 Y0\nG2 X10 Y0 R0 F60\n",
            2,
            1,
            "R = 0: radius zero",
        );
        assert_error(
            "G21 G0 X0 Y0\nG2 X10 Y0 I0 J0 F60\n",
            2,
            1,
            "the arc's centre is its start point (I and J are zero): radius zero",
        );
        assert_error(
            "G21 G0 X0 Y0\nG2 X10 Y0 I5 R5 F60\n",
            2,
            1,
            "give the arc's centre by I/J or its radius by R, not both",
        );
        assert_error(
            "G21 G0 X0 Y0\nG2 X0 Y0 R5 F60\n",
            2,
            1,
            "an R arc must end away from its start (a full circle needs I/J)",
        );
        assert_error(
            "G21 G0 X0 Y0\nG3 X10 Y0 F60\n",
            2,
            1,
            "G3 needs I/J (the centre, from the start) or R (the radius)",
        );
        assert_error(
            "G21 G0 X0 Y0\nG1 X1 I1 F60\n",
            2,
            7,
            "I is only used by G2/G3 arcs",
        );
        let e = errors("G21 G0 X0 Y0\nG2 F60\nI5 J0\n");
        assert_eq!(
            e,
            vec![
                Diagnostic::new(3, 1, "I is only used by G2/G3 arcs"),
                Diagnostic::new(3, 4, "J is only used by G2/G3 arcs"),
            ]
        );
    }

    #[test]
    fn dwell_pause_and_corners_keep_their_order_before_and_after_the_start() {
        let p = ok("G21\nG4 P2\nM0\nG61\nG64 P0.5\nG0 X0 Y0\n G4 P1.5 G1 X1 F60 M0\n");
        assert_eq!(p.start_line, 6);
        let kinds: Vec<(u32, u32, MoveKind)> =
            p.moves.iter().map(|m| (m.line, m.column, m.kind)).collect();
        assert_eq!(
            kinds,
            vec![
                (2, 1, MoveKind::Dwell { duration_s: 2.0 }),
                (3, 1, MoveKind::Pause),
                (4, 1, MoveKind::SetCorner(Corner::ExactStop)),
                (
                    5,
                    1,
                    MoveKind::SetCorner(Corner::Blend {
                        tolerance_m: 0.5 * 0.001
                    })
                ),
                (7, 2, MoveKind::Dwell { duration_s: 1.5 }),
                (
                    7,
                    10,
                    MoveKind::Line {
                        to_m: [0.001, 0.0],
                        feed_m_s: Some(0.001)
                    }
                ),
                (7, 20, MoveKind::Pause),
            ]
        );
    }

    #[test]
    fn dwell_and_corner_errors() {
        let first = "G21 G0 X0 Y0\n";
        let cases = [
            ("G4", 1, "G4 needs P: the dwell in seconds"),
            ("G4 P-1", 4, "G4 P must not be negative (got -1 s)"),
            (
                "G64",
                1,
                "G64 needs P: the blending tolerance (G64 without P is not supported)",
            ),
            ("G64 P0", 5, "G64 P must be positive (got 0)"),
            ("G64 P-0.1", 5, "G64 P must be positive (got -0.1)"),
            (
                "P5",
                1,
                "P is only used by G4 (dwell) and G64 (blending tolerance)",
            ),
            (
                "G4 G64 P1",
                8,
                "G4 and G64 both take P: put them in separate blocks",
            ),
        ];
        for (line, column, message) in cases {
            assert_error(&format!("{first}{line}\n"), 2, column, message);
        }
    }

    #[test]
    fn m2_and_m30_end_the_program() {
        let p = ok("G21 G0 X0 Y0\nG1 X1 F60\nM2\n\nG41 X5\nG1 X9\n");
        assert_eq!(p.moves.len(), 1);
        assert_eq!(
            p.warnings,
            vec![Diagnostic::new(5, 1, "lines after M2 are not run")]
        );
        let p = ok("G21 G0 X0 Y0\nG1 X1 F60 M30\nX2\n");
        assert_eq!(p.moves.len(), 1);
        assert_eq!(
            p.warnings,
            vec![Diagnostic::new(3, 1, "lines after M30 are not run")]
        );
        // Blank lines, comments and the closing % are not "lines after M2".
        let p = ok("%\nG21 G0 X0 Y0\nG1 X1 F60\nM30\n\n (end) ; done\n;\n%\r\n");
        assert!(p.warnings.is_empty(), "{:?}", p.warnings);
        // M2 before any move: no move.
        assert_error("G21\nM2\nG0 X0 Y0\n", 1, 1, "the program has no move");
    }

    #[test]
    fn comments_line_numbers_case_spaces_and_crlf() {
        let text =
            "%\r\nN10 G21 (units) G90 ; absolute\r\n  n20 g0 x 1 y 2\r\nN30G1X3F600(feed)\r\n%\r\n";
        let p = ok(text);
        assert_eq!(p.start_m, [0.001, 0.002]);
        assert_eq!(p.start_line, 3);
        assert_eq!(
            p.moves,
            vec![Move {
                line: 4,
                column: 4,
                kind: MoveKind::Line {
                    to_m: [0.003, 0.002],
                    feed_m_s: Some(0.01)
                }
            }]
        );
        assert!(p.warnings.is_empty());
        // Codes with leading zeros and a zero fraction are the codes.
        let p = ok("G021 G00 X0 Y0\nG01 X1 F60\nG1.0 X2\n");
        assert_eq!(p.moves.len(), 2);
        assert_error(
            "G21 (never closed\nG0 X0 Y0\n",
            1,
            5,
            "unclosed `(` comment: a comment ends with `)` on its line",
        );
    }

    #[test]
    fn clashing_and_repeated_words() {
        assert_error(
            "G21 G0 G1 X0 Y0 F60\n",
            1,
            8,
            "G1 and G0 are in the same modal group: one per block",
        );
        assert_error(
            "G20 G21 G0 X0 Y0\n",
            1,
            5,
            "G21 and G20 are in the same modal group: one per block",
        );
        assert_error(
            "G21 G0 X0 Y0\nM0 M2\n",
            2,
            4,
            "M2 and M0 are in the same modal group: one per block",
        );
        assert_error(
            "G21 G0 X0 Y0\nG61 G64 P1\n",
            2,
            5,
            "G64 and G61 are in the same modal group: one per block",
        );
        assert_error("G21 G0 X1 X2 Y0\n", 1, 11, "X appears twice in the block");
        assert_error(
            "G21 G0 X0 Y0\nG1 X1 F60 F70\n",
            2,
            11,
            "F appears twice in the block",
        );
        // Different groups in one block are fine.
        ok("G90 G21 G17 G61 G0 X0 Y0\n");
    }

    #[test]
    fn the_first_move_must_be_absolute_with_x_and_y() {
        assert_error(
            "G21\nX5 Y5\n",
            2,
            1,
            "X/Y without a motion mode: give G0, G1, G2 or G3 first",
        );
        assert_error(
            "G21 G91 G0 X0 Y0\n",
            1,
            9,
            &format!("{FIRST_MOVE}; G91 (incremental) is in effect"),
        );
        assert_error("G21 G0 X5\n", 1, 5, &format!("{FIRST_MOVE}; Y is missing"));
        assert_error("G21 G0 Y5\n", 1, 5, &format!("{FIRST_MOVE}; X is missing"));
        assert_error(
            "G21 G2 X0 Y0 I1 F60\n",
            1,
            5,
            "the first move cannot be an arc (G2): it sets where the program starts and has no start to arc from; use G0 or G1",
        );
        assert_error("G21 G1 X0 Y0\n", 1, 5, FEED);
    }

    #[test]
    fn a_program_without_motion_is_an_error() {
        for text in ["", "\n\n", "G21\n(comment)\n", "%\n%\n", "G4 P1\nM0\n"] {
            assert_error(text, 1, 1, "the program has no move");
        }
    }

    #[test]
    fn feed_moves_need_a_positive_feed() {
        assert_error("G21 G0 X0 Y0\nG1 X1\n", 2, 1, FEED);
        assert_error("G21 G0 X0 Y0\nG1 X1 F0\n", 2, 7, FEED);
        assert_error("G21 G0 X0 Y0\nG2 X2 Y0 I1 F-5\n", 2, 13, FEED);
        assert_error("G21 G0 X0 Y0 F0\nG1 X1\n", 2, 1, FEED);
        // Rapids need none, and an unused F0 is harmless.
        let p = ok("G21 F0 G0 X0 Y0\nX1\n");
        assert_eq!(p.moves[0].kind, MoveKind::Rapid { to_m: [0.001, 0.0] });
    }

    #[test]
    fn a_move_to_the_current_point_is_skipped_with_a_warning() {
        let p = ok("G21 G0 X0 Y0\nG1 X0 Y0 F60\nX1\n");
        assert_eq!(p.moves.len(), 1);
        assert_eq!(
            p.warnings,
            vec![Diagnostic::new(
                2,
                1,
                "G1 ends where it starts: nothing to do, skipped"
            )]
        );
    }

    #[test]
    fn numbers_are_strict_and_exact() {
        assert_eq!(parse_number("1.25", false), Ok(1.25));
        assert_eq!(parse_number("0.1", false), Ok(0.1));
        assert_eq!(parse_number("-.5", false), Ok(-0.5));
        assert_eq!(parse_number("+7", false), Ok(7.0));
        assert_eq!(parse_number("1e-3", true), Ok(0.001));
        for bad in [
            "", ".", "-", "1.2.3", "0x1F", "1e3", "nan", "inf", "1,5", "١",
        ] {
            assert!(parse_number(bad, false).is_err(), "{bad}");
        }
        let p = ok_at("G21 G0 X.5 Y-.25\nX+1\n", [0.29, 0.25]);
        assert_eq!(p.start_m, [0.29 + 0.5 * 0.001, 0.25 + -0.25 * 0.001]);
        let cases = [
            ("Xnan", 8, "X: `nan` is not a number"),
            ("X inf", 8, "X: `inf` is not a number"),
            ("X-Infinity", 8, "X: `-Infinity` is not a number"),
            (
                "X1e3",
                8,
                "X: `1e3` is not a number: G-code numbers take no exponent",
            ),
            ("X1.", 8, "X: `1.` is not a number: write `1` or `1.0`"),
            ("X1.2.3", 8, "X: `1.2.3` is not a number"),
            ("X-", 8, "X: `-` is not a number"),
            ("X", 8, "X has no number"),
        ];
        for (word, column, message) in cases {
            let text = format!("G21 G0 {word} Y0\n");
            assert_error(&text, 1, column, message);
        }
        let huge = format!("G21 G0 X{} Y0\n", "9".repeat(400));
        assert_error(
            &huge,
            1,
            8,
            &format!("X: `{}` is out of range", "9".repeat(400)),
        );
        // Hex is not read as a number (here: X0, then a second X).
        assert!(parse_gcode("G21 G0 X0x1F Y0\n", [0.0; 2]).is_err());
    }

    #[test]
    fn everything_outside_the_subset_is_refused_by_name() {
        let first = "G21 G0 X0 Y0\n";
        let cases = [
            ("G41", 1, format!("G41 is not supported {SUBSET}")),
            (
                "G0 X1 Z5",
                7,
                "Z is not supported: the robot is planar".to_owned(),
            ),
            (
                "G18",
                1,
                "G18 is not supported: the robot works in the XY plane (G17)".to_owned(),
            ),
            (
                "G19",
                1,
                "G19 is not supported: the robot works in the XY plane (G17)".to_owned(),
            ),
            ("M3", 1, format!("M3 is not supported {SUBSET}")),
            ("M1", 1, format!("M1 is not supported {SUBSET}")),
            ("G91.1", 1, format!("G91.1 is not supported {SUBSET}")),
            ("  G61.1", 3, format!("G61.1 is not supported {SUBSET}")),
            ("G-1", 1, format!("G-1 is not supported {SUBSET}")),
            ("G28", 1, format!("G28 is not supported {SUBSET}")),
            (
                "T1",
                1,
                "T is not supported: the robot has no tool changer".to_owned(),
            ),
            (
                "S1000",
                1,
                "S is not supported: the robot has no spindle".to_owned(),
            ),
            (
                "G2 X2 Y0 K1 F60",
                10,
                "K is not supported: arcs in the XY plane (G17) take I and J".to_owned(),
            ),
            (
                "A90",
                1,
                "A is not supported: the robot is planar, with X and Y only".to_owned(),
            ),
            (
                "Q1",
                1,
                "Q is not supported (the words: G M N X Y I J R F P)".to_owned(),
            ),
            ("#1=5", 1, "`#` (parameters) is not supported".to_owned()),
            (
                "/G0 X1",
                1,
                "`/` (block delete) is not supported".to_owned(),
            ),
            ("G0 X[1+2]", 4, "X has no number".to_owned()),
            ("(é) G41", 5, format!("G41 is not supported {SUBSET}")),
            (
                "X1 % ",
                4,
                "`%` is only allowed at the start of a line (a program delimiter)".to_owned(),
            ),
            ("G0 X1 @", 7, "unexpected character `@`".to_owned()),
        ];
        for (line, column, message) in cases {
            let text = format!("{first}{line}\n");
            let e = errors(&text);
            let expected = Diagnostic::new(2, column, message.as_str());
            assert!(e.contains(&expected), "{text:?}: {e:?}");
        }
        assert_eq!(
            errors("G21 G0 X0 Y0\nG0 X[1]\n")[1],
            Diagnostic::new(2, 5, "`[` `]` (expressions) are not supported")
        );
    }

    #[test]
    fn all_errors_are_collected_in_line_order() {
        let e = errors("G21 G0 X0 Y0\nG41\nZ5\nG1 X1 F0\nG18 M3\n");
        let at: Vec<(u32, u32)> = e.iter().map(|d| (d.line, d.column)).collect();
        assert_eq!(at, vec![(2, 1), (3, 1), (4, 7), (5, 1), (5, 5)]);
    }

    #[test]
    fn a_long_line_is_an_error_and_the_next_lines_are_still_read() {
        let text = format!("G21 G0 X0 Y0\n({})\nG1 X1 F60\nG41\n", "a".repeat(100_000));
        assert_eq!(
            errors(&text),
            vec![
                Diagnostic::new(
                    2,
                    MAX_LINE_CHARS as u32 + 1,
                    format!("line is 100002 characters long; at most {MAX_LINE_CHARS}")
                ),
                Diagnostic::new(4, 1, format!("G41 is not supported {SUBSET}")),
            ]
        );
        // Exactly the limit is fine, in characters, not bytes.
        let text = format!("G21 G0 X0 Y0\n({})\nX1\n", "é".repeat(MAX_LINE_CHARS - 2));
        assert_eq!(ok(&text).moves.len(), 1);
    }

    #[test]
    fn a_program_over_the_size_bound_is_one_error_where_it_crosses() {
        let line = "G1 X1 Y1 F60\n";
        let text = line.repeat(1_000_000 / line.len() + 1);
        assert!(text.len() > 1_000_000);
        let n = line.len();
        assert_eq!(
            errors(&text),
            vec![Diagnostic::new(
                (MAX_PROGRAM_BYTES / n + 1) as u32,
                (MAX_PROGRAM_BYTES % n + 1) as u32,
                format!(
                    "the program is {} bytes; at most {MAX_PROGRAM_BYTES}",
                    text.len()
                )
            )]
        );
        // A multi-byte character across the bound: its column is that character's.
        let text = format!("{}{}", "a".repeat(MAX_PROGRAM_BYTES - 1), "éé");
        let e = errors(&text);
        assert_eq!((e[0].line, e[0].column), (1, MAX_PROGRAM_BYTES as u32));
    }

    #[test]
    fn a_program_at_the_size_bound_parses() {
        // Lines of comments and moves up to the byte bound: read in one linear pass.
        let mut text = String::from("G21 G0 X0 Y0\nG1 F600\n");
        let mut k = 0;
        loop {
            let line = format!("X{} ({})\n", k % 100 + 1, "c".repeat(900));
            if text.len() + line.len() > MAX_PROGRAM_BYTES {
                break;
            }
            text.push_str(&line);
            k += 1;
        }
        let p = ok(&text);
        assert_eq!(p.moves.len() + p.warnings.len(), k);
    }

    #[test]
    fn more_moves_than_the_bound_is_an_error_at_that_line() {
        let mut text = String::from("G21 G0 X0 Y0\n");
        for k in 1..=MAX_PROGRAM_MOVES {
            text.push_str(&format!("X{k}\n"));
        }
        assert_eq!(ok(&text).moves.len(), MAX_PROGRAM_MOVES);
        text.push_str("X0\nX1\n");
        assert_eq!(
            errors(&text),
            vec![Diagnostic::new(
                MAX_PROGRAM_MOVES as u32 + 2,
                1,
                format!(
                    "the program has more than {MAX_PROGRAM_MOVES} moves; at most {MAX_PROGRAM_MOVES}"
                )
            )]
        );
    }

    /// A small seeded generator (64-bit LCG), for inputs only.
    struct Lcg(u64);

    impl Lcg {
        fn next(&mut self) -> usize {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 33) as usize
        }
    }

    #[test]
    fn random_input_never_panics() {
        const TOKENS: &[&str] = &[
            "G0",
            "G1",
            "G2",
            "G3",
            "G4",
            "G17",
            "G18",
            "G20",
            "G21",
            "G61",
            "G64",
            "G90",
            "G91",
            "G41",
            "G91.1",
            "M0",
            "M2",
            "M30",
            "M3",
            "X",
            "Y",
            "I",
            "J",
            "R",
            "F",
            "P",
            "N",
            "Z",
            " ",
            " ",
            " ",
            "\t",
            "(",
            ")",
            ";",
            "%",
            "\n",
            "\n",
            "\r\n",
            ".",
            "-",
            "+",
            "e",
            "E",
            "nan",
            "inf",
            "0",
            "1",
            "5",
            "10",
            "180",
            "-3.5",
            ".25",
            "1e3",
            "é",
            "#",
            "/",
            "[",
            ",",
            "0x1F",
            "99999999999999999999999999999",
            "-0",
            "R-5",
            "I5",
            "J-5",
            "F600",
        ];
        let mut rng = Lcg(0x5eed);
        for round in 0..4000_u32 {
            let mut text = String::new();
            if round.is_multiple_of(2) {
                text.push_str("G21 G90 G0 X0 Y0 F100\n");
            }
            for _ in 0..rng.next() % 80 {
                if rng.next().is_multiple_of(5) {
                    text.push(char::from(b' ' + (rng.next() % 95) as u8));
                } else {
                    text.push_str(TOKENS[rng.next() % TOKENS.len()]);
                }
            }
            match parse_gcode(&text, [0.29, 0.25]) {
                Ok(p) => {
                    assert!(p.start_m.iter().all(|v| v.is_finite()));
                    assert!(p.start_line >= 1);
                }
                Err(e) => {
                    assert!(!e.is_empty());
                    assert!(e.iter().all(|d| d.line >= 1 && d.column >= 1), "{e:?}");
                }
            }
        }
    }
}
