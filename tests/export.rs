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
