//! The second plugin kind: a *model extension*, a non-geometric correction of the robot model.
//!
//! An extension corrects the joint values the kinematics sees: the links of a robot whose
//! encoders read `q` really are at `q + dq(q, load, p_ext)`, with `p_ext` the extension's own
//! parameters (joint compliances, harmonic amplitudes...). The host evaluates every
//! measurement's rows at `q + sum_e dq_e` and presents the extension parameters to every
//! measurement as extra kinematic Jacobian columns `(d pose / d q) (d dq / d p_ext)`, so no
//! measurement needs to know about extensions.
//!
//! What an extension sees of a row ([`ExtensionRows`]):
//! - the encoder reading `q` (model joint order, SI);
//! - the row's *load* (payload in kg, from [`ModelExtension::load`]);
//! - if it asks for them ([`ModelExtension::needs_frames`]), the *joint frames* of the row at
//!   the current kinematic parameters (the host recomputes them as the geometry changes):
//!   per joint [`FRAME_STRIDE`] values `[R (9, column-major), t (3), w (3), o (3)]` — the
//!   world pose of the joint's moving (child link) frame, the joint axis and a point on it —
//!   then the flange frame `[R (9), t (3)]` (the tool frame without the TCP offset).
//!
//! Jacobians: `d dq / d p_ext` (required when asked), `d dq / d q` (optional: declare it with
//! [`ModelExtension::has_jac_q`]; used to solve `q + dq(q) = q_target` for commands). The
//! dependence of `dq` on the kinematic parameters through the frames is second order and is not
//! differentiated: the solver's iterations are a fixed point in it (every evaluation uses the
//! frames of the current geometry).
//!
//! Identifiability and gauge: the extension parameters are analysed by the host like every
//! other parameter (a column without effect on any residual, or a combination of other
//! columns, is reported with the reason); an extension is blind to every freedom of the base
//! (its parameters only move joints), so it never narrows the run's gauge.

use crate::{ParamSpec, PluginError};

/// Values per joint in the frames of a row: `[R (9, column-major), t (3), w (3), o (3)]`.
pub const FRAME_STRIDE: usize = 18;
/// Values of the flange frame at the end of a row's frames: `[R (9), t (3)]`.
pub const FLANGE_STRIDE: usize = 12;

/// Length of the frames of one row of a robot with `n_joints` joints.
pub const fn frames_len(n_joints: usize) -> usize {
    FRAME_STRIDE * n_joints + FLANGE_STRIDE
}

/// Kind of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointType {
    /// Rotation about the axis (q in rad).
    Revolute,
    /// Translation along the axis (q in m).
    Prismatic,
}

/// Mass and centre of mass of a link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass (kg).
    pub mass: f64,
    /// Centre of mass in the link's own frame (m).
    pub com: [f64; 3],
}

/// A rigid body of the robot (a URDF link).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkBody {
    /// Link name.
    pub name: String,
    /// Chain joint whose moving frame carries the link (`None`: the base).
    pub parent: Option<usize>,
    /// The link's frame in that moving frame: `[R (9, column-major), t (3)]`.
    pub origin: [f64; 12],
    /// Its `<inertial>`, if the robot file has one.
    pub inertial: Option<Inertial>,
}

/// What an extension knows of the robot when it is created.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelInfo {
    /// Joint names in model order.
    pub joint_names: Vec<String>,
    /// Joint kinds in model order.
    pub joint_types: Vec<JointType>,
    /// Links of the robot (empty for DH robots).
    pub links: Vec<LinkBody>,
    /// The robot file (for messages).
    pub robot_file: String,
    /// Directory against which relative paths in the config block are resolved.
    pub base_dir: String,
}

/// Rows of one measurement as an extension sees them.
#[derive(Debug, Clone, Copy)]
pub struct ExtensionRows<'a> {
    /// Number of rows.
    pub rows: usize,
    /// Joints per row.
    pub n_joints: usize,
    /// Encoder readings, `rows x n_joints`.
    pub q: &'a [f64],
    /// Load of each row (kg).
    pub load: &'a [f64],
    /// Frames, `rows x frames_len(n_joints)`, or empty if the extension does not need them.
    pub frames: &'a [f64],
    /// The current TCP in the flange frame (m).
    pub tool: [f64; 3],
}

/// Where an extension writes its correction (buffers arrive zeroed).
pub struct ExtensionOutput<'a> {
    /// Joint corrections, `rows x n_joints`.
    pub dq: &'a mut [f64],
    /// `d dq / d p_ext`: `rows x n_joints x n_own` (`[(r * n_joints + j) * n_own + k]`).
    pub jac_own: Option<&'a mut [f64]>,
    /// `d dq / d q`: `rows x n_joints x n_joints` (`[(r * n_joints + j) * n_joints + i]`).
    pub jac_q: Option<&'a mut [f64]>,
}

/// A configured model extension.
pub trait ModelExtension: Send + Sync {
    /// Parameters of the extension (named `<block name>.<name>` by the host).
    fn own_params(&self) -> Vec<ParamSpec>;

    /// Whether [`ExtensionRows::frames`] is needed (it costs a kinematic pass per row).
    fn needs_frames(&self) -> bool {
        false
    }

    /// Whether [`ExtensionOutput::jac_q`] is filled.
    fn has_jac_q(&self) -> bool {
        false
    }

    /// The load of a row of measurement `measurement` in series `series` whose table has
    /// `payload` (kg, the `payload` column) or not; default: the column, else 0.
    fn load(
        &self,
        _measurement: &str,
        _series: &str,
        payload: Option<f64>,
    ) -> Result<f64, PluginError> {
        Ok(payload.unwrap_or(0.0))
    }

    /// The joint corrections (and Jacobians where asked) of the rows at own parameters `own`.
    fn correct(
        &self,
        rows: &ExtensionRows<'_>,
        own: &[f64],
        out: ExtensionOutput<'_>,
    ) -> Result<(), PluginError>;
}

/// Creates extensions of one type from their config block and the robot.
pub trait ModelExtensionFactory: Send + Sync {
    /// Type name used in configs (`type: elastostatic`).
    fn type_name(&self) -> &str;
    /// Version of the plugin.
    fn version(&self) -> &str;
    /// Config keys the extension accepts beyond the host's (`name`, `type`, `apply_to`).
    fn config_keys(&self) -> &[&str];
    /// Parameter name patterns, for listings (e.g. `<joint>.compliance`).
    fn parameters(&self) -> &[&str] {
        &[]
    }
    /// Build an extension from its config block (a JSON object) and the robot.
    fn create(
        &self,
        config: &serde_json::Value,
        model: &ModelInfo,
    ) -> Result<Box<dyn ModelExtension>, PluginError>;
}

/// A list of names from a config block (`None` if absent), with an error naming the key.
pub fn config_names(
    config: &serde_json::Value,
    key: &str,
) -> Result<Option<Vec<String>>, PluginError> {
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

/// The revolute joints an extension applies to: config key `joints` (names), by default every
/// revolute joint of the model; an empty list or a prismatic joint is an error (`what` names
/// what the extension models, e.g. "compliances"). Returns the names and their indices.
pub fn revolute_joints(
    config: &serde_json::Value,
    model: &ModelInfo,
    what: &str,
) -> Result<(Vec<String>, Vec<usize>), PluginError> {
    let names = match config_names(config, "joints")? {
        Some(n) => n,
        None => (model.joint_names.iter().zip(&model.joint_types))
            .filter(|(_, t)| **t == JointType::Revolute)
            .map(|(n, _)| n.clone())
            .collect(),
    };
    if names.is_empty() {
        return Err(PluginError::Config("`joints` is empty".into()));
    }
    let idx = joint_indices(model, "joints", &names)?;
    for (n, &j) in names.iter().zip(&idx) {
        if model.joint_types[j] != JointType::Revolute {
            return Err(PluginError::Config(format!(
                "`joints`: `{n}` is prismatic; {what} are modelled for revolute joints"
            )));
        }
    }
    Ok((names, idx))
}

/// The joint indices of `names` in `model` (an error names the key and lists the joints).
pub fn joint_indices(
    model: &ModelInfo,
    key: &str,
    names: &[String],
) -> Result<Vec<usize>, PluginError> {
    names
        .iter()
        .map(|n| {
            model
                .joint_names
                .iter()
                .position(|m| m == n)
                .ok_or_else(|| {
                    PluginError::Config(format!(
                        "`{key}`: `{n}` is not a joint of the model (joints: {})",
                        model.joint_names.join(", ")
                    ))
                })
        })
        .collect()
}
