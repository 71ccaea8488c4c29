//! A calibration run end to end: config -> robot model -> measurements -> parameters ->
//! TCP start -> identifiability -> solve. Used by `kincal calibrate` and `kincal check`.

use crate::config::{Config, ConfigError};
use crate::identify;
use crate::params::ParamSet;
use crate::problem::{Instance, Problem};
use crate::solver::{lm, robust};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

mod data;
mod measurements;
mod priors;
mod robot;
mod solve;
mod tool;
pub use crate::builtins::{HOST_KEYS, builtin_factories};
pub use crate::evaluate::*;
pub use crate::run::{Outcome, RobotSource, Run, RunError, ToolStart};
pub use data::*;
use measurements::*;
pub use priors::*;
pub use robot::*;
pub use solve::*;
use tool::*;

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
    for (i, m) in loaded.iter_mut().enumerate() {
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
            // moved, not copied: the instance is the one owner of the joint rows from here
            q: std::mem::take(&mut m.data.q),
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
        use rayon::prelude::*;
        let mut series = Vec::new();
        let p = params.values();
        for (m, inst) in
            (loaded.iter().zip(&instances)).filter(|(m, _)| m.type_name == "probe-point")
        {
            // the series in parallel, in order (rows are independent: same bits), each one's
            // flange poses dropped once its estimate is made (eqs. 13-15)
            let groups = m.data.table.groups();
            series.par_extend((groups.par_iter()).map(|(_, rows)| {
                crate::pivot::pivot_series(&flange_poses(&model, &p, &inst.q.select(rows)))
            }));
        }
        let pivot = crate::pivot::pivot_combine(series).map_err(|e| {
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
        let poses_failed = |e| RunError::Other(format!("{}: {e}", cfg.file.display()));
        let check_failed = |e| {
            RunError::Other(format!(
                "{}: measurement `{}`: {e}",
                cfg.file.display(),
                inst.name
            ))
        };
        // A large measurement without own parameters that checks its blocks alone is checked
        // block by block: the poses of every row (96 bytes a row) are never held at once.
        if inst.own_len == 0
            && let Some(checked) = problem
                .check_by_blocks(k, &prep, &x0)
                .map_err(poses_failed)?
        {
            checked.map_err(check_failed)?;
            continue;
        }
        let mut buf = crate::problem::PoseBuffers::default();
        problem
            .fill_poses(k, &prep, &x0, false, &mut buf)
            .map_err(poses_failed)?;
        let view = buf.view(problem.n_kin());
        inst.measurement.check(&view).map_err(check_failed)?;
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
        qr_rcond: d.qr_rcond,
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
    let origins = (loaded.iter_mut())
        .map(|m| std::mem::take(&mut m.data.table.origin))
        .collect();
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
            .map(|(name, rows)| (name, rows.iter().map(|&r| m.data.q[r].to_vec()).collect()))
            .collect();
        let set = EvalSet {
            name: m.name,
            series,
            length,
        };
        if let Some(why) = set.unusable() {
            return Err(cfg
                .invalid(format!("evaluate[{i}] (`{}`): {why}", set.name))
                .into());
        }
        evaluate.push(set);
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
