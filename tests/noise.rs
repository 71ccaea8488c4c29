//! Measurements of different precision (`noise:` per measurement, issue "priors"): weighted
//! by their noise, the noise of the others estimated and reported; equal noises change
//! nothing. Simulated with a hidden truth (UR10e, the seed paper's identified table).

use crate::common::write_series_csv as write_csv;
use kincal::calibrate::{self, Outcome, Run};
use kincal::geometry::rigid_align;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::simulate::{Rng, Spec, generate_poses};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn spec(poses: usize, noise_mm: f64, seed: u64) -> Spec {
    serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: {poses}\norientation_spread: 40\npointing_noise: {noise_mm}\nseed: {seed}\n"
    ))
    .unwrap()
}

struct Sim {
    model: KinematicModel,
    truth: Vec<f64>,
    names: Vec<String>,
}

fn sim() -> Sim {
    let model = KinematicModel::from_dh(
        &DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap(),
    );
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let names = model.joint_names.clone();
    Sim {
        model,
        truth,
        names,
    }
}

/// Probe series at per-coordinate pointing noise `noise_mm`.
fn series(s: &Sim, poses: usize, noise_mm: f64, seed: u64) -> Vec<Vec<Vec<f64>>> {
    let mut rng = Rng::new(seed);
    generate_poses(&spec(poses, noise_mm, seed), &s.model, &s.truth, &mut rng)
        .unwrap()
        .0
}

/// A run with two probe-point measurements `fine` and `coarse` (per-coordinate noise 0.01 mm
/// and 1 mm) and the given `noise:` keys (mm, RMS 3D).
fn write_run(dir: &Path, s: &Sim, fine: Option<f64>, coarse: Option<f64>, extra: &str) -> PathBuf {
    write_run_sized(dir, s, (15, 60), fine, coarse, extra)
}

/// [`write_run`] with `poses` per series of each measurement.
fn write_run_sized(
    dir: &Path,
    s: &Sim,
    poses: (usize, usize),
    fine: Option<f64>,
    coarse: Option<f64>,
    extra: &str,
) -> PathBuf {
    write_csv(
        &dir.join("fine.csv"),
        &s.names,
        &series(s, poses.0, 0.01, 11),
    );
    write_csv(
        &dir.join("coarse.csv"),
        &s.names,
        &series(s, poses.1, 1.0, 12),
    );
    let key = |n: Option<f64>| n.map(|v| format!(", noise: {v}")).unwrap_or_default();
    let cfg = format!(
        "robot: {{dh: {}}}\nunits: {{length: mm, angle: deg}}\ntool: {{xyz: [0, 0, 140]}}\n{extra}measurements:\n  - {{name: fine, type: probe-point, file: fine.csv{}}}\n  - {{name: coarse, type: probe-point, file: coarse.csv{}}}\noutput: {{dir: out}}\n",
        root().join("robots/ur10e.dh.yaml").display(),
        key(fine),
        key(coarse)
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

/// RMS (after the best rigid alignment) of the calibrated tool points against the truth at
/// new poses.
fn new_pose_rms(s: &Sim, run: &Run, out: &Outcome) -> f64 {
    let qs: Vec<Vec<f64>> = series(s, 10, 0.0, 99).into_iter().flatten().collect();
    let nk = run.problem.n_kin();
    let cal = run.problem.model.prepare(&out.x[..nk]);
    let tru = s.model.prepare(&s.truth);
    let a: Vec<Vector3<f64>> = qs.iter().map(|q| cal.pose(q).position).collect();
    let b: Vec<Vector3<f64>> = qs.iter().map(|q| tru.pose(q).position).collect();
    rigid_align(&a, &b).unwrap().rms
}

const SQRT3: f64 = 1.732_050_807_568_877_2;

#[test]
fn measurements_are_weighted_by_their_noise_and_the_others_estimated() {
    let s = sim();
    let dir = tempfile::tempdir().unwrap();
    // Alike (no noise given): the 1 mm data drowns the 0.01 mm data.
    let (run_a, out_a) = solve(&write_run(dir.path(), &s, None, None, ""));
    assert!(out_a.noise.is_empty());
    let alike = new_pose_rms(&s, &run_a, &out_a);
    // Both given (RMS 3D = sqrt(3) x per-coordinate).
    let (run_b, out_b) = solve(&write_run(
        dir.path(),
        &s,
        Some(0.01 * SQRT3),
        Some(SQRT3),
        "",
    ));
    let given = new_pose_rms(&s, &run_b, &out_b);
    assert!(
        out_b.noise.iter().all(|n| n.source == "given"),
        "{:?}",
        out_b.noise
    );
    // Only the fine one given: the coarse noise is estimated from the residuals.
    let (run_c, out_c) = solve(&write_run(dir.path(), &s, Some(0.01 * SQRT3), None, ""));
    let estimated = new_pose_rms(&s, &run_c, &out_c);
    let coarse = out_c
        .noise
        .iter()
        .find(|n| n.measurement == "coarse")
        .unwrap();
    assert_eq!(coarse.source, "estimated");
    let ratio = coarse.noise / (SQRT3 * 1e-3);
    eprintln!(
        "new-pose RMS: alike {:.4} mm, given {:.4} mm, one estimated {:.4} mm; estimated coarse noise {:.4} mm (true {:.4})",
        alike * 1e3,
        given * 1e3,
        estimated * 1e3,
        coarse.noise * 1e3,
        SQRT3
    );
    assert!(
        (0.8..1.25).contains(&ratio),
        "estimated noise ratio {ratio}"
    );
    assert!(given < 0.3 * alike, "given {given} vs alike {alike}");
    assert!(
        estimated < 0.3 * alike,
        "estimated {estimated} vs alike {alike}"
    );
    assert!((estimated - given).abs() < 0.2 * given + 1e-6);
    // The report says so.
    let report = kincal::report::build(&run_c, &out_c);
    assert_eq!(report.noise.len(), 2);
    let md = kincal::report::markdown(&report);
    assert!(md.contains("weighted by their noise"), "{md}");
}

/// With series of equal size, equal noises weigh every residual alike: the estimate is the
/// unweighted one. (With series of different sizes it is not: the paper's criterion weighs a
/// series of `n` poses by `n`, the likelihood every pose alike.)
#[test]
fn equal_noises_give_the_unweighted_estimate() {
    let s = sim();
    let dir = tempfile::tempdir().unwrap();
    let (_, plain) = solve(&write_run_sized(dir.path(), &s, (30, 30), None, None, ""));
    let (_, equal) = solve(&write_run_sized(
        dir.path(),
        &s,
        (30, 30),
        Some(0.3),
        Some(0.3),
        "",
    ));
    for (i, (a, b)) in plain.x.iter().zip(&equal.x).enumerate() {
        assert!((a - b).abs() < 1e-9, "param {i}: {a} vs {b}");
    }
    // The reported criterion is the data criterion, unweighted.
    let rel =
        (plain.solution.final_cost - equal.solution.final_cost).abs() / plain.solution.final_cost;
    assert!(rel < 1e-6, "{rel}");
}

#[test]
fn a_bad_noise_is_refused_naming_the_key() {
    let s = sim();
    let dir = tempfile::tempdir().unwrap();
    for (v, want) in [
        ("-1", "measurements[0].noise"),
        ("abc", "measurements[0].noise"),
    ] {
        let cfg = write_run(dir.path(), &s, None, None, "");
        let text = std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("file: fine.csv}", &format!("file: fine.csv, noise: {v}}}"));
        std::fs::write(&cfg, text).unwrap();
        let err = calibrate::prepare(&cfg, None)
            .err()
            .expect("refused")
            .to_string();
        assert!(
            err.contains(want) && err.contains("positive length"),
            "{err}"
        );
    }
    let cfg = write_run(
        dir.path(),
        &s,
        Some(0.1),
        None,
        "solver: {loss: cauchy, loss_scale: 1}\n",
    );
    let err = calibrate::prepare(&cfg, None)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("solver.loss"), "{err}");
}

/// `prior_scale: auto` (type-II maximum likelihood): on a 7-joint arm whose joint origins are
/// off by draws of the tolerance model scaled by `k`, the evidence picks a scale near `k`.
#[test]
fn the_evidence_picks_the_scale_of_the_true_errors() {
    use kincal::params::Unit;
    let path = root().join("robots/iiwa14.urdf");
    let src = kincal::model::urdf::load_urdf(&path, Some("base_link"), Some("flange")).unwrap();
    let nominal = KinematicModel::full(&src.chain);
    let mut picked = Vec::new();
    for (k_true, seed) in [(0.2, 31u64), (1.0, 32)] {
        let mut truth = nominal.params.nominals();
        let mut rng = Rng::new(seed);
        for (i, p) in nominal.params.params.iter().enumerate() {
            if p.name.starts_with("tool.") || p.name.starts_with("base.") {
                continue;
            }
            truth[i] += k_true
                * match p.unit {
                    Unit::Metre => calibrate::PRIOR_LENGTH,
                    _ => calibrate::PRIOR_ANGLE,
                }
                * rng.normal();
        }
        for (c, v) in [0.01, -0.01, 0.15].into_iter().enumerate() {
            truth[nominal.tool_params[c]] = v;
        }
        let mut wide = nominal.clone();
        wide.limits.iter_mut().for_each(|l| *l = (None, None));
        let sp: Spec = serde_yaml::from_str(&format!(
            "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [10, -10, 150]\npoints: 4\nposes_per_point: 20\norientation_spread: 50\npointing_noise: 0.02\nseed: {seed}\n"
        ))
        .unwrap();
        let series = generate_poses(&sp, &wide, &truth, &mut rng).unwrap().0;
        let dir = tempfile::tempdir().unwrap();
        write_csv(&dir.path().join("data.csv"), &nominal.joint_names, &series);
        let cfg = dir.path().join("run.yaml");
        std::fs::write(
            &cfg,
            format!(
                "robot: {{urdf: {}, base: base_link, tip: flange}}\nmodel: full\ntool: {{xyz: [0.01, -0.01, 0.15]}}\nidentifiability: {{prior_scale: auto}}\njoint_limits: warn\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n",
                path.display()
            ),
        )
        .unwrap();
        let (run, out) = solve(&cfg);
        let k = out.prior_scale.expect("a scale is chosen");
        assert_eq!(kincal::report::build(&run, &out).prior_scale, Some(k));
        eprintln!("true scale {k_true}: evidence picks {k:.3}");
        assert!(
            k > k_true / 2.5 && k < k_true * 2.5,
            "true {k_true}, picked {k}"
        );
        picked.push(k);
    }
    assert!(picked[0] < picked[1], "{picked:?}");
}

/// With priors the reported std is the MAP posterior's: never wider than the prior, however
/// little the data says (a 7-joint arm, `full` model with the default tolerance prior, few
/// poses at two points).
#[test]
fn a_posterior_std_never_exceeds_its_prior() {
    let path = root().join("robots/iiwa14.urdf");
    let src = kincal::model::urdf::load_urdf(&path, Some("base_link"), Some("flange")).unwrap();
    let nominal = KinematicModel::full(&src.chain);
    let mut truth = nominal.params.nominals();
    for (c, v) in [0.01, -0.01, 0.15].into_iter().enumerate() {
        truth[nominal.tool_params[c]] = v;
    }
    let mut wide = nominal.clone();
    wide.limits.iter_mut().for_each(|l| *l = (None, None));
    let sp: Spec = serde_yaml::from_str(
        "robot: {}\nunits: {length: mm, angle: deg}\ntool: [10, -10, 150]\npoints: 2\nposes_per_point: 8\norientation_spread: 30\npointing_noise: 0.3\nseed: 5\n",
    )
    .unwrap();
    let series = generate_poses(&sp, &wide, &truth, &mut Rng::new(5))
        .unwrap()
        .0;
    let dir = tempfile::tempdir().unwrap();
    write_csv(&dir.path().join("data.csv"), &nominal.joint_names, &series);
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{urdf: {}, base: base_link, tip: flange}}\nmodel: full\ntool: {{xyz: [0.01, -0.01, 0.15]}}\nidentifiability: {{weak: estimate}}\njoint_limits: warn\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n",
            path.display()
        ),
    )
    .unwrap();
    let (run, out) = solve(&cfg);
    assert!(out.priors > 0);
    let mut checked = 0;
    for &i in &out.free {
        let p = &run.problem.params.params[i];
        if let Some((_, sigma)) = p.prior {
            assert!(
                out.std[i] <= sigma * (1.0 + 1e-9),
                "{}: posterior std {} > prior {}",
                p.name,
                out.std[i],
                sigma
            );
            checked += 1;
        }
    }
    assert!(checked > 10, "{checked}");
}
