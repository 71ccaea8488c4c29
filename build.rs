//! Tells the tests whether the reference data set `../shared/data` is beside the project, so
//! that tests needing it are reported as *ignored* (visible in `cargo test`) when it is absent
//! instead of passing silently; likewise a MUKCa repository checkout named by
//! `KINCAL_MUKCA_REPO`, and a headless Chromium for the browser tests of
//! `tests/report_html.rs` (`cfg(kincal_chromium)`, its path in `KINCAL_CHROMIUM_BIN`).
//!
//! A cfg is set only when *every* file its gated tests read is there (a partial copy of
//! `../shared/data` reports the tests ignored, it does not fail them): the lists below are the
//! files of `tests/{mukca,elastostatic,crossval,data_csv,plan,score,mukca_published}.rs` and of
//! the shipped configs they run (`configs/mukca-*.yaml`, `configs/ur10e-mcap.yaml`).

use std::path::{Path, PathBuf};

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

/// The Chromium the browser tests run: `KINCAL_CHROMIUM` if set (empty: none), else the first
/// of `chromium`, `chromium-browser`, `google-chrome` on `PATH`. Reruns when `KINCAL_CHROMIUM`
/// changes, when the binary found changes, and, while none is found, when a `PATH` directory
/// changes (a Chromium installed later is picked up by the next build; relative entries such as
/// `.` are skipped, they would rerun it on every edit). `PATH` itself is not watched: a
/// different `PATH` would rebuild the library for nothing.
fn chromium() -> Option<PathBuf> {
    println!("cargo::rerun-if-env-changed=KINCAL_CHROMIUM");
    if let Some(chosen) = std::env::var_os("KINCAL_CHROMIUM") {
        let path = PathBuf::from(chosen);
        if path.as_os_str().is_empty() {
            return None;
        }
        if !path.is_file() {
            println!(
                "cargo::warning=KINCAL_CHROMIUM={} is not a file: the browser tests are ignored",
                path.display()
            );
            return None;
        }
        println!("cargo::rerun-if-changed={}", path.display());
        return Some(path);
    }
    let dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|p| {
            std::env::split_paths(&p)
                .filter(|d| d.is_absolute() && d.is_dir())
                .collect()
        })
        .unwrap_or_default();
    let found = ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .flat_map(|name| dirs.iter().map(move |d| d.join(name)))
        .find(|p| p.is_file());
    match &found {
        Some(path) => println!("cargo::rerun-if-changed={}", path.display()),
        None => {
            for d in &dirs {
                println!("cargo::rerun-if-changed={}", d.display());
            }
        }
    }
    found
}

fn main() {
    println!("cargo::rustc-check-cfg=cfg(kincal_chromium)");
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
    let mut dirs: Vec<PathBuf> = mukca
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
    if let Some(path) = chromium() {
        println!("cargo::rustc-cfg=kincal_chromium");
        println!("cargo::rustc-env=KINCAL_CHROMIUM_BIN={}", path.display());
    }
}
