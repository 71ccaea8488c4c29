//! Closed-form rotations shared by the host and the plugins, each from the SVD of a
//! cross-covariance with the reflection guard:
//!
//! - [`kabsch`], the one Kabsch of the project (host validation and the tracker plugin's
//!   closed-form start): the least-squares rotation and translation taking points `a` onto
//!   corresponding points `b`;
//! - [`axis_rotation`], the one Park-Martin rotation (the rotation part of hand-eye `A X = X B`:
//!   the camera plugin's camera frame, the pose plugin's marker rotation): the rotation `R`
//!   with `a = R b` for pairs of rotation vectors `(a, b)` of relative motions, over the pairs
//!   of [`motion_pairs`];
//! - [`nearest_rotation`] (the rotation nearest a matrix: a chordal mean, a linear start),
//!   [`log`] / [`exp`] of SO(3) and [`rpy_of`], the inverse of [`rotation_rpy`]: one copy for
//!   the camera and pose plugins.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// `(roll, pitch, yaw)` of a rotation (URDF convention, the inverse of [`rotation_rpy`]).
pub fn rpy_of(r: &Matrix3<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = Rotation3::from_matrix_unchecked(*r).euler_angles();
    [roll, pitch, yaw]
}

/// The rotation vector `phi` (axis times angle, `|phi| <= pi`) with `exp([phi]x) = r`, through
/// the unit quaternion (accurate at small angles and near `pi`).
pub fn log(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let s = v.norm();
    if s < 1e-8 {
        // 2 atan2(s, w) / s = (2 / w) (1 - s^2 / (3 w^2) + ...)
        return v * (2.0 / w) * (1.0 - s * s / (3.0 * w * w));
    }
    v * (2.0 * s.atan2(w) / s)
}

/// The rotation of a rotation vector.
pub fn exp(v: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*v).into_inner()
}

/// The rotation nearest (Frobenius) to `m`, with the reflection guard (`None` if the SVD
/// fails): the projection of a sum of rotations onto SO(3) is their chordal mean.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (u * vt).determinant().signum();
    Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt)
}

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

/// Relative rotations above this angle (rad) are left out of [`axis_rotation`] (near `pi` the
/// sign of a rotation vector is ill-defined).
pub const MAX_PAIR_ANGLE: f64 = 0.9 * std::f64::consts::PI;

/// Second singular value of the cross-covariance of [`axis_rotation`], relative to the first,
/// below which the motions are taken to turn about one axis only: noise of `e` rad on relative
/// rotations of `theta` over `n` pairs gives about `e / (theta sqrt n)` (2e-5 for 0.2 mrad,
/// 1 rad, 100 pairs), a second axis turned by 5 deg about 8e-3.
pub const AXIS_RATIO: f64 = 1e-3;

/// Why [`axis_rotation`] finds no rotation: the motions do not fix it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AxisRotationError {
    /// No pair turns (every usable pair below about 1 mrad, or no pair within
    /// [`MAX_PAIR_ANGLE`]).
    #[error("the motions do not turn")]
    NoMotion,
    /// Every pair turns about one axis (the second singular value below [`AXIS_RATIO`] of
    /// the first): the rotation about that axis is free.
    #[error("the motions turn about one axis only")]
    OneAxis,
    /// The SVD of the cross-covariance failed (non-finite input).
    #[error("the motions give no usable rotation pairs")]
    NoSvd,
}

impl AxisRotationError {
    /// What the orientations do, to complete a plugin's message `the tool orientations ...`:
    /// `do not change`, `change about one axis only`, `give no usable rotation pairs`.
    pub fn what(&self) -> &'static str {
        match self {
            AxisRotationError::NoMotion => "do not change",
            AxisRotationError::OneAxis => "change about one axis only",
            AxisRotationError::NoSvd => "give no usable rotation pairs",
        }
    }
}

/// The pairs `(i, j)` of `n` poses (or images) whose relative motions a hand-eye step uses:
/// every pair for up to 40, else each with a few others at fixed strides (linear in `n`).
pub fn motion_pairs(n: usize) -> Vec<(usize, usize)> {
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

/// The rotation `R` of hand-eye `A X = X B` (Park and Martin 1994): the rotation vectors
/// `(a, b) = (log R_A, log R_B)` of the relative motions satisfy `a = R b`, and `R` minimises
/// `sum |a - R b|^2` (orthogonal Procrustes: `R = V diag(1, 1, d) U^T` of `H = sum b a^T =
/// U S V^T`, `d = det(V U^T)` the reflection guard). Pairs with `|a|` or `|b|` above
/// [`MAX_PAIR_ANGLE`] are left out; the rest are summed in the order given. Exact on exact
/// data; errors when the motions do not fix `R` ([`AxisRotationError`]).
pub fn axis_rotation(
    pairs: impl IntoIterator<Item = (Vector3<f64>, Vector3<f64>)>,
) -> Result<Matrix3<f64>, AxisRotationError> {
    let mut h = Matrix3::zeros();
    let mut used = 0;
    for (a, b) in pairs {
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
        return Err(AxisRotationError::NoMotion);
    }
    if sv[1] <= AXIS_RATIO * sv[0] {
        return Err(AxisRotationError::OneAxis);
    }
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(AxisRotationError::NoSvd);
    };
    let d = (vt.transpose() * u.transpose()).determinant().signum();
    Ok(vt.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// SplitMix64 with Box-Muller normals: the same numbers on every platform.
    struct Rng(u64);

    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (u, v) = (self.uniform().max(1e-300), self.uniform());
            (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        }
        /// A rotation vector of a uniform direction and an angle in `[lo, hi]`.
        fn axis(&mut self, lo: f64, hi: f64) -> Vector3<f64> {
            let d = Vector3::new(self.normal(), self.normal(), self.normal()).normalize();
            d * (lo + (hi - lo) * self.uniform())
        }
    }

    #[test]
    fn log_inverts_exp_from_tiny_angles_to_near_pi() {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        for t in [
            0.0,
            1e-12,
            1e-9,
            1e-6,
            1e-3,
            0.5,
            2.0,
            3.0,
            std::f64::consts::PI - 1e-5,
        ] {
            let phi = axis * t;
            let back = log(&exp(&phi));
            // relative accuracy of a rotation matrix (~1e-16) over the whole range
            assert!((back - phi).norm() < 1e-13, "t = {t}: {back} vs {phi}");
        }
    }

    #[test]
    fn nearest_rotation_undoes_a_scaled_perturbation_and_refuses_a_reflection() {
        let r = truth();
        // a rotation scaled and slightly sheared: its polar factor is the rotation
        let m = r * Matrix3::new(2.0, 1e-9, 0.0, 1e-9, 2.0, 0.0, 0.0, 0.0, 2.0);
        assert!((nearest_rotation(&m).unwrap() - r).norm() < 1e-12);
        // a reflection maps to a proper rotation (determinant +1), not to itself
        let f = r * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        let n = nearest_rotation(&f).unwrap();
        assert!((n.determinant() - 1.0).abs() < 1e-12);
        let back = rpy_of(&r);
        assert!((rotation_rpy(back[0], back[1], back[2])[0] - r).norm() < 1e-14);
    }

    fn truth() -> Matrix3<f64> {
        rotation_rpy(0.3, -0.7, 1.9)[0]
    }

    #[test]
    fn axis_rotation_recovers_a_known_rotation_from_exact_pairs() {
        let mut rng = Rng(7);
        let r = truth();
        let mut pairs: Vec<(Vector3<f64>, Vector3<f64>)> = (0..12)
            .map(|_| {
                let b = rng.axis(0.2, 2.5);
                (r * b, b)
            })
            .collect();
        // a pair beyond MAX_PAIR_ANGLE is left out, whatever it says
        pairs.push((Vector3::new(0.0, 0.0, 3.0), Vector3::new(3.0, 0.0, 0.0)));
        let est = axis_rotation(pairs).unwrap();
        // exact data: round-off of a 3x3 SVD, ~1e-15
        assert!((est - r).norm() < 1e-13, "{}", (est - r).norm());
        assert!((est.determinant() - 1.0).abs() < 1e-13);
        // two pairs on different axes are enough
        let (b0, b1) = (Vector3::new(0.5, 0.0, 0.0), Vector3::new(0.0, 0.0, -1.0));
        let est = axis_rotation([(r * b0, b0), (r * b1, b1)]).unwrap();
        assert!((est - r).norm() < 1e-13);
    }

    #[test]
    fn axis_rotation_error_under_noise_is_the_least_squares_prediction() {
        // a = R b + e, e ~ N(0, s^2 I): to first order the error rotation vector d of
        // exp([d]x) R has covariance s^2 (sum [c]x^T [c]x)^-1 with c = R b, so E|d|^2 is
        // s^2 tr of that inverse; the mean of |d|^2 / E|d|^2 over 1000 trials is 1 with a
        // standard deviation of about sqrt(2/3 / 1000) = 0.026 (|d|^2 / E ~ chi2_3 / 3;
        // 14 seeds of 200 trials spread by 0.07 as predicted): the guard is 4 of them
        let (s, trials, n) = (1e-3, 1000, 30);
        let mut rng = Rng(1);
        let r = truth();
        let mut ratio = 0.0;
        for _ in 0..trials {
            let mut info = Matrix3::zeros();
            let pairs: Vec<(Vector3<f64>, Vector3<f64>)> = (0..n)
                .map(|_| {
                    let b = rng.axis(0.3, 2.0);
                    let c = r * b;
                    info += c.cross_matrix().transpose() * c.cross_matrix();
                    let e = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s;
                    (c + e, b)
                })
                .collect();
            let est = axis_rotation(pairs).unwrap();
            let d = Rotation3::from_matrix_unchecked(est * r.transpose()).scaled_axis();
            let expected = s * s * info.try_inverse().unwrap().trace();
            ratio += d.norm_squared() / expected / trials as f64;
        }
        assert!(
            (ratio - 1.0).abs() < 0.1,
            "mean |d|^2 / prediction = {ratio}"
        );
    }

    #[test]
    fn axis_rotation_refuses_motions_that_do_not_fix_the_rotation() {
        let r = truth();
        let z = Vector3::new(0.0, 0.0, 1.0);
        let one_axis: Vec<_> = [0.3, -0.8, 1.5]
            .iter()
            .map(|t| (r * z * *t, z * *t))
            .collect();
        assert_eq!(axis_rotation(one_axis), Err(AxisRotationError::OneAxis));
        let tiny = Vector3::new(1e-7, 0.0, 0.0);
        assert_eq!(
            axis_rotation([(tiny, tiny), (tiny, tiny)]),
            Err(AxisRotationError::NoMotion)
        );
        assert_eq!(axis_rotation([]), Err(AxisRotationError::NoMotion));
        let big = Vector3::new(3.0, 0.0, 0.0);
        assert_eq!(
            axis_rotation([(big, big)]),
            Err(AxisRotationError::NoMotion)
        );
    }

    #[test]
    fn motion_pairs_are_all_pairs_up_to_40_then_linear_strides() {
        assert_eq!(motion_pairs(3), vec![(0, 1), (0, 2), (1, 2)]);
        assert_eq!(motion_pairs(40).len(), 40 * 39 / 2);
        let p = motion_pairs(100);
        // strides 1, 2, 5, 11, 33, 50: six pairs per pose
        assert_eq!(p.len(), 600);
        assert!(p.iter().all(|&(i, j)| i != j && i < 100 && j < 100));
        assert!(motion_pairs(0).is_empty() && motion_pairs(1).is_empty());
    }
}
