//! `kincal simulate`'s outputs: a generated experiment written as a ready-to-run calibration.

use crate::simulate::{Experiment, Spec, generate, truth_json, write_data_csv};
use std::path::{Path, PathBuf};

/// Why [`write_experiment`] failed (each names the file).
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The spec cannot be read.
    #[error("{file}: cannot read")]
    Read {
        /// The spec.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The spec is invalid, or no experiment can be generated from it.
    #[error("{file}: {message}")]
    Spec {
        /// The spec.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// The output directory cannot be created or written.
    #[error("output dir {dir}")]
    OutputDir {
        /// The output directory.
        dir: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A file cannot be read (the nominal robot) or written.
    #[error("{file}")]
    File {
        /// The file.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The truth cannot be serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

/// What [`write_experiment`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// The data (`data/probe.csv`).
    pub data: PathBuf,
    /// The other files: truth.json, the nominal robot, truth.dh.yaml (a perturbed DH robot),
    /// config.yaml.
    pub files: Vec<PathBuf>,
    /// The generated run config (among `files`).
    pub config: PathBuf,
    /// Fixed points (series).
    pub points: usize,
    /// Poses of the longest series.
    pub poses_per_point: usize,
    /// Data rows.
    pub rows: usize,
    /// The sensor (`tracker`, `pose`) of a sensor experiment and its configurations.
    pub sensor: Option<(String, usize)>,
}

impl Written {
    /// The summary `kincal simulate --json` prints (and the Python `simulate` returns) for an
    /// experiment written into `out`.
    pub fn summary(&self, out: &Path) -> serde_json::Value {
        serde_json::json!({
            "out": out.display().to_string(),
            "points": self.points,
            "poses_per_point": self.poses_per_point,
            "rows": self.rows,
            "sensor": self.sensor.as_ref().map(|(k, _)| k),
            "configurations": self.sensor.as_ref().map(|(_, n)| n),
            "config": self.config.display().to_string(),
            "files": std::iter::once(&self.data)
                .chain(&self.files)
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>(),
        })
    }
}

/// `kincal simulate`: generate the experiment of the spec at `spec_path` and write it into
/// `out` as a ready-to-run calibration: `data/probe.csv` (row by row: 10M rows are 1.2 GB of
/// text), `truth.json`, the nominal robot (so the config is self-contained), `truth.dh.yaml`
/// for a randomly perturbed DH robot, and `config.yaml`.
pub fn write_experiment(spec_path: &Path, out: &Path) -> Result<Written, WriteError> {
    let shown = spec_path.display().to_string();
    let text = crate::input::read_text_bounded(spec_path, crate::input::MAX_YAML_BYTES).map_err(
        |source| WriteError::Read {
            file: shown.clone(),
            source,
        },
    )?;
    let spec_error = |message: String| WriteError::Spec {
        file: shown.clone(),
        message,
    };
    let spec: Spec = crate::input::from_yaml_str(&text).map_err(|e| spec_error(e.to_string()))?;
    let dir = spec_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let dir = if dir.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        dir
    };
    let exp = generate(&spec, &dir).map_err(|e| spec_error(e.to_string()))?;
    crate::io::ensure_writable_dir(&out.join("data")).map_err(|source| WriteError::OutputDir {
        dir: out.display().to_string(),
        source,
    })?;
    let data = match &exp.sensor {
        Some(d) => out.join(format!("data/{}.csv", d.kind)),
        None => out.join("data/probe.csv"),
    };
    let mut files: Vec<(PathBuf, Vec<u8>)> = vec![(
        out.join("truth.json"),
        serde_json::to_string_pretty(&truth_json(&exp))?.into_bytes(),
    )];
    let robot_line = copy_robot(&spec, &dir, &shown, out, &mut files)?;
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
    let config = out.join("config.yaml");
    let cfg = config_yaml(&spec, &exp, &shown, &robot_line)?;
    files.push((config.clone(), cfg.into_bytes()));
    let file_error = |p: &Path| {
        let file = p.display().to_string();
        move |source| WriteError::File { file, source }
    };
    crate::io::write_atomic_with(&data, |w| match &exp.sensor {
        Some(d) => crate::simulate::sensor::write_csv(d, &exp.model.joint_names, w),
        None => write_data_csv(&exp, w),
    })
    .map_err(file_error(&data))?;
    for (p, b) in &files {
        crate::io::write_atomic(p, b).map_err(file_error(p))?;
    }
    Ok(Written {
        data,
        files: files.into_iter().map(|(p, _)| p).collect(),
        config,
        points: exp.series.len(),
        poses_per_point: exp.series.iter().map(Vec::len).max().unwrap_or(0),
        rows: match &exp.sensor {
            Some(d) => d.row_count(),
            None => exp.series.iter().map(Vec::len).sum(),
        },
        sensor: (exp.sensor.as_ref()).map(|d| (d.kind.clone(), d.configurations())),
    })
}

/// The spec's nominal robot file copied into `out` (pushed onto `files`); returns the config's
/// `robot:` line naming it.
fn copy_robot(
    spec: &Spec,
    dir: &Path,
    shown: &str,
    out: &Path,
    files: &mut Vec<(PathBuf, Vec<u8>)>,
) -> Result<String, WriteError> {
    let read = |p: &PathBuf| {
        let src = if p.is_absolute() {
            p.clone()
        } else {
            dir.join(p)
        };
        std::fs::read(&src).map_err(|source| WriteError::File {
            file: src.display().to_string(),
            source,
        })
    };
    match (&spec.robot.dh, &spec.robot.urdf) {
        (Some(p), _) => {
            files.push((out.join("robot.dh.yaml"), read(p)?));
            Ok("robot: {dh: robot.dh.yaml}".to_string())
        }
        (None, Some(p)) => {
            files.push((out.join("robot.urdf"), read(p)?));
            let mut s = "robot: {urdf: robot.urdf".to_string();
            if let Some(b) = &spec.robot.base {
                s.push_str(&format!(", base: {b}"));
            }
            if let Some(t) = &spec.robot.tip {
                s.push_str(&format!(", tip: {t}"));
            }
            Ok(s + "}")
        }
        _ => Err(WriteError::Spec {
            file: shown.to_string(),
            message: "robot: needs `dh` or `urdf`".into(),
        }),
    }
}

/// The generated `config.yaml`: a ready-to-run calibration of the simulated data.
fn config_yaml(
    spec: &Spec,
    exp: &Experiment,
    shown: &str,
    robot_line: &str,
) -> Result<String, WriteError> {
    let model = match exp.model.error_model {
        crate::kinematics::ErrorModel::Dh => "dh",
        crate::kinematics::ErrorModel::Full => "full",
    };
    if let Some(d) = &exp.sensor {
        return Ok(sensor_config(d, shown, robot_line, model));
    }
    let mut cfg = format!(
        "# Generated by `kincal simulate {shown}`: a ready-to-run calibration of the simulated data.\n{robot_line}\nmodel: {model}\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data/probe.csv}}\n"
    );
    if let Some(d) = &spec.distance {
        let [a, b] = d.between;
        if a >= exp.points.len() || b >= exp.points.len() || a == b {
            return Err(WriteError::Spec {
                file: shown.to_string(),
                message: format!(
                    "distance.between: point indices must be two different points below {}",
                    exp.points.len()
                ),
            });
        }
        let len = (exp.points[a] - exp.points[b]).norm();
        cfg.push_str(&format!("  - {{name: bar, type: distance, between: [points/p{a}, points/p{b}], length: {len}}}\n"));
    }
    cfg.push_str("solver: {method: lm, max_iterations: 100}\noutput: {dir: out}\n");
    Ok(cfg)
}

/// The generated `config.yaml` of a sensor experiment.
fn sensor_config(
    d: &crate::simulate::sensor::SensorData,
    shown: &str,
    robot_line: &str,
    model: &str,
) -> String {
    let name = crate::simulate::sensor::measurement_name(&d.kind);
    if let Some(c) = &d.camera {
        // the camera and the target hang on the tip frame: no tool
        return format!(
            "# Generated by `kincal simulate {shown}`: a ready-to-run calibration of the simulated data.\n{robot_line}\nmodel: {model}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n{}solver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
            crate::simulate::camera::config_block(c, name, "data/camera.csv")
        );
    }
    // the single-target tracker's target is the TCP, started from the tracker's closed form
    let tool = if d.kind == "tracker" && !d.multi {
        "tool: {init: pivot}\n"
    } else {
        ""
    };
    format!(
        "# Generated by `kincal simulate {shown}`: a ready-to-run calibration of the simulated data.\n{robot_line}\nmodel: {model}\n{tool}parameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: {name}, type: {}, file: data/{}.csv}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
        d.kind, d.kind
    )
}
