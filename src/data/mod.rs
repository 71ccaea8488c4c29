//! Data import: joint data from files, converted to SI and checked against the model.

pub mod csv;
pub mod mcap;
