//! Levenberg-Marquardt exactly as the seed paper's eq. (17), with column scaling:
//! `dz = -(Gs^T Gs + mu E)^-1 Gs^T P`, `Gs = G D^-1`, `dx = D^-1 dz`; a step is accepted if
//! it lowers J, then `mu <- mu / eta`, else it is rejected and `mu <- mu * eta`
//! (the paper's intent: less damping after a success, more after a failure); stop when
//! `|J(x + dx) - J(x)| < delta` on an accepted step.

use super::{Iteration, LeastSquares, Solution, Status, column_norms};
use nalgebra::{DMatrix, DVector};

/// Settings of the LM solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Initial damping mu (on the unit-scaled normal matrix).
    pub mu: f64,
    /// Damping factor eta (> 1).
    pub eta: f64,
    /// Stop when an accepted step changes J by less than this (m^2 for point criteria).
    pub delta: f64,
    /// Stop when the scaled step is below `x_tol * (1 + |D x|)`.
    pub x_tol: f64,
    /// Iteration limit.
    pub max_iterations: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            mu: 1e-3,
            eta: 10.0,
            delta: 1e-15,
            x_tol: 1e-14,
            max_iterations: 300,
        }
    }
}

impl Settings {
    /// Check the settings; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.mu.is_finite() && self.mu >= 0.0) {
            return Err(format!("solver.mu: must be >= 0, got {}", self.mu));
        }
        if !(self.eta.is_finite() && self.eta > 1.0) {
            return Err(format!("solver.eta: must be > 1, got {}", self.eta));
        }
        if !(self.delta.is_finite() && self.delta >= 0.0) {
            return Err(format!("solver.delta: must be >= 0, got {}", self.delta));
        }
        if !(self.x_tol.is_finite() && self.x_tol >= 0.0) {
            return Err(format!("solver.x_tol: must be >= 0, got {}", self.x_tol));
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
    let n = jtr.len();
    let mut a = DMatrix::from_fn(n, n, |i, k| jtj[(i, k)] / (scale[i] * scale[k]));
    for i in 0..n {
        a[(i, i)] += mu;
    }
    let g = DVector::from_fn(n, |i, _| jtr[i] / scale[i]);
    let dz = a.cholesky()?.solve(&(-g));
    Some(DVector::from_fn(n, |i, _| dz[i] / scale[i]))
}

/// Minimise `problem` from `x0`; `observe` sees every iteration (for progress bars).
pub fn solve(
    problem: &dyn LeastSquares,
    x0: &[f64],
    s: &Settings,
    mut observe: impl FnMut(&Iteration),
) -> Solution {
    let n = problem.n_params();
    let m = problem.n_residuals();
    let mut x = x0.to_vec();
    let mut r = vec![0.0; m];
    let mut j = DMatrix::zeros(m, n);
    let mut evaluations = 1;
    let fail = |x: Vec<f64>,
                r: Vec<f64>,
                j: DMatrix<f64>,
                c: f64,
                it: usize,
                h: Vec<Iteration>,
                e: usize| Solution {
        x,
        status: Status::NumericalFailure,
        iterations: it,
        initial_cost: c,
        final_cost: c,
        history: h,
        residuals: r,
        jacobian: j,
        evaluations: e,
    };
    if problem.jacobian(&x, &mut r, &mut j).is_err() {
        return fail(x, r, j, f64::NAN, 0, Vec::new(), evaluations);
    }
    let initial_cost = problem.cost(&r);
    let mut cost = initial_cost;
    let mut scale = column_norms(&j);
    let mut mu = s.mu;
    let mut history = Vec::new();
    let mut status = Status::MaxIterations;
    let mut r_trial = vec![0.0; m];
    let mut iterations = 0;
    if n == 0 {
        status = Status::SmallGradient;
    }
    while iterations < s.max_iterations && n > 0 {
        let jtj = j.tr_mul(&j);
        let jtr = j.tr_mul(&DVector::from_column_slice(&r));
        let gnorm = (0..n)
            .map(|i| (jtr[i] / scale[i]).abs())
            .fold(0.0, f64::max);
        if gnorm == 0.0 {
            status = Status::SmallGradient;
            break;
        }
        iterations += 1;
        let Some(dx) = lm_step(&jtj, &jtr, &scale, mu) else {
            status = Status::NumericalFailure;
            break;
        };
        let trial: Vec<f64> = x.iter().zip(dx.iter()).map(|(a, b)| a + b).collect();
        evaluations += 1;
        let trial_cost = match problem.residuals(&trial, &mut r_trial) {
            Ok(()) => problem.cost(&r_trial),
            Err(_) => f64::INFINITY,
        };
        let accepted = trial_cost.is_finite() && trial_cost < cost;
        let old = cost;
        if accepted {
            x = trial;
            cost = trial_cost;
            mu /= s.eta;
        } else {
            mu *= s.eta;
        }
        observe(&Iteration {
            iteration: iterations,
            trial_cost,
            cost,
            damping: mu,
            accepted,
        });
        history.push(Iteration {
            iteration: iterations,
            trial_cost,
            cost,
            damping: mu,
            accepted,
        });
        let zx: f64 = x
            .iter()
            .zip(&scale)
            .map(|(a, d)| (a * d) * (a * d))
            .sum::<f64>()
            .sqrt();
        let dz: f64 = dx
            .iter()
            .zip(&scale)
            .map(|(a, d)| (a * d) * (a * d))
            .sum::<f64>()
            .sqrt();
        if accepted {
            evaluations += 1;
            if problem.jacobian(&x, &mut r, &mut j).is_err() {
                status = Status::NumericalFailure;
                break;
            }
            for (d, c) in scale.iter_mut().zip(column_norms(&j)) {
                *d = d.max(c);
            }
            if (old - cost).abs() < s.delta {
                status = Status::Converged;
                break;
            }
        }
        if dz <= s.x_tol * (1.0 + zx) {
            status = Status::SmallStep;
            break;
        }
        if mu > 1e16 {
            status = Status::Stalled;
            break;
        }
    }
    Solution {
        x,
        status,
        iterations,
        initial_cost,
        final_cost: cost,
        history,
        residuals: r,
        jacobian: j,
        evaluations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as least squares: r = (10 (y - x^2), 1 - x); minimum at (1, 1).
    struct Rosen;
    impl LeastSquares for Rosen {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            2
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), String> {
            r[0] = 10.0 * (x[1] - x[0] * x[0]);
            r[1] = 1.0 - x[0];
            Ok(())
        }
        fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), String> {
            self.residuals(x, r)?;
            j[(0, 0)] = -20.0 * x[0];
            j[(0, 1)] = 10.0;
            j[(1, 0)] = -1.0;
            j[(1, 1)] = 0.0;
            Ok(())
        }
    }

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
}
