//! `plane-contact`: an example third-party kincal plugin, built as a `cdylib` with nothing
//! but the SDK and [`kincal_plugin_sdk::export_plugin!`].
//!
//! The tool tip touches an unknown plane in many poses. Residual of a row: the signed distance
//! of the modelled tool point `p` to the plane, `n . p - offset` (m). The plane is three
//! parameters of the measurement (`<name>.tilt_x`, `<name>.tilt_y`, `<name>.offset`):
//! `n = R_ref * Ry(tilt_y) * Rx(tilt_x) * e_z`, where `R_ref` is a fixed frame whose z axis is
//! the config's `normal` hint (default `[0, 0, 1]`, the base z axis; then `tilt_x`/`tilt_y`
//! are rotations of the normal about the base x/y axes). This is minimal (2 angles + offset)
//! and regular as long as the true normal is not 90 degrees away from the hint.
//! `initial_own` starts from the least-squares plane of the nominal tool points (centroid and
//! the eigenvector of the smallest eigenvalue of their scatter matrix).
//!
//! Gauge: moving the robot *and the plane* rigidly, or scaling everything, leaves every
//! residual zero, so the type declares [`Gauge::SIMILARITY`] like `probe-point`.
#![warn(missing_docs)]

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses,
    ResidualGroup, Table, Unit,
};

type V3 = [f64; 3];

fn dot(a: &V3, b: &V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: &V3, b: &V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: &V3) -> Option<V3> {
    let n = dot(a, a).sqrt();
    (n > 1e-12 && n.is_finite()).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

/// Columns `u, v, n0` of a right-handed frame whose z axis is `n0` (for `n0 = e_z`: identity).
fn reference_frame(n0: &V3) -> [V3; 3] {
    let u = normalize(&cross(&[0.0, 1.0, 0.0], n0))
        .or_else(|| normalize(&cross(&[0.0, 0.0, 1.0], n0)))
        .unwrap_or([1.0, 0.0, 0.0]);
    let v = cross(n0, &u);
    [u, v, *n0]
}

/// `R_ref * l` for frame columns `f`.
fn to_world(f: &[V3; 3], l: &V3) -> V3 {
    let mut w = [0.0; 3];
    for (c, col) in f.iter().enumerate() {
        for k in 0..3 {
            w[k] += col[k] * l[c];
        }
    }
    w
}

/// The normal and its derivatives with respect to `tilt_x` (a) and `tilt_y` (b), in the
/// reference frame: `l = Ry(b) Rx(a) e_z = (cos a sin b, -sin a, cos a cos b)`.
fn local_normal(a: f64, b: f64) -> (V3, V3, V3) {
    let (sa, ca) = a.sin_cos();
    let (sb, cb) = b.sin_cos();
    (
        [ca * sb, -sa, ca * cb],
        [-sa * sb, -ca, -sa * cb],
        [ca * cb, 0.0, -ca * sb],
    )
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: eigenvalues
/// ascending, with the eigenvectors as the matching entries.
pub fn symmetric_eigen(m: [[f64; 3]; 3]) -> ([f64; 3], [V3; 3]) {
    let mut a = m;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]; // v[row][col]
    for _ in 0..50 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        let scale = a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2) + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A <- J^T A J with the rotation J in the (p, q) plane
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let vals = [a[idx[0]][idx[0]], a[idx[1]][idx[1]], a[idx[2]][idx[2]]];
    let vecs = idx.map(|c| [v[0][c], v[1][c], v[2][c]]);
    (vals, vecs)
}

/// Least-squares plane of points: (unit normal, centroid, eigenvalues of the scatter matrix
/// ascending). `None` for fewer than 3 points.
pub fn fit_plane(points: &[V3]) -> Option<(V3, V3, [f64; 3])> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut c = [0.0; 3];
    for p in points {
        for k in 0..3 {
            c[k] += p[k] / n;
        }
    }
    let mut s = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += d[i] * d[j];
            }
        }
    }
    let (vals, vecs) = symmetric_eigen(s);
    Some((vecs[0], c, vals))
}

/// Rows per block of [`PlaneContact`] ([`Measurement::blocks`]).
pub const BLOCK_ROWS: usize = 256;

/// The plane-contact measurement.
#[derive(Debug, Clone)]
pub struct PlaneContact {
    rows: usize,
    frame: [V3; 3],
}

impl PlaneContact {
    /// A measurement of `rows` contacts with the normal hint `normal` (any length).
    pub fn new(rows: usize, normal: V3) -> Result<Self, PluginError> {
        let n0 = normalize(&normal).ok_or_else(|| {
            PluginError::Config(format!(
                "`normal` must be a non-zero vector, got {normal:?}"
            ))
        })?;
        if rows < 4 {
            return Err(PluginError::Data(format!(
                "plane contact needs at least 4 contacts (3 to fit the plane), got {rows}"
            )));
        }
        Ok(PlaneContact {
            rows,
            frame: reference_frame(&n0),
        })
    }

    /// The plane normal (base frame) for parameters `tilt_x`, `tilt_y`.
    pub fn normal(&self, tilt_x: f64, tilt_y: f64) -> V3 {
        to_world(&self.frame, &local_normal(tilt_x, tilt_y).0)
    }
}

impl Measurement for PlaneContact {
    fn gauge(&self) -> Gauge {
        Gauge::SIMILARITY
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        let p = |name: &str, unit| ParamSpec {
            name: name.into(),
            unit,
            nominal: 0.0,
            bounds: None,
        };
        vec![
            p("tilt_x", Unit::Radian),
            p("tilt_y", Unit::Radian),
            p("offset", Unit::Metre),
        ]
    }

    fn residual_count(&self) -> usize {
        self.rows
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        vec![ResidualGroup {
            name: "plane".into(),
            rows: (0..self.rows).collect(),
            residuals: 0..self.rows,
            stride: 1,
        }]
    }

    fn blocks(&self) -> Vec<Block> {
        // one residual per contact, rows independent: fixed runs of consecutive rows
        (0..self.rows)
            .step_by(BLOCK_ROWS)
            .map(|s| {
                let e = (s + BLOCK_ROWS).min(self.rows);
                Block {
                    rows: (s..e).collect(),
                    residuals: s..e,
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
        let s = block.saturating_mul(BLOCK_ROWS).min(self.rows);
        let e = (s + BLOCK_ROWS).min(self.rows);
        if s == e || poses.rows != e - s || out.residuals.len() != e - s {
            return Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses and {} residuals for {} rows",
                poses.rows,
                out.residuals.len(),
                e - s
            )));
        }
        // every row alone: the whole evaluation of the block's rows is the block's part
        self.evaluate(poses, own, out)
    }

    fn initial_own(&self, poses: &Poses<'_>, _nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        let (n, c, vals) = fit_plane(poses.position)
            .ok_or_else(|| PluginError::Data("fewer than 3 contacts".into()))?;
        if vals[1] <= 1e-12 * vals[2].max(1e-300) {
            return Err(PluginError::Data(
                "the contact points are (nearly) collinear: they do not determine a plane".into(),
            ));
        }
        // local normal, oriented towards the hint
        let f = &self.frame;
        let mut l = [dot(&f[0], &n), dot(&f[1], &n), dot(&f[2], &n)];
        if l[2] < 0.0 {
            l = [-l[0], -l[1], -l[2]];
        }
        if l[2] < 10f64.to_radians().sin() {
            return Err(PluginError::Data(format!(
                "the fitted plane normal is {:.0} deg from the `normal` hint; give `normal: [x, y, z]` \
                 close to the real one (the parameterisation is singular 90 deg away)",
                l[2].clamp(-1.0, 1.0).acos().to_degrees()
            )));
        }
        let a = (-l[1]).clamp(-1.0, 1.0).asin();
        let b = l[0].atan2(l[2]);
        let nw = self.normal(a, b);
        Ok(vec![a, b, dot(&nw, &c)])
    }

    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        let [a, b, offset] = [own[0], own[1], own[2]];
        let (l, la, lb) = local_normal(a, b);
        let (n, na, nb) = (
            to_world(&self.frame, &l),
            to_world(&self.frame, &la),
            to_world(&self.frame, &lb),
        );
        for (r, p) in poses.position.iter().enumerate() {
            out.residuals[r] = dot(&n, p) - offset;
        }
        if let Some(jk) = out.jac_kin {
            let nk = poses.n_kin;
            if !poses.dpos.is_empty() {
                for r in 0..poses.rows {
                    let dst = &mut jk[r * nk..(r + 1) * nk];
                    for c in 0..3 {
                        let src = &poses.dpos[(r * 3 + c) * nk..(r * 3 + c + 1) * nk];
                        for (d, s) in dst.iter_mut().zip(src) {
                            *d += n[c] * s;
                        }
                    }
                }
            }
        }
        if let Some(jo) = out.jac_own {
            for (r, p) in poses.position.iter().enumerate() {
                jo[3 * r] = dot(&na, p);
                jo[3 * r + 1] = dot(&nb, p);
                jo[3 * r + 2] = -1.0;
            }
        }
        Ok(())
    }
}

/// Factory of the `plane-contact` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct PlaneContactFactory;

impl MeasurementFactory for PlaneContactFactory {
    fn type_name(&self) -> &str {
        "plane-contact"
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &["normal"]
    }

    fn parameters(&self) -> &[&str] {
        &["tilt_x", "tilt_y", "offset"]
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let normal = match config.get("normal") {
            None | Some(serde_json::Value::Null) => [0.0, 0.0, 1.0],
            Some(v) => {
                let xs: Vec<f64> = v
                    .as_array()
                    .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                    .unwrap_or_default();
                match xs.as_slice() {
                    [x, y, z] => [*x, *y, *z],
                    _ => {
                        return Err(PluginError::Config(format!(
                            "`normal` must be three numbers [x, y, z], got {v}"
                        )));
                    }
                }
            }
        };
        Ok(Box::new(PlaneContact::new(table.rows, normal)?))
    }
}

kincal_plugin_sdk::export_plugin!(PlaneContactFactory);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_give_what_the_whole_evaluation_gives() {
        use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
        // two full blocks and a short one
        let rows = 2 * BLOCK_ROWS + 37;
        let poses = OwnedPoses::random(rows, 9, 7);
        let m = PlaneContact::new(rows, [0.1, 0.0, 1.0]).unwrap();
        let blocks = m.blocks();
        assert_eq!(blocks.len(), 3);
        assert_eq!(blocks[2].rows, (2 * BLOCK_ROWS..rows).collect::<Vec<_>>());
        Block::check_cover(&blocks, m.residual_count(), rows).unwrap();
        let d = block_difference(&m, &poses, &[0.05, -0.1, 0.3]).unwrap();
        assert!(d <= 1e-15, "{d}");
    }

    #[test]
    fn eigen_of_a_known_matrix() {
        // eigenvalues 1, 2, 4 with a rotated basis
        let (c, s) = (0.6f64, 0.8f64);
        let q = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let d = [2.0, 4.0, 1.0];
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = (0..3).map(|k| q[i][k] * d[k] * q[j][k]).sum();
            }
        }
        let (vals, vecs) = symmetric_eigen(m);
        assert!((vals[0] - 1.0).abs() < 1e-12 && (vals[2] - 4.0).abs() < 1e-12);
        assert!((vecs[0][2].abs() - 1.0).abs() < 1e-12, "{vecs:?}");
        assert!((vecs[2][0].abs() - 0.8).abs() < 1e-12, "{vecs:?}");
    }

    #[test]
    fn initial_plane_is_the_fitted_plane_and_jacobian_matches_differences() {
        let m = PlaneContact::new(6, [0.1, 0.0, 1.0]).unwrap();
        let (a, b, off) = (0.2, -0.3, 0.4);
        let n = m.normal(a, b);
        let f = reference_frame(&n);
        let pts: Vec<V3> = [
            (0.1, 0.2),
            (-0.3, 0.5),
            (0.7, -0.1),
            (0.0, 0.0),
            (1.0, 1.0),
            (-1.0, 0.3),
        ]
        .iter()
        .map(|&(x, y)| {
            let mut p = [n[0] * off, n[1] * off, n[2] * off];
            for k in 0..3 {
                p[k] += x * f[0][k] + y * f[1][k];
            }
            p
        })
        .collect();
        let rot = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; 6];
        let poses = Poses {
            rows: 6,
            n_kin: 0,
            position: &pts,
            rotation: &rot,
            dpos: &[],
            drot: &[],
        };
        let x0 = m.initial_own(&poses, &[0.0; 3]).unwrap();
        for (u, v) in x0.iter().zip([a, b, off]) {
            assert!((u - v).abs() < 1e-12, "{x0:?}");
        }
        let own = [0.05, 0.1, 0.3];
        let mut r = vec![0.0; 6];
        let mut jo = vec![0.0; 18];
        m.evaluate(
            &poses,
            &own,
            Output {
                residuals: &mut r,
                jac_kin: None,
                jac_own: Some(&mut jo),
            },
        )
        .unwrap();
        for k in 0..3 {
            let mut o = own;
            o[k] += 1e-7;
            let mut r2 = vec![0.0; 6];
            m.evaluate(
                &poses,
                &o,
                Output {
                    residuals: &mut r2,
                    jac_kin: None,
                    jac_own: None,
                },
            )
            .unwrap();
            for i in 0..6 {
                let fd = (r2[i] - r[i]) / 1e-7;
                assert!(
                    (fd - jo[3 * i + k]).abs() < 1e-6,
                    "param {k} row {i}: {fd} vs {}",
                    jo[3 * i + k]
                );
            }
        }
    }
}
