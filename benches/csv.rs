//! The CSV loader per row (issue 12: "CSV parsed at < 1 us per row"): `load_csv` of a probe
//! file with the columns `kincal simulate` writes (`series` + the six UR10e joints, values as
//! `f64` round-trip text, series of 1000 rows), 100k and 1M rows, written once into a temporary
//! directory. Each size is timed sequentially (`Parallel::Never`, the same-run baseline) and
//! chunked in parallel (`Parallel::Auto`, on every rayon thread: `RAYON_NUM_THREADS`).
//!
//! After the criterion groups (`cargo bench --bench csv`) a table of the median of 5 timed loads
//! per setting is printed: wall and CPU time per row, sequential / parallel (wall), and the
//! parallel load on a 1-thread vs a 2-thread pool (`KINCAL_CSV_MAX` lowers the largest size,
//! e.g. `KINCAL_CSV_MAX=100000`; `cargo bench --bench csv -- table` prints the table alone).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use kincal::data::csv::{CsvOptions, JointData, Parallel, load_csv_with};
use kincal::model::ur_kinematics::UR_JOINTS as JOINTS;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn sizes() -> Vec<usize> {
    let max = std::env::var("KINCAL_CSV_MAX")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    [100_000, 1_000_000]
        .into_iter()
        .filter(|&n| n <= max)
        .collect()
}

/// A probe file of `rows` rows like `kincal simulate` writes (deterministic pseudo-random
/// angles within +-pi, printed as Rust prints an `f64`).
fn write_file(dir: &Path, rows: usize) -> PathBuf {
    use std::io::Write;
    let path = dir.join(format!("probe{rows}.csv"));
    let mut w = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    writeln!(w, "series,{}", JOINTS.join(",")).unwrap();
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    for r in 0..rows {
        write!(w, "p{}", r / 1000).unwrap();
        for _ in JOINTS {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let v = ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * std::f64::consts::PI;
            write!(w, ",{v}").unwrap();
        }
        writeln!(w).unwrap();
    }
    w.flush().unwrap();
    path
}

fn load(path: &Path, parallel: Parallel) -> JointData {
    let names: Vec<String> = JOINTS.iter().map(|s| s.to_string()).collect();
    load_csv_with(path, &names, &[], &CsvOptions::default(), parallel).unwrap()
}

fn files() -> (tempfile::TempDir, Vec<(usize, PathBuf)>) {
    let dir = tempfile::tempdir().unwrap();
    let files = sizes()
        .into_iter()
        .map(|n| (n, write_file(dir.path(), n)))
        .collect();
    (dir, files)
}

fn csv_load(c: &mut Criterion) {
    let (_dir, files) = files();
    let mut g = c.benchmark_group("csv_load");
    g.sample_size(10);
    for (rows, path) in &files {
        // both settings read the same rows: checked once, not timed
        assert!(load(path, Parallel::Never) == load(path, Parallel::Auto));
        g.throughput(Throughput::Elements(*rows as u64));
        for (name, parallel) in [
            ("sequential", Parallel::Never),
            ("parallel", Parallel::Auto),
        ] {
            g.bench_with_input(BenchmarkId::new(name, rows), path, |b, p| {
                b.iter(|| black_box(load(p, parallel)))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, csv_load);

/// CPU time of the whole process so far (every thread, from `/proc/self/task/*/schedstat`, in
/// ns; 0 where that is not available): on a loaded machine the CPU time per row is the stable
/// number, the wall time depends on what else runs.
fn cpu_secs() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    let ns: u64 = tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum();
    ns as f64 * 1e-9
}

/// Median wall and median CPU seconds of 5 runs.
fn median_secs(mut f: impl FnMut()) -> (f64, f64) {
    let (mut wall, mut cpu): (Vec<f64>, Vec<f64>) = (0..5)
        .map(|_| {
            let (s, c) = (Instant::now(), cpu_secs());
            f();
            (s.elapsed().as_secs_f64(), cpu_secs() - c)
        })
        .unzip();
    wall.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    (wall[2], cpu[2])
}

fn table() {
    let (_dir, files) = files();
    println!(
        "\nCSV load, median of 5, us per row (wall; CPU of all threads); rayon threads: {}",
        rayon::current_num_threads()
    );
    println!(
        "{:>9} | {:>16} | {:>16} | {:>5} | {:>16} | {:>16} | {:>5}",
        "rows", "sequential", "parallel", "ratio", "pool of 1", "pool of 2", "ratio"
    );
    let pool = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let (p1, p2) = (pool(1), pool(2));
    for (rows, path) in &files {
        let us = |(w, c): (f64, f64)| {
            let n = *rows as f64;
            format!("{:>7.3}; {:>6.3}", w * 1e6 / n, c * 1e6 / n)
        };
        let seq = median_secs(|| drop(black_box(load(path, Parallel::Never))));
        let par = median_secs(|| drop(black_box(load(path, Parallel::Auto))));
        let one = median_secs(|| p1.install(|| drop(black_box(load(path, Parallel::Auto)))));
        let two = median_secs(|| p2.install(|| drop(black_box(load(path, Parallel::Auto)))));
        println!(
            "{rows:>9} | {} | {} | {:>5.2} | {} | {} | {:>5.2}",
            us(seq),
            us(par),
            seq.0 / par.0,
            us(one),
            us(two),
            one.0 / two.0
        );
    }
}

fn main() {
    if std::env::args().any(|a| a == "table") {
        table();
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
    // the table only on a real bench run (`cargo test --benches` runs the benches once in test mode)
    if std::env::args().any(|a| a == "--bench") {
        table();
    }
}
