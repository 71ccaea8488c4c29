//! `tracker`: measured 3D positions of a target on the tool in an external frame (a laser
//! tracker, a motion-capture system).
//!
//! Data: one row per pose with the joint vector and the measured target position `x, y, z`
//! (columns of the [`Table`], metres after the host's `length_unit` conversion) in the
//! tracker frame. The target is the TCP: its offset on the flange is `tool.x|y|z`, already a
//! kinematic parameter.
//!
//! Own parameters (named `<measurement>.x|y|z|roll|pitch|yaw` by the host): the pose of the
//! robot base in the tracker frame, `T = (R, t)`, with `t = (x, y, z)` and
//! `R = Rz(yaw) Ry(pitch) Rx(roll)` (URDF rpy convention). The residual of a row is, in the
//! tracker frame,
//!
//! `r = R p + t - m`   (m)
//!
//! with `p` the modelled tool point in the base frame and `m` the measured point. The
//! parameterisation is minimal (6 numbers) with an exact analytic Jacobian; like every
//! Euler-angle set it is singular at `pitch = +-90 deg` (the tracker's z axis lying in the
//! base's xy plane). `initial_own` starts from the closed-form best rigid alignment
//! (Kabsch/Umeyama without scale) of the nominal tool points onto the measured points.
//!
//! Gauge: [`Gauge::NONE`]. Lengths are measured, so the scale is observable; a rigid motion
//! of the base is absorbed *exactly* by the frame parameters, which the identifiability
//! analysis sees as an exact redundancy (stage 2) and reports.
#![warn(missing_docs)]

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses,
    ResidualGroup, Table, Unit, config_f64,
};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Names of the own parameters, in order.
pub const PARAMS: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// The tracker measurement.
#[derive(Debug, Clone)]
pub struct Tracker {
    measured: Vec<Vector3<f64>>,
    weight: f64,
}

/// `R = Rz(yaw) Ry(pitch) Rx(roll)` and its derivatives with respect to roll, pitch, yaw.
pub fn rotation_rpy(roll: f64, pitch: f64, yaw: f64) -> [Matrix3<f64>; 4] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    let drx = Matrix3::new(0.0, 0.0, 0.0, 0.0, -sr, -cr, 0.0, cr, -sr);
    let dry = Matrix3::new(-sp, 0.0, cp, 0.0, 0.0, 0.0, -cp, 0.0, -sp);
    let drz = Matrix3::new(-sy, -cy, 0.0, cy, -sy, 0.0, 0.0, 0.0, 0.0);
    [rz * ry * rx, rz * ry * drx, rz * dry * rx, drz * ry * rx]
}

/// Best rigid alignment `b ~ R a + t` of corresponding points (Kabsch with the reflection
/// guard); `None` for fewer than 3 points or a degenerate (collinear) set.
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Frame> {
    let k = kincal_plugin_sdk::geometry::kabsch(a, b)?;
    let sv = k.singular_values;
    if sv[1] <= 1e-12 * sv[0].max(1e-300) {
        return None;
    }
    Some((k.rotation, k.translation))
}

/// A rigid transform `(R, t)`: `x -> R x + t`.
pub type Frame = (Matrix3<f64>, Vector3<f64>);

/// Closed-form start of the tracker frame: Kabsch of the modelled tool points onto the
/// measured ones, alternated a few times with the least-squares correction `d` of the target
/// offset in the tool frame (`m ~ R (p + R_tool d) + t`, linear in `d` and `t` for fixed `R`),
/// so a rough TCP start does not bias the frame. Returns the frame and the offset correction
/// (`None` when the tool orientations do not vary: then the offset is not observable apart from
/// the frame translation).
pub fn initial_frame(
    poses: &Poses<'_>,
    measured: &[Vector3<f64>],
) -> Option<(Frame, Option<Vector3<f64>>)> {
    let p: Vec<Vector3<f64>> = poses.position.iter().map(|x| Vector3::from(*x)).collect();
    let rt: Vec<Matrix3<f64>> = poses
        .rotation
        .iter()
        .map(|r| Matrix3::from_column_slice(r))
        .collect();
    let mut d = Vector3::zeros();
    let mut frame = kabsch(&p, measured)?;
    let mut observable = true;
    for _ in 0..50 {
        let a: Vec<Vector3<f64>> = p.iter().zip(&rt).map(|(p, r)| p + r * d).collect();
        frame = kabsch(&a, measured)?;
        let r = frame.0;
        // (t, d) for this R: least squares of  t + (R R_i) d = m_i - R p_i
        let mut n = nalgebra::Matrix6::<f64>::zeros();
        let mut g = nalgebra::Vector6::<f64>::zeros();
        for ((p, ri), m) in p.iter().zip(&rt).zip(measured) {
            let ai = r * ri;
            let bi = m - r * p;
            let mut j = nalgebra::Matrix3x6::<f64>::zeros();
            j.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&ai);
            n += j.transpose() * j;
            g += j.transpose() * bi;
        }
        // singular when the orientations do not vary: then keep d (t absorbs it)
        let ev = n.symmetric_eigenvalues();
        if ev.min() <= 1e-9 * ev.max() {
            observable = false;
            break;
        }
        let Some(x) = n.try_inverse().map(|inv| inv * g) else {
            break;
        };
        let nd = Vector3::new(x[3], x[4], x[5]);
        let done = (nd - d).norm() < 1e-13;
        d = nd;
        if done {
            break;
        }
    }
    Some((frame, observable.then_some(d)))
}

impl Tracker {
    /// Measured points (tracker frame, m) and the residual weight (1 = residuals in metres).
    pub fn new(measured: Vec<Vector3<f64>>, weight: f64) -> Result<Self, PluginError> {
        if measured.len() < 3 {
            return Err(PluginError::Data(format!(
                "tracker data needs at least 3 measured points (better 30 or more), got {}",
                measured.len()
            )));
        }
        if !(weight.is_finite() && weight > 0.0) {
            return Err(PluginError::Config(format!(
                "`weight` must be positive, got {weight}"
            )));
        }
        Ok(Tracker { measured, weight })
    }

    /// The measured points.
    pub fn measured(&self) -> &[Vector3<f64>] {
        &self.measured
    }
}

impl Measurement for Tracker {
    fn uses_rotation_jacobian(&self) -> bool {
        // tool points only: `evaluate` reads `dpos`, never `drot`
        false
    }

    fn gauge(&self) -> Gauge {
        Gauge::NONE
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        PARAMS
            .iter()
            .enumerate()
            .map(|(i, n)| ParamSpec {
                name: (*n).into(),
                unit: if i < 3 { Unit::Metre } else { Unit::Radian },
                nominal: 0.0,
                bounds: None,
            })
            .collect()
    }

    fn residual_count(&self) -> usize {
        3 * self.measured.len()
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        // scalar residual components (stride 1): the report lists them before/after
        vec![ResidualGroup {
            name: "tracker".into(),
            rows: (0..self.measured.len()).collect(),
            residuals: 0..self.residual_count(),
            stride: 1,
        }]
    }

    fn initial_own(&self, poses: &Poses<'_>, _nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        let ((r, t), _) = initial_frame(poses, &self.measured).ok_or_else(|| {
            PluginError::Data(
                "the measured points are (nearly) collinear: they do not fix the tracker frame"
                    .into(),
            )
        })?;
        let (roll, pitch, yaw) = Rotation3::from_matrix_unchecked(r).euler_angles();
        Ok(vec![t.x, t.y, t.z, roll, pitch, yaw])
    }

    fn initial_tool(&self, poses: &Poses<'_>) -> Result<Option<[f64; 3]>, PluginError> {
        Ok(initial_frame(poses, &self.measured)
            .and_then(|(_, d)| d)
            .map(|d| [d.x, d.y, d.z]))
    }

    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        rows_into(self.weight, poses, &self.measured, own, out);
        Ok(())
    }

    fn blocks(&self) -> Vec<Block> {
        // rows are independent: fixed runs of consecutive rows
        let n = self.measured.len();
        (0..n)
            .step_by(BLOCK_ROWS)
            .map(|s| {
                let e = (s + BLOCK_ROWS).min(n);
                Block {
                    rows: (s..e).collect(),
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
        if s == e || poses.rows != e - s {
            return Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses for {} rows",
                poses.rows,
                e - s
            )));
        }
        rows_into(self.weight, poses, &self.measured[s..e], own, out);
        Ok(())
    }
}

/// Rows per block of [`Tracker`] ([`Measurement::blocks`]).
pub const BLOCK_ROWS: usize = 256;

/// Residuals (and the Jacobians asked for) of the rows of `poses` against their measured
/// points `measured`: the one computation behind [`Tracker`]'s `evaluate` and
/// `evaluate_block`.
fn rows_into(
    weight: f64,
    poses: &Poses<'_>,
    measured: &[Vector3<f64>],
    own: &[f64],
    out: Output<'_>,
) {
    let t = Vector3::new(own[0], own[1], own[2]);
    let [r, dr_roll, dr_pitch, dr_yaw] = rotation_rpy(own[3], own[4], own[5]);
    let w = weight;
    for (i, (p, m)) in poses.position.iter().zip(measured).enumerate() {
        let p = Vector3::from(*p);
        let res = (r * p + t - m) * w;
        out.residuals[3 * i..3 * i + 3].copy_from_slice(res.as_slice());
    }
    if let Some(jk) = out.jac_kin
        && !poses.dpos.is_empty()
    {
        let nk = poses.n_kin;
        for i in 0..poses.rows {
            let src = &poses.dpos[i * 3 * nk..(i + 1) * 3 * nk];
            for c in 0..3 {
                let dst = &mut jk[(3 * i + c) * nk..(3 * i + c + 1) * nk];
                for j in 0..3 {
                    let f = w * r[(c, j)];
                    for (d, s) in dst.iter_mut().zip(&src[j * nk..(j + 1) * nk]) {
                        *d += f * s;
                    }
                }
            }
        }
    }
    if let Some(jo) = out.jac_own {
        for (i, p) in poses.position.iter().enumerate() {
            let p = Vector3::from(*p);
            let cols = [dr_roll * p, dr_pitch * p, dr_yaw * p];
            for c in 0..3 {
                let row = &mut jo[(3 * i + c) * 6..(3 * i + c + 1) * 6];
                row[c] = w;
                for (k, col) in cols.iter().enumerate() {
                    row[3 + k] = w * col[c];
                }
            }
        }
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
        &PARAMS
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let weight = config_f64(config, "weight")?.unwrap_or(1.0);
        let (x, y, z) = (table.column("x")?, table.column("y")?, table.column("z")?);
        let measured = (0..table.rows)
            .map(|i| Vector3::new(x[i], y[i], z[i]))
            .collect();
        Ok(Box::new(Tracker::new(measured, weight)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_give_what_the_whole_evaluation_gives() {
        use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
        // two full blocks and a short one
        let rows = 2 * BLOCK_ROWS + 37;
        let poses = OwnedPoses::random(rows, 9, 5);
        let measured: Vec<Vector3<f64>> = (0..rows)
            .map(|i| Vector3::new(i as f64 * 1e-3, 0.5 - i as f64 * 2e-3, 1.0))
            .collect();
        let m = Tracker::new(measured, 2.5).unwrap();
        let blocks = m.blocks();
        assert_eq!(blocks.len(), 3);
        assert_eq!(blocks[2].rows, (2 * BLOCK_ROWS..rows).collect::<Vec<_>>());
        Block::check_cover(&blocks, m.residual_count(), rows).unwrap();
        let own = [0.3, -0.2, 1.1, 0.05, -0.4, 2.0];
        let d = block_difference(&m, &poses, &own).unwrap();
        assert!(d <= 1e-12, "{d}");
    }

    #[test]
    fn rotation_matches_nalgebra_and_its_derivatives_match_differences() {
        let (r, p, y) = (0.3, -0.4, 1.2);
        let [m, dr, dp, dy] = rotation_rpy(r, p, y);
        let na = Rotation3::from_euler_angles(r, p, y).into_inner();
        assert!((m - na).norm() < 1e-14);
        let h = 1e-7;
        let fd = |k: usize| {
            let mut a = [r, p, y];
            a[k] += h;
            (rotation_rpy(a[0], a[1], a[2])[0] - m) / h
        };
        for (k, d) in [dr, dp, dy].iter().enumerate() {
            assert!((fd(k) - d).norm() < 1e-6, "angle {k}");
        }
    }

    #[test]
    fn initial_frame_is_the_exact_pose_for_exact_data() {
        let truth = [0.5, -1.0, 0.2, 0.1, -0.2, 2.5];
        let [r, ..] = rotation_rpy(truth[3], truth[4], truth[5]);
        let t = Vector3::new(truth[0], truth[1], truth[2]);
        let pts: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                let f = i as f64;
                [0.3 * f.cos(), 0.5 * (f * 0.7).sin(), 0.1 * f]
            })
            .collect();
        let measured = pts.iter().map(|p| r * Vector3::from(*p) + t).collect();
        let tr = Tracker::new(measured, 1.0).unwrap();
        let rot = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; 8];
        let poses = Poses {
            rows: 8,
            n_kin: 0,
            position: &pts,
            rotation: &rot,
            dpos: &[],
            drot: &[],
        };
        let x0 = tr.initial_own(&poses, &[0.0; 6]).unwrap();
        for (a, b) in x0.iter().zip(truth) {
            assert!((a - b).abs() < 1e-12, "{x0:?}");
        }
        let mut res = vec![1.0; 24];
        tr.evaluate(
            &poses,
            &x0,
            Output {
                residuals: &mut res,
                jac_kin: None,
                jac_own: None,
            },
        )
        .unwrap();
        assert!(res.iter().all(|v| v.abs() < 1e-12));
    }

    #[test]
    fn initial_frame_is_unbiased_by_a_wrong_tcp_start() {
        // true target 0.15 m out along the tool z axis; the modelled points use TCP = 0
        let truth = [0.5, -1.0, 0.2, 0.1, -0.2, 2.5];
        let [r, ..] = rotation_rpy(truth[3], truth[4], truth[5]);
        let t = Vector3::new(truth[0], truth[1], truth[2]);
        let d = Vector3::new(0.01, -0.02, 0.15);
        let mut flange = Vec::new();
        let mut rots = Vec::new();
        for i in 0..12 {
            let f = i as f64;
            flange.push([0.4 * f.cos(), 0.6 * (f * 0.7).sin(), 0.3 + 0.05 * f]);
            let ri = Rotation3::from_euler_angles(0.5 * f.sin(), 0.7 * (1.3 * f).cos(), f);
            let mut c = [0.0; 9];
            c.copy_from_slice(ri.matrix().as_slice());
            rots.push(c);
        }
        let measured: Vec<Vector3<f64>> = flange
            .iter()
            .zip(&rots)
            .map(|(p, c)| r * (Vector3::from(*p) + Matrix3::from_column_slice(c) * d) + t)
            .collect();
        let poses = Poses {
            rows: 12,
            n_kin: 0,
            position: &flange,
            rotation: &rots,
            dpos: &[],
            drot: &[],
        };
        let (r0, t0) = kabsch(
            &flange.iter().map(|p| Vector3::from(*p)).collect::<Vec<_>>(),
            &measured,
        )
        .unwrap();
        let ((r1, t1), d1) = initial_frame(&poses, &measured).unwrap();
        assert!((d1.unwrap() - d).norm() < 1e-9, "{d1:?}");
        let tr = Tracker::new(measured.clone(), 1.0).unwrap();
        let dt = tr.initial_tool(&poses).unwrap().unwrap();
        assert!((Vector3::from(dt) - d).norm() < 1e-9);
        assert!(
            (r1 - r).norm() < 1e-9 && (t1 - t).norm() < 1e-9,
            "{r1} {t1}"
        );
        assert!(
            (r0 - r).norm() > 1e-3 || (t0 - t).norm() > 1e-3,
            "plain Kabsch is biased"
        );
    }
}
