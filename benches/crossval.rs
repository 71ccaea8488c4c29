//! Cross-validation time on real data: leave-one-placement-out over the 9 placements of the
//! MUKCa project's `panda_2` (`configs/mukca-panda2-all.yaml`, 25-parameter `full` model with
//! the default priors; each fold loads its config and data, fits twice (first fit, weak
//! analysis, final MAP fit) and scores the left-out placement). Target: < 1 s for the 9 folds.
//! Measured with every core (folds run in parallel with rayon) and on one thread, in the same
//! run, so the ratio is the parallel speed-up. Needs `../shared/data` beside the project;
//! without it the bench prints that it was skipped.

use criterion::Criterion;
use std::path::Path;
use std::time::Duration;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = root.join("configs/mukca-panda2-all.yaml");
    if !root.join("../shared/data/mukca/panda_2").is_dir() {
        eprintln!("crossval bench skipped: ../shared/data/mukca/panda_2 is not beside the project");
        return;
    }
    let by = kincal::crossval::Split::Measurement;
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    let mut g = c.benchmark_group("crossval_panda2_9_placements");
    g.bench_function("all_cores", |b| {
        b.iter(|| kincal::crossval::run(&config, by, None).expect("cross-validation"))
    });
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    g.bench_function("one_thread", |b| {
        b.iter(|| {
            one.install(|| kincal::crossval::run(&config, by, None).expect("cross-validation"))
        })
    });
    g.finish();
    c.final_summary();
}
