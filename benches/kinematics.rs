//! FK and FK + full parameter Jacobian per pose: the UR10e (DH model, 27 parameters) and a
//! 7-joint URDF arm (full model), with a central finite-difference Jacobian as the in-run
//! baseline. Seeded random joint vectors.

use criterion::{Criterion, criterion_group, criterion_main};
use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::simulate::Rng;
use std::hint::black_box;

fn ur10e() -> KinematicModel {
    let dh = DhModel::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/robots/ur10e.dh.yaml"
    )))
    .expect("robots/ur10e.dh.yaml");
    KinematicModel::from_dh(&dh)
}

fn arm7() -> KinematicModel {
    let src = kincal::model::urdf::load_urdf(
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/robots/skewed7.urdf")),
        None,
        None,
    )
    .expect("robots/skewed7.urdf");
    KinematicModel::full(&src.chain)
}

fn qs(n: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
    (0..256)
        .map(|_| (0..n).map(|_| rng.range(-3.0, 3.0)).collect())
        .collect()
}

/// Central-difference position Jacobian (the baseline the analytic one is compared with).
fn fd_jacobian(model: &KinematicModel, p: &[f64], q: &[f64], out: &mut [f64]) {
    let np = p.len();
    let mut pp = p.to_vec();
    let h = 1e-6;
    for k in 0..np {
        pp[k] = p[k] + h;
        let a = model.prepare(&pp).pose(q).position;
        pp[k] = p[k] - h;
        let b = model.prepare(&pp).pose(q).position;
        pp[k] = p[k];
        for c in 0..3 {
            out[c * np + k] = (a[c] - b[c]) / (2.0 * h);
        }
    }
}

fn bench(c: &mut Criterion) {
    let mut rng = Rng::new(42);
    for (name, model) in [("ur10e_dh27", ur10e()), ("arm7_full", arm7())] {
        let p = model.params.nominals();
        let prep = model.prepare(&p);
        let q = qs(model.dof(), &mut rng);
        let np = model.n_params();
        let mut dp = vec![0.0; 3 * np];
        let mut dr = vec![0.0; 3 * np];
        let mut i = 0;
        c.bench_function(&format!("{name}/fk_pose"), |b| {
            b.iter(|| {
                i = (i + 1) & 255;
                black_box(prep.pose(black_box(&q[i])))
            })
        });
        c.bench_function(&format!("{name}/fk_plus_param_jacobian"), |b| {
            b.iter(|| {
                i = (i + 1) & 255;
                black_box(prep.pose_jacobian(black_box(&q[i]), &mut dp, &mut dr, &mut [], &mut []))
            })
        });
        c.bench_function(&format!("{name}/fk_plus_fd_jacobian_baseline"), |b| {
            b.iter(|| {
                i = (i + 1) & 255;
                fd_jacobian(&model, &p, black_box(&q[i]), &mut dp);
                black_box(&dp);
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
