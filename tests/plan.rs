//! `kincal plan`: D-optimal probe orientations, predicted stds checked against simulated
//! calibrations, the information matrix against finite differences, refusals.

use kincal::calibrate::{FreeProblem, probe_problem};
use kincal::geometry::rigid_align;
use kincal::ik::{self, Target};
use kincal::kinematics::KinematicModel;
use kincal::params::Unit;
use kincal::plan::{self, Plan, PlanFile};
use kincal::simulate::Rng;
use kincal::solver::lm;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

const UR10E_PLAN: &str = include_str!("../configs/plan-ur10e.yaml");

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("configs")
}

/// The shipped UR10e plan with `edit` applied to its text.
fn plan_text(text: &str) -> Result<Plan, String> {
    let f = PlanFile::parse(text, &configs().join("test-plan.yaml")).map_err(|e| e.to_string())?;
    plan::run(&f).map_err(|e| e.to_string())
}

fn with_seed(seed: u64, ppp: usize) -> String {
    UR10E_PLAN
        .replace("seed: 1", &format!("seed: {seed}"))
        .replace("poses_per_point: 12", &format!("poses_per_point: {ppp}"))
}

#[test]
fn planned_orientations_predict_smaller_stds_and_new_pose_rms_than_random_ones() {
    for seed in [1, 2, 3] {
        let p = plan_text(&with_seed(seed, 12)).unwrap();
        assert_eq!(p.series.iter().map(Vec::len).collect::<Vec<_>>(), [12; 3]);
        assert_eq!(
            p.random_series.iter().map(Vec::len).collect::<Vec<_>>(),
            [12; 3]
        );
        assert!(
            p.planned.log_det > p.random.log_det,
            "seed {seed}: {} vs {}",
            p.planned.log_det,
            p.random.log_det
        );
        assert!(p.planned.observability > p.random.observability);
        let ratio = p.planned.new_pose_rms / p.random.new_pose_rms;
        eprintln!(
            "seed {seed}: predicted new-pose RMS planned {:.4} mm, random {:.4} mm (ratio {ratio:.3})",
            p.planned.new_pose_rms * 1e3,
            p.random.new_pose_rms * 1e3
        );
        assert!(ratio < 0.9, "seed {seed}: ratio {ratio}");
        // Most parameters are better determined (D-optimality trades a few).
        let better = p
            .free
            .iter()
            .filter(|&&i| p.planned.std[i] < p.random.std[i])
            .count();
        assert!(
            better * 4 >= p.free.len() * 3,
            "{better} of {}",
            p.free.len()
        );
    }
}

#[test]
fn information_matrix_matches_finite_differences() {
    let p = plan_text(&with_seed(4, 6)).unwrap();
    let m = plan::information(&p.model, &p.nominal, &p.series, &p.free);
    // Finite-difference tool-point Jacobians, centred per point.
    let h = 1e-6;
    let n = p.free.len();
    let mut fd = nalgebra::DMatrix::zeros(n, n);
    for s in &p.series {
        let jac: Vec<nalgebra::DMatrix<f64>> = s
            .iter()
            .map(|q| {
                nalgebra::DMatrix::from_fn(3, n, |r, c| {
                    let mut a = p.nominal.clone();
                    let mut b = p.nominal.clone();
                    a[p.free[c]] += h;
                    b[p.free[c]] -= h;
                    let pa = p.model.prepare(&a).pose(q).position;
                    let pb = p.model.prepare(&b).pose(q).position;
                    (pa[r] - pb[r]) / (2.0 * h)
                })
            })
            .collect();
        let mean = jac
            .iter()
            .fold(nalgebra::DMatrix::zeros(3, n), |a, b| a + b)
            / jac.len() as f64;
        for j in &jac {
            let d = j - &mean;
            fd += d.tr_mul(&d);
        }
    }
    for a in 0..n {
        for b in 0..n {
            let tol = 1e-6 * (m[(a, a)] * m[(b, b)]).sqrt();
            assert!(
                (m[(a, b)] - fd[(a, b)]).abs() < tol,
                "M[{a},{b}] {} vs fd {}",
                m[(a, b)],
                fd[(a, b)]
            );
        }
    }
}

/// Simulate the planned (or random) experiment on a true robot: at every planned pose the true
/// robot puts the tool at the fixed point (plus pointing noise) in the planned orientation.
fn simulate(
    p: &Plan,
    series: &[Vec<Vec<f64>>],
    truth: &[f64],
    rng: &mut Rng,
) -> Vec<Vec<Vec<f64>>> {
    let nominal = p.model.prepare(&p.nominal);
    let tp = p.model.prepare(truth);
    series
        .iter()
        .zip(&p.points)
        .map(|(s, pt)| {
            s.iter()
                .map(|q| {
                    let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * p.noise;
                    let t = Target {
                        position: pt + noise,
                        rotation: nominal.pose(q).rotation,
                        axis_only: false,
                    };
                    ik::solve(&tp, &p.model.limits, &t, q).unwrap()
                })
                .collect()
        })
        .collect()
}

/// The parameters `calibrate` estimates on the planned poses: the identifiable ones less the
/// ones the plan predicts weak (held).
fn kept(p: &Plan) -> Vec<usize> {
    p.free
        .iter()
        .copied()
        .filter(|&i| !p.planned.weak.iter().any(|w| w.index == i))
        .collect()
}

/// Calibrate the plan's estimated parameters from the nominal start.
fn calibrate(p: &Plan, data: &[Vec<Vec<f64>>]) -> Vec<f64> {
    calibrate_free(p, data, &kept(p))
}

fn calibrate_free(p: &Plan, data: &[Vec<Vec<f64>>], free: &[usize]) -> Vec<f64> {
    let problem = probe_problem(
        &p.model,
        plan::params_with(&p.model, &p.nominal),
        data,
        false,
    )
    .unwrap();
    let fp = FreeProblem {
        problem: &problem,
        free,
        base: p.nominal.clone(),
    };
    let z0: Vec<f64> = free.iter().map(|&i| p.nominal[i]).collect();
    let st = lm::Settings {
        delta: 0.0,
        x_tol: 1e-14,
        max_iterations: 100,
        ..Default::default()
    };
    let sol = lm::solve(&fp, &z0, &st, |_| {});
    assert!(sol.status.is_converged(), "{:?}", sol.status);
    fp.expand(&sol.x)
}

fn truth_of(p: &Plan, rng: &mut Rng) -> Vec<f64> {
    let mut truth = p.nominal.clone();
    for &i in &p.free {
        truth[i] += match p.model.params.params[i].unit {
            Unit::Metre => 0.5e-3,
            _ => 0.05f64.to_radians(),
        } * rng.normal();
    }
    truth
}

/// Scatter / predicted std per estimated parameter over `draws` simulated calibrations of the
/// planned experiment (existing poses included) on a hidden truth.
fn scatter_ratios(p: &Plan, draws: usize, seed: u64) -> Vec<(usize, f64)> {
    let mut rng = Rng::new(seed);
    let truth = truth_of(p, &mut rng);
    let all: Vec<Vec<Vec<f64>>> = p
        .existing
        .iter()
        .zip(&p.series)
        .map(|(e, s)| e.iter().chain(s).cloned().collect())
        .collect();
    let est: Vec<Vec<f64>> = (0..draws)
        .map(|_| calibrate(p, &simulate(p, &all, &truth, &mut rng)))
        .collect();
    kept(p)
        .into_iter()
        .map(|i| {
            let mean = est.iter().map(|x| x[i]).sum::<f64>() / draws as f64;
            let var = est.iter().map(|x| (x[i] - mean).powi(2)).sum::<f64>() / (draws - 1) as f64;
            (i, var.sqrt() / p.planned.std[i])
        })
        .collect()
}

/// With 200 draws the sampling error of a std is 1/sqrt(2 * 199) = 5 %: the 25 % band is five
/// standard errors wide.
fn assert_scatter_matches(p: &Plan, seed: u64) {
    let ratios = scatter_ratios(p, 200, seed);
    for (i, r) in &ratios {
        eprintln!(
            "{}: scatter / predicted = {r:.3}",
            p.model.params.params[*i].name
        );
    }
    for (i, r) in &ratios {
        assert!(
            (0.75..=1.25).contains(r),
            "{}: scatter / predicted std {r}",
            p.model.params.params[*i].name
        );
    }
    let mean = ratios.iter().map(|r| r.1).sum::<f64>() / ratios.len() as f64;
    assert!((0.9..=1.1).contains(&mean), "mean ratio {mean}");
}

#[test]
fn predicted_stds_match_the_scatter_of_simulated_calibrations() {
    let p = plan_text(&with_seed(1, 12)).unwrap();
    assert!(p.planned.weak.is_empty(), "{:?}", p.planned.weak);
    assert_scatter_matches(&p, 99);
}

/// RMS (m) of the estimate's tool points against the truth's on new random poses, after the
/// best rigid alignment.
fn new_pose_rms(model: &KinematicModel, est: &[f64], truth: &[f64], rng: &mut Rng) -> f64 {
    let (pe, pt) = (model.prepare(est), model.prepare(truth));
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..60 {
        let q: Vec<f64> = (0..model.dof()).map(|_| rng.range(-2.8, 2.8)).collect();
        a.push(pe.pose(&q).position);
        b.push(pt.pose(&q).position);
    }
    rigid_align(&a, &b).unwrap().rms
}

#[test]
fn calibrating_from_planned_poses_predicts_new_poses_better_than_random_orientations() {
    let mut ratios = Vec::new();
    for seed in [1, 2, 3, 4, 5] {
        let p = plan_text(&with_seed(seed, 12)).unwrap();
        let mut rng = Rng::new(100 + seed);
        let truth = truth_of(&p, &mut rng);
        let (mut sp, mut sr) = (0.0, 0.0);
        for _ in 0..5 {
            let ep = calibrate(&p, &simulate(&p, &p.series, &truth, &mut rng));
            let er = calibrate(&p, &simulate(&p, &p.random_series, &truth, &mut rng));
            let mut r2 = Rng::new(7);
            sp += new_pose_rms(&p.model, &ep, &truth, &mut r2).powi(2);
            let mut r2 = Rng::new(7);
            sr += new_pose_rms(&p.model, &er, &truth, &mut r2).powi(2);
        }
        let ratio = (sp / sr).sqrt();
        eprintln!("seed {seed}: actual new-pose RMS planned / random = {ratio:.3}");
        ratios.push(ratio);
    }
    ratios.sort_by(f64::total_cmp);
    assert!(ratios[2] <= 0.7, "median ratio {}", ratios[2]);
}

#[test]
fn every_planned_pose_is_within_the_limits_and_above_the_keep_out_plane_and_loads_as_csv() {
    let text = with_seed(2, 8).replace("z_min: -50", "z_min: 20");
    let p = plan_text(&text).unwrap();
    for q in p.series.iter().flatten() {
        for (v, (lo, hi)) in q.iter().zip(&p.model.limits) {
            assert!(lo.is_none_or(|lo| *v >= lo) && hi.is_none_or(|hi| *v <= hi));
        }
        // Every joint origin that moves (the first is fixed to the base) and the flange.
        for o in plan::joint_origins(&p.model, q).iter().skip(1) {
            assert!(o.z > 0.020, "joint origin at z {} m", o.z);
        }
    }
    // Every planned pose reaches its point on the nominal model.
    for (s, pt) in p.series.iter().zip(&p.points) {
        let prep = p.model.prepare(&p.nominal);
        for q in s {
            assert!((prep.pose(q).position - pt).norm() < 1e-9);
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("poses.csv");
    std::fs::write(&path, plan::poses_csv(&p)).unwrap();
    let data = kincal::data::csv::load_csv(
        &path,
        &p.model.joint_names,
        &p.model.limits,
        &Default::default(),
    )
    .unwrap();
    let flat: Vec<Vec<f64>> = p.series.iter().flatten().cloned().collect();
    assert_eq!(data.q, flat);
    assert!(plan::std_svg(&p).unwrap().contains("<svg"));
    let md = plan::plan_md(&p);
    assert!(md.contains("predicted new-pose RMS") && md.contains("wrist_1_joint.theta"));
}

#[test]
fn impossible_requests_are_refused_with_clear_errors() {
    let cases = [
        (
            UR10E_PLAN.replace("[700, -200, 0]", "[5000, 0, 0]"),
            vec!["points[0]", "not reachable"],
        ),
        (
            UR10E_PLAN.replace("cone: 45", "cone: 0"),
            vec!["approach.cone", "empty"],
        ),
        (
            // Tool axis pointing up at points on the table: the flange would be below the plane.
            UR10E_PLAN.replace("axis: [0, 0, -1], cone: 45", "axis: [0, 0, 1], cone: 10"),
            vec!["points[0]", "keep_out.z_min"],
        ),
        (
            UR10E_PLAN.replace("poses_per_point: 12", "poses_per_point: 12\nposes: 3"),
            vec!["poses"],
        ),
        (
            UR10E_PLAN.replace("noise: 0.08", "noise: -1"),
            vec!["noise"],
        ),
        (
            UR10E_PLAN.replace("poses_per_point: 12", "poses_per_point: 1"),
            vec!["poses_per_point"],
        ),
    ];
    for (text, needles) in cases {
        let err = plan_text(&text).unwrap_err();
        assert!(err.contains("test-plan.yaml"), "{err}");
        for n in needles {
            assert!(err.contains(n), "`{n}` missing in: {err}");
        }
    }
}

/// Write `series` as a CSV in the project's format with the given series labels.
fn write_series(p: &Plan, series: &[Vec<Vec<f64>>], labels: &[&str], path: &Path) {
    let mut s = format!("series,{}\n", p.model.joint_names.join(","));
    for (k, list) in series.iter().enumerate() {
        for q in list {
            s.push_str(labels[k]);
            for v in q {
                s.push_str(&format!(",{v}"));
            }
            s.push('\n');
        }
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn existing_poses_are_kept_and_the_plan_says_which_to_add() {
    let first = plan_text(&with_seed(1, 6)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("have.csv");
    std::fs::write(&path, plan::poses_csv(&first)).unwrap();
    let text = format!("{}existing: {}\n", with_seed(2, 4), path.display());
    let p = plan_text(&text).unwrap();
    assert_eq!(p.existing, first.series);
    assert_eq!(p.series.iter().map(Vec::len).collect::<Vec<_>>(), [4; 3]);
    // poses.csv holds only the added poses; plan.md/json list them apart from the existing.
    let csv = plan::poses_csv(&p);
    assert_eq!(csv.lines().count(), 1 + 12);
    for q in first.series.iter().flatten() {
        assert!(!p.series.iter().flatten().any(|x| x == q));
    }
    let md = plan::plan_md(&p);
    assert!(md.contains("add these 12"), "{md}");
    assert!(md.contains("existing only"));
    let json = plan::plan_json(&p);
    assert_eq!(json["added_poses"].as_array().unwrap().len(), 12);
    assert_eq!(json["existing_per_point"], serde_json::json!([6, 6, 6]));
    // The additions improve on the existing poses alone, and on random additions.
    let e = p.existing_design.as_ref().unwrap();
    assert!(p.planned.log_det > e.log_det);
    assert!(p.planned.log_det > p.random.log_det);
    assert!(p.planned.new_pose_rms < e.new_pose_rms);
    for &i in &p.free {
        assert!(p.planned.std[i] <= e.std[i] * (1.0 + 1e-9), "{i}");
    }
    // Series named otherwise are matched to the points in order; a wrong count is refused.
    write_series(&first, &first.series, &["a", "b", "c"], &path);
    let q = plan_text(&text).unwrap();
    assert_eq!(q.existing, first.series);
    write_series(&first, &first.series[..2], &["a", "b"], &path);
    let err = plan_text(&text).unwrap_err();
    assert!(
        err.contains("test-plan.yaml") && err.contains("existing") && err.contains("have.csv"),
        "{err}"
    );
    // Poses of other fixed points (the shipped example's data) are refused, not mixed in.
    std::fs::copy(configs().join("data/ur10e-probe.csv"), &path).unwrap();
    let err = plan_text(&text).unwrap_err();
    assert!(
        err.contains("test-plan.yaml")
            && err.contains("existing")
            && err.contains("from points[0]"),
        "{err}"
    );
}

#[test]
fn predicted_stds_match_the_scatter_with_unequal_series_from_existing_poses() {
    // Existing poses at the first point only: 14, 6 and 6 poses per point, so the
    // criterion's per-series weighting (sqrt(m) residuals) matters.
    let first = plan_text(&with_seed(3, 8)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("have.csv");
    write_series(&first, &first.series[..1], &["p0"], &path);
    let text = format!("{}existing: {}\n", with_seed(4, 6), path.display());
    let p = plan_text(&text).unwrap();
    assert_eq!(
        p.existing.iter().map(Vec::len).collect::<Vec<_>>(),
        [8, 0, 0]
    );
    assert_scatter_matches(&p, 5);
}

/// Simulate the plan `text` on a hidden truth and run `kincal calibrate` (pivot TCP start,
/// `identify` rule) on the data: the plan and the run's outcome.
fn calibrate_run(
    text: &str,
    seed: u64,
) -> (Plan, kincal::calibrate::Run, kincal::calibrate::Outcome) {
    let p = plan_text(text).unwrap();
    let mut rng = Rng::new(seed);
    let truth = truth_of(&p, &mut rng);
    let data = simulate(&p, &p.series, &truth, &mut rng);
    let dir = tempfile::tempdir().unwrap();
    write_series(&p, &data, &["p0", "p1", "p2"], &dir.path().join("data.csv"));
    let robot = configs().join("../robots/ur10e.dh.yaml");
    let cfg = format!(
        "robot: {{dh: {}}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\n",
        robot.display()
    );
    let path = dir.path().join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    let run = kincal::calibrate::prepare(&path, Some(&dir.path().join("out"))).unwrap();
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    (p, run, out)
}

#[test]
fn calibrate_on_the_planned_experiment_estimates_the_planned_set_with_the_predicted_stds() {
    // A TCP off the last joint axis (on it, `wrist_2_joint.theta/.a` and `.d/.alpha` are
    // equivalent pairs: the plan reports one of each unidentifiable, calibrate, starting from
    // a pivot TCP a hair off the axis, holds one of each as weak: the same tool points).
    let text = with_seed(1, 12).replace("xyz: [0, 0, 150]", "xyz: [30, -20, 150]");
    let (p, run, out) = calibrate_run(&text, 17);
    // Same identifiable set (gauges and scale held the same way), the same weak ones held.
    assert_eq!(run.ident.free, p.free);
    assert_eq!(out.free, kept(&p));
    // Its own uncertainty (noise estimated from the residuals: ~8 % sampling error) agrees.
    for &i in &kept(&p) {
        let r = out.std[i] / p.planned.std[i];
        eprintln!(
            "{}: calibrate std / planned = {r:.3}",
            p.model.params.params[i].name
        );
        assert!(
            (0.75..=1.25).contains(&r),
            "{}: {r}",
            p.model.params.params[i].name
        );
    }
}

#[test]
fn weak_parameters_are_predicted_as_calibrate_finds_them() {
    // Few poses, much noise: the plan predicts which parameters calibrate will hold.
    let text = with_seed(1, 8)
        .replace("noise: 0.08", "noise: 1.5")
        .replace("xyz: [0, 0, 150]", "xyz: [30, -20, 150]");
    let names = |p: &Plan, w: &[kincal::weak::WeakParam]| -> Vec<String> {
        let mut v: Vec<String> = w
            .iter()
            .map(|w| p.model.params.params[w.index].name.clone())
            .collect();
        v.sort();
        v
    };
    let (p, _, out) = calibrate_run(&text, 3);
    let planned = names(&p, &p.planned.weak);
    eprintln!(
        "plan weak {planned:?}, calibrate weak {:?}",
        names(&p, &out.weak)
    );
    assert!(!planned.is_empty());
    assert_eq!(planned, names(&p, &out.weak));
    assert_eq!(out.free, kept(&p));
    let md = plan::plan_md(&p);
    assert!(md.contains("calibrate would hold it"), "{md}");
}

fn truth_vector(model: &KinematicModel, file: &Path) -> Vec<f64> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    let by_name: std::collections::HashMap<String, f64> = v["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_string(),
                p["truth"].as_f64().unwrap(),
            )
        })
        .collect();
    model
        .params
        .params
        .iter()
        .map(|p| by_name[&p.name])
        .collect()
}

#[test]
fn check_on_the_shipped_example_says_how_many_more_orientations_and_calibrate_agrees() {
    let config = configs().join("ur10e-fixed-point.yaml");
    let run = kincal::calibrate::prepare(&config, None).unwrap();
    let trial = kincal::calibrate::solve(&run, |_| {}).unwrap();
    let r = plan::check(&run, &trial, None, Some(0.8e-3)).unwrap();
    let model = &run.problem.model;
    let names = |w: &[kincal::weak::WeakParam]| -> Vec<String> {
        let mut v: Vec<String> = w
            .iter()
            .map(|w| model.params.params[w.index].name.clone())
            .collect();
        v.sort();
        v
    };
    // The same weak parameters as calibrate, its stds, the simulated noise (0.08 mm).
    assert_eq!(names(&r.design.weak), names(&trial.weak));
    assert!((r.noise / 0.08e-3 - 1.0).abs() < 0.15, "noise {}", r.noise);
    for &i in &trial.free {
        let q = r.design.std[i] / trial.std[i];
        assert!(
            (0.8..=1.25).contains(&q),
            "{}: {q}",
            model.params.params[i].name
        );
    }
    assert!(r.design.observability > 0.0 && r.design.new_pose_rms.is_finite());
    let text = plan::check_text(&r);
    eprintln!("{text}");
    assert!(r.extension.before.1 > 0.8e-3 && r.extension.reached);
    let more: usize = r.added.iter().map(Vec::len).sum();
    assert!(
        more > 0 && text.contains(&format!("{more} more orientations")),
        "{text}"
    );
    // Do it: the true robot at the added orientations, then calibrate again: nothing weak.
    let truth = truth_vector(model, &configs().join("data/ur10e-probe.truth.json"));
    let (tp, est) = (
        model.prepare(&truth),
        model.prepare(&trial.x[..model.n_params()]),
    );
    let mut rng = Rng::new(5);
    let mut csv = std::fs::read_to_string(configs().join("data/ur10e-probe.csv")).unwrap();
    for ((label, data), added) in r.series.iter().zip(&r.data).zip(&r.added) {
        let pts: Vec<Vector3<f64>> = data.iter().map(|q| tp.pose(q).position).collect();
        let point = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        for q in added {
            let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.08e-3;
            let t = Target {
                position: point + noise,
                rotation: est.pose(q).rotation,
                axis_only: false,
            };
            let qt = ik::solve(&tp, &model.limits, &t, q).unwrap();
            csv.push_str(label);
            for v in qt {
                csv.push_str(&format!(",{v}"));
            }
            csv.push('\n');
        }
    }
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("data.csv"), csv).unwrap();
    let robot = configs().join("../robots/ur10e.dh.yaml");
    let cfg = std::fs::read_to_string(&config)
        .unwrap()
        .replace("../robots/ur10e.dh.yaml", &robot.display().to_string())
        .replace("data/ur10e-probe.csv", "data.csv");
    std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
    let run2 =
        kincal::calibrate::prepare(&dir.path().join("run.yaml"), Some(&dir.path().join("out")))
            .unwrap();
    let out2 = kincal::calibrate::solve(&run2, |_| {}).unwrap();
    assert!(out2.weak.is_empty(), "{:?}", names(&out2.weak));
    assert_eq!(out2.free, run2.ident.free);
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn check_on_the_mukca_data_reports_the_observability_of_its_probe_series() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mukca");
    let dir = tempfile::tempdir().unwrap();
    let cfg = format!(
        "robot: {{urdf: {d}/urdf/panda.urdf, base: panda_link0, tip: ball_link}}\nmodel: full\ntool: {{xyz: [0, 0, 0]}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - name: front\n    type: probe-point\n    series:\n      - {{name: hole_0, file: {d}/panda_1/front/hole_0.csv}}\n      - {{name: hole_1, file: {d}/panda_1/front/hole_1.csv}}\n",
        d = data.display()
    );
    let path = dir.path().join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    let run = kincal::calibrate::prepare(&path, Some(&dir.path().join("out"))).unwrap();
    let trial = kincal::calibrate::solve(&run, |_| {}).unwrap();
    let r = plan::check(&run, &trial, None, None).unwrap();
    eprintln!("{}", plan::check_text(&r));
    let model = &run.problem.model;
    let mut a: Vec<usize> = r.design.weak.iter().map(|w| w.index).collect();
    let mut b: Vec<usize> = trial.weak.iter().map(|w| w.index).collect();
    a.sort();
    b.sort();
    assert_eq!(a, b, "weak: plan vs calibrate");
    // calibrate's own stds (the MAP posterior at the noise of a fit without the priors): the
    // same as the check's for every parameter, and never wider than a prior.
    let mut ratios: Vec<f64> = Vec::new();
    for &i in &trial.free {
        let prior = run.problem.params.params[i]
            .prior
            .map_or(f64::INFINITY, |p| p.1);
        assert!(
            r.design.std[i] <= prior * (1.0 + 1e-9),
            "{}",
            model.params.params[i].name
        );
        ratios.push(r.design.std[i] / trial.std[i]);
    }
    ratios.sort_by(f64::total_cmp);
    eprintln!("check std / calibrate std: {ratios:?}");
    assert!(
        ratios.iter().all(|r| (0.98..=1.02).contains(r)),
        "{ratios:?}"
    );
    assert_eq!(r.series.len(), 2);
    assert!(r.noise > 0.0 && r.noise < 1e-3, "noise {}", r.noise);
}

#[test]
fn check_with_a_plan_takes_its_cone_and_keep_out_plane() {
    let config = configs().join("ur10e-fixed-point.yaml");
    let run = kincal::calibrate::prepare(&config, None).unwrap();
    let trial = kincal::calibrate::solve(&run, |_| {}).unwrap();
    let model = &run.problem.model;
    let est = model.prepare(&trial.x[..model.n_params()]);
    // The data's mean tool axis as the plan's approach axis.
    let (_, data) = {
        let r = plan::check(&run, &trial, None, None).unwrap();
        (r.series, r.data)
    };
    let axis: Vector3<f64> = data
        .iter()
        .flatten()
        .map(|q| est.pose(q).rotation * Vector3::z())
        .sum::<Vector3<f64>>()
        .normalize();
    let dir = tempfile::tempdir().unwrap();
    let text = UR10E_PLAN
        .replace(
            "../robots/ur10e.dh.yaml",
            &configs()
                .join("../robots/ur10e.dh.yaml")
                .display()
                .to_string(),
        )
        .replace(
            "axis: [0, 0, -1], cone: 45",
            &format!("axis: [{}, {}, {}], cone: 30", axis.x, axis.y, axis.z),
        )
        .replace("z_min: -50", "z_min: 100");
    let path = dir.path().join("plan.yaml");
    std::fs::write(&path, text).unwrap();
    let pf = PlanFile::load(&path).unwrap();
    let r = plan::check(&run, &trial, Some(&pf), Some(0.8e-3)).unwrap();
    assert!(r.extension.reached, "{}", plan::check_text(&r));
    for q in r.added.iter().flatten() {
        let t = est.pose(q).rotation * Vector3::z();
        assert!(t.dot(&axis) >= 30f64.to_radians().cos() - 1e-6);
        for (v, (lo, hi)) in q.iter().zip(&model.limits) {
            assert!(lo.is_none_or(|lo| *v >= lo) && hi.is_none_or(|hi| *v <= hi));
        }
        for o in plan::joint_origins(model, q).iter().skip(1) {
            assert!(o.z > 0.100, "joint origin at z {} m", o.z);
        }
    }
    // A plan whose cone cannot reach the data's points is a clear error naming the series.
    let bad = PlanFile::parse(UR10E_PLAN, &configs().join("plan-ur10e.yaml")).unwrap();
    let err = (plan::check(&run, &trial, Some(&bad), None).unwrap_err()).to_string();
    assert!(
        err.contains("series `p") && err.contains("not reachable"),
        "{err}"
    );
}

// ---- Plans a robot can execute (issue 23) ----

/// Bound on the largest joint step between consecutive poses of one point (deg) with the
/// default 4 IK branches per point (a reconfiguration between two branches' pose groups):
/// measured 252 (DH without limits), 273 (continuous URDF), 214 (iiwa14); before, 616.
const STEP_BOUND_DEG: f64 = 300.0;

/// Band of the predicted new-pose RMS with the TCP 5 mm off / the plan's: measured
/// 0.990-1.010 on the shipped example (seed 1).
const TCP_RATIO_BAND: (f64, f64) = (0.97, 1.03);

/// The same with `ik_branches: 1` (DH table without limits, seeds 1-3): measured 136, 88,
/// 100 deg.
const ONE_BRANCH_STEP_BOUND_DEG: f64 = 150.0;

/// Run the binary; (exit code, stdout, stderr).
fn kincal(args: &[&str]) -> (i32, String, String) {
    crate::common::kincal_run(args, None, &[]).coded()
}

/// The shipped UR10e plan on another robot line (and model), in a temp dir with `files`.
fn plan_dir(robot: &str, model: &str, files: &[(&str, String)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for (name, text) in files {
        std::fs::write(dir.path().join(name), text).unwrap();
    }
    let text = UR10E_PLAN
        .replace("robot: {dh: ../robots/ur10e.dh.yaml}", robot)
        .replace("model: dh", model);
    std::fs::write(dir.path().join("plan.yaml"), text).unwrap();
    dir
}

/// The UR10e DH table with no `lower`/`upper` (as most tables in papers and datasheets).
fn ur10e_dh_without_limits() -> String {
    let t = std::fs::read_to_string(configs().join("../robots/ur10e.dh.yaml")).unwrap();
    let out: String = t
        .lines()
        .map(|l| match l.find("lower:") {
            Some(i) => format!("{}}}\n", l[..i].trim_end().trim_end_matches(',')),
            None => format!("{l}\n"),
        })
        .collect();
    assert!(!out.contains("lower"), "{out}");
    out
}

/// The UR10e URDF with every revolute joint `continuous` (no limits).
fn ur10e_urdf_continuous() -> String {
    let t = std::fs::read_to_string(configs().join("../robots/ur10e.urdf")).unwrap();
    let out = t.replace("type=\"revolute\"", "type=\"continuous\"");
    assert_eq!(out.matches("type=\"continuous\"").count(), 6);
    out
}

/// `kincal plan` in `dir`: the plan.json and the poses read back from poses.csv.
fn run_plan(dir: &Path) -> (serde_json::Value, Vec<(String, Vec<f64>)>, String) {
    let out = dir.join("out");
    let (code, stdout, stderr) = kincal(&[
        "plan",
        dir.join("plan.yaml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    let poses = std::fs::read_to_string(out.join("poses.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let mut it = l.split(',');
            let s = it.next().unwrap().to_string();
            (s, it.map(|v| v.parse::<f64>().unwrap()).collect())
        })
        .collect();
    (json, poses, stdout)
}

/// Every written joint value (poses.csv and plan.json) within [lo, hi] rad per joint.
fn assert_within(json: &serde_json::Value, poses: &[(String, Vec<f64>)], range: &[(f64, f64)]) {
    assert_eq!(poses.len(), 36);
    let added = json["added_poses"].as_array().unwrap();
    assert_eq!(added.len(), poses.len());
    for ((_, q), a) in poses.iter().zip(added) {
        let qa: Vec<f64> = a["q"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(&qa, q);
        for (v, (lo, hi)) in q.iter().zip(range) {
            assert!(*v >= *lo && *v <= *hi, "{v} outside [{lo}, {hi}]");
        }
    }
}

/// The largest step of plan.json, checked against the poses written (deg).
fn largest_step_deg(json: &serde_json::Value, poses: &[(String, Vec<f64>)]) -> f64 {
    let mut worst = 0.0f64;
    for w in poses.windows(2) {
        if w[0].0 == w[1].0 {
            for (a, b) in w[0].1.iter().zip(&w[1].1) {
                worst = worst.max((a - b).abs());
            }
        }
    }
    let st = &json["largest_step"];
    assert!(
        (st["rad"].as_f64().unwrap() - worst).abs() < 1e-12,
        "{st} vs {worst}"
    );
    assert!((st["deg"].as_f64().unwrap() - worst.to_degrees()).abs() < 1e-9);
    st["deg"].as_f64().unwrap()
}

fn ratio(json: &serde_json::Value) -> f64 {
    json["planned"]["new_pose_rms_mm"].as_f64().unwrap()
        / json["random"]["new_pose_rms_mm"].as_f64().unwrap()
}

#[test]
fn plan_on_a_dh_table_without_limits_writes_every_joint_within_zero_plus_minus_pi() {
    // Before: 37 rad on wrist 1, 21 rad on the shoulder lift (2.6 rad outside the range).
    let dir = plan_dir(
        "robot: {dh: nolim.dh.yaml}",
        "model: dh",
        &[("nolim.dh.yaml", ur10e_dh_without_limits())],
    );
    let (json, poses, stdout) = run_plan(dir.path());
    let pi = std::f64::consts::PI;
    assert_within(&json, &poses, &[(-pi, pi); 6]);
    for r in json["joint_ranges"].as_array().unwrap() {
        assert_eq!(r["lower"], -180.0);
        assert_eq!(r["upper"], 180.0);
        assert!(r["source"].as_str().unwrap().starts_with("default"), "{r}");
    }
    let md = std::fs::read_to_string(dir.path().join("out/plan.md")).unwrap();
    assert!(
        md.contains("default: nominal zero +- 180 deg (the model gives no limits): shoulder_pan_joint [-180.0, 180.0] deg"),
        "{md}"
    );
    assert!(stdout.contains("joint ranges, default: nominal zero +- 180 deg"));
    assert!(stdout.contains("largest joint step between consecutive poses of one point"));
    let step = largest_step_deg(&json, &poses);
    eprintln!(
        "largest step {step:.1} deg, planned / random {:.3}",
        ratio(&json)
    );
    assert!(step < STEP_BOUND_DEG, "{step}");
    assert!(ratio(&json) < 0.9, "{}", ratio(&json));
}

#[test]
fn plan_on_a_urdf_with_continuous_joints_writes_every_joint_within_zero_plus_minus_pi() {
    // Before: values up to 155 rad (24 turns).
    let dir = plan_dir(
        "robot: {urdf: cont.urdf, tip: flange}",
        "model: full",
        &[("cont.urdf", ur10e_urdf_continuous())],
    );
    let (json, poses, _) = run_plan(dir.path());
    let pi = std::f64::consts::PI;
    assert_within(&json, &poses, &[(-pi, pi); 6]);
    assert!(
        json["joint_ranges"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["source"].as_str().unwrap().starts_with("default"))
    );
    let step = largest_step_deg(&json, &poses);
    eprintln!(
        "largest step {step:.1} deg, planned / random {:.3}",
        ratio(&json)
    );
    assert!(step < STEP_BOUND_DEG, "{step}");
    assert!(ratio(&json) < 0.9, "{}", ratio(&json));
}

#[test]
fn plan_on_a_urdf_with_limits_honours_them() {
    // The 7-joint iiwa14 (limits +-170 / +-120 deg ...).
    let urdf = configs().join("../robots/iiwa14.urdf");
    let text = format!(
        "robot: {{urdf: {}}}\nmodel: full\nunits: {{length: mm, angle: deg}}\ntool: {{xyz: [0, 0, 150]}}\npoints: [[600, -200, 200], [600, 200, 200], [500, 0, 300]]\nposes_per_point: 12\napproach: {{axis: [0, 0, -1], cone: 45}}\nnoise: 0.08\nkeep_out: {{z_min: -50}}\nseed: 1\n",
        urdf.display()
    );
    let p = plan_text(&text).unwrap();
    let limits: Vec<(f64, f64)> = p
        .model
        .limits
        .iter()
        .map(|(lo, hi)| (lo.unwrap(), hi.unwrap()))
        .collect();
    assert!(limits.iter().all(|(lo, hi)| hi - lo < 6.2));
    for q in p.series.iter().chain(&p.random_series).flatten() {
        for (v, (lo, hi)) in q.iter().zip(&limits) {
            assert!(v >= lo && v <= hi, "{v} outside [{lo}, {hi}]");
        }
    }
    assert!(
        p.ranges
            .iter()
            .all(|r| r.source == plan::RangeSource::Limits)
    );
    let step = p.largest_step.unwrap().size.to_degrees();
    let r = p.planned.new_pose_rms / p.random.new_pose_rms;
    eprintln!("iiwa14: largest step {step:.1} deg, planned / random {r:.3}");
    assert!(step < STEP_BOUND_DEG, "{step}");
    assert!(r < 0.9, "{r}");
}

#[test]
fn joint_range_overrides_the_default_and_narrows_the_limits() {
    let text = with_seed(1, 8).replace(
        "robot: {dh: ../robots/ur10e.dh.yaml}",
        "robot: {dh: nolim.dh.yaml}",
    ) + "joint_range: {all: [-200, 160], wrist_3_joint: [-90, 90]}\n";
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("nolim.dh.yaml"), ur10e_dh_without_limits()).unwrap();
    let f = PlanFile::parse(&text, &dir.path().join("plan.yaml")).unwrap();
    let p = plan::run(&f).unwrap();
    let (lo, hi) = ((-200f64).to_radians(), 160f64.to_radians());
    let w3 = 90f64.to_radians();
    for q in p.series.iter().flatten() {
        for (j, v) in q.iter().enumerate() {
            let (a, b) = if j == 5 { (-w3, w3) } else { (lo, hi) };
            assert!(*v >= a && *v <= b, "joint {j}: {v}");
        }
    }
    assert!(
        p.ranges
            .iter()
            .all(|r| r.source == plan::RangeSource::Config)
    );
    assert!(plan::plan_md(&p).contains("joint_range: shoulder_pan_joint [-200.0, 160.0] deg"));
    // With the limits of the shipped table (+-360 deg): narrowed to the intersection.
    let text = with_seed(1, 8) + "joint_range: {all: [-400, 170]}\n";
    let p = plan_text(&text).unwrap();
    for r in &p.ranges {
        assert_eq!(r.source, plan::RangeSource::ConfigWithinLimits);
        assert!((r.lower + 2.0 * std::f64::consts::PI).abs() < 1e-12);
        assert!((r.upper - 170f64.to_radians()).abs() < 1e-12);
    }
}

#[test]
fn bad_joint_ranges_are_refused_by_key() {
    let cases = [
        (
            "joint_range: {wrist_9_joint: [-90, 90]}",
            vec![
                "joint_range.wrist_9_joint",
                "no joint of that name",
                "wrist_3_joint",
            ],
        ),
        (
            "joint_range: {elbow_joint: [90, -90]}",
            vec![
                "joint_range.elbow_joint",
                "lower 90 deg must be below upper -90 deg",
            ],
        ),
        (
            "joint_range: {elbow_joint: [.nan, 90]}",
            vec!["joint_range.elbow_joint", "finite"],
        ),
        (
            "joint_range: {all: [-.inf, 90]}",
            vec!["joint_range.all", "finite"],
        ),
        (
            "joint_range: {all: [-1e9, 1e9]}",
            vec!["joint_range.all", "not a joint range"],
        ),
        (
            "joint_range: {elbow_joint: [400, 500]}",
            vec![
                "joint_range.elbow_joint",
                "does not overlap the limits of `elbow_joint` [-360, 360] deg",
            ],
        ),
        ("joint_range: {}", vec!["joint_range", "empty"]),
    ];
    for (line, needles) in cases {
        let err = plan_text(&format!("{UR10E_PLAN}{line}\n")).unwrap_err();
        assert!(err.contains("test-plan.yaml"), "{err}");
        for n in needles {
            assert!(err.contains(n), "`{n}` missing in: {err}");
        }
    }
}

#[test]
fn plan_settings_that_cannot_be_meant_are_refused_by_key_with_exit_1() {
    let cases = [
        // Before: predicted `inf`, `null` in plan.json, exit 0.
        (
            "noise: 0.08",
            "noise: 1e6",
            vec!["noise:", "must be in [0.000001, 100] mm", "got 1000000"],
        ),
        // Before: "plan std plot: no finite values".
        (
            "noise: 0.08",
            "noise: 1e-300",
            vec!["noise:", "must be in [0.000001, 100] mm"],
        ),
        ("noise: 0.08", "noise: .nan", vec!["noise:", "got NaN"]),
        ("noise: 0.08", "noise: .inf", vec!["noise:", "got inf"]),
        (
            "seed: 1",
            "seed: 1\nweak_tolerance: .nan",
            vec!["weak_tolerance:", "got NaN"],
        ),
        (
            "seed: 1",
            "seed: 1\nweak_tolerance: 1e300",
            vec!["weak_tolerance:", "[0.000001, 1000] mm"],
        ),
        (
            "xyz: [0, 0, 150]",
            "xyz: [0, .nan, 150]",
            vec!["tool.xyz", "finite"],
        ),
        (
            "xyz: [0, 0, 150]",
            "xyz: [0, 0, 1e12]",
            vec!["tool.xyz", "not a TCP"],
        ),
        (
            "z_min: -50",
            "z_min: .inf",
            vec!["keep_out.z_min", "finite"],
        ),
        ("cone: 45", "cone: .nan", vec!["approach.cone"]),
        (
            "[500, 0, 100]",
            "[500, .nan, 100]",
            vec!["points[2]", "finite"],
        ),
        (
            "axis: [0, 0, -1]",
            "axis: [0, .inf, -1]",
            vec!["approach.axis", "finite"],
        ),
    ];
    for (from, to, needles) in cases {
        let dir = tempfile::tempdir().unwrap();
        let text = UR10E_PLAN
            .replace(
                "../robots/ur10e.dh.yaml",
                &configs()
                    .join("../robots/ur10e.dh.yaml")
                    .display()
                    .to_string(),
            )
            .replace(from, to);
        assert!(text.contains(to));
        let spec = dir.path().join("bad-plan.yaml");
        std::fs::write(&spec, text).unwrap();
        let out = dir.path().join("out");
        let (code, _, stderr) = kincal(&[
            "plan",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 1, "{to}: {stderr}");
        assert!(stderr.contains("bad-plan.yaml"), "{stderr}");
        for n in needles {
            assert!(stderr.contains(n), "{to}: `{n}` missing in: {stderr}");
        }
        assert!(!out.exists(), "{to}: wrote {}", out.display());
    }
}

#[test]
fn plan_then_simulate_its_poses_then_calibrate_is_one_loop() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(
        configs().join("../robots/ur10e.dh.yaml"),
        d.join("ur10e.dh.yaml"),
    )
    .unwrap();
    std::fs::write(
        d.join("plan.yaml"),
        UR10E_PLAN.replace("../robots/ur10e.dh.yaml", "ur10e.dh.yaml"),
    )
    .unwrap();
    let p = |x: &str| d.join(x).display().to_string();
    let (code, _, err) = kincal(&["--quiet", "plan", &p("plan.yaml"), "--out", &p("plan")]);
    assert_eq!(code, 0, "{err}");
    // The true robot differs from the nominal one, its TCP from the plan's guess [0, 0, 150].
    std::fs::write(
        d.join("sim.yaml"),
        "robot: {dh: ur10e.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\ntruth: {length: 0.5, angle: 0.05}\ntool: [2, -3, 150]\nposes: plan/poses.csv\npointing_noise: 0.08\nseed: 7\n",
    )
    .unwrap();
    let (code, out, err) = kincal(&["simulate", &p("sim.yaml"), "--out", &p("sim")]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("simulated 3 points x 12 poses (36 rows)"),
        "{out}"
    );
    // Recorded joints: the planned ones moved by what the true robot needs (measured 0.012 rad).
    let read = |f: &str| -> Vec<(String, Vec<f64>)> {
        std::fs::read_to_string(d.join(f))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let mut it = l.split(',');
                let s = it.next().unwrap().to_string();
                (s, it.map(|v| v.parse::<f64>().unwrap()).collect())
            })
            .collect()
    };
    let (planned, recorded) = (read("plan/poses.csv"), read("sim/data/probe.csv"));
    assert_eq!(planned.len(), recorded.len());
    let mut moved = 0.0f64;
    for (a, b) in planned.iter().zip(&recorded) {
        assert_eq!(a.0, b.0);
        for (x, y) in a.1.iter().zip(&b.1) {
            moved = moved.max((x - y).abs());
        }
    }
    eprintln!("largest joint change planned -> recorded {moved:.4} rad");
    assert!(moved > 1e-4 && moved < 0.02, "{moved}");
    let (code, _, err) = kincal(&["--quiet", "calibrate", &p("sim/config.yaml")]);
    assert_eq!(code, 0, "{err}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("sim/out/report.json")).unwrap())
            .unwrap();
    assert_eq!(rep["status"], "converged");
    let plan_points = [[0.7, -0.2, 0.0], [0.7, 0.2, 0.0], [0.5, 0.0, 0.1]];
    for (s, pt) in rep["series"].as_array().unwrap().iter().zip(plan_points) {
        let (before, after) = (
            s["rms_before"].as_f64().unwrap(),
            s["rms_after"].as_f64().unwrap(),
        );
        eprintln!(
            "{}: {:.4} -> {:.4} mm",
            s["series"],
            before * 1e3,
            after * 1e3
        );
        // Measured 1.68-2.22 mm -> 0.104-0.119 mm (noise 0.08 mm per axis: 0.14 mm in 3-D).
        assert!(before > 1.2e-3 && after < 0.15e-3, "{s}");
        let mean: Vec<f64> = s["mean_after"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let off = (0..3)
            .map(|c| (mean[c] - pt[c]).powi(2))
            .sum::<f64>()
            .sqrt();
        // The true robot's mean tool point at the planned joints (measured up to 2.6 mm off).
        assert!(off < 4e-3, "{s}: {off}");
    }
}

#[test]
fn simulate_with_plan_poses_refuses_the_keys_it_does_not_use_and_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(
        configs().join("../robots/ur10e.dh.yaml"),
        d.join("ur10e.dh.yaml"),
    )
    .unwrap();
    std::fs::write(d.join("one.csv"), "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\np0,0,-1,1,0,1,0\np1,0,-1,1,0,1,0\np1,0.1,-1,1,0,1,0\n").unwrap();
    let base = "robot: {dh: ur10e.dh.yaml}\nunits: {length: mm, angle: deg}\ntool: [0, 0, 150]\n";
    for (extra, needles) in [
        (
            "poses: one.csv\nposes_per_point: 12\n",
            vec!["poses_per_point", "not used with `poses: one.csv`"],
        ),
        (
            "poses: one.csv\npoints: 3\n",
            vec!["points", "not used with `poses"],
        ),
        (
            "poses: one.csv\n",
            vec!["series `p0` has 1 pose", "at least 2"],
        ),
        ("poses: missing.csv\n", vec!["poses:", "missing.csv"]),
        (
            "points: 3\norientation_spread: 30\n",
            vec!["poses_per_point: missing"],
        ),
    ] {
        std::fs::write(d.join("sim.yaml"), format!("{base}{extra}")).unwrap();
        let out = d.join("out");
        let (code, _, err) = kincal(&[
            "simulate",
            d.join("sim.yaml").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 1, "{extra}: {err}");
        for n in needles {
            assert!(err.contains(n), "{extra}: `{n}` missing in {err}");
        }
        assert!(!out.exists());
    }
}

#[test]
fn one_ik_branch_per_point_keeps_every_step_below_150_deg() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("nolim.dh.yaml"), ur10e_dh_without_limits()).unwrap();
    let mut steps = Vec::new();
    for seed in [1, 2, 3] {
        let text = with_seed(seed, 12).replace(
            "robot: {dh: ../robots/ur10e.dh.yaml}",
            "robot: {dh: nolim.dh.yaml}",
        ) + "ik_branches: 1\n";
        let f = PlanFile::parse(&text, &dir.path().join("plan.yaml")).unwrap();
        let p = plan::run(&f).unwrap();
        let st = p.largest_step.unwrap();
        // The reported step is the largest over consecutive poses of each point.
        let mut worst = 0.0f64;
        for s in &p.series {
            for w in s.windows(2) {
                for (a, b) in w[0].iter().zip(&w[1]) {
                    worst = worst.max((a - b).abs());
                }
            }
        }
        assert_eq!(st.size, worst);
        steps.push(st.size.to_degrees());
        for q in p.series.iter().flatten() {
            assert!(q.iter().all(|v| v.abs() <= std::f64::consts::PI));
        }
    }
    eprintln!("largest steps with one IK branch: {steps:?} deg");
    assert!(
        steps.iter().all(|s| *s < ONE_BRANCH_STEP_BOUND_DEG),
        "{steps:?}"
    );
    let err = plan_text(&format!("{UR10E_PLAN}ik_branches: 0\n")).unwrap_err();
    assert!(err.contains("ik_branches: must be 1..=8, got 0"), "{err}");
}

#[test]
fn predictions_are_made_on_exactly_the_poses_written_and_each_was_checked_by_fk() {
    let p = plan_text(&with_seed(2, 12)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("poses.csv");
    std::fs::write(&path, plan::poses_csv(&p)).unwrap();
    let data = kincal::data::csv::load_csv(
        &path,
        &p.model.joint_names,
        &p.model.limits,
        &Default::default(),
    )
    .unwrap();
    let written: Vec<Vec<Vec<f64>>> = p
        .series
        .iter()
        .scan(0, |start, s| {
            let rows = (*start..*start + s.len())
                .map(|r| data.q[r].to_vec())
                .collect();
            *start += s.len();
            Some(rows)
        })
        .collect();
    assert_eq!(written, p.series);
    let again = plan::evaluate_design(
        &p.model,
        &p.nominal,
        &written,
        &p.free,
        p.noise,
        p.tolerance,
        &[],
        &plan::default_priors(&p.model),
    );
    assert_eq!(again.log_det, p.planned.log_det);
    for &i in &p.free {
        assert_eq!(again.std[i].to_bits(), p.planned.std[i].to_bits(), "{i}");
    }
    // Every written pose passes the forward-kinematics check; a pose off by 1e-6 rad does not.
    let prep = p.model.prepare(&p.nominal);
    let json = plan::plan_json(&p);
    assert_eq!(json["fk_check"]["refused"], 0);
    assert_eq!(json["fk_check"]["tolerance_m"], 1e-9);
    for (q, pt) in p
        .series
        .iter()
        .zip(&p.points)
        .flat_map(|(s, pt)| s.iter().map(move |q| (q, pt)))
    {
        let t = Target {
            position: *pt,
            rotation: prep.pose(q).rotation,
            axis_only: false,
        };
        assert!(plan::fk_reaches(&prep, q, &t));
        let mut off = q.clone();
        off[1] += 1e-6;
        assert!(!plan::fk_reaches(&prep, &off, &t));
        let (miss, _) = ik::miss(&prep, &off, &t);
        assert!(miss > 1e-7, "{miss}");
    }
}

#[test]
fn the_plan_says_how_its_prediction_depends_on_the_tcp_guess() {
    let p = plan_text(&with_seed(1, 12)).unwrap();
    assert_eq!(p.tcp.shift, 0.005);
    let labels: Vec<&str> = p.tcp.ratios.iter().map(|r| r.0).collect();
    assert_eq!(labels, ["+x", "-x", "+y", "-y", "+z", "-z"]);
    let rs: Vec<f64> = p.tcp.ratios.iter().map(|r| r.1).collect();
    eprintln!(
        "TCP sensitivity (5 mm): {rs:?}, unsolved {}",
        p.tcp.unsolved
    );
    assert!(
        rs.iter()
            .all(|r| (TCP_RATIO_BAND.0..=TCP_RATIO_BAND.1).contains(r)),
        "{rs:?}"
    );
    assert_eq!(p.tcp.unsolved, 0);
    let json = plan::plan_json(&p);
    assert_eq!(json["tcp_sensitivity"]["shift_mm"], 5.0);
    assert!(json["tcp_sensitivity"]["worst"]["ratio"].as_f64().is_some());
    assert!(plan::plan_md(&p).contains("TCP guess: with the TCP 5 mm off along each flange axis"));
    assert!(plan::summary_text(&p).contains("TCP guess:"));
}
