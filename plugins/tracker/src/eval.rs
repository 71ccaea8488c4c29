//! The residuals and exact Jacobians of the tracker's residual points, behind both
//! `evaluate` and `evaluate_block`: one target (the TCP, poses of the tool point) or several
//! (offsets of their own, poses of the tip frame).

use kincal_plugin_sdk::{Output, PluginError, Poses};
use nalgebra::{Matrix3, Vector3};

use crate::frame::rotation_rpy;

/// The residual points `i` of a range and where their poses are: point `i` (0-based in the
/// range) has the measured point `measured[i]`, the pose of row `pose_row(i)` of the poses
/// and (several targets) the target `target[i]`.
pub struct Points<'a, F: Fn(usize) -> usize> {
    /// Residual weight.
    pub weight: f64,
    /// Measured points of the range.
    pub measured: &'a [Vector3<f64>],
    /// The pose row of each point.
    pub pose_row: F,
}

/// One target: `r = w (R p + t - m)` with `p` the TCP of the pose; the kinematic Jacobian
/// through the position Jacobian alone.
pub fn single_into<F: Fn(usize) -> usize>(
    pts: &Points<'_, F>,
    poses: &Poses<'_>,
    own: &[f64],
    out: Output<'_>,
) {
    let t = Vector3::new(own[0], own[1], own[2]);
    let [r, dr_roll, dr_pitch, dr_yaw] = rotation_rpy(own[3], own[4], own[5]);
    let w = pts.weight;
    for (i, m) in pts.measured.iter().enumerate() {
        let p = Vector3::from(poses.position[(pts.pose_row)(i)]);
        let res = (r * p + t - m) * w;
        out.residuals[3 * i..3 * i + 3].copy_from_slice(res.as_slice());
    }
    if let Some(jk) = out.jac_kin
        && !poses.dpos.is_empty()
    {
        let nk = poses.n_kin;
        for i in 0..pts.measured.len() {
            let row = (pts.pose_row)(i);
            let src = &poses.dpos[row * 3 * nk..(row + 1) * 3 * nk];
            for c in 0..3 {
                let dst = &mut jk[(3 * i + c) * nk..(3 * i + c + 1) * nk];
                for j in 0..3 {
                    let f = w * r[(c, j)];
                    for (d, s) in dst.iter_mut().zip(&src[j * nk..(j + 1) * nk]) {
                        *d += f * s;
                    }
                }
            }
        }
    }
    if let Some(jo) = out.jac_own {
        for i in 0..pts.measured.len() {
            let p = Vector3::from(poses.position[(pts.pose_row)(i)]);
            let cols = [dr_roll * p, dr_pitch * p, dr_yaw * p];
            for c in 0..3 {
                let row = &mut jo[(3 * i + c) * 6..(3 * i + c + 1) * 6];
                row[c] = w;
                for (k, col) in cols.iter().enumerate() {
                    row[3 + k] = w * col[c];
                }
            }
        }
    }
}

/// Several targets: `r = w (R (F_p + F_R d_j) + t - m)` with `(F_p, F_R)` the tip pose and
/// `d_j = own[6 + 3 j..9 + 3 j]` the offset of the point's target `target[i]`.
///
/// Kinematic Jacobian: the target point moves with the tip as `dF_p/dk + w_k x (F_R d_j)`
/// (`w_k` the angular Jacobian column), so both `dpos` and `drot` are read (an error when the
/// Jacobian is asked for without `drot`). Own Jacobian: `w I` for `t`, `w dR/da (F_p + F_R
/// d_j)` for the angles, `w R F_R` for `d_j`, zero for the other targets.
pub fn multi_into<F: Fn(usize) -> usize>(
    pts: &Points<'_, F>,
    target: &[usize],
    poses: &Poses<'_>,
    own: &[f64],
    out: Output<'_>,
) -> Result<(), PluginError> {
    let t = Vector3::new(own[0], own[1], own[2]);
    let [r, dr_roll, dr_pitch, dr_yaw] = rotation_rpy(own[3], own[4], own[5]);
    let w = pts.weight;
    let no = own.len();
    let offset = |j: usize| Vector3::new(own[6 + 3 * j], own[7 + 3 * j], own[8 + 3 * j]);
    // the target point of point i: tip point and the offset turned into the base frame
    let at = |i: usize| -> (Vector3<f64>, Vector3<f64>) {
        let row = (pts.pose_row)(i);
        let fr = Matrix3::from_column_slice(&poses.rotation[row]);
        (Vector3::from(poses.position[row]), fr * offset(target[i]))
    };
    for (i, m) in pts.measured.iter().enumerate() {
        let (p, o) = at(i);
        let res = (r * (p + o) + t - m) * w;
        out.residuals[3 * i..3 * i + 3].copy_from_slice(res.as_slice());
    }
    if let Some(jk) = out.jac_kin
        && !poses.dpos.is_empty()
    {
        let nk = poses.n_kin;
        if poses.drot.len() != poses.dpos.len() {
            return Err(PluginError::Other(
                "tracker with several targets: the angular Jacobian of the tip is missing".into(),
            ));
        }
        let wr = r * w;
        for i in 0..pts.measured.len() {
            let row = (pts.pose_row)(i);
            let (_, o) = at(i);
            let b = row * 3 * nk;
            for k in 0..nk {
                let dp = Vector3::new(
                    poses.dpos[b + k],
                    poses.dpos[b + nk + k],
                    poses.dpos[b + 2 * nk + k],
                );
                let om = Vector3::new(
                    poses.drot[b + k],
                    poses.drot[b + nk + k],
                    poses.drot[b + 2 * nk + k],
                );
                let v = wr * (dp + om.cross(&o));
                for c in 0..3 {
                    jk[(3 * i + c) * nk + k] += v[c];
                }
            }
        }
    }
    if let Some(jo) = out.jac_own {
        for i in 0..pts.measured.len() {
            let (p, o) = at(i);
            let a = p + o;
            let cols = [dr_roll * a, dr_pitch * a, dr_yaw * a];
            let rf = r * Matrix3::from_column_slice(&poses.rotation[(pts.pose_row)(i)]) * w;
            let od = 6 + 3 * target[i];
            for c in 0..3 {
                let row = &mut jo[(3 * i + c) * no..(3 * i + c + 1) * no];
                row[c] = w;
                for (k, col) in cols.iter().enumerate() {
                    row[3 + k] = w * col[c];
                }
                for k in 0..3 {
                    row[od + k] = rf[(c, k)];
                }
            }
        }
    }
    Ok(())
}
