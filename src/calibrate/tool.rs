//! Stage 3, *tool start* ([`start_tool`]): the problem with its starting values: the TCP
//! (given, pivot calibration (eqs. 12-16), or from a measurement that sees it), the model
//! extensions attached, and the closed-form starts of the measurements' own parameters.

use super::data::LoadedMeasurement;
use crate::config::Config;
use crate::kinematics::KinematicModel;
use crate::params::ParamSet;
use crate::problem::{Instance, PoseBuffers, Problem};
use crate::run::{RunError, ToolStart};
use kincal_plugin_sdk::ModelExtension;
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

/// Stage 3: the problem of `model` and `instances` with the TCP start, the `extensions`
/// attached and the measurements' own parameters started.
pub(super) fn start_tool(
    cfg: &Config,
    model: KinematicModel,
    instances: Vec<Instance>,
    loaded: &[LoadedMeasurement],
    extensions: Vec<(usize, Arc<dyn ModelExtension>)>,
    warnings: &mut Vec<String>,
) -> Result<(Problem, ToolStart), RunError> {
    let mut params: ParamSet = model.params.clone();
    let (tool_start, init) = tcp_start(cfg, &model, &params, loaded, &instances, warnings)?;
    let tp = model.tool_params;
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
            tool_from_measurements(&mut problem, t, cfg, warnings)?
        }
        other => other,
    };
    let data: Vec<_> = (loaded.iter())
        .map(|m| crate::extension::MeasurementData {
            block: &m.block,
            table: &m.data.table,
        })
        .collect();
    crate::extension::attach(&mut problem, extensions, &data).map_err(|e| match e {
        crate::extension::ExtensionError::Invalid(fault) => cfg.invalid_block(fault),
        other => cfg.invalid(other.to_string()),
    })?;
    own_starts(cfg, &mut problem)?;
    Ok((problem, tool_start))
}

/// The TCP start (`tool.xyz`, `tool.init`: pivot by default without a given TCP) and the
/// init chosen. An implausible pivot falls back to the given TCP or the flange, with a warning.
fn tcp_start(
    cfg: &Config,
    model: &KinematicModel,
    params: &ParamSet,
    loaded: &[LoadedMeasurement],
    instances: &[Instance],
    warnings: &mut Vec<String>,
) -> Result<(ToolStart, &'static str), RunError> {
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
    if !(init == "pivot" && loaded.iter().any(|m| m.type_name == "probe-point")) {
        let t = given.unwrap_or_else(|| {
            Vector3::new(
                params.params[tp[0]].value,
                params.params[tp[1]].value,
                params.params[tp[2]].value,
            )
        });
        return Ok((ToolStart::Given(t), init));
    }
    use rayon::prelude::*;
    let mut series = Vec::new();
    let p = params.values();
    for (m, inst) in (loaded.iter().zip(instances)).filter(|(m, _)| m.type_name == "probe-point") {
        // the series in parallel, in order (rows are independent: same bits), each one's
        // flange poses dropped once its estimate is made (eqs. 13-15)
        let groups = m.data.table.groups();
        series.par_extend((groups.par_iter()).map(|(_, rows)| {
            crate::pivot::pivot_series(&flange_poses(model, &p, &inst.q.select(rows)))
        }));
    }
    let pivot = crate::pivot::pivot_combine(series)
        .map_err(|e| RunError::Other(format!("{}: tool.init: pivot: {e}", cfg.file.display())))?;
    let start = match implausible_pivot(&pivot) {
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
    };
    Ok((start, init))
}

/// Closed-form starts of the measurements' own parameters (after the set-up check of each
/// measurement's data).
fn own_starts(cfg: &Config, problem: &mut Problem) -> Result<(), RunError> {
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
        let mut buf = PoseBuffers::default();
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
    Ok(())
}

/// The TCP start from the first measurement with a closed form for it
/// ([`kincal_plugin_sdk::Measurement::initial_tool`]), else `t`.
pub(super) fn tool_from_measurements(
    problem: &mut Problem,
    t: Vector3<f64>,
    cfg: &Config,
    warnings: &mut Vec<String>,
) -> Result<ToolStart, RunError> {
    let x0 = problem.params.values();
    let prep = problem.model.prepare(&x0[..problem.n_kin()]);
    for k in 0..problem.instances.len() {
        let mut buf = PoseBuffers::default();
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
pub(super) fn flange_poses(
    model: &KinematicModel,
    p: &[f64],
    q: &crate::data::JointRows,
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
pub(super) const MAX_TCP: f64 = 1.0;
/// Largest plausible disagreement of the per-series pivot TCPs (m).
pub(super) const MAX_PIVOT_SPREAD: f64 = 0.02;

/// Why a pivot TCP start is not plausible, if it is not: farther than [`MAX_TCP`] from the
/// flange, or per-series estimates that disagree by more than [`MAX_PIVOT_SPREAD`] (the
/// orientations of a series do not vary enough for a well-posed pivot).
pub(super) fn implausible_pivot(p: &crate::pivot::Pivot) -> Option<String> {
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
