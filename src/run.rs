//! The types of a calibration run, below every stage that makes or reads them: the prepared
//! [`Run`], the [`Outcome`] of its solve, where the robot came from ([`RobotSource`]), how the
//! TCP started ([`ToolStart`]) and the errors of a run ([`RunError`]). The stages that fill
//! them are in [`crate::calibrate`] (the pipeline); diagnostics and reports read them.

use crate::config::{Config, ConfigError};
use crate::evaluate::EvalSet;
use crate::identify::{Identifiability, Verdict};
use crate::model::{DhModel, ModelError, urdf::UrdfSource};
use crate::problem::Problem;
use crate::solver::{Solution, lm, robust};
use nalgebra::Vector3;
use std::path::PathBuf;

/// Errors of a run; each names the file and key or element at fault.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Config problem.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Robot model problem.
    #[error(transparent)]
    Model(Box<ModelError>),
    /// Data problem.
    #[error(transparent)]
    Data(Box<crate::data::csv::DataError>),
    /// MCAP import problem.
    #[error(transparent)]
    Mcap(Box<crate::data::mcap::McapError>),
    /// The output directory (or its `.failed` sibling) cannot be replaced as a whole
    /// ([`Run::check`]).
    #[error(transparent)]
    Output(#[from] crate::outset::PublishError),
    /// Anything else, with its context in the message.
    #[error("{0}")]
    Other(String),
}

impl From<ModelError> for RunError {
    fn from(e: ModelError) -> Self {
        RunError::Model(Box::new(e))
    }
}

impl From<crate::data::csv::DataError> for RunError {
    fn from(e: crate::data::csv::DataError) -> Self {
        RunError::Data(Box::new(e))
    }
}

impl From<crate::data::mcap::McapError> for RunError {
    fn from(e: crate::data::mcap::McapError) -> Self {
        RunError::Mcap(Box::new(e))
    }
}

/// Where the robot came from (for export).
#[derive(Debug, Clone)]
pub enum RobotSource {
    /// A DH table.
    Dh(DhModel),
    /// A URDF.
    Urdf(Box<UrdfSource>),
}

/// How the TCP start was obtained.
#[derive(Debug, Clone, PartialEq)]
pub enum ToolStart {
    /// Given in the config or the model file.
    Given(Vector3<f64>),
    /// Pivot calibration (eqs. 12-16) with the per-series estimates.
    Pivot {
        /// Mean TCP.
        tcp: Vector3<f64>,
        /// Per series (TCP, fixed point).
        series: Vec<(Vector3<f64>, Vector3<f64>)>,
    },
}

/// A prepared run (everything before the solve).
pub struct Run {
    /// The config.
    pub config: Config,
    /// Robot source.
    pub robot: RobotSource,
    /// The problem.
    pub problem: Problem,
    /// The identifiability analysis.
    pub ident: Identifiability,
    /// TCP start.
    pub tool_start: ToolStart,
    /// Warnings collected while loading.
    pub warnings: Vec<String>,
    /// Solver method (`lm` or `trust-region`).
    pub method: String,
    /// LM settings (the trust region shares `delta`, `x_tol`, `max_iterations`).
    pub lm: lm::Settings,
    /// Robust loss (`solver.loss`, `solver.loss_scale`), if any.
    pub loss: Option<robust::Loss>,
    /// Origin (file and line, or dwell) of every data row, per measurement.
    pub origins: Vec<kincal_plugin_sdk::Origins>,
    /// Output directory (resolved).
    pub out_dir: PathBuf,
    /// Held-out evaluation sets.
    pub evaluate: Vec<EvalSet>,
    /// Held-out sets of other measurement types (`evaluate:` entries with `type:`), predicted
    /// with the fitted parameters of a measurement of the run.
    pub held_out: Vec<crate::evaluate::HeldOut>,
    /// Weak-parameter analysis settings (`identifiability.weak`, `weak_tolerance`).
    pub weak: crate::weak::Settings,
    /// Expected pointing noise (m; `identifiability.noise`).
    pub noise: f64,
    /// Each measurement's configured `noise:` (m, see [`crate::noise`]), per instance.
    pub measurement_noise: Vec<Option<f64>>,
    /// `identifiability.prior_scale: auto`: the parameters with the tolerance prior and its
    /// sigma at scale 1; the solve scales them by the evidence of the data.
    pub auto_prior: Vec<(usize, f64)>,
    /// End of the last dwell of the run's MCAP data (ns since the epoch): the time of
    /// `result.mcap`'s messages, so the scene lines up with the source recording.
    pub source_time_ns: Option<u64>,
    /// The `model: auto` selection that chose this run's model ([`crate::select`]), if any.
    pub selection: Option<crate::choice::Selection>,
}

impl Run {
    /// Where the outputs of a run that must not be used go: the sibling `<out>.failed` of
    /// [`Run::out_dir`] (the last good set stays untouched).
    pub fn failed_dir(&self) -> PathBuf {
        crate::outset::failed_dir(&self.out_dir)
    }
}

/// The outcome of a solve.
pub struct Outcome {
    /// Solver result (over the free parameters).
    pub solution: Solution,
    /// Full parameter vector at the start.
    pub x0: Vec<f64>,
    /// Full parameter vector at the estimate.
    pub x: Vec<f64>,
    /// Standard deviation per parameter (NaN where not estimated).
    pub std: Vec<f64>,
    /// Most correlated estimated pairs (i, j, correlation), strongest first.
    pub correlations: Vec<(usize, usize, f64)>,
    /// Condition number of the column-scaled Jacobian at the estimate.
    pub condition: f64,
    /// Residual points the robust loss down-weighted below 1/2 (empty without a robust loss).
    pub outliers: Vec<crate::outliers::Outlier>,
    /// Final verdict per parameter: the structural ones of [`Run::ident`] plus `weak`.
    pub verdicts: Vec<Verdict>,
    /// Indices of the parameters the final solve estimated (`solution.x` is over these): the
    /// structurally identifiable ones of [`Run::ident`] less the weak ones held.
    pub free: Vec<usize>,
    /// The weak parameters found (held or estimated according to the policy).
    pub weak: Vec<crate::weak::WeakParam>,
    /// Prior rows in the final fit (user priors and `weak: prior`).
    pub priors: usize,
    /// Warnings and diagnostics of the solve (for the terminal and the reports).
    pub warnings: Vec<String>,
    /// Why this result must not be used as a calibration (see [`crate::diagnose`]), if so.
    pub refusal: Option<String>,
    /// The residual is far beyond the measurements' noise ([`crate::noise::PoorFit`]).
    pub poor_fit: Option<crate::noise::PoorFit>,
    /// Each measurement's noise where the config gives one to some measurement (the run is
    /// then weighted by them, see [`crate::noise`]); empty otherwise.
    pub noise: Vec<crate::noise::MeasurementNoise>,
    /// `identifiability.prior_scale: auto`: the scale the evidence chose.
    pub prior_scale: Option<f64>,
    /// The model-extension parameters whose values the data does not support as estimates
    /// (weak, at a bound, not identifiable or fixed), see [`crate::calibrate::extension_marks`].
    pub extension_marks: Vec<crate::extension::Mark>,
}
