//! A calibration problem: a kinematic model, its parameters and the measurements of a run,
//! evaluated into one stacked residual vector and its Jacobian.

use crate::data::JointRows;
use crate::kinematics::{KinematicModel, Prepared};
use crate::params::ParamSet;
pub use crate::poses::{PARALLEL_ROWS, PoseBuffers};
use kincal_plugin_sdk::{Block, Gauge, Measurement, Output, PluginError, ResidualGroup};
use nalgebra::{DMatrix, DVector};

/// One measurement of a run with its data rows.
pub struct Instance {
    /// Name from the config (`name:`), prefix of its own parameters.
    pub name: String,
    /// Type (`probe-point`, `distance`, ...).
    pub type_name: String,
    /// The measurement.
    pub measurement: Box<dyn Measurement>,
    /// Joint vectors of its rows (model joint order, SI), one flat row-major buffer.
    pub q: JointRows,
    /// Provenance of each row (`file:line`, or an MCAP dwell), for reports.
    pub origin: kincal_plugin_sdk::Origins,
    /// The payload (kg) of each row from a `payload` column of its data (`None` without one),
    /// for scoring its rows with another model's extensions (`kincal score`).
    pub payload: Option<Vec<f64>>,
    /// Index of its first own parameter in the run's parameter set.
    pub own_start: usize,
    /// Number of own parameters.
    pub own_len: usize,
    /// Offset of its residuals in the stacked vector.
    pub res_start: usize,
}

impl Instance {
    /// The error of a failed plugin call of this measurement.
    fn failed(&self, source: PluginError) -> ProblemError {
        ProblemError::Measurement {
            name: self.name.clone(),
            source,
        }
    }

    /// Refuse residuals of this measurement that are not finite.
    fn check_finite(&self, r: &[f64]) -> Result<(), ProblemError> {
        if r.iter().any(|v| !v.is_finite()) {
            return Err(ProblemError::NonFinite {
                name: self.name.clone(),
            });
        }
        Ok(())
    }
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
    pub extensions: Option<crate::applied::Applied>,
    /// Buffers of the last evaluation (poses, measurement Jacobians), reused by the next one
    /// so that large problems do not fault in fresh pages every iteration.
    scratch: std::sync::Mutex<Scratch>,
    /// Per instance: its independent blocks ([`Measurement::blocks`], checked by
    /// [`Block::check_cover`]; empty: evaluated whole).
    blocks: Vec<Vec<Block>>,
    /// When instances with blocks are evaluated block by block.
    block_mode: BlockMode,
}

/// When [`Problem`] evaluates a measurement that declares blocks ([`Measurement::blocks`])
/// block by block (the block path) instead of whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BlockMode {
    /// Above [`PARALLEL_ROWS`] rows of the measurement (the default): small problems keep
    /// the whole evaluation.
    #[default]
    Auto,
    /// Whenever the measurement declares blocks.
    Always,
    /// Never (every measurement whole).
    Never,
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
        let blocks = (instances.iter())
            .map(|inst| {
                let b = inst.measurement.blocks();
                let m = inst.measurement.residual_count();
                match Block::check_cover(&b, m, inst.q.len()) {
                    Ok(()) => b,
                    // broken blocks (a plugin bug): the measurement is evaluated whole
                    Err(_) => Vec::new(),
                }
            })
            .collect();
        Problem {
            model,
            params,
            instances,
            n_residuals: res,
            extensions: None,
            scratch: Default::default(),
            blocks,
            block_mode: BlockMode::Auto,
        }
    }

    /// Choose when measurements with blocks are evaluated block by block (the results agree
    /// with the whole evaluation to roundoff; the residuals have the same bits).
    pub fn set_block_mode(&mut self, mode: BlockMode) {
        self.block_mode = mode;
    }

    /// Whether instance `k` is evaluated block by block.
    pub fn uses_blocks(&self, k: usize) -> bool {
        let has = self.blocks.get(k).is_some_and(|b| !b.is_empty());
        has && match self.block_mode {
            BlockMode::Auto => self.instances[k].q.len() > PARALLEL_ROWS,
            BlockMode::Always => true,
            BlockMode::Never => false,
        }
    }

    /// [`Measurement::check`] of instance `k` at full parameters `x` block by block
    /// ([`Measurement::check_block`]; the poses of a few blocks at a time, in parallel: the
    /// memory of a block, not of every row's pose), when it is evaluated block by block
    /// ([`Problem::uses_blocks`]) and checks its blocks one at a time. `Ok(None)`: it does not
    /// (the caller checks the poses of every row); `Ok(Some(result))`: the check, its error
    /// the first failing block's; `Err`: the poses could not be computed (an extension failed).
    pub fn check_by_blocks(
        &self,
        k: usize,
        prep: &Prepared,
        x: &[f64],
    ) -> Result<Option<Result<(), PluginError>>, ProblemError> {
        use rayon::prelude::*;
        if !self.uses_blocks(k) {
            return Ok(None);
        }
        let inst = &self.instances[k];
        let blocks = &self.blocks[k];
        let nk = self.pose_width(k);
        let check = |b: usize,
                     buf: &mut PoseBuffers|
         -> Result<Option<Result<(), PluginError>>, ProblemError> {
            self.fill_poses_of(k, prep, x, Some(&blocks[b].rows), false, buf)?;
            Ok(inst.measurement.check_block(b, &buf.view(nk)))
        };
        let mut buf = PoseBuffers::default();
        match check(0, &mut buf)? {
            None => return Ok(None),
            Some(Err(e)) => return Ok(Some(Err(e))),
            Some(Ok(())) => {}
        }
        // results in block order, so the error is the first failing block's for any thread count
        let results: Vec<Result<Option<Result<(), PluginError>>, ProblemError>> = (1..blocks.len())
            .into_par_iter()
            .map_init(PoseBuffers::default, |buf, b| check(b, buf))
            .collect();
        for r in results {
            match r? {
                // a measurement that checks some blocks alone checks all of them
                None => return Ok(None),
                Some(Err(e)) => return Ok(Some(Err(e))),
                Some(Ok(())) => {}
            }
        }
        Ok(Some(Ok(())))
    }

    /// Width of the pose Jacobians of instance `k`: `n_kin` plus its extension columns.
    fn pose_width(&self, k: usize) -> usize {
        let ext = (self.extensions.as_ref())
            .filter(|d| d.applies(k))
            .map_or(0, |d| d.columns(k).len());
        self.n_kin() + ext
    }

    /// Evaluate the consecutive blocks `bs` of instance `ki` (one work unit, residuals `rr`,
    /// zeroed here) from the poses of their rows only, into `s` (`s.jk`, `s.jo`: the unit's
    /// row-major Jacobians when `jac`). Returns the pose Jacobian width.
    fn evaluate_unit(
        &self,
        ki: usize,
        prep: &Prepared,
        x: &[f64],
        bs: std::ops::Range<usize>,
        rr: &mut [f64],
        jac: bool,
        s: &mut Scratch,
    ) -> Result<usize, ProblemError> {
        let inst = &self.instances[ki];
        let b0 = bs.start;
        let blocks = &self.blocks[ki][bs];
        let nke = self.pose_width(ki);
        let no = inst.own_len;
        let own = &x[inst.own_start..inst.own_start + no];
        let base = blocks.first().map_or(0, |b| b.residuals.start);
        let mu = rr.len();
        rr.iter_mut().for_each(|v| *v = 0.0);
        if jac {
            s.jk.clear();
            s.jk.resize(mu * nke, 0.0);
            s.jo.clear();
            s.jo.resize(mu * no, 0.0);
        }
        for (b, blk) in blocks.iter().enumerate() {
            let w = self.fill_poses_of(ki, prep, x, Some(&blk.rows), jac, &mut s.poses)?;
            debug_assert_eq!(w, nke);
            let (o, e) = (blk.residuals.start - base, blk.residuals.end - base);
            inst.measurement
                .evaluate_block(
                    b0 + b,
                    &s.poses.view(nke),
                    own,
                    Output {
                        residuals: &mut rr[o..e],
                        jac_kin: jac.then(|| &mut s.jk[o * nke..e * nke]),
                        jac_own: jac.then(|| &mut s.jo[o * no..e * no]),
                    },
                )
                .map_err(|e| inst.failed(e))?;
        }
        inst.check_finite(rr)?;
        Ok(nke)
    }

    /// Poses of measurement `k` at full parameters `x` (corrected by the model extensions if
    /// any) into `buf`; returns the width of the pose Jacobians (`n_kin`, plus the extension
    /// parameters of [`crate::applied::Applied::columns`]).
    pub fn fill_poses(
        &self,
        k: usize,
        prep: &Prepared,
        x: &[f64],
        jac: bool,
        buf: &mut PoseBuffers,
    ) -> Result<usize, ProblemError> {
        self.fill_poses_of(k, prep, x, None, jac, buf)
    }

    /// [`Problem::fill_poses`] of the rows `rows` of measurement `k` only (indices into its
    /// rows, in that order; `None`: every row).
    pub fn fill_poses_of(
        &self,
        k: usize,
        prep: &Prepared,
        x: &[f64],
        rows: Option<&[usize]>,
        jac: bool,
        buf: &mut PoseBuffers,
    ) -> Result<usize, ProblemError> {
        let q = &self.instances[k].q;
        let m = &self.instances[k].measurement;
        let tip = !m.uses_tool();
        // the tip frame's Jacobian needs the angular one (`PoseBuffers::to_tip`)
        buf.skip_rotation_jacobian = !m.uses_rotation_jacobian() && !tip;
        let w = match self.extensions.as_ref().filter(|d| d.applies(k)) {
            Some(d) => {
                let w = d
                    .fill(k, &self.model, prep, q, rows, x, jac, buf)
                    .map_err(|e| self.instances[k].failed(e))?;
                buf.has_jacobians = jac;
                w
            }
            None => {
                match rows {
                    Some(rows) => buf.fill_rows(prep, q, rows, jac),
                    None => buf.fill(prep, q, jac),
                }
                self.n_kin()
            }
        };
        if tip {
            let tp = self.model.tool_params;
            buf.to_tip([x[tp[0]], x[tp[1]], x[tp[2]]], tp, w);
        }
        Ok(w)
    }

    /// Joint vectors of measurement `k` as the kinematics sees them at full parameters `x`
    /// (the encoder readings if an extension fails; evaluation reports that failure).
    pub fn effective_q(&self, k: usize, x: &[f64]) -> std::borrow::Cow<'_, JointRows> {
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
            if jac.is_none() && self.uses_blocks(ki) {
                let rr = &mut r[inst.res_start..inst.res_start + m];
                self.residuals_by_blocks(ki, &prep, x, rr)?;
                continue;
            }
            // `nke > nk`: extension parameter columns after the kinematic ones
            let nke = self.fill_poses(ki, &prep, x, jac.is_some(), poses)?;
            let own = &x[inst.own_start..inst.own_start + inst.own_len];
            let rr = &mut r[inst.res_start..inst.res_start + m];
            rr.iter_mut().for_each(|v| *v = 0.0);
            let err = |e| inst.failed(e);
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
            inst.check_finite(rr)?;
        }
        Ok(())
    }

    /// Residuals `r` and the normal equations `(J^T J, J^T r)` of the Jacobian of
    /// [`Problem::evaluate_columns`] with the same column map (`cols[k]`: column of parameter
    /// `k` among `n`), without the dense `n_residuals x n` Jacobian
    /// ([`Problem::fold_jacobian`] over blocks of at most [`NORMAL_BLOCK`] rows, each folded
    /// by one matrix product, partial sums added in order: the same bits for any thread
    /// count).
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
            let rows = rb.len();
            if n == 0 || rows == 0 {
                return (a, b);
            }
            // the row-major block `G` (rows x n) seen as the column-major `G^T` (n x rows):
            // `G^T G` by one blocked matrix product (matrixmultiply through nalgebra's gemm,
            // SIMD), `G^T r` by a matrix-vector product; no copy of the block
            let gt = nalgebra::DMatrixView::from_slice(g, n, rows);
            let gv = nalgebra::DMatrixView::from_slice_with_strides(g, rows, n, n, 1);
            let mut c = nalgebra::DMatrixViewMut::from_slice(&mut a, n, n);
            c.gemm(1.0, &gt, &gv, 0.0);
            let mut bv = nalgebra::DVectorViewMut::from_slice(&mut b, n);
            bv.gemv(1.0, &gt, &nalgebra::DVectorView::from_slice(rb, rows), 0.0);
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
    /// (rayon) above [`crate::solver::PARALLEL_RESIDUALS`] rows of a measurement. A
    /// measurement on the block path ([`Problem::uses_blocks`]) is evaluated in parallel work
    /// units of whole [`Block`]s (consecutive blocks of at most `block` residuals together;
    /// a larger block is one unit, visited in chunks of `block` rows), each from the poses of
    /// its own rows and visited as soon as it is evaluated; the chunk boundaries depend on the
    /// blocks alone, never on the thread count. Otherwise one measurement's row-major
    /// Jacobian is held at a time. Never the stacked dense matrix.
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

    #[allow(clippy::too_many_arguments)]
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
        let mut out = Vec::new();
        let block = block.max(1);
        for (ki, inst) in self.instances.iter().enumerate() {
            let m = inst.measurement.residual_count();
            if m == 0 && inst.q.is_empty() {
                continue;
            }
            let rr = &mut r[inst.res_start..inst.res_start + m];
            let nke = self.pose_width(ki);
            let map = self.column_map(ki, nke, cols);
            let own_len = inst.own_len;
            if self.uses_blocks(ki) {
                // work units of whole blocks, each from the poses of its own rows, folded as
                // soon as it is evaluated: neither the poses of every row nor the
                // measurement's Jacobian are held
                let units = self.units(ki, block);
                let slices = self.split_units(ki, &units, rr);
                let parts: Vec<Result<Vec<T>, ProblemError>> = (units.into_par_iter())
                    .zip(slices)
                    .map_init(Scratch::default, |s, (u, rr)| {
                        self.evaluate_unit(ki, &prep, x, u, rr, true, s)?;
                        let jac = RowJacobian {
                            jk: &s.jk,
                            jo: &s.jo,
                            nke,
                            own_len,
                            map: &map,
                        };
                        Ok(jac.visit(rr, n, block, &f))
                    })
                    .collect();
                for p in parts {
                    out.extend(p?);
                }
                continue;
            }
            let Scratch { poses, jk, jo } = &mut *scratch;
            let w = self.fill_poses(ki, &prep, x, true, poses)?;
            debug_assert_eq!(w, nke);
            let own = &x[inst.own_start..inst.own_start + inst.own_len];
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
                .map_err(|e| inst.failed(e))?;
            inst.check_finite(rr)?;
            let jac = RowJacobian {
                jk,
                jo,
                nke,
                own_len,
                map: &map,
            };
            out.extend(jac.visit(rr, n, block, &f));
        }
        Ok(out)
    }

    /// Where the columns of instance `ki`'s row-major Jacobians go (`cols[k]`: column of
    /// parameter `k`): `(from the own Jacobian?, source column, target column)`, as
    /// [`Problem::evaluate_columns`] scatters them; `nke` is the pose Jacobian width.
    fn column_map(
        &self,
        ki: usize,
        nke: usize,
        cols: &[Option<usize>],
    ) -> Vec<(bool, usize, usize)> {
        let nk = self.n_kin();
        let inst = &self.instances[ki];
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
        map
    }

    /// Work units of instance `ki` for blocks of at most `size` residuals: consecutive blocks
    /// grouped while their residuals stay within `size` (at least one block per unit). They
    /// depend on the blocks alone, so the order of the partial results does not depend on
    /// the thread count.
    fn units(&self, ki: usize, size: usize) -> Vec<std::ops::Range<usize>> {
        let blocks = &self.blocks[ki];
        let mut out = Vec::new();
        let mut s = 0;
        while s < blocks.len() {
            let from = blocks[s].residuals.start;
            let mut e = s + 1;
            while e < blocks.len() && blocks[e].residuals.end - from <= size {
                e += 1;
            }
            out.push(s..e);
            s = e;
        }
        out
    }

    /// The residuals `rr` of instance `ki` cut into the slices of its work units.
    fn split_units<'a>(
        &self,
        ki: usize,
        units: &[std::ops::Range<usize>],
        mut rr: &'a mut [f64],
    ) -> Vec<&'a mut [f64]> {
        let blocks = &self.blocks[ki];
        let mut out = Vec::with_capacity(units.len());
        for u in units {
            let len = blocks[u.end - 1].residuals.end - blocks[u.start].residuals.start;
            let (a, b) = std::mem::take(&mut rr).split_at_mut(len);
            out.push(a);
            rr = b;
        }
        out
    }

    /// Residuals of instance `ki` into `rr`, block by block in parallel work units.
    fn residuals_by_blocks(
        &self,
        ki: usize,
        prep: &Prepared,
        x: &[f64],
        rr: &mut [f64],
    ) -> Result<(), ProblemError> {
        use rayon::prelude::*;
        let units = self.units(ki, NORMAL_BLOCK);
        let slices = self.split_units(ki, &units, rr);
        let res: Vec<Result<usize, ProblemError>> = (units.into_par_iter())
            .zip(slices)
            .map_init(Scratch::default, |s, (u, rr)| {
                self.evaluate_unit(ki, prep, x, u, rr, false, s)
            })
            .collect();
        res.into_iter().try_for_each(|r| r.map(|_| ()))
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
        (0..q.len())
            .into_par_iter()
            .map(|i| prep.pose(&q[i]).position.into())
            .collect()
    }
}

/// Residual rows per block of [`Problem::normal_equations_columns`] (fixed: the sums do not
/// depend on the thread count).
pub const NORMAL_BLOCK: usize = 4096;

/// The row-major Jacobians of a run of residuals of one instance (kinematic + extension
/// columns `jk`, own columns `jo`) with their column map ([`Problem::column_map`]).
struct RowJacobian<'a> {
    jk: &'a [f64],
    jo: &'a [f64],
    nke: usize,
    own_len: usize,
    map: &'a [(bool, usize, usize)],
}

impl RowJacobian<'_> {
    /// `f` applied to consecutive chunks of at most `block` rows (row-major `rows x n`, with
    /// their residuals `rr`), in order; in parallel above
    /// [`crate::solver::PARALLEL_RESIDUALS`] rows.
    fn visit<T: Send>(
        &self,
        rr: &[f64],
        n: usize,
        block: usize,
        f: &(impl Fn(&[f64], &[f64]) -> T + Sync),
    ) -> Vec<T> {
        use rayon::prelude::*;
        let m = rr.len();
        let chunk = |g: &mut Vec<f64>, s: usize| {
            let e = (s + block).min(m);
            // a reused buffer: only the mapped columns are written, the others stay zero
            g.clear();
            g.resize((e - s) * n, 0.0);
            for (i, row) in (s..e).zip(g.chunks_exact_mut(n.max(1))) {
                for &(from_own, k, c) in self.map {
                    row[c] = if from_own {
                        self.jo[i * self.own_len + k]
                    } else {
                        self.jk[i * self.nke + k]
                    };
                }
            }
            f(g, &rr[s..e])
        };
        let starts: Vec<usize> = (0..m).step_by(block).collect();
        if m > crate::solver::PARALLEL_RESIDUALS {
            (starts.par_iter())
                .map_init(Vec::new, |g, &s| chunk(g, s))
                .collect()
        } else {
            let mut g = Vec::new();
            starts.iter().map(|&s| chunk(&mut g, s)).collect()
        }
    }
}
