//! The whole fixed-point calibration (identifiability + LM solve) of a UR10e: 3 points x 21
//! poses (the seed paper's size) and 7 points x 200 poses; the same problem solved with a
//! central finite-difference Jacobian is the in-run baseline.

use criterion::{Criterion, criterion_group, criterion_main};
use kincal::calibrate::{FreeProblem, probe_problem};
use kincal::identify;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::problem::Problem;
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal::solver::{LeastSquares, lm};
use nalgebra::DMatrix;
use std::hint::black_box;
use std::path::Path;

/// A problem whose Jacobian is taken by central differences of the residuals.
struct FiniteDifference<'a>(FreeProblem<'a>);

impl LeastSquares for FiniteDifference<'_> {
    fn n_params(&self) -> usize {
        self.0.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.0.n_residuals()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), kincal::solver::EvalError> {
        self.0.residuals(x, r)
    }
    fn jacobian(
        &self,
        x: &[f64],
        r: &mut [f64],
        j: &mut DMatrix<f64>,
    ) -> Result<(), kincal::solver::EvalError> {
        self.0.residuals(x, r)?;
        let m = r.len();
        let (mut a, mut b) = (vec![0.0; m], vec![0.0; m]);
        let mut xp = x.to_vec();
        for k in 0..x.len() {
            let h = 1e-7 * (1.0 + x[k].abs());
            xp[k] = x[k] + h;
            self.0.residuals(&xp, &mut a)?;
            xp[k] = x[k] - h;
            self.0.residuals(&xp, &mut b)?;
            xp[k] = x[k];
            for i in 0..m {
                j[(i, k)] = (a[i] - b[i]) / (2.0 * h);
            }
        }
        Ok(())
    }
    fn cost(&self, r: &[f64]) -> f64 {
        self.0.cost(r)
    }
}

fn setup(points: usize, poses: usize) -> (KinematicModel, Vec<f64>, Vec<Vec<Vec<f64>>>) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model =
        KinematicModel::from_dh(&DhModel::load(&root.join("robots/ur10e.dh.yaml")).expect("ur10e"));
    let truth_model = KinematicModel::from_dh(
        &DhModel::load(&root.join("configs/sim/ur10e-paper-identified.dh.yaml")).expect("truth"),
    );
    let mut truth = truth_model.params.nominals();
    let mut start = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
        start[model.tool_params[c]] = if c == 2 { 0.149 } else { 0.0 };
    }
    let spec: Spec = serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [2, -3, 150]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: 60\npointing_noise: 0.08\nseed: 9\n"
    ))
    .expect("spec");
    let (series, _) = generate_poses(&spec, &model, &truth, &mut Rng::new(9)).expect("poses");
    (model, start, series)
}

/// The identifiability of `problem`, its start values and the start of the estimated ones.
fn identified(problem: &Problem) -> (identify::Identifiability, Vec<f64>, Vec<f64>) {
    let id = identify::analyse(problem, &identify::Options::default()).expect("identifiability");
    let x0 = problem.params.values();
    let z0: Vec<f64> = id.free.iter().map(|&i| x0[i]).collect();
    (id, x0, z0)
}

fn calibrate(problem: &Problem, fd: bool) -> f64 {
    let (id, x0, z0) = identified(problem);
    let fp = FreeProblem {
        problem,
        free: &id.free,
        base: x0.clone(),
    };
    let s = lm::Settings::default();
    if fd {
        lm::solve(&FiniteDifference(fp), &z0, &s, |_| {}).final_cost
    } else {
        lm::solve(&fp, &z0, &s, |_| {}).final_cost
    }
}

/// Identify, solve, then the numerical identifiability (weak parameters, `kincal::weak`):
/// residual variance of the fit, normal matrix at the start, greedy selection. With `refit`,
/// also the fit without the weak parameters (what `calibrate::solve` does when some are weak).
fn calibrate_with_weak(problem: &Problem, refit: bool) -> f64 {
    let (id, x0, z0) = identified(problem);
    let fp = FreeProblem {
        problem,
        free: &id.free,
        base: x0.clone(),
    };
    let s = lm::Settings::default();
    let sol = lm::solve(&fp, &z0, &s, |_| {});
    let dof: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    let sigma2 = sol.residuals.iter().map(|r| r * r).sum::<f64>() / (dof - id.free.len()) as f64;
    let mut r = vec![0.0; fp.n_residuals()];
    let mut j = DMatrix::zeros(fp.n_residuals(), id.free.len());
    fp.jacobian(&z0, &mut r, &mut j).expect("jacobian");
    let jtj = j.tr_mul(&j);
    let nk = problem.n_kin();
    let (jp, pts) = problem.point_jacobian(&x0[..nk]);
    let rows = pts.len() as f64;
    let lever: Vec<f64> = (0..nk)
        .map(|k| (jp.column(k).norm_squared() / rows).sqrt())
        .collect();
    let weak = kincal::weak::select(&jtj, &id.free, sigma2, |i| (i < nk).then(|| lever[i]), 1e-3);
    if !refit || weak.is_empty() {
        return sol.final_cost + weak.len() as f64;
    }
    let free: Vec<usize> = id
        .free
        .iter()
        .copied()
        .filter(|i| !weak.iter().any(|w| w.index == *i))
        .collect();
    let fp2 = FreeProblem {
        problem,
        free: &free,
        base: x0.clone(),
    };
    let z2: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
    lm::solve(&fp2, &z2, &s, |_| {}).final_cost
}

/// Identify and solve with a prior row on every estimated parameter (MAP, as the default
/// tolerance model of the `full` error model does): the cost of priors against `calibrate`.
fn calibrate_with_priors(problem: &Problem) -> f64 {
    let (id, x0, z0) = identified(problem);
    let fp = FreeProblem {
        problem,
        free: &id.free,
        base: x0.clone(),
    };
    let pri = kincal::calibrate::Priored {
        inner: &fp,
        priors: (0..z0.len()).map(|c| (c, z0[c], 0.1)).collect(),
    };
    lm::solve(&pri, &z0, &lm::Settings::default(), |_| {}).final_cost
}

fn bench(c: &mut Criterion) {
    for (name, points, poses) in [("ur10e_3x21", 3, 21), ("ur10e_7x200", 7, 200)] {
        let (model, start, series) = setup(points, poses);
        let mut params = model.params.clone();
        for (p, v) in params.params.iter_mut().zip(&start) {
            p.value = *v;
        }
        let problem = probe_problem(&model, params, &series, false).expect("problem");
        let mut g = c.benchmark_group(name);
        g.sample_size(if poses > 100 { 20 } else { 100 });
        g.bench_function("identify_and_solve_analytic", |b| {
            b.iter(|| black_box(calibrate(&problem, false)))
        });
        g.bench_function("identify_and_solve_with_priors", |b| {
            b.iter(|| black_box(calibrate_with_priors(&problem)))
        });
        g.bench_function("identify_solve_and_weak_analysis", |b| {
            b.iter(|| black_box(calibrate_with_weak(&problem, false)))
        });
        g.bench_function("identify_solve_weak_analysis_and_refit", |b| {
            b.iter(|| black_box(calibrate_with_weak(&problem, true)))
        });
        g.bench_function("identify_and_solve_finite_difference_baseline", |b| {
            b.iter(|| black_box(calibrate(&problem, true)))
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
