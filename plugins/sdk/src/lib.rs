//! The measurement-plugin SDK of kincal.
//!
//! A *measurement* turns rows of data plus the modelled tool pose of every row (and the
//! Jacobian of that pose with respect to the kinematic parameters) into residuals and their
//! Jacobians. It may add parameters of its own (e.g. a tracker frame) and declares the
//! transformations of the whole robot it is blind to (its *gauge*).
//!
//! This is the only trait a plugin author has to learn: [`Measurement`], created by a
//! [`MeasurementFactory`] from the plugin's own config block and its data table. The second
//! plugin kind, a [`ModelExtension`] (a non-geometric correction of the joint values, e.g.
//! joint compliance), is described in [`extension`].
//!
//! Everything crossing this interface is plain data (slices of `f64`, strings), so the same
//! trait is served through the versioned C ABI for dynamic plugins ([`abi`]): a third-party
//! plugin is a `cdylib` that implements these traits and calls [`export_plugin!`] once.
#![warn(missing_docs)]
#![deny(unsafe_code)]

pub mod abi;
mod abi_base;
pub mod abi_extension;
mod abi_glue;
pub mod extension;
pub mod geometry;
pub mod table;
pub mod testing;

pub use table::{Origin, Origins, Series};

pub use extension::{
    ExtensionOutput, ExtensionRows, Inertial, JointType, LinkBody, ModelExtension,
    ModelExtensionFactory, ModelInfo,
};

use std::collections::BTreeMap;

/// Major version of the plugin interface. A plugin built against another major is refused.
pub const ABI_MAJOR: u32 = 1;
/// Minor version of the plugin interface (additions only; 1: model extensions,
/// [`abi_extension`]; 2: measurement blocks, [`abi::PluginVTableBlocks`]).
pub const ABI_MINOR: u32 = 2;

/// Errors a measurement reports to the host.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PluginError {
    /// The measurement's config block is wrong (the key is named in the message).
    #[error("config: {0}")]
    Config(String),
    /// The data cannot be used (the row or series is named in the message).
    #[error("data: {0}")]
    Data(String),
    /// Anything else.
    #[error("{0}")]
    Other(String),
}

impl PluginError {
    /// The key a config error names and the rest of its message: a [`PluginError::Config`]
    /// message starts with the key in backticks (as [`config_f64`] and [`config_str`] write it,
    /// and as every plugin should: "`lost_motion` must be > 0, got -1"), and the host reports
    /// it as `measurements[i].lost_motion: must be > 0, got -1`. `None` for other errors and for
    /// a config message that does not start with a key.
    pub fn config_key(&self) -> Option<(&str, &str)> {
        let PluginError::Config(m) = self else {
            return None;
        };
        let m = m.strip_prefix('`')?;
        let end = m.find('`')?;
        let (key, rest) = (&m[..end], &m[end + 1..]);
        let ok = !key.is_empty()
            && key
                .chars()
                .all(|c| c.is_alphanumeric() || "_.-[]".contains(c));
        ok.then(|| (key, rest.trim_start_matches([':', ' '])))
    }
}

/// Rigid transformations of the whole robot (and of everything it measures) to which a
/// measurement type is blind. A freedom is a gauge of a run only if every measurement of
/// the run is blind to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Gauge {
    /// Blind to a translation of the base.
    pub translation: bool,
    /// Blind to a rotation of the base.
    pub rotation: bool,
    /// Blind to a uniform scale of all lengths.
    pub scale: bool,
}

impl Gauge {
    /// No blindness at all (e.g. a measurement in a known external frame).
    pub const NONE: Gauge = Gauge {
        translation: false,
        rotation: false,
        scale: false,
    };
    /// Blind to any rigid motion of the base (e.g. a distance between points).
    pub const RIGID: Gauge = Gauge {
        translation: true,
        rotation: true,
        scale: false,
    };
    /// Blind to rigid motion and to uniform scale (a pure point-coincidence constraint).
    pub const SIMILARITY: Gauge = Gauge {
        translation: true,
        rotation: true,
        scale: true,
    };

    /// The freedoms both measurements are blind to.
    pub fn intersect(self, other: Gauge) -> Gauge {
        Gauge {
            translation: self.translation && other.translation,
            rotation: self.rotation && other.rotation,
            scale: self.scale && other.scale,
        }
    }
}

/// Physical unit of a parameter (internally everything is SI).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// Metre.
    Metre,
    /// Radian.
    Radian,
    /// Radian per newton-metre (joint compliance).
    RadianPerNewtonMetre,
    /// Dimensionless.
    One,
    /// Pixel (image coordinates and camera intrinsics: focal lengths, principal point).
    Pixel,
}

impl Unit {
    /// The unit's symbol as written in reports.
    pub fn symbol(self) -> &'static str {
        match self {
            Unit::Metre => "m",
            Unit::Radian => "rad",
            Unit::RadianPerNewtonMetre => "rad/(N*m)",
            Unit::One => "1",
            Unit::Pixel => "px",
        }
    }
}

/// How the six parameters `<prefix>x|y|z|roll|pitch|yaw` of an [`OwnFrame`] place their
/// frame (`R = Rz(yaw) Ry(pitch) Rx(roll)`, URDF rpy; `T = (R, (x, y, z))`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameRole {
    /// The robot base in the measuring system's frame: `p_frame = T p_base` (a tracker's or a
    /// pose measurement's frame). Absorbs a rigid motion of the whole robot.
    BaseInMeasuring,
    /// A frame fixed in the cell, given in the base frame: `p_base = T p_frame` (the camera of
    /// an eye-to-hand camera, the target of an eye-in-hand one). Absorbs a rigid motion of the
    /// whole robot.
    InBase,
    /// A frame on the tip link, given in the tip frame (DH frame n): `p_tip = T p_frame` (the
    /// camera of an eye-in-hand camera, a pose marker, the target of an eye-to-hand camera).
    InTip,
}

/// A frame a measurement estimates among its own parameters ([`Measurement::frames`]): the six
/// parameters `<prefix>x, <prefix>y, <prefix>z, <prefix>roll, <prefix>pitch, <prefix>yaw` (inside
/// the measurement's own prefix: the run names them `<measurement>.<prefix>x`, ...).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OwnFrame {
    /// The prefix of the six parameters: `""`, `"target."`, `"marker."`.
    pub prefix: String,
    /// How the parameters place the frame.
    pub role: FrameRole,
    /// The URDF link to export the frame as (e.g. `<name>_optical_frame`), if any: a child of
    /// the tip link for [`FrameRole::InTip`], of the base link for [`FrameRole::InBase`].
    pub link: Option<String>,
}

/// A parameter a measurement adds to the run (named `<measurement>.<name>` by the host).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// Name inside the measurement, e.g. `x` or `plane.nx`.
    pub name: String,
    /// Unit.
    pub unit: Unit,
    /// Nominal (starting) value.
    pub nominal: f64,
    /// Optional bounds `[lo, hi]` the parameter must stay within.
    pub bounds: Option<(f64, f64)>,
}

/// The data rows of one measurement, as the host read them.
///
/// `joints` are in the model's joint order (SI units); numeric extra columns (e.g. `x`, `y`,
/// `z`, `payload`) are converted to SI by the host where their unit is known; `series` holds
/// the series label of each row (empty when the file has none).
///
/// `origin` and `series` are compact columns (a few bytes per row, [`table`]):
/// `table.origin.get(r)` displays as `file:line`, `table.series.get(r)` is the label as
/// `&str`; both have `len`, `iter` and `push`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// Number of rows.
    pub rows: usize,
    /// Row provenance for messages, e.g. `data/probe.csv:12`.
    pub origin: Origins,
    /// Series label of every row (empty if not given).
    pub series: Series,
    /// Other numeric columns by name.
    pub columns: BTreeMap<String, Vec<f64>>,
    /// Text label columns other than `series` by name (`target`: the target of a tracker
    /// row; `pose`: rows of one robot pose, from a `pose` or `group` column or runs of equal
    /// joints), each empty or one label per row. A
    /// Rust-side addition: the C ABI carries no label columns, so dynamic plugins see none.
    pub labels: BTreeMap<String, Series>,
}

impl Table {
    /// The distinct series labels in order of first appearance, with the rows of each.
    pub fn groups(&self) -> Vec<(String, Vec<usize>)> {
        // the labels are already numbered in order of first appearance: linear in the rows
        let mut out: Vec<(String, Vec<usize>)> = (self.series.labels().iter())
            .map(|l| (l.clone(), Vec::new()))
            .collect();
        for (i, &g) in self.series.label_indices().iter().enumerate() {
            out[g as usize].1.push(i);
        }
        out
    }

    /// A label column (`target`, `group`, ...) if the data has it.
    pub fn label(&self, name: &str) -> Option<&Series> {
        self.labels.get(name).filter(|s| !s.is_empty())
    }

    /// A numeric column, or a data error naming it.
    pub fn column(&self, name: &str) -> Result<&[f64], PluginError> {
        self.columns
            .get(name)
            .map(|v| v.as_slice())
            .ok_or_else(|| PluginError::Data(format!("column `{name}` is missing")))
    }
}

/// The modelled tool pose of every row of a measurement, with its Jacobian with respect to
/// the `n_kin` kinematic parameters of the run.
///
/// Layouts: `position[r]` is the tool point of row `r` in the base frame; `rotation[r]` the
/// tool orientation, column-major 3x3; `dpos[(r * 3 + c) * n_kin + k]` = d position_c / d p_k;
/// `drot` likewise, the angular Jacobian (world-frame rotation vector) of the tool frame.
#[derive(Debug, Clone, Copy)]
pub struct Poses<'a> {
    /// Number of rows.
    pub rows: usize,
    /// Number of kinematic parameters (columns of the pose Jacobians).
    pub n_kin: usize,
    /// Tool points.
    pub position: &'a [[f64; 3]],
    /// Tool orientations, column-major.
    pub rotation: &'a [[f64; 9]],
    /// Position Jacobians (empty when not requested).
    pub dpos: &'a [f64],
    /// Angular Jacobians (empty when not requested).
    pub drot: &'a [f64],
}

/// Where a measurement writes residuals and Jacobians.
///
/// `jac_kin` is `residual_count x n_kin` row-major and `jac_own` is
/// `residual_count x own_params().len()` row-major; both are `None` when only residuals are
/// wanted. The buffers arrive zeroed.
pub struct Output<'a> {
    /// Residuals.
    pub residuals: &'a mut [f64],
    /// Jacobian with respect to the kinematic parameters.
    pub jac_kin: Option<&'a mut [f64]>,
    /// Jacobian with respect to the measurement's own parameters.
    pub jac_own: Option<&'a mut [f64]>,
}

/// The noise the repeated shots of a measurement show ([`Measurement::repeat_scatter`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scatter {
    /// Per-coordinate standard deviation of one residual of the measurement (residual units:
    /// the pooled standard deviation of a single shot about its pose's mean, divided by the
    /// square root of the shots averaged into a residual; RMS over the residuals where the
    /// counts differ).
    pub sigma: f64,
    /// Per-coordinate standard deviation of a single shot (residual units).
    pub shot_sigma: f64,
    /// Degrees of freedom of the pooled estimate (coordinates minus one mean per averaged
    /// point and coordinate).
    pub dof: usize,
    /// Residual points that average more than one shot.
    pub averaged: usize,
    /// Shots in all.
    pub shots: usize,
}

/// A group of residuals reported together (one series, one distance...).
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualGroup {
    /// Label, e.g. the series name.
    pub name: String,
    /// The data rows of the group.
    pub rows: Vec<usize>,
    /// The residual indices of the group, `start..end`.
    pub residuals: std::ops::Range<usize>,
    /// How many residuals make one "point" (3 for point residuals, 1 for scalars).
    pub stride: usize,
}

/// An independent block of a measurement ([`Measurement::blocks`]): its residuals (and their
/// Jacobian rows) depend only on the poses of its data rows and on the own parameters.
///
/// A probe-point series, a fixed number of consecutive tracker rows, the two series of a
/// distance: the host evaluates the blocks of a large measurement in parallel work units,
/// filling the poses of only the rows of a unit, so neither the poses of every row nor the
/// whole Jacobian of the measurement are ever held at once.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    /// The data rows whose poses the block reads, in the order
    /// [`Measurement::evaluate_block`] receives them (indices into the measurement's rows; a
    /// row may belong to several blocks).
    pub rows: Vec<usize>,
    /// The residual indices of the block, `start..end`.
    pub residuals: std::ops::Range<usize>,
}

/// The first rule of [`Measurement::blocks`] a list of blocks breaks ([`Block::check_cover`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BlockError {
    /// A block does not start where the one before ends (or ends before it starts).
    #[error("block {block}: residuals {residuals:?} do not follow residual {next}")]
    Gap {
        /// Index of the block.
        block: usize,
        /// Its residual range.
        residuals: std::ops::Range<usize>,
        /// Where it should start.
        next: usize,
    },
    /// A block names a row outside the table.
    #[error("block {block}: row {row} is not below {rows}")]
    Row {
        /// Index of the block.
        block: usize,
        /// The row.
        row: usize,
        /// Rows of the table.
        rows: usize,
    },
    /// The blocks do not end at the residual count.
    #[error("the blocks end at residual {end}, not at {residuals}")]
    End {
        /// Where the last block ends.
        end: usize,
        /// The residual count.
        residuals: usize,
    },
}

impl From<BlockError> for PluginError {
    fn from(e: BlockError) -> PluginError {
        PluginError::Other(e.to_string())
    }
}

impl Block {
    /// Check that `blocks` follow the rules of [`Measurement::blocks`] for a measurement of
    /// `residuals` residuals and `rows` data rows; the error is the first broken rule.
    pub fn check_cover(blocks: &[Block], residuals: usize, rows: usize) -> Result<(), BlockError> {
        let mut next = 0;
        for (i, b) in blocks.iter().enumerate() {
            if b.residuals.start != next || b.residuals.end < b.residuals.start {
                return Err(BlockError::Gap {
                    block: i,
                    residuals: b.residuals.clone(),
                    next,
                });
            }
            if let Some(&r) = b.rows.iter().find(|&&r| r >= rows) {
                return Err(BlockError::Row {
                    block: i,
                    row: r,
                    rows,
                });
            }
            next = b.residuals.end;
        }
        if next != residuals {
            return Err(BlockError::End {
                end: next,
                residuals,
            });
        }
        Ok(())
    }
}

/// Evaluate `m` at `poses` (every row, with or without Jacobians) block by block through
/// [`Measurement::evaluate_block`], each block seeing the poses of its rows only, into the
/// whole-measurement `out` (zeroed): the reference of what a host does with the blocks, to
/// test `evaluate_block` against [`Measurement::evaluate`].
pub fn evaluate_by_blocks(
    m: &dyn Measurement,
    poses: &Poses<'_>,
    own: &[f64],
    mut out: Output<'_>,
) -> Result<(), PluginError> {
    let blocks = m.blocks();
    Block::check_cover(&blocks, m.residual_count(), poses.rows)?;
    let nk = poses.n_kin;
    let no = own.len();
    let w = 3 * nk;
    for (bi, b) in blocks.iter().enumerate() {
        let position: Vec<[f64; 3]> = b.rows.iter().map(|&r| poses.position[r]).collect();
        let rotation: Vec<[f64; 9]> = b.rows.iter().map(|&r| poses.rotation[r]).collect();
        let gather = |d: &[f64]| -> Vec<f64> {
            if d.is_empty() {
                return Vec::new();
            }
            (b.rows.iter())
                .flat_map(|&r| d[r * w..(r + 1) * w].iter().copied())
                .collect()
        };
        let (dpos, drot) = (gather(poses.dpos), gather(poses.drot));
        let sub = Poses {
            rows: b.rows.len(),
            n_kin: nk,
            position: &position,
            rotation: &rotation,
            dpos: &dpos,
            drot: &drot,
        };
        let (s, e) = (b.residuals.start, b.residuals.end);
        m.evaluate_block(
            bi,
            &sub,
            own,
            Output {
                residuals: &mut out.residuals[s..e],
                jac_kin: out.jac_kin.as_deref_mut().map(|j| &mut j[s * nk..e * nk]),
                jac_own: out.jac_own.as_deref_mut().map(|j| &mut j[s * no..e * no]),
            },
        )?;
    }
    Ok(())
}

/// A configured measurement: its data, its parameters, its residuals.
pub trait Measurement: Send + Sync {
    /// Transformations of the robot this measurement cannot see.
    fn gauge(&self) -> Gauge;

    /// Parameters this measurement adds (may be empty).
    fn own_params(&self) -> Vec<ParamSpec> {
        Vec::new()
    }

    /// Number of residuals.
    fn residual_count(&self) -> usize;

    /// Number of statistically independent residuals (degrees of freedom before fitting),
    /// used for the residual variance; default: the residual count.
    fn dof(&self) -> usize {
        self.residual_count()
    }

    /// Residual groups for reports (default: one group with everything).
    fn groups(&self) -> Vec<ResidualGroup> {
        Vec::new()
    }

    /// Starting values of the own parameters from the modelled poses (closed-form
    /// initialisation); the default keeps the nominal values.
    fn initial_own(&self, _poses: &Poses<'_>, nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        Ok(nominal.to_vec())
    }

    /// Closed-form correction of the TCP start, for measurements that see the target offset
    /// (e.g. a tracker): the offset (m, in the tool frame) to add to the modelled TCP, or
    /// `None` (the default) if this measurement cannot tell. The host asks when the config's
    /// `tool.init` is `pivot` (the default without `tool.xyz`) and no probe-point data exist.
    fn initial_tool(&self, _poses: &Poses<'_>) -> Result<Option<[f64; 3]>, PluginError> {
        Ok(None)
    }

    /// Check that the data can determine what this measurement needs at the given poses
    /// (e.g. varied orientations); the default accepts everything.
    fn check(&self, _poses: &Poses<'_>) -> Result<(), PluginError> {
        Ok(())
    }

    /// [`Measurement::check`] of block `block` of [`Measurement::blocks`] alone, at the poses
    /// of its [`Block::rows`] (in that order, as [`Measurement::evaluate_block`] gets them), for
    /// a measurement whose check looks at each block on its own: `Some(result)`, and the
    /// blocks' results together must be what [`Measurement::check`] says (its error: the one
    /// of the first failing block). `None` (the default): the check needs every row at once
    /// and the host calls [`Measurement::check`] with the poses of every row. The host checks
    /// block by block where the poses of every row would take much memory (a Rust-side
    /// addition; the C ABI is unchanged and dynamic plugins keep the default).
    fn check_block(&self, _block: usize, _poses: &Poses<'_>) -> Option<Result<(), PluginError>> {
        None
    }

    /// Whether [`Measurement::evaluate`] reads the angular Jacobians `Poses::drot` (default:
    /// yes). A measurement of tool points only may return `false`: the host then passes
    /// `drot` empty and saves `3 n_kin` numbers per row (a Rust-side addition; the C ABI is
    /// unchanged and dynamic plugins keep the default).
    fn uses_rotation_jacobian(&self) -> bool {
        true
    }

    /// Whether the poses this measurement gets are of the TCP (default: yes, the tool point
    /// `tool.*` on the tip link). `false`: the host passes the poses of the tip frame itself
    /// (the TCP is not applied, and the Jacobian columns of `tool.x|y|z` are zero), for a
    /// measurement that carries its own offsets on the tip link (a tracker with several
    /// targets, a 6D marker, a camera). A Rust-side addition: the C ABI is unchanged and
    /// dynamic plugins keep the default.
    fn uses_tool(&self) -> bool {
        true
    }

    /// The scatter of repeated shots, for a measurement that averages several shots of one
    /// target at one pose into one residual (rows sharing a `pose` label): the noise estimate
    /// the shots give, or `None` (the default: no repeated shots). A Rust-side addition.
    fn repeat_scatter(&self) -> Option<Scatter> {
        None
    }

    /// How the residuals of the report group `group` (an index into
    /// [`Measurement::groups`]) read in physical units: a residual divided by `.0` is in unit
    /// `.1` (default: `(weight, Metre)` with weight 1: residuals are lengths in metres). A pose
    /// measurement whose orientation residuals are radians scaled to metres answers
    /// `(scale, Radian)` for that group. A Rust-side addition.
    fn group_unit(&self, _group: usize) -> (f64, Unit) {
        (1.0, Unit::Metre)
    }

    /// The frames among the own parameters ([`OwnFrame`]): the host's identifiability analysis
    /// enters the [`FrameRole::BaseInMeasuring`] and [`FrameRole::InBase`] frames first (they
    /// absorb a rigid motion of the whole robot), exports name them. The default: one
    /// [`FrameRole::BaseInMeasuring`] frame with the prefix `""` for a measurement that sees the
    /// base pose (its [`Measurement::gauge`] has neither a translation nor a rotation), none
    /// otherwise (the host uses a frame only if the measurement owns its six parameters). A
    /// Rust-side addition: the C ABI is unchanged and dynamic plugins keep the default.
    fn frames(&self) -> Vec<OwnFrame> {
        let g = self.gauge();
        if g.translation || g.rotation {
            Vec::new()
        } else {
            vec![OwnFrame {
                prefix: String::new(),
                role: FrameRole::BaseInMeasuring,
                link: None,
            }]
        }
    }

    /// The noise of one residual this measurement states itself (residual units: e.g. a
    /// camera's `pixel_sigma` times its weight), the host's noise of the measurement when the
    /// config gives no `noise:`; `None` (the default): the measurement states none. A Rust-side
    /// addition: the C ABI is unchanged and dynamic plugins keep the default.
    fn noise_hint(&self) -> Option<f64> {
        None
    }

    /// Evaluate residuals (and, where asked, Jacobians) at the given poses and own parameters.
    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError>;

    /// The independent blocks of the residuals, or empty (the default): the measurement is
    /// evaluated whole by [`Measurement::evaluate`].
    ///
    /// Blocks are listed in residual order and cover the residuals exactly: the first starts
    /// at 0, each starts where the one before ends, the last ends at
    /// [`Measurement::residual_count`]; every row index is below the table's row count. The
    /// residuals and Jacobian rows of a block may depend only on the poses of its
    /// [`Block::rows`] and on the own parameters, and [`Measurement::evaluate_block`] must give
    /// what [`Measurement::evaluate`] writes into the block's residual range. The host asks
    /// once, when the problem is assembled, and evaluates large measurements block by block
    /// (in parallel, with bounded memory); blocks that break these rules are ignored (the
    /// measurement is evaluated whole). Dynamic plugins carry them through the C ABI since
    /// 1.2 ([`abi::PluginVTableBlocks`]); plugins of older minors are evaluated whole.
    fn blocks(&self) -> Vec<Block> {
        Vec::new()
    }

    /// Evaluate block `block` (an index into [`Measurement::blocks`]) alone: `poses` holds the
    /// poses of the block's rows only, row `i` being data row `blocks()[block].rows[i]`, and
    /// `out` is sized for the block's residuals (`residuals.len()` residuals, Jacobian rows
    /// likewise, zeroed). Called only on measurements that declare blocks; the default is an
    /// error.
    fn evaluate_block(
        &self,
        block: usize,
        _poses: &Poses<'_>,
        _own: &[f64],
        _out: Output<'_>,
    ) -> Result<(), PluginError> {
        Err(PluginError::Other(format!(
            "evaluate_block({block}): this measurement declares no blocks"
        )))
    }

    /// The criterion of this measurement from its residuals (default: sum of squares).
    fn criterion(&self, residuals: &[f64]) -> f64 {
        residuals.iter().map(|r| r * r).sum()
    }
}

/// The key of a measurement's config block under which the host passes the directory that
/// relative paths in the block are relative to (the run config's directory; a string), e.g.
/// for a target's point list ([`MeasurementFactory::create`]). Not a user key.
pub const BASE_DIR: &str = "base_dir";

/// Creates measurements of one type from their config block and data.
pub trait MeasurementFactory: Send + Sync {
    /// Type name used in configs (`type: probe-point`).
    fn type_name(&self) -> &str;
    /// Version of the plugin.
    fn version(&self) -> &str;
    /// Config keys the plugin accepts in its block, beyond the host's own
    /// (`name`, `type`, `file`, `series`, `angle_unit`, `length_unit`, ...).
    fn config_keys(&self) -> &[&str];
    /// Names of the parameters a measurement of this type adds (inside the measurement's
    /// prefix; patterns like `<joint>.compliance` allowed), for listings (`kincal plugins`).
    fn parameters(&self) -> &[&str] {
        &[]
    }
    /// Build a measurement from its config block (a JSON object) and its rows. The host adds
    /// the key [`BASE_DIR`] to the block: the directory against which relative paths of the
    /// plugin's own keys are resolved (the run config's).
    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError>;
}

/// Read a number from a config block, with a clear error naming the key.
pub fn config_f64(config: &serde_json::Value, key: &str) -> Result<Option<f64>, PluginError> {
    match config.get(key) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => v
            .as_f64()
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| {
                PluginError::Config(format!("`{key}` must be a finite number, got {v}"))
            }),
    }
}

/// Read a string from a config block, with a clear error naming the key.
pub fn config_str<'a>(
    config: &'a serde_json::Value,
    key: &str,
) -> Result<Option<&'a str>, PluginError> {
    match config.get(key) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => v
            .as_str()
            .map(Some)
            .ok_or_else(|| PluginError::Config(format!("`{key}` must be a string, got {v}"))),
    }
}

/// Export a [`MeasurementFactory`] (a type implementing `Default`) as a kincal plugin: this
/// defines the C entry symbol [`abi::ENTRY_SYMBOL`] returning the factory's vtable. Put it once in
/// the root of a `cdylib` crate. `export_plugin!(extension: E)` exports a
/// [`crate::ModelExtensionFactory`] instead (entry
/// [`crate::abi_extension::EXTENSION_ENTRY_SYMBOL`]), `export_plugin!(measurement: F,
/// extension: E)` both:
///
/// ```ignore
/// #[derive(Default)]
/// pub struct MyFactory;
/// impl kincal_plugin_sdk::MeasurementFactory for MyFactory { /* ... */ }
/// kincal_plugin_sdk::export_plugin!(MyFactory);
/// ```
#[macro_export]
macro_rules! export_plugin {
    (measurement: $factory:ty, extension: $ext:ty) => {
        $crate::export_plugin!(measurement: $factory);
        $crate::export_plugin!(extension: $ext);
    };
    (measurement: $factory:ty) => {
        $crate::export_plugin!($factory);
    };
    (extension: $ext:ty) => {
        /// The kincal model-extension entry point (ABI 1.1).
        #[unsafe(no_mangle)]
        pub extern "C" fn kincal_extension_entry_v1()
        -> *const $crate::abi_extension::ExtensionVTable {
            static VTABLE: $crate::abi_extension::ExtensionVTable =
                $crate::abi_extension::ExtensionExports::<$ext>::VTABLE;
            &VTABLE
        }
    };
    ($factory:ty) => {
        /// The kincal plugin entry point (ABI major 1).
        #[unsafe(no_mangle)]
        pub extern "C" fn kincal_plugin_entry_v1() -> *const $crate::abi::PluginVTable {
            static VTABLE: $crate::abi::PluginVTableBlocks =
                $crate::abi::Exports::<$factory>::VTABLE;
            // the whole table's address (its first field is the 1.0 table)
            (&raw const VTABLE).cast::<$crate::abi::PluginVTable>()
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_error_names_its_key_and_the_rest_of_the_message() {
        let c = |m: &str| PluginError::Config(m.into());
        let bad = config_f64(&serde_json::json!({"payload": "x"}), "payload").unwrap_err();
        assert_eq!(
            bad.config_key(),
            Some(("payload", "must be a finite number, got \"x\""))
        );
        assert_eq!(
            c("`series_payload.p0`: no series").config_key(),
            Some(("series_payload.p0", "no series"))
        );
        assert_eq!(
            c("`joints`: `j9` is not a joint").config_key(),
            Some(("joints", "`j9` is not a joint"))
        );
        // no key first, a quoted phrase, or not a config error: no key
        assert_eq!(c("the block is empty").config_key(), None);
        assert_eq!(c("`a b` is wrong").config_key(), None);
        assert_eq!(c("``").config_key(), None);
        assert_eq!(PluginError::Data("`x` bad".into()).config_key(), None);
    }

    #[test]
    fn groups_keep_first_appearance_order_and_every_row() {
        let labels = ["b", "a", "b", "c", "a", "b"];
        let t = Table {
            rows: labels.len(),
            series: labels.iter().collect(),
            ..Table::default()
        };
        assert_eq!(
            t.groups(),
            vec![
                ("b".to_string(), vec![0, 2, 5]),
                ("a".to_string(), vec![1, 4]),
                ("c".to_string(), vec![3]),
            ]
        );
        // many series: linear (this would take minutes with a linear search per row)
        let n = 200_000;
        let t = Table {
            rows: n,
            series: (0..n).map(|i| format!("s{}", i / 2)).collect(),
            origin: (0..n).map(|i| format!("f.csv:{}", i + 1)).collect(),
            ..Table::default()
        };
        let g = t.groups();
        assert_eq!(g.len(), n / 2);
        assert_eq!(
            g[n / 2 - 1],
            (format!("s{}", n / 2 - 1), vec![n - 2, n - 1])
        );
    }
}
