//! Simulated truth for the tracker with several targets and the 6D pose sensor (issue 25):
//! `kincal simulate` with a hidden perturbed robot, the sensor's frame, targets or marker, and
//! noise; the calibration of the noisy training configurations predicts the *noise-free*
//! measurements of held-out configurations (the same spec without noise: same seed, same
//! truth, same configurations) within 2x of what the noise allows.
//!
//! What the noise allows: a least-squares fit of `p` free parameters to `m` residuals of
//! per-coordinate noise `sigma` predicts a new measurement like the training ones with a
//! per-coordinate error of standard deviation `sigma sqrt(p / m)` (the mean leverage of the
//! training rows is `p / m`), a 3D point with RMS `sigma sqrt(3 p / m)`. The guard is twice that.
//! Frames and offsets are compared with the truth in units of their reported std where the truth
//! holds them exactly (the perturbation leaves the first and last DH rows at the drawing: the
//! measuring frame then carries no base correction and the offsets no flange correction).

use kincal::calibrate::{prepare_config, solve};
use kincal::config::Config;
use kincal::run::{Outcome, Run};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::path::PathBuf;

/// A UR10e truth: the middle rows of the nominal table perturbed by about 0.5 mm / 0.05 deg,
/// the first and last rows at the drawing.
pub(crate) const UR10E_TRUTH: &str = "name: ur10e-truth
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: shoulder_pan_joint, theta: 0, d: 180.7, a: 0, alpha: 90}
  - {name: shoulder_lift_joint, theta: 0.04, d: 0.3, a: -612.2, alpha: -0.06}
  - {name: elbow_joint, theta: -0.04, d: -0.4, a: -572.0, alpha: 0.01}
  - {name: wrist_1_joint, theta: 0.1, d: 174.5, a: 0.17, alpha: 89.99}
  - {name: wrist_2_joint, theta: 0.05, d: 119.9, a: -0.38, alpha: -90.03}
  - {name: wrist_3_joint, theta: 0, d: 116.5, a: 0, alpha: 0}
";

struct Case {
    dir: PathBuf,
    run: Run,
    outcome: Outcome,
    /// Noise-free sightings of every configuration (`pose` label -> rows of the CSV).
    clean: Vec<Vec<String>>,
    header: Vec<String>,
}

/// Simulate `sensor` (a flow map without braces) on `robot`/`truth` lines at `n` configurations,
/// keep the first `train` for the calibration (with `extra` parameter rules after the
/// generated `identify` rule), solve.
fn case(
    name: &str,
    robot: &str,
    truth: &str,
    sensor: &str,
    n: usize,
    train: usize,
    extra: &str,
) -> Case {
    let dir = std::env::temp_dir().join(format!("kincal-sensors-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("nominal.dh.yaml"), robot).unwrap();
    std::fs::write(dir.join("truth.dh.yaml"), truth).unwrap();
    let spec = |noisy: bool| {
        let noise = if noisy {
            ""
        } else {
            ", noise: 0, orientation_noise: 0"
        };
        format!(
            "robot: {{dh: nominal.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\n\
             truth: {{dh: truth.dh.yaml}}\nsensor: {{{sensor}, configurations: {n}{noise}}}\nseed: 11\n"
        )
    };
    // the noise-free spec overrides the noise keys: later keys of a YAML flow map are duplicates,
    // so it is written without them
    let clean_sensor: String = sensor
        .split(", ")
        .filter(|kv| !kv.starts_with("noise") && !kv.starts_with("orientation_noise"))
        .collect::<Vec<_>>()
        .join(", ");
    std::fs::write(dir.join("noisy.yaml"), spec(true)).unwrap();
    std::fs::write(
        dir.join("clean.yaml"),
        spec(false).replace(sensor, &clean_sensor),
    )
    .unwrap();
    let noisy =
        kincal::publish::simulation::write_experiment(&dir.join("noisy.yaml"), &dir.join("noisy"))
            .unwrap();
    let clean =
        kincal::publish::simulation::write_experiment(&dir.join("clean.yaml"), &dir.join("clean"))
            .unwrap();
    // keep the training configurations of the noisy data
    let text = std::fs::read_to_string(&noisy.data).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let pi = header.iter().position(|h| h == "pose").unwrap();
    let conf = |l: &str| l.split(',').nth(pi).unwrap()[1..].parse::<usize>().unwrap();
    let mut kept = vec![header.join(",")];
    kept.extend(lines.filter(|l| conf(l) < train).map(String::from));
    std::fs::write(&noisy.data, kept.join("\n") + "\n").unwrap();
    let mut clean_rows = vec![Vec::new(); n];
    for l in std::fs::read_to_string(&clean.data)
        .unwrap()
        .lines()
        .skip(1)
    {
        clean_rows[conf(l)].push(l.to_string());
    }
    let identify = "  - {match: \"*\", status: identify}\n";
    let cfg_text = std::fs::read_to_string(&noisy.config)
        .unwrap()
        .replace(identify, &format!("{identify}{extra}"));
    std::fs::write(&noisy.config, cfg_text).unwrap();
    let run = prepare_config(Config::load(&noisy.config).unwrap(), None).unwrap();
    let outcome = solve(&run, |_| {}).unwrap();
    Case {
        dir,
        run,
        outcome,
        clean: clean_rows,
        header,
    }
}

impl Case {
    fn param(&self, name: &str) -> (f64, f64) {
        let i = (self.run.problem.params.params.iter())
            .position(|p| p.name == name)
            .unwrap_or_else(|| panic!("no parameter {name}"));
        (self.outcome.x[i], self.outcome.std[i])
    }

    fn frame(&self, prefix: &str) -> Isometry3<f64> {
        let v: Vec<f64> = ["x", "y", "z", "roll", "pitch", "yaw"]
            .iter()
            .map(|c| self.param(&format!("{prefix}{c}")).0)
            .collect();
        Isometry3::from_parts(
            Translation3::new(v[0], v[1], v[2]),
            UnitQuaternion::from_euler_angles(v[3], v[4], v[5]),
        )
    }

    fn col(&self, row: &[&str], name: &str) -> f64 {
        let i = self.header.iter().position(|h| h == name).unwrap();
        row[i].parse().unwrap()
    }

    /// The calibrated tip frame at the recorded joints of a CSV row.
    fn tip(&self, row: &[&str]) -> Isometry3<f64> {
        let model = &self.run.problem.model;
        let mut p = self.outcome.x[..self.run.problem.n_kin()].to_vec();
        for &k in &model.tool_params {
            p[k] = 0.0;
        }
        let q: Vec<f64> = model.joint_names.iter().map(|n| self.col(row, n)).collect();
        let pose = model.prepare(&p).pose(&q);
        Isometry3::from_parts(
            Translation3::from(pose.position),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(pose.rotation)),
        )
    }

    /// RMS 3D error (m) and RMS angle (rad, pose sensor) of the calibrated predictions of the
    /// noise-free sightings of configurations `from..`, predicted by `predict`.
    fn heldout(
        &self,
        from: usize,
        predict: impl Fn(&Case, &[&str]) -> (Vector3<f64>, Option<UnitQuaternion<f64>>),
    ) -> (f64, f64, usize) {
        let (mut s2, mut a2, mut n) = (0.0, 0.0, 0usize);
        for rows in &self.clean[from..] {
            for l in rows {
                let row: Vec<&str> = l.split(',').collect();
                let (p, r) = predict(self, &row);
                let m = Vector3::new(
                    self.col(&row, "x"),
                    self.col(&row, "y"),
                    self.col(&row, "z"),
                );
                s2 += (p - m).norm_squared();
                if let Some(r) = r {
                    let qm = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        self.col(&row, "qw"),
                        self.col(&row, "qx"),
                        self.col(&row, "qy"),
                        self.col(&row, "qz"),
                    ));
                    a2 += r.angle_to(&qm).powi(2);
                }
                n += 1;
            }
        }
        ((s2 / n as f64).sqrt(), (a2 / n as f64).sqrt(), n)
    }

    /// 2x what the noise allows for a 3D point (module doc), for per-axis noise `sigma`.
    fn bound(&self, sigma: f64) -> f64 {
        let p = self.outcome.free.len() as f64;
        let m = self.run.problem.n_residuals as f64;
        2.0 * sigma * (3.0 * p / m).sqrt()
    }
}

impl Drop for Case {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn tracker_prediction(c: &Case, row: &[&str]) -> (Vector3<f64>, Option<UnitQuaternion<f64>>) {
    let ti = c.header.iter().position(|h| h == "target").unwrap();
    let t = row[ti];
    let d = Vector3::new(
        c.param(&format!("trk.{t}.x")).0,
        c.param(&format!("trk.{t}.y")).0,
        c.param(&format!("trk.{t}.z")).0,
    );
    (
        (c.frame("trk.") * (c.tip(row) * Point3::from(d))).coords,
        None,
    )
}

fn pose_prediction(c: &Case, row: &[&str]) -> (Vector3<f64>, Option<UnitQuaternion<f64>>) {
    let m = c.frame("body.") * c.tip(row) * c.frame("body.marker.");
    (m.translation.vector, Some(m.rotation))
}

const TARGETS: &str = "type: tracker, frame: {xyz: [2500, 400, -350], rpy: [0.5, -0.3, 30]}, \
    targets: {A: [60, 0, 40], B: [-30, 52, 40], C: [-30, -52, 40]}, noise: 0.02, missing: 0.1";

#[test]
fn three_targets_on_a_6_joint_arm_predict_held_out_sightings_within_the_noise() {
    let c = case(
        "targets6",
        &common_ur10e(),
        UR10E_TRUTH,
        TARGETS,
        100,
        70,
        "",
    );
    let sigma = 0.02e-3;
    let (rms, _, n) = c.heldout(70, tracker_prediction);
    assert!(n > 60, "{n} held-out sightings");
    let bound = c.bound(sigma);
    eprintln!(
        "status {:?} iterations {} J {:e} n_res {} free {}",
        c.outcome.solution.status,
        c.outcome.solution.iterations,
        c.outcome.solution.final_cost,
        c.run.problem.n_residuals,
        c.outcome.free.len()
    );
    assert!(rms < bound, "held-out RMS {rms:e} m vs bound {bound:e} m");
    // the truth keeps the base and the flange at the drawing: frame and offsets are the truth's
    let truth = [
        ("trk.x", 2.5),
        ("trk.y", 0.4),
        ("trk.z", -0.35),
        ("trk.roll", 0.5f64.to_radians()),
        ("trk.pitch", (-0.3f64).to_radians()),
        ("trk.yaw", 30f64.to_radians()),
        ("trk.A.x", 0.06),
        ("trk.A.y", 0.0),
        ("trk.A.z", 0.04),
        ("trk.B.x", -0.03),
        ("trk.B.y", 0.052),
        ("trk.B.z", 0.04),
        ("trk.C.x", -0.03),
        ("trk.C.y", -0.052),
        ("trk.C.z", 0.04),
    ];
    for (name, t) in truth {
        let (x, s) = c.param(name);
        assert!(s.is_finite() && s > 0.0, "{name}: std {s}");
        assert!(
            (x - t).abs() < 3.0 * s,
            "{name}: {x} vs truth {t} (std {s})"
        );
    }
}

fn common_ur10e() -> String {
    crate::common::UR10E_DH.to_string()
}

/// A 7-joint arm with skewed axes (tests/common), the truth perturbed in its middle rows.
fn skewed7() -> (String, String) {
    let nominal = crate::common::SKEWED7_MDH.replace("tool: {xyz: [5, -10, 110]}\n", "");
    let truth = nominal
        .replace(
            "{name: j2, theta: 10, d: 0, a: 20, alpha: -75}",
            "{name: j2, theta: 10.05, d: 0.4, a: 20.3, alpha: -75.04}",
        )
        .replace(
            "{name: j4, theta: -5, d: 0, a: 30, alpha: 80}",
            "{name: j4, theta: -5.06, d: -0.3, a: 29.6, alpha: 80.03}",
        )
        .replace(
            "{name: j5, theta: 0, d: 390, a: -25, alpha: -70}",
            "{name: j5, theta: 0.04, d: 390.5, a: -25.2, alpha: -69.95}",
        );
    assert_ne!(nominal, truth);
    (nominal, truth)
}

#[test]
fn three_targets_on_a_7_joint_arm_predict_held_out_sightings_within_the_noise() {
    let (nominal, truth) = skewed7();
    let c = case("targets7", &nominal, &truth, TARGETS, 120, 90, "");
    let (rms, _, n) = c.heldout(90, tracker_prediction);
    assert!(n > 60, "{n} held-out sightings");
    let bound = c.bound(0.02e-3);
    assert!(rms < bound, "held-out RMS {rms:e} m vs bound {bound:e} m");
}

const POSE: &str = "type: pose, frame: {xyz: [-1200, 1300, 200], rpy: [0, 0, 120]}, \
    marker: {xyz: [0, 25, 70], rpy: [0, 0, 45]}, noise: 0.05, orientation_noise: 0.0114592";

#[test]
fn poses_on_a_6_joint_arm_predict_held_out_poses_within_the_noise() {
    let c = case("pose6", &common_ur10e(), UR10E_TRUTH, POSE, 80, 60, "");
    let (rms, angle, n) = c.heldout(60, pose_prediction);
    assert_eq!(n, 20);
    let bound = c.bound(0.05e-3);
    assert!(rms < bound, "held-out RMS {rms:e} m vs bound {bound:e} m");
    // orientation: the same leverage argument with 0.2 mrad per axis
    let p = c.outcome.free.len() as f64;
    let m = c.run.problem.n_residuals as f64;
    let abound = 2.0 * 0.2e-3 * (3.0 * p / m).sqrt();
    assert!(
        angle < abound,
        "held-out angle RMS {angle:e} rad vs {abound:e}"
    );
    let truth = [
        ("body.x", -1.2),
        ("body.y", 1.3),
        ("body.z", 0.2),
        ("body.yaw", 120f64.to_radians()),
        ("body.marker.x", 0.0),
        ("body.marker.y", 0.025),
        ("body.marker.z", 0.07),
        ("body.marker.yaw", 45f64.to_radians()),
    ];
    for (name, t) in truth {
        let (x, s) = c.param(name);
        assert!(s.is_finite() && s > 0.0, "{name}: std {s}");
        assert!(
            (x - t).abs() < 3.0 * s,
            "{name}: {x} vs truth {t} (std {s})"
        );
    }
}

#[test]
fn poses_on_a_7_joint_arm_predict_held_out_poses_within_the_noise() {
    let (nominal, truth) = skewed7();
    let c = case("pose7", &nominal, &truth, POSE, 100, 80, "");
    let (rms, _, n) = c.heldout(80, pose_prediction);
    assert_eq!(n, 20);
    let bound = c.bound(0.05e-3);
    assert!(rms < bound, "held-out RMS {rms:e} m vs bound {bound:e} m");
}

/// Rules that start the frame `prefix` 20 mm / 10 deg off the truth `t` (mm, deg) and every
/// `offsets` parameter at 0; the generated config is in SI units.
fn poor_start(prefix: &str, t: [f64; 6], offsets: &str) -> String {
    let off = [20.0, -20.0, 20.0, 10.0, -10.0, 10.0];
    let mut s = String::new();
    for (i, ((c, v), d)) in ["x", "y", "z", "roll", "pitch", "yaw"]
        .iter()
        .zip(t)
        .zip(off)
        .enumerate()
    {
        let si = if i < 3 {
            (v + d) * 1e-3
        } else {
            (v + d).to_radians()
        };
        s.push_str(&format!("  - {{match: \"{prefix}{c}\", value: {si}}}\n"));
    }
    if !offsets.is_empty() {
        s.push_str(&format!("  - {{match: \"{offsets}\", value: 0}}\n"));
    }
    s
}

#[test]
fn poor_starts_converge_to_the_closed_form_answer() {
    let good = case(
        "start-good",
        &common_ur10e(),
        UR10E_TRUTH,
        TARGETS,
        60,
        60,
        "",
    );
    let rules = poor_start(
        "trk.",
        [2500.0, 400.0, -350.0, 0.5, -0.3, 30.0],
        // every offset unknown (0): a start with every reflector at one point is a singular
        // point of the parameters; the rank test is made at the closed-form offsets, the solve
        // starts at these
        "trk.[ABC].[xyz]",
    );
    let poor = case(
        "start-poor",
        &common_ur10e(),
        UR10E_TRUTH,
        TARGETS,
        60,
        60,
        &rules,
    );
    // the poor start is where the solve started
    let i = (poor.run.problem.params.params.iter())
        .position(|p| p.name == "trk.x")
        .unwrap();
    assert!(
        (poor.outcome.x0[i] - 2.52).abs() < 1e-9,
        "start {}",
        poor.outcome.x0[i]
    );
    let a = (poor.run.problem.params.params.iter())
        .position(|p| p.name == "trk.A.x")
        .unwrap();
    assert_eq!(poor.outcome.x0[a], 0.0, "the offsets start unknown");
    // nothing the reflectors' spread determines is held at the singular start
    assert_eq!(good.run.ident.free, poor.run.ident.free);
    assert_eq!(good.outcome.free, poor.outcome.free);
    // the same answer: the same predicted sightings (parameters in a gauge may differ: the
    // ones held take their start)
    same_predictions(&good, &poor, tracker_prediction);
    let good = case(
        "pstart-good",
        &common_ur10e(),
        UR10E_TRUTH,
        POSE,
        60,
        60,
        "",
    );
    let mut rules = poor_start(
        "body.",
        [-1200.0, 1300.0, 200.0, 0.0, 0.0, 120.0],
        "body.marker.*",
    );
    rules.push_str(&poor_start(
        "body.marker.",
        [0.0, 25.0, 70.0, 0.0, 0.0, 45.0],
        "body.marker.[xyz]",
    ));
    let poor = case(
        "pstart-poor",
        &common_ur10e(),
        UR10E_TRUTH,
        POSE,
        60,
        60,
        &rules,
    );
    same_predictions(&good, &poor, pose_prediction);
}

type Predict = fn(&Case, &[&str]) -> (Vector3<f64>, Option<UnitQuaternion<f64>>);

fn same_predictions(a: &Case, b: &Case, predict: Predict) {
    for rows in &a.clean {
        for l in rows {
            let row: Vec<&str> = l.split(',').collect();
            let (pa, ra) = predict(a, &row);
            let (pb, rb) = predict(b, &row);
            assert!((pa - pb).norm() < 1e-9, "{pa} vs {pb}");
            if let (Some(ra), Some(rb)) = (ra, rb) {
                assert!(ra.angle_to(&rb) < 1e-9);
            }
        }
    }
}

/// The z-scores (error over reported std) of the compared parameters, and each measurement's
/// `(name, noise, source)`.
type Mixed = (Vec<(&'static str, f64)>, Vec<(String, f64, String)>);

/// A probe on fixed points and a three-reflector tracker in one run: the probe's TCP and the
/// reflectors' offsets on one flange, one robot, both recovered (the truth keeps base and
/// flange at the drawing, so frame, offsets and TCP compare with it directly). `noise` is the
/// `noise:` clause of both measurement blocks (or empty). Returns the z-scores (error over
/// reported std) of the compared parameters and each measurement's noise as reported.
fn probe_and_reflectors(tag: &str, noise: &str) -> Mixed {
    // the tracker frame and offsets, and one robot for both: its middle rows (the truth moves
    // them by up to 0.5 mm)
    let truth = [
        ("trk.x", 2.5),
        ("trk.y", 0.4),
        ("trk.z", -0.35),
        ("trk.yaw", 30f64.to_radians()),
        ("trk.A.x", 0.06),
        ("trk.B.y", 0.052),
        ("trk.C.z", 0.04),
    ];
    probe_and(tag, TARGETS, "name: trk, type: tracker", noise, &truth)
}

/// Probe points (TCP [2, -3, 150] mm, 3 points x 15 poses, 0.02 mm per axis) and the sensor
/// `sensor` (simulate's `sensor:` keys, 60 configurations) in one run, the sensor's block
/// `block` (without `file`) and both blocks' `noise` clause; z-scores (error over reported
/// std) of the TCP, the robot's middle rows and `truth`, and each measurement's noise.
fn probe_and(
    tag: &str,
    sensor: &str,
    block: &str,
    noise: &str,
    truth: &[(&'static str, f64)],
) -> Mixed {
    let dir = std::env::temp_dir().join(format!("kincal-sensors-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("nominal.dh.yaml"), common_ur10e()).unwrap();
    std::fs::write(dir.join("truth.dh.yaml"), UR10E_TRUTH).unwrap();
    let head = "robot: {dh: nominal.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\n\
                truth: {dh: truth.dh.yaml}\n";
    std::fs::write(
        dir.join("probe.yaml"),
        format!("{head}tool: [2, -3, 150]\npoints: 3\nposes_per_point: 15\norientation_spread: 60\npointing_noise: 0.02\nseed: 3\n"),
    )
    .unwrap();
    std::fs::write(
        dir.join("trk.yaml"),
        format!("{head}sensor: {{{sensor}, configurations: 60}}\nseed: 4\n"),
    )
    .unwrap();
    let write = kincal::publish::simulation::write_experiment;
    let probe = write(&dir.join("probe.yaml"), &dir.join("probe")).unwrap();
    let trk = write(&dir.join("trk.yaml"), &dir.join("trk")).unwrap();
    let config = dir.join("both.yaml");
    std::fs::write(
        &config,
        format!(
            "robot: {{dh: nominal.dh.yaml}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\n\
             measurements:\n  - {{name: points, type: probe-point, file: {}{noise}}}\n  - {{{block}, file: {}{noise}}}\n\
             solver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
            probe.data.display(),
            trk.data.display()
        ),
    )
    .unwrap();
    let run = prepare_config(Config::load(&config).unwrap(), None).unwrap();
    let outcome = solve(&run, |_| {}).unwrap();
    let param = |name: &str| {
        let i = (run.problem.params.params.iter())
            .position(|p| p.name == name)
            .unwrap_or_else(|| panic!("no parameter {name}"));
        (outcome.x[i], outcome.std[i])
    };
    // the probe's TCP and the sensor's offsets or marker on the same flange, its frame, and
    // one robot for both: its middle rows (the truth moves them by up to 0.5 mm)
    let common = [
        ("tool.x", 0.002),
        ("tool.y", -0.003),
        ("tool.z", 0.15),
        ("shoulder_lift_joint.a", -0.6122),
        ("elbow_joint.a", -0.572),
    ];
    let z = (common.iter().chain(truth))
        .map(|&(name, t)| {
            let (x, s) = param(name);
            assert!(s.is_finite() && s > 0.0, "{name}: std {s}");
            (name, (x - t) / s)
        })
        .collect();
    let noise = (outcome.noise.iter())
        .map(|n| (n.measurement.clone(), n.noise, n.source.to_string()))
        .collect();
    let _ = std::fs::remove_dir_all(&dir);
    (z, noise)
}

/// Each measurement gives its noise (0.02 mm per axis: 0.0346 mm RMS 3D), so the two are
/// weighted by it and the reported std are the likelihood's. Measured z-scores: tool.y 2.56,
/// tool.z -1.60, trk.A.x -1.22, trk.x 1.15, elbow_joint.a -1.09, the others under 1.
#[test]
fn probe_points_and_three_reflectors_calibrate_one_robot_together() {
    let (z, noise) = probe_and_reflectors("mixed", ", noise: 3.46e-5");
    for (name, z) in z {
        assert!(z.abs() < 3.0, "{name}: {z:.2} std from the truth");
    }
    assert!(noise.iter().all(|(_, _, s)| s == "given"), "{noise:?}");
}

/// The same run without `noise:`: the types differ, so each measurement's noise is estimated
/// from a first unweighted fit and weighs it (before, every residual counted alike, a probe
/// series' `sqrt(m)`-scaled residuals outweighed the tracker's, and the TCP came out 4.6
/// reported std off). Measured z-scores (error over reported std): tool.y 2.47, tool.z -1.55,
/// trk.A.x -1.23, trk.x 1.16, elbow_joint.a -1.08, the others under 1 (with the given noise:
/// 2.56, -1.60, -1.22, 1.15, -1.09); estimated noises 0.0368 mm (points) and 0.0352 mm (trk)
/// for 0.0346 mm simulated.
#[test]
fn probe_points_and_three_reflectors_without_noise_are_weighted_by_estimated_noise() {
    let (z, noise) = probe_and_reflectors("mixed-est", "");
    for (name, z) in &z {
        assert!(z.abs() < 3.0, "{name}: {z:.2} std from the truth");
    }
    assert_eq!(noise.len(), 2);
    for (name, n, source) in &noise {
        assert_eq!(source, "estimated", "{name}");
        // 0.0346 mm RMS 3D simulated; the estimate from ~100 (probe) and ~480 (tracker)
        // degrees of freedom within 25 %
        assert!((n / 3.46e-5 - 1.0).abs() < 0.25, "{name}: noise {n:e} m");
    }
}

/// Probe points and 6D poses (0.05 mm / 0.2 mrad per axis) in one run without `noise:`: the
/// pose's frame and marker, the probe's TCP and one robot recovered, each measurement weighted
/// by its estimated noise. Measured z-scores: tool.y 2.79 (the same probe data as the tracker
/// runs, 2.47 there), body.z -1.64, tool.z -1.39, the others under 0.7; estimated noises
/// 0.0369 mm (points, RMS 3D; 0.0346 simulated) and 0.0497 mm (body, one residual; 0.05).
#[test]
fn probe_points_and_poses_calibrate_one_robot_together() {
    let truth = [
        ("body.x", -1.2),
        ("body.y", 1.3),
        ("body.z", 0.2),
        ("body.yaw", 120f64.to_radians()),
        ("body.marker.x", 0.0),
        ("body.marker.y", 0.025),
        ("body.marker.z", 0.07),
        ("body.marker.yaw", 45f64.to_radians()),
    ];
    let block = "name: body, type: pose, position_sigma: 5.0e-5, orientation_sigma: 2.0e-4";
    let (z, noise) = probe_and("mixed-pose", POSE, block, "", &truth);
    for (name, z) in &z {
        assert!(z.abs() < 3.0, "{name}: {z:.2} std from the truth");
    }
    assert_eq!(noise.len(), 2);
    for ((name, n, source), simulated) in noise.iter().zip([3.46e-5, 5e-5]) {
        assert_eq!(source, "estimated", "{name}");
        assert!((n / simulated - 1.0).abs() < 0.25, "{name}: noise {n:e} m");
    }
}
