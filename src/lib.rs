//! kincal: kinematic calibration of serial robot arms.
//!
//! The method of the seed paper (Yukhimets & Gubankov 2023) in one hop: the criterion is
//! the `probe-point` measurement (crate `kincal_probe_point`, eq. 7-10), the pivot
//! initialisation is [`pivot::pivot_calibration`] (eq. 12-16), and the Levenberg-Marquardt
//! update is [`solver::lm::lm_step`] (eq. 17). Kinematics (eq. 1, 2, 6) are in
//! [`kinematics`].
#![warn(missing_docs)]

pub mod builtins;
pub mod calibrate;
pub mod check;
pub mod compensate;
pub mod config;
pub mod convert;
pub mod crossval;
pub mod data;
pub mod diagnose;
pub mod evaluate;
pub mod extension;
pub mod geometry;
pub mod identify;
pub mod ik;
pub mod input;
pub mod io;
pub mod kinematics;
pub mod model;
pub mod noise;
pub mod normal;
pub mod outliers;
pub mod outset;
pub mod params;
pub mod pivot;
pub mod plan;
pub mod plot;
pub mod plugin_host;
pub mod problem;
pub mod publish;
pub mod report;
pub mod report_html;
pub mod score;
pub mod simulate;
pub mod solver;
pub mod validate;
pub mod weak;

/// Whether progress (bars, waiting notes) may be drawn on stderr: not `quiet` (`--quiet`, see
/// [`config::Config::quiet`]) and stderr is a terminal.
pub fn progress_enabled(quiet: bool) -> bool {
    use std::io::IsTerminal;
    !quiet && std::io::stderr().is_terminal()
}
