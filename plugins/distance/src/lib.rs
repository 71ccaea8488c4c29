//! `distance`: the distance between the mean points of two probe series equals a known
//! length (two sockets or holes a known distance apart). It holds the scale of a run that
//! otherwise has only point constraints.
#![warn(missing_docs)]

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, PluginError, Poses, ResidualGroup,
    Table, config_f64,
};

/// A known distance between the mean tool points of two series.
#[derive(Debug, Clone)]
pub struct Distance {
    a: Vec<usize>,
    b: Vec<usize>,
    length: f64,
    weight: f64,
    label: String,
}

impl Distance {
    /// Two series (rows), the known length in metres, and the residual weight. The default
    /// weight (`None`) gives the residual the same weight per unit of pointing noise as the
    /// centroid residuals of probe-point series of the same size:
    /// `sqrt(mean m) / sqrt(1/m_a + 1/m_b)`.
    pub fn new(
        label: String,
        a: Vec<usize>,
        b: Vec<usize>,
        length: f64,
        weight: Option<f64>,
    ) -> Result<Self, PluginError> {
        if a.is_empty() || b.is_empty() {
            return Err(PluginError::Data(format!(
                "distance `{label}`: both series need at least one pose"
            )));
        }
        if !(length.is_finite() && length > 0.0) {
            return Err(PluginError::Config(format!(
                "`length` must be a positive number of metres, got {length}"
            )));
        }
        let (ma, mb) = (a.len() as f64, b.len() as f64);
        let weight = weight.unwrap_or(((ma + mb) / 2.0).sqrt() / (1.0 / ma + 1.0 / mb).sqrt());
        if !(weight.is_finite() && weight > 0.0) {
            return Err(PluginError::Config(format!(
                "`weight` must be positive, got {weight}"
            )));
        }
        Ok(Distance {
            a,
            b,
            length,
            weight,
            label,
        })
    }
}

/// Row of `poses` of pose `j` of a series.
type RowOf<'a> = dyn Fn(usize) -> usize + 'a;

/// Mean tool point of `m` rows, row `row(j)` of `poses` for `j < m`.
fn mean_of(poses: &Poses<'_>, m: usize, row: impl Fn(usize) -> usize) -> [f64; 3] {
    let mut p = [0.0; 3];
    for j in 0..m {
        for c in 0..3 {
            p[c] += poses.position[row(j)][c] / m as f64;
        }
    }
    p
}

impl Measurement for Distance {
    fn uses_rotation_jacobian(&self) -> bool {
        false
    }
    fn gauge(&self) -> Gauge {
        Gauge::RIGID
    }

    fn residual_count(&self) -> usize {
        1
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        let mut rows = self.a.clone();
        rows.extend(&self.b);
        vec![ResidualGroup {
            name: self.label.clone(),
            rows,
            residuals: 0..1,
            stride: 1,
        }]
    }

    fn evaluate(
        &self,
        poses: &Poses<'_>,
        _own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        self.into(poses, |j| self.a[j], |j| self.b[j], out);
        Ok(())
    }

    fn blocks(&self) -> Vec<Block> {
        // one residual from the rows of both series: the block sees `a` then `b`
        let mut rows = self.a.clone();
        rows.extend(&self.b);
        vec![Block {
            rows,
            residuals: 0..1,
        }]
    }

    fn evaluate_block(
        &self,
        block: usize,
        poses: &Poses<'_>,
        _own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        let na = self.a.len();
        if block != 0 || poses.rows != na + self.b.len() {
            return Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses for a block of {} rows",
                poses.rows,
                na + self.b.len()
            )));
        }
        self.into(poses, |j| j, |j| na + j, out);
        Ok(())
    }
}

impl Distance {
    /// The residual (and its kinematic Jacobian row, if asked), pose `j` of series `a` being
    /// row `ra(j)` of `poses` and likewise for `b`: the one computation behind `evaluate` and
    /// `evaluate_block`.
    fn into(
        &self,
        poses: &Poses<'_>,
        ra: impl Fn(usize) -> usize,
        rb: impl Fn(usize) -> usize,
        out: Output<'_>,
    ) {
        let (ma, mb) = (
            mean_of(poses, self.a.len(), &ra),
            mean_of(poses, self.b.len(), &rb),
        );
        let d = [ma[0] - mb[0], ma[1] - mb[1], ma[2] - mb[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        out.residuals[0] = self.weight * (len - self.length);
        if let Some(jac) = out.jac_kin {
            if poses.dpos.is_empty() || len == 0.0 {
                return;
            }
            let nk = poses.n_kin;
            let u = [d[0] / len, d[1] / len, d[2] / len];
            let sides: [(usize, &RowOf, f64); 2] =
                [(self.a.len(), &ra, 1.0), (self.b.len(), &rb, -1.0)];
            for (m, row, sign) in sides {
                let f = sign * self.weight / m as f64;
                for j in 0..m {
                    let r = row(j);
                    for c in 0..3 {
                        let src = &poses.dpos[(r * 3 + c) * nk..(r * 3 + c + 1) * nk];
                        for (j, s) in jac.iter_mut().zip(src) {
                            *j += f * u[c] * s;
                        }
                    }
                }
            }
        }
    }
}

/// Factory of the built-in `distance` type. Its table holds exactly two series (the host
/// draws them from the series named in `between`).
#[derive(Debug, Default, Clone, Copy)]
pub struct DistanceFactory;

impl MeasurementFactory for DistanceFactory {
    fn type_name(&self) -> &str {
        "distance"
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &["between", "length", "weight"]
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let length = config_f64(config, "length")?
            .ok_or_else(|| PluginError::Config("`length` (metres) is required".into()))?;
        let weight = config_f64(config, "weight")?;
        let groups = table.groups();
        if groups.len() != 2 {
            return Err(PluginError::Config(format!(
                "`between` must name exactly two series, got {}",
                groups.len()
            )));
        }
        let label = format!("{}-{}", groups[0].0, groups[1].0);
        let mut it = groups.into_iter();
        let (a, b) = (
            it.next().map(|g| g.1).unwrap_or_default(),
            it.next().map(|g| g.1).unwrap_or_default(),
        );
        Ok(Box::new(Distance::new(label, a, b, length, weight)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_block_gives_what_the_whole_evaluation_gives() {
        use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
        let poses = OwnedPoses::random(30, 8, 9);
        // interleaved series of different sizes, a row shared by both
        let a: Vec<usize> = (0..30).step_by(2).collect();
        let b: Vec<usize> = (1..30).step_by(3).chain([4]).collect();
        let m = Distance::new("ab".into(), a.clone(), b.clone(), 0.4, None).unwrap();
        let blocks = m.blocks();
        assert_eq!(blocks.len(), 1);
        assert_eq!(blocks[0].rows.len(), a.len() + b.len());
        Block::check_cover(&blocks, 1, 30).unwrap();
        let d = block_difference(&m, &poses, &[]).unwrap();
        assert!(d <= 1e-12, "{d}");
    }
}
