//! `kincal score`: any robot file (URDF or DH YAML: a nominal model, a factory or published
//! calibration, a kincal result) evaluated on the fixed-point data of a run config, side by side.
//!
//! The data sets are the config's probe-point measurements (each one placement; the known
//! length of a `distance` measurement between its series is used) and its `evaluate:` sets.
//! Figures of merit as in the MUKCa protocol ([`crate::calibrate::evaluate_set`]): socket
//! consistency (mean distance of each tool point from its series mean) and distance error.
//!
//! The TCP of a model whose file defines none is the one a calibration of the config starts
//! from (the same policy as `calibrate` and `cross-validate`): `tool.xyz` where given, else the
//! pivot estimate from the data (`tool.init: pivot`), else the config robot's TCP; the score
//! says which ([`Score::tcp`]). A model whose file has a TCP keeps its own.
//!
//! On the data of a measurement of another type (a tracker, a pose measurement), a model is
//! scored after fitting that measurement's own parameters (measuring frame, target offsets,
//! marker) with the robot held at the model ([`score_measurement`]): the RMS and largest
//! residual point per unit (mm, mrad).

use crate::calibrate::{self, EvalMetrics, EvalSet, evaluate_set};
use crate::config::Config;
use crate::validate::{ModelSpec, Options, load_model};
use nalgebra::Vector3;
use serde::Serialize;
use std::path::Path;

/// One model on one data set.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ScoreRow {
    /// Model name.
    pub model: String,
    /// Data set name.
    pub set: String,
    /// Poses in the set.
    pub poses: usize,
    /// Figures of merit (m).
    pub metrics: EvalMetrics,
}

/// A score table.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Score {
    /// Config file.
    pub config: String,
    /// Model names, in order.
    pub models: Vec<String>,
    /// Data set names, in order.
    pub sets: Vec<String>,
    /// One row per model and set.
    pub rows: Vec<ScoreRow>,
    /// The TCP (m, flange frame) given to models whose file defines none.
    pub tcp: [f64; 3],
    /// Where that TCP comes from (`tool.xyz`, `pivot from the data`, `the config robot`).
    pub tcp_from: String,
    /// The models scored with that TCP (the others use their own).
    pub tcp_models: Vec<String>,
    /// Per model and tracker / pose measurement of the config: the residual points after
    /// fitting the measurement's own parameters with the robot held ([`score_measurement`]).
    pub measurements: Vec<MeasurementScore>,
}

/// The fixed-point data sets of a prepared run: its probe-point measurements (with the length
/// of a distance measurement between two of their series, if any) and its `evaluate:` sets.
pub fn data_sets(run: &calibrate::Run) -> Vec<EvalSet> {
    let mut out = Vec::new();
    let blocks = &run.config.raw.measurements;
    for inst in run.problem.instances.iter() {
        if inst.type_name != "probe-point" {
            continue;
        }
        let mut series: Vec<(String, Vec<Vec<f64>>)> = Vec::new();
        let mut payload: Vec<Vec<f64>> = Vec::new();
        for g in inst.measurement.groups() {
            if g.stride != 3 {
                continue;
            }
            if series.iter().any(|(n, _)| *n == g.name) {
                continue;
            }
            let mut rows = g.rows.clone();
            rows.sort_unstable();
            rows.dedup();
            let rows: Vec<usize> = rows.into_iter().filter(|&r| r < inst.q.len()).collect();
            series.push((
                g.name.clone(),
                rows.iter()
                    .filter_map(|&r| inst.q.get(r).map(<[f64]>::to_vec))
                    .collect(),
            ));
            if let Some(p) = &inst.payload {
                payload.push(
                    rows.iter()
                        .map(|&r| p.get(r).copied().unwrap_or(0.0))
                        .collect(),
                );
            }
        }
        let length = blocks.iter().find_map(|b| {
            let between = b.get("between")?.as_sequence()?;
            let all_here = between.iter().all(|v| {
                v.as_str()
                    .is_some_and(|s| s.split('/').next() == Some(inst.name.as_str()))
            });
            if all_here && !between.is_empty() {
                b.get("length")?.as_f64()
            } else {
                None
            }
        });
        out.push(EvalSet {
            name: inst.name.clone(),
            series,
            length,
            payload: inst.payload.as_ref().map(|_| payload),
        });
    }
    out.extend(run.evaluate.iter().cloned());
    out
}

/// Why a score cannot be made; each names the config or the model.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    /// The config does not prepare.
    #[error(transparent)]
    Prepare(#[from] calibrate::RunError),
    /// The config has no data to score on.
    #[error("{}: no probe-point, tracker or pose measurement or evaluate: set to score on", config.display())]
    NoData {
        /// The config file.
        config: std::path::PathBuf,
    },
    /// A model file does not load.
    #[error("model `{model}`: {source}")]
    Model {
        /// The model's name.
        model: String,
        /// Why.
        source: crate::validate::ValidateError,
    },
    /// A model lacks a joint of the data.
    #[error("model `{model}` ({}): has no joint `{joint}` of the data", path.display())]
    MissingJoint {
        /// The model's name.
        model: String,
        /// Its file.
        path: std::path::PathBuf,
        /// The joint.
        joint: String,
    },
    /// The extensions beside a model file do not load.
    #[error("model `{model}`: {message}")]
    Extensions {
        /// The model's name.
        model: String,
        /// Why.
        message: String,
    },
    /// The model's extensions fail on a data set.
    #[error("model `{model}`: extensions: {source}")]
    Evaluate {
        /// The model's name.
        model: String,
        /// Why.
        source: kincal_plugin_sdk::PluginError,
    },
}

/// The measurements of a run scored by [`score_measurement`]: of another type than
/// probe-point, with rows, residuals and own parameters (tracker, pose, ...).
fn scored_instances(run: &calibrate::Run) -> Vec<&crate::problem::Instance> {
    (run.problem.instances.iter())
        .filter(|i| i.type_name != "probe-point" && i.measurement.residual_count() > 0)
        .filter(|i| !i.measurement.own_params().is_empty() && !i.q.is_empty())
        .collect()
}

/// Score `models` on the data of `config`.
pub fn run(config: &Path, models: &[ModelSpec]) -> Result<Score, ScoreError> {
    run_config(
        Config::load(config).map_err(calibrate::RunError::from)?,
        models,
    )
}

/// [`run`] on a loaded config (e.g. with [`Config::quiet`] set).
pub fn run_config(cfg: Config, models: &[ModelSpec]) -> Result<Score, ScoreError> {
    let config = cfg.file.clone();
    let run = calibrate::prepare_config(cfg, None)?;
    let sets = data_sets(&run);
    let scored = scored_instances(&run);
    if sets.is_empty() && scored.is_empty() {
        return Err(ScoreError::NoData {
            config: config.to_path_buf(),
        });
    }
    let names = &run.problem.model.joint_names;
    let (base, tip) = match &run.robot {
        calibrate::RobotSource::Urdf(src) => (
            Some(src.chain.base_link.clone()),
            Some(src.chain.tip_link.clone()),
        ),
        calibrate::RobotSource::Dh(_) => (None, None),
    };
    // The TCP start of a calibration of this config (pivot from the data, given, or the
    // robot's), so that a model without a TCP is not scored at its flange.
    let given = (run.config.raw.tool.as_ref()).is_some_and(|t| t.xyz.is_some());
    let (tool, tcp_from): (Vector3<f64>, &str) = match &run.tool_start {
        calibrate::ToolStart::Pivot { tcp, .. } => (*tcp, "pivot from the data (tool.init: pivot)"),
        calibrate::ToolStart::Given(t) if given => (*t, "tool.xyz of the config"),
        calibrate::ToolStart::Given(t) => (*t, "the config robot's TCP"),
    };
    let mut tcp_models = Vec::new();
    let mut rows = Vec::new();
    let mut measurements = Vec::new();
    for spec in models {
        let mut opts = Options {
            tool: Some(tool),
            base: base.clone(),
            tip: tip.as_ref().map(|t| format!("{t}_tcp")),
            ..Options::default()
        };
        // A kincal result carries its TCP as `<tip>_tcp`; other files end at the tip.
        let loaded = match load_model(&spec.path, &opts) {
            Ok(m) => m,
            Err(_) => {
                opts.tip = tip.clone();
                load_model(&spec.path, &opts).map_err(|source| ScoreError::Model {
                    model: spec.name.clone(),
                    source,
                })?
            }
        };
        if !loaded.file_has_tool {
            tcp_models.push(spec.name.clone());
        }
        // The data's joint order is the config robot's; map by name.
        let order: Vec<usize> = names
            .iter()
            .map(|n| {
                loaded
                    .model
                    .joint_names
                    .iter()
                    .position(|m| m == n)
                    .ok_or_else(|| ScoreError::MissingJoint {
                        model: spec.name.clone(),
                        path: spec.path.clone(),
                        joint: n.clone(),
                    })
            })
            .collect::<Result<_, _>>()?;
        let nk = loaded.model.params.len();
        let ext = crate::extension::beside(
            &spec.path,
            &loaded.model,
            opts.base.as_deref(),
            opts.tip.as_deref(),
            &loaded.params[..nk],
        )
        .map_err(|e| ScoreError::Extensions {
            model: spec.name.clone(),
            message: e.to_string(),
        })?;
        for inst in &scored {
            let nk = loaded.model.params.len();
            measurements.push(
                score_measurement(
                    &spec.name,
                    &loaded.model,
                    &loaded.params[..nk],
                    &order,
                    inst,
                )
                .map_err(|source| ScoreError::Evaluate {
                    model: spec.name.clone(),
                    source,
                })?,
            );
        }
        for set in &sets {
            let mapped = EvalSet {
                name: set.name.clone(),
                series: set
                    .series
                    .iter()
                    .map(|(n, qs)| {
                        let qs = qs
                            .iter()
                            .map(|q| {
                                let mut m = vec![0.0; order.len()];
                                for (i, &k) in order.iter().enumerate() {
                                    m[k] = q[i];
                                }
                                m
                            })
                            .collect();
                        (n.clone(), qs)
                    })
                    .collect(),
                length: set.length,
                payload: set.payload.clone(),
            };
            rows.push(ScoreRow {
                model: spec.name.clone(),
                set: set.name.clone(),
                poses: set.series.iter().map(|(_, q)| q.len()).sum(),
                metrics: match &ext {
                    Some((a, x)) => {
                        crate::extension::evaluate_set(&loaded.model, x, &mapped, Some(a)).map_err(
                            |source| ScoreError::Evaluate {
                                model: spec.name.clone(),
                                source,
                            },
                        )?
                    }
                    None => evaluate_set(&loaded.model, &loaded.params[..nk], &mapped),
                },
            });
        }
    }
    Ok(Score {
        config: config.display().to_string(),
        models: models.iter().map(|m| m.name.clone()).collect(),
        sets: sets.iter().map(|s| s.name.clone()).collect(),
        rows,
        tcp: [tool.x, tool.y, tool.z],
        tcp_from: tcp_from.into(),
        tcp_models,
        measurements,
    })
}

/// The side-by-side table (mm): one line per data set, consistency and distance error per model.
pub fn table(s: &Score) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = write!(out, "{:<24}", "set (consistency / distance error, mm)");
    for m in &s.models {
        let _ = write!(out, " {:>22}", m);
    }
    let _ = writeln!(out);
    for set in &s.sets {
        let _ = write!(out, "{set:<24}");
        for m in &s.models {
            let r = s.rows.iter().find(|r| &r.model == m && &r.set == set);
            let cell = r
                .map(|r| {
                    format!(
                        "{:.4} / {}",
                        r.metrics.consistency * 1e3,
                        r.metrics
                            .distance_error
                            .map(|d| format!("{:.4}", d * 1e3))
                            .unwrap_or_else(|| "-".into())
                    )
                })
                .unwrap_or_default();
            let _ = write!(out, " {cell:>22}");
        }
        let _ = writeln!(out);
    }
    for m in &s.measurements {
        let parts: Vec<String> = (m.units.iter())
            .map(|(u, st)| {
                let (f, sym) = crate::evaluate::display_symbol(u);
                format!(
                    "{} points, RMS {:.4} {sym}, max {:.4} {sym}",
                    st.n,
                    st.rms * f,
                    st.max * f
                )
            })
            .collect();
        let _ = writeln!(
            out,
            "{} on {} ({}, {} own parameters fitted with the robot held, {}): {}",
            m.model,
            m.measurement,
            m.type_name,
            m.fitted,
            m.status,
            parts.join("; ")
        );
    }
    if !s.tcp_models.is_empty() {
        let _ = writeln!(
            out,
            "TCP of {} (no TCP in the file): ({:.4}, {:.4}, {:.4}) mm, {}",
            s.tcp_models.join(", "),
            s.tcp[0] * 1e3,
            s.tcp[1] * 1e3,
            s.tcp[2] * 1e3,
            s.tcp_from
        );
    }
    out
}

/// A model scored on the data of a measurement of another type than probe-point (a tracker,
/// a pose measurement): its own parameters (measuring frame, offsets) fitted with the robot
/// held at the model, then the RMS and largest residual point per unit.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MeasurementScore {
    /// Model name.
    pub model: String,
    /// Measurement name.
    pub measurement: String,
    /// Its type.
    pub type_name: String,
    /// Data rows.
    pub rows: usize,
    /// Own parameters fitted.
    pub fitted: usize,
    /// Status of that fit.
    pub status: String,
    /// Per unit (`m`, `rad`): points, RMS and largest point size at the fitted own parameters.
    pub units: Vec<(String, crate::evaluate::PointStats)>,
}

/// The own-parameter fit of one measurement at a held robot: the poses are fixed, the
/// unknowns are the measurement's own parameters.
struct OwnFit<'a> {
    measurement: &'a dyn kincal_plugin_sdk::Measurement,
    poses: &'a crate::poses::PoseBuffers,
    n_kin: usize,
}

impl OwnFit<'_> {
    fn eval(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: Option<&mut nalgebra::DMatrix<f64>>,
    ) -> Result<(), crate::solver::EvalError> {
        let m = self.measurement.residual_count();
        let n = x.len();
        let (mut jk, mut jo) = (Vec::new(), Vec::new());
        let want = jac.is_some();
        if want {
            jk = vec![0.0; m * self.n_kin];
            jo = vec![0.0; m * n];
        }
        r.fill(0.0);
        let out = kincal_plugin_sdk::Output {
            residuals: r,
            jac_kin: want.then_some(jk.as_mut_slice()),
            jac_own: want.then_some(jo.as_mut_slice()),
        };
        (self.measurement)
            .evaluate(&self.poses.view(self.n_kin), x, out)
            .map_err(crate::solver::EvalError::new)?;
        if let Some(j) = jac {
            for i in 0..m {
                for k in 0..n {
                    j[(i, k)] = jo[i * n + k];
                }
            }
        }
        Ok(())
    }
}

impl crate::solver::LeastSquares for OwnFit<'_> {
    fn n_params(&self) -> usize {
        self.measurement.own_params().len()
    }
    fn n_residuals(&self) -> usize {
        self.measurement.residual_count()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), crate::solver::EvalError> {
        self.eval(x, r, None)
    }
    fn jacobian(
        &self,
        x: &[f64],
        r: &mut [f64],
        j: &mut nalgebra::DMatrix<f64>,
    ) -> Result<(), crate::solver::EvalError> {
        self.eval(x, r, Some(j))
    }
}

/// Score a loaded model (`params` of `model`, the data's joints at model index `order[i]`)
/// on instance `inst` of a run: its own parameters started in closed form
/// (`Measurement::initial_own`) and fitted with the robot held, then the residual points.
pub fn score_measurement(
    name: &str,
    model: &crate::kinematics::KinematicModel,
    params: &[f64],
    order: &[usize],
    inst: &crate::problem::Instance,
) -> Result<MeasurementScore, kincal_plugin_sdk::PluginError> {
    let m = inst.measurement.as_ref();
    let nk = model.n_params();
    let prep = model.prepare(&params[..nk]);
    let rows: Vec<Vec<f64>> = (0..inst.q.len())
        .map(|r| {
            let q = inst.q.row(r);
            let mut v = vec![0.0; model.dof()];
            for (i, &k) in order.iter().enumerate() {
                v[k] = q[i];
            }
            v
        })
        .collect();
    let q = crate::data::JointRows::from_vecs(&rows).ok_or_else(|| {
        kincal_plugin_sdk::PluginError::Data("joint rows of different lengths".into())
    })?;
    let mut poses = crate::poses::PoseBuffers::default();
    poses.fill(&prep, &q, true);
    if !m.uses_tool() {
        let tp = model.tool_params;
        poses.to_tip([params[tp[0]], params[tp[1]], params[tp[2]]], tp, nk);
    }
    let nominal: Vec<f64> = m.own_params().iter().map(|p| p.nominal).collect();
    let x0 = m.initial_own(&poses.view(nk), &nominal)?;
    let fit = OwnFit {
        measurement: m,
        poses: &poses,
        n_kin: nk,
    };
    let sol = crate::solver::lm::solve(&fit, &x0, &crate::solver::lm::Settings::default(), |_| {});
    let groups = crate::evaluate::unit_groups(m);
    let units = crate::evaluate::unit_stats(&groups, &sol.residuals)
        .into_iter()
        .map(|(u, s)| (u.symbol().to_string(), s))
        .collect();
    Ok(MeasurementScore {
        model: name.into(),
        measurement: inst.name.clone(),
        type_name: inst.type_name.clone(),
        rows: inst.q.len(),
        fitted: x0.len(),
        status: sol.status.as_str().into(),
        units,
    })
}
