//! `sensor:` of a simulate spec: a tracker (one target or several) or a 6D pose sensor
//! watching the true robot at random joint configurations, instead of fixed points.
//!
//! The true robot is the spec's perturbed nominal; the sensor's truth is the spec's: the
//! robot base in the measuring frame (`frame`), the targets' offsets in the tip frame
//! (`targets`; without it one target at the spec's `tool`, the single-target tracker of
//! today), or the marker's pose in the tip frame (`marker`). Each configuration is sighted
//! `shots` times with independent noise (repeated shots, one `pose` label); with several
//! targets each sighting is dropped with probability `missing` (every target is kept in at
//! least 3 configurations, so the experiment stays usable). The configurations are drawn
//! first: specs that differ only in the sensor see the robot in the same configurations.

use super::{SimulateError, spec_error};
use crate::kinematics::KinematicModel;
use crate::rng::Rng;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// A rigid transform in a spec (`xyz` in length units, `rpy` in angle units, URDF order).
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct FrameSpec {
    /// Translation.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw.
    #[serde(default)]
    pub rpy: [f64; 3],
}

/// `sensor:` of a simulate spec.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// `tracker` or `pose`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Random joint configurations (at least 3).
    pub configurations: usize,
    /// The robot base in the measuring frame (truth).
    #[serde(default)]
    pub frame: FrameSpec,
    /// Tracker targets by label: their offsets in the tip frame (length units).
    #[serde(default)]
    pub targets: Option<BTreeMap<String, [f64; 3]>>,
    /// The pose sensor's body in the tip frame (truth).
    #[serde(default)]
    pub marker: Option<FrameSpec>,
    /// Position noise, standard deviation per axis (length units).
    #[serde(default)]
    pub noise: f64,
    /// Orientation noise of a pose, standard deviation per axis of the rotation vector
    /// (angle units).
    #[serde(default)]
    pub orientation_noise: f64,
    /// Probability that a target's sighting is missing (several targets; 0 <= missing < 0.9).
    #[serde(default)]
    pub missing: f64,
    /// Repeated shots per configuration (default 1).
    #[serde(default)]
    pub shots: Option<usize>,
    /// Camera: `eye-in-hand` (default) or `eye-to-hand` ([`super::camera`]).
    #[serde(default)]
    pub mount: Option<String>,
    /// Camera: the true intrinsics (px).
    #[serde(default)]
    pub intrinsics: Option<super::camera::IntrinsicsSpec>,
    /// Camera: the true camera optical frame (in the tip frame eye-in-hand, in the base frame
    /// eye-to-hand).
    #[serde(default)]
    pub extrinsics: Option<FrameSpec>,
    /// Camera: the grid target `{grid: [cols, rows], square}`.
    #[serde(default, rename = "target")]
    pub target_grid: Option<super::camera::GridSpec>,
    /// Camera: the true target frame (in the base frame eye-in-hand, in the tip frame
    /// eye-to-hand).
    #[serde(default)]
    pub target_pose: Option<FrameSpec>,
    /// Camera: fewest corners inside the image for an image to be kept (default: all).
    #[serde(default)]
    pub min_corners: Option<usize>,
    /// Camera: largest tilt of the board from facing the camera (angle units; default 40 deg).
    #[serde(default)]
    pub max_angle: Option<f64>,
    /// Camera: range of the distance from the camera to the board's centre (length units;
    /// default 0.3..0.8 m).
    #[serde(default)]
    pub distance: Option<[f64; 2]>,
}

/// One simulated sighting: the recorded joints, the pose label, the target (several targets),
/// the measured position and (pose sensor) orientation.
#[derive(Debug, Clone, PartialEq)]
pub struct Sighting {
    /// Recorded joint vector (with encoder noise).
    pub q: Vec<f64>,
    /// Configuration index (the `pose` label `c<i>`).
    pub pose: usize,
    /// Target label (several targets only).
    pub target: Option<String>,
    /// Measured position in the measuring frame (m).
    pub position: Vector3<f64>,
    /// Measured orientation (pose sensor).
    pub rotation: Option<UnitQuaternion<f64>>,
}

/// A simulated sensor experiment.
#[derive(Debug, Clone)]
pub struct SensorData {
    /// `tracker` or `pose`.
    pub kind: String,
    /// Whether the tracker has a `target` column (several targets).
    pub multi: bool,
    /// The sightings, configuration by configuration.
    pub rows: Vec<Sighting>,
    /// True own parameters of the measurement, by their names inside the measurement
    /// (`x`, ..., `yaw`, `<target>.x`, `marker.roll`, `fx`, `target.yaw`, ...), SI.
    pub truth: Vec<(String, f64)>,
    /// A camera's images (then `rows` is empty).
    pub camera: Option<super::camera::CameraData>,
}

impl SensorData {
    /// Data rows (sightings, or a camera's corners).
    pub fn row_count(&self) -> usize {
        self.camera
            .as_ref()
            .map_or(self.rows.len(), |c| c.corners.len())
    }

    /// Robot configurations (a camera's images).
    pub fn configurations(&self) -> usize {
        match &self.camera {
            Some(c) => c.images,
            None => self.rows.last().map_or(0, |r| r.pose + 1),
        }
    }
}

/// The measurement name the generated config gives the sensor.
pub fn measurement_name(kind: &str) -> &'static str {
    match kind {
        "pose" => "body",
        "camera" => "cam",
        _ => "trk",
    }
}

fn frame_of(f: &FrameSpec, l: f64, a: f64) -> Isometry3<f64> {
    let t = Translation3::new(f.xyz[0] * l, f.xyz[1] * l, f.xyz[2] * l);
    let r = UnitQuaternion::from_euler_angles(f.rpy[0] * a, f.rpy[1] * a, f.rpy[2] * a);
    Isometry3::from_parts(t, r)
}

fn frame_truth(prefix: &str, iso: &Isometry3<f64>, out: &mut Vec<(String, f64)>) {
    let t = iso.translation.vector;
    let (r, p, y) = iso.rotation.euler_angles();
    for (n, v) in ["x", "y", "z", "roll", "pitch", "yaw"]
        .iter()
        .zip([t.x, t.y, t.z, r, p, y])
    {
        out.push((format!("{prefix}{n}"), v));
    }
}

fn validate(s: &SensorSpec) -> Result<(), SimulateError> {
    if !matches!(s.kind.as_str(), "tracker" | "pose") {
        let why = format!("unknown `{}` (use tracker, pose or camera)", s.kind);
        return Err(spec_error("sensor.type", why));
    }
    if !(3..=1_000_000).contains(&s.configurations) {
        let why = format!("{} is outside 3..=1000000", s.configurations);
        return Err(spec_error("sensor.configurations", why));
    }
    for (k, v) in [
        ("sensor.noise", s.noise),
        ("sensor.orientation_noise", s.orientation_noise),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(spec_error(k, "must be a non-negative number"));
        }
    }
    if !(s.missing.is_finite() && (0.0..0.9).contains(&s.missing)) {
        return Err(spec_error("sensor.missing", "must be in [0, 0.9)"));
    }
    if matches!(s.shots, Some(0) | Some(101..)) {
        return Err(spec_error("sensor.shots", "must be in 1..=100"));
    }
    match s.kind.as_str() {
        "pose" if s.targets.is_some() => Err(spec_error("sensor.targets", "is for a tracker")),
        "tracker" if s.marker.is_some() => Err(spec_error("sensor.marker", "is for a pose sensor")),
        "tracker" if s.missing > 0.0 && s.targets.is_none() => Err(spec_error(
            "sensor.missing",
            "needs several `targets` (a single target is seen in every configuration)",
        )),
        _ => {
            let bad = (s.targets.iter().flatten()).find(|(n, _)| {
                n.is_empty()
                    || !n
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            });
            match bad {
                Some((n, _)) => Err(spec_error(
                    "sensor.targets",
                    format!("`{n}` is not a label of letters, digits, `_` and `-`"),
                )),
                None => Ok(()),
            }
        }
    }
}

/// The camera keys of a camera spec, the tracker / pose keys refused.
fn camera_spec(s: &SensorSpec) -> Result<super::camera::CameraSpec, SimulateError> {
    for (key, given) in [
        ("sensor.frame", s.frame != FrameSpec::default()),
        ("sensor.targets", s.targets.is_some()),
        ("sensor.marker", s.marker.is_some()),
        ("sensor.orientation_noise", s.orientation_noise != 0.0),
        ("sensor.missing", s.missing != 0.0),
        ("sensor.shots", s.shots.is_some()),
    ] {
        if given {
            let why = "is not a camera key (use extrinsics, target, target_pose, noise)";
            return Err(spec_error(key, why));
        }
    }
    let frame = |f: &Option<FrameSpec>| f.as_ref().map_or([[0.0; 3]; 2], |f| [f.xyz, f.rpy]);
    Ok(super::camera::CameraSpec {
        configurations: s.configurations,
        mount: s.mount.clone(),
        intrinsics: s.intrinsics.clone(),
        extrinsics: frame(&s.extrinsics),
        target_grid: s.target_grid.clone(),
        target_pose: frame(&s.target_pose),
        noise: s.noise,
        min_corners: s.min_corners,
        max_angle: s.max_angle,
        distance: s.distance,
    })
}

/// Random joint configurations of the true robot and the sensor's sightings of them.
///
/// `truth` are the true kinematic parameters (the tool at the spec's `tool`), `units` the
/// spec's length and angle factors, `encoder_noise` in angle units.
pub fn generate(
    s: &SensorSpec,
    model: &KinematicModel,
    truth: &[f64],
    (l, a): (f64, f64),
    encoder_noise: f64,
    rng: &mut Rng,
) -> Result<SensorData, SimulateError> {
    if s.kind == "camera" {
        let cam =
            super::camera::generate(&camera_spec(s)?, model, truth, (l, a), encoder_noise, rng)?;
        return Ok(SensorData {
            kind: s.kind.clone(),
            multi: false,
            rows: Vec::new(),
            truth: super::camera::truth(&cam),
            camera: Some(cam),
        });
    }
    validate(s)?;
    for (key, given) in [
        ("sensor.mount", s.mount.is_some()),
        ("sensor.intrinsics", s.intrinsics.is_some()),
        ("sensor.extrinsics", s.extrinsics.is_some()),
        ("sensor.target", s.target_grid.is_some()),
        ("sensor.target_pose", s.target_pose.is_some()),
        ("sensor.min_corners", s.min_corners.is_some()),
        ("sensor.max_angle", s.max_angle.is_some()),
        ("sensor.distance", s.distance.is_some()),
    ] {
        if given {
            return Err(spec_error(key, "is for a camera (`type: camera`)"));
        }
    }
    // the tip frame: the truth without the tool offset
    let mut tip_truth = truth.to_vec();
    for &k in &model.tool_params {
        tip_truth[k] = 0.0;
    }
    let single = s.kind == "tracker" && s.targets.is_none();
    let prep = model.prepare(if single { truth } else { &tip_truth });
    let frame = frame_of(&s.frame, l, a);
    let marker = frame_of(&s.marker.clone().unwrap_or_default(), l, a);
    let targets: Vec<(String, Vector3<f64>)> = match &s.targets {
        Some(t) if t.is_empty() => return Err(spec_error("sensor.targets", "is empty")),
        Some(t) => (t.iter())
            .map(|(n, v)| (n.clone(), Vector3::from(*v) * l))
            .collect(),
        None => vec![(String::new(), Vector3::zeros())],
    };
    let shots = s.shots.unwrap_or(1);
    let n_conf = s.configurations;
    // the configurations first, so that every sensor of one seed sees the same ones
    let configurations: Vec<Vec<f64>> = (0..n_conf).map(|_| random_q(model, rng)).collect();
    // which configurations see which target: dropped at random, at least 3 kept per target
    let mut seen = vec![vec![true; targets.len()]; n_conf];
    if s.missing > 0.0 {
        for row in &mut seen {
            for v in row.iter_mut() {
                *v = rng.uniform() >= s.missing;
            }
        }
        for j in 0..targets.len() {
            for row in seen.iter_mut().take(3) {
                row[j] = true;
            }
        }
    }
    let mut rows = Vec::with_capacity(n_conf * targets.len() * shots);
    for (c, (seen, q)) in seen.iter().zip(&configurations).enumerate() {
        let pose = prep.pose(q);
        let f = Isometry3::from_parts(
            Translation3::from(pose.position),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(pose.rotation)),
        );
        let recorded: Vec<f64> = (q.iter())
            .map(|v| v + encoder_noise * a * rng.normal())
            .collect();
        for _ in 0..shots {
            for ((label, d), &on) in targets.iter().zip(seen) {
                if !on {
                    continue;
                }
                let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s.noise * l;
                let (position, rotation) = if s.kind == "pose" {
                    let m = frame * f * marker;
                    let w = Vector3::new(rng.normal(), rng.normal(), rng.normal())
                        * (s.orientation_noise * a);
                    let r = m.rotation * UnitQuaternion::from_scaled_axis(w);
                    (m.translation.vector + noise, Some(r))
                } else {
                    let p = frame * (f * nalgebra::Point3::from(*d));
                    (p.coords + noise, None)
                };
                rows.push(Sighting {
                    q: recorded.clone(),
                    pose: c,
                    target: (!single && s.kind == "tracker").then(|| label.clone()),
                    position,
                    rotation,
                });
            }
        }
    }
    let mut own = Vec::new();
    frame_truth("", &frame, &mut own);
    if s.kind == "pose" {
        frame_truth("marker.", &marker, &mut own);
    } else if !single {
        for (n, d) in &targets {
            for (c, v) in ["x", "y", "z"].iter().zip(d.iter()) {
                own.push((format!("{n}.{c}"), *v));
            }
        }
    }
    Ok(SensorData {
        kind: s.kind.clone(),
        multi: !single && s.kind == "tracker",
        rows,
        truth: own,
        camera: None,
    })
}

/// A random joint vector inside the limits (at most +-2.5 rad, 20 % off each end).
fn random_q(model: &KinematicModel, rng: &mut Rng) -> Vec<f64> {
    (model.limits.iter())
        .map(|(lo, hi)| {
            let lo = lo.unwrap_or(-std::f64::consts::PI).max(-2.5);
            let hi = hi.unwrap_or(std::f64::consts::PI).min(2.5);
            rng.range(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
        })
        .collect()
}

/// The sightings as CSV: the joints by name, `pose`, `target` (several targets), `x, y, z`
/// (m) and `qx, qy, qz, qw` (pose sensor).
pub fn write_csv(
    data: &SensorData,
    joint_names: &[String],
    w: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    if let Some(c) = &data.camera {
        return super::camera::write_csv(c, joint_names, w);
    }
    let mut line = joint_names.join(",");
    line.push_str(",pose");
    if data.multi {
        line.push_str(",target");
    }
    line.push_str(",x,y,z");
    if data.kind == "pose" {
        line.push_str(",qx,qy,qz,qw");
    }
    line.push('\n');
    w.write_all(line.as_bytes())?;
    for r in &data.rows {
        line.clear();
        for (i, v) in r.q.iter().enumerate() {
            if i > 0 {
                line.push(',');
            }
            let _ = write!(line, "{v}");
        }
        let _ = write!(line, ",c{}", r.pose);
        if let Some(t) = &r.target {
            let _ = write!(line, ",{t}");
        }
        let p = r.position;
        let _ = write!(line, ",{},{},{}", p.x, p.y, p.z);
        if let Some(q) = &r.rotation {
            let c = q.coords;
            let _ = write!(line, ",{},{},{},{}", c.x, c.y, c.z, c.w);
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> KinematicModel {
        let dh = crate::model::DhModel::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/robots/ur10e.dh.yaml"
        )))
        .unwrap();
        KinematicModel::from_dh(&dh)
    }

    fn spec(kind: &str) -> SensorSpec {
        SensorSpec {
            kind: kind.into(),
            configurations: 20,
            frame: FrameSpec {
                xyz: [2.0, -0.5, 0.3],
                rpy: [0.1, -0.2, 0.7],
            },
            targets: None,
            marker: None,
            noise: 0.0,
            orientation_noise: 0.0,
            missing: 0.0,
            shots: None,
            mount: None,
            intrinsics: None,
            extrinsics: None,
            target_grid: None,
            target_pose: None,
            min_corners: None,
            max_angle: None,
            distance: None,
        }
    }

    #[test]
    fn noise_free_sightings_are_the_frame_times_the_tip_times_the_offset() {
        let m = model();
        let truth = m.params.nominals();
        let mut s = spec("tracker");
        s.targets = Some(
            [
                ("A".into(), [0.0, 0.0, 0.1]),
                ("B".into(), [0.08, 0.0, 0.05]),
            ]
            .into(),
        );
        s.missing = 0.3;
        let d = generate(&s, &m, &truth, (1.0, 1.0), 0.0, &mut Rng::new(4)).unwrap();
        assert!(d.multi);
        let frame = frame_of(&s.frame, 1.0, 1.0);
        let prep = m.prepare(&truth);
        for r in &d.rows {
            let pose = prep.pose(&r.q);
            let off = Vector3::from(s.targets.as_ref().unwrap()[r.target.as_ref().unwrap()]);
            let want = frame * nalgebra::Point3::from(pose.position + pose.rotation * off);
            assert!((want.coords - r.position).norm() < 1e-12);
        }
        // some sightings missing, every target in at least 3 configurations
        assert!(d.rows.len() < 40 && d.rows.len() > 20, "{}", d.rows.len());
        for t in ["A", "B"] {
            let n = d
                .rows
                .iter()
                .filter(|r| r.target.as_deref() == Some(t))
                .count();
            assert!(n >= 3);
        }
        let names: Vec<&str> = d.truth.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names[6..], ["A.x", "A.y", "A.z", "B.x", "B.y", "B.z"]);
    }

    #[test]
    fn pose_sightings_compose_frame_tip_and_marker() {
        let m = model();
        let truth = m.params.nominals();
        let mut s = spec("pose");
        s.marker = Some(FrameSpec {
            xyz: [0.01, 0.02, 0.08],
            rpy: [0.0, 0.3, -1.0],
        });
        s.shots = Some(2);
        let d = generate(&s, &m, &truth, (1.0, 1.0), 0.0, &mut Rng::new(5)).unwrap();
        assert_eq!(d.rows.len(), 40);
        let (frame, marker) = (
            frame_of(&s.frame, 1.0, 1.0),
            frame_of(s.marker.as_ref().unwrap(), 1.0, 1.0),
        );
        let prep = m.prepare(&truth);
        for r in &d.rows {
            let p = prep.pose(&r.q);
            let f = Isometry3::from_parts(
                Translation3::from(p.position),
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(p.rotation)),
            );
            let want = frame * f * marker;
            assert!((want.translation.vector - r.position).norm() < 1e-12);
            assert!(want.rotation.angle_to(r.rotation.as_ref().unwrap()) < 1e-9);
        }
        let mut csv = Vec::new();
        write_csv(&d, &m.joint_names, &mut csv).unwrap();
        let text = String::from_utf8(csv).unwrap();
        assert!(
            text.lines()
                .next()
                .unwrap()
                .ends_with(",pose,x,y,z,qx,qy,qz,qw")
        );
        assert_eq!(text.lines().count(), 41);
    }

    #[test]
    fn bad_sensor_specs_name_the_key() {
        let m = model();
        let truth = m.params.nominals();
        for (edit, key) in [
            (
                Box::new(|s: &mut SensorSpec| s.kind = "laser".into())
                    as Box<dyn Fn(&mut SensorSpec)>,
                "sensor.type",
            ),
            (
                Box::new(|s: &mut SensorSpec| s.configurations = 2),
                "sensor.configurations",
            ),
            (
                Box::new(|s: &mut SensorSpec| s.missing = 0.2),
                "sensor.missing",
            ),
            (
                Box::new(|s: &mut SensorSpec| s.noise = -1.0),
                "sensor.noise",
            ),
            (
                Box::new(|s: &mut SensorSpec| s.shots = Some(0)),
                "sensor.shots",
            ),
            (
                Box::new(|s: &mut SensorSpec| s.targets = Some([("a b".into(), [0.0; 3])].into())),
                "sensor.targets",
            ),
        ] {
            let mut s = spec("tracker");
            edit(&mut s);
            let e = generate(&s, &m, &truth, (1.0, 1.0), 0.0, &mut Rng::new(1)).unwrap_err();
            assert!(e.to_string().starts_with(key), "{e}");
        }
    }
}
