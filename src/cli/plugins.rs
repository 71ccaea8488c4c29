//! `kincal plugins`: the measurement types and extensions available, as a table or `--json`.

use super::Globals;
use anyhow::Result;
use kincal_plugin_sdk::MeasurementFactory;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Plugin libraries to load (`*.so`, `*.dylib`, `*.dll`).
    libraries: Vec<PathBuf>,
    /// Also load the `plugins:` of this run config.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let mut rows: Vec<(Box<dyn MeasurementFactory>, String)> =
        kincal::calibrate::builtin_factories()
            .into_iter()
            .map(|f| (f, "built-in".to_string()))
            .collect();
    let mut explicit = args.libraries.clone();
    if let Some(c) = &args.config {
        let cfg = kincal::config::Config::load(c)?;
        explicit.extend(cfg.raw.plugins.iter().map(|p| cfg.resolve(p)));
    }
    let builtin: Vec<String> = rows.iter().map(|r| r.0.type_name().to_string()).collect();
    let names: Vec<&str> = builtin.iter().map(String::as_str).collect();
    let (found, problems) = kincal::plugin_host::load_plugins(&explicit, &names)?;
    for f in found {
        let from = f.path().display().to_string();
        rows.push((Box::new(f), from));
    }
    rows.extend(kincal::extension::listed_extensions(&explicit)?);
    if g.json {
        let v: Vec<_> = rows
            .iter()
            .map(|(f, from)| {
                serde_json::json!({"name": f.type_name(), "version": f.version(), "from": from,
                    "config_keys": f.config_keys(), "parameters": f.parameters()})
            })
            .collect();
        let errors: Vec<String> = problems.iter().map(|e| e.to_string()).collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"plugins": v, "errors": errors}))?
        );
    } else {
        print_table(&rows);
        for e in &problems {
            eprintln!("warning: {e} (skipped)");
        }
    }
    Ok(())
}

/// name, version, from, config keys, parameters: aligned columns.
fn print_table(rows: &[(Box<dyn MeasurementFactory>, String)]) {
    let table: Vec<[String; 5]> = rows
        .iter()
        .map(|(f, from)| {
            let params: Vec<String> = f
                .parameters()
                .iter()
                .map(|p| format!("<name>.{p}"))
                .collect();
            [
                f.type_name().to_string(),
                f.version().to_string(),
                from.clone(),
                f.config_keys().join(", "),
                params.join(", "),
            ]
        })
        .collect();
    let head = ["name", "version", "from", "config keys", "parameters"];
    let w: Vec<usize> = (0..4)
        .map(|c| {
            table
                .iter()
                .map(|r| r[c].len())
                .fold(head[c].len(), usize::max)
        })
        .collect();
    for r in std::iter::once(head.map(String::from)).chain(table) {
        println!(
            "{:<w0$}  {:<w1$}  {:<w2$}  {:<w3$}  {}",
            r[0],
            r[1],
            r[2],
            r[3],
            r[4],
            w0 = w[0],
            w1 = w[1],
            w2 = w[2],
            w3 = w[3]
        );
    }
}
