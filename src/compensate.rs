//! `kincal compensate`: joint commands for the real robot from a calibration result (the
//! calibrated model plus its model extensions), for controllers that cannot take a new model.
//!
//! For a tool target (position, and orientation if given), IK on the calibrated model gives
//! the link angles `q_link`; the command is the encoder reading `q` with
//! `q + sum dq(q) = q_link`, solved by the fixed-point iteration `q <- q_link - dq(q)`
//! (contracting: corrections are small and slowly varying).
//!
//! Targets CSV: one column per joint (the seed of IK: the command the robot would get without
//! compensation) and optionally `x, y, z` (m, base frame) and `roll, pitch, yaw` (rad,
//! `Rz(yaw) Ry(pitch) Rx(roll)`). Without `x, y, z` the target is where the calibrated rigid
//! model puts the tool at the joint values; without angles, its orientation there. With a
//! nominal model ([`Nominal`], `--nominal FILE`), rows without `x, y, z` are joint targets of
//! that model (e.g. programs taught or planned offline on the drawing's kinematics): the target
//! is the nominal model's tool pose at the joint values, so the real robot goes where the
//! program meant.
//!
//! Extension parameters the calibration marked as not supported by its data (`status: weak |
//! at_bound | fixed` with a `reason` in `extensions.yaml`, see
//! [`crate::calibrate::extension_marks`]) are *applied as fitted and warned about*, one warning
//! each ([`run_with_warnings`], [`Compensator::warnings`]), not skipped: the kinematic
//! parameters of `calibrated.*` were estimated together with exactly these values (a held
//! weak one at its start value, one at its bound at the bound), so dropping one would give a
//! model the data never saw. Parameters the config fixed are not warned about.
//!
//! Every command is checked by forward kinematics before it is written: the calibrated model
//! at the corrected joints `q + sum dq(q)` must put the tool within [`MAX_MISS`] (and
//! [`MAX_MISS_ANGLE`]) of the target; a row where the IK or the fixed point (which need not
//! converge for large or fast-varying corrections, e.g. joint harmonics of large amplitude)
//! misses is refused with its line and the miss, and nothing is written.

use crate::extension::Applied;
use crate::ik::{self, Target};
use crate::kinematics::KinematicModel;
use crate::validate::{Options, load_model};
use nalgebra::{Matrix3, Vector3};
use std::path::Path;

/// Why commands cannot be made; each names the file, the row or the option.
#[derive(Debug, thiserror::Error)]
pub enum CompensateError {
    /// The calibrated model does not load.
    #[error(transparent)]
    Model(Box<crate::validate::ValidateError>),
    /// `extensions.yaml` of the result does not load.
    #[error("{0}")]
    Extensions(String),
    /// The IK finds no joints for the target.
    #[error(
        "no joint solution: {:.4} mm / {:.4} deg from the target",
        .position * 1e3,
        .angle.to_degrees()
    )]
    NoSolution {
        /// Remaining position error (m).
        position: f64,
        /// Remaining orientation error (rad).
        angle: f64,
    },
    /// The extensions fail to correct the joints.
    #[error(transparent)]
    Correct(#[from] kincal_plugin_sdk::PluginError),
    /// The command does not reach the target on the calibrated model (forward check).
    #[error(
        "the command misses the target by {:.4} mm / {:.4} deg on the calibrated model{} \
         (checked by forward kinematics; tolerance {} mm / {:.1e} deg): {}; no commands \
         written",
        .position * 1e3,
        .angle.to_degrees(),
        if *.extensions { " with its extensions" } else { "" },
        MAX_MISS * 1e3,
        MAX_MISS_ANGLE.to_degrees(),
        if *.extensions {
            "the extension correction q + dq(q) cannot be inverted here (the fixed point did not \
             converge: corrections too large or varying too fast with q, e.g. joint harmonics of \
             large amplitude)"
        } else {
            "the inverse kinematics did not reach it"
        }
    )]
    Miss {
        /// Position miss (m).
        position: f64,
        /// Orientation miss (rad).
        angle: f64,
        /// Whether the model has extensions (the fixed point may not converge).
        extensions: bool,
    },
    /// `--tool` is not a TCP offset.
    #[error("--tool {0:?}: not a TCP offset in metres")]
    Tool([f64; 3]),
    /// The `--nominal` file does not load.
    #[error("--nominal {}: {source}", file.display())]
    NominalModel {
        /// The file.
        file: std::path::PathBuf,
        /// Why.
        source: Box<crate::validate::ValidateError>,
    },
    /// The `--nominal` file has no TCP and `--tool` gives none.
    #[error(
        "--nominal {}: the file defines no TCP; give the tool your programs were \
         taught with as --tool X,Y,Z (m, flange frame)",
        file.display()
    )]
    NominalTool {
        /// The file.
        file: std::path::PathBuf,
    },
    /// The `--nominal` file's joints are not the result's.
    #[error(
        "--nominal {}: joints [{}] are not the calibrated model's [{}] (same joints in \
         the same order needed)",
        file.display(),
        .found.join(", "),
        .expected.join(", ")
    )]
    NominalJoints {
        /// The file.
        file: std::path::PathBuf,
        /// Its joints.
        found: Vec<String>,
        /// The result's joints.
        expected: Vec<String>,
    },
    /// `--payload` is not a mass.
    #[error("--payload: {0} kg is not a mass")]
    Payload(f64),
    /// The targets file cannot be read.
    #[error("{file}: {source}")]
    TargetsIo {
        /// The targets file.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The targets file is not CSV (`line`: the row, when known).
    #[error("{file}{}: {source}", .line.map(|l| format!(":{l}")).unwrap_or_default())]
    TargetsCsv {
        /// The targets file.
        file: String,
        /// The line.
        line: Option<usize>,
        /// Cause.
        source: csv::Error,
    },
    /// The columns of the targets file are wrong.
    #[error("{file}: {message}")]
    TargetsColumns {
        /// The targets file.
        file: String,
        /// What is wrong (names the column).
        message: String,
    },
    /// A cell is not a number.
    #[error("{file}:{line}: column `{column}` is not a number")]
    NotANumber {
        /// The targets file.
        file: String,
        /// The line.
        line: usize,
        /// The column.
        column: String,
    },
    /// A row's command cannot be made.
    #[error("{file}:{line}: {source}")]
    Row {
        /// The targets file.
        file: String,
        /// The line.
        line: usize,
        /// Why.
        source: Box<CompensateError>,
    },
}

/// A loaded calibration result.
pub struct Compensator {
    /// Calibrated model.
    pub model: KinematicModel,
    /// Kinematic parameters, then the extension parameters.
    pub x: Vec<f64>,
    /// Model extensions (`extensions.yaml`), if any.
    pub extensions: Option<Applied>,
    /// The extension parameters the calibration marked as not supported by its data
    /// (`status: weak | at_bound | fixed` in `extensions.yaml`): applied as fitted, warned
    /// about ([`crate::extension::marked_parameters`]).
    pub warnings: Vec<String>,
}

/// Fixed-point iterations of `q <- q_link - dq(q)` (a contraction of factor 0.9 reaches
/// 1e-9 rad in 200).
const ITERATIONS: usize = 200;

/// Largest tool position miss of a written command (m): 1 um, a hundredth of what a
/// calibration resolves and far above the IK's own residual (1e-11 m).
pub const MAX_MISS: f64 = 1e-6;

/// Largest tool orientation miss of a written command (rad; 1e-6 rad = 0.2 arcsec).
pub const MAX_MISS_ANGLE: f64 = 1e-6;

/// The position (m) and orientation (rad; of the tool z axis for `axis_only` targets) by
/// which `pose` misses `target`; NaN poses miss by NaN.
pub fn miss(target: &Target, pose: &crate::kinematics::ToolPose) -> (f64, f64) {
    let dp = (pose.position - target.position).norm();
    let angle = if target.axis_only {
        let (z, zt) = (pose.rotation.column(2), target.rotation.column(2));
        z.cross(&zt).norm().atan2(z.dot(&zt))
    } else {
        let m = target.rotation * pose.rotation.transpose();
        ((m.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    };
    (dp, angle)
}

impl Compensator {
    /// Load `calibrated.dh.yaml` (else `calibrated.urdf`) and `extensions.yaml` of `dir`.
    pub fn load(
        dir: &Path,
        base: Option<&str>,
        tip: Option<&str>,
    ) -> Result<Compensator, CompensateError> {
        let dh = dir.join("calibrated.dh.yaml");
        let file = if dh.is_file() {
            dh
        } else {
            dir.join("calibrated.urdf")
        };
        let opts = Options {
            base: base.map(str::to_string),
            tip: tip.map(str::to_string),
            ..Options::default()
        };
        let loaded = load_model(&file, &opts).map_err(|e| CompensateError::Model(Box::new(e)))?;
        let ext = dir.join("extensions.yaml");
        let extensions = |e: String| CompensateError::Extensions(e);
        let warnings = if ext.is_file() {
            crate::extension::marked_parameters(&ext).map_err(|e| extensions(e.to_string()))?
        } else {
            Vec::new()
        };
        let (extensions, x) = if ext.is_file() {
            let urdf = if file.extension().is_some_and(|e| e == "urdf") {
                crate::model::urdf::load_urdf(&file, base, tip).ok()
            } else {
                None
            };
            let (a, x) = crate::extension::load_extensions(
                &ext,
                &loaded.model,
                urdf.as_ref(),
                &loaded.params,
            )
            .map_err(|e| extensions(e.to_string()))?;
            (Some(a), x)
        } else {
            (None, loaded.params.clone())
        };
        Ok(Compensator {
            model: loaded.model,
            x,
            extensions,
            warnings,
        })
    }

    /// The joint command that puts the tool at `target` (IK seeded at `seed`), with a payload
    /// of `payload` kg for the extensions that depend on it.
    pub fn command(
        &self,
        target: &Target,
        seed: &[f64],
        payload: Option<f64>,
    ) -> Result<Vec<f64>, CompensateError> {
        let nk = self.model.n_params();
        let prep = self.model.prepare(&self.x[..nk]);
        let q_link = ik::solve(&prep, &self.model.limits, target, seed).map_err(|e| {
            CompensateError::NoSolution {
                position: e.position,
                angle: e.angle,
            }
        })?;
        let Some(ext) = &self.extensions else {
            return self.checked(target, q_link, payload);
        };
        let mut q = q_link.clone();
        for _ in 0..ITERATIONS {
            let qe =
                ext.correct_rows_with(&self.model, &self.x, "targets", "", &[q.clone()], payload)?;
            let next: Vec<f64> = (0..q.len())
                .map(|j| q_link[j] - (qe[0][j] - q[j]))
                .collect();
            let step = next
                .iter()
                .zip(&q)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            q = next;
            if step < 1e-14 || step.is_nan() {
                break;
            }
        }
        self.checked(target, q, payload)
    }

    /// The tool pose of the calibrated model at the links the command `q` gives (`q + sum
    /// dq(q)` with the extensions and `payload`).
    pub fn reached(
        &self,
        q: &[f64],
        payload: Option<f64>,
    ) -> Result<crate::kinematics::ToolPose, CompensateError> {
        let nk = self.model.n_params();
        let links = match &self.extensions {
            Some(ext) => ext
                .correct_rows_with(&self.model, &self.x, "targets", "", &[q.to_vec()], payload)?
                .remove(0),
            None => q.to_vec(),
        };
        Ok(self.model.prepare(&self.x[..nk]).pose(&links))
    }

    /// `q` if it reaches `target` within [`MAX_MISS`] / [`MAX_MISS_ANGLE`] (forward
    /// kinematics with the extensions), else an error with the miss.
    fn checked(
        &self,
        target: &Target,
        q: Vec<f64>,
        payload: Option<f64>,
    ) -> Result<Vec<f64>, CompensateError> {
        let (dp, da) = miss(target, &self.reached(&q, payload)?);
        if dp <= MAX_MISS && da <= MAX_MISS_ANGLE && q.iter().all(|v| v.is_finite()) {
            return Ok(q);
        }
        Err(CompensateError::Miss {
            position: dp,
            angle: da,
            extensions: self.extensions.is_some(),
        })
    }

    /// The target of a row: `xyz`/`rpy` where given, else the calibrated rigid model's tool
    /// pose at `q`.
    pub fn target(&self, q: &[f64], xyz: Option<[f64; 3]>, rpy: Option<[f64; 3]>) -> Target {
        let nk = self.model.n_params();
        let pose = self.model.prepare(&self.x[..nk]).pose(q);
        let rotation = match rpy {
            Some(r) => *crate::model::chain::iso_from_xyz_rpy([0.0; 3], r)
                .rotation
                .to_rotation_matrix()
                .matrix(),
            None => pose.rotation,
        };
        Target {
            position: xyz.map(Vector3::from).unwrap_or(pose.position),
            rotation: Matrix3::from(rotation),
            axis_only: self.model.dof() < 6,
        }
    }
}

/// The nominal model whose joint targets are to be reached (`kincal compensate --nominal`).
pub struct Nominal {
    /// The model of the file.
    pub model: KinematicModel,
    /// Its parameters (the file's values, TCP set).
    pub params: Vec<f64>,
}

impl Nominal {
    /// Load a robot file (`*.dh.yaml`, `*.urdf`) as the nominal model of a result whose joints
    /// are `joints`: the same joints in the same order, and a TCP from the file or `tool` (m,
    /// flange frame; refused when neither gives one: the flange is not a tool).
    pub fn load(
        file: &Path,
        tool: Option<[f64; 3]>,
        base: Option<&str>,
        tip: Option<&str>,
        joints: &[String],
    ) -> Result<Nominal, CompensateError> {
        if let Some(t) = tool.filter(|t| !t.iter().all(|v| v.is_finite() && v.abs() <= 1e3)) {
            return Err(CompensateError::Tool(t));
        }
        let opts = Options {
            base: base.map(str::to_string),
            tip: tip.map(str::to_string),
            tool: tool.map(Vector3::from),
            ..Options::default()
        };
        let loaded = load_model(file, &opts).map_err(|e| CompensateError::NominalModel {
            file: file.to_path_buf(),
            source: Box::new(e),
        })?;
        if !loaded.file_has_tool && tool.is_none() {
            return Err(CompensateError::NominalTool {
                file: file.to_path_buf(),
            });
        }
        if loaded.model.joint_names != joints {
            return Err(CompensateError::NominalJoints {
                file: file.to_path_buf(),
                found: loaded.model.joint_names.clone(),
                expected: joints.to_vec(),
            });
        }
        Ok(Nominal {
            model: loaded.model,
            params: loaded.params,
        })
    }

    /// The nominal model's tool pose at `q` as a target for `axis_only` arms or full poses.
    pub fn target(&self, q: &[f64], axis_only: bool) -> Target {
        let pose = self.model.prepare(&self.params).pose(q);
        Target {
            position: pose.position,
            rotation: pose.rotation,
            axis_only,
        }
    }
}

/// `kincal compensate`: the joint commands of every row of `targets` as CSV (joint names);
/// rows without `x, y, z` are joint targets of `nominal` when given. See [`run_with_warnings`].
pub fn run(
    dir: &Path,
    targets: &Path,
    payload: Option<f64>,
    base: Option<&str>,
    tip: Option<&str>,
    nominal: Option<(&Path, Option<[f64; 3]>)>,
) -> Result<String, CompensateError> {
    run_with_warnings(dir, targets, payload, base, tip, nominal).map(|(csv, _)| csv)
}

/// [`run`] with the warnings: one per extension parameter the calibration marked as not
/// supported by its data (`status: weak | at_bound | fixed` in `extensions.yaml`). Those are
/// applied as fitted, not skipped: the kinematic parameters of `calibrated.*` were estimated
/// together with exactly these values (a weak one held at its start value, one at its bound
/// at the bound), so dropping one would leave a model the data never saw; the warning says
/// that the command relies on a value the data did not determine.
pub fn run_with_warnings(
    dir: &Path,
    targets: &Path,
    payload: Option<f64>,
    base: Option<&str>,
    tip: Option<&str>,
    nominal: Option<(&Path, Option<[f64; 3]>)>,
) -> Result<(String, Vec<String>), CompensateError> {
    let c = Compensator::load(dir, base, tip)?;
    let nominal = nominal
        .map(|(f, tool)| Nominal::load(f, tool, base, tip, &c.model.joint_names))
        .transpose()?;
    let name = targets.display().to_string();
    let text = crate::input::read_text_bounded(targets, 256 << 20).map_err(|source| {
        CompensateError::TargetsIo {
            file: name.clone(),
            source,
        }
    })?;
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let csv_error = |line: Option<usize>| {
        let file = name.clone();
        move |source| CompensateError::TargetsCsv { file, line, source }
    };
    let header: Vec<String> = (rdr.headers().map_err(csv_error(None))?.iter())
        .map(str::to_string)
        .collect();
    let cols = TargetColumns::find(&header, &c.model.joint_names, &name)?;
    if let Some(p) = payload.filter(|p| !(p.is_finite() && *p >= 0.0)) {
        return Err(CompensateError::Payload(p));
    }
    let mut warnings = c.warnings.clone();
    if let Some(p) = payload {
        let load = (c.extensions.iter())
            .flat_map(|a| &a.list)
            .any(|e| crate::extension::load_dependent(&e.type_name));
        if !load {
            warnings.push(format!(
                "--payload {p} kg: ignored: the calibration in {} has no load-dependent model \
                 extension (an `elastostatic` block in extensions.yaml), so the commands do not \
                 depend on the payload",
                dir.display()
            ));
        }
    }
    let mut out = c.model.joint_names.join(",");
    out.push('\n');
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 2;
        let rec = rec.map_err(csv_error(Some(line)))?;
        let num = |k: usize| -> Result<f64, CompensateError> {
            rec.get(k)
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| CompensateError::NotANumber {
                    file: name.clone(),
                    line,
                    column: header[k].clone(),
                })
        };
        let q: Vec<f64> = cols
            .joints
            .iter()
            .map(|&k| num(k))
            .collect::<Result<_, _>>()?;
        let three = |c: Option<[usize; 3]>| -> Result<Option<[f64; 3]>, CompensateError> {
            c.map(|c| Ok([num(c[0])?, num(c[1])?, num(c[2])?]))
                .transpose()
        };
        let (pos, ang) = (three(cols.xyz)?, three(cols.rpy)?);
        let target = match (&nominal, pos) {
            (Some(n), None) => {
                let mut t = n.target(&q, c.model.dof() < 6);
                if let Some(r) = ang {
                    t.rotation = c.target(&q, None, Some(r)).rotation;
                }
                t
            }
            _ => c.target(&q, pos, ang),
        };
        let cmd = (c.command(&target, &q, payload)).map_err(|e| CompensateError::Row {
            file: name.clone(),
            line,
            source: Box::new(e),
        })?;
        let cells: Vec<String> = cmd.iter().map(|v| format!("{v:.12}")).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    Ok((out, warnings))
}

/// The columns of a targets file: one per joint, and `x, y, z` / `roll, pitch, yaw` when
/// given (all three of each or none).
struct TargetColumns {
    joints: Vec<usize>,
    xyz: Option<[usize; 3]>,
    rpy: Option<[usize; 3]>,
}

impl TargetColumns {
    /// The columns of `header` (of the targets file `file`).
    fn find(
        header: &[String],
        joint_names: &[String],
        file: &str,
    ) -> Result<TargetColumns, CompensateError> {
        let bad = |message: String| CompensateError::TargetsColumns {
            file: file.into(),
            message,
        };
        // Every column read must be there once: a repeated one would be read from its first
        // copy.
        let col = |n: &str| {
            let mut at = (header.iter().enumerate())
                .filter(|(_, h)| *h == n)
                .map(|(i, _)| i);
            match (at.next(), at.next()) {
                (Some(_), Some(_)) => Err(bad(format!(
                    "column `{}` appears more than once in the header (which one is meant?)",
                    crate::input::shorten(n)
                ))),
                (first, _) => Ok(first),
            }
        };
        let joints: Vec<usize> = (joint_names.iter())
            .map(|j| col(j)?.ok_or_else(|| bad(format!("no column `{j}` (one per joint)"))))
            .collect::<Result<_, _>>()?;
        // A position or orientation target needs all three of its columns: with one missing
        // the rows would silently become joint targets.
        let triple = |keys: [&str; 3], what: &str| {
            let found = [col(keys[0])?, col(keys[1])?, col(keys[2])?];
            match found {
                [Some(a), Some(b), Some(d)] => Ok(Some([a, b, d])),
                [None, None, None] => Ok(None),
                _ => {
                    let list = |have: bool| {
                        (0..3)
                            .filter(|&i| found[i].is_some() == have)
                            .map(|i| format!("`{}`", keys[i]))
                            .collect::<Vec<_>>()
                            .join(", ")
                    };
                    Err(bad(format!(
                        "has column {} but no {}: a {what} target needs all of {} (or none \
                         of them for joint targets)",
                        list(true),
                        list(false),
                        keys.join(", ")
                    )))
                }
            }
        };
        Ok(TargetColumns {
            joints,
            xyz: triple(["x", "y", "z"], "position (m, base frame)")?,
            rpy: triple(["roll", "pitch", "yaw"], "orientation (rad)")?,
        })
    }
}
