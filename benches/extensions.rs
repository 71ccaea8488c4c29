//! Cost of a model extension per Jacobian row (target: <= 30 % more than the rigid model):
//! the dense Jacobian (`Problem::evaluate`) of a 1000-row tracker problem on a UR10e (DH
//! error model, 27 kinematic + 6 tracker parameters), measured in one invocation:
//!
//! - `rigid`: no extension;
//! - `elastostatic` (joint frames and gravity torques per row, 6 compliances) and
//!   `joint-harmonics` (orders [1, 2] on 6 joints: 24 amplitudes);
//! - `rigid+6`, `rigid+24`: the rigid problem with as many extra pose-Jacobian columns as the
//!   extensions add — the DH model with 6 or 24 extra free translations (along x, y, z in
//!   turn, nominal 0) appended after the TCP, each a genuine column computed by the chain
//!   walk, evaluated by the tracker and scattered into the dense Jacobian. This is what more
//!   parameters cost on their own; an extension's own cost is its time over this baseline.
//!
//! Seeded random joint vectors; the extension problems are built through `calibrate::prepare`,
//! the padded ones from the rigid run's measurement with `Problem::new`.
//!
//! Time is the benchmark thread's CPU time (`/proc/thread-self/schedstat`, the scheduler's
//! on-CPU nanoseconds; wall time where that file is missing): 1000 rows are evaluated on one
//! thread, and on a shared machine wall time mostly measures the wait for a core. Compare
//! the ratios of one invocation, never times of different runs.
//!
//! After criterion's samples the bench prints the median CPU time per row of each problem
//! over interleaved rounds and the two ratios `elastostatic / rigid+6` and `joint-harmonics /
//! rigid+24` (`KINCAL_BENCH_RATIOS=1` prints only these, without criterion).
//!
//! Count mode: `KINCAL_BENCH_ITERS=N KINCAL_BENCH_PROBLEM=elastostatic cargo bench --bench
//! extensions` evaluates one problem N times without criterion and prints its CPU time per
//! row; under `perf stat -e instructions:u` it gives a count that does not depend on the
//! machine's load (subtract a run with a small N for the set-up).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use kincal::kinematics::{Axis, Et, Op};
use kincal::params::Unit;
use kincal::problem::Problem;
use kincal::simulate::Rng;
use std::fmt::Write as _;
use std::hint::black_box;

const ROWS: usize = 1000;

/// On-CPU time of the calling thread (ns), if the kernel tells it.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Criterion measurement: the thread's CPU time (falls back to wall time).
struct CpuTime;

impl criterion::measurement::Measurement for CpuTime {
    type Intermediate = (Option<u64>, std::time::Instant);
    type Value = f64;
    fn start(&self) -> Self::Intermediate {
        (thread_cpu_ns(), std::time::Instant::now())
    }
    fn end(&self, (cpu, wall): Self::Intermediate) -> f64 {
        match (cpu, thread_cpu_ns()) {
            (Some(a), Some(b)) => b.saturating_sub(a) as f64,
            _ => wall.elapsed().as_nanos() as f64,
        }
    }
    fn add(&self, a: &f64, b: &f64) -> f64 {
        a + b
    }
    fn zero(&self) -> f64 {
        0.0
    }
    fn to_f64(&self, v: &f64) -> f64 {
        *v
    }
    fn formatter(&self) -> &dyn criterion::measurement::ValueFormatter {
        static WALL: criterion::measurement::WallTime = criterion::measurement::WallTime;
        criterion::measurement::Measurement::formatter(&WALL)
    }
}

/// The rigid run's problem with `extra` free translations appended after the TCP.
fn padded(cfg: &std::path::Path, extra: usize) -> Problem {
    let mut run = kincal::calibrate::prepare(cfg, None).unwrap();
    let mut model = run.problem.model.clone();
    for i in 0..extra {
        let p = model.params.push(format!("pad.{i}"), Unit::Metre, 0.0);
        model.ets.push(Et {
            op: Op::Trans([Axis::X, Axis::Y, Axis::Z][i % 3]),
            constant: 0.0,
            param: Some(p),
            joint: None,
        });
    }
    let params = model.params.clone();
    Problem::new(model, params, std::mem::take(&mut run.problem.instances))
}

fn bench(c: &mut Criterion<CpuTime>) {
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
    let config = |name: &str, block: &str| {
        let cfg = dir.path().join(format!("{name}.yaml"));
        std::fs::write(
            &cfg,
            format!("robot: {{dh: robot.dh.yaml}}\ntool: {{xyz: [0, 0, 0.15], init: given}}\nmeasurements:\n  - {{name: t, type: tracker, file: tracker.csv}}\n{block}"),
        )
        .unwrap();
        cfg
    };
    let rigid = config("rigid", "");
    let problems: Vec<(&str, Problem)> = vec![
        (
            "rigid",
            kincal::calibrate::prepare(&rigid, None).unwrap().problem,
        ),
        ("rigid+6", padded(&rigid, 6)),
        (
            "elastostatic",
            (kincal::calibrate::prepare(
                &config("elastostatic", "  - {name: e, type: elastostatic}\n"),
                None,
            )
            .unwrap())
            .problem,
        ),
        ("rigid+24", padded(&rigid, 24)),
        (
            "joint-harmonics",
            (kincal::calibrate::prepare(
                &config(
                    "joint-harmonics",
                    "  - {name: h, type: joint-harmonics, orders: [1, 2]}\n",
                ),
                None,
            )
            .unwrap())
            .problem,
        ),
    ];
    // count mode: `KINCAL_BENCH_ITERS=N` evaluates the problem named by
    // `KINCAL_BENCH_PROBLEM` N times without criterion, for a load-independent count under
    // `perf stat -e instructions:u` (see the module comment)
    if std::env::var_os("KINCAL_BENCH_RATIOS").is_some() {
        ratios(&problems);
        return;
    }
    if let Ok(n) = std::env::var("KINCAL_BENCH_ITERS") {
        let n: usize = n.parse().expect("KINCAL_BENCH_ITERS: a count");
        let want = std::env::var("KINCAL_BENCH_PROBLEM").unwrap_or_default();
        let (_, pr) = (problems.iter().find(|(name, _)| *name == want)).expect(
            "KINCAL_BENCH_PROBLEM: rigid, rigid+6, elastostatic, rigid+24 or joint-harmonics",
        );
        let x = pr.params.values();
        let mut r = vec![0.0; pr.n_residuals];
        let mut g = nalgebra::DMatrix::zeros(pr.n_residuals, pr.params.len());
        let t0 = thread_cpu_ns();
        for _ in 0..n {
            pr.evaluate(black_box(&x), &mut r, Some(&mut g)).unwrap();
            black_box(&g);
        }
        if let (Some(a), Some(b)) = (t0, thread_cpu_ns()) {
            let per_row = (b - a) as f64 / (n * ROWS) as f64;
            eprintln!("{want}: {n} evaluations, {per_row:.1} ns CPU per row");
        }
        return;
    }
    for (name, pr) in &problems {
        let x = pr.params.values();
        let mut r = vec![0.0; pr.n_residuals];
        let mut g = nalgebra::DMatrix::zeros(pr.n_residuals, pr.params.len());
        group.bench_function(BenchmarkId::new(*name, ROWS), |b| {
            b.iter(|| {
                pr.evaluate(black_box(&x), &mut r, Some(&mut g)).unwrap();
                black_box(&g);
            })
        });
    }
    group.finish();
    ratios(&problems);
}

/// The ratios the target is about, measured in one invocation: the problems evaluated in
/// interleaved rounds (so a change of the machine's load hits all alike) of at least 0.1 s of
/// evaluations each (the kernel may update a running thread's CPU time only at scheduler
/// ticks, 4 ms here: a shorter round reads in quanta of the tick), the median and the minimum
/// CPU time per row of each (another process sharing the core or its caches only adds time:
/// the minimum is the cost of the code, the median what a loaded machine sees), and the
/// ratios `elastostatic / rigid+6`, `joint-harmonics / rigid+24` of both (target <= 1.3).
fn ratios(problems: &[(&str, Problem)]) {
    const ROUNDS: usize = 21;
    const ROUND_NS: f64 = 1e8;
    let mut bufs: Vec<_> = (problems.iter())
        .map(|(_, pr)| {
            (
                pr.params.values(),
                vec![0.0; pr.n_residuals],
                nalgebra::DMatrix::zeros(pr.n_residuals, pr.params.len()),
            )
        })
        .collect();
    // evaluations per round: at least ROUND_NS of wall time for every problem (the fastest)
    let evals: Vec<f64> = (problems.iter().zip(&mut bufs))
        .map(|((_, pr), (x, r, g))| {
            let t = std::time::Instant::now();
            for _ in 0..3 {
                pr.evaluate(black_box(x), r, Some(g)).unwrap();
            }
            t.elapsed().as_nanos() as f64 / 3.0
        })
        .collect();
    let fastest = evals.iter().copied().fold(f64::INFINITY, f64::min).max(1.0);
    let evals = (ROUND_NS / fastest).ceil() as usize;
    let mut times = vec![Vec::with_capacity(ROUNDS); problems.len()];
    for _ in 0..ROUNDS {
        for ((_, pr), ((x, r, g), t)) in problems.iter().zip(bufs.iter_mut().zip(&mut times)) {
            let (c0, w0) = (thread_cpu_ns(), std::time::Instant::now());
            for _ in 0..evals {
                pr.evaluate(black_box(x), r, Some(g)).unwrap();
                black_box(&g);
            }
            let ns = match (c0, thread_cpu_ns()) {
                (Some(a), Some(b)) => b.saturating_sub(a) as f64,
                _ => w0.elapsed().as_nanos() as f64,
            };
            t.push(ns / (evals * ROWS) as f64);
        }
    }
    for t in &mut times {
        t.sort_by(f64::total_cmp);
    }
    let median: Vec<f64> = times.iter().map(|t| t[t.len() / 2]).collect();
    let min: Vec<f64> = times.iter().map(|t| t[0]).collect();
    let of = |v: &[f64], name: &str| (problems.iter().position(|(n, _)| *n == name)).map(|i| v[i]);
    for (((name, _), m), lo) in problems.iter().zip(&median).zip(&min) {
        println!(
            "per row ({ROUNDS} interleaved rounds of {evals} evaluations): {name:<16} median {m:7.1} ns CPU, min {lo:7.1} ns CPU"
        );
    }
    for (ext, base) in [("elastostatic", "rigid+6"), ("joint-harmonics", "rigid+24")] {
        for (what, v) in [("median", &median), ("min", &min)] {
            if let (Some(a), Some(b)) = (of(v, ext), of(v, base)) {
                println!(
                    "ratio {ext} / {base} ({what}): {:.3} (target <= 1.300){}",
                    a / b,
                    if a / b <= 1.3 { "" } else { "  ABOVE TARGET" }
                );
            }
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(CpuTime);
    targets = bench
}
criterion_main!(benches);
