//! The `kincal` command-line tool: parses the command line, runs one command (`cli/`, one
//! module per command, each a thin shell over a library call) and maps its error to the exit
//! code: 0 ok, 1 an error (a refused or unconverged calibration among them), 2 a usage error
//! (clap), 3 a poor fit not published ([`kincal::publish::Rejection::PoorFit`]).

mod cli;

use clap::{Parser, Subcommand};
use cli::Globals;
use kincal::publish::Rejection;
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
    Calibrate(cli::calibrate::Args),
    /// Load and validate a config and its data; report identifiability and, from a trial fit
    /// (nothing is written), the weak parameters and the observability.
    Check(cli::check::Args),
    /// Generate a synthetic experiment with a known truth: data, true model and a ready config
    /// (random fixed points and orientations, or a plan's poses.csv with `poses:`).
    Simulate(cli::simulate::Args),
    /// Plan a fixed-point experiment: choose the probe orientations (D-optimal) and predict
    /// the accuracy; writes poses.csv (joint targets within the joint limits or the stated
    /// planning range, in execution order), plan.json, plan.md, plan-std.svg and report.html.
    Plan(cli::plan::Args),
    /// Convert a robot model: DH YAML <-> URDF, UR URDF -> UR kinematics file (and back).
    Convert(cli::convert::Args),
    /// List the available measurement types: built-ins, `KINCAL_PLUGIN_PATH`, and the given
    /// plugin libraries or those of a config's `plugins:`.
    Plugins(cli::plugins::Args),
    /// Refit leaving each placement (probe-point measurement), series or fold out, score the
    /// left-out data (consistency, distance error); with --sweep, for each setting, and name
    /// the best. Writes crossval.json, crossval.svg and crossval.html into --out (default: the
    /// config's output dir).
    CrossValidate(cli::cross_validate::Args),
    /// Score robot files (URDF or DH YAML) side by side on the fixed-point data of a run config:
    /// socket consistency and distance error per placement (its probe-point measurements and
    /// `evaluate:` sets). Base and tip come from the config; a model without a TCP in its file
    /// gets the TCP a calibration of the config starts from (tool.xyz, else the pivot estimate).
    Score(cli::score::Args),
    /// Joint commands for the real robot from a calibration result (calibrated model + its
    /// extensions.yaml): IK to each target, then the encoder values whose corrected joints
    /// reach it. Targets CSV: joint columns (IK seed), optional x,y,z (m), roll,pitch,yaw (rad).
    Compensate(cli::compensate::Args),
    /// The seed paper's validation: predict the measured points with each model, align each
    /// prediction rigidly onto the measurement, report the RMS and per-point deviations.
    Validate(cli::validate::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let g = Globals {
        quiet: cli.quiet,
        json: cli.json,
    };
    let result = match &cli.command {
        Command::Calibrate(a) => cli::calibrate::run(a, &g),
        Command::Check(a) => cli::check::run(a, &g),
        Command::Simulate(a) => cli::simulate::run(a, &g),
        Command::Plan(a) => cli::plan::run(a, &g),
        Command::Convert(a) => cli::convert::run(a, &g),
        Command::Plugins(a) => cli::plugins::run(a, &g),
        Command::CrossValidate(a) => cli::cross_validate::run(a, &g),
        Command::Score(a) => cli::score::run(a, &g),
        Command::Compensate(a) => cli::compensate::run(a, &g),
        Command::Validate(a) => cli::validate::run(a, &g),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", kincal::input::bound_message(&error_chain(&e)));
            match e.downcast_ref::<Rejection>() {
                Some(Rejection::PoorFit { .. }) => ExitCode::from(EXIT_POOR_FIT),
                _ => ExitCode::FAILURE,
            }
        }
    }
}

/// Exit code of a calibration whose fit is far beyond the noise (0 ok, 1 error, refused or
/// not converged, 2 usage).
const EXIT_POOR_FIT: u8 = 3;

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
