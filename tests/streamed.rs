//! The streamed solve (normal equations accumulated over row blocks, no dense Jacobian)
//! against the dense one on the existing problems: the same LM iterates to 1e-10, the same
//! normal equations, uncertainty and levers; the same bits for any thread count; a run above
//! the streaming threshold through `calibrate::solve`.

use kincal::calibrate::{self, FreeProblem, Priored, Run};
use kincal::solver::{self, LeastSquares, Solution, lm};
use nalgebra::DMatrix;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A config in `dir` on the repository's UR10e robot file and data, with `measurements`.
fn config(dir: &Path, measurements: &str, tool: &str) -> PathBuf {
    let cfg = format!(
        "robot: {{dh: {}}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntool: {tool}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n{measurements}solver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
        root().join("robots/ur10e.dh.yaml").display()
    );
    let path = dir.join(format!("run{}.yaml", measurements.len()));
    std::fs::write(&path, cfg).unwrap();
    path
}

fn probe(criterion: &str) -> String {
    format!(
        "  - {{name: points, type: probe-point, file: {}, criterion: {criterion}}}\n",
        root().join("configs/data/ur10e-probe.csv").display()
    )
}

/// A tracker data set (the measurement with own parameters: the base in the tracker frame)
/// on the nominal UR10e: random poses, a known base pose, 0.05 mm noise.
fn tracker(dir: &Path) -> String {
    tracker_rows(dir, 80)
}

/// [`tracker`] with `rows` rows.
fn tracker_rows(dir: &Path, rows: usize) -> String {
    let model = kincal::kinematics::KinematicModel::from_dh(
        &kincal::model::DhModel::load(&root().join("robots/ur10e.dh.yaml")).unwrap(),
    );
    let mut p = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        p[model.tool_params[c]] = v;
    }
    let prep = model.prepare(&p);
    let base = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(2.1, -0.8, -0.3),
        nalgebra::UnitQuaternion::from_euler_angles(0.012, -0.021, 2.3),
    );
    let mut rng = kincal::simulate::Rng::new(11);
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for _ in 0..rows {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        let n = nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 5e-5;
        let m = base * nalgebra::Point3::from(prep.pose(&q).position) + n;
        for v in &q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
    }
    std::fs::write(dir.join("tracker.csv"), s).unwrap();
    format!(
        "  - {{name: tracker, type: tracker, file: {}, length_unit: mm, angle_unit: rad}}\n",
        dir.join("tracker.csv").display()
    )
}

/// The existing problems: the seed experiment (centroid and pairwise criteria) and a tracker.
fn runs(dir: &Path) -> Vec<(&'static str, Run)> {
    let pivot = "{init: pivot}";
    let given = "{xyz: [2, -3, 150], init: given}";
    vec![
        ("centroid", config(dir, &probe("centroid"), pivot)),
        ("pairwise", config(dir, &probe("pairwise"), pivot)),
        ("tracker", config(dir, &tracker(dir), given)),
    ]
    .into_iter()
    .map(|(name, cfg)| (name, calibrate::prepare(&cfg, None).unwrap()))
    .collect()
}

fn free_problem(run: &Run) -> (FreeProblem<'_>, Vec<f64>) {
    let x0 = run.problem.params.values();
    let z0 = run.ident.free.iter().map(|&i| x0[i]).collect();
    let fp = FreeProblem {
        problem: &run.problem,
        free: &run.ident.free,
        base: x0,
    };
    (fp, z0)
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-300)
}

/// Same iterations, same accept/reject decisions, costs and estimates to 1e-10.
fn assert_same_iterates(name: &str, dense: &Solution, streamed: &Solution) {
    assert_eq!(dense.status, streamed.status, "{name}");
    assert_eq!(dense.iterations, streamed.iterations, "{name}");
    assert!(
        dense.iterations >= 2,
        "{name}: {} iterations",
        dense.iterations
    );
    for (a, b) in dense.history.iter().zip(&streamed.history) {
        assert_eq!(a.accepted, b.accepted, "{name} iteration {}", a.iteration);
        assert!(
            close(a.trial_cost, b.trial_cost, 1e-10),
            "{name} iteration {}: {} vs {}",
            a.iteration,
            a.trial_cost,
            b.trial_cost
        );
    }
    for (a, b) in dense.x.iter().zip(&streamed.x) {
        assert!(
            (a - b).abs() <= 1e-10 * (1.0 + a.abs()),
            "{name}: {a} vs {b}"
        );
    }
    assert!(
        close(dense.final_cost, streamed.final_cost, 1e-10),
        "{name}"
    );
    assert!(dense.gram.is_none() && dense.jacobian.nrows() > 0, "{name}");
    let g = streamed
        .gram
        .as_ref()
        .expect("a streamed solve carries J^T J");
    assert_eq!(streamed.jacobian.nrows(), 0, "{name}: no dense Jacobian");
    // J^T J at the estimate equals the dense Jacobian's
    let jtj = dense.jacobian.tr_mul(&dense.jacobian);
    assert!((g - &jtj).abs().max() <= 1e-8 * jtj.abs().max(), "{name}");
}

#[test]
fn streamed_lm_iterates_equal_the_dense_ones_on_the_existing_problems() {
    let dir = tempfile::tempdir().unwrap();
    for (name, run) in runs(dir.path()) {
        let (fp, z0) = free_problem(&run);
        assert!(fp.streams());
        // normal equations at the start: streamed = dense J^T J, J^T r
        let (mut r1, mut r2) = (vec![0.0; fp.n_residuals()], vec![0.0; fp.n_residuals()]);
        let mut j = DMatrix::zeros(fp.n_residuals(), fp.n_params());
        fp.jacobian(&z0, &mut r1, &mut j).unwrap();
        let (a, b) = fp.normal_equations(&z0, &mut r2).unwrap();
        assert_eq!(r1, r2, "{name}: residuals");
        let a0 = j.tr_mul(&j);
        let b0 = j.tr_mul(&nalgebra::DVector::from_column_slice(&r1));
        assert!((&a - &a0).abs().max() <= 1e-12 * a0.abs().max(), "{name}");
        assert!((&b - &b0).abs().max() <= 1e-12 * b0.abs().max(), "{name}");
        let dense = lm::solve_with(&fp, &z0, &run.lm, false, |_| {});
        let streamed = lm::solve_with(&fp, &z0, &run.lm, true, |_| {});
        assert!(dense.status.is_converged(), "{name}: {:?}", dense.status);
        assert_same_iterates(name, &dense, &streamed);
        // with prior rows (MAP) on two parameters
        let pri = Priored {
            inner: &fp,
            priors: vec![(0, z0[0] + 1e-4, 30.0), (2, z0[2] - 1e-4, 5.0)],
        };
        assert!(pri.streams());
        let dense = lm::solve_with(&pri, &z0, &run.lm, false, |_| {});
        let streamed = lm::solve_with(&pri, &z0, &run.lm, true, |_| {});
        assert_same_iterates(&format!("{name} with priors"), &dense, &streamed);
    }
}

#[test]
fn uncertainty_and_levers_from_sums_equal_the_dense_ones() {
    let dir = tempfile::tempdir().unwrap();
    for (name, run) in runs(dir.path()) {
        let (fp, z0) = free_problem(&run);
        let dense = lm::solve_with(&fp, &z0, &run.lm, false, |_| {});
        let streamed = lm::solve_with(&fp, &z0, &run.lm, true, |_| {});
        let free = &run.ident.free;
        let (s1, c1, k1) =
            calibrate::uncertainty_of(&run.problem, free, &dense.jacobian, &dense.residuals);
        let (s2, c2, k2) = kincal::normal::uncertainty_of_gram(
            &run.problem,
            free,
            streamed.gram.as_ref().unwrap(),
            &streamed.residuals,
        );
        assert!(close(k1, k2, 1e-6), "{name}: condition {k1} vs {k2}");
        for &i in free {
            assert!(
                close(s1[i], s2[i], 1e-6),
                "{name}: std {} vs {}",
                s1[i],
                s2[i]
            );
        }
        assert_eq!(c1.len(), c2.len(), "{name}");
        for (a, b) in c1.iter().zip(&c2) {
            assert!((a.2 - b.2).abs() < 1e-6, "{name}: {a:?} vs {b:?}");
        }
        let nk = run.problem.n_kin();
        let x = run.problem.params.values();
        let l1 = kincal::normal::levers_with(&run.problem, &x[..nk], false);
        let l2 = kincal::normal::levers_with(&run.problem, &x[..nk], true);
        for (a, b) in l1.iter().zip(&l2) {
            assert!(
                close(*a, *b, 1e-12) || (a.abs() < 1e-15 && b.abs() < 1e-15),
                "{name}"
            );
        }
    }
}

/// A simulated experiment of `points x poses` written as a ready config in `dir`.
fn simulated(dir: &Path, points: usize, poses: usize) -> PathBuf {
    let spec: kincal::simulate::Spec = serde_yaml::from_str(&format!(
        "robot: {{dh: {}}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntruth: {{dh: {}}}\ntool: [2, -3, 150]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: 60\npointing_noise: 0.08\nseed: 7\n",
        root().join("robots/ur10e.dh.yaml").display(),
        root().join("configs/sim/ur10e-paper-identified.dh.yaml").display()
    ))
    .unwrap();
    let exp = kincal::simulate::generate(&spec, dir).unwrap();
    std::fs::write(dir.join("probe.csv"), kincal::simulate::data_csv(&exp)).unwrap();
    let cfg = dir.join("sim.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {}}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
            root().join("robots/ur10e.dh.yaml").display()
        ),
    )
    .unwrap();
    cfg
}

#[test]
fn streamed_sums_have_the_same_bits_for_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    // 3 x 1500 poses: 13,500 residuals, above the parallel threshold
    let run = calibrate::prepare(&simulated(dir.path(), 3, 1500), None).unwrap();
    assert!(run.problem.n_residuals > solver::PARALLEL_RESIDUALS);
    let (fp, z0) = free_problem(&run);
    let at = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut r = vec![0.0; fp.n_residuals()];
            let (a, b) = fp.normal_equations(&z0, &mut r).unwrap();
            let nk = run.problem.n_kin();
            let l =
                kincal::normal::levers_with(&run.problem, &run.problem.params.values()[..nk], true);
            (a, b, r, l)
        })
    };
    let one = at(1);
    for threads in [2, 3] {
        assert!(at(threads) == one, "{threads} threads");
    }
}

/// A run above [`solver::STREAM_RESIDUALS`] goes through the streamed path of
/// `calibrate::solve` (no dense Jacobian anywhere) and lands where the dense solve does
/// (to a thousandth of the standard deviations), with the same uncertainty.
#[test]
fn a_large_run_is_solved_streamed_to_the_dense_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let run = calibrate::prepare(&simulated(dir.path(), 4, 5100), None).unwrap();
    assert!(run.problem.n_residuals > solver::STREAM_RESIDUALS);
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    assert!(out.solution.gram.is_some() && out.solution.jacobian.nrows() == 0);
    let (fp, z0) = free_problem(&run);
    let dense = lm::solve_with(&fp, &z0, &run.lm, false, |_| {});
    let free_x: Vec<f64> = out.free.iter().map(|&i| out.x[i]).collect();
    assert_eq!(out.free, run.ident.free, "no weak parameter in this run");
    // The streamed fit kept its first linearisation, which the weak-parameter analysis reuses
    // instead of streaming the Jacobian again: the normal matrix at the start, to the bit.
    let mut r = vec![0.0; fp.n_residuals()];
    let (g0, _) = fp.normal_equations(&z0, &mut r).unwrap();
    assert!(out.solution.start_gram.as_ref() == Some(&g0));
    assert!(dense.start_gram.is_none(), "only streamed solves keep it");
    let (s1, _, k1) = calibrate::uncertainty_of(
        &run.problem,
        &run.ident.free,
        &dense.jacobian,
        &dense.residuals,
    );
    // both stop on roundoff-level changes of J: the estimates agree to a thousandth of their
    // standard deviations (flat directions of a strongly correlated pair move that much)
    for ((a, b), &i) in dense.x.iter().zip(&free_x).zip(&run.ident.free) {
        assert!((a - b).abs() <= 1e-3 * s1[i], "{a} vs {b} (std {})", s1[i]);
    }
    assert!(close(out.condition, k1, 1e-6), "{} vs {k1}", out.condition);
    for &i in &run.ident.free {
        assert!(
            close(out.std[i], s1[i], 1e-6),
            "{} vs {}",
            out.std[i],
            s1[i]
        );
    }
}

/// The measurements of the block tests: the seed data (centroid with a distance between two
/// of its points, pairwise) and a tracker of `rows` rows with joint harmonics (a model
/// extension: its parameters are extra pose-Jacobian columns of every block).
fn block_runs(dir: &Path, rows: usize) -> Vec<(&'static str, Run)> {
    let pivot = "{init: pivot}";
    let given = "{xyz: [2, -3, 150], init: given}";
    let distance =
        "  - {name: bar, type: distance, between: [points/p0, points/p2], length: 0.4}\n";
    let harmonics = "  - {name: harm, type: joint-harmonics, joints: [shoulder_lift_joint, elbow_joint], orders: [1, 2]}\n";
    vec![
        (
            "centroid + distance",
            config(dir, &format!("{}{distance}", probe("centroid")), pivot),
        ),
        ("pairwise", config(dir, &probe("pairwise"), pivot)),
        (
            "tracker + harmonics",
            config(
                dir,
                &format!("{}{harmonics}", tracker_rows(dir, rows)),
                given,
            ),
        ),
    ]
    .into_iter()
    .map(|(name, cfg)| (name, calibrate::prepare(&cfg, None).unwrap()))
    .collect()
}

/// Evaluated block by block (`BlockMode::Always`: every measurement that declares blocks, in
/// parallel work units, poses of a unit's rows only) or whole (`Never`), a problem gives the
/// same residual bits, the same normal equations to 1e-12 and the same streamed LM iterates
/// to 1e-10, with distance, pairwise and tracker blocks and a model extension on them.
#[test]
fn block_evaluation_equals_whole_evaluation() {
    use kincal::problem::BlockMode;
    let dir = tempfile::tempdir().unwrap();
    for (name, mut run) in block_runs(dir.path(), 700) {
        let blocked: Vec<usize> = (0..run.problem.instances.len())
            .filter(|&k| run.problem.instances[k].measurement.residual_count() > 0)
            .collect();
        let (fp, z0) = free_problem(&run);
        // away from the start, so that every residual and Jacobian column is alive
        let z1: Vec<f64> = z0.iter().map(|z| z + 1e-5).collect();
        let eval = |run: &mut Run, mode: BlockMode| {
            run.problem.set_block_mode(mode);
            for &k in &blocked {
                assert_eq!(
                    run.problem.uses_blocks(k),
                    mode == BlockMode::Always,
                    "{name}"
                );
            }
            let (fp, _) = free_problem(run);
            let mut r = vec![0.0; fp.n_residuals()];
            fp.residuals(&z1, &mut r).unwrap();
            let mut r2 = vec![0.0; fp.n_residuals()];
            let (a, b) = fp.normal_equations(&z1, &mut r2).unwrap();
            let sol = lm::solve_with(&fp, &z0, &run.lm, true, |_| {});
            (r, a, b, sol, r2)
        };
        drop(fp);
        let whole = eval(&mut run, BlockMode::Never);
        let blocks = eval(&mut run, BlockMode::Always);
        assert!(whole.0.iter().any(|v| *v != 0.0), "{name}");
        assert_eq!(whole.0, blocks.0, "{name}: the same residual bits");
        assert_eq!(
            whole.4, blocks.4,
            "{name}: the same residual bits with Jacobians"
        );
        assert!(
            (&whole.1 - &blocks.1).abs().max() <= 1e-12 * whole.1.abs().max(),
            "{name}: J^T J"
        );
        assert!(
            (&whole.2 - &blocks.2).abs().max() <= 1e-12 * whole.2.abs().max(),
            "{name}: J^T r"
        );
        let (a, b) = (&whole.3, &blocks.3);
        assert!(a.status.is_converged(), "{name}: {:?}", a.status);
        assert_eq!(a.status, b.status, "{name}");
        assert_eq!(a.iterations, b.iterations, "{name}");
        assert!(a.iterations >= 2, "{name}");
        for (u, v) in a.x.iter().zip(&b.x) {
            assert!(
                (u - v).abs() <= 1e-10 * (1.0 + u.abs()),
                "{name}: {u} vs {v}"
            );
        }
        assert!(close(a.final_cost, b.final_cost, 1e-10), "{name}");
    }
}

/// The block path has the same bits for any thread count, with a model extension on the
/// blocks (tracker rows above the parallel threshold: blocks by default).
#[test]
fn block_sums_have_the_same_bits_for_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let runs = block_runs(dir.path(), 2 * kincal::problem::PARALLEL_ROWS + 300);
    let (_, run) = runs.iter().find(|(n, _)| n.starts_with("tracker")).unwrap();
    assert!(
        run.problem.uses_blocks(0),
        "above the threshold: blocks by default"
    );
    assert!(run.problem.extensions.is_some());
    let (fp, z0) = free_problem(run);
    let at = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut r = vec![0.0; fp.n_residuals()];
            let (a, b) = fp.normal_equations(&z0, &mut r).unwrap();
            let mut r2 = vec![0.0; fp.n_residuals()];
            fp.residuals(&z0, &mut r2).unwrap();
            (a, b, r, r2)
        })
    };
    let one = at(1);
    for threads in [2, 3] {
        assert!(at(threads) == one, "{threads} threads");
    }
}
