//! `kincal plan`: [`kincal::plan::run`], written ([`kincal::publish::outputs::write_plan`]) and
//! summarised.

use super::Globals;
use anyhow::Result;
use kincal::plan;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Plan file (YAML; keys in docs/config.md).
    spec: PathBuf,
    /// Output directory (default `plan` in the current directory).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let text = std::fs::read_to_string(&args.spec).unwrap_or_default();
    if kincal::plan_camera::is_camera_plan(&text) {
        return camera(args, g);
    }
    if let Some(file) = kincal::plan_sensor::SensorPlanFile::load_if_sensor(&args.spec)? {
        return sensor(&file, args, g);
    }
    let file = plan::PlanFile::load(&args.spec)?;
    let p = plan::run(&file)?;
    let out = args.out.as_deref().unwrap_or(Path::new("plan"));
    kincal::publish::outputs::write_plan(&p, out)?;
    if g.json {
        println!("{}", serde_json::to_string(&plan::plan_json(&p))?);
    } else if !g.quiet {
        println!(
            "planned {} x {} poses: predicted new-pose RMS {:.4} mm (random orientations {:.4} mm), observability index {:.3e} ({:.3e}); wrote {}",
            p.series.len(),
            p.series.first().map_or(0, Vec::len),
            p.planned.new_pose_rms * 1e3,
            p.random.new_pose_rms * 1e3,
            p.planned.observability,
            p.random.observability,
            out.display()
        );
        print!("{}", plan::summary_text(&p));
    }
    Ok(())
}

/// A camera plan (`sensor: {type: camera}`): [`kincal::plan_camera::run`], written and
/// summarised.
fn camera(args: &Args, g: &Globals) -> Result<()> {
    let p = kincal::plan_camera::run(&args.spec)?;
    let out = args.out.as_deref().unwrap_or(Path::new("plan"));
    kincal::publish::outputs::write_camera_plan(&p, out)?;
    if g.json {
        println!(
            "{}",
            serde_json::to_string(&kincal::plan_camera::plan_json(&p))?
        );
    } else if !g.quiet {
        println!(
            "planned {} camera images ({}) from {} candidate poses with the target in view; wrote {}",
            p.images.len(),
            p.mount.name(),
            p.candidates,
            out.display()
        );
    }
    Ok(())
}

/// A plan with a `sensor:` key ([`kincal::plan_sensor`]).
fn sensor(file: &kincal::plan_sensor::SensorPlanFile, args: &Args, g: &Globals) -> Result<()> {
    use anyhow::Context as _;
    let p = kincal::plan_sensor::run(file)?;
    let out = args.out.as_deref().unwrap_or(Path::new("plan"));
    kincal::plan_sensor::write(&p, out).with_context(|| format!("writing {}", out.display()))?;
    if g.json {
        println!(
            "{}",
            serde_json::to_string(&kincal::plan_sensor::plan_json(&p))?
        );
    } else if !g.quiet {
        print!("{}", kincal::plan_sensor::summary_text(&p));
        println!("wrote {}", out.display());
    }
    Ok(())
}
