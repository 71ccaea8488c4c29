//! `model: auto` (the default of `kincal calibrate` when the config names no model): the error
//! model, the model extensions, the weak-parameter policy and the prior strength chosen by
//! grouped K-fold cross-validation ([`crate::crossval`]), the most accurate held-out candidate
//! winning and ties (within [`TIE`]) going to the simplest. See docs/model-selection.md.
//!
//! The product of the choices is pruned greedily, each stage starting from the winner of the
//! previous ones ([`select`]):
//! 1. the error models: `dh` (where the chain has a DH form) and `full`, at the defaults;
//! 2. the weak policies `prior` and `estimate` against the default `hold` (where the winner has weak
//!    parameters);
//! 3. the prior strength (every candidate has the tolerance priors, `dh` too, unless the config
//!    says `priors: none`): [`PRIOR_FACTORS`] times the
//!    documented tolerances ([`crate::calibrate::PRIOR_LENGTH`], [`crate::calibrate::PRIOR_ANGLE`]) against 1x;
//! 4. the extensions the data supports, each on the winner: `elastostatic` (where link masses or
//!    payloads give a joint a gravity torque: its compliances are identifiable), then with lost
//!    motion on top if it won; `joint-harmonics` (first order, every revolute joint) where the
//!    residuals are at least [`HARMONICS_DATA_RATIO`] times the estimated parameters; the
//!    compliance and lost-motion candidates with their physical range as bounds and as a prior
//!    ([`BOUND_SIGMAS`]), the harmonics candidate with its range as a prior
//!    ([`HARMONICS_MAX`]);
//! 5. where an extension won: the prior strength again on the winner, then lost motion on that
//!    prior if elastostatic won without it.
//!
//! At most 2 + 2 + 2 + 3 + 3 = 12 candidates are scored, each by one cross-validation whose folds
//! run in parallel (rayon, as `cross-validate`), the candidates of a stage too. A setting the
//! config gives (`identifiability.weak`, `.priors`, `.prior_scale`, an extension block) is kept
//! and not searched. Fewer than 2 groups to leave out: the stated default (`dh` for a DH table,
//! `full` otherwise, as before `auto`) with a warning, never a failure.

use crate::calibrate::{self, Run, RunError};
use crate::choice::{CandidateRow, Selection};
use crate::config::{
    BlockFault, Config, ConfigError, IdentifiabilityConfig, PriorScale, SelectionConfig,
};
use crate::crossval::{self, Split};
use crate::evaluate::FoldBy;
use std::path::Path;

/// Relative tie tolerance of the held-out errors (default of `selection.tie`).
pub const TIE: f64 = 0.01;
/// Most folds of a split (default of `selection.folds`).
pub const MAX_FOLDS: usize = 5;
/// The prior strengths tried besides 1x (multipliers of the tolerance sigmas).
pub const PRIOR_FACTORS: [f64; 2] = [0.3, 3.0];
/// The lost-motion smoothing torque of the lost-motion candidate (N*m, the documented value).
pub const LOST_MOTION_TORQUE: f64 = 2.0;
/// The physical bounds of the elastostatic candidates: compliance (rad/(N*m), 0 to 5.7
/// deg/(kN*m)) and lost motion (rad, 0 to 3.4 arcmin), as in configs/mukca-panda2-elastic.yaml
/// (the Panda's; `selection.compliance_max` / `lost_motion_max` give another arm's).
pub const COMPLIANCE_MAX: f64 = 1.0e-4;
/// See [`COMPLIANCE_MAX`].
pub const LOST_MOTION_MAX: f64 = 1.0e-3;
/// The physical range of a `joint-harmonics` candidate's amplitudes (rad, 3.4 arcmin, as
/// [`LOST_MOTION_MAX`]: the once-per-turn transmission and encoder-mounting error of a geared
/// joint), as its prior: centred on zero, [`BOUND_SIGMAS`] standard deviations to the range,
/// no bound (an amplitude has either sign). Without it an amplitude the data barely sees goes
/// where the noise takes it: on the nine MUKCa panda_2 placements (configs/mukca-panda2-all.yaml)
/// `panda_joint7.cos1` was fitted to 2.6 deg with a standard deviation of 3.1 deg (the ball
/// is close to that joint's axis). `selection.harmonics_max` gives another arm's.
pub const HARMONICS_MAX: f64 = 1.0e-3;
/// The physical range of an extension candidate's compliance and lost motion
/// ([`COMPLIANCE_MAX`], [`LOST_MOTION_MAX`]) in standard deviations of its prior (centred on
/// zero, the rigid arm). Without a prior, a compliance the data barely determines (a wrist joint
/// with little gravity torque) goes to a bound: fitted to one placement of the MUKCa Pandas, 2
/// to 4 of the 7 compliances sat at 0 or at the maximum, with standard errors above the range.
pub const BOUND_SIGMAS: f64 = 3.0;
/// Residuals per estimated parameter a run needs before `joint-harmonics` is a candidate.
pub const HARMONICS_DATA_RATIO: f64 = 10.0;

/// An error model of a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    /// The seed paper's DH model.
    Dh,
    /// The complete model.
    Full,
}

/// A model extension of a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Extension {
    /// Joint compliance under gravity.
    Elastostatic,
    /// Joint compliance and lost motion.
    LostMotion,
    /// First-order joint harmonics.
    Harmonics,
}

/// One point of the search.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Error model.
    pub model: Model,
    /// Weak policy (`hold`, `prior`, `estimate`); `None`: as the config says.
    pub weak: Option<&'static str>,
    /// Prior strength (multiplier of the tolerances); `None`: as the config says (1x by
    /// default for `full`, none for `dh`).
    pub prior: Option<f64>,
    /// Extensions added.
    pub extensions: Vec<Extension>,
}

const POLICIES: [&str; 3] = ["hold", "prior", "estimate"];

impl Candidate {
    /// Its label in the candidates table.
    pub fn label(&self, cfg: &Config) -> String {
        self.label_priors(cfg, self.has_priors(cfg))
    }

    /// Its label, the tolerance priors on or off as `priors` says.
    fn label_priors(&self, cfg: &Config, priors: bool) -> String {
        let id = cfg.raw.identifiability.as_ref();
        let weak = self
            .weak
            .map(str::to_string)
            .or_else(|| id.and_then(|i| i.weak.clone()))
            .unwrap_or_else(|| "hold".into());
        let mut s = match self.model {
            Model::Dh => format!("dh weak={weak}"),
            Model::Full => format!("full weak={weak}"),
        };
        if priors {
            match (self.prior, id.and_then(|i| i.prior_scale.clone())) {
                (Some(f), _) => s.push_str(&format!(" prior={f}x")),
                (None, Some(PriorScale::Value(v))) => s.push_str(&format!(" prior={v}x")),
                (None, Some(PriorScale::Word(w))) => s.push_str(&format!(" prior={w}")),
                (None, None) => s.push_str(" prior=1x"),
            }
        }
        for e in &self.extensions {
            s.push_str(match e {
                Extension::Elastostatic => " +elastostatic",
                Extension::LostMotion => " +elastostatic+lost_motion",
                Extension::Harmonics => " +joint-harmonics",
            });
        }
        s
    }

    /// Whether the tolerance priors are on: unless the config says `priors: none`, every
    /// candidate has them, the `dh` model too (issue 27's priors by default: without them a
    /// `dh` fit of one placement is free in the directions its poses barely see, and on the
    /// MUKCa data extrapolates 1.13x worse than with them, where the in-placement folds cannot
    /// tell; docs/model-selection.md). `model: dh` named by a config stays eq. (17) unchanged.
    fn has_priors(&self, cfg: &Config) -> bool {
        cfg.raw
            .identifiability
            .as_ref()
            .and_then(|i| i.priors.as_deref())
            .is_none_or(|p| p == "tolerance")
    }

    /// Simplicity order (smaller is simpler): extensions, then the error model, then the weak
    /// policy (hold, prior, estimate), then the prior strength, the tighter prior first (it
    /// leaves the data fewer effective parameters: 0.3x before 1x before 3x).
    fn complexity(&self) -> (usize, usize, usize, u64) {
        let weak = self
            .weak
            .and_then(|w| POLICIES.iter().position(|p| *p == w))
            .unwrap_or(0);
        let prior = self.prior.unwrap_or(1.0);
        (
            self.extensions.len(),
            (self.model == Model::Full) as usize,
            weak,
            (prior * 1e6) as u64,
        )
    }

    /// The config of this candidate: `base` with the model, policy, prior and extension blocks
    /// set (nothing else changed).
    pub fn apply(&self, base: &Config, sel: &SelectionConfig) -> Config {
        let mut cfg = base.clone();
        cfg.raw.model = Some(
            match self.model {
                Model::Dh => "dh",
                Model::Full => "full",
            }
            .into(),
        );
        let id = (cfg.raw.identifiability).get_or_insert_with(IdentifiabilityConfig::default);
        if id.priors.is_none() {
            id.priors = Some("tolerance".into());
        }
        if let Some(w) = self.weak {
            id.weak = Some(w.into());
        }
        if let Some(f) = self.prior {
            id.prior_scale = Some(PriorScale::Value(f));
        }
        let name = extension_name(base);
        for e in &self.extensions {
            let mut b = serde_yaml::Mapping::new();
            match e {
                Extension::Elastostatic | Extension::LostMotion => {
                    b.insert("name".into(), name.clone().into());
                    b.insert("type".into(), "elastostatic".into());
                    if let Some(m) = &sel.link_masses {
                        let p = base.resolve(m).display().to_string();
                        b.insert("link_masses".into(), p.into());
                    }
                    if let Some(p) = sel.payload {
                        b.insert("payload".into(), p.into());
                    }
                    if let Some(p) = &sel.series_payload {
                        b.insert("series_payload".into(), p.clone().into());
                    }
                    let max = sel.compliance_max.unwrap_or(COMPLIANCE_MAX);
                    cfg.raw
                        .parameters
                        .push(bound_rule(&format!("{name}.*.compliance"), max));
                    if *e == Extension::LostMotion {
                        b.insert("lost_motion".into(), LOST_MOTION_TORQUE.into());
                        cfg.raw.parameters.push(bound_rule(
                            &format!("{name}.*.lost_motion"),
                            (sel.lost_motion_max).unwrap_or(LOST_MOTION_MAX / base.units.angle),
                        ));
                    }
                }
                Extension::Harmonics => {
                    b.insert("name".into(), format!("{name}_harmonics").into());
                    b.insert("type".into(), "joint-harmonics".into());
                    let max = (sel.harmonics_max).unwrap_or(HARMONICS_MAX / base.units.angle);
                    cfg.raw.parameters.push(crate::params::Rule {
                        bounds: None,
                        ..bound_rule(&format!("{name}_harmonics.*"), max)
                    });
                }
            }
            cfg.raw.measurements.push(b);
        }
        cfg
    }
}

/// `{match: pattern, bounds: [0, max], prior: {sigma: max / BOUND_SIGMAS, mean: 0}}`: the
/// physical range as a bound and as the prior (the range [`BOUND_SIGMAS`] standard deviations
/// of a prior centred on the rigid arm), as the tolerance priors do for the geometry.
fn bound_rule(pattern: &str, max: f64) -> crate::params::Rule {
    crate::params::Rule {
        pattern: pattern.into(),
        status: None,
        bounds: Some([0.0, max]),
        relative: false,
        value: None,
        prior: Some(crate::params::PriorSpec {
            sigma: max / BOUND_SIGMAS,
            mean: Some(0.0),
        }),
    }
}

/// The name of the extension blocks a candidate adds (`elastic`, or `auto_elastic` when the
/// config has a block of that name).
fn extension_name(cfg: &Config) -> String {
    let taken = |n: &str| {
        (cfg.raw.measurements.iter()).any(|b| b.get("name").and_then(|v| v.as_str()) == Some(n))
    };
    if taken("elastic") || taken("elastic_harmonics") {
        "auto_elastic".into()
    } else {
        "elastic".into()
    }
}

/// The block type of a measurement block.
fn block_type(b: &serde_yaml::Mapping) -> &str {
    b.get("type")
        .and_then(|v| v.as_str())
        .unwrap_or("probe-point")
}

/// Whether the config names a model extension itself (then none is searched).
fn has_extension(cfg: &Config) -> bool {
    (cfg.raw.measurements.iter())
        .any(|b| matches!(block_type(b), "elastostatic" | "joint-harmonics"))
}

/// How a selection groups the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grouping {
    /// A `cross-validate` split.
    Split(Split),
    /// One probe-point measurement (block `block`): its poses in `k` folds of contiguous
    /// regions of each series' configurations ([`principal_blocks`]), each
    /// left-out pose scored by its distance from the fixed point (series mean) of the training
    /// poses of its series ([`probe_pose_cv`]); the distances of the block stay in training.
    ProbePoses {
        /// Index of the probe-point block.
        block: usize,
        /// Folds.
        k: usize,
    },
}

impl std::fmt::Display for Grouping {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Grouping::Split(s) => write!(f, "{s}"),
            Grouping::ProbePoses { k, .. } => write!(f, "pose={k}"),
        }
    }
}

/// How the data is grouped for the cross-validation: the probe-point measurements
/// (placements) when there are several (in at most `k` interleaved folds); one probe-point
/// measurement: `k` folds of its poses by region of the configurations ([`principal_blocks`]),
/// the left-out orientations scored about the
/// training fixed points ([`Grouping::ProbePoses`]; leaving a whole series out would drop its
/// fixed point and the distances, a different problem than the fit on all data); tracker / pose
/// data: its series, else `k` interleaved pose folds. `None`: fewer than 2 groups.
pub fn grouping_for(cfg: &Config, k: usize) -> Result<Option<Grouping>, RunError> {
    let probes = probe_blocks(cfg);
    if let [i] = probes[..] {
        let poses = calibrate::fold_unit_count(cfg, i, FoldBy::Pose)?.unwrap_or(0);
        return Ok((poses >= 2 * k).then_some(Grouping::ProbePoses { block: i, k }));
    }
    Ok(split_for(cfg, k)?.map(Grouping::Split))
}

/// The indices of the probe-point blocks of `cfg`.
fn probe_blocks(cfg: &Config) -> Vec<usize> {
    (0..cfg.raw.measurements.len())
        .filter(|&i| crossval::is_probe(&cfg.raw.measurements[i]))
        .collect()
}

/// The `cross-validate` split of [`grouping_for`] (probe-point measurements, else series of
/// one, else tracker / pose series or poses).
pub fn split_for(cfg: &Config, k: usize) -> Result<Option<Split>, RunError> {
    let blocks = &cfg.raw.measurements;
    let probes = probe_blocks(cfg);
    let series_of = |i: usize| -> Result<usize, RunError> {
        match blocks[i].get("series").and_then(|v| v.as_sequence()) {
            Some(list) => Ok(list.len()),
            None => Ok(calibrate::fold_unit_count(cfg, i, FoldBy::Series)?.unwrap_or(0)),
        }
    };
    if probes.len() > k {
        return Ok(Some(Split::Folds(k)));
    }
    if probes.len() >= 2 {
        return Ok(Some(Split::Measurement));
    }
    if let [i] = probes[..] {
        return Ok((series_of(i)? >= 2).then_some(Split::Series));
    }
    let rows: Vec<usize> = (0..blocks.len())
        .filter(|&i| crossval::is_row_foldable(&blocks[i]))
        .collect();
    if rows.is_empty() {
        return Ok(None);
    }
    if rows.iter().all(|&i| series_of(i).is_ok_and(|n| n >= 2)) {
        return Ok(Some(Split::Series));
    }
    for &i in &rows {
        let poses = calibrate::fold_unit_count(cfg, i, FoldBy::Pose)?.unwrap_or(0);
        if poses < 2 {
            return Ok(None);
        }
    }
    Ok(Some(Split::Pose(k)))
}

/// A scored candidate.
struct Scored {
    candidate: Candidate,
    row: CandidateRow,
    /// The unit of its held-out error (`None`: not scored).
    unit: Option<&'static str>,
}

/// The grouping of a selection and, for [`Grouping::ProbePoses`], the fold of each pose unit
/// ([`fold_assignment`]): computed once from the data, the same for every candidate.
struct FoldPlan {
    grouping: Grouping,
    assign: Option<std::sync::Arc<[usize]>>,
}

impl FoldPlan {
    fn new(cfg: &Config, grouping: Grouping) -> Result<FoldPlan, RunError> {
        let assign = match grouping {
            Grouping::ProbePoses { block, k } => fold_assignment(cfg, block, k)?,
            Grouping::Split(_) => None,
        };
        Ok(FoldPlan { grouping, assign })
    }
}

/// The held-out error of `cfg` by `plan`, the refits it took and the error's unit (`m`, or
/// `px` for camera folds: [`crossval::ScoreUnit`]).
fn cross_validate(cfg: Config, plan: &FoldPlan) -> Result<(f64, usize, &'static str), RunError> {
    match plan.grouping {
        Grouping::ProbePoses { block, k } => {
            let (e, fits) = probe_pose_folds(&cfg, block, k, plan.assign.clone())?;
            Ok((e, fits, "m"))
        }
        Grouping::Split(split) => {
            let cv = crossval::run_config(cfg, split, None)?;
            let s = &cv.settings[0];
            let ok = s.folds.iter().all(|f| f.calibrated.consistency.is_finite());
            if !ok {
                return Err(RunError::Other("a fold was not scored".into()));
            }
            Ok((s.consistency_gmean, s.folds.len(), cv.score_unit().stored()))
        }
    }
}

/// K-fold cross-validation of one probe-point measurement (block `block` of `cfg`) by its
/// poses: fold `f` refits without the poses of block `f` of each series ([`principal_blocks`]:
/// contiguous regions of the configurations; the distances kept) and scores each
/// left-out pose by the distance of its tool point (the refit robot and extensions) from the
/// mean tool point of the training poses of its series, the refit's fixed point. Returns the
/// mean of those distances over every left-out pose (m) and the refits (`k`, in parallel).
pub fn probe_pose_cv(cfg: &Config, block: usize, k: usize) -> Result<(f64, usize), RunError> {
    probe_pose_folds(cfg, block, k, fold_assignment(cfg, block, k)?)
}

/// [`probe_pose_cv`] with the fold of each pose unit given (`None`: `u % k`).
fn probe_pose_folds(
    cfg: &Config,
    block: usize,
    k: usize,
    assign: Option<std::sync::Arc<[usize]>>,
) -> Result<(f64, usize), RunError> {
    use rayon::prelude::*;
    let b = cfg.raw.measurements.get(block).ok_or_else(|| {
        RunError::Config(cfg.invalid(format!("measurements[{block}]: no such block")))
    })?;
    let name = b.get("name").and_then(|v| v.as_str()).unwrap_or_default();
    let entry = crossval::as_evaluate(b, None, None);
    let folds: Vec<(f64, usize)> = (0..k)
        .into_par_iter()
        .map(|fold| {
            let mut c = cfg.clone();
            c.raw.evaluate = vec![entry.clone()];
            c.fold = Some(crate::evaluate::RowFold {
                measurement: block,
                entry: 0,
                by: FoldBy::Pose,
                folds: k,
                fold,
                assign: assign.clone(),
            });
            let run = calibrate::prepare_config(c, Some(Path::new("/nonexistent-auto")))?;
            let out = calibrate::solve(&run, |_| {})?;
            held_out_distances(&run, &out.x, name)
        })
        .collect::<Result<_, RunError>>()?;
    let (sum, n) = (folds.iter()).fold((0.0, 0), |(s, n), &(a, m)| (s + a, n + m));
    if n == 0 {
        return Err(RunError::Other("no left-out pose was scored".into()));
    }
    Ok((sum / n as f64, k))
}

/// The fold of each pose unit of probe-point block `block` ([`Grouping::ProbePoses`]): within
/// each series, the poses ordered along the first principal component of their joint vectors
/// and cut into `k` contiguous blocks ([`principal_blocks`]); fold `f` leaves out block `f` of
/// every series. A left-out block is a region of the configurations the refit has not seen, so
/// the score measures extrapolation in the robot's configurations (what a new placement of the
/// fixed points asks of the model), not interpolation between interleaved neighbours: on the
/// MUKCa data (12 training placements, every candidate fitted and scored on the other
/// placements) the candidates chosen this way are 0.90x the rigid fit held out where
/// interleaved folds gave 0.96x (docs/model-selection.md). `None` without pose units.
fn fold_assignment(
    cfg: &Config,
    block: usize,
    k: usize,
) -> Result<Option<std::sync::Arc<[usize]>>, RunError> {
    let Some(calibrate::UnitRows { units, q, series }) =
        calibrate::fold_unit_rows(cfg, block, FoldBy::Pose)?
    else {
        return Ok(None);
    };
    let n_units = units.iter().max().map_or(0, |u| u + 1);
    // the first row of each unit (the rows of one pose share its joint vector)
    let mut first = vec![usize::MAX; n_units];
    for (r, &u) in units.iter().enumerate() {
        if first[u] == usize::MAX {
            first[u] = r;
        }
    }
    // the units of each series, in order of first appearance (a map: linear in the poses)
    let mut index: std::collections::HashMap<&str, usize> = Default::default();
    let mut by_series: Vec<Vec<usize>> = Vec::new();
    for (u, &r) in first.iter().enumerate() {
        let Some(s) = series.get(r) else { continue };
        let i = *index.entry(s.as_str()).or_insert_with(|| {
            by_series.push(Vec::new());
            by_series.len() - 1
        });
        by_series[i].push(u);
    }
    let mut assign: Vec<usize> = (0..n_units).map(|u| u % k).collect();
    for us in &by_series {
        let pts: Vec<nalgebra::DVector<f64>> = (us.iter())
            .map(|&u| nalgebra::DVector::from_row_slice(q.row(first[u])))
            .collect();
        for (&u, f) in us.iter().zip(principal_blocks(&pts, k)) {
            assign[u] = f;
        }
    }
    Ok(Some(assign.into()))
}

/// The block (0..k) of each point: the points ordered by their projection on the first
/// principal component (the direction of largest variance about their mean) and cut into `k`
/// contiguous blocks of equal size (within one). Ties in the order keep the input order.
pub fn principal_blocks(pts: &[nalgebra::DVector<f64>], k: usize) -> Vec<usize> {
    let n = pts.len();
    let Some(d) = pts.first().map(|p| p.len()) else {
        return Vec::new();
    };
    let mean = pts.iter().fold(nalgebra::DVector::zeros(d), |a, p| a + p) / n as f64;
    let mut c = nalgebra::DMatrix::zeros(d, d);
    for p in pts {
        let e = p - &mean;
        c += &e * e.transpose();
    }
    let eig = nalgebra::SymmetricEigen::new(c);
    let v = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
    let proj: Vec<f64> = pts.iter().map(|p| (p - &mean).dot(&v)).collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| proj[a].total_cmp(&proj[b]));
    let mut out = vec![0; n];
    for (rank, &j) in order.iter().enumerate() {
        out[j] = rank * k.max(1) / n;
    }
    out
}

/// The sum and number of the distances of the left-out poses (`run.evaluate[0]`) from the
/// training fixed points of their series (measurement `name` of the run) at parameters `x`.
fn held_out_distances(run: &Run, x: &[f64], name: &str) -> Result<(f64, usize), RunError> {
    let p = &run.problem;
    let k = (p.instances.iter())
        .position(|i| i.name == name)
        .ok_or_else(|| RunError::Other(format!("measurement `{name}` not in the run")))?;
    let pts = p.points_of(k, x);
    let prep = p.model.prepare(&x[..p.n_kin()]);
    let ext = p.extensions.as_ref().filter(|e| !e.list.is_empty());
    let Some(set) = run.evaluate.first() else {
        return Ok((0.0, 0));
    };
    let (mut sum, mut n) = (0.0, 0);
    for (i, (series, rows)) in set.series.iter().enumerate() {
        let train: Vec<usize> = (p.instances[k].measurement.groups().into_iter())
            .filter(|g| &g.name == series)
            .flat_map(|g| g.rows)
            .collect();
        if train.is_empty() {
            continue;
        }
        let mean = (train.iter())
            .map(|&r| nalgebra::Vector3::from(pts[r]))
            .sum::<nalgebra::Vector3<f64>>()
            / train.len() as f64;
        let rows = match ext {
            Some(e) => e
                .correct_rows(&p.model, x, &set.name, series, rows, set.payload_of(i))
                .map_err(|e| RunError::Other(e.to_string()))?,
            None => rows.clone(),
        };
        for q in &rows {
            sum += (prep.pose(q).position - mean).norm();
            n += 1;
        }
    }
    Ok((sum, n))
}

/// Cross-validate each candidate (in parallel), in order.
fn score_all(
    base: &Config,
    sel: &SelectionConfig,
    plan: &FoldPlan,
    candidates: Vec<Candidate>,
) -> Vec<Scored> {
    use rayon::prelude::*;
    candidates
        .into_par_iter()
        .map(|c| {
            let t = std::time::Instant::now();
            let cfg = c.apply(base, sel);
            let (held_out, fits, unit, note) = match cross_validate(cfg, plan) {
                Ok((e, fits, unit)) => (e, fits, Some(unit), None),
                Err(e) => (
                    f64::NAN,
                    0,
                    None,
                    Some(crate::input::bound_message(&e.to_string())),
                ),
            };
            let row = CandidateRow {
                candidate: c.label(base),
                held_out,
                seconds: t.elapsed().as_secs_f64(),
                fits,
                chosen: false,
                note,
            };
            Scored {
                candidate: c,
                row,
                unit,
            }
        })
        .collect()
}

/// The winner among `scored`: the smallest held-out error, or the simplest candidate within
/// `tie` (relative) of it. `None` when none was scored.
fn winner(scored: &[Scored], tie: f64) -> Option<usize> {
    let best = (scored.iter())
        .map(|s| s.row.held_out)
        .filter(|e| e.is_finite())
        .reduce(f64::min)?;
    (0..scored.len())
        .filter(|&i| scored[i].row.held_out <= best * (1.0 + tie))
        .min_by_key(|&i| scored[i].candidate.complexity())
}

/// Whether the data determines some compliance of an elastostatic candidate (a joint with a
/// gravity torque: link masses or payloads known), checked on the prepared run.
fn supports_elastostatic(cfg: &Config) -> bool {
    match calibrate::prepare_config(cfg.clone(), Some(Path::new("/nonexistent-auto"))) {
        Ok(run) => (run.ident.free.iter())
            .any(|&i| run.problem.params.params[i].name.ends_with(".compliance")),
        Err(_) => false,
    }
}

/// Whether the fit of `cfg` on all its data finds weak parameters (a failed fit: true, so the
/// policies are scored and the failure shows in the table).
fn has_weak(cfg: &Config) -> bool {
    let fit = calibrate::prepare_config(cfg.clone(), Some(Path::new("/nonexistent-auto")))
        .and_then(|run| calibrate::solve(&run, |_| {}));
    fit.map_or(true, |out| !out.weak.is_empty())
}

/// Whether a harmonics candidate has [`HARMONICS_DATA_RATIO`] residuals per estimated
/// parameter.
fn supports_harmonics(cfg: &Config) -> bool {
    match calibrate::prepare_config(cfg.clone(), Some(Path::new("/nonexistent-auto"))) {
        Ok(run) => {
            run.problem.n_residuals as f64 >= HARMONICS_DATA_RATIO * run.ident.free.len() as f64
        }
        Err(_) => false,
    }
}

/// The candidates of stage 4 (extensions) on `incumbent`, those the data supports.
fn extension_candidates(
    base: &Config,
    sel: &SelectionConfig,
    incumbent: &Candidate,
    kind: Extension,
) -> Option<Candidate> {
    let allowed =
        |name: &str| (sel.extensions.as_ref()).is_none_or(|l| l.iter().any(|e| e == name));
    let name = match kind {
        Extension::Elastostatic => "elastostatic",
        Extension::LostMotion => "lost_motion",
        Extension::Harmonics => "joint-harmonics",
    };
    if !allowed(name) {
        return None;
    }
    let mut c = incumbent.clone();
    c.extensions.retain(|e| *e == Extension::Harmonics);
    if kind == Extension::Harmonics {
        c.extensions.push(kind);
    } else {
        c.extensions.insert(0, kind);
    }
    let cfg = c.apply(base, sel);
    let ok = match kind {
        Extension::Harmonics => supports_harmonics(&cfg),
        _ => supports_elastostatic(&cfg),
    };
    ok.then_some(c)
}

/// The outcome of [`select`]: the winner's config and the record.
pub struct Selected {
    /// The config of the winner (`model:` set; with its policy, prior and extension blocks).
    pub config: Config,
    /// The candidates table and the choice.
    pub selection: Selection,
    /// Warnings (the fallback).
    pub warnings: Vec<String>,
    /// The candidates tried, in the order of `selection.candidates`.
    pub candidates: Vec<Candidate>,
}

/// The default priors of a config, as the report states them.
fn priors_text(cfg: &Config) -> String {
    let id = cfg.raw.identifiability.as_ref();
    let on = match id.and_then(|i| i.priors.as_deref()) {
        Some("tolerance") => true,
        Some(_) => false,
        None => cfg.raw.model.as_deref() == Some("full"),
    };
    let mut text = if on {
        let scale = match id.and_then(|i| i.prior_scale.clone()) {
            None => "1".to_string(),
            Some(PriorScale::Value(v)) => v.to_string(),
            Some(PriorScale::Word(w)) => w,
        };
        format!(
            "at the nominal, sigma {scale} x ({} mm per joint-origin translation, {} deg per rotation and zero offset)",
            calibrate::PRIOR_LENGTH * 1e3,
            calibrate::PRIOR_ANGLE.to_degrees()
        )
    } else {
        "none (the dh model's eq. 17 unchanged)".to_string()
    };
    // the priors of parameter rules (an extension candidate's physical range, the config's own)
    let rules: Vec<String> = (cfg.raw.parameters.iter())
        .filter_map(|r| {
            let p = r.prior.as_ref()?;
            let mean = p.mean.map_or("the nominal".to_string(), |m| format!("{m}"));
            Some(format!("`{}` at {mean}, sigma {:.3e}", r.pattern, p.sigma))
        })
        .collect();
    if !rules.is_empty() {
        text.push_str(&format!("; {} (the config's units)", rules.join("; ")));
    }
    text
}

/// Above this many data rows in the probe-point CSV files of a run, the candidates are scored
/// on an evenly spaced subsample of about this many rows ([`subsample`]).
pub const LARGE_ROWS: usize = 10_000;
/// Fewest rows a series keeps in the subsample.
pub const MIN_SERIES_ROWS: usize = 8;
/// Most series of one probe-point file the subsample keeps (every s-th series beyond it, where
/// no `distance` block names series): each series adds its own fixed point to every refit, so
/// the candidates' cost is bounded only when the series are too.
pub const LARGE_SERIES: usize = 100;

/// The CSV files of the probe-point blocks of `cfg`: (block, `None` for `file:` or the index
/// in `series:`, resolved path).
fn probe_csv_files(cfg: &Config) -> Vec<(usize, Option<usize>, std::path::PathBuf)> {
    let mut out = Vec::new();
    let csv = |v: Option<&serde_yaml::Value>| {
        v.and_then(|v| v.as_str())
            .filter(|f| f.to_ascii_lowercase().ends_with(".csv"))
            .map(|f| cfg.resolve(Path::new(f)))
    };
    for (i, b) in cfg.raw.measurements.iter().enumerate() {
        if !crossval::is_probe(b) {
            continue;
        }
        if let Some(p) = csv(b.get("file")) {
            out.push((i, None, p));
        }
        for (k, s) in (b.get("series").and_then(|v| v.as_sequence()))
            .into_iter()
            .flatten()
            .enumerate()
        {
            if let Some(p) = csv(s.get("file")) {
                out.push((i, Some(k), p));
            }
        }
    }
    out
}

/// The `file:` CSV of each tracker, pose and camera block of `cfg` (row-foldable blocks,
/// [`crossval::is_row_foldable`]): `(block, path)`.
fn row_csv_files(cfg: &Config) -> Vec<(usize, std::path::PathBuf)> {
    (cfg.raw.measurements.iter().enumerate())
        .filter(|(_, b)| crossval::is_row_foldable(b))
        .filter_map(|(i, b)| {
            let f = b.get("file")?.as_str()?;
            f.to_ascii_lowercase()
                .ends_with(".csv")
                .then(|| (i, cfg.resolve(Path::new(f))))
        })
        .collect()
}

/// The pose unit of each line of a tracker / pose / camera CSV body (`header` its header):
/// the lines of one `pose` label (else one `image` label) together; without either, each
/// line its own pose, unless a `target` column says that several lines may be one pose
/// (then `None`: the file is not thinned). Comment lines belong to no unit (`usize::MAX`).
fn row_units(header: &str, body: &[&str]) -> Option<Vec<usize>> {
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let key = ["pose", "image"]
        .iter()
        .find_map(|k| cols.iter().position(|c| c == k));
    if key.is_none() && cols.contains(&"target") {
        return None;
    }
    let mut ids: std::collections::HashMap<&str, usize> = Default::default();
    let mut next = 0;
    let units = body
        .iter()
        .map(|l| {
            if l.trim_start().starts_with('#') {
                return usize::MAX;
            }
            let label = match key {
                Some(c) => l.split(',').nth(c).unwrap_or("").trim(),
                None => l,
            };
            *ids.entry(label).or_insert_with(|| {
                next += 1;
                next - 1
            })
        })
        .collect();
    Some(units)
}

/// The `series` field (column `col`) of a CSV line; "" without the column.
fn series_label(line: &str, col: Option<usize>) -> &str {
    col.and_then(|c| line.split(',').nth(c)).unwrap_or("")
}

/// Write a subsample file `name` into `dir`: its path, as a config's `file:` reads it.
fn write_subsample(dir: &Path, name: &str, text: String) -> Result<String, RunError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| {
        RunError::Other(format!(
            "model: auto: cannot write `{}`: {e}",
            path.display()
        ))
    })?;
    Ok(path.display().to_string())
}

/// For a run with more than [`LARGE_ROWS`] rows in its CSV files: a copy of `cfg` reading
/// evenly spaced rows of each probe-point file (every `s`-th row of each series, `s` chosen for
/// about [`LARGE_ROWS`] rows in all, at least [`MIN_SERIES_ROWS`] per series; of a `file:` with
/// more than [`LARGE_SERIES`] series, every `t`-th series, unless a block names series) and
/// every `s`-th pose of each tracker, pose and camera file (the rows of one `pose` or `image`
/// label together, at least `4 K` poses kept), written to `dir`, the stride `s`
/// and the series stride `t`. `None` for smaller runs (or runs whose large data is in no CSV).
pub fn subsample(cfg: &Config, dir: &Path) -> Result<Option<(Config, usize, usize)>, RunError> {
    let files = probe_csv_files(cfg);
    let row_files = row_csv_files(cfg);
    // unreadable data: no subsample (the run's own loading says what is wrong)
    let read = |p: &Path| std::fs::read_to_string(p).ok();
    let Some(texts) = files.iter().map(|f| read(&f.2)).collect::<Option<Vec<_>>>() else {
        return Ok(None);
    };
    let Some(row_texts) = row_files
        .iter()
        .map(|f| read(&f.1))
        .collect::<Option<Vec<_>>>()
    else {
        return Ok(None);
    };
    let rows: usize = (texts.iter().chain(&row_texts))
        .map(|t| t.lines().count().saturating_sub(1))
        .sum();
    if rows <= LARGE_ROWS {
        return Ok(None);
    }
    // series may be thinned only where no block names them (a `distance` between series)
    let named = (cfg.raw.measurements.iter()).any(|b| b.contains_key("between"));
    let mut parsed = Vec::new();
    let mut kept_rows = 0;
    let mut series_every = 1;
    for ((_, k, _), text) in files.iter().zip(&texts) {
        let mut lines = text.lines();
        let header = lines.next().unwrap_or_default();
        let col = header.split(',').position(|c| c.trim() == "series");
        let body: Vec<&str> = lines.filter(|l| !l.trim().is_empty()).collect();
        let label = |l| series_label(l, col);
        let mut size: std::collections::HashMap<&str, (usize, usize)> = Default::default();
        for l in &body {
            let n = size.len();
            size.entry(label(l)).or_insert((n, 0)).1 += 1;
        }
        let every = match k {
            None if !named => size.len().div_ceil(LARGE_SERIES).max(1),
            _ => 1,
        };
        series_every = series_every.max(every);
        kept_rows += (size.values())
            .filter(|(i, _)| i % every == 0)
            .map(|(_, n)| n)
            .sum::<usize>();
        parsed.push((header, body, size, every, col));
    }
    // tracker / pose / camera files: whole poses (images) kept, every s-th
    let mut row_parsed = Vec::new();
    for text in &row_texts {
        let mut lines = text.lines();
        let header = lines.next().unwrap_or_default();
        let body: Vec<&str> = lines.filter(|l| !l.trim().is_empty()).collect();
        let units = row_units(header, &body);
        kept_rows += body.len();
        row_parsed.push((header, body, units));
    }
    let stride = kept_rows.div_ceil(LARGE_ROWS).max(1);
    let mut out = cfg.clone();
    for (n, ((i, _), (header, body, units))) in row_files.iter().zip(&row_parsed).enumerate() {
        let Some(units) = units else { continue };
        let n_units = units
            .iter()
            .filter(|&&u| u != usize::MAX)
            .max()
            .map_or(0, |u| u + 1);
        // at least 2 poses for each of the folds
        let every = stride.min((n_units / (4 * MAX_FOLDS)).max(1));
        if every == 1 {
            continue;
        }
        let mut s = format!("{header}\n");
        for (l, &u) in body.iter().zip(units) {
            if u == usize::MAX || u % every == 0 {
                s.push_str(l);
                s.push('\n');
            }
        }
        let path = write_subsample(dir, &format!("subsample-rows-{n}.csv"), s)?;
        out.raw.measurements[*i].insert("file".into(), path.into());
    }
    for (n, ((i, k, _), (header, body, size, every_series, col))) in
        files.iter().zip(&parsed).enumerate()
    {
        let label = |l| series_label(l, *col);
        let mut seen = std::collections::HashMap::new();
        let mut s = format!("{header}\n");
        for l in body {
            let key = label(l);
            let (index, len) = size[key];
            if index % every_series != 0 {
                continue;
            }
            let every = stride.min((len / MIN_SERIES_ROWS).max(1));
            let c = seen.entry(key).or_insert(0usize);
            if *c % every == 0 {
                s.push_str(l);
                s.push('\n');
            }
            *c += 1;
        }
        let value: serde_yaml::Value =
            write_subsample(dir, &format!("subsample-{n}.csv"), s)?.into();
        let block = &mut out.raw.measurements[*i];
        match k {
            None => {
                block.insert("file".into(), value);
            }
            Some(k) => {
                if let Some(m) = (block.get_mut("series").and_then(|v| v.as_sequence_mut()))
                    .and_then(|l| l.get_mut(*k))
                    .and_then(|s| s.as_mapping_mut())
                {
                    m.insert("file".into(), value);
                }
            }
        }
    }
    Ok(Some((out, stride, series_every)))
}

/// Choose the model of an `auto` config (see the module documentation).
pub fn select(base: &Config) -> Result<Selected, RunError> {
    let dir = tempfile::tempdir()
        .map_err(|e| RunError::Other(format!("model: auto: no temporary directory: {e}")))?;
    let Some((small, stride, series)) = subsample(base, dir.path())? else {
        return select_on(base, base);
    };
    let mut s = select_on(base, &small)?;
    s.selection.subsample = Some(match series {
        1 => format!("1 in {stride} rows or poses of each series"),
        _ => format!("1 in {stride} rows of 1 in {series} series"),
    });
    Ok(s)
}

/// The `selection` keys checked (each named in its error): the tie tolerance and the folds.
fn check_keys(base: &Config, sel: &SelectionConfig) -> Result<(f64, usize), RunError> {
    let tie = sel.tie.unwrap_or(TIE);
    let k = sel.folds.unwrap_or(MAX_FOLDS);
    if !(tie.is_finite() && tie >= 0.0) {
        return Err(base
            .invalid(format!("selection.tie: must be a fraction >= 0, got {tie}"))
            .into());
    }
    if k < 2 {
        return Err(base
            .invalid(format!("selection.folds: must be at least 2, got {k}"))
            .into());
    }
    for (key, v) in [
        ("compliance_max", sel.compliance_max),
        ("lost_motion_max", sel.lost_motion_max),
        ("harmonics_max", sel.harmonics_max),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && v > 0.0)
        {
            return Err(base
                .invalid(format!(
                    "selection.{key}: must be a positive number, got {v}"
                ))
                .into());
        }
    }
    for e in sel.extensions.iter().flatten() {
        if !["elastostatic", "lost_motion", "joint-harmonics"].contains(&e.as_str()) {
            return Err(base
                .invalid(format!(
                    "selection.extensions: unknown `{}` (use elastostatic, lost_motion or joint-harmonics)",
                    crate::input::shorten(e)
                ))
                .into());
        }
    }
    Ok((tie, k))
}

/// [`select`] scoring the candidates on `data` (the config, or its [`subsample`]); the
/// winner's config is made from `base`.
fn select_on(base: &Config, data: &Config) -> Result<Selected, RunError> {
    let full = base;
    let base = data;
    let sel = base.raw.selection.clone().unwrap_or_default();
    let (tie, k) = check_keys(base, &sel)?;
    let dh_input = base.raw.robot.dh.is_some();
    let default = if dh_input { Model::Dh } else { Model::Full };
    check_extension_inputs(base, &sel)?;
    let Some(split) = grouping_for(base, k)? else {
        return no_grouping(full, base, default, sel.folds);
    };
    let plan = FoldPlan::new(base, split)?;
    // lost motion on an elastostatic winner (not scored yet), and the winner after it
    let with_lost_motion = |all: &mut Vec<Scored>, inc: Candidate| -> Candidate {
        if inc.extensions != [Extension::Elastostatic] {
            return inc;
        }
        let Some(c) = extension_candidates(base, &sel, &inc, Extension::LostMotion)
            .filter(|c| !all.iter().any(|s| s.candidate == *c))
        else {
            return inc;
        };
        all.extend(score_all(base, &sel, &plan, vec![c]));
        winner(all, tie).map_or(inc, |i| all[i].candidate.clone())
    };
    let mut all: Vec<Scored> = Vec::new();
    // stage 1: the error models at the defaults
    let start = |m| Candidate {
        model: m,
        weak: None,
        prior: None,
        extensions: Vec::new(),
    };
    all.extend(score_all(
        base,
        &sel,
        &plan,
        vec![start(Model::Dh), start(Model::Full)],
    ));
    let Some(mut inc) = winner(&all, tie).map(|i| all[i].candidate.clone()) else {
        let why = (all.iter().find_map(|s| s.row.note.clone())).unwrap_or_default();
        let reason = format!("no candidate could be cross-validated ({why})");
        return Ok(fallback(full, default, &reason));
    };
    // stage 2: the weak policy (only where the winner's fit has weak parameters: without any,
    // the three policies are the same fit)
    let id = base.raw.identifiability.as_ref();
    if id.and_then(|i| i.weak.as_ref()).is_none() && has_weak(&inc.apply(base, &sel)) {
        let c: Vec<Candidate> = (POLICIES[1..].iter())
            .map(|w| Candidate {
                weak: Some(w),
                ..inc.clone()
            })
            .collect();
        all.extend(score_all(base, &sel, &plan, c));
        inc = winner(&all, tie).map_or(inc, |i| all[i].candidate.clone());
    }
    // stage 3: the prior strength
    let searched_prior = inc.has_priors(base) && id.and_then(|i| i.prior_scale.as_ref()).is_none();
    if searched_prior {
        let c: Vec<Candidate> = (PRIOR_FACTORS.iter())
            .map(|&f| Candidate {
                prior: Some(f),
                ..inc.clone()
            })
            .collect();
        all.extend(score_all(base, &sel, &plan, c));
        inc = winner(&all, tie).map_or(inc, |i| all[i].candidate.clone());
    }
    // stage 4: the extensions the data supports
    if !has_extension(base) {
        let c: Vec<Candidate> = [Extension::Elastostatic, Extension::Harmonics]
            .into_iter()
            .filter_map(|e| extension_candidates(base, &sel, &inc, e))
            .collect();
        all.extend(score_all(base, &sel, &plan, c));
        inc = winner(&all, tie).map_or(inc, |i| all[i].candidate.clone());
        inc = with_lost_motion(&mut all, inc);
    }
    // stage 5: the prior strength again where an extension won (stage 3 chose it on the
    // rigid model; with a compliance fitted the geometry may need a tighter or looser prior),
    // then lost motion on that prior if elastostatic won without it
    if !inc.extensions.is_empty() && searched_prior {
        let c: Vec<Candidate> = (std::iter::once(None).chain(PRIOR_FACTORS.map(Some)))
            .map(|prior| Candidate {
                prior,
                ..inc.clone()
            })
            .filter(|c| !all.iter().any(|s| s.candidate == *c))
            .collect();
        all.extend(score_all(base, &sel, &plan, c));
        inc = winner(&all, tie).map_or(inc, |i| all[i].candidate.clone());
        with_lost_motion(&mut all, inc);
    }
    let Some(w) = winner(&all, tie) else {
        return Ok(fallback(
            full,
            default,
            "no candidate could be cross-validated",
        ));
    };
    all[w].row.chosen = true;
    let chosen = all[w].candidate.clone();
    let config = chosen.apply(full, &sel);
    let label = chosen.label(base);
    Ok(Selected {
        selection: Selection {
            by: split.to_string(),
            subsample: None,
            tie,
            unit: (all.iter().find_map(|s| s.unit)).unwrap_or("m").into(),
            priors: priors_text(&config),
            candidates: all.iter().map(|s| s.row.clone()).collect(),
            chosen: label.clone(),
            fallback: None,
        },
        config,
        warnings: one_placement_warning(&split, &chosen, &label)
            .into_iter()
            .collect(),
        candidates: all.into_iter().map(|s| s.candidate).collect(),
    })
}

/// The warning of a choice with an extension made on the pose folds of one probe-point
/// placement ([`Grouping::ProbePoses`]): those folds measure configurations like the training
/// ones, not another placement of the fixed points, where an extension fitted to one placement
/// can extrapolate worse than the rigid model. On the MUKCa Pandas (`tests/auto.rs`) the
/// elastostatic winners of one placement were 0.50x to 1.23x the rigid fit on the other
/// placements (front_right worst), and joint harmonics fitted to one placement 1.25x to 2.2x
/// (docs/model-selection.md); trained on the other placements of the arm (folds that leave a
/// placement out) the extension winners were 0.54x to 1.03x, and within 5 % of the best
/// candidate in hindsight on every panda_2 case.
fn one_placement_warning(split: &Grouping, chosen: &Candidate, label: &str) -> Option<String> {
    if !matches!(split, Grouping::ProbePoses { .. }) || chosen.extensions.is_empty() {
        return None;
    }
    Some(format!(
        "model: auto chose `{label}` on pose folds of one probe-point measurement: they \
         measure configurations like the recorded ones, not another placement of the fixed \
         points, where a model extension fitted to one placement can do worse than the rigid \
         model (on the MUKCa Pandas, held out on the other placements: compliance and lost \
         motion 0.50x to 1.23x the rigid fit, joint harmonics 1.25x to 2.2x); to choose for the \
         whole workspace, record two or more placements (each its own probe-point measurement: \
         the folds then leave a placement out), or state `model:` and the extensions yourself"
    ))
}

/// Without a grouping ([`grouping_for`]): a `selection.folds` that asks for more folds than one
/// probe-point measurement has pairs of poses is refused naming it; otherwise the stated
/// default ([`fallback`]) with the reason.
fn no_grouping(
    full: &Config,
    base: &Config,
    default: Model,
    folds: Option<usize>,
) -> Result<Selected, RunError> {
    let k = folds.unwrap_or(MAX_FOLDS);
    let probes = probe_blocks(base);
    if let [i] = probes[..] {
        let poses = calibrate::fold_unit_count(base, i, FoldBy::Pose)?.unwrap_or(0);
        if poses >= 4 && folds.is_some() {
            return Err(base
                .invalid(format!(
                    "selection.folds: {k} folds of at least 2 poses need {} poses; the \
                     probe-point measurement has {poses}: give at most {}",
                    2 * k,
                    poses / 2
                ))
                .into());
        }
        if poses >= 2 {
            let reason = format!(
                "the probe-point measurement has {poses} poses, fewer than 2 for each of {k} \
                 folds (`selection.folds` sets fewer)"
            );
            return Ok(fallback(full, default, &reason));
        }
    }
    Ok(fallback(
        full,
        default,
        "fewer than 2 groups of data to leave out (placements, series or poses), so no \
         candidate can be cross-validated",
    ))
}

/// The inputs the selection gives its `elastostatic` candidates (`selection.link_masses`,
/// `payload`, `series_payload`), checked before anything is scored: a candidate that cannot be
/// built from them is a config error naming the `selection` key, not a candidate silently
/// left out. Without any of them nothing is checked (a robot without masses or payloads has no
/// `elastostatic` candidate).
fn check_extension_inputs(base: &Config, sel: &SelectionConfig) -> Result<(), RunError> {
    if let Some(p) = sel.payload
        && !(p.is_finite() && p >= 0.0)
    {
        return Err(base
            .invalid(format!(
                "selection.payload: must be a mass >= 0 kg, got {p}"
            ))
            .into());
    }
    if sel.link_masses.is_none() && sel.payload.is_none() && sel.series_payload.is_none() {
        return Ok(());
    }
    let c = Candidate {
        model: Model::Full,
        weak: None,
        prior: None,
        extensions: vec![Extension::Elastostatic],
    };
    let cfg = c.apply(base, sel);
    // the block the candidate adds is the last one: its errors are the `selection` keys' (an
    // error elsewhere is the config's own, reported by the run as it is)
    let n = base.raw.measurements.len();
    match calibrate::prepare_config(cfg, Some(Path::new("/nonexistent-auto"))) {
        Err(RunError::Config(ConfigError::Block {
            fault:
                BlockFault {
                    block,
                    key,
                    message,
                    ..
                },
            ..
        })) if block == n => {
            let key = key.map_or_else(String::new, |k| format!(".{k}"));
            Err(base
                .invalid(format!(
                    "selection{key}: {message} (in the `elastostatic` candidate made from `selection`)"
                ))
                .into())
        }
        _ => Ok(()),
    }
}

/// The stated default without cross-validation: the config as written with the input's
/// default model (`dh` for a DH table, `full` otherwise), and a warning.
fn fallback(base: &Config, default: Model, reason: &str) -> Selected {
    let c = Candidate {
        model: default,
        weak: None,
        prior: None,
        extensions: Vec::new(),
    };
    let mut config = base.clone();
    // `model:` stays as written: the run is exactly the one of the config without `auto` (the
    // tolerance priors only where that run has them: `full`, or `priors: tolerance`)
    config.raw.model = None;
    let mut named = base.clone();
    named.raw.model = Some(
        match default {
            Model::Dh => "dh",
            Model::Full => "full",
        }
        .into(),
    );
    let priors = priors_text(&named);
    let label = c.label_priors(base, !priors.starts_with("none"));
    let why = format!("model: auto: {reason}; used the default `{label}`");
    Selected {
        selection: Selection {
            by: "none".into(),
            subsample: None,
            tie: TIE,
            unit: "m".into(),
            candidates: Vec::new(),
            chosen: label,
            fallback: Some(why.clone()),
            priors,
        },
        config,
        warnings: vec![why],
        candidates: Vec::new(),
    }
}

/// Prepare a run of `cfg` ([`calibrate::prepare_config`]), choosing its model first when the
/// config asks for `auto` ([`Config::is_auto`]); the run then carries the [`Selection`] and the
/// published outputs are the fit of the winner on all the data.
pub fn prepare(cfg: Config, out_override: Option<&Path>) -> Result<Run, RunError> {
    if !cfg.is_auto() {
        return calibrate::prepare_config(cfg, out_override);
    }
    let s = match select(&cfg) {
        Ok(s) => s,
        Err(e) => {
            // a config or data error: as the run without `auto` reports it
            calibrate::prepare_config(cfg, out_override)?;
            return Err(e);
        }
    };
    let mut run = calibrate::prepare_config(s.config, out_override)?;
    run.warnings.extend(s.warnings);
    run.selection = Some(s.selection);
    Ok(run)
}
