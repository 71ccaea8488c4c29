//! Accuracy predicted from an estimate's covariance: [`predicted_accuracy`] of a solved run
//! (report.json `predicted_rms`) and [`new_pose_rms`] (also used by `kincal plan`). Below
//! both the reports and the plan command, so neither imports the other for it.

use crate::kinematics::{KinematicModel, Prepared};
use crate::run::{Outcome, Run};
use nalgebra::{DMatrix, Vector3};

/// Tool-point Jacobian rows (3 x free.len()) of `q` at parameters `p`.
pub(crate) fn point_jacobian(
    prep: &Prepared,
    q: &[f64],
    free: &[usize],
) -> (Vector3<f64>, DMatrix<f64>) {
    let np = prep.n_params;
    let mut dp = vec![0.0; 3 * np];
    let mut dr = vec![0.0; 3 * np];
    let pose = prep.pose_jacobian(q, &mut dp, &mut dr, &mut [], &mut []);
    let j = DMatrix::from_fn(3, free.len(), |c, k| dp[c * np + free[k]]);
    (pose.position, j)
}

/// Recorded poses [`predicted_accuracy`] samples at most (evenly strided, deterministic).
pub const PREDICTED_POSES: usize = 1000;

/// The predicted accuracy of a solved probe-point run: the expected RMS (m) of the calibrated
/// tool point's error at the recorded poses (at most [`PREDICTED_POSES`], evenly strided), from
/// the estimate's covariance (`std` and the pair correlations over the estimated kinematic
/// parameters) after the best rigid alignment ([`new_pose_rms`]): what the data lets one expect
/// of the exported model at poses like those recorded. `None` without probe-point data or
/// without a finite std of every estimated kinematic parameter.
pub fn predicted_accuracy(run: &Run, out: &Outcome) -> Option<f64> {
    let problem = &run.problem;
    let model = &problem.model;
    let np = model.n_params();
    let free: Vec<usize> = out.free.iter().copied().filter(|&i| i < np).collect();
    if free.is_empty() || out.x.len() < np {
        return None;
    }
    let stds: Vec<f64> = free
        .iter()
        .map(|&i| out.std.get(i).copied().unwrap_or(f64::NAN))
        .collect();
    if stds.iter().any(|s| !s.is_finite()) {
        return None;
    }
    let pos: std::collections::HashMap<usize, usize> =
        free.iter().enumerate().map(|(k, &i)| (i, k)).collect();
    let mut cov = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
        free.len(),
        stds.iter().map(|s| s * s),
    ));
    for &(a, b, r) in &out.correlations {
        if let (Some(&ka), Some(&kb)) = (pos.get(&a), pos.get(&b))
            && ka != kb
            && r.is_finite()
        {
            let c = r * stds[ka] * stds[kb];
            cov[(ka, kb)] = c;
            cov[(kb, ka)] = c;
        }
    }
    let rows: usize = (problem.instances.iter())
        .filter(|i| i.type_name == "probe-point")
        .map(|i| i.q.len())
        .sum();
    if rows < 3 {
        return None;
    }
    let stride = rows.div_ceil(PREDICTED_POSES);
    let qs: Vec<Vec<f64>> = (problem.instances.iter())
        .filter(|i| i.type_name == "probe-point")
        .flat_map(|i| i.q.iter())
        .step_by(stride)
        .map(<[f64]>::to_vec)
        .collect();
    let v = new_pose_rms(model, &out.x[..np], &free, &cov, &qs);
    v.is_finite().then_some(v)
}

/// Expected RMS (m) of the tool-point error on `new_q` for a parameter covariance `cov` over
/// `free`, after the best (linearised) rigid alignment.
pub fn new_pose_rms(
    model: &KinematicModel,
    p: &[f64],
    free: &[usize],
    cov: &DMatrix<f64>,
    new_q: &[Vec<f64>],
) -> f64 {
    let prep = model.prepare(p);
    let n = free.len();
    let rows = 3 * new_q.len();
    if rows == 0 {
        return 0.0;
    }
    let mut j = DMatrix::zeros(rows, n);
    let mut b = DMatrix::zeros(rows, 6);
    for (r, q) in new_q.iter().enumerate() {
        let (x, jr) = point_jacobian(&prep, q, free);
        j.view_mut((3 * r, 0), (3, n)).copy_from(&jr);
        for c in 0..3 {
            b[(3 * r + c, c)] = 1.0;
        }
        // rotation w: w x x
        for (k, e) in [Vector3::x(), Vector3::y(), Vector3::z()]
            .iter()
            .enumerate()
        {
            let v = e.cross(&x);
            for c in 0..3 {
                b[(3 * r + c, 3 + k)] = v[c];
            }
        }
    }
    // Project the rigid motions out: A = J - B (B^T B)^-1 B^T J.
    let btb = b.tr_mul(&b);
    let Some(ch) = btb.cholesky() else {
        return f64::NAN;
    };
    let a = &j - &b * ch.solve(&b.tr_mul(&j));
    let ac = &a * cov;
    (ac.component_mul(&a).sum() / new_q.len() as f64).sqrt()
}
