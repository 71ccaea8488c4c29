//! `probe-point`: the fixed-point criterion of the seed paper (Yukhimets & Gubankov 2023).
//!
//! The probe tip is placed on the same fixed point in many orientations; with the right
//! parameters all computed tool points of one series coincide. The criterion (eq. 8) is
//! `J = sum_i sum_{j<s} |x_j - x_s|^2`. By the identity
//! `sum_{j<s} |x_j - x_s|^2 = m * sum_j |x_j - mean|^2` the same `J`, the same gradient and
//! the same Gauss-Newton matrix come from `m` centroid residuals `sqrt(m) (x_j - mean)` per
//! series (the default, `criterion: centroid`) instead of the `m (m - 1) / 2` pairwise
//! differences of eq. 10 (`criterion: pairwise`).
#![warn(missing_docs)]

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, PluginError, Poses, ResidualGroup,
    Table, Unit, config_str,
};

/// Which residual form of the criterion to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criterion {
    /// `sqrt(m) (x_j - mean)`: `m` residual points per series.
    Centroid,
    /// `x_j - x_s` for every pair `j < s` (eq. 10).
    Pairwise,
}

/// The probe-point measurement: one series per fixed point.
#[derive(Debug, Clone)]
pub struct ProbePoint {
    criterion: Criterion,
    series: Vec<(String, Vec<usize>)>,
    offsets: Vec<usize>,
    count: usize,
}

impl ProbePoint {
    /// Build from series (label, rows). Each series needs at least two rows.
    pub fn new(
        criterion: Criterion,
        series: Vec<(String, Vec<usize>)>,
    ) -> Result<Self, PluginError> {
        if series.is_empty() {
            return Err(PluginError::Data(
                "no series: probe-point data needs at least one series of poses".into(),
            ));
        }
        let mut offsets = Vec::with_capacity(series.len());
        let mut count = 0;
        for (name, rows) in &series {
            if rows.len() < 2 {
                return Err(PluginError::Data(format!(
                    "series `{name}` has {} pose(s); a fixed point needs at least 2 (better 10 or more) in different orientations",
                    rows.len()
                )));
            }
            offsets.push(count);
            count += 3 * match criterion {
                Criterion::Centroid => rows.len(),
                Criterion::Pairwise => rows.len() * (rows.len() - 1) / 2,
            };
        }
        Ok(ProbePoint {
            criterion,
            series,
            offsets,
            count,
        })
    }

    /// The series (label, rows).
    pub fn series(&self) -> &[(String, Vec<usize>)] {
        &self.series
    }
}

/// Largest angle (rad) between the tool orientation of any pose of a series and its first
/// pose: the pivot (TCP) needs orientation spread.
fn orientation_spread(poses: &Poses<'_>, mut rows: impl Iterator<Item = usize>) -> f64 {
    let Some(first) = rows.next() else {
        return 0.0;
    };
    let r0 = &poses.rotation[first];
    let mut worst: f64 = 0.0;
    for r in rows {
        let r1 = &poses.rotation[r];
        // trace(R0^T R1) = sum of elementwise products (column-major both)
        let tr: f64 = r0.iter().zip(r1.iter()).map(|(a, b)| a * b).sum();
        let c = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0);
        worst = worst.max(c.acos());
    }
    worst
}

/// The error of a series whose poses all have the same tool orientation (`spread`, rad).
fn check_spread(name: &str, spread: f64, poses: usize) -> Result<(), PluginError> {
    if spread < 1e-3 {
        return Err(PluginError::Data(format!(
            "series `{name}`: all {poses} poses have the same tool orientation (spread {spread:.2e} rad); \
             the probe tip (TCP) is unidentifiable from it: record the point in varied orientations"
        )));
    }
    Ok(())
}

impl Measurement for ProbePoint {
    fn uses_rotation_jacobian(&self) -> bool {
        false
    }
    fn gauge(&self) -> Gauge {
        Gauge::SIMILARITY
    }

    fn residual_count(&self) -> usize {
        self.count
    }

    fn dof(&self) -> usize {
        // centroid residuals of a series sum to zero: 3 (m - 1) independent values; the
        // pairwise form carries the same information (same normal matrix)
        self.series
            .iter()
            .map(|(_, rows)| 3 * (rows.len() - 1))
            .sum()
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        self.series
            .iter()
            .enumerate()
            .map(|(i, (name, rows))| ResidualGroup {
                name: name.clone(),
                rows: rows.clone(),
                residuals: self.offsets[i]..self.end_of(i),
                stride: 3,
            })
            .collect()
    }

    fn group_unit(&self, group: usize) -> (f64, Unit) {
        // a residual point over this scale is a distance from the series mean (m): the
        // centroid form is `sqrt(m) (x_j - mean)`; the pairwise differences have the mean
        // square `2m / (m - 1)` times that of the distances from the mean (exact for the RMS;
        // a largest pair difference reads as that many distances)
        let m = self.series.get(group).map_or(1, |(_, r)| r.len()).max(2) as f64;
        match self.criterion {
            Criterion::Centroid => (m.sqrt(), Unit::Metre),
            Criterion::Pairwise => ((2.0 * m / (m - 1.0)).sqrt(), Unit::Metre),
        }
    }

    fn check(&self, poses: &Poses<'_>) -> Result<(), PluginError> {
        for (name, rows) in &self.series {
            check_spread(
                name,
                orientation_spread(poses, rows.iter().copied()),
                rows.len(),
            )?;
        }
        Ok(())
    }

    fn check_block(&self, block: usize, poses: &Poses<'_>) -> Option<Result<(), PluginError>> {
        // a block is a series, its poses in the series' order
        let (name, rows) = self.series.get(block)?;
        if poses.rows != rows.len() || rows.is_empty() {
            return Some(Err(PluginError::Other(format!(
                "check_block({block}): {} poses for a series of {}",
                poses.rows,
                rows.len()
            ))));
        }
        Some(check_spread(
            name,
            orientation_spread(poses, 0..rows.len()),
            rows.len(),
        ))
    }

    fn evaluate(
        &self,
        poses: &Poses<'_>,
        _own: &[f64],
        mut out: Output<'_>,
    ) -> Result<(), PluginError> {
        let nk = poses.n_kin;
        let want_jac = out.jac_kin.is_some() && !poses.dpos.is_empty();
        let mut mean_d = vec![0.0; 3 * nk];
        for (si, (_, rows)) in self.series.iter().enumerate() {
            let (s, e) = (self.offsets[si], self.end_of(si));
            let jac = (out.jac_kin.as_deref_mut())
                .filter(|_| want_jac)
                .map(|j| &mut j[s * nk..e * nk]);
            series_into(
                self.criterion,
                poses,
                rows.len(),
                |j| rows[j],
                &mut out.residuals[s..e],
                jac,
                &mut mean_d,
            );
        }
        Ok(())
    }

    fn blocks(&self) -> Vec<Block> {
        // a series is a block: its residuals see the poses of its rows only
        (self.series.iter().enumerate())
            .map(|(si, (_, rows))| Block {
                rows: rows.clone(),
                residuals: self.offsets[si]..self.end_of(si),
            })
            .collect()
    }

    fn evaluate_block(
        &self,
        block: usize,
        poses: &Poses<'_>,
        _own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        let m = self.series.get(block).map_or(0, |(_, rows)| rows.len());
        if m == 0 || poses.rows != m {
            return Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses for a series of {m}",
                poses.rows
            )));
        }
        let want_jac = out.jac_kin.is_some() && !poses.dpos.is_empty();
        let mut mean_d = vec![0.0; 3 * poses.n_kin];
        series_into(
            self.criterion,
            poses,
            m,
            |j| j,
            out.residuals,
            out.jac_kin.filter(|_| want_jac),
            &mut mean_d,
        );
        Ok(())
    }
}

impl ProbePoint {
    /// End of the residual range of series `si`.
    fn end_of(&self, si: usize) -> usize {
        self.offsets.get(si + 1).copied().unwrap_or(self.count)
    }
}

/// Residuals (and, with `jac`, their Jacobian rows) of one series of `m` poses, pose `j` being
/// row `row(j)` of `poses`, into the series' own ranges `res` and `jac`; `mean_d` is scratch
/// (`3 n_kin`). The one computation behind [`ProbePoint::evaluate`] and
/// [`ProbePoint::evaluate_block`], so both give the same bits.
fn series_into(
    criterion: Criterion,
    poses: &Poses<'_>,
    m: usize,
    row: impl Fn(usize) -> usize,
    res: &mut [f64],
    mut jac: Option<&mut [f64]>,
    mean_d: &mut [f64],
) {
    let nk = poses.n_kin;
    let dpos = |r: usize| &poses.dpos[r * 3 * nk..(r + 1) * 3 * nk];
    match criterion {
        Criterion::Centroid => {
            let w = (m as f64).sqrt();
            let mut mean = [0.0; 3];
            for j in 0..m {
                for c in 0..3 {
                    mean[c] += poses.position[row(j)][c] / m as f64;
                }
            }
            for j in 0..m {
                let r = row(j);
                for c in 0..3 {
                    res[3 * j + c] = w * (poses.position[r][c] - mean[c]);
                }
            }
            if let Some(jac) = jac {
                mean_d.iter_mut().for_each(|v| *v = 0.0);
                for j in 0..m {
                    for (a, b) in mean_d.iter_mut().zip(dpos(row(j))) {
                        *a += b / m as f64;
                    }
                }
                for j in 0..m {
                    let dst = &mut jac[3 * j * nk..(3 * j + 3) * nk];
                    for ((d, s), mu) in dst.iter_mut().zip(dpos(row(j))).zip(&*mean_d) {
                        *d = w * (s - mu);
                    }
                }
            }
        }
        Criterion::Pairwise => {
            let mut k = 0;
            for a in 0..m {
                for b in a + 1..m {
                    let (ra, rb) = (row(a), row(b));
                    for c in 0..3 {
                        res[k + c] = poses.position[ra][c] - poses.position[rb][c];
                    }
                    if let Some(jac) = jac.as_deref_mut() {
                        let dst = &mut jac[k * nk..(k + 3) * nk];
                        for ((d, x), y) in dst.iter_mut().zip(dpos(ra)).zip(dpos(rb)) {
                            *d = x - y;
                        }
                    }
                    k += 3;
                }
            }
        }
    }
}

/// Factory of the built-in `probe-point` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct ProbePointFactory;

impl MeasurementFactory for ProbePointFactory {
    fn type_name(&self) -> &str {
        "probe-point"
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &["criterion"]
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let criterion = match config_str(config, "criterion")? {
            None | Some("centroid") => Criterion::Centroid,
            Some("pairwise") => Criterion::Pairwise,
            Some(other) => {
                return Err(PluginError::Config(format!(
                    "`criterion: {other}` is unknown; use `centroid` (default) or `pairwise`"
                )));
            }
        };
        if table.series.len() != table.rows {
            return Err(PluginError::Data(
                "probe-point data needs a series label per row (a `series` column, or `series:` files)".into(),
            ));
        }
        Ok(Box::new(ProbePoint::new(criterion, table.groups())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poses_of(points: &[[f64; 3]]) -> (Vec<[f64; 3]>, Vec<[f64; 9]>) {
        let rot = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        (points.to_vec(), vec![rot; points.len()])
    }

    #[test]
    fn centroid_and_pairwise_give_the_same_criterion() {
        let pts = [
            [0.1, 0.2, 0.3],
            [0.11, 0.19, 0.31],
            [0.09, 0.22, 0.28],
            [0.1, 0.2, 0.33],
        ];
        let (p, r) = poses_of(&pts);
        let poses = Poses {
            rows: 4,
            n_kin: 0,
            position: &p,
            rotation: &r,
            dpos: &[],
            drot: &[],
        };
        let series = vec![("a".to_string(), vec![0, 1, 2, 3])];
        let mut js = Vec::new();
        for c in [Criterion::Centroid, Criterion::Pairwise] {
            let m = ProbePoint::new(c, series.clone()).unwrap();
            let mut res = vec![0.0; m.residual_count()];
            m.evaluate(
                &poses,
                &[],
                Output {
                    residuals: &mut res,
                    jac_kin: None,
                    jac_own: None,
                },
            )
            .unwrap();
            js.push(m.criterion(&res));
        }
        // direct eq. 8
        let mut direct = 0.0;
        for a in 0..4 {
            for b in a + 1..4 {
                for c in 0..3 {
                    direct += (pts[a][c] - pts[b][c]) * (pts[a][c] - pts[b][c]);
                }
            }
        }
        assert!(
            (js[0] - direct).abs() < 1e-15 && (js[1] - direct).abs() < 1e-15,
            "{js:?} vs {direct}"
        );
    }

    /// Series of different sizes, rows interleaved and out of order.
    fn scattered_series(rows: usize, sizes: &[usize]) -> Vec<(String, Vec<usize>)> {
        let mut order: Vec<usize> = (0..rows).collect();
        // a fixed permutation: every 7th row first, then the rest reversed
        order.sort_by_key(|&i| (i % 7 != 0, std::cmp::Reverse(i)));
        let mut it = order.into_iter();
        (sizes.iter().enumerate())
            .map(|(k, &m)| (format!("s{k}"), it.by_ref().take(m).collect()))
            .collect()
    }

    #[test]
    fn blocks_give_what_the_whole_evaluation_gives() {
        use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
        let sizes = [5, 2, 13, 40, 3];
        let rows: usize = sizes.iter().sum();
        let poses = OwnedPoses::random(rows, 7, 3);
        for c in [Criterion::Centroid, Criterion::Pairwise] {
            let m = ProbePoint::new(c, scattered_series(rows, &sizes)).unwrap();
            let blocks = m.blocks();
            assert_eq!(blocks.len(), sizes.len());
            assert_eq!(blocks[2].rows, m.series()[2].1, "a block is a series");
            Block::check_cover(&blocks, m.residual_count(), rows).unwrap();
            let d = block_difference(&m, &poses, &[]).unwrap();
            assert!(d <= 1e-12, "{c:?}: {d}");
        }
        // the poses of a block must be those of its rows
        let m = ProbePoint::new(Criterion::Centroid, scattered_series(rows, &sizes)).unwrap();
        let view = poses.view(false);
        let mut res = vec![0.0; 3 * sizes[0]];
        let err = m
            .evaluate_block(
                0,
                &view,
                &[],
                Output {
                    residuals: &mut res,
                    jac_kin: None,
                    jac_own: None,
                },
            )
            .unwrap_err();
        assert!(err.to_string().contains("poses for a series of 5"), "{err}");
    }

    #[test]
    fn a_series_with_one_pose_is_refused() {
        let err = ProbePoint::new(Criterion::Centroid, vec![("p0".into(), vec![0])]).unwrap_err();
        assert!(err.to_string().contains("`p0` has 1 pose"), "{err}");
    }
}
