//! Joint data from CSV files.
//!
//! Two layouts (see the design's "Data files"):
//! - [`load_csv`]: a CSV with a header, one column per joint named by the model's joint names in
//!   any order, an optional `series` column (any label), optional `x`, `y`, `z` (lengths) and
//!   `payload` (kg) columns; other columns are ignored with a warning.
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
    pub q: crate::data::JointRows,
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Parallel {
    /// The data rows of a file of at least [`PARALLEL_MIN_BYTES`] without a quote character
    /// (`"`) are cut at line ends into chunks of about [`CHUNK_BYTES`], parsed in parallel
    /// (rayon, so `RAYON_NUM_THREADS` is honoured) and joined in file order; other files are
    /// parsed sequentially.
    #[default]
    Auto,
    /// One sequential parse of the whole file.
    Never,
    /// Chunks of about this many bytes (each ends at a line end, so at least one line each)
    /// whatever the file's size: for tests and benches. Still sequential when the data rows hold
    /// a quote character.
    ChunkBytes(usize),
}

/// Data rows of at least this many bytes are parsed in parallel by [`Parallel::Auto`] (about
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

/// Visit the significant records of `bytes`, a part of `file` that starts at the start of a
/// record on line `line0`: comment lines (`#`, also indented) and blank lines are skipped, every
/// field of a visited record is valid UTF-8 (else a [`DataError::Format`] naming the line and
/// the column). `visit(line, fields)` returns `false` to stop. Returns the byte offset (in
/// `bytes`) and the line just past the last record read.
///
/// Text without a quote character whose every `\r` ends a line (`\r\n`) goes through a line
/// splitter (the records of the `csv` reader's grammar are then exactly the lines cut at
/// commas; `tests::fast_splitter_equals_csv_reader` checks it on random text), other text
/// through the `csv` reader.
fn scan(
    bytes: &[u8],
    line0: u64,
    file: &str,
    visit: impl FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
) -> Result<(usize, u64), DataError> {
    if plain(bytes) {
        scan_lines(bytes, line0, file, visit)
    } else {
        scan_csv(bytes, line0, file, visit)
    }
}

/// True if `bytes` has no quote character and every `\r` is followed by `\n`.
fn plain(bytes: &[u8]) -> bool {
    memchr::memchr(b'"', bytes).is_none()
        && memchr::memchr_iter(b'\r', bytes).all(|i| bytes.get(i + 1) == Some(&b'\n'))
}

/// [`scan`] of [`plain`] text: every line (cut at `\n`, without its `\r`) that is not empty and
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

/// [`scan`] with the `csv` reader (quotes, lone `\r` line ends).
fn scan_csv(
    bytes: &[u8],
    line0: u64,
    file: &str,
    mut visit: impl FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
) -> Result<(usize, u64), DataError> {
    let mut reader = reader(bytes);
    let mut rec = ::csv::ByteRecord::new();
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    // lines of the reader (counted from 1) to lines of the file
    let shift = |l: u64| l.saturating_add(line0).saturating_sub(1);
    loop {
        match reader.read_byte_record(&mut rec) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let line = e.position().map(|p| shift(p.line())).unwrap_or(0);
                return Err(DataError::Format {
                    file: file.to_string(),
                    line,
                    column: "-".into(),
                    message: e.to_string(),
                });
            }
        }
        // The reader's position is where the previous record ended, before any skipped comment
        // or blank lines: move on to the line where this record starts.
        let line = rec
            .position()
            .map(|p| shift(start_line(bytes, p.byte(), p.line())))
            .unwrap_or(0);
        let text = rec.as_slice();
        ranges.clear();
        ranges.extend((0..rec.len()).filter_map(|i| rec.range(i)).map(|r| trimmed(text, r.start, r.end)));
        if let Some(fields) = significant(text, &ranges, line, file)?
            && !visit(line, &fields)?
        {
            break;
        }
    }
    let p = reader.position();
    Ok((
        usize::try_from(p.byte()).unwrap_or(bytes.len()),
        shift(p.line()),
    ))
}

/// The line at which a record starts, given where the previous one ended: skip the empty lines
/// and `#` comment lines the CSV reader skips.
fn start_line(bytes: &[u8], byte: u64, mut line: u64) -> u64 {
    let mut at = usize::try_from(byte).unwrap_or(usize::MAX);
    while let Some(&first) = bytes.get(at) {
        if !matches!(first, b'\n' | b'\r' | b'#') {
            break;
        }
        match bytes[at..].iter().position(|&b| b == b'\n') {
            Some(i) => {
                at += i + 1;
                line += 1;
            }
            None => break,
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
            crate::input::shorten(text),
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
        let xyz = match layout.xyz {
            Some(cols) => {
                let mut p = [0.0; 3];
                for (k, &c) in cols.iter().enumerate() {
                    p[k] = number(ctx, rec, line, layout, c)? * ctx.opts.length_unit;
                }
                Some(p)
            }
            None => None,
        };
        let payload = layout
            .payload
            .map(|c| number(ctx, rec, line, layout, c))
            .transpose()?;
        Ok(Extra {
            series,
            xyz,
            payload,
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

/// The rows of one chunk of a file's data rows.
#[derive(Default)]
struct Part {
    q: crate::data::JointRows,
    origin: kincal_plugin_sdk::Origins,
    series: kincal_plugin_sdk::Series,
    xyz: [Vec<f64>; 3],
    payload: Vec<f64>,
    warnings: Vec<String>,
    /// Significant records seen (parsed or skipped).
    records: usize,
    skipped: usize,
}

/// Parse the data records of `bytes` (a chunk starting at a record start on line `line0`),
/// honouring `skip_invalid`. The error is the first fatal one of the chunk.
fn parse_chunk(
    ctx: &Ctx<'_>,
    layout: &Layout,
    fixed_series: Option<&str>,
    bytes: &[u8],
    line0: u64,
) -> Result<Part, DataError> {
    let mut part = Part::default();
    let mut q = Vec::with_capacity(layout.joints.len());
    scan(bytes, line0, &ctx.file, |line, rec| {
        part.records += 1;
        q.clear();
        match parse_row(ctx, rec, line, layout, &mut q) {
            Ok(row) => {
                part.q.push(&q);
                part.origin.push_line(&ctx.file, line);
                if let Some(s) = fixed_series.or(row.series) {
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
            }
            Err(e) if ctx.opts.skip_invalid && e.is_row_error() => {
                part.skipped += 1;
                part.warnings.push(format!("{e}; row skipped"));
            }
            Err(e) => return Err(e),
        }
        Ok(true)
    })?;
    Ok(part)
}

/// Where a file's data rows start: byte offset and line.
#[derive(Clone, Copy)]
struct Body {
    start: usize,
    line: u64,
}

/// The chunks of `bytes[body.start..]` for `parallel`: `(start, end)` byte ranges, each but the
/// last ending just after a `\n`, so that each starts at a record start (the file has no quote
/// character in them, see [`parse_rows`]).
fn chunks(bytes: &[u8], body: Body, parallel: Parallel) -> Vec<(usize, usize)> {
    let data = &bytes[body.start.min(bytes.len())..];
    let target = match parallel {
        Parallel::Never => return vec![(body.start, bytes.len())],
        Parallel::Auto if data.len() < PARALLEL_MIN_BYTES => {
            return vec![(body.start, bytes.len())];
        }
        Parallel::Auto => CHUNK_BYTES,
        Parallel::ChunkBytes(n) => n.max(1),
    };
    if data.contains(&b'"') {
        // a quoted field may hold a line end: only the sequential reader knows
        return vec![(body.start, bytes.len())];
    }
    let mut out = Vec::new();
    let mut a = body.start.min(bytes.len());
    while a < bytes.len() {
        let from = a.saturating_add(target - 1).min(bytes.len());
        let b = bytes[from..]
            .iter()
            .position(|&c| c == b'\n')
            .map_or(bytes.len(), |i| from + i + 1);
        out.push((a, b));
        a = b;
    }
    if out.is_empty() {
        out.push((a, bytes.len()));
    }
    out
}

/// Parse all data records of one file (`bytes[body.start..]`) into `data`, honouring
/// `skip_invalid`: chunks as [`chunks`] cuts them, in parallel, joined in file order; the error
/// is the first one in file order (a later chunk's rows are parsed but dropped).
fn parse_rows(
    ctx: &Ctx<'_>,
    bytes: &[u8],
    body: Body,
    layout: &Layout,
    fixed_series: Option<&str>,
    parallel: Parallel,
    data: &mut JointData,
) -> Result<(), DataError> {
    use rayon::prelude::*;
    let ranges = chunks(bytes, body, parallel);
    let parts: Vec<Result<Part, DataError>> = if ranges.len() == 1 {
        let (a, b) = ranges[0];
        vec![parse_chunk(ctx, layout, fixed_series, &bytes[a..b], body.line)]
    } else {
        // the line each chunk starts on: newlines before it, counted in parallel
        let newlines: Vec<u64> = ranges
            .par_iter()
            .map(|&(a, b)| bytes[a..b].iter().filter(|&&c| c == b'\n').count() as u64)
            .collect();
        let mut lines = Vec::with_capacity(ranges.len());
        let mut line = body.line;
        for n in newlines {
            lines.push(line);
            line = line.saturating_add(n);
        }
        ranges
            .par_iter()
            .zip(lines)
            .map(|(&(a, b), line)| parse_chunk(ctx, layout, fixed_series, &bytes[a..b], line))
            .collect()
    };
    let mut records = 0;
    let mut skipped = 0;
    let mut q = crate::data::JointRows::default();
    let mut xyz: [Vec<f64>; 3] = Default::default();
    let mut payload = Vec::new();
    for part in parts {
        let part = part?;
        records += part.records;
        skipped += part.skipped;
        data.warnings.extend(part.warnings);
        q.append(&part.q);
        data.table.origin.append(&part.origin);
        data.table.series.append(&part.series);
        for k in 0..3 {
            xyz[k].extend_from_slice(&part.xyz[k]);
        }
        payload.extend_from_slice(&part.payload);
    }
    if records == 0 {
        return Err(DataError::Empty {
            file: ctx.file.clone(),
        });
    }
    if skipped == records {
        return Err(DataError::NoValidRows {
            file: ctx.file.clone(),
            skipped,
        });
    }
    data.q = q;
    data.table.rows = data.q.len();
    if layout.xyz.is_some() {
        for (name, v) in ["x", "y", "z"].into_iter().zip(xyz) {
            data.table.columns.insert(name.to_string(), v);
        }
    }
    if layout.payload.is_some() {
        data.table.columns.insert("payload".to_string(), payload);
    }
    Ok(())
}

/// Read a file, without a UTF-8 byte order mark: the bytes and where they start.
fn read_file(path: &Path, file: &str) -> Result<(Vec<u8>, usize), DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        file: file.to_string(),
        source,
    })?;
    let start = if bytes.starts_with(b"\xEF\xBB\xBF") {
        3
    } else {
        0
    };
    Ok((bytes, start))
}

/// Load a CSV file with a header: one column per joint, named by the model's joint names in any
/// order; an optional `series` column (any label, text or number); optional numeric `x`, `y`, `z`
/// (lengths, converted with `length_unit`; all three or none) and `payload` (kg, unchanged)
/// columns, which land in [`Table::columns`]. Other columns are ignored and listed in a warning.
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
    let (bytes, bom) = read_file(path, &file)?;
    let mut header_line = 0;
    let mut names: Option<Vec<String>> = None;
    // the header with the reader of any CSV: it reads no further
    let (end, body_line) = scan_csv(&bytes[bom..], 1, &file, |line, rec| {
        header_line = line;
        names = Some((0..rec.len()).map(|i| rec.get(i).to_string()).collect());
        Ok(false)
    })?;
    let Some(names) = names else {
        return Err(DataError::Empty { file });
    };
    let body = Body {
        start: bom + end,
        line: body_line,
    };
    let find = |want: &str| -> Result<Option<usize>, DataError> {
        let mut hits = names
            .iter()
            .enumerate()
            .filter(|(_, n)| *n == want)
            .map(|(i, _)| i);
        let first = hits.next();
        if hits.next().is_some() {
            return Err(DataError::DuplicateColumn {
                file: file.clone(),
                line: header_line,
                column: want.to_string(),
            });
        }
        Ok(first)
    };
    let mut joints = Vec::with_capacity(joint_names.len());
    for joint in joint_names {
        match find(joint)? {
            Some(i) => joints.push(i),
            None => {
                return Err(DataError::MissingJoint {
                    file: file.clone(),
                    line: header_line,
                    joint: joint.clone(),
                    columns: names.clone(),
                });
            }
        }
    }
    let series = find("series")?;
    let x = [find("x")?, find("y")?, find("z")?];
    let xyz = match x {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        [None, None, None] => None,
        _ => {
            let missing: Vec<String> = ["x", "y", "z"]
                .iter()
                .zip(x)
                .filter(|(_, i)| i.is_none())
                .map(|(n, _)| n.to_string())
                .collect();
            return Err(DataError::Header {
                file,
                line: header_line,
                message: format!(
                    "columns `x`, `y`, `z` go together; missing {}",
                    list(&missing)
                ),
            });
        }
    };
    let payload = find("payload")?;
    let mut used: Vec<usize> = joints.clone();
    used.extend(series);
    used.extend(xyz.into_iter().flatten());
    used.extend(payload);
    let ignored: Vec<String> = names
        .iter()
        .enumerate()
        .filter(|(i, _)| !used.contains(i))
        .map(|(i, n)| {
            if n.is_empty() {
                format!("(unnamed column {})", i + 1)
            } else {
                n.clone()
            }
        })
        .collect();
    let mut data = JointData::default();
    if !ignored.is_empty() {
        data.warnings.push(format!(
            "{file}:{}: ignoring column(s) {} (neither a joint of the model nor series, x, y, z, payload)",
            header_line,
            list(&ignored)
        ));
    }
    let shown: Vec<String> = names
        .iter()
        .enumerate()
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
        width: names.len(),
        names: shown,
    };
    let ctx = Ctx {
        file: file.clone(),
        joint_names,
        limits,
        opts,
    };
    parse_rows(&ctx, &bytes, body, &layout, None, parallel, &mut data)?;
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
        let (bytes, bom) = read_file(path, &file)?;
        let body = Body {
            start: bom,
            line: 1,
        };
        let layout = Layout {
            joints: (0..joint_names.len()).collect(),
            series: None,
            xyz: None,
            payload: None,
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
        parse_rows(&ctx, &bytes, body, &layout, Some(name), parallel, &mut data)?;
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
    let mut dropped: Vec<String> = Vec::new();
    for p in &parts {
        for k in p.table.columns.keys() {
            if !common.contains(k) && !dropped.contains(k) {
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
            if table.series.len() == table.rows {
                out.table.series.append(&table.series);
            } else {
                if let Some(o) = table.origin.first() {
                    unlabelled.push(o.to_string());
                }
                out.table.series.push_n("", table.rows);
            }
        }
        for (k, v) in table.columns {
            if let Some(c) = columns.get_mut(&k) {
                c.extend(v);
            }
        }
        out.q.append(&q);
        out.table.origin.append(&table.origin);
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

    /// Every record [`scan`] visits: line and fields, or the error, as text.
    fn visited(
        scanner: fn(
            &[u8],
            u64,
            &str,
            &mut dyn FnMut(u64, &Fields<'_>) -> Result<bool, DataError>,
        ) -> Result<(usize, u64), DataError>,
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
            scan_csv(b, l, f, v)
        }
        // pieces of lines: everything the splitter has to agree with the reader on
        let pieces: [&[u8]; 16] = [
            b"1.5", b"-2e3", b"abc", b",", b",", b" ", b"\t", b"#", b"\n", b"\n", b"\r\n",
            b"\xC3\xA9", b"\xC3", b"\xA9", b"\xFF", b"x y",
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
                joined.extend(visited(lines, &text[p..], usize::MAX).0.into_iter().map(shift));
                assert_eq!(joined, b, "{:?}", String::from_utf8_lossy(&text));
                checked += 1;
            }
        }
        assert!(checked > 1000, "{checked}");
        // not plain: quotes, a lone CR
        assert!(!plain(b"a,\"b\"\n") && !plain(b"a\rb\n") && !plain(b"a\r"));
        assert!(plain(b"a\r\nb\n"));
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
