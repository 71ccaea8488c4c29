//! CLI conventions: `-o -` is stdout, `--json` prints JSON, `convert` writes numbers without
//! float noise in the input's units (mm/deg for DH output), DH -> URDF writes real effort and
//! velocity limits, and notes fire only above their thresholds.

use kincal::model::DhModel;
use kincal::model::urdf::parse_urdf;
use std::path::Path;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn kincal_in(cwd: &Path, args: &[&str]) -> (bool, String, String) {
    crate::common::kincal_run(args, Some(cwd), &[]).split()
}

fn root(p: &str) -> String {
    Path::new(ROOT).join(p).display().to_string()
}

fn test_qs() -> Vec<Vec<f64>> {
    (0..20)
        .map(|i| {
            (0..6)
                .map(|j| ((i * 7 + j * 3) as f64 * 0.37).sin() * 2.5)
                .collect()
        })
        .collect()
}

/// Only digits that a file carries: no `0000000`/`9999999` runs, no exponents.
fn assert_no_float_noise(text: &str) {
    for bad in ["0000000", "9999999", "e-1", "e-2"] {
        assert!(!text.contains(bad), "float noise `{bad}` in:\n{text}");
    }
}

#[test]
fn convert_dh_to_urdf_on_stdout_is_the_same_robot_with_limits() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, out, err) = kincal_in(
        dir.path(),
        &[
            "convert",
            &root("robots/ur10e.dh.yaml"),
            "--to",
            "urdf",
            "-o",
            "-",
        ],
    );
    assert!(ok, "{err}");
    assert!(
        !dir.path().join("-").exists(),
        "`-o -` wrote a file named -"
    );
    assert!(!out.contains("effort=\"0\"") && !out.contains("velocity=\"0\""));
    assert!(out.contains("effort=\"150\" velocity=\"3\""), "{out}");
    assert!(
        err.contains("effort/velocity"),
        "the defaults are noted: {err}"
    );
    assert_no_float_noise(&out);
    let urdf = parse_urdf(&out, "stdout", None, None).unwrap().chain;
    let dh = DhModel::load(&Path::new(ROOT).join("robots/ur10e.dh.yaml"))
        .unwrap()
        .to_chain();
    for q in test_qs() {
        let d = (urdf.tip_pose(&q).translation.vector - dh.tip_pose(&q).translation.vector).norm();
        assert!(d < 1e-12, "FK differs by {d} m");
    }
}

#[test]
fn dh_effort_and_velocity_go_into_the_urdf() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root("robots/ur10e.dh.yaml"))
        .unwrap()
        .replace(
            "lower: -360, upper: 360}",
            "lower: -360, upper: 360, effort: 330, velocity: 2.09}",
        );
    let p = dir.path().join("r.dh.yaml");
    std::fs::write(&p, text).unwrap();
    let (ok, out, err) = kincal_in(
        dir.path(),
        &["convert", "r.dh.yaml", "--to", "urdf", "-o", "-"],
    );
    assert!(ok, "{err}");
    assert_eq!(
        out.matches("effort=\"330\" velocity=\"2.09\"").count(),
        6,
        "{out}"
    );
    assert!(!err.contains("effort/velocity"), "no default used: {err}");
    // The values survive a DH round trip, and a negative effort is refused with its key.
    let dh = DhModel::load(&p).unwrap();
    assert!(DhModel::parse(&dh.to_yaml(), "x").unwrap() == dh);
    let bad = std::fs::read_to_string(&p)
        .unwrap()
        .replacen("effort: 330", "effort: -1", 1);
    let e = DhModel::parse(&bad, "bad.dh.yaml").unwrap_err().to_string();
    assert!(e.contains("joints[0].effort"), "{e}");
}

#[test]
fn convert_urdf_to_dh_is_mm_deg_without_float_noise() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, out, err) = kincal_in(
        dir.path(),
        &[
            "convert",
            &root("robots/ur10e.urdf"),
            "--to",
            "dh",
            "-o",
            "-",
        ],
    );
    assert!(ok, "{err}");
    assert!(out.contains("units: {length: mm, angle: deg}"), "{out}");
    assert!(
        out.contains("a: -571.5,") && out.contains("d: 174.1,"),
        "{out}"
    );
    assert!(!out.contains("tool:"), "float-noise tool written: {out}");
    assert_no_float_noise(&out);
    assert!(
        !err.contains("rotated by"),
        "no rotation note for a zero rotation: {err}"
    );
    let dh = DhModel::parse(&out, "stdout").unwrap().to_chain();
    let urdf = kincal::model::urdf::load_urdf(Path::new(&root("robots/ur10e.urdf")), None, None)
        .unwrap()
        .chain;
    for q in test_qs() {
        let d = (urdf.tip_pose(&q).translation.vector - dh.tip_pose(&q).translation.vector).norm();
        assert!(d < 1e-9, "FK differs by {d} m");
    }
}

const TWO_LINK: &str = r#"<robot name="two">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.4 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="t" type="fixed"><parent link="l2"/><child link="tip"/>
    <origin xyz="0 0 0.1" rpy="ROT 0 0"/></joint>
</robot>"#;

#[test]
fn the_tip_rotation_note_fires_only_above_its_threshold() {
    let dir = tempfile::tempdir().unwrap();
    for (rot, note) in [("1e-11", false), ("0.2", true)] {
        std::fs::write(dir.path().join("two.urdf"), TWO_LINK.replace("ROT", rot)).unwrap();
        let (ok, _, err) = kincal_in(
            dir.path(),
            &["convert", "two.urdf", "--to", "dh", "-o", "two.dh.yaml"],
        );
        assert!(ok, "{err}");
        assert_eq!(err.contains("rotated by"), note, "rotation {rot}: {err}");
    }
}

#[test]
fn convert_json_is_a_summary_and_refuses_stdout_output() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, out, err) = kincal_in(
        dir.path(),
        &[
            "--json",
            "convert",
            &root("robots/ur10e.dh.yaml"),
            "--to",
            "urdf",
            "-o",
            "r.urdf",
        ],
    );
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("valid JSON");
    assert_eq!(v["joints"], 6);
    assert_eq!(v["to"], "urdf");
    assert!(v["notes"].as_array().is_some_and(|n| !n.is_empty()));
    assert!(dir.path().join("r.urdf").exists());
    let (ok, out, err) = kincal_in(
        dir.path(),
        &[
            "--json",
            "convert",
            &root("robots/ur10e.dh.yaml"),
            "--to",
            "urdf",
            "-o",
            "-",
        ],
    );
    assert!(
        !ok && out.is_empty() && err.contains("--json"),
        "{out} {err}"
    );
}

#[test]
fn simulate_json_is_json() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("sim");
    let (ok, out, err) = kincal_in(
        dir.path(),
        &[
            "simulate",
            &root("configs/sim/ur10e-paper.yaml"),
            "--out",
            out_dir.to_str().unwrap(),
            "--json",
        ],
    );
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("valid JSON");
    assert_eq!(v["points"], 3);
    assert_eq!(v["rows"], 63);
    assert!(Path::new(v["config"].as_str().unwrap()).exists());
}
