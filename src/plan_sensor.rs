//! Experiment design for a measuring sensor (`kincal plan` with a `sensor:` key): the joint
//! configurations at which a laser tracker with several reflectors on the tool should measure,
//! and which reflectors each should see.
//!
//! Method:
//! 1. *Candidates*: joint vectors drawn uniformly within the planning ranges
//!    ([`crate::plan::joint_ranges`]: the model's limits, else the nominal zero +- pi, or
//!    `joint_range:`; every written value lies in them); at each the nominal tip frame (DH frame
//!    n, no TCP) decides which features the sensor sees ([`Visibility`]; a tracker sees a
//!    reflector when the reflector's normal points at the tracker within `cone`); candidates
//!    seeing fewer than `min_targets` are dropped.
//! 2. *Jacobian* of the tracker's measured points `m = T_F (p_tip + R_tip d_t)` (the frame
//!    `T_F` the base pose in the tracker frame, `d_t` the target offsets in the tip frame) on the
//!    kinematic parameters (not `tool.*`: these measurements do not use it), the frame (a
//!    rotation vector and a translation, local) and the offsets; the analytic tip Jacobians of
//!    the model ([`crate::kinematics::Prepared::pose_jacobian`]: world-frame rotation vectors).
//! 3. *Selection*: D-optimal greedy add-one on unit-scaled columns (`log det` of the
//!    information matrix with a tiny ridge that only matters in the gauge directions: base
//!    motions the frame absorbs, tip motions the offsets absorb, which no design determines).
//! 4. *Predictions* for the planned and for as many random candidates: the rank of the
//!    information (against that of every candidate: the parameters the design determines), and
//!    the predicted RMS 3D error of a predicted target point at [`PREDICTED_CONFIGURATIONS`]
//!    fresh random configurations, `sqrt(mean trace(J C J^T))`, `C = noise^2 M^+` (a measured
//!    point is blind to the gauge directions, so the pseudo-inverse is the gauge-free answer).
//!
//! The visibility predicate is generic ([`Visibility`]: which features are seen at a tip pose),
//! so other sensors (a camera's view of its target) can plug into the same selection.

use crate::config::{RobotConfig, UnitsConfig};
use crate::kinematics::KinematicModel;
use crate::model::dh::Units;
use crate::plan::{JointRange, NOISE_RANGE, PlanError, joint_ranges, log_det};
use crate::rng::Rng;
pub use crate::simulate::sensor::FrameSpec;
use nalgebra::{DMatrix, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Fresh random configurations the predicted point error is averaged over.
pub const PREDICTED_CONFIGURATIONS: usize = 60;
/// Default half angle of the cone within which a reflector faces the tracker (deg).
pub const DEFAULT_CONE_DEG: f64 = 60.0;
/// Default number of targets a planned configuration must see.
pub const DEFAULT_MIN_TARGETS: usize = 3;
/// Random draws per requested candidate before the plan gives up.
const DRAWS_PER_CANDIDATE: usize = 50;

/// `sensor:` of a plan file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// `tracker` (the only sensor planned so far).
    #[serde(rename = "type")]
    pub kind: String,
    /// The robot base in the tracker frame.
    pub frame: FrameSpec,
    /// Target offsets in the tip frame, by label (plan length units).
    pub targets: BTreeMap<String, [f64; 3]>,
    /// The direction each reflector faces, in the tip frame (default the tip z axis).
    #[serde(default)]
    pub normals: Option<BTreeMap<String, [f64; 3]>>,
    /// Half angle of the acceptance cone (plan angle units; default 60 deg).
    #[serde(default)]
    pub cone: Option<f64>,
    /// Targets a planned configuration must see (default 3).
    #[serde(default)]
    pub min_targets: Option<usize>,
}

/// A sensor plan file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorPlanSpec {
    /// Robot model, as in run configs.
    pub robot: RobotConfig,
    /// Error model to plan for (`dh` or `full`).
    #[serde(default)]
    pub model: Option<String>,
    /// Units of the plan's numbers.
    #[serde(default)]
    pub units: Option<UnitsConfig>,
    /// The sensor.
    pub sensor: SensorSpec,
    /// Configurations to plan.
    pub poses: usize,
    /// Random candidates to choose from (default 30 per planned configuration, at least 1000).
    #[serde(default)]
    pub candidates: Option<usize>,
    /// Measurement noise, standard deviation per axis (plan length units).
    pub noise: f64,
    /// Planning range per joint name or `all` (as the fixed-point plan).
    #[serde(default)]
    pub joint_range: Option<BTreeMap<String, [f64; 2]>>,
    /// Random seed (default 1).
    #[serde(default)]
    pub seed: Option<u64>,
}

/// A loaded sensor plan file.
#[derive(Debug, Clone)]
pub struct SensorPlanFile {
    /// The file (for messages).
    pub file: PathBuf,
    /// Directory the robot paths are relative to.
    pub dir: PathBuf,
    /// Content.
    pub spec: SensorPlanSpec,
}

impl SensorPlanFile {
    /// `Some` when the plan file at `path` has a `sensor:` key (a sensor plan), parsed (unknown
    /// keys refused naming the key); `None` for a fixed-point plan.
    pub fn load_if_sensor(path: &Path) -> Result<Option<SensorPlanFile>, PlanError> {
        let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(
            |source| PlanError::Io {
                file: path.display().to_string(),
                source,
            },
        )?;
        Self::parse(&text, path)
    }

    /// [`SensorPlanFile::load_if_sensor`] of `text` as the file `path`.
    pub fn parse(text: &str, path: &Path) -> Result<Option<SensorPlanFile>, PlanError> {
        let invalid = |message: String| PlanError::Invalid {
            file: path.display().to_string(),
            message,
        };
        let value: serde_yaml::Value =
            serde_yaml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if value.get("sensor").is_none() {
            return Ok(None);
        }
        let spec: SensorPlanSpec =
            crate::input::from_yaml_str(text).map_err(|m| invalid(m.to_string()))?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        Ok(Some(SensorPlanFile {
            file: path.to_path_buf(),
            dir,
            spec,
        }))
    }

    fn invalid(&self, message: impl Into<String>) -> PlanError {
        PlanError::Invalid {
            file: self.file.display().to_string(),
            message: message.into(),
        }
    }
}

/// Which features (targets, corners) a sensor sees with the robot's tip frame at a pose (in
/// the robot base frame). The selection needs nothing else of the sensor.
pub trait Visibility {
    /// The features' labels.
    fn features(&self) -> &[String];
    /// One flag per feature: seen at tip pose `tip`.
    fn seen(&self, tip: &Isometry3<f64>) -> Vec<bool>;
}

/// A tracker's view of reflectors on the tip: a reflector is seen when its normal points at
/// the tracker (the origin of the tracker frame) within the cone.
#[derive(Debug, Clone)]
pub struct TrackerView {
    /// The robot base in the tracker frame.
    pub frame: Isometry3<f64>,
    /// Labels.
    pub labels: Vec<String>,
    /// Offsets in the tip frame (m).
    pub offsets: Vec<Vector3<f64>>,
    /// Unit normals in the tip frame.
    pub normals: Vec<Vector3<f64>>,
    /// Cosine of the cone's half angle.
    pub cos_cone: f64,
}

impl Visibility for TrackerView {
    fn features(&self) -> &[String] {
        &self.labels
    }

    fn seen(&self, tip: &Isometry3<f64>) -> Vec<bool> {
        let to_tracker = self.frame * tip;
        (self.offsets.iter().zip(&self.normals))
            .map(|(d, n)| {
                let p = to_tracker * nalgebra::Point3::from(*d);
                let towards = -p.coords;
                let n = to_tracker.rotation * n;
                towards.norm() > 0.0 && n.dot(&towards) >= self.cos_cone * towards.norm()
            })
            .collect()
    }
}

/// One configuration: the joints and which features it sees.
#[derive(Debug, Clone, PartialEq)]
pub struct Configuration {
    /// Joint values (rad, m), within the planning ranges.
    pub q: Vec<f64>,
    /// One flag per feature.
    pub seen: Vec<bool>,
}

/// Predictions for a set of configurations.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorDesign {
    /// Rank of the information matrix (parameters and combinations the poses determine).
    pub rank: usize,
    /// `log det` of the unit-scaled information matrix with the ridge.
    pub log_det: f64,
    /// Predicted RMS 3D error of a predicted target point at fresh configurations (m).
    pub predicted_rms: f64,
    /// Sightings (3D points) in the set.
    pub sightings: usize,
}

/// The result of a sensor plan.
#[derive(Debug, Clone)]
pub struct SensorPlan {
    /// Nominal kinematic model.
    pub model: KinematicModel,
    /// Planning ranges (every written joint value lies in them).
    pub ranges: Vec<JointRange>,
    /// Feature labels.
    pub features: Vec<String>,
    /// The planned configurations, in the order to measure.
    pub planned: Vec<Configuration>,
    /// Valid candidates the plan chose from.
    pub candidates: usize,
    /// Random draws made to find them.
    pub draws: usize,
    /// Rank the information of every candidate reaches.
    pub full_rank: usize,
    /// Parameters of the information matrix (kinematic without `tool.*`, frame, offsets).
    pub parameters: usize,
    /// Predictions for the planned configurations.
    pub design: SensorDesign,
    /// Predictions for as many random candidates.
    pub random: SensorDesign,
    /// Noise (m, per axis).
    pub noise: f64,
    /// Minimum targets per configuration.
    pub min_targets: usize,
    /// Cone half angle (rad).
    pub cone: f64,
    /// Units of the plan file.
    pub units: Units,
}

/// The checked request of a tracker plan.
struct TrackerRequest {
    model: KinematicModel,
    ranges: Vec<JointRange>,
    view: TrackerView,
    poses: usize,
    candidates: usize,
    noise: f64,
    min_targets: usize,
    cone: f64,
    units: Units,
    seed: u64,
}

fn vector(
    file: &SensorPlanFile,
    key: &str,
    v: [f64; 3],
    scale: f64,
) -> Result<Vector3<f64>, PlanError> {
    if !v.iter().all(|x| x.is_finite()) {
        return Err(file.invalid(format!("{key}: must be three finite numbers, got {v:?}")));
    }
    Ok(Vector3::from(v) * scale)
}

/// Check every key of `file` (errors name it) and load the robot.
fn request(file: &SensorPlanFile) -> Result<TrackerRequest, PlanError> {
    let spec = &file.spec;
    let s = &spec.sensor;
    let u = spec.units.clone().unwrap_or_default();
    let units = Units::parse(u.length.as_deref(), u.angle.as_deref())
        .map_err(|m| file.invalid(m.to_string()))?;
    let (l, a) = (units.length, units.angle);
    if s.kind != "tracker" {
        return Err(file.invalid(format!(
            "sensor.type: `{}` cannot be planned (plannable: tracker)",
            s.kind
        )));
    }
    let (_, model) =
        crate::calibrate::build_robot(&spec.robot, spec.model.as_deref(), |p| file.dir.join(p))
            .map_err(|e| match e {
                crate::calibrate::RunError::Other(m) => file.invalid(m),
                other => file.invalid(other.to_string()),
            })?;
    let ranges = joint_ranges(&model, spec.joint_range.as_ref(), &units)
        .map_err(|m| file.invalid(m.to_string()))?;
    if s.targets.is_empty() || s.targets.len() > 100 {
        return Err(file.invalid(format!(
            "sensor.targets: give 1..=100 targets `{{label: [x, y, z]}}` (tip frame), got {}",
            s.targets.len()
        )));
    }
    if let Some(extra) =
        (s.normals.iter().flat_map(|n| n.keys())).find(|k| !s.targets.contains_key(*k))
    {
        return Err(file.invalid(format!(
            "sensor.normals.{extra}: no target of that label (targets: {})",
            s.targets.keys().cloned().collect::<Vec<_>>().join(", ")
        )));
    }
    let mut view = TrackerView {
        frame: Isometry3::from_parts(
            Translation3::from(vector(file, "sensor.frame.xyz", s.frame.xyz, l)?),
            {
                let r = vector(file, "sensor.frame.rpy", s.frame.rpy, a)?;
                UnitQuaternion::from_euler_angles(r.x, r.y, r.z)
            },
        ),
        labels: Vec::new(),
        offsets: Vec::new(),
        normals: Vec::new(),
        cos_cone: 0.0,
    };
    for (label, d) in &s.targets {
        view.labels.push(label.clone());
        view.offsets
            .push(vector(file, &format!("sensor.targets.{label}"), *d, l)?);
        let key = format!("sensor.normals.{label}");
        let n = match s.normals.as_ref().and_then(|n| n.get(label)) {
            Some(n) => vector(file, &key, *n, 1.0)?,
            None => Vector3::z(),
        };
        if n.norm() < 1e-12 {
            return Err(file.invalid(format!("{key}: must be a non-zero direction")));
        }
        view.normals.push(n.normalize());
    }
    let cone = s.cone.map_or(DEFAULT_CONE_DEG.to_radians(), |c| c * a);
    if !(cone.is_finite() && cone > 0.0 && cone <= std::f64::consts::PI) {
        return Err(file.invalid(format!(
            "sensor.cone: must be in (0, 180] deg, got {} {}",
            s.cone.unwrap_or(DEFAULT_CONE_DEG),
            units.angle_name
        )));
    }
    view.cos_cone = cone.cos();
    let min_targets = s
        .min_targets
        .unwrap_or(DEFAULT_MIN_TARGETS.min(s.targets.len()));
    if min_targets == 0 || min_targets > s.targets.len() {
        return Err(file.invalid(format!(
            "sensor.min_targets: must be 1..={} (the targets given), got {min_targets}",
            s.targets.len()
        )));
    }
    if spec.poses < 2 || spec.poses > 5000 {
        return Err(file.invalid(format!("poses: must be 2..=5000, got {}", spec.poses)));
    }
    let candidates = spec.candidates.unwrap_or((30 * spec.poses).max(1000));
    if candidates < spec.poses || candidates > 200_000 {
        return Err(file.invalid(format!(
            "candidates: must be {}..=200000 (at least `poses`), got {candidates}",
            spec.poses
        )));
    }
    let noise = spec.noise * l;
    if !(noise.is_finite() && (NOISE_RANGE.0..=NOISE_RANGE.1).contains(&noise)) {
        return Err(file.invalid(format!(
            "noise: the noise (std per axis) must be in [{}, {}] {}, got {}",
            NOISE_RANGE.0 / l,
            NOISE_RANGE.1 / l,
            units.length_name,
            spec.noise
        )));
    }
    Ok(TrackerRequest {
        model,
        ranges,
        view,
        poses: spec.poses,
        candidates,
        noise,
        min_targets,
        cone,
        units,
        seed: spec.seed.unwrap_or(1),
    })
}

/// The nominal parameters with the TCP at zero (the tip frame: DH frame n).
fn tip_params(model: &KinematicModel) -> Vec<f64> {
    let mut p = model.params.nominals();
    for &k in &model.tool_params {
        p[k] = 0.0;
    }
    p
}

fn isometry(pose: &crate::kinematics::ToolPose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.position),
        UnitQuaternion::from_matrix(&pose.rotation),
    )
}

/// Joint vectors drawn uniformly in `ranges` until `wanted` see at least `min` features of
/// `view`; the configurations and the draws made (`None` when too few were found in
/// `wanted * DRAWS_PER_CANDIDATE` draws).
pub fn draw_candidates(
    model: &KinematicModel,
    ranges: &[JointRange],
    view: &dyn Visibility,
    min: usize,
    wanted: usize,
    rng: &mut Rng,
) -> (Vec<Configuration>, usize) {
    let prep = model.prepare(&tip_params(model));
    let mut out = Vec::with_capacity(wanted);
    let mut draws = 0;
    while out.len() < wanted && draws < wanted * DRAWS_PER_CANDIDATE {
        draws += 1;
        let q: Vec<f64> = ranges.iter().map(|r| rng.range(r.lower, r.upper)).collect();
        let seen = view.seen(&isometry(&prep.pose(&q)));
        if seen.iter().filter(|s| **s).count() >= min {
            out.push(Configuration { q, seen });
        }
    }
    (out, draws)
}

/// The Jacobian rows (3 per seen target) of the tracker's measured points at configuration `c`
/// over the kinematic parameters without `tool.*`, the frame (rotation vector, translation, in
/// the tracker frame) and the offsets; `all` ignores `c.seen` (every target).
pub fn tracker_jacobian(
    model: &KinematicModel,
    view: &TrackerView,
    c: &Configuration,
    all: bool,
) -> DMatrix<f64> {
    let n = model.params.len();
    let kin: Vec<usize> = (0..n).filter(|k| !model.tool_params.contains(k)).collect();
    let nt = view.labels.len();
    let cols = kin.len() + 6 + 3 * nt;
    let prep = model.prepare(&tip_params(model));
    let (mut dpos, mut drot) = (vec![0.0; 3 * n], vec![0.0; 3 * n]);
    let pose = prep.pose_jacobian(&c.q, &mut dpos, &mut drot, &mut [], &mut []);
    let rf: Matrix3<f64> = view.frame.rotation.to_rotation_matrix().into_inner();
    let targets: Vec<usize> = (0..nt).filter(|&t| all || c.seen[t]).collect();
    let mut j = DMatrix::zeros(3 * targets.len(), cols);
    for (row, &t) in targets.iter().enumerate() {
        let arm = pose.rotation * view.offsets[t];
        for (col, &k) in kin.iter().enumerate() {
            let dp = Vector3::new(dpos[k], dpos[n + k], dpos[2 * n + k]);
            let w = Vector3::new(drot[k], drot[n + k], drot[2 * n + k]);
            let d = rf * (dp + w.cross(&arm));
            j.fixed_view_mut::<3, 1>(3 * row, col).copy_from(&d);
        }
        let m = rf * (pose.position + arm);
        let f = kin.len();
        j.fixed_view_mut::<3, 3>(3 * row, f)
            .copy_from(&(-m.cross_matrix()));
        j.fixed_view_mut::<3, 3>(3 * row, f + 3)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(3 * row, f + 6 + 3 * t)
            .copy_from(&(rf * pose.rotation));
    }
    j
}

/// `log det` of a symmetric positive definite matrix (Cholesky), `-inf` when it is not.
/// The D-optimal greedy pick of `k` of the Jacobian blocks `js` (columns scaled by `scale`,
/// ridge `ridge`): each step adds the block that raises `log det M` most,
/// `log det(I + J M^-1 J^T)`. Returns the chosen indices in the order picked.
pub fn greedy_d_optimal(js: &[DMatrix<f64>], scale: &[f64], ridge: f64, k: usize) -> Vec<usize> {
    let n = scale.len();
    let scaled: Vec<DMatrix<f64>> = (js.iter())
        .map(|j| {
            let mut j = j.clone();
            for (c, s) in scale.iter().enumerate() {
                j.column_mut(c).scale_mut(1.0 / s);
            }
            j
        })
        .collect();
    let mut m = DMatrix::identity(n, n) * ridge;
    let mut taken = vec![false; js.len()];
    let mut order = Vec::with_capacity(k);
    for _ in 0..k.min(js.len()) {
        let Some(minv) = m.clone().try_inverse() else {
            break;
        };
        let best = (0..scaled.len())
            .filter(|&i| !taken[i])
            .map(|i| {
                let j = &scaled[i];
                let g = DMatrix::identity(j.nrows(), j.nrows()) + j * &minv * j.transpose();
                (i, log_det(&g))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((i, _)) = best else { break };
        taken[i] = true;
        order.push(i);
        m += scaled[i].tr_mul(&scaled[i]);
    }
    order
}

/// The information `sum J^T J` of blocks `js`.
fn information(js: &[&DMatrix<f64>], n: usize) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(n, n);
    for j in js {
        m += j.tr_mul(j);
    }
    m
}

/// Predictions of a design with information `m` (unscaled), `scale`, `ridge` and `eval`
/// Jacobians of fresh configurations (every target).
fn predict(
    m: &DMatrix<f64>,
    scale: &[f64],
    ridge: f64,
    eval: &[DMatrix<f64>],
    noise: f64,
    sightings: usize,
) -> SensorDesign {
    let n = scale.len();
    let ms = DMatrix::from_fn(n, n, |r, c| m[(r, c)] / (scale[r] * scale[c]));
    let svd = ms.clone().svd(false, false);
    let top = svd.singular_values.max();
    let rank = (svd.singular_values.iter())
        .filter(|s| **s > 1e-9 * top)
        .count();
    let log_det = log_det(&(ms.clone() + DMatrix::identity(n, n) * ridge));
    // the pseudo-inverse on the rank found, back in unscaled units
    let pinv = ms
        .pseudo_inverse(1e-9 * top)
        .unwrap_or_else(|_| DMatrix::zeros(n, n));
    let c = DMatrix::from_fn(n, n, |r, k| pinv[(r, k)] / (scale[r] * scale[k])) * (noise * noise);
    let (mut sum, mut points) = (0.0, 0usize);
    for j in eval {
        sum += (j * &c * j.transpose()).trace();
        points += j.nrows() / 3;
    }
    SensorDesign {
        rank,
        log_det,
        predicted_rms: (sum / points.max(1) as f64).sqrt(),
        sightings,
    }
}

/// Order `chosen` configurations greedily by nearest neighbour from the first picked (shorter
/// moves between consecutive measurements).
fn order_nearest(configs: Vec<Configuration>) -> Vec<Configuration> {
    let mut left = configs;
    let mut out = Vec::with_capacity(left.len());
    if left.is_empty() {
        return out;
    }
    out.push(left.remove(0));
    while !left.is_empty() {
        let last = &out[out.len() - 1].q;
        let d = |c: &Configuration| -> f64 {
            c.q.iter()
                .zip(last)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        let (i, _) = (left.iter().enumerate())
            .min_by(|a, b| d(a.1).total_cmp(&d(b.1)))
            .unwrap_or((0, &left[0]));
        out.push(left.remove(i));
    }
    out
}

/// Plan a tracker experiment ([module docs](self)).
pub fn run(file: &SensorPlanFile) -> Result<SensorPlan, PlanError> {
    let r = request(file)?;
    let mut rng = Rng::new(r.seed);
    let (cands, draws) = draw_candidates(
        &r.model,
        &r.ranges,
        &r.view,
        r.min_targets,
        r.candidates,
        &mut rng,
    );
    if cands.len() < r.poses {
        return Err(file.invalid(format!(
            "sensor: only {} of {draws} random configurations within the joint ranges see {} targets (`sensor.min_targets`) within the cone of {:.0} deg (`sensor.cone`), fewer than the {} `poses` asked; widen the cone, lower min_targets, check `sensor.frame` (the tracker must face the robot) and `sensor.normals`",
            cands.len(),
            r.min_targets,
            r.cone.to_degrees(),
            r.poses
        )));
    }
    let js: Vec<DMatrix<f64>> = (cands.iter())
        .map(|c| tracker_jacobian(&r.model, &r.view, c, false))
        .collect();
    let n = js[0].ncols();
    let all = information(&js.iter().collect::<Vec<_>>(), n);
    let scale: Vec<f64> = (0..n)
        .map(|c| {
            let s = (all[(c, c)] / cands.len() as f64).sqrt();
            if s > 0.0 { s } else { 1.0 }
        })
        .collect();
    // per-pose unit-scaled information has diagonal 1 on average: a tiny ridge
    let ridge = 1e-8;
    let order = greedy_d_optimal(&js, &scale, ridge, r.poses);
    let eval_configs: Vec<Configuration> = (0..PREDICTED_CONFIGURATIONS)
        .map(|_| Configuration {
            q: r.ranges
                .iter()
                .map(|g| rng.range(g.lower, g.upper))
                .collect(),
            seen: Vec::new(),
        })
        .collect();
    let eval: Vec<DMatrix<f64>> = (eval_configs.iter())
        .map(|c| tracker_jacobian(&r.model, &r.view, c, true))
        .collect();
    let rows = |idx: &[usize]| idx.iter().map(|&i| js[i].nrows() / 3).sum::<usize>();
    let planned_idx = order.clone();
    let random_idx: Vec<usize> = (0..r.poses).collect();
    let design = predict(
        &information(&planned_idx.iter().map(|&i| &js[i]).collect::<Vec<_>>(), n),
        &scale,
        ridge,
        &eval,
        r.noise,
        rows(&planned_idx),
    );
    let random = predict(
        &information(&random_idx.iter().map(|&i| &js[i]).collect::<Vec<_>>(), n),
        &scale,
        ridge,
        &eval,
        r.noise,
        rows(&random_idx),
    );
    let full = predict(&all, &scale, ridge, &eval[..1], r.noise, 0);
    let planned = order_nearest(order.iter().map(|&i| cands[i].clone()).collect());
    Ok(SensorPlan {
        model: r.model,
        ranges: r.ranges,
        features: r.view.labels.clone(),
        planned,
        candidates: cands.len(),
        draws,
        full_rank: full.rank,
        parameters: n,
        design,
        random,
        noise: r.noise,
        min_targets: r.min_targets,
        cone: r.cone,
        units: r.units,
    })
}

/// `poses.csv`: `pose` + joint-name columns (rad, m for prismatic joints) + one column per
/// target, `1` when it is expected visible, else `0`.
pub fn poses_csv(plan: &SensorPlan) -> String {
    let mut out = String::from("pose");
    for n in plan.model.joint_names.iter().chain(&plan.features) {
        out.push(',');
        out.push_str(n);
    }
    out.push('\n');
    for (k, c) in plan.planned.iter().enumerate() {
        out.push_str(&format!("c{k}"));
        for v in &c.q {
            out.push_str(&format!(",{v}"));
        }
        for s in &c.seen {
            out.push_str(if *s { ",1" } else { ",0" });
        }
        out.push('\n');
    }
    out
}

fn seen_counts(plan: &SensorPlan) -> Vec<usize> {
    (0..plan.features.len())
        .map(|t| plan.planned.iter().filter(|c| c.seen[t]).count())
        .collect()
}

fn design_json(d: &SensorDesign) -> serde_json::Value {
    serde_json::json!({
        "rank": d.rank,
        "log_det": if d.log_det.is_finite() { serde_json::json!(d.log_det) } else { serde_json::Value::Null },
        "predicted_rms_mm": d.predicted_rms * 1e3,
        "sightings": d.sightings,
    })
}

/// `plan.json` (SI, lengths of the predictions in mm as named).
pub fn plan_json(plan: &SensorPlan) -> serde_json::Value {
    let seen: serde_json::Map<String, serde_json::Value> = (plan.features.iter())
        .zip(seen_counts(plan))
        .map(|(f, n)| (f.clone(), serde_json::json!(n)))
        .collect();
    serde_json::json!({
        "sensor": "tracker",
        "configurations": plan.planned.len(),
        "candidates": plan.candidates,
        "draws": plan.draws,
        "min_targets": plan.min_targets,
        "cone_deg": plan.cone.to_degrees(),
        "noise_mm": plan.noise * 1e3,
        "parameters": plan.parameters,
        "rank_of_all_candidates": plan.full_rank,
        "planned": design_json(&plan.design),
        "random": design_json(&plan.random),
        "seen_per_target": seen,
        "joint_ranges": plan.ranges.iter().zip(&plan.model.joint_names).map(|(r, n)| serde_json::json!({
            "joint": n, "lower": r.lower, "upper": r.upper, "source": r.source.describe()
        })).collect::<Vec<_>>(),
    })
}

/// The terminal summary and the head of plan.md.
pub fn summary_text(plan: &SensorPlan) -> String {
    let seen: Vec<String> = (plan.features.iter())
        .zip(seen_counts(plan))
        .map(|(f, n)| format!("{f} {n}"))
        .collect();
    format!(
        "planned {} tracker configurations (from {} candidates seeing >= {} targets within {:.0} deg): predicted RMS of a predicted target point {:.4} mm at {:.4} mm noise (random candidates {:.4} mm); rank {} of {} (every candidate: {}); sightings per target: {}\n",
        plan.planned.len(),
        plan.candidates,
        plan.min_targets,
        plan.cone.to_degrees(),
        plan.design.predicted_rms * 1e3,
        plan.noise * 1e3,
        plan.random.predicted_rms * 1e3,
        plan.design.rank,
        plan.parameters,
        plan.full_rank,
        seen.join(", ")
    )
}

/// `plan.md`.
pub fn plan_md(plan: &SensorPlan) -> String {
    let mut s = String::from("# Tracker plan\n\n");
    s.push_str(&summary_text(plan));
    s.push_str(
        "\nThe rank counts the parameters and combinations the configurations determine; the frame absorbs the base motions and the offsets the tip motions, which no plan determines (the gauges of `calibrate`).\n\n",
    );
    s.push_str("| | planned | random |\n|---|---:|---:|\n");
    s.push_str(&format!(
        "| predicted RMS of a predicted point (mm) | {:.4} | {:.4} |\n| rank | {} | {} |\n| log det (unit-scaled) | {:.2} | {:.2} |\n| sightings | {} | {} |\n",
        plan.design.predicted_rms * 1e3,
        plan.random.predicted_rms * 1e3,
        plan.design.rank,
        plan.random.rank,
        plan.design.log_det,
        plan.random.log_det,
        plan.design.sightings,
        plan.random.sightings
    ));
    s.push_str("\n## Joint ranges\n\n| joint | lower | upper | from |\n|---|---:|---:|---|\n");
    for (r, n) in plan.ranges.iter().zip(&plan.model.joint_names) {
        s.push_str(&format!(
            "| {n} | {:.4} | {:.4} | {} |\n",
            r.lower,
            r.upper,
            r.source.describe()
        ));
    }
    s
}

/// Write poses.csv, plan.json and plan.md into `out`.
pub fn write(plan: &SensorPlan, out: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    let json = serde_json::to_string_pretty(&plan_json(plan)).map_err(std::io::Error::other)?;
    for (name, text) in [
        ("poses.csv", poses_csv(plan)),
        ("plan.json", json),
        ("plan.md", plan_md(plan)),
    ] {
        crate::io::write_atomic(&out.join(name), text.as_bytes())?;
    }
    Ok(())
}
