//! Hostile input: a deterministic mutation harness over every loader (URDF, DH YAML, run
//! config, CSV, MCAP) run in-process under `catch_unwind` — no panic, no hang, and every error
//! names the file — plus the named regression cases of issue 10 and a few end-to-end cases
//! through the binary (non-zero exit, stderr names the file, output directory untouched).

use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use kincal::data::csv::{CsvOptions, load_csv, load_series_files};
use kincal::data::mcap::{DwellOptions, read_dwells};
use kincal::model::DhModel;
use kincal::model::urdf::load_urdf;

use crate::common::build_plugins::{lib_file, test_plugins_dir};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Mutated cases per seed file (the same every run: the generator is seeded).
const CASES_PER_SEED: usize = 120;
/// Wall time after which a family stops early (slow CI machines), and the bound of one case.
const FAMILY_BUDGET: Duration = Duration::from_secs(6);
const CASE_BOUND: Duration = Duration::from_secs(5);

fn root(p: &str) -> PathBuf {
    Path::new(ROOT).join(p)
}

fn ur10e_names() -> Vec<String> {
    [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// SplitMix64: the same mutations on every platform.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// Text-aware mutations: flips, truncation, duplication, huge numbers, NaN, deep nesting,
/// very long strings, unicode; `nest` is the opening/closing pair of the format.
fn mutate(seed: &[u8], rng: &mut Rng, nest: (&str, &str)) -> Vec<u8> {
    let mut b = seed.to_vec();
    let rounds = 1 + rng.below(3);
    for _ in 0..rounds {
        let at = rng.below(b.len() + 1);
        match rng.below(11) {
            0 => {
                if !b.is_empty() {
                    let i = rng.below(b.len());
                    b[i] ^= 1 << rng.below(8);
                }
            }
            1 => b.truncate(at),
            2 => {
                let end = (at + rng.below(400)).min(b.len());
                let piece = b[at..end].to_vec();
                for _ in 0..1 + rng.below(20) {
                    b.splice(at..at, piece.iter().copied());
                }
            }
            3 => {
                let huge = [
                    "1e308",
                    "-1e309",
                    "1e15",
                    "9999999999999999999999",
                    "0x10",
                    "-0",
                ];
                let s = huge[rng.below(huge.len())];
                replace_number(&mut b, at, s);
            }
            4 => {
                let nan = ["nan", "NaN", "inf", "-inf", ".nan", ".inf"];
                let s = nan[rng.below(nan.len())];
                replace_number(&mut b, at, s);
            }
            5 => {
                let depth = 1000 + rng.below(30_000);
                let s = format!("{}{}", nest.0.repeat(depth), nest.1.repeat(depth));
                b.splice(at..at, s.into_bytes());
            }
            6 => {
                let s = "x".repeat(10_000 + rng.below(200_000));
                b.splice(at..at, s.into_bytes());
            }
            7 => {
                let u = ["é", "€", "😀", "\u{202e}", "\u{0}", "\u{feff}", "ﬁ", "\r"];
                let s = u[rng.below(u.len())];
                b.splice(at..at, s.bytes());
            }
            8 => {
                let end = (at + rng.below(200)).min(b.len());
                b.drain(at..end);
            }
            9 => {
                // Duplicate a whole line (duplicate keys, joints, rows).
                let start = b[..at]
                    .iter()
                    .rposition(|&c| c == b'\n')
                    .map_or(0, |i| i + 1);
                let end = b[at..]
                    .iter()
                    .position(|&c| c == b'\n')
                    .map_or(b.len(), |i| at + i + 1);
                let line = b[start..end].to_vec();
                b.splice(start..start, line);
            }
            _ => {
                let junk: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                b.splice(at..at, junk);
            }
        }
    }
    b
}

/// Replace the number nearest after `at` with `s` (or insert `s` if there is none).
fn replace_number(b: &mut Vec<u8>, at: usize, s: &str) {
    let start = b[at..]
        .iter()
        .position(|c| c.is_ascii_digit())
        .map(|i| at + i);
    match start {
        Some(st) => {
            let end = b[st..]
                .iter()
                .position(|c| !(c.is_ascii_digit() || *c == b'.' || *c == b'e' || *c == b'-'))
                .map_or(b.len(), |i| st + i);
            b.splice(st..end, s.bytes());
        }
        None => b.splice(at..at, s.bytes()).for_each(drop),
    }
}

/// Run `load` on `cases` mutated versions of each seed, written to `dir/name`: no panic, each
/// case within [`CASE_BOUND`], every error non-empty and naming the file (or `dir`, for
/// errors about a file the mutated one refers to). Returns (cases, errors).
fn family(
    label: &str,
    seeds: &[Vec<u8>],
    dir: &Path,
    name: &str,
    nest: (&str, &str),
    load: &dyn Fn(&Path) -> Result<(), String>,
) -> (usize, usize) {
    let path = dir.join(name);
    let mut rng = Rng(0x5EED ^ label.len() as u64);
    let started = Instant::now();
    let (mut cases, mut errors) = (0, 0);
    'outer: for seed in seeds {
        for _ in 0..CASES_PER_SEED {
            if started.elapsed() > FAMILY_BUDGET {
                break 'outer;
            }
            let bytes = mutate(seed, &mut rng, nest);
            std::fs::write(&path, &bytes).unwrap();
            let t = Instant::now();
            let r = catch_unwind(AssertUnwindSafe(|| load(&path)));
            let took = t.elapsed();
            let show = || String::from_utf8_lossy(&bytes[..bytes.len().min(300)]).into_owned();
            // Debugging aid: KINCAL_HOSTILE_DUMP=dir keeps the latest failing case there.
            if (took >= CASE_BOUND || r.is_err())
                && let Some(d) = std::env::var_os("KINCAL_HOSTILE_DUMP")
            {
                std::fs::write(Path::new(&d).join(format!("{label}.case")), &bytes).unwrap();
            }
            let r = r.unwrap_or_else(|_| panic!("{label}: the loader panicked on:\n{}", show()));
            assert!(
                took < CASE_BOUND,
                "{label}: one case took {took:?} on:\n{}",
                show()
            );
            cases += 1;
            if let Err(m) = r {
                errors += 1;
                assert!(!m.trim().is_empty(), "{label}: empty error on:\n{}", show());
                assert!(
                    m.contains(name) || m.contains(&dir.display().to_string()),
                    "{label}: the error does not name the file:\n{m}\non:\n{}",
                    show()
                );
                // What the command line prints (long words cut; the library's sources of
                // long echoes are shortened themselves, paths are kept whole).
                let m = kincal::input::bound_message(&m);
                assert!(
                    m.len() < 20_000,
                    "{label}: a {}-byte error message: {}",
                    m.len(),
                    &m[..m.char_indices().nth(400).map_or(m.len(), |c| c.0)]
                );
            }
        }
    }
    eprintln!(
        "{label}: {cases} cases, {errors} errors, {:?}",
        started.elapsed()
    );
    assert!(cases >= 20, "{label}: only {cases} cases ran");
    (cases, errors)
}

fn read(p: &str) -> Vec<u8> {
    std::fs::read(root(p)).unwrap()
}

#[test]
fn fuzz_urdf_loader() {
    let dir = tempfile::tempdir().unwrap();
    let seeds = vec![
        read("robots/ur10e.urdf"),
        read("robots/skewed7.urdf"),
        read("robots/prismatic.urdf"),
    ];
    family(
        "urdf",
        &seeds,
        dir.path(),
        "robot.urdf",
        ("<a>", "</a>"),
        &|p| {
            load_urdf(p, None, None)
                .map(drop)
                .map_err(|e| e.to_string())?;
            load_urdf(p, Some("base_link"), None)
                .map(drop)
                .map_err(|e| e.to_string())
        },
    );
}

#[test]
fn fuzz_dh_yaml_loader() {
    let dir = tempfile::tempdir().unwrap();
    let seeds = vec![
        read("robots/ur10e.dh.yaml"),
        read("robots/prismatic.dh.yaml"),
        read("configs/sim/ur10e-paper-identified.dh.yaml"),
    ];
    family(
        "dh",
        &seeds,
        dir.path(),
        "robot.dh.yaml",
        ("[", "]"),
        &|p| {
            let m = DhModel::load(p).map_err(|e| e.to_string())?;
            // What loads must export and reload.
            let again =
                DhModel::parse(&m.to_yaml(), "again").map_err(|e| format!("{}: {e}", p.display()));
            if let Err(e) = again {
                // Names are the other engineer's YAML writer; only numbers must survive here.
                assert!(!e.contains("not a finite"), "{e}");
            }
            Ok(())
        },
    );
}

#[test]
fn fuzz_run_config_through_prepare() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    std::fs::copy(
        root("configs/data/ur10e-probe.csv"),
        dir.path().join("probe.csv"),
    )
    .unwrap();
    let seed = "robot: {dh: ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
tool: {init: pivot}
parameters:
  - {match: \"*\", status: identify}
  - {match: \"shoulder_lift_joint.a\", status: fixed}
measurements:
  - {name: points, type: probe-point, file: probe.csv}
  - {name: bar, type: distance, between: [points/0, points/1], length: 0.05}
solver: {method: lm, max_iterations: 5, delta: 1.0e-15}
output: {dir: out}
";
    let out = dir.path().join("out");
    family(
        "config",
        &[seed.as_bytes().to_vec()],
        dir.path(),
        "run.yaml",
        ("[", "]"),
        &|p| {
            kincal::calibrate::prepare(p, Some(&out))
                .map(drop)
                .map_err(|e| e.to_string())
        },
    );
    assert!(!out.exists(), "prepare must not write outputs");
}

#[test]
fn fuzz_csv_loaders() {
    let dir = tempfile::tempdir().unwrap();
    let names = ur10e_names();
    let limits = vec![(Some(-7.0), Some(7.0)); 6];
    family(
        "csv",
        &[read("configs/data/ur10e-probe.csv")],
        dir.path(),
        "probe.csv",
        ("\"", "\""),
        &|p| {
            load_csv(p, &names, &limits, &CsvOptions::default())
                .map(drop)
                .map_err(|e| e.to_string())
        },
    );
    let j3: Vec<String> = ["j1", "j2", "j3"].iter().map(|s| s.to_string()).collect();
    family(
        "csv-series",
        &[
            read("tests/fixtures/hole_a.csv"),
            read("tests/fixtures/hole_b_bad.csv"),
        ],
        dir.path(),
        "hole.csv",
        ("\"", "\""),
        &|p| {
            let files = vec![("a".to_string(), p.to_path_buf())];
            load_series_files(&files, &j3, &[], &CsvOptions::default())
                .map(drop)
                .map_err(|e| e.to_string())
        },
    );
}

// ----- MCAP -----

/// Rate of the synthetic recordings, Hz.
const RATE: f64 = 100.0;

/// A JSON-encoded `/joint_states` recording of `samples` (time s, 6 joints); chunked with
/// CRCs, or unchunked (then only the data-section CRC guards the bytes).
fn write_mcap(path: &Path, samples: &[(f64, [f64; 6])], chunked: bool) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .use_chunks(chunked)
        .compression(None)
        .create(f)
        .unwrap();
    let s = w
        .add_schema(
            "sensor_msgs/msg/JointState",
            "jsonschema",
            br#"{"type":"object"}"#,
        )
        .unwrap();
    let ch = w
        .add_channel(s, "/joint_states", "json", &BTreeMap::new())
        .unwrap();
    let names = ur10e_names();
    for (i, (t, q)) in samples.iter().enumerate() {
        let ns = 1_000_000_000 + (t * 1e9).round() as u64;
        let data = serde_json::to_vec(&serde_json::json!({"name": names, "position": q})).unwrap();
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: i as u32,
            log_time: ns,
            publish_time: ns,
        };
        w.write_to_known_channel(&h, &data).unwrap();
    }
    w.finish().unwrap();
}

/// Two 2-second dwells joined by a 1-second move.
fn two_dwells() -> Vec<(f64, [f64; 6])> {
    let a = [0.1, -1.2, 1.3, -0.4, 0.8, 0.3];
    let b = [0.6, -1.0, 1.1, -0.2, 1.0, 0.5];
    (0..(5.0 * RATE) as usize)
        .map(|i| {
            let t = i as f64 / RATE;
            let s = ((t - 2.0).clamp(0.0, 1.0) * std::f64::consts::PI).cos() * -0.5 + 0.5;
            let mut q = [0.0; 6];
            for j in 0..6 {
                q[j] = a[j] + s * (b[j] - a[j]);
            }
            (t, q)
        })
        .collect()
}

fn dwells(path: &Path) -> Result<Vec<kincal::data::mcap::Dwell>, String> {
    read_dwells(
        path,
        "/joint_states",
        &ur10e_names(),
        &DwellOptions::default(),
        None,
        false,
    )
    .map(|i| i.dwells)
    .map_err(|e| e.to_string())
}

#[test]
fn fuzz_mcap_reader() {
    let dir = tempfile::tempdir().unwrap();
    let mut seeds = Vec::new();
    for chunked in [true, false] {
        let p = dir.path().join("seed.mcap");
        write_mcap(&p, &two_dwells(), chunked);
        seeds.push(std::fs::read(&p).unwrap());
    }
    family(
        "mcap",
        &seeds,
        dir.path(),
        "session.mcap",
        ("[", "]"),
        &|p| dwells(p).map(drop),
    );
}

#[test]
fn mcap_one_flipped_bit_in_one_sample_does_not_split_a_dwell() {
    let dir = tempfile::tempdir().unwrap();
    let clean = dir.path().join("clean.mcap");
    write_mcap(&clean, &two_dwells(), true);
    let base = dwells(&clean).unwrap();
    assert_eq!(base.len(), 2);
    let mut s = two_dwells();
    // One sample in the middle of the first dwell: the lowest exponent bit of one joint flips
    // (the value doubles), as a corrupt reading would.
    let k = (1.0 * RATE) as usize;
    s[k].1[2] = f64::from_bits(s[k].1[2].to_bits() ^ (1 << 52));
    let p = dir.path().join("flipped.mcap");
    write_mcap(&p, &s, true);
    let d = dwells(&p).unwrap();
    assert_eq!(d.len(), 2, "one corrupt sample split a dwell: {d:?}");
    for (x, y) in d.iter().zip(&base) {
        for j in 0..6 {
            assert!(
                (x.q[j] - y.q[j]).abs() < 1e-9,
                "dwell mean moved: {x:?} vs {y:?}"
            );
        }
    }
}

#[test]
fn mcap_data_section_crc_mismatch_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("unchunked.mcap");
    write_mcap(&p, &two_dwells(), false);
    assert_eq!(dwells(&p).unwrap().len(), 2);
    // Change one digit of one position: still valid JSON, only the CRC can tell.
    let mut b = std::fs::read(&p).unwrap();
    let at = b
        .windows(12)
        .position(|w| w == b"\"position\":[")
        .expect("a JSON message")
        + 14;
    let d = (at..b.len())
        .find(|&i| b[i].is_ascii_digit() && b[i] != b'9')
        .unwrap();
    b[d] += 1;
    std::fs::write(&p, &b).unwrap();
    let e = dwells(&p).unwrap_err();
    assert!(
        e.contains("unchunked.mcap") && e.to_lowercase().contains("crc"),
        "{e}"
    );
}

// ----- URDF regressions -----

fn ur10e_urdf_with(extra: &str) -> String {
    let t = std::fs::read_to_string(root("robots/ur10e.urdf")).unwrap();
    let i = t.rfind("</robot>").unwrap();
    format!("{}{extra}{}", &t[..i], &t[i..])
}

#[test]
fn urdf_20k_nested_elements_is_an_error_not_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nested.urdf");
    std::fs::write(
        &p,
        ur10e_urdf_with(&format!(
            "{}{}",
            "<a>".repeat(20_000),
            "</a>".repeat(20_000)
        )),
    )
    .unwrap();
    let e = load_urdf(&p, None, None).unwrap_err().to_string();
    assert!(
        e.contains("nested.urdf") && e.contains("nested more than"),
        "{e}"
    );
}

#[test]
fn urdf_300k_extra_links_and_10k_fixed_joints_load_without_a_hang() {
    // A hang guard (the speed itself is not claimed here): these took 120+ s and 11 s.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("links.urdf");
    let links: String = (0..300_000)
        .map(|k| format!("<link name=\"x{k}\"/>\n"))
        .collect();
    std::fs::write(&p, ur10e_urdf_with(&links)).unwrap();
    let t = Instant::now();
    let src = load_urdf(&p, Some("base_link"), Some("tool0")).unwrap();
    assert_eq!(src.chain.joints.len(), 6);
    let e = load_urdf(&p, None, None).unwrap_err().to_string();
    assert!(e.contains("in all") && e.len() < 2000, "{e}");
    let fixed: String = (0..10_000)
        .map(|k| {
            let parent = if k == 0 { "tool0".to_string() } else { format!("f{}", k - 1) };
            format!(
                "<joint name=\"fj{k}\" type=\"fixed\"><parent link=\"{parent}\"/><child link=\"f{k}\"/>\
                 <origin xyz=\"0 0 0.0001\"/></joint><link name=\"f{k}\"/>\n"
            )
        })
        .collect();
    let q = dir.path().join("fixed.urdf");
    std::fs::write(&q, ur10e_urdf_with(&fixed)).unwrap();
    let src = load_urdf(&q, None, None).unwrap();
    assert_eq!(src.chain.tip_link, "f9999");
    assert!((src.chain.tip.translation.vector.norm() - 1.0).abs() < 0.3);
    assert!(t.elapsed() < Duration::from_secs(60), "{:?}", t.elapsed());
}

#[test]
fn urdf_cycle_back_to_the_given_base_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cycle.urdf");
    std::fs::write(
        &p,
        ur10e_urdf_with(
            "<joint name=\"back\" type=\"fixed\"><parent link=\"tool0\"/><child link=\"base_link\"/></joint>\n",
        ),
    )
    .unwrap();
    let e = load_urdf(&p, Some("base_link"), Some("tool0"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cycle.urdf") && e.contains("cycle") && e.contains("back"),
        "{e}"
    );
}

#[test]
fn urdf_origin_beyond_1_km_names_the_joint_and_the_file() {
    let t = std::fs::read_to_string(root("robots/ur10e.urdf")).unwrap();
    let j = t.find("<joint name=\"elbow_joint\"").unwrap();
    let o = j + t[j..].find("xyz=\"").unwrap() + 5;
    let text = format!("{}1e15 {}", &t[..o], &t[o..]);
    let text = text.replacen("1e15 ", "1e15 0 0\" rpy_unused=\"", 1);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("far.urdf");
    std::fs::write(&p, text).unwrap();
    let e = load_urdf(&p, None, None).unwrap_err().to_string();
    assert!(
        e.contains("far.urdf") && e.contains("elbow_joint") && e.contains("1 km"),
        "{e}"
    );
}

// ----- DH YAML and configs -----

#[test]
fn yaml_tags_and_quoted_numbers_are_errors_naming_the_key() {
    let t = std::fs::read_to_string(root("robots/ur10e.dh.yaml")).unwrap();
    for (bad, needle) in [
        (t.replacen("d: 180.7", "d: !!str 180.7", 1), "joints[0].d"),
        (t.replacen("d: 180.7", "d: !metres 180.7", 1), "joints[0].d"),
        (t.replacen("d: 180.7", "d: '180.7'", 1), "joints[0].d"),
    ] {
        let e = DhModel::parse(&bad, "r.dh.yaml").unwrap_err().to_string();
        assert!(e.contains("r.dh.yaml") && e.contains(needle), "{e}");
    }
    let e = DhModel::parse(&t.replacen("d: 180.7", "d: 1.807e6", 1), "r.dh.yaml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("shoulder_pan_joint") && e.contains("1 km"),
        "{e}"
    );
}

/// A temp dir with the UR10e DH robot and the example data, and a config.
fn run_dir(config: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    std::fs::copy(
        root("configs/data/ur10e-probe.csv"),
        dir.path().join("probe.csv"),
    )
    .unwrap();
    let p = dir.path().join("run.yaml");
    std::fs::write(&p, config).unwrap();
    (dir, p)
}

fn prepare_err(config: &str) -> String {
    let (dir, p) = run_dir(config);
    match kincal::calibrate::prepare(&p, Some(&dir.path().join("out"))) {
        Ok(_) => panic!("must fail:\n{config}"),
        Err(e) => e.to_string(),
    }
}

const HEAD: &str =
    "robot: {dh: ur10e.dh.yaml}\nparameters:\n  - {match: \"*\", status: identify}\n";

#[test]
fn a_key_typo_names_the_key_and_the_nearest_known_one() {
    let e = prepare_err(&format!(
        "{HEAD}measurements:\n  - {{nmae: points, type: probe-point, file: probe.csv}}\n"
    ));
    assert!(
        e.contains("run.yaml") && e.contains("nmae") && e.contains("did you mean `name`"),
        "{e}"
    );
    let e = prepare_err(&format!(
        "{HEAD}measurements:\n  - {{name: points, file: probe.csv}}\nsolvr: {{method: lm}}\n"
    ));
    assert!(
        e.contains("solvr") && e.contains("did you mean `solver`"),
        "{e}"
    );
    let t = std::fs::read_to_string(root("robots/ur10e.dh.yaml")).unwrap();
    let e = DhModel::parse(&t.replacen("convention:", "conventoin:", 1), "r.dh.yaml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("did you mean `convention`"), "{e}");
}

#[test]
fn a_measurement_with_file_and_series_is_an_error() {
    let e = prepare_err(&format!(
        "{HEAD}measurements:\n  - {{name: points, file: probe.csv, series: [{{name: a, file: probe.csv}}]}}\n"
    ));
    assert!(
        e.contains("run.yaml") && e.contains("file") && e.contains("series"),
        "{e}"
    );
}

#[test]
fn a_rule_without_status_bounds_or_value_is_an_error() {
    let e = prepare_err(
        "robot: {dh: ur10e.dh.yaml}\nparameters:\n  - {match: \"*\"}\nmeasurements:\n  - {name: points, file: probe.csv}\n",
    );
    assert!(
        e.contains("run.yaml") && e.contains("parameters[0]") && e.contains("status"),
        "{e}"
    );
}

#[test]
fn the_same_data_file_twice_is_warned_about() {
    let (dir, p) = run_dir(&format!(
        "{HEAD}measurements:\n  - {{name: a, file: probe.csv}}\n  - {{name: b, file: ./probe.csv}}\n"
    ));
    let run = kincal::calibrate::prepare(&p, Some(&dir.path().join("out"))).unwrap();
    assert!(
        run.warnings
            .iter()
            .any(|w| w.contains("probe.csv") && w.contains("measurements[0]")),
        "{:?}",
        run.warnings
    );
}

#[test]
fn a_10_mb_series_label_is_not_echoed_whole() {
    let label = "L".repeat(10 << 20);
    let (dir, p) = run_dir(&format!(
        "{HEAD}measurements:\n  - {{name: points, file: probe.csv}}\n  - {{name: bar, type: distance, between: [points/{label}, points/p1], length: 0.05}}\n"
    ));
    let (ok, _, err) =
        crate::common::kincal_run(&["check", p.to_str().unwrap()], None, &[]).split();
    assert!(!ok);
    assert!(
        err.contains("run.yaml") && err.len() < 20_000,
        "{} bytes",
        err.len()
    );
    drop(dir);
}

// ----- plugins -----

#[test]
fn plugin_files_are_checked_before_dlopen() {
    use kincal::plugin_host::check_library_file;
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("libtext.so");
    std::fs::write(&text, "not a library ".repeat(100)).unwrap();
    assert!(
        check_library_file(&text)
            .unwrap_err()
            .to_string()
            .contains("not a shared library")
    );
    assert!(
        check_library_file(dir.path())
            .unwrap_err()
            .to_string()
            .contains("regular file")
    );
    let tiny = dir.path().join("libtiny.so");
    std::fs::write(&tiny, b"\x7fELF").unwrap();
    assert!(
        check_library_file(&tiny)
            .unwrap_err()
            .to_string()
            .contains("too small")
    );
    // A real shared library passes; its first 4 KiB do not.
    let so = lib_file(test_plugins_dir(), "kincal-plane-contact");
    check_library_file(&so).unwrap();
    let cut = dir.path().join("libcut.so");
    std::fs::write(&cut, &std::fs::read(&so).unwrap()[..4096]).unwrap();
    let e = check_library_file(&cut).unwrap_err().to_string();
    assert!(
        e.contains("beyond the end") && e.contains("truncated"),
        "{e}"
    );
    let e = kincal::plugin_host::load(&cut).unwrap_err().to_string();
    assert!(e.contains("libcut.so"), "{e}");
}

fn kincal_in(dir: &Path, args: &[&str], env: &[(&str, &Path)]) -> (bool, String, String) {
    crate::common::kincal_run(args, Some(dir), env).split()
}

#[test]
fn a_truncated_plugin_is_an_error_and_in_the_plugin_path_a_warning() {
    let so = lib_file(test_plugins_dir(), "kincal-plane-contact");
    let dir = tempfile::tempdir().unwrap();
    let plugdir = dir.path().join("plugins");
    std::fs::create_dir(&plugdir).unwrap();
    std::fs::write(
        plugdir.join("libcut.so"),
        &std::fs::read(&so).unwrap()[..4096],
    )
    .unwrap();
    // Named explicitly: an error naming it.
    let (ok, _, err) = kincal_in(dir.path(), &["plugins", "plugins/libcut.so"], &[]);
    assert!(
        !ok && err.contains("libcut.so") && err.contains("truncated"),
        "{err}"
    );
    // In KINCAL_PLUGIN_PATH: the run goes on, with a warning naming it.
    let (ok, out, err) = kincal_in(
        dir.path(),
        &["plugins"],
        &[("KINCAL_PLUGIN_PATH", &plugdir)],
    );
    assert!(ok && out.contains("probe-point"), "{out}{err}");
    assert!(
        err.contains("libcut.so") && err.contains("skipped"),
        "{err}"
    );
    // A calibration with the broken file in the plugin path still runs (check is enough).
    let (rd, cfg) = run_dir(&format!(
        "{HEAD}measurements:\n  - {{name: points, file: probe.csv}}\n"
    ));
    let (ok, out, err) = kincal_in(
        rd.path(),
        &["check", cfg.to_str().unwrap()],
        &[("KINCAL_PLUGIN_PATH", &plugdir)],
    );
    assert!(ok, "{err}");
    assert!(
        out.contains("libcut.so") || err.contains("libcut.so"),
        "{out}{err}"
    );
}

#[test]
fn a_bare_plugin_file_name_means_the_current_directory() {
    let so = lib_file(test_plugins_dir(), "kincal-plane-contact");
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(&so, dir.path().join("libX.so")).unwrap();
    let (ok, out, err) = kincal_in(dir.path(), &["plugins", "libX.so"], &[]);
    assert!(ok && out.contains("plane-contact"), "{out}{err}");
    // dlopen's own reason is kept (here: a library for no machine this loader knows).
    let mut b = std::fs::read(&so).unwrap();
    b[18] ^= 0x7f; // e_machine
    std::fs::write(dir.path().join("libY.so"), &b).unwrap();
    let (ok, _, err) = kincal_in(dir.path(), &["plugins", "libY.so"], &[]);
    assert!(!ok && err.contains("libY.so"), "{err}");
    assert!(
        err.trim_end().len()
            > "error: plugin libY.so: cannot load the library: dlopen failed".len(),
        "{err}"
    );
}

#[test]
fn what_a_plugin_reports_is_validated() {
    use kincal::plugin_host::{check_info, check_names};
    use kincal_plugin_sdk::{Gauge, ParamSpec, ResidualGroup, Unit};
    let ok = kincal_plugin_sdk::abi::Info {
        gauge: Gauge::NONE,
        residual_count: 30,
        dof: 30,
        own_params: vec![ParamSpec {
            name: "nx".into(),
            unit: Unit::Metre,
            nominal: 0.0,
            bounds: None,
        }],
        groups: vec![ResidualGroup {
            name: "a".into(),
            rows: vec![0, 9],
            residuals: 0..30,
            stride: 3,
        }],
    };
    check_info(&ok, 10).unwrap();
    let mut huge = ok.clone();
    huge.residual_count = 1_000_000_000_000_000_000;
    assert!(
        check_info(&huge, 10)
            .unwrap_err()
            .to_string()
            .contains("residual count")
    );
    let mut range = ok.clone();
    range.groups[0].residuals = 0..31;
    assert!(
        check_info(&range, 10)
            .unwrap_err()
            .to_string()
            .contains("outside")
    );
    let mut rows = ok.clone();
    rows.groups[0].rows = vec![10];
    assert!(
        check_info(&rows, 10)
            .unwrap_err()
            .to_string()
            .contains("row 10")
    );
    let mut dup = ok.clone();
    dup.own_params.push(dup.own_params[0].clone());
    assert!(
        check_info(&dup, 10)
            .unwrap_err()
            .to_string()
            .contains("twice")
    );
    let mut empty = ok.clone();
    empty.own_params[0].name = " ".into();
    assert!(
        check_info(&empty, 10)
            .unwrap_err()
            .to_string()
            .contains("empty")
    );
    assert!(check_names("k", &["a", "a"]).is_err());
    assert!(check_names("k", &["a\u{1}"]).is_err());
}

// ----- commands -----

#[test]
fn simulate_with_zero_points_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let spec = std::fs::read_to_string(root("configs/sim/ur10e-paper.yaml"))
        .unwrap()
        .replace("points: 3", "points: 0")
        .replace("../../robots/", &format!("{}/robots/", ROOT))
        .replace(
            "ur10e-paper-identified",
            &format!("{ROOT}/configs/sim/ur10e-paper-identified"),
        );
    let p = dir.path().join("sim.yaml");
    std::fs::write(&p, spec).unwrap();
    let out = dir.path().join("out");
    let (ok, _, err) = kincal_in(
        dir.path(),
        &["simulate", "sim.yaml", "--out", out.to_str().unwrap()],
        &[],
    );
    assert!(
        !ok && err.contains("sim.yaml") && err.contains("points"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn validate_on_identical_rows_is_an_error_not_0_mm() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from(
        "shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint,x,y,z\n",
    );
    for _ in 0..10 {
        csv.push_str("0.1,-1.2,1.3,-0.4,0.8,0.3,500,100,300\n");
    }
    std::fs::write(dir.path().join("same.csv"), csv).unwrap();
    let model = format!("nominal={ROOT}/robots/ur10e.dh.yaml");
    let (ok, out, err) = kincal_in(
        dir.path(),
        &[
            "validate",
            "--data",
            "same.csv",
            "--model",
            &model,
            "--length-unit",
            "mm",
        ],
        &[],
    );
    assert!(!ok, "{out}");
    assert!(
        err.contains("same.csv") && err.contains("degenerate"),
        "{err}"
    );
}

#[test]
fn cli_hostile_inputs_fail_cleanly_and_leave_the_output_untouched() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root("configs/data/ur10e-probe.csv"),
        dir.path().join("probe.csv"),
    )
    .unwrap();
    let nested = ur10e_urdf_with(&format!(
        "{}{}",
        "<g>".repeat(20_000),
        "</g>".repeat(20_000)
    ));
    std::fs::write(dir.path().join("deep.urdf"), nested).unwrap();
    std::fs::write(dir.path().join("cut.urdf"), &ur10e_urdf_with("")[..3000]).unwrap();
    let t = std::fs::read_to_string(root("robots/ur10e.dh.yaml")).unwrap();
    std::fs::write(
        dir.path().join("far.dh.yaml"),
        t.replacen("d: 180.7", "d: 1e18", 1),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("tag.dh.yaml"),
        t.replacen("d: 180.7", "d: !!str 180.7", 1),
    )
    .unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("calibrated.urdf"), "the last good result").unwrap();
    for (robot, file) in [
        (
            "{urdf: deep.urdf, base: base_link, tip: tool0}",
            "deep.urdf",
        ),
        ("{urdf: cut.urdf}", "cut.urdf"),
        ("{dh: far.dh.yaml}", "far.dh.yaml"),
        ("{dh: tag.dh.yaml}", "tag.dh.yaml"),
    ] {
        let cfg = format!(
            "robot: {robot}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: points, file: probe.csv}}\noutput: {{dir: out}}\n"
        );
        std::fs::write(dir.path().join("run.yaml"), cfg).unwrap();
        let (ok, _, err) = kincal_in(dir.path(), &["calibrate", "run.yaml"], &[]);
        assert!(!ok, "{file} must fail");
        assert!(
            err.contains(file) && !err.contains("panicked"),
            "{file}: {err}"
        );
        let names: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{file}: {names:?}");
        assert_eq!(
            std::fs::read_to_string(out.join("calibrated.urdf")).unwrap(),
            "the last good result"
        );
    }
}

// ----- camera measurements -----

/// A temp dir with the UR10e DH robot, the camera example data (`data.csv`, edited by `data`)
/// and `run.yaml`: configs/ur10e-camera.yaml without its `evaluate:` set, edited by `config`.
fn camera_dir(config: impl Fn(&str) -> String, data: impl Fn(&str) -> String) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(root("robots/ur10e.dh.yaml"), d.join("ur10e.dh.yaml")).unwrap();
    let csv = std::fs::read_to_string(root("configs/data/ur10e-camera.csv")).unwrap();
    std::fs::write(d.join("data.csv"), data(&csv)).unwrap();
    let cfg = std::fs::read_to_string(root("configs/ur10e-camera.yaml")).unwrap();
    let cfg = cfg.split("evaluate:").next().unwrap().to_string() + "output: {dir: out}\n";
    let cfg = cfg
        .replace("../robots/ur10e.dh.yaml", "ur10e.dh.yaml")
        .replace("data/ur10e-camera.csv", "data.csv");
    std::fs::write(d.join("run.yaml"), config(&cfg)).unwrap();
    dir
}

/// `kincal check run.yaml` in `dir` must fail without a panic; its stderr.
fn check_fails(dir: &Path) -> String {
    let (ok, _, err) = kincal_in(dir, &["check", "run.yaml"], &[]);
    assert!(!ok && !err.contains("panicked"), "{err}");
    err
}

const INLINE_INTRINSICS: &str = "intrinsics: {fx: 900, fy: 900, cx: 645, cy: 480, distortion: [-0.1, 0.1, 0, 0, 0], width: 1280, height: 960}";

#[test]
fn a_camera_info_file_with_a_zero_image_size_is_an_error_naming_the_file() {
    let dir = camera_dir(
        |c| c.replace(INLINE_INTRINSICS, "intrinsics: {camera_info: cam.yaml}"),
        str::to_string,
    );
    let info = "image_width: 0\nimage_height: 960\ncamera_matrix: {rows: 3, cols: 3, data: [900, 0, 645, 0, 900, 480, 0, 0, 1]}\ndistortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: [-0.1, 0.1, 0, 0, 0]}\n";
    std::fs::write(dir.path().join("cam.yaml"), info).unwrap();
    let err = check_fails(dir.path());
    assert!(
        err.contains("cam.yaml") && err.contains("image_width") && err.contains("positive"),
        "{err}"
    );
    // the same file with the size given is accepted: the case above fails for its size alone
    std::fs::write(
        dir.path().join("cam.yaml"),
        info.replace("image_width: 0", "image_width: 1280"),
    )
    .unwrap();
    let (ok, _, err) = kincal_in(dir.path(), &["check", "run.yaml"], &[]);
    assert!(ok, "{err}");
}

#[test]
fn a_tracker_plan_cone_out_of_range_names_the_key_and_the_value() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    let plan = std::fs::read_to_string(root("configs/plan-ur10e-targets.yaml"))
        .unwrap()
        .replace("../robots/ur10e.dh.yaml", "ur10e.dh.yaml");
    for (cone, shown) in [("0", "got 0 deg"), ("720", "got 720 deg")] {
        let p = plan.replace("cone: 60", &format!("cone: {cone}"));
        std::fs::write(dir.path().join("plan.yaml"), p).unwrap();
        let (ok, _, err) = kincal_in(dir.path(), &["plan", "plan.yaml", "--out", "out"], &[]);
        assert!(!ok && !err.contains("panicked"), "{err}");
        assert!(
            err.contains("plan.yaml") && err.contains("sensor.cone") && err.contains(shown),
            "cone {cone}: {err}"
        );
        assert!(!err.contains("Some("), "{err}");
        assert!(
            !dir.path().join("out").exists(),
            "cone {cone}: wrote an output"
        );
    }
}

#[test]
fn a_camera_grid_whose_corner_count_overflows_u32_is_refused_not_a_hang() {
    // 65536 x 65536 = 2^32 corners: the product wrapped to 0 in u32 and passed the 10000 cap
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(root("robots/ur10e.dh.yaml"), d.join("ur10e.dh.yaml")).unwrap();
    std::fs::copy(
        root("configs/sim/ur10e-paper-identified.dh.yaml"),
        d.join("ur10e-paper-identified.dh.yaml"),
    )
    .unwrap();
    let big = "grid: [65536, 65536]";
    let sim = std::fs::read_to_string(root("configs/sim/ur10e-camera.yaml"))
        .unwrap()
        .replace("../../robots/ur10e.dh.yaml", "ur10e.dh.yaml")
        .replace("grid: [9, 6]", big);
    let plan = std::fs::read_to_string(root("configs/plan-ur10e-camera.yaml"))
        .unwrap()
        .replace("../robots/ur10e.dh.yaml", "ur10e.dh.yaml")
        .replace("grid: [9, 6]", big);
    assert!(sim.contains(big) && plan.contains(big));
    std::fs::write(d.join("sim.yaml"), sim).unwrap();
    std::fs::write(d.join("plan.yaml"), plan).unwrap();
    for (cmd, file) in [("simulate", "sim.yaml"), ("plan", "plan.yaml")] {
        let t = Instant::now();
        let (ok, _, err) = kincal_in(d, &[cmd, file, "--out", "out"], &[]);
        assert!(t.elapsed() < CASE_BOUND, "{cmd}: {:?}", t.elapsed());
        assert!(!ok && !err.contains("panicked"), "{cmd}: {err}");
        assert!(
            err.contains(file) && err.contains("sensor.target") && err.contains("10000"),
            "{cmd}: {err}"
        );
        assert!(!d.join("out").exists(), "{cmd} wrote an output");
    }
}

#[test]
fn a_camera_plan_or_simulation_of_fewer_than_3_images_is_refused() {
    // calibrating camera data needs 3 images: 1 or 2 made a plan or data set no run accepts
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(root("robots/ur10e.dh.yaml"), d.join("ur10e.dh.yaml")).unwrap();
    std::fs::copy(
        root("configs/sim/ur10e-paper-identified.dh.yaml"),
        d.join("ur10e-paper-identified.dh.yaml"),
    )
    .unwrap();
    let sim = std::fs::read_to_string(root("configs/sim/ur10e-camera.yaml"))
        .unwrap()
        .replace("../../robots/ur10e.dh.yaml", "ur10e.dh.yaml");
    let plan = std::fs::read_to_string(root("configs/plan-ur10e-camera.yaml"))
        .unwrap()
        .replace("../robots/ur10e.dh.yaml", "ur10e.dh.yaml");
    for n in [1, 2] {
        std::fs::write(
            d.join("sim.yaml"),
            sim.replace("configurations: 30", &format!("configurations: {n}")),
        )
        .unwrap();
        std::fs::write(
            d.join("plan.yaml"),
            plan.replace("images: 30", &format!("images: {n}")),
        )
        .unwrap();
        for (cmd, file, key) in [
            ("simulate", "sim.yaml", "sensor.configurations"),
            ("plan", "plan.yaml", "sensor.images"),
        ] {
            let (ok, _, err) = kincal_in(d, &[cmd, file, "--out", "out"], &[]);
            assert!(!ok && !err.contains("panicked"), "{cmd} {n}: {err}");
            assert!(
                err.contains(file) && err.contains(key) && err.contains("at least 3 images"),
                "{cmd} {n}: {err}"
            );
            assert!(!d.join("out").exists(), "{cmd} {n} wrote an output");
        }
    }
}

/// `csv` with the fields of lines `lines` (1-based, the header is line 1) edited by `f`
/// (fields: image, six joints, corner, u, v).
fn edit_lines(
    csv: &str,
    lines: std::ops::RangeInclusive<usize>,
    f: impl Fn(&mut Vec<String>),
) -> String {
    let mut out = String::new();
    for (i, l) in csv.lines().enumerate() {
        if lines.contains(&(i + 1)) {
            let mut fields: Vec<String> = l.split(',').map(str::to_string).collect();
            f(&mut fields);
            out += &fields.join(",");
        } else {
            out += l;
        }
        out.push('\n');
    }
    out
}

/// `kincal calibrate run.yaml` in `dir` must fail without a panic and write nothing (no `out`,
/// no `out.failed`); its stderr.
fn calibrate_fails_writing_nothing(dir: &Path, case: &str) -> String {
    let (ok, _, err) = kincal_in(dir, &["calibrate", "run.yaml"], &[]);
    assert!(!ok && !err.contains("panicked"), "{case}: {err}");
    let written: Vec<_> = (std::fs::read_dir(dir).unwrap())
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("out"))
        .collect();
    assert!(written.is_empty(), "{case}: wrote {written:?}");
    err
}

#[test]
fn hostile_camera_rows_fail_naming_the_file_line_and_what_to_fix() {
    // the example data: img0 on lines 2-55, img1 on lines 56-109; a 9 x 6 grid in 1280 x 960 px
    type Edit = fn(&mut Vec<String>);
    let cases: [(&str, std::ops::RangeInclusive<usize>, Edit, &[&str]); 6] = [
        // one corner row of img0 at other joints (1e-5 rad on wrist 3): not one robot pose
        (
            "joints",
            3..=3,
            |f| f[6] = "-2.307905374".into(),
            &[
                "data.csv:3",
                "image `img0`",
                "wrist_3_joint",
                "first row at data.csv:2",
                "1e-6",
            ],
        ),
        (
            "nan",
            5..=5,
            |f| f[8] = "nan".into(),
            &["data.csv:5", "`u`"],
        ),
        (
            "inf",
            5..=5,
            |f| f[9] = "inf".into(),
            &["data.csv:5", "`v`"],
        ),
        (
            "id beyond the grid",
            4..=4,
            |f| f[7] = "54".into(),
            &["data.csv:4", "corner 54", "`target.grid`", "ids 0 to 53"],
        ),
        (
            "id twice",
            4..=4,
            |f| f[7] = "0".into(),
            &["data.csv:4", "corner 0 appears twice in image `img0`"],
        ),
        (
            "every corner outside",
            56..=109,
            |f| f[8] = format!("{}", f[8].parse::<f64>().unwrap() + 2000.0),
            &[
                "data.csv:56",
                "`intrinsics` width 1280",
                "54 of the 54 corners of image `img1`",
            ],
        ),
    ];
    for (case, lines, edit, wanted) in cases {
        let dir = camera_dir(str::to_string, |c| edit_lines(c, lines.clone(), edit));
        let err = calibrate_fails_writing_nothing(dir.path(), case);
        for w in wanted {
            assert!(err.contains(w), "{case}: `{w}` not in {err}");
        }
    }
    // joints within encoder noise (5e-7 rad) of the image's first row are one pose
    let dir = camera_dir(str::to_string, |c| {
        edit_lines(c, 3..=3, |f| f[6] = "-2.307914874".into())
    });
    let (ok, _, err) = kincal_in(dir.path(), &["check", "run.yaml"], &[]);
    assert!(ok, "{err}");
}

#[test]
fn a_camera_grid_above_10000_corners_is_refused_naming_the_key() {
    // as simulate and plan (`sensor.target`): 200 x 51 = 10200 corners
    let dir = camera_dir(
        |c| c.replace("grid: [9, 6]", "grid: [200, 51]"),
        str::to_string,
    );
    let err = calibrate_fails_writing_nothing(dir.path(), "grid");
    assert!(
        err.contains("measurements[0].target.grid: [200, 51]") && err.contains("at most 10000"),
        "{err}"
    );
    // 100 x 100 is the cap itself: not refused for its size (the data's ids 0-53 then lie on
    // the board's first row, which the start refuses for its own reason)
    let dir = camera_dir(
        |c| c.replace("grid: [9, 6]", "grid: [100, 100]"),
        str::to_string,
    );
    let (ok, _, err) = kincal_in(dir.path(), &["check", "run.yaml"], &[]);
    assert!(!err.contains("target.grid"), "{ok} {err}");
}
