//! Levenberg-Marquardt exactly as the seed paper's eq. (17), with column scaling:
//! `dz = -(Gs^T Gs + mu E)^-1 Gs^T P`, `Gs = G D^-1`, `dx = D^-1 dz`; a step is accepted if
//! it lowers J, then `mu <- mu / eta`, else it is rejected and `mu <- mu * eta`
//! (the paper's intent: less damping after a success, more after a failure); stop when
//! `|J(x + dx) - J(x)| < delta` on an accepted step, or when that change is below
//! [`REL_DELTA`] `* J` (relative test: `delta` is absolute, m^2, and J grows with the number
//! of rows, so without it large data sets would iterate on roundoff; `delta: 0` switches both
//! off).
//!
//! `J^T J` and `J^T r` are formed once per Jacobian ([`super::normal_equations`]) and reused
//! by the steps that follow a rejected one; the trial buffers are reused across iterations.
//!
//! *QR fallback.* Forming `Gs^T Gs` squares the condition number: a step from its Cholesky
//! factor carries a relative error of about `cond(Gs^T Gs + mu E) * 1e-16`. Every step
//! therefore estimates the reciprocal condition number of the matrix it factors (from the
//! Cholesky factor, [`rcond`]: `O(n^2)`, a few triangular solves); below
//! [`Settings::qr_rcond`] (default [`QR_RCOND`]), or when the Cholesky factorisation fails,
//! that step and every later one of the solve are taken by QR instead: the R factor of
//! `[J | r]` ([`LeastSquares::r_factor`]: the dense Jacobian through [`super::tsqr`], or
//! blocks of rows for streamed problems, which then take their normal equations from the
//! factor, `J^T J = R^T R`), and per step one small QR of `[R D^-1; sqrt(mu) E]`
//! ([`super::tsqr::damped_step`]), whose error is `cond(Gs) * 1e-16`. The solution counts
//! those steps ([`Solution::qr_steps`]). A well-conditioned problem never triggers it and
//! iterates exactly as without it (the estimate only reads the factor).

use super::tsqr::{self, Triangle};
use super::{
    EvalError, Iterate, Iteration, LeastSquares, Linearised, SettingsError, Solution, Status,
    Trace, column_norms, drive,
};
use nalgebra::{DMatrix, DVector};

/// Default of [`Settings::qr_rcond`]: `1e-10`, i.e. the step is taken by QR once the
/// column-scaled damped Gram matrix has a condition number above `1e10` (the scaled
/// Jacobian above `1e5`). There the normal equations keep at most about six significant
/// digits of the step in its weakest direction (`1e10 * 1.1e-16`, times a small multiple
/// for the 1-norm estimate and the factorisation), the precision of the measurements
/// themselves (a micrometre on metres); well-posed calibrations, column-scaled, sit at
/// `1e2..1e8` and keep the faster Cholesky step; QR keeps `1e5 * 1e-16` there.
pub const QR_RCOND: f64 = 1e-10;

/// Relative stopping tolerance: an accepted step that changes J by less than `REL_DELTA * J`
/// converges (status `converged`, like the absolute `delta` test). `delta: 0` switches both
/// J-change tests off (iterate until the step or damping tests stop).
pub const REL_DELTA: f64 = 1e-12;

/// Settings of the LM solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Initial damping mu (on the unit-scaled normal matrix).
    pub mu: f64,
    /// Damping factor eta (> 1).
    pub eta: f64,
    /// Stop when an accepted step changes J by less than this (m^2 for point criteria), or by
    /// less than [`REL_DELTA`] times J.
    pub delta: f64,
    /// Stop when the scaled step is below `x_tol * (1 + |D x|)`.
    pub x_tol: f64,
    /// Iteration limit.
    pub max_iterations: usize,
    /// Reciprocal condition estimate of the column-scaled damped Gram matrix below which the
    /// steps are solved by QR (see the module documentation); 0 switches the fallback off.
    pub qr_rcond: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            mu: 1e-3,
            eta: 10.0,
            delta: 1e-15,
            x_tol: 1e-14,
            max_iterations: 300,
            qr_rcond: QR_RCOND,
        }
    }
}

impl Settings {
    /// Check the settings; the message names the key.
    pub fn validate(&self) -> Result<(), SettingsError> {
        let out = |key, rule, value| SettingsError::OutOfRange { key, rule, value };
        if !(self.mu.is_finite() && self.mu >= 0.0) {
            return Err(out("mu", ">= 0", self.mu));
        }
        if !(self.eta.is_finite() && self.eta > 1.0) {
            return Err(out("eta", "> 1", self.eta));
        }
        if !(self.delta.is_finite() && self.delta >= 0.0) {
            return Err(out("delta", ">= 0", self.delta));
        }
        if !(self.x_tol.is_finite() && self.x_tol >= 0.0) {
            return Err(out("x_tol", ">= 0", self.x_tol));
        }
        if !(self.qr_rcond.is_finite() && (0.0..1.0).contains(&self.qr_rcond)) {
            return Err(out("qr_rcond", "in [0, 1)", self.qr_rcond));
        }
        Ok(())
    }
}

/// One damped Gauss-Newton step of eq. (17) in scaled variables: returns `dx`.
pub fn lm_step(
    jtj: &DMatrix<f64>,
    jtr: &DVector<f64>,
    scale: &[f64],
    mu: f64,
) -> Option<DVector<f64>> {
    match checked_step(jtj, jtr, scale, mu, 0.0) {
        Step::Solved(dx) => Some(dx),
        Step::IllConditioned => None,
    }
}

/// A step from the normal equations, or the verdict that they cannot give one accurately.
enum Step {
    Solved(DVector<f64>),
    /// The Cholesky factorisation failed, or the reciprocal condition estimate is below the
    /// threshold.
    IllConditioned,
}

/// [`lm_step`] that also refuses (`IllConditioned`) when [`rcond`] of the scaled damped
/// matrix is below `threshold` (0: never estimated).
fn checked_step(
    jtj: &DMatrix<f64>,
    jtr: &DVector<f64>,
    scale: &[f64],
    mu: f64,
    threshold: f64,
) -> Step {
    let n = jtr.len();
    let mut a = DMatrix::from_fn(n, n, |i, k| jtj[(i, k)] / (scale[i] * scale[k]));
    for i in 0..n {
        a[(i, i)] += mu;
    }
    let anorm = (threshold > 0.0).then(|| one_norm(&a));
    let g = DVector::from_fn(n, |i, _| jtr[i] / scale[i]);
    let Some(ch) = a.cholesky() else {
        return Step::IllConditioned;
    };
    if let Some(anorm) = anorm
        && rcond(anorm, &ch) < threshold
    {
        return Step::IllConditioned;
    }
    let dz = ch.solve(&(-g));
    Step::Solved(DVector::from_fn(n, |i, _| dz[i] / scale[i]))
}

/// The 1-norm (largest column sum of magnitudes).
fn one_norm(a: &DMatrix<f64>) -> f64 {
    a.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// Reciprocal condition estimate `1 / (|A|_1 est|A^-1|_1)` of a symmetric positive definite
/// `A` (`anorm` = its 1-norm) from its Cholesky factor: Hager's estimator of `|A^-1|_1` with
/// Higham's refinements (LAPACK `dlacon`: at most five iterations of two solves, then the
/// alternating-sign test vector). The estimate of `|A^-1|_1` is a lower bound, nearly always
/// within a factor 3, so the result can only err towards a larger `rcond` by that much.
pub fn rcond(anorm: f64, ch: &nalgebra::Cholesky<f64, nalgebra::Dyn>) -> f64 {
    let n = ch.l_dirty().nrows();
    if n == 0 {
        return 1.0;
    }
    let norm1 = |v: &DVector<f64>| v.iter().map(|x| x.abs()).sum::<f64>();
    let mut x = DVector::from_element(n, 1.0 / n as f64);
    let mut est = 0.0f64;
    let mut last: Option<usize> = None;
    for it in 0..5 {
        let y = ch.solve(&x);
        let e = norm1(&y);
        if it > 0 && e <= est {
            break;
        }
        est = e;
        let sign = y.map(|v| if v >= 0.0 { 1.0 } else { -1.0 });
        let z = ch.solve(&sign);
        let (j, zj) = z
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |acc, (i, v)| {
                if v.abs() > acc.1 { (i, v.abs()) } else { acc }
            });
        if it > 0 && (zj <= z.dot(&x) || last == Some(j)) {
            break;
        }
        last = Some(j);
        x.fill(0.0);
        x[j] = 1.0;
    }
    let alt = DVector::from_fn(n, |i, _| {
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        s * (1.0 + i as f64 / (n.max(2) - 1) as f64)
    });
    let est = est.max(2.0 * norm1(&ch.solve(&alt)) / (3.0 * n as f64));
    let rc = 1.0 / (anorm * est);
    if rc.is_finite() { rc } else { 0.0 }
}

/// Minimise `problem` from `x0`; `observe` sees every iteration (for progress bars).
/// Problems above [`super::STREAM_RESIDUALS`] residuals that [`LeastSquares::streams`] are
/// solved on their streamed normal equations ([`solve_with`]).
pub fn solve(
    problem: &dyn LeastSquares,
    x0: &[f64],
    s: &Settings,
    observe: impl FnMut(&Iteration),
) -> Solution {
    let streamed = problem.streams() && problem.n_residuals() > super::STREAM_RESIDUALS;
    solve_with(problem, x0, s, streamed, observe)
}

/// `(J^T J, J^T r, column norms of J, R factor of [J | r] in QR mode)` of one linearisation.
pub(super) type Linearisation = (DMatrix<f64>, DVector<f64>, Vec<f64>, Option<Triangle>);

/// Residuals `r` and the normal equations at `x`: streamed
/// ([`LeastSquares::normal_equations`], `j` untouched) or from the dense Jacobian `j`; with
/// the column norms of that Jacobian. In `qr` mode also the factor of `[J | r]`: streamed
/// problems then compute only the factor ([`LeastSquares::r_factor`]) and take the normal
/// equations from it (`J^T J = R^T R`, `J^T r = R^T Q^T r`).
pub(super) fn linearise(
    problem: &dyn LeastSquares,
    streamed: bool,
    qr: bool,
    x: &[f64],
    r: &mut [f64],
    j: &mut DMatrix<f64>,
) -> Result<Linearisation, EvalError> {
    match (streamed, qr) {
        (true, false) => {
            let (jtj, jtr) = problem.normal_equations(x, r)?;
            let norms = super::gram_norms(&jtj);
            Ok((jtj, jtr, norms, None))
        }
        (true, true) => {
            let t = problem.r_factor(x, r)?;
            let (jtj, jtr) = normal_of(&t);
            let norms = super::gram_norms(&jtj);
            Ok((jtj, jtr, norms, Some(t)))
        }
        (false, _) => {
            problem.jacobian(x, r, j)?;
            let (jtj, jtr) = super::normal_equations(j, r);
            let t = qr.then(|| tsqr::r_of_dense(j, r));
            Ok((jtj, jtr, column_norms(j), t))
        }
    }
}

/// `(R^T R, R^T c)` of the factor `[R c; 0 rho]` of `[J | r]`: the normal equations.
fn normal_of(t: &Triangle) -> (DMatrix<f64>, DVector<f64>) {
    let n = t.ncols() - 1;
    let f = t.r();
    let r = f.view((0, 0), (n, n));
    let c = f.view((0, n), (n, 1));
    let jtj = r.tr_mul(&r);
    let jtj = DMatrix::from_fn(n, n, |p, q| if p <= q { jtj[(p, q)] } else { jtj[(q, p)] });
    (jtj, r.tr_mul(&c).column(0).into_owned())
}

/// [`solve`] with the choice made: `streamed` works on [`LeastSquares::normal_equations`]
/// alone (the solution's `jacobian` is `0 x n` and `gram` holds `J^T J`), else on the dense
/// Jacobian. The iterates agree to roundoff.
pub fn solve_with(
    problem: &dyn LeastSquares,
    x0: &[f64],
    s: &Settings,
    streamed: bool,
    mut observe: impl FnMut(&Iteration),
) -> Solution {
    let m = problem.n_residuals();
    let mut at = Linearised::empty(x0.to_vec(), m, problem.n_params(), streamed);
    // normal equations of the current Jacobian; recomputed only when it changes
    if at.start(problem).is_err() {
        return at.failed();
    }
    let start_gram = streamed.then(|| at.jtj.clone());
    let initial_cost = problem.cost(&at.r);
    let mut run = Lm {
        problem,
        s,
        at,
        trace: Trace::start(initial_cost),
        mu: s.mu,
        r_trial: vec![0.0; m],
        trial: vec![0.0; problem.n_params()],
        qr: false,
        last_accepted: true,
    };
    let status = drive(
        &mut run,
        s.max_iterations,
        problem.n_params() > 0,
        &mut observe,
    );
    run.at
        .into_solution(status, initial_cost, start_gram, run.trace)
}

/// The state of one Levenberg-Marquardt solve between iterations.
struct Lm<'a> {
    problem: &'a dyn LeastSquares,
    s: &'a Settings,
    /// The iterate and its linearisation.
    at: Linearised,
    /// The criterion, iterations, history and QR steps so far.
    trace: Trace,
    mu: f64,
    r_trial: Vec<f64>,
    trial: Vec<f64>,
    /// QR mode: set by the first ill-conditioned step, kept for the rest of the solve.
    qr: bool,
    /// Whether the last step was accepted (the start counts as one: see the speculation in
    /// [`Lm::evaluate_trial`]).
    last_accepted: bool,
}

impl Iterate for Lm<'_> {
    fn trace(&self) -> &Trace {
        &self.trace
    }

    fn iterate(&mut self, observe: &mut impl FnMut(&Iteration)) -> Option<Status> {
        let n = self.trial.len();
        let at = &self.at;
        let gnorm = (0..n)
            .map(|i| (at.jtr[i] / at.scale[i]).abs())
            .fold(0.0, f64::max);
        if gnorm == 0.0 {
            return Some(Status::SmallGradient);
        }
        self.trace.iterations += 1;
        let Some(dx) = self.direction() else {
            return Some(Status::NumericalFailure);
        };
        for ((t, a), b) in self.trial.iter_mut().zip(&self.at.x).zip(dx.iter()) {
            *t = a + b;
        }
        self.at.evaluations += 1;
        let (trial_cost, speculated) = self.evaluate_trial();
        let accepted = trial_cost.is_finite() && trial_cost < self.trace.cost;
        self.last_accepted = accepted;
        let old = self.trace.cost;
        if accepted {
            std::mem::swap(&mut self.at.x, &mut self.trial);
            self.trace.cost = trial_cost;
            self.mu /= self.s.eta;
        } else {
            self.mu *= self.s.eta;
        }
        let it = Iteration {
            iteration: self.trace.iterations,
            trial_cost,
            cost: self.trace.cost,
            damping: self.mu,
            accepted,
        };
        observe(&it);
        self.trace.history.push(it);
        let zx = scaled_norm(&self.at.x, &self.at.scale);
        let dz = scaled_norm(dx.as_slice(), &self.at.scale);
        if accepted && let Some(end) = self.accept(speculated, old) {
            return Some(end);
        }
        // a rejected step that changes J by less than its roundoff: nothing left to gain
        if !accepted
            && self.s.delta > 0.0
            && (trial_cost - self.trace.cost).abs() < REL_DELTA * self.trace.cost
        {
            return Some(Status::Converged);
        }
        if dz <= self.s.x_tol * (1.0 + zx) {
            return Some(Status::SmallStep);
        }
        if self.mu > 1e16 {
            return Some(Status::Stalled);
        }
        None
    }
}

impl Lm<'_> {
    /// The damped step from the normal equations, or from the QR factor of `[J | r]` once
    /// they are too ill-conditioned (QR mode is kept from then on); `None`: no step.
    fn direction(&mut self) -> Option<DVector<f64>> {
        let s = self.s;
        let at = &mut self.at;
        let normal = if self.qr {
            Step::IllConditioned
        } else {
            checked_step(&at.jtj, &at.jtr, &at.scale, self.mu, s.qr_rcond)
        };
        match normal {
            Step::Solved(dx) => Some(dx),
            Step::IllConditioned if s.qr_rcond > 0.0 => {
                self.qr = true;
                if at.factor.is_none() {
                    // the factor of the current linearisation (x, r unchanged)
                    at.factor = if at.streamed {
                        at.evaluations += 1;
                        self.problem.r_factor(&at.x, &mut at.r).ok()
                    } else {
                        Some(tsqr::r_of_dense(&at.j, &at.r))
                    };
                }
                self.trace.qr_steps += 1;
                at.factor
                    .as_ref()
                    .and_then(|t| tsqr::damped_step(t, &at.scale, self.mu))
            }
            Step::IllConditioned => None,
        }
    }

    /// The criterion at the trial point. Streamed, after an accepted step (the next one is
    /// likely accepted too): the trial is linearised at once, and an accepted trial is not
    /// evaluated a second time for its normal equations (one pass over the rows instead of
    /// two; a rejected one costs a Jacobian pass instead of a residual pass). The same numbers
    /// either way.
    fn evaluate_trial(&mut self) -> (f64, Option<Linearisation>) {
        let at = &mut self.at;
        let mut speculated = None;
        if at.streamed && self.last_accepted {
            speculated = linearise(
                self.problem,
                at.streamed,
                self.qr,
                &self.trial,
                &mut self.r_trial,
                &mut at.j,
            )
            .ok();
        }
        let trial_cost = if speculated.is_some() {
            self.problem.cost(&self.r_trial)
        } else {
            match self.problem.residuals(&self.trial, &mut self.r_trial) {
                Ok(()) => self.problem.cost(&self.r_trial),
                Err(_) => f64::INFINITY,
            }
        };
        (trial_cost, speculated)
    }

    /// After an accepted step to `x`: the linearisation there (the speculated one, or a new
    /// one) and the convergence test on the change of J from `old`.
    fn accept(&mut self, speculated: Option<Linearisation>, old: f64) -> Option<Status> {
        let lin = match speculated {
            Some(v) => {
                // `x` is the trial now; its residuals are in `r_trial`
                std::mem::swap(&mut self.at.r, &mut self.r_trial);
                Ok(v)
            }
            None => {
                self.at.evaluations += 1;
                let at = &mut self.at;
                linearise(
                    self.problem,
                    at.streamed,
                    self.qr,
                    &at.x,
                    &mut at.r,
                    &mut at.j,
                )
            }
        };
        let Ok(lin) = lin else {
            return Some(Status::NumericalFailure);
        };
        self.at.take(lin);
        let change = (old - self.trace.cost).abs();
        if change < self.s.delta || (self.s.delta > 0.0 && change < REL_DELTA * self.trace.cost) {
            return Some(Status::Converged);
        }
        None
    }
}

/// `|D v|` for the column scale `D`.
pub(super) fn scaled_norm(v: &[f64], scale: &[f64]) -> f64 {
    v.iter()
        .zip(scale)
        .map(|(a, d)| (a * d) * (a * d))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_problems::Rosenbrock as Rosen;

    #[test]
    fn lm_solves_rosenbrock() {
        let s = Settings {
            delta: 0.0,
            ..Settings::default()
        };
        let sol = solve(&Rosen, &[-1.2, 1.0], &s, |_| {});
        assert!(sol.status.is_converged(), "{:?}", sol.status);
        assert!(
            (sol.x[0] - 1.0).abs() < 1e-10 && (sol.x[1] - 1.0).abs() < 1e-10,
            "{:?}",
            sol.x
        );
    }

    /// Straight-line fit with a large misfit: J ~ 5e6, so its roundoff (~1e-9) is far above
    /// the absolute `delta`; the relative test stops it as converged in a few iterations.
    struct Line(Vec<(f64, f64)>);
    impl LeastSquares for Line {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            self.0.len()
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            for (v, (t, y)) in r.iter_mut().zip(&self.0) {
                *v = x[0] + x[1] * t - y;
            }
            Ok(())
        }
        fn jacobian(
            &self,
            x: &[f64],
            r: &mut [f64],
            j: &mut DMatrix<f64>,
        ) -> Result<(), EvalError> {
            self.residuals(x, r)?;
            for (i, (t, _)) in self.0.iter().enumerate() {
                j[(i, 0)] = 1.0;
                j[(i, 1)] = *t;
            }
            Ok(())
        }
    }

    #[test]
    fn relative_stopping_test_converges_on_large_costs() {
        let data: Vec<(f64, f64)> = (0..1000)
            .map(|i| {
                let t = i as f64 / 100.0;
                (t, 1.0 + 2.0 * t + 100.0 * (i as f64).sin())
            })
            .collect();
        let p = Line(data);
        let sol = solve(&p, &[0.0, 0.0], &Settings::default(), |_| {});
        assert!(sol.final_cost > 1e6, "{}", sol.final_cost);
        assert_eq!(sol.status, Status::Converged, "{:?}", sol.history);
        assert!(sol.iterations <= 10, "{} iterations", sol.iterations);
        // the relative test alone decided: the last accepted change is above `delta`
        let last = sol.history.iter().rev().find(|h| h.accepted).unwrap();
        let before = sol
            .history
            .iter()
            .rev()
            .filter(|h| h.accepted)
            .nth(1)
            .map_or(sol.initial_cost, |h| h.cost);
        let change = (before - last.cost).abs();
        assert!(change >= Settings::default().delta, "{change}");
        assert!(change < REL_DELTA * last.cost, "{change}");
    }
}
