//! `kincal simulate`: synthetic fixed-point experiments with a known truth.
//!
//! A spec names the nominal robot, how the true robot differs (an explicit true DH table or
//! a random perturbation of every parameter), the true probe tip, the fixed points, the
//! poses per point and their orientation spread, and the pointing and encoder noise. The
//! joint vectors are found by inverse kinematics on the *true* model, so a calibration of the
//! nominal model should recover the truth.
//!
//! With `poses: poses.csv` (the file `kincal plan` writes) the experiment is the plan's:
//! per series, the fixed point is the true robot's tool point averaged over the planned joint
//! vectors (the point the plan aims at, as the true robot sees it) and each pose is IK on the
//! true model to that point (plus pointing noise) in the orientation the planned joints give
//! the true flange, seeded at the planned joints (plus encoder noise): plan -> simulate ->
//! calibrate is one loop, the recorded joints within a hair of the planned ones.

use crate::config::{RobotConfig, UnitsConfig};
use crate::ik::{self, Target};
use crate::kinematics::KinematicModel;
use crate::model::DhModel;
use crate::model::dh::Units;
pub use crate::rng::Rng;
use nalgebra::{Rotation3, Vector3};
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub mod camera;
pub mod sensor;

/// `truth:` of a spec.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct TruthSpec {
    /// An explicit true DH table (same joints as the nominal one).
    #[serde(default)]
    pub dh: Option<PathBuf>,
    /// Standard deviation of the length perturbation (spec length units).
    #[serde(default)]
    pub length: Option<f64>,
    /// Standard deviation of the angle perturbation (spec angle units).
    #[serde(default)]
    pub angle: Option<f64>,
}

/// An optional known distance between two points of the simulated tool.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DistanceSpec {
    /// Indices of the two points.
    pub between: [usize; 2],
}

/// A simulation spec.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Nominal robot (what the generated config calibrates).
    pub robot: RobotConfig,
    /// Error model of the truth perturbation and the generated config.
    #[serde(default)]
    pub model: Option<String>,
    /// Units of the spec's numbers.
    #[serde(default)]
    pub units: Option<UnitsConfig>,
    /// How the true robot differs.
    #[serde(default)]
    pub truth: TruthSpec,
    /// True probe tip in the flange frame (the target of a single-target tracker; not used
    /// by several targets or a pose sensor).
    #[serde(default)]
    pub tool: Option<[f64; 3]>,
    /// A tracker or pose sensor at random configurations instead of fixed points
    /// ([`sensor`]).
    #[serde(default)]
    pub sensor: Option<sensor::SensorSpec>,
    /// Number of fixed points, placed at random reachable spots.
    #[serde(default)]
    pub points: Option<usize>,
    /// Explicit fixed points in the base frame (instead of `points`).
    #[serde(default)]
    pub point_list: Option<Vec<[f64; 3]>>,
    /// Poses per point (not with `poses`).
    #[serde(default)]
    pub poses_per_point: Option<usize>,
    /// Largest tilt of the tool orientation around each point's mean orientation (angle units;
    /// not with `poses`).
    #[serde(default)]
    pub orientation_spread: Option<f64>,
    /// A plan's `poses.csv` (relative to the spec; radians): the experiment at those poses
    /// instead of `points`/`point_list`/`poses_per_point`/`orientation_spread` (module doc).
    #[serde(default)]
    pub poses: Option<PathBuf>,
    /// Pointing noise: standard deviation per axis of the tip position (length units).
    #[serde(default)]
    pub pointing_noise: f64,
    /// Encoder noise: standard deviation per joint (angle units; length units for prismatic).
    #[serde(default)]
    pub encoder_noise: f64,
    /// Seed of the random generator.
    #[serde(default)]
    pub seed: u64,
    /// Add a known distance between two of the points to the generated config.
    #[serde(default)]
    pub distance: Option<DistanceSpec>,
}

/// Recorded joint vectors: per series, per pose.
pub type SeriesData = Vec<Vec<Vec<f64>>>;

/// A generated experiment.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The nominal model.
    pub model: KinematicModel,
    /// True kinematic parameters (tool included).
    pub truth: Vec<f64>,
    /// Recorded joint vectors per series.
    pub series: SeriesData,
    /// The true fixed points.
    pub points: Vec<Vector3<f64>>,
    /// The nominal DH table, if the robot is DH.
    pub nominal_dh: Option<DhModel>,
    /// The sensor's sightings and truth (`sensor:` specs; then `series` and `points` are
    /// empty).
    pub sensor: Option<sensor::SensorData>,
}

/// Why an experiment cannot be generated; each names the spec key or the poses file.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// `units:` are not known unit names.
    #[error("{0}")]
    Units(String),
    /// The robot does not load.
    #[error(transparent)]
    Robot(Box<crate::calibrate::RunError>),
    /// `truth.dh:` does not load.
    #[error(transparent)]
    TruthDh(Box<crate::model::ModelError>),
    /// A key of the spec is missing, out of range or contradicts another.
    #[error("{key}: {message}")]
    Spec {
        /// The key (`points`, `poses_per_point`, `truth.dh`, ...).
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A fixed point cannot be reached in `poses_per_point` orientations.
    #[error("could not reach the point {point:?} in enough orientations; lower orientation_spread")]
    Orientations {
        /// The point (m).
        point: Vector3<f64>,
    },
    /// `poses:` does not read.
    #[error("poses: {0}")]
    PosesData(Box<crate::data::csv::DataError>),
    /// `poses:` cannot be used (the file is named).
    #[error("poses: {}: {message}", file.display())]
    Poses {
        /// The poses file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The true robot cannot reproduce a planned pose (the row is named).
    #[error(
        "poses: {at} (series `{series}`): the true robot cannot put the tool on the series' point in that orientation within its joint limits"
    )]
    PoseUnreachable {
        /// `file:line` of the row.
        at: String,
        /// The series.
        series: String,
    },
}

fn spec_error(key: &'static str, message: impl Into<String>) -> SimulateError {
    SimulateError::Spec {
        key,
        message: message.into(),
    }
}

/// The length and angle units of a spec.
fn spec_units(spec: &Spec) -> Result<Units, SimulateError> {
    let u = spec.units.clone().unwrap_or_default();
    Units::parse(u.length.as_deref(), u.angle.as_deref())
        .map_err(|e| SimulateError::Units(e.to_string()))
}

/// Generate an experiment from a spec (paths relative to `dir`).
pub fn generate(spec: &Spec, dir: &Path) -> Result<Experiment, SimulateError> {
    let units = spec_units(spec)?;
    let resolve = |p: &Path| {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            dir.join(p)
        }
    };
    let (source, model) =
        crate::calibrate::build_robot(&spec.robot, spec.model.as_deref(), resolve)
            .map_err(|e| SimulateError::Robot(Box::new(e)))?;
    let nominal_dh = match source {
        crate::run::RobotSource::Dh(dh) => Some(dh),
        crate::run::RobotSource::Urdf(_) => None,
    };
    if let Some(p) = &spec.poses {
        for (key, given) in [
            ("points", spec.points.is_some()),
            ("point_list", spec.point_list.is_some()),
            ("poses_per_point", spec.poses_per_point.is_some()),
            ("orientation_spread", spec.orientation_spread.is_some()),
        ] {
            if given {
                return Err(spec_error(
                    key,
                    format!(
                        "not used with `poses: {}` (the plan's poses give the points and orientations)",
                        p.display()
                    ),
                ));
            }
        }
    }
    if let Some(s) = &spec.sensor {
        return generate_sensor(spec, s, model, nominal_dh, units, &resolve);
    }
    match (spec.points, &spec.point_list) {
        (Some(0), _) => {
            let why = "needs at least 1 fixed point (0 would write no data)";
            return Err(spec_error("points", why));
        }
        (_, Some(l)) if l.is_empty() => {
            return Err(spec_error(
                "point_list",
                "is empty (it would write no data)",
            ));
        }
        (Some(_), Some(_)) => {
            let why = "give one of them, not both";
            return Err(spec_error("points/point_list", why));
        }
        (Some(k), None) if k > 10_000 => {
            let why = format!("{k} fixed points is more than the 10000 supported");
            return Err(spec_error("points", why));
        }
        _ => {}
    }
    if spec.poses.is_none() {
        let missing = "missing (or `poses:` a plan's poses.csv)";
        let ppp = (spec.poses_per_point).ok_or_else(|| spec_error("poses_per_point", missing))?;
        if ppp > 100_000 {
            let why = format!("{ppp} is more than the 100000 supported");
            return Err(spec_error("poses_per_point", why));
        }
        if ppp < 2 {
            return Err(spec_error("poses_per_point", "needs at least 2"));
        }
        if spec.orientation_spread.is_none() {
            return Err(spec_error("orientation_spread", missing));
        }
    }
    for (k, v) in [
        ("pointing_noise", spec.pointing_noise),
        ("encoder_noise", spec.encoder_noise),
        ("orientation_spread", spec.orientation_spread.unwrap_or(0.0)),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(spec_error(k, "must be a non-negative number"));
        }
    }
    let tool = spec
        .tool
        .ok_or_else(|| spec_error("tool", "missing (the true probe tip)"))?;
    let mut rng = Rng::new(spec.seed);
    let truth = true_parameters(spec, &model, tool, units, &mut rng, &resolve)?;
    let (series, points) = match &spec.poses {
        Some(p) => planned_poses(spec, &model, &truth, &mut rng, &resolve(p))?,
        None => generate_poses(spec, &model, &truth, &mut rng)?,
    };
    Ok(Experiment {
        model,
        truth,
        series,
        points,
        nominal_dh,
        sensor: None,
    })
}

/// A sensor experiment ([`sensor`]): the fixed-point keys are refused, the truth drawn as for
/// fixed points, the sightings generated.
fn generate_sensor(
    spec: &Spec,
    s: &sensor::SensorSpec,
    model: KinematicModel,
    nominal_dh: Option<DhModel>,
    units: Units,
    resolve: &dyn Fn(&Path) -> PathBuf,
) -> Result<Experiment, SimulateError> {
    for (key, given) in [
        ("points", spec.points.is_some()),
        ("point_list", spec.point_list.is_some()),
        ("poses_per_point", spec.poses_per_point.is_some()),
        ("orientation_spread", spec.orientation_spread.is_some()),
        ("poses", spec.poses.is_some()),
        ("distance", spec.distance.is_some()),
        ("pointing_noise", spec.pointing_noise != 0.0),
    ] {
        if given {
            let why = "not used with `sensor:` (use sensor.configurations and sensor.noise)";
            return Err(spec_error(key, why));
        }
    }
    let single = s.kind == "tracker" && s.targets.is_none();
    if s.kind == "camera" && spec.tool.is_some() {
        let why = "not used by a camera (the camera and the target hang on the tip frame)";
        return Err(spec_error("tool", why));
    }
    let tool = match spec.tool {
        Some(t) => t,
        None if single => {
            let why = "missing: a single-target tracker sees the target at the tool (or give sensor.targets)";
            return Err(spec_error("tool", why));
        }
        None => [0.0; 3],
    };
    if !(spec.encoder_noise.is_finite() && spec.encoder_noise >= 0.0) {
        return Err(spec_error("encoder_noise", "must be a non-negative number"));
    }
    let mut rng = Rng::new(spec.seed);
    let truth = true_parameters(spec, &model, tool, units, &mut rng, resolve)?;
    let data = sensor::generate(
        s,
        &model,
        &truth,
        (units.length, units.angle),
        spec.encoder_noise,
        &mut rng,
    )?;
    Ok(Experiment {
        model,
        truth,
        series: Vec::new(),
        points: Vec::new(),
        nominal_dh,
        sensor: Some(data),
    })
}

/// The true kinematic parameters: the nominal, or `truth.dh`, plus the random perturbation,
/// with the tool at `tool` (spec units).
fn true_parameters(
    spec: &Spec,
    model: &KinematicModel,
    tool: [f64; 3],
    units: Units,
    rng: &mut Rng,
    resolve: &dyn Fn(&Path) -> PathBuf,
) -> Result<Vec<f64>, SimulateError> {
    let (l, a) = (units.length, units.angle);
    let mut truth = model.params.nominals();
    if let Some(p) = &spec.truth.dh {
        let t = DhModel::load(&resolve(p)).map_err(|e| SimulateError::TruthDh(Box::new(e)))?;
        let (_, idx) = (model.dh.as_ref())
            .ok_or_else(|| spec_error("truth.dh", "needs a DH robot and `model: dh`"))?;
        if t.rows.len() != idx.len() {
            let why = format!("{} joints, the robot has {}", t.rows.len(), idx.len());
            return Err(spec_error("truth.dh", why));
        }
        for (row, i) in t.rows.iter().zip(idx) {
            truth[i[0]] = row.theta;
            truth[i[1]] = row.d;
            truth[i[2]] = row.a;
            truth[i[3]] = row.alpha;
        }
    }
    let (sl, sa) = (
        spec.truth.length.unwrap_or(0.0) * l,
        spec.truth.angle.unwrap_or(0.0) * a,
    );
    for (i, p) in model.params.params.iter().enumerate() {
        let s = match p.unit {
            crate::params::Unit::Metre => sl,
            crate::params::Unit::Radian => sa,
            _ => 0.0,
        };
        truth[i] += s * rng.normal();
    }
    for c in 0..3 {
        truth[model.tool_params[c]] = tool[c] * l;
    }
    Ok(truth)
}

/// Poses of an experiment above which [`generate_poses`] draws the series in parallel, each
/// from its own random stream seeded from the main one (below: one stream through all).
pub const PARALLEL_POSES: usize = 100_000;

/// Joint vectors of a fixed-point experiment on the true parameters `truth` of `model`:
/// per series the recorded joint vectors, and the true fixed points.
pub fn generate_poses(
    spec: &Spec,
    model: &KinematicModel,
    truth: &[f64],
    rng: &mut Rng,
) -> Result<(SeriesData, Vec<Vector3<f64>>), SimulateError> {
    let units = spec_units(spec)?;
    let (l, a) = (units.length, units.angle);
    let prep = model.prepare(truth);
    let n = model.dof();
    let axis_only = n < 6;
    let random_q = |rng: &mut Rng| -> Vec<f64> {
        model
            .limits
            .iter()
            .map(|(lo, hi)| {
                let lo = lo.unwrap_or(-std::f64::consts::PI).max(-2.5);
                let hi = hi.unwrap_or(std::f64::consts::PI).min(2.5);
                rng.range(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
            })
            .collect()
    };
    // Fixed points: explicit, or centres of random reachable poses.
    let mut centres: Vec<(Vector3<f64>, nalgebra::Matrix3<f64>, Vec<f64>)> = Vec::new();
    let reach: f64 = {
        let mut r: f64 = 0.0;
        for _ in 0..200 {
            r = r.max(prep.pose(&random_q(rng)).position.norm());
        }
        r
    };
    if let Some(list) = &spec.point_list {
        for p in list {
            let target = Vector3::from(*p) * l;
            let mut found = None;
            for _ in 0..200 {
                let q = random_q(rng);
                let pose = prep.pose(&q);
                let t = Target {
                    position: target,
                    rotation: pose.rotation,
                    axis_only: true,
                };
                if let Ok(qs) = ik::solve(&prep, &model.limits, &t, &q) {
                    found = Some((target, prep.pose(&qs).rotation, qs));
                    break;
                }
            }
            centres.push(found.ok_or_else(|| {
                let why = format!("{p:?} is not reachable by the true robot");
                spec_error("point_list", why)
            })?);
        }
    } else {
        let k = spec.points.unwrap_or(3);
        // Spacing 0.15 reach for up to 20 points, shrinking as k^(-1/3) above (the same
        // volume holds more points: 1000 points are 4 cm apart on a UR10e).
        let spacing = 0.15 * reach * (20.0 / k.max(20) as f64).cbrt();
        let mut tries = 0;
        while centres.len() < k {
            tries += 1;
            if tries > 10_000 + 100 * k {
                let why = "could not place the fixed points (robot too small?)";
                return Err(spec_error("points", why));
            }
            let q = random_q(rng);
            let pose = prep.pose(&q);
            let p = pose.position;
            let radial = (p.x * p.x + p.y * p.y).sqrt();
            if radial < 0.25 * reach || p.norm() > 0.85 * reach {
                continue;
            }
            if centres.iter().any(|c| (c.0 - p).norm() < spacing) {
                continue;
            }
            centres.push((p, pose.rotation, q));
        }
    }
    let spread = spec.orientation_spread.unwrap_or(0.0) * a;
    let poses_per_point = spec.poses_per_point.unwrap_or(0);
    let one_series = |p: &Vector3<f64>,
                      r0: &nalgebra::Matrix3<f64>,
                      q0: &[f64],
                      rng: &mut Rng|
     -> Result<Vec<Vec<f64>>, SimulateError> {
        let mut rows = Vec::with_capacity(poses_per_point);
        let mut tries = 0;
        while rows.len() < poses_per_point {
            tries += 1;
            if tries > 200 * poses_per_point {
                return Err(SimulateError::Orientations { point: *p });
            }
            // random tilt: axis uniform on the sphere, angle uniform in [spread/3, spread]
            let ang = rng.range(spread / 3.0, spread.max(1e-9));
            let r = Rotation3::from_scaled_axis(rng.unit() * ang).into_inner() * r0;
            let noise =
                Vector3::new(rng.normal(), rng.normal(), rng.normal()) * spec.pointing_noise * l;
            let t = Target {
                position: p + noise,
                rotation: r,
                axis_only,
            };
            let Ok(q) = ik::solve(&prep, &model.limits, &t, q0) else {
                continue;
            };
            let qn: Vec<f64> = q
                .iter()
                .map(|v| v + spec.encoder_noise * a * rng.normal())
                .collect();
            let inside = qn
                .iter()
                .zip(&model.limits)
                .all(|(v, (lo, hi))| lo.is_none_or(|lo| *v >= lo) && hi.is_none_or(|hi| *v <= hi));
            if inside {
                rows.push(qn);
            }
        }
        Ok(rows)
    };
    let series: Vec<Vec<Vec<f64>>> = if centres.len() * poses_per_point <= PARALLEL_POSES {
        // one random stream through every series (the experiments of the tests and examples)
        let mut series = Vec::new();
        for (p, r0, q0) in &centres {
            series.push(one_series(p, r0, q0, rng)?);
        }
        series
    } else {
        // large experiments: one stream per series seeded from the main one, the series in
        // parallel (rayon): the same data for any thread count
        use rayon::prelude::*;
        let seeds: Vec<u64> = centres.iter().map(|_| rng.next_u64()).collect();
        centres
            .par_iter()
            .zip(seeds)
            .map(|((p, r0, q0), seed)| one_series(p, r0, q0, &mut Rng::new(seed)))
            .collect::<Result<_, _>>()?
    };
    Ok((series, centres.iter().map(|c| c.0).collect()))
}

/// A CSV of the model's joint vectors (a `series` column, joints by name, no limit check: the
/// caller checks the values): plan's `existing:` poses, simulate's `poses:`.
pub fn read_joint_csv(
    path: &Path,
    model: &KinematicModel,
) -> Result<crate::data::csv::JointData, crate::data::csv::DataError> {
    let no_limits = vec![(None, None); model.limits.len()];
    let opts = crate::data::csv::CsvOptions {
        prismatic: (model.joint_kinds.iter())
            .map(|k| *k == crate::model::JointKind::Prismatic)
            .collect(),
        ..Default::default()
    };
    crate::data::csv::load_csv(path, &model.joint_names, &no_limits, &opts)
}

/// The experiment at a plan's poses (`poses:`, see the module doc): per series the true fixed
/// point and the recorded joint vectors. Errors name the file and the row.
pub fn planned_poses(
    spec: &Spec,
    model: &KinematicModel,
    truth: &[f64],
    rng: &mut Rng,
    path: &Path,
) -> Result<(SeriesData, Vec<Vector3<f64>>), SimulateError> {
    let units = spec_units(spec)?;
    let (l, a) = (units.length, units.angle);
    let f = path.display();
    let data = read_joint_csv(path, model).map_err(|e| SimulateError::PosesData(Box::new(e)))?;
    let bad = |message: String| SimulateError::Poses {
        file: path.to_path_buf(),
        message,
    };
    let groups = data.table.groups();
    if groups.is_empty() {
        return Err(bad("no poses".into()));
    }
    if data.q.len() > 1_000_000 {
        let n = data.q.len();
        return Err(bad(format!(
            "{n} rows is more than a plan (at most 1000000 rows)"
        )));
    }
    let prep = model.prepare(truth);
    let axis_only = model.dof() < 6;
    let mut series = Vec::with_capacity(groups.len());
    let mut points = Vec::with_capacity(groups.len());
    for (name, rows) in &groups {
        if rows.len() < 2 {
            return Err(bad(format!(
                "series `{name}` has {} pose; a fixed point needs at least 2",
                rows.len()
            )));
        }
        let point = rows
            .iter()
            .map(|&r| prep.pose(&data.q[r]).position)
            .sum::<Vector3<f64>>()
            / rows.len() as f64;
        let mut out = Vec::with_capacity(rows.len());
        for &r in rows {
            let q0 = &data.q[r];
            let noise =
                Vector3::new(rng.normal(), rng.normal(), rng.normal()) * spec.pointing_noise * l;
            let t = Target {
                position: point + noise,
                rotation: prep.pose(q0).rotation,
                axis_only,
            };
            let at = data
                .table
                .origin
                .get(r)
                .map_or_else(|| format!("{f}: row {}", r + 1), |o| o.to_string());
            let q = ik::solve(&prep, &model.limits, &t, q0)
                .ok()
                .filter(|q| {
                    let (p, a) = ik::miss(&prep, q, &t);
                    p <= 1e-9 && a <= 1e-9
                })
                .ok_or_else(|| SimulateError::PoseUnreachable {
                    at,
                    series: name.clone(),
                })?;
            out.push(
                q.iter()
                    .map(|v| v + spec.encoder_noise * a * rng.normal())
                    .collect(),
            );
        }
        series.push(out);
        points.push(point);
    }
    Ok((series, points))
}

/// CSV text of an experiment's data: `series` then the joint columns (rad)
/// ([`write_data_csv`] into memory).
pub fn data_csv(exp: &Experiment) -> String {
    let mut buf = Vec::new();
    // writing into a Vec cannot fail, and the text is ASCII
    let _ = write_data_csv(exp, &mut buf);
    String::from_utf8_lossy(&buf).into_owned()
}

/// Write the CSV of an experiment's data ([`data_csv`]) to `w` row by row, without forming the
/// text of every row first (10M rows are 1.2 GB of text).
pub fn write_data_csv(exp: &Experiment, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let mut line = String::from("series");
    for n in &exp.model.joint_names {
        line.push(',');
        line.push_str(n);
    }
    line.push('\n');
    w.write_all(line.as_bytes())?;
    for (i, rows) in exp.series.iter().enumerate() {
        for q in rows {
            line.clear();
            let _ = write!(line, "p{i}");
            for v in q {
                let _ = write!(line, ",{v}");
            }
            line.push('\n');
            w.write_all(line.as_bytes())?;
        }
    }
    Ok(())
}

/// The true parameters as JSON.
pub fn truth_json(exp: &Experiment) -> serde_json::Value {
    serde_json::json!({
        "parameters": exp.model.params.params.iter().zip(&exp.truth).map(|(p, v)| serde_json::json!({
            "name": p.name, "unit": p.unit.symbol(), "nominal": p.nominal, "truth": v,
        })).collect::<Vec<_>>(),
        "points": exp.points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "sensor": exp.sensor.as_ref().map(|d| {
            let name = sensor::measurement_name(&d.kind);
            d.truth.iter().map(|(n, v)| serde_json::json!({
                "name": format!("{name}.{n}"), "truth": v,
            })).collect::<Vec<_>>()
        }),
    })
}
