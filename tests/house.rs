//! The house rules, checked on the source tree (issue 24; ARCHITECTURE.md "Floors"):
//! - crates depend one way: each workspace crate only on the kincal crates below it;
//! - no module cycle inside a crate (`use crate::`/`super::` edges between modules);
//! - no function over 150 lines outside tests; `main.rs` under 150 lines;
//! - no `Result<_, String>` in library code;
//! - explicit imports: no glob `use` outside tests (a crate's `prelude::*` aside).
//!
//! The parsers are deliberately plain (text, not a Rust parser): they read the house style
//! (`rustfmt` layout, one item per line) and are tested on small inputs below, so a rule that
//! cannot be read fails loudly instead of passing.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The crates of the workspace that make up kincal, bottom floor first, with the kincal
/// crates each may depend on (normal dependencies; dev-dependencies are free).
const FLOORS: [(&str, &str, &[&str]); 5] = [
    ("plugins/sdk", "kincal-plugin-sdk", &[]),
    ("src/solver", "kincal-solver", &[]),
    ("src/model", "kincal-model", &["kincal-plugin-sdk"]),
    (
        "src/data",
        "kincal-data",
        &["kincal-plugin-sdk", "kincal-model"],
    ),
    (
        ".",
        "kincal",
        &[
            "kincal-plugin-sdk",
            "kincal-model",
            "kincal-solver",
            "kincal-data",
            "kincal-probe-point",
            "kincal-distance",
            "kincal-tracker",
            "kincal-pose",
            "kincal-camera",
            "kincal-elastostatic",
            "kincal-joint-harmonics",
        ],
    ),
];

/// Longest function allowed outside tests.
const MAX_FN_LINES: usize = 150;

/// The `kincal-*` names under `[dependencies]` (and target-specific dependencies) of a
/// Cargo.toml text.
fn kincal_dependencies(toml: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut in_deps = false;
    for line in toml.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            in_deps = t == "[dependencies]"
                || (t.starts_with("[target.") && t.ends_with(".dependencies]"));
            continue;
        }
        if in_deps && t.starts_with("kincal-") {
            let name: String = t
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '-' || *c == '_')
                .collect();
            let name = name.split('.').next().unwrap_or("").to_string();
            out.insert(name);
        }
    }
    out
}

/// Every `.rs` file under `dir`, skipping `target` and nested crates (a folder with its own
/// Cargo.toml, unless it is `dir` itself).
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<_> = entries.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n == "target") || p.join("Cargo.toml").exists() {
                continue;
            }
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The source folder of a crate (its `lib.rs` / `main.rs` live there).
fn crate_src(dir: &str) -> PathBuf {
    let d = Path::new(ROOT).join(dir);
    if d.join("src").is_dir() {
        d.join("src")
    } else {
        d
    }
}

/// The text before the first `#[cfg(test)]` item at column 0 (the test module of the file),
/// with `//` comments removed.
fn code_of(text: &str) -> String {
    let end = text.find("\n#[cfg(test)]").map_or(text.len(), |i| i + 1);
    text[..end]
        .lines()
        .map(|l| match l.find("//") {
            Some(i) if !l[..i].contains('"') => &l[..i],
            _ => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Module path of a file relative to its crate's source folder: `a/b.rs` -> `a::b`,
/// `a/mod.rs` -> `a`; `lib.rs`/`main.rs` -> `""` (the root).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap_or(file).with_extension("");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    if parts.len() == 1 && (parts[0] == "lib" || parts[0] == "main") {
        parts.clear();
    }
    parts.join("::")
}

/// The modules of `modules` named by the paths after `crate::` / `super::` in `code` (the
/// longest known prefix of each path), seen from module `from`.
fn edges_of(code: &str, from: &str, modules: &BTreeSet<String>) -> BTreeSet<String> {
    let parent = from.rsplit_once("::").map_or("", |(p, _)| p).to_string();
    let mut out = BTreeSet::new();
    let mut resolve = |base: &str, path: &str| {
        let parts: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
        for k in (1..=parts.len()).rev() {
            let tail = parts[..k].join("::");
            let m = if base.is_empty() {
                tail
            } else {
                format!("{base}::{tail}")
            };
            if modules.contains(&m) {
                out.insert(m);
                return;
            }
        }
        if !base.is_empty() {
            out.insert(base.to_string());
        }
    };
    for (prefix, base) in [("crate::", ""), ("super::", parent.as_str())] {
        let mut rest = code;
        while let Some(i) = rest.find(prefix) {
            let before = rest[..i].chars().last();
            rest = &rest[i + prefix.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            if let Some(group) = rest.strip_prefix('{') {
                // `crate::{a, b::c}`: each path of the group (one level of braces)
                let end = group.find('}').unwrap_or(group.len());
                for p in group[..end].split(',') {
                    let p: String = p
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                        .collect();
                    resolve(base, &p);
                }
            } else {
                let p: String = rest
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                    .collect();
                resolve(base, p.trim_end_matches(':'));
            }
        }
    }
    out.remove(from);
    out
}

/// The strongly connected components of more than one node (Tarjan).
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct T<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let i = t.index.len();
        t.index.insert(v, i);
        t.low.insert(v, i);
        t.stack.push(v);
        t.on.insert(v);
        if let Some(ws) = t.edges.get(v) {
            for w in ws {
                let w = w.as_str();
                if !t.index.contains_key(w) {
                    visit(t, w);
                    let l = t.low[w].min(t.low[v]);
                    t.low.insert(v, l);
                } else if t.on.contains(w) {
                    let l = t.index[w].min(t.low[v]);
                    t.low.insert(v, l);
                }
            }
        }
        if t.low[v] == t.index[v] {
            let mut scc = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                scc.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if scc.len() > 1 {
                scc.sort();
                t.out.push(scc);
            }
        }
    }
    let mut t = T {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in edges.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    t.out
}

/// The module graph of the crate whose sources are in `src`: module -> modules it uses.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let modules: BTreeSet<String> = files.iter().map(|f| module_of(src, f)).collect();
    let mut graph = BTreeMap::new();
    for f in &files {
        let m = module_of(src, f);
        if m.is_empty() {
            continue; // the crate root declares modules and re-exports: not a floor
        }
        let code = code_of(&fs::read_to_string(f).unwrap());
        let mut e = edges_of(&code, &m, &modules);
        e.remove("");
        graph.insert(m, e);
    }
    graph
}

/// Functions of `code` longer than `max` lines: `(name, first line (1-based), lines)`. A
/// function runs from its `fn` line to the first line that is its indentation plus `}`.
fn long_functions(code: &str, max: usize) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let indent = &l[..l.len() - t.len()];
        let t = t
            .trim_start_matches("pub(crate) ")
            .trim_start_matches("pub(super) ")
            .trim_start_matches("pub ")
            .trim_start_matches("const ")
            .trim_start_matches("unsafe ")
            .trim_start_matches("extern \"C\" ");
        let Some(rest) = t.strip_prefix("fn ") else {
            continue;
        };
        if l.trim_end().ends_with(';') {
            continue; // a trait method without a body
        }
        let name: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let close = format!("{indent}}}");
        if let Some(k) = lines[i + 1..].iter().position(|x| *x == close) {
            let n = k + 2;
            if n > max {
                out.push((name, i + 1, n));
            }
        }
    }
    out
}

/// `Result<..., String>` signatures in `code`: the line numbers.
fn string_results(code: &str) -> Vec<usize> {
    code.lines()
        .enumerate()
        .filter(|(_, l)| {
            let mut rest = *l;
            while let Some(i) = rest.find("Result<") {
                rest = &rest[i + 7..];
                // the second argument of this Result<...>: after the top-level comma
                let mut depth = 0;
                for (k, c) in rest.char_indices() {
                    match c {
                        '<' | '(' | '[' => depth += 1,
                        '>' | ')' | ']' if depth == 0 => break,
                        '>' | ')' | ']' => depth -= 1,
                        ',' if depth == 0 => {
                            let arg = rest[k + 1..].trim_start();
                            if arg.starts_with("String>") || arg.starts_with("String >") {
                                return true;
                            }
                            break;
                        }
                        _ => {}
                    }
                }
            }
            false
        })
        .map(|(i, _)| i + 1)
        .collect()
}

#[test]
fn crates_depend_one_way() {
    let mut wrong = Vec::new();
    for (dir, name, allowed) in FLOORS {
        let toml = fs::read_to_string(Path::new(ROOT).join(dir).join("Cargo.toml")).unwrap();
        assert!(
            toml.contains(&format!("name = \"{name}\"")),
            "{dir}/Cargo.toml is not the crate {name}"
        );
        for dep in kincal_dependencies(&toml) {
            if !allowed.contains(&dep.as_str()) {
                wrong.push(format!("{name} depends on {dep}"));
            }
        }
    }
    // the plugins: on the SDK alone
    for entry in fs::read_dir(Path::new(ROOT).join("plugins"))
        .unwrap()
        .flatten()
    {
        let p = entry.path().join("Cargo.toml");
        if entry.file_name() == "sdk" || !p.exists() {
            continue;
        }
        for dep in kincal_dependencies(&fs::read_to_string(&p).unwrap()) {
            if dep != "kincal-plugin-sdk" {
                wrong.push(format!("{} depends on {dep}", p.display()));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "dependencies that run up a floor: {wrong:#?}"
    );
}

#[test]
fn no_module_cycle_in_any_crate() {
    let mut found = Vec::new();
    for (dir, name, _) in FLOORS {
        for scc in cycles(&module_graph(&crate_src(dir))) {
            found.push(format!("{name}: {}", scc.join(" <-> ")));
        }
    }
    assert!(found.is_empty(), "module cycles: {found:#?}");
}

/// The library and binary sources the size rules apply to.
fn checked_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for (dir, _, _) in FLOORS {
        rust_files(&crate_src(dir), &mut files);
    }
    for entry in fs::read_dir(Path::new(ROOT).join("plugins"))
        .unwrap()
        .flatten()
    {
        if entry.file_name() != "sdk" {
            rust_files(&entry.path().join("src"), &mut files);
        }
    }
    files
}

#[test]
fn no_function_over_150_lines() {
    let mut long = Vec::new();
    for f in checked_files() {
        let code = code_of(&fs::read_to_string(&f).unwrap());
        for (name, line, n) in long_functions(&code, MAX_FN_LINES) {
            long.push(format!("{}:{line}: fn {name}: {n} lines", f.display()));
        }
    }
    assert!(
        long.is_empty(),
        "functions over {MAX_FN_LINES} lines: {long:#?}"
    );
}

#[test]
fn main_rs_is_a_thin_shell() {
    let n = fs::read_to_string(Path::new(ROOT).join("src/main.rs"))
        .unwrap()
        .lines()
        .count();
    assert!(
        n < 150,
        "src/main.rs has {n} lines (the commands live in src/cli/)"
    );
}

#[test]
fn no_string_errors_in_library_code() {
    let mut found = Vec::new();
    for f in checked_files() {
        let code = code_of(&fs::read_to_string(&f).unwrap());
        for line in string_results(&code) {
            found.push(format!("{}:{line}", f.display()));
        }
    }
    assert!(
        found.is_empty(),
        "Result<_, String> in library code: {found:#?}"
    );
}

/// Glob imports (`use a::b::*;`) in `code`, other than a `prelude::*`: the line numbers.
fn glob_imports(code: &str) -> Vec<usize> {
    code.lines()
        .enumerate()
        .filter(|(_, l)| {
            let t = l.trim_start().trim_start_matches("pub ");
            t.starts_with("use ") && t.trim_end().ends_with("::*;") && !t.contains("prelude::*")
        })
        .map(|(i, _)| i + 1)
        .collect()
}

#[test]
fn explicit_imports_outside_tests() {
    let mut found = Vec::new();
    for f in checked_files() {
        let code = code_of(&fs::read_to_string(&f).unwrap());
        for line in glob_imports(&code) {
            found.push(format!("{}:{line}", f.display()));
        }
    }
    assert!(found.is_empty(), "glob imports outside tests: {found:#?}");
}

#[test]
fn the_readers_read_what_they_claim() {
    // dependencies
    let toml = "[dependencies]\nkincal-model.workspace = true\nkincal-x = { path = \"x\" }\n\
                [dev-dependencies]\nkincal-test = { path = \"t\" }\n\
                [target.'cfg(unix)'.dependencies]\nkincal-unix = \"1\"\n";
    let deps: Vec<String> = kincal_dependencies(toml).into_iter().collect();
    assert_eq!(deps, ["kincal-model", "kincal-unix", "kincal-x"]);
    // edges and cycles
    let modules: BTreeSet<String> = ["a", "b", "b::c", "d"].map(String::from).into();
    let code = "use crate::b::c::Thing;\nuse crate::{d, b};\nfn f() { xcrate::a(); }";
    let e = edges_of(code, "a", &modules);
    assert_eq!(e, ["b", "b::c", "d"].map(String::from).into());
    let e = edges_of("use super::Item;", "b::c", &modules);
    assert_eq!(e, ["b"].map(String::from).into());
    let mut g = BTreeMap::new();
    g.insert("a".to_string(), ["b".to_string()].into());
    g.insert("b".to_string(), ["c".to_string()].into());
    g.insert("c".to_string(), ["a".to_string()].into());
    g.insert("d".to_string(), ["a".to_string()].into());
    assert_eq!(cycles(&g), vec![vec!["a", "b", "c"]]);
    g.insert("c".to_string(), BTreeSet::new());
    assert!(cycles(&g).is_empty());
    // function lengths: a 4-line fn, a nested one, a trait method without a body
    let code = "pub fn f() {\n    let a = 1;\n    a;\n}\nimpl X {\n    fn g(&self) {\n    }\n    fn h();\n}\n";
    assert_eq!(long_functions(code, 3), vec![("f".to_string(), 1, 4)]);
    assert!(long_functions(code, 4).is_empty());
    // test modules and comments are not code
    assert_eq!(
        code_of("fn a() {}\n#[cfg(test)]\nmod tests {}\n"),
        "fn a() {}"
    );
    assert_eq!(code_of("let x = 1; // crate::b"), "let x = 1; ");
    // Result<_, String>
    let code = "fn a() -> Result<(), String> {}\nfn b() -> Result<Vec<(u8, u8)>, String>\n\
                fn c() -> Result<String, Error>\nfn d() -> Result<(), MyString>\n";
    assert_eq!(string_results(code), vec![1, 2]);
    // glob imports
    let code =
        "use super::*;\nuse plotters::prelude::*;\npub use crate::a::*;\nuse crate::b::{c, d};\n";
    assert_eq!(glob_imports(code), vec![1, 3]);
}
