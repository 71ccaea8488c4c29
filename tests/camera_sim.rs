//! The camera measurement end to end from `kincal simulate` (`sensor: {type: camera}`): a
//! 6-joint arm with an eye-in-hand camera and a 7-joint arm with an eye-to-hand camera, their
//! geometry perturbed, the camera's intrinsics (with distortion), hand-eye transform and the
//! target pose hidden, 0.3 px of detector noise. The simulation's noise has a stream of its own
//! (src/simulate/camera.rs), so the noise-free twin of a spec sees the same images at the exact
//! truth: the held-out images are predicted with the fitted robot, camera and target by a
//! projection written out here (OpenCV's formula, independent of the plugin) and compared with
//! the noise-free corners.
//!
//! The bound: a least-squares fit of `p` parameters to `m` residuals of noise `sigma` predicts a
//! new residual like the old ones with an error of about `sigma sqrt(p / m)` (the fitted
//! model's scatter, the trace of the hat matrix over the residuals), so a corner (2 residuals)
//! with an RMS error of `sigma sqrt(2 p / m)`; the guard is twice that. Intrinsics and the camera
//! frame are compared with their reported std (3 std); the camera frame sits on a gauge (the tip
//! frame eye-in-hand, the base frame eye-to-hand), so its truth is carried through the difference
//! the held parameters of that end make (those the identifiability analysis holds for the camera
//! frame, or for the base): a constant transform of the tip or base frame for a DH arm; for a
//! full model's joint frames the held parameters are the gauge to first order only, and how
//! much the transform varies over the images is added to the allowance (printed).

use kincal::calibrate::{Outcome, Run, prepare_config, solve};
use kincal::config::Config;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2};
use std::path::{Path, PathBuf};

const SIGMA: f64 = 0.3;

struct Case {
    dir: PathBuf,
    run: Run,
    outcome: Outcome,
    /// Noise-free rows per image (all images).
    clean: Vec<Vec<String>>,
    header: Vec<String>,
    truth: serde_json::Value,
    eye_in_hand: bool,
    /// Training images (the first ones).
    train: usize,
    cols: u32,
    square: f64,
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Simulate the spec `spec` (with `NOISE` where the pixel noise goes) into a temporary
/// directory, keep the first `train` images of the noisy data, calibrate.
fn case(name: &str, spec: &str, n: usize, train: usize) -> Case {
    let dir = std::env::temp_dir().join(format!("kincal-camera-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = |noise: f64| {
        spec.replace("NOISE", &noise.to_string())
            .replace("IMAGES", &n.to_string())
            .replace("ROOT", &root().display().to_string())
    };
    std::fs::write(dir.join("noisy.yaml"), text(SIGMA)).unwrap();
    std::fs::write(dir.join("clean.yaml"), text(0.0)).unwrap();
    let write = kincal::publish::simulation::write_experiment;
    let noisy = write(&dir.join("noisy.yaml"), &dir.join("noisy")).unwrap();
    let clean = write(&dir.join("clean.yaml"), &dir.join("clean")).unwrap();
    let image = |l: &str| l.split(',').next().unwrap()[3..].parse::<usize>().unwrap();
    let all = std::fs::read_to_string(&noisy.data).unwrap();
    let mut lines = all.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let mut kept = vec![header.join(",")];
    kept.extend(lines.filter(|l| image(l) < train).map(String::from));
    std::fs::write(&noisy.data, kept.join("\n") + "\n").unwrap();
    let mut rows = vec![Vec::new(); n];
    for l in std::fs::read_to_string(&clean.data)
        .unwrap()
        .lines()
        .skip(1)
    {
        rows[image(l)].push(l.to_string());
    }
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("noisy/truth.json")).unwrap())
            .unwrap();
    let cfg = std::fs::read_to_string(&noisy.config).unwrap();
    let grid = |k: &str| -> f64 {
        let at = cfg.find(k).unwrap() + k.len();
        let end = cfg[at..].find([',', '}', ']']).unwrap();
        cfg[at..at + end].trim().parse().unwrap()
    };
    let run = prepare_config(Config::load(&noisy.config).unwrap(), None).unwrap();
    let outcome = solve(&run, |_| {}).unwrap();
    Case {
        dir,
        run,
        outcome,
        clean: rows,
        header,
        truth,
        eye_in_hand: cfg.contains("eye-in-hand"),
        train,
        cols: grid("grid: [") as u32,
        square: grid("square:"),
    }
}

impl Drop for Case {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn iso(v: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_euler_angles(v[3], v[4], v[5]),
    )
}

const FRAME: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];
const INTRINSICS: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

impl Case {
    fn index(&self, name: &str) -> usize {
        (self.run.problem.params)
            .index(name)
            .unwrap_or_else(|| panic!("no parameter {name}"))
    }

    fn param(&self, name: &str) -> (f64, f64) {
        let i = self.index(name);
        (self.outcome.x[i], self.outcome.std[i])
    }

    fn true_own(&self, name: &str) -> f64 {
        (self.truth["sensor"].as_array().unwrap().iter())
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("no truth of {name}"))["truth"]
            .as_f64()
            .unwrap()
    }

    fn true_kin(&self) -> Vec<f64> {
        (self.truth["parameters"].as_array().unwrap().iter())
            .map(|p| p["truth"].as_f64().unwrap())
            .collect()
    }

    fn frame(&self, prefix: &str) -> Isometry3<f64> {
        let v: Vec<f64> = FRAME
            .iter()
            .map(|c| self.param(&format!("{prefix}{c}")).0)
            .collect();
        iso(&v)
    }

    /// The tip frame of kinematic parameters `p` (tool zero) at `q`.
    fn tip(&self, p: &[f64], q: &[f64]) -> Isometry3<f64> {
        let model = &self.run.problem.model;
        let mut p = p[..model.n_params()].to_vec();
        for &k in &model.tool_params {
            p[k] = 0.0;
        }
        let pose = model.prepare(&p).pose(q);
        Isometry3::from_parts(
            Translation3::from(pose.position),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(pose.rotation)),
        )
    }

    fn joints(&self, row: &[&str]) -> Vec<f64> {
        let model = &self.run.problem.model;
        (model.joint_names.iter())
            .map(|n| {
                row[self.header.iter().position(|h| h == n).unwrap()]
                    .parse()
                    .unwrap()
            })
            .collect()
    }

    /// The corner of a CSV row predicted at the estimate: OpenCV's projection written out.
    fn predict(&self, row: &[&str]) -> Vector2<f64> {
        let k: Vec<f64> = INTRINSICS
            .iter()
            .map(|n| self.param(&format!("cam.{n}")).0)
            .collect();
        let (cam, target) = (self.frame("cam."), self.frame("cam.target."));
        let tip = self.tip(&self.outcome.x, &self.joints(row));
        let id: u32 = row[self.header.len() - 3].parse().unwrap();
        let point =
            Point3::new(f64::from(id % self.cols), f64::from(id / self.cols), 0.0) * self.square;
        let p = if self.eye_in_hand {
            (tip * cam).inverse() * target * point
        } else {
            cam.inverse() * tip * target * point
        };
        let (x, y) = (p.x / p.z, p.y / p.z);
        let r2 = x * x + y * y;
        let radial = 1.0 + k[4] * r2 + k[5] * r2 * r2 + k[8] * r2 * r2 * r2;
        let xd = x * radial + 2.0 * k[6] * x * y + k[7] * (r2 + 2.0 * x * x);
        let yd = y * radial + k[6] * (r2 + 2.0 * y * y) + 2.0 * k[7] * x * y;
        Vector2::new(k[0] * xd + k[2], k[1] * yd + k[3])
    }

    /// RMS corner error (px) of the predictions of the noise-free corners of images `from..`.
    fn heldout(&self, from: usize) -> (f64, usize) {
        let (mut s2, mut n) = (0.0, 0usize);
        for l in self.clean[from..].iter().flatten() {
            let row: Vec<&str> = l.split(',').collect();
            let m = row.len();
            let uv = Vector2::new(row[m - 2].parse().unwrap(), row[m - 1].parse().unwrap());
            s2 += (self.predict(&row) - uv).norm_squared();
            n += 1;
        }
        ((s2 / n as f64).sqrt(), n)
    }

    /// 2x what the noise allows for a corner (module doc).
    fn bound(&self) -> f64 {
        let p = self.outcome.free.len() as f64;
        let m = self.run.problem.n_residuals as f64;
        2.0 * SIGMA * (2.0 * p / m).sqrt()
    }

    /// The truth with the held kinematic parameters whose reason (the identifiability
    /// analysis's) contains `names` at their estimate: the gauge of one end of the chain.
    fn held_at_estimate(&self, names: &str) -> Vec<f64> {
        let mut p = self.true_kin();
        let report = kincal::report_data::build(&self.run, &self.outcome);
        for (i, v) in p.iter_mut().enumerate() {
            let row = &report.parameters[i];
            if !self.outcome.free.contains(&i)
                && row.reason.contains(names)
                && !row.reason.contains("cam.target")
            {
                *v = self.outcome.x[i];
            }
        }
        p
    }

    /// The true camera frame as the run's gauge sees it (module doc) at the first image's
    /// joints, and how much that transform varies over the first ten images (m, rad): 0 for an
    /// exact rigid gauge (a DH arm's), second-order small where the held parameters are
    /// equivalent to the gauge only to first order (a full model's joint frames).
    fn camera_truth_in_gauge(&self) -> (Isometry3<f64>, f64, f64) {
        let truth = self.true_kin();
        let x_true = iso(&FRAME.map(|c| self.true_own(&format!("cam.{c}"))));
        let rows: Vec<Vec<f64>> = (self.clean.iter().take(10))
            .map(|im| self.joints(&im[0].split(',').collect::<Vec<_>>()))
            .collect();
        let at = |q: &[f64]| {
            if self.eye_in_hand {
                // flange_true = flange_held D: the camera seen from the held flange is D X
                let held = self.held_at_estimate("cam.");
                self.tip(&held, q).inverse() * self.tip(&truth, q) * x_true
            } else {
                // tip_true = L tip_held: the camera in the held base is L^-1 X
                let held = self.held_at_estimate("base");
                (self.tip(&truth, q) * self.tip(&held, q).inverse()).inverse() * x_true
            }
        };
        let a = at(&rows[0]);
        let (mut dt, mut da) = (0.0f64, 0.0f64);
        for q in &rows[1..] {
            let b = at(q);
            dt = dt.max((a.translation.vector - b.translation.vector).norm());
            da = da.max(a.rotation.angle_to(&b.rotation));
        }
        (a, dt, da)
    }

    fn check_recovery(&self, name: &str) {
        let (rms, n) = self.heldout(self.train);
        let bound = self.bound();
        eprintln!("{name}: held-out corners RMS {rms:.4} px over {n} corners, bound {bound:.4} px");
        assert!(n > 0 && rms < bound, "{name}: {rms} px >= {bound} px");
        for k in INTRINSICS {
            let (v, s) = self.param(&format!("cam.{k}"));
            if !s.is_finite() {
                continue; // held (fixed or weak): not an estimate to compare
            }
            let t = self.true_own(&format!("cam.{k}"));
            eprintln!(
                "{name}: cam.{k} {v:.6} truth {t:.6} std {s:.3e} ({:.2} std)",
                (v - t) / s
            );
            assert!(
                (v - t).abs() < 3.0 * s,
                "{name}: cam.{k} {v} vs {t} (std {s})"
            );
        }
        let (t, dt, da) = self.camera_truth_in_gauge();
        eprintln!("{name}: the gauge transform varies by {dt:.3e} m, {da:.3e} rad over the images");
        let tv = t.translation.vector;
        let tr = kincal::model::urdf::rpy_of(&t.rotation);
        for (i, c) in FRAME.iter().enumerate() {
            let (v, s) = self.param(&format!("cam.{c}"));
            let (want, slack) = if i < 3 { (tv[i], dt) } else { (tr[i - 3], da) };
            eprintln!("{name}: cam.{c} {v:.6} truth {want:.6} std {s:.3e}");
            assert!(
                s.is_finite() && (v - want).abs() < 3.0 * s + slack,
                "{name}: cam.{c} {v} vs {want} (std {s}, gauge slack {slack:.3e})"
            );
        }
    }
}

fn ur10e_spec() -> String {
    "robot: {dh: ROOT/robots/ur10e.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\n\
     truth: {dh: ROOT/configs/sim/ur10e-paper-identified.dh.yaml}\n\
     sensor: {type: camera, mount: eye-in-hand, configurations: IMAGES, \
     intrinsics: {fx: 905, fy: 902, cx: 646, cy: 478, distortion: [-0.12, 0.08, 0.0008, -0.0005, 0], width: 1280, height: 960}, \
     extrinsics: {xyz: [5, 65, 45], rpy: [0.5, -1, 90]}, target: {grid: [9, 6], square: 30}, \
     target_pose: {xyz: [800, 150, 20], rpy: [180, 0, 25]}, distance: [350, 700], max_angle: 35, noise: NOISE}\n\
     seed: 2626\n"
        .into()
}

#[test]
fn eye_in_hand_on_a_6_joint_arm_recovers_the_hidden_truth() {
    let mut c = case("eih", &ur10e_spec(), 50, 40);
    c.check_recovery("eye-in-hand UR10e");
    outputs_are_present_and_loadable(&mut c);
}

#[test]
fn eye_to_hand_on_a_7_joint_arm_recovers_the_hidden_truth() {
    let spec = std::fs::read_to_string(root().join("configs/sim/iiwa14-camera.yaml"))
        .unwrap()
        .replace("../../robots", "ROOT/robots")
        .replace("configurations: 40", "configurations: IMAGES")
        .replace("noise: 0.3", "noise: NOISE");
    let c = case("eth", &spec, 50, 40);
    c.check_recovery("eye-to-hand iiwa14");
}

/// The published set of a camera run: the camera_info round-trips to the estimate, the
/// optical frame's link in calibrated.urdf is the estimate, the per-image report and plots.
fn outputs_are_present_and_loadable(c: &mut Case) {
    let out = c.dir.join("out");
    kincal::publish::publish(&c.run, &mut c.outcome, &out, &Default::default()).unwrap();
    let k = kincal_camera::info::read(&out.join("cam.camera_info.yaml")).unwrap();
    for (n, v) in INTRINSICS.iter().zip(k.to_array()) {
        let (e, _) = c.param(&format!("cam.{n}"));
        assert!(
            (v - e).abs() <= 1e-12 * e.abs().max(1.0),
            "camera_info {n}: {v} vs {e}"
        );
    }
    assert_eq!((k.width, k.height), (1280, 960));
    let urdf = std::fs::read_to_string(out.join("calibrated.urdf")).unwrap();
    let doc = roxmltree::Document::parse(&urdf).unwrap();
    let joint = (doc.descendants())
        .find(|n| n.has_tag_name("joint") && n.attribute("name") == Some("cam_joint"))
        .expect("cam_joint in calibrated.urdf");
    assert_eq!(joint.attribute("type"), Some("fixed"));
    let child = |tag: &str, attr: &str| -> String {
        (joint.children())
            .find(|n| n.has_tag_name(tag))
            .and_then(|n| n.attribute(attr))
            .unwrap()
            .to_string()
    };
    assert_eq!(child("child", "link"), "cam_optical_frame");
    assert_eq!(child("parent", "link"), "flange");
    let nums =
        |s: String| -> Vec<f64> { s.split_whitespace().map(|v| v.parse().unwrap()).collect() };
    let (xyz, rpy) = (nums(child("origin", "xyz")), nums(child("origin", "rpy")));
    let linked = iso(&[xyz, rpy].concat());
    let est = c.frame("cam.");
    assert!((linked.to_homogeneous() - est.to_homogeneous()).norm() < 1e-12);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let cam = &report["cameras"][0];
    assert_eq!(cam["per_image"].as_array().unwrap().len(), 40);
    assert_eq!(cam["worst"].as_array().unwrap().len(), 10);
    let rms = cam["rms"].as_f64().unwrap();
    // the fit leaves the noise: sqrt(2) sigma per corner, less the fitted share
    assert!(rms > SIGMA && rms < 1.5 * SIGMA, "fit RMS {rms} px");
    for f in ["reprojection-cam.svg", "image-plane-cam.svg", "report.md"] {
        assert!(out.join(f).is_file(), "{f}");
    }
}

#[test]
fn cross_validation_by_image_predicts_the_left_out_images() {
    let c = case("cv", &ur10e_spec(), 30, 30);
    let cv =
        kincal::crossval::run(&c.run.config.file, kincal::crossval::Split::Image(2), None).unwrap();
    assert_eq!(cv.by, "image=2");
    let folds = &cv.settings[0].folds;
    assert_eq!(folds.len(), 2);
    for f in folds {
        let h = f.held_out.as_ref().expect("a fold of held-out images");
        let t = &h.total[0];
        eprintln!(
            "{}: left-out RMS {:.4} px ({})",
            f.left_out, t.calibrated.rms, f.status
        );
        // a left-out corner against its noisy measurement: the noise (sqrt(2) sigma per
        // corner) plus the prediction error of half the images (module doc's bound, 2x)
        assert_eq!(t.unit, "px");
        let p = c.outcome.free.len() as f64;
        let m = c.run.problem.n_residuals as f64 / 2.0;
        let allowed = (2.0f64.sqrt() * SIGMA).hypot(2.0 * SIGMA * (2.0 * p / m).sqrt()) * 1.1;
        assert!(
            t.calibrated.rms < allowed,
            "{} px >= {allowed} px",
            t.calibrated.rms
        );
    }
}

#[test]
fn noise_free_corners_are_the_projection_of_the_truth_and_in_view() {
    let dir = std::env::temp_dir().join(format!("kincal-camera-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("s.yaml"),
        ur10e_spec()
            .replace("NOISE", "0")
            .replace("IMAGES", "12")
            .replace("ROOT", &root().display().to_string()),
    )
    .unwrap();
    let spec: kincal::simulate::Spec =
        serde_yaml::from_str(&std::fs::read_to_string(dir.join("s.yaml")).unwrap()).unwrap();
    let exp = kincal::simulate::generate(&spec, &dir).unwrap();
    let d = exp.sensor.as_ref().unwrap().camera.as_ref().unwrap();
    assert_eq!(d.images, 12);
    assert_eq!(d.corners.len(), 12 * 54);
    let mut p = exp.truth.clone();
    for &k in &exp.model.tool_params {
        p[k] = 0.0;
    }
    let prep = exp.model.prepare(&p);
    let k = d.intrinsics;
    for c in &d.corners {
        let pose = prep.pose(&c.q);
        let tip = Isometry3::from_parts(
            Translation3::from(pose.position),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(pose.rotation)),
        );
        let id = c.corner;
        let point = Point3::new(f64::from(id % 9), f64::from(id / 9), 0.0) * 0.03;
        let pc = (tip * d.camera).inverse() * d.target_pose * point;
        let (x, y) = (pc.x / pc.z, pc.y / pc.z);
        let r2 = x * x + y * y;
        let dd = k.dist;
        let radial = 1.0 + dd[0] * r2 + dd[1] * r2 * r2 + dd[4] * r2 * r2 * r2;
        let u = k.fx * (x * radial + 2.0 * dd[2] * x * y + dd[3] * (r2 + 2.0 * x * x)) + k.cx;
        let v = k.fy * (y * radial + dd[2] * (r2 + 2.0 * y * y) + 2.0 * dd[3] * x * y) + k.cy;
        assert!(pc.z > 0.3 && (u - c.uv.x).abs() < 1e-9 && (v - c.uv.y).abs() < 1e-9);
        assert!((0.0..=1279.0).contains(&u) && (0.0..=959.0).contains(&v));
        for (qv, (lo, hi)) in c.q.iter().zip(&exp.model.limits) {
            assert!(lo.is_none_or(|l| *qv >= l) && hi.is_none_or(|h| *qv <= h));
            assert!(
                qv.abs() <= std::f64::consts::PI + 1e-12,
                "joint wrapped: {qv}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_camera_plan_keeps_the_target_in_view_within_the_joint_ranges() {
    let p = kincal::plan_camera::run(&root().join("configs/plan-ur10e-camera.yaml")).unwrap();
    assert_eq!(p.images.len(), 30);
    for im in &p.images {
        assert_eq!(im.corners, 54);
        for (v, r) in im.q.iter().zip(&p.ranges) {
            assert!(r.lower <= *v && *v <= r.upper && r.lower >= -std::f64::consts::PI - 1e-9);
        }
        assert!(im.tilt <= 35f64.to_radians() + 1e-6 && (0.3..0.75).contains(&im.distance));
    }
    let csv = kincal::plan_camera::poses_csv(&p);
    assert_eq!(csv.lines().count(), 31);
}

#[test]
fn bad_camera_specs_name_the_key() {
    let dir = root().join("configs/sim");
    for (from, to, key) in [
        ("mount: eye-in-hand", "mount: eye-on-hand", "sensor.mount"),
        ("grid: [9, 6]", "grid: [1, 6]", "sensor.target"),
        ("noise: NOISE", "noise: -1", "sensor.noise"),
        ("max_angle: 35", "max_angle: 90", "sensor.max_angle"),
        (
            "distance: [350, 700]",
            "distance: [700, 350]",
            "sensor.distance",
        ),
        (
            "target_pose: {xyz: [800, 150, 20]",
            "target_pose: {xyz: [8000, 150, 20]",
            "sensor.target_pose",
        ),
    ] {
        let text = ur10e_spec()
            .replace(from, to)
            .replace("NOISE", "0.3")
            .replace("IMAGES", "5")
            .replace("ROOT", &root().display().to_string());
        let spec: kincal::simulate::Spec = serde_yaml::from_str(&text).unwrap();
        let e = kincal::simulate::generate(&spec, &dir)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(key), "{key}: {e}");
    }
}
