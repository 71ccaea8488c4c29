//! Model extensions in a run (the host side of [`kincal_plugin_sdk::extension`]).
//!
//! An extension block (`type: elastostatic`, `type: joint-harmonics`, or a dynamic plugin's
//! type) sits among the measurements: it has no data and no residuals, only parameters (an
//! [`ExtensionParams`] instance carries them, so reports and rules treat them like any other
//! own parameters). [`attach`] builds the problem's [`Applied`] extensions: for every row of
//! every measurement it applies to (host key `apply_to`, default all), the load of the row;
//! [`Applied::fill`] evaluates the rows at `q + sum_e dq_e(q)` and appends the extension
//! parameters as Jacobian columns `(d pose / d q)(q_eff) (d dq / d p_ext)`.

pub use crate::applied::{Active, Applied};
pub use crate::builtins::{ExtensionTypeFactory, builtin_extensions};
use crate::kinematics::KinematicModel;
use crate::model::JointKind;
use crate::problem::Problem;
use kincal_plugin_sdk::{
    Gauge, Inertial, JointType, LinkBody, Measurement, MeasurementFactory, ModelExtension,
    ModelExtensionFactory, ModelInfo, Output, ParamSpec, PluginError, Poses, Table,
};
use nalgebra::Isometry3;
use std::sync::Arc;

/// Errors of setting up model extensions; each names the file or config key at fault.
#[derive(Debug, thiserror::Error)]
pub enum ExtensionError {
    /// The URDF could not be read for its links.
    #[error("{file}: {message}")]
    Urdf {
        /// The URDF file.
        file: String,
        /// What the reader said.
        message: String,
    },
    /// `extensions.yaml` could not be written.
    #[error("{0}")]
    Yaml(#[from] serde_yaml::Error),
    /// A config key of an extension block is wrong (the fault of a
    /// [`crate::config::ConfigError::Block`]).
    #[error(transparent)]
    Invalid(crate::config::BlockFault),
}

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
) -> Result<ModelInfo, ExtensionError> {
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
pub fn urdf_links(src: &crate::model::urdf::UrdfSource) -> Result<Vec<LinkBody>, ExtensionError> {
    let robot = urdf_rs::read_from_string(&src.text).map_err(|e| ExtensionError::Urdf {
        file: src.file.clone(),
        message: e.to_string(),
    })?;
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

/// What [`attach`] needs from each measurement of the run (same order as the instances).
pub struct MeasurementData<'a> {
    /// Its config block.
    pub block: &'a serde_json::Value,
    /// Its data table (series labels; the payloads are the instance's, [`crate::problem::Instance::payload`]).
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
) -> Result<(), ExtensionError> {
    if extensions.is_empty() {
        return Ok(());
    }
    let is_ext: Vec<bool> = (0..problem.instances.len())
        .map(|k| extensions.iter().any(|(e, _)| *e == k))
        .collect();
    let mut list = Vec::new();
    for (ek, ext) in extensions {
        let ext_name = &problem.instances[ek].name;
        let invalid = |key: Option<String>, message: String| {
            ExtensionError::Invalid(crate::config::BlockFault {
                block: ek,
                name: ext_name.clone(),
                key,
                message,
            })
        };
        let apply = kincal_plugin_sdk::extension::config_names(data[ek].block, "apply_to")
            .map_err(|e| match e.config_key() {
                Some((k, rest)) => invalid(Some(k.into()), rest.into()),
                None => invalid(Some("apply_to".into()), e.to_string()),
            })?;
        if let Some(a) = &apply {
            for n in a {
                if !(problem.instances.iter().enumerate()).any(|(k, i)| &i.name == n && !is_ext[k])
                {
                    return Err(invalid(
                        Some("apply_to".into()),
                        format!("no measurement named `{n}`"),
                    ));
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
            let col = m.payload.as_deref();
            let mut rows = Vec::with_capacity(m.q.len());
            for r in 0..m.q.len() {
                let s = table.series.get(r).unwrap_or("");
                let l = ext.load(&m.name, s, col.map(|c| c[r])).map_err(|e| {
                    let row =
                        (table.origin.get(r)).map_or_else(|| r.to_string(), |o| o.to_string());
                    invalid(None, format!("measurement `{}` row {row}: {e}", m.name))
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
            return Err(invalid(
                Some(format!("series_payload.{}", crate::input::shorten(bad))),
                format!(
                    "no series `{}` in the measurements `{}` applies to (series: {})",
                    crate::input::shorten(bad),
                    inst.name,
                    if shown.is_empty() {
                        "none: their rows carry no series labels".to_string()
                    } else {
                        shown.join(", ")
                    }
                ),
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
) -> Result<Option<String>, ExtensionError> {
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
                let mut readable = crate::format::human_value(x[i], p.unit.symbol(), false);
                if let Some(sd) = sd {
                    let (h, _) = crate::format::human(sd, p.unit.symbol());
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
    let text = serde_yaml::to_string(&doc)?;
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
) -> Result<(Applied, Vec<f64>), ExtensionsFileError> {
    let file = path.display().to_string();
    let err = |message: String| ExtensionsFileError {
        file: file.clone(),
        message,
    };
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
        let info = model_info(model, urdf, &file, std::path::Path::new(base_dir))
            .map_err(|e| err(e.to_string()))?;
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

/// An `extensions.yaml` that cannot be used: the file and what is wrong (naming the key).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ExtensionsFileError {
    /// The file.
    pub file: String,
    /// What is wrong, with the key.
    pub message: String,
}

/// The parameters of an `extensions.yaml` that a run marked as not supported by its data
/// (`status: weak | at_bound | fixed`, see [`Mark`]), as messages naming the parameter, the
/// status and the reason. Files written before the marks (no `status`) have none.
pub fn marked_parameters(path: &std::path::Path) -> Result<Vec<String>, ExtensionsFileError> {
    let file = path.display().to_string();
    let text =
        crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(|e| {
            ExtensionsFileError {
                file: file.clone(),
                message: e.to_string(),
            }
        })?;
    let doc: serde_json::Value =
        crate::input::from_yaml_str(&text).map_err(|e| ExtensionsFileError {
            file: file.clone(),
            message: e.to_string(),
        })?;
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
    for (i, (series, rows)) in corrected.series.iter_mut().enumerate() {
        *rows = ext.correct_rows(model, x, &set.name, series, rows, set.payload_of(i))?;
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
) -> Result<Option<(Applied, Vec<f64>)>, ExtensionsFileError> {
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
