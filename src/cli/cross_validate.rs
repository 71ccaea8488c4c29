//! `kincal cross-validate`: [`kincal::crossval::run_config`], its files written and tabled.

use super::{Globals, load_config, prepare};
use anyhow::{Context, Result};
use kincal::crossval::{self, Split, Sweep};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Run config.
    config: PathBuf,
    /// measurement (default), series, or folds=K.
    #[arg(long, default_value = "measurement")]
    by: Split,
    /// KEY=a,b,c with KEY prior.scale (or prior.sigma) or weak_tolerance.
    #[arg(long)]
    sweep: Option<Sweep>,
    /// Output directory for crossval.json.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let cv = crossval::run_config(
        load_config(&args.config, g.quiet)?,
        args.by,
        args.sweep.as_ref(),
    )?;
    let dir = match &args.out {
        Some(d) => d.clone(),
        None => prepare(&args.config, None, g.quiet)?.out_dir,
    };
    kincal::io::ensure_writable_dir(&dir)
        .with_context(|| format!("output dir {}", dir.display()))?;
    let path = dir.join("crossval.json");
    kincal::io::write_atomic(&path, serde_json::to_string_pretty(&cv)?.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    let svg = dir.join("crossval.svg");
    let svg_text = kincal::plot::crossval_svg(&cv);
    kincal::io::write_atomic(&svg, svg_text.as_bytes())
        .with_context(|| format!("{}: cannot write", svg.display()))?;
    // crossval.html, not report.html: without --out, the directory is the config's calibrate
    // output set, whose report.html is calibrate's page.
    let html = dir.join("crossval.html");
    kincal::io::write_atomic(
        &html,
        kincal::report_html::render_crossval(&cv, &svg_text).as_bytes(),
    )
    .with_context(|| format!("{}: cannot write", html.display()))?;
    if g.json {
        println!("{}", serde_json::to_string_pretty(&cv)?);
    } else if !g.quiet {
        print!("{}", crossval::table(&cv));
        println!(
            "wrote {}, {}, {}",
            path.display(),
            svg.display(),
            html.display()
        );
    }
    Ok(())
}
