//! Robot models: the serial [`Chain`] every input is turned into, the DH tables of the seed
//! paper (`*.dh.yaml`), and URDF.

pub mod chain;
pub mod dh;
pub mod dh_from_chain;
pub mod ur_kinematics;
pub mod urdf;
pub mod xacro;

pub use chain::{Chain, Joint, JointKind};
pub use dh::{Convention, DhModel, DhRow};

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
