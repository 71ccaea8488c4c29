//! Built-in measurement and extension factories and the host keys of a measurement block:
//! the bottom of the factory floor (no module of the core below it), shared by
//! [`crate::calibrate`], [`crate::extension`] and [`crate::plugin_host`].

use kincal_plugin_sdk::{
    Measurement, MeasurementFactory, ModelExtensionFactory, PluginError, Table,
};
use std::sync::Arc;

/// Host keys of a measurement block (the plugin adds its own).
pub const HOST_KEYS: &[&str] = &[
    "name",
    "type",
    "file",
    "series",
    "angle_unit",
    "length_unit",
    "skip_invalid",
    "topic",
    "label_topic",
    "pose_topic",
    "point_topic",
    "dwell",
    "cluster_distance",
    "noise",
];

/// The built-in measurement factories.
pub fn builtin_factories() -> Vec<Box<dyn MeasurementFactory>> {
    let v: Vec<Box<dyn MeasurementFactory>> = vec![
        Box::new(kincal_probe_point::ProbePointFactory),
        Box::new(kincal_distance::DistanceFactory),
        Box::new(kincal_tracker::TrackerFactory),
        Box::new(kincal_pose::PoseFactory),
        Box::new(kincal_camera::CameraFactory),
    ];
    v.into_iter()
        .chain(
            builtin_extensions()
                .into_iter()
                .map(|f| Box::new(ExtensionTypeFactory(f)) as _),
        )
        .collect()
}

/// The built-in extension factories.
pub fn builtin_extensions() -> Vec<Arc<dyn ModelExtensionFactory>> {
    vec![
        Arc::new(kincal_elastostatic::ElastostaticFactory),
        Arc::new(kincal_joint_harmonics::JointHarmonicsFactory),
    ]
}

/// An extension type seen as a measurement type (no data, no residuals): for key checks and
/// listings; the host creates extensions through [`crate::extension::create`], never through this `create`.
pub struct ExtensionTypeFactory(pub Arc<dyn ModelExtensionFactory>);

impl MeasurementFactory for ExtensionTypeFactory {
    fn type_name(&self) -> &str {
        self.0.type_name()
    }
    fn version(&self) -> &str {
        self.0.version()
    }
    fn config_keys(&self) -> &[&str] {
        self.0.config_keys()
    }
    fn parameters(&self) -> &[&str] {
        self.0.parameters()
    }
    fn create(
        &self,
        _: &serde_json::Value,
        _: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        Err(PluginError::Other(format!(
            "`{}` is a model extension: it is created with the robot model",
            self.0.type_name()
        )))
    }
}
