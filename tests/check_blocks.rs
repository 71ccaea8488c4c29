//! The data check of a large probe-point measurement runs block by block
//! (`Measurement::check_block`, `Problem::check_by_blocks`: the poses of a few series at a time,
//! never of every row) and says what the check of every pose says: the first series whose
//! poses all have the same tool orientation, for any thread count; a good data set passes.

use kincal::calibrate;
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `series` series of `per` random joint vectors each (UR10e joints); the series in `frozen`
/// repeat their first row (one tool orientation). Returns the config path.
fn data_set(dir: &Path, series: usize, per: usize, frozen: &[usize]) -> PathBuf {
    let model = kincal::kinematics::KinematicModel::from_dh(
        &kincal::model::DhModel::load(&root().join("robots/ur10e.dh.yaml")).unwrap(),
    );
    let mut rng = kincal::simulate::Rng::new(7);
    let mut csv = format!("series,{}\n", model.joint_names.join(","));
    for s in 0..series {
        let first: Vec<f64> = (0..6).map(|_| rng.range(-2.0, 2.0)).collect();
        for i in 0..per {
            let q: Vec<f64> = if i == 0 || frozen.contains(&s) {
                first.clone()
            } else {
                (0..6).map(|_| rng.range(-2.0, 2.0)).collect()
            };
            let row: Vec<String> = q.iter().map(|v| format!("{v:.17e}")).collect();
            csv.push_str(&format!("s{s},{}\n", row.join(",")));
        }
    }
    let tag: Vec<String> = frozen.iter().map(|f| f.to_string()).collect();
    let tag = format!("{series}-{per}-{}", tag.join("_"));
    let name = format!("probe-{tag}.csv");
    std::fs::write(dir.join(&name), csv).unwrap();
    let cfg = dir.join(format!("run-{tag}.yaml"));
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {}}}\nmodel: dh\ntool: {{xyz: [0, 0, 0.15], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, type: probe-point, file: {name}}}\nsolver: {{method: lm, max_iterations: 5}}\noutput: {{dir: out}}\n",
            root().join("robots/ur10e.dh.yaml").display()
        ),
    )
    .unwrap();
    cfg
}

fn prepare_error(cfg: &Path, threads: usize) -> Option<String> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| calibrate::prepare(cfg, None).err().map(|e| e.to_string()))
}

#[test]
fn a_frozen_series_is_found_block_by_block_as_on_every_pose() {
    let dir = tempfile::tempdir().unwrap();
    // 60 x 50 = 3000 rows: above the block threshold (checked block by block); series 37 and
    // 52 frozen: the error names 37, the first in order, whatever the thread count
    let large = data_set(dir.path(), 60, 50, &[37, 52]);
    let rows = 60 * 50;
    assert!(rows > kincal::problem::PARALLEL_ROWS);
    for threads in [1, 2, 3] {
        let e = prepare_error(&large, threads).expect("a frozen series is refused");
        assert!(
            e.contains("series `s37`: all 50 poses have the same tool orientation"),
            "{threads} threads: {e}"
        );
    }
    // the same series in a data set below the threshold (the check of every pose): the same
    // message
    let small = data_set(dir.path(), 38, 50, &[37, 52]);
    let e = prepare_error(&small, 2).expect("a frozen series is refused");
    assert!(
        e.contains("series `s37`: all 50 poses have the same tool orientation"),
        "{e}"
    );
    // the frozen series in the first block (checked before the parallel rest)
    let first = data_set(dir.path(), 60, 50, &[0]);
    let e = prepare_error(&first, 2).expect("a frozen series is refused");
    assert!(e.contains("series `s0`: all 50 poses"), "{e}");
    // nothing frozen: the check passes
    let good = data_set(dir.path(), 60, 50, &[]);
    assert_eq!(prepare_error(&good, 2), None);
}
