//! The settings of the estimate stage read from the config at set-up (so a bad value is an
//! error before any solve): weak-parameter analysis, expected noise, solver method, LM
//! settings and robust loss; and the output directory.

use super::priors::weak_settings;
use crate::config::Config;
use crate::run::RunError;
use crate::solver::{lm, robust};
use std::path::{Path, PathBuf};

/// What [`super::estimate`] is told by the config.
pub(super) struct Settings {
    /// `identifiability.weak`, `weak_tolerance`.
    pub(super) weak: crate::weak::Settings,
    /// Expected pointing noise (m; `identifiability.noise`).
    pub(super) noise: f64,
    /// `solver.method`: `lm` or `trust-region`.
    pub(super) method: String,
    /// LM settings (shared in part by the trust region).
    pub(super) lm: lm::Settings,
    /// `solver.loss`, `solver.loss_scale`.
    pub(super) loss: Option<robust::Loss>,
}

/// The estimate's settings; `measurement_noise` (per instance) may not be combined with a
/// robust loss.
pub(super) fn settings(
    cfg: &Config,
    measurement_noise: &[Option<f64>],
) -> Result<Settings, RunError> {
    let weak = weak_settings(cfg)?;
    let noise = match cfg.raw.identifiability.as_ref().and_then(|i| i.noise) {
        None => crate::diagnose::DEFAULT_NOISE,
        Some(v) if v.is_finite() && v > 0.0 => v * cfg.units.length,
        Some(v) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.noise: must be a positive length, got {v}"
                ))
                .into());
        }
    };
    let s = cfg.raw.solver.clone().unwrap_or_default();
    let method = s.method.clone().unwrap_or_else(|| "lm".into());
    if method != "lm" && method != "trust-region" {
        return Err(cfg
            .invalid(format!(
                "solver.method: unknown method `{method}` (use lm or trust-region)"
            ))
            .into());
    }
    let d = lm::Settings::default();
    let lm = lm::Settings {
        mu: s.mu.unwrap_or(d.mu),
        eta: s.eta.unwrap_or(d.eta),
        delta: s.delta.unwrap_or(d.delta),
        x_tol: s.x_tol.unwrap_or(d.x_tol),
        max_iterations: s.max_iterations.unwrap_or(d.max_iterations),
        qr_rcond: d.qr_rcond,
    };
    lm.validate().map_err(|m| cfg.invalid(m.to_string()))?;
    let loss = match (&s.loss, s.loss_scale) {
        (None, None) => None,
        (None, Some(_)) => {
            return Err(cfg
                .invalid("solver.loss_scale: needs `solver.loss` (huber or cauchy)")
                .into());
        }
        (Some(name), scale) => Some(
            robust::Loss::parse(name, scale.map(|v| v * cfg.units.length))
                .map_err(|m| cfg.invalid(m.to_string()))?,
        ),
    };
    if loss.is_some() && measurement_noise.iter().any(Option::is_some) {
        let i = measurement_noise
            .iter()
            .position(Option::is_some)
            .unwrap_or(0);
        return Err(cfg
            .invalid(format!(
                "measurements[{i}].noise: cannot be combined with solver.loss (the robust loss measures residual lengths unweighted); remove one of them"
            ))
            .into());
    }
    Ok(Settings {
        weak,
        noise,
        method,
        lm,
        loss,
    })
}

/// The output directory: `out_override` (`--out`), else `output.dir` (relative to the config
/// file), else `out`.
pub(super) fn out_dir(cfg: &Config, out_override: Option<&Path>) -> PathBuf {
    match out_override {
        Some(p) => crate::io::normalize_path(p),
        None => cfg
            .raw
            .output
            .as_ref()
            .and_then(|o| o.dir.as_ref())
            .map(|d| cfg.resolve(d))
            .unwrap_or_else(|| PathBuf::from("out")),
    }
}
