//! The `pose` measurement end to end on robots/ur10e.dh.yaml: simulated 6D marker poses
//! (0.05 mm / 0.2 mrad noise) of a perturbed UR10e with a hidden measuring frame and marker,
//! calibrated through the library (the kinematic problem, its identifiability and the LM
//! solver of a run); the calibrated robot predicts held-out poses at the noise level.
//!
//! The host's CSV reader does not yet pass `qx, qy, qz, qw` (the data helper adds them in
//! parallel), so the measurement is built from a [`Table`] made here through the built-in
//! factory, and the run's stages (tool-free tip poses, closed-form start, identifiability,
//! estimate) are called one by one; `Run::from_config` is exercised for the registration and
//! the column error only.

use kincal::calibrate::{FreeProblem, builtin_factories};
use kincal::data::JointRows;
use kincal::identify::{self, Options};
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::params::Unit;
use kincal::problem::{Instance, PoseBuffers, Problem};
use kincal::simulate::Rng;
use kincal::solver::lm;
use kincal_plugin_sdk::{Origins, Table};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

const POSITION_NOISE: f64 = 0.05e-3;
const ORIENTATION_NOISE: f64 = 0.2e-3;

fn model() -> KinematicModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur10e.dh.yaml");
    KinematicModel::from_dh(&DhModel::load(&path).unwrap())
}

/// `T_w` (base in the measuring frame) then `T_m` (marker in the tip frame), as the
/// measurement's own parameters.
const FRAMES: [f64; 12] = [
    1.9, -0.7, 0.35, 0.02, -0.03, 2.4, 0.03, -0.02, 0.09, 0.3, -0.2, 1.0,
];

fn transform(v: &[f64]) -> (Matrix3<f64>, Vector3<f64>) {
    let r = Rotation3::from_euler_angles(v[3], v[4], v[5]).into_inner();
    (r, Vector3::new(v[0], v[1], v[2]))
}

/// The measured pose `T_w F(q) T_m` of the tip frame `F` of `p` (tool offsets zero) at `q`.
fn measured(
    model: &KinematicModel,
    p: &[f64],
    own: &[f64],
    q: &[f64],
) -> (Vector3<f64>, Matrix3<f64>) {
    let mut p = p.to_vec();
    for &t in &model.tool_params {
        p[t] = 0.0;
    }
    let f = model.prepare(&p).pose(q);
    let ((rw, tw), (rm, tm)) = (transform(&own[..6]), transform(&own[6..]));
    (
        rw * (f.position + f.rotation * tm) + tw,
        rw * f.rotation * rm,
    )
}

fn random_q(rng: &mut Rng) -> Vec<f64> {
    (0..6).map(|_| rng.range(-2.5, 2.5)).collect()
}

/// The table of noisy measured poses (quaternions of random sign), rows from `poses.csv:2`.
fn table(model: &KinematicModel, p: &[f64], qs: &[Vec<f64>], rng: &mut Rng) -> Table {
    let mut cols: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut origin = Origins::new();
    for (i, q) in qs.iter().enumerate() {
        let (m, r) = measured(model, p, &FRAMES, q);
        let n = |s: f64, rng: &mut Rng| Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s;
        let m = m + n(POSITION_NOISE, rng);
        let r = r * Rotation3::new(n(ORIENTATION_NOISE, rng)).into_inner();
        let uq = UnitQuaternion::from_matrix(&r);
        let s = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
        for (c, v) in ["x", "y", "z", "qx", "qy", "qz", "qw"].iter().zip([
            m.x,
            m.y,
            m.z,
            s * uq.i,
            s * uq.j,
            s * uq.k,
            s * uq.w,
        ]) {
            cols.entry((*c).into()).or_default().push(v);
        }
        origin.push_line("poses.csv", i as u64 + 2);
    }
    Table {
        rows: qs.len(),
        origin,
        columns: cols,
        ..Table::default()
    }
}

/// The problem of one `pose` measurement named `cam` (config: the sigmas of the noise) with
/// its own parameters started in closed form at the nominal robot.
fn problem(model: &KinematicModel, qs: &[Vec<f64>], t: &Table) -> Problem {
    let factory = builtin_factories()
        .into_iter()
        .find(|f| f.type_name() == "pose")
        .expect("`pose` is a built-in type");
    let config = serde_json::json!({
        "position_sigma": POSITION_NOISE,
        "orientation_sigma": ORIENTATION_NOISE,
    });
    let inst = Instance {
        name: "cam".into(),
        type_name: "pose".into(),
        measurement: factory.create(&config, t).unwrap(),
        q: JointRows::from_vecs(qs).unwrap(),
        origin: t.origin.clone(),
        payload: None,
        own_start: 0,
        own_len: 0,
        res_start: 0,
    };
    let mut pr = Problem::new(model.clone(), model.params.clone(), vec![inst]);
    let x = pr.params.values();
    let mut buf = PoseBuffers::default();
    let prep = pr.model.prepare(&x[..pr.n_kin()]);
    pr.fill_poses(0, &prep, &x, false, &mut buf).unwrap();
    let inst = &pr.instances[0];
    let view = buf.view(pr.n_kin());
    inst.measurement.check(&view).unwrap();
    let own = inst
        .measurement
        .initial_own(&view, &x[inst.own_start..])
        .unwrap();
    let s = inst.own_start;
    for (i, v) in own.into_iter().enumerate() {
        pr.params.params[s + i].value = v;
    }
    pr
}

#[test]
fn calibration_from_6d_poses_predicts_held_out_poses_at_the_noise_level() {
    let model = model();
    let mut rng = Rng::new(25);
    let n = 60;
    let qs: Vec<Vec<f64>> = (0..n).map(|_| random_q(&mut rng)).collect();
    let nominal = model.params.nominals();
    // which kinematic parameters 6D poses determine: found on the nominal robot
    let t0 = table(&model, &nominal, &qs, &mut rng);
    let pr0 = problem(&model, &qs, &t0);
    let free0 = identify::analyse(&pr0, &Options::default()).unwrap().free;
    let mut truth = nominal.clone();
    for &i in free0.iter().filter(|&&i| i < model.n_params()) {
        truth[i] += match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    let t = table(&model, &truth, &qs, &mut rng);
    let pr = problem(&model, &qs, &t);
    let ident = identify::analyse(&pr, &Options::default()).unwrap();
    assert_eq!(ident.free, free0);
    // the tool offsets are not seen by a tip-frame measurement: held, not estimated
    for &tp in &model.tool_params {
        assert!(!ident.free.contains(&tp));
    }
    let own_start = pr.instances[0].own_start;
    // base z and yaw go to the first joint's d and offset, the frame's copies are held
    let held: Vec<&str> = (own_start..own_start + 12)
        .filter(|i| !ident.free.contains(i))
        .map(|i| pr.params.params[i].name.as_str())
        .collect();
    let kin_free = ident.free.iter().filter(|&&i| i < model.n_params()).count();
    eprintln!("pose: held own {held:?}, {kin_free} kinematic free");
    let fp = FreeProblem {
        problem: &pr,
        free: &ident.free,
        base: pr.params.values(),
    };
    let z0: Vec<f64> = ident.free.iter().map(|&i| fp.base[i]).collect();
    let sol = lm::solve(&fp, &z0, &lm::Settings::default(), |_| {});
    assert!(sol.status.is_converged(), "{:?}", sol.status);
    let x = fp.expand(&sol.x);
    // held-out poses: the calibrated robot and frames against the noise-free truth, both
    // parts in metres-equivalent (orientation times s = position / orientation noise)
    let s = POSITION_NOISE / ORIENTATION_NOISE;
    let own = &x[own_start..own_start + 12];
    let held: Vec<Vec<f64>> = (0..200).map(|_| random_q(&mut rng)).collect();
    let (mut sum, mut worst_p, mut worst_o) = (0.0, 0.0f64, 0.0f64);
    for q in &held {
        let (mt, rt) = measured(&model, &truth, &FRAMES, q);
        let (me, re) = measured(&model, &x[..model.n_params()], own, q);
        let dp = (me - mt).norm();
        let dr = Rotation3::from_matrix_unchecked(rt.transpose() * re).angle();
        sum += dp * dp + (s * dr) * (s * dr);
        worst_p = worst_p.max(dp);
        worst_o = worst_o.max(dr);
    }
    let rms = (sum / (6.0 * held.len() as f64)).sqrt();
    // What the noise allows: a least-squares fit of p parameters to N residuals of noise
    // sigma predicts with a mean squared error per coordinate of sigma^2 p / N (the trace of
    // the hat matrix), on held-out poses drawn like the fitted ones about the same. Bound:
    // 2x that RMS. Measured (seed 25, 60 poses, 26 free): 12.7 um against 13.4 um allowed.
    let p = ident.free.len() as f64;
    let allowed = POSITION_NOISE * (p / (6.0 * n as f64)).sqrt();
    eprintln!(
        "pose: {} free, held-out RMS {:.2} um (allowed {:.2} um), worst {:.2} um, {:.1} urad",
        ident.free.len(),
        rms * 1e6,
        allowed * 1e6,
        worst_p * 1e6,
        worst_o * 1e6
    );
    assert!(rms < 2.0 * allowed, "{rms} vs {allowed}");
    // and the start was not the answer: the nominal robot predicts far worse
    let (mut sum0, held0) = (0.0, &held[..50]);
    for q in held0 {
        let (mt, _) = measured(&model, &truth, &FRAMES, q);
        let (m0, _) = measured(&model, &nominal, &fp.base[own_start..own_start + 12], q);
        sum0 += (m0 - mt).norm_squared();
    }
    assert!((sum0 / (3.0 * 50.0)).sqrt() > 20.0 * allowed);
    // a poor start: the frame and the marker 20 mm / 10 deg off the truth (the held copies
    // stay at the closed form) converges to the same predictions
    let mut poor = fp.base.clone();
    for (k, d) in [0.02, -0.02, 0.02, 0.1745, -0.1745, 0.1745]
        .iter()
        .enumerate()
    {
        poor[own_start + k] = FRAMES[k] + d / 3f64.sqrt();
        poor[own_start + 6 + k] = FRAMES[6 + k] - d / 3f64.sqrt();
    }
    let zp: Vec<f64> = ident.free.iter().map(|&i| poor[i]).collect();
    let sp = lm::solve(&fp, &zp, &lm::Settings::default(), |_| {});
    assert!(sp.status.is_converged(), "{:?}", sp.status);
    let xp = fp.expand(&sp.x);
    let ownp = &xp[own_start..own_start + 12];
    let apart = (held.iter().take(50))
        .map(|q| {
            let (a, _) = measured(&model, &x[..model.n_params()], own, q);
            let (b, _) = measured(&model, &xp[..model.n_params()], ownp, q);
            (a - b).norm()
        })
        .fold(0.0, f64::max);
    eprintln!(
        "pose: the poor start predicts {:.2e} m from the closed-form one",
        apart
    );
    // measured 5.3e-13 m (LM stops at a relative step of 1e-14): margin 10
    assert!(apart < 5e-12, "{apart}");
}

#[test]
fn repeated_shots_give_the_noise_of_a_shot() {
    // 80 poses of 3 shots each (labels `pose`): the pooled scatter of 480 degrees of freedom
    // estimates the position noise within 3 / sqrt(2 * 480) = 10 % (3 sigma)
    let model = model();
    let mut rng = Rng::new(8);
    let qs: Vec<Vec<f64>> = (0..80).map(|_| random_q(&mut rng)).collect();
    let shots: Vec<Vec<f64>> = qs
        .iter()
        .flat_map(|q| [q.clone(), q.clone(), q.clone()])
        .collect();
    let mut t = table(&model, &model.params.nominals(), &shots, &mut rng);
    let mut labels = kincal_plugin_sdk::Series::new();
    for i in 0..shots.len() {
        labels.push(&format!("p{}", i / 3));
    }
    t.labels.insert("pose".into(), labels);
    let pr = problem(&model, &shots, &t);
    let m = &pr.instances[0].measurement;
    assert_eq!(m.residual_count(), 6 * 80);
    let s = m.repeat_scatter().unwrap();
    assert_eq!((s.dof, s.averaged, s.shots), (480, 80, 240));
    let rel = s.shot_sigma / POSITION_NOISE - 1.0;
    assert!(rel.abs() < 0.1, "{rel}");
    assert!((s.sigma - s.shot_sigma / 3f64.sqrt()).abs() < 1e-15);
    // the residual poses use the tip pose of each pose's first row: the averaged fit is as
    // good as the noise of a mean of 3 shots, sigma / sqrt(3) = 28.9 um (measured 31.8 um at
    // the closed-form start, 48.6 um for a shot)
    let (mut r, x) = (vec![0.0; 480], pr.params.values());
    pr.evaluate(&x, &mut r, None).unwrap();
    let rms = (r[..240].iter().map(|v| v * v).sum::<f64>() / 240.0).sqrt();
    eprintln!(
        "pose: shot sigma {:.2} um, fit RMS at the closed form {:.2} um",
        s.shot_sigma * 1e6,
        rms * 1e6
    );
    assert!(
        rms < 1.2 * POSITION_NOISE / 3f64.sqrt() && rms > 0.5 * POSITION_NOISE / 3f64.sqrt(),
        "{rms}"
    );
}

#[test]
fn a_pose_block_without_orientation_columns_is_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let model = model();
    let mut rng = Rng::new(3);
    let mut csv = model.joint_names.join(",");
    csv.push_str(",x,y,z\n");
    for _ in 0..10 {
        let q = random_q(&mut rng);
        let (m, _) = measured(&model, &model.params.nominals(), &FRAMES, &q);
        let v: Vec<String> = q
            .iter()
            .chain(m.as_slice())
            .map(|v| format!("{v:e}"))
            .collect();
        csv.push_str(&v.join(","));
        csv.push('\n');
    }
    std::fs::write(dir.path().join("poses.csv"), csv).unwrap();
    let robot = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur10e.dh.yaml");
    let cfg = format!(
        "robot: {{dh: {}}}\nmeasurements:\n  - {{name: cam, type: pose, file: poses.csv, position_sigma: 5.0e-5, orientation_sigma: 2.0e-4}}\noutput: {{dir: out}}\n",
        robot.display()
    );
    std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
    let e = kincal::Run::from_config(dir.path().join("run.yaml"))
        .err()
        .expect("no orientation columns");
    let s = e.to_string();
    assert!(
        s.contains("cam") && s.contains("qx, qy, qz, qw") && s.contains("roll, pitch, yaw"),
        "{s}"
    );
}
