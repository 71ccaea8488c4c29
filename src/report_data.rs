//! The content of a calibration report ([`Report`], written as `report.json`) and the tool
//! points it is computed from ([`group_points`]): below the writers ([`crate::report`]) and the
//! page ([`crate::report_html`]), which both render it.
//!
//! Cost is linear in the rows: the tool points of every row are computed once per parameter
//! vector ([`group_points`]) and shared by the statistics, the plots and `result.mcap`; pair
//! statistics come from moments (exact) and bounded deterministic pair samples (plots).

use crate::calibrate::status_label;
use crate::format::human;
use crate::model::export_value;
use crate::run::{Outcome, Run, ToolStart};
use kincal_plugin_sdk::ResidualGroup;
use serde::Serialize;

/// One parameter row of the report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ParamRow {
    /// Name.
    pub name: String,
    /// Unit (SI).
    pub unit: String,
    /// Nominal value: the robot model file's (0 for a TCP the file does not give, a plugin's
    /// declared nominal for its own parameters).
    pub nominal: f64,
    /// The value the solve started from: the nominal, unless the run started it elsewhere (TCP
    /// by pivot calibration or given in the config, a plugin's closed-form start, a rule's
    /// `value`).
    pub start: f64,
    /// Estimate.
    pub estimate: f64,
    /// Standard deviation (null where not estimated).
    pub std: Option<f64>,
    /// `estimated`, `fixed`, `unidentifiable`, `weak`, `bounded-active`.
    pub status: String,
    /// Why (for fixed, unidentifiable and weak).
    pub reason: String,
    /// Prior `[mean, sigma]` (SI) when the final fit used one on this parameter.
    pub prior: Option<[f64; 2]>,
    /// How much of the parameter the data determined rather than the prior:
    /// `1 - (posterior std / prior sigma)^2` (1 = all data, 0 = all prior).
    pub data_share: Option<f64>,
}

/// Residual statistics of one series (point distances from the series mean, m).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SeriesStats {
    /// Measurement name.
    pub measurement: String,
    /// Series label.
    pub series: String,
    /// Poses.
    pub poses: usize,
    /// RMS distance from the series mean before (m).
    pub rms_before: f64,
    /// RMS distance from the series mean after (m).
    pub rms_after: f64,
    /// Largest distance from the series mean after (m).
    pub max_after: f64,
    /// Mean point of the series after (m, base frame).
    pub mean_after: [f64; 3],
}

/// Scalar residual groups (e.g. distances).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ScalarStats {
    /// Measurement name.
    pub measurement: String,
    /// Group label.
    pub group: String,
    /// Residual before (in the measurement's own unit and weight).
    pub before: Vec<f64>,
    /// Residual after.
    pub after: Vec<f64>,
}

/// The machine-readable report (SI units).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// kincal version.
    pub kincal_version: String,
    /// Id of the run that wrote this set (UTC time, pid, random); the same in every file of
    /// the set. Empty until the set is written.
    pub run_id: String,
    /// Config file.
    pub config: String,
    /// Error model.
    pub model: String,
    /// Solver method used (`trust-region` whenever a parameter is bounded).
    pub solver: String,
    /// Criterion J at the start (m^2 for point criteria).
    pub initial_cost: f64,
    /// Criterion J at the estimate.
    pub final_cost: f64,
    /// Iterations.
    pub iterations: usize,
    /// Status of the solve.
    pub status: String,
    /// How the TCP start was found.
    pub tool_start: serde_json::Value,
    /// Estimated parameter count.
    pub estimated: usize,
    /// Parameters.
    pub parameters: Vec<ParamRow>,
    /// Per-series residual statistics.
    pub series: Vec<SeriesStats>,
    /// Scalar residual groups.
    pub scalars: Vec<ScalarStats>,
    /// The fit per measurement and unit: RMS and largest residual point before and after
    /// (m, or rad for orientation residuals; [`fit_stats`]).
    pub fit: Vec<MeasurementFit>,
    /// The fit per report group (a series, a target, `position` / `orientation`...): `n`,
    /// `rms`, `max`, `unit`, and the same before the solve.
    pub groups: Vec<GroupFit>,
    /// Most correlated estimated pairs.
    pub correlations: Vec<(String, String, f64)>,
    /// Condition number of the column-scaled Jacobian at the estimate.
    pub condition_number: f64,
    /// Gauge notes and warnings.
    pub notes: Vec<String>,
    /// Warnings: data beyond limits, weak parameters, diagnostics (fit vs noise, large
    /// corrections, likely outliers, strong correlations). Each says why and what to do.
    pub warnings: Vec<String>,
    /// The warnings of [`Report::warnings`] that only the held-out evaluation found (an
    /// `evaluate:` set the model extensions could not be applied to, or that could not be
    /// predicted at all): the run's and the outcome's own are shown as they arise, these only
    /// once the report is built. Not in report.json (they are in `warnings` there).
    #[serde(skip)]
    pub held_out_warnings: Vec<String>,
    /// Why this result must not be used as a calibration (null when it may).
    pub refusal: Option<String>,
    /// The fit vs noise test failed by far (null when not): chi-square, dof, limit, the
    /// residual in units of the noise, the likely causes, and `accepted` (published with
    /// `--accept-poor-fit`).
    pub poor_fit: Option<crate::noise::PoorFit>,
    /// Parameters found weak (see `parameters[].reason`).
    pub weak: usize,
    /// Predicted accuracy (m): the expected RMS error of the calibrated tool point at the
    /// recorded poses from the estimate's covariance, after the best rigid alignment
    /// (`plan::predicted_accuracy`); null without probe-point data.
    pub predicted_rms: Option<f64>,
    /// Each measurement's noise `{measurement, noise, source}` (m; `given` or `estimated`)
    /// when the config gives `noise:` to some measurement and the run is weighted by them;
    /// empty otherwise (one noise for all, estimated from the fit).
    pub noise: Vec<crate::noise::MeasurementNoise>,
    /// `identifiability.prior_scale: auto`: the scale of the tolerance prior the evidence of
    /// the data chose (null otherwise).
    pub prior_scale: Option<f64>,
    /// Iteration history (J per iteration; the weighted criterion with a robust loss).
    pub history: Vec<serde_json::Value>,
    /// Every data row: measurement, row index, series and provenance (file:line or dwell);
    /// empty when the run has more than [`ROWS_INLINE`] point rows (see `rows_total`).
    pub rows: Vec<RowInfo>,
    /// Number of point rows of the run (listed in `rows` up to [`ROWS_INLINE`]).
    pub rows_total: usize,
    /// Held-out evaluation: per set, the metrics of the start (nominal) and calibrated models.
    pub evaluation: Vec<EvalRow>,
    /// Held-out sets of other measurement types (`evaluate:` entries with `type:`): predicted
    /// with the fitted robot and the fitted parameters of their measurement `of`.
    pub held_out: Vec<HeldOutRow>,
    /// Robust loss `{loss, scale}` (scale in m), null without one.
    pub robust: Option<serde_json::Value>,
    /// Residual points the robust loss down-weighted below 1/2, per data row where a point is
    /// one row: `{measurement, series, row, origin, point, distance, weight}` (distance in m).
    pub outliers: Vec<crate::outliers::Outlier>,
    /// Per measurement with a measuring frame (`tracker`, `pose`): `{measurement, xyz, rpy,
    /// std}`, the robot base in the measuring frame (m, rad; see `<name>_frame.yaml`); then
    /// the frames exported as URDF links (a camera's optical frame): `{measurement, xyz, rpy,
    /// std, link, parent}`, the link in its parent link.
    pub frames: Vec<crate::frames::FrameEstimate>,
    /// Per measurement with repeated shots: the fit RMS per point against the shots' scatter
    /// (`{measurement, fit_rms, scatter, shot_scatter, ratio, points, shots, message}`, m).
    pub repeats: Vec<crate::diagnose::RepeatFit>,
    /// Per camera measurement: the reprojection RMS and largest corner residual overall and
    /// per image, and the worst corners (px; [`crate::report_camera::CameraFit`]).
    pub cameras: Vec<crate::report_camera::CameraFit>,
    /// The `model: auto` selection (candidates, held-out error in m, cost, the choice);
    /// absent when the config names its model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_selection: Option<crate::choice::Selection>,
}

/// One data row in the report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RowInfo {
    /// Measurement name.
    pub measurement: String,
    /// Row index within the measurement.
    pub row: usize,
    /// Series label.
    pub series: String,
    /// Where it came from.
    pub origin: String,
}

/// One held-out evaluation set in the report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvalRow {
    /// Set name.
    pub name: String,
    /// Poses in the set.
    pub poses: usize,
    /// Metrics with the plain nominal model: the robot file with its TCP, or, where the file
    /// has none, with the run's TCP start (pivot or given; never the flange).
    pub nominal: crate::calibrate::EvalMetrics,
    /// Metrics with the start of the solve (nominal model with the TCP start, e.g. by pivot).
    pub start: crate::calibrate::EvalMetrics,
    /// Metrics with the calibrated parameters.
    pub calibrated: crate::calibrate::EvalMetrics,
}

pub(crate) fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

pub(crate) fn mean(pts: &[[f64; 3]]) -> [f64; 3] {
    let mut m = [0.0; 3];
    for p in pts {
        for c in 0..3 {
            m[c] += p[c] / pts.len() as f64;
        }
    }
    m
}

/// Most rows listed one by one in `report.json` (`rows`); above, only `rows_total`.
pub const ROWS_INLINE: usize = 10_000;

/// The tool points of one point group (stride 3) at the start and at the estimate.
#[derive(Debug, Clone)]
pub struct GroupPoints {
    /// Measurement index.
    pub k: usize,
    /// The group (residual range in the stacked vector).
    pub group: ResidualGroup,
    /// Tool points with the start parameters, one per valid row of the group (m).
    pub before: Vec<[f64; 3]>,
    /// Tool points at the estimate (m).
    pub after: Vec<[f64; 3]>,
}

/// Whether report group `g` of measurement `k` is a fixed-point series (points that should
/// coincide, reported by their distance from their mean): a point group (stride 3) of a
/// measurement blind to where the base is (a probe-point series). The point groups of a
/// measurement in an external frame (tracker targets, pose components) are residuals in that
/// frame: the fit statistics and the scalar residual plots show them.
pub fn is_series(run: &Run, k: usize, g: &ResidualGroup) -> bool {
    g.stride == 3 && run.problem.instances[k].measurement.gauge().translation
}

/// The tool points of every point group, each measurement's rows evaluated once per parameter
/// vector (linear in the rows). Rows a plugin names that do not exist are left out.
pub fn group_points(run: &Run, out: &Outcome) -> Vec<GroupPoints> {
    let groups = run.problem.groups();
    let mut res = Vec::new();
    type Cached = (usize, Vec<[f64; 3]>, Vec<[f64; 3]>);
    let mut cache: Option<Cached> = None;
    for (k, g) in groups {
        if !is_series(run, k, &g) {
            continue;
        }
        if cache.as_ref().is_none_or(|c| c.0 != k) {
            cache = Some((
                k,
                run.problem.points_of(k, &out.x0),
                run.problem.points_of(k, &out.x),
            ));
        }
        let Some((_, b, a)) = cache.as_ref() else {
            continue;
        };
        let pick = |all: &[[f64; 3]]| -> Vec<[f64; 3]> {
            g.rows.iter().filter_map(|&r| all.get(r).copied()).collect()
        };
        let (before, after) = (pick(b), pick(a));
        res.push(GroupPoints {
            k,
            group: g,
            before,
            after,
        });
    }
    res
}

/// Consecutive point groups evaluated together (in parallel) by [`PointGroups::visit`]:
/// groups are taken until they hold this many rows, so the points alive at once are bounded
/// (48 bytes a row) whatever the size of the run.
pub const GROUP_BATCH_ROWS: usize = 1 << 18;

/// The point groups (stride 3) of a run, in the order of [`group_points`], before any point
/// is computed: their number and rows are known up front ([`PointGroups::visit`] computes the
/// points).
pub struct PointGroups {
    groups: Vec<(usize, ResidualGroup)>,
}

impl PointGroups {
    /// The point groups of `run`.
    pub fn new(run: &Run) -> PointGroups {
        PointGroups {
            groups: (run.problem.groups().into_iter())
                .filter(|(k, g)| is_series(run, *k, g))
                .collect(),
        }
    }

    /// Number of point groups.
    pub fn len(&self) -> usize {
        self.groups.len()
    }

    /// True without point groups.
    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    /// Point rows of all groups.
    pub fn rows_total(&self) -> usize {
        self.groups.iter().map(|(_, g)| g.rows.len()).sum()
    }

    /// The groups one at a time, with the same points bit for bit as [`group_points`], without
    /// holding the points of every row: each measurement's joint vectors (with the model
    /// extensions applied, once per parameter vector) are evaluated for the rows of a batch of
    /// consecutive groups ([`GROUP_BATCH_ROWS`]) in parallel; `visit` sees the groups of the
    /// batch in order, with their index among the point groups, and then they are dropped.
    pub fn visit(self, run: &Run, out: &Outcome, visit: impl FnMut(usize, GroupPoints)) {
        self.visit_in(run, out, GROUP_BATCH_ROWS, visit)
    }

    /// [`PointGroups::visit`] in batches of at least `batch_rows` rows (or the rest of a
    /// measurement), the same groups and points for any batch size.
    pub fn visit_in(
        self,
        run: &Run,
        out: &Outcome,
        batch_rows: usize,
        mut visit: impl FnMut(usize, GroupPoints),
    ) {
        use rayon::prelude::*;
        let pr = &run.problem;
        let nk = pr.n_kin();
        let (prep0, prep1) = (
            pr.model.prepare(&out.x0[..nk]),
            pr.model.prepare(&out.x[..nk]),
        );
        let points = |prep: &crate::kinematics::Prepared,
                      q: &crate::data::JointRows,
                      g: &ResidualGroup|
         -> Vec<[f64; 3]> {
            let one = |&r: &usize| (r < q.len()).then(|| prep.pose(&q[r]).position.into());
            if g.rows.len() > crate::problem::PARALLEL_ROWS {
                // rows are independent: the same points for any thread count
                g.rows.par_iter().filter_map(one).collect()
            } else {
                g.rows.iter().filter_map(one).collect()
            }
        };
        let mut index = 0;
        let mut groups = self.groups.into_iter().peekable();
        while let Some(first) = groups.next() {
            let k = first.0;
            // this measurement's joint vectors as the kinematics sees them (borrowed without
            // extensions)
            let (q0, q1) = (pr.effective_q(k, &out.x0), pr.effective_q(k, &out.x));
            let mut pending = Some(first);
            while let Some(first) = pending.take() {
                let mut rows = first.1.rows.len();
                let mut batch = vec![first];
                while rows < batch_rows
                    && let Some(g) = groups.next_if(|(kk, _)| *kk == k)
                {
                    rows += g.1.rows.len();
                    batch.push(g);
                }
                let done: Vec<GroupPoints> = batch
                    .into_par_iter()
                    .map(|(k, group)| GroupPoints {
                        before: points(&prep0, &q0, &group),
                        after: points(&prep1, &q1, &group),
                        k,
                        group,
                    })
                    .collect();
                for gp in done {
                    visit(index, gp);
                    index += 1;
                }
                pending = groups.next_if(|(kk, _)| *kk == k);
            }
        }
    }
}

/// What the report keeps of the point groups ([`summarize`]): a few numbers per series, the
/// rows only while there are at most [`ROWS_INLINE`].
#[derive(Debug, Clone, Default)]
pub struct PointSummary {
    /// Per-series statistics.
    pub series: Vec<SeriesStats>,
    /// Point rows of the run.
    pub rows_total: usize,
    /// Every point row, when there are at most [`ROWS_INLINE`] (else empty).
    pub rows: Vec<RowInfo>,
}

impl PointSummary {
    /// Add one point group (in order).
    pub(crate) fn add(&mut self, run: &Run, gp: &GroupPoints, inline: bool) {
        let inst = &run.problem.instances[gp.k];
        let ma = mean(&gp.after);
        self.series.push(SeriesStats {
            measurement: inst.name.clone(),
            series: gp.group.name.clone(),
            poses: gp.group.rows.len(),
            rms_before: rms_from_mean(&gp.before),
            rms_after: rms_from_mean(&gp.after),
            max_after: gp.after.iter().map(|p| dist(p, &ma)).fold(0.0, f64::max),
            mean_after: ma,
        });
        self.rows_total += gp.group.rows.len();
        if inline {
            for &r in &gp.group.rows {
                self.rows.push(RowInfo {
                    measurement: inst.name.clone(),
                    row: r,
                    series: gp.group.name.clone(),
                    origin: inst
                        .origin
                        .get(r)
                        .map(|o| o.to_string())
                        .unwrap_or_default(),
                });
            }
        }
    }
}

/// The [`PointSummary`] of a run, one pass over its point groups ([`PointGroups::visit`]).
pub fn summarize(run: &Run, out: &Outcome) -> PointSummary {
    let groups = PointGroups::new(run);
    let inline = groups.rows_total() <= ROWS_INLINE;
    let mut sum = PointSummary::default();
    groups.visit(run, out, |_, gp| sum.add(run, &gp, inline));
    sum
}

/// The [`PointSummary`] from tool points held at once ([`group_points`]).
pub fn summarize_points(run: &Run, points: &[GroupPoints]) -> PointSummary {
    let total: usize = points.iter().map(|gp| gp.group.rows.len()).sum();
    let mut sum = PointSummary::default();
    for gp in points {
        sum.add(run, gp, total <= ROWS_INLINE);
    }
    sum
}

/// RMS distance (m) of points from their mean.
fn rms_from_mean(pts: &[[f64; 3]]) -> f64 {
    if pts.is_empty() {
        return 0.0;
    }
    let m = mean(pts);
    (pts.iter().map(|p| dist(p, &m).powi(2)).sum::<f64>() / pts.len() as f64).sqrt()
}

/// RMS distance (m) over all `m (m - 1) / 2` pairs of points, exactly, in O(m):
/// `mean |x_a - x_b|^2 = 2 m / (m - 1) * mean |x - mean|^2`.
pub fn rms_pair_distance(pts: &[[f64; 3]]) -> f64 {
    let m = pts.len();
    if m < 2 {
        return 0.0;
    }
    let r = rms_from_mean(pts);
    (2.0 * m as f64 / (m as f64 - 1.0)).sqrt() * r
}

/// Most pairs of a series whose distances are computed for the plots; above, a deterministic
/// random sample of this many pairs.
pub const PAIR_SAMPLE: usize = 20_000;

/// Pairs sampled in all series together: above 20 series each gets a share of these (at
/// least 200), so the distance plot's pooled sample stays bounded (1000 series: 400 each).
pub const PAIR_SAMPLE_TOTAL: usize = 400_000;

/// The pair sample of each of `groups` series: [`PAIR_SAMPLE`], or a share of
/// [`PAIR_SAMPLE_TOTAL`] when there are more than 20 series.
pub fn pair_sample_per_group(groups: usize) -> usize {
    PAIR_SAMPLE.min((PAIR_SAMPLE_TOTAL / groups.max(1)).max(200))
}

/// Pair distances (mm) of a series, all pairs while there are at most `cap`, else `cap`
/// pairs drawn deterministically (seeded by `seed`); the flag says whether it is a sample.
/// The same pair indices serve `before` and `after`.
pub fn pair_distances_mm(
    before: &[[f64; 3]],
    after: &[[f64; 3]],
    cap: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>, bool) {
    let m = before.len().min(after.len());
    let total = m * m.saturating_sub(1) / 2;
    let (mut b, mut a) = (Vec::new(), Vec::new());
    if total <= cap {
        for i in 0..m {
            for j in i + 1..m {
                b.push(dist(&before[i], &before[j]) * 1e3);
                a.push(dist(&after[i], &after[j]) * 1e3);
            }
        }
        return (b, a, false);
    }
    let mut rng = crate::rng::Rng::new(seed);
    for _ in 0..cap {
        let i = (rng.next_u64() % m as u64) as usize;
        let mut j = (rng.next_u64() % (m as u64 - 1)) as usize;
        if j >= i {
            j += 1;
        }
        b.push(dist(&before[i], &before[j]) * 1e3);
        a.push(dist(&after[i], &after[j]) * 1e3);
    }
    (b, a, true)
}

/// The nominal value of every parameter of a run, as the robot model and the plugins define it
/// (the run's parameter set carries the start values in `nominal`: pivot TCP, closed-form
/// plugin starts): the model's own parameters from the model, each measurement's own
/// parameters from its declared specs, the rest (compliances) as the run has them.
pub fn model_nominals(run: &Run) -> Vec<f64> {
    let pr = &run.problem;
    let mut v = pr.params.nominals();
    let kin = pr.model.params.nominals();
    let nk = kin.len().min(v.len());
    v[..nk].copy_from_slice(&kin[..nk]);
    for inst in &pr.instances {
        for (j, spec) in inst.measurement.own_params().iter().enumerate() {
            if let Some(x) = v.get_mut(inst.own_start + j) {
                *x = spec.nominal;
            }
        }
    }
    v
}

/// Build the report of a solved run.
pub fn build(run: &Run, out: &Outcome) -> Report {
    build_with(run, out, summarize(run, out))
}

/// Build the report of a solved run from the summary of its tool points ([`summarize`]).
pub fn build_with(run: &Run, out: &Outcome, points: PointSummary) -> Report {
    let p = &run.problem.params.params;
    let nominals = model_nominals(run);
    let parameters = param_rows(run, out, &nominals);
    let scalars = scalar_stats(run, out);
    let tool_start = match &run.tool_start {
        ToolStart::Given(t) => serde_json::json!({"method": "given", "tcp": [t.x, t.y, t.z]}),
        ToolStart::Pivot { tcp, series } => serde_json::json!({
            "method": "pivot (eqs. 12-16)",
            "tcp": [tcp.x, tcp.y, tcp.z],
            "per_series_tcp": series.iter().map(|(t, _)| [t.x, t.y, t.z]).collect::<Vec<_>>(),
            "per_series_point": series.iter().map(|(_, q)| [q.x, q.y, q.z]).collect::<Vec<_>>(),
        }),
    };
    let mut notes = run.ident.notes.clone();
    notes.extend(run.warnings.iter().cloned());
    // Held-out sets, with the model extensions applied (said if they cannot be).
    let mut eval_warnings = Vec::new();
    let baseline = held_out_baseline(run, &nominals);
    let evaluation: Vec<EvalRow> = run
        .evaluate
        .iter()
        .map(|set| {
            let nk = run.problem.n_kin();
            EvalRow {
                name: set.name.clone(),
                poses: set.series.iter().map(|s| s.1.len()).sum(),
                nominal: crate::calibrate::evaluate_set(&run.problem.model, &baseline[..nk], set),
                start: held_out(run, &out.x0, set, &mut eval_warnings),
                calibrated: held_out(run, &out.x, set, &mut eval_warnings),
            }
        })
        .collect();
    let held_out = held_out_rows(run, out);
    for h in &held_out {
        if let Some(e) = &h.error {
            eval_warnings.push(format!(
                "held-out `{}`: could not be predicted ({e}); it has no held-out numbers",
                h.name
            ));
        }
    }
    eval_warnings.dedup();
    let (fit, groups) = fit_stats(run, out);
    Report {
        kincal_version: env!("CARGO_PKG_VERSION").into(),
        run_id: String::new(),
        config: run.config.file.display().to_string(),
        model: match run.problem.model.error_model {
            crate::kinematics::ErrorModel::Dh => "dh".into(),
            crate::kinematics::ErrorModel::Full => "full".into(),
        },
        solver: if crate::calibrate::uses_trust_region(run) { "trust-region".into() } else { run.method.clone() },
        initial_cost: out.solution.initial_cost,
        final_cost: out.solution.final_cost,
        iterations: out.solution.iterations,
        status: out.solution.status.as_str().into(),
        tool_start,
        estimated: out.free.len(),
        weak: out.weak.len(),
        predicted_rms: crate::accuracy::predicted_accuracy(run, out),
        noise: out.noise.clone(),
        prior_scale: out.prior_scale,
        warnings: run
            .warnings
            .iter()
            .chain(&out.warnings)
            .chain(&eval_warnings)
            .cloned()
            .collect(),
        held_out_warnings: eval_warnings,
        refusal: out.refusal.clone(),
        poor_fit: out.poor_fit.clone(),
        parameters,
        series: points.series,
        scalars,
        fit,
        groups,
        correlations: out
            .correlations
            .iter()
            .take(10)
            .map(|&(a, b, c)| (p[a].name.clone(), p[b].name.clone(), c))
            .collect(),
        condition_number: out.condition,
        notes,
        rows_total: points.rows_total,
        rows: points.rows,
        evaluation,
        held_out,
        history: out
            .solution
            .history
            .iter()
            .map(|h| serde_json::json!({"iteration": h.iteration, "trial_cost": h.trial_cost, "cost": h.cost, "damping": h.damping, "accepted": h.accepted}))
            .collect(),
        robust: run.loss.map(|l| serde_json::json!({"loss": l.as_str(), "scale": l.scale})),
        outliers: out.outliers.clone(),
        frames: (crate::frames::frame_estimates(run, out).into_iter())
            .chain(crate::report_camera::linked_frames(run, out))
            .collect(),
        repeats: crate::diagnose::repeat_fits(run, &out.x),
        cameras: crate::report_camera::camera_fits(run, out),
        model_selection: run.selection.clone(),
    }
}

/// The parameter rows of the report: status and reason ([`status_label`], `weak` for an
/// extension parameter the data does not support), prior and the data's share of it.
fn param_rows(run: &Run, out: &Outcome, nominals: &[f64]) -> Vec<ParamRow> {
    let p = &run.problem.params.params;
    p.iter()
        .enumerate()
        .map(|(i, par)| {
            let (mut status, mut reason) = status_label(run, &out.verdicts, i, &out.x);
            // an estimated extension parameter the data does not support (std larger than
            // its value or range): `weak`, as in extensions.yaml
            if let Some(m) = (out.extension_marks.iter())
                .find(|m| m.index == i && m.status == crate::extension::Support::Weak)
                .filter(|_| status == "estimated")
            {
                (status, reason) = ("weak", m.reason.clone());
            }
            let prior = par
                .prior
                .filter(|_| out.priors > 0 && out.free.contains(&i))
                .map(|(m, s)| [m, s]);
            let data_share = prior
                .zip(out.std[i].is_finite().then_some(out.std[i]))
                .map(|(p, sd)| (1.0 - (sd / p[1]).powi(2)).clamp(0.0, 1.0));
            if let (Some([m, sg]), Some(share)) = (prior, data_share) {
                let (hm, u) = human(m, par.unit.symbol());
                let (hs, _) = human(sg, par.unit.symbol());
                let note = format!(
                    "prior {hm:.4} ± {hs:.4} {u}; the data determined {:.0} % of it",
                    share * 100.0
                );
                reason = if reason.is_empty() {
                    note
                } else {
                    format!("{reason}; {note}")
                };
            }
            ParamRow {
                name: par.name.clone(),
                unit: par.unit.symbol().into(),
                // float noise is written as the 0 it stands for (model::export_value)
                nominal: export_value(nominals[i]),
                start: export_value(out.x0[i]),
                estimate: export_value(out.x[i]),
                std: out.std[i].is_finite().then_some(out.std[i]),
                status: status.into(),
                reason,
                prior,
                data_share,
            }
        })
        .collect()
}

/// The scalar (non-point) residual groups before and after calibration.
fn scalar_stats(run: &Run, out: &Outcome) -> Vec<ScalarStats> {
    let mut scalars = Vec::new();
    let mut r0: Option<Vec<f64>> = None;
    for (k, g) in run.problem.groups() {
        if is_series(run, k, &g) {
            continue;
        }
        let inst = &run.problem.instances[k];
        // The starting residuals, evaluated once for all scalar groups.
        let r0 = r0.get_or_insert_with(|| {
            let mut r = vec![0.0; run.problem.n_residuals];
            let _ = run.problem.evaluate(&out.x0, &mut r, None);
            r
        });
        let r1 = &out.solution.residuals;
        let range = |r: &[f64]| r.get(g.residuals.clone()).unwrap_or_default().to_vec();
        scalars.push(ScalarStats {
            measurement: inst.name.clone(),
            group: g.name.clone(),
            before: range(r0),
            after: range(r1),
        });
    }
    scalars
}

/// The nominal parameters a held-out set's baseline is scored with: `nominals`, with the TCP
/// of the run's start (pivot or given) when the robot file defines none (a DH table without
/// `tool:`, a URDF whose tip is not a `tcp` / `*_tcp` link): a flange is no tool.
fn held_out_baseline(run: &Run, nominals: &[f64]) -> Vec<f64> {
    let has_tcp = match &run.robot {
        crate::run::RobotSource::Dh(dh) => dh.tool.is_some(),
        crate::run::RobotSource::Urdf(src) => {
            let tip = &src.chain.tip_link;
            tip == "tcp" || tip.ends_with("_tcp")
        }
    };
    let mut v = nominals.to_vec();
    if !has_tcp {
        for &i in &run.problem.model.tool_params {
            v[i] = run.problem.params.params[i].nominal;
        }
    }
    v
}

/// Held-out figures of merit at full parameters `x`, with the run's model extensions applied
/// (the kinematic model alone if an extension fails on the set, with a warning that says so).
fn held_out(
    run: &Run,
    x: &[f64],
    set: &crate::calibrate::EvalSet,
    warnings: &mut Vec<String>,
) -> crate::calibrate::EvalMetrics {
    let model = &run.problem.model;
    crate::extension::evaluate_set(model, x, set, run.problem.extensions.as_ref()).unwrap_or_else(
        |e| {
            warnings.push(format!(
                "evaluate `{}`: the model extensions could not be applied ({e}); its held-out numbers are those of the kinematic model alone",
                set.name
            ));
            crate::calibrate::evaluate_set(model, &x[..run.problem.n_kin()], set)
        },
    )
}

/// The fit of one report group in physical units: RMS and largest residual point at the start
/// and at the estimate (m, or rad for an orientation group).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct GroupFit {
    /// Measurement name.
    pub measurement: String,
    /// Group label (a series, a target, `position` / `orientation`, ...).
    pub group: String,
    /// SI unit of the figures (`m` or `rad`).
    pub unit: String,
    /// Residual points of the group (residuals / stride).
    pub n: usize,
    /// RMS of the point size at the estimate (norm of a point's residuals, divided by the
    /// group's residual-per-unit factor, `Measurement::group_unit`).
    pub rms: f64,
    /// Largest point size at the estimate.
    pub max: f64,
    /// RMS at the start of the solve.
    pub rms_before: f64,
    /// Largest point size at the start of the solve.
    pub max_before: f64,
}

/// The fit of one measurement in one unit: every group of that unit together.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MeasurementFit {
    /// Measurement name.
    pub measurement: String,
    /// Its type.
    pub type_name: String,
    /// SI unit of the figures.
    pub unit: String,
    /// Residual points.
    pub n: usize,
    /// RMS point size at the estimate.
    pub rms: f64,
    /// Largest point size at the estimate.
    pub max: f64,
    /// RMS at the start of the solve.
    pub rms_before: f64,
    /// Largest at the start of the solve.
    pub max_before: f64,
}

/// The plain residuals of the run's problem at `x` (NaN where the evaluation fails).
fn residuals_at(run: &Run, x: &[f64]) -> Vec<f64> {
    let mut r = vec![0.0; run.problem.n_residuals];
    if run.problem.evaluate(x, &mut r, None).is_err() {
        r.fill(f64::NAN);
    }
    r
}

/// The fit in physical units, per measurement and unit and per report group, from the plain
/// residuals at the start (`out.x0`) and at the estimate (`out.x`).
pub fn fit_stats(run: &Run, out: &Outcome) -> (Vec<MeasurementFit>, Vec<GroupFit>) {
    let r0 = residuals_at(run, &out.x0);
    let r1 = residuals_at(run, &out.x);
    fit_stats_of(run, &r0, &r1)
}

/// [`fit_stats`] from the stacked residuals at the start `r0` and at the estimate `r1`.
pub fn fit_stats_of(run: &Run, r0: &[f64], r1: &[f64]) -> (Vec<MeasurementFit>, Vec<GroupFit>) {
    use crate::evaluate::{group_stats, unit_groups, unit_stats};
    let mut per_m = Vec::new();
    let mut per_g = Vec::new();
    for inst in &run.problem.instances {
        let n = inst.measurement.residual_count();
        if n == 0 {
            continue; // a model extension's parameters-only instance
        }
        let range = inst.res_start..inst.res_start + n;
        let (a, b) = (&r0[range.clone()], &r1[range]);
        let groups = unit_groups(inst.measurement.as_ref());
        for g in &groups {
            let (s0, s1) = (group_stats(g, a), group_stats(g, b));
            per_g.push(GroupFit {
                measurement: inst.name.clone(),
                group: g.name.clone(),
                unit: g.unit.symbol().into(),
                n: s1.n,
                rms: s1.rms,
                max: s1.max,
                rms_before: s0.rms,
                max_before: s0.max,
            });
        }
        for ((u, s0), (_, s1)) in unit_stats(&groups, a)
            .into_iter()
            .zip(unit_stats(&groups, b))
        {
            per_m.push(MeasurementFit {
                measurement: inst.name.clone(),
                type_name: inst.type_name.clone(),
                unit: u.symbol().into(),
                n: s1.n,
                rms: s1.rms,
                max: s1.max,
                rms_before: s0.rms,
                max_before: s0.max,
            });
        }
    }
    (per_m, per_g)
}

/// One held-out set of another measurement type in the report ([`crate::evaluate::HeldOut`]):
/// its figures, or why it could not be predicted.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HeldOutRow {
    /// The figures (null when the prediction failed).
    pub fit: Option<crate::evaluate::HeldOutFit>,
    /// Entry name.
    pub name: String,
    /// Why the prediction failed (null when it did not).
    pub error: Option<String>,
}

/// The held-out sets of other measurement types, predicted at the start and at the estimate.
pub fn held_out_rows(run: &Run, out: &Outcome) -> Vec<HeldOutRow> {
    let ext = run.problem.extensions.as_ref();
    (run.held_out.iter())
        .map(|h| match h.fit(&run.problem.model, &out.x0, &out.x, ext) {
            Ok(f) => HeldOutRow {
                fit: Some(f),
                name: h.name.clone(),
                error: None,
            },
            Err(e) => HeldOutRow {
                fit: None,
                name: h.name.clone(),
                error: Some(e.to_string()),
            },
        })
        .collect()
}
