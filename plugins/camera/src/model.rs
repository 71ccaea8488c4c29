//! The camera model: pinhole with OpenCV's distortion (`k1, k2, p1, p2, k3`, the
//! `plumb_bob` model of ROS), the mount of the camera and the target's corner points.
//!
//! Projection (DESIGN.md, OpenCV): a point `X_c = (X, Y, Z)` in the camera optical frame (ROS:
//! z forward, x right, y down) has `x = X/Z`, `y = Y/Z`, `r2 = x^2 + y^2`,
//! `x' = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)`,
//! `y' = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 y^2) + 2 p2 x y`,
//! `u = fx x' + cx`, `v = fy y' + cy` (pixels, origin at the centre of the top-left pixel).

use nalgebra::{Matrix2x3, SMatrix, Vector2, Vector3};
use std::collections::BTreeMap;

/// Names of the intrinsic parameters in the order of [`Intrinsics::to_array`] and of the
/// columns of [`Projection::d_intrinsics`].
pub const INTRINSICS: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// The intrinsics of a camera: focal lengths and principal point (pixels), OpenCV distortion
/// `dist = [k1, k2, p1, p2, k3]` and the image size (pixels; 0 where unknown).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point, x (px).
    pub cx: f64,
    /// Principal point, y (px).
    pub cy: f64,
    /// Distortion `k1, k2, p1, p2, k3` (dimensionless).
    pub dist: [f64; 5],
    /// Image width (px; 0: unknown).
    pub width: u32,
    /// Image height (px; 0: unknown).
    pub height: u32,
}

impl Intrinsics {
    /// `fx, fy, cx, cy, k1, k2, p1, p2, k3` ([`INTRINSICS`]).
    pub fn to_array(&self) -> [f64; 9] {
        let d = self.dist;
        [
            self.fx, self.fy, self.cx, self.cy, d[0], d[1], d[2], d[3], d[4],
        ]
    }

    /// The intrinsics of `fx, fy, cx, cy, k1, k2, p1, p2, k3` with the image size
    /// `width x height`.
    pub fn from_array(a: &[f64; 9], width: u32, height: u32) -> Intrinsics {
        Intrinsics {
            fx: a[0],
            fy: a[1],
            cx: a[2],
            cy: a[3],
            dist: [a[4], a[5], a[6], a[7], a[8]],
            width,
            height,
        }
    }
}

/// A projected point with its derivatives ([`project_jacobian`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// The pixel `(u, v)`.
    pub uv: Vector2<f64>,
    /// `d(u, v) / d(X, Y, Z)` (the point in the camera frame).
    pub d_point: Matrix2x3<f64>,
    /// `d(u, v) / d(fx, fy, cx, cy, k1, k2, p1, p2, k3)`.
    pub d_intrinsics: SMatrix<f64, 2, 9>,
}

/// The pixel of the point `p_cam` (camera optical frame), `None` when it is not in front of
/// the camera (`Z <= 0`, or not finite).
pub fn project(k: &Intrinsics, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
    project_jacobian(k, p_cam).map(|p| p.uv)
}

/// The pixel of the point `p_cam` with its exact derivatives with respect to the point and to
/// the intrinsics; `None` when the point is not in front of the camera (`Z <= 0`).
pub fn project_jacobian(k: &Intrinsics, p_cam: &Vector3<f64>) -> Option<Projection> {
    let z = p_cam.z;
    if !(z > 0.0 && p_cam.iter().all(|v| v.is_finite())) {
        return None;
    }
    let (x, y) = (p_cam.x / z, p_cam.y / z);
    let [k1, k2, p1, p2, k3] = k.dist;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    // d radial / d r2
    let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    // d(x', y') / d(x, y)
    let dxx = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
    let dxy = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
    let dyx = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
    let dyy = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
    // d(x, y) / d(X, Y, Z)
    let iz = 1.0 / z;
    let dn = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
    let dd = nalgebra::Matrix2::new(k.fx * dxx, k.fx * dxy, k.fy * dyx, k.fy * dyy);
    let (r4, r6) = (r2 * r2, r2 * r2 * r2);
    let mut di = SMatrix::<f64, 2, 9>::zeros();
    di[(0, 0)] = xd;
    di[(1, 1)] = yd;
    di[(0, 2)] = 1.0;
    di[(1, 3)] = 1.0;
    for (c, r) in [(4, r2), (5, r4), (8, r6)] {
        di[(0, c)] = k.fx * x * r;
        di[(1, c)] = k.fy * y * r;
    }
    di[(0, 6)] = k.fx * 2.0 * x * y;
    di[(1, 6)] = k.fy * (r2 + 2.0 * y * y);
    di[(0, 7)] = k.fx * (r2 + 2.0 * x * x);
    di[(1, 7)] = k.fy * 2.0 * x * y;
    Some(Projection {
        uv: Vector2::new(k.fx * xd + k.cx, k.fy * yd + k.cy),
        d_point: dd * dn,
        d_intrinsics: di,
    })
}

/// Where the camera is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mount {
    /// On the tip link, looking at a target fixed in the cell: the camera frame is given in
    /// the tip frame, the target frame in the base frame.
    EyeInHand,
    /// Fixed in the cell, looking at a target on the tip link: the camera frame is given in
    /// the base frame, the target frame in the tip frame.
    EyeToHand,
}

impl Mount {
    /// The config spelling: `eye-in-hand` or `eye-to-hand`.
    pub fn name(self) -> &'static str {
        match self {
            Mount::EyeInHand => "eye-in-hand",
            Mount::EyeToHand => "eye-to-hand",
        }
    }
}

/// The target's corners in the target frame (m).
#[derive(Debug, Clone, PartialEq)]
pub enum TargetModel {
    /// A planar grid of `cols x rows` inner corners `square` apart: corner `id = row * cols +
    /// col` at `(col, row, 0) * square`.
    Grid {
        /// Inner corners per row.
        cols: u32,
        /// Rows of inner corners.
        rows: u32,
        /// Side of a square (m).
        square: f64,
    },
    /// Corners by id (a point list).
    Points(BTreeMap<u32, Vector3<f64>>),
}

impl TargetModel {
    /// The point of corner `id` in the target frame, `None` if the target has no such corner.
    pub fn point(&self, id: u32) -> Option<Vector3<f64>> {
        match self {
            TargetModel::Grid { cols, rows, square } => {
                let n = u64::from(*cols) * u64::from(*rows);
                if *cols == 0 || u64::from(id) >= n {
                    return None;
                }
                let (c, r) = (id % cols, id / cols);
                Some(Vector3::new(f64::from(c), f64::from(r), 0.0) * *square)
            }
            TargetModel::Points(p) => p.get(&id).copied(),
        }
    }

    /// Every corner id, ascending.
    pub fn ids(&self) -> Vec<u32> {
        match self {
            TargetModel::Grid { cols, rows, .. } => (0..cols.saturating_mul(*rows)).collect(),
            TargetModel::Points(p) => p.keys().copied().collect(),
        }
    }

    /// Whether every corner lies in the plane `z = 0` of the target frame (a grid; a point list
    /// whose `z` are all 0).
    pub fn is_planar(&self) -> bool {
        match self {
            TargetModel::Grid { .. } => true,
            TargetModel::Points(p) => p.values().all(|v| v.z == 0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Intrinsics {
        Intrinsics {
            fx: 900.0,
            fy: 880.0,
            cx: 640.0,
            cy: 480.0,
            dist: [-0.2, 0.05, 0.001, -0.0005, 0.01],
            width: 1280,
            height: 960,
        }
    }

    #[test]
    fn projection_matches_a_hand_computed_opencv_example() {
        // X_c = (0.1, -0.05, 0.5): x = 0.2, y = -0.1, r2 = 0.05,
        // radial = 1 - 0.2 * 0.05 + 0.05 * 0.0025 + 0.01 * 0.000125 = 0.99012625,
        // x' = 0.2 * radial + 2 * 0.001 * 0.2 * (-0.1) - 0.0005 * (0.05 + 0.08)
        //    = 0.19802525 - 0.00004 - 0.000065 = 0.19792025,
        // y' = -0.1 * radial + 0.001 * (0.05 + 0.02) + 2 * (-0.0005) * 0.2 * (-0.1)
        //    = -0.099012625 + 0.00007 + 0.00002 = -0.098922625,
        // u = 900 x' + 640 = 818.128225, v = 880 y' + 480 = 392.94809
        let uv = project(&camera(), &Vector3::new(0.1, -0.05, 0.5)).unwrap();
        assert!((uv.x - 818.128225).abs() < 1e-9, "{}", uv.x);
        assert!((uv.y - 392.94809).abs() < 1e-9, "{}", uv.y);
        // without distortion: plain pinhole
        let k = Intrinsics {
            dist: [0.0; 5],
            ..camera()
        };
        let uv = project(&k, &Vector3::new(0.1, -0.05, 0.5)).unwrap();
        assert!((uv - Vector2::new(820.0, 392.0)).norm() < 1e-12);
        // behind the camera and in its plane: no pixel
        assert!(project(&k, &Vector3::new(0.1, 0.0, -0.5)).is_none());
        assert!(project(&k, &Vector3::new(0.1, 0.0, 0.0)).is_none());
    }

    #[test]
    fn projection_jacobians_match_central_differences() {
        let k = camera();
        let h = 1e-6;
        for p in [
            Vector3::new(0.1, -0.05, 0.5),
            Vector3::new(-0.3, 0.25, 0.7),
            Vector3::new(0.0, 0.0, 1.2),
        ] {
            let j = project_jacobian(&k, &p).unwrap();
            for c in 0..3 {
                let mut d = Vector3::zeros();
                d[c] = h;
                let fd =
                    (project(&k, &(p + d)).unwrap() - project(&k, &(p - d)).unwrap()) / (2.0 * h);
                // u ~ 1e3 px: truncation h^2 |u'''| ~ 1e-12 * 1e4, roundoff 1e-13 / h = 1e-7;
                // measured below 1e-7
                assert!((fd - j.d_point.column(c)).norm() < 1e-6, "point {c}: {fd}");
            }
            let a = k.to_array();
            for c in 0..9 {
                let (mut ap, mut am) = (a, a);
                ap[c] += h;
                am[c] -= h;
                let kp = Intrinsics::from_array(&ap, 1280, 960);
                let km = Intrinsics::from_array(&am, 1280, 960);
                let fd = (project(&kp, &p).unwrap() - project(&km, &p).unwrap()) / (2.0 * h);
                assert!(
                    (fd - j.d_intrinsics.column(c)).norm() < 1e-6,
                    "intrinsic {c}: {fd} vs {}",
                    j.d_intrinsics.column(c)
                );
            }
        }
    }

    #[test]
    fn grid_ids_and_points() {
        let g = TargetModel::Grid {
            cols: 9,
            rows: 6,
            square: 0.03,
        };
        assert_eq!(g.ids().len(), 54);
        let p = g.point(9 * 2 + 4).unwrap();
        assert!((p - Vector3::new(0.12, 0.06, 0.0)).norm() < 1e-15);
        assert!(g.point(54).is_none());
        assert!(g.is_planar());
        let mut m = BTreeMap::new();
        m.insert(7, Vector3::new(0.1, 0.2, 0.3));
        let t = TargetModel::Points(m);
        assert_eq!(t.ids(), vec![7]);
        assert_eq!(t.point(7), Some(Vector3::new(0.1, 0.2, 0.3)));
        assert!(t.point(0).is_none() && !t.is_planar());
    }
}
