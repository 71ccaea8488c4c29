//! The held-out sets of `evaluate:` entries with a `type:` other than probe-point
//! ([`held_out_sets`]): read and built like a measurement of that type (its factory, its data
//! keys), tied to the run's fitted measurement `of` whose own parameters predict them.

use super::data::load_measurement_data;
use super::folds::keep_fold;
use super::measurements::{check_block_keys, create_measurement};
use crate::config::{Config, ConfigError};
use crate::evaluate::HeldOut;
use crate::kinematics::KinematicModel;
use crate::problem::Problem;
use crate::run::{RobotSource, RunError};

/// The type of an `evaluate:` entry (`probe-point` without `type:`).
fn entry_type(block: &serde_yaml::Mapping) -> &str {
    block
        .get("type")
        .and_then(|v| v.as_str())
        .unwrap_or("probe-point")
}

/// A config error of a measurement block, said of `evaluate[i]` instead; a data error of its
/// rows (an empty file, a bad line) names the entry too.
fn as_entry(cfg: &Config, i: usize, e: RunError) -> RunError {
    match e {
        RunError::Config(ConfigError::Invalid { file, message }) => {
            RunError::Config(ConfigError::Invalid {
                file,
                message: message.replace("measurements[", "evaluate["),
            })
        }
        RunError::Data(_) | RunError::Mcap(_) => {
            let name = (cfg.raw.evaluate.get(i))
                .and_then(|b| b.get("name"))
                .and_then(|v| v.as_str())
                .unwrap_or_default();
            RunError::Config(cfg.invalid(format!(
                "evaluate[{i}] (`{}`): {e}",
                crate::input::shorten(name)
            )))
        }
        other => other,
    }
}

/// The fitted measurement an entry of type `t` is predicted with: `of:` if given (a
/// measurement of that type), else the run's only measurement of that type.
fn fitted_of(
    cfg: &Config,
    i: usize,
    block: &serde_yaml::Mapping,
    t: &str,
    problem: &Problem,
) -> Result<usize, RunError> {
    let same: Vec<usize> = (0..problem.instances.len())
        .filter(|&k| problem.instances[k].type_name == t)
        .collect();
    let names: Vec<&str> = same
        .iter()
        .map(|&k| problem.instances[k].name.as_str())
        .collect();
    match block.get("of") {
        Some(v) => {
            let of = v.as_str().ok_or_else(|| {
                cfg.invalid(format!("evaluate[{i}].of: must be a measurement name"))
            })?;
            same.iter()
                .copied()
                .find(|&k| problem.instances[k].name == of)
                .ok_or_else(|| {
                    cfg.invalid(format!(
                        "evaluate[{i}].of: no `{t}` measurement named `{}` (the run's `{t}` \
                         measurements: {})",
                        crate::input::shorten(of),
                        if names.is_empty() {
                            "none".into()
                        } else {
                            names.join(", ")
                        }
                    ))
                    .into()
                })
        }
        None => match same.as_slice() {
            [k] => Ok(*k),
            [] => Err(cfg
                .invalid(format!(
                    "evaluate[{i}].type: the run has no `{t}` measurement whose fitted \
                     parameters could predict these rows; add one to `measurements:`"
                ))
                .into()),
            _ => Err(cfg
                .invalid(format!(
                    "evaluate[{i}].of: is required: the run has {} `{t}` measurements ({}); \
                     name the one whose fitted parameters predict these rows",
                    same.len(),
                    names.join(", ")
                ))
                .into()),
        },
    }
}

/// The held-out sets of the `evaluate:` entries with a `type:` other than probe-point, in
/// config order (the probe-point entries are [`super::data::evaluate_sets`]).
pub(super) fn held_out_sets(
    cfg: &Config,
    robot: &RobotSource,
    model: &KinematicModel,
    problem: &Problem,
    warnings: &mut Vec<String>,
) -> Result<Vec<HeldOut>, RunError> {
    let typed: Vec<usize> = (0..cfg.raw.evaluate.len())
        .filter(|&i| entry_type(&cfg.raw.evaluate[i]) != "probe-point")
        .collect();
    if typed.is_empty() {
        return Ok(Vec::new());
    }
    let mut factories = crate::builtins::builtin_factories();
    // the plugins' load warnings were said by the measurements stage
    factories.extend(crate::plugin_host::factories_for(cfg, &mut Vec::new())?);
    let mut out = Vec::new();
    for i in typed {
        let entry = &cfg.raw.evaluate[i];
        let t = entry_type(entry);
        let mut block = entry.clone();
        block.remove("of");
        check_block_keys(cfg, i, &block, &factories).map_err(|e| as_entry(cfg, i, e))?;
        let of = fitted_of(cfg, i, entry, t, problem)?;
        let mut m =
            load_measurement_data(cfg, i, &block, model, &[]).map_err(|e| as_entry(cfg, i, e))?;
        if let Some(f) = cfg.fold.as_ref().filter(|f| f.entry == i) {
            keep_fold(cfg, &format!("evaluate[{i}]"), &mut m, f, true)?;
        }
        warnings.extend(m.data.warnings.iter().cloned());
        let name = m.name.clone();
        let no_point = || {
            cfg.invalid(format!(
                "evaluate[{i}] (`{name}`): no usable rows (the data is empty, or every row was \
                 skipped as invalid): a held-out check of nothing would read as a perfect 0 mm; \
                 fix the data or remove the entry"
            ))
        };
        if m.data.q.is_empty() {
            return Err(no_point().into());
        }
        let (measurement, _) = create_measurement(cfg, i, &m, &factories, &[], robot, model)
            .map_err(|e| as_entry(cfg, i, e))?;
        if measurement.residual_count() == 0 {
            return Err(no_point().into());
        }
        let fitted = &problem.instances[of];
        let own = (measurement.own_params().iter())
            .map(|spec| {
                let full = format!("{}.{}", fitted.name, spec.name);
                (problem.params.params.iter())
                    .position(|p| p.name == full)
                    .ok_or_else(|| {
                        cfg.invalid(format!(
                            "evaluate[{i}] (`{name}`): its parameter `{}` has no fitted value: \
                             measurement `{}` has no parameter `{full}` (a target the training \
                             data does not see?)",
                            spec.name, fitted.name
                        ))
                    })
            })
            .collect::<Result<Vec<usize>, ConfigError>>()?;
        out.push(HeldOut {
            name,
            entry: i,
            type_name: t.to_string(),
            of: fitted.name.clone(),
            measurement,
            q: std::mem::take(&mut m.data.q),
            own,
        });
    }
    Ok(out)
}
