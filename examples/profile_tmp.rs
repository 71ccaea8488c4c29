use kincal::calibrate::{FreeProblem, probe_problem};
use kincal::identify;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal::solver::lm;
use std::path::Path;
use std::time::Instant;
fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = KinematicModel::from_dh(&DhModel::load(&root.join("robots/ur10e.dh.yaml")).unwrap());
    let truth_model = KinematicModel::from_dh(&DhModel::load(&root.join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap());
    let mut truth = truth_model.params.nominals();
    let mut start = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() { truth[model.tool_params[c]] = v; start[model.tool_params[c]] = if c == 2 { 0.149 } else { 0.0 }; }
    let spec: Spec = serde_yaml::from_str("robot: {}\nunits: {length: mm, angle: deg}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 21\norientation_spread: 60\npointing_noise: 0.08\nseed: 9\n").unwrap();
    let (series, _) = generate_poses(&spec, &model, &truth, &mut Rng::new(9)).unwrap();
    let mut params = model.params.clone();
    for (p, v) in params.params.iter_mut().zip(&start) { p.value = *v; }
    let problem = probe_problem(&model, params, &series, false).unwrap();
    let n = 200;
    let t = Instant::now();
    let mut id = None;
    for _ in 0..n { id = Some(identify::analyse(&problem, &identify::Options::default()).unwrap()); }
    println!("identify {:?}", t.elapsed() / n);
    let id = id.unwrap();
    let x0 = problem.params.values();
    let fp = FreeProblem { problem: &problem, free: &id.free, base: x0.clone() };
    let z0: Vec<f64> = id.free.iter().map(|&i| x0[i]).collect();
    let t = Instant::now();
    let mut sol = None;
    for _ in 0..n { sol = Some(lm::solve(&fp, &z0, &lm::Settings::default(), |_| {})); }
    let sol = sol.unwrap();
    println!("solve {:?} iterations {} evals {}", t.elapsed() / n, sol.iterations, sol.evaluations);
    let t = Instant::now();
    let mut r = vec![0.0; problem.n_residuals];
    let mut j = nalgebra::DMatrix::zeros(problem.n_residuals, problem.params.len());
    for _ in 0..n { problem.evaluate(&x0, &mut r, Some(&mut j)).unwrap(); }
    println!("evaluate+jac {:?}", t.elapsed() / n);
    let t = Instant::now();
    for _ in 0..n { problem.evaluate(&x0, &mut r, None).unwrap(); }
    println!("evaluate {:?}", t.elapsed() / n);
    let t = Instant::now();
    for _ in 0..n { std::hint::black_box(problem.point_jacobian(&x0[..27])); }
    println!("point_jacobian {:?}", t.elapsed() / n);
}
