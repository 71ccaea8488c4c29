//! `kincal compensate --nominal`: joint targets of the nominal model become joint commands
//! that put the calibrated robot's tool where the nominal model meant.

use kincal::compensate::{Compensator, Nominal};
use kincal::simulate::Rng;
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Calibrate the shipped example and write its outputs into a temporary directory.
fn calibrated() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let run =
        kincal::calibrate::prepare(&root().join("configs/ur10e-fixed-point.yaml"), None).unwrap();
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    let outdir = dir.path().join("out");
    std::fs::create_dir_all(&outdir).unwrap();
    for (name, bytes) in kincal::report::render(&run, &out, "test").unwrap().files {
        std::fs::write(outdir.join(name), bytes).unwrap();
    }
    (dir, outdir)
}

#[test]
fn nominal_joint_targets_are_reached_on_the_calibrated_model() {
    let (dir, outdir) = calibrated();
    let comp = Compensator::load(&outdir, None, None).unwrap();
    let nominal_file = root().join("robots/ur10e.dh.yaml");
    // the tool the programs were taught with: the calibrated TCP (so that what is compensated
    // is the arm's geometry)
    let tp = comp.model.tool_params;
    let tool = [comp.x[tp[0]], comp.x[tp[1]], comp.x[tp[2]]];
    let nominal = Nominal::load(
        &nominal_file,
        Some(tool),
        None,
        None,
        &comp.model.joint_names,
    )
    .unwrap();
    // the nominal model's tool pose, independently: the file loaded for validation with the TCP
    let check = kincal::validate::load_model(
        &nominal_file,
        &kincal::validate::Options {
            tool: Some(tool.into()),
            ..Default::default()
        },
    )
    .unwrap();
    let check_prep = check.model.prepare(&check.params);
    let nk = comp.model.n_params();
    let cal = comp.model.prepare(&comp.x[..nk]);
    let mut rng = Rng::new(41);
    let mut rows = String::from(&comp.model.joint_names.join(","));
    rows.push('\n');
    let mut qs = Vec::new();
    for _ in 0..10 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.0, 2.0)).collect();
        let cells: Vec<String> = q.iter().map(|v| format!("{v:.15}")).collect();
        rows.push_str(&cells.join(","));
        rows.push('\n');
        qs.push(q);
    }
    let targets = dir.path().join("targets.csv");
    std::fs::write(&targets, rows).unwrap();
    let csv = kincal::compensate::run(
        &outdir,
        &targets,
        None,
        None,
        None,
        Some((&nominal_file, Some(tool))),
    )
    .unwrap();
    let mut worst: f64 = 0.0;
    let mut moved: f64 = 0.0;
    let mut uncompensated: f64 = 0.0;
    for (q, line) in qs.iter().zip(csv.lines().skip(1)) {
        let cmd: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        let goal = check_prep.pose(q);
        let got = cal.pose(&cmd);
        worst = worst.max((got.position - goal.position).norm());
        worst = worst.max((got.rotation - goal.rotation).norm() * 1.0);
        uncompensated = uncompensated.max((cal.pose(q).position - goal.position).norm());
        let same = nominal.target(q, false);
        assert!((same.position - goal.position).norm() < 1e-12);
        moved = moved.max(
            q.iter()
                .zip(&cmd)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max),
        );
    }
    eprintln!(
        "nominal targets: worst miss {worst:.2e} (m / rotation norm), uncompensated {:.3} mm, \
         largest joint change {moved:.2e} rad",
        uncompensated * 1e3
    );
    assert!(worst < 1e-8, "{worst}");
    assert!(
        uncompensated > 1e-4,
        "the calibrated robot differs: {uncompensated}"
    );
    assert!(moved > 1e-5, "{moved}");
}

#[test]
fn a_nominal_model_without_a_tcp_or_with_other_joints_is_refused() {
    let (_dir, outdir) = calibrated();
    let comp = Compensator::load(&outdir, None, None).unwrap();
    let ur = root().join("robots/ur10e.dh.yaml");
    let e = Nominal::load(&ur, None, None, None, &comp.model.joint_names)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("defines no TCP") && e.contains("--tool"), "{e}");
    let iiwa = root().join("robots/iiwa14.urdf");
    let e = Nominal::load(&iiwa, Some([0.0; 3]), None, None, &comp.model.joint_names)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("not the calibrated model's"), "{e}");
    let e = Nominal::load(&ur, Some([f64::NAN, 0.0, 0.0]), None, None, &[])
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--tool"), "{e}");
}

const JOINTS: &str =
    "shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint";

/// A calibration result written by hand: the nominal UR10e as `calibrated.dh.yaml` and, with
/// `amplitude`, an `extensions.yaml` of first-order joint harmonics of that amplitude (rad) on
/// the shoulder lift and elbow joints.
fn hand_result(amplitude: Option<f64>) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root().join("robots/ur10e.dh.yaml"),
        dir.path().join("calibrated.dh.yaml"),
    )
    .unwrap();
    if let Some(a) = amplitude {
        let mut params = String::new();
        for j in ["shoulder_lift_joint", "elbow_joint"] {
            params.push_str(&format!(
                "      - {{name: {j}.sin1, unit: rad, value: {a}}}\n      - {{name: {j}.cos1, unit: rad, value: {}}}\n",
                a / 2.0
            ));
        }
        std::fs::write(
            dir.path().join("extensions.yaml"),
            format!(
                "run_id: test\nextensions:\n  - name: harm\n    type: joint-harmonics\n    base_dir: {}\n    config: {{joints: [shoulder_lift_joint, elbow_joint], orders: [1]}}\n    parameters:\n{params}",
                dir.path().display()
            ),
        )
        .unwrap();
    }
    dir
}

/// `kincal compensate --model DIR --targets DIR/targets.csv ARGS` with `targets`: exit code,
/// stdout, stderr.
fn compensate(dir: &Path, targets: &str, args: &[&str]) -> (Option<i32>, String, String) {
    let file = dir.join("targets.csv");
    std::fs::write(&file, targets).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .arg("compensate")
        .arg("--model")
        .arg(dir)
        .arg("--targets")
        .arg(&file)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Regression (issue 23): with large joint-harmonic amplitudes the fixed point `q <- q_link -
/// dq(q)` does not converge, and compensate printed commands that put the tool far (1,131 mm
/// in the report) from the target, exit 0. Every command is now checked by forward kinematics:
/// the row is refused with its line and the miss, and nothing is printed. Small amplitudes
/// still give commands that reach the target.
#[test]
fn a_compensation_that_misses_the_target_is_refused_with_its_line() {
    let rows = format!("{JOINTS}\n0.3,-1.2,1.1,-0.8,1.4,0.2\n0.1,-1.0,1.3,-0.5,1.2,0.4\n");
    let big = hand_result(Some(1.5));
    let (code, out, err) = compensate(big.path(), &rows, &[]);
    eprintln!("{err}");
    assert_eq!(code, Some(1), "{out}\n{err}");
    assert!(out.is_empty(), "nothing is printed: {out}");
    assert!(
        err.contains("targets.csv:2:")
            && err.contains("misses the target by")
            && err.contains("cannot be inverted")
            && err.contains("tolerance 0.001 mm"),
        "{err}"
    );
    // the miss is a real one: at least a centimetre here
    let mm: f64 = err
        .split("misses the target by ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    assert!(mm > 10.0, "{mm}");
    // 1 mrad: the commands are written and reach the targets (checked here independently)
    let small = hand_result(Some(1e-3));
    let (code, out, err) = compensate(small.path(), &rows, &[]);
    assert_eq!(code, Some(0), "{err}");
    let comp = Compensator::load(small.path(), None, None).unwrap();
    let nk = comp.model.n_params();
    let prep = comp.model.prepare(&comp.x[..nk]);
    let mut worst: f64 = 0.0;
    for (line, q) in out.lines().skip(1).zip(rows.lines().skip(1)) {
        let cmd: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        let q: Vec<f64> = q.split(',').map(|v| v.parse().unwrap()).collect();
        // links at cmd + a sin(cmd) + a/2 cos(cmd) on joints 2 and 3 (the file's harmonics)
        let mut links = cmd.clone();
        for j in [1, 2] {
            links[j] += 1e-3 * cmd[j].sin() + 0.5e-3 * cmd[j].cos();
        }
        let miss = (prep.pose(&links).position - prep.pose(&q).position).norm();
        worst = worst.max(miss);
    }
    eprintln!("1 mrad harmonics: worst miss {worst:.2e} m");
    assert!(worst < 1e-9, "{worst}");
}

/// Regression (issue 23): `--payload` on a result without a load-dependent extension was
/// ignored without a word.
#[test]
fn a_payload_without_a_load_extension_is_warned_about() {
    let rows = format!("{JOINTS}\n0.3,-1.2,1.1,-0.8,1.4,0.2\n");
    for amplitude in [None, Some(1e-3)] {
        let dir = hand_result(amplitude);
        let (code, out, err) = compensate(dir.path(), &rows, &["--payload", "5"]);
        assert_eq!(code, Some(0), "{err}");
        assert_eq!(out.lines().count(), 2, "{out}");
        assert!(
            err.contains("warning: --payload 5 kg: ignored")
                && err.contains("no load-dependent model extension"),
            "{amplitude:?}: {err}"
        );
        let (_, _, quiet) = compensate(dir.path(), &rows, &[]);
        assert!(!quiet.contains("--payload"), "{quiet}");
    }
}

/// Regression (issue 23): a repeated joint column was read from its first copy, and `x, y`
/// without `z` made the rows joint targets; both are refused naming the column and the file.
#[test]
fn targets_with_a_repeated_or_partial_column_are_refused() {
    let dir = hand_result(None);
    let cases = [
        (
            format!("{JOINTS},elbow_joint\n0.3,-1.2,1.1,-0.8,1.4,0.2,1.0\n"),
            "column `elbow_joint` appears more than once",
        ),
        (
            format!("{JOINTS},x,y\n0.3,-1.2,1.1,-0.8,1.4,0.2,0.5,0.1\n"),
            "has column `x`, `y` but no `z`",
        ),
        (
            format!("{JOINTS},roll\n0.3,-1.2,1.1,-0.8,1.4,0.2,0.5\n"),
            "has column `roll` but no `pitch`, `yaw`",
        ),
    ];
    for (text, expect) in cases {
        let (code, out, err) = compensate(dir.path(), &text, &[]);
        assert_eq!(code, Some(1), "{expect}: {out}\n{err}");
        assert!(out.is_empty(), "{out}");
        assert!(
            err.contains("targets.csv: ") && err.contains(expect),
            "{expect}: {err}"
        );
    }
}
