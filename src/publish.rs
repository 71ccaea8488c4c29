//! What the commands write where. Here: what becomes of a solved calibration, the publish and
//! refusal policy of `kincal calibrate`; in [`simulation`] the experiment `simulate` writes, in
//! [`outputs`] the files of `plan`, `cross-validate` and `score`.
//!
//! A run's outputs are always written, as one set ([`crate::outset`]), but only a result fit to
//! use goes into the output directory. A result the diagnostics refuse
//! ([`Outcome::refusal`]), a solve that did not converge, and a poor fit (residuals far beyond
//! the noise, [`crate::diagnose::PoorFit`]) not accepted by [`Options::accept_poor_fit`] go into
//! the sibling `<out>.failed` ([`failed_dir`]) for inspection, so the last good set is never
//! replaced by one; the [`Verdict`] says which ([`Rejection`]). A non-finite estimate is written
//! nowhere ([`PublishError::NonFinite`]).
//!
//! ```
//! use kincal::{calibrate, publish};
//! use std::path::Path;
//!
//! let tmp = tempfile::tempdir()?;
//! let out = tmp.path().join("out");
//! let run = calibrate::prepare(Path::new("configs/ur10e-fixed-point.yaml"), Some(&out))?;
//! // refuse an output directory that cannot be replaced before spending the solve on it
//! publish::check_targets(&run.out_dir)?;
//! let mut outcome = calibrate::solve(&run, |_| {})?;
//! let published = publish::publish(&run, &mut outcome, &run.out_dir, &publish::Options::default())?;
//! assert!(matches!(published.verdict, publish::Verdict::Usable));
//! assert_eq!(published.dir, out);
//! assert!(out.join("report.json").is_file());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod outputs;
pub mod simulation;

use crate::calibrate::{Outcome, Run};
use crate::outset;
use crate::report::{self, Report};
use std::path::{Path, PathBuf};

/// How to publish a run.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Publish a poor fit into the output directory anyway (`--accept-poor-fit`), marked
    /// `poor_fit` in report.json and report.md.
    pub accept_poor_fit: bool,
}

/// Why a run's outputs could not be written (nothing was published).
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The estimate has a non-finite parameter: no model is exported.
    #[error("the solve produced non-finite parameters (status {status}); nothing written")]
    NonFinite {
        /// The solver's status (e.g. `converged`).
        status: String,
    },
    /// The output directory (or its `.failed` sibling) cannot be used as a unit.
    #[error(transparent)]
    Outset(#[from] outset::PublishError),
    /// Rendering or writing the outputs failed (the message names the file).
    #[error(transparent)]
    Outputs(crate::report::ReportError),
}

/// Why a published result is not a calibration to use. Its outputs were written to `written`
/// (the `.failed` sibling of `out_dir`), `out_dir` was left as it was.
#[derive(Debug, Clone, thiserror::Error)]
pub enum Rejection {
    /// The diagnostics refused the result ([`Outcome::refusal`]), a poor fit or not.
    #[error(
        "{reason}{}\nNot a calibration to use: outputs for inspection written to {} ({} untouched)",
        line(poor_fit),
        written.display(),
        out_dir.display()
    )]
    Refused {
        /// The refusal.
        reason: String,
        /// The poor-fit message ([`crate::diagnose::PoorFit::message`]) if it is one too.
        poor_fit: Option<String>,
        /// Where the outputs went.
        written: PathBuf,
        /// The output directory, untouched.
        out_dir: PathBuf,
    },
    /// The solver stopped before convergence.
    #[error(
        "the solve did not converge (status {status}){}; outputs for inspection written to {} ({} untouched)",
        line(poor_fit),
        written.display(),
        out_dir.display()
    )]
    NotConverged {
        /// The solver's status.
        status: String,
        /// The poor-fit message if the fit is poor too.
        poor_fit: Option<String>,
        /// Where the outputs went.
        written: PathBuf,
        /// The output directory, untouched.
        out_dir: PathBuf,
    },
    /// A converged, unrefused fit far beyond the noise, not accepted by
    /// [`Options::accept_poor_fit`] (`kincal calibrate` exits with code 3).
    #[error(
        "{message}\nNot a calibration to use: outputs for inspection written to {} ({} untouched); `--accept-poor-fit` publishes it anyway",
        written.display(),
        out_dir.display()
    )]
    PoorFit {
        /// The poor-fit message.
        message: String,
        /// Where the outputs went.
        written: PathBuf,
        /// The output directory, untouched.
        out_dir: PathBuf,
    },
}

/// `"\n<message>"`, or nothing.
fn line(message: &Option<String>) -> String {
    message
        .as_ref()
        .map(|m| format!("\n{m}"))
        .unwrap_or_default()
}

/// Whether a result is a calibration to use.
#[derive(Debug, Clone)]
pub enum Verdict {
    /// Published into the output directory (a poor fit only with
    /// [`Options::accept_poor_fit`]).
    Usable,
    /// Published into `<out>.failed`: why not to use it.
    Rejected(Rejection),
}

/// Where a solved run goes and why, decided before anything is written
/// ([`Decision::new`], then [`Decision::publish`]).
#[derive(Debug, Clone)]
pub struct Decision {
    /// The directory the outputs go to: the output directory or its `.failed` sibling.
    pub dir: PathBuf,
    /// The verdict.
    pub verdict: Verdict,
    /// Warnings of the policy for the user (a poor fit published anyway).
    pub warnings: Vec<String>,
}

/// A run's outputs as written.
#[derive(Debug)]
pub struct Published {
    /// The report (report.json's content).
    pub report: Report,
    /// The files written, under `dir`.
    pub files: Vec<PathBuf>,
    /// The directory written: the output directory or its `.failed` sibling.
    pub dir: PathBuf,
    /// The verdict.
    pub verdict: Verdict,
}

pub use crate::outset::failed_dir;

/// Refuse an output directory that cannot be replaced as a unit (foreign entries), or whose
/// `.failed` sibling cannot (where a rejected run goes): best called before the solve.
pub fn check_targets(out_dir: &Path) -> Result<(), PublishError> {
    Ok(outset::check_targets(out_dir)?)
}

impl Decision {
    /// Decide where `outcome` goes under `out_dir`: refuses a non-finite estimate, and marks a
    /// poor fit accepted ([`crate::diagnose::PoorFit::accepted`]) per `opts`, which the
    /// reports then say.
    pub fn new(
        outcome: &mut Outcome,
        out_dir: &Path,
        opts: &Options,
    ) -> Result<Decision, PublishError> {
        let status = outcome.solution.status.as_str().to_string();
        if outcome.x.iter().any(|v| !v.is_finite()) {
            return Err(PublishError::NonFinite { status });
        }
        let mut warnings = Vec::new();
        if let Some(p) = &mut outcome.poor_fit {
            p.accepted = opts.accept_poor_fit;
            if p.accepted {
                warnings.push(format!("{} (published: --accept-poor-fit)", p.message()));
            }
        }
        let poor = outcome
            .poor_fit
            .as_ref()
            .filter(|p| !p.accepted)
            .map(|p| p.message());
        let converged = outcome.solution.status.is_converged();
        let written = failed_dir(out_dir);
        let out = out_dir.to_path_buf();
        let verdict = match (&outcome.refusal, converged, poor) {
            (None, true, None) => Verdict::Usable,
            (Some(reason), _, poor_fit) => Verdict::Rejected(Rejection::Refused {
                reason: reason.clone(),
                poor_fit,
                written,
                out_dir: out,
            }),
            (None, false, poor_fit) => Verdict::Rejected(Rejection::NotConverged {
                status,
                poor_fit,
                written,
                out_dir: out,
            }),
            (None, true, Some(message)) => Verdict::Rejected(Rejection::PoorFit {
                message,
                written,
                out_dir: out,
            }),
        };
        let dir = match &verdict {
            Verdict::Usable => out_dir.to_path_buf(),
            Verdict::Rejected(_) => failed_dir(out_dir),
        };
        Ok(Decision {
            dir,
            verdict,
            warnings,
        })
    }

    /// Write every output of the run into [`Decision::dir`] as one set; on error nothing there
    /// changes.
    pub fn publish(self, run: &Run, outcome: &Outcome) -> Result<Published, PublishError> {
        let (report, files) =
            report::publish_outputs(run, outcome, &self.dir).map_err(PublishError::Outputs)?;
        Ok(Published {
            report,
            files,
            dir: self.dir,
            verdict: self.verdict,
        })
    }
}

/// [`Decision::new`] and [`Decision::publish`] in one call (the policy's warnings are dropped:
/// a poor fit published anyway is marked in the reports).
pub fn publish(
    run: &Run,
    outcome: &mut Outcome,
    out_dir: &Path,
    opts: &Options,
) -> Result<Published, PublishError> {
    Decision::new(outcome, out_dir, opts)?.publish(run, outcome)
}

impl crate::calibrate::Solved {
    /// The last stage: publish the solved run into `out_dir` under the policy of `kincal
    /// calibrate` ([`Decision`]): a usable result into `out_dir`, one that must not be used
    /// (refused, not converged, a poor fit unless [`Options::accept_poor_fit`]) into its
    /// `.failed` sibling, each as one set; the [`Published::verdict`] says which.
    ///
    /// ```
    /// let dir = tempfile::tempdir()?;
    /// let published = kincal::Run::from_config("configs/ur10e-fixed-point.yaml")?
    ///     .check()?
    ///     .solve()?
    ///     .publish(dir.path().join("out"), &kincal::publish::Options::default())?;
    /// assert!(matches!(published.verdict, kincal::publish::Verdict::Usable));
    /// assert!(published.dir.join("calibrated.urdf").is_file());
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn publish(
        mut self,
        out_dir: impl AsRef<Path>,
        opts: &Options,
    ) -> Result<Published, PublishError> {
        publish(&self.run, &mut self.outcome, out_dir.as_ref(), opts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate;
    use crate::config::Config;
    use crate::diagnose::PoorFit;

    /// The shipped example, solved; `max_iterations` if given.
    fn solved(max_iterations: Option<usize>) -> Outcome {
        let mut cfg = Config::load(Path::new("configs/ur10e-fixed-point.yaml")).unwrap();
        cfg.raw
            .solver
            .get_or_insert_with(Default::default)
            .max_iterations = max_iterations;
        let run = calibrate::prepare_config(cfg, None).unwrap();
        calibrate::solve(&run, |_| {}).unwrap()
    }

    fn poor_fit() -> PoorFit {
        PoorFit {
            chi2: 1e6,
            dof: 100.0,
            limit: 1e3,
            noise_ratio: 100.0,
            measurements: vec!["points".into()],
            causes: vec!["a cause".into()],
            accepted: false,
        }
    }

    #[test]
    fn the_policy_sends_each_outcome_where_it_belongs() {
        let out = Path::new("x/out");
        let opts = Options::default();
        let accept = Options {
            accept_poor_fit: true,
        };
        let good = solved(None);
        assert!(good.refusal.is_none() && good.poor_fit.is_none());
        assert!(good.solution.status.is_converged());
        let d = Decision::new(&mut solved(None), out, &opts).unwrap();
        assert!(matches!(d.verdict, Verdict::Usable), "{:?}", d.verdict);
        assert_eq!((d.dir.as_path(), d.warnings.len()), (out, 0));

        let mut poor = solved(None);
        poor.poor_fit = Some(poor_fit());
        let d = Decision::new(&mut poor, out, &opts).unwrap();
        assert!(matches!(
            d.verdict,
            Verdict::Rejected(Rejection::PoorFit { .. })
        ));
        assert_eq!(d.dir, Path::new("x/out.failed"));
        assert!(!poor.poor_fit.as_ref().unwrap().accepted);
        let d = Decision::new(&mut poor, out, &accept).unwrap();
        assert!(matches!(d.verdict, Verdict::Usable));
        assert_eq!(d.dir, out);
        assert!(
            poor.poor_fit.as_ref().unwrap().accepted,
            "marked for the reports"
        );
        assert_eq!(d.warnings.len(), 1);
        assert!(d.warnings[0].ends_with("(published: --accept-poor-fit)"));

        // refused beats poor fit (exit 1, not 3), accepted or not
        let mut refused = solved(None);
        refused.refusal = Some("refused".into());
        refused.poor_fit = Some(poor_fit());
        let d = Decision::new(&mut refused, out, &opts).unwrap();
        match d.verdict {
            Verdict::Rejected(Rejection::Refused { poor_fit, .. }) => assert!(poor_fit.is_some()),
            v => panic!("{v:?}"),
        }
        let d = Decision::new(&mut refused, out, &accept).unwrap();
        match d.verdict {
            Verdict::Rejected(Rejection::Refused { poor_fit, .. }) => assert!(poor_fit.is_none()),
            v => panic!("{v:?}"),
        }

        let mut stopped = solved(Some(1));
        assert!(!stopped.solution.status.is_converged());
        let d = Decision::new(&mut stopped, out, &opts).unwrap();
        assert!(matches!(
            d.verdict,
            Verdict::Rejected(Rejection::NotConverged { .. })
        ));
        assert_eq!(d.dir, Path::new("x/out.failed"));

        let mut nan = good;
        nan.x[0] = f64::NAN;
        let e = Decision::new(&mut nan, out, &accept).unwrap_err();
        assert!(matches!(e, PublishError::NonFinite { .. }), "{e}");
    }

    #[test]
    fn failed_dir_is_the_sibling() {
        assert_eq!(
            failed_dir(Path::new("a/out")),
            PathBuf::from("a/out.failed")
        );
        assert_eq!(failed_dir(Path::new("out")), PathBuf::from("out.failed"));
    }

    #[test]
    fn rejection_messages() {
        let r = Rejection::Refused {
            reason: "refused".into(),
            poor_fit: Some("poor fit: x".into()),
            written: "o.failed".into(),
            out_dir: "o".into(),
        };
        assert_eq!(
            r.to_string(),
            "refused\npoor fit: x\nNot a calibration to use: outputs for inspection written to o.failed (o untouched)"
        );
        let r = Rejection::NotConverged {
            status: "max_iterations".into(),
            poor_fit: None,
            written: "o.failed".into(),
            out_dir: "o".into(),
        };
        assert_eq!(
            r.to_string(),
            "the solve did not converge (status max_iterations); outputs for inspection written to o.failed (o untouched)"
        );
        let r = Rejection::PoorFit {
            message: "poor fit: x".into(),
            written: "o.failed".into(),
            out_dir: "o".into(),
        };
        assert_eq!(
            r.to_string(),
            "poor fit: x\nNot a calibration to use: outputs for inspection written to o.failed (o untouched); `--accept-poor-fit` publishes it anyway"
        );
    }
}
