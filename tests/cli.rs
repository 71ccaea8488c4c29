//! The command-line tool end to end: the shipped example, and bad input giving a clear
//! error, a non-zero exit and nothing written.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn kincal(args: &[&str]) -> (bool, String, String) {
    crate::common::kincal_run(args, None, &[]).split()
}

/// A temp dir with the UR10e robot, the example data and a config built from `config`.
fn fixture(config: &str, data: Option<&str>) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        Path::new(ROOT).join("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    let csv = match data {
        Some(d) => d.to_string(),
        None => {
            std::fs::read_to_string(Path::new(ROOT).join("configs/data/ur10e-probe.csv")).unwrap()
        }
    };
    std::fs::write(dir.path().join("probe.csv"), csv).unwrap();
    let path = dir.path().join("run.yaml");
    std::fs::write(&path, config).unwrap();
    (dir, path)
}

const GOOD: &str = "robot: {dh: ur10e.dh.yaml}
model: dh
tool: {init: pivot}
parameters:
  - {match: \"*\", status: identify}
measurements:
  - {name: points, type: probe-point, file: probe.csv}
output: {dir: out}
";

fn assert_fails_cleanly(config: &str, data: Option<&str>, needles: &[&str]) {
    let (dir, path) = fixture(config, data);
    let (ok, _out, err) = kincal(&["calibrate", path.to_str().unwrap()]);
    assert!(!ok, "must fail: {config}");
    for n in needles {
        assert!(err.contains(n), "stderr should mention `{n}`:\n{err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        !dir.path().join("out").exists(),
        "nothing may be written on bad input"
    );
}

#[test]
fn the_shipped_example_calibrates_and_writes_every_output() {
    let out = tempfile::tempdir().unwrap();
    let cfg = Path::new(ROOT).join("configs/ur10e-fixed-point.yaml");
    let (ok, stdout, err) = kincal(&[
        "calibrate",
        cfg.to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        stdout.contains("J:") && stdout.contains("iterations"),
        "{stdout}"
    );
    for f in [
        "report.json",
        "report.md",
        "report.html",
        "calibrated.urdf",
        "calibrated.dh.yaml",
        "distances.svg",
        "residuals.svg",
    ] {
        assert!(out.path().join(f).exists(), "{f} missing");
    }
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap())
            .unwrap();
    let (j0, j1) = (
        rep["initial_cost"].as_f64().unwrap(),
        rep["final_cost"].as_f64().unwrap(),
    );
    assert!(j0 > 10.0 * j1, "J {j0} -> {j1}");
    assert_eq!(
        rep["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["status"] == "estimated" || p["status"] == "weak")
            .count(),
        18,
        "18 structurally identifiable, of which the weak ones are held"
    );
    // The exported DH table reloads and reproduces the estimate.
    let dh = kincal::model::DhModel::load(&out.path().join("calibrated.dh.yaml")).unwrap();
    let est = rep["parameters"].as_array().unwrap();
    let a3 = est.iter().find(|p| p["name"] == "elbow_joint.a").unwrap()["estimate"]
        .as_f64()
        .unwrap();
    assert!(
        (dh.rows[2].a - a3).abs() < 1e-12,
        "{} vs {a3}",
        dh.rows[2].a
    );
}

/// The entries of `dir` (names, sorted).
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

const FIXTURE_FILES: [&str; 3] = ["probe.csv", "run.yaml", "ur10e.dh.yaml"];

/// `check` solves on trial (its weak verdicts and the noise need a fit) but writes nothing.
#[test]
fn check_reports_identifiability_and_the_weak_parameters_of_a_trial_fit_writing_nothing() {
    let (dir, path) = fixture(GOOD, None);
    let (ok, out, err) = kincal(&["check", path.to_str().unwrap()]);
    assert!(ok, "{err}");
    // the trial fit's noise level is reported, and nothing is written (no `out`, no staging)
    assert!(
        out.contains("pointing noise") && out.contains("(from the fit)"),
        "{out}"
    );
    assert_eq!(
        listing(dir.path()),
        FIXTURE_FILES,
        "check must write nothing"
    );
    assert!(
        out.contains("parameters estimated") && out.contains("scale gauge"),
        "{out}"
    );
    // The structural verdicts: exactly 9 unidentifiable (DESIGN.md ground truth), and the weak
    // ones named before anything is calibrated.
    assert_eq!(out.matches("  unidentifiable  ").count(), 9, "{out}");
    assert!(
        out.contains("  weak  ") && out.contains("wrist_2_joint.d"),
        "{out}"
    );
}

#[test]
fn a_series_with_one_pose_is_refused() {
    let data = "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\na,0.1,-1,1,0.5,1,0\nb,0.2,-1.1,1.2,0.4,1.1,0.3\nb,0.3,-1.2,1.1,0.6,1.0,0.1\n";
    assert_fails_cleanly(GOOD, Some(data), &["run.yaml", "series `a` has 1 pose"]);
}

#[test]
fn a_series_in_one_orientation_says_the_tcp_is_unidentifiable() {
    let row = "0.1,-1,1,0.5,1,0";
    let data = format!(
        "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\na,{row}\na,{row}\na,{row}\n"
    );
    assert_fails_cleanly(GOOD, Some(&data), &["unidentifiable"]);
}

#[test]
fn a_missing_joint_column_names_the_joint_and_file() {
    let data = "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint\na,0.1,-1,1,0.5,1\n";
    assert_fails_cleanly(GOOD, Some(data), &["probe.csv", "wrist_3_joint"]);
}

#[test]
fn nan_in_the_data_names_file_and_line() {
    let data = "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\na,0.1,-1,1,0.5,1,0\na,0.1,NaN,1,0.5,1,0\n";
    assert_fails_cleanly(GOOD, Some(data), &["probe.csv", ":3"]);
}

#[test]
fn a_misspelt_config_key_is_named() {
    assert_fails_cleanly(
        &GOOD.replace("parameters:", "paramters:"),
        None,
        &["run.yaml", "paramters"],
    );
    assert_fails_cleanly(
        &GOOD.replace("file: probe.csv", "file: probe.csv, critrion: pairwise"),
        None,
        &["run.yaml", "critrion"],
    );
}

#[test]
fn a_rule_matching_nothing_is_an_error() {
    let cfg = GOOD.replace(
        "status: identify}",
        "status: identify}\n  - {match: \"elbow.*\", status: fixed}",
    );
    assert_fails_cleanly(&cfg, None, &["run.yaml", "elbow.*", "matches no parameter"]);
}

#[test]
fn a_missing_data_file_is_named() {
    assert_fails_cleanly(
        &GOOD.replace("file: probe.csv", "file: nothere.csv"),
        None,
        &["nothere.csv"],
    );
}

#[test]
fn an_unwritable_output_dir_is_an_error_and_nothing_is_written() {
    let (dir, path) = fixture(&GOOD.replace("dir: out", "dir: blocker/out"), None);
    std::fs::write(dir.path().join("blocker"), "a file, not a directory").unwrap();
    let (ok, _out, err) = kincal(&["calibrate", path.to_str().unwrap()]);
    assert!(!ok);
    assert!(err.contains("blocker"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // nothing written: no output, no staging directory or lock, the blocker untouched
    let mut want: Vec<&str> = FIXTURE_FILES.to_vec();
    want.push("blocker");
    want.sort();
    assert_eq!(listing(dir.path()), want, "nothing may be written");
    assert_eq!(
        std::fs::read_to_string(dir.path().join("blocker")).unwrap(),
        "a file, not a directory"
    );
}

#[test]
fn simulate_writes_a_ready_config_that_calibrates() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.yaml");
    std::fs::copy(
        Path::new(ROOT).join("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    std::fs::write(&spec, "robot: {dh: ur10e.dh.yaml}\nunits: {length: mm, angle: deg}\ntruth: {length: 0.5, angle: 0.05}\ntool: [0, 0, 120]\npoints: 3\nposes_per_point: 12\norientation_spread: 50\npointing_noise: 0.0\nseed: 5\n").unwrap();
    let out = dir.path().join("sim");
    let (ok, _o, err) = kincal(&[
        "simulate",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (ok, _o, err) = kincal(&[
        "--quiet",
        "calibrate",
        out.join("config.yaml").to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("out/report.json")).unwrap())
            .unwrap();
    assert!(
        rep["final_cost"].as_f64().unwrap() < 1e-16,
        "noise-free data must fit to nanometres: {}",
        rep["final_cost"]
    );
}
