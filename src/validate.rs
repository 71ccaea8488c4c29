//! `kincal validate`: the seed paper's validation procedure.
//!
//! Given robot models (e.g. the nominal and the calibrated DH table or URDF) and a CSV of joint
//! vectors with externally measured points (`x, y, z` columns, e.g. from a laser tracker, in the
//! tracker's own frame), predict the tool point of every row with each model, find the best
//! rigid alignment of the predicted cloud onto the measured one (Kabsch, known
//! correspondences: the paper's "centred and rigidly aligned" step, done there with ICP in
//! CloudCompare), and report the RMS and the per-point deviation after alignment, per model.
//!
//! The paper measured the flange with a constant orientation so the reflector offset cancels
//! in the alignment; with varied orientations give the reflector position in the flange frame
//! as the TCP (`tool`).

use crate::data::csv::{CsvOptions, DataError, load_csv};
use crate::geometry::rigid_align;
use crate::kinematics::KinematicModel;
use crate::model::{DhModel, ModelError, urdf::load_urdf};
use nalgebra::Vector3;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A model to validate: a display name and a robot file (`*.dh.yaml` or `*.urdf`).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    /// Name in the report (e.g. `nominal`).
    pub name: String,
    /// Robot file.
    pub path: PathBuf,
}

/// A model argument that is not `NAME=PATH` or `PATH`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}`: expected NAME=PATH")]
pub struct ModelSpecError(pub String);

impl std::str::FromStr for ModelSpec {
    type Err = ModelSpecError;
    /// `NAME=PATH`, or a bare `PATH` (named after the file).
    fn from_str(s: &str) -> Result<Self, ModelSpecError> {
        let (name, path) = match s.split_once('=') {
            Some((n, p)) if !n.is_empty() && !p.is_empty() => (n.to_string(), PathBuf::from(p)),
            Some(_) => return Err(ModelSpecError(s.to_string())),
            None => {
                let p = PathBuf::from(s);
                let n = p
                    .file_name()
                    .map(|f| f.to_string_lossy().into_owned())
                    .unwrap_or_else(|| s.to_string());
                (n, p)
            }
        };
        Ok(ModelSpec { name, path })
    }
}

/// Options of a validation.
#[derive(Debug, Clone)]
pub struct Options {
    /// TCP (tip/flange frame, m) for models whose file defines none: DH tables without `tool:`
    /// and URDFs whose tip link is not a TCP link (`tcp` or `*_tcp`, as kincal writes).
    pub tool: Option<Vector3<f64>>,
    /// Base link of URDF models (default: the root).
    pub base: Option<String>,
    /// Tip link of URDF models (default: the model's TCP link, see [`tcp_links`], else the
    /// only leaf).
    pub tip: Option<String>,
    /// Tip link per model, in model order (`--tip` once per model); empty: [`Options::tip`]
    /// for every model. Its length must be the number of models.
    pub tips: Vec<String>,
    /// Metres per file unit of length (`x, y, z`).
    pub length_unit: f64,
    /// Radians per file unit of angle.
    pub angle_unit: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            tool: None,
            base: None,
            tip: None,
            tips: Vec::new(),
            length_unit: 1.0,
            angle_unit: 1.0,
        }
    }
}

/// Errors of a validation; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ValidateError {
    /// A robot file is wrong.
    #[error(transparent)]
    Model(Box<ModelError>),
    /// The data file is wrong.
    #[error(transparent)]
    Data(Box<DataError>),
    /// Anything else (message names the file).
    #[error("{0}")]
    Invalid(String),
    /// The `extensions.yaml` beside a model file is wrong.
    #[error(transparent)]
    Extensions(crate::extension::ExtensionsFileError),
    /// An output cannot be written (the file or directory is named).
    #[error("{}: {source}", path.display())]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The result cannot be serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The deviations plot cannot be drawn.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
}

impl From<ModelError> for ValidateError {
    fn from(e: ModelError) -> Self {
        ValidateError::Model(Box::new(e))
    }
}

impl From<DataError> for ValidateError {
    fn from(e: DataError) -> Self {
        ValidateError::Data(Box::new(e))
    }
}

/// The result for one model.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ModelResult {
    /// Name.
    pub name: String,
    /// Robot file.
    pub file: String,
    /// TCP used (tip frame, m).
    pub tool: [f64; 3],
    /// RMS deviation after the alignment (m).
    pub rms: f64,
    /// Mean deviation (m).
    pub mean: f64,
    /// Largest deviation (m).
    pub max: f64,
    /// Deviation of every point after the alignment (m).
    pub deviations: Vec<f64>,
    /// The alignment `measured ~ R predicted + t`: rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Its translation (m).
    pub translation: [f64; 3],
}

/// A validation of several models on one data set.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Validation {
    /// Data file.
    pub data: String,
    /// Number of points.
    pub points: usize,
    /// Provenance of each point (`file:line`).
    pub origin: Vec<String>,
    /// Per model.
    pub models: Vec<ModelResult>,
    /// Warnings (e.g. a tip without `--tool` on a model that has a TCP link).
    pub warnings: Vec<String>,
}

/// The TCP links kincal writes into a calibrated URDF (`<tip>_tcp`, `tcp`, `flange_tcp`): a
/// link named `tcp` or `<parent>_tcp`, the child of a fixed joint from the link `<parent>`,
/// with no child of its own. Returns (parent link, TCP link) in file order; empty for text
/// that is not a URDF (loading it reports that).
pub fn tcp_links(text: &str) -> Vec<(String, String)> {
    let Ok(doc) = roxmltree::Document::parse(text) else {
        return Vec::new();
    };
    let joints: Vec<(Option<&str>, Option<&str>, Option<&str>)> = doc
        .root_element()
        .children()
        .filter(|n| n.has_tag_name("joint"))
        .map(|j| {
            let link = |tag: &str| {
                j.children()
                    .find(|c| c.has_tag_name(tag))
                    .and_then(|c| c.attribute("link"))
            };
            (j.attribute("type"), link("parent"), link("child"))
        })
        .collect();
    joints
        .iter()
        .filter_map(|&(kind, parent, child)| {
            let (parent, child) = (parent?, child?);
            let named = child == "tcp" || child == format!("{parent}_tcp");
            let leaf = !joints.iter().any(|j| j.1 == Some(child));
            (kind == Some("fixed") && named && leaf)
                .then(|| (parent.to_string(), child.to_string()))
        })
        .collect()
}

/// [`load_model`] of model `spec` with the tip link `tip` (`None`: the model's own TCP link if
/// it has exactly one, [`tcp_links`], else the default) and the tip used; warns of a tip that is
/// the parent of the model's TCP link without a `--tool` (a zero tool offset).
fn load_with_tip(
    spec: &ModelSpec,
    opts: &Options,
    tip: Option<&str>,
    warnings: &mut Vec<String>,
) -> Result<(LoadedModel, Option<String>), ValidateError> {
    let name = spec.path.to_string_lossy().to_ascii_lowercase();
    let urdf = name.ends_with(".urdf") || name.ends_with(".xml");
    let tcp = if urdf {
        std::fs::read_to_string(&spec.path)
            .map(|t| tcp_links(&t))
            .unwrap_or_default()
    } else {
        Vec::new()
    };
    let tip = match tip {
        None if tcp.len() == 1 => Some(tcp[0].1.clone()),
        t => t.map(str::to_string),
    };
    if let (Some(t), None) = (&tip, opts.tool)
        && let Some((_, link)) = tcp.iter().find(|(parent, _)| parent == t)
    {
        warnings.push(format!(
            "model `{}`: `--tip {t}` without `--tool`: the tool offset is zero (the point of `{t}` itself), but {} has the TCP link `{link}`; give `--tip {link}` (the default) or `--tool`",
            spec.name,
            spec.path.display()
        ));
    }
    let opts = Options {
        tip,
        ..opts.clone()
    };
    Ok((load_model(&spec.path, &opts)?, opts.tip))
}

/// A loaded model: kinematics, its parameter vector and the TCP used.
pub struct LoadedModel {
    /// The kinematic model (nominal = the file's values).
    pub model: KinematicModel,
    /// Parameters (the file's values, with the TCP set).
    pub params: Vec<f64>,
    /// TCP used.
    pub tool: Vector3<f64>,
    /// Whether the file itself defines the TCP (else it is `Options::tool`, or the flange).
    pub file_has_tool: bool,
}

/// Load a robot file for validation.
pub fn load_model(path: &Path, opts: &Options) -> Result<LoadedModel, ValidateError> {
    let name = path.to_string_lossy().to_ascii_lowercase();
    let (model, has_tool) = if name.ends_with(".urdf") || name.ends_with(".xml") {
        let src = load_urdf(path, opts.base.as_deref(), opts.tip.as_deref())?;
        let tip = src.chain.tip_link.clone();
        let has = tip == "tcp" || tip.ends_with("_tcp");
        (KinematicModel::full(&src.chain), has)
    } else {
        let dh = DhModel::load(path)?;
        let has = dh.tool.is_some();
        (KinematicModel::from_dh(&dh), has)
    };
    let mut params = model.params.nominals();
    let tp = model.tool_params;
    if let (false, Some(t)) = (has_tool, opts.tool) {
        for c in 0..3 {
            params[tp[c]] = t[c];
        }
    }
    let tool = Vector3::new(params[tp[0]], params[tp[1]], params[tp[2]]);
    Ok(LoadedModel {
        model,
        params,
        tool,
        file_has_tool: has_tool,
    })
}

/// Align predicted points onto measured ones and collect the deviations.
pub fn align_and_measure(
    name: &str,
    file: &str,
    tool: Vector3<f64>,
    predicted: &[Vector3<f64>],
    measured: &[Vector3<f64>],
) -> Result<ModelResult, ValidateError> {
    let al = rigid_align(predicted, measured).ok_or_else(|| {
        ValidateError::Invalid(format!(
            "model `{name}`: a rigid alignment needs at least 3 corresponding points, got {}",
            predicted.len().min(measured.len())
        ))
    })?;
    let deviations: Vec<f64> = predicted
        .iter()
        .zip(measured)
        .map(|(p, m)| (al.rotation * p + al.translation - m).norm())
        .collect();
    let n = deviations.len() as f64;
    let r = al.rotation;
    Ok(ModelResult {
        name: name.into(),
        file: file.into(),
        tool: [tool.x, tool.y, tool.z],
        rms: al.rms,
        mean: deviations.iter().sum::<f64>() / n,
        max: deviations.iter().copied().fold(0.0, f64::max),
        deviations,
        rotation: [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
        ],
        translation: [al.translation.x, al.translation.y, al.translation.z],
    })
}

/// Why a point cloud cannot fix a rigid alignment (all points coincide or lie on one line,
/// to 1 nm), if it cannot.
pub fn degenerate(points: &[Vector3<f64>]) -> Option<String> {
    if points.is_empty() {
        return Some("are missing".into());
    }
    let n = points.len() as f64;
    let c = points.iter().sum::<Vector3<f64>>() / n;
    let mut m = nalgebra::Matrix3::zeros();
    for p in points {
        let d = p - c;
        m += d * d.transpose();
    }
    let mut sv: Vec<f64> = m
        .symmetric_eigenvalues()
        .iter()
        .map(|v| v.max(0.0).sqrt())
        .collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    let tol = 1e-9 * n.sqrt();
    if !sv[0].is_finite() {
        Some("are not finite".into())
    } else if sv[0] <= tol {
        Some(format!("all coincide ({} rows)", points.len()))
    } else if sv[1] <= tol.max(1e-9 * sv[0]) {
        Some(format!("all lie on one line ({} rows)", points.len()))
    } else {
        None
    }
}

/// Validate every model on the data file (joint columns named by the models' joints, `x, y, z`).
pub fn validate(
    data: &Path,
    models: &[ModelSpec],
    opts: &Options,
) -> Result<Validation, ValidateError> {
    let file = data.display().to_string();
    if models.is_empty() {
        return Err(ValidateError::Invalid(
            "validate: give at least one model (--model NAME=PATH)".into(),
        ));
    }
    if !opts.tips.is_empty() && opts.tips.len() != models.len() {
        return Err(ValidateError::Invalid(format!(
            "--tip: given {} times for {} models; give it once for every model, or once per model in model order",
            opts.tips.len(),
            models.len()
        )));
    }
    let mut warnings = Vec::new();
    let loaded: Vec<(LoadedModel, Option<String>)> = (models.iter().enumerate())
        .map(|(i, m)| {
            let tip = opts.tips.get(i).or(opts.tip.as_ref()).map(String::as_str);
            load_with_tip(m, opts, tip, &mut warnings)
        })
        .collect::<Result<_, _>>()?;
    let first = &loaded[0].0.model;
    let csv = CsvOptions {
        angle_unit: opts.angle_unit,
        length_unit: opts.length_unit,
        skip_invalid: false,
        prismatic: first
            .joint_kinds
            .iter()
            .map(|k| *k == crate::model::JointKind::Prismatic)
            .collect(),
    };
    let jd = load_csv(data, &first.joint_names, &[], &csv)?;
    let col = |c: &str| {
        jd.table.columns.get(c).ok_or_else(|| {
            ValidateError::Invalid(format!(
                "{file}: needs measured points in columns `x`, `y`, `z` (missing `{c}`)"
            ))
        })
    };
    let (x, y, z) = (col("x")?, col("y")?, col("z")?);
    let measured: Vec<Vector3<f64>> = (0..jd.q.len())
        .map(|i| Vector3::new(x[i], y[i], z[i]))
        .collect();
    if let Some(why) = degenerate(&measured) {
        return Err(ValidateError::Invalid(format!(
            "{file}: the measured points {why}: a rigid alignment is not determined (degenerate data)"
        )));
    }
    let mut results = Vec::new();
    for (spec, (lm, tip)) in models.iter().zip(&loaded) {
        // joint order of this model, by name
        let order: Vec<usize> = lm
            .model
            .joint_names
            .iter()
            .map(|n| {
                first.joint_names.iter().position(|m| m == n).ok_or_else(|| {
                    ValidateError::Invalid(format!(
                        "{}: joint `{n}` is not a joint of {} (the data columns follow the first model)",
                        spec.path.display(),
                        models[0].path.display()
                    ))
                })
            })
            .collect::<Result<_, _>>()?;
        if order.len() != first.dof() {
            return Err(ValidateError::Invalid(format!(
                "{}: {} joints, {} has {}",
                spec.path.display(),
                order.len(),
                models[0].path.display(),
                first.dof()
            )));
        }
        let prep = lm.model.prepare(&lm.params);
        // a kincal result's model extensions (extensions.yaml beside the file) are applied
        let ext = crate::extension::beside(
            &spec.path,
            &lm.model,
            opts.base.as_deref(),
            tip.as_deref(),
            &lm.params,
        )
        .map_err(ValidateError::Extensions)?;
        let payload = jd.table.columns.get("payload");
        let mut predicted: Vec<Vector3<f64>> = Vec::with_capacity(jd.q.len());
        for (r, q) in jd.q.iter().enumerate() {
            let mut qm: Vec<f64> = order.iter().map(|&i| q[i]).collect();
            if let Some((a, x)) = &ext {
                let load = payload.map(|c| c[r]);
                qm = a
                    .correct_rows_with(&lm.model, x, "validate", "", &[qm], load)
                    .map_err(|e| {
                        ValidateError::Invalid(format!("{}: extensions: {e}", spec.path.display()))
                    })?
                    .remove(0);
            }
            predicted.push(prep.pose(&qm).position);
        }
        if let Some(why) = degenerate(&predicted) {
            return Err(ValidateError::Invalid(format!(
                "{file}: the points model `{}` predicts from the joint columns {why}: a rigid alignment is not determined (degenerate data)",
                spec.name
            )));
        }
        results.push(align_and_measure(
            &spec.name,
            &spec.path.display().to_string(),
            lm.tool,
            &predicted,
            &measured,
        )?);
    }
    Ok(Validation {
        data: file,
        points: measured.len(),
        origin: jd.table.origin.to_strings(),
        models: results,
        warnings,
    })
}

/// The human-readable tables (summary, then the per-point deviations), lengths in mm.
pub fn table(v: &Validation) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "validation on {} ({} points, best rigid alignment per model)",
        v.data, v.points
    );
    let w = v
        .models
        .iter()
        .map(|m| m.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let _ = writeln!(
        s,
        "{:<w$}  {:>10}  {:>10}  {:>10}  file",
        "model", "RMS mm", "mean mm", "max mm"
    );
    for m in &v.models {
        let _ = writeln!(
            s,
            "{:<w$}  {:>10.4}  {:>10.4}  {:>10.4}  {}",
            m.name,
            m.rms * 1e3,
            m.mean * 1e3,
            m.max * 1e3,
            m.file
        );
    }
    let _ = write!(s, "\n{:>5}", "point");
    for m in &v.models {
        let _ = write!(s, "  {:>w$}", m.name);
    }
    let _ = writeln!(s, "  (deviation, mm)");
    for i in 0..v.points {
        let _ = write!(s, "{:>5}", i + 1);
        for m in &v.models {
            let _ = write!(s, "  {:>w$.4}", m.deviations[i] * 1e3);
        }
        let _ = writeln!(s);
    }
    s
}

/// Write `validation.json` and `deviations.svg` into `dir` (atomically); returns the files.
pub fn write_outputs(v: &Validation, dir: &Path) -> Result<Vec<PathBuf>, ValidateError> {
    let write = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ValidateError::Write { path, source }
    };
    crate::io::ensure_writable_dir(dir).map_err(write(dir))?;
    let json = serde_json::to_string_pretty(v)?;
    let series: Vec<(String, Vec<f64>)> = v
        .models
        .iter()
        .map(|m| {
            (
                m.name.clone(),
                m.deviations.iter().map(|d| d * 1e3).collect(),
            )
        })
        .collect();
    let svg = crate::plot::deviations_svg(
        "Validation: deviation from the measured points after rigid alignment",
        &series,
    )?;
    let files = [
        (dir.join("validation.json"), json.into_bytes()),
        (dir.join("deviations.svg"), svg.into_bytes()),
    ];
    for (p, b) in &files {
        crate::io::write_atomic(p, b).map_err(write(p))?;
    }
    Ok(files.into_iter().map(|f| f.0).collect())
}
