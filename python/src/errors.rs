//! The exception hierarchy: `KincalError` and one subclass per kind of library error, each
//! with the message the CLI prints after `error: ` (the error and its causes, `: `-separated,
//! bounded as the CLI bounds it).

use kincal::RunError;
use kincal::publish::{PublishError, Rejection};
use pyo3::PyErr;
use pyo3::create_exception;
use pyo3::exceptions::PyException;

create_exception!(
    _kincal,
    KincalError,
    PyException,
    "Base of every kincal error."
);
create_exception!(
    _kincal,
    ConfigError,
    KincalError,
    "A run config (or spec) that cannot be used: the message names the file or `<dict>` and the key."
);
create_exception!(
    _kincal,
    DataError,
    KincalError,
    "Data that cannot be read: a CSV file, a recording or an array (wrong shape, dtype, NaN, unknown column); the message names the file or table, the line and the column."
);
create_exception!(
    _kincal,
    ModelError,
    KincalError,
    "A robot description (URDF, DH table, UR kinematics file) that cannot be used."
);
create_exception!(
    _kincal,
    PluginError,
    ConfigError,
    "A measurement plugin (`plugins:`) that cannot be loaded."
);
create_exception!(
    _kincal,
    SolveError,
    KincalError,
    "A calibration that must not be used (refused by the diagnostics, not converged): `result` holds it, its outputs went to `<out>.failed`."
);
create_exception!(
    _kincal,
    PoorFitError,
    SolveError,
    "A fit far beyond the measurement noise, not accepted (`accept_poor_fit=False`; the CLI's exit code 3)."
);
create_exception!(
    _kincal,
    OutputError,
    KincalError,
    "The outputs cannot be written: an output directory kincal cannot replace as a whole, a file that cannot be written."
);

/// The CLI's message of `e` (`main.rs`: the error and each cause whose text it does not
/// already contain, `: `-separated, then [`kincal::input::bound_message`]).
pub fn message(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        cause = c.source();
    }
    kincal::input::bound_message(&s)
}

/// A config error: a plugin's (`plugins: ...`) or the config's.
fn config_err(e: &kincal::config::ConfigError) -> PyErr {
    let m = message(e);
    match e {
        kincal::config::ConfigError::Invalid { message: inner, .. }
            if inner.starts_with("plugins: ") =>
        {
            PluginError::new_err(m)
        }
        _ => ConfigError::new_err(m),
    }
}

/// A run error as its exception.
pub fn run_err(e: RunError) -> PyErr {
    let m = message(&e);
    match &e {
        RunError::Config(c) => config_err(c),
        RunError::Model(_) => ModelError::new_err(m),
        RunError::Data(_) | RunError::Mcap(_) => DataError::new_err(m),
        RunError::Output(_) => OutputError::new_err(m),
        RunError::Other(_) => KincalError::new_err(m),
    }
}

/// A publishing error: a non-finite estimate is a solve error, the rest output errors.
pub fn publish_err(e: PublishError) -> PyErr {
    let m = message(&e);
    match e {
        PublishError::NonFinite { .. } => SolveError::new_err(m),
        _ => OutputError::new_err(m),
    }
}

/// A rejected calibration as its exception: the CLI's message when its outputs were written
/// (`written`), else what is wrong without the sentence about the files (none were written).
pub fn rejection_err(r: &Rejection, written: bool) -> PyErr {
    let m = if written {
        message(r)
    } else {
        let with = |head: String, poor: &Option<String>| match poor {
            Some(p) => format!("{head}\n{p}"),
            None => head,
        };
        match r {
            Rejection::Refused {
                reason, poor_fit, ..
            } => with(reason.clone(), poor_fit),
            Rejection::NotConverged {
                status, poor_fit, ..
            } => with(
                format!("the solve did not converge (status {status})"),
                poor_fit,
            ),
            Rejection::PoorFit { message, .. } => message.clone(),
        }
    };
    match r {
        Rejection::PoorFit { .. } => PoorFitError::new_err(m),
        _ => SolveError::new_err(m),
    }
}

/// Any other library error of kind `kind`.
pub fn other(kind: Kind, e: &(dyn std::error::Error + 'static)) -> PyErr {
    let m = message(e);
    match kind {
        Kind::Config => ConfigError::new_err(m),
        Kind::Model => ModelError::new_err(m),
        Kind::Output => OutputError::new_err(m),
    }
}

/// The kinds of [`other`].
#[derive(Debug, Clone, Copy)]
pub enum Kind {
    /// `ConfigError`.
    Config,
    /// `ModelError`.
    Model,
    /// `OutputError`.
    Output,
}
