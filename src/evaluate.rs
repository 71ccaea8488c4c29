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
    /// The payload (kg) of each row of each series (in `series` order) from a `payload`
    /// column of the data, for the model extensions whose load depends on it; `None` without
    /// one (then each extension's own `payload` / `series_payload`).
    pub payload: Option<Vec<Vec<f64>>>,
}

impl EvalSet {
    /// The payload of each row of series `i` ([`EvalSet::payload`]), if the data has them.
    pub fn payload_of(&self, i: usize) -> Option<&[f64]> {
        self.payload
            .as_ref()
            .and_then(|p| p.get(i))
            .map(Vec::as_slice)
    }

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

/// RMS and largest size of the residual points of one report group, in the group's physical
/// unit ([`kincal_plugin_sdk::Measurement::group_unit`]: metres or radians).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PointStats {
    /// Residual points (residuals / stride).
    pub n: usize,
    /// RMS over the points of the point's size (the norm of its `stride` residuals).
    pub rms: f64,
    /// Largest point size.
    pub max: f64,
}

impl PointStats {
    /// The statistics of residuals `r` taken `stride` at a time (a point of 3 coordinates, or
    /// 1 for scalar residuals), each point's norm divided by `scale` (the group's
    /// residual-per-unit factor). NaN figures for no point (never a perfect-looking 0).
    pub fn of(r: &[f64], stride: usize, scale: f64) -> PointStats {
        let stride = stride.max(1);
        let mut sum2 = 0.0;
        let mut max = 0.0f64;
        let mut n = 0;
        for p in r.chunks_exact(stride) {
            let d2 = p.iter().map(|v| v * v).sum::<f64>() / (scale * scale);
            sum2 += d2;
            max = max.max(d2.sqrt());
            n += 1;
        }
        if n == 0 {
            return PointStats {
                n,
                rms: f64::NAN,
                max: f64::NAN,
            };
        }
        PointStats {
            n,
            rms: (sum2 / n as f64).sqrt(),
            max,
        }
    }

    /// The statistics of the points of `a` and `b` together.
    pub fn merge(a: PointStats, b: PointStats) -> PointStats {
        let n = a.n + b.n;
        if a.n == 0 {
            return b;
        }
        if b.n == 0 {
            return a;
        }
        let s2 = a.rms * a.rms * a.n as f64 + b.rms * b.rms * b.n as f64;
        PointStats {
            n,
            rms: (s2 / n as f64).sqrt(),
            max: a.max.max(b.max),
        }
    }
}

/// A report group of a measurement: its residual range (within the measurement's residuals),
/// the residuals per point, and how a residual reads in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitGroup {
    /// Group name (a series, a target, `position` / `orientation`...).
    pub name: String,
    /// Residual indices within the measurement.
    pub residuals: std::ops::Range<usize>,
    /// Residuals per point.
    pub stride: usize,
    /// Residual per unit ([`kincal_plugin_sdk::Measurement::group_unit`]).
    pub scale: f64,
    /// The unit of the points once divided by `scale`.
    pub unit: kincal_plugin_sdk::Unit,
}

/// The report groups of measurement `m` with their units; a measurement without groups is
/// one group (`all`) of scalar residuals in metres.
pub fn unit_groups(m: &dyn kincal_plugin_sdk::Measurement) -> Vec<UnitGroup> {
    let groups = m.groups();
    if groups.is_empty() {
        let (scale, unit) = m.group_unit(0);
        return vec![UnitGroup {
            name: "all".into(),
            residuals: 0..m.residual_count(),
            stride: 1,
            scale,
            unit,
        }];
    }
    (groups.into_iter().enumerate())
        .map(|(i, g)| {
            let (scale, unit) = m.group_unit(i);
            UnitGroup {
                name: g.name,
                residuals: g.residuals,
                stride: g.stride.max(1),
                scale,
                unit,
            }
        })
        .collect()
}

/// A unit as reports print its figures: millimetres for metres, milliradians for radians
/// (the factor from SI and the symbol).
pub fn display_unit(unit: kincal_plugin_sdk::Unit) -> (f64, &'static str) {
    match unit {
        kincal_plugin_sdk::Unit::Metre => (1e3, "mm"),
        kincal_plugin_sdk::Unit::Radian => (1e3, "mrad"),
        other => (1.0, other.symbol()),
    }
}

/// [`display_unit`] of a unit given by its SI symbol (`m`, `rad`, `px`; as report.json writes
/// units); an unknown symbol is printed as it is.
pub fn display_symbol(symbol: &str) -> (f64, &str) {
    use kincal_plugin_sdk::Unit;
    match [Unit::Metre, Unit::Radian, Unit::Pixel, Unit::One]
        .into_iter()
        .find(|u| u.symbol() == symbol)
    {
        Some(u) => display_unit(u),
        None => (1.0, symbol),
    }
}

/// The statistics of one group of residuals `r` (the measurement's residuals).
pub fn group_stats(g: &UnitGroup, r: &[f64]) -> PointStats {
    PointStats::of(
        r.get(g.residuals.clone()).unwrap_or_default(),
        g.stride,
        g.scale,
    )
}

/// The statistics of residuals `r` of a measurement whose groups are `groups`, per unit (in
/// the order the units first appear): every group's points of that unit together.
pub fn unit_stats(groups: &[UnitGroup], r: &[f64]) -> Vec<(kincal_plugin_sdk::Unit, PointStats)> {
    let mut out: Vec<(kincal_plugin_sdk::Unit, PointStats)> = Vec::new();
    for g in groups {
        let s = group_stats(g, r);
        match out.iter_mut().find(|(u, _)| *u == g.unit) {
            Some((_, t)) => *t = PointStats::merge(*t, s),
            None => out.push((g.unit, s)),
        }
    }
    out
}

/// A held-out set of a measurement type other than probe-point (`evaluate:` with `type:`,
/// e.g. a tracker): its rows are predicted with the fitted robot and the fitted parameters of
/// the run's measurement `of` (measuring frame, target offsets, marker), never refitted.
pub struct HeldOut {
    /// Entry name.
    pub name: String,
    /// Index of the entry in `evaluate:`.
    pub entry: usize,
    /// Type (`tracker`, `pose`, ...).
    pub type_name: String,
    /// The fitted measurement whose own parameters predict these rows.
    pub of: String,
    /// The held-out measurement, built by its type's factory from the entry.
    pub measurement: Box<dyn kincal_plugin_sdk::Measurement>,
    /// Its joint rows (model order, SI).
    pub q: crate::data::JointRows,
    /// For each own parameter of `measurement`: its index in the run's parameter vector (the
    /// parameter of the same name of `of`).
    pub own: Vec<usize>,
}

impl std::fmt::Debug for HeldOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HeldOut")
            .field("name", &self.name)
            .field("type_name", &self.type_name)
            .field("of", &self.of)
            .field("rows", &self.q.len())
            .finish()
    }
}

/// The held-out figures of one group at the start of the fit and at the estimate.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HeldOutGroup {
    /// Group name.
    pub group: String,
    /// Unit of the figures (SI symbol: `m` or `rad`).
    pub unit: String,
    /// At the start of the fit (nominal robot, the measurement's closed-form start).
    pub nominal: PointStats,
    /// At the estimate.
    pub calibrated: PointStats,
}

/// The held-out figures of a [`HeldOut`] set: per unit (all its points) and per group.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HeldOutFit {
    /// Entry name.
    pub name: String,
    /// Type.
    pub type_name: String,
    /// The fitted measurement that predicts it.
    pub of: String,
    /// Data rows.
    pub rows: usize,
    /// Per unit, every group of that unit together (`group` is `all`).
    pub total: Vec<HeldOutGroup>,
    /// Per group.
    pub groups: Vec<HeldOutGroup>,
}

/// A held-out set whose prediction failed or that gives no residual point.
#[derive(Debug, thiserror::Error)]
pub enum HeldOutError {
    /// The measurement (or a model extension) failed on the rows.
    #[error("evaluate `{name}`: {source}")]
    Plugin {
        /// Entry name.
        name: String,
        /// Cause.
        source: kincal_plugin_sdk::PluginError,
    },
    /// A prediction is not finite.
    #[error("evaluate `{name}`: a predicted residual is not finite")]
    NonFinite {
        /// Entry name.
        name: String,
    },
}

impl HeldOut {
    /// The residuals of the held-out rows at the run's full parameter vector `x` (robot,
    /// tool, extension parameters and the own parameters of `of`), with the run's model
    /// extensions `ext` applied to the joint rows.
    pub fn residuals(
        &self,
        model: &KinematicModel,
        x: &[f64],
        ext: Option<&crate::applied::Applied>,
    ) -> Result<Vec<f64>, HeldOutError> {
        let failed = |source| HeldOutError::Plugin {
            name: self.name.clone(),
            source,
        };
        let nk = model.n_params();
        let prep = model.prepare(&x[..nk]);
        let corrected = match ext.filter(|e| !e.list.is_empty()) {
            Some(e) => {
                let rows: Vec<Vec<f64>> =
                    (0..self.q.len()).map(|i| self.q.row(i).to_vec()).collect();
                let c = e
                    .correct_rows(model, x, &self.name, "", &rows, None)
                    .map_err(failed)?;
                crate::data::JointRows::from_vecs(&c)
            }
            None => None,
        };
        let q = corrected.as_ref().unwrap_or(&self.q);
        let mut buf = crate::poses::PoseBuffers::default();
        buf.fill(&prep, q, false);
        if !self.measurement.uses_tool() {
            let tp = model.tool_params;
            buf.to_tip([x[tp[0]], x[tp[1]], x[tp[2]]], tp, nk);
        }
        let own: Vec<f64> = self.own.iter().map(|&i| x[i]).collect();
        let mut r = vec![0.0; self.measurement.residual_count()];
        let out = kincal_plugin_sdk::Output {
            residuals: &mut r,
            jac_kin: None,
            jac_own: None,
        };
        self.measurement
            .evaluate(&buf.view(nk), &own, out)
            .map_err(failed)?;
        if r.iter().any(|v| !v.is_finite()) {
            return Err(HeldOutError::NonFinite {
                name: self.name.clone(),
            });
        }
        Ok(r)
    }

    /// The held-out figures at the start `x0` and the estimate `x`.
    pub fn fit(
        &self,
        model: &KinematicModel,
        x0: &[f64],
        x: &[f64],
        ext: Option<&crate::applied::Applied>,
    ) -> Result<HeldOutFit, HeldOutError> {
        let groups = unit_groups(self.measurement.as_ref());
        let r0 = self.residuals(model, x0, ext)?;
        let r1 = self.residuals(model, x, ext)?;
        let row = |name: &str, unit, a, b| HeldOutGroup {
            group: name.into(),
            unit: kincal_plugin_sdk::Unit::symbol(unit).into(),
            nominal: a,
            calibrated: b,
        };
        let total = (unit_stats(&groups, &r0).into_iter())
            .zip(unit_stats(&groups, &r1))
            .map(|((u, a), (_, b))| row("all", u, a, b))
            .collect();
        let per = (groups.iter())
            .map(|g| row(&g.name, g.unit, group_stats(g, &r0), group_stats(g, &r1)))
            .collect();
        Ok(HeldOutFit {
            name: self.name.clone(),
            type_name: self.type_name.clone(),
            of: self.of.clone(),
            rows: self.q.len(),
            total,
            groups: per,
        })
    }
}

/// What the rows of a measurement are folded by in cross-validation ([`RowFold`]): the rows of
/// one unit (a robot pose, a group, a series) stay together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FoldBy {
    /// The `pose` label; without one, runs of consecutive rows with identical joint vectors.
    Pose,
    /// The `group` label (or `pose`, whose alias it is in the data files).
    Group,
    /// The series label.
    Series,
    /// The `image` label of a camera's corners (the corners of one image stay together).
    Image,
}

impl FoldBy {
    /// The option's word (`--by pose`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            FoldBy::Pose => "pose",
            FoldBy::Group => "group",
            FoldBy::Series => "series",
            FoldBy::Image => "image",
        }
    }
}

/// A cross-validation fold over the rows of one measurement: the units (see [`FoldBy`]) are
/// numbered in order of first appearance and unit `u` is held out when `u % folds == fold`
/// (or its fold in `assign` is).
/// Set on a [`crate::config::Config`] by cross-validation (never read from a file): the
/// measurement block `measurement` keeps the other rows, the `evaluate:` entry `entry` these.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RowFold {
    /// Index of the measurement block in `measurements:`.
    pub measurement: usize,
    /// Index of the held-out entry in `evaluate:`.
    pub entry: usize,
    /// What the units are.
    pub by: FoldBy,
    /// Number of folds.
    pub folds: usize,
    /// This fold.
    pub fold: usize,
    /// The fold of each unit (indexed by unit); `None`: unit `u` is in fold `u % folds`.
    pub assign: Option<std::sync::Arc<[usize]>>,
}

impl RowFold {
    /// The fold of unit `u`.
    pub fn fold_of(&self, u: usize) -> usize {
        match &self.assign {
            Some(a) => a.get(u).copied().unwrap_or(u % self.folds.max(1)),
            None => u % self.folds.max(1),
        }
    }
}

/// The unit of every row by `by` (numbered from 0 in order of first appearance), or `None`
/// when the data has no such labels (no `group` column, no series).
pub fn fold_units(
    table: &kincal_plugin_sdk::Table,
    q: &crate::data::JointRows,
    by: FoldBy,
) -> Option<Vec<usize>> {
    // each label's unit in order of first appearance (a hash map: linear in the rows, where a
    // search of the labels seen was quadratic in the poses)
    let labelled = |s: &kincal_plugin_sdk::Series| -> Vec<usize> {
        let mut seen: std::collections::HashMap<&str, usize> = Default::default();
        s.iter()
            .map(|l| {
                let n = seen.len();
                *seen.entry(l).or_insert(n)
            })
            .collect()
    };
    let column = |name: &str| table.label(name).filter(|s| s.len() == q.len());
    match by {
        FoldBy::Pose => Some(match column("pose") {
            Some(s) => labelled(s),
            None => {
                // runs of identical joint vectors are one pose
                let mut u = Vec::with_capacity(q.len());
                for i in 0..q.len() {
                    let same = i > 0 && q.row(i) == q.row(i - 1);
                    let prev = u.last().copied().unwrap_or(0);
                    u.push(if i == 0 || same { prev } else { prev + 1 });
                }
                u
            }
        }),
        // a `group` column is read as the `pose` label (data.md): `--by pose` folds by it
        FoldBy::Group => column("group").map(labelled),
        FoldBy::Image => column("image").map(labelled),
        FoldBy::Series => (table.series.len() == q.len() && !table.series.is_empty())
            .then(|| labelled(&table.series)),
    }
}

/// The rows `rows` (in that order) of a table.
pub fn select_table(t: &kincal_plugin_sdk::Table, rows: &[usize]) -> kincal_plugin_sdk::Table {
    let mut out = kincal_plugin_sdk::Table {
        rows: rows.len(),
        ..Default::default()
    };
    for &r in rows {
        if r < t.origin.len() {
            out.origin.push_from(&t.origin, r);
        }
        if let Some(l) = t.series.get(r) {
            out.series.push(l);
        }
    }
    for (k, v) in &t.columns {
        let c = rows.iter().filter_map(|&r| v.get(r).copied()).collect();
        out.columns.insert(k.clone(), c);
    }
    for (k, s) in &t.labels {
        let mut c = kincal_plugin_sdk::Series::new();
        for &r in rows {
            if let Some(l) = s.get(r) {
                c.push(l);
            }
        }
        out.labels.insert(k.clone(), c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::display_symbol;

    #[test]
    fn units_by_symbol_print_as_the_reports_do() {
        // a camera's residuals are pixels: printed as they are, not as milliradians (score once
        // printed 0.434 px as "433.98 mrad")
        assert_eq!(display_symbol("px"), (1.0, "px"));
        assert_eq!(display_symbol("m"), (1e3, "mm"));
        assert_eq!(display_symbol("rad"), (1e3, "mrad"));
        assert_eq!(display_symbol("furlong"), (1.0, "furlong"));
    }
}
