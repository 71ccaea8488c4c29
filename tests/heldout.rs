//! Held-out checks of measurement types other than probe-point (`evaluate:` with `type:`) and
//! the fit statistics in mm: a simulated tracker run of the UR10e (robots/ur10e.dh.yaml) with a
//! hidden truth, held-out rows predicted with the fitted robot and tracker frame, and the
//! report's numbers against a hand computation of the residuals; the config errors.

use kincal::calibrate;
use kincal::config::Config;
use kincal::crossval::{self, Split};
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::params::Unit;
use kincal::simulate::Rng;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Tracker noise per coordinate (m).
const NOISE: f64 = 0.02e-3;
/// Training poses.
const TRAIN: usize = 200;
/// Held-out poses.
const HELD: usize = 80;
/// The tool point in the flange frame (mm), as the config gives it.
const TCP_MM: [f64; 3] = [2.0, -3.0, 150.0];

fn robot_text() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur10e.dh.yaml"))
        .unwrap()
}

fn nominal_model() -> KinematicModel {
    KinematicModel::from_dh(&DhModel::parse(&robot_text(), "ur10e.dh.yaml").unwrap())
}

/// The robot base in the tracker frame.
fn base_in_tracker() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.7, 0.6, -0.4),
        UnitQuaternion::from_euler_angles(-0.01, 0.015, -0.9),
    )
}

/// The true robot: the nominal geometry (with the config's TCP) perturbed by 0.5 mm / 0.05 deg
/// (standard deviations) in every kinematic parameter.
fn truth(model: &KinematicModel, rng: &mut Rng) -> Vec<f64> {
    let mut p = model.params.nominals();
    for c in 0..3 {
        p[model.tool_params[c]] = TCP_MM[c] * 1e-3;
    }
    for (i, par) in model.params.params.iter().enumerate() {
        p[i] += match par.unit {
            Unit::Metre => 0.5e-3,
            _ => 0.05f64.to_radians(),
        } * rng.normal();
    }
    p
}

/// Tracker CSV of `n` random poses of the true robot (x y z in mm), with `noise` (m) per
/// coordinate.
fn write_tracker(
    path: &Path,
    model: &KinematicModel,
    truth: &[f64],
    n: usize,
    noise: f64,
    rng: &mut Rng,
) {
    let prep = model.prepare(truth);
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for _ in 0..n {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        let p = base_in_tracker() * Point3::from(prep.pose(&q).position);
        let m = p.coords + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * noise;
        for v in &q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
    }
    std::fs::write(path, s).unwrap();
}

fn write_config(dir: &Path, measurements: &str, evaluate: &str) -> PathBuf {
    std::fs::write(dir.join("robot.dh.yaml"), robot_text()).unwrap();
    let evaluate = if evaluate.is_empty() {
        String::new()
    } else {
        format!("evaluate:\n{evaluate}")
    };
    let cfg = format!(
        "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [{}, {}, {}], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n{measurements}{evaluate}solver: {{method: lm, max_iterations: 100}}\n",
        TCP_MM[0], TCP_MM[1], TCP_MM[2]
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

/// Read back a tracker CSV: joint rows and measured points (m).
fn read_tracker(path: &Path) -> Vec<(Vec<f64>, Vector3<f64>)> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (v[..6].to_vec(), Vector3::new(v[6], v[7], v[8]) * 1e-3)
        })
        .collect()
}

/// Hand computation of a tracker's residual points: the fitted tracker frame (`<name>.x..yaw`,
/// R = Rz(yaw) Ry(pitch) Rx(roll)) times the fitted robot's tool point, minus the measured
/// point; `stride` 3 takes a point's distance, 1 each coordinate. Returns (RMS, max, points).
fn by_hand(
    run: &calibrate::Run,
    x: &[f64],
    name: &str,
    rows: &[(Vec<f64>, Vector3<f64>)],
    stride: usize,
) -> (f64, f64, usize) {
    let par = |s: &str| x[run.problem.params.index(&format!("{name}.{s}")).unwrap()];
    let r = Rotation3::from_euler_angles(par("roll"), par("pitch"), par("yaw"));
    let t = Vector3::new(par("x"), par("y"), par("z"));
    let prep = run.problem.model.prepare(&x[..run.problem.n_kin()]);
    let mut sizes = Vec::new();
    for (q, m) in rows {
        let e = r * Vector3::from(prep.pose(q).position) + t - m;
        if stride == 3 {
            sizes.push(e.norm());
        } else {
            sizes.extend(e.iter().map(|v| v.abs()));
        }
    }
    let rms = (sizes.iter().map(|d| d * d).sum::<f64>() / sizes.len() as f64).sqrt();
    (rms, sizes.iter().cloned().fold(0.0, f64::max), sizes.len())
}

#[test]
fn held_out_tracker_rows_are_predicted_within_the_noise_and_the_report_matches_a_hand_computation()
{
    let model = nominal_model();
    let mut rng = Rng::new(25);
    let truth = truth(&model, &mut rng);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tracker(&d.join("train.csv"), &model, &truth, TRAIN, NOISE, &mut rng);
    // the same held-out poses twice: as measured (noise) and noise-free (the truth)
    let mut rng_held = Rng::new(77);
    write_tracker(
        &d.join("held.csv"),
        &model,
        &truth,
        HELD,
        NOISE,
        &mut rng_held.clone(),
    );
    write_tracker(
        &d.join("exact.csv"),
        &model,
        &truth,
        HELD,
        0.0,
        &mut rng_held,
    );
    let cfg = write_config(
        d,
        "  - {name: t, type: tracker, file: train.csv, length_unit: mm}\n",
        "  - {name: held, type: tracker, file: held.csv, length_unit: mm}\n  - {name: exact, type: tracker, file: exact.csv, length_unit: mm, of: t}\n",
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert_eq!(run.held_out.len(), 2);
    assert!(
        run.evaluate.is_empty(),
        "typed entries are no fixed-point sets"
    );
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let rep = kincal::report_data::build(&run, &out);
    let stride = run.held_out[0]
        .measurement
        .groups()
        .first()
        .map_or(1, |g| g.stride);
    let per_coord = (stride as f64).sqrt();
    let fit_of = |n: &str| {
        rep.held_out
            .iter()
            .find(|h| h.name == n)
            .unwrap()
            .fit
            .clone()
            .unwrap()
    };
    let held = fit_of("held");
    let exact = fit_of("exact");
    let (h, e) = (&held.total[0], &exact.total[0]);
    assert_eq!((h.unit.as_str(), h.calibrated.n), ("m", HELD * 3 / stride));
    // Estimated parameters p from 3 N = 600 coordinates: the prediction error at poses like
    // the training ones has a variance of about sigma^2 p / (3 N) per coordinate (the mean
    // leverage), so the noise-free truth is predicted within 2x of sigma sqrt(p / 3N).
    let p = out.free.len() as f64;
    let allowed = NOISE * (p / (3 * TRAIN) as f64).sqrt();
    let pred = e.calibrated.rms / per_coord;
    eprintln!(
        "held-out per coordinate: measured {:.4} mm, vs truth {:.4} mm (allowed 2 x {:.4} mm, p = {p}); nominal {:.4} mm",
        h.calibrated.rms / per_coord * 1e3,
        pred * 1e3,
        allowed * 1e3,
        e.nominal.rms / per_coord * 1e3
    );
    assert!(
        pred < 2.0 * allowed,
        "prediction error {pred} vs allowed 2 x {allowed}"
    );
    // against the noisy rows: the noise and that prediction error (RMS of 240 coordinates:
    // 4.6 % relative spread, so +-20 % is over 4 spreads)
    let expect = (NOISE * NOISE + pred * pred).sqrt();
    let ratio = h.calibrated.rms / per_coord / expect;
    assert!(
        (0.8..1.2).contains(&ratio),
        "held-out RMS {} vs {expect}: {ratio}",
        h.calibrated.rms
    );
    // the nominal robot (tracker frame from the closed-form start) is off by far
    assert!(e.nominal.rms > 20.0 * e.calibrated.rms);
    // the report's numbers are those of a hand computation from the fitted frame and robot
    let rows = read_tracker(&d.join("held.csv"));
    let (rms, max, n) = by_hand(&run, &out.x, "t", &rows, stride);
    assert_eq!(n, h.calibrated.n);
    assert!(
        (rms - h.calibrated.rms).abs() < 1e-9 * rms,
        "{rms} vs {}",
        h.calibrated.rms
    );
    assert!((max - h.calibrated.max).abs() < 1e-9 * max);
    let (rms0, _, _) = by_hand(&run, &out.x0, "t", &rows, stride);
    assert!((rms0 - h.nominal.rms).abs() < 1e-9 * rms0);
    // the fit statistics of the training data, per measurement and per group
    let train = read_tracker(&d.join("train.csv"));
    let (rms, max, n) = by_hand(&run, &out.x, "t", &train, stride);
    let (rms0, max0, _) = by_hand(&run, &out.x0, "t", &train, stride);
    let f = &rep.fit[0];
    assert_eq!(
        (f.measurement.as_str(), f.unit.as_str(), f.n),
        ("t", "m", n)
    );
    for (a, b) in [
        (f.rms, rms),
        (f.max, max),
        (f.rms_before, rms0),
        (f.max_before, max0),
    ] {
        assert!((a - b).abs() < 1e-9 * b, "report {a} vs hand {b}");
    }
    let g: f64 = rep
        .groups
        .iter()
        .filter(|g| g.measurement == "t")
        .map(|g| g.rms * g.rms * g.n as f64)
        .sum::<f64>();
    assert!((g / n as f64).sqrt() - rms < 1e-9 * rms);
    // report.md: the fit in mm, no raw residual vectors; the terminal lines
    let md = kincal::report::markdown(&rep);
    assert!(
        md.contains(&format!(
            "| t | tracker | {n} | mm | {:.4} | {:.4} |",
            rms0 * 1e3,
            rms * 1e3
        )),
        "{md}"
    );
    assert!(md.contains("## Held-out measurements"));
    assert!(!md.contains("[0."), "raw residuals in report.md");
    let lines = kincal::report::fit_lines(&rep);
    assert!(
        lines[0].starts_with(&format!(
            "fit t (tracker): {n} points, RMS {:.4} -> {:.4} mm",
            rms0 * 1e3,
            rms * 1e3
        )),
        "{lines:?}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("held-out exact (tracker, predicted with the fitted `t`"))
    );
}

#[test]
fn held_out_entries_that_check_nothing_or_name_no_measurement_are_errors() {
    let model = nominal_model();
    let mut rng = Rng::new(3);
    let truth = truth(&model, &mut rng);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tracker(&d.join("a.csv"), &model, &truth, 40, NOISE, &mut rng);
    write_tracker(&d.join("b.csv"), &model, &truth, 40, NOISE, &mut rng);
    std::fs::write(
        d.join("empty.csv"),
        format!("{},x,y,z\n", model.joint_names.join(",")),
    )
    .unwrap();
    let one = "  - {name: a, type: tracker, file: a.csv, length_unit: mm}\n";
    let two = "  - {name: a, type: tracker, file: a.csv, length_unit: mm}\n  - {name: b, type: tracker, file: b.csv, length_unit: mm}\n";
    let cases = [
        (
            one,
            "  - {name: h, type: tracker, file: empty.csv, length_unit: mm}\n",
            "evaluate[0] (`h`): ",
        ),
        (
            two,
            "  - {name: h, type: tracker, file: b.csv, length_unit: mm}\n",
            "evaluate[0].of: is required: the run has 2 `tracker` measurements (a, b)",
        ),
        (
            one,
            "  - {name: h, type: tracker, file: b.csv, of: c}\n",
            "evaluate[0].of: no `tracker` measurement named `c`",
        ),
        (
            one,
            "  - {name: h, type: distance-x, file: b.csv}\n",
            "evaluate[0].type: unknown type `distance-x`",
        ),
        (
            one,
            "  - {name: h, type: tracker, file: b.csv, colour: red}\n",
            "evaluate[0].colour: unknown key",
        ),
    ];
    for (m, e, want) in cases {
        let cfg = write_config(d, m, e);
        let err = match calibrate::prepare(&cfg, None) {
            Ok(_) => panic!("{e}: accepted"),
            Err(err) => err.to_string(),
        };
        assert!(err.contains(want), "{e}: {err}");
    }
    // `of:` picks one of several
    let cfg = write_config(
        d,
        two,
        "  - {name: h, type: tracker, file: b.csv, length_unit: mm, of: b}\n",
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert_eq!(run.held_out[0].of, "b");
}

#[test]
fn cross_validation_by_pose_refits_and_predicts_every_left_out_pose_within_the_noise() {
    let model = nominal_model();
    let mut rng = Rng::new(9);
    let truth = truth(&model, &mut rng);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let poses = 150;
    write_tracker(&d.join("train.csv"), &model, &truth, poses, NOISE, &mut rng);
    let cfg = write_config(
        d,
        "  - {name: t, type: tracker, file: train.csv, length_unit: mm}\n",
        "",
    );
    let cv = crossval::run_config(Config::load(&cfg).unwrap(), Split::Pose(5), None).unwrap();
    let folds = &cv.settings[0].folds;
    assert_eq!(folds.len(), 5);
    let mut points = 0;
    for f in folds {
        let h = f.held_out.as_ref().expect("a held-out tracker fold");
        let g = &h.total[0];
        let stride = 3 * h.rows / g.calibrated.n;
        let per = g.calibrated.rms / (stride as f64).sqrt();
        // 30 left-out poses (90 coordinates: 7.5 % spread of an RMS), refit on 120 poses
        // (prediction error ~ sigma sqrt(p / 360) ~ 0.3 sigma): within 0.75 .. 1.4 sigma
        eprintln!(
            "{}: {} rows, RMS per coordinate {:.4} mm (nominal {:.4} mm)",
            f.left_out,
            h.rows,
            per * 1e3,
            g.nominal.rms * 1e3
        );
        assert!(
            (0.75 * NOISE..1.4 * NOISE).contains(&per),
            "{}: {per}",
            f.left_out
        );
        assert!(g.nominal.rms > 20.0 * g.calibrated.rms);
        assert_eq!(f.calibrated.consistency, g.calibrated.rms);
        points += h.rows;
    }
    assert_eq!(points, poses, "every pose left out once");
    let table = crossval::table(&cv);
    assert!(
        table.contains("geometric mean left-out RMS") && table.contains("t/pose 1"),
        "{table}"
    );
}

#[test]
fn cross_validation_folds_that_cannot_be_made_are_errors_saying_why() {
    let model = nominal_model();
    let mut rng = Rng::new(5);
    let truth = truth(&model, &mut rng);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tracker(&d.join("t.csv"), &model, &truth, 30, NOISE, &mut rng);
    // one robot pose measured five times: one fold only
    let text = std::fs::read_to_string(d.join("t.csv")).unwrap();
    let row = text.lines().nth(1).unwrap();
    let one: String = std::iter::once(text.lines().next().unwrap())
        .chain(std::iter::repeat_n(row, 5))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(d.join("one.csv"), one).unwrap();
    let cases = [
        (
            "one.csv",
            Split::Pose(5),
            "cross-validate --by pose: measurement `t` has 1 pose: leaving it out leaves nothing to fit",
        ),
        (
            "t.csv",
            Split::Group,
            "cross-validate --by group: nothing to leave out (measurement `t` has no group labels",
        ),
        (
            "t.csv",
            Split::Series,
            "cross-validate --by series: nothing to leave out (the config has 0 probe-point measurements, none with series), and measurement `t` has no series labels",
        ),
    ];
    for (file, by, want) in cases {
        let m = format!("  - {{name: t, type: tracker, file: {file}, length_unit: mm}}\n");
        let cfg = write_config(d, &m, "");
        let err = crossval::run_config(Config::load(&cfg).unwrap(), by, None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(want) && err.contains("--by pose"),
            "{by}: {err}"
        );
    }
}

#[test]
fn score_fits_the_tracker_frame_with_the_robot_held_and_reports_the_points_in_mm() {
    let model = nominal_model();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // data of the nominal robot itself (with the config's TCP) and of a perturbed one
    let mut nominal = model.params.nominals();
    for c in 0..3 {
        nominal[model.tool_params[c]] = TCP_MM[c] * 1e-3;
    }
    let mut rng = Rng::new(41);
    let poses = 200;
    write_tracker(
        &d.join("nominal.csv"),
        &model,
        &nominal,
        poses,
        NOISE,
        &mut rng,
    );
    let truth = truth(&model, &mut rng);
    write_tracker(&d.join("other.csv"), &model, &truth, poses, NOISE, &mut rng);
    let cfg = write_config(
        d,
        "  - {name: a, type: tracker, file: nominal.csv, length_unit: mm}\n  - {name: b, type: tracker, file: other.csv, length_unit: mm}\n",
        "",
    );
    let spec: kincal::validate::ModelSpec =
        format!("nominal={}", d.join("robot.dh.yaml").display())
            .parse()
            .unwrap();
    let s = kincal::score::run(&cfg, &[spec]).unwrap();
    assert_eq!(s.measurements.len(), 2);
    let a = &s.measurements[0];
    assert_eq!(
        (a.measurement.as_str(), a.fitted, a.units[0].0.as_str()),
        ("a", 6, "m")
    );
    let st = a.units[0].1;
    let stride = 3 * poses / st.n;
    // the true robot with 6 frame parameters fitted to 600 coordinates: RMS per coordinate
    // sigma sqrt(1 - 6 / 600) (+-4 spreads of 2.9 %)
    let per = st.rms / (stride as f64).sqrt();
    let expect = NOISE * (1.0 - 6.0 / 600.0f64).sqrt();
    eprintln!(
        "score of the true robot: {:.4} mm per coordinate (expected {:.4} mm); of a wrong one: {:.4} mm",
        per * 1e3,
        expect * 1e3,
        s.measurements[1].units[0].1.rms * 1e3
    );
    assert!((per / expect - 1.0).abs() < 0.12, "{per} vs {expect}");
    assert!(s.measurements[1].units[0].1.rms > 10.0 * st.rms);
    let table = kincal::score::table(&s);
    assert!(
        table.contains("nominal on a (tracker, 6 own parameters fitted with the robot held"),
        "{table}"
    );
}
