//! Cross-validation (`kincal cross-validate`): refit a run leaving each group of data out, score
//! the left-out group with the fixed-point figures of merit (consistency of each series about
//! its mean, and the error of a known distance), optionally for several settings of a sweep.
//!
//! Groups:
//! - `measurement` (default): each probe-point measurement (one placement of the fixed points)
//!   in turn, together with the `distance` measurements that refer to it;
//! - `series`: each probe series in turn (a measurement with one series left is dropped whole);
//! - `folds=K`: the probe-point measurements in K interleaved folds;
//! - for tracker / pose measurements (any data block of another type than probe-point):
//!   `pose` (or `pose=K`, default 5): K interleaved folds of the robot poses of each such
//!   measurement (the rows of one pose stay together: the `pose` label, else runs of
//!   consecutive rows with identical joint vectors); `group`: each `group` left out in turn;
//!   `series` (when the run has no probe-point data): each series left out in turn. Each fold
//!   refits on the rest and predicts the left-out rows with the refit robot and the refit
//!   parameters of their measurement (measuring frame, offsets; [`crate::evaluate::HeldOut`]),
//!   scored by the RMS size of a predicted residual point. Fewer than 2 folds is an error.
//!
//! Sweeps change one setting of the config: `prior.scale=a,b,c` (multiplier of the default
//! tolerance prior of the `full` model, 0 = none; `prior.sigma` is the same key),
//! `weak_tolerance=a,b,c` (config length units). The best setting is the one with the smallest
//! geometric mean of the left-out consistency (of the left-out RMS for row folds).

use crate::calibrate::{self, EvalMetrics, RunError};
use crate::config::{Config, IdentifiabilityConfig};
use crate::evaluate::{FoldBy, RowFold};
use serde::Serialize;

/// How the data is split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// One probe-point measurement (and its distances) out at a time.
    Measurement,
    /// One probe series out at a time.
    Series,
    /// K interleaved folds of probe-point measurements.
    Folds(usize),
    /// K interleaved folds of the robot poses of each tracker / pose measurement (the rows of
    /// one pose together: the `pose` label, else runs of identical joint vectors).
    Pose(usize),
    /// Each `group` of each tracker / pose measurement left out in turn.
    Group,
    /// K interleaved folds of the images of each camera measurement (the corners of one
    /// image together).
    Image(usize),
}

/// Folds of `--by pose` without `=K`.
pub const POSE_FOLDS: usize = 5;

/// A `--by` or `--sweep` value that cannot be read; the message names the option.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptionError {
    /// `--by` is none of its forms.
    #[error(
        "--by: `{0}` is not measurement, series, folds=K, pose, pose=K, group, image or image=K (K >= 2)"
    )]
    By(String),
    /// `--sweep` is not `KEY=a,b,c`.
    #[error("--sweep: `{0}` is not KEY=a,b,c")]
    SweepForm(String),
    /// `--sweep` names an unknown key.
    #[error("--sweep: unknown key `{0}` (use prior.scale or weak_tolerance)")]
    SweepKey(String),
    /// A `--sweep` value is not a number >= 0.
    #[error("--sweep {key}: `{value}` is not a number >= 0")]
    SweepValue {
        /// The key swept.
        key: String,
        /// The value as given.
        value: String,
    },
    /// `--sweep` gives no values.
    #[error("--sweep {0}: no values")]
    SweepEmpty(String),
}

impl std::str::FromStr for Split {
    type Err = OptionError;
    fn from_str(s: &str) -> Result<Split, OptionError> {
        match s {
            "measurement" => Ok(Split::Measurement),
            "series" => Ok(Split::Series),
            "pose" => Ok(Split::Pose(POSE_FOLDS)),
            "group" => Ok(Split::Group),
            "image" => Ok(Split::Image(POSE_FOLDS)),
            _ => {
                let k = |p: &str| match s.strip_prefix(p).map(str::parse::<usize>) {
                    Some(Ok(k)) if k >= 2 => Some(k),
                    _ => None,
                };
                match (k("folds="), k("pose="), k("image=")) {
                    (Some(k), _, _) => Ok(Split::Folds(k)),
                    (_, Some(k), _) => Ok(Split::Pose(k)),
                    (_, _, Some(k)) => Ok(Split::Image(k)),
                    _ => Err(OptionError::By(s.to_string())),
                }
            }
        }
    }
}

/// A sweep: a config key and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// `prior.scale` or `weak_tolerance`.
    pub key: String,
    /// Values to try.
    pub values: Vec<f64>,
}

impl std::str::FromStr for Sweep {
    type Err = OptionError;
    fn from_str(s: &str) -> Result<Sweep, OptionError> {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| OptionError::SweepForm(s.to_string()))?;
        let key = match k {
            "prior.scale" | "prior.sigma" => "prior.scale",
            "weak_tolerance" => "weak_tolerance",
            other => {
                return Err(OptionError::SweepKey(other.to_string()));
            }
        };
        let values = v
            .split(',')
            .map(|x| {
                x.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v >= 0.0)
                    .ok_or_else(|| OptionError::SweepValue {
                        key: key.to_string(),
                        value: x.to_string(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        if values.is_empty() {
            return Err(OptionError::SweepEmpty(key.to_string()));
        }
        Ok(Sweep {
            key: key.into(),
            values,
        })
    }
}

/// The score of one left-out group.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Fold {
    /// What was left out.
    pub left_out: String,
    /// Figures of merit of the start model on it.
    pub nominal: EvalMetrics,
    /// Figures of merit of the refit on it.
    pub calibrated: EvalMetrics,
    /// Status of the refit.
    pub status: String,
    /// For a fold of held-out rows of a tracker / pose measurement: their figures (the
    /// `consistency` and `rms` of `nominal` / `calibrated` are then the RMS size of a
    /// predicted residual point, m).
    pub held_out: Option<crate::evaluate::HeldOutFit>,
}

/// All folds of one setting.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Setting {
    /// `key=value`, or `config` for the config as written.
    pub setting: String,
    /// The value (NaN for the config as written).
    pub value: f64,
    /// Per left-out group.
    pub folds: Vec<Fold>,
    /// Geometric mean of the left-out consistency (m).
    pub consistency_gmean: f64,
    /// Largest left-out distance error (m), where distances are known.
    pub distance_error_max: Option<f64>,
}

/// The result of a cross-validation.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CrossValidation {
    /// Config file.
    pub config: String,
    /// `measurement`, `series` or `folds=K`.
    pub by: String,
    /// Every setting tried.
    pub settings: Vec<Setting>,
    /// Index of the best setting (smallest consistency geometric mean).
    pub best: usize,
    /// What the caller should know (a config without a model: the model the folds fit).
    pub warnings: Vec<String>,
}

fn invalid(cfg: &Config, m: impl Into<String>) -> RunError {
    RunError::Config(cfg.invalid(m))
}

/// What the scores of a [`CrossValidation`] are: the left-out consistency of probe-point data
/// (m), or the left-out RMS of a residual point of tracker / pose rows (m) or of camera
/// images (px, when every fold is one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScoreUnit {
    /// Left-out rows (tracker, pose, camera), not probe-point consistency.
    pub rows: bool,
    /// The scores are pixels.
    pub pixels: bool,
}

impl ScoreUnit {
    /// The factor from the stored score to its display unit ([`ScoreUnit::symbol`]).
    pub fn factor(self) -> f64 {
        crate::evaluate::display_symbol(self.stored()).0
    }

    /// The display unit: `px` or `mm` ([`crate::evaluate::display_symbol`] of the stored unit).
    pub fn symbol(self) -> &'static str {
        crate::evaluate::display_symbol(self.stored()).1
    }

    /// The stored unit: `px` or `m`.
    pub fn stored(self) -> &'static str {
        if self.pixels { "px" } else { "m" }
    }

    /// What a score is: `left-out RMS` or `consistency`.
    pub fn what(self) -> &'static str {
        if self.rows {
            "left-out RMS"
        } else {
            "consistency"
        }
    }
}

impl CrossValidation {
    /// The unit of its scores ([`ScoreUnit`]).
    pub fn score_unit(&self) -> ScoreUnit {
        let mut folds = self.settings.iter().flat_map(|st| &st.folds);
        let rows = folds.clone().all(|f| f.held_out.is_some());
        let pixels = rows
            && folds.all(|f| {
                (f.held_out.as_ref())
                    .and_then(|h| h.total.first())
                    .is_some_and(|g| g.unit == "px")
            });
        ScoreUnit { rows, pixels }
    }
}

/// The `--by` choices, for messages.
const CHOICES: &str = "--by measurement (each probe-point measurement left out in turn; needs \
                       >= 2), --by series (each series of a `series:` list; needs >= 2 series) \
                       or --by folds=K (K interleaved groups of measurements, 2 <= K <= their \
                       number); for tracker / pose data --by pose (or pose=K: K interleaved \
                       folds of the robot poses), --by group (each `group` left out) or --by \
                       series (each series left out); for camera data --by image (or image=K: \
                       K interleaved folds of the images), each needing at least 2";

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Split::Measurement => write!(f, "measurement"),
            Split::Series => write!(f, "series"),
            Split::Folds(k) => write!(f, "folds={k}"),
            Split::Pose(k) if *k == POSE_FOLDS => write!(f, "pose"),
            Split::Pose(k) => write!(f, "pose={k}"),
            Split::Group => write!(f, "group"),
            Split::Image(k) if *k == POSE_FOLDS => write!(f, "image"),
            Split::Image(k) => write!(f, "image={k}"),
        }
    }
}

/// The evaluate blocks of a probe-point measurement block (`file` or `series`), with the length
/// of a distance measurement between its series, if any.
pub(crate) fn as_evaluate(
    block: &serde_yaml::Mapping,
    series_only: Option<&str>,
    length: Option<f64>,
) -> serde_yaml::Mapping {
    let mut e = serde_yaml::Mapping::new();
    for k in [
        "name",
        "file",
        "series",
        "angle_unit",
        "length_unit",
        "skip_invalid",
    ] {
        if let Some(v) = block.get(k) {
            e.insert(k.into(), v.clone());
        }
    }
    if let (Some(name), Some(serde_yaml::Value::Sequence(list))) =
        (series_only, block.get("series"))
    {
        let kept: Vec<serde_yaml::Value> = list
            .iter()
            .filter(|s| s.get("name").and_then(|v| v.as_str()) == Some(name))
            .cloned()
            .collect();
        e.insert("series".into(), serde_yaml::Value::Sequence(kept));
    }
    if let Some(l) = length {
        e.insert("length".into(), l.into());
    }
    e
}

fn block_name(b: &serde_yaml::Mapping) -> String {
    b.get("name")
        .and_then(|v| v.as_str())
        .unwrap_or_default()
        .to_string()
}

pub(crate) fn is_probe(b: &serde_yaml::Mapping) -> bool {
    b.get("type")
        .and_then(|v| v.as_str())
        .unwrap_or("probe-point")
        == "probe-point"
        && b.get("between").is_none()
}

/// The measurement names a `distance` block refers to (`between: [m/s, m/s]`).
fn refers_to(b: &serde_yaml::Mapping) -> Vec<String> {
    b.get("between")
        .and_then(|v| v.as_sequence())
        .map(|l| {
            l.iter()
                .filter_map(|v| v.as_str())
                .map(|s| s.split('/').next().unwrap_or(s).to_string())
                .collect()
        })
        .unwrap_or_default()
}

/// The known length of a distance block between series of `meas`, if any (m).
fn length_of(blocks: &[serde_yaml::Mapping], meas: &str) -> Option<f64> {
    blocks
        .iter()
        .filter(|b| refers_to(b).iter().all(|m| m == meas) && !refers_to(b).is_empty())
        .find_map(|b| b.get("length").and_then(|v| v.as_f64()))
}

/// The folds of a config: (label, training blocks, left-out evaluate blocks, the rows a fold
/// holds out of a tracker / pose measurement).
type Plan = Vec<(
    String,
    Vec<serde_yaml::Mapping>,
    Vec<serde_yaml::Mapping>,
    Option<RowFold>,
)>;

/// Whether block `b` has rows of its own that can be folded by pose, group or series: a data
/// block of a type other than probe-point (a tracker, a pose measurement...).
pub(crate) fn is_row_foldable(b: &serde_yaml::Mapping) -> bool {
    !is_probe(b)
        && b.get("between").is_none()
        && ["file", "series", "topic"]
            .iter()
            .any(|k| b.contains_key(*k))
}

/// The row folds of `--by pose|group|series` over every tracker / pose block of the config:
/// each block's units (poses, groups, series) in folds, the rest of the run kept.
fn row_plan(cfg: &Config, by: Split) -> Result<Plan, RunError> {
    let blocks = &cfg.raw.measurements;
    let what = match by {
        Split::Pose(_) => FoldBy::Pose,
        Split::Group => FoldBy::Group,
        Split::Image(_) => FoldBy::Image,
        _ => FoldBy::Series,
    };
    // images are a camera's: `--by image` folds the camera blocks and keeps the rest whole
    let camera = |b: &serde_yaml::Mapping| b.get("type").and_then(|v| v.as_str()) == Some("camera");
    let foldable: Vec<usize> = (0..blocks.len())
        .filter(|&i| is_row_foldable(&blocks[i]))
        .filter(|&i| what != FoldBy::Image || camera(&blocks[i]))
        .collect();
    if foldable.is_empty() {
        return Err(invalid(
            cfg,
            format!(
                "cross-validate --by {by}: the config has no tracker / pose measurement whose \
                 rows could be left out; use {CHOICES}"
            ),
        ));
    }
    let mut out = Vec::new();
    for i in foldable {
        let name = block_name(&blocks[i]);
        let Some(units) = calibrate::fold_unit_count(cfg, i, what)? else {
            let why = match what {
                FoldBy::Series => format!(
                    "(the config has {} probe-point measurements, none with series), and \
                     measurement `{name}` has no series labels (no `series` column or `series:` \
                     list)",
                    blocks.iter().filter(|b| is_probe(b)).count()
                ),
                FoldBy::Image => {
                    format!("(measurement `{name}` has no image labels: no `image` column)")
                }
                _ => format!(
                    "(measurement `{name}` has no {} labels: no `group` or `pose` column)",
                    what.as_str()
                ),
            };
            return Err(invalid(
                cfg,
                format!("cross-validate --by {by}: nothing to leave out {why}; use {CHOICES}"),
            ));
        };
        let folds = match by {
            Split::Pose(k) | Split::Image(k) => k.min(units),
            _ => units,
        };
        if folds < 2 {
            return Err(invalid(
                cfg,
                format!(
                    "cross-validate --by {by}: measurement `{name}` has {units} {}{}: leaving \
                     it out leaves nothing to fit, so there is no fold to score (needs at least \
                     2); use {CHOICES}",
                    what.as_str(),
                    if units == 1 { "" } else { "s" }
                ),
            ));
        }
        for fold in 0..folds {
            let mut e = blocks[i].clone();
            let label = format!("{name}/{} {}", what.as_str(), fold + 1);
            e.insert("name".into(), label.clone().into());
            e.insert("of".into(), name.clone().into());
            e.remove("noise");
            let row = RowFold {
                measurement: i,
                entry: 0,
                by: what,
                folds,
                fold,
                assign: None,
            };
            out.push((label, blocks.clone(), vec![e], Some(row)));
        }
    }
    Ok(out)
}

/// `--by series` on probe-point block `i` read from one `file:` with a `series` column: each
/// series of its rows left out in turn (a fold over the block's rows, [`RowFold`]), the
/// distances referring to the block dropped; `None` when its data has fewer than 2 series.
fn file_series_folds(
    cfg: &Config,
    blocks: &[serde_yaml::Mapping],
    i: usize,
) -> Result<Option<Plan>, RunError> {
    let b = &blocks[i];
    if !b.contains_key("file") {
        return Ok(None);
    }
    let units = calibrate::fold_unit_count(cfg, i, FoldBy::Series)?.unwrap_or(0);
    if units < 2 {
        return Ok(None);
    }
    let name = block_name(b);
    let train: Vec<serde_yaml::Mapping> = (blocks.iter())
        .filter(|o| !refers_to(o).contains(&name))
        .cloned()
        .collect();
    let Some(measurement) = train.iter().position(|o| o == b) else {
        return Ok(None);
    };
    let mut out = Vec::new();
    for fold in 0..units {
        let label = format!("{name}/series {}", fold + 1);
        let mut e = as_evaluate(b, None, None);
        e.insert("name".into(), label.clone().into());
        let row = RowFold {
            measurement,
            entry: 0,
            by: FoldBy::Series,
            folds: units,
            fold,
            assign: None,
        };
        out.push((label, train.clone(), vec![e], Some(row)));
    }
    Ok(Some(out))
}

fn plan(cfg: &Config, by: Split) -> Result<Plan, RunError> {
    let blocks = &cfg.raw.measurements;
    let rows_only = !blocks.iter().any(is_probe) && blocks.iter().any(is_row_foldable);
    if matches!(by, Split::Pose(_) | Split::Group | Split::Image(_))
        || (by == Split::Series && rows_only)
    {
        return row_plan(cfg, by);
    }
    let probes: Vec<usize> = (0..blocks.len())
        .filter(|&i| is_probe(&blocks[i]))
        .collect();
    let mut out = Vec::new();
    let drop_with = |left: &[String]| -> Vec<serde_yaml::Mapping> {
        blocks
            .iter()
            .filter(|b| {
                let n = block_name(b);
                !left.contains(&n) && !refers_to(b).iter().any(|m| left.contains(m))
            })
            .cloned()
            .collect()
    };
    match by {
        Split::Pose(_) | Split::Group | Split::Image(_) => return row_plan(cfg, by),
        Split::Measurement | Split::Folds(_) => {
            let k = match by {
                Split::Folds(k) => k,
                _ => probes.len(),
            };
            if probes.len() < 2 || k > probes.len() {
                return Err(invalid(
                    cfg,
                    format!(
                        "cross-validate --by {by}: needs at least {} probe-point measurements \
                         (the config has {}); use {CHOICES}",
                        k.max(2),
                        probes.len()
                    ),
                ));
            }
            for f in 0..k {
                let left: Vec<usize> = probes.iter().copied().skip(f).step_by(k).collect();
                let names: Vec<String> = left.iter().map(|&i| block_name(&blocks[i])).collect();
                let eval = left
                    .iter()
                    .zip(&names)
                    .map(|(&i, n)| as_evaluate(&blocks[i], None, length_of(blocks, n)))
                    .collect();
                out.push((names.join("+"), drop_with(&names), eval, None));
            }
        }
        Split::Series => {
            for &i in &probes {
                let b = &blocks[i];
                let name = block_name(b);
                let Some(list) = b.get("series").and_then(|v| v.as_sequence()) else {
                    if let Some(folds) = file_series_folds(cfg, blocks, i)? {
                        out.extend(folds);
                        continue;
                    }
                    return Err(invalid(
                        cfg,
                        format!(
                            "cross-validate --by series: measurement `{name}` has no `series:` \
                             list (series of one `file:` cannot be left out one by one); use \
                             {CHOICES}"
                        ),
                    ));
                };
                for s in list {
                    let sn = s.get("name").and_then(|v| v.as_str()).unwrap_or_default();
                    let mut train: Vec<serde_yaml::Mapping> = Vec::new();
                    for (j, o) in blocks.iter().enumerate() {
                        if j == i {
                            let rest: Vec<serde_yaml::Value> = list
                                .iter()
                                .filter(|x| x.get("name").and_then(|v| v.as_str()) != Some(sn))
                                .cloned()
                                .collect();
                            if !rest.is_empty() {
                                let mut m = o.clone();
                                m.insert("series".into(), serde_yaml::Value::Sequence(rest));
                                train.push(m);
                            }
                        } else if !refers_to(o).contains(&name) {
                            train.push(o.clone());
                        }
                    }
                    if !train.iter().any(is_probe) {
                        return Err(invalid(
                            cfg,
                            format!(
                                "cross-validate --by series: `{name}/{sn}` is the only probe \
                                 series: leaving it out leaves nothing to fit; needs at least 2 \
                                 series; use {CHOICES}"
                            ),
                        ));
                    }
                    let eval = vec![as_evaluate(b, Some(sn), None)];
                    out.push((format!("{name}/{sn}"), train, eval, None));
                }
            }
        }
    }
    if out.is_empty() {
        return Err(invalid(
            cfg,
            format!(
                "cross-validate --by {by}: nothing to leave out (the config has {} probe-point \
                 measurements{}); use {CHOICES}",
                probes.len(),
                if by == Split::Series {
                    ", none with series"
                } else {
                    ""
                }
            ),
        ));
    }
    Ok(out)
}

fn apply(cfg: &mut Config, key: &str, value: f64) {
    let id = cfg
        .raw
        .identifiability
        .get_or_insert_with(IdentifiabilityConfig::default);
    match key {
        "prior.scale" => {
            id.prior_scale = Some(crate::config::PriorScale::Value(value));
            if value > 0.0 && id.priors.is_none() {
                id.priors = Some("tolerance".into());
            }
        }
        _ => id.weak_tolerance = Some(value),
    }
}

/// Refit one fold (`fold` of the plan) of `cfg` and score its left-out data: the fixed-point
/// figures of its `evaluate:` sets, the predicted residual points of a held-out tracker / pose
/// measurement.
fn refit_fold(
    mut cfg: Config,
    fold: &(
        String,
        Vec<serde_yaml::Mapping>,
        Vec<serde_yaml::Mapping>,
        Option<RowFold>,
    ),
    by: Split,
) -> Result<Vec<Fold>, RunError> {
    let (left, train, eval, rows) = fold;
    cfg.raw.measurements = train.clone();
    cfg.raw.evaluate = eval.clone();
    cfg.fold = rows.clone();
    // a fold's error says which fold (and how the folds were made)
    let in_fold = |e: RunError| {
        RunError::Other(format!(
            "cross-validate --by {by}: the fold leaving out `{left}`: {e}"
        ))
    };
    let run = calibrate::prepare_config(cfg, None).map_err(in_fold)?;
    let sol = calibrate::solve(&run, |_| {}).map_err(in_fold)?;
    // The start model: nominal geometry with the run's TCP start (and the model extensions
    // at their nominal values; a measurement's own parameters at their closed-form start).
    let nominal: Vec<f64> = (run.problem.params.params.iter())
        .map(|p| p.nominal)
        .collect();
    // Held-out sets are scored with the model extensions applied, as the report does.
    let ext = run.problem.extensions.as_ref();
    let score = |x: &[f64], set: &calibrate::EvalSet| {
        crate::extension::evaluate_set(&run.problem.model, x, set, ext)
            .map_err(|e| RunError::Other(format!("cross-validation: {e}")))
    };
    let many = run.evaluate.len() + run.held_out.len() > 1;
    let status = sol.solution.status.as_str();
    let mut out = (run.evaluate.iter())
        .map(|set| {
            Ok(Fold {
                left_out: if many {
                    format!("{left}:{}", set.name)
                } else {
                    left.clone()
                },
                nominal: score(&nominal, set)?,
                calibrated: score(&sol.x, set)?,
                status: status.into(),
                held_out: None,
            })
        })
        .collect::<Result<Vec<Fold>, RunError>>()?;
    for h in &run.held_out {
        let fit = (h.fit(&run.problem.model, &nominal, &sol.x, ext))
            .map_err(|e| in_fold(RunError::Other(e.to_string())))?;
        // the figures of the metres (the points a tracker / pose measurement predicts)
        let m = (fit.total.iter())
            .find(|g| g.unit == "m")
            .or(fit.total.first());
        let metrics = |s: Option<crate::evaluate::PointStats>| EvalMetrics {
            consistency: s.map_or(f64::NAN, |s| s.rms),
            rms: s.map_or(f64::NAN, |s| s.rms),
            distance_error: None,
        };
        out.push(Fold {
            left_out: if many {
                format!("{left}:{}", h.name)
            } else {
                left.clone()
            },
            nominal: metrics(m.map(|g| g.nominal)),
            calibrated: metrics(m.map(|g| g.calibrated)),
            status: status.into(),
            held_out: Some(fit),
        });
    }
    Ok(out)
}

/// Run a cross-validation of `config`.
pub fn run(
    config: &std::path::Path,
    by: Split,
    sweep: Option<&Sweep>,
) -> Result<CrossValidation, RunError> {
    run_config(Config::load(config)?, by, sweep)
}

/// [`run`] on a loaded config (e.g. with [`Config::quiet`] set; every fold inherits it).
pub fn run_config(
    base: Config,
    by: Split,
    sweep: Option<&Sweep>,
) -> Result<CrossValidation, RunError> {
    let config = base.file.clone();
    let warnings = base.unselected_note("cross-validate").into_iter().collect();
    let folds = plan(&base, by)?;
    let settings: Vec<(String, f64)> = match sweep {
        None => vec![("config".into(), f64::NAN)],
        Some(s) => s
            .values
            .iter()
            .map(|&v| (format!("{}={v}", s.key), v))
            .collect(),
    };
    // Every (setting, fold) refit is independent: run them on every core (rayon), collected
    // in order, so the result does not depend on the thread count.
    use rayon::prelude::*;
    let jobs: Vec<(usize, usize)> = (0..settings.len())
        .flat_map(|s| (0..folds.len()).map(move |f| (s, f)))
        .collect();
    let results: Vec<Vec<Fold>> = jobs
        .par_iter()
        .map(|&(s, f)| {
            let mut cfg = base.clone();
            if let Some(sw) = sweep {
                apply(&mut cfg, &sw.key, settings[s].1);
            }
            refit_fold(cfg, &folds[f], by)
        })
        .collect::<Result<_, RunError>>()?;
    let mut results = results.into_iter();
    let mut out = Vec::new();
    for (label, value) in settings {
        let scored: Vec<Fold> = results.by_ref().take(folds.len()).flatten().collect();
        if scored.is_empty() {
            // a mean over nothing is no score (exp(0) = 1 m would read as one)
            return Err(RunError::Other(format!(
                "{}: cross-validate --by {by}: no left-out data was scored; use {CHOICES}",
                config.display()
            )));
        }
        let gmean = (scored
            .iter()
            .map(|f| f.calibrated.consistency.max(1e-300).ln())
            .sum::<f64>()
            / scored.len().max(1) as f64)
            .exp();
        let dmax = scored
            .iter()
            .filter_map(|f| f.calibrated.distance_error)
            .reduce(f64::max);
        out.push(Setting {
            setting: label,
            value,
            folds: scored,
            consistency_gmean: gmean,
            distance_error_max: dmax,
        });
    }
    let best = (0..out.len())
        .min_by(|&a, &b| {
            out[a]
                .consistency_gmean
                .total_cmp(&out[b].consistency_gmean)
        })
        .unwrap_or(0);
    Ok(CrossValidation {
        config: config.display().to_string(),
        by: by.to_string(),
        settings: out,
        best,
        warnings,
    })
}

/// The figures of a held-out fold: per unit, `RMS a -> b mm, max c -> d mm`.
fn held_out_figures(h: &crate::evaluate::HeldOutFit) -> String {
    let parts: Vec<String> = (h.total.iter())
        .map(|g| {
            let u = match g.unit.as_str() {
                "m" => kincal_plugin_sdk::Unit::Metre,
                "px" => kincal_plugin_sdk::Unit::Pixel,
                _ => kincal_plugin_sdk::Unit::Radian,
            };
            let (f, sym) = crate::evaluate::display_unit(u);
            format!(
                "{} points, RMS {:.4} -> {:.4} {sym}, max {:.4} -> {:.4} {sym}",
                g.calibrated.n,
                g.nominal.rms * f,
                g.calibrated.rms * f,
                g.nominal.max * f,
                g.calibrated.max * f
            )
        })
        .collect();
    parts.join("; ")
}

/// A plain-text table of a cross-validation (mm).
pub fn table(cv: &CrossValidation) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let unit = cv.score_unit();
    let rows = unit.rows;
    let _ = writeln!(
        s,
        "cross-validation by {} of {}: {}",
        cv.by,
        cv.config,
        if rows {
            "left-out rows predicted with the refit robot and measuring frame (RMS and max of a residual point, nominal -> calibrated)"
        } else {
            "left-out consistency (mean distance from the series mean) and distance error, mm"
        }
    );
    let (gf, gu) = (unit.factor(), unit.symbol());
    for (i, st) in cv.settings.iter().enumerate() {
        let _ = writeln!(
            s,
            "{} {}: geometric mean {} {:.4} {gu}, worst distance error {}",
            if i == cv.best { "*" } else { " " },
            st.setting,
            unit.what(),
            st.consistency_gmean * gf,
            st.distance_error_max
                .map(|d| format!("{:.4} mm", d * 1e3))
                .unwrap_or_else(|| "-".into())
        );
        for f in &st.folds {
            if let Some(h) = &f.held_out {
                let _ = writeln!(
                    s,
                    "    {:<28} {}  ({})",
                    f.left_out,
                    held_out_figures(h),
                    f.status
                );
                continue;
            }
            let _ = writeln!(
                s,
                "    {:<28} nominal {:>8.4} -> {:>8.4} mm{}  ({})",
                f.left_out,
                f.nominal.consistency * 1e3,
                f.calibrated.consistency * 1e3,
                match (f.nominal.distance_error, f.calibrated.distance_error) {
                    (Some(a), Some(b)) =>
                        format!(", distance error {:.4} -> {:.4} mm", a * 1e3, b * 1e3),
                    _ => String::new(),
                },
                f.status
            );
        }
    }
    if cv.settings.len() > 1 {
        let _ = writeln!(s, "best: {}", cv.settings[cv.best].setting);
    }
    s
}
