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
    /// Weak-parameter analysis settings (`identifiability.weak`, `weak_tolerance`).
    pub weak: crate::weak::Settings,
    /// Expected pointing noise (m; `identifiability.noise`).
    pub noise: f64,
    /// Each measurement's configured `noise:` (m, see [`crate::noise`]), per instance.
    pub measurement_noise: Vec<Option<f64>>,
    /// `identifiability.prior_scale: auto`: the parameters with the tolerance prior and its
    /// sigma at scale 1; the solve scales them by the evidence of the data.
    pub auto_prior: Vec<(usize, f64)>,
    /// End of the last dwell of the run's MCAP data (ns since the epoch): the time of
    /// `result.mcap`'s messages, so the scene lines up with the source recording.
    pub source_time_ns: Option<u64>,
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
    "noise",
];

/// The built-in measurement factories.
pub fn builtin_factories() -> Vec<Box<dyn MeasurementFactory>> {
    let v: Vec<Box<dyn MeasurementFactory>> = vec![
        Box::new(kincal_probe_point::ProbePointFactory),
        Box::new(kincal_distance::DistanceFactory),
        Box::new(kincal_tracker::TrackerFactory),
    ];
    v.into_iter()
        .chain(
            crate::extension::builtin_extensions()
                .into_iter()
                .map(|f| Box::new(crate::extension::ExtensionTypeFactory(f)) as _),
        )
        .collect()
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
    let robot = with_default_bag(cfg);
    build_robot(&robot, cfg.raw.model.as_deref(), |p| cfg.resolve(p)).map_err(|e| match e {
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
    if let Some(topic) = robot
        .from_bag
        .as_deref()
        .filter(|_| robot.ur_kinematics.is_none())
    {
        let src = urdf_from_bag(robot, topic, &resolve)?;
        let model = match model_kind.unwrap_or(ErrorModel::Full) {
            ErrorModel::Full => KinematicModel::full(&src.chain),
            ErrorModel::Dh => KinematicModel::dh_of_chain(&src.chain)?,
        };
        return Ok((RobotSource::Urdf(Box::new(src)), model));
    }
    if let Some(k) = &robot.ur_kinematics {
        let src = load_ur_kinematics_robot(robot, k, &resolve)?;
        let model = match model_kind.unwrap_or(ErrorModel::Full) {
            ErrorModel::Full => KinematicModel::full(&src.chain),
            ErrorModel::Dh => KinematicModel::dh_of_chain(&src.chain)?,
        };
        return Ok((RobotSource::Urdf(Box::new(src)), model));
    }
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
            let src = crate::model::urdf::load_urdf_args(
                &resolve(urdf),
                robot.base.as_deref(),
                robot.tip.as_deref(),
                &robot.xacro_arg_list().map_err(RunError::Other)?,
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

/// `robot: {from_bag: TOPIC}` without `bag:`: the first measurement `file:` that is a
/// recording (`.mcap`, `.db3`, bag directory).
fn with_default_bag(cfg: &Config) -> crate::config::RobotConfig {
    let mut robot = cfg.raw.robot.clone();
    if robot.from_bag.is_some() && robot.bag.is_none() {
        robot.bag = cfg
            .raw
            .measurements
            .iter()
            .filter_map(|m| m.get("file").and_then(|f| f.as_str()))
            .map(|f| cfg.resolve(Path::new(f)))
            .find(|p| crate::data::bag::is_recording(p));
    }
    robot
}

/// The URDF of `robot: {from_bag: TOPIC}`: the first message on `TOPIC` of the recording
/// `robot.bag`, parsed like a URDF file (errors name `<recording>:<topic>`).
fn urdf_from_bag(
    robot: &crate::config::RobotConfig,
    topic: &str,
    resolve: &impl Fn(&Path) -> PathBuf,
) -> Result<UrdfSource, RunError> {
    let bag = robot.bag.as_ref().ok_or_else(|| {
        RunError::Other(format!(
            "robot.from_bag: no recording to take `{topic}` from: give `bag: <file>` in `robot:`, \
             or a measurement whose `file:` is an .mcap, a .db3 or a rosbag2 directory"
        ))
    })?;
    let path = resolve(bag);
    let name = path.display().to_string();
    let files =
        crate::data::bag::recording_files(&path).map_err(|e| RunError::Other(e.to_string()))?;
    let text = crate::data::mcap::read_first_string(&name, &files, topic).map_err(|e| {
        RunError::Other(format!(
            "robot.from_bag: {e} (record the URDF with the joints, e.g. `ros2 bag record \
             /joint_states {topic}`, or give `robot: {{urdf: <file>}}`)"
        ))
    })?;
    Ok(crate::model::urdf::parse_urdf(
        &text,
        &format!("{name}:{topic}"),
        robot.base.as_deref(),
        robot.tip.as_deref(),
    )?)
}

/// `robot: {ur_kinematics: FILE}` (the UR chain of the file) or `{urdf: U, ur_kinematics:
/// FILE}` (the file applied to the URDF's joint origins).
fn load_ur_kinematics_robot(
    robot: &crate::config::RobotConfig,
    file: &Path,
    resolve: &impl Fn(&Path) -> PathBuf,
) -> Result<UrdfSource, RunError> {
    use crate::model::ur_kinematics::UrKinematics;
    if robot.dh.is_some() {
        return Err(RunError::Other(
            "robot: `ur_kinematics` goes with `urdf` (or alone), not with `dh`".into(),
        ));
    }
    let path = resolve(file);
    let k = UrKinematics::load(&path)?;
    match &robot.urdf {
        Some(u) => {
            let src = crate::model::urdf::load_urdf_args(
                &resolve(u),
                robot.base.as_deref(),
                robot.tip.as_deref(),
                &robot.xacro_arg_list().map_err(RunError::Other)?,
            )?;
            Ok(k.apply(&src)?)
        }
        None if robot.from_bag.is_some() => {
            let topic = robot.from_bag.as_deref().unwrap_or_default();
            Ok(k.apply(&urdf_from_bag(robot, topic, resolve)?)?)
        }
        None => {
            if robot.base.is_some() || robot.tip.is_some() {
                return Err(RunError::Other(
                    "robot: `base`/`tip` need a `urdf`; the chain of a UR kinematics file alone is base_link_inertia -> tool0".into(),
                ));
            }
            Ok(k.to_urdf_source(&path.display().to_string())?)
        }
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
                .invalid(format!(
                    "{}: must be a string, got {}",
                    key(k),
                    crate::input::shorten(&format!("{v:?}"))
                ))
                .into()),
        }
    };
    let name =
        get_str("name")?.ok_or_else(|| cfg.invalid(format!("{}: is required", key("name"))))?;
    let sources: Vec<&str> = ["file", "series", "between"]
        .into_iter()
        .filter(|k| block.contains_key(*k))
        .collect();
    if sources.len() > 1 {
        return Err(cfg
            .invalid(format!(
                "{}: give one of `file`, `series` or `between`, not {}",
                key(sources[1]),
                sources.join(" and ")
            ))
            .into());
    }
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
    // Joint limits are planning limits: readings beyond them are facts, warned about (below),
    // unless the config says `joint_limits: error`.
    let limits_error = cfg.raw.joint_limits.as_deref() == Some("error");
    let no_limits = vec![(None, None); model.limits.len()];
    let limits: &[(Option<f64>, Option<f64>)] = if limits_error {
        &model.limits
    } else {
        &no_limits
    };
    let mut data = if let Some(file) = get_str("file")? {
        let path = cfg.resolve(Path::new(&file));
        if crate::data::bag::is_recording(&path) {
            load_mcap(cfg, idx, block, model, &path)?
        } else {
            load_csv(&path, names, limits, &opts)?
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
        load_series_files(&files, names, limits, &opts)?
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
    let beyond = limit_warnings(model, &data.q, &data.table.origin, &name);
    if limits_error && !beyond.is_empty() {
        // MCAP dwells (the CSV readers refuse such rows themselves).
        return Err(cfg
            .invalid(format!(
                "{}: {} (joint_limits: error)",
                key("file"),
                beyond.join("; ")
            ))
            .into());
    }
    data.warnings.extend(beyond);
    Ok(LoadedMeasurement {
        name,
        type_name,
        block: yaml_to_json(&serde_yaml::Value::Mapping(block.clone())),
        data,
    })
}

/// One warning per joint whose readings in `q` lie beyond the model's limits: the count, the
/// worst excess and where it is.
pub fn limit_warnings(
    model: &KinematicModel,
    q: &[Vec<f64>],
    origin: &[String],
    measurement: &str,
) -> Vec<String> {
    let mut out = Vec::new();
    for (j, &(lo, hi)) in model.limits.iter().enumerate() {
        let mut count = 0;
        let mut worst = (0.0f64, 0usize);
        for (r, row) in q.iter().enumerate() {
            let Some(&v) = row.get(j) else { continue };
            let excess = lo.map_or(0.0, |l| l - v).max(hi.map_or(0.0, |h| v - h));
            if excess > 1e-9 {
                count += 1;
                if excess > worst.0 {
                    worst = (excess, r);
                }
            }
        }
        if count > 0 {
            let prismatic = model.joint_kinds.get(j) == Some(&crate::model::JointKind::Prismatic);
            let (v, u) = if prismatic {
                (worst.0 * 1e3, "mm")
            } else {
                (worst.0.to_degrees(), "deg")
            };
            let at = origin.get(worst.1).map(String::as_str).unwrap_or("?");
            out.push(format!(
                "measurement `{measurement}`: {count} of {} readings of joint `{}` lie beyond its model limits (worst by {v:.3} {u}, at {at}); they are used as recorded (`joint_limits: error` refuses them)",
                q.len(),
                model.joint_names.get(j).map(String::as_str).unwrap_or("?")
            ));
        }
    }
    out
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
                            "{}.{}: unknown key{} (use speed_threshold, min_duration, trim)",
                            key("dwell"),
                            crate::input::shorten(other),
                            crate::input::did_you_mean(
                                other,
                                &["speed_threshold", "min_duration", "trim"]
                            )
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
    let imp = if path.is_dir() {
        // A rosbag2 directory: its files in order, one recording.
        let files =
            crate::data::bag::bag_files(path).map_err(|e| RunError::Other(e.to_string()))?;
        crate::data::mcap::read_dwells_files(
            &path.display().to_string(),
            &files,
            &topic,
            &model.joint_names,
            &opts,
            label_topic.as_deref(),
            crate::progress_enabled(),
        )?
    } else {
        read_dwells(
            path,
            &topic,
            &model.joint_names,
            &opts,
            label_topic.as_deref(),
            crate::progress_enabled(),
        )?
    };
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
        // The end of each dwell in the source recording (s since the epoch), for `result.mcap`.
        columns: [(
            LOG_TIME_COLUMN.to_string(),
            imp.dwells.iter().map(|d| d.end).collect(),
        )]
        .into_iter()
        .collect(),
    };
    Ok(JointData {
        q: imp.dwells.iter().map(|d| d.q.clone()).collect(),
        table,
        warnings: Vec::new(),
    })
}

/// Every key of measurement block `idx` must be a host key or a key of its type's plugin
/// (all plugins' keys if the type is unknown: that error comes later, naming the type); an
/// unknown key names the nearest known one, so a typo like `nmae:` is not reported as a
/// missing `name`.
fn check_block_keys(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    factories: &[Box<dyn MeasurementFactory>],
) -> Result<(), RunError> {
    let type_name = block
        .get("type")
        .and_then(|v| v.as_str())
        .unwrap_or("probe-point");
    let of_type: Vec<&dyn MeasurementFactory> =
        match factories.iter().find(|f| f.type_name() == type_name) {
            Some(f) => vec![f.as_ref()],
            None => factories.iter().map(|f| f.as_ref()).collect(),
        };
    let mut known: Vec<&str> = HOST_KEYS.to_vec();
    known.push("between");
    for f in &of_type {
        known.extend(f.config_keys());
    }
    for k in block.keys() {
        let Some(k) = k.as_str() else {
            return Err(cfg
                .invalid(format!(
                    "measurements[{idx}]: key {} is not a name",
                    crate::input::shorten(&format!("{k:?}"))
                ))
                .into());
        };
        if !known.contains(&k) {
            return Err(cfg
                .invalid(format!(
                    "measurements[{idx}].{}: unknown key for a `{}` measurement{} (known: {})",
                    crate::input::shorten(k),
                    crate::input::shorten(type_name),
                    crate::input::did_you_mean(k, &known),
                    known.join(", ")
                ))
                .into());
        }
    }
    Ok(())
}

/// A warning for every data file that more than one measurement or series (or an `evaluate:`
/// set) reads: the same rows counted twice make the residual statistics look better than the
/// data are (the standard deviations shrink), and held-out rows that were fitted are not
/// held out.
fn warn_repeated_files(cfg: &Config, warnings: &mut Vec<String>) {
    // Training data read twice counts twice; an `evaluate:` set may re-read training data on
    // purpose (the training placement's own figures), so the two lists are checked apart.
    let training = (cfg.raw.measurements.iter().enumerate())
        .map(|(i, b)| (format!("measurements[{i}]"), b))
        .collect::<Vec<_>>();
    let held_out = (cfg.raw.evaluate.iter().enumerate())
        .map(|(i, b)| (format!("evaluate[{i}]"), b))
        .collect::<Vec<_>>();
    for list in [training, held_out] {
        warn_repeated_in(cfg, list, warnings);
    }
}

fn warn_repeated_in(
    cfg: &Config,
    blocks: Vec<(String, &serde_yaml::Mapping)>,
    warnings: &mut Vec<String>,
) {
    let mut seen: Vec<(PathBuf, String)> = Vec::new();
    for (at, b) in blocks {
        let mut files: Vec<(String, &str)> = Vec::new();
        if let Some(f) = b.get("file").and_then(|v| v.as_str()) {
            files.push((format!("{at}.file"), f));
        }
        if let Some(list) = b.get("series").and_then(|v| v.as_sequence()) {
            for (k, s) in list.iter().enumerate() {
                if let Some(f) = s.get("file").and_then(|v| v.as_str()) {
                    files.push((format!("{at}.series[{k}].file"), f));
                }
            }
        }
        for (key, f) in files {
            let p = cfg.resolve(Path::new(f));
            let p = p.canonicalize().unwrap_or(p);
            if let Some((_, first)) = seen.iter().find(|(q, _)| *q == p) {
                warnings.push(format!(
                    "{}: {key}: `{}` is also read by {first}: its rows count twice (the standard \
                     deviations shrink as if there were more data)",
                    cfg.file.display(),
                    crate::input::shorten(f)
                ));
            } else {
                seen.push((p, key));
            }
        }
    }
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

/// A model-extension block (`elastostatic`, ...): no data of its own (it corrects the other
/// measurements' rows, [`crate::extension`]).
fn extension_block(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    type_name: &str,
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
    let json = yaml_to_json(&serde_yaml::Value::Mapping(block.clone()));
    Ok(LoadedMeasurement {
        name: name.to_string(),
        type_name: type_name.into(),
        block: json,
        data: JointData {
            q: Vec::new(),
            table: Table::default(),
            warnings: Vec::new(),
        },
    })
}

/// The parameters-only instance measurement and the extension of extension block `idx`.
fn extension_instance(
    cfg: &Config,
    idx: usize,
    name: &str,
    factory: &dyn kincal_plugin_sdk::ModelExtensionFactory,
    block: &serde_json::Value,
    robot: &RobotSource,
    model: &KinematicModel,
) -> Result<crate::extension::Created, RunError> {
    let (urdf, file) = match robot {
        RobotSource::Urdf(src) => (Some(src.as_ref()), src.file.clone()),
        RobotSource::Dh(_) => (None, "a DH table".to_string()),
    };
    let info = crate::extension::model_info(model, urdf, &file, &cfg.dir)
        .map_err(|e| cfg.invalid(format!("measurements[{idx}] (`{name}`): {e}")))?;
    Ok(crate::extension::create(factory, block, &info)
        .map_err(|e| cfg.invalid(format!("measurements[{idx}] (`{name}`): {e}")))?)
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
        problem
            .fill_poses(k, &prep, &x0, false, &mut buf)
            .map_err(|e| RunError::Other(format!("{}: {e}", cfg.file.display())))?;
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

/// Largest plausible probe length from the flange (m).
const MAX_TCP: f64 = 1.0;
/// Largest plausible disagreement of the per-series pivot TCPs (m).
const MAX_PIVOT_SPREAD: f64 = 0.02;

/// Why a pivot TCP start is not plausible, if it is not: farther than [`MAX_TCP`] from the
/// flange, or per-series estimates that disagree by more than [`MAX_PIVOT_SPREAD`] (the
/// orientations of a series do not vary enough for a well-posed pivot).
fn implausible_pivot(p: &crate::pivot::Pivot) -> Option<String> {
    if p.tcp.norm().is_nan() || p.tcp.norm() > MAX_TCP {
        return Some(format!(
            "the pivot TCP is {:.0} mm from the flange (more than {:.0} mm)",
            p.tcp.norm() * 1e3,
            MAX_TCP * 1e3
        ));
    }
    let spread = p
        .series
        .iter()
        .map(|(t, _)| (t - p.tcp).norm())
        .fold(0.0, f64::max);
    (spread > MAX_PIVOT_SPREAD).then(|| {
        format!(
            "the per-series pivot TCPs disagree by up to {:.1} mm (more than {:.0} mm): the probe orientations of a series vary too little for a well-posed pivot",
            spread * 1e3,
            MAX_PIVOT_SPREAD * 1e3
        )
    })
}

/// Load everything a run needs, decide the TCP start and the identifiability.
pub fn prepare(config_path: &Path, out_override: Option<&Path>) -> Result<Run, RunError> {
    prepare_config(Config::load(config_path)?, out_override)
}

/// [`prepare`] from a loaded (possibly edited, e.g. by cross-validation) config.
pub fn prepare_config(cfg: Config, out_override: Option<&Path>) -> Result<Run, RunError> {
    let (robot, model) = load_robot(&cfg)?;
    let mut warnings: Vec<String> = model.notes.clone();
    // Measurements.
    let mut factories = builtin_factories();
    factories.extend(crate::plugin_host::factories_for(&cfg, &mut warnings)?);
    let ext_factories = crate::extension::factories_for(&cfg, &factories, &mut warnings)?;
    factories.extend(crate::extension::as_measurement_types(&ext_factories));
    if cfg.raw.measurements.is_empty() {
        return Err(cfg
            .invalid("measurements: at least one measurement is needed")
            .into());
    }
    let mut pending_ext = Vec::new();
    let mut loaded: Vec<LoadedMeasurement> = Vec::new();
    for (i, block) in cfg.raw.measurements.iter().enumerate() {
        check_block_keys(&cfg, i, block, &factories)?;
        let m = match block.get("type").and_then(|v| v.as_str()) {
            Some(t) if ext_factories.iter().any(|f| f.type_name() == t) => {
                extension_block(&cfg, i, block, t, &loaded)?
            }
            _ => load_measurement_data(&cfg, i, block, &model, &loaded)?,
        };
        warnings.extend(m.data.warnings.iter().cloned());
        loaded.push(m);
    }
    warn_repeated_files(&cfg, &mut warnings);
    let mut instances = Vec::new();
    let mut measurement_noise = Vec::new();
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
                            "measurements[{i}].{k}: unknown key for a `{}` measurement{} (known: {})",
                            m.type_name,
                            crate::input::did_you_mean(k, &all),
                            all.join(", ")
                        ))
                        .into());
                }
            }
        }
        let ext = ext_factories.iter().find(|f| f.type_name() == m.type_name);
        let measurement = match ext {
            Some(f) => {
                let (meas, e) =
                    extension_instance(&cfg, i, &m.name, f.as_ref(), &m.block, &robot, &model)?;
                pending_ext.push((i, e));
                meas
            }
            None => factory
                .create(&m.block, &m.data.table)
                .map_err(|e| cfg.invalid(format!("measurements[{i}] (`{}`): {e}", m.name)))?,
        };
        measurement_noise.push(match m.block.get("noise") {
            None => None,
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() && x > 0.0 && measurement.residual_count() > 0 => {
                    Some(x * cfg.units.length)
                }
                Some(x) if x.is_finite() && x > 0.0 => {
                    return Err(cfg
                        .invalid(format!(
                            "measurements[{i}].noise: `{}` has no residuals of its own to weigh; remove `noise:`",
                            m.name
                        ))
                        .into());
                }
                _ => {
                    return Err(cfg
                        .invalid(format!(
                            "measurements[{i}].noise: must be a positive length (config units), got {}",
                            crate::input::shorten(&v.to_string())
                        ))
                        .into());
                }
            },
        });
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
        match implausible_pivot(&pivot) {
            None => ToolStart::Pivot {
                tcp: pivot.tcp,
                series: pivot.series,
            },
            Some(why) => {
                // An ill-posed pivot start sends the solver far away: start from the given
                // TCP or the flange instead, and say so.
                let t = given.unwrap_or_else(Vector3::zeros);
                warnings.push(format!(
                    "tool.init: pivot: {why}; starting from the {} TCP ({:.1}, {:.1}, {:.1}) mm instead",
                    if given.is_some() { "given" } else { "flange (zero)" },
                    t.x * 1e3,
                    t.y * 1e3,
                    t.z * 1e3
                ));
                ToolStart::Given(t)
            }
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
        .map(|m| crate::extension::MeasurementData {
            block: &m.block,
            table: &m.data.table,
        })
        .collect();
    crate::extension::attach(&mut problem, pending_ext, &data).map_err(|e| cfg.invalid(e))?;
    // Closed-form starts of the plugins' own parameters.
    let x0 = problem.params.values();
    for k in 0..problem.instances.len() {
        let inst = &problem.instances[k];
        let prep = problem.model.prepare(&x0[..problem.n_kin()]);
        let mut buf = crate::problem::PoseBuffers::default();
        problem
            .fill_poses(k, &prep, &x0, false, &mut buf)
            .map_err(|e| RunError::Other(format!("{}: {e}", cfg.file.display())))?;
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
    let auto_prior = default_priors(&cfg, &mut problem)?;
    problem
        .params
        .apply_rules(&cfg.raw.parameters, cfg.units.length, cfg.units.angle)
        .map_err(|e| cfg.invalid(e.to_string()))?;
    // Rules with their own `prior:` keep it.
    let auto_prior: Vec<(usize, f64)> = auto_prior
        .into_iter()
        .filter(|&(i, s0)| {
            let p = &problem.params.params[i];
            p.prior == Some((p.nominal, s0))
        })
        .collect();
    let opts = identify::Options {
        scale_length: cfg
            .raw
            .identifiability
            .as_ref()
            .and_then(|i| i.scale_length.clone()),
    };
    let ident = identify::analyse(&problem, &opts).map_err(|e| cfg.invalid(e))?;
    let weak = weak_settings(&cfg)?;
    let noise = match cfg.raw.identifiability.as_ref().and_then(|i| i.noise) {
        None => crate::diagnose::DEFAULT_NOISE,
        Some(v) if v.is_finite() && v > 0.0 => v * cfg.units.length,
        Some(v) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.noise: must be a positive length, got {v}"
                ))
                .into());
        }
    };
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
    if loss.is_some() && measurement_noise.iter().any(Option::is_some) {
        let i = measurement_noise
            .iter()
            .position(Option::is_some)
            .unwrap_or(0);
        return Err(cfg
            .invalid(format!(
                "measurements[{i}].noise: cannot be combined with solver.loss (the robust loss measures residual lengths unweighted); remove one of them"
            ))
            .into());
    }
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
                let known = [
                    "name",
                    "file",
                    "series",
                    "angle_unit",
                    "length_unit",
                    "skip_invalid",
                    "length",
                ];
                return Err(cfg
                    .invalid(format!(
                        "evaluate[{i}].{}: unknown key{} (known: {})",
                        crate::input::shorten(k),
                        crate::input::did_you_mean(k, &known),
                        known.join(", ")
                    ))
                    .into());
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
    let warnings = (warnings.iter())
        .map(|w| crate::input::bound_message(w))
        .collect();
    let source_time_ns = source_time_ns(&loaded);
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
        weak,
        noise,
        measurement_noise,
        auto_prior,
        source_time_ns,
    })
}

/// Table column of MCAP data: the end of each dwell in the recording (s since the epoch).
pub const LOG_TIME_COLUMN: &str = "log_time";

/// The end of the last dwell of the MCAP data of a run (ns since the epoch), if any.
fn source_time_ns(loaded: &[LoadedMeasurement]) -> Option<u64> {
    loaded
        .iter()
        .filter_map(|m| m.data.table.columns.get(LOG_TIME_COLUMN))
        .flatten()
        .copied()
        .filter(|t| t.is_finite() && *t > 0.0)
        .fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.max(t))))
        .map(|t| (t * 1e9).round().min(u64::MAX as f64) as u64)
}

/// Default prior of the `full` error model: manufacturing tolerances of the joint origins
/// (translation [`PRIOR_LENGTH`], rotation and zero offset [`PRIOR_ANGLE`]), pulling each
/// correction toward 0 with that standard deviation; not on the TCP (a new tool every time) nor
/// the base. Off for `dh`, so the seed paper's method stays exactly eq. (17).
/// `identifiability.priors: none` turns it off; rules with `prior:` override it per parameter.
pub const PRIOR_LENGTH: f64 = 1.0e-3;
/// See [`PRIOR_LENGTH`] (rad, 0.5 deg).
pub const PRIOR_ANGLE: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// Returns, for `prior_scale: auto`, the parameters given the tolerance prior (with its sigma
/// at scale 1), whose scale the solve chooses.
fn default_priors(cfg: &Config, problem: &mut Problem) -> Result<Vec<(usize, f64)>, RunError> {
    let choice = cfg
        .raw
        .identifiability
        .as_ref()
        .and_then(|i| i.priors.clone());
    let on = match choice.as_deref() {
        None => problem.model.error_model == ErrorModel::Full,
        Some("tolerance") => true,
        Some("none") => false,
        Some(other) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.priors: unknown `{other}` (use tolerance or none)"
                ))
                .into());
        }
    };
    let scale = match cfg
        .raw
        .identifiability
        .as_ref()
        .and_then(|i| i.prior_scale.clone())
    {
        None => 1.0,
        Some(crate::config::PriorScale::Value(v)) => v,
        // `auto`: the tolerance model as the shape; its scale chosen by the evidence of the
        // data at solve time (see [`evidence_scale`]).
        Some(crate::config::PriorScale::Word(w)) if w == "auto" => f64::INFINITY,
        Some(crate::config::PriorScale::Word(w)) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.prior_scale: must be a number >= 0 or `auto`, got `{}`",
                    crate::input::shorten(&w)
                ))
                .into());
        }
    };
    let auto = scale == f64::INFINITY;
    if !(auto || scale.is_finite() && scale >= 0.0) {
        return Err(cfg
            .invalid(format!(
                "identifiability.prior_scale: must be >= 0, got {scale}"
            ))
            .into());
    }
    let scale = if auto { 1.0 } else { scale };
    let mut set = Vec::new();
    if !on || scale == 0.0 {
        return Ok(set);
    }
    let nk = problem.n_kin();
    let tool = problem.model.tool_params;
    for (i, p) in problem.params.params.iter_mut().enumerate().take(nk) {
        if tool.contains(&i) || p.name.starts_with("base.") {
            continue;
        }
        let sigma = match p.unit {
            crate::params::Unit::Metre => PRIOR_LENGTH,
            crate::params::Unit::Radian => PRIOR_ANGLE,
            _ => continue,
        };
        p.prior = Some((p.nominal, sigma * scale));
        if auto {
            set.push((i, sigma));
        }
    }
    Ok(set)
}

fn weak_settings(cfg: &Config) -> Result<crate::weak::Settings, RunError> {
    let mut w = crate::weak::Settings::default();
    let Some(id) = cfg.raw.identifiability.as_ref() else {
        return Ok(w);
    };
    match id.weak.as_deref() {
        None | Some("hold") => {}
        Some("estimate") => w.policy = crate::weak::Policy::Estimate,
        Some("prior") => w.policy = crate::weak::Policy::Prior,
        Some(other) => {
            return Err(cfg
                .invalid(format!(
                    "identifiability.weak: unknown policy `{other}` (use hold, prior or estimate)"
                ))
                .into());
        }
    }
    if let Some(t) = id.weak_tolerance {
        if !(t.is_finite() && t > 0.0) {
            return Err(cfg
                .invalid(format!(
                    "identifiability.weak_tolerance: must be a positive length, got {t}"
                ))
                .into());
        }
        w.tolerance = t * cfg.units.length;
    }
    Ok(w)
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
    fn normal_equations(
        &self,
        z: &[f64],
        r: &mut [f64],
    ) -> Result<(DMatrix<f64>, nalgebra::DVector<f64>), String> {
        let mut cols = vec![None; self.problem.params.len()];
        for (c, &i) in self.free.iter().enumerate() {
            cols[i] = Some(c);
        }
        self.problem
            .normal_equations_columns(&self.expand(z), r, &cols, self.free.len())
            .map_err(|e| e.to_string())
    }
    fn streams(&self) -> bool {
        true
    }
}

/// A least-squares problem with prior rows appended (MAP): `w_k (z[col_k] - mean_k)` per prior,
/// `w_k = s / sigma_k` with `s` the residual noise of the measurements, so that a prior of
/// standard deviation `sigma_k` weighs like a measurement of that precision.
pub struct Priored<'a> {
    /// The data problem.
    pub inner: &'a dyn LeastSquares,
    /// `(column, mean, weight)` per prior.
    pub priors: Vec<(usize, f64, f64)>,
}

impl LeastSquares for Priored<'_> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals() + self.priors.len()
    }
    fn residuals(&self, z: &[f64], r: &mut [f64]) -> Result<(), String> {
        let n = self.inner.n_residuals();
        self.inner.residuals(z, &mut r[..n])?;
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
        }
        Ok(())
    }
    fn jacobian(&self, z: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), String> {
        let n = self.inner.n_residuals();
        // The data rows fill the first `n` rows of each column (column-major layout with
        // `nrows` stride), the prior rows are written after.
        self.inner.jacobian(z, &mut r[..n], j)?;
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
            for col in 0..j.ncols() {
                j[(n + k, col)] = if col == c { w } else { 0.0 };
            }
        }
        Ok(())
    }
    fn cost(&self, r: &[f64]) -> f64 {
        let n = self.inner.n_residuals();
        self.inner.cost(&r[..n]) + r[n..].iter().map(|v| v * v).sum::<f64>()
    }
    fn normal_equations(
        &self,
        z: &[f64],
        r: &mut [f64],
    ) -> Result<(DMatrix<f64>, nalgebra::DVector<f64>), String> {
        let n = self.inner.n_residuals();
        let (mut jtj, mut jtr) = self.inner.normal_equations(z, &mut r[..n])?;
        // prior row k: `w (z[c] - mean)`, Jacobian `w` in column c
        for (k, &(c, mean, w)) in self.priors.iter().enumerate() {
            r[n + k] = w * (z[c] - mean);
            jtj[(c, c)] += w * w;
            jtr[c] += w * r[n + k];
        }
        Ok((jtj, jtr))
    }
    fn streams(&self) -> bool {
        self.inner.streams()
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
    /// Final verdict per parameter: the structural ones of [`Run::ident`] plus `weak`.
    pub verdicts: Vec<Verdict>,
    /// Indices of the parameters the final solve estimated (`solution.x` is over these): the
    /// structurally identifiable ones of [`Run::ident`] less the weak ones held.
    pub free: Vec<usize>,
    /// The weak parameters found (held or estimated according to the policy).
    pub weak: Vec<crate::weak::WeakParam>,
    /// Prior rows in the final fit (user priors and `weak: prior`).
    pub priors: usize,
    /// Warnings and diagnostics of the solve (for the terminal and the reports).
    pub warnings: Vec<String>,
    /// Why this result must not be used as a calibration (see [`crate::diagnose`]), if so.
    pub refusal: Option<String>,
    /// Each measurement's noise where the config gives one to some measurement (the run is
    /// then weighted by them, see [`crate::noise`]); empty otherwise.
    pub noise: Vec<crate::noise::MeasurementNoise>,
    /// `identifiability.prior_scale: auto`: the scale the evidence chose.
    pub prior_scale: Option<f64>,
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
pub fn solve(run: &Run, observe: impl FnMut(&solver::Iteration)) -> Result<Outcome, RunError> {
    let mut out = solve_holding_weak(run, observe)?;
    let d = crate::diagnose::diagnose(run, &out, run.noise);
    out.warnings.extend(d.warnings);
    out.refusal = d.refusal;
    Ok(out)
}

/// [`solve`] without the diagnostics: a first fit over the structurally identifiable
/// parameters (without priors) gives the noise level; then the weak parameters are found
/// (taking the priors into account) and, if some are weak or priors are given, the final fit:
/// without the weak ones (`weak: hold`), with a prior on them (`weak: prior`), or with them
/// (`weak: estimate`), the priors as MAP rows weighted against that noise.
fn solve_holding_weak(
    run: &Run,
    mut observe: impl FnMut(&solver::Iteration),
) -> Result<Outcome, RunError> {
    // Measurements of different precision (`noise:`): weights from the given noises, the
    // others estimated from an unweighted first fit (see [`crate::noise`]).
    let weights = if run.measurement_noise.iter().any(Option::is_some) {
        let unweighted = if run.measurement_noise.iter().all(Option::is_some) {
            None
        } else {
            Some(solve_free(
                run,
                &run.ident.free,
                &[],
                None,
                None,
                &mut observe,
            )?)
        };
        let w = crate::noise::weights(
            &run.problem,
            &run.measurement_noise,
            unweighted.as_ref().map(|o| o.solution.residuals.as_slice()),
            run.ident.free.len(),
        );
        if w.is_none()
            && let Some(mut o) = unweighted
        {
            o.warnings.push(
                "measurement noise: the noise of the measurements without `noise:` cannot be estimated (no redundant data); the measurements were weighted alike".into(),
            );
            return Ok(o);
        }
        w
    } else {
        None
    };
    let weights = weights.as_ref();
    let first = solve_free(run, &run.ident.free, &[], None, weights, &mut observe)?;
    let params = &run.problem.params.params;
    let Some((sigma2, levers)) = noise_and_levers(run, &first, weights) else {
        return Ok(first);
    };
    let lever = |i: usize| levers.get(i).copied();
    // `prior_scale: auto`: the tolerance prior's scale by the evidence of the data.
    let s_noise = weights.map_or(sigma2.sqrt(), |w| w.s_ref);
    let auto = (!run.auto_prior.is_empty())
        .then(|| evidence_scale(run, weights, s_noise))
        .flatten();
    let user_priors: Vec<(usize, f64, f64)> = run
        .ident
        .free
        .iter()
        .filter_map(|&i| {
            let (m, s) = params[i].prior?;
            match (auto, run.auto_prior.iter().find(|a| a.0 == i)) {
                (Some(k), Some(&(_, s0))) => Some((i, m, k * s0)),
                _ => Some((i, m, s)),
            }
        })
        .collect();
    // The residual noise the prior rows are weighed against: the estimate of the first fit,
    // or with given measurement noises the noise of a weighted residual.
    let s = s_noise;
    let user_priors: Vec<(usize, f64, f64)> = user_priors
        .into_iter()
        .map(|(i, m, sigma)| (i, m, s / sigma))
        .collect();
    let weak = find_weak_with(run, &first, sigma2, &lever, &user_priors, weights);
    if weak.is_empty() && user_priors.is_empty() {
        return Ok(first);
    }
    let policy = run.weak.policy;
    let hold = policy == crate::weak::Policy::Hold;
    let tool = run.problem.model.tool_params;
    if hold
        && matches!(run.tool_start, ToolStart::Pivot { .. })
        && weak.iter().any(|w| tool.contains(&w.index))
    {
        let list: Vec<String> = weak
            .iter()
            .filter(|w| tool.contains(&w.index))
            .map(|w| format!("`{}` ±{:.3} mm", params[w.index].name, w.std * 1e3))
            .collect();
        return Err(RunError::Other(format!(
            "{}: the data cannot determine the TCP (probe tip): {} (tolerance {:.3} mm). The probe orientations of each series vary too little; record poses whose tool orientations differ by tens of degrees, or give the TCP as `tool: {{xyz: [...]}}` with `{{match: \"tool.*\", status: fixed}}`. Nothing written.",
            run.config.file.display(),
            list.join(", "),
            run.weak.tolerance * 1e3
        )));
    }
    let mut verdicts = run.ident.verdicts.clone();
    for w in &weak {
        let partner = w
            .partner
            .filter(|p| p.1.abs() > 0.9)
            .map(|(j, r)| format!("; correlation {r:+.4} with `{}`", params[j].name))
            .unwrap_or_default();
        let (v, u) = crate::report::human(w.std, params[w.index].unit.symbol());
        verdicts[w.index] = Verdict::Weak(format!(
            "the data determines it only to ±{v:.4} {u} (moves the tool by ±{:.3} mm; tolerance {:.3} mm){partner}; {}",
            w.effect * 1e3,
            run.weak.tolerance * 1e3,
            match policy {
                crate::weak::Policy::Hold =>
                    "held at its start value (identifiability.weak: prior or estimate to use it)",
                crate::weak::Policy::Prior =>
                    "estimated with a prior at its start value of std tolerance / lever (identifiability.weak: prior)",
                crate::weak::Policy::Estimate =>
                    "estimated anyway (identifiability.weak: estimate)",
            }
        ));
    }
    let is_weak = |i: usize| weak.iter().any(|w| w.index == i);
    let free: Vec<usize> = run
        .ident
        .free
        .iter()
        .copied()
        .filter(|&i| !(hold && is_weak(i)))
        .collect();
    // Prior rows: the user's, plus (weak: prior) one per weak parameter with std tolerance /
    // lever at its start value.
    let x0 = run.problem.params.values();
    let mut rows = Vec::new();
    for (c, &i) in free.iter().enumerate() {
        if let Some(&(_, mean, weight)) = user_priors.iter().find(|u| u.0 == i) {
            rows.push((c, mean, weight));
        } else if policy == crate::weak::Policy::Prior && is_weak(i) {
            let sigma = run.weak.tolerance / lever(i).unwrap_or(1.0).max(1e-12);
            rows.push((c, x0[i], s / sigma));
        }
    }
    let mut out = solve_free(run, &free, &rows, Some(s), weights, &mut observe)?;
    if !weak.is_empty() {
        out.warnings.push(format!(
            "{} weak parameter(s) {}: {} (the data determines them worse than the tolerance of {:.3} mm at the tool; see their reasons)",
            weak.len(),
            match policy {
                crate::weak::Policy::Hold => "held at their start values",
                crate::weak::Policy::Prior => "estimated with priors at their start values",
                crate::weak::Policy::Estimate => "estimated anyway",
            },
            weak.iter()
                .map(|w| format!("`{}`", params[w.index].name))
                .collect::<Vec<_>>()
                .join(", "),
            run.weak.tolerance * 1e3
        ));
    }
    out.verdicts = verdicts;
    out.weak = weak;
    out.priors = rows.len();
    out.prior_scale = auto;
    Ok(out)
}

/// `identifiability.prior_scale: auto`: the scale `k` of the tolerance prior (sigmas
/// `k sigma_0`) that maximises the evidence of the data (type-II maximum likelihood, the
/// model linearised at the start): with `G = J^T J`, `g = J^T r_0` of the (weighted) data at
/// the start over the structurally identifiable parameters, `L = diag(s^2 / (k sigma_0)^2)` on
/// the prior's parameters and `s` the residual noise,
/// `-2 log p(data | k) = (r_0^T r_0 - g^T (G + L)^-1 g) / s^2 + log det (G + L) - log det L`
/// (+ const). `k` from a log grid 1/16 .. 4 (quarter octaves). `None` if it cannot be
/// evaluated.
pub fn evidence_scale(run: &Run, weights: Option<&crate::noise::Weights>, s: f64) -> Option<f64> {
    let free = &run.ident.free;
    let x0 = run.problem.params.values();
    let fp = FreeProblem {
        problem: &run.problem,
        free,
        base: x0.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
    let (r, j) = crate::noise::Weighted::new(&fp, weights).jacobian_at(&z0)?;
    let n = free.len();
    let scale = solver::column_norms(&j);
    if scale.iter().any(|v| !(v.is_finite() && *v > 0.0)) || !(s.is_finite() && s > 0.0) {
        return None;
    }
    let js = DMatrix::from_fn(j.nrows(), n, |a, b| j[(a, b)] / scale[b]);
    let g_mat = js.tr_mul(&js);
    let rv = nalgebra::DVector::from_column_slice(&r);
    let g = js.tr_mul(&rv);
    let rr = rv.norm_squared();
    let prior_cols: Vec<(usize, f64)> = free
        .iter()
        .enumerate()
        .filter_map(|(c, &i)| run.auto_prior.iter().find(|a| a.0 == i).map(|a| (c, a.1)))
        .collect();
    if prior_cols.is_empty() {
        return None;
    }
    let minus2l = |k: f64| -> Option<f64> {
        let mut a = g_mat.clone();
        let mut logdet_l = 0.0;
        for &(c, s0) in &prior_cols {
            // In the scaled columns: lambda / scale^2.
            let l = (s / (k * s0)).powi(2) / (scale[c] * scale[c]);
            a[(c, c)] += l;
            logdet_l += l.ln();
        }
        let ch = a.cholesky()?;
        let logdet_a: f64 = 2.0 * ch.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
        let sol = ch.solve(&g);
        let min = (rr - g.dot(&sol)) / (s * s);
        Some(min + logdet_a - logdet_l)
    };
    (-16..=8)
        .map(|q| 2f64.powf(q as f64 / 4.0))
        .filter_map(|k| minus2l(k).filter(|v| v.is_finite()).map(|v| (k, v)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

/// The residual variance of a first fit (`|r|^2 / (dof - n)`) and the lever of every
/// kinematic parameter (RMS tool-point motion per unit, at the start); `None` without
/// redundancy.
fn noise_and_levers(
    run: &Run,
    first: &Outcome,
    weights: Option<&crate::noise::Weights>,
) -> Option<(f64, Vec<f64>)> {
    let problem = &run.problem;
    let free = &run.ident.free;
    let nk = problem.n_kin();
    let dof: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
    if free.is_empty() || dof <= free.len() {
        return None;
    }
    let r = &first.solution.residuals;
    let sigma2 = match weights {
        None => r.iter().map(|r| r * r).sum::<f64>(),
        Some(w) => r
            .iter()
            .zip(&w.w)
            .map(|(r, w)| (r * w).powi(2))
            .sum::<f64>(),
    } / (dof - free.len()) as f64;
    let lever = crate::normal::levers(problem, &first.x0[..nk]);
    Some((sigma2, lever))
}

/// The weak parameters of a run (see [`crate::weak`]) with residual variance `sigma2` (of a
/// first fit), levers, priors `(param, mean, weight)` and residual weights:
/// the (weighted) normal matrix at the start plus `weight^2` on the diagonal of each prior.
fn find_weak_with(
    run: &Run,
    first: &Outcome,
    sigma2: f64,
    lever: &dyn Fn(usize) -> Option<f64>,
    priors: &[(usize, f64, f64)],
    weights: Option<&crate::noise::Weights>,
) -> Vec<crate::weak::WeakParam> {
    let problem = &run.problem;
    let free = &run.ident.free;
    let fp = FreeProblem {
        problem,
        free,
        base: first.x0.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| first.x0[i]).collect();
    let wfp = crate::noise::Weighted::new(&fp, weights);
    let lsq: &dyn LeastSquares = if weights.is_some() { &wfp } else { &fp };
    let mut r = vec![0.0; lsq.n_residuals()];
    let jtj = if lsq.n_residuals() > solver::STREAM_RESIDUALS {
        lsq.normal_equations(&z0, &mut r).map(|(a, _)| a)
    } else {
        let mut j = DMatrix::zeros(lsq.n_residuals(), free.len());
        lsq.jacobian(&z0, &mut r, &mut j).map(|_| j.tr_mul(&j))
    };
    let Ok(mut jtj) = jtj else {
        return Vec::new();
    };
    for &(i, _, weight) in priors {
        if let Some(c) = free.iter().position(|&k| k == i) {
            jtj[(c, c)] += weight * weight;
        }
    }
    crate::weak::select(&jtj, free, sigma2, lever, run.weak.tolerance)
}

/// `prior_noise`: the residual noise `s` the prior rows' weights `s / sigma` were made with;
/// with priors the covariance is the MAP posterior at that noise (`s^2 (J^T J + W)^-1`, never
/// wider than a prior), not one rescaled by the final residuals.
fn solve_free(
    run: &Run,
    free: &[usize],
    priors: &[(usize, f64, f64)],
    prior_noise: Option<f64>,
    weights: Option<&crate::noise::Weights>,
    observe: &mut dyn FnMut(&solver::Iteration),
) -> Result<Outcome, RunError> {
    let problem = &run.problem;
    let x0 = problem.params.values();
    let data = FreeProblem {
        problem,
        free,
        base: x0.clone(),
    };
    // Residuals weighted by the measurements' noise (`noise:`), if any.
    let weighted_data = crate::noise::Weighted::new(&data, weights);
    let data_w: &dyn LeastSquares = if weights.is_some() {
        &weighted_data
    } else {
        &data
    };
    // Prior rows `(column in free, mean, weight)`; without any the data problem itself.
    let pri = Priored {
        inner: data_w,
        priors: priors.to_vec(),
    };
    let fp: &dyn LeastSquares = if priors.is_empty() { data_w } else { &pri };
    let z0: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
    let bounded = run.method == "trust-region"
        || free
            .iter()
            .any(|&i| matches!(problem.params.params[i].status, Status::Bounded(..)));
    let (lower, upper) = bounds_of(&problem.params, free);
    let tr = trust_region::Settings::from(&run.lm);
    let mut inner = |p: &dyn LeastSquares, z: &[f64]| {
        if bounded {
            trust_region::solve(p, z, &lower, &upper, &tr, &mut *observe)
        } else {
            lm::solve(p, z, &run.lm, &mut *observe)
        }
    };
    let (solution, weighted, outliers) = match &run.loss {
        None => (inner(fp, &z0), None, Vec::new()),
        Some(loss) => {
            let layout = crate::outliers::layout(problem, &x0);
            let rob = robust::solve(
                fp,
                &layout,
                loss,
                &z0,
                &robust::IrlsSettings::default(),
                &mut inner,
            );
            let flagged = crate::outliers::flagged(problem, &x0, &rob, &run.origins);
            let mut plain = rob.solution.clone();
            let mut r = vec![0.0; data.n_residuals()];
            if data.jacobian(&plain.x, &mut r, &mut plain.jacobian).is_ok() {
                plain.final_cost = data.cost(&r);
                plain.residuals = r;
            }
            let mut r0 = vec![0.0; data.n_residuals()];
            if data.residuals(&z0, &mut r0).is_ok() {
                plain.initial_cost = data.cost(&r0);
            }
            // The robust fit must not be worse than the start on the plain criterion.
            if plain.final_cost.is_nan() || plain.final_cost > plain.initial_cost {
                plain.status = solver::Status::CostIncreased;
            }
            (plain, Some(rob.solution), flagged)
        }
    };
    let mut solution = solution;
    if (!priors.is_empty() || weights.is_some()) && weighted.is_none() {
        // Report the data criterion (the prior rows only shape the estimate); the Jacobian
        // keeps the prior rows, so the covariance below is the posterior one.
        let mut r = vec![0.0; data.n_residuals()];
        if data.residuals(&solution.x, &mut r).is_ok() {
            solution.final_cost = data.cost(&r);
            solution.residuals = r;
        }
        let mut r0 = vec![0.0; data.n_residuals()];
        if data.residuals(&z0, &mut r0).is_ok() {
            solution.initial_cost = data.cost(&r0);
        }
    }
    let x = data.expand(&solution.x);
    // Parameters on a bound are held there: the covariance is that of the others.
    let keep: Vec<usize> = (0..free.len())
        .filter(|&c| !at_bound(solution.x[c], lower[c], upper[c]))
        .collect();
    let basis = weighted.as_ref().unwrap_or(&solution);
    let kept: Vec<usize> = keep.iter().map(|&c| free[c]).collect();
    // The covariance from the residuals the Jacobian belongs to (weighted, if so).
    let rw: Vec<f64> = match weights {
        Some(w) if weighted.is_none() => (basis.residuals.iter().zip(&w.w))
            .map(|(r, w)| r * w)
            .collect(),
        _ => basis.residuals.clone(),
    };
    let (std, correlations, condition) = match &basis.gram {
        // a streamed solve: from J^T J (no dense Jacobian)
        Some(g) => crate::normal::uncertainty_of_gram(
            problem,
            &kept,
            &g.select_rows(&keep).select_columns(&keep),
            &rw,
        ),
        None => {
            let jk = DMatrix::from_fn(basis.jacobian.nrows(), keep.len(), |r, c| {
                basis.jacobian[(r, keep[c])]
            });
            uncertainty_of(problem, &kept, &jk, &rw)
        }
    };
    let mut std = std;
    if let Some(s) = prior_noise.filter(|_| !priors.is_empty() && weighted.is_none()) {
        // uncertainty_of scales by the residual variance |r|^2 / (dof - n): use s^2 instead.
        let dof: usize = problem.instances.iter().map(|i| i.measurement.dof()).sum();
        let n = kept.len();
        let used = (dof > n).then(|| rw.iter().map(|v| v * v).sum::<f64>() / (dof - n) as f64);
        if let Some(u) = used.filter(|u| u.is_finite() && *u > 0.0)
            && s.is_finite()
            && s > 0.0
        {
            let f = s / u.sqrt();
            for &i in &kept {
                std[i] *= f;
            }
        }
    }
    Ok(Outcome {
        solution,
        x0,
        x,
        std,
        correlations,
        condition,
        outliers,
        verdicts: run.ident.verdicts.clone(),
        free: free.to_vec(),
        weak: Vec::new(),
        priors: 0,
        warnings: Vec::new(),
        refusal: None,
        noise: weights.map(|w| w.noise.clone()).unwrap_or_default(),
        prior_scale: None,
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
pub fn status_label(
    run: &Run,
    verdicts: &[Verdict],
    i: usize,
    x: &[f64],
) -> (&'static str, String) {
    match &verdicts[i] {
        Verdict::Fixed => ("fixed", "fixed by the config".into()),
        Verdict::Unidentifiable(r) => ("unidentifiable", r.clone()),
        Verdict::Weak(r) => ("weak", r.clone()),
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
