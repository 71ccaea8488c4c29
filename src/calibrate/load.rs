//! Stage *model*: the robot model from the config ([`load_robot`]).

use crate::config::Config;
use crate::kinematics::{ErrorModel, KinematicModel};
use crate::model::{DhModel, urdf::UrdfSource};
use crate::run::{RobotSource, RunError};
use std::path::{Path, PathBuf};

pub(super) fn yaml_to_json(v: &serde_yaml::Value) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

/// The SI factor of a measurement block's `angle_unit` (`angle`) or `length_unit` (`key`).
pub(super) fn unit_scale(
    cfg: &Config,
    name: Option<&str>,
    key: &str,
    angle: bool,
) -> Result<f64, RunError> {
    match (name, angle) {
        (None, _) => Ok(1.0),
        (Some("rad"), true) => Ok(1.0),
        (Some("deg"), true) => Ok(std::f64::consts::PI / 180.0),
        (Some("m"), false) => Ok(1.0),
        (Some("mm"), false) => Ok(1e-3),
        (Some("cm"), false) => Ok(1e-2),
        (Some(other), true) => Err(cfg
            .invalid(format!(
                "{key}: unknown angle unit `{other}` (use rad or deg)"
            ))
            .into()),
        (Some(other), false) => Err(cfg
            .invalid(format!(
                "{key}: unknown length unit `{other}` (use m, cm or mm)"
            ))
            .into()),
    }
}

/// Load the robot of a config and build the kinematic model.
pub fn load_robot(cfg: &Config) -> Result<(RobotSource, KinematicModel), RunError> {
    let robot = with_default_bag(cfg);
    let (src, model) =
        build_robot(&robot, cfg.raw.model.as_deref(), |p| cfg.resolve(p)).map_err(|e| match e {
            RunError::Other(m) => cfg.invalid(m).into(),
            other => other,
        })?;
    if zero_length(&model.nominal_chain) {
        let file = (robot.dh.as_ref().or(robot.urdf.as_ref()))
            .map(|p| format!(" (`{}`)", cfg.resolve(p).display()))
            .unwrap_or_default();
        return Err(cfg
            .invalid(format!(
                "robot{file}: every link length is zero (a zero-length chain: all {} joints turn about one point, the tool cannot move away from it): nothing to calibrate; check the table's lengths and units",
                model.nominal_chain.dof()
            ))
            .into());
    }
    Ok((src, model))
}

/// A chain of revolute joints whose joint origins and tip offset have no translation
/// (every link length zero): its tool point never leaves one sphere about the base.
pub fn zero_length(chain: &crate::model::Chain) -> bool {
    let tiny = |v: &nalgebra::Vector3<f64>| v.norm() < 1e-9;
    chain
        .joints
        .iter()
        .all(|j| j.kind == crate::model::JointKind::Revolute && tiny(&j.origin.translation.vector))
        && tiny(&chain.tip.translation.vector)
}

/// Load a robot (`dh` or `urdf`, paths through `resolve`) and build the error model named
/// by `model` (`dh`, default for DH input, or `full`, default for URDF input). Shared by runs
/// and by the simulator; config-level mistakes come back as [`RunError::Other`].
pub fn build_robot(
    robot: &crate::config::RobotConfig,
    model: Option<&str>,
    resolve: impl Fn(&Path) -> PathBuf,
) -> Result<(RobotSource, KinematicModel), RunError> {
    let model_kind = match model {
        // `auto` is resolved by `crate::select` before a run is prepared; a run prepared
        // directly from an `auto` config builds the fallback default (as without `model:`)
        None | Some("auto") => None,
        Some("dh") => Some(ErrorModel::Dh),
        Some("full") => Some(ErrorModel::Full),
        Some(other) => {
            return Err(RunError::Other(format!(
                "model: unknown error model `{other}` (use dh, full or auto)"
            )));
        }
    };
    if let Some(topic) = robot
        .from_bag
        .as_deref()
        .filter(|_| robot.ur_kinematics.is_none())
    {
        let src = urdf_from_bag(robot, topic, &resolve)?;
        let model = match model_kind.unwrap_or(ErrorModel::Full) {
            ErrorModel::Full => KinematicModel::full(&src.chain),
            ErrorModel::Dh => KinematicModel::dh_of_chain(&src.chain)?,
        };
        return Ok((RobotSource::Urdf(Box::new(src)), model));
    }
    if let Some(k) = &robot.ur_kinematics {
        let src = load_ur_kinematics_robot(robot, k, &resolve)?;
        let model = match model_kind.unwrap_or(ErrorModel::Full) {
            ErrorModel::Full => KinematicModel::full(&src.chain),
            ErrorModel::Dh => KinematicModel::dh_of_chain(&src.chain)?,
        };
        return Ok((RobotSource::Urdf(Box::new(src)), model));
    }
    match (&robot.dh, &robot.urdf) {
        (Some(dh), None) => {
            let m = DhModel::load(&resolve(dh))?;
            let model = match model_kind.unwrap_or(ErrorModel::Dh) {
                ErrorModel::Dh => KinematicModel::from_dh(&m),
                ErrorModel::Full => KinematicModel::full(&m.to_chain()),
            };
            Ok((RobotSource::Dh(m), model))
        }
        (None, Some(urdf)) => {
            let src = crate::model::urdf::load_urdf_args(
                &resolve(urdf),
                robot.base.as_deref(),
                robot.tip.as_deref(),
                &robot
                    .xacro_arg_list()
                    .map_err(|e| RunError::Other(e.to_string()))?,
            )?;
            let model = match model_kind.unwrap_or(ErrorModel::Full) {
                ErrorModel::Full => KinematicModel::full(&src.chain),
                ErrorModel::Dh => KinematicModel::dh_of_chain(&src.chain)?,
            };
            Ok((RobotSource::Urdf(Box::new(src)), model))
        }
        _ => Err(RunError::Other(
            "robot: needs exactly one of `dh` or `urdf`".into(),
        )),
    }
}

/// `robot: {from_bag: TOPIC}` without `bag:`: the first measurement `file:` that is a
/// recording (`.mcap`, `.db3`, bag directory).
pub(super) fn with_default_bag(cfg: &Config) -> crate::config::RobotConfig {
    let mut robot = cfg.raw.robot.clone();
    if robot.from_bag.is_some() && robot.bag.is_none() {
        robot.bag = cfg
            .raw
            .measurements
            .iter()
            .filter_map(|m| m.get("file").and_then(|f| f.as_str()))
            .map(|f| cfg.resolve(Path::new(f)))
            .find(|p| crate::data::bag::is_recording(p));
    }
    robot
}

/// The URDF of `robot: {from_bag: TOPIC}`: the first message on `TOPIC` of the recording
/// `robot.bag`, parsed like a URDF file (errors name `<recording>:<topic>`).
pub(super) fn urdf_from_bag(
    robot: &crate::config::RobotConfig,
    topic: &str,
    resolve: &impl Fn(&Path) -> PathBuf,
) -> Result<UrdfSource, RunError> {
    let bag = robot.bag.as_ref().ok_or_else(|| {
        RunError::Other(format!(
            "robot.from_bag: no recording to take `{topic}` from: give `bag: <file>` in `robot:`, \
             or a measurement whose `file:` is an .mcap, a .db3 or a rosbag2 directory"
        ))
    })?;
    let path = resolve(bag);
    let name = path.display().to_string();
    let files =
        crate::data::bag::recording_files(&path).map_err(|e| RunError::Other(e.to_string()))?;
    let text = crate::data::mcap::read_first_string(&name, &files, topic).map_err(|e| {
        RunError::Other(format!(
            "robot.from_bag: {e} (record the URDF with the joints, e.g. `ros2 bag record \
             /joint_states {topic}`, or give `robot: {{urdf: <file>}}`)"
        ))
    })?;
    Ok(crate::model::urdf::parse_urdf(
        &text,
        &format!("{name}:{topic}"),
        robot.base.as_deref(),
        robot.tip.as_deref(),
    )?)
}

/// `robot: {ur_kinematics: FILE}` (the UR chain of the file) or `{urdf: U, ur_kinematics:
/// FILE}` (the file applied to the URDF's joint origins).
pub(super) fn load_ur_kinematics_robot(
    robot: &crate::config::RobotConfig,
    file: &Path,
    resolve: &impl Fn(&Path) -> PathBuf,
) -> Result<UrdfSource, RunError> {
    use crate::model::ur_kinematics::UrKinematics;
    if robot.dh.is_some() {
        return Err(RunError::Other(
            "robot: `ur_kinematics` goes with `urdf` (or alone), not with `dh`".into(),
        ));
    }
    let path = resolve(file);
    let k = UrKinematics::load(&path)?;
    match &robot.urdf {
        Some(u) => {
            let src = crate::model::urdf::load_urdf_args(
                &resolve(u),
                robot.base.as_deref(),
                robot.tip.as_deref(),
                &robot
                    .xacro_arg_list()
                    .map_err(|e| RunError::Other(e.to_string()))?,
            )?;
            Ok(k.apply(&src)?)
        }
        None if robot.from_bag.is_some() => {
            let topic = robot.from_bag.as_deref().unwrap_or_default();
            Ok(k.apply(&urdf_from_bag(robot, topic, resolve)?)?)
        }
        None => {
            if robot.base.is_some() || robot.tip.is_some() {
                return Err(RunError::Other(
                    "robot: `base`/`tip` need a `urdf`; the chain of a UR kinematics file alone is base_link_inertia -> tool0".into(),
                ));
            }
            Ok(k.to_urdf_source(&path.display().to_string())?)
        }
    }
}

/// Why `output.ur_kinematics: true` cannot be honoured.
#[derive(Debug, thiserror::Error)]
pub enum UrOutputError {
    /// The robot is a UR URDF, but its calibrated chain is not a UR description.
    #[error("output.ur_kinematics: {0}")]
    Model(#[from] crate::model::ModelError),
    /// The robot is a DH table (named).
    #[error(
        "output.ur_kinematics: {0}: a DH table; ur_kinematics.yaml is written for a UR URDF robot (`robot: {{urdf: ...}}` or `{{ur_kinematics: ...}}`)"
    )]
    DhRobot(String),
}

/// The `ur_kinematics.yaml` of a run's calibrated `chain` (a new hash), by `want`: `Some(true)`
/// requires it (an error if the robot is not a UR description or its tip changed),
/// `Some(false)` never, `None` whenever the robot is a UR URDF whose tip frame is unchanged.
pub fn ur_kinematics_output(
    robot: &RobotSource,
    chain: &crate::model::Chain,
    want: Option<bool>,
) -> Result<Option<String>, UrOutputError> {
    if want == Some(false) {
        return Ok(None);
    }
    let result = match robot {
        RobotSource::Urdf(src) => crate::model::ur_kinematics::UrKinematics::from_chain(src, chain)
            .map_err(UrOutputError::Model),
        RobotSource::Dh(dh) => Err(UrOutputError::DhRobot(dh.name.clone())),
    };
    match (result, want) {
        (Ok(k), _) => Ok(Some(k.to_yaml())),
        (Err(e), Some(true)) => Err(e),
        (Err(_), _) => Ok(None),
    }
}
