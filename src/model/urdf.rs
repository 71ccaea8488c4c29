//! URDF robot models: loading the serial chain between a base and a tip link
//! ([`load_urdf`], [`parse_urdf`]), writing a calibrated URDF that keeps the user's file byte
//! for byte except for the calibrated numbers ([`patch_urdf`]), and generating a URDF for a
//! chain that has none, e.g. one from a DH table ([`chain_to_urdf`]).
//!
//! The semantic parse goes through `urdf-rs`; `roxmltree` is used on the same text to check
//! each element (so that errors name the file, the element and its line) and to find the
//! byte positions of the numbers [`patch_urdf`] rewrites.

use super::ModelError;
use super::chain::{Chain, Joint, JointKind};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use roxmltree::{Document, Node};
use std::collections::{HashMap, HashSet};
use std::ops::Range;
use std::path::Path;

/// Where a movable joint of the chain comes from in the URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSource {
    /// Name of the URDF joint.
    pub name: String,
    /// Product of the origins of the fixed joints between the previous movable joint (or the
    /// base link) and this joint (identity if there are none).
    pub pre_fixed: Isometry3<f64>,
    /// This joint's own `<origin>` (identity if the element is missing).
    pub own_origin: Isometry3<f64>,
}

/// A serial chain loaded from a URDF, with what is needed to write it back.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfSource {
    /// File name (used in error messages).
    pub file: String,
    /// The full URDF text as read.
    pub text: String,
    /// `<robot name>`.
    pub robot_name: String,
    /// The chain between the base and the tip link (`tool` is `None`).
    pub chain: Chain,
    /// One per chain joint, same order: `chain.joints[k].origin == pre_fixed * own_origin`.
    pub movable: Vec<JointSource>,
    /// Names of the fixed joints after the last movable joint, in order, up to the tip link
    /// (their product is `chain.tip`).
    pub tip_fixed: Vec<String>,
}

/// Differences below this (m, rad) are treated as "unchanged" by [`patch_urdf`]: well above
/// the rounding noise of recomputed origins (< 1e-15), well below any physical change.
const UNCHANGED: f64 = 1e-14;

/// Load the serial chain of a URDF file between the `base` and `tip` links.
///
/// Defaults: the root link, and the only leaf link below the base (an error lists the
/// candidates if there are several). See [`parse_urdf`].
///
/// A xacro file (`*.xacro`) is expanded first by the `xacro` command ([`crate::xacro`]).
pub fn load_urdf(
    path: &Path,
    base: Option<&str>,
    tip: Option<&str>,
) -> Result<UrdfSource, ModelError> {
    load_urdf_args(path, base, tip, &[])
}

/// [`load_urdf`] with xacro arguments (`name:=value`) for a xacro file; for a plain URDF they
/// are an error.
pub fn load_urdf_args(
    path: &Path,
    base: Option<&str>,
    tip: Option<&str>,
    xacro_args: &[(String, String)],
) -> Result<UrdfSource, ModelError> {
    let file = path.display().to_string();
    if crate::xacro::is_xacro(path) {
        if !path.is_file() {
            return Err(ModelError::Io {
                file,
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            });
        }
        let text = crate::xacro::expand(path, xacro_args)?;
        return parse_urdf(&text, &format!("{file} (expanded by xacro)"), base, tip);
    }
    if !xacro_args.is_empty() {
        return Err(ModelError::Parse {
            file,
            message: "xacro arguments are given, but this is not a `.xacro` file".into(),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
        file: file.clone(),
        source,
    })?;
    parse_urdf(&text, &file, base, tip)
}

/// Parse URDF text (`file` names it in errors) and extract the serial chain between the
/// `base` and `tip` links.
///
/// Joint types revolute, continuous (no limits), prismatic and fixed are supported; any axis
/// (normalised; a missing `<axis>` is (1, 0, 0)), any origin (a missing `<origin>` is the
/// identity). Consecutive fixed joints are folded into the next movable joint's origin, or
/// into `chain.tip` after the last one. `<limit lower upper>` of revolute and prismatic joints
/// become the joint limits (an attribute that is absent gives no limit). Every error names
/// the file and the joint or link (with its line).
pub fn parse_urdf(
    text: &str,
    file: &str,
    base: Option<&str>,
    tip: Option<&str>,
) -> Result<UrdfSource, ModelError> {
    let doc = parse_doc(text, file)?;
    let x = XmlRobot::read(&doc, file)?;
    let invalid = |element: String, message: String| ModelError::Invalid {
        file: file.to_string(),
        element,
        message,
    };

    // The semantic parse through urdf-rs (after the checks above, so that most problems are
    // already reported with the element's name and line).
    let robot = std::panic::catch_unwind(|| urdf_rs::read_from_string(text))
        .map_err(|_| ModelError::Parse {
            file: file.into(),
            message: "the URDF parser (urdf-rs) failed on this file".into(),
        })?
        .map_err(|e| ModelError::Parse {
            file: file.into(),
            message: format!("invalid URDF: {e}"),
        })?;
    let rjoints: HashMap<&str, &urdf_rs::Joint> =
        robot.joints.iter().map(|j| (j.name.as_str(), j)).collect();

    let tree = Tree::of(&x, file)?;
    let base = tree.base(base)?;
    let tip = tree.tip(&base, tip)?;
    let path = tree.path(&base, &tip)?;

    let mut joints = Vec::new();
    let mut movable = Vec::new();
    let mut tip_fixed = Vec::new();
    let mut pending = Isometry3::identity();
    for &ji in &path {
        let xj = &x.joints[ji];
        let Some(rj) = rjoints.get(xj.name.as_str()) else {
            return Err(invalid(
                xj.elem(),
                "not found by the URDF parser (urdf-rs)".into(),
            ));
        };
        let (origin, joint) = movable_joint(file, xj, rj)?;
        let Some(joint) = joint else {
            pending *= origin;
            tip_fixed.push(xj.name.clone());
            continue;
        };
        movable.push(JointSource {
            name: xj.name.clone(),
            pre_fixed: pending,
            own_origin: origin,
        });
        joints.push(Joint {
            origin: pending * origin,
            ..joint
        });
        pending = Isometry3::identity();
        tip_fixed.clear();
    }
    if joints.is_empty() {
        return Err(invalid(
            x.link_elem(&tip),
            format!("there is no movable joint between base link '{base}' and tip link '{tip}'"),
        ));
    }
    let chain = Chain {
        name: x.robot_name.clone(),
        base_link: base,
        tip_link: tip,
        joints,
        tip: pending,
        tool: None,
    };
    Ok(UrdfSource {
        file: file.to_string(),
        text: text.to_string(),
        robot_name: x.robot_name.clone(),
        chain,
        movable,
        tip_fixed,
    })
}

/// The tree structure of a URDF: the joint whose child each link is, and the children of each
/// link; it finds the base, the tip and the path between them.
struct Tree<'t, 'a, 'i> {
    x: &'t XmlRobot<'a, 'i>,
    file: &'t str,
    parent_joint: HashMap<&'t str, usize>,
    child_joints: HashMap<&'t str, Vec<usize>>,
}

impl<'t, 'a, 'i> Tree<'t, 'a, 'i> {
    /// The tree of `x` (an error if a link is the child of two joints).
    fn of(x: &'t XmlRobot<'a, 'i>, file: &'t str) -> Result<Self, ModelError> {
        let mut parent_joint: HashMap<&str, usize> = HashMap::new();
        let mut child_joints: HashMap<&str, Vec<usize>> = HashMap::new();
        for (i, j) in x.joints.iter().enumerate() {
            if let Some(&other) = parent_joint.get(j.child.as_str()) {
                return Err(ModelError::Invalid {
                    file: file.to_string(),
                    element: x.link_elem(&j.child),
                    message: format!(
                        "is the child of two joints ('{}' and '{}'): the URDF is not a tree",
                        x.joints[other].name, j.name
                    ),
                });
            }
            parent_joint.insert(j.child.as_str(), i);
            child_joints.entry(j.parent.as_str()).or_default().push(i);
        }
        Ok(Tree {
            x,
            file,
            parent_joint,
            child_joints,
        })
    }

    fn invalid(&self, element: String, message: String) -> ModelError {
        ModelError::Invalid {
            file: self.file.to_string(),
            element,
            message,
        }
    }

    /// The base link: the one asked for, else the only root.
    fn base(&self, base: Option<&str>) -> Result<String, ModelError> {
        let (x, parent_joint) = (self.x, &self.parent_joint);
        let invalid = |element, message| self.invalid(element, message);
        Ok(match base {
            Some(b) => {
                if !x.link_line.contains_key(b) {
                    return Err(invalid(
                        format!("link '{b}'"),
                        format!("unknown base link; links are: {}", x.link_list()),
                    ));
                }
                b.to_string()
            }
            None => {
                let roots: Vec<&str> = x
                    .links
                    .iter()
                    .map(|s| s.as_str())
                    .filter(|l| !parent_joint.contains_key(l))
                    .collect();
                match roots.as_slice() {
                    [r] => r.to_string(),
                    [] => {
                        return Err(invalid(
                            x.robot_elem(),
                            "has no root link (the joints form a cycle)".into(),
                        ));
                    }
                    _ => {
                        return Err(invalid(
                            x.robot_elem(),
                            format!(
                                "has several root links ({}): the URDF is not a tree; choose the base link",
                                crate::input::short_list(&roots, 30)
                            ),
                        ));
                    }
                }
            }
        })
    }

    /// The tip link: the one asked for, else the only leaf below the base.
    fn tip(&self, base: &str, tip: Option<&str>) -> Result<String, ModelError> {
        let (x, child_joints) = (self.x, &self.child_joints);
        let invalid = |element, message| self.invalid(element, message);
        Ok(match tip {
            Some(t) => {
                if !x.link_line.contains_key(t) {
                    return Err(invalid(
                        format!("link '{t}'"),
                        format!("unknown tip link; links are: {}", x.link_list()),
                    ));
                }
                t.to_string()
            }
            None => {
                // Leaves of the subtree below the base, in document order.
                let mut seen = HashSet::new();
                let mut stack = vec![base];
                let mut below = HashSet::new();
                while let Some(l) = stack.pop() {
                    if !seen.insert(l) {
                        continue;
                    }
                    below.insert(l);
                    for &ji in child_joints.get(l).map(|v| v.as_slice()).unwrap_or(&[]) {
                        stack.push(x.joints[ji].child.as_str());
                    }
                }
                let leaves: Vec<&str> = x
                    .links
                    .iter()
                    .map(|s| s.as_str())
                    .filter(|l| {
                        below.contains(l) && child_joints.get(l).is_none_or(|v| v.is_empty())
                    })
                    .collect();
                match leaves.as_slice() {
                    [l] => l.to_string(),
                    [] => {
                        return Err(invalid(
                            format!("link '{base}'"),
                            "has no leaf link below it".into(),
                        ));
                    }
                    _ => {
                        return Err(invalid(
                            x.robot_elem(),
                            format!(
                                "several leaf links below base link '{base}' could be the tip: {}; choose the tip link",
                                crate::input::short_list(&leaves, 30)
                            ),
                        ));
                    }
                }
            }
        })
    }

    /// The joints from the base to the tip, in order (an error on a cycle of joints or when
    /// the tip is not below the base).
    fn path(&self, base: &str, tip: &str) -> Result<Vec<usize>, ModelError> {
        let (x, parent_joint) = (self.x, &self.parent_joint);
        let invalid = |element, message| self.invalid(element, message);
        // A base link that lies on a cycle of joints (a joint leads back to it): the chain
        // walked up from the tip would stop at the base and hide the cycle.
        {
            let mut link = base;
            let mut seen = HashSet::new();
            while let Some(&ji) = parent_joint.get(link) {
                if !seen.insert(link) {
                    break;
                }
                link = x.joints[ji].parent.as_str();
                if link == base {
                    return Err(invalid(
                        x.link_elem(base),
                        format!(
                            "base link '{base}' lies on a cycle of joints (joint '{}' leads back to it): the URDF is not a tree",
                            x.joints[parent_joint[base]].name
                        ),
                    ));
                }
            }
        }
        // Walk up from the tip to the base.
        let mut path = Vec::new();
        let mut link = tip;
        let mut visited = HashSet::new();
        while link != base {
            if !visited.insert(link) {
                return Err(invalid(
                    x.link_elem(link),
                    "lies on a cycle of joints".into(),
                ));
            }
            match parent_joint.get(link) {
                Some(&ji) => {
                    path.push(ji);
                    link = x.joints[ji].parent.as_str();
                }
                None => {
                    return Err(invalid(
                        x.link_elem(tip),
                        format!(
                            "tip link '{tip}' is not reachable from base link '{base}': going up from the tip ends at root link '{link}'"
                        ),
                    ));
                }
            }
        }
        path.reverse();
        Ok(path)
    }
}

/// The own origin of joint `xj` of the chain (as urdf-rs read it: `rj`) and, for a movable
/// joint, the joint with that origin (`None` for a fixed joint). Errors name the joint.
fn movable_joint(
    file: &str,
    xj: &XmlJoint,
    rj: &urdf_rs::Joint,
) -> Result<(Isometry3<f64>, Option<Joint>), ModelError> {
    let elem = xj.elem();
    let invalid = |element: String, message: String| ModelError::Invalid {
        file: file.to_string(),
        element,
        message,
    };
    let origin = pose_iso(&rj.origin);
    if !iso_finite(&origin) {
        return Err(invalid(
            elem,
            "<origin> has values that are not finite numbers".into(),
        ));
    }
    let kind = match rj.joint_type {
        urdf_rs::JointType::Fixed => return Ok((origin, None)),
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => JointKind::Revolute,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        _ => {
            return Err(invalid(
                elem,
                format!(
                    "joint type `{}` is not supported in a serial chain (use revolute, continuous, prismatic or fixed)",
                    xj.kind
                ),
            ));
        }
    };
    if xj.mimic {
        return Err(invalid(
            elem,
            "mimic joints are not supported in the calibrated chain".into(),
        ));
    }
    let axis = Vector3::from(rj.axis.xyz.0);
    let norm = axis.norm();
    if !norm.is_finite() {
        return Err(invalid(
            elem,
            "<axis> has values that are not finite numbers".into(),
        ));
    }
    if norm < 1e-12 {
        return Err(invalid(elem, "<axis xyz> is the zero vector".into()));
    }
    let (lower, upper) = match rj.joint_type {
        urdf_rs::JointType::Continuous => (None, None),
        _ => (
            xj.has_lower.then_some(rj.limit.lower),
            xj.has_upper.then_some(rj.limit.upper),
        ),
    };
    for (key, v) in [("lower", lower), ("upper", upper)] {
        if let Some(v) = v.filter(|v| !v.is_finite()) {
            return Err(invalid(
                elem,
                format!("<limit {key}> value {v} is not a finite number"),
            ));
        }
    }
    if let (Some(l), Some(u)) = (lower, upper)
        && l > u
    {
        return Err(invalid(
            elem,
            format!("<limit> lower ({l}) is greater than upper ({u})"),
        ));
    }
    Ok((
        origin,
        Some(Joint {
            name: xj.name.clone(),
            kind,
            axis: axis / norm,
            origin,
            lower,
            upper,
        }),
    ))
}

/// The user's URDF with the calibrated numbers written in, and nothing else changed.
///
/// `calibrated` has the joints of `src.chain` (same names, same order) with new origins and
/// possibly a new `tip`. For movable joint `k` the new own origin is
/// `pre_fixed_k⁻¹ * calibrated.joints[k].origin`; the `xyz` and `rpy` attribute values of
/// its `<origin>` are rewritten (an `<origin>` element is inserted if the joint had none;
/// values that did not change by more than 1e-14 m or rad are left as written). If the tip transform
/// changed, the origin of the first fixed joint after the last movable joint is rewritten so
/// that the tip pose is reproduced; if there is no such joint this is an error (the change
/// cannot be represented without adding a joint). With `add_tcp = Some(p)`, a fixed joint
/// `<tip>_tcp_joint` from the tip link to a new link `<tip>_tcp` at `p` is inserted before
/// `</robot>` (or, if the file already has exactly that joint, its `xyz` is rewritten).
///
/// Numbers are written as the shortest decimal that round-trips the f64.
pub fn patch_urdf(
    src: &UrdfSource,
    calibrated: &Chain,
    add_tcp: Option<Vector3<f64>>,
) -> Result<String, ModelError> {
    let file = src.file.as_str();
    let invalid = |element: String, message: String| ModelError::Invalid {
        file: file.to_string(),
        element,
        message,
    };
    let text = src.text.as_str();
    let doc = parse_doc(text, file)?;
    let x = XmlRobot::read(&doc, file)?;

    if calibrated.joints.len() != src.movable.len() {
        return Err(invalid(
            "calibrated chain".into(),
            format!(
                "has {} joints, the URDF chain has {}",
                calibrated.joints.len(),
                src.movable.len()
            ),
        ));
    }
    for (j, m) in calibrated.joints.iter().zip(&src.movable) {
        if j.name != m.name {
            return Err(invalid(
                format!("joint '{}'", m.name),
                format!("the calibrated chain has joint '{}' in its place", j.name),
            ));
        }
        if !iso_finite(&j.origin) {
            return Err(invalid(
                format!("joint '{}'", m.name),
                "the calibrated origin is not finite".into(),
            ));
        }
    }
    if !iso_finite(&calibrated.tip) {
        return Err(invalid(
            format!("link '{}'", src.chain.tip_link),
            "the calibrated tip transform is not finite".into(),
        ));
    }

    let mut edits: Vec<Edit> = Vec::new();
    for (j, m) in calibrated.joints.iter().zip(&src.movable) {
        let xj = x.joint(&m.name).ok_or_else(|| {
            invalid(
                format!("joint '{}'", m.name),
                "not found in the URDF text".into(),
            )
        })?;
        let new_own = m.pre_fixed.inverse() * j.origin;
        origin_edits(&x, xj, &m.own_origin, &new_own, &mut edits)?;
    }

    if changed(&src.chain.tip, &calibrated.tip) {
        let Some(first) = src.tip_fixed.first() else {
            let last = src.movable.last().map(|m| m.name.as_str()).unwrap_or("");
            return Err(invalid(
                format!("link '{}'", src.chain.tip_link),
                format!(
                    "the calibrated flange (tip) transform differs from the nominal one, but there is no fixed joint \
                     after the last movable joint '{last}' to hold it: the change cannot be represented in this URDF"
                ),
            ));
        };
        let xj = x.joint(first).ok_or_else(|| {
            invalid(
                format!("joint '{first}'"),
                "not found in the URDF text".into(),
            )
        })?;
        let mut rest = Isometry3::identity();
        for name in &src.tip_fixed[1..] {
            let r = x.joint(name).ok_or_else(|| {
                invalid(
                    format!("joint '{name}'"),
                    "not found in the URDF text".into(),
                )
            })?;
            rest *= r.origin;
        }
        let new_first = calibrated.tip * rest.inverse();
        origin_edits(&x, xj, &xj.origin, &new_first, &mut edits)?;
    }

    if let Some(p) = add_tcp {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(invalid("tcp".into(), "the TCP is not finite".into()));
        }
        let tip = src.chain.tip_link.as_str();
        let jname = format!("{tip}_tcp_joint");
        let lname = format!("{tip}_tcp");
        if let Some(xj) = x.joint(&jname) {
            if xj.parent != tip || xj.child != lname || xj.kind != "fixed" {
                return Err(invalid(
                    xj.elem(),
                    format!(
                        "exists but is not a fixed joint from link '{tip}' to link '{lname}'; cannot add the TCP"
                    ),
                ));
            }
            let new = Isometry3::from_parts(Translation3::from(p), xj.origin.rotation);
            origin_edits(&x, xj, &xj.origin, &new, &mut edits)?;
        } else {
            if x.link_line.contains_key(lname.as_str()) {
                return Err(invalid(
                    x.link_elem(&lname),
                    "already exists; cannot add the TCP link".into(),
                ));
            }
            edits.push(tcp_insert(text, &x, tip, &jname, &lname, &p)?);
        }
    }
    apply_edits(text, edits).map_err(|m| invalid("URDF text".into(), m.to_string()))
}

/// `text` (a URDF) with a fixed joint `joint` from link `parent` to a new link `child` at
/// `origin` (the child frame in the parent frame), inserted before `</robot>` in the file's
/// indentation: a measurement's own frame exported (a camera's `<name>_optical_frame`). Refused
/// with the element named when `parent` is not a link of the file or `joint` / `child` exist.
pub fn add_fixed_link(
    text: &str,
    file: &str,
    parent: &str,
    joint: &str,
    child: &str,
    origin: &Isometry3<f64>,
) -> Result<String, ModelError> {
    let doc = parse_doc(text, file)?;
    let x = XmlRobot::read(&doc, file)?;
    let invalid = |element: String, message: &str| ModelError::Invalid {
        file: file.to_string(),
        element,
        message: message.into(),
    };
    if !iso_finite(origin) {
        return Err(invalid(
            format!("link '{child}'"),
            "its origin is not finite",
        ));
    }
    if !x.link_line.contains_key(parent) {
        return Err(invalid(
            format!("link '{parent}'"),
            "not found; cannot attach a frame to it",
        ));
    }
    if x.link_line.contains_key(child) {
        return Err(invalid(
            x.link_elem(child),
            "already exists; cannot add the frame",
        ));
    }
    if let Some(j) = x.joint(joint) {
        return Err(invalid(j.elem(), "already exists; cannot add the frame"));
    }
    let mut e = tcp_insert(text, &x, parent, joint, child, &Vector3::zeros())?;
    let [r, p, y] = rpy_of(&origin.rotation);
    e.text = e.text.replace(
        "<origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>",
        &format!(
            "<origin xyz=\"{}\" rpy=\"{} {} {}\"/>",
            vec3_text(&origin.translation.vector),
            num(r),
            num(p),
            num(y)
        ),
    );
    apply_edits(text, vec![e]).map_err(|m| invalid("URDF text".into(), &m.to_string()))
}

/// A URDF generated for a chain (e.g. one from a DH table): links `base_link`, `link_1` ..
/// `link_n`, one revolute/prismatic joint per chain joint with the chain's joint names
/// (`continuous` for a revolute joint without limits; effort and velocity are placeholders),
/// then a fixed joint `flange_joint` to a link `flange` if the chain's `tip` is not the
/// identity, then a fixed joint `tcp_joint` to a link `tcp` at `chain.tool` if there is one.
///
/// [`parse_urdf`] of the result gives the chain's FK (to rounding, 1e-15).
pub fn chain_to_urdf(chain: &Chain, robot_name: &str) -> String {
    chain_to_urdf_opts(chain, robot_name, &[], false).0
}

/// The link of the tip frame in the URDF [`chain_to_urdf`] writes for `chain`: `flange` when
/// the chain's tip is not the identity, else the last joint's link (`link_<n>`).
pub fn generated_tip_link(chain: &Chain) -> String {
    if changed(&Isometry3::identity(), &chain.tip) {
        "flange".into()
    } else {
        match chain.joints.len() {
            0 => "base_link".into(),
            n => format!("link_{n}"),
        }
    }
}

/// Effort (N·m) written for a revolute joint whose limits carry none (UR10e-class arm).
pub const DEFAULT_EFFORT_REVOLUTE: f64 = 150.0;
/// Velocity (rad/s) written for a revolute joint whose limits carry none.
pub const DEFAULT_VELOCITY_REVOLUTE: f64 = 3.0;
/// Effort (N) written for a prismatic joint whose limits carry none.
pub const DEFAULT_EFFORT_PRISMATIC: f64 = 1000.0;
/// Velocity (m/s) written for a prismatic joint whose limits carry none.
pub const DEFAULT_VELOCITY_PRISMATIC: f64 = 0.5;

/// [`chain_to_urdf`] with per-joint `(effort, velocity)` (index = joint; `None` or missing =
/// the documented defaults `DEFAULT_*`) and `tidy` numbers (float noise removed, see
/// [`crate::dh::tidy_length`]). Returns the text and the names of the joints that got a
/// default effort or velocity.
pub fn chain_to_urdf_opts(
    chain: &Chain,
    robot_name: &str,
    limits: &[(Option<f64>, Option<f64>)],
    tidy: bool,
) -> (String, Vec<String>) {
    let len = |v: f64| {
        if tidy {
            num(crate::dh::tidy_length(v, 1.0))
        } else {
            num(v)
        }
    };
    let ang = |v: f64| {
        if tidy {
            num(crate::dh::tidy_angle(v, 1.0))
        } else {
            num(v)
        }
    };
    let v3 = |v: &Vector3<f64>| format!("{} {} {}", len(v.x), len(v.y), len(v.z));
    let origin = |iso: &Isometry3<f64>| {
        let [a, b, c] = rpy_of(&iso.rotation);
        format!(
            "<origin xyz=\"{}\" rpy=\"{} {} {}\"/>",
            v3(&iso.translation.vector),
            ang(a),
            ang(b),
            ang(c)
        )
    };
    let mut defaulted = Vec::new();
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\"?>\n");
    out.push_str(&format!(
        "<!-- Generated by kincal from the kinematic chain of '{}'. Only the kinematics are measured; \
         effort/velocity limits not given in the source are kincal's defaults (revolute {} N*m, {} rad/s; \
         prismatic {} N, {} m/s). -->\n",
        // `--` may not appear in an XML comment: break every run of dashes
        xml_escape(&chain.name).replace('-', "- "),
        DEFAULT_EFFORT_REVOLUTE,
        DEFAULT_VELOCITY_REVOLUTE,
        DEFAULT_EFFORT_PRISMATIC,
        DEFAULT_VELOCITY_PRISMATIC
    ));
    out.push_str(&format!("<robot name=\"{}\">\n", xml_escape(robot_name)));
    out.push_str("  <link name=\"base_link\"/>\n");
    let mut prev = "base_link".to_string();
    for (k, j) in chain.joints.iter().enumerate() {
        let link = format!("link_{}", k + 1);
        let (kind, limit) = match j.kind {
            JointKind::Revolute if j.lower.is_none() && j.upper.is_none() => ("continuous", false),
            JointKind::Revolute => ("revolute", true),
            JointKind::Prismatic => ("prismatic", true),
        };
        out.push_str(&format!(
            "  <joint name=\"{}\" type=\"{kind}\">\n",
            xml_escape(&j.name)
        ));
        out.push_str(&format!(
            "    <parent link=\"{prev}\"/>\n    <child link=\"{link}\"/>\n"
        ));
        out.push_str(&format!("    {}\n", origin(&j.origin)));
        out.push_str(&format!("    <axis xyz=\"{}\"/>\n", vec3_text(&j.axis)));
        if limit {
            let (de, dv) = match j.kind {
                JointKind::Revolute => (DEFAULT_EFFORT_REVOLUTE, DEFAULT_VELOCITY_REVOLUTE),
                JointKind::Prismatic => (DEFAULT_EFFORT_PRISMATIC, DEFAULT_VELOCITY_PRISMATIC),
            };
            let (e, v) = limits.get(k).copied().unwrap_or((None, None));
            if e.is_none() || v.is_none() {
                defaulted.push(j.name.clone());
            }
            let lim = |v: f64| match j.kind {
                JointKind::Revolute => ang(v),
                JointKind::Prismatic => len(v),
            };
            let mut l = String::from("    <limit");
            if let Some(v) = j.lower {
                l.push_str(&format!(" lower=\"{}\"", lim(v)));
            }
            if let Some(v) = j.upper {
                l.push_str(&format!(" upper=\"{}\"", lim(v)));
            }
            l.push_str(&format!(
                " effort=\"{}\" velocity=\"{}\"/>\n",
                num(e.unwrap_or(de)),
                num(v.unwrap_or(dv))
            ));
            out.push_str(&l);
        }
        out.push_str("  </joint>\n");
        out.push_str(&format!("  <link name=\"{link}\"/>\n"));
        prev = link;
    }
    if changed(&Isometry3::identity(), &chain.tip) {
        out.push_str("  <joint name=\"flange_joint\" type=\"fixed\">\n");
        out.push_str(&format!(
            "    <parent link=\"{prev}\"/>\n    <child link=\"flange\"/>\n"
        ));
        out.push_str(&format!("    {}\n", origin(&chain.tip)));
        out.push_str("  </joint>\n  <link name=\"flange\"/>\n");
        prev = "flange".into();
    }
    if let Some(t) = chain.tool {
        out.push_str("  <joint name=\"tcp_joint\" type=\"fixed\">\n");
        out.push_str(&format!(
            "    <parent link=\"{prev}\"/>\n    <child link=\"tcp\"/>\n"
        ));
        out.push_str(&format!("    <origin xyz=\"{}\" rpy=\"0 0 0\"/>\n", v3(&t)));
        out.push_str("  </joint>\n  <link name=\"tcp\"/>\n");
    }
    out.push_str("</robot>\n");
    (out, defaulted)
}

/// URDF `rpy` (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation, accurate everywhere including
/// near pitch = ±90° (the reconstruction error stays at rounding level).
pub fn rpy_of(rot: &UnitQuaternion<f64>) -> [f64; 3] {
    let m: Matrix3<f64> = rot.to_rotation_matrix().into_inner();
    let c = m[(0, 0)].hypot(m[(1, 0)]);
    let pitch = (-m[(2, 0)]).atan2(c);
    let yaw = if c > 1e-300 {
        m[(1, 0)].atan2(m[(0, 0)])
    } else {
        0.0
    };
    // Solve roll from the residual so that yaw/pitch rounding is compensated.
    let zy = UnitQuaternion::from_euler_angles(0.0, pitch, yaw);
    let res: Matrix3<f64> = (zy.inverse() * rot).to_rotation_matrix().into_inner();
    let roll = res[(2, 1)].atan2(res[(2, 2)]);
    [roll, pitch, yaw]
}

/// The shortest decimal text that round-trips the f64 (`0` for ±0 and for float noise below
/// [`super::EXPORT_ZERO`], see [`super::export_value`]; exponent form only when it is much
/// shorter, e.g. `1e-9` but `0.001`).
pub fn num(v: f64) -> String {
    // float noise below 1e-15 (m, rad) is written as the 0 it stands for
    let v = super::export_value(v);
    if v == 0.0 {
        return "0".into();
    }
    let plain = format!("{v}");
    let exp = format!("{v:e}");
    if exp.len() + 4 < plain.len() {
        exp
    } else {
        plain
    }
}

// ---------------------------------------------------------------------------------------
// XML side: checks with names and lines, positions for patching.

pub use crate::input::MAX_URDF_BYTES;

/// Deepest element nesting accepted: a URDF needs about 5 levels (robot, link, visual,
/// geometry, mesh); vendor extensions (`<gazebo>`, `<ros2_control>`) add a few. The limit is
/// checked before urdf-rs (whose recursive parser would overflow the stack) sees the text.
pub const MAX_URDF_DEPTH: usize = 64;

/// Most XML nodes accepted (elements, attributes' text, comments...).
pub const MAX_URDF_NODES: u32 = 4_000_000;

fn parse_doc<'a>(text: &'a str, file: &str) -> Result<Document<'a>, ModelError> {
    let parse_err = |message: String| ModelError::Parse {
        file: file.to_string(),
        message,
    };
    if text.len() > MAX_URDF_BYTES {
        return Err(parse_err(format!(
            "the file has {} bytes, more than the {} MiB a URDF may have",
            text.len(),
            MAX_URDF_BYTES >> 20
        )));
    }
    // roxmltree builds its tree without recursion, but the depth is checked on the raw text
    // first anyway: cheap, and it bounds everything that comes after.
    if let Some(line) = too_deep(text, MAX_URDF_DEPTH) {
        return Err(parse_err(format!(
            "elements are nested more than {MAX_URDF_DEPTH} deep (at line {line}): not a URDF"
        )));
    }
    let opt = roxmltree::ParsingOptions {
        allow_dtd: true,
        nodes_limit: MAX_URDF_NODES,
        ..Default::default()
    };
    let doc = Document::parse_with_options(text, opt).map_err(|e| {
        let p = e.pos();
        parse_err(format!(
            "malformed XML at line {}, column {}: {e}",
            p.row, p.col
        ))
    })?;
    // The exact depth on the tree (the raw scan above is conservative about comments, CDATA
    // and processing instructions, which it skips).
    let mut depth = vec![0u16; doc.descendants().count() + 1];
    for n in doc.descendants() {
        let d = n.parent().map_or(0, |p| depth[p.id().get_usize()]) + 1;
        depth[n.id().get_usize()] = d;
        if usize::from(d) > MAX_URDF_DEPTH + 1 {
            return Err(parse_err(format!(
                "elements are nested more than {MAX_URDF_DEPTH} deep: not a URDF"
            )));
        }
    }
    Ok(doc)
}

/// The line at which element nesting first exceeds `max`, scanning tags in the raw text
/// (comments, CDATA, processing instructions and declarations are skipped; quoted attribute
/// values may contain `>`). Linear, no allocation.
fn too_deep(text: &str, max: usize) -> Option<usize> {
    let b = text.as_bytes();
    let mut depth = 0usize;
    let mut i = 0;
    let skip_to = |from: usize, pat: &[u8]| -> usize {
        b[from..]
            .windows(pat.len())
            .position(|w| w == pat)
            .map_or(b.len(), |p| from + p + pat.len())
    };
    while let Some(p) = b[i..].iter().position(|&c| c == b'<') {
        let at = i + p;
        let rest = &b[at..];
        if rest.starts_with(b"<!--") {
            i = skip_to(at + 4, b"-->");
        } else if rest.starts_with(b"<![CDATA[") {
            i = skip_to(at + 9, b"]]>");
        } else if rest.starts_with(b"<?") {
            i = skip_to(at + 2, b"?>");
        } else if rest.starts_with(b"<!") {
            // DOCTYPE (possibly with an internal subset in brackets).
            let mut k = at + 2;
            let mut brackets = 0i32;
            while k < b.len() {
                match b[k] {
                    b'[' => brackets += 1,
                    b']' => brackets -= 1,
                    b'>' if brackets <= 0 => break,
                    _ => {}
                }
                k += 1;
            }
            i = k + 1;
        } else if rest.starts_with(b"</") {
            depth = depth.saturating_sub(1);
            i = skip_to(at + 2, b">");
        } else {
            // A start tag: find its end outside quotes; `/>` closes it at once.
            let mut k = at + 1;
            let mut quote = 0u8;
            while k < b.len() {
                let c = b[k];
                if quote != 0 {
                    if c == quote {
                        quote = 0;
                    }
                } else if c == b'"' || c == b'\'' {
                    quote = c;
                } else if c == b'>' {
                    break;
                }
                k += 1;
            }
            let empty = k > at + 1 && k < b.len() && b[k - 1] == b'/';
            if !empty {
                depth += 1;
                if depth > max {
                    return Some(1 + b[..at].iter().filter(|&&c| c == b'\n').count());
                }
            }
            i = k + 1;
        }
        if i >= b.len() {
            break;
        }
    }
    None
}

/// Line numbers of byte offsets in O(log n) each (roxmltree's `text_pos_at` rescans the
/// text from the start on every call, which made loading quadratic in the file size).
struct Lines(Vec<usize>);

impl Lines {
    fn new(text: &str) -> Lines {
        let mut starts = vec![0];
        starts.extend(
            text.bytes()
                .enumerate()
                .filter(|&(_, c)| c == b'\n')
                .map(|(i, _)| i + 1),
        );
        Lines(starts)
    }
    fn line(&self, pos: usize) -> u32 {
        u32::try_from(self.0.partition_point(|&s| s <= pos)).unwrap_or(u32::MAX)
    }
}

/// A `<joint>` element of the robot, checked.
struct XmlJoint<'a, 'i> {
    node: Node<'a, 'i>,
    name: String,
    kind: String,
    parent: String,
    child: String,
    line: u32,
    origin: Isometry3<f64>,
    has_lower: bool,
    has_upper: bool,
    mimic: bool,
}

impl XmlJoint<'_, '_> {
    fn elem(&self) -> String {
        format!("joint '{}' (line {})", self.name, self.line)
    }
}

struct XmlRobot<'a, 'i> {
    file: String,
    robot_name: String,
    robot_line: u32,
    version_1_1: bool,
    links: Vec<String>,
    link_line: HashMap<String, u32>,
    joints: Vec<XmlJoint<'a, 'i>>,
    joint_index: HashMap<String, usize>,
    root: Node<'a, 'i>,
}

impl<'a, 'i> XmlRobot<'a, 'i> {
    fn read(doc: &'a Document<'i>, file: &str) -> Result<XmlRobot<'a, 'i>, ModelError> {
        let invalid = |element: String, message: String| ModelError::Invalid {
            file: file.to_string(),
            element,
            message,
        };
        let lines = Lines::new(doc.input_text());
        let line = |n: &Node| lines.line(n.range().start);
        let root = doc.root_element();
        if root.tag_name().name() != "robot" {
            return Err(ModelError::Parse {
                file: file.into(),
                message: format!(
                    "the root element is <{}>, expected <robot>",
                    root.tag_name().name()
                ),
            });
        }
        let robot_name = root.attribute("name").unwrap_or("").to_string();
        let robot_line = line(&root);
        if let Some(n) = root.descendants().find(|n| {
            n.is_element()
                && n.tag_name()
                    .namespace()
                    .is_some_and(|ns| ns.contains("xacro"))
        }) {
            return Err(invalid(
                format!("<{}> (line {})", n.tag_name().name(), line(&n)),
                "this is a xacro file: name it `*.urdf.xacro` (kincal then expands it with the `xacro` command), or expand it first (`xacro robot.urdf.xacro > robot.urdf`)"
                    .into(),
            ));
        }
        let version_1_1 = root
            .attribute("version")
            .and_then(|v| {
                let (a, b) = v.trim().split_once('.')?;
                Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?))
            })
            .is_some_and(|v| v >= (1, 1));
        let mut links = Vec::new();
        let mut link_line = HashMap::new();
        let mut joints: Vec<XmlJoint> = Vec::new();
        let mut joint_names = HashSet::new();
        for n in root.children().filter(|n| n.is_element()) {
            let ln = line(&n);
            match n.tag_name().name() {
                "link" => {
                    let Some(name) = n.attribute("name") else {
                        return Err(invalid(
                            format!("<link> (line {ln})"),
                            "has no `name` attribute".into(),
                        ));
                    };
                    if link_line.insert(name.to_string(), ln).is_some() {
                        return Err(invalid(
                            format!("link '{name}' (line {ln})"),
                            "duplicate link name".into(),
                        ));
                    }
                    links.push(name.to_string());
                }
                "joint" => {
                    let Some(name) = n.attribute("name") else {
                        return Err(invalid(
                            format!("<joint> (line {ln})"),
                            "has no `name` attribute".into(),
                        ));
                    };
                    let elem = format!("joint '{name}' (line {ln})");
                    if !joint_names.insert(name.to_string()) {
                        return Err(invalid(elem, "duplicate joint name".into()));
                    }
                    joints.push(xml_joint(file, n, name, ln, elem, version_1_1)?);
                }
                _ => {}
            }
        }
        for j in &joints {
            for (role, l) in [("parent", &j.parent), ("child", &j.child)] {
                if !link_line.contains_key(l.as_str()) {
                    return Err(invalid(
                        j.elem(),
                        format!("{role} link '{l}' is not defined (no <link name=\"{l}\">)"),
                    ));
                }
            }
            if j.parent == j.child {
                return Err(invalid(
                    j.elem(),
                    format!("parent and child are the same link '{}'", j.parent),
                ));
            }
        }
        let joint_index = joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.clone(), i))
            .collect();
        Ok(XmlRobot {
            joint_index,
            file: file.to_string(),
            robot_name,
            robot_line,
            version_1_1,
            links,
            link_line,
            joints,
            root,
        })
    }

    fn joint(&self, name: &str) -> Option<&XmlJoint<'a, 'i>> {
        self.joint_index.get(name).map(|&i| &self.joints[i])
    }

    fn robot_elem(&self) -> String {
        format!("robot '{}' (line {})", self.robot_name, self.robot_line)
    }

    fn link_elem(&self, name: &str) -> String {
        match self.link_line.get(name) {
            Some(l) => format!("link '{name}' (line {l})"),
            None => format!("link '{name}'"),
        }
    }

    fn link_list(&self) -> String {
        let mut s = self
            .links
            .iter()
            .take(30)
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        if self.links.len() > 30 {
            s.push_str(", ...");
        }
        s
    }
}

/// Joint element `n` (named `name`, on line `ln`; `elem` names it in errors) with its links,
/// origin, limits and mimic flag, checked.
fn xml_joint<'a, 'i>(
    file: &str,
    n: Node<'a, 'i>,
    name: &str,
    ln: u32,
    elem: String,
    version_1_1: bool,
) -> Result<XmlJoint<'a, 'i>, ModelError> {
    let invalid = |element: String, message: String| ModelError::Invalid {
        file: file.to_string(),
        element,
        message,
    };
    let Some(kind) = n.attribute("type") else {
        return Err(invalid(elem, "has no `type` attribute".into()));
    };
    const TYPES: [&str; 7] = [
        "revolute",
        "continuous",
        "prismatic",
        "fixed",
        "floating",
        "planar",
        "spherical",
    ];
    if !TYPES.contains(&kind) {
        return Err(invalid(
            elem,
            format!("unknown joint type `{kind}` (use revolute, continuous, prismatic or fixed)"),
        ));
    }
    let link_of = |tag: &str| -> Result<String, ModelError> {
        let c = child_elements(n, tag);
        match c.as_slice() {
            [c] => c
                .attribute("link")
                .map(str::to_string)
                .ok_or_else(|| invalid(elem.clone(), format!("<{tag}> has no `link` attribute"))),
            [] => Err(invalid(
                elem.clone(),
                format!("has no <{tag} link=...> element"),
            )),
            _ => Err(invalid(
                elem.clone(),
                format!("has several <{tag}> elements"),
            )),
        }
    };
    let parent = link_of("parent")?;
    let child = link_of("child")?;
    let origins = child_elements(n, "origin");
    if origins.len() > 1 {
        return Err(invalid(elem, "has several <origin> elements".into()));
    }
    let origin = match origins.first() {
        Some(o) => origin_of(o, version_1_1).map_err(|m| invalid(elem.clone(), m.to_string()))?,
        None => Isometry3::identity(),
    };
    let axes = child_elements(n, "axis");
    if axes.len() > 1 {
        return Err(invalid(elem, "has several <axis> elements".into()));
    }
    if let Some(a) = axes.first() {
        match a.attribute("xyz") {
            Some(v) => {
                vec3_of(v).map_err(|m| invalid(elem.clone(), format!("<axis xyz>: {m}")))?;
            }
            None => {
                return Err(invalid(elem, "<axis> has no `xyz` attribute".into()));
            }
        }
    }
    let limits = child_elements(n, "limit");
    if limits.len() > 1 {
        return Err(invalid(elem, "has several <limit> elements".into()));
    }
    let (mut has_lower, mut has_upper) = (false, false);
    if let Some(l) = limits.first() {
        for (key, has) in [("lower", &mut has_lower), ("upper", &mut has_upper)] {
            if let Some(v) = l.attribute(key) {
                match v.trim().parse::<f64>() {
                    Ok(f) if f.is_finite() => *has = true,
                    _ => {
                        return Err(invalid(
                            elem,
                            format!(
                                "<limit {key}=\"{}\">: not a finite number",
                                crate::input::shorten(v)
                            ),
                        ));
                    }
                }
            }
        }
    }
    let mimic = !child_elements(n, "mimic").is_empty();
    Ok(XmlJoint {
        node: n,
        name: name.to_string(),
        kind: kind.to_string(),
        parent,
        child,
        line: ln,
        origin,
        has_lower,
        has_upper,
        mimic,
    })
}

fn child_elements<'a, 'i>(n: Node<'a, 'i>, tag: &str) -> Vec<Node<'a, 'i>> {
    n.children()
        .filter(|c| c.is_element() && c.tag_name().name() == tag)
        .collect()
}

/// Why an attribute is not three finite numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum Vec3Error {
    /// Not three whitespace-separated tokens.
    #[error("expected 3 numbers, found {found} in \"{text}\"")]
    Count {
        /// How many tokens the attribute has.
        found: usize,
        /// The attribute, shortened.
        text: String,
    },
    /// A token that parses but is NaN or infinite (shortened).
    #[error("`{0}` is not a finite number")]
    NotFinite(String),
    /// A token that is not a number (shortened).
    #[error("`{0}` is not a number")]
    NotANumber(String),
}

fn vec3_of(s: &str) -> Result<[f64; 3], Vec3Error> {
    let toks: Vec<&str> = s.split_whitespace().collect();
    if toks.len() != 3 {
        return Err(Vec3Error::Count {
            found: toks.len(),
            text: crate::input::shorten(s),
        });
    }
    let mut v = [0.0; 3];
    for (o, t) in v.iter_mut().zip(&toks) {
        let shown = crate::input::shorten(t);
        match t.parse::<f64>() {
            Ok(f) if f.is_finite() => *o = f,
            Ok(_) => return Err(Vec3Error::NotFinite(shown)),
            Err(_) => return Err(Vec3Error::NotANumber(shown)),
        }
    }
    Ok(v)
}

/// Why an `<origin>` element cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum OriginError {
    /// `xyz` or `rpy` is not three finite numbers.
    #[error("<origin {attribute}>: {reason}")]
    Numbers {
        /// `xyz` or `rpy`.
        attribute: &'static str,
        /// What is wrong with the numbers.
        reason: Vec3Error,
    },
    /// Both `rpy` and `quat_xyzw` (URDF 1.1).
    #[error("<origin> has both `rpy` and `quat_xyzw`")]
    RpyAndQuat,
    /// `quat_xyzw` is not four finite numbers (the attribute as written).
    #[error("<origin quat_xyzw=\"{0}\">: expected 4 finite numbers")]
    Quat(String),
    /// A length or angle that cannot be meant.
    #[error("<origin {attribute}>: {reason}")]
    Implausible {
        /// `xyz` or `rpy`.
        attribute: &'static str,
        /// The bound it breaks.
        reason: crate::input::ValueError,
    },
}

/// The isometry of an `<origin>` element (checked: three finite numbers each).
fn origin_of(o: &Node, version_1_1: bool) -> Result<Isometry3<f64>, OriginError> {
    let numbers = |attribute: &'static str, v: &str| {
        vec3_of(v).map_err(|reason| OriginError::Numbers { attribute, reason })
    };
    let xyz = match o.attribute("xyz") {
        Some(v) => numbers("xyz", v)?,
        None => [0.0; 3],
    };
    let quat = o.attribute("quat_xyzw").filter(|_| version_1_1);
    let rot = match (o.attribute("rpy"), quat) {
        (Some(_), Some(_)) => return Err(OriginError::RpyAndQuat),
        (Some(v), None) => {
            let r = numbers("rpy", v)?;
            UnitQuaternion::from_euler_angles(r[0], r[1], r[2])
        }
        (None, Some(q)) => {
            let v: Vec<f64> = q
                .split_whitespace()
                .filter_map(|t| t.parse().ok())
                .collect();
            match v.as_slice() {
                [x, y, z, w] if v.iter().all(|f| f.is_finite()) => {
                    let q = nalgebra::Quaternion::new(*w, *x, *y, *z);
                    if q.norm() > 0.0 {
                        UnitQuaternion::from_quaternion(q)
                    } else {
                        UnitQuaternion::identity()
                    }
                }
                _ => return Err(OriginError::Quat(q.to_string())),
            }
        }
        (None, None) => UnitQuaternion::identity(),
    };
    for v in xyz {
        crate::input::check_length(v).map_err(|reason| OriginError::Implausible {
            attribute: "xyz",
            reason,
        })?;
    }
    if let Some(v) = o.attribute("rpy") {
        for a in numbers("rpy", v)? {
            crate::input::check_angle(a).map_err(|reason| OriginError::Implausible {
                attribute: "rpy",
                reason,
            })?;
        }
    }
    Ok(Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        rot,
    ))
}

fn pose_iso(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let (t, r) = (p.xyz.0, p.rpy.0);
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
    )
}

fn iso_finite(i: &Isometry3<f64>) -> bool {
    i.translation
        .vector
        .iter()
        .chain(i.rotation.coords.iter())
        .all(|v| v.is_finite())
}

/// Whether two isometries differ by more than [`UNCHANGED`] (m or rad).
fn changed(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
    (a.translation.vector - b.translation.vector).norm() > UNCHANGED
        || a.rotation.angle_to(&b.rotation) > UNCHANGED
}

fn vec3_text(v: &Vector3<f64>) -> String {
    format!("{} {} {}", num(v.x), num(v.y), num(v.z))
}

fn rpy_text(r: &UnitQuaternion<f64>) -> String {
    let [a, b, c] = rpy_of(r);
    format!("{} {} {}", num(a), num(b), num(c))
}

fn origin_element(iso: &Isometry3<f64>) -> String {
    format!(
        "<origin xyz=\"{}\" rpy=\"{}\"/>",
        vec3_text(&iso.translation.vector),
        rpy_text(&iso.rotation)
    )
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&apos;")
}

/// Replace `range` of the text with `text`.
struct Edit {
    range: Range<usize>,
    text: String,
}

/// An edit list [`apply_edits`] cannot apply (a bug of the patcher, not of the file).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum EditError {
    /// Two edits overlap, or one lies outside the text.
    #[error("internal error: overlapping edits")]
    Overlap,
    /// An edit starts inside a character.
    #[error("internal error: edit not on a character boundary")]
    NotOnBoundary,
}

fn apply_edits(text: &str, mut edits: Vec<Edit>) -> Result<String, EditError> {
    edits.sort_by_key(|e| (e.range.start, e.range.end));
    let mut out = String::with_capacity(text.len() + 256);
    let mut at = 0;
    for e in &edits {
        if e.range.start < at || e.range.end > text.len() || e.range.start > e.range.end {
            return Err(EditError::Overlap);
        }
        out.push_str(
            text.get(at..e.range.start)
                .ok_or(EditError::NotOnBoundary)?,
        );
        out.push_str(&e.text);
        at = e.range.end;
    }
    out.push_str(&text[at..]);
    Ok(out)
}

/// Leading whitespace of the line `pos` is on, if only whitespace precedes `pos` on it.
fn indent_before(text: &str, pos: usize) -> Option<&str> {
    let line_start = text[..pos].rfind('\n').map_or(0, |i| i + 1);
    let s = &text[line_start..pos];
    s.chars().all(|c| c == ' ' || c == '\t').then_some(s)
}

/// Edits rewriting the origin of joint `xj` from `old` to `new` (only the parts that changed).
fn origin_edits(
    x: &XmlRobot,
    xj: &XmlJoint,
    old: &Isometry3<f64>,
    new: &Isometry3<f64>,
    edits: &mut Vec<Edit>,
) -> Result<(), ModelError> {
    let text = xj.node.document().input_text();
    let dt = (new.translation.vector - old.translation.vector).norm() > UNCHANGED;
    let dr = old.rotation.angle_to(&new.rotation) > UNCHANGED;
    if !dt && !dr {
        return Ok(());
    }
    let xyz = vec3_text(&new.translation.vector);
    let Some(o) = child_elements(xj.node, "origin").into_iter().next() else {
        // Insert a full <origin> before the joint's first child element.
        let Some(first) = xj.node.children().find(|c| c.is_element()) else {
            return Err(ModelError::Invalid {
                file: x.file.clone(),
                element: xj.elem(),
                message: "has no child elements to place an <origin> next to".into(),
            });
        };
        let at = first.range().start;
        let sep = match indent_before(text, at) {
            Some(ind) => format!("\n{ind}"),
            None => " ".into(),
        };
        edits.push(Edit {
            range: at..at,
            text: format!("{}{sep}", origin_element(new)),
        });
        return Ok(());
    };
    let mut add = String::new();
    if dt {
        let t = new.translation.vector;
        match o.attribute_node("xyz") {
            Some(a) => value_edits(text, a.range_value(), &[t.x, t.y, t.z], edits),
            None => add.push_str(&format!(" xyz=\"{xyz}\"")),
        }
    }
    if dr {
        let quat = o
            .attribute_node("quat_xyzw")
            .filter(|_| x.version_1_1 && o.attribute("rpy").is_none());
        match (quat, o.attribute_node("rpy")) {
            (Some(a), _) => {
                let mut q = new.rotation.coords; // (x, y, z, w)
                // q and -q are the same rotation: write the one nearer the file's
                if let Some(old) = numbers(&text[a.range_value()])
                    && old.len() == 4
                    && (0..4).map(|i| q[i] * old[i]).sum::<f64>() < 0.0
                {
                    q = -q;
                }
                value_edits(text, a.range_value(), &[q.x, q.y, q.z, q.w], edits);
            }
            (None, Some(a)) => {
                let range = a.range_value();
                let rpy = match numbers(&text[range.clone()]) {
                    Some(old) if old.len() == 3 => {
                        rpy_near(&new.rotation, [old[0], old[1], old[2]])
                    }
                    _ => rpy_of(&new.rotation),
                };
                value_edits(text, range, &rpy, edits);
            }
            (None, None) => add.push_str(&format!(" rpy=\"{}\"", rpy_text(&new.rotation))),
        }
    }
    if !add.is_empty() {
        let start = o.range().start;
        let tag = "<origin";
        if !text[start..].starts_with(tag) {
            return Err(ModelError::Invalid {
                file: x.file.clone(),
                element: xj.elem(),
                message: "cannot locate the <origin> tag in the text".into(),
            });
        }
        let at = start + tag.len();
        edits.push(Edit {
            range: at..at,
            text: add,
        });
    }
    Ok(())
}

/// The numbers of an attribute value (`"0 0.1 -2"`), or `None` if any token is not one.
fn numbers(value: &str) -> Option<Vec<f64>> {
    value
        .split_ascii_whitespace()
        .map(|t| t.parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect()
}

/// Edits writing `new` into the attribute value at `range` of `text`, component by component:
/// a number within [`UNCHANGED`] of what its text says keeps its text byte for byte (so a diff
/// shows only what changed, never `0` -> `-1.26e-20`); the others are written by [`num`]. A
/// value that does not hold exactly `new.len()` numbers is replaced whole.
fn value_edits(text: &str, range: Range<usize>, new: &[f64], edits: &mut Vec<Edit>) {
    let value = &text[range.clone()];
    let mut tokens = Vec::new(); // (byte range in `text`, value)
    let mut rest = value;
    let mut at = range.start;
    while let Some(i) = rest.find(|c: char| !c.is_ascii_whitespace()) {
        let len = rest[i..]
            .find(|c: char| c.is_ascii_whitespace())
            .unwrap_or(rest.len() - i);
        let token = &rest[i..i + len];
        tokens.push((at + i..at + i + len, token.parse::<f64>().ok()));
        at += i + len;
        rest = &rest[i + len..];
    }
    let parsed: Option<Vec<(Range<usize>, f64)>> = tokens
        .into_iter()
        .map(|(r, v)| v.filter(|v| v.is_finite()).map(|v| (r, v)))
        .collect();
    match parsed {
        Some(old) if old.len() == new.len() => {
            for ((r, o), &n) in old.into_iter().zip(new) {
                if (n - o).abs() > UNCHANGED {
                    edits.push(Edit {
                        range: r,
                        text: num(n),
                    });
                }
            }
        }
        _ => edits.push(Edit {
            range,
            text: new.iter().map(|&v| num(v)).collect::<Vec<_>>().join(" "),
        }),
    }
}

/// The URDF `rpy` of `rot` nearest to `old` (the file's): of the two triples of every rotation
/// (`(r, p, y)` and `(r + pi, pi - p, y + pi)`), each angle taken modulo 2 pi nearest to the
/// file's, the one whose largest difference is smallest; so an unchanged angle stays the
/// number it was (`3.14159` is not rewritten as `-3.14159`).
fn rpy_near(rot: &UnitQuaternion<f64>, old: [f64; 3]) -> [f64; 3] {
    use std::f64::consts::{PI, TAU};
    let [r, p, y] = rpy_of(rot);
    let wrap = |v: f64, o: f64| v + TAU * ((o - v) / TAU).round();
    let near = |c: [f64; 3]| -> [f64; 3] { std::array::from_fn(|i| wrap(c[i], old[i])) };
    let spread = |c: &[f64; 3]| (0..3).map(|i| (c[i] - old[i]).abs()).fold(0.0, f64::max);
    let a = near([r, p, y]);
    let b = near([r + PI, PI - p, y + PI]);
    let best = if spread(&b) < spread(&a) { b } else { a };
    // the wrapped triple is the same rotation (to rounding); never write one that is not
    let back = UnitQuaternion::from_euler_angles(best[0], best[1], best[2]);
    if back.angle_to(rot) < UNCHANGED {
        best
    } else {
        [r, p, y]
    }
}

/// The insertion of the TCP joint and link before `</robot>`.
fn tcp_insert(
    text: &str,
    x: &XmlRobot,
    tip: &str,
    jname: &str,
    lname: &str,
    p: &Vector3<f64>,
) -> Result<Edit, ModelError> {
    let r = x.root.range();
    let err = |m: &str| ModelError::Invalid {
        file: x.file.clone(),
        element: x.robot_elem(),
        message: m.into(),
    };
    let close = text[r.clone()]
        .rfind("</")
        .map(|i| r.start + i)
        .ok_or_else(|| err("cannot locate </robot>"))?;
    let ind = x
        .root
        .children()
        .find(|c| c.is_element())
        .and_then(|c| indent_before(text, c.range().start))
        .filter(|s| !s.is_empty())
        .unwrap_or("  ");
    let inner = format!("{ind}{ind}");
    let block = format!(
        "{ind}<joint name=\"{j}\" type=\"fixed\">\n{inner}<parent link=\"{t}\"/>\n{inner}<child link=\"{l}\"/>\n\
         {inner}<origin xyz=\"{xyz}\" rpy=\"0 0 0\"/>\n{ind}</joint>\n{ind}<link name=\"{l}\"/>\n",
        j = xml_escape(jname),
        t = xml_escape(tip),
        l = xml_escape(lname),
        xyz = vec3_text(p),
    );
    Ok(match indent_before(text, close) {
        Some(s) => {
            let at = close - s.len();
            Edit {
                range: at..at,
                text: block,
            }
        }
        None => Edit {
            range: close..close,
            text: format!("\n{block}"),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINKS: &str = "<?xml version=\"1.0\"?>\n<robot name=\"r\">\n  <link name=\"base_link\"/>\n  \
        <joint name=\"j1\" type=\"revolute\">\n    <parent link=\"base_link\"/>\n    <child link=\"tip\"/>\n    \
        <origin xyz=\"0 0 0.1\" rpy=\"0 0 0\"/>\n    <axis xyz=\"0 0 1\"/>\n    \
        <limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/>\n  </joint>\n  <link name=\"tip\"/>\n</robot>\n";

    /// The added link reads back (through the parser) at the given origin; an unknown parent,
    /// an existing link or joint are refused with the element named.
    #[test]
    fn add_fixed_link_inserts_a_frame_and_refuses_clashes() {
        let o = Isometry3::from_parts(
            Translation3::new(0.01, -0.02, 0.05),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 1.5),
        );
        let text = add_fixed_link(
            TWO_LINKS,
            "r.urdf",
            "tip",
            "cam_joint",
            "cam_optical_frame",
            &o,
        )
        .unwrap();
        let doc = parse_doc(&text, "r.urdf").unwrap();
        let x = XmlRobot::read(&doc, "r.urdf").unwrap();
        let j = x.joint("cam_joint").unwrap();
        assert_eq!(
            (j.parent.as_str(), j.child.as_str()),
            ("tip", "cam_optical_frame")
        );
        assert!((j.origin.to_homogeneous() - o.to_homogeneous()).norm() < 1e-15);
        for (parent, joint, child, what) in [
            (
                "nowhere",
                "cam_joint",
                "cam_optical_frame",
                "link 'nowhere'",
            ),
            ("tip", "cam_joint", "tip", "tip"),
            ("tip", "j1", "cam_optical_frame", "j1"),
        ] {
            let e = add_fixed_link(TWO_LINKS, "r.urdf", parent, joint, child, &o)
                .unwrap_err()
                .to_string();
            assert!(e.contains("r.urdf") && e.contains(what), "{e}");
        }
    }
}
