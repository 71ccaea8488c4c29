//! Small geometric routines: best rigid alignment of corresponding point sets
//! (Kabsch without scale: the SDK's `geometry::kabsch`, shared with the tracker plugin), used
//! by validation.

use nalgebra::{Matrix3, Vector3};

/// A rigid alignment `b ~ R a + t` and its residual.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// Rotation.
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
    /// RMS distance between `R a + t` and `b`.
    pub rms: f64,
}

/// Least-squares rigid transform taking points `a` onto corresponding points `b`
/// (Kabsch: SVD of the cross-covariance, with the reflection guard). Needs >= 3 points;
/// degenerate (collinear) sets give one of the optimal rotations.
pub fn rigid_align(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Alignment> {
    let k = kincal_plugin_sdk::geometry::kabsch(a, b)?;
    let (r, t) = (k.rotation, k.translation);
    let rms = (a
        .iter()
        .zip(b)
        .map(|(p, q)| (r * p + t - q).norm_squared())
        .sum::<f64>()
        / a.len() as f64)
        .sqrt();
    Some(Alignment {
        rotation: r,
        translation: t,
        rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn recovers_a_known_transform() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let t = Vector3::new(0.1, -2.0, 0.5);
        let a: Vec<_> = (0..6)
            .map(|i| Vector3::new(i as f64, (i * i) as f64 * 0.1, (i as f64).sin()))
            .collect();
        let b: Vec<_> = a.iter().map(|p| r * p + t).collect();
        let al = rigid_align(&a, &b).unwrap();
        assert!(
            (al.rotation - r).norm() < 1e-12
                && (al.translation - t).norm() < 1e-12
                && al.rms < 1e-12
        );
    }
}
