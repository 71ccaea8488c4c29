//! `kincal convert`: robot model files from one format into another, in memory.
//!
//! Numbers are written without float noise ([`crate::dh::tidy_length`]); a DH table
//! computed from a URDF is written in mm/deg, a URDF in m/rad (its only units).

use crate::ur_kinematics::UrKinematics;
use crate::urdf;
use crate::{DhModel, ModelError};
use std::path::Path;

/// Output format of a conversion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// URDF (from a DH table).
    Urdf,
    /// `*.dh.yaml` (from a URDF).
    Dh,
    /// A Universal Robots kinematics file (from a UR URDF), see
    /// [`crate::ur_kinematics`].
    UrKinematics,
}

/// A conversion's result: the file text, notes for the user and facts for `--json`.
#[derive(Debug, Clone)]
pub struct Converted {
    /// The output file's text.
    pub text: String,
    /// Notes (approximations, defaults used).
    pub notes: Vec<String>,
    /// Number of movable joints.
    pub joints: usize,
    /// Length and angle unit of the output.
    pub units: (&'static str, &'static str),
}

/// Rotations of the tip frame below this (rad) are not worth a note.
pub const ROTATION_NOTE_THRESHOLD: f64 = 1e-9;

/// Is `path` a URDF by its name (`.urdf`, `.xml`, or a xacro file)?
pub fn is_urdf_name(path: &Path) -> bool {
    let name = path.to_string_lossy();
    name.ends_with(".urdf") || name.ends_with(".xml") || crate::xacro::is_xacro(path)
}

/// Does `path` hold a UR kinematics file (a top-level `kinematics:` key)?
pub fn is_ur_kinematics_file(path: &Path) -> bool {
    crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES)
        .map(|t| t.lines().any(|l| l.trim_end().starts_with("kinematics:")))
        .unwrap_or(false)
}

/// Convert `input` (a `*.dh.yaml` or a URDF) to `to`.
pub fn convert(
    input: &Path,
    to: Target,
    base: Option<&str>,
    tip: Option<&str>,
) -> Result<Converted, ModelError> {
    let file = input.display().to_string();
    let refuse = |m: &str| ModelError::Parse {
        file: file.clone(),
        message: m.into(),
    };
    match (is_urdf_name(input), to) {
        (false, Target::Urdf) if is_ur_kinematics_file(input) => {
            let k = UrKinematics::load(input)?;
            Ok(Converted {
                text: k.to_urdf("ur"),
                notes: vec![format!(
                    "a URDF of the kinematics only (base_link_inertia -> tool0, limits +-2pi, elbow +-pi, default effort/velocity {} N*m, {} rad/s); for meshes and real limits give the file to the ROS 2 ur_description",
                    urdf::DEFAULT_EFFORT_REVOLUTE,
                    urdf::DEFAULT_VELOCITY_REVOLUTE
                )],
                joints: 6,
                units: ("m", "rad"),
            })
        }
        (false, Target::Urdf) => {
            let dh = DhModel::load(input)?;
            Ok(dh_to_urdf(&dh))
        }
        (true, Target::UrKinematics) => {
            let src = urdf::load_urdf(input, base, tip)?;
            Ok(Converted {
                text: UrKinematics::from_urdf(&src)?.to_yaml(),
                notes: Vec::new(),
                joints: 6,
                units: ("m", "rad"),
            })
        }
        (false, Target::UrKinematics) => Err(refuse(
            "a UR kinematics file is written from a UR URDF (its joint origins); convert the DH table to URDF first only if it is a UR description",
        )),
        (true, Target::Dh) => {
            let src = urdf::load_urdf(input, base, tip)?;
            urdf_to_dh(&src)
        }
        (false, Target::Dh) => Err(refuse("already a DH table")),
        (true, Target::Urdf) => Err(refuse("already a URDF")),
    }
}

/// A DH table as URDF text, with the table's effort/velocity or the documented defaults.
pub fn dh_to_urdf(dh: &DhModel) -> Converted {
    let limits: Vec<_> = dh.rows.iter().map(|r| (r.effort, r.velocity)).collect();
    let (text, defaulted) = urdf::chain_to_urdf_opts(&dh.to_chain(), &dh.name, &limits, true);
    let mut notes = Vec::new();
    if !defaulted.is_empty() {
        notes.push(format!(
            "no effort/velocity in the DH table for {}: wrote kincal's defaults (revolute {} N*m, {} rad/s; prismatic {} N, {} m/s); give `effort`/`velocity` per joint to set them",
            defaulted.join(", "),
            urdf::DEFAULT_EFFORT_REVOLUTE,
            urdf::DEFAULT_VELOCITY_REVOLUTE,
            urdf::DEFAULT_EFFORT_PRISMATIC,
            urdf::DEFAULT_VELOCITY_PRISMATIC
        ));
    }
    Converted {
        text,
        notes,
        joints: dh.rows.len(),
        units: ("m", "rad"),
    }
}

/// A URDF chain as a DH table in mm/deg (the tip point becomes the `tool`).
pub fn urdf_to_dh(src: &urdf::UrdfSource) -> Result<Converted, ModelError> {
    let (mut dh, flange, mut notes) = crate::dh_from_chain::dh_of_chain(&src.chain)?;
    // The flange rotation is not part of a DH table; its translation becomes the tool.
    let t = flange.translation.vector;
    if flange.rotation.angle() > ROTATION_NOTE_THRESHOLD {
        notes.push(format!(
            "the tip frame is rotated by {:.3e} rad from DH frame n; the DH table keeps the tip point (as `tool`), not its orientation",
            flange.rotation.angle()
        ));
    }
    if t.norm() > 0.0 || dh.tool.is_some() {
        let tool = dh
            .tool
            .map(|tc| flange * nalgebra::Point3::from(tc))
            .map(|p| p.coords)
            .unwrap_or(t);
        // Float noise of the DH construction is not a tool.
        dh.tool = (tool.norm() > 1e-12).then_some(tool);
    }
    dh.units = crate::dh::Units::parse(Some("mm"), Some("deg")).map_err(|m| ModelError::Parse {
        file: src.file.clone(),
        message: m.to_string(),
    })?;
    Ok(Converted {
        text: dh.to_yaml_tidy(),
        notes,
        joints: dh.rows.len(),
        units: ("mm", "deg"),
    })
}
