//! Bounded parameters (trust region with clarabel subproblems), robust losses and reported
//! uncertainty, on simulated truth resembling the seed paper's UR10e experiment
//! (`configs/sim/ur10e-paper.yaml`: 3 fixed points x 21 poses, 0.08 mm pointing noise).

use crate::common::{UR10E_DH, dh};
use kincal::calibrate::{self, FreeProblem, bounds_of, probe_problem};
use kincal::geometry::rigid_align;
use kincal::identify;
use kincal::ik::{self, Target};
use kincal::kinematics::KinematicModel;
use kincal::params::{ParamSet, Status};
use kincal::problem::Problem;
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal::solver::{LeastSquares, Solution, lm, robust, trust_region};
use nalgebra::{DMatrix, DVector, Vector3};
use std::cell::Cell;
use std::path::Path;

const PAPER_TRUTH: &str = include_str!("../configs/sim/ur10e-paper-identified.dh.yaml");
const TCP: [f64; 3] = [0.002, -0.003, 0.15];

fn spec(points: usize, poses: usize, spread_deg: f64, noise_mm: f64, seed: u64) -> Spec {
    serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [2, -3, 150]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: {spread_deg}\npointing_noise: {noise_mm}\nseed: {seed}\n"
    ))
    .unwrap()
}

/// A simulated paper-like experiment: nominal model, truth, recorded joint vectors, and the
/// start a user has (nominal robot with the pivot TCP).
struct Experiment {
    model: KinematicModel,
    truth: Vec<f64>,
    series: Vec<Vec<Vec<f64>>>,
}

fn experiment(seed: u64, noise_mm: f64) -> Experiment {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let mut truth = KinematicModel::from_dh(&dh(PAPER_TRUTH)).params.nominals();
    for c in 0..3 {
        truth[model.tool_params[c]] = TCP[c];
    }
    let (series, _) = generate_poses(
        &spec(3, 21, 60.0, noise_mm, seed),
        &model,
        &truth,
        &mut Rng::new(seed),
    )
    .unwrap();
    Experiment {
        model,
        truth,
        series,
    }
}

/// Nominal parameters with the pivot-calibration TCP (eqs. 12-16) of `series`.
fn pivot_start(model: &KinematicModel, series: &[Vec<Vec<f64>>]) -> Vec<f64> {
    let mut p0 = model.params.nominals();
    for c in 0..3 {
        p0[model.tool_params[c]] = 0.0;
    }
    let prep = model.prepare(&p0);
    let flange: Vec<Vec<_>> = series
        .iter()
        .map(|s| {
            s.iter()
                .map(|q| {
                    let p = prep.pose(q);
                    (p.rotation, p.position)
                })
                .collect()
        })
        .collect();
    let tcp = kincal::pivot::pivot_calibration(&flange).unwrap().tcp;
    let mut start = model.params.nominals();
    for c in 0..3 {
        start[model.tool_params[c]] = tcp[c];
    }
    start
}

fn params_with(model: &KinematicModel, values: &[f64]) -> ParamSet {
    let mut ps = model.params.clone();
    for (p, v) in ps.params.iter_mut().zip(values) {
        p.value = *v;
        p.nominal = *v;
    }
    ps
}

fn index(model: &KinematicModel, name: &str) -> usize {
    model
        .params
        .index(name)
        .unwrap_or_else(|| panic!("no parameter {name}"))
}

/// The problem and its identifiable set, with `bounds` (name, lo, hi) applied as statuses.
fn problem_of(
    model: &KinematicModel,
    start: &[f64],
    series: &[Vec<Vec<f64>>],
    bounds: &[(&str, f64, f64)],
) -> (Problem, Vec<usize>) {
    let mut ps = params_with(model, start);
    for &(name, lo, hi) in bounds {
        ps.params[index(model, name)].status = Status::Bounded(lo, hi);
    }
    let problem = probe_problem(model, ps, series, false).unwrap();
    let id = identify::analyse(&problem, &identify::Options::default()).unwrap();
    (problem, id.free)
}

/// Tight settings: iterate to roundoff.
fn tight() -> lm::Settings {
    lm::Settings {
        delta: 0.0,
        x_tol: 1e-15,
        max_iterations: 300,
        ..Default::default()
    }
}

fn max_rel_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-300))
        .fold(0.0, f64::max)
}

#[test]
fn trust_region_without_active_bounds_equals_lm_on_the_paper_like_ur10e_problem() {
    let e = experiment(2023, 0.08);
    let start = pivot_start(&e.model, &e.series);
    let (problem, free) = problem_of(&e.model, &start, &e.series, &[]);
    assert_eq!(free.len(), 18);
    let fp = FreeProblem {
        problem: &problem,
        free: &free,
        base: start.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| start[i]).collect();
    let a = lm::solve(&fp, &z0, &tight(), |_| {});
    let inf = vec![f64::INFINITY; free.len()];
    let ninf = vec![f64::NEG_INFINITY; free.len()];
    let b = trust_region::solve(
        &fp,
        &z0,
        &ninf,
        &inf,
        &trust_region::Settings::from(&tight()),
        |_| {},
    );
    assert!(
        a.status.is_converged() && b.status.is_converged(),
        "{:?} {:?}",
        a.status,
        b.status
    );
    let dj = ((a.final_cost - b.final_cost) / a.final_cost).abs();
    let dx = max_rel_diff(&a.x, &b.x);
    eprintln!(
        "LM {} iterations, TR {} iterations; J {:.6} mm^2 (from {:.3}); relative differences J {dj:.2e}, parameters {dx:.2e}",
        a.iterations,
        b.iterations,
        a.final_cost * 1e6,
        a.initial_cost * 1e6
    );
    for (name, sol) in [("LM", &a), ("TR", &b)] {
        let (g, rn) = scaled_gradient(&fp, &sol.x);
        eprintln!(
            "{name}: {:?}, max scaled gradient / |r| = {:.2e}",
            sol.status,
            g.iter().fold(0.0f64, |m, v| m.max(v.abs())) / rn
        );
    }
    assert!(a.initial_cost > 10.0 * a.final_cost);
    assert!(dj < 1e-9, "J: LM {} vs TR {}", a.final_cost, b.final_cost);
    assert!(
        dx < 1e-9,
        "parameters differ by {dx:e} relative:\n{:?}\n{:?}",
        a.x,
        b.x
    );
}

/// A problem that panics if it is ever evaluated outside the bounds.
struct Guard<'a> {
    inner: &'a dyn LeastSquares,
    lower: &'a [f64],
    upper: &'a [f64],
    calls: Cell<usize>,
}

impl Guard<'_> {
    fn check(&self, x: &[f64]) {
        self.calls.set(self.calls.get() + 1);
        for (i, v) in x.iter().enumerate() {
            assert!(
                *v >= self.lower[i] && *v <= self.upper[i],
                "evaluation {}: x[{i}] = {v:e} outside [{:e}, {:e}]",
                self.calls.get(),
                self.lower[i],
                self.upper[i]
            );
        }
    }
}

impl LeastSquares for Guard<'_> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), kincal::solver::EvalError> {
        self.check(x);
        self.inner.residuals(x, r)
    }
    fn jacobian(
        &self,
        x: &[f64],
        r: &mut [f64],
        j: &mut DMatrix<f64>,
    ) -> Result<(), kincal::solver::EvalError> {
        self.check(x);
        self.inner.jacobian(x, r, j)
    }
    fn cost(&self, r: &[f64]) -> f64 {
        self.inner.cost(r)
    }
}

/// Scaled gradient `D^-1 G^T r` (half the gradient of J = |r|^2 in scaled variables) and
/// `|r|` at `z`.
fn scaled_gradient(p: &dyn LeastSquares, z: &[f64]) -> (Vec<f64>, f64) {
    let mut r = vec![0.0; p.n_residuals()];
    let mut j = DMatrix::zeros(p.n_residuals(), p.n_params());
    p.jacobian(z, &mut r, &mut j).unwrap();
    let g = j.tr_mul(&DVector::from_column_slice(&r));
    let d = kincal::solver::column_norms(&j);
    (
        (0..z.len()).map(|i| g[i] / d[i]).collect(),
        DVector::from_column_slice(&r).norm(),
    )
}

/// KKT conditions of `min J` s.t. `lower <= z <= upper` at `z`: the scaled gradient of every
/// parameter off its bounds is ~0 (below `1e-9 |r|`), and at an active bound it points
/// outward (at the upper bound J decreases upward: gradient < 0; at the lower: > 0) and is
/// not negligible (the bound binds). Returns the active indices.
fn assert_kkt(p: &dyn LeastSquares, z: &[f64], lower: &[f64], upper: &[f64]) -> Vec<usize> {
    let (g, rn) = scaled_gradient(p, z);
    let mut active = Vec::new();
    for i in 0..z.len() {
        if z[i] == upper[i] {
            assert!(
                g[i] < -1e-6 * rn,
                "parameter {i} on its upper bound with gradient {:e} (|r| {rn:e})",
                g[i]
            );
            active.push(i);
        } else if z[i] == lower[i] {
            assert!(
                g[i] > 1e-6 * rn,
                "parameter {i} on its lower bound with gradient {:e} (|r| {rn:e})",
                g[i]
            );
            active.push(i);
        } else {
            assert!(
                g[i].abs() < 1e-9 * rn,
                "parameter {i} free with scaled gradient {:e} (|r| {rn:e})",
                g[i]
            );
        }
    }
    active
}

/// LM, then pure Gauss-Newton steps (least squares by SVD, no cost test: J is at its roundoff
/// floor there) keeping the iterate of smallest gradient: a reference converged to roundoff.
fn lm_to_roundoff(p: &dyn LeastSquares, z0: &[f64]) -> Solution {
    let gmax = |z: &[f64]| {
        let (g, rn) = scaled_gradient(p, z);
        g.iter().fold(0.0f64, |m, v| m.max(v.abs())) / rn
    };
    let mut sol = lm::solve(p, z0, &tight(), |_| {});
    let mut z = sol.x.clone();
    let (mut r, mut j) = (
        vec![0.0; p.n_residuals()],
        DMatrix::zeros(p.n_residuals(), p.n_params()),
    );
    for _ in 0..5 {
        p.jacobian(&z, &mut r, &mut j).unwrap();
        let d = kincal::solver::column_norms(&j);
        let js = DMatrix::from_fn(j.nrows(), j.ncols(), |a, b| j[(a, b)] / d[b]);
        let dz = js
            .svd(true, true)
            .solve(&(-DVector::from_column_slice(&r)), 0.0)
            .unwrap();
        z = z
            .iter()
            .enumerate()
            .map(|(i, v)| v + dz[i] / d[i])
            .collect();
        if gmax(&z) < gmax(&sol.x) {
            sol.x = z.clone();
            p.residuals(&z, &mut r).unwrap();
            sol.final_cost = p.cost(&r);
        }
    }
    sol
}

/// Solve the paper-like problem with `bounds` (name, lo, hi) by the trust region, checking
/// every evaluation against the bounds; then check the KKT conditions, that exactly
/// `expect_active` end on a bound (exactly), and that the rest is the LM optimum with the
/// active ones fixed at their bounds.
fn bounded_case(bounds: &[(&str, f64, f64)], expect_active: &[&str]) {
    let e = experiment(2023, 0.08);
    let start = pivot_start(&e.model, &e.series);
    let (problem, free) = problem_of(&e.model, &start, &e.series, bounds);
    let (lower, upper) = bounds_of(&problem.params, &free);
    let fp = FreeProblem {
        problem: &problem,
        free: &free,
        base: start.clone(),
    };
    let guard = Guard {
        inner: &fp,
        lower: &lower,
        upper: &upper,
        calls: Cell::new(0),
    };
    let z0: Vec<f64> = free.iter().map(|&i| start[i]).collect();
    let sol = trust_region::solve(
        &guard,
        &z0,
        &lower,
        &upper,
        &trust_region::Settings::from(&tight()),
        |_| {},
    );
    assert!(sol.status.is_converged(), "{:?}", sol.status);
    let x = fp.expand(&sol.x);
    let name = |c: usize| e.model.params.params[free[c]].name.clone();
    let active: Vec<String> = assert_kkt(&fp, &sol.x, &lower, &upper)
        .into_iter()
        .map(name)
        .collect();
    eprintln!(
        "{} iterations, {} evaluations, all within bounds; active {active:?}",
        sol.iterations,
        guard.calls.get()
    );
    for &(n, lo, hi) in bounds {
        let i = index(&e.model, n);
        eprintln!(
            "  {n}: estimate {:.6} mm in [{:.1}, {:.1}], truth {:.4} mm",
            x[i] * 1e3,
            lo * 1e3,
            hi * 1e3,
            e.truth[i] * 1e3
        );
    }
    assert_eq!(active, expect_active);
    // Independent check: the optimum with the active parameters fixed on their bounds.
    let mut held = start.clone();
    for n in expect_active {
        held[index(&e.model, n)] = x[index(&e.model, n)];
    }
    let rest: Vec<usize> = free
        .iter()
        .copied()
        .filter(|&i| !expect_active.contains(&e.model.params.params[i].name.as_str()))
        .collect();
    let fr = FreeProblem {
        problem: &problem,
        free: &rest,
        base: held.clone(),
    };
    let lm_rest = lm_to_roundoff(&fr, &rest.iter().map(|&i| held[i]).collect::<Vec<_>>());
    let xr = fr.expand(&lm_rest.x);
    let dx = max_rel_diff(&x, &xr);
    let dj = ((lm_rest.final_cost - sol.final_cost) / lm_rest.final_cost).abs();
    eprintln!(
        "  vs LM + Gauss-Newton with the active bounds as fixed values: relative differences J {dj:.2e}, parameters {dx:.2e}"
    );
    assert!(dj < 1e-9 && dx < 1e-9, "J {dj:e}, parameters {dx:e}");
}

#[test]
fn a_truth_outside_its_bound_is_estimated_exactly_on_it_and_the_rest_is_the_constrained_optimum() {
    // elbow_joint.a: nominal -571.5 mm, truth -571.3064 mm: outside [-571.6, -571.4];
    // wrist_2_joint.d: nominal 119.8 mm, truth 120.2671 mm, bounds [114.8, 124.8] inactive.
    let e = experiment(2023, 0.08);
    assert!(e.truth[index(&e.model, "elbow_joint.a")] > -0.5714);
    bounded_case(
        &[
            ("elbow_joint.a", -0.5716, -0.5714),
            ("wrist_2_joint.d", 0.1148, 0.1248),
        ],
        &["elbow_joint.a"],
    );
    // The unbounded optimum lies beyond the bound (the bound changes the answer).
    let start = pivot_start(&e.model, &e.series);
    let (p_un, free_un) = problem_of(&e.model, &start, &e.series, &[]);
    let fu = FreeProblem {
        problem: &p_un,
        free: &free_un,
        base: start.clone(),
    };
    let un = lm::solve(
        &fu,
        &free_un.iter().map(|&i| start[i]).collect::<Vec<_>>(),
        &tight(),
        |_| {},
    );
    let a = fu.expand(&un.x)[index(&e.model, "elbow_joint.a")];
    eprintln!("unbounded elbow_joint.a = {:.6} mm", a * 1e3);
    assert!(a > -0.5714 + 1e-5, "unbounded a = {a}");
}

#[test]
fn two_bounds_become_active_together_with_the_kkt_conditions_met() {
    // Holding elbow_joint.a on -571.4 mm pushes the weakly determined wrist_2_joint.d
    // (std ~4 mm) down onto 118.8 mm.
    bounded_case(
        &[
            ("elbow_joint.a", -0.5716, -0.5714),
            ("wrist_2_joint.d", 0.1188, 0.1208),
        ],
        &["elbow_joint.a", "wrist_2_joint.d"],
    );
}

/// Files of a config-driven run: the nominal DH table, the data CSV and a config.
fn write_run(
    dir: &Path,
    model: &KinematicModel,
    series: &[Vec<Vec<f64>>],
    extra: &str,
) -> std::path::PathBuf {
    std::fs::write(dir.join("ur10e.dh.yaml"), UR10E_DH).unwrap();
    let mut csv = format!("series,{}\n", model.joint_names.join(","));
    for (i, s) in series.iter().enumerate() {
        for q in s {
            csv.push_str(&format!(
                "p{i},{}\n",
                q.iter()
                    .map(|v| format!("{v:e}"))
                    .collect::<Vec<_>>()
                    .join(",")
            ));
        }
    }
    std::fs::write(dir.join("data.csv"), csv).unwrap();
    let cfg = format!(
        "robot: {{dh: ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n{extra}"
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

#[test]
fn the_report_marks_the_bound_active_with_std_correlations_and_condition() {
    let e = experiment(2023, 0.08);
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &e.model,
        &e.series,
        "parameters:\n  - {match: \"*\", status: identify}\n  - {match: elbow_joint.a, bounds: [-0.1, 0.1], relative: true}\nsolver: {delta: 0, max_iterations: 300}\n",
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert!(calibrate::uses_trust_region(&run));
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let rep = kincal::report::build(&run, &out);
    let row = |n: &str| rep.parameters.iter().find(|p| p.name == n).unwrap();
    let a = row("elbow_joint.a");
    assert_eq!(a.status, "bounded-active");
    assert_eq!(a.estimate, -0.5715 + 1e-4);
    assert!(a.std.is_none(), "a parameter held on its bound has no std");
    let est: Vec<_> = rep
        .parameters
        .iter()
        .filter(|p| p.status == "estimated")
        .collect();
    // 17 structurally identifiable besides the bound; the weakly determined ones (the wrist-2
    // pair of this experiment) are held and say why.
    let weak: Vec<_> = rep
        .parameters
        .iter()
        .filter(|p| p.status == "weak")
        .collect();
    assert_eq!(est.len() + weak.len(), 17, "{weak:?}");
    assert!(weak.len() <= 3, "{weak:?}");
    assert!(
        weak.iter()
            .all(|p| p.name.starts_with("wrist_2_joint.")
                && p.reason.contains("determines it only to")),
        "{weak:?}"
    );
    assert!(
        est.iter()
            .all(|p| p.std.is_some_and(|s| s > 0.0 && s < 0.1)),
        "{est:?}"
    );
    assert!(!rep.correlations.is_empty() && rep.correlations[0].2.abs() <= 1.0);
    assert!(rep.condition_number.is_finite() && rep.condition_number > 1.0);
    let json: serde_json::Value = serde_json::to_value(&rep).unwrap();
    assert_eq!(
        json["solver"], "trust-region",
        "a bounded parameter switches the solver"
    );
    assert!(
        json["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["status"] == "bounded-active")
    );
    // The KKT conditions again, on the run's own problem (over the parameters estimated).
    let (lower, upper) = bounds_of(&run.problem.params, &out.free);
    let fp = FreeProblem {
        problem: &run.problem,
        free: &out.free,
        base: out.x0.clone(),
    };
    assert_eq!(assert_kkt(&fp, &out.solution.x, &lower, &upper).len(), 1);
}

/// Joint vectors with `count` poses corrupted: the probe tip off the fixed point by 2-5 mm in
/// a random direction (IK on the true robot). Returns the series and the corrupted rows
/// (row index in data order).
fn corrupt(e: &Experiment, count: usize, rng: &mut Rng) -> (Vec<Vec<Vec<f64>>>, Vec<usize>) {
    let prep = e.model.prepare(&e.truth);
    let mut series = e.series.clone();
    let m = series[0].len();
    let total = series.len() * m;
    let mut rows = Vec::new();
    while rows.len() < count {
        let r = (rng.uniform() * total as f64) as usize;
        if rows.contains(&r) {
            continue;
        }
        let (s, j) = (r / m, r % m);
        let q = &series[s][j];
        let pose = prep.pose(q);
        let off = rng.unit() * rng.range(2e-3, 5e-3);
        let t = Target {
            position: pose.position + off,
            rotation: pose.rotation,
            axis_only: false,
        };
        let Ok(qc) = ik::solve(&prep, &e.model.limits, &t, q) else {
            continue;
        };
        series[s][j] = qc;
        rows.push(r);
    }
    rows.sort();
    (series, rows)
}

/// Prediction RMS (m) on new poses near the calibration poses, after rigid alignment of the
/// predicted points onto the true ones.
fn prediction_rms(e: &Experiment, est: &[f64], seed: u64) -> f64 {
    let (fresh, _) = generate_poses(
        &spec(3, 10, 60.0, 0.0, seed),
        &e.model,
        &e.truth,
        &mut Rng::new(seed),
    )
    .unwrap();
    let (pe, pt) = (e.model.prepare(est), e.model.prepare(&e.truth));
    let qs: Vec<&Vec<f64>> = fresh.iter().flatten().collect();
    let a: Vec<Vector3<f64>> = qs.iter().map(|q| pe.pose(q).position).collect();
    let b: Vec<Vector3<f64>> = qs.iter().map(|q| pt.pose(q).position).collect();
    rigid_align(&a, &b).unwrap().rms
}

/// Fit the series: plain LM, or IRLS with `loss`; returns the full estimate and the flagged
/// rows.
fn fit(
    e: &Experiment,
    series: &[Vec<Vec<f64>>],
    loss: Option<robust::Loss>,
) -> (Vec<f64>, Vec<usize>) {
    let start = pivot_start(&e.model, series);
    let (problem, free) = problem_of(&e.model, &start, series, &[]);
    let fp = FreeProblem {
        problem: &problem,
        free: &free,
        base: start.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| start[i]).collect();
    let s = lm::Settings::default();
    match loss {
        None => {
            let sol = lm::solve(&fp, &z0, &s, |_| {});
            assert!(sol.status.is_converged(), "{:?}", sol.status);
            (fp.expand(&sol.x), Vec::new())
        }
        Some(loss) => {
            let layout = kincal::outliers::layout(&problem, &start);
            assert!(
                layout.iter().all(|g| g.centred && g.stride == 3),
                "probe-point centroid series are centred point groups"
            );
            let rob = robust::solve(
                &fp,
                &layout,
                &loss,
                &z0,
                &robust::IrlsSettings::default(),
                |p, z| lm::solve(p, z, &s, |_| {}),
            );
            assert!(
                rob.solution.status.is_converged(),
                "{:?}",
                rob.solution.status
            );
            let flagged = kincal::outliers::flagged(&problem, &start, &rob, &[]);
            (
                fp.expand(&rob.solution.x),
                flagged.iter().filter_map(|o| o.row).collect(),
            )
        }
    }
}

/// The prediction error of a single experiment is itself a random variable (removing or
/// down-weighting 6 of 63 poses changes the estimate by about its own standard error), so the
/// comparison is over 8 paper-like experiments: the RMS over experiments of the prediction
/// RMS, robust fit of the corrupted data vs plain fit of the clean data.
#[test]
fn a_robust_loss_keeps_the_prediction_of_clean_data_with_10_percent_gross_outliers_and_flags_them()
{
    let losses = [
        robust::Loss::parse("cauchy", Some(0.5e-3)).unwrap(),
        robust::Loss::parse("huber", Some(0.25e-3)).unwrap(),
    ];
    // Per experiment: prediction RMS (m) of clean, plain-on-corrupted, cauchy, huber.
    let mut all: Vec<[f64; 4]> = Vec::new();
    for seed in 31..39 {
        let e = experiment(seed, 0.08);
        let (bad, rows) = corrupt(&e, 6, &mut Rng::new(seed + 1000));
        let mut rms = [
            prediction_rms(&e, &fit(&e, &e.series, None).0, seed + 100),
            prediction_rms(&e, &fit(&e, &bad, None).0, seed + 100),
            0.0,
            0.0,
        ];
        for (k, loss) in losses.iter().enumerate() {
            let (x, flagged) = fit(&e, &bad, Some(*loss));
            assert_eq!(
                flagged,
                rows,
                "seed {seed}, {}: the corrupted rows and only they are flagged",
                loss.as_str()
            );
            rms[2 + k] = prediction_rms(&e, &x, seed + 100);
        }
        eprintln!(
            "seed {seed}: prediction RMS (mm) clean {:.4}, corrupted: plain {:.4}, cauchy {:.4}, huber {:.4}",
            rms[0] * 1e3,
            rms[1] * 1e3,
            rms[2] * 1e3,
            rms[3] * 1e3
        );
        all.push(rms);
    }
    // Geometric mean over experiments of the ratio to the clean fit (each experiment counts
    // the same), and the RMS over experiments (dominated by the worst-conditioned one).
    let gm =
        |k: usize| (all.iter().map(|v| (v[k] / v[0]).ln()).sum::<f64>() / all.len() as f64).exp();
    let rms_of =
        |k: usize| (all.iter().map(|v| v[k] * v[k]).sum::<f64>() / all.len() as f64).sqrt();
    for (k, n) in [(1, "plain"), (2, "cauchy"), (3, "huber")] {
        eprintln!(
            "{n}: geometric mean of the ratio to clean {:.3}x; RMS over experiments {:.4} mm vs clean {:.4} mm ({:.3}x)",
            gm(k),
            rms_of(k) * 1e3,
            rms_of(0) * 1e3,
            rms_of(k) / rms_of(0)
        );
    }
    assert!(
        gm(1) > 3.0,
        "the outliers must matter without a robust loss"
    );
    assert!(gm(2) <= 1.3 && rms_of(2) <= 1.3 * rms_of(0), "cauchy");
    // Huber keeps a bounded but non-zero pull of every outlier: far better than plain least
    // squares, not as good as Cauchy.
    assert!(gm(3) < 0.3 * gm(1), "huber");
}

#[test]
fn a_robust_run_from_a_config_reports_the_corrupted_rows_with_their_file_lines() {
    let e = experiment(31, 0.08);
    let (bad, rows) = corrupt(&e, 6, &mut Rng::new(1031));
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &e.model,
        &bad,
        "solver: {loss: cauchy, loss_scale: 0.5}\n",
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert_eq!(
        run.loss.map(|l| l.scale),
        Some(0.5e-3),
        "loss_scale in the config's length unit"
    );
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let rep = kincal::report::build(&run, &out);
    let flagged: Vec<usize> = rep.outliers.iter().filter_map(|o| o.row).collect();
    assert_eq!(flagged, rows);
    for o in &rep.outliers {
        // data.csv line = row + 2 (header on line 1)
        let line = o.row.unwrap() + 2;
        assert!(
            o.origin
                .as_deref()
                .is_some_and(|s| s.ends_with(&format!("data.csv:{line}"))),
            "{o:?}"
        );
        assert!(
            o.distance > 1.5e-3 && o.weight < 0.2 && o.measurement == "points",
            "{o:?}"
        );
    }
    let json = serde_json::to_value(&rep).unwrap();
    assert_eq!(json["robust"]["loss"], "cauchy");
    assert_eq!(json["outliers"].as_array().unwrap().len(), 6);
    assert!(
        kincal::report::markdown(&rep).contains(
            "## Outliers (robust loss `cauchy`, scale 0.5000 mm; points with weight < 0.5)"
        )
    );
    // The plain criterion J is reported (not the weighted one): the 6 outliers (2-5 mm,
    // 21 m |e|^2 each in the centroid form) dominate it, far above the ~2e-5 m^2 of the inliers.
    assert!(
        out.solution.final_cost > 5e-4,
        "J {}",
        out.solution.final_cost
    );
    // With a bound as well: the trust region inside the IRLS, the same rows flagged.
    let cfg = write_run(
        dir.path(),
        &e.model,
        &bad,
        "parameters:\n  - {match: elbow_joint.a, bounds: [-0.1, 0.1], relative: true}\nsolver: {loss: cauchy, loss_scale: 0.5}\n",
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let rep = kincal::report::build(&run, &out);
    assert_eq!(rep.solver, "trust-region");
    assert_eq!(
        rep.outliers
            .iter()
            .filter_map(|o| o.row)
            .collect::<Vec<_>>(),
        rows
    );
    let a = rep
        .parameters
        .iter()
        .find(|p| p.name == "elbow_joint.a")
        .unwrap();
    assert!(a.estimate >= -0.5716 && a.estimate <= -0.5714, "{a:?}");
}

#[test]
fn at_bound_is_relative_and_ignores_infinite_sides() {
    let inf = f64::INFINITY;
    assert!(calibrate::at_bound(0.0, 0.0, inf) && !calibrate::at_bound(1e-300, 0.0, inf));
    assert!(
        calibrate::at_bound(-0.5714 - 1e-13, -0.5716, -0.5714)
            && !calibrate::at_bound(-0.5714 - 1e-11, -0.5716, -0.5714)
    );
    assert!(
        !calibrate::at_bound(1.0, -inf, inf)
            && !calibrate::at_bound(5.0, 0.0, inf)
            && calibrate::at_bound(2.0, -inf, 2.0)
    );
}

#[test]
fn solver_config_keys_are_validated_with_the_key_named() {
    let e = experiment(31, 0.0);
    let dir = tempfile::tempdir().unwrap();
    for (extra, want) in [
        (
            "solver: {loss: tukey, loss_scale: 0.5}\n",
            "solver.loss: unknown loss `tukey`",
        ),
        ("solver: {loss: huber}\n", "solver.loss_scale: is required"),
        (
            "solver: {loss_scale: 0.5}\n",
            "solver.loss_scale: needs `solver.loss`",
        ),
        (
            "solver: {loss: huber, loss_scale: 0}\n",
            "solver.loss_scale: must be a positive length",
        ),
        ("solver: {los: huber}\n", "unknown field `los`"),
    ] {
        let cfg = write_run(dir.path(), &e.model, &e.series, extra);
        let err = calibrate::prepare(&cfg, None)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains(want) && err.contains("run.yaml"),
            "{extra}: {err}"
        );
    }
}

/// Re-draw the pointing noise of noise-free joint vectors: each pose's tool tip moved by
/// N(0, sigma) per axis, orientation kept (IK on the true robot from the noise-free pose).
fn redraw(
    e: &Experiment,
    clean: &[Vec<Vec<f64>>],
    sigma: f64,
    rng: &mut Rng,
) -> Vec<Vec<Vec<f64>>> {
    let prep = e.model.prepare(&e.truth);
    clean
        .iter()
        .map(|s| {
            s.iter()
                .map(|q| {
                    let pose = prep.pose(q);
                    let off = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
                    let t = Target {
                        position: pose.position + off,
                        rotation: pose.rotation,
                        axis_only: false,
                    };
                    ik::solve(&prep, &e.model.limits, &t, q).expect("IK from a pose 0.1 mm away")
                })
                .collect()
        })
        .collect()
}

/// Reported std (mean over draws) and the scatter of the estimates over `draws` noise draws
/// on the same poses, per identified parameter: (name, reported, scatter).
fn std_vs_scatter(draws: usize, seed: u64) -> Vec<(String, f64, f64)> {
    let e = experiment(seed, 0.0);
    let start = pivot_start(&e.model, &e.series);
    let (p_ref, free) = problem_of(&e.model, &start, &e.series, &[]);
    assert_eq!(free.len(), 18);
    // The noise-free optimum (the truth up to the gauges): start of every draw.
    let fr = FreeProblem {
        problem: &p_ref,
        free: &free,
        base: start.clone(),
    };
    let z_ref = lm::solve(
        &fr,
        &free.iter().map(|&i| start[i]).collect::<Vec<_>>(),
        &lm::Settings::default(),
        |_| {},
    )
    .x;
    let mut rng = Rng::new(seed + 7);
    let mut est: Vec<Vec<f64>> = Vec::new();
    let mut reported = vec![0.0; free.len()];
    for _ in 0..draws {
        let series = redraw(&e, &e.series, 0.08e-3, &mut rng);
        let problem =
            probe_problem(&e.model, params_with(&e.model, &start), &series, false).unwrap();
        let fp = FreeProblem {
            problem: &problem,
            free: &free,
            base: start.clone(),
        };
        let sol: Solution = lm::solve(&fp, &z_ref, &lm::Settings::default(), |_| {});
        assert!(sol.status.is_converged(), "{:?}", sol.status);
        let (std, _, _) = calibrate::uncertainty(&problem, &free, &sol);
        for (c, &i) in free.iter().enumerate() {
            reported[c] += std[i] / draws as f64;
        }
        est.push(sol.x);
    }
    (0..free.len())
        .map(|c| {
            let mean = est.iter().map(|z| z[c]).sum::<f64>() / draws as f64;
            let var = est.iter().map(|z| (z[c] - mean).powi(2)).sum::<f64>() / (draws - 1) as f64;
            (
                e.model.params.params[free[c]].name.clone(),
                reported[c],
                var.sqrt(),
            )
        })
        .collect()
}

fn check_std(rows: &[(String, f64, f64)], tol: f64) {
    let mut worst: f64 = 0.0;
    for (name, rep, sc) in rows {
        let ratio = rep / sc;
        eprintln!("{name:>24}: reported {rep:.3e}, scatter {sc:.3e}, ratio {ratio:.3}");
        worst = worst.max((ratio - 1.0).abs());
    }
    eprintln!("worst |reported / scatter - 1| = {worst:.3}");
    assert!(
        worst <= tol,
        "reported std off the scatter by {:.1}%",
        worst * 100.0
    );
}

#[test]
fn reported_std_matches_the_scatter_of_200_noise_draws() {
    check_std(&std_vs_scatter(200, 5), 0.2);
}
