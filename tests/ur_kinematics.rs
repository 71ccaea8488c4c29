//! Universal Robots kinematics files: read (the ROS 2 description's own UR10e file), written
//! from a URDF, applied to a URDF and used as a robot; FK checked against a product of the
//! file's transforms computed here, independently of kincal's chain code.

use kincal::model::ur_kinematics::{UR_KEYS, UrKinematics};
use kincal::model::urdf::{load_urdf, parse_urdf};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const FACTORY: &str = "tests/fixtures/ur10e_default_kinematics.yaml";

fn root(p: &str) -> std::path::PathBuf {
    Path::new(ROOT).join(p)
}

fn qs() -> Vec<[f64; 6]> {
    (0..25)
        .map(|i| std::array::from_fn(|j| ((i * 5 + j * 11) as f64 * 0.29).sin() * 3.0))
        .collect()
}

/// base_link_inertia -> tool0 of a kinematics file, straight from its numbers:
/// prod_k origin_k Rz(q_k), then wrist_3 -> flange rpy(0, -pi/2, -pi/2), flange -> tool0
/// rpy(pi/2, 0, pi/2) (the description's fixed frames).
fn fk_of_file(k: &UrKinematics, q: &[f64; 6]) -> Isometry3<f64> {
    let iso = |o: [f64; 6]| {
        Isometry3::from_parts(
            Translation3::new(o[0], o[1], o[2]),
            UnitQuaternion::from_euler_angles(o[3], o[4], o[5]),
        )
    };
    let h = std::f64::consts::FRAC_PI_2;
    let mut t = Isometry3::identity();
    for (o, qk) in k.origins.iter().zip(q) {
        t = t * iso(*o) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), *qk);
    }
    t * iso([0.0, 0.0, 0.0, 0.0, -h, -h]) * iso([0.0, 0.0, 0.0, h, 0.0, h])
}

fn dist(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm() + a.rotation.angle_to(&b.rotation)
}

#[test]
fn reads_the_ros2_description_file() {
    let k = UrKinematics::load(&root(FACTORY)).unwrap();
    assert_eq!(k.hash, "calib_5119701370761913513");
    assert_eq!(k.origins[0][2], 0.1807);
    assert_eq!(k.origins[3][0], -0.57155);
    assert_eq!(k.origins[5][4], std::f64::consts::PI);
    // Written and read back: the same numbers bit for bit, the same hash.
    let back = UrKinematics::parse(&k.to_yaml(), "back.yaml").unwrap();
    assert_eq!(back, k);
}

#[test]
fn applied_to_the_urdf_the_file_gives_its_own_fk_and_reads_back() {
    let k = UrKinematics::load(&root(FACTORY)).unwrap();
    let urdf = load_urdf(&root("robots/ur10e.urdf"), None, None).unwrap();
    let applied = k.apply(&urdf).unwrap();
    // ur10e.urdf has no base_link -> base_link_inertia turn, so its base is the file's frame.
    for q in qs() {
        let d = dist(&applied.chain.tip_pose(&q), &fk_of_file(&k, &q));
        assert!(d < 1e-12, "applied URDF FK differs by {d}");
    }
    // The patched URDF text gives the file back, and the standalone chain the same FK.
    let back =
        UrKinematics::from_urdf(&parse_urdf(&applied.text, "x", None, None).unwrap()).unwrap();
    for (a, b) in back.origins.iter().zip(&k.origins) {
        let d = dist(
            &kincal::model::ur_kinematics::iso_of(a),
            &kincal::model::ur_kinematics::iso_of(b),
        );
        assert!(d < 1e-12, "{d}");
    }
    let alone = k.to_urdf_source("f").unwrap();
    for q in qs() {
        let d = dist(&alone.chain.tip_pose(&q), &fk_of_file(&k, &q));
        assert!(d < 1e-12, "standalone FK differs by {d}");
    }
}

#[test]
fn urdf_to_ur_kinematics_to_chain_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("calib.yaml");
    let st = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args([
            "convert",
            root("robots/ur10e.urdf").to_str().unwrap(),
            "--to",
            "ur-kinematics",
            "-o",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = std::fs::read_to_string(&out).unwrap();
    for key in UR_KEYS {
        assert!(text.contains(&format!("  {key}:\n    x: ")), "{text}");
    }
    assert!(
        text.contains("roll: 1.5707963267948966\n"),
        "pi/2 without float noise: {text}"
    );
    assert!(text.contains("  hash: calib_"));
    let urdf = load_urdf(&root("robots/ur10e.urdf"), None, None)
        .unwrap()
        .chain;
    // As a run's robot: `robot: {ur_kinematics: calib.yaml}`.
    let robot: kincal::config::RobotConfig =
        kincal::input::from_yaml_str("{ur_kinematics: calib.yaml}").unwrap();
    let (_, model) = kincal::calibrate::build_robot(&robot, None, |p| dir.path().join(p)).unwrap();
    let chain = model.calibrated_chain(&vec![0.0; model.n_params()]);
    for q in qs() {
        let d =
            (urdf.tip_pose(&q).translation.vector - chain.tip_pose(&q).translation.vector).norm();
        assert!(d < 1e-12, "FK differs by {d} m");
    }
}

#[test]
fn a_run_can_start_from_the_factory_file_applied_to_the_urdf() {
    let k = UrKinematics::load(&root(FACTORY)).unwrap();
    let robot: kincal::config::RobotConfig = kincal::input::from_yaml_str(&format!(
        "{{urdf: {}, ur_kinematics: {}}}",
        root("robots/ur10e.urdf").display(),
        root(FACTORY).display()
    ))
    .unwrap();
    let (src, model) = kincal::calibrate::build_robot(&robot, None, |p| p.to_path_buf()).unwrap();
    assert!(matches!(src, kincal::calibrate::RobotSource::Urdf(_)));
    let chain = model.calibrated_chain(&vec![0.0; model.n_params()]);
    for q in qs() {
        let d = dist(&chain.tip_pose(&q), &fk_of_file(&k, &q));
        assert!(d < 1e-12, "{d}");
    }
    // With a DH table it is refused.
    let bad: kincal::config::RobotConfig =
        kincal::input::from_yaml_str("{dh: a.dh.yaml, ur_kinematics: f.yaml}").unwrap();
    let e = kincal::calibrate::build_robot(&bad, None, |p| p.to_path_buf()).unwrap_err();
    assert!(e.to_string().contains("ur_kinematics"), "{e}");
}

#[test]
fn bad_files_and_non_ur_robots_are_errors_with_names() {
    let k = UrKinematics::load(&root(FACTORY)).unwrap();
    let text = k.to_yaml();
    let missing = text.split("  wrist_3:").next().unwrap().to_string();
    let e = UrKinematics::parse(&missing, "f.yaml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("f.yaml") && e.contains("wrist_3"), "{e}");
    let huge = text.replacen("z: 0.1807", "z: 1e9", 1);
    let e = UrKinematics::parse(&huge, "f.yaml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("kinematics.shoulder.z"), "{e}");
    // A hash that is not a plain word is quoted, so the file still reads back.
    let mut odd = k.clone();
    odd.hash = "a: b\n# c".into();
    assert_eq!(
        UrKinematics::parse(&odd.to_yaml(), "odd.yaml").unwrap(),
        odd
    );
    let iiwa = load_urdf(&root("robots/iiwa14.urdf"), None, None).unwrap();
    let e = UrKinematics::from_urdf(&iiwa).unwrap_err().to_string();
    assert!(e.contains("not a Universal Robots description"), "{e}");
    assert!(k.apply(&iiwa).is_err());
}

/// A calibration of the UR10e URDF (simulated data, `model: full`): the `ur_kinematics.yaml`
/// it writes, applied by the description's rule (computed here), reproduces the calibrated
/// URDF's FK to 1e-9 m; `output: {ur_kinematics: false}` writes none.
#[test]
fn a_calibration_writes_a_ur_kinematics_file_with_the_calibrated_fk() {
    let dir = tempfile::tempdir().unwrap();
    let spec = format!(
        "robot: {{urdf: {}}}\nmodel: full\nunits: {{length: mm, angle: deg}}\ntruth: {{length: 0.5, angle: 0.05}}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 21\norientation_spread: 60\npointing_noise: 0.02\nencoder_noise: 0\nseed: 7\ndistance: {{between: [0, 1]}}\n",
        root("robots/ur10e.urdf").display()
    );
    std::fs::write(dir.path().join("spec.yaml"), spec).unwrap();
    let kincal = |args: &[&str]| {
        let r = crate::common::kincal_run(args, Some(dir.path()), &[]);
        assert!(r.ok(), "{args:?}: {}", r.err);
    };
    kincal(&["simulate", "spec.yaml", "--out", "sim", "--quiet"]);
    kincal(&["calibrate", "sim/config.yaml", "--out", "out", "--quiet"]);
    let k = UrKinematics::load(&dir.path().join("out/ur_kinematics.yaml")).unwrap();
    let nominal =
        UrKinematics::from_urdf(&load_urdf(&root("robots/ur10e.urdf"), None, None).unwrap())
            .unwrap();
    assert_ne!(k.hash, nominal.hash, "a new hash for new numbers");
    assert!(
        k.origins[1] != nominal.origins[1],
        "the calibration changed the upper arm"
    );
    let cal = load_urdf(&dir.path().join("out/calibrated.urdf"), None, Some("tool0"))
        .unwrap()
        .chain;
    for q in qs() {
        let d =
            (cal.tip_pose(&q).translation.vector - fk_of_file(&k, &q).translation.vector).norm();
        assert!(d < 1e-9, "FK differs by {d} m");
    }
    let cfg = std::fs::read_to_string(dir.path().join("sim/config.yaml")).unwrap();
    let cfg = cfg.replace(
        "output: {dir: out}",
        "output: {dir: out2, ur_kinematics: false}",
    );
    std::fs::write(dir.path().join("sim/config.yaml"), cfg).unwrap();
    kincal(&["calibrate", "sim/config.yaml", "--quiet"]);
    assert!(dir.path().join("sim/out2/report.json").exists());
    assert!(!dir.path().join("sim/out2/ur_kinematics.yaml").exists());
}
