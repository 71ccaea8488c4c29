//! The `tracker` measurement on simulated laser-tracker data (0.015 mm noise, like the seed
//! paper's FARO Vantage) with an unknown tracker pose: parameters and pose recovered,
//! prediction on new poses at the noise level, the scale identified in a probe + tracker run,
//! and `kincal validate` reproducing the paper's validation procedure.

use crate::common::{UR10E_DH, dh};
use kincal::calibrate::{self, Outcome, Run};
use kincal::identify::Verdict;
use kincal::ik::{self, Target};
use kincal::kinematics::KinematicModel;
use kincal::params::Unit;
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal::validate::{self, ModelSpec};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const NOISE: f64 = 0.015e-3;
const TCP: [f64; 3] = [0.002, -0.003, 0.15];

/// The true robot and tracker.
struct Truth {
    p: Vec<f64>,
    /// Pose of the robot base in the tracker frame.
    base_in_tracker: Isometry3<f64>,
}

fn model() -> KinematicModel {
    KinematicModel::from_dh(&dh(UR10E_DH))
}

fn nominal_with_tcp(model: &KinematicModel) -> Vec<f64> {
    let mut p = model.params.nominals();
    for c in 0..3 {
        p[model.tool_params[c]] = TCP[c];
    }
    p
}

fn random_q(rng: &mut Rng) -> Vec<f64> {
    (0..6).map(|_| rng.range(-2.5, 2.5)).collect()
}

/// Tracker readings (m, tracker frame) of the target at `q`.
fn measure(model: &KinematicModel, t: &Truth, qs: &[Vec<f64>], rng: &mut Rng) -> Vec<Vector3<f64>> {
    let prep = model.prepare(&t.p);
    qs.iter()
        .map(|q| {
            let p = prep.pose(q).position;
            let n = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * NOISE;
            t.base_in_tracker * nalgebra::Point3::from(p) + n
        })
        .map(|p| p.coords)
        .collect()
}

/// CSV with joint columns (rad) and x, y, z in mm.
fn tracker_csv(model: &KinematicModel, qs: &[Vec<f64>], m: &[Vector3<f64>]) -> String {
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for (q, p) in qs.iter().zip(m) {
        for v in q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", p.x * 1e3, p.y * 1e3, p.z * 1e3);
    }
    s
}

fn config(dir: &Path, extra_measurements: &str) -> PathBuf {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = format!(
        "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: tracker, type: tracker, file: tracker.csv, length_unit: mm}}\n{extra_measurements}solver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n"
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

fn tracker_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(2.1, -0.8, -0.3),
        UnitQuaternion::from_euler_angles(0.012, -0.021, 2.3),
    )
}

/// A tracker experiment: truth = nominal with the identifiable parameters perturbed (1 mm,
/// 0.1 deg), `n` random poses; returns the prepared run, the truth, the poses.
fn experiment(dir: &Path, n: usize, seed: u64) -> (Run, Truth, Vec<Vec<f64>>) {
    let model = model();
    let mut rng = Rng::new(seed);
    let qs: Vec<Vec<f64>> = (0..n).map(|_| random_q(&mut rng)).collect();
    let cfg = config(dir, "");
    // The verdict depends on the poses only: find it on the nominal robot.
    let mut truth = Truth {
        p: nominal_with_tcp(&model),
        base_in_tracker: tracker_pose(),
    };
    let m = measure(&model, &truth, &qs, &mut rng);
    std::fs::write(dir.join("tracker.csv"), tracker_csv(&model, &qs, &m)).unwrap();
    let run0 = calibrate::prepare(&cfg, None).unwrap();
    for &i in run0.ident.free.iter().filter(|&&i| i < model.n_params()) {
        truth.p[i] += match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    let m = measure(&model, &truth, &qs, &mut rng);
    std::fs::write(dir.join("tracker.csv"), tracker_csv(&model, &qs, &m)).unwrap();
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert_eq!(run.ident.free, run0.ident.free);
    (run, truth, qs)
}

fn value(run: &Run, x: &[f64], name: &str) -> f64 {
    x[run.problem.params.index(name).unwrap()]
}

/// The estimated pose of the base in the tracker frame.
fn tracker_estimate(run: &Run, x: &[f64]) -> Isometry3<f64> {
    let v = |n: &str| value(run, x, &format!("tracker.{n}"));
    Isometry3::from_parts(
        Translation3::new(v("x"), v("y"), v("z")),
        UnitQuaternion::from_euler_angles(v("roll"), v("pitch"), v("yaw")),
    )
}

/// The part of the tracker pose the data can see: the tracker frame absorbs a rotation about
/// and a translation along the first joint axis (DH theta_1, d_1), so compare
/// `T * Rz(theta_1) * Tz(d_1)`, which is unique.
fn seen_pose(t: &Isometry3<f64>, theta1: f64, d1: f64) -> Isometry3<f64> {
    t * Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta1),
    ) * Translation3::new(0.0, 0.0, d1)
}

#[test]
fn laser_tracker_data_recovers_the_parameters_and_the_tracker_pose() {
    let dir = tempfile::tempdir().unwrap();
    let (run, truth, _) = experiment(dir.path(), 60, 3);
    let p = &run.problem.params.params;
    // Identifiability: no gauge (the scale is measured); the tracker frame absorbs the base
    // motion that the DH table can express (theta_1, d_1): those two are held at the drawing
    // and the frame is estimated whole.
    assert_eq!(run.ident.scale_param, None, "{:?}", run.ident.notes);
    let unid: Vec<(&str, &str)> = (0..p.len())
        .filter_map(|i| match &run.ident.verdicts[i] {
            Verdict::Unidentifiable(r) => Some((p[i].name.as_str(), r.as_str())),
            _ => None,
        })
        .collect();
    eprintln!("unidentifiable: {unid:#?}");
    assert!(
        !unid.iter().any(|u| u.0.starts_with("tracker.")),
        "{unid:?}"
    );
    let mut held: Vec<&str> = (unid.iter())
        .filter(|u| u.1.contains("absorbed by the tracker frame `tracker`"))
        .map(|u| u.0)
        .collect();
    held.sort();
    assert_eq!(
        held,
        ["shoulder_pan_joint.d", "shoulder_pan_joint.theta"],
        "{unid:?}"
    );
    assert!(
        run.ident
            .free
            .contains(&run.problem.params.index("shoulder_lift_joint.a").unwrap())
    );
    let out: Outcome = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let n_res = run.problem.n_residuals as f64;
    let sigma = (out.solution.final_cost / (n_res - run.ident.free.len() as f64)).sqrt();
    eprintln!(
        "J {:.4e} -> {:.4e} m^2 in {} iterations, residual sigma {:.4} mm (noise {:.4} mm)",
        out.solution.initial_cost,
        out.solution.final_cost,
        out.solution.iterations,
        sigma * 1e3,
        NOISE * 1e3
    );
    assert!((sigma / NOISE - 1.0).abs() < 0.3, "sigma {sigma}");
    // Kinematic parameters: within 5 standard deviations, and close in absolute terms.
    let (mut worst_len, mut worst_ang, mut worst_z): (f64, f64, f64) = (0.0, 0.0, 0.0);
    let nk = run.problem.n_kin();
    for &i in run.ident.free.iter().filter(|&&i| i < nk) {
        if p[i].name.starts_with("shoulder_pan_joint.theta")
            || p[i].name.starts_with("shoulder_pan_joint.d")
        {
            continue; // traded against the tracker frame; compared through `seen_pose`
        }
        let e = out.x[i] - truth.p[i];
        worst_z = worst_z.max((e / out.std[i]).abs());
        assert!(
            e.abs() < 5.0 * out.std[i],
            "{}: error {e:e}, std {:e}",
            p[i].name,
            out.std[i]
        );
        eprintln!("  {}: error {e:+.3e}, std {:.3e}", p[i].name, out.std[i]);
        // close in absolute terms where the data determine the parameter well: the wrist_2
        // DH parameters of these 60 random poses have a std of 0.2-0.3 mm / 0.05 deg (not
        // weak at the 1 mm tolerance; that std does not depend on which base directions are
        // held), so only the 5 std above bounds them
        match p[i].unit {
            Unit::Metre if out.std[i] < 20e-6 => worst_len = worst_len.max(e.abs()),
            Unit::Radian if out.std[i] < 0.004f64.to_radians() => {
                worst_ang = worst_ang.max(e.abs())
            }
            _ => {}
        }
    }
    eprintln!(
        "worst kinematic errors: {:.4} mm, {:.5} deg, {worst_z:.2} std",
        worst_len * 1e3,
        worst_ang.to_degrees()
    );
    assert!(worst_len < 0.1e-3 && worst_ang < 0.02f64.to_radians());
    // The tracker pose (the part the data determines).
    let th = |x: &[f64]| value(&run, x, "shoulder_pan_joint.theta");
    let d = |x: &[f64]| value(&run, x, "shoulder_pan_joint.d");
    let est = seen_pose(&tracker_estimate(&run, &out.x), th(&out.x), d(&out.x));
    let tru = seen_pose(&truth.base_in_tracker, th(&truth.p), d(&truth.p));
    let dt = (est.translation.vector - tru.translation.vector).norm();
    let dr = (est.rotation.inverse() * tru.rotation).angle();
    let start = seen_pose(&tracker_estimate(&run, &out.x0), th(&out.x0), d(&out.x0));
    eprintln!(
        "tracker pose error: {:.4} mm, {:.2e} rad (closed-form start: {:.3} mm, {:.2e} rad)",
        dt * 1e3,
        dr,
        (start.translation.vector - tru.translation.vector).norm() * 1e3,
        (start.rotation.inverse() * tru.rotation).angle()
    );
    assert!(dt < 0.05e-3 && dr < 2e-5, "{dt} m, {dr} rad");
}

#[test]
fn calibrated_tracker_model_predicts_new_poses_within_twice_the_noise() {
    let dir = tempfile::tempdir().unwrap();
    let (run, truth, _) = experiment(dir.path(), 60, 4);
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let model = model();
    let mut rng = Rng::new(99);
    let fresh: Vec<Vec<f64>> = (0..40).map(|_| random_q(&mut rng)).collect();
    let predict = |x: &[f64]| -> Vec<Vector3<f64>> {
        let prep = model.prepare(&x[..model.n_params()]);
        let t = tracker_estimate(&run, x);
        fresh
            .iter()
            .map(|q| (t * nalgebra::Point3::from(prep.pose(q).position)).coords)
            .collect()
    };
    let prep_t = model.prepare(&truth.p);
    let real: Vec<Vector3<f64>> = fresh
        .iter()
        .map(|q| (truth.base_in_tracker * nalgebra::Point3::from(prep_t.pose(q).position)).coords)
        .collect();
    let rms_axis = |pts: &[Vector3<f64>]| {
        (pts.iter()
            .zip(&real)
            .map(|(a, b)| (a - b).norm_squared())
            .sum::<f64>()
            / (3.0 * pts.len() as f64))
            .sqrt()
    };
    let (before, after) = (rms_axis(&predict(&out.x0)), rms_axis(&predict(&out.x)));
    eprintln!(
        "prediction on 40 new poses, RMS per axis: {:.4} mm (start) -> {:.4} mm (calibrated), noise {:.4} mm",
        before * 1e3,
        after * 1e3,
        NOISE * 1e3
    );
    assert!(after < 2.0 * NOISE, "{after}");
    assert!(before > 50.0 * after);
}

#[test]
fn probe_points_plus_tracker_identify_the_scale() {
    let dir = tempfile::tempdir().unwrap();
    let (run_t, truth, _) = experiment(dir.path(), 25, 5);
    drop(run_t);
    // Probe-point series of the same true robot next to the tracker rows.
    let model = model();
    let spec: Spec = serde_yaml::from_str(
        "robot: {}\nunits: {length: mm, angle: deg}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 12\norientation_spread: 50\npointing_noise: 0.015\nseed: 8\n",
    )
    .unwrap();
    let (series, _) = generate_poses(&spec, &model, &truth.p, &mut Rng::new(8)).unwrap();
    let mut csv = format!("series,{}\n", model.joint_names.join(","));
    for (i, s) in series.iter().enumerate() {
        for q in s {
            let row: Vec<String> = q.iter().map(|v| format!("{v:e}")).collect();
            let _ = writeln!(csv, "p{i},{}", row.join(","));
        }
    }
    std::fs::write(dir.path().join("probe.csv"), csv).unwrap();
    let both = config(
        dir.path(),
        "  - {name: points, type: probe-point, file: probe.csv}\n",
    );
    let run = calibrate::prepare(&both, None).unwrap();
    let a = run.problem.params.index("shoulder_lift_joint.a").unwrap();
    assert_eq!(run.ident.scale_param, None, "{:?}", run.ident.notes);
    assert!(!run.ident.notes.iter().any(|n| n.contains("scale gauge")));
    assert_eq!(run.ident.verdicts[a], Verdict::Estimated);
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    let e = out.x[a] - truth.p[a];
    eprintln!(
        "probe + tracker: shoulder_lift_joint.a error {:.4} mm (std {:.4} mm, truth - nominal {:.3} mm)",
        e * 1e3,
        out.std[a] * 1e3,
        (truth.p[a] - model.params.params[a].nominal) * 1e3
    );
    assert!(e.abs() < 0.02e-3);
    // The same probe data alone holds the scale by that length.
    std::fs::write(
        dir.path().join("probe-only.yaml"),
        "robot: {dh: robot.dh.yaml}\nparameters:\n  - {match: \"*\", status: identify}\nmeasurements:\n  - {name: points, type: probe-point, file: probe.csv}\n",
    )
    .unwrap();
    let alone = calibrate::prepare(&dir.path().join("probe-only.yaml"), None).unwrap();
    assert_eq!(alone.ident.scale_param, Some(a));
}

/// The paper's validation points: flange positions on a grid at one constant flange
/// orientation, measured by the tracker.
fn validation_points(model: &KinematicModel, truth: &Truth) -> Vec<Vec<f64>> {
    let prep = model.prepare(&truth.p);
    let r0 = Rotation3::from_euler_angles(std::f64::consts::PI, 0.0, 0.3).into_inner();
    let limits = vec![(None, None); 6];
    let mut seed = vec![0.0, -1.2, 1.5, -1.9, -1.57, 0.0];
    let mut qs = Vec::new();
    for i in 0..13 {
        let f = i as f64;
        let pos = Vector3::new(
            0.55 + 0.12 * (f * 0.7).cos(),
            0.25 + 0.2 * (f * 1.3).sin(),
            0.15 + 0.02 * f,
        );
        let t = Target {
            position: pos,
            rotation: r0,
            axis_only: false,
        };
        let q = ik::solve(&prep, &limits, &t, &seed).expect("reachable validation point");
        let p = prep.pose(&q);
        assert!((p.rotation - r0).norm() < 1e-9 && (p.position - pos).norm() < 1e-9);
        seed = q.clone();
        qs.push(q);
    }
    qs
}

#[test]
fn validate_reproduces_the_papers_procedure_nominal_vs_calibrated() {
    let dir = tempfile::tempdir().unwrap();
    let (run, truth, _) = experiment(dir.path(), 60, 6);
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let model = model();
    // Calibrated DH table (with the estimated TCP), in the input's units.
    let mut cal = run.problem.model.calibrated_dh(&out.x).unwrap();
    cal.units = dh(UR10E_DH).units;
    std::fs::write(dir.path().join("calibrated.dh.yaml"), cal.to_yaml()).unwrap();
    // 13 tracker points at constant orientation (the reflector offset cancels in the alignment).
    let mut rng = Rng::new(77);
    let qs = validation_points(&model, &truth);
    let m = measure(&model, &truth, &qs, &mut rng);
    std::fs::write(
        dir.path().join("validation.csv"),
        tracker_csv(&model, &qs, &m),
    )
    .unwrap();
    let models = vec![
        ModelSpec {
            name: "nominal".into(),
            path: dir.path().join("robot.dh.yaml"),
        },
        ModelSpec {
            name: "calibrated".into(),
            path: dir.path().join("calibrated.dh.yaml"),
        },
    ];
    let opts = validate::Options {
        length_unit: 1e-3,
        ..Default::default()
    };
    let v = validate::validate(&dir.path().join("validation.csv"), &models, &opts).unwrap();
    print!("{}", validate::table(&v));
    let (nom, calr) = (v.models[0].rms, v.models[1].rms);
    assert_eq!(v.points, 13);
    assert!(calr < 3.0 * NOISE, "calibrated RMS {calr}");
    assert!(nom > 10.0 * calr, "nominal {nom} vs calibrated {calr}");
    // The CLI: table, JSON and the SVG.
    let outdir = dir.path().join("val");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .current_dir(dir.path())
        .args([
            "--json",
            "validate",
            "--data",
            "validation.csv",
            "--model",
            "nominal=robot.dh.yaml",
            "--model",
            "calibrated=calibrated.dh.yaml",
            "--length-unit",
            "mm",
            "--out",
            outdir.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!((j["models"][1]["rms"].as_f64().unwrap() - calr).abs() < 1e-12);
    assert_eq!(j["models"][0]["deviations"].as_array().unwrap().len(), 13);
    let svg = std::fs::read_to_string(outdir.join("deviations.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("calibrated"));
    assert!(outdir.join("validation.json").exists());
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .current_dir(dir.path())
        .args([
            "validate",
            "--data",
            "validation.csv",
            "--model",
            "nominal=robot.dh.yaml",
            "--model",
            "calibrated=calibrated.dh.yaml",
            "--length-unit",
            "mm",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && text.contains("RMS mm") && text.contains("calibrated"),
        "{text}"
    );
    // A wrong model file is a clear error naming it.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .current_dir(dir.path())
        .args([
            "validate",
            "--data",
            "validation.csv",
            "--model",
            "x=missing.dh.yaml",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.dh.yaml"));
}

#[test]
fn the_tcp_starts_in_closed_form_from_tracker_data() {
    let dir = tempfile::tempdir().unwrap();
    let (run, truth, _) = experiment(dir.path(), 60, 7);
    let good = calibrate::solve(&run, |_| {}).unwrap();
    // Target offset unknown (`tool.init: pivot`, nothing given): the tracker's closed form
    // (frame and offset together) starts it from the flange.
    let cfg = dir.path().join("run.yaml");
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "tool: {xyz: [2, -3, 150], init: given}",
        "tool: {init: pivot}",
    );
    std::fs::write(&cfg, text).unwrap();
    let run2 = calibrate::prepare(&cfg, None).unwrap();
    let tp = run2.problem.model.tool_params;
    let start: Vec<f64> = tp
        .iter()
        .map(|&i| run2.problem.params.params[i].value)
        .collect();
    let err0: f64 = tp
        .iter()
        .zip(&start)
        .map(|(&i, s)| (s - truth.p[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    eprintln!(
        "TCP start {:?} mm, {:.3} mm from the truth; {}",
        start.iter().map(|v| v * 1e3).collect::<Vec<_>>(),
        err0 * 1e3,
        run2.warnings.join("; ")
    );
    assert!(err0 < 5e-3, "closed-form TCP start {err0} m off");
    assert!(
        run2.warnings
            .iter()
            .any(|w| w.contains("closed form of measurement `tracker`"))
    );
    assert_eq!(
        run2.ident.free, run.ident.free,
        "same verdicts as with a good start"
    );
    let out = calibrate::solve(&run2, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    eprintln!(
        "J {:.3e} -> {:.6e} in {} iterations (TCP given: {:.6e})",
        out.solution.initial_cost,
        out.solution.final_cost,
        out.solution.iterations,
        good.solution.final_cost
    );
    assert!((out.solution.final_cost / good.solution.final_cost - 1.0).abs() < 1e-6);
    for &i in &tp {
        assert!((out.x[i] - good.x[i]).abs() < 1e-8);
    }
}
