//! The three-target tracker and the 6D pose sensor against the single-target tracker on the
//! same robot configurations: a whole calibration (load, identifiability, LM solve) of the
//! perturbed UR10e seen at 200 random configurations by each sensor (`kincal simulate` with one
//! seed: the same configurations, [`kincal::simulate::sensor`]). The single-target case is the
//! in-run baseline; the ratios are what a second and third reflector (three times the rows,
//! nine more parameters) and a 6D pose (twice the residuals per row, twelve frame parameters)
//! cost. Time per solve; the data are written once to a temporary directory.

use criterion::Criterion;
use std::path::{Path, PathBuf};
use std::time::Duration;

const SENSORS: [(&str, &str); 3] = [
    ("single_target", "type: tracker"),
    (
        "three_targets",
        "type: tracker, targets: {A: [60, 0, 40], B: [-30, 52, 40], C: [-30, -52, 40]}",
    ),
    (
        "pose",
        "type: pose, marker: {xyz: [0, 25, 70], rpy: [0, 0, 45]}, orientation_noise: 0.0114592",
    ),
];

/// Simulate `sensor` into `dir`; returns the generated config.
fn simulate(root: &Path, dir: &Path, sensor: &str) -> PathBuf {
    std::fs::create_dir_all(dir).expect("temporary directory");
    let spec = dir.join("spec.yaml");
    let text = format!(
        "robot: {{dh: {}}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntruth: {{dh: {}}}\n\
         tool: [60, 0, 40]\nsensor: {{{sensor}, configurations: 200, frame: {{xyz: [2500, 400, -350], rpy: [0.5, -0.3, 30]}}, noise: 0.02}}\nseed: 2512\n",
        root.join("robots/ur10e.dh.yaml").display(),
        root.join("configs/sim/ur10e-paper-identified.dh.yaml")
            .display(),
    );
    std::fs::write(&spec, text).expect("spec");
    let out = dir.join("sim");
    kincal::publish::simulation::write_experiment(&spec, &out)
        .expect("simulate")
        .config
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = std::env::temp_dir().join(format!("kincal-bench-sensors-{}", std::process::id()));
    let configs: Vec<(&str, PathBuf)> = SENSORS
        .iter()
        .map(|(name, sensor)| (*name, simulate(root, &tmp.join(name), sensor)))
        .collect();
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    let mut g = c.benchmark_group("sensor_calibration_200_configurations");
    for (name, config) in &configs {
        g.bench_function(*name, |b| {
            b.iter(|| {
                let cfg = kincal::config::Config::load(config).expect("config");
                let run = kincal::calibrate::prepare_config(cfg, None).expect("prepare");
                kincal::calibrate::solve(&run, |_| {}).expect("solve")
            })
        });
    }
    g.finish();
    c.final_summary();
    let _ = std::fs::remove_dir_all(&tmp);
}
