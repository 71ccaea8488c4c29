#![warn(missing_docs)]
//! Robot models: the serial [`Chain`] every input is turned into, the DH tables of the seed
//! paper (`*.dh.yaml`), and URDF.

pub mod chain;
pub mod convert;
pub mod dh;
pub mod dh_from_chain;
pub mod geometry;
pub mod ik;
pub mod input;
pub mod kinematics;
pub mod params;
pub mod ur_kinematics;
pub mod urdf;
pub mod xacro;

pub use chain::{Chain, Joint, JointKind};
pub use dh::{Convention, DhModel, DhRow};

/// Exported numbers smaller in magnitude than this (in the unit they are written in) are float
/// noise of the kinematics (`-1.26e-20` where a length is 0), not values: [`export_value`].
pub const EXPORT_ZERO: f64 = 1e-15;

/// A number as every export writes it (calibrated.urdf, generated URDFs, `*.dh.yaml`,
/// `ur_kinematics.yaml`, `extensions.yaml`, report.json values): 0 when `|v| <` [`EXPORT_ZERO`]
/// (and for -0), else `v` unchanged, so the written text parses back to `v` exactly.
pub fn export_value(v: f64) -> f64 {
    if v.abs() < EXPORT_ZERO { 0.0 } else { v }
}

/// Errors while loading a robot model. Every variant names the file and the element or key.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// File.
        file: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The file is not valid YAML/XML or does not follow the schema.
    #[error("{file}: {message}")]
    Parse {
        /// File.
        file: String,
        /// What is wrong, with line/element/key.
        message: String,
    },
    /// The model is well-formed but not usable (broken chain, zero axis, NaN...).
    #[error("{file}: {element}: {message}")]
    Invalid {
        /// File.
        file: String,
        /// The element or key, e.g. `joint 'elbow'` or `joints[2].alpha`.
        element: String,
        /// What is wrong.
        message: String,
    },
}
