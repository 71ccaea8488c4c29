//! Robust losses by iteratively reweighted least squares (IRLS) around any solver.
//!
//! The robust criterion is `sum_p rho(e_p)` over residual *points* `p`: a point is a block of
//! `stride` residuals (3 for a probe-point row, 1 for a scalar such as a distance), `e_p` its
//! length in metres (the block norm divided by the group's `norm`, e.g. `sqrt(m)` for the
//! probe-point centroid form). With `c` the loss scale:
//! - Huber: weight `w(e) = min(1, c / e)`;
//! - Cauchy: weight `w(e) = 1 / (1 + (e / c)^2)`.
//!
//! Each IRLS round solves the weighted problem [`Reweighted`] (an ordinary [`LeastSquares`]
//! adapter with the weights held fixed, so LM and the trust region are used unchanged) from
//! the previous estimate, then recomputes the weights at the new estimate. The first round
//! (all weights 1) is the ordinary fit. Both losses are concave in `e^2`, so each round
//! lowers `sum rho` (IRLS is a majorise-minimise iteration for them).
//!
//! *Centred* groups (the probe-point centroid form: residuals `sqrt(m) (x_j - mean)`) are
//! deviations from an unknown common point (the fixed point) that the plain criterion
//! eliminates as the unweighted mean, which an outlier drags along. The adapter re-centres
//! such a group on the *weighted* mean, `sqrt(w_j) (r_j - sum_k w_k r_k / sum_k w_k)`, which is
//! the exact elimination of the fixed point from the weighted problem: the IRLS then solves
//! the M-estimation problem with the fixed points as free parameters.

use super::{EvalError, Iteration, LeastSquares, SettingsError, Solution, Status};
use nalgebra::DMatrix;
use std::ops::Range;

/// Which robust loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LossKind {
    /// Quadratic up to the scale, linear beyond.
    Huber,
    /// `c^2 / 2 ln(1 + (e / c)^2)`: outliers lose influence entirely.
    Cauchy,
}

/// A robust loss with its scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loss {
    /// Which loss.
    pub kind: LossKind,
    /// Scale `c` (m): residual point lengths above it are down-weighted.
    pub scale: f64,
}

impl Loss {
    /// Parse a config name (`huber`, `cauchy`) and scale (SI); the message names the key.
    pub fn parse(name: &str, scale: Option<f64>) -> Result<Loss, SettingsError> {
        let kind = match name {
            "huber" => LossKind::Huber,
            "cauchy" => LossKind::Cauchy,
            other => return Err(SettingsError::UnknownLoss(other.to_string())),
        };
        let scale = scale.ok_or(SettingsError::MissingLossScale)?;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(SettingsError::OutOfRange {
                key: "loss_scale",
                rule: "a positive length",
                value: scale,
            });
        }
        Ok(Loss { kind, scale })
    }

    /// Name used in reports.
    pub fn as_str(&self) -> &'static str {
        match self.kind {
            LossKind::Huber => "huber",
            LossKind::Cauchy => "cauchy",
        }
    }

    /// IRLS weight of a residual point of length `e` (m): `rho'(e) / e` normalised to 1 at 0.
    pub fn weight(&self, e: f64) -> f64 {
        let c = self.scale;
        match self.kind {
            LossKind::Huber => {
                if e <= c {
                    1.0
                } else {
                    c / e
                }
            }
            LossKind::Cauchy => 1.0 / (1.0 + (e / c) * (e / c)),
        }
    }
}

/// A group of residual points of the stacked residual vector.
#[derive(Debug, Clone, PartialEq)]
pub struct PointGroup {
    /// Residual indices of the group (a multiple of `stride` long).
    pub residuals: Range<usize>,
    /// Residuals per point.
    pub stride: usize,
    /// The points are deviations from their (unweighted) mean: re-centre on the weighted one.
    pub centred: bool,
    /// The loss may down-weight these points. `false` for measurements that fix a gauge of
    /// the others (a known distance, a tracker): down-weighting them would let the robot
    /// collapse (every length shrinking toward zero makes the probe points coincide).
    pub robust: bool,
    /// Divisor from a point's residual norm to its length in metres.
    pub norm: f64,
}

impl PointGroup {
    /// Number of points.
    pub fn points(&self) -> usize {
        self.residuals.len() / self.stride.max(1)
    }
}

/// Number of points of a layout.
pub fn point_count(layout: &[PointGroup]) -> usize {
    layout.iter().map(PointGroup::points).sum()
}

/// Weighted mean point of a centred group (in residual units).
fn weighted_mean(g: &PointGroup, r: &[f64], w: &[f64]) -> Vec<f64> {
    let mut mean = vec![0.0; g.stride];
    let total: f64 = w.iter().sum();
    if total > 0.0 {
        for (p, wp) in w.iter().enumerate() {
            for c in 0..g.stride {
                mean[c] += wp * r[g.residuals.start + p * g.stride + c] / total;
            }
        }
    }
    mean
}

/// Length (m) of every residual point at residuals `r`, centred groups re-centred with `w`.
pub fn point_lengths(layout: &[PointGroup], r: &[f64], w: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(point_count(layout));
    let mut p0 = 0;
    for g in layout {
        let np = g.points();
        let mean = if g.centred {
            weighted_mean(g, r, &w[p0..p0 + np])
        } else {
            vec![0.0; g.stride]
        };
        for p in 0..np {
            let base = g.residuals.start + p * g.stride;
            let s: f64 = (0..g.stride).map(|c| (r[base + c] - mean[c]).powi(2)).sum();
            out.push(s.sqrt() / g.norm);
        }
        p0 += np;
    }
    out
}

/// The weighted least-squares problem of one IRLS round: residual point `p` times
/// `sqrt(w_p)`, centred groups re-centred on their weighted mean. Its cost is the sum of
/// squares of the weighted residuals.
pub struct Reweighted<'a> {
    /// The plain problem.
    pub inner: &'a dyn LeastSquares,
    /// Its residual points (covering every residual).
    pub layout: &'a [PointGroup],
    /// One weight per point.
    pub weights: &'a [f64],
}

impl Reweighted<'_> {
    /// Apply the weights to residuals `r` and, if given, Jacobian rows `j` in place.
    fn apply(&self, r: &mut [f64], mut j: Option<&mut DMatrix<f64>>) {
        let mut p0 = 0;
        for g in self.layout {
            let np = g.points();
            let w = &self.weights[p0..p0 + np];
            if g.centred {
                let mean = weighted_mean(g, r, w);
                let total: f64 = w.iter().sum();
                if let Some(j) = j.as_deref_mut() {
                    for c in 0..g.stride {
                        let mut mrow = vec![0.0; j.ncols()];
                        for (p, wp) in w.iter().enumerate() {
                            let row = g.residuals.start + p * g.stride + c;
                            for (k, v) in mrow.iter_mut().enumerate() {
                                *v += wp * j[(row, k)] / total;
                            }
                        }
                        for (p, wp) in w.iter().enumerate() {
                            let row = g.residuals.start + p * g.stride + c;
                            let sw = wp.sqrt();
                            for (k, v) in mrow.iter().enumerate() {
                                j[(row, k)] = sw * (j[(row, k)] - v);
                            }
                        }
                    }
                }
                for (p, wp) in w.iter().enumerate() {
                    let sw = wp.sqrt();
                    for c in 0..g.stride {
                        let i = g.residuals.start + p * g.stride + c;
                        r[i] = sw * (r[i] - mean[c]);
                    }
                }
            } else {
                for (p, wp) in w.iter().enumerate() {
                    let sw = wp.sqrt();
                    for c in 0..g.stride {
                        let i = g.residuals.start + p * g.stride + c;
                        r[i] *= sw;
                        if let Some(j) = j.as_deref_mut() {
                            for k in 0..j.ncols() {
                                j[(i, k)] *= sw;
                            }
                        }
                    }
                }
            }
            p0 += np;
        }
    }
}

impl LeastSquares for Reweighted<'_> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        self.inner.residuals(x, r)?;
        self.apply(r, None);
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut DMatrix<f64>) -> Result<(), EvalError> {
        self.inner.jacobian(x, r, j)?;
        self.apply(r, Some(j));
        Ok(())
    }
}

/// IRLS settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IrlsSettings {
    /// Largest number of reweighting rounds.
    pub max_rounds: usize,
    /// Stop when no weight changes by more than this between rounds.
    pub weight_tol: f64,
}

impl Default for IrlsSettings {
    fn default() -> Self {
        IrlsSettings {
            max_rounds: 50,
            weight_tol: 1e-6,
        }
    }
}

/// Result of a robust solve.
#[derive(Debug, Clone)]
pub struct Robust {
    /// The last round's solution of the weighted problem; `history` and `iterations` cover
    /// all rounds, `initial_cost` is the plain criterion at the start (round 1 has weights 1),
    /// `final_cost` the weighted criterion at the estimate.
    pub solution: Solution,
    /// Final weight per point.
    pub weights: Vec<f64>,
    /// Length (m) of every point at the estimate (centred groups on the weighted mean).
    pub lengths: Vec<f64>,
    /// Reweighting rounds performed.
    pub rounds: usize,
}

/// Minimise the robust criterion of `problem` from `x0` by IRLS; `inner` solves one weighted
/// problem from a start (LM or trust region, with any observer).
pub fn solve(
    problem: &dyn LeastSquares,
    layout: &[PointGroup],
    loss: &Loss,
    x0: &[f64],
    settings: &IrlsSettings,
    mut inner: impl FnMut(&dyn LeastSquares, &[f64]) -> Solution,
) -> Robust {
    let np = point_count(layout);
    let mut w = vec![1.0; np];
    let robust_point: Vec<bool> = layout
        .iter()
        .flat_map(|g| std::iter::repeat_n(g.robust, g.points()))
        .collect();
    let mut x = x0.to_vec();
    let mut history: Vec<Iteration> = Vec::new();
    let mut iterations = 0;
    let mut evaluations = 0;
    let mut initial_cost = f64::NAN;
    let mut r = vec![0.0; problem.n_residuals()];
    let mut rounds = 0;
    let mut sol;
    loop {
        rounds += 1;
        sol = inner(
            &Reweighted {
                inner: problem,
                layout,
                weights: &w,
            },
            &x,
        );
        if rounds == 1 {
            initial_cost = sol.initial_cost;
        }
        for h in &sol.history {
            history.push(Iteration {
                iteration: iterations + h.iteration,
                ..*h
            });
        }
        iterations += sol.iterations;
        evaluations += sol.evaluations + 1;
        x = sol.x.clone();
        if !sol.status.is_converged() && sol.status != Status::MaxIterations {
            break;
        }
        if problem.residuals(&x, &mut r).is_err() {
            sol.status = Status::NumericalFailure;
            break;
        }
        let e = point_lengths(layout, &r, &w);
        let next: Vec<f64> = e
            .iter()
            .zip(&robust_point)
            .map(|(&v, &rb)| if rb { loss.weight(v) } else { 1.0 })
            .collect();
        let change = next
            .iter()
            .zip(&w)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        w = next;
        if change <= settings.weight_tol {
            break;
        }
        if rounds >= settings.max_rounds {
            sol.status = Status::MaxIterations;
            break;
        }
    }
    let lengths = match problem.residuals(&x, &mut r) {
        Ok(()) => point_lengths(layout, &r, &w),
        Err(_) => vec![f64::NAN; np],
    };
    sol.history = history;
    sol.iterations = iterations;
    sol.evaluations = evaluations;
    sol.initial_cost = initial_cost;
    Robust {
        solution: sol,
        weights: w,
        lengths,
        rounds,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lm;

    /// Fit a common point p to 3D observations (one centred group would be the same with p
    /// eliminated): r_j = x_j - p, parameters p.
    struct Location(Vec<[f64; 3]>);
    impl LeastSquares for Location {
        fn n_params(&self) -> usize {
            3
        }
        fn n_residuals(&self) -> usize {
            3 * self.0.len()
        }
        fn residuals(&self, p: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            for (j, x) in self.0.iter().enumerate() {
                for c in 0..3 {
                    r[3 * j + c] = x[c] - p[c];
                }
            }
            Ok(())
        }
        fn jacobian(
            &self,
            p: &[f64],
            r: &mut [f64],
            jac: &mut DMatrix<f64>,
        ) -> Result<(), EvalError> {
            self.residuals(p, r)?;
            jac.fill(0.0);
            for j in 0..self.0.len() {
                for c in 0..3 {
                    jac[(3 * j + c, c)] = -1.0;
                }
            }
            Ok(())
        }
    }

    #[test]
    fn cauchy_irls_reaches_the_m_estimate_and_downweights_a_gross_outlier() {
        let mut pts: Vec<[f64; 3]> = (0..10)
            .map(|k| {
                [
                    1e-4 * (k as f64 - 4.5),
                    2e-4 * ((k * 7 % 10) as f64 - 4.5) / 4.5,
                    0.0,
                ]
            })
            .collect();
        pts.push([5e-3, -4e-3, 3e-3]);
        let prob = Location(pts.clone());
        let layout = [PointGroup {
            residuals: 0..3 * pts.len(),
            stride: 3,
            centred: false,
            norm: 1.0,
            robust: true,
        }];
        let loss = Loss::parse("cauchy", Some(5e-4)).unwrap();
        let s = lm::Settings {
            delta: 0.0,
            ..Default::default()
        };
        let out = solve(
            &prob,
            &layout,
            &loss,
            &[0.0; 3],
            &IrlsSettings::default(),
            |p, x| lm::solve(p, x, &s, |_| {}),
        );
        assert!(
            out.solution.status.is_converged(),
            "{:?}",
            out.solution.status
        );
        let p = &out.solution.x;
        // The M-estimate is the weighted mean with its own weights (stationarity of sum rho).
        let w: Vec<f64> = pts
            .iter()
            .map(|x| loss.weight(((0..3).map(|c| (x[c] - p[c]).powi(2)).sum::<f64>()).sqrt()))
            .collect();
        let total: f64 = w.iter().sum();
        for c in 0..3 {
            let m = pts.iter().zip(&w).map(|(x, w)| w * x[c]).sum::<f64>() / total;
            assert!(
                (p[c] - m).abs() < 1e-9,
                "{p:?}: component {c} vs weighted mean {m}"
            );
        }
        // Far closer to the inliers (mean 0) than the plain mean (outlier / 11).
        assert!(p.iter().map(|v| v * v).sum::<f64>().sqrt() < 1e-5, "{p:?}");
        assert!(
            out.weights[10] < 0.01 && out.weights[..10].iter().all(|w| *w > 0.45),
            "{:?}",
            out.weights
        );
        assert!(out.lengths[10] > 6e-3 && out.rounds > 2);
    }

    #[test]
    fn a_centred_group_is_recentred_on_the_weighted_mean() {
        // Residuals already centred on the plain mean: re-centring with weights moves the
        // centre to the weighted mean.
        let pts = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let mean = 4.0;
        let r: Vec<f64> = pts.iter().flat_map(|p| [p[0] - mean, p[1], p[2]]).collect();
        let layout = [PointGroup {
            residuals: 0..9,
            stride: 3,
            centred: true,
            norm: 2.0,
            robust: true,
        }];
        let e = point_lengths(&layout, &r, &[1.0, 1.0, 0.0]);
        assert_eq!(e, vec![0.5, 0.5, 4.5]);
    }

    #[test]
    fn unknown_loss_and_missing_scale_are_errors_naming_the_key() {
        assert!(
            Loss::parse("tukey", Some(1.0))
                .unwrap_err()
                .to_string()
                .contains("solver.loss: unknown loss `tukey`")
        );
        assert!(
            Loss::parse("huber", None)
                .unwrap_err()
                .to_string()
                .contains("solver.loss_scale")
        );
        assert!(
            Loss::parse("huber", Some(-1.0))
                .unwrap_err()
                .to_string()
                .contains("solver.loss_scale")
        );
    }

    /// Centroid-form residuals `sqrt(m) (y_j - mean)` of nonlinear points `y_j(x)`.
    struct Centroid;
    impl Centroid {
        fn points(x: &[f64]) -> Vec<[f64; 3]> {
            (0..4)
                .map(|j| {
                    let t = j as f64;
                    [(x[0] + t).sin(), x[1] * x[1] * t, x[0] * x[1] + t * t]
                })
                .collect()
        }
    }
    impl LeastSquares for Centroid {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            12
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            let y = Self::points(x);
            for c in 0..3 {
                let mean = y.iter().map(|p| p[c]).sum::<f64>() / 4.0;
                for j in 0..4 {
                    r[3 * j + c] = 2.0 * (y[j][c] - mean);
                }
            }
            Ok(())
        }
        fn jacobian(
            &self,
            x: &[f64],
            r: &mut [f64],
            jac: &mut DMatrix<f64>,
        ) -> Result<(), EvalError> {
            self.residuals(x, r)?;
            let dy = |j: usize| {
                let t = j as f64;
                [[(x[0] + t).cos(), 0.0], [0.0, 2.0 * x[1] * t], [x[1], x[0]]]
            };
            for c in 0..3 {
                for k in 0..2 {
                    let mean = (0..4).map(|j| dy(j)[c][k]).sum::<f64>() / 4.0;
                    for j in 0..4 {
                        jac[(3 * j + c, k)] = 2.0 * (dy(j)[c][k] - mean);
                    }
                }
            }
            Ok(())
        }
    }

    #[test]
    fn the_reweighted_jacobian_of_a_centred_group_matches_finite_differences() {
        let layout = [PointGroup {
            residuals: 0..12,
            stride: 3,
            centred: true,
            norm: 2.0,
            robust: true,
        }];
        let weights = [1.0, 0.3, 0.05, 0.8];
        let p = Reweighted {
            inner: &Centroid,
            layout: &layout,
            weights: &weights,
        };
        let x = [0.4, -1.3];
        let mut r = vec![0.0; 12];
        let mut j = DMatrix::zeros(12, 2);
        p.jacobian(&x, &mut r, &mut j).unwrap();
        for k in 0..2 {
            let h = 1e-6;
            let (mut a, mut b) = (x, x);
            a[k] += h;
            b[k] -= h;
            let (mut ra, mut rb) = (vec![0.0; 12], vec![0.0; 12]);
            p.residuals(&a, &mut ra).unwrap();
            p.residuals(&b, &mut rb).unwrap();
            for i in 0..12 {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                assert!(
                    (fd - j[(i, k)]).abs() < 1e-8,
                    "residual {i}, parameter {k}: {fd} vs {}",
                    j[(i, k)]
                );
            }
        }
        // Weighted residuals: sqrt(w_j) times the deviation from the weighted mean.
        let mut plain = vec![0.0; 12];
        Centroid.residuals(&x, &mut plain).unwrap();
        let total: f64 = weights.iter().sum();
        for c in 0..3 {
            let m = (0..4).map(|q| weights[q] * plain[3 * q + c]).sum::<f64>() / total;
            for q in 0..4 {
                assert!((r[3 * q + c] - weights[q].sqrt() * (plain[3 * q + c] - m)).abs() < 1e-15);
            }
        }
    }
}
