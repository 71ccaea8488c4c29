//! `kincal check` as a library call: load and validate a run config and its data, fit once on
//! trial (nothing is written) for the noise level that decides which parameters are weak, and
//! assess the observability of the fixed-point data ([`plan::check`]).
//!
//! ```
//! use kincal::{check, config::Config};
//! use std::path::Path;
//!
//! let cfg = Config::load(Path::new("configs/ur10e-fixed-point.yaml"))?;
//! let c = check::check(cfg, &check::Options::default())?;
//! assert!(matches!(c.observability, check::Observability::Report(_)));
//! let table = check::identifiability_table(&c.run, &c.trial.verdicts, &c.trial.free);
//! assert!(table.starts_with("identifiability: "));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::calibrate::{self, Outcome, Run, RunError};
use crate::config::Config;
use crate::identify::Verdict;
use crate::plan::{self, CheckReport, PlanError, PlanFile};
use std::path::PathBuf;

/// What to check besides the config (`kincal check --plan`, `--target-std`).
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// A plan file whose approach cone, keep-out plane and seed the suggested extra
    /// orientations use (default: the cone of the data's own tool axes).
    pub plan: Option<PathBuf>,
    /// Target (mm at the tool) for the weakest parameter's std x lever (default: the weak
    /// tolerance).
    pub target_std: Option<f64>,
}

/// Why a check could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    /// Loading the run or the trial fit failed.
    #[error(transparent)]
    Run(#[from] RunError),
    /// [`Options::target_std`] is not a positive length.
    #[error("--target-std: must be a positive length in mm, got {0}")]
    TargetStd(f64),
    /// The plan file of [`Options::plan`] cannot be read.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The observability cannot be assessed with the given plan file.
    #[error("{file}: {message}")]
    Observability {
        /// The run config.
        file: String,
        /// Why.
        message: String,
    },
}

/// The observability part of a check.
#[derive(Debug, Clone)]
pub enum Observability {
    /// The assessment ([`plan::check_text`], [`plan::check_json`]).
    Report(Box<CheckReport>),
    /// Why a run without a plan file cannot be assessed (not all probe-point data,
    /// unreachable candidates): a note, not an error.
    Note(String),
}

/// A checked run.
pub struct Check {
    /// The loaded run.
    pub run: Run,
    /// The trial fit; a poor fit is among its warnings (as `calibrate` would refuse it).
    pub trial: Outcome,
    /// The observability of its data.
    pub observability: Observability,
}

/// Check the run of `cfg`: load it, fit on trial, assess the observability. Without
/// [`Options::plan`] a run the observability check cannot assess is a note; with it, or with a
/// bad [`Options::target_std`], an error.
pub fn check(cfg: Config, opts: &Options) -> Result<Check, CheckError> {
    let note = cfg.unselected_note("check");
    let mut run = calibrate::prepare_config(cfg, None)?;
    run.warnings.extend(note);
    let mut trial = calibrate::solve(&run, |_| {})?;
    if let Some(p) = &trial.poor_fit {
        // the trial fit does not fit: say so with the causes (as `calibrate` would refuse)
        trial.warnings.push(p.message());
    }
    if let Some(t) = opts.target_std
        && !(t.is_finite() && t > 0.0)
    {
        return Err(CheckError::TargetStd(t));
    }
    let pf = opts.plan.as_deref().map(PlanFile::load).transpose()?;
    let target = opts.target_std.map(|t| t * 1e-3);
    let observability = match plan::check(&run, &trial, pf.as_ref(), target) {
        Ok(r) => Observability::Report(Box::new(r)),
        Err(m) if opts.plan.is_none() => Observability::Note(m.to_string()),
        Err(message) => {
            return Err(CheckError::Observability {
                file: run.config.file.display().to_string(),
                message: message.to_string(),
            });
        }
    };
    Ok(Check {
        run,
        trial,
        observability,
    })
}

/// The identifiability table `check` and `calibrate` print: how many parameters the final
/// solve estimated (`free`, a weak parameter kept in the fit, e.g. a weak TCP or
/// `weak: estimate`, counted and marked so), the notes of the analysis, and every parameter
/// not simply estimated with its verdict and reason.
pub fn identifiability_table(run: &Run, verdicts: &[Verdict], free: &[usize]) -> String {
    let mut s = String::new();
    let p = &run.problem.params.params;
    s.push_str(&format!(
        "identifiability: {} of {} parameters estimated\n",
        free.len(),
        p.len()
    ));
    for n in &run.ident.notes {
        s.push_str(&format!("  note: {n}\n"));
    }
    for (i, v) in verdicts.iter().enumerate() {
        match v {
            Verdict::Estimated => {}
            Verdict::Fixed => s.push_str(&format!(
                "  fixed           {:<28} ({})\n",
                p[i].name,
                match crate::identify::fixed_reason(&run.problem, i) {
                    crate::identify::TOOL_UNUSED => crate::identify::TOOL_UNUSED,
                    _ => "by the config",
                }
            )),
            Verdict::Unidentifiable(r) => {
                s.push_str(&format!("  unidentifiable  {:<28} {r}\n", p[i].name))
            }
            Verdict::Weak(r) => {
                let kept = if free.contains(&i) {
                    " (estimated)"
                } else {
                    ""
                };
                s.push_str(&format!("  weak{kept:<12}{:<28} {r}\n", p[i].name))
            }
        }
    }
    s
}
