//! `distance`: the distance between the mean points of two probe series equals a known
//! length (two sockets or holes a known distance apart). It holds the scale of a run that
//! otherwise has only point constraints.
#![warn(missing_docs)]

use kincal_plugin_sdk::{
    Gauge, Measurement, MeasurementFactory, Output, PluginError, Poses, ResidualGroup, Table,
    config_f64,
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

fn mean_of(poses: &Poses<'_>, rows: &[usize]) -> [f64; 3] {
    let mut m = [0.0; 3];
    for &r in rows {
        for c in 0..3 {
            m[c] += poses.position[r][c] / rows.len() as f64;
        }
    }
    m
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
        let (ma, mb) = (mean_of(poses, &self.a), mean_of(poses, &self.b));
        let d = [ma[0] - mb[0], ma[1] - mb[1], ma[2] - mb[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        out.residuals[0] = self.weight * (len - self.length);
        if let Some(jac) = out.jac_kin {
            if poses.dpos.is_empty() || len == 0.0 {
                return Ok(());
            }
            let nk = poses.n_kin;
            let u = [d[0] / len, d[1] / len, d[2] / len];
            for (rows, sign) in [(&self.a, 1.0), (&self.b, -1.0)] {
                let f = sign * self.weight / rows.len() as f64;
                for &r in rows.iter() {
                    for c in 0..3 {
                        let src = &poses.dpos[(r * 3 + c) * nk..(r * 3 + c + 1) * nk];
                        for (j, s) in jac.iter_mut().zip(src) {
                            *j += f * u[c] * s;
                        }
                    }
                }
            }
        }
        Ok(())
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
