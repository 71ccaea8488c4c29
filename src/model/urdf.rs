//! URDF (temporary stub until the URDF work lands).
#![allow(missing_docs, dead_code)]
use super::{Chain, ModelError};
use nalgebra::{Isometry3, Vector3};
use std::path::Path;
#[derive(Debug, Clone)]
pub struct JointSource { pub name: String, pub pre_fixed: Isometry3<f64>, pub own_origin: Isometry3<f64> }
#[derive(Debug, Clone)]
pub struct UrdfSource { pub file: String, pub text: String, pub robot_name: String, pub chain: Chain, pub movable: Vec<JointSource>, pub tip_fixed: Vec<String> }
pub fn load_urdf(path: &Path, _b: Option<&str>, _t: Option<&str>) -> Result<UrdfSource, ModelError> {
    Err(ModelError::Parse { file: path.display().to_string(), message: "URDF not built yet".into() })
}
pub fn patch_urdf(src: &UrdfSource, _c: &Chain, _t: Option<Vector3<f64>>) -> Result<String, ModelError> { Ok(src.text.clone()) }
pub fn chain_to_urdf(_c: &Chain, name: &str) -> String { format!("<robot name=\"{name}\"/>\n") }
