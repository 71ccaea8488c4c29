//! The seed method end to end on simulated truth: identifiability verdicts, criterion forms,
//! recovery of a known truth, prediction on new poses.

use crate::common::{SKEWED7_MDH, UR10E_DH, dh};
use kincal::calibrate::{FreeProblem, probe_problem};
use kincal::geometry::rigid_align;
use kincal::identify::{self, Verdict};
use kincal::kinematics::KinematicModel;
use kincal::params::{ParamSet, Unit};
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal::solver::{LeastSquares, lm};
use nalgebra::Vector3;

const PAPER_TRUTH: &str = include_str!("../configs/sim/ur10e-paper-identified.dh.yaml");

fn spec(points: usize, poses: usize, spread_deg: f64, noise_mm: f64, seed: u64) -> Spec {
    serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [2, -3, 150]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: {spread_deg}\npointing_noise: {noise_mm}\nseed: {seed}\n"
    ))
    .unwrap()
}

fn with_tool(model: &KinematicModel, p: &mut [f64], tcp: [f64; 3]) {
    for c in 0..3 {
        p[model.tool_params[c]] = tcp[c];
    }
}

/// Parameters for a problem: the model's nominal values with a TCP start.
fn params_with(model: &KinematicModel, values: &[f64]) -> ParamSet {
    let mut ps = model.params.clone();
    for (p, v) in ps.params.iter_mut().zip(values) {
        p.value = *v;
        p.nominal = *v;
    }
    ps
}

fn verdicts(
    model: &KinematicModel,
    series: &[Vec<Vec<f64>>],
    start: &[f64],
) -> identify::Identifiability {
    let problem = probe_problem(model, params_with(model, start), series, false).unwrap();
    identify::analyse(&problem, &identify::Options::default()).unwrap()
}

fn names_where(
    model: &KinematicModel,
    id: &identify::Identifiability,
    f: impl Fn(&Verdict) -> bool,
) -> Vec<String> {
    model
        .params
        .params
        .iter()
        .zip(&id.verdicts)
        .filter(|(_, v)| f(v))
        .map(|(p, _)| p.name.clone())
        .collect()
}

#[test]
fn ur10e_dh_with_tcp_has_exactly_18_identifiable_parameters_with_and_without_noise() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let mut truth = model.params.nominals();
    with_tool(&model, &mut truth, [0.002, -0.003, 0.15]);
    let mut results = Vec::new();
    for noise in [0.0, 0.08] {
        let s = spec(3, 21, 50.0, noise, 7);
        let (series, _) = generate_poses(&s, &model, &truth, &mut Rng::new(7)).unwrap();
        let id = verdicts(&model, &series, &truth);
        assert_eq!(id.free.len(), 18, "noise {noise}: {:?}", id.verdicts);
        results.push(id.verdicts.clone());
        let un = names_where(&model, &id, |v| matches!(v, Verdict::Unidentifiable(_)));
        assert!(
            un.contains(&"shoulder_pan_joint.theta".into())
                && un.contains(&"shoulder_pan_joint.d".into()),
            "{un:?}"
        );
        let scale: Vec<_> = names_where(
            &model,
            &id,
            |v| matches!(v, Verdict::Unidentifiable(r) if r.starts_with("scale gauge")),
        );
        assert_eq!(
            scale,
            vec!["shoulder_lift_joint.a".to_string()],
            "the longest nominal length holds the scale"
        );
        let ds = ["shoulder_lift_joint.d", "elbow_joint.d", "wrist_1_joint.d"];
        assert_eq!(
            un.iter().filter(|n| ds.contains(&n.as_str())).count(),
            2,
            "{un:?}"
        );
        let last = [
            "wrist_3_joint.theta",
            "wrist_3_joint.d",
            "wrist_3_joint.a",
            "wrist_3_joint.alpha",
            "tool.x",
            "tool.y",
            "tool.z",
        ];
        assert_eq!(
            un.iter().filter(|n| last.contains(&n.as_str())).count(),
            4,
            "{un:?}"
        );
        assert_eq!(un.len(), 9);
    }
    assert_eq!(
        results[0], results[1],
        "the verdict must not depend on the noise"
    );
}

#[test]
fn centroid_and_pairwise_criteria_give_the_same_cost_and_the_same_lm_steps() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let truth_dh = dh(PAPER_TRUTH);
    let truth_model = KinematicModel::from_dh(&truth_dh);
    let mut truth = truth_model.params.nominals();
    with_tool(&model, &mut truth, [0.002, -0.003, 0.15]);
    let (series, _) = generate_poses(
        &spec(3, 21, 50.0, 0.08, 3),
        &model,
        &truth,
        &mut Rng::new(3),
    )
    .unwrap();
    let mut start = model.params.nominals();
    with_tool(&model, &mut start, [0.0, 0.0, 0.15]);
    let mut sols = Vec::new();
    let mut costs = Vec::new();
    for pairwise in [false, true] {
        let problem =
            probe_problem(&model, params_with(&model, &start), &series, pairwise).unwrap();
        let id = identify::analyse(&problem, &identify::Options::default()).unwrap();
        let fp = FreeProblem {
            problem: &problem,
            free: &id.free,
            base: start.clone(),
        };
        let z0: Vec<f64> = id.free.iter().map(|&i| start[i]).collect();
        let mut r = vec![0.0; fp.n_residuals()];
        fp.residuals(&z0, &mut r).unwrap();
        costs.push(fp.cost(&r));
        let s = lm::Settings {
            max_iterations: 3,
            delta: 0.0,
            ..Default::default()
        };
        sols.push(lm::solve(&fp, &z0, &s, |_| {}));
    }
    // Direct eq. 8 from the points.
    let prep = model.prepare(&start);
    let mut direct = 0.0;
    for s in &series {
        let pts: Vec<Vector3<f64>> = s.iter().map(|q| prep.pose(q).position).collect();
        for a in 0..pts.len() {
            for b in a + 1..pts.len() {
                direct += (pts[a] - pts[b]).norm_squared();
            }
        }
    }
    assert!(
        ((costs[0] - direct) / direct).abs() < 1e-9 && ((costs[1] - direct) / direct).abs() < 1e-9,
        "{costs:?} vs {direct}"
    );
    let (c, p) = (&sols[0], &sols[1]);
    assert_eq!(c.history.len(), p.history.len());
    // 3 iterations reach the optimum; a 4th would compare J values equal to roundoff, where
    // acceptance is decided by the last bit.
    for (a, b) in c.history.iter().zip(&p.history) {
        assert!(
            ((a.cost - b.cost) / a.cost).abs() < 1e-9 && a.accepted == b.accepted,
            "{a:?} vs {b:?}"
        );
    }
    for (a, b) in c.x.iter().zip(&p.x) {
        assert!((a - b).abs() <= 1e-9 * (1.0 + a.abs()), "{a} vs {b}");
    }
}

/// Prediction RMS (m) of `est` against `truth` on new random poses, after the best rigid
/// alignment of the predicted points onto the true ones.
fn prediction_rms(model: &KinematicModel, est: &[f64], truth: &[f64], rng: &mut Rng) -> f64 {
    let (pe, pt) = (model.prepare(est), model.prepare(truth));
    let mut a = Vec::new();
    let mut b = Vec::new();
    for _ in 0..60 {
        let q: Vec<f64> = (0..model.dof()).map(|_| rng.range(-1.5, 1.5)).collect();
        a.push(pe.pose(&q).position);
        b.push(pt.pose(&q).position);
    }
    rigid_align(&a, &b).unwrap().rms
}

fn recover_noise_free(model: &KinematicModel, seed: u64) {
    let mut rng = Rng::new(seed);
    let mut nominal = model.params.nominals();
    with_tool(model, &mut nominal, [0.002, -0.003, 0.15]);
    let s = spec(4, 15, 50.0, 0.0, seed);
    // The verdict depends on the poses only: find the free set on the nominal robot's data.
    let (probe, _) = generate_poses(&s, model, &nominal, &mut rng).unwrap();
    let id = verdicts(model, &probe, &nominal);
    // Truth: the identifiable parameters perturbed (1 mm, 0.1 deg), the rest nominal.
    let mut truth = nominal.clone();
    for &i in &id.free {
        let d = match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        };
        truth[i] += d * rng.normal();
    }
    let (series, _) = generate_poses(&s, model, &truth, &mut rng).unwrap();
    let problem = probe_problem(model, params_with(model, &nominal), &series, false).unwrap();
    let id2 = identify::analyse(&problem, &identify::Options::default()).unwrap();
    assert_eq!(id2.free, id.free);
    let fp = FreeProblem {
        problem: &problem,
        free: &id.free,
        base: nominal.clone(),
    };
    let z0: Vec<f64> = id.free.iter().map(|&i| nominal[i]).collect();
    let zt: Vec<f64> = id.free.iter().map(|&i| truth[i]).collect();
    let mut rt = vec![0.0; fp.n_residuals()];
    fp.residuals(&zt, &mut rt).unwrap();
    eprintln!("J at truth {:e}", fp.cost(&rt));
    let st = lm::Settings {
        delta: 0.0,
        x_tol: 1e-16,
        max_iterations: 200,
        ..Default::default()
    };
    let sol = lm::solve(&fp, &z0, &st, |_| {});
    assert!(sol.status.is_converged(), "{:?}", sol.status);
    let x = fp.expand(&sol.x);
    let (_, _, cond) = kincal::calibrate::uncertainty(&problem, &id.free, &sol);
    eprintln!(
        "free {} iterations {} status {:?} J {:e} cond {cond:e}",
        id.free.len(),
        sol.iterations,
        sol.status,
        sol.final_cost
    );
    for &i in &id.free {
        assert!(
            (x[i] - truth[i]).abs() < 1e-9,
            "{}: {} vs truth {}",
            model.params.params[i].name,
            x[i],
            truth[i]
        );
    }
    let rms = prediction_rms(model, &x, &truth, &mut rng);
    assert!(rms < 1e-9, "prediction RMS {rms} m on new poses");
}

#[test]
fn noise_free_ur10e_truth_is_recovered_to_1e9() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    for seed in [1, 2, 3] {
        recover_noise_free(&model, seed);
    }
}

#[test]
fn noise_free_skewed_7_joint_truth_is_recovered_to_1e9() {
    let model = KinematicModel::from_dh(&dh(SKEWED7_MDH));
    for seed in [4, 5] {
        recover_noise_free(&model, seed);
    }
    let full = KinematicModel::full(&dh(SKEWED7_MDH).to_chain());
    recover_noise_free(&full, 6);
}

#[test]
fn paper_like_noise_lowers_j_tenfold_and_predicts_new_poses_5x_better() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let truth_model = KinematicModel::from_dh(&dh(PAPER_TRUTH));
    for seed in [11, 12, 13] {
        let mut rng = Rng::new(seed);
        let mut truth = truth_model.params.nominals();
        with_tool(&model, &mut truth, [0.002, -0.003, 0.15]);
        let (series, _) =
            generate_poses(&spec(3, 21, 60.0, 0.08, seed), &model, &truth, &mut rng).unwrap();
        // Nominal robot with the pivot TCP as the start (what a user has before calibrating).
        let mut start = model.params.nominals();
        let flange: Vec<Vec<_>> = {
            let mut p0 = start.clone();
            with_tool(&model, &mut p0, [0.0; 3]);
            let prep = model.prepare(&p0);
            series
                .iter()
                .map(|s| {
                    s.iter()
                        .map(|q| {
                            let p = prep.pose(q);
                            (p.rotation, p.position)
                        })
                        .collect()
                })
                .collect()
        };
        let tcp = kincal::pivot::pivot_calibration(&flange).unwrap().tcp;
        with_tool(&model, &mut start, [tcp.x, tcp.y, tcp.z]);
        let problem = probe_problem(&model, params_with(&model, &start), &series, false).unwrap();
        let id = identify::analyse(&problem, &identify::Options::default()).unwrap();
        let fp = FreeProblem {
            problem: &problem,
            free: &id.free,
            base: start.clone(),
        };
        let z0: Vec<f64> = id.free.iter().map(|&i| start[i]).collect();
        let sol = lm::solve(&fp, &z0, &lm::Settings::default(), |_| {});
        assert!(sol.status.is_converged(), "{:?}", sol.status);
        assert!(
            sol.initial_cost > 10.0 * sol.final_cost,
            "J {} -> {}",
            sol.initial_cost,
            sol.final_cost
        );
        let x = fp.expand(&sol.x);
        // New poses near the calibration poses (same workspace, same orientation spread).
        let (fresh, _) = generate_poses(
            &spec(3, 10, 60.0, 0.0, seed + 100),
            &model,
            &truth,
            &mut rng,
        )
        .unwrap();
        let qs: Vec<&Vec<f64>> = fresh.iter().flatten().collect();
        let rms = |p: &[f64]| {
            let (pe, pt) = (model.prepare(p), model.prepare(&truth));
            let a: Vec<_> = qs.iter().map(|q| pe.pose(q).position).collect();
            let b: Vec<_> = qs.iter().map(|q| pt.pose(q).position).collect();
            rigid_align(&a, &b).unwrap().rms
        };
        let (before, after) = (rms(&start), rms(&x));
        eprintln!(
            "seed {seed}: J {:.3} -> {:.3} mm^2, prediction RMS {:.4} -> {:.4} mm",
            sol.initial_cost * 1e6,
            sol.final_cost * 1e6,
            before * 1e3,
            after * 1e3
        );
        assert!(after * 5.0 < before, "prediction {before} -> {after}");
    }
}
