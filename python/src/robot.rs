//! `Robot`: a serial chain from a URDF or a DH table, its forward kinematics (flange poses,
//! tool points) and parameter Jacobians, all through `kincal::kinematics` (the prepared
//! model of the calibration, the same code as the criterion benchmark `fk_pose`).

use crate::arrays::joint_rows;
use crate::errors::{DataError, Kind, other};
use kincal::kinematics::{KinematicModel, Prepared};
use kincal::model::{Chain, DhModel, urdf};
use numpy::{PyArray2, PyArray3, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use std::path::PathBuf;

/// A robot model: joints, limits, forward kinematics and parameter Jacobians.
#[pyclass(module = "kincal._kincal", frozen)]
pub struct Robot {
    chain: Chain,
    dh: Option<DhModel>,
    /// The FK model: the DH error model of a DH table, else the complete model of the chain.
    model: KinematicModel,
    /// `model` prepared at its nominal parameters with the TCP at the flange origin.
    flange: Prepared,
}

impl Robot {
    /// The robot of a chain (and the DH table it came from, if any).
    pub fn new(chain: Chain, dh: Option<DhModel>) -> Robot {
        let model = match &dh {
            Some(d) => KinematicModel::from_dh(d),
            None => KinematicModel::full(&chain),
        };
        let flange = model.prepare(&with_tool(&model, [0.0; 3]));
        Robot {
            chain,
            dh,
            model,
            flange,
        }
    }

    fn tool_default(&self) -> [f64; 3] {
        let p = self.model.params.nominals();
        self.model.tool_params.map(|k| p[k])
    }
}

/// The nominal parameters of `model` with the TCP `tool` (m, flange frame).
fn with_tool(model: &KinematicModel, tool: [f64; 3]) -> Vec<f64> {
    let mut p = model.params.nominals();
    for (k, v) in model.tool_params.iter().zip(tool) {
        p[*k] = v;
    }
    p
}

#[pymethods]
impl Robot {
    /// A URDF's chain between the links `base` and `tip` (defaults: the root link and the only
    /// leaf). `path_or_text`: a file path (a `.xacro` is expanded by the `xacro` command) or
    /// the URDF text itself (anything starting with `<`).
    #[staticmethod]
    #[pyo3(signature = (path_or_text, base=None, tip=None))]
    fn from_urdf(
        path_or_text: &Bound<'_, PyAny>,
        base: Option<&str>,
        tip: Option<&str>,
    ) -> PyResult<Robot> {
        let text: Option<String> = path_or_text
            .extract::<String>()
            .ok()
            .filter(|s| s.trim_start().starts_with('<'));
        let src = match text {
            Some(t) => urdf::parse_urdf(&t, "<urdf text>", base, tip),
            None => {
                let path: PathBuf = path_or_text.extract()?;
                urdf::load_urdf(&path, base, tip)
            }
        }
        .map_err(|e| other(Kind::Model, &e))?;
        Ok(Robot::new(src.chain, None))
    }

    /// A DH table (`*.dh.yaml`, DESIGN.md).
    #[staticmethod]
    fn from_dh(path: PathBuf) -> PyResult<Robot> {
        let dh = DhModel::load(&path).map_err(|e| other(Kind::Model, &e))?;
        Ok(Robot::new(dh.to_chain(), Some(dh)))
    }

    /// The robot's name.
    #[getter]
    fn name(&self) -> String {
        self.chain.name.clone()
    }

    /// Joint names in chain order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.model.joint_names.clone()
    }

    /// Joint limits `(lower, upper)` per joint (rad or m; `None` where the model has none).
    #[getter]
    fn limits(&self) -> Vec<(Option<f64>, Option<f64>)> {
        self.model.limits.clone()
    }

    /// The TCP of the model file (m, flange frame), or `None`.
    #[getter]
    fn tool(&self) -> Option<[f64; 3]> {
        self.chain.tool.map(|t| [t.x, t.y, t.z])
    }

    /// Flange poses: `q` one joint vector `(n,)` -> `(4, 4)`, or `(N, n)` -> `(N, 4, 4)`
    /// homogeneous transforms of the tip link (DH: the last frame) in the base frame (m).
    fn fk<'py>(&self, py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.dof();
        let (q, one) = joint_rows(q, "q", n, &self.model.joint_names)?;
        let rows = q.shape()[0];
        let out = PyArray3::<f64>::zeros(py, [rows, 4, 4], false);
        {
            let qs = q.as_slice()?;
            let mut w = out.readwrite();
            let o = w.as_slice_mut()?;
            let prep = &self.flange;
            py.detach(|| {
                for (qi, oi) in qs.chunks_exact(n.max(1)).zip(o.chunks_exact_mut(16)) {
                    let p = prep.pose(qi);
                    for r in 0..3 {
                        for c in 0..3 {
                            oi[4 * r + c] = p.rotation[(r, c)];
                        }
                        oi[4 * r + 3] = p.position[r];
                    }
                    oi[15] = 1.0;
                }
            });
        }
        if one {
            return out.call_method1("reshape", (4, 4));
        }
        Ok(out.into_any())
    }

    /// Tool points (m, base frame) at `q` (`(n,)` -> `(3,)`, `(N, n)` -> `(N, 3)`) for the TCP
    /// `tool` (m, flange frame; default: the model file's TCP, else the flange origin).
    #[pyo3(signature = (q, tool=None))]
    fn tip<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        tool: Option<[f64; 3]>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.dof();
        let tool = tool.unwrap_or_else(|| self.tool_default());
        if let Some(v) = tool.iter().find(|v| !v.is_finite()) {
            return Err(DataError::new_err(format!(
                "tool: {v} is not a finite number"
            )));
        }
        let (q, one) = joint_rows(q, "q", n, &self.model.joint_names)?;
        let prep = self.model.prepare(&with_tool(&self.model, tool));
        let rows = q.shape()[0];
        let out = PyArray2::<f64>::zeros(py, [rows, 3], false);
        {
            let qs = q.as_slice()?;
            let mut w = out.readwrite();
            let o = w.as_slice_mut()?;
            py.detach(|| {
                for (qi, oi) in qs.chunks_exact(n.max(1)).zip(o.chunks_exact_mut(3)) {
                    let p = prep.pose(qi).position;
                    oi.copy_from_slice(&[p.x, p.y, p.z]);
                }
            });
        }
        if one {
            return out.call_method1("reshape", (3,));
        }
        Ok(out.into_any())
    }

    /// The parameter Jacobian of the tool point and orientation at `q`: `(J, names)` with `J`
    /// of shape `(N, 6, P)` (`(6, P)` for one `q`): rows 0-2 d(tool point)/d(parameter), rows
    /// 3-5 the rotation's (base frame, rad per unit); `names` the `P` parameters of the error
    /// model (`dh`: `<joint>.theta|d|a|alpha` and `tool.x|y|z`; `full`: `base.*`,
    /// `<joint>.x|y|z|roll|pitch|yaw|offset`, `tool.*`), at their nominal values with the
    /// TCP `tool` (default: the model's).
    #[pyo3(signature = (q, model="dh", tool=None))]
    fn parameter_jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        model: &str,
        tool: Option<[f64; 3]>,
    ) -> PyResult<(Bound<'py, PyAny>, Vec<String>)> {
        let m = match (model, &self.dh) {
            ("dh", Some(d)) => KinematicModel::from_dh(d),
            ("dh", None) => {
                KinematicModel::dh_of_chain(&self.chain).map_err(|e| other(Kind::Model, &e))?
            }
            ("full", _) => KinematicModel::full(&self.chain),
            (m, _) => {
                return Err(crate::errors::ConfigError::new_err(format!(
                    "model: unknown `{m}` (use dh or full)"
                )));
            }
        };
        let n = m.dof();
        let tool = tool.unwrap_or_else(|| self.tool_default());
        let (q, one) = joint_rows(q, "q", n, &m.joint_names)?;
        let np = m.n_params();
        let prep = m.prepare(&with_tool(&m, tool));
        let rows = q.shape()[0];
        let out = PyArray3::<f64>::zeros(py, [rows, 6, np], false);
        {
            let qs = q.as_slice()?;
            let mut w = out.readwrite();
            let o = w.as_slice_mut()?;
            py.detach(|| {
                for (qi, oi) in qs
                    .chunks_exact(n.max(1))
                    .zip(o.chunks_exact_mut((6 * np).max(1)))
                {
                    let (dpos, drot) = oi.split_at_mut(3 * np);
                    prep.pose_jacobian(qi, dpos, drot, &mut [], &mut []);
                }
            });
        }
        let names = m.params.params.iter().map(|p| p.name.clone()).collect();
        let j = if one {
            out.call_method1("reshape", (6, np))?
        } else {
            out.into_any()
        };
        Ok((j, names))
    }

    /// The robot as URDF text.
    fn to_urdf(&self) -> String {
        urdf::chain_to_urdf(&self.chain, &self.chain.name)
    }

    /// The DH table (YAML text) of a robot read from one, else `None`.
    fn to_dh(&self) -> Option<String> {
        self.dh.as_ref().map(DhModel::to_yaml)
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot({:?}, {} joints: {})",
            self.chain.name,
            self.model.dof(),
            self.model.joint_names.join(", ")
        )
    }
}
