//! Standard least-squares problems with known minima, for the solvers' own tests and for
//! checking a solver built on this crate.

use crate::{EvalError, LeastSquares};
use nalgebra::DMatrix;

/// Rosenbrock's function as least squares: `r = (10 (y - x^2), 1 - x)`, minimum 0 at (1, 1),
/// reached from the classic start (-1.2, 1) in about 20 LM iterations.
pub struct Rosenbrock;

impl LeastSquares for Rosenbrock {
    fn n_params(&self) -> usize {
        2
    }
    fn n_residuals(&self) -> usize {
        2
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        r[0] = 10.0 * (x[1] - x[0] * x[0]);
        r[1] = 1.0 - x[0];
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), EvalError> {
        self.residuals(x, r)?;
        j[(0, 0)] = -20.0 * x[0];
        j[(0, 1)] = 10.0;
        j[(1, 0)] = -1.0;
        j[(1, 1)] = 0.0;
        Ok(())
    }
}
