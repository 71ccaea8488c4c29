//! The report's streamed pass over the point groups (`report::PointGroups`, bounded memory)
//! against the earlier all-at-once path (`report::group_points`): the same points, the same
//! statistics and the same plots, bit for bit and byte for byte.

use kincal::calibrate;
use kincal::report::{self, GroupPoints, PointGroups};
use std::path::Path;

/// A simulated probe-point run: 3 series of unequal length (800, 2300, 200 rows), one longer
/// than the parallel threshold of a group.
fn run_in(dir: &Path) -> (calibrate::Run, calibrate::Outcome) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let spec: kincal::simulate::Spec = serde_yaml::from_str(&format!(
        "robot: {{dh: {root}/robots/ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\n\
         truth: {{length: 0.5, angle: 0.05}}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 2300\n\
         orientation_spread: 60\npointing_noise: 0.05\nseed: 7\n",
        root = root.display()
    ))
    .unwrap();
    let mut exp = kincal::simulate::generate(&spec, root).unwrap();
    exp.series[0].truncate(800);
    exp.series[2].truncate(200);
    let csv = kincal::simulate::data_csv(&exp);
    std::fs::write(dir.join("probe.csv"), csv).unwrap();
    std::fs::write(
        dir.join("config.yaml"),
        format!(
            "robot: {{dh: {}/robots/ur10e.dh.yaml}}\nmodel: dh\ntool: {{init: pivot}}\n\
             parameters:\n  - {{match: \"*\", status: identify}}\n\
             measurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\n\
             solver: {{method: lm, max_iterations: 100}}\n",
            root.display()
        ),
    )
    .unwrap();
    let run = calibrate::prepare(&dir.join("config.yaml"), Some(&dir.join("out"))).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    (run, out)
}

fn same(a: &GroupPoints, b: &GroupPoints) -> bool {
    let bits = |v: &[[f64; 3]]| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
    a.k == b.k
        && a.group == b.group
        && bits(&a.before) == bits(&b.before)
        && bits(&a.after) == bits(&b.after)
}

#[test]
fn streamed_groups_render_exactly_what_the_held_points_render() {
    let dir = tempfile::tempdir().unwrap();
    let (run, out) = run_in(dir.path());
    let held = report::group_points(&run, &out);
    assert_eq!(held.len(), 3);
    assert!(held.iter().any(|g| g.before.len() > 2000));
    // the same groups and points for any batch size (one group per batch, several, all)
    for batch in [1, 900, 5000, report::GROUP_BATCH_ROWS] {
        let mut seen = Vec::new();
        PointGroups::new(&run).visit_in(&run, &out, batch, |i, gp| {
            assert_eq!(i, seen.len());
            seen.push(gp);
        });
        assert_eq!(seen.len(), held.len(), "batch {batch}");
        for (a, b) in seen.iter().zip(&held) {
            assert!(same(a, b), "batch {batch}: group {}", b.group.name);
        }
    }
    // the report from the stream is the report from the held points
    let streamed = report::build(&run, &out);
    let reference = report::build_with(&run, &out, report::summarize_points(&run, &held));
    assert_eq!(
        serde_json::to_string(&streamed).unwrap(),
        serde_json::to_string(&reference).unwrap()
    );
    assert_eq!(streamed.rows_total, 3300);
    assert_eq!(streamed.rows.len(), 3300);
    // the plots from the stream are those of the held points (the earlier render)
    let rendered = report::render(&run, &out, "id").unwrap();
    let file = |name: &str| -> String {
        let (_, bytes) = rendered.files.iter().find(|(n, _)| n == name).unwrap();
        String::from_utf8(bytes.clone()).unwrap()
    };
    let dist = |a: &[f64; 3], b: &[f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let mean = |pts: &[[f64; 3]]| {
        let mut m = [0.0; 3];
        for p in pts {
            for c in 0..3 {
                m[c] += p[c] / pts.len() as f64;
            }
        }
        m
    };
    let name = |gp: &GroupPoints| format!("{}/{}", run.problem.instances[gp.k].name, gp.group.name);
    let per_group = report::pair_sample_per_group(held.len());
    let blocks: Vec<kincal::plot::PairBlock> = (held.iter().enumerate())
        .map(|(i, gp)| {
            let (b, a, sampled) =
                report::pair_distances_mm(&gp.before, &gp.after, per_group, 0x6b69_6e63 + i as u64);
            let m = gp.before.len();
            kincal::plot::PairBlock {
                name: name(gp),
                before_mm: b,
                after_mm: a,
                rms_before_mm: report::rms_pair_distance(&gp.before) * 1e3,
                rms_after_mm: report::rms_pair_distance(&gp.after) * 1e3,
                pairs: m * (m - 1) / 2,
                sampled,
            }
        })
        .collect();
    let want = kincal::plot::distances_svg(
        "Distances between the computed tool points of each pair (seed Fig. 4)",
        &blocks,
    )
    .unwrap();
    assert_eq!(
        file("distances.svg"),
        format!("<!-- kincal run id -->\n{want}")
    );
    let per: Vec<(String, Vec<f64>, Vec<f64>)> = (held.iter())
        .map(|gp| {
            let (mb, ma) = (mean(&gp.before), mean(&gp.after));
            (
                name(gp),
                gp.before.iter().map(|p| dist(p, &mb) * 1e3).collect(),
                gp.after.iter().map(|p| dist(p, &ma) * 1e3).collect(),
            )
        })
        .collect();
    let want =
        kincal::plot::residuals_svg("Distance of each pose from its series mean", &per).unwrap();
    assert_eq!(
        file("residuals.svg"),
        format!("<!-- kincal run id -->\n{want}")
    );
}

/// `kincal simulate` streams the data file row by row: the file is the text of every row, as
/// the experiment generated them (written out here by hand), and a `--json` run lists it.
#[test]
fn simulate_writes_every_row_of_the_experiment() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "robot: {{dh: {root}/robots/ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\n\
         truth: {{length: 0.5, angle: 0.05}}\ntool: [2, -3, 150]\npoints: 4\nposes_per_point: 30\n\
         orientation_spread: 60\npointing_noise: 0.05\nencoder_noise: 0.001\nseed: 11\n",
        root = root.display()
    );
    let spec_path = dir.path().join("spec.yaml");
    std::fs::write(&spec_path, &text).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["--json", "simulate"])
        .arg(&spec_path)
        .arg("--out")
        .arg(dir.path().join("sim"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["rows"], 120);
    let files: Vec<String> = (json["files"].as_array().unwrap().iter())
        .map(|f| f.as_str().unwrap().to_string())
        .collect();
    assert!(
        files.iter().any(|f| f.ends_with("data/probe.csv")),
        "{files:?}"
    );
    let spec: kincal::simulate::Spec = serde_yaml::from_str(&text).unwrap();
    let exp = kincal::simulate::generate(&spec, dir.path()).unwrap();
    let mut want = format!("series,{}\n", exp.model.joint_names.join(","));
    for (i, rows) in exp.series.iter().enumerate() {
        for q in rows {
            want.push_str(&format!("p{i}"));
            for v in q {
                want.push_str(&format!(",{v}"));
            }
            want.push('\n');
        }
    }
    let got = std::fs::read_to_string(dir.path().join("sim/data/probe.csv")).unwrap();
    assert_eq!(got.lines().count(), 121);
    assert_eq!(got, want);
    assert_eq!(kincal::simulate::data_csv(&exp), want);
}
