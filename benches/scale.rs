//! `calibrate` (prepare + solve + rendering of every output) against the row count, to show
//! linear growth: 1k .. 100k rows of the UR10e, (a) in 3 series (long series: pair statistics
//! sampled) and (b) in series of 21 poses (up to 4,762 series). The data are simulated once
//! (3 points x 33,334 poses, IK on the seed paper's true table) and cut to size. Compare the
//! time per row across sizes: a quadratic step shows as a growing time per row. The group
//! `phases_3_series` times identifiability and the LM solve alone up to 300k rows.
//!
//! `cargo bench --bench scale -- table` (not criterion): the issue-12 scale table on one
//! simulated experiment of 1000 series x 1000 poses (UR10e, probe-point; cut to 1k, 10k,
//! 100k, 1M poses; `KINCAL_SCALE_MAX` lowers the largest size): per-phase times of the
//! library's `calibrate` path (load + identify, identify alone, solve, render, write), the
//! growth exponent of the total, and 1 thread vs 2 on the largest size. Peak memory is a
//! process-wide number: measure it on the CLI (`/usr/bin/time -v kincal calibrate`).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use kincal::calibrate;
use kincal::identify;
use kincal::solver::lm;
use std::hint::black_box;
use std::path::{Path, PathBuf};

/// `rows` rows in 3 series, or in series of 21 poses when `short`; returns the config.
fn data_set(dir: &Path, base: &[(String, String)], rows: usize, short: bool) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sub = dir.join(format!("{rows}-{}", if short { "short" } else { "long" }));
    std::fs::create_dir_all(&sub).unwrap();
    let header = "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint";
    let mut csv = String::from(header);
    csv.push('\n');
    let per = rows / 3;
    let mut count = std::collections::HashMap::new();
    for (label, rest) in base {
        let c = count.entry(label.clone()).or_insert(0usize);
        if *c >= per {
            continue;
        }
        let name = if short {
            format!("{label}_{}", *c / 21)
        } else {
            label.clone()
        };
        *c += 1;
        csv.push_str(&format!("{name},{rest}\n"));
    }
    std::fs::write(sub.join("probe.csv"), csv).unwrap();
    let cfg = sub.join("config.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {}}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
            root.join("robots/ur10e.dh.yaml").display()
        ),
    )
    .unwrap();
    cfg
}

fn base_rows() -> Vec<(String, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let spec: kincal::simulate::Spec = serde_yaml::from_str(
        "robot: {dh: ../../robots/ur10e.dh.yaml}\nmodel: dh\nunits: {length: mm, angle: deg}\ntruth: {dh: ur10e-paper-identified.dh.yaml}\ntool: [2, -3, 150]\npoints: 3\nposes_per_point: 33334\norientation_spread: 60\npointing_noise: 0.08\nseed: 2023\n",
    )
    .unwrap();
    let exp = kincal::simulate::generate(&spec, &root.join("configs/sim")).unwrap();
    kincal::simulate::data_csv(&exp)
        .lines()
        .skip(1)
        .filter_map(|l| {
            l.split_once(',')
                .map(|(a, b)| (a.to_string(), b.to_string()))
        })
        .collect()
}

/// Identifiability and the LM solve alone (the phases issue 12 names), 1k .. 300k rows in
/// 3 series (above 100k the simulated rows are repeated: same cost per row). After the
/// criterion groups a table of one timed run per size is printed with the time per row
/// relative to the same run's 1k baseline (1.0 = linear growth).
fn phases(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut base = base_rows();
    let sizes = [1_000usize, 10_000, 100_000, 300_000];
    let n0 = base.len();
    for k in 0..2 * n0 {
        let row = base[k % n0].clone();
        base.push(row);
    }
    let mut table = Vec::new();
    for &rows in &sizes {
        let cfg = data_set(dir.path(), &base, rows, false);
        let run = calibrate::prepare(&cfg, None).unwrap();
        let problem = &run.problem;
        let x0 = problem.params.values();
        let free = run.ident.free.clone();
        let fp = calibrate::FreeProblem {
            problem,
            free: &free,
            base: x0.clone(),
        };
        let z0: Vec<f64> = free.iter().map(|&i| x0[i]).collect();
        let mut g = c.benchmark_group("phases_3_series");
        g.sample_size(10);
        g.throughput(Throughput::Elements(rows as u64));
        g.bench_function(BenchmarkId::new("identify", rows), |b| {
            b.iter(|| black_box(identify::analyse(problem, &identify::Options::default())))
        });
        g.bench_function(BenchmarkId::new("lm", rows), |b| {
            b.iter(|| black_box(lm::solve(&fp, &z0, &run.lm, |_| {}).final_cost))
        });
        g.finish();
        let t = std::time::Instant::now();
        let id = identify::analyse(problem, &identify::Options::default()).unwrap();
        let t_id = t.elapsed().as_secs_f64();
        assert_eq!(id.free, free);
        let t = std::time::Instant::now();
        let sol = lm::solve(&fp, &z0, &run.lm, |_| {});
        let t_lm = t.elapsed().as_secs_f64();
        table.push((rows, t_id, t_lm, sol.iterations, sol.status.as_str()));
    }
    let (r0, i0, l0) = (table[0].0 as f64, table[0].1, table[0].2);
    println!("\nrows      identify_s  per-row-ratio  lm_s      per-row-ratio  iterations  status");
    for (rows, ti, tl, it, st) in &table {
        let k = r0 / *rows as f64;
        println!(
            "{rows:<9} {ti:<11.4} {:<14.2} {tl:<9.4} {:<14.2} {it:<11} {st}",
            ti * k / i0,
            tl * k / l0
        );
    }
}

fn scale(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let base = base_rows();
    for (short, sizes) in [
        (false, &[1_000, 10_000, 30_000, 100_000][..]),
        (true, &[1_000, 10_000, 100_000][..]),
    ] {
        let mut g = c.benchmark_group(if short {
            "calibrate_rows_series_of_21"
        } else {
            "calibrate_rows_3_series"
        });
        g.sample_size(10);
        for &rows in sizes {
            let cfg = data_set(dir.path(), &base, rows, short);
            g.throughput(Throughput::Elements(rows as u64));
            g.bench_with_input(BenchmarkId::from_parameter(rows), &cfg, |b, cfg| {
                b.iter(|| {
                    let run = calibrate::prepare(cfg, None).unwrap();
                    let out = calibrate::solve(&run, |_| {}).unwrap();
                    let r = kincal::report::render(&run, &out, "bench").unwrap();
                    black_box(r.files.len())
                })
            });
        }
        g.finish();
    }
}

/// A cut of the simulated rows `(label, rest)`: the first `per` poses of the first `series`
/// series, written with a config into `dir`.
fn cut(dir: &Path, base: &[(String, String)], series: usize, per: usize) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sub = dir.join(format!("{series}x{per}"));
    std::fs::create_dir_all(&sub).unwrap();
    let mut csv = String::from(
        "series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\n",
    );
    let mut count: std::collections::HashMap<&str, usize> = Default::default();
    for (label, rest) in base {
        let n = count.len();
        let c = count.entry(label.as_str()).or_insert(0);
        if *c >= per || (*c == 0 && n >= series) {
            continue;
        }
        *c += 1;
        csv.push_str(&format!("{label},{rest}\n"));
    }
    std::fs::write(sub.join("probe.csv"), csv).unwrap();
    let cfg = sub.join("config.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {}}}\nmodel: dh\ntool: {{init: pivot}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: probe.csv}}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n",
            root.join("robots/ur10e.dh.yaml").display()
        ),
    )
    .unwrap();
    cfg
}

/// Seconds of each phase of one calibration of `cfg`: (prepare = load + identify,
/// identify alone, solve, render, write, total without the extra identify).
fn timed(cfg: &Path, out: &Path) -> [f64; 6] {
    let t = std::time::Instant::now();
    let run = calibrate::prepare(cfg, Some(out)).unwrap();
    let t_prep = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    black_box(identify::analyse(&run.problem, &identify::Options::default()).unwrap());
    let t_id = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let outcome = calibrate::solve(&run, |_| {}).unwrap();
    let t_solve = t.elapsed().as_secs_f64();
    assert!(outcome.solution.status.is_converged());
    let t = std::time::Instant::now();
    let r = kincal::report::render(&run, &outcome, "bench").unwrap();
    let t_render = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    for (name, bytes) in &r.files {
        std::fs::create_dir_all(out).unwrap();
        std::fs::write(out.join(name), bytes).unwrap();
    }
    let t_write = t.elapsed().as_secs_f64();
    [
        t_prep,
        t_id,
        t_solve,
        t_render,
        t_write,
        t_prep + t_solve + t_render + t_write,
    ]
}

fn table() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let max: usize = std::env::var("KINCAL_SCALE_MAX")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let series_max = max.div_ceil(1000).max(10);
    let spec: kincal::simulate::Spec = serde_yaml::from_str(&format!(
        "robot: {{dh: ../../robots/ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntruth: {{dh: ur10e-paper-identified.dh.yaml}}\ntool: [2, -3, 150]\npoints: {series_max}\nposes_per_point: 1000\norientation_spread: 60\npointing_noise: 0.08\nseed: 2023\n"
    ))
    .unwrap();
    let t = std::time::Instant::now();
    let exp = kincal::simulate::generate(&spec, &root.join("configs/sim")).unwrap();
    let base: Vec<(String, String)> = kincal::simulate::data_csv(&exp)
        .lines()
        .skip(1)
        .filter_map(|l| {
            l.split_once(',')
                .map(|(a, b)| (a.to_string(), b.to_string()))
        })
        .collect();
    println!(
        "simulated {} poses in {:.2} s ({} threads)",
        base.len(),
        t.elapsed().as_secs_f64(),
        rayon::current_num_threads()
    );
    let dir = tempfile::tempdir().unwrap();
    let sizes: Vec<(usize, usize)> = [(10, 100), (10, 1000), (100, 1000), (1000, 1000)]
        .into_iter()
        .filter(|(s, p)| s * p <= max.max(1000))
        .collect();
    println!(
        "\nposes     series  prepare_s  identify_s  solve_s   render_s  write_s   total_s   us/pose"
    );
    let mut rows = Vec::new();
    for &(series, per) in &sizes {
        let cfg = cut(dir.path(), &base, series, per);
        let t = timed(&cfg, &dir.path().join(format!("out-{series}x{per}")));
        let n = series * per;
        println!(
            "{n:<9} {series:<7} {:<10.3} {:<11.3} {:<9.3} {:<9.3} {:<9.3} {:<9.3} {:.2}",
            t[0],
            t[1],
            t[2],
            t[3],
            t[4],
            t[5],
            t[5] / n as f64 * 1e6
        );
        rows.push((n as f64, t[5]));
    }
    if rows.len() >= 2 {
        // least-squares slope of log(time) on log(poses) over the sizes from 10k on
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|(n, _)| *n >= 10_000.0)
            .map(|(n, t)| (n.ln(), t.ln()))
            .collect();
        let pts = if pts.len() >= 2 {
            pts
        } else {
            rows.iter().map(|(n, t)| (n.ln(), t.ln())).collect()
        };
        let k = pts.len() as f64;
        let (mx, my) = (
            pts.iter().map(|p| p.0).sum::<f64>() / k,
            pts.iter().map(|p| p.1).sum::<f64>() / k,
        );
        let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
            / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
        println!("growth exponent (time ~ poses^k, 10k and up): k = {slope:.3}");
    }
    if let Some(&(series, per)) = sizes.last() {
        let cfg = cut(dir.path(), &base, series, per);
        let mut times = Vec::new();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let out = dir.path().join(format!("threads-{threads}"));
            let t = pool.install(|| timed(&cfg, &out));
            times.push(t[5]);
        }
        println!(
            "{} poses: 1 thread {:.3} s, 2 threads {:.3} s, speed-up {:.2}x",
            series * per,
            times[0],
            times[1],
            times[0] / times[1]
        );
    }
}

criterion_group!(benches, scale, phases);

fn main() {
    if std::env::args().any(|a| a == "table") {
        table();
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
