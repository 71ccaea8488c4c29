//! Default priors, weak-direction settings and the priored problem ([`Priored`]).

use crate::config::Config;
use crate::kinematics::ErrorModel;
use crate::problem::Problem;
use crate::run::RunError;
use crate::solver::LeastSquares;
use nalgebra::DMatrix;

/// Default prior of the `full` error model: manufacturing tolerances of the joint origins
/// (translation [`PRIOR_LENGTH`], rotation and zero offset [`PRIOR_ANGLE`]), pulling each
/// correction toward 0 with that standard deviation; not on the TCP (a new tool every time) nor
/// the base. Off for `dh`, so the seed paper's method stays exactly eq. (17).
/// `identifiability.priors: none` turns it off; rules with `prior:` override it per parameter.
pub const PRIOR_LENGTH: f64 = 1.0e-3;
/// See [`PRIOR_LENGTH`] (rad, 0.5 deg).
pub const PRIOR_ANGLE: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// Returns, for `prior_scale: auto`, the parameters given the tolerance prior (with its sigma
/// at scale 1), whose scale the solve chooses.
pub(super) fn default_priors(
    cfg: &Config,
    problem: &mut Problem,
) -> Result<Vec<(usize, f64)>, RunError> {
    let choice = cfg
        .raw
        .identifiability
        .as_ref()
        .and_then(|i| i.priors.clone());
    let on = match choice.as_deref() {
        None => problem.model.error_model == ErrorModel::Full,
        Some("tolerance") => true,
        Some("none") => false,
        Some(other) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.priors: unknown `{other}` (use tolerance or none)"
                ))
                .into());
        }
    };
    let scale = match cfg
        .raw
        .identifiability
        .as_ref()
        .and_then(|i| i.prior_scale.clone())
    {
        None => 1.0,
        Some(crate::config::PriorScale::Value(v)) => v,
        // `auto`: the tolerance model as the shape; its scale chosen by the evidence of the
        // data at solve time (see [`evidence_scale`]).
        Some(crate::config::PriorScale::Word(w)) if w == "auto" => f64::INFINITY,
        Some(crate::config::PriorScale::Word(w)) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.prior_scale: must be a number >= 0 or `auto`, got `{}`",
                    crate::input::shorten(&w)
                ))
                .into());
        }
    };
    let auto = scale == f64::INFINITY;
    if !(auto || scale.is_finite() && scale >= 0.0) {
        return Err(cfg
            .invalid(format!(
                "identifiability.prior_scale: must be >= 0, got {scale}"
            ))
            .into());
    }
    let scale = if auto { 1.0 } else { scale };
    let mut set = Vec::new();
    if !on || scale == 0.0 {
        return Ok(set);
    }
    let nk = problem.n_kin();
    let tool = problem.model.tool_params;
    for (i, p) in problem.params.params.iter_mut().enumerate().take(nk) {
        if tool.contains(&i) || p.name.starts_with("base.") {
            continue;
        }
        let sigma = match p.unit {
            crate::params::Unit::Metre => PRIOR_LENGTH,
            crate::params::Unit::Radian => PRIOR_ANGLE,
            _ => continue,
        };
        p.prior = Some((p.nominal, sigma * scale));
        if auto {
            set.push((i, sigma));
        }
    }
    Ok(set)
}

pub(super) fn weak_settings(cfg: &Config) -> Result<crate::weak::Settings, RunError> {
    let mut w = crate::weak::Settings::default();
    let Some(id) = cfg.raw.identifiability.as_ref() else {
        return Ok(w);
    };
    match id.weak.as_deref() {
        None | Some("hold") => {}
        Some("estimate") => w.policy = crate::weak::Policy::Estimate,
        Some("prior") => w.policy = crate::weak::Policy::Prior,
        Some(other) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.weak: unknown policy `{other}` (use hold, prior or estimate)"
                ))
                .into());
        }
    }
    if let Some(t) = id.weak_tolerance {
        if !(t.is_finite() && t > 0.0) {
            return Err(cfg
                .invalid(format!(
                    "identifiability.weak_tolerance: must be a positive length, got {t}"
                ))
                .into());
        }
        w.tolerance = t * cfg.units.length;
    }
    Ok(w)
}

/// A least-squares problem with prior rows appended (MAP): `w_k (z[col_k] - mean_k)` per prior,
/// `w_k = s / sigma_k` with `s` the residual noise of the measurements, so that a prior of
/// standard deviation `sigma_k` weighs like a measurement of that precision.
pub struct Priored<'a> {
    /// The data problem.
    pub inner: &'a dyn LeastSquares,
    /// `(column, mean, weight)` per prior.
    pub priors: Vec<(usize, f64, f64)>,
}

impl LeastSquares for Priored<'_> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals() + self.priors.len()
    }
    fn residuals(&self, z: &[f64], r: &mut [f64]) -> Result<(), crate::solver::EvalError> {
        let n = self.inner.n_residuals();
        self.inner.residuals(z, &mut r[..n])?;
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
        }
        Ok(())
    }
    fn jacobian(
        &self,
        z: &[f64],
        r: &mut [f64],
        j: &mut DMatrix<f64>,
    ) -> Result<(), crate::solver::EvalError> {
        let n = self.inner.n_residuals();
        // The data rows fill the first `n` rows of each column (column-major layout with
        // `nrows` stride), the prior rows are written after.
        self.inner.jacobian(z, &mut r[..n], j)?;
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
            for col in 0..j.ncols() {
                j[(n + k, col)] = if col == c { w } else { 0.0 };
            }
        }
        Ok(())
    }
    fn cost(&self, r: &[f64]) -> f64 {
        let n = self.inner.n_residuals();
        self.inner.cost(&r[..n]) + r[n..].iter().map(|v| v * v).sum::<f64>()
    }
    fn normal_equations(
        &self,
        z: &[f64],
        r: &mut [f64],
    ) -> Result<(DMatrix<f64>, nalgebra::DVector<f64>), crate::solver::EvalError> {
        let n = self.inner.n_residuals();
        let (mut jtj, mut jtr) = self.inner.normal_equations(z, &mut r[..n])?;
        // prior row k: `w (z[c] - mean)`, Jacobian `w` in column c
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
            jtj[(c, c)] += w * w;
            jtr[c] += w * r[n + k];
        }
        Ok((jtj, jtr))
    }
    fn streams(&self) -> bool {
        self.inner.streams()
    }
    fn r_factor(
        &self,
        z: &[f64],
        r: &mut [f64],
    ) -> Result<crate::solver::tsqr::Triangle, crate::solver::EvalError> {
        let n = self.inner.n_residuals();
        let np = self.inner.n_params();
        let mut t = self.inner.r_factor(z, &mut r[..n])?;
        // prior row k: `[w e_c | w (z[c] - mean)]`
        let mut rows = vec![0.0; self.priors.len() * (np + 1)];
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
            rows[k * (np + 1) + c] = w;
            rows[k * (np + 1) + np] = r[n + k];
        }
        t.absorb_rows(&rows);
        Ok(t)
    }
}
