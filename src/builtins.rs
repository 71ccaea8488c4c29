//! Built-in measurement factories and the host keys of a measurement block, shared by
//! [`crate::calibrate`] and [`crate::plugin_host`] (so neither imports the other for them).

use kincal_plugin_sdk::MeasurementFactory;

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
    ];
    v.into_iter()
        .chain(
            crate::extension::builtin_extensions()
                .into_iter()
                .map(|f| Box::new(crate::extension::ExtensionTypeFactory(f)) as _),
        )
        .collect()
}
