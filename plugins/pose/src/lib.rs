//! `pose`: measured 6D poses of a rigid body (a marker) on the tool in an external measuring
//! frame (an optical motion-capture system, a 6-DOF laser-tracker probe).
//!
//! Data: one row per shot with the joint vector, the measured position `x, y, z` (metres
//! after the host's `length_unit`) and the measured orientation, either a quaternion
//! `qx, qy, qz, qw` (any sign, normalised; a norm more than 1 % from 1, zero or NaN is a data
//! error naming the row) or `roll, pitch, yaw` (radians after `angle_unit`,
//! `R = Rz(yaw) Ry(pitch) Rx(roll)` as URDF). Rows sharing a `pose` label are repeated shots
//! of one pose: averaged (position mean, chordal mean of the rotations) into one residual pose
//! that uses the modelled pose of the first such row; their scatter is
//! [`Measurement::repeat_scatter`].
//!
//! Model: the measured pose is `M = T_w F T_m`, with `F = (R_F, p)` the modelled pose of the
//! tip frame (DH frame n; the TCP `tool.*` is not used, [`Measurement::uses_tool`] is false),
//! `T_w = (R_w, t_w)` the robot base in the measuring frame and `T_m = (R_m, t_m)` the body in
//! the tip frame. Own parameters, in this order (named `<name>.` + these by the host):
//! `x, y, z, roll, pitch, yaw` (`T_w`) and `marker.x|y|z|roll|pitch|yaw` (`T_m`).
//!
//! Residuals of a pose with measured `(m, R_M)`, all positions first, then all orientations:
//!
//! - position `w (R_w (p + R_F t_m) + t_w - m)` (m),
//! - orientation `w s log(R_M^T R_w R_F R_m)` (the rotation vector, rad, times
//!   `s = position_sigma / orientation_sigma` in m/rad),
//!
//! so both read in metres, each over its own sigma (`w` = `weight`). The Jacobians are exact:
//! the orientation one through the inverse right Jacobian of the SO(3) log ([`so3::jr_inv`]),
//! valid for any rotation error below `pi`. The rpy parameterisations are singular at
//! `pitch = +-90 deg`, as every Euler-angle set.
//!
//! Start ([`Measurement::initial_own`], [`start`]): hand-eye `A X = X B` for the marker
//! rotation, the chordal mean for the frame rotation, then both translations by linear least
//! squares; independent of the nominal values. Tool orientations that turn about one axis only
//! (or not at all) do not fix the marker: a data error says what motion to add.
//!
//! Gauge: [`Gauge::NONE`]. Positions fix the scale; a rigid motion of the base is absorbed
//! exactly by `T_w` (and one of the tip frame by `T_m`), which the identifiability analysis
//! sees as exact redundancies and reports.
#![warn(missing_docs)]

pub mod data;
pub mod so3;
pub mod start;

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses,
    ResidualGroup, Scatter, Table, Unit, config_f64,
};
use nalgebra::{Matrix3, Vector3};
use so3::{jr_inv, log, rotation_rpy, rpy_of, vee};

/// Names of the own parameters, in order.
pub const PARAMS: [&str; 12] = [
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "yaw",
    "marker.x",
    "marker.y",
    "marker.z",
    "marker.roll",
    "marker.pitch",
    "marker.yaw",
];

/// Default `position_sigma` (m).
pub const POSITION_SIGMA: f64 = 1e-4;
/// Default `orientation_sigma` (rad).
pub const ORIENTATION_SIGMA: f64 = 1e-3;
/// Residual poses per block of [`Pose`] ([`Measurement::blocks`]).
pub const BLOCK_POSES: usize = 256;

/// The pose measurement.
#[derive(Debug, Clone)]
pub struct Pose {
    data: data::PoseData,
    weight: f64,
    /// `position_sigma / orientation_sigma` (m/rad).
    scale: f64,
}

/// Which residuals of a pose: the position or the orientation part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Position,
    Orientation,
}

impl Pose {
    /// A measurement of the residual poses `data` with weight `weight` and the sigmas (m, rad).
    pub fn new(
        data: data::PoseData,
        weight: f64,
        position_sigma: f64,
        orientation_sigma: f64,
    ) -> Result<Self, PluginError> {
        for (key, v) in [
            ("weight", weight),
            ("position_sigma", position_sigma),
            ("orientation_sigma", orientation_sigma),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PluginError::Config(format!(
                    "`{key}` must be a positive finite number, got {v}"
                )));
            }
        }
        if data.position.len() < 3 {
            return Err(PluginError::Data(format!(
                "pose data needs at least 3 poses (better 30 or more), got {}",
                data.position.len()
            )));
        }
        Ok(Pose {
            data,
            weight,
            scale: position_sigma / orientation_sigma,
        })
    }

    /// The residual poses.
    pub fn data(&self) -> &data::PoseData {
        &self.data
    }

    /// `s = position_sigma / orientation_sigma` (m/rad): the scale of the orientation residuals.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    fn n(&self) -> usize {
        self.data.position.len()
    }

    /// Tip poses `(p, R_F)` of the residual poses from the poses of every row.
    fn tip_poses(&self, poses: &Poses<'_>) -> Result<data::Rows, PluginError> {
        if poses.rows <= self.data.first_row.iter().copied().max().unwrap_or(0) {
            return Err(PluginError::Other(format!(
                "pose: {} poses for a table of more rows",
                poses.rows
            )));
        }
        let p = (self.data.first_row.iter())
            .map(|&r| Vector3::from(poses.position[r]))
            .collect();
        let f = (self.data.first_row.iter())
            .map(|&r| Matrix3::from_column_slice(&poses.rotation[r]))
            .collect();
        Ok((p, f))
    }

    /// A kinematic Jacobian asked for without the angular Jacobians it needs (a host error).
    fn check_jacobians(poses: &Poses<'_>, out: &Output<'_>) -> Result<(), PluginError> {
        if out.jac_kin.is_some() && !poses.dpos.is_empty() && poses.drot.len() != poses.dpos.len() {
            return Err(PluginError::Other(
                "pose: the kinematic Jacobian needs the angular Jacobians of the poses (`drot`)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Residuals (and Jacobians) of `part` for the residual poses `first..first + rows`, whose
    /// tip poses are rows `row(k)` of `poses`, into `out` (sized for them).
    fn part_into(
        &self,
        part: Part,
        first: usize,
        row: impl Fn(usize) -> usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) {
        let m = Model::of(own);
        let n = out.residuals.len() / 3;
        let nk = poses.n_kin;
        let w = self.weight;
        let ws = w * self.scale;
        let (mut jk, mut jo) = (out.jac_kin, out.jac_own);
        for k in 0..n {
            let r = row(k);
            let p = Vector3::from(poses.position[r]);
            let f = Matrix3::from_column_slice(&poses.rotation[r]);
            let res = &mut out.residuals[3 * k..3 * k + 3];
            // (3x3 factors of dpos and drot) and the own columns
            let (a, b, own_cols): (Matrix3<f64>, Matrix3<f64>, [Vector3<f64>; 12]) = match part {
                Part::Position => {
                    let ft = f * m.tm;
                    let e = (m.rw * (p + ft) + m.tw - self.data.position[first + k]) * w;
                    res.copy_from_slice(e.as_slice());
                    let a = m.rw * w;
                    let b = -(m.rw * ft.cross_matrix()) * w;
                    let mut c = [Vector3::zeros(); 12];
                    for i in 0..3 {
                        c[i][i] = w;
                        c[3 + i] = m.drw[i] * (p + ft) * w;
                    }
                    let rf = m.rw * f * w;
                    for i in 0..3 {
                        c[6 + i] = rf.column(i).into_owned();
                    }
                    (a, b, c)
                }
                Part::Orientation => {
                    let frm = f * m.rm;
                    let phi = log(&(self.data.rotation[first + k].transpose() * m.rw * frm));
                    res.copy_from_slice((phi * ws).as_slice());
                    let g = jr_inv(&phi) * ws;
                    let gf = g * frm.transpose();
                    let mut c = [Vector3::zeros(); 12];
                    for i in 0..3 {
                        // body-frame axes of the rpy derivatives: dR = R [a]x
                        c[3 + i] = gf * vee(&(m.rw.transpose() * m.drw[i]));
                        c[9 + i] = g * vee(&(m.rm.transpose() * m.drm[i]));
                    }
                    (Matrix3::zeros(), gf, c)
                }
            };
            if let Some(jk) = jk.as_deref_mut()
                && !poses.dpos.is_empty()
            {
                let dp = &poses.dpos[r * 3 * nk..(r + 1) * 3 * nk];
                let dr = &poses.drot[r * 3 * nk..(r + 1) * 3 * nk];
                for c in 0..3 {
                    let dst = &mut jk[(3 * k + c) * nk..(3 * k + c + 1) * nk];
                    for j in 0..3 {
                        let (fa, fb) = (a[(c, j)], b[(c, j)]);
                        let (sp, sr) = (&dp[j * nk..(j + 1) * nk], &dr[j * nk..(j + 1) * nk]);
                        for ((d, x), y) in dst.iter_mut().zip(sp).zip(sr) {
                            *d += fa * x + fb * y;
                        }
                    }
                }
            }
            if let Some(jo) = jo.as_deref_mut() {
                for c in 0..3 {
                    let row = &mut jo[(3 * k + c) * 12..(3 * k + c + 1) * 12];
                    for (d, col) in row.iter_mut().zip(&own_cols) {
                        *d = col[c];
                    }
                }
            }
        }
    }

    /// The pose of block `block`: its part and its residual poses `s..e`.
    fn block_span(&self, block: usize) -> Option<(Part, usize, usize)> {
        let n = self.n();
        let nb = n.div_ceil(BLOCK_POSES);
        let (part, b) = if block < nb {
            (Part::Position, block)
        } else if block < 2 * nb {
            (Part::Orientation, block - nb)
        } else {
            return None;
        };
        let s = b * BLOCK_POSES;
        Some((part, s, (s + BLOCK_POSES).min(n)))
    }
}

/// The own parameters as transforms, with the rpy derivatives.
struct Model {
    rw: Matrix3<f64>,
    drw: [Matrix3<f64>; 3],
    tw: Vector3<f64>,
    rm: Matrix3<f64>,
    drm: [Matrix3<f64>; 3],
    tm: Vector3<f64>,
}

impl Model {
    fn of(own: &[f64]) -> Model {
        let [rw, a, b, c] = rotation_rpy(own[3], own[4], own[5]);
        let [rm, d, e, f] = rotation_rpy(own[9], own[10], own[11]);
        Model {
            rw,
            drw: [a, b, c],
            tw: Vector3::new(own[0], own[1], own[2]),
            rm,
            drm: [d, e, f],
            tm: Vector3::new(own[6], own[7], own[8]),
        }
    }
}

impl Measurement for Pose {
    fn gauge(&self) -> Gauge {
        Gauge::NONE
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        PARAMS
            .iter()
            .enumerate()
            .map(|(i, n)| ParamSpec {
                name: (*n).into(),
                unit: if i % 6 < 3 { Unit::Metre } else { Unit::Radian },
                nominal: 0.0,
                bounds: None,
            })
            .collect()
    }

    fn residual_count(&self) -> usize {
        6 * self.n()
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        let n = self.n();
        let rows = self.data.first_row.clone();
        vec![
            ResidualGroup {
                name: "position".into(),
                rows: rows.clone(),
                residuals: 0..3 * n,
                stride: 3,
            },
            ResidualGroup {
                name: "orientation".into(),
                rows,
                residuals: 3 * n..6 * n,
                stride: 3,
            },
        ]
    }

    fn group_unit(&self, group: usize) -> (f64, Unit) {
        match group {
            1 => (self.weight * self.scale, Unit::Radian),
            _ => (self.weight, Unit::Metre),
        }
    }

    fn uses_tool(&self) -> bool {
        false
    }

    fn repeat_scatter(&self) -> Option<Scatter> {
        self.data.scatter.map(|s| Scatter {
            sigma: s.sigma * self.weight,
            shot_sigma: s.shot_sigma * self.weight,
            ..s
        })
    }

    fn check(&self, poses: &Poses<'_>) -> Result<(), PluginError> {
        let (_, f) = self.tip_poses(poses)?;
        start::marker_rotation(&f, &self.data.rotation).map(|_| ())
    }

    fn initial_own(&self, poses: &Poses<'_>, _nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        let (p, f) = self.tip_poses(poses)?;
        let ((rw, tw), (rm, tm)) =
            start::initial(&p, &f, &self.data.position, &self.data.rotation)?;
        let (a, b) = (rpy_of(&rw), rpy_of(&rm));
        Ok(vec![
            tw.x, tw.y, tw.z, a[0], a[1], a[2], tm.x, tm.y, tm.z, b[0], b[1], b[2],
        ])
    }

    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        self.tip_poses(poses)?;
        Pose::check_jacobians(poses, &out)?;
        let n = self.n();
        let (nk, no) = (poses.n_kin, PARAMS.len());
        let (rp, ro) = out.residuals.split_at_mut(3 * n);
        let (kp, ko) = match out.jac_kin {
            Some(j) => {
                let (a, b) = j.split_at_mut(3 * n * nk);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        let (op, oo) = match out.jac_own {
            Some(j) => {
                let (a, b) = j.split_at_mut(3 * n * no);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        let rows = &self.data.first_row;
        for (part, residuals, jac_kin, jac_own) in [
            (Part::Position, rp, kp, op),
            (Part::Orientation, ro, ko, oo),
        ] {
            let out = Output {
                residuals,
                jac_kin,
                jac_own,
            };
            self.part_into(part, 0, |k| rows[k], poses, own, out);
        }
        Ok(())
    }

    fn blocks(&self) -> Vec<Block> {
        let n = self.n();
        (0..2 * n.div_ceil(BLOCK_POSES))
            .filter_map(|b| self.block_span(b))
            .map(|(part, s, e)| {
                let base = if part == Part::Position { 0 } else { 3 * n };
                Block {
                    rows: self.data.first_row[s..e].to_vec(),
                    residuals: base + 3 * s..base + 3 * e,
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
        match self.block_span(block) {
            Some((part, s, e)) if poses.rows == e - s && out.residuals.len() == 3 * (e - s) => {
                Pose::check_jacobians(poses, &out)?;
                self.part_into(part, s, |k| k, poses, own, out);
                Ok(())
            }
            _ => Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses do not fit the block",
                poses.rows
            ))),
        }
    }
}

/// Factory of the built-in `pose` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct PoseFactory;

/// A positive finite config number, or its default.
fn positive(config: &serde_json::Value, key: &str, default: f64) -> Result<f64, PluginError> {
    let v = config_f64(config, key)?.unwrap_or(default);
    if v > 0.0 {
        Ok(v)
    } else {
        Err(PluginError::Config(format!(
            "`{key}` must be a positive finite number, got {v}"
        )))
    }
}

impl MeasurementFactory for PoseFactory {
    fn type_name(&self) -> &str {
        "pose"
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &["weight", "position_sigma", "orientation_sigma"]
    }

    fn parameters(&self) -> &[&str] {
        &PARAMS
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let weight = positive(config, "weight", 1.0)?;
        let ps = positive(config, "position_sigma", POSITION_SIGMA)?;
        let os = positive(config, "orientation_sigma", ORIENTATION_SIGMA)?;
        let (pos, rot) = data::read_rows(table)?;
        let data = data::average(&pos, &rot, table.label("pose"))?;
        Ok(Box::new(Pose::new(data, weight, ps, os)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
    use kincal_plugin_sdk::{Origins, Series};
    use nalgebra::{DMatrix, DVector, Rotation3, UnitQuaternion};
    use std::collections::BTreeMap;

    /// The hidden truth of most tests: T_w and T_m.
    const TRUTH: [f64; 12] = [
        0.8, -1.2, 0.4, 0.3, -0.5, 2.2, 0.02, -0.03, 0.11, 0.4, 0.2, -1.1,
    ];

    /// Deterministic standard normal numbers (xorshift64* and Box-Muller).
    struct Normal(u64);
    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        }
        fn vec(&mut self, s: f64) -> Vector3<f64> {
            Vector3::new(self.next(), self.next(), self.next()) * s
        }
    }

    fn exp(v: Vector3<f64>) -> Matrix3<f64> {
        Rotation3::new(v).into_inner()
    }

    /// The measured pose `T_w F T_m` of every row of `poses` at own parameters `own`.
    fn measure(poses: &OwnedPoses, own: &[f64]) -> (Vec<Vector3<f64>>, Vec<Matrix3<f64>>) {
        let m = Model::of(own);
        (poses.position.iter().zip(&poses.rotation))
            .map(|(p, r)| {
                let f = Matrix3::from_column_slice(r);
                (
                    m.rw * (Vector3::from(*p) + f * m.tm) + m.tw,
                    m.rw * f * m.rm,
                )
            })
            .unzip()
    }

    fn pose_of(pos: &[Vector3<f64>], rot: &[Matrix3<f64>]) -> Pose {
        Pose::new(data::average(pos, rot, None).unwrap(), 1.7, 1e-4, 2e-3).unwrap()
    }

    /// A table of the measured poses with quaternion columns (`sign` times the quaternion, a
    /// norm `norm`), rows from `poses.csv:2`.
    fn table(pos: &[Vector3<f64>], rot: &[Matrix3<f64>], sign: f64, norm: f64) -> Table {
        let mut cols: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        let mut origin = Origins::new();
        for (i, (p, r)) in pos.iter().zip(rot).enumerate() {
            let q = UnitQuaternion::from_matrix(r);
            let v = [p.x, p.y, p.z, q.i, q.j, q.k, q.w];
            for (c, x) in ["x", "y", "z", "qx", "qy", "qz", "qw"].iter().zip(v) {
                let s = if c.starts_with('q') { sign * norm } else { 1.0 };
                cols.entry((*c).into()).or_default().push(x * s);
            }
            origin.push_line("poses.csv", i as u64 + 2);
        }
        Table {
            rows: pos.len(),
            origin,
            columns: cols,
            ..Table::default()
        }
    }

    fn evaluate(m: &Pose, poses: &OwnedPoses, own: &[f64], jac: bool) -> [Vec<f64>; 3] {
        let n = m.residual_count();
        let (mut r, mut jk, mut jo) = (vec![0.0; n], vec![0.0; n * poses.n_kin], vec![0.0; n * 12]);
        let out = Output {
            residuals: &mut r,
            jac_kin: jac.then_some(&mut jk[..]),
            jac_own: jac.then_some(&mut jo[..]),
        };
        m.evaluate(&poses.view(jac), own, out).unwrap();
        [r, jk, jo]
    }

    /// The poses moved along the kinematic direction `h e_k`: positions by `dpos`, rotations by
    /// `exp([drot h e_k]x)` on the left (world-frame angular Jacobian).
    fn moved(poses: &OwnedPoses, k: usize, h: f64) -> OwnedPoses {
        let nk = poses.n_kin;
        let mut q = poses.clone();
        for r in 0..q.position.len() {
            let d = |src: &[f64], c: usize| src[(r * 3 + c) * nk + k] * h;
            for c in 0..3 {
                q.position[r][c] += d(&poses.dpos, c);
            }
            let w = Vector3::new(d(&poses.drot, 0), d(&poses.drot, 1), d(&poses.drot, 2));
            let f = exp(w) * Matrix3::from_column_slice(&poses.rotation[r]);
            q.rotation[r].copy_from_slice(f.as_slice());
        }
        q
    }

    #[test]
    fn jacobians_match_central_differences_with_large_rotation_errors() {
        let poses = OwnedPoses::random(12, 5, 3);
        let (pos, mut rot) = measure(&poses, &TRUTH);
        // measured orientations up to 2.9 rad away from the model (and positions 0.3 m)
        let mut g = Normal(7);
        for (i, r) in rot.iter_mut().enumerate() {
            let t = 0.2 + 2.7 * i as f64 / 11.0;
            *r *= exp(g.vec(1.0).normalize() * t);
        }
        let pos: Vec<_> = pos.iter().map(|p| p + g.vec(0.1)).collect();
        let m = pose_of(&pos, &rot);
        let own = [
            0.7, -1.1, 0.5, 0.25, -0.45, 2.3, 0.01, -0.02, 0.1, 0.5, 0.1, -1.0,
        ];
        let [r0, jk, jo] = evaluate(&m, &poses, &own, true);
        let angles: Vec<f64> = (0..12)
            .map(|k| {
                Vector3::new(r0[36 + 3 * k], r0[37 + 3 * k], r0[38 + 3 * k]).norm() / (1.7 * 0.05)
            })
            .collect();
        assert!(angles.iter().any(|a| *a > 2.5), "{angles:?}");
        let h = 1e-6;
        let n = m.residual_count();
        // truncation ~h^2 (1e-12 times the third derivative), roundoff ~1e-16 / h; measured
        // worst 2.9e-10 (own and kinematic columns alike): margin 5
        let tol = 1.5e-9;
        for k in 0..12 {
            let (mut a, mut b) = (own, own);
            a[k] += h;
            b[k] -= h;
            let (ra, rb) = (
                evaluate(&m, &poses, &a, false)[0].clone(),
                evaluate(&m, &poses, &b, false)[0].clone(),
            );
            for i in 0..n {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                assert!(
                    (fd - jo[i * 12 + k]).abs() < tol,
                    "own {k}, residual {i}: {fd} vs {}",
                    jo[i * 12 + k]
                );
            }
        }
        for k in 0..5 {
            let ra = evaluate(&m, &moved(&poses, k, h), &own, false)[0].clone();
            let rb = evaluate(&m, &moved(&poses, k, -h), &own, false)[0].clone();
            for i in 0..n {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                assert!(
                    (fd - jk[i * 5 + k]).abs() < tol,
                    "kin {k}, residual {i}: {fd} vs {}",
                    jk[i * 5 + k]
                );
            }
        }
    }

    #[test]
    fn a_kinematic_jacobian_without_angular_jacobians_is_an_error_not_a_panic() {
        let mut poses = OwnedPoses::random(6, 4, 1);
        let (pos, rot) = measure(&poses, &TRUTH);
        let m = pose_of(&pos, &rot);
        poses.drot.clear();
        let (mut r, mut jk) = (vec![0.0; 36], vec![0.0; 36 * 4]);
        let out = Output {
            residuals: &mut r,
            jac_kin: Some(&mut jk),
            jac_own: None,
        };
        let e = m.evaluate(&poses.view(true), &TRUTH, out).err().unwrap();
        assert!(e.to_string().contains("drot"), "{e}");
    }

    #[test]
    fn closed_form_start_is_exact_on_exact_data_from_any_nominal() {
        let poses = OwnedPoses::random(10, 0, 11);
        let (pos, rot) = measure(&poses, &TRUTH);
        let m = pose_of(&pos, &rot);
        let x0 = m.initial_own(&poses.view(false), &[0.3; 12]).unwrap();
        for (a, b) in x0.iter().zip(TRUTH) {
            assert!((a - b).abs() < 1e-12, "{x0:?}");
        }
        let r = evaluate(&m, &poses, &x0, false)[0].clone();
        assert!(r.iter().all(|v| v.abs() < 1e-12), "{r:?}");
    }

    /// Levenberg-Marquardt on the own parameters alone (the poses fixed): the test's own solver.
    fn lm(m: &Pose, poses: &OwnedPoses, mut x: Vec<f64>) -> Vec<f64> {
        let n = m.residual_count();
        let cost = |x: &[f64]| {
            evaluate(m, poses, x, false)[0]
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
        };
        let mut mu = 1e-3;
        for _ in 0..200 {
            let [r, _, jo] = evaluate(m, poses, &x, true);
            let j = DMatrix::from_row_slice(n, 12, &jo);
            let g = j.transpose() * DVector::from_vec(r.clone());
            let a = j.transpose() * &j;
            let c0: f64 = r.iter().map(|v| v * v).sum();
            loop {
                let d = (&a + DMatrix::from_diagonal(&a.diagonal()) * mu)
                    .lu()
                    .solve(&-&g)
                    .unwrap();
                let y: Vec<f64> = x.iter().zip(d.iter()).map(|(a, b)| a + b).collect();
                if cost(&y) < c0 {
                    x = y;
                    mu = (mu / 3.0).max(1e-12);
                    break;
                }
                mu *= 4.0;
                if mu > 1e12 {
                    return x;
                }
            }
        }
        x
    }

    fn frame_error(a: &[f64], b: &[f64]) -> (f64, f64) {
        let (ma, mb) = (Model::of(a), Model::of(b));
        let t = (ma.tw - mb.tw).norm().max((ma.tm - mb.tm).norm());
        let r = log(&(ma.rw.transpose() * mb.rw))
            .norm()
            .max(log(&(ma.rm.transpose() * mb.rm)).norm());
        (t, r)
    }

    #[test]
    fn noisy_start_is_close_and_lm_converges_from_it_and_from_a_poor_start() {
        // 0.05 mm / 0.2 mrad noise on 40 poses
        let poses = OwnedPoses::random(40, 0, 5);
        let (mut pos, mut rot) = measure(&poses, &TRUTH);
        let mut g = Normal(99);
        for (p, r) in pos.iter_mut().zip(&mut rot) {
            *p += g.vec(0.05e-3);
            *r *= exp(g.vec(0.2e-3));
        }
        let m = Pose::new(
            data::average(&pos, &rot, None).unwrap(),
            1.0,
            0.05e-3,
            0.2e-3,
        )
        .unwrap();
        let x0 = m.initial_own(&poses.view(false), &[0.0; 12]).unwrap();
        let (t0, r0) = frame_error(&x0, &TRUTH);
        // the closed form is not the least-squares optimum but as close to the truth as it:
        // measured 11 um and 61 urad (the optimum: 10 um, 66 urad)
        assert!(t0 < 3e-5 && r0 < 1.5e-4, "start {t0} m, {r0} rad");
        let x1 = lm(&m, &poses, x0);
        // a frame 20 mm / 10 deg off, the marker 20 mm / 10 deg off
        let mut poor = TRUTH;
        for (k, d) in [0.02, -0.02, 0.02, 0.1745, -0.1745, 0.1745]
            .iter()
            .enumerate()
        {
            poor[k] += d / 3f64.sqrt();
            poor[6 + k] -= d / 3f64.sqrt();
        }
        let x2 = lm(&m, &poses, poor.to_vec());
        let (t, r) = frame_error(&x1, &x2);
        assert!(t < 1e-12 && r < 1e-12, "two starts: {t} m, {r} rad apart");
        let (t1, r1) = frame_error(&x1, &TRUTH);
        // the estimate's error: sigma sqrt(3 / poses) per 3-vector (0.05 mm -> 14 um, 0.2 mrad
        // -> 55 urad); measured 9.7 um and 66 urad; bound 2x
        let (bt, br) = (
            2.0 * 0.05e-3 * (3.0f64 / 40.0).sqrt(),
            2.0 * 0.2e-3 * (3.0f64 / 40.0).sqrt(),
        );
        assert!(t1 < bt && r1 < br, "{t1} m, {r1} rad");
    }

    #[test]
    fn the_quaternion_sign_and_norm_do_not_change_the_residuals() {
        let poses = OwnedPoses::random(8, 0, 21);
        let (pos, rot) = measure(&poses, &TRUTH);
        let own = [
            0.7, -1.1, 0.5, 0.25, -0.45, 2.3, 0.01, -0.02, 0.1, 0.5, 0.1, -1.0,
        ];
        let res = |t: &Table| {
            let m = PoseFactory.create(&serde_json::json!({}), t).unwrap();
            let mut r = vec![0.0; m.residual_count()];
            m.evaluate(
                &poses.view(false),
                &own,
                Output {
                    residuals: &mut r,
                    jac_kin: None,
                    jac_own: None,
                },
            )
            .unwrap();
            r
        };
        let r = res(&table(&pos, &rot, 1.0, 1.0));
        assert!(r.iter().any(|v| v.abs() > 1e-3));
        for (sign, norm) in [(-1.0, 1.0), (1.0, 1.009), (-1.0, 0.992)] {
            let d = res(&table(&pos, &rot, sign, norm));
            let worst = r
                .iter()
                .zip(&d)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-14, "sign {sign}, norm {norm}: {worst}");
        }
    }

    #[test]
    fn bad_quaternions_are_data_errors_naming_the_row() {
        let poses = OwnedPoses::random(6, 0, 2);
        let (pos, rot) = measure(&poses, &TRUTH);
        for (bad, what) in [(0.0, "norm 0"), (f64::NAN, "NaN"), (1.02, "norm 1.02")] {
            let mut t = table(&pos, &rot, 1.0, 1.0);
            for c in ["qx", "qy", "qz", "qw"] {
                let v = &mut t.columns.get_mut(c).unwrap()[3];
                *v = if bad == 0.0 || bad.is_nan() {
                    bad
                } else {
                    *v * bad
                };
            }
            let e = PoseFactory
                .create(&serde_json::json!({}), &t)
                .err()
                .unwrap();
            let s = e.to_string();
            assert!(
                matches!(e, PluginError::Data(_))
                    && s.contains("poses.csv:5")
                    && s.contains("quaternion"),
                "{what}: {s}"
            );
        }
    }

    #[test]
    fn orientation_columns_are_one_complete_set() {
        let poses = OwnedPoses::random(6, 0, 2);
        let (pos, rot) = measure(&poses, &TRUTH);
        let base = table(&pos, &rot, 1.0, 1.0);
        let err = |t: &Table| {
            PoseFactory
                .create(&serde_json::json!({}), t)
                .err()
                .unwrap()
                .to_string()
        };
        let mut t = base.clone();
        t.columns.remove("qw");
        assert!(err(&t).contains("qw missing"), "{}", err(&t));
        let mut t = base.clone();
        t.columns.insert("yaw".into(), vec![0.0; 6]);
        assert!(
            err(&t).contains("two orientations") && err(&t).contains("yaw"),
            "{}",
            err(&t)
        );
        let mut t = base.clone();
        for c in ["qx", "qy", "qz", "qw"] {
            t.columns.remove(c);
        }
        assert!(err(&t).contains("qx, qy, qz, qw"), "{}", err(&t));
        t.columns.insert("roll".into(), vec![0.0; 6]);
        assert!(err(&t).contains("pitch, yaw missing"), "{}", err(&t));
        // the rpy set gives the quaternion's residuals
        let mut t = base.clone();
        for c in ["qx", "qy", "qz", "qw"] {
            t.columns.remove(c);
        }
        let rpy: Vec<[f64; 3]> = rot.iter().map(rpy_of).collect();
        for (k, c) in ["roll", "pitch", "yaw"].iter().enumerate() {
            t.columns
                .insert((*c).into(), rpy.iter().map(|a| a[k]).collect());
        }
        let a = PoseFactory.create(&serde_json::json!({}), &t).unwrap();
        let b = PoseFactory.create(&serde_json::json!({}), &base).unwrap();
        let own = [0.1; 12];
        let (mut ra, mut rb) = (vec![0.0; 36], vec![0.0; 36]);
        a.evaluate(
            &poses.view(false),
            &own,
            Output {
                residuals: &mut ra,
                jac_kin: None,
                jac_own: None,
            },
        )
        .unwrap();
        b.evaluate(
            &poses.view(false),
            &own,
            Output {
                residuals: &mut rb,
                jac_kin: None,
                jac_own: None,
            },
        )
        .unwrap();
        assert!(ra.iter().zip(&rb).all(|(x, y)| (x - y).abs() < 1e-12));
    }

    #[test]
    fn config_keys_are_validated_by_name() {
        let poses = OwnedPoses::random(6, 0, 2);
        let (pos, rot) = measure(&poses, &TRUTH);
        let t = table(&pos, &rot, 1.0, 1.0);
        for key in ["weight", "position_sigma", "orientation_sigma"] {
            for v in [
                serde_json::json!(0.0),
                serde_json::json!(-1.0),
                serde_json::json!("a"),
            ] {
                let e = PoseFactory
                    .create(&serde_json::json!({ key: v }), &t)
                    .err()
                    .unwrap();
                assert!(
                    matches!(e, PluginError::Config(_)) && e.to_string().contains(key),
                    "{e}"
                );
            }
        }
        let m = PoseFactory
            .create(&serde_json::json!({"weight": 2.0, "position_sigma": 5e-5, "orientation_sigma": 2e-4}), &t)
            .unwrap();
        assert_eq!(m.group_unit(0), (2.0, Unit::Metre));
        assert_eq!(m.group_unit(1), (2.0 * 0.25, Unit::Radian));
        assert!(!m.uses_tool());
        assert_eq!(m.gauge(), Gauge::NONE);
    }

    #[test]
    fn repeated_shots_are_averaged_with_their_scatter() {
        let poses = OwnedPoses::random(4, 0, 8);
        let (pos, rot) = measure(&poses, &TRUTH);
        // pose a: rows 0, 1, 2 (first row 0); b: row 3; c: rows 4, 5; the joints of a repeated
        // shot are those of the first row (rows 1, 2 and 5 carry the poses of rows 0 and 4
        // plus shot noise)
        let d = [
            Vector3::new(1e-4, 0.0, 0.0),
            Vector3::new(-1e-4, 2e-4, 0.0),
            Vector3::new(0.0, -2e-4, 0.0),
        ];
        let w = Vector3::new(0.0, 0.0, 1e-3);
        let mut p = vec![
            pos[0] + d[0],
            pos[0] + d[1],
            pos[0] + d[2],
            pos[1],
            pos[2] + d[0],
            pos[2] - d[0],
        ];
        let mut r = vec![
            rot[0] * exp(w),
            rot[0] * exp(-w),
            rot[0],
            rot[1],
            rot[2] * exp(w),
            rot[2] * exp(-w),
        ];
        p.push(pos[3]);
        r.push(rot[3]);
        let mut labels = Series::new();
        for l in ["a", "a", "a", "b", "c", "c", "d"] {
            labels.push(l);
        }
        let data = data::average(&p, &r, Some(&labels)).unwrap();
        assert_eq!(data.first_row, vec![0, 3, 4, 6]);
        for (k, (a, b)) in data.position.iter().zip(&pos).enumerate() {
            assert!((a - b).norm() < 1e-15, "pose {k}");
        }
        for (k, (a, b)) in data.rotation.iter().zip(&rot).enumerate() {
            assert!((a - b).norm() < 1e-14, "pose {k}");
        }
        // squares about the means: a: 1 + 5 + 4 = 10e-8, c: 2e-8; dof 3 (2 + 1) = 9
        let s = data.scatter.unwrap();
        let shot = (12e-8f64 / 9.0).sqrt();
        assert!(
            (s.shot_sigma - shot).abs() < 1e-15 && s.dof == 9 && s.averaged == 2 && s.shots == 7
        );
        let sigma = shot * ((1.0 / 3.0 + 1.0 + 0.5 + 1.0) / 4.0f64).sqrt();
        assert!((s.sigma - sigma).abs() < 1e-15);
        // the residual poses use the tip poses of the first rows of the full table
        let m = Pose::new(data, 2.0, 1e-4, 1e-3).unwrap();
        assert!((m.repeat_scatter().unwrap().sigma - 2.0 * sigma).abs() < 1e-15);
        let mut full = OwnedPoses::random(7, 0, 1);
        for (row, k) in [(0, 0), (3, 1), (4, 2), (6, 3)] {
            full.position[row] = poses.position[k];
            full.rotation[row] = poses.rotation[k];
        }
        let r = evaluate(&m, &full, &TRUTH, false)[0].clone();
        assert_eq!(r.len(), 24);
        assert!(r.iter().all(|v| v.abs() < 1e-12), "{r:?}");
        assert!(pose_of(&pos, &rot).repeat_scatter().is_none());
    }

    #[test]
    fn blocks_give_what_the_whole_evaluation_gives() {
        let rows = 2 * BLOCK_POSES + 37;
        let poses = OwnedPoses::random(rows, 9, 5);
        let (pos, rot) = measure(&poses, &TRUTH);
        let mut g = Normal(3);
        let rot: Vec<_> = rot.iter().map(|r| r * exp(g.vec(0.3))).collect();
        let m = pose_of(&pos, &rot);
        let blocks = m.blocks();
        assert_eq!(blocks.len(), 6);
        assert_eq!(blocks[5].rows, (2 * BLOCK_POSES..rows).collect::<Vec<_>>());
        assert_eq!(blocks[3].residuals.start, 3 * rows);
        Block::check_cover(&blocks, m.residual_count(), rows).unwrap();
        let own = [
            0.3, -0.2, 1.1, 0.05, -0.4, 2.0, 0.01, 0.02, 0.1, 0.3, -0.2, 0.5,
        ];
        let d = block_difference(&m, &poses, &own).unwrap();
        assert!(d <= 1e-12, "{d}");
        assert_eq!(m.groups()[1].residuals, 3 * rows..6 * rows);
    }

    #[test]
    fn rotation_about_one_axis_only_is_refused_with_the_motion_to_add() {
        let mut poses = OwnedPoses::random(10, 0, 4);
        let axis = Vector3::new(0.2, 0.3, 0.9).normalize();
        let r0 = exp(Vector3::new(0.5, -0.3, 0.2));
        for (i, r) in poses.rotation.iter_mut().enumerate() {
            r.copy_from_slice((exp(axis * (0.4 * i as f64 - 1.5)) * r0).as_slice());
        }
        for same in [false, true] {
            if same {
                for r in poses.rotation.iter_mut() {
                    r.copy_from_slice(r0.as_slice());
                }
            }
            let (pos, rot) = measure(&poses, &TRUTH);
            let m = pose_of(&pos, &rot);
            for e in [
                m.check(&poses.view(false)).err(),
                m.initial_own(&poses.view(false), &[0.0; 12]).err(),
            ] {
                let s = e.unwrap().to_string();
                assert!(
                    s.contains("marker rotation is not observable")
                        && s.contains("two different axes"),
                    "{s}"
                );
                assert!(
                    s.contains(if same { "do not change" } else { "one axis" }),
                    "{s}"
                );
            }
        }
    }
}
