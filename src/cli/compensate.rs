//! `kincal compensate`: [`kincal::compensate::run_with_warnings`], the commands as CSV (or
//! `--json`).

use super::Globals;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory of a calibration.
    #[arg(long = "model")]
    model: PathBuf,
    /// Targets CSV.
    #[arg(long)]
    targets: PathBuf,
    /// Payload (kg) for load-dependent extensions.
    #[arg(long)]
    payload: Option<f64>,
    /// Base link (URDF results).
    #[arg(long)]
    base: Option<String>,
    /// Tip link (URDF results; default the only leaf).
    #[arg(long)]
    tip: Option<String>,
    /// Nominal robot file (`*.dh.yaml`, `*.urdf`): rows without `x, y, z` are joint
    /// targets of this model (the real robot is sent where the nominal model puts the tool).
    #[arg(long)]
    nominal: Option<PathBuf>,
    /// TCP of the nominal model (m, flange frame) when its file defines none.
    #[arg(
        long,
        value_name = "X,Y,Z",
        value_delimiter = ',',
        allow_negative_numbers = true,
        requires = "nominal"
    )]
    tool: Option<Vec<f64>>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let tool = match args.tool.as_deref() {
        None => None,
        Some(&[x, y, z]) => Some([x, y, z]),
        Some(t) => anyhow::bail!("--tool: 3 values X,Y,Z (m) needed, got {}", t.len()),
    };
    let (csv, warnings) = kincal::compensate::run_with_warnings(
        &args.model,
        &args.targets,
        args.payload,
        args.base.as_deref(),
        args.tip.as_deref(),
        args.nominal.as_deref().map(|f| (f, tool)),
    )
    .map_err(anyhow::Error::msg)?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    if g.json {
        // {"columns": [...], "rows": [[...], ...]} from the CSV.
        let mut lines = csv.lines();
        let columns: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let rows: Vec<Vec<f64>> = lines
            .map(|l| {
                l.split(',')
                    .map(|v| v.trim().parse::<f64>().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"columns": columns, "rows": rows, "warnings": warnings})
            )?
        );
    } else {
        print!("{csv}");
    }
    Ok(())
}
