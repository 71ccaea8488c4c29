//! Universal Robots' kinematics files (the `kinematics_parameters_file` of the ROS 2
//! `ur_description`): for each of the six joints the six numbers of its URDF `<origin>`,
//!
//! ```yaml
//! kinematics:
//!   shoulder: {x: 0, y: 0, z: 0.1807, roll: 0, pitch: 0, yaw: 0}   # shoulder_pan_joint
//!   upper_arm: ...   # shoulder_lift_joint
//!   forearm: ...     # elbow_joint
//!   wrist_1: ...
//!   wrist_2: ...
//!   wrist_3: ...
//!   hash: calib_...
//! ```
//!
//! (metres, radians, `rpy` as in URDF). The frames are those of the description: the joints'
//! own origins, the first relative to `base_link_inertia` (the controller's base frame, `base_link`
//! turned by pi about z); `wrist_3_link -> flange -> tool0` is fixed. Read, written, applied to a
//! UR URDF, taken from a URDF or a calibrated chain, or turned into a URDF of its own.

use super::ModelError;
use super::chain::Chain;
use super::dh::fmt_num;
use super::urdf::{UrdfSource, parse_urdf, patch_urdf, rpy_of};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::Deserialize;
use std::path::Path;

/// The keys of the file, in joint order.
pub const UR_KEYS: [&str; 6] = [
    "shoulder",
    "upper_arm",
    "forearm",
    "wrist_1",
    "wrist_2",
    "wrist_3",
];

/// The joint of each key (a `tf_prefix` before the name is allowed).
pub const UR_JOINTS: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];

/// A UR kinematics file: the own `<origin>` of each joint as `[x, y, z, roll, pitch, yaw]`.
#[derive(Debug, Clone, PartialEq)]
pub struct UrKinematics {
    /// In the order of [`UR_KEYS`].
    pub origins: [[f64; 6]; 6],
    /// `hash:` (identifies the calibration; the driver compares it with the controller's).
    pub hash: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileOrigin {
    x: f64,
    y: f64,
    z: f64,
    roll: f64,
    pitch: f64,
    yaw: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileBody {
    shoulder: FileOrigin,
    upper_arm: FileOrigin,
    forearm: FileOrigin,
    wrist_1: FileOrigin,
    wrist_2: FileOrigin,
    wrist_3: FileOrigin,
    #[serde(default)]
    hash: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    kinematics: FileBody,
}

/// The isometry of `[x, y, z, roll, pitch, yaw]` (URDF convention).
pub fn iso_of(o: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(o[0], o[1], o[2]),
        UnitQuaternion::from_euler_angles(o[3], o[4], o[5]),
    )
}

/// `[x, y, z, roll, pitch, yaw]` of an isometry (URDF convention).
pub fn six_of(iso: &Isometry3<f64>) -> [f64; 6] {
    let t = iso.translation.vector;
    // Rounding noise of the quaternion round trip (1.5707963267948963 for pi/2) goes.
    let snap = |v: f64| {
        let q = std::f64::consts::FRAC_PI_4;
        let k = (v / q).round();
        if (v - k * q).abs() < 1e-14 { k * q } else { v }
    };
    let [r, p, y] = rpy_of(&iso.rotation);
    [t.x, t.y, t.z, snap(r), snap(p), snap(y)]
}

/// Index in `src.movable` of each UR joint, if `src` is a UR description: exactly six movable
/// joints named (up to a common prefix) as [`UR_JOINTS`], in that order.
pub fn ur_joint_indices(src: &UrdfSource) -> Option<[usize; 6]> {
    if src.movable.len() != 6 {
        return None;
    }
    let prefix = src.movable[0].name.strip_suffix(UR_JOINTS[0])?;
    for (m, want) in src.movable.iter().zip(UR_JOINTS) {
        if m.name.strip_prefix(prefix) != Some(want) {
            return None;
        }
    }
    Some([0, 1, 2, 3, 4, 5])
}

impl UrKinematics {
    /// Read a kinematics file.
    pub fn load(path: &Path) -> Result<UrKinematics, ModelError> {
        let file = path.display().to_string();
        let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(
            |source| ModelError::Io {
                file: file.clone(),
                source,
            },
        )?;
        Self::parse(&text, &file)
    }

    /// Parse the text of a kinematics file (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<UrKinematics, ModelError> {
        let f: File = crate::input::from_yaml_str(text).map_err(|m| ModelError::Parse {
            file: file.into(),
            message: format!("{m} (a UR kinematics file: `kinematics: {{shoulder: {{x, y, z, roll, pitch, yaw}}, upper_arm, forearm, wrist_1, wrist_2, wrist_3, hash}}`)"),
        })?;
        let b = f.kinematics;
        let mut origins = [[0.0; 6]; 6];
        for (k, o) in [
            &b.shoulder,
            &b.upper_arm,
            &b.forearm,
            &b.wrist_1,
            &b.wrist_2,
            &b.wrist_3,
        ]
        .into_iter()
        .enumerate()
        {
            origins[k] = [o.x, o.y, o.z, o.roll, o.pitch, o.yaw];
            for (i, key) in ["x", "y", "z", "roll", "pitch", "yaw"].iter().enumerate() {
                let v = origins[k][i];
                let check = if i < 3 {
                    crate::input::check_length(v)
                } else {
                    crate::input::check_angle(v)
                };
                check.map_err(|m| ModelError::Invalid {
                    file: file.into(),
                    element: format!("kinematics.{}.{key}", UR_KEYS[k]),
                    message: m.to_string(),
                })?;
            }
        }
        let hash = b.hash.unwrap_or_else(|| hash_of(&origins));
        Ok(UrKinematics { origins, hash })
    }

    /// A file of `origins` with a hash computed from them.
    pub fn new(origins: [[f64; 6]; 6]) -> UrKinematics {
        UrKinematics {
            hash: hash_of(&origins),
            origins,
        }
    }

    /// The file text, in the layout of `ur_description`'s `default_kinematics.yaml`; numbers
    /// round-trip exactly.
    pub fn to_yaml(&self) -> String {
        let mut out = String::from("kinematics:\n");
        for (key, o) in UR_KEYS.iter().zip(&self.origins) {
            out.push_str(&format!("  {key}:\n"));
            for (name, v) in ["x", "y", "z", "roll", "pitch", "yaw"].iter().zip(o) {
                out.push_str(&format!("    {name}: {}\n", super::urdf::num(*v)));
            }
        }
        out.push_str(&format!("  hash: {}\n", super::dh::yaml_str(&self.hash)));
        out
    }

    /// The own origins of a UR description's six joints; an error if `src` is not one.
    pub fn from_urdf(src: &UrdfSource) -> Result<UrKinematics, ModelError> {
        Self::from_chain(src, &src.chain)
    }

    /// The own origins of `chain` (joints of `src.chain`, e.g. calibrated) in `src`'s frames:
    /// `pre_fixed_k⁻¹ * chain.joints[k].origin`. The chain's tip must be `src`'s (the file
    /// cannot carry a different `wrist_3_link -> tool0`).
    pub fn from_chain(src: &UrdfSource, chain: &Chain) -> Result<UrKinematics, ModelError> {
        let idx = ur_joint_indices(src).ok_or_else(|| ModelError::Invalid {
            file: src.file.clone(),
            element: "joints".into(),
            message: format!(
                "not a Universal Robots description: a UR kinematics file needs exactly the six movable joints {} (with an optional common prefix), in that order",
                UR_JOINTS.join(", ")
            ),
        })?;
        if chain.joints.len() != 6 {
            return Err(ModelError::Invalid {
                file: src.file.clone(),
                element: "chain".into(),
                message: format!("has {} joints, a UR has 6", chain.joints.len()),
            });
        }
        let tip_err = (chain.tip.translation.vector - src.chain.tip.translation.vector).norm()
            + chain.tip.rotation.angle_to(&src.chain.tip.rotation);
        if tip_err > 1e-12 {
            return Err(ModelError::Invalid {
                file: src.file.clone(),
                element: "tip".into(),
                message: format!(
                    "the chain's wrist_3 -> tip transform differs from the URDF's by {tip_err:.3e}; a UR kinematics file keeps it fixed"
                ),
            });
        }
        let mut origins = [[0.0; 6]; 6];
        for (k, &i) in idx.iter().enumerate() {
            let own = src.movable[i].pre_fixed.inverse() * chain.joints[i].origin;
            origins[k] = six_of(&own);
        }
        Ok(UrKinematics::new(origins))
    }

    /// `src` with the six joints' own origins replaced by this file's (the URDF text patched,
    /// reparsed): how the ROS 2 description applies a kinematics file.
    pub fn apply(&self, src: &UrdfSource) -> Result<UrdfSource, ModelError> {
        let idx = ur_joint_indices(src).ok_or_else(|| ModelError::Invalid {
            file: src.file.clone(),
            element: "joints".into(),
            message: format!(
                "not a Universal Robots description (needs the movable joints {}): cannot apply a UR kinematics file",
                UR_JOINTS.join(", ")
            ),
        })?;
        let mut chain = src.chain.clone();
        for (k, &i) in idx.iter().enumerate() {
            chain.joints[i].origin = src.movable[i].pre_fixed * iso_of(&self.origins[k]);
        }
        let text = patch_urdf(src, &chain, None)?;
        let base = Some(src.chain.base_link.as_str());
        let tip = Some(src.chain.tip_link.as_str());
        parse_urdf(&text, &src.file, base, tip)
    }

    /// A URDF of the kinematics alone: `base_link_inertia -> ... -> wrist_3_link -> flange ->
    /// tool0` with the description's fixed tip frames, limits ±2π (elbow ±π) and kincal's default
    /// effort/velocity.
    pub fn to_urdf(&self, robot_name: &str) -> String {
        let links = [
            "base_link_inertia",
            "shoulder_link",
            "upper_arm_link",
            "forearm_link",
            "wrist_1_link",
            "wrist_2_link",
            "wrist_3_link",
        ];
        let o = |s: &[f64; 6]| {
            format!(
                "<origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/>",
                fmt_num(s[0]),
                fmt_num(s[1]),
                fmt_num(s[2]),
                fmt_num(s[3]),
                fmt_num(s[4]),
                fmt_num(s[5])
            )
        };
        let name: String = robot_name
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        let mut out = format!(
            "<?xml version=\"1.0\"?>\n<!-- The kinematics of a Universal Robots kinematics file (hash {}), built by kincal. -->\n<robot name=\"{}\">\n",
            self.hash
                .replace('-', "_")
                .replace(['<', '>', '&', '"'], ""),
            if name.is_empty() { "ur" } else { &name }
        );
        for l in links.iter().chain(&["flange", "tool0"]) {
            out.push_str(&format!("  <link name=\"{l}\"/>\n"));
        }
        let pi = std::f64::consts::PI;
        for k in 0..6 {
            let lim = if k == 2 { pi } else { 2.0 * pi };
            out.push_str(&format!(
                "  <joint name=\"{}\" type=\"revolute\">\n    <parent link=\"{}\"/>\n    <child link=\"{}\"/>\n    {}\n    <axis xyz=\"0 0 1\"/>\n    <limit lower=\"{}\" upper=\"{}\" effort=\"{}\" velocity=\"{}\"/>\n  </joint>\n",
                UR_JOINTS[k],
                links[k],
                links[k + 1],
                o(&self.origins[k]),
                fmt_num(-lim),
                fmt_num(lim),
                fmt_num(super::urdf::DEFAULT_EFFORT_REVOLUTE),
                fmt_num(super::urdf::DEFAULT_VELOCITY_REVOLUTE),
            ));
        }
        let h = pi / 2.0;
        out.push_str(&format!(
            "  <joint name=\"wrist_3-flange\" type=\"fixed\">\n    <parent link=\"wrist_3_link\"/>\n    <child link=\"flange\"/>\n    {}\n  </joint>\n",
            o(&[0.0, 0.0, 0.0, 0.0, -h, -h])
        ));
        out.push_str(&format!(
            "  <joint name=\"flange-tool0\" type=\"fixed\">\n    <parent link=\"flange\"/>\n    <child link=\"tool0\"/>\n    {}\n  </joint>\n</robot>\n",
            o(&[0.0, 0.0, 0.0, h, 0.0, h])
        ));
        out
    }

    /// [`UrKinematics::to_urdf`] loaded (`file` names it in errors), base
    /// `base_link_inertia`, tip `tool0`.
    pub fn to_urdf_source(&self, file: &str) -> Result<UrdfSource, ModelError> {
        parse_urdf(
            &self.to_urdf("ur"),
            file,
            Some("base_link_inertia"),
            Some("tool0"),
        )
    }
}

/// `calib_<n>`: FNV-1a (64 bit) of the 36 numbers' bits, so every change gives a new hash.
pub fn hash_of(origins: &[[f64; 6]; 6]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in origins.iter().flatten() {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("calib_{h}")
}
