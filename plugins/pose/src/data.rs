//! The data of a pose measurement: the measured poses of the table's rows (position and a
//! quaternion or roll, pitch, yaw), checked, and the repeated shots of one `pose` label
//! averaged into one residual pose.

use crate::so3::{chordal_mean, rotation_rpy};
use kincal_plugin_sdk::{PluginError, Scatter, Series, Table};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Quaternion columns, in the order `qx, qy, qz, qw`.
pub const QUATERNION: [&str; 4] = ["qx", "qy", "qz", "qw"];
/// Euler-angle columns (URDF rpy, radians after the host's `angle_unit`).
pub const RPY: [&str; 3] = ["roll", "pitch", "yaw"];
/// How far the norm of a quaternion may be from 1 before the row is refused.
pub const QUATERNION_NORM_TOLERANCE: f64 = 0.01;

/// Measured poses: one per residual pose (the mean of its shots), with the first data row of
/// each (whose modelled pose the residual uses).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseData {
    /// First data row of every residual pose.
    pub first_row: Vec<usize>,
    /// Measured positions (m, measuring frame).
    pub position: Vec<Vector3<f64>>,
    /// Measured orientations.
    pub rotation: Vec<Matrix3<f64>>,
    /// Per-coordinate scatter of the positions of repeated shots (m, unweighted), if any pose
    /// has more than one shot.
    pub scatter: Option<Scatter>,
}

/// Positions and rotations, one of each per row or per pose.
pub type Rows = (Vec<Vector3<f64>>, Vec<Matrix3<f64>>);

/// `file:line` of row `r` (or `row r` without a provenance).
fn at(table: &Table, r: usize) -> String {
    table
        .origin
        .get(r)
        .map_or_else(|| format!("row {}", r + 1), |o| o.to_string())
}

/// The orientation columns the table has: the quaternion or the rpy set, complete.
enum Orientation<'a> {
    Quaternion([&'a [f64]; 4]),
    Rpy([&'a [f64]; 3]),
}

fn orientation_columns(table: &Table) -> Result<Orientation<'_>, PluginError> {
    let has = |c: &&str| table.columns.contains_key(*c);
    let q: Vec<&str> = QUATERNION.iter().copied().filter(has).collect();
    let e: Vec<&str> = RPY.iter().copied().filter(has).collect();
    let missing = |all: &[&str], got: &[&str]| -> String {
        let m: Vec<&str> = all.iter().copied().filter(|c| !got.contains(c)).collect();
        m.join(", ")
    };
    match (q.len(), e.len()) {
        (0, 0) => Err(PluginError::Data(
            "pose data needs orientation columns: `qx, qy, qz, qw` (a quaternion) or `roll, pitch, yaw`"
                .into(),
        )),
        (_, 1..) if !q.is_empty() => Err(PluginError::Data(format!(
            "pose data has two orientations: quaternion column(s) {} and angle column(s) {}; give either `qx, qy, qz, qw` or `roll, pitch, yaw`",
            q.join(", "),
            e.join(", ")
        ))),
        (4, 0) => Ok(Orientation::Quaternion(
            QUATERNION.map(|c| table.columns[c].as_slice()),
        )),
        (1.., 0) => Err(PluginError::Data(format!(
            "pose data: the quaternion is incomplete, column(s) {} missing",
            missing(&QUATERNION, &q)
        ))),
        (0, 3) => Ok(Orientation::Rpy(RPY.map(|c| table.columns[c].as_slice()))),
        _ => Err(PluginError::Data(format!(
            "pose data: the angles are incomplete, column(s) {} missing",
            missing(&RPY, &e)
        ))),
    }
}

/// The measured pose of every row: positions `x, y, z` and the orientation, checked (finite
/// values; a quaternion of norm within [`QUATERNION_NORM_TOLERANCE`] of 1, then normalised;
/// its sign does not matter).
pub fn read_rows(table: &Table) -> Result<Rows, PluginError> {
    let (x, y, z) = (table.column("x")?, table.column("y")?, table.column("z")?);
    let orientation = orientation_columns(table)?;
    let mut pos = Vec::with_capacity(table.rows);
    let mut rot = Vec::with_capacity(table.rows);
    for r in 0..table.rows {
        let p = Vector3::new(x[r], y[r], z[r]);
        if !p.iter().all(|v| v.is_finite()) {
            return Err(PluginError::Data(format!(
                "{}: the position ({}, {}, {}) is not finite",
                at(table, r),
                p.x,
                p.y,
                p.z
            )));
        }
        let m = match &orientation {
            Orientation::Quaternion([qx, qy, qz, qw]) => {
                let q = Quaternion::new(qw[r], qx[r], qy[r], qz[r]);
                let n = q.norm();
                if !(n.is_finite() && (n - 1.0).abs() <= QUATERNION_NORM_TOLERANCE) {
                    return Err(PluginError::Data(format!(
                        "{}: the quaternion (qx, qy, qz, qw) = ({}, {}, {}, {}) has norm {n}, not 1 within {} %",
                        at(table, r),
                        qx[r],
                        qy[r],
                        qz[r],
                        qw[r],
                        QUATERNION_NORM_TOLERANCE * 100.0
                    )));
                }
                UnitQuaternion::from_quaternion(q)
                    .to_rotation_matrix()
                    .into_inner()
            }
            Orientation::Rpy([a, b, c]) => {
                if !(a[r].is_finite() && b[r].is_finite() && c[r].is_finite()) {
                    return Err(PluginError::Data(format!(
                        "{}: the angles (roll, pitch, yaw) = ({}, {}, {}) are not finite",
                        at(table, r),
                        a[r],
                        b[r],
                        c[r]
                    )));
                }
                rotation_rpy(a[r], b[r], c[r])[0]
            }
        };
        pos.push(p);
        rot.push(m);
    }
    Ok((pos, rot))
}

/// The rows of every residual pose: by `pose` label (first appearance order) or one row each.
fn pose_rows(rows: usize, labels: Option<&Series>) -> Vec<Vec<usize>> {
    match labels {
        Some(s) if s.len() == rows => {
            let mut out: Vec<Vec<usize>> = vec![Vec::new(); s.labels().len()];
            for (i, &g) in s.label_indices().iter().enumerate() {
                out[g as usize].push(i);
            }
            out.retain(|r| !r.is_empty());
            out.sort_by_key(|r| r[0]);
            out
        }
        _ => (0..rows).map(|r| vec![r]).collect(),
    }
}

/// Average the shots of every `pose` label (`labels`, or none: every row is a pose) into one
/// residual pose: position mean, chordal mean of the rotations.
pub fn average(
    pos: &[Vector3<f64>],
    rot: &[Matrix3<f64>],
    labels: Option<&Series>,
) -> Result<PoseData, PluginError> {
    let groups = pose_rows(pos.len(), labels);
    let mut data = PoseData {
        first_row: Vec::with_capacity(groups.len()),
        position: Vec::with_capacity(groups.len()),
        rotation: Vec::with_capacity(groups.len()),
        scatter: None,
    };
    let (mut ss, mut dof, mut averaged, mut inv_counts) = (0.0, 0usize, 0usize, 0.0);
    for rows in &groups {
        let n = rows.len() as f64;
        let mean = rows.iter().map(|&r| pos[r]).sum::<Vector3<f64>>() / n;
        let r = chordal_mean(rows.iter().map(|&r| &rot[r])).ok_or_else(|| {
            PluginError::Data(format!(
                "the orientations of the repeated shots of the pose of row {} do not average",
                rows[0] + 1
            ))
        })?;
        if rows.len() > 1 {
            ss += rows
                .iter()
                .map(|&r| (pos[r] - mean).norm_squared())
                .sum::<f64>();
            dof += 3 * (rows.len() - 1);
            averaged += 1;
        }
        inv_counts += 1.0 / n;
        data.first_row.push(rows[0]);
        data.position.push(mean);
        data.rotation.push(r);
    }
    if dof > 0 {
        let shot = (ss / dof as f64).sqrt();
        data.scatter = Some(Scatter {
            sigma: shot * (inv_counts / groups.len() as f64).sqrt(),
            shot_sigma: shot,
            dof,
            averaged,
            shots: pos.len(),
        });
    }
    Ok(data)
}
