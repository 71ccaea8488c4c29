//! A calibrated URDF input is exported as the user's file with only calibrated numbers
//! changed (plus the TCP joint), and reloading it reproduces the calibrated FK.

use kincal::calibrate;
use kincal::simulate::Rng;
use std::path::Path;
use std::process::Command;

/// The text with every number replaced by `#`: equal skeletons = only numbers changed.
fn skeleton(text: &str) -> String {
    let mut out = String::new();
    let mut in_num = false;
    for c in text.chars() {
        let continues = in_num && (c == '.' || c == 'e' || c == '-' || c == '+');
        if c.is_ascii_digit() || continues {
            if !in_num {
                if out.ends_with('-') {
                    out.pop(); // the sign belongs to the number
                }
                out.push('#');
            }
            in_num = true;
        } else {
            in_num = false;
            out.push(c);
        }
    }
    out
}

#[test]
fn calibrated_urdf_changes_only_numbers_and_reloads_to_the_calibrated_fk() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root.join("robots/ur10e.urdf"),
        dir.path().join("ur10e.urdf"),
    )
    .unwrap();
    let spec = dir.path().join("spec.yaml");
    std::fs::write(&spec, "robot: {urdf: ur10e.urdf, tip: tool0}\nmodel: full\nunits: {length: mm, angle: deg}\ntruth: {length: 0.3, angle: 0.03}\ntool: [1, 2, 130]\npoints: 4\nposes_per_point: 15\norientation_spread: 50\npointing_noise: 0.01\nseed: 21\n").unwrap();
    let sim = dir.path().join("sim");
    let st = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args([
            "--quiet",
            "simulate",
            spec.to_str().unwrap(),
            "--out",
            sim.to_str().unwrap(),
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let run = calibrate::prepare(&sim.join("config.yaml"), Some(&dir.path().join("out"))).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    kincal::report::write_outputs(&run, &out, &run.out_dir).unwrap();
    let input = std::fs::read_to_string(sim.join("robot.urdf")).unwrap();
    let output = std::fs::read_to_string(dir.path().join("out/calibrated.urdf")).unwrap();
    assert_ne!(input, output, "calibrated numbers must change");
    // Only numbers differ, apart from the TCP joint and link added before </robot>.
    let tcp_start = output
        .find("<joint name=\"tool0_tcp_joint\"")
        .expect("the TCP joint is added");
    let end = output.rfind("</robot>").unwrap();
    let without_tcp = format!("{}{}", &output[..tcp_start], &output[end..]);
    let input_trimmed = format!(
        "{}{}",
        &input[..input.rfind("</robot>").unwrap()],
        "</robot>"
    );
    assert_eq!(
        skeleton(without_tcp.trim_end()).replace(char::is_whitespace, ""),
        skeleton(input_trimmed.trim_end()).replace(char::is_whitespace, "")
    );
    for keep in ["<transmission", "<gazebo", "<!--"] {
        assert_eq!(
            input.matches(keep).count(),
            output.matches(keep).count(),
            "{keep} kept"
        );
    }
    // Reload: the tool point of the calibrated URDF equals the calibrated model's.
    let back = kincal::model::urdf::load_urdf(
        &dir.path().join("out/calibrated.urdf"),
        None,
        Some("tool0_tcp"),
    )
    .unwrap();
    let nk = run.problem.n_kin();
    let prep = run.problem.model.prepare(&out.x[..nk]);
    let mut rng = Rng::new(3);
    for _ in 0..50 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-3.0, 3.0)).collect();
        let a = prep.pose(&q).position;
        let b = back.chain.tip_pose(&q).translation.vector;
        assert!((a - b).norm() < 1e-12, "{a} vs {b}");
    }
}

#[test]
fn convert_dh_to_urdf_and_back_keeps_the_kinematics() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let urdf = dir.path().join("ur10e.urdf");
    let back = dir.path().join("ur10e.dh.yaml");
    let bin = env!("CARGO_BIN_EXE_kincal");
    assert!(
        Command::new(bin)
            .args([
                "convert",
                root.join("robots/ur10e.dh.yaml").to_str().unwrap(),
                "--to",
                "urdf",
                "-o",
                urdf.to_str().unwrap()
            ])
            .status()
            .unwrap()
            .success()
    );
    assert!(
        Command::new(bin)
            .args([
                "convert",
                urdf.to_str().unwrap(),
                "--to",
                "dh",
                "-o",
                back.to_str().unwrap()
            ])
            .status()
            .unwrap()
            .success()
    );
    let a = kincal::model::DhModel::load(&root.join("robots/ur10e.dh.yaml"))
        .unwrap()
        .to_chain();
    let u = kincal::model::urdf::load_urdf(&urdf, None, None)
        .unwrap()
        .chain;
    let b = kincal::model::DhModel::load(&back).unwrap();
    for (ra, rb) in kincal::model::DhModel::load(&root.join("robots/ur10e.dh.yaml"))
        .unwrap()
        .rows
        .iter()
        .zip(&b.rows)
    {
        assert_eq!(ra.name, rb.name);
        for (x, y) in [
            (ra.theta, rb.theta),
            (ra.d, rb.d),
            (ra.a, rb.a),
            (ra.alpha, rb.alpha),
        ] {
            assert!((x - y).abs() < 1e-12, "{}: {x} vs {y}", ra.name);
        }
    }
    let b = b.to_chain();
    let mut rng = Rng::new(1);
    for _ in 0..50 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-3.0, 3.0)).collect();
        let (pa, pu, pb) = (a.tip_pose(&q), u.tip_pose(&q), b.tip_pose(&q));
        assert!((pa.translation.vector - pu.translation.vector).norm() < 1e-12);
        assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-12);
    }
    // Bad input: a clear error naming the file, non-zero exit.
    let o = Command::new(bin)
        .args([
            "convert",
            "nothere.dh.yaml",
            "--to",
            "urdf",
            "-o",
            urdf.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("nothere.dh.yaml"));
}

// ---------------------------------------------------------------------------------------
// Exports round to what they mean (issue 23, item 6): no float noise, every number parses back
// within 1e-12, and a patched URDF differs from its input only where a parameter changed.

/// Every number of `text` (attribute values, YAML, JSON) whose magnitude is positive but below
/// `below`: float noise a writer should have written as 0.
fn noise(text: &str, below: f64) -> Vec<String> {
    let mut out = Vec::new();
    let mut tok = String::new();
    for c in text.chars().chain(std::iter::once(' ')) {
        if c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '-' | '+') {
            tok.push(c);
            continue;
        }
        if let Ok(v) = tok.parse::<f64>()
            && v != 0.0
            && v.abs() < below
        {
            out.push(tok.clone());
        }
        tok.clear();
    }
    out
}

/// Runs `kincal --quiet calibrate CFG --out OUT`, asserting exit 0.
fn calibrate_cli(cfg: &Path, out: &Path) {
    let o = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["--quiet", "calibrate"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// report.json's parameters: name -> (nominal, estimate).
fn report_params(out: &Path) -> std::collections::HashMap<String, (f64, f64)> {
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let rows = rep["parameters"].as_array().unwrap();
    rows.iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_string(),
                (
                    p["nominal"].as_f64().unwrap(),
                    p["estimate"].as_f64().unwrap(),
                ),
            )
        })
        .collect()
}

/// The `full` model's parameters behind each attribute of a movable joint's `<origin>`.
const XYZ_PARAMS: [&str; 3] = ["x", "y", "z"];
const RPY_PARAMS: [&str; 4] = ["roll", "pitch", "yaw", "offset"];

/// `text` with the values of the `<origin>` attributes `masked(joint, attribute)` says replaced
/// by `#`, and the names of those that were masked.
fn mask_origins(text: &str, masked: &dyn Fn(&str, &str) -> bool) -> String {
    let doc = roxmltree::Document::parse(text).unwrap();
    let mut ranges = Vec::new();
    for j in doc
        .root_element()
        .children()
        .filter(|n| n.has_tag_name("joint"))
    {
        let name = j.attribute("name").unwrap();
        let Some(o) = j.children().find(|n| n.has_tag_name("origin")) else {
            continue;
        };
        for a in ["xyz", "rpy"] {
            if masked(name, a)
                && let Some(at) = o.attribute_node(a)
            {
                ranges.push(at.range_value());
            }
        }
    }
    ranges.sort_by_key(|r| r.start);
    let mut out = String::new();
    let mut at = 0;
    for r in ranges {
        out.push_str(&text[at..r.start]);
        out.push('#');
        at = r.end;
    }
    out.push_str(&text[at..]);
    out
}

/// The `<origin>` attribute `attr` of joint `joint` in `text`.
fn origin_attr(text: &str, joint: &str, attr: &str) -> Option<String> {
    let doc = roxmltree::Document::parse(text).unwrap();
    let j = doc
        .root_element()
        .children()
        .find(|n| n.has_tag_name("joint") && n.attribute("name") == Some(joint))?;
    let o = j.children().find(|n| n.has_tag_name("origin"))?;
    o.attribute(attr).map(str::to_string)
}

/// The checks of a `full`-model run on URDF `input` (chain `base` -> `tip`) whose outputs are
/// in `out`: calibrated.urdf is the input byte for byte except the `<origin>` attributes of the
/// joints whose parameters changed (by more than 1e-15 in report.json) and the TCP joint;
/// no number in it is float noise; its joint origins are the report's estimates applied to the
/// input's (`origin * T(x, y, z) * Rz(yaw) Ry(pitch) Rx(roll) * R(axis, offset)`) to 1e-12.
/// Returns the number of attributes that changed.
fn check_patched(input: &Path, base: Option<&str>, tip: &str, out: &Path) -> usize {
    let params = report_params(out);
    let moved = |p: &str| params.get(p).is_some_and(|(n, e)| (e - n).abs() > 1e-15);
    let src = kincal::model::urdf::load_urdf(input, base, Some(tip)).unwrap();
    let movable: Vec<&str> = src.movable.iter().map(|m| m.name.as_str()).collect();
    let changes = |joint: &str, attr: &str| {
        movable.contains(&joint)
            && match attr {
                "xyz" => XYZ_PARAMS.iter().any(|s| moved(&format!("{joint}.{s}"))),
                _ => RPY_PARAMS.iter().any(|s| moved(&format!("{joint}.{s}"))),
            }
    };
    let before = std::fs::read_to_string(input).unwrap();
    let after = std::fs::read_to_string(out.join("calibrated.urdf")).unwrap();
    assert_eq!(noise(&after, 1e-12), Vec::<String>::new(), "float noise");
    // the TCP joint and link, added before </robot>, are the only new text
    let tcp = format!("<joint name=\"{tip}_tcp_joint\"");
    assert!(!before.contains(&tcp));
    let start = after.find(&tcp).expect("the TCP joint is added");
    let start = after[..start].rfind('\n').map_or(0, |i| i + 1);
    let link = format!("<link name=\"{tip}_tcp\"/>\n");
    let end = start + after[start..].find(&link).unwrap() + link.len();
    let without_tcp = format!("{}{}", &after[..start], &after[end..]);
    assert_eq!(
        mask_origins(&without_tcp, &changes),
        mask_origins(&before, &changes),
        "calibrated.urdf may differ from its input only in the origins of changed parameters"
    );
    let mut n = 0;
    for j in &movable {
        for a in ["xyz", "rpy"] {
            if changes(j, a) {
                n += 1;
                assert_ne!(
                    origin_attr(&before, j, a),
                    origin_attr(&after, j, a),
                    "{j} {a}: its parameters changed, the file must say so"
                );
            }
        }
    }
    // every number parses back: the reloaded origins are the estimates' to 1e-12
    let back =
        kincal::model::urdf::load_urdf(&out.join("calibrated.urdf"), base, Some(tip)).unwrap();
    let est = |j: &str, s: &str| params.get(&format!("{j}.{s}")).map_or(0.0, |p| p.1);
    for (k, m) in src.movable.iter().enumerate() {
        let j = m.name.as_str();
        let corr = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(est(j, "x"), est(j, "y"), est(j, "z")),
            nalgebra::UnitQuaternion::from_euler_angles(
                est(j, "roll"),
                est(j, "pitch"),
                est(j, "yaw"),
            ),
        );
        let axis = nalgebra::Unit::new_normalize(src.chain.joints[k].axis);
        let off = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            nalgebra::UnitQuaternion::from_axis_angle(&axis, est(j, "offset")),
        );
        let want = m.own_origin * corr * off;
        let got = back.movable[k].own_origin;
        let dt = (want.translation.vector - got.translation.vector).norm();
        let dr = want.rotation.angle_to(&got.rotation);
        assert!(dt < 1e-12 && dr < 1e-12, "{j}: {dt:e} m, {dr:e} rad");
    }
    let xyz = origin_attr(&after, &format!("{tip}_tcp_joint"), "xyz").unwrap();
    let tcp: Vec<f64> = xyz.split(' ').map(|v| v.parse().unwrap()).collect();
    for (c, s) in ["x", "y", "z"].iter().enumerate() {
        let t = params[&format!("tool.{s}")].1;
        assert!((tcp[c] - t).abs() < 1e-12, "tool.{s}: {} vs {t}", tcp[c]);
    }
    n
}

/// The shipped UR10e URDF with the shipped probe data, `full` model, through the CLI.
#[test]
fn a_calibrated_urdf_differs_from_its_input_only_where_a_parameter_changed() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("ur10e.urdf");
    std::fs::copy(root.join("robots/ur10e.urdf"), &input).unwrap();
    std::fs::copy(
        root.join("configs/data/ur10e-probe.csv"),
        dir.path().join("probe.csv"),
    )
    .unwrap();
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        "robot: {urdf: ur10e.urdf, tip: tool0}\nmodel: full\ntool: {init: pivot}\nparameters:\n  - {match: \"*\", status: identify}\nmeasurements:\n  - {name: points, type: probe-point, file: probe.csv}\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    calibrate_cli(&cfg, &out);
    let changed = check_patched(&input, None, "tool0", &out);
    // some attributes change, not all of the 12 (the held and unidentifiable ones stay)
    assert!((1..12).contains(&changed), "{changed} attributes changed");
    // ur_kinematics.yaml: the reloaded URDF's own origins, to 1e-12
    let k =
        kincal::model::ur_kinematics::UrKinematics::load(&out.join("ur_kinematics.yaml")).unwrap();
    let back =
        kincal::model::urdf::load_urdf(&out.join("calibrated.urdf"), None, Some("tool0")).unwrap();
    let want = kincal::model::ur_kinematics::UrKinematics::from_urdf(&back).unwrap();
    for (a, b) in k
        .origins
        .iter()
        .flatten()
        .zip(want.origins.iter().flatten())
    {
        assert!((a - b).abs() < 1e-12, "ur_kinematics.yaml {a} vs {b}");
    }
    let text = std::fs::read_to_string(out.join("ur_kinematics.yaml")).unwrap();
    assert_eq!(
        noise(&text, 1e-15),
        Vec::<String>::new(),
        "ur_kinematics.yaml"
    );
}

/// The shipped real-data example (`configs/mukca-panda1-front.yaml`, the Panda URDF of the
/// MUKCa data, `full` model), as a user runs it.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn the_shipped_panda_example_changes_only_the_origins_of_changed_parameters() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    calibrate_cli(&root.join("configs/mukca-panda1-front.yaml"), &out);
    let input = root.join("../shared/data/mukca/urdf/panda.urdf");
    let changed = check_patched(&input, Some("panda_link0"), "ball_link", &out);
    assert!((1..14).contains(&changed), "{changed} attributes changed");
}

/// A DH run (the shipped UR10e example): the generated calibrated.urdf and calibrated.dh.yaml
/// carry no float noise, the table is report.json's estimates to 1e-12 and the URDF its FK.
#[test]
fn a_dh_run_exports_no_float_noise_and_every_number_parses_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    calibrate_cli(&root.join("configs/ur10e-fixed-point.yaml"), &out);
    for f in ["calibrated.urdf", "calibrated.dh.yaml", "report.json"] {
        let text = std::fs::read_to_string(out.join(f)).unwrap();
        assert_eq!(noise(&text, 1e-15), Vec::<String>::new(), "{f}");
    }
    let urdf = std::fs::read_to_string(out.join("calibrated.urdf")).unwrap();
    assert_eq!(noise(&urdf, 1e-12), Vec::<String>::new(), "calibrated.urdf");
    let params = report_params(&out);
    let dh = kincal::model::DhModel::load(&out.join("calibrated.dh.yaml")).unwrap();
    for r in &dh.rows {
        for (s, v) in [
            ("theta", r.theta),
            ("d", r.d),
            ("a", r.a),
            ("alpha", r.alpha),
        ] {
            let e = params[&format!("{}.{s}", r.name)].1;
            assert!((v - e).abs() < 1e-12, "{}.{s}: {v} vs {e}", r.name);
        }
    }
    let tool = dh.tool.unwrap();
    for (c, s) in ["x", "y", "z"].iter().enumerate() {
        let e = params[&format!("tool.{s}")].1;
        assert!((tool[c] - e).abs() < 1e-12, "tool.{s}");
    }
    let chain = dh.to_chain();
    let back = kincal::model::urdf::load_urdf(&out.join("calibrated.urdf"), None, Some("tcp"))
        .unwrap()
        .chain;
    let mut rng = Rng::new(4);
    for _ in 0..50 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-3.0, 3.0)).collect();
        let a = chain.tip_pose(&q) * nalgebra::Point3::from(tool);
        let b = back.tip_pose(&q).translation.vector;
        assert!((a.coords - b).norm() < 1e-12, "{a} vs {b}");
    }
}

/// A joint origin written `rpy="0 0 4.71238898038469"` (3 pi / 2) whose roll changes: only the
/// roll number is rewritten; the yaw stays `4.71238898038469` (not the same rotation's
/// `-1.5707963267948966`), the pitch `0`, the `xyz` and every other joint as written, also
/// where the recomputed origins carry float noise.
#[test]
fn patching_rewrites_only_the_numbers_that_changed_and_keeps_the_files_angle_form() {
    let text = r#"<robot name="r">
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 4.71238898038469"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <link name="l1"/>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0.0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <link name="l2"/>
  <joint name="tip_joint" type="fixed">
    <parent link="l2"/><child link="tip"/><origin xyz="0.1 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
"#;
    let src = kincal::model::urdf::parse_urdf(text, "r.urdf", None, Some("tip")).unwrap();
    let mut cal = src.chain.clone();
    let turn = |axis: nalgebra::Unit<nalgebra::Vector3<f64>>, a: f64| {
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            nalgebra::UnitQuaternion::from_axis_angle(&axis, a),
        )
    };
    cal.joints[0].origin *= turn(nalgebra::Vector3::x_axis(), 1e-3);
    // float noise of a recomputed origin: not a change
    cal.joints[1].origin *= turn(nalgebra::Vector3::z_axis(), 3e-17);
    cal.joints[1].origin.translation.vector.y += 1e-20;
    let out = kincal::model::urdf::patch_urdf(&src, &cal, None).unwrap();
    let rpy = origin_attr(&out, "j1", "rpy").unwrap();
    let roll: f64 = rpy
        .strip_suffix(" 0 4.71238898038469")
        .unwrap_or_else(|| panic!("pitch or yaw rewritten: {rpy}"))
        .parse()
        .unwrap();
    assert!((roll - 1e-3).abs() < 1e-15, "{rpy}");
    let j1 = format!("rpy=\"{rpy}\"");
    assert_eq!(
        out.replacen(&j1, r#"rpy="0 0 4.71238898038469""#, 1),
        text,
        "only j1's roll may change"
    );
    let back = kincal::model::urdf::parse_urdf(&out, "r.urdf", None, Some("tip")).unwrap();
    for (a, b) in back.chain.joints.iter().zip(&cal.joints) {
        assert!(a.origin.rotation.angle_to(&b.origin.rotation) < 1e-15);
        assert!((a.origin.translation.vector - b.origin.translation.vector).norm() < 1e-15);
    }
}
