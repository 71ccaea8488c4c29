//! Data import: joint-state recordings turned into measurement rows.

pub mod mcap;
