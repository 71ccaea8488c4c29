//! The plugin `cdylib`s used by tests and benches. They are dev-dependencies of `kincal`, so the
//! `cargo test` / `cargo bench` that builds the test binary has already built them, with the same
//! profile, into the same target directory (`CARGO_TARGET_DIR` respected): no nested cargo run.
//! They are found from the running binary's own path, `<target>/<profile>/deps/<test>-<hash>`.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The plugin crates used by the tests: the example and the faulty fixtures.
pub const TEST_PLUGINS: &[&str] = &[
    "kincal-plane-contact",
    "kincal-test-no-entry",
    "kincal-test-wrong-abi",
    "kincal-test-panics",
    "kincal-test-harmonics-cdylib",
    "kincal-test-old-minor",
];

/// `<target>/<profile>/deps`, where cargo puts the running test binary and the cdylibs of its
/// dependencies.
pub fn deps_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary knows its path");
    exe.parent()
        .expect("the test binary lives in <target>/<profile>/deps")
        .to_path_buf()
}

/// A directory holding exactly the test plugins (copied from [`deps_dir`] into
/// `<target>/<profile>/plugin-tests`, once per test binary), so it can serve as
/// `KINCAL_PLUGIN_PATH` without the proc-macro libraries that share `deps/`.
pub fn test_plugins_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let deps = deps_dir();
        let dir = deps
            .parent()
            .expect("<target>/<profile>")
            .join("plugin-tests");
        std::fs::create_dir_all(&dir).expect("create <target>/<profile>/plugin-tests");
        for name in TEST_PLUGINS {
            let from = lib_file(&deps, name);
            assert!(
                from.is_file(),
                "{} is missing: {name} is a dev-dependency of kincal, so `cargo test` builds it; \
                 run the tests through cargo",
                from.display()
            );
            let to = lib_file(&dir, name);
            // copy then rename: a library another process has loaded is never overwritten in place
            let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
            std::fs::copy(&from, &tmp).expect("copy a test plugin");
            std::fs::rename(&tmp, &to).expect("move a test plugin into place");
        }
        dir
    })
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
