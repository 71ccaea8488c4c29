//! Plots (temporary stub until the plot work lands).
#![allow(missing_docs)]
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PlotError(String);
pub fn distances_svg(title: &str, _b: &[f64], _a: &[f64]) -> Result<String, PlotError> {
    Ok(format!("<svg><title>{title}</title></svg>"))
}
pub fn residuals_svg(
    title: &str,
    _s: &[(String, Vec<f64>, Vec<f64>)],
) -> Result<String, PlotError> {
    Ok(format!("<svg><title>{title}</title></svg>"))
}
