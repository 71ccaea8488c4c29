//! Overhead of a dynamic plugin call (through the C ABI) versus the same model built in:
//! the `plane-contact` example evaluated on UR10e poses, residuals and Jacobians, for a
//! large batch (256 rows: per-row cost) and the smallest one (4 rows: fixed cost per call, FFI +
//! `catch_unwind` + slice checks). The plugin is a dev-dependency, so `cargo bench` has built its
//! cdylib beside the bench binary. Seeded random joint vectors.

#[path = "../tests/common/build_plugins.rs"]
mod build_plugins;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::problem::PoseBuffers;
use kincal::simulate::Rng;
use kincal_plugin_sdk::{Measurement, MeasurementFactory, Output, Table};
use std::hint::black_box;

fn ur10e() -> KinematicModel {
    let dh = DhModel::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/robots/ur10e.dh.yaml"
    )))
    .expect("robots/ur10e.dh.yaml");
    KinematicModel::from_dh(&dh)
}

fn bench(c: &mut Criterion) {
    let dir = build_plugins::deps_dir();
    let dynamic = kincal::plugin_host::load(&build_plugins::lib_file(&dir, "kincal-plane-contact"))
        .expect("the example plugin loads");
    let model = ur10e();
    let p = model.params.nominals();
    let prep = model.prepare(&p);
    let nk = model.n_params();
    let mut rng = Rng::new(7);
    let cfg = serde_json::json!({"normal": [0.0, 0.0, 1.0]});
    let mut group = c.benchmark_group("plane_contact_evaluate");
    for rows in [4usize, 256] {
        let q: Vec<Vec<f64>> = (0..rows)
            .map(|_| (0..6).map(|_| rng.range(-2.5, 2.5)).collect())
            .collect();
        let table = Table {
            rows: q.len(),
            ..Default::default()
        };
        let mut buf = PoseBuffers::default();
        buf.fill(
            &prep,
            &kincal::data::JointRows::from_vecs(&q).unwrap(),
            true,
        );
        let poses = buf.view(nk);
        let own = [0.01, -0.02, 0.3];
        let builtin = kincal_plane_contact::PlaneContactFactory
            .create(&cfg, &table)
            .unwrap();
        let dynamic = dynamic.create(&cfg, &table).unwrap();
        let n = q.len();
        group.throughput(Throughput::Elements(n as u64));
        for (name, m) in [("built-in", &builtin), ("dynamic", &dynamic)] {
            let mut r = vec![0.0; n];
            let mut jk = vec![0.0; n * nk];
            let mut jo = vec![0.0; n * 3];
            group.bench_function(BenchmarkId::new(format!("{name}/jacobian"), n), |b| {
                b.iter(|| {
                    jk.iter_mut().for_each(|v| *v = 0.0);
                    m.evaluate(
                        black_box(&poses),
                        black_box(&own),
                        Output {
                            residuals: &mut r,
                            jac_kin: Some(&mut jk),
                            jac_own: Some(&mut jo),
                        },
                    )
                    .unwrap();
                    black_box(&r);
                })
            });
            group.bench_function(BenchmarkId::new(format!("{name}/residuals"), n), |b| {
                b.iter(|| {
                    m.evaluate(
                        black_box(&poses),
                        black_box(&own),
                        Output {
                            residuals: &mut r,
                            jac_kin: None,
                            jac_own: None,
                        },
                    )
                    .unwrap();
                    black_box(m.criterion(&r))
                })
            });
        }
    }
    group.finish();
}

fn check_same_numbers(_: &mut Criterion) {
    // Not a timing: the two paths must compute the same residuals (guards the bench itself).
    let dir = build_plugins::deps_dir();
    let dynamic =
        kincal::plugin_host::load(&build_plugins::lib_file(&dir, "kincal-plane-contact")).unwrap();
    let model = ur10e();
    let prep = model.prepare(&model.params.nominals());
    let q: Vec<Vec<f64>> = (0..8).map(|i| vec![0.1 * i as f64; 6]).collect();
    let mut buf = PoseBuffers::default();
    buf.fill(
        &prep,
        &kincal::data::JointRows::from_vecs(&q).unwrap(),
        false,
    );
    let table = Table {
        rows: 8,
        ..Default::default()
    };
    let cfg = serde_json::json!({});
    let a: Box<dyn Measurement> = kincal_plane_contact::PlaneContactFactory
        .create(&cfg, &table)
        .unwrap();
    let b = dynamic.create(&cfg, &table).unwrap();
    let (mut ra, mut rb) = (vec![0.0; 8], vec![0.0; 8]);
    for (m, r) in [(&a, &mut ra), (&b, &mut rb)] {
        m.evaluate(
            &buf.view(model.n_params()),
            &[0.1, 0.2, 0.3],
            Output {
                residuals: r,
                jac_kin: None,
                jac_own: None,
            },
        )
        .unwrap();
    }
    assert_eq!(ra, rb);
}

criterion_group!(benches, check_same_numbers, bench);
criterion_main!(benches);
