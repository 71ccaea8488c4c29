//! Solvers, separate from the problems they solve: a [`LeastSquares`] problem is anything
//! that gives residuals and a Jacobian; [`lm`] is the seed paper's Levenberg-Marquardt
//! (eq. 17), [`trust_region`] the bounded trust-region method (clarabel subproblems), and
//! [`robust`] the robust losses (IRLS around either). Convergence is a [`Status`], never an
//! error.

pub mod lm;
pub mod robust;
pub mod trust_region;

use nalgebra::DMatrix;

/// A nonlinear least-squares problem `min J(x)`, `J = cost(r(x))`.
pub trait LeastSquares {
    /// Number of unknowns.
    fn n_params(&self) -> usize;
    /// Number of residuals.
    fn n_residuals(&self) -> usize;
    /// Residuals at `x`.
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), String>;
    /// Residuals and Jacobian (`n_residuals x n_params`) at `x`.
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), String>;
    /// The criterion from residuals (default: sum of squares).
    fn cost(&self, r: &[f64]) -> f64 {
        r.iter().map(|v| v * v).sum()
    }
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
    /// Jacobian at the estimate.
    pub jacobian: DMatrix<f64>,
    /// Residual/Jacobian evaluations.
    pub evaluations: usize,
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
