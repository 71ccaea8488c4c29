//! `report.html`: one self-contained page per output set (inline CSS, inline SVG, a small
//! inline script; no network, no external fonts). Verdict first, then the parameters (sortable)
//! with a correlation heat map, residuals per series before/after (nominal grey, calibrated
//! blue, as the SVGs), the seed paper's Fig. 4 distances (`distances.svg` inlined), outliers
//! and the largest residuals with file:line, and three orthographic projections of the robot.
//!
//! Linear in the data: [`HtmlPoints`] sees each point group once while the report is rendered
//! and keeps at most [`HTML_POINTS`] points (every k-th row, deterministic; the plot says so)
//! and the [`WORST_POINTS`] largest residuals after calibration.
//!
//! The same skeleton (page start/end, CSS, script, sortable tables, inlined figures) makes the
//! pages of `kincal plan` ([`render_plan`], `report.html`) and `kincal cross-validate`
//! ([`render_crossval`], `crossval.html`).

use crate::format::{cost_summary, human_value};
use crate::report_data::{GroupPoints, Report};
use crate::run::{Outcome, Run};
use serde::Serialize;
use std::fmt::Write as _;

/// Most points embedded in the page (plot and hover data); above, every k-th row is kept.
pub const HTML_POINTS: usize = 3000;

/// Largest residuals after calibration listed with their file:line.
pub const WORST_POINTS: usize = 10;

/// Recorded poses the robot projections draw.
pub const ROBOT_POSES: usize = 3;

/// One embedded point: where it came from and its residual before/after.
#[derive(Debug, Clone, Serialize)]
struct Pt {
    /// Series (`measurement/series`).
    s: String,
    /// Row index within the measurement.
    r: usize,
    /// file:line (or what the source gives).
    o: String,
    /// Joint values (deg for revolute joints, mm for prismatic), rounded.
    q: Vec<f64>,
    /// Distance from the series mean before (mm).
    b: f64,
    /// After (mm).
    a: f64,
}

/// What the page keeps of the point groups, filled one group at a time ([`HtmlPoints::add`]).
pub struct HtmlPoints {
    every: usize,
    total: usize,
    seen: usize,
    points: Vec<Pt>,
    /// series start index in `points` and its name
    series: Vec<(usize, String)>,
    worst: Vec<Pt>,
    /// (measurement index, row) of the poses the robot view draws
    poses: Vec<(usize, usize)>,
}

impl HtmlPoints {
    /// For a run of `rows_total` point rows.
    pub fn new(rows_total: usize) -> HtmlPoints {
        HtmlPoints {
            every: rows_total.div_ceil(HTML_POINTS).max(1),
            total: rows_total,
            seen: 0,
            points: Vec::new(),
            series: Vec::new(),
            worst: Vec::new(),
            poses: Vec::new(),
        }
    }

    /// Add one point group (in order).
    pub fn add(&mut self, run: &Run, gp: &GroupPoints) {
        let inst = &run.problem.instances[gp.k];
        let name = format!("{}/{}", inst.name, gp.group.name);
        let (mb, ma) = (mean3(&gp.before), mean3(&gp.after));
        let kinds = &run.problem.model.joint_kinds;
        let make = |r: usize, b: &[f64; 3], a: &[f64; 3]| Pt {
            s: name.clone(),
            r,
            o: inst
                .origin
                .get(r)
                .map(|o| o.to_string())
                .unwrap_or_default(),
            q: (r < inst.q.len())
                .then(|| &inst.q[r])
                .into_iter()
                .flatten()
                .enumerate()
                .map(|(j, v)| {
                    let x = if kinds.get(j) == Some(&crate::model::JointKind::Prismatic) {
                        v * 1e3
                    } else {
                        v.to_degrees()
                    };
                    (x * 1e4).round() / 1e4
                })
                .collect(),
            b: round6(dist3(b, &mb) * 1e3),
            a: round6(dist3(a, &ma) * 1e3),
        };
        self.series.push((self.points.len(), name.clone()));
        if self.poses.len() < ROBOT_POSES
            && let Some(&r) = gp.group.rows.first()
        {
            self.poses.push((gp.k, r));
        }
        let rows = gp.group.rows.iter().filter(|&&r| r < inst.q.len());
        for ((&r, b), a) in rows.zip(&gp.before).zip(&gp.after) {
            let d = dist3(a, &ma) * 1e3;
            let worst_min = self.worst.last().map_or(f64::NEG_INFINITY, |p| p.a);
            if self.worst.len() < WORST_POINTS || d > worst_min {
                let p = make(r, b, a);
                let at = self.worst.partition_point(|w| w.a >= p.a);
                self.worst.insert(at, p);
                self.worst.truncate(WORST_POINTS);
            }
            if self.seen.is_multiple_of(self.every) {
                self.points.push(make(r, b, a));
            }
            self.seen += 1;
        }
    }

    /// True when the page shows a sample of the rows.
    fn decimated(&self) -> bool {
        self.every > 1
    }
}

fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

fn mean3(pts: &[[f64; 3]]) -> [f64; 3] {
    let mut m = [0.0; 3];
    for p in pts {
        for c in 0..3 {
            m[c] += p[c] / pts.len() as f64;
        }
    }
    m
}

fn dist3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// HTML-escape text.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

const NOMINAL: &str = "#808080";
const CALIBRATED: &str = "#1f77b4";

/// The page loads nothing: inline style and script only (a request would be blocked and
/// reported on the browser's console).
const CSP: &str =
    "default-src 'none'; style-src 'unsafe-inline'; script-src 'unsafe-inline'; img-src data:";

const CSS: &str = "body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:0 auto;max-width:1200px;padding:0 16px 40px;color:#222}\
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:4px;margin-top:32px}\
.verdict{border-left:6px solid #2a2;padding:8px 16px;background:#f4fbf4}.verdict.bad{border-color:#c22;background:#fdf3f3}\
.verdict.warn{border-color:#d80;background:#fff8ec}.big{font-size:1.3em;font-weight:600}\
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 6px;text-align:right}\
td:first-child,th:first-child,td.l,th.l{text-align:left}th{background:#f0f0f0;cursor:pointer;user-select:none}\
tr.weak td{background:#fff8e0}tr.best td,td.best{font-weight:600}tr.unidentifiable td,tr.fixed td{color:#777}\
ul.warn li{margin:4px 0}.note{color:#555;font-size:13px}svg{font-family:sans-serif;font-size:11px}\
#tip{position:fixed;display:none;background:#fff;border:1px solid #888;padding:6px 8px;font-size:12px;pointer-events:none;box-shadow:2px 2px 6px #0003;max-width:420px}\
.pt{cursor:pointer}.pt:hover{stroke:#000;stroke-width:1}.views{display:flex;flex-wrap:wrap;gap:8px}\
#sel{font-size:13px;background:#f7f7f7;padding:6px;min-height:1.2em}.legend span{display:inline-block;width:12px;height:12px;margin:0 4px 0 12px;vertical-align:middle}";

const SCRIPT: &str = r#"(function(){
var P=JSON.parse(document.getElementById('points').textContent);
var tip=document.getElementById('tip'),sel=document.getElementById('sel');
function mm(v){return v===null?'-':v.toFixed(4);}
function txt(p){return p.o+' | series '+p.s+' | row '+p.r+' | joints ['+p.q.join(', ')+'] (deg; mm if prismatic) | residual '+mm(p.b)+' mm before, '+mm(p.a)+' mm after';}
document.querySelectorAll('.pt').forEach(function(c){
 var p=P[+c.getAttribute('data-i')];
 c.addEventListener('mousemove',function(e){tip.textContent=txt(p);tip.style.display='block';tip.style.left=(e.clientX+12)+'px';tip.style.top=(e.clientY+12)+'px';});
 c.addEventListener('mouseleave',function(){tip.style.display='none';});
 c.addEventListener('click',function(){sel.textContent=txt(p);});
});
document.querySelectorAll('table.sortable th').forEach(function(th,col){
 th.addEventListener('click',function(){
  var tb=th.closest('table').tBodies[0],rows=Array.prototype.slice.call(tb.rows);
  var dir=th.getAttribute('data-dir')==='asc'?-1:1;th.setAttribute('data-dir',dir>0?'asc':'desc');
  rows.sort(function(a,b){var x=a.cells[col].getAttribute('data-v'),y=b.cells[col].getAttribute('data-v');
   if(x!==null&&y!==null&&x!==''&&y!==''){return dir*(parseFloat(x)-parseFloat(y));}
   return dir*a.cells[col].textContent.localeCompare(b.cells[col].textContent);});
  rows.forEach(function(r){tb.appendChild(r);});
 });
});
document.body.setAttribute('data-ready','1');
})();"#;

/// The page of a run: `report` as written to report.json, `points` filled during rendering,
/// `distances_svg` the text of distances.svg (inlined).
pub fn render(
    run: &Run,
    out: &Outcome,
    report: &Report,
    points: &HtmlPoints,
    distances_svg: Option<&str>,
) -> String {
    let mut h = String::with_capacity(256 * 1024);
    let run_note = if report.run_id.is_empty() {
        String::new()
    } else {
        format!(", run <code>{}</code>", esc(&report.run_id))
    };
    page_start(
        &mut h,
        "kincal calibration report",
        &report.run_id,
        &format!(
            "config <code>{}</code>, error model <code>{}</code>, solver <code>{}</code>, kincal {}{run_note}",
            esc(&report.config),
            esc(&report.model),
            esc(&report.solver),
            esc(&report.kincal_version),
        ),
    );
    verdict(&mut h, report);
    if let Some(sel) = &report.model_selection {
        selection(&mut h, sel);
    }
    parameters(&mut h, run, out, report);
    residuals(&mut h, report, points);
    if let Some(svg) = distances_svg {
        figure(
            &mut h,
            "distances",
            "Distances between tool points (seed Fig. 4)",
            "The distance between the computed tool points of every pair of poses of a series: \
             zero for a perfect model (the points are one physical point). Nominal grey, calibrated blue.",
            svg,
        );
    }
    outliers(&mut h, report, points);
    robot(&mut h, run, out, report, points);
    let json = serde_json::to_string(&points.points).unwrap_or_else(|_| "[]".into());
    page_end(&mut h, &json);
    h
}

/// The start of every kincal page (calibrate, plan, cross-validate): doctype, the policy that
/// forbids loading anything, the inline CSS, the title and a note line (`note_html`, escaped by
/// the caller).
fn page_start(h: &mut String, title: &str, run_id: &str, note_html: &str) {
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <meta http-equiv=\"Content-Security-Policy\" content=\"{CSP}\">\
         <meta name=\"kincal-run\" content=\"{}\">\
         <title>{}</title><style>{CSS}</style></head><body>\
         <h1>{}</h1><p class=\"note\">{note_html}</p>",
        esc(run_id),
        esc(title),
        esc(title),
    );
}

/// The end of every kincal page: the tooltip, the embedded points (`points_json`, a JSON
/// array; `[]` for pages without hoverable points) and the script (sortable tables, hover).
fn page_end(h: &mut String, points_json: &str) {
    let _ = writeln!(
        h,
        "<div id=\"tip\"></div><script type=\"application/json\" id=\"points\">{}</script>\
         <script>{SCRIPT}</script></body></html>",
        points_json.replace("</", "<\\/")
    );
}

/// The head of a sortable table: `cols` are (label, left-aligned).
fn table_head(h: &mut String, id: &str, cols: &[(&str, bool)]) {
    let _ = write!(
        h,
        "<table class=\"sortable\" id=\"{}\"><thead><tr>",
        esc(id)
    );
    for (label, left) in cols {
        let _ = write!(
            h,
            "<th{}>{}</th>",
            if *left { " class=\"l\"" } else { "" },
            esc(label)
        );
    }
    h.push_str("</tr></thead><tbody>");
}

/// A number cell: `v` (as written to the command's JSON) in `data-v` for sorting and checks,
/// `text` shown; `-` for a missing or non-finite value.
fn num_cell(v: Option<f64>, text: impl FnOnce(f64) -> String) -> String {
    match v.filter(|v| v.is_finite()) {
        Some(v) => format!("<td data-v=\"{v:e}\">{}</td>", esc(&text(v))),
        None => "<td data-v=\"\">-</td>".into(),
    }
}

/// The `model: auto` section: how the data was split, every candidate with its held-out error
/// (report.json's `model_selection`; `data-v` its value, m or px), the winner marked, the
/// priors, or the fallback and why.
fn selection(h: &mut String, s: &crate::choice::Selection) {
    let (factor, sym) = s.display_unit();
    let _ = write!(
        h,
        "<section id=\"selection\"><h2>Model selection</h2><p class=\"note\">\
         <code>model: auto</code>: each candidate scored by {}-grouped cross-validation{} (the \
         held-out error of a refit without each group); the smallest wins, ties within {:.0} % \
         going to the simplest. Chosen: <code id=\"chosen\">{}</code>. Priors: {}.</p>",
        esc(&s.by),
        (s.subsample.as_ref()).map_or(String::new(), |x| format!(" on a subsample ({})", esc(x))),
        s.tie * 100.0,
        esc(&s.chosen),
        esc(&s.priors)
    );
    if let Some(f) = &s.fallback {
        let _ = write!(h, "<ul class=\"warn\"><li>{}</li></ul>", esc(f));
    }
    if !s.candidates.is_empty() {
        table_head(
            h,
            "selection-table",
            &[
                ("candidate", true),
                (&format!("held-out ({sym})"), false),
                ("cost (s)", false),
                ("groups", false),
                ("note", true),
            ],
        );
        for c in &s.candidates {
            let _ = write!(
                h,
                "<tr data-name=\"{}\"{}><td class=\"l\">{}{}</td>{}{}{}<td class=\"l\">{}</td></tr>",
                esc(&c.candidate),
                if c.chosen { " class=\"best\"" } else { "" },
                esc(&c.candidate),
                if c.chosen { " (chosen)" } else { "" },
                num_cell(Some(c.held_out), |v| format!("{:.4}", v * factor)),
                num_cell(Some(c.seconds), |v| format!("{v:.2}")),
                num_cell(Some(c.fits as f64), |v| format!("{v}")),
                esc(c.note.as_deref().unwrap_or(""))
            );
        }
        h.push_str("</tbody></table>");
    }
    h.push_str("</section>");
}

/// A section with an inlined SVG figure (XML prolog removed).
fn figure(h: &mut String, id: &str, title: &str, note: &str, svg: &str) {
    let _ = write!(
        h,
        "<section id=\"{}\"><h2>{}</h2><p class=\"note\">{}</p>{}</section>",
        esc(id),
        esc(title),
        esc(note),
        strip_xml_prolog(svg)
    );
}

/// An SVG file's text without its XML prolog and comments before the root element.
fn strip_xml_prolog(svg: &str) -> &str {
    svg.find("<svg").map_or(svg, |i| &svg[i..])
}

/// The `(20.2x lower)` part of [`cost_summary`] without its parentheses.
fn cost_ratio(summary: &str) -> &str {
    summary
        .rsplit_once(" (")
        .map_or(summary, |(_, how)| how.trim_end_matches(')'))
}

/// RMS over all series of the distances from the series mean (m), before and after.
fn overall_rms(r: &Report) -> Option<(f64, f64)> {
    let n: usize = r.series.iter().map(|s| s.poses).sum();
    if n == 0 {
        return None;
    }
    let f = |g: &dyn Fn(&crate::report_data::SeriesStats) -> f64| {
        (r.series
            .iter()
            .map(|s| s.poses as f64 * g(s).powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt()
    };
    Some((f(&|s| s.rms_before), f(&|s| s.rms_after)))
}

fn verdict(h: &mut String, r: &Report) {
    let class = if r.refusal.is_some() || r.poor_fit.is_some() {
        "bad"
    } else if r.warnings.is_empty() {
        ""
    } else {
        "warn"
    };
    let _ = write!(
        h,
        "<section id=\"verdict\" class=\"verdict {class}\"><h2>Verdict</h2>\
         <p class=\"big\">status <span id=\"status\">{}</span>{}</p>\
         <p>criterion J: <span id=\"cost-before\" data-v=\"{:e}\">{:.6}</span> mm² before → \
         <span id=\"cost-after\" data-v=\"{:e}\">{:.6}</span> mm² after ({}), {} iterations</p>",
        esc(&r.status),
        if r.refusal.is_some() {
            " — <b>not a calibration to use</b>"
        } else {
            ""
        },
        r.initial_cost,
        r.initial_cost * 1e6,
        r.final_cost,
        r.final_cost * 1e6,
        esc(cost_ratio(&cost_summary(r.initial_cost, r.final_cost))),
        r.iterations
    );
    if let Some((b, a)) = overall_rms(r) {
        let _ = write!(
            h,
            "<p>RMS distance of each pose's tool point from its series mean: \
             <b>{:.4} mm</b> before → <b>{:.4} mm</b> after ({} poses in {} series)</p>",
            b * 1e3,
            a * 1e3,
            r.series.iter().map(|s| s.poses).sum::<usize>(),
            r.series.len()
        );
    }
    if let Some(p) = r.predicted_rms {
        let _ = write!(
            h,
            "<p>predicted accuracy: <b id=\"predicted-rms\" data-v=\"{p:e}\">{:.4} mm</b> RMS of the \
             calibrated tool point at poses like those recorded (from the estimate's covariance, \
             after the best rigid alignment)</p>",
            p * 1e3
        );
    }
    for e in &r.evaluation {
        let de = |v: Option<f64>| v.map_or("-".into(), |v| format!("{:.4} mm", v * 1e3));
        let _ = write!(
            h,
            "<p>held-out <code>{}</code> ({} poses, not used in the fit): consistency {:.4} mm nominal → {:.4} mm calibrated; distance error {} → {}</p>",
            esc(&e.name),
            e.poses,
            e.nominal.consistency * 1e3,
            e.calibrated.consistency * 1e3,
            de(e.nominal.distance_error),
            de(e.calibrated.distance_error)
        );
    }
    let _ = write!(
        h,
        "<p>estimated parameters: {} of {} ({} weak); condition number of the scaled Jacobian {:.3e}</p>",
        r.estimated,
        r.parameters.len(),
        r.weak,
        r.condition_number
    );
    if let Some(p) = &r.poor_fit {
        let _ = write!(
            h,
            "<p><b>Poor fit{}:</b> {}.</p>",
            if p.accepted {
                " (published with --accept-poor-fit)"
            } else {
                ""
            },
            esc(&p.message())
        );
    }
    if let Some(why) = &r.refusal {
        let _ = write!(
            h,
            "<p id=\"refusal\"><b>Not a calibration to use:</b> {}. These outputs are for inspection only.</p>",
            esc(why)
        );
    }
    if r.warnings.is_empty() {
        h.push_str("<p>No warnings.</p>");
    } else {
        let _ = write!(
            h,
            "<p><b>{} warning(s)</b>, each with what to do:</p><ul class=\"warn\">",
            r.warnings.len()
        );
        for w in &r.warnings {
            let _ = write!(h, "<li>{}</li>", esc(w));
        }
        h.push_str("</ul>");
    }
    h.push_str("</section>");
}

fn parameters(h: &mut String, run: &Run, out: &Outcome, r: &Report) {
    h.push_str(
        "<section id=\"parameters\"><h2>Parameters</h2><p class=\"note\">Click a column to sort. \
         <b>estimated</b>: determined by the data (std = 1 sigma); <b>weak</b>: estimated, but the data \
         barely determines it (large std or strongly correlated: see its reason); <b>unidentifiable</b>: \
         the data cannot determine it (it is kept at its start, the reason says why and what would \
         determine it); <b>fixed</b>: not estimated by choice; <b>bounded-active</b>: stopped at a bound. \
         change = estimate − start.</p>\
         <table class=\"sortable\" id=\"params\"><thead><tr><th class=\"l\">parameter</th><th>nominal</th>\
         <th>start</th><th>estimate</th><th>change</th><th>std</th><th class=\"l\">status</th><th class=\"l\">reason</th></tr></thead><tbody>",
    );
    for p in &r.parameters {
        let u = &p.unit;
        let num = |v: f64, signed: bool| {
            format!(
                "<td data-v=\"{v:e}\">{}</td>",
                esc(&human_value(v, u, signed))
            )
        };
        let _ = write!(
            h,
            "<tr class=\"{}\" data-name=\"{}\"><td>{}</td>{}{}{}{}{}<td class=\"l\">{}</td><td class=\"l\">{}</td></tr>",
            esc(&p.status),
            esc(&p.name),
            esc(&p.name),
            num(p.nominal, false),
            num(p.start, false),
            num(p.estimate, false).replacen("<td", "<td class=\"est\"", 1),
            num(p.estimate - p.start, true),
            p.std
                .map_or("<td data-v=\"\">-</td>".into(), |s| num(s, false)),
            esc(&p.status),
            esc(&p.reason)
        );
    }
    h.push_str("</tbody></table>");
    heat_map(h, run, out);
    h.push_str("</section>");
}

/// Correlation heat map of the estimated parameters (from the Outcome's correlations: every
/// pair of estimated parameters).
fn heat_map(h: &mut String, run: &Run, out: &Outcome) {
    let params = &run.problem.params.params;
    let est: Vec<usize> = (0..params.len())
        .filter(|&i| out.std.get(i).is_some_and(|s| s.is_finite()))
        .collect();
    if est.len() < 2 {
        return;
    }
    let n = est.len();
    let pos = |i: usize| est.iter().position(|&e| e == i);
    let mut m = vec![f64::NAN; n * n];
    for a in 0..n {
        m[a * n + a] = 1.0;
    }
    for &(a, b, c) in &out.correlations {
        if let (Some(x), Some(y)) = (pos(a), pos(b)) {
            m[x * n + y] = c;
            m[y * n + x] = c;
        }
    }
    let cell = (560.0 / n as f64).clamp(8.0, 28.0);
    let lab = 150.0;
    let size = lab + cell * n as f64 + 10.0;
    let _ = write!(
        h,
        "<h3>Correlations of the estimated parameters</h3><p class=\"note\">Red: +1, blue: −1, white: 0, grey: not known. \
         |r| near 1 means the data barely separates the two (record more varied orientations). Hover a cell for its value.</p>\
         <svg id=\"heatmap\" width=\"{size:.0}\" height=\"{size:.0}\" viewBox=\"0 0 {size:.0} {size:.0}\" xmlns=\"http://www.w3.org/2000/svg\">"
    );
    for (x, &i) in est.iter().enumerate() {
        let y0 = lab + cell * (x as f64 + 0.7);
        let _ = write!(
            h,
            "<text x=\"{:.1}\" y=\"{y0:.1}\" text-anchor=\"end\">{}</text>\
             <text transform=\"translate({:.1},{:.1}) rotate(-60)\">{}</text>",
            lab - 4.0,
            esc(&params[i].name),
            lab + cell * (x as f64 + 0.6),
            lab - 4.0,
            esc(&params[i].name)
        );
    }
    for x in 0..n {
        for y in 0..n {
            let c = m[x * n + y];
            let fill = if c.is_finite() {
                let t = c.clamp(-1.0, 1.0);
                let (r, g, b) = if t >= 0.0 {
                    (255.0, 255.0 * (1.0 - t), 255.0 * (1.0 - t))
                } else {
                    (255.0 * (1.0 + t), 255.0 * (1.0 + t), 255.0)
                };
                format!("rgb({r:.0},{g:.0},{b:.0})")
            } else {
                "#ccc".into()
            };
            let _ = write!(
                h,
                "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{cell:.1}\" height=\"{cell:.1}\" fill=\"{fill}\" stroke=\"#fff\" stroke-width=\"0.5\"><title>{} ~ {}: {}</title></rect>",
                lab + cell * y as f64,
                lab + cell * x as f64,
                esc(&params[est[x]].name),
                esc(&params[est[y]].name),
                if c.is_finite() {
                    format!("{c:+.4}")
                } else {
                    "not known".into()
                }
            );
        }
    }
    h.push_str("</svg>");
}

fn residuals(h: &mut String, r: &Report, pts: &HtmlPoints) {
    h.push_str("<section id=\"residuals\"><h2>Residuals</h2>");
    if !r.series.is_empty() {
        h.push_str(
            "<table id=\"series\"><thead><tr><th>series</th><th>poses</th><th>RMS before (mm)</th>\
             <th>RMS after (mm)</th><th>max after (mm)</th></tr></thead><tbody>",
        );
        for s in &r.series {
            let _ = write!(
                h,
                "<tr><td>{}/{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td></tr>",
                esc(&s.measurement),
                esc(&s.series),
                s.poses,
                s.rms_before * 1e3,
                s.rms_after * 1e3,
                s.max_after * 1e3
            );
        }
        h.push_str("</tbody></table>");
    }
    if !pts.points.is_empty() {
        scatter(h, pts);
    }
    if !r.scalars.is_empty() {
        h.push_str(
            "<h3>Other residuals</h3><table><thead><tr><th>measurement/group</th><th>residuals</th>\
             <th>RMS before</th><th>RMS after</th></tr></thead><tbody>",
        );
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
        for s in &r.scalars {
            let _ = write!(
                h,
                "<tr><td>{}/{}</td><td>{}</td><td>{:.4e}</td><td>{:.4e}</td></tr>",
                esc(&s.measurement),
                esc(&s.group),
                s.after.len(),
                rms(&s.before),
                rms(&s.after)
            );
        }
        h.push_str("</tbody></table>");
    }
    h.push_str("</section>");
}

/// Residual of every embedded point before (grey) and after (blue), series side by side.
fn scatter(h: &mut String, pts: &HtmlPoints) {
    let (w, ht, l, t, b) = (1100.0, 360.0, 60.0, 30.0, 40.0);
    let n = pts.points.len();
    let ymax = pts
        .points
        .iter()
        .map(|p| p.b.max(p.a))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-9)
        * 1.05;
    let pw = w - l - 10.0;
    let ph = ht - t - b;
    let x = |i: usize| l + pw * (i as f64 + 0.5) / n as f64;
    let y = |v: f64| t + ph * (1.0 - v / ymax);
    let note = if pts.decimated() {
        format!(
            "decimated: 1 row in {} of {} shown ({} points)",
            pts.every, pts.total, n
        )
    } else {
        format!("all {} rows shown", pts.total)
    };
    let _ = write!(
        h,
        "<h3>Distance of each pose from its series mean</h3>\
         <p class=\"legend\"><span style=\"background:{NOMINAL}\"></span>nominal (start)<span style=\"background:{CALIBRATED}\"></span>calibrated \
         — hover a point for its file:line, series, joint values and residual; click to keep it below.</p>\
         <svg id=\"scatter\" width=\"{w}\" height=\"{ht}\" viewBox=\"0 0 {w} {ht}\" xmlns=\"http://www.w3.org/2000/svg\">\
         <rect x=\"{l}\" y=\"{t}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#999\"/>\
         <text x=\"{:.0}\" y=\"18\" text-anchor=\"end\" id=\"decimation\">{}</text>\
         <text transform=\"translate(14,{:.0}) rotate(-90)\" text-anchor=\"middle\">distance (mm)</text>",
        w - 10.0,
        esc(&note),
        t + ph / 2.0
    );
    for k in 0..=4 {
        let v = ymax * k as f64 / 4.0;
        let _ = write!(
            h,
            "<line x1=\"{l}\" x2=\"{:.0}\" y1=\"{yy:.1}\" y2=\"{yy:.1}\" stroke=\"#eee\"/><text x=\"{:.0}\" y=\"{:.1}\" text-anchor=\"end\">{v:.3}</text>",
            l + pw,
            l - 4.0,
            y(v) + 4.0,
            yy = y(v)
        );
    }
    let labels = pts.series.len() <= 40;
    for (k, (start, name)) in pts.series.iter().enumerate() {
        if *start >= n {
            continue;
        }
        let xs = l + pw * *start as f64 / n as f64;
        if k > 0 {
            let _ = write!(
                h,
                "<line x1=\"{xs:.1}\" x2=\"{xs:.1}\" y1=\"{t}\" y2=\"{:.0}\" stroke=\"#bbb\" stroke-dasharray=\"3,3\"/>",
                t + ph
            );
        }
        if labels {
            let _ = write!(
                h,
                "<text x=\"{:.1}\" y=\"{:.0}\">{}</text>",
                xs + 3.0,
                t + ph + 14.0,
                esc(name)
            );
        }
    }
    let rad = if n > 1000 { 1.8 } else { 3.0 };
    for (i, p) in pts.points.iter().enumerate() {
        if !(p.b.is_finite() && p.a.is_finite()) {
            continue;
        }
        let _ = write!(
            h,
            "<circle class=\"pt\" data-i=\"{i}\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"{rad}\" fill=\"{NOMINAL}\" fill-opacity=\"0.6\"/>\
             <circle class=\"pt\" data-i=\"{i}\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"{rad}\" fill=\"{CALIBRATED}\"/>",
            x(i),
            y(p.b),
            x(i),
            y(p.a)
        );
    }
    h.push_str("</svg><div id=\"sel\">Click a point to show it here.</div>");
}

fn outliers(h: &mut String, r: &Report, pts: &HtmlPoints) {
    h.push_str("<section id=\"outliers\"><h2>Outliers and largest residuals</h2>");
    match &r.robust {
        None => h.push_str(
            "<p class=\"note\">No robust loss in this run (`solver.loss`): no point was down-weighted. \
             The largest residuals after calibration are listed below.</p>",
        ),
        Some(_) if r.outliers.is_empty() => h.push_str(
            "<p>No residual point was down-weighted below 1/2 by the robust loss.</p>",
        ),
        Some(_) => {
            h.push_str(
                "<table id=\"outlier-table\"><thead><tr><th>file:line</th><th>series</th><th>row</th>\
                 <th>distance (mm)</th><th>weight</th></tr></thead><tbody>",
            );
            for o in &r.outliers {
                let _ = write!(
                    h,
                    "<tr><td>{}</td><td>{}/{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td></tr>",
                    esc(o.origin.as_deref().unwrap_or("")),
                    esc(&o.measurement),
                    esc(&o.series),
                    o.row.map_or(format!("point {}", o.point), |v| v.to_string()),
                    o.distance * 1e3,
                    o.weight
                );
            }
            h.push_str("</tbody></table>");
        }
    }
    if !pts.worst.is_empty() {
        let _ = write!(
            h,
            "<h3>The {} largest distances from the series mean after calibration</h3>\
             <table id=\"worst\"><thead><tr><th>file:line</th><th>series</th><th>row</th><th>after (mm)</th>\
             <th>before (mm)</th><th>joint values (deg; mm if prismatic)</th></tr></thead><tbody>",
            pts.worst.len()
        );
        for p in &pts.worst {
            let q: Vec<String> = p.q.iter().map(|v| format!("{v:.3}")).collect();
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{}</td></tr>",
                esc(&p.o),
                esc(&p.s),
                p.r,
                p.a,
                p.b,
                q.join(", ")
            );
        }
        h.push_str("</tbody></table>");
    }
    h.push_str("</section>");
}

/// World positions (m) of the base, every joint origin and the tool point of `chain` at `q`.
fn joint_origins(chain: &crate::model::Chain, q: &[f64]) -> Vec<[f64; 3]> {
    let mut t = nalgebra::Isometry3::identity();
    let mut out = vec![[0.0; 3]];
    for (j, &qj) in chain.joints.iter().zip(q) {
        t *= j.origin;
        let p = t.translation.vector;
        out.push([p.x, p.y, p.z]);
        t *= crate::model::chain::joint_motion(j.kind, &j.axis, qj);
    }
    let tip = t * chain.tip;
    let tcp = chain.tool.unwrap_or_else(nalgebra::Vector3::zeros);
    let p = tip * nalgebra::Point3::from(tcp);
    let f = tip.translation.vector;
    out.push([f.x, f.y, f.z]);
    out.push([p.x, p.y, p.z]);
    out
}

fn robot(h: &mut String, run: &Run, out: &Outcome, r: &Report, pts: &HtmlPoints) {
    if pts.poses.is_empty() {
        return;
    }
    let nk = run.problem.n_kin();
    let model = &run.problem.model;
    let (Some(x0), Some(x1)) = (out.x0.get(..nk), out.x.get(..nk)) else {
        return;
    };
    let (c0, c1) = (model.calibrated_chain(x0), model.calibrated_chain(x1));
    let mut lines: Vec<(Vec<[f64; 3]>, &str, bool)> = Vec::new();
    for &(k, row) in &pts.poses {
        let Some(q) = run
            .problem
            .instances
            .get(k)
            .and_then(|i| (row < i.q.len()).then(|| &i.q[row]))
        else {
            continue;
        };
        lines.push((joint_origins(&c0, q), NOMINAL, true));
        lines.push((joint_origins(&c1, q), CALIBRATED, false));
    }
    let measured: Vec<[f64; 3]> = r.series.iter().take(200).map(|s| s.mean_after).collect();
    let all = lines.iter().flat_map(|l| l.0.iter()).chain(&measured);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in all {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    if !lo.iter().chain(&hi).all(|v| v.is_finite()) {
        return;
    }
    let span = (0..3).map(|c| hi[c] - lo[c]).fold(1e-3, f64::max) * 1.1;
    // largest distance between a joint origin of the nominal and of the calibrated robot
    let moved = (lines.chunks(2))
        .flat_map(|p| p[0].0.iter().zip(p.get(1).map_or(&[][..], |c| &c.0[..])))
        .map(|(a, b)| dist3(a, b))
        .fold(0.0, f64::max);
    let _ = write!(
        h,
        "<section id=\"robot\"><h2>Robot</h2><p class=\"note\">Joint origins of the nominal (start, grey dashed) and calibrated (blue) \
         robot at {} recorded poses (the first pose of the first series), with the measured points (series means after calibration, \
         black crosses); the last segment ends at the tool point. Three orthographic projections, one scale. \
         The calibrated joint origins are at most <b>{:.3} mm</b> from the nominal ones at these poses.</p><div class=\"views\">",
        lines.len() / 2,
        moved * 1e3
    );
    for (title, a, b) in [
        ("top (x right, y up)", 0, 1),
        ("front (x right, z up)", 0, 2),
        ("side (y right, z up)", 1, 2),
    ] {
        let s = 360.0;
        let ca = (lo[a] + hi[a]) / 2.0;
        let cb = (lo[b] + hi[b]) / 2.0;
        let px = |p: &[f64; 3]| {
            (
                s / 2.0 + (p[a] - ca) / span * (s - 20.0),
                s / 2.0 - (p[b] - cb) / span * (s - 20.0) + 10.0,
            )
        };
        let _ = write!(
            h,
            "<svg class=\"view\" width=\"{s}\" height=\"{:.0}\" viewBox=\"0 0 {s} {:.0}\" xmlns=\"http://www.w3.org/2000/svg\">\
             <rect width=\"{s}\" height=\"{:.0}\" fill=\"#fafafa\" stroke=\"#ccc\"/><text x=\"6\" y=\"14\">{title}</text>",
            s + 20.0,
            s + 20.0,
            s + 20.0
        );
        for (l, col, dash) in &lines {
            let d: Vec<String> = l
                .iter()
                .map(|p| {
                    let (u, v) = px(p);
                    format!("{u:.1},{v:.1}")
                })
                .collect();
            let _ = write!(
                h,
                "<polyline points=\"{}\" fill=\"none\" stroke=\"{col}\" stroke-width=\"2\"{}/>",
                d.join(" "),
                if *dash {
                    " stroke-dasharray=\"5,3\""
                } else {
                    ""
                }
            );
            for p in l {
                let (u, v) = px(p);
                let _ = write!(
                    h,
                    "<circle cx=\"{u:.1}\" cy=\"{v:.1}\" r=\"2.5\" fill=\"{col}\"/>"
                );
            }
        }
        for p in &measured {
            let (u, v) = px(p);
            let _ = write!(
                h,
                "<path d=\"M{:.1},{:.1}l8,8m0,-8l-8,8\" stroke=\"#000\" stroke-width=\"1.5\"/>",
                u - 4.0,
                v - 4.0
            );
        }
        h.push_str("</svg>");
    }
    h.push_str("</div></section>");
}

/// A joint value for people: deg for revolute joints, mm for prismatic ones.
fn joint_display(kind: &crate::model::JointKind, v: f64) -> f64 {
    match kind {
        crate::model::JointKind::Prismatic => v * 1e3,
        crate::model::JointKind::Revolute => v.to_degrees(),
    }
}

/// The page of `kincal plan`: `json` is plan.json as written (the numbers shown are its own),
/// `std_svg` the text of plan-std.svg (inlined).
pub fn render_plan(plan: &crate::plan::Plan, json: &serde_json::Value, std_svg: &str) -> String {
    let mut h = String::with_capacity(64 * 1024);
    page_start(
        &mut h,
        "kincal pose plan",
        "",
        &format!(
            "{} fixed points x {} orientations, pointing noise {:.3} mm per axis, {} identifiable parameters, kincal {}",
            plan.points.len(),
            plan.series.first().map_or(0, Vec::len),
            plan.noise * 1e3,
            plan.free.len(),
            esc(env!("CARGO_PKG_VERSION"))
        ),
    );
    plan_prediction(&mut h, json);
    plan_parameters(&mut h, plan, json, std_svg);
    plan_joints(&mut h, plan);
    plan_poses(&mut h, plan);
    page_end(&mut h, "[]");
    h
}

/// The prediction section of the plan page: the designs' new-pose RMS, observability, log
/// det and weak parameters (from plan.json).
fn plan_prediction(h: &mut String, json: &serde_json::Value) {
    let f = |v: &serde_json::Value| v.as_f64();
    // predictions: existing (with `existing:`), planned, random
    let mut designs: Vec<(&str, &str)> = Vec::new();
    if json.get("existing").is_some() {
        designs.push(("existing", "existing only"));
    }
    designs.push(("planned", "planned"));
    designs.push(("random", "random (same count)"));
    let mut cols = vec![("", true)];
    cols.extend(designs.iter().map(|d| (d.1, false)));
    h.push_str(
        "<section id=\"verdict\" class=\"verdict\"><h2>Prediction</h2><p class=\"note\">What \
         `calibrate` would achieve on these poses at the plan's noise: the predicted RMS of the \
         tool-point error on new poses, the observability index and log det of the information \
         (larger is better), and the parameters it would find weak and hold.</p>",
    );
    let (planned, random) = (
        f(&json["planned"]["new_pose_rms_mm"]),
        f(&json["random"]["new_pose_rms_mm"]),
    );
    if let (Some(p), Some(r)) = (planned, random) {
        let _ = write!(
            h,
            "<p class=\"big\">predicted new-pose RMS {p:.4} mm with the planned poses, {r:.4} mm with random orientations</p>"
        );
    }
    table_head(h, "designs", &cols);
    type Row = (&'static str, &'static str, fn(f64) -> String);
    let rows: [Row; 3] = [
        ("new_pose_rms_mm", "predicted new-pose RMS (mm)", |v| {
            format!("{v:.4}")
        }),
        ("observability_index", "observability index O1", |v| {
            format!("{v:.4e}")
        }),
        ("log_det", "log det (angles x reach)", |v| format!("{v:.2}")),
    ];
    for (key, label, fmt) in rows {
        let _ = write!(h, "<tr data-name=\"{key}\"><td>{}</td>", esc(label));
        for (d, _) in &designs {
            h.push_str(&num_cell(f(&json[*d][key]), fmt));
        }
        h.push_str("</tr>");
    }
    h.push_str("<tr data-name=\"weak\"><td>weak (held by calibrate)</td>");
    for (d, _) in &designs {
        let weak: Vec<&str> = json[*d]["weak"]
            .as_array()
            .map(|a| a.iter().filter_map(|w| w.as_str()).collect())
            .unwrap_or_default();
        let _ = write!(
            h,
            "<td data-v=\"{}\" title=\"{}\">{}</td>",
            weak.len(),
            esc(&weak.join(", ")),
            weak.len()
        );
    }
    h.push_str("</tr></tbody></table></section>");
}

/// The parameters section of the plan page: predicted std planned vs random, the tool-point
/// sensitivity per unit, and the std chart.
fn plan_parameters(
    h: &mut String,
    plan: &crate::plan::Plan,
    json: &serde_json::Value,
    std_svg: &str,
) {
    let f = |v: &serde_json::Value| v.as_f64();
    // parameters: predicted std planned vs random, and the tool-point motion per unit
    let levers = crate::plan::levers(&plan.model, &plan.nominal, &plan.series, &plan.free);
    h.push_str(
        "<section id=\"parameters\"><h2>Parameters</h2><p class=\"note\">Click a column to sort. \
         Predicted standard deviation (1 sigma) with the planned poses and with the same count of \
         random orientations, mm for lengths, deg for angles; <b>weak</b>: calibrate would hold it. \
         TCP sensitivity: the RMS tool-point motion over the planned poses per unit of the \
         parameter (mm per mm, mm per deg); a parameter that barely moves the tool point is hard \
         to determine.</p>",
    );
    table_head(
        h,
        "params",
        &[
            ("parameter", true),
            ("std planned", false),
            ("std random", false),
            ("unit", true),
            ("TCP sensitivity", false),
            ("status", true),
            ("status (random)", true),
            ("reason", true),
        ],
    );
    let empty = Vec::new();
    for (i, p) in json["parameters"]
        .as_array()
        .unwrap_or(&empty)
        .iter()
        .enumerate()
    {
        let s = |k: &str| p[k].as_str().unwrap_or("");
        let lever = plan
            .free
            .iter()
            .position(|&j| j == i)
            .and_then(|c| levers.get(c))
            .map(|&l| match plan.model.params.params.get(i).map(|q| q.unit) {
                Some(crate::params::Unit::Radian) => l * 1e3 * std::f64::consts::PI / 180.0,
                _ => l,
            });
        let _ = write!(
            h,
            "<tr class=\"{}\" data-name=\"{}\"><td>{}</td>{}{}<td class=\"l\">{}</td>{}<td class=\"l\">{}</td><td class=\"l\">{}</td><td class=\"l\">{}</td></tr>",
            esc(s("status")),
            esc(s("name")),
            esc(s("name")),
            num_cell(f(&p["std_planned"]), |v| format!("{v:.4}")).replacen(
                "<td",
                "<td class=\"std\"",
                1
            ),
            num_cell(f(&p["std_random"]), |v| format!("{v:.4}")).replacen(
                "<td",
                "<td class=\"stdr\"",
                1
            ),
            esc(s("unit")),
            num_cell(lever, |v| format!("{v:.4}")),
            esc(s("status")),
            esc(s("status_random")),
            esc(s("reason"))
        );
    }
    h.push_str("</tbody></table></section>");
    figure(
        h,
        "std-chart",
        "Predicted std per parameter",
        "plan-std.svg: planned (blue) next to random orientations (orange), log axis.",
        std_svg,
    );
}

/// The joint ranges section of the plan page.
fn plan_joints(h: &mut String, plan: &crate::plan::Plan) {
    // joints: the planning range (the limits or the stated default), the range the planned
    // poses use, the largest step between consecutive poses of one point; the plan's summary
    let kinds = &plan.model.joint_kinds;
    let _ = write!(
        h,
        "<section id=\"joints\"><h2>Joint ranges</h2><p class=\"note\">Every planned joint value \
         lies in its planning range (deg; mm for prismatic joints). Largest step: the largest \
         change between two consecutive poses of one point (what the robot travels between \
         recordings).</p><pre>{}</pre>",
        esc(crate::plan::summary_text(plan).trim_end())
    );
    table_head(
        h,
        "joint-ranges",
        &[
            ("joint", true),
            ("min", false),
            ("max", false),
            ("range lower", false),
            ("range upper", false),
            ("largest step", false),
        ],
    );
    for (j, name) in plan.model.joint_names.iter().enumerate() {
        let Some(kind) = kinds.get(j) else { continue };
        let vals = || {
            plan.series
                .iter()
                .flatten()
                .filter_map(|q| q.get(j).copied())
        };
        let min = vals().reduce(f64::min);
        let max = vals().reduce(f64::max);
        let step = (plan.series.iter())
            .flat_map(|s| s.windows(2))
            .filter_map(|w| Some((w[1].get(j)? - w[0].get(j)?).abs()))
            .reduce(f64::max);
        let range = plan.ranges.get(j);
        let d = |v: Option<f64>| v.map(|v| joint_display(kind, v));
        let fmt = |v: f64| format!("{v:.3}");
        let _ = write!(
            h,
            "<tr data-name=\"{}\"><td>{}</td>{}{}{}{}{}</tr>",
            esc(name),
            esc(name),
            num_cell(d(min), fmt),
            num_cell(d(max), fmt),
            num_cell(d(range.map(|r| r.lower)), fmt),
            num_cell(d(range.map(|r| r.upper)), fmt),
            num_cell(d(step), fmt)
        );
    }
    h.push_str("</tbody></table></section>");
}

/// The poses-to-add section of the plan page.
fn plan_poses(h: &mut String, plan: &crate::plan::Plan) {
    let kinds = &plan.model.joint_kinds;
    let added: usize = plan.series.iter().map(Vec::len).sum();
    // the poses to add
    let _ = write!(
        h,
        "<section id=\"poses\"><h2>Poses to add ({added})</h2><p class=\"note\">As in poses.csv \
         (which holds radians, metres for prismatic joints); shown in deg, mm for prismatic joints.</p>"
    );
    let mut cols = vec![("series", true)];
    cols.extend(plan.model.joint_names.iter().map(|n| (n.as_str(), false)));
    table_head(h, "pose-table", &cols);
    for (k, s) in plan.series.iter().enumerate() {
        for q in s {
            let _ = write!(h, "<tr><td>p{k}</td>");
            for (v, kind) in q.iter().zip(kinds) {
                h.push_str(&num_cell(Some(joint_display(kind, *v)), |v| {
                    format!("{v:.3}")
                }));
            }
            h.push_str("</tr>");
        }
    }
    h.push_str("</tbody></table></section>");
}

/// The page of `kincal cross-validate`: per setting, every fold's left-out figures (nominal
/// and refit) and the geometric mean; `svg` the text of crossval.svg (inlined). The numbers'
/// `data-v` are crossval.json's (m).
pub fn render_crossval(cv: &crate::crossval::CrossValidation, svg: &str) -> String {
    let mut h = String::with_capacity(32 * 1024);
    page_start(
        &mut h,
        "kincal cross-validation",
        "",
        &format!(
            "config <code>{}</code>, left out by <code>{}</code>, kincal {}",
            esc(&cv.config),
            esc(&cv.by),
            esc(env!("CARGO_PKG_VERSION"))
        ),
    );
    let unit = cv.score_unit();
    let (f, sym, what) = (unit.factor(), unit.symbol(), unit.what());
    // the scores in their unit (px for camera folds), the distance errors in mm
    let mm = move |v: f64| format!("{:.4}", v * f);
    let dist = |v: f64| format!("{:.4}", v * 1e3);
    if unit.rows {
        let _ = write!(
            h,
            "<section id=\"verdict\" class=\"verdict\"><h2>Verdict</h2><p class=\"note\">Each \
             fold refits without one group and predicts its left-out rows with the refit robot and \
             measuring frame: the left-out RMS of a residual point ({sym}), for the start model \
             (nominal) and the refit (the consistency columns repeat it). The geometric mean of \
             the left-out RMS ranks the settings (smallest is best).</p>"
        );
    } else {
        h.push_str(
            "<section id=\"verdict\" class=\"verdict\"><h2>Verdict</h2><p class=\"note\">Each fold \
             refits without one group and scores the fit on it: consistency is the mean distance of \
             each left-out pose's tool point from its series mean, distance error the error of a known \
             length, both in mm, for the start model (nominal) and the refit. The geometric mean of \
             the left-out consistency ranks the settings (smallest is best).</p>",
        );
    }
    if let Some(best) = cv.settings.get(cv.best) {
        let _ = write!(
            h,
            "<p class=\"big\">geometric mean left-out {} \
             <span id=\"gmean\" data-v=\"{:e}\">{}</span> {sym}{}</p>",
            what.trim_start_matches("left-out "),
            best.consistency_gmean,
            mm(best.consistency_gmean),
            if cv.settings.len() > 1 {
                format!(" with the best setting <code>{}</code>", esc(&best.setting))
            } else {
                String::new()
            }
        );
    }
    h.push_str("</section>");
    if cv.settings.len() > 1 {
        h.push_str("<section id=\"settings\"><h2>Settings</h2>");
        table_head(
            &mut h,
            "settings-table",
            &[
                ("setting", true),
                (&format!("geometric mean {what} ({sym})"), false),
                ("worst distance error (mm)", false),
            ],
        );
        for (i, st) in cv.settings.iter().enumerate() {
            let _ = write!(
                h,
                "<tr data-name=\"{}\"{}><td>{}{}</td>{}{}</tr>",
                esc(&st.setting),
                if i == cv.best { " class=\"best\"" } else { "" },
                esc(&st.setting),
                if i == cv.best { " (best)" } else { "" },
                num_cell(Some(st.consistency_gmean), mm),
                num_cell(st.distance_error_max, dist)
            );
        }
        h.push_str("</tbody></table></section>");
    }
    h.push_str("<section id=\"folds\"><h2>Folds</h2>");
    for (i, st) in cv.settings.iter().enumerate() {
        let _ = write!(
            h,
            "<h3>{}{}: geometric mean {} {sym}</h3>",
            esc(&st.setting),
            if i == cv.best && cv.settings.len() > 1 {
                " (best)"
            } else {
                ""
            },
            mm(st.consistency_gmean)
        );
        table_head(
            &mut h,
            &format!("folds-{i}"),
            &[
                ("left out", true),
                ("consistency nominal", false),
                ("consistency refit", false),
                ("RMS nominal", false),
                ("RMS refit", false),
                ("distance error nominal", false),
                ("distance error refit", false),
                ("status", true),
            ],
        );
        for fold in &st.folds {
            let _ = write!(
                h,
                "<tr data-name=\"{}\"><td>{}</td>{}{}{}{}{}{}<td class=\"l\">{}</td></tr>",
                esc(&fold.left_out),
                esc(&fold.left_out),
                num_cell(Some(fold.nominal.consistency), mm),
                num_cell(Some(fold.calibrated.consistency), mm),
                num_cell(Some(fold.nominal.rms), mm),
                num_cell(Some(fold.calibrated.rms), mm),
                num_cell(fold.nominal.distance_error, dist),
                num_cell(fold.calibrated.distance_error, dist),
                esc(&fold.status)
            );
        }
        h.push_str("</tbody></table>");
    }
    h.push_str("</section>");
    figure(
        &mut h,
        "chart",
        &format!("Left-out {}", what.trim_start_matches("left-out ")),
        "crossval.svg: nominal grey, refit blue, per fold.",
        svg,
    );
    page_end(&mut h, "[]");
    h
}

/// The page of `kincal score` (`score.html`): per data set, every model's consistency and
/// distance error (mm; `data-v` is score.json's value in m), the best model of each set marked.
pub fn render_score(s: &crate::score::Score) -> String {
    let mut h = String::with_capacity(16 * 1024);
    page_start(
        &mut h,
        "kincal model scores",
        "",
        &format!(
            "config <code>{}</code>, {} model(s) on {} data set(s), kincal {}",
            esc(&s.config),
            s.models.len(),
            s.sets.len(),
            esc(env!("CARGO_PKG_VERSION"))
        ),
    );
    let mm = |v: f64| format!("{:.4}", v * 1e3);
    h.push_str(
        "<section id=\"verdict\" class=\"verdict\"><h2>Verdict</h2><p class=\"note\">Consistency: \
         the mean distance of each pose's tool point from its series mean; distance error: the \
         error of a known length; both in mm, smaller is better. The best model of a set is in \
         bold.</p>",
    );
    if !s.tcp_models.is_empty() {
        let _ = write!(
            h,
            "<p>TCP of {} (no TCP in the file): ({:.4}, {:.4}, {:.4}) mm, {}</p>",
            esc(&s.tcp_models.join(", ")),
            s.tcp[0] * 1e3,
            s.tcp[1] * 1e3,
            s.tcp[2] * 1e3,
            esc(&s.tcp_from)
        );
    }
    h.push_str("</section><section id=\"scores\"><h2>Scores</h2>");
    let mut cols = vec![("set".to_string(), true), ("poses".to_string(), false)];
    for m in &s.models {
        cols.push((format!("{m} consistency"), false));
        cols.push((format!("{m} distance error"), false));
    }
    let cols: Vec<(&str, bool)> = cols.iter().map(|(c, l)| (c.as_str(), *l)).collect();
    table_head(&mut h, "score-table", &cols);
    for set in &s.sets {
        let rows: Vec<Option<&crate::score::ScoreRow>> = s
            .models
            .iter()
            .map(|m| s.rows.iter().find(|r| &r.model == m && &r.set == set))
            .collect();
        let best = rows
            .iter()
            .filter_map(|r| r.map(|r| r.metrics.consistency))
            .filter(|v| v.is_finite())
            .reduce(f64::min);
        let poses = rows.iter().flatten().map(|r| r.poses).max().unwrap_or(0);
        let _ = write!(
            h,
            "<tr data-name=\"{}\"><td>{}</td><td data-v=\"{poses}\">{poses}</td>",
            esc(set),
            esc(set)
        );
        for r in rows {
            let c = r.map(|r| r.metrics.consistency);
            let cell = num_cell(c, mm);
            if c.is_some() && c == best {
                h.push_str(&cell.replacen("<td", "<td class=\"best\"", 1));
            } else {
                h.push_str(&cell);
            }
            h.push_str(&num_cell(r.and_then(|r| r.metrics.distance_error), mm));
        }
        h.push_str("</tr>");
    }
    h.push_str("</tbody></table></section>");
    page_end(&mut h, "[]");
    h
}
