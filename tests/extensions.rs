//! Model extensions through the SDK: joint harmonics recovered alongside the kinematic
//! parameters from simulated tracker data (within 5 %), identifiability of harmonics the data
//! cannot see, and `extensions.yaml` read back giving the same corrected joints as the run.

use crate::common::build_plugins;
use crate::common::{UR10E_DH, dh};
use kincal::calibrate;
use kincal::identify::Verdict;
use kincal::kinematics::KinematicModel;
use kincal::params::Unit;
use kincal::simulate::Rng;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::Path;

const NOISE: f64 = 0.015e-3;
/// True harmonics: (joint, order, sin amplitude, cos amplitude), rad.
const TRUTH: [(&str, u32, f64, f64); 4] = [
    ("shoulder_lift_joint", 1, 2.0e-4, -1.0e-4),
    ("shoulder_lift_joint", 2, 0.5e-4, 1.5e-4),
    ("elbow_joint", 1, -1.5e-4, 0.8e-4),
    ("elbow_joint", 2, 1.0e-4, -0.6e-4),
];
/// Wrist 3 stays at this reading in the data: its harmonics cannot be seen.
const WRIST3: f64 = 0.3;

fn dq(model: &KinematicModel, q: &[f64]) -> Vec<f64> {
    let mut d = vec![0.0; q.len()];
    for (j, k, a, b) in TRUTH {
        let i = model.joint_names.iter().position(|n| n == j).unwrap();
        let x = f64::from(k) * q[i];
        d[i] += a * x.sin() + b * x.cos();
    }
    d
}

fn write_data(path: &Path, model: &KinematicModel, truth: &[f64], n: usize, rng: &mut Rng) {
    let prep = model.prepare(truth);
    let frame = Isometry3::from_parts(
        Translation3::new(1.7, 0.6, -0.4),
        UnitQuaternion::from_euler_angles(-0.01, 0.015, -0.9),
    );
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for _ in 0..n {
        let mut q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        q[5] = WRIST3;
        let q_act: Vec<f64> = q.iter().zip(dq(model, &q)).map(|(a, b)| a + b).collect();
        let p = frame * Point3::from(prep.pose(&q_act).position);
        let m = p.coords + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * NOISE;
        for v in &q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn joint_harmonics_are_recovered_within_5_percent_and_unseen_ones_are_named() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        "robot: {dh: robot.dh.yaml}\nunits: {length: mm}\ntool: {xyz: [2, -3, 150], init: given}\nparameters:\n  - {match: \"*\", status: identify}\nmeasurements:\n  - {name: tracker, type: tracker, file: tracker.csv, length_unit: mm}\n  - {name: harm, type: joint-harmonics, joints: [shoulder_lift_joint, elbow_joint, wrist_3_joint], orders: [1, 2]}\nsolver: {method: lm, max_iterations: 100}\n",
    )
    .unwrap();
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let mut rng = Rng::new(21);
    write_data(
        &dir.path().join("tracker.csv"),
        &model,
        &truth,
        20,
        &mut rng,
    );
    let run0 = calibrate::prepare(&cfg, None).unwrap();
    for &i in run0.ident.free.iter().filter(|&&i| i < model.n_params()) {
        truth[i] += match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    write_data(
        &dir.path().join("tracker.csv"),
        &model,
        &truth,
        2000,
        &mut rng,
    );
    let run = calibrate::prepare(&cfg, None).unwrap();
    let pr = &run.problem;
    // wrist 3 never moves: its harmonics are constants, i.e. its zero offset
    for f in ["sin1", "cos1", "sin2", "cos2"] {
        let i = pr.params.index(&format!("harm.wrist_3_joint.{f}")).unwrap();
        assert!(
            !run.ident.free.contains(&i),
            "wrist_3 {f}: {:?}",
            run.ident.verdicts[i]
        );
        assert!(
            matches!(&run.ident.verdicts[i], Verdict::Unidentifiable(r) if !r.is_empty()),
            "{f}: {:?}",
            run.ident.verdicts[i]
        );
        eprintln!("wrist_3 {f}: {:?}", run.ident.verdicts[i]);
    }
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let mut worst: f64 = 0.0;
    for (j, k, a, b) in TRUTH {
        for (f, t) in [("sin", a), ("cos", b)] {
            let i = pr.params.index(&format!("harm.{j}.{f}{k}")).unwrap();
            assert!(run.ident.free.contains(&i), "{j}.{f}{k} estimated");
            let rel = (out.x[i] - t) / t;
            eprintln!(
                "  {j}.{f}{k}: truth {t:+.3e} estimate {:+.4e} ({:+.2} %, std {:.2} %)",
                out.x[i],
                100.0 * rel,
                100.0 * out.std[i] / t.abs()
            );
            worst = worst.max(rel.abs());
        }
    }
    eprintln!("worst harmonic error {:.2} %", 100.0 * worst);
    assert!(worst < 0.05, "{worst}");

    // extensions.yaml, read back, corrects joints exactly as the run does
    let text = kincal::extension::extensions_yaml(
        &run.problem,
        &run.config,
        &out.x,
        &out.std,
        &out.extension_marks,
        "test",
    )
    .unwrap()
    .unwrap();
    assert!(
        text.contains("type: joint-harmonics") && text.contains("sin1"),
        "{text}"
    );
    let file = dir.path().join("extensions.yaml");
    std::fs::write(&file, &text).unwrap();
    let nk = pr.n_kin();
    let (applied, x2) =
        kincal::extension::load_extensions(&file, &pr.model, None, &out.x[..nk]).unwrap();
    let q = &pr.instances[0].q.to_vecs()[..50];
    let back = applied
        .correct_rows(&pr.model, &x2, "held-out", "", q, None)
        .unwrap();
    let run_q = pr.effective_q(0, &out.x);
    let mut moved: f64 = 0.0;
    for (r, qb) in back.iter().enumerate() {
        for j in 0..6 {
            assert!((qb[j] - run_q[r][j]).abs() < 1e-15, "row {r} joint {j}");
            moved = moved.max((qb[j] - q[r][j]).abs());
        }
    }
    assert!(moved > 1e-4, "the correction is applied: {moved}");

    // compensate: joint commands from the exported outputs reach new tool targets on the true
    // robot (links at q + dq_true(q)) within 2x the tracker noise
    let outdir = dir.path().join("out");
    std::fs::create_dir_all(&outdir).unwrap();
    for (name, bytes) in kincal::report::render(&run, &out, "test").unwrap().files {
        std::fs::write(outdir.join(name), bytes).unwrap();
    }
    let comp = kincal::compensate::Compensator::load(&outdir, None, None).unwrap();
    assert!(comp.extensions.is_some());
    let par = |n: &str| out.x[pr.params.index(&format!("tracker.{n}")).unwrap()];
    let t_est = Isometry3::from_parts(
        Translation3::new(par("x"), par("y"), par("z")),
        UnitQuaternion::from_euler_angles(par("roll"), par("pitch"), par("yaw")),
    );
    let t_true = Isometry3::from_parts(
        Translation3::new(1.7, 0.6, -0.4),
        UnitQuaternion::from_euler_angles(-0.01, 0.015, -0.9),
    );
    let to_model = t_est.inverse() * t_true;
    let true_prep = model.prepare(&truth);
    let true_tool = |q: &[f64]| {
        let q_act: Vec<f64> = q.iter().zip(dq(&model, q)).map(|(a, b)| a + b).collect();
        to_model * Point3::from(true_prep.pose(&q_act).position)
    };
    let (mut worst_c, mut worst_u): (f64, f64) = (0.0, 0.0);
    let mut rng = Rng::new(23);
    for _ in 0..30 {
        let mut q: Vec<f64> = (0..6).map(|_| rng.range(-2.0, 2.0)).collect();
        q[5] = WRIST3;
        let goal = true_tool(&q);
        let target = comp.target(&q, Some(goal.coords.into()), None);
        let cmd = comp.command(&target, &q, None).unwrap();
        worst_c = worst_c.max((true_tool(&cmd) - goal).norm());
        // the rigid calibrated model alone (IK without the extension)
        let nk = comp.model.n_params();
        let rigid = kincal::ik::solve(
            &comp.model.prepare(&comp.x[..nk]),
            &comp.model.limits,
            &target,
            &q,
        )
        .unwrap();
        worst_u = worst_u.max((true_tool(&rigid) - goal).norm());
    }
    eprintln!(
        "compensate on 30 new poses: worst tool error {:.4} mm (rigid calibrated model alone {:.4} mm)",
        worst_c * 1e3,
        worst_u * 1e3
    );
    assert!(worst_c < 2.0 * NOISE, "{worst_c}");
    assert!(worst_u > 2.0 * worst_c);

    // `kincal validate` on the tracker data applies the result's extensions.yaml
    let spec = |n: &str| kincal::validate::ModelSpec {
        name: n.into(),
        path: outdir.join("calibrated.dh.yaml"),
    };
    let opts = kincal::validate::Options {
        length_unit: 1e-3,
        ..Default::default()
    };
    let data = dir.path().join("tracker.csv");
    let with = kincal::validate::validate(&data, &[spec("with")], &opts).unwrap();
    std::fs::remove_file(outdir.join("extensions.yaml")).unwrap();
    let without = kincal::validate::validate(&data, &[spec("without")], &opts).unwrap();
    let (a, b) = (with.models[0].rms, without.models[0].rms);
    eprintln!(
        "validate RMS: {:.4} mm with extensions.yaml, {:.4} mm without",
        a * 1e3,
        b * 1e3
    );
    assert!(a < 2.0 * NOISE * 3f64.sqrt() && b > 3.0 * a, "{a} {b}");
}

fn harmonics_run(dir: &Path, block: &str, plugin: Option<&Path>) -> std::path::PathBuf {
    let cfg = dir.join(format!("run-{}.yaml", block.len()));
    let plugins = plugin
        .map(|p| format!("plugins: [{}]\n", p.display()))
        .unwrap_or_default();
    std::fs::write(
        &cfg,
        format!("robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\n{plugins}parameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: tracker, type: tracker, file: tracker.csv, length_unit: mm}}\n  - {{name: harm, {block}}}\nsolver: {{method: lm, max_iterations: 100}}\n"),
    )
    .unwrap();
    cfg
}

/// The UR10e's DH table and 400 tracker poses of it in `dir`; the harmonics-cdylib fixture.
fn cdylib_fixture(dir: &Path) -> std::path::PathBuf {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let mut truth = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        truth[model.tool_params[c]] = v;
    }
    let mut rng = Rng::new(22);
    write_data(&dir.join("tracker.csv"), &model, &truth, 400, &mut rng);
    harmonics_cdylib()
}

/// The harmonics-cdylib test plugin.
fn harmonics_cdylib() -> std::path::PathBuf {
    build_plugins::lib_file(
        build_plugins::test_plugins_dir(),
        "kincal-test-harmonics-cdylib",
    )
}

/// `kincal calibrate --quiet cfg` (its `output: {dir: out}` beside it) succeeds with warning
/// `said` once on the terminal, naming the plugin's refusal of set `again`, and once in
/// report.json.
fn calibrates_warning_once(cfg: &Path, said: &str) {
    let (_, err) = crate::common::kincal_ok(&["calibrate", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(err.matches(said).count(), 1, "{err}");
    assert!(err.contains("no load for `again`"), "{err}");
    let json = std::fs::read_to_string(cfg.with_file_name("out").join("report.json")).unwrap();
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    let warned = (report["warnings"].as_array().unwrap().iter())
        .filter(|w| w.as_str().unwrap().contains(said))
        .count();
    assert_eq!(warned, 1, "{report:#}");
}

/// An `evaluate:` set the model extension refuses: the calibration is published, its held-out
/// numbers are the kinematic model's alone, and it says so once, on the terminal and in
/// report.json (before, the terminal found this warning by filtering what it had printed).
#[test]
fn a_held_out_set_the_extension_refuses_is_scored_rigid_with_one_warning() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = harmonics_cdylib();
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {r}/robots/ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nplugins: [{lib}]\nmeasurements:\n  - {{name: points, type: probe-point, file: {r}/configs/data/ur10e-probe.csv}}\n  - {{name: harm, type: harmonics-cdylib, joints: [elbow_joint], orders: [1], fault: \"load:again\"}}\nevaluate:\n  - {{name: again, file: {r}/configs/data/ur10e-probe.csv}}\noutput: {{dir: out}}\n",
            r = root.display(),
            lib = lib.display()
        ),
    )
    .unwrap();
    calibrates_warning_once(
        &cfg,
        "evaluate `again`: the model extensions could not be applied",
    );
}

/// A held-out tracker set the extension refuses cannot be predicted: a warning on the terminal
/// (with `--quiet` too) and in report.json, not only a line of the summary.
#[test]
fn a_held_out_tracker_set_that_cannot_be_predicted_is_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let lib = cdylib_fixture(dir.path());
    let cfg = harmonics_run(
        dir.path(),
        "type: harmonics-cdylib, joints: [elbow_joint], orders: [1], fault: \"load:again\"",
        Some(&lib),
    );
    let text = std::fs::read_to_string(&cfg).unwrap()
        + "model: dh\nevaluate:\n  - {name: again, type: tracker, file: tracker.csv, length_unit: mm, of: tracker}\noutput: {dir: out}\n";
    std::fs::write(&cfg, text).unwrap();
    calibrates_warning_once(&cfg, "held-out `again`: could not be predicted");
}

#[test]
fn a_cdylib_extension_gives_the_built_in_result_and_its_faults_are_contained() {
    let dir = tempfile::tempdir().unwrap();
    let lib = cdylib_fixture(dir.path());
    let joints = "joints: [shoulder_lift_joint, elbow_joint], orders: [1, 2]";
    let builtin = harmonics_run(
        dir.path(),
        &format!("type: joint-harmonics, {joints}"),
        None,
    );
    let dynamic = harmonics_run(
        dir.path(),
        &format!("type: harmonics-cdylib, {joints}, fault: none"),
        Some(&lib),
    );
    let a = calibrate::prepare(&builtin, None).unwrap();
    let b = calibrate::prepare(&dynamic, None).unwrap();
    assert_eq!(a.ident.free, b.ident.free);
    let (oa, ob) = (
        calibrate::solve(&a, |_| {}).unwrap(),
        calibrate::solve(&b, |_| {}).unwrap(),
    );
    assert!(
        ob.solution.status.is_converged(),
        "{:?}",
        ob.solution.status
    );
    let names_a: Vec<&str> = a
        .problem
        .params
        .params
        .iter()
        .map(|p| p.name.as_str())
        .collect();
    let names_b: Vec<&str> = b
        .problem
        .params
        .params
        .iter()
        .map(|p| p.name.as_str())
        .collect();
    assert_eq!(names_a, names_b);
    let mut worst: f64 = 0.0;
    for (x, y) in oa.x.iter().zip(&ob.x) {
        worst = worst.max((x - y).abs());
    }
    eprintln!("built-in vs cdylib: largest parameter difference {worst:e}");
    assert!(worst < 1e-12, "{worst}");
    assert!(
        oa.x[a.problem.params.index("harm.elbow_joint.sin1").unwrap()].abs() > 1e-4,
        "harmonics were fitted"
    );
    // faults inside the plugin are errors naming it, never a crash
    for (fault, expect) in [
        ("panic", "deliberate panic"),
        ("nan", "non-finite"),
        ("names", "own parameter"),
    ] {
        let cfg = harmonics_run(
            dir.path(),
            &format!("type: harmonics-cdylib, {joints}, fault: {fault}"),
            Some(&lib),
        );
        let e = match calibrate::prepare(&cfg, None) {
            Err(e) => e.to_string(),
            Ok(run) => calibrate::solve(&run, |_| {})
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default(),
        };
        eprintln!("fault {fault}: {e}");
        assert!(e.contains(expect), "{fault}: {e}");
    }
}

/// `kincal check` of the shipped UR10e probe data with `block` as a second measurement:
/// exit code and stderr.
fn check_with_block(block: &str) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {r}/robots/ur10e.dh.yaml}}\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nmeasurements:\n  - {{name: points, type: probe-point, file: {r}/configs/data/ur10e-probe.csv}}\n  - {{name: ext, {block}}}\n",
            r = root.display()
        ),
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["check", "--quiet"])
        .arg(&cfg)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Regression (issue 23): NaN or infinity in an extension setting became null in the plugin's
/// block and switched the setting off (`compliance: .nan` started at 0, `lost_motion: .nan` left
/// the lost motion out, `payload: .nan` meant 0 kg); an unknown series in `series_payload`, a
/// `file:` on a joint-harmonics block and a misspelt type (reported as a missing `file`) were
/// accepted or misnamed. Each is refused by key, naming the config.
#[test]
fn hostile_extension_settings_are_refused_by_key() {
    let cases = [
        (
            "type: elastostatic, compliance: .nan",
            "measurements[1].compliance: `NaN` is not a finite number",
        ),
        (
            "type: elastostatic, lost_motion: .nan",
            "measurements[1].lost_motion: `NaN` is not a finite number",
        ),
        (
            "type: elastostatic, lost_motion: .inf",
            "measurements[1].lost_motion: `inf` is not a finite number",
        ),
        (
            "type: elastostatic, payload: .nan",
            "measurements[1].payload: `NaN` is not a finite number",
        ),
        (
            "type: elastostatic, gravity: [0, 0, -.inf]",
            "measurements[1].gravity[2]: `-inf` is not a finite number",
        ),
        (
            "type: elastostatic, series_payload: {p0: 0, p1: .nan}",
            "measurements[1].series_payload.p1: `NaN` is not a finite number",
        ),
        (
            "type: elastostatic, series_payload: {p0: 0, p7: 5}",
            "measurements[1].series_payload.p7: no series `p7` in the measurements `ext` applies to (series: points/p0, points/p1, points/p2)",
        ),
        (
            "type: joint-harmonics, file: data.csv",
            "measurements[1].file: `ext` is a model extension (`joint-harmonics`)",
        ),
        (
            "type: joint-harmonic",
            "measurements[1].type: unknown type `joint-harmonic` (did you mean `joint-harmonics`?)",
        ),
    ];
    for (block, expect) in cases {
        let (code, err) = check_with_block(block);
        assert_eq!(code, Some(1), "{block}: {err}");
        assert!(
            err.contains(expect) && err.contains("run.yaml"),
            "{block}: {err}"
        );
    }
    // the same blocks with finite values and known series pass
    for block in [
        "type: elastostatic, compliance: 0, lost_motion: 2, payload: 1, series_payload: {p0: 0, points/p1: 5}",
        "type: joint-harmonics, joints: [elbow_joint]",
    ] {
        let (code, err) = check_with_block(block);
        assert_eq!(code, Some(0), "{block}: {err}");
    }
}
