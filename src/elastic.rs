//! `elastostatic`: joint compliance under gravity load (a host-side built-in measurement).
//!
//! Model: the joint angle the links really take is `q_eff = q + C * tau(q)`, with `q` the
//! encoder reading, `C = diag(c_j)` the joint compliances (rad/(N*m), the parameters
//! `<name>.<joint>.compliance`, bounded `>= 0`) and `tau(q)` the gravity torque on each joint.
//!
//! Why a host hook: the compliance changes the *kinematics* of every other measurement (the
//! pose a probe-point or tracker row sees), not a residual of its own. So the measurement
//! itself has no residuals and only declares the parameters; the host
//! ([`crate::problem::Problem::deflection`]) evaluates the other measurements' poses at
//! `q_eff` and presents `d pose / d c_j = (d pose / d q_j)(q_eff) * tau_j` to them as extra
//! kinematic Jacobian columns. Measurements (built-in or dynamic) need no change, and the
//! chain rule is exact.
//!
//! Torques: `tau = J_q(q)^T (m g)`, with `J_q` the Jacobian of the payload's centre of mass
//! with respect to the joints, `m` the payload of the row (a `payload` column in kg, else
//! `series_payload` of the row's series, else `payload`), `g` the gravity vector in the base
//! frame (default `[0, 0, -9.81]`), plus, when the robot is a URDF with `<inertial>` elements,
//! the links' own weight (`link_masses: true`, the default for such robots). Torques are
//! computed once, at the starting parameters of the run (the geometry changes the torques
//! only to second order), which keeps the model a pure function with an exact Jacobian.
//!
//! Config block:
//! ```yaml
//! - name: elastic
//!   type: elastostatic
//!   joints: [shoulder_lift_joint, elbow_joint]   # default: every revolute joint
//!   gravity: [0, 0, -9.81]                       # m/s^2, base frame
//!   payload: 0                                   # kg, rows without a payload column
//!   series_payload: {p0: 0, p1: 5, "points/p2": 10}
//!   payload_com: [0, 0, 0.05]                    # m, flange frame (default: the TCP start)
//!   apply_to: [points]                           # default: every other measurement
//!   link_masses: true                            # URDF inertials (default: if present)
//!   compliance: 0                                # starting value, rad/(N*m)
//! ```

use crate::kinematics::{KinematicModel, Prepared};
use crate::model::JointKind;
use crate::problem::{PoseBuffers, Problem};
use kincal_plugin_sdk::{
    Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses, Table, Unit,
    config_f64,
};
use nalgebra::{Isometry3, Point3, Vector3};

/// The measurement type name.
pub const TYPE_NAME: &str = "elastostatic";

/// Upper bound of a compliance (rad/(N*m)): far above any real joint (1e-6 .. 1e-4).
pub const MAX_COMPLIANCE: f64 = 1e-2;

/// Keys of the block (beyond the host's).
const KEYS: &[&str] = &[
    "joints",
    "gravity",
    "payload",
    "series_payload",
    "payload_com",
    "apply_to",
    "link_masses",
    "compliance",
];

/// The parameters-only measurement: no residuals, one compliance per joint.
#[derive(Debug, Clone)]
pub struct Elastostatic {
    joints: Vec<String>,
    start: f64,
}

impl Measurement for Elastostatic {
    fn gauge(&self) -> Gauge {
        // no residuals: blind to everything, so it never narrows the run's gauge
        Gauge::SIMILARITY
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        self.joints
            .iter()
            .map(|j| ParamSpec {
                name: format!("{j}.compliance"),
                unit: Unit::RadianPerNewtonMetre,
                nominal: self.start,
                bounds: Some((0.0, MAX_COMPLIANCE)),
            })
            .collect()
    }

    fn residual_count(&self) -> usize {
        0
    }

    fn evaluate(&self, _: &Poses<'_>, _: &[f64], _: Output<'_>) -> Result<(), PluginError> {
        Ok(())
    }
}

/// Factory of the `elastostatic` type. The host fills `joints` (default: every revolute
/// joint) before `create`, since the factory does not know the model.
#[derive(Debug, Default, Clone, Copy)]
pub struct ElastostaticFactory;

impl MeasurementFactory for ElastostaticFactory {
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
        &["<joint>.compliance"]
    }

    fn create(
        &self,
        config: &serde_json::Value,
        _table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let joints = string_list(config, "joints")?
            .ok_or_else(|| PluginError::Config("`joints` must list the compliant joints".into()))?;
        if joints.is_empty() {
            return Err(PluginError::Config("`joints` is empty".into()));
        }
        let start = config_f64(config, "compliance")?.unwrap_or(0.0);
        if !(0.0..=MAX_COMPLIANCE).contains(&start) {
            return Err(PluginError::Config(format!(
                "`compliance` must be in [0, {MAX_COMPLIANCE}] rad/(N*m), got {start}"
            )));
        }
        Ok(Box::new(Elastostatic { joints, start }))
    }
}

fn string_list(config: &serde_json::Value, key: &str) -> Result<Option<Vec<String>>, PluginError> {
    match config.get(key) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(serde_json::Value::Array(a)) => a
            .iter()
            .map(|v| {
                v.as_str().map(str::to_string).ok_or_else(|| {
                    PluginError::Config(format!("`{key}` must be a list of names, got {v}"))
                })
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Some),
        Some(v) => Err(PluginError::Config(format!(
            "`{key}` must be a list of names, got {v}"
        ))),
    }
}

fn vec3(config: &serde_json::Value, key: &str) -> Result<Option<Vector3<f64>>, String> {
    match config.get(key) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => {
            let xs: Vec<f64> = v
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default();
            match xs.as_slice() {
                [x, y, z] if xs.iter().all(|v| v.is_finite()) => Ok(Some(Vector3::new(*x, *y, *z))),
                _ => Err(format!("`{key}` must be three numbers [x, y, z], got {v}")),
            }
        }
    }
}

/// The default `joints` of a block: every revolute joint of the model (inserted by the host
/// into blocks without `joints`).
pub fn with_default_joints(block: &mut serde_json::Value, model: &KinematicModel) {
    if let Some(obj) = block.as_object_mut()
        && !obj.contains_key("joints")
    {
        let names: Vec<serde_json::Value> = model
            .joint_names
            .iter()
            .zip(&model.joint_kinds)
            .filter(|(_, k)| **k == JointKind::Revolute)
            .map(|(n, _)| serde_json::Value::String(n.clone()))
            .collect();
        obj.insert("joints".into(), serde_json::Value::Array(names));
    }
}

/// A point mass rigidly attached downstream of some joints, for link weights: its position in
/// the frame of `parent` (a chain joint's moving frame; `None`: the base, which carries no
/// joint torque).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkMass {
    /// Chain joint whose moving frame carries the mass.
    pub parent: Option<usize>,
    /// Centre of mass in that frame (m).
    pub com: Vector3<f64>,
    /// Mass (kg).
    pub mass: f64,
}

/// What the torques of a row depend on besides `q`.
#[derive(Debug, Clone)]
pub struct Load {
    /// Gravity vector in the base frame (m/s^2).
    pub gravity: Vector3<f64>,
    /// Payload centre of mass in the flange frame (m).
    pub payload_com: Vector3<f64>,
    /// Link masses (empty: payload only).
    pub links: Vec<LinkMass>,
    /// The nominal chain (for link frames).
    pub chain: Option<crate::model::chain::Chain>,
}

/// Gravity torques `tau_j = J_q(q)^T (m g)` on every joint at `q`, for a payload of `mass` kg at
/// `load.payload_com` (flange frame) and the link masses of `load`, with the kinematic model at
/// parameters `p`.
pub fn gravity_torques(
    model: &KinematicModel,
    p: &[f64],
    q: &[f64],
    mass: f64,
    load: &Load,
) -> Vec<f64> {
    let nj = model.dof();
    let mut tau = vec![0.0; nj];
    if mass != 0.0 {
        let mut pp = p.to_vec();
        for c in 0..3 {
            pp[model.tool_params[c]] = load.payload_com[c];
        }
        let prep = model.prepare(&pp);
        let mut dqp = vec![0.0; 3 * nj];
        let mut dqr = vec![0.0; 3 * nj];
        prep.pose_jacobian(q, &mut [], &mut [], &mut dqp, &mut dqr);
        let f = load.gravity * mass;
        for (j, t) in tau.iter_mut().enumerate() {
            *t += (0..3).map(|c| f[c] * dqp[c * nj + j]).sum::<f64>();
        }
    }
    if let (Some(chain), false) = (&load.chain, load.links.is_empty()) {
        add_link_torques(chain, q, &load.links, &load.gravity, &mut tau);
    }
    tau
}

/// Torques of link masses on the joints upstream of them, on the nominal chain.
fn add_link_torques(
    chain: &crate::model::chain::Chain,
    q: &[f64],
    links: &[LinkMass],
    g: &Vector3<f64>,
    tau: &mut [f64],
) {
    // joint frames (before the motion) and moving frames (after it)
    let mut t = Isometry3::identity();
    let mut axes = Vec::with_capacity(chain.joints.len());
    let mut moving = Vec::with_capacity(chain.joints.len());
    for (j, &qj) in chain.joints.iter().zip(q) {
        t *= j.origin;
        axes.push((t.rotation * j.axis, t.translation.vector, j.kind));
        t *= crate::model::chain::joint_motion(j.kind, &j.axis, qj);
        moving.push(t);
    }
    for l in links {
        let Some(parent) = l.parent else { continue };
        let c = (moving[parent] * Point3::from(l.com)).coords;
        let f = g * l.mass;
        for (k, (w, o, kind)) in axes.iter().enumerate().take(parent + 1) {
            let lever = match kind {
                JointKind::Revolute => w.cross(&(c - o)),
                JointKind::Prismatic => *w,
            };
            tau[k] += f.dot(&lever);
        }
    }
}

/// Link masses of a URDF from its `<inertial>` elements, attached to the chain's joints
/// (links hanging off the chain through fixed or non-chain joints count as rigidly attached
/// at their zero position). Empty if the URDF has no inertials.
pub fn urdf_link_masses(src: &crate::model::urdf::UrdfSource) -> Result<Vec<LinkMass>, String> {
    let robot = urdf_rs::read_from_string(&src.text).map_err(|e| format!("{}: {e}", src.file))?;
    let iso = |p: &urdf_rs::Pose| {
        crate::model::chain::iso_from_xyz_rpy(
            [p.xyz[0], p.xyz[1], p.xyz[2]],
            [p.rpy[0], p.rpy[1], p.rpy[2]],
        )
    };
    let chain_index = |name: &str| src.movable.iter().position(|m| m.name == name);
    // Walk from the chain's base link: every link gets (parent chain joint, transform from
    // that joint's moving frame). A chain joint's moving frame is its child link's frame.
    let mut out = Vec::new();
    let mut stack: Vec<(String, Option<usize>, Isometry3<f64>)> =
        vec![(src.chain.base_link.clone(), None, Isometry3::identity())];
    let mut seen = std::collections::HashSet::new();
    while let Some((link, parent, tf)) = stack.pop() {
        if !seen.insert(link.clone()) {
            continue;
        }
        if let Some(l) = robot.links.iter().find(|l| l.name == link) {
            let m = l.inertial.mass.value;
            if m > 0.0 {
                let com = tf * Point3::from(iso(&l.inertial.origin).translation.vector);
                out.push(LinkMass {
                    parent,
                    com: com.coords,
                    mass: m,
                });
            }
        }
        for j in robot.joints.iter().filter(|j| j.parent.link == link) {
            let child = j.child.link.clone();
            match chain_index(&j.name) {
                Some(k) => stack.push((child, Some(k), Isometry3::identity())),
                None => stack.push((child, parent, tf * iso(&j.origin))),
            }
        }
    }
    Ok(out)
}

/// The elastostatic hook of a problem: which joints deflect, and the precomputed torques of
/// every row of every measurement it applies to.
#[derive(Debug, Clone)]
pub struct Deflection {
    /// Index of the first compliance parameter in the problem's parameters (they are
    /// contiguous, in the order of `joints`).
    pub own_start: usize,
    /// Joint index (model order) of each compliance parameter.
    pub joints: Vec<usize>,
    /// Per measurement instance (`None`: not deflected), per row, per compliance parameter:
    /// the torque (N*m).
    pub tau: Vec<Option<Vec<Vec<f64>>>>,
}

impl Deflection {
    /// Number of compliance parameters.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Whether measurement `k` is deflected.
    pub fn applies(&self, k: usize) -> bool {
        self.tau.get(k).is_some_and(|t| t.is_some())
    }

    /// Effective joint vectors `q + C tau` of measurement `k` at full parameters `x`.
    pub fn effective_q(&self, k: usize, q: &[Vec<f64>], x: &[f64]) -> Vec<Vec<f64>> {
        let Some(Some(tau)) = self.tau.get(k) else {
            return q.to_vec();
        };
        let c = &x[self.own_start..self.own_start + self.len()];
        q.iter()
            .zip(tau)
            .map(|(q, t)| {
                let mut qe = q.clone();
                for (i, &j) in self.joints.iter().enumerate() {
                    qe[j] += c[i] * t[i];
                }
                qe
            })
            .collect()
    }

    /// Poses of measurement `k` at `q_eff`, with `n_kin + len()` Jacobian columns when `jac`
    /// (the kinematic ones, then `d / d c_i = (d / d q_j)(q_eff) * tau_i`). Returns the
    /// Jacobian width.
    pub fn fill(
        &self,
        k: usize,
        prep: &Prepared,
        q: &[Vec<f64>],
        x: &[f64],
        jac: bool,
        buf: &mut PoseBuffers,
    ) -> usize {
        let qe = self.effective_q(k, q, x);
        let (nk, nj, ne) = (prep.n_params, prep.n_joints, self.len());
        if !jac {
            buf.fill(prep, &qe, false);
            return nk;
        }
        let Some(Some(tau)) = self.tau.get(k) else {
            buf.fill(prep, &qe, true);
            return nk;
        };
        let w = nk + ne;
        let n = qe.len();
        buf.position.resize(n, [0.0; 3]);
        buf.rotation.resize(n, [0.0; 9]);
        buf.dpos.clear();
        buf.dpos.resize(n * 3 * w, 0.0);
        buf.drot.clear();
        buf.drot.resize(n * 3 * w, 0.0);
        let (mut dp, mut dr) = (vec![0.0; 3 * nk], vec![0.0; 3 * nk]);
        let (mut dqp, mut dqr) = (vec![0.0; 3 * nj], vec![0.0; 3 * nj]);
        for (r, qr) in qe.iter().enumerate() {
            let pose = prep.pose_jacobian(qr, &mut dp, &mut dr, &mut dqp, &mut dqr);
            buf.position[r] = pose.position.into();
            buf.rotation[r].copy_from_slice(pose.rotation.as_slice());
            for c in 0..3 {
                let row = (r * 3 + c) * w;
                buf.dpos[row..row + nk].copy_from_slice(&dp[c * nk..(c + 1) * nk]);
                buf.drot[row..row + nk].copy_from_slice(&dr[c * nk..(c + 1) * nk]);
                for (e, &j) in self.joints.iter().enumerate() {
                    buf.dpos[row + nk + e] = dqp[c * nj + j] * tau[r][e];
                    buf.drot[row + nk + e] = dqr[c * nj + j] * tau[r][e];
                }
            }
        }
        w
    }
}

/// What the hook needs from each measurement of the run (same order as the instances).
pub struct MeasurementData<'a> {
    /// Its config block.
    pub block: &'a serde_json::Value,
    /// Its data table (series labels, `payload` column).
    pub table: &'a Table,
}

/// Attach the elastostatic hook to a problem whose instances include an `elastostatic`
/// measurement (nothing to do otherwise). Torques are computed at the problem's current
/// parameter values; `urdf` (the robot's source, if a URDF) provides the link masses.
pub fn attach(
    problem: &mut Problem,
    data: &[MeasurementData<'_>],
    urdf: Option<&crate::model::urdf::UrdfSource>,
) -> Result<(), String> {
    let elastic: Vec<usize> = (0..problem.instances.len())
        .filter(|&k| problem.instances[k].type_name == TYPE_NAME)
        .collect();
    let Some(&ek) = elastic.first() else {
        return Ok(());
    };
    if elastic.len() > 1 {
        return Err("measurements: only one `elastostatic` block per run".into());
    }
    let inst = &problem.instances[ek];
    let key = |k: &str| format!("measurements[{ek}].{k}");
    let block = data[ek].block;
    let model = &problem.model;
    let names = string_list(block, "joints")
        .map_err(|e| format!("{}: {e}", key("joints")))?
        .unwrap_or_default();
    let mut joints = Vec::new();
    for n in &names {
        let j = model
            .joint_names
            .iter()
            .position(|m| m == n)
            .ok_or_else(|| {
                format!(
                    "{}: `{n}` is not a joint of the model (joints: {})",
                    key("joints"),
                    model.joint_names.join(", ")
                )
            })?;
        if model.joint_kinds[j] != JointKind::Revolute {
            return Err(format!(
                "{}: `{n}` is prismatic; compliances are modelled for revolute joints",
                key("joints")
            ));
        }
        joints.push(j);
    }
    let x = problem.params.values();
    let nk = problem.n_kin();
    let tp = model.tool_params;
    let gravity = vec3(block, "gravity")
        .map_err(|e| format!("{}: {e}", key("gravity")))?
        .unwrap_or(Vector3::new(0.0, 0.0, -9.81));
    let payload_com = vec3(block, "payload_com")
        .map_err(|e| format!("{}: {e}", key("payload_com")))?
        .unwrap_or(Vector3::new(x[tp[0]], x[tp[1]], x[tp[2]]));
    let default_mass = config_f64(block, "payload")
        .map_err(|e| format!("{}: {e}", key("payload")))?
        .unwrap_or(0.0);
    let mut series_mass: Vec<(String, f64)> = Vec::new();
    match block.get("series_payload") {
        None | Some(serde_json::Value::Null) => {}
        Some(serde_json::Value::Object(m)) => {
            for (s, v) in m {
                let v = v.as_f64().filter(|v| v.is_finite()).ok_or_else(|| {
                    format!("{}.{s}: must be a mass in kg", key("series_payload"))
                })?;
                series_mass.push((s.clone(), v));
            }
        }
        Some(v) => {
            return Err(format!(
                "{}: must map series labels to masses (kg), got {v}",
                key("series_payload")
            ));
        }
    }
    let links = match urdf {
        Some(src) => urdf_link_masses(src)?,
        None => Vec::new(),
    };
    let use_links = match block.get("link_masses") {
        None | Some(serde_json::Value::Null) => !links.is_empty(),
        Some(serde_json::Value::Bool(b)) => *b,
        Some(v) => {
            return Err(format!(
                "{}: must be true or false, got {v}",
                key("link_masses")
            ));
        }
    };
    if use_links && links.is_empty() {
        return Err(format!(
            "{}: the robot has no link inertials (only URDF `<inertial>` elements give them)",
            key("link_masses")
        ));
    }
    let apply: Option<Vec<String>> =
        string_list(block, "apply_to").map_err(|e| format!("{}: {e}", key("apply_to")))?;
    if let Some(a) = &apply {
        for n in a {
            if !problem
                .instances
                .iter()
                .any(|i| &i.name == n && i.type_name != TYPE_NAME)
            {
                return Err(format!("{}: no measurement named `{n}`", key("apply_to")));
            }
        }
    }
    let load = Load {
        gravity,
        payload_com,
        links: if use_links {
            links.to_vec()
        } else {
            Vec::new()
        },
        chain: use_links.then(|| model.nominal_chain.clone()),
    };
    let own_start = inst.own_start;
    let mut tau = Vec::with_capacity(problem.instances.len());
    for (k, inst) in problem.instances.iter().enumerate() {
        let applies = k != ek
            && apply
                .as_ref()
                .is_none_or(|a| a.iter().any(|n| n == &inst.name));
        if !applies {
            tau.push(None);
            continue;
        }
        let table = data[k].table;
        let col = table.columns.get("payload");
        let mut rows = Vec::with_capacity(inst.q.len());
        for (r, q) in inst.q.iter().enumerate() {
            let mass = match col {
                Some(c) => c[r],
                None => {
                    let s = table.series.get(r).map(String::as_str).unwrap_or("");
                    let full = format!("{}/{s}", inst.name);
                    series_mass
                        .iter()
                        .find(|(l, _)| *l == full || *l == s)
                        .map(|m| m.1)
                        .unwrap_or(default_mass)
                }
            };
            if !(mass.is_finite() && mass >= 0.0) {
                return Err(format!(
                    "measurement `{}` row {}: payload {mass} kg is not a mass",
                    inst.name,
                    table
                        .origin
                        .get(r)
                        .cloned()
                        .unwrap_or_else(|| r.to_string())
                ));
            }
            let t = gravity_torques(model, &x[..nk], q, mass, &load);
            rows.push(joints.iter().map(|&j| t[j]).collect());
        }
        tau.push(Some(rows));
    }
    problem.deflection = Some(Deflection {
        own_start,
        joints,
        tau,
    });
    Ok(())
}
