//! The `elastostatic` measurement: joint compliances under a payload (q_eff = q + C tau(q))
//! identified alongside the kinematic parameters, from laser-tracker data and from
//! probe-point data; the hook's Jacobian against finite differences; config errors.

use crate::common::UR10E_DH;
use crate::common::elastic::{
    COMPLIANCE, NOISE, PAYLOADS, base_in_tracker, model, nominal_with_tcp, payload_load, torques,
    write_tracker_data,
};
use kincal::calibrate::{self, Run};
use kincal::identify::Verdict;
use kincal::kinematics::KinematicModel;
use kincal::params::Unit;
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal_elastostatic::{Load, gravity_torques};
use kincal_plugin_sdk::JointType;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Tracker poses, each measured with every payload.
const POSES: usize = 2000;

fn joints_yaml() -> String {
    let names: Vec<&str> = COMPLIANCE.iter().map(|c| c.0).collect();
    format!("[{}]", names.join(", "))
}

/// Encoder readings of a robot whose links really are at `q_act` under `mass` kg: the
/// solution of `q + C tau(q) = q_act` (fixed-point iteration; the truth's geometry).
fn encoder_reading(model: &KinematicModel, truth: &[f64], q_act: &[f64], mass: f64) -> Vec<f64> {
    let load = payload_load();
    let mut q = q_act.to_vec();
    for _ in 0..5 {
        let tau = torques(model, truth, &q, mass, &load);
        for (j, c) in COMPLIANCE.iter() {
            let k = model.joint_names.iter().position(|n| n == j).unwrap();
            q[k] = q_act[k] - c * tau[k];
        }
    }
    q
}

fn perturb_free(model: &KinematicModel, run: &Run, truth: &mut [f64], rng: &mut Rng) {
    for &i in run.ident.free.iter().filter(|&&i| i < model.n_params()) {
        truth[i] += match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
}

fn write_config(dir: &Path, measurements: &str) -> PathBuf {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = format!(
        "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n{measurements}solver: {{method: lm, max_iterations: 100}}\n"
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

/// Check the compliance estimates: all physical (>= 0), each within `tol` (relative) of the
/// truth, or (`tol` infinite) within 4 standard deviations.
fn check_compliances(run: &Run, x: &[f64], std: &[f64], tol: f64) -> f64 {
    let mut worst: f64 = 0.0;
    for (j, c) in COMPLIANCE {
        let i = run
            .problem
            .params
            .index(&format!("elastic.{j}.compliance"))
            .unwrap();
        assert!(run.ident.free.contains(&i), "{j} compliance estimated");
        let rel = (x[i] - c) / c;
        eprintln!(
            "  {j:<20} truth {c:.2e} estimate {:.4e} ({:+.2} %, std {:.2} %)",
            x[i],
            100.0 * rel,
            100.0 * std[i] / c
        );
        assert!(x[i] >= 0.0, "{j}: unphysical compliance {}", x[i]);
        assert!(rel.abs() < tol, "{j}: {} vs truth {c}", x[i]);
        if tol.is_infinite() {
            assert!(
                (x[i] - c).abs() < 4.0 * std[i],
                "{j}: {} vs truth {c}",
                x[i]
            );
        }
        worst = worst.max(rel.abs());
    }
    worst
}

#[test]
fn compliances_are_recovered_within_5_percent_from_tracker_data_with_payloads() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(
        dir.path(),
        &format!(
            "  - {{name: tracker, type: tracker, file: tracker.csv, length_unit: mm}}\n  - {{name: elastic, type: elastostatic, joints: {}}}\n",
            joints_yaml()
        ),
    );
    let mut rng = Rng::new(11);
    let mut truth = nominal_with_tcp(&model);
    write_tracker_data(
        &dir.path().join("tracker.csv"),
        &model,
        &truth,
        POSES,
        false,
        &mut rng,
    );
    let run0 = calibrate::prepare(&cfg, None).unwrap();
    perturb_free(&model, &run0, &mut truth, &mut rng);
    write_tracker_data(
        &dir.path().join("tracker.csv"),
        &model,
        &truth,
        POSES,
        true,
        &mut rng,
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert_eq!(run.ident.free, run0.ident.free);
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let sigma =
        (out.solution.final_cost / (run.problem.n_residuals - run.ident.free.len()) as f64).sqrt();
    eprintln!(
        "tracker, {POSES} poses x payloads 0/5/10 kg: J {:.4e} -> {:.4e} m^2 in {} iterations ({:?}), {} estimated, residual sigma {:.4} mm",
        out.solution.initial_cost,
        out.solution.final_cost,
        out.solution.iterations,
        out.solution.status,
        run.ident.free.len(),
        sigma * 1e3
    );
    let worst = check_compliances(&run, &out.x, &out.std, 0.05);
    eprintln!("worst compliance error {:.2} %", 100.0 * worst);
    // ... alongside the kinematic parameters (theta_1, d_1 trade with the tracker frame)
    let p = &run.problem.params.params;
    let mut worst_len: f64 = 0.0;
    for &i in run.ident.free.iter().filter(|&&i| i < model.n_params()) {
        if p[i].name.starts_with("shoulder_pan_joint.") {
            continue;
        }
        let e = out.x[i] - truth[i];
        assert!(
            e.abs() < 5.0 * out.std[i],
            "{}: {e:e} (std {:e})",
            p[i].name,
            out.std[i]
        );
        if p[i].unit == Unit::Metre {
            worst_len = worst_len.max(e.abs());
        }
    }
    eprintln!("worst length error {:.4} mm", worst_len * 1e3);
    // With the compliances' own bounds [0, 1e-2] kept (no `identify` rule): the trust-region
    // solver is used and gives the same (interior) estimate.
    let cfg_bounded = dir.path().join("bounded.yaml");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("parameters:\n  - {match: \"*\", status: identify}\n", "");
    std::fs::write(&cfg_bounded, text).unwrap();
    let run_b = calibrate::prepare(&cfg_bounded, None).unwrap();
    assert!(calibrate::uses_trust_region(&run_b));
    let out_b = calibrate::solve(&run_b, |_| {}).unwrap();
    assert!(
        out_b.solution.status.is_converged(),
        "{:?}",
        out_b.solution.status
    );
    for (j, _) in COMPLIANCE {
        let i = run
            .problem
            .params
            .index(&format!("elastic.{j}.compliance"))
            .unwrap();
        let rel = (out_b.x[i] - out.x[i]) / out.x[i];
        assert!(
            rel.abs() < 1e-3,
            "{j}: trust region {} vs LM {}",
            out_b.x[i],
            out.x[i]
        );
    }
    // Without the elastostatic block, the same data leave a systematic residual.
    let cfg_rigid = write_config(
        dir.path(),
        "  - {name: tracker, type: tracker, file: tracker.csv, length_unit: mm}\n",
    );
    let rigid = calibrate::solve(&calibrate::prepare(&cfg_rigid, None).unwrap(), |_| {}).unwrap();
    eprintln!(
        "rigid model on the same data: J {:.4e} m^2 (elastic {:.4e})",
        rigid.solution.final_cost, out.solution.final_cost
    );
    assert!(rigid.solution.final_cost > 3.0 * out.solution.final_cost);
}

#[test]
fn compliances_are_recovered_from_probe_point_series_with_payload_per_series() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(
        dir.path(),
        &format!(
            "  - {{name: points, type: probe-point, file: probe.csv}}\n  - {{name: elastic, type: elastostatic, joints: {}, series_payload: {{a0: 0, a1: 5, a2: 10, b0: 0, b1: 5, b2: 10, c0: 0, c1: 5, c2: 10}}}}\n",
            joints_yaml()
        ),
    );
    let spec: Spec = serde_yaml::from_str(
        "robot: {}\nunits: {length: mm, angle: deg}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 25\norientation_spread: 60\npointing_noise: 0.0\nseed: 3\n",
    )
    .unwrap();
    // Each fixed point probed three times, with 0, 5 and 10 kg.
    let write = |truth: &[f64], elastic: bool, noise: f64| {
        let mut s = format!("series,{}\n", model.joint_names.join(","));
        for (k, mass) in PAYLOADS.iter().enumerate() {
            let mut sp = spec.clone();
            sp.seed = 3;
            sp.pointing_noise = noise * 1e3;
            let (series, _) =
                generate_poses(&sp, &model, truth, &mut Rng::new(3 + k as u64)).unwrap();
            for (i, rows) in series.iter().enumerate() {
                for q_act in rows {
                    let q = if elastic {
                        encoder_reading(&model, truth, q_act, *mass)
                    } else {
                        q_act.clone()
                    };
                    let v: Vec<String> = q.iter().map(|v| format!("{v:e}")).collect();
                    let _ = writeln!(s, "{}{k},{}", ["a", "b", "c"][i], v.join(","));
                }
            }
        }
        std::fs::write(dir.path().join("probe.csv"), s).unwrap();
    };
    let mut rng = Rng::new(12);
    let mut truth = nominal_with_tcp(&model);
    write(&truth, false, 0.0);
    let run0 = calibrate::prepare(&cfg, None).unwrap();
    perturb_free(&model, &run0, &mut truth, &mut rng);
    for noise in [0.0, 0.005e-3] {
        write(&truth, true, noise);
        let run = calibrate::prepare(&cfg, None).unwrap();
        assert_eq!(run.ident.free, run0.ident.free);
        let out = calibrate::solve(&run, |_| {}).unwrap();
        assert!(
            out.solution.status.is_converged(),
            "{:?}",
            out.solution.status
        );
        eprintln!(
            "probe-point, pointing noise {:.3} mm: J {:.4e} -> {:.4e} m^2",
            noise * 1e3,
            out.solution.initial_cost,
            out.solution.final_cost
        );
        // noise-free: exact up to the torques' second-order geometry dependence; with noise:
        // consistent with the reported standard deviations
        let tol = if noise == 0.0 { 1e-2 } else { f64::INFINITY };
        check_compliances(&run, &out.x, &out.std, tol);
    }
}

#[test]
fn the_compliance_jacobian_matches_finite_differences_and_j1_is_unidentifiable() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(
        dir.path(),
        "  - {name: tracker, type: tracker, file: tracker.csv, length_unit: mm}\n  - {name: elastic, type: elastostatic, payload_com: [0.05, 0.02, 0.1], compliance: 3.0e-6}\n",
    );
    let mut rng = Rng::new(13);
    write_tracker_data(
        &dir.path().join("tracker.csv"),
        &model,
        &nominal_with_tcp(&model),
        20,
        false,
        &mut rng,
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    let pr = &run.problem;
    // default joints: every revolute joint; the vertical first axis carries no gravity torque
    let names: Vec<String> = model
        .joint_names
        .iter()
        .map(|j| format!("elastic.{j}.compliance"))
        .collect();
    for n in &names {
        assert!(pr.params.index(n).is_some(), "{n}");
    }
    let j1 = pr.params.index(&names[0]).unwrap();
    assert!(
        matches!(&run.ident.verdicts[j1], Verdict::Unidentifiable(r) if r.contains("no effect")),
        "{:?}",
        run.ident.verdicts[j1]
    );
    let x = pr.params.values();
    let mut r = vec![0.0; pr.n_residuals];
    let mut g = nalgebra::DMatrix::zeros(pr.n_residuals, pr.params.len());
    pr.evaluate(&x, &mut r, Some(&mut g)).unwrap();
    let mut worst: f64 = 0.0;
    for n in names.iter().skip(1) {
        let i = pr.params.index(n).unwrap();
        let h = 1e-7;
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[i] += h;
        xm[i] -= h;
        let (mut rp, mut rm) = (r.clone(), r.clone());
        pr.evaluate(&xp, &mut rp, None).unwrap();
        pr.evaluate(&xm, &mut rm, None).unwrap();
        let scale = g.column(i).amax().max(1e-12);
        for k in 0..r.len() {
            let fd = (rp[k] - rm[k]) / (2.0 * h);
            worst = worst.max((fd - g[(k, i)]).abs() / scale);
        }
    }
    eprintln!("compliance Jacobian vs central differences: worst relative error {worst:.2e}");
    assert!(worst < 1e-6, "{worst}");
    // The deflection moves the tool points the kinematics sees.
    let i2 = pr.params.index(&names[1]).unwrap();
    assert!(g.column(i2).amax() > 1.0, "d r / d c in m per rad/(N m)");
}

#[test]
fn elastostatic_config_errors_name_the_key() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng::new(14);
    write_tracker_data(
        &dir.path().join("tracker.csv"),
        &model,
        &nominal_with_tcp(&model),
        10,
        false,
        &mut rng,
    );
    for (block, expect) in [
        (
            "{name: elastic, type: elastostatic, joints: [knee]}",
            "`knee` is not a joint",
        ),
        (
            "{name: elastic, type: elastostatic, apply_to: [nothing]}",
            "no measurement named `nothing`",
        ),
        (
            "{name: elastic, type: elastostatic, gravity: [0, 1]}",
            "gravity",
        ),
        (
            "{name: elastic, type: elastostatic, link_masses: true}",
            "no link inertials",
        ),
        (
            "{name: elastic, type: elastostatic, stiffness: 3}",
            "unknown key",
        ),
        (
            "{name: elastic, type: elastostatic, compliance: -1}",
            "compliance",
        ),
        (
            "{name: elastic, type: elastostatic, link_masses: nowhere.yaml}",
            "nowhere.yaml",
        ),
    ] {
        let cfg = write_config(
            dir.path(),
            &format!(
                "  - {{name: tracker, type: tracker, file: tracker.csv, length_unit: mm}}\n  - {block}\n"
            ),
        );
        let e = calibrate::prepare(&cfg, None).err().unwrap().to_string();
        assert!(e.contains(expect) && e.contains("run.yaml"), "{block}: {e}");
    }
}

const TWO_LINK_URDF: &str = r#"<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="100" velocity="1"/>
  </joint>
  <link name="l1">
    <inertial><origin xyz="0.25 0 0"/><mass value="4"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/><origin xyz="0.5 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="100" velocity="1"/>
  </joint>
  <link name="l2">
    <inertial><origin xyz="0.2 0 0"/><mass value="2"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
  <joint name="flange" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.4 0 0"/></joint>
  <link name="tip">
    <inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
</robot>
"#;

#[test]
fn gravity_torques_of_payload_and_urdf_link_masses_match_a_hand_computation() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("two.urdf");
    std::fs::write(&path, TWO_LINK_URDF).unwrap();
    let src = kincal::model::urdf::load_urdf(&path, None, None).unwrap();
    let model = KinematicModel::full(&src.chain);
    let info = kincal::extension::model_info(&model, Some(&src), "two.urdf", dir.path()).unwrap();
    let links = kincal_elastostatic::link_masses(&serde_json::json!({}), &info).unwrap();
    assert_eq!(links.iter().map(|l| l.mass).sum::<f64>(), 7.0, "{links:?}");
    // the same masses from a masses file (centres of mass in the link frames)
    std::fs::write(
        dir.path().join("masses.yaml"),
        "links:\n  l1: {mass: 4, com: [0.25, 0, 0]}\n  l2: {mass: 2, com: [0.2, 0, 0]}\n  tip: {mass: 1, com: [0, 0, 0]}\n",
    )
    .unwrap();
    let from_file =
        kincal_elastostatic::link_masses(&serde_json::json!({"link_masses": "masses.yaml"}), &info)
            .unwrap();
    let key = |v: &[kincal_elastostatic::PointMass]| {
        let mut k: Vec<String> = v.iter().map(|l| format!("{l:?}")).collect();
        k.sort();
        k
    };
    assert_eq!(key(&from_file), key(&links));
    let e = kincal_elastostatic::link_masses(
        &serde_json::json!({"link_masses": "masses.yaml"}),
        &kincal_plugin_sdk::ModelInfo {
            links: info
                .links
                .iter()
                .filter(|l| l.name != "l2")
                .cloned()
                .collect(),
            ..info.clone()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("links.l2") && e.contains("masses.yaml"), "{e}");
    let g = 9.81;
    let load = Load {
        gravity: Vector3::new(0.0, 0.0, -g),
        payload_com: Some(Vector3::zeros()), // the tip origin, 0.9 m from joint 1
        links,
    };
    let p = model.params.nominals();
    let gravity_torques = |_: &KinematicModel, p: &[f64], q: &[f64], m: f64, l: &Load| {
        let prep = model.prepare(p);
        let mut f = vec![0.0; kincal_plugin_sdk::extension::frames_len(2)];
        model.extension_frames(&prep, q, &mut f);
        gravity_torques(&f, &[JointType::Revolute; 2], m, [0.0; 3], l)
    };
    // Horizontal arm: tau = sum of m * g * lever (the axes are +y, gravity -z).
    let tau = gravity_torques(&model, &p, &[0.0, 0.0], 3.0, &load);
    let expect = [
        g * (4.0 * 0.25 + 2.0 * 0.7 + 1.0 * 0.9 + 3.0 * 0.9),
        g * (2.0 * 0.2 + 1.0 * 0.4 + 3.0 * 0.4),
    ];
    for (t, e) in tau.iter().zip(expect) {
        assert!((t - e).abs() < 1e-9, "{tau:?} vs {expect:?}");
    }
    // Second link hanging straight down (Ry(+90 deg) turns x into -z): no torque on joint 2.
    let tau = gravity_torques(&model, &p, &[0.0, std::f64::consts::FRAC_PI_2], 3.0, &load);
    let expect = [g * (4.0 * 0.25 + (2.0 + 1.0 + 3.0) * 0.5), 0.0];
    for (t, e) in tau.iter().zip(expect) {
        assert!((t - e).abs() < 1e-9, "{tau:?} vs {expect:?}");
    }
}

/// MUKCa `panda_1` trained on one placement (3 placements: each model is scored on the other
/// two), as for `panda_2`, compliances only. Measured 2026-12-20: better with the extension on
/// 3 of the 6 held-out sets (2/2 trained on back-high, 1/2 on front, 0/2 on right), geometric
/// mean ratio 0.900 (again 2026-12-23); the guard: 3 of 6 and a geometric mean below 0.92.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_panda_1_held_out_consistency_with_elastostatic() {
    let (better, total, gm) = held_out_with_elastostatic("panda_1", None);
    assert!(better >= 3 && gm < 0.92, "{better}/{total}, {gm}");
}

/// MUKCa `panda_1` with the joints' lost motion as well (`lost_motion: 2`, N*m: the torque
/// over which a harmonic drive's lost motion is taken up, a few % of the rated torque):
/// better on most held-out sets. Measured 2026-12-20 and 2026-12-23: 5 of 6, geometric mean
/// 0.824 (the guard: 4 of 6, below 0.85).
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_panda_1_held_out_consistency_improves_with_compliance_and_lost_motion() {
    let (better, total, gm) = held_out_with_elastostatic("panda_1", Some(2.0));
    assert!(better >= 4 && gm < 0.85, "{better}/{total}, {gm}");
}

/// MUKCa `panda_2` with compliances and lost motion: measured 2026-12-20 and 2026-12-23 better
/// on 55 of 72 held-out sets, geometric mean 0.901 (the guard: 50 of 72, below 0.92; the runs
/// are deterministic, the margin is for a change of the solver's path, not for noise).
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_panda_2_held_out_consistency_improves_with_compliance_and_lost_motion() {
    let (better, total, gm) = held_out_with_elastostatic("panda_2", Some(2.0));
    assert!(better >= 50 && gm < 0.92, "{better}/{total}, {gm}");
}

/// MUKCa `panda_2` trained on one placement: with the elastostatic extension (link masses from
/// the shared masses file, compliances kept in [0, 1e-4] rad/(N*m)), the exported model plus
/// extensions (`report.json` held-out numbers apply them) is more consistent on held-out
/// placements than the rigid model on most of them. Measured 2026-12-20 and 2026-12-23: 48 of
/// 72, geometric mean 0.944 (the guard: 43 of 72, below 0.96).
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_panda_2_held_out_consistency_improves_with_elastostatic_and_the_masses_file() {
    let (better, total, gm) = held_out_with_elastostatic("panda_2", None);
    assert!(better >= 43 && gm < 0.96, "{better}/{total}, {gm}");
}

/// [`mukca_panda_2_held_out_consistency_improves_with_elastostatic_and_the_masses_file`] on
/// `robot`'s placements, with the lost-motion term of smoothing torque `lost_motion` (N*m) if
/// given (bounded to [0, 1e-3] rad): (held-out sets better with the extension, held-out sets,
/// geometric mean of the consistency ratios elastostatic / rigid).
fn held_out_with_elastostatic(robot: &str, lost_motion: Option<f64>) -> (usize, usize, f64) {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mukca");
    let d = d.canonicalize().unwrap();
    let mut places: Vec<String> = std::fs::read_dir(d.join(robot))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("hole_0.csv").exists())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    places.sort();
    let dir = tempfile::tempdir().unwrap();
    let config = |train: &str, ext: &str| {
        let series = |p: &str| {
            format!(
                "    series:\n      - {{name: hole_0, file: {0}/{robot}/{p}/hole_0.csv}}\n      - {{name: hole_1, file: {0}/{robot}/{p}/hole_1.csv}}\n",
                d.display()
            )
        };
        let mut s = format!(
            "robot: {{urdf: {}/urdf/panda.urdf, base: panda_link0, tip: ball_link}}\nmodel: full\ntool: {{xyz: [0, 0, 0]}}\nparameters:\n  - {{match: \"*\", status: identify}}\n{rule}measurements:\n  - name: train\n    type: probe-point\n{}  - {{name: bar, type: distance, between: [train/hole_0, train/hole_1], length: 0.050}}\n{ext}solver: {{method: lm, max_iterations: 200}}\nevaluate:\n",
            d.display(),
            series(train),
            rule = match (ext.is_empty(), lost_motion.is_some()) {
                (true, _) => "",
                (false, false) => "  - {match: \"elastic.*\", bounds: [0, 1.0e-4]}\n",
                (false, true) =>
                    "  - {match: \"elastic.*.compliance\", bounds: [0, 1.0e-4]}\n  - {match: \"elastic.*.lost_motion\", bounds: [0, 1.0e-3]}\n",
            }
        );
        for p in places.iter().filter(|p| *p != train) {
            s.push_str(&format!("  - name: {p}\n{}    length: 0.050\n", series(p)));
        }
        let path = dir
            .path()
            .join(format!("{robot}-{train}-{}.yaml", ext.len()));
        std::fs::write(&path, s).unwrap();
        path
    };
    let masses = format!(
        "  - {{name: elastic, type: elastostatic, link_masses: {}/panda-link-masses.yaml{}}}\n",
        d.display(),
        lost_motion.map_or(String::new(), |t| format!(", lost_motion: {t}"))
    );
    // MUKCa's URDF has no inertials: asking for them says what is missing
    let e = calibrate::prepare(
        &config(
            &places[0],
            "  - {name: elastic, type: elastostatic, link_masses: true}\n",
        ),
        None,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("no link inertials") && e.contains("masses file"),
        "{e}"
    );
    let (mut better, mut total, mut log_ratio) = (0, 0, 0.0);
    for train in &places {
        let held = |ext: &str| {
            let run = calibrate::prepare(&config(train, ext), None).unwrap();
            let out = calibrate::solve(&run, |_| {}).unwrap();
            assert!(out.solution.status.is_converged(), "{train}");
            (run.evaluate.iter())
                .map(|set| {
                    kincal::extension::evaluate_set(
                        &run.problem.model,
                        &out.x,
                        set,
                        run.problem.extensions.as_ref(),
                    )
                    .unwrap()
                    .consistency
                })
                .collect::<Vec<f64>>()
        };
        let (rigid, elastic) = (held(""), held(&masses));
        let b = rigid.iter().zip(&elastic).filter(|(r, e)| e < r).count();
        let lr: f64 = rigid.iter().zip(&elastic).map(|(r, e)| (e / r).ln()).sum();
        eprintln!(
            "{robot} trained on {train:<13} held-out better with elastostatic on {b}/{}, geometric mean ratio {:.3}",
            rigid.len(),
            (lr / rigid.len() as f64).exp()
        );
        better += b;
        total += rigid.len();
        log_ratio += lr;
    }
    let gm = (log_ratio / total as f64).exp();
    eprintln!(
        "{robot}: better on {better}/{total} held-out placements, geometric mean ratio {gm:.3}"
    );
    (better, total, gm)
}

/// Bounded (trust-region) calibrations of real data whose last steps J cannot rank: MUKCa
/// placements with the elastostatic extension, compliances bounded, priors scaled or off. The
/// trust region accepted such steps by the projected gradient alone and crept on with J rising
/// by roundoff until `max-iterations` (reported as a failed run, outputs set aside); it now
/// converges once J has not told three accepted steps apart. The held-out numbers of these runs
/// are as good as those of their neighbours.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn bounded_mukca_runs_whose_last_steps_j_cannot_rank_converge() {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mukca");
    let d = d.canonicalize().unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (robot, place, ident) in [
        ("panda_1", "right", "{prior_scale: 0.3}"),
        ("panda_2", "mid_left", "{prior_scale: 0.3}"),
        ("panda_2", "front_right", "{priors: none}"),
    ] {
        let series = (0..2)
            .map(|h| {
                format!(
                    "      - {{name: hole_{h}, file: {}/{robot}/{place}/hole_{h}.csv}}\n",
                    d.display()
                )
            })
            .collect::<String>();
        let cfg = format!(
            "robot: {{urdf: {0}/urdf/panda.urdf, base: panda_link0, tip: ball_link}}\nmodel: full\ntool: {{xyz: [0, 0, 0]}}\nparameters:\n  - {{match: \"*\", status: identify}}\n  - {{match: \"elastic.*\", bounds: [0, 1.0e-4]}}\nidentifiability: {ident}\nmeasurements:\n  - name: train\n    type: probe-point\n    series:\n{series}  - {{name: bar, type: distance, between: [train/hole_0, train/hole_1], length: 0.050}}\n  - {{name: elastic, type: elastostatic, link_masses: {0}/panda-link-masses.yaml}}\nsolver: {{method: lm, max_iterations: 200}}\n",
            d.display()
        );
        let path = dir.path().join(format!("{robot}-{place}.yaml"));
        std::fs::write(&path, cfg).unwrap();
        let run = calibrate::prepare(&path, None).unwrap();
        let out = calibrate::solve(&run, |_| {}).unwrap();
        let sol = &out.solution;
        assert!(
            sol.status.is_converged() && sol.iterations < 100,
            "{robot} {place} {ident}: {:?} after {} iterations, J {}",
            sol.status,
            sol.iterations,
            sol.final_cost
        );
        // no accepted step raised J by more than its resolution
        let h = &sol.history;
        for w in h.windows(2) {
            assert!(
                w[1].cost <= w[0].cost * (1.0 + 1e-10),
                "{robot} {place}: {w:?}"
            );
        }
    }
}

/// Lost motion per joint (rad) of the simulated robot below, and its smoothing torque (N*m).
const LOST: [(&str, f64); 2] = [("shoulder_lift_joint", 2.0e-4), ("elbow_joint", 3.0e-4)];
const LOST_TORQUE: f64 = 5.0;

/// The lost-motion term (`lost_motion: T`): link angles `q + c tau + b tanh(tau / T)` of a
/// simulated UR10e (compliances of `COMPLIANCE`, lost motions of `LOST`, tracker data with
/// payloads 0/5/10 kg): its Jacobian columns against central differences, then the lost
/// motions recovered with the geometry within 5 % and 4 std, the compliances within 4 std; a
/// bad `lost_motion` names the key.
#[test]
fn lost_motion_is_recovered_with_the_compliances_and_its_jacobian_matches_differences() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let block = format!(
        "  - {{name: tracker, type: tracker, file: tracker.csv, length_unit: mm}}\n  - {{name: elastic, type: elastostatic, joints: {}, lost_motion: {LOST_TORQUE}}}\n",
        joints_yaml()
    );
    let cfg = write_config(dir.path(), &block);
    let mut rng = Rng::new(21);
    let mut truth = nominal_with_tcp(&model);
    write_tracker_data(
        &dir.path().join("tracker.csv"),
        &model,
        &truth,
        20,
        false,
        &mut rng,
    );
    let run0 = calibrate::prepare(&cfg, None).unwrap();
    perturb_free(&model, &run0, &mut truth, &mut rng);
    // the data: link angles solved from `q_act = q + c tau(q_act) + b tanh(tau(q_act) / T)`
    let load = payload_load();
    let idx = |j: &str| model.joint_names.iter().position(|n| n == j).unwrap();
    let prep = model.prepare(&truth);
    let mut csv = model.joint_names.join(",");
    csv.push_str(",x,y,z,payload\n");
    for _ in 0..POSES {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        for mass in PAYLOADS {
            let mut q_act = q.clone();
            for _ in 0..8 {
                let tau = torques(&model, &truth, &q_act, mass, &load);
                let mut next = q.clone();
                for (j, c) in COMPLIANCE {
                    next[idx(j)] += c * tau[idx(j)];
                }
                for (j, b) in LOST {
                    next[idx(j)] += b * (tau[idx(j)] / LOST_TORQUE).tanh();
                }
                q_act = next;
            }
            let p = base_in_tracker() * nalgebra::Point3::from(prep.pose(&q_act).position);
            let m = p.coords + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * NOISE;
            for v in &q {
                let _ = write!(csv, "{v:e},");
            }
            let _ = writeln!(
                csv,
                "{:e},{:e},{:e},{mass}",
                m.x * 1e3,
                m.y * 1e3,
                m.z * 1e3
            );
        }
    }
    std::fs::write(dir.path().join("tracker.csv"), csv).unwrap();
    let run = calibrate::prepare(&cfg, None).unwrap();
    let pr = &run.problem;
    // Jacobian of the lost-motion columns (at a point with nonzero values) vs differences
    let mut x = pr.params.values();
    let lm: Vec<usize> = (LOST.iter())
        .map(|(j, _)| {
            pr.params
                .index(&format!("elastic.{j}.lost_motion"))
                .unwrap()
        })
        .collect();
    for &i in &lm {
        x[i] = 1e-4;
    }
    let mut r = vec![0.0; pr.n_residuals];
    let mut g = nalgebra::DMatrix::zeros(pr.n_residuals, pr.params.len());
    pr.evaluate(&x, &mut r, Some(&mut g)).unwrap();
    let mut worst: f64 = 0.0;
    for &i in &lm {
        let h = 1e-7;
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[i] += h;
        xm[i] -= h;
        let (mut rp, mut rm) = (r.clone(), r.clone());
        pr.evaluate(&xp, &mut rp, None).unwrap();
        pr.evaluate(&xm, &mut rm, None).unwrap();
        let scale = g.column(i).amax().max(1e-12);
        for k in 0..r.len() {
            worst = worst.max(((rp[k] - rm[k]) / (2.0 * h) - g[(k, i)]).abs() / scale);
        }
        assert!(g.column(i).amax() > 0.1, "d r / d b in m per rad");
    }
    eprintln!("lost-motion Jacobian vs central differences: worst relative error {worst:.2e}");
    assert!(worst < 1e-6, "{worst}");
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    // (wrist 1 carries torques well below T, where `b tanh(tau / T)` is nearly `(b / T) tau`,
    // a compliance: the two share its information, so within their std, not 5 %)
    check_compliances(&run, &out.x, &out.std, f64::INFINITY);
    for (j, b) in LOST {
        let i = pr
            .params
            .index(&format!("elastic.{j}.lost_motion"))
            .unwrap();
        assert!(run.ident.free.contains(&i), "{j}");
        let rel = (out.x[i] - b) / b;
        eprintln!(
            "  {j:<20} lost motion truth {b:.2e} rad, estimate {:.4e} ({:+.2} %, std {:.2} %)",
            out.x[i],
            100.0 * rel,
            100.0 * out.std[i] / b
        );
        assert!(
            rel.abs() < 0.05 && (out.x[i] - b).abs() < 4.0 * out.std[i],
            "{j}: {}",
            out.x[i]
        );
    }
    // a joint without lost motion in the truth is estimated near zero
    let i = pr
        .params
        .index("elastic.wrist_1_joint.lost_motion")
        .unwrap();
    assert!(
        out.x[i].abs() < 4.0 * out.std[i] + 1e-9,
        "{} ± {}",
        out.x[i],
        out.std[i]
    );
    // a smoothing torque that is not one names the key
    for bad in ["0", "-2", "\"x\""] {
        let cfg = write_config(
            dir.path(),
            &block.replace(
                &format!("lost_motion: {LOST_TORQUE}"),
                &format!("lost_motion: {bad}"),
            ),
        );
        let e = calibrate::prepare(&cfg, None).err().unwrap().to_string();
        assert!(e.contains("lost_motion"), "{bad}: {e}");
    }
}
