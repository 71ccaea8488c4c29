//! Measuring frames (issue 25): the frame of a `tracker` absorbs the base gauge, so the exported
//! robot's base stays at the drawing and the frame carries where the tracker stood; the frame
//! is exported (report.json `frames`, `<name>_frame.yaml`).

use crate::common::{UR10E_DH, dh};
use kincal::calibrate::{self, Outcome, Run};
use kincal::identify::Verdict;
use kincal::kinematics::KinematicModel;
use kincal::simulate::Rng;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Where the tracker stands: the robot base in the tracker frame.
fn tracker_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.9, -0.7, -0.25),
        UnitQuaternion::from_euler_angles(0.01, -0.02, 2.2),
    )
}

/// The true base moved against the drawing: 2 mm and 0.1 deg (about a skew axis).
fn base_move() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.2e-3, -1.0e-3, 1.2e-3),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.6, -0.48, 0.64) * 0.1f64.to_radians()),
    )
}

/// The config of a single-target tracker run on `robot` (a line `robot: ...`).
fn config(dir: &Path, robot: &str, model: &str) -> PathBuf {
    let cfg = format!(
        "{robot}\nmodel: {model}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: trk, type: tracker, file: trk.csv, length_unit: mm}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n"
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

/// Tracker readings of the nominal robot with its base at `base` in the tracker frame (m), as
/// CSV (joints in rad, x y z in mm), no noise.
fn write_csv(
    dir: &Path,
    model: &KinematicModel,
    p: &[f64],
    qs: &[Vec<f64>],
    base: &Isometry3<f64>,
) {
    let prep = model.prepare(p);
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for q in qs {
        let m = base * Point3::from(prep.pose(q).position);
        for v in q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
    }
    std::fs::write(dir.join("trk.csv"), s).unwrap();
}

/// A noise-free tracker run of the nominal robot whose base stands `base_move()` off the
/// drawing, seen from `tracker_pose()`: prepared, solved, published into `dir/out`.
fn moved_base_run(dir: &Path, robot: &str, model: &str) -> (Run, Outcome) {
    let cfg = config(dir, robot, model);
    let mut rng = Rng::new(11);
    // joint rows first (any readings: the model is read from the config)
    let probe: Vec<Vec<f64>> = (0..60)
        .map(|_| (0..6).map(|_| rng.range(-2.5, 2.5)).collect())
        .collect();
    let seen = tracker_pose() * base_move();
    // the nominal model of the run with its given TCP
    let cfg_loaded = kincal::config::Config::load(&cfg).unwrap();
    let m = calibrate::load_robot(&cfg_loaded).unwrap().1;
    let mut p = m.params.nominals();
    for (c, v) in [2e-3, -3e-3, 0.15].into_iter().enumerate() {
        p[m.tool_params[c]] = v;
    }
    write_csv(dir, &m, &p, &probe, &seen);
    let run = calibrate::prepare(&cfg, None).unwrap();
    let mut out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let published = kincal::publish::publish(
        &run,
        &mut out,
        &dir.join("out"),
        &kincal::publish::Options::default(),
    )
    .unwrap();
    assert!(matches!(
        published.verdict,
        kincal::publish::Verdict::Usable
    ));
    (run, out)
}

/// The estimated frame `trk.x..yaw` as an isometry.
fn frame_of(run: &Run, x: &[f64]) -> Isometry3<f64> {
    let v = |n: &str| x[run.problem.params.index(&format!("trk.{n}")).unwrap()];
    Isometry3::from_parts(
        Translation3::new(v("x"), v("y"), v("z")),
        UnitQuaternion::from_euler_angles(v("roll"), v("pitch"), v("yaw")),
    )
}

/// Every kinematic parameter held by the frame gauge, with the frame named; no frame
/// parameter held.
fn held_by_frame(run: &Run) -> Vec<String> {
    let p = &run.problem.params.params;
    let mut held = Vec::new();
    for (i, v) in run.ident.verdicts.iter().enumerate() {
        if let Verdict::Unidentifiable(r) = v {
            assert!(!p[i].name.starts_with("trk."), "{}: {r}", p[i].name);
            if r.contains("gauge: the base pose is absorbed by the tracker frame `trk`") {
                held.push(p[i].name.clone());
            }
        }
    }
    held
}

#[test]
fn the_tracker_frame_absorbs_the_base_gauge_and_the_urdf_base_stays_at_the_drawing() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/robots/ur10e.urdf");
    let (run, out) = moved_base_run(dir.path(), &format!("robot: {{urdf: {urdf}}}"), "full");
    let held = held_by_frame(&run);
    eprintln!("held by the frame: {held:?}");
    let first = &run.problem.model.joint_names[0];
    assert!(
        !held.is_empty() && held.iter().all(|n| n.starts_with(&format!("{first}."))),
        "{held:?}"
    );
    // the exported first-joint origin is the drawing's
    let nominal = kincal::model::urdf::load_urdf(Path::new(urdf), None, None).unwrap();
    let cal = kincal::model::urdf::load_urdf(&dir.path().join("out/calibrated.urdf"), None, None)
        .unwrap();
    let (a, b) = (&nominal.chain.joints[0], &cal.chain.joints[0]);
    let dt = (a.origin.translation.vector - b.origin.translation.vector).norm();
    let dr = (a.origin.rotation.inverse() * b.origin.rotation).angle();
    eprintln!("first-joint origin vs the drawing: {dt:.2e} m, {dr:.2e} rad");
    assert!(dt < 1e-9 && dr < 1e-9, "{dt} m, {dr} rad");
    // the frame carries the move: tracker pose * base move (noise-free data; the solver's
    // tolerance)
    let est = frame_of(&run, &out.x);
    let truth = tracker_pose() * base_move();
    let et = (est.translation.vector - truth.translation.vector).norm();
    let er = (est.rotation.inverse() * truth.rotation).angle();
    eprintln!("frame vs tracker pose * base move: {et:.2e} m, {er:.2e} rad");
    assert!(et < 1e-7 && er < 1e-7, "{et} m, {er} rad");
}

#[test]
fn the_tracker_frame_absorbs_the_base_gauge_of_a_dh_table() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    let (run, out) = moved_base_run(dir.path(), "robot: {dh: robot.dh.yaml}", "dh");
    let mut held = held_by_frame(&run);
    held.sort();
    assert_eq!(held, ["shoulder_pan_joint.d", "shoulder_pan_joint.theta"]);
    // calibrated.dh.yaml: the first row's theta and d are the drawing's
    let nominal = dh(UR10E_DH);
    let text = std::fs::read_to_string(dir.path().join("out/calibrated.dh.yaml")).unwrap();
    let cal = kincal::model::DhModel::parse(&text, "calibrated.dh.yaml").unwrap();
    let (a, b) = (&nominal.rows[0], &cal.rows[0]);
    assert!((a.d - b.d).abs() < 1e-9, "{} vs {}", a.d, b.d);
    assert!(
        (a.theta - b.theta).abs() < 1e-9,
        "{} vs {}",
        a.theta,
        b.theta
    );
    // the frame is estimated (none of it held) and its std reported
    for n in kincal::identify::FRAME_PARAMS {
        let i = run.problem.params.index(&format!("trk.{n}")).unwrap();
        assert_eq!(out.verdicts[i], Verdict::Estimated, "trk.{n}");
    }
}
