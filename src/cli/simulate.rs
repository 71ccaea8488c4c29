//! `kincal simulate`: [`kincal::simulate::generate`], written as a ready-to-run experiment
//! (data, truth, the nominal robot and a config).

use super::Globals;
use anyhow::{Context, Result, bail};
use kincal::simulate::{self, Experiment, Spec};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Simulation spec (YAML).
    spec: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let (spec_path, out) = (args.spec.as_path(), args.out.as_path());
    let text = kincal::input::read_text_bounded(spec_path, kincal::input::MAX_YAML_BYTES)
        .with_context(|| format!("{}: cannot read", spec_path.display()))?;
    let spec: Spec = kincal::input::from_yaml_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", spec_path.display()))?;
    let dir = spec_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let dir = if dir.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        dir
    };
    let exp = simulate::generate(&spec, &dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", spec_path.display()))?;
    kincal::io::ensure_writable_dir(&out.join("data"))
        .with_context(|| format!("output dir {}", out.display()))?;
    // The data are written row by row (10M rows are 1.2 GB of text), with the files below.
    let data_path = out.join("data/probe.csv");
    let mut files: Vec<(PathBuf, Vec<u8>)> = vec![(
        out.join("truth.json"),
        serde_json::to_string_pretty(&simulate::truth_json(&exp))?.into_bytes(),
    )];
    // The nominal robot travels with the data so the config is self-contained.
    let robot_line = robot_file(&spec, &dir, spec_path, out, &mut files)?;
    if let (Some(true_dh), Some(nominal)) = (
        spec.truth
            .dh
            .is_none()
            .then_some(())
            .and(exp.model.calibrated_dh(&exp.truth)),
        &exp.nominal_dh,
    ) {
        let mut t = true_dh;
        t.units = nominal.units;
        t.name = format!("{}-truth", nominal.name);
        files.push((out.join("truth.dh.yaml"), t.to_yaml().into_bytes()));
    }
    let cfg = config_text(&spec, &exp, spec_path, &robot_line)?;
    files.push((out.join("config.yaml"), cfg.into_bytes()));
    kincal::io::write_atomic_with(&data_path, |w| simulate::write_data_csv(&exp, w))
        .with_context(|| format!("{}", data_path.display()))?;
    for (p, b) in &files {
        kincal::io::write_atomic(p, b).with_context(|| format!("{}", p.display()))?;
    }
    let rows: usize = exp.series.iter().map(|s| s.len()).sum();
    if g.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "out": out.display().to_string(),
                "points": exp.series.len(),
                "poses_per_point": exp.series.iter().map(Vec::len).max().unwrap_or(0),
                "rows": rows,
                "config": out.join("config.yaml").display().to_string(),
                "files": std::iter::once(&data_path).chain(files.iter().map(|(p, _)| p)).map(|p| p.display().to_string()).collect::<Vec<_>>(),
            }))?
        );
    } else if !g.quiet {
        println!(
            "simulated {} points x {} poses ({} rows) -> {}",
            exp.series.len(),
            exp.series.iter().map(Vec::len).max().unwrap_or(0),
            rows,
            out.display()
        );
        println!(
            "run it: kincal calibrate {}",
            out.join("config.yaml").display()
        );
    }
    Ok(())
}

/// The spec's nominal robot file copied into `out` (pushed onto `files`); returns the config's
/// `robot:` line naming it.
fn robot_file(
    spec: &Spec,
    dir: &Path,
    spec_path: &Path,
    out: &Path,
    files: &mut Vec<(PathBuf, Vec<u8>)>,
) -> Result<String> {
    let resolve = |p: &PathBuf| {
        if p.is_absolute() {
            p.clone()
        } else {
            dir.join(p)
        }
    };
    match (&spec.robot.dh, &spec.robot.urdf) {
        (Some(p), _) => {
            let src = resolve(p);
            files.push((
                out.join("robot.dh.yaml"),
                std::fs::read(&src).with_context(|| format!("{}", src.display()))?,
            ));
            Ok("robot: {dh: robot.dh.yaml}".to_string())
        }
        (None, Some(p)) => {
            let src = resolve(p);
            files.push((
                out.join("robot.urdf"),
                std::fs::read(&src).with_context(|| format!("{}", src.display()))?,
            ));
            let mut s = "robot: {urdf: robot.urdf".to_string();
            if let Some(b) = &spec.robot.base {
                s.push_str(&format!(", base: {b}"));
            }
            if let Some(t) = &spec.robot.tip {
                s.push_str(&format!(", tip: {t}"));
            }
            Ok(s + "}")
        }
        _ => bail!("{}: robot: needs `dh` or `urdf`", spec_path.display()),
    }
}

/// The generated `config.yaml`: a ready-to-run calibration of the simulated data.
fn config_text(
    spec: &Spec,
    exp: &Experiment,
    spec_path: &Path,
    robot_line: &str,
) -> Result<String> {
    let model = match exp.model.error_model {
        kincal::kinematics::ErrorModel::Dh => "dh",
        kincal::kinematics::ErrorModel::Full => "full",
    };
    let mut cfg = format!(
        "# Generated by `kincal simulate {}`: a ready-to-run calibration of the simulated data.\n{robot_line}\nmodel: {model}\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data/probe.csv}}\n",
        spec_path.display()
    );
    if let Some(d) = &spec.distance {
        let [a, b] = d.between;
        if a >= exp.points.len() || b >= exp.points.len() || a == b {
            bail!(
                "{}: distance.between: point indices must be two different points below {}",
                spec_path.display(),
                exp.points.len()
            );
        }
        let len = (exp.points[a] - exp.points[b]).norm();
        cfg.push_str(&format!("  - {{name: bar, type: distance, between: [points/p{a}, points/p{b}], length: {len}}}\n"));
    }
    cfg.push_str("solver: {method: lm, max_iterations: 100}\noutput: {dir: out}\n");
    Ok(cfg)
}
