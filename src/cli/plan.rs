//! `kincal plan`: [`kincal::plan::run`], its files written and summarised.

use super::Globals;
use anyhow::{Context, Result};
use kincal::plan;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Plan file (YAML, see README).
    spec: PathBuf,
    /// Output directory (default `plan` in the current directory).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let file = plan::PlanFile::load(&args.spec)?;
    let p = plan::run(&file)?;
    let out = args.out.as_deref().unwrap_or(Path::new("plan"));
    kincal::io::ensure_writable_dir(out)
        .with_context(|| format!("output dir {}", out.display()))?;
    let svg = plan::std_svg(&p).map_err(anyhow::Error::msg)?;
    let value = plan::plan_json(&p);
    let json = serde_json::to_string_pretty(&value)?;
    let html = kincal::report_html::render_plan(&p, &value, &svg);
    for (name, bytes) in [
        ("poses.csv", plan::poses_csv(&p).into_bytes()),
        ("plan.json", json.into_bytes()),
        ("plan.md", plan::plan_md(&p).into_bytes()),
        ("plan-std.svg", svg.into_bytes()),
        ("report.html", html.into_bytes()),
    ] {
        kincal::io::write_atomic(&out.join(name), &bytes)?;
    }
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
