//! A calibration run end to end: config -> robot model -> measurements -> parameters ->
//! TCP start -> identifiability -> solve. Used by `kincal calibrate` and `kincal check`.

use crate::config::{Config, ConfigError};
use crate::data::csv::{CsvOptions, JointData, load_csv, load_series_files};
use crate::identify::{self, Identifiability, Verdict};
use crate::kinematics::{ErrorModel, KinematicModel};
use crate::model::{DhModel, ModelError, urdf::UrdfSource};
use crate::params::{ParamSet, Status};
use crate::pivot::pivot_calibration;
use crate::problem::{Instance, Problem};
use crate::solver::{self, LeastSquares, Solution, lm, robust, trust_region};
use kincal_plugin_sdk::{MeasurementFactory, Table};
use nalgebra::{DMatrix, Matrix3, Vector3};
use std::path::{Path, PathBuf};

/// Errors of a run; each names the file and key or element at fault.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Config problem.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Robot model problem.
    #[error(transparent)]
    Model(Box<ModelError>),
    /// Data problem.
    #[error(transparent)]
    Data(Box<crate::data::csv::DataError>),
    /// MCAP import problem.
    #[error(transparent)]
    Mcap(Box<crate::data::mcap::McapError>),
    /// Anything else, with its context in the message.
    #[error("{0}")]
    Other(String),
}

impl From<ModelError> for RunError {
    fn from(e: ModelError) -> Self {
        RunError::Model(Box::new(e))
    }
}

impl From<crate::data::csv::DataError> for RunError {
    fn from(e: crate::data::csv::DataError) -> Self {
        RunError::Data(Box::new(e))
    }
}

impl From<crate::data::mcap::McapError> for RunError {
    fn from(e: crate::data::mcap::McapError) -> Self {
        RunError::Mcap(Box::new(e))
    }
}

/// Where the robot came from (for export).
#[derive(Debug, Clone)]
pub enum RobotSource {
    /// A DH table.
    Dh(DhModel),
    /// A URDF.
    Urdf(Box<UrdfSource>),
}

/// How the TCP start was obtained.
#[derive(Debug, Clone, PartialEq)]
pub enum ToolStart {
    /// Given in the config or the model file.
    Given(Vector3<f64>),
    /// Pivot calibration (eqs. 12-16) with the per-series estimates.
    Pivot {
        /// Mean TCP.
        tcp: Vector3<f64>,
        /// Per series (TCP, fixed point).
        series: Vec<(Vector3<f64>, Vector3<f64>)>,
    },
}

/// A prepared run (everything before the solve).
pub struct Run {
    /// The config.
    pub config: Config,
    /// Robot source.
    pub robot: RobotSource,
    /// The problem.
    pub problem: Problem,
    /// The identifiability analysis.
    pub ident: Identifiability,
    /// TCP start.
    pub tool_start: ToolStart,
    /// Warnings collected while loading.
    pub warnings: Vec<String>,
    /// Solver method (`lm` or `trust-region`).
    pub method: String,
    /// LM settings (the trust region shares `delta`, `x_tol`, `max_iterations`).
    pub lm: lm::Settings,
    /// Robust loss (`solver.loss`, `solver.loss_scale`), if any.
    pub loss: Option<robust::Loss>,
    /// Origin (file and line, or dwell) of every data row, per measurement.
    pub origins: Vec<Vec<String>>,
    /// Output directory (resolved).
    pub out_dir: PathBuf,
    /// Held-out evaluation sets.
    pub evaluate: Vec<EvalSet>,
}

/// A held-out set of fixed-point series (`evaluate:` in the config).
#[derive(Debug, Clone)]
pub struct EvalSet {
    /// Name.
    pub name: String,
    /// Series: label and joint vectors.
    pub series: Vec<(String, Vec<Vec<f64>>)>,
    /// Known distance between the means of the first two series (m).
    pub length: Option<f64>,
}

/// Fixed-point figures of merit of a model on held-out series (the MUKCa protocol).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EvalMetrics {
    /// Mean over all poses of the distance of each tool point from its series mean (m).
    pub consistency: f64,
    /// RMS over all poses of that distance (m).
    pub rms: f64,
    /// `| |mean_0 - mean_1| - length |` (m), where a length is known.
    pub distance_error: Option<f64>,
}

/// Evaluate kinematic parameters `p` of `model` on a held-out set.
pub fn evaluate_set(model: &KinematicModel, p: &[f64], set: &EvalSet) -> EvalMetrics {
    let prep = model.prepare(p);
    let mut sum = 0.0;
    let mut sum2 = 0.0;
    let mut n = 0usize;
    let mut means = Vec::new();
    for (_, rows) in &set.series {
        let pts: Vec<Vector3<f64>> = rows.iter().map(|q| prep.pose(q).position).collect();
        let mean = pts.iter().sum::<Vector3<f64>>() / pts.len().max(1) as f64;
        for p in &pts {
            let d = (p - mean).norm();
            sum += d;
            sum2 += d * d;
            n += 1;
        }
        means.push(mean);
    }
    let distance_error = match (set.length, means.as_slice()) {
        (Some(l), [a, b, ..]) => Some(((a - b).norm() - l).abs()),
        _ => None,
    };
    EvalMetrics {
        consistency: sum / n.max(1) as f64,
        rms: (sum2 / n.max(1) as f64).sqrt(),
        distance_error,
    }
}

/// Host keys of a measurement block (the plugin adds its own).
pub const HOST_KEYS: &[&str] = &[
    "name",
    "type",
    "file",
    "series",
    "angle_unit",
    "length_unit",
    "skip_invalid",
    "topic",
    "label_topic",
    "dwell",
    "cluster_distance",
];

/// The built-in measurement factories.
pub fn builtin_factories() -> Vec<Box<dyn MeasurementFactory>> {
    vec![
        Box::new(kincal_probe_point::ProbePointFactory),
        Box::new(kincal_distance::DistanceFactory),
        Box::new(kincal_tracker::TrackerFactory),
        Box::new(crate::elastic::ElastostaticFactory),
    ]
}

fn yaml_to_json(v: &serde_yaml::Value) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

fn unit_scale(name: Option<&str>, key: &str, angle: bool) -> Result<f64, String> {
    match (name, angle) {
        (None, _) => Ok(1.0),
        (Some("rad"), true) => Ok(1.0),
        (Some("deg"), true) => Ok(std::f64::consts::PI / 180.0),
        (Some("m"), false) => Ok(1.0),
        (Some("mm"), false) => Ok(1e-3),
        (Some("cm"), false) => Ok(1e-2),
        (Some(other), true) => Err(format!(
            "{key}: unknown angle unit `{other}` (use rad or deg)"
        )),
        (Some(other), false) => Err(format!(
            "{key}: unknown length unit `{other}` (use m, cm or mm)"
        )),
    }
}

/// Load the robot of a config and build the kinematic model.
pub fn load_robot(cfg: &Config) -> Result<(RobotSource, KinematicModel), RunError> {
    build_robot(&cfg.raw.robot, cfg.raw.model.as_deref(), |p| cfg.resolve(p)).map_err(|e| match e {
        RunError::Other(m) => cfg.invalid(m).into(),
        other => other,
    })
}

/// Load a robot (`dh` or `urdf`, paths through `resolve`) and build the error model named
/// by `model` (`dh`, default for DH input, or `full`, default for URDF input). Shared by runs
/// and by the simulator; config-level mistakes come back as [`RunError::Other`].
pub fn build_robot(
    robot: &crate::config::RobotConfig,
    model: Option<&str>,
    resolve: impl Fn(&Path) -> PathBuf,
) -> Result<(RobotSource, KinematicModel), RunError> {
    let model_kind = match model {
        None => None,
        Some("dh") => Some(ErrorModel::Dh),
        Some("full") => Some(ErrorModel::Full),
        Some(other) => {
            return Err(RunError::Other(format!(
                "model: unknown error model `{other}` (use dh or full)"
            )));
        }
    };
    match (&robot.dh, &robot.urdf) {
        (Some(dh), None) => {
            let m = DhModel::load(&resolve(dh))?;
            let model = match model_kind.unwrap_or(ErrorModel::Dh) {
                ErrorModel::Dh => KinematicModel::from_dh(&m),
                ErrorModel::Full => KinematicModel::full(&m.to_chain()),
            };
            Ok((RobotSource::Dh(m), model))
        }
        (None, Some(urdf)) => {
            let src = crate::model::urdf::load_urdf(
                &resolve(urdf),
                robot.base.as_deref(),
                robot.tip.as_deref(),
            )?;
            let model = match model_kind.unwrap_or(ErrorModel::Full) {
                ErrorModel::Full => KinematicModel::full(&src.chain),
                ErrorModel::Dh => KinematicModel::dh_of_chain(&src.chain)?,
            };
            Ok((RobotSource::Urdf(Box::new(src)), model))
        }
        _ => Err(RunError::Other(
            "robot: needs exactly one of `dh` or `urdf`".into(),
        )),
    }
}

struct LoadedMeasurement {
    name: String,
    type_name: String,
    block: serde_json::Value,
    data: JointData,
}

fn load_measurement_data(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    model: &KinematicModel,
    previous: &[LoadedMeasurement],
) -> Result<LoadedMeasurement, RunError> {
    let key = |k: &str| format!("measurements[{idx}].{k}");
    let get_str = |k: &str| -> Result<Option<String>, RunError> {
        match block.get(k) {
            None => Ok(None),
            Some(serde_yaml::Value::String(s)) => Ok(Some(s.clone())),
            Some(v) => Err(cfg
                .invalid(format!("{}: must be a string, got {v:?}", key(k)))
                .into()),
        }
    };
    let name =
        get_str("name")?.ok_or_else(|| cfg.invalid(format!("{}: is required", key("name"))))?;
    if previous.iter().any(|m| m.name == name) {
        return Err(cfg
            .invalid(format!(
                "{}: duplicate measurement name `{name}`",
                key("name")
            ))
            .into());
    }
    let type_name = get_str("type")?.unwrap_or_else(|| "probe-point".into());
    let angle = unit_scale(get_str("angle_unit")?.as_deref(), &key("angle_unit"), true)
        .map_err(|m| cfg.invalid(m))?;
    let length = unit_scale(
        get_str("length_unit")?.as_deref(),
        &key("length_unit"),
        false,
    )
    .map_err(|m| cfg.invalid(m))?;
    let skip_invalid = match block.get("skip_invalid") {
        None => false,
        Some(serde_yaml::Value::Bool(b)) => *b,
        Some(v) => {
            return Err(cfg
                .invalid(format!(
                    "{}: must be true or false, got {v:?}",
                    key("skip_invalid")
                ))
                .into());
        }
    };
    let prismatic = model
        .joint_kinds
        .iter()
        .map(|k| *k == crate::model::JointKind::Prismatic)
        .collect();
    let opts = CsvOptions {
        angle_unit: angle,
        length_unit: length,
        skip_invalid,
        prismatic,
    };
    let names = &model.joint_names;
    let data = if let Some(file) = get_str("file")? {
        let path = cfg.resolve(Path::new(&file));
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        {
            load_mcap(cfg, idx, block, model, &path)?
        } else {
            load_csv(&path, names, &model.limits, &opts)?
        }
    } else if let Some(series) = block.get("series") {
        let list = series.as_sequence().ok_or_else(|| {
            cfg.invalid(format!(
                "{}: must be a list of {{name, file}}",
                key("series")
            ))
        })?;
        let mut files = Vec::new();
        for (k, s) in list.iter().enumerate() {
            let n = s.get("name").and_then(|v| v.as_str());
            let f = s.get("file").and_then(|v| v.as_str());
            match (n, f) {
                (Some(n), Some(f)) => files.push((n.to_string(), cfg.resolve(Path::new(f)))),
                _ => {
                    return Err(cfg
                        .invalid(format!("{}[{k}]: needs `name` and `file`", key("series")))
                        .into());
                }
            }
        }
        load_series_files(&files, names, &model.limits, &opts)?
    } else if let Some(between) = block.get("between") {
        between_table(cfg, idx, between, previous)?
    } else {
        return Err(cfg
            .invalid(format!(
                "{}: needs `file`, `series` or `between`",
                key("file")
            ))
            .into());
    };
    Ok(LoadedMeasurement {
        name,
        type_name,
        block: yaml_to_json(&serde_yaml::Value::Mapping(block.clone())),
        data,
    })
}

fn load_mcap(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    model: &KinematicModel,
    path: &Path,
) -> Result<JointData, RunError> {
    use crate::data::mcap::{DwellOptions, cluster_series, read_dwells};
    let key = |k: &str| format!("measurements[{idx}].{k}");
    let topic = block
        .get("topic")
        .and_then(|v| v.as_str())
        .unwrap_or("/joint_states")
        .to_string();
    let label_topic = block
        .get("label_topic")
        .and_then(|v| v.as_str())
        .map(str::to_string);
    let mut opts = DwellOptions::default();
    if let Some(d) = block.get("dwell") {
        let m = d
            .as_mapping()
            .ok_or_else(|| cfg.invalid(format!("{}: must be a mapping", key("dwell"))))?;
        for (k, v) in m {
            let k = k.as_str().unwrap_or_default();
            let v = v
                .as_f64()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| {
                    cfg.invalid(format!(
                        "{}.{k}: must be a non-negative number",
                        key("dwell")
                    ))
                })?;
            match k {
                "speed_threshold" => opts.speed_threshold = v,
                "min_duration" => opts.min_duration = v,
                "trim" => opts.trim = v,
                other => {
                    return Err(cfg
                        .invalid(format!(
                            "{}.{other}: unknown key (use speed_threshold, min_duration, trim)",
                            key("dwell")
                        ))
                        .into());
                }
            }
        }
    }
    let cluster = match block.get("cluster_distance") {
        None => 0.05,
        Some(v) => v.as_f64().filter(|v| *v > 0.0).ok_or_else(|| {
            cfg.invalid(format!(
                "{}: must be a positive number of metres",
                key("cluster_distance")
            ))
        })?,
    };
    let imp = read_dwells(
        path,
        &topic,
        &model.joint_names,
        &opts,
        label_topic.as_deref(),
        crate::progress_enabled(),
    )?;
    // Clustering needs tool points: the configured TCP (or the model file's), else say so.
    let mut p = model.params.nominals();
    let given = cfg
        .raw
        .tool
        .as_ref()
        .and_then(|t| t.xyz)
        .map(|x| Vector3::from(x) * cfg.units.length);
    let has_tool = given.is_some() || model.nominal_chain.tool.is_some();
    if let Some(t) = given {
        for c in 0..3 {
            p[model.tool_params[c]] = t[c];
        }
    }
    if label_topic.is_none() && !has_tool {
        return Err(cfg
            .invalid(format!(
                "{}: grouping the dwells of an MCAP into series clusters the tool points, which needs an approximate \
                 TCP: give `tool: {{xyz: [x, y, z], init: pivot}}` (the pivot still refines it), or a `label_topic`",
                key("file")
            ))
            .into());
    }
    let prep = model.prepare(&p);
    let series: Vec<String> = if label_topic.is_some() {
        imp.dwells
            .iter()
            .map(|d| d.label.clone().unwrap_or_default())
            .collect()
    } else {
        let pts: Vec<[f64; 3]> = imp
            .dwells
            .iter()
            .map(|d| prep.pose(&d.q).position.into())
            .collect();
        cluster_series(&pts, cluster)
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let rows = imp.dwells.len();
    let table = Table {
        rows,
        origin: imp
            .dwells
            .iter()
            .map(|d| {
                format!(
                    "{}: dwell {:.3}-{:.3} s ({} samples)",
                    path.display(),
                    d.start,
                    d.end,
                    d.samples
                )
            })
            .collect(),
        series,
        columns: Default::default(),
    };
    Ok(JointData {
        q: imp.dwells.iter().map(|d| d.q.clone()).collect(),
        table,
        warnings: Vec::new(),
    })
}

/// Rows of two series of earlier measurements, for `between: [points/0, points/1]`.
fn between_table(
    cfg: &Config,
    idx: usize,
    between: &serde_yaml::Value,
    previous: &[LoadedMeasurement],
) -> Result<JointData, RunError> {
    let key = format!("measurements[{idx}].between");
    let refs: Vec<&str> = between
        .as_sequence()
        .map(|s| s.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    if refs.len() != 2 {
        return Err(cfg
            .invalid(format!(
                "{key}: must name two series as `measurement/series`"
            ))
            .into());
    }
    let mut out = JointData {
        q: Vec::new(),
        table: Table::default(),
        warnings: Vec::new(),
    };
    for r in refs {
        let (m, s) = r
            .split_once('/')
            .ok_or_else(|| cfg.invalid(format!("{key}: `{r}` is not `measurement/series`")))?;
        let src = previous
            .iter()
            .find(|p| p.name == m)
            .ok_or_else(|| cfg.invalid(format!("{key}: no earlier measurement named `{m}`")))?;
        let groups = src.data.table.groups();
        let rows = groups
            .iter()
            .find(|g| g.0 == s)
            .or_else(|| s.parse::<usize>().ok().and_then(|i| groups.get(i)))
            .map(|g| g.1.clone())
            .ok_or_else(|| {
                let names: Vec<&str> = groups.iter().map(|g| g.0.as_str()).collect();
                cfg.invalid(format!(
                    "{key}: measurement `{m}` has no series `{s}` (series: {})",
                    names.join(", ")
                ))
            })?;
        for row in rows {
            out.q.push(src.data.q[row].clone());
            out.table.origin.push(src.data.table.origin[row].clone());
            out.table.series.push(r.to_string());
        }
    }
    out.table.rows = out.q.len();
    Ok(out)
}

/// An `elastostatic` block: no data of its own (it deflects the other measurements' rows);
/// `joints` defaults to every revolute joint.
fn elastic_block(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    model: &KinematicModel,
    previous: &[LoadedMeasurement],
) -> Result<LoadedMeasurement, RunError> {
    let name = block
        .get("name")
        .and_then(|v| v.as_str())
        .ok_or_else(|| cfg.invalid(format!("measurements[{idx}].name: is required (a string)")))?;
    if previous.iter().any(|m| m.name == name) {
        return Err(cfg
            .invalid(format!(
                "measurements[{idx}].name: duplicate measurement name `{name}`"
            ))
            .into());
    }
    let mut json = yaml_to_json(&serde_yaml::Value::Mapping(block.clone()));
    crate::elastic::with_default_joints(&mut json, model);
    Ok(LoadedMeasurement {
        name: name.to_string(),
        type_name: crate::elastic::TYPE_NAME.into(),
        block: json,
        data: JointData {
            q: Vec::new(),
            table: Table::default(),
            warnings: Vec::new(),
        },
    })
}

/// The TCP start from the first measurement with a closed form for it
/// ([`kincal_plugin_sdk::Measurement::initial_tool`]), else `t`.
fn tool_from_measurements(
    problem: &mut Problem,
    t: Vector3<f64>,
    cfg: &Config,
    warnings: &mut Vec<String>,
) -> Result<ToolStart, RunError> {
    let x0 = problem.params.values();
    let prep = problem.model.prepare(&x0[..problem.n_kin()]);
    for k in 0..problem.instances.len() {
        let mut buf = crate::problem::PoseBuffers::default();
        problem.fill_poses(k, &prep, &x0, false, &mut buf);
        let inst = &problem.instances[k];
        let d = inst
            .measurement
            .initial_tool(&buf.view(problem.n_kin()))
            .map_err(|e| {
                RunError::Other(format!(
                    "{}: measurement `{}`: {e}",
                    cfg.file.display(),
                    inst.name
                ))
            })?;
        if let Some(d) = d {
            let tcp = t + Vector3::from(d);
            warnings.push(format!(
                "tool.init: TCP start [{:.6}, {:.6}, {:.6}] m from the closed form of measurement `{}`",
                tcp.x, tcp.y, tcp.z, inst.name
            ));
            let tp = problem.model.tool_params;
            for c in 0..3 {
                problem.params.params[tp[c]].value = tcp[c];
                problem.params.params[tp[c]].nominal = tcp[c];
            }
            return Ok(ToolStart::Given(tcp));
        }
    }
    Ok(ToolStart::Given(t))
}

/// Flange poses (TCP = 0) of rows, for the pivot calibration.
fn flange_poses(
    model: &KinematicModel,
    p: &[f64],
    q: &[Vec<f64>],
) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let mut p0 = p.to_vec();
    for &k in &model.tool_params {
        p0[k] = 0.0;
    }
    let prep = model.prepare(&p0);
    q.iter()
        .map(|q| {
            let pose = prep.pose(q);
            (pose.rotation, pose.position)
        })
        .collect()
}

/// Load everything a run needs, decide the TCP start and the identifiability.
pub fn prepare(config_path: &Path, out_override: Option<&Path>) -> Result<Run, RunError> {
    let cfg = Config::load(config_path)?;
    let (robot, model) = load_robot(&cfg)?;
    let mut warnings: Vec<String> = model.notes.clone();
    // Measurements.
    let mut factories = builtin_factories();
    factories.extend(crate::plugin_host::factories_for(&cfg, &mut warnings)?);
    if cfg.raw.measurements.is_empty() {
        return Err(cfg
            .invalid("measurements: at least one measurement is needed")
            .into());
    }
    let mut loaded: Vec<LoadedMeasurement> = Vec::new();
    for (i, block) in cfg.raw.measurements.iter().enumerate() {
        let m = match block.get("type").and_then(|v| v.as_str()) {
            Some(crate::elastic::TYPE_NAME) => elastic_block(&cfg, i, block, &model, &loaded)?,
            _ => load_measurement_data(&cfg, i, block, &model, &loaded)?,
        };
        warnings.extend(m.data.warnings.iter().cloned());
        loaded.push(m);
    }
    let mut instances = Vec::new();
    for (i, m) in loaded.iter().enumerate() {
        let factory = factories
            .iter()
            .find(|f| f.type_name() == m.type_name)
            .ok_or_else(|| {
                let known: Vec<&str> = factories.iter().map(|f| f.type_name()).collect();
                cfg.invalid(format!(
                    "measurements[{i}].type: unknown measurement type `{}` (available: {})",
                    m.type_name,
                    known.join(", ")
                ))
            })?;
        if let Some(obj) = m.block.as_object() {
            for k in obj.keys() {
                if !HOST_KEYS.contains(&k.as_str())
                    && !factory.config_keys().contains(&k.as_str())
                    && k != "between"
                {
                    let mut all: Vec<&str> = HOST_KEYS.to_vec();
                    all.extend(factory.config_keys());
                    return Err(cfg
                        .invalid(format!(
                            "measurements[{i}].{k}: unknown key for a `{}` measurement (known: {})",
                            m.type_name,
                            all.join(", ")
                        ))
                        .into());
                }
            }
        }
        let measurement = factory
            .create(&m.block, &m.data.table)
            .map_err(|e| cfg.invalid(format!("measurements[{i}] (`{}`): {e}", m.name)))?;
        instances.push(Instance {
            name: m.name.clone(),
            type_name: m.type_name.clone(),
            measurement,
            q: m.data.q.clone(),
            origin: m.data.table.origin.clone(),
            own_start: 0,
            own_len: 0,
            res_start: 0,
        });
    }
    // Parameters: TCP start, then rules.
    let mut params: ParamSet = model.params.clone();
    let tool_cfg = cfg.raw.tool.clone().unwrap_or_default();
    let given = tool_cfg.xyz.map(|x| Vector3::from(x) * cfg.units.length);
    if given.is_some_and(|g| g.iter().any(|v| !v.is_finite())) {
        return Err(cfg
            .invalid("tool.xyz: values must be finite numbers")
            .into());
    }
    let init = match tool_cfg.init.as_deref() {
        None => {
            if given.is_some() {
                "given"
            } else {
                "pivot"
            }
        }
        Some("pivot") => "pivot",
        Some("given") => "given",
        Some(other) => {
            return Err(cfg
                .invalid(format!("tool.init: unknown `{other}` (use pivot or given)"))
                .into());
        }
    };
    let tp = model.tool_params;
    let tool_start = if init == "pivot" && loaded.iter().any(|m| m.type_name == "probe-point") {
        let mut series = Vec::new();
        for m in loaded.iter().filter(|m| m.type_name == "probe-point") {
            for (_, rows) in m.data.table.groups() {
                let q: Vec<Vec<f64>> = rows.iter().map(|&r| m.data.q[r].clone()).collect();
                series.push(flange_poses(&model, &params.values(), &q));
            }
        }
        let pivot = pivot_calibration(&series).map_err(|e| {
            RunError::Other(format!("{}: tool.init: pivot: {e}", cfg.file.display()))
        })?;
        ToolStart::Pivot {
            tcp: pivot.tcp,
            series: pivot.series,
        }
    } else {
        let t = given.unwrap_or_else(|| {
            Vector3::new(
                params.params[tp[0]].value,
                params.params[tp[1]].value,
                params.params[tp[2]].value,
            )
        });
        ToolStart::Given(t)
    };
    let tcp = match &tool_start {
        ToolStart::Given(t) => *t,
        ToolStart::Pivot { tcp, .. } => *tcp,
    };
    for c in 0..3 {
        params.params[tp[c]].value = tcp[c];
        params.params[tp[c]].nominal = tcp[c];
    }
    let mut problem = Problem::new(model, params, instances);
    // Measurements that see the target offset (a tracker) start the TCP where no pivot can.
    let tool_start = match tool_start {
        ToolStart::Given(t) if init == "pivot" => {
            tool_from_measurements(&mut problem, t, &cfg, &mut warnings)?
        }
        other => other,
    };
    let data: Vec<_> = (loaded.iter())
        .map(|m| crate::elastic::MeasurementData {
            block: &m.block,
            table: &m.data.table,
        })
        .collect();
    let urdf = match &robot {
        RobotSource::Urdf(src) => Some(src.as_ref()),
        RobotSource::Dh(_) => None,
    };
    crate::elastic::attach(&mut problem, &data, urdf).map_err(|e| cfg.invalid(e))?;
    // Closed-form starts of the plugins' own parameters.
    let x0 = problem.params.values();
    for k in 0..problem.instances.len() {
        let inst = &problem.instances[k];
        let prep = problem.model.prepare(&x0[..problem.n_kin()]);
        let mut buf = crate::problem::PoseBuffers::default();
        problem.fill_poses(k, &prep, &x0, false, &mut buf);
        let view = buf.view(problem.n_kin());
        inst.measurement.check(&view).map_err(|e| {
            RunError::Other(format!(
                "{}: measurement `{}`: {e}",
                cfg.file.display(),
                inst.name
            ))
        })?;
        let nominal: Vec<f64> = x0[inst.own_start..inst.own_start + inst.own_len].to_vec();
        let init = inst.measurement.initial_own(&view, &nominal).map_err(|e| {
            RunError::Other(format!(
                "{}: measurement `{}`: {e}",
                cfg.file.display(),
                inst.name
            ))
        })?;
        let (s, l) = (inst.own_start, inst.own_len);
        for (i, v) in init.into_iter().enumerate().take(l) {
            problem.params.params[s + i].value = v;
            problem.params.params[s + i].nominal = v;
        }
    }
    problem
        .params
        .apply_rules(&cfg.raw.parameters, cfg.units.length, cfg.units.angle)
        .map_err(|e| cfg.invalid(e.to_string()))?;
    let opts = identify::Options {
        scale_length: cfg
            .raw
            .identifiability
            .as_ref()
            .and_then(|i| i.scale_length.clone()),
    };
    let ident = identify::analyse(&problem, &opts).map_err(|e| cfg.invalid(e))?;
    let s = cfg.raw.solver.clone().unwrap_or_default();
    let method = s.method.clone().unwrap_or_else(|| "lm".into());
    if method != "lm" && method != "trust-region" {
        return Err(cfg
            .invalid(format!(
                "solver.method: unknown method `{method}` (use lm or trust-region)"
            ))
            .into());
    }
    let d = lm::Settings::default();
    let lm = lm::Settings {
        mu: s.mu.unwrap_or(d.mu),
        eta: s.eta.unwrap_or(d.eta),
        delta: s.delta.unwrap_or(d.delta),
        x_tol: s.x_tol.unwrap_or(d.x_tol),
        max_iterations: s.max_iterations.unwrap_or(d.max_iterations),
    };
    lm.validate().map_err(|m| cfg.invalid(m))?;
    let loss = match (&s.loss, s.loss_scale) {
        (None, None) => None,
        (None, Some(_)) => {
            return Err(cfg
                .invalid("solver.loss_scale: needs `solver.loss` (huber or cauchy)")
                .into());
        }
        (Some(name), scale) => Some(
            robust::Loss::parse(name, scale.map(|v| v * cfg.units.length))
                .map_err(|m| cfg.invalid(m))?,
        ),
    };
    let origins = loaded.iter().map(|m| m.data.table.origin.clone()).collect();
    let out_dir = match out_override {
        Some(p) => crate::io::normalize_path(p),
        None => cfg
            .raw
            .output
            .as_ref()
            .and_then(|o| o.dir.as_ref())
            .map(|d| cfg.resolve(d))
            .unwrap_or_else(|| PathBuf::from("out")),
    };
    let mut evaluate = Vec::new();
    for (i, block) in cfg.raw.evaluate.iter().enumerate() {
        let length = match block.get("length") {
            None => None,
            Some(v) => Some(
                v.as_f64()
                    .filter(|l| l.is_finite() && *l > 0.0)
                    .ok_or_else(|| {
                        cfg.invalid(format!(
                            "evaluate[{i}].length: must be a positive number of metres"
                        ))
                    })?,
            ),
        };
        for k in block.keys() {
            let k = k.as_str().unwrap_or_default();
            if ![
                "name",
                "file",
                "series",
                "angle_unit",
                "length_unit",
                "skip_invalid",
                "length",
            ]
            .contains(&k)
            {
                return Err(cfg.invalid(format!("evaluate[{i}].{k}: unknown key (known: name, file, series, angle_unit, length_unit, skip_invalid, length)")).into());
            }
        }
        let mut b = block.clone();
        b.remove("length");
        let m = load_measurement_data(&cfg, i, &b, &problem.model, &[]).map_err(|e| match e {
            RunError::Config(ConfigError::Invalid { file, message }) => {
                RunError::Config(ConfigError::Invalid {
                    file,
                    message: message.replace("measurements[", "evaluate["),
                })
            }
            other => other,
        })?;
        let series = m
            .data
            .table
            .groups()
            .into_iter()
            .map(|(name, rows)| (name, rows.iter().map(|&r| m.data.q[r].clone()).collect()))
            .collect();
        evaluate.push(EvalSet {
            name: m.name,
            series,
            length,
        });
    }
    Ok(Run {
        config: cfg,
        robot,
        problem,
        ident,
        tool_start,
        warnings,
        method,
        lm,
        loss,
        origins,
        out_dir,
        evaluate,
    })
}

/// The problem restricted to the estimated parameters (the others held at their values).
pub struct FreeProblem<'a> {
    /// The full problem.
    pub problem: &'a Problem,
    /// Estimated parameter indices.
    pub free: &'a [usize],
    /// Full parameter vector (values of the held ones).
    pub base: Vec<f64>,
}

impl FreeProblem<'_> {
    /// Full parameter vector for free values `z`.
    pub fn expand(&self, z: &[f64]) -> Vec<f64> {
        let mut x = self.base.clone();
        for (&i, &v) in self.free.iter().zip(z) {
            x[i] = v;
        }
        x
    }
}

impl LeastSquares for FreeProblem<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }
    fn n_residuals(&self) -> usize {
        self.problem.n_residuals
    }
    fn residuals(&self, z: &[f64], r: &mut [f64]) -> Result<(), String> {
        self.problem
            .evaluate(&self.expand(z), r, None)
            .map_err(|e| e.to_string())
    }
    fn jacobian(&self, z: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), String> {
        let mut cols = vec![None; self.problem.params.len()];
        for (c, &i) in self.free.iter().enumerate() {
            cols[i] = Some(c);
        }
        self.problem
            .evaluate_columns(&self.expand(z), r, Some((j, &cols)))
            .map_err(|e| e.to_string())
    }
    fn cost(&self, r: &[f64]) -> f64 {
        self.problem.cost_of(r)
    }
}

/// The outcome of a solve.
pub struct Outcome {
    /// Solver result (over the free parameters).
    pub solution: Solution,
    /// Full parameter vector at the start.
    pub x0: Vec<f64>,
    /// Full parameter vector at the estimate.
    pub x: Vec<f64>,
    /// Standard deviation per parameter (NaN where not estimated).
    pub std: Vec<f64>,
    /// Most correlated estimated pairs (i, j, correlation), strongest first.
    pub correlations: Vec<(usize, usize, f64)>,
    /// Condition number of the column-scaled Jacobian at the estimate.
    pub condition: f64,
    /// Residual points the robust loss down-weighted below 1/2 (empty without a robust loss).
    pub outliers: Vec<crate::outliers::Outlier>,
}

/// Whether a run uses the trust region: `solver.method: trust-region`, or any estimated
/// parameter is bounded.
pub fn uses_trust_region(run: &Run) -> bool {
    run.method == "trust-region"
        || run
            .ident
            .free
            .iter()
            .any(|&i| matches!(run.problem.params.params[i].status, Status::Bounded(..)))
}

/// Bounds `(lower, upper)` of parameters `free` (`-inf`/`+inf` where unbounded).
pub fn bounds_of(params: &ParamSet, free: &[usize]) -> (Vec<f64>, Vec<f64>) {
    free.iter()
        .map(|&i| match params.params[i].status {
            Status::Bounded(lo, hi) => (lo, hi),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        })
        .unzip()
}

/// Whether `x` is on a finite bound of `[lo, hi]`: within `1e-12` relative of it (or beyond).
pub fn at_bound(x: f64, lo: f64, hi: f64) -> bool {
    let finite = [lo, hi].into_iter().filter(|v| v.is_finite());
    let tol = 1e-12 * finite.map(f64::abs).fold(0.0, f64::max);
    (lo.is_finite() && x <= lo + tol) || (hi.is_finite() && x >= hi - tol)
}

/// Solve a prepared run: LM, or the trust region when [`uses_trust_region`]; with a robust
/// loss, IRLS around either ([`robust::solve`]). The returned solution's residuals, Jacobian
/// and costs are those of the plain criterion at the estimate (the history keeps the
/// weighted costs of the IRLS rounds); the uncertainty is that of the final weighted problem
/// over the estimated parameters that are not on a bound.
pub fn solve(run: &Run, mut observe: impl FnMut(&solver::Iteration)) -> Result<Outcome, RunError> {
    let problem = &run.problem;
    let x0 = problem.params.values();
    let free = &run.ident.free;
    let fp = FreeProblem {
        problem,
        free,
        base: x0.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
    let bounded = uses_trust_region(run);
    let (lower, upper) = bounds_of(&problem.params, free);
    let tr = trust_region::Settings::from(&run.lm);
    let mut inner = |p: &dyn LeastSquares, z: &[f64]| {
        if bounded {
            trust_region::solve(p, z, &lower, &upper, &tr, &mut observe)
        } else {
            lm::solve(p, z, &run.lm, &mut observe)
        }
    };
    let (solution, weighted, outliers) = match &run.loss {
        None => (inner(&fp, &z0), None, Vec::new()),
        Some(loss) => {
            let layout = crate::outliers::layout(problem, &x0);
            let rob = robust::solve(
                &fp,
                &layout,
                loss,
                &z0,
                &robust::IrlsSettings::default(),
                &mut inner,
            );
            let flagged = crate::outliers::flagged(problem, &x0, &rob, &run.origins);
            let mut plain = rob.solution.clone();
            let mut r = vec![0.0; fp.n_residuals()];
            if fp.jacobian(&plain.x, &mut r, &mut plain.jacobian).is_ok() {
                plain.final_cost = fp.cost(&r);
                plain.residuals = r;
            }
            let mut r0 = vec![0.0; fp.n_residuals()];
            if fp.residuals(&z0, &mut r0).is_ok() {
                plain.initial_cost = fp.cost(&r0);
            }
            (plain, Some(rob.solution), flagged)
        }
    };
    let x = fp.expand(&solution.x);
    // Parameters on a bound are held there: the covariance is that of the others.
    let keep: Vec<usize> = (0..free.len())
        .filter(|&c| !at_bound(solution.x[c], lower[c], upper[c]))
        .collect();
    let basis = weighted.as_ref().unwrap_or(&solution);
    let jk = DMatrix::from_fn(basis.jacobian.nrows(), keep.len(), |r, c| {
        basis.jacobian[(r, keep[c])]
    });
    let kept: Vec<usize> = keep.iter().map(|&c| free[c]).collect();
    let (std, correlations, condition) = uncertainty_of(problem, &kept, &jk, &basis.residuals);
    Ok(Outcome {
        solution,
        x0,
        x,
        std,
        correlations,
        condition,
        outliers,
    })
}

/// Standard deviations sigma^2 (G^T G)^-1, the worst correlations, and the condition number
/// of the column-scaled Jacobian, from a solution over parameters `free` (its Jacobian has
/// one column per entry of `free`).
pub fn uncertainty(
    problem: &Problem,
    free: &[usize],
    sol: &Solution,
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    uncertainty_of(problem, free, &sol.jacobian, &sol.residuals)
}

/// [`uncertainty`] from a Jacobian `j` (one column per entry of `free`) and residuals `r`:
/// `sigma^2 = |r|^2 / (dof - n)` with `dof` the sum of [`kincal_plugin_sdk::Measurement::dof`]
/// (independent residuals) and `n` the estimated count; `(G^T G)^-1` from the SVD of the
/// column-scaled `G` (no squaring of its condition number).
pub fn uncertainty_of(
    problem: &Problem,
    free: &[usize],
    j: &DMatrix<f64>,
    r: &[f64],
) -> (Vec<f64>, Vec<(usize, usize, f64)>, f64) {
    let np = problem.params.len();
    let mut std = vec![f64::NAN; np];
    let n = free.len();
    if n == 0 || j.ncols() != n || j.nrows() < n {
        return (std, Vec::new(), 1.0);
    }
    let scale = solver::column_norms(j);
    let js = DMatrix::from_fn(j.nrows(), n, |r, c| j[(r, c)] / scale[c]);
    let svd = js.svd(false, true);
    let sv = &svd.singular_values;
    let condition = sv.max() / sv.min();
    let dof: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    let sigma2 = if dof > n {
        r.iter().map(|r| r * r).sum::<f64>() / (dof - n) as f64
    } else {
        f64::NAN
    };
    let Some(vt) = svd.v_t.filter(|_| sv.min() > 0.0 && condition.is_finite()) else {
        return (std, Vec::new(), condition);
    };
    // (Js^T Js)^-1 = V S^-2 V^T
    let inv = DMatrix::from_fn(n, n, |a, b| {
        (0..n)
            .map(|k| vt[(k, a)] * vt[(k, b)] / (sv[k] * sv[k]))
            .sum::<f64>()
    });
    for (c, &i) in free.iter().enumerate() {
        std[i] = (sigma2 * inv[(c, c)]).sqrt() / scale[c];
    }
    let mut corr = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let r = inv[(a, b)] / (inv[(a, a)] * inv[(b, b)]).sqrt();
            corr.push((free[a], free[b], r));
        }
    }
    corr.sort_by(|x, y| {
        y.2.abs()
            .partial_cmp(&x.2.abs())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    corr.truncate(10);
    (std, corr, condition)
}

/// Verdict labels for reports.
pub fn status_label(run: &Run, i: usize, x: &[f64]) -> (&'static str, String) {
    match &run.ident.verdicts[i] {
        Verdict::Fixed => ("fixed", "fixed by the config".into()),
        Verdict::Unidentifiable(r) => ("unidentifiable", r.clone()),
        Verdict::Estimated => match run.problem.params.params[i].status {
            Status::Bounded(lo, hi) if at_bound(x[i], lo, hi) => {
                ("bounded-active", format!("at its bound [{lo}, {hi}]"))
            }
            _ => ("estimated", String::new()),
        },
    }
}

/// A probe-point problem from in-memory series of joint vectors (one measurement `points`),
/// with the model's current parameter values as start. For tests, benchmarks and embedding.
pub fn probe_problem(
    model: &KinematicModel,
    params: ParamSet,
    series: &[Vec<Vec<f64>>],
    pairwise: bool,
) -> Result<Problem, RunError> {
    let mut table = Table::default();
    let mut q = Vec::new();
    for (i, s) in series.iter().enumerate() {
        for row in s {
            q.push(row.clone());
            table.series.push(format!("p{i}"));
            table.origin.push(format!("series {i}"));
        }
    }
    table.rows = q.len();
    let cfg = serde_json::json!({"criterion": if pairwise { "pairwise" } else { "centroid" }});
    let measurement = kincal_probe_point::ProbePointFactory
        .create(&cfg, &table)
        .map_err(|e| RunError::Other(e.to_string()))?;
    let inst = Instance {
        name: "points".into(),
        type_name: "probe-point".into(),
        measurement,
        q,
        origin: table.origin.clone(),
        own_start: 0,
        own_len: 0,
        res_start: 0,
    };
    Ok(Problem::new(model.clone(), params, vec![inst]))
}
