//! `kincal score`: [`kincal::score::run_config`], tabled (and written with `--out`).

use super::{Globals, load_config};
use anyhow::{Context, Result};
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
    let mut wrote = Vec::new();
    if let Some(dir) = &args.out {
        kincal::io::ensure_writable_dir(dir)
            .with_context(|| format!("output dir {}", dir.display()))?;
        for (name, bytes) in [
            ("score.json", serde_json::to_string_pretty(&s)?.into_bytes()),
            (
                "score.html",
                kincal::report_html::render_score(&s).into_bytes(),
            ),
        ] {
            let path = dir.join(name);
            kincal::io::write_atomic(&path, &bytes)
                .with_context(|| format!("{}: cannot write", path.display()))?;
            wrote.push(path.display().to_string());
        }
    }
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
