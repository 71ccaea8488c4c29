//! Stage 6, *estimate* ([`estimate`]): the solve of a prepared run, holding weak directions
//! (the free problem, priors as least-squares rows), and the uncertainty of the estimate.

use super::priors::Priored;
use crate::identify::Verdict;
use crate::kinematics::KinematicModel;
use crate::params::{ParamSet, Status};
use crate::problem::{Instance, Problem};
use crate::run::{Outcome, Run, RunError, ToolStart};
use crate::solver::{self, LeastSquares, Solution, lm, robust, trust_region};
use kincal_plugin_sdk::{MeasurementFactory, Table};
use nalgebra::DMatrix;

/// The problem restricted to the estimated parameters (the others held at their values).
pub struct FreeProblem<'a> {
    /// The full problem.
    pub problem: &'a Problem,
    /// Estimated parameter indices.
    pub free: &'a [usize],
    /// Full parameter vector (values of the held ones).
    pub base: Vec<f64>,
}

impl FreeProblem<'_> {
    /// Full parameter vector for free values `z`.
    pub fn expand(&self, z: &[f64]) -> Vec<f64> {
        let mut x = self.base.clone();
        for (&i, &v) in self.free.iter().zip(z) {
            x[i] = v;
        }
        x
    }
}

impl LeastSquares for FreeProblem<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }
    fn n_residuals(&self) -> usize {
        self.problem.n_residuals
    }
    fn residuals(&self, z: &[f64], r: &mut [f64]) -> Result<(), crate::solver::EvalError> {
        self.problem
            .evaluate(&self.expand(z), r, None)
            .map_err(crate::solver::EvalError::new)
    }
    fn jacobian(
        &self,
        z: &[f64],
        r: &mut [f64],
        j: &mut DMatrix<f64>,
    ) -> Result<(), crate::solver::EvalError> {
        let mut cols = vec![None; self.problem.params.len()];
        for (c, &i) in self.free.iter().enumerate() {
            cols[i] = Some(c);
        }
        self.problem
            .evaluate_columns(&self.expand(z), r, Some((j, &cols)))
            .map_err(crate::solver::EvalError::new)
    }
    fn cost(&self, r: &[f64]) -> f64 {
        self.problem.cost_of(r)
    }
    fn normal_equations(
        &self,
        z: &[f64],
        r: &mut [f64],
    ) -> Result<(DMatrix<f64>, nalgebra::DVector<f64>), crate::solver::EvalError> {
        let mut cols = vec![None; self.problem.params.len()];
        for (c, &i) in self.free.iter().enumerate() {
            cols[i] = Some(c);
        }
        self.problem
            .normal_equations_columns(&self.expand(z), r, &cols, self.free.len())
            .map_err(crate::solver::EvalError::new)
    }
    fn streams(&self) -> bool {
        true
    }
    fn r_factor(
        &self,
        z: &[f64],
        r: &mut [f64],
    ) -> Result<crate::solver::tsqr::Triangle, crate::solver::EvalError> {
        use crate::solver::tsqr::{self, Triangle};
        let n = self.free.len();
        let mut cols = vec![None; self.problem.params.len()];
        for (c, &i) in self.free.iter().enumerate() {
            cols[i] = Some(c);
        }
        // blocks of [J | r] rows straight from the row-major Jacobian blocks
        let parts = self
            .problem
            .fold_jacobian(&self.expand(z), r, &cols, n, tsqr::DENSE_BLOCK, |g, rb| {
                let mut t = Triangle::new(n + 1);
                t.absorb_rows_with(g, Some(rb));
                t
            })
            .map_err(crate::solver::EvalError::new)?;
        Ok(tsqr::combine(n + 1, parts))
    }
}

/// Whether a run uses the trust region: `solver.method: trust-region`, or any estimated
/// parameter is bounded.
pub fn uses_trust_region(run: &Run) -> bool {
    run.method == "trust-region"
        || run
            .ident
            .free
            .iter()
            .any(|&i| matches!(run.problem.params.params[i].status, Status::Bounded(..)))
}

/// Bounds `(lower, upper)` of parameters `free` (`-inf`/`+inf` where unbounded).
pub fn bounds_of(params: &ParamSet, free: &[usize]) -> (Vec<f64>, Vec<f64>) {
    free.iter()
        .map(|&i| match params.params[i].status {
            Status::Bounded(lo, hi) => (lo, hi),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        })
        .unzip()
}

/// Whether `x` is on a finite bound of `[lo, hi]`: within `1e-12` relative of it (or beyond).
pub fn at_bound(x: f64, lo: f64, hi: f64) -> bool {
    let finite = [lo, hi].into_iter().filter(|v| v.is_finite());
    let tol = 1e-12 * finite.map(f64::abs).fold(0.0, f64::max);
    (lo.is_finite() && x <= lo + tol) || (hi.is_finite() && x >= hi - tol)
}

/// Stage 6: the estimate of a prepared run ([`solve_holding_weak`]), with the warning about a
/// TCP component the data cannot determine.
pub(super) fn estimate(
    run: &Run,
    observe: impl FnMut(&solver::Iteration),
) -> Result<Outcome, RunError> {
    let mut out = solve_holding_weak(run, observe)?;
    out.warnings.extend(unidentifiable_tcp_warning(run));
    Ok(out)
}

/// The model-extension parameters of a solved run whose exported values the data does not
/// support as estimates, in parameter order — the extension side of the weak / at-bound
/// analysis (the extension parameters go through [`crate::weak`] like the kinematic ones, their
/// levers from [`crate::normal::extension_levers`]; this adds what a physical effect
/// parameter needs beyond it):
///
/// - `fixed`: not estimated, because not identifiable (the structural verdict: e.g. a joint
///   without gravity torque in every pose) or fixed by the config;
/// - `weak`: found weak (held or estimated by the `identifiability.weak` policy), or estimated
///   with a standard deviation larger than its value (the data cannot tell the effect from
///   none) or than its bounded range, or without a standard deviation;
/// - `at_bound`: estimated onto a bound (the value is the bound, not an estimate).
pub fn extension_marks(run: &Run, out: &Outcome) -> Vec<crate::extension::Mark> {
    use crate::extension::{Mark, Support};
    let Some(applied) = run.problem.extensions.as_ref() else {
        return Vec::new();
    };
    let params = &run.problem.params.params;
    let idx = applied.params();
    let hold = "do not rely on it: record poses that exercise it more (other orientations, payloads), or fix it (`{match: \"NAME\", status: fixed}`)";
    let mut marks = Vec::new();
    for i in idx {
        let Some(par) = params.get(i) else { continue };
        let (x, sd) = (out.x[i], out.std[i]);
        let unit = par.unit.symbol();
        let h = |v: f64| crate::format::human_value(v, unit, false);
        let mark = |status, reason: String| Mark {
            index: i,
            status,
            reason: reason.replace("NAME", &par.name),
            by_config: false,
        };
        let m = match (&out.verdicts[i], par.status) {
            (Verdict::Fixed, _) => Some(Mark {
                by_config: true,
                ..mark(
                    Support::Fixed,
                    format!("{} at {}", crate::extension::FIXED_BY_CONFIG, h(x)),
                )
            }),
            (Verdict::Unidentifiable(r), _) => Some(mark(
                Support::Fixed,
                format!(
                    "not identifiable ({r}); held at its start value {}, which is exported: the data says nothing about it. Record poses in which it changes the tool point (for a compliance: poses that load the joint), or drop it from the extension's config",
                    h(x)
                ),
            )),
            (Verdict::Weak(r), _) => Some(mark(
                Support::Weak,
                format!("weak: {r}; exported as {}. {hold}", h(x)),
            )),
            (Verdict::Estimated, Status::Bounded(lo, hi)) if at_bound(x, lo, hi) => {
                let side = if (x - lo).abs() <= (x - hi).abs() {
                    lo
                } else {
                    hi
                };
                Some(mark(
                    Support::AtBound,
                    format!(
                        "at its bound {} (bounds [{}, {}]): the value is the bound, not an estimate, and has no standard deviation; the data pull it beyond. Check the model behind it (for a compliance: the link masses, payload and joint) and widen the bound (a `model: auto` extension candidate's by `selection.compliance_max` / `lost_motion_max`) only if the value is physical, or fix it (`{{match: \"NAME\", status: fixed}}`)",
                        h(side),
                        h(lo),
                        h(hi)
                    ),
                ))
            }
            (Verdict::Estimated, status) => {
                let range = match status {
                    Status::Bounded(lo, hi) if (hi - lo).is_finite() => Some(hi - lo),
                    _ => None,
                };
                if !sd.is_finite() {
                    Some(mark(
                        Support::Weak,
                        format!(
                            "estimated as {} without a standard deviation (the covariance is singular); {hold}",
                            h(x)
                        ),
                    ))
                } else if let Some(r) = range.filter(|r| sd > *r) {
                    Some(mark(
                        Support::Weak,
                        format!(
                            "std {} is larger than its whole bounded range {}: the data does not determine it within its bounds (value {}); {hold}",
                            h(sd),
                            h(r),
                            h(x)
                        ),
                    ))
                } else if sd > x.abs() {
                    Some(mark(
                        Support::Weak,
                        format!(
                            "std {} is larger than its value {}: the data cannot tell the effect from none; {hold}",
                            h(sd),
                            h(x)
                        ),
                    ))
                } else {
                    None
                }
            }
        };
        marks.extend(m);
    }
    marks
}

/// [`solve`] without the diagnostics: a first fit over the structurally identifiable
/// parameters (without priors) gives the noise level; then the weak parameters are found
/// (taking the priors into account) and, if some are weak or priors are given, the final fit:
/// without the weak ones (`weak: hold`), with a prior on them (`weak: prior`), or with them
/// (`weak: estimate`), the priors as MAP rows weighted against that noise.
pub(super) fn solve_holding_weak(
    run: &Run,
    mut observe: impl FnMut(&solver::Iteration),
) -> Result<Outcome, RunError> {
    // Measurements of different precision (`noise:`, or measurement types mixed in one run):
    // weights from the given noises, the others estimated from an unweighted first fit (see
    // [`crate::noise`]).
    let weights = if run.measurement_noise.iter().any(Option::is_some)
        || (run.loss.is_none() && crate::noise::mixes_types(&run.problem))
    {
        let unweighted = if run.measurement_noise.iter().all(Option::is_some) {
            None
        } else {
            Some(solve_free(
                run,
                &run.ident.free,
                &[],
                None,
                None,
                &mut observe,
            )?)
        };
        let w = crate::noise::weights(
            &run.problem,
            &run.measurement_noise,
            unweighted.as_ref().map(|o| o.solution.residuals.as_slice()),
            run.ident.free.len(),
        );
        if w.is_none()
            && let Some(mut o) = unweighted
        {
            o.warnings.push(
                "measurement noise: the noise of the measurements without `noise:` cannot be estimated (no redundant data); the measurements were weighted alike".into(),
            );
            return Ok(o);
        }
        w
    } else {
        None
    };
    let weights = weights.as_ref();
    let first = solve_free(run, &run.ident.free, &[], None, weights, &mut observe)?;
    // The nested-model test: the directions the complete model adds beyond the chain's DH
    // form, held when the data does not support them.
    let mut nested = nested_test(run, &first, weights, &mut observe)?;
    let (first, free0) = match nested.as_mut().and_then(|n| n.held.take()) {
        Some(fit) => {
            let free = fit.free.clone();
            (fit, free)
        }
        None => {
            nested = None;
            (first, run.ident.free.clone())
        }
    };
    let mut out = holding_weak_from(run, first, &free0, weights, &mut observe)?;
    if let Some(n) = &nested {
        let params = &run.problem.params.params;
        for &i in &n.extras {
            out.verdicts[i] = Verdict::Weak(format!(
                "the data does not support it (the nested-model test: it carries a direction the chain's DH form cannot represent, and estimating it lowers the cost by F = {:.2}, below the p = {} limit {:.2} of F({}, {})); held at its start value (a rule `{{match: \"{}\", status: identify}}` estimates it)",
                n.f,
                crate::weak::NESTED_P,
                n.limit,
                n.extras.len(),
                n.dof,
                params[i].name
            ));
        }
        out.warnings.push(format!(
            "nested-model test: {} parameter(s) of the complete model beyond the chain's DH form held at their start values, the data does not support them: {} (F = {:.2} < {:.2}, the p = {} limit of F({}, {})); give them a rule with `status: identify` to estimate them",
            n.extras.len(),
            n.extras
                .iter()
                .map(|&i| format!("`{}`", params[i].name))
                .collect::<Vec<_>>()
                .join(", "),
            n.f,
            n.limit,
            crate::weak::NESTED_P,
            n.extras.len(),
            n.dof
        ));
    }
    Ok(out)
}

/// Rows of the data the nested-model test's Jacobians are taken over (evenly subsampled
/// beyond it).
const NESTED_ROWS: usize = 3000;

/// The outcome of [`nested_test`].
struct Nested {
    /// The parameters carrying the directions beyond the nested model.
    extras: Vec<usize>,
    /// `((J_held - J_free) / k) / (J_free / dof)`.
    f: f64,
    /// The `1 - NESTED_P` quantile of `F(k, dof)`.
    limit: f64,
    /// Residual degrees of freedom of the fit with them.
    dof: usize,
    /// The fit without them when the data does not support them (`f <= limit`).
    held: Option<Outcome>,
}

/// The nested-model test of a run with the complete (`full`) model whose chain has a DH
/// form ([`KinematicModel::dh_of_chain`]): the complete model's tool-point Jacobian columns
/// over the run's data (at the start, free kinematic parameters) are projected off the span
/// of the DH model's columns plus a rigid motion of the whole (the nested model: DH with a
/// free base pose), and the parameters carrying what remains are picked by pivoted QR
/// ([`crate::weak::beyond_span`]); for a UR arm these are the tilts of the parallel axes
/// that DH cannot represent. They are kept only when the data supports them: the fit
/// without them (cost `J_held`) against `first` (`J_free`, `dof` residual degrees of
/// freedom), `F = ((J_held - J_free) / k) / (J_free / dof)` against the `1 - p` quantile of
/// `F(k, dof)` at `p = NESTED_P`. Not run for `model: dh`, chains without a DH form, a
/// robust loss (not a least-squares cost), `identifiability.weak: estimate`, or a parameter
/// a rule of `parameters:` matches (with a status, bounds or a prior: never picked, the user
/// decided). The first fit and the held fit are without priors (the tolerance priors of the
/// `full` model apply to the final fit only). `None` when not run or nothing lies beyond the nested model.
fn nested_test(
    run: &Run,
    first: &Outcome,
    weights: Option<&crate::noise::Weights>,
    observe: &mut dyn FnMut(&solver::Iteration),
) -> Result<Option<Nested>, RunError> {
    let problem = &run.problem;
    let model = &problem.model;
    if model.error_model != crate::kinematics::ErrorModel::Full
        || run.loss.is_some()
        || run.weak.policy == crate::weak::Policy::Estimate
        || !first.solution.status.is_converged()
    {
        return Ok(None);
    }
    let Ok(dh) = KinematicModel::dh_of_chain(&model.nominal_chain) else {
        return Ok(None);
    };
    let params = &problem.params.params;
    let nk = problem.n_kin();
    let rules: Vec<globset::GlobMatcher> = run
        .config
        .raw
        .parameters
        .iter()
        .filter_map(|r| {
            globset::GlobBuilder::new(&r.pattern)
                .literal_separator(false)
                .build()
                .ok()
                .map(|g| g.compile_matcher())
        })
        .collect();
    let free_kin: Vec<usize> = run.ident.free.iter().copied().filter(|&i| i < nk).collect();
    let candidate = |i: usize| {
        !model.tool_params.contains(&i) && !rules.iter().any(|g| g.is_match(&params[i].name))
    };
    let (cand, kept): (Vec<usize>, Vec<usize>) = free_kin.iter().partition(|&&i| candidate(i));
    if cand.is_empty() {
        return Ok(None);
    }
    // the rows (joint vectors) of the data, evenly subsampled
    let x0 = &first.x0;
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for k in 0..problem.instances.len() {
        let q = problem.effective_q(k, x0);
        rows.extend((0..q.len()).map(|r| q[r].to_vec()));
    }
    if rows.is_empty() {
        return Ok(None);
    }
    let step = rows.len().div_ceil(NESTED_ROWS);
    let rows: Vec<&Vec<f64>> = rows.iter().step_by(step).collect();
    let m = 3 * rows.len();
    let full_prep = model.prepare(&x0[..nk]);
    let mut dh_p = dh.params.nominals();
    for c in 0..3 {
        dh_p[dh.tool_params[c]] = x0[model.tool_params[c]];
    }
    let dh_prep = dh.prepare(&dh_p);
    let nd = dh.n_params();
    // nested: the DH columns, a rigid motion (3 translations, 3 rotations about the base
    // axes) and the free complete-model parameters that are not candidates
    let mut nested = DMatrix::zeros(m, nd + 6 + kept.len());
    let mut full = DMatrix::zeros(m, cand.len());
    let (mut dp, mut dr) = (vec![0.0; 3 * nk], vec![0.0; 3 * nk]);
    let (mut ep, mut er) = (vec![0.0; 3 * nd], vec![0.0; 3 * nd]);
    for (r, q) in rows.iter().enumerate() {
        let pose = full_prep.pose_jacobian(q, &mut dp, &mut dr, &mut [], &mut []);
        dh_prep.pose_jacobian(q, &mut ep, &mut er, &mut [], &mut []);
        let p = pose.position;
        for c in 0..3 {
            let row = 3 * r + c;
            for k in 0..nd {
                nested[(row, k)] = ep[c * nd + k];
            }
            nested[(row, nd + c)] = 1.0;
            // e_a x p, component c
            for a in 0..3 {
                let mut e = nalgebra::Vector3::zeros();
                e[a] = 1.0;
                nested[(row, nd + 3 + a)] = e.cross(&p)[c];
            }
            for (k, &i) in kept.iter().enumerate() {
                nested[(row, nd + 6 + k)] = dp[c * nk + i];
            }
            for (k, &i) in cand.iter().enumerate() {
                full[(row, k)] = dp[c * nk + i];
            }
        }
    }
    let extras: Vec<usize> = crate::weak::beyond_span(&nested, &full)
        .into_iter()
        .map(|c| cand[c])
        .collect();
    if extras.is_empty() {
        return Ok(None);
    }
    let dof_all: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    let n_free = run.ident.free.len();
    if dof_all <= n_free {
        return Ok(None);
    }
    let dof = dof_all - n_free;
    let cost = |o: &Outcome| match weights {
        None => o.solution.residuals.iter().map(|r| r * r).sum::<f64>(),
        Some(w) => o
            .solution
            .residuals
            .iter()
            .zip(&w.w)
            .map(|(r, w)| (r * w).powi(2))
            .sum::<f64>(),
    };
    let held_free: Vec<usize> = run
        .ident
        .free
        .iter()
        .copied()
        .filter(|i| !extras.contains(i))
        .collect();
    let held = solve_free(run, &held_free, &[], None, weights, observe)?;
    let (j_free, j_held) = (cost(first), cost(&held));
    let k = extras.len();
    let f = ((j_held - j_free).max(0.0) / k as f64) / (j_free / dof as f64);
    let limit = crate::weak::f_upper(k as f64, dof as f64, crate::weak::NESTED_P);
    let supported = !f.is_finite() || f > limit || !held.solution.status.is_converged();
    Ok(Some(Nested {
        extras,
        f,
        limit,
        dof,
        held: (!supported).then_some(held),
    }))
}

/// The rest of [`solve_holding_weak`] from a first fit over `free`.
fn holding_weak_from(
    run: &Run,
    first: Outcome,
    free0: &[usize],
    weights: Option<&crate::noise::Weights>,
    mut observe: impl FnMut(&solver::Iteration),
) -> Result<Outcome, RunError> {
    let params = &run.problem.params.params;
    let Some((sigma2, levers)) = noise_and_levers(run, free0, &first, weights) else {
        return Ok(first);
    };
    let lever = |i: usize| levers.get(i).copied().filter(|l| !l.is_nan());
    // `prior_scale: auto`: the tolerance prior's scale by the evidence of the data.
    let s_noise = weights.map_or(sigma2.sqrt(), |w| w.s_ref);
    let auto = (!run.auto_prior.is_empty())
        .then(|| evidence_scale(run, weights, s_noise))
        .flatten();
    let user_priors: Vec<(usize, f64, f64)> = free0
        .iter()
        .filter_map(|&i| {
            let (m, s) = params[i].prior?;
            match (auto, run.auto_prior.iter().find(|a| a.0 == i)) {
                (Some(k), Some(&(_, s0))) => Some((i, m, k * s0)),
                _ => Some((i, m, s)),
            }
        })
        .collect();
    // The residual noise the prior rows are weighed against: the estimate of the first fit,
    // or with given measurement noises the noise of a weighted residual.
    let s = s_noise;
    let user_priors: Vec<(usize, f64, f64)> = user_priors
        .into_iter()
        .map(|(i, m, sigma)| (i, m, s / sigma))
        .collect();
    let weak = find_weak_with(run, free0, &first, sigma2, &lever, &user_priors, weights);
    if weak.is_empty() && user_priors.is_empty() {
        return Ok(first);
    }
    let policy = run.weak.policy;
    let hold = policy == crate::weak::Policy::Hold;
    let kept = |i: usize| weak.iter().any(|w| w.index == i && w.kept);
    let mut verdicts = run.ident.verdicts.clone();
    for w in &weak {
        let partner = w
            .partner
            .filter(|p| p.1.abs() > 0.9)
            .map(|(j, r)| format!("; correlation {r:+.4} with `{}`", params[j].name))
            .unwrap_or_default();
        let (v, u) = crate::format::human(w.std, params[w.index].unit.symbol());
        // an extension parameter held for the geometric one it blurs (weak::select_with_priority)
        let blurs = match w.partner {
            Some((j, r)) if w.effect <= run.weak.tolerance => format!(
                "; with it estimated the geometric `{}` (its most correlated partner, {r:+.4}) is weak, without it not: the extension parameter yields to the geometry",
                params[j].name
            ),
            _ => partner,
        };
        verdicts[w.index] = Verdict::Weak(format!(
            "the data determines it only to ±{v:.4} {u} (moves the tool by ±{:.3} mm; tolerance {:.3} mm){blurs}; {}",
            w.effect * 1e3,
            run.weak.tolerance * 1e3,
            match policy {
                crate::weak::Policy::Hold if w.kept =>
                    "estimated all the same: the TCP is needed, and held at a guess it would bias every other estimate (the data's value is within the limit of the weak analysis)",
                crate::weak::Policy::Hold =>
                    "held at its start value (identifiability.weak: prior or estimate to use it)",
                crate::weak::Policy::Prior =>
                    "estimated with a prior at its start value of std tolerance / lever (identifiability.weak: prior)",
                crate::weak::Policy::Estimate =>
                    "estimated anyway (identifiability.weak: estimate)",
            }
        ));
    }
    let is_weak = |i: usize| weak.iter().any(|w| w.index == i);
    let free: Vec<usize> = free0
        .iter()
        .copied()
        .filter(|&i| !(hold && is_weak(i) && !kept(i)))
        .collect();
    // Prior rows: the user's, plus (weak: prior) one per weak parameter with std tolerance /
    // lever at its start value.
    let x0 = run.problem.params.values();
    let mut rows = Vec::new();
    for (c, &i) in free.iter().enumerate() {
        if let Some(&(_, mean, weight)) = user_priors.iter().find(|u| u.0 == i) {
            rows.push((c, mean, weight));
        } else if policy == crate::weak::Policy::Prior && is_weak(i) {
            let sigma = run.weak.tolerance / lever(i).unwrap_or(1.0).max(1e-12);
            rows.push((c, x0[i], s / sigma));
        }
    }
    let mut out = solve_free(run, &free, &rows, Some(s), weights, &mut observe)?;
    out.warnings.extend(weak_tcp_warning(run, &weak));
    // (the weak TCP components kept as estimated are in the TCP warning above)
    let listed: Vec<&crate::weak::WeakParam> = weak.iter().filter(|w| !w.kept).collect();
    if !listed.is_empty() {
        out.warnings.push(format!(
            "{} weak parameter(s) {}: {} (the data determines them worse than the tolerance of {:.3} mm at the tool; see their reasons)",
            listed.len(),
            match policy {
                crate::weak::Policy::Hold => "held at their start values",
                crate::weak::Policy::Prior => "estimated with priors at their start values",
                crate::weak::Policy::Estimate => "estimated anyway",
            },
            listed
                .iter()
                .map(|w| format!("`{}`", params[w.index].name))
                .collect::<Vec<_>>()
                .join(", "),
            run.weak.tolerance * 1e3
        ));
    }
    out.verdicts = verdicts;
    out.weak = weak;
    out.priors = rows.len();
    out.prior_scale = auto;
    Ok(out)
}

/// The warning of a run whose TCP is weakly determined: the weak TCP components with their
/// predicted std (and a strongly correlated partner: the combination the data cannot
/// separate), what was done with each (kept as estimated, held at the start, or as the
/// policy says), and the data that would determine them: rotations of the probe about the
/// flange axes across each weak component (a TCP component along an axis moves the tool
/// point only under rotations about the other two). `None` if the TCP is not weak.
pub fn weak_tcp_warning(run: &Run, weak: &[crate::weak::WeakParam]) -> Option<String> {
    let tool = run.problem.model.tool_params;
    let params = &run.problem.params.params;
    let tcp: Vec<&crate::weak::WeakParam> =
        weak.iter().filter(|w| tool.contains(&w.index)).collect();
    if tcp.is_empty() {
        return None;
    }
    let start = match run.tool_start {
        ToolStart::Pivot { .. } => "pivot",
        ToolStart::Given(_) => "given",
    };
    let policy = run.weak.policy;
    let list: Vec<String> = tcp
        .iter()
        .map(|w| {
            let partner = w
                .partner
                .filter(|p| p.1.abs() > 0.9 && !tool.contains(&p.0))
                .map(|(j, r)| format!(", with `{}` ({r:+.3})", params[j].name))
                .unwrap_or_default();
            let what = match policy {
                crate::weak::Policy::Hold if w.kept => "estimated".to_string(),
                crate::weak::Policy::Hold => format!(
                    "held at its {start} start {:.3} mm",
                    run.problem.params.params[w.index].value * 1e3
                ),
                crate::weak::Policy::Prior => "estimated with a prior at its start".into(),
                crate::weak::Policy::Estimate => "estimated".into(),
            };
            format!(
                "`{}` ±{:.3} mm{partner}: {what}",
                params[w.index].name,
                w.std * 1e3
            )
        })
        .collect();
    // the flange axes whose rotations move the weak components
    let axes: Vec<&str> = (0..3)
        .filter(|&a| tcp.iter().any(|w| tool[a] != w.index))
        .map(|a| ["x", "y", "z"][a])
        .collect();
    let about = match axes.as_slice() {
        [a, b] => format!("the flange {a} and {b} axes"),
        _ => "all three flange axes".into(),
    };
    Some(format!(
        "the data determines the TCP (probe tip) only weakly: {} (tolerance {:.3} mm; predicted std of each with the other weak parameters held); the calibration is published with it. The probe orientations vary too little: record poses whose tool orientations differ by tens of degrees about {about} (rotations about one axis alone leave the TCP along it undetermined), or measure the TCP and give it as `tool: {{xyz: [...]}}` with `{{match: \"tool.*\", status: fixed}}`",
        list.join("; "),
        run.weak.tolerance * 1e3
    ))
}

/// The warning of a run whose data cannot determine some TCP component at all (the
/// structural analysis found it unidentifiable, e.g. every rotation of a series about the
/// probe axis: the TCP along it moves every point of the series alike): held at its start
/// value, which a user must know is a guess. `None` when every TCP component is estimated
/// or fixed by the config.
pub fn unidentifiable_tcp_warning(run: &Run) -> Option<String> {
    let tool = run.problem.model.tool_params;
    let params = &run.problem.params.params;
    let lost: Vec<(usize, &str)> = (0..3)
        .filter_map(|a| match &run.ident.verdicts[tool[a]] {
            Verdict::Unidentifiable(r) => Some((a, r.as_str())),
            _ => None,
        })
        .collect();
    if lost.is_empty() {
        return None;
    }
    let axes: Vec<&str> = (0..3)
        .filter(|&a| lost.iter().any(|&(b, _)| b != a))
        .map(|a| ["x", "y", "z"][a])
        .collect();
    let about = match axes.as_slice() {
        [a, b] => format!("the flange {a} and {b} axes"),
        _ => "all three flange axes".into(),
    };
    let list: Vec<String> = lost
        .iter()
        .map(|&(a, r)| {
            format!(
                "`{}` ({r}) held at its start {:.3} mm",
                params[tool[a]].name,
                params[tool[a]].value * 1e3
            )
        })
        .collect();
    Some(format!(
        "the data cannot determine the TCP (probe tip) along {}: {}. The tool orientations of the series rotate only about the axis along it, which moves every point of a series alike; every exported tool point is off by the error of that start. Record poses whose tool orientations differ by tens of degrees about {about}, or measure the TCP and give it as `tool: {{xyz: [...]}}`",
        lost.iter()
            .map(|&(a, _)| ["x", "y", "z"][a])
            .collect::<Vec<_>>()
            .join(" and "),
        list.join("; ")
    ))
}

/// `identifiability.prior_scale: auto`: the scale `k` of the tolerance prior (sigmas
/// `k sigma_0`) that maximises the evidence of the data (type-II maximum likelihood, the
/// model linearised at the start): with `G = J^T J`, `g = J^T r_0` of the (weighted) data at
/// the start over the structurally identifiable parameters, `L = diag(s^2 / (k sigma_0)^2)` on
/// the prior's parameters and `s` the residual noise,
/// `-2 log p(data | k) = (r_0^T r_0 - g^T (G + L)^-1 g) / s^2 + log det (G + L) - log det L`
/// (+ const). `k` from a log grid 1/16 .. 4 (quarter octaves). `None` if it cannot be
/// evaluated.
pub fn evidence_scale(run: &Run, weights: Option<&crate::noise::Weights>, s: f64) -> Option<f64> {
    let free = &run.ident.free;
    let x0 = run.problem.params.values();
    let fp = FreeProblem {
        problem: &run.problem,
        free,
        base: x0.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
    let (r, j) = crate::noise::Weighted::new(&fp, weights).jacobian_at(&z0)?;
    let n = free.len();
    let scale = solver::column_norms(&j);
    if scale.iter().any(|v| !(v.is_finite() && *v > 0.0)) || !(s.is_finite() && s > 0.0) {
        return None;
    }
    let js = DMatrix::from_fn(j.nrows(), n, |a, b| j[(a, b)] / scale[b]);
    let g_mat = js.tr_mul(&js);
    let rv = nalgebra::DVector::from_column_slice(&r);
    let g = js.tr_mul(&rv);
    let rr = rv.norm_squared();
    let prior_cols: Vec<(usize, f64)> = free
        .iter()
        .enumerate()
        .filter_map(|(c, &i)| run.auto_prior.iter().find(|a| a.0 == i).map(|a| (c, a.1)))
        .collect();
    if prior_cols.is_empty() {
        return None;
    }
    let minus2l = |k: f64| -> Option<f64> {
        let mut a = g_mat.clone();
        let mut logdet_l = 0.0;
        for &(c, s0) in &prior_cols {
            // In the scaled columns: lambda / scale^2.
            let l = (s / (k * s0)).powi(2) / (scale[c] * scale[c]);
            a[(c, c)] += l;
            logdet_l += l.ln();
        }
        let ch = a.cholesky()?;
        let logdet_a: f64 = 2.0 * ch.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
        let sol = ch.solve(&g);
        let min = (rr - g.dot(&sol)) / (s * s);
        Some(min + logdet_a - logdet_l)
    };
    (-16..=8)
        .map(|q| 2f64.powf(q as f64 / 4.0))
        .filter_map(|k| minus2l(k).filter(|v| v.is_finite()).map(|v| (k, v)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

/// The residual variance of a first fit (`|r|^2 / (dof - n)`) and the lever of every
/// kinematic and model-extension parameter (RMS tool-point motion per unit, at the start;
/// NaN for the others, e.g. a tracker frame); `None` without
/// redundancy.
pub(super) fn noise_and_levers(
    run: &Run,
    free: &[usize],
    first: &Outcome,
    weights: Option<&crate::noise::Weights>,
) -> Option<(f64, Vec<f64>)> {
    let problem = &run.problem;
    let nk = problem.n_kin();
    let dof: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    if free.is_empty() || dof <= free.len() {
        return None;
    }
    let r = &first.solution.residuals;
    let sigma2 = match weights {
        None => r.iter().map(|r| r * r).sum::<f64>(),
        Some(w) => r
            .iter()
            .zip(&w.w)
            .map(|(r, w)| (r * w).powi(2))
            .sum::<f64>(),
    } / (dof - free.len()) as f64;
    // kinematic levers, then the extension parameters' (NaN: no lever, never weak)
    let mut lever = crate::normal::levers(problem, &first.x0[..nk]);
    lever.resize(problem.params.len(), f64::NAN);
    for (i, l) in crate::normal::extension_levers(problem, &first.x0) {
        lever[i] = l;
    }
    Some((sigma2, lever))
}

/// The weak parameters of a run (see [`crate::weak`]) with residual variance `sigma2` (of a
/// first fit), levers, priors `(param, mean, weight)` and residual weights:
/// the (weighted) normal matrix at the start plus `weight^2` on the diagonal of each prior.
/// The start is that of the rank tests ([`crate::identify::analysis_point`]: the measurements'
/// own parameters at their closed form, not at a possibly singular `value:`). A streamed first
/// fit's own first linearisation ([`Solution::start_gram`]) is that normal matrix when the two
/// starts agree: reused, not streamed again.
#[allow(clippy::too_many_arguments)]
pub(super) fn find_weak_with(
    run: &Run,
    free: &[usize],
    first: &Outcome,
    sigma2: f64,
    lever: &dyn Fn(usize) -> Option<f64>,
    priors: &[(usize, f64, f64)],
    weights: Option<&crate::noise::Weights>,
) -> Vec<crate::weak::WeakParam> {
    let problem = &run.problem;
    let at = crate::identify::analysis_point(problem);
    let same_start = at == first.x0;
    let fp = FreeProblem {
        problem,
        free,
        base: at,
    };
    let z0: Vec<f64> = free.iter().map(|&i| fp.base[i]).collect();
    let wfp = crate::noise::Weighted::new(&fp, weights);
    let lsq: &dyn LeastSquares = if weights.is_some() { &wfp } else { &fp };
    let mut r = vec![0.0; lsq.n_residuals()];
    // A streamed first fit kept its first linearisation: `J^T J` of this very problem at
    // this start (`solve_free` clears it when the fit was not a plain LM on it).
    let reuse = (first.solution.start_gram.as_ref())
        .filter(|g| same_start && g.nrows() == free.len() && g.ncols() == free.len());
    let jtj = if let Some(g) = reuse {
        Ok(g.clone())
    } else if lsq.n_residuals() > solver::STREAM_RESIDUALS {
        lsq.normal_equations(&z0, &mut r).map(|(a, _)| a)
    } else {
        let mut j = DMatrix::zeros(lsq.n_residuals(), free.len());
        lsq.jacobian(&z0, &mut r, &mut j).map(|_| j.tr_mul(&j))
    };
    let Ok(mut jtj) = jtj else {
        return Vec::new();
    };
    for &(i, _, weight) in priors {
        if let Some(c) = free.iter().position(|&k| k == i) {
            jtj[(c, c)] += weight * weight;
        }
    }
    // extension parameters are held before geometric ones ([`crate::weak::select_with_priority`])
    let ext = problem
        .extensions
        .as_ref()
        .map(|a| a.params())
        .unwrap_or_default();
    let is_ext = |i: usize| ext.binary_search(&i).is_ok();
    // the TCP is needed: held only when even the data's estimate of it is poor (`weak: hold`)
    let tool = problem.model.tool_params;
    let is_tool = |i: usize| tool.contains(&i);
    let needed = crate::weak::Needed {
        is: &is_tool,
        limit: crate::weak::NEEDED_LIMIT_FACTOR * run.weak.tolerance,
    };
    let needed = (run.weak.policy == crate::weak::Policy::Hold).then_some(&needed);
    crate::weak::select_with_priority(
        &jtj,
        free,
        sigma2,
        lever,
        run.weak.tolerance,
        &is_ext,
        needed,
    )
}

/// `prior_noise`: the residual noise `s` the prior rows' weights `s / sigma` were made with;
/// with priors the covariance is the MAP posterior at that noise (`s^2 (J^T J + W)^-1`, never
/// wider than a prior), not one rescaled by the final residuals.
pub(super) fn solve_free(
    run: &Run,
    free: &[usize],
    priors: &[(usize, f64, f64)],
    prior_noise: Option<f64>,
    weights: Option<&crate::noise::Weights>,
    observe: &mut dyn FnMut(&solver::Iteration),
) -> Result<Outcome, RunError> {
    let problem = &run.problem;
    let x0 = problem.params.values();
    let data = FreeProblem {
        problem,
        free,
        base: x0.clone(),
    };
    // Residuals weighted by the measurements' noise (`noise:`), if any.
    let weighted_data = crate::noise::Weighted::new(&data, weights);
    let data_w: &dyn LeastSquares = if weights.is_some() {
        &weighted_data
    } else {
        &data
    };
    // Prior rows `(column in free, mean, weight)`; without any the data problem itself.
    let pri = Priored {
        inner: data_w,
        priors: priors.to_vec(),
    };
    let fp: &dyn LeastSquares = if priors.is_empty() { data_w } else { &pri };
    let z0: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
    let bounded = run.method == "trust-region"
        || free
            .iter()
            .any(|&i| matches!(problem.params.params[i].status, Status::Bounded(..)));
    let (lower, upper) = bounds_of(&problem.params, free);
    let tr = trust_region::Settings::from(&run.lm);
    let mut inner = |p: &dyn LeastSquares, z: &[f64]| {
        if bounded {
            trust_region::solve(p, z, &lower, &upper, &tr, &mut *observe)
        } else {
            lm::solve(p, z, &run.lm, &mut *observe)
        }
    };
    let (solution, weighted, outliers) = match &run.loss {
        None => (inner(fp, &z0), None, Vec::new()),
        Some(loss) => {
            let layout = crate::outliers::layout(problem, &x0);
            let rob = robust::solve(
                fp,
                &layout,
                loss,
                &z0,
                &robust::IrlsSettings::default(),
                &mut inner,
            );
            let flagged = crate::outliers::flagged(problem, &x0, &rob, &run.origins);
            let mut plain = rob.solution.clone();
            // (the IRLS rounds' Gram matrix at the start is of a reweighted problem)
            plain.start_gram = None;
            let mut r = vec![0.0; data.n_residuals()];
            if data.jacobian(&plain.x, &mut r, &mut plain.jacobian).is_ok() {
                plain.final_cost = data.cost(&r);
                plain.residuals = r;
            }
            let mut r0 = vec![0.0; data.n_residuals()];
            if data.residuals(&z0, &mut r0).is_ok() {
                plain.initial_cost = data.cost(&r0);
            }
            // The robust fit must not be worse than the start on the plain criterion.
            if plain.final_cost.is_nan() || plain.final_cost > plain.initial_cost {
                plain.status = solver::Status::CostIncreased;
            }
            (plain, Some(rob.solution), flagged)
        }
    };
    let mut solution = solution;
    if !priors.is_empty() {
        // (the start's Gram matrix then holds the prior rows: not the data problem's)
        solution.start_gram = None;
    }
    if (!priors.is_empty() || weights.is_some()) && weighted.is_none() {
        // Report the data criterion (the prior rows only shape the estimate); the Jacobian
        // keeps the prior rows, so the covariance below is the posterior one.
        let mut r = vec![0.0; data.n_residuals()];
        if data.residuals(&solution.x, &mut r).is_ok() {
            solution.final_cost = data.cost(&r);
            solution.residuals = r;
        }
        let mut r0 = vec![0.0; data.n_residuals()];
        if data.residuals(&z0, &mut r0).is_ok() {
            solution.initial_cost = data.cost(&r0);
        }
    }
    let x = data.expand(&solution.x);
    // Parameters on a bound are held there: the covariance is that of the others.
    let keep: Vec<usize> = (0..free.len())
        .filter(|&c| !at_bound(solution.x[c], lower[c], upper[c]))
        .collect();
    let basis = weighted.as_ref().unwrap_or(&solution);
    let kept: Vec<usize> = keep.iter().map(|&c| free[c]).collect();
    // The covariance from the residuals the Jacobian belongs to (weighted, if so).
    // (borrowed when unweighted: a copy is 24 bytes a probe pose)
    let rw: std::borrow::Cow<'_, [f64]> = match weights {
        Some(w) if weighted.is_none() => (basis.residuals.iter().zip(&w.w))
            .map(|(r, w)| r * w)
            .collect(),
        _ => std::borrow::Cow::Borrowed(&basis.residuals),
    };
    // With priors the MAP posterior at the noise the prior rows were weighed with; else the
    // residual variance of this fit.
    let sigma2 = match prior_noise
        .filter(|s| !priors.is_empty() && weighted.is_none() && s.is_finite() && *s > 0.0)
    {
        Some(s) => s * s,
        None => crate::normal::residual_variance(problem, kept.len(), &rw),
    };
    let (std, correlations, condition) = match &basis.gram {
        // a streamed solve: from J^T J (no dense Jacobian)
        Some(g) => crate::normal::uncertainty_of_gram_at(
            problem,
            &kept,
            &g.select_rows(&keep).select_columns(&keep),
            sigma2,
        ),
        None => {
            let jk = DMatrix::from_fn(basis.jacobian.nrows(), keep.len(), |r, c| {
                basis.jacobian[(r, keep[c])]
            });
            uncertainty_at(problem, &kept, &jk, sigma2)
        }
    };
    Ok(Outcome {
        solution,
        x0,
        x,
        std,
        correlations,
        condition,
        outliers,
        verdicts: run.ident.verdicts.clone(),
        free: free.to_vec(),
        weak: Vec::new(),
        priors: 0,
        warnings: Vec::new(),
        refusal: None,
        poor_fit: None,
        noise: weights.map(|w| w.noise.clone()).unwrap_or_default(),
        prior_scale: None,
        extension_marks: Vec::new(),
    })
}

/// Standard deviations sigma^2 (G^T G)^-1, the worst correlations, and the condition number
/// of the column-scaled Jacobian, from a solution over parameters `free` (its Jacobian has
/// one column per entry of `free`).
pub fn uncertainty(
    problem: &Problem,
    free: &[usize],
    sol: &Solution,
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    uncertainty_of(problem, free, &sol.jacobian, &sol.residuals)
}

/// [`uncertainty`] from a Jacobian `j` (one column per entry of `free`) and residuals `r`:
/// `sigma^2 = |r|^2 / (dof - n)` with `dof` the sum of [`kincal_plugin_sdk::Measurement::dof`]
/// (independent residuals) and `n` the estimated count; `(G^T G)^-1` from the SVD of the
/// column-scaled `G` (no squaring of its condition number).
pub fn uncertainty_of(
    problem: &Problem,
    free: &[usize],
    j: &DMatrix<f64>,
    r: &[f64],
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    let sigma2 = crate::normal::residual_variance(problem, free.len(), r);
    uncertainty_at(problem, free, j, sigma2)
}

/// [`uncertainty_of`] at a given residual variance `sigma2` (with priors: the noise the prior
/// rows were weighed with, so the covariance is the MAP posterior's).
pub fn uncertainty_at(
    problem: &Problem,
    free: &[usize],
    j: &DMatrix<f64>,
    sigma2: f64,
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    let np = problem.params.len();
    let mut std = vec![f64::NAN; np];
    let n = free.len();
    if n == 0 || j.ncols() != n || j.nrows() < n {
        return (std, Vec::new(), 1.0);
    }
    let scale = solver::column_norms(j);
    let js = DMatrix::from_fn(j.nrows(), n, |r, c| j[(r, c)] / scale[c]);
    let svd = js.svd(false, true);
    let sv = &svd.singular_values;
    let condition = sv.max() / sv.min();
    let Some(vt) = svd.v_t.filter(|_| sv.min() > 0.0 && condition.is_finite()) else {
        return (std, Vec::new(), condition);
    };
    // (Js^T Js)^-1 = V S^-2 V^T
    let inv = DMatrix::from_fn(n, n, |a, b| {
        (0..n)
            .map(|k| vt[(k, a)] * vt[(k, b)] / (sv[k] * sv[k]))
            .sum::<f64>()
    });
    let corr = crate::normal::stds_from_inverse(&mut std, free, &inv, &scale, sigma2);
    (std, corr, condition)
}

/// Verdict labels for reports.
pub fn status_label(
    run: &Run,
    verdicts: &[Verdict],
    i: usize,
    x: &[f64],
) -> (&'static str, String) {
    match &verdicts[i] {
        Verdict::Fixed => (
            "fixed",
            crate::identify::fixed_reason(&run.problem, i).into(),
        ),
        Verdict::Unidentifiable(r) => ("unidentifiable", r.clone()),
        Verdict::Weak(r) => ("weak", r.clone()),
        Verdict::Estimated => match run.problem.params.params[i].status {
            Status::Bounded(lo, hi) if at_bound(x[i], lo, hi) => {
                ("bounded-active", format!("at its bound [{lo}, {hi}]"))
            }
            _ => ("estimated", String::new()),
        },
    }
}

/// A probe-point problem from in-memory series of joint vectors (one measurement `points`),
/// with the model's current parameter values as start. For tests, benchmarks and embedding.
pub fn probe_problem(
    model: &KinematicModel,
    params: ParamSet,
    series: &[Vec<Vec<f64>>],
    pairwise: bool,
) -> Result<Problem, RunError> {
    let mut table = Table::default();
    let mut q = crate::data::JointRows::new(model.dof());
    for (i, s) in series.iter().enumerate() {
        for row in s {
            q.push(row);
            table.series.push(&format!("p{i}"));
            table.origin.push(&format!("series {i}"));
        }
    }
    table.rows = q.len();
    let cfg = serde_json::json!({"criterion": if pairwise { "pairwise" } else { "centroid" }});
    let measurement = kincal_probe_point::ProbePointFactory
        .create(&cfg, &table)
        .map_err(|e| RunError::Other(e.to_string()))?;
    let inst = Instance {
        name: "points".into(),
        type_name: "probe-point".into(),
        measurement,
        q,
        origin: table.origin.clone(),
        payload: None,
        own_start: 0,
        own_len: 0,
        res_start: 0,
    };
    Ok(Problem::new(model.clone(), params, vec![inst]))
}
