//! The library hooks of the Python package: a run config parsed from text
//! ([`kincal::config::Config::parse`]) and data tables in memory ([`kincal::config::Tables`],
//! read by [`kincal::data::csv::load_csv_bytes`]) give the run a file gives, bit for bit.

use kincal::config::Config;
use kincal::data::csv::{CsvOptions, load_csv, load_csv_bytes};
use std::path::Path;
use std::sync::Arc;

fn ur10e_joints() -> Vec<String> {
    [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ]
    .map(String::from)
    .to_vec()
}

#[test]
fn csv_text_in_memory_reads_as_the_file() {
    let path = Path::new("configs/data/ur10e-probe.csv");
    let names = ur10e_joints();
    let opts = CsvOptions::default();
    let file = load_csv(path, &names, &[], &opts).unwrap();
    let bytes = std::fs::read(path).unwrap();
    let mem = load_csv_bytes("points (array)", bytes, &names, &[], &opts).unwrap();
    assert_eq!(mem.q, file.q);
    assert_eq!(mem.table.series, file.table.series);
    assert_eq!(mem.table.columns, file.table.columns);
    assert_eq!(mem.table.rows, 63);
    assert_eq!(
        mem.table.origin.get(0).unwrap().to_string(),
        "points (array):2"
    );
    // the messages of the file's reader, the name in place of the file
    let bad = b"series,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\np0,1,2,3,4,5,NaN\n";
    let e = load_csv_bytes("t", bad.to_vec(), &names, &[], &opts).unwrap_err();
    assert!(e.to_string().starts_with("t:2:"), "{e}");
    assert!(e.to_string().contains("wrist_3_joint"), "{e}");
}

#[test]
fn a_config_text_with_a_table_gives_the_files_run() {
    let from_file = kincal::Run::from_config("configs/ur10e-fixed-point.yaml").unwrap();
    let text = std::fs::read_to_string("configs/ur10e-fixed-point.yaml")
        .unwrap()
        .replace("file: data/ur10e-probe.csv", "file: points-table");
    let mut cfg = Config::parse(&text, Path::new("<dict>"), Path::new("configs")).unwrap();
    assert!(kincal::calibrate::prepare_config(cfg.clone(), None).is_err());
    let bytes = std::fs::read("configs/data/ur10e-probe.csv").unwrap();
    cfg.tables.0.insert("points-table".into(), Arc::new(bytes));
    let run = kincal::calibrate::prepare_config(cfg, None).unwrap();
    assert_eq!(run.problem.instances[0].q, from_file.problem.instances[0].q);
    assert_eq!(run.out_dir, from_file.out_dir);
    let a = kincal::calibrate::solve(&run, |_| {}).unwrap();
    let b = kincal::calibrate::solve(&from_file, |_| {}).unwrap();
    assert_eq!(a.x, b.x);
    assert_eq!(a.solution.final_cost, b.solution.final_cost);
    // a config error names the label and the key
    let e = Config::parse(
        "robot: {dh: x}\nmeasurements: []\nnmae: 1\n",
        Path::new("<dict>"),
        Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(e.starts_with("<dict>: ") && e.contains("nmae"), "{e}");
}
