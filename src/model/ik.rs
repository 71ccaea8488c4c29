//! Numerical inverse kinematics (damped least squares on the analytic q-Jacobian), with
//! joint limits: position + orientation, or position + tool axis for arms with fewer than
//! 6 joints. Used by the simulator and the planner.

use crate::kinematics::Prepared;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

/// What the tool must reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Tool point in the base frame.
    pub position: Vector3<f64>,
    /// Tool orientation (full pose), or only the tool z axis when `axis_only`.
    pub rotation: Matrix3<f64>,
    /// Match only the tool's z axis (for arms with fewer than 6 joints).
    pub axis_only: bool,
}

/// IK failure.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "inverse kinematics did not converge (position error {position:.3e} m, orientation error {angle:.3e} rad)"
)]
pub struct IkError {
    /// Remaining position error.
    pub position: f64,
    /// Remaining orientation error.
    pub angle: f64,
}

fn errors(prep: &Prepared, q: &[f64], t: &Target) -> (DVector<f64>, f64, f64) {
    let pose = prep.pose(q);
    let dp = t.position - pose.position;
    if t.axis_only {
        let z = pose.rotation.column(2).into_owned();
        let zt = t.rotation.column(2).into_owned();
        let e = DVector::from_vec(vec![dp.x, dp.y, dp.z, zt.x - z.x, zt.y - z.y, zt.z - z.z]);
        let ang = z.cross(&zt).norm().atan2(z.dot(&zt));
        (e, dp.norm(), ang)
    } else {
        let m = t.rotation * pose.rotation.transpose();
        // Small angles from the skew part (accurate to roundoff); large ones via the log map.
        let w = if m.trace() > 2.9 {
            Vector3::new(
                m[(2, 1)] - m[(1, 2)],
                m[(0, 2)] - m[(2, 0)],
                m[(1, 0)] - m[(0, 1)],
            ) / 2.0
        } else {
            Rotation3::from_matrix_unchecked(m).scaled_axis()
        };
        (
            DVector::from_vec(vec![dp.x, dp.y, dp.z, w.x, w.y, w.z]),
            dp.norm(),
            w.norm(),
        )
    }
}

/// How far the tool at `q` is from `target` by forward kinematics: (position error in m,
/// orientation error in rad; of the tool z axis alone when `axis_only`).
pub fn miss(prep: &Prepared, q: &[f64], target: &Target) -> (f64, f64) {
    let (_, p, a) = errors(prep, q, target);
    (p, a)
}

/// Solve IK from `seed`, keeping joints within `limits`.
pub fn solve(
    prep: &Prepared,
    limits: &[(Option<f64>, Option<f64>)],
    target: &Target,
    seed: &[f64],
) -> Result<Vec<f64>, IkError> {
    let n = seed.len();
    let mut q = seed.to_vec();
    let clamp = |q: &mut [f64]| {
        for (v, (lo, hi)) in q.iter_mut().zip(limits) {
            if let Some(lo) = lo {
                *v = v.max(*lo);
            }
            if let Some(hi) = hi {
                *v = v.min(*hi);
            }
        }
    };
    clamp(&mut q);
    let mut dqp = vec![0.0; 3 * n];
    let mut dqr = vec![0.0; 3 * n];
    let (mut e, mut ep, mut ea) = errors(prep, &q, target);
    let mut lambda = 1e-3;
    for _ in 0..300 {
        if ep < 1e-15 && ea < 1e-15 {
            return Ok(q);
        }
        let pose = prep.pose_jacobian(&q, &mut [], &mut [], &mut dqp, &mut dqr);
        let z = pose.rotation.column(2).into_owned();
        let mut j = DMatrix::zeros(6, n);
        for k in 0..n {
            for c in 0..3 {
                j[(c, k)] = dqp[c * n + k];
            }
            let w = Vector3::new(dqr[k], dqr[n + k], dqr[2 * n + k]);
            let d = if target.axis_only { w.cross(&z) } else { w };
            for c in 0..3 {
                j[(3 + c, k)] = d[c];
            }
        }
        let jtj = j.tr_mul(&j);
        let g = j.tr_mul(&e);
        let mut improved = false;
        for _ in 0..20 {
            let mut a = jtj.clone();
            for i in 0..n {
                a[(i, i)] += lambda * (1.0 + jtj[(i, i)]);
            }
            let Some(ch) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let dq = ch.solve(&g);
            let mut trial: Vec<f64> = q.iter().zip(dq.iter()).map(|(a, b)| a + b).collect();
            clamp(&mut trial);
            let (e2, ep2, ea2) = errors(prep, &trial, target);
            if e2.norm() < e.norm() {
                q = trial;
                e = e2;
                ep = ep2;
                ea = ea2;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if ep < 1e-11 && ea < 1e-10 {
        Ok(q)
    } else {
        Err(IkError {
            position: ep,
            angle: ea,
        })
    }
}
