//! `kincal plan` for a camera (a plan file with `sensor: {type: camera, ...}`): robot poses at
//! which the target is in view, for an eye-in-hand or eye-to-hand calibration.
//!
//! Method: candidate views are drawn as `kincal simulate` draws its images
//! ([`crate::simulate::camera::random_view`]: the board's centre at a distance in `distance`
//! on a line of sight through the middle of the image, tilted at most `max_angle` from facing
//! the camera, turned at random about its normal), each put on the robot by inverse kinematics
//! on the *nominal* model (the approximate extrinsics and target pose of the plan) from random
//! seeds, kept when every joint is inside its planning range ([`crate::plan::joint_ranges`]:
//! the model's limits, narrowed by `joint_range:`) and at least `min_corners` corners (default
//! all) project inside the image in front of the camera. From `candidates` times `images`
//! such views, `images` are chosen spread out (farthest-point: each next view the one whose
//! nearest chosen view is farthest, in the rotation angle of the board in the camera plus the
//! distance between the board positions over the mean distance): varied orientations are what
//! a hand-eye calibration needs. The chosen views are ordered nearest-neighbour in joint space
//! from the first. Every written joint value is inside the planning range.

use crate::config::{RobotConfig, UnitsConfig};
use crate::ik::{self, Target};
use crate::kinematics::KinematicModel;
use crate::model::dh::Units;
use crate::plan::{JointRange, PlanError, joint_ranges};
use crate::rng::Rng;
use crate::simulate::camera::{
    DEFAULT_MAX_ANGLE, GridSpec, IntrinsicsSpec, random_view, target_in_camera, tip_of, tip_pose,
    visible, wrap_revolute,
};
use crate::simulate::sensor::FrameSpec;
use kincal_camera::config::MAX_GRID_CORNERS;
use kincal_camera::model::{Mount, TargetModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `sensor:` of a camera plan file (the approximate set-up; lengths and angles in the plan's
/// units, pixels for the intrinsics).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraPlanSensor {
    /// `camera`.
    #[serde(rename = "type")]
    pub kind: String,
    /// `eye-in-hand` (default) or `eye-to-hand`.
    #[serde(default)]
    pub mount: Option<String>,
    /// Approximate intrinsics (a data sheet's).
    pub intrinsics: IntrinsicsSpec,
    /// Approximate camera optical frame (in the tip frame eye-in-hand, in the base frame
    /// eye-to-hand).
    pub extrinsics: FrameSpec,
    /// The grid target `{grid: [cols, rows], square}`.
    pub target: GridSpec,
    /// Approximate target frame (in the base frame eye-in-hand, in the tip frame eye-to-hand).
    pub target_pose: FrameSpec,
    /// Images to plan.
    pub images: usize,
    /// Camera-to-board distance range (default 0.3..0.8 m).
    #[serde(default)]
    pub distance: Option<[f64; 2]>,
    /// Largest tilt of the board from facing the camera (default 40 deg).
    #[serde(default)]
    pub max_angle: Option<f64>,
    /// Fewest corners in view for a pose (default: all).
    #[serde(default)]
    pub min_corners: Option<usize>,
    /// Candidate views per planned image (default 4).
    #[serde(default)]
    pub candidates: Option<usize>,
}

/// A camera plan file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraPlanSpec {
    /// Robot model, as in run configs.
    pub robot: RobotConfig,
    /// Error model (only loads the robot).
    #[serde(default)]
    pub model: Option<String>,
    /// Units of the plan's numbers.
    #[serde(default)]
    pub units: Option<UnitsConfig>,
    /// The camera.
    pub sensor: CameraPlanSensor,
    /// Planning range per joint (as in [`crate::plan::PlanSpec::joint_range`]).
    #[serde(default)]
    pub joint_range: Option<std::collections::BTreeMap<String, [f64; 2]>>,
    /// Random seed (default 1).
    #[serde(default)]
    pub seed: Option<u64>,
}

/// One planned image.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedImage {
    /// Joint targets (model order; rad, m).
    pub q: Vec<f64>,
    /// Corners in view (nominal model).
    pub corners: usize,
    /// Distance from the camera to the board's centre (m).
    pub distance: f64,
    /// Tilt of the board from facing the camera (rad).
    pub tilt: f64,
}

/// A camera plan.
#[derive(Debug, Clone)]
pub struct CameraPlan {
    /// The nominal model.
    pub model: KinematicModel,
    /// The mount.
    pub mount: Mount,
    /// Corners of the target.
    pub target_corners: usize,
    /// The planned images in execution order.
    pub images: Vec<PlannedImage>,
    /// Candidate views found (the selection's pool).
    pub candidates: usize,
    /// Planning range of every joint.
    pub ranges: Vec<JointRange>,
}

/// Whether the YAML text is a camera plan file (`sensor: {type: camera}`).
pub fn is_camera_plan(text: &str) -> bool {
    serde_yaml::from_str::<serde_yaml::Value>(text).is_ok_and(|v| {
        v.get("sensor")
            .and_then(|s| s.get("type"))
            .and_then(|t| t.as_str())
            == Some("camera")
    })
}

fn invalid(file: &Path, message: impl Into<String>) -> PlanError {
    PlanError::Invalid {
        file: file.display().to_string(),
        message: message.into(),
    }
}

fn frame_of(f: &FrameSpec, u: &Units) -> Isometry3<f64> {
    let (l, a) = (u.length, u.angle);
    Isometry3::from_parts(
        Translation3::new(f.xyz[0] * l, f.xyz[1] * l, f.xyz[2] * l),
        UnitQuaternion::from_euler_angles(f.rpy[0] * a, f.rpy[1] * a, f.rpy[2] * a),
    )
}

/// Read a camera plan file (unknown keys refused, naming the key).
pub fn load(path: &Path) -> Result<(CameraPlanSpec, PathBuf), PlanError> {
    let text =
        crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(|source| {
            PlanError::Io {
                file: path.display().to_string(),
                source,
            }
        })?;
    let spec: CameraPlanSpec =
        crate::input::from_yaml_str(&text).map_err(|e| invalid(path, e.to_string()))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((spec, dir))
}

/// The checked keys of a camera plan: mount, intrinsics, target, corners wanted.
fn checked(
    file: &Path,
    s: &CameraPlanSensor,
) -> Result<(Mount, kincal_camera::model::Intrinsics, usize), PlanError> {
    let mount = match s.mount.as_deref() {
        None | Some("eye-in-hand") => Mount::EyeInHand,
        Some("eye-to-hand") => Mount::EyeToHand,
        Some(m) => {
            let why = format!("sensor.mount: unknown `{m}` (use eye-in-hand or eye-to-hand)");
            return Err(invalid(file, why));
        }
    };
    let k = s.intrinsics.intrinsics();
    if !(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite())
        || k.width < 2
        || k.height < 2
        || !k.dist.iter().all(|v| v.is_finite())
    {
        let why = "sensor.intrinsics: needs positive fx, fy, finite cx, cy, distortion and a size of at least 2 x 2 px";
        return Err(invalid(file, why));
    }
    let [c, r] = s.target.grid;
    if c < 2
        || r < 2
        || u64::from(c) * u64::from(r) > MAX_GRID_CORNERS
        || !(s.target.square.is_finite() && s.target.square > 0.0)
    {
        let why = format!(
            "sensor.target: needs grid: [cols, rows] of 2..{MAX_GRID_CORNERS} corners and a positive square"
        );
        return Err(invalid(file, why));
    }
    if !(3..=10_000).contains(&s.images) {
        let why =
            "sensor.images: must be in 3..=10000 (a camera calibration needs at least 3 images)";
        return Err(invalid(file, why));
    }
    let all = (c * r) as usize;
    let min = s.min_corners.unwrap_or(all);
    if !(4..=all).contains(&min) {
        let why = format!("sensor.min_corners: must be in 4..={all} (the grid's corners)");
        return Err(invalid(file, why));
    }
    if s.candidates.is_some_and(|n| !(1..=100).contains(&n)) {
        return Err(invalid(file, "sensor.candidates: must be in 1..=100"));
    }
    Ok((mount, k, min))
}

/// Plan a camera session from the plan file at `path` (module doc).
pub fn run(path: &Path) -> Result<CameraPlan, PlanError> {
    let (spec, dir) = load(path)?;
    let units = {
        let u = spec.units.clone().unwrap_or_default();
        Units::parse(u.length.as_deref(), u.angle.as_deref())
            .map_err(|e| invalid(path, format!("units: {e}")))?
    };
    let resolve = |p: &Path| {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            dir.join(p)
        }
    };
    let (_, model) = crate::calibrate::build_robot(&spec.robot, spec.model.as_deref(), resolve)
        .map_err(|e| invalid(path, e.to_string()))?;
    let s = &spec.sensor;
    let (mount, k, min) = checked(path, s)?;
    let square = s.target.square * units.length;
    let target = TargetModel::Grid {
        cols: s.target.grid[0],
        rows: s.target.grid[1],
        square,
    };
    let ranges = joint_ranges(&model, spec.joint_range.as_ref(), &units)
        .map_err(|e| invalid(path, e.to_string()))?;
    let limits: Vec<(Option<f64>, Option<f64>)> = ranges
        .iter()
        .map(|r| (Some(r.lower), Some(r.upper)))
        .collect();
    let camera = frame_of(&s.extrinsics, &units);
    let target_pose = frame_of(&s.target_pose, &units);
    let range = s
        .distance
        .map_or([0.3, 0.8], |[a, b]| [a * units.length, b * units.length]);
    if !(range[0] > 0.0 && range[0] <= range[1] && range[1].is_finite()) {
        return Err(invalid(
            path,
            "sensor.distance: must be [min, max] with 0 < min <= max",
        ));
    }
    let max_angle = s.max_angle.map_or(DEFAULT_MAX_ANGLE, |v| v * units.angle);
    if !(0.0..1.5).contains(&max_angle) {
        return Err(invalid(path, "sensor.max_angle: must be in [0, 86) deg"));
    }
    let centre = Vector3::new(
        f64::from(s.target.grid[0] - 1),
        f64::from(s.target.grid[1] - 1),
        0.0,
    ) * (square / 2.0);
    let mut prep_p = model.params.nominals();
    for &i in &model.tool_params {
        prep_p[i] = 0.0;
    }
    let prep = model.prepare(&prep_p);
    let want = s.images * s.candidates.unwrap_or(4);
    let mut rng = Rng::new(spec.seed.unwrap_or(1));
    let mut pool: Vec<(PlannedImage, Isometry3<f64>)> = Vec::new();
    let mut tries = 0usize;
    while pool.len() < want && tries < 50 * want + 200 {
        tries += 1;
        let view = random_view(&k, &centre, range, max_angle, &mut rng);
        if visible(&k, &target, &view).len() < min {
            continue;
        }
        let tip = tip_of(mount, &camera, &target_pose, &view);
        let t = Target {
            position: tip.translation.vector,
            rotation: *tip.rotation.to_rotation_matrix().matrix(),
            axis_only: false,
        };
        let seed: Vec<f64> = (ranges.iter())
            .map(|r| rng.range(r.lower, r.upper))
            .collect();
        let Ok(mut q) = ik::solve(&prep, &limits, &t, &seed) else {
            continue;
        };
        wrap_revolute(&model, &mut q);
        let inside = q
            .iter()
            .zip(&ranges)
            .all(|(v, r)| (r.lower..=r.upper).contains(v));
        let (dp, da) = ik::miss(&prep, &q, &t);
        if !inside || dp > 1e-9 || da > 1e-9 {
            continue;
        }
        let seen = target_in_camera(mount, &camera, &target_pose, &tip_pose(&prep, &q));
        let corners = visible(&k, &target, &seen).len();
        if corners < min {
            continue;
        }
        let c = seen * nalgebra::Point3::from(centre);
        let tilt = (seen.rotation * Vector3::z()).angle(&Vector3::z());
        pool.push((
            PlannedImage {
                q,
                corners,
                distance: c.coords.norm(),
                tilt,
            },
            seen,
        ));
    }
    if pool.len() < s.images {
        let why = format!(
            "sensor.target_pose: found only {} poses with the target in view and every joint in \
             its planning range ({} wanted); bring the target (or camera) nearer the robot's \
             workspace, or widen sensor.distance / sensor.max_angle / joint_range",
            pool.len(),
            s.images
        );
        return Err(invalid(path, why));
    }
    let chosen = spread(&pool, s.images, (range[0] + range[1]) / 2.0);
    let images = order(chosen.into_iter().map(|i| pool[i].0.clone()).collect());
    Ok(CameraPlan {
        model,
        mount,
        target_corners: target.ids().len(),
        images,
        candidates: pool.len(),
        ranges,
    })
}

/// `n` of the views chosen farthest-point (module doc), starting from the one nearest the
/// pool's mean position; indices into `pool`.
fn spread(pool: &[(PlannedImage, Isometry3<f64>)], n: usize, scale: f64) -> Vec<usize> {
    let dist = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
        a.rotation.angle_to(&b.rotation)
            + (a.translation.vector - b.translation.vector).norm() / scale
    };
    let mean = pool
        .iter()
        .map(|p| p.1.translation.vector)
        .sum::<Vector3<f64>>()
        / pool.len() as f64;
    let first = (0..pool.len())
        .min_by(|&a, &b| {
            let d = |i: usize| (pool[i].1.translation.vector - mean).norm();
            d(a).total_cmp(&d(b))
        })
        .unwrap_or(0);
    let mut chosen = vec![first];
    let mut near: Vec<f64> = pool.iter().map(|p| dist(&p.1, &pool[first].1)).collect();
    while chosen.len() < n {
        let next = (0..pool.len())
            .filter(|i| !chosen.contains(i))
            .max_by(|&a, &b| near[a].total_cmp(&near[b]));
        let Some(next) = next else { break };
        chosen.push(next);
        for (i, p) in pool.iter().enumerate() {
            near[i] = near[i].min(dist(&p.1, &pool[next].1));
        }
    }
    chosen
}

/// The images in nearest-neighbour order in joint space (largest joint move), from the first.
fn order(mut left: Vec<PlannedImage>) -> Vec<PlannedImage> {
    let step = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    let mut out = Vec::with_capacity(left.len());
    if left.is_empty() {
        return out;
    }
    out.push(left.remove(0));
    while !left.is_empty() {
        let last = &out[out.len() - 1].q;
        let (i, _) = (left.iter().enumerate())
            .min_by(|a, b| step(last, &a.1.q).total_cmp(&step(last, &b.1.q)))
            .unwrap_or((0, &left[0]));
        out.push(left.remove(i));
    }
    out
}

/// poses.csv of a camera plan: `image` then the joints by name (rad, m), in execution order.
pub fn poses_csv(p: &CameraPlan) -> String {
    let mut s = format!("image,{}\n", p.model.joint_names.join(","));
    for (i, im) in p.images.iter().enumerate() {
        let _ = write!(s, "img{i}");
        for v in &im.q {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// plan.json of a camera plan.
pub fn plan_json(p: &CameraPlan) -> serde_json::Value {
    serde_json::json!({
        "type": "camera",
        "mount": p.mount.name(),
        "joints": p.model.joint_names,
        "target_corners": p.target_corners,
        "candidates": p.candidates,
        "ranges": p.ranges.iter().map(|r| [r.lower, r.upper]).collect::<Vec<_>>(),
        "images": p.images.iter().enumerate().map(|(i, im)| serde_json::json!({
            "image": format!("img{i}"), "q": im.q, "corners": im.corners,
            "distance": im.distance, "tilt": im.tilt,
        })).collect::<Vec<_>>(),
    })
}

/// plan.md of a camera plan.
pub fn plan_md(p: &CameraPlan) -> String {
    let mut s = format!(
        "# kincal camera plan\n\n- mount: {}\n- {} images chosen spread out from {} candidate \
         poses with the target in view ({} corners); every joint inside its planning range\n\n\
         | image | corners in view | distance (mm) | tilt (deg) |\n|---|---:|---:|---:|\n",
        p.mount.name(),
        p.images.len(),
        p.candidates,
        p.target_corners
    );
    for (i, im) in p.images.iter().enumerate() {
        let _ = writeln!(
            s,
            "| img{i} | {} | {:.1} | {:.1} |",
            im.corners,
            im.distance * 1e3,
            im.tilt.to_degrees()
        );
    }
    s
}
