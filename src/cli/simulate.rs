//! `kincal simulate`: [`kincal::publish::simulation::write_experiment`], summarised.

use super::Globals;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Simulation spec (YAML).
    spec: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let w = kincal::publish::simulation::write_experiment(&args.spec, &args.out)?;
    if g.json {
        println!("{}", serde_json::to_string_pretty(&w.summary(&args.out))?);
    } else if let (false, Some((kind, n))) = (g.quiet, &w.sensor) {
        println!(
            "simulated a {kind} at {n} configurations ({} rows) -> {}",
            w.rows,
            args.out.display()
        );
        println!("run it: kincal calibrate {}", w.config.display());
    } else if !g.quiet {
        println!(
            "simulated {} points x {} poses ({} rows) -> {}",
            w.points,
            w.poses_per_point,
            w.rows,
            args.out.display()
        );
        println!("run it: kincal calibrate {}", w.config.display());
    }
    Ok(())
}
