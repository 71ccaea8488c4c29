//! Bounded trust-region Gauss-Newton: each step minimises the quadratic model of J in
//! column-scaled variables `z = D x` (`D` = column norms of the Jacobian, as in [`super::lm`]),
//!
//! `min_s 1/2 s^T (Gs^T Gs) s + (Gs^T r)^T s`  subject to  `l <= s <= u`,
//!
//! where the box `[l, u]` is the parameter bounds (shifted to the current point and scaled)
//! intersected with the trust region `|s_i| <= radius`. The subproblem is a convex QP solved
//! with clarabel (`A s + slack = b`, `slack >= 0`, `A = [I; -I]`). One clarabel solver is
//! built at the first step and reused: the sparsity of `P` (dense upper triangle) and `A`
//! never changes, so later steps only overwrite the numbers (`update_P`, `update_q`,
//! `update_b`; presolve and zero dropping are disabled so clarabel allows these updates) and
//! keep clarabel's symbolic KKT factorisation.
//!
//! The QP is posed in units of the Gauss-Newton step of the parameters not pressed against a
//! bound (so clarabel's tolerances are relative to the step), parameters pressed outward
//! against a bound are held there (and released if the model gradient at the step turns),
//! and the interior-point solution is polished on its active set (exact reduced Newton
//! solve, accepted when the KKT conditions confirm the set): with no active bound and the
//! trust box inactive a step is exactly the Gauss-Newton step.
//!
//! Step acceptance is the usual ratio test `rho = (J - J_trial) / predicted`; the radius
//! shrinks to a quarter of the step taken when `rho < 0.25` (or the step is rejected) and
//! doubles when `rho > 0.75` and the step hit the trust-region box. A step is
//! accepted when `rho > 1e-4`; when both the predicted and the actual change are below the
//! resolution of J (`1e-10 J`: residuals are small differences of large coordinates), the
//! step is accepted if it lowers the projected gradient instead. Every trial point is
//! clamped into the bounds (interior-point solutions may overshoot by ~1e-9), and a
//! component that reaches a bound within the QP tolerance is set exactly on it, so every
//! iterate lies within `[lower, upper]` and an active bound is met exactly.
//!
//! Like [`super::lm`], large problems that [`LeastSquares::streams`] are solved on their
//! streamed normal equations (no dense Jacobian; [`Solution::gram`] holds `J^T J`), and when
//! the scaled Gram matrix of the movable parameters is ill-conditioned (reciprocal condition
//! estimate below [`Settings::qr_rcond`], or its Cholesky factorisation fails) the exact
//! reduced steps are solved from the R factor of `[J | r]` ([`LeastSquares::r_factor`]:
//! `min |R_F s_F + c|`, by SVD of the small triangular factor) instead of the Gram matrix,
//! whose condition number is the square of it; from then on for the rest of the solve
//! ([`Solution::qr_steps`] counts those steps).
//!
//! Termination and [`Status`] as in [`super::lm`]: `|dJ| < delta` or `< REL_DELTA J` on an
//! accepted step, or 3 accepted steps in a row that J could not rank (`Converged`), scaled
//! step below `x_tol * (1 + |D x|)` (`SmallStep`), projected scaled
//! gradient below `g_tol * |r|` or no model decrease left (`SmallGradient`), 50 rejected steps
//! in a row (`Stalled`), the iteration limit (`MaxIterations`), non-finite values or a failed
//! subproblem (`NumericalFailure`).

use super::tsqr::Triangle;
use super::{
    Iterate, Iteration, LeastSquares, Linearised, SettingsError, Solution, Status, Trace, drive, lm,
};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector};

/// Settings of the trust-region solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Initial radius of the box trust region in scaled variables (residual units);
    /// 0 picks `max(|D x0|, 1e-3 |r0|)`.
    pub radius: f64,
    /// Stop when an accepted step changes J by less than this (m^2 for point criteria).
    pub delta: f64,
    /// Stop when the scaled step is below `x_tol * (1 + |D x|)`.
    pub x_tol: f64,
    /// Stop when the largest projected scaled gradient is below `g_tol * |r|`.
    pub g_tol: f64,
    /// Iteration limit.
    pub max_iterations: usize,
    /// Reduced steps are solved from the QR factor of `[J | r]` once the reciprocal
    /// condition estimate of the scaled Gram matrix is below this (as
    /// [`lm::Settings::qr_rcond`]; 0 turns it off).
    pub qr_rcond: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings::from(&lm::Settings::default())
    }
}

impl From<&lm::Settings> for Settings {
    /// The shared stopping rules of an LM configuration (`delta`, `x_tol`, `max_iterations`).
    fn from(s: &lm::Settings) -> Self {
        Settings {
            radius: 0.0,
            delta: s.delta,
            x_tol: s.x_tol,
            g_tol: 1e-14,
            max_iterations: s.max_iterations,
            qr_rcond: s.qr_rcond,
        }
    }
}

impl Settings {
    /// Check the settings; the message names the key.
    pub fn validate(&self) -> Result<(), SettingsError> {
        for (key, value) in [
            ("radius", self.radius),
            ("delta", self.delta),
            ("x_tol", self.x_tol),
            ("g_tol", self.g_tol),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(SettingsError::OutOfRange {
                    key,
                    rule: ">= 0",
                    value,
                });
            }
        }
        if !(self.qr_rcond.is_finite() && (0.0..1.0).contains(&self.qr_rcond)) {
            return Err(SettingsError::OutOfRange {
                key: "qr_rcond",
                rule: "in [0, 1)",
                value: self.qr_rcond,
            });
        }
        Ok(())
    }
}

/// Relative tolerance (of the step scale) within which a QP solution component counts as
/// lying on its box bound.
const SNAP: f64 = 1e-8;
/// The QP box is at most this many Newton-step lengths wide (keeps the subproblem well scaled
/// when the radius is far larger than any useful step).
const BOX_CAP: f64 = 1e3;

/// The box-constrained QP of one step, with its reusable clarabel solver.
struct BoxQp {
    k: usize,
    a: CscMatrix<f64>,
    solver: Option<DefaultSolver<f64>>,
    /// Steps solved with updated data instead of a new solver.
    reused: usize,
}

fn qp_settings() -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .tol_gap_abs(1e-11)
        .tol_gap_rel(1e-11)
        .tol_feas(1e-11)
        .tol_ktratio(1e-9)
        .max_iter(200)
        .build()
        .unwrap_or_default()
}

impl BoxQp {
    fn new(k: usize) -> BoxQp {
        // A = [I; -I]: column j has +1 in row j and -1 in row k + j.
        let colptr = (0..=k).map(|j| 2 * j).collect();
        let rowval = (0..k).flat_map(|j| [j, k + j]).collect();
        let nzval = (0..k).flat_map(|_| [1.0, -1.0]).collect();
        BoxQp {
            k,
            a: CscMatrix::new(2 * k, k, colptr, rowval, nzval),
            solver: None,
            reused: 0,
        }
    }

    /// `min 1/2 t^T P t + q^T t` s.t. `lo <= t <= hi`, `P` dense symmetric (`k x k`);
    /// returns `t`, or None if clarabel fails.
    fn solve(&mut self, p: &DMatrix<f64>, q: &[f64], lo: &[f64], hi: &[f64]) -> Option<Vec<f64>> {
        let k = self.k;
        // Upper triangle, column by column.
        let nz: Vec<f64> = (0..k)
            .flat_map(|j| (0..=j).map(move |i| (i, j)))
            .map(|(i, j)| p[(i, j)])
            .collect();
        let b: Vec<f64> = hi.iter().copied().chain(lo.iter().map(|v| -v)).collect();
        let updated = match self.solver.as_mut() {
            Some(s) => {
                s.update_P(&nz).is_ok() && s.update_q(&q.to_vec()).is_ok() && s.update_b(&b).is_ok()
            }
            None => false,
        };
        if updated {
            self.reused += 1;
        } else {
            let colptr = (0..=k).map(|j| j * (j + 1) / 2).collect();
            let rowval = (0..k).flat_map(|j| 0..=j).collect();
            let pm = CscMatrix::new(k, k, colptr, rowval, nz);
            let cones = [SupportedConeT::NonnegativeConeT(2 * k)];
            self.solver =
                Some(DefaultSolver::new(&pm, q, &self.a, &b, &cones, qp_settings()).ok()?);
        }
        let s = self.solver.as_mut()?;
        s.solve();
        match s.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let t = s.solution.x.clone();
                t.iter().all(|v| v.is_finite()).then_some(t)
            }
            _ => None,
        }
    }
}

/// Relative resolution of J below which cost comparisons are left to the projected gradient.
const NOISE: f64 = 1e-10;

/// Accepted steps in a row that J cannot rank (accepted because they lower the projected
/// gradient) after which the solve has converged to the resolution of J.
const UNRANKED_STEPS: usize = 3;

/// Largest scaled projected gradient `|clamp(-g_i, D(lower - x), D(upper - x))|` of the
/// movable parameters, `g = D^-1 J^T r`.
fn projected_gradient(
    jtr: &DVector<f64>,
    x: &[f64],
    lower: &[f64],
    upper: &[f64],
    scale: &[f64],
    movable: &[usize],
) -> f64 {
    movable
        .iter()
        .map(|&i| {
            (-jtr[i] / scale[i])
                .clamp(
                    (scale[i] * (lower[i] - x[i])).min(0.0),
                    (scale[i] * (upper[i] - x[i])).max(0.0),
                )
                .abs()
        })
        .fold(0.0, f64::max)
}

/// The quadratic model `1/2 s^T H s + g^T s` of a step in scaled variables, and in QR mode
/// the same model as `1/2 |R s + c|^2 - 1/2 |c|^2` (`H = R^T R`, `g = R^T c`).
struct Model<'a> {
    h: &'a DMatrix<f64>,
    g: &'a [f64],
    qr: Option<&'a QrModel>,
}

/// `R` (scaled, movable columns: `n x k`) and `c = Q^T r` (`n`) of the factor of `[J | r]`.
struct QrModel {
    r: DMatrix<f64>,
    c: DVector<f64>,
}

impl QrModel {
    /// From the `(n + 1) x (n + 1)` factor of `[J | r]`: the columns `movable` of `R D^-1`.
    fn new(t: &Triangle, scale: &[f64], movable: &[usize]) -> QrModel {
        let f = t.r();
        let n = f.ncols() - 1;
        QrModel {
            r: DMatrix::from_fn(n, movable.len(), |a, b| {
                f[(a, movable[b])] / scale[movable[b]]
            }),
            c: DVector::from_fn(n, |a, _| f[(a, n)]),
        }
    }
}

/// Gauss-Newton step of the components not `fixed`, the `fixed` ones held at `held` (their
/// entries; the others are ignored and the result has `held` there): `-H_FF^-1 (g + H s_A)_F`
/// by Cholesky, or in QR mode the least-squares solution of `R_F s_F = -(c + R_A s_A)`.
fn reduced_newton(m: &Model<'_>, fixed: &[bool], held: &[f64]) -> Option<Vec<f64>> {
    let k = m.g.len();
    let free: Vec<usize> = (0..k).filter(|&a| !fixed[a]).collect();
    let sa: Vec<f64> = (0..k)
        .map(|a| if fixed[a] { held[a] } else { 0.0 })
        .collect();
    let mut out = sa.clone();
    if free.is_empty() {
        return Some(out);
    }
    let sa = DVector::from_column_slice(&sa);
    let sf = match m.qr {
        None => {
            let gr = m.h * &sa;
            let hf = DMatrix::from_fn(free.len(), free.len(), |a, b| m.h[(free[a], free[b])]);
            let gf = DVector::from_fn(free.len(), |a, _| -(m.g[free[a]] + gr[free[a]]));
            hf.cholesky()?.solve(&gf)
        }
        Some(q) => {
            let rhs = -(&q.c + &q.r * &sa);
            let rf = DMatrix::from_fn(q.r.nrows(), free.len(), |a, b| q.r[(a, free[b])]);
            let svd = rf.svd(true, true);
            let smax = svd.singular_values.iter().fold(0.0f64, |a, v| a.max(*v));
            let eps = smax * (q.r.nrows().max(free.len()) as f64) * f64::EPSILON;
            svd.solve(&rhs, eps).ok()?
        }
    };
    for (a, &i) in free.iter().enumerate() {
        out[i] = sf[a];
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Active-set polish of an approximate solution `s` of `min 1/2 s^T H s + g^T s`,
/// `l <= s <= u`: components within `1e-6 sigma` of a side are held on it, the others solve
/// the reduced Newton system exactly. Returns the polished step if it is feasible and the
/// multipliers of the held components have the right sign (the KKT conditions hold, to
/// `1e-9 gscale`), else None.
fn polish(
    m: &Model<'_>,
    l: &[f64],
    u: &[f64],
    s: &[f64],
    sigma: f64,
    gscale: f64,
) -> Option<Vec<f64>> {
    let (h, g) = (m.h, m.g);
    let k = g.len();
    let tol = 1e-6 * sigma;
    let at: Vec<Option<f64>> = (0..k)
        .map(|a| {
            if u[a] - s[a] <= tol {
                Some(u[a])
            } else if s[a] - l[a] <= tol {
                Some(l[a])
            } else {
                None
            }
        })
        .collect();
    let fixed: Vec<bool> = at.iter().map(Option::is_some).collect();
    let sa: Vec<f64> = at.iter().map(|v| v.unwrap_or(0.0)).collect();
    let sf = reduced_newton(m, &fixed, &sa)?;
    let out: Vec<f64> = (0..k).map(|a| at[a].unwrap_or(sf[a])).collect();
    let feas = 1e-9 * sigma;
    if (0..k).any(|a| !fixed[a] && (out[a] < l[a] - feas || out[a] > u[a] + feas)) {
        return None;
    }
    let out: Vec<f64> = (0..k).map(|a| out[a].clamp(l[a], u[a])).collect();
    // Model gradient at the polished step: pushes outward at every held side.
    let q = h * DVector::from_column_slice(&out);
    let qtol = 1e-9 * gscale;
    for a in 0..k {
        let qa = q[a] + g[a];
        match at[a] {
            Some(b) if b == u[a] && qa > qtol => return None,
            Some(b) if b == l[a] && b != u[a] && qa < -qtol => return None,
            _ => {}
        }
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// `min 1/2 s^T H s + g^T s` over `l <= s <= u` (`held` components at 0) by a primal
/// active-set method on exact reduced steps ([`reduced_newton`]): components that leave the
/// box are put on the side they cross, held components whose multiplier has the wrong sign
/// are released; at most `4 k + 4` rounds. Used when the interior-point solver fails.
fn active_set(m: &Model<'_>, l: &[f64], u: &[f64], held: &[bool]) -> Option<Vec<f64>> {
    let k = m.g.len();
    let mut at: Vec<Option<f64>> = (0..k).map(|a| held[a].then_some(0.0)).collect();
    for _ in 0..4 * k + 4 {
        let fixed: Vec<bool> = at.iter().map(Option::is_some).collect();
        let vals: Vec<f64> = at.iter().map(|v| v.unwrap_or(0.0)).collect();
        let s = reduced_newton(m, &fixed, &vals)?;
        let mut moved = false;
        for a in 0..k {
            if at[a].is_none() && s[a] > u[a] {
                at[a] = Some(u[a]);
                moved = true;
            } else if at[a].is_none() && s[a] < l[a] {
                at[a] = Some(l[a]);
                moved = true;
            }
        }
        if moved {
            continue;
        }
        // every free component inside: release one held side the model pulls inward
        let q = m.h * DVector::from_column_slice(&s);
        let pull = (0..k)
            .filter(|&a| !held[a])
            .filter_map(|a| {
                let qa = q[a] + m.g[a];
                match at[a] {
                    Some(b) if b == u[a] && b != l[a] && qa > 0.0 => Some((a, qa.abs())),
                    Some(b) if b == l[a] && b != u[a] && qa < 0.0 => Some((a, qa.abs())),
                    _ => None,
                }
            })
            .max_by(|x, y| x.1.total_cmp(&y.1));
        match pull {
            Some((a, _)) => at[a] = None,
            None => return Some(s),
        }
    }
    None
}

/// A step of [`model_step`] with the box it was taken in.
struct ModelStep {
    /// The step (scaled variables).
    step: Vec<f64>,
    /// Lower side of the box.
    l: Vec<f64>,
    /// Upper side of the box.
    u: Vec<f64>,
    /// Half-width of the trust box used.
    eff: f64,
}

/// One trust-region step in scaled variables: minimise the model `1/2 s^T H s + g^T s` over
/// `[max(lo, -eff), min(hi, eff)]` (`lo <= 0 <= hi` the distances to the parameter bounds,
/// `eff <= radius` the trust box). Parameters on a bound that the gradient presses outward
/// are held there (decoupled in the QP, so their huge multipliers do not swamp clarabel's
/// tolerances) and released, and the QP solved again, if the model gradient at the step no
/// longer presses them outward. Returns the step, the box `(l, u)` and `eff`.
fn model_step(
    qp: &mut BoxQp,
    m: &Model<'_>,
    lo: &[f64],
    hi: &[f64],
    radius: f64,
) -> Option<ModelStep> {
    let (h, g) = (m.h, m.g);
    let k = g.len();
    let zero = vec![0.0; k];
    let mut blocked: Vec<bool> = (0..k)
        .map(|a| (hi[a] == 0.0 && g[a] < 0.0) || (lo[a] == 0.0 && g[a] > 0.0))
        .collect();
    loop {
        // Scale of the subproblem: the Gauss-Newton step of the parameters not held.
        let sigma = reduced_newton(m, &blocked, &zero)
            .map(|v| v.iter().fold(0.0f64, |acc, x| acc.max(x.abs())))
            .filter(|v| v.is_finite() && *v > 0.0)
            .map_or(radius, |v| v.min(radius));
        let eff = radius.min(BOX_CAP * sigma);
        let l: Vec<f64> = lo.iter().map(|v| v.max(-eff)).collect();
        let u: Vec<f64> = hi.iter().map(|v| v.min(eff)).collect();
        // In t = s / sigma, objective divided by c: the numbers are O(1) for clarabel's
        // absolute tolerances.
        let free_max =
            |f: &dyn Fn(usize) -> f64| (0..k).filter(|&a| !blocked[a]).map(f).fold(0.0, f64::max);
        let hmax = free_max(&|a| h[(a, a)]);
        let gmax = free_max(&|a| g[a].abs());
        let c = (sigma * sigma * hmax)
            .max(sigma * gmax)
            .max(f64::MIN_POSITIVE);
        let pt = DMatrix::from_fn(k, k, |a, b| match (blocked[a], blocked[b]) {
            (false, false) => h[(a, b)] * sigma * sigma / c,
            _ if a == b => 1.0,
            _ => 0.0,
        });
        let qt: Vec<f64> = (0..k)
            .map(|a| if blocked[a] { 0.0 } else { g[a] * sigma / c })
            .collect();
        let lt: Vec<f64> = l.iter().map(|v| v / sigma).collect();
        let ut: Vec<f64> = u.iter().map(|v| v / sigma).collect();
        // Clamped into the box, then polished on the active set clarabel found (exact to
        // roundoff when the KKT conditions confirm it); else components within the QP
        // tolerance of a side are put on it.
        let raw: Vec<f64> = match qp.solve(&pt, &qt, &lt, &ut) {
            Some(t) => (0..k)
                .map(|a| {
                    if blocked[a] {
                        0.0
                    } else {
                        (sigma * t[a]).clamp(l[a], u[a])
                    }
                })
                .collect(),
            // clarabel gave up (a badly conditioned model): an active-set solve on exact
            // reduced steps (QR in QR mode)
            None => active_set(m, &l, &u, &blocked)?,
        };
        let step = polish(m, &l, &u, &raw, sigma, gmax).unwrap_or_else(|| {
            (0..k)
                .map(|a| {
                    let tol = SNAP * sigma;
                    if u[a] - raw[a] <= tol {
                        u[a]
                    } else if raw[a] - l[a] <= tol {
                        l[a]
                    } else {
                        raw[a]
                    }
                })
                .collect()
        });
        let q = h * DVector::from_column_slice(&step);
        let release: Vec<usize> = (0..k)
            .filter(|&a| {
                blocked[a]
                    && ((hi[a] == 0.0 && q[a] + g[a] > 0.0) || (lo[a] == 0.0 && q[a] + g[a] < 0.0))
            })
            .collect();
        if release.is_empty() {
            return Some(ModelStep { step, l, u, eff });
        }
        for a in release {
            blocked[a] = false;
        }
    }
}

/// Minimise `problem` from `x0` within `lower <= x <= upper` (use `-inf`/`+inf` for unbounded
/// parameters; `x0` is clamped into the bounds); `observe` sees every iteration. The
/// `damping` of each [`Iteration`] is the trust-region radius after the iteration. Problems
/// above [`super::STREAM_RESIDUALS`] residuals that [`LeastSquares::streams`] are solved on
/// their streamed normal equations ([`solve_with`]).
pub fn solve(
    problem: &dyn LeastSquares,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    s: &Settings,
    observe: impl FnMut(&Iteration),
) -> Solution {
    let streamed = problem.streams() && problem.n_residuals() > super::STREAM_RESIDUALS;
    solve_with(problem, x0, lower, upper, s, streamed, observe)
}

/// Whether the scaled Gram matrix `h` is too ill-conditioned for steps from it (Cholesky
/// fails or the reciprocal condition estimate is below `threshold`).
fn ill_conditioned(h: &DMatrix<f64>, threshold: f64) -> bool {
    if threshold <= 0.0 || h.nrows() == 0 {
        return false;
    }
    let anorm = h
        .column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    match h.clone().cholesky() {
        None => true,
        Some(ch) => lm::rcond(anorm, &ch) < threshold,
    }
}

/// [`solve`] with the choice made: `streamed` works on [`LeastSquares::normal_equations`]
/// alone (the solution's `jacobian` is `0 x n` and `gram` holds `J^T J`), else on the dense
/// Jacobian. The iterates agree to roundoff.
pub fn solve_with(
    problem: &dyn LeastSquares,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    s: &Settings,
    streamed: bool,
    mut observe: impl FnMut(&Iteration),
) -> Solution {
    let n = problem.n_params();
    let m = problem.n_residuals();
    assert!(
        lower.len() == n && upper.len() == n && x0.len() == n,
        "trust_region::solve: bounds and x0 need one entry per parameter"
    );
    let x: Vec<f64> = (0..n).map(|i| x0[i].max(lower[i]).min(upper[i])).collect();
    let mut at = Linearised::empty(x, m, n, streamed);
    if at.start(problem).is_err() {
        return at.failed();
    }
    // (J^T J at `x0` only if clamping into the bounds left the start where it was)
    let start_gram = (streamed && at.x.iter().zip(x0).all(|(a, b)| a == b)).then(|| at.jtj.clone());
    let initial_cost = problem.cost(&at.r);
    // Parameters that can move at all (lower < upper); the others stay where they are.
    let movable: Vec<usize> = (0..n).filter(|&i| upper[i] > lower[i]).collect();
    let k = movable.len();
    let radius = if s.radius > 0.0 {
        s.radius
    } else {
        let zx: Vec<f64> = at.x.iter().zip(&at.scale).map(|(a, d)| a * d).collect();
        norm(&zx).max(1e-3 * norm(&at.r)).max(f64::MIN_POSITIVE)
    };
    let mut run = Tr {
        problem,
        s,
        lower,
        upper,
        at,
        movable,
        qp: BoxQp::new(k),
        trace: Trace::start(initial_cost),
        radius,
        r_trial: vec![0.0; m],
        j_trial: DMatrix::zeros(if streamed { 0 } else { m }, n),
        rejected: 0,
        unranked: 0,
        qr: false,
    };
    let status = drive(&mut run, s.max_iterations, k > 0, &mut observe);
    run.at
        .into_solution(status, initial_cost, start_gram, run.trace)
}

/// Euclidean norm.
fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

/// The state of one trust-region solve between iterations.
struct Tr<'a> {
    problem: &'a dyn LeastSquares,
    s: &'a Settings,
    lower: &'a [f64],
    upper: &'a [f64],
    /// The iterate and its linearisation.
    at: Linearised,
    /// Parameters that can move at all (lower < upper).
    movable: Vec<usize>,
    qp: BoxQp,
    /// The criterion, iterations, history and QR steps so far.
    trace: Trace,
    radius: f64,
    r_trial: Vec<f64>,
    j_trial: DMatrix<f64>,
    rejected: usize,
    /// Accepted steps in a row that J could not rank (accepted by the projected gradient).
    unranked: usize,
    /// QR mode: set by the first ill-conditioned model, kept for the rest of the solve.
    qr: bool,
}

/// A trial point: the iterate moved by a model step, clamped into the bounds.
struct Trial {
    x: Vec<f64>,
    /// The step actually taken, scaled variables.
    step: Vec<f64>,
    /// Whether the step reached the trust box (not a bound).
    hit_box: bool,
    /// The trust box half-width used.
    eff: f64,
}

impl Iterate for Tr<'_> {
    fn trace(&self) -> &Trace {
        &self.trace
    }

    fn iterate(&mut self, observe: &mut impl FnMut(&Iteration)) -> Option<Status> {
        let mut h = self.scaled_h();
        if !self.qr && ill_conditioned(&h, self.s.qr_rcond) {
            // from here on the factor of [J | r] at every linearisation (this one again)
            self.qr = true;
            self.at.evaluations += 1;
            let at = &mut self.at;
            let lin = lm::linearise(self.problem, at.streamed, true, &at.x, &mut at.r, &mut at.j);
            let Ok((a, b, _, t)) = lin else {
                return Some(Status::NumericalFailure);
            };
            (at.jtj, at.jtr, at.factor) = (a, b, t);
            h = self.scaled_h();
        }
        let at = &self.at;
        let g: Vec<f64> = self
            .movable
            .iter()
            .map(|&i| at.jtr[i] / at.scale[i])
            .collect();
        // Distance to the bounds in scaled variables (lo <= 0 <= hi).
        let lo: Vec<f64> = self
            .movable
            .iter()
            .map(|&i| (at.scale[i] * (self.lower[i] - at.x[i])).min(0.0))
            .collect();
        let hi: Vec<f64> = self
            .movable
            .iter()
            .map(|&i| (at.scale[i] * (self.upper[i] - at.x[i])).max(0.0))
            .collect();
        let pg = projected_gradient(
            &at.jtr,
            &at.x,
            self.lower,
            self.upper,
            &at.scale,
            &self.movable,
        );
        if !pg.is_finite() {
            return Some(Status::NumericalFailure);
        }
        if pg == 0.0 || pg <= self.s.g_tol * norm(&at.r) {
            return Some(Status::SmallGradient);
        }
        self.trace.iterations += 1;
        if self.qr {
            self.trace.qr_steps += 1;
        }
        let Some(trial) = self.trial(&h, &g, &lo, &hi) else {
            return Some(Status::NumericalFailure);
        };
        // Predicted decrease of J = |r|^2 for the step actually taken.
        let step = &trial.step;
        let hs = &h * DVector::from_column_slice(step);
        let pred = -(2.0 * step.iter().zip(&g).map(|(a, b)| a * b).sum::<f64>()
            + step.iter().zip(hs.iter()).map(|(a, b)| a * b).sum::<f64>());
        if pred.is_nan() || pred <= 0.0 {
            // The model cannot be lowered within the bounds: a stationary point to the
            // accuracy of the subproblem.
            return Some(if pred.is_nan() {
                Status::NumericalFailure
            } else {
                Status::SmallGradient
            });
        }
        self.evaluate(trial, pred, pg, observe)
    }
}

impl Tr<'_> {
    /// The scaled model Hessian on the movable parameters.
    fn scaled_h(&self) -> DMatrix<f64> {
        let (k, movable, at) = (self.movable.len(), &self.movable, &self.at);
        DMatrix::from_fn(k, k, |a, b| {
            let (ia, ib) = (movable[a], movable[b]);
            at.jtj[(ia, ib)] / (at.scale[ia] * at.scale[ib])
        })
    }

    /// The model step from the iterate and the trial point it leads to.
    fn trial(&mut self, h: &DMatrix<f64>, g: &[f64], lo: &[f64], hi: &[f64]) -> Option<Trial> {
        let at = &self.at;
        let qrm = at
            .factor
            .as_ref()
            .filter(|_| self.qr)
            .map(|t| QrModel::new(t, &at.scale, &self.movable));
        let model = Model {
            h,
            g,
            qr: qrm.as_ref(),
        };
        let ModelStep {
            step: v_all,
            l,
            u,
            eff,
        } = model_step(&mut self.qp, &model, lo, hi, self.radius)?;
        let k = self.movable.len();
        let mut step = vec![0.0; k];
        let mut hit_box = false;
        let mut x = at.x.clone();
        for a in 0..k {
            let i = self.movable[a];
            let v = v_all[a];
            x[i] = if v == hi[a] && hi[a] < eff {
                self.upper[i]
            } else if v == lo[a] && -lo[a] < eff {
                self.lower[i]
            } else {
                (at.x[i] + v / at.scale[i]).clamp(self.lower[i], self.upper[i])
            };
            hit_box |= (v == u[a] && u[a] == eff && hi[a] > eff)
                || (v == l[a] && l[a] == -eff && lo[a] < -eff);
            step[a] = (x[i] - at.x[i]) * at.scale[i];
        }
        Some(Trial {
            x,
            step,
            hit_box,
            eff,
        })
    }

    /// Evaluate the trial point with predicted decrease `pred` (`pg`: the projected gradient
    /// at the iterate), accept or reject it, update the radius and test convergence.
    fn evaluate(
        &mut self,
        trial: Trial,
        pred: f64,
        pg: f64,
        observe: &mut impl FnMut(&Iteration),
    ) -> Option<Status> {
        let dz = norm(&trial.step);
        self.at.evaluations += 1;
        let trial_cost = match self.problem.residuals(&trial.x, &mut self.r_trial) {
            Ok(()) => self.problem.cost(&self.r_trial),
            Err(_) => f64::INFINITY,
        };
        let cost = self.trace.cost;
        let rho = (cost - trial_cost) / pred;
        let by_cost = trial_cost.is_finite() && trial_cost < cost && rho > 1e-4;
        // Below the resolution of J (roundoff of residuals that are small differences of
        // large coordinates), J cannot rank the points: compare projected gradients instead.
        let noise = NOISE * cost;
        let mut at_trial = None;
        let by_gradient = !by_cost
            && trial_cost.is_finite()
            && pred <= noise
            && (trial_cost - cost).abs() <= noise
            && {
                let (better, lin) = self.ranks_by_gradient(&trial.x, pg);
                at_trial = lin;
                better
            };
        let accepted = by_cost || by_gradient;
        let smax = trial.step.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
        if !accepted || (by_cost && rho < 0.25) {
            self.radius = 0.25 * smax;
        } else if by_cost && rho > 0.75 && trial.hit_box {
            self.radius = self.radius.max(2.0 * trial.eff);
        }
        if accepted {
            self.at.x = trial.x;
            self.trace.cost = trial_cost;
            self.rejected = 0;
            self.unranked = if by_gradient { self.unranked + 1 } else { 0 };
        } else {
            self.rejected += 1;
        }
        let it = Iteration {
            iteration: self.trace.iterations,
            trial_cost,
            cost: self.trace.cost,
            damping: self.radius,
            accepted,
        };
        observe(&it);
        self.trace.history.push(it);
        let zx = lm::scaled_norm(&self.at.x, &self.at.scale);
        if by_gradient {
            std::mem::swap(&mut self.at.r, &mut self.r_trial);
            std::mem::swap(&mut self.at.j, &mut self.j_trial);
            if let Some(lin) = at_trial {
                self.at.take(lin);
            }
        } else if accepted {
            self.at.evaluations += 1;
            let at = &mut self.at;
            let lin = lm::linearise(
                self.problem,
                at.streamed,
                self.qr,
                &at.x,
                &mut at.r,
                &mut at.j,
            );
            let Ok(lin) = lin else {
                return Some(Status::NumericalFailure);
            };
            self.at.take(lin);
        }
        if accepted {
            // converged: J changed by less than `delta`, or by less than its resolution
            // (`REL_DELTA J`, as in LM), or J has not told the iterates apart for
            // `UNRANKED_STEPS` accepted steps in a row (at the minimum to the resolution of
            // J; the projected gradient alone can creep on, J rising by roundoff)
            let change = (cost - self.trace.cost).abs();
            let s = self.s;
            if change < s.delta
                || (s.delta > 0.0
                    && (change < lm::REL_DELTA * self.trace.cost
                        || self.unranked >= UNRANKED_STEPS))
            {
                return Some(Status::Converged);
            }
        }
        if dz <= self.s.x_tol * (1.0 + zx) {
            return Some(Status::SmallStep);
        }
        if self.rejected >= 50 || self.radius.is_nan() || self.radius <= 0.0 {
            return Some(Status::Stalled);
        }
        None
    }

    /// Whether the projected gradient at `x` is below `pg` (the trial linearised for it:
    /// returned to be reused when the step is accepted).
    fn ranks_by_gradient(&mut self, x: &[f64], pg: f64) -> (bool, Option<lm::Linearisation>) {
        self.at.evaluations += 1;
        let streamed = self.at.streamed;
        match lm::linearise(
            self.problem,
            streamed,
            self.qr,
            x,
            &mut self.r_trial,
            &mut self.j_trial,
        ) {
            Ok(lin) => {
                let better = projected_gradient(
                    &lin.1,
                    x,
                    self.lower,
                    self.upper,
                    &self.at.scale,
                    &self.movable,
                ) < pg;
                (better, Some(lin))
            }
            Err(_) => (false, None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_problems::Rosenbrock as Rosen;

    #[test]
    fn unbounded_rosenbrock_reaches_the_minimum() {
        let s = Settings {
            delta: 0.0,
            ..Settings::default()
        };
        let inf = f64::INFINITY;
        let sol = solve(&Rosen, &[-1.2, 1.0], &[-inf; 2], &[inf; 2], &s, |_| {});
        assert!(sol.status.is_converged(), "{:?}", sol.status);
        assert!(
            (sol.x[0] - 1.0).abs() < 1e-10 && (sol.x[1] - 1.0).abs() < 1e-10,
            "{:?}",
            sol.x
        );
    }

    #[test]
    fn bounded_rosenbrock_stops_exactly_on_the_bound() {
        // With x <= 0.5 the minimum is at (0.5, 0.25): on the bound, y free.
        let s = Settings {
            delta: 0.0,
            ..Settings::default()
        };
        let inf = f64::INFINITY;
        let sol = solve(&Rosen, &[-1.2, 1.0], &[-inf, -inf], &[0.5, inf], &s, |_| {});
        assert!(sol.status.is_converged(), "{:?}", sol.status);
        eprintln!("{:?} {:?}", sol.status, sol.history);
        assert_eq!(sol.x[0], 0.5);
        assert!((sol.x[1] - 0.25).abs() < 1e-12, "{:?}", sol.x);
    }

    #[test]
    fn a_parameter_with_equal_bounds_does_not_move() {
        let s = Settings {
            delta: 0.0,
            ..Settings::default()
        };
        let inf = f64::INFINITY;
        let sol = solve(&Rosen, &[0.3, 1.0], &[0.3, -inf], &[0.3, inf], &s, |_| {});
        assert!(sol.status.is_converged(), "{:?}", sol.status);
        assert_eq!(sol.x[0], 0.3);
        assert!((sol.x[1] - 0.09).abs() < 1e-12, "{:?}", sol.x);
    }

    #[test]
    fn the_clarabel_solver_is_reused_with_updated_data() {
        let mut qp = BoxQp::new(2);
        let p = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 2.0]);
        // min x^2 + y^2 + x y / 2 - 2 x - 8 y in [-1, 1]^2: y on its upper side, x = (2 - 0.5) / 2.
        let t = qp
            .solve(&p, &[-2.0, -8.0], &[-1.0, -1.0], &[1.0, 1.0])
            .unwrap();
        assert!(
            (t[0] - 0.75).abs() < 1e-8 && (t[1] - 1.0).abs() < 1e-8,
            "{t:?}"
        );
        let t = qp
            .solve(&(p * 2.0), &[4.0, 0.0], &[-0.5, -1.0], &[1.0, 1.0])
            .unwrap();
        // 2 x^2 + 2 y^2 + x y + 4 x: x on its lower side -0.5, y = 0.5 / 4.
        assert!(
            (t[0] + 0.5).abs() < 1e-8 && (t[1] - 0.125).abs() < 1e-8,
            "{t:?}"
        );
        assert_eq!(qp.reused, 1, "the second solve reused the first solver");
    }
}
