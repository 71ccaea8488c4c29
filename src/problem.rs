//! A calibration problem: a kinematic model, its parameters and the measurements of a run,
//! evaluated into one stacked residual vector and its Jacobian.

use crate::kinematics::{KinematicModel, Prepared};
use crate::params::ParamSet;
use kincal_plugin_sdk::{Gauge, Measurement, Output, PluginError, Poses, ResidualGroup};
use nalgebra::{DMatrix, DVector};

/// One measurement of a run with its data rows.
pub struct Instance {
    /// Name from the config (`name:`), prefix of its own parameters.
    pub name: String,
    /// Type (`probe-point`, `distance`, ...).
    pub type_name: String,
    /// The measurement.
    pub measurement: Box<dyn Measurement>,
    /// Joint vectors of its rows (model joint order, SI).
    pub q: Vec<Vec<f64>>,
    /// Provenance of each row (`file:line`, or an MCAP dwell), for reports.
    pub origin: Vec<String>,
    /// Index of its first own parameter in the run's parameter set.
    pub own_start: usize,
    /// Number of own parameters.
    pub own_len: usize,
    /// Offset of its residuals in the stacked vector.
    pub res_start: usize,
}

/// Errors while evaluating a problem.
#[derive(Debug, thiserror::Error)]
pub enum ProblemError {
    /// A measurement failed.
    #[error("measurement `{name}`: {source}")]
    Measurement {
        /// Measurement name.
        name: String,
        /// Cause.
        source: PluginError,
    },
    /// A residual or Jacobian entry is not finite.
    #[error("measurement `{name}` produced a non-finite residual or Jacobian")]
    NonFinite {
        /// Measurement name.
        name: String,
    },
}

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
    pub fn fill(&mut self, prep: &Prepared, q: &[Vec<f64>], jac: bool) {
        let n = q.len();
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
                q,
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
        let (mut qs, mut pos, mut rot) = (q, &mut self.position[..], &mut self.rotation[..]);
        let (mut dp, mut dr) = (&mut self.dpos[..], &mut self.drot[..]);
        while !qs.is_empty() {
            let b = POSE_BLOCK.min(qs.len());
            let (q0, q1) = qs.split_at(b);
            let (p0, p1) = std::mem::take(&mut pos).split_at_mut(b);
            let (r0, r1) = std::mem::take(&mut rot).split_at_mut(b);
            let (d0, d1) = std::mem::take(&mut dp).split_at_mut(b * w);
            // (the length before the take: `take` empties `dr` before an argument is read)
            let e = (b * w).min(dr.len());
            let (e0, e1) = std::mem::take(&mut dr).split_at_mut(e);
            blocks.push((q0, p0, r0, d0, e0));
            (qs, pos, rot, dp, dr) = (q1, p1, r1, d1, e1);
        }
        blocks
            .into_par_iter()
            .for_each(|(q, p, r, d, e)| fill_block(prep, q, p, r, d, e, w));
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

/// Poses (and, if `w = 3 n_kin > 0`, Jacobians) of the rows `q` into the given slices.
fn fill_block(
    prep: &Prepared,
    q: &[Vec<f64>],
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
    for (r, qr) in q.iter().enumerate() {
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

/// A calibration problem.
pub struct Problem {
    /// The kinematic model (its parameters are the first `n_kin` of `params`).
    pub model: KinematicModel,
    /// All parameters: kinematic, then each measurement's own.
    pub params: ParamSet,
    /// The measurements.
    pub instances: Vec<Instance>,
    /// Total residual count.
    pub n_residuals: usize,
    /// Model extensions ([`crate::extension`]): rows are evaluated at `q + sum dq_ext(q)` and
    /// their poses get extra Jacobian columns for the extension parameters.
    pub extensions: Option<crate::extension::Applied>,
    /// Buffers of the last evaluation (poses, measurement Jacobians), reused by the next one
    /// so that large problems do not fault in fresh pages every iteration.
    scratch: std::sync::Mutex<Scratch>,
}

/// Reusable evaluation buffers of a [`Problem`].
#[derive(Default)]
struct Scratch {
    poses: PoseBuffers,
    jk: Vec<f64>,
    jo: Vec<f64>,
}

impl Problem {
    /// Take the reusable buffers (fresh ones if another evaluation holds them).
    fn take_scratch(&self) -> Scratch {
        self.scratch
            .lock()
            .map(|mut s| std::mem::take(&mut *s))
            .unwrap_or_default()
    }

    /// Give the buffers back for the next evaluation.
    fn put_scratch(&self, s: Scratch) {
        if let Ok(mut g) = self.scratch.lock() {
            *g = s;
        }
    }
}

impl Problem {
    /// Assemble a problem; own parameters of the instances are appended to `params`
    /// (which must start with the model's parameters).
    pub fn new(
        model: KinematicModel,
        mut params: ParamSet,
        mut instances: Vec<Instance>,
    ) -> Problem {
        let mut res = 0;
        for inst in &mut instances {
            inst.own_start = params.len();
            let own = inst.measurement.own_params();
            inst.own_len = own.len();
            for spec in own {
                let i = params.push(
                    format!("{}.{}", inst.name, spec.name),
                    spec.unit,
                    spec.nominal,
                );
                if let Some((lo, hi)) = spec.bounds {
                    params.params[i].status = crate::params::Status::Bounded(lo, hi);
                }
            }
            inst.res_start = res;
            res += inst.measurement.residual_count();
        }
        Problem {
            model,
            params,
            instances,
            n_residuals: res,
            extensions: None,
            scratch: Default::default(),
        }
    }

    /// Poses of measurement `k` at full parameters `x` (corrected by the model extensions if
    /// any) into `buf`; returns the width of the pose Jacobians (`n_kin`, plus the extension
    /// parameters of [`crate::extension::Applied::columns`]).
    pub fn fill_poses(
        &self,
        k: usize,
        prep: &Prepared,
        x: &[f64],
        jac: bool,
        buf: &mut PoseBuffers,
    ) -> Result<usize, ProblemError> {
        let q = &self.instances[k].q;
        match self.extensions.as_ref().filter(|d| d.applies(k)) {
            Some(d) => {
                buf.skip_rotation_jacobian =
                    !self.instances[k].measurement.uses_rotation_jacobian();
                let w = d
                    .fill(k, &self.model, prep, q, x, jac, buf)
                    .map_err(|source| ProblemError::Measurement {
                        name: self.instances[k].name.clone(),
                        source,
                    });
                buf.has_jacobians = jac;
                w
            }
            None => {
                buf.skip_rotation_jacobian =
                    !self.instances[k].measurement.uses_rotation_jacobian();
                buf.fill(prep, q, jac);
                Ok(self.n_kin())
            }
        }
    }

    /// Joint vectors of measurement `k` as the kinematics sees them at full parameters `x`
    /// (the encoder readings if an extension fails; evaluation reports that failure).
    pub fn effective_q(&self, k: usize, x: &[f64]) -> std::borrow::Cow<'_, [Vec<f64>]> {
        let q = &self.instances[k].q;
        match self.extensions.as_ref().filter(|d| d.applies(k)) {
            Some(d) => {
                let prep = self.model.prepare(&x[..self.n_kin()]);
                match d.effective_q(k, &self.model, &prep, q, x) {
                    Ok(qe) => std::borrow::Cow::Owned(qe),
                    Err(_) => std::borrow::Cow::Borrowed(q),
                }
            }
            None => std::borrow::Cow::Borrowed(q),
        }
    }

    /// Number of kinematic parameters.
    pub fn n_kin(&self) -> usize {
        self.model.n_params()
    }

    /// The gauge of the run: what every measurement is blind to.
    pub fn gauge(&self) -> Gauge {
        self.instances
            .iter()
            .fold(Gauge::SIMILARITY, |g, i| g.intersect(i.measurement.gauge()))
    }

    /// Residual groups of all measurements, with residual ranges in the stacked vector and
    /// the measurement index.
    pub fn groups(&self) -> Vec<(usize, ResidualGroup)> {
        let mut out = Vec::new();
        for (k, inst) in self.instances.iter().enumerate() {
            for mut g in inst.measurement.groups() {
                g.residuals = g.residuals.start + inst.res_start..g.residuals.end + inst.res_start;
                out.push((k, g));
            }
        }
        out
    }

    /// Evaluate residuals `r` (and the Jacobian `jac`, `n_residuals x n_params`, if given) at
    /// the full parameter vector `x`.
    pub fn evaluate(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: Option<&mut DMatrix<f64>>,
    ) -> Result<(), ProblemError> {
        match jac {
            Some(j) => {
                let cols: Vec<Option<usize>> = (0..self.params.len()).map(Some).collect();
                self.evaluate_columns(x, r, Some((j, &cols)))
            }
            None => self.evaluate_columns(x, r, None),
        }
    }

    /// Like [`Problem::evaluate`], but the Jacobian holds only some parameters: column
    /// `cols[k]` of `jac` receives parameter `k` (`None`: not wanted).
    pub fn evaluate_columns(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: Option<(&mut DMatrix<f64>, &[Option<usize>])>,
    ) -> Result<(), ProblemError> {
        let mut scratch = self.take_scratch();
        let res = self.evaluate_columns_in(x, r, jac, &mut scratch);
        self.put_scratch(scratch);
        res
    }

    fn evaluate_columns_in(
        &self,
        x: &[f64],
        r: &mut [f64],
        mut jac: Option<(&mut DMatrix<f64>, &[Option<usize>])>,
        scratch: &mut Scratch,
    ) -> Result<(), ProblemError> {
        let nk = self.n_kin();
        let prep = self.model.prepare(&x[..nk]);
        let Scratch { poses, jk, jo } = scratch;
        if let Some((j, _)) = jac.as_mut() {
            j.fill(0.0);
        }
        for (ki, inst) in self.instances.iter().enumerate() {
            let m = inst.measurement.residual_count();
            if m == 0 && inst.q.is_empty() {
                // nothing to evaluate (an extension's parameters): keep the pose buffers
                // of the others at their size (no re-zeroing on the next fill)
                continue;
            }
            // `nke > nk`: extension parameter columns after the kinematic ones
            let nke = self.fill_poses(ki, &prep, x, jac.is_some(), poses)?;
            let own = &x[inst.own_start..inst.own_start + inst.own_len];
            let rr = &mut r[inst.res_start..inst.res_start + m];
            rr.iter_mut().for_each(|v| *v = 0.0);
            let err = |source| ProblemError::Measurement {
                name: inst.name.clone(),
                source,
            };
            if let Some((j, cols)) = jac.as_mut() {
                jk.clear();
                jk.resize(m * nke, 0.0);
                jo.clear();
                jo.resize(m * inst.own_len, 0.0);
                inst.measurement
                    .evaluate(
                        &poses.view(nke),
                        own,
                        Output {
                            residuals: rr,
                            jac_kin: Some(jk),
                            jac_own: Some(jo),
                        },
                    )
                    .map_err(err)?;
                let nrows = j.nrows();
                let data = j.as_mut_slice();
                // row-major blocks into the column-major matrix
                // source columns `from..from + count` of `src` go to parameters `first..`
                let mut scatter =
                    |src: &[f64], width: usize, from: usize, count: usize, first: usize| {
                        for k in 0..count {
                            let Some(c) = cols[first + k] else { continue };
                            let col = &mut data
                                [c * nrows + inst.res_start..c * nrows + inst.res_start + m];
                            for (i, v) in col.iter_mut().enumerate() {
                                *v = src[i * width + from + k];
                            }
                        }
                    };
                scatter(jk, nke, 0, nk, 0);
                if let Some(d) = self.extensions.as_ref().filter(|_| nke > nk) {
                    for (e, p) in d.columns(ki).into_iter().enumerate() {
                        scatter(jk, nke, nk + e, 1, p);
                    }
                }
                scatter(jo, inst.own_len, 0, inst.own_len, inst.own_start);
            } else {
                inst.measurement
                    .evaluate(
                        &poses.view(nke),
                        own,
                        Output {
                            residuals: rr,
                            jac_kin: None,
                            jac_own: None,
                        },
                    )
                    .map_err(err)?;
            }
            if rr.iter().any(|v| !v.is_finite()) {
                return Err(ProblemError::NonFinite {
                    name: inst.name.clone(),
                });
            }
        }
        Ok(())
    }

    /// Residuals `r` and the normal equations `(J^T J, J^T r)` of the Jacobian of
    /// [`Problem::evaluate_columns`] with the same column map (`cols[k]`: column of parameter
    /// `k` among `n`), without the dense `n_residuals x n` Jacobian
    /// ([`Problem::fold_jacobian`] over blocks of [`NORMAL_BLOCK`] rows, partial sums added
    /// in order: the same bits for any thread count).
    pub fn normal_equations_columns(
        &self,
        x: &[f64],
        r: &mut [f64],
        cols: &[Option<usize>],
        n: usize,
    ) -> Result<(DMatrix<f64>, DVector<f64>), ProblemError> {
        let parts = self.fold_jacobian(x, r, cols, n, NORMAL_BLOCK, |g, rb| {
            let mut a = vec![0.0; n * n];
            let mut b = vec![0.0; n];
            if n == 0 {
                return (a, b);
            }
            // four rows per pass over the upper triangle (a quarter of its loads and stores)
            let quads = g.chunks_exact(4 * n).zip(rb.chunks_exact(4));
            for (rows, e) in quads {
                let (g0, g1, g2, g3) = (
                    &rows[..n],
                    &rows[n..2 * n],
                    &rows[2 * n..3 * n],
                    &rows[3 * n..],
                );
                for p in 0..n {
                    let (c0, c1, c2, c3) = (g0[p], g1[p], g2[p], g3[p]);
                    if c0 == 0.0 && c1 == 0.0 && c2 == 0.0 && c3 == 0.0 {
                        continue;
                    }
                    let ap = &mut a[p * n..(p + 1) * n];
                    for q in p..n {
                        ap[q] += (c0 * g0[q] + c1 * g1[q]) + (c2 * g2[q] + c3 * g3[q]);
                    }
                    b[p] += (c0 * e[0] + c1 * e[1]) + (c2 * e[2] + c3 * e[3]);
                }
            }
            let done = rb.len() / 4 * 4;
            for (row, &ri) in g[done * n..].chunks_exact(n).zip(&rb[done..]) {
                for p in 0..n {
                    let gp = row[p];
                    if gp == 0.0 {
                        continue;
                    }
                    let ap = &mut a[p * n..(p + 1) * n];
                    for q in p..n {
                        ap[q] += gp * row[q];
                    }
                    b[p] += gp * ri;
                }
            }
            (a, b)
        })?;
        let mut a = vec![0.0; n * n];
        let mut b = vec![0.0; n];
        for (pa, pb) in &parts {
            a.iter_mut().zip(pa).for_each(|(x, y)| *x += y);
            b.iter_mut().zip(pb).for_each(|(x, y)| *x += y);
        }
        let jtj = DMatrix::from_fn(
            n,
            n,
            |p, q| {
                if p <= q { a[p * n + q] } else { a[q * n + p] }
            },
        );
        Ok((jtj, DVector::from_vec(b)))
    }

    /// Residuals `r` at `x`, and `f` applied to consecutive blocks of at most `block` rows of
    /// the Jacobian of [`Problem::evaluate_columns`] (column map `cols` into `n` columns),
    /// each block row-major (`rows x n`) with its residuals; blocks never span two
    /// measurements. Returns the results in row order; the blocks are visited in parallel
    /// (rayon) above [`crate::solver::PARALLEL_RESIDUALS`] rows of a measurement. Only one
    /// measurement's row-major Jacobian is held at a time, never the stacked dense matrix.
    pub fn fold_jacobian<T: Send>(
        &self,
        x: &[f64],
        r: &mut [f64],
        cols: &[Option<usize>],
        n: usize,
        block: usize,
        f: impl Fn(&[f64], &[f64]) -> T + Sync,
    ) -> Result<Vec<T>, ProblemError> {
        let mut scratch = self.take_scratch();
        let res = self.fold_jacobian_in(x, r, cols, n, block, f, &mut scratch);
        self.put_scratch(scratch);
        res
    }

    fn fold_jacobian_in<T: Send>(
        &self,
        x: &[f64],
        r: &mut [f64],
        cols: &[Option<usize>],
        n: usize,
        block: usize,
        f: impl Fn(&[f64], &[f64]) -> T + Sync,
        scratch: &mut Scratch,
    ) -> Result<Vec<T>, ProblemError> {
        use rayon::prelude::*;
        let nk = self.n_kin();
        let prep = self.model.prepare(&x[..nk]);
        let Scratch { poses, jk, jo } = scratch;
        let mut out = Vec::new();
        let block = block.max(1);
        for (ki, inst) in self.instances.iter().enumerate() {
            let m = inst.measurement.residual_count();
            if m == 0 && inst.q.is_empty() {
                continue;
            }
            let nke = self.fill_poses(ki, &prep, x, true, poses)?;
            let own = &x[inst.own_start..inst.own_start + inst.own_len];
            let rr = &mut r[inst.res_start..inst.res_start + m];
            rr.iter_mut().for_each(|v| *v = 0.0);
            jk.clear();
            jk.resize(m * nke, 0.0);
            jo.clear();
            jo.resize(m * inst.own_len, 0.0);
            inst.measurement
                .evaluate(
                    &poses.view(nke),
                    own,
                    Output {
                        residuals: rr,
                        jac_kin: Some(jk),
                        jac_own: Some(jo),
                    },
                )
                .map_err(|source| ProblemError::Measurement {
                    name: inst.name.clone(),
                    source,
                })?;
            if rr.iter().any(|v| !v.is_finite()) {
                return Err(ProblemError::NonFinite {
                    name: inst.name.clone(),
                });
            }
            // (from own Jacobian?, source column, target column), as evaluate_columns scatters
            let mut map: Vec<(bool, usize, usize)> = Vec::new();
            for k in 0..nk {
                if let Some(c) = cols[k] {
                    map.push((false, k, c));
                }
            }
            if let Some(d) = self.extensions.as_ref().filter(|_| nke > nk) {
                for (e, p) in d.columns(ki).into_iter().enumerate() {
                    if let Some(c) = cols.get(p).copied().flatten() {
                        map.push((false, nk + e, c));
                    }
                }
            }
            for k in 0..inst.own_len {
                if let Some(c) = cols[inst.own_start + k] {
                    map.push((true, k, c));
                }
            }
            let (jk, jo, rr, own_len) = (&*jk, &*jo, &*rr, inst.own_len);
            let visit = |s: usize| {
                let e = (s + block).min(m);
                let mut g = vec![0.0; (e - s) * n];
                for (i, row) in (s..e).zip(g.chunks_exact_mut(n.max(1))) {
                    for &(from_own, k, c) in &map {
                        row[c] = if from_own {
                            jo[i * own_len + k]
                        } else {
                            jk[i * nke + k]
                        };
                    }
                }
                f(&g, &rr[s..e])
            };
            let starts: Vec<usize> = (0..m).step_by(block).collect();
            if m > crate::solver::PARALLEL_RESIDUALS {
                out.extend(starts.par_iter().map(|&s| visit(s)).collect::<Vec<T>>());
            } else {
                out.extend(starts.iter().map(|&s| visit(s)));
            }
        }
        Ok(out)
    }

    /// The criterion J (m^2 for point criteria): sum of each measurement's criterion.
    pub fn cost_of(&self, r: &[f64]) -> f64 {
        self.instances
            .iter()
            .map(|i| {
                i.measurement
                    .criterion(&r[i.res_start..i.res_start + i.measurement.residual_count()])
            })
            .sum()
    }

    /// The stacked tool-point Jacobian of every row of every measurement
    /// (`3 * rows x n_kin`) and the tool points, at kinematic parameters `p`.
    pub fn point_jacobian(&self, p: &[f64]) -> (DMatrix<f64>, Vec<[f64; 3]>) {
        let nk = self.n_kin();
        let prep = self.model.prepare(p);
        let rows: usize = self.instances.iter().map(|i| i.q.len()).sum();
        let mut j = DMatrix::zeros(3 * rows, nk);
        let mut pts = Vec::with_capacity(rows);
        let mut dp = vec![0.0; 3 * nk];
        let mut dr = vec![0.0; 3 * nk];
        let mut row = 0;
        let x = self.params.values();
        for k in 0..self.instances.len() {
            for q in self.effective_q(k, &x).iter() {
                let pose = prep.pose_jacobian(q, &mut dp, &mut dr, &mut [], &mut []);
                for c in 0..3 {
                    for k in 0..nk {
                        j[(3 * row + c, k)] = dp[c * nk + k];
                    }
                }
                pts.push(pose.position.into());
                row += 1;
            }
        }
        (j, pts)
    }

    /// Tool points of every row of measurement `k` at full parameters `x`.
    pub fn points_of(&self, k: usize, x: &[f64]) -> Vec<[f64; 3]> {
        use rayon::prelude::*;
        let prep = self.model.prepare(&x[..self.n_kin()]);
        let q = self.effective_q(k, x);
        if q.len() <= PARALLEL_ROWS {
            return q.iter().map(|q| prep.pose(q).position.into()).collect();
        }
        // rows are independent: the same points for any thread count
        q.par_iter().map(|q| prep.pose(q).position.into()).collect()
    }
}

/// Residual rows per block of [`Problem::normal_equations_columns`] (fixed: the sums do not
/// depend on the thread count).
pub const NORMAL_BLOCK: usize = 4096;
