//! Measurement noise and the weights of a run with measurements of different precision.
//!
//! Without any `noise:` in the config, in a run of one measurement type (every shipped probe
//! config), every measurement counts alike and one residual noise is estimated from the fit (the
//! seed paper's criterion, unchanged). A run that mixes measurement types ([`mixes_types`]:
//! e.g. probe points and a tracker, whose residual forms and noises differ) is weighted as if
//! one of them gave `noise:`: each measurement's noise is estimated from the residuals of a
//! first, unweighted fit (not with `solver.loss`, which measures residual lengths unweighted).
//! A measurement block may give
//! `noise:` (config length units): for point measurements (`probe-point`, `tracker`) the RMS
//! 3D distance of a measured point from where it should be (the same quantity as
//! `identifiability.noise`), for every other type the standard deviation of one residual. Then
//! every measurement is weighted by its noise (maximum likelihood for Gaussian noise), the
//! noise of measurements without `noise:` is estimated from the residuals of a first,
//! unweighted fit, and the report lists each measurement's noise and where it came from.
//! `noise: repeats` takes a measurement's noise from the scatter of its repeated shots
//! ([`repeats_noise`], the SDK's `Measurement::repeat_scatter`: shots of one target at one
//! pose, averaged into one residual).
//!
//! Residual `i` of measurement `m` gets the weight `s_ref / (c_i sigma_m)`: `sigma_m` the
//! per-coordinate noise (`noise / sqrt(3)` for point measurements), `c_i` the scale of the
//! measurement's residual form (`sqrt(n)` for a probe-point series of `n` poses: its residuals
//! are `sqrt(n) (x_j - mean)` or the pairwise differences, whose normal matrix is `n` times
//! the likelihood's), `s_ref` the smallest `sigma_m` of the run, so that weighted residuals
//! stay lengths and a prior of standard deviation `S` is the row `s_ref / S (p - mean)`.

use crate::problem::Problem;
use crate::solver::LeastSquares;
use kincal_plugin_sdk::Scatter;
use nalgebra::DMatrix;

/// Why `noise: repeats` cannot be used on a measurement (the caller names the config key).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseError {
    /// The measurement averaged no repeated shots.
    #[error(
        "`repeats` needs repeated shots, and `{name}` has none (no two rows share a `pose` label and a target); label the rows of one pose alike (a `pose` column) or give the noise as a length"
    )]
    NoRepeats {
        /// The measurement.
        name: String,
    },
    /// The repeated shots show no scatter that could be a noise.
    #[error(
        "`repeats`: the repeated shots of `{name}` give no usable scatter (standard deviation {sigma:e} from {dof} degrees of freedom); give the noise as a length"
    )]
    NoScatter {
        /// The measurement.
        name: String,
        /// The scatter found (residual units).
        sigma: f64,
        /// Its degrees of freedom.
        dof: usize,
    },
}

/// The noise (m, in the config's sense: RMS 3D point error for point types, the standard
/// deviation of one residual otherwise) that `noise: repeats` gives a measurement of type
/// `type_name` from the scatter of its repeated shots ([`Scatter::sigma`]: per coordinate, of
/// one averaged residual).
pub fn repeats_noise(
    name: &str,
    type_name: &str,
    scatter: Option<Scatter>,
) -> Result<f64, NoiseError> {
    let s = scatter.ok_or_else(|| NoiseError::NoRepeats { name: name.into() })?;
    if !(s.sigma.is_finite() && s.sigma > 0.0 && s.dof > 0) {
        return Err(NoiseError::NoScatter {
            name: name.into(),
            sigma: s.sigma,
            dof: s.dof,
        });
    }
    let per_coord = if is_point_type(type_name) {
        3f64.sqrt()
    } else {
        1.0
    };
    Ok(s.sigma * per_coord)
}

/// The noise of a measurement whose config block gives no `noise:`: the noise of one residual
/// it states itself ([`kincal_plugin_sdk::Measurement::noise_hint`], e.g. a camera's
/// `pixel_sigma`), if positive and finite; `None` otherwise (estimated from the fit).
pub fn hinted_noise(m: &dyn kincal_plugin_sdk::Measurement) -> Option<f64> {
    m.noise_hint().filter(|s| s.is_finite() && *s > 0.0)
}

/// The noise of one measurement of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MeasurementNoise {
    /// Measurement name.
    pub measurement: String,
    /// Noise in the config's sense (m): RMS 3D point error for point measurements, the
    /// standard deviation of a residual otherwise; NaN if it could not be estimated.
    pub noise: f64,
    /// `given` (config `noise:` a length, or the noise the measurement states itself: a
    /// camera's `pixel_sigma`), `repeats` (`noise: repeats`: the scatter of the measurement's
    /// repeated shots) or `estimated` (from the residuals of an unweighted fit).
    pub source: &'static str,
    /// The unit of `noise` (`m`; `px` for a camera: its residuals are pixels).
    pub unit: &'static str,
}

/// The line that lists each measurement's noise and where it came from (terminal and
/// report.md), `None` when the run was not weighted.
pub fn describe(noise: &[MeasurementNoise]) -> Option<String> {
    if noise.is_empty() {
        return None;
    }
    let list: Vec<String> = (noise.iter())
        .map(|n| {
            let source = match n.source {
                "estimated" => "estimated from the residuals of an unweighted fit",
                s => s,
            };
            match n.unit {
                "m" => format!("`{}` {:.4} mm ({source})", n.measurement, n.noise * 1e3),
                u => format!("`{}` {:.4} {u} ({source})", n.measurement, n.noise),
            }
        })
        .collect();
    Some(format!(
        "measurements weighted by their noise: {}",
        list.join(", ")
    ))
}

/// The weights of a run's residuals.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// One weight per residual of the stacked data vector.
    pub w: Vec<f64>,
    /// The per-coordinate noise a weighted residual has (m).
    pub s_ref: f64,
    /// Each measurement's noise.
    pub noise: Vec<MeasurementNoise>,
}

/// Whether a measurement type measures points (noise given as RMS 3D distance).
pub fn is_point_type(type_name: &str) -> bool {
    matches!(type_name, "probe-point" | "tracker")
}

/// Whether a run mixes measurement types (two instances of different type): then the
/// measurements are weighted by their noises even if no `noise:` is given, each estimated from an
/// unweighted first fit (probe-point's `sqrt(n)`-scaled residuals and a tracker's point errors
/// would otherwise count alike, and the pooled residual variance is neither one's).
/// Measurements without residuals do not count, and a `distance` counts as the probe points it
/// is drawn from (its residual is made in their units: the plugin's default weight), so a
/// probe-point run with distance bars (the MUKCa runs) is a run of one type.
pub fn mixes_types(problem: &Problem) -> bool {
    let mut types = (problem.instances.iter())
        .filter(|i| i.measurement.residual_count() > 0)
        .map(|i| match i.type_name.as_str() {
            "distance" => "probe-point",
            t => t,
        });
    types.next().is_some_and(|first| types.any(|t| t != first))
}

/// Per residual: the scale `c_i` of its measurement's residual form (`sqrt(n)` for a
/// probe-point series of `n` rows, 1 otherwise).
fn residual_scales(problem: &Problem) -> Vec<f64> {
    let mut c = vec![1.0; problem.n_residuals];
    for (k, g) in problem.groups() {
        if problem.instances[k].type_name == "probe-point" && !g.rows.is_empty() {
            let s = (g.rows.len() as f64).sqrt();
            if let Some(slice) = c.get_mut(g.residuals.clone()) {
                slice.iter_mut().for_each(|v| *v = s);
            }
        }
    }
    c
}

/// The weights of a run: `given[m]` the configured noise of each measurement (m, in the
/// config's sense), `first` the residuals of an unweighted fit over `n_free` parameters (needed
/// only when some noise is not given). `None` when no measurement gives a noise and no first fit
/// is given to estimate them all from, or when a noise that must be estimated cannot be (no
/// redundancy).
pub fn weights(
    problem: &Problem,
    given: &[Option<f64>],
    first: Option<&[f64]>,
    n_free: usize,
) -> Option<Weights> {
    if given.iter().all(Option::is_none) && first.is_none() {
        return None;
    }
    let c = residual_scales(problem);
    let dof_total: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    let mut sigma = Vec::with_capacity(problem.instances.len());
    let mut noise = Vec::with_capacity(problem.instances.len());
    for (k, inst) in problem.instances.iter().enumerate() {
        let point = is_point_type(&inst.type_name);
        let per_coord = if point { 3f64.sqrt() } else { 1.0 };
        let n_res = inst.measurement.residual_count();
        let (s, source) = match given.get(k).copied().flatten() {
            Some(v) => (v / per_coord, given_source(inst, v)),
            None if n_res == 0 => (f64::NAN, "estimated"),
            None => {
                let r = first?;
                let range = inst.res_start..inst.res_start + n_res;
                let ss: f64 = range
                    .clone()
                    .map(|i| (r.get(i).copied().unwrap_or(0.0) / c[i]).powi(2))
                    .sum();
                // This measurement's share of the estimated parameters.
                let dof = inst.measurement.dof() as f64;
                let share = n_free as f64 * dof / dof_total.max(1) as f64;
                let s2 = ss / (dof - share);
                if dof <= share || !s2.is_finite() || s2 <= 0.0 {
                    return None;
                }
                (s2.sqrt(), "estimated")
            }
        };
        sigma.push(s);
        noise.push(MeasurementNoise {
            measurement: inst.name.clone(),
            noise: s * per_coord,
            source,
            unit: inst.measurement.group_unit(0).1.symbol(),
        });
    }
    let s_ref = sigma
        .iter()
        .copied()
        .filter(|s| s.is_finite() && *s > 0.0)
        .reduce(f64::min)?;
    let mut w = vec![1.0; problem.n_residuals];
    for (k, inst) in problem.instances.iter().enumerate() {
        let n_res = inst.measurement.residual_count();
        for i in inst.res_start..(inst.res_start + n_res).min(w.len()) {
            w[i] = if sigma[k].is_finite() && sigma[k] > 0.0 {
                s_ref / (c[i] * sigma[k])
            } else {
                1.0
            };
        }
    }
    Some(Weights { w, s_ref, noise })
}

/// Where a configured noise `v` of `inst` came from: `repeats` when it is the one the
/// measurement's repeated shots give ([`repeats_noise`], the value `noise: repeats` sets),
/// `given` otherwise.
fn given_source(inst: &crate::problem::Instance, v: f64) -> &'static str {
    let scatter = inst.measurement.repeat_scatter();
    match repeats_noise(&inst.name, &inst.type_name, scatter) {
        Ok(r) if r == v => "repeats",
        _ => "given",
    }
}

/// A least-squares problem with its residuals (and Jacobian rows) multiplied by weights.
pub struct Weighted<'a> {
    /// The data problem.
    pub inner: &'a dyn LeastSquares,
    /// One weight per residual of `inner`; empty: `inner` unchanged.
    pub w: &'a [f64],
}

impl<'a> Weighted<'a> {
    /// `inner` weighted by `weights` (unchanged without).
    pub fn new(inner: &'a dyn LeastSquares, weights: Option<&'a Weights>) -> Weighted<'a> {
        Weighted {
            inner,
            w: weights.map_or(&[][..], |w| &w.w),
        }
    }

    /// Residuals and Jacobian at `z`.
    pub fn jacobian_at(&self, z: &[f64]) -> Option<(Vec<f64>, DMatrix<f64>)> {
        let mut r = vec![0.0; self.n_residuals()];
        let mut j = DMatrix::zeros(self.n_residuals(), self.n_params());
        self.jacobian(z, &mut r, &mut j).ok()?;
        Some((r, j))
    }
}

impl LeastSquares for Weighted<'_> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals()
    }
    fn residuals(&self, z: &[f64], r: &mut [f64]) -> Result<(), crate::solver::EvalError> {
        self.inner.residuals(z, r)?;
        r.iter_mut().zip(self.w).for_each(|(r, w)| *r *= w);
        Ok(())
    }
    fn jacobian(
        &self,
        z: &[f64],
        r: &mut [f64],
        j: &mut DMatrix<f64>,
    ) -> Result<(), crate::solver::EvalError> {
        self.inner.jacobian(z, r, j)?;
        let n = self.w.len().min(r.len());
        for (i, &w) in self.w.iter().enumerate().take(n) {
            r[i] *= w;
        }
        for mut col in j.column_iter_mut() {
            for (i, &w) in self.w.iter().enumerate().take(n.min(col.len())) {
                col[i] *= w;
            }
        }
        Ok(())
    }
    fn cost(&self, r: &[f64]) -> f64 {
        self.inner.cost(r)
    }
}

/// A fit whose RMS residual is more than this many times the noise (at p < 0.001) is a poor
/// fit: a wrong model or wrong data, not noisy pointing.
pub const POOR_FIT_FACTOR: f64 = 10.0;

/// A fit that does not fit: the chi-square of the residuals against the known noise of the
/// measurements is far beyond what the noise allows (written as `poor_fit` in report.json).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PoorFit {
    /// `sum (r_i / sigma_i)^2` over the measurements with a known noise.
    pub chi2: f64,
    /// Its degrees of freedom (residual dof less the estimated parameters).
    pub dof: f64,
    /// The limit it exceeded: `POOR_FIT_FACTOR^2 chi2_upper(dof)`.
    pub limit: f64,
    /// `sqrt(chi2 / dof)`: the RMS residual in units of the noise.
    pub noise_ratio: f64,
    /// The measurements in the test.
    pub measurements: Vec<String>,
    /// Likely causes found in the data (each says what to check), most specific first.
    pub causes: Vec<String>,
    /// Published anyway (`--accept-poor-fit`).
    pub accepted: bool,
}

impl PoorFit {
    /// The message for the terminal and the reports.
    pub fn message(&self) -> String {
        format!(
            "poor fit: after calibration the residuals are {:.0}x the noise of the measurements ({}; chi-square {:.3e} for {:.0} degrees of freedom, more than {:.0}^2 x the p = 0.001 limit {:.3e}). Likely causes: {}",
            self.noise_ratio,
            self.measurements.join(", "),
            self.chi2,
            self.dof,
            POOR_FIT_FACTOR,
            self.limit / (POOR_FIT_FACTOR * POOR_FIT_FACTOR),
            self.causes.join("; ")
        )
    }
}
