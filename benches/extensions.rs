//! Cost of a model extension per Jacobian row (target: <= 30 % more than the rigid model):
//! the Jacobian of a 1000-row tracker problem on a UR10e, without an extension, with
//! `elastostatic` (joint frames and gravity torques per row) and with `joint-harmonics`.
//! Seeded random joint vectors; the problems are built through `calibrate::prepare`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use kincal::simulate::Rng;
use std::fmt::Write as _;
use std::hint::black_box;

const ROWS: usize = 1000;

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/robots/ur10e.dh.yaml"),
        dir.path().join("robot.dh.yaml"),
    )
    .unwrap();
    let names = [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ];
    let mut s = format!("{},x,y,z,payload\n", names.join(","));
    let mut rng = Rng::new(5);
    for _ in 0..ROWS {
        for _ in 0..6 {
            let _ = write!(s, "{},", rng.range(-2.5, 2.5));
        }
        let _ = writeln!(
            s,
            "{},{},{},5",
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            0.5
        );
    }
    std::fs::write(dir.path().join("tracker.csv"), s).unwrap();
    let mut group = c.benchmark_group("extension_jacobian");
    group.sample_size(20);
    group.measurement_time(std::time::Duration::from_secs(3));
    group.throughput(Throughput::Elements(ROWS as u64));
    for (name, block) in [
        ("rigid", ""),
        ("elastostatic", "  - {name: e, type: elastostatic}\n"),
        (
            "joint-harmonics",
            "  - {name: h, type: joint-harmonics, orders: [1, 2]}\n",
        ),
    ] {
        let cfg = dir.path().join(format!("{name}.yaml"));
        std::fs::write(
            &cfg,
            format!("robot: {{dh: robot.dh.yaml}}\ntool: {{xyz: [0, 0, 0.15], init: given}}\nmeasurements:\n  - {{name: t, type: tracker, file: tracker.csv}}\n{block}"),
        )
        .unwrap();
        let run = kincal::calibrate::prepare(&cfg, None).unwrap();
        let pr = &run.problem;
        let x = pr.params.values();
        let mut r = vec![0.0; pr.n_residuals];
        let mut g = nalgebra::DMatrix::zeros(pr.n_residuals, pr.params.len());
        group.bench_function(BenchmarkId::new(name, ROWS), |b| {
            b.iter(|| {
                pr.evaluate(black_box(&x), &mut r, Some(&mut g)).unwrap();
                black_box(&g);
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
