//! The data of a camera measurement ([`read`]): one row per detected corner, `image` (label),
//! `corner` (id), `u, v` (px), grouped by image, each row checked.

use crate::model::TargetModel;
use kincal_plugin_sdk::{PluginError, Table};
use nalgebra::{Vector2, Vector3};
use std::collections::BTreeSet;

/// The fewest corners an image must have (a homography needs 4).
pub const MIN_CORNERS: usize = 4;

/// The corners of one image: data rows `rows` (consecutive), their target points and pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// The image label.
    pub name: String,
    /// The data rows of the image.
    pub rows: std::ops::Range<usize>,
    /// The corner ids (one per row).
    pub ids: Vec<u32>,
    /// The corners in the target frame (m), one per row.
    pub points: Vec<Vector3<f64>>,
    /// The measured pixels, one per row.
    pub uv: Vec<Vector2<f64>>,
}

/// `file:line` of row `r` (or `row r` without a provenance).
pub fn at(table: &Table, r: usize) -> String {
    table
        .origin
        .get(r)
        .map_or_else(|| format!("row {}", r + 1), |o| o.to_string())
}

/// The images of `table`: rows grouped by the `image` label, each image's rows consecutive (in
/// the order of the file), every corner an id of `target`, pixels finite and, when the image
/// size `width x height` is known (non-zero), within `[-0.5, width - 0.5] x [-0.5, height -
/// 0.5]`; at least [`MIN_CORNERS`] distinct corners per image.
pub fn read(
    table: &Table,
    target: &TargetModel,
    width: u32,
    height: u32,
) -> Result<Vec<Image>, PluginError> {
    let data = |r: usize, m: String| PluginError::Data(format!("{}: {m}", at(table, r)));
    let labels = table.label("image").ok_or_else(|| {
        PluginError::Data(
            "camera data needs an `image` column (the image of each corner row)".into(),
        )
    })?;
    let (corner, u, v) = (
        table.column("corner")?,
        table.column("u")?,
        table.column("v")?,
    );
    if [labels.len(), corner.len(), u.len(), v.len()]
        .iter()
        .any(|n| *n != table.rows)
    {
        return Err(PluginError::Other(format!(
            "camera: the columns image, corner, u, v do not all have the table's {} rows",
            table.rows
        )));
    }
    let mut images: Vec<Image> = Vec::new();
    let mut seen: BTreeSet<u32> = BTreeSet::new();
    let mut done: BTreeSet<u32> = BTreeSet::new();
    let idx = labels.label_indices();
    for r in 0..table.rows {
        let li = idx[r];
        let new = r == 0 || idx[r - 1] != li;
        if new {
            if !done.insert(li) {
                return Err(data(
                    r,
                    format!(
                        "image `{}` again after other images: the rows of one image must be together",
                        labels.labels()[li as usize]
                    ),
                ));
            }
            if let Some(prev) = images.last() {
                check_count(table, prev)?;
            }
            images.push(Image {
                name: labels.labels()[li as usize].clone(),
                rows: r..r,
                ids: Vec::new(),
                points: Vec::new(),
                uv: Vec::new(),
            });
            seen.clear();
        }
        let c = corner[r];
        if !(c.is_finite() && c >= 0.0 && c.fract() == 0.0 && c <= f64::from(u32::MAX)) {
            return Err(data(
                r,
                format!("corner `{c}` is not a corner id (a non-negative integer)"),
            ));
        }
        let id = c as u32;
        let p = target.point(id).ok_or_else(|| {
            data(
                r,
                match target {
                    TargetModel::Grid { cols, rows, .. } => format!(
                        "corner {id} is outside the {cols} x {rows} grid of `target.grid` (ids 0 to {}, id = row * cols + col): check the board size in the config and the detector's corner numbering",
                        u64::from(*cols) * u64::from(*rows) - 1
                    ),
                    TargetModel::Points(_) => {
                        format!("corner {id} is not in the target's point list (`target.points`)")
                    }
                },
            )
        })?;
        let img = images.last_mut().expect("an image was pushed");
        if !seen.insert(id) {
            return Err(data(
                r,
                format!(
                    "corner {id} appears twice in image `{}`: a corner is detected once per image (leave the duplicate out, or give another image its own `image` id)",
                    img.name
                ),
            ));
        }
        let px = Vector2::new(u[r], v[r]);
        if !(px.x.is_finite() && px.y.is_finite()) {
            return Err(data(
                r,
                format!(
                    "the pixel (u, v) = ({}, {}) of corner {id} is not finite",
                    px.x, px.y
                ),
            ));
        }
        if let Some((name, val)) = outside(&px, width, height) {
            let size = if name == "u" { width } else { height };
            let (n, out) = outside_count(idx, r, u, v, width, height);
            // 1e308 px is shown as such, not as its 309 digits
            let val = if val.abs() < 1e9 {
                val.to_string()
            } else {
                format!("{val:e}")
            };
            return Err(data(
                r,
                format!(
                    "{name} = {val} px is outside the image (`intrinsics` width {width}, height {height} px: {name} within [-0.5, {}]); {out} of the {n} corners of image `{}` are outside: check the image size in the config (or its `camera_info`) and that `u` is the column, `v` the row",
                    f64::from(size) - 0.5,
                    img.name
                ),
            ));
        }
        img.rows.end = r + 1;
        img.ids.push(id);
        img.points.push(p);
        img.uv.push(px);
    }
    match images.last() {
        Some(last) => check_count(table, last)?,
        None => return Err(PluginError::Data("camera data has no rows".into())),
    }
    Ok(images)
}

/// The first coordinate of `px` outside the image `width x height` (`[-0.5, size - 0.5]`; a
/// size 0 is not known and not checked), with its value.
fn outside(px: &Vector2<f64>, width: u32, height: u32) -> Option<(&'static str, f64)> {
    [(px.x, width, "u"), (px.y, height, "v")]
        .into_iter()
        .find(|(val, size, _)| *size > 0 && !(-0.5..=f64::from(*size) - 0.5).contains(val))
        .map(|(val, _, name)| (name, val))
}

/// The corners of the image of row `r` (the consecutive rows of its label `idx[r]`) and how
/// many of them are outside the image.
fn outside_count(
    idx: &[u32],
    r: usize,
    u: &[f64],
    v: &[f64],
    width: u32,
    height: u32,
) -> (usize, usize) {
    let first = (0..r)
        .rev()
        .take_while(|&k| idx[k] == idx[r])
        .last()
        .unwrap_or(r);
    let last = (r..idx.len())
        .take_while(|&k| idx[k] == idx[r])
        .last()
        .unwrap_or(r);
    let out = (first..=last)
        .filter(|&k| outside(&Vector2::new(u[k], v[k]), width, height).is_some())
        .count();
    (last + 1 - first, out)
}

fn check_count(table: &Table, img: &Image) -> Result<(), PluginError> {
    if img.ids.len() < MIN_CORNERS {
        return Err(PluginError::Data(format!(
            "{}: image `{}` has {} corner(s): an image needs at least {MIN_CORNERS} (leave it out or detect more)",
            at(table, img.rows.start),
            img.name,
            img.ids.len()
        )));
    }
    Ok(())
}
