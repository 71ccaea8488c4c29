//! `sensor: {type: camera, ...}` of a simulate spec: a pinhole camera with OpenCV distortion
//! photographing a planar grid target, eye-in-hand (camera on the tip link, target fixed in the
//! base frame) or eye-to-hand (camera fixed in the base frame, target on the tip link).
//!
//! Each image is a random relative pose of the target in the camera: the grid's centre at a
//! distance in `distance` along a line of sight inside the middle of the field of view, the
//! board tilted by at most `max_angle` from facing the camera and turned at random about its
//! normal. The tip pose that gives it (through the true extrinsics and target pose) is found by
//! inverse kinematics on the *true* robot from random seeds; an image is kept when the IK lands
//! within the joint limits and at least `min_corners` corners (default: all) project inside
//! the image, in front of the camera. Its corners are projected with
//! [`kincal_camera::model::project`] and get independent Gaussian pixel noise (`noise`, px per
//! axis); the recorded joints get the spec's encoder noise. Corners outside the image are not
//! written (a detector would not see them). The noises come from a random stream of their own:
//! two specs that differ only in `noise` (or `encoder_noise`) see the same images, so the
//! noise-free twin of an experiment is its exact truth.

use super::{SimulateError, spec_error};
use crate::ik::{self, Target};
use crate::kinematics::KinematicModel;
use crate::rng::Rng;
use kincal_camera::config::MAX_GRID_CORNERS;
use kincal_camera::model::{Intrinsics, Mount, TargetModel, project};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::Deserialize;
use std::fmt::Write as _;

/// `sensor.intrinsics` of a camera spec (pixels; the truth).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsSpec {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// OpenCV distortion `k1, k2, p1, p2, k3` (default none).
    #[serde(default)]
    pub distortion: [f64; 5],
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
}

impl IntrinsicsSpec {
    /// The model's intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            dist: self.distortion,
            width: self.width,
            height: self.height,
        }
    }
}

/// `sensor.target` of a camera spec: a planar grid of `[cols, rows]` inner corners, `square`
/// apart (length units).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Inner corners `[cols, rows]`.
    pub grid: [u32; 2],
    /// Corner spacing (length units).
    pub square: f64,
}

/// The camera keys of a simulate spec's `sensor:` (gathered from it by the sensor module;
/// lengths and angles in the spec's units, pixels for the intrinsics and the noise).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// Images.
    pub configurations: usize,
    /// `eye-in-hand` (default) or `eye-to-hand`.
    pub mount: Option<String>,
    /// The true intrinsics.
    pub intrinsics: Option<IntrinsicsSpec>,
    /// The true camera optical frame `[xyz, rpy]`.
    pub extrinsics: [[f64; 3]; 2],
    /// The grid target.
    pub target_grid: Option<GridSpec>,
    /// The true target frame `[xyz, rpy]`.
    pub target_pose: [[f64; 3]; 2],
    /// Pixel noise per axis (px).
    pub noise: f64,
    /// Fewest corners in view (default all).
    pub min_corners: Option<usize>,
    /// Largest tilt of the board from facing the camera.
    pub max_angle: Option<f64>,
    /// Camera-to-board distance range.
    pub distance: Option<[f64; 2]>,
}

/// One detected corner of a simulated image.
#[derive(Debug, Clone, PartialEq)]
pub struct Corner {
    /// Image index (the `image` label `img<i>`).
    pub image: usize,
    /// Recorded joint vector of the image (with encoder noise).
    pub q: std::sync::Arc<[f64]>,
    /// Corner id (`row * cols + col`).
    pub corner: u32,
    /// Measured pixel (with noise).
    pub uv: Vector2<f64>,
}

/// A simulated camera experiment.
#[derive(Debug, Clone)]
pub struct CameraData {
    /// `eye-in-hand` or `eye-to-hand`.
    pub mount: Mount,
    /// The true intrinsics.
    pub intrinsics: Intrinsics,
    /// The target (SI).
    pub target: TargetModel,
    /// Grid `[cols, rows]` and square (m), as the config writes them.
    pub grid: ([u32; 2], f64),
    /// The corners, image by image.
    pub corners: Vec<Corner>,
    /// Images written.
    pub images: usize,
    /// Pixel noise (px).
    pub noise: f64,
    /// The true camera optical frame (in the tip frame eye-in-hand, in the base frame
    /// eye-to-hand).
    pub camera: Isometry3<f64>,
    /// The true target frame (in the base frame eye-in-hand, in the tip frame eye-to-hand).
    pub target_pose: Isometry3<f64>,
}

/// The mount of a spec (`eye-in-hand` by default).
fn mount_of(s: &CameraSpec) -> Result<Mount, SimulateError> {
    match s.mount.as_deref() {
        None | Some("eye-in-hand") => Ok(Mount::EyeInHand),
        Some("eye-to-hand") => Ok(Mount::EyeToHand),
        Some(m) => Err(spec_error(
            "sensor.mount",
            format!("unknown `{m}` (use eye-in-hand or eye-to-hand)"),
        )),
    }
}

/// The keys of a camera spec, checked: intrinsics, grid, noise, distances, angle, corners.
fn checked(s: &CameraSpec, l: f64, a: f64) -> Result<(Intrinsics, GridSpec), SimulateError> {
    if !(3..=100_000).contains(&s.configurations) {
        let why = format!(
            "{} images is outside 3..=100000 (a camera calibration needs at least 3 images)",
            s.configurations
        );
        return Err(spec_error("sensor.configurations", why));
    }
    let k = (s.intrinsics.as_ref())
        .ok_or_else(|| spec_error("sensor.intrinsics", "missing (the true camera)"))?
        .intrinsics();
    let finite = [k.fx, k.fy, k.cx, k.cy]
        .iter()
        .chain(&k.dist)
        .all(|v| v.is_finite());
    if !finite || k.fx <= 0.0 || k.fy <= 0.0 || k.width < 2 || k.height < 2 {
        let why =
            "needs positive fx, fy, finite cx, cy, distortion and width, height of at least 2 px";
        return Err(spec_error("sensor.intrinsics", why));
    }
    let g = (s.target_grid.clone())
        .ok_or_else(|| spec_error("sensor.target", "missing: {grid: [cols, rows], square}"))?;
    let corners = u64::from(g.grid[0]) * u64::from(g.grid[1]);
    if g.grid[0] < 2 || g.grid[1] < 2 || corners > MAX_GRID_CORNERS {
        let why = format!(
            "grid: [cols, rows] needs at least 2 x 2 and at most {MAX_GRID_CORNERS} corners"
        );
        return Err(spec_error("sensor.target", why));
    }
    if !(g.square.is_finite() && g.square * l > 0.0) {
        return Err(spec_error(
            "sensor.target",
            "square must be a positive length",
        ));
    }
    if !(s.noise.is_finite() && s.noise >= 0.0) {
        return Err(spec_error(
            "sensor.noise",
            "must be a non-negative number (px)",
        ));
    }
    let [d0, d1] = distance(s, l);
    if !(d0.is_finite() && d1.is_finite() && 0.0 < d0 && d0 <= d1) {
        return Err(spec_error(
            "sensor.distance",
            "must be [min, max] with 0 < min <= max",
        ));
    }
    let ang = s.max_angle.map_or(DEFAULT_MAX_ANGLE, |v| v * a);
    if !(ang.is_finite() && (0.0..1.5).contains(&ang)) {
        return Err(spec_error("sensor.max_angle", "must be in [0, 86) deg"));
    }
    let all = (g.grid[0] * g.grid[1]) as usize;
    if s.min_corners.is_some_and(|m| m < 4 || m > all) {
        let why = format!("must be in 4..={all} (the grid's corners)");
        return Err(spec_error("sensor.min_corners", why));
    }
    Ok((k, g))
}

/// Largest tilt of the board from facing the camera without `max_angle` (rad, 40 deg).
pub const DEFAULT_MAX_ANGLE: f64 = 0.7;

/// The camera-to-target distance range (m): `distance` or 0.3..0.8 m.
fn distance(s: &CameraSpec, l: f64) -> [f64; 2] {
    s.distance.map_or([0.3, 0.8], |[a, b]| [a * l, b * l])
}

fn frame_of(&[xyz, rpy]: &[[f64; 3]; 2], l: f64, a: f64) -> Isometry3<f64> {
    let t = Translation3::new(xyz[0] * l, xyz[1] * l, xyz[2] * l);
    let r = UnitQuaternion::from_euler_angles(rpy[0] * a, rpy[1] * a, rpy[2] * a);
    Isometry3::from_parts(t, r)
}

/// A random pose of the target in the camera (module doc): centre at a random distance on a
/// line of sight in the middle half of the image, tilted at most `max_angle` from facing the
/// camera (target z along the camera's z), turned at random about its normal.
pub fn random_view(
    k: &Intrinsics,
    centre: &Vector3<f64>,
    [d0, d1]: [f64; 2],
    max_angle: f64,
    rng: &mut Rng,
) -> Isometry3<f64> {
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let u = rng.range(0.25 * w, 0.75 * w);
    let v = rng.range(0.25 * h, 0.75 * h);
    let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0).normalize();
    let p = ray * rng.range(d0, d1);
    // tilt: axis uniform in the board plane, angle uniform in [0, max_angle]; spin about z
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let tilt = Rotation3::from_scaled_axis(
        Vector3::new(phi.cos(), phi.sin(), 0.0) * rng.range(0.0, max_angle),
    );
    let spin = Rotation3::from_scaled_axis(
        Vector3::z() * rng.range(-std::f64::consts::PI, std::f64::consts::PI),
    );
    let r = UnitQuaternion::from_rotation_matrix(&(tilt * spin));
    Isometry3::from_parts(Translation3::from(p - r * centre), r)
}

/// The pixels of the target's corners seen from pose `cam_target` (the target in the camera
/// frame) that fall inside the image, in front of the camera: (id, pixel).
pub fn visible(
    k: &Intrinsics,
    target: &TargetModel,
    cam_target: &Isometry3<f64>,
) -> Vec<(u32, Vector2<f64>)> {
    let (w, h) = (f64::from(k.width) - 1.0, f64::from(k.height) - 1.0);
    (target.ids().into_iter())
        .filter_map(|id| {
            let p = cam_target * nalgebra::Point3::from(target.point(id)?);
            let uv = project(k, &p.coords)?;
            (p.z > 0.0 && (0.0..=w).contains(&uv.x) && (0.0..=h).contains(&uv.y))
                .then_some((id, uv))
        })
        .collect()
}

/// The tip pose in the base frame that puts the target at `cam_target` in the camera.
pub fn tip_of(
    mount: Mount,
    camera: &Isometry3<f64>,
    target_pose: &Isometry3<f64>,
    cam_target: &Isometry3<f64>,
) -> Isometry3<f64> {
    match mount {
        // camera in the tip, target in the base: base_T_tip = base_T_target cam_target^-1 camera^-1
        Mount::EyeInHand => target_pose * cam_target.inverse() * camera.inverse(),
        // camera in the base, target in the tip: base_T_tip = camera cam_target target_pose^-1
        Mount::EyeToHand => camera * cam_target * target_pose.inverse(),
    }
}

/// The pose of the target in the camera at tip pose `tip` (base frame).
pub fn target_in_camera(
    mount: Mount,
    camera: &Isometry3<f64>,
    target_pose: &Isometry3<f64>,
    tip: &Isometry3<f64>,
) -> Isometry3<f64> {
    match mount {
        Mount::EyeInHand => (tip * camera).inverse() * target_pose,
        Mount::EyeToHand => camera.inverse() * tip * target_pose,
    }
}

/// The tip pose of the robot at `q` as an isometry.
pub fn tip_pose(prep: &crate::kinematics::Prepared, q: &[f64]) -> Isometry3<f64> {
    let p = prep.pose(q);
    Isometry3::from_parts(
        Translation3::from(p.position),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(p.rotation)),
    )
}

/// A random joint vector inside the limits (at most +-2.5 rad, 20 % off each end), an IK seed.
fn random_q(model: &KinematicModel, rng: &mut Rng) -> Vec<f64> {
    (model.limits.iter())
        .map(|(lo, hi)| {
            let lo = lo.unwrap_or(-std::f64::consts::PI).max(-2.5);
            let hi = hi.unwrap_or(std::f64::consts::PI).min(2.5);
            rng.range(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
        })
        .collect()
}

/// Each revolute joint turned by whole turns towards 0 while it stays within its limits (the
/// same pose; IK may land a full turn away).
pub fn wrap_revolute(model: &KinematicModel, q: &mut [f64]) {
    use std::f64::consts::{PI, TAU};
    for ((v, (lo, hi)), kind) in q.iter_mut().zip(&model.limits).zip(&model.joint_kinds) {
        if *kind != crate::model::JointKind::Revolute {
            continue;
        }
        while *v > PI && lo.is_none_or(|lo| *v - TAU >= lo) {
            *v -= TAU;
        }
        while *v < -PI && hi.is_none_or(|hi| *v + TAU <= hi) {
            *v += TAU;
        }
    }
}

/// The camera experiment of spec `s` on the true parameters `truth` of `model` (the tool
/// offset is not used: the camera and the target hang on the tip frame), `units` the spec's
/// length and angle factors, `encoder_noise` in angle units.
pub fn generate(
    s: &CameraSpec,
    model: &KinematicModel,
    truth: &[f64],
    (l, a): (f64, f64),
    encoder_noise: f64,
    rng: &mut Rng,
) -> Result<CameraData, SimulateError> {
    let mount = mount_of(s)?;
    let (k, g) = checked(s, l, a)?;
    let square = g.square * l;
    let target = TargetModel::Grid {
        cols: g.grid[0],
        rows: g.grid[1],
        square,
    };
    let camera = frame_of(&s.extrinsics, l, a);
    let target_pose = frame_of(&s.target_pose, l, a);
    let mut tip_truth = truth.to_vec();
    for &i in &model.tool_params {
        tip_truth[i] = 0.0;
    }
    let prep = model.prepare(&tip_truth);
    let centre =
        Vector3::new(f64::from(g.grid[0] - 1), f64::from(g.grid[1] - 1), 0.0) * (square / 2.0);
    let min = s.min_corners.unwrap_or((g.grid[0] * g.grid[1]) as usize);
    let max_angle = s.max_angle.map_or(DEFAULT_MAX_ANGLE, |v| v * a);
    let range = distance(s, l);
    // the noises from a stream of their own: specs that differ only in the noise see the
    // same images (a noise-free twin of a noisy experiment is its truth)
    let mut noisy = Rng::new(rng.next_u64());
    let mut corners = Vec::new();
    let (mut images, mut tries) = (0, 0usize);
    while images < s.configurations {
        tries += 1;
        if tries > 50 * s.configurations + 200 {
            let why = format!(
                "could keep only {images} of {} images with the target in view and the robot \
                 within its limits; bring the target (or camera) nearer the robot's workspace, \
                 or widen sensor.distance / sensor.max_angle",
                s.configurations
            );
            return Err(spec_error("sensor.target_pose", why));
        }
        let view = random_view(&k, &centre, range, max_angle, rng);
        if visible(&k, &target, &view).len() < min {
            continue;
        }
        let tip = tip_of(mount, &camera, &target_pose, &view);
        let t = Target {
            position: tip.translation.vector,
            rotation: *tip.rotation.to_rotation_matrix().matrix(),
            axis_only: false,
        };
        let Ok(mut q) = ik::solve(&prep, &model.limits, &t, &random_q(model, rng)) else {
            continue;
        };
        wrap_revolute(model, &mut q);
        let (dp, da) = ik::miss(&prep, &q, &t);
        if dp > 1e-9 || da > 1e-9 {
            continue;
        }
        // the view the true robot gives at the solved joints (equal to `view` up to the IK's
        // tolerance), projected
        let seen = target_in_camera(mount, &camera, &target_pose, &tip_pose(&prep, &q));
        let pixels = visible(&k, &target, &seen);
        if pixels.len() < min {
            continue;
        }
        let recorded: std::sync::Arc<[f64]> = (q.iter())
            .map(|v| v + encoder_noise * a * noisy.normal())
            .collect();
        for (id, uv) in pixels {
            let noise = Vector2::new(noisy.normal(), noisy.normal()) * s.noise;
            corners.push(Corner {
                image: images,
                q: recorded.clone(),
                corner: id,
                uv: uv + noise,
            });
        }
        images += 1;
    }
    Ok(CameraData {
        mount,
        intrinsics: k,
        target,
        grid: (g.grid, square),
        corners,
        images,
        noise: s.noise,
        camera,
        target_pose,
    })
}

/// The true own parameters of the camera measurement, by their names inside it (DESIGN's
/// order: intrinsics, the camera frame, the target frame; SI).
pub fn truth(d: &CameraData) -> Vec<(String, f64)> {
    let k = &d.intrinsics;
    let mut out: Vec<(String, f64)> = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
        .iter()
        .zip([k.fx, k.fy, k.cx, k.cy].iter().chain(&k.dist))
        .map(|(n, v)| (n.to_string(), *v))
        .collect();
    for (prefix, iso) in [("", &d.camera), ("target.", &d.target_pose)] {
        let t = iso.translation.vector;
        let [r, p, y] = crate::model::urdf::rpy_of(&iso.rotation);
        for (n, v) in ["x", "y", "z", "roll", "pitch", "yaw"]
            .iter()
            .zip([t.x, t.y, t.z, r, p, y])
        {
            out.push((format!("{prefix}{n}"), v));
        }
    }
    out
}

/// The corners as CSV: `image, <joints>, corner, u, v` (DESIGN's camera columns).
pub fn write_csv(
    d: &CameraData,
    joint_names: &[String],
    w: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    let mut line = format!("image,{},corner,u,v\n", joint_names.join(","));
    w.write_all(line.as_bytes())?;
    for c in &d.corners {
        line.clear();
        let _ = write!(line, "img{}", c.image);
        for v in c.q.iter() {
            let _ = write!(line, ",{v}");
        }
        let _ = writeln!(line, ",{},{},{}", c.corner, c.uv.x, c.uv.y);
        w.write_all(line.as_bytes())?;
    }
    Ok(())
}

/// The camera block of the generated config (SI): mount, target, the true image size and, as
/// the start, intrinsics as a previous calibration rounded would give them: one focal length
/// (the true ones' mean to 10 px), the principal point to 5 px, `k1, k2` to 0.1, no tangential
/// distortion, no `k3` (a strong lens's distortion must be known roughly for the closed-form
/// hand-eye start); extrinsics and target pose are left to the closed-form start.
pub fn config_block(d: &CameraData, name: &str, file: &str) -> String {
    let k = &d.intrinsics;
    let mount = match d.mount {
        Mount::EyeInHand => "eye-in-hand",
        Mount::EyeToHand => "eye-to-hand",
    };
    let ([c, r], sq) = d.grid;
    let f = ((k.fx + k.fy) / 20.0).round() * 10.0;
    format!(
        "  - name: {name}\n    type: camera\n    file: {file}\n    mount: {mount}\n    target: {{grid: [{c}, {r}], square: {sq}}}\n    intrinsics: {{fx: {}, fy: {}, cx: {}, cy: {}, distortion: [{}, {}, 0, 0, 0], width: {}, height: {}}}\n    pixel_sigma: {}\n",
        f,
        f,
        (k.cx / 5.0).round() * 5.0,
        (k.cy / 5.0).round() * 5.0,
        (k.dist[0] * 10.0).round() / 10.0,
        (k.dist[1] * 10.0).round() / 10.0,
        k.width,
        k.height,
        if d.noise > 0.0 { d.noise } else { 0.1 }
    )
}
