//! Denavit-Hartenberg tables (`*.dh.yaml`): standard DH as the seed paper's eq. (2),
//! `T_k = Rz(q_k + theta_k) Tz(d_k) Tx(a_k) Rx(alpha_k)`, and modified DH (Craig),
//! `T_k = Rx(alpha_k) Tx(a_k) Rz(q_k + theta_k) Tz(d_k)`. Prismatic joints add q to d.
//! Units are converted to SI at load and back at save.

use super::ModelError;
use super::chain::{Chain, Joint, JointKind, iso_from_xyz_rpy, xyz_rpy_of};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// DH convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Convention {
    /// Standard DH (seed eq. 2).
    Dh,
    /// Modified DH (Craig).
    Mdh,
}

/// One row of a DH table (SI units).
#[derive(Debug, Clone, PartialEq)]
pub struct DhRow {
    /// Joint name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Joint angle offset (rad).
    pub theta: f64,
    /// Offset along z (m).
    pub d: f64,
    /// Length along x (m).
    pub a: f64,
    /// Twist about x (rad).
    pub alpha: f64,
    /// Lower limit (rad or m).
    pub lower: Option<f64>,
    /// Upper limit (rad or m).
    pub upper: Option<f64>,
    /// Effort limit (N·m or N), written to URDF `<limit effort>`; optional in the file.
    pub effort: Option<f64>,
    /// Velocity limit (rad/s or m/s), written to URDF `<limit velocity>`; optional in the file.
    pub velocity: Option<f64>,
}

/// Units a DH file is written in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    /// Metres per file length unit.
    pub length: f64,
    /// Radians per file angle unit.
    pub angle: f64,
    /// Name of the length unit.
    pub length_name: &'static str,
    /// Name of the angle unit.
    pub angle_name: &'static str,
}

impl Default for Units {
    fn default() -> Self {
        Units {
            length: 1.0,
            angle: 1.0,
            length_name: "m",
            angle_name: "rad",
        }
    }
}

/// A unit name [`Units::parse`] does not know.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UnitsError {
    /// `units.length` is not `m`, `cm` or `mm`.
    #[error("units.length: unknown unit `{0}` (use m, cm or mm)")]
    Length(String),
    /// `units.angle` is not `rad` or `deg`.
    #[error("units.angle: unknown unit `{0}` (use rad or deg)")]
    Angle(String),
}

impl Units {
    /// Parse unit names (`m`, `mm`, `cm`; `rad`, `deg`).
    pub fn parse(length: Option<&str>, angle: Option<&str>) -> Result<Units, UnitsError> {
        let (l, ln) = match length.unwrap_or("m") {
            "m" => (1.0, "m"),
            "mm" => (1e-3, "mm"),
            "cm" => (1e-2, "cm"),
            other => return Err(UnitsError::Length(other.to_string())),
        };
        let (a, an) = match angle.unwrap_or("rad") {
            "rad" => (1.0, "rad"),
            "deg" => (std::f64::consts::PI / 180.0, "deg"),
            other => return Err(UnitsError::Angle(other.to_string())),
        };
        Ok(Units {
            length: l,
            angle: a,
            length_name: ln,
            angle_name: an,
        })
    }
}

/// A DH robot model (SI units inside).
#[derive(Debug, Clone, PartialEq)]
pub struct DhModel {
    /// Robot name.
    pub name: String,
    /// Convention.
    pub convention: Convention,
    /// Units of the file it came from (used when saving).
    pub units: Units,
    /// The table.
    pub rows: Vec<DhRow>,
    /// Tool point in the flange (last DH) frame.
    pub tool: Option<Vector3<f64>>,
    /// Pose of DH frame 0 in the robot's base frame (extension; identity if absent).
    pub base: Isometry3<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileUnits {
    length: Option<String>,
    angle: Option<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRow {
    name: String,
    #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
    kind: Option<String>,
    theta: f64,
    d: f64,
    a: f64,
    alpha: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    lower: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    upper: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    effort: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    velocity: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileTool {
    xyz: [f64; 3],
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileBase {
    #[serde(default)]
    xyz: [f64; 3],
    #[serde(default)]
    rpy: [f64; 3],
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileModel {
    name: String,
    convention: Convention,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    units: Option<FileUnits>,
    joints: Vec<FileRow>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tool: Option<FileTool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    base: Option<FileBase>,
}

impl DhModel {
    /// Load a `*.dh.yaml` file.
    pub fn load(path: &Path) -> Result<DhModel, ModelError> {
        let text = crate::input::read_text_bounded(path, crate::input::MAX_YAML_BYTES).map_err(
            |source| ModelError::Io {
                file: path.display().to_string(),
                source,
            },
        )?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parse the text of a `*.dh.yaml` file; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<DhModel, ModelError> {
        let parsed: FileModel =
            crate::input::from_yaml_str(text).map_err(|e| ModelError::Parse {
                file: file.to_string(),
                message: e.to_string(),
            })?;
        let units = Units::parse(
            parsed.units.as_ref().and_then(|u| u.length.as_deref()),
            parsed.units.as_ref().and_then(|u| u.angle.as_deref()),
        )
        .map_err(|e| invalid(file, "units".into(), e.to_string()))?;
        if parsed.joints.is_empty() {
            return Err(invalid(
                file,
                "joints".into(),
                "the table has no joints".into(),
            ));
        }
        let mut rows = Vec::with_capacity(parsed.joints.len());
        let mut seen = std::collections::HashSet::new();
        for (i, r) in parsed.joints.iter().enumerate() {
            rows.push(row_of(file, text, i, r, &units, &mut seen)?);
        }
        let tool = match &parsed.tool {
            Some(t) => Some(tool_of(file, t, &units)?),
            None => None,
        };
        let base = match &parsed.base {
            Some(b) => base_of(file, b, &units)?,
            None => Isometry3::identity(),
        };
        Ok(DhModel {
            name: parsed.name,
            convention: parsed.convention,
            units,
            rows,
            tool,
            base,
        })
    }

    /// Serialise to `*.dh.yaml` text in the model's own units (names quoted where YAML needs
    /// it, [`yaml_str`]).
    pub fn to_yaml(&self) -> String {
        self.to_yaml_with(&|v, unit| fmt_num(v / unit), &|v, unit| fmt_num(v / unit))
    }

    /// Like [`DhModel::to_yaml`], but every number is rounded to 12 significant digits in the
    /// file's units and values below 1e-12 (m or rad) are written as 0, so a table computed by
    /// [`crate::dh_from_chain`] reads `-0.5715`, not `-0.5715000000000001` (for `convert`).
    pub fn to_yaml_tidy(&self) -> String {
        self.to_yaml_with(&|v, unit| fmt_num(tidy_length(v, unit)), &|v, unit| {
            fmt_num(tidy_angle(v, unit))
        })
    }

    fn to_yaml_with(
        &self,
        len: &dyn Fn(f64, f64) -> String,
        ang: &dyn Fn(f64, f64) -> String,
    ) -> String {
        let u = self.units;
        let r6 = |v: f64| (v * 1e9).round() / 1e9;
        let mut out = String::new();
        out.push_str(&format!(
            "name: {}\nconvention: {}\n",
            yaml_str(&self.name),
            match self.convention {
                Convention::Dh => "dh",
                Convention::Mdh => "mdh",
            }
        ));
        out.push_str(&format!(
            "units: {{length: {}, angle: {}}}\njoints:\n",
            u.length_name, u.angle_name
        ));
        for r in &self.rows {
            let lim = match r.kind {
                JointKind::Revolute => u.angle,
                JointKind::Prismatic => u.length,
            };
            out.push_str(&format!(
                "  - {{name: {}, type: {}, theta: {}, d: {}, a: {}, alpha: {}",
                yaml_str(&r.name),
                match r.kind {
                    JointKind::Revolute => "revolute",
                    JointKind::Prismatic => "prismatic",
                },
                ang(r.theta, u.angle),
                len(r.d, u.length),
                len(r.a, u.length),
                ang(r.alpha, u.angle),
            ));
            if let Some(l) = r.lower {
                out.push_str(&format!(", lower: {}", fmt_num(r6(l / lim))));
            }
            if let Some(l) = r.upper {
                out.push_str(&format!(", upper: {}", fmt_num(r6(l / lim))));
            }
            if let Some(e) = r.effort {
                out.push_str(&format!(", effort: {}", fmt_num(e)));
            }
            if let Some(v) = r.velocity {
                out.push_str(&format!(", velocity: {}", fmt_num(v)));
            }
            out.push_str("}\n");
        }
        if let Some(t) = self.tool {
            out.push_str(&format!(
                "tool: {{xyz: [{}, {}, {}]}}\n",
                len(t.x, u.length),
                len(t.y, u.length),
                len(t.z, u.length)
            ));
        }
        if self.base != Isometry3::identity() {
            let (xyz, rpy) = xyz_rpy_of(&self.base);
            out.push_str(&format!(
                "base: {{xyz: [{}, {}, {}], rpy: [{}, {}, {}]}}\n",
                len(xyz[0], u.length),
                len(xyz[1], u.length),
                len(xyz[2], u.length),
                ang(rpy[0], u.angle),
                ang(rpy[1], u.angle),
                ang(rpy[2], u.angle)
            ));
        }
        out
    }

    /// The serial chain of this table (see [`Chain`] for the frame conventions).
    pub fn to_chain(&self) -> Chain {
        let z = Vector3::z();
        let mut joints = Vec::with_capacity(self.rows.len());
        let mut pending = self.base;
        for r in &self.rows {
            let (origin, after) = match self.convention {
                // Rz(q + theta) Tz(d) Tx(a) Rx(alpha) = [Rz(q)] Rz(theta) Tz(d) Tx(a) Rx(alpha)
                Convention::Dh => (pending, dh_constant(r.theta, r.d, r.a, r.alpha)),
                // Rx(alpha) Tx(a) Rz(theta) Tz(d) [Rz(q)]
                Convention::Mdh => (
                    pending * mdh_constant(r.theta, r.d, r.a, r.alpha),
                    Isometry3::identity(),
                ),
            };
            joints.push(Joint {
                name: r.name.clone(),
                kind: r.kind,
                axis: z,
                origin,
                lower: r.lower,
                upper: r.upper,
            });
            pending = after;
        }
        Chain {
            name: self.name.clone(),
            base_link: "base_link".into(),
            tip_link: format!("link_{}", self.rows.len()),
            joints,
            tip: pending,
            tool: self.tool,
        }
    }
}

/// A [`ModelError::Invalid`] of the DH file `file`.
fn invalid(file: &str, element: String, message: String) -> ModelError {
    ModelError::Invalid {
        file: file.to_string(),
        element,
        message,
    }
}

/// Row `i` of the table in SI units, checked (finite, plausible, named once: `seen` holds the
/// names of the rows before it).
fn row_of<'a>(
    file: &str,
    text: &str,
    i: usize,
    r: &'a FileRow,
    units: &Units,
    seen: &mut std::collections::HashSet<&'a str>,
) -> Result<DhRow, ModelError> {
    let kind = match r.kind.as_deref() {
        None | Some("revolute") => JointKind::Revolute,
        Some("prismatic") => JointKind::Prismatic,
        Some(other) => {
            return Err(invalid(
                file,
                format!("joints[{i}].type"),
                format!("unknown joint type `{other}` (use revolute or prismatic)"),
            ));
        }
    };
    for (key, v) in [
        ("theta", r.theta),
        ("d", r.d),
        ("a", r.a),
        ("alpha", r.alpha),
    ] {
        if !v.is_finite() {
            return Err(invalid(
                file,
                format!("joints[{i}].{key}"),
                format!("value {v} is not a finite number"),
            ));
        }
        let plausible = match key {
            "theta" | "alpha" => crate::input::check_angle(v * units.angle),
            _ => crate::input::check_length(v * units.length),
        };
        if let Err(m) = plausible {
            return Err(invalid(
                file,
                format!(
                    "joints[{i}].{key} (joint `{}`)",
                    crate::input::shorten(&r.name)
                ),
                m.to_string(),
            ));
        }
    }
    if r.name.trim().is_empty() {
        return Err(invalid(
            file,
            format!("joints[{i}].name"),
            "the joint name is empty".into(),
        ));
    }
    if !seen.insert(r.name.as_str()) {
        return Err(invalid(
            file,
            format!("joints[{i}].name"),
            format!("duplicate joint name `{}`", crate::input::shorten(&r.name)),
        ));
    }
    let lim = match kind {
        JointKind::Revolute => units.angle,
        JointKind::Prismatic => units.length,
    };
    for (key, v) in [("effort", r.effort), ("velocity", r.velocity)] {
        if let Some(v) = v.filter(|v| !v.is_finite() || *v < 0.0 || *v > 1e9) {
            return Err(invalid(
                file,
                format!("joints[{i}].{key}"),
                format!("value {v} is not a finite number in [0, 1e9]"),
            ));
        }
    }
    for (key, v) in [("lower", r.lower), ("upper", r.upper)] {
        if let Some(v) = v.filter(|v| !v.is_finite()) {
            return Err(invalid(
                file,
                format!("joints[{i}].{key}"),
                format!("value {v} is not a finite number"),
            ));
        }
    }
    if let (Some(l), Some(u)) = (r.lower, r.upper)
        && l > u
    {
        // the line of the joint's entry (its name written once in the file)
        let line = (text.lines().enumerate())
            .filter(|(_, l)| l.contains(r.name.as_str()))
            .map(|(n, _)| n + 1)
            .collect::<Vec<_>>();
        let at = match line.as_slice() {
            [n] => format!(", line {n}"),
            _ => String::new(),
        };
        return Err(invalid(
            file,
            format!(
                "joints[{i}].lower (joint `{}`{at})",
                crate::input::shorten(&r.name)
            ),
            format!("lower ({l}) is greater than upper ({u})"),
        ));
    }
    Ok(DhRow {
        name: r.name.clone(),
        kind,
        theta: r.theta * units.angle,
        d: r.d * units.length,
        a: r.a * units.length,
        alpha: r.alpha * units.angle,
        lower: r.lower.map(|v| v * lim),
        upper: r.upper.map(|v| v * lim),
        effort: r.effort,
        velocity: r.velocity,
    })
}

/// The tool offset of the file in SI units, checked.
fn tool_of(file: &str, t: &FileTool, units: &Units) -> Result<Vector3<f64>, ModelError> {
    if t.xyz.iter().any(|v| !v.is_finite()) {
        return Err(invalid(
            file,
            "tool.xyz".into(),
            "values must be finite numbers".into(),
        ));
    }
    for v in t.xyz {
        crate::input::check_length(v * units.length)
            .map_err(|m| invalid(file, "tool.xyz".into(), m.to_string()))?;
    }
    Ok(Vector3::from(t.xyz) * units.length)
}

/// The base transform of the file in SI units, checked.
fn base_of(file: &str, b: &FileBase, units: &Units) -> Result<Isometry3<f64>, ModelError> {
    if b.xyz.iter().chain(&b.rpy).any(|v| !v.is_finite()) {
        return Err(invalid(
            file,
            "base".into(),
            "values must be finite numbers".into(),
        ));
    }
    for v in b.xyz {
        crate::input::check_length(v * units.length)
            .map_err(|m| invalid(file, "base.xyz".into(), m.to_string()))?;
    }
    for v in b.rpy {
        crate::input::check_angle(v * units.angle)
            .map_err(|m| invalid(file, "base.rpy".into(), m.to_string()))?;
    }
    Ok(iso_from_xyz_rpy(
        (Vector3::from(b.xyz) * units.length).into(),
        (Vector3::from(b.rpy) * units.angle).into(),
    ))
}

/// `Rz(theta) Tz(d) Tx(a) Rx(alpha)`.
pub fn dh_constant(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    Isometry3::from_parts(Translation3::from(rz * Vector3::new(a, 0.0, d)), rz * rx)
}

/// `Rx(alpha) Tx(a) Rz(theta) Tz(d)`.
pub fn mdh_constant(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    Isometry3::from_parts(
        Translation3::from(Vector3::new(a, 0.0, 0.0) + rx * Vector3::new(0.0, 0.0, d)),
        rx * rz,
    )
}

/// Round to 12 significant digits (float noise of computed values goes, every digit a file
/// carries stays).
pub fn round_sig12(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let text = format!("{v:.11e}");
    text.parse().unwrap_or(v)
}

/// A length `v` (m) in a unit of `unit` metres, float noise removed: 0 below 1e-12 m, else
/// rounded to 12 significant digits.
pub fn tidy_length(v: f64, unit: f64) -> f64 {
    if v.abs() < 1e-12 {
        0.0
    } else {
        round_sig12(v / unit)
    }
}

/// An angle `v` (rad) in a unit of `unit` radians, float noise removed: 0 below 1e-12 rad, a
/// multiple of pi/4 within 1e-12 rad written as exactly that multiple, else 12 significant digits.
pub fn tidy_angle(v: f64, unit: f64) -> f64 {
    if v.abs() < 1e-12 {
        return 0.0;
    }
    let q = std::f64::consts::FRAC_PI_4;
    let k = (v / q).round();
    if k.abs() <= 64.0 && (v - k * q).abs() < 1e-12 {
        let exact = k * q;
        return if unit == 1.0 {
            exact
        } else {
            round_sig12(exact / unit)
        };
    }
    round_sig12(v / unit)
}

/// Shortest decimal that round-trips the f64, so saved files reload bit-exactly; values below
/// [`super::EXPORT_ZERO`] are written as 0 ([`super::export_value`]).
pub fn fmt_num(v: f64) -> String {
    // float noise below 1e-15 (of the unit written) is the 0 it stands for
    let v = super::export_value(v);
    if v == 0.0 {
        return "0".into();
    }
    let s = format!("{v}");
    if s.contains('e') || s.contains('.') {
        s
    } else {
        format!("{s}.0")
    }
}

/// A string as a YAML scalar that reads back as exactly this string, in flow and block
/// context: plain when it is a simple identifier that YAML reads as a string (`ur10e`,
/// `shoulder_pan_joint`), else double-quoted with `\`, `"` and every non-printable or
/// line-breaking character escaped.
pub fn yaml_str(s: &str) -> String {
    let plain = s
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/'))
        && !matches!(
            s.to_ascii_lowercase().as_str(),
            "y" | "n" | "yes" | "no" | "on" | "off" | "true" | "false" | "null" | "nan" | "inf"
        );
    if plain {
        return s.to_string();
    }
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20
                || (0x7f..=0xa0).contains(&(c as u32))
                || matches!(c, '\u{2028}' | '\u{2029}' | '\u{feff}') =>
            {
                out.push_str(&format!("\\u{:04x}", c as u32))
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}
