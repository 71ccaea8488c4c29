//! The run config (`configs/*.yaml`, DESIGN.md): loaded with unknown keys refused, every
//! path resolved relative to the config file.

use crate::model::dh::Units;
use crate::params::Rule;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Errors of config loading; every message names the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Cannot read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// File.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not valid YAML or not the schema (serde names the key, line and column).
    #[error("{file}: {message}")]
    Invalid {
        /// File.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// A key of one block of `measurements:` is wrong (found when its plugin or model extension
    /// is created, or the extension attached), its place kept as data ([`BlockFault`]).
    #[error("{file}: {fault}")]
    Block {
        /// File.
        file: String,
        /// The block, its key and what is wrong.
        fault: BlockFault,
    },
}

/// What is wrong with one block of `measurements:`, its place as data:
/// `measurements[block].key: message`, or ``measurements[block] (`name`): message`` where no
/// single key is at fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlockFault {
    /// Index of the block in `measurements:`.
    pub block: usize,
    /// The block's `name`.
    pub name: String,
    /// The key of the block at fault (`payload`, `series_payload.p1`), if one is.
    pub key: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for BlockFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (block, message) = (self.block, &self.message);
        match &self.key {
            Some(k) => write!(f, "measurements[{block}].{k}: {message}"),
            None => write!(f, "measurements[{block}] (`{}`): {message}", self.name),
        }
    }
}

impl std::error::Error for BlockFault {}

impl BlockFault {
    /// A plugin's error on `measurements[block]` (named `name`): a config error with its key
    /// ([`PluginError::config_key`]) names that key of the block.
    ///
    /// [`PluginError::config_key`]: kincal_plugin_sdk::PluginError::config_key
    pub fn of_plugin(block: usize, name: &str, e: &kincal_plugin_sdk::PluginError) -> BlockFault {
        let (key, message) = match e.config_key() {
            Some((k, rest)) => (Some(k.to_string()), rest.to_string()),
            None => (None, e.to_string()),
        };
        BlockFault {
            block,
            name: name.into(),
            key,
            message,
        }
    }
}

/// A value of `robot.xacro_args` that is not a scalar (the key is shortened).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("robot.xacro_args.{key}: must be a string, number or boolean")]
pub struct XacroArgError {
    /// The argument's name.
    pub key: String,
}

/// `robot:`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// A DH table.
    #[serde(default)]
    pub dh: Option<PathBuf>,
    /// A URDF.
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    /// Base link (URDF).
    #[serde(default)]
    pub base: Option<String>,
    /// Tip link (URDF).
    #[serde(default)]
    pub tip: Option<String>,
    /// A Universal Robots kinematics file: applied to the joint origins of `urdf`, or alone
    /// the robot itself (`base_link_inertia -> tool0`).
    #[serde(default)]
    pub ur_kinematics: Option<PathBuf>,
    /// Take the URDF from the recording: the topic (`std_msgs/msg/String`, first message),
    /// e.g. `/robot_description`.
    #[serde(default)]
    pub from_bag: Option<String>,
    /// The recording of `from_bag` (an `.mcap`, `.db3` or bag directory); default: the first
    /// measurement's `file:` that is a recording.
    #[serde(default)]
    pub bag: Option<PathBuf>,
    /// Arguments of a xacro `urdf:` (`name:=value`), e.g. `{ur_type: ur10e, name: ur}`.
    #[serde(default)]
    pub xacro_args: Option<std::collections::BTreeMap<String, serde_yaml::Value>>,
}

impl RobotConfig {
    /// `xacro_args` as `(name, value)` text pairs (scalars only).
    pub fn xacro_arg_list(&self) -> Result<Vec<(String, String)>, XacroArgError> {
        let mut out = Vec::new();
        for (k, v) in self.xacro_args.iter().flatten() {
            let text = match v {
                serde_yaml::Value::String(s) => s.clone(),
                serde_yaml::Value::Bool(b) => b.to_string(),
                serde_yaml::Value::Number(n) => n.to_string(),
                _ => {
                    return Err(XacroArgError {
                        key: crate::input::shorten(k),
                    });
                }
            };
            out.push((k.clone(), text));
        }
        Ok(out)
    }
}

/// `units:` of the config's own numbers (tool xyz, bounds, rule values).
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct UnitsConfig {
    /// `m`, `cm` or `mm`.
    #[serde(default)]
    pub length: Option<String>,
    /// `rad` or `deg`.
    #[serde(default)]
    pub angle: Option<String>,
}

/// `tool:`.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct ToolConfig {
    /// TCP in the flange frame (config length units).
    #[serde(default)]
    pub xyz: Option<[f64; 3]>,
    /// `pivot` (eqs. 12-16) or `given`.
    #[serde(default)]
    pub init: Option<String>,
}

/// `identifiability:`.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct IdentifiabilityConfig {
    /// The length held for the scale gauge.
    #[serde(default)]
    pub scale_length: Option<String>,
    /// What to do with weak parameters: `hold` (default), `prior` or `estimate`.
    #[serde(default)]
    pub weak: Option<String>,
    /// Tolerance on the tool-point effect of a parameter's uncertainty (config length units;
    /// default 1 mm, `weak::DEFAULT_TOLERANCE`): parameters above it are `weak`.
    #[serde(default)]
    pub weak_tolerance: Option<f64>,
    /// Expected pointing noise: RMS distance of a recorded tool point from its fixed point
    /// (config length units; default 0.5 mm), for the fit-vs-noise test.
    #[serde(default)]
    pub noise: Option<f64>,
    /// Default priors: `tolerance` (manufacturing tolerances of the joint origins; default of
    /// the `full` model) or `none` (default of the `dh` model).
    #[serde(default)]
    pub priors: Option<String>,
    /// Multiplier of the default tolerance model's sigmas (default 1; 0 turns it off), or
    /// `auto`: chosen by the evidence of the data (type-II maximum likelihood).
    #[serde(default)]
    pub prior_scale: Option<PriorScale>,
}

/// `identifiability.prior_scale`: a number, or `auto`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum PriorScale {
    /// A multiplier.
    Value(f64),
    /// A word (`auto`).
    Word(String),
}

/// `solver:`.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct SolverConfig {
    /// `lm` (default) or `trust-region`.
    #[serde(default)]
    pub method: Option<String>,
    /// Iteration limit.
    #[serde(default)]
    pub max_iterations: Option<usize>,
    /// Stop when an accepted step changes J by less (m^2).
    #[serde(default)]
    pub delta: Option<f64>,
    /// Initial damping.
    #[serde(default)]
    pub mu: Option<f64>,
    /// Damping factor.
    #[serde(default)]
    pub eta: Option<f64>,
    /// Relative step tolerance.
    #[serde(default)]
    pub x_tol: Option<f64>,
    /// Robust loss: `huber` or `cauchy` (default: none, plain least squares).
    #[serde(default)]
    pub loss: Option<String>,
    /// Scale of the robust loss (config length units): residual points longer than this are
    /// down-weighted; points whose weight falls below 1/2 are reported as outliers.
    /// Required with `loss`.
    #[serde(default)]
    pub loss_scale: Option<f64>,
}

/// `output:`.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Output directory.
    #[serde(default)]
    pub dir: Option<PathBuf>,
    /// Also write `result.mcap` (Foxglove scene of nominal and calibrated tool points).
    #[serde(default)]
    pub mcap: bool,
    /// `ur_kinematics.yaml` (Universal Robots' kinematics file of the calibrated robot):
    /// `true` requires it (a UR description), `false` never; unset: written whenever the robot
    /// is a UR description.
    #[serde(default)]
    pub ur_kinematics: Option<bool>,
}

/// `selection:`: what the `model: auto` candidates may use (DESIGN.md "Error model per run").
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct SelectionConfig {
    /// Link masses for the `elastostatic` candidates (a file as the extension's `link_masses`),
    /// on a robot whose description has no `<inertial>`s.
    #[serde(default)]
    pub link_masses: Option<PathBuf>,
    /// Payload (kg) of every row without a `payload` column, for the `elastostatic` candidates.
    #[serde(default)]
    pub payload: Option<f64>,
    /// Payload (kg) per series (`{series: kg}`, as the extension's `series_payload`), for the
    /// `elastostatic` candidates.
    #[serde(default)]
    pub series_payload: Option<serde_yaml::Mapping>,
    /// Relative tie tolerance of the held-out errors (default 0.01): the simplest candidate
    /// within it of the best wins.
    #[serde(default)]
    pub tie: Option<f64>,
    /// Most folds of a split (default 5): more groups are dealt into this many interleaved folds.
    #[serde(default)]
    pub folds: Option<usize>,
    /// Candidate extensions to try (default: every one the data supports): any of
    /// `elastostatic`, `lost_motion`, `joint-harmonics`; `[]` tries none.
    #[serde(default)]
    pub extensions: Option<Vec<String>>,
    /// Largest joint compliance of the `elastostatic` candidates (rad/(N*m), default
    /// [`crate::select::COMPLIANCE_MAX`]): their bound and, over
    /// [`crate::select::BOUND_SIGMAS`], their prior's sigma.
    #[serde(default)]
    pub compliance_max: Option<f64>,
    /// Largest lost motion of the lost-motion candidates (config angle unit, default
    /// [`crate::select::LOST_MOTION_MAX`] rad), as `compliance_max`.
    #[serde(default)]
    pub lost_motion_max: Option<f64>,
    /// Largest amplitude of the `joint-harmonics` candidate (config angle unit, default
    /// [`crate::select::HARMONICS_MAX`] rad): over [`crate::select::BOUND_SIGMAS`], its
    /// prior's sigma (no bound).
    #[serde(default)]
    pub harmonics_max: Option<f64>,
}

/// The whole run config.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// Robot model.
    pub robot: RobotConfig,
    /// `dh`, `full` or `auto` (default: chosen by held-out validation, [`crate::select`]).
    #[serde(default)]
    pub model: Option<String>,
    /// Settings of the `model: auto` selection.
    #[serde(default)]
    pub selection: Option<SelectionConfig>,
    /// Units of the config's numbers.
    #[serde(default)]
    pub units: Option<UnitsConfig>,
    /// TCP.
    #[serde(default)]
    pub tool: Option<ToolConfig>,
    /// Parameter rules, in order.
    #[serde(default)]
    pub parameters: Vec<Rule>,
    /// Identifiability options.
    #[serde(default)]
    pub identifiability: Option<IdentifiabilityConfig>,
    /// Readings beyond the model's joint limits: `warn` (default; used as recorded) or
    /// `error` (refused, naming the file and line).
    #[serde(default)]
    pub joint_limits: Option<String>,
    /// Measurement blocks (host keys + plugin keys; checked later against the plugin).
    pub measurements: Vec<serde_yaml::Mapping>,
    /// Solver.
    #[serde(default)]
    pub solver: Option<SolverConfig>,
    /// Output.
    #[serde(default)]
    pub output: Option<OutputConfig>,
    /// Dynamic plugin libraries.
    #[serde(default)]
    pub plugins: Vec<PathBuf>,
    /// Held-out fixed-point data to evaluate the nominal and calibrated models on (not used in
    /// the fit): blocks with `name`, `file` or `series`, unit keys, and optional `length` (a
    /// known distance between the means of its two series, m).
    #[serde(default)]
    pub evaluate: Vec<serde_yaml::Mapping>,
}

/// A loaded config with resolved paths.
#[derive(Debug, Clone)]
pub struct Config {
    /// The config file.
    pub file: PathBuf,
    /// Its directory (paths are relative to it).
    pub dir: PathBuf,
    /// The parsed content.
    pub raw: RawConfig,
    /// Units of the config's numbers.
    pub units: Units,
    /// Draw no progress on stderr while loading and publishing (`--quiet`; default `false`:
    /// progress when stderr is a terminal, [`crate::progress_enabled`]).
    pub quiet: bool,
    /// A cross-validation fold over the rows of one measurement ([`crate::evaluate::RowFold`]:
    /// set by `cross-validate`, never read from the file; `None` for a run as configured).
    pub fold: Option<crate::evaluate::RowFold>,
    /// Data tables in memory (CSV text) by the name a measurement's `file:` gives them, read
    /// instead of a file of that name ([`Tables`]; empty for a config from a file).
    pub tables: Tables,
}

/// CSV texts in memory, by name: what a measurement block's `file: NAME` reads when `NAME`
/// is here (the Python package passes numpy arrays and DataFrames so, through the same CSV
/// reader as a file: the same numbers and messages, the name in place of the file's).
#[derive(Clone, Default)]
pub struct Tables(pub std::collections::BTreeMap<String, std::sync::Arc<Vec<u8>>>);

impl std::fmt::Debug for Tables {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.0.keys()).finish()
    }
}

impl Config {
    /// Load and validate the schema.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(
            |source| ConfigError::Io {
                file: file.clone(),
                source,
            },
        )?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let dir = if dir.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            dir
        };
        Config::parse(&text, path, &dir)
    }

    /// [`Config::load`] of YAML text already in memory: `file` names it in messages (and in
    /// the report), relative paths in it are relative to `dir` (the Python package's config
    /// dicts, rendered as YAML).
    pub fn parse(text: &str, file: &Path, dir: &Path) -> Result<Config, ConfigError> {
        let label = file.display().to_string();
        let raw: RawConfig =
            crate::input::from_yaml_str(text).map_err(|e| ConfigError::Invalid {
                file: label.clone(),
                message: e.to_string(),
            })?;
        let u = raw.units.clone().unwrap_or_default();
        let units = Units::parse(u.length.as_deref(), u.angle.as_deref()).map_err(|m| {
            ConfigError::Invalid {
                file: label.clone(),
                message: m.to_string(),
            }
        })?;
        let cfg = Config {
            file: file.to_path_buf(),
            dir: dir.to_path_buf(),
            raw,
            units,
            quiet: false,
            fold: None,
            tables: Tables::default(),
        };
        cfg.check_robot()?;
        if let Some(s) = &cfg.raw.solver
            && s.max_iterations == Some(0)
        {
            return Err(cfg.invalid(
                "solver.max_iterations: must be at least 1 (0 would stop at the start values: no calibration)",
            ));
        }
        if let Some(j) = cfg.raw.joint_limits.as_deref()
            && j != "warn"
            && j != "error"
        {
            return Err(cfg.invalid(format!("joint_limits: unknown `{j}` (use warn or error)")));
        }
        Ok(cfg)
    }

    fn check_robot(&self) -> Result<(), ConfigError> {
        let r = &self.raw.robot;
        if r.xacro_args.is_some() && r.urdf.is_none() {
            return Err(
                self.invalid("robot.xacro_args: goes with a xacro `urdf: <file>.urdf.xacro`")
            );
        }
        if r.bag.is_some() && r.from_bag.is_none() {
            return Err(self.invalid(
                "robot.bag: goes with `from_bag: <topic>` (the URDF topic of that recording)",
            ));
        }
        match (&r.dh, &r.urdf, &r.from_bag) {
            (Some(_), Some(_), _) => {
                Err(self.invalid("robot: give either `dh` or `urdf`, not both"))
            }
            (_, Some(_), Some(_)) | (Some(_), _, Some(_)) => Err(self.invalid(
                "robot.from_bag: takes the URDF from the recording: give it instead of `dh`/`urdf`, not with them",
            )),
            (None, None, None) if r.ur_kinematics.is_none() => Err(self.invalid(
                "robot: needs `dh: <file>`, `urdf: <file>`, `from_bag: <topic>` or `ur_kinematics: <file>`",
            )),
            (Some(_), None, None) if r.base.is_some() || r.tip.is_some() => Err(
                self.invalid("robot.base/robot.tip: only for `urdf` (or `from_bag`) robots"),
            ),
            _ => Ok(()),
        }
    }

    /// Whether it asks for the model selection (`crate::select`): `model: auto`, or no
    /// `model:`.
    pub fn is_auto(&self) -> bool {
        matches!(self.raw.model.as_deref(), None | Some("auto"))
    }

    /// What a command that does not select (`check`, `cross-validate`) fits for a config that
    /// asks for `auto` ([`Config::is_auto`]): a warning naming the stated default it fits
    /// instead (`dh` for a DH table, `full` otherwise). `None` when the config names its model.
    pub fn unselected_note(&self, command: &str) -> Option<String> {
        let default = if self.raw.robot.dh.is_some() {
            "dh"
        } else {
            "full"
        };
        self.is_auto().then(|| {
            format!(
                "{}: the model is `auto` (no `model:`, or `model: auto`), chosen by `kincal \
                 calibrate` (which prints its candidates' held-out errors); `{command}` fits the \
                 stated default `{default}` throughout: name the model (`model: dh` or `full`) \
                 to {command} another",
                self.file.display()
            )
        })
    }

    /// An error naming this config file.
    pub fn invalid(&self, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.display().to_string(),
            message: message.into(),
        }
    }

    /// A [`ConfigError::Block`] of this config.
    pub fn invalid_block(&self, fault: BlockFault) -> ConfigError {
        ConfigError::Block {
            file: self.file.display().to_string(),
            fault,
        }
    }

    /// A path relative to the config's directory, normalised (`configs/../out` -> `out`,
    /// [`crate::io::normalize_path`]).
    pub fn resolve(&self, p: &Path) -> PathBuf {
        crate::io::normalize_path(&if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        })
    }
}
