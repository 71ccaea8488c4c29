//! Diagnostics of a solved run: does the result deserve trust? (issue "never silent")
//!
//! Each check turns a trap that used to pass without a word into a warning with the reason and
//! what to do, or into a refusal (the run's outputs are then not a result to use):
//! - **fit vs noise** (a chi-square test on the probe-point series): the residual spread after
//!   the fit against the expected pointing noise (`identifiability.noise`, default
//!   [`DEFAULT_NOISE`]). A model that cannot bring the points together is the wrong model, or
//!   the data is (swapped joint columns, wrong units).
//! - **implausible changes**: calibration corrects small errors of the right model; a joint
//!   origin moved by more than [`REFUSE_LENGTH`] or turned by more than [`REFUSE_ANGLE`] is
//!   refused, more than [`WARN_LENGTH`] / [`WARN_ANGLE`] warned about.
//! - **likely outliers without a robust loss**: the largest distance of a probe point from its
//!   series mean against the series' robust (median-based) spread, named by file and line.
//! - **strong correlations** between estimated parameters (|r| > 0.99).

use crate::calibrate::{Outcome, Run};
use crate::identify::Verdict;
use crate::params::Unit;

/// Default expected pointing noise: RMS distance (3D) of a recorded tool point from its fixed
/// point, m.
pub const DEFAULT_NOISE: f64 = 0.5e-3;
/// A kinematic length changed by more than this is warned about (m).
pub const WARN_LENGTH: f64 = 10e-3;
/// A kinematic angle changed by more than this is warned about (rad, 2 deg).
pub const WARN_ANGLE: f64 = 2.0 * std::f64::consts::PI / 180.0;
/// A kinematic length changed by more than this is refused (m).
pub const REFUSE_LENGTH: f64 = 50e-3;
/// A kinematic angle changed by more than this is refused (rad, 10 deg).
pub const REFUSE_ANGLE: f64 = 10.0 * std::f64::consts::PI / 180.0;
/// A TCP farther than this from the flange is refused (m).
pub const MAX_TCP: f64 = 1.0;
/// A probe point this many robust standard deviations (per coordinate) from its series mean is
/// a likely outlier (the chance of a Gaussian point beyond it is about 1e-7).
pub const OUTLIER_SIGMAS: f64 = 6.0;

/// Warnings and, if the result must not be used, the reason.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Diagnosis {
    /// Warnings (each names the cause and what to do).
    pub warnings: Vec<String>,
    /// Why the result must not be used as a calibration, if so.
    pub refusal: Option<String>,
}

/// The upper `1 - 1e-3` quantile of a chi-square distribution with `dof` degrees of freedom
/// (Wilson-Hilferty).
pub fn chi2_upper(dof: f64) -> f64 {
    let z = 3.090_232; // standard normal 0.999 quantile
    let a = 2.0 / (9.0 * dof);
    dof * (1.0 - a + z * a.sqrt()).powi(3)
}

/// Diagnose the outcome of a run.
pub fn diagnose(run: &Run, out: &Outcome, expected_noise: f64) -> Diagnosis {
    let mut d = Diagnosis::default();
    let problem = &run.problem;
    let params = &problem.params.params;
    let nk = problem.n_kin();
    // Implausible changes of the kinematic parameters (relative to the start).
    let mut refuse = Vec::new();
    let mut warn = Vec::new();
    let tool = problem.model.tool_params;
    for i in 0..nk {
        // The TCP is checked on its own (below): its start may be a rough guess.
        if tool.contains(&i) || !matches!(out.verdicts[i], Verdict::Estimated | Verdict::Weak(_)) {
            continue;
        }
        let change = out.x[i] - out.x0[i];
        let (limit_w, limit_r, human) = match params[i].unit {
            Unit::Metre => (
                WARN_LENGTH,
                REFUSE_LENGTH,
                format!("{:+.2} mm", change * 1e3),
            ),
            Unit::Radian => (
                WARN_ANGLE,
                REFUSE_ANGLE,
                format!("{:+.2} deg", change.to_degrees()),
            ),
            _ => continue,
        };
        if !change.is_finite() || change.abs() > limit_r {
            refuse.push(format!("`{}` {human}", params[i].name));
        } else if change.abs() > limit_w {
            warn.push(format!("`{}` {human}", params[i].name));
        }
    }
    let tcp = (out.x[tool[0]].powi(2) + out.x[tool[1]].powi(2) + out.x[tool[2]].powi(2)).sqrt();
    if tcp.is_nan() || tcp > MAX_TCP {
        refuse.push(format!(
            "the TCP to {:.0} mm from the flange (more than {:.0} mm)",
            tcp * 1e3,
            MAX_TCP * 1e3
        ));
    }
    if !refuse.is_empty() {
        d.refusal = Some(format!(
            "the estimate changes {} — far more than calibration corrects ({:.0} mm / {:.0} deg at most) on the right robot model. The model does not fit the data: wrong robot model, swapped joint columns, wrong units or angle_unit, or a wrong base/tip?",
            refuse.join(", "),
            REFUSE_LENGTH * 1e3,
            REFUSE_ANGLE.to_degrees()
        ));
    }
    if !warn.is_empty() {
        d.warnings.push(format!(
            "large corrections: {} (more than {:.0} mm / {:.0} deg). Calibration corrects small errors of the right robot model: is it the right robot model (a smaller or larger arm of the same family fits probe data as a scaled copy), are the joint columns and units right? Check that the changes are plausible for this arm",
            warn.join(", "),
            WARN_LENGTH * 1e3,
            WARN_ANGLE.to_degrees()
        ));
    }
    // Probe-point series: fit vs noise, likely outliers.
    let mut sum_sq = 0.0;
    // Sum of squared deviations over the per-coordinate noise variance of each measurement
    // (its `noise:`, or the expected pointing noise).
    let mut x2 = 0.0;
    let mut points = 0usize;
    let mut series_count = 0usize;
    let mut worst: Option<(f64, String, String)> = None;
    let robust_loss = run.loss.is_some();
    for (k, inst) in problem.instances.iter().enumerate() {
        if inst.type_name != "probe-point" {
            continue;
        }
        // the tool points of a series when it is visited (not of every row at once: 24 bytes
        // a row)
        let prep = problem.model.prepare(&out.x[..problem.n_kin()]);
        let q = problem.effective_q(k, &out.x);
        let n_rows = q.len();
        let point = |r: usize| -> [f64; 3] { prep.pose(&q[r]).position.into() };
        let groups = inst.measurement.groups();
        // Per series (independent; in parallel above PARALLEL_ROWS points, collected in
        // order): the distances of its distinct rows from the series mean. Added up in series
        // order below, so the sums have the same bits for any thread count. 8 bytes a point
        // (the rows are found again for the one series that holds the worst point).
        let distinct = |g: &kincal_plugin_sdk::ResidualGroup| -> Vec<usize> {
            // Groups are probe series (centroid form) or pairs (pairwise form); a series is a
            // set of rows, whatever the form: take the distinct rows once.
            let mut rows = g.rows.clone();
            rows.sort_unstable();
            rows.dedup();
            rows.retain(|&r| r < n_rows);
            rows
        };
        let spread = |g: &kincal_plugin_sdk::ResidualGroup| -> Option<Vec<f64>> {
            if g.stride != 3 || g.rows.len() < 2 {
                return None;
            }
            let rows = distinct(g);
            if rows.len() < 2 {
                return None;
            }
            let sel: Vec<[f64; 3]> = rows.iter().map(|&r| point(r)).collect();
            let m = sel.len() as f64;
            let mut mean = [0.0; 3];
            for p in &sel {
                for c in 0..3 {
                    mean[c] += p[c] / m;
                }
            }
            let e: Vec<f64> = sel
                .iter()
                .map(|p| {
                    ((p[0] - mean[0]).powi(2) + (p[1] - mean[1]).powi(2) + (p[2] - mean[2]).powi(2))
                        .sqrt()
                })
                .collect();
            Some(e)
        };
        let spreads: Vec<Option<Vec<f64>>> = if n_rows > crate::problem::PARALLEL_ROWS {
            use rayon::prelude::*;
            groups.par_iter().map(spread).collect()
        } else {
            groups.iter().map(spread).collect()
        };
        let noise = run
            .measurement_noise
            .get(k)
            .copied()
            .flatten()
            .unwrap_or(expected_noise);
        let mut pooled = 0;
        for e in spreads.iter().flatten() {
            let ss = e.iter().map(|v| v * v).sum::<f64>();
            sum_sq += ss;
            x2 += ss / (noise * noise / 3.0);
            points += e.len();
            series_count += 1;
            pooled += e.len();
        }
        // One robust spread for the whole measurement (the median of a few points of one
        // series is too noisy a yardstick), and a threshold that grows with the point count
        // so that Gaussian data flags nothing (chance < 1e-3 over all points).
        if pooled >= 5 {
            // the element a full sort would put in the middle (selection: linear time)
            let mut sorted: Vec<f64> = Vec::with_capacity(pooled);
            for e in spreads.iter().flatten() {
                sorted.extend_from_slice(e);
            }
            let half = sorted.len() / 2;
            let median = *sorted.select_nth_unstable_by(half, f64::total_cmp).1;
            drop(sorted);
            // Median of a chi distribution with 3 dof is 1.538 sigma (per coordinate).
            let sigma = median / 1.538;
            let limit = OUTLIER_SIGMAS.max((2.0 * (pooled as f64 * 1e3).ln()).sqrt());
            // the worst point over the measurement (the first of equals, in series and row
            // order)
            let mut best: Option<(f64, usize, usize)> = None;
            for (gi, e) in spreads.iter().enumerate() {
                let Some(e) = e else { continue };
                for (i, &v) in e.iter().enumerate() {
                    let ratio = v / sigma;
                    let above = worst.as_ref().is_none_or(|w| ratio > w.0)
                        && best.is_none_or(|b| ratio > b.0);
                    if sigma > 0.0 && ratio > limit && above {
                        best = Some((ratio, gi, i));
                    }
                }
            }
            if let Some((ratio, gi, i)) = best {
                let row = distinct(&groups[gi])[i];
                let v = spreads[gi].as_ref().map_or(0.0, |e| e[i]);
                let at = run
                    .origins
                    .get(k)
                    .and_then(|o| o.get(row))
                    .map(|o| o.to_string())
                    .unwrap_or_else(|| format!("row {row}"));
                let series = &groups[gi].name;
                worst = Some((
                    ratio,
                    at,
                    format!(
                        "{:.3} mm from the mean of series `{}/{series}`, where the median over the measurement is {:.3} mm",
                        v * 1e3,
                        inst.name,
                        median * 1e3
                    ),
                ));
            }
        }
    }
    if let Some((ratio, at, what)) = worst {
        d.warnings.push(format!(
            "likely outlier at {at}: the calibrated tool point is {what} ({ratio:.0}x the measurement's robust spread){}",
            if robust_loss {
                ""
            } else {
                "; remove the row, or use a robust loss (`solver: {loss: cauchy, loss_scale: ...}`)"
            }
        ));
    }
    if points > 0 {
        let n_free = out
            .verdicts
            .iter()
            .filter(|v| **v == Verdict::Estimated)
            .count() as f64;
        // Per coordinate: sum of squared deviations from the series means ~ sigma^2 chi2(dof).
        let dof = (3 * (points - series_count)) as f64 - n_free;
        let own = run.measurement_noise.iter().any(Option::is_some);
        if dof >= 1.0 {
            let rms = (sum_sq / points as f64).sqrt();
            if x2 > chi2_upper(dof) {
                d.warnings.push(format!(
                    "the model does not fit the data: after calibration the probe points lie {:.3} mm (RMS) from their series means, more than the expected pointing noise of {} allows (chi-square {x2:.0} for {dof:.0} degrees of freedom, p < 0.001). Wrong robot model, swapped joint columns, wrong units, a probe that slipped — or set {} if your pointing is noisier",
                    rms * 1e3,
                    if own {
                        "the measurements' `noise:`".to_string()
                    } else {
                        format!("{:.3} mm", expected_noise * 1e3)
                    },
                    if own {
                        "the measurements' `noise:`"
                    } else {
                        "`identifiability.noise`"
                    }
                ));
            }
        }
    }
    // Strong correlations between estimated parameters.
    let strong: Vec<String> = out
        .correlations
        .iter()
        .filter(|c| c.2.abs() > 0.99)
        .map(|&(a, b, r)| format!("`{}`/`{}` {r:+.4}", params[a].name, params[b].name))
        .collect();
    if !strong.is_empty() {
        d.warnings.push(format!(
            "strongly correlated estimates: {} — the data barely separates them; record more varied orientations",
            strong.join(", ")
        ));
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_quantile_matches_tables() {
        // Table values of the 0.999 quantile.
        for (dof, q) in [(10.0, 29.588), (50.0, 86.661), (100.0, 149.449)] {
            let got = chi2_upper(dof);
            assert!((got - q).abs() / q < 0.01, "dof {dof}: {got} vs {q}");
        }
    }
}
