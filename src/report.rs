//! Reports and exported models of a calibration: `report.json` (SI), `report.md`, SVG plots,
//! `calibrated.urdf`, `calibrated.dh.yaml`. The files of a run are written as one set
//! ([`crate::outset::publish`]).
//! The content of the report ([`Report`], [`build`]) is computed in [`crate::report_data`]
//! (re-exported here); this module renders it with [`crate::report_html`] and the plots.

pub use crate::format::{cost_summary, human, human_value};
use crate::model::DhModel;
use crate::report_camera::file_safe;
pub use crate::report_data::{
    EvalRow, GROUP_BATCH_ROWS, GroupPoints, PAIR_SAMPLE, PAIR_SAMPLE_TOTAL, ParamRow, PointGroups,
    PointSummary, ROWS_INLINE, Report, RowInfo, ScalarStats, SeriesStats, build, build_with,
    group_points, model_nominals, pair_distances_mm, pair_sample_per_group, rms_pair_distance,
    summarize, summarize_points,
};
use crate::report_data::{dist, mean};
use crate::run::{Outcome, RobotSource, Run};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Errors of rendering or writing the outputs of a run; the message is the cause's (each
/// names the file or output at fault).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// `report.json` could not be serialised.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// The user's URDF could not be patched into `calibrated.urdf`.
    #[error("{0}")]
    Urdf(#[from] Box<crate::model::ModelError>),
    /// `ur_kinematics.yaml` could not be written.
    #[error(transparent)]
    UrKinematics(#[from] crate::calibrate::UrOutputError),
    /// `extensions.yaml` could not be written.
    #[error("{0}")]
    Extensions(#[from] crate::extension::ExtensionError),
    /// A plot could not be drawn.
    #[error("{0}")]
    Plot(#[from] crate::plot::PlotError),
    /// The set could not be published into the output directory.
    #[error("{0}")]
    Publish(#[from] crate::outset::PublishError),
}

/// The parameter table for humans (terminal and `report.md`): header and one row of cells per
/// parameter, every number with its unit. The `start` column is there only when some start
/// differs from its nominal (then it is blank where they agree); `change` is estimate - start.
pub fn parameter_table(r: &Report) -> (Vec<&'static str>, Vec<Vec<String>>) {
    let starts = r.parameters.iter().any(|p| p.start != p.nominal);
    let mut head = vec!["parameter", "nominal"];
    if starts {
        head.push("start");
    }
    head.extend(["estimate", "change", "std", "status"]);
    let rows = r
        .parameters
        .iter()
        .map(|p| {
            let mut row = vec![p.name.clone(), human_value(p.nominal, &p.unit, false)];
            if starts {
                row.push(if p.start != p.nominal {
                    human_value(p.start, &p.unit, false)
                } else {
                    String::new()
                });
            }
            row.push(human_value(p.estimate, &p.unit, false));
            row.push(human_value(p.estimate - p.start, &p.unit, true));
            row.push(
                p.std
                    .map(|v| human_value(v, &p.unit, false))
                    .unwrap_or_else(|| "-".into()),
            );
            row.push(p.status.clone());
            row
        })
        .collect();
    (head, rows)
}

/// What the `start` column and `change` mean, for a table from [`parameter_table`].
pub const PARAMETER_TABLE_NOTE: &str = "start: where the solve started, if not at the model's nominal (TCP by pivot calibration or \
     given, plugin closed-form starts, rule values); change = estimate - start";

/// The Markdown report.
pub fn markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# kincal calibration report\n");
    if !r.run_id.is_empty() {
        let _ = writeln!(s, "- run: `{}`", r.run_id);
    }
    let _ = writeln!(
        s,
        "- config: `{}`\n- error model: `{}`, solver: `{}`",
        r.config, r.model, r.solver
    );
    let _ = writeln!(
        s,
        "- criterion J: {}, {} iterations, status `{}`",
        cost_summary(r.initial_cost, r.final_cost),
        r.iterations,
        r.status
    );
    let _ = writeln!(
        s,
        "- estimated parameters: {} of {}; condition number of the scaled Jacobian: {:.3e}",
        r.estimated,
        r.parameters.len(),
        r.condition_number
    );
    if let Some(k) = r.prior_scale {
        let _ = writeln!(
            s,
            "- tolerance prior scaled by {k:.3} (chosen by the evidence of the data, `prior_scale: auto`)"
        );
    }
    if let Some(sel) = &r.model_selection {
        let _ = writeln!(s, "\n```\n{}```\n", crate::choice::table(sel));
    }
    if let Some(line) = crate::noise::describe(&r.noise) {
        let _ = writeln!(s, "- {line}");
    }
    if let Some(p) = &r.poor_fit {
        let _ = writeln!(
            s,
            "\n**Poor fit{}:** {}.",
            if p.accepted {
                " (published with `--accept-poor-fit`)"
            } else {
                ""
            },
            p.message()
        );
    }
    if let Some(why) = &r.refusal {
        let _ = writeln!(
            s,
            "\n**Not a calibration to use:** {why}. These outputs are for inspection only."
        );
    }
    if !r.warnings.is_empty() {
        let _ = writeln!(s, "\n## Warnings\n");
        for w in &r.warnings {
            let _ = writeln!(s, "- {w}");
        }
    }
    let (head, rows) = parameter_table(r);
    let _ = writeln!(
        s,
        "\n## Parameters\n\n{PARAMETER_TABLE_NOTE}.\n\n| {} | reason |\n|---|{}---|---|",
        head.join(" | "),
        "---:|".repeat(head.len() - 2)
    );
    for (row, p) in rows.iter().zip(&r.parameters) {
        let _ = writeln!(s, "| {} | {} |", row.join(" | "), p.reason);
    }
    md_fit(&mut s, r);
    if !r.series.is_empty() {
        let _ = writeln!(
            s,
            "\n## Series (distance of each pose's tool point from the series mean)\n\n| measurement | series | poses | RMS before (mm) | RMS after (mm) | max after (mm) |\n|---|---|---:|---:|---:|---:|"
        );
    }
    for x in &r.series {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.4} | {:.4} | {:.4} |",
            x.measurement,
            x.series,
            x.poses,
            x.rms_before * 1e3,
            x.rms_after * 1e3,
            x.max_after * 1e3
        );
    }
    md_cameras(&mut s, r);
    md_evaluation(&mut s, r);
    md_frames(&mut s, r);
    md_links(&mut s, r);
    if !r.correlations.is_empty() {
        let _ = writeln!(s, "\n## Most correlated estimates\n");
        for (a, b, c) in r.correlations.iter().take(5) {
            let _ = writeln!(s, "- {a} ~ {b}: {c:+.4}");
        }
    }
    md_outliers(&mut s, r);
    if !r.notes.is_empty() {
        let _ = writeln!(s, "\n## Notes\n");
        for n in &r.notes {
            let _ = writeln!(s, "- {n}");
        }
    }
    s
}

/// The repeated shots (fit against their scatter) and measuring frames of `report.md` (none
/// without them).
fn md_frames(s: &mut String, r: &Report) {
    if !r.repeats.is_empty() {
        let _ = writeln!(s, "\n## Repeated shots\n");
        for f in &r.repeats {
            let _ = writeln!(s, "- {}", f.message);
        }
    }
    if r.frames.iter().any(|f| f.link.is_none()) {
        let _ = writeln!(
            s,
            "\n## Measuring frames (the robot base in each, `<name>_frame.yaml`)\n"
        );
        for f in r.frames.iter().filter(|f| f.link.is_none()) {
            let _ = writeln!(
                s,
                "- `{}`: xyz [{:.4}, {:.4}, {:.4}] mm, rpy [{:.5}, {:.5}, {:.5}] deg",
                f.measurement,
                f.xyz[0] * 1e3,
                f.xyz[1] * 1e3,
                f.xyz[2] * 1e3,
                f.rpy[0].to_degrees(),
                f.rpy[1].to_degrees(),
                f.rpy[2].to_degrees()
            );
        }
    }
}

/// The camera sections of `report.md`: per camera the reprojection fit per image and the
/// worst corners (px; none without a camera).
fn md_cameras(s: &mut String, r: &Report) {
    for c in &r.cameras {
        let _ = writeln!(
            s,
            "\n## Camera `{}` ({}): reprojection per image\n\n{} images, {} corners; RMS corner \
             residual {:.4} px (start of the solve {:.4} px), largest {:.4} px; estimated \
             intrinsics in `{}`.\n\n| image | corners | RMS before (px) | RMS after (px) | max after (px) |\n|---|---:|---:|---:|---:|",
            c.measurement, c.mount, c.images, c.corners, c.rms, c.rms_before, c.max, c.camera_info
        );
        for i in &c.per_image {
            let _ = writeln!(
                s,
                "| {} | {} | {:.4} | {:.4} | {:.4} |",
                i.image, i.corners, i.rms_before, i.rms, i.max
            );
        }
        let _ = writeln!(
            s,
            "\n### Worst corners\n\n| image | corner | origin | du (px) | dv (px) | residual (px) |\n|---|---:|---|---:|---:|---:|"
        );
        for w in &c.worst {
            let corner = w.corner.map_or_else(|| "-".into(), |c| c.to_string());
            let _ = writeln!(
                s,
                "| {} | {corner} | {} | {:+.4} | {:+.4} | {:.4} |",
                w.image, w.origin, w.duv[0], w.duv[1], w.residual
            );
        }
    }
}

/// The frames exported as URDF links in `report.md` (a camera's optical frame).
fn md_links(s: &mut String, r: &Report) {
    let linked: Vec<_> = r.frames.iter().filter(|f| f.link.is_some()).collect();
    if linked.is_empty() {
        return;
    }
    let _ = writeln!(s, "\n## Frames exported to calibrated.urdf\n");
    for f in linked {
        let _ = writeln!(
            s,
            "- `{}` (fixed joint `{}`) in `{}`: xyz [{:.4}, {:.4}, {:.4}] mm, rpy [{:.5}, {:.5}, {:.5}] deg",
            f.link.as_deref().unwrap_or_default(),
            crate::report_camera::joint_name(f),
            f.parent.as_deref().unwrap_or_default(),
            f.xyz[0] * 1e3,
            f.xyz[1] * 1e3,
            f.xyz[2] * 1e3,
            f.rpy[0].to_degrees(),
            f.rpy[1].to_degrees(),
            f.rpy[2].to_degrees()
        );
    }
}

/// A figure in SI unit `unit` (`m`, `rad`, ...) as report.md prints it (mm, mrad), with
/// its display unit.
fn in_display_unit(v: f64, unit: &str) -> (String, &str) {
    let (f, u) = crate::evaluate::display_symbol(unit);
    (format!("{:.4}", v * f), u)
}

/// The fit sections of `report.md`: per measurement and per report group, RMS and largest
/// residual point before and after, in mm (mrad for orientation residuals).
fn md_fit(s: &mut String, r: &Report) {
    if r.fit.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Fit (RMS and largest residual point, before -> after)\n\nA point is one residual \
         point of the measurement (a tool or target point: its distance; a scalar residual: \
         its size), in mm (orientation residuals in mrad).\n\n| measurement | type | points | \
         unit | RMS before | RMS after | max before | max after |\n|---|---|---:|---|---:|---:|---:|---:|"
    );
    for f in &r.fit {
        let v = |x: f64| in_display_unit(x, &f.unit);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            f.measurement,
            f.type_name,
            f.n,
            v(f.rms).1,
            v(f.rms_before).0,
            v(f.rms).0,
            v(f.max_before).0,
            v(f.max).0
        );
    }
    let _ = writeln!(
        s,
        "\n### Per group\n\n| measurement | group | points | unit | RMS before | RMS after | \
         max before | max after |\n|---|---|---:|---|---:|---:|---:|---:|"
    );
    for g in &r.groups {
        let v = |x: f64| in_display_unit(x, &g.unit);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            g.measurement,
            g.group,
            g.n,
            v(g.rms).1,
            v(g.rms_before).0,
            v(g.rms).0,
            v(g.max_before).0,
            v(g.max).0
        );
    }
}

/// The held-out sections of `report.md` (none without `evaluate:` sets).
fn md_evaluation(s: &mut String, r: &Report) {
    md_held_out(s, r);
    if r.evaluation.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Held-out evaluation (not used in the fit)\n\nMean distance of each pose's tool point from its series mean (consistency) and error of \
         the known distance, with the nominal model, the start of the solve (nominal model, TCP start) \
         and the calibrated model.\n\n| set | poses | consistency nominal | start | calibrated | distance error nominal | start | calibrated |\n|---|---:|---:|---:|---:|---:|---:|---:|"
    );
    let f = |v: Option<f64>| {
        v.map(|v| format!("{:.4} mm", v * 1e3))
            .unwrap_or_else(|| "-".into())
    };
    for e in &r.evaluation {
        let m = [&e.nominal, &e.start, &e.calibrated];
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            e.name,
            e.poses,
            f(Some(m[0].consistency)),
            f(Some(m[1].consistency)),
            f(Some(m[2].consistency)),
            f(m[0].distance_error),
            f(m[1].distance_error),
            f(m[2].distance_error)
        );
    }
}

/// The held-out sets of other measurement types in `report.md`: per set and unit, the RMS and
/// largest residual point predicted at the start of the fit and with the calibration.
fn md_held_out(s: &mut String, r: &Report) {
    if r.held_out.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Held-out measurements (not used in the fit)\n\nPredicted with the robot and the \
         fitted parameters of the measurement `of` (measuring frame, target offsets: not \
         refitted), at the start of the solve (nominal robot) and calibrated.\n\n| set | type | \
         of | group | points | unit | RMS nominal | RMS calibrated | max nominal | max calibrated |\n\
         |---|---|---|---|---:|---|---:|---:|---:|---:|"
    );
    for h in &r.held_out {
        let Some(f) = &h.fit else {
            let why = h.error.as_deref().unwrap_or_default();
            let _ = writeln!(
                s,
                "| {} | | | could not be predicted: {why} | | | | | | |",
                h.name
            );
            continue;
        };
        for g in (f.total.iter()).chain(f.groups.iter().filter(|_| f.groups.len() > 1)) {
            let v = |x: f64| in_display_unit(x, &g.unit);
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                f.name,
                f.type_name,
                f.of,
                g.group,
                g.calibrated.n,
                v(g.calibrated.rms).1,
                v(g.nominal.rms).0,
                v(g.calibrated.rms).0,
                v(g.nominal.max).0,
                v(g.calibrated.max).0
            );
        }
    }
}

/// The outliers section of `report.md` (with a robust loss only).
fn md_outliers(s: &mut String, r: &Report) {
    let Some(rb) = &r.robust else {
        return;
    };
    let scale = rb["scale"].as_f64().unwrap_or(f64::NAN) * 1e3;
    let _ = writeln!(
        s,
        "\n## Outliers (robust loss `{}`, scale {scale:.4} mm; points with weight < 0.5)\n",
        rb["loss"].as_str().unwrap_or("?")
    );
    if r.outliers.is_empty() {
        let _ = writeln!(s, "No residual point was down-weighted below 1/2.");
    } else {
        let _ = writeln!(
            s,
            "| measurement | series | row | origin | distance (mm) | weight |\n|---|---|---:|---|---:|---:|"
        );
        for o in &r.outliers {
            let row = o
                .row
                .map(|v| v.to_string())
                .unwrap_or_else(|| format!("point {}", o.point));
            let _ = writeln!(
                s,
                "| {} | {} | {row} | {} | {:.4} | {:.4} |",
                o.measurement,
                o.series,
                o.origin.as_deref().unwrap_or(""),
                o.distance * 1e3,
                o.weight
            );
        }
    }
}

/// The files of a run rendered in memory, before anything is written.
pub struct Rendered {
    /// The report (with its run id).
    pub report: Report,
    /// File name and content.
    pub files: Vec<(String, Vec<u8>)>,
    /// Points for `result.mcap` (when `output.mcap` is set).
    mcap: Option<Vec<crate::data::mcap::SeriesPoints>>,
}

/// Put the run id into an SVG as a comment before its root element.
fn tag_svg(svg: String, run_id: &str) -> Vec<u8> {
    format!("<!-- kincal run {run_id} -->\n{svg}").into_bytes()
}

/// Most series drawn one by one in the plots; more are pooled.
pub const PLOT_SERIES: usize = 24;

/// Render every output of a run (report, models, plots), tagged with `run_id`.
pub fn render(run: &Run, out: &Outcome, run_id: &str) -> Result<Rendered, ReportError> {
    // One pass over the point groups: the statistics, the pair samples and the residual plot
    // take what they need from each group, then its points are dropped (only `result.mcap`
    // keeps them, when asked for).
    let want_mcap = run.config.raw.output.as_ref().is_some_and(|o| o.mcap);
    let groups = PointGroups::new(run);
    let n_groups = groups.len();
    let inline = groups.rows_total() <= ROWS_INLINE;
    let per_group = pair_sample_per_group(n_groups);
    let mut summary = PointSummary::default();
    let mut blocks: Vec<crate::plot::PairBlock> = Vec::new();
    let mut residuals = crate::plot::ResidualsPlot::new(n_groups);
    let mut mcap = want_mcap.then(Vec::new);
    let mut html = crate::report_html::HtmlPoints::new(groups.rows_total());
    groups.visit(run, out, |i, gp| {
        summary.add(run, &gp, inline);
        html.add(run, &gp);
        let name = format!("{}/{}", run.problem.instances[gp.k].name, gp.group.name);
        let (b, a, sampled) =
            pair_distances_mm(&gp.before, &gp.after, per_group, 0x6b69_6e63 + i as u64);
        let m = gp.before.len();
        blocks.push(crate::plot::PairBlock {
            name: name.clone(),
            before_mm: b,
            after_mm: a,
            rms_before_mm: rms_pair_distance(&gp.before) * 1e3,
            rms_after_mm: rms_pair_distance(&gp.after) * 1e3,
            pairs: m * m.saturating_sub(1) / 2,
            sampled,
        });
        let (mb, ma) = (mean(&gp.before), mean(&gp.after));
        let db: Vec<f64> = gp.before.iter().map(|p| dist(p, &mb) * 1e3).collect();
        let da: Vec<f64> = gp.after.iter().map(|p| dist(p, &ma) * 1e3).collect();
        residuals.add(&name, &db, &da);
        if let Some(series) = mcap.as_mut() {
            series.push(crate::data::mcap::SeriesPoints {
                name,
                nominal: gp.before,
                calibrated: gp.after,
            });
        }
    });
    let mut report = build_with(run, out, summary);
    report.run_id = run_id.to_string();
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let json = serde_json::to_string_pretty(&report)?;
    files.push(("report.json".into(), json.into_bytes()));
    files.push(("report.md".into(), markdown(&report).into_bytes()));
    let model = &run.problem.model;
    let kin = &out.x[..run.problem.n_kin()];
    let mut chain = model.calibrated_chain(kin);
    let mut calibrated_dh = model.calibrated_dh(kin);
    if crate::identify::tool_unused(&run.problem) {
        // no TCP link (nor DH `tool:`) for a tool no measurement uses
        chain.tool = None;
        if let Some(d) = calibrated_dh.as_mut() {
            d.tool = None;
        }
    }
    let tcp = chain.tool;
    let urdf = match &run.robot {
        RobotSource::Urdf(src) => {
            crate::model::urdf::patch_urdf(src, &chain, tcp).map_err(Box::new)?
        }
        // from the calibrated table's rows where there is one (each origin from its row, not
        // through the world frames: no float noise where a row has a 0), the same FK
        RobotSource::Dh(dh) => crate::model::urdf::chain_to_urdf(
            &calibrated_dh
                .as_ref()
                .map_or(chain.clone(), DhModel::to_chain),
            &dh.name,
        ),
    };
    let linked: Vec<_> = (report.frames.iter())
        .filter(|f| f.link.is_some())
        .cloned()
        .collect();
    let urdf = crate::report_camera::add_frame_links(urdf, &linked)?;
    files.push(("calibrated.urdf".into(), urdf.into_bytes()));
    let want_ur = run.config.raw.output.as_ref().and_then(|o| o.ur_kinematics);
    if let Some(k) = crate::calibrate::ur_kinematics_output(&run.robot, &chain, want_ur)
        .map_err(ReportError::UrKinematics)?
    {
        files.push(("ur_kinematics.yaml".into(), k.into_bytes()));
    }
    if let Some(dh) = calibrated_dh {
        files.push(("calibrated.dh.yaml".into(), dh.to_yaml().into_bytes()));
    }
    if let Some(e) = crate::extension::extensions_yaml(
        &run.problem,
        &run.config,
        &out.x,
        &out.std,
        &out.extension_marks,
        run_id,
    )? {
        files.push(("extensions.yaml".into(), e.into_bytes()));
    }
    for (name, text) in crate::frames::frame_files(run, out, run_id) {
        files.push((
            format!("{}_frame.yaml", file_safe(&name)),
            text.into_bytes(),
        ));
    }
    if n_groups > 0 {
        let svg = crate::plot::distances_svg(
            "Distances between the computed tool points of each pair (seed Fig. 4)",
            &blocks,
        )?;
        files.push(("distances.svg".into(), tag_svg(svg, run_id)));
        let svg = residuals.finish("Distance of each pose from its series mean")?;
        files.push(("residuals.svg".into(), tag_svg(svg, run_id)));
    }
    for (name, svg) in scalar_plots(&report)? {
        files.push((name, tag_svg(svg, run_id)));
    }
    for (name, text) in crate::report_camera::camera_info_files(run, out) {
        files.push((name, text.into_bytes()));
    }
    for (name, svg) in camera_plots(&report)? {
        files.push((name, tag_svg(svg, run_id)));
    }
    let distances = files.iter().find(|f| f.0 == "distances.svg");
    let distances = distances.map(|f| String::from_utf8_lossy(&f.1).into_owned());
    let page = crate::report_html::render(run, out, &report, &html, distances.as_deref());
    files.push(("report.html".into(), page.into_bytes()));
    Ok(Rendered {
        report,
        files,
        mcap,
    })
}

/// `residuals-<measurement>.svg` for every measurement with scalar residuals (distance,
/// tracker, plugins): each residual before and after, in its order, in units of 1e-3 of the
/// measurement's unit (mm for the built-ins, whose residuals are metres).
fn scalar_plots(r: &Report) -> Result<Vec<(String, String)>, ReportError> {
    let mut names: Vec<&str> = Vec::new();
    // a camera's residuals are pixels, drawn per image and across the image (camera_plots)
    let cameras: Vec<&str> = r.cameras.iter().map(|c| c.measurement.as_str()).collect();
    for s in &r.scalars {
        if !names.contains(&s.measurement.as_str()) && !cameras.contains(&s.measurement.as_str()) {
            names.push(&s.measurement);
        }
    }
    let mut used = std::collections::HashSet::new();
    let mut out = Vec::new();
    for name in names {
        let (mut b, mut a) = (Vec::new(), Vec::new());
        for s in r.scalars.iter().filter(|s| s.measurement == name) {
            b.extend(s.before.iter().map(|v| v * 1e3));
            a.extend(s.after.iter().map(|v| v * 1e3));
        }
        let mut file = format!("residuals-{}.svg", file_safe(name));
        let mut n = 2;
        while !used.insert(file.clone()) {
            file = format!("residuals-{}-{n}.svg", file_safe(name));
            n += 1;
        }
        let svg = crate::plot::rows_svg(
            &format!("Residuals of measurement `{name}`"),
            "residual (mm; x 1e-3 of the residual unit)",
            &b,
            &a,
        )?;
        out.push((file, svg));
    }
    Ok(out)
}

/// `reprojection-<camera>.svg` (RMS per image) and `image-plane-<camera>.svg` (the residual
/// vectors across the image) of every camera measurement; a plot with nothing finite to draw
/// is left out (its numbers are in report.json).
fn camera_plots(r: &Report) -> Result<Vec<(String, String)>, ReportError> {
    let mut out = Vec::new();
    for c in &r.cameras {
        let name = file_safe(&c.measurement);
        for (file, svg) in [
            (
                format!("reprojection-{name}.svg"),
                crate::plot_camera::image_rms_svg(c),
            ),
            (
                format!("image-plane-{name}.svg"),
                crate::plot_camera::image_plane_svg(c),
            ),
        ] {
            match svg {
                Ok(svg) => out.push((file, svg)),
                Err(crate::plot::PlotError::NoData { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
    Ok(out)
}

/// Write every output of a run into `dir` as one set ([`crate::outset::publish`]); returns the
/// files written.
pub fn write_outputs(run: &Run, out: &Outcome, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    publish_outputs(run, out, dir).map(|(_, files)| files)
}

/// Render and write every output of a run into `dir` as one set; returns the report and the
/// files written. Nothing under `dir` changes on error.
pub fn publish_outputs(
    run: &Run,
    out: &Outcome,
    dir: &Path,
) -> Result<(Report, Vec<PathBuf>), ReportError> {
    let run_id = crate::outset::new_run_id();
    let rendered = render(run, out, &run_id)?;
    let q = run.config.quiet; // `--quiet`: no note while waiting for the lock
    let files = crate::outset::publish(q, dir, &rendered.files, |staging| match &rendered.mcap {
        None => Ok(Vec::new()),
        Some(series) => {
            let path = staging.join("result.mcap");
            match run.source_time_ns {
                Some(t) => crate::data::mcap::write_result_mcap_at(&path, series, t),
                None => crate::data::mcap::write_result_mcap(&path, series),
            }
            .map_err(|e| e.to_string())?;
            Ok(vec!["result.mcap".to_string()])
        }
    })?;
    Ok((rendered.report, files))
}

/// One figure pair `before -> after` in the display unit of SI unit `unit`.
fn chain(before: f64, after: f64, unit: &str) -> String {
    let (a, u) = in_display_unit(before, unit);
    let (b, _) = in_display_unit(after, unit);
    format!("{a} -> {b} {u}")
}

/// The terminal lines of the fit: one per measurement (its units side by side: a pose's
/// position in mm and orientation in mrad), then one per held-out set of another type.
pub fn fit_lines(r: &Report) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut seen: Vec<&str> = Vec::new();
    for f in &r.fit {
        if seen.contains(&f.measurement.as_str()) {
            continue;
        }
        seen.push(&f.measurement);
        let parts: Vec<String> = (r.fit.iter())
            .filter(|g| g.measurement == f.measurement)
            .map(|g| {
                format!(
                    "{} points, RMS {}, max {}",
                    g.n,
                    chain(g.rms_before, g.rms, &g.unit),
                    chain(g.max_before, g.max, &g.unit)
                )
            })
            .collect();
        out.push(format!(
            "fit {} ({}): {}",
            f.measurement,
            f.type_name,
            parts.join("; ")
        ));
    }
    for h in &r.held_out {
        let Some(f) = &h.fit else {
            out.push(format!(
                "held-out {}: could not be predicted: {}",
                h.name,
                h.error.as_deref().unwrap_or_default()
            ));
            continue;
        };
        let parts: Vec<String> = (f.total.iter())
            .map(|g| {
                format!(
                    "{} points, RMS {}, max {}",
                    g.calibrated.n,
                    chain(g.nominal.rms, g.calibrated.rms, &g.unit),
                    chain(g.nominal.max, g.calibrated.max, &g.unit)
                )
            })
            .collect();
        out.push(format!(
            "held-out {} ({}, predicted with the fitted `{}`; nominal -> calibrated): {}",
            f.name,
            f.type_name,
            f.of,
            parts.join("; ")
        ));
    }
    out
}
