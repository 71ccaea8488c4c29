//! Helpers for testing measurements: pseudo-random poses with Jacobians and the comparison
//! of block evaluation ([`crate::Measurement::evaluate_block`]) with whole evaluation.

use crate::{Measurement, Output, PluginError, Poses, evaluate_by_blocks};

/// Poses of `rows` rows owned by the test (the layout of [`Poses`]).
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedPoses {
    /// Number of kinematic parameters.
    pub n_kin: usize,
    /// Tool points.
    pub position: Vec<[f64; 3]>,
    /// Tool orientations (column-major rotation matrices).
    pub rotation: Vec<[f64; 9]>,
    /// Position Jacobians, `rows x 3 x n_kin`.
    pub dpos: Vec<f64>,
    /// Angular Jacobians, `rows x 3 x n_kin`.
    pub drot: Vec<f64>,
}

impl OwnedPoses {
    /// Deterministic pseudo-random poses (points within a metre, proper rotations, Jacobian
    /// entries in `[-1, 1)`) from `seed`.
    pub fn random(rows: usize, n_kin: usize, seed: u64) -> OwnedPoses {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            // xorshift64*: plenty for test data
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let v = state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
            v as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let mut position = Vec::with_capacity(rows);
        let mut rotation = Vec::with_capacity(rows);
        for _ in 0..rows {
            position.push([next(), next(), next()]);
            // a rotation from a (non-normalised) quaternion
            let (w, x, y, z) = (next(), next(), next(), next());
            let n = (w * w + x * x + y * y + z * z).sqrt().max(1e-3);
            let (w, x, y, z) = (w / n, x / n, y / n, z / n);
            rotation.push([
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y + w * z),
                2.0 * (x * z - w * y),
                2.0 * (x * y - w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z + w * x),
                2.0 * (x * z + w * y),
                2.0 * (y * z - w * x),
                1.0 - 2.0 * (x * x + y * y),
            ]);
        }
        let dpos = (0..rows * 3 * n_kin).map(|_| next()).collect();
        let drot = (0..rows * 3 * n_kin).map(|_| next()).collect();
        OwnedPoses {
            n_kin,
            position,
            rotation,
            dpos,
            drot,
        }
    }

    /// The SDK view (with the Jacobians when `jac`).
    pub fn view(&self, jac: bool) -> Poses<'_> {
        Poses {
            rows: self.position.len(),
            n_kin: self.n_kin,
            position: &self.position,
            rotation: &self.rotation,
            dpos: if jac { &self.dpos } else { &[] },
            drot: if jac { &self.drot } else { &[] },
        }
    }
}

/// Largest absolute difference between the whole evaluation of `m` ([`Measurement::evaluate`])
/// and its evaluation block by block ([`evaluate_by_blocks`]) at `poses` and `own`: residuals
/// and both Jacobians, and the residuals of an evaluation without Jacobians. An error if `m`
/// declares no blocks, or if either evaluation fails.
pub fn block_difference(
    m: &dyn Measurement,
    poses: &OwnedPoses,
    own: &[f64],
) -> Result<f64, PluginError> {
    if m.blocks().is_empty() {
        return Err(PluginError::Other(
            "the measurement declares no blocks".into(),
        ));
    }
    let n = m.residual_count();
    let (nk, no) = (poses.n_kin, own.len());
    let run = |blocks: bool, jac: bool| -> Result<[Vec<f64>; 3], PluginError> {
        let mut r = vec![0.0; n];
        let mut jk = vec![0.0; if jac { n * nk } else { 0 }];
        let mut jo = vec![0.0; if jac { n * no } else { 0 }];
        let out = Output {
            residuals: &mut r,
            jac_kin: jac.then_some(&mut jk[..]),
            jac_own: jac.then_some(&mut jo[..]),
        };
        let view = poses.view(jac);
        if blocks {
            evaluate_by_blocks(m, &view, own, out)?;
        } else {
            m.evaluate(&view, own, out)?;
        }
        Ok([r, jk, jo])
    };
    let mut worst: f64 = 0.0;
    for jac in [true, false] {
        let (a, b) = (run(false, jac)?, run(true, jac)?);
        // a comparison of zeros would show nothing
        if a[0].iter().all(|v| *v == 0.0) || (jac && a[1].iter().chain(&a[2]).all(|v| *v == 0.0)) {
            return Err(PluginError::Other(
                "the whole evaluation gave only zeros: nothing to compare".into(),
            ));
        }
        for (x, y) in a.iter().zip(&b) {
            for (u, v) in x.iter().zip(y) {
                worst = worst.max((u - v).abs());
            }
        }
    }
    Ok(worst)
}
