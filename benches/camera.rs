//! A camera calibration against the probe-point calibration of the same robot: the perturbed
//! UR10e (the seed paper's true DH table), 100 images x 54 corners of an eye-in-hand camera
//! (`kincal simulate`, `sensor: {type: camera}`: robot, hand-eye, target pose and intrinsics in
//! one solve, 10,800 pixel residuals, 21 own parameters) and, in the same run, 100 probe poses
//! on 5 fixed points (the seed experiment's shape). Time per whole calibration (load,
//! identifiability, closed-form starts, LM solve), and the LM iterations each takes (printed
//! first: time per iteration = time / iterations); the data are written once to a temporary
//! directory.

use criterion::Criterion;
use std::path::{Path, PathBuf};
use std::time::Duration;

const CASES: [(&str, &str); 2] = [
    (
        "camera_100_images_54_corners",
        "sensor: {type: camera, mount: eye-in-hand, configurations: 100, \
         intrinsics: {fx: 905, fy: 902, cx: 646, cy: 478, distortion: [-0.12, 0.08, 0.0008, -0.0005, 0], width: 1280, height: 960}, \
         extrinsics: {xyz: [5, 65, 45], rpy: [0.5, -1, 90]}, target: {grid: [9, 6], square: 30}, \
         target_pose: {xyz: [800, 150, 20], rpy: [180, 0, 25]}, distance: [350, 700], max_angle: 35, noise: 0.3}",
    ),
    (
        "probe_point_100_poses",
        "tool: [2, -3, 150]\npoints: 5\nposes_per_point: 20\norientation_spread: 60\npointing_noise: 0.08",
    ),
];

/// Simulate case `body` into `dir`; returns the generated config.
fn simulate(root: &Path, dir: &Path, body: &str) -> PathBuf {
    std::fs::create_dir_all(dir).expect("temporary directory");
    let spec = dir.join("spec.yaml");
    let text = format!(
        "robot: {{dh: {}}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntruth: {{dh: {}}}\n{body}\nseed: 2626\n",
        root.join("robots/ur10e.dh.yaml").display(),
        root.join("configs/sim/ur10e-paper-identified.dh.yaml")
            .display(),
    );
    std::fs::write(&spec, text).expect("spec");
    kincal::publish::simulation::write_experiment(&spec, &dir.join("sim"))
        .expect("simulate")
        .config
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = std::env::temp_dir().join(format!("kincal-bench-camera-{}", std::process::id()));
    let configs: Vec<(&str, PathBuf)> = CASES
        .iter()
        .map(|(name, body)| (*name, simulate(root, &tmp.join(name), body)))
        .collect();
    // the per-iteration figure: a whole calibration's time over its LM iterations
    for (name, config) in &configs {
        let cfg = kincal::config::Config::load(config).expect("config");
        let run = kincal::calibrate::prepare_config(cfg, None).expect("prepare");
        let out = kincal::calibrate::solve(&run, |_| {}).expect("solve");
        eprintln!(
            "{name}: {} residuals, {} estimated parameters, {} LM iterations per calibration",
            run.problem.n_residuals,
            out.free.len(),
            out.solution.iterations
        );
    }
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    let mut g = c.benchmark_group("camera_vs_probe_point");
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
