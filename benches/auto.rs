//! The cost of `model: auto` (issue 27) against a single fit, in the same run:
//! - `paper`: the seed paper's case (`configs/ur10e-fixed-point.yaml`: UR10e, 63 poses in 3
//!   series): the config as shipped (`model: dh`, one fit) against the same config without
//!   `model:` (the selection: up to 9 candidates x 5 pose folds, then the winner's fit).
//!   Target: within 20x.
//! - `large`: 100k simulated probe poses (3 series, the seed paper's true table, 0.08 mm): one
//!   `model: dh` fit against `auto`, which scores the candidates on an evenly spaced subsample
//!   of about `select::LARGE_ROWS` rows and fits the winner on all of them. The selection's cost
//!   is then bounded (it does not grow with the rows beyond reading the files once), so the
//!   ratio falls towards 1 as the data grows; 1M poses are measured by hand
//!   (docs/performance.md). Target: within 3x at 1M.
//!
//! Each iteration prepares (loads the data) and solves; outputs are not written.

use criterion::Criterion;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn fit(cfg: &Path) -> f64 {
    let run = kincal::select::prepare(kincal::config::Config::load(cfg).unwrap(), None).unwrap();
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    out.solution.final_cost
}

/// `text` without its `model:` line, written beside `like` (paths stay relative).
fn without_model(like: &Path, text: &str, name: &str) -> PathBuf {
    let auto: String = (text.lines())
        .filter(|l| !l.starts_with("model:"))
        .map(|l| format!("{l}\n"))
        .collect();
    let path = like.with_file_name(name);
    std::fs::write(&path, auto).unwrap();
    path
}

/// 100k probe poses of the UR10e in 3 series and two configs (`model: dh`, auto).
fn large(dir: &Path) -> (PathBuf, PathBuf) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let spec: kincal::simulate::Spec = serde_yaml::from_str(
        "robot: {dh: ../../robots/ur10e.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\ntruth: {dh: ur10e-paper-identified.dh.yaml}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 33334\norientation_spread: 60\npointing_noise: 0.08\nseed: 2023\n",
    )
    .unwrap();
    let exp = kincal::simulate::generate(&spec, &root.join("configs/sim")).unwrap();
    std::fs::write(dir.join("probe.csv"), kincal::simulate::data_csv(&exp)).unwrap();
    let text = format!(
        "robot: {{dh: {}}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\nsolver: {{method: lm, max_iterations: 100}}\n",
        root.join("robots/ur10e.dh.yaml").display()
    );
    let single = dir.join("single.yaml");
    std::fs::write(&single, &text).unwrap();
    let auto = without_model(&single, &text, "auto.yaml");
    (single, auto)
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    let paper = root.join("configs/ur10e-fixed-point.yaml");
    let text = std::fs::read_to_string(&paper).unwrap();
    let auto = without_model(&paper, &text, ".bench-auto-ur10e-fixed-point.yaml");
    let mut g = c.benchmark_group("auto_paper_63_poses");
    g.bench_function("single_fit", |b| b.iter(|| fit(&paper)));
    g.bench_function("auto", |b| b.iter(|| fit(&auto)));
    g.finish();
    let _ = std::fs::remove_file(&auto);
    let dir = tempfile::tempdir().unwrap();
    let (single, auto) = large(dir.path());
    let mut g = c.benchmark_group("auto_100k_poses");
    g.bench_function("single_fit", |b| b.iter(|| fit(&single)));
    g.bench_function("auto", |b| b.iter(|| fit(&auto)));
    g.finish();
    c.final_summary();
}
