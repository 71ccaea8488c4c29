//! `plan::run` (candidates by IK, identifiability, D-optimal selection, predictions) for the
//! issue's targets: 3 points x 21 orientations on the UR10e (DH model, <= 2 s) and on the
//! 7-joint iiwa14 URDF (full model, <= 5 s).

use criterion::{Criterion, criterion_group, criterion_main};
use kincal::plan::{self, PlanFile};
use std::hint::black_box;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ur = std::fs::read_to_string(root.join("configs/plan-ur10e.yaml"))
        .unwrap()
        .replace("poses_per_point: 12", "poses_per_point: 21");
    let iiwa = "robot: {urdf: ../robots/iiwa14.urdf}\nmodel: full\nunits: {length: mm, angle: deg}\ntool: {xyz: [0, 0, 150]}\npoints: [[600, -200, 200], [600, 200, 200], [500, 0, 300]]\nposes_per_point: 21\napproach: {axis: [0, 0, -1], cone: 45}\nnoise: 0.08\nkeep_out: {z_min: -50}\nseed: 1\n";
    let mut g = c.benchmark_group("plan");
    g.sample_size(10);
    for (name, text) in [("ur10e_3x21", ur.as_str()), ("iiwa14_full_3x21", iiwa)] {
        let f = PlanFile::parse(text, &root.join("configs/bench-plan.yaml")).unwrap();
        g.bench_function(name, |b| b.iter(|| black_box(plan::run(&f).unwrap())));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
