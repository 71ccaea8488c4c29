//! The closed-form start of a pose measurement's own parameters from the modelled tip poses
//! `F_i` and the measured poses `M_i = T_w F_i T_m`:
//!
//! 1. the marker rotation `R_m` by hand-eye `A X = X B` over pairs of poses: with
//!    `A = F_i^-1 F_j` and `B = M_i^-1 M_j`, the rotation vectors satisfy `log A = R_m log B`,
//!    solved as an orthogonal Procrustes problem (SVD, reflection guard: the SDK's
//!    [`kincal_plugin_sdk::geometry::axis_rotation`]);
//! 2. the frame rotation `R_w` as the chordal mean of `R_Mi (R_Fi R_m)^T`;
//! 3. both translations `t_w`, `t_m` jointly by linear least squares of
//!    `m_i = R_w (p_i + R_Fi t_m) + t_w`.
//!
//! Exact on exact data; needs tool orientations that turn about at least two axes.

use crate::so3::{chordal_mean, log};
use kincal_plugin_sdk::PluginError;
use kincal_plugin_sdk::geometry::{axis_rotation, motion_pairs};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// A rigid transform `(R, t)`: `x -> R x + t`.
pub type Frame = (Matrix3<f64>, Vector3<f64>);

/// The error of tool orientations that do not fix the marker rotation.
pub fn not_observable(what: &str) -> PluginError {
    PluginError::Data(format!(
        "the marker rotation is not observable: the tool orientations {what}; add poses that turn the tool about at least two different axes (e.g. tilt the wrist as well as turning the last joint)"
    ))
}

/// The marker rotation `R_m` from the tip rotations `f` and the measured rotations `m`: the
/// Park-Martin rotation ([`kincal_plugin_sdk::geometry::axis_rotation`]) of `log A = R_m log B`
/// over the pose pairs of [`kincal_plugin_sdk::geometry::motion_pairs`].
pub fn marker_rotation(
    f: &[Matrix3<f64>],
    m: &[Matrix3<f64>],
) -> Result<Matrix3<f64>, PluginError> {
    let pairs = motion_pairs(f.len()).into_iter().map(|(i, j)| {
        let a = log(&(f[i].transpose() * f[j]));
        let b = log(&(m[i].transpose() * m[j]));
        (a, b)
    });
    axis_rotation(pairs).map_err(|e| not_observable(e.what()))
}

/// The closed-form frame `T_w` and marker `T_m` from the tip poses `(p_i, R_Fi)` and the
/// measured poses `(m_i, R_Mi)`.
pub fn initial(
    p: &[Vector3<f64>],
    f: &[Matrix3<f64>],
    mp: &[Vector3<f64>],
    mr: &[Matrix3<f64>],
) -> Result<(Frame, Frame), PluginError> {
    let rm = marker_rotation(f, mr)?;
    let rw = chordal_mean(
        &mr.iter()
            .zip(f)
            .map(|(r, fi)| r * (fi * rm).transpose())
            .collect::<Vec<_>>(),
    )
    .ok_or_else(|| not_observable("do not average"))?;
    // [I | R_w R_Fi] [t_w; t_m] = m_i - R_w p_i
    let mut n = Matrix6::<f64>::zeros();
    let mut g = Vector6::<f64>::zeros();
    for ((pi, fi), mi) in p.iter().zip(f).zip(mp) {
        let mut j = nalgebra::Matrix3x6::<f64>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(rw * fi));
        n += j.transpose() * j;
        g += j.transpose() * (mi - rw * pi);
    }
    let ev = n.symmetric_eigenvalues();
    if ev.min() <= 1e-9 * ev.max() {
        return Err(not_observable(
            "change about one axis only (the marker offset along it is not fixed)",
        ));
    }
    let x = n
        .cholesky()
        .map(|c| c.solve(&g))
        .ok_or_else(|| not_observable("do not fix the translations"))?;
    let tw = Vector3::new(x[0], x[1], x[2]);
    let tm = Vector3::new(x[3], x[4], x[5]);
    Ok(((rw, tw), (rm, tm)))
}
