//! `kincal plan` for a tracker with several targets (issue 25, [`kincal::plan_sensor`]): the
//! measured points' Jacobian against central differences; a plan of a UR10e with three
//! reflectors whose every written joint lies in the planning ranges and whose every
//! configuration sees at least `min_targets` reflectors; and its configurations measured on a
//! hidden perturbed robot (simulated here, 0.02 mm per axis, only the reflectors the plan
//! expects visible) calibrate: the noise-free sightings of fresh configurations are predicted
//! within 2 sigma sqrt(3p/m) (the mean-leverage bound of tests/sensors.rs).

use crate::common::{UR10E_DH, dh};
use crate::sensors::UR10E_TRUTH;
use kincal::kinematics::KinematicModel;
use kincal::plan_sensor::{self, Configuration, SensorPlanFile, TrackerView};
use kincal::simulate::Rng;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;

const PLAN: &str = "robot: {dh: robot.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\n\
    sensor: {type: tracker, frame: {xyz: [2500, 400, -350], rpy: [0.5, -0.3, 30]}, \
    targets: {A: [60, 0, 40], B: [-30, 52, 40], C: [-30, -52, 40]}, \
    normals: {A: [0.3, 0, 1], B: [-0.15, 0.26, 1], C: [-0.15, -0.26, 1]}, cone: 60, min_targets: 3}\n\
    poses: 40\nnoise: 0.02\nseed: 2\n";

fn frame() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(2.5, 0.4, -0.35),
        UnitQuaternion::from_euler_angles(
            0.5f64.to_radians(),
            (-0.3f64).to_radians(),
            30f64.to_radians(),
        ),
    )
}

fn offsets() -> [Vector3<f64>; 3] {
    [
        Vector3::new(0.06, 0.0, 0.04),
        Vector3::new(-0.03, 0.052, 0.04),
        Vector3::new(-0.03, -0.052, 0.04),
    ]
}

/// The tip frame (TCP zero) of `model` with parameters `p` at `q`.
fn tip(model: &KinematicModel, p: &[f64], q: &[f64]) -> Isometry3<f64> {
    let mut p = p.to_vec();
    for &k in &model.tool_params {
        p[k] = 0.0;
    }
    let pose = model.prepare(&p).pose(q);
    Isometry3::from_parts(
        Translation3::from(pose.position),
        UnitQuaternion::from_matrix(&pose.rotation),
    )
}

/// The plan's tracker view (its normals, normalised).
fn view() -> TrackerView {
    TrackerView {
        frame: frame(),
        labels: vec!["A".into(), "B".into(), "C".into()],
        offsets: offsets().to_vec(),
        normals: NORMALS
            .iter()
            .map(|n| Vector3::from(*n).normalize())
            .collect(),
        cos_cone: 60f64.to_radians().cos(),
    }
}

#[test]
fn the_measured_points_jacobian_matches_central_differences() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let v = view();
    let c = Configuration {
        q: vec![0.3, -1.1, 1.4, -0.7, 1.2, 0.4],
        seen: vec![true, false, true],
    };
    let j = plan_sensor::tracker_jacobian(&model, &v, &c, false);
    assert_eq!(j.nrows(), 6);
    let n = model.params.len();
    let kin: Vec<usize> = (0..n).filter(|k| !model.tool_params.contains(k)).collect();
    assert_eq!(j.ncols(), kin.len() + 6 + 9);
    let p0 = model.params.nominals();
    // measured points of the seen targets at parameters p, frame f, offsets d
    let measure = |p: &[f64], f: &Isometry3<f64>, d: &[Vector3<f64>; 3]| -> Vec<f64> {
        let t = tip(&model, p, &c.q);
        [0usize, 2]
            .iter()
            .flat_map(|&k| {
                (f * (t * Point3::from(d[k])))
                    .coords
                    .iter()
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let h = 1e-6;
    let mut worst = 0f64;
    let mut check = |col: usize, plus: Vec<f64>, minus: Vec<f64>| {
        for r in 0..6 {
            let fd = (plus[r] - minus[r]) / (2.0 * h);
            worst = worst.max((fd - j[(r, col)]).abs());
        }
    };
    for (col, &k) in kin.iter().enumerate() {
        let (mut a, mut b) = (p0.clone(), p0.clone());
        a[k] += h;
        b[k] -= h;
        check(
            col,
            measure(&a, &frame(), &offsets()),
            measure(&b, &frame(), &offsets()),
        );
    }
    let f = kin.len();
    for axis in 0..3 {
        let mut e = Vector3::zeros();
        e[axis] = h;
        let rot = |s: f64| {
            let mut g = frame();
            g.rotation = UnitQuaternion::from_scaled_axis(e * s) * g.rotation;
            g
        };
        check(
            f + axis,
            measure(&p0, &rot(1.0), &offsets()),
            measure(&p0, &rot(-1.0), &offsets()),
        );
        let shift = |s: f64| {
            Isometry3::from_parts(
                Translation3::from(frame().translation.vector + e * s),
                frame().rotation,
            )
        };
        check(
            f + 3 + axis,
            measure(&p0, &shift(1.0), &offsets()),
            measure(&p0, &shift(-1.0), &offsets()),
        );
        for t in 0..3 {
            let off = |s: f64| {
                let mut d = offsets();
                d[t] += e * s;
                d
            };
            check(
                f + 6 + 3 * t + axis,
                measure(&p0, &frame(), &off(1.0)),
                measure(&p0, &frame(), &off(-1.0)),
            );
        }
    }
    // measured 2.4e-10: the rounding of points metres from the origin over h = 1e-6
    assert!(worst < 2e-9, "largest difference {worst:e}");
}

/// The header of a planned poses.csv and per row its joint values and visibility flags.
/// A planned configuration as read back: joints and visibility flags.
type Row = (Vec<f64>, Vec<bool>);

fn read_poses(text: &str) -> (Vec<String>, Vec<Row>) {
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let q = v[1..7].iter().map(|x| x.parse().unwrap()).collect();
            let seen = v[7..].iter().map(|x| *x == "1").collect();
            (q, seen)
        })
        .collect();
    (header, rows)
}

/// The normals of [`PLAN`].
const NORMALS: [[f64; 3]; 3] = [[0.3, 0.0, 1.0], [-0.15, 0.26, 1.0], [-0.15, -0.26, 1.0]];

/// Whether reflector `t` of the plan (normals `normals`) faces the tracker within `cone` (deg) at joints `q` of the
/// nominal model (written out here, not the planner's predicate).
fn faces(model: &KinematicModel, q: &[f64], t: usize, cone: f64, normals: [[f64; 3]; 3]) -> bool {
    let tip = tip(model, &model.params.nominals(), q);
    let p = frame() * (tip * Point3::from(offsets()[t]));
    let n = frame().rotation * (tip.rotation * Vector3::from(normals[t]).normalize());
    n.angle(&(-p.coords)) <= cone.to_radians()
}

/// Plan `text` in `dir`, written; its poses.csv read back.
fn planned(dir: &std::path::Path, text: &str) -> (plan_sensor::SensorPlan, Vec<String>, Vec<Row>) {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    std::fs::write(dir.join("plan.yaml"), text).unwrap();
    let file = SensorPlanFile::load_if_sensor(&dir.join("plan.yaml"))
        .unwrap()
        .expect("a sensor plan");
    let plan = plan_sensor::run(&file).unwrap();
    plan_sensor::write(&plan, &dir.join("out")).unwrap();
    let (header, rows) = read_poses(&std::fs::read_to_string(dir.join("out/poses.csv")).unwrap());
    (plan, header, rows)
}

#[test]
fn a_narrow_cone_plans_configurations_that_miss_targets() {
    let dir = tempfile::tempdir().unwrap();
    // normals 45 deg off the tip z axis, 75 deg apart: no direction is within 40 deg of all three
    let normals = [[1.0, 0.0, 1.0], [-0.5, 0.866, 1.0], [-0.5, -0.866, 1.0]];
    let text = PLAN
        .replace(
            "normals: {A: [0.3, 0, 1], B: [-0.15, 0.26, 1], C: [-0.15, -0.26, 1]}",
            "normals: {A: [1, 0, 1], B: [-0.5, 0.866, 1], C: [-0.5, -0.866, 1]}",
        )
        .replace("cone: 60, min_targets: 3", "cone: 40, min_targets: 2");
    assert_ne!(text, PLAN);
    let (_, _, rows) = planned(dir.path(), &text);
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let mut missed = 0;
    for (q, seen) in &rows {
        for (t, s) in seen.iter().enumerate() {
            assert_eq!(
                *s,
                faces(&model, q, t, 40.0, normals),
                "target {t} at {q:?}"
            );
        }
        assert!(seen.iter().filter(|s| **s).count() >= 2);
        missed += seen.iter().filter(|s| !**s).count();
    }
    assert_eq!(
        missed,
        rows.len(),
        "one target missed at each configuration"
    );
}

#[test]
fn a_tracker_plan_sees_its_targets_and_calibrates_a_hidden_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (plan, header, rows) = planned(dir.path(), PLAN);
    assert_eq!(header[7..], ["A", "B", "C"]);
    assert_eq!(rows.len(), 40);
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    for (q, seen) in &rows {
        // every written joint within the planning ranges (the model's limits, or +- 180 deg)
        for (j, (x, r)) in q.iter().zip(&plan.ranges).enumerate() {
            let (lo, hi) = model.limits[j];
            assert!(
                *x >= r.lower
                    && *x <= r.upper
                    && lo.is_none_or(|l| *x >= l)
                    && hi.is_none_or(|h| *x <= h),
                "joint {j}: {x} outside [{}, {}]",
                r.lower,
                r.upper
            );
        }
        // the flags are the visibility at the written joints
        for (t, s) in seen.iter().enumerate() {
            assert_eq!(
                *s,
                faces(&model, q, t, 60.0, NORMALS),
                "target {t} at {q:?}"
            );
        }
        assert!(seen.iter().filter(|s| **s).count() >= 3);
    }
    // the D-optimal pick determines what every candidate does, better than random ones
    assert_eq!(plan.design.rank, plan.full_rank);
    assert!(
        plan.design.predicted_rms < plan.random.predicted_rms,
        "{} vs {}",
        plan.design.predicted_rms,
        plan.random.predicted_rms
    );
    // measure the plan on the hidden truth and calibrate
    let truth = KinematicModel::from_dh(&dh(UR10E_TRUTH));
    let pt = truth.params.nominals();
    let sigma = 0.02e-3;
    let mut rng = Rng::new(9);
    let mut csv = format!("{},x,y,z,target,pose\n", model.joint_names.join(","));
    for (k, (q, seen)) in rows.iter().enumerate() {
        let t = tip(&truth, &pt, q);
        for (i, label) in ["A", "B", "C"].iter().enumerate().filter(|(i, _)| seen[*i]) {
            let m = (frame() * (t * Point3::from(offsets()[i]))).coords
                + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
            let qs: Vec<String> = q.iter().map(|v| format!("{v:e}")).collect();
            let _ = writeln!(
                csv,
                "{},{:e},{:e},{:e},{label},c{k}",
                qs.join(","),
                m.x,
                m.y,
                m.z
            );
        }
    }
    std::fs::write(dir.path().join("trk.csv"), csv).unwrap();
    let cfg = "robot: {dh: robot.dh.yaml}\nmodel: dh\nparameters:\n  - {match: \"*\", status: identify}\n\
        measurements:\n  - {name: trk, type: tracker, file: trk.csv}\nsolver: {method: lm, max_iterations: 100}\noutput: {dir: out-cal}\n";
    std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
    let run = kincal::calibrate::prepare(&dir.path().join("run.yaml"), None).unwrap();
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    let held = held_out_rms(&run, &out, &truth, &mut rng);
    let p = out.free.len() as f64;
    let m = run.problem.n_residuals as f64;
    let bound = 2.0 * sigma * (3.0 * p / m).sqrt();
    // measured: 0.0098 mm against the bound 0.0203 mm (31 free, 360 residuals)
    assert!(held < bound, "held-out RMS {held:e} m vs bound {bound:e} m");
    // and the plan's own prediction of it (0.0110 mm at fresh configurations of the same
    // ranges; the held-out RMS of 120 points scatters by ~10 %)
    let ratio = held / plan.design.predicted_rms;
    assert!(
        (0.6..1.4).contains(&ratio),
        "held-out {held:e} m vs predicted {:e} m",
        plan.design.predicted_rms
    );
}

/// RMS 3D error of the calibrated predictions of every target at 40 fresh random
/// configurations against the noise-free truth.
fn held_out_rms(
    run: &kincal::calibrate::Run,
    out: &kincal::run::Outcome,
    truth: &KinematicModel,
    rng: &mut Rng,
) -> f64 {
    let model = &run.problem.model;
    let param = |name: &str| {
        let i = (run.problem.params.params.iter())
            .position(|p| p.name == name)
            .unwrap();
        out.x[i]
    };
    let fv: Vec<f64> = ["x", "y", "z", "roll", "pitch", "yaw"]
        .iter()
        .map(|c| param(&format!("trk.{c}")))
        .collect();
    let f = Isometry3::from_parts(
        Translation3::new(fv[0], fv[1], fv[2]),
        UnitQuaternion::from_euler_angles(fv[3], fv[4], fv[5]),
    );
    let pt = truth.params.nominals();
    let pc = out.x[..run.problem.n_kin()].to_vec();
    let (mut s2, mut n) = (0.0, 0);
    for _ in 0..40 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-3.0, 3.0)).collect();
        for (i, label) in ["A", "B", "C"].iter().enumerate() {
            let d = Vector3::new(
                param(&format!("trk.{label}.x")),
                param(&format!("trk.{label}.y")),
                param(&format!("trk.{label}.z")),
            );
            let predicted = f * (tip(model, &pc, &q) * Point3::from(d));
            let actual = frame() * (tip(truth, &pt, &q) * Point3::from(offsets()[i]));
            s2 += (predicted - actual).norm_squared();
            n += 1;
        }
    }
    (s2 / n as f64).sqrt()
}

/// The error of planning `text`: it names the plan file and the key.
fn refused(dir: &std::path::Path, text: &str) -> String {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    std::fs::write(dir.join("plan.yaml"), text).unwrap();
    let file = match SensorPlanFile::load_if_sensor(&dir.join("plan.yaml")) {
        Err(e) => return e.to_string(),
        Ok(f) => f.expect("a sensor plan"),
    };
    match plan_sensor::run(&file) {
        Ok(_) => panic!("planned: {text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_sensor_plans_are_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    for (from, to, says) in [
        (
            "type: tracker",
            "type: camera",
            "sensor.type: `camera` cannot be planned",
        ),
        (
            "normals: {A:",
            "normals: {D:",
            "sensor.normals.D: no target of that label",
        ),
        (
            "cone: 60",
            "cone: 0",
            "sensor.cone: must be in (0, 180] deg",
        ),
        (
            "min_targets: 3",
            "min_targets: 4",
            "sensor.min_targets: must be 1..=3",
        ),
        ("poses: 40", "poses: 1", "poses: must be 2..=5000"),
        (
            "noise: 0.02",
            "noise: 0",
            "noise: the noise (std per axis) must be in",
        ),
        ("cone: 60", "cone: 60, color: red", "unknown field `color`"),
        (
            "A: [60, 0, 40]",
            "A: [60, 0, .nan]",
            "sensor.targets.A: must be three finite numbers",
        ),
        // a cone of 0.01 deg: hardly a configuration sees three reflectors; the error says
        // which keys to change
        ("cone: 60", "cone: 0.01", "sensor: only"),
    ] {
        let text = PLAN.replace(from, to);
        assert_ne!(text, PLAN, "{from}");
        let e = refused(dir.path(), &text);
        assert!(e.contains("plan.yaml") && e.contains(says), "{to}: {e}");
    }
    // a plan without `sensor:` is the fixed-point plan's
    std::fs::write(
        dir.path().join("fixed.yaml"),
        "robot: {dh: robot.dh.yaml}\n",
    )
    .unwrap();
    assert!(
        SensorPlanFile::load_if_sensor(&dir.path().join("fixed.yaml"))
            .unwrap()
            .is_none()
    );
}
