//! Cross-validation folds over the rows of a measurement ([`crate::evaluate::RowFold`] on the
//! config): the training rows of the folded block ([`fold_training`]), the held-out rows of its
//! `evaluate:` entry ([`keep_fold`]) and the number of units to fold ([`fold_unit_count`]).

use super::data::{LoadedMeasurement, load_measurement_data};
use crate::config::Config;
use crate::evaluate::{FoldBy, RowFold, fold_units, select_table};
use crate::run::RunError;

/// The units of the rows of `m` by `by`, or an error of `key` saying why the data has none.
fn units_of(
    cfg: &Config,
    key: &str,
    m: &LoadedMeasurement,
    by: FoldBy,
) -> Result<Vec<usize>, RunError> {
    fold_units(&m.data.table, &m.data.q, by).ok_or_else(|| {
        cfg.invalid(format!(
            "{key} (`{}`): cross-validate --by {}: the data has no {} labels (a `{}` column{})",
            m.name,
            by.as_str(),
            by.as_str(),
            by.as_str(),
            if by == FoldBy::Series {
                " or a `series:` list"
            } else {
                ""
            }
        ))
        .into()
    })
}

/// Keep the rows of `m` whose unit is (`held`) or is not held out by `fold`.
pub(super) fn keep_fold(
    cfg: &Config,
    key: &str,
    m: &mut LoadedMeasurement,
    fold: &RowFold,
    held: bool,
) -> Result<(), RunError> {
    let units = units_of(cfg, key, m, fold.by)?;
    let rows: Vec<usize> = (0..units.len())
        .filter(|&r| (fold.fold_of(units[r]) == fold.fold) == held)
        .collect();
    m.data.q = m.data.q.select(&rows);
    m.data.table = select_table(&m.data.table, &rows);
    Ok(())
}

/// The training rows of measurement block `i` in a cross-validation fold ([`Config::fold`]):
/// the rows of the held-out units removed (nothing without a fold or for another block).
pub(super) fn fold_training(
    cfg: &Config,
    i: usize,
    m: &mut LoadedMeasurement,
) -> Result<(), RunError> {
    match &cfg.fold {
        Some(f) if f.measurement == i => keep_fold(cfg, &format!("measurements[{i}]"), m, f, false),
        _ => Ok(()),
    }
}

/// The held-out rows of `evaluate:` entry `i` in a cross-validation fold ([`Config::fold`]
/// whose `entry` is `i`; nothing otherwise).
pub(super) fn fold_held_out(
    cfg: &Config,
    i: usize,
    m: &mut LoadedMeasurement,
) -> Result<(), RunError> {
    match &cfg.fold {
        Some(f) if f.entry == i => keep_fold(cfg, &format!("evaluate[{i}]"), m, f, true),
        _ => Ok(()),
    }
}

/// The number of units of measurement block `i` by `by` (cross-validation plans its folds
/// with it), its data read as the run reads it; `None` when the data has no such labels.
pub fn fold_unit_count(cfg: &Config, i: usize, by: FoldBy) -> Result<Option<usize>, RunError> {
    let rows = fold_unit_rows(cfg, i, by)?;
    Ok(rows.map(|r| r.units.iter().max().map_or(0, |u| u + 1)))
}

/// The data of measurement block `i` as the run reads it (all its rows), or an error naming
/// the missing block.
fn block_data(
    cfg: &Config,
    i: usize,
    model: &crate::kinematics::KinematicModel,
) -> Result<LoadedMeasurement, RunError> {
    let block = cfg.raw.measurements.get(i).ok_or_else(|| {
        RunError::Config(cfg.invalid(format!("measurements[{i}]: no such block")))
    })?;
    load_measurement_data(cfg, i, block, model, &[])
}

/// The data table of measurement block `i` as the run reads it: its rows (the training rows
/// in a cross-validation fold) with their label and numeric columns, for reports that need the
/// data itself (a camera's corner ids and pixels).
pub fn measurement_table(
    cfg: &Config,
    i: usize,
    model: &crate::kinematics::KinematicModel,
) -> Result<kincal_plugin_sdk::Table, RunError> {
    let mut m = block_data(cfg, i, model)?;
    fold_training(cfg, i, &mut m)?;
    Ok(m.data.table)
}

/// The rows of a measurement as cross-validation folds them ([`fold_unit_rows`]).
pub struct UnitRows {
    /// The unit of each row (see [`fold_units`]).
    pub units: Vec<usize>,
    /// The joint vector of each row.
    pub q: crate::data::JointRows,
    /// The series label of each row (empty when the data has no series).
    pub series: Vec<String>,
}

/// The rows of measurement block `i` as cross-validation folds them by `by` ([`UnitRows`]).
/// `None` when the data has no such units.
pub fn fold_unit_rows(cfg: &Config, i: usize, by: FoldBy) -> Result<Option<UnitRows>, RunError> {
    let (_, model) = super::load::load_robot(cfg)?;
    let m = block_data(cfg, i, &model)?;
    let Some(units) = fold_units(&m.data.table, &m.data.q, by) else {
        return Ok(None);
    };
    let t = &m.data.table;
    let series = (0..units.len())
        .map(|r| t.series.get(r).unwrap_or_default().to_string())
        .collect();
    Ok(Some(UnitRows {
        units,
        q: m.data.q,
        series,
    }))
}
