//! The commands of the binary, one module each: its clap arguments and a `run` that calls the
//! library and prints (tables, messages, `--json`); decisions are the library's.

pub mod calibrate;
pub mod check;
pub mod compensate;
pub mod convert;
pub mod cross_validate;
pub mod plan;
pub mod plugins;
pub mod score;
pub mod simulate;
pub mod validate;

use kincal::calibrate::{Run, RunError};
use kincal::config::{Config, ConfigError};
use std::path::Path;

/// The options every command takes.
pub struct Globals {
    /// `--quiet`: only warnings and errors, on stderr.
    pub quiet: bool,
    /// `--json`: a machine-readable summary on stdout.
    pub json: bool,
}

/// Load a run config; `quiet` ([`Config::quiet`]): no progress drawn while loading.
pub fn load_config(path: &Path, quiet: bool) -> Result<Config, ConfigError> {
    let mut cfg = Config::load(path)?;
    cfg.quiet = quiet;
    Ok(cfg)
}

/// [`kincal::calibrate::prepare`] with [`Config::quiet`] set.
pub fn prepare(path: &Path, out: Option<&Path>, quiet: bool) -> Result<Run, RunError> {
    kincal::calibrate::prepare_config(load_config(path, quiet)?, out)
}

/// [`kincal::select::prepare`] (the model chosen first under `model: auto`, the default) with
/// [`Config::quiet`] set.
pub fn prepare_selected(path: &Path, out: Option<&Path>, quiet: bool) -> Result<Run, RunError> {
    kincal::select::prepare(load_config(path, quiet)?, out)
}

/// The run's loading warnings on stderr (what `--quiet` and `--json` still show).
pub fn print_warnings(run: &Run) {
    for w in &run.warnings {
        eprintln!("warning: {w}");
    }
}
