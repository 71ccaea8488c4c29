#![warn(missing_docs)]
//! Solvers, separate from the problems they solve: a [`LeastSquares`] problem is anything
//! that gives residuals and a Jacobian; [`lm`] is the seed paper's Levenberg-Marquardt
//! (eq. 17), [`trust_region`] the bounded trust-region method (clarabel subproblems), and
//! [`robust`] the robust losses (IRLS around either). Convergence is a [`Status`], never an
//! error.

pub mod cancel;
pub mod lm;
pub mod robust;
pub mod test_problems;
pub mod trust_region;
pub mod tsqr;

use nalgebra::{DMatrix, DVector};

/// Why a problem could not be evaluated at a point (a measurement plugin failed, a model
/// produced a value it cannot use, ...). The solvers treat it as a failed step; the problem's
/// own error travels inside ([`EvalError::source`](std::error::Error::source) and
/// [`EvalError::downcast_ref`]) for whoever reports it.
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct EvalError(Box<dyn std::error::Error + Send + Sync>);

impl EvalError {
    /// Wrap the problem's error (any error type, or a message).
    pub fn new(error: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> EvalError {
        EvalError(error.into())
    }

    /// The problem's error, if it is an `E`.
    pub fn downcast_ref<E: std::error::Error + 'static>(&self) -> Option<&E> {
        self.0.downcast_ref()
    }
}

/// A solver setting that cannot be used; the message names the `solver.` key of the config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// A number outside its range.
    #[error("solver.{key}: must be {rule}, got {value}")]
    OutOfRange {
        /// The key under `solver:`.
        key: &'static str,
        /// The rule, e.g. `>= 0` or `in [0, 1)`.
        rule: &'static str,
        /// The value given.
        value: f64,
    },
    /// `solver.loss` names no loss.
    #[error("solver.loss: unknown loss `{0}` (use huber or cauchy)")]
    UnknownLoss(String),
    /// `solver.loss` without `solver.loss_scale`.
    #[error(
        "solver.loss_scale: is required with solver.loss (a residual distance, in the config's length unit, above which a point counts as an outlier)"
    )]
    MissingLossScale,
}

/// A nonlinear least-squares problem `min J(x)`, `J = cost(r(x))`.
pub trait LeastSquares {
    /// Number of unknowns.
    fn n_params(&self) -> usize;
    /// Number of residuals.
    fn n_residuals(&self) -> usize;
    /// Residuals at `x`.
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError>;
    /// Residuals and Jacobian (`n_residuals x n_params`) at `x`.
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), EvalError>;
    /// The criterion from residuals (default: sum of squares).
    fn cost(&self, r: &[f64]) -> f64 {
        r.iter().map(|v| v * v).sum()
    }
    /// Residuals at `x` and the normal equations `(J^T J, J^T r)` of the Jacobian there.
    /// The default forms the dense Jacobian ([`LeastSquares::jacobian`]) and
    /// [`normal_equations`]; problems that can accumulate the sums over their rows without it
    /// override this and [`LeastSquares::streams`].
    fn normal_equations(
        &self,
        x: &[f64],
        r: &mut [f64],
    ) -> Result<(DMatrix<f64>, DVector<f64>), EvalError> {
        let mut j = DMatrix::zeros(self.n_residuals(), self.n_params());
        self.jacobian(x, r, &mut j)?;
        Ok(normal_equations(&j, r))
    }
    /// Whether [`LeastSquares::normal_equations`] avoids the dense Jacobian (then [`lm`]
    /// solves large problems on the normal equations alone). Default: no.
    fn streams(&self) -> bool {
        false
    }
    /// Residuals at `x` and the R factor of `[J | r]` (`(n + 1) x (n + 1)`, see
    /// [`tsqr::r_of_dense`]), for the QR steps of [`lm`] on ill-conditioned problems. The
    /// default forms the dense Jacobian; problems that [`LeastSquares::streams`] override it
    /// with blocks of rows ([`tsqr::Triangle`], [`tsqr::combine`]).
    fn r_factor(&self, x: &[f64], r: &mut [f64]) -> Result<tsqr::Triangle, EvalError> {
        let mut j = DMatrix::zeros(self.n_residuals(), self.n_params());
        self.jacobian(x, r, &mut j)?;
        Ok(tsqr::r_of_dense(&j, r))
    }
}

/// Residuals above which [`lm::solve`] works on the streamed normal equations of problems
/// that [`LeastSquares::streams`] (no dense Jacobian; the solution carries
/// [`Solution::gram`] instead).
pub const STREAM_RESIDUALS: usize = 60_000;

/// Column norms from a Gram matrix `J^T J` (`sqrt` of its diagonal; zero or non-finite
/// columns get 1), like [`column_norms`] of `J`.
pub fn gram_norms(jtj: &DMatrix<f64>) -> Vec<f64> {
    (0..jtj.ncols())
        .map(|k| {
            let n = jtj[(k, k)].max(0.0).sqrt();
            if n > 0.0 && n.is_finite() { n } else { 1.0 }
        })
        .collect()
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// `|J(x + dx) - J(x)| < delta` on an accepted step (seed eq. 17 stopping rule).
    Converged,
    /// The step became negligible relative to the parameters.
    SmallStep,
    /// The gradient vanished (already at a stationary point).
    SmallGradient,
    /// No step decreased J even with very large damping.
    Stalled,
    /// The iteration limit was reached before convergence.
    MaxIterations,
    /// The problem produced non-finite values or a singular system.
    NumericalFailure,
    /// The plain criterion at the estimate is above its value at the start (a robust loss
    /// that traded the fit for down-weighted rows): not a result to export.
    CostIncreased,
    /// Stopped between iterations by [`cancel::request`] (Ctrl-C in the Python package).
    Cancelled,
}

impl Status {
    /// Name used in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::SmallStep => "converged-small-step",
            Status::SmallGradient => "converged-small-gradient",
            Status::Stalled => "stalled",
            Status::MaxIterations => "max-iterations",
            Status::NumericalFailure => "numerical-failure",
            Status::CostIncreased => "cost-increased",
            Status::Cancelled => "cancelled",
        }
    }

    /// True for the converged variants.
    pub fn is_converged(self) -> bool {
        matches!(
            self,
            Status::Converged | Status::SmallStep | Status::SmallGradient
        )
    }
}

/// One iteration of a solver, for reports and progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Iteration {
    /// Iteration number (1-based).
    pub iteration: usize,
    /// J at the trial point.
    pub trial_cost: f64,
    /// J after the iteration.
    pub cost: f64,
    /// Damping (LM) or radius (trust region) used.
    pub damping: f64,
    /// Whether the step was accepted.
    pub accepted: bool,
}

/// Result of a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// The estimate.
    pub x: Vec<f64>,
    /// How it ended.
    pub status: Status,
    /// Iterations performed (accepted or not).
    pub iterations: usize,
    /// J at the start.
    pub initial_cost: f64,
    /// J at the end.
    pub final_cost: f64,
    /// Per-iteration history.
    pub history: Vec<Iteration>,
    /// Residuals at the estimate.
    pub residuals: Vec<f64>,
    /// Jacobian at the estimate (`0 x n` when the solve was streamed: see `gram`).
    pub jacobian: DMatrix<f64>,
    /// `J^T J` at the estimate when the solve worked on streamed normal equations
    /// (no dense Jacobian), else `None`.
    pub gram: Option<DMatrix<f64>>,
    /// `J^T J` at the start `x0` when the solve worked on streamed normal equations (the
    /// first linearisation, [`LeastSquares::normal_equations`] at `x0`), else `None`: what a
    /// caller needing the Gram matrix at the start reuses instead of streaming the Jacobian
    /// once more (the same bits).
    pub start_gram: Option<DMatrix<f64>>,
    /// Residual/Jacobian evaluations.
    pub evaluations: usize,
    /// Steps solved by QR instead of the normal equations because the column-scaled damped
    /// Gram matrix was ill-conditioned ([`lm::Settings::qr_rcond`]); 0 when the normal
    /// equations served throughout (and always for the trust-region solver).
    pub qr_steps: usize,
}

/// The iterate of a solve and its linearisation, as both solvers carry it between
/// iterations, and the one place a [`Solution`] is assembled.
pub(crate) struct Linearised {
    /// The iterate.
    pub(crate) x: Vec<f64>,
    /// Residuals at `x`.
    pub(crate) r: Vec<f64>,
    /// Jacobian at `x` (`m x n`; `0 x n` when streamed).
    pub(crate) j: DMatrix<f64>,
    /// `J^T J` at `x`.
    pub(crate) jtj: DMatrix<f64>,
    /// `J^T r` at `x`.
    pub(crate) jtr: DVector<f64>,
    /// Column scale: the largest column norms of J seen so far.
    pub(crate) scale: Vec<f64>,
    /// The factor of `[J | r]` at `x` (QR mode).
    pub(crate) factor: Option<tsqr::Triangle>,
    /// Whether the solve works on streamed normal equations.
    pub(crate) streamed: bool,
    /// Residual/Jacobian evaluations so far.
    pub(crate) evaluations: usize,
}

/// The record of a solve beside its iterate, as both solvers keep it: the criterion now, the
/// iterations so far and their history, the steps solved by QR.
pub(crate) struct Trace {
    pub(crate) cost: f64,
    pub(crate) history: Vec<Iteration>,
    pub(crate) iterations: usize,
    pub(crate) qr_steps: usize,
}

impl Trace {
    /// Before the first iteration, at criterion `cost`.
    pub(crate) fn start(cost: f64) -> Trace {
        Trace {
            cost,
            history: Vec::new(),
            iterations: 0,
            qr_steps: 0,
        }
    }
}

/// A solver's state between iterations, as [`drive`] runs it.
pub(crate) trait Iterate {
    /// The record so far.
    fn trace(&self) -> &Trace;
    /// One iteration; `Some(status)` ends the solve.
    fn iterate(&mut self, observe: &mut impl FnMut(&Iteration)) -> Option<Status>;
}

/// Iterate `run` until an iteration ends the solve or `max_iterations` are done; a problem with
/// nothing that can move (`can_move` false) is at a stationary point from the start.
pub(crate) fn drive(
    run: &mut impl Iterate,
    max_iterations: usize,
    can_move: bool,
    observe: &mut impl FnMut(&Iteration),
) -> Status {
    if !can_move {
        return Status::SmallGradient;
    }
    while run.trace().iterations < max_iterations {
        if cancel::requested() {
            return Status::Cancelled;
        }
        if let Some(end) = run.iterate(observe) {
            return end;
        }
    }
    Status::MaxIterations
}

impl Linearised {
    /// At `x`, not yet evaluated (one evaluation counted: the first linearisation).
    pub(crate) fn empty(x: Vec<f64>, m: usize, n: usize, streamed: bool) -> Linearised {
        Linearised {
            x,
            r: vec![0.0; m],
            j: DMatrix::zeros(if streamed { 0 } else { m }, n),
            jtj: DMatrix::zeros(0, 0),
            jtr: DVector::zeros(0),
            scale: Vec::new(),
            factor: None,
            streamed,
            evaluations: 1,
        }
    }

    /// The first linearisation, at `x`: the column scale is its column norms.
    pub(crate) fn start(&mut self, problem: &dyn LeastSquares) -> Result<(), EvalError> {
        let (jtj, jtr, norms, factor) = lm::linearise(
            problem,
            self.streamed,
            false,
            &self.x,
            &mut self.r,
            &mut self.j,
        )?;
        (self.jtj, self.jtr, self.scale, self.factor) = (jtj, jtr, norms, factor);
        Ok(())
    }

    /// Take a new linearisation at `x` (the residuals already in `r`); the column scale keeps
    /// the larger norm per column.
    pub(crate) fn take(&mut self, (jtj, jtr, norms, factor): lm::Linearisation) {
        for (d, c) in self.scale.iter_mut().zip(norms) {
            *d = d.max(c);
        }
        (self.jtj, self.jtr, self.factor) = (jtj, jtr, factor);
    }

    /// The solution of a solve that could not evaluate its start.
    pub(crate) fn failed(self) -> Solution {
        self.into_solution(
            Status::NumericalFailure,
            f64::NAN,
            None,
            Trace::start(f64::NAN),
        )
    }

    /// The solution ending at this iterate, from `initial_cost` (and `J^T J` there when
    /// streamed) along `trace`.
    pub(crate) fn into_solution(
        self,
        status: Status,
        initial_cost: f64,
        start_gram: Option<DMatrix<f64>>,
        trace: Trace,
    ) -> Solution {
        Solution {
            x: self.x,
            status,
            iterations: trace.iterations,
            initial_cost,
            final_cost: trace.cost,
            history: trace.history,
            residuals: self.r,
            jacobian: self.j,
            gram: self.streamed.then_some(self.jtj),
            start_gram,
            evaluations: self.evaluations,
            qr_steps: trace.qr_steps,
        }
    }
}

/// Column norms of a Jacobian (zero columns get 1), for scaling.
pub fn column_norms(j: &DMatrix<f64>) -> Vec<f64> {
    j.column_iter()
        .map(|c| {
            let n = c.norm();
            if n > 0.0 && n.is_finite() { n } else { 1.0 }
        })
        .collect()
}

/// Residual rows above which [`normal_equations`] works on row blocks in parallel.
pub const PARALLEL_RESIDUALS: usize = 6000;

/// Rows per block of [`normal_equations`] (fixed: the sums do not depend on the thread count).
const NORMAL_BLOCK: usize = 4096;

/// `(J^T J, J^T r)`. Up to [`PARALLEL_RESIDUALS`] rows exactly nalgebra's `tr_mul`; above,
/// the rows are cut into fixed blocks whose partial products (upper triangle, mirrored) are
/// computed in parallel (rayon, `RAYON_NUM_THREADS`) and added in block order, so the result
/// has the same bits for any number of threads.
pub fn normal_equations(j: &DMatrix<f64>, r: &[f64]) -> (DMatrix<f64>, DVector<f64>) {
    use rayon::prelude::*;
    let (m, n) = j.shape();
    if m <= PARALLEL_RESIDUALS {
        return (j.tr_mul(j), j.tr_mul(&DVector::from_column_slice(r)));
    }
    let data = j.as_slice();
    let starts: Vec<usize> = (0..m).step_by(NORMAL_BLOCK).collect();
    let parts: Vec<(Vec<f64>, Vec<f64>)> = starts
        .par_iter()
        .map(|&s| {
            let e = (s + NORMAL_BLOCK).min(m);
            let col = |k: usize| &data[k * m + s..k * m + e];
            let mut a = vec![0.0; n * n];
            let mut b = vec![0.0; n];
            for p in 0..n {
                let cp = col(p);
                for q in p..n {
                    a[p * n + q] = dot4(cp, col(q));
                }
                b[p] = dot4(cp, &r[s..e]);
            }
            (a, b)
        })
        .collect();
    let mut a = vec![0.0; n * n];
    let mut b = vec![0.0; n];
    for (pa, pb) in &parts {
        a.iter_mut().zip(pa).for_each(|(x, y)| *x += y);
        b.iter_mut().zip(pb).for_each(|(x, y)| *x += y);
    }
    let jtj = DMatrix::from_fn(
        n,
        n,
        |p, q| {
            if p <= q { a[p * n + q] } else { a[q * n + p] }
        },
    );
    (jtj, DVector::from_vec(b))
}

/// Dot product with four independent partial sums (fixed order).
fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tall(m: usize, n: usize) -> (DMatrix<f64>, Vec<f64>) {
        let mut seed = 7u64;
        let mut next = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let j = DMatrix::from_fn(m, n, |_, _| next());
        let r = (0..m).map(|_| next()).collect();
        (j, r)
    }

    #[test]
    fn blocked_normal_equations_match_tr_mul_and_ignore_thread_count() {
        let (j, r) = tall(3 * PARALLEL_RESIDUALS + 17, 5);
        let (a, b) = normal_equations(&j, &r);
        let (a0, b0) = (j.tr_mul(&j), j.tr_mul(&DVector::from_column_slice(&r)));
        assert!((&a - &a0).abs().max() < 1e-10 * a0.abs().max());
        assert!((&b - &b0).abs().max() < 1e-10 * b0.abs().max());
        assert_eq!(a, a.transpose());
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (at, bt) = pool.install(|| normal_equations(&j, &r));
            assert_eq!(at, a, "{threads} threads");
            assert_eq!(bt, b, "{threads} threads");
        }
        // small problems: exactly tr_mul
        let (js, rs) = tall(100, 4);
        let (a, b) = normal_equations(&js, &rs);
        assert_eq!(a, js.tr_mul(&js));
        assert_eq!(b, js.tr_mul(&DVector::from_column_slice(&rs)));
    }
}
