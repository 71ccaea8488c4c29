//! report.html of the shipped UR10e example (configs/ur10e-fixed-point.yaml), run through the
//! CLI: the file is self-contained, and, in headless Chromium, it opens with no console message
//! and no network request from the page, its script runs, the numbers it shows equal
//! report.json's, and a screenshot is taken. The browser tests are reported *ignored* when
//! build.rs found no Chromium (`KINCAL_CHROMIUM`, else `chromium`, `chromium-browser` or
//! `google-chrome` on PATH; `.ci/run` installs Debian's package), never passed silently. The
//! pages of `plan` (report.html), `cross-validate` (crossval.html) and `score --out`
//! (score.html) are checked the same way against plan.json, crossval.json and score.json.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Why a check failed: the message, printed as it is by the test harness.
struct Failed(String);

impl<M: std::fmt::Display> From<M> for Failed {
    fn from(message: M) -> Self {
        Failed(message.to_string())
    }
}

impl std::fmt::Debug for Failed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The example's output set, written once: (temp dir kept alive, report.html, report.json).
fn example() -> &'static (tempfile::TempDir, String, serde_json::Value) {
    static RUN: OnceLock<(tempfile::TempDir, String, serde_json::Value)> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("out");
        let run = Command::new(env!("CARGO_BIN_EXE_kincal"))
            .args([
                "calibrate",
                "configs/ur10e-fixed-point.yaml",
                "--quiet",
                "--out",
            ])
            .arg(&out)
            .current_dir(root())
            .output()
            .expect("runs kincal");
        assert!(
            run.status.success(),
            "calibrate failed: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let html = std::fs::read_to_string(out.join("report.html")).expect("report.html written");
        let json = std::fs::read_to_string(out.join("report.json")).expect("report.json");
        (
            dir,
            html,
            serde_json::from_str(&json).expect("report.json parses"),
        )
    })
}

fn html_path() -> PathBuf {
    example().0.path().join("out/report.html")
}

/// What makes a page load something: a src/href/url() to another place, @import, fonts.
fn external_references(html: &str) -> Vec<String> {
    let lower = html.to_ascii_lowercase();
    let mut found = Vec::new();
    for attr in ["src=", "href=", "url(", "srcset=", "action=", "data="] {
        let mut at = 0;
        while let Some(i) = lower[at..].find(attr) {
            let start = at + i + attr.len();
            let v = lower[start..].trim_start_matches(['"', '\'', ' ']);
            if v.starts_with("http:") || v.starts_with("https:") || v.starts_with("//") {
                found.push(lower[at + i..(start + 40).min(lower.len())].to_string());
            }
            at = start;
        }
    }
    for word in [
        "@import",
        "@font-face",
        "<link",
        "<iframe",
        "fetch(",
        "xmlhttprequest",
    ] {
        if lower.contains(word) {
            found.push(word.to_string());
        }
    }
    found
}

#[test]
fn report_html_is_self_contained() -> Result<(), Failed> {
    let (_, html, _) = example();
    let refs = external_references(html);
    if !refs.is_empty() {
        return Err(format!("report.html loads from outside: {refs:?}").into());
    }
    for section in [
        "verdict",
        "parameters",
        "heatmap",
        "residuals",
        "distances",
        "outliers",
        "robot",
    ] {
        if !html.contains(&format!("id=\"{section}\"")) {
            return Err(format!("report.html has no `{section}` section").into());
        }
    }
    // the detector itself finds what it must
    let bad = r#"<img src="https://x.org/a.png"><style>@import 'a.css'</style>"#;
    assert_eq!(
        external_references(bad).len(),
        2,
        "{:?}",
        external_references(bad)
    );
    Ok(())
}

/// The text of the element that starts at `from` (up to its first `<`), and the `data-v`
/// attribute of that tag.
fn cell(html: &str, from: usize) -> Option<(String, f64)> {
    let tag_end = from + html[from..].find('>')?;
    let tag = &html[from..tag_end];
    let dv = tag.split("data-v=\"").nth(1)?.split('"').next()?;
    let text_end = tag_end + 1 + html[tag_end + 1..].find('<')?;
    Some((html[tag_end + 1..text_end].to_string(), dv.parse().ok()?))
}

/// The numbers the page (static or as dumped by the browser) shows equal report.json's.
fn numbers_match(html: &str, json: &serde_json::Value) -> Result<(), Failed> {
    let status = json["status"].as_str().ok_or("report.json: status")?;
    if !html.contains(&format!("<span id=\"status\">{status}</span>")) {
        return Err(format!("status `{status}` not shown").into());
    }
    for (id, key) in [
        ("cost-before", "initial_cost"),
        ("cost-after", "final_cost"),
    ] {
        let at = html
            .find(&format!("id=\"{id}\""))
            .ok_or(format!("no {id}"))?;
        let start = html[..at].rfind('<').ok_or("tag")?;
        let (text, v) = cell(html, start).ok_or(format!("{id}: no value"))?;
        let want = json[key].as_f64().ok_or(key)?;
        if v != want || text != format!("{:.6}", want * 1e6) {
            return Err(format!("{id}: shows {text} ({v}), report.json has {want}").into());
        }
    }
    // the predicted accuracy: shown exactly when report.json has one
    match json["predicted_rms"].as_f64() {
        Some(want) => {
            let at = html
                .find("id=\"predicted-rms\"")
                .ok_or("no predicted-rms")?;
            let start = html[..at].rfind('<').ok_or("tag")?;
            let (text, v) = cell(html, start).ok_or("predicted-rms: no value")?;
            if v != want || text != format!("{:.4} mm", want * 1e3) {
                return Err(
                    format!("predicted-rms: shows {text} ({v}), report.json has {want}").into(),
                );
            }
        }
        None if html.contains("id=\"predicted-rms\"") => {
            return Err("predicted-rms shown, report.json has none".into());
        }
        None => {}
    }
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
            .replace('"', "&quot;")
            .replace('\'', "&#39;")
    };
    let mut said: Vec<&str> = json["warnings"]
        .as_array()
        .ok_or("warnings")?
        .iter()
        .filter_map(|w| w.as_str())
        .collect();
    said.extend(json["refusal"].as_str());
    for w in said {
        // the browser's serialisation escapes only & < > in text
        let (a, b) = (
            esc(w),
            w.replace('&', "&amp;")
                .replace('<', "&lt;")
                .replace('>', "&gt;"),
        );
        if !(html.contains(&a) || html.contains(&b)) {
            return Err(format!("warning or refusal not shown: {w}").into());
        }
    }
    let params = json["parameters"].as_array().ok_or("parameters")?;
    assert!(params.len() > 20, "the example has all DH parameters");
    for p in params {
        let name = p["name"].as_str().ok_or("name")?;
        let unit = p["unit"].as_str().ok_or("unit")?;
        let want = p["estimate"].as_f64().ok_or("estimate")?;
        let row = html
            .find(&format!("data-name=\"{name}\""))
            .ok_or(format!("parameter {name} not shown"))?;
        let est = row + html[row..].find("<td class=\"est\"").ok_or("est cell")?;
        let (text, v) = cell(html, est).ok_or("est value")?;
        let shown = kincal::report::human_value(want, unit, false);
        if v != want || text != shown {
            return Err(format!(
                "{name}: shows `{text}` (data {v}), report.json has {want} (`{shown}`)"
            )
            .into());
        }
        let status = p["status"].as_str().ok_or("status")?;
        if !html[row..]
            .split("</tr>")
            .next()
            .unwrap_or("")
            .contains(&format!(">{status}<"))
        {
            return Err(format!("{name}: status `{status}` not shown").into());
        }
    }
    Ok(())
}

#[test]
fn report_html_numbers_equal_report_json() -> Result<(), Failed> {
    let (_, html, json) = example();
    // The example (0.08 mm pointing noise, 63 poses, 16 parameters) predicts 0.0951 mm of
    // tool-point error at its poses (measured 2026-12-24; +-20 % allowed: a change of the
    // covariance or of the sample moves it).
    const PREDICTED_MM: f64 = 0.0951;
    let p = json["predicted_rms"]
        .as_f64()
        .ok_or("report.json: no predicted_rms")?;
    if (p * 1e3 / PREDICTED_MM - 1.0).abs() > 0.2 {
        return Err(format!(
            "predicted_rms {:.5} mm, measured {PREDICTED_MM} mm",
            p * 1e3
        )
        .into());
    }
    numbers_match(html, json)
}

/// What one headless Chromium run of a page saw.
struct BrowserRun {
    dom: String,
    console: Vec<String>,
    page_requests: Vec<String>,
}

/// The Chromium build.rs found (`cfg(kincal_chromium)` is set with it).
fn browser() -> Option<PathBuf> {
    option_env!("KINCAL_CHROMIUM_BIN").map(PathBuf::from)
}

/// Open `page` in headless Chromium with a fresh profile: the DOM after its scripts ran, every
/// console message, and the network requests the page made (from the net log: requests of
/// the file:// page; Chromium's own background requests are not the page's).
fn open(page: &Path, screenshot: Option<&Path>) -> Result<BrowserRun, Failed> {
    let chromium = browser().ok_or("no chromium")?;
    let tmp = tempfile::tempdir().map_err(|e| e.to_string())?;
    let netlog = tmp.path().join("net.json");
    let base = |c: &mut Command| {
        c.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
        ]);
    };
    let url = format!("file://{}", page.display());
    let mut c = Command::new(&chromium);
    base(&mut c);
    c.arg(format!(
        "--user-data-dir={}",
        tmp.path().join("profile").display()
    ))
    .arg(format!("--log-net-log={}", netlog.display()))
    .args(["--virtual-time-budget=3000", "--dump-dom", &url]);
    let out = c.output().map_err(|e| format!("chromium: {e}"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    let console = stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE"))
        .map(str::to_string)
        .collect();
    let log = std::fs::read_to_string(&netlog).unwrap_or_default();
    let log: serde_json::Value = serde_json::from_str(&log)
        .or_else(|_| serde_json::from_str(&format!("{}]}}", log.trim_end().trim_end_matches(','))))
        .map_err(|e| format!("net log does not parse: {e}"))?;
    let mut page_requests = Vec::new();
    for ev in log["events"].as_array().into_iter().flatten() {
        let p = &ev["params"];
        let from_page = p["network_isolation_key"]
            .as_str()
            .is_some_and(|k| k.contains("file://"))
            || p["site_for_cookies"]
                .as_str()
                .is_some_and(|k| k.contains("file://"));
        if let (true, Some(u)) = (from_page, p["url"].as_str())
            && !page_requests.iter().any(|x| x == u)
        {
            page_requests.push(u.to_string());
        }
    }
    if let Some(png) = screenshot {
        let mut c = Command::new(&chromium);
        base(&mut c);
        c.arg(format!(
            "--user-data-dir={}",
            tmp.path().join("profile2").display()
        ))
        .arg(format!("--screenshot={}", png.display()))
        .args(["--window-size=1280,2400", &url]);
        let shot = c.output().map_err(|e| format!("chromium: {e}"))?;
        if !png.exists() {
            return Err(format!("no screenshot: {}", String::from_utf8_lossy(&shot.stderr)).into());
        }
    }
    Ok(BrowserRun {
        dom: String::from_utf8_lossy(&out.stdout).into_owned(),
        console,
        page_requests,
    })
}

/// The browser checks find a console error, an exception and a page request where there are.
#[test]
#[cfg_attr(
    not(kincal_chromium),
    ignore = "no chromium: install it or set KINCAL_CHROMIUM (build.rs)"
)]
fn browser_detects_console_errors_and_page_requests() -> Result<(), Failed> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let page = dir.path().join("bad.html");
    // port 9 on loopback: nothing answers, the request is still made
    std::fs::write(
        &page,
        "<!DOCTYPE html><html><body><img src=\"http://127.0.0.1:9/x.png\">\
         <script>console.error('boom'); throw new Error('bad thing');</script></body></html>",
    )
    .map_err(|e| e.to_string())?;
    let run = open(&page, None)?;
    let all = run.console.join("\n");
    if !(all.contains("boom") && all.contains("bad thing")) {
        return Err(format!("console not caught: {all:?}").into());
    }
    if !run.page_requests.iter().any(|u| u.contains("127.0.0.1:9")) {
        return Err(format!("page request not caught: {:?}", run.page_requests).into());
    }
    Ok(())
}

#[test]
#[cfg_attr(
    not(kincal_chromium),
    ignore = "no chromium: install it or set KINCAL_CHROMIUM (build.rs)"
)]
fn report_html_in_chromium_no_errors_no_requests_numbers_match() -> Result<(), Failed> {
    let (dir, _, json) = example();
    let png = dir.path().join("report.png");
    let run = open(&html_path(), Some(&png))?;
    if !run.console.is_empty() {
        return Err(format!("console messages: {:?}", run.console).into());
    }
    if !run.page_requests.is_empty() {
        return Err(format!("network requests: {:?}", run.page_requests).into());
    }
    if !run.dom.contains("data-ready=\"1\"") {
        return Err("the page's script did not run to its end".into());
    }
    numbers_match(&run.dom, json)?;
    let size = std::fs::metadata(&png).map_err(|e| e.to_string())?.len();
    let head = std::fs::read(&png).map_err(|e| e.to_string())?;
    if size < 50_000 || !head.starts_with(b"\x89PNG") {
        return Err(format!("screenshot {} is not a page ({size} bytes)", png.display()).into());
    }
    if let Ok(keep) = std::env::var("KINCAL_REPORT_SCREENSHOT") {
        std::fs::copy(&png, keep).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A second run into the same directory replaces the set, report.html included (it is one of
/// kincal's own files, not a foreign one that would make the directory refused).
#[test]
fn second_run_replaces_report_html() -> Result<(), Failed> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let out = dir.path().join("out");
    let mut ids = Vec::new();
    for _ in 0..2 {
        let run = Command::new(env!("CARGO_BIN_EXE_kincal"))
            .args([
                "calibrate",
                "configs/ur10e-fixed-point.yaml",
                "--quiet",
                "--out",
            ])
            .arg(&out)
            .current_dir(root())
            .output()
            .map_err(|e| e.to_string())?;
        if !run.status.success() {
            return Err(format!(
                "exit {:?}: {}",
                run.status.code(),
                String::from_utf8_lossy(&run.stderr)
            )
            .into());
        }
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("report.json")).map_err(|e| e.to_string())?,
        )
        .map_err(|e| e.to_string())?;
        let id = json["run_id"].as_str().ok_or("run_id")?.to_string();
        let html = std::fs::read_to_string(out.join("report.html")).map_err(|e| e.to_string())?;
        if !html.contains(&format!("<meta name=\"kincal-run\" content=\"{id}\">")) {
            return Err(format!("report.html is not of run {id}").into());
        }
        ids.push(id);
    }
    if ids[0] == ids[1] {
        return Err("the second run did not replace the set".into());
    }
    Ok(())
}

/// Above 3000 point rows the page embeds every k-th row and says so on the plot: 3 x 1100
/// simulated poses embed every 2nd row (1650 points), the largest residuals still come from
/// every row.
#[test]
fn large_runs_are_decimated_visibly() -> Result<(), Failed> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let d = dir.path();
    std::fs::copy(root().join("robots/ur10e.dh.yaml"), d.join("ur10e.dh.yaml"))
        .map_err(|e| e.to_string())?;
    std::fs::write(
        d.join("spec.yaml"),
        "robot: {dh: ur10e.dh.yaml}\nunits: {length: mm, angle: deg}\ntruth: {length: 0.5, angle: 0.05}\ntool: [0, 0, 120]\npoints: 3\nposes_per_point: 1100\norientation_spread: 50\npointing_noise: 0.05\nseed: 11\n",
    )
    .map_err(|e| e.to_string())?;
    let kincal = |args: &[&str]| -> Result<(), Failed> {
        let o = Command::new(env!("CARGO_BIN_EXE_kincal"))
            .args(args)
            .current_dir(d)
            .output()
            .map_err(|e| e.to_string())?;
        if o.status.success() {
            Ok(())
        } else {
            Err(String::from_utf8_lossy(&o.stderr).into_owned().into())
        }
    };
    kincal(&["--quiet", "simulate", "spec.yaml", "--out", "sim"])?;
    kincal(&["--quiet", "calibrate", "sim/config.yaml", "--out", "out"])?;
    let html = std::fs::read_to_string(d.join("out/report.html")).map_err(|e| e.to_string())?;
    let note = "decimated: 1 row in 2 of 3300 shown (1650 points)";
    if !html.contains(note) {
        return Err(format!("the plot does not say `{note}`").into());
    }
    let json = html
        .split("id=\"points\">")
        .nth(1)
        .and_then(|s| s.split("</script>").next())
        .ok_or("no embedded points")?;
    let pts: Vec<serde_json::Value> = serde_json::from_str(json).map_err(|e| e.to_string())?;
    if pts.len() != 1650 {
        return Err(format!("{} points embedded, 1650 expected", pts.len()).into());
    }
    if html.matches("class=\"pt\"").count() != 2 * 1650 {
        return Err("not one grey and one blue mark per embedded point".into());
    }
    Ok(())
}

/// A poor fit published with `--accept-poor-fit` (two joint columns of the example swapped) is
/// said first, in the verdict, marked as bad.
#[test]
fn a_poor_fit_is_said_in_the_verdict() -> Result<(), Failed> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let d = dir.path();
    let csv = std::fs::read_to_string(root().join("configs/data/ur10e-probe.csv"))
        .map_err(|e| e.to_string())?;
    let swapped: Vec<String> = csv
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            // the rows' values, not the header: the data no longer match the column names
            if f.len() > 4 && f[0] != "series" {
                f.swap(3, 4);
            }
            f.join(",")
        })
        .collect();
    std::fs::write(d.join("probe.csv"), swapped.join("\n") + "\n").map_err(|e| e.to_string())?;
    std::fs::write(
        d.join("run.yaml"),
        format!(
            "robot: {{dh: {}}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\noutput: {{dir: out}}\n",
            root().join("robots/ur10e.dh.yaml").display()
        ),
    )
    .map_err(|e| e.to_string())?;
    let o = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["calibrate", "--quiet", "--accept-poor-fit", "run.yaml"])
        .current_dir(d)
        .output()
        .map_err(|e| e.to_string())?;
    if o.status.code() != Some(0) {
        return Err(format!(
            "exit {:?}: {}",
            o.status.code(),
            String::from_utf8_lossy(&o.stderr)
        )
        .into());
    }
    let html = std::fs::read_to_string(d.join("out/report.html")).map_err(|e| e.to_string())?;
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("out/report.json")).map_err(|e| e.to_string())?,
    )
    .map_err(|e| e.to_string())?;
    if json["poor_fit"]["accepted"] != true {
        return Err(format!("not a poor fit: {}", json["poor_fit"]).into());
    }
    let verdict = html
        .split("<section id=\"verdict\" class=\"verdict bad\">")
        .nth(1)
        .and_then(|s| s.split("</section>").next())
        .ok_or("the verdict is not marked bad")?;
    if !verdict.contains("<b>Poor fit (published with --accept-poor-fit):</b>") {
        return Err(format!("poor fit not said in the verdict: {verdict}").into());
    }
    numbers_match(&html, &json)
}

/// `kincal ARGS --out DIR` in the checkout: the page `page` written in DIR and the command's
/// JSON file `json` there (the temp dir is kept alive with them).
fn command_page(
    args: &[&str],
    setup: impl FnOnce(&Path) -> Vec<String>,
    page: &str,
    json: &str,
) -> (tempfile::TempDir, String, serde_json::Value) {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("out");
    let extra = setup(dir.path());
    let run = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(args)
        .args(&extra)
        .arg("--out")
        .arg(&out)
        .current_dir(root())
        .output()
        .expect("runs kincal");
    assert!(
        run.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let html = std::fs::read_to_string(out.join(page)).expect("the page written");
    let text = std::fs::read_to_string(out.join(json)).expect("the command's JSON");
    (
        dir,
        html,
        serde_json::from_str(&text).expect("the JSON parses"),
    )
}

/// `kincal plan configs/plan-ur10e.yaml --out DIR`: report.html and plan.json.
fn plan_page() -> &'static (tempfile::TempDir, String, serde_json::Value) {
    static RUN: OnceLock<(tempfile::TempDir, String, serde_json::Value)> = OnceLock::new();
    RUN.get_or_init(|| {
        command_page(
            &["plan", "configs/plan-ur10e.yaml", "--quiet"],
            |_| Vec::new(),
            "report.html",
            "plan.json",
        )
    })
}

/// `kincal cross-validate --by measurement` of the shipped UR10e data as three placements (one
/// probe-point measurement each): crossval.html and crossval.json (the page is not named
/// report.html: without --out the directory is the config's calibrate set).
fn crossval_page() -> &'static (tempfile::TempDir, String, serde_json::Value) {
    static RUN: OnceLock<(tempfile::TempDir, String, serde_json::Value)> = OnceLock::new();
    RUN.get_or_init(|| {
        command_page(
            &["cross-validate", "--by", "measurement", "--quiet"],
            |dir| {
                let csv = std::fs::read_to_string(root().join("configs/data/ur10e-probe.csv"))
                    .expect("shipped data");
                let header = csv.lines().next().expect("header");
                let mut cfg = format!(
                    "robot: {{dh: {}}}\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nmeasurements:\n",
                    root().join("robots/ur10e.dh.yaml").display()
                );
                for k in 0..3 {
                    let rows: Vec<&str> = csv
                        .lines()
                        .filter(|l| l.starts_with(&format!("p{k},")))
                        .collect();
                    assert!(rows.len() > 10);
                    std::fs::write(
                        dir.join(format!("p{k}.csv")),
                        format!("{header}\n{}\n", rows.join("\n")),
                    )
                    .expect("write data");
                    cfg.push_str(&format!(
                        "  - {{name: m{k}, type: probe-point, file: p{k}.csv}}\n"
                    ));
                }
                let path = dir.join("cv.yaml");
                std::fs::write(&path, cfg).expect("write config");
                vec![path.display().to_string()]
            },
            "crossval.html",
            "crossval.json",
        )
    })
}

/// The cells of the row `data-name="name"` of the table `id="table"`: (text, data-v; None
/// for an empty data-v or a text cell).
fn row_cells(html: &str, table: &str, name: &str) -> Result<Vec<(String, Option<f64>)>, Failed> {
    let t = html
        .find(&format!("<table class=\"sortable\" id=\"{table}\""))
        .ok_or(format!("no table {table}"))?;
    let body = &html[t..t + html[t..].find("</table>").ok_or("table end")?];
    let r = body
        .find(&format!("data-name=\"{name}\""))
        .ok_or(format!("{table}: no row {name}"))?;
    let row = &body[r..r + body[r..].find("</tr>").ok_or("row end")?];
    let mut cells = Vec::new();
    for td in row.split("<td").skip(1) {
        let (tag, rest) = td.split_once('>').ok_or("cell")?;
        let text = rest.split('<').next().unwrap_or("").to_string();
        let v = tag
            .split("data-v=\"")
            .nth(1)
            .and_then(|v| v.split('"').next())
            .and_then(|v| v.parse().ok());
        cells.push((text, v));
    }
    Ok(cells)
}

/// A cell shows the JSON's number `want` (`data-v` exactly, text as `shown`), or `-` for null.
fn cell_equals(
    what: &str,
    cell: Option<&(String, Option<f64>)>,
    want: &serde_json::Value,
    shown: impl Fn(f64) -> String,
) -> Result<(), Failed> {
    let (text, v) = cell.ok_or(format!("{what}: no cell"))?;
    match want.as_f64() {
        Some(w) if *v == Some(w) && *text == shown(w) => Ok(()),
        None if want.is_null() && v.is_none() && text == "-" => Ok(()),
        _ => Err(format!("{what}: shows `{text}` ({v:?}), the JSON has {want}").into()),
    }
}

fn sections(html: &str, ids: &[&str]) -> Result<(), Failed> {
    let refs = external_references(html);
    if !refs.is_empty() {
        return Err(format!("the page loads from outside: {refs:?}").into());
    }
    for id in ids {
        if !html.contains(&format!("id=\"{id}\"")) {
            return Err(format!("the page has no `{id}` section").into());
        }
    }
    Ok(())
}

/// The plan page shows plan.json's numbers: the predictions, every parameter's std planned
/// and random, a row per joint and every pose to add.
fn plan_numbers_match(html: &str, json: &serde_json::Value) -> Result<(), Failed> {
    let f4 = |v: f64| format!("{v:.4}");
    for (col, design) in [(1, "planned"), (2, "random")] {
        let cells = row_cells(html, "designs", "new_pose_rms_mm")?;
        cell_equals(
            &format!("{design} new-pose RMS"),
            cells.get(col),
            &json[design]["new_pose_rms_mm"],
            f4,
        )?;
        let cells = row_cells(html, "designs", "observability_index")?;
        cell_equals(
            &format!("{design} observability"),
            cells.get(col),
            &json[design]["observability_index"],
            |v| format!("{v:.4e}"),
        )?;
    }
    let params = json["parameters"].as_array().ok_or("parameters")?;
    assert!(params.len() > 20, "the plan has all DH parameters");
    let mut estimated = 0;
    for p in params {
        let name = p["name"].as_str().ok_or("name")?;
        let cells = row_cells(html, "params", name)?;
        cell_equals(
            &format!("{name} std planned"),
            cells.get(1),
            &p["std_planned"],
            f4,
        )?;
        cell_equals(
            &format!("{name} std random"),
            cells.get(2),
            &p["std_random"],
            f4,
        )?;
        let status = p["status"].as_str().ok_or("status")?;
        if cells.get(5).map(|c| c.0.as_str()) != Some(status) {
            return Err(format!("{name}: status `{status}` not shown: {cells:?}").into());
        }
        estimated += usize::from(p["std_planned"].is_number());
    }
    assert!(estimated > 10, "the example estimates most parameters");
    for j in json["joints"].as_array().ok_or("joints")? {
        let name = j.as_str().ok_or("joint name")?;
        let cells = row_cells(html, "joint-ranges", name)?;
        let (min, max) = (cells[1].1.ok_or("min")?, cells[2].1.ok_or("max")?);
        if !(min <= max
            && cells[5]
                .1
                .is_some_and(|s| s >= 0.0 && s <= max - min + 1e-9))
        {
            return Err(format!("{name}: range/step do not add up: {cells:?}").into());
        }
    }
    let poses = json["added_poses"].as_array().ok_or("added_poses")?.len();
    let t = html.find("id=\"pose-table\"").ok_or("no pose table")?;
    let rows = html[t..]
        .split("</table>")
        .next()
        .unwrap_or("")
        .matches("<tr><td>p")
        .count();
    if poses == 0 || rows != poses {
        return Err(format!("{rows} poses shown, plan.json adds {poses}").into());
    }
    Ok(())
}

#[test]
fn plan_report_html_is_self_contained_numbers_equal_plan_json() -> Result<(), Failed> {
    let (_, html, json) = plan_page();
    sections(
        html,
        &["verdict", "parameters", "std-chart", "joints", "poses"],
    )?;
    plan_numbers_match(html, json)?;
    // the check itself finds a wrong number
    let wrong = html.replacen("id=\"designs\"", "id=\"designs\" ", 1);
    let want = json["planned"]["new_pose_rms_mm"].as_f64().ok_or("rms")?;
    let wrong = wrong.replacen(&format!("data-v=\"{want:e}\""), "data-v=\"1e0\"", 1);
    assert!(plan_numbers_match(&wrong, json).is_err());
    Ok(())
}

#[test]
#[cfg_attr(
    not(kincal_chromium),
    ignore = "no chromium: install it or set KINCAL_CHROMIUM (build.rs)"
)]
fn plan_report_html_in_chromium_no_errors_no_requests_numbers_match() -> Result<(), Failed> {
    let (dir, _, json) = plan_page();
    let png = dir.path().join("plan.png");
    let run = open(&dir.path().join("out/report.html"), Some(&png))?;
    if !run.console.is_empty() {
        return Err(format!("console messages: {:?}", run.console).into());
    }
    if !run.page_requests.is_empty() {
        return Err(format!("network requests: {:?}", run.page_requests).into());
    }
    if !run.dom.contains("data-ready=\"1\"") {
        return Err("the page's script did not run to its end".into());
    }
    plan_numbers_match(&run.dom, json)?;
    let head = std::fs::read(&png).map_err(|e| e.to_string())?;
    if head.len() < 50_000 || !head.starts_with(b"\x89PNG") {
        return Err(format!("screenshot {} is not a page", png.display()).into());
    }
    Ok(())
}

/// The cross-validation page shows crossval.json's numbers: the geometric mean and every
/// fold's left-out figures, nominal and refit.
#[test]
fn crossval_html_is_self_contained_numbers_equal_crossval_json() -> Result<(), Failed> {
    let (dir, html, json) = crossval_page();
    if dir.path().join("out/report.html").exists() {
        return Err("cross-validate wrote report.html (calibrate's page name)".into());
    }
    crossval_numbers_match(html, json)
}

fn crossval_numbers_match(html: &str, json: &serde_json::Value) -> Result<(), Failed> {
    sections(html, &["verdict", "folds", "chart"])?;
    let mm = |v: f64| format!("{:.4}", v * 1e3);
    let best = json["best"].as_u64().ok_or("best")? as usize;
    let settings = json["settings"].as_array().ok_or("settings")?;
    let want = settings[best]["consistency_gmean"]
        .as_f64()
        .ok_or("gmean")?;
    let at = html.find("id=\"gmean\"").ok_or("no geometric mean")?;
    let (text, v) = cell(html, html[..at].rfind('<').ok_or("tag")?).ok_or("gmean value")?;
    if v != want || text != mm(want) {
        return Err(format!("geometric mean shows {text} ({v}), crossval.json has {want}").into());
    }
    let mut folds = 0;
    for (i, st) in settings.iter().enumerate() {
        for f in st["folds"].as_array().ok_or("folds")? {
            let name = f["left_out"].as_str().ok_or("left_out")?;
            let cells = row_cells(html, &format!("folds-{i}"), name)?;
            for (c, (side, key)) in [
                ("nominal", "consistency"),
                ("calibrated", "consistency"),
                ("nominal", "rms"),
                ("calibrated", "rms"),
                ("nominal", "distance_error"),
                ("calibrated", "distance_error"),
            ]
            .into_iter()
            .enumerate()
            {
                cell_equals(
                    &format!("{name} {side} {key}"),
                    cells.get(c + 1),
                    &f[side][key],
                    mm,
                )?;
            }
            if cells.get(7).map(|c| c.0.as_str()) != f["status"].as_str() {
                return Err(format!("{name}: status not shown: {cells:?}").into());
            }
            folds += 1;
        }
    }
    if folds != 3 {
        return Err(format!("{folds} folds shown, the data has 3 measurements").into());
    }
    Ok(())
}

/// `page` (in `dir`/out) opens in Chromium with no console message and no request, and its
/// script runs to its end.
fn clean_in_chromium(dir: &Path, page: &str) -> Result<String, Failed> {
    let run = open(&dir.join("out").join(page), None)?;
    if !run.console.is_empty() {
        return Err(format!("{page}: console messages: {:?}", run.console).into());
    }
    if !run.page_requests.is_empty() {
        return Err(format!("{page}: network requests: {:?}", run.page_requests).into());
    }
    if !run.dom.contains("data-ready=\"1\"") {
        return Err(format!("{page}: the script did not run to its end").into());
    }
    Ok(run.dom)
}

#[test]
#[cfg_attr(
    not(kincal_chromium),
    ignore = "no chromium: install it or set KINCAL_CHROMIUM (build.rs)"
)]
fn crossval_and_score_html_in_chromium_no_errors_no_requests_numbers_match() -> Result<(), Failed> {
    let (dir, _, json) = crossval_page();
    crossval_numbers_match(&clean_in_chromium(dir.path(), "crossval.html")?, json)?;
    let (dir, _, json) = score_page();
    score_numbers_match(&clean_in_chromium(dir.path(), "score.html")?, json)
}

/// `kincal score configs/ur10e-fixed-point.yaml --model nominal=... --model calibrated=...
/// --out DIR` (the example's calibration): score.html and score.json.
fn score_page() -> &'static (tempfile::TempDir, String, serde_json::Value) {
    static RUN: OnceLock<(tempfile::TempDir, String, serde_json::Value)> = OnceLock::new();
    RUN.get_or_init(|| {
        let calibrated = example().0.path().join("out/calibrated.dh.yaml");
        command_page(
            &[
                "score",
                "configs/ur10e-fixed-point.yaml",
                "--model",
                "nominal=robots/ur10e.dh.yaml",
            ],
            |_| {
                vec![
                    "--model".into(),
                    format!("calibrated={}", calibrated.display()),
                ]
            },
            "score.html",
            "score.json",
        )
    })
}

/// The score page shows score.json's numbers for every set and model, the best of a set bold.
#[test]
fn score_html_is_self_contained_numbers_equal_score_json() -> Result<(), Failed> {
    let (_, html, json) = score_page();
    score_numbers_match(html, json)
}

fn score_numbers_match(html: &str, json: &serde_json::Value) -> Result<(), Failed> {
    sections(html, &["verdict", "scores"])?;
    let mm = |v: f64| format!("{:.4}", v * 1e3);
    let models: Vec<&str> = json["models"]
        .as_array()
        .ok_or("models")?
        .iter()
        .filter_map(|m| m.as_str())
        .collect();
    let rows = json["rows"].as_array().ok_or("rows")?;
    let sets = json["sets"].as_array().ok_or("sets")?;
    assert!(!sets.is_empty() && models.len() == 2);
    for set in sets {
        let set = set.as_str().ok_or("set")?;
        let cells = row_cells(html, "score-table", set)?;
        for (k, m) in models.iter().enumerate() {
            let r = rows
                .iter()
                .find(|r| r["model"] == *m && r["set"] == set)
                .ok_or(format!("score.json: no {m} on {set}"))?;
            let what = format!("{m} on {set}");
            cell_equals(
                &what,
                cells.get(2 + 2 * k),
                &r["metrics"]["consistency"],
                mm,
            )?;
            cell_equals(
                &what,
                cells.get(3 + 2 * k),
                &r["metrics"]["distance_error"],
                mm,
            )?;
        }
        let t = html
            .find(&format!("<tr data-name=\"{set}\""))
            .ok_or("row")?;
        let row = html[t..].split("</tr>").next().unwrap_or("");
        if row.matches("class=\"best\"").count() != 1 {
            return Err(format!("{set}: the best model is not marked once: {row}").into());
        }
    }
    Ok(())
}

/// `score --out` at a file: refused, naming the directory, exit non-zero, nothing written.
#[test]
fn score_out_at_a_file_is_refused() -> Result<(), Failed> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let file = dir.path().join("taken");
    std::fs::write(&file, "x").map_err(|e| e.to_string())?;
    let run = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args([
            "score",
            "configs/ur10e-fixed-point.yaml",
            "--model",
            "nominal=robots/ur10e.dh.yaml",
            "--out",
        ])
        .arg(&file)
        .current_dir(root())
        .output()
        .map_err(|e| e.to_string())?;
    let err = String::from_utf8_lossy(&run.stderr);
    if run.status.success() || !err.contains(&format!("output dir {}", file.display())) {
        return Err(format!("exit {:?}, stderr: {err}", run.status.code()).into());
    }
    if std::fs::read_to_string(&file).map_err(|e| e.to_string())? != "x" {
        return Err("the file was changed".into());
    }
    Ok(())
}
