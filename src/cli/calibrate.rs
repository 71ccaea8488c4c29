//! `kincal calibrate`: prepare, solve, publish ([`kincal::publish`]), and print the summary.

use super::{Globals, prepare_selected, print_warnings};
use anyhow::Result;
use kincal::check::identifiability_table;
use kincal::publish::{self, Decision, Published, Verdict};
use kincal::report;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Run config (`configs/*.yaml`).
    config: PathBuf,
    /// Output directory (overrides `output.dir`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Publish a poor fit anyway (residuals far beyond the noise: exit code 3 without
    /// this flag, outputs in `<out>.failed`); marked `poor_fit` in report.json/report.md.
    #[arg(long)]
    accept_poor_fit: bool,
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let quiet = g.quiet || g.json;
    // a spinner while the data load and the identifiability analysis run (seconds at 1M rows)
    let spin = kincal::progress_enabled(quiet).then(|| {
        let s = indicatif::ProgressBar::new_spinner();
        s.set_message("loading data, choosing the model (model: auto), identifiability");
        s.enable_steady_tick(std::time::Duration::from_millis(200));
        s
    });
    let run = prepare_selected(&args.config, args.out.as_deref(), g.quiet);
    if let Some(s) = spin {
        s.finish_and_clear();
    }
    let run = run?;
    // An output directory that cannot be replaced is refused before the solve.
    publish::check_targets(&run.out_dir)?;
    if !quiet {
        for w in &run.warnings {
            println!("  warning: {w}");
        }
    } else {
        print_warnings(&run);
    }
    let bar = kincal::progress_enabled(quiet).then(|| {
        let b = indicatif::ProgressBar::new(run.lm.max_iterations as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} LM {pos}/{len} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut outcome = kincal::calibrate::solve(&run, |it| {
        if let Some(b) = &bar {
            b.set_position(it.iteration as u64);
            b.set_message(format!("J = {:.6} mm^2", it.cost * 1e6));
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if !quiet {
        if let Some(s) = &run.selection {
            print!("{}", kincal::choice::table(s));
        }
        print!(
            "{}",
            identifiability_table(&run, &outcome.verdicts, &outcome.free)
        );
    }
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    let opts = publish::Options {
        accept_poor_fit: args.accept_poor_fit,
    };
    let decision = Decision::new(&mut outcome, &run.out_dir, &opts)?;
    for w in &decision.warnings {
        eprintln!("warning: {w}");
    }
    let published = decision.publish(&run, &outcome)?;
    for w in &published.report.held_out_warnings {
        eprintln!("warning: {w}");
    }
    if g.json {
        print_json(&published)?;
    } else if !g.quiet {
        print_summary(&published);
    }
    match published.verdict {
        Verdict::Usable => Ok(()),
        Verdict::Rejected(why) => Err(why.into()),
    }
}

fn print_json(p: &Published) -> Result<()> {
    let rep = &p.report;
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "initial_cost": rep.initial_cost, "final_cost": rep.final_cost, "iterations": rep.iterations,
            "status": rep.status, "estimated": rep.estimated, "out_dir": p.dir.display().to_string(),
            "run_id": rep.run_id, "poor_fit": rep.poor_fit,
            "files": p.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        }))?
    );
    Ok(())
}

fn print_summary(p: &Published) {
    let rep = &p.report;
    println!(
        "J: {} in {} iterations, status {}",
        report::cost_summary(rep.initial_cost, rep.final_cost),
        rep.iterations,
        rep.status
    );
    if let Some(rms) = rep.predicted_rms {
        println!(
            "predicted accuracy: {:.4} mm RMS of the calibrated tool point at poses like those recorded (from the estimate's covariance, after the best rigid alignment)",
            rms * 1e3
        );
    }
    let (head, rows) = report::parameter_table(rep);
    print_table(&head, &rows);
    if head.contains(&"start") {
        println!("({})", report::PARAMETER_TABLE_NOTE);
    }
    if let Some(line) = kincal::noise::describe(&rep.noise) {
        println!("{line}");
    }
    for s in &rep.series {
        println!(
            "series {}/{}: {} poses, RMS distance from mean {:.4} mm -> {:.4} mm",
            s.measurement,
            s.series,
            s.poses,
            s.rms_before * 1e3,
            s.rms_after * 1e3
        );
    }
    for line in report::fit_lines(rep) {
        println!("{line}");
    }
    for r in &rep.repeats {
        println!("{}", r.message);
    }
    for e in &rep.evaluation {
        print_evaluation(e);
    }
    println!(
        "wrote {}",
        p.files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
}

/// One held-out set: nominal model -> [start of the solve, if different] -> calibrated.
fn print_evaluation(e: &report::EvalRow) {
    let f = |v: Option<f64>| {
        v.map(|v| format!("{:.4} mm", v * 1e3))
            .unwrap_or_else(|| "-".into())
    };
    let chain = |a: f64, b: f64, c: f64| {
        if a == b {
            format!("{:.4} mm -> {:.4} mm", a * 1e3, c * 1e3)
        } else {
            format!(
                "{:.4} mm (start {:.4} mm) -> {:.4} mm",
                a * 1e3,
                b * 1e3,
                c * 1e3
            )
        }
    };
    let d = match (
        e.nominal.distance_error,
        e.start.distance_error,
        e.calibrated.distance_error,
    ) {
        (Some(a), Some(b), Some(c)) => chain(a, b, c),
        (a, _, c) => format!("{} -> {}", f(a), f(c)),
    };
    println!(
        "held-out {}: {} poses, consistency (nominal model -> calibrated) {}, distance error {d}",
        e.name,
        e.poses,
        chain(
            e.nominal.consistency,
            e.start.consistency,
            e.calibrated.consistency
        ),
    );
}

/// Left-aligned first column, the others right-aligned except the last; widths from the content.
fn print_table(head: &[&str], rows: &[Vec<String>]) {
    let n = head.len();
    let w: Vec<usize> = (0..n)
        .map(|c| {
            rows.iter()
                .map(|r| r.get(c).map_or(0, |v| v.chars().count()))
                .fold(head[c].len(), usize::max)
        })
        .collect();
    let line = |cells: Vec<&str>| {
        let mut s = String::new();
        for (c, v) in cells.iter().enumerate() {
            let pad = w[c].saturating_sub(v.chars().count());
            if c == 0 || c + 1 == n {
                s.push_str(v);
                if c + 1 < n {
                    s.push_str(&" ".repeat(pad));
                }
            } else {
                s.push_str(&" ".repeat(pad));
                s.push_str(v);
            }
            if c + 1 < n {
                s.push_str("  ");
            }
        }
        println!("{}", s.trim_end());
    };
    line(head.to_vec());
    for r in rows {
        line(r.iter().map(String::as_str).collect());
    }
}
