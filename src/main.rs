//! The `kincal` command-line tool.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use kincal::calibrate::{self, Run};
use kincal::{plan, report};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "kincal",
    version,
    about = "Kinematic calibration of serial robot arms (fixed-point probe method and more)"
)]
struct Cli {
    /// Print only warnings and errors (on stderr): no progress, notes or tables.
    #[arg(long, global = true)]
    quiet: bool,
    /// Print a machine-readable JSON summary on stdout.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a calibration from a YAML config and write the corrected model and reports.
    Calibrate {
        /// Run config (`configs/*.yaml`).
        config: PathBuf,
        /// Output directory (overrides `output.dir`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Publish a poor fit anyway (residuals far beyond the noise: exit code 3 without
        /// this flag, outputs in `<out>.failed`); marked `poor_fit` in report.json/report.md.
        #[arg(long)]
        accept_poor_fit: bool,
    },
    /// Load and validate a config and its data; report identifiability and, from a trial fit
    /// (nothing is written), the weak parameters and the observability.
    Check {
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
    },
    /// Generate a synthetic experiment with a known truth: data, true model and a ready config
    /// (random fixed points and orientations, or a plan's poses.csv with `poses:`).
    Simulate {
        /// Simulation spec (YAML).
        spec: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Plan a fixed-point experiment: choose the probe orientations (D-optimal) and predict
    /// the accuracy; writes poses.csv (joint targets within the joint limits or the stated
    /// planning range, in execution order), plan.json, plan.md, plan-std.svg and report.html.
    Plan {
        /// Plan file (YAML, see README).
        spec: PathBuf,
        /// Output directory (default `plan` in the current directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Convert a robot model: DH YAML <-> URDF, UR URDF -> UR kinematics file (and back).
    Convert {
        /// Input (`*.dh.yaml`, `*.urdf`, `*.urdf.xacro`, a UR kinematics file; `-`: stdin).
        input: PathBuf,
        /// Target format.
        #[arg(long)]
        to: Format,
        /// Output file (`-`: stdout).
        #[arg(short, long)]
        output: PathBuf,
        /// Base link (URDF input).
        #[arg(long)]
        base: Option<String>,
        /// Tip link (URDF input).
        #[arg(long)]
        tip: Option<String>,
    },
    /// List the available measurement types: built-ins, `KINCAL_PLUGIN_PATH`, and the given
    /// plugin libraries or those of a config's `plugins:`.
    Plugins {
        /// Plugin libraries to load (`*.so`, `*.dylib`, `*.dll`).
        libraries: Vec<PathBuf>,
        /// Also load the `plugins:` of this run config.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Refit leaving each placement (probe-point measurement), series or fold out, score the
    /// left-out data (consistency, distance error); with --sweep, for each setting, and name
    /// the best. Writes crossval.json, crossval.svg and crossval.html into --out (default: the
    /// config's output dir).
    CrossValidate {
        /// Run config.
        config: PathBuf,
        /// measurement (default), series, or folds=K.
        #[arg(long, default_value = "measurement")]
        by: kincal::crossval::Split,
        /// KEY=a,b,c with KEY prior.scale (or prior.sigma) or weak_tolerance.
        #[arg(long)]
        sweep: Option<kincal::crossval::Sweep>,
        /// Output directory for crossval.json.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Score robot files (URDF or DH YAML) side by side on the fixed-point data of a run config:
    /// socket consistency and distance error per placement (its probe-point measurements and
    /// `evaluate:` sets). Base and tip come from the config; a model without a TCP in its file
    /// gets the TCP a calibration of the config starts from (tool.xyz, else the pivot estimate).
    Score {
        /// Run config whose data is used.
        config: PathBuf,
        /// A model as NAME=PATH; repeat for several.
        #[arg(long = "model", required = true)]
        models: Vec<kincal::validate::ModelSpec>,
        /// Also write score.json and score.html (a self-contained page) into this directory.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Joint commands for the real robot from a calibration result (calibrated model + its
    /// extensions.yaml): IK to each target, then the encoder values whose corrected joints
    /// reach it. Targets CSV: joint columns (IK seed), optional x,y,z (m), roll,pitch,yaw (rad).
    Compensate {
        /// Output directory of a calibration.
        #[arg(long = "model")]
        model: PathBuf,
        /// Targets CSV.
        #[arg(long)]
        targets: PathBuf,
        /// Payload (kg) for load-dependent extensions.
        #[arg(long)]
        payload: Option<f64>,
        /// Base link (URDF results).
        #[arg(long)]
        base: Option<String>,
        /// Tip link (URDF results; default the only leaf).
        #[arg(long)]
        tip: Option<String>,
        /// Nominal robot file (`*.dh.yaml`, `*.urdf`): rows without `x, y, z` are joint
        /// targets of this model (the real robot is sent where the nominal model puts the tool).
        #[arg(long)]
        nominal: Option<PathBuf>,
        /// TCP of the nominal model (m, flange frame) when its file defines none.
        #[arg(
            long,
            value_name = "X,Y,Z",
            value_delimiter = ',',
            allow_negative_numbers = true,
            requires = "nominal"
        )]
        tool: Option<Vec<f64>>,
    },
    /// The seed paper's validation: predict the measured points with each model, align each
    /// prediction rigidly onto the measurement, report the RMS and per-point deviations.
    Validate {
        /// CSV with one column per joint and the measured points `x`, `y`, `z`.
        #[arg(long)]
        data: PathBuf,
        /// A model as NAME=PATH (`*.dh.yaml` or `*.urdf`); repeat for several.
        #[arg(long = "model", required = true)]
        models: Vec<kincal::validate::ModelSpec>,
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
        /// Tip link of URDF models.
        #[arg(long)]
        tip: Option<String>,
        /// Length unit of `x, y, z` and `--tool`: m, cm or mm.
        #[arg(long, default_value = "m")]
        length_unit: String,
        /// Angle unit of the joint columns: rad or deg.
        #[arg(long, default_value = "rad")]
        angle_unit: String,
        /// Write `validation.json` and `deviations.svg` here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Urdf,
    Dh,
    /// Universal Robots' ROS 2 description kinematics file (from a UR URDF).
    UrKinematics,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if cli.quiet {
        // SAFETY-free: read by kincal::progress_enabled; set before any thread starts.
        unsafe { std::env::set_var("KINCAL_QUIET", "1") };
    }
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", kincal::input::bound_message(&error_chain(&e)));
            if e.downcast_ref::<PoorFitExit>().is_some() {
                ExitCode::from(EXIT_POOR_FIT)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// Exit code of a calibration whose fit is far beyond the noise (0 ok, 1 error, refused or
/// not converged, 2 usage).
const EXIT_POOR_FIT: u8 = 3;

/// A poor fit, not published (see [`kincal::diagnose::PoorFit`]): exit code 3.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct PoorFitExit(String);

/// The error and its causes, `: `-separated, leaving out a cause whose text the message already
/// contains (library errors often print their source themselves).
fn error_chain(e: &anyhow::Error) -> String {
    let mut s = e.to_string();
    for cause in e.chain().skip(1) {
        let m = cause.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
    }
    s
}

fn run(cli: &Cli) -> Result<()> {
    match &cli.command {
        Command::Calibrate {
            config,
            out,
            accept_poor_fit,
        } => cmd_calibrate(cli, config, out.as_deref(), *accept_poor_fit),
        Command::Check {
            config,
            plan,
            target_std,
        } => cmd_check(cli, config, plan.as_deref(), *target_std),
        Command::Simulate { spec, out } => cmd_simulate(cli, spec, out),
        Command::Plan { spec, out } => cmd_plan(cli, spec, out.as_deref()),
        Command::Convert {
            input,
            to,
            output,
            base,
            tip,
        } => cmd_convert(cli, input, *to, output, base.as_deref(), tip.as_deref()),
        Command::Plugins { libraries, config } => cmd_plugins(cli, libraries, config.as_deref()),
        Command::Compensate {
            model,
            targets,
            payload,
            base,
            tip,
            nominal,
            tool,
        } => {
            let tool = match tool.as_deref() {
                None => None,
                Some(&[x, y, z]) => Some([x, y, z]),
                Some(t) => anyhow::bail!("--tool: 3 values X,Y,Z (m) needed, got {}", t.len()),
            };
            let (csv, warnings) = kincal::compensate::run_with_warnings(
                model,
                targets,
                *payload,
                base.as_deref(),
                tip.as_deref(),
                nominal.as_deref().map(|f| (f, tool)),
            )
            .map_err(anyhow::Error::msg)?;
            for w in &warnings {
                eprintln!("warning: {w}");
            }
            if cli.json {
                // {"columns": [...], "rows": [[...], ...]} from the CSV.
                let mut lines = csv.lines();
                let columns: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
                let rows: Vec<Vec<f64>> = lines
                    .map(|l| {
                        l.split(',')
                            .map(|v| v.trim().parse::<f64>().unwrap_or(f64::NAN))
                            .collect()
                    })
                    .collect();
                println!(
                    "{}",
                    serde_json::to_string_pretty(
                        &serde_json::json!({"columns": columns, "rows": rows, "warnings": warnings})
                    )?
                );
            } else {
                print!("{csv}");
            }
            Ok(())
        }
        Command::Score {
            config,
            models,
            out,
        } => {
            let s = kincal::score::run(config, models).map_err(anyhow::Error::msg)?;
            let mut wrote = Vec::new();
            if let Some(dir) = out {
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
            if cli.json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                print!("{}", kincal::score::table(&s));
                if !wrote.is_empty() && !cli.quiet {
                    println!("wrote {}", wrote.join(", "));
                }
            }
            Ok(())
        }
        Command::CrossValidate {
            config,
            by,
            sweep,
            out,
        } => cmd_cross_validate(cli, config, *by, sweep.as_ref(), out.as_deref()),
        Command::Validate {
            data,
            models,
            tool,
            base,
            tip,
            length_unit,
            angle_unit,
            out,
        } => cmd_validate(
            cli,
            data,
            models,
            tool.as_deref(),
            (base.clone(), tip.clone()),
            (length_unit, angle_unit),
            out.as_deref(),
        ),
    }
}

/// The verdicts of a solved run; `free` are the parameters its final solve estimated (a weak
/// parameter kept in the fit, e.g. a weak TCP or `weak: estimate`, is counted and marked so).
fn identifiability_table(
    run: &Run,
    verdicts: &[kincal::identify::Verdict],
    free: &[usize],
) -> String {
    let mut s = String::new();
    let p = &run.problem.params.params;
    let estimated = free.len();
    s.push_str(&format!(
        "identifiability: {} of {} parameters estimated\n",
        estimated,
        p.len()
    ));
    for n in &run.ident.notes {
        s.push_str(&format!("  note: {n}\n"));
    }
    for (i, v) in verdicts.iter().enumerate() {
        match v {
            kincal::identify::Verdict::Estimated => {}
            kincal::identify::Verdict::Fixed => s.push_str(&format!(
                "  fixed           {:<28} (by the config)\n",
                p[i].name
            )),
            kincal::identify::Verdict::Unidentifiable(r) => {
                s.push_str(&format!("  unidentifiable  {:<28} {r}\n", p[i].name))
            }
            kincal::identify::Verdict::Weak(r) => {
                let kept = if free.contains(&i) {
                    " (estimated)"
                } else {
                    ""
                };
                s.push_str(&format!("  weak{kept:<12}{:<28} {r}\n", p[i].name))
            }
        }
    }
    s
}

fn cmd_check(
    cli: &Cli,
    config: &Path,
    plan_file: Option<&Path>,
    target_std: Option<f64>,
) -> Result<()> {
    let run = calibrate::prepare(config, None)?;
    // A trial fit (nothing is written) gives the noise level that decides which parameters are
    // weak.
    let mut trial = calibrate::solve(&run, |_| {})?;
    if let Some(p) = &trial.poor_fit {
        // the trial fit does not fit: say so with the causes (as `calibrate` would refuse)
        trial.warnings.push(p.message());
    }
    let verdicts = &trial.verdicts;
    let observability = check_observability(&run, &trial, plan_file, target_std)?;
    if cli.json {
        let rows: Vec<_> = run
            .problem
            .params
            .params
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (status, reason) = calibrate::status_label(&run, verdicts, i, &run.problem.params.values());
                serde_json::json!({"name": p.name, "unit": p.unit.symbol(), "value": p.value, "status": status, "reason": reason})
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"estimated": verdicts.iter().filter(|v| matches!(v, kincal::identify::Verdict::Estimated)).count(), "parameters": rows, "notes": run.ident.notes, "warnings": run.warnings.iter().chain(&trial.warnings).collect::<Vec<_>>(), "observability": observability.as_ref().ok().map(plan::check_json)})
            )?
        );
    } else if !cli.quiet {
        let rows: usize = run.problem.instances.iter().map(|i| i.q.len()).sum();
        println!(
            "{}: {} joints, {} measurements, {} rows, {} residuals",
            config.display(),
            run.problem.model.dof(),
            run.problem.instances.len(),
            rows,
            run.problem.n_residuals
        );
        print!("{}", identifiability_table(&run, verdicts, &trial.free));
        match &observability {
            Ok(r) => print!("{}", plan::check_text(r)),
            Err(m) => println!("{m}"),
        }
        for w in run.warnings.iter().chain(&trial.warnings) {
            println!("  warning: {w}");
        }
    } else {
        print_warnings(&run);
    }
    Ok(())
}

/// `kincal check`'s observability part ([`plan::check`]). Without `--plan` a run it cannot
/// assess (not all probe-point, unreachable candidates) is a note (`Err` inside); with it, or
/// with a bad `--target-std`, an error.
fn check_observability(
    run: &Run,
    trial: &calibrate::Outcome,
    plan_file: Option<&Path>,
    target_std: Option<f64>,
) -> Result<std::result::Result<plan::CheckReport, String>> {
    if let Some(t) = target_std
        && !(t.is_finite() && t > 0.0)
    {
        bail!("--target-std: must be a positive length in mm, got {t}");
    }
    let pf = plan_file.map(plan::PlanFile::load).transpose()?;
    match plan::check(run, trial, pf.as_ref(), target_std.map(|t| t * 1e-3)) {
        Ok(r) => Ok(Ok(r)),
        Err(m) if plan_file.is_none() => Ok(Err(m.to_string())),
        Err(m) => Err(anyhow::anyhow!(m)).with_context(|| run.config.file.display().to_string()),
    }
}

/// The run's loading warnings on stderr (what `--quiet` and `--json` still show).
fn print_warnings(run: &Run) {
    for w in &run.warnings {
        eprintln!("warning: {w}");
    }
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

fn cmd_calibrate(
    cli: &Cli,
    config: &Path,
    out: Option<&Path>,
    accept_poor_fit: bool,
) -> Result<()> {
    // a spinner while the data load and the identifiability analysis run (seconds at 1M rows)
    let spin = (kincal::progress_enabled() && !(cli.quiet || cli.json)).then(|| {
        let s = indicatif::ProgressBar::new_spinner();
        s.set_message("loading data, identifiability");
        s.enable_steady_tick(std::time::Duration::from_millis(200));
        s
    });
    let run = calibrate::prepare(config, out);
    if let Some(s) = spin {
        s.finish_and_clear();
    }
    let run = run?;
    // An output directory that cannot be replaced (foreign entries) is refused before the
    // solve, and so is its `.failed` sibling (where a refused run goes).
    kincal::outset::check_reusable(&run.out_dir)?;
    kincal::outset::check_reusable(&failed_dir(&run.out_dir))?;
    let quiet = cli.quiet || cli.json;
    if !quiet {
        for w in &run.warnings {
            println!("  warning: {w}");
        }
    } else {
        print_warnings(&run);
    }
    let bar = (kincal::progress_enabled() && !quiet).then(|| {
        let b = indicatif::ProgressBar::new(run.lm.max_iterations as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} LM {pos}/{len} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut outcome = calibrate::solve(&run, |it| {
        if let Some(b) = &bar {
            b.set_position(it.iteration as u64);
            b.set_message(format!("J = {:.6} mm^2", it.cost * 1e6));
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if !quiet {
        print!(
            "{}",
            identifiability_table(&run, &outcome.verdicts, &outcome.free)
        );
    }
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    // Refuse to export a non-finite model.
    if outcome.x.iter().any(|v| !v.is_finite()) {
        bail!(
            "the solve produced non-finite parameters (status {}); nothing written",
            outcome.solution.status.as_str()
        );
    }
    // A refused result or a poor fit (unless accepted) is published like a failed one: never
    // over the last good set.
    let converged = outcome.solution.status.is_converged();
    if let Some(p) = &mut outcome.poor_fit {
        p.accepted = accept_poor_fit;
        if accept_poor_fit {
            eprintln!("warning: {} (published: --accept-poor-fit)", p.message());
        }
    }
    let poor = outcome.poor_fit.as_ref().filter(|p| !p.accepted);
    let (rep, written, out_dir) = publish_run(
        &run,
        &outcome,
        converged && outcome.refusal.is_none() && poor.is_none(),
    )?;
    if cli.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "initial_cost": rep.initial_cost, "final_cost": rep.final_cost, "iterations": rep.iterations,
                "status": rep.status, "estimated": rep.estimated, "out_dir": out_dir.display().to_string(),
                "run_id": rep.run_id, "poor_fit": rep.poor_fit,
                "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            }))?
        );
    } else if !cli.quiet {
        println!(
            "J: {} in {} iterations, status {}",
            report::cost_summary(rep.initial_cost, rep.final_cost),
            rep.iterations,
            rep.status
        );
        if let Some(p) = rep.predicted_rms {
            println!(
                "predicted accuracy: {:.4} mm RMS of the calibrated tool point at poses like those recorded (from the estimate's covariance, after the best rigid alignment)",
                p * 1e3
            );
        }
        let (head, rows) = report::parameter_table(&rep);
        print_table(&head, &rows);
        if head.contains(&"start") {
            println!("({})", report::PARAMETER_TABLE_NOTE);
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
        for e in &rep.evaluation {
            let f = |v: Option<f64>| {
                v.map(|v| format!("{:.4} mm", v * 1e3))
                    .unwrap_or_else(|| "-".into())
            };
            // nominal model -> [start of the solve, if different] -> calibrated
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
        println!(
            "wrote {}",
            written
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some(why) = &outcome.refusal {
        let why = match poor {
            Some(p) => format!("{why}\n{}", p.message()),
            None => why.clone(),
        };
        bail!(
            "{why}\nNot a calibration to use: outputs for inspection written to {} ({} untouched)",
            out_dir.display(),
            run.out_dir.display()
        );
    }
    if !converged {
        bail!(
            "the solve did not converge (status {}){}; outputs for inspection written to {} ({} untouched)",
            outcome.solution.status.as_str(),
            poor.map(|p| format!("\n{}", p.message()))
                .unwrap_or_default(),
            out_dir.display(),
            run.out_dir.display()
        );
    }
    if let Some(p) = poor {
        return Err(PoorFitExit(format!(
            "{}\nNot a calibration to use: outputs for inspection written to {} ({} untouched); `--accept-poor-fit` publishes it anyway",
            p.message(),
            out_dir.display(),
            run.out_dir.display()
        ))
        .into());
    }
    Ok(())
}

/// Write the outputs of a run as one set: into the output directory if the solve converged,
/// else into the sibling `<out>.failed` (the last good set stays untouched). Returns the
/// report, the files and the directory written.
fn publish_run(
    run: &Run,
    outcome: &calibrate::Outcome,
    converged: bool,
) -> Result<(report::Report, Vec<PathBuf>, PathBuf)> {
    let dir = if converged {
        run.out_dir.clone()
    } else {
        failed_dir(&run.out_dir)
    };
    let (rep, written) = report::publish_outputs(run, outcome, &dir).map_err(anyhow::Error::msg)?;
    Ok((rep, written, dir))
}

/// Where the outputs of a run that must not be used go: the sibling `<out>.failed`.
fn failed_dir(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".failed");
    out.with_file_name(name)
}

fn cmd_cross_validate(
    cli: &Cli,
    config: &Path,
    by: kincal::crossval::Split,
    sweep: Option<&kincal::crossval::Sweep>,
    out: Option<&Path>,
) -> Result<()> {
    let cv = kincal::crossval::run(config, by, sweep)?;
    let dir = match out {
        Some(d) => d.to_path_buf(),
        None => calibrate::prepare(config, None)?.out_dir,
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
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&cv)?);
    } else if !cli.quiet {
        print!("{}", kincal::crossval::table(&cv));
        println!(
            "wrote {}, {}, {}",
            path.display(),
            svg.display(),
            html.display()
        );
    }
    Ok(())
}

fn cmd_plan(cli: &Cli, spec: &Path, out: Option<&Path>) -> Result<()> {
    use kincal::plan;
    let file = plan::PlanFile::load(spec)?;
    let p = plan::run(&file)?;
    let out = out.unwrap_or(Path::new("plan"));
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
    if cli.json {
        println!("{}", serde_json::to_string(&plan::plan_json(&p))?);
    } else if !cli.quiet {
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

fn cmd_simulate(cli: &Cli, spec_path: &Path, out: &Path) -> Result<()> {
    use kincal::simulate;
    let text = kincal::input::read_text_bounded(spec_path, kincal::input::MAX_YAML_BYTES)
        .with_context(|| format!("{}: cannot read", spec_path.display()))?;
    let spec: simulate::Spec = kincal::input::from_yaml_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", spec_path.display()))?;
    let dir = spec_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let dir = if dir.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        dir
    };
    let exp = simulate::generate(&spec, &dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", spec_path.display()))?;
    kincal::io::ensure_writable_dir(&out.join("data"))
        .with_context(|| format!("output dir {}", out.display()))?;
    // The data are written row by row (10M rows are 1.2 GB of text), with the files below.
    let data_path = out.join("data/probe.csv");
    let mut files: Vec<(PathBuf, Vec<u8>)> = vec![(
        out.join("truth.json"),
        serde_json::to_string_pretty(&simulate::truth_json(&exp))?.into_bytes(),
    )];
    // The nominal robot travels with the data so the config is self-contained.
    let robot_line = match (&spec.robot.dh, &spec.robot.urdf) {
        (Some(p), _) => {
            let src = if p.is_absolute() {
                p.clone()
            } else {
                dir.join(p)
            };
            files.push((
                out.join("robot.dh.yaml"),
                std::fs::read(&src).with_context(|| format!("{}", src.display()))?,
            ));
            "robot: {dh: robot.dh.yaml}".to_string()
        }
        (None, Some(p)) => {
            let src = if p.is_absolute() {
                p.clone()
            } else {
                dir.join(p)
            };
            files.push((
                out.join("robot.urdf"),
                std::fs::read(&src).with_context(|| format!("{}", src.display()))?,
            ));
            let mut s = "robot: {urdf: robot.urdf".to_string();
            if let Some(b) = &spec.robot.base {
                s.push_str(&format!(", base: {b}"));
            }
            if let Some(t) = &spec.robot.tip {
                s.push_str(&format!(", tip: {t}"));
            }
            s + "}"
        }
        _ => bail!("{}: robot: needs `dh` or `urdf`", spec_path.display()),
    };
    if let (Some(true_dh), Some(nominal)) = (
        spec.truth
            .dh
            .is_none()
            .then_some(())
            .and(exp.model.calibrated_dh(&exp.truth)),
        &exp.nominal_dh,
    ) {
        let mut t = true_dh;
        t.units = nominal.units;
        t.name = format!("{}-truth", nominal.name);
        files.push((out.join("truth.dh.yaml"), t.to_yaml().into_bytes()));
    }
    let model = match exp.model.error_model {
        kincal::kinematics::ErrorModel::Dh => "dh",
        kincal::kinematics::ErrorModel::Full => "full",
    };
    let mut cfg = format!(
        "# Generated by `kincal simulate {}`: a ready-to-run calibration of the simulated data.\n{robot_line}\nmodel: {model}\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: data/probe.csv}}\n",
        spec_path.display()
    );
    if let Some(d) = &spec.distance {
        let [a, b] = d.between;
        if a >= exp.points.len() || b >= exp.points.len() || a == b {
            bail!(
                "{}: distance.between: point indices must be two different points below {}",
                spec_path.display(),
                exp.points.len()
            );
        }
        let len = (exp.points[a] - exp.points[b]).norm();
        cfg.push_str(&format!("  - {{name: bar, type: distance, between: [points/p{a}, points/p{b}], length: {len}}}\n"));
    }
    cfg.push_str("solver: {method: lm, max_iterations: 100}\noutput: {dir: out}\n");
    files.push((out.join("config.yaml"), cfg.into_bytes()));
    kincal::io::write_atomic_with(&data_path, |w| simulate::write_data_csv(&exp, w))
        .with_context(|| format!("{}", data_path.display()))?;
    for (p, b) in &files {
        kincal::io::write_atomic(p, b).with_context(|| format!("{}", p.display()))?;
    }
    if cli.json {
        let rows: usize = exp.series.iter().map(|s| s.len()).sum();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "out": out.display().to_string(),
                "points": exp.series.len(),
                "poses_per_point": exp.series.iter().map(Vec::len).max().unwrap_or(0),
                "rows": rows,
                "config": out.join("config.yaml").display().to_string(),
                "files": std::iter::once(&data_path).chain(files.iter().map(|(p, _)| p)).map(|p| p.display().to_string()).collect::<Vec<_>>(),
            }))?
        );
    } else if !cli.quiet {
        let rows: usize = exp.series.iter().map(|s| s.len()).sum();
        println!(
            "simulated {} points x {} poses ({} rows) -> {}",
            exp.series.len(),
            exp.series.iter().map(Vec::len).max().unwrap_or(0),
            rows,
            out.display()
        );
        println!(
            "run it: kincal calibrate {}",
            out.join("config.yaml").display()
        );
    }
    Ok(())
}

fn cmd_convert(
    cli: &Cli,
    input: &Path,
    to: Format,
    output: &Path,
    base: Option<&str>,
    tip: Option<&str>,
) -> Result<()> {
    let target = match to {
        Format::Urdf => kincal::convert::Target::Urdf,
        Format::Dh => kincal::convert::Target::Dh,
        Format::UrKinematics => kincal::convert::Target::UrKinematics,
    };
    let stdin = (input.as_os_str() == "-").then(stdin_model).transpose()?;
    let c = match &stdin {
        Some((_dir, file)) => kincal::convert::convert(file, target, base, tip).map_err(|e| {
            anyhow::anyhow!(
                "{}",
                e.to_string()
                    .replace(&file.display().to_string(), "<stdin>")
            )
        }),
        None => kincal::convert::convert(input, target, base, tip).map_err(Into::into),
    }?;
    let to_stdout = output.as_os_str() == "-";
    if to_stdout {
        if cli.json {
            bail!(
                "convert: `-o -` writes the model to stdout, which `--json` would also use; give a file"
            );
        }
        use std::io::Write;
        std::io::stdout()
            .write_all(c.text.as_bytes())
            .context("stdout")?;
    } else {
        kincal::io::write_atomic(output, c.text.as_bytes())
            .with_context(|| format!("{}", output.display()))?;
    }
    if cli.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "input": input.display().to_string(),
                "output": output.display().to_string(),
                "to": match to { Format::Urdf => "urdf", Format::Dh => "dh", Format::UrKinematics => "ur-kinematics" },
                "joints": c.joints,
                "units": {"length": c.units.0, "angle": c.units.1},
                "notes": c.notes,
            }))?
        );
    } else if !cli.quiet {
        for n in &c.notes {
            eprintln!("note: {n}");
        }
    }
    Ok(())
}

/// `convert -` : the model on stdin (at most 64 MiB) in a temporary file named by its content
/// (`<` first: a URDF; a top-level `kinematics:` key: a UR kinematics file; else a DH table).
fn stdin_model() -> Result<(tempfile::TempDir, PathBuf)> {
    use std::io::Read;
    let mut text = Vec::new();
    std::io::stdin()
        .take((64 << 20) + 1)
        .read_to_end(&mut text)
        .context("<stdin>")?;
    if text.len() > 64 << 20 {
        bail!("<stdin>: more than 64 MiB: not a robot model");
    }
    let s = String::from_utf8_lossy(&text);
    let name = if s.trim_start().starts_with('<') {
        "stdin.urdf"
    } else if s.lines().any(|l| l.trim_end().starts_with("kinematics:")) {
        "stdin.yaml"
    } else {
        "stdin.dh.yaml"
    };
    let dir = tempfile::tempdir().context("a temporary directory for <stdin>")?;
    let file = dir.path().join(name);
    std::fs::write(&file, &text).with_context(|| file.display().to_string())?;
    Ok((dir, file))
}

fn cmd_plugins(cli: &Cli, libraries: &[PathBuf], config: Option<&Path>) -> Result<()> {
    use kincal_plugin_sdk::MeasurementFactory;
    let mut rows: Vec<(Box<dyn MeasurementFactory>, String)> = calibrate::builtin_factories()
        .into_iter()
        .map(|f| (f, "built-in".to_string()))
        .collect();
    let mut explicit = libraries.to_vec();
    if let Some(c) = config {
        let cfg = kincal::config::Config::load(c)?;
        explicit.extend(cfg.raw.plugins.iter().map(|p| cfg.resolve(p)));
    }
    let builtin: Vec<String> = rows.iter().map(|r| r.0.type_name().to_string()).collect();
    let names: Vec<&str> = builtin.iter().map(String::as_str).collect();
    let (found, problems) = kincal::plugin_host::load_plugins(&explicit, &names)?;
    for f in found {
        let from = f.path().display().to_string();
        rows.push((Box::new(f), from));
    }
    rows.extend(kincal::extension::listed_extensions(&explicit)?);
    if cli.json {
        let v: Vec<_> = rows
            .iter()
            .map(|(f, from)| {
                serde_json::json!({"name": f.type_name(), "version": f.version(), "from": from,
                    "config_keys": f.config_keys(), "parameters": f.parameters()})
            })
            .collect();
        let errors: Vec<String> = problems.iter().map(|e| e.to_string()).collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"plugins": v, "errors": errors}))?
        );
    } else {
        let table: Vec<[String; 5]> = rows
            .iter()
            .map(|(f, from)| {
                let params: Vec<String> = f
                    .parameters()
                    .iter()
                    .map(|p| format!("<name>.{p}"))
                    .collect();
                [
                    f.type_name().to_string(),
                    f.version().to_string(),
                    from.clone(),
                    f.config_keys().join(", "),
                    params.join(", "),
                ]
            })
            .collect();
        let head = ["name", "version", "from", "config keys", "parameters"];
        let w: Vec<usize> = (0..4)
            .map(|c| {
                table
                    .iter()
                    .map(|r| r[c].len())
                    .fold(head[c].len(), usize::max)
            })
            .collect();
        for r in std::iter::once(head.map(String::from)).chain(table) {
            println!(
                "{:<w0$}  {:<w1$}  {:<w2$}  {:<w3$}  {}",
                r[0],
                r[1],
                r[2],
                r[3],
                r[4],
                w0 = w[0],
                w1 = w[1],
                w2 = w[2],
                w3 = w[3]
            );
        }
        for e in &problems {
            eprintln!("warning: {e} (skipped)");
        }
    }
    Ok(())
}

fn cmd_validate(
    cli: &Cli,
    data: &Path,
    models: &[kincal::validate::ModelSpec],
    tool: Option<&[f64]>,
    (base, tip): (Option<String>, Option<String>),
    (length_unit, angle_unit): (&str, &str),
    out: Option<&Path>,
) -> Result<()> {
    let length = match length_unit {
        "m" => 1.0,
        "cm" => 1e-2,
        "mm" => 1e-3,
        other => bail!("--length-unit: unknown unit `{other}` (use m, cm or mm)"),
    };
    let angle = match angle_unit {
        "rad" => 1.0,
        "deg" => std::f64::consts::PI / 180.0,
        other => bail!("--angle-unit: unknown unit `{other}` (use rad or deg)"),
    };
    if let Some(t) = tool
        && t.len() != 3
    {
        bail!("--tool: give three numbers x,y,z, got {}", t.len());
    }
    let opts = kincal::validate::Options {
        tool: tool.map(|t| nalgebra::Vector3::new(t[0], t[1], t[2]) * length),
        base,
        tip,
        length_unit: length,
        angle_unit: angle,
    };
    let v = kincal::validate::validate(data, models, &opts)?;
    let written = match out {
        Some(dir) => kincal::validate::write_outputs(&v, dir).map_err(anyhow::Error::msg)?,
        None => Vec::new(),
    };
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !cli.quiet {
        print!("{}", kincal::validate::table(&v));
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
