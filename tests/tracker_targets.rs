//! `tracker` with several targets inside the host's problem: the Jacobian through the tip-frame
//! poses (`Measurement::uses_tool` false) against central differences, block evaluation, and
//! simulated laser-tracker data of three reflectors (0.02 mm noise, 10 % of the sightings
//! missing) on a 6-joint and a 7-joint arm with a perturbed geometry and a hidden truth:
//! frame, offsets and geometry recovered within their standard deviations, held-out
//! predictions at the noise level, and the closed-form start (frame 20 mm / 10 deg off, offsets
//! unknown) converging to the answer of a start at the truth.
//!
//! Tables are built by hand (labels `target`); the CSV reading of the label columns is the
//! host's.

use crate::common::{SKEWED7_MDH, UR10E_DH, dh};
use kincal::data::JointRows;
use kincal::kinematics::KinematicModel;
use kincal::problem::{BlockMode, Instance, Problem};
use kincal::rng::Rng;
use kincal::solver::{EvalError, LeastSquares, lm};
use kincal_plugin_sdk::{MeasurementFactory, Poses, Table};
use kincal_tracker::{TrackerFactory, rotation_rpy};
use nalgebra::{DMatrix, Matrix3, Rotation3, Unit, Vector3};

const NOISE: f64 = 0.02e-3;
const OFFSETS: [[f64; 3]; 3] = [[0.06, 0.0, 0.05], [-0.03, 0.05, 0.04], [-0.03, -0.05, 0.08]];
const LABELS: [&str; 3] = ["A", "B", "C"];

/// A simulated recording: per row (one sighting) the joints, the target and the reading.
struct Recording {
    q: Vec<Vec<f64>>,
    target: Vec<usize>,
    measured: Vec<Vector3<f64>>,
}

/// The frame of the truth: 20 mm and 10 deg off the identity.
fn true_frame() -> [f64; 6] {
    let axis = Unit::new_normalize(Vector3::new(0.3, -1.0, 0.5));
    let (r, p, y) = Rotation3::from_axis_angle(&axis, 10f64.to_radians()).euler_angles();
    [0.012, -0.016, 0.0, r, p, y]
}

fn random_q(rng: &mut Rng, dof: usize) -> Vec<f64> {
    (0..dof).map(|_| rng.range(-2.5, 2.5)).collect()
}

/// Readings of the targets at `poses` random joint vectors by the robot `x_kin` in frame
/// `frame` (tracker noise `noise`), each sighting missing with probability `missing`.
fn record(
    model: &KinematicModel,
    x_kin: &[f64],
    frame: [f64; 6],
    poses: usize,
    (noise, missing): (f64, f64),
    rng: &mut Rng,
) -> Recording {
    // the tip frame: the model without its TCP
    let mut x_tip = x_kin.to_vec();
    for &k in &model.tool_params {
        x_tip[k] = 0.0;
    }
    let prep = model.prepare(&x_tip);
    let [r, ..] = rotation_rpy(frame[3], frame[4], frame[5]);
    let t = Vector3::new(frame[0], frame[1], frame[2]);
    let mut rec = Recording {
        q: Vec::new(),
        target: Vec::new(),
        measured: Vec::new(),
    };
    for _ in 0..poses {
        let q = random_q(rng, model.joint_names.len());
        let tip = prep.pose(&q);
        for (j, d) in OFFSETS.iter().enumerate() {
            if rng.range(0.0, 1.0) < missing {
                continue;
            }
            let e = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * noise;
            let p = tip.position + tip.rotation * Vector3::from(*d);
            rec.q.push(q.clone());
            rec.target.push(j);
            rec.measured.push(r * p + t + e);
        }
    }
    rec
}

/// The table of a recording (`data.csv`, row `i` at line `i + 2`).
fn table(rec: &Recording) -> Table {
    let n = rec.measured.len();
    let mut t = Table {
        rows: n,
        origin: (0..n).map(|i| format!("data.csv:{}", i + 2)).collect(),
        ..Table::default()
    };
    for (c, name) in ["x", "y", "z"].iter().enumerate() {
        t.columns
            .insert((*name).into(), rec.measured.iter().map(|p| p[c]).collect());
    }
    (t.labels).insert(
        "target".into(),
        rec.target.iter().map(|&j| LABELS[j]).collect(),
    );
    t
}

/// The problem of one multi-target tracker `trk` of the recording `rec` on `model`.
fn problem(model: &KinematicModel, rec: &Recording) -> Problem {
    let m = TrackerFactory
        .create(&serde_json::json!({}), &table(rec))
        .unwrap();
    let dof = model.joint_names.len();
    let inst = Instance {
        name: "trk".into(),
        type_name: "tracker".into(),
        measurement: m,
        q: JointRows::from_rows(dof, rec.q.iter().map(|q| q.as_slice())).unwrap(),
        origin: table(rec).origin,
        payload: None,
        own_start: 0,
        own_len: 0,
        res_start: 0,
    };
    Problem::new(model.clone(), model.params.clone(), vec![inst])
}

/// The nominal model with a TCP the tracker must not use.
fn model_of(text: &str) -> (KinematicModel, Vec<f64>) {
    let model = KinematicModel::from_dh(&dh(text));
    let mut x = model.params.nominals();
    for (c, v) in [0.01, -0.02, 0.2].iter().enumerate() {
        x[model.tool_params[c]] = *v;
    }
    (model, x)
}

/// The own parameters of the truth: frame then the offsets.
fn own_truth(frame: [f64; 6]) -> Vec<f64> {
    let mut x = frame.to_vec();
    x.extend(OFFSETS.iter().flatten());
    x
}

#[test]
fn the_problem_jacobian_through_tip_poses_matches_central_differences() {
    let (model, x_kin) = model_of(UR10E_DH);
    let mut rng = Rng::new(3);
    let rec = record(&model, &x_kin, true_frame(), 12, (1e-3, 0.1), &mut rng);
    let mut pr = problem(&model, &rec);
    let mut x = x_kin.clone();
    x.extend(own_truth(true_frame()));
    // off the truth, so no residual is zero
    for (i, v) in x.iter_mut().enumerate() {
        *v += 1e-3 * ((i as f64) * 0.7).sin();
    }
    let n = pr.n_residuals;
    let np = pr.params.len();
    let mut r = vec![0.0; n];
    let mut j = DMatrix::zeros(n, np);
    pr.evaluate(&x, &mut r, Some(&mut j)).unwrap();
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    for k in 0..np {
        let (mut a, mut b) = (x.clone(), x.clone());
        a[k] += h;
        b[k] -= h;
        let (mut ra, mut rb) = (vec![0.0; n], vec![0.0; n]);
        pr.evaluate(&a, &mut ra, None).unwrap();
        pr.evaluate(&b, &mut rb, None).unwrap();
        for i in 0..n {
            worst = worst.max(((ra[i] - rb[i]) / (2.0 * h) - j[(i, k)]).abs());
        }
    }
    // measured 2.6e-10 (rounding of ~1 m residuals over h); a missing rotation term ~0.1
    assert!(worst < 1e-9, "{worst:e}");
    // the tracker does not use the TCP: its columns are zero
    for &k in &model.tool_params {
        assert!(j.column(k).iter().all(|v| *v == 0.0));
    }
    // block by block: the same residuals and Jacobian
    pr.set_block_mode(BlockMode::Always);
    let mut r2 = vec![0.0; n];
    let mut j2 = DMatrix::zeros(n, np);
    pr.evaluate(&x, &mut r2, Some(&mut j2)).unwrap();
    let d = (r.iter().zip(&r2)).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(d < 1e-15 && (&j - &j2).amax() < 1e-13, "{d:e}");
}

/// The problem over the parameters `free` of a full vector (the others held).
struct Free<'a> {
    problem: &'a Problem,
    full: Vec<f64>,
    free: Vec<usize>,
}

impl Free<'_> {
    fn full(&self, x: &[f64]) -> Vec<f64> {
        let mut f = self.full.clone();
        for (&i, v) in self.free.iter().zip(x) {
            f[i] = *v;
        }
        f
    }
}

impl LeastSquares for Free<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }
    fn n_residuals(&self) -> usize {
        self.problem.n_residuals
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        (self.problem.evaluate(&self.full(x), r, None)).map_err(|e| EvalError::new(e.to_string()))
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), EvalError> {
        let mut cols = vec![None; self.full.len()];
        for (c, &i) in self.free.iter().enumerate() {
            cols[i] = Some(c);
        }
        (self
            .problem
            .evaluate_columns(&self.full(x), r, Some((j, &cols))))
        .map_err(|e| EvalError::new(e.to_string()))
    }
}

/// The closed-form start of the tracker's own parameters from the nominal tip poses.
fn closed_form_start(pr: &Problem, rec: &Recording, x_nominal: &[f64]) -> Vec<f64> {
    let prep = pr.model.prepare(x_nominal);
    let tcp: Vec<(Vector3<f64>, Matrix3<f64>)> = (rec.q.iter())
        .map(|q| {
            let p = prep.pose(q);
            (p.position, p.rotation)
        })
        .collect();
    // the tip frame: the nominal pose without the TCP
    let tool = Vector3::from_fn(|c, _| x_nominal[pr.model.tool_params[c]]);
    let pos: Vec<[f64; 3]> = (tcp.iter()).map(|(p, r)| (p - r * tool).into()).collect();
    let rot: Vec<[f64; 9]> = (tcp.iter())
        .map(|(_, r)| r.as_slice().try_into().unwrap())
        .collect();
    let poses = Poses {
        rows: pos.len(),
        n_kin: 0,
        position: &pos,
        rotation: &rot,
        dpos: &[],
        drot: &[],
    };
    let m = &pr.instances[0].measurement;
    m.check(&poses).unwrap();
    m.initial_own(&poses, &[0.0; 15]).unwrap()
}

/// Simulated three-reflector calibration of `text` with the kinematic parameters `free`
/// perturbed (1 mm / 0.1 deg) and estimated with the tracker's own.
fn simulated_truth_is_recovered(text: &str, free: &[&str], seed: u64) {
    let (model, x_nom) = model_of(text);
    let mut rng = Rng::new(seed);
    let kin: Vec<usize> = (free.iter())
        .map(|n| model.params.index(n).unwrap_or_else(|| panic!("{n}")))
        .collect();
    let mut x_true = x_nom.clone();
    for &i in &kin {
        x_true[i] += match model.params.params[i].unit {
            kincal::params::Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    let rec = record(&model, &x_true, true_frame(), 60, (NOISE, 0.1), &mut rng);
    let pr = problem(&model, &rec);
    let nk = model.n_params();
    let mut free_idx = kin.clone();
    free_idx.extend(nk..nk + 15);
    let mut truth = x_true.clone();
    truth.extend(own_truth(true_frame()));
    // poor start: nominal geometry, closed-form frame and offsets (from d = 0)
    let mut start = x_nom.clone();
    start.extend(closed_form_start(&pr, &rec, &x_nom));
    let solve = |x0: &[f64]| {
        let f = Free {
            problem: &pr,
            full: x0.to_vec(),
            free: free_idx.clone(),
        };
        let x: Vec<f64> = free_idx.iter().map(|&i| x0[i]).collect();
        let s = lm::solve(&f, &x, &lm::Settings::default(), |_| {});
        assert!(s.status.is_converged(), "{:?}", s.status);
        (f.full(&s.x), s)
    };
    let (x, sol) = solve(&start);
    let (x_t, _) = solve(&truth);
    // the same answer from both starts
    for &i in &free_idx {
        assert!((x[i] - x_t[i]).abs() < 1e-9, "{}", pr.params.params[i].name);
    }
    // within the standard deviations sigma^2 (J^T J)^-1 at the known noise
    let jtj = sol.jacobian.transpose() * &sol.jacobian;
    let cov = jtj.try_inverse().expect("identifiable") * NOISE * NOISE;
    let mut worst: f64 = 0.0;
    for (c, &i) in free_idx.iter().enumerate() {
        let z = (x[i] - truth[i]) / cov[(c, c)].sqrt();
        worst = worst.max(z.abs());
    }
    // 24 or 22 normal deviates: |z| < 4 for all with probability > 0.998
    // measured 2.7 (6 joints) and 1.7 (7 joints)
    assert!(worst < 4.0, "worst {worst} sigma");
    // the fit residual at the noise: chi-square of ~m - p dof
    let m = pr.n_residuals as f64;
    let rms = (sol.final_cost / (m - free_idx.len() as f64)).sqrt();
    // measured 1.04 and 1.00 NOISE; the std of this ratio is 1 / sqrt(2 dof) = 0.033
    assert!((rms / NOISE - 1.0).abs() < 0.15, "fit {rms:e}");
    // held-out poses, noise-free truth: a prediction error of sigma sqrt(p / m) per
    // coordinate (the estimate's noise carried to poses like the fitted ones); bound 2x
    let held = record(&model, &x_true, true_frame(), 40, (0.0, 0.0), &mut rng);
    let hp = problem(&model, &held);
    let mut r = vec![0.0; hp.n_residuals];
    hp.evaluate(&x, &mut r, None).unwrap();
    let pred = (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt();
    let allowed = NOISE * (free_idx.len() as f64 / m).sqrt();
    // measured 0.97 and 0.97 of `allowed`
    assert!(pred < 2.0 * allowed, "held-out {pred:e} vs {allowed:e}");
    let mut r0 = vec![0.0; hp.n_residuals];
    hp.evaluate(&start, &mut r0, None).unwrap();
    let before = (r0.iter().map(|v| v * v).sum::<f64>() / r0.len() as f64).sqrt();
    // the nominal geometry predicts 1.4 and 2.3 mm: 340 and 530 times worse
    assert!(before > 100.0 * pred, "{before:e} vs {pred:e}");
}

#[test]
fn three_reflectors_on_a_six_joint_arm_recover_the_hidden_truth() {
    simulated_truth_is_recovered(
        UR10E_DH,
        &[
            "shoulder_lift_joint.a",
            "elbow_joint.a",
            "shoulder_lift_joint.alpha",
            "elbow_joint.alpha",
            "wrist_1_joint.d",
            "wrist_1_joint.alpha",
            "wrist_2_joint.d",
            "elbow_joint.theta",
            "wrist_1_joint.theta",
        ],
        7,
    );
}

#[test]
fn three_reflectors_on_a_seven_joint_arm_recover_the_hidden_truth() {
    simulated_truth_is_recovered(
        SKEWED7_MDH,
        &[
            "j2.a", "j3.d", "j4.a", "j5.d", "j5.a", "j3.alpha", "j4.alpha",
        ],
        8,
    );
}
