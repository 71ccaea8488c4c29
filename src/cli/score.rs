//! `kincal score`: [`kincal::score::run_config`], tabled (and written with `--out`,
//! [`kincal::publish::outputs::write_score`]).

use super::{Globals, load_config};
use anyhow::Result;
use kincal::validate::ModelSpec;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Run config whose data is used.
    config: PathBuf,
    /// A model as NAME=PATH; repeat for several.
    #[arg(long = "model", required = true)]
    models: Vec<ModelSpec>,
    /// Also write score.json and score.html (a self-contained page) into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let cfg = load_config(&args.config, g.quiet)?;
    let s = kincal::score::run_config(cfg, &args.models).map_err(anyhow::Error::msg)?;
    let wrote: Vec<String> = match &args.out {
        Some(dir) => kincal::publish::outputs::write_score(&s, dir)?
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        None => Vec::new(),
    };
    if g.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print!("{}", kincal::score::table(&s));
        if !wrote.is_empty() && !g.quiet {
            println!("wrote {}", wrote.join(", "));
        }
    }
    Ok(())
}
