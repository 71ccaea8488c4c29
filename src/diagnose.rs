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
//! - **poor fit** ([`PoorFit`]): the same chi-square over every measurement whose noise is
//!   known (probe-point: its `noise:` or `identifiability.noise`; any other type: its `noise:`),
//!   `X2 = sum (r_i / sigma_i)^2` against `chi2(dof)` with `dof` = the measurements' degrees of
//!   freedom less the estimated parameters. When the residual is far beyond the noise
//!   (`X2 > POOR_FIT_FACTOR^2 chi2_upper(dof)`: the RMS more than [`POOR_FIT_FACTOR`] times the
//!   noise at p < 0.001) the run is a poor fit: nothing is published (exit code 3) unless
//!   `--accept-poor-fit`. The causes it can test on the data are named ([`likely_causes`]):
//!   angles that look like degrees, series labels shared by two fixed points or differing only
//!   by case or spaces, swapped joint columns; none of them: the robot model.

use crate::identify::Verdict;
pub use crate::noise::{POOR_FIT_FACTOR, PoorFit};
use crate::params::Unit;
use crate::run::{Outcome, Run};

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
    /// The residual is far beyond the noise (see [`PoorFit`]).
    pub poor_fit: Option<PoorFit>,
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
    implausible_changes(run, out, &mut d);
    // Probe-point series: fit vs noise, likely outliers.
    let spread = probe_spread(run, out, expected_noise);
    if let Some((ratio, at, what)) = &spread.worst {
        d.warnings.push(format!(
            "likely outlier at {at}: the calibrated tool point is {what} ({ratio:.0}x the measurement's robust spread){}",
            if run.loss.is_some() {
                ""
            } else {
                "; remove the row, or use a robust loss (`solver: {loss: cauchy, loss_scale: ...}`)"
            }
        ));
    }
    let ProbeSpread {
        sum_sq,
        x2,
        points,
        series_count,
        ..
    } = spread;
    let problem = &run.problem;
    // Measurements of other types whose noise the config gives: their residuals against it
    // (a point measurement's noise is an RMS 3D distance: per coordinate noise / sqrt(3)).
    let mut x2_other = 0.0;
    let mut dof_other = 0usize;
    let mut tested: Vec<String> = Vec::new();
    if points > 0 {
        tested.extend(
            (problem.instances.iter())
                .filter(|i| i.type_name == "probe-point")
                .map(|i| format!("`{}`", i.name)),
        );
    }
    let others: Vec<(usize, f64)> = (problem.instances.iter().enumerate())
        .filter(|(_, i)| i.type_name != "probe-point" && i.measurement.residual_count() > 0)
        .filter_map(|(k, _)| {
            run.measurement_noise
                .get(k)
                .copied()
                .flatten()
                .map(|n| (k, n))
        })
        .collect();
    if !others.is_empty() {
        let mut r = vec![0.0; problem.n_residuals];
        if problem.evaluate(&out.x, &mut r, None).is_ok() {
            for (k, noise) in others {
                let inst = &problem.instances[k];
                let per_coord = if crate::noise::is_point_type(&inst.type_name) {
                    noise / 3f64.sqrt()
                } else {
                    noise
                };
                let range = inst.res_start..inst.res_start + inst.measurement.residual_count();
                x2_other += r[range]
                    .iter()
                    .map(|v| (v / per_coord).powi(2))
                    .sum::<f64>();
                dof_other += inst.measurement.dof();
                tested.push(format!("`{}`", inst.name));
            }
        }
    }
    let n_free = out
        .verdicts
        .iter()
        .filter(|v| **v == Verdict::Estimated)
        .count() as f64;
    if points > 0 || dof_other > 0 {
        // Per coordinate: sum of squared deviations from the series means ~ sigma^2 chi2(dof).
        let dof_points = (3 * (points - series_count)) as f64;
        let dof = dof_points + dof_other as f64 - n_free;
        let chi2 = x2 + x2_other;
        let limit = POOR_FIT_FACTOR * POOR_FIT_FACTOR * chi2_upper(dof.max(1.0));
        if dof >= 1.0 && (chi2.is_nan() || chi2 > limit) {
            d.poor_fit = Some(PoorFit {
                chi2,
                dof,
                limit,
                noise_ratio: (chi2 / dof).sqrt(),
                measurements: tested,
                causes: likely_causes(run, out, expected_noise),
                accepted: false,
            });
        }
    }
    if points > 0 && d.poor_fit.is_none() {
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
        .take(10)
        .filter(|c| c.2.abs() > 0.99)
        .map(|&(a, b, r)| {
            format!(
                "`{}`/`{}` {r:+.4}",
                run.problem.params.params[a].name, run.problem.params.params[b].name
            )
        })
        .collect();
    if !strong.is_empty() {
        d.warnings.push(format!(
            "strongly correlated estimates: {} — the data barely separates them; record more varied orientations",
            strong.join(", ")
        ));
    }
    d
}

/// The fit of a measurement with repeated shots against the scatter of those shots
/// ([`kincal_plugin_sdk::Measurement::repeat_scatter`]): how much of the residual the model
/// leaves beyond the measurement noise (report.json `repeats`, the terminal).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RepeatFit {
    /// The measurement.
    pub measurement: String,
    /// RMS 3D distance per residual point at the estimate (m; a point averages the shots of
    /// one target at one pose).
    pub fit_rms: f64,
    /// The same quantity the noise alone gives: the shots' per-coordinate scatter of one
    /// averaged point times sqrt(3) (m).
    pub scatter: f64,
    /// RMS 3D scatter of a single shot about its pose's mean (m).
    pub shot_scatter: f64,
    /// `fit_rms / scatter`: about 1 when the model explains everything but the noise.
    pub ratio: f64,
    /// Residual points in the fit RMS.
    pub points: usize,
    /// Shots in all.
    pub shots: usize,
    /// The sentence for the terminal and the reports.
    pub message: String,
}

/// [`RepeatFit`] of every measurement with repeated shots at the parameters `x` (its point
/// groups: stride 3, residuals in metres over the group's scale, `Measurement::group_unit`).
pub fn repeat_fits(run: &Run, x: &[f64]) -> Vec<RepeatFit> {
    let problem = &run.problem;
    let with: Vec<(usize, kincal_plugin_sdk::Scatter)> = (problem.instances.iter().enumerate())
        .filter_map(|(k, i)| i.measurement.repeat_scatter().map(|s| (k, s)))
        .collect();
    if with.is_empty() {
        return Vec::new();
    }
    let mut r = vec![0.0; problem.n_residuals];
    if problem.evaluate(x, &mut r, None).is_err() {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (k, s) in with {
        let inst = &problem.instances[k];
        let m = &inst.measurement;
        let n_res = m.residual_count();
        let mut groups: Vec<(std::ops::Range<usize>, f64)> = (m.groups().iter().enumerate())
            .filter(|(_, g)| g.stride == 3)
            .filter_map(|(gi, g)| {
                let (scale, unit) = m.group_unit(gi);
                (unit == Unit::Metre && scale > 0.0).then(|| (g.residuals.clone(), scale))
            })
            .collect();
        // no point groups declared (none, or a tracker's per-coordinate groups): a point
        // measurement's residuals are its points, three a row
        let point_type = crate::noise::is_point_type(&inst.type_name) || m.groups().is_empty();
        if groups.is_empty() && point_type && n_res.is_multiple_of(3) {
            groups.push((0..n_res, m.group_unit(0).0));
        }
        let (mut ss, mut points) = (0.0, 0usize);
        for (range, scale) in &groups {
            let end = range.end.min(n_res);
            for c in r[inst.res_start + range.start..inst.res_start + end].chunks_exact(3) {
                ss += c.iter().map(|v| (v / scale).powi(2)).sum::<f64>();
                points += 1;
            }
        }
        let Some(&(_, scale)) = groups.first() else {
            continue;
        };
        if points == 0 {
            continue;
        }
        let fit_rms = (ss / points as f64).sqrt();
        let scatter = s.sigma * 3f64.sqrt() / scale;
        let shot_scatter = s.shot_sigma * 3f64.sqrt() / scale;
        let ratio = fit_rms / scatter;
        let message = format!(
            "`{}`: fit {:.4} mm RMS per point; repeated shots scatter {:.4} mm ({} shots averaged into {} points; {:.4} mm a single shot): the model leaves {:.1}x the measurement noise",
            inst.name,
            fit_rms * 1e3,
            scatter * 1e3,
            s.shots,
            s.averaged,
            shot_scatter * 1e3,
            ratio
        );
        out.push(RepeatFit {
            measurement: inst.name.clone(),
            fit_rms,
            scatter,
            shot_scatter,
            ratio,
            points,
            shots: s.shots,
            message,
        });
    }
    out
}

/// Implausible changes of the kinematic parameters (relative to the start): beyond the refusal
/// limits a refusal with where to look, beyond the warning limits a warning.
fn implausible_changes(run: &Run, out: &Outcome, d: &mut Diagnosis) {
    let problem = &run.problem;
    let params = &problem.params.params;
    let nk = problem.n_kin();
    let mut refuse = Vec::new();
    let mut zero_moved: Vec<String> = Vec::new();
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
            if let Some(j) = zero_offset_joint(problem, i) {
                zero_moved.push(format!("`{j}` ({human})"));
            }
        } else if change.abs() > limit_w {
            warn.push(format!("`{}` {human}", params[i].name));
        }
    }
    let tcp = (out.x[tool[0]].powi(2) + out.x[tool[1]].powi(2) + out.x[tool[2]].powi(2)).sqrt();
    // a TCP no measurement uses is fixed at its start and not exported: nothing to refuse
    let tcp_refused =
        (tcp.is_nan() || tcp > MAX_TCP) && !crate::identify::tool_unused(&run.problem);
    if tcp_refused {
        refuse.push(format!(
            "the TCP to {:.0} mm from the flange (more than {:.0} mm)",
            tcp * 1e3,
            MAX_TCP * 1e3
        ));
    }
    if !refuse.is_empty() {
        // Where to look: moved joint zeros point at the zero conventions, other changes at
        // the table itself.
        let zeros: Vec<&str> = zero_moved.iter().map(String::as_str).collect();
        let hint = if !zeros.is_empty() && zeros.len() == refuse.len() - usize::from(tcp_refused) {
            format!(
                "The joint zeros of {} moved: the data's joint zeros differ from the model's — check the joint zero conventions (the DH `theta` / URDF joint origins against the controller's zero pose) or a constant offset in the recorded joints",
                zeros.join(", ")
            )
        } else if !zeros.is_empty() {
            format!(
                "The joint zeros of {} moved and other parameters with them: check the robot table — the signs of the DH `a`, `d`, `alpha` (or `convention: dh` vs `mdh`), the joint zero conventions — and the joint columns, units or angle_unit, base/tip",
                zeros.join(", ")
            )
        } else {
            "The model does not fit the data: check the robot table — the signs of the DH `a`, `d`, `alpha` (or `convention: dh` vs `mdh`), the right robot model — and the joint columns, units or angle_unit, base/tip".to_string()
        };
        d.refusal = Some(format!(
            "the estimate changes {} — far more than calibration corrects ({:.0} mm / {:.0} deg at most) on the right robot model. {hint}",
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
}

/// The spread of the calibrated probe points about their series means, over every
/// probe-point measurement.
struct ProbeSpread {
    /// Sum of the squared distances (m^2).
    sum_sq: f64,
    /// Sum of squared deviations over the per-coordinate noise variance of each measurement
    /// (its `noise:`, or the expected pointing noise).
    x2: f64,
    /// Points in the sums.
    points: usize,
    /// Series in the sums.
    series_count: usize,
    /// The likeliest outlier: its ratio to the robust spread, where, and what.
    worst: Option<(f64, String, String)>,
}

/// [`ProbeSpread`] of a solved run at the noise `expected_noise` (where a measurement gives
/// none).
fn probe_spread(run: &Run, out: &Outcome, expected_noise: f64) -> ProbeSpread {
    let problem = &run.problem;
    let mut sum_sq = 0.0;
    // Sum of squared deviations over the per-coordinate noise variance of each measurement
    // (its `noise:`, or the expected pointing noise).
    let mut x2 = 0.0;
    let mut points = 0usize;
    let mut series_count = 0usize;
    let mut worst: Option<(f64, String, String)> = None;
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
    ProbeSpread {
        sum_sq,
        x2,
        points,
        series_count,
        worst,
    }
}

/// The joint whose zero offset parameter `i` is (`<joint>.theta` of a revolute joint in the
/// DH model, `<joint>.offset` in the full model), if it is one.
fn zero_offset_joint(problem: &crate::problem::Problem, i: usize) -> Option<&str> {
    let name = &problem.params.params[i].name;
    let (joint, what) = name.rsplit_once('.')?;
    let j = problem.model.joint_names.iter().position(|n| n == joint)?;
    let revolute = problem.model.joint_kinds.get(j) == Some(&crate::model::JointKind::Revolute);
    let dh = problem.model.error_model == crate::kinematics::ErrorModel::Dh;
    ((what == "theta" && dh && revolute) || (what == "offset" && revolute))
        .then_some(problem.model.joint_names[j].as_str())
}

/// A series' label and its distinct rows.
type Series = (String, Vec<usize>);

/// Rows per series and series per measurement the swapped-column test samples (bounded work
/// at any data size).
const CAUSE_ROWS: usize = 48;
const CAUSE_SERIES: usize = 48;

/// The causes of a poor fit that can be tested on the data, each with what to check, most
/// specific first; the robot model last (named alone when no data check found anything):
/// - revolute joint readings beyond 2 pi (angles in degrees without `angle_unit: deg`);
/// - a probe series whose calibrated points fall into two clusters far apart compared with
///   their spread (two fixed points under one label);
/// - series labels equal up to case and surrounding whitespace (`A` and `a `);
/// - two joint columns whose exchange brings the points of each series of the nominal model
///   (a pivot fit per series, eqs. 12-15) together by more than 3x.
pub fn likely_causes(run: &Run, out: &Outcome, noise: f64) -> Vec<String> {
    let problem = &run.problem;
    let model = &problem.model;
    let nk = problem.n_kin();
    let dof = model.dof();
    let revolute: Vec<bool> = (model.joint_kinds.iter())
        .map(|k| *k == crate::model::JointKind::Revolute)
        .collect();
    let mut causes = Vec::new();
    // Angles that look like degrees.
    let degrees = degree_causes(problem, &revolute, &mut causes);
    // Series of the probe-point measurements.
    let probe: Vec<(usize, Vec<Series>)> = (problem.instances.iter().enumerate())
        .filter(|(_, i)| i.type_name == "probe-point")
        .map(|(k, i)| {
            let n = i.q.len();
            let groups = (i.measurement.groups().into_iter())
                .map(|g| {
                    let mut rows = g.rows;
                    rows.sort_unstable();
                    rows.dedup();
                    rows.retain(|&r| r < n);
                    (g.name, rows)
                })
                .collect();
            (k, groups)
        })
        .collect();
    // Two fixed points under one label: the calibrated points of a series in two clusters.
    let prep = model.prepare(&out.x[..nk]);
    let mut shared = Vec::new();
    for (k, groups) in &probe {
        let q = problem.effective_q(*k, &out.x);
        for (name, rows) in groups {
            let pts: Vec<nalgebra::Vector3<f64>> =
                rows.iter().map(|&r| prep.pose(q.row(r)).position).collect();
            if let Some((n1, n2, apart, all, within)) = two_clusters(&pts)
                && all > 3.0 * noise
                && within < 0.25 * all
            {
                shared.push(format!(
                    "`{}/{name}` ({n1} + {n2} poses {:.1} mm apart)",
                    problem.instances[*k].name,
                    apart * 1e3
                ));
            }
        }
    }
    if !shared.is_empty() {
        causes.push(format!(
            "series labels shared by two fixed points: {} — give each fixed point its own label",
            crate::input::short_list(&shared, 6)
        ));
    }
    // Labels that differ only by case or surrounding whitespace.
    for (k, groups) in &probe {
        let labels: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
        let near = crate::data::csv::near_duplicate_labels(&labels);
        if !near.is_empty() {
            let list: Vec<String> = near
                .iter()
                .map(|set| {
                    set.iter()
                        .map(|l| format!("`{}`", crate::input::shorten(l)))
                        .collect::<Vec<_>>()
                        .join(" and ")
                })
                .collect();
            causes.push(format!(
                "near-duplicate series labels in `{}`: {} differ only by case or spaces and are taken as different fixed points",
                problem.instances[*k].name,
                crate::input::short_list(&list, 6)
            ));
        }
    }
    // Swapped joint columns (and degrees, measured): pivot fits of the nominal model.
    let mut p0 = out.x0[..nk].to_vec();
    for &t in &model.tool_params {
        p0[t] = 0.0;
    }
    let start = model.prepare(&p0);
    let sample: Vec<Vec<Vec<f64>>> = (probe.iter())
        .flat_map(|(k, groups)| {
            let q = &problem.instances[*k].q;
            groups.iter().take(CAUSE_SERIES).map(move |(_, rows)| {
                let step = rows.len().div_ceil(CAUSE_ROWS).max(1);
                rows.iter()
                    .step_by(step)
                    .map(|&r| q.row(r).to_vec())
                    .collect()
            })
        })
        .collect();
    let spread = |map: &dyn Fn(&mut [f64])| pivot_rms(&start, &sample, map);
    if let Some(base) = spread(&|_| {}) {
        if degrees {
            let rad = |q: &mut [f64]| {
                for (j, v) in q.iter_mut().enumerate() {
                    if revolute.get(j) == Some(&true) {
                        *v = v.to_radians();
                    }
                }
            };
            if let Some(r) = spread(&rad)
                && r < base / 3.0
            {
                causes.push(format!(
                    "read as degrees, the probe points of the nominal model come together: {:.3} mm -> {:.3} mm RMS from their fixed points (pivot fit per series)",
                    base * 1e3,
                    r * 1e3
                ));
            }
        }
        let mut best: Option<(f64, usize, usize)> = None;
        if base > 3.0 * noise {
            for a in 0..dof {
                for b in a + 1..dof {
                    if revolute[a] != revolute[b] {
                        continue;
                    }
                    let swap = |q: &mut [f64]| q.swap(a, b);
                    if let Some(r) = spread(&swap)
                        && r < base / 3.0
                        && best.is_none_or(|x| r < x.0)
                    {
                        best = Some((r, a, b));
                    }
                }
            }
        }
        if let Some((r, a, b)) = best {
            causes.push(format!(
                "swapped joint columns: with `{}` and `{}` exchanged the probe points of the nominal model come together, {:.3} mm -> {:.3} mm RMS from their fixed points (pivot fit per series); check the column order of the data",
                model.joint_names[a],
                model.joint_names[b],
                base * 1e3,
                r * 1e3
            ));
        }
    }
    causes.push(if causes.is_empty() {
        "none of the data checks (angles beyond 2 pi, shared or near-duplicate series labels, swapped joint columns) found a cause: most likely the robot model is wrong (another arm or size, wrong base/tip links, DH table signs or joint zero conventions)".to_string()
    } else {
        "or a wrong robot model (another arm or size, wrong base/tip links, DH table signs or joint zero conventions)".to_string()
    });
    causes
}

/// Adds a cause per measurement with revolute joint readings beyond 2 pi (angles that look
/// like degrees); whether there was one.
fn degree_causes(
    problem: &crate::problem::Problem,
    revolute: &[bool],
    causes: &mut Vec<String>,
) -> bool {
    let (model, dof) = (&problem.model, problem.model.dof());
    let mut degrees = false;
    for inst in &problem.instances {
        let mut beyond = vec![(0usize, 0f64); dof];
        for q in inst.q.iter() {
            for j in (0..dof.min(q.len())).filter(|&j| revolute[j]) {
                if q[j].abs() > 2.0 * std::f64::consts::PI {
                    beyond[j].0 += 1;
                    beyond[j].1 = beyond[j].1.max(q[j].abs());
                }
            }
        }
        let list: Vec<String> = (beyond.iter().enumerate())
            .filter(|(_, b)| b.0 > 0)
            .map(|(j, b)| {
                format!(
                    "`{}` {} of {} readings, up to {:.1}",
                    model.joint_names[j],
                    b.0,
                    inst.q.len(),
                    b.1
                )
            })
            .collect();
        if !list.is_empty() {
            degrees = true;
            causes.push(format!(
                "angles that look like degrees: measurement `{}` has revolute joint readings beyond 2 pi rad ({}); if the data is in degrees, set `angle_unit: deg` on the measurement",
                inst.name,
                crate::input::short_list(&list, 6)
            ));
        }
    }
    degrees
}

/// RMS distance of the tool-less flange poses' pivot points (eqs. 12-15 per series) from
/// their fixed points, each joint vector first changed by `map`; `None` if a series cannot
/// be pivot-fitted.
fn pivot_rms(
    prep: &crate::kinematics::Prepared,
    series: &[Vec<Vec<f64>>],
    map: &dyn Fn(&mut [f64]),
) -> Option<f64> {
    let mut ss = 0.0;
    let mut n = 0usize;
    for rows in series.iter().filter(|r| r.len() >= 3) {
        let poses: Vec<(nalgebra::Matrix3<f64>, nalgebra::Vector3<f64>)> = rows
            .iter()
            .map(|q| {
                let mut q = q.clone();
                map(&mut q);
                let p = prep.pose(&q);
                (p.rotation, p.position)
            })
            .collect();
        let (t, point) = crate::pivot::pivot_series(&poses).ok()?;
        for (r, x) in &poses {
            ss += (x + r * t - point).norm_squared();
            n += 1;
        }
    }
    (n > 0 && ss.is_finite()).then(|| (ss / n as f64).sqrt())
}

/// A 2-means split of points (seeded by the point farthest from the mean and the one farthest
/// from it): `(n1, n2, distance of the cluster means, RMS from the mean, RMS within the
/// clusters)`, or `None` below 4 points.
fn two_clusters(pts: &[nalgebra::Vector3<f64>]) -> Option<(usize, usize, f64, f64, f64)> {
    use nalgebra::Vector3;
    if pts.len() < 4 {
        return None;
    }
    let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
    let all =
        (pts.iter().map(|p| (p - mean).norm_squared()).sum::<f64>() / pts.len() as f64).sqrt();
    let far = |from: &Vector3<f64>| {
        *pts.iter()
            .max_by(|a, b| (*a - from).norm().total_cmp(&(*b - from).norm()))
            .unwrap_or(from)
    };
    let mut c1 = far(&mean);
    let mut c2 = far(&c1);
    let mut split = (0, 0, 0.0);
    for _ in 0..20 {
        let (mut s1, mut s2, mut n1, mut n2) = (Vector3::zeros(), Vector3::zeros(), 0, 0);
        for p in pts {
            if (p - c1).norm_squared() <= (p - c2).norm_squared() {
                s1 += p;
                n1 += 1;
            } else {
                s2 += p;
                n2 += 1;
            }
        }
        if n1 == 0 || n2 == 0 {
            return None;
        }
        c1 = s1 / n1 as f64;
        c2 = s2 / n2 as f64;
        let within = pts
            .iter()
            .map(|p| (p - c1).norm_squared().min((p - c2).norm_squared()))
            .sum::<f64>();
        split = (n1, n2, within);
    }
    let (n1, n2, within) = split;
    (n1 >= 2 && n2 >= 2).then(|| {
        (
            n1,
            n2,
            (c1 - c2).norm(),
            all,
            (within / pts.len() as f64).sqrt(),
        )
    })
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
