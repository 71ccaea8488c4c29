//! MCAP import (temporary stub until the MCAP work lands).
#![allow(missing_docs, dead_code)]
use std::path::Path;
#[derive(Debug, Clone, Default)]
pub struct DwellOptions {
    pub speed_threshold: f64,
    pub min_duration: f64,
    pub trim: f64,
}
#[derive(Debug, Clone)]
pub struct Dwell {
    pub start: f64,
    pub end: f64,
    pub samples: usize,
    pub q: Vec<f64>,
    pub label: Option<String>,
}
pub struct McapImport {
    pub dwells: Vec<Dwell>,
    pub messages: u64,
    pub topic: String,
}
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct McapError(String);
pub fn read_dwells(
    path: &Path,
    _t: &str,
    _j: &[String],
    _o: &DwellOptions,
    _l: Option<&str>,
    _p: bool,
) -> Result<McapImport, McapError> {
    Err(McapError(format!(
        "{}: MCAP import not built yet",
        path.display()
    )))
}
pub fn cluster_series(points: &[[f64; 3]], _threshold: f64) -> Vec<usize> {
    vec![0; points.len()]
}
