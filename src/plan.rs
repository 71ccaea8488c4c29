//! Experiment design (`kincal plan PLAN.yaml`): choose the probe orientations of a fixed-point
//! experiment and predict its accuracy before anyone touches the robot; and the same
//! predictions for recorded data (`kincal check`, [`check`]).
//!
//! Method:
//! 1. *Candidates*: per fixed point, tool axes sampled uniformly on the spherical cap of half
//!    angle `approach.cone` around `approach.axis` (and a uniform roll about the tool axis for
//!    6+ joint arms), each solved by [`crate::ik::solve`] on the nominal model from several
//!    seeds, keeping per orientation the solution nearest the point's reference pose (one IK
//!    branch), wrapped by multiples of 2 pi into the planning range ([`joint_ranges`]: the
//!    model's limits, else the nominal zero +- pi, or `joint_range:`) and checked by forward
//!    kinematics ([`FK_TOLERANCE`]); solutions outside the ranges or with a joint origin (or
//!    the flange) below `keep_out.z_min` are dropped (the first joint's origin is fixed to the
//!    base whatever the pose and is not checked).
//! 2. *Identifiable set*: [`crate::identify::analyse`] on the probe problem of all candidates
//!    and the `existing:` poses (gauges and scale held exactly as in `calibrate`).
//! 3. *Information matrix* of the probe criterion on the identifiable parameters: with the
//!    fixed points as nuisance parameters eliminated, `M = sum_points sum_j (J_j - mean J)^T
//!    (J_j - mean J)` (`J_j` the 3 x n tool-point Jacobian of pose `j`); with pointing noise of
//!    standard deviation `noise` per axis the estimate's covariance is `noise^2 M^-1`. The
//!    criterion calibrate minimises (eq. 8) weights a series of `m_s` poses by `m_s`, so with
//!    unequal series (existing poses) the covariance is the sandwich `noise^2 A^-1 B A^-1`,
//!    `A = sum m_s M_s`, `B = sum m_s^2 M_s`. Priors (the `full` model's default tolerances,
//!    as calibrate) add `1 / sigma^2`.
//! 4. *Selection*: D-optimal (maximise `log det M` on unit-scaled columns): greedy add-one
//!    (rank-3 updates, a tiny ridge until `M` is regular), then Fedorov exchange passes within
//!    each point until no swap improves `log det M`; the existing poses are fixed members.
//!    The chosen poses are ordered greedy nearest-neighbour per point (from home, then from the
//!    previous point's last pose), each wrapped nearest its predecessor; the largest joint step
//!    between consecutive poses of a point is reported.
//! 5. *Predictions* for the planned and for as many random orientations from the same cone
//!    (each with the existing poses): the parameters calibrate would find *weak* and hold
//!    ([`crate::weak::select`] on its normal matrix, noise and levers, tolerance
//!    `weak_tolerance`), per-parameter std of the others, the observability index
//!    `O1 = (prod sigma_i)^(1/n) / sqrt(poses)` of the centred Jacobian with angle columns
//!    multiplied by the arm's [`reach`] (so it depends on the poses only), and the predicted
//!    new-pose RMS: the expected RMS tool point error on 60 random joint vectors after the best
//!    rigid alignment (linearised: rigid motions projected out), `sqrt(trace(P J C J^T P) / 60)`.
//!    All on exactly the poses written. The same prediction with the TCP shifted by
//!    [`TCP_SHIFT`] along each flange axis (poses re-solved) says how much it rests on the
//!    TCP guess.
//!
//! The plan linearises at the given TCP. On a joint axis (e.g. `[0, 0, 150]` on the UR10e's
//! last axis) `wrist_2_joint.theta/.a` and `.d/.alpha` are equivalent pairs: the plan reports
//! one of each unidentifiable; calibrate, starting from a pivot TCP a hair off the axis, finds
//! all four identifiable and holds one of each pair as weak. Both give the same tool points.

use crate::accuracy::point_jacobian;
pub use crate::accuracy::{PREDICTED_POSES, new_pose_rms, predicted_accuracy};
use crate::config::{RobotConfig, UnitsConfig};
use crate::identify::{self, Verdict};
use crate::ik::{self, Target};
use crate::kinematics::KinematicModel;
use crate::model::dh::Units;
use crate::params::{ParamSet, Unit};
use crate::rng::Rng;
use nalgebra::{DMatrix, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Errors of planning; every message names the plan file and the key.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Cannot read the plan file.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// File.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Invalid plan, or a request that cannot be met.
    #[error("{file}: {message}")]
    Invalid {
        /// File.
        file: String,
        /// What is wrong (names the key).
        message: String,
    },
    /// The observability check ([`check`]) cannot be made for this run.
    #[error("observability: {0}")]
    Observability(String),
    /// A setting of the check that cannot be met (names the key or the series).
    #[error(transparent)]
    Problem(#[from] PlanProblem),
}

/// A setting of a plan that cannot be met, before the plan file is named (the message of
/// [`PlanError::Invalid`]): `joint_range.<joint>`, `points[k]`, `existing`, ...
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct PlanProblem {
    /// The key (or the point or series) the problem is about.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl PlanProblem {
    fn new(key: impl Into<String>, message: impl Into<String>) -> PlanProblem {
        PlanProblem {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Why the plot of a plan's stds ([`std_svg`]) cannot be drawn.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StdPlotError {
    /// No finite std to draw.
    #[error("plan std plot: no finite values")]
    NoValues,
    /// The drawing backend failed.
    #[error("{0}")]
    Drawing(String),
}

/// `tool:` of a plan.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlanTool {
    /// Approximate TCP in the flange frame (plan length units).
    pub xyz: [f64; 3],
}

/// `approach:`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Approach {
    /// Central tool-axis direction (base frame).
    pub axis: [f64; 3],
    /// Half angle of the cone of allowed tool axes (plan angle units).
    pub cone: f64,
}

/// `keep_out:`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct KeepOut {
    /// Every joint origin and the flange must stay above this height (plan length units).
    pub z_min: f64,
}

/// A plan file (`kincal plan PLAN.yaml`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlanSpec {
    /// Robot model, as in run configs.
    pub robot: RobotConfig,
    /// Error model to plan for (`dh` or `full`).
    #[serde(default)]
    pub model: Option<String>,
    /// Units of the plan's numbers.
    #[serde(default)]
    pub units: Option<UnitsConfig>,
    /// Approximate TCP.
    pub tool: PlanTool,
    /// Fixed points in the base frame.
    pub points: Vec<[f64; 3]>,
    /// Orientations per point.
    pub poses_per_point: usize,
    /// Allowed tool axes.
    pub approach: Approach,
    /// Expected pointing noise: standard deviation per axis of a recorded tool point about its
    /// fixed point (plan length units; as `pointing_noise` of `kincal simulate`).
    pub noise: f64,
    /// Optional keep-out plane.
    #[serde(default)]
    pub keep_out: Option<KeepOut>,
    /// Random seed (default 1).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Poses the user already has (CSV in the project's format, radians, relative to the plan
    /// file): the selection starts from them and adds `poses_per_point` per point.
    #[serde(default)]
    pub existing: Option<String>,
    /// Tool-point effect above which a parameter is weak, as `identifiability.weak_tolerance`
    /// of run configs (plan length units; default 1 mm).
    #[serde(default)]
    pub weak_tolerance: Option<f64>,
    /// Planning range `[lower, upper]` per joint name, or `all` for every revolute joint (plan
    /// angle units; length units for a prismatic joint): replaces the default range of a joint
    /// without limits ([`DEFAULT_CENTRE`] +- [`DEFAULT_HALF_RANGE`]) and narrows the model's
    /// limits where it is inside them (see [`joint_ranges`]).
    #[serde(default)]
    pub joint_range: Option<std::collections::BTreeMap<String, [f64; 2]>>,
    /// IK branches (arm configurations) per point the selection may use (default 4,
    /// [`DEFAULT_BRANCHES`]; 1: every pose of a point on the branch nearest home, small joint
    /// steps; more: better predicted accuracy at the price of reconfiguration moves between
    /// the branches' pose groups).
    #[serde(default)]
    pub ik_branches: Option<usize>,
}

/// A loaded plan file.
#[derive(Debug, Clone)]
pub struct PlanFile {
    /// The file (for messages).
    pub file: PathBuf,
    /// Directory the robot paths are relative to.
    pub dir: PathBuf,
    /// Content.
    pub spec: PlanSpec,
}

impl PlanFile {
    /// Read and parse (unknown keys refused, naming the key).
    pub fn load(path: &Path) -> Result<PlanFile, PlanError> {
        let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(
            |source| PlanError::Io {
                file: path.display().to_string(),
                source,
            },
        )?;
        Self::parse(&text, path)
    }

    /// Parse `text` as the plan file `path`.
    pub fn parse(text: &str, path: &Path) -> Result<PlanFile, PlanError> {
        let spec: PlanSpec =
            crate::input::from_yaml_str(text).map_err(|message| PlanError::Invalid {
                file: path.display().to_string(),
                message: message.to_string(),
            })?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        Ok(PlanFile {
            file: path.to_path_buf(),
            dir,
            spec,
        })
    }

    fn invalid(&self, message: impl Into<String>) -> PlanError {
        PlanError::Invalid {
            file: self.file.display().to_string(),
            message: message.into(),
        }
    }
}

/// Predictions for one set of poses.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// Predicted standard deviation per parameter (SI; NaN when not estimated, infinite when
    /// these poses cannot determine it).
    pub std: Vec<f64>,
    /// `log det` of the unit-scaled information matrix (`-inf` if singular).
    pub log_det: f64,
    /// Observability index O1 of the unit-scaled centred Jacobian.
    pub observability: f64,
    /// Predicted new-pose RMS (m) at the plan's noise (of the parameters `calibrate` would
    /// estimate: the weak ones held).
    pub new_pose_rms: f64,
    /// Parameters `calibrate` would find weak on these poses and hold (their `std` is the one
    /// they were found weak with).
    pub weak: Vec<crate::weak::WeakParam>,
}

/// The result of planning.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Nominal kinematic model.
    pub model: KinematicModel,
    /// Nominal parameters with the plan's TCP.
    pub nominal: Vec<f64>,
    /// Fixed points (m).
    pub points: Vec<Vector3<f64>>,
    /// Planned joint vectors per point (nominal-model targets, rad / m).
    pub series: Vec<Vec<Vec<f64>>>,
    /// The random baseline: the same count of random orientations from the cone.
    pub random_series: Vec<Vec<Vec<f64>>>,
    /// Poses the user already has per point (`existing:`; empty without), part of every
    /// prediction; `series` are the poses to add.
    pub existing: Vec<Vec<Vec<f64>>>,
    /// Predictions for the existing poses alone (with `existing:`).
    pub existing_design: Option<Design>,
    /// Weak tolerance (m): the tool-point effect above which `calibrate` holds a parameter.
    pub tolerance: f64,
    /// Candidates per point (after limits and keep-out).
    pub candidates: Vec<usize>,
    /// Identifiability verdict per parameter.
    pub verdicts: Vec<Verdict>,
    /// Estimated (structurally identifiable) parameters.
    pub free: Vec<usize>,
    /// Pointing noise (m, per axis).
    pub noise: f64,
    /// Predictions for the planned poses.
    pub planned: Design,
    /// Predictions for the random baseline.
    pub random: Design,
    /// Units of the plan file (for reports).
    pub units: Units,
    /// Planning range of every joint: every written joint value lies in it.
    pub ranges: Vec<JointRange>,
    /// The largest revolute joint step between consecutive written poses of one point.
    pub largest_step: Option<Step>,
    /// IK solutions refused by the forward-kinematics check ([`FK_TOLERANCE`]).
    pub fk_refused: usize,
    /// How the predicted new-pose RMS depends on the TCP guess.
    pub tcp: TcpSensitivity,
}

#[derive(Debug, Clone)]
struct Candidate {
    orient: usize,
    /// IK branch (index of the point's reference pose it was continued from).
    branch: usize,
    q: Vec<f64>,
    /// The tool pose `q` reaches (checked by forward kinematics).
    target: Target,
}

fn random_q(model: &KinematicModel, rng: &mut Rng) -> Vec<f64> {
    model
        .limits
        .iter()
        .map(|(lo, hi)| {
            let lo = lo.unwrap_or(-std::f64::consts::PI).max(-2.8);
            let hi = hi.unwrap_or(std::f64::consts::PI).min(2.8);
            rng.range(lo, hi)
        })
        .collect()
}

/// World positions of every joint origin and of the flange at `q` (nominal chain); the first
/// is the first joint's origin, fixed to the base.
pub fn joint_origins(model: &KinematicModel, q: &[f64]) -> Vec<Vector3<f64>> {
    let chain = &model.nominal_chain;
    let mut t = Isometry3::identity();
    let mut out = Vec::with_capacity(chain.joints.len() + 1);
    for (j, &v) in chain.joints.iter().zip(q) {
        t *= j.origin;
        out.push(t.translation.vector);
        let motion = match j.kind {
            crate::model::JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_scaled_axis(j.axis * v),
            ),
            crate::model::JointKind::Prismatic => {
                Isometry3::from_parts(Translation3::from(j.axis * v), UnitQuaternion::identity())
            }
        };
        t *= motion;
    }
    t *= chain.tip;
    out.push(t.translation.vector);
    out
}

/// Centre of the default planning range of a joint without limits (rad): the nominal zero,
/// the configuration the model's joint values are measured from.
pub const DEFAULT_CENTRE: f64 = 0.0;

/// Half width of the default planning range of a revolute joint without limits (rad): one
/// turn in all, so a planned value never asks for a multi-turn motion.
pub const DEFAULT_HALF_RANGE: f64 = std::f64::consts::PI;

/// Largest |value| a `joint_range:` bound may have: 10 turns (rad) for a revolute joint,
/// 100 m for a prismatic one (larger numbers cannot be meant).
const MAX_RANGE_VALUE: (f64, f64) = (20.0 * std::f64::consts::PI, 100.0);

/// Where a joint's planning range comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeSource {
    /// The model's `lower`/`upper`.
    Limits,
    /// The default [`DEFAULT_CENTRE`] +- [`DEFAULT_HALF_RANGE`]: the model gives no limits.
    Default,
    /// The plan's `joint_range:`.
    Config,
    /// The plan's `joint_range:`, narrowed to the model's limits.
    ConfigWithinLimits,
}

impl RangeSource {
    /// Short description for reports.
    pub fn describe(self) -> &'static str {
        match self {
            RangeSource::Limits => "model limits",
            RangeSource::Default => "default: nominal zero +- 180 deg (the model gives no limits)",
            RangeSource::Config => "joint_range",
            RangeSource::ConfigWithinLimits => "joint_range within the model limits",
        }
    }
}

/// The range every planned value of one joint lies in (rad, m for prismatic joints).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRange {
    /// Lower bound.
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
    /// Where it comes from.
    pub source: RangeSource,
}

/// The planning range of every joint: the model's limits; where a joint has none (DH tables
/// without `lower`/`upper`, URDF `continuous` joints), [`DEFAULT_CENTRE`] +-
/// [`DEFAULT_HALF_RANGE`]; `given` (the plan's `joint_range:`, `units` its units) replaces
/// the default and narrows the limits (`all` for every revolute joint, a joint's name for it;
/// the name wins). Errors name the key: unknown joints, non-finite values, `lower >= upper`,
/// values beyond 10 turns / 100 m, a range outside the limits, a prismatic joint without
/// limits or range.
pub fn joint_ranges(
    model: &KinematicModel,
    given: Option<&std::collections::BTreeMap<String, [f64; 2]>>,
    units: &Units,
) -> Result<Vec<JointRange>, PlanProblem> {
    use crate::model::JointKind;
    let n = model.dof();
    let mut cfg: Vec<Option<(f64, f64, String)>> = vec![None; n];
    if let Some(map) = given {
        if map.is_empty() {
            return Err(PlanProblem::new(
                "joint_range",
                "is empty: give `all: [lower, upper]` or `<joint name>: [lower, upper]`",
            ));
        }
        // `all` first, then the joints named (which win).
        let mut entries: Vec<(&String, &[f64; 2])> = map.iter().collect();
        entries.sort_by_key(|(k, _)| k.as_str() != "all");
        for (name, &[lo, hi]) in entries {
            let key = format!("joint_range.{name}");
            let targets: Vec<usize> = if name == "all" {
                (0..n)
                    .filter(|&j| model.joint_kinds[j] == JointKind::Revolute)
                    .collect()
            } else {
                match model.joint_names.iter().position(|j| j == name) {
                    Some(j) => vec![j],
                    None => {
                        return Err(PlanProblem::new(
                            key,
                            format!(
                                "no joint of that name (joints: {}; or `all`)",
                                model.joint_names.join(", ")
                            ),
                        ));
                    }
                }
            };
            let prismatic = name != "all" && model.joint_kinds[targets[0]] == JointKind::Prismatic;
            let (scale, unit, max) = if prismatic {
                (units.length, units.length_name, MAX_RANGE_VALUE.1)
            } else {
                (units.angle, units.angle_name, MAX_RANGE_VALUE.0)
            };
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(PlanProblem::new(
                    key,
                    format!("must be two finite numbers [lower, upper], got [{lo}, {hi}]"),
                ));
            }
            if lo >= hi {
                return Err(PlanProblem::new(
                    key,
                    format!("lower {lo} {unit} must be below upper {hi} {unit}"),
                ));
            }
            if lo.abs() * scale > max || hi.abs() * scale > max {
                return Err(PlanProblem::new(
                    key,
                    format!(
                        "[{lo}, {hi}] {unit} is beyond {} {unit}: not a joint range",
                        max / scale
                    ),
                ));
            }
            for j in targets {
                cfg[j] = Some((lo * scale, hi * scale, key.clone()));
            }
        }
    }
    (0..n)
        .map(|j| {
            let (mlo, mhi) = model.limits[j];
            let revolute = model.joint_kinds[j] == JointKind::Revolute;
            let name = &model.joint_names[j];
            match (&cfg[j], mlo, mhi) {
                (Some((lo, hi, key)), _, _) => {
                    let lower = mlo.map_or(*lo, |m| lo.max(m));
                    let upper = mhi.map_or(*hi, |m| hi.min(m));
                    if lower >= upper {
                        let (s, u) = if revolute {
                            (units.angle, units.angle_name)
                        } else {
                            (units.length, units.length_name)
                        };
                        let f = |v: Option<f64>| v.map_or("none".to_string(), |v| format!("{}", v / s));
                        return Err(PlanProblem::new(
                            key.clone(),
                            format!(
                                "[{}, {}] {u} does not overlap the limits of `{name}` [{}, {}] {u}",
                                lo / s,
                                hi / s,
                                f(mlo),
                                f(mhi)
                            ),
                        ));
                    }
                    let narrowed = mlo.is_some_and(|m| m > *lo) || mhi.is_some_and(|m| m < *hi);
                    let source = if narrowed {
                        RangeSource::ConfigWithinLimits
                    } else {
                        RangeSource::Config
                    };
                    Ok(JointRange {
                        lower,
                        upper,
                        source,
                    })
                }
                (None, Some(lower), Some(upper)) => Ok(JointRange {
                    lower,
                    upper,
                    source: RangeSource::Limits,
                }),
                (None, _, _) if !revolute => Err(PlanProblem::new(
                    format!("joint_range.{name}"),
                    format!(
                        "the prismatic joint `{name}` has no limits in the model: give `joint_range: {{{name}: [lower, upper]}}` ({})",
                        units.length_name
                    ),
                )),
                (None, lo, hi) => {
                    let lower = lo.unwrap_or(DEFAULT_CENTRE - DEFAULT_HALF_RANGE);
                    let upper = hi.unwrap_or(DEFAULT_CENTRE + DEFAULT_HALF_RANGE);
                    if lower >= upper {
                        return Err(PlanProblem::new(
                            format!("joint_range.{name}"),
                            format!(
                                "`{name}` has one limit only and the default range (nominal zero +- 180 deg) is on its other side: give `joint_range: {{{name}: [lower, upper]}}`"
                            ),
                        ));
                    }
                    Ok(JointRange {
                        lower,
                        upper,
                        source: RangeSource::Default,
                    })
                }
            }
        })
        .collect()
}

/// The limits [`ik::solve`] keeps: a revolute joint whose range spans a full turn is left
/// free (any solution wraps into the range, [`wrap_pose`]), the others are held in range.
fn ik_limits(model: &KinematicModel, ranges: &[JointRange]) -> Vec<(Option<f64>, Option<f64>)> {
    ranges
        .iter()
        .zip(&model.joint_kinds)
        .map(|(r, k)| {
            let full_turn = r.upper - r.lower >= std::f64::consts::TAU;
            if *k == crate::model::JointKind::Revolute && full_turn {
                (None, None)
            } else {
                (Some(r.lower), Some(r.upper))
            }
        })
        .collect()
}

/// The home configuration: the nominal zero, clamped into each range.
fn home(ranges: &[JointRange]) -> Vec<f64> {
    ranges
        .iter()
        .map(|r| DEFAULT_CENTRE.clamp(r.lower, r.upper))
        .collect()
}

/// `q` with every revolute joint moved by a multiple of 2 pi into its range, to the value
/// nearest `near` (the same pose: revolute kinematics are 2 pi periodic); `None` if a joint
/// cannot be brought into its range.
pub fn wrap_pose(
    model: &KinematicModel,
    ranges: &[JointRange],
    q: &[f64],
    near: &[f64],
) -> Option<Vec<f64>> {
    use std::f64::consts::TAU;
    q.iter()
        .zip(ranges)
        .zip(&model.joint_kinds)
        .zip(near)
        .map(|(((&v, r), kind), &c)| {
            if !v.is_finite() {
                return None;
            }
            if *kind == crate::model::JointKind::Prismatic {
                return (r.lower..=r.upper).contains(&v).then_some(v);
            }
            let (kmin, kmax) = (((r.lower - v) / TAU).ceil(), ((r.upper - v) / TAU).floor());
            if kmin > kmax {
                return None;
            }
            let k = ((c - v) / TAU).round().clamp(kmin, kmax);
            Some((v + k * TAU).clamp(r.lower, r.upper))
        })
        .collect()
}

fn within_ranges(ranges: &[JointRange], q: &[f64]) -> bool {
    q.iter()
        .zip(ranges)
        .all(|(v, r)| *v >= r.lower && *v <= r.upper)
}

/// Largest joint difference between two poses (rad, m for prismatic joints).
fn joint_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Tolerance of the forward-kinematics check every IK solution passes before the plan uses
/// it: (m, rad), 100x and 10x the IK's own convergence test (1e-11 m, 1e-10 rad).
pub const FK_TOLERANCE: (f64, f64) = (1e-9, 1e-9);

/// Whether the nominal tool at `q` meets `target` within [`FK_TOLERANCE`] (forward kinematics).
pub fn fk_reaches(prep: &crate::kinematics::Prepared, q: &[f64], target: &Target) -> bool {
    let (p, a) = ik::miss(prep, q, target);
    p <= FK_TOLERANCE.0 && a <= FK_TOLERANCE.1
}

/// The largest step of one revolute joint between consecutive poses of one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Joint index.
    pub joint: usize,
    /// Size (rad).
    pub size: f64,
    /// Point (series) index.
    pub series: usize,
    /// Index of the first pose in the series (0-based; the second is the next one).
    pub from: usize,
}

/// The largest revolute joint step between consecutive poses of one series (`None` without
/// two poses in a series or without revolute joints).
pub fn largest_step(model: &KinematicModel, series: &[Vec<Vec<f64>>]) -> Option<Step> {
    let mut best: Option<Step> = None;
    for (s, list) in series.iter().enumerate() {
        for (i, w) in list.windows(2).enumerate() {
            for (j, kind) in model.joint_kinds.iter().enumerate() {
                if *kind != crate::model::JointKind::Revolute {
                    continue;
                }
                let size = (w[1][j] - w[0][j]).abs();
                if best.is_none_or(|b| size > b.size) {
                    best = Some(Step {
                        joint: j,
                        size,
                        series: s,
                        from: i,
                    });
                }
            }
        }
    }
    best
}

/// The chosen candidates of each point in execution order: greedy nearest neighbour (largest
/// joint difference) from `start` (the home configuration for the first point, then the
/// previous point's last pose), each wrapped by multiples of 2 pi nearest its predecessor
/// within the ranges. A re-wrapped pose is checked by forward kinematics (kept as chosen if it
/// would miss).
fn order_poses(
    model: &KinematicModel,
    prep: &crate::kinematics::Prepared,
    ranges: &[JointRange],
    chosen: &[Vec<&Candidate>],
    start: &[f64],
) -> Vec<Vec<Vec<f64>>> {
    let mut prev = start.to_vec();
    let mut out = Vec::with_capacity(chosen.len());
    for list in chosen {
        let mut rest: Vec<&Candidate> = list.clone();
        let mut seq: Vec<Vec<f64>> = Vec::with_capacity(rest.len());
        while !rest.is_empty() {
            let rewrap = |c: &Candidate| -> Vec<f64> {
                match wrap_pose(model, ranges, &c.q, &prev) {
                    Some(q) if q == c.q || fk_reaches(prep, &q, &c.target) => q,
                    _ => c.q.clone(),
                }
            };
            let mut best: Option<(f64, usize, Vec<f64>)> = None;
            for (i, c) in rest.iter().enumerate() {
                let q = rewrap(c);
                let d = joint_distance(&q, &prev);
                if best.as_ref().is_none_or(|b| d < b.0) {
                    best = Some((d, i, q));
                }
            }
            let Some((_, i, q)) = best else { break };
            rest.remove(i);
            prev.clone_from(&q);
            seq.push(q);
        }
        out.push(seq);
    }
    out
}

/// A rotation whose z column is `z` (unit), rolled by `roll` about it.
fn frame_with_z(z: &Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = (helper - z * z.dot(&helper)).normalize();
    let y = z.cross(&x);
    let (s, c) = roll.sin_cos();
    let xr = x * c + y * s;
    let yr = z.cross(&xr);
    Matrix3::from_columns(&[xr, yr, *z])
}

/// Uniform direction on the cap of half angle `cone` (rad) around unit `axis`.
fn cap_direction(axis: &Vector3<f64>, cone: f64, rng: &mut Rng) -> Vector3<f64> {
    let cz = 1.0 - rng.uniform() * (1.0 - cone.cos());
    let sz = (1.0 - cz * cz).max(0.0).sqrt();
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let f = frame_with_z(axis, 0.0);
    f * Vector3::new(sz * phi.cos(), sz * phi.sin(), cz)
}

/// 3 x n Jacobians per fixed point, per pose.
type PerPoint = Vec<Vec<DMatrix<f64>>>;

/// Point Jacobians (3 x free.len()) of the candidates and of fixed poses, each column scaled
/// by the root of the information of the poses `all` on it (1 where it has none): the
/// selection's unit-free inputs, and those column scales.
fn scaled_jacobians(
    model: &KinematicModel,
    p: &[f64],
    prep: &crate::kinematics::Prepared,
    all: &[Vec<Vec<f64>>],
    free: &[usize],
    cands: &[Vec<Candidate>],
    fixed: &[Vec<Vec<f64>>],
) -> (PerPoint, PerPoint, Vec<f64>) {
    let n = free.len();
    let m_all = information(model, p, all, free);
    let scale: Vec<f64> = (0..n)
        .map(|c| {
            let v = m_all[(c, c)].sqrt();
            if v > 0.0 { v } else { 1.0 }
        })
        .collect();
    let scaled = |q: &[f64]| {
        let j = point_jacobian(prep, q, free).1;
        DMatrix::from_fn(3, n, |r, c| j[(r, c)] / scale[c])
    };
    let jac = cands
        .iter()
        .map(|s| s.iter().map(|c| scaled(&c.q)).collect())
        .collect();
    let fixed = fixed
        .iter()
        .map(|s| s.iter().map(|q| scaled(q)).collect())
        .collect();
    (jac, fixed, scale)
}

/// The information matrix of the probe criterion on parameters `free` (unscaled, SI): the
/// fixed points eliminated, `sum_series sum_j (J_j - mean J)^T (J_j - mean J)`.
pub fn information(
    model: &KinematicModel,
    p: &[f64],
    series: &[Vec<Vec<f64>>],
    free: &[usize],
) -> DMatrix<f64> {
    let prep = model.prepare(p);
    let n = free.len();
    let mut m = DMatrix::zeros(n, n);
    for s in series {
        if s.is_empty() {
            continue;
        }
        let js: Vec<DMatrix<f64>> = s.iter().map(|q| point_jacobian(&prep, q, free).1).collect();
        let mean = js.iter().fold(DMatrix::zeros(3, n), |a, b| a + b) / js.len() as f64;
        for j in &js {
            let d = j - &mean;
            m += d.tr_mul(&d);
        }
    }
    m
}

/// `log det m` of a symmetric positive definite `m` (by Cholesky); `-inf` when it is not.
pub(crate) fn log_det(m: &DMatrix<f64>) -> f64 {
    match m.clone().cholesky() {
        Some(ch) => 2.0 * ch.l().diagonal().iter().map(|d| d.ln()).sum::<f64>(),
        None => f64::NEG_INFINITY,
    }
}

/// The length (m) that turns an angle parameter into a tool-point motion in the observability
/// index: the sum of the chain's link offsets, the flange and the TCP offset `p`'s tool.
pub fn reach(model: &KinematicModel, p: &[f64]) -> f64 {
    let chain = &model.nominal_chain;
    let links: f64 = chain
        .joints
        .iter()
        .map(|j| j.origin.translation.vector.norm())
        .sum::<f64>()
        + chain.tip.translation.vector.norm();
    let tool = Vector3::from_fn(|c, _| p.get(model.tool_params[c]).copied().unwrap_or(0.0));
    (links + tool.norm()).max(1e-3)
}

/// Physical column scales of the observability index: 1 for lengths, [`reach`] for angles (so
/// every column is a tool-point motion in metres and the index does not depend on the
/// candidates or on the parameter units).
fn physical_scale(model: &KinematicModel, p: &[f64], free: &[usize]) -> Vec<f64> {
    let r = reach(model, p);
    free.iter()
        .map(|&i| match model.params.params[i].unit {
            Unit::Radian => r,
            _ => 1.0,
        })
        .collect()
}

/// The effective information `F` of the estimator `calibrate` uses and the normal matrix it
/// sees. The probe-point criterion (eq. 8) weights series `s` of `m_s` poses by `m_s`
/// (residuals `sqrt(m_s) (x_j - mean)`), so with `M_s` the per-series information its normal
/// matrix is `A = sum m_s M_s` and its covariance `noise^2 A^-1 B A^-1`, `B = sum m_s^2 M_s`:
/// `F = A B^-1 A` (= `M` when every series has the same count). Also returns `A` and the
/// factor `w = sum m_s (m_s - 1) / sum (m_s - 1)` of calibrate's residual variance
/// (`noise^2 w`), which decide its weak parameters.
fn effective_information(
    model: &KinematicModel,
    p: &[f64],
    series: &[Vec<Vec<f64>>],
    free: &[usize],
) -> (DMatrix<f64>, DMatrix<f64>, f64) {
    let n = free.len();
    let mut a = DMatrix::zeros(n, n);
    let mut b = DMatrix::zeros(n, n);
    let (mut num, mut den) = (0.0, 0.0);
    let counts: Vec<usize> = series.iter().map(Vec::len).collect();
    let equal = counts
        .iter()
        .filter(|&&c| c > 0)
        .all(|&c| Some(c) == counts.iter().copied().find(|&c| c > 0));
    for s in series {
        if s.is_empty() {
            continue;
        }
        let ms = information(model, p, std::slice::from_ref(s), free);
        let m = s.len() as f64;
        a += &ms * m;
        b += &ms * (m * m);
        num += m * (m - 1.0);
        den += m - 1.0;
    }
    let w = if den > 0.0 { num / den } else { 1.0 };
    if equal {
        // A B^-1 A = M exactly; avoid the round trip.
        let m = counts.iter().copied().find(|&c| c > 0).unwrap_or(1) as f64;
        return (&a / m, a, w);
    }
    let f = match b.clone().cholesky() {
        Some(ch) => a.transpose() * ch.solve(&a),
        None => &a / w.max(1.0),
    };
    (f, a, w)
}

/// Predictions for the poses `series` (see the module doc) at pointing noise `noise` (m) with
/// `priors` `(parameter, sigma)` (as calibrate's MAP rows):
/// parameters whose predicted std moves the tool by more than `tolerance` (m) are `weak` and
/// held, exactly as `calibrate` finds them ([`crate::weak::select`] on the normal matrix of
/// its criterion, levers over these poses); `new_q` are the joint vectors of the new-pose RMS.
pub fn evaluate_design(
    model: &KinematicModel,
    p: &[f64],
    series: &[Vec<Vec<f64>>],
    free: &[usize],
    noise: f64,
    tolerance: f64,
    new_q: &[Vec<f64>],
    priors: &[(usize, f64)],
) -> Design {
    let np = model.n_params();
    let n = free.len();
    let (mut f, mut a, w) = effective_information(model, p, series, free);
    // Priors `(parameter, sigma)` as calibrate weighs them: `sigma2 / sigma^2` on the normal
    // matrix, `noise^2 / sigma^2` on the information (posterior covariance).
    for &(i, sigma) in priors {
        if let Some(c) = free.iter().position(|&k| k == i)
            && sigma > 0.0
        {
            f[(c, c)] += noise * noise / (sigma * sigma);
            a[(c, c)] += noise * noise * w / (sigma * sigma);
        }
    }
    let scale = physical_scale(model, p, free);
    let fs = DMatrix::from_fn(n, n, |i, j| f[(i, j)] * scale[i] * scale[j]);
    let ld = log_det(&fs);
    let poses: usize = series.iter().map(Vec::len).sum();
    let observability = if ld.is_finite() && n > 0 {
        (ld / (2.0 * n as f64)).exp() / (poses.max(1) as f64).sqrt()
    } else {
        0.0
    };
    let levers = levers(model, p, series, free);
    let weak = if tolerance.is_finite() && tolerance > 0.0 {
        crate::weak::select(
            &a,
            free,
            noise * noise * w,
            |i| free.iter().position(|&k| k == i).map(|c| levers[c]),
            tolerance,
        )
    } else {
        Vec::new()
    };
    let kept: Vec<usize> = (0..n)
        .filter(|&c| !weak.iter().any(|x| x.index == free[c]))
        .collect();
    let mut std = vec![f64::NAN; np];
    for x in &weak {
        std[x.index] = x.std;
    }
    let cov = covariance(&f, &kept, noise);
    for (c, &k) in kept.iter().enumerate() {
        std[free[k]] = cov.as_ref().map_or(f64::INFINITY, |m| m[(c, c)].sqrt());
    }
    let kept_free: Vec<usize> = kept.iter().map(|&k| free[k]).collect();
    let new_pose_rms = match &cov {
        Some(cov) => new_pose_rms(model, p, &kept_free, cov, new_q),
        None => f64::INFINITY,
    };
    Design {
        std,
        log_det: ld,
        observability,
        new_pose_rms,
        weak,
    }
}

/// `noise^2 F_kk^-1` over the columns `kept` of the information `f` (unit-scaled eigen
/// inverse), `None` if singular.
fn covariance(f: &DMatrix<f64>, kept: &[usize], noise: f64) -> Option<DMatrix<f64>> {
    let n = kept.len();
    if n == 0 {
        return None;
    }
    let scale: Vec<f64> = kept
        .iter()
        .map(|&k| f[(k, k)].max(0.0).sqrt().max(1e-300))
        .collect();
    let ms = DMatrix::from_fn(n, n, |a, b| f[(kept[a], kept[b])] / (scale[a] * scale[b]));
    let eig = ms.symmetric_eigen();
    let top = eig.eigenvalues.max();
    if !(top > 0.0 && eig.eigenvalues.min() > 1e-13 * top) {
        return None;
    }
    Some(DMatrix::from_fn(n, n, |a, b| {
        (0..n)
            .map(|k| eig.eigenvectors[(a, k)] * eig.eigenvectors[(b, k)] / eig.eigenvalues[k])
            .sum::<f64>()
            * noise
            * noise
            / (scale[a] * scale[b])
    }))
}

/// Lever of every parameter of `free` as `calibrate` computes it: the RMS tool-point motion
/// per unit of the parameter over the poses (m per parameter unit).
pub fn levers(
    model: &KinematicModel,
    p: &[f64],
    series: &[Vec<Vec<f64>>],
    free: &[usize],
) -> Vec<f64> {
    let prep = model.prepare(p);
    let mut sum = vec![0.0; free.len()];
    let mut rows = 0usize;
    for q in series.iter().flatten() {
        let j = point_jacobian(&prep, q, free).1;
        for (c, s) in sum.iter_mut().enumerate() {
            *s += j.column(c).norm_squared();
        }
        rows += 1;
    }
    sum.iter()
        .map(|s| (s / rows.max(1) as f64).sqrt())
        .collect()
}

/// Per-point running sums of the unit-scaled Jacobians of the chosen poses.
struct Sums {
    s1: Vec<DMatrix<f64>>,
    s2: Vec<DMatrix<f64>>,
    count: Vec<usize>,
}

impl Sums {
    fn scatter(&self, s: usize) -> DMatrix<f64> {
        if self.count[s] == 0 {
            return DMatrix::zeros(self.s2[s].nrows(), self.s2[s].ncols());
        }
        &self.s2[s] - self.s1[s].tr_mul(&self.s1[s]) / self.count[s] as f64
    }

    /// Point `s`'s mean Jacobian (3 x n; zeros without poses) and the weight `sqrt(c / (c + 1))`
    /// of a pose added to its `c`: the centred Jacobian `(J - mean) w` is that pose's rank-3
    /// update of the scatter.
    fn centre(&self, s: usize, n: usize) -> (DMatrix<f64>, f64) {
        let cnt = self.count[s] as f64;
        let mean = if cnt > 0.0 {
            &self.s1[s] / cnt
        } else {
            DMatrix::zeros(3, n)
        };
        (mean, (cnt / (cnt + 1.0)).sqrt())
    }
}

/// Running sums of the fixed (existing) poses' Jacobians per point.
fn fixed_sums(fixed: &[Vec<DMatrix<f64>>], k: usize, n: usize) -> Sums {
    let mut sums = Sums {
        s1: vec![DMatrix::zeros(3, n); k],
        s2: vec![DMatrix::zeros(n, n); k],
        count: vec![0; k],
    };
    for (s, list) in fixed.iter().enumerate().take(k) {
        for j in list {
            sums.s1[s] += j;
            sums.s2[s] += j.tr_mul(j);
            sums.count[s] += 1;
        }
    }
    sums
}

/// The weakest parameter of a design: `(column, tool-point effect std * lever in m)`.
fn worst_effect(minv: &DMatrix<f64>, scale: &[f64], levers: &[f64], noise: f64) -> (usize, f64) {
    (0..scale.len())
        .map(|c| {
            (
                c,
                noise * minv[(c, c)].max(0.0).sqrt() / scale[c] * levers[c],
            )
        })
        .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a })
}

/// Result of [`extend`].
#[derive(Debug, Clone, PartialEq)]
pub struct Extension {
    /// Candidates added per point, in the order chosen.
    pub added: Vec<Vec<usize>>,
    /// The weakest parameter before (column of `free`, tool-point effect in m).
    pub before: (usize, f64),
    /// The weakest parameter after the additions.
    pub after: (usize, f64),
    /// Whether the target was reached.
    pub reached: bool,
}

/// Greedy additions to the `fixed` poses, one candidate at a time (the one that lowers the
/// weakest parameter's tool-point effect `noise * std * lever` most, rank-3 updates), until
/// every parameter's effect is at most `target` (m) or `max_add` poses are added. `jac` and
/// `fixed` are unit-scaled 3 x n Jacobians (scale `scale`), `levers` per column (m per unit),
/// `prior` the information of a prior per column (`noise^2 / sigma^2`, 0 for none).
pub fn extend(
    jac: &[Vec<DMatrix<f64>>],
    fixed: &[Vec<DMatrix<f64>>],
    scale: &[f64],
    levers: &[f64],
    noise: f64,
    target: f64,
    max_add: usize,
    prior: &[f64],
) -> Extension {
    let n = scale.len();
    let k = jac.len();
    let mut sums = fixed_sums(fixed, k, n);
    let total: usize = jac.iter().map(Vec::len).sum();
    let trace: f64 = jac
        .iter()
        .flatten()
        .map(|j| j.iter().map(|v| v * v).sum::<f64>())
        .sum();
    let ridge = 1e-9 * trace / (total.max(1) * n.max(1)) as f64;
    let mut m = DMatrix::<f64>::identity(n, n) * ridge;
    for s in 0..k {
        m += sums.scatter(s);
    }
    for (c, v) in prior.iter().enumerate().take(n) {
        m[(c, c)] += v / (scale[c] * scale[c]);
    }
    let inv = |m: &DMatrix<f64>| {
        m.clone()
            .try_inverse()
            .unwrap_or_else(|| DMatrix::identity(n, n) / ridge)
    };
    let mut minv = inv(&m);
    let before = worst_effect(&minv, scale, levers, noise);
    let mut current = before;
    let mut added: Vec<Vec<usize>> = vec![Vec::new(); k];
    while current.1 > target && added.iter().map(Vec::len).sum::<usize>() < max_add {
        let mut best: Option<(f64, usize, usize)> = None;
        for s in 0..k {
            let (mean, w) = sums.centre(s, n);
            for (c, j) in jac[s].iter().enumerate() {
                if added[s].contains(&c) {
                    continue;
                }
                let u = (j - &mean) * w; // 3 x n
                let v = &minv * u.transpose(); // n x 3
                let g = DMatrix::<f64>::identity(3, 3) + &u * &v;
                let Some(gi) = g.try_inverse() else { continue };
                let vg = &v * gi;
                let worst = (0..n)
                    .map(|c2| {
                        let d =
                            minv[(c2, c2)] - (0..3).map(|a| vg[(c2, a)] * v[(c2, a)]).sum::<f64>();
                        noise * d.max(0.0).sqrt() / scale[c2] * levers[c2]
                    })
                    .fold(f64::NEG_INFINITY, f64::max);
                if best.is_none_or(|b| worst < b.0) {
                    best = Some((worst, s, c));
                }
            }
        }
        let Some((_, s, c)) = best else { break };
        let old = sums.scatter(s);
        sums.s1[s] += &jac[s][c];
        sums.s2[s] += jac[s][c].tr_mul(&jac[s][c]);
        sums.count[s] += 1;
        m += sums.scatter(s) - old;
        added[s].push(c);
        minv = inv(&m);
        current = worst_effect(&minv, scale, levers, noise);
    }
    Extension {
        added,
        before,
        after: current,
        reached: current.1 <= target,
    }
}

/// D-optimal selection of `per_point` candidates of each point: greedy add-one, then
/// exchange passes. `jac[s][c]` is the unit-scaled 3 x n Jacobian of candidate `c` of point
/// `s`. Returns the chosen candidate indices per point.
fn select(
    jac: &[Vec<DMatrix<f64>>],
    fixed: &[Vec<DMatrix<f64>>],
    per_point: usize,
    n: usize,
) -> Vec<Vec<usize>> {
    let k = jac.len();
    let mut sums = fixed_sums(fixed, k, n);
    // Ridge: a millionth of the mean information of one candidate per parameter.
    let total: usize = jac.iter().map(Vec::len).sum();
    let trace: f64 = jac
        .iter()
        .flatten()
        .map(|j| j.iter().map(|v| v * v).sum::<f64>())
        .sum();
    let ridge = 1e-6 * trace / (total.max(1) * n.max(1)) as f64;
    let base = DMatrix::<f64>::identity(n, n) * ridge;
    let mut chosen: Vec<Vec<usize>> = vec![Vec::new(); k];
    let mut m = base.clone();
    for s in 0..k {
        m += sums.scatter(s);
    }
    for _ in 0..per_point * k {
        let Some(minv) = m.clone().try_inverse() else {
            break;
        };
        let mut best: Option<(f64, usize, usize)> = None;
        for s in 0..k {
            if chosen[s].len() >= per_point {
                continue;
            }
            let (mean, w) = sums.centre(s, n);
            for (c, j) in jac[s].iter().enumerate() {
                if chosen[s].contains(&c) {
                    continue;
                }
                let u = (j - &mean) * w; // 3 x n
                let g = DMatrix::<f64>::identity(3, 3) + &u * &minv * u.transpose();
                let gain = g.determinant().max(1e-300).ln();
                if best.is_none_or(|b| gain > b.0) {
                    best = Some((gain, s, c));
                }
            }
        }
        let Some((_, s, c)) = best else { break };
        let old = sums.scatter(s);
        sums.s1[s] += &jac[s][c];
        sums.s2[s] += jac[s][c].tr_mul(&jac[s][c]);
        sums.count[s] += 1;
        m += sums.scatter(s) - old;
        chosen[s].push(c);
    }
    // Exchange passes on the exact log det (still with the tiny ridge for regularity).
    let mut current = log_det(&m);
    for _ in 0..4 {
        let mut improved = false;
        for s in 0..k {
            for slot in 0..chosen[s].len() {
                let a = chosen[s][slot];
                let old = sums.scatter(s);
                let rest = &m - &old;
                let mut best: Option<(f64, usize)> = None;
                for (b, jb) in jac[s].iter().enumerate() {
                    if chosen[s].contains(&b) {
                        continue;
                    }
                    let s1 = &sums.s1[s] - &jac[s][a] + jb;
                    let s2 = &sums.s2[s] - jac[s][a].tr_mul(&jac[s][a]) + jb.tr_mul(jb);
                    let sc = s2 - s1.tr_mul(&s1) / sums.count[s] as f64;
                    let ld = log_det(&(&rest + sc));
                    if ld > current + 1e-9 && best.is_none_or(|x| ld > x.0) {
                        best = Some((ld, b));
                    }
                }
                if let Some((ld, b)) = best {
                    sums.s1[s] = &sums.s1[s] - &jac[s][a] + &jac[s][b];
                    sums.s2[s] =
                        &sums.s2[s] - jac[s][a].tr_mul(&jac[s][a]) + jac[s][b].tr_mul(&jac[s][b]);
                    m = &rest + sums.scatter(s);
                    chosen[s][slot] = b;
                    current = ld;
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
    chosen
}

/// Parameters for a problem: the model's parameters with `values` as value and nominal.
pub fn params_with(model: &KinematicModel, values: &[f64]) -> ParamSet {
    let mut ps = model.params.clone();
    for (p, v) in ps.params.iter_mut().zip(values) {
        p.value = *v;
        p.nominal = *v;
    }
    ps
}

/// How far (m) the mean nominal tool point of an existing series may be from its fixed point
/// (the nominal model and the approximate TCP are off by millimetres, a wrong point by far more).
pub const EXISTING_TOLERANCE: f64 = 0.05;

/// Number of orientations sampled per point.
fn orientations_per_point(per_point: usize) -> usize {
    (6 * per_point).clamp(60, 400)
}

/// Where candidate poses are sampled: fixed points, the cone of tool axes, the keep-out plane.
#[derive(Debug, Clone)]
pub struct CandidateSettings {
    /// Fixed points (m, base frame).
    pub points: Vec<Vector3<f64>>,
    /// Central tool axis (unit).
    pub axis: Vector3<f64>,
    /// Half angle of the cone (rad).
    pub cone: f64,
    /// Keep-out plane (m), if any.
    pub z_min: Option<f64>,
    /// Orientations sampled per point.
    pub orientations: usize,
    /// Metres per display length unit and its name (for messages).
    pub unit: (f64, &'static str),
    /// How messages name each point (`points[0]`, ...).
    pub labels: Vec<String>,
    /// Planning range of every joint ([`joint_ranges`]).
    pub ranges: Vec<JointRange>,
    /// IK branches per point (1: every pose of a point on one branch).
    pub branches: usize,
}

/// Half width of the window of the roll about the tool axis of a candidate (rad; the roll of a
/// frame continuous in the tool axis): a probe tip does not care about the roll, and a window
/// of half a turn keeps the last joint from swinging a full turn between poses.
const ROLL_WINDOW: f64 = std::f64::consts::FRAC_PI_2;

/// Largest joint difference (rad) between an IK solution and the seed it was continued from
/// for it to count as the same IK branch (the seed's orientation is a near neighbour).
const MAX_CONTINUATION: f64 = std::f64::consts::FRAC_PI_2;

/// Most IK branches per point (`ik_branches`).
pub const MAX_BRANCHES: usize = 8;

/// IK branches per point by default.
pub const DEFAULT_BRANCHES: usize = 4;

/// Candidate poses per point: IK on `prep` over orientations sampled in the cone, within the
/// planning ranges and above the keep-out plane. Each point has a reference pose (of the
/// central-axis solutions from random seeds, the one within the ranges nearest the home
/// configuration); every orientation is solved from the candidate of the nearest orientation
/// solved so far, from the reference and from a random seed, and keeps the solution nearest
/// the reference (the same IK branch where it reaches), wrapped by multiples of 2 pi nearest
/// it. Every solution kept is checked by forward kinematics ([`fk_reaches`]); also returns how
/// many were refused. Errors name the point (`points[k]`).
fn candidates(
    model: &KinematicModel,
    prep: &crate::kinematics::Prepared,
    set: &CandidateSettings,
    rng: &mut Rng,
) -> Result<(Vec<Vec<Candidate>>, usize), PlanProblem> {
    let axis_only = model.dof() < 6;
    let limits = ik_limits(model, &set.ranges);
    let home = home(&set.ranges);
    let keep = |q: &[f64]| {
        within_ranges(&set.ranges, q)
            && set
                .z_min
                .is_none_or(|z| joint_origins(model, q).iter().skip(1).all(|o| o.z > z))
    };
    let mut refused = 0usize;
    let mut cands: Vec<Vec<Candidate>> = Vec::new();
    for (k, target_p) in set.points.iter().enumerate() {
        let target_p = *target_p;
        // Solutions with the central axis (roll at the window's centre), from random seeds:
        // the reference pose.
        let mut starts: Vec<(bool, Vec<f64>)> = Vec::new();
        for _ in 0..60 {
            let q0 = random_q(model, rng);
            let t = Target {
                position: target_p,
                rotation: frame_with_z(&set.axis, 0.0),
                axis_only,
            };
            if let Ok(q) = ik::solve(prep, &limits, &t, &q0)
                && let Some(q) = wrap_pose(model, &set.ranges, &q, &home)
            {
                starts.push((keep(&q), q));
                if starts.len() >= 6 * set.branches {
                    break;
                }
            }
        }
        let valid = starts.iter().any(|s| s.0);
        let mut pool: Vec<&Vec<f64>> = starts
            .iter()
            .filter(|s| s.0 || !valid)
            .map(|s| &s.1)
            .collect();
        pool.sort_by(|a, b| joint_distance(a, &home).total_cmp(&joint_distance(b, &home)));
        // One reference per IK branch (distinct solutions), the nearest home first.
        let mut references: Vec<Vec<f64>> = Vec::new();
        for q in pool {
            if references.len() < set.branches
                && references
                    .iter()
                    .all(|r| joint_distance(r, q) > MAX_CONTINUATION)
            {
                references.push(q.clone());
            }
        }
        if references.is_empty() {
            let pt = target_p / set.unit.0;
            return Err(PlanProblem::new(
                set.labels.get(k).map_or("a point", String::as_str),
                format!(
                    "[{:.3}, {:.3}, {:.3}] {} is not reachable by the robot with the tool axis near approach.axis (within the joint ranges)",
                    pt.x, pt.y, pt.z, set.unit.1
                ),
            ));
        }
        let mut list: Vec<Candidate> = Vec::new();
        for o in 0..set.orientations {
            let d = cap_direction(&set.axis, set.cone, rng);
            let t = Target {
                position: target_p,
                rotation: frame_with_z(&d, rng.range(-ROLL_WINDOW, ROLL_WINDOW)),
                axis_only,
            };
            let turn = |c: &Candidate| {
                if axis_only {
                    let (a, b) = (c.target.rotation.column(2), t.rotation.column(2));
                    a.dot(&b).clamp(-1.0, 1.0).acos()
                } else {
                    (((c.target.rotation.transpose() * t.rotation).trace() - 1.0) * 0.5)
                        .clamp(-1.0, 1.0)
                        .acos()
                }
            };
            let first = list.len();
            for (b, reference) in references.iter().enumerate() {
                // Seeds: the two nearest orientations of this branch solved so far, its reference.
                let mut near: Vec<(f64, &Candidate)> = list[..first]
                    .iter()
                    .filter(|c| c.branch == b)
                    .map(|c| (turn(c), c))
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut tries: Vec<&[f64]> =
                    near.iter().take(2).map(|c| c.1.q.as_slice()).collect();
                tries.push(reference);
                let mut best: Option<(f64, Vec<f64>)> = None;
                for s in tries {
                    let Ok(q) = ik::solve(prep, &limits, &t, s) else {
                        continue;
                    };
                    let Some(q) = wrap_pose(model, &set.ranges, &q, s) else {
                        continue;
                    };
                    // A solution far from its seed is another IK branch: not this point's.
                    if joint_distance(&q, s) > MAX_CONTINUATION || !keep(&q) {
                        continue;
                    }
                    if !fk_reaches(prep, &q, &t) {
                        refused += 1;
                        continue;
                    }
                    let dist = joint_distance(&q, reference);
                    if best.as_ref().is_none_or(|b| dist < b.0) {
                        best = Some((dist, q));
                    }
                }
                // Kept unless another branch already found the same solution.
                if let Some((_, q)) = best
                    && list[first..]
                        .iter()
                        .all(|c| joint_distance(&c.q, &q) > MAX_CONTINUATION)
                {
                    list.push(Candidate {
                        orient: o,
                        branch: b,
                        q,
                        target: t,
                    });
                }
            }
        }
        cands.push(list);
    }
    Ok((cands, refused))
}

/// Number of distinct orientations among candidates.
fn orientation_count(list: &[Candidate]) -> usize {
    let mut v: Vec<usize> = list.iter().map(|c| c.orient).collect();
    v.dedup();
    v.len()
}

/// The series of `existing` (a CSV in the project's format, radians) as poses per fixed point:
/// series labelled `p<k>` (as `poses.csv` writes them) go to point `k`; otherwise the series in
/// order of first appearance, one per point.
pub fn load_existing(
    path: &Path,
    model: &KinematicModel,
    n_points: usize,
) -> Result<Vec<Vec<Vec<f64>>>, PlanProblem> {
    let data = crate::simulate::read_joint_csv(path, model)
        .map_err(|e| PlanProblem::new("existing", e.to_string()))?;
    let groups = data.table.groups();
    let f = path.display();
    if data.table.series.is_empty() || data.table.series.iter().all(str::is_empty) {
        return Err(PlanProblem::new(
            "existing",
            format!(
                "{f}: needs a `series` column naming the fixed point of every row (p0, p1, ... or one series per point, in order)"
            ),
        ));
    }
    let index = |name: &str| -> Option<usize> {
        name.strip_prefix('p')
            .and_then(|d| d.parse::<usize>().ok())
            .filter(|&k| k < n_points)
    };
    let mut out = vec![Vec::new(); n_points];
    if groups.iter().all(|(name, _)| index(name).is_some()) {
        for (name, rows) in &groups {
            if let Some(k) = index(name) {
                out[k].extend(rows.iter().map(|&r| data.q[r].to_vec()));
            }
        }
    } else if groups.len() == n_points {
        for (k, (_, rows)) in groups.iter().enumerate() {
            out[k] = rows.iter().map(|&r| data.q[r].to_vec()).collect();
        }
    } else {
        let message = format!(
            "{f}: {} series ({}) for {n_points} points: label the rows p0..p{} (the point's index in `points`) or give one series per point in `points` order",
            groups.len(),
            crate::input::shorten(
                &groups
                    .iter()
                    .map(|(n, _)| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            n_points.saturating_sub(1)
        );
        return Err(PlanProblem::new("existing", message));
    }
    Ok(out)
}

/// The priors `calibrate` gives a model by default (`identifiability.priors` unset): for the
/// `full` error model the manufacturing tolerances ([`crate::calibrate::PRIOR_LENGTH`],
/// [`crate::calibrate::PRIOR_ANGLE`]) on every joint-origin parameter (not the TCP, not the
/// base); none for `dh`.
pub fn default_priors(model: &KinematicModel) -> Vec<(usize, f64)> {
    if model.error_model != crate::kinematics::ErrorModel::Full {
        return Vec::new();
    }
    model
        .params
        .params
        .iter()
        .enumerate()
        .filter(|(i, p)| !model.tool_params.contains(i) && !p.name.starts_with("base."))
        .filter_map(|(i, p)| match p.unit {
            Unit::Metre => Some((i, crate::calibrate::PRIOR_LENGTH)),
            Unit::Radian => Some((i, crate::calibrate::PRIOR_ANGLE)),
            _ => None,
        })
        .collect()
}

/// Pointing noise a plan accepts (m, std per axis): below a nanometre or above 10 cm a value
/// cannot be meant (and the predictions under- or overflow).
pub const NOISE_RANGE: (f64, f64) = (1e-9, 0.1);

/// Largest TCP offset component a plan accepts (m).
const MAX_TOOL: f64 = 10.0;

/// The TCP shift of the sensitivity check (m, along each flange axis, both signs).
pub const TCP_SHIFT: f64 = 0.005;

/// How the plan's prediction depends on the TCP guess it was given.
#[derive(Debug, Clone, PartialEq)]
pub struct TcpSensitivity {
    /// The shift (m).
    pub shift: f64,
    /// Per shift (`+x`, `-x`, ... in the flange frame): predicted new-pose RMS with the TCP
    /// shifted (the planned poses re-solved to the same points and orientations) / the plan's.
    pub ratios: Vec<(&'static str, f64)>,
    /// Poses that could not be re-solved within the ranges (kept as planned).
    pub unsolved: usize,
}

impl TcpSensitivity {
    /// The shift that changes the prediction most (largest |log ratio|).
    pub fn worst(&self) -> Option<(&'static str, f64)> {
        self.ratios
            .iter()
            .copied()
            .max_by(|a, b| a.1.ln().abs().total_cmp(&b.1.ln().abs()))
    }
}

/// The predicted new-pose RMS (m) of parameters `p` on new poses `series`.
type RmsOf<'a> = dyn Fn(&[f64], &[Vec<Vec<f64>>]) -> f64 + 'a;

/// Re-evaluate the prediction (`design`: the new-pose RMS of parameters `p` on new poses
/// `series`) with the TCP shifted by [`TCP_SHIFT`] along each flange axis: every planned pose
/// re-solved on the nominal model to put the shifted TCP on its point in the same orientation
/// (seeded at the planned joints, wrapped near them), as a user re-teaching the poses would.
fn tcp_sensitivity(
    model: &KinematicModel,
    nominal: &[f64],
    points: &[Vector3<f64>],
    series: &[Vec<Vec<f64>>],
    ranges: &[JointRange],
    planned: f64,
    design: &RmsOf,
) -> TcpSensitivity {
    let prep = model.prepare(nominal);
    let limits = ik_limits(model, ranges);
    let axis_only = model.dof() < 6;
    let mut ratios = Vec::new();
    let mut unsolved = 0;
    let shifts = [
        ("+x", 0, 1.0),
        ("-x", 0, -1.0),
        ("+y", 1, 1.0),
        ("-y", 1, -1.0),
        ("+z", 2, 1.0),
        ("-z", 2, -1.0),
    ];
    for (label, c, sign) in shifts {
        {
            let mut p = nominal.to_vec();
            p[model.tool_params[c]] += sign * TCP_SHIFT;
            let shifted = model.prepare(&p);
            let moved: Vec<Vec<Vec<f64>>> = series
                .iter()
                .zip(points)
                .map(|(s, pt)| {
                    s.iter()
                        .map(|q| {
                            let t = Target {
                                position: *pt,
                                rotation: prep.pose(q).rotation,
                                axis_only,
                            };
                            let solved = ik::solve(&shifted, &limits, &t, q)
                                .ok()
                                .and_then(|x| wrap_pose(model, ranges, &x, q))
                                .filter(|x| fk_reaches(&shifted, x, &t));
                            solved.unwrap_or_else(|| {
                                unsolved += 1;
                                q.clone()
                            })
                        })
                        .collect()
                })
                .collect();
            ratios.push((label, design(&p, &moved) / planned));
        }
    }
    TcpSensitivity {
        shift: TCP_SHIFT,
        ratios,
        unsolved,
    }
}

/// The random baseline of a plan: per point `per_point` distinct random orientations of its
/// candidates, a random IK branch of each.
fn random_baseline(
    cands: &[Vec<Candidate>],
    per_point: usize,
    rng: &mut Rng,
) -> Vec<Vec<Vec<f64>>> {
    cands
        .iter()
        .map(|l| {
            let mut orients: Vec<usize> = l.iter().map(|c| c.orient).collect();
            orients.dedup();
            for i in (1..orients.len()).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                orients.swap(i, j);
            }
            let mut out = Vec::with_capacity(per_point);
            for o in orients.iter().take(per_point) {
                let of: Vec<&Candidate> = l.iter().filter(|c| c.orient == *o).collect();
                let pick = (rng.next_u64() % of.len().max(1) as u64) as usize;
                if let Some(c) = of.get(pick) {
                    out.push(c.q.clone());
                }
            }
            out
        })
        .collect()
}

/// A plan file's settings, checked and in SI units (what [`run`] plans with).
struct Request {
    units: Units,
    model: KinematicModel,
    /// Pointing noise (m).
    noise: f64,
    /// Approach cone half-angle (rad) about `axis`.
    cone: f64,
    axis: Vector3<f64>,
    ranges: Vec<JointRange>,
    branches: usize,
    z_min: Option<f64>,
    /// Nominal parameters with the plan's TCP.
    nominal: Vec<f64>,
    /// Weak tolerance (m).
    tolerance: f64,
    points: Vec<Vector3<f64>>,
    /// The existing poses per point.
    existing: Vec<Vec<Vec<f64>>>,
}

impl Request {
    /// Check every setting of `file` (errors name the key) and load the robot and the
    /// existing poses.
    fn of(file: &PlanFile) -> Result<Request, PlanError> {
        let spec = &file.spec;
        let u = spec.units.clone().unwrap_or_default();
        let units = Units::parse(u.length.as_deref(), u.angle.as_deref())
            .map_err(|m| file.invalid(m.to_string()))?;
        let (l, a) = (units.length, units.angle);
        let (_, model) =
            crate::calibrate::build_robot(&spec.robot, spec.model.as_deref(), |p| file.dir.join(p))
                .map_err(|e| match e {
                    crate::calibrate::RunError::Other(m) => file.invalid(m),
                    other => file.invalid(other.to_string()),
                })?;
        // Checks of the request.
        if spec.points.is_empty() {
            return Err(file.invalid("points: give at least one fixed point"));
        }
        if spec.points.len() > 100 {
            return Err(file.invalid("points: at most 100 fixed points"));
        }
        let min_ppp = if spec.existing.is_some() { 1 } else { 2 };
        if spec.poses_per_point < min_ppp || spec.poses_per_point > 500 {
            return Err(file.invalid(format!(
                "poses_per_point: must be {min_ppp}..=500, got {}",
                spec.poses_per_point
            )));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let noise = spec.noise * l;
        if !(noise.is_finite() && (NOISE_RANGE.0..=NOISE_RANGE.1).contains(&noise)) {
            return Err(file.invalid(format!(
                "noise: the pointing noise (std per axis) must be in [{}, {}] {}, got {}",
                NOISE_RANGE.0 / l,
                NOISE_RANGE.1 / l,
                units.length_name,
                spec.noise
            )));
        }
        let cone = spec.approach.cone * a;
        if !(cone.is_finite() && cone > 0.0 && cone <= std::f64::consts::PI) {
            return Err(file.invalid(format!(
                "approach.cone: the cone is empty or invalid: must be in (0, 180] deg, got {}",
                spec.approach.cone
            )));
        }
        let axis = Vector3::from(spec.approach.axis);
        if !finite(&spec.approach.axis) || axis.norm() < 1e-9 {
            return Err(file.invalid("approach.axis: must be a non-zero finite vector"));
        }
        let axis = axis.normalize();
        if !finite(&spec.tool.xyz) {
            return Err(file.invalid("tool.xyz: must be finite"));
        }
        if spec.tool.xyz.iter().any(|v| v.abs() * l > MAX_TOOL) {
            return Err(file.invalid(format!(
                "tool.xyz: {:?} {} is more than {} {} from the flange: not a TCP",
                spec.tool.xyz,
                units.length_name,
                MAX_TOOL / l,
                units.length_name
            )));
        }
        let ranges = joint_ranges(&model, spec.joint_range.as_ref(), &units)
            .map_err(|m| file.invalid(m.to_string()))?;
        let branches = match spec.ik_branches {
            None => DEFAULT_BRANCHES,
            Some(b) if (1..=MAX_BRANCHES).contains(&b) => b,
            Some(b) => {
                return Err(
                    file.invalid(format!("ik_branches: must be 1..={MAX_BRANCHES}, got {b}"))
                );
            }
        };
        let z_min = match &spec.keep_out {
            Some(k) if !k.z_min.is_finite() => {
                return Err(file.invalid("keep_out.z_min: must be finite"));
            }
            Some(k) => Some(k.z_min * l),
            None => None,
        };
        let mut nominal = model.params.nominals();
        for c in 0..3 {
            nominal[model.tool_params[c]] = spec.tool.xyz[c] * l;
        }
        let tolerance = match spec.weak_tolerance {
            None => crate::weak::DEFAULT_TOLERANCE,
            Some(t) if (t * l).is_finite() && (NOISE_RANGE.0..=1.0).contains(&(t * l)) => t * l,
            Some(t) => {
                return Err(file.invalid(format!(
                    "weak_tolerance: must be a length in [{}, {}] {}, got {t}",
                    NOISE_RANGE.0 / l,
                    1.0 / l,
                    units.length_name
                )));
            }
        };
        for (k, pt) in spec.points.iter().enumerate() {
            if !finite(pt) {
                return Err(file.invalid(format!("points[{k}]: must be finite")));
            }
        }
        let points: Vec<Vector3<f64>> = spec.points.iter().map(|p| Vector3::from(*p) * l).collect();
        let existing = match &spec.existing {
            Some(e) => load_existing(&file.dir.join(e), &model, points.len())
                .map_err(|m| file.invalid(m.to_string()))?,
            None => vec![Vec::new(); points.len()],
        };
        let request = Request {
            units,
            model,
            noise,
            cone,
            axis,
            ranges,
            branches,
            z_min,
            nominal,
            tolerance,
            points,
            existing,
        };
        request.check_existing(file)?;
        Ok(request)
    }

    /// The existing poses of a point must reach it (nominal model, the plan's TCP).
    fn check_existing(&self, file: &PlanFile) -> Result<(), PlanError> {
        let prep = self.model.prepare(&self.nominal);
        let (l, name) = (self.units.length, self.units.length_name);
        for (k, s) in self.existing.iter().enumerate() {
            if s.is_empty() {
                continue;
            }
            let mean = s
                .iter()
                .map(|q| prep.pose(q).position)
                .sum::<Vector3<f64>>()
                / s.len() as f64;
            let off = (mean - self.points[k]).norm();
            if off > EXISTING_TOLERANCE {
                let m = mean / l;
                return Err(file.invalid(format!(
                    "existing: the poses of point {k} put the tool at [{:.1}, {:.1}, {:.1}] {name} on average, {:.1} {name} from points[{k}]: give the fixed points of the existing data in `points` (in their order, or label the rows p0, p1, ...)",
                    m.x,
                    m.y,
                    m.z,
                    off / l,
                )));
            }
        }
        Ok(())
    }
}

/// Plan the experiment of `file` (see the module doc).
pub fn run(file: &PlanFile) -> Result<Plan, PlanError> {
    let spec = &file.spec;
    let Request {
        units,
        model,
        noise,
        cone,
        axis,
        ranges,
        branches,
        z_min,
        nominal,
        tolerance,
        points,
        existing,
    } = Request::of(file)?;
    let l = units.length;
    let prep = model.prepare(&nominal);
    let per_point = spec.poses_per_point;
    let mut rng = Rng::new(spec.seed.unwrap_or(1));
    // 1. Candidates.
    let set = CandidateSettings {
        points: points.clone(),
        axis,
        cone,
        z_min,
        orientations: orientations_per_point(per_point),
        unit: (l, units.length_name),
        labels: (0..spec.points.len())
            .map(|k| format!("points[{k}]"))
            .collect(),
        ranges: ranges.clone(),
        branches,
    };
    let (cands, fk_refused) =
        candidates(&model, &prep, &set, &mut rng).map_err(|m| file.invalid(m.to_string()))?;
    for (k, list) in cands.iter().enumerate() {
        let orients = orientation_count(list);
        if orients < per_point {
            return Err(file.invalid(format!(
                "points[{k}]: only {orients} of {} sampled orientations within approach.cone are reachable{} (need poses_per_point = {per_point}); widen approach.cone, move the point or lower poses_per_point",
                set.orientations,
                if z_min.is_some() { " and above keep_out.z_min" } else { "" }
            )));
        }
    }
    // 2. Identifiable set from all candidates and the existing poses.
    let all: Vec<Vec<Vec<f64>>> = cands
        .iter()
        .zip(&existing)
        .map(|(l, e)| {
            e.iter()
                .cloned()
                .chain(l.iter().map(|c| c.q.clone()))
                .collect()
        })
        .collect();
    let problem =
        crate::calibrate::probe_problem(&model, params_with(&model, &nominal), &all, false)
            .map_err(|e| file.invalid(e.to_string()))?;
    let id = identify::analyse(&problem, &identify::Options::default())
        .map_err(|m| file.invalid(m.to_string()))?;
    let free = id.free.clone();
    let n = free.len();
    if n == 0 {
        return Err(file.invalid("no parameter is identifiable from these points"));
    }
    // 3. Unit-scaled candidate Jacobians.
    let (jac, fixed, _) = scaled_jacobians(&model, &nominal, &prep, &all, &free, &cands, &existing);
    // 4. Selection.
    let chosen = select(&jac, &fixed, per_point, n);
    // Execution order: nearest neighbour from home, each pose wrapped nearest the previous.
    let chosen: Vec<Vec<&Candidate>> = chosen
        .iter()
        .zip(&cands)
        .map(|(ch, l)| ch.iter().map(|&c| &l[c]).collect())
        .collect();
    let series = order_poses(&model, &prep, &ranges, &chosen, &home(&ranges));
    let random_series = random_baseline(&cands, per_point, &mut rng);
    // 5. Predictions (existing poses plus the new ones).
    let mut new_rng = Rng::new(spec.seed.unwrap_or(1) ^ 0x5eed);
    let new_q: Vec<Vec<f64>> = (0..60).map(|_| random_q(&model, &mut new_rng)).collect();
    let with_existing = |s: &[Vec<Vec<f64>>]| -> Vec<Vec<Vec<f64>>> {
        s.iter()
            .zip(&existing)
            .map(|(n, e)| e.iter().chain(n).cloned().collect())
            .collect()
    };
    let priors = default_priors(&model);
    let eval = |s: &[Vec<Vec<f64>>]| {
        evaluate_design(
            &model, &nominal, s, &free, noise, tolerance, &new_q, &priors,
        )
    };
    // Predictions on exactly the poses written.
    let planned = eval(&with_existing(&series));
    let random = eval(&with_existing(&random_series));
    let tcp = tcp_sensitivity(
        &model,
        &nominal,
        &points,
        &series,
        &ranges,
        planned.new_pose_rms,
        &|p: &[f64], s: &[Vec<Vec<f64>>]| {
            evaluate_design(
                &model,
                p,
                &with_existing(s),
                &free,
                noise,
                tolerance,
                &new_q,
                &priors,
            )
            .new_pose_rms
        },
    );
    let largest_step = largest_step(&model, &series);
    let existing_design = existing
        .iter()
        .any(|s| !s.is_empty())
        .then(|| eval(&existing));
    Ok(Plan {
        candidates: cands.iter().map(Vec::len).collect(),
        model,
        nominal,
        points,
        series,
        random_series,
        existing,
        existing_design,
        verdicts: id.verdicts,
        free,
        noise,
        tolerance,
        planned,
        random,
        units,
        ranges,
        largest_step,
        fk_refused,
        tcp,
    })
}

/// Length or angle value in display units (mm, deg) with its unit name.
fn display(unit: Unit, v: f64) -> (f64, &'static str) {
    match unit {
        Unit::Metre => (v * 1e3, "mm"),
        Unit::Radian => (v.to_degrees(), "deg"),
        _ => (v, ""),
    }
}

/// Status label of a parameter in the plan: the structural verdict, or `weak` where the
/// design `d` determines it worse than the tolerance (calibrate would hold it).
fn status(plan: &Plan, d: &Design, i: usize) -> (&'static str, String) {
    if let Some(w) = d.weak.iter().find(|w| w.index == i) {
        let (v, u) = crate::format::human(w.std, plan.model.params.params[i].unit.symbol());
        let partner = w
            .partner
            .filter(|p| p.1.abs() > 0.9)
            .map(|(j, r)| {
                format!(
                    "; correlation {r:+.4} with `{}`",
                    plan.model.params.params[j].name
                )
            })
            .unwrap_or_default();
        return (
            "weak",
            format!(
                "these poses determine it only to ±{v:.4} {u} (moves the tool by ±{:.3} mm; tolerance {:.3} mm){partner}; calibrate would hold it",
                w.effect * 1e3,
                plan.tolerance * 1e3
            ),
        );
    }
    match &plan.verdicts[i] {
        Verdict::Estimated => ("estimated", String::new()),
        Verdict::Fixed => ("fixed", String::new()),
        Verdict::Unidentifiable(r) => ("unidentifiable", r.clone()),
        Verdict::Weak(r) => ("weak", r.clone()),
    }
}

/// Poses as `(series label, joint vector)` rows.
fn rows_of(series: &[Vec<Vec<f64>>]) -> Vec<(String, &Vec<f64>)> {
    series
        .iter()
        .enumerate()
        .flat_map(|(k, s)| s.iter().map(move |q| (format!("p{k}"), q)))
        .collect()
}

/// `poses.csv`: `series` + joint-name columns, radians (metres for prismatic joints).
pub fn poses_csv(plan: &Plan) -> String {
    let mut out = String::from("series");
    for n in &plan.model.joint_names {
        out.push(',');
        out.push_str(n);
    }
    out.push('\n');
    for (k, s) in plan.series.iter().enumerate() {
        for q in s {
            out.push_str(&format!("p{k}"));
            for v in q {
                out.push_str(&format!(",{v}"));
            }
            out.push('\n');
        }
    }
    out
}

fn num(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// A joint value in display units (deg; mm for prismatic joints) with the unit name.
fn joint_display(kind: crate::model::JointKind, v: f64) -> (f64, &'static str) {
    match kind {
        crate::model::JointKind::Prismatic => (v * 1e3, "mm"),
        crate::model::JointKind::Revolute => (v.to_degrees(), "deg"),
    }
}

/// The joint ranges grouped by source: `source: joint [lo, hi] unit, ...` lines.
fn ranges_lines(plan: &Plan) -> Vec<String> {
    let mut out: Vec<(RangeSource, Vec<String>)> = Vec::new();
    for ((r, name), kind) in plan
        .ranges
        .iter()
        .zip(&plan.model.joint_names)
        .zip(&plan.model.joint_kinds)
    {
        let (lo, u) = joint_display(*kind, r.lower);
        let (hi, _) = joint_display(*kind, r.upper);
        let item = format!("{name} [{lo:.1}, {hi:.1}] {u}");
        match out.iter_mut().find(|(s, _)| *s == r.source) {
            Some((_, v)) => v.push(item),
            None => out.push((r.source, vec![item])),
        }
    }
    out.into_iter()
        .map(|(s, v)| format!("{}: {}", s.describe(), v.join(", ")))
        .collect()
}

/// The largest step as text: `3.1 deg (0.054 rad) on wrist_1_joint between poses 4 and 5 of
/// p0 (poses.csv rows 4 and 5)`.
fn step_text(plan: &Plan) -> String {
    let Some(st) = plan.largest_step else {
        return "no two consecutive poses of one point".into();
    };
    let row: usize = plan.series[..st.series].iter().map(Vec::len).sum::<usize>() + st.from + 1;
    format!(
        "{:.1} deg ({:.3} rad) on {} between poses {} and {} of p{} (poses.csv rows {} and {})",
        st.size.to_degrees(),
        st.size,
        plan.model.joint_names[st.joint],
        st.from + 1,
        st.from + 2,
        st.series,
        row,
        row + 1
    )
}

/// The TCP sensitivity as text.
fn tcp_text(plan: &Plan) -> String {
    let t = &plan.tcp;
    let (lo, hi) = t.ratios.iter().fold((f64::INFINITY, 0.0f64), |(a, b), r| {
        (a.min(r.1), b.max(r.1))
    });
    let worst = t
        .worst()
        .map(|(s, r)| format!("; most with {s}: {r:.3}x"))
        .unwrap_or_default();
    format!(
        "with the TCP {:.0} mm off along each flange axis the predicted new-pose RMS is {lo:.3}-{hi:.3}x the plan's{worst}{}",
        t.shift * 1e3,
        if t.unsolved > 0 {
            format!(
                " ({} poses could not be re-solved and were kept)",
                t.unsolved
            )
        } else {
            String::new()
        }
    )
}

/// What `kincal plan` prints besides its one-line summary: the joint ranges used, the largest
/// joint step, the forward-kinematics check and the TCP sensitivity.
pub fn summary_text(plan: &Plan) -> String {
    let mut s = String::new();
    for l in ranges_lines(plan) {
        s.push_str(&format!("  joint ranges, {l}\n"));
    }
    s.push_str(&format!(
        "  largest joint step between consecutive poses of one point: {}\n",
        step_text(plan)
    ));
    s.push_str(&format!(
        "  every pose checked by forward kinematics (tolerance {:e} m, {:e} rad): {} IK solutions refused\n",
        FK_TOLERANCE.0, FK_TOLERANCE.1, plan.fk_refused
    ));
    s.push_str(&format!("  TCP guess: {}\n", tcp_text(plan)));
    s
}

/// `plan.json`.
pub fn plan_json(plan: &Plan) -> serde_json::Value {
    let params: Vec<serde_json::Value> = plan
        .model
        .params
        .params
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (st, reason) = status(plan, &plan.planned, i);
            let (st_random, _) = status(plan, &plan.random, i);
            let (planned, unit) = display(p.unit, plan.planned.std[i]);
            let (random, _) = display(p.unit, plan.random.std[i]);
            let mut row = serde_json::json!({
                "name": p.name, "status": st, "reason": reason, "unit": unit,
                "std_planned": num(planned), "std_random": num(random),
                "status_random": st_random,
            });
            if let Some(e) = &plan.existing_design {
                row["std_existing"] = num(display(p.unit, e.std[i]).0);
                row["status_existing"] = serde_json::json!(status(plan, e, i).0);
            }
            row
        })
        .collect();
    let design = |d: &Design| {
        serde_json::json!({
            "log_det": num(d.log_det),
            "observability_index": num(d.observability),
            "new_pose_rms_mm": num(d.new_pose_rms * 1e3),
            "weak": d.weak.iter().map(|w| plan.model.params.params[w.index].name.clone()).collect::<Vec<_>>(),
        })
    };
    let added: Vec<serde_json::Value> = rows_of(&plan.series)
        .into_iter()
        .map(|(s, q)| serde_json::json!({"series": s, "q": q}))
        .collect();
    let mut out = serde_json::json!({
        "points": plan.points.iter().map(|p| [p.x * 1e3, p.y * 1e3, p.z * 1e3]).collect::<Vec<_>>(),
        "poses_per_point": plan.series.first().map_or(0, Vec::len),
        "candidates_per_point": plan.candidates,
        "noise_mm": plan.noise * 1e3,
        "identifiable": plan.free.len(),
        "planned": design(&plan.planned),
        "random": design(&plan.random),
        "parameters": params,
        "existing_per_point": plan.existing.iter().map(Vec::len).collect::<Vec<_>>(),
        "added_poses": added,
        "joints": plan.model.joint_names,
        "weak_tolerance_mm": plan.tolerance * 1e3,
        "joint_ranges": plan.ranges.iter().zip(&plan.model.joint_names).zip(&plan.model.joint_kinds).map(|((r, name), kind)| {
            let (lo, unit) = joint_display(*kind, r.lower);
            serde_json::json!({"joint": name, "lower": lo, "upper": joint_display(*kind, r.upper).0,
                "unit": unit, "source": r.source.describe()})
        }).collect::<Vec<_>>(),
        "largest_step": plan.largest_step.map(|st| serde_json::json!({
            "joint": plan.model.joint_names[st.joint], "rad": st.size, "deg": st.size.to_degrees(),
            "series": format!("p{}", st.series), "from_pose": st.from + 1, "to_pose": st.from + 2,
        })),
        "fk_check": {"tolerance_m": FK_TOLERANCE.0, "tolerance_rad": FK_TOLERANCE.1, "refused": plan.fk_refused},
        "tcp_sensitivity": {
            "shift_mm": plan.tcp.shift * 1e3,
            "ratios": plan.tcp.ratios.iter().map(|(k, r)| ((*k).to_string(), num(*r))).collect::<serde_json::Map<_, _>>(),
            "worst": plan.tcp.worst().map(|(k, r)| serde_json::json!({"shift": k, "ratio": num(r)})),
            "unsolved": plan.tcp.unsolved,
        },
    });
    if let Some(e) = &plan.existing_design {
        out["existing"] = design(e);
    }
    out
}

/// `plan.md`.
pub fn plan_md(plan: &Plan) -> String {
    let mut s = String::from("# kincal plan\n\n");
    s.push_str(&format!(
        "{} fixed points x {} orientations (from {:?} candidates), pointing noise {:.3} mm per axis, {} identifiable parameters.\n\n",
        plan.points.len(),
        plan.series.first().map_or(0, Vec::len),
        plan.candidates,
        plan.noise * 1e3,
        plan.free.len()
    ));
    let added: usize = plan.series.iter().map(Vec::len).sum();
    let have: usize = plan.existing.iter().map(Vec::len).sum();
    if have > 0 {
        s.push_str(&format!(
            "Starting from {have} existing poses ({:?} per point): **add these {added}** (listed below; `poses.csv` holds only them).\n\n",
            plan.existing.iter().map(Vec::len).collect::<Vec<_>>()
        ));
    }
    let mut designs: Vec<(&str, &Design)> = Vec::new();
    if let Some(e) = &plan.existing_design {
        designs.push(("existing only", e));
    }
    designs.push(("planned", &plan.planned));
    designs.push(("random (same count)", &plan.random));
    s.push_str(&format!(
        "| |{}\n|---|{}\n",
        designs
            .iter()
            .map(|d| format!(" {} |", d.0))
            .collect::<String>(),
        "---|".repeat(designs.len())
    ));
    let row = |name: &str, f: &dyn Fn(&Design) -> String| {
        format!(
            "| {name} |{}\n",
            designs
                .iter()
                .map(|d| format!(" {} |", f(d.1)))
                .collect::<String>()
        )
    };
    s.push_str(&row("predicted new-pose RMS (mm)", &|d| {
        format!("{:.4}", d.new_pose_rms * 1e3)
    }));
    s.push_str(&row("observability index O1", &|d| {
        format!("{:.4e}", d.observability)
    }));
    s.push_str(&row("log det (angles x reach)", &|d| {
        format!("{:.2}", d.log_det)
    }));
    s.push_str(&row("weak (held by calibrate)", &|d| {
        d.weak.len().to_string()
    }));
    s.push('\n');
    s.push_str("Joint ranges (every planned joint value lies in them):\n\n");
    for l in ranges_lines(plan) {
        s.push_str(&format!("- {l}\n"));
    }
    s.push_str(&format!(
        "\nPoses in execution order (nearest neighbour, IK branch nearest the previous pose); largest joint step between consecutive poses of one point: {}.\n\n",
        step_text(plan)
    ));
    s.push_str(&format!(
        "Every pose checked by forward kinematics (tolerance {:e} m, {:e} rad): {} IK solutions refused.\n\n",
        FK_TOLERANCE.0, FK_TOLERANCE.1, plan.fk_refused
    ));
    s.push_str(&format!("TCP guess: {}.\n\n", tcp_text(plan)));
    s.push_str("| parameter | status | std planned | std random | unit |\n|---|---|---|---|---|\n");
    for (i, p) in plan.model.params.params.iter().enumerate() {
        let (st, _) = status(plan, &plan.planned, i);
        let (a, unit) = display(p.unit, plan.planned.std[i]);
        let (b, _) = display(p.unit, plan.random.std[i]);
        let f = |v: f64| {
            if v.is_nan() {
                "-".to_string()
            } else {
                format!("{v:.4}")
            }
        };
        s.push_str(&format!(
            "| {} | {st} | {} | {} | {unit} |\n",
            p.name,
            f(a),
            f(b)
        ));
    }
    let weak: Vec<(usize, String)> = plan
        .free
        .iter()
        .filter_map(|&i| match status(plan, &plan.planned, i) {
            ("weak", r) => Some((i, r)),
            _ => None,
        })
        .collect();
    if !weak.is_empty() {
        s.push_str("\nWeak with the planned poses:\n\n");
        for (i, r) in weak {
            s.push_str(&format!("- `{}`: {r}\n", plan.model.params.params[i].name));
        }
    }
    s.push_str(&format!(
        "\n## Poses to add ({added}; joint values in deg, mm for prismatic joints)\n\n| series |{}\n|---|{}\n",
        plan.model.joint_names.iter().map(|n| format!(" {n} |")).collect::<String>(),
        "---|".repeat(plan.model.joint_names.len())
    ));
    for (label, q) in rows_of(&plan.series) {
        s.push_str(&format!("| {label} |"));
        for (v, kind) in q.iter().zip(&plan.model.joint_kinds) {
            let v = match kind {
                crate::model::JointKind::Prismatic => v * 1e3,
                crate::model::JointKind::Revolute => v.to_degrees(),
            };
            s.push_str(&format!(" {v:.3} |"));
        }
        s.push('\n');
    }
    s
}

/// SVG of the predicted std per estimated parameter (mm for lengths, mrad for angles; log
/// axis), planned (blue) next to random (orange).
pub fn std_svg(plan: &Plan) -> Result<String, StdPlotError> {
    use plotters::prelude::*;
    let vals = |d: &Design| -> Vec<f64> {
        plan.free
            .iter()
            .map(|&i| d.std[i] * 1e3)
            .map(|v| if v.is_finite() { v } else { f64::NAN })
            .collect()
    };
    let (pl, ra) = (vals(&plan.planned), vals(&plan.random));
    let finite: Vec<f64> = pl
        .iter()
        .chain(&ra)
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if finite.is_empty() {
        return Err(StdPlotError::NoValues);
    }
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min) / 2.0;
    let hi = finite.iter().copied().fold(0.0, f64::max) * 2.0;
    let names: Vec<String> = plan
        .free
        .iter()
        .map(|&i| plan.model.params.params[i].name.clone())
        .collect();
    let n = names.len();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1100, 600)).into_drawing_area();
        let e = |e: &dyn std::fmt::Display| StdPlotError::Drawing(e.to_string());
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "predicted std per parameter: planned (blue) vs random (orange)",
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(170)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..n as f64, (lo..hi).log_scale())
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .y_desc("std (mm | mrad)")
            .x_labels(n.max(1))
            .x_label_formatter(&|x| {
                let k = x.floor() as usize;
                names.get(k).cloned().unwrap_or_default()
            })
            .x_label_style(
                ("sans-serif", 10)
                    .into_font()
                    .transform(FontTransform::Rotate90),
            )
            .draw()
            .map_err(|x| e(&x))?;
        let blue = RGBColor(31, 119, 180);
        let orange = RGBColor(255, 127, 14);
        for (vals, off, col) in [(&pl, 0.1, blue), (&ra, 0.5, orange)] {
            chart
                .draw_series(vals.iter().enumerate().filter(|(_, v)| v.is_finite()).map(
                    |(k, v)| {
                        Rectangle::new(
                            [(k as f64 + off, lo), (k as f64 + off + 0.4, *v)],
                            col.filled(),
                        )
                    },
                ))
                .map_err(|x| e(&x))?;
        }
        root.present().map_err(|x| e(&x))?;
    }
    Ok(svg)
}

/// What `kincal check` reports about a run's fixed-point data (see [`check`]).
#[derive(Debug, Clone)]
pub struct CheckReport {
    /// Predictions for the data's poses (same definitions as a plan).
    pub design: Design,
    /// Structurally identifiable parameters (the run's).
    pub free: Vec<usize>,
    /// Pointing noise estimated from the fit (m, per axis).
    pub noise: f64,
    /// Target on the weakest parameter's tool-point effect (m).
    pub target: f64,
    /// More orientations, from candidates like the plan's, to reach the target.
    pub extension: Extension,
    /// Their joint vectors per series (targets on the model at the estimate).
    pub added: Vec<Vec<Vec<f64>>>,
    /// The data's poses per series (point order).
    pub data: Vec<Vec<Vec<f64>>>,
    /// Parameter names.
    pub names: Vec<String>,
    /// Series labels of the data, in point order.
    pub series: Vec<String>,
}

/// `kincal check` on real data: the observability index and predicted stds of a plan for the
/// run's probe-point series (parameters `run.ident.free` at the estimate `x`, noise from its
/// residuals), and how many more orientations would bring the weakest parameter's tool-point
/// effect (`std * lever`) below `target` (m; default the run's weak tolerance). Candidates
/// are sampled at the data's fixed points (series means at `x`): with `plan`, in its approach
/// cone and keep-out plane (and its seed); without, in the cone of the data's own tool axes.
pub fn check(
    run: &crate::run::Run,
    trial: &crate::run::Outcome,
    plan: Option<&PlanFile>,
    target: Option<f64>,
) -> Result<CheckReport, PlanError> {
    let problem = &run.problem;
    if let Some(i) = problem
        .instances
        .iter()
        .find(|i| i.type_name != "probe-point")
    {
        return Err(PlanError::Observability(format!(
            "not reported (only for runs whose measurements are all probe-point; `{}` is {})",
            i.name, i.type_name
        )));
    }
    let model = &problem.model;
    let np = model.n_params();
    let p = &trial.x[..np.min(trial.x.len())];
    if p.len() != np {
        let why = "parameter vector of the wrong length";
        return Err(PlanError::Observability(why.into()));
    }
    let mut labels = Vec::new();
    let mut series: Vec<Vec<Vec<f64>>> = Vec::new();
    for (k, g) in problem.groups() {
        let inst = &problem.instances[k];
        let qs: Vec<Vec<f64>> = g
            .rows
            .iter()
            .filter_map(|&r| inst.q.get(r).map(<[f64]>::to_vec))
            .collect();
        if qs.len() >= 2 {
            labels.push(g.name.clone());
            series.push(qs);
        }
    }
    if series.is_empty() {
        let why = "no series of at least 2 poses";
        return Err(PlanError::Observability(why.into()));
    }
    let free: Vec<usize> = run.ident.free.iter().copied().filter(|&i| i < np).collect();
    let prep = model.prepare(p);
    // Pointing noise from the fit: scatter of each series' tool points about their mean. With
    // priors, from a fit without them (as calibrate weighs its priors: the final fit's scatter
    // also holds what the priors keep from fitting).
    let unconstrained = (trial.priors > 0).then(|| unconstrained_fit(run)).flatten();
    let noise_prep = unconstrained.as_ref().unwrap_or(&prep);
    let noise_dof_params = if unconstrained.is_some() {
        run.ident.free.len()
    } else {
        trial.free.len()
    };
    let (mut ss, mut rows) = (0.0, 0usize);
    let mut points = Vec::new();
    let mut axes = Vec::new();
    for s in &series {
        let pts: Vec<Vector3<f64>> = s.iter().map(|q| prep.pose(q).position).collect();
        let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let fit: Vec<Vector3<f64>> = s.iter().map(|q| noise_prep.pose(q).position).collect();
        let fit_mean = fit.iter().sum::<Vector3<f64>>() / fit.len() as f64;
        ss += fit
            .iter()
            .map(|x| (x - fit_mean).norm_squared())
            .sum::<f64>();
        rows += pts.len();
        points.push(mean);
        axes.extend(s.iter().map(|q| prep.pose(q).rotation * Vector3::z()));
    }
    let dof = (3 * (rows - series.len())).saturating_sub(noise_dof_params);
    if dof == 0 {
        let why = "no redundancy to estimate the pointing noise";
        return Err(PlanError::Observability(why.into()));
    }
    let noise = (ss / dof as f64).sqrt().max(1e-9);
    let mut new_rng = Rng::new(1 ^ 0x5eed);
    let new_q: Vec<Vec<f64>> = (0..60).map(|_| random_q(model, &mut new_rng)).collect();
    let priors: Vec<(usize, f64)> = problem
        .params
        .params
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.prior.map(|(_, s)| (i, s)))
        .collect();
    let design = evaluate_design(
        model,
        p,
        &series,
        &free,
        noise,
        run.weak.tolerance,
        &new_q,
        &priors,
    );
    let target = target.unwrap_or(run.weak.tolerance);
    let (set, seed) = check_settings(model, plan, points, &axes, &labels)?;
    let mut rng = Rng::new(seed);
    let (cands, _) = candidates(model, &prep, &set, &mut rng)?;
    let all: Vec<Vec<Vec<f64>>> = cands
        .iter()
        .zip(&series)
        .map(|(l, e)| {
            e.iter()
                .cloned()
                .chain(l.iter().map(|c| c.q.clone()))
                .collect()
        })
        .collect();
    let (jac, fixed, scale) = scaled_jacobians(model, p, &prep, &all, &free, &cands, &series);
    let lever = levers(model, p, &series, &free);
    let prior: Vec<f64> = free
        .iter()
        .map(|i| {
            priors
                .iter()
                .find(|(k, _)| k == i)
                .map_or(0.0, |(_, s)| noise * noise / (s * s))
        })
        .collect();
    let extension = extend(&jac, &fixed, &scale, &lever, noise, target, 500, &prior);
    let added = extension
        .added
        .iter()
        .zip(&cands)
        .map(|(a, l)| a.iter().map(|&c| l[c].q.clone()).collect())
        .collect();
    Ok(CheckReport {
        design,
        free,
        noise,
        target,
        extension,
        added,
        data: series,
        names: model.params.params.iter().map(|p| p.name.clone()).collect(),
        series: labels,
    })
}

/// The model of a fit of `run` without its priors (the pointing noise of [`check`] is the
/// scatter of that fit), prepared at its estimate; `None` if the estimate is too short.
fn unconstrained_fit(run: &crate::calibrate::Run) -> Option<crate::kinematics::Prepared> {
    let problem = &run.problem;
    let np = problem.model.n_params();
    let x0 = problem.params.values();
    let fp = crate::calibrate::FreeProblem {
        problem,
        free: &run.ident.free,
        base: x0.clone(),
    };
    let z0: Vec<f64> = run.ident.free.iter().map(|&i| x0[i]).collect();
    let sol = crate::solver::lm::solve(&fp, &z0, &run.lm, |_| {});
    let x = fp.expand(&sol.x);
    (x.len() >= np).then(|| problem.model.prepare(&x[..np]))
}

/// The candidate settings of [`check`] at the data's fixed points `points` (series
/// `labels`, tool axes `axes`): with `plan`, its approach cone, keep-out plane, joint ranges
/// and seed; without, the cone of the data's own tool axes. Also the seed of the sampling.
fn check_settings(
    model: &KinematicModel,
    plan: Option<&PlanFile>,
    points: Vec<Vector3<f64>>,
    axes: &[Vector3<f64>],
    labels: &[String],
) -> Result<(CandidateSettings, u64), PlanError> {
    let mean_axis = axes.iter().sum::<Vector3<f64>>();
    let data_axis = if mean_axis.norm() > 1e-9 {
        mean_axis.normalize()
    } else {
        Vector3::z()
    };
    let branches = plan
        .and_then(|f| f.spec.ik_branches)
        .unwrap_or(DEFAULT_BRANCHES)
        .clamp(1, MAX_BRANCHES);
    let (axis, cone, z_min, seed, ranges) = match plan {
        Some(f) => {
            let s = &f.spec;
            let u = s.units.clone().unwrap_or_default();
            let units = Units::parse(u.length.as_deref(), u.angle.as_deref())
                .map_err(|m| f.invalid(m.to_string()))?;
            let a = Vector3::from(s.approach.axis);
            let cone = s.approach.cone * units.angle;
            let axis_ok = a.iter().all(|v| v.is_finite()) && a.norm() > 1e-9;
            let cone_ok = cone.is_finite() && cone > 0.0 && cone <= std::f64::consts::PI;
            if !(axis_ok && cone_ok) {
                return Err(f.invalid("approach: needs a non-zero axis and a cone in (0, 180] deg"));
            }
            let ranges = joint_ranges(model, s.joint_range.as_ref(), &units)
                .map_err(|m| f.invalid(m.to_string()))?;
            (
                a.normalize(),
                cone,
                s.keep_out.as_ref().map(|k| k.z_min * units.length),
                s.seed.unwrap_or(1),
                ranges,
            )
        }
        None => {
            let spread = axes
                .iter()
                .map(|z| z.dot(&data_axis).clamp(-1.0, 1.0).acos())
                .fold(0.0, f64::max);
            (
                data_axis,
                spread.clamp(1f64.to_radians(), 90f64.to_radians()),
                None,
                1,
                joint_ranges(model, None, &Units::default())
                    .map_err(|m| PlanError::Observability(m.to_string()))?,
            )
        }
    };
    let set = CandidateSettings {
        points,
        axis,
        cone,
        z_min,
        orientations: 120,
        unit: (1e-3, "mm"),
        labels: labels
            .iter()
            .map(|l| format!("observability: the fixed point of series `{l}`"))
            .collect(),
        ranges,
        branches,
    };
    Ok((set, seed))
}

/// The text `kincal check` prints for a [`CheckReport`].
pub fn check_text(r: &CheckReport) -> String {
    let mut s = format!(
        "observability: index O1 {:.4e}, pointing noise {:.4} mm (from the fit), predicted new-pose RMS {:.4} mm\n",
        r.design.observability,
        r.noise * 1e3,
        r.design.new_pose_rms * 1e3
    );
    let name = |c: usize| r.free.get(c).map_or("?", |&i| r.names[i].as_str());
    let e = &r.extension;
    let added: usize = e.added.iter().map(Vec::len).sum();
    let per: Vec<String> = e
        .added
        .iter()
        .zip(&r.series)
        .map(|(a, l)| format!("{l} +{}", a.len()))
        .collect();
    if e.before.1 <= r.target {
        s.push_str(&format!(
            "  weakest parameter `{}` moves the tool by ±{:.4} mm: below the target {:.4} mm already\n",
            name(e.before.0),
            e.before.1 * 1e3,
            r.target * 1e3
        ));
    } else if e.reached {
        s.push_str(&format!(
            "  weakest parameter `{}` moves the tool by ±{:.4} mm; {added} more orientations ({}) would bring every parameter below {:.4} mm (weakest then `{}` ±{:.4} mm); `kincal plan` with `existing:` lists them\n",
            name(e.before.0),
            e.before.1 * 1e3,
            per.join(", "),
            r.target * 1e3,
            name(e.after.0),
            e.after.1 * 1e3
        ));
    } else {
        s.push_str(&format!(
            "  weakest parameter `{}` moves the tool by ±{:.4} mm; even {added} more orientations ({}) leave `{}` at ±{:.4} mm (target {:.4} mm): widen the cone (--plan) or add fixed points\n",
            name(e.before.0),
            e.before.1 * 1e3,
            per.join(", "),
            name(e.after.0),
            e.after.1 * 1e3,
            r.target * 1e3
        ));
    }
    s
}

/// `check_text`'s content as JSON.
pub fn check_json(r: &CheckReport) -> serde_json::Value {
    let params: Vec<serde_json::Value> = r
        .free
        .iter()
        .map(|&i| {
            serde_json::json!({"name": r.names[i], "std": num(r.design.std[i]),
                "weak": r.design.weak.iter().any(|w| w.index == i)})
        })
        .collect();
    serde_json::json!({
        "observability_index": num(r.design.observability),
        "noise_mm": r.noise * 1e3,
        "new_pose_rms_mm": num(r.design.new_pose_rms * 1e3),
        "parameters": params,
        "target_mm": r.target * 1e3,
        "weakest_mm": num(r.extension.before.1 * 1e3),
        "more_orientations": r.extension.added.iter().map(Vec::len).sum::<usize>(),
        "more_per_series": r.extension.added.iter().map(Vec::len).collect::<Vec<_>>(),
        "reached": r.extension.reached,
    })
}
