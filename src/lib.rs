//! kincal: kinematic calibration of serial robot arms.
//!
//! The method of the seed paper (Yukhimets & Gubankov 2023) in one hop: the criterion is
//! the `probe-point` measurement (crate `kincal_probe_point`, eq. 7-10), the pivot
//! initialisation is [`pivot::pivot_calibration`] (eq. 12-16), and the Levenberg-Marquardt
//! update is [`solver::lm::lm_step`] (eq. 17). Kinematics (eq. 1, 2, 6) are in
//! [`kinematics`].
#![warn(missing_docs)]

pub mod accuracy;
pub mod applied;
pub mod builtins;
pub mod calibrate;
pub mod check;
pub mod choice;
pub mod compensate;
pub mod config;
pub use kincal_model::convert;
pub mod crossval;
pub use kincal_data as data;
pub mod diagnose;
pub mod evaluate;
pub mod extension;
pub mod format;
pub mod frames;
pub use kincal_model::geometry;
pub mod identify;
pub use kincal_model::ik;
pub use kincal_model::input;
pub mod io;
pub use kincal_model as model;
pub use kincal_model::kinematics;
pub mod noise;
pub mod normal;
pub mod outliers;
pub mod outset;
pub use kincal_model::params;
pub mod pivot;
pub mod plan;
pub mod plan_camera;
pub mod plan_sensor;
pub mod plot;
pub mod plot_camera;
pub mod plugin_host;
pub mod poses;
pub mod problem;
pub mod publish;
pub mod report;
pub mod report_camera;
pub mod report_data;
pub mod report_html;
pub mod rng;
pub mod run;
pub mod score;
pub mod select;
pub mod simulate;
pub use kincal_solver as solver;
pub mod validate;
pub mod weak;

pub use calibrate::Solved;
pub use run::{Outcome, Run, RunError, ToolStart};

/// Whether progress (bars, waiting notes) may be drawn on stderr: not `quiet` (`--quiet`, see
/// [`config::Config::quiet`]) and stderr is a terminal.
pub fn progress_enabled(quiet: bool) -> bool {
    use std::io::IsTerminal;
    !quiet && std::io::stderr().is_terminal()
}
