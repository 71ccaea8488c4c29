//! From the rows of a tracker table to its residual points ([`Sightings`]): the targets of
//! the `target` label column, the repeated shots of the `pose` label column averaged into one
//! point each, and their scatter.

use std::collections::HashMap;

use kincal_plugin_sdk::{PluginError, Scatter, Series, Table};
use nalgebra::Vector3;

/// Distinct poses a target must be seen in (its offset has 3 unknowns beside the frame).
pub const MIN_POSES: usize = 3;

/// The residual points of a tracker measurement: one per target sighting at one pose, the
/// mean of the repeated shots of that target at that pose.
///
/// Points are ordered by target (in order of first appearance), then by their first row, so
/// each target's residuals are one contiguous range. Without a `target` column every point
/// is of the one target (`targets` empty); without a `pose` column every row is a point.
#[derive(Debug, Clone, PartialEq)]
pub struct Sightings {
    /// Measured point of every residual point (tracker frame, m): the mean of its shots.
    pub measured: Vec<Vector3<f64>>,
    /// The data row whose pose a point uses (its first shot).
    pub rows: Vec<usize>,
    /// The target of every point (an index into `targets`; 0 without targets).
    pub target: Vec<usize>,
    /// The target labels in order of first appearance (empty: single-target mode).
    pub targets: Vec<String>,
    /// Where each target is first seen (`file:line`), for messages.
    pub first_seen: Vec<String>,
    /// The scatter of the repeated shots in metres, when some point averages several.
    pub scatter: Option<Scatter>,
}

/// `file:line` of row `r` (or its 1-based number when the table has no origins).
pub fn origin_of(table: &Table, r: usize) -> String {
    table
        .origin
        .get(r)
        .map_or_else(|| format!("row {}", r + 1), |o| o.to_string())
}

/// Whether `s` can be a segment of a parameter name (`[A-Za-z0-9_-]+`).
pub fn valid_segment(s: &str) -> bool {
    !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// The label column `name` of `table`, checked to have one label per row.
fn labels<'a>(table: &'a Table, name: &str) -> Result<Option<&'a Series>, PluginError> {
    match table.label(name) {
        Some(s) if s.len() != table.rows => Err(PluginError::Data(format!(
            "the `{name}` column has {} labels for {} rows",
            s.len(),
            table.rows
        ))),
        other => Ok(other),
    }
}

/// The targets of the rows ([`targets_of`]).
#[derive(Default)]
struct RowTargets {
    /// Per row the index of its target.
    of_row: Vec<usize>,
    /// The labels in order of first appearance.
    labels: Vec<String>,
    /// The row each label is first seen in.
    first: Vec<usize>,
}

/// The targets of the rows; a label that cannot be a parameter name is an error naming its
/// row.
fn targets_of(table: &Table, s: &Series) -> Result<RowTargets, PluginError> {
    let idx = s.label_indices();
    let mut first = vec![usize::MAX; s.labels().len()];
    for (r, &l) in idx.iter().enumerate() {
        let l = l as usize;
        if first[l] == usize::MAX {
            first[l] = r;
            let name = &s.labels()[l];
            if !valid_segment(name) {
                return Err(PluginError::Data(format!(
                    "{}: target label `{name}` is not usable in a parameter name (letters, \
                     digits, `_` and `-` only)",
                    origin_of(table, r)
                )));
            }
        }
    }
    Ok(RowTargets {
        of_row: idx.iter().map(|&l| l as usize).collect(),
        labels: s.labels().to_vec(),
        first,
    })
}

/// Per row, the index of its residual point (in order of first appearance), and the number
/// of points: rows of one pose label and one target share a point.
fn points_of_rows(
    table: &Table,
    pose: Option<&Series>,
    target: &[usize],
) -> Result<(Vec<usize>, usize), PluginError> {
    let Some(pose) = pose else {
        return Ok(((0..table.rows).collect(), table.rows));
    };
    let mut key: HashMap<(u32, usize), usize> = HashMap::new();
    let mut point = Vec::with_capacity(table.rows);
    for (r, &p) in pose.label_indices().iter().enumerate() {
        if pose.labels()[p as usize].is_empty() {
            return Err(PluginError::Data(format!(
                "{}: the `pose` label is empty",
                origin_of(table, r)
            )));
        }
        let j = target.get(r).copied().unwrap_or(0);
        let n = key.len();
        point.push(*key.entry((p, j)).or_insert(n));
    }
    Ok((point, key.len()))
}

/// The pooled scatter of the shots about their points' means (metres), from the per-row
/// point and the means; `None` when no point has more than one shot.
fn scatter(
    xyz: [&[f64]; 3],
    point: &[usize],
    mean: &[Vector3<f64>],
    count: &[usize],
) -> Option<Scatter> {
    let shots = point.len();
    let points = mean.len();
    let averaged = count.iter().filter(|&&n| n > 1).count();
    if averaged == 0 {
        return None;
    }
    let mut ss = 0.0;
    for (r, &i) in point.iter().enumerate() {
        let m = Vector3::new(xyz[0][r], xyz[1][r], xyz[2][r]);
        ss += (m - mean[i]).norm_squared();
    }
    let dof = 3 * (shots - points);
    let shot_sigma = (ss / dof as f64).sqrt();
    // an averaged point of n shots has sigma shot_sigma / sqrt(n): RMS over the points
    let inv_n = count.iter().map(|&n| 1.0 / n as f64).sum::<f64>() / points as f64;
    Some(Scatter {
        sigma: shot_sigma * inv_n.sqrt(),
        shot_sigma,
        dof,
        averaged,
        shots,
    })
}

/// The residual points of `table` (columns `x, y, z`; labels `target` and `pose` optional).
///
/// Errors (naming the file and line): a non-finite coordinate, a target label that cannot be
/// a parameter-name segment, an empty `pose` label, a target seen in fewer than
/// [`MIN_POSES`] distinct poses.
pub fn sightings(table: &Table) -> Result<Sightings, PluginError> {
    let xyz = [table.column("x")?, table.column("y")?, table.column("z")?];
    for (c, v) in ["x", "y", "z"].iter().zip(xyz) {
        if v.len() != table.rows {
            return Err(PluginError::Data(format!(
                "column `{c}` has {} values for {} rows",
                v.len(),
                table.rows
            )));
        }
        if let Some(r) = v.iter().position(|x| !x.is_finite()) {
            return Err(PluginError::Data(format!(
                "{}: `{c}` is not a finite number",
                origin_of(table, r)
            )));
        }
    }
    let RowTargets {
        of_row: row_target,
        labels: targets,
        first,
    } = match labels(table, "target")? {
        Some(s) => targets_of(table, s)?,
        None => RowTargets::default(),
    };
    let (point, n) = points_of_rows(table, labels(table, "pose")?, &row_target)?;
    let mut sum = vec![Vector3::zeros(); n];
    let mut count = vec![0usize; n];
    let mut first_row = vec![usize::MAX; n];
    let mut target = vec![0usize; n];
    for (r, &i) in point.iter().enumerate() {
        sum[i] += Vector3::new(xyz[0][r], xyz[1][r], xyz[2][r]);
        count[i] += 1;
        if first_row[i] == usize::MAX {
            first_row[i] = r;
            target[i] = row_target.get(r).copied().unwrap_or(0);
        }
    }
    let mean: Vec<Vector3<f64>> = (sum.iter().zip(&count))
        .map(|(s, &c)| s / c as f64)
        .collect();
    let scatter = scatter(xyz, &point, &mean, &count);
    // by target, then by first row (the points are numbered in row order already)
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| target[i]);
    let s = Sightings {
        measured: order.iter().map(|&i| mean[i]).collect(),
        rows: order.iter().map(|&i| first_row[i]).collect(),
        target: order.iter().map(|&i| target[i]).collect(),
        first_seen: first.iter().map(|&r| origin_of(table, r)).collect(),
        targets,
        scatter,
    };
    check_counts(table, &s)?;
    Ok(s)
}

/// Every target seen in at least [`MIN_POSES`] poses (one pass over the points).
fn check_counts(table: &Table, s: &Sightings) -> Result<(), PluginError> {
    if s.targets.is_empty() {
        return Ok(());
    }
    let mut seen: Vec<Vec<usize>> = vec![Vec::new(); s.targets.len()];
    for (&j, &r) in s.target.iter().zip(&s.rows) {
        if seen[j].len() < MIN_POSES {
            seen[j].push(r);
        }
    }
    for (name, rows) in s.targets.iter().zip(&seen) {
        if rows.len() < MIN_POSES {
            let at: Vec<String> = rows.iter().map(|&r| origin_of(table, r)).collect();
            return Err(PluginError::Data(format!(
                "target `{name}` is seen in {} pose{} ({}); its offset needs at least \
                 {MIN_POSES}, better 10+",
                rows.len(),
                if rows.len() == 1 { "" } else { "s" },
                at.join(", ")
            )));
        }
    }
    Ok(())
}
