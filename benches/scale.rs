//! `calibrate` (prepare + solve + rendering of every output) against the row count, to show
//! linear growth: 1k .. 100k rows of the UR10e, (a) in 3 series (long series: pair statistics
//! sampled) and (b) in series of 21 poses (up to 4,762 series). The data are simulated once
//! (3 points x 33,334 poses, IK on the seed paper's true table) and cut to size. Compare the
//! time per row across sizes: a quadratic step shows as a growing time per row. The group
//! `phases_3_series` times identifiability and the LM solve alone up to 300k rows.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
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

criterion_group!(benches, scale, phases);
criterion_main!(benches);
