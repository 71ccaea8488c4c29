//! Measuring frames (issue 25): the frame of a `tracker` absorbs the base gauge, so the exported
//! robot's base stays at the drawing and the frame carries where the tracker stood; the frame
//! is exported (report.json `frames`, `<name>_frame.yaml`).

use crate::common::{UR10E_DH, dh};
use kincal::calibrate::{self, Outcome, Run};
use kincal::identify::Verdict;
use kincal::kinematics::KinematicModel;
use kincal::simulate::Rng;
use kincal_plugin_sdk::{
    Block, Gauge, Measurement, Output, ParamSpec, PluginError, Poses, ResidualGroup, Scatter,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Where the tracker stands: the robot base in the tracker frame.
fn tracker_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.9, -0.7, -0.25),
        UnitQuaternion::from_euler_angles(0.01, -0.02, 2.2),
    )
}

/// The true base moved against the drawing: 2 mm and 0.1 deg (about a skew axis).
fn base_move() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.2e-3, -1.0e-3, 1.2e-3),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.6, -0.48, 0.64) * 0.1f64.to_radians()),
    )
}

/// The config of a single-target tracker run on `robot` (a line `robot: ...`).
fn config(dir: &Path, robot: &str, model: &str) -> PathBuf {
    let cfg = format!(
        "{robot}\nmodel: {model}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: trk, type: tracker, file: trk.csv, length_unit: mm}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n"
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

/// Tracker readings of the nominal robot with its base at `base` in the tracker frame (m), as
/// CSV (joints in rad, x y z in mm), no noise.
fn write_csv(
    dir: &Path,
    model: &KinematicModel,
    p: &[f64],
    qs: &[Vec<f64>],
    base: &Isometry3<f64>,
) {
    let prep = model.prepare(p);
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for q in qs {
        let m = base * Point3::from(prep.pose(q).position);
        for v in q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
    }
    std::fs::write(dir.join("trk.csv"), s).unwrap();
}

/// A noise-free tracker run of the nominal robot whose base stands `base_move()` off the
/// drawing, seen from `tracker_pose()`: prepared, solved, published into `dir/out`.
fn moved_base_run(dir: &Path, robot: &str, model: &str) -> (Run, Outcome) {
    let cfg = config(dir, robot, model);
    let mut rng = Rng::new(11);
    // joint rows first (any readings: the model is read from the config)
    let probe: Vec<Vec<f64>> = (0..60)
        .map(|_| (0..6).map(|_| rng.range(-2.5, 2.5)).collect())
        .collect();
    let seen = tracker_pose() * base_move();
    // the nominal model of the run with its given TCP
    let cfg_loaded = kincal::config::Config::load(&cfg).unwrap();
    let m = calibrate::load_robot(&cfg_loaded).unwrap().1;
    let mut p = m.params.nominals();
    for (c, v) in [2e-3, -3e-3, 0.15].into_iter().enumerate() {
        p[m.tool_params[c]] = v;
    }
    write_csv(dir, &m, &p, &probe, &seen);
    let run = calibrate::prepare(&cfg, None).unwrap();
    let mut out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let published = kincal::publish::publish(
        &run,
        &mut out,
        &dir.join("out"),
        &kincal::publish::Options::default(),
    )
    .unwrap();
    assert!(matches!(
        published.verdict,
        kincal::publish::Verdict::Usable
    ));
    (run, out)
}

/// The estimated frame `trk.x..yaw` as an isometry.
fn frame_of(run: &Run, x: &[f64]) -> Isometry3<f64> {
    let v = |n: &str| x[run.problem.params.index(&format!("trk.{n}")).unwrap()];
    Isometry3::from_parts(
        Translation3::new(v("x"), v("y"), v("z")),
        UnitQuaternion::from_euler_angles(v("roll"), v("pitch"), v("yaw")),
    )
}

/// Every kinematic parameter held by the frame gauge, with the frame named; no frame
/// parameter held.
fn held_by_frame(run: &Run) -> Vec<String> {
    let p = &run.problem.params.params;
    let mut held = Vec::new();
    for (i, v) in run.ident.verdicts.iter().enumerate() {
        if let Verdict::Unidentifiable(r) = v {
            assert!(!p[i].name.starts_with("trk."), "{}: {r}", p[i].name);
            if r.contains("gauge: the base pose is absorbed by the tracker frame `trk`") {
                held.push(p[i].name.clone());
            }
        }
    }
    held
}

#[test]
fn the_tracker_frame_absorbs_the_base_gauge_and_the_urdf_base_stays_at_the_drawing() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/robots/ur10e.urdf");
    let (run, out) = moved_base_run(dir.path(), &format!("robot: {{urdf: {urdf}}}"), "full");
    let held = held_by_frame(&run);
    eprintln!("held by the frame: {held:?}");
    // the full model's base transform is what the frame duplicates (the first joint's
    // origin and offset are structurally redundant with it, stage 1)
    let mut sorted = held.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        [
            "base.pitch",
            "base.roll",
            "base.x",
            "base.y",
            "base.yaw",
            "base.z"
        ]
    );
    // the exported first-joint origin is the drawing's
    let nominal = kincal::model::urdf::load_urdf(Path::new(urdf), None, None).unwrap();
    let cal = kincal::model::urdf::load_urdf(&dir.path().join("out/calibrated.urdf"), None, None)
        .unwrap();
    let (a, b) = (&nominal.chain.joints[0], &cal.chain.joints[0]);
    let dt = (a.origin.translation.vector - b.origin.translation.vector).norm();
    let dr = (a.origin.rotation.inverse() * b.origin.rotation).angle();
    eprintln!("first-joint origin vs the drawing: {dt:.2e} m, {dr:.2e} rad");
    assert!(dt < 1e-9 && dr < 1e-9, "{dt} m, {dr} rad");
    // the frame carries the move: tracker pose * base move (noise-free data: 1e-16 measured,
    // 1e-9 allowed for the solver's stop on other platforms)
    let est = frame_of(&run, &out.x);
    let truth = tracker_pose() * base_move();
    let et = (est.translation.vector - truth.translation.vector).norm();
    let er = (est.rotation.inverse() * truth.rotation).angle();
    eprintln!("frame vs tracker pose * base move: {et:.2e} m, {er:.2e} rad");
    assert!(et < 1e-9 && er < 1e-9, "{et} m, {er} rad");
}

#[test]
fn the_tracker_frame_absorbs_the_base_gauge_of_a_dh_table() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    let (run, out) = moved_base_run(dir.path(), "robot: {dh: robot.dh.yaml}", "dh");
    let mut held = held_by_frame(&run);
    held.sort();
    assert_eq!(held, ["shoulder_pan_joint.d", "shoulder_pan_joint.theta"]);
    // calibrated.dh.yaml: the first row's theta and d are the drawing's
    let nominal = dh(UR10E_DH);
    let text = std::fs::read_to_string(dir.path().join("out/calibrated.dh.yaml")).unwrap();
    let cal = kincal::model::DhModel::parse(&text, "calibrated.dh.yaml").unwrap();
    let (a, b) = (&nominal.rows[0], &cal.rows[0]);
    assert!((a.d - b.d).abs() < 1e-9, "{} vs {}", a.d, b.d);
    assert!(
        (a.theta - b.theta).abs() < 1e-9,
        "{} vs {}",
        a.theta,
        b.theta
    );
    // the frame is estimated (none of it held) and its std reported
    for n in kincal::identify::FRAME_PARAMS {
        let i = run.problem.params.index(&format!("trk.{n}")).unwrap();
        assert_eq!(out.verdicts[i], Verdict::Estimated, "trk.{n}");
    }
}

/// A measurement as another, but with what the multi-target tracker and `pose` answer: the tip
/// frame instead of the TCP (`uses_tool` false), and optionally a repeated-shot scatter.
struct Wrapped {
    inner: Box<dyn Measurement>,
    tip: bool,
    scatter: Option<Scatter>,
}

impl Measurement for Wrapped {
    fn gauge(&self) -> Gauge {
        self.inner.gauge()
    }
    fn own_params(&self) -> Vec<ParamSpec> {
        self.inner.own_params()
    }
    fn residual_count(&self) -> usize {
        self.inner.residual_count()
    }
    fn groups(&self) -> Vec<ResidualGroup> {
        self.inner.groups()
    }
    fn uses_rotation_jacobian(&self) -> bool {
        self.inner.uses_rotation_jacobian()
    }
    fn uses_tool(&self) -> bool {
        !self.tip
    }
    fn repeat_scatter(&self) -> Option<Scatter> {
        self.scatter
    }
    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        self.inner.evaluate(poses, own, out)
    }
    fn blocks(&self) -> Vec<Block> {
        self.inner.blocks()
    }
    fn evaluate_block(
        &self,
        block: usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        self.inner.evaluate_block(block, poses, own, out)
    }
}

/// Replace measurement 0 of `run` by its [`Wrapped`] form and analyse the run again.
fn wrap(run: &mut Run, tip: bool, scatter: Option<Scatter>) {
    let inst = &mut run.problem.instances[0];
    let inner = std::mem::replace(&mut inst.measurement, Box::new(NoMeasurement));
    inst.measurement = Box::new(Wrapped {
        inner,
        tip,
        scatter,
    });
    run.ident = kincal::identify::analyse(&run.problem, &Default::default()).unwrap();
}

/// A placeholder while a measurement is moved.
struct NoMeasurement;

impl Measurement for NoMeasurement {
    fn gauge(&self) -> Gauge {
        Gauge::NONE
    }
    fn residual_count(&self) -> usize {
        0
    }
    fn evaluate(&self, _: &Poses<'_>, _: &[f64], _: Output<'_>) -> Result<(), PluginError> {
        Ok(())
    }
}

/// Tracker readings of `qs` with the truth `p` seen from `frame`, Gaussian noise `noise` per
/// coordinate, into `dir/trk.csv`.
fn write_noisy(
    dir: &Path,
    model: &KinematicModel,
    p: &[f64],
    qs: &[Vec<f64>],
    frame: &Isometry3<f64>,
    noise: f64,
    rng: &mut Rng,
) {
    let prep = model.prepare(p);
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z\n");
    for q in qs {
        let n = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * noise;
        let m = frame * Point3::from(prep.pose(q).position) + n;
        for v in q {
            let _ = write!(s, "{v:e},");
        }
        let _ = writeln!(s, "{:e},{:e},{:e}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
    }
    std::fs::write(dir.join("trk.csv"), s).unwrap();
}

/// A UR10e DH tracker run whose data are of the flange (the tool zero in the truth), `n` poses,
/// noise `noise` per coordinate; prepared, not solved.
fn flange_run(dir: &Path, n: usize, noise: f64, seed: u64) -> Run {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = config(dir, "robot: {dh: robot.dh.yaml}", "dh");
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let mut rng = Rng::new(seed);
    let qs: Vec<Vec<f64>> = (0..n)
        .map(|_| (0..6).map(|_| rng.range(-2.5, 2.5)).collect())
        .collect();
    let p = model.params.nominals();
    write_noisy(dir, &model, &p, &qs, &tracker_pose(), noise, &mut rng);
    calibrate::prepare(&cfg, None).unwrap()
}

#[test]
fn a_tool_no_measurement_uses_is_fixed_with_the_reason_and_not_exported() {
    let dir = tempfile::tempdir().unwrap();
    let mut run = flange_run(dir.path(), 60, 0.0, 21);
    // as the tracker is: the TCP is used (and estimated)
    let tp = run.problem.model.tool_params;
    assert!(tp.iter().all(|&i| run.ident.verdicts[i] != Verdict::Fixed));
    assert!(!kincal::identify::tool_unused(&run.problem));
    wrap(&mut run, true, None);
    assert!(kincal::identify::tool_unused(&run.problem));
    for &i in &tp {
        assert_eq!(run.ident.verdicts[i], Verdict::Fixed);
    }
    let mut out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    for &i in &tp {
        let (status, reason) = calibrate::status_label(&run, &out.verdicts, i, &out.x);
        assert_eq!(status, "fixed");
        assert_eq!(reason, kincal::identify::TOOL_UNUSED);
        assert_eq!(out.x[i], out.x0[i], "held at its start");
    }
    // the identifiability table says why
    let table = kincal::check::identifiability_table(&run, &out.verdicts, &out.free);
    assert!(
        table.contains("tool.x") && table.contains("not used by any measurement"),
        "{table}"
    );
    let published = kincal::publish::publish(
        &run,
        &mut out,
        &dir.path().join("out"),
        &kincal::publish::Options::default(),
    )
    .unwrap();
    assert!(matches!(
        published.verdict,
        kincal::publish::Verdict::Usable
    ));
    let urdf = std::fs::read_to_string(dir.path().join("out/calibrated.urdf")).unwrap();
    assert!(
        urdf.contains("flange_joint") && !urdf.contains("tcp"),
        "{urdf}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("out/report.json")).unwrap())
            .unwrap();
    let row = json["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == "tool.z")
        .unwrap();
    assert_eq!(row["status"], "fixed");
    assert_eq!(row["reason"], kincal::identify::TOOL_UNUSED);
}

#[test]
fn the_frame_is_exported_in_report_json_and_its_yaml() {
    let dir = tempfile::tempdir().unwrap();
    let noise = 0.01e-3;
    let mut run = flange_run(dir.path(), 80, noise, 22);
    wrap(&mut run, true, None);
    let mut out = calibrate::solve(&run, |_| {}).unwrap();
    kincal::publish::publish(
        &run,
        &mut out,
        &dir.path().join("out"),
        &kincal::publish::Options::default(),
    )
    .unwrap();
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("out/report.json")).unwrap())
            .unwrap();
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0]["measurement"], "trk");
    let yaml: serde_yaml::Value = serde_yaml::from_str(
        &std::fs::read_to_string(dir.path().join("out/trk_frame.yaml")).unwrap(),
    )
    .unwrap();
    assert_eq!(yaml["run_id"].as_str(), json["run_id"].as_str());
    assert_eq!(yaml["parent"].as_str(), Some("trk"));
    assert_eq!(yaml["child"].as_str(), Some("base_link"));
    let truth = tracker_pose();
    let m = yaml["matrix"].as_sequence().unwrap();
    let m = nalgebra::Matrix4::from_fn(|i, j| m[i][j].as_f64().unwrap());
    let std: Vec<f64> = (0..3)
        .map(|c| frames[0]["std"][c].as_f64().unwrap())
        .collect();
    // the recovered frame within its reported std (the base of this DH table moves along and
    // about z only through the held theta_1, d_1: the frame is the whole truth)
    for c in 0..3 {
        let e = m[(c, 3)] - truth.translation.vector[c];
        let f = frames[0]["xyz"][c].as_f64().unwrap();
        assert_eq!(f, m[(c, 3)]);
        eprintln!(
            "frame xyz[{c}] error {:.4} mm, std {:.4} mm",
            e * 1e3,
            std[c] * 1e3
        );
        assert!(e.abs() < 4.0 * std[c], "{e} vs std {}", std[c]);
    }
    let inv = yaml["inverse"].as_sequence().unwrap();
    let inv = nalgebra::Matrix4::from_fn(|i, j| inv[i][j].as_f64().unwrap());
    assert!((m * inv - nalgebra::Matrix4::identity()).norm() < 1e-12);
}

#[test]
fn the_fit_is_stated_against_the_scatter_of_repeated_shots_and_noise_repeats_weighs_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let noise = 0.02e-3; // per coordinate
    let mut run = flange_run(dir.path(), 60, noise, 23);
    let scatter = Scatter {
        sigma: noise,
        shot_sigma: noise * 10f64.sqrt(),
        dof: 540,
        averaged: 60,
        shots: 600,
    };
    wrap(&mut run, true, Some(scatter));
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let fits = kincal::diagnose::repeat_fits(&run, &out.x);
    assert_eq!(fits.len(), 1);
    let f = &fits[0];
    eprintln!("{}", f.message);
    // fit RMS^2 ~ 3 sigma^2 (1 - p / 3n) with p = the estimated parameters: the ratio is about
    // sqrt(1 - p / 180) = 0.91 here, with a spread of about 0.06 (chi-square of ~150 dof)
    let n_free = out.free.len() as f64;
    let expect = (1.0 - n_free / 180.0).sqrt();
    assert!(
        (f.ratio - expect).abs() < 0.2,
        "ratio {} vs {expect}",
        f.ratio
    );
    assert!((f.scatter - noise * 3f64.sqrt()).abs() < 1e-15);
    assert!(f.message.contains("RMS per point; repeated shots scatter"));
    // `noise: repeats`: the measurement's noise is the scatter (source `repeats`); the
    // chi-square verdict uses it: a scatter 20x below the residuals is a poor fit
    let given = kincal::noise::repeats_noise("trk", "tracker", Some(scatter)).unwrap();
    run.measurement_noise[0] = Some(given);
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert_eq!(out.noise[0].source, "repeats");
    assert!(out.poor_fit.is_none(), "{:?}", out.poor_fit);
    let tight = Scatter {
        sigma: noise / 20.0,
        ..scatter
    };
    wrap(&mut run, true, Some(tight));
    run.measurement_noise[0] =
        Some(kincal::noise::repeats_noise("trk", "tracker", Some(tight)).unwrap());
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let pf = out.poor_fit.as_ref().expect("20x the noise is a poor fit");
    eprintln!("{}", pf.message());
    assert!(pf.noise_ratio > 10.0);
}

#[test]
fn noise_repeats_without_repeated_shots_is_a_config_error_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let run = flange_run(dir.path(), 20, 0.0, 24);
    drop(run);
    let cfg = dir.path().join("run.yaml");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("length_unit: mm}", "length_unit: mm, noise: repeats}");
    std::fs::write(&cfg, text).unwrap();
    let e = calibrate::prepare(&cfg, None)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("measurements[0].noise") && e.contains("`repeats` needs repeated shots"),
        "{e}"
    );
    assert!(e.contains("run.yaml"), "{e}");
}

#[test]
fn validate_takes_the_calibrated_models_own_tcp_link_and_a_tip_per_model() {
    use kincal::validate::{self, ModelSpec};
    let dir = tempfile::tempdir().unwrap();
    let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/robots/ur10e.urdf");
    // calibrated at the flange: calibrated.urdf gets `flange_tcp` beside `tool0`
    moved_base_run(
        dir.path(),
        &format!("robot: {{urdf: {urdf}, tip: flange}}"),
        "full",
    );
    let cal = dir.path().join("out/calibrated.urdf");
    let text = std::fs::read_to_string(&cal).unwrap();
    assert_eq!(
        validate::tcp_links(&text),
        [("flange".to_string(), "flange_tcp".to_string())]
    );
    let data = dir.path().join("trk.csv"); // the TCP seen by the tracker, mm
    let spec = |name: &str, path: &Path| ModelSpec {
        name: name.into(),
        path: path.to_path_buf(),
    };
    let opts = validate::Options {
        length_unit: 1e-3,
        ..Default::default()
    };
    // the calibrated model alone: its TCP link by default (two leaves, tool0 and flange_tcp,
    // would otherwise be ambiguous)
    let v = validate::validate(&data, &[spec("calibrated", &cal)], &opts).unwrap();
    eprintln!("calibrated at its TCP link: RMS {:.2e} m", v.models[0].rms);
    assert!(v.models[0].rms < 1e-6 && v.warnings.is_empty());
    // nominal and calibrated in one call: one tip per model, in model order
    let both = validate::Options {
        tool: Some(Vector3::new(2e-3, -3e-3, 0.15)),
        tips: vec!["flange".into(), "flange_tcp".into()],
        ..opts.clone()
    };
    let models = [spec("nominal", Path::new(urdf)), spec("calibrated", &cal)];
    let v = validate::validate(&data, &models, &both).unwrap();
    eprintln!(
        "nominal + --tool at flange: {:.2e} m, calibrated at flange_tcp: {:.2e} m",
        v.models[0].rms, v.models[1].rms
    );
    // the data are the nominal robot (moved rigidly) with that TCP: both reproduce them
    assert!(
        v.models[0].rms < 1e-6 && v.models[1].rms < 1e-6,
        "{:?}",
        v.models
    );
    assert!(v.warnings.is_empty(), "{:?}", v.warnings);
    // `--tip flange` without `--tool` on the calibrated model: a zero offset, said so
    let flange = validate::Options {
        tip: Some("flange".into()),
        ..opts.clone()
    };
    let v = validate::validate(&data, &[spec("calibrated", &cal)], &flange).unwrap();
    assert_eq!(v.warnings.len(), 1);
    assert!(
        v.warnings[0].contains("tool offset is zero") && v.warnings[0].contains("`flange_tcp`"),
        "{}",
        v.warnings[0]
    );
    assert!(
        v.models[0].rms > 1e-3,
        "150 mm offset at varied orientations"
    );
    // a tip count that is neither one nor one per model
    let three = validate::Options {
        tips: vec!["flange".into(); 3],
        ..opts.clone()
    };
    let e = validate::validate(&data, &models, &three)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--tip: given 3 times for 2 models"), "{e}");
    // the CLI: `--tip` twice, and the warning on stderr
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .current_dir(dir.path())
        .args(["validate", "--data", "trk.csv", "--length-unit", "mm"])
        .args([
            "--model",
            &format!("nominal={urdf}"),
            "--model",
            "cal=out/calibrated.urdf",
        ])
        .args(["--tip", "flange", "--tip", "flange"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning: model `cal`: `--tip flange` without `--tool`")
            && !err.contains("model `nominal`"),
        "{err}"
    );
}
