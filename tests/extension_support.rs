//! Model-extension parameters the data does not support are not exported silently: the
//! simulated elastostatic runs below (UR10e, laser tracker, payloads 0/5/10 kg) go through the
//! CLI, and every marked compliance (`status: fixed` — not identifiable, `status: at_bound`
//! — bounds too tight for the truth) must be named in the terminal, `report.md`,
//! `report.json` and marked in `extensions.yaml`, and `kincal compensate` must warn; a run
//! whose compliances are well identified must show none of it. The extension levers the weak
//! analysis uses are checked against central differences of the tool points.

use crate::common::UR10E_DH;
use crate::common::elastic::{self, COMPLIANCE, model, nominal_with_tcp};
use kincal::simulate::Rng;
use std::path::Path;
use std::process::Command;

const POSES: usize = 300;

/// Tracker CSV (joints rad, x y z mm, payload kg) of the nominal UR10e with the TCP and the
/// true compliances: `POSES` poses, each held with every payload.
fn write_tracker_data(path: &Path) {
    let model = model();
    let truth = nominal_with_tcp(&model);
    elastic::write_tracker_data(path, &model, &truth, POSES, true, &mut Rng::new(23));
}

/// A run config in `dir` with the elastostatic block on `joints` and extra parameter `rules`.
fn write_config(dir: &Path, name: &str, joints: &str, rules: &str) -> std::path::PathBuf {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = format!(
        "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\n{rules}measurements:\n  - {{name: tracker, type: tracker, file: tracker.csv, length_unit: mm}}\n  - {{name: elastic, type: elastostatic, joints: [{joints}]}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out-{name}}}\n"
    );
    let path = dir.join(format!("{name}.yaml"));
    std::fs::write(&path, cfg).unwrap();
    path
}

struct Outputs {
    stderr: String,
    md: String,
    json: serde_json::Value,
    /// `extensions.yaml`: parameter name -> (status, reason).
    marks: Vec<(String, String, Option<String>)>,
    compensate_stderr: String,
}

/// `kincal calibrate CFG`, then `kincal compensate` on its output directory.
fn calibrate(dir: &Path, cfg: &Path, name: &str) -> Outputs {
    let (_, stderr) = crate::common::kincal_ok(&["calibrate", cfg.to_str().unwrap()]);
    let od = dir.join(format!("out-{name}"));
    let md = std::fs::read_to_string(od.join("report.md")).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(od.join("report.json")).unwrap()).unwrap();
    let yaml: serde_json::Value =
        serde_yaml::from_str(&std::fs::read_to_string(od.join("extensions.yaml")).unwrap())
            .unwrap();
    let mut marks = Vec::new();
    for p in yaml["extensions"][0]["parameters"].as_array().unwrap() {
        marks.push((
            p["name"].as_str().unwrap().to_string(),
            p["status"]
                .as_str()
                .expect("a status per parameter")
                .to_string(),
            p["reason"].as_str().map(str::to_string),
        ));
    }
    // compensate: one target row (the first data row's joints)
    let model = model();
    let targets = dir.join("targets.csv");
    std::fs::write(
        &targets,
        format!(
            "{}\n0.3,-1.2,1.1,-0.8,1.4,0.2\n",
            model.joint_names.join(",")
        ),
    )
    .unwrap();
    let c = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .arg("compensate")
        .arg("--model")
        .arg(&od)
        .arg("--targets")
        .arg(&targets)
        .output()
        .unwrap();
    let compensate_stderr = String::from_utf8_lossy(&c.stderr).to_string();
    assert!(c.status.success(), "compensate failed: {compensate_stderr}");
    assert_eq!(String::from_utf8_lossy(&c.stdout).lines().count(), 2);
    Outputs {
        stderr,
        md,
        json,
        marks,
        compensate_stderr,
    }
}

fn json_warnings(v: &serde_json::Value) -> Vec<String> {
    (v["warnings"].as_array().unwrap().iter())
        .map(|w| w.as_str().unwrap().to_string())
        .collect()
}

/// A compliance that cannot be identified (shoulder pan: a vertical axis carries no gravity
/// torque in any pose) and one whose bounds are too tight for the truth (elbow: [0, 2.5e-7]
/// for a true 2.5e-6): both are named with the reason in all three outputs and marked in
/// extensions.yaml, compensate warns about both; the two well-determined ones are not.
#[test]
fn unsupported_compliances_are_warned_about_everywhere_and_marked() {
    let dir = tempfile::tempdir().unwrap();
    write_tracker_data(&dir.path().join("tracker.csv"));
    let cfg = write_config(
        dir.path(),
        "marked",
        "shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint",
        "  - {match: \"elastic.elbow_joint.compliance\", bounds: [0, 2.5e-7]}\n",
    );
    let o = calibrate(dir.path(), &cfg, "marked");
    let jw = json_warnings(&o.json);
    for (param, status, why) in [
        ("shoulder_pan_joint", "fixed", "not identifiable"),
        ("elbow_joint", "at_bound", "at its bound"),
    ] {
        let full = format!("elastic.{param}.compliance");
        let head = format!("`{full}` is marked `status: {status}`");
        let line = (o.stderr.lines())
            .find(|l| l.starts_with("warning: ") && l.contains(&head))
            .unwrap_or_else(|| panic!("no terminal warning {head}:\n{}", o.stderr));
        assert!(line.contains(why), "{line}");
        assert!(
            (o.md.lines()).any(|l| l.contains(&head) && l.contains(why)),
            "report.md lacks {head}"
        );
        assert!(
            jw.iter().any(|w| w.contains(&head) && w.contains(why)),
            "report.json lacks {head}: {jw:?}"
        );
        let (_, st, reason) = (o.marks.iter())
            .find(|m| m.0 == format!("{param}.compliance"))
            .unwrap();
        assert_eq!(st, status, "{param}");
        assert!(
            reason.as_deref().is_some_and(|r| r.contains(why)),
            "{reason:?}"
        );
        assert!(
            (o.compensate_stderr.lines())
                .any(|l| l.contains(&format!("`elastic.{param}.compliance`"))
                    && l.contains(&format!("status: {status}"))),
            "compensate does not warn about {param}:\n{}",
            o.compensate_stderr
        );
    }
    // the elbow's value is its bound
    let bound = o.json["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "elastic.elbow_joint.compliance");
    assert_eq!(bound.unwrap()["estimate"].as_f64(), Some(2.5e-7));
    for param in ["shoulder_lift_joint", "wrist_1_joint"] {
        let (_, st, reason) = (o.marks.iter())
            .find(|m| m.0 == format!("{param}.compliance"))
            .unwrap();
        assert_eq!(st, "estimated", "{param}: {reason:?}");
        assert!(reason.is_none());
        assert!(
            !o.stderr
                .contains(&format!("`elastic.{param}.compliance` is marked"))
        );
    }
}

/// The compliances of the loaded joints only: well identified, so no warning about model
/// extension parameters anywhere and every parameter `status: estimated` (recovered within
/// 5 %, so the absence of warnings is about good estimates).
#[test]
fn well_identified_compliances_give_no_warning() {
    let dir = tempfile::tempdir().unwrap();
    write_tracker_data(&dir.path().join("tracker.csv"));
    let cfg = write_config(
        dir.path(),
        "clean",
        "shoulder_lift_joint, elbow_joint, wrist_1_joint",
        "",
    );
    let o = calibrate(dir.path(), &cfg, "clean");
    let needle = "model extension parameter";
    assert!(!o.stderr.contains(needle), "{}", o.stderr);
    assert!(!o.md.contains(needle));
    assert!(!json_warnings(&o.json).iter().any(|w| w.contains(needle)));
    assert!(
        !o.compensate_stderr.contains("status:"),
        "{}",
        o.compensate_stderr
    );
    assert_eq!(o.marks.len(), 3);
    for (name, st, reason) in &o.marks {
        assert_eq!(st, "estimated", "{name}: {reason:?}");
    }
    for (j, c) in COMPLIANCE {
        let p = (o.json["parameters"].as_array().unwrap().iter())
            .find(|p| p["name"] == format!("elastic.{j}.compliance"))
            .unwrap();
        let x = p["estimate"].as_f64().unwrap();
        assert!(((x - c) / c).abs() < 0.05, "{j}: {x} vs truth {c}");
        assert_eq!(p["status"], "estimated");
    }
}

/// `normal::extension_levers` (the RMS tool-point motion per unit of each extension
/// parameter, from the pose Jacobian's extension columns) against central differences of the
/// tool points (`Problem::points_of`, which applies the extensions), at a point with nonzero
/// compliances.
#[test]
fn extension_levers_match_central_differences_of_the_tool_points() {
    let dir = tempfile::tempdir().unwrap();
    write_tracker_data(&dir.path().join("tracker.csv"));
    let cfg = write_config(
        dir.path(),
        "levers",
        "shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint",
        "",
    );
    let run = kincal::calibrate::prepare(&cfg, None).unwrap();
    let pr = &run.problem;
    let mut x = pr.params.values();
    let ext: Vec<usize> = (0..pr.params.len())
        .filter(|&i| pr.params.params[i].name.starts_with("elastic."))
        .collect();
    assert_eq!(ext.len(), 4);
    for (n, &i) in ext.iter().enumerate() {
        x[i] = 1e-6 * (n + 1) as f64;
    }
    let levers = kincal::normal::extension_levers(pr, &x);
    assert_eq!(levers.iter().map(|l| l.0).collect::<Vec<_>>(), ext);
    let rows: usize = pr.instances.iter().map(|i| i.q.len()).sum();
    for &(i, lever) in &levers {
        let h = 1e-7;
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[i] += h;
        xm[i] -= h;
        let mut s = 0.0;
        for k in 0..pr.instances.len() {
            for (a, b) in pr.points_of(k, &xp).iter().zip(pr.points_of(k, &xm)) {
                s += (0..3)
                    .map(|c| ((a[c] - b[c]) / (2.0 * h)).powi(2))
                    .sum::<f64>();
            }
        }
        let numeric = (s / rows as f64).sqrt();
        let name = &pr.params.params[i].name;
        eprintln!("{name}: lever {lever:.6e} m per rad/(N*m), central difference {numeric:.6e}");
        if name.contains("shoulder_pan") {
            // no gravity torque about a vertical axis
            assert!(
                lever < 1e-9 && numeric < 1e-6,
                "{name}: {lever} / {numeric}"
            );
        } else {
            assert!(lever > 1e-3, "{name}: {lever}");
            assert!(
                (lever - numeric).abs() < 1e-5 * lever,
                "{name}: {lever} vs {numeric}"
            );
        }
    }
}

/// The extension parameters go through the weak analysis like the kinematic ones: with a
/// tolerance below what the wrist-1 compliance's uncertainty moves the tool by (std x lever of
/// a first run, over 5), it is found weak (verdict `weak`, held at its start value 0 by the
/// default policy), marked `status: weak` with the weak analysis' reason, and warned about;
/// at the default tolerance it is not.
#[test]
fn extension_parameters_go_through_the_weak_analysis() {
    let dir = tempfile::tempdir().unwrap();
    write_tracker_data(&dir.path().join("tracker.csv"));
    let cfg = write_config(
        dir.path(),
        "weak",
        "shoulder_lift_joint, elbow_joint, wrist_1_joint",
        "",
    );
    let mut run = kincal::calibrate::prepare(&cfg, None).unwrap();
    let i = run
        .problem
        .params
        .index("elastic.wrist_1_joint.compliance")
        .unwrap();
    let first = kincal::calibrate::solve(&run, |_| {}).unwrap();
    assert!(first.weak.is_empty() && first.extension_marks.is_empty());
    let lever = (kincal::normal::extension_levers(&run.problem, &first.x).iter())
        .find(|l| l.0 == i)
        .unwrap()
        .1;
    let effect = first.std[i] * lever;
    eprintln!(
        "wrist 1 compliance: std {:.3e}, lever {lever:.3e}, effect {:.4} mm",
        first.std[i],
        effect * 1e3
    );
    assert!(effect.is_finite() && effect > 0.0 && effect < run.weak.tolerance);
    run.weak.tolerance = effect / 5.0;
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.weak.iter().any(|w| w.index == i), "{:?}", out.weak);
    assert!(matches!(
        out.verdicts[i],
        kincal::identify::Verdict::Weak(_)
    ));
    assert_eq!(out.x[i], 0.0, "held at its start value");
    let m = (out.extension_marks.iter())
        .find(|m| m.index == i)
        .expect("marked");
    assert_eq!(m.status, kincal::extension::Support::Weak);
    assert!(
        m.reason.starts_with("weak: the data determines it only to"),
        "{}",
        m.reason
    );
    assert!(
        (out.warnings.iter())
            .any(|w| w.contains("`elastic.wrist_1_joint.compliance` is marked `status: weak`")),
        "{:?}",
        out.warnings
    );
}
