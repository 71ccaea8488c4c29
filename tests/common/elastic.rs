//! The simulated elastostatic UR10e of the extension tests: true compliances on the
//! gravity-loaded joints, a TCP, payloads, and tracker data of it.

use super::{UR10E_DH, dh};
use kincal::kinematics::KinematicModel;
use kincal::simulate::Rng;
use kincal_elastostatic::{Load, gravity_torques};
use kincal_plugin_sdk::JointType;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::Path;

/// Tracker noise per coordinate (m).
pub const NOISE: f64 = 0.015e-3;
/// The tool point in the flange frame (m).
pub const TCP: [f64; 3] = [0.002, -0.003, 0.15];
/// True compliances (rad/(N*m)) of the compliant joints (the gravity-loaded ones: the
/// deflection of wrist 2 and 3 under 10 kg moves the tool by a few micrometres only); every
/// other joint is rigid.
pub const COMPLIANCE: [(&str, f64); 3] = [
    ("shoulder_lift_joint", 1.0e-6),
    ("elbow_joint", 2.5e-6),
    ("wrist_1_joint", 5.0e-6),
];
/// The payloads (kg) every tracker pose is measured with.
pub const PAYLOADS: [f64; 3] = [0.0, 5.0, 10.0];

/// The nominal UR10e (seed paper's DH table).
pub fn model() -> KinematicModel {
    KinematicModel::from_dh(&dh(UR10E_DH))
}

/// The load of the simulation: gravity -z, the payload at the TCP, no link masses.
pub fn payload_load() -> Load {
    Load {
        gravity: Vector3::new(0.0, 0.0, -9.81),
        payload_com: Some(Vector3::from(TCP)),
        links: Vec::new(),
    }
}

/// Gravity torques of the model at parameters `p` (the extension's computation on the host's
/// joint frames).
pub fn torques(model: &KinematicModel, p: &[f64], q: &[f64], mass: f64, load: &Load) -> Vec<f64> {
    let prep = model.prepare(p);
    let mut f = vec![0.0; kincal_plugin_sdk::extension::frames_len(model.dof())];
    model.extension_frames(&prep, q, &mut f);
    let types = vec![JointType::Revolute; model.dof()];
    gravity_torques(&f, &types, mass, TCP, load)
}

/// The nominal parameters with the TCP.
pub fn nominal_with_tcp(model: &KinematicModel) -> Vec<f64> {
    let mut p = model.params.nominals();
    for c in 0..3 {
        p[model.tool_params[c]] = TCP[c];
    }
    p
}

/// The robot base in the tracker frame.
pub fn base_in_tracker() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.7, 0.6, -0.4),
        UnitQuaternion::from_euler_angles(-0.01, 0.015, -0.9),
    )
}

/// Link angles of a robot holding encoder readings `q` under `mass` kg: the solution of
/// `q_act = q + C tau(q_act)` (fixed-point iteration; the truth's geometry).
pub fn actual_angles(model: &KinematicModel, truth: &[f64], q: &[f64], mass: f64) -> Vec<f64> {
    let load = payload_load();
    let mut q_act = q.to_vec();
    for _ in 0..5 {
        let tau = torques(model, truth, &q_act, mass, &load);
        for (j, c) in COMPLIANCE.iter() {
            let k = model.joint_names.iter().position(|n| n == j).unwrap();
            q_act[k] = q[k] + c * tau[k];
        }
    }
    q_act
}

/// Tracker CSV (joints rad, x y z mm, payload kg) for the true parameters `truth` (with the
/// compliances of `COMPLIANCE` when `elastic`): `n` poses, each held with every payload.
pub fn write_tracker_data(
    path: &Path,
    model: &KinematicModel,
    truth: &[f64],
    n: usize,
    elastic: bool,
    rng: &mut Rng,
) {
    let prep = model.prepare(truth);
    let mut s = model.joint_names.join(",");
    s.push_str(",x,y,z,payload\n");
    for _ in 0..n {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        for mass in PAYLOADS {
            let q_act = if elastic {
                actual_angles(model, truth, &q, mass)
            } else {
                q.clone()
            };
            let p = base_in_tracker() * Point3::from(prep.pose(&q_act).position);
            let m = p.coords + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * NOISE;
            for v in &q {
                let _ = write!(s, "{v:e},");
            }
            let _ = writeln!(s, "{:e},{:e},{:e},{mass}", m.x * 1e3, m.y * 1e3, m.z * 1e3);
        }
    }
    std::fs::write(path, s).unwrap();
}
