//! Tells the tests whether the reference data set `../shared/data` is beside the project, so
//! that tests needing it are reported as *ignored* (visible in `cargo test`) when it is absent
//! instead of passing silently; likewise a MUKCa repository checkout named by
//! `KINCAL_MUKCA_REPO`.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(kincal_shared_data)");
    println!("cargo::rustc-check-cfg=cfg(kincal_shared_ros2)");
    println!("cargo::rustc-check-cfg=cfg(kincal_mukca_repo)");
    println!("cargo::rerun-if-changed=../shared/data");
    println!("cargo::rerun-if-env-changed=KINCAL_MUKCA_REPO");
    if std::path::Path::new("../shared/data/mukca/panda_1/front/hole_0.csv").exists() {
        println!("cargo::rustc-cfg=kincal_shared_data");
    }
    // a checkout of the MUKCa repository (more Pandas, their published calibrations):
    // tests/mukca_published.rs
    if std::env::var_os("KINCAL_MUKCA_REPO")
        .is_some_and(|p| std::path::Path::new(&p).join("calibrated_urdf").is_dir())
    {
        println!("cargo::rustc-cfg=kincal_mukca_repo");
    }
    if std::path::Path::new("../shared/data/ros2/ur10e-probe-session.mcap").exists() {
        println!("cargo::rustc-cfg=kincal_shared_ros2");
    }
}
