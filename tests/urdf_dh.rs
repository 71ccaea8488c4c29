//! The URDF path against the DH path (issue 23, item 3): simulated UR10e (truth: the seed
//! paper's identified DH table, TCP (2, -3, 150) mm), 3 x 21 probe poses spread 60 deg, 0.08 mm
//! pointing noise, pivot TCP start. The new-pose error (40 fresh poses, tool points against the
//! truth after the best rigid alignment, as `kincal validate`) of `robots/ur10e.urdf` with the
//! default model (`full`) must be within 1.2x of `robots/ur10e.dh.yaml` with `model: dh`.
//!
//! Measured 2026-12-23 (DH / URDF mm, ratio): seed 1 0.1494 / 0.2372 (1.588), seed 2 0.1912 /
//! 0.1853 (0.969), seed 3 0.1633 / 0.1903 (1.166), seed 4 0.1856 / 0.1882 (1.014), seed 5
//! 0.1454 / 0.1137 (0.782). The URDF with `model: dh` gives the DH path's numbers exactly, so
//! the gap is the `full` parameterisation: it identifies 20 parameters where DH identifies 18,
//! the two extra being the tilts of the parallel elbow and wrist-1 axes about the link
//! direction (`elbow_joint.pitch`, `wrist_1_joint.pitch`, which DH cannot represent and which
//! are 0 in a DH truth); fixed, every seed 1-8 is within 1.09x. The nested-model test of
//! the solve (`nested_test` in src/calibrate/solve.rs: directions of the complete model beyond
//! the chain's DH form, held unless an F-test at p = 0.01 supports them) picks exactly these
//! two and holds them here (F 0.10-1.81 against the limit 4.74 of F(2, 160)); with it, seed 1
//! 0.1628 mm (1.089x), seed 2 0.966x, seed 3 0.961x, seed 4 0.992x, seed 5 0.988x.

use crate::common::write_series_csv as write_csv;
use kincal::calibrate;
use kincal::geometry::rigid_align;
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::simulate::{Rng, Spec, generate_poses};
use nalgebra::Vector3;
use std::path::PathBuf;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn spec(points: usize, poses: usize, spread: f64, noise: f64) -> Spec {
    serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [2, -3, 150]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: {spread}\npointing_noise: {noise}\nseed: 1\n"
    ))
    .unwrap()
}

/// (DH path, URDF default path) new-pose error (mm) for one seed.
fn errors(seed: u64) -> (f64, f64) {
    let model = KinematicModel::from_dh(
        &DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap(),
    );
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let (series, _) = generate_poses(
        &spec(3, 21, 60.0, 0.08),
        &model,
        &truth,
        &mut Rng::new(seed),
    )
    .unwrap();
    let (fresh, _) = generate_poses(
        &spec(4, 10, 60.0, 0.0),
        &model,
        &truth,
        &mut Rng::new(seed + 50),
    )
    .unwrap();
    let qs: Vec<Vec<f64>> = fresh.into_iter().flatten().collect();
    let tp = model.prepare(&truth);
    let want: Vec<Vector3<f64>> = qs.iter().map(|q| tp.pose(q).position).collect();
    let robot = |name: &str| root().join("robots").join(name).display().to_string();
    let mut e = Vec::new();
    for head in [
        format!("robot: {{dh: {}}}\nmodel: dh", robot("ur10e.dh.yaml")),
        format!(
            "robot: {{urdf: {}, base: base_link, tip: tool0}}",
            robot("ur10e.urdf")
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        write_csv(&dir.path().join("data.csv"), &model.joint_names, &series);
        let cfg = format!(
            "{head}\ntool: {{init: pivot}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n"
        );
        std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
        let run = calibrate::prepare(&dir.path().join("run.yaml"), None).unwrap();
        let out = calibrate::solve(&run, |_| {}).unwrap();
        assert!(out.solution.status.is_converged(), "seed {seed}: {head}");
        // the URDF run: the two parallel-axis tilts held by the nested-model test, said so
        if head.contains("urdf") {
            let w = out
                .warnings
                .iter()
                .find(|w| w.contains("nested-model test"));
            let w = w.unwrap_or_else(|| panic!("seed {seed}: {:#?}", out.warnings));
            assert!(
                w.contains("`elbow_joint.pitch`") && w.contains("`wrist_1_joint.pitch`"),
                "{w}"
            );
        }
        let nk = run.problem.n_kin();
        let p = run.problem.model.prepare(&out.x[..nk]);
        let got: Vec<Vector3<f64>> = qs.iter().map(|q| p.pose(q).position).collect();
        e.push(rigid_align(&got, &want).unwrap().rms * 1e3);
    }
    (e[0], e[1])
}

fn within(seed: u64) {
    let (dh, urdf) = errors(seed);
    eprintln!(
        "seed {seed}: new-pose error DH {dh:.4} mm, URDF {urdf:.4} mm ({:.3}x)",
        urdf / dh
    );
    assert!(
        urdf <= 1.2 * dh,
        "seed {seed}: URDF {urdf} mm vs DH {dh} mm"
    );
}

#[test]

fn seed_1_urdf_default_path_within_1_2x_of_the_dh_path() {
    within(1);
}

#[test]
fn seed_2_urdf_default_path_within_1_2x_of_the_dh_path() {
    within(2);
}

#[test]
fn seed_3_urdf_default_path_within_1_2x_of_the_dh_path() {
    within(3);
}

#[test]
fn seed_4_urdf_default_path_within_1_2x_of_the_dh_path() {
    within(4);
}

#[test]
fn seed_5_urdf_default_path_within_1_2x_of_the_dh_path() {
    within(5);
}

/// The nested-model test keeps a tilt the data supports: truth = `robots/ur10e.urdf` (the
/// `full` model) with `elbow_joint.pitch` +1 mrad (the parallel elbow axis tilted about the
/// link direction; 0.6 mm at the tool over the upper arm, ~7x the 0.08 mm noise), the same
/// 3 x 21 probe poses. The run keeps the parallel-axis tilts estimated (no nested-model
/// warning, not `weak`) and recovers the tilt: measured 2026-12-24 1.2854 +- 0.2584 mrad.
#[test]
fn a_parallel_axis_tilt_the_data_supports_is_kept_and_recovered() {
    let src = kincal::model::urdf::load_urdf(
        &root().join("robots/ur10e.urdf"),
        Some("base_link"),
        Some("tool0"),
    )
    .unwrap();
    let model = KinematicModel::full(&src.chain);
    let pitch = model.params.index("elbow_joint.pitch").unwrap();
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    truth[pitch] = 1e-3;
    let (series, _) =
        generate_poses(&spec(3, 21, 60.0, 0.08), &model, &truth, &mut Rng::new(1)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    write_csv(&dir.path().join("data.csv"), &model.joint_names, &series);
    let cfg = format!(
        "robot: {{urdf: {}, base: base_link, tip: tool0}}\ntool: {{init: pivot}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n",
        root().join("robots/ur10e.urdf").display()
    );
    std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
    let run = calibrate::prepare(&dir.path().join("run.yaml"), None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    assert!(
        !out.warnings.iter().any(|w| w.contains("nested-model")),
        "{:#?}",
        out.warnings
    );
    let p = run.problem.params.index("elbow_joint.pitch").unwrap();
    assert!(out.free.contains(&p), "elbow_joint.pitch held");
    let (label, reason) = calibrate::status_label(&run, &out.verdicts, p, &out.x);
    eprintln!(
        "elbow_joint.pitch {:.4} mrad (truth 1), std {:.4} mrad, {label} {reason}",
        out.x[p] * 1e3,
        out.std[p] * 1e3
    );
    assert!(label != "weak", "{reason}");
    // measured 1.2854 +- 0.2584 mrad (1.1 std off the truth)
    assert!(out.std[p] < 0.35e-3, "{}", out.std[p]);
    assert!((out.x[p] - 1e-3).abs() < 2.5 * out.std[p], "{}", out.x[p]);
}

/// A parameter a `parameters:` rule names is never held by the nested-model test: with
/// `{match: elbow_joint.pitch, status: identify}` (seed 1, DH truth) it stays estimated and
/// only `wrist_1_joint.pitch` is held.
#[test]
fn a_rule_naming_a_tilt_keeps_it_out_of_the_nested_model_test() {
    let model = KinematicModel::from_dh(
        &DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml")).unwrap(),
    );
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let (series, _) =
        generate_poses(&spec(3, 21, 60.0, 0.08), &model, &truth, &mut Rng::new(1)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    write_csv(&dir.path().join("data.csv"), &model.joint_names, &series);
    let cfg = format!(
        "robot: {{urdf: {}, base: base_link, tip: tool0}}\ntool: {{init: pivot}}\nparameters:\n  - {{match: elbow_joint.pitch, status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data.csv}}\noutput: {{dir: out}}\n",
        root().join("robots/ur10e.urdf").display()
    );
    std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
    let run = calibrate::prepare(&dir.path().join("run.yaml"), None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let p = run.problem.params.index("elbow_joint.pitch").unwrap();
    assert!(out.free.contains(&p), "{:#?}", out.warnings);
    let w = out
        .warnings
        .iter()
        .find(|w| w.contains("nested-model test"));
    let w = w.unwrap_or_else(|| panic!("{:#?}", out.warnings));
    assert!(
        w.contains("`wrist_1_joint.pitch`") && !w.contains("elbow_joint"),
        "{w}"
    );
}
