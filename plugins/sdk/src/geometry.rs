//! The one Kabsch of the project (host validation and the tracker plugin's closed-form
//! start): the least-squares rotation and translation taking points `a` onto corresponding
//! points `b`, from the SVD of the cross-covariance with the reflection guard.

use nalgebra::{Matrix3, Vector3};

/// A rigid transform `b ~ R a + t` with the singular values of the cross-covariance (a
/// degenerate, e.g. collinear, set has its second singular value ~0: one of several optimal
/// rotations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kabsch {
    /// Rotation `R`.
    pub rotation: Matrix3<f64>,
    /// Translation `t`.
    pub translation: Vector3<f64>,
    /// Singular values of the cross-covariance, largest first.
    pub singular_values: Vector3<f64>,
}

/// Kabsch of corresponding points `a -> b`; `None` for fewer than 3 points, different
/// counts, or a failed SVD.
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Kabsch> {
    if a.len() != b.len() || a.len() < 3 {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().sum::<Vector3<f64>>() / n;
    let cb = b.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (p - ca) * (q - cb).transpose();
    }
    let svd = h.svd(true, true);
    let mut sv = svd.singular_values;
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (vt.transpose() * u.transpose()).determinant().signum();
    let r = vt.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    // nalgebra does not promise an order
    sv.as_mut_slice().sort_by(|x, y| y.total_cmp(x));
    Some(Kabsch {
        rotation: r,
        translation: cb - r * ca,
        singular_values: sv,
    })
}

/// `R = Rz(yaw) Ry(pitch) Rx(roll)` and its derivatives with respect to roll, pitch, yaw.
pub fn rotation_rpy(roll: f64, pitch: f64, yaw: f64) -> [nalgebra::Matrix3<f64>; 4] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rx = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    let ry = nalgebra::Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rz = nalgebra::Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    let drx = nalgebra::Matrix3::new(0.0, 0.0, 0.0, 0.0, -sr, -cr, 0.0, cr, -sr);
    let dry = nalgebra::Matrix3::new(-sp, 0.0, cp, 0.0, 0.0, 0.0, -cp, 0.0, -sp);
    let drz = nalgebra::Matrix3::new(-sy, -cy, 0.0, cy, -sy, 0.0, 0.0, 0.0, 0.0);
    [rz * ry * rx, rz * ry * drx, rz * dry * rx, drz * ry * rx]
}
