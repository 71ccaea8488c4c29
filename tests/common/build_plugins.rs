//! Build plugin `cdylib`s of the workspace from a test or bench, into a separate target
//! directory under `target/` (no lock contention with the running `cargo test`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The plugin crates used by the tests: the example and the faulty fixtures.
pub const TEST_PLUGINS: &[&str] = &[
    "kincal-plane-contact",
    "kincal-test-no-entry",
    "kincal-test-wrong-abi",
    "kincal-test-panics",
];

/// Build `packages` into `target/<dir>` (release or the dev profile); returns the output
/// directory of the libraries. Panics with cargo's output on failure.
pub fn build(packages: &[&str], release: bool, dir: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let target = root.join("target").join(dir);
    let mut cmd = Command::new(env!("CARGO"));
    cmd.current_dir(root)
        .args(["build", "--quiet", "--target-dir"])
        .arg(&target);
    if release {
        cmd.arg("--release");
    }
    for p in packages {
        cmd.args(["-p", p]);
    }
    let out = cmd.output().expect("cargo can be run");
    assert!(
        out.status.success(),
        "building {packages:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    target.join(if release { "release" } else { "debug" })
}

/// The test plugins, built once per test binary (dev profile, `target/plugin-tests`).
pub fn test_plugins_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| build(TEST_PLUGINS, false, "plugin-tests"))
}

/// File name of the cdylib of crate `name` in `dir` (`libkincal_x.so`, `kincal_x.dll`, ...).
pub fn lib_file(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!(
        "{}{}{}",
        std::env::consts::DLL_PREFIX,
        name.replace('-', "_"),
        std::env::consts::DLL_SUFFIX
    ))
}
