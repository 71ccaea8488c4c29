//! Test fixture: what a plugin built against ABI 1.0 exports — the 1.0 function table only
//! (`struct_size` of 1.0, minor 0), although its measurement (type `old-minor`, residual
//! `z` of every tool point minus an own offset) declares blocks. A host of 1.2 must load it,
//! never read past its table, and evaluate it whole.

use kincal_plugin_sdk::abi::{Exports, PluginVTable, VTABLE_SIZE_V1_0};
use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses, Table,
    Unit,
};

/// Factory of `old-minor`.
#[derive(Default)]
pub struct OldMinorFactory;

struct OldMinor {
    rows: usize,
}

impl Measurement for OldMinor {
    fn gauge(&self) -> Gauge {
        Gauge::SIMILARITY
    }
    fn own_params(&self) -> Vec<ParamSpec> {
        vec![ParamSpec {
            name: "offset".into(),
            unit: Unit::Metre,
            nominal: 0.0,
            bounds: None,
        }]
    }
    fn residual_count(&self) -> usize {
        self.rows
    }
    fn blocks(&self) -> Vec<Block> {
        (0..self.rows)
            .map(|r| Block {
                rows: vec![r],
                residuals: r..r + 1,
            })
            .collect()
    }
    fn evaluate_block(
        &self,
        _block: usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        self.evaluate(poses, own, out)
    }
    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        for (r, p) in out.residuals.iter_mut().zip(poses.position) {
            *r = p[2] - own[0];
        }
        if let Some(jo) = out.jac_own {
            jo.fill(-1.0);
        }
        if let Some(jk) = out.jac_kin {
            let nk = poses.n_kin;
            if !poses.dpos.is_empty() {
                for r in 0..poses.rows {
                    jk[r * nk..(r + 1) * nk]
                        .copy_from_slice(&poses.dpos[(r * 3 + 2) * nk..(r * 3 + 3) * nk]);
                }
            }
        }
        Ok(())
    }
}

impl MeasurementFactory for OldMinorFactory {
    fn type_name(&self) -> &str {
        "old-minor"
    }
    fn version(&self) -> &str {
        "0.0.1"
    }
    fn config_keys(&self) -> &[&str] {
        &[]
    }
    fn parameters(&self) -> &[&str] {
        &["offset"]
    }
    fn create(
        &self,
        _config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        Ok(Box::new(OldMinor { rows: table.rows }))
    }
}

/// The 1.0 table: today's functions, the header of ABI 1.0.
static VTABLE: PluginVTable = {
    let mut v = Exports::<OldMinorFactory>::VTABLE.base;
    v.header.abi_minor = 0;
    v.header.struct_size = VTABLE_SIZE_V1_0;
    v
};

/// The entry point, as an ABI 1.0 plugin exports it.
#[unsafe(no_mangle)]
pub extern "C" fn kincal_plugin_entry_v1() -> *const PluginVTable {
    &VTABLE
}
