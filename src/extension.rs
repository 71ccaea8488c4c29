//! Model extensions in a run (the host side of [`kincal_plugin_sdk::extension`]).
//!
//! An extension block (`type: elastostatic`, `type: joint-harmonics`, or a dynamic plugin's
//! type) sits among the measurements: it has no data and no residuals, only parameters (an
//! [`ExtensionParams`] instance carries them, so reports and rules treat them like any other
//! own parameters). [`attach`] builds the problem's [`Applied`] extensions: for every row of
//! every measurement it applies to (host key `apply_to`, default all), the load of the row;
//! [`Applied::fill`] evaluates the rows at `q + sum_e dq_e(q)` and appends the extension
//! parameters as Jacobian columns `(d pose / d q)(q_eff) (d dq / d p_ext)`.

use crate::data::JointRows;
use crate::kinematics::{JointTrig, KinematicModel, Prepared};
use crate::model::JointKind;
use crate::problem::{PoseBuffers, Problem};
use kincal_plugin_sdk::extension::frames_len;
use kincal_plugin_sdk::{
    ExtensionOutput, ExtensionRows, Gauge, Inertial, JointType, LinkBody, Measurement,
    MeasurementFactory, ModelExtension, ModelExtensionFactory, ModelInfo, Output, ParamSpec,
    PluginError, Poses, Table,
};
use nalgebra::Isometry3;
use std::sync::Arc;

/// How far the data supports an extension parameter's exported value (the mark of
/// `extensions.yaml`, see [`Mark`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Support {
    /// Estimated, but the data determines it too poorly to rely on: found weak by
    /// [`crate::weak`] (then held or estimated by the run's `identifiability.weak` policy), or
    /// a standard deviation larger than its value or its bounded range.
    Weak,
    /// Estimated onto a bound: the value is the bound, not an estimate.
    AtBound,
    /// Not estimated: not identifiable from the data, or fixed by the config (its start value).
    Fixed,
}

impl Support {
    /// The name in `extensions.yaml` (`status:`).
    pub fn as_str(self) -> &'static str {
        match self {
            Support::Weak => "weak",
            Support::AtBound => "at_bound",
            Support::Fixed => "fixed",
        }
    }

    /// The status named `s` in `extensions.yaml`.
    pub fn parse(s: &str) -> Option<Support> {
        [Support::Weak, Support::AtBound, Support::Fixed]
            .into_iter()
            .find(|m| m.as_str() == s)
    }
}

/// The start of a [`Mark`]'s reason for a parameter the config fixed ([`marked_parameters`]
/// does not warn about those).
pub const FIXED_BY_CONFIG: &str = "fixed by the config";

/// An extension parameter whose exported value the data does not support as an estimate
/// ([`crate::calibrate::extension_marks`]): written to `extensions.yaml` (`status`, `reason`),
/// warned about in the terminal, `report.md` and `report.json` (unless fixed by the config).
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    /// Parameter index (in the problem's parameter set).
    pub index: usize,
    /// What it is.
    pub status: Support,
    /// Why (with the numbers), and what to do.
    pub reason: String,
    /// Whether the config fixed it (no warning: the user chose it).
    pub by_config: bool,
}

/// Keys of an extension block the host reads itself.
pub const HOST_KEYS: &[&str] = &["name", "type", "apply_to"];

/// The built-in extension factories.
pub fn builtin_extensions() -> Vec<Arc<dyn ModelExtensionFactory>> {
    vec![
        Arc::new(kincal_elastostatic::ElastostaticFactory),
        Arc::new(kincal_joint_harmonics::JointHarmonicsFactory),
    ]
}

/// Whether extensions of type `type_name` depend on the load of a row (`--payload` of
/// `kincal compensate`): the built-in `elastostatic`.
pub fn load_dependent(type_name: &str) -> bool {
    type_name == kincal_elastostatic::TYPE_NAME
}

/// The first number of a config block that is NaN or infinite, as its key path (`compliance`,
/// `gravity[2]`, `series_payload.p1`) and its text: a plugin's JSON block cannot hold it (it
/// would arrive as null, i.e. as an absent setting), so the host refuses it by key.
pub fn non_finite(block: &serde_yaml::Mapping) -> Option<(String, String)> {
    fn walk(v: &serde_yaml::Value, path: String) -> Option<(String, String)> {
        match v {
            serde_yaml::Value::Number(n) => {
                let x = n.as_f64()?;
                (!x.is_finite()).then(|| (path, format!("{x}")))
            }
            serde_yaml::Value::Sequence(s) => {
                (s.iter().enumerate()).find_map(|(i, x)| walk(x, format!("{path}[{i}]")))
            }
            serde_yaml::Value::Mapping(m) => m.iter().find_map(|(k, x)| {
                let k = k
                    .as_str()
                    .map(crate::input::shorten)
                    .unwrap_or_else(|| "?".into());
                walk(
                    x,
                    if path.is_empty() {
                        k
                    } else {
                        format!("{path}.{k}")
                    },
                )
            }),
            serde_yaml::Value::Tagged(t) => walk(&t.value, path),
            _ => None,
        }
    }
    walk(&serde_yaml::Value::Mapping(block.clone()), String::new())
}

/// The first key of an extension block that belongs to a measurement with data (`file`,
/// `series`, `topic`, ...: [`crate::builtins::HOST_KEYS`] beyond the extension's own
/// [`HOST_KEYS`]; `noise` is refused later with its own reason).
pub fn data_key(block: &serde_yaml::Mapping) -> Option<String> {
    block.keys().filter_map(|k| k.as_str()).find_map(|k| {
        (crate::builtins::HOST_KEYS.contains(&k) && !HOST_KEYS.contains(&k) && k != "noise")
            .then(|| k.to_string())
    })
}

/// The extension factories of a run: the built-ins and those of the run's plugin libraries
/// (types must not repeat the measurement types of `measurements`).
pub fn factories_for(
    cfg: &crate::config::Config,
    measurements: &[Box<dyn MeasurementFactory>],
    warnings: &mut Vec<String>,
) -> Result<Vec<Arc<dyn ModelExtensionFactory>>, crate::config::ConfigError> {
    let mut out = builtin_extensions();
    let taken: Vec<&str> = measurements.iter().map(|f| f.type_name()).collect();
    for f in crate::plugin_host::extension_factories_for(cfg, &taken, warnings)? {
        out.push(Arc::new(f));
    }
    Ok(out)
}

/// The dynamic ones of `factories` as measurement types (key checks, listings); the built-ins
/// are in [`crate::builtins::builtin_factories`] already.
pub fn as_measurement_types(
    factories: &[Arc<dyn ModelExtensionFactory>],
) -> Vec<Box<dyn MeasurementFactory>> {
    let n = builtin_extensions().len();
    (factories.iter().skip(n))
        .map(|f| Box::new(ExtensionTypeFactory(f.clone())) as Box<dyn MeasurementFactory>)
        .collect()
}

/// An extension type seen as a measurement type (no data, no residuals): for key checks and
/// listings; the host creates extensions through [`create`], never through this `create`.
pub struct ExtensionTypeFactory(pub Arc<dyn ModelExtensionFactory>);

impl MeasurementFactory for ExtensionTypeFactory {
    fn type_name(&self) -> &str {
        self.0.type_name()
    }
    fn version(&self) -> &str {
        self.0.version()
    }
    fn config_keys(&self) -> &[&str] {
        self.0.config_keys()
    }
    fn parameters(&self) -> &[&str] {
        self.0.parameters()
    }
    fn create(
        &self,
        _: &serde_json::Value,
        _: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        Err(PluginError::Other(format!(
            "`{}` is a model extension: it is created with the robot model",
            self.0.type_name()
        )))
    }
}

/// The parameters of an extension as a measurement instance without residuals.
pub struct ExtensionParams {
    /// The extension.
    pub extension: Arc<dyn ModelExtension>,
}

impl Measurement for ExtensionParams {
    fn gauge(&self) -> Gauge {
        // no residuals: blind to everything, so it never narrows the run's gauge
        Gauge::SIMILARITY
    }
    fn own_params(&self) -> Vec<ParamSpec> {
        self.extension.own_params()
    }
    fn residual_count(&self) -> usize {
        0
    }
    fn evaluate(&self, _: &Poses<'_>, _: &[f64], _: Output<'_>) -> Result<(), PluginError> {
        Ok(())
    }
}

/// What an extension is told about the robot: joints, and the URDF's links (with their
/// `<inertial>`) hanging off the chain's joints.
pub fn model_info(
    model: &KinematicModel,
    urdf: Option<&crate::model::urdf::UrdfSource>,
    robot_file: &str,
    base_dir: &std::path::Path,
) -> Result<ModelInfo, String> {
    let links = match urdf {
        Some(src) => urdf_links(src)?,
        None => Vec::new(),
    };
    Ok(ModelInfo {
        joint_names: model.joint_names.clone(),
        joint_types: (model.joint_kinds.iter())
            .map(|k| match k {
                JointKind::Revolute => JointType::Revolute,
                JointKind::Prismatic => JointType::Prismatic,
            })
            .collect(),
        links,
        robot_file: robot_file.to_string(),
        base_dir: base_dir.display().to_string(),
    })
}

fn iso12(iso: &Isometry3<f64>) -> [f64; 12] {
    let mut o = [0.0; 12];
    o[..9].copy_from_slice(iso.rotation.to_rotation_matrix().matrix().as_slice());
    o[9..].copy_from_slice(iso.translation.vector.as_slice());
    o
}

/// The links of a URDF attached to the chain's joints (links hanging off the chain through
/// fixed or non-chain joints count as rigidly attached at their zero position).
pub fn urdf_links(src: &crate::model::urdf::UrdfSource) -> Result<Vec<LinkBody>, String> {
    let robot = urdf_rs::read_from_string(&src.text).map_err(|e| format!("{}: {e}", src.file))?;
    let iso = |p: &urdf_rs::Pose| {
        crate::model::chain::iso_from_xyz_rpy(
            [p.xyz[0], p.xyz[1], p.xyz[2]],
            [p.rpy[0], p.rpy[1], p.rpy[2]],
        )
    };
    let chain_index = |name: &str| src.movable.iter().position(|m| m.name == name);
    let by_name: std::collections::HashMap<&str, &urdf_rs::Link> =
        robot.links.iter().map(|l| (l.name.as_str(), l)).collect();
    let mut out = Vec::new();
    let mut stack: Vec<(String, Option<usize>, Isometry3<f64>)> =
        vec![(src.chain.base_link.clone(), None, Isometry3::identity())];
    let mut seen = std::collections::HashSet::new();
    while let Some((link, parent, tf)) = stack.pop() {
        if !seen.insert(link.clone()) {
            continue;
        }
        if let Some(l) = by_name.get(link.as_str()) {
            let m = l.inertial.mass.value;
            let com = iso(&l.inertial.origin).translation.vector;
            out.push(LinkBody {
                name: link.clone(),
                parent,
                origin: iso12(&tf),
                inertial: (m > 0.0 && m.is_finite()).then_some(Inertial {
                    mass: m,
                    com: [com.x, com.y, com.z],
                }),
            });
        }
        for j in robot.joints.iter().filter(|j| j.parent.link == link) {
            let child = j.child.link.clone();
            match chain_index(&j.name) {
                Some(k) => stack.push((child, Some(k), Isometry3::identity())),
                None => stack.push((child, parent, tf * iso(&j.origin))),
            }
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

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
    /// `series` without a payload column; `x` holds the kinematic parameters first and the
    /// extension parameters at their `own_start`.
    pub fn correct_rows(
        &self,
        model: &KinematicModel,
        x: &[f64],
        set: &str,
        series: &str,
        q: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, PluginError> {
        self.correct_rows_with(model, x, set, series, q, None)
    }

    /// [`Applied::correct_rows`] with a payload (kg) for every row.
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
        let which: Vec<(&Active, &[f64])> = self
            .list
            .iter()
            .zip(&loads)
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
    /// processed in fixed blocks (in parallel above [`crate::problem::PARALLEL_ROWS`] rows;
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
        if n > crate::problem::PARALLEL_ROWS {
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

/// What [`attach`] needs from each measurement of the run (same order as the instances).
pub struct MeasurementData<'a> {
    /// Its config block.
    pub block: &'a serde_json::Value,
    /// Its data table (series labels, `payload` column).
    pub table: &'a Table,
}

/// What [`create`] returns: the parameters-only instance measurement and the extension.
pub type Created = (Box<dyn Measurement>, Arc<dyn ModelExtension>);

/// Create an extension from its block: the [`ExtensionParams`] instance measurement and the
/// extension.
pub fn create(
    factory: &dyn ModelExtensionFactory,
    block: &serde_json::Value,
    info: &ModelInfo,
) -> Result<Created, PluginError> {
    let e: Arc<dyn ModelExtension> = Arc::from(factory.create(block, info)?);
    Ok((
        Box::new(ExtensionParams {
            extension: e.clone(),
        }),
        e,
    ))
}

/// Attach the extensions (instance index, extension) to a problem: loads of every row of
/// every measurement each one applies to.
pub fn attach(
    problem: &mut Problem,
    extensions: Vec<(usize, Arc<dyn ModelExtension>)>,
    data: &[MeasurementData<'_>],
) -> Result<(), String> {
    if extensions.is_empty() {
        return Ok(());
    }
    let is_ext: Vec<bool> = (0..problem.instances.len())
        .map(|k| extensions.iter().any(|(e, _)| *e == k))
        .collect();
    let mut list = Vec::new();
    for (ek, ext) in extensions {
        let key = format!("measurements[{ek}].apply_to");
        let apply = kincal_plugin_sdk::extension::config_names(data[ek].block, "apply_to")
            .map_err(|e| format!("{key}: {e}"))?;
        if let Some(a) = &apply {
            for n in a {
                if !(problem.instances.iter().enumerate()).any(|(k, i)| &i.name == n && !is_ext[k])
                {
                    return Err(format!("{key}: no measurement named `{n}`"));
                }
            }
        }
        let inst = &problem.instances[ek];
        let mut load = Vec::with_capacity(problem.instances.len());
        // the series labels it applies to, bare and as `measurement/series`
        let mut labels: Vec<String> = Vec::new();
        for (k, m) in problem.instances.iter().enumerate() {
            let applies = !is_ext[k] && apply.as_ref().is_none_or(|a| a.contains(&m.name));
            if !applies {
                load.push(None);
                continue;
            }
            let table = data[k].table;
            for l in table.series.labels() {
                labels.push(l.clone());
                labels.push(format!("{}/{l}", m.name));
            }
            let col = table.columns.get("payload");
            let mut rows = Vec::with_capacity(m.q.len());
            for r in 0..m.q.len() {
                let s = table.series.get(r).unwrap_or("");
                let l = ext.load(&m.name, s, col.map(|c| c[r])).map_err(|e| {
                    format!(
                        "measurements[{ek}] (`{}`): measurement `{}` row {}: {e}",
                        inst.name,
                        m.name,
                        table
                            .origin
                            .get(r)
                            .map_or_else(|| r.to_string(), |o| o.to_string())
                    )
                })?;
                rows.push(l);
            }
            load.push(Some(rows));
        }
        // a payload for a series that is not there would be a mass silently never applied
        let payloads = (data[ek].block.get("series_payload")).and_then(|v| v.as_object());
        if let Some(bad) = payloads.and_then(|m| m.keys().find(|s| !labels.contains(s))) {
            let mut shown: Vec<&str> = (labels.iter())
                .filter(|l| l.contains('/'))
                .map(String::as_str)
                .collect();
            shown.truncate(20);
            return Err(format!(
                "measurements[{ek}].series_payload.{}: no series `{}` in the measurements `{}` \
                 applies to (series: {})",
                crate::input::shorten(bad),
                crate::input::shorten(bad),
                inst.name,
                if shown.is_empty() {
                    "none: their rows carry no series labels".to_string()
                } else {
                    shown.join(", ")
                }
            ));
        }
        list.push(Active {
            index: ek,
            name: inst.name.clone(),
            type_name: inst.type_name.clone(),
            extension: ext,
            own_start: inst.own_start,
            own_len: inst.own_len,
            load,
        });
    }
    problem.extensions = Some(Applied { list });
    Ok(())
}

/// The `extensions.yaml` of a run's output (`None` without extensions): every extension's
/// type, config block (paths relative to `base_dir`), and parameters with unit, estimate and
/// standard deviation, so that `kincal score` (and a controller) can apply what was fitted.
pub fn extensions_yaml(
    problem: &crate::problem::Problem,
    cfg: &crate::config::Config,
    x: &[f64],
    std: &[f64],
    marks: &[Mark],
    run_id: &str,
) -> Result<Option<String>, String> {
    let Some(applied) = problem.extensions.as_ref().filter(|a| !a.list.is_empty()) else {
        return Ok(None);
    };
    let mut list = Vec::new();
    for a in &applied.list {
        let block = cfg
            .raw
            .measurements
            .get(a.index)
            .map(|b| serde_json::to_value(b).unwrap_or_default())
            .unwrap_or_default();
        let mut config = block.as_object().cloned().unwrap_or_default();
        for k in HOST_KEYS {
            config.remove(*k);
        }
        let params: Vec<serde_json::Value> = (a.own_start..a.own_start + a.own_len)
            .map(|i| {
                let p = &problem.params.params[i];
                let short = p
                    .name
                    .strip_prefix(&format!("{}.", a.name))
                    .unwrap_or(&p.name);
                let sd = std.get(i).copied().filter(|s| s.is_finite());
                let mut readable = crate::report::human_value(x[i], p.unit.symbol(), false);
                if let Some(sd) = sd {
                    let (h, _) = crate::report::human(sd, p.unit.symbol());
                    readable.push_str(&format!(" (std {h:.4})"));
                }
                let mut entry = serde_json::json!({
                    "name": short, "unit": p.unit.symbol(),
                    "value": crate::model::export_value(x[i]),
                    "std": sd, "readable": readable,
                });
                let (status, reason) = match marks.iter().find(|m| m.index == i) {
                    Some(m) => (m.status.as_str(), Some(m.reason.clone())),
                    None => ("estimated", None),
                };
                entry["status"] = status.into();
                if let Some(r) = reason {
                    entry["reason"] = r.into();
                }
                entry
            })
            .collect();
        list.push(serde_json::json!({
            "name": a.name, "type": a.type_name,
            "base_dir": cfg.dir.canonicalize().unwrap_or(cfg.dir.clone()).display().to_string(),
            "config": config, "parameters": params,
        }));
    }
    let doc = serde_json::json!({"run_id": run_id, "extensions": list});
    let text = serde_yaml::to_string(&doc).map_err(|e| e.to_string())?;
    Ok(Some(format!(
        "# kincal model extensions: the links are at q + sum dq(q) for encoder readings q (SI units).\n# Apply with calibrated.urdf (kincal score applies this file when it sits beside the model).\n{text}"
    )))
}

/// Extensions read back from an `extensions.yaml` for a model: the extensions (parameters
/// after the model's `n_params`, every one applied to every row) and the full parameter vector
/// (`p` then the extension values).
pub fn load_extensions(
    path: &std::path::Path,
    model: &KinematicModel,
    urdf: Option<&crate::model::urdf::UrdfSource>,
    p: &[f64],
) -> Result<(Applied, Vec<f64>), String> {
    let file = path.display().to_string();
    let err = |m: String| format!("{file}: {m}");
    let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES)
        .map_err(|e| err(e.to_string()))?;
    let doc: serde_json::Value =
        crate::input::from_yaml_str(&text).map_err(|e| err(e.to_string()))?;
    let entries = doc
        .get("extensions")
        .and_then(|e| e.as_array())
        .ok_or_else(|| err("`extensions` (a list) is missing".into()))?;
    let factories = builtin_extensions();
    let mut x = p.to_vec();
    let mut list = Vec::new();
    for (i, e) in entries.iter().enumerate() {
        let key = |k: &str| format!("extensions[{i}].{k}");
        let s = |k: &str| {
            e.get(k)
                .and_then(|v| v.as_str())
                .ok_or_else(|| err(format!("{}: is missing (a string)", key(k))))
        };
        let (name, type_name, base_dir) = (s("name")?, s("type")?, s("base_dir")?);
        let factory = factories
            .iter()
            .find(|f| f.type_name() == type_name)
            .ok_or_else(|| {
                err(format!(
                    "{}: unknown extension type `{type_name}`",
                    key("type")
                ))
            })?;
        let info = model_info(model, urdf, &file, std::path::Path::new(base_dir)).map_err(&err)?;
        let config = e.get("config").cloned().unwrap_or(serde_json::json!({}));
        let ext: Arc<dyn ModelExtension> = Arc::from(
            factory
                .create(&config, &info)
                .map_err(|m| err(format!("{}: {m}", key("config"))))?,
        );
        let specs = ext.own_params();
        let values = e
            .get("parameters")
            .and_then(|v| v.as_array())
            .ok_or_else(|| err(format!("{}: is missing (a list)", key("parameters"))))?;
        let own_start = x.len();
        for spec in &specs {
            let v = values
                .iter()
                .find(|v| v.get("name").and_then(|n| n.as_str()) == Some(spec.name.as_str()))
                .and_then(|v| v.get("value")?.as_f64())
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(format!(
                        "{}: no finite value of `{}`",
                        key("parameters"),
                        spec.name
                    ))
                })?;
            x.push(v);
        }
        list.push(Active {
            index: i,
            name: name.to_string(),
            type_name: type_name.to_string(),
            extension: ext,
            own_start,
            own_len: specs.len(),
            load: Vec::new(),
        });
    }
    Ok((Applied { list }, x))
}

/// The parameters of an `extensions.yaml` that a run marked as not supported by its data
/// (`status: weak | at_bound | fixed`, see [`Mark`]), as messages naming the parameter, the
/// status and the reason. Files written before the marks (no `status`) have none.
pub fn marked_parameters(path: &std::path::Path) -> Result<Vec<String>, String> {
    let file = path.display().to_string();
    let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES)
        .map_err(|e| format!("{file}: {e}"))?;
    let doc: serde_json::Value =
        crate::input::from_yaml_str(&text).map_err(|e| format!("{file}: {e}"))?;
    let mut out = Vec::new();
    let entries = doc.get("extensions").and_then(|e| e.as_array());
    for e in entries.into_iter().flatten() {
        let ext = crate::input::shorten(e.get("name").and_then(|v| v.as_str()).unwrap_or("?"));
        let params = e.get("parameters").and_then(|v| v.as_array());
        for p in params.into_iter().flatten() {
            let status = p.get("status").and_then(|v| v.as_str());
            let Some(s) = status.and_then(Support::parse) else {
                continue;
            };
            let reason = p.get("reason").and_then(|v| v.as_str()).unwrap_or("");
            if reason.starts_with(FIXED_BY_CONFIG) {
                // the user's choice, not a gap in the data
                continue;
            }
            let name = crate::input::shorten(p.get("name").and_then(|v| v.as_str()).unwrap_or("?"));
            let readable =
                crate::input::shorten(p.get("readable").and_then(|v| v.as_str()).unwrap_or(""));
            out.push(format!(
                "{file}: `{ext}.{name}` = {readable} is marked `status: {}` ({}); applied as fitted (the calibrated model was estimated with this value)",
                s.as_str(),
                if reason.len() <= 1000 && !reason.chars().any(char::is_control) {
                    reason.to_string()
                } else {
                    crate::input::shorten(reason)
                }
            ));
        }
    }
    Ok(out)
}

/// [`crate::evaluate::evaluate_set`] with the rows corrected by `ext` (full parameters `x`:
/// kinematic first, extension parameters at their `own_start`).
pub fn evaluate_set(
    model: &KinematicModel,
    x: &[f64],
    set: &crate::evaluate::EvalSet,
    ext: Option<&Applied>,
) -> Result<crate::evaluate::EvalMetrics, PluginError> {
    let nk = model.n_params();
    let Some(ext) = ext.filter(|e| !e.list.is_empty()) else {
        return Ok(crate::evaluate::evaluate_set(model, &x[..nk], set));
    };
    let mut corrected = set.clone();
    for (series, rows) in corrected.series.iter_mut() {
        *rows = ext.correct_rows(model, x, &set.name, series, rows)?;
    }
    Ok(crate::evaluate::evaluate_set(model, &x[..nk], &corrected))
}

/// The model extensions of a kincal result: the `extensions.yaml` beside the model file
/// `path` (a URDF's links give the link bodies), if there is one, read for `model` at
/// kinematic parameters `p`.
pub fn beside(
    path: &std::path::Path,
    model: &KinematicModel,
    base: Option<&str>,
    tip: Option<&str>,
    p: &[f64],
) -> Result<Option<(Applied, Vec<f64>)>, String> {
    let file = path.with_file_name("extensions.yaml");
    if !file.is_file() {
        return Ok(None);
    }
    let lower = path.to_string_lossy().to_ascii_lowercase();
    let urdf = if lower.ends_with(".urdf") || lower.ends_with(".xml") {
        crate::model::urdf::load_urdf(path, base, tip).ok()
    } else {
        None
    };
    load_extensions(&file, model, urdf.as_ref(), p).map(Some)
}

/// A row of `kincal plugins`: a type and where it comes from.
pub type Listed = (Box<dyn MeasurementFactory>, String);

/// The model extensions of the libraries `explicit` as listing rows (`kincal plugins`): the
/// type seen as a measurement type and the library path.
pub fn listed_extensions(
    explicit: &[std::path::PathBuf],
) -> Result<Vec<Listed>, crate::plugin_host::HostError> {
    let mut out: Vec<Listed> = Vec::new();
    for p in explicit {
        if let Some(f) = crate::plugin_host::load_extension(p)? {
            let from = f.path().display().to_string();
            out.push((Box::new(ExtensionTypeFactory(Arc::new(f))), from));
        }
    }
    Ok(out)
}
