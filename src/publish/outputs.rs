//! The output files of `kincal plan`, `cross-validate` and `score`: which files, under which
//! names, in the directory given.

use crate::crossval::CrossValidation;
use crate::plan::{self, Plan};
use crate::score::Score;
use std::path::{Path, PathBuf};

/// Why an output set could not be written (each names the directory or file).
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output directory cannot be created or written.
    #[error("output dir {dir}")]
    OutputDir {
        /// The output directory.
        dir: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A file cannot be written.
    #[error("{file}: cannot write")]
    Write {
        /// The file.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A plan file cannot be written (the error names it).
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A figure cannot be drawn.
    #[error("{0}")]
    Plot(String),
    /// JSON serialisation failed.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

/// `dir`, created if needed and checked writable.
fn ensure_dir(dir: &Path) -> Result<(), OutputError> {
    crate::io::ensure_writable_dir(dir).map_err(|source| OutputError::OutputDir {
        dir: dir.display().to_string(),
        source,
    })
}

/// Write `bytes` to `dir/name` atomically; returns the path.
fn write(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf, OutputError> {
    let path = dir.join(name);
    crate::io::write_atomic(&path, bytes).map_err(|source| OutputError::Write {
        file: path.display().to_string(),
        source,
    })?;
    Ok(path)
}

/// `kincal plan`'s files in `out`: poses.csv (the joint targets in execution order), plan.json,
/// plan.md, plan-std.svg and report.html.
pub fn write_plan(p: &Plan, out: &Path) -> Result<(), OutputError> {
    ensure_dir(out)?;
    let svg = plan::std_svg(p).map_err(|e| OutputError::Plot(e.to_string()))?;
    let value = plan::plan_json(p);
    let json = serde_json::to_string_pretty(&value)?;
    let html = crate::report_html::render_plan(p, &value, &svg);
    for (name, bytes) in [
        ("poses.csv", plan::poses_csv(p).into_bytes()),
        ("plan.json", json.into_bytes()),
        ("plan.md", plan::plan_md(p).into_bytes()),
        ("plan-std.svg", svg.into_bytes()),
        ("report.html", html.into_bytes()),
    ] {
        crate::io::write_atomic(&out.join(name), &bytes)?;
    }
    Ok(())
}

/// `kincal plan`'s files of a camera plan ([`crate::plan_camera`]) in `out`: poses.csv (the
/// joint targets of the images in execution order), plan.json and plan.md.
pub fn write_camera_plan(
    p: &crate::plan_camera::CameraPlan,
    out: &Path,
) -> Result<(), OutputError> {
    use crate::plan_camera::{plan_json, plan_md, poses_csv};
    ensure_dir(out)?;
    let json = serde_json::to_string_pretty(&plan_json(p))?;
    for (name, bytes) in [
        ("poses.csv", poses_csv(p).into_bytes()),
        ("plan.json", json.into_bytes()),
        ("plan.md", plan_md(p).into_bytes()),
    ] {
        write(out, name, &bytes)?;
    }
    Ok(())
}

/// `kincal cross-validate`'s files in `dir`: crossval.json, crossval.svg and crossval.html
/// (not report.html: by default `dir` is the config's calibrate output set, whose report.html
/// is calibrate's page). Returns their paths in that order.
pub fn write_crossval(cv: &CrossValidation, dir: &Path) -> Result<[PathBuf; 3], OutputError> {
    ensure_dir(dir)?;
    let json = write(
        dir,
        "crossval.json",
        serde_json::to_string_pretty(cv)?.as_bytes(),
    )?;
    let svg_text = crate::plot::crossval_svg(cv);
    let svg = write(dir, "crossval.svg", svg_text.as_bytes())?;
    let page = crate::report_html::render_crossval(cv, &svg_text);
    let html = write(dir, "crossval.html", page.as_bytes())?;
    Ok([json, svg, html])
}

/// `kincal score --out`'s files in `dir`: score.json and score.html (a self-contained page).
/// Returns their paths.
pub fn write_score(s: &Score, dir: &Path) -> Result<Vec<PathBuf>, OutputError> {
    ensure_dir(dir)?;
    let json = serde_json::to_string_pretty(s)?;
    let html = crate::report_html::render_score(s);
    Ok(vec![
        write(dir, "score.json", json.as_bytes())?,
        write(dir, "score.html", html.as_bytes())?,
    ])
}
