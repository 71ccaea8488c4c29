//! Stage *TCP*: the TCP start from the measurements and pivot plausibility ([`tool_from_measurements`]).

use crate::config::Config;
use crate::kinematics::KinematicModel;
use crate::problem::Problem;
use crate::run::{RunError, ToolStart};
use nalgebra::{Matrix3, Vector3};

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
