//! Residual points of a calibration problem for the robust losses ([`crate::solver::robust`])
//! and the per-row outlier flags of the report.
//!
//! Every residual group of a measurement with stride 3 gives point residuals (a probe-point
//! row in the centroid form, a pair in the pairwise form), stride 1 gives scalars; residuals
//! outside any group are scalars on their own. A probe-point series in the centroid form
//! (`sqrt(m) (x_j - mean)`, one point per row, points summing to zero) is marked *centred*
//! with norm `sqrt(m)`, so the robust fit re-centres it on the weighted mean and measures
//! point lengths in metres.

use crate::problem::Problem;
use crate::solver::robust::{PointGroup, Robust};
use serde::Serialize;

/// A residual point flagged as an outlier: its final IRLS weight is below [`FLAG_WEIGHT`].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Outlier {
    /// Measurement name.
    pub measurement: String,
    /// Series (group) label.
    pub series: String,
    /// Data row of the measurement (0-based), where a point is one row.
    pub row: Option<usize>,
    /// Where the row came from (file and line, or dwell), where known.
    pub origin: Option<String>,
    /// Index of the point within its group.
    pub point: usize,
    /// Length of the point residual at the estimate (m; distance from the weighted series
    /// mean for probe-point rows).
    pub distance: f64,
    /// Final IRLS weight.
    pub weight: f64,
}

/// A point whose final IRLS weight is below this counts less than half: it is reported as an
/// outlier (Cauchy: longer than the loss scale; Huber: longer than twice the scale).
pub const FLAG_WEIGHT: f64 = 0.5;

/// Where each point of a layout came from: (measurement index, group label, rows of the
/// group if one point per row).
struct PointOrigin {
    measurement: usize,
    series: String,
    rows: Option<Vec<usize>>,
}

fn build(problem: &Problem, x: &[f64]) -> (Vec<PointGroup>, Vec<PointOrigin>) {
    let mut r = vec![0.0; problem.n_residuals];
    let have_r = problem.evaluate(x, &mut r, None).is_ok();
    let mut covered = vec![false; problem.n_residuals];
    let mut layout = Vec::new();
    let mut origin = Vec::new();
    for (k, g) in problem.groups() {
        let stride = g.stride.max(1);
        if g.residuals.len() % stride != 0 || g.residuals.end > problem.n_residuals {
            continue;
        }
        let points = g.residuals.len() / stride;
        let one_per_row = points == g.rows.len();
        // Centroid form: one point per row and the points sum to zero.
        let centred = problem.instances[k].type_name == "probe-point"
            && stride == 3
            && one_per_row
            && have_r
            && {
                let mut sum = [0.0; 3];
                let mut mag = 0.0;
                for p in 0..points {
                    for c in 0..3 {
                        let v = r[g.residuals.start + 3 * p + c];
                        sum[c] += v;
                        mag += v.abs();
                    }
                }
                sum.iter().all(|s| s.abs() <= 1e-9 * mag + 1e-300)
            };
        for i in g.residuals.clone() {
            covered[i] = true;
        }
        let norm = if centred {
            (g.rows.len() as f64).sqrt()
        } else {
            1.0
        };
        layout.push(PointGroup {
            residuals: g.residuals.clone(),
            stride,
            centred,
            norm,
            robust: down_weightable(problem, k),
        });
        origin.push(PointOrigin {
            measurement: k,
            series: g.name.clone(),
            rows: one_per_row.then(|| g.rows.clone()),
        });
    }
    for (i, c) in covered.iter().enumerate() {
        if !c {
            let k = problem
                .instances
                .iter()
                .rposition(|inst| inst.res_start <= i)
                .unwrap_or(0);
            layout.push(PointGroup {
                residuals: i..i + 1,
                stride: 1,
                centred: false,
                norm: 1.0,
                robust: down_weightable(problem, k),
            });
            origin.push(PointOrigin {
                measurement: k,
                series: format!("residual {i}"),
                rows: None,
            });
        }
    }
    (layout, origin)
}

/// Whether the robust loss may down-weight the rows of measurement `k`: only measurements
/// blind to every gauge of a point constraint (probe points: base motion and scale). A
/// measurement that fixes a gauge (a known distance fixes the scale, a tracker the base and
/// the scale) is never down-weighted, or the loss could remove exactly the rows that hold
/// the robot's size and let it collapse.
pub fn down_weightable(problem: &Problem, k: usize) -> bool {
    let g = problem.instances[k].measurement.gauge();
    g.translation && g.rotation && g.scale
}

/// The residual points of `problem` at full parameters `x` (every residual covered once).
pub fn layout(problem: &Problem, x: &[f64]) -> Vec<PointGroup> {
    build(problem, x).0
}

/// The points of a robust solve with a weight below [`FLAG_WEIGHT`], with their rows and origins
/// (`origins[k][row]` for measurement `k`, may be empty). `x` must be the point the layout
/// was built at (the start).
pub fn flagged(
    problem: &Problem,
    x: &[f64],
    robust: &Robust,
    origins: &[kincal_plugin_sdk::Origins],
) -> Vec<Outlier> {
    let (layout, from) = build(problem, x);
    let mut out = Vec::new();
    let mut p0 = 0;
    for (g, o) in layout.iter().zip(&from) {
        for p in 0..g.points() {
            let (e, w) = (robust.lengths[p0 + p], robust.weights[p0 + p]);
            if w < FLAG_WEIGHT {
                let row = o.rows.as_ref().map(|rows| rows[p]);
                out.push(Outlier {
                    measurement: problem.instances[o.measurement].name.clone(),
                    series: o.series.clone(),
                    row,
                    origin: row.and_then(|r| {
                        origins
                            .get(o.measurement)
                            .and_then(|v| v.get(r))
                            .map(|o| o.to_string())
                    }),
                    point: p,
                    distance: e,
                    weight: w,
                });
            }
        }
        p0 += g.points();
    }
    out
}
