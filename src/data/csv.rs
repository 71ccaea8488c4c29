//! Joint data from CSV files.
//!
//! Two layouts (see the design's "Data files"):
//! - [`load_csv`]: a CSV with a header, one column per joint named by the model's joint names in
//!   any order, an optional `series` column (any label), optional `x`, `y`, `z` (lengths),
//!   `payload` (kg), `qx, qy, qz, qw` and `roll, pitch, yaw` (angles) columns, the labels
//!   `target`, `pose` (alias `group`) and `image`, and a camera's `corner, u, v`; other columns
//!   are ignored with a warning.
//! - [`load_series_files`]: headerless files, one per series (the MUKCa files), with exactly one
//!   numeric column per joint in the model's joint order.
//!
//! Values are converted to SI with [`CsvOptions`]. Lines starting with `#` and blank lines are
//! skipped. Every error names the file, the line (1-based, as an editor shows it) and, for a value,
//! the column. With [`CsvOptions::skip_invalid`] an invalid row is skipped and a warning naming the
//! file, the line and the reason is recorded instead; nothing is dropped silently.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use kincal_plugin_sdk::Table;

/// How to read the numbers of a file.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvOptions {
    /// Radians per file unit of angle: `1.0` (rad) or `PI / 180` (deg).
    pub angle_unit: f64,
    /// Metres per file unit of length: `1.0` (m) or `0.001` (mm).
    pub length_unit: f64,
    /// Skip invalid rows (recording a warning for each) instead of failing.
    pub skip_invalid: bool,
    /// Per joint in model order: `true` if the joint is prismatic, so that its values are lengths
    /// (converted with `length_unit`) rather than angles. Empty means all joints are angles.
    pub prismatic: Vec<bool>,
}

impl Default for CsvOptions {
    /// SI units (rad, m), invalid rows are errors, all joints revolute.
    fn default() -> Self {
        CsvOptions {
            angle_unit: 1.0,
            length_unit: 1.0,
            skip_invalid: false,
            prismatic: Vec::new(),
        }
    }
}

/// Joint data read from one or more files.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointData {
    /// Joint values per row, in the model's joint order, SI units (rad, m).
    pub q: crate::JointRows,
    /// The rows for a measurement: provenance `file:line`, series labels (empty when the data has
    /// none) and extra numeric columns (`x`, `y`, `z` in m, `payload` in kg).
    pub table: Table,
    /// Everything worth telling the user that is not an error: ignored columns, skipped rows.
    pub warnings: Vec<String>,
}

/// An error reading joint data. Every message names the file; row errors name the line
/// (1-based) and the column.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file cannot be read.
    #[error("cannot read `{file}`: {source}")]
    Io {
        /// The file.
        file: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file holds no data rows (only blank lines, comments or a header).
    #[error(
        "`{file}`: no data rows (the file is empty or holds only a header, comments and blank lines)"
    )]
    Empty {
        /// The file.
        file: String,
    },
    /// Every data row of the file was invalid and skipped.
    #[error("`{file}`: all {skipped} data row(s) are invalid and were skipped (see the warnings)")]
    NoValidRows {
        /// The file.
        file: String,
        /// Number of skipped rows.
        skipped: usize,
    },
    /// A joint of the model has no column in the header.
    #[error("{file}:{line}: no column for joint `{joint}` in the header; the header's columns are: {}", list(.columns))]
    MissingJoint {
        /// The file.
        file: String,
        /// Line of the header.
        line: u64,
        /// The joint.
        joint: String,
        /// The header's columns.
        columns: Vec<String>,
    },
    /// A column that is used appears twice in the header.
    #[error("{file}:{line}: column `{column}` appears more than once in the header")]
    DuplicateColumn {
        /// The file.
        file: String,
        /// Line of the header.
        line: u64,
        /// The column.
        column: String,
    },
    /// Some other problem with the header (e.g. `x` without `y` and `z`).
    #[error("{file}:{line}: header: {message}")]
    Header {
        /// The file.
        file: String,
        /// Line of the header.
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// A value is not a number.
    #[error("{file}:{line}: column {column}: `{value}` is not a number")]
    NotNumeric {
        /// The file.
        file: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
        /// The text found.
        value: String,
    },
    /// A value is NaN or infinite.
    #[error("{file}:{line}: column {column}: `{value}` is not a finite number")]
    NonFinite {
        /// The file.
        file: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
        /// The text found.
        value: String,
    },
    /// A row has the wrong number of columns.
    #[error("{file}:{line}: expected {expected} columns, got {got}")]
    ColumnCount {
        /// The file.
        file: String,
        /// The line.
        line: u64,
        /// Columns expected.
        expected: usize,
        /// Columns found.
        got: usize,
    },
    /// A series label is empty.
    #[error("{file}:{line}: column `series`: the series label is empty")]
    EmptySeries {
        /// The file.
        file: String,
        /// The line.
        line: u64,
    },
    /// A label (`target`, `pose`) is empty.
    #[error("{file}:{line}: column {column}: the label is empty")]
    EmptyLabel {
        /// The file.
        file: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
    },
    /// Two rows of one pose label have different joint vectors.
    #[error(
        "{file}:{line}: pose `{pose}`: joint `{joint}` differs by {dq:e} (SI) from the pose's first row at {file}:{first_line}; the rows of one pose must have the same joints (within {tol:e})",
        tol = POSE_JOINT_TOLERANCE
    )]
    PoseJoints {
        /// The file.
        file: String,
        /// The line of the differing row.
        line: u64,
        /// The line of the pose's first row.
        first_line: u64,
        /// The pose label.
        pose: String,
        /// The joint.
        joint: String,
        /// The difference, rad or m.
        dq: f64,
    },
    /// Two corner rows of one camera image (the `image` label) have different joint vectors.
    #[error(
        "{file}:{line}: image `{image}`: joint `{joint}` differs by {dq:.2e} (rad or m) from the image's first row at {file}:{first_line}; the corner rows of one image are one robot pose and must carry the same joints (within {tol:e} rad or m, encoder noise): write the joints of the shot on every corner row of the image, or give rows taken at another pose their own image id",
        tol = POSE_JOINT_TOLERANCE
    )]
    ImageJoints {
        /// The file.
        file: String,
        /// The line of the differing row.
        line: u64,
        /// The line of the image's first row.
        first_line: u64,
        /// The image label.
        image: String,
        /// The joint.
        joint: String,
        /// The difference, rad or m.
        dq: f64,
    },
    /// A joint value is outside the joint's limits.
    #[error(
        "{file}:{line}: column {column}: joint `{joint}` = {value} {unit} is {} its {} limit {} {unit}",
        if *.upper { "above" } else { "below" },
        if *.upper { "upper" } else { "lower" },
        fmt_num(*.limit)
    )]
    OutOfLimits {
        /// The file.
        file: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
        /// The joint.
        joint: String,
        /// The value, in the file's unit.
        value: f64,
        /// The limit, in the file's unit.
        limit: f64,
        /// The file's unit for this joint (`rad`, `deg`, `m`, `mm` or `file units`).
        unit: &'static str,
        /// True if the upper limit is exceeded, false for the lower one.
        upper: bool,
    },
    /// The file is not valid CSV or not valid UTF-8.
    #[error("{file}:{line}: column {column}: {message}")]
    Format {
        /// The file.
        file: String,
        /// The line.
        line: u64,
        /// The column (or `-` when unknown).
        column: String,
        /// What is wrong.
        message: String,
    },
    /// The caller's arguments are inconsistent (e.g. limits for the wrong number of joints).
    #[error("`{file}`: {message}")]
    Options {
        /// The file (or the files) being read.
        file: String,
        /// What is wrong.
        message: String,
    },
}

impl DataError {
    /// True for errors of a single row, which [`CsvOptions::skip_invalid`] turns into warnings.
    fn is_row_error(&self) -> bool {
        matches!(
            self,
            DataError::NotNumeric { .. }
                | DataError::NonFinite { .. }
                | DataError::ColumnCount { .. }
                | DataError::EmptySeries { .. }
                | DataError::EmptyLabel { .. }
                | DataError::OutOfLimits { .. }
                | DataError::Format { .. }
        )
    }
}

fn list(columns: &[String]) -> String {
    if columns.is_empty() {
        return "(none)".into();
    }
    columns
        .iter()
        .map(|c| format!("`{c}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Which column of a record holds what.
struct Layout {
    /// Record index of each model joint.
    joints: Vec<usize>,
    series: Option<usize>,
    xyz: Option<[usize; 3]>,
    payload: Option<usize>,
    /// The `target` label column (the target of a tracker row).
    target: Option<usize>,
    /// The `pose` (or `group`) label column (rows measured at one robot pose).
    pose: Option<usize>,
    /// `qx, qy, qz, qw` (a measured orientation as a quaternion; no unit).
    quat: Option<[usize; 4]>,
    /// `roll, pitch, yaw` (a measured orientation, converted with `angle_unit`).
    rpy: Option<[usize; 3]>,
    /// The `image` label column (the camera image of a corner row).
    image: Option<usize>,
    /// `corner, u, v` (a target corner's id and its pixel; no unit).
    pixel: Option<[usize; 3]>,
    /// Columns per row.
    width: usize,
    /// How each record column is named in messages.
    names: Vec<String>,
}

/// A checked argument set shared by both loaders.
struct Ctx<'a> {
    file: String,
    joint_names: &'a [String],
    limits: &'a [(Option<f64>, Option<f64>)],
    opts: &'a CsvOptions,
}

impl Ctx<'_> {
    fn joint_scale(&self, j: usize) -> f64 {
        if self.opts.prismatic.get(j).copied().unwrap_or(false) {
            self.opts.length_unit
        } else {
            self.opts.angle_unit
        }
    }

    fn joint_unit_name(&self, j: usize) -> &'static str {
        if self.opts.prismatic.get(j).copied().unwrap_or(false) {
            unit_name(self.opts.length_unit, &[(1.0, "m"), (1e-3, "mm")])
        } else {
            unit_name(
                self.opts.angle_unit,
                &[(1.0, "rad"), (std::f64::consts::PI / 180.0, "deg")],
            )
        }
    }
}

fn unit_name(scale: f64, known: &[(f64, &'static str)]) -> &'static str {
    for &(s, n) in known {
        if (scale - s).abs() <= 1e-12 * s.abs() {
            return n;
        }
    }
    "file units"
}

fn check_args(
    file: String,
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
) -> Result<(), DataError> {
    let bad = |message: String| {
        Err(DataError::Options {
            file: file.clone(),
            message,
        })
    };
    if joint_names.is_empty() {
        return bad("the model has no joints to read".into());
    }
    if !limits.is_empty() && limits.len() != joint_names.len() {
        return bad(format!(
            "{} joint limits given for {} joints",
            limits.len(),
            joint_names.len()
        ));
    }
    if !opts.prismatic.is_empty() && opts.prismatic.len() != joint_names.len() {
        return bad(format!(
            "{} joint kinds given for {} joints",
            opts.prismatic.len(),
            joint_names.len()
        ));
    }
    for (name, v) in [
        ("angle_unit", opts.angle_unit),
        ("length_unit", opts.length_unit),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return bad(format!("{name} must be a positive finite number, got {v}"));
        }
    }
    for (i, a) in joint_names.iter().enumerate() {
        if joint_names[..i].contains(a) {
            return bad(format!("joint `{a}` is named twice in the model"));
        }
    }
    Ok(())
}

/// How [`load_csv_with`] and [`load_series_files_with`] spread a file over threads. Every
/// setting gives the same result (the same `f64` bits, rows, labels, lines and warnings) and the
/// same first error; only the time differs.
///
/// Every setting reads a file in windows of about [`WINDOW_BYTES`] (not the whole file at
/// once): each window is parsed up to its last complete line (or record) and the rest carried
/// into the next one, so the memory is a window plus the parsed rows, whatever the file's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Parallel {
    /// The lines of a window of at least [`PARALLEL_MIN_BYTES`] without a quote character
    /// (`"`) or a lone `\r` are cut at line ends into chunks of about [`CHUNK_BYTES`], parsed
    /// in parallel (rayon, so `RAYON_NUM_THREADS` is honoured) and joined in file order; other
    /// windows are parsed sequentially.
    #[default]
    Auto,
    /// One sequential parse of each window.
    Never,
    /// Chunks of about this many bytes (each ends at a line end, so at least one line each)
    /// whatever the window's size: for tests and benches. Still sequential for a window with a
    /// quote character or a lone `\r`.
    ChunkBytes(usize),
    /// Windows of about `window` bytes (instead of [`WINDOW_BYTES`]) cut into chunks of about
    /// `chunk` bytes (`0`: one chunk per window): for tests, which make both tiny so that every
    /// kind of line lands on a window and a chunk boundary.
    Split {
        /// Bytes read per window (at least 1).
        window: usize,
        /// Bytes per chunk of a window (`0`: the whole window is one chunk).
        chunk: usize,
    },
}

impl Parallel {
    /// The bytes read per window.
    fn window(self) -> usize {
        match self {
            Parallel::Split { window, .. } => window.max(1),
            _ => WINDOW_BYTES,
        }
    }

    /// The chunk size for a window of `len` bytes, or `None` for one chunk.
    fn chunk(self, len: usize) -> Option<usize> {
        match self {
            Parallel::Never | Parallel::Split { chunk: 0, .. } => None,
            Parallel::Auto if len < PARALLEL_MIN_BYTES => None,
            Parallel::Auto => Some(CHUNK_BYTES),
            Parallel::ChunkBytes(n) | Parallel::Split { chunk: n, .. } => Some(n.max(1)),
        }
    }
}

/// Bytes read from a file at a time: the loaders hold about one window of text (plus the
/// longest line or quoted record, if longer) besides the parsed rows.
pub const WINDOW_BYTES: usize = 32 << 20;

/// Windows of at least this many bytes are parsed in parallel by [`Parallel::Auto`] (about
/// 35,000 rows of a six-joint probe file; below it the whole parse takes a few milliseconds).
pub const PARALLEL_MIN_BYTES: usize = 4 << 20;

/// The chunk size of [`Parallel::Auto`] (fixed, so the chunks do not depend on the thread count).
pub const CHUNK_BYTES: usize = 1 << 20;

/// The CSV reader of [`scan_csv`]: no header, any number of fields per record, `#` comments.
/// Fields are trimmed by [`trimmed`], not by the reader (its trimming copies every record).
fn reader(bytes: &[u8]) -> ::csv::Reader<&[u8]> {
    ::csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .from_reader(bytes)
}

/// The trimmed fields of one significant record (valid UTF-8), borrowed from the scanner.
struct Fields<'r> {
    /// The record's text: the fields concatenated (CSV reader) or the line (fast splitter).
    text: &'r str,
    /// Byte range of each field in `text`, trimmed of ASCII whitespace (as the `csv` crate's
    /// `Trim::All`).
    ranges: &'r [(usize, usize)],
}

impl<'r> Fields<'r> {
    fn len(&self) -> usize {
        self.ranges.len()
    }

    /// Field `i` (empty past the end; the ranges are char boundaries, see [`significant`]).
    fn get(&self, i: usize) -> &'r str {
        self.ranges
            .get(i)
            .and_then(|&(a, b)| self.text.get(a..b))
            .unwrap_or_default()
    }
}

/// Trim `bytes[a..b]` of ASCII whitespace: the trimmed range.
fn trimmed(bytes: &[u8], a: usize, b: usize) -> (usize, usize) {
    let f = &bytes[a..b];
    let lead = f.len() - f.trim_ascii_start().len();
    let trail = f.len() - f.trim_ascii_end().len();
    if lead == f.len() {
        (a, a)
    } else {
        (a + lead, b - trail)
    }
}

/// The checks of every record: `None` for a blank record (every field empty) or a comment
/// (the first field starts with `#`), else the record as [`Fields`] after its UTF-8 check
/// (a [`DataError::Format`] naming the line and the first bad column).
fn significant<'r>(
    bytes: &'r [u8],
    ranges: &'r [(usize, usize)],
    line: u64,
    file: &str,
) -> Result<Option<Fields<'r>>, DataError> {
    if ranges.iter().all(|&(a, b)| a == b)
        || ranges
            .first()
            .is_some_and(|&(a, b)| bytes[a..b].starts_with(b"#"))
    {
        return Ok(None);
    }
    let bad = |column: String| DataError::Format {
        file: file.to_string(),
        line,
        column,
        message: "the text is not valid UTF-8".into(),
    };
    if !bytes.is_ascii() {
        // every field on its own: a character cut by a delimiter is an error too
        for (i, &(a, b)) in ranges.iter().enumerate() {
            if std::str::from_utf8(&bytes[a..b]).is_err() {
                return Err(bad((i + 1).to_string()));
            }
        }
    }
    match std::str::from_utf8(bytes) {
        Ok(text) => Ok(Some(Fields { text, ranges })),
        Err(_) => Err(bad("-".into())),
    }
}

// The scanners: visit the significant records of `bytes`, a part of `file` that starts at the
// start of a record on line `line0`: comment lines (`#`, also indented) and blank lines are
// skipped, every field of a visited record is valid UTF-8 (else a [`DataError::Format`] naming
// the line and the column). `visit(line, fields)` returns `false` to stop. They return the byte
// offset (in `bytes`) and the line just past the last record read.
//
// Text without a quote character whose every `\r` ends a line (`\r\n`) goes through a line
// splitter, [`scan_lines`] (the records of the `csv` reader's grammar are then exactly the lines
// cut at commas; `tests::fast_splitter_equals_csv_reader` checks it on random text), other text
// through the `csv` reader, [`scan_csv`].

/// True if `bytes` has no quote character and every `\r` is followed by `\n`.
fn plain(bytes: &[u8]) -> bool {
    memchr::memchr(b'"', bytes).is_none()
        && memchr::memchr_iter(b'\r', bytes).all(|i| bytes.get(i + 1) == Some(&b'\n'))
}

/// The scanner of [`plain`] text: every line (cut at `\n`, without its `\r`) that is not empty and
/// does not start with `#` is a record of the fields between its commas. One pass over the
/// commas and line ends (`memchr2`).
fn scan_lines(
    bytes: &[u8],
    line0: u64,
    file: &str,
    mut visit: impl FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
) -> Result<(usize, u64), DataError> {
    let mut ends: Vec<usize> = Vec::new();
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    let mut line = line0;
    let mut record = |start: usize, end: usize, ends: &[usize], line: u64| {
        // the line without its `\r`; the commas before `end` cut it into fields
        let end = if end > start && bytes[end - 1] == b'\r' {
            end - 1
        } else {
            end
        };
        let text = &bytes[start..end];
        if text.is_empty() || text[0] == b'#' {
            return Ok(true);
        }
        ranges.clear();
        let mut a = 0;
        for &c in ends {
            ranges.push(trimmed(text, a, c - start));
            a = c - start + 1;
        }
        ranges.push(trimmed(text, a, text.len()));
        match significant(text, &ranges, line, file)? {
            Some(fields) => visit(line, &fields),
            None => Ok(true),
        }
    };
    for i in memchr::memchr2_iter(b',', b'\n', bytes) {
        if bytes[i] == b',' {
            ends.push(i);
            continue;
        }
        if !record(start, i, &ends, line)? {
            return Ok((i + 1, line + 1));
        }
        ends.clear();
        start = i + 1;
        line += 1;
    }
    if start < bytes.len() && !record(start, bytes.len(), &ends, line)? {
        return Ok((bytes.len(), line));
    }
    Ok((bytes.len(), line))
}

/// The scanner with the `csv` reader (quotes, lone `\r` line ends).
///
/// Unless `complete` (`bytes` runs to the end of the file), `bytes` is a window that may end
/// inside a record or a comment: the scan stops before the last record (or the skipped lines
/// after the last record) that reaches the window's end, and returns where that starts, so that
/// the next window parses it whole. A record that ends before the window's end ended at a line
/// end the reader has seen, so it is parsed as a reader of the whole file parses it.
fn scan_csv(
    bytes: &[u8],
    line0: u64,
    file: &str,
    complete: bool,
    mut visit: impl FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
) -> Result<(usize, u64), DataError> {
    let mut reader = reader(bytes);
    let mut rec = ::csv::ByteRecord::new();
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    // lines of the reader (counted from 1) to lines of the file
    let shift = |l: u64| l.saturating_add(line0).saturating_sub(1);
    let offset = |p: &::csv::Position| usize::try_from(p.byte()).unwrap_or(bytes.len());
    loop {
        // where the previous record ended, before any skipped comment or blank lines
        let before = reader.position().clone();
        let more = match reader.read_byte_record(&mut rec) {
            Ok(more) => more,
            Err(e) => {
                let line = e.position().map(|p| shift(p.line())).unwrap_or(0);
                return Err(DataError::Format {
                    file: file.to_string(),
                    line,
                    column: "-".into(),
                    message: e.to_string(),
                });
            }
        };
        if !complete && (!more || offset(reader.position()) >= bytes.len()) {
            // the record or the skipped lines may go on in the next window
            return Ok((offset(&before), shift(before.line())));
        }
        if !more {
            break;
        }
        // Move on from where the previous record ended to the line where this record starts.
        let line = shift(start_line(bytes, before.byte(), before.line()));
        let text = rec.as_slice();
        ranges.clear();
        ranges.extend(
            (0..rec.len())
                .filter_map(|i| rec.range(i))
                .map(|r| trimmed(text, r.start, r.end)),
        );
        if let Some(fields) = significant(text, &ranges, line, file)?
            && !visit(line, &fields)?
        {
            break;
        }
    }
    let p = reader.position();
    Ok((offset(p), shift(p.line())))
}

/// The line at which a record starts, given where the previous one ended: skip the empty lines
/// (`\n`, `\r\n`, a lone `\r`, which ends a record but not a line) and the `#` comment lines
/// (to their `\n`) the CSV reader skips. It reads no byte past the record's start (which is
/// none of `\n`, `\r`, `#`), so a window holding the record gives the line the whole file does.
fn start_line(bytes: &[u8], byte: u64, mut line: u64) -> u64 {
    let mut at = usize::try_from(byte).unwrap_or(usize::MAX);
    while let Some(&first) = bytes.get(at) {
        match first {
            b'\n' => {
                at += 1;
                line += 1;
            }
            b'\r' => at += 1,
            b'#' => match memchr::memchr(b'\n', &bytes[at..]) {
                Some(i) => {
                    at += i + 1;
                    line += 1;
                }
                None => break,
            },
            _ => break,
        }
    }
    line
}

fn number(
    ctx: &Ctx<'_>,
    rec: &Fields<'_>,
    line: u64,
    layout: &Layout,
    col: usize,
) -> Result<f64, DataError> {
    let text = rec.get(col);
    let err_ctx = || {
        (
            ctx.file.clone(),
            line,
            layout.names[col].clone(),
            kincal_model::input::shorten(text),
        )
    };
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => {
            let (file, line, column, value) = err_ctx();
            Err(DataError::NonFinite {
                file,
                line,
                column,
                value,
            })
        }
        Err(_) => {
            let (file, line, column, value) = err_ctx();
            Err(DataError::NotNumeric {
                file,
                line,
                column,
                value,
            })
        }
    }
}

fn fmt_num(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.to_string() }
}

/// The values of a row besides its joints (the joints go to the caller's buffer).
struct Extra<'r> {
    series: Option<&'r str>,
    xyz: Option<[f64; 3]>,
    payload: Option<f64>,
    target: Option<&'r str>,
    pose: Option<&'r str>,
    quat: Option<[f64; 4]>,
    rpy: Option<[f64; 3]>,
    image: Option<&'r str>,
    pixel: Option<[f64; 3]>,
}

/// The label of column `col` of `rec` (`None` without the column); an empty label is a
/// [`DataError::EmptyLabel`] naming the line and the column.
fn label<'r>(
    ctx: &Ctx<'_>,
    rec: &Fields<'r>,
    line: u64,
    layout: &Layout,
    col: Option<usize>,
) -> Result<Option<&'r str>, DataError> {
    match col {
        Some(c) if rec.get(c).is_empty() => Err(DataError::EmptyLabel {
            file: ctx.file.clone(),
            line,
            column: layout.names[c].clone(),
        }),
        Some(c) => Ok(Some(rec.get(c))),
        None => Ok(None),
    }
}

/// The numbers of columns `cols` of `rec`, each times `scale` (`None` without the columns).
fn numbers<const N: usize>(
    ctx: &Ctx<'_>,
    rec: &Fields<'_>,
    line: u64,
    layout: &Layout,
    cols: Option<[usize; N]>,
    scale: f64,
) -> Result<Option<[f64; N]>, DataError> {
    let Some(cols) = cols else {
        return Ok(None);
    };
    let mut v = [0.0; N];
    for (k, &c) in cols.iter().enumerate() {
        v[k] = number(ctx, rec, line, layout, c)? * scale;
    }
    Ok(Some(v))
}

/// Parse one record into `q` (its joint values, SI, model order, appended; nothing appended on
/// an error) and its other values.
fn parse_row<'r>(
    ctx: &Ctx<'_>,
    rec: &Fields<'r>,
    line: u64,
    layout: &Layout,
    q: &mut Vec<f64>,
) -> Result<Extra<'r>, DataError> {
    if rec.len() != layout.width {
        return Err(DataError::ColumnCount {
            file: ctx.file.clone(),
            line,
            expected: layout.width,
            got: rec.len(),
        });
    }
    let start = q.len();
    let row = parse_joints(ctx, rec, line, layout, q).and_then(|()| {
        let series = match layout.series {
            Some(col) if rec.get(col).is_empty() => {
                return Err(DataError::EmptySeries {
                    file: ctx.file.clone(),
                    line,
                });
            }
            Some(col) => Some(rec.get(col)),
            None => None,
        };
        let xyz = numbers(ctx, rec, line, layout, layout.xyz, ctx.opts.length_unit)?;
        let payload = layout
            .payload
            .map(|c| number(ctx, rec, line, layout, c))
            .transpose()?;
        Ok(Extra {
            series,
            xyz,
            payload,
            target: label(ctx, rec, line, layout, layout.target)?,
            pose: label(ctx, rec, line, layout, layout.pose)?,
            quat: numbers(ctx, rec, line, layout, layout.quat, 1.0)?,
            rpy: numbers(ctx, rec, line, layout, layout.rpy, ctx.opts.angle_unit)?,
            image: label(ctx, rec, line, layout, layout.image)?,
            pixel: numbers(ctx, rec, line, layout, layout.pixel, 1.0)?,
        })
    });
    if row.is_err() {
        q.truncate(start);
    }
    row
}

fn parse_joints(
    ctx: &Ctx<'_>,
    rec: &Fields<'_>,
    line: u64,
    layout: &Layout,
    q: &mut Vec<f64>,
) -> Result<(), DataError> {
    for (j, &col) in layout.joints.iter().enumerate() {
        let raw = number(ctx, rec, line, layout, col)?;
        let scale = ctx.joint_scale(j);
        let v = raw * scale;
        if let Some(&(lo, hi)) = ctx.limits.get(j) {
            let tol = |l: f64| 1e-9 * l.abs().max(1.0);
            let out = match (lo, hi) {
                (Some(l), _) if v < l - tol(l) => Some((false, l)),
                (_, Some(h)) if v > h + tol(h) => Some((true, h)),
                _ => None,
            };
            if let Some((upper, limit)) = out {
                return Err(DataError::OutOfLimits {
                    file: ctx.file.clone(),
                    line,
                    column: layout.names[col].clone(),
                    joint: ctx.joint_names[j].clone(),
                    value: raw,
                    limit: limit / scale,
                    unit: ctx.joint_unit_name(j),
                    upper,
                });
            }
        }
        q.push(v);
    }
    Ok(())
}

/// The rows of a part of a file's data rows (a chunk, a window, the file).
#[derive(Default)]
struct Part {
    q: crate::JointRows,
    origin: kincal_plugin_sdk::Origins,
    series: kincal_plugin_sdk::Series,
    xyz: [Vec<f64>; 3],
    payload: Vec<f64>,
    target: kincal_plugin_sdk::Series,
    pose: kincal_plugin_sdk::Series,
    quat: [Vec<f64>; 4],
    rpy: [Vec<f64>; 3],
    image: kincal_plugin_sdk::Series,
    pixel: [Vec<f64>; 3],
    warnings: Vec<String>,
    /// Significant records seen (parsed or skipped).
    records: usize,
    skipped: usize,
}

impl Part {
    /// Append the rows of `other` (a later part of the file).
    fn append(&mut self, other: Part) {
        fn extend<T: Copy>(a: &mut Vec<T>, b: Vec<T>) {
            if a.is_empty() {
                *a = b;
            } else {
                a.extend_from_slice(&b);
            }
        }
        self.records += other.records;
        self.skipped += other.skipped;
        self.warnings.extend(other.warnings);
        if self.q.is_empty() {
            self.q = other.q;
        } else {
            self.q.append(&other.q);
        }
        self.origin.append(&other.origin);
        self.series.append(&other.series);
        for (a, b) in (self.xyz.iter_mut().chain(&mut self.rpy))
            .chain(&mut self.quat)
            .chain(&mut self.pixel)
            .zip(
                (other.xyz.into_iter().chain(other.rpy))
                    .chain(other.quat)
                    .chain(other.pixel),
            )
        {
            extend(a, b);
        }
        extend(&mut self.payload, other.payload);
        self.target.append(&other.target);
        self.pose.append(&other.pose);
        self.image.append(&other.image);
    }
}

/// What the data rows of a file are parsed into: the checked arguments, the columns and, for a
/// series file, its series label.
struct Rows<'a> {
    ctx: &'a Ctx<'a>,
    layout: &'a Layout,
    fixed_series: Option<&'a str>,
}

impl Rows<'_> {
    /// Parse one record into `part`, honouring `skip_invalid` (`q` is a scratch buffer).
    fn visit(
        &self,
        part: &mut Part,
        q: &mut Vec<f64>,
        line: u64,
        rec: &Fields<'_>,
    ) -> Result<bool, DataError> {
        part.records += 1;
        q.clear();
        match parse_row(self.ctx, rec, line, self.layout, q) {
            Ok(row) => {
                part.q.push(q);
                part.origin.push_line(&self.ctx.file, line);
                if let Some(s) = self.fixed_series.or(row.series) {
                    part.series.push(s);
                }
                if let Some(p) = row.xyz {
                    for k in 0..3 {
                        part.xyz[k].push(p[k]);
                    }
                }
                if let Some(m) = row.payload {
                    part.payload.push(m);
                }
                if let Some(t) = row.target {
                    part.target.push(t);
                }
                if let Some(p) = row.pose {
                    part.pose.push(p);
                }
                if let Some(v) = row.quat {
                    (part.quat.iter_mut().zip(v)).for_each(|(c, x)| c.push(x));
                }
                if let Some(v) = row.rpy {
                    (part.rpy.iter_mut().zip(v)).for_each(|(c, x)| c.push(x));
                }
                if let Some(t) = row.image {
                    part.image.push(t);
                }
                if let Some(v) = row.pixel {
                    (part.pixel.iter_mut().zip(v)).for_each(|(c, x)| c.push(x));
                }
            }
            Err(e) if self.ctx.opts.skip_invalid && e.is_row_error() => {
                part.skipped += 1;
                part.warnings.push(format!("{e}; row skipped"));
            }
            Err(e) => return Err(e),
        }
        Ok(true)
    }

    /// The records of `bytes`, [`plain`] text starting at a record start on line `line0`.
    fn plain_chunk(&self, bytes: &[u8], line0: u64) -> Result<Part, DataError> {
        let mut part = Part::default();
        let mut q = Vec::with_capacity(self.layout.joints.len());
        scan_lines(bytes, line0, &self.ctx.file, |line, rec| {
            self.visit(&mut part, &mut q, line, rec)
        })?;
        Ok(part)
    }

    /// The records of a plain window (`bytes`, starting at a record start on line `line0`): in
    /// chunks cut at line ends as `parallel` says, in parallel, joined in file order; the error
    /// is the first one in file order (a later chunk's rows are parsed but dropped). Also the
    /// number of line ends in `bytes`.
    fn plain_window(
        &self,
        bytes: &[u8],
        line0: u64,
        parallel: Parallel,
    ) -> Result<(Part, u64), DataError> {
        use rayon::prelude::*;
        let ranges = chunks(bytes, parallel);
        // the line each chunk starts on: newlines before it, counted in parallel
        let newlines: Vec<u64> = if ranges.len() == 1 {
            vec![memchr::memchr_iter(b'\n', bytes).count() as u64]
        } else {
            ranges
                .par_iter()
                .map(|&(a, b)| memchr::memchr_iter(b'\n', &bytes[a..b]).count() as u64)
                .collect()
        };
        let mut lines = Vec::with_capacity(ranges.len());
        let mut line = line0;
        for &n in &newlines {
            lines.push(line);
            line = line.saturating_add(n);
        }
        let parts: Vec<Result<Part, DataError>> = if ranges.len() == 1 {
            vec![self.plain_chunk(bytes, line0)]
        } else {
            ranges
                .par_iter()
                .zip(lines)
                .map(|(&(a, b), line)| self.plain_chunk(&bytes[a..b], line))
                .collect()
        };
        let mut all = Part::default();
        for part in parts {
            all.append(part?);
        }
        Ok((all, newlines.iter().sum()))
    }

    /// Every data record of `src` (from where it stands to the end of the file), window by
    /// window: the [`plain`] text of a window up to its last line end by [`Rows::plain_window`],
    /// a window with quotes or lone `\r` by the `csv` reader up to its last complete record;
    /// the rest goes on in the next window, with the line count.
    fn parse(&self, src: &mut Source, parallel: Parallel) -> Result<Part, DataError> {
        let mut all = Part::default();
        let mut q = Vec::with_capacity(self.layout.joints.len());
        loop {
            let complete = src.eof;
            let rest = src.rest();
            let cut = if complete {
                Some(rest.len())
            } else {
                memchr::memrchr(b'\n', rest).map(|i| i + 1)
            };
            let (end, line) = match cut {
                Some(cut) if plain(&rest[..cut]) => {
                    let (part, lines) = self.plain_window(&rest[..cut], src.line, parallel)?;
                    all.append(part);
                    (cut, src.line.saturating_add(lines))
                }
                _ => {
                    let mut part = Part::default();
                    let end = scan_csv(rest, src.line, &self.ctx.file, complete, |line, rec| {
                        self.visit(&mut part, &mut q, line, rec)
                    })?;
                    all.append(part);
                    end
                }
            };
            if complete {
                return Ok(all);
            }
            src.consume(end, line);
            src.more()?;
        }
    }

    /// Parse the data rows of `src` into `data`; [`DataError::Empty`] without a data row,
    /// [`DataError::NoValidRows`] if every one was skipped.
    fn load(
        &self,
        src: &mut Source,
        parallel: Parallel,
        data: &mut JointData,
    ) -> Result<(), DataError> {
        let part = self.parse(src, parallel)?;
        let file = &self.ctx.file;
        if part.records == 0 {
            return Err(DataError::Empty { file: file.clone() });
        }
        if part.skipped == part.records {
            return Err(DataError::NoValidRows {
                file: file.clone(),
                skipped: part.skipped,
            });
        }
        data.warnings.extend(part.warnings);
        data.q = part.q;
        data.table.rows = data.q.len();
        data.table.origin = part.origin;
        data.table.series = part.series;
        if self.layout.xyz.is_some() {
            for (name, v) in ["x", "y", "z"].into_iter().zip(part.xyz) {
                data.table.columns.insert(name.to_string(), v);
            }
        }
        if self.layout.payload.is_some() {
            data.table
                .columns
                .insert("payload".to_string(), part.payload);
        }
        if self.layout.quat.is_some() {
            for (name, v) in QUATERNION.into_iter().zip(part.quat) {
                data.table.columns.insert(name.to_string(), v);
            }
        }
        if self.layout.rpy.is_some() {
            for (name, v) in RPY.into_iter().zip(part.rpy) {
                data.table.columns.insert(name.to_string(), v);
            }
        }
        if self.layout.target.is_some() {
            data.table.labels.insert(TARGET.to_string(), part.target);
        }
        if self.layout.pose.is_some() {
            data.table.labels.insert(POSE.to_string(), part.pose);
        }
        if self.layout.image.is_some() {
            data.table.labels.insert(IMAGE.to_string(), part.image);
        }
        if self.layout.pixel.is_some() {
            for (name, v) in PIXEL.into_iter().zip(part.pixel) {
                data.table.columns.insert(name.to_string(), v);
            }
        }
        Ok(())
    }
}

/// The chunks of a plain window for `parallel`: `(start, end)` byte ranges, each but the last
/// ending just after a `\n`, so that each starts at a record start.
fn chunks(bytes: &[u8], parallel: Parallel) -> Vec<(usize, usize)> {
    let Some(target) = parallel.chunk(bytes.len()) else {
        return vec![(0, bytes.len())];
    };
    let mut out = Vec::new();
    let mut a = 0;
    while a < bytes.len() {
        let from = a.saturating_add(target - 1).min(bytes.len());
        let b = memchr::memchr(b'\n', &bytes[from..]).map_or(bytes.len(), |i| from + i + 1);
        out.push((a, b));
        a = b;
    }
    if out.is_empty() {
        out.push((0, bytes.len()));
    }
    out
}

/// A file read in windows: the bytes read and not yet parsed, and the line they start on.
/// Without a file ([`Source::bytes`]) the whole text is in `buf` from the start.
struct Source {
    file: Option<std::fs::File>,
    name: String,
    buf: Vec<u8>,
    /// Bytes of `buf` already parsed.
    at: usize,
    /// The line `buf[at]` is on (1-based).
    line: u64,
    /// True once the whole file is in `buf`.
    eof: bool,
    window: usize,
}

impl Source {
    /// Open `path` and read its first window, past a UTF-8 byte order mark.
    fn open(path: &Path, name: &str, window: usize) -> Result<Source, DataError> {
        kincal_model::input::check_not_special(path).map_err(|source| DataError::Io {
            file: name.to_string(),
            source,
        })?;
        let file = std::fs::File::open(path).map_err(|source| DataError::Io {
            file: name.to_string(),
            source,
        })?;
        let mut src = Source {
            file: Some(file),
            name: name.to_string(),
            buf: Vec::new(),
            at: 0,
            line: 1,
            eof: false,
            window,
        };
        // at least the 3 bytes of a byte order mark
        src.read(window.max(3))?;
        if src.buf.starts_with(b"\xEF\xBB\xBF") {
            src.at = 3;
        }
        Ok(src)
    }

    /// The text `bytes` in memory, named `name` in messages, past a UTF-8 byte order mark.
    fn bytes(name: &str, bytes: Vec<u8>) -> Source {
        let at = if bytes.starts_with(b"\xEF\xBB\xBF") {
            3
        } else {
            0
        };
        Source {
            file: None,
            name: name.to_string(),
            buf: bytes,
            at,
            line: 1,
            eof: true,
            window: 0,
        }
    }

    /// The bytes read and not yet parsed.
    fn rest(&self) -> &[u8] {
        &self.buf[self.at..]
    }

    /// `n` more bytes are parsed; the next one is on `line`.
    fn consume(&mut self, n: usize, line: u64) {
        self.at = (self.at + n).min(self.buf.len());
        self.line = line;
    }

    /// Drop the parsed bytes and read up to a window more, or as many bytes as are left
    /// unparsed if that is more: a record longer than a window doubles what is held on every
    /// round instead of being rescanned a window at a time (linear, not quadratic, in its length).
    fn more(&mut self) -> Result<(), DataError> {
        self.buf.drain(..self.at);
        self.at = 0;
        self.read(self.window.max(self.buf.len()))
    }

    /// Read up to `n` more bytes (fewer only at the end of the file, which sets `eof`). The
    /// buffer grows with what is read, so a small file costs its size, not a window.
    fn read(&mut self, n: usize) -> Result<(), DataError> {
        use std::io::Read as _;
        let (false, Some(file)) = (self.eof, &self.file) else {
            return Ok(());
        };
        let want = u64::try_from(n).unwrap_or(u64::MAX);
        // room for the window at once (untouched pages cost nothing): without it the buffer
        // doubles past the window as it fills
        self.buf.reserve_exact(n);
        match file.take(want).read_to_end(&mut self.buf) {
            Ok(k) => {
                if (k as u64) < want {
                    self.eof = true;
                }
                Ok(())
            }
            Err(source) => Err(DataError::Io {
                file: self.name.clone(),
                source,
            }),
        }
    }
}

/// Series labels equal up to case and surrounding whitespace (`A` and `a `), as sets of the
/// labels as written (in order of first appearance): a recording taken as several series
/// where one was meant.
pub fn near_duplicate_labels(labels: &[String]) -> Vec<Vec<String>> {
    let mut by_key: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    let mut sets: Vec<Vec<String>> = Vec::new();
    for l in labels {
        let key = l.trim().to_lowercase();
        match by_key.get(&key) {
            Some(&i) => {
                if !sets[i].contains(l) {
                    sets[i].push(l.clone());
                }
            }
            None => {
                by_key.insert(key, sets.len());
                sets.push(vec![l.clone()]);
            }
        }
    }
    sets.retain(|s| s.len() > 1);
    sets
}

/// Rows of one pose differ by at most this much in every joint (rad, or m for a prismatic
/// joint): [`crate::poses::group_poses`]; so do the corner rows of one camera image
/// ([`crate::poses::check_image_joints`]).
pub const POSE_JOINT_TOLERANCE: f64 = 1e-6;

/// The label column of the target of a tracker row ([`Table::labels`] key).
pub const TARGET: &str = "target";

/// The label column of the rows measured at one robot pose ([`Table::labels`] key; the CSV
/// column `pose`, alias `group`).
pub const POSE: &str = "pose";

/// The quaternion columns of a measured orientation (no unit; all four or none).
pub const QUATERNION: [&str; 4] = ["qx", "qy", "qz", "qw"];

/// The roll-pitch-yaw columns of a measured orientation (URDF: `R = Rz(yaw) Ry(pitch)
/// Rx(roll)`; converted with `angle_unit`; all three or none).
pub const RPY: [&str; 3] = ["roll", "pitch", "yaw"];

/// The label column of the camera image of a corner row ([`Table::labels`] key).
pub const IMAGE: &str = "image";

/// The columns of a detected target corner: its id and its pixel (no unit; all three or none).
pub const PIXEL: [&str; 3] = ["corner", "u", "v"];

/// Every column of a CSV with a header that is not a joint (the others are ignored).
pub const KNOWN_COLUMNS: [&str; 19] = [
    "series", "x", "y", "z", "payload", "target", "pose", "group", "qx", "qy", "qz", "qw", "roll",
    "pitch", "yaw", "image", "corner", "u", "v",
];

/// The columns of a header (`names`, on line `line` of `file`): the [`Layout`] and the names
/// of the ignored columns. Errors: a joint without a column, a used column twice, a partial
/// `x, y, z`, quaternion or `roll, pitch, yaw` set, both `pose` and `group`.
fn header_layout(
    file: &str,
    line: u64,
    names: &[String],
    joint_names: &[String],
) -> Result<(Layout, Vec<String>), DataError> {
    let find = |want: &str| -> Result<Option<usize>, DataError> {
        let mut hits = (names.iter().enumerate())
            .filter(|(_, n)| *n == want)
            .map(|(i, _)| i);
        let first = hits.next();
        if hits.next().is_some() {
            return Err(DataError::DuplicateColumn {
                file: file.to_string(),
                line,
                column: want.to_string(),
            });
        }
        Ok(first)
    };
    let header = |message: String| DataError::Header {
        file: file.to_string(),
        line,
        message,
    };
    // all columns of a set or none
    fn together<const N: usize>(
        set: [&str; N],
        found: [Option<usize>; N],
        header: &dyn Fn(String) -> DataError,
    ) -> Result<Option<[usize; N]>, DataError> {
        if found.iter().all(Option::is_none) {
            return Ok(None);
        }
        let missing: Vec<String> = (set.iter().zip(found))
            .filter(|(_, i)| i.is_none())
            .map(|(n, _)| n.to_string())
            .collect();
        if !missing.is_empty() {
            let all: Vec<String> = set.iter().map(|n| format!("`{n}`")).collect();
            return Err(header(format!(
                "columns {} go together; missing {}",
                all.join(", "),
                list(&missing)
            )));
        }
        Ok(Some(found.map(|i| i.unwrap_or_default())))
    }
    let mut joints = Vec::with_capacity(joint_names.len());
    for joint in joint_names {
        match find(joint)? {
            Some(i) => joints.push(i),
            None => {
                return Err(DataError::MissingJoint {
                    file: file.to_string(),
                    line,
                    joint: joint.clone(),
                    columns: names.to_vec(),
                });
            }
        }
    }
    let series = find("series")?;
    let xyz = together(
        ["x", "y", "z"],
        [find("x")?, find("y")?, find("z")?],
        &header,
    )?;
    let payload = find("payload")?;
    let target = find(TARGET)?;
    let pose = match (find(POSE)?, find("group")?) {
        (Some(_), Some(_)) => {
            return Err(header(
                "columns `pose` and `group` are the same (`group` is an alias of `pose`); give one"
                    .into(),
            ));
        }
        (a, b) => a.or(b),
    };
    let quat = together(
        QUATERNION,
        [find("qx")?, find("qy")?, find("qz")?, find("qw")?],
        &header,
    )?;
    let rpy = together(RPY, [find("roll")?, find("pitch")?, find("yaw")?], &header)?;
    let image = find(IMAGE)?;
    let pixel = together(PIXEL, [find("corner")?, find("u")?, find("v")?], &header)?;
    let mut used: Vec<usize> = joints.clone();
    used.extend(series);
    used.extend(xyz.into_iter().flatten());
    used.extend(payload);
    used.extend(target);
    used.extend(pose);
    used.extend(quat.into_iter().flatten());
    used.extend(rpy.into_iter().flatten());
    used.extend(image);
    used.extend(pixel.into_iter().flatten());
    let ignored: Vec<String> = (names.iter().enumerate())
        .filter(|(i, _)| !used.contains(i))
        .map(|(i, n)| {
            if n.is_empty() {
                format!("(unnamed column {})", i + 1)
            } else {
                n.clone()
            }
        })
        .collect();
    let shown: Vec<String> = (names.iter().enumerate())
        .map(|(i, n)| {
            if n.is_empty() {
                format!("{} (unnamed)", i + 1)
            } else {
                format!("`{n}`")
            }
        })
        .collect();
    let layout = Layout {
        joints,
        series,
        xyz,
        payload,
        target,
        pose,
        quat,
        rpy,
        image,
        pixel,
        width: names.len(),
        names: shown,
    };
    Ok((layout, ignored))
}

/// Load a CSV file with a header: one column per joint, named by the model's joint names in any
/// order; an optional `series` column (any label, text or number); optional numeric `x`, `y`, `z`
/// (lengths, converted with `length_unit`; all three or none), `payload` (kg, unchanged),
/// `qx, qy, qz, qw` (a quaternion, unchanged; all four or none) and `roll, pitch, yaw` (angles,
/// converted with `angle_unit`; all three or none) columns, which land in [`Table::columns`];
/// optional label columns `target` and `pose` (alias `group`; not both), which land in
/// [`Table::labels`] under [`TARGET`] and [`POSE`] (an empty label is an error); a camera's
/// `image` label ([`IMAGE`]) and its `corner, u, v` numbers ([`PIXEL`], unchanged; all three or
/// none). Other columns are ignored and listed in a warning.
///
/// `limits` are the joints' `(lower, upper)` limits in SI, in model order (or empty for none).
/// A value outside its limit is an error naming the file, the line, the joint, the value and the
/// limit in the file's units (or, with `skip_invalid`, a skipped row and a warning).
///
/// Large files are parsed in parallel ([`Parallel::Auto`]); [`load_csv_with`] chooses.
pub fn load_csv(
    path: &Path,
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
) -> Result<JointData, DataError> {
    load_csv_with(path, joint_names, limits, opts, Parallel::Auto)
}

/// [`load_csv`] with a choice of [`Parallel`] (the same result for every choice).
///
/// The errors come in this order: the arguments, reading the file, the header, then the first
/// bad data row in file order (a row that is not UTF-8 is an error even with `skip_invalid`).
pub fn load_csv_with(
    path: &Path,
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
    parallel: Parallel,
) -> Result<JointData, DataError> {
    let file = path.display().to_string();
    check_args(file.clone(), joint_names, limits, opts)?;
    let src = Source::open(path, &file, parallel.window())?;
    load_source(src, joint_names, limits, opts, parallel)
}

/// [`load_csv`] of CSV text in memory: `name` stands for the file in messages and row
/// origins (`name:line`, the header on line 1). The same parser, checks and numbers as a file
/// with this content.
pub fn load_csv_bytes(
    name: &str,
    bytes: Vec<u8>,
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
) -> Result<JointData, DataError> {
    check_args(name.to_string(), joint_names, limits, opts)?;
    let src = Source::bytes(name, bytes);
    load_source(src, joint_names, limits, opts, Parallel::Auto)
}

/// The header and rows of `src` ([`load_csv_with`] past its arguments' check).
fn load_source(
    mut src: Source,
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
    parallel: Parallel,
) -> Result<JointData, DataError> {
    let file = src.name.clone();
    let mut header_line = 0;
    let mut names: Option<Vec<String>> = None;
    // the header with the reader of any CSV: it reads no further
    loop {
        let complete = src.eof;
        let (end, body_line) = scan_csv(src.rest(), 1, &file, complete, |line, rec| {
            header_line = line;
            names = Some((0..rec.len()).map(|i| rec.get(i).to_string()).collect());
            Ok(false)
        })?;
        if names.is_some() {
            src.consume(end, body_line);
            break;
        }
        if complete {
            return Err(DataError::Empty { file });
        }
        // the header (or the comments before it) goes on in the next window
        src.more()?;
    }
    let Some(names) = names else {
        return Err(DataError::Empty { file });
    };
    let (layout, ignored) = header_layout(&file, header_line, &names, joint_names)?;
    let mut data = JointData::default();
    if !ignored.is_empty() {
        data.warnings.push(format!(
            "{file}:{header_line}: ignoring column(s) {} (neither a joint of the model nor {})",
            list(&ignored),
            KNOWN_COLUMNS.join(", ")
        ));
    }
    let ctx = Ctx {
        file: file.clone(),
        joint_names,
        limits,
        opts,
    };
    let rows = Rows {
        ctx: &ctx,
        layout: &layout,
        fixed_series: None,
    };
    rows.load(&mut src, parallel, &mut data)?;
    Ok(data)
}

/// Load headerless per-series files (the MUKCa layout): each file is one series, named by the
/// given name; each row holds exactly `joint_names.len()` numeric columns in model joint order.
/// Units, limits and `skip_invalid` as for [`load_csv`]; large files are parsed in parallel.
pub fn load_series_files(
    files: &[(String, PathBuf)],
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
) -> Result<JointData, DataError> {
    load_series_files_with(files, joint_names, limits, opts, Parallel::Auto)
}

/// [`load_series_files`] with a choice of [`Parallel`] (the same result for every choice).
pub fn load_series_files_with(
    files: &[(String, PathBuf)],
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
    parallel: Parallel,
) -> Result<JointData, DataError> {
    if files.is_empty() {
        return Err(DataError::Options {
            file: "(no files)".into(),
            message: "no series files given".into(),
        });
    }
    let mut parts = Vec::with_capacity(files.len());
    for (k, (name, path)) in files.iter().enumerate() {
        let file = path.display().to_string();
        check_args(file.clone(), joint_names, limits, opts)?;
        if name.is_empty() {
            return Err(DataError::Options {
                file,
                message: "the series name is empty".into(),
            });
        }
        let mut src = Source::open(path, &file, parallel.window())?;
        let layout = Layout {
            joints: (0..joint_names.len()).collect(),
            series: None,
            xyz: None,
            payload: None,
            target: None,
            pose: None,
            quat: None,
            rpy: None,
            image: None,
            pixel: None,
            width: joint_names.len(),
            names: joint_names
                .iter()
                .enumerate()
                .map(|(i, n)| format!("{} (`{n}`)", i + 1))
                .collect(),
        };
        let mut data = JointData::default();
        if files[..k].iter().any(|(n, _)| n == name) {
            data.warnings.push(format!("`{file}`: series `{name}` is also given by an earlier file; their rows form one series"));
        }
        let ctx = Ctx {
            file,
            joint_names,
            limits,
            opts,
        };
        let rows = Rows {
            ctx: &ctx,
            layout: &layout,
            fixed_series: Some(name),
        };
        rows.load(&mut src, parallel, &mut data)?;
        parts.push(data);
    }
    Ok(concat(parts))
}

/// Concatenate the rows of several loads, in order. Extra columns present in only some parts are
/// dropped with a warning; if only some parts have series labels, the others get empty labels
/// (with a warning).
pub fn concat(parts: Vec<JointData>) -> JointData {
    let mut out = JointData::default();
    if parts.is_empty() {
        return out;
    }
    let common: Vec<String> = parts[0]
        .table
        .columns
        .keys()
        .filter(|k| parts.iter().all(|p| p.table.columns.contains_key(*k)))
        .cloned()
        .collect();
    let common_labels: Vec<String> = (parts[0].table.labels.keys())
        .filter(|k| parts.iter().all(|p| p.table.labels.contains_key(*k)))
        .cloned()
        .collect();
    let mut dropped: Vec<String> = Vec::new();
    for p in &parts {
        for k in p.table.columns.keys().chain(p.table.labels.keys()) {
            if !common.contains(k) && !common_labels.contains(k) && !dropped.contains(k) {
                dropped.push(k.clone());
            }
        }
    }
    let any_series = parts.iter().any(|p| !p.table.series.is_empty());
    let mut unlabelled = Vec::new();
    let mut columns: BTreeMap<String, Vec<f64>> =
        common.iter().map(|k| (k.clone(), Vec::new())).collect();
    for p in parts {
        let JointData { q, table, warnings } = p;
        out.warnings.extend(warnings);
        if any_series {
            if table.series.len() == table.rows && out.table.series.is_empty() {
                out.table.series = table.series;
            } else if table.series.len() == table.rows {
                out.table.series.append(&table.series);
            } else {
                if let Some(o) = table.origin.first() {
                    unlabelled.push(o.to_string());
                }
                out.table.series.push_n("", table.rows);
            }
        }
        for (k, v) in table.labels {
            if common_labels.contains(&k) {
                out.table.labels.entry(k).or_default().append(&v);
            }
        }
        for (k, v) in table.columns {
            match columns.get_mut(&k) {
                Some(c) if c.is_empty() => *c = v,
                Some(c) => c.extend(v),
                None => {}
            }
        }
        // the first part's buffers are moved, not copied (one file of ten million rows)
        if out.q.is_empty() {
            out.q = q;
        } else {
            out.q.append(&q);
        }
        if out.table.origin.is_empty() {
            out.table.origin = table.origin;
        } else {
            out.table.origin.append(&table.origin);
        }
        out.table.rows += table.rows;
    }
    if !dropped.is_empty() {
        out.warnings.push(format!(
            "column(s) {} are not in every file and were dropped",
            list(&dropped)
        ));
    }
    if !unlabelled.is_empty() {
        let mut w = String::from(
            "rows without a series label get an empty label; first rows of such parts:",
        );
        for o in &unlabelled {
            let _ = write!(w, " {o}");
        }
        out.warnings.push(w);
    }
    out.table.columns = columns;
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;
    use std::io::Write;

    fn joints(n: usize) -> Vec<String> {
        (1..=n).map(|i| format!("j{i}")).collect()
    }

    fn file(text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(text.as_bytes()).unwrap();
        f.flush().unwrap();
        f
    }

    fn load(
        text: &str,
        n: usize,
        limits: &[(Option<f64>, Option<f64>)],
        opts: &CsvOptions,
    ) -> Result<JointData, DataError> {
        let f = file(text);
        load_csv(f.path(), &joints(n), limits, opts)
    }

    #[test]
    fn header_any_order_series_and_units() {
        let opts = CsvOptions {
            angle_unit: PI / 180.0,
            length_unit: 1e-3,
            ..Default::default()
        };
        let d = load("# comment\n\nseries, j2 ,j1,x,y,z,payload,note\nA,90,180,1,2,3,1.5,hi\n  \n7,0,-90,4,5,6,0,\n", 2, &[], &opts)
            .unwrap();
        assert_eq!(d.table.rows, 2);
        assert!((d.q[0][0] - PI).abs() < 1e-12 && (d.q[0][1] - PI / 2.0).abs() < 1e-12);
        assert!((d.q[1][0] + PI / 2.0).abs() < 1e-12);
        assert_eq!(d.table.series, vec!["A", "7"]);
        assert_eq!(d.table.origin.get(0).unwrap().line, Some(4));
        assert_eq!(d.table.origin.get(1).unwrap().line, Some(6));
        assert_eq!(d.table.columns["x"], vec![0.001, 0.004]);
        assert_eq!(d.table.columns["payload"], vec![1.5, 0.0]);
        assert_eq!(d.warnings.len(), 1);
        assert!(
            d.warnings[0].contains("`note`") && d.warnings[0].contains(":3:"),
            "{:?}",
            d.warnings
        );
    }

    #[test]
    fn line_numbers_with_crlf_comments_whitespace_and_quotes() {
        let text = "# c\r\n\r\nj1,j2\r\n  # indented comment\r\n   \r\n1,2\r\n\"3\",\"4\"\r\n\r\n# end\r\n5,x\r\n";
        let opts = CsvOptions {
            skip_invalid: true,
            ..Default::default()
        };
        let d = load(text, 2, &[], &opts).unwrap();
        let lines: Vec<Option<u32>> = d.table.origin.iter().map(|o| o.line).collect();
        assert_eq!(lines, vec![Some(6), Some(7)]);
        assert_eq!(d.q[1], vec![3.0, 4.0]);
        assert_eq!(d.warnings.len(), 1);
        assert!(
            d.warnings[0].contains(":10: column `j2`: `x` is not a number"),
            "{:?}",
            d.warnings
        );
    }

    #[test]
    fn no_series_column_gives_empty_series() {
        let d = load("j1\n0.5\n", 1, &[], &CsvOptions::default()).unwrap();
        assert!(d.table.series.is_empty());
        assert!(d.table.columns.is_empty());
        assert!(d.warnings.is_empty());
    }

    #[test]
    fn missing_joint_names_joint_and_columns() {
        let e = load("j1,foo\n1,2\n", 2, &[], &CsvOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(":1:") && e.contains("`j2`") && e.contains("`j1`, `foo`"),
            "{e}"
        );
    }

    #[test]
    fn duplicate_column() {
        let e = load("j1,j1\n1,2\n", 1, &[], &CsvOptions::default()).unwrap_err();
        assert!(
            matches!(e, DataError::DuplicateColumn { ref column, .. } if column == "j1"),
            "{e}"
        );
    }

    #[test]
    fn partial_xyz_is_an_error() {
        let e = load("j1,x,y\n1,2,3\n", 1, &[], &CsvOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing `z`"), "{e}");
    }

    #[test]
    fn bad_values_name_file_line_column() {
        let o = CsvOptions::default();
        let e = load("j1,j2\n1,2\n1,nan\n", 2, &[], &o).unwrap_err();
        assert!(matches!(e, DataError::NonFinite { line: 3, .. }), "{e}");
        assert!(e.to_string().contains(":3: column `j2`"), "{e}");
        let e = load("j1,j2\n1,abc\n", 2, &[], &o).unwrap_err().to_string();
        assert!(e.contains(":2: column `j2`: `abc` is not a number"), "{e}");
        let e = load("j1,j2\n1,inf\n", 2, &[], &o).unwrap_err();
        assert!(matches!(e, DataError::NonFinite { .. }), "{e}");
        let e = load("j1,j2\n1\n", 2, &[], &o).unwrap_err().to_string();
        assert!(e.contains(":2: expected 2 columns, got 1"), "{e}");
        let e = load("j1,j2\n1,\n", 2, &[], &o).unwrap_err();
        assert!(matches!(e, DataError::NotNumeric { .. }), "{e}");
        let e = load("series,j1\n,1\n", 1, &[], &o).unwrap_err();
        assert!(matches!(e, DataError::EmptySeries { line: 2, .. }), "{e}");
    }

    #[test]
    fn limits_in_file_units() {
        let opts = CsvOptions {
            angle_unit: PI / 180.0,
            ..Default::default()
        };
        let lim = [(Some(-PI / 2.0), Some(PI / 2.0))];
        // exactly at the limit passes despite rounding
        assert!(load("j1\n90\n-90\n", 1, &lim, &opts).is_ok());
        let e = load("j1\n0\n95.5\n", 1, &lim, &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(":3: column `j1`: joint `j1` = 95.5 deg is above its upper limit 90 deg"),
            "{e}"
        );
        let e = load("j1\n-100\n", 1, &lim, &opts).unwrap_err().to_string();
        assert!(e.contains("below its lower limit -90 deg"), "{e}");
    }

    #[test]
    fn prismatic_joint_uses_length_unit() {
        let opts = CsvOptions {
            angle_unit: PI / 180.0,
            length_unit: 1e-3,
            prismatic: vec![false, true],
            ..Default::default()
        };
        let lim = [(None, None), (Some(0.0), Some(0.2))];
        let d = load("j1,j2\n180,150\n", 2, &lim, &opts).unwrap();
        assert!((d.q[0][0] - PI).abs() < 1e-12 && (d.q[0][1] - 0.15).abs() < 1e-12);
        let e = load("j1,j2\n0,250\n", 2, &lim, &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("= 250 mm is above its upper limit 200 mm"),
            "{e}"
        );
    }

    #[test]
    fn skip_invalid_records_warnings() {
        let opts = CsvOptions {
            skip_invalid: true,
            ..Default::default()
        };
        let lim = [(Some(-1.0), Some(1.0)), (None, None)];
        let d = load("j1,j2\n0,0\n5,0\nx,1\n0.5,0.5\n1,2,3\n", 2, &lim, &opts).unwrap();
        assert_eq!(d.table.rows, 2);
        assert_eq!(d.warnings.len(), 3);
        for (w, l) in d.warnings.iter().zip([":3:", ":4:", ":6:"]) {
            assert!(w.contains(l) && w.ends_with("row skipped"), "{w}");
        }
        let e = load("j1,j2\nx,1\n", 2, &lim, &opts).unwrap_err();
        assert!(
            matches!(e, DataError::NoValidRows { skipped: 1, .. }),
            "{e}"
        );
        // header errors are never skipped
        assert!(load("j1\n1\n", 2, &lim, &opts).is_err());
    }

    #[test]
    fn empty_and_missing_files() {
        let o = CsvOptions::default();
        for text in ["", "\n\n", "# only\n", "j1\n", "j1\n# c\n\n"] {
            let e = load(text, 1, &[], &o).unwrap_err();
            assert!(matches!(e, DataError::Empty { .. }), "{text:?}: {e}");
        }
        let e = load_csv(Path::new("/nonexistent/dir/x.csv"), &joints(1), &[], &o)
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/dir/x.csv"), "{e}");
    }

    #[test]
    fn bad_options_are_errors() {
        let o = CsvOptions {
            angle_unit: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            load("j1\n1\n", 1, &[], &o),
            Err(DataError::Options { .. })
        ));
        let o = CsvOptions::default();
        assert!(matches!(
            load("j1\n1\n", 1, &[(None, None); 2], &o),
            Err(DataError::Options { .. })
        ));
        assert!(matches!(
            load("j1\n1\n", 0, &[], &o),
            Err(DataError::Options { .. })
        ));
    }

    #[test]
    fn garbage_does_not_panic() {
        let o = CsvOptions {
            skip_invalid: true,
            ..Default::default()
        };
        let inputs: [&[u8]; 6] = [
            b"\xff\xfe\x00j1\n1\n",
            b"j1\n\"unterminated\n",
            b"\"j1\"\n\"1\"\n",
            b",,,\n,,,\n",
            b"j1\r\n1\r\n",
            b"\xEF\xBB\xBFj1\n1\n",
        ];
        for bytes in inputs {
            let mut f = tempfile::NamedTempFile::new().unwrap();
            f.write_all(bytes).unwrap();
            let _ = load_csv(f.path(), &joints(1), &[], &o);
            let _ = load_series_files(&[("s".into(), f.path().to_path_buf())], &joints(1), &[], &o);
        }
        // quoted header and CRLF and BOM are fine
        for bytes in [
            &b"\"j1\"\n\"1\"\n"[..],
            b"j1\r\n1\r\n",
            b"\xEF\xBB\xBFj1\n1\n",
        ] {
            let mut f = tempfile::NamedTempFile::new().unwrap();
            f.write_all(bytes).unwrap();
            let d = load_csv(f.path(), &joints(1), &[], &CsvOptions::default()).unwrap();
            assert_eq!(d.q, vec![vec![1.0]]);
        }
    }

    #[test]
    fn series_files_and_concat() {
        let a = file("0.1,0.2\n# c\n0.3,0.4\n");
        let b = file("\n1,2\n");
        let files = vec![
            ("a".to_string(), a.path().to_path_buf()),
            ("b".to_string(), b.path().to_path_buf()),
        ];
        let d = load_series_files(&files, &joints(2), &[], &CsvOptions::default()).unwrap();
        assert_eq!(d.table.rows, 3);
        assert_eq!(d.table.series, vec!["a", "a", "b"]);
        let o = d.table.origin.to_strings();
        assert!(o[1].ends_with(":3") && o[2].ends_with(":2"));
        assert_eq!(d.table.groups().len(), 2);
        let e = load_series_files(
            &[("a".into(), a.path().to_path_buf())],
            &joints(3),
            &[],
            &CsvOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(":1: expected 3 columns, got 2"), "{e}");
        let e = load_series_files(
            &[("a".into(), a.path().to_path_buf())],
            &joints(2),
            &[(None, Some(0.25)), (None, None)],
            &CsvOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains(
                ":3: column 1 (`j1`): joint `j1` = 0.3 rad is above its upper limit 0.25 rad"
            ),
            "{e}"
        );
    }

    /// A record visitor as the scanners take it.
    type Visit<'v> = &'v mut dyn FnMut(u64, &Fields<'_>) -> Result<bool, DataError>;

    /// A scanner under test ([`scan_lines`] or [`scan_csv`] on a complete text).
    type Scanner = fn(&[u8], u64, &str, Visit<'_>) -> Result<(usize, u64), DataError>;

    /// Every record a scanner visits: line and fields, or the error, as text.
    fn visited(
        scanner: Scanner,
        bytes: &[u8],
        stop_after: usize,
    ) -> (Vec<String>, Option<(usize, u64)>) {
        let mut out = Vec::new();
        let r = scanner(bytes, 5, "f", &mut |line, rec| {
            let fields: Vec<&str> = (0..rec.len()).map(|i| rec.get(i)).collect();
            out.push(format!("{line}: {fields:?}"));
            Ok(out.len() < stop_after)
        });
        match r {
            Ok(end) => (out, Some(end)),
            Err(e) => {
                out.push(e.to_string());
                (out, None)
            }
        }
    }

    #[test]
    fn fast_splitter_equals_csv_reader() {
        fn lines(
            b: &[u8],
            l: u64,
            f: &str,
            v: &mut dyn FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
        ) -> Result<(usize, u64), DataError> {
            scan_lines(b, l, f, v)
        }
        fn reader(
            b: &[u8],
            l: u64,
            f: &str,
            v: &mut dyn FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
        ) -> Result<(usize, u64), DataError> {
            scan_csv(b, l, f, true, v)
        }
        // pieces of lines: everything the splitter has to agree with the reader on
        let pieces: [&[u8]; 16] = [
            b"1.5",
            b"-2e3",
            b"abc",
            b",",
            b",",
            b" ",
            b"\t",
            b"#",
            b"\n",
            b"\n",
            b"\r\n",
            b"\xC3\xA9",
            b"\xC3",
            b"\xA9",
            b"\xFF",
            b"x y",
        ];
        let mut s: u64 = 0x2545_F491_4F6C_DD1D;
        let mut checked = 0;
        for case in 0..20_000 {
            let mut text = Vec::new();
            for _ in 0..(case % 40) {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                text.extend_from_slice(pieces[(s % pieces.len() as u64) as usize]);
            }
            assert!(plain(&text));
            let stop = (s % 5) as usize + 1;
            let (a, ea) = visited(lines, &text, usize::MAX);
            let (b, eb) = visited(reader, &text, usize::MAX);
            assert_eq!(a, b, "{:?}", String::from_utf8_lossy(&text));
            // the line ends of both agree (the reader's may stop at a `\r` of `\r\n`)
            if let (Some(ea), Some(eb)) = (ea, eb) {
                assert_eq!(ea.1, eb.1, "{:?}", String::from_utf8_lossy(&text));
            }
            // a header read by the reader, the rest by the splitter from where the reader
            // stopped (as `load_csv` does): the same as the reader alone, errors included
            let (head, end) = visited(reader, &text, stop);
            if let Some((p, l)) = end {
                let shift = |r: String| -> String {
                    let (pre, rest) = r.strip_prefix("f:").map_or(("", r.as_str()), |x| ("f:", x));
                    match rest.split_once(':') {
                        Some((n, f)) if n.parse::<u64>().is_ok() => {
                            format!("{pre}{}:{f}", n.parse::<u64>().unwrap_or(0) + l - 5)
                        }
                        _ => r.clone(),
                    }
                };
                let mut joined = head;
                joined.extend(
                    visited(lines, &text[p..], usize::MAX)
                        .0
                        .into_iter()
                        .map(shift),
                );
                assert_eq!(joined, b, "{:?}", String::from_utf8_lossy(&text));
                checked += 1;
            }
        }
        assert!(checked > 1000, "{checked}");
        // not plain: quotes, a lone CR
        assert!(!plain(b"a,\"b\"\n") && !plain(b"a\rb\n") && !plain(b"a\r"));
        assert!(plain(b"a\r\nb\n"));
    }

    /// The `csv` reader over windows of `bytes` as the loaders drive it: a window of `step`
    /// more bytes each time, the scan resumed where the previous one stopped.
    fn visited_in_windows(bytes: &[u8], step: usize) -> Vec<String> {
        let mut out = Vec::new();
        let (mut at, mut line, mut end) = (0, 5, 0);
        loop {
            end = (end + step).min(bytes.len());
            let complete = end == bytes.len();
            let r = scan_csv(&bytes[at..end], line, "f", complete, |line, rec| {
                let fields: Vec<&str> = (0..rec.len()).map(|i| rec.get(i)).collect();
                out.push(format!("{line}: {fields:?}"));
                Ok(true)
            });
            match r {
                Ok((e, l)) => {
                    at += e;
                    line = l;
                }
                Err(e) => {
                    out.push(e.to_string());
                    return out;
                }
            }
            if complete {
                return out;
            }
        }
    }

    #[test]
    fn windowed_reader_equals_whole_reader() {
        fn reader(
            b: &[u8],
            l: u64,
            f: &str,
            v: &mut dyn FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
        ) -> Result<(usize, u64), DataError> {
            scan_csv(b, l, f, true, v)
        }
        // quotes (also doubled, also in comments), lone CR, CRLF: what only the reader parses
        let pieces: [&[u8]; 18] = [
            b"1.5",
            b"-2e3",
            b"abc",
            b",",
            b",",
            b" ",
            b"#",
            b"\n",
            b"\n",
            b"\r\n",
            b"\r",
            b"\"",
            b"\"",
            b"\"\"",
            b"\"a,\nb\"",
            b"\xC3\xA9",
            b"\xFF",
            b"# q\"\n",
        ];
        let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
        for case in 0..20_000 {
            let mut text = Vec::new();
            for _ in 0..(case % 50) {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                text.extend_from_slice(pieces[(s % pieces.len() as u64) as usize]);
            }
            let (whole, _) = visited(reader, &text, usize::MAX);
            let step = 1 + (s >> 40) as usize % 9;
            assert_eq!(
                visited_in_windows(&text, step),
                whole,
                "step {step}: {:?}",
                String::from_utf8_lossy(&text)
            );
        }
    }

    #[test]
    fn concat_mixed_parts_warns() {
        let with = load("series,j1,payload\ns,1,2\n", 1, &[], &CsvOptions::default()).unwrap();
        let without = load("j1\n3\n", 1, &[], &CsvOptions::default()).unwrap();
        let d = concat(vec![with, without]);
        assert_eq!(d.table.rows, 2);
        assert_eq!(d.table.series, vec!["s", ""]);
        assert!(d.table.columns.is_empty());
        assert_eq!(d.warnings.len(), 2, "{:?}", d.warnings);
        assert_eq!(concat(Vec::new()), JointData::default());
    }
}
