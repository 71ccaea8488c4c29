//! The poses of a set of rows with their Jacobians in the SDK layout ([`PoseBuffers`]): the
//! bottom of the problem floor, shared by [`crate::problem`] and the applied model extensions
//! ([`crate::applied`]).

use crate::data::JointRows;
use crate::kinematics::Prepared;
use kincal_plugin_sdk::Poses;

/// The poses of a set of rows with their Jacobians, in the SDK layout.
#[derive(Debug, Default, Clone)]
pub struct PoseBuffers {
    /// Tool points.
    pub position: Vec<[f64; 3]>,
    /// Tool orientations (column-major).
    pub rotation: Vec<[f64; 9]>,
    /// Position Jacobians, `rows x 3 x n_kin`.
    pub dpos: Vec<f64>,
    /// Angular Jacobians, `rows x 3 x n_kin` (empty when `skip_rotation_jacobian`).
    pub drot: Vec<f64>,
    /// Leave `drot` empty (the measurement does not read it:
    /// `Measurement::uses_rotation_jacobian`).
    pub skip_rotation_jacobian: bool,
    /// Whether the last fill computed the Jacobians (else [`PoseBuffers::view`] shows them
    /// empty; their storage is kept for the next fill).
    pub has_jacobians: bool,
}

impl PoseBuffers {
    /// Evaluate the poses (and Jacobians if `jac`) of `q` rows.
    pub fn fill(&mut self, prep: &Prepared, q: &JointRows, jac: bool) {
        self.fill_with(prep, q.len(), |i| q.row(i), jac);
    }

    /// [`PoseBuffers::fill`] of the rows `rows` of `q` only, in that order.
    pub fn fill_rows(&mut self, prep: &Prepared, q: &JointRows, rows: &[usize], jac: bool) {
        self.fill_with(prep, rows.len(), |i| q.row(rows[i]), jac);
    }

    /// Poses (and Jacobians if `jac`) of `n` rows, row `i` having the joint vector `row(i)`.
    fn fill_with<'q>(
        &mut self,
        prep: &Prepared,
        n: usize,
        row: impl Fn(usize) -> &'q [f64] + Sync,
        jac: bool,
    ) {
        let nk = prep.n_params;
        self.position.resize(n, [0.0; 3]);
        self.rotation.resize(n, [0.0; 9]);
        if jac {
            // every entry is written by the pose Jacobian: no zero fill needed on reuse
            if self.dpos.len() != n * 3 * nk {
                self.dpos.clear();
                self.dpos.resize(n * 3 * nk, 0.0);
            }
            if self.skip_rotation_jacobian {
                self.drot.clear();
            } else {
                self.drot.resize(n * 3 * nk, 0.0);
            }
        }
        self.has_jacobians = jac;
        let w = if jac { 3 * nk } else { 0 };
        if n <= PARALLEL_ROWS {
            fill_block(
                prep,
                |i| row(i),
                &mut self.position,
                &mut self.rotation,
                &mut self.dpos,
                &mut self.drot,
                w,
            );
            return;
        }
        // Fixed blocks of rows, filled in parallel: every row is independent, so the
        // buffers hold the same bits for any number of threads.
        use rayon::prelude::*;
        let mut blocks = Vec::with_capacity(n.div_ceil(POSE_BLOCK));
        let (mut pos, mut rot) = (&mut self.position[..], &mut self.rotation[..]);
        let (mut dp, mut dr) = (&mut self.dpos[..], &mut self.drot[..]);
        let mut start = 0;
        while !pos.is_empty() {
            let b = POSE_BLOCK.min(pos.len());
            let (p0, p1) = std::mem::take(&mut pos).split_at_mut(b);
            let (r0, r1) = std::mem::take(&mut rot).split_at_mut(b);
            let (d0, d1) = std::mem::take(&mut dp).split_at_mut(b * w);
            // (the length before the take: `take` empties `dr` before an argument is read)
            let e = (b * w).min(dr.len());
            let (e0, e1) = std::mem::take(&mut dr).split_at_mut(e);
            blocks.push((start, p0, r0, d0, e0));
            (pos, rot, dp, dr) = (p1, r1, d1, e1);
            start += b;
        }
        let row = &row;
        blocks
            .into_par_iter()
            .for_each(|(s, p, r, d, e)| fill_block(prep, |i| row(s + i), p, r, d, e, w));
    }

    /// Move the poses from the TCP to the tip frame (for a measurement that does not use the
    /// tool, `Measurement::uses_tool`): `p - R tcp` with the Jacobians
    /// `dp_k - w_k x (R tcp)` (`w_k` the angular Jacobian column) and zero columns for the
    /// tool parameters `tool` themselves; `width` is the Jacobian width. Needs the angular
    /// Jacobians when the Jacobians are filled (`skip_rotation_jacobian` false).
    pub fn to_tip(&mut self, tcp: [f64; 3], tool: [usize; 3], width: usize) {
        let tcp = nalgebra::Vector3::from(tcp);
        let jac = self.has_jacobians && !self.dpos.is_empty();
        for r in 0..self.position.len() {
            let rot = nalgebra::Matrix3::from_column_slice(&self.rotation[r]);
            let o = rot * tcp;
            for c in 0..3 {
                self.position[r][c] -= o[c];
            }
            if !jac || self.drot.len() != self.dpos.len() {
                continue;
            }
            let base = r * 3 * width;
            for k in 0..width {
                let w = nalgebra::Vector3::new(
                    self.drot[base + k],
                    self.drot[base + width + k],
                    self.drot[base + 2 * width + k],
                );
                let d = w.cross(&o);
                for c in 0..3 {
                    self.dpos[base + c * width + k] -= d[c];
                }
            }
            for &k in &tool {
                for c in 0..3 {
                    self.dpos[base + c * width + k] = 0.0;
                    self.drot[base + c * width + k] = 0.0;
                }
            }
        }
    }

    /// The SDK view.
    pub fn view(&self, n_kin: usize) -> Poses<'_> {
        Poses {
            rows: self.position.len(),
            n_kin,
            position: &self.position,
            rotation: &self.rotation,
            dpos: if self.has_jacobians { &self.dpos } else { &[] },
            drot: if self.has_jacobians { &self.drot } else { &[] },
        }
    }
}

/// Rows above which [`PoseBuffers::fill`] evaluates blocks of rows in parallel (rayon,
/// `RAYON_NUM_THREADS`); small problems do not pay for threads.
pub const PARALLEL_ROWS: usize = 2000;

/// Rows per parallel block of [`PoseBuffers::fill`].
const POSE_BLOCK: usize = 512;

/// Poses (and, if `w = 3 n_kin > 0`, Jacobians) of the rows `row(0..position.len())` into
/// the given slices.
fn fill_block<'q>(
    prep: &Prepared,
    row: impl Fn(usize) -> &'q [f64],
    position: &mut [[f64; 3]],
    rotation: &mut [[f64; 9]],
    dpos: &mut [f64],
    drot: &mut [f64],
    w: usize,
) {
    // without the angular Jacobians: one row's scratch for them
    let mut scratch = if drot.is_empty() {
        vec![0.0; w]
    } else {
        Vec::new()
    };
    for r in 0..position.len() {
        let qr = row(r);
        let pose = if w > 0 {
            let dp = &mut dpos[r * w..(r + 1) * w];
            let dr = if scratch.is_empty() {
                &mut drot[r * w..(r + 1) * w]
            } else {
                &mut scratch[..]
            };
            prep.pose_jacobian(qr, dp, dr, &mut [], &mut [])
        } else {
            prep.pose(qr)
        };
        position[r] = pose.position.into();
        rotation[r].copy_from_slice(pose.rotation.as_slice());
    }
}
