//! `kincal check`: [`kincal::check::check`], printed.

use super::{Globals, load_config, print_warnings};
use anyhow::Result;
use kincal::check::{self, Check, Observability};
use kincal::identify::Verdict;
use kincal::{calibrate, plan};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Run config.
    config: PathBuf,
    /// Plan file whose approach cone, keep-out plane and seed the suggested extra
    /// orientations use (default: the cone of the data's own tool axes).
    #[arg(long)]
    plan: Option<PathBuf>,
    /// Target (mm at the tool) for the weakest parameter's std x lever (default: the weak
    /// tolerance).
    #[arg(long)]
    target_std: Option<f64>,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let opts = check::Options {
        plan: args.plan.clone(),
        target_std: args.target_std,
    };
    let c = check::check(load_config(&args.config, g.quiet)?, &opts)?;
    if g.json {
        print_json(&c)?;
    } else if !g.quiet {
        print_text(&c, &args.config);
    } else {
        print_warnings(&c.run);
    }
    Ok(())
}

fn print_json(c: &Check) -> Result<()> {
    let (run, verdicts) = (&c.run, &c.trial.verdicts);
    let rows: Vec<_> = run
        .problem
        .params
        .params
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (status, reason) =
                calibrate::status_label(run, verdicts, i, &run.problem.params.values());
            serde_json::json!({"name": p.name, "unit": p.unit.symbol(), "value": p.value, "status": status, "reason": reason})
        })
        .collect();
    let observability = match &c.observability {
        Observability::Report(r) => Some(plan::check_json(r)),
        Observability::Note(_) => None,
    };
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "estimated": verdicts.iter().filter(|v| matches!(v, Verdict::Estimated)).count(),
            "parameters": rows,
            "notes": run.ident.notes,
            "warnings": run.warnings.iter().chain(&c.trial.warnings).collect::<Vec<_>>(),
            "observability": observability,
        }))?
    );
    Ok(())
}

fn print_text(c: &Check, config: &Path) {
    let run = &c.run;
    let rows: usize = run.problem.instances.iter().map(|i| i.q.len()).sum();
    println!(
        "{}: {} joints, {} measurements, {} rows, {} residuals",
        config.display(),
        run.problem.model.dof(),
        run.problem.instances.len(),
        rows,
        run.problem.n_residuals
    );
    print!(
        "{}",
        check::identifiability_table(run, &c.trial.verdicts, &c.trial.free)
    );
    match &c.observability {
        Observability::Report(r) => print!("{}", plan::check_text(r)),
        Observability::Note(m) => println!("{m}"),
    }
    for w in run.warnings.iter().chain(&c.trial.warnings) {
        println!("  warning: {w}");
    }
}
