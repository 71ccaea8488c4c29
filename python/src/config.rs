//! The run config of a Python call: a path (read as `kincal calibrate` reads it) or a dict
//! of the YAML's schema (rendered as YAML and parsed by the same strict reader, named
//! `<dict>` in messages, its relative paths against `base_dir` or the working directory),
//! with the in-memory tables the package made of its arrays.

use crate::arrays::table_csv;
use crate::errors::{ConfigError, run_err};
use kincal::config::Config;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use serde_yaml::Value;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A table of a config dict: its name (what the block's `file:` says) and columns.
pub type TableArg<'py> = (String, Vec<(String, Bound<'py, PyAny>)>);

/// The config of `obj` (a path or a dict), quiet (no progress drawn), with `tables`.
pub fn load(
    obj: &Bound<'_, PyAny>,
    base_dir: Option<PathBuf>,
    tables: Vec<TableArg<'_>>,
) -> PyResult<Config> {
    let mut cfg = if obj.is_instance_of::<PyDict>() {
        let value = to_yaml(obj, "")?;
        let text = serde_yaml::to_string(&value)
            .map_err(|e| ConfigError::new_err(format!("<dict>: {e}")))?;
        let dir = base_dir.unwrap_or_else(|| PathBuf::from("."));
        Config::parse(&text, Path::new("<dict>"), &dir).map_err(|e| run_err(e.into()))?
    } else {
        let path: PathBuf = obj.extract().map_err(|_| {
            ConfigError::new_err(format!("config: a path or a dict, not {}", type_name(obj)))
        })?;
        Config::load(&path).map_err(|e| run_err(e.into()))?
    };
    cfg.quiet = true;
    for (name, columns) in tables {
        let bytes = table_csv(&name, &columns)?;
        cfg.tables.0.insert(name, Arc::new(bytes));
    }
    Ok(cfg)
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// A dict / list / scalar as a YAML value; `at` is the key path for messages.
fn to_yaml(obj: &Bound<'_, PyAny>, at: &str) -> PyResult<Value> {
    let key = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    if obj.is_none() {
        return Ok(Value::Null);
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(Value::Bool(obj.extract()?));
    }
    if obj.is_instance_of::<PyInt>() {
        return match obj.extract::<i64>() {
            Ok(i) => Ok(Value::Number(i.into())),
            Err(_) => Ok(Value::Number(obj.extract::<f64>()?.into())),
        };
    }
    if obj.is_instance_of::<PyFloat>() {
        return Ok(Value::Number(obj.extract::<f64>()?.into()));
    }
    if obj.is_instance_of::<PyString>() {
        return Ok(Value::String(obj.extract()?));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut m = serde_yaml::Mapping::new();
        for (k, v) in d.iter() {
            let Ok(k) = k.extract::<String>() else {
                return Err(ConfigError::new_err(format!(
                    "<dict>: {}: key {} is not a str",
                    if at.is_empty() { "document" } else { at },
                    k.repr()?
                )));
            };
            let v = to_yaml(&v, &key(&k))?;
            m.insert(Value::String(k), v);
        }
        return Ok(Value::Mapping(m));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let mut out = Vec::new();
        for (i, v) in obj.try_iter()?.enumerate() {
            out.push(to_yaml(&v?, &format!("{at}[{i}]"))?);
        }
        return Ok(Value::Sequence(out));
    }
    if let Ok(p) = obj.extract::<PathBuf>() {
        return Ok(Value::String(p.display().to_string()));
    }
    // numpy scalars (0-d): their Python value; an array is no config value
    let ndim: Option<usize> = obj.getattr("ndim").ok().and_then(|n| n.extract().ok());
    if ndim == Some(0) && obj.hasattr("item")? {
        return to_yaml(&obj.call_method0("item")?, at);
    }
    Err(ConfigError::new_err(format!(
        "<dict>: {}: a {} is not a config value (str, number, bool, None, list, dict, path)",
        if at.is_empty() { "document" } else { at },
        type_name(obj)
    )))
}
