//! Weak is a verdict, not a refusal (issue 23, item 2): a TCP the data determines only weakly
//! is estimated as far as the data supports, the rest held, a warning names the weak TCP
//! components and the rotations that would determine them, and the calibration is published.
//! A TCP the data cannot determine at all (no orientation change) is still refused; one
//! undetermined along the probe axis only (rotations about it) is warned about.
//! Simulated UR10e (truth: the seed paper's identified table, TCP (2, -3, 150) mm).

use crate::common::write_series_csv as write_csv;
use kincal::geometry::rigid_align;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::simulate::{Rng, Spec, generate_poses};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const TCP: [f64; 3] = [0.002, -0.003, 0.150];

fn spec(points: usize, poses: usize, spread_deg: f64, noise_mm: f64) -> Spec {
    serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [2, -3, 150]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: {spread_deg}\npointing_noise: {noise_mm}\nseed: 1\n"
    ))
    .unwrap()
}

/// The true model and parameters.
fn truth() -> (KinematicModel, Vec<f64>) {
    let model = KinematicModel::from_dh(
        &DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap(),
    );
    let mut x = model.params.nominals();
    for c in 0..3 {
        x[model.tool_params[c]] = TCP[c];
    }
    (model, x)
}

fn kincal(args: &[&str]) -> (i32, String) {
    // (`check` reports on stdout, `calibrate --quiet` warns on stderr)
    let r = crate::common::kincal_run(args, None, &[]);
    (r.code, r.out + &r.err)
}

/// `data.csv` + `run.yaml` (nominal DH table, `tool` line as given) in `dir`.
fn write_run(dir: &Path, names: &[String], series: &[Vec<Vec<f64>>], tool: &str) -> PathBuf {
    write_csv(&dir.join("data.csv"), names, series);
    let cfg = format!(
        "robot: {{dh: {}}}\nunits: {{length: mm, angle: deg}}\n{tool}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n",
        root().join("robots/ur10e.dh.yaml").display()
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

/// RMS (mm) of a model's tool points at `qs` against the truth's after the best rigid
/// alignment (as `kincal validate`).
fn new_pose_error(model: &KinematicModel, x: &[f64], qs: &[Vec<f64>]) -> f64 {
    let (tm, tx) = truth();
    let tp = tm.prepare(&tx);
    let p = model.prepare(x);
    let a: Vec<Vector3<f64>> = qs.iter().map(|q| p.pose(q).position).collect();
    let b: Vec<Vector3<f64>> = qs.iter().map(|q| tp.pose(q).position).collect();
    rigid_align(&a, &b).unwrap().rms * 1e3
}

/// Held-out poses: 4 new fixed points x 10 orientations spread 60 deg.
fn held_out(seed: u64) -> Vec<Vec<f64>> {
    let (m, x) = truth();
    let (s, _) = generate_poses(&spec(4, 10, 60.0, 0.0), &m, &x, &mut Rng::new(seed)).unwrap();
    s.into_iter().flatten().collect()
}

/// 3 x 21 poses with a 1 deg orientation spread per series and 0.08 mm noise: the predicted
/// std of the TCP is 1.0-1.1 mm (tolerance 1 mm), which refused the run before. Started from a
/// TCP 10 mm off (the probe length a user guessed), the run now exits 0, warns which TCP
/// components are weak and which rotations would determine them, and the exported model
/// beats the nominal one with that start on held-out poses.
/// Measured: seed 1 1.350 mm vs 7.507 (0.18), seed 2 2.010 vs 6.582 (0.31); the guard 0.5.
#[test]
fn a_one_degree_spread_with_a_poor_tcp_start_is_published_with_a_warning_and_beats_nominal() {
    let (model, x) = truth();
    for seed in [1u64, 2] {
        let (series, _) =
            generate_poses(&spec(3, 21, 1.0, 0.08), &model, &x, &mut Rng::new(seed)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cfg = write_run(
            dir.path(),
            &model.joint_names,
            &series,
            "tool: {xyz: [0, 0, 140]}",
        );
        let (code, err) = kincal(&["calibrate", cfg.to_str().unwrap(), "--quiet"]);
        assert_eq!(code, 0, "seed {seed}: {err}");
        assert!(
            err.contains("determines the TCP (probe tip) only weakly")
                && err.contains("`tool.z` ±")
                && err.contains("tens of degrees about"),
            "seed {seed}: {err}"
        );
        let exported = dir.path().join("out/calibrated.dh.yaml");
        let cal = KinematicModel::from_dh(&DhModel::load(&exported).unwrap());
        let nominal =
            KinematicModel::from_dh(&DhModel::load(&root().join("robots/ur10e.dh.yaml")).unwrap());
        let mut start = nominal.params.nominals();
        for (c, v) in [0.0, 0.0, 0.140].into_iter().enumerate() {
            start[nominal.tool_params[c]] = v;
        }
        let qs = held_out(seed + 50);
        let after = new_pose_error(&cal, &cal.params.nominals(), &qs);
        let before = new_pose_error(&nominal, &start, &qs);
        eprintln!("seed {seed}: held-out new-pose error {before:.3} mm -> {after:.3} mm");
        assert!(
            after < 0.5 * before,
            "seed {seed}: {after} vs nominal {before}"
        );
        // the TCP is the data's, not the start's: within 3 of its predicted ~1 mm std
        let tp = cal.tool_params;
        let t = Vector3::new(
            cal.params.params[tp[0]].value,
            cal.params.params[tp[1]].value,
            cal.params.params[tp[2]].value,
        );
        assert!(
            (t - Vector3::from(TCP)).norm() < 3e-3,
            "seed {seed}: TCP {t:?}"
        );
    }
}

/// No orientation change within a series: no estimate of the TCP is possible (rank-deficient,
/// not weak): refused, naming the cause, nothing written.
#[test]
fn a_series_without_any_orientation_change_is_refused() {
    let (model, x) = truth();
    let (mut series, _) =
        generate_poses(&spec(3, 21, 1.0, 0.0), &model, &x, &mut Rng::new(4)).unwrap();
    for s in &mut series {
        let first = s[0].clone();
        for q in s.iter_mut() {
            *q = first.clone();
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &model.joint_names,
        &series,
        "tool: {init: pivot}",
    );
    let (code, err) = kincal(&["calibrate", cfg.to_str().unwrap(), "--quiet"]);
    assert_ne!(code, 0, "{err}");
    assert!(
        err.contains("tool.init: pivot") && err.contains("TCP (pivot) is unidentifiable"),
        "{err}"
    );
    assert!(!dir.path().join("out").exists(), "nothing written");
}

/// Every pose of a series rotated only about the probe axis: the last joint alone turned
/// through 15 angles over 84 deg, so every point on the flange axis is a fixed point. The TCP
/// along the axis cannot be determined. With a given TCP the run goes on (x and y are
/// estimated) and warns that `tool.z` is held at its start, naming the rotations to add.
#[test]
fn rotations_only_about_the_probe_axis_warn_that_the_tcp_along_it_is_held() {
    let (model, x) = truth();
    let (centres, _) = generate_poses(&spec(3, 1, 0.0, 0.0), &model, &x, &mut Rng::new(6)).unwrap();
    let series: Vec<Vec<Vec<f64>>> = centres
        .iter()
        .map(|c| {
            (0..15)
                .map(|k| {
                    let mut q = c[0].clone();
                    q[5] += (k as f64 - 7.0) * 6f64.to_radians();
                    q
                })
                .collect()
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &model.joint_names,
        &series,
        "tool: {xyz: [2, -3, 140]}",
    );
    let (code, err) = kincal(&["calibrate", cfg.to_str().unwrap(), "--quiet"]);
    assert!(
        err.contains("cannot determine the TCP (probe tip) along z")
            && err.contains("`tool.z` (")
            && err.contains("held at its start 140.000 mm")
            && err.contains("about the flange x and y axes"),
        "exit {code}: {err}"
    );
    assert_eq!(code, 0, "{err}");
}
