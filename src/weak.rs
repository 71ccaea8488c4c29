//! Numerical identifiability: parameters that are structurally identifiable but that the data
//! determines far worse than a physical tolerance (DESIGN.md, status `weak`).
//!
//! The structural analysis ([`crate::identify`]) is exact and noise-free. Here the question is
//! quantitative: with the noise level of the run (estimated from a first fit), how far could
//! each parameter be off, and how far would that move the tool? A parameter whose predicted
//! standard deviation moves the tool point by more than the tolerance (`std * lever > tol`, the
//! lever being the RMS tool-point motion per unit of the parameter over the data's poses) is
//! *weak*. Subset selection is greedy: the worst parameter is taken out, the covariance of the
//! others is recomputed without it (a parameter that was weak only through its correlation with
//! the one taken out, such as DH `d` with `alpha` of a nearly parallel pair, becomes well
//! determined), and so on until every remaining parameter meets the tolerance.

use nalgebra::DMatrix;

/// Significance level of the nested-model test ([`beyond_span`], [`f_upper`]): the
/// directions a complete model adds beyond a nested model are kept when the cost reduction
/// they give exceeds the `1 - NESTED_P` quantile of `F(k, dof)`.
pub const NESTED_P: f64 = 0.01;

/// Relative residual norm (of a unit column) above which a column of the complete model is
/// taken as outside the nested model's span (in span: rounding, ~1e-10).
pub const NESTED_SPAN_TOL: f64 = 1e-6;

/// The nested-model directions: the columns of `full` (a complete model's Jacobian columns
/// over the run's data, each scaled to unit norm) that carry what lies outside the span of
/// `nested` (the nested model's columns), by pivoted QR of `full` projected off that span:
/// repeatedly the column with the largest remaining norm is taken while that norm exceeds
/// [`NESTED_SPAN_TOL`], and the others are orthogonalised against it. Indices into the
/// columns of `full`, in the order taken (as many as the dimensions `full` adds).
pub fn beyond_span(nested: &DMatrix<f64>, full: &DMatrix<f64>) -> Vec<usize> {
    let unit = |m: &DMatrix<f64>| {
        let mut m = m.clone();
        for mut c in m.column_iter_mut() {
            let n = c.norm();
            if n > 0.0 && n.is_finite() {
                c /= n;
            } else {
                c.fill(0.0);
            }
        }
        m
    };
    let mut r = unit(full);
    if nested.ncols() > 0 && nested.nrows() == r.nrows() {
        let svd = unit(nested).svd(true, false);
        let smax = svd.singular_values.max();
        if let Some(u) = svd.u.as_ref() {
            for (k, &s) in svd.singular_values.iter().enumerate() {
                if s > 1e-9 * smax {
                    let q = u.column(k).into_owned();
                    let proj = q.tr_mul(&r);
                    r -= &q * proj;
                }
            }
        }
    }
    let mut taken: Vec<usize> = Vec::new();
    loop {
        let best = (0..r.ncols())
            .filter(|c| !taken.contains(c))
            .map(|c| (c, r.column(c).norm()))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((c, n)) = best.filter(|b| b.1 > NESTED_SPAN_TOL) else {
            break;
        };
        taken.push(c);
        let v = r.column(c) / n;
        let proj = v.tr_mul(&r);
        r -= &v * proj;
    }
    taken
}

/// The upper `1 - p` quantile of the F distribution with `(d1, d2)` degrees of freedom, by
/// Paulson's normal approximation of `F^(1/3)` (within about 2 % of the exact quantile for
/// `d2 >= 20`), for `p` = 0.01 or 0.05 (else 0.01).
pub fn f_upper(d1: f64, d2: f64, p: f64) -> f64 {
    let z = if (p - 0.05).abs() < 1e-12 {
        1.644_854
    } else {
        2.326_348
    };
    let (a1, a2) = (2.0 / (9.0 * d1), 2.0 / (9.0 * d2));
    let paulson = |f: f64| {
        let c = f.cbrt();
        ((1.0 - a2) * c - (1.0 - a1)) / (a1 + c * c * a2).sqrt()
    };
    let (mut lo, mut hi) = (0.0_f64, 1e6_f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if paulson(mid) < z {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// What to do with weak parameters (`identifiability.weak`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Policy {
    /// Hold them at their start values (default): no exported change the data does not support.
    #[default]
    Hold,
    /// Estimate them with a prior at their start value whose std moves the tool by the
    /// tolerance (`tolerance / lever`).
    Prior,
    /// Estimate them anyway (they are reported as `weak`, with a warning).
    Estimate,
}

/// Settings of the weak-parameter analysis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Policy.
    pub policy: Policy,
    /// Tolerance on the tool-point effect of a parameter's uncertainty (m).
    pub tolerance: f64,
}

/// Default tolerance: 1 mm at the tool.
pub const DEFAULT_TOLERANCE: f64 = 1.0e-3;

impl Default for Settings {
    fn default() -> Self {
        Settings {
            policy: Policy::Hold,
            tolerance: DEFAULT_TOLERANCE,
        }
    }
}

/// One weak parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct WeakParam {
    /// Parameter index (in the problem's parameter set).
    pub index: usize,
    /// Predicted standard deviation when it was found weak (parameter units, SI).
    pub std: f64,
    /// `std * lever`: the tool-point effect of that uncertainty (m).
    pub effect: f64,
    /// The estimated parameter it was most correlated with at that point, and the correlation.
    pub partner: Option<(usize, f64)>,
    /// Kept in the fit although weak: a parameter the run cannot do without (the TCP, see
    /// [`Needed`]) whose predicted std is within [`Needed::limit`].
    pub kept: bool,
}

/// Parameters a run cannot do without (the TCP of a probe: holding it at a guess biases every
/// other estimate): taken out last, after every other weak parameter, and then only while
/// their predicted std exceeds `limit`; within it they stay estimated (marked
/// [`WeakParam::kept`]), because the data's estimate is then as good as any start.
pub struct Needed<'a> {
    /// Whether a parameter index is needed.
    pub is: &'a dyn Fn(usize) -> bool,
    /// Largest predicted std (parameter units) at which a weak needed parameter is kept.
    pub limit: f64,
}

/// A weak needed parameter is kept while its predicted std is within this multiple of the
/// tolerance (at a lever of 1, as for the TCP): 3 mm at the default 1 mm. Measured on the
/// simulated UR10e with a 1 deg orientation spread (predicted TCP std 1.0-1.3 mm), the data's
/// TCP gives 1.35-3.9 mm new-pose error where holding it at a start 10 mm off gives 5.4-7.9 mm.
pub const NEEDED_LIMIT_FACTOR: f64 = 3.0;

/// Greedy weak-parameter selection.
///
/// `jtj` is the normal matrix `G^T G` of the residual Jacobian over the parameters `free`
/// (same order), `sigma2` the residual variance, `lever[i]` the RMS tool-point motion per unit
/// of parameter `i` (`None` for parameters that do not move the tool, which are never weak).
/// Returns the weak parameters in the order they were taken out.
pub fn select(
    jtj: &DMatrix<f64>,
    free: &[usize],
    sigma2: f64,
    lever: impl Fn(usize) -> Option<f64>,
    tolerance: f64,
) -> Vec<WeakParam> {
    select_with_priority(jtj, free, sigma2, &lever, tolerance, &|_| false, None)
}

/// [`select`] for a model with parameters for which `first` holds (model-extension
/// parameters) on top of the others (the geometric model). An extension refines the geometric
/// model; when an extension parameter and a geometric one cannot be told apart (a lost motion
/// that is nearly a joint offset over the data's torques), holding the geometric one at its
/// nominal value leaves the geometric error to an effect that only mimics it over these poses
/// (MUKCa panda_2: twice the cost of the rigid fit, held-out consistency 5x worse), while
/// holding the extension parameter at its start leaves the rigid model's fit. So:
///
/// - while a `first` parameter is weak, the worst of them is taken out;
/// - a weak geometric parameter that is weak without the extension too (by [`select`] over
///   the others alone) is taken out as usual;
/// - one that is weak only with the extension has its most correlated partner taken out
///   instead if that is a `first` parameter (recorded with that parameter as its partner);
/// - `needed` parameters come last: taken out (worst first) only when nothing else is weak
///   and their std exceeds [`Needed::limit`]; the weak ones within it are kept.
pub fn select_with_priority(
    jtj: &DMatrix<f64>,
    free: &[usize],
    sigma2: f64,
    lever: &dyn Fn(usize) -> Option<f64>,
    tolerance: f64,
    first: &dyn Fn(usize) -> bool,
    needed: Option<&Needed>,
) -> Vec<WeakParam> {
    let n = free.len();
    let mut out = Vec::new();
    if n == 0 || jtj.nrows() != n || !(sigma2.is_finite() && sigma2 >= 0.0) {
        return out;
    }
    // the parameters weak without the `first` ones (none of those: every weak one)
    let others: Vec<usize> = (0..n).filter(|&c| !first(free[c])).collect();
    let weak_alone: Vec<usize> = if others.len() < n {
        let sub = DMatrix::from_fn(others.len(), others.len(), |i, j| {
            jtj[(others[i], others[j])]
        });
        let sub_free: Vec<usize> = others.iter().map(|&c| free[c]).collect();
        select_with_priority(
            &sub,
            &sub_free,
            sigma2,
            lever,
            tolerance,
            &|_| false,
            needed,
        )
        .into_iter()
        .filter(|w| !w.kept)
        .map(|w| w.index)
        .collect()
    } else {
        free.to_vec()
    };
    let scale: Vec<f64> = (0..n).map(|c| jtj[(c, c)].max(0.0).sqrt()).collect();
    let mut set: Vec<usize> = (0..n).filter(|&c| scale[c] > 0.0).collect();
    while !set.is_empty() {
        let k = set.len();
        let a = DMatrix::from_fn(k, k, |i, j| {
            jtj[(set[i], set[j])] / (scale[set[i]] * scale[set[j]])
        });
        let eig = a.symmetric_eigen();
        let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
        // Inverse on the well-conditioned part; a direction below 1e-14 of the largest is a
        // numerical null direction: its members get an infinite std.
        let inv = DMatrix::from_fn(k, k, |i, j| {
            (0..k)
                .filter(|&e| eig.eigenvalues[e] > 1e-14 * top)
                .map(|e| eig.eigenvectors[(i, e)] * eig.eigenvectors[(j, e)] / eig.eigenvalues[e])
                .sum::<f64>()
        });
        let null_part = |i: usize| -> f64 {
            (0..k)
                .filter(|&e| eig.eigenvalues[e] <= 1e-14 * top)
                .map(|e| eig.eigenvectors[(i, e)].powi(2))
                .sum()
        };
        // the worst weak parameter among the `first` ones, among the others, and among the
        // needed ones
        let mut worst: [Option<(usize, f64, f64, f64)>; 3] = [None, None, None];
        for i in 0..k {
            let c = set[i];
            if out.iter().any(|w: &WeakParam| w.kept && w.index == free[c]) {
                continue;
            }
            let Some(l) = lever(free[c]) else { continue };
            let std = if null_part(i) > 1e-6 {
                f64::INFINITY
            } else {
                (sigma2 * inv[(i, i)].max(0.0)).sqrt() / scale[c]
            };
            let effect = std * l;
            let ratio = effect / tolerance;
            let slot = if needed.is_some_and(|n| (n.is)(free[c])) {
                2
            } else {
                usize::from(!first(free[c]))
            };
            let w = &mut worst[slot];
            if ratio > 1.0 && w.is_none_or(|w| ratio > w.1) {
                *w = Some((i, ratio, std, effect));
            }
        }
        let Some((i, _, std, effect)) = worst[0].or(worst[1]).or(worst[2]) else {
            break;
        };
        let is_needed = needed.is_some_and(|n| (n.is)(free[set[i]]));
        let partner_of = |i: usize| {
            (0..k)
                .filter(|&j| j != i)
                .map(|j| {
                    let d = (inv[(i, i)] * inv[(j, j)]).sqrt();
                    (j, if d > 0.0 { inv[(i, j)] / d } else { 0.0 })
                })
                .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
        };
        let partner = partner_of(i);
        // a geometric parameter weak only through an extension parameter: hold that one
        let swap = (worst[0].is_none() && !is_needed && !weak_alone.contains(&free[set[i]]))
            .then_some(partner)
            .flatten()
            .filter(|&(j, _)| first(free[set[j]]));
        let (i, std, effect, partner) = match swap {
            Some((j, r)) => {
                let std_j = (sigma2 * inv[(j, j)].max(0.0)).sqrt() / scale[set[j]];
                let effect_j = lever(free[set[j]]).map_or(0.0, |l| std_j * l);
                (j, std_j, effect_j, Some((free[set[i]], r)))
            }
            None => (i, std, effect, partner.map(|(j, r)| (free[set[j]], r))),
        };
        let kept = is_needed && needed.is_some_and(|n| std <= n.limit);
        out.push(WeakParam {
            index: free[set[i]],
            std,
            effect,
            partner,
            kept,
        });
        if !kept {
            set.remove(i);
        }
    }
    out
}

#[cfg(test)]
mod tests {

    #[test]
    fn f_upper_matches_tabulated_quantiles() {
        // F(d1, d2) 0.99 / 0.95 quantiles from tables
        for (d1, d2, p, want) in [
            (1.0, 100.0, 0.01, 6.895),
            (2.0, 100.0, 0.01, 4.824),
            (2.0, 150.0, 0.01, 4.749),
            (3.0, 60.0, 0.01, 4.126),
            (2.0, 100.0, 0.05, 3.087),
        ] {
            let got = super::f_upper(d1, d2, p);
            assert!(
                (got / want - 1.0).abs() < 0.02,
                "F({d1}, {d2}) {p}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn beyond_span_takes_the_columns_outside_the_nested_span() {
        // nested spans e0, e1; full = [e0 + e1, 3 e2, e0, e2 + e3]: columns 1 then 3 add
        let mut nested = DMatrix::zeros(5, 2);
        nested[(0, 0)] = 1.0;
        nested[(1, 1)] = 2.0;
        let mut full = DMatrix::zeros(5, 4);
        full[(0, 0)] = 1.0;
        full[(1, 0)] = 1.0;
        full[(2, 1)] = 3.0;
        full[(0, 2)] = 1.0;
        full[(2, 3)] = 1.0;
        full[(3, 3)] = 1.0;
        assert_eq!(super::beyond_span(&nested, &full), vec![1, 3]);
        assert!(super::beyond_span(&nested, &DMatrix::zeros(5, 1)).is_empty());
    }
    use super::*;

    /// Two nearly collinear columns and a clean one: the worst of the pair is taken out, after
    /// which the other member of the pair is well determined.
    #[test]
    fn collinear_pair_loses_one_member_and_keeps_the_other() {
        let g = DMatrix::from_row_slice(
            4,
            3,
            &[
                1.0, 1.0, 0.0, //
                1.0, 1.0001, 0.0, //
                1.0, 0.9999, 1.0, //
                1.0, 1.0, -1.0,
            ],
        );
        let jtj = g.tr_mul(&g);
        let weak = select(&jtj, &[10, 11, 12], 1e-6, |_| Some(1.0), 1e-2);
        assert_eq!(weak.len(), 1, "{weak:?}");
        assert!(weak[0].index == 10 || weak[0].index == 11);
        let partner = weak[0].partner.expect("partner");
        assert!(partner.1.abs() > 0.99, "{partner:?}");
        // Well-determined columns only: nothing is weak.
        let weak = select(
            &jtj,
            &[10, 11, 12],
            1e-6,
            |i| (i == 12).then_some(1.0),
            1e-2,
        );
        assert!(weak.is_empty(), "{weak:?}");
    }

    /// The predicted std equals sigma sqrt((G^T G)^-1)_ii of an independent computation.
    #[test]
    fn std_matches_the_inverse_normal_matrix() {
        let g = DMatrix::from_row_slice(3, 2, &[2.0, 0.0, 0.0, 0.5, 1.0, 1.0]);
        let jtj = g.tr_mul(&g);
        let inv = jtj.clone().try_inverse().unwrap();
        let sigma2: f64 = 4.0;
        let tol = 1e-9;
        let weak = select(&jtj, &[0, 1], sigma2, |_| Some(1.0), tol);
        let first = &weak[0];
        let expect = (sigma2 * inv[(first.index, first.index)]).sqrt();
        assert!(
            (first.std - expect).abs() < 1e-12 * expect,
            "{first:?} vs {expect}"
        );
    }

    /// A geometric parameter (0) determined well on its own but weak through its correlation
    /// with an extension parameter (1) that itself meets the tolerance: plain selection holds
    /// the geometric one; with the extension first, the extension parameter is held instead
    /// (its partner named) and the geometric one is kept. One weak on its own is still held.
    #[test]
    fn an_extension_parameter_is_held_instead_of_the_geometric_one_it_blurs() {
        let rho = 0.99;
        let jtj = DMatrix::from_row_slice(2, 2, &[1.0, rho, rho, 1.0]);
        let lever = |i: usize| Some(if i == 0 { 1.0 } else { 0.3 });
        let (sigma2, tol) = (1e-6, 3e-3);
        let plain = select(&jtj, &[0, 1], sigma2, lever, tol);
        assert_eq!(plain.iter().map(|w| w.index).collect::<Vec<_>>(), [0]);
        let ext = select_with_priority(&jtj, &[0, 1], sigma2, &lever, tol, &|i| i == 1, None);
        assert_eq!(ext.len(), 1, "{ext:?}");
        assert_eq!(ext[0].index, 1);
        assert_eq!(ext[0].partner.map(|p| p.0), Some(0));
        let full_std = (sigma2 / (1.0 - rho * rho)).sqrt();
        assert!((ext[0].std - full_std).abs() < 1e-9 * full_std, "{ext:?}");
        // weak on its own (a 10x larger lever): held as before, the extension one kept
        let lever = |i: usize| Some(if i == 0 { 10.0 } else { 0.3 });
        let ext = select_with_priority(&jtj, &[0, 1], sigma2, &lever, tol, &|i| i == 1, None);
        assert_eq!(ext.iter().map(|w| w.index).collect::<Vec<_>>(), [0]);
    }

    /// The TCP is needed: a kinematic parameter it is confounded with is held first (plain
    /// selection would hold the TCP component, the worse of the pair); a TCP component weak on
    /// its own is kept while its std is within the limit, held beyond it.
    #[test]
    fn a_needed_parameter_is_held_last_and_kept_within_its_limit() {
        let r = 0.99;
        let jtj = DMatrix::from_row_slice(3, 3, &[1.0, r, 0.0, r, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let lever = |i: usize| Some(if i == 1 { 1.1 } else { 1.0 });
        let (sigma2, tol) = (1e-6, 3e-3);
        let tool = |i: usize| i >= 1;
        let needed = Needed {
            is: &tool,
            limit: NEEDED_LIMIT_FACTOR * tol,
        };
        let plain = select(&jtj, &[0, 1, 2], sigma2, lever, tol);
        assert_eq!(plain.iter().map(|w| w.index).collect::<Vec<_>>(), [1]);
        let w = select_with_priority(
            &jtj,
            &[0, 1, 2],
            sigma2,
            &lever,
            tol,
            &|_| false,
            Some(&needed),
        );
        assert_eq!(
            w.iter().map(|w| (w.index, w.kept)).collect::<Vec<_>>(),
            [(0, false)]
        );
        // tool component 2 weak on its own: std 1e-3 / 0.1 = 10 mm
        let mut weak2 = jtj.clone();
        weak2[(2, 2)] = 0.01;
        let w = select_with_priority(
            &weak2,
            &[0, 1, 2],
            sigma2,
            &lever,
            tol,
            &|_| false,
            Some(&needed),
        );
        let last = w.last().unwrap();
        assert_eq!(
            (last.index, last.kept),
            (2, false),
            "{w:?}: beyond 9 mm, held"
        );
        assert!((last.std - 1e-2).abs() < 1e-9, "{last:?}");
        let wide = Needed {
            is: &tool,
            limit: 2e-2,
        };
        let w = select_with_priority(
            &weak2,
            &[0, 1, 2],
            sigma2,
            &lever,
            tol,
            &|_| false,
            Some(&wide),
        );
        assert_eq!(
            w.iter().map(|w| (w.index, w.kept)).collect::<Vec<_>>(),
            [(0, false), (2, true)],
            "within the limit: kept"
        );
    }
}
