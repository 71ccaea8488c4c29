//! `joint-harmonics`: periodic joint errors (gear or encoder eccentricity), a
//! [`ModelExtension`]: `dq_j = sum_k a_jk sin(k q_j) + b_jk cos(k q_j)` for the chosen joints
//! and orders, the parameters `<name>.<joint>.sin<k>` and `<name>.<joint>.cos<k>` (rad).
//!
//! Identifiability is the host's analysis of their Jacobian columns: a joint the data hardly
//! move cannot separate `cos(k q)` from its zero offset, and orders above what the spread of
//! the readings resolves come out as dependent or weak, with the reason in the report.
//!
//! Config block (under `measurements:`):
//! ```yaml
//! - name: harmonics
//!   type: joint-harmonics
//!   joints: [shoulder_lift_joint, elbow_joint]   # default: every revolute joint
//!   orders: [1, 2]                               # default: [1]
//! ```
#![warn(missing_docs)]

use kincal_plugin_sdk::extension::revolute_joints;
use kincal_plugin_sdk::{
    ExtensionOutput, ExtensionRows, ModelExtension, ModelExtensionFactory, ModelInfo, ParamSpec,
    PluginError, Unit,
};

/// The type name.
pub const TYPE_NAME: &str = "joint-harmonics";

/// Highest order accepted.
pub const MAX_ORDER: u32 = 64;

/// The configured extension.
#[derive(Debug, Clone)]
pub struct JointHarmonics {
    joints: Vec<(usize, String)>,
    orders: Vec<u32>,
}

impl ModelExtension for JointHarmonics {
    fn own_params(&self) -> Vec<ParamSpec> {
        let mut out = Vec::new();
        for (_, j) in &self.joints {
            for k in &self.orders {
                for f in ["sin", "cos"] {
                    out.push(ParamSpec {
                        name: format!("{j}.{f}{k}"),
                        unit: Unit::Radian,
                        nominal: 0.0,
                        bounds: None,
                    });
                }
            }
        }
        out
    }

    fn has_jac_q(&self) -> bool {
        true
    }

    fn correct(
        &self,
        rows: &ExtensionRows<'_>,
        own: &[f64],
        out: ExtensionOutput<'_>,
    ) -> Result<(), PluginError> {
        let nj = rows.n_joints;
        let ne = own.len();
        if ne != 2 * self.joints.len() * self.orders.len() || rows.q.len() != rows.rows * nj {
            return Err(PluginError::Other(format!(
                "joint-harmonics: {} parameters, {} joint values for {} rows",
                ne,
                rows.q.len(),
                rows.rows
            )));
        }
        let cells = rows.rows * nj;
        if out.dq.len() != cells
            || out.jac_own.as_ref().is_some_and(|j| j.len() != cells * ne)
            || out.jac_q.as_ref().is_some_and(|j| j.len() != cells * nj)
        {
            return Err(PluginError::Other(format!(
                "joint-harmonics: output buffers do not fit {} rows of {nj} joints",
                rows.rows
            )));
        }
        let top = self.orders.iter().copied().max().unwrap_or(0) as usize;
        // sin(k q), cos(k q) for k = 0..=top by the angle-addition recurrence from one
        // `sin_cos` per joint (error of a few ulps per order)
        let mut sk = vec![0.0; top + 1];
        let mut ck = vec![1.0; top + 1];
        let ExtensionOutput {
            dq,
            mut jac_own,
            mut jac_q,
        } = out;
        for r in 0..rows.rows {
            let mut p = 0;
            for &(j, _) in &self.joints {
                let qj = rows.q[r * nj + j];
                if top >= 1 {
                    let (s1, c1) = qj.sin_cos();
                    (sk[1], ck[1]) = (s1, c1);
                    for k in 2..=top {
                        sk[k] = sk[k - 1] * c1 + ck[k - 1] * s1;
                        ck[k] = ck[k - 1] * c1 - sk[k - 1] * s1;
                    }
                }
                let at = r * nj + j;
                let mut d = dq[at];
                let mut jo = jac_own
                    .as_deref_mut()
                    .map(|jo| &mut jo[at * ne..(at + 1) * ne]);
                let mut jq = jac_q.as_deref_mut().map(|jq| &mut jq[at * nj + j]);
                for &k in &self.orders {
                    let (s, c) = (sk[k as usize], ck[k as usize]);
                    let (a, b) = (own[p], own[p + 1]);
                    d += a * s + b * c;
                    if let Some(jo) = jo.as_deref_mut() {
                        jo[p] = s;
                        jo[p + 1] = c;
                    }
                    if let Some(jq) = jq.as_deref_mut() {
                        *jq += f64::from(k) * (a * c - b * s);
                    }
                    p += 2;
                }
                dq[at] = d;
            }
        }
        Ok(())
    }
}

/// Factory of the `joint-harmonics` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct JointHarmonicsFactory;

impl ModelExtensionFactory for JointHarmonicsFactory {
    fn type_name(&self) -> &str {
        TYPE_NAME
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &["apply_to", "joints", "orders"]
    }

    fn parameters(&self) -> &[&str] {
        &["<joint>.sin<k>", "<joint>.cos<k>"]
    }

    fn create(
        &self,
        config: &serde_json::Value,
        model: &ModelInfo,
    ) -> Result<Box<dyn ModelExtension>, PluginError> {
        let (names, idx) = revolute_joints(config, model, "harmonics")?;
        let orders = match config.get("orders") {
            None | Some(serde_json::Value::Null) => vec![1],
            Some(serde_json::Value::Array(a)) if !a.is_empty() => a
                .iter()
                .map(|v| {
                    v.as_u64()
                        .filter(|k| (1..=u64::from(MAX_ORDER)).contains(k))
                        .map(|k| k as u32)
                        .ok_or_else(|| {
                            PluginError::Config(format!(
                                "`orders` must list integers 1..={MAX_ORDER}, got {v}"
                            ))
                        })
                })
                .collect::<Result<Vec<_>, _>>()?,
            Some(v) => {
                return Err(PluginError::Config(format!(
                    "`orders` must be a non-empty list of integers, got {v}"
                )));
            }
        };
        let mut sorted = orders.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != orders.len() {
            return Err(PluginError::Config("`orders` repeats an order".into()));
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(n) = names.iter().find(|n| !seen.insert(*n)) {
            return Err(PluginError::Config(format!("`joints` repeats `{n}`")));
        }
        Ok(Box::new(JointHarmonics {
            joints: idx.into_iter().zip(names).collect(),
            orders,
        }))
    }
}
