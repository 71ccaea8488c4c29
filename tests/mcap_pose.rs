//! 6D poses from a recording, through the host end to end (issue 25): an MCAP file with joint
//! states (CDR, 100 Hz) and `geometry_msgs/msg/PoseStamped` of a body on the tool (50 Hz, per
//! sample 0.05 mm / 0.2 mrad noise, the quaternion's sign flipping every other sample), written
//! here with the mcap crate and the hand-written CDR encoder of tests/targets_data.rs, of a
//! hidden perturbed UR10e; `type: pose` with `pose_topic` calibrates it: the measuring frame,
//! the marker and the robot's middle rows agree with the truth within 3 reported std (measured:
//! the largest |z| 1.58).

use std::collections::BTreeMap;
use std::path::Path;

use crate::common::{UR10E_DH, dh};
use crate::sensors::UR10E_TRUTH;
use crate::targets_data::{CdrOut, T0};
use kincal::kinematics::KinematicModel;
use kincal::simulate::Rng;
use mcap::records::MessageHeader;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Dwell k is still from `k * PERIOD` to `k * PERIOD + STILL` s, then moves to the next.
const PERIOD: f64 = 1.6;
const STILL: f64 = 1.0;
const DWELLS: usize = 40;
const POS_NOISE: f64 = 0.05e-3;
const ROT_NOISE: f64 = 0.2e-3;

fn frame() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(-1.2, 1.3, 0.2),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 120f64.to_radians()),
    )
}

fn marker() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.025, 0.07),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 45f64.to_radians()),
    )
}

/// The body's true pose in the measuring frame at joints `q` (the truth's tip frame, no TCP).
fn body_pose(truth: &KinematicModel, q: &[f64]) -> Isometry3<f64> {
    let mut p = truth.params.nominals();
    for &k in &truth.tool_params {
        p[k] = 0.0;
    }
    let tip = truth.prepare(&p).pose(q);
    let tip = Isometry3::from_parts(
        Translation3::from(tip.position),
        UnitQuaternion::from_matrix(&tip.rotation),
    );
    frame() * tip * marker()
}

fn recording(path: &Path) {
    let truth = KinematicModel::from_dh(&dh(UR10E_TRUTH));
    let names = KinematicModel::from_dh(&dh(UR10E_DH)).joint_names;
    let mut rng = Rng::new(21);
    let qs: Vec<Vec<f64>> = (0..DWELLS)
        .map(|_| (0..6).map(|_| rng.range(-2.5, 2.5)).collect())
        .collect();
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new().profile("ros2").create(f).unwrap();
    let meta = BTreeMap::new();
    let js = (w.add_schema("sensor_msgs/msg/JointState", "ros2msg", b"#")).unwrap();
    let joints = w.add_channel(js, "/joint_states", "cdr", &meta).unwrap();
    let ps = (w.add_schema("geometry_msgs/msg/PoseStamped", "ros2msg", b"#")).unwrap();
    let body = w.add_channel(ps, "/body", "cdr", &meta).unwrap();
    let end = DWELLS as f64 * PERIOD - (PERIOD - STILL);
    let (mut seq, mut flip) = (0u32, false);
    for i in 0..(end * 100.0) as usize {
        let t = i as f64 / 100.0;
        let ns = T0 + (t * 1e9).round() as u64;
        let k = ((t / PERIOD) as usize).min(DWELLS - 1);
        let s = ((t - k as f64 * PERIOD - STILL) / (PERIOD - STILL)).clamp(0.0, 1.0);
        let next = &qs[(k + 1).min(DWELLS - 1)];
        let q: Vec<f64> = (0..6)
            .map(|j| qs[k][j] + s * (next[j] - qs[k][j]))
            .collect();
        let mut c = CdrOut::new();
        c.header(ns, "");
        c.u32(6);
        names.iter().for_each(|n| c.string(n));
        c.u32(6);
        q.iter().for_each(|&v| c.f64(v));
        c.u32(0);
        c.u32(0);
        let h = MessageHeader {
            channel_id: joints,
            sequence: i as u32,
            log_time: ns,
            publish_time: ns,
        };
        w.write_to_known_channel(&h, &c.0).unwrap();
        if i % 2 != 0 {
            continue;
        }
        let m = body_pose(&truth, &q);
        let p = m.translation.vector
            + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * POS_NOISE;
        let d = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * ROT_NOISE;
        let r = (m.rotation * UnitQuaternion::from_scaled_axis(d)).into_inner();
        flip = !flip;
        let sign = if flip { -1.0 } else { 1.0 };
        let mut c = CdrOut::new();
        c.header(ns, "mocap");
        [p.x, p.y, p.z].into_iter().for_each(|v| c.f64(v));
        [r.i, r.j, r.k, r.w]
            .into_iter()
            .for_each(|v| c.f64(sign * v));
        let h = MessageHeader {
            channel_id: body,
            sequence: seq,
            log_time: ns,
            publish_time: ns,
        };
        seq += 1;
        w.write_to_known_channel(&h, &c.0).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn poses_from_a_recording_calibrate_the_robot_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    recording(&dir.path().join("rec.mcap"));
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    // the dwell means: ~40 samples each, 0.05 mm / sqrt(40) per axis; the sigmas' ratio
    // weighs orientation against position
    let cfg = "robot: {dh: robot.dh.yaml}\nmodel: dh\nparameters:\n  - {match: \"*\", status: identify}\n\
        measurements:\n  - {name: body, type: pose, file: rec.mcap, topic: /joint_states, pose_topic: /body, position_sigma: 5.0e-5, orientation_sigma: 2.0e-4}\n\
        solver: {method: lm, max_iterations: 100}\noutput: {dir: out}\n";
    std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
    let run = kincal::calibrate::prepare(&dir.path().join("run.yaml"), None).unwrap();
    assert_eq!(run.problem.instances[0].q.len(), DWELLS);
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let param = |name: &str| {
        let i = (run.problem.params.params.iter())
            .position(|p| p.name == name)
            .unwrap_or_else(|| panic!("no parameter {name}"));
        (out.x[i], out.std[i])
    };
    for (name, t) in [
        ("body.x", -1.2),
        ("body.y", 1.3),
        ("body.z", 0.2),
        ("body.yaw", 120f64.to_radians()),
        ("body.marker.x", 0.0),
        ("body.marker.y", 0.025),
        ("body.marker.z", 0.07),
        ("body.marker.yaw", 45f64.to_radians()),
        ("shoulder_lift_joint.a", -0.6122),
        ("elbow_joint.a", -0.572),
    ] {
        let (x, s) = param(name);
        assert!(s.is_finite() && s > 0.0, "{name}: std {s}");
        let z = (x - t) / s;
        assert!(z.abs() < 3.0, "{name}: {x} vs truth {t} ({z:.2} std)");
    }
}
