//! MCAP import (ROS 2 joint states → stationary dwells) and MCAP export of calibrated points.
//!
//! # Rooms
//!
//! `visit` streams the messages of the wanted topics of a recording (MCAP or `.db3`);
//! `decode` decodes them (CDR or JSON); `dwell` finds the stationary intervals; `import`
//! ties the three together ([`read_dwells`], [`read_first_string`]); `pose` averages measured
//! poses or points over the dwells ([`read_window_means`]); `series` groups dwells
//! by their tool points ([`cluster_series`]); `write` is the Foxglove MCAP writer
//! ([`write_result_mcap`]). Each room uses only those before it.
//!
//! # Import: [`read_dwells`]
//!
//! The same for rosbag2's sqlite3 storage: a `.db3` file (told by its magic bytes) is read
//! through [`crate::db3`], message by message in time order, and decoded alike.
//!
//! The file is streamed with the `mcap` crate's sans-io
//! [`LinearReader`](::mcap::sans_io::LinearReader) fed from fixed-size reads ([`READ_SIZE`]
//! bytes), so memory stays bounded by the largest chunk record plus a small
//! window of samples, whatever the file size. Records of other topics are skipped without
//! decoding. Chunk CRCs and the data-section CRC are checked when the file has them (a
//! mismatch is an error naming the file).
//!
//! Supported messages on the joint topic:
//! - message encoding `cdr`, schema `sensor_msgs/msg/JointState` (schema encoding `ros2msg`):
//!   XCDR1 with its 4-byte encapsulation header (little or big endian), decoded by hand
//!   (`header`, `name[]`, `position[]`, `velocity[]`, `effort[]`);
//! - message encoding `json`: an object with `name` and `position` arrays (`velocity` and
//!   `effort` optional), as written by Foxglove and `mcap-ros2-support`'s JSON mode.
//!
//! Joints are matched by name, so the driver's publishing order does not matter; joints the
//! caller did not ask for are ignored. Every message must name every requested joint, and its
//! `position` array (and `velocity`/`effort` unless empty) must have as many values as `name`.
//!
//! **Time base.** All times are MCAP *log times*, in seconds. Messages on the joint topic must
//! be in non-decreasing log-time order (as written by rosbag2 and the `mcap` tools).
//!
//! **Dwell detection.** The joint speed at each sample is a central difference of the
//! positions over a window of ±[`speed_half_window`] (±50 ms by default, at least one
//! neighbour on each side), maximised over joints: with encoder noise of 2e-6 rad this gives
//! an apparent speed of about 3e-5 rad/s, far below the default threshold, and the velocity
//! field of the messages is never used. The positions first go through a 3-sample median
//! filter per joint, so a single corrupt sample cannot split a dwell. A dwell is a maximal
//! run of samples whose speed is below [`DwellOptions::speed_threshold`] that lasts at least [`DwellOptions::min_duration`]
//! (last minus first sample time). Its joint vector is the mean of the samples at least
//! [`DwellOptions::trim`] away from both ends of the run (the slow tails of the moves and the
//! window smear are cut off); a run that keeps no sample after trimming is not a dwell.
//!
//! **Labels.** With a label topic (`std_msgs/msg/String` or `std_msgs/msg/Int32` in CDR, or a
//! JSON object with a `data` field), [`Dwell::label`] is the latest label whose log time is at
//! or before the middle of the dwell's averaged samples (`None` for a dwell before the first
//! label).
//!
//! # Export: [`write_result_mcap`]
//!
//! Writes a Foxglove-ready MCAP (JSON message encoding, `jsonschema` schemas, zstd chunks),
//! every point in the robot base frame `base_link`, metres, every message at the run's wall-clock
//! time ([`write_result_mcap_at`] takes another, e.g. the source recording's), a metadata record
//! `kincal` naming the colours:
//! - `/kincal/points`, schema `foxglove.SceneUpdate`: one entity per series, `id` = series
//!   name, with one sphere per nominal point (blue), one per calibrated point (orange),
//!   of a diameter scaled to the series' spread ([`sphere_diameter`], at most
//!   [`SPHERE_DIAMETER`]), a text label with the series name at the centroid of its calibrated
//!   points, and an entity `legend` saying which colour is nominal and which calibrated;
//! - `/kincal/cloud`, schema `foxglove.PointCloud`: all points in one cloud, stride 32 bytes:
//!   `x`, `y`, `z` (FLOAT64 at offsets 0, 8, 16), `series` (UINT32 at 24: index in the
//!   `series` slice), `calibrated` (UINT32 at 28: 0 nominal, 1 calibrated); colour by either
//!   field in Foxglove's 3D panel.
//!
//! The file is written to a temporary file in the target directory and renamed over the target
//! only when complete, so a failure never leaves a half-written file.

mod decode;
mod dwell;
mod import;
mod pose;
mod series;
mod visit;
mod write;

pub use crate::error::McapError;
pub use dwell::{Dwell, DwellOptions, speed_half_window};
pub use import::{McapImport, read_dwells, read_dwells_files, read_first_string};
pub use pose::{
    MeanPose, MeasuredKind, POINT_STAMPED_SCHEMA, POSE_STAMPED_SCHEMA, read_window_means,
};
pub use series::cluster_series;
pub use visit::{READ_SIZE, SQLITE_MAGIC, is_sqlite_file};
pub use write::{
    LEGEND, SPHERE_DIAMETER, SPHERE_DIAMETER_MIN, SeriesPoints, sphere_diameter, write_result_mcap,
    write_result_mcap_at,
};
