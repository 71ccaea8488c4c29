//! `tracker`: measured 3D positions of targets on the tool in an external frame (a laser
//! tracker with one or several reflectors, a motion-capture system).
//!
//! # Data
//! Rows with the joint vector and the measured target position `x, y, z` (columns of the
//! [`Table`], metres after the host's `length_unit` conversion) in the tracker frame; two
//! optional label columns ([`Table::label`]):
//! - `target`: which target a row sighted (several targets on the tool; a pose may miss
//!   some). Labels name parameters, so they are `[A-Za-z0-9_-]+`.
//! - `pose`: rows taken at one robot pose. The repeated shots of one target at one pose (one
//!   target: the rows of one pose) are averaged into one residual point, which uses the pose
//!   of the first of them; their scatter is reported ([`Measurement::repeat_scatter`]).
//!   Without it every row is a residual point of its own.
//!
//! # Single target (no `target` column: as before)
//! The target is the TCP: its offset on the flange is `tool.x|y|z`, a kinematic parameter,
//! and the poses are of the TCP. Own parameters (named `<measurement>.x|y|z|roll|pitch|yaw`
//! by the host): the pose of the robot base in the tracker frame, `T = (R, t)`, with
//! `t = (x, y, z)` and `R = Rz(yaw) Ry(pitch) Rx(roll)` (URDF rpy convention). The residual of
//! a point is, in the tracker frame,
//!
//! `r = w (R p + t - m)`   (m, `w` the config's `weight`, default 1)
//!
//! with `p` the modelled tool point in the base frame and `m` the measured point.
//! `initial_own` starts from the closed-form best rigid alignment (Kabsch without scale) of
//! the nominal tool points onto the measured points, alternated with the least-squares
//! correction of the TCP ([`initial_frame`]), which `initial_tool` offers the host.
//!
//! # Several targets (a `target` column)
//! One shared frame and one offset per target: own parameters `x, y, z, roll, pitch, yaw` (the
//! frame, as above) then `<target>.x|y|z` per target in order of first appearance, the
//! target's position in the tip frame (m). The tracker does not use `tool.*`
//! ([`Measurement::uses_tool`] is false): the host passes poses of the tip frame `(F_p, F_R)`,
//! and a sighting of target `j` has the residual
//!
//! `r = w (R (F_p + F_R d_j) + t - m)`.
//!
//! Its kinematic Jacobian goes through both the position and the angular Jacobian of the tip.
//! `initial_own` starts in closed form from `d_j = 0` ([`initial_targets`]: Kabsch of the
//! modelled target points alternated with the linear least squares in `t, d_1..d_k`, then
//! Gauss-Newton), exact for exact data whatever the frame. Each target must be seen in at
//! least 3 poses, and `check` refuses a target whose sightings do not turn the tool (its
//! offset would not be observable apart from the frame translation).
//!
//! # Residual groups, blocks, gauge
//! One report group of points (stride 3) per target, named by its label (one target: one
//! group `tracker`); group rows are the pose row of each point. The residual points are
//! evaluated in independent blocks of [`BLOCK_ROWS`] points. Every parameterisation is minimal
//! with an exact analytic Jacobian; like every Euler-angle set it is singular at
//! `pitch = +-90 deg` (the tracker's z axis lying in the base's xy plane).
//!
//! Gauge: [`Gauge::NONE`]. Lengths are measured, so the scale is observable; a rigid motion
//! of the base is absorbed *exactly* by the frame parameters, which the identifiability
//! analysis sees as an exact redundancy (stage 2) and reports. At the other end of the chain
//! the offsets play the part of the TCP: with one target `tool.*` absorbs a translation of
//! the tip frame; with several the offsets absorb any rigid change of the tip frame (moving
//! it moves every target alike; turning it by `Q` is undone by `d_j -> Q^T d_j`), so the
//! kinematic parameters that only move the tip frame are redundant with them, which the
//! identifiability analysis sees and reports the same way.
#![warn(missing_docs)]

mod data;
mod eval;
mod frame;
#[cfg(test)]
mod tests;

pub use data::{MIN_POSES, Sightings, sightings, valid_segment};
pub use frame::{Frame, initial_frame, initial_targets, kabsch, rotation_rpy};

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses,
    ResidualGroup, Scatter, Table, Unit, config_f64,
};
use nalgebra::{Matrix3, Rotation3, Vector3};

use eval::{Points, multi_into, single_into};

/// Names of the frame parameters, in order.
pub const PARAMS: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// The parameters of the type for listings (`<target>`: each target's label).
const LISTED: [&str; 9] = [
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "yaw",
    "<target>.x",
    "<target>.y",
    "<target>.z",
];

/// Rows per block of [`Tracker`] ([`Measurement::blocks`]): residual points per block.
pub const BLOCK_ROWS: usize = 256;

/// RMS motion (m per m of offset) of a target offset's least-varied direction over the
/// sightings of a target below which [`Measurement::check`] refuses it: the orientations do
/// not vary (about 0.06 deg).
pub const MIN_ORIENTATION_SPREAD: f64 = 1e-3;

/// The tracker measurement.
#[derive(Debug, Clone)]
pub struct Tracker {
    measured: Vec<Vector3<f64>>,
    /// The pose row of each residual point.
    rows: Vec<usize>,
    /// The target of each point (empty with one target).
    target: Vec<usize>,
    targets: Vec<String>,
    first_seen: Vec<String>,
    scatter: Option<Scatter>,
    weight: f64,
    /// Rows the poses must hold (the largest pose row + 1).
    need_rows: usize,
}

/// The modelled tip (or TCP) poses of points `rows` of `poses`.
fn gather(poses: &Poses<'_>, rows: &[usize]) -> (Vec<Vector3<f64>>, Vec<Matrix3<f64>>) {
    (
        rows.iter()
            .map(|&r| Vector3::from(poses.position[r]))
            .collect(),
        rows.iter()
            .map(|&r| Matrix3::from_column_slice(&poses.rotation[r]))
            .collect(),
    )
}

impl Tracker {
    /// One target, one residual point per row: measured points (tracker frame, m) and the
    /// residual weight (1 = residuals in metres).
    pub fn new(measured: Vec<Vector3<f64>>, weight: f64) -> Result<Self, PluginError> {
        let n = measured.len();
        Tracker::from_sightings(
            Sightings {
                measured,
                rows: (0..n).collect(),
                target: vec![0; n],
                targets: Vec::new(),
                first_seen: Vec::new(),
                scatter: None,
            },
            weight,
        )
    }

    /// The measurement of the residual points `s` ([`sightings`] of a table).
    pub fn from_sightings(s: Sightings, weight: f64) -> Result<Self, PluginError> {
        if s.measured.len() < 3 {
            return Err(PluginError::Data(format!(
                "tracker data needs at least 3 measured points (better 30 or more), got {}",
                s.measured.len()
            )));
        }
        if !(weight.is_finite() && weight > 0.0) {
            return Err(PluginError::Config(format!(
                "`weight` must be positive, got {weight}"
            )));
        }
        let need_rows = s.rows.iter().max().map_or(0, |r| r + 1);
        Ok(Tracker {
            measured: s.measured,
            rows: s.rows,
            target: if s.targets.is_empty() {
                Vec::new()
            } else {
                s.target
            },
            targets: s.targets,
            first_seen: s.first_seen,
            scatter: s.scatter,
            weight,
            need_rows,
        })
    }

    /// The measured points, one per residual point.
    pub fn measured(&self) -> &[Vector3<f64>] {
        &self.measured
    }

    /// The target labels (empty: one target, the TCP).
    pub fn targets(&self) -> &[String] {
        &self.targets
    }

    /// Several targets (a `target` column): own offsets, tip-frame poses.
    pub fn is_multi(&self) -> bool {
        !self.targets.is_empty()
    }

    /// An error unless `poses` hold every pose row of the points.
    fn need(&self, poses: &Poses<'_>) -> Result<(), PluginError> {
        if poses.rows < self.need_rows
            || poses.position.len() < self.need_rows
            || poses.rotation.len() < self.need_rows
        {
            return Err(PluginError::Other(format!(
                "tracker: {} poses for data of {} rows",
                poses.rows, self.need_rows
            )));
        }
        Ok(())
    }

    /// Residual points `s..e` at poses whose row `i` is `pose_row(i)`.
    fn points_into<F: Fn(usize) -> usize>(
        &self,
        s: usize,
        e: usize,
        pose_row: F,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        if own.len() != 6 + 3 * self.targets.len() {
            return Err(PluginError::Other(format!(
                "tracker: {} own parameters, expected {}",
                own.len(),
                6 + 3 * self.targets.len()
            )));
        }
        let pts = Points {
            weight: self.weight,
            measured: &self.measured[s..e],
            pose_row,
        };
        if self.is_multi() {
            multi_into(&pts, &self.target[s..e], poses, own, out)
        } else {
            single_into(&pts, poses, own, out);
            Ok(())
        }
    }

    /// The points of target `j`: their residual-point range.
    fn target_range(&self, j: usize) -> std::ops::Range<usize> {
        let s = self.target.partition_point(|&t| t < j);
        let e = self.target.partition_point(|&t| t <= j);
        s..e
    }
}

/// RMS motion of the least-varied tip-frame direction over rotations `f` (m per m) and that
/// direction: `sqrt` of the smallest eigenvalue of `mean (F_i - F)^T (F_i - F)`, `F` the mean.
/// For small turns it is the RMS angle (rad) of the turns about axes other than the direction.
pub fn orientation_spread(f: &[Matrix3<f64>]) -> (f64, Vector3<f64>) {
    let n = f.len().max(1) as f64;
    let mean = f.iter().sum::<Matrix3<f64>>() / n;
    let mut a = Matrix3::zeros();
    for fi in f {
        let d = fi - mean;
        a += d.transpose() * d / n;
    }
    let eig = a.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    (
        eig.eigenvalues[k].max(0.0).sqrt(),
        eig.eigenvectors.column(k).into_owned(),
    )
}

impl Measurement for Tracker {
    fn uses_rotation_jacobian(&self) -> bool {
        // one target: tool points only (`dpos`); several: the offsets turn with the tip
        self.is_multi()
    }

    fn uses_tool(&self) -> bool {
        !self.is_multi()
    }

    fn gauge(&self) -> Gauge {
        Gauge::NONE
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        let frame = PARAMS.iter().enumerate().map(|(i, n)| ParamSpec {
            name: (*n).into(),
            unit: if i < 3 { Unit::Metre } else { Unit::Radian },
            nominal: 0.0,
            bounds: None,
        });
        let offsets = self.targets.iter().flat_map(|t| {
            ["x", "y", "z"].map(|c| ParamSpec {
                name: format!("{t}.{c}"),
                unit: Unit::Metre,
                nominal: 0.0,
                bounds: None,
            })
        });
        frame.chain(offsets).collect()
    }

    fn residual_count(&self) -> usize {
        3 * self.measured.len()
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        // points (stride 3): the report shows each point's distance
        if !self.is_multi() {
            return vec![ResidualGroup {
                name: "tracker".into(),
                rows: self.rows.clone(),
                residuals: 0..self.residual_count(),
                stride: 3,
            }];
        }
        (self.targets.iter().enumerate())
            .map(|(j, name)| {
                let r = self.target_range(j);
                ResidualGroup {
                    name: name.clone(),
                    rows: self.rows[r.clone()].to_vec(),
                    residuals: 3 * r.start..3 * r.end,
                    stride: 3,
                }
            })
            .collect()
    }

    fn initial_own(&self, poses: &Poses<'_>, _nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        self.need(poses)?;
        let collinear = || {
            PluginError::Data(
                "the measured points are (nearly) collinear: they do not fix the tracker frame"
                    .into(),
            )
        };
        if !self.is_multi() {
            let pos: Vec<[f64; 3]> = self.rows.iter().map(|&r| poses.position[r]).collect();
            let rot: Vec<[f64; 9]> = self.rows.iter().map(|&r| poses.rotation[r]).collect();
            let view = Poses {
                rows: pos.len(),
                n_kin: 0,
                position: &pos,
                rotation: &rot,
                dpos: &[],
                drot: &[],
            };
            let ((r, t), _) = initial_frame(&view, &self.measured).ok_or_else(collinear)?;
            let (roll, pitch, yaw) = Rotation3::from_matrix_unchecked(r).euler_angles();
            return Ok(vec![t.x, t.y, t.z, roll, pitch, yaw]);
        }
        let (p, f) = gather(poses, &self.rows);
        let k = self.targets.len();
        let ((r, t), d) =
            initial_targets(&p, &f, &self.target, k, &self.measured).ok_or_else(collinear)?;
        let (roll, pitch, yaw) = Rotation3::from_matrix_unchecked(r).euler_angles();
        let mut x = vec![t.x, t.y, t.z, roll, pitch, yaw];
        x.extend(d.iter().flat_map(|d| [d.x, d.y, d.z]));
        Ok(x)
    }

    fn initial_tool(&self, poses: &Poses<'_>) -> Result<Option<[f64; 3]>, PluginError> {
        if self.is_multi() {
            // the offsets are own parameters: the TCP is not this measurement's
            return Ok(None);
        }
        self.need(poses)?;
        let pos: Vec<[f64; 3]> = self.rows.iter().map(|&r| poses.position[r]).collect();
        let rot: Vec<[f64; 9]> = self.rows.iter().map(|&r| poses.rotation[r]).collect();
        let view = Poses {
            rows: pos.len(),
            n_kin: 0,
            position: &pos,
            rotation: &rot,
            dpos: &[],
            drot: &[],
        };
        Ok(initial_frame(&view, &self.measured)
            .and_then(|(_, d)| d)
            .map(|d| [d.x, d.y, d.z]))
    }

    fn check(&self, poses: &Poses<'_>) -> Result<(), PluginError> {
        if !self.is_multi() {
            return Ok(());
        }
        self.need(poses)?;
        for (j, name) in self.targets.iter().enumerate() {
            let rows = &self.rows[self.target_range(j)];
            let (_, f) = gather(poses, rows);
            let (spread, mut u) = orientation_spread(&f);
            if u[u.iamax()] < 0.0 {
                u = -u;
            }
            if spread < MIN_ORIENTATION_SPREAD {
                return Err(PluginError::Data(format!(
                    "the {} sightings of target `{name}` (first at {}) do not vary the tool \
                     orientation: an offset along the tip-frame direction ({:.3}, {:.3}, \
                     {:.3}) moves the target by {spread:.2e} m per m between them (RMS; at \
                     least {MIN_ORIENTATION_SPREAD:e} needed), so its offset `{name}.x|y|z` \
                     is not observable; measure it at poses that turn the tool about two \
                     different axes",
                    rows.len(),
                    self.first_seen[j],
                    u.x,
                    u.y,
                    u.z
                )));
            }
        }
        Ok(())
    }

    fn repeat_scatter(&self) -> Option<Scatter> {
        self.scatter.map(|s| Scatter {
            sigma: s.sigma * self.weight,
            shot_sigma: s.shot_sigma * self.weight,
            ..s
        })
    }

    fn group_unit(&self, _group: usize) -> (f64, Unit) {
        (self.weight, Unit::Metre)
    }

    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        self.need(poses)?;
        self.points_into(0, self.measured.len(), |i| self.rows[i], poses, own, out)
    }

    fn blocks(&self) -> Vec<Block> {
        // points are independent: fixed runs of consecutive residual points
        let n = self.measured.len();
        (0..n)
            .step_by(BLOCK_ROWS)
            .map(|s| {
                let e = (s + BLOCK_ROWS).min(n);
                Block {
                    rows: self.rows[s..e].to_vec(),
                    residuals: 3 * s..3 * e,
                }
            })
            .collect()
    }

    fn evaluate_block(
        &self,
        block: usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        let s = block.saturating_mul(BLOCK_ROWS).min(self.measured.len());
        let e = (s + BLOCK_ROWS).min(self.measured.len());
        if s == e
            || poses.rows != e - s
            || poses.position.len() < e - s
            || poses.rotation.len() < e - s
        {
            return Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses for {} rows",
                poses.rows,
                e - s
            )));
        }
        self.points_into(s, e, |i| i, poses, own, out)
    }
}

/// Factory of the built-in `tracker` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct TrackerFactory;

impl MeasurementFactory for TrackerFactory {
    fn type_name(&self) -> &str {
        "tracker"
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &["weight"]
    }

    fn parameters(&self) -> &[&str] {
        &LISTED
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let weight = config_f64(config, "weight")?.unwrap_or(1.0);
        Ok(Box::new(Tracker::from_sightings(
            sightings(table)?,
            weight,
        )?))
    }
}
