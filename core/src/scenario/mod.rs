//! Scenario files (TOML): the serde format, its JSON Schema, and validation
//! into a [`Model`]. Every error names the file, the field and the value.
//!
//! The module is split by concern: [`file`] is the serde format and its
//! schema, [`model`] the validated network the simulator runs, `validate`
//! the checks from one to the other (every error names the file, the field
//! and the value). Their items are re-exported here.

mod file;
mod model;
mod validate;

pub use file::*;
pub use model::*;

/// A validation or parse error: `file: field = value: reason`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field} = {value}: {reason}", field = clip(field, MAX_ECHO), value = clip(value, MAX_ECHO), reason = clip(reason, 4 * MAX_ECHO))]
pub struct ScenarioError {
    pub file: String,
    pub field: String,
    pub value: String,
    pub reason: String,
}

// ------------------------------------------------------------------ bounds
// Documented in README ("Scenario files"): numbers beyond them cannot come
// from a physical set-up and overflow the camera models (2.5)/(2.8)
// (λ x/z, a²(x²+y²) − b²z²) into non-finite images.

/// Largest magnitude of any number in a scenario (m, s, rad, gains, λ).
pub const MAX_MAGNITUDE: f64 = 1e6;
/// Smallest value of a parameter that must be positive (h, gains, λ, a, b).
pub const MIN_POSITIVE: f64 = 1e-9;
/// Largest `metrics.divergence_bound`.
pub const MAX_DIVERGENCE_BOUND: f64 = 1e12;
/// Most bodies (and most edges) in a scenario: the 10⁵-body networks of
/// the scaling benchmark (≈ 0.8 kB each) fit; beyond, memory, not physics.
pub const MAX_BODIES: usize = 100_000;
/// Most leader segments, and most harmonic terms of one velocity component.
pub const MAX_SEGMENTS: usize = 10_000;
pub const MAX_TERMS: usize = 64;
/// Longest scenario name (it is a file-name component).
pub const MAX_NAME_LEN: usize = 100;
/// Largest scenario or campaign file read (bytes).
pub const MAX_FILE_BYTES: u64 = 16 << 20;
/// Echoed values (and field paths) are cut to this many characters.
pub const MAX_ECHO: usize = 80;

/// `s` cut to `n` characters (then `…`), control characters escaped: an
/// echoed value must not flood or drive the terminal.
pub fn clip(s: &str, n: usize) -> String {
    let mut out = String::new();
    for (k, c) in s.chars().enumerate() {
        if k == n {
            out.push('…');
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// Whether `name` can be a file-name component of the output directory:
/// `[A-Za-z0-9_.-]`, not starting with `.` (so neither `.` nor `..`).
pub fn is_file_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

/// Line and column (1-based, columns in characters) of byte `pos` of `text`.
pub fn line_column(text: &str, pos: usize) -> (usize, usize) {
    let mut pos = pos.min(text.len());
    while !text.is_char_boundary(pos) {
        pos -= 1;
    }
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The text of a file's bytes, or an error naming the line and column of
/// the first byte that is not UTF-8.
pub fn decode_utf8<'a>(bytes: &'a [u8], file: &str) -> Result<&'a str, ScenarioError> {
    std::str::from_utf8(bytes).map_err(|e| {
        let pos = e.valid_up_to();
        let valid = std::str::from_utf8(&bytes[..pos]).unwrap_or_default();
        let (line, col) = line_column(valid, pos);
        ScenarioError {
            file: file.into(),
            field: format!("line {line}, column {col}"),
            value: format!("byte 0x{:02x}", bytes[pos]),
            reason: "not UTF-8 text (TOML files are UTF-8)".into(),
        }
    })
}

/// A TOML syntax error: line, column and the offending line's text.
pub fn toml_syntax_error(text: &str, file: &str, e: &toml::de::Error) -> ScenarioError {
    let pos = e.span().map_or(0, |s| s.start);
    let (line, col) = line_column(text, pos);
    let src = text.lines().nth(line - 1).unwrap_or("").trim();
    let reason: Vec<&str> = e
        .message()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    ScenarioError {
        file: file.into(),
        field: format!("line {line}, column {col}"),
        value: format!("{:?}", clip(src, MAX_ECHO)),
        reason: format!("TOML syntax: {}", reason.join("; ")),
    }
}

// ---------------------------------------------------------------- file format
