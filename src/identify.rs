//! Identifiability: which parameters the data of a run can determine (DESIGN.md).
//!
//! Two exact rank tests, each a pivoted Gram-Schmidt QR on unit-scaled analytic Jacobian
//! columns:
//! 1. *Point space*: the tool-point Jacobian of every row, with the gauge directions of the
//!    run (the base motions and, for pure point constraints, the uniform scale the
//!    measurements are blind to) entered first. A parameter whose point motion lies in the
//!    span of the gauge and of the parameters already chosen is unidentifiable. Gauges vanish
//!    from the residual Jacobian only at zero residual; in point space they are exact at any
//!    data, so the verdict does not depend on noise.
//! 2. *Residual space*: the survivors and the measurements' own parameters on the stacked
//!    residual Jacobian (catches redundancies between plugin frames and the robot). The
//!    measuring frames ([`measuring_frames`]) enter first: a rigid motion of the whole robot
//!    is held in the kinematic parameters that make it (the base gauge, absorbed by the frame)
//!    and the frame is estimated, so the exported robot's base stays at the drawing.

use crate::params::{Status, Unit};
use crate::problem::{Problem, ProblemError};
use crate::solver::tsqr::{self, Triangle};
use kincal_plugin_sdk::FrameRole;
use nalgebra::DMatrix;

/// Errors of the identifiability analysis; the `scale_length` ones name the config key.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// `identifiability.scale_length` names no length parameter of the model.
    #[error("identifiability.scale_length: `{name}` is not a length parameter of the model")]
    ScaleLengthNotLength {
        /// The parameter named.
        name: String,
    },
    /// `identifiability.scale_length` names a parameter that is not estimated.
    #[error(
        "identifiability.scale_length: `{name}` is not estimated (its status is fixed or it is held by a rule), so it cannot hold the scale"
    )]
    ScaleLengthNotEstimated {
        /// The parameter named.
        name: String,
    },
    /// `identifiability.scale_length` names a length with no share of a uniform scaling.
    #[error(
        "identifiability.scale_length: `{name}` has no component along a uniform scaling of the robot (nominal length {nominal} m), so holding it would not fix the scale; name a real length of the robot, e.g. `{best}`"
    )]
    ScaleLengthNoScale {
        /// The parameter named.
        name: String,
        /// Its nominal value (m).
        nominal: f64,
        /// The length with the largest share.
        best: String,
    },
    /// Evaluating the problem's Jacobian failed.
    #[error(transparent)]
    Problem(#[from] ProblemError),
}

/// Verdict for one parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Estimated by the solver.
    Estimated,
    /// Fixed by the user's rules.
    Fixed,
    /// The data cannot determine it; held at its current value.
    Unidentifiable(String),
    /// Structurally identifiable, but the data determines it far worse than the tolerance
    /// (see [`crate::weak`]); held at its start value unless `identifiability.weak: estimate`.
    Weak(String),
}

/// The identifiability analysis of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Identifiability {
    /// Verdict per parameter (same order as the problem's parameters).
    pub verdicts: Vec<Verdict>,
    /// Indices of the estimated parameters.
    pub free: Vec<usize>,
    /// The parameter held to fix the scale, if the run has a scale gauge.
    pub scale_param: Option<usize>,
    /// Human-readable notes (gauges of the run).
    pub notes: Vec<String>,
}

/// Names of the six own parameters of a measuring frame, in order (DESIGN.md: the pose of the
/// robot base in the measuring frame, `R = Rz(yaw) Ry(pitch) Rx(roll)`).
pub const FRAME_PARAMS: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// A measuring frame of a run: an own frame of a measurement ([`Measurement::frames`]) that
/// absorbs a rigid motion of the whole robot, [`FrameRole::BaseInMeasuring`] (the pose of the
/// robot base in the measuring system's frame: `tracker`, `pose`) or [`FrameRole::InBase`] (a
/// frame fixed in the cell, given in the base frame: the camera of an eye-to-hand `camera`, the
/// target of an eye-in-hand one), whose six parameters `<name>.<prefix>x|y|z|roll|pitch|yaw` the
/// measurement owns. The frame duplicates every rigid motion of the whole robot: the
/// identifiability analysis estimates the frame and holds the kinematic parameters that move
/// the robot rigidly (the base gauge), so the exported robot's base stays where its drawing
/// puts it.
///
/// [`Measurement::frames`]: kincal_plugin_sdk::Measurement::frames
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MeasuringFrame {
    /// Index of the measurement in [`Problem::instances`].
    pub instance: usize,
    /// Indices of `x, y, z, roll, pitch, yaw` in the run's parameters.
    pub params: [usize; 6],
    /// The prefix of the parameters inside the measurement (`""`, `"target."`).
    pub prefix: String,
    /// How the parameters place the frame.
    pub role: FrameRole,
}

/// The measuring frames of a run, in measurement order and, within a measurement, in the
/// order of its [`kincal_plugin_sdk::Measurement::frames`] (see [`MeasuringFrame`]).
pub fn measuring_frames(problem: &Problem) -> Vec<MeasuringFrame> {
    let mut out = Vec::new();
    for (k, inst) in problem.instances.iter().enumerate() {
        let own = inst.own_start..inst.own_start + inst.own_len;
        for frame in inst.measurement.frames() {
            if frame.role == FrameRole::InTip {
                continue;
            }
            let mut params = [0usize; 6];
            let found = FRAME_PARAMS.iter().zip(params.iter_mut()).all(|(n, slot)| {
                let name = format!("{}.{}{n}", inst.name, frame.prefix);
                match problem.params.index(&name) {
                    Some(i) if own.contains(&i) => {
                        *slot = i;
                        true
                    }
                    _ => false,
                }
            });
            if found {
                out.push(MeasuringFrame {
                    instance: k,
                    params,
                    prefix: frame.prefix,
                    role: frame.role,
                });
            }
        }
    }
    out
}

/// Why `tool.x|y|z` are fixed in a run none of whose measurements uses the tool
/// ([`tool_unused`]).
pub const TOOL_UNUSED: &str =
    "not used by any measurement (each carries its own offsets on the tip link: targets, a marker)";

/// Whether no measurement of the run uses the TCP: every measurement with residuals answers
/// [`kincal_plugin_sdk::Measurement::uses_tool`] `false` (a multi-target tracker, a 6D pose,
/// a camera: each carries its own offsets on the tip link). `tool.x|y|z` are then fixed at
/// their start with the reason [`TOOL_UNUSED`] and the calibrated URDF gets no TCP link.
pub fn tool_unused(problem: &Problem) -> bool {
    let mut with_residuals = problem
        .instances
        .iter()
        .filter(|i| i.measurement.residual_count() > 0)
        .peekable();
    with_residuals.peek().is_some() && with_residuals.all(|i| !i.measurement.uses_tool())
}

/// The reason of a parameter with the verdict [`Verdict::Fixed`]: [`TOOL_UNUSED`] for the
/// TCP of a run that does not use it, else "fixed by the config".
pub fn fixed_reason(problem: &Problem, i: usize) -> &'static str {
    if problem.model.tool_params.contains(&i) && tool_unused(problem) {
        TOOL_UNUSED
    } else {
        "fixed by the config"
    }
}

/// Relative tolerance of the rank decisions on unit columns. Structural redundancies and
/// gauges are exact (residual norm ~1e-14); weakly excited but real parameters are far above.
pub const RANK_TOL: f64 = 1e-8;

/// Options of the analysis.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Name of the length to hold for the scale gauge (default: the longest nominal length).
    pub scale_length: Option<String>,
}

/// A dependent candidate replaces a kept one when its unit column needs a coefficient larger
/// than this on that kept unit column (the swaps of the rank selection, `pivoted_qr`).
///
/// Which member of an exactly redundant group is held is the priority order's choice, and in
/// that order a member *almost* in the span of those before it can be kept while a later,
/// clean one is held: the kept set then carries the held direction only through the small
/// difference of nearly parallel columns, with large coefficients. A chain whose fixed joints
/// turn a frame by a few degrees does that (robots/humanoid9.urdf: the translation along
/// `torso_roll`'s axis is a shoulder translation turned by the chest's 2.9 deg tilt; kept in
/// order with the shoulder's own x and its z held, a 1 mm shoulder z error took +-20 mm of the
/// two nearly parallel translations, which the tolerance priors and the weak analysis then
/// refused, tests/humanoid.rs: coefficient 20.7). The swap multiplies the volume of the kept
/// unit columns by the coefficient, so the swaps end; a redundancy is exact, so they change
/// which members are kept, never how many. 10 is well above the coefficients of ordinary
/// groups (the MUKCa Pandas' complete model: 2.2 to 3.4, so their choices stay the priority
/// order's) and an amplification no prior of the selection's 0.3x..3x grid accommodates.
pub const SWAP_COEFFICIENT: f64 = 10.0;

/// Greedy Gram-Schmidt rank selection. `forced` columns enter first (dependent ones are
/// skipped), then candidates are taken in the given priority order, each kept if its residual
/// after projection on everything kept before is above `tol` (columns are unit-scaled, so the
/// decision does not depend on units). Redundancies and gauges are exact, so the order only
/// decides *which* member of a redundant group is kept, never how many. Then a dependent
/// candidate replaces a kept one while it needs a coefficient above [`SWAP_COEFFICIENT`] on it
/// ([`swap_for_conditioning`]).
/// Returns, per candidate, `Some(rank position)` if kept or `None` if dependent.
fn pivoted_qr(forced: &[Vec<f64>], cand: &[Vec<f64>], tol: f64) -> Vec<Option<usize>> {
    let mut basis: Vec<Vec<f64>> = Vec::new();
    // A column far below the largest one is zero up to roundoff (e.g. a rotation about an
    // axis through the tool point): it carries no information, whatever its direction.
    let largest = forced
        .iter()
        .chain(cand)
        .map(|c| dot(c, c).sqrt())
        .fold(0.0, f64::max);
    // Returns the normalised residual if `col` is independent of the basis.
    let reduce = |col: &[f64], basis: &[Vec<f64>]| -> Option<Vec<f64>> {
        let n0 = dot(col, col).sqrt();
        if n0 <= tol * largest {
            return None;
        }
        let mut v: Vec<f64> = col.iter().map(|x| x / n0).collect();
        // Classical Gram-Schmidt, repeated when the column lost most of its norm ("twice is
        // enough"): dependent columns are reduced to roundoff, independent ones cost one pass.
        let mut before = 1.0;
        for _ in 0..3 {
            for q in basis {
                let d = dot(&v, q);
                v.iter_mut().zip(q).for_each(|(x, y)| *x -= d * y);
            }
            let after = dot(&v, &v).sqrt();
            if after > 0.5 * before {
                break;
            }
            before = after;
        }
        let n = dot(&v, &v).sqrt();
        (n > tol).then(|| v.iter().map(|x| x / n).collect())
    };
    for f in forced {
        if let Some(v) = reduce(f, &basis) {
            basis.push(v);
        }
    }
    let mut out = vec![None; cand.len()];
    let mut rank = 0;
    for (i, c) in cand.iter().enumerate() {
        if let Some(v) = reduce(c, &basis) {
            basis.push(v);
            out[i] = Some(rank);
            rank += 1;
        }
    }
    swap_for_conditioning(forced, cand, tol * largest, &mut out);
    out
}

/// The swaps of [`pivoted_qr`]: while some dependent candidate (with an effect above `floor`)
/// needs a coefficient above [`SWAP_COEFFICIENT`] on a kept candidate (unit columns, least
/// squares over the forced and the kept ones), the first such dependent candidate (in priority
/// order) replaces the last such kept one (it takes its rank position): the earlier members of
/// the group stay kept, as in the priority order, and the choice does not hang on which of
/// several large coefficients is the largest (their sizes vary with the poses, the set of large
/// ones does not).
fn swap_for_conditioning(
    forced: &[Vec<f64>],
    cand: &[Vec<f64>],
    floor: f64,
    out: &mut [Option<usize>],
) {
    let forced: Vec<Vec<f64>> = forced.iter().map(|f| unit(f)).collect();
    let units: Vec<Vec<f64>> = cand.iter().map(|c| unit(c)).collect();
    // each swap multiplies the kept volume by more than SWAP_COEFFICIENT: a bound, not a limit
    for _ in 0..cand.len() {
        let kept: Vec<usize> = (0..cand.len()).filter(|&i| out[i].is_some()).collect();
        let explainer = Explainer::new(
            (forced.iter().chain(kept.iter().map(|&k| &units[k])))
                .map(|v| v.as_slice())
                .collect(),
        );
        let swap = (0..cand.len())
            .filter(|&i| out[i].is_none() && norm(&cand[i]) > floor)
            .find_map(|h| {
                let coef = explainer.coefficients(&units[h]);
                (kept.iter().zip(&coef[forced.len()..]))
                    .rev()
                    .find(|(_, c)| c.abs() > SWAP_COEFFICIENT)
                    .map(|(&k, _)| (h, k))
            });
        let Some((h, k)) = swap else {
            break;
        };
        out[h] = out[k].take();
    }
}

/// Least-squares coefficients of targets on a fixed set of unit columns (for explaining a
/// redundancy): the small Gram matrix and its pseudo-inverse, computed once.
struct Explainer<'a> {
    columns: Vec<&'a [f64]>,
    pinv: DMatrix<f64>,
}

impl<'a> Explainer<'a> {
    fn new(columns: Vec<&'a [f64]>) -> Explainer<'a> {
        let k = columns.len();
        let g = DMatrix::from_fn(k, k, |i, j| dot(columns[i], columns[j]));
        // Independent columns: Cholesky inverse; otherwise (a forced gauge column dependent on
        // another) the pseudo-inverse.
        let pinv = match g.clone().cholesky() {
            Some(c) => c.inverse(),
            None => g
                .pseudo_inverse(1e-10)
                .unwrap_or_else(|_| DMatrix::zeros(k, k)),
        };
        Explainer { columns, pinv }
    }

    fn coefficients(&self, target: &[f64]) -> Vec<f64> {
        let rhs = nalgebra::DVector::from_iterator(
            self.columns.len(),
            self.columns.iter().map(|c| dot(c, target)),
        );
        (&self.pinv * rhs).iter().copied().collect()
    }
}

/// Dot product with four independent partial sums (vectorisable; a plain iterator sum is a
/// serial chain of dependent additions).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

fn column(m: &DMatrix<f64>, k: usize) -> Vec<f64> {
    m.column(k).iter().copied().collect()
}

fn norm(v: &[f64]) -> f64 {
    dot(v, v).sqrt()
}

fn unit(v: &[f64]) -> Vec<f64> {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n == 0.0 {
        v.to_vec()
    } else {
        v.iter().map(|x| x / n).collect()
    }
}

/// The parameter that holds the scale gauge of a pure point constraint.
///
/// A uniform scaling of all lengths moves every tool point `p` (base frame) by `e p`: the point-
/// space vector `scale`. Its parameter-space direction `v` is the least-squares solution of
/// `[base gauges, J_lengths] [b; v] = scale` over the estimated length parameters (DH `d`/`a`,
/// origin translations, prismatic offsets, the TCP). The length with the largest share
/// `|v_i| |J_i|` of that motion is held (never a correction whose nominal is 0 just because it
/// happens to be first, and not the TCP unless nothing else scales); `scale_length` names it
/// explicitly and must have a share. `None` when the estimated lengths cannot scale the robot
/// (the scale is then held by fixed lengths already).
fn scale_holder(
    problem: &Problem,
    verdicts: &[Verdict],
    base: &[Vec<f64>],
    jp: &DMatrix<f64>,
    scale: &[f64],
    opts: &Options,
) -> Result<Option<(usize, f64)>, IdentifyError> {
    let nk = problem.n_kin();
    let params = &problem.params.params;
    let lengths: Vec<usize> = (0..nk)
        .filter(|&i| verdicts[i] == Verdict::Estimated && params[i].unit == Unit::Metre)
        .collect();
    let share = scale_shares(base, jp, scale, &lengths);
    let largest = share.iter().copied().fold(0.0, f64::max);
    // The length (m) parameter `lengths[k]` carries in the scaling: `|v_i|` = share / |J_i|
    // (the DH `a` or `d` itself, or the origin translation a correction lies along).
    let carried = |k: usize| {
        let n = norm(&column(jp, lengths[k]));
        (lengths[k], if n > 0.0 { share[k] / n } else { 0.0 })
    };
    if let Some(name) = &opts.scale_length {
        let i = problem
            .params
            .index(name)
            .filter(|&i| i < nk && params[i].unit == Unit::Metre)
            .ok_or_else(|| IdentifyError::ScaleLengthNotLength { name: name.clone() })?;
        if verdicts[i] == Verdict::Fixed {
            return Ok(Some((i, 0.0)));
        }
        let Some(pos) = lengths.iter().position(|&k| k == i) else {
            return Err(IdentifyError::ScaleLengthNotEstimated { name: name.clone() });
        };
        if share[pos].is_nan() || share[pos] <= 1e-3 * largest {
            let best = (0..lengths.len())
                .max_by(|&a, &b| share[a].total_cmp(&share[b]))
                .map(|k| params[lengths[k]].name.as_str())
                .unwrap_or("-");
            return Err(IdentifyError::ScaleLengthNoScale {
                name: name.clone(),
                nominal: params[i].nominal,
                best: best.to_string(),
            });
        }
        return Ok(Some(carried(pos)));
    }
    if largest.is_nan() || largest <= 0.0 {
        return Ok(None);
    }
    let pick = |allow_tool: bool| {
        (0..lengths.len())
            .filter(|&k| allow_tool || !params[lengths[k]].name.starts_with("tool."))
            .filter(|&k| share[k] > 1e-3 * largest)
            .max_by(|&a, &b| share[a].total_cmp(&share[b]).then(b.cmp(&a)))
            .map(carried)
    };
    Ok(pick(false).or_else(|| pick(true)))
}

/// Share `|v_i| |J_i|` of each length parameter in a uniform scaling of the robot (see
/// [`scale_holder`]); all zero when the lengths cannot produce it (relative misfit > 1e-6).
fn scale_shares(
    base: &[Vec<f64>],
    jp: &DMatrix<f64>,
    scale: &[f64],
    lengths: &[usize],
) -> Vec<f64> {
    let cols: Vec<Vec<f64>> = base
        .iter()
        .cloned()
        .chain(lengths.iter().map(|&k| column(jp, k)))
        .collect();
    let norms: Vec<f64> = cols.iter().map(|c| norm(c)).collect();
    let units: Vec<Vec<f64>> = cols
        .iter()
        .zip(&norms)
        .map(|(c, &n)| {
            if n > 0.0 {
                c.iter().map(|x| x / n).collect()
            } else {
                c.clone()
            }
        })
        .collect();
    let k = units.len();
    let gram = DMatrix::from_fn(k, k, |a, b| dot(&units[a], &units[b]));
    let rhs = nalgebra::DVector::from_iterator(k, units.iter().map(|c| dot(c, scale)));
    let Ok(pinv) = gram.pseudo_inverse(1e-10) else {
        return vec![0.0; lengths.len()];
    };
    let coef = pinv * rhs;
    let mut fit = vec![0.0; scale.len()];
    for (c, u) in coef.iter().zip(&units) {
        fit.iter_mut().zip(u).for_each(|(f, x)| *f += c * x);
    }
    let misfit: f64 = fit
        .iter()
        .zip(scale)
        .map(|(f, s)| (f - s) * (f - s))
        .sum::<f64>()
        .sqrt();
    if misfit.is_nan() || misfit > 1e-6 * norm(scale) {
        return vec![0.0; lengths.len()];
    }
    // `coef` multiplies unit columns: that is already the share |v_i| |J_i|.
    coef.iter().skip(base.len()).map(|c| c.abs()).collect()
}

/// Rows per chunk of the streamed QR factorisations: fixed, so the result does not depend on
/// the number of threads.
const CHUNK_ROWS: usize = 1024;

/// Chunks processed in parallel only above this many rows (thread start-up costs more than
/// the work of a small problem).
const PARALLEL_ROWS: usize = 2000;

/// The columns of a [`Triangle`] (each `n` long: the coordinates of the matrix's columns in
/// an orthonormal basis of their span).
fn triangle_columns(t: &Triangle) -> Vec<Vec<f64>> {
    (0..t.ncols()).map(|k| t.column(k).to_vec()).collect()
}

/// How [`point_space_r`] factors the point-space matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Factoring {
    /// [`crate::solver::tsqr`]: structured Householder updates of one triangle per chunk
    /// (rows filled in sub-blocks, in cache), chunks in parallel, a fixed pairwise tree. What
    /// [`analyse`] uses.
    Tsqr,
    /// The previous path, kept as the reference of tests and benches: the dense chunk
    /// matrix (`3 * CHUNK_ROWS x n`, column-major) factored by nalgebra's QR (chunks in
    /// parallel), the chunk factors stacked one after the other in chunk order.
    Stacked,
}

/// The lever arm (m) that turns the angular rows of a tip-frame pose into lengths in
/// [`point_space_r`]: the size of a target plate or marker body.
pub const TIP_LEVER: f64 = 0.1;

/// The R factor (`n x n`, `n` = gauge columns + `n_kin`) of the point-space matrix
/// `[gauges | J_points]` at parameters `x`: the gauge generators (base translations, base
/// rotations, uniform scale, as `gauge` has them, in that order) and the kinematic columns,
/// three rows per pose (the tool point), over chunks of 1024 poses (fixed: the same bits for
/// any thread count). A measurement that sees the tip frame itself instead of the tool point
/// (`Measurement::uses_tool` false: several targets, a 6D pose) contributes six rows per pose:
/// the tip frame's origin (tool columns zero) and its rotation times [`TIP_LEVER`], so that a
/// parameter that only turns the tip frame is seen. `A^T A = R^T R`: the columns of `R` have
/// the geometry of the long ones.
pub fn point_space_r(
    problem: &Problem,
    x: &[f64],
    gauge: &kincal_plugin_sdk::Gauge,
    how: Factoring,
) -> DMatrix<f64> {
    use rayon::prelude::*;
    let nk = problem.n_kin();
    let ng = 3 * usize::from(gauge.translation)
        + 3 * usize::from(gauge.rotation)
        + usize::from(gauge.scale);
    let n = ng + nk;
    let prep = problem.model.prepare(&x[..nk]);
    let tool = problem.model.tool_params;
    let mut at_tip = x[..nk].to_vec();
    for &k in &tool {
        at_tip[k] = 0.0;
    }
    let prep_tip = problem.model.prepare(&at_tip);
    let qs: Vec<std::borrow::Cow<'_, crate::data::JointRows>> = (0..problem.instances.len())
        .map(|k| problem.effective_q(k, x))
        .collect();
    let rows: Vec<(&[f64], bool)> = (qs.iter().zip(&problem.instances))
        .flat_map(|(q, inst)| {
            let tip = !inst.measurement.uses_tool();
            q.iter().map(move |r| (r, tip))
        })
        .collect();
    // the rows of pose `q` (3, or 6 for a tip-frame pose), row-major, into `out`; returns the
    // number of rows written
    let fill = |&(q, tip): &(&[f64], bool), out: &mut [f64], dp: &mut [f64], dr: &mut [f64]| {
        let pr = if tip { &prep_tip } else { &prep };
        let p: [f64; 3] = pr
            .pose_jacobian(q, dp, dr, &mut [], &mut [])
            .position
            .into();
        let m = if tip { 6 } else { 3 };
        for (c, row) in out[..m * n].chunks_exact_mut(n).enumerate() {
            row.iter_mut().for_each(|v| *v = 0.0);
            let angular = c >= 3;
            let c = c % 3;
            let mut col = 0;
            if gauge.translation {
                if !angular {
                    row[c] = 1.0;
                }
                col += 3;
            }
            if gauge.rotation {
                if angular {
                    row[col + c] = TIP_LEVER;
                } else {
                    // e_a x p, component c
                    for a in 0..3 {
                        row[col + a] = match (a, c) {
                            (0, 1) => -p[2],
                            (0, 2) => p[1],
                            (1, 0) => p[2],
                            (1, 2) => -p[0],
                            (2, 0) => -p[1],
                            (2, 1) => p[0],
                            _ => 0.0,
                        };
                    }
                }
                col += 3;
            }
            if gauge.scale {
                if !angular {
                    row[col] = p[c];
                }
                col += 1;
            }
            if angular {
                for (o, v) in row[col..col + nk].iter_mut().zip(&dr[c * nk..(c + 1) * nk]) {
                    *o = TIP_LEVER * v;
                }
            } else {
                row[col..col + nk].copy_from_slice(&dp[c * nk..(c + 1) * nk]);
            }
            if tip {
                for &k in &tool {
                    row[col + k] = 0.0;
                }
            }
        }
        m
    };
    match how {
        Factoring::Tsqr => {
            // poses per sub-block: three (or six) rows each, about SUB_ROWS rows
            let per = (tsqr::SUB_ROWS / 3).max(1);
            let chunk = |rows: &[(&[f64], bool)]| -> Triangle {
                let mut t = Triangle::new(n);
                let mut buf = vec![0.0; 6 * per * n];
                let mut dp = vec![0.0; 3 * nk];
                let mut dr = vec![0.0; 3 * nk];
                for sub in rows.chunks(per) {
                    let mut used = 0;
                    for r in sub {
                        used += fill(r, &mut buf[used * n..], &mut dp, &mut dr);
                    }
                    t.absorb_rows(&buf[..used * n]);
                }
                t
            };
            let parts: Vec<Triangle> = if rows.len() > PARALLEL_ROWS {
                rows.par_chunks(CHUNK_ROWS).map(chunk).collect()
            } else {
                rows.chunks(CHUNK_ROWS).map(chunk).collect()
            };
            tsqr::combine(n, parts).r()
        }
        Factoring::Stacked => {
            let chunk = |rows: &[(&[f64], bool)]| -> DMatrix<f64> {
                let mut buf = vec![0.0; 6 * n];
                let mut dp = vec![0.0; 3 * nk];
                let mut dr = vec![0.0; 3 * nk];
                let total: usize = rows.iter().map(|r| if r.1 { 6 } else { 3 }).sum();
                let mut m = DMatrix::zeros(total, n);
                let mut at = 0;
                for r in rows {
                    let k = fill(r, &mut buf, &mut dp, &mut dr);
                    for c in 0..k {
                        for j in 0..n {
                            m[(at + c, j)] = buf[c * n + j];
                        }
                    }
                    at += k;
                }
                r_of(m)
            };
            let parts: Vec<DMatrix<f64>> = if rows.len() > PARALLEL_ROWS {
                rows.par_chunks(CHUNK_ROWS).map(chunk).collect()
            } else {
                rows.chunks(CHUNK_ROWS).map(chunk).collect()
            };
            stacked_r(n, parts)
        }
    }
}

/// Columns of the R factor of the point-space matrix (see [`point_space_r`]): the gauge
/// columns and the kinematic ones (`n x n_kin`).
fn point_space_factor(
    problem: &Problem,
    x: &[f64],
    gauge: &kincal_plugin_sdk::Gauge,
) -> (Vec<Vec<f64>>, DMatrix<f64>) {
    let nk = problem.n_kin();
    let r = point_space_r(problem, x, gauge, Factoring::Tsqr);
    let ng = r.ncols() - nk;
    let forced = (0..ng).map(|k| column(&r, k)).collect();
    let jp = r.columns(ng, nk).into_owned();
    (forced, jp)
}

/// [`Factoring::Stacked`]: the `n x n` factor `R` of a tall matrix `A = Q R` given as row chunks:
/// Householder QR of each chunk, then the chunk factors stacked pairwise in chunk order
/// (`[R_1; R_2] = Q' R_12`, ...). `A^T A = R^T R`, so the columns of `R` have the norms, dot
/// products and projections of the columns of `A` (to roundoff of each column's own size,
/// Householder being column-wise backward stable). Deterministic: fixed chunks, ordered
/// combination, whatever the number of threads.
fn stacked_r(n: usize, chunks: Vec<DMatrix<f64>>) -> DMatrix<f64> {
    let mut acc: Option<DMatrix<f64>> = None;
    for c in chunks {
        acc = Some(match acc {
            None => c,
            Some(a) => {
                let mut m = DMatrix::zeros(a.nrows() + c.nrows(), n);
                m.rows_mut(0, a.nrows()).copy_from(&a);
                m.rows_mut(a.nrows(), c.nrows()).copy_from(&c);
                r_of(m)
            }
        });
    }
    let a = acc.unwrap_or_else(|| DMatrix::zeros(0, n));
    // pad to n x n (fewer rows than columns: the missing rows are zero)
    let mut r = DMatrix::zeros(n, n);
    let k = a.nrows().min(n);
    r.rows_mut(0, k).copy_from(&a.rows(0, k));
    r
}

/// The R factor (`min(m, n) x n`) of one block.
fn r_of(m: DMatrix<f64>) -> DMatrix<f64> {
    if m.nrows() <= m.ncols() {
        // already short: QR would only rotate it; keep the rows (same Gram matrix)
        return m;
    }
    m.qr().r()
}

/// Columns `cols` of `g` as columns of the R factor of `g[:, cols]` (TSQR over blocks of
/// `3 * CHUNK_ROWS` rows, see [`crate::solver::tsqr`]).
fn factor_columns(g: &DMatrix<f64>, cols: &[usize]) -> Vec<Vec<f64>> {
    use rayon::prelude::*;
    let n = cols.len();
    let m = g.nrows();
    let chunk = |start: usize| -> Triangle {
        let mut t = Triangle::new(n);
        t.absorb_columns(g, cols, None, start, (3 * CHUNK_ROWS).min(m - start));
        t
    };
    let starts: Vec<usize> = (0..m).step_by(3 * CHUNK_ROWS).collect();
    let parts: Vec<Triangle> = if m > 3 * PARALLEL_ROWS {
        starts.par_iter().map(|&s| chunk(s)).collect()
    } else {
        starts.iter().map(|&s| chunk(s)).collect()
    };
    triangle_columns(&tsqr::combine(n, parts))
}

/// [`factor_columns`] of the residual Jacobian's columns `cand` at `x` without the dense
/// Jacobian: the chunk triangles come from [`Problem::fold_jacobian`] (chunks of the same
/// size, never spanning two measurements), combined in the fixed tree.
fn factor_columns_streamed(
    problem: &Problem,
    x: &[f64],
    cand: &[usize],
) -> Result<Vec<Vec<f64>>, IdentifyError> {
    let n = cand.len();
    let mut cols = vec![None; problem.params.len()];
    for (c, &i) in cand.iter().enumerate() {
        cols[i] = Some(c);
    }
    let mut r = vec![0.0; problem.n_residuals];
    let parts = problem.fold_jacobian(x, &mut r, &cols, n, 3 * CHUNK_ROWS, |g, _| {
        let mut t = Triangle::new(n);
        t.absorb_rows(g);
        t
    })?;
    Ok(triangle_columns(&tsqr::combine(n, parts)))
}

/// Analyse a problem at its current parameter values, the measurements' estimated own
/// parameters at their closed-form start ([`analysis_point`]).
pub fn analyse(problem: &Problem, opts: &Options) -> Result<Identifiability, IdentifyError> {
    let np = problem.params.len();
    let x = analysis_point(problem);
    let mut verdicts: Vec<Verdict> = problem
        .params
        .params
        .iter()
        .map(|p| {
            if p.status == Status::Fixed {
                Verdict::Fixed
            } else {
                Verdict::Estimated
            }
        })
        .collect();
    // A TCP no measurement uses is fixed at its start (the rules stage fixes it too).
    if tool_unused(problem) {
        for i in problem.model.tool_params {
            verdicts[i] = Verdict::Fixed;
        }
    }
    let gauge = problem.gauge();
    let mut notes = Vec::new();
    // Every 3N-long point-space vector (gauges, parameter columns) is replaced by its
    // coordinates in an orthonormal basis of their joint span: the columns of the R factor
    // of `[gauges | J_points]`, streamed over chunks of rows (see [`point_space_factor`]).
    // Norms, dot products and projections are preserved, so every decision below is the one
    // the full columns would give, with memory independent of the row count.
    let (forced, jp) = point_space_factor(problem, &x, &gauge);
    let mut forced: Vec<Vec<f64>> = forced;
    let mut names_g: Vec<&str> = Vec::new();
    if gauge.translation {
        names_g.extend(["base translation"; 3]);
    }
    if gauge.rotation {
        names_g.extend(["base rotation"; 3]);
    }
    let scale_vec = gauge.scale.then(|| forced.pop()).flatten();
    let mut scale_param = None;
    if let Some(v) = scale_vec {
        let held = scale_holder(problem, &verdicts, &forced, &jp, &v, opts)?;
        let chosen = held.map(|h| h.0);
        let carried = held.map(|h| h.1);
        forced.push(v);
        names_g.push("scale");
        if let Some(i) = chosen {
            if verdicts[i] == Verdict::Estimated {
                verdicts[i] = Verdict::Unidentifiable(
                    "scale gauge: point constraints cannot see a uniform scale of all lengths; held at its value \
                     to fix the scale (add a `distance` or tracker measurement to identify it)"
                        .into(),
                );
            }
            scale_param = Some(i);
        }
        notes.push(match chosen {
            Some(i) => format!(
                "scale gauge: held by `{}`, which carries {:.1} mm of the robot's size (the largest share of a uniform scaling of all lengths); add a `distance` or tracker measurement to identify the scale",
                problem.params.params[i].name,
                carried.unwrap_or(0.0) * 1e3
            ),
            None => "scale gauge: held by the fixed lengths (the estimated lengths cannot scale the robot uniformly)".into(),
        });
    }
    if gauge.translation || gauge.rotation {
        notes.push(format!(
            "base gauge: the measurements are blind to {} of the base",
            match (gauge.translation, gauge.rotation) {
                (true, true) => "any rigid motion",
                (true, false) => "translations",
                _ => "rotations",
            }
        ));
    }
    let kept1 = point_space_stage(problem, &jp, &forced, &names_g, &mut verdicts);
    residual_space_stage(problem, &x, &kept1, &mut verdicts)?;
    let free = (0..np)
        .filter(|&i| verdicts[i] == Verdict::Estimated)
        .collect();
    Ok(Identifiability {
        verdicts,
        free,
        scale_param,
        notes,
    })
}

/// The parameters the rank tests of [`analyse`] are made at: the start values, except that the
/// estimated own parameters of the measurements sit at their closed-form start
/// (`Measurement::initial_own`, kept as the parameter's nominal), not at a user's `value:`.
/// A user start can be a singular point of the parameters (every reflector of a tracker at one
/// point, a marker at no rotation) where directions the data determine vanish; the closed form
/// fits the data, a generic point. The solve still starts from the user's values. The weak
/// test's normal matrix is taken there too (`calibrate::estimate`).
pub fn analysis_point(problem: &Problem) -> Vec<f64> {
    let mut x = problem.params.values();
    let params = &problem.params.params;
    for inst in &problem.instances {
        for i in inst.own_start..(inst.own_start + inst.own_len).min(x.len()) {
            if params[i].status != Status::Fixed {
                x[i] = params[i].nominal;
            }
        }
    }
    x
}

/// Stage 1 of [`analyse`]: the kinematic candidates in point space (the TCP first, then the
/// chain from base to tip) against the gauges `forced` (named `names_g`); marks the dependent
/// ones unidentifiable with the reason and returns the kept ones.
fn point_space_stage(
    problem: &Problem,
    jp: &DMatrix<f64>,
    forced: &[Vec<f64>],
    names_g: &[&str],
    verdicts: &mut [Verdict],
) -> Vec<usize> {
    let nk = problem.n_kin();
    // Stage 1: point space, kinematic candidates; the TCP first (a user re-identifies the
    // probe tip with every new tool, so where the tip and the last link are redundant the
    // tip is kept), then the chain from base to tip.
    let tool = problem.model.tool_params;
    let cand1: Vec<usize> = tool
        .iter()
        .copied()
        .chain((0..nk).filter(|i| !tool.contains(i)))
        .filter(|&i| verdicts[i] == Verdict::Estimated)
        .collect();
    let cols1: Vec<Vec<f64>> = cand1.iter().map(|&k| column(jp, k)).collect();
    let chosen1 = pivoted_qr(forced, &cols1, RANK_TOL);
    let largest1 = forced
        .iter()
        .chain(&cols1)
        .map(|c| norm(c))
        .fold(0.0, f64::max);
    let kept1: Vec<usize> = cand1
        .iter()
        .zip(&chosen1)
        .filter(|(_, c)| c.is_some())
        .map(|(&k, _)| k)
        .collect();
    let forced_unit: Vec<Vec<f64>> = forced.iter().map(|f| unit(f)).collect();
    let kept_cols1: Vec<Vec<f64>> = kept1.iter().map(|&j| unit(&column(jp, j))).collect();
    let explainer1 = Explainer::new(
        forced_unit
            .iter()
            .chain(&kept_cols1)
            .map(|v| v.as_slice())
            .collect(),
    );
    for (idx, &k) in cand1.iter().enumerate() {
        if chosen1[idx].is_some() {
            continue;
        }
        let target = unit(&cols1[idx]);
        if norm(&cols1[idx]) <= RANK_TOL * largest1 {
            verdicts[k] = Verdict::Unidentifiable("no effect on any tool point of the data".into());
            continue;
        }
        let coef = explainer1.coefficients(&target);
        verdicts[k] = Verdict::Unidentifiable(point_space_reason(
            problem,
            &coef,
            names_g,
            &kept1,
            forced_unit.len(),
        ));
    }
    kept1
}

/// Why a point-space candidate is unidentifiable, from its coefficients `coef` over the
/// gauges (the first `n_forced`, named `names_g`) and the kept columns `kept1`.
fn point_space_reason(
    problem: &Problem,
    coef: &[f64],
    names_g: &[&str],
    kept1: &[usize],
    n_forced: usize,
) -> String {
    let mut gauges: Vec<&str> = Vec::new();
    for (g, c) in names_g.iter().zip(coef) {
        if c.abs() > 1e-6 && !gauges.contains(g) {
            gauges.push(g);
        }
    }
    let mut partners: Vec<(f64, &str)> = kept1
        .iter()
        .zip(&coef[n_forced..])
        .filter(|(_, c)| c.abs() > 1e-6)
        .map(|(&j, c)| (c.abs(), problem.params.params[j].name.as_str()))
        .collect();
    partners.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap_or(std::cmp::Ordering::Equal));
    let partners: Vec<&str> = partners.iter().map(|p| p.1).collect();
    match (gauges.is_empty(), partners.is_empty()) {
        (false, true) => format!(
            "{} gauge: its effect is a {} of the whole robot, which the measurements cannot see",
            gauges.join(" + "),
            gauges.join(" + ")
        ),
        (true, false) => format!(
            "structural redundancy: its effect equals a combination of {}",
            partners.join(", ")
        ),
        (false, false) => format!(
            "redundant with {} up to a {} of the whole robot ({} gauge)",
            partners.join(", "),
            gauges.join(" + "),
            gauges.join(" + ")
        ),
        (true, true) => "its effect cannot be separated from the parameters kept".into(),
    }
}

/// Stage 2 of [`analyse`]: the kept kinematic and the own parameters in residual space; marks
/// the dependent ones unidentifiable with the parameters they cannot be separated from.
fn residual_space_stage(
    problem: &Problem,
    x: &[f64],
    kept1: &[usize],
    verdicts: &mut [Verdict],
) -> Result<(), IdentifyError> {
    let (nk, np) = (problem.n_kin(), problem.params.len());
    // Stage 2: residual space: the measuring frames first (a rigid motion of the whole robot
    // is then held in the kinematic parameters that make it, and the frame carries it), then
    // the kept kinematic and the other own parameters.
    // The own parameters of a measurement that sees the tip frame itself (target offsets, a
    // marker: `uses_tool` false) come next, before the kinematic ones: a rigid change of the
    // tip frame is then held in the last links and carried by the offsets, so the exported
    // flange stays at the drawing too.
    let frames = measuring_frames(problem);
    let frame_of = |i: usize| frames.iter().find(|f| f.params.contains(&i));
    let tip_own = |i: usize| {
        (problem.instances.iter()).any(|inst| {
            !inst.measurement.uses_tool()
                && (inst.own_start..inst.own_start + inst.own_len).contains(&i)
        })
    };
    let free_own = |i: &usize| verdicts[*i] == Verdict::Estimated && frame_of(*i).is_none();
    let cand2: Vec<usize> = (frames.iter().flat_map(|f| f.params))
        .filter(|&i| verdicts[i] == Verdict::Estimated)
        .chain((nk..np).filter(free_own).filter(|&i| tip_own(i)))
        .chain(kept1.iter().copied())
        .chain((nk..np).filter(free_own).filter(|&i| !tip_own(i)))
        .collect();
    if !cand2.is_empty() {
        // the R factor's columns stand for the residual columns (same geometry, short)
        let cols2 = if problem.n_residuals > crate::solver::STREAM_RESIDUALS {
            factor_columns_streamed(problem, x, &cand2)?
        } else {
            let mut r = vec![0.0; problem.n_residuals];
            let mut g = DMatrix::zeros(problem.n_residuals, np);
            problem.evaluate(x, &mut r, Some(&mut g))?;
            factor_columns(&g, &cand2)
        };
        let chosen2 = pivoted_qr(&[], &cols2, RANK_TOL);
        let kept2: Vec<usize> = cand2
            .iter()
            .zip(&chosen2)
            .filter(|(_, c)| c.is_some())
            .map(|(&k, _)| k)
            .collect();
        let largest2 = cols2.iter().map(|c| norm(c)).fold(0.0, f64::max);
        let kept_cols2: Vec<Vec<f64>> = cand2
            .iter()
            .zip(&chosen2)
            .zip(&cols2)
            .filter(|((_, c), _)| c.is_some())
            .map(|(_, col)| unit(col))
            .collect();
        let explainer2 = Explainer::new(kept_cols2.iter().map(|v| v.as_slice()).collect());
        for (idx, &k) in cand2.iter().enumerate() {
            if chosen2[idx].is_some() {
                continue;
            }
            let target = unit(&cols2[idx]);
            if norm(&cols2[idx]) <= RANK_TOL * largest2 {
                verdicts[k] =
                    Verdict::Unidentifiable("no effect on any residual of the run".into());
                continue;
            }
            let coef = explainer2.coefficients(&target);
            let partners: Vec<&str> = kept2
                .iter()
                .zip(&coef)
                .filter(|(_, c)| c.abs() > 1e-6)
                .map(|(&j, _)| problem.params.params[j].name.as_str())
                .collect();
            if let Some(reason) = frame_gauge_reason(problem, &frames, &kept2, &coef, k) {
                verdicts[k] = Verdict::Unidentifiable(reason);
                continue;
            }
            verdicts[k] = Verdict::Unidentifiable(format!(
                "the residuals cannot separate it from {}",
                if partners.is_empty() {
                    "the other parameters".to_string()
                } else {
                    partners.join(", ")
                }
            ));
        }
    }
    Ok(())
}

/// The reason of a kinematic parameter `k` held in residual space because its effect lies in
/// the span of the measuring frames (`coef` over the kept columns `kept2`): a rigid motion of
/// the whole robot, absorbed by the frames. `None` when `k` is not kinematic or its effect
/// needs other kinematic parameters too (a plain redundancy).
fn frame_gauge_reason(
    problem: &Problem,
    frames: &[MeasuringFrame],
    kept2: &[usize],
    coef: &[f64],
    k: usize,
) -> Option<String> {
    if k >= problem.n_kin() {
        return None;
    }
    let used: Vec<usize> = (kept2.iter().zip(coef))
        .filter(|(_, c)| c.abs() > 1e-6)
        .map(|(&j, _)| j)
        .collect();
    let by: Vec<&MeasuringFrame> = frames
        .iter()
        .filter(|f| used.iter().any(|j| f.params.contains(j)))
        .collect();
    if by.is_empty()
        || used
            .iter()
            .any(|j| !by.iter().any(|f| f.params.contains(j)))
    {
        return None;
    }
    let names: Vec<String> = by
        .iter()
        .map(|f| {
            let inst = &problem.instances[f.instance];
            let name = format!("{}.{}", inst.name, f.prefix);
            format!(
                "the {} frame `{}`",
                inst.type_name,
                name.trim_end_matches('.')
            )
        })
        .collect();
    Some(format!(
        "gauge: the base pose is absorbed by {} (a rigid motion of the whole robot; held at its start so the exported base stays at the drawing, the frame is estimated)",
        names.join(" and ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pivoted_qr_finds_exact_dependence_and_respects_forced_columns() {
        let a = vec![1.0, 0.0, 0.0];
        let b = vec![0.0, 1.0, 0.0];
        let c = vec![1.0, 1.0, 0.0];
        let d = vec![0.0, 0.0, 2.0];
        let out = pivoted_qr(std::slice::from_ref(&a), &[a.clone(), b, c, d], RANK_TOL);
        assert_eq!(out[0], None, "a is in the span of the forced column");
        assert!(out[1].is_some() && out[3].is_some());
        assert_eq!(out[2], None, "c = a + b");
    }

    /// An exactly redundant group whose second member is nearly parallel to the first (3 deg):
    /// in priority order the clean third is held and carried by the difference of the pair
    /// (coefficient 1 / sin 3 deg = 19); the swap keeps it and holds the nearly parallel one.
    /// A group of about equally parallel members keeps the priority order's choice.
    #[test]
    fn pivoted_qr_swaps_a_nearly_parallel_member_for_a_clean_one() {
        let t = 3f64.to_radians();
        let a = vec![1.0, 0.0, 0.0, 0.0];
        let b = vec![t.cos(), 0.0, t.sin(), 0.0];
        let c = vec![0.0, 0.0, 1.0, 0.0];
        let d = vec![0.0, 1.0, 0.0, 0.0];
        let out = pivoted_qr(&[], &[a.clone(), b, c.clone(), d.clone()], RANK_TOL);
        assert_eq!(out.iter().filter(|o| o.is_some()).count(), 3);
        assert_eq!(out[1], None, "{out:?}: the nearly parallel one is held");
        assert!(out[0].is_some() && out[2].is_some() && out[3].is_some());
        // a, d and their diagonal: coefficients 1 / sqrt(2) on each, no swap
        let e = vec![1.0, 1.0, 0.0, 0.0];
        let out = pivoted_qr(&[], &[a, d, e, c], RANK_TOL);
        assert_eq!(out, vec![Some(0), Some(1), None, Some(2)]);
    }

    /// The rank decisions on the streamed R factor (several chunks, stacked) equal those on
    /// the full columns, dependent columns included.
    #[test]
    fn factor_columns_keep_the_rank_decisions_of_the_full_columns() {
        let m = 3 * CHUNK_ROWS * 2 + 7; // three chunks, the last one short
        // deterministic pseudo-random columns
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut g = DMatrix::from_fn(m, 6, |_, _| next());
        for i in 0..m {
            g[(i, 2)] = 2.0 * g[(i, 0)] - 0.5 * g[(i, 1)]; // exact dependence
            g[(i, 4)] = 1e-18 * g[(i, 3)]; // no effect
        }
        let cols: Vec<usize> = (0..6).collect();
        let full: Vec<Vec<f64>> = cols.iter().map(|&k| column(&g, k)).collect();
        let short = factor_columns(&g, &cols);
        assert_eq!(short[0].len(), 6);
        let a = pivoted_qr(&[], &full, RANK_TOL);
        let b = pivoted_qr(&[], &short, RANK_TOL);
        assert_eq!(a, b);
        assert_eq!(a, vec![Some(0), Some(1), None, Some(2), None, Some(3)]);
        for i in 0..6 {
            for j in 0..6 {
                let (x, y) = (dot(&full[i], &full[j]), dot(&short[i], &short[j]));
                assert!(
                    (x - y).abs() <= 1e-10 * (1.0 + x.abs()),
                    "{i},{j}: {x} vs {y}"
                );
            }
        }
    }
}
