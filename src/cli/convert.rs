//! `kincal convert`: [`kincal::convert::convert`], from a file or stdin to a file or stdout.

use super::Globals;
use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use kincal::convert::{self, Target};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Urdf,
    Dh,
    /// Universal Robots' ROS 2 description kinematics file (from a UR URDF).
    UrKinematics,
}

impl Format {
    fn target(self) -> Target {
        match self {
            Format::Urdf => Target::Urdf,
            Format::Dh => Target::Dh,
            Format::UrKinematics => Target::UrKinematics,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Format::Urdf => "urdf",
            Format::Dh => "dh",
            Format::UrKinematics => "ur-kinematics",
        }
    }
}

pub fn run(args: &Args, g: &Globals) -> Result<()> {
    let (base, tip) = (args.base.as_deref(), args.tip.as_deref());
    let target = args.to.target();
    let stdin = (args.input.as_os_str() == "-")
        .then(stdin_model)
        .transpose()?;
    let c = match &stdin {
        Some((_dir, file)) => convert::convert(file, target, base, tip).map_err(|e| {
            anyhow::anyhow!(
                "{}",
                e.to_string()
                    .replace(&file.display().to_string(), "<stdin>")
            )
        }),
        None => convert::convert(&args.input, target, base, tip).map_err(Into::into),
    }?;
    let output = &args.output;
    if output.as_os_str() == "-" {
        if g.json {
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
    if g.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "input": args.input.display().to_string(),
                "output": output.display().to_string(),
                "to": args.to.name(),
                "joints": c.joints,
                "units": {"length": c.units.0, "angle": c.units.1},
                "notes": c.notes,
            }))?
        );
    } else if !g.quiet {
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
