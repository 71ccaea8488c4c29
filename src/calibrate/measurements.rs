//! Stage 2, *measurements* ([`load_measurements`]): every `measurements:` block checked
//! (keys, type, `noise:`), its data loaded ([`super::data`]) and made a problem instance by
//! its factory (built-in, plugin, or a model extension's parameters-only instance).

use super::data::{LoadedMeasurement, load_measurement_data};
use super::load::yaml_to_json;
use crate::builtins::{HOST_KEYS, builtin_factories};
use crate::config::{BlockFault, Config};
use crate::data::csv::JointData;
use crate::kinematics::KinematicModel;
use crate::problem::Instance;
use crate::run::{RobotSource, RunError};
use kincal_plugin_sdk::{
    BASE_DIR, MeasurementFactory, ModelExtension, ModelExtensionFactory, Table,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What the measurements stage hands on, in config order.
pub(super) struct Measurements {
    /// Every block with its data (an extension block without rows).
    pub(super) loaded: Vec<LoadedMeasurement>,
    /// The problem's instances (joint rows moved out of `loaded`).
    pub(super) instances: Vec<Instance>,
    /// Each instance's configured `noise:` (m).
    pub(super) noise: Vec<Option<f64>>,
    /// The model extensions to attach, with the index of their block.
    pub(super) extensions: Vec<(usize, Arc<dyn ModelExtension>)>,
}

/// Stage 2: the measurement factories of the run (built-ins, the config's plugins and model
/// extensions), every block's data, and one problem instance per block.
pub(super) fn load_measurements(
    cfg: &Config,
    robot: &RobotSource,
    model: &KinematicModel,
    warnings: &mut Vec<String>,
) -> Result<Measurements, RunError> {
    let mut factories = builtin_factories();
    factories.extend(crate::plugin_host::factories_for(cfg, warnings)?);
    let ext_factories = crate::extension::factories_for(cfg, &factories, warnings)?;
    factories.extend(crate::extension::as_measurement_types(&ext_factories));
    if cfg.raw.measurements.is_empty() {
        return Err(cfg
            .invalid("measurements: at least one measurement is needed")
            .into());
    }
    let mut loaded: Vec<LoadedMeasurement> = Vec::new();
    for (i, block) in cfg.raw.measurements.iter().enumerate() {
        check_block_keys(cfg, i, block, &factories)?;
        let m = match block.get("type").and_then(|v| v.as_str()) {
            Some(t) if ext_factories.iter().any(|f| f.type_name() == t) => {
                extension_block(cfg, i, block, t, &loaded)?
            }
            _ => load_measurement_data(cfg, i, block, model, &loaded)?,
        };
        let mut m = m;
        super::folds::fold_training(cfg, i, &mut m)?;
        warnings.extend(m.data.warnings.iter().cloned());
        loaded.push(m);
    }
    warn_repeated_files(cfg, warnings);
    let mut out = Measurements {
        loaded: Vec::new(),
        instances: Vec::new(),
        noise: Vec::new(),
        extensions: Vec::new(),
    };
    for (i, m) in loaded.iter_mut().enumerate() {
        let (measurement, extension) =
            create_measurement(cfg, i, m, &factories, &ext_factories, robot, model)?;
        out.noise
            .push(measurement_noise(cfg, i, m, measurement.as_ref())?);
        out.extensions.extend(extension.map(|e| (i, e)));
        out.instances.push(Instance {
            name: m.name.clone(),
            type_name: m.type_name.clone(),
            measurement,
            // moved, not copied: the instance is the one owner of the joint rows from here
            q: std::mem::take(&mut m.data.q),
            origin: m.data.table.origin.clone(),
            payload: m.data.table.columns.get("payload").cloned(),
            own_start: 0,
            own_len: 0,
            res_start: 0,
        });
    }
    out.loaded = loaded;
    Ok(out)
}

/// A created measurement, and its model extension for an extension block.
type Created = (
    Box<dyn kincal_plugin_sdk::Measurement>,
    Option<Arc<dyn ModelExtension>>,
);

/// The measurement of block `i` from its factory (after the check of its keys against the
/// factory's), and the model extension if it is an extension block.
pub(super) fn create_measurement(
    cfg: &Config,
    i: usize,
    m: &LoadedMeasurement,
    factories: &[Box<dyn MeasurementFactory>],
    ext_factories: &[Arc<dyn ModelExtensionFactory>],
    robot: &RobotSource,
    model: &KinematicModel,
) -> Result<Created, RunError> {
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
    match ext_factories.iter().find(|f| f.type_name() == m.type_name) {
        Some(f) => {
            let (meas, e) =
                extension_instance(cfg, i, &m.name, f.as_ref(), &m.block, robot, model)?;
            Ok((meas, Some(e)))
        }
        None => {
            let meas = factory
                .create(&with_base_dir(cfg, &m.block), &m.data.table)
                .map_err(|e| cfg.invalid_block(BlockFault::of_plugin(i, &m.name, &e)))?;
            Ok((meas, None))
        }
    }
}

/// The config block as a factory gets it: with the host key `base_dir`, the config's directory,
/// against which a plugin resolves the relative paths of its own keys (a camera's target point
/// list and `camera_info` file).
fn with_base_dir(cfg: &Config, block: &serde_json::Value) -> serde_json::Value {
    let mut b = block.clone();
    if let Some(obj) = b.as_object_mut() {
        let dir = cfg.dir.canonicalize().unwrap_or_else(|_| cfg.dir.clone());
        obj.insert(
            BASE_DIR.into(),
            serde_json::Value::String(dir.display().to_string()),
        );
    }
    b
}

/// The `noise:` of block `i` (m), which must be a positive length, or `repeats` (the scatter
/// of the measurement's repeated shots, [`crate::noise::repeats_noise`]), and needs residuals
/// of the measurement's own to weigh.
fn measurement_noise(
    cfg: &Config,
    i: usize,
    m: &LoadedMeasurement,
    measurement: &dyn kincal_plugin_sdk::Measurement,
) -> Result<Option<f64>, RunError> {
    let residuals = measurement.residual_count();
    let Some(v) = m.block.get("noise") else {
        return Ok(crate::noise::hinted_noise(measurement));
    };
    if v.as_str() == Some("repeats") {
        return crate::noise::repeats_noise(&m.name, &m.type_name, measurement.repeat_scatter())
            .map(Some)
            .map_err(|e| cfg.invalid(format!("measurements[{i}].noise: {e}")).into());
    }
    match v.as_f64() {
        Some(x) if x.is_finite() && x > 0.0 && residuals > 0 => Ok(Some(x * cfg.units.length)),
        Some(x) if x.is_finite() && x > 0.0 => Err(cfg
            .invalid(format!(
                "measurements[{i}].noise: `{}` has no residuals of its own to weigh; remove `noise:`",
                m.name
            ))
            .into()),
        _ => Err(cfg
            .invalid(format!(
                "measurements[{i}].noise: must be a positive length (config units) or `repeats`, got {}",
                crate::input::shorten(&v.to_string())
            ))
            .into()),
    }
}

/// Every key of measurement block `idx` must be a host key or a key of its type's plugin
/// (all plugins' keys if the type is unknown: that error comes later, naming the type); an
/// unknown key names the nearest known one, so a typo like `nmae:` is not reported as a
/// missing `name`.
pub(super) fn check_block_keys(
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
            None => {
                // before any data is read: a misspelt type is not a missing `file`
                let known: Vec<&str> = factories.iter().map(|f| f.type_name()).collect();
                return Err(cfg
                    .invalid(format!(
                        "measurements[{idx}].type: unknown type `{}`{} (available: {})",
                        crate::input::shorten(type_name),
                        crate::input::did_you_mean(type_name, &known),
                        known.join(", ")
                    ))
                    .into());
            }
        };
    if let Some((key, v)) = crate::extension::non_finite(block) {
        // NaN and infinity become null in a plugin's JSON block and switch a setting off
        return Err(cfg
            .invalid(format!(
                "measurements[{idx}].{key}: `{v}` is not a finite number"
            ))
            .into());
    }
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
pub(super) fn warn_repeated_files(cfg: &Config, warnings: &mut Vec<String>) {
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

pub(super) fn warn_repeated_in(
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

/// A model-extension block (`elastostatic`, ...): no data of its own (it corrects the other
/// measurements' rows, [`crate::extension`]).
pub(super) fn extension_block(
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
    if let Some(k) = crate::extension::data_key(block) {
        return Err(cfg
            .invalid(format!(
                "measurements[{idx}].{k}: `{name}` is a model extension (`{type_name}`): it has \
                 no data of its own and corrects the rows of the measurements in `apply_to` \
                 (default: all); move `{k}` to a measurement block"
            ))
            .into());
    }
    let json = yaml_to_json(&serde_yaml::Value::Mapping(block.clone()));
    Ok(LoadedMeasurement {
        name: name.to_string(),
        type_name: type_name.into(),
        block: json,
        data: JointData {
            q: crate::data::JointRows::default(),
            table: Table::default(),
            warnings: Vec::new(),
        },
    })
}

/// The parameters-only instance measurement and the extension of extension block `idx`.
pub(super) fn extension_instance(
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
        .map_err(|e| cfg.invalid_block(BlockFault::of_plugin(idx, name, &e)))?)
}
