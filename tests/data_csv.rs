//! Joint data import from CSV: the project's fixtures and, when present, the MUKCa files.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use kincal::data::csv::{CsvOptions, DataError, concat, load_csv, load_series_files};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn names(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn deg() -> CsvOptions {
    CsvOptions {
        angle_unit: PI / 180.0,
        ..Default::default()
    }
}

#[test]
fn header_csv_in_degrees_with_series_comments_and_extra_column() {
    let j = names(&["j1", "j2", "j3"]);
    let d = load_csv(&fixture("joints_deg.csv"), &j, &[], &deg()).unwrap();
    assert_eq!(d.table.rows, 3);
    assert_eq!(d.q.len(), 3);
    let r = PI / 180.0;
    assert_eq!(d.q[1], vec![-45.5 * r, 80.0 * r, 20.0 * r]);
    assert_eq!(d.table.series, vec!["A", "A", "B"]);
    let lines: Vec<String> = d
        .table
        .origin
        .iter()
        .map(|o| o.line.unwrap().to_string())
        .collect();
    assert_eq!(lines, vec!["4", "5", "7"]);
    assert!(
        d.table
            .origin
            .get(0)
            .unwrap()
            .to_string()
            .contains("joints_deg.csv")
    );
    assert_eq!(d.table.groups().len(), 2);
    assert_eq!(d.warnings.len(), 1);
    assert!(d.warnings[0].contains("`operator`"), "{:?}", d.warnings);
}

#[test]
fn header_csv_xyz_in_mm_and_payload() {
    let j = names(&["j1", "j2", "j3"]);
    let opts = CsvOptions {
        length_unit: 1e-3,
        ..Default::default()
    };
    let d = load_csv(&fixture("tracker_mm.csv"), &j, &[], &opts).unwrap();
    assert_eq!(d.table.rows, 2);
    assert!(d.table.series.is_empty());
    assert_eq!(d.table.columns["x"], vec![1.0, 1.01]);
    assert_eq!(d.table.columns["y"], vec![-0.02, -0.021]);
    assert_eq!(d.table.columns["z"], vec![0.0055, 0.005]);
    assert_eq!(d.table.columns["payload"], vec![2.5, 2.5]);
    assert!(d.warnings.is_empty());
}

#[test]
fn joint_out_of_limits_reports_file_line_joint_in_file_units() {
    let j = names(&["j1", "j2", "j3"]);
    let lim = vec![
        (None, None),
        (Some(-PI / 2.0), Some(PI / 2.0)),
        (None, None),
    ];
    let e = load_csv(&fixture("out_of_limits_deg.csv"), &j, &lim, &deg()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DataError::OutOfLimits { line: 3, .. }), "{msg}");
    assert!(
        msg.contains("out_of_limits_deg.csv:3")
            && msg.contains("`j2` = 200 deg")
            && msg.contains("upper limit 90 deg"),
        "{msg}"
    );
    let skip = CsvOptions {
        skip_invalid: true,
        ..deg()
    };
    let d = load_csv(&fixture("out_of_limits_deg.csv"), &j, &lim, &skip).unwrap();
    assert_eq!(d.table.rows, 1);
    assert_eq!(d.warnings.len(), 1);
    assert!(
        d.warnings[0].contains("out_of_limits_deg.csv:3"),
        "{:?}",
        d.warnings
    );
}

#[test]
fn missing_joint_column_lists_header() {
    let j = names(&["j1", "j2", "j4"]);
    let msg = load_csv(&fixture("joints_deg.csv"), &j, &[], &deg())
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("joints_deg.csv:2")
            && msg.contains("`j4`")
            && msg.contains("`series`, `j3`, `j1`, `j2`, `operator`"),
        "{msg}"
    );
}

#[test]
fn missing_file_is_named() {
    let p = fixture("no_such_file.csv");
    let msg = load_csv(&p, &names(&["j1"]), &[], &CsvOptions::default())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("no_such_file.csv"), "{msg}");
}

#[test]
fn headerless_series_files_errors_and_skipping() {
    let j = names(&["j1", "j2", "j3"]);
    let files = vec![
        ("a".to_string(), fixture("hole_a.csv")),
        ("b".to_string(), fixture("hole_b_bad.csv")),
    ];
    let e = load_series_files(&files, &j, &[], &CsvOptions::default()).unwrap_err();
    assert!(matches!(e, DataError::NonFinite { line: 3, .. }), "{e}");
    assert!(
        e.to_string().contains("hole_b_bad.csv:3: column 3 (`j3`)"),
        "{e}"
    );
    let skip = CsvOptions {
        skip_invalid: true,
        ..Default::default()
    };
    let d = load_series_files(&files, &j, &[], &skip).unwrap();
    assert_eq!(d.table.rows, 5);
    assert_eq!(d.table.series, vec!["a", "a", "a", "b", "b"]);
    assert!(
        d.table
            .origin
            .get(2)
            .unwrap()
            .to_string()
            .ends_with("hole_a.csv:4")
    );
    assert!(
        d.table
            .origin
            .get(4)
            .unwrap()
            .to_string()
            .ends_with("hole_b_bad.csv:5")
    );
    assert_eq!(d.warnings.len(), 2, "{:?}", d.warnings);
    assert!(
        d.warnings[0].contains("hole_b_bad.csv:3")
            && d.warnings[1].contains("hole_b_bad.csv:4: expected 3 columns, got 2")
    );
    // concat of separate loads equals one load
    let a = load_series_files(&files[..1], &j, &[], &skip).unwrap();
    let b = load_series_files(&files[1..], &j, &[], &skip).unwrap();
    assert_eq!(concat(vec![a, b]), d);
}

fn mukca(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mukca")
        .join(rel);
    if p.is_file() {
        Some(p)
    } else {
        println!(
            "SKIP: MUKCa reference data not found at {} (only in the shared workspace)",
            p.display()
        );
        None
    }
}

type Limits = Vec<(Option<f64>, Option<f64>)>;

fn panda() -> (Vec<String>, Limits) {
    let names = (1..=7).map(|i| format!("panda_joint{i}")).collect();
    // Limits of panda.urdf.
    let lim = [
        (-2.8973, 2.8973),
        (-1.7628, 1.7628),
        (-2.8973, 2.8973),
        (-3.0718, -0.0698),
        (-2.8973, 2.8973),
        (-0.0175, 3.7525),
        (-2.8973, 2.8973),
    ];
    (
        names,
        lim.iter().map(|&(l, u)| (Some(l), Some(u))).collect(),
    )
}

fn line_count(p: &Path) -> usize {
    std::fs::read(p)
        .unwrap()
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_panda_1_front_hole_0_loads_7_joints_per_row() {
    let Some(p) = mukca("panda_1/front/hole_0.csv") else {
        return;
    };
    let (names, lim) = panda();
    let files = vec![("hole_0".to_string(), p.clone())];
    let d = load_series_files(&files, &names, &lim, &CsvOptions::default()).unwrap();
    assert_eq!(d.table.rows, line_count(&p));
    assert_eq!(d.q.len(), line_count(&p));
    assert!(
        d.q.iter()
            .all(|q| q.len() == 7 && q.iter().all(|v| v.is_finite()))
    );
    assert!(d.table.series.iter().all(|s| s == "hole_0"));
    assert!(
        d.table
            .origin
            .get(0)
            .unwrap()
            .to_string()
            .ends_with("hole_0.csv:1")
    );
    assert!(d.warnings.is_empty(), "{:?}", d.warnings);
    // first value of the file, as written
    assert_eq!(
        d.q[0][0],
        "1.785763899444913205e+00".parse::<f64>().unwrap()
    );
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_panda_1_front_both_holes_are_two_series() {
    let (Some(h0), Some(h1)) = (
        mukca("panda_1/front/hole_0.csv"),
        mukca("panda_1/front/hole_1.csv"),
    ) else {
        return;
    };
    let (names, lim) = panda();
    let files = vec![
        ("hole_0".to_string(), h0.clone()),
        ("hole_1".to_string(), h1.clone()),
    ];
    let d = load_series_files(&files, &names, &lim, &CsvOptions::default()).unwrap();
    let groups = d.table.groups();
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0].1.len(), line_count(&h0));
    assert_eq!(groups[1].1.len(), line_count(&h1));
    // the wrong joint count is an error naming file and line
    let e = load_series_files(&files, &names[..6], &lim[..6], &CsvOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("hole_0.csv:1: expected 6 columns, got 7"), "{e}");
}
