//! `kincal validate`: [`kincal::validate::validate`], tabled (and written with `--out`).

use super::Globals;
use anyhow::{Result, bail};
use kincal::validate::{self, ModelSpec};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// CSV with one column per joint and the measured points `x`, `y`, `z`.
    #[arg(long)]
    data: PathBuf,
    /// A model as NAME=PATH (`*.dh.yaml` or `*.urdf`); repeat for several.
    #[arg(long = "model", required = true)]
    models: Vec<ModelSpec>,
    /// TCP `x,y,z` (data length unit) for models whose file defines none.
    #[arg(
        long,
        value_name = "X,Y,Z",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    tool: Option<Vec<f64>>,
    /// Base link of URDF models.
    #[arg(long)]
    base: Option<String>,
    /// Tip link of URDF models (default: a calibrated model's TCP link, e.g. `flange_tcp`);
    /// once for all models, or once per model in model order.
    #[arg(long)]
    tip: Vec<String>,
    /// Length unit of `x, y, z` and `--tool`: m, cm or mm.
    #[arg(long, default_value = "m")]
    length_unit: String,
    /// Angle unit of the joint columns: rad or deg.
    #[arg(long, default_value = "rad")]
    angle_unit: String,
    /// Write `validation.json` and `deviations.svg` here.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let length = match args.length_unit.as_str() {
        "m" => 1.0,
        "cm" => 1e-2,
        "mm" => 1e-3,
        other => bail!("--length-unit: unknown unit `{other}` (use m, cm or mm)"),
    };
    let angle = match args.angle_unit.as_str() {
        "rad" => 1.0,
        "deg" => std::f64::consts::PI / 180.0,
        other => bail!("--angle-unit: unknown unit `{other}` (use rad or deg)"),
    };
    let tool = match args.tool.as_deref() {
        None => None,
        Some(&[x, y, z]) => Some(nalgebra::Vector3::new(x, y, z) * length),
        Some(t) => bail!("--tool: give three numbers x,y,z, got {}", t.len()),
    };
    let opts = validate::Options {
        tool,
        base: args.base.clone(),
        tip: (args.tip.len() == 1).then(|| args.tip[0].clone()),
        tips: if args.tip.len() > 1 {
            args.tip.clone()
        } else {
            Vec::new()
        },
        length_unit: length,
        angle_unit: angle,
    };
    let v = validate::validate(&args.data, &args.models, &opts)?;
    for w in &v.warnings {
        eprintln!("warning: {w}");
    }
    let written = match &args.out {
        Some(dir) => validate::write_outputs(&v, dir).map_err(anyhow::Error::msg)?,
        None => Vec::new(),
    };
    if g.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !g.quiet {
        print!("{}", validate::table(&v));
        if !written.is_empty() {
            println!(
                "wrote {}",
                written
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(())
}
