//! The calibration pipeline, one module per stage, each with one entry point, in order:
//!
//! 1. *load* ([`load_robot`]): the robot model of the config (DH table, URDF, xacro, a bag's
//!    robot description, UR calibration);
//! 2. *measurements* (`measurements::load_measurements`): every block's data and its problem
//!    instance (built-ins, plugins, model extensions);
//! 3. *tool start* (`tool::start_tool`): the problem with the TCP start (given, pivot, or a
//!    measurement's closed form), the extensions attached and the own parameters started;
//! 4. *rules* (`rules::apply_rules`): default priors and the `parameters:` rules;
//! 5. *identify* (`identifiability::identifiability`): which parameters the data determines;
//! 6. *estimate* (`estimate::estimate`): the solve, holding weak directions;
//! 7. *diagnose* ([`crate::diagnose::diagnose`]): warnings, refusal, poor fit;
//! 8. *publish*: the outputs of a run as one set (the reports, [`crate::report`]).
//!
//! [`prepare_config`] is stages 1-5 (a [`Run`]), [`solve`] stages 6-7 (an [`Outcome`]); the
//! library API on top is [`Run::from_config`], [`Run::check`] and [`Run::solve`]. Used by
//! `kincal calibrate`, `kincal check` and the commands built on a run (plan, cross-validate).

use crate::config::Config;
use crate::solver;
use std::path::Path;

mod data;
mod estimate;
mod folds;
mod held_out;
mod identifiability;
mod load;
mod measurements;
mod priors;
mod rules;
mod settings;
mod tool;
pub use crate::builtins::{HOST_KEYS, builtin_factories};
pub use crate::evaluate::{EvalMetrics, EvalSet, evaluate_set};
pub use crate::run::{Outcome, RobotSource, Run, RunError, ToolStart};
pub use data::{LOG_TIME_COLUMN, limit_warnings};
pub use estimate::{
    FreeProblem, at_bound, bounds_of, evidence_scale, extension_marks, probe_problem, status_label,
    uncertainty, uncertainty_at, uncertainty_of, unidentifiable_tcp_warning, uses_trust_region,
    weak_tcp_warning,
};
pub use folds::{UnitRows, fold_unit_count, fold_unit_rows, measurement_table};
pub use load::{UrOutputError, build_robot, load_robot, ur_kinematics_output, zero_length};
pub use priors::{PRIOR_ANGLE, PRIOR_LENGTH, Priored};

/// A solved run: what [`Run::solve`] returns.
///
/// The next step of a calibration, publishing the outputs as one set under the refusal policy
/// of `kincal calibrate` (a result that must not be used goes to [`Run::failed_dir`]), is
/// `Solved::publish` (in [`crate::publish`]).
pub struct Solved {
    /// The prepared run.
    pub run: Run,
    /// The outcome of its solve.
    pub outcome: Outcome,
}

impl Run {
    /// Stages 1-5 of the run config at `path` (relative paths in it are relative to the
    /// file): the robot model, the measurements, the tool start, the rules and the
    /// identifiability, as `kincal check` and `kincal calibrate` begin.
    ///
    /// ```
    /// let run = kincal::Run::from_config("configs/ur10e-fixed-point.yaml")?;
    /// assert_eq!(run.problem.model.dof(), 6);
    /// assert_eq!(run.problem.instances[0].name, "points");
    /// // the TCP starts from the pivot calibration of the probe-point series (eqs. 12-16)
    /// assert!(matches!(run.tool_start, kincal::ToolStart::Pivot { .. }));
    /// # Ok::<(), kincal::RunError>(())
    /// ```
    pub fn from_config(path: impl AsRef<Path>) -> Result<Run, RunError> {
        prepare(path.as_ref(), None)
    }

    /// The refusals of `kincal calibrate` before the solve: an output directory that cannot be
    /// replaced as a whole (one holding files kincal did not write, or not a directory), or
    /// such a `.failed` sibling ([`Run::failed_dir`]), is an error; nothing is changed.
    ///
    /// ```
    /// let dir = tempfile::tempdir()?;
    /// let mut run = kincal::Run::from_config("configs/ur10e-fixed-point.yaml")?;
    /// run.out_dir = dir.path().join("out");
    /// std::fs::create_dir(&run.out_dir)?;
    /// std::fs::write(run.out_dir.join("notes.txt"), "mine")?;
    /// let err = run.check().err().expect("a foreign file is refused");
    /// assert!(matches!(err, kincal::RunError::Output(_)));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn check(self) -> Result<Run, RunError> {
        crate::outset::check_targets(&self.out_dir)?;
        Ok(self)
    }

    /// Stages 6-7 ([`solve`]): the estimate and its diagnosis.
    ///
    /// ```
    /// let solved = kincal::Run::from_config("configs/ur10e-fixed-point.yaml")?
    ///     .check()?
    ///     .solve()?;
    /// let out = &solved.outcome;
    /// assert!(out.solution.status.is_converged() && out.refusal.is_none());
    /// // the criterion (eq. 7) of the datasheet table falls by more than 10x (19.4x here)
    /// assert!(out.solution.final_cost < 0.1 * out.solution.initial_cost);
    /// # Ok::<(), kincal::RunError>(())
    /// ```
    pub fn solve(self) -> Result<Solved, RunError> {
        let outcome = solve(&self, |_| {})?;
        Ok(Solved { run: self, outcome })
    }
}

/// Load everything a run needs, decide the TCP start and the identifiability.
pub fn prepare(config_path: &Path, out_override: Option<&Path>) -> Result<Run, RunError> {
    prepare_config(Config::load(config_path)?, out_override)
}

/// [`prepare`] from a loaded (possibly edited, e.g. by cross-validation) config: stages 1-5
/// in order, then the estimate's settings and the held-out sets.
pub fn prepare_config(cfg: Config, out_override: Option<&Path>) -> Result<Run, RunError> {
    let (robot, model) = load_robot(&cfg)?;
    let mut warnings: Vec<String> = model.notes.clone();
    let measurements::Measurements {
        mut loaded,
        instances,
        noise: measurement_noise,
        extensions,
    } = measurements::load_measurements(&cfg, &robot, &model, &mut warnings)?;
    let (mut problem, tool_start) =
        tool::start_tool(&cfg, model, instances, &loaded, extensions, &mut warnings)?;
    let auto_prior = rules::apply_rules(&cfg, &mut problem)?;
    let ident = identifiability::identifiability(&cfg, &problem)?;
    let settings::Settings {
        weak,
        noise,
        method,
        lm,
        loss,
    } = settings::settings(&cfg, &measurement_noise)?;
    let origins = (loaded.iter_mut())
        .map(|m| std::mem::take(&mut m.data.table.origin))
        .collect();
    let out_dir = settings::out_dir(&cfg, out_override);
    let evaluate = data::evaluate_sets(&cfg, &problem.model, |i, m| {
        folds::fold_held_out(&cfg, i, m)
    })?;
    let held_out = held_out::held_out_sets(&cfg, &robot, &problem.model, &problem, &mut warnings)?;
    let warnings = (warnings.iter())
        .map(|w| crate::input::bound_message(w))
        .collect();
    let source_time_ns = data::source_time_ns(&loaded);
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
        held_out,
        weak,
        noise,
        measurement_noise,
        auto_prior,
        source_time_ns,
        selection: None,
    })
}

/// Solve a prepared run, stages 6-7: the estimate (LM, or the trust region when
/// [`uses_trust_region`]; with a robust loss, IRLS around either,
/// [`crate::solver::robust::solve`]), then the diagnosis. The returned solution's residuals, Jacobian
/// and costs are those of the plain criterion at the estimate (the history keeps the
/// weighted costs of the IRLS rounds); the uncertainty is that of the final weighted problem
/// over the estimated parameters that are not on a bound.
pub fn solve(run: &Run, observe: impl FnMut(&solver::Iteration)) -> Result<Outcome, RunError> {
    let mut out = estimate::estimate(run, observe)?;
    let d = crate::diagnose::diagnose(run, &out, run.noise);
    out.warnings.extend(d.warnings);
    let q = out.solution.qr_steps;
    if q > 0 {
        out.warnings.push(format!(
            "solver: the column-scaled normal equations were ill-conditioned (condition estimate above {:.0e}): {q} of {} steps were solved by QR of the Jacobian instead (numerically near-redundant parameters; see the correlations)",
            1.0 / run.lm.qr_rcond,
            out.solution.iterations
        ));
    }
    out.refusal = d.refusal;
    out.poor_fit = d.poor_fit;
    out.extension_marks = extension_marks(run, &out);
    for m in out.extension_marks.iter().filter(|m| !m.by_config) {
        out.warnings.push(format!(
            "model extension parameter `{}` is marked `status: {}` in extensions.yaml: {}",
            run.problem.params.params[m.index].name,
            m.status.as_str(),
            m.reason
        ));
    }
    Ok(out)
}
