//! Every command of the README, run as written, so the README cannot drift.
//!
//! The commands are the lines of the README's ```` ```sh ```` blocks (a trailing `# comment` is
//! dropped, a line ending in `\` continues on the next). `kincal ...` and
//! `cargo run --release -- ...` both run the built binary (`CARGO_BIN_EXE_kincal`);
//! `cargo test ...` is the command running this test, so it is only checked to be what `.ci/run`
//! runs. Each command is one test (this file has its own harness, libtest-mimic), run in README
//! order in a temporary copy of `configs/` and `robots/` (with `../shared` linked beside it), so
//! nothing in the repository is written; a command that needs `../shared/data` is reported as
//! *ignored* when that is absent. Shell syntax beyond words and quotes, other programs and
//! absolute paths are failures: the README's commands must run from a fresh clone.
//!
//! Also here: the README's validation example data, `configs/data/ur10e-validation.csv`, is
//! checked against its generator (`KINCAL_WRITE_FIXTURES=1` rewrites it).

use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::simulate::Rng;
use libtest_mimic::{Arguments, Failed, Trial};
use nalgebra::{Rotation3, Vector3};
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// One command of the README.
#[derive(Debug, Clone, PartialEq)]
struct ReadmeCommand {
    /// 1-based line of the README where it starts.
    line: usize,
    /// The command as written (continuations joined, comment dropped).
    text: String,
}

/// Drop a `# comment` (a `#` at the start or after a blank, outside quotes).
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if c == '\'' || c == '"' => quote = Some(c),
            None if c == '#' && prev.is_whitespace() => return &line[..i],
            None => {}
        }
        prev = c;
    }
    line
}

/// The commands of the ```` ```sh ```` blocks of `readme`.
fn extract(readme: &str) -> Vec<ReadmeCommand> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending: Option<ReadmeCommand> = None;
    for (i, raw) in readme.lines().enumerate() {
        let fence = raw.trim_start();
        if fence.starts_with("```") {
            in_sh = !in_sh && matches!(fence.trim_end(), "```sh" | "```bash" | "```shell");
            out.extend(pending.take());
            continue;
        }
        if !in_sh {
            continue;
        }
        let code = strip_comment(raw).trim();
        let (code, continues) = match code.strip_suffix('\\') {
            Some(c) => (c.trim_end(), true),
            None => (code, false),
        };
        let cmd = pending.get_or_insert(ReadmeCommand {
            line: i + 1,
            text: String::new(),
        });
        if !code.is_empty() {
            if !cmd.text.is_empty() {
                cmd.text.push(' ');
            }
            cmd.text.push_str(code);
        }
        if !continues {
            match pending.take() {
                Some(c) if !c.text.is_empty() => out.push(c),
                _ => {}
            }
        }
    }
    out
}

/// Split a command into words: blanks separate, `'...'` and `"..."` quote, `\` escapes.
/// Anything a shell would treat specially beyond that is refused.
fn split_words(s: &str) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut cur = String::new();
    let mut has = false;
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        match c {
            c if c.is_whitespace() => {
                if has {
                    words.push(std::mem::take(&mut cur));
                    has = false;
                }
            }
            '\'' => {
                has = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => cur.push(c),
                        None => return Err("unterminated '".into()),
                    }
                }
            }
            '"' => {
                has = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('$') | Some('`') => return Err("`$`/backquote in \"...\"".into()),
                        Some(c) => cur.push(c),
                        None => return Err("unterminated \"".into()),
                    }
                }
            }
            '\\' => {
                has = true;
                cur.extend(chars.next());
            }
            '|' | '&' | ';' | '<' | '>' | '$' | '`' | '(' | ')' | '*' | '?' => {
                return Err(format!("shell syntax `{c}` is not supported here"));
            }
            c => {
                has = true;
                cur.push(c);
            }
        }
    }
    if has {
        words.push(cur);
    }
    Ok(words)
}

/// What to do with one README command.
#[derive(Debug, Clone, PartialEq)]
enum Plan {
    /// Run the binary with these arguments.
    Kincal(Vec<String>),
    /// The test command (this test): only checked against `.ci/run`.
    TestCommand,
    /// Not runnable as written.
    Invalid(String),
}

fn plan(cmd: &str) -> Plan {
    let words = match split_words(cmd) {
        Ok(w) => w,
        Err(e) => return Plan::Invalid(e),
    };
    let w: Vec<&str> = words.iter().map(String::as_str).collect();
    let args = match w.as_slice() {
        ["kincal", rest @ ..] => rest,
        ["cargo", "run", "--release", "--", rest @ ..] => rest,
        ["cargo", "test", ..] => return Plan::TestCommand,
        [first, ..] => {
            return Plan::Invalid(format!(
                "`{first}`: only `kincal`, `cargo run --release --` and `cargo test` commands can be checked"
            ));
        }
        [] => return Plan::Invalid("empty command".into()),
    };
    if let Some(a) = args.iter().find(|a| {
        a.split_once('=')
            .map_or(a.as_ref(), |(_, v)| v)
            .starts_with('/')
    }) {
        return Plan::Invalid(format!(
            "`{a}`: an absolute path; README commands use paths inside the clone"
        ));
    }
    Plan::Kincal(args.iter().map(|s| s.to_string()).collect())
}

/// Does the command read `../shared/data` (itself or through a config it names)?
fn needs_shared(args: &[String]) -> bool {
    args.iter().any(|a| {
        let v = a.split_once('=').map_or(a.as_str(), |(_, v)| v);
        v.contains("shared/")
            || std::fs::read_to_string(root().join(v)).is_ok_and(|t| t.contains("shared/data"))
    })
}

fn shared_present() -> bool {
    root().join("../shared/data").is_dir()
}

/// Is every file of `../shared/data` the gated tests read there (build.rs's cfgs)? A partial
/// copy reports the commands that need it as ignored, as an absent one.
fn shared_complete() -> bool {
    cfg!(kincal_shared_data) && cfg!(kincal_shared_ros2)
}

fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let target = to.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_dir(&e.path(), &target)?;
        } else {
            std::fs::copy(e.path(), target)?;
        }
    }
    Ok(())
}

/// The commands of the README and what happened when each ran (in order, in one temporary
/// copy: later commands use what earlier ones wrote, as a reader following the README would).
struct Session {
    commands: Vec<(ReadmeCommand, Plan)>,
    results: OnceLock<Vec<Result<(), String>>>,
}

impl Session {
    fn run_all(&self) -> Vec<Result<(), String>> {
        let tmp = tempfile::tempdir().expect("a temporary directory");
        let work = tmp.path().join("kincal");
        for d in ["configs", "robots"] {
            copy_dir(&root().join(d), &work.join(d)).expect("copy configs/ and robots/");
        }
        #[cfg(unix)]
        if shared_present() {
            std::os::unix::fs::symlink(root().join("../shared"), tmp.path().join("shared"))
                .expect("link ../shared");
        }
        self.commands
            .iter()
            .map(|(cmd, plan)| match plan {
                Plan::Kincal(args) if needs_shared(args) && !shared_complete() => Err(format!(
                    "README.md:{}: `{}` needs ../shared/data, which is absent or incomplete",
                    cmd.line, cmd.text
                )),
                Plan::Kincal(args) => {
                    let out = Command::new(env!("CARGO_BIN_EXE_kincal"))
                        .args(args)
                        .current_dir(&work)
                        .env_remove("KINCAL_PLUGIN_PATH")
                        .output()
                        .map_err(|e| format!("cannot run kincal: {e}"))?;
                    if out.status.success() {
                        Ok(())
                    } else {
                        Err(format!(
                            "README.md:{}: `{}` failed ({})\nstdout:\n{}\nstderr:\n{}",
                            cmd.line,
                            cmd.text,
                            out.status,
                            String::from_utf8_lossy(&out.stdout),
                            String::from_utf8_lossy(&out.stderr)
                        ))
                    }
                }
                Plan::TestCommand => {
                    let ci = std::fs::read_to_string(root().join(".ci/run"))
                        .map_err(|e| format!(".ci/run: {e}"))?;
                    if ci.lines().any(|l| l.trim() == cmd.text) {
                        Ok(())
                    } else {
                        Err(format!(
                            "README.md:{}: `.ci/run` must run the README's test command `{}` exactly",
                            cmd.line, cmd.text
                        ))
                    }
                }
                Plan::Invalid(why) => Err(format!(
                    "README.md:{}: `{}` cannot be run as written: {why}",
                    cmd.line, cmd.text
                )),
            })
            .collect()
    }
}

/// The validation points of the README's `kincal validate` example: 30 random joint vectors of
/// the shipped example's *true* robot (`configs/sim/ur10e-paper-identified.dh.yaml`, probe tip
/// `[2, -3, 150]` mm as in `configs/sim/ur10e-paper.yaml`), the tip measured by a "tracker" in
/// its own frame (rotated 30 deg about z, shifted) with 0.02 mm noise per axis; mm and rad.
fn validation_csv() -> String {
    let dh = DhModel::load(&root().join("configs/sim/ur10e-paper-identified.dh.yaml"))
        .expect("the true DH table loads");
    let model = KinematicModel::from_dh(&dh);
    let mut p = model.params.nominals();
    for (c, v) in [2e-3, -3e-3, 0.150].into_iter().enumerate() {
        p[model.tool_params[c]] = v;
    }
    let prep = model.prepare(&p);
    let frame = Rotation3::from_euler_angles(0.0, 0.0, 30f64.to_radians());
    let shift = Vector3::new(1.2, -0.4, 0.3);
    let mut rng = Rng::new(2024);
    let mut s = model.joint_names.join(",") + ",x,y,z\n";
    let ranges = [
        (-1.5, 1.5),
        (-2.4, -0.7),
        (-2.2, 2.2),
        (-2.5, 0.5),
        (-2.0, 2.0),
        (-3.0, 3.0),
    ];
    for _ in 0..30 {
        let q: Vec<f64> = ranges.iter().map(|&(a, b)| rng.range(a, b)).collect();
        let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.02e-3;
        let m = (frame * prep.pose(&q).position + shift + noise) * 1e3;
        for v in &q {
            s.push_str(&format!("{v:.9},"));
        }
        s.push_str(&format!("{:.4},{:.4},{:.4}\n", m.x, m.y, m.z));
    }
    s
}

fn numbers(csv: &str) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

fn validation_data_matches_its_generator() -> Result<(), Failed> {
    let path = root().join("configs/data/ur10e-validation.csv");
    let want = validation_csv();
    if std::env::var_os("KINCAL_WRITE_FIXTURES").is_some() {
        std::fs::write(&path, &want).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let have = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (a, b) = (numbers(&have), numbers(&want));
    let same = have.lines().next() == want.lines().next()
        && a.len() == b.len()
        && a.iter().zip(&b).all(|(x, y)| {
            x.len() == y.len() && x.iter().zip(y).all(|(u, v)| (u - v).abs() <= 2e-4)
        });
    if same {
        Ok(())
    } else {
        Err(format!(
            "{} differs from its generator (tests/readme.rs); KINCAL_WRITE_FIXTURES=1 rewrites it",
            path.display()
        )
        .into())
    }
}

fn parser_unit_tests() -> Result<(), Failed> {
    let md = "x\n```sh\nkincal a b   # c\nkincal d \\\n  'e f' # g\n\n```\n```yaml\nk: v\n```\n";
    let got = extract(md);
    let want = [(3, "kincal a b"), (4, "kincal d 'e f'")];
    if got.len() != 2
        || got
            .iter()
            .zip(want)
            .any(|(c, (l, t))| c.line != l || c.text != t)
    {
        return Err(format!("extract: {got:?}").into());
    }
    let checks = [
        (
            "cargo run --release -- calibrate c.yaml",
            Plan::Kincal(vec!["calibrate".into(), "c.yaml".into()]),
        ),
        ("cargo test --release --workspace", Plan::TestCommand),
    ];
    for (c, p) in checks {
        if plan(c) != p {
            return Err(format!("plan({c}) = {:?}", plan(c)).into());
        }
    }
    for bad in [
        "kincal x | tee y",
        "kincal --out /tmp/x",
        "kincal --model a=/tmp/a",
        "ls",
    ] {
        if !matches!(plan(bad), Plan::Invalid(_)) {
            return Err(format!("plan({bad}) should be invalid").into());
        }
    }
    Ok(())
}

fn main() {
    let args = Arguments::from_args();
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let commands: Vec<(ReadmeCommand, Plan)> = extract(&readme)
        .into_iter()
        .map(|c| {
            let p = plan(&c.text);
            (c, p)
        })
        .collect();
    assert!(
        commands.len() >= 5,
        "README.md: expected its ```sh blocks to hold the commands"
    );
    let session: &'static Session = Box::leak(Box::new(Session {
        commands: commands.clone(),
        results: OnceLock::new(),
    }));
    let mut trials = vec![
        Trial::test("readme_parser", parser_unit_tests),
        Trial::test(
            "readme_validation_data_matches_its_generator",
            validation_data_matches_its_generator,
        ),
    ];
    for (i, (cmd, plan)) in commands.iter().enumerate() {
        let skip = matches!(plan, Plan::Kincal(a) if needs_shared(a)) && !shared_complete();
        let short: String = if cmd.text.chars().count() > 64 {
            cmd.text.chars().take(61).collect::<String>() + "..."
        } else {
            cmd.text.clone()
        };
        let mut name = format!("readme_line_{:03}: {short}", cmd.line);
        if skip {
            name.push_str(" [needs ../shared/data, absent or incomplete]");
        }
        trials.push(
            Trial::test(name, move || {
                session.results.get_or_init(|| session.run_all())[i]
                    .clone()
                    .map_err(Failed::from)
            })
            .with_ignored_flag(skip),
        );
    }
    libtest_mimic::run(&args, trials).exit();
}
