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

/// A file of the MUKCa reference data. The tests using it are ignored without it (build.rs);
/// run anyway (`--include-ignored`), a missing file fails them: a skip is never a pass.
fn mukca(rel: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mukca")
        .join(rel);
    assert!(
        p.is_file(),
        "MUKCa reference data not found at {} (only in the shared workspace): this test cannot run",
        p.display()
    );
    p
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
    let p = mukca("panda_1/front/hole_0.csv");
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
    let (h0, h1) = (
        mukca("panda_1/front/hole_0.csv"),
        mukca("panda_1/front/hole_1.csv"),
    );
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

// ---- the chunked parallel parse (issue 12) equals the sequential one ----

use kincal::data::csv::{JointData, Parallel, load_csv_with, load_series_files_with};

/// A small deterministic generator (xorshift64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn angle(&mut self) -> f64 {
        ((self.next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * 3.0
    }
}

/// The rows a generated file holds: (line, series, joints, x y z, payload), the truth.
type Truth = Vec<(u32, String, Vec<f64>, [f64; 3], f64)>;

/// A header CSV of `rows` data rows with every kind of line between them: comments (also
/// indented), blank and whitespace-only lines, CRLF and LF line ends, padded fields, an ignored
/// column, and no line end after the last row when `open_end`.
fn generated(rows: usize, seed: u64, open_end: bool) -> (String, Truth) {
    generated_with(rows, seed, open_end, false)
}

/// [`generated`], and with `quotes` the rows of its middle third have quoted fields (a label
/// holding a comma, a line end, a doubled quote; quoted numbers) and comments with quotes, which
/// only the `csv` reader parses: the windows around them fall back to it, those before and
/// after it do not.
fn generated_with(rows: usize, seed: u64, open_end: bool, quotes: bool) -> (String, Truth) {
    let mut rng = Rng(seed);
    let mut text = String::from("# generated\nj2, series ,j1,x,y,z,payload,note\r\n");
    let mut line = 2u32;
    let mut truth = Vec::new();
    for r in 0..rows {
        let quoted = quotes && (rows / 3..2 * rows / 3).contains(&r);
        // something that is not a row, sometimes
        for _ in 0..rng.below(3) {
            line += 1;
            let junk = [
                "# comment, with, commas\n",
                "\n",
                "\r\n",
                "   \t \n",
                "  # indented comment\r\n",
                ",,,\n",
                "# a 5\" gauge, \"quoted\n",
                "#\"\n",
            ];
            let n = if quoted { junk.len() } else { 6 };
            text.push_str(junk[rng.below(n as u64) as usize]);
        }
        line += 1;
        let q = vec![rng.angle(), rng.angle()];
        let p = [rng.angle(), rng.angle(), rng.angle()];
        let m = rng.below(5) as f64 * 0.5;
        let mut series = format!("s{}", r / 7);
        let pad = if rng.below(4) == 0 { "  " } else { "" };
        let (field, j1) = if quoted {
            match rng.below(5) {
                0 => (format!("\"{series}\""), format!("\"{}\"", q[0])),
                1 => {
                    let f = format!("\"{series},\n{series}\"");
                    series = format!("{series},\n{series}");
                    (f, q[0].to_string())
                }
                2 => {
                    let f = format!("\"{series}\"\"x\"");
                    series = format!("{series}\"x");
                    (f, q[0].to_string())
                }
                _ => (series.clone(), q[0].to_string()),
            }
        } else {
            (series.clone(), q[0].to_string())
        };
        text.push_str(&format!(
            "{}{pad},{field},{j1}{pad},{},{},{},{m},note {r}",
            q[1], p[0], p[1], p[2]
        ));
        let last = r + 1 == rows;
        if !(last && open_end) {
            text.push_str(if rng.below(2) == 0 { "\n" } else { "\r\n" });
        }
        truth.push((line, series.clone(), q, p, m));
        // the line ends inside the record
        line += series.matches('\n').count() as u32;
    }
    (text, truth)
}

fn write(text: &[u8]) -> tempfile::NamedTempFile {
    use std::io::Write;
    let mut f = tempfile::NamedTempFile::new().unwrap();
    f.write_all(text).unwrap();
    f.flush().unwrap();
    f
}

/// Equal, with the joint values and columns compared bit for bit.
fn assert_same(a: &JointData, b: &JointData, what: &str) {
    assert_eq!(a, b, "{what}");
    let bits = |d: &JointData| -> Vec<u64> {
        let mut v: Vec<u64> = d.q.as_flat().iter().map(|x| x.to_bits()).collect();
        for c in d.table.columns.values() {
            v.extend(c.iter().map(|x| x.to_bits()));
        }
        v
    };
    assert_eq!(bits(a), bits(b), "{what}: bits");
    assert_eq!(
        a.table.origin.to_strings(),
        b.table.origin.to_strings(),
        "{what}"
    );
}

/// Whole-file windows (the files are small) with chunks of every size, and tiny windows with
/// and without chunks: every kind of line lands on a window and a chunk boundary.
const SETTINGS: [Parallel; 14] = [
    Parallel::Auto,
    Parallel::ChunkBytes(1),
    Parallel::ChunkBytes(2),
    Parallel::ChunkBytes(37),
    Parallel::ChunkBytes(500),
    Parallel::ChunkBytes(1 << 20),
    Parallel::Split {
        window: 1,
        chunk: 0,
    },
    Parallel::Split {
        window: 2,
        chunk: 1,
    },
    Parallel::Split {
        window: 3,
        chunk: 0,
    },
    Parallel::Split {
        window: 7,
        chunk: 3,
    },
    Parallel::Split {
        window: 64,
        chunk: 0,
    },
    Parallel::Split {
        window: 64,
        chunk: 17,
    },
    Parallel::Split {
        window: 333,
        chunk: 50,
    },
    Parallel::Split {
        window: 4096,
        chunk: 1000,
    },
];

#[test]
fn chunked_parse_equals_sequential_and_the_truth() {
    let j = names(&["j1", "j2"]);
    for (seed, open_end, quotes) in [
        (1, false, false),
        (2, true, false),
        (3, false, false),
        (4, false, true),
        (5, true, true),
    ] {
        let (text, truth) = generated_with(300, seed, open_end, quotes);
        assert_eq!(text.contains('"'), quotes);
        let f = write(text.as_bytes());
        let seq =
            load_csv_with(f.path(), &j, &[], &CsvOptions::default(), Parallel::Never).unwrap();
        // the sequential parse against the generator's truth: lines, labels, exact values
        assert_eq!(seq.table.rows, truth.len());
        for (i, (line, series, q, p, m)) in truth.iter().enumerate() {
            assert_eq!(
                seq.table.origin.get(i).unwrap().line,
                Some(*line),
                "row {i}"
            );
            assert_eq!(seq.table.series.get(i), Some(series.as_str()));
            assert_eq!(seq.q[i], *q);
            for (k, c) in ["x", "y", "z"].iter().enumerate() {
                assert_eq!(seq.table.columns[*c][i].to_bits(), p[k].to_bits());
            }
            assert_eq!(seq.table.columns["payload"][i], *m);
        }
        assert_eq!(seq.warnings.len(), 1, "{:?}", seq.warnings);
        for p in SETTINGS {
            let par = load_csv_with(f.path(), &j, &[], &CsvOptions::default(), p).unwrap();
            assert_same(&par, &seq, &format!("seed {seed}, {p:?}"));
        }
        // a byte order mark changes nothing but the bytes
        let mut bom = b"\xEF\xBB\xBF".to_vec();
        bom.extend_from_slice(text.as_bytes());
        let g = write(&bom);
        for p in SETTINGS.into_iter().chain([Parallel::Never]) {
            let d = load_csv_with(g.path(), &j, &[], &CsvOptions::default(), p).unwrap();
            assert_eq!(d.q, seq.q);
            assert_eq!(d.table.series, seq.table.series);
            let lines: Vec<Option<u32>> = d.table.origin.iter().map(|o| o.line).collect();
            let want: Vec<Option<u32>> = seq.table.origin.iter().map(|o| o.line).collect();
            assert_eq!(lines, want, "{p:?}");
        }
    }
}

#[test]
fn chunked_errors_are_the_first_in_file_order() {
    for quotes in [false, true] {
        errors_in_file_order(quotes);
    }
}

/// Bad rows in later chunks and windows: the first error in file order, the same warnings.
/// With `quotes`, the rows between 66 and 133 have quoted fields; the bad rows are before,
/// inside (a row of one line) and after them.
fn errors_in_file_order(quotes: bool) {
    let j = names(&["j1", "j2"]);
    let (text, truth) = generated_with(200, 7, false, quotes);
    let mut lines: Vec<String> = text.split_inclusive('\n').map(str::to_string).collect();
    // three bad rows far apart (different chunks): a non-number, a NaN, a short row
    let inside = (100..130).find(|&r| !truth[r].1.contains('\n')).unwrap();
    let bad = if quotes {
        [
            (truth[20].0, "abc"),
            (truth[inside].0, "nan"),
            (truth[180].0, ""),
        ]
    } else {
        [
            (truth[40].0, "abc"),
            (truth[120].0, "nan"),
            (truth[180].0, ""),
        ]
    };
    for &(line, value) in &bad {
        let l = &mut lines[line as usize - 1];
        let end = if l.ends_with("\r\n") { "\r\n" } else { "\n" };
        *l = if value.is_empty() {
            format!("1.0{end}")
        } else {
            format!("{value},s,1,0,0,0,0,n{end}")
        };
    }
    let f = write(lines.concat().as_bytes());
    let want = format!("{}:{}:", f.path().display(), bad[0].0);
    let strict = CsvOptions::default();
    let seq = load_csv_with(f.path(), &j, &[], &strict, Parallel::Never)
        .unwrap_err()
        .to_string();
    assert!(
        seq.starts_with(&want) && seq.contains("`abc` is not a number"),
        "{seq}"
    );
    let skip = CsvOptions {
        skip_invalid: true,
        ..Default::default()
    };
    let seq_skip = load_csv_with(f.path(), &j, &[], &skip, Parallel::Never).unwrap();
    assert_eq!(seq_skip.table.rows, 197);
    let warned: Vec<&String> = seq_skip.warnings.iter().skip(1).collect();
    assert_eq!(warned.len(), 3, "{:?}", seq_skip.warnings);
    for (w, (line, _)) in warned.iter().zip(bad) {
        assert!(w.contains(&format!(":{line}: ")), "{w}");
    }
    for p in SETTINGS {
        let e = load_csv_with(f.path(), &j, &[], &strict, p)
            .unwrap_err()
            .to_string();
        assert_eq!(e, seq, "{p:?}");
        let d = load_csv_with(f.path(), &j, &[], &skip, p).unwrap();
        assert_same(&d, &seq_skip, &format!("{p:?}"));
        assert_eq!(d.warnings, seq_skip.warnings, "{p:?}");
    }
    // a row that is not UTF-8 stops even a skipping load, at its line
    let mut bytes = lines.concat().into_bytes();
    let row = lines[..truth[150].0 as usize - 1].concat().len();
    bytes[row] = 0xFF;
    let g = write(&bytes);
    let want = format!(
        "{}:{}: column 1: the text is not valid UTF-8",
        g.path().display(),
        truth[150].0
    );
    for p in SETTINGS.into_iter().chain([Parallel::Never]) {
        let e = load_csv_with(g.path(), &j, &[], &skip, p)
            .unwrap_err()
            .to_string();
        assert_eq!(e, want, "{p:?}");
        // without skipping, the first error in file order is the bad number before it
        let e = load_csv_with(g.path(), &j, &[], &strict, p)
            .unwrap_err()
            .to_string();
        let g_name = g.path().display().to_string();
        let f_name = f.path().display().to_string();
        assert_eq!(e.replace(&g_name, &f_name), seq, "{p:?}");
    }
}

#[test]
fn quotes_and_lone_cr_fall_back_to_the_reader_and_agree() {
    let j = names(&["j1"]);
    // a quoted label holding line ends and commas: one record over three lines
    let text = "series,j1\n\"a\nb, c\",1\ns,2\n\"q\",3\n";
    let f = write(text.as_bytes());
    let seq = load_csv_with(f.path(), &j, &[], &CsvOptions::default(), Parallel::Never).unwrap();
    assert_eq!(seq.table.series, vec!["a\nb, c", "s", "q"]);
    assert_eq!(seq.q, vec![vec![1.0], vec![2.0], vec![3.0]]);
    // old Mac line ends (`\r` alone) and mixed ones
    let mac = "j1\r1\r\r2\n3\r\n# c\r4\n\n5\r";
    let g = write(mac.as_bytes());
    let seq_mac =
        load_csv_with(g.path(), &j, &[], &CsvOptions::default(), Parallel::Never).unwrap();
    assert_eq!(seq_mac.q, vec![vec![1.0], vec![2.0], vec![3.0], vec![5.0]]);
    // `\r` alone ends a record but not a line of the line numbers (`\n` counted, as an editor
    // without old Mac line ends shows them)
    let lines: Vec<Option<u32>> = seq_mac.table.origin.iter().map(|o| o.line).collect();
    assert_eq!(lines, vec![Some(1), Some(1), Some(2), Some(5)]);
    for p in SETTINGS {
        let d = load_csv_with(f.path(), &j, &[], &CsvOptions::default(), p).unwrap();
        assert_same(&d, &seq, &format!("{p:?}"));
        let d = load_csv_with(g.path(), &j, &[], &CsvOptions::default(), p).unwrap();
        assert_same(&d, &seq_mac, &format!("{p:?}"));
    }
}

#[test]
fn series_files_chunked_equal_sequential() {
    let j = names(&["j1", "j2", "j3"]);
    let mut rng = Rng(11);
    let mut text = String::new();
    for r in 0..400 {
        if r % 9 == 0 {
            text.push_str("# c\n\n");
        }
        text.push_str(&format!(
            "{:e},{},{}\r\n",
            rng.angle(),
            rng.angle(),
            rng.angle()
        ));
    }
    let f = write(text.as_bytes());
    let files = vec![
        ("a".to_string(), f.path().to_path_buf()),
        ("b".to_string(), fixture("hole_b_bad.csv")),
    ];
    let skip = CsvOptions {
        skip_invalid: true,
        ..Default::default()
    };
    let seq = load_series_files_with(&files, &j, &[], &skip, Parallel::Never).unwrap();
    assert_eq!(seq.table.rows, 402); // 400 + the 2 valid rows of hole_b_bad.csv
    for p in SETTINGS {
        let d = load_series_files_with(&files, &j, &[], &skip, p).unwrap();
        assert_same(&d, &seq, &format!("{p:?}"));
        assert_eq!(d.warnings, seq.warnings);
    }
}

#[test]
fn same_bits_for_any_thread_count() {
    let j = names(&["j1", "j2"]);
    // large enough for `Parallel::Auto` to cut it into chunks
    let (text, truth) = generated(60_000, 5, true);
    assert!(text.len() > kincal::data::csv::PARALLEL_MIN_BYTES);
    let f = write(text.as_bytes());
    let seq = load_csv_with(f.path(), &j, &[], &CsvOptions::default(), Parallel::Never).unwrap();
    assert_eq!(seq.table.rows, truth.len());
    assert_eq!(
        seq.table.origin.get(truth.len() - 1).unwrap().line,
        Some(truth[truth.len() - 1].0)
    );
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        for p in [
            Parallel::Auto,
            Parallel::ChunkBytes(4096),
            // many windows, each in parallel chunks; windows in one chunk each
            Parallel::Split {
                window: 300_000,
                chunk: 4096,
            },
            Parallel::Split {
                window: 1 << 20,
                chunk: 0,
            },
        ] {
            let d = pool
                .install(|| load_csv_with(f.path(), &j, &[], &CsvOptions::default(), p))
                .unwrap();
            assert_same(&d, &seq, &format!("{threads} threads, {p:?}"));
        }
    }
}

/// Random text (numbers, commas, quotes, comments, every kind of line end, bad UTF-8) after a
/// header: with `skip_invalid` every record is a row or a warning naming its line, so the whole
/// parse shows in the result; every window and chunk size gives the sequential one (or its
/// error).
#[test]
fn random_text_in_windows_equals_sequential() {
    let j = names(&["j1", "j2"]);
    let pieces: [&str; 16] = [
        "1.5", "-2e3", "7", ",", ",", ",", " ", "#", "\n", "\n", "\n", "\r\n", "\r", "\"", "x",
        "\u{e9}",
    ];
    let skip = CsvOptions {
        skip_invalid: true,
        ..Default::default()
    };
    let mut rng = Rng(0x1234_5678_9ABC_DEF1);
    let (mut compared, mut failed) = (0, 0);
    for case in 0..300 {
        let mut text = String::from(if case % 2 == 0 {
            "j1,j2\n"
        } else {
            "\u{feff}j2,j1\r\n"
        });
        for _ in 0..rng.below(400) {
            text.push_str(pieces[rng.below(pieces.len() as u64) as usize]);
        }
        let mut bytes = text.into_bytes();
        if case % 7 == 3 {
            let i = rng.below(bytes.len() as u64) as usize;
            bytes[i] = 0xFF;
        }
        let f = write(&bytes);
        let seq = load_csv_with(f.path(), &j, &[], &skip, Parallel::Never);
        for p in SETTINGS {
            let d = load_csv_with(f.path(), &j, &[], &skip, p);
            match (&d, &seq) {
                (Ok(d), Ok(seq)) => {
                    assert_same(d, seq, &format!("case {case}, {p:?}"));
                    assert_eq!(d.warnings, seq.warnings, "case {case}, {p:?}");
                    compared += 1;
                }
                (d, seq) => {
                    assert_eq!(
                        d.as_ref().map_err(|e| e.to_string()).err(),
                        seq.as_ref().map_err(|e| e.to_string()).err(),
                        "case {case}, {p:?}"
                    );
                    failed += 1;
                }
            }
        }
    }
    // both outcomes are exercised: parsed files compared row by row, and errors (an
    // unterminated quote, bad UTF-8 in the header) compared by their message
    assert!(
        compared >= 300 && failed >= 300,
        "{compared} parsed, {failed} failed"
    );
}
