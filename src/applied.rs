//! The model extensions applied to a problem ([`Applied`]): the load of every row, the joint
//! corrections `dq` and their columns `d pose / d p_ext`. On the problem floor, below
//! [`crate::problem`] (which evaluates its rows through it) and above [`crate::poses`];
//! the factories and the set-up of extensions are in [`crate::extension`].

use crate::data::JointRows;
use crate::kinematics::{JointTrig, KinematicModel, Prepared};
use crate::poses::{PARALLEL_ROWS, PoseBuffers};
use kincal_plugin_sdk::extension::frames_len;
use kincal_plugin_sdk::{ExtensionOutput, ExtensionRows, ModelExtension, PluginError};
use std::sync::Arc;

/// One extension of a problem.
pub struct Active {
    /// Index of its block among the run's measurements (its instance).
    pub index: usize,
    /// Block name.
    pub name: String,
    /// Type name.
    pub type_name: String,
    /// The extension.
    pub extension: Arc<dyn ModelExtension>,
    /// Index of its first parameter in the problem's parameters (contiguous).
    pub own_start: usize,
    /// Number of parameters.
    pub own_len: usize,
    /// Per measurement instance: the load of every row (`None`: not applied).
    pub load: Vec<Option<Vec<f64>>>,
}

/// The extensions of a problem.
#[derive(Default)]
pub struct Applied {
    /// The extensions in config order.
    pub list: Vec<Active>,
}

impl Applied {
    /// Whether any extension applies to measurement `k`.
    pub fn applies(&self, k: usize) -> bool {
        self.list
            .iter()
            .any(|a| a.load.get(k).is_some_and(|l| l.is_some()))
    }

    /// Parameter indices of every extension's own parameters, ascending.
    pub fn params(&self) -> Vec<usize> {
        let mut idx: Vec<usize> = (self.list.iter())
            .flat_map(|a| a.own_start..a.own_start + a.own_len)
            .collect();
        idx.sort_unstable();
        idx
    }

    /// Parameter indices of the extra pose-Jacobian columns of measurement `k`, in order.
    pub fn columns(&self, k: usize) -> Vec<usize> {
        (self.list.iter())
            .filter(|a| a.load.get(k).is_some_and(|l| l.is_some()))
            .flat_map(|a| a.own_start..a.own_start + a.own_len)
            .collect()
    }

    /// Joint corrections `sum_e dq_e` of measurement `k`'s rows `q` at full parameters `x`
    /// (and, if `jac`, the per-row `d dq / d p_ext` for [`Applied::columns`], row-major
    /// `rows x n_joints x columns`). With `rows`, of those rows of `q` only (indices into the
    /// instance rows, in that order; `q` is then every row of the instance).
    #[allow(clippy::too_many_arguments)]
    pub fn corrections(
        &self,
        k: usize,
        model: &KinematicModel,
        prep: &Prepared,
        q: &JointRows,
        rows: Option<&[usize]>,
        x: &[f64],
        jac: bool,
    ) -> Result<(Vec<f64>, Vec<f64>, usize), PluginError> {
        let (q, loads) = self.subset(k, q, rows);
        let which: Vec<(&Active, &[f64])> = loads.iter().map(|(a, l)| (*a, &l[..])).collect();
        corrections_of(&which, model, prep, q.as_flat(), x, jac)
    }

    /// The rows `rows` of measurement `k` (all when `None`): their joint vectors and, per
    /// extension applied to `k`, their loads.
    #[allow(clippy::type_complexity)]
    fn subset<'a>(
        &'a self,
        k: usize,
        q: &'a JointRows,
        rows: Option<&[usize]>,
    ) -> (
        std::borrow::Cow<'a, JointRows>,
        Vec<(&'a Active, std::borrow::Cow<'a, [f64]>)>,
    ) {
        use std::borrow::Cow;
        let loads = (self.list.iter()).filter_map(|a| match a.load.get(k) {
            Some(Some(l)) => Some((a, l.as_slice())),
            _ => None,
        });
        match rows {
            None => (
                Cow::Borrowed(q),
                loads.map(|(a, l)| (a, Cow::Borrowed(l))).collect(),
            ),
            Some(rows) => (
                Cow::Owned(q.select(rows)),
                loads
                    .map(|(a, l)| (a, Cow::Owned(rows.iter().map(|&r| l[r]).collect())))
                    .collect(),
            ),
        }
    }

    /// Joint vectors `q + sum_e dq_e(q)` of rows outside the problem (a held-out set, joint
    /// targets) with every extension, the loads from [`ModelExtension::load`] of `set` /
    /// `series` and each row's payload (kg; `payload[r]`, from a `payload` column; `None`:
    /// the extension's own `payload` / `series_payload`); `x` holds the kinematic parameters
    /// first and the extension parameters at their `own_start`.
    pub fn correct_rows(
        &self,
        model: &KinematicModel,
        x: &[f64],
        set: &str,
        series: &str,
        q: &[Vec<f64>],
        payload: Option<&[f64]>,
    ) -> Result<Vec<Vec<f64>>, PluginError> {
        if payload.is_some_and(|p| p.len() != q.len()) {
            return Err(PluginError::Data(format!(
                "{} payloads for {} joint rows",
                payload.map_or(0, <[f64]>::len),
                q.len()
            )));
        }
        let mut loads = Vec::new();
        for a in &self.list {
            let l: Vec<f64> = (0..q.len())
                .map(|r| a.extension.load(set, series, payload.map(|p| p[r])))
                .collect::<Result<_, _>>()?;
            loads.push(l);
        }
        self.correct_loaded(model, x, q, &loads)
    }

    /// [`Applied::correct_rows`] with one payload (kg) for every row.
    pub fn correct_rows_with(
        &self,
        model: &KinematicModel,
        x: &[f64],
        set: &str,
        series: &str,
        q: &[Vec<f64>],
        payload: Option<f64>,
    ) -> Result<Vec<Vec<f64>>, PluginError> {
        let mut loads = Vec::new();
        for a in &self.list {
            let l = a.extension.load(set, series, payload)?;
            loads.push(vec![l; q.len()]);
        }
        self.correct_loaded(model, x, q, &loads)
    }

    /// The rows `q` corrected with the loads of each extension (`loads[e][r]`).
    fn correct_loaded(
        &self,
        model: &KinematicModel,
        x: &[f64],
        q: &[Vec<f64>],
        loads: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, PluginError> {
        let which: Vec<(&Active, &[f64])> = self
            .list
            .iter()
            .zip(loads)
            .map(|(a, l)| (a, l.as_slice()))
            .collect();
        let prep = model.prepare(&x[..model.n_params()]);
        let nj = model.dof();
        if q.iter().any(|r| r.len() != nj) {
            return Err(PluginError::Data(format!(
                "a joint row without exactly {nj} values"
            )));
        }
        let flat: Vec<f64> = q.iter().flatten().copied().collect();
        let (dq, _, _) = corrections_of(&which, model, &prep, &flat, x, false)?;
        Ok(q.iter()
            .enumerate()
            .map(|(r, qr)| qr.iter().zip(&dq[r * nj..]).map(|(a, b)| a + b).collect())
            .collect())
    }
    /// Effective joint vectors of measurement `k` (its rows `q`) at full parameters `x`.
    pub fn effective_q(
        &self,
        k: usize,
        model: &KinematicModel,
        prep: &Prepared,
        q: &JointRows,
        x: &[f64],
    ) -> Result<JointRows, PluginError> {
        let (dq, _, _) = self.corrections(k, model, prep, q, None, x, false)?;
        Ok(corrected(q, &dq))
    }

    /// Poses of measurement `k` at `q_eff` with `n_kin + columns(k)` Jacobian columns when
    /// `jac`. Returns the Jacobian width. With `rows`, of those rows of `q` only (indices
    /// into the instance rows `q`, in that order: a block of the measurement). Rows are
    /// processed in fixed blocks (in parallel above [`PARALLEL_ROWS`] rows;
    /// every row is independent, so the result has the same bits for any thread count), the
    /// corrections in chunks of 32 rows whose buffers stay in cache and are reused (no
    /// allocation per row).
    #[allow(clippy::too_many_arguments)]
    pub fn fill(
        &self,
        k: usize,
        model: &KinematicModel,
        prep: &Prepared,
        q: &JointRows,
        rows: Option<&[usize]>,
        x: &[f64],
        jac: bool,
        buf: &mut PoseBuffers,
    ) -> Result<usize, PluginError> {
        let (nk, nj) = (prep.n_params, prep.n_joints);
        let (q, loads) = self.subset(k, q, rows);
        let q = &*q;
        let which: Vec<(&Active, &[f64])> = loads.iter().map(|(a, l)| (*a, &l[..])).collect();
        let ne: usize = which.iter().map(|(a, _)| a.own_len).sum();
        let w = if jac { nk + ne } else { 0 };
        let n = q.len();
        buf.position.resize(n, [0.0; 3]);
        buf.rotation.resize(n, [0.0; 9]);
        let rot_jac = jac && !buf.skip_rotation_jacobian;
        if jac {
            // every entry is written below: no zero fill on reuse
            if buf.dpos.len() != n * 3 * w {
                buf.dpos.clear();
                buf.dpos.resize(n * 3 * w, 0.0);
            }
            if rot_jac {
                buf.drot.resize(n * 3 * w, 0.0);
            } else {
                buf.drot.clear();
            }
        }
        let block = |b0: usize,
                     pos: &mut [[f64; 3]],
                     rot: &mut [[f64; 9]],
                     dpos: &mut [f64],
                     drot: &mut [f64]|
         -> Result<(), PluginError> {
            let mut work = Work::default();
            // the angular Jacobian rows when the measurement does not read them
            let mut dr = if rot_jac {
                Vec::new()
            } else {
                vec![0.0; 3 * w]
            };
            let (mut dqp, mut dqr) = (vec![0.0; 3 * nj], vec![0.0; 3 * nj]);
            let mut qe = vec![0.0; nj];
            let mut wc: Vec<(&Active, &[f64])> = Vec::with_capacity(which.len());
            let mut c0 = 0;
            while c0 < pos.len() {
                let c1 = (c0 + CHUNK).min(pos.len());
                let qc = q.flat_rows(b0 + c0..b0 + c1);
                wc.clear();
                wc.extend((which.iter()).map(|(a, l)| (*a, &l[b0 + c0..b0 + c1])));
                work.correct(&wc, model, prep, qc, x, jac)?;
                for (i, qr) in qc.chunks_exact(nj).enumerate() {
                    let r = c0 + i;
                    let dqi = &work.dq[i * nj..(i + 1) * nj];
                    for j in 0..nj {
                        qe[j] = qr[j] + dqi[j];
                    }
                    // the joint sines and cosines of the frames walk at `q`, if there was one
                    let trig = work.trig.get(i * nj..(i + 1) * nj).unwrap_or(&[]);
                    if !jac {
                        let pose = if trig.is_empty() {
                            prep.pose(&qe)
                        } else {
                            prep.pose_near(qr, dqi, &qe, trig)
                        };
                        pos[r] = pose.position.into();
                        rot[r].copy_from_slice(pose.rotation.as_slice());
                        continue;
                    }
                    // the kinematic columns straight into the row's `3 x w` block (the
                    // extension columns after them are written by `columns3`)
                    let rows = r * 3 * w..(r + 1) * 3 * w;
                    let dpr = &mut dpos[rows.clone()];
                    let drr = if rot_jac {
                        &mut drot[rows.clone()]
                    } else {
                        &mut dr[..]
                    };
                    let pose = if trig.is_empty() {
                        prep.pose_jacobian_strided(&qe, w, dpr, drr, &mut dqp, &mut dqr)
                    } else {
                        prep.pose_jacobian_near_strided(
                            qr, dqi, &qe, trig, w, dpr, drr, &mut dqp, &mut dqr,
                        )
                    };
                    pos[r] = pose.position.into();
                    rot[r].copy_from_slice(pose.rotation.as_slice());
                    work.columns3(i, nj, &dqp, nk, w, &mut dpos[rows.clone()]);
                    if rot_jac {
                        work.columns3(i, nj, &dqr, nk, w, &mut drot[rows]);
                    }
                }
                c0 = c1;
            }
            Ok(())
        };
        let mut blocks = Vec::with_capacity(n.div_ceil(BLOCK));
        let (mut pos, mut rot) = (&mut buf.position[..], &mut buf.rotation[..]);
        let (mut dp, mut dr) = (&mut buf.dpos[..], &mut buf.drot[..]);
        let mut b0 = 0;
        while !pos.is_empty() {
            let b = BLOCK.min(pos.len());
            let (p0, p1) = std::mem::take(&mut pos).split_at_mut(b);
            let (r0, r1) = std::mem::take(&mut rot).split_at_mut(b);
            let db = (b * 3 * w).min(dp.len());
            let (d0, d1) = std::mem::take(&mut dp).split_at_mut(db);
            let eb = (b * 3 * w).min(dr.len());
            let (e0, e1) = std::mem::take(&mut dr).split_at_mut(eb);
            blocks.push((b0, p0, r0, d0, e0));
            (pos, rot, dp, dr) = (p1, r1, d1, e1);
            b0 += b;
        }
        if n > PARALLEL_ROWS {
            use rayon::prelude::*;
            let results: Vec<Result<(), PluginError>> = blocks
                .into_par_iter()
                .map(|(b0, p, r, d, e)| block(b0, p, r, d, e))
                .collect();
            results.into_iter().collect::<Result<(), _>>()?;
        } else {
            for (b0, p, r, d, e) in blocks {
                block(b0, p, r, d, e)?;
            }
        }
        Ok(if jac { w } else { nk })
    }
}

/// Rows per block of [`Applied::fill`] (the unit of parallel work).
const BLOCK: usize = 256;

/// Rows per chunk of the corrections in a block of [`Applied::fill`]: the joint frames and
/// the dense `d dq / d p_ext` of a chunk stay in the core's cache.
const CHUNK: usize = 32;

/// Reusable buffers of the corrections of a chunk of rows.
#[derive(Default)]
struct Work {
    /// Joint frames, `rows x frames_len(n_joints)` (when an extension needs them).
    frames: Vec<f64>,
    /// With the frames: the revolute joints' angles at `q` with their sines and cosines,
    /// `rows x n_joints` (empty without frames), for the pose walk at `q + dq`.
    trig: Vec<JointTrig>,
    /// `sum_e dq_e`, `rows x n_joints`.
    dq: Vec<f64>,
    /// `dq` of the second and later extensions before it is added.
    d: Vec<f64>,
    /// Per extension: `d dq / d p_ext`, `rows x n_joints x own_len` (as the SDK lays it out).
    jac: Vec<Vec<f64>>,
    /// Per extension, its parameters' count.
    own: Vec<usize>,
    /// Per extension column (all extensions in order): the joints whose `d dq / d p` is not
    /// zero on some row of the chunk, as ranges `ptr[c]..ptr[c + 1]` of `joints`.
    ptr: Vec<usize>,
    /// See `ptr`.
    joints: Vec<usize>,
    /// Scratch of the non-zero pattern of one extension, `n_joints x own_len` (the OR of the
    /// values' bits without the sign, over the rows).
    mask: Vec<u64>,
    /// Scratch of the finite check of one extension, `n_joints x own_len` (the sum of
    /// `v * 0` over the rows: zero exactly when every value is finite).
    nan: Vec<f64>,
}

impl Work {
    /// Corrections (and, if `jac`, their parameter Jacobians with their non-zero joints) of
    /// rows `q` (row-major, `n_joints` values per row) by the extensions `which` (each with
    /// the loads of the rows).
    fn correct(
        &mut self,
        which: &[(&Active, &[f64])],
        model: &KinematicModel,
        prep: &Prepared,
        q: &[f64],
        x: &[f64],
        jac: bool,
    ) -> Result<(), PluginError> {
        let nj = model.dof();
        let n = q.len().checked_div(nj).unwrap_or(0);
        self.dq.clear();
        self.dq.resize(n * nj, 0.0);
        self.jac.resize_with(which.len(), Vec::new);
        self.own.clear();
        let mut have_frames = false;
        for (e, &(a, load)) in which.iter().enumerate() {
            let needs = a.extension.needs_frames();
            if needs && !have_frames {
                let fl = frames_len(nj);
                // every value is written (`trig`: of every revolute joint; a prismatic one's
                // is never read): no zero fill on reuse
                self.frames.resize(n * fl, 0.0);
                self.trig.resize(n * nj, JointTrig::default());
                for (r, qr) in q.chunks_exact(nj).enumerate() {
                    model.extension_frames_trig(
                        prep,
                        qr,
                        &mut self.frames[r * fl..(r + 1) * fl],
                        &mut self.trig[r * nj..(r + 1) * nj],
                    );
                }
                have_frames = true;
            }
            let rows = ExtensionRows {
                rows: n,
                n_joints: nj,
                q,
                load,
                frames: if needs { &self.frames } else { &[] },
                tool: model.tool_params.map(|i| x[i]),
            };
            let j = &mut self.jac[e];
            j.clear();
            if jac {
                j.resize(n * nj * a.own_len, 0.0);
            }
            // the first extension writes `dq` itself (`0 + d` is `d`), later ones are added
            let d = if e == 0 {
                &mut self.dq
            } else {
                self.d.clear();
                self.d.resize(n * nj, 0.0);
                &mut self.d
            };
            a.extension.correct(
                &rows,
                &x[a.own_start..a.own_start + a.own_len],
                ExtensionOutput {
                    dq: d,
                    jac_own: jac.then_some(&mut j[..]),
                    jac_q: None,
                },
            )?;
            if e > 0 {
                for (t, v) in self.dq.iter_mut().zip(&self.d) {
                    *t += v;
                }
            }
            self.own.push(a.own_len);
        }
        if !have_frames {
            self.trig.clear();
        }
        let mut finite = all_finite(&self.dq);
        if jac {
            self.ptr.clear();
            self.joints.clear();
            self.ptr.push(0);
            for (jm, &ne) in self.jac.iter().zip(&self.own) {
                // `(j, c)` is non-zero on some row and every value is finite: one pass over
                // the rows in memory order, lane-wise (`bits << 1` drops the sign, so it is
                // zero exactly for +-0; `v * 0` is +-0 for a finite `v`, NaN otherwise)
                let cells = nj * ne;
                self.mask.clear();
                self.mask.resize(cells, 0);
                self.nan.clear();
                self.nan.resize(cells, 0.0);
                for row in jm.chunks_exact(cells.max(1)) {
                    for ((m, z), v) in self.mask.iter_mut().zip(&mut self.nan).zip(row) {
                        *m |= v.to_bits() << 1;
                        *z += v * 0.0;
                    }
                }
                finite &= self.nan.iter().all(|z| *z == 0.0);
                for c in 0..ne {
                    self.joints
                        .extend((0..nj).filter(|j| self.mask[j * ne + c] != 0));
                    self.ptr.push(self.joints.len());
                }
            }
        } else {
            finite &= self.jac.iter().all(|j| all_finite(j));
        }
        if !finite {
            return Err(PluginError::Other(
                "a model extension produced a non-finite correction".into(),
            ));
        }
        Ok(())
    }

    /// The extension columns of row `r` of the chunk for the three components of a pose
    /// Jacobian (`a`: `3 x n_joints` row-major, `d pose_c / d q`):
    /// `out[c * w + nk + k] = sum_j a[c][j] (d dq_j / d p_k)`, the joints in order (the terms
    /// of joints whose derivative is zero on every row of the chunk are left out: adding
    /// `a * 0` changes no value). `out` is the row's `3 x w` block.
    #[inline]
    fn columns3(&self, r: usize, nj: usize, a: &[f64], nk: usize, w: usize, out: &mut [f64]) {
        let (a0, a1, a2) = (&a[..nj], &a[nj..2 * nj], &a[2 * nj..3 * nj]);
        let (o0, rest) = out.split_at_mut(w);
        let (o1, o2) = rest.split_at_mut(w);
        let (o0, o1, o2) = (&mut o0[nk..], &mut o1[nk..], &mut o2[nk..w]);
        let mut col = 0;
        for (jm, &ne) in self.jac.iter().zip(&self.own) {
            let jr = &jm[r * nj * ne..(r + 1) * nj * ne];
            for c in 0..ne {
                let (mut t0, mut t1, mut t2) = (0.0, 0.0, 0.0);
                for &j in &self.joints[self.ptr[col]..self.ptr[col + 1]] {
                    let v = jr[j * ne + c];
                    t0 += a0[j] * v;
                    t1 += a1[j] * v;
                    t2 += a2[j] * v;
                }
                (o0[col], o1[col], o2[col]) = (t0, t1, t2);
                col += 1;
            }
        }
    }
}

/// Whether every value of `v` is finite (branch-free within blocks of 256, so it
/// vectorises).
fn all_finite(v: &[f64]) -> bool {
    (v.chunks(256)).all(|c| c.iter().fold(true, |ok, x| ok & x.is_finite()))
}

/// `q + dq` (`dq` row-major like `q`).
fn corrected(q: &JointRows, dq: &[f64]) -> JointRows {
    let flat = q.as_flat().iter().zip(dq).map(|(a, b)| a + b).collect();
    JointRows::from_flat(q.dof(), flat).unwrap_or_else(|| q.clone())
}

/// Joint corrections of rows `flat` (row-major, the model's `dof` values per row) by the
/// extensions `which` (each with the loads of the rows), and, if `jac`, `d dq / d p_ext` of
/// all of them, `rows x n_joints x columns`.
fn corrections_of(
    which: &[(&Active, &[f64])],
    model: &KinematicModel,
    prep: &Prepared,
    flat: &[f64],
    x: &[f64],
    jac: bool,
) -> Result<(Vec<f64>, Vec<f64>, usize), PluginError> {
    let nj = model.dof();
    let n = flat.len().checked_div(nj).unwrap_or(0);
    let mut work = Work::default();
    work.correct(which, model, prep, flat, x, jac)?;
    let cols: usize = work.own.iter().sum();
    let mut jo = Vec::new();
    if jac {
        jo.resize(n * nj * cols, 0.0);
        let mut c0 = 0;
        for (j, &ne) in work.jac.iter().zip(&work.own) {
            for rj in 0..n * nj {
                jo[rj * cols + c0..rj * cols + c0 + ne].copy_from_slice(&j[rj * ne..(rj + 1) * ne]);
            }
            c0 += ne;
        }
    }
    Ok((work.dq, jo, cols))
}
