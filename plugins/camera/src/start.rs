//! The closed-form start of a camera measurement ([`camera_poses`], [`hand_eye`],
//! [`target_frame`]), with the nominal robot:
//!
//! 1. per image, the target-to-camera pose: for a planar target (a grid, a point list with
//!    `z = 0`) from the homography of the target plane (normalised DLT, [`homography`]); for a
//!    3D point list by the DLT of the projection matrix ([`dlt_pose`]);
//! 2. when the intrinsics are not given, `fx, fy, cx, cy` from the homographies of a planar
//!    target (Zhang's method with zero skew, [`zhang`]) with the distortion at 0, then
//!    `fx, fy, cx, cy, k1, k2` and the per-image poses refined together on the pixels
//!    ([`refine`], as OpenCV's `calibrateCamera`); given intrinsics (with distortion)
//!    undistort the pixels first ([`undistort`]);
//! 3. the camera frame by hand-eye `A X = X B` over pairs of images ([`hand_eye`], Park and
//!    Martin: the rotation from the rotation vectors by orthogonal Procrustes, the SDK's
//!    [`kincal_plugin_sdk::geometry::axis_rotation`], then the translation by linear least
//!    squares);
//! 4. the target frame as the mean over the images (chordal mean of the rotations).
//!
//! Every step is exact on exact data (the refinement leaves an exact start where it is).

use crate::model::{Intrinsics, Mount, project_jacobian};
use crate::so3::{Rigid, exp, log, nearest_rotation};
use kincal_plugin_sdk::PluginError;
use kincal_plugin_sdk::geometry::{MAX_PAIR_ANGLE, axis_rotation, motion_pairs};
use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, Vector2, Vector3};

/// RMS disagreement (rad) of the hand-eye rotations `log A - R_X log B` above which the images
/// are taken not to fit the mount: 3 deg, far above the orientation error of a nominal robot
/// (mrad) and far below what a wrong mount leaves (tens of degrees).
pub const MAX_HAND_EYE_RMS: f64 = 0.05;

fn data(msg: String) -> PluginError {
    PluginError::Data(msg)
}

/// The normalised image coordinates `(x, y)` (distortion removed) of the pixel `uv`: the
/// inverse of [`crate::model::project`] up to the division by `Z`, by fixed-point iteration
/// (converges for the distortion of real lenses; 50 iterations, stops at 1e-15).
pub fn undistort(k: &Intrinsics, uv: &Vector2<f64>) -> Vector2<f64> {
    let xd = Vector2::new((uv.x - k.cx) / k.fx, (uv.y - k.cy) / k.fy);
    let [k1, k2, p1, p2, k3] = k.dist;
    if k.dist.iter().all(|d| *d == 0.0) {
        return xd;
    }
    let mut p = xd;
    for _ in 0..50 {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let next = Vector2::new((xd.x - dx) / radial, (xd.y - dy) / radial);
        let step = (next - p).norm();
        p = next;
        if step < 1e-15 {
            break;
        }
    }
    p
}

/// The right singular vector of the smallest singular value of `a` (rows padded with zeros to
/// at least the column count, so the null vector of a short system is found).
fn null_vector(a: DMatrix<f64>) -> Option<DVector<f64>> {
    let (n, m) = a.shape();
    let a = if n < m {
        a.resize_vertically(m, 0.0)
    } else {
        a
    };
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    let (i, _) = (svd.singular_values.iter().enumerate()).min_by(|x, y| x.1.total_cmp(y.1))?;
    Some(vt.row(i).transpose())
}

/// The similarity moving the centroid of `p` to 0 and their mean distance to `sqrt 2`
/// (Hartley's normalisation) as a 3x3 homogeneous matrix.
fn normaliser(p: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = p.len() as f64;
    let c = p.iter().sum::<Vector2<f64>>() / n;
    let d = p.iter().map(|q| (q - c).norm()).sum::<f64>() / n;
    let s = if d > 0.0 { 2f64.sqrt() / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

fn apply_h(h: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

/// The homography `H` with `dst ~ H src` (normalised DLT, at least 4 points; `None` for a
/// degenerate set), scaled to `H[(2, 2)] = 1` where possible.
pub fn homography(src: &[Vector2<f64>], dst: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if src.len() != dst.len() || src.len() < 4 {
        return None;
    }
    let (ts, td) = (normaliser(src), normaliser(dst));
    let mut a = DMatrix::zeros(2 * src.len(), 9);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let (s, d) = (apply_h(&ts, s), apply_h(&td, d));
        let (x, y, u, v) = (s.x, s.y, d.x, d.y);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for c in 0..9 {
            a[(2 * i, c)] = r0[c];
            a[(2 * i + 1, c)] = r1[c];
        }
    }
    let h = null_vector(a)?;
    let hn = Matrix3::from_row_slice(h.as_slice());
    let h = td.try_inverse()? * hn * ts;
    let s = if h[(2, 2)].abs() > 1e-12 * h.norm() {
        h[(2, 2)]
    } else {
        h.norm()
    };
    let h = h / s;
    h.iter().all(|v| v.is_finite()).then_some(h)
}

/// `fx, fy, cx, cy` from the homographies `hs` (target plane to pixels) of at least two images
/// of a planar target in different orientations (Zhang 2000, with zero skew), the pixels
/// normalised by the image size `width x height` for conditioning.
pub fn zhang(hs: &[Matrix3<f64>], width: u32, height: u32) -> Result<[f64; 4], PluginError> {
    let (w, h) = (f64::from(width), f64::from(height));
    let s = w.max(h);
    // N: pixels -> normalised pixels, K = N^-1 K_n
    let n = Matrix3::new(
        1.0 / s,
        0.0,
        -w / (2.0 * s),
        0.0,
        1.0 / s,
        -h / (2.0 * s),
        0.0,
        0.0,
        1.0,
    );
    let fail = || {
        data(
            "the intrinsics cannot be estimated from the images (Zhang's method needs the target seen in at least 3 clearly different orientations, tilted against the image plane); give `intrinsics` start values or add tilted views".into(),
        )
    };
    if hs.len() < 2 {
        return Err(fail());
    }
    // b = (B11, B22, B13, B23, B33) with B12 = 0 (zero skew)
    let v = |hn: &Matrix3<f64>, i: usize, j: usize| -> [f64; 5] {
        let (a, b) = (hn.column(i), hn.column(j));
        [
            a[0] * b[0],
            a[1] * b[1],
            a[2] * b[0] + a[0] * b[2],
            a[2] * b[1] + a[1] * b[2],
            a[2] * b[2],
        ]
    };
    let mut a = DMatrix::zeros(2 * hs.len(), 5);
    for (k, hm) in hs.iter().enumerate() {
        let hn = n * hm;
        let hn = hn / hn.norm();
        let (v12, v11, v22) = (v(&hn, 0, 1), v(&hn, 0, 0), v(&hn, 1, 1));
        for c in 0..5 {
            a[(2 * k, c)] = v12[c];
            a[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    let b = null_vector(a).ok_or_else(fail)?;
    let b = if b[0] < 0.0 { -b } else { b };
    let (b11, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4]);
    let v0 = -b23 / b22;
    let lambda = b33 - b13 * b13 / b11 + v0 * b23;
    let (alpha, beta) = ((lambda / b11).sqrt(), (lambda / b22).sqrt());
    let u0 = -b13 / b11;
    let k = [s * alpha, s * beta, s * u0 + w / 2.0, s * v0 + h / 2.0];
    if k.iter().all(|x| x.is_finite()) && b11 > 0.0 && b22 > 0.0 && lambda > 0.0 {
        Ok(k)
    } else {
        Err(fail())
    }
}

/// The target-to-camera pose from the homography `h` of the target plane to normalised image
/// coordinates (`[r1 r2 t] ~ h`, the target in front of the camera).
pub fn pose_from_homography(h: &Matrix3<f64>) -> Option<Rigid> {
    let (h1, h2, h3) = (h.column(0), h.column(1), h.column(2));
    let mut l = 2.0 / (h1.norm() + h2.norm());
    if h3.z * l < 0.0 {
        l = -l;
    }
    let (r1, r2) = (h1 * l, h2 * l);
    let m = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let r = nearest_rotation(&m)?;
    Some(Rigid { r, t: h3 * l })
}

/// The target-to-camera pose of a 3D point list from normalised image coordinates `x` (the
/// DLT of `[R | t]`, at least 6 points not in one plane), `None` for a degenerate set.
pub fn dlt_pose(p: &[Vector3<f64>], x: &[Vector2<f64>]) -> Option<Rigid> {
    let n = p.len();
    if n < 6 || x.len() != n {
        return None;
    }
    let c = p.iter().sum::<Vector3<f64>>() / n as f64;
    let d = p.iter().map(|q| (q - c).norm()).sum::<f64>() / n as f64;
    if d <= 0.0 {
        return None;
    }
    let s = 3f64.sqrt() / d;
    let mut a = DMatrix::zeros(2 * n, 12);
    for (i, (q, xi)) in p.iter().zip(x).enumerate() {
        let q = (q - c) * s;
        let h = [q.x, q.y, q.z, 1.0];
        for k in 0..4 {
            a[(2 * i, k)] = h[k];
            a[(2 * i, 8 + k)] = -xi.x * h[k];
            a[(2 * i + 1, 4 + k)] = h[k];
            a[(2 * i + 1, 8 + k)] = -xi.y * h[k];
        }
    }
    let v = null_vector(a)?;
    // P' = [M' | m'] acts on s (X - c): P = [s M' | m' - s M' c]
    let mp = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    let tp = Vector3::new(v[3], v[7], v[11]);
    let m = mp * s;
    let t = tp - m * c;
    let det = m.determinant();
    if !(det.is_finite() && det != 0.0) {
        return None;
    }
    let scale = det.signum() * det.abs().cbrt();
    let r = nearest_rotation(&(m / scale))?;
    Some(Rigid { r, t: t / scale })
}

fn not_observable(what: &str) -> PluginError {
    data(format!(
        "the camera frame (hand-eye) is not observable: the tool orientations of the images {what}; add images taken with the tool turned about at least two different axes (tilt the wrist as well as turning the last joint)"
    ))
}

/// The relative motions `(A, B)` of the image pairs
/// ([`kincal_plugin_sdk::geometry::motion_pairs`]): `A = F_j^-1 F_i`
/// (eye-in-hand) or `F_j F_i^-1` (eye-to-hand) of the tip poses `f`, `B = T_j T_i^-1` of the
/// target-in-camera poses `t`.
fn relative(f: &[Rigid], t: &[Rigid], mount: Mount) -> Vec<(Rigid, Rigid)> {
    motion_pairs(f.len())
        .into_iter()
        .map(|(i, j)| {
            let a = match mount {
                Mount::EyeInHand => f[j].inverse().then(&f[i]),
                Mount::EyeToHand => f[j].then(&f[i].inverse()),
            };
            (a, t[j].then(&t[i].inverse()))
        })
        .collect()
}

/// The RMS (rad) of `log A - R_X log B` over the pairs used by the hand-eye rotation, with
/// their count.
fn disagreement(rel: &[(Rigid, Rigid)], rx: &Matrix3<f64>) -> (f64, usize) {
    let (mut ss, mut m) = (0.0, 0);
    for (a, b) in rel {
        let (la, lb) = (log(&a.r), log(&b.r));
        if la.norm().max(lb.norm()) <= MAX_PAIR_ANGLE {
            ss += (la - rx * lb).norm_squared();
            m += 1;
        }
    }
    ((ss / m.max(1) as f64).sqrt(), m)
}

/// The RMS disagreement (rad) of the hand-eye rotations `log A - R_X log B` of the images
/// (tip poses `f`, target-in-camera poses `t`) for the camera rotation `rx`: what
/// [`hand_eye`] compares with [`MAX_HAND_EYE_RMS`].
pub fn hand_eye_rms(f: &[Rigid], t: &[Rigid], mount: Mount, rx: &Matrix3<f64>) -> f64 {
    disagreement(&relative(f, t, mount), rx).0
}

/// The camera frame `X` from the tip poses `f` and the target-in-camera poses `t` of the
/// images: hand-eye `A X = X B` with `A = F_j^-1 F_i` (eye-in-hand) or `F_j F_i^-1`
/// (eye-to-hand) and `B = T_j T_i^-1` (Park and Martin: the rotation by
/// [`kincal_plugin_sdk::geometry::axis_rotation`], then the translation).
pub fn hand_eye(f: &[Rigid], t: &[Rigid], mount: Mount) -> Result<Rigid, PluginError> {
    let rel = relative(f, t, mount);
    let rx = axis_rotation(rel.iter().map(|(a, b)| (log(&a.r), log(&b.r))))
        .map_err(|e| not_observable(e.what()))?;
    // the rotations must agree: a wrong mount leaves radians, the nominal robot mrad
    let (rms, m) = disagreement(&rel, &rx);
    if rms > MAX_HAND_EYE_RMS {
        return Err(data(format!(
            "the images do not fit `mount: {}`: the hand-eye rotations disagree by {:.1} deg RMS over {m} image pairs (a consistent camera gives about the robot's orientation error); check `mount` (is the camera on the tip link or fixed in the cell?), the joint columns and that each image's rows carry the joints of its robot pose",
            mount.name(),
            rms.to_degrees()
        )));
    }
    // (R_A - I) t_X = R_X t_B - t_A
    let (mut n, mut g) = (Matrix3::zeros(), Vector3::zeros());
    for (a, b) in &rel {
        let m = a.r - Matrix3::identity();
        n += m.transpose() * m;
        g += m.transpose() * (rx * b.t - a.t);
    }
    let ev = n.symmetric_eigenvalues();
    if ev.min() <= 1e-9 * ev.max() {
        return Err(not_observable(
            "change about one axis only (the camera offset along it is not fixed)",
        ));
    }
    let tx = n
        .cholesky()
        .map(|c| c.solve(&g))
        .ok_or_else(|| not_observable("do not fix the translation"))?;
    Ok(Rigid { r: rx, t: tx })
}

/// The target frame from the camera frame `c`, the tip poses `f` and the target-in-camera
/// poses `t`: the mean of `F_i C T_i` (eye-in-hand: the target in the base frame) or of
/// `F_i^-1 C T_i` (eye-to-hand: in the tip frame), rotations by their chordal mean.
pub fn target_frame(c: &Rigid, f: &[Rigid], t: &[Rigid], mount: Mount) -> Option<Rigid> {
    let each: Vec<Rigid> = f
        .iter()
        .zip(t)
        .map(|(fi, ti)| match mount {
            Mount::EyeInHand => fi.then(c).then(ti),
            Mount::EyeToHand => fi.inverse().then(c).then(ti),
        })
        .collect();
    let n = each.len() as f64;
    let r = nearest_rotation(&each.iter().map(|e| e.r).sum::<Matrix3<f64>>())?;
    let t = each.iter().map(|e| e.t).sum::<Vector3<f64>>() / n;
    Some(Rigid { r, t })
}

/// The images as the start sees them: target points and pixels of each.
pub struct View<'a> {
    /// Target points (target frame) per image.
    pub points: Vec<&'a [Vector3<f64>]>,
    /// Pixels per image.
    pub uv: Vec<&'a [Vector2<f64>]>,
    /// Image labels (for messages).
    pub names: Vec<&'a str>,
}

/// The intrinsics and the target-in-camera pose of every image: with `given` intrinsics
/// (undistorted pixels) or else estimated from the homographies (Zhang, distortion 0; needs a
/// planar target) and refined with `k1, k2` on the pixels ([`refine`]).
pub fn camera_poses(
    view: &View<'_>,
    planar: bool,
    given: Option<&Intrinsics>,
    width: u32,
    height: u32,
) -> Result<(Intrinsics, Vec<Rigid>), PluginError> {
    let k = match given {
        Some(k) => *k,
        None => {
            if !planar {
                return Err(data(
                    "the intrinsics of a camera looking at a 3D point list cannot start in closed form: give `intrinsics` start values (fx, fy, cx, cy), or use a planar target".into(),
                ));
            }
            let mut hs = Vec::with_capacity(view.points.len());
            for (i, (p, uv)) in view.points.iter().zip(&view.uv).enumerate() {
                let src: Vec<Vector2<f64>> = p.iter().map(|q| q.xy()).collect();
                hs.push(homography(&src, uv).ok_or_else(|| degenerate(view.names[i]))?);
            }
            let [fx, fy, cx, cy] = zhang(&hs, width, height)?;
            Intrinsics {
                fx,
                fy,
                cx,
                cy,
                dist: [0.0; 5],
                width,
                height,
            }
        }
    };
    let mut poses = Vec::with_capacity(view.points.len());
    for (i, (p, uv)) in view.points.iter().zip(&view.uv).enumerate() {
        let x: Vec<Vector2<f64>> = uv.iter().map(|q| undistort(&k, q)).collect();
        let pose = if planar {
            let src: Vec<Vector2<f64>> = p.iter().map(|q| q.xy()).collect();
            homography(&src, &x).and_then(|h| pose_from_homography(&h))
        } else {
            dlt_pose(p, &x)
        };
        poses.push(pose.ok_or_else(|| degenerate(view.names[i]))?);
    }
    if given.is_none() {
        return Ok(refine(view, &k, &poses));
    }
    Ok((k, poses))
}

/// Free parameters of the intrinsics in [`refine`]: `fx, fy, cx, cy, k1, k2` (the first six of
/// [`Intrinsics::to_array`]); `p1, p2, k3` are left to the full solve.
const REFINED: usize = 6;

/// Most Levenberg-Marquardt iterations of [`refine`] (it converges in about ten from Zhang's
/// start on a real lens).
const REFINE_ITERATIONS: usize = 100;

/// The reprojection cost (sum of squared pixel residuals) of the images at the intrinsics `k`
/// and target-in-camera poses `poses`, with the normal equations `J^T J`, `J^T r` of the
/// parameters of [`refine`] (`REFINED` intrinsics, then per image a rotation increment
/// `exp(w) R` and a translation increment); `None` when a corner is behind the camera.
pub(crate) fn normal_equations(
    view: &View<'_>,
    k: &Intrinsics,
    poses: &[Rigid],
) -> Option<(f64, DMatrix<f64>, DVector<f64>)> {
    let n = REFINED + 6 * poses.len();
    let (mut a, mut g, mut cost) = (DMatrix::zeros(n, n), DVector::zeros(n), 0.0);
    for (i, pose) in poses.iter().enumerate() {
        let at = REFINED + 6 * i;
        for (p, uv) in view.points[i].iter().zip(view.uv[i]) {
            let rp = pose.r * p;
            let pr = project_jacobian(k, &(rp + pose.t))?;
            let e = pr.uv - uv;
            cost += e.norm_squared();
            // d X / d w = -[R p]x, d X / d t = I
            let mut j = SMatrix::<f64, 2, 12>::zeros();
            j.fixed_view_mut::<2, REFINED>(0, 0)
                .copy_from(&pr.d_intrinsics.fixed_view::<2, REFINED>(0, 0));
            j.fixed_view_mut::<2, 3>(0, 6)
                .copy_from(&(-pr.d_point * rp.cross_matrix()));
            j.fixed_view_mut::<2, 3>(0, 9).copy_from(&pr.d_point);
            let jtj = j.transpose() * j;
            let jte = j.transpose() * e;
            let idx = |c: usize| if c < REFINED { c } else { at + c - REFINED };
            for r in 0..12 {
                g[idx(r)] += jte[r];
                for c in 0..12 {
                    a[(idx(r), idx(c))] += jtj[(r, c)];
                }
            }
        }
    }
    Some((cost, a, g))
}

/// The intrinsics and poses moved by the step `d` of [`normal_equations`]' parameters.
pub(crate) fn moved(k: &Intrinsics, poses: &[Rigid], d: &DVector<f64>) -> (Intrinsics, Vec<Rigid>) {
    let mut x = k.to_array();
    for (v, dv) in x.iter_mut().zip(d.iter()).take(REFINED) {
        *v += dv;
    }
    let moved = (poses.iter().enumerate())
        .map(|(i, p)| {
            let at = REFINED + 6 * i;
            let w = Vector3::new(d[at], d[at + 1], d[at + 2]);
            Rigid {
                r: exp(&w) * p.r,
                t: p.t + Vector3::new(d[at + 3], d[at + 4], d[at + 5]),
            }
        })
        .collect();
    (Intrinsics::from_array(&x, k.width, k.height), moved)
}

/// The camera alone refined after Zhang's closed form, as OpenCV's `calibrateCamera` does:
/// `fx, fy, cx, cy, k1, k2` and the target-in-camera pose of every image by
/// Levenberg-Marquardt (Marquardt's diagonal scaling) on the pixel residuals, from `k` and
/// `poses`. Zhang's start has no distortion; on a real lens that biases the per-image poses
/// and with them the hand-eye rotations by degrees, which this removes. The start is returned
/// unchanged when a corner is behind the camera at it; on exact undistorted data it is
/// already the minimum (zero residuals) and stays.
pub fn refine(view: &View<'_>, k: &Intrinsics, poses: &[Rigid]) -> (Intrinsics, Vec<Rigid>) {
    let (mut k, mut poses) = (*k, poses.to_vec());
    let mut mu: f64 = 1e-3;
    for _ in 0..REFINE_ITERATIONS {
        let Some((c0, a, g)) = normal_equations(view, &k, &poses) else {
            break;
        };
        // Jacobi scaling: (S A S + mu I) y = -S g, d = S y
        let s = a
            .diagonal()
            .map(|v| if v > 0.0 { 1.0 / v.sqrt() } else { 1.0 });
        let sas = DMatrix::from_fn(a.nrows(), a.ncols(), |r, c| a[(r, c)] * s[r] * s[c]);
        let sg = g.component_mul(&s);
        let mut done = true;
        while mu < 1e10 {
            let mut m = sas.clone();
            m.set_diagonal(&m.diagonal().add_scalar(mu));
            let Some(y) = m.cholesky().map(|ch| ch.solve(&-&sg)) else {
                mu *= 10.0;
                continue;
            };
            let (k1, p1) = moved(&k, &poses, &y.component_mul(&s));
            let c1 = normal_equations(view, &k1, &p1).map_or(f64::INFINITY, |e| e.0);
            if c1 < c0 {
                done = c0 - c1 <= 1e-12 * c0;
                (k, poses) = (k1, p1);
                mu = (mu / 10.0).max(1e-12);
                break;
            }
            mu *= 10.0;
        }
        if done {
            break;
        }
    }
    (k, poses)
}

fn degenerate(image: &str) -> PluginError {
    data(format!(
        "image `{image}`: the corners do not fix the target's pose (collinear or too few; a 3D point list needs 6 corners not in one plane)"
    ))
}
