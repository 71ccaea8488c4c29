//! Test fixture: a third-party model extension (`harmonics-cdylib`), the built-in
//! joint-harmonics behind the C ABI; `fault: panic` panics in `correct`, `fault: nan` returns
//! non-finite corrections, `fault: names` reports duplicate parameter names, `fault: load:NAME`
//! refuses the rows of measurement (or held-out set) `NAME`.

use kincal_joint_harmonics::JointHarmonicsFactory;
use kincal_plugin_sdk::{
    ExtensionOutput, ExtensionRows, ModelExtension, ModelExtensionFactory, ModelInfo, ParamSpec,
    PluginError,
};

/// The factory.
#[derive(Debug, Default, Clone, Copy)]
pub struct Factory;

struct Faulty {
    inner: Box<dyn ModelExtension>,
    fault: String,
}

impl ModelExtension for Faulty {
    fn own_params(&self) -> Vec<ParamSpec> {
        let mut p = self.inner.own_params();
        if self.fault == "names" && p.len() > 1 {
            p[1].name = p[0].name.clone();
        }
        p
    }
    fn has_jac_q(&self) -> bool {
        self.inner.has_jac_q()
    }
    fn load(
        &self,
        measurement: &str,
        series: &str,
        payload: Option<f64>,
    ) -> Result<f64, PluginError> {
        if self.fault.strip_prefix("load:") == Some(measurement) {
            return Err(PluginError::Data(format!(
                "harmonics-cdylib: no load for `{measurement}` (deliberate)"
            )));
        }
        self.inner.load(measurement, series, payload)
    }
    fn correct(
        &self,
        rows: &ExtensionRows<'_>,
        own: &[f64],
        out: ExtensionOutput<'_>,
    ) -> Result<(), PluginError> {
        match self.fault.as_str() {
            "panic" => panic!("harmonics-cdylib: deliberate panic"),
            "nan" => {
                out.dq.iter_mut().for_each(|v| *v = f64::NAN);
                Ok(())
            }
            _ => self.inner.correct(rows, own, out),
        }
    }
}

impl ModelExtensionFactory for Factory {
    fn type_name(&self) -> &str {
        "harmonics-cdylib"
    }
    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }
    fn config_keys(&self) -> &[&str] {
        &["apply_to", "joints", "orders", "fault"]
    }
    fn create(
        &self,
        config: &serde_json::Value,
        model: &ModelInfo,
    ) -> Result<Box<dyn ModelExtension>, PluginError> {
        let mut c = config.clone();
        let fault = c
            .as_object_mut()
            .and_then(|o| o.remove("fault"))
            .and_then(|f| f.as_str().map(str::to_string))
            .unwrap_or_default();
        Ok(Box::new(Faulty {
            inner: JointHarmonicsFactory.create(&c, model)?,
            fault,
        }))
    }
}

kincal_plugin_sdk::export_plugin!(extension: Factory);
