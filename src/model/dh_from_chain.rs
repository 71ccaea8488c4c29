//! DH form of a chain (temporary stub until the URDF work lands).
#![allow(missing_docs)]
use super::{Chain, DhModel, ModelError};
use nalgebra::Isometry3;
pub fn dh_of_chain(chain: &Chain) -> Result<(DhModel, Isometry3<f64>, Vec<String>), ModelError> {
    Err(ModelError::Parse { file: chain.name.clone(), message: "not built yet".into() })
}
