//! Every shell command of the README and of the reference pages (`docs/*.md`), run as written,
//! so the documentation cannot drift; and every relative link of those pages resolves.
//!
//! The commands are the lines of the pages' ```` ```sh ```` blocks (a trailing `# comment` is
//! dropped, a line ending in `\` continues on the next). `kincal ...` and
//! `cargo run --release -- ...` both run the built binary (`CARGO_BIN_EXE_kincal`);
//! `cargo test --release --workspace` is the command running this test, so it is only checked to
//! be what `.ci/run` runs. A command whose comment says `# not run: REASON` (a real robot, a
//! MUKCa checkout, a build of minutes) is listed as an *ignored* test whose name gives the
//! reason. An example file is checked the same way: a line `<!-- example: PATH | COMMAND -->`
//! (invisible on the rendered page) right before a fenced block writes the block to PATH in the
//! working copy and runs COMMAND on it. Each command is one test (this file has its own harness, libtest-mimic), run in page
//! order (README.md, then `docs/*.md` by name) in one temporary copy of `configs/` and
//! `robots/` (with `../shared` linked beside it), so nothing in the repository is written and a
//! later command may use what an earlier one wrote; a command written twice is run once (the
//! later test reports the first run). A command that needs `../shared/data` is reported as
//! *ignored* when that is absent. Shell syntax beyond words and quotes, other programs and
//! absolute paths are failures: the documented commands must run from a fresh clone.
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

/// The documentation pages whose commands are run, in the order they are run: README.md, then
/// `docs/*.md` by name. `(path relative to the root, text)`.
fn pages() -> Vec<(String, String)> {
    let mut out = vec![(
        "README.md".to_string(),
        std::fs::read_to_string(root().join("README.md")).expect("README.md"),
    )];
    let mut docs: Vec<String> = std::fs::read_dir(root().join("docs"))
        .expect("docs/")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".md"))
        .collect();
    docs.sort();
    for n in docs {
        let rel = format!("docs/{n}");
        let text = std::fs::read_to_string(root().join(&rel)).expect("a docs page");
        out.push((rel, text));
    }
    out
}

/// One command of a page.
#[derive(Debug, Clone, PartialEq)]
struct ReadmeCommand {
    /// The page (path relative to the root).
    file: String,
    /// 1-based line of the page where it starts.
    line: usize,
    /// The command as written (continuations joined, comment dropped).
    text: String,
    /// `# not run: REASON` on one of its lines: the reason.
    not_run: Option<String>,
    /// An example file the command runs on: `(path in the working copy, content)`, the fenced
    /// block after an `<!-- example: PATH | COMMAND -->` line.
    writes: Option<(String, String)>,
}

impl ReadmeCommand {
    fn at(&self) -> String {
        format!("{}:{}", self.file, self.line)
    }
}

/// Split off a `# comment` (a `#` at the start or after a blank, outside quotes): the code and
/// the comment's text, if any.
fn split_comment(line: &str) -> (&str, Option<&str>) {
    let mut quote: Option<char> = None;
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if c == '\'' || c == '"' => quote = Some(c),
            None if c == '#' && prev.is_whitespace() => return (&line[..i], Some(&line[i + 1..])),
            None => {}
        }
        prev = c;
    }
    (line, None)
}

/// `<!-- example: PATH | COMMAND -->`: `(PATH, COMMAND)`.
fn example_marker(line: &str) -> Option<(String, String)> {
    let inner = line
        .trim()
        .strip_prefix("<!-- example:")?
        .strip_suffix("-->")?;
    let (path, cmd) = inner.split_once('|')?;
    Some((path.trim().to_string(), cmd.trim().to_string()))
}

/// The commands of the ```` ```sh ```` blocks of page `file` with text `page`, and those of its
/// example markers: an `<!-- example: PATH | COMMAND -->` line right before a fenced block
/// (any language) writes the block to PATH in the working copy and runs COMMAND there.
fn extract(file: &str, page: &str) -> Vec<ReadmeCommand> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending: Option<ReadmeCommand> = None;
    // (line of the marker, path, command), then the block's text once its fence opened
    let mut marker: Option<(usize, String, String)> = None;
    let mut example: Option<String> = None;
    for (i, raw) in page.lines().enumerate() {
        let fence = raw.trim_start();
        if let Some(text) = example.as_mut() {
            if !fence.starts_with("```") {
                text.push_str(raw);
                text.push('\n');
                continue;
            }
            let (line, path, cmd) = marker.take().unwrap_or_default();
            out.push(ReadmeCommand {
                file: file.to_string(),
                line,
                text: cmd,
                not_run: None,
                writes: example.take().map(|t| (path, t)),
            });
            continue;
        }
        if let Some(m) = marker.take() {
            if fence.starts_with("```") && !in_sh {
                marker = Some(m);
                example = Some(String::new());
                continue;
            }
            let (line, _, cmd) = m;
            out.push(ReadmeCommand {
                file: file.to_string(),
                line,
                text: format!(
                    "<!-- example: ... | {cmd} --> without a fenced block right after it"
                ),
                not_run: None,
                writes: None,
            });
        }
        if let Some((path, cmd)) = example_marker(raw) {
            marker = Some((i + 1, path, cmd));
            continue;
        }
        if fence.starts_with("```") {
            in_sh = !in_sh && matches!(fence.trim_end(), "```sh" | "```bash" | "```shell");
            out.extend(pending.take().filter(|c| !c.text.is_empty()));
            continue;
        }
        if !in_sh {
            continue;
        }
        let (code, comment) = split_comment(raw);
        let code = code.trim();
        let (code, continues) = match code.strip_suffix('\\') {
            Some(c) => (c.trim_end(), true),
            None => (code, false),
        };
        let cmd = pending.get_or_insert(ReadmeCommand {
            file: file.to_string(),
            line: i + 1,
            text: String::new(),
            not_run: None,
            writes: None,
        });
        if let Some(reason) = comment.and_then(|c| c.trim().strip_prefix("not run:")) {
            cmd.not_run = Some(reason.trim().to_string());
        }
        if !code.is_empty() {
            if !cmd.text.is_empty() {
                cmd.text.push(' ');
            }
            cmd.text.push_str(code);
        }
        if !continues {
            out.extend(pending.take().filter(|c| !c.text.is_empty()));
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

/// What to do with one documented command.
#[derive(Debug, Clone, PartialEq)]
enum Plan {
    /// Run the binary with these arguments.
    Kincal(Vec<String>),
    /// The test command (this test): only checked against `.ci/run`.
    TestCommand,
    /// Marked `# not run: REASON` on the page.
    NotRun(String),
    /// Not runnable as written.
    Invalid(String),
}

fn plan(cmd: &ReadmeCommand) -> Plan {
    if let Some(reason) = &cmd.not_run {
        return if reason.is_empty() {
            Plan::Invalid("`# not run:` needs a reason".into())
        } else {
            Plan::NotRun(reason.clone())
        };
    }
    let words = match split_words(&cmd.text) {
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
                "`{first}`: only `kincal`, `cargo run --release --` and `cargo test` commands can be checked (or mark it `# not run: REASON`)"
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
            "`{a}`: an absolute path; documented commands use paths inside the clone"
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

/// Why a command is listed as ignored, if it is.
fn ignored_because(cmd: &ReadmeCommand, plan: &Plan) -> Option<String> {
    let example_needs_shared =
        (cmd.writes.as_ref()).is_some_and(|(_, t)| t.contains("shared/data"));
    match plan {
        Plan::NotRun(reason) => Some(format!("not run: {reason}")),
        Plan::Kincal(a) if (example_needs_shared || needs_shared(a)) && !shared_complete() => {
            Some("needs ../shared/data, absent or incomplete".into())
        }
        _ => None,
    }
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

/// Index of the first command with the same plan, for each command (itself if it is the first):
/// a command written on several pages is run once.
fn first_of_each(commands: &[(ReadmeCommand, Plan)]) -> Vec<usize> {
    (0..commands.len())
        .map(|i| {
            let runs = matches!(commands[i].1, Plan::Kincal(_) | Plan::TestCommand)
                && commands[i].0.writes.is_none();
            (0..i)
                .find(|&j| runs && commands[j].1 == commands[i].1)
                .unwrap_or(i)
        })
        .collect()
}

/// The documented commands and what happened when each ran (in order, in one temporary
/// copy: later commands use what earlier ones wrote, as a reader following the pages would).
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
        let first = first_of_each(&self.commands);
        let mut results: Vec<Result<(), String>> = Vec::with_capacity(self.commands.len());
        for (i, (cmd, plan)) in self.commands.iter().enumerate() {
            let r = if first[i] < i {
                let (c, _) = &self.commands[first[i]];
                results[first[i]]
                    .clone()
                    .map_err(|e| format!("{}: the same command as {}: {e}", cmd.at(), c.at()))
            } else {
                run_one(cmd, plan, &work)
            };
            results.push(r);
        }
        results
    }
}

fn run_one(cmd: &ReadmeCommand, plan: &Plan, work: &Path) -> Result<(), String> {
    if let Some(why) = ignored_because(cmd, plan) {
        return Err(format!("{}: `{}`: {why}", cmd.at(), cmd.text));
    }
    if let Some((path, text)) = &cmd.writes {
        let p = Path::new(path);
        if p.is_absolute() || p.components().any(|c| c == std::path::Component::ParentDir) {
            return Err(format!(
                "{}: example path `{path}`: must be inside the clone, without `..`",
                cmd.at()
            ));
        }
        let full = work.join(p);
        if let Some(dir) = full.parent() {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        std::fs::write(&full, text).map_err(|e| format!("{}: {e}", full.display()))?;
    }
    match plan {
        Plan::Kincal(args) => {
            let out = Command::new(env!("CARGO_BIN_EXE_kincal"))
                .args(args)
                .current_dir(work)
                .env_remove("KINCAL_PLUGIN_PATH")
                .output()
                .map_err(|e| format!("cannot run kincal: {e}"))?;
            if out.status.success() {
                Ok(())
            } else {
                Err(format!(
                    "{}: `{}` failed ({})\nstdout:\n{}\nstderr:\n{}",
                    cmd.at(),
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
                    "{}: `.ci/run` must run the documented test command `{}` exactly",
                    cmd.at(),
                    cmd.text
                ))
            }
        }
        Plan::NotRun(reason) => Err(format!("{}: not run: {reason}", cmd.at())),
        Plan::Invalid(why) => Err(format!(
            "{}: `{}` cannot be run as written: {why}",
            cmd.at(),
            cmd.text
        )),
    }
}

/// GitHub's anchor of a heading: lower case, blanks to `-`, punctuation other than `-`/`_`
/// dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The anchors of a page's headings (outside code blocks).
fn anchors(page: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_code = false;
    for l in page.lines() {
        if l.trim_start().starts_with("```") {
            in_code = !in_code;
        } else if !in_code && l.starts_with('#') {
            out.push(anchor(l.trim_start_matches('#')));
        }
    }
    out
}

/// The targets of the inline links `[text](target)` and images of a page, with their lines
/// (outside code blocks and code spans).
fn links(page: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_code = false;
    for (i, l) in page.lines().enumerate() {
        if l.trim_start().starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        // code spans are no links
        let prose: String = l.split('`').step_by(2).collect::<Vec<_>>().join(" ");
        let mut rest = prose.as_str();
        while let Some(p) = rest.find("](") {
            let after = &rest[p + 2..];
            let Some(end) = after.find(')') else { break };
            out.push((i + 1, after[..end].to_string()));
            rest = &after[end..];
        }
    }
    out
}

/// Every relative link of README.md and docs/*.md names a file of the repository and, with
/// `#anchor`, a heading of it.
fn links_resolve() -> Result<(), Failed> {
    let mut bad = Vec::new();
    for (file, text) in pages() {
        let dir = Path::new(&file).parent().unwrap_or(Path::new(""));
        for (line, target) in links(&text) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let (path, frag) = target.split_once('#').unwrap_or((&target, ""));
            let full = if path.is_empty() {
                root().join(&file)
            } else {
                root().join(dir).join(path)
            };
            if !full.exists() {
                bad.push(format!("{file}:{line}: `{target}`: no such file"));
                continue;
            }
            if !frag.is_empty() {
                let page = std::fs::read_to_string(&full).unwrap_or_default();
                if !anchors(&page).iter().any(|a| a == frag) {
                    bad.push(format!(
                        "{file}:{line}: `{target}`: no heading `#{frag}` there"
                    ));
                }
            }
        }
    }
    if bad.is_empty() {
        Ok(())
    } else {
        Err(bad.join("\n").into())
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
    let md = "x\n```sh\nkincal a b   # c\nkincal d \\\n  'e f' # g\n\n```\n```yaml\nk: v\n```\n\
              ```sh\nrobot-only --go   # not run: needs a real robot\n```\n";
    let ex = "a\n<!-- example: configs/x.yaml | kincal check configs/x.yaml -->\n```yaml\nk: v\n```\n\
              <!-- example: y.yaml | kincal check y.yaml -->\ntext\n";
    let got = extract("e.md", ex);
    if got.len() != 2
        || got[0].line != 2
        || got[0].text != "kincal check configs/x.yaml"
        || got[0].writes != Some(("configs/x.yaml".into(), "k: v\n".into()))
        || !matches!(plan(&got[1]), Plan::Invalid(_))
    {
        return Err(format!("extract (examples): {got:?}").into());
    }
    let got = extract("p.md", md);
    let want = [
        (3, "kincal a b", None),
        (4, "kincal d 'e f'", None),
        (12, "robot-only --go", Some("needs a real robot")),
    ];
    if got.len() != want.len()
        || got.iter().zip(want).any(|(c, (l, t, n))| {
            c.file != "p.md" || c.line != l || c.text != t || c.not_run.as_deref() != n
        })
    {
        return Err(format!("extract: {got:?}").into());
    }
    if plan(&got[2]) != Plan::NotRun("needs a real robot".into()) {
        return Err(format!("plan(not run) = {:?}", plan(&got[2])).into());
    }
    let cmd = |t: &str| ReadmeCommand {
        file: "p.md".into(),
        line: 1,
        text: t.into(),
        not_run: None,
        writes: None,
    };
    let checks = [
        (
            "cargo run --release -- calibrate c.yaml",
            Plan::Kincal(vec!["calibrate".into(), "c.yaml".into()]),
        ),
        ("cargo test --release --workspace", Plan::TestCommand),
    ];
    for (c, p) in checks {
        if plan(&cmd(c)) != p {
            return Err(format!("plan({c}) = {:?}", plan(&cmd(c))).into());
        }
    }
    for bad in [
        "kincal x | tee y",
        "kincal --out /tmp/x",
        "kincal --model a=/tmp/a",
        "ls",
    ] {
        if !matches!(plan(&cmd(bad)), Plan::Invalid(_)) {
            return Err(format!("plan({bad}) should be invalid").into());
        }
    }
    let mut empty = cmd("ls");
    empty.not_run = Some(String::new());
    if !matches!(plan(&empty), Plan::Invalid(_)) {
        return Err("`# not run:` without a reason should be invalid".into());
    }
    // `kincal X` and `cargo run --release -- X` are one command, run once
    let mut list: Vec<(ReadmeCommand, Plan)> = ["kincal a", "kincal b", "cargo run --release -- a"]
        .iter()
        .map(|t| (cmd(t), plan(&cmd(t))))
        .collect();
    // commands not run are listed each on its own, even with the same reason
    list.push((cmd("x"), Plan::NotRun("r".into())));
    list.push((cmd("y"), Plan::NotRun("r".into())));
    if first_of_each(&list) != [0, 1, 0, 3, 4] {
        return Err(format!("first_of_each: {:?}", first_of_each(&list)).into());
    }
    let page = "# A run config\n## Exit codes (`calibrate`)\n```sh\n# not a heading\n```\n\
                see [x](#a-run-config), `[no](link)` and ![i](img.png)\n";
    if anchors(page) != ["a-run-config", "exit-codes-calibrate"] {
        return Err(format!("anchors: {:?}", anchors(page)).into());
    }
    if links(page) != [(6, "#a-run-config".to_string()), (6, "img.png".to_string())] {
        return Err(format!("links: {:?}", links(page)).into());
    }
    Ok(())
}

fn main() {
    let args = Arguments::from_args();
    let commands: Vec<(ReadmeCommand, Plan)> = pages()
        .iter()
        .flat_map(|(file, text)| extract(file, text))
        .map(|c| {
            let p = plan(&c);
            (c, p)
        })
        .collect();
    assert!(
        commands
            .iter()
            .filter(|(c, _)| c.file == "README.md")
            .count()
            >= 5,
        "README.md: expected its ```sh blocks to hold the commands"
    );
    let first = first_of_each(&commands);
    let session: &'static Session = Box::leak(Box::new(Session {
        commands: commands.clone(),
        results: OnceLock::new(),
    }));
    let mut trials = vec![
        Trial::test("readme_parser", parser_unit_tests),
        Trial::test("readme_links_resolve", links_resolve),
        Trial::test(
            "readme_validation_data_matches_its_generator",
            validation_data_matches_its_generator,
        ),
    ];
    for (i, (cmd, plan)) in commands.iter().enumerate() {
        let skip = ignored_because(cmd, plan);
        let short: String = if cmd.text.chars().count() > 64 {
            cmd.text.chars().take(61).collect::<String>() + "..."
        } else {
            cmd.text.clone()
        };
        let mut name = format!("{}:{:03}: {short}", cmd.file, cmd.line);
        if first[i] < i {
            name.push_str(&format!(" [run once, as {}]", commands[first[i]].0.at()));
        }
        if let Some(why) = &skip {
            name.push_str(&format!(" [{why}]"));
        }
        trials.push(
            Trial::test(name, move || {
                session.results.get_or_init(|| session.run_all())[i]
                    .clone()
                    .map_err(Failed::from)
            })
            .with_ignored_flag(skip.is_some()),
        );
    }
    libtest_mimic::run(&args, trials).exit();
}
