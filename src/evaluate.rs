//! Held-out evaluation (`evaluate:`): [`EvalSet`] and [`evaluate_set`] (re-exported by
//! [`crate::calibrate`]; here so that model extensions use it without depending on the run).

use crate::kinematics::KinematicModel;
use nalgebra::Vector3;

/// A held-out set of fixed-point series (`evaluate:` in the config).
#[derive(Debug, Clone)]
pub struct EvalSet {
    /// Name.
    pub name: String,
    /// Series: label and joint vectors.
    pub series: Vec<(String, Vec<Vec<f64>>)>,
    /// Known distance between the means of the first two series (m).
    pub length: Option<f64>,
}

impl EvalSet {
    /// Why the set cannot be scored, if it cannot: no poses, or a series with fewer than 2
    /// (a point's distance from the mean of itself is 0: a check of nothing reads as perfect).
    pub fn unusable(&self) -> Option<String> {
        let poses: usize = self.series.iter().map(|(_, q)| q.len()).sum();
        if poses == 0 {
            return Some(
                "no usable rows (the data is empty, or every row was skipped as invalid): a \
                 held-out check of nothing would read as a perfect 0 mm; fix the data or \
                 remove the entry"
                    .into(),
            );
        }
        let thin: Vec<String> = (self.series.iter())
            .filter(|(_, q)| q.len() < 2)
            .map(|(n, q)| format!("`{}` ({} pose)", crate::input::shorten(n), q.len()))
            .collect();
        (!thin.is_empty()).then(|| {
            format!(
                "series {} of fewer than 2 poses: a fixed point is checked by the spread of its \
                 poses, so it needs at least 2",
                thin.join(", ")
            )
        })
    }
}

/// Fixed-point figures of merit of a model on held-out series (the MUKCa protocol).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EvalMetrics {
    /// Mean over all poses of the distance of each tool point from its series mean (m).
    pub consistency: f64,
    /// RMS over all poses of that distance (m).
    pub rms: f64,
    /// `| |mean_0 - mean_1| - length |` (m), where a length is known.
    pub distance_error: Option<f64>,
}

/// Evaluate kinematic parameters `p` of `model` on a held-out set (NaN figures for a set
/// without poses, never 0: see [`EvalSet::unusable`]).
pub fn evaluate_set(model: &KinematicModel, p: &[f64], set: &EvalSet) -> EvalMetrics {
    let prep = model.prepare(p);
    let mut sum = 0.0;
    let mut sum2 = 0.0;
    let mut n = 0usize;
    let mut means = Vec::new();
    for (_, rows) in &set.series {
        let pts: Vec<Vector3<f64>> = rows.iter().map(|q| prep.pose(q).position).collect();
        let mean = pts.iter().sum::<Vector3<f64>>() / pts.len().max(1) as f64;
        for p in &pts {
            let d = (p - mean).norm();
            sum += d;
            sum2 += d * d;
            n += 1;
        }
        means.push(mean);
    }
    let distance_error = match (set.length, means.as_slice()) {
        (Some(l), [a, b, ..]) => Some(((a - b).norm() - l).abs()),
        _ => None,
    };
    EvalMetrics {
        consistency: sum / n as f64,
        rms: (sum2 / n as f64).sqrt(),
        distance_error,
    }
}
