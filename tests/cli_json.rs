//! Issue 15's must-shows for the CLI: `kincal convert robots/ur10e.dh.yaml --to urdf -o - | ...`
//! through a real pipe into another kincal (`convert -` reads stdin), and `--json` on every
//! command prints one valid JSON document on stdout (in a temporary copy of `configs/` and
//! `robots/`).

use std::path::Path;
use std::process::{Command, Stdio};

use kincal::model::DhModel;
use kincal::model::urdf::parse_urdf;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn kincal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kincal"))
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

fn workspace() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for d in ["configs", "robots"] {
        copy_dir(&Path::new(ROOT).join(d), &dir.path().join(d));
    }
    dir
}

/// `a | b`: the stdout of `a` is the stdin of `b` (an OS pipe, both running at once).
fn pipe(dir: &Path, a: &[&str], b: &[&str]) -> (bool, bool, Vec<u8>, String) {
    let mut first = kincal()
        .current_dir(dir)
        .args(a)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let second = kincal()
        .current_dir(dir)
        .args(b)
        .stdin(first.stdout.take().unwrap())
        .output()
        .unwrap();
    let ok_a = first.wait().unwrap().success();
    (
        ok_a,
        second.status.success(),
        second.stdout,
        String::from_utf8_lossy(&second.stderr).into_owned(),
    )
}

fn qs() -> Vec<Vec<f64>> {
    (0..20)
        .map(|k| {
            (0..6)
                .map(|j| ((k * 6 + j) as f64 * 0.77).sin() * 2.5)
                .collect()
        })
        .collect()
}

/// `kincal convert robots/ur10e.dh.yaml --to urdf -o - | kincal convert - --to dh -o -`: the
/// DH table comes back with the same FK (1e-12 m); and a UR URDF piped into
/// `--to ur-kinematics` gives the same file as from the file itself.
#[test]
fn convert_to_stdout_pipes_into_convert_from_stdin() {
    let dir = workspace();
    let (ok_a, ok_b, out, err) = pipe(
        dir.path(),
        &["convert", "robots/ur10e.dh.yaml", "--to", "urdf", "-o", "-"],
        &["convert", "-", "--to", "dh", "-o", "-"],
    );
    assert!(ok_a && ok_b, "{err}");
    let back = dir.path().join("back.dh.yaml");
    std::fs::write(&back, &out).unwrap();
    let a = DhModel::load(&dir.path().join("robots/ur10e.dh.yaml"))
        .unwrap()
        .to_chain();
    let b = DhModel::load(&back).unwrap().to_chain();
    for q in qs() {
        let d = (a.tip_pose(&q).translation.vector - b.tip_pose(&q).translation.vector).norm();
        assert!(d < 1e-12, "FK differs by {d} m");
    }
    // The URDF on the pipe is a URDF of the same robot.
    let urdf = kincal()
        .current_dir(dir.path())
        .args(["convert", "robots/ur10e.dh.yaml", "--to", "urdf", "-o", "-"])
        .output()
        .unwrap();
    let chain = parse_urdf(&String::from_utf8_lossy(&urdf.stdout), "stdout", None, None)
        .unwrap()
        .chain;
    for q in qs() {
        let d = (a.tip_pose(&q).translation.vector - chain.tip_pose(&q).translation.vector).norm();
        assert!(d < 1e-12, "FK differs by {d} m");
    }
    // UR URDF on stdin -> kinematics file; the same as from the file.
    let (ok_a, ok_b, piped, err) = pipe(
        dir.path(),
        &["convert", "robots/ur10e.urdf", "--to", "dh", "-o", "-"],
        &["convert", "-", "--to", "urdf", "-o", "-"],
    );
    assert!(ok_a && ok_b, "{err}");
    assert!(String::from_utf8_lossy(&piped).contains("<robot"));
    let mut child = kincal()
        .current_dir(dir.path())
        .args(["convert", "-", "--to", "ur-kinematics", "-o", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    {
        use std::io::Write;
        let text = std::fs::read(dir.path().join("robots/ur10e.urdf")).unwrap();
        child.stdin.take().unwrap().write_all(&text).unwrap();
    }
    let from_stdin = child.wait_with_output().unwrap();
    let from_file = kincal()
        .current_dir(dir.path())
        .args([
            "convert",
            "robots/ur10e.urdf",
            "--to",
            "ur-kinematics",
            "-o",
            "-",
        ])
        .output()
        .unwrap();
    assert!(from_stdin.status.success() && from_file.status.success());
    assert_eq!(from_stdin.stdout, from_file.stdout);
    // Garbage on stdin: an error naming <stdin>, not a temporary file.
    let mut child = kincal()
        .args(["convert", "-", "--to", "dh", "-o", "-"])
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    {
        use std::io::Write;
        child
            .stdin
            .take()
            .unwrap()
            .write_all(b"<robot name='x'><joint/></robot>")
            .unwrap();
    }
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("<stdin>") && !err.contains("/tmp"), "{err}");
}

/// Every command with `--json`: exit 0 and stdout is exactly one JSON document (progress and
/// notes go to stderr). `convert --json -o -` is refused (both would use stdout).
#[test]
fn json_on_every_command_is_one_json_document() {
    let dir = workspace();
    let out = |p: &str| dir.path().join(p).display().to_string();
    let calibrated = out("out/cal/calibrated.dh.yaml");
    // cross-validate: the shipped data as three placements (one probe-point measurement each).
    let csv = std::fs::read_to_string(dir.path().join("configs/data/ur10e-probe.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    let mut cv = String::from(
        "robot: {dh: ../robots/ur10e.dh.yaml}\nunits: {length: mm, angle: deg}\ntool: {init: pivot}\nmeasurements:\n",
    );
    for k in 0..3 {
        let rows: Vec<&str> = csv
            .lines()
            .filter(|l| l.starts_with(&format!("p{k},")))
            .collect();
        assert!(rows.len() > 10);
        std::fs::write(
            dir.path().join(format!("configs/data/p{k}.csv")),
            format!("{header}\n{}\n", rows.join("\n")),
        )
        .unwrap();
        cv.push_str(&format!(
            "  - {{name: m{k}, type: probe-point, file: data/p{k}.csv}}\n"
        ));
    }
    std::fs::write(dir.path().join("configs/cv.yaml"), cv).unwrap();
    // compensate: joint targets (the first rows of the shipped data, joint columns only).
    let joints: Vec<&str> = header.split(',').skip(1).collect();
    let targets: Vec<String> = csv
        .lines()
        .skip(1)
        .take(3)
        .map(|l| l.split(',').skip(1).collect::<Vec<_>>().join(","))
        .collect();
    std::fs::write(
        dir.path().join("configs/data/targets.csv"),
        format!("{}\n{}\n", joints.join(","), targets.join("\n")),
    )
    .unwrap();
    let commands: Vec<Vec<String>> = vec![
        vec!["check".into(), "configs/ur10e-fixed-point.yaml".into()],
        vec![
            "calibrate".into(),
            "configs/ur10e-fixed-point.yaml".into(),
            "--out".into(),
            out("out/cal"),
        ],
        vec![
            "simulate".into(),
            "configs/sim/ur10e-paper.yaml".into(),
            "--out".into(),
            out("out/sim"),
        ],
        vec![
            "plan".into(),
            "configs/plan-ur10e.yaml".into(),
            "--out".into(),
            out("out/plan"),
        ],
        vec![
            "convert".into(),
            "robots/ur10e.dh.yaml".into(),
            "--to".into(),
            "urdf".into(),
            "-o".into(),
            out("out/x.urdf"),
        ],
        vec!["plugins".into()],
        vec![
            "compensate".into(),
            "--model".into(),
            out("out/cal"),
            "--targets".into(),
            "configs/data/targets.csv".into(),
        ],
        vec![
            "cross-validate".into(),
            "configs/cv.yaml".into(),
            "--out".into(),
            out("out/cv"),
        ],
        vec![
            "score".into(),
            "configs/ur10e-fixed-point.yaml".into(),
            "--model".into(),
            "nominal=robots/ur10e.dh.yaml".into(),
            "--model".into(),
            format!("calibrated={calibrated}"),
        ],
        vec![
            "validate".into(),
            "--data".into(),
            "configs/data/ur10e-validation.csv".into(),
            "--length-unit".into(),
            "mm".into(),
            "--tool".into(),
            "0,0,150".into(),
            "--model".into(),
            "nominal=robots/ur10e.dh.yaml".into(),
            "--model".into(),
            format!("calibrated={calibrated}"),
        ],
    ];
    let mut seen = Vec::new();
    for args in &commands {
        let o = kincal()
            .current_dir(dir.path())
            .arg("--json")
            .args(args)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{args:?}: {stderr}");
        let v: serde_json::Value = serde_json::from_str(&stdout)
            .unwrap_or_else(|e| panic!("{args:?}: not one JSON document ({e}):\n{stdout}"));
        assert!(v.is_object(), "{args:?}: {v}");
        seen.push(args[0].clone());
    }
    // Every subcommand of `kincal --help` is covered.
    let help = kincal().arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    let listed: Vec<String> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|c| c != "help")
        .collect();
    assert!(listed.len() >= 9, "{help}");
    for c in &listed {
        assert!(seen.contains(c), "`{c}` has no --json case");
    }
    let o = kincal()
        .current_dir(dir.path())
        .args([
            "--json",
            "convert",
            "robots/ur10e.dh.yaml",
            "--to",
            "urdf",
            "-o",
            "-",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && o.stdout.is_empty());
}
