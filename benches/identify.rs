//! Identifiability stage 1 (the point-space R factor of `[gauges | J_points]`, issue 12) at
//! 1M poses: `identify::point_space_r` by TSQR (`Factoring::Tsqr`, what `identify::analyse`
//! uses) against the previous path in the same run (`Factoring::Stacked`: nalgebra's QR of
//! each dense 3072-row chunk, chunk factors stacked one after the other), then the whole
//! `identify::analyse`. Data: the UR10e seed simulation (3 points x 33,334 poses, IK on the
//! paper's true table) repeated to `KINCAL_IDENTIFY_ROWS` rows (default 1,000,000; the same
//! cost per row as distinct poses). Prints the ratio of one timed run of each, and checks
//! that both factors have the same Gram matrix `R^T R` and that the verdicts are today's.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use kincal::{calibrate, identify};
use std::hint::black_box;
use std::path::Path;

fn stage1(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rows: usize = std::env::var("KINCAL_IDENTIFY_ROWS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let spec: kincal::simulate::Spec = serde_yaml::from_str(
        "robot: {dh: ../../robots/ur10e.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\ntruth: {dh: ur10e-paper-identified.dh.yaml}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 33334\norientation_spread: 60\npointing_noise: 0.08\nseed: 2023\n",
    )
    .unwrap();
    let exp = kincal::simulate::generate(&spec, &root.join("configs/sim")).unwrap();
    let csv = kincal::simulate::data_csv(&exp);
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    let body: Vec<&str> = lines.collect();
    let mut out = String::with_capacity(rows * 120);
    out.push_str(header);
    out.push('\n');
    for k in 0..rows {
        out.push_str(body[k % body.len()]);
        out.push('\n');
    }
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("probe.csv"), out).unwrap();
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
    let problem = &run.problem;
    let x = problem.params.values();
    let gauge = problem.gauge();
    let hows = [
        ("stacked_baseline", identify::Factoring::Stacked),
        ("tsqr", identify::Factoring::Tsqr),
    ];
    // the same geometry: R^T R equal to roundoff
    let grams: Vec<_> = hows
        .iter()
        .map(|(_, h)| {
            let r = identify::point_space_r(problem, &x, &gauge, *h);
            r.tr_mul(&r)
        })
        .collect();
    let diff = (&grams[0] - &grams[1]).abs().max() / grams[0].abs().max();
    assert!(diff < 1e-10, "Gram matrices differ by {diff:e}");
    let mut g = c.benchmark_group("identify_stage1");
    g.sample_size(10);
    g.throughput(Throughput::Elements(rows as u64));
    for (name, how) in hows {
        g.bench_function(BenchmarkId::new(name, rows), |b| {
            b.iter(|| black_box(identify::point_space_r(problem, &x, &gauge, how)))
        });
    }
    g.bench_function(BenchmarkId::new("analyse", rows), |b| {
        b.iter(|| black_box(identify::analyse(problem, &identify::Options::default())))
    });
    g.finish();
    let mut t = Vec::new();
    for (_, how) in hows {
        let s = std::time::Instant::now();
        black_box(identify::point_space_r(problem, &x, &gauge, how));
        t.push(s.elapsed().as_secs_f64());
    }
    let id = identify::analyse(problem, &identify::Options::default()).unwrap();
    assert_eq!(id, run.ident, "the verdicts of prepare");
    println!(
        "\n{rows} poses, {} threads: stage 1 stacked (baseline) {:.3} s, tsqr {:.3} s, ratio {:.2}x; Gram difference {diff:.1e}",
        rayon::current_num_threads(),
        t[0],
        t[1],
        t[0] / t[1]
    );
}

criterion_group!(benches, stage1);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
