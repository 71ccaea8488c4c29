//! Tells the tests whether the reference data set `../shared/data` is beside the project, so
//! that tests needing it are reported as *ignored* (visible in `cargo test`) when it is absent
//! instead of passing silently; likewise a MUKCa repository checkout named by
//! `KINCAL_MUKCA_REPO`.
//!
//! A cfg is set only when *every* file its gated tests read is there (a partial copy of
//! `../shared/data` reports the tests ignored, it does not fail them): the lists below are the
//! files of `tests/{mukca,elastostatic,crossval,data_csv,plan,score,mukca_published}.rs` and of
//! the shipped configs they run (`configs/mukca-*.yaml`, `configs/ur10e-mcap.yaml`).

use std::path::Path;

/// The MUKCa placements of `../shared/data/mukca`, per robot (tests iterate over all of them).
const MUKCA_PLACEMENTS: [(&str, &[&str]); 2] = [
    ("panda_1", &["back-high", "front", "right"]),
    (
        "panda_2",
        &[
            "back_left",
            "back_right",
            "front_center",
            "front_left",
            "front_right",
            "high",
            "mid-high",
            "mid_left",
            "mid_right",
        ],
    ),
];

/// Files of `../shared/data` the `kincal_shared_data` tests read besides the placements.
const MUKCA_FILES: [&str; 2] = ["mukca/urdf/panda.urdf", "mukca/panda-link-masses.yaml"];

/// Files of `../shared/data` the `kincal_shared_ros2` tests read.
const ROS2_FILES: [&str; 2] = [
    "ros2/ur10e-probe-session.mcap",
    "ros2/ur10e-probe-session.mcap.truth.json",
];

fn all_files(files: &[String]) -> bool {
    let data = Path::new("../shared/data");
    files.iter().all(|f| data.join(f).is_file())
}

fn main() {
    println!("cargo::rustc-check-cfg=cfg(kincal_shared_data)");
    println!("cargo::rustc-check-cfg=cfg(kincal_shared_ros2)");
    println!("cargo::rustc-check-cfg=cfg(kincal_mukca_repo)");
    println!("cargo::rerun-if-changed=../shared/data");
    println!("cargo::rerun-if-env-changed=KINCAL_MUKCA_REPO");
    let mut mukca: Vec<String> = MUKCA_FILES.iter().map(|f| f.to_string()).collect();
    for (robot, places) in MUKCA_PLACEMENTS {
        for p in places {
            for h in ["hole_0.csv", "hole_1.csv"] {
                mukca.push(format!("mukca/{robot}/{p}/{h}"));
            }
        }
    }
    let ros2: Vec<String> = ROS2_FILES.iter().map(|f| f.to_string()).collect();
    // a file added to or removed from a directory of the lists reruns the check
    let mut dirs: Vec<std::path::PathBuf> = mukca
        .iter()
        .chain(&ros2)
        .filter_map(|f| {
            Path::new("../shared/data")
                .join(f)
                .parent()
                .map(Path::to_path_buf)
        })
        .filter(|d| d.is_dir())
        .collect();
    dirs.dedup();
    for d in dirs {
        println!("cargo::rerun-if-changed={}", d.display());
    }
    if all_files(&mukca) {
        println!("cargo::rustc-cfg=kincal_shared_data");
    }
    // a checkout of the MUKCa repository (more Pandas, their published calibrations):
    // tests/mukca_published.rs
    if std::env::var_os("KINCAL_MUKCA_REPO")
        .is_some_and(|p| Path::new(&p).join("calibrated_urdf").is_dir())
    {
        println!("cargo::rustc-cfg=kincal_mukca_repo");
    }
    if all_files(&ros2) {
        println!("cargo::rustc-cfg=kincal_shared_ros2");
    }
}
