//! Tells the tests whether the reference data set `../shared/data` is beside the project, so
//! that tests needing it are reported as *ignored* (visible in `cargo test`) when it is absent
//! instead of passing silently.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(kincal_shared_data)");
    println!("cargo::rustc-check-cfg=cfg(kincal_shared_ros2)");
    println!("cargo::rerun-if-changed=../shared/data");
    if std::path::Path::new("../shared/data/mukca/panda_1/front/hole_0.csv").exists() {
        println!("cargo::rustc-cfg=kincal_shared_data");
    }
    if std::path::Path::new("../shared/data/ros2/ur10e-probe-session.mcap").exists() {
        println!("cargo::rustc-cfg=kincal_shared_ros2");
    }
}
