//! numpy at the boundary: joint arrays checked (dtype, shape, finite) with messages naming
//! the argument, and the tables of a config dict written as the CSV text the library reads.

use crate::errors::DataError;
use numpy::{PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// `obj` as an `(N, n)` float64 array (a 1-D one is one row: the flag says so): integer and
/// float dtypes are taken, anything else (strings, complex, objects, booleans) is a
/// `DataError` naming `what`, as are a wrong number of columns and a non-finite value.
pub fn joint_rows<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    n: usize,
    joints: &[String],
) -> PyResult<(PyReadonlyArray2<'py, f64>, bool)> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| DataError::new_err(format!("{what}: not an array of numbers ({e})")))?;
    let dtype = arr.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        return Err(DataError::new_err(format!(
            "{what}: dtype {} is not a real number type (float or integer)",
            dtype.str()?
        )));
    }
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    let one = ndim == 1;
    let arr = match ndim {
        1 => arr.call_method1("reshape", (1, -1))?,
        2 => arr,
        _ => {
            return Err(DataError::new_err(format!(
                "{what}: shape {} is not (n,) or (N, n) joint values",
                arr.getattr("shape")?.str()?
            )));
        }
    };
    let arr = np.call_method1("ascontiguousarray", (arr, "float64"))?;
    let a: PyReadonlyArray2<'py, f64> = arr.extract()?;
    let cols = a.shape()[1];
    if cols != n {
        return Err(DataError::new_err(format!(
            "{what}: {cols} values per row, the robot has {n} joints ({})",
            joints.join(", ")
        )));
    }
    if let Some(k) = a.as_slice()?.iter().position(|v| !v.is_finite()) {
        let (i, j) = (k / n.max(1), k % n.max(1));
        let at = if one {
            format!("{what}[{j}]")
        } else {
            format!("{what}[{i}, {j}]")
        };
        return Err(DataError::new_err(format!(
            "{at} (`{}`): {} is not a finite number",
            joints[j],
            a.as_slice()?[k]
        )));
    }
    Ok((a, one))
}

/// The CSV text of a table given as columns: `(name, values)` with values a 1-D float64
/// array or a list of labels (str). Numbers are written in Rust's shortest round-trip form,
/// so the reader parses back the same bits; labels are quoted where CSV needs it.
pub fn table_csv(name: &str, columns: &[(String, Bound<'_, PyAny>)]) -> PyResult<Vec<u8>> {
    enum Col<'py> {
        Num(PyReadonlyArray1Ref<'py>),
        Text(Vec<String>),
    }
    type PyReadonlyArray1Ref<'py> = numpy::PyReadonlyArray1<'py, f64>;
    let mut cols = Vec::with_capacity(columns.len());
    let mut rows: Option<usize> = None;
    for (c, v) in columns {
        let col = if let Ok(a) = v.extract::<PyReadonlyArray1Ref>() {
            Col::Num(a)
        } else if let Ok(list) = v.extract::<Vec<String>>() {
            Col::Text(list)
        } else {
            return Err(DataError::new_err(format!(
                "{name}: column `{c}` must be float64 numbers or str labels"
            )));
        };
        let len = match &col {
            Col::Num(a) => a.len(),
            Col::Text(t) => t.len(),
        };
        match rows {
            Some(r) if r != len => {
                return Err(DataError::new_err(format!(
                    "{name}: column `{c}` has {len} rows, the columns before it {r}"
                )));
            }
            _ => rows = Some(len),
        }
        cols.push(col);
    }
    let rows = rows.unwrap_or(0);
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::with_capacity(rows * columns.len() * 20 + 64));
    let csv_err = |e: csv::Error| DataError::new_err(format!("{name}: {e}"));
    w.write_record(columns.iter().map(|(c, _)| c.as_str()))
        .map_err(csv_err)?;
    let nums: Vec<Option<&[f64]>> = cols
        .iter()
        .map(|c| match c {
            Col::Num(a) => a.as_slice().ok(),
            Col::Text(_) => None,
        })
        .collect();
    let mut field = String::new();
    for i in 0..rows {
        for (k, c) in cols.iter().enumerate() {
            field.clear();
            match (c, nums[k]) {
                (Col::Num(_), Some(s)) => write_num(&mut field, s[i]),
                (Col::Num(a), None) => write_num(&mut field, *a.get(i).unwrap_or(&f64::NAN)),
                (Col::Text(t), _) => field.push_str(&t[i]),
            }
            w.write_field(&field).map_err(csv_err)?;
        }
        w.write_record(None::<&[u8]>).map_err(csv_err)?;
    }
    w.into_inner()
        .map_err(|e| DataError::new_err(format!("{name}: {e}")))
}

/// `v` as the CSV reader takes it back bit for bit (`{:?}`: shortest round trip).
fn write_num(out: &mut String, v: f64) {
    use std::fmt::Write as _;
    let _ = write!(out, "{v:?}");
}
