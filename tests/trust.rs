//! Estimates a user can trust (issue "trust"): the scale is held by a real length in every
//! error model and input kind, weak parameters are caught, every trap a user can fall into is
//! warned about or refused with the reason, joint limits warn, the robust loss cannot collapse
//! the robot, and arms of other makes converge from poor starts with data beyond their limits.
//! Everything is simulated with a hidden truth and checked against it.

use crate::common::write_series_csv as write_csv;
use kincal::calibrate::{self, Outcome, Run, evaluate_set};
use kincal::geometry::rigid_align;
use kincal::identify::Verdict;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::params::Unit;
use kincal::simulate::{Rng, Spec, generate_poses};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn robot(name: &str) -> String {
    root().join("robots").join(name).display().to_string()
}

fn spec(points: usize, poses: usize, spread_deg: f64, noise_mm: f64, tool_mm: [f64; 3]) -> Spec {
    serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [{}, {}, {}]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: {spread_deg}\npointing_noise: {noise_mm}\nseed: 1\n",
        tool_mm[0], tool_mm[1], tool_mm[2]
    ))
    .unwrap()
}

/// A simulated experiment: the true model and parameters, series of joint vectors.
struct Sim {
    model: KinematicModel,
    truth: Vec<f64>,
    series: Vec<Vec<Vec<f64>>>,
}

/// UR10e probe data: truth = the seed paper's identified table with TCP (2, -3, 150) mm.
fn ur10e(seed: u64, poses: usize, spread_deg: f64, noise_mm: f64) -> Sim {
    let model = KinematicModel::from_dh(
        &DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap(),
    );
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let mut rng = Rng::new(seed);
    let (series, _) = generate_poses(
        &spec(3, poses, spread_deg, noise_mm, [2.0, -3.0, 150.0]),
        &model,
        &truth,
        &mut rng,
    )
    .unwrap();
    Sim {
        model,
        truth,
        series,
    }
}

/// Write `data.csv` and `run.yaml` (probe-point measurement `points`) into `dir`.
fn write_run(dir: &Path, names: &[String], series: &[Vec<Vec<f64>>], head: &str) -> PathBuf {
    write_csv(&dir.join("data.csv"), names, series);
    let cfg = format!(
        "{head}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n"
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

fn solve(cfg: &Path) -> (Run, Outcome) {
    let run = calibrate::prepare(cfg, None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    (run, out)
}

/// Tool points of the calibrated model of a run at joint vectors `qs`.
fn predicted(run: &Run, out: &Outcome, qs: &[Vec<f64>]) -> Vec<Vector3<f64>> {
    let nk = run.problem.n_kin();
    let prep = run.problem.model.prepare(&out.x[..nk]);
    qs.iter().map(|q| prep.pose(q).position).collect()
}

/// (RMS after the best rigid alignment, size factor) of points `a` against the truth `b`.
fn compare(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> (f64, f64) {
    let spread = |p: &[Vector3<f64>]| {
        let m = p.iter().sum::<Vector3<f64>>() / p.len() as f64;
        (p.iter().map(|x| (x - m).norm_squared()).sum::<f64>() / p.len() as f64).sqrt()
    };
    (rigid_align(a, b).unwrap().rms, spread(a) / spread(b))
}

/// New poses spread over the workspace (not the calibration poses).
fn fresh_poses(sim: &Sim, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = Rng::new(seed);
    let (fresh, _) = generate_poses(
        &spec(4, 10, 60.0, 0.0, [2.0, -3.0, 150.0]),
        &sim.model,
        &sim.truth,
        &mut rng,
    )
    .unwrap();
    fresh.into_iter().flatten().collect()
}

#[test]
fn scale_is_held_by_a_real_length_in_every_error_model_and_input_kind() {
    let dh = format!("robot: {{dh: {}}}", robot("ur10e.dh.yaml"));
    let urdf = format!(
        "robot: {{urdf: {}, base: base_link, tip: tool0}}",
        robot("ur10e.urdf")
    );
    for seed in [3, 4] {
        let sim = ur10e(seed, 21, 60.0, 0.08);
        let qs = fresh_poses(&sim, seed + 50);
        let prep = sim.model.prepare(&sim.truth);
        let truth: Vec<_> = qs.iter().map(|q| prep.pose(q).position).collect();
        let mut baseline = None;
        for (robot_line, model, expect_held) in [
            (&dh, "dh", "shoulder_lift_joint.a"),
            (&dh, "full", ""),
            (&urdf, "full", "elbow_joint.x"),
            (&urdf, "dh", ""),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let names = sim.model.joint_names.clone();
            let cfg = write_run(
                dir.path(),
                &names,
                &sim.series,
                &format!("{robot_line}\nmodel: {model}\ntool: {{init: pivot}}"),
            );
            let (run, out) = solve(&cfg);
            assert!(out.solution.status.is_converged(), "{model}");
            let held = run.ident.scale_param.expect("the scale gauge is held");
            let p = &run.problem.params.params[held];
            if !expect_held.is_empty() {
                assert_eq!(p.name, expect_held, "{:?}", run.ident.notes);
            }
            // The held length carries a real share of the robot's size: holding it fixes
            // the scale (whatever its nominal value as a correction parameter).
            assert_eq!(p.unit, Unit::Metre);
            let (rms, size) = compare(&predicted(&run, &out, &qs), &truth);
            eprintln!(
                "seed {seed} {robot_line:.30} model {model}: held `{}`, new-pose RMS {:.4} mm, size factor {:.6}",
                p.name,
                rms * 1e3,
                size
            );
            assert!((size - 1.0).abs() < 5e-4, "{model}: size factor {size}");
            let base = *baseline.get_or_insert(rms);
            assert!(
                rms <= 1.5 * base,
                "{model}: new-pose RMS {rms} vs DH model {base}"
            );
            assert!(rms < 0.5e-3, "{model}: new-pose RMS {rms}");
        }
    }
}

#[test]
fn scale_length_must_name_a_length_along_the_scale() {
    let sim = ur10e(5, 21, 60.0, 0.08);
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &sim.model.joint_names,
        &sim.series,
        &format!(
            "robot: {{urdf: {}, base: base_link, tip: tool0}}\nidentifiability: {{scale_length: base.x}}",
            robot("ur10e.urdf")
        ),
    );
    let e = calibrate::prepare(&cfg, None)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("scale_length") && e.contains("base.x") && e.contains("no component"),
        "{e}"
    );
    assert!(e.contains("run.yaml"), "names the file: {e}");
}

#[test]
fn weak_parameters_are_held_at_their_start_and_say_why() {
    // The shipped example: wrist_2 d/alpha (and theta/a) are nearly redundant for this data.
    let cfg = root().join("configs/ur10e-fixed-point.yaml");
    let (run, out) = solve(&cfg);
    let p = &run.problem.params.params;
    let weak: Vec<&str> = out.weak.iter().map(|w| p[w.index].name.as_str()).collect();
    assert!(weak.contains(&"wrist_2_joint.d"), "{weak:?}");
    for w in &out.weak {
        assert_eq!(out.x[w.index], out.x0[w.index], "held at its start value");
        assert!(
            matches!(&out.verdicts[w.index], Verdict::Weak(r) if r.contains("determines it only to")),
            "{:?}",
            out.verdicts[w.index]
        );
    }
    // Every exported change is supported: the estimated ones move the tool by < 1 mm.
    let rep = kincal::report::build(&run, &out);
    assert_eq!(rep.weak, out.weak.len());
    assert!(rep.warnings.iter().any(|w| w.contains("weak parameter")));
    for row in rep.parameters.iter().filter(|r| r.status == "estimated") {
        let std = row.std.unwrap();
        let limit = if row.unit == "m" { 1e-3 } else { 0.01 };
        assert!(std < limit, "{}: std {std}", row.name);
    }
    // The truth of the example is known: the held wrist_2 d is closer to it than the
    // estimate a plain fit exports (+5.5 mm).
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("configs/data/ur10e-probe.truth.json")).unwrap(),
    )
    .unwrap();
    let d_true = truth["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["name"] == "wrist_2_joint.d")
        .unwrap()["truth"]
        .as_f64()
        .unwrap();
    let i = run.problem.params.index("wrist_2_joint.d").unwrap();
    assert!((out.x[i] - d_true).abs() < 1e-3, "{} vs {d_true}", out.x[i]);

    // `weak: estimate` estimates them anyway and still reports them as weak.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("data/", &format!("{}/configs/data/", root().display()))
        .replace("../robots/", &format!("{}/robots/", root().display()));
    let alt = dir.path().join("estimate.yaml");
    std::fs::write(
        &alt,
        format!("{text}\nidentifiability: {{weak: estimate}}\n"),
    )
    .unwrap();
    let (run2, out2) = solve(&alt);
    let i2 = run2.problem.params.index("wrist_2_joint.d").unwrap();
    assert!(matches!(out2.verdicts[i2], Verdict::Weak(_)));
    assert_ne!(out2.x[i2], out2.x0[i2], "estimated anyway");
}

fn kincal(args: &[&str]) -> (i32, String, String) {
    crate::common::kincal_run(args, None, &[]).coded()
}

fn calibrate_cli(cfg: &Path) -> (i32, String, String) {
    kincal(&["calibrate", cfg.to_str().unwrap(), "--quiet"])
}

#[test]
fn a_wrong_robot_model_is_warned_about_with_the_reason() {
    // UR10e data calibrated with a UR5e model: the fit "succeeds" by shrinking the robot.
    let sim = ur10e(7, 21, 60.0, 0.08);
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("ur5e.dh.yaml"),
        "name: ur5e\nconvention: dh\nunits: {length: mm, angle: deg}\njoints:\n  - {name: shoulder_pan_joint, theta: 0, d: 162.5, a: 0, alpha: 90}\n  - {name: shoulder_lift_joint, theta: 0, d: 0, a: -425, alpha: 0}\n  - {name: elbow_joint, theta: 0, d: 0, a: -392.2, alpha: 0}\n  - {name: wrist_1_joint, theta: 0, d: 133.3, a: 0, alpha: 90}\n  - {name: wrist_2_joint, theta: 0, d: 99.7, a: 0, alpha: -90}\n  - {name: wrist_3_joint, theta: 0, d: 99.6, a: 0, alpha: 0}\n",
    )
    .unwrap();
    let cfg = write_run(
        dir.path(),
        &sim.model.joint_names,
        &sim.series,
        "robot: {dh: ur5e.dh.yaml}\nunits: {length: mm, angle: deg}",
    );
    // Probe points alone cannot tell a UR5e from a UR10e scaled to 69 %: the fit is a scaled
    // UR10e, and the corrections that make the length ratios right are what gives it away.
    let (code, _, err) = calibrate_cli(&cfg);
    assert!(
        err.contains("right robot model") && err.contains("wrist_2_joint.d"),
        "exit {code}: {err}"
    );
}

#[test]
fn swapped_joint_columns_are_named_as_a_likely_cause() {
    let sim = ur10e(8, 21, 60.0, 0.08);
    let dir = tempfile::tempdir().unwrap();
    let mut names = sim.model.joint_names.clone();
    names.swap(3, 4); // wrist_1 and wrist_2 columns swapped in the header
    let cfg = write_run(
        dir.path(),
        &names,
        &sim.series,
        &format!("robot: {{dh: {}}}", robot("ur10e.dh.yaml")),
    );
    let (code, _, err) = calibrate_cli(&cfg);
    assert!(
        err.contains("swapped joint columns"),
        "exit {code}, stderr: {err}"
    );
    // Either refused, or warned that the model does not fit: never a quiet success.
    assert!(code != 0 || err.contains("does not fit"), "{err}");
}

/// A 1 deg orientation spread per series leaves the TCP weak (predicted std ~1.0 mm, tolerance
/// 1 mm): refused before issue 23; now estimated as far as the data supports, the weak
/// kinematic parameters held, published with a warning naming the weak TCP components and the
/// rotations that would determine them (also from `check`, before anything is calibrated).
#[test]
fn a_one_degree_orientation_spread_is_published_with_a_weak_tcp_warning() {
    let sim = ur10e(9, 21, 1.0, 0.08);
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &sim.model.joint_names,
        &sim.series,
        &format!(
            "robot: {{dh: {}}}\ntool: {{init: pivot}}",
            robot("ur10e.dh.yaml")
        ),
    );
    let (code, _, err) = calibrate_cli(&cfg);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("determines the TCP (probe tip) only weakly")
            && err.contains("orientations differ by tens of degrees")
            && !err.contains("cannot determine the TCP"),
        "{err}"
    );
    assert!(
        dir.path().join("out/calibrated.dh.yaml").exists(),
        "published"
    );
    let (code, out, err) = kincal(&["check", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("only weakly"), "{out}");
}

#[test]
fn one_20_mm_outlier_is_named_by_file_and_line_without_a_robust_loss() {
    let mut sim = ur10e(10, 21, 60.0, 0.08);
    // Move pose 7 of series 1 so that its tool point is 20 mm off (rotate joint 1).
    let prep = sim.model.prepare(&sim.truth);
    let q = sim.series[1][7].clone();
    let p0 = prep.pose(&q).position;
    let r = Vector3::new(p0.x, p0.y, 0.0).norm();
    let mut q2 = q.clone();
    q2[0] += 0.020 / r;
    let moved = (prep.pose(&q2).position - p0).norm();
    assert!((moved - 0.020).abs() < 1e-4, "{moved}");
    sim.series[1][7] = q2;
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &sim.model.joint_names,
        &sim.series,
        &format!("robot: {{dh: {}}}", robot("ur10e.dh.yaml")),
    );
    let (_, _, err) = calibrate_cli(&cfg);
    // Header is line 1, series 0 lines 2-22, series 1 starts at line 23: pose 7 is line 30.
    assert!(
        err.contains("likely outlier at") && err.contains("data.csv:30"),
        "{err}"
    );
    assert!(err.contains("robust loss"), "{err}");
}

/// Above `problem::PARALLEL_ROWS` points the per-series spreads of the diagnosis are computed
/// in parallel: the outlier is still named by its line, and the diagnosis is the same for any
/// thread count.
#[test]
fn an_outlier_among_2100_points_is_named_for_any_thread_count() {
    let mut sim = ur10e(12, 700, 60.0, 0.08);
    let prep = sim.model.prepare(&sim.truth);
    let q = sim.series[1][7].clone();
    let p0 = prep.pose(&q).position;
    let r = Vector3::new(p0.x, p0.y, 0.0).norm();
    let mut q2 = q.clone();
    q2[0] += 0.020 / r;
    sim.series[1][7] = q2;
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_run(
        dir.path(),
        &sim.model.joint_names,
        &sim.series,
        &format!("robot: {{dh: {}}}", robot("ur10e.dh.yaml")),
    );
    let (run, out) = solve(&cfg);
    assert!(run.problem.instances[0].q.len() > kincal::problem::PARALLEL_ROWS);
    let at = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| kincal::diagnose::diagnose(&run, &out, run.noise))
    };
    let one = at(1);
    // Header is line 1, series 0 lines 2-701, series 1 starts at line 702: pose 7 is line 709.
    assert!(
        one.warnings
            .iter()
            .any(|w| w.contains("likely outlier at") && w.contains("data.csv:709")),
        "{:?}",
        one.warnings
    );
    for threads in [2, 3] {
        assert_eq!(at(threads), one, "{threads} threads");
    }
}

#[test]
fn readings_beyond_joint_limits_warn_and_the_run_goes_on() {
    let sim = ur10e(11, 21, 60.0, 0.08);
    let dir = tempfile::tempdir().unwrap();
    // A model whose wrist_3 limits are wrong: +-10 deg.
    let text = std::fs::read_to_string(root().join("robots/ur10e.dh.yaml")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for l in lines.iter_mut() {
        if l.contains("wrist_3_joint") {
            *l = l
                .replace("lower: -360", "lower: -10")
                .replace("upper: 360", "upper: 10");
        }
    }
    let limited = lines.join("\n");
    assert!(limited.contains("lower: -10"), "{limited}");
    std::fs::write(dir.path().join("robot.dh.yaml"), limited).unwrap();
    let cfg = write_run(
        dir.path(),
        &sim.model.joint_names,
        &sim.series,
        "robot: {dh: robot.dh.yaml}",
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    let w: Vec<&String> = run
        .warnings
        .iter()
        .filter(|w| w.contains("beyond its model limits"))
        .collect();
    assert_eq!(w.len(), 1, "{:?}", run.warnings);
    assert!(
        w[0].contains("`wrist_3_joint`") && w[0].contains("worst by"),
        "{w:?}"
    );
    assert!(w[0].contains("data.csv:"), "{w:?}");
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    // `joint_limits: error` refuses them, naming file, line and joint.
    let strict = dir.path().join("strict.yaml");
    std::fs::write(
        &strict,
        std::fs::read_to_string(&cfg).unwrap() + "joint_limits: error\n",
    )
    .unwrap();
    let e = calibrate::prepare(&strict, None).err().unwrap().to_string();
    assert!(
        e.contains("data.csv:") && e.contains("wrist_3_joint"),
        "{e}"
    );
}

/// Two fixed points a known 100 mm apart: with a robust loss the distance must not be
/// down-weighted, so the robot keeps its size.
#[test]
fn a_robust_loss_never_down_weights_the_distance_that_holds_the_scale() {
    let model = KinematicModel::from_dh(
        &DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap(),
    );
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let spec: Spec = serde_yaml::from_str(
        "robot: {}\nunits: {length: mm, angle: deg}\ntool: [2, -3, 150]\npoint_list: [[700, -50, 100], [700, 50, 100]]\nposes_per_point: 25\norientation_spread: 60\npointing_noise: 0.08\nseed: 1\n",
    )
    .unwrap();
    let (mut series, _) = generate_poses(&spec, &model, &truth, &mut Rng::new(12)).unwrap();
    // Two gross outliers (a slipped probe).
    series[0][3][0] += 0.01;
    series[1][5][0] -= 0.01;
    let dir = tempfile::tempdir().unwrap();
    write_csv(&dir.path().join("data.csv"), &model.joint_names, &series);
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {}}}\nunits: {{length: mm, angle: deg}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\n  - {{name: bar, type: distance, between: [points/p0, points/p1], length: 0.1}}\nsolver: {{loss: cauchy, loss_scale: 0.5}}\n",
            robot("ur10e.dh.yaml")
        ),
    )
    .unwrap();
    let (run, out) = solve(&cfg);
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    assert!(out.solution.final_cost <= out.solution.initial_cost);
    // The outliers are the probe rows, never the distance.
    assert!(
        out.outliers.iter().all(|o| o.measurement == "points"),
        "{:?}",
        out.outliers
    );
    assert!(out.outliers.len() >= 2, "{:?}", out.outliers);
    let set = kincal::calibrate::EvalSet {
        name: "train".into(),
        series: vec![
            ("a".into(), series[0].clone()),
            ("b".into(), series[1].clone()),
        ],
        length: Some(0.1),
        payload: None,
    };
    let m = evaluate_set(&run.problem.model, &out.x[..run.problem.n_kin()], &set);
    assert!(m.distance_error.unwrap() < 0.2e-3, "{m:?}");
    let held = run.problem.params.index("shoulder_lift_joint.a").unwrap();
    assert!(
        (out.x[held] - truth[held]).abs() < 0.5e-3,
        "a2 {}",
        out.x[held]
    );
}

/// Truth = nominal URDF with random origin errors (0.3 mm, 0.03 deg per component).
fn other_arm(file: &str, tip: &str, seed: u64) -> (KinematicModel, Vec<f64>, KinematicModel) {
    let path = root().join("robots").join(file);
    let load = |p: &Path| {
        let src = kincal::model::urdf::load_urdf(p, Some("base_link"), Some(tip)).unwrap();
        KinematicModel::full(&src.chain)
    };
    let nominal = load(&path);
    let mut truth = nominal.params.nominals();
    let mut rng = Rng::new(seed);
    for (i, p) in nominal.params.params.iter().enumerate() {
        if p.name.starts_with("tool.") || p.name.starts_with("base.") {
            continue;
        }
        truth[i] += match p.unit {
            Unit::Metre => 0.3e-3 * rng.normal(),
            _ => 0.03f64.to_radians() * rng.normal(),
        };
    }
    let mut wide = nominal.clone();
    for l in wide.limits.iter_mut() {
        *l = (None, None);
    }
    (nominal, truth, wide)
}

#[test]
fn arms_of_other_makes_converge_from_poor_starts_with_data_beyond_their_limits() {
    for (file, seed) in [("iiwa14.urdf", 21u64), ("irb1600.urdf", 22)] {
        let (nominal, mut truth, wide) = other_arm(file, "flange", seed);
        let tcp = [0.012, -0.008, 0.180];
        for c in 0..3 {
            truth[nominal.tool_params[c]] = tcp[c];
        }
        let mut rng = Rng::new(seed);
        let (series, _) = generate_poses(
            &spec(4, 20, 60.0, 0.05, [12.0, -8.0, 180.0]),
            &wide,
            &truth,
            &mut rng,
        )
        .unwrap();
        let (held_out, _) = generate_poses(
            &spec(3, 15, 60.0, 0.0, [12.0, -8.0, 180.0]),
            &wide,
            &truth,
            &mut Rng::new(seed + 7),
        )
        .unwrap();
        // The shipped URDF with one limit that is wrong (half the readings beyond it).
        let mut mid: Vec<f64> = series.iter().flatten().map(|q| q[1]).collect();
        mid.sort_by(f64::total_cmp);
        let median = mid[mid.len() / 2];
        let text = std::fs::read_to_string(root().join("robots").join(file)).unwrap();
        let joint2 = &nominal.joint_names[1];
        let start = text.find(&format!("<joint name=\"{joint2}\"")).unwrap();
        let lim = start + text[start..].find("upper=\"").unwrap() + 7;
        let end = lim + text[lim..].find('"').unwrap();
        let patched = format!("{}{median:.6}{}", &text[..lim], &text[end..]);
        for tool in ["tool: {init: pivot}", "tool: {xyz: [0, 0, 0]}"] {
            let dir = tempfile::tempdir().unwrap();
            std::fs::write(dir.path().join("robot.urdf"), &patched).unwrap();
            let cfg = write_run(
                dir.path(),
                &nominal.joint_names,
                &series,
                &format!("robot: {{urdf: robot.urdf, base: base_link, tip: flange}}\n{tool}"),
            );
            let (run, out) = solve(&cfg);
            assert!(
                run.warnings
                    .iter()
                    .any(|w| w.contains("beyond its model limits")),
                "{file}: {:?}",
                run.warnings
            );
            assert!(
                out.solution.status.is_converged(),
                "{file} {tool}: {:?} after {} iterations",
                out.solution.status,
                out.solution.iterations
            );
            assert!(out.refusal.is_none(), "{file}: {:?}", out.refusal);
            let p = &run.problem.params.params;
            let nk = run.problem.n_kin();
            let (mut worst_m, mut worst_rad) = ((0.0f64, String::new()), (0.0f64, String::new()));
            for i in 0..nk {
                if p[i].name.starts_with("tool.") {
                    continue;
                }
                let d = (out.x[i] - nominal.params.params[i].value).abs();
                let w = match p[i].unit {
                    Unit::Metre => &mut worst_m,
                    _ => &mut worst_rad,
                };
                if d > w.0 {
                    *w = (d, p[i].name.clone());
                }
            }
            eprintln!(
                "{file} {tool}: largest correction {:.4} mm ({}), {:.4} deg ({})",
                worst_m.0 * 1e3,
                worst_m.1,
                worst_rad.0.to_degrees(),
                worst_rad.1
            );
            // the truth is the nominal + 0.3 mm / 0.03 deg per component: measured 2026-12-23
            // at most 1.24 mm and 0.147 deg (guards 2 mm and 0.25 deg, 1.6-1.7x)
            assert!(worst_m.0 < 2e-3, "{file} {tool}: {worst_m:?}");
            assert!(
                worst_rad.0 < 0.25f64.to_radians(),
                "{file} {tool}: {worst_rad:?}"
            );
            // Tool near the truth, and held-out consistency better than nominal.
            let tp = run.problem.model.tool_params;
            let t = Vector3::new(out.x[tp[0]], out.x[tp[1]], out.x[tp[2]]);
            let tcp_error = (t - Vector3::from(tcp)).norm();
            eprintln!(
                "{file} {tool}: TCP {:.4} mm from the truth",
                tcp_error * 1e3
            );
            // measured 2026-12-23: 0.17-0.24 mm (guard 0.4 mm, 1.65x)
            assert!(tcp_error < 0.4e-3, "{file} {tool}: TCP {t:?}");
            let set = kincal::calibrate::EvalSet {
                name: "held-out".into(),
                series: held_out
                    .iter()
                    .enumerate()
                    .map(|(i, s)| (format!("h{i}"), s.clone()))
                    .collect(),
                length: None,
                payload: None,
            };
            let mut start = nominal.params.nominals();
            for c in 0..3 {
                start[tp[c]] = tcp[c];
            }
            let before = evaluate_set(&run.problem.model, &start[..nk], &set);
            let after = evaluate_set(&run.problem.model, &out.x[..nk], &set);
            eprintln!(
                "{file} {tool}: {} iterations, held-out consistency {:.4} -> {:.4} mm",
                out.solution.iterations,
                before.consistency * 1e3,
                after.consistency * 1e3
            );
            assert!(after.consistency < before.consistency, "{file} {tool}");
            // measured 2026-12-23: 0.023-0.037 mm (guard 0.06 mm, 1.6x)
            assert!(after.consistency < 0.06e-3, "{file} {tool}: {after:?}");
        }
    }
}
