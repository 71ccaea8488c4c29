//! report.html of the shipped UR10e example (configs/ur10e-fixed-point.yaml), run through the
//! CLI: the file is self-contained, and, in headless Chromium, it opens with no console message
//! and no network request from the page, its script runs, the numbers it shows equal
//! report.json's, and a screenshot is taken. This file has its own harness (libtest-mimic): the
//! browser tests are reported *ignored* when no `chromium` is installed (`.ci/run` installs
//! Debian's package), never passed silently.

use libtest_mimic::{Arguments, Failed, Trial};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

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

fn self_contained() -> Result<(), Failed> {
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

fn numbers_static() -> Result<(), Failed> {
    let (_, html, json) = example();
    numbers_match(html, json)
}

/// What one headless Chromium run of a page saw.
struct BrowserRun {
    dom: String,
    console: Vec<String>,
    page_requests: Vec<String>,
}

fn browser() -> Option<PathBuf> {
    ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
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
fn browser_detects_errors_and_requests() -> Result<(), Failed> {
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

fn report_in_browser() -> Result<(), Failed> {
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
fn second_run_replaces_it() -> Result<(), Failed> {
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

fn main() {
    let args = Arguments::from_args();
    let no_browser = browser().is_none();
    if no_browser {
        eprintln!("report_html: no chromium installed: the browser tests are ignored");
    }
    let trials = vec![
        Trial::test("report_html_is_self_contained", self_contained),
        Trial::test("report_html_numbers_equal_report_json", numbers_static),
        Trial::test("second_run_replaces_report_html", second_run_replaces_it),
        Trial::test(
            "a_poor_fit_is_said_in_the_verdict",
            a_poor_fit_is_said_in_the_verdict,
        ),
        Trial::test(
            "large_runs_are_decimated_visibly",
            large_runs_are_decimated_visibly,
        ),
        Trial::test(
            "browser_detects_console_errors_and_page_requests",
            browser_detects_errors_and_requests,
        )
        .with_ignored_flag(no_browser),
        Trial::test(
            "report_html_in_chromium_no_errors_no_requests_numbers_match",
            report_in_browser,
        )
        .with_ignored_flag(no_browser),
    ];
    libtest_mimic::run(&args, trials).exit();
}
