//! `elastostatic`: joint compliance under gravity load, a [`ModelExtension`].
//!
//! Model: the joint angle the links really take is `q_eff = q + C * tau(q)`, with `q` the
//! encoder reading, `C = diag(c_j)` the joint compliances (rad/(N*m), the parameters
//! `<name>.<joint>.compliance`, bounded `>= 0`) and `tau(q)` the gravity torque on each joint:
//! `tau_k = sum_b (m_b g) . (w_k x (c_b - o_k))` over the bodies `b` downstream of joint `k`
//! (the payload of the row at `payload_com` in the flange frame, and the links' own weight),
//! with `w_k`, `o_k` the joint axis and a point on it.
//!
//! Lost motion (`lost_motion: T`, N*m; off by default): each joint also gets
//! `<name>.<joint>.lost_motion` `b_j` (rad, bounded `>= 0`), `q_eff = q + C tau + b tanh(tau / T)`:
//! the soft zone of a gear's torsional characteristic (a harmonic drive's lost motion, taken up
//! over a few per cent of its rated torque, `T`), which a linear compliance cannot follow. Where
//! a joint's torques stay well below `T` the term is nearly `(b / T) tau`, a compliance, and the
//! two share that joint's information (the weak analysis then holds one of them).
//!
//! The torques are evaluated on the joint frames the host passes for every evaluation, i.e. at
//! the *current* kinematic parameters (they follow the geometry as it is fitted; their
//! derivative with respect to the geometry is second order and left out of the Jacobian, so
//! the solver's iterations are a fixed point in it). `d dq_j / d c_j = tau_j` is exact.
//!
//! Link masses: `link_masses: FILE` (a YAML `links: {<link>: {mass: kg, com: [x, y, z]}}`, the
//! centre of mass in the link's own frame, relative to the config file) or the robot's URDF
//! `<inertial>` elements (`link_masses: true`, the default when the URDF has them);
//! `link_masses: false` counts the payload only.
//!
//! Config block (under `measurements:`):
//! ```yaml
//! - name: elastic
//!   type: elastostatic
//!   joints: [shoulder_lift_joint, elbow_joint]   # default: every revolute joint
//!   gravity: [0, 0, -9.81]                       # m/s^2, base frame
//!   payload: 0                                   # kg, rows without a payload column
//!   series_payload: {p0: 0, p1: 5, "points/p2": 10}
//!   payload_com: [0, 0, 0.05]                    # m, flange frame (default: the TCP)
//!   apply_to: [points]                           # default: every measurement (host key)
//!   link_masses: ../data/panda-link-masses.yaml  # or true / false (URDF inertials)
//!   compliance: 0                                # starting value, rad/(N*m)
//!   lost_motion: 2                               # N*m: add a lost motion per joint (rad)
//! ```
#![warn(missing_docs)]

use kincal_plugin_sdk::extension::{FRAME_STRIDE, frames_len, revolute_joints};
use kincal_plugin_sdk::{
    ExtensionOutput, ExtensionRows, JointType, ModelExtension, ModelExtensionFactory, ModelInfo,
    ParamSpec, PluginError, Unit, config_f64,
};
use nalgebra::{Matrix3, Vector3};

/// The type name.
pub const TYPE_NAME: &str = "elastostatic";

/// Upper bound of a compliance (rad/(N*m)): far above any real joint (1e-6 .. 1e-4).
pub const MAX_COMPLIANCE: f64 = 1e-2;

/// Upper bound of a lost motion (rad): 34 arcmin, far above any real gear (about 1 arcmin).
pub const MAX_LOST_MOTION: f64 = 1e-2;

/// Largest masses file read (bytes).
const MAX_FILE: u64 = 16 << 20;

/// Keys of the block (beyond the host's; `apply_to` is read by the host).
const KEYS: &[&str] = &[
    "apply_to",
    "joints",
    "gravity",
    "payload",
    "series_payload",
    "payload_com",
    "link_masses",
    "compliance",
    "lost_motion",
];

/// A point mass rigidly attached to the moving frame of a chain joint (`parent`; the base
/// carries no joint torque and is dropped).
#[derive(Debug, Clone, PartialEq)]
pub struct PointMass {
    /// Chain joint whose moving frame carries the mass.
    pub parent: usize,
    /// Centre of mass in that frame (m).
    pub com: Vector3<f64>,
    /// Mass (kg).
    pub mass: f64,
}

/// What the torques of a row depend on besides the frames and the payload mass.
#[derive(Debug, Clone, PartialEq)]
pub struct Load {
    /// Gravity vector in the base frame (m/s^2).
    pub gravity: Vector3<f64>,
    /// Payload centre of mass in the flange frame (m; `None`: the current TCP).
    pub payload_com: Option<Vector3<f64>>,
    /// Link masses (empty: payload only).
    pub links: Vec<PointMass>,
}

/// Gravity torques on every joint of one row from its frames (layout of
/// [`kincal_plugin_sdk::extension`]) with a payload of `mass` kg (at `load.payload_com`, else
/// at `tool`, in the flange frame).
pub fn gravity_torques(
    frames: &[f64],
    types: &[JointType],
    mass: f64,
    tool: [f64; 3],
    load: &Load,
) -> Vec<f64> {
    let mut tau = vec![0.0; types.len()];
    gravity_torques_into(frames, types, mass, tool, load, &mut tau);
    tau
}

/// [`gravity_torques`] into `tau` (`types.len()` values, overwritten).
pub fn gravity_torques_into(
    frames: &[f64],
    types: &[JointType],
    mass: f64,
    tool: [f64; 3],
    load: &Load,
    tau: &mut [f64],
) {
    let nj = types.len();
    let v3 = |o: usize| Vector3::new(frames[o], frames[o + 1], frames[o + 2]);
    let m3 = |o: usize| Matrix3::from_column_slice(&frames[o..o + 9]);
    // Backwards over the joints, accumulating the mass `m` and first moment `s = sum m_b c_b`
    // of the bodies downstream of joint k: `tau_k = g . (w_k x (s - m o_k))` (revolute),
    // `g . w_k m` (prismatic) — linear in the number of joints and bodies.
    let (mut m, mut s) = (0.0, Vector3::zeros());
    for k in (0..nj).rev() {
        if k + 1 == nj && mass != 0.0 {
            let fl = nj * FRAME_STRIDE;
            let c = m3(fl) * load.payload_com.unwrap_or(Vector3::from(tool)) + v3(fl + 9);
            m += mass;
            s += c * mass;
        }
        for l in load.links.iter().filter(|l| l.parent == k) {
            let base = k * FRAME_STRIDE;
            let c = m3(base) * l.com + v3(base + 9);
            m += l.mass;
            s += c * l.mass;
        }
        let base = k * FRAME_STRIDE;
        let (w, o) = (v3(base + 12), v3(base + 15));
        tau[k] = match types[k] {
            JointType::Revolute => load.gravity.dot(&w.cross(&(s - o * m))),
            JointType::Prismatic => load.gravity.dot(&w) * m,
        };
    }
}

/// The configured extension.
#[derive(Debug, Clone)]
pub struct Elastostatic {
    joints: Vec<usize>,
    names: Vec<String>,
    types: Vec<JointType>,
    start: f64,
    default_mass: f64,
    series_mass: Vec<(String, f64)>,
    load: Load,
    /// Smoothing torque of the lost-motion term (N*m; `None`: no such term).
    lost_motion: Option<f64>,
}

impl Elastostatic {
    /// The load model (gravity, payload centre of mass, link masses).
    pub fn load_model(&self) -> &Load {
        &self.load
    }
}

impl ModelExtension for Elastostatic {
    fn own_params(&self) -> Vec<ParamSpec> {
        let mut v: Vec<ParamSpec> = self
            .names
            .iter()
            .map(|j| ParamSpec {
                name: format!("{j}.compliance"),
                unit: Unit::RadianPerNewtonMetre,
                nominal: self.start,
                bounds: Some((0.0, MAX_COMPLIANCE)),
            })
            .collect();
        if self.lost_motion.is_some() {
            v.extend(self.names.iter().map(|j| ParamSpec {
                name: format!("{j}.lost_motion"),
                unit: Unit::Radian,
                nominal: 0.0,
                bounds: Some((0.0, MAX_LOST_MOTION)),
            }));
        }
        v
    }

    fn needs_frames(&self) -> bool {
        true
    }

    fn load(
        &self,
        measurement: &str,
        series: &str,
        payload: Option<f64>,
    ) -> Result<f64, PluginError> {
        let full = format!("{measurement}/{series}");
        let mass = payload.unwrap_or_else(|| {
            self.series_mass
                .iter()
                .find(|(l, _)| *l == full || *l == series)
                .map(|m| m.1)
                .unwrap_or(self.default_mass)
        });
        if mass.is_finite() && mass >= 0.0 {
            Ok(mass)
        } else {
            Err(PluginError::Data(format!(
                "payload {mass} kg is not a mass"
            )))
        }
    }

    fn correct(
        &self,
        rows: &ExtensionRows<'_>,
        own: &[f64],
        mut out: ExtensionOutput<'_>,
    ) -> Result<(), PluginError> {
        let (nj, ne) = (rows.n_joints, self.joints.len());
        let np = if self.lost_motion.is_some() {
            2 * ne
        } else {
            ne
        };
        let fl = frames_len(nj);
        if nj != self.types.len() || rows.frames.len() != rows.rows * fl || own.len() != np {
            return Err(PluginError::Other(format!(
                "elastostatic: {} frame values for {} rows of {nj} joints, {} parameters",
                rows.frames.len(),
                rows.rows,
                own.len()
            )));
        }
        let cells = rows.rows * nj;
        if rows.load.len() < rows.rows
            || out.dq.len() != cells
            || out.jac_own.as_ref().is_some_and(|j| j.len() != cells * np)
        {
            return Err(PluginError::Other(format!(
                "elastostatic: loads or output buffers do not fit {} rows of {nj} joints",
                rows.rows
            )));
        }
        let mut tau = vec![0.0; nj];
        for r in 0..rows.rows {
            gravity_torques_into(
                &rows.frames[r * fl..(r + 1) * fl],
                &self.types,
                rows.load[r],
                rows.tool,
                &self.load,
                &mut tau,
            );
            for (e, &j) in self.joints.iter().enumerate() {
                out.dq[r * nj + j] = own[e] * tau[j];
                if let Some(jo) = out.jac_own.as_deref_mut() {
                    jo[(r * nj + j) * np + e] = tau[j];
                }
                if let Some(ts) = self.lost_motion {
                    let t = (tau[j] / ts).tanh();
                    out.dq[r * nj + j] += own[ne + e] * t;
                    if let Some(jo) = out.jac_own.as_deref_mut() {
                        jo[(r * nj + j) * np + ne + e] = t;
                    }
                }
            }
        }
        Ok(())
    }
}

/// Factory of the `elastostatic` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct ElastostaticFactory;

impl ModelExtensionFactory for ElastostaticFactory {
    fn type_name(&self) -> &str {
        TYPE_NAME
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        KEYS
    }

    fn parameters(&self) -> &[&str] {
        &["<joint>.compliance", "<joint>.lost_motion"]
    }

    fn create(
        &self,
        config: &serde_json::Value,
        model: &ModelInfo,
    ) -> Result<Box<dyn ModelExtension>, PluginError> {
        let (names, joints) = revolute_joints(config, model, "compliances")?;
        let start = config_f64(config, "compliance")?.unwrap_or(0.0);
        if !(0.0..=MAX_COMPLIANCE).contains(&start) {
            return Err(PluginError::Config(format!(
                "`compliance` must be in [0, {MAX_COMPLIANCE}] rad/(N*m), got {start}"
            )));
        }
        let gravity = vec3(config, "gravity")?.unwrap_or(Vector3::new(0.0, 0.0, -9.81));
        let payload_com = vec3(config, "payload_com")?;
        let default_mass = config_f64(config, "payload")?.unwrap_or(0.0);
        if default_mass < 0.0 {
            return Err(PluginError::Config(format!(
                "`payload` must be a mass >= 0 kg, got {default_mass}"
            )));
        }
        let mut series_mass = Vec::new();
        match config.get("series_payload") {
            None | Some(serde_json::Value::Null) => {}
            Some(serde_json::Value::Object(m)) => {
                for (s, v) in m {
                    let v = v
                        .as_f64()
                        .filter(|v| v.is_finite() && *v >= 0.0)
                        .ok_or_else(|| {
                            PluginError::Config(format!(
                                "`series_payload.{s}` must be a mass >= 0 kg, got {v}"
                            ))
                        })?;
                    series_mass.push((s.clone(), v));
                }
            }
            Some(v) => {
                return Err(PluginError::Config(format!(
                    "`series_payload` must map series labels to masses (kg), got {v}"
                )));
            }
        }
        let links = link_masses(config, model)?;
        let lost_motion = config_f64(config, "lost_motion")?;
        if let Some(t) = lost_motion.filter(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(PluginError::Config(format!(
                "`lost_motion` must be a smoothing torque > 0 N*m, got {t}"
            )));
        }
        Ok(Box::new(Elastostatic {
            lost_motion,
            joints,
            names,
            types: model.joint_types.clone(),
            start,
            default_mass,
            series_mass,
            load: Load {
                gravity,
                payload_com,
                links,
            },
        }))
    }
}

fn vec3(config: &serde_json::Value, key: &str) -> Result<Option<Vector3<f64>>, PluginError> {
    match config.get(key) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => match three(v) {
            Some(x) => Ok(Some(Vector3::from(x))),
            None => Err(PluginError::Config(format!(
                "`{key}` must be three numbers [x, y, z], got {v}"
            ))),
        },
    }
}

fn three(v: &serde_json::Value) -> Option<[f64; 3]> {
    let a = v.as_array()?;
    let xs: Vec<f64> = a.iter().filter_map(|x| x.as_f64()).collect();
    match xs.as_slice() {
        [x, y, z] if xs.iter().all(|v| v.is_finite()) && a.len() == 3 => Some([*x, *y, *z]),
        _ => None,
    }
}

/// The link masses of a block (its `link_masses` key): from the masses file, the URDF
/// inertials, or none; each as a point mass in its chain joint's moving frame.
pub fn link_masses(
    config: &serde_json::Value,
    model: &ModelInfo,
) -> Result<Vec<PointMass>, PluginError> {
    let from_urdf = || -> Vec<Body> {
        (model.links.iter().enumerate())
            .filter_map(|(i, l)| l.inertial.map(|m| (i, l.parent, m.com, m.mass)))
            .collect()
    };
    let bodies = match config.get("link_masses") {
        None | Some(serde_json::Value::Null) => from_urdf(),
        Some(serde_json::Value::Bool(false)) => Vec::new(),
        Some(serde_json::Value::Bool(true)) => {
            let b = from_urdf();
            if b.is_empty() {
                return Err(PluginError::Config(format!(
                    "`link_masses`: the robot ({}) has no link inertials (URDF `<inertial>` elements) and no masses file is given (`link_masses: FILE`, e.g. links: {{link: {{mass: kg, com: [x, y, z]}}}})",
                    model.robot_file
                )));
            }
            b
        }
        Some(serde_json::Value::String(file)) => masses_file(file, model)?,
        Some(v) => {
            return Err(PluginError::Config(format!(
                "`link_masses` must be true, false or a masses file, got {v}"
            )));
        }
    };
    Ok(bodies
        .into_iter()
        .filter_map(|(i, parent, com, mass)| {
            let parent = parent?;
            let o = &model.links[i].origin;
            let r = Matrix3::from_column_slice(&o[..9]);
            let t = Vector3::new(o[9], o[10], o[11]);
            Some(PointMass {
                parent,
                com: r * Vector3::from(com) + t,
                mass,
            })
        })
        .collect())
}

/// `(link index, parent, com in the link frame, mass)` of a link.
type Body = (usize, Option<usize>, [f64; 3], f64);

/// The [`Body`] of every link of a masses file.
fn masses_file(file: &str, model: &ModelInfo) -> Result<Vec<Body>, PluginError> {
    let path = std::path::Path::new(&model.base_dir).join(file);
    let shown = path.display().to_string();
    let err = |m: String| PluginError::Config(format!("`link_masses`: {shown}: {m}"));
    let meta = std::fs::metadata(&path).map_err(|e| err(e.to_string()))?;
    if !meta.is_file() || meta.len() > MAX_FILE {
        return Err(err("not a regular file of at most 16 MiB".into()));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
    let v: serde_json::Value = serde_yaml::from_str(&text).map_err(|e| err(e.to_string()))?;
    let links = v
        .get("links")
        .and_then(|l| l.as_object())
        .ok_or_else(|| err("`links` (link -> {mass, com}) is missing".into()))?;
    if model.links.is_empty() {
        return Err(err(
            "the robot has no links (a DH robot): link masses need a URDF robot".into(),
        ));
    }
    let mut out = Vec::new();
    for (name, m) in links {
        let i = model
            .links
            .iter()
            .position(|l| &l.name == name)
            .ok_or_else(|| {
                let known: Vec<&str> = model.links.iter().map(|l| l.name.as_str()).collect();
                err(format!(
                    "links.{name}: not a link of the robot (links: {})",
                    known.join(", ")
                ))
            })?;
        let mass = m
            .get("mass")
            .and_then(|x| x.as_f64())
            .filter(|x| x.is_finite() && *x >= 0.0 && *x < 1e5)
            .ok_or_else(|| err(format!("links.{name}.mass: must be a mass in kg")))?;
        let com = m
            .get("com")
            .and_then(three)
            .filter(|c| c.iter().all(|v| v.abs() < 1e3))
            .ok_or_else(|| err(format!("links.{name}.com: must be [x, y, z] in m")))?;
        out.push((i, model.links[i].parent, com, mass));
    }
    Ok(out)
}
