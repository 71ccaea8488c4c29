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

/// One record of a file: its line and its trimmed fields.
struct Record {
    line: u64,
    /// The fields, concatenated (one allocation per record, not per field).
    text: String,
    /// End of each field in `text`.
    ends: Vec<usize>,
}

impl Record {
    fn len(&self) -> usize {
        self.ends.len()
    }
    fn field(&self, i: usize) -> &str {
        let start = if i == 0 { 0 } else { self.ends[i - 1] };
        &self.text[start..self.ends[i]]
    }
}

/// Read the significant records of a file: comments (`#`, also indented) and blank lines are
/// skipped, fields are trimmed.
fn read_records(path: &Path, file: &str) -> Result<Vec<Record>, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        file: file.to_string(),
        source,
    })?;
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&bytes);
    let mut reader = ::csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(::csv::Trim::All)
        .from_reader(bytes);
    let mut out = Vec::new();
    let mut record = ::csv::ByteRecord::new();
    loop {
        match reader.read_byte_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let line = e.position().map(|p| p.line()).unwrap_or(0);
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
        let line = record
            .position()
            .map(|p| start_line(bytes, p.byte(), p.line()))
            .unwrap_or(0);
        if record.iter().all(|f| f.is_empty()) || record.get(0).is_some_and(|f| f.starts_with(b"#"))
        {
            continue;
        }
        let mut text = String::with_capacity(record.as_slice().len());
        let mut ends = Vec::with_capacity(record.len());
        for (i, f) in record.iter().enumerate() {
            match std::str::from_utf8(f) {
                Ok(s) => {
                    text.push_str(s);
                    ends.push(text.len());
                }
                Err(_) => {
                    return Err(DataError::Format {
                        file: file.to_string(),
                        line,
                        column: (i + 1).to_string(),
                        message: "the text is not valid UTF-8".into(),
                    });
                }
            }
        }
        out.push(Record { line, text, ends });
    }
    Ok(out)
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

/// A parsed row.
struct Row {
    q: Vec<f64>,
    series: Option<String>,
    xyz: Option<[f64; 3]>,
    payload: Option<f64>,
}

fn number(ctx: &Ctx<'_>, rec: &Record, layout: &Layout, col: usize) -> Result<f64, DataError> {
    let text = rec.field(col);
    let err_ctx = || {
        (
            ctx.file.clone(),
            rec.line,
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

fn parse_row(ctx: &Ctx<'_>, rec: &Record, layout: &Layout) -> Result<Row, DataError> {
    if rec.len() != layout.width {
        return Err(DataError::ColumnCount {
            file: ctx.file.clone(),
            line: rec.line,
            expected: layout.width,
            got: rec.len(),
        });
    }
    let mut q = Vec::with_capacity(layout.joints.len());
    for (j, &col) in layout.joints.iter().enumerate() {
        let raw = number(ctx, rec, layout, col)?;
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
                    line: rec.line,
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
    let series = match layout.series {
        Some(col) if rec.field(col).is_empty() => {
            return Err(DataError::EmptySeries {
                file: ctx.file.clone(),
                line: rec.line,
            });
        }
        Some(col) => Some(rec.field(col).to_string()),
        None => None,
    };
    let xyz = match layout.xyz {
        Some(cols) => {
            let mut p = [0.0; 3];
            for (k, &c) in cols.iter().enumerate() {
                p[k] = number(ctx, rec, layout, c)? * ctx.opts.length_unit;
            }
            Some(p)
        }
        None => None,
    };
    let payload = layout
        .payload
        .map(|c| number(ctx, rec, layout, c))
        .transpose()?;
    Ok(Row {
        q,
        series,
        xyz,
        payload,
    })
}

/// Parse all data records of one file into `data`, honouring `skip_invalid`.
fn parse_rows(
    ctx: &Ctx<'_>,
    records: &[Record],
    layout: &Layout,
    fixed_series: Option<&str>,
    data: &mut JointData,
) -> Result<(), DataError> {
    if records.is_empty() {
        return Err(DataError::Empty {
            file: ctx.file.clone(),
        });
    }
    let mut skipped = 0;
    let mut xyz: [Vec<f64>; 3] = Default::default();
    let mut payload = Vec::new();
    for rec in records {
        match parse_row(ctx, rec, layout) {
            Ok(row) => {
                data.q.push(&row.q);
                data.table.origin.push_line(&ctx.file, rec.line);
                if let Some(s) = fixed_series {
                    data.table.series.push(s);
                } else if let Some(s) = row.series {
                    data.table.series.push(&s);
                }
                if let Some(p) = row.xyz {
                    for k in 0..3 {
                        xyz[k].push(p[k]);
                    }
                }
                if let Some(m) = row.payload {
                    payload.push(m);
                }
            }
            Err(e) if ctx.opts.skip_invalid && e.is_row_error() => {
                skipped += 1;
                data.warnings.push(format!("{e}; row skipped"));
            }
            Err(e) => return Err(e),
        }
    }
    if skipped == records.len() {
        return Err(DataError::NoValidRows {
            file: ctx.file.clone(),
            skipped,
        });
    }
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

/// Load a CSV file with a header: one column per joint, named by the model's joint names in any
/// order; an optional `series` column (any label, text or number); optional numeric `x`, `y`, `z`
/// (lengths, converted with `length_unit`; all three or none) and `payload` (kg, unchanged)
/// columns, which land in [`Table::columns`]. Other columns are ignored and listed in a warning.
///
/// `limits` are the joints' `(lower, upper)` limits in SI, in model order (or empty for none).
/// A value outside its limit is an error naming the file, the line, the joint, the value and the
/// limit in the file's units (or, with `skip_invalid`, a skipped row and a warning).
pub fn load_csv(
    path: &Path,
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
) -> Result<JointData, DataError> {
    let file = path.display().to_string();
    check_args(file.clone(), joint_names, limits, opts)?;
    let records = read_records(path, &file)?;
    let Some((header, rows)) = records.split_first() else {
        return Err(DataError::Empty { file });
    };
    let names: Vec<String> = (0..header.len())
        .map(|i| header.field(i).to_string())
        .collect();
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
                line: header.line,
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
                    line: header.line,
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
                line: header.line,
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
            header.line,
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
    parse_rows(&ctx, rows, &layout, None, &mut data)?;
    Ok(data)
}

/// Load headerless per-series files (the MUKCa layout): each file is one series, named by the
/// given name; each row holds exactly `joint_names.len()` numeric columns in model joint order.
/// Units, limits and `skip_invalid` as for [`load_csv`].
pub fn load_series_files(
    files: &[(String, PathBuf)],
    joint_names: &[String],
    limits: &[(Option<f64>, Option<f64>)],
    opts: &CsvOptions,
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
        let records = read_records(path, &file)?;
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
        parse_rows(&ctx, &records, &layout, Some(name), &mut data)?;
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
