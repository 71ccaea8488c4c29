//! SO(3) helpers of the pose measurement: URDF rpy with its derivatives, the rotation vector
//! (log) of a rotation matrix, the inverse right Jacobian of the log, and the chordal mean.

use nalgebra::{Matrix3, Vector3};

pub use kincal_plugin_sdk::geometry::{log, nearest_rotation, rotation_rpy, rpy_of};

/// The vector `v` of the skew matrix `[v]x` (of the antisymmetric part of `m`).
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5
}

/// The inverse right Jacobian of SO(3) at `phi`: `log(exp([phi]x) exp([d]x)) = phi +
/// jr_inv(phi) d + O(|d|^2)`, exact for every `|phi| < pi`.
pub fn jr_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t = phi.norm();
    let k = phi.cross_matrix();
    // (1/t^2 - (1 + cos t) / (2 t sin t)), series 1/12 + t^2/720 near 0
    let c = if t < 1e-4 {
        1.0 / 12.0 + t * t / 720.0
    } else {
        1.0 / (t * t) - (1.0 + t.cos()) / (2.0 * t * t.sin())
    };
    Matrix3::identity() + k * 0.5 + k * k * c
}

/// The chordal mean of rotations (`None` for none, or a degenerate sum).
pub fn chordal_mean<'a>(rs: impl IntoIterator<Item = &'a Matrix3<f64>>) -> Option<Matrix3<f64>> {
    let mut sum = Matrix3::zeros();
    let mut n = 0;
    for r in rs {
        sum += r;
        n += 1;
    }
    if n == 0 {
        return None;
    }
    nearest_rotation(&sum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn exp(v: Vector3<f64>) -> Matrix3<f64> {
        Rotation3::new(v).into_inner()
    }

    #[test]
    fn rpy_matches_nalgebra_and_its_derivatives_match_differences() {
        let (r, p, y) = (0.3, -0.4, 1.2);
        let [m, dr, dp, dy] = rotation_rpy(r, p, y);
        let na = Rotation3::from_euler_angles(r, p, y).into_inner();
        assert!((m - na).norm() < 1e-14);
        let back = rpy_of(&m);
        assert!((back[0] - r).abs() + (back[1] - p).abs() + (back[2] - y).abs() < 1e-13);
        let h = 1e-6;
        for (k, d) in [dr, dp, dy].iter().enumerate() {
            let mut a = [r, p, y];
            let mut b = [r, p, y];
            a[k] += h;
            b[k] -= h;
            let fd =
                (rotation_rpy(a[0], a[1], a[2])[0] - rotation_rpy(b[0], b[1], b[2])[0]) / (2.0 * h);
            // central difference: truncation ~h^2/6 = 2e-13, roundoff ~1e-16/h = 1e-10
            assert!((fd - d).norm() < 1e-9, "angle {k}");
        }
    }

    #[test]
    fn jr_inv_is_the_derivative_of_log_under_a_right_perturbation() {
        let h = 1e-6;
        for (t, axis) in [
            (1e-7, Vector3::new(1.0, 2.0, -1.0)),
            (0.2, Vector3::new(0.1, -0.7, 0.3)),
            (2.9, Vector3::new(-0.4, 0.2, 0.9)),
        ] {
            let phi = axis.normalize() * t;
            let e = exp(phi);
            let j = jr_inv(&phi);
            for c in 0..3 {
                let mut d = Vector3::zeros();
                d[c] = h;
                let fd = (log(&(e * exp(d))) - log(&(e * exp(-d)))) / (2.0 * h);
                // truncation ~h^2 |d^3 log| (~1e-11 at 2.9 rad), roundoff ~1e-16 / h = 1e-10
                assert!((fd - j.column(c)).norm() < 1e-8, "t = {t}, c = {c}");
            }
        }
    }

    #[test]
    fn chordal_mean_of_symmetric_perturbations_is_the_centre() {
        let c = Rotation3::from_euler_angles(0.4, -1.0, 2.0).into_inner();
        let rs: Vec<Matrix3<f64>> = [Vector3::x(), Vector3::y(), Vector3::z()]
            .iter()
            .flat_map(|a| [c * exp(a * 0.1), c * exp(-a * 0.1)])
            .collect();
        let m = chordal_mean(&rs).unwrap();
        assert!((m - c).norm() < 1e-14);
        // and a reflection-free projection
        assert!((m.determinant() - 1.0).abs() < 1e-14);
    }
}
