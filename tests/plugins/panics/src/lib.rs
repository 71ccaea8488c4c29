//! Test fixture: a well-formed plugin (type `panicky`) that panics where its config says
//! (`panic_in: create | evaluate | initial_own | blocks | evaluate_block`), to show that a
//! panic is an error, not a crash. With `evaluate_block` it declares a block per row.

use kincal_plugin_sdk::{
    Block, Gauge, Measurement, MeasurementFactory, Output, PluginError, Poses, Table, config_str,
};

/// Factory of `panicky`.
#[derive(Default)]
pub struct PanickyFactory;

struct Panicky {
    rows: usize,
    panic_in: String,
}

impl Measurement for Panicky {
    fn gauge(&self) -> Gauge {
        Gauge::SIMILARITY
    }
    fn residual_count(&self) -> usize {
        self.rows
    }
    fn blocks(&self) -> Vec<Block> {
        match self.panic_in.as_str() {
            "blocks" => panic!("deliberate panic in blocks"),
            "evaluate_block" => (0..self.rows)
                .map(|r| Block {
                    rows: vec![r],
                    residuals: r..r + 1,
                })
                .collect(),
            _ => Vec::new(),
        }
    }
    fn evaluate_block(
        &self,
        _block: usize,
        _poses: &Poses<'_>,
        _own: &[f64],
        _out: Output<'_>,
    ) -> Result<(), PluginError> {
        panic!("deliberate panic in evaluate_block")
    }
    fn initial_own(&self, _poses: &Poses<'_>, nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        if self.panic_in == "initial_own" {
            panic!("deliberate panic in initial_own");
        }
        Ok(nominal.to_vec())
    }
    fn evaluate(
        &self,
        poses: &Poses<'_>,
        _own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        if self.panic_in == "evaluate" {
            let v: Vec<f64> = Vec::new();
            // an index out of bounds, the typical bug
            out.residuals[0] = v[poses.rows];
        }
        for (r, p) in out.residuals.iter_mut().zip(poses.position) {
            *r = p[2];
        }
        Ok(())
    }
}

impl MeasurementFactory for PanickyFactory {
    fn type_name(&self) -> &str {
        "panicky"
    }
    fn version(&self) -> &str {
        "0.0.1"
    }
    fn config_keys(&self) -> &[&str] {
        &["panic_in"]
    }
    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let panic_in = config_str(config, "panic_in")?
            .unwrap_or("evaluate")
            .to_string();
        if panic_in == "create" {
            panic!("deliberate panic in create");
        }
        Ok(Box::new(Panicky {
            rows: table.rows,
            panic_in,
        }))
    }
}

kincal_plugin_sdk::export_plugin!(PanickyFactory);
