//! kincal: kinematic calibration of serial robot arms.
//!
//! The method of the seed paper (Yukhimets & Gubankov 2023) in one hop:
//! the criterion is [`kincal_probe_point`] (eq. 7-10), the pivot initialisation is
//! [`pivot::pivot_calibration`] (eq. 12-16), and the Levenberg-Marquardt update is
//! [`solver::lm`] (eq. 17). Kinematics (eq. 1, 2, 6) are in [`kinematics`].
#![warn(missing_docs)]

pub mod data;
pub mod kinematics;
pub mod model;
pub mod params;
