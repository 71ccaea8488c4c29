//! The measuring frames of a solved run, exported ([`crate::identify::measuring_frames`]):
//! report.json `frames` ([`frame_estimates`]) and one `<name>_frame.yaml` per frame
//! ([`frame_files`]) in the output set. A frame is the pose of the robot base in the measuring
//! system's frame (a tracker, a motion-capture system): `p_frame = R p_base + t`, with
//! `R = Rz(yaw) Ry(pitch) Rx(roll)` (URDF rpy). The format is docs/outputs.md.

use crate::identify::measuring_frames;
use crate::model::export_value;
use crate::run::{Outcome, RobotSource, Run};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// One measuring frame of a run at the estimate (SI units: m, rad).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameEstimate {
    /// The measurement that owns the frame (its parameters are `<measurement>.x..yaw`).
    pub measurement: String,
    /// The robot base's origin in the measuring frame (m).
    pub xyz: [f64; 3],
    /// Its orientation, URDF roll, pitch, yaw (rad).
    pub rpy: [f64; 3],
    /// Standard deviations of `x, y, z, roll, pitch, yaw` (m, rad); null where a parameter was
    /// not estimated.
    pub std: [f64; 6],
    /// A frame of a measurement exported as a URDF link (a camera's optical frame): the link
    /// (then `xyz`, `rpy` place it in `parent`: `p_parent = T p_link`); absent for a measuring
    /// frame (the base in the measuring system).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link: Option<String>,
    /// The parent link of `link` in calibrated.urdf (the tip link or the base link).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parent: Option<String>,
}

impl FrameEstimate {
    /// The transform `T` (base to measuring frame: `p_frame = T p_base`).
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz;
        let [r, p, w] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, w),
        )
    }
}

/// The measuring frames of a solved run at its estimate `out.x`, with their standard
/// deviations `out.std`, in measurement order (the frames of the robot base in a measuring
/// system, [`kincal_plugin_sdk::FrameRole::BaseInMeasuring`]; not a camera's frames).
pub fn frame_estimates(run: &Run, out: &Outcome) -> Vec<FrameEstimate> {
    let problem = &run.problem;
    measuring_frames(problem)
        .into_iter()
        .filter(|f| f.role == kincal_plugin_sdk::FrameRole::BaseInMeasuring)
        .map(|f| {
            let v = |k: usize| out.x.get(f.params[k]).copied().unwrap_or(f64::NAN);
            let s = |k: usize| out.std.get(f.params[k]).copied().unwrap_or(f64::NAN);
            FrameEstimate {
                measurement: problem.instances[f.instance].name.clone(),
                xyz: [v(0), v(1), v(2)],
                rpy: [v(3), v(4), v(5)],
                std: [s(0), s(1), s(2), s(3), s(4), s(5)],
                link: None,
                parent: None,
            }
        })
        .collect()
}

/// The robot's base link name in the exported model (the URDF's base link, `base_link` for a
/// DH table).
pub fn base_link(run: &Run) -> String {
    match &run.robot {
        RobotSource::Urdf(src) => src.chain.base_link.clone(),
        RobotSource::Dh(_) => "base_link".into(),
    }
}

/// A YAML number (`export_value`: float noise below the export threshold is the 0 it stands
/// for; shortest round-trip text).
fn num(v: f64) -> String {
    let v = export_value(v);
    if v.is_finite() {
        format!("{v:?}")
    } else {
        ".nan".into()
    }
}

/// The rows of the 4x4 homogeneous matrix of `t`, as YAML flow sequences.
fn matrix_rows(t: &Isometry3<f64>) -> String {
    let m = t.to_homogeneous();
    let mut s = String::new();
    for i in 0..4 {
        let row: Vec<String> = (0..4).map(|j| num(m[(i, j)])).collect();
        s.push_str(&format!("  - [{}]\n", row.join(", ")));
    }
    s
}

/// `<name>_frame.yaml` of frame `f` of a run whose base link is `base` (see docs/outputs.md):
/// the base in the measuring frame as xyz/rpy, its 4x4 matrix and the inverse, the standard
/// deviations, units and which frame is the parent.
pub fn frame_yaml(f: &FrameEstimate, type_name: &str, base: &str, run_id: &str) -> String {
    let t = f.isometry();
    let inv = t.inverse();
    let (ir, ip, iy) = inv.rotation.euler_angles();
    let list = |v: &[f64]| v.iter().map(|x| num(*x)).collect::<Vec<_>>().join(", ");
    let name = &f.measurement;
    let mut s = format!(
        "# The robot base in the measuring frame of `{name}` ({type_name}), estimated by kincal {} (run {run_id}).\n\
         # p_{name} = R p_{base} + t, R = Rz(yaw) Ry(pitch) Rx(roll) (URDF rpy); as a ROS static transform:\n\
         # ros2 run tf2_ros static_transform_publisher --x X --y Y --z Z --roll R --pitch P --yaw W --frame-id {name} --child-frame-id {base}\n",
        env!("CARGO_PKG_VERSION")
    );
    s.push_str(&format!("run_id: {run_id}\n"));
    s.push_str(&format!("measurement: {name}\ntype: {type_name}\n"));
    s.push_str(&format!(
        "parent: {name}  # the measuring system's frame\nchild: {base}  # the robot's base link\n"
    ));
    s.push_str("units: {length: m, angle: rad}\n");
    s.push_str(&format!(
        "xyz: [{}]\nrpy: [{}]\n",
        list(&f.xyz),
        list(&f.rpy)
    ));
    s.push_str(&format!(
        "std: {{xyz: [{}], rpy: [{}]}}\n",
        list(&f.std[..3]),
        list(&f.std[3..])
    ));
    s.push_str(
        "# 4x4 homogeneous matrix, row-major: the base in the measuring frame (parent <- child)\n",
    );
    s.push_str("matrix:\n");
    s.push_str(&matrix_rows(&t));
    s.push_str("# its inverse: the measuring frame in the base frame (child <- parent)\n");
    s.push_str(&format!(
        "inverse_xyz: [{}]\ninverse_rpy: [{}]\ninverse:\n",
        list(inv.translation.vector.as_slice()),
        list(&[ir, ip, iy])
    ));
    s.push_str(&matrix_rows(&inv));
    s
}

/// The `<name>_frame.yaml` texts of a solved run, one per measuring frame: (the measurement's
/// name, the text); the caller makes the name file-safe.
pub fn frame_files(run: &Run, out: &Outcome, run_id: &str) -> Vec<(String, String)> {
    let base = base_link(run);
    frame_estimates(run, out)
        .iter()
        .map(|f| {
            let type_name = (run.problem.instances.iter())
                .find(|i| i.name == f.measurement)
                .map_or("", |i| i.type_name.as_str());
            (
                f.measurement.clone(),
                frame_yaml(f, type_name, &base, run_id),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The YAML's matrix, its inverse and rpy agree with each other and with xyz/rpy.
    #[test]
    fn frame_yaml_matrix_and_inverse_agree_with_xyz_rpy() {
        let f = FrameEstimate {
            measurement: "trk".into(),
            xyz: [1.9, -0.7, -0.25],
            rpy: [0.01, -0.02, 2.2],
            std: [1e-6, 2e-6, 3e-6, 1e-7, 2e-7, f64::NAN],
            link: None,
            parent: None,
        };
        let text = frame_yaml(&f, "tracker", "base_link", "r1");
        let v: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
        let rows = |k: &str| -> nalgebra::Matrix4<f64> {
            let m = v[k].as_sequence().unwrap();
            nalgebra::Matrix4::from_fn(|i, j| m[i][j].as_f64().unwrap())
        };
        let (m, inv) = (rows("matrix"), rows("inverse"));
        assert!((m * inv - nalgebra::Matrix4::identity()).norm() < 1e-12);
        // R = Rz(yaw) Ry(pitch) Rx(roll), written out independently
        let (r, p, y) = (0.01f64, -0.02f64, 2.2f64);
        let rz =
            nalgebra::Matrix3::new(y.cos(), -y.sin(), 0.0, y.sin(), y.cos(), 0.0, 0.0, 0.0, 1.0);
        let ry =
            nalgebra::Matrix3::new(p.cos(), 0.0, p.sin(), 0.0, 1.0, 0.0, -p.sin(), 0.0, p.cos());
        let rx =
            nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, r.cos(), -r.sin(), 0.0, r.sin(), r.cos());
        let rot = rz * ry * rx;
        assert!((m.fixed_view::<3, 3>(0, 0) - rot).norm() < 1e-12);
        assert_eq!(m[(0, 3)], 1.9);
        let inv_rpy: Vec<f64> = (v["inverse_rpy"].as_sequence().unwrap().iter())
            .map(|x| x.as_f64().unwrap())
            .collect();
        let back = UnitQuaternion::from_euler_angles(inv_rpy[0], inv_rpy[1], inv_rpy[2]);
        assert!((back.to_rotation_matrix().matrix() - inv.fixed_view::<3, 3>(0, 0)).norm() < 1e-12);
        assert_eq!(v["parent"].as_str(), Some("trk"));
        assert_eq!(v["child"].as_str(), Some("base_link"));
        assert!(v["std"]["rpy"][2].as_f64().unwrap().is_nan());
    }
}
