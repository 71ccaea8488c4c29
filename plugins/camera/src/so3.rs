//! Rotations and rigid transforms of the camera plugin: URDF rpy (the SDK's, with
//! derivatives) and its inverse, the rotation vector (log) and exp, the nearest rotation.

use nalgebra::{Matrix3, Vector3};

pub use kincal_plugin_sdk::geometry::{exp, log, nearest_rotation, rotation_rpy, rpy_of};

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
