//! `kincal._kincal`, the extension module of the Python package `kincal`: the kincal
//! library's runs (check, calibrate, simulate, plan, score, cross-validate), forward
//! kinematics and parameter Jacobians, with numpy arrays at the boundary. The pure-Python
//! package (`python/kincal/__init__.py`) turns DataFrames and dicts of columns into the tables
//! this module reads; every number comes from the library.

mod arrays;
mod cancel;
mod config;
mod errors;
mod robot;
mod runs;

use pyo3::prelude::*;

/// The module.
#[pymodule]
fn _kincal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("KincalError", py.get_type::<errors::KincalError>())?;
    m.add("ConfigError", py.get_type::<errors::ConfigError>())?;
    m.add("DataError", py.get_type::<errors::DataError>())?;
    m.add("ModelError", py.get_type::<errors::ModelError>())?;
    m.add("PluginError", py.get_type::<errors::PluginError>())?;
    m.add("SolveError", py.get_type::<errors::SolveError>())?;
    m.add("PoorFitError", py.get_type::<errors::PoorFitError>())?;
    m.add("OutputError", py.get_type::<errors::OutputError>())?;
    m.add_class::<robot::Robot>()?;
    m.add_function(wrap_pyfunction!(runs::check, m)?)?;
    m.add_function(wrap_pyfunction!(runs::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(runs::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(runs::plan, m)?)?;
    m.add_function(wrap_pyfunction!(runs::score, m)?)?;
    m.add_function(wrap_pyfunction!(runs::cross_validate, m)?)?;
    Ok(())
}
