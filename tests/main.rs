//! The integration tests of `kincal`: one test binary (`cargo test --release --test kincal`),
//! each former test file a module of it, so the library is linked once instead of once per file.
//! The shared fixtures are [`common`]; the plugin cdylibs the tests load are dev-dependencies,
//! built once by the same `cargo test` (`common::build_plugins`). Tests reading data that is not
//! in the repository (`../shared/data`, a MUKCa checkout, Chromium) are reported *ignored* when
//! it is absent (the cfgs of build.rs). The README's commands are tested separately
//! (tests/readme.rs, its own harness).
//!
//! Run one file's tests with its module name as the filter:
//! `cargo test --release --test kincal -- plugins::`.

mod auto;
mod common;

mod bounded_outputs;
mod bounds;
mod calibration;
mod camera;
mod camera_sim;
mod check_blocks;
mod cli;
mod cli_conventions;
mod cli_json;
mod compensate;
mod crossval;
mod data_csv;
mod elastostatic;
mod export;
mod extension_pin;
mod extension_support;
mod extensions;
mod first_minutes;
mod frames;
mod heldout;
mod hostile;
mod house;
mod humanoid;
mod jacobians;
mod mcap;
mod mcap_calibration;
mod mcap_pose;
mod memory_tables;
mod model;
mod mukca;
mod mukca_published;
mod noise;
mod output_integrity;
mod plan;
mod plan_sensor;
mod plugins;
mod pose;
mod qr_fallback;
mod report_html;
mod rosbag2;
mod score;
mod sensors;
mod streamed;
mod targets_data;
mod tracker;
mod tracker_targets;
mod traps;
mod trust;
mod ur_kinematics;
mod urdf_dh;
mod weak_tcp;
#[cfg(unix)]
mod xacro;
mod yaml_names;
