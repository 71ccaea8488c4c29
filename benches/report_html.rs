//! Writing `report.html` for a large run against writing `report.md` of the same run: the
//! UR10e probe-point experiment simulated in memory (1000 series x 1000 poses = 1M poses;
//! `KINCAL_HTML_POSES` lowers it, in whole series of 1000), prepared and solved once, then
//! - `report_md`: [`kincal::report::markdown`] of the report, written to a file;
//! - `report_html_page`: [`kincal::report_html::render`] of the page from the points collected
//!   (in `calibrate` they are collected in the one pass `report::render` makes anyway),
//!   written to a file;
//! - `report_html_with_own_pass`: the same with a pass of its own over the point groups
//!   ([`HtmlPoints`]: FK of every row at the start and at the estimate, the bounded sample).
//!
//! Before the criterion groups, the size of report.html from the full `report::render` of the
//! run is printed and asserted under 5 MB.
//!
//! `cargo bench --bench report_html` (about 3 minutes at 1M poses on 2 cores, most of it the
//! simulation and the solve).

use criterion::{Criterion, criterion_group, criterion_main};
use kincal::calibrate;
use kincal::report::PointGroups;
use kincal::report_html::HtmlPoints;
use std::hint::black_box;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let poses: usize = std::env::var("KINCAL_HTML_POSES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let series = poses.div_ceil(1000).max(3);
    let spec: kincal::simulate::Spec = serde_yaml::from_str(&format!(
        "robot: {{dh: ../../robots/ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntruth: {{dh: ur10e-paper-identified.dh.yaml}}\ntool: [2, -3, 150]\npoints: {series}\nposes_per_point: 1000\norientation_spread: 60\npointing_noise: 0.08\nseed: 2023\n"
    ))
    .unwrap();
    let t = std::time::Instant::now();
    let exp = kincal::simulate::generate(&spec, &root.join("configs/sim")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("probe.csv"),
        kincal::simulate::data_csv(&exp),
    )
    .unwrap();
    drop(exp);
    let cfg = dir.path().join("config.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {}}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
            root.join("robots/ur10e.dh.yaml").display()
        ),
    )
    .unwrap();
    let run = calibrate::prepare(&cfg, None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let rendered = kincal::report::render(&run, &out, "bench").unwrap();
    let file = |name: &str| {
        let f = rendered.files.iter().find(|f| f.0 == name).unwrap();
        f.1.clone()
    };
    let html = file("report.html");
    let distances = String::from_utf8(file("distances.svg")).unwrap();
    println!(
        "{} poses in {series} series: simulated, prepared and solved in {:.1} s; report.html {} bytes ({:.2} MB), report.md {} bytes, distances.svg {} bytes",
        run.problem.instances[0].q.len(),
        t.elapsed().as_secs_f64(),
        html.len(),
        html.len() as f64 / 1e6,
        file("report.md").len(),
        distances.len()
    );
    assert!(html.len() < 5_000_000, "report.html {} bytes", html.len());
    let report = &rendered.report;
    let path = dir.path().join("written");
    let mut g = c.benchmark_group("report_writing_1000_poses_per_series");
    g.sample_size(10);
    g.bench_function(format!("report_md/{poses}"), |b| {
        b.iter(|| {
            std::fs::write(&path, kincal::report::markdown(black_box(report))).unwrap();
        })
    });
    // the page alone, from the points `report::render` collects in its one pass over the rows
    let groups = PointGroups::new(&run);
    let mut pts = HtmlPoints::new(groups.rows_total());
    groups.visit(&run, &out, |_, gp| pts.add(&run, &gp));
    g.bench_function(format!("report_html_page/{poses}"), |b| {
        b.iter(|| {
            let page = kincal::report_html::render(&run, &out, report, &pts, Some(&distances));
            std::fs::write(&path, page).unwrap();
        })
    });
    g.bench_function(format!("report_html_with_own_pass/{poses}"), |b| {
        b.iter(|| {
            let groups = PointGroups::new(&run);
            let mut pts = HtmlPoints::new(groups.rows_total());
            groups.visit(&run, &out, |_, gp| pts.add(&run, &gp));
            let page = kincal::report_html::render(&run, &out, report, &pts, Some(&distances));
            std::fs::write(&path, page).unwrap();
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
