//! Time per solver step on the paper-like UR10e problem (3 fixed points x 21 poses, 0.08 mm
//! noise, 18 identified parameters): 5 iterations of plain LM (eq. 17) against 5 iterations
//! of the trust region (a clarabel box QP per step), unbounded and with one active bound.
//! Divide by 5 for the time per step; the Jacobian evaluation alone is measured too (one per
//! accepted step in both solvers).

use criterion::{Criterion, criterion_group, criterion_main};
use kincal::calibrate::{FreeProblem, bounds_of, probe_problem};
use kincal::identify;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::params::Status;
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal::solver::{LeastSquares, lm, trust_region};
use nalgebra::DMatrix;
use std::hint::black_box;

const UR10E_DH: &str = "name: ur10e
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: shoulder_pan_joint, theta: 0, d: 180.7, a: 0, alpha: 90}
  - {name: shoulder_lift_joint, theta: 0, d: 0, a: -612.7, alpha: 0}
  - {name: elbow_joint, theta: 0, d: 0, a: -571.5, alpha: 0}
  - {name: wrist_1_joint, theta: 0, d: 174.1, a: 0, alpha: 90}
  - {name: wrist_2_joint, theta: 0, d: 119.8, a: 0, alpha: -90}
  - {name: wrist_3_joint, theta: 0, d: 116.5, a: 0, alpha: 0}
";
const PAPER_TRUTH: &str = include_str!("../configs/sim/ur10e-paper-identified.dh.yaml");
const STEPS: usize = 5;

fn bench(c: &mut Criterion) {
    let model = KinematicModel::from_dh(&DhModel::parse(UR10E_DH, "inline").unwrap());
    let mut truth = KinematicModel::from_dh(&DhModel::parse(PAPER_TRUTH, "truth").unwrap())
        .params
        .nominals();
    let tcp = [0.002, -0.003, 0.15];
    for k in 0..3 {
        truth[model.tool_params[k]] = tcp[k];
    }
    let spec: Spec = serde_yaml::from_str(
        "robot: {}\nunits: {length: mm, angle: deg}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 21\norientation_spread: 60\npointing_noise: 0.08\nseed: 2023\n",
    )
    .unwrap();
    let (series, _) = generate_poses(&spec, &model, &truth, &mut Rng::new(2023)).unwrap();
    // Start: nominal robot, TCP 1 mm off the truth.
    let mut start = model.params.nominals();
    for k in 0..3 {
        start[model.tool_params[k]] = tcp[k] + 1e-3;
    }
    let mut ps = model.params.clone();
    for (p, v) in ps.params.iter_mut().zip(&start) {
        p.value = *v;
        p.nominal = *v;
    }
    let mut bounded = ps.clone();
    let ea = model.params.index("elbow_joint.a").unwrap();
    bounded.params[ea].status = Status::Bounded(-0.5716, -0.5714);
    let problem = probe_problem(&model, ps, &series, false).unwrap();
    let problem_b = probe_problem(&model, bounded, &series, false).unwrap();
    let free = identify::analyse(&problem, &identify::Options::default())
        .unwrap()
        .free;
    let fp = FreeProblem {
        problem: &problem,
        free: &free,
        base: start.clone(),
    };
    let fb = FreeProblem {
        problem: &problem_b,
        free: &free,
        base: start.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| start[i]).collect();
    let (lower, upper) = bounds_of(&problem_b.params, &free);
    let inf = vec![f64::INFINITY; free.len()];
    let ninf = vec![f64::NEG_INFINITY; free.len()];
    let lm_s = lm::Settings {
        max_iterations: STEPS,
        delta: 0.0,
        x_tol: 0.0,
        ..Default::default()
    };
    let tr_s = trust_region::Settings::from(&lm_s);
    // All three must really take STEPS steps.
    for sol in [
        lm::solve(&fp, &z0, &lm_s, |_| {}),
        trust_region::solve(&fp, &z0, &ninf, &inf, &tr_s, |_| {}),
        trust_region::solve(&fb, &z0, &lower, &upper, &tr_s, |_| {}),
    ] {
        assert_eq!(sol.iterations, STEPS, "{:?}", sol.status);
    }
    let mut g = c.benchmark_group(format!("ur10e_paper_{STEPS}_steps"));
    g.bench_function("lm", |b| {
        b.iter(|| black_box(lm::solve(&fp, black_box(&z0), &lm_s, |_| {})))
    });
    g.bench_function("trust_region", |b| {
        b.iter(|| {
            black_box(trust_region::solve(
                &fp,
                black_box(&z0),
                &ninf,
                &inf,
                &tr_s,
                |_| {},
            ))
        })
    });
    g.bench_function("trust_region_one_active_bound", |b| {
        b.iter(|| {
            black_box(trust_region::solve(
                &fb,
                black_box(&z0),
                &lower,
                &upper,
                &tr_s,
                |_| {},
            ))
        })
    });
    g.finish();
    let mut r = vec![0.0; fp.n_residuals()];
    let mut j = DMatrix::zeros(fp.n_residuals(), fp.n_params());
    c.bench_function("ur10e_paper_jacobian", |b| {
        b.iter(|| fp.jacobian(black_box(&z0), &mut r, &mut j))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
