//! `kincal cross-validate`: [`kincal::crossval::run_config`], written
//! ([`kincal::publish::outputs::write_crossval`]) and tabled.

use super::{Globals, load_config, prepare};
use anyhow::Result;
use kincal::crossval::{self, Split, Sweep};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Run config.
    config: PathBuf,
    /// measurement (default), series, folds=K; for tracker / pose data pose, pose=K or group;
    /// for camera data image or image=K.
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
    for w in &cv.warnings {
        eprintln!("warning: {w}");
    }
    let dir = match &args.out {
        Some(d) => d.clone(),
        None => prepare(&args.config, None, g.quiet)?.out_dir,
    };
    let [path, svg, html] = kincal::publish::outputs::write_crossval(&cv, &dir)?;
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
