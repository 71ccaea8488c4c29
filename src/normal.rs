//! What large runs compute from accumulated sums instead of dense `3N x n` matrices: the
//! uncertainty from `J^T J` of a streamed solve ([`uncertainty_of_gram`]) and the levers of
//! the kinematic parameters from streamed column sums ([`levers`]). Small problems keep the
//! dense computations (SVD of the Jacobian, the stacked point Jacobian), so their numbers
//! are unchanged.

use crate::problem::Problem;
use nalgebra::DMatrix;

/// Tool-point rows above which [`levers`] streams instead of forming the point Jacobian.
pub const STREAM_POINTS: usize = crate::solver::STREAM_RESIDUALS / 3;

/// Rows per block of the streamed lever sums (fixed: same bits for any thread count).
const LEVER_BLOCK: usize = 1024;

/// The lever of every kinematic parameter at kinematic parameters `p`: RMS over all rows of
/// the tool-point motion per unit of the parameter (`|column k of the point Jacobian| /
/// sqrt(rows)`). Up to [`STREAM_POINTS`] rows from [`Problem::point_jacobian`]; above, the
/// column sums of squares are accumulated over fixed row blocks in parallel (rayon) and added
/// in order, without the `3 rows x n_kin` matrix.
pub fn levers(problem: &Problem, p: &[f64]) -> Vec<f64> {
    let rows: usize = problem.instances.iter().map(|i| i.q.len()).sum();
    levers_with(problem, p, rows > STREAM_POINTS)
}

/// [`levers`] with the choice made: `streamed` sums over row blocks, else the dense point
/// Jacobian. Both agree to roundoff.
pub fn levers_with(problem: &Problem, p: &[f64], streamed: bool) -> Vec<f64> {
    let nk = problem.n_kin();
    let rows: usize = problem.instances.iter().map(|i| i.q.len()).sum();
    if !streamed {
        let (jp, pts) = problem.point_jacobian(p);
        let rows = pts.len().max(1) as f64;
        return (0..nk)
            .map(|k| (jp.column(k).norm_squared() / rows).sqrt())
            .collect();
    }
    use rayon::prelude::*;
    let prep = problem.model.prepare(p);
    let x = problem.params.values();
    let mut sums = vec![0.0; nk];
    for k in 0..problem.instances.len() {
        let q = problem.effective_q(k, &x);
        let blocks: Vec<std::ops::Range<usize>> = (0..q.len().div_ceil(LEVER_BLOCK))
            .map(|b| b * LEVER_BLOCK..((b + 1) * LEVER_BLOCK).min(q.len()))
            .collect();
        let parts: Vec<Vec<f64>> = blocks
            .into_par_iter()
            .map(|block| {
                let block = block.map(|r| &q[r]);
                let mut s = vec![0.0; nk];
                let mut dp = vec![0.0; 3 * nk];
                let mut dr = vec![0.0; 3 * nk];
                for qr in block {
                    prep.pose_jacobian(qr, &mut dp, &mut dr, &mut [], &mut []);
                    for c in 0..3 {
                        for (sk, v) in s.iter_mut().zip(&dp[c * nk..(c + 1) * nk]) {
                            *sk += v * v;
                        }
                    }
                }
                s
            })
            .collect();
        for part in parts {
            sums.iter_mut().zip(part).for_each(|(a, b)| *a += b);
        }
    }
    let rows = rows.max(1) as f64;
    sums.iter().map(|s| (s / rows).sqrt()).collect()
}

/// The lever of every model-extension parameter at full parameters `x` (`(index, lever)`,
/// in parameter order): like [`levers`], the RMS over all rows of every measurement of the
/// tool-point motion per unit of the parameter, `|(d p / d q)(q_eff) (d dq / d p_ext)|` (the
/// pose Jacobian's extension columns of [`Problem::fill_poses_of`]; zero on rows an extension
/// does not apply to). Rows in fixed blocks of 1024, added in order. Empty without
/// extensions; an extension that fails to evaluate gives no levers (its parameters are then
/// never found weak, as before).
pub fn extension_levers(problem: &Problem, x: &[f64]) -> Vec<(usize, f64)> {
    let Some(applied) = problem.extensions.as_ref().filter(|a| !a.list.is_empty()) else {
        return Vec::new();
    };
    let nk = problem.n_kin();
    let prep = problem.model.prepare(&x[..nk]);
    let index = applied.params();
    let mut sums = vec![0.0; index.len()];
    let rows: usize = problem.instances.iter().map(|i| i.q.len()).sum();
    let mut buf = crate::problem::PoseBuffers::default();
    for k in 0..problem.instances.len() {
        if !applied.applies(k) {
            continue;
        }
        let cols: Vec<usize> = (applied.columns(k).iter())
            .map(|c| index.binary_search(c).unwrap_or(usize::MAX))
            .collect();
        let n = problem.instances[k].q.len();
        for b in 0..n.div_ceil(LEVER_BLOCK) {
            let block: Vec<usize> = (b * LEVER_BLOCK..((b + 1) * LEVER_BLOCK).min(n)).collect();
            let Ok(w) = problem.fill_poses_of(k, &prep, x, Some(&block), true, &mut buf) else {
                return Vec::new();
            };
            for row in buf.dpos.chunks_exact(w.max(1)) {
                for (e, &slot) in cols.iter().enumerate() {
                    if let (Some(s), Some(v)) = (sums.get_mut(slot), row.get(nk + e)) {
                        *s += v * v;
                    }
                }
            }
        }
    }
    let rows = rows.max(1) as f64;
    (index.into_iter())
        .zip(sums)
        .map(|(i, s)| (i, (s / rows).sqrt()))
        .collect()
}

/// [`crate::calibrate::uncertainty_of`] from the Gram matrix `g = J^T J` (one row and column
/// per entry of `free`) of a streamed solve and its residuals `r`: the same
/// `sigma^2 (G^T G)^-1` of the column-scaled `G`, from the symmetric eigen-decomposition of
/// the scaled Gram matrix (its eigenvalues are the squared singular values of the scaled
/// Jacobian), so the condition number is `sqrt(lambda_max / lambda_min)`.
pub fn uncertainty_of_gram(
    problem: &Problem,
    free: &[usize],
    g: &DMatrix<f64>,
    r: &[f64],
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    uncertainty_of_gram_at(problem, free, g, residual_variance(problem, free.len(), r))
}

/// [`uncertainty_of_gram`] at a given residual variance `sigma2`.
pub fn uncertainty_of_gram_at(
    problem: &Problem,
    free: &[usize],
    g: &DMatrix<f64>,
    sigma2: f64,
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    let np = problem.params.len();
    let mut std = vec![f64::NAN; np];
    let n = free.len();
    if n == 0 || g.ncols() != n || g.nrows() != n {
        return (std, Vec::new(), 1.0);
    }
    let scale = crate::solver::gram_norms(g);
    let a = DMatrix::from_fn(n, n, |i, k| g[(i, k)] / (scale[i] * scale[k]));
    if !a.iter().all(|v| v.is_finite()) {
        return (std, Vec::new(), f64::INFINITY);
    }
    let eig = a.symmetric_eigen();
    let ev = &eig.eigenvalues;
    let (lmax, lmin) = (ev.max(), ev.min());
    let condition = if lmin > 0.0 {
        (lmax / lmin).sqrt()
    } else {
        f64::INFINITY
    };
    if !(lmin > 0.0 && condition.is_finite()) {
        return (std, Vec::new(), condition);
    }
    let v = &eig.eigenvectors;
    // (Js^T Js)^-1 = V L^-1 V^T
    let inv = DMatrix::from_fn(n, n, |a, b| {
        (0..n).map(|k| v[(a, k)] * v[(b, k)] / ev[k]).sum::<f64>()
    });
    let corr = stds_from_inverse(&mut std, free, &inv, &scale, sigma2);
    (std, corr, condition)
}

/// The residual variance `|r|^2 / (dof - n)` of a fit of `n` parameters, with `dof` the sum
/// of the measurements' [`kincal_plugin_sdk::Measurement::dof`]; NaN without redundancy.
pub fn residual_variance(problem: &Problem, n: usize, r: &[f64]) -> f64 {
    let dof: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    if dof > n {
        r.iter().map(|r| r * r).sum::<f64>() / (dof - n) as f64
    } else {
        f64::NAN
    }
}

/// From `inv = (Js^T Js)^-1` of the column-scaled problem (column norms `scale`, one per
/// entry of `free`): the standard deviations `sqrt(sigma2 inv_cc) / scale_c` written into
/// `std` (indexed by parameter), and the correlations of every pair, strongest first (the
/// reports keep the ten strongest; report.html draws them all as a heat map).
pub fn stds_from_inverse(
    std: &mut [f64],
    free: &[usize],
    inv: &DMatrix<f64>,
    scale: &[f64],
    sigma2: f64,
) -> Vec<(usize, usize, f64)> {
    let n = free.len();
    for (c, &i) in free.iter().enumerate() {
        std[i] = (sigma2 * inv[(c, c)]).sqrt() / scale[c];
    }
    let mut corr = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let r = inv[(a, b)] / (inv[(a, a)] * inv[(b, b)]).sqrt();
            corr.push((free[a], free[b], r));
        }
    }
    corr.sort_by(|x, y| {
        y.2.abs()
            .partial_cmp(&x.2.abs())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    corr
}
