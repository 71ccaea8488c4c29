//! The closed-form start of a pose measurement's own parameters from the modelled tip poses
//! `F_i` and the measured poses `M_i = T_w F_i T_m`:
//!
//! 1. the marker rotation `R_m` by hand-eye `A X = X B` over pairs of poses: with
//!    `A = F_i^-1 F_j` and `B = M_i^-1 M_j`, the rotation vectors satisfy `log A = R_m log B`,
//!    solved as an orthogonal Procrustes problem (SVD, reflection guard);
//! 2. the frame rotation `R_w` as the chordal mean of `R_Mi (R_Fi R_m)^T`;
//! 3. both translations `t_w`, `t_m` jointly by linear least squares of
//!    `m_i = R_w (p_i + R_Fi t_m) + t_w`.
//!
//! Exact on exact data; needs tool orientations that turn about at least two axes.

use crate::so3::{chordal_mean, log};
use kincal_plugin_sdk::PluginError;
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// A rigid transform `(R, t)`: `x -> R x + t`.
pub type Frame = (Matrix3<f64>, Vector3<f64>);

/// Relative rotations above this angle are left out of the hand-eye pairs (near `pi` the sign
/// of a rotation vector is ill-defined).
const MAX_PAIR_ANGLE: f64 = 0.9 * std::f64::consts::PI;

/// Second singular value of the hand-eye cross-covariance, relative to the first, below which
/// the rotations are taken to turn about one axis only: noise of `e` rad on relative rotations
/// of `theta` over `n` pairs gives about `e / (theta sqrt n)` (2e-5 for 0.2 mrad, 1 rad, 100
/// pairs), a second axis turned by 5 deg about 8e-3.
const AXIS_RATIO: f64 = 1e-3;

/// The error of tool orientations that do not fix the marker rotation.
pub fn not_observable(what: &str) -> PluginError {
    PluginError::Data(format!(
        "the marker rotation is not observable: the tool orientations {what}; add poses that turn the tool about at least two different axes (e.g. tilt the wrist as well as turning the last joint)"
    ))
}

/// The pairs `(i, j)` of `n` poses used by the hand-eye step: every pair for up to 40 poses,
/// else each pose with a few others at fixed strides (linear in `n`).
fn pairs(n: usize) -> Vec<(usize, usize)> {
    if n <= 40 {
        return (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect();
    }
    let mut strides = vec![1, 2, 5, 11, n / 3, n / 2];
    strides.sort_unstable();
    strides.dedup();
    strides
        .iter()
        .filter(|&&k| k > 0 && k < n)
        .flat_map(|&k| (0..n).map(move |i| (i, (i + k) % n)))
        .collect()
}

/// The marker rotation `R_m` from the tip rotations `f` and the measured rotations `m`.
pub fn marker_rotation(
    f: &[Matrix3<f64>],
    m: &[Matrix3<f64>],
) -> Result<Matrix3<f64>, PluginError> {
    let mut h = Matrix3::zeros();
    let mut used = 0;
    for (i, j) in pairs(f.len()) {
        let a = log(&(f[i].transpose() * f[j]));
        let b = log(&(m[i].transpose() * m[j]));
        if a.norm().max(b.norm()) > MAX_PAIR_ANGLE {
            continue;
        }
        h += b * a.transpose();
        used += 1;
    }
    let svd = h.svd(true, true);
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|x, y| y.total_cmp(x));
    // the first singular value is about sum(theta^2): 1 mrad over every pair is "no motion"
    if used == 0 || sv[0] <= 1e-6 * used as f64 {
        return Err(not_observable("do not change"));
    }
    if sv[1] <= AXIS_RATIO * sv[0] {
        return Err(not_observable("change about one axis only"));
    }
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(not_observable("give no usable rotation pairs"));
    };
    // minimise sum |a - R b|^2: R = V diag(1, 1, d) U^T of H = sum b a^T = U S V^T
    let d = (vt.transpose() * u.transpose()).determinant().signum();
    Ok(vt.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose())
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
