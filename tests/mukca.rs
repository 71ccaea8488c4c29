//! Real data: the MUKCa Panda recordings in `../shared/data/mukca` (reported ignored when
//! absent).
//! Calibrate on one placement, evaluate socket consistency and distance error on the others.

use kincal::calibrate::{self, evaluate_set};
use std::path::Path;

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn panda_1_front_calibration_generalises_to_held_out_placements() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let run = calibrate::prepare(
        &root.join("configs/mukca-panda1-front.yaml"),
        Some(Path::new("/nonexistent-not-written")),
    )
    .unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let nk = run.problem.n_kin();
    assert_eq!(run.evaluate.len(), 3);
    for set in &run.evaluate {
        let before = evaluate_set(&run.problem.model, &out.x0[..nk], set);
        let after = evaluate_set(&run.problem.model, &out.x[..nk], set);
        eprintln!(
            "{}: consistency {:.4} -> {:.4} mm, distance error {:.4} -> {:.4} mm",
            set.name,
            before.consistency * 1e3,
            after.consistency * 1e3,
            before.distance_error.unwrap() * 1e3,
            after.distance_error.unwrap() * 1e3
        );
        assert!(before.consistency > 5e-3, "the nominal URDF is 5-11 mm off");
        assert!(
            after.consistency < 1.0e-3 && after.consistency * 5.0 < before.consistency,
            "{}: {after:?}",
            set.name
        );
        assert!(
            after.distance_error.unwrap() < before.distance_error.unwrap(),
            "{}",
            set.name
        );
    }
}

fn shared() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mukca")
}

fn placements(robot: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(shared().join(robot))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("hole_0.csv").exists())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A config training on `train` placements of `robot` (one probe-point measurement and one
/// 50 mm distance per placement), evaluating on `eval`, with `extra` config lines.
fn config(robot: &str, train: &[&str], eval: &[&str], extra: &str) -> String {
    let d = shared();
    let d = d.display();
    let mut s = format!(
        "robot: {{urdf: {d}/urdf/panda.urdf, base: panda_link0, tip: ball_link}}\ntool: {{xyz: [0, 0, 0]}}\n{extra}\nmeasurements:\n"
    );
    for (i, p) in train.iter().enumerate() {
        s.push_str(&format!(
            "  - name: t{i}\n    type: probe-point\n    series:\n      - {{name: hole_0, file: {d}/{robot}/{p}/hole_0.csv}}\n      - {{name: hole_1, file: {d}/{robot}/{p}/hole_1.csv}}\n  - {{name: bar{i}, type: distance, between: [t{i}/hole_0, t{i}/hole_1], length: 0.050}}\n"
        ));
    }
    s.push_str("evaluate:\n");
    for p in eval {
        s.push_str(&format!(
            "  - name: {p}\n    series:\n      - {{name: hole_0, file: {d}/{robot}/{p}/hole_0.csv}}\n      - {{name: hole_1, file: {d}/{robot}/{p}/hole_1.csv}}\n    length: 0.050\n"
        ));
    }
    s
}

fn run_config(text: &str) -> (calibrate::Run, calibrate::Outcome) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.yaml");
    std::fs::write(&path, text).unwrap();
    let run = calibrate::prepare(&path, None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    (run, out)
}

/// Largest translation (m) and rotation (rad, small-angle norm) of any joint-origin
/// correction of a `full`-model estimate.
fn largest_origin_change(run: &calibrate::Run, out: &calibrate::Outcome) -> (f64, f64, String) {
    let p = &run.problem.params.params;
    let mut worst = (0.0f64, 0.0f64, String::new());
    for j in &run.problem.model.joint_names {
        let get = |s: &str| {
            run.problem
                .params
                .index(&format!("{j}.{s}"))
                .map(|i| out.x[i] - p[i].nominal)
                .unwrap_or(0.0)
        };
        let t = (get("x").powi(2) + get("y").powi(2) + get("z").powi(2)).sqrt();
        let r = (get("roll").powi(2) + get("pitch").powi(2) + get("yaw").powi(2)).sqrt();
        if t > worst.0 || r > worst.1 {
            worst = (worst.0.max(t), worst.1.max(r), j.clone());
        }
    }
    worst
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn every_single_placement_converges_sanely_and_improves_every_other() {
    for robot in ["panda_1", "panda_2"] {
        let all = placements(robot);
        for train in &all {
            let eval: Vec<&str> = all
                .iter()
                .map(String::as_str)
                .filter(|p| p != train)
                .collect();
            let (run, out) = run_config(&config(robot, &[train], &eval, ""));
            assert!(
                out.solution.status.is_converged(),
                "{robot}/{train}: {:?} after {} iterations",
                out.solution.status,
                out.solution.iterations
            );
            assert!(out.refusal.is_none(), "{robot}/{train}: {:?}", out.refusal);
            let (t, r, j) = largest_origin_change(&run, &out);
            eprintln!(
                "{robot}/{train}: {} iterations, {} weak, largest origin change {:.2} mm / {:.2} deg ({j})",
                out.solution.iterations,
                out.weak.len(),
                t * 1e3,
                r.to_degrees()
            );
            // measured 2026-12-23: at most 4.02 mm (panda_1/back-high) and 1.35 deg (guards
            // 6 mm and 2 deg, 1.5x)
            assert!(t < 6e-3 && r < 2f64.to_radians(), "{robot}/{train}: {j}");
            let nk = run.problem.n_kin();
            let nominal = run.problem.model.params.nominals();
            for set in &run.evaluate {
                let before = evaluate_set(&run.problem.model, &nominal[..nk], set);
                let after = evaluate_set(&run.problem.model, &out.x[..nk], set);
                assert!(
                    after.consistency < before.consistency,
                    "{robot}/{train} -> {}: {after:?} vs nominal {before:?}",
                    set.name
                );
            }
        }
    }
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn multi_placement_training_with_cauchy_keeps_the_distance_and_the_consistency() {
    let all = placements("panda_2");
    let train: Vec<&str> = all.iter().map(String::as_str).step_by(2).collect();
    let eval: Vec<&str> = all.iter().map(String::as_str).skip(1).step_by(2).collect();
    let score = |extra: &str| {
        let (run, out) = run_config(&config("panda_2", &train, &eval, extra));
        assert!(
            out.solution.status.is_converged(),
            "{extra}: {:?}",
            out.solution.status
        );
        assert!(
            out.solution.final_cost <= out.solution.initial_cost,
            "{extra}"
        );
        let nk = run.problem.n_kin();
        let m: Vec<_> = run
            .evaluate
            .iter()
            .map(|s| evaluate_set(&run.problem.model, &out.x[..nk], s))
            .collect();
        let gmean = (m.iter().map(|m| m.consistency.ln()).sum::<f64>() / m.len() as f64).exp();
        let dist = m
            .iter()
            .map(|m| m.distance_error.unwrap())
            .fold(0.0, f64::max);
        assert!(
            out.outliers.iter().all(|o| o.measurement.starts_with('t')),
            "distance rows are never outliers: {:?}",
            out.outliers
        );
        (gmean, dist)
    };
    let (plain, plain_d) = score("");
    let (cauchy, cauchy_d) = score("solver: {loss: cauchy, loss_scale: 0.0005}");
    eprintln!(
        "panda_2 train {train:?}: held-out consistency (geometric mean) plain {:.4} mm, cauchy {:.4} mm; worst distance error plain {:.4} mm, cauchy {:.4} mm",
        plain * 1e3,
        cauchy * 1e3,
        plain_d * 1e3,
        cauchy_d * 1e3
    );
    assert!(cauchy_d <= 0.6e-3, "distance error {cauchy_d}");
    assert!(cauchy <= 1.25 * plain, "{cauchy} vs {plain}");
}

/// The shipped `configs/mukca-panda2-elastic.yaml` through the CLI, as a user runs it: the
/// exported `calibrated.urdf` + `extensions.yaml`, scored by `kincal score` on the 8 held-out
/// placements, against the same config without the extension (and without its bound rule).
/// Measured 2026-12-20 and 2026-12-23: better on 8 of 8, geometric mean 0.919 (compliances
/// alone: 6 of 8, 0.966); the guard: 7 of 8 (the closest, front_right, is 0.3 % better) and a
/// geometric mean below 0.94.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn the_shipped_elastostatic_example_beats_the_rigid_run_on_the_held_out_placements() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = root.join("configs/mukca-panda2-elastic.yaml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let rigid: String = (text.lines())
        .filter(|l| !l.contains("elastic.*") && !l.contains("type: elastostatic"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(rigid.len() < text.len() && !rigid.contains("elastostatic,"));
    // in a temporary directory, the shipped config's data paths made absolute
    let shared = root.join("../shared").canonicalize().unwrap();
    let rigid = rigid.replace("../../shared/", &format!("{}/", shared.display()));
    let dir = tempfile::tempdir().unwrap();
    let rigid_cfg = dir.path().join("mukca-panda2-rigid.yaml");
    std::fs::write(&rigid_cfg, rigid).unwrap();
    let kincal = |args: &[&str]| crate::common::kincal_ok(args).0;
    let (ext_out, rigid_out) = (dir.path().join("ext"), dir.path().join("rigid"));
    kincal(&[
        "calibrate",
        cfg.to_str().unwrap(),
        "--quiet",
        "--out",
        ext_out.to_str().unwrap(),
    ]);
    kincal(&[
        "calibrate",
        rigid_cfg.to_str().unwrap(),
        "--quiet",
        "--out",
        rigid_out.to_str().unwrap(),
    ]);
    assert!(ext_out.join("extensions.yaml").exists());
    assert!(!rigid_out.join("extensions.yaml").exists());
    // extensions.yaml: every value is report.json's estimate (to 1e-12), none is float noise
    let ext: serde_json::Value =
        serde_yaml::from_str(&std::fs::read_to_string(ext_out.join("extensions.yaml")).unwrap())
            .unwrap();
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ext_out.join("report.json")).unwrap())
            .unwrap();
    let estimate = |name: &str| {
        (rep["parameters"].as_array().unwrap().iter())
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{name} not in report.json"))["estimate"]
            .as_f64()
            .unwrap()
    };
    let mut values = 0;
    for e in ext["extensions"].as_array().unwrap() {
        for p in e["parameters"].as_array().unwrap() {
            let name = format!(
                "{}.{}",
                e["name"].as_str().unwrap(),
                p["name"].as_str().unwrap()
            );
            let v = p["value"].as_f64().unwrap();
            assert!(v == 0.0 || v.abs() >= 1e-15, "{name}: float noise {v:e}");
            assert!(
                (v - estimate(&name)).abs() < 1e-12,
                "{name}: {v} vs report.json"
            );
            values += 1;
        }
    }
    assert!(values > 0, "extensions.yaml lists no parameter");
    let ext_model = format!("ext={}", ext_out.join("calibrated.urdf").display());
    let rigid_model = format!("rigid={}", rigid_out.join("calibrated.urdf").display());
    let json = kincal(&[
        "score",
        cfg.to_str().unwrap(),
        "--json",
        "--model",
        &ext_model,
        "--model",
        &rigid_model,
    ]);
    let j: serde_json::Value = serde_json::from_str(&json).unwrap();
    let rows = j["rows"].as_array().unwrap();
    let get = |m: &str, s: &str| {
        (rows.iter())
            .find(|r| r["model"] == m && r["set"] == s)
            .unwrap()["metrics"]["consistency"]
            .as_f64()
            .unwrap()
    };
    let held: Vec<&str> = (j["sets"].as_array().unwrap().iter())
        .filter_map(|s| s.as_str())
        .filter(|s| *s != "front_center")
        .collect();
    assert_eq!(held.len(), 8, "{held:?}");
    let (mut better, mut log) = (0, 0.0);
    for s in &held {
        let (e, r) = (get("ext", s), get("rigid", s));
        eprintln!(
            "{s:<12} rigid {:.4} mm, elastostatic {:.4} mm",
            r * 1e3,
            e * 1e3
        );
        better += usize::from(e < r);
        log += (e / r).ln();
    }
    let gm = (log / held.len() as f64).exp();
    eprintln!("better on {better}/8, geometric mean {gm:.3}");
    assert!(better >= 7 && gm < 0.94, "{better}/8, {gm}");
}

/// Issue 23, item 2: every single placement of both Pandas from the default TCP start (the
/// pivot calibration of the training placement, no `tool:` given), where a weakly determined
/// TCP was refused before: converged, not refused, and the estimate better than the nominal
/// URDF on every held-out placement (socket consistency). Measured 2026-12-23: 78 of 78
/// held-out placements better, worst ratio 0.378 (panda_2 high -> back_left; ratios printed),
/// so the guard is all of them.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn every_single_placement_from_the_pivot_start_is_published_and_beats_nominal_held_out() {
    let (mut better, mut total) = (0, 0);
    for robot in ["panda_1", "panda_2"] {
        let all = placements(robot);
        for train in &all {
            let eval: Vec<&str> = all
                .iter()
                .map(String::as_str)
                .filter(|p| p != train)
                .collect();
            let text = config(robot, &[train], &eval, "").replace("tool: {xyz: [0, 0, 0]}\n", "");
            assert!(!text.contains("tool:"), "the default TCP start: pivot");
            let (run, out) = run_config(&text);
            assert!(
                matches!(run.tool_start, calibrate::ToolStart::Pivot { .. }),
                "{robot}/{train}"
            );
            assert!(
                out.solution.status.is_converged(),
                "{robot}/{train}: {:?}",
                out.solution.status
            );
            assert!(out.refusal.is_none(), "{robot}/{train}: {:?}", out.refusal);
            let nk = run.problem.n_kin();
            let nominal = run.problem.model.params.nominals();
            for set in &run.evaluate {
                let before = evaluate_set(&run.problem.model, &nominal[..nk], set);
                let after = evaluate_set(&run.problem.model, &out.x[..nk], set);
                eprintln!(
                    "{robot}/{train} -> {}: consistency {:.4} -> {:.4} mm ({:.3}), weak TCP {}",
                    set.name,
                    before.consistency * 1e3,
                    after.consistency * 1e3,
                    after.consistency / before.consistency,
                    out.weak.iter().filter(|w| w.kept).count()
                );
                total += 1;
                better += usize::from(after.consistency < before.consistency);
            }
        }
    }
    assert_eq!(
        better, total,
        "{better} of {total} held-out placements better"
    );
}
