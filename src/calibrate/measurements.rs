//! Stage *measurements*: key checks, repeated files, `between` tables and extension blocks.

use super::data::LoadedMeasurement;
use super::robot::yaml_to_json;
use crate::builtins::HOST_KEYS;
use crate::config::Config;
use crate::data::csv::JointData;
use crate::kinematics::KinematicModel;
use crate::run::{RobotSource, RunError};
use kincal_plugin_sdk::{MeasurementFactory, Table};
use std::path::{Path, PathBuf};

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

/// Rows of two series of earlier measurements, for `between: [points/0, points/1]`.
pub(super) fn between_table(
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
        q: crate::data::JointRows::default(),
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
            out.q.push(&src.data.q[row]);
            out.table.origin.push_from(&src.data.table.origin, row);
            out.table.series.push(r);
        }
    }
    out.table.rows = out.q.len();
    Ok(out)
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
        .map_err(|e| cfg.invalid(format!("measurements[{idx}] (`{name}`): {e}")))?)
}
