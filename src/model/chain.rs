//! The serial chain: the one internal form of every robot model (SI units).
//!
//! A chain is a list of movable joints. Joint `k` sits at `origin` expressed in the frame of
//! joint `k-1` *after* its motion (for `k = 0`: in the base frame); it moves about/along its
//! unit `axis` given in its own origin frame. Fixed joints of a URDF are folded into the next
//! origin (or into `tip`). `tip` is the transform from the last joint's moving frame to the
//! tip (flange) link; the tool point (TCP) lies in the tip frame.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Kind of a movable joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis by q (rad).
    Revolute,
    /// Translation along the axis by q (m).
    Prismatic,
}

/// A movable joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Joint name (from the URDF or the DH table).
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Unit axis in the joint's origin frame.
    pub axis: Vector3<f64>,
    /// Pose of the joint frame in the previous joint's moving frame (or the base).
    pub origin: Isometry3<f64>,
    /// Lower limit (rad or m), if any.
    pub lower: Option<f64>,
    /// Upper limit (rad or m), if any.
    pub upper: Option<f64>,
}

/// A serial kinematic chain.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// Robot name.
    pub name: String,
    /// Name of the base link (URDF) or `base_link` (DH).
    pub base_link: String,
    /// Name of the tip link (URDF) or `link_<n>` (DH).
    pub tip_link: String,
    /// Movable joints, base to tip.
    pub joints: Vec<Joint>,
    /// From the last joint's moving frame to the tip link.
    pub tip: Isometry3<f64>,
    /// Tool point (TCP) in the tip frame, if the model file gives one.
    pub tool: Option<Vector3<f64>>,
}

impl Chain {
    /// Number of movable joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Joint names in chain order.
    pub fn joint_names(&self) -> Vec<String> {
        self.joints.iter().map(|j| j.name.clone()).collect()
    }

    /// Pose of the tip frame for joint values `q` (direct, unoptimised: the reference the
    /// kinematics module is tested against).
    pub fn tip_pose(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (j, &qj) in self.joints.iter().zip(q) {
            t *= j.origin;
            t *= joint_motion(j.kind, &j.axis, qj);
        }
        t * self.tip
    }

    /// The tool point in the base frame (tip origin if there is no tool).
    pub fn tool_point(&self, q: &[f64]) -> Vector3<f64> {
        let tcp = self.tool.unwrap_or_else(Vector3::zeros);
        (self.tip_pose(q) * nalgebra::Point3::from(tcp)).coords
    }
}

/// The motion of a joint by `q` about/along `axis`.
pub fn joint_motion(kind: JointKind, axis: &Vector3<f64>, q: f64) -> Isometry3<f64> {
    match kind {
        JointKind::Revolute => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_scaled_axis(axis * q),
        ),
        JointKind::Prismatic => {
            Isometry3::from_parts(Translation3::from(axis * q), UnitQuaternion::identity())
        }
    }
}

/// Isometry from URDF-style `xyz` and `rpy` (fixed-axis roll, pitch, yaw: R = Rz(y) Ry(p) Rx(r)).
pub fn iso_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// URDF-style `xyz` and `rpy` of an isometry (inverse of [`iso_from_xyz_rpy`]).
pub fn xyz_rpy_of(iso: &Isometry3<f64>) -> ([f64; 3], [f64; 3]) {
    let t = iso.translation.vector;
    let (r, p, y) = iso.rotation.euler_angles();
    ([t.x, t.y, t.z], [r, p, y])
}
