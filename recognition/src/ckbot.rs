//! `.ckbot` robot files: import and export.
//!
//! The format comes from the CKBot simulator community (see `recognition/library/README.md`).
//! Sections start with a header line (`ConfigName:`, `ConnMatrix:`, `RelativeOffset:`,
//! `RelativeRotation:`, `ForwardVector:`, `Gaits:`). Inside `Gaits:` come `Gain G`, optionally one
//! `Type` line that holds for every gait (the older layout), then `Gait N` blocks, each optionally
//! with its own `Type Periodic` (three rows: amplitude, frequency, phase) or `Type Fixed` (rows of
//! angles, then one line with the loop period).
//!
//! The reader is deliberately tolerant of what real files contain (comments, commented-out gaits
//! (a `#Gait N` header with its rows left in: the rows are skipped with a warning),
//! CRLF, trailing spaces, no final newline, `Gait 1:` with a colon, a `ForwardVector:` section in
//! the middle of the gaits, gait rows longer or shorter than the module count) and strict about
//! what would make the robot wrong: a matrix that is not square, bad entries, unreadable numbers.
//! Every error names the file and the 1-based line.
//!
//! Export writes one canonical layout; `parse(export(c)) == c` for every loaded configuration
//! (comments and blank-line layout are not data and are not kept).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::error::{MatrixError, ParseError};
use crate::matrix::PortAdjacencyMatrix;

/// A coordinate axis of the simulator frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// x
    X,
    /// y (normal to the ground, up)
    Y,
    /// z
    Z,
}

impl Axis {
    fn parse(s: &str) -> Option<Axis> {
        match s {
            "x" | "X" => Some(Axis::X),
            "y" | "Y" => Some(Axis::Y),
            "z" | "Z" => Some(Axis::Z),
            _ => None,
        }
    }

    fn letter(self) -> char {
        match self {
            Axis::X => 'x',
            Axis::Y => 'y',
            Axis::Z => 'z',
        }
    }
}

/// The robot's forward direction: a signed axis such as `+ y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ForwardVector {
    /// True for `-`.
    pub negative: bool,
    /// The axis.
    pub axis: Axis,
}

/// How a gait's rows are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GaitType {
    /// `ref = A * sin(w t + phi)`: amplitude, frequency, phase rows.
    Periodic,
    /// Keyframes of joint angles spread evenly over a loop period.
    Fixed,
}

impl GaitType {
    fn name(self) -> &'static str {
        match self {
            GaitType::Periodic => "Periodic",
            GaitType::Fixed => "Fixed",
        }
    }
}

/// The motion of one gait; columns are modules (by row of the matrix).
#[derive(Debug, Clone, PartialEq)]
pub enum GaitMotion {
    /// Sinusoids per module.
    Periodic {
        /// Amplitudes, centidegrees.
        amplitude: Vec<f64>,
        /// Frequencies, rad/s.
        frequency: Vec<f64>,
        /// Phases, centidegrees.
        phase: Vec<f64>,
    },
    /// Keyframes.
    Fixed {
        /// Joint angles in centidegrees, one row per keyframe.
        rows: Vec<Vec<f64>>,
        /// Loop period in seconds.
        period: f64,
    },
}

impl GaitMotion {
    /// The gait's type.
    pub fn gait_type(&self) -> GaitType {
        match self {
            GaitMotion::Periodic { .. } => GaitType::Periodic,
            GaitMotion::Fixed { .. } => GaitType::Fixed,
        }
    }

    /// The rows as they appear in the file (without the Fixed period line).
    pub fn rows(&self) -> Vec<&Vec<f64>> {
        match self {
            GaitMotion::Periodic {
                amplitude,
                frequency,
                phase,
            } => vec![amplitude, frequency, phase],
            GaitMotion::Fixed { rows, .. } => rows.iter().collect(),
        }
    }
}

/// One gait of a configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Gait {
    /// The number after `Gait`.
    pub number: u32,
    /// What the modules do.
    pub motion: GaitMotion,
}

/// The `Gaits:` section.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GaitSet {
    /// Proportional gain of the hinge servos.
    pub gain: Option<f64>,
    /// The older layout: one `Type` line before the first gait, for every gait without its own.
    pub shared_type: Option<GaitType>,
    /// The gaits in file order.
    pub gaits: Vec<Gait>,
}

/// One robot configuration read from a `.ckbot` file.
#[derive(Debug, Clone, PartialEq)]
pub struct CkbotConfig {
    /// `ConfigName:`.
    pub name: String,
    /// `ConnMatrix:`.
    pub matrix: PortAdjacencyMatrix,
    /// `RelativeOffset:` (x, y, z).
    pub relative_offset: Option<[f64; 3]>,
    /// `RelativeRotation:` rotations applied in order, degrees about an axis.
    pub relative_rotation: Vec<(f64, Axis)>,
    /// `ForwardVector:`.
    pub forward_vector: Option<ForwardVector>,
    /// `Gaits:`; `None` if the file has no such section.
    pub gaits: Option<GaitSet>,
}

/// Something odd but accepted in a file, with its 1-based line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileWarning {
    /// 1-based line.
    pub line: usize,
    /// What is odd.
    pub message: String,
}

/// A configuration and what was odd about its file.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// The configuration.
    pub config: CkbotConfig,
    /// Accepted oddities (including the matrix's physical warnings).
    pub warnings: Vec<FileWarning>,
}

/// Reads a `.ckbot` file from disk.
pub fn load(path: &Path) -> Result<Loaded, ParseError> {
    let bytes = std::fs::read(path).map_err(|e| ParseError {
        file: path.to_path_buf(),
        line: 0,
        message: format!("cannot read file: {e}"),
    })?;
    parse_bytes(&bytes, path)
}

/// Parses file contents; `file` is only used in messages.
pub fn parse_bytes(bytes: &[u8], file: &Path) -> Result<Loaded, ParseError> {
    match std::str::from_utf8(bytes) {
        Ok(s) => parse_str(s, file),
        Err(e) => {
            let line = 1 + bytes[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
            Err(ParseError {
                file: file.to_path_buf(),
                line,
                message: "the file is not valid UTF-8 text".into(),
            })
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Section {
    None,
    Name,
    Matrix,
    Offset,
    Rotation,
    Forward,
    Gaits,
    Unknown,
}

struct Parser<'a> {
    file: &'a Path,
    warnings: Vec<FileWarning>,
}

impl Parser<'_> {
    fn err(&self, line: usize, message: impl Into<String>) -> ParseError {
        ParseError {
            file: self.file.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    fn warn(&mut self, line: usize, message: impl Into<String>) {
        self.warnings.push(FileWarning {
            line,
            message: message.into(),
        });
    }
}

/// A gait being read: its header line, number, own type and raw rows with their lines.
struct PendingGait {
    line: usize,
    number: u32,
    own_type: Option<GaitType>,
    rows: Vec<(usize, Vec<f64>)>,
}

/// `#Gait 3` or `# Gait 3:` with nothing else: a gait switched off by commenting its header.
/// (Comment titles such as `# Gait 1 -- make a loop` carry text and are just comments.)
fn is_commented_gait_header(raw: &str) -> bool {
    let Some(rest) = raw.trim().strip_prefix('#') else {
        return false;
    };
    let mut words = rest.split_whitespace();
    matches!(
        (words.next(), words.next(), words.next()),
        (Some("Gait"), Some(num), None) if num.trim_end_matches(':').parse::<u32>().is_ok()
    )
}

fn parse_numbers(s: &str) -> Option<Vec<f64>> {
    let mut out = Vec::new();
    for tok in s.split_whitespace() {
        let v: f64 = tok.parse().ok()?;
        if !v.is_finite() {
            return None;
        }
        out.push(v);
    }
    (!out.is_empty()).then_some(out)
}

/// Parses `.ckbot` text; `file` is only used in messages.
pub fn parse_str(text: &str, file: &Path) -> Result<Loaded, ParseError> {
    let mut p = Parser {
        file,
        warnings: Vec::new(),
    };
    let mut section = Section::None;
    let mut name: Option<String> = None;
    let mut matrix_header = 0usize;
    let mut matrix_rows: Vec<(usize, Vec<i64>)> = Vec::new();
    let mut offset: Option<[f64; 3]> = None;
    let mut rotation: Vec<(f64, Axis)> = Vec::new();
    let mut forward: Option<ForwardVector> = None;
    let mut gaits: Option<GaitSet> = None;
    let mut pending: Vec<PendingGait> = Vec::new();
    let mut seen_sections: Vec<&'static str> = Vec::new();

    // Inside a gait whose header alone was commented out (`#Gait 3`): its rows are not data.
    let mut disabled_gait: Option<usize> = None;
    for (idx, raw) in text.split('\n').enumerate() {
        let lineno = idx + 1;
        if section == Section::Gaits && is_commented_gait_header(raw) {
            disabled_gait = Some(lineno);
            continue;
        }
        // CRLF and trailing spaces are layout, not data; `#` starts a comment anywhere.
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        if let Some(from) = disabled_gait {
            let word = line.split_whitespace().next().unwrap_or("");
            if word == "Type" || parse_numbers(line).is_some() {
                p.warn(
                    lineno,
                    format!("ignored: belongs to the gait commented out on line {from}"),
                );
                continue;
            }
            disabled_gait = None;
        }
        if let Some(head) = line.strip_suffix(':') {
            let key = head.trim();
            let sec = match key {
                "ConfigName" => Some((Section::Name, "ConfigName")),
                "ConnMatrix" => Some((Section::Matrix, "ConnMatrix")),
                "RelativeOffset" => Some((Section::Offset, "RelativeOffset")),
                "RelativeRotation" => Some((Section::Rotation, "RelativeRotation")),
                "ForwardVector" => Some((Section::Forward, "ForwardVector")),
                "Gaits" => Some((Section::Gaits, "Gaits")),
                _ => None,
            };
            if let Some((sec, label)) = sec {
                if seen_sections.contains(&label) {
                    return Err(p.err(lineno, format!("second {label}: section")));
                }
                seen_sections.push(label);
                section = sec;
                match sec {
                    Section::Matrix => matrix_header = lineno,
                    Section::Gaits => gaits = Some(GaitSet::default()),
                    _ => {}
                }
                continue;
            }
            // `Gait 1:` is a gait header, handled below; anything else is an unknown section.
            if !key.starts_with("Gait ") {
                p.warn(
                    lineno,
                    format!("unknown section `{key}:` ignored up to the next known section"),
                );
                section = Section::Unknown;
                continue;
            }
        }
        match section {
            Section::None => {
                return Err(p.err(
                    lineno,
                    format!("`{line}` before any section header such as ConfigName:"),
                ));
            }
            Section::Unknown => {}
            Section::Name => {
                if name.is_some() {
                    return Err(p.err(lineno, "ConfigName: holds more than one line"));
                }
                name = Some(line.to_string());
            }
            Section::Matrix => {
                let mut row = Vec::new();
                for tok in line.split_whitespace() {
                    match tok.parse::<i64>() {
                        Ok(v) => row.push(v),
                        Err(_) => {
                            return Err(p.err(
                                lineno,
                                format!("`{tok}` in ConnMatrix is not an integer port number"),
                            ));
                        }
                    }
                }
                matrix_rows.push((lineno, row));
            }
            Section::Offset => {
                let v = parse_numbers(line)
                    .filter(|v| v.len() == 3)
                    .ok_or_else(|| p.err(lineno, "RelativeOffset: expects three numbers x y z"))?;
                if offset.is_some() {
                    return Err(p.err(lineno, "RelativeOffset: holds more than one line"));
                }
                offset = Some([v[0], v[1], v[2]]);
            }
            Section::Rotation => {
                let mut it = line.split_whitespace();
                let parsed = match (it.next(), it.next(), it.next()) {
                    (Some(a), Some(ax), None) => a
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .zip(Axis::parse(ax)),
                    _ => None,
                };
                let r = parsed.ok_or_else(|| {
                    p.err(
                        lineno,
                        "RelativeRotation: expects lines `DEGREES AXIS`, e.g. `-90 x`",
                    )
                })?;
                rotation.push(r);
            }
            Section::Forward => {
                let compact: String = line.split_whitespace().collect();
                let (neg, rest) = match compact.chars().next() {
                    Some('+') => (false, &compact[1..]),
                    Some('-') => (true, &compact[1..]),
                    _ => (false, compact.as_str()),
                };
                let axis = Axis::parse(rest).ok_or_else(|| {
                    p.err(lineno, "ForwardVector: expects a signed axis such as `+ y`")
                })?;
                if forward.is_some() {
                    return Err(p.err(lineno, "ForwardVector: holds more than one line"));
                }
                forward = Some(ForwardVector {
                    negative: neg,
                    axis,
                });
                // Twist.ckbot puts ForwardVector in the middle of its gaits: go back to them.
                if gaits.is_some() {
                    section = Section::Gaits;
                }
            }
            Section::Gaits => {
                let set = gaits.as_mut().expect("Gaits section opened");
                let mut words = line.split_whitespace();
                let first = words.next().unwrap_or("");
                let rest: Vec<&str> = words.collect();
                match first {
                    "Gain" => {
                        let g = (rest.len() == 1)
                            .then(|| rest[0].parse::<f64>().ok())
                            .flatten()
                            .filter(|g| g.is_finite())
                            .ok_or_else(|| p.err(lineno, "`Gain` expects one number"))?;
                        if set.gain.is_some() {
                            return Err(p.err(lineno, "second `Gain` line"));
                        }
                        set.gain = Some(g);
                    }
                    "Type" => {
                        let t = match rest.as_slice() {
                            ["Periodic"] => GaitType::Periodic,
                            ["Fixed"] => GaitType::Fixed,
                            _ => {
                                return Err(p.err(lineno, "`Type` expects `Periodic` or `Fixed`"));
                            }
                        };
                        match pending.last_mut() {
                            Some(g) if g.rows.is_empty() && g.own_type.is_none() => {
                                g.own_type = Some(t);
                            }
                            Some(_) => {
                                return Err(p.err(
                                    lineno,
                                    "`Type` must come right after its `Gait N` line",
                                ));
                            }
                            None => {
                                if set.shared_type.is_some() {
                                    return Err(
                                        p.err(lineno, "second `Type` before the first gait")
                                    );
                                }
                                set.shared_type = Some(t);
                            }
                        }
                    }
                    "Gait" | "Gait:" => {
                        let label = rest.join(" ");
                        let label = label.trim_end_matches(':').trim();
                        let number = label.parse::<u32>().map_err(|_| {
                            p.err(lineno, "`Gait` expects a gait number, e.g. `Gait 1`")
                        })?;
                        pending.push(PendingGait {
                            line: lineno,
                            number,
                            own_type: None,
                            rows: Vec::new(),
                        });
                    }
                    _ => {
                        let nums = parse_numbers(line).ok_or_else(|| {
                            p.err(
                                lineno,
                                format!("`{line}` is neither a gait row nor a keyword"),
                            )
                        })?;
                        match pending.last_mut() {
                            Some(g) => g.rows.push((lineno, nums)),
                            None => {
                                return Err(p.err(lineno, "gait row before any `Gait N` line"));
                            }
                        }
                    }
                }
            }
        }
    }

    let name = name.ok_or_else(|| p.err(1, "no ConfigName: section"))?;
    if matrix_header == 0 {
        return Err(p.err(1, "no ConnMatrix: section"));
    }
    let matrix = build_matrix(&mut p, matrix_header, &matrix_rows)?;
    let n = matrix.len();
    if let Some(set) = gaits.as_mut() {
        for g in pending {
            let t = g.own_type.or(set.shared_type).ok_or_else(|| {
                p.err(
                    g.line,
                    format!(
                        "gait {} has no `Type` line and no shared Type precedes it",
                        g.number
                    ),
                )
            })?;
            for (line, row) in &g.rows {
                let expect_len = if t == GaitType::Fixed && row.len() == 1 {
                    1
                } else {
                    n
                };
                if row.len() > expect_len {
                    p.warn(
                        *line,
                        format!(
                            "gait {} row has {} values for {n} modules; the extra ones are ignored",
                            g.number,
                            row.len()
                        ),
                    );
                } else if row.len() < expect_len {
                    p.warn(
                        *line,
                        format!(
                            "gait {} row has {} values for {n} modules; the missing ones hold 0",
                            g.number,
                            row.len()
                        ),
                    );
                }
            }
            let mut rows: Vec<Vec<f64>> = g.rows.iter().map(|r| r.1.clone()).collect();
            let motion = match t {
                GaitType::Periodic => {
                    if rows.len() != 3 {
                        return Err(p.err(
                            g.line,
                            format!(
                                "Periodic gait {} has {} rows; it needs exactly 3 \
                                 (amplitude, frequency, phase)",
                                g.number,
                                rows.len()
                            ),
                        ));
                    }
                    let phase = rows.pop().expect("3 rows");
                    let frequency = rows.pop().expect("3 rows");
                    let amplitude = rows.pop().expect("3 rows");
                    GaitMotion::Periodic {
                        amplitude,
                        frequency,
                        phase,
                    }
                }
                GaitType::Fixed => {
                    let last_line = g.rows.last().map_or(g.line, |r| r.0);
                    match rows.pop() {
                        Some(last) if last.len() == 1 && !rows.is_empty() => GaitMotion::Fixed {
                            rows,
                            period: last[0],
                        },
                        _ => {
                            return Err(p.err(
                                last_line,
                                format!(
                                    "Fixed gait {} must have angle rows followed by one line \
                                     with the loop period in seconds",
                                    g.number
                                ),
                            ));
                        }
                    }
                }
            };
            set.gaits.push(Gait {
                number: g.number,
                motion,
            });
        }
    } else if !pending.is_empty() {
        unreachable!("gait headers are only read inside Gaits:");
    }
    Ok(Loaded {
        config: CkbotConfig {
            name,
            matrix,
            relative_offset: offset,
            relative_rotation: rotation,
            forward_vector: forward,
            gaits,
        },
        warnings: p.warnings,
    })
}

fn build_matrix(
    p: &mut Parser<'_>,
    header: usize,
    rows: &[(usize, Vec<i64>)],
) -> Result<PortAdjacencyMatrix, ParseError> {
    if rows.is_empty() {
        return Err(p.err(header, "ConnMatrix: has no rows"));
    }
    let n = rows.len();
    if let Some((line, row)) = rows.iter().find(|(_, r)| r.len() != n) {
        return Err(p.err(
            *line,
            format!(
                "ConnMatrix is not square: this row has {} entries but the matrix has {n} rows",
                row.len()
            ),
        ));
    }
    let dense: Vec<Vec<i64>> = rows.iter().map(|r| r.1.clone()).collect();
    let line_of = |row: usize| rows.get(row).map_or(header, |r| r.0);
    let m = PortAdjacencyMatrix::from_rows(&dense).map_err(|e| {
        let line = match &e {
            MatrixError::NotSquare { row, .. }
            | MatrixError::OutOfRange { row, .. }
            | MatrixError::IndexOutOfRange { row, .. }
            | MatrixError::DuplicateEntry { row, .. }
            | MatrixError::OneSided { row, .. }
            | MatrixError::TwoFaceNotReciprocated { row, .. } => line_of(*row),
            MatrixError::NonZeroDiagonal { index, .. } => line_of(*index),
            MatrixError::Empty
            | MatrixError::TooLarge { .. }
            | MatrixError::Disconnected { .. } => header,
        };
        p.err(line, format!("ConnMatrix: {e}"))
    })?;
    for w in m.warnings() {
        let row = match &w {
            crate::matrix::MatrixWarning::ImpossiblePortPair { a, .. } => *a,
            crate::matrix::MatrixWarning::PortConflict { module, .. } => *module,
        };
        p.warn(line_of(row), format!("ConnMatrix: {w}"));
    }
    Ok(m)
}

fn push_row(out: &mut String, row: &[f64]) {
    let cells: Vec<String> = row.iter().map(|v| v.to_string()).collect();
    out.push_str(&cells.join(" "));
    out.push('\n');
}

impl CkbotConfig {
    /// A configuration that is only a name and a matrix: no pose, forward vector or gaits (a
    /// generated robot, as the benchmarks and tests build them).
    pub fn bare(name: String, matrix: PortAdjacencyMatrix) -> Self {
        CkbotConfig {
            name,
            matrix,
            relative_offset: None,
            relative_rotation: Vec::new(),
            forward_vector: None,
            gaits: None,
        }
    }

    /// Writes the configuration in `.ckbot` layout. Reading the result back gives an equal
    /// configuration (the older shared-`Type` layout is kept if the file used it).
    pub fn to_ckbot_string(&self) -> String {
        let mut out = String::new();
        out.push_str("# CKBot Simulator Robot File\n");
        let _ = writeln!(out, "ConfigName:\n{}\n", self.name);
        out.push_str("ConnMatrix:\n");
        for row in self.matrix.to_rows() {
            let cells: Vec<String> = row.iter().map(|v| v.to_string()).collect();
            out.push_str(&cells.join(" "));
            out.push('\n');
        }
        if let Some(o) = self.relative_offset {
            out.push_str("\nRelativeOffset:\n");
            push_row(&mut out, &o);
        }
        if !self.relative_rotation.is_empty() {
            out.push_str("\nRelativeRotation:\n");
            for (deg, ax) in &self.relative_rotation {
                let _ = writeln!(out, "{deg} {}", ax.letter());
            }
        }
        if let Some(f) = self.forward_vector {
            let _ = writeln!(
                out,
                "\nForwardVector:\n{} {}",
                if f.negative { '-' } else { '+' },
                f.axis.letter()
            );
        }
        if let Some(set) = &self.gaits {
            out.push_str("\nGaits:\n");
            if let Some(g) = set.gain {
                let _ = writeln!(out, "Gain {g}");
            }
            if let Some(t) = set.shared_type {
                let _ = writeln!(out, "Type {}", t.name());
            }
            for g in &set.gaits {
                let _ = writeln!(out, "\nGait {}", g.number);
                let t = g.motion.gait_type();
                if set.shared_type != Some(t) {
                    let _ = writeln!(out, "Type {}", t.name());
                }
                for row in g.motion.rows() {
                    push_row(&mut out, row);
                }
                if let GaitMotion::Fixed { period, .. } = &g.motion {
                    let _ = writeln!(out, "{period}");
                }
            }
        }
        out
    }
}

/// A label to use as the "file" of text that did not come from disk.
pub fn input_label() -> PathBuf {
    PathBuf::from("<input>")
}
