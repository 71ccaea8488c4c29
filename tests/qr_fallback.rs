//! The LM's QR fallback for ill-conditioned normal equations (issue 12) and the TSQR factors
//! behind it: on a problem built so that `J^T J` loses the answer (two nearly collinear
//! columns, cond(J D^-1) ~ 1e7) the Cholesky step is wrong and the QR step is not, the
//! fallback triggers and the solve lands on the known solution, dense and streamed alike; on
//! the existing (well-conditioned) problems it never triggers and the iterates have the same
//! bits as with the fallback switched off. The streamed problems' factors (`FreeProblem`,
//! `Priored`) equal the dense Jacobian's.

use kincal::calibrate::{self, FreeProblem, Priored, Run};
use kincal::solver::tsqr::{self, Triangle};
use kincal::solver::{self, LeastSquares, Solution, lm};
use nalgebra::{DMatrix, DVector};
use std::path::{Path, PathBuf};

/// `r(x) = A x - b`, `b = A x_true`; `stream`: solved on its normal equations and factor,
/// computed over row-major blocks of 4096 rows (like `FreeProblem`), never the dense `A`.
struct Linear {
    a: DMatrix<f64>,
    b: Vec<f64>,
    stream: bool,
}

const X_TRUE: [f64; 4] = [1.0, -2.0, 0.5, 3.0];

/// Columns `1`, `1 + eps t`, `sin 3t`, `t^2` on `t` in `[0, 1)`: the first two nearly
/// collinear (cond of the column-scaled `A` ~ `1 / eps`).
fn linear(m: usize, eps: f64, stream: bool) -> Linear {
    let a = DMatrix::from_fn(m, 4, |i, k| {
        let t = i as f64 / m as f64;
        match k {
            0 => 1.0,
            1 => 1.0 + eps * t,
            2 => (3.0 * t).sin(),
            _ => t * t,
        }
    });
    let b = (&a * DVector::from_column_slice(&X_TRUE))
        .as_slice()
        .to_vec();
    Linear { a, b, stream }
}

impl Linear {
    fn blocks(&self) -> Vec<(usize, usize)> {
        let m = self.a.nrows();
        (0..m)
            .step_by(4096)
            .map(|s| (s, (s + 4096).min(m)))
            .collect()
    }
}

impl LeastSquares for Linear {
    fn n_params(&self) -> usize {
        4
    }
    fn n_residuals(&self) -> usize {
        self.a.nrows()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), kincal::solver::EvalError> {
        let ax = &self.a * DVector::from_column_slice(x);
        for ((v, p), q) in r.iter_mut().zip(ax.iter()).zip(&self.b) {
            *v = p - q;
        }
        Ok(())
    }
    fn jacobian(
        &self,
        x: &[f64],
        r: &mut [f64],
        j: &mut DMatrix<f64>,
    ) -> Result<(), kincal::solver::EvalError> {
        self.residuals(x, r)?;
        j.copy_from(&self.a);
        Ok(())
    }
    fn normal_equations(
        &self,
        x: &[f64],
        r: &mut [f64],
    ) -> Result<(DMatrix<f64>, DVector<f64>), kincal::solver::EvalError> {
        self.residuals(x, r)?;
        let mut jtj = DMatrix::zeros(4, 4);
        let mut jtr = DVector::zeros(4);
        for (s, e) in self.blocks() {
            let g = self.a.rows(s, e - s);
            jtj += g.tr_mul(&g);
            jtr += g.tr_mul(&DVector::from_column_slice(&r[s..e]));
        }
        Ok((jtj, jtr))
    }
    fn streams(&self) -> bool {
        self.stream
    }
    fn r_factor(&self, x: &[f64], r: &mut [f64]) -> Result<Triangle, kincal::solver::EvalError> {
        if !self.stream {
            let mut j = DMatrix::zeros(self.a.nrows(), 4);
            self.jacobian(x, r, &mut j)?;
            return Ok(tsqr::r_of_dense(&j, r));
        }
        self.residuals(x, r)?;
        let parts = self
            .blocks()
            .into_iter()
            .map(|(s, e)| {
                let rows = self.a.rows(s, e - s).transpose(); // row-major block
                let mut t = Triangle::new(5);
                t.absorb_rows_with(rows.as_slice(), Some(&r[s..e]));
                t
            })
            .collect();
        Ok(tsqr::combine(5, parts))
    }
}

fn rel_err(x: &[f64], y: &[f64]) -> f64 {
    let d: f64 = x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum();
    let n: f64 = y.iter().map(|b| b * b).sum();
    (d / n).sqrt()
}

/// The step of the collinear problem from the normal equations has a large error; the QR
/// step from the factor of `[J | r]` agrees with the SVD solution of the same scaled system
/// (f64) and with the exact solution; the condition estimate flags the matrix.
#[test]
fn normal_equations_lose_the_step_that_qr_keeps() {
    let p = linear(400, 1e-5, false);
    let x0 = [0.0; 4];
    let mut r = vec![0.0; 400];
    let mut j = DMatrix::zeros(400, 4);
    p.jacobian(&x0, &mut r, &mut j).unwrap();
    let scale = solver::column_norms(&j);
    // reference: SVD of the scaled Jacobian J D^-1, dz = -pinv r, dx = D^-1 dz
    let js = DMatrix::from_fn(400, 4, |i, k| j[(i, k)] / scale[k]);
    let svd = js.clone().svd(true, true);
    let sv = &svd.singular_values;
    let cond = sv.max() / sv.min();
    assert!(cond > 1e6 && cond < 1e9, "cond(J D^-1) = {cond:e}");
    let dz = svd.solve(&-DVector::from_column_slice(&r), 0.0).unwrap();
    let reference: Vec<f64> = (0..4).map(|k| dz[k] / scale[k]).collect();
    assert!(rel_err(&reference, &X_TRUE) < 1e-6, "{reference:?}");
    // QR: the exact answer to cond * 1e-16
    let dq = tsqr::damped_step(&tsqr::r_of_dense(&j, &r), &scale, 0.0).unwrap();
    let eq = rel_err(dq.as_slice(), &X_TRUE);
    assert!(eq < 1e-6, "QR step error {eq:e}");
    assert!(rel_err(dq.as_slice(), &reference) < 1e-6);
    // normal equations: no factorisation, or a step with a large error
    let (jtj, jtr) = solver::normal_equations(&j, &r);
    let en = lm::lm_step(&jtj, &jtr, &scale, 0.0)
        .map_or(f64::INFINITY, |d| rel_err(d.as_slice(), &X_TRUE));
    assert!(
        en > 1e-3 && en > 1e4 * eq,
        "normal-equation step error {en:e} vs QR {eq:e}"
    );
    // the condition estimate of the scaled Gram matrix is below the threshold, and within a
    // factor 10 of the exact 1-norm reciprocal condition number of a well-conditioned
    // matrix (checked on the scaled Gram matrix of a benign problem)
    let a = js.tr_mul(&js);
    let anorm = a.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max);
    if let Some(ch) = a.clone().cholesky() {
        assert!(lm::rcond(anorm, &ch) < lm::QR_RCOND);
    }
    let benign = linear(400, 0.5, false);
    let jb = DMatrix::from_fn(400, 4, |i, k| benign.a[(i, k)] / benign.a.column(k).norm());
    let ab = jb.tr_mul(&jb);
    let nb = ab.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max);
    let inv = ab.clone().try_inverse().unwrap();
    let ni = inv.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max);
    let exact = 1.0 / (nb * ni);
    let est = lm::rcond(nb, &ab.cholesky().unwrap());
    assert!(
        est >= exact * (1.0 - 1e-9) && est <= 10.0 * exact,
        "{est:e} vs {exact:e}"
    );
}

/// The LM on the collinear problem, started with little damping (`mu = 1e-12`, where a
/// well-started solve is after a few accepted steps): the fallback triggers and the estimate
/// is the exact solution; with the fallback off the normal equations end far from it.
/// Streamed (factor over row blocks, above the streaming threshold) and dense give the same
/// iterates.
#[test]
fn the_fallback_triggers_and_finds_the_solution_dense_and_streamed() {
    let s = lm::Settings {
        mu: 1e-12,
        ..Default::default()
    };
    let p = linear(2000, 1e-5, false);
    let sol = lm::solve(&p, &[0.0; 4], &s, |_| {});
    let e = rel_err(&sol.x, &X_TRUE);
    eprintln!(
        "fallback: {:?} {} iterations, {} QR steps, error {e:e}",
        sol.status, sol.iterations, sol.qr_steps
    );
    let off = lm::Settings { qr_rcond: 0.0, ..s };
    let plain = lm::solve(&p, &[0.0; 4], &off, |_| {});
    let e0 = rel_err(&plain.x, &X_TRUE);
    eprintln!(
        "normal equations: {:?} {} iterations, error {e0:e}",
        plain.status, plain.iterations
    );
    assert!(sol.status.is_converged(), "{:?}", sol.status);
    assert!(sol.qr_steps > 0, "the fallback did not trigger");
    assert!(e < 2e-6, "error with the fallback {e:e}");
    assert_eq!(plain.qr_steps, 0);
    assert!(
        !plain.status.is_converged() || (e0 > 30.0 * e && e0 > 1e-5),
        "without the fallback {e0:e}, with {e:e} ({:?})",
        plain.status
    );
    // streamed: same iterates as the dense fallback
    let m = solver::STREAM_RESIDUALS + 5000;
    let dense = lm::solve(&linear(m, 1e-5, false), &[0.0; 4], &s, |_| {});
    let ps = linear(m, 1e-5, true);
    let streamed = lm::solve(&ps, &[0.0; 4], &s, |_| {});
    assert!(streamed.gram.is_some() && streamed.jacobian.nrows() == 0);
    assert!(streamed.qr_steps > 0 && dense.qr_steps > 0);
    assert!(rel_err(&streamed.x, &X_TRUE) < 1e-6, "{:?}", streamed.x);
    assert!(rel_err(&dense.x, &X_TRUE) < 1e-6, "{:?}", dense.x);
    assert_eq!(dense.iterations, streamed.iterations);
    for (a, b) in dense.history.iter().zip(&streamed.history) {
        assert_eq!(a.accepted, b.accepted, "iteration {}", a.iteration);
    }
    for (a, b) in dense.x.iter().zip(&streamed.x) {
        assert!((a - b).abs() <= 1e-8 * (1.0 + a.abs()), "{a} vs {b}");
    }
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The seed experiment (UR10e probe data) with both criteria.
fn seed_runs(dir: &Path) -> Vec<Run> {
    ["centroid", "pairwise"]
        .iter()
        .map(|c| {
            let cfg: PathBuf = dir.join(format!("{c}.yaml"));
            std::fs::write(
                &cfg,
                format!(
                    "robot: {{dh: {}}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: {}, criterion: {c}}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
                    root().join("robots/ur10e.dh.yaml").display(),
                    root().join("configs/data/ur10e-probe.csv").display()
                ),
            )
            .unwrap();
            calibrate::prepare(&cfg, None).unwrap()
        })
        .collect()
}

fn free_problem(run: &Run) -> (FreeProblem<'_>, Vec<f64>) {
    let x0 = run.problem.params.values();
    let z0 = run.ident.free.iter().map(|&i| x0[i]).collect();
    (
        FreeProblem {
            problem: &run.problem,
            free: &run.ident.free,
            base: x0,
        },
        z0,
    )
}

fn same_bits(a: &Solution, b: &Solution) {
    assert_eq!(a.x, b.x);
    assert_eq!(a.history, b.history);
    assert_eq!(a.status, b.status);
    assert_eq!(a.residuals, b.residuals);
}

/// Well-conditioned problems never trigger the fallback: the same bits with it on and off,
/// dense and streamed.
#[test]
fn well_conditioned_problems_iterate_exactly_as_without_the_fallback() {
    let dir = tempfile::tempdir().unwrap();
    let off = lm::Settings {
        qr_rcond: 0.0,
        ..Default::default()
    };
    for run in seed_runs(dir.path()) {
        let (fp, z0) = free_problem(&run);
        for streamed in [false, true] {
            let on = lm::solve_with(&fp, &z0, &lm::Settings::default(), streamed, |_| {});
            let plain = lm::solve_with(&fp, &z0, &off, streamed, |_| {});
            assert!(on.status.is_converged() && on.iterations >= 2);
            assert_eq!(on.qr_steps, 0);
            same_bits(&on, &plain);
        }
    }
    // the benign linear problem too
    let p = linear(500, 0.5, false);
    let on = lm::solve(&p, &[0.0; 4], &lm::Settings::default(), |_| {});
    let plain = lm::solve(&p, &[0.0; 4], &off, |_| {});
    assert_eq!(on.qr_steps, 0);
    same_bits(&on, &plain);
}

fn signed(r: &DMatrix<f64>) -> DMatrix<f64> {
    let mut r = r.clone();
    for i in 0..r.nrows() {
        if r[(i, i)] < 0.0 {
            r.row_mut(i).neg_mut();
        }
    }
    r
}

/// `FreeProblem::r_factor` (row blocks of `Problem::fold_jacobian`) and `Priored::r_factor`
/// equal nalgebra's QR of the dense `[J | r]`, and have the same bits for any thread count.
#[test]
fn streamed_factors_equal_the_dense_qr() {
    let dir = tempfile::tempdir().unwrap();
    for run in seed_runs(dir.path()) {
        let (fp, z0) = free_problem(&run);
        let priors = vec![(0, z0[0] + 1e-4, 50.0), (3, z0[3] - 2e-3, 7.0)];
        for with_priors in [false, true] {
            // built inside the closure: `Priored` holds a `&dyn LeastSquares` (not `Sync`)
            let factor = |r: &mut Vec<f64>| {
                if with_priors {
                    let pr = Priored {
                        inner: &fp,
                        priors: priors.clone(),
                    };
                    r.resize(pr.n_residuals(), 0.0);
                    pr.r_factor(&z0, r).unwrap()
                } else {
                    r.resize(fp.n_residuals(), 0.0);
                    fp.r_factor(&z0, r).unwrap()
                }
            };
            let pr = Priored {
                inner: &fp,
                priors: priors.clone(),
            };
            let p: &dyn LeastSquares = if with_priors { &pr } else { &fp };
            let (m, n) = (p.n_residuals(), p.n_params());
            let mut r = vec![0.0; m];
            let mut j = DMatrix::zeros(m, n);
            p.jacobian(&z0, &mut r, &mut j).unwrap();
            let mut jr = DMatrix::zeros(m, n + 1);
            jr.columns_mut(0, n).copy_from(&j);
            jr.column_mut(n).copy_from_slice(&r);
            let dense = signed(&jr.qr().r());
            let mut r2 = Vec::new();
            let t = factor(&mut r2);
            assert_eq!(r, r2);
            let got = signed(&t.r());
            let err = (&got - &dense).abs().max();
            assert!(err <= 1e-12 * dense.abs().max(), "{err:e}");
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let tt = pool.install(|| factor(&mut Vec::new()));
                assert_eq!(tt, t, "{threads} threads");
            }
        }
    }
}

/// The bounded trust region on the collinear problem: with an inactive box the fallback
/// triggers and the estimate is the exact solution; with `x_3 <= 2.5` active it is the exact
/// least-squares solution with `x_3` on its bound (computed independently by SVD of the other
/// columns). Streamed (normal equations and factor over row blocks, no dense Jacobian) and
/// dense agree.
#[test]
fn the_trust_region_falls_back_to_qr_too_and_streams() {
    use kincal::solver::trust_region;
    let inf = f64::INFINITY;
    // a box wide enough for the Gauss-Newton step (a flat valley otherwise ends the solve
    // on the `delta` test long before the solution, with or without the fallback)
    let s = trust_region::Settings {
        radius: 1e4,
        ..Default::default()
    };
    let p = linear(2000, 1e-5, false);
    let wide = ([-100.0; 4], [100.0; 4]);
    let sol = trust_region::solve(&p, &[0.0; 4], &wide.0, &wide.1, &s, |_| {});
    let e = rel_err(&sol.x, &X_TRUE);
    let off = trust_region::Settings { qr_rcond: 0.0, ..s };
    let plain = trust_region::solve(&p, &[0.0; 4], &wide.0, &wide.1, &off, |_| {});
    let e0 = rel_err(&plain.x, &X_TRUE);
    eprintln!(
        "trust region: fallback {:?} {} it, {} QR steps, error {e:e}; without {:?} {} it, error {e0:e}",
        sol.status, sol.iterations, sol.qr_steps, plain.status, plain.iterations
    );
    assert!(sol.status.is_converged(), "{:?}", sol.status);
    assert!(sol.qr_steps > 0, "the fallback did not trigger");
    assert!(e < 2e-6, "error with the fallback {e:e}");
    assert_eq!(plain.qr_steps, 0);
    assert!(
        !plain.status.is_converged() || e0 > 30.0 * e,
        "without the fallback {e0:e}, with {e:e} ({:?})",
        plain.status
    );
    // an active bound: x_3 <= 2.5 (true 3); reference = LS over x_0..x_2 with x_3 = 2.5
    // (the collinear pair then moves far: x_0 ~ -5e4, a box as wide as that)
    let s = trust_region::Settings { radius: 1e9, ..s };
    let off = trust_region::Settings { qr_rcond: 0.0, ..s };
    let lower = [-inf; 4];
    let upper = [inf, inf, inf, 2.5];
    let m = solver::STREAM_RESIDUALS + 5000;
    let p = linear(m, 1e-5, false);
    let a3 = p.a.columns(0, 3).into_owned();
    let rhs = DVector::from_column_slice(&p.b) - p.a.column(3) * 2.5;
    let scale: Vec<f64> = (0..3).map(|k| a3.column(k).norm()).collect();
    let a3s = DMatrix::from_fn(a3.nrows(), 3, |i, k| a3[(i, k)] / scale[k]);
    let zs = a3s.svd(true, true).solve(&rhs, 0.0).unwrap();
    let reference = [zs[0] / scale[0], zs[1] / scale[1], zs[2] / scale[2], 2.5];
    let mut xs = Vec::new();
    for stream in [false, true] {
        let p = linear(m, 1e-5, stream);
        let b0 = trust_region::solve(&p, &[0.0; 4], &lower, &upper, &off, |_| {});
        let e0 = rel_err(&b0.x, &reference);
        eprintln!(
            "bounded, stream {stream}, no fallback: {:?}, error vs reference {e0:e}",
            b0.status
        );
        let b = trust_region::solve(&p, &[0.0; 4], &lower, &upper, &s, |_| {});
        assert_eq!(b.gram.is_some(), stream);
        assert_eq!(b.jacobian.nrows(), if stream { 0 } else { m });
        assert!(
            b.qr_steps > 0,
            "stream {stream}: the fallback did not trigger"
        );
        assert_eq!(b.x[3], 2.5, "the bound is met exactly");
        let eb = rel_err(&b.x, &reference);
        eprintln!(
            "bounded, stream {stream}: {:?}, error vs reference {eb:e}",
            b.status
        );
        assert!(eb < 1e-7, "stream {stream}: {:?} vs {reference:?}", b.x);
        xs.push(b.x);
    }
    for (a, b) in xs[0].iter().zip(&xs[1]) {
        assert!((a - b).abs() <= 1e-8 * (1.0 + a.abs()), "{a} vs {b}");
    }
}
