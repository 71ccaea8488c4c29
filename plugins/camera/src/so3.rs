//! Rotations and rigid transforms of the camera plugin: URDF rpy (the SDK's, with
//! derivatives) and its inverse, the rotation vector (log) and exp, the nearest rotation.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

pub use kincal_plugin_sdk::geometry::rotation_rpy;

/// A rigid transform `x -> r x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation.
    pub r: Matrix3<f64>,
    /// Translation.
    pub t: Vector3<f64>,
}

impl Rigid {
    /// The transform of `xyz` and URDF `rpy`.
    pub fn of(xyz: &[f64], rpy: &[f64]) -> Rigid {
        Rigid {
            r: rotation_rpy(rpy[0], rpy[1], rpy[2])[0],
            t: Vector3::new(xyz[0], xyz[1], xyz[2]),
        }
    }
    /// `x, y, z, roll, pitch, yaw` of the transform.
    pub fn params(&self) -> [f64; 6] {
        let a = rpy_of(&self.r);
        [self.t.x, self.t.y, self.t.z, a[0], a[1], a[2]]
    }
    /// The inverse.
    pub fn inverse(&self) -> Rigid {
        let rt = self.r.transpose();
        Rigid {
            r: rt,
            t: -(rt * self.t),
        }
    }
    /// `self * other`.
    pub fn then(&self, other: &Rigid) -> Rigid {
        Rigid {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }
    /// The image of a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }
}

/// `(roll, pitch, yaw)` of a rotation (URDF convention, the inverse of [`rotation_rpy`]).
pub fn rpy_of(r: &Matrix3<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = Rotation3::from_matrix_unchecked(*r).euler_angles();
    [roll, pitch, yaw]
}

/// The rotation vector (`|phi| <= pi`) of a rotation.
pub fn log(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let s = v.norm();
    if s < 1e-8 {
        return v * (2.0 / w) * (1.0 - s * s / (3.0 * w * w));
    }
    v * (2.0 * s.atan2(w) / s)
}

/// The rotation of a rotation vector.
pub fn exp(v: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*v).into_inner()
}

/// The rotation nearest (Frobenius) to `m` (`None` if the SVD fails).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (u * vt).determinant().signum();
    Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt)
}
