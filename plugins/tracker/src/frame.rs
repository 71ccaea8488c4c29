//! Rotations, the rigid alignment and the closed-form starts of the tracker frame (one
//! target: [`initial_frame`]; several: [`initial_targets`]).

use kincal_plugin_sdk::Poses;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

pub use kincal_plugin_sdk::geometry::rotation_rpy;

/// Best rigid alignment `b ~ R a + t` of corresponding points (Kabsch with the reflection
/// guard); `None` for fewer than 3 points or a degenerate (collinear) set.
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Frame> {
    let k = kincal_plugin_sdk::geometry::kabsch(a, b)?;
    let sv = k.singular_values;
    if sv[1] <= 1e-12 * sv[0].max(1e-300) {
        return None;
    }
    Some((k.rotation, k.translation))
}

/// A rigid transform `(R, t)`: `x -> R x + t`.
pub type Frame = (Matrix3<f64>, Vector3<f64>);

/// Closed-form start of the tracker frame: Kabsch of the modelled tool points onto the
/// measured ones, alternated a few times with the least-squares correction `d` of the target
/// offset in the tool frame (`m ~ R (p + R_tool d) + t`, linear in `d` and `t` for fixed `R`),
/// so a rough TCP start does not bias the frame. Returns the frame and the offset correction
/// (`None` when the tool orientations do not vary: then the offset is not observable apart from
/// the frame translation).
pub fn initial_frame(
    poses: &Poses<'_>,
    measured: &[Vector3<f64>],
) -> Option<(Frame, Option<Vector3<f64>>)> {
    let p: Vec<Vector3<f64>> = poses.position.iter().map(|x| Vector3::from(*x)).collect();
    let rt: Vec<Matrix3<f64>> = poses
        .rotation
        .iter()
        .map(|r| Matrix3::from_column_slice(r))
        .collect();
    let mut d = Vector3::zeros();
    let mut frame = kabsch(&p, measured)?;
    let mut observable = true;
    for _ in 0..50 {
        let a: Vec<Vector3<f64>> = p.iter().zip(&rt).map(|(p, r)| p + r * d).collect();
        frame = kabsch(&a, measured)?;
        let r = frame.0;
        // (t, d) for this R: least squares of  t + (R R_i) d = m_i - R p_i
        let mut n = nalgebra::Matrix6::<f64>::zeros();
        let mut g = nalgebra::Vector6::<f64>::zeros();
        for ((p, ri), m) in p.iter().zip(&rt).zip(measured) {
            let ai = r * ri;
            let bi = m - r * p;
            let mut j = nalgebra::Matrix3x6::<f64>::zeros();
            j.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&ai);
            n += j.transpose() * j;
            g += j.transpose() * bi;
        }
        // singular when the orientations do not vary: then keep d (t absorbs it)
        let ev = n.symmetric_eigenvalues();
        if ev.min() <= 1e-9 * ev.max() {
            observable = false;
            break;
        }
        let Some(x) = n.try_inverse().map(|inv| inv * g) else {
            break;
        };
        let nd = Vector3::new(x[3], x[4], x[5]);
        let done = (nd - d).norm() < 1e-13;
        d = nd;
        if done {
            break;
        }
    }
    Some((frame, observable.then_some(d)))
}

/// Alternations of [`initial_targets`] before its Gauss-Newton polish.
const ALTERNATIONS: usize = 30;
/// Gauss-Newton iterations of [`initial_targets`] at most.
const POLISH: usize = 30;

/// Modelled target points `p_i + F_i d_{j_i}` (tip point, tip orientation, offset).
fn target_points(
    p: &[Vector3<f64>],
    f: &[Matrix3<f64>],
    target: &[usize],
    d: &[Vector3<f64>],
) -> Vec<Vector3<f64>> {
    (p.iter().zip(f).zip(target))
        .map(|((p, f), &j)| p + f * d[j])
        .collect()
}

/// Least squares `N x = g` by SVD, singular values below `1e-12` of the largest dropped
/// (the minimum-norm solution along an unobservable offset direction).
fn solve_normal(n: DMatrix<f64>, g: DVector<f64>) -> Option<DVector<f64>> {
    let svd = n.svd(true, true);
    let tol = 1e-12 * svd.singular_values.max();
    svd.solve(&g, tol).ok()
}

/// The offsets `d_1..d_k` (and `t`) minimising `sum |R (p_i + F_i d_j) + t - m_i|^2` for
/// fixed `R`: linear least squares, one 3-block for `t` and one per target.
fn offsets_for(
    r: &Matrix3<f64>,
    p: &[Vector3<f64>],
    f: &[Matrix3<f64>],
    target: &[usize],
    k: usize,
    measured: &[Vector3<f64>],
) -> Option<Vec<Vector3<f64>>> {
    let n = 3 + 3 * k;
    let mut nm = DMatrix::<f64>::zeros(n, n);
    let mut g = DVector::<f64>::zeros(n);
    for (((p, f), &j), m) in p.iter().zip(f).zip(target).zip(measured) {
        // t + (R F_i) d_j = m_i - R p_i;  (R F_i)^T (R F_i) = I
        let a = r * f;
        let b = m - r * p;
        let o = 3 + 3 * j;
        for c in 0..3 {
            nm[(c, c)] += 1.0;
            nm[(o + c, o + c)] += 1.0;
            g[c] += b[c];
        }
        let atb = a.transpose() * b;
        for u in 0..3 {
            g[o + u] += atb[u];
            for v in 0..3 {
                nm[(u, o + v)] += a[(u, v)];
                nm[(o + v, u)] += a[(u, v)];
            }
        }
    }
    let x = solve_normal(nm, g)?;
    Some(
        (0..k)
            .map(|j| Vector3::new(x[3 + 3 * j], x[4 + 3 * j], x[5 + 3 * j]))
            .collect(),
    )
}

/// Sum of squares of `R a_i + t - m_i`.
fn cost(frame: &Frame, a: &[Vector3<f64>], measured: &[Vector3<f64>]) -> f64 {
    (a.iter().zip(measured))
        .map(|(a, m)| (frame.0 * a + frame.1 - m).norm_squared())
        .sum()
}

/// Gauss-Newton on `(t, rotation increment, d_1..d_k)` from `frame`, `d`: the step of
/// `R (p_i + F_i d_j) + t - m_i` is `dt - [R a_i]x dw + R F_i dd_j`, `R <- exp(dw) R`. Stops
/// when a step no longer lowers the cost.
fn polish(
    mut frame: Frame,
    mut d: Vec<Vector3<f64>>,
    p: &[Vector3<f64>],
    f: &[Matrix3<f64>],
    target: &[usize],
    measured: &[Vector3<f64>],
) -> (Frame, Vec<Vector3<f64>>) {
    let k = d.len();
    let n = 6 + 3 * k;
    let mut a = target_points(p, f, target, &d);
    let mut c0 = cost(&frame, &a, measured);
    for _ in 0..POLISH {
        let (r, t) = frame;
        let mut nm = DMatrix::<f64>::zeros(n, n);
        let mut g = DVector::<f64>::zeros(n);
        for (((ai, fi), &j), m) in a.iter().zip(f).zip(target).zip(measured) {
            let ra = r * ai;
            let e = ra + t - m;
            let mut jac = DMatrix::<f64>::zeros(3, n);
            jac.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            jac.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(-ra.cross_matrix()));
            jac.fixed_view_mut::<3, 3>(0, 6 + 3 * j)
                .copy_from(&(r * fi));
            nm += jac.transpose() * &jac;
            g -= jac.transpose() * DVector::from_column_slice(e.as_slice());
        }
        let Some(x) = solve_normal(nm, g) else { break };
        let w = Vector3::new(x[3], x[4], x[5]);
        let next: Frame = (
            Rotation3::new(w).into_inner() * r,
            t + Vector3::new(x[0], x[1], x[2]),
        );
        let nd: Vec<Vector3<f64>> = (0..k)
            .map(|j| d[j] + Vector3::new(x[6 + 3 * j], x[7 + 3 * j], x[8 + 3 * j]))
            .collect();
        let na = target_points(p, f, target, &nd);
        let c1 = cost(&next, &na, measured);
        if c1.is_nan() || c1 >= c0 {
            break;
        }
        (frame, d, a, c0) = (next, nd, na, c1);
    }
    (frame, d)
}

/// Closed-form start of a tracker with `k` targets: the frame `(R, t)` and the offsets `d_j`
/// (tip frame) that make `R (p_i + F_i d_{j_i}) + t` the measured points `m_i`, from the tip
/// poses `(p_i, F_i)` of the sightings and the target `j_i < k` of each.
///
/// From `d = 0`, alternates the Kabsch alignment of the modelled target points onto the
/// measured ones with the linear least squares in `(t, d_1..d_k)` for that `R`, then polishes
/// with Gauss-Newton on all of them at once (quadratic convergence where the alternation is
/// linear), so exact data give the exact frame and offsets whatever the frame. An offset the
/// orientations of its sightings do not determine gets its minimum-norm least-squares value.
/// `None` when the measured points are (nearly) collinear or the slices disagree in length.
pub fn initial_targets(
    p: &[Vector3<f64>],
    f: &[Matrix3<f64>],
    target: &[usize],
    k: usize,
    measured: &[Vector3<f64>],
) -> Option<(Frame, Vec<Vector3<f64>>)> {
    let n = p.len();
    if f.len() != n || target.len() != n || measured.len() != n || target.iter().any(|&j| j >= k) {
        return None;
    }
    let mut d = vec![Vector3::zeros(); k];
    for _ in 0..ALTERNATIONS {
        let (r, _) = kabsch(&target_points(p, f, target, &d), measured)?;
        let nd = offsets_for(&r, p, f, target, k, measured)?;
        let change = (nd.iter().zip(&d))
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        d = nd;
        if change < 1e-13 {
            break;
        }
    }
    let frame = kabsch(&target_points(p, f, target, &d), measured)?;
    Some(polish(frame, d, p, f, target, measured))
}
