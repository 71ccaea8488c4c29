#![warn(missing_docs)]
//! Data import: joint data from files (CSV, MCAP recordings), converted to SI and checked
//! against the model.

pub mod bag;
pub mod csv;
pub mod db3;
pub mod error;
pub mod mcap;
pub mod poses;
pub mod rows;

pub use rows::JointRows;
