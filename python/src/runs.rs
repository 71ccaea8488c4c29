//! The runs of the CLI's commands, each one library call on the config or spec as the command
//! loads it; the GIL is released while they run and Ctrl-C stops a solve between iterations
//! ([`crate::cancel`]). Results go back as JSON text (the `--json` output or report.json,
//! parsed by the Python package: the same floats) and model texts.

use crate::cancel::Guard;
use crate::config::{TableArg, load};
use crate::errors::{Kind, other, publish_err, rejection_err, run_err};
use crate::robot::Robot;
use kincal::publish::{Decision, Options, Verdict};
use kincal::{calibrate as cal, crossval, plan as planning, report, score as scoring};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// What a calibration hands back to Python (all `Send`: built without the GIL).
struct Calibrated {
    report: String,
    files: Vec<(String, Vec<u8>)>,
    dir: Option<String>,
    warnings: Vec<String>,
    rejection: Option<kincal::publish::Rejection>,
    chain: kincal::model::Chain,
    dh: Option<kincal::model::DhModel>,
}

/// Errors of a run without the GIL, turned into exceptions after it.
enum Failure {
    Run(kincal::RunError),
    Publish(kincal::publish::PublishError),
    Report(kincal::report::ReportError),
}

fn raise(f: Failure) -> PyErr {
    match f {
        Failure::Run(e) => run_err(e),
        Failure::Publish(e) => publish_err(e),
        Failure::Report(e) => other(Kind::Output, &e),
    }
}

/// `kincal calibrate`: prepare (the model chosen first under `model: auto`), refuse an output
/// directory that cannot be replaced, solve, decide (the publish policy) and, with `out`,
/// publish the set. Returns `(report.json text, {file: bytes}, dir written or None, warnings,
/// rejection message or None, rejection kind, calibrated Robot)`.
#[pyfunction]
#[pyo3(signature = (config, tables=Vec::new(), base_dir=None, out=None, accept_poor_fit=false))]
pub fn calibrate<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    tables: Vec<TableArg<'py>>,
    base_dir: Option<PathBuf>,
    out: Option<PathBuf>,
    accept_poor_fit: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = load(config, base_dir, tables)?;
    let guard = Guard::new();
    let done = py.detach(|| calibrate_run(cfg, out, accept_poor_fit));
    guard.finish(py)?;
    let c = done.map_err(raise)?;
    let d = PyDict::new(py);
    d.set_item("report", c.report)?;
    let files = PyDict::new(py);
    for (name, bytes) in c.files {
        files.set_item(name, pyo3::types::PyBytes::new(py, &bytes))?;
    }
    d.set_item("files", files)?;
    let written = c.dir.is_some();
    d.set_item("dir", c.dir)?;
    d.set_item("warnings", c.warnings)?;
    d.set_item("robot", Robot::new(c.chain, c.dh))?;
    match &c.rejection {
        Some(r) => d.set_item("rejection", rejection_err(r, written).value(py))?,
        None => d.set_item("rejection", py.None())?,
    }
    Ok(d)
}

fn calibrate_run(
    cfg: kincal::config::Config,
    out: Option<PathBuf>,
    accept_poor_fit: bool,
) -> Result<Calibrated, Failure> {
    // `model: auto` (the default without `model:`) chooses first, as `kincal calibrate` does
    let run = kincal::select::prepare(cfg, out.as_deref()).map_err(Failure::Run)?;
    if out.is_some() {
        kincal::publish::check_targets(&run.out_dir).map_err(Failure::Publish)?;
    }
    let mut outcome = cal::solve(&run, |_| {}).map_err(Failure::Run)?;
    if outcome.solution.status == kincal_solver::Status::Cancelled {
        // Ctrl-C: nothing is published ([`Guard::finish`] raises)
        return Err(Failure::Run(kincal::RunError::Other("cancelled".into())));
    }
    let mut warnings = run.warnings.clone();
    warnings.extend(outcome.warnings.iter().cloned());
    let opts = Options { accept_poor_fit };
    let decision = Decision::new(&mut outcome, &run.out_dir, &opts).map_err(Failure::Publish)?;
    warnings.extend(decision.warnings.iter().cloned());
    let (report, files, dir, verdict) = match out {
        Some(_) => {
            let p = decision.publish(&run, &outcome).map_err(Failure::Publish)?;
            let files = (p.files.iter())
                .filter_map(|f| {
                    Some((
                        f.file_name()?.to_string_lossy().into_owned(),
                        std::fs::read(f).ok()?,
                    ))
                })
                .collect();
            (
                p.report,
                files,
                Some(p.dir.display().to_string()),
                p.verdict,
            )
        }
        None => {
            let r = report::render(&run, &outcome, "").map_err(Failure::Report)?;
            (r.report, r.files, None, decision.verdict)
        }
    };
    // what only the held-out evaluation found (as the CLI prints it)
    warnings.extend(report.held_out_warnings.iter().cloned());
    let kin = &outcome.x[..run.problem.n_kin()];
    let model = &run.problem.model;
    let mut chain = model.calibrated_chain(kin);
    let mut dh = model.calibrated_dh(kin);
    if kincal::identify::tool_unused(&run.problem) {
        chain.tool = None;
        if let Some(d) = dh.as_mut() {
            d.tool = None;
        }
    }
    let report = serde_json::to_string_pretty(&report)
        .map_err(|e| Failure::Report(kincal::report::ReportError::Json(e)))?;
    Ok(Calibrated {
        report,
        files,
        dir,
        warnings,
        rejection: match verdict {
            Verdict::Usable => None,
            Verdict::Rejected(r) => Some(r),
        },
        chain,
        dh,
    })
}

/// `kincal check`: the run loaded, a trial fit (nothing written), the observability; the
/// CLI's `--json` document as text.
#[pyfunction]
#[pyo3(signature = (config, tables=Vec::new(), base_dir=None, plan=None, target_std=None))]
pub fn check<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    tables: Vec<TableArg<'py>>,
    base_dir: Option<PathBuf>,
    plan: Option<PathBuf>,
    target_std: Option<f64>,
) -> PyResult<String> {
    let cfg = load(config, base_dir, tables)?;
    let opts = kincal::check::Options { plan, target_std };
    let guard = Guard::new();
    let done = py.detach(|| kincal::check::check(cfg, &opts).map(|c| check_json(&c)));
    guard.finish(py)?;
    match done {
        Ok(s) => Ok(s),
        Err(kincal::check::CheckError::Run(e)) => Err(run_err(e)),
        Err(e) => Err(other(Kind::Config, &e)),
    }
}

/// The `--json` document of `kincal check` (src/cli/check.rs).
fn check_json(c: &kincal::check::Check) -> String {
    use kincal::check::Observability;
    use kincal::identify::Verdict as V;
    let (run, verdicts) = (&c.run, &c.trial.verdicts);
    let values = run.problem.params.values();
    let rows: Vec<_> = (run.problem.params.params.iter().enumerate())
        .map(|(i, p)| {
            let (status, reason) = cal::status_label(run, verdicts, i, &values);
            serde_json::json!({"name": p.name, "unit": p.unit.symbol(), "value": p.value, "status": status, "reason": reason})
        })
        .collect();
    let observability = match &c.observability {
        Observability::Report(r) => Some(planning::check_json(r)),
        Observability::Note(_) => None,
    };
    serde_json::json!({
        "estimated": verdicts.iter().filter(|v| matches!(v, V::Estimated)).count(),
        "parameters": rows,
        "notes": run.ident.notes,
        "warnings": run.warnings.iter().chain(&c.trial.warnings).collect::<Vec<_>>(),
        "observability": observability,
    })
    .to_string()
}

/// `kincal simulate SPEC --out OUT`: the experiment written; the CLI's `--json` summary.
#[pyfunction]
pub fn simulate(py: Python<'_>, spec: PathBuf, out: PathBuf) -> PyResult<String> {
    let w = py
        .detach(|| kincal::publish::simulation::write_experiment(&spec, &out))
        .map_err(|e| other(Kind::Config, &e))?;
    Ok(w.summary(&out).to_string())
}

/// `kincal plan SPEC [--out OUT]`: plan.json's content; the files too with `out`.
#[pyfunction]
#[pyo3(signature = (spec, out=None))]
pub fn plan(py: Python<'_>, spec: PathBuf, out: Option<PathBuf>) -> PyResult<String> {
    let file = planning::PlanFile::load(&spec).map_err(|e| other(Kind::Config, &e))?;
    let guard = Guard::new();
    let p = py.detach(|| planning::run(&file));
    guard.finish(py)?;
    let p = p.map_err(|e| other(Kind::Config, &e))?;
    if let Some(dir) = &out {
        kincal::publish::outputs::write_plan(&p, dir).map_err(|e| other(Kind::Output, &e))?;
    }
    Ok(planning::plan_json(&p).to_string())
}

/// `kincal score CONFIG --model M...`: the score document (`--json`); its files with `out`.
#[pyfunction]
#[pyo3(signature = (config, models, tables=Vec::new(), base_dir=None, out=None))]
pub fn score<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    models: Vec<String>,
    tables: Vec<TableArg<'py>>,
    base_dir: Option<PathBuf>,
    out: Option<PathBuf>,
) -> PyResult<String> {
    let specs: Vec<kincal::validate::ModelSpec> = (models.iter())
        .map(|m| m.parse().map_err(|e| other(Kind::Config, &e)))
        .collect::<PyResult<_>>()?;
    let cfg = load(config, base_dir, tables)?;
    let s = py.detach(|| scoring::run_config(cfg, &specs));
    let s = s.map_err(|e| match e {
        scoring::ScoreError::Prepare(e) => run_err(e),
        e => other(Kind::Model, &e),
    })?;
    if let Some(dir) = &out {
        kincal::publish::outputs::write_score(&s, dir).map_err(|e| other(Kind::Output, &e))?;
    }
    serde_json::to_string(&s).map_err(|e| other(Kind::Output, &e))
}

/// `kincal cross-validate CONFIG [--by B] [--sweep S] [--out OUT]`: the crossval.json
/// document; the files (crossval.json, .svg, .html) with `out`.
#[pyfunction]
#[pyo3(signature = (config, by="measurement", sweep=None, tables=Vec::new(), base_dir=None, out=None))]
pub fn cross_validate<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    by: &str,
    sweep: Option<&str>,
    tables: Vec<TableArg<'py>>,
    base_dir: Option<PathBuf>,
    out: Option<PathBuf>,
) -> PyResult<String> {
    let by: crossval::Split = by.parse().map_err(|e| other(Kind::Config, &e))?;
    let sweep: Option<crossval::Sweep> = sweep
        .map(|s| s.parse().map_err(|e| other(Kind::Config, &e)))
        .transpose()?;
    let cfg = load(config, base_dir, tables)?;
    let guard = Guard::new();
    let cv = py.detach(|| crossval::run_config(cfg, by, sweep.as_ref()));
    guard.finish(py)?;
    let cv = cv.map_err(run_err)?;
    if let Some(dir) = &out {
        kincal::publish::outputs::write_crossval(&cv, dir).map_err(|e| other(Kind::Output, &e))?;
    }
    serde_json::to_string(&cv).map_err(|e| other(Kind::Output, &e))
}
