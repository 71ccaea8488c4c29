//! rosbag2 recordings as `ros2 bag record` writes them: one message list (joint states at
//! 100 Hz dwelling on the 63 poses of `configs/data/ur10e-probe.csv`, a label per pose, the
//! URDF latched on `/robot_description`) written as a single MCAP, a bag directory split into
//! 3 MCAP files, a `.db3` (sqlite3 storage, written here with rusqlite in rosbag2's schema) and
//! a bag directory of 3 `.db3` files. All give the same poses and the same calibration; the
//! URDF is taken from the recording (`robot: {from_bag: /robot_description}`); hostile `.db3`
//! files are errors naming the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use kincal::data::mcap::{DwellOptions, read_dwells, read_dwells_files};
use mcap::records::MessageHeader;

const JOINTS: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];
/// Publishing order of the synthetic driver (index into `JOINTS`).
const PUBLISH: [usize; 6] = [2, 0, 1, 5, 3, 4];
const T0: u64 = 1_720_000_000_000_000_000;
const RATE: f64 = 100.0;
const DWELL: f64 = 0.7;
const MOVE: f64 = 0.4;
const NOISE: f64 = 1e-6;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

// ----- an independent little-endian CDR encoder -----

#[derive(Default)]
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Self {
        Cdr(vec![0, 1, 0, 0])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }
    fn f64s(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        if !v.is_empty() {
            self.align(8);
        }
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
}

fn joint_state(ns: u64, q: &[f64; 6]) -> Vec<u8> {
    let mut c = Cdr::new();
    c.u32((ns / 1_000_000_000) as u32);
    c.u32((ns % 1_000_000_000) as u32);
    c.string("base_link");
    c.u32(6);
    for &k in &PUBLISH {
        c.string(JOINTS[k]);
    }
    let pos: Vec<f64> = PUBLISH.iter().map(|&k| q[k]).collect();
    c.f64s(&pos);
    c.f64s(&[0.0; 6]);
    c.f64s(&[]);
    c.0
}

fn string_msg(s: &str) -> Vec<u8> {
    let mut c = Cdr::new();
    c.string(s);
    c.0
}

// ----- the recording -----

/// A message of the recording.
#[derive(Clone)]
struct Msg {
    topic: &'static str,
    ns: u64,
    data: Vec<u8>,
}

/// Topics: (name, type).
const TOPICS: [(&str, &str); 3] = [
    ("/robot_description", "std_msgs/msg/String"),
    ("/joint_states", "sensor_msgs/msg/JointState"),
    ("/pose_label", "std_msgs/msg/String"),
];

/// The probe poses (series label, joint vector) of the shipped simulated experiment.
fn poses() -> Vec<(String, [f64; 6])> {
    let text = std::fs::read_to_string(root().join("configs/data/ur10e-probe.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let mut q = [0.0; 6];
            for (j, name) in JOINTS.iter().enumerate() {
                let c = header.iter().position(|h| h == name).unwrap();
                q[j] = f[c].parse().unwrap();
            }
            (f[0].to_string(), q)
        })
        .collect()
}

/// The whole recording in log-time order, with the URDF text `urdf` latched first (if any).
fn recording(urdf: Option<&str>) -> Vec<Msg> {
    let poses = poses();
    let mut out = Vec::new();
    if let Some(u) = urdf {
        out.push(Msg {
            topic: "/robot_description",
            ns: T0,
            data: string_msg(u),
        });
    }
    let mut seed = 7u64;
    let mut noise = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) * NOISE
    };
    let period = DWELL + MOVE;
    let n = (poses.len() as f64 * period * RATE) as usize;
    let mut label = usize::MAX;
    for i in 0..n {
        let t = i as f64 / RATE;
        let ns = T0 + (t * 1e9).round() as u64;
        let k = ((t / period) as usize).min(poses.len() - 1);
        if k != label {
            label = k;
            out.push(Msg {
                topic: "/pose_label",
                ns,
                data: string_msg(&poses[k].0),
            });
        }
        let s = t - k as f64 * period;
        let a = poses[k].1;
        let b = poses[(k + 1).min(poses.len() - 1)].1;
        let h = if s <= DWELL {
            0.0
        } else {
            let u = (s - DWELL) / MOVE;
            u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        };
        let mut q = [0.0; 6];
        for j in 0..6 {
            q[j] = a[j] + h * (b[j] - a[j]) + noise();
        }
        out.push(Msg {
            topic: "/joint_states",
            ns,
            data: joint_state(ns, &q),
        });
    }
    out
}

fn write_mcap(path: &Path, msgs: &[Msg]) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(Some(32 * 1024))
        .compression(Some(mcap::Compression::Zstd))
        .create(f)
        .unwrap();
    let meta = BTreeMap::new();
    let mut ids = BTreeMap::new();
    for (topic, ty) in TOPICS {
        let s = w.add_schema(ty, "ros2msg", b"# (schema text)").unwrap();
        ids.insert(topic, w.add_channel(s, topic, "cdr", &meta).unwrap());
    }
    for (i, m) in msgs.iter().enumerate() {
        let h = MessageHeader {
            channel_id: ids[m.topic],
            sequence: i as u32,
            log_time: m.ns,
            publish_time: m.ns,
        };
        w.write_to_known_channel(&h, &m.data).unwrap();
    }
    w.finish().unwrap();
}

/// rosbag2's sqlite3 schema (Iron and later: `type_description_hash`; older releases lack it).
const DB3_SCHEMA: &str = "
CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
  serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
  type_description_hash TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
  timestamp INTEGER NOT NULL, data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
INSERT INTO schema VALUES (4, 'jazzy');
";

fn write_db3(path: &Path, msgs: &[Msg]) {
    let mut db = rusqlite::Connection::open(path).unwrap();
    db.execute_batch(DB3_SCHEMA).unwrap();
    let tx = db.transaction().unwrap();
    for (i, (topic, ty)) in TOPICS.iter().enumerate() {
        // Topic ids in another order than the MCAP channels.
        tx.execute(
            "INSERT INTO topics VALUES (?1, ?2, ?3, 'cdr', '', '')",
            rusqlite::params![10 - i as i64, topic, ty],
        )
        .unwrap();
    }
    for m in msgs {
        let id = 10 - TOPICS.iter().position(|(t, _)| *t == m.topic).unwrap() as i64;
        tx.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
            rusqlite::params![id, m.ns as i64, m.data],
        )
        .unwrap();
    }
    tx.commit().unwrap();
}

/// A bag directory of `msgs` split into 3 files (cuts inside dwells) of the given storage.
fn write_bag(dir: &Path, msgs: &[Msg], storage: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let n = msgs.len();
    let cuts = [0, n / 3 + 17, 2 * n / 3 + 5, n];
    let ext = if storage == "sqlite3" { "db3" } else { "mcap" };
    let mut meta = format!(
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: {storage}\n  relative_file_paths:\n"
    );
    for k in 0..3 {
        let name = format!("bag_{k}.{ext}");
        let part = &msgs[cuts[k]..cuts[k + 1]];
        if ext == "db3" {
            write_db3(&dir.join(&name), part);
        } else {
            write_mcap(&dir.join(&name), part);
        }
        meta.push_str(&format!("    - {name}\n"));
    }
    meta.push_str(&format!("  message_count: {n}\n"));
    std::fs::write(dir.join("metadata.yaml"), meta).unwrap();
}

/// The recording in all four forms: (file name in `dir`, description).
fn write_all(dir: &Path, msgs: &[Msg]) -> [&'static str; 4] {
    write_mcap(&dir.join("whole.mcap"), msgs);
    write_db3(&dir.join("whole.db3"), msgs);
    write_bag(&dir.join("bag_mcap"), msgs, "mcap");
    write_bag(&dir.join("bag_db3"), msgs, "sqlite3");
    ["whole.mcap", "whole.db3", "bag_mcap", "bag_db3"]
}

fn names() -> Vec<String> {
    JOINTS.iter().map(|s| s.to_string()).collect()
}

fn run_config(dir: &Path, name: &str, robot: &str, file: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            "robot: {robot}\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\n\
             parameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  \
             - {{name: s, type: probe-point, file: {file}, label_topic: /pose_label}}\n\
             solver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n"
        ),
    )
    .unwrap();
    p
}

fn copy_robots(dir: &Path) {
    for f in ["ur10e.dh.yaml", "ur10e.urdf"] {
        std::fs::copy(root().join("robots").join(f), dir.join(f)).unwrap();
    }
}

/// Must-show of issue 15: a bag directory split into 3 files, and the same data as `.db3`
/// (single file and a 3-file sqlite3 bag), give the same poses and the same calibration as the
/// single-file MCAP to 1e-12.
#[test]
fn mcap_split_bag_and_db3_give_the_same_poses_and_calibration() {
    let dir = tempfile::tempdir().unwrap();
    copy_robots(dir.path());
    let msgs = recording(None);
    let forms = write_all(dir.path(), &msgs);
    let truth = poses();

    // The dwells, straight from the reader.
    let opts = DwellOptions::default();
    let dwells: Vec<_> = forms
        .iter()
        .map(|f| {
            let p = dir.path().join(f);
            let files = kincal::data::bag::recording_files(&p).unwrap();
            read_dwells_files(
                f,
                &files,
                "/joint_states",
                &names(),
                &opts,
                Some("/pose_label"),
                false,
            )
            .unwrap()
        })
        .collect();
    assert_eq!(dwells[0].dwells.len(), truth.len());
    for (k, d) in dwells[0].dwells.iter().enumerate() {
        assert_eq!(d.label.as_deref(), Some(truth[k].0.as_str()), "dwell {k}");
        for j in 0..6 {
            assert!((d.q[j] - truth[k].1[j]).abs() < 1e-6, "dwell {k} joint {j}");
        }
    }
    for (f, imp) in forms.iter().zip(&dwells).skip(1) {
        assert_eq!(imp.messages, dwells[0].messages, "{f}");
        assert_eq!(imp.dwells, dwells[0].dwells, "{f}");
    }
    // A single `.db3` through `read_dwells` (by its magic bytes, whatever the extension).
    let renamed = dir.path().join("whole.bin");
    std::fs::copy(dir.path().join("whole.db3"), &renamed).unwrap();
    let r = read_dwells(
        &renamed,
        "/joint_states",
        &names(),
        &opts,
        Some("/pose_label"),
        false,
    )
    .unwrap();
    assert_eq!(r.dwells, dwells[0].dwells);

    // Through run configs: the same poses and the same calibration.
    let mut results = Vec::new();
    for f in forms {
        let cfg = run_config(
            dir.path(),
            &format!("{}.yaml", f.replace('.', "_")),
            "{dh: ur10e.dh.yaml}",
            f,
        );
        let run = kincal::calibrate::prepare(&cfg, None).unwrap();
        let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
        results.push((
            run.problem.instances[0].q.clone(),
            out.x,
            run.source_time_ns,
        ));
    }
    let (q0, x0, t0) = &results[0];
    assert_eq!(q0.len(), truth.len());
    assert!(t0.is_some());
    for (f, (q, x, t)) in forms.iter().zip(&results).skip(1) {
        assert_eq!(q, q0, "{f}: poses");
        assert_eq!(t, t0, "{f}: result.mcap time");
        assert_eq!(x.len(), x0.len());
        for (i, (a, b)) in x.iter().zip(x0).enumerate() {
            assert!((a - b).abs() <= 1e-12, "{f}: parameter {i}: {a} vs {b}");
        }
    }
    // The calibration moved the model (so equal results are not trivially equal starts).
    let moved = results[0]
        .1
        .iter()
        .zip(
            kincal::calibrate::prepare(&dir.path().join("whole_mcap.yaml"), None)
                .unwrap()
                .problem
                .model
                .params
                .nominals(),
        )
        .any(|(a, b)| (a - b).abs() > 1e-6);
    assert!(moved);
}

/// `robot: {from_bag: /robot_description}` takes the URDF from the recording (MCAP, bag
/// directory, `.db3`): the same model and poses as `robot: {urdf: ur10e.urdf}`; `base`/`tip`
/// apply as with `urdf:`; an absent topic is an error naming it.
#[test]
fn robot_description_is_taken_from_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    copy_robots(dir.path());
    let urdf = std::fs::read_to_string(dir.path().join("ur10e.urdf")).unwrap();
    let forms = write_all(dir.path(), &recording(Some(&urdf)));
    let reference = kincal::calibrate::prepare(
        &run_config(dir.path(), "ref.yaml", "{urdf: ur10e.urdf}", "whole.mcap"),
        None,
    )
    .unwrap();
    let nominal = reference.problem.model.params.nominals();
    for f in forms {
        let name = format!("bag_{}.yaml", f.replace('.', "_"));
        let run = kincal::calibrate::prepare(
            &run_config(dir.path(), &name, "{from_bag: /robot_description}", f),
            None,
        )
        .unwrap();
        assert_eq!(
            run.problem.model.joint_names,
            reference.problem.model.joint_names
        );
        assert_eq!(run.problem.model.params.nominals(), nominal, "{f}");
        assert_eq!(
            run.problem.instances[0].q, reference.problem.instances[0].q,
            "{f}"
        );
        match &run.robot {
            kincal::calibrate::RobotSource::Urdf(src) => {
                assert_eq!(
                    src.text, urdf,
                    "{f}: the URDF text kept for calibrated.urdf"
                )
            }
            _ => panic!("{f}: not a URDF robot"),
        }
    }
    // base/tip as with `urdf:`; an explicit `bag:`.
    let run = kincal::calibrate::prepare(
        &run_config(
            dir.path(),
            "tip.yaml",
            "{from_bag: /robot_description, bag: bag_db3, base: base_link, tip: flange}",
            "whole.mcap",
        ),
        None,
    )
    .unwrap();
    let r2 = kincal::calibrate::prepare(
        &run_config(
            dir.path(),
            "tip_ref.yaml",
            "{urdf: ur10e.urdf, base: base_link, tip: flange}",
            "whole.mcap",
        ),
        None,
    )
    .unwrap();
    let tip_joints = |r: &kincal::calibrate::Run| match &r.robot {
        kincal::calibrate::RobotSource::Urdf(src) => (src.tip_fixed.clone(), src.chain.tip),
        _ => panic!("not a URDF robot"),
    };
    assert_eq!(tip_joints(&run), tip_joints(&r2));
    assert_eq!(tip_joints(&run).0, ["wrist_3_flange_joint"]);
    assert_eq!(tip_joints(&reference).0.len(), 2);

    // A recording without the topic: the error names the topic and the recording.
    let bare = tempfile::tempdir().unwrap();
    copy_robots(bare.path());
    write_db3(&bare.path().join("bare.db3"), &recording(None));
    let e = kincal::calibrate::prepare(
        &run_config(
            bare.path(),
            "c.yaml",
            "{from_bag: /robot_description}",
            "bare.db3",
        ),
        None,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("`/robot_description` has no messages")
            && e.contains("bare.db3")
            && e.contains("c.yaml"),
        "{e}"
    );
    rusqlite::Connection::open(bare.path().join("bare.db3"))
        .unwrap()
        .execute("DELETE FROM topics WHERE name = '/robot_description'", [])
        .unwrap();
    let e = kincal::calibrate::prepare(&bare.path().join("c.yaml"), None)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("`/robot_description` not found") && e.contains("bare.db3"),
        "{e}"
    );
    assert!(e.contains("/joint_states"), "lists the topics present: {e}");
    // A CSV-only config has no recording to take it from.
    std::fs::copy(
        root().join("configs/data/ur10e-probe.csv"),
        bare.path().join("p.csv"),
    )
    .unwrap();
    let e = kincal::calibrate::prepare(
        &run_config(
            bare.path(),
            "csv.yaml",
            "{from_bag: /robot_description}",
            "p.csv",
        ),
        None,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("robot.from_bag") && e.contains("bag:"), "{e}");
    // `from_bag` with `urdf` is refused.
    let e = kincal::calibrate::prepare(
        &run_config(
            bare.path(),
            "both.yaml",
            "{from_bag: /robot_description, urdf: ur10e.urdf}",
            "bare.db3",
        ),
        None,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("robot.from_bag"), "{e}");
}

fn db3_err(path: &Path) -> String {
    read_dwells(
        path,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
        false,
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default()
}

/// Hostile `.db3` files: truncated, garbage after the magic, flipped bytes, missing tables or
/// columns, oversized or NULL payloads: errors naming the file (or, for a harmless flip, a
/// result), never a panic.
#[test]
fn hostile_db3_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.db3");
    let msgs = recording(None);
    write_db3(&good, &msgs[..2000]);
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.path().join("bad.db3");
    let name = bad.display().to_string();

    // Truncated anywhere (past the magic): an error naming the file.
    for cut in [
        16,
        60,
        100,
        1000,
        4096,
        5000,
        bytes.len() / 3,
        bytes.len() / 2,
        bytes.len() - 4096,
        bytes.len() - 1,
    ] {
        std::fs::write(&bad, &bytes[..cut]).unwrap();
        let e = db3_err(&bad);
        assert!(e.contains(&name), "cut at {cut}: `{e}`");
    }
    // Garbage after the magic.
    let mut garbage = b"SQLite format 3\0".to_vec();
    garbage.extend((0..20000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8));
    std::fs::write(&bad, &garbage).unwrap();
    let e = db3_err(&bad);
    assert!(e.contains(&name) && e.contains(".db3"), "{e}");
    // Flipped bytes: an error naming the file, or a result (a flip in unused space) — no panic.
    let mut errors = 0;
    for k in 0..60 {
        let mut b = bytes.clone();
        let at = 100 + (k * 7919 * 13) % (b.len() - 100);
        b[at] ^= 0x5a;
        std::fs::write(&bad, &b).unwrap();
        if let Err(e) = read_dwells(
            &bad,
            "/joint_states",
            &names(),
            &DwellOptions::default(),
            None,
            false,
        ) {
            assert!(e.to_string().contains(&name), "flip at {at}: {e}");
            errors += 1;
        }
    }
    assert!(errors > 0);

    let make = |sql: &str| {
        let _ = std::fs::remove_file(&bad);
        let db = rusqlite::Connection::open(&bad).unwrap();
        db.execute_batch(sql).unwrap();
        drop(db);
        db3_err(&bad)
    };
    // Missing tables / columns.
    let e = make(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT);",
    );
    assert!(
        e.contains(&name) && e.contains("no table `messages`"),
        "{e}"
    );
    let e = make("CREATE TABLE other(x);");
    assert!(e.contains(&name) && e.contains("no table `topics`"), "{e}");
    let e = make(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT);
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, data BLOB);",
    );
    assert!(e.contains("no column `timestamp`"), "{e}");
    // Oversized, NULL and non-blob payloads, a negative timestamp; a topic of another type.
    let tables = "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT);
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB);
         INSERT INTO topics VALUES (1, '/joint_states', 'sensor_msgs/msg/JointState', 'cdr');";
    let big = kincal::data::db3::MAX_MESSAGE_BYTES + 1;
    let e = make(&format!(
        "{tables} INSERT INTO messages VALUES (5, 1, 10, zeroblob({big}));"
    ));
    assert!(
        e.contains(&name) && e.contains("message id 5") && e.contains("limit"),
        "{e}"
    );
    let e = make(&format!(
        "{tables} INSERT INTO messages VALUES (6, 1, 10, NULL);"
    ));
    assert!(e.contains("message id 6") && e.contains("NULL"), "{e}");
    let e = make(&format!(
        "{tables} INSERT INTO messages VALUES (7, 1, 10, 42);"
    ));
    assert!(
        e.contains("message id 7") && e.contains("not a blob"),
        "{e}"
    );
    let e = make(&format!(
        "{tables} INSERT INTO messages VALUES (8, 1, -3, x'00010000');"
    ));
    assert!(e.contains("message id 8") && e.contains("timestamp"), "{e}");
    let e = make(&format!(
        "{tables} INSERT INTO messages VALUES (9, 1, 10, x'0001');"
    ));
    assert!(e.contains(&name) && e.contains("cannot decode"), "{e}");
    let e = make(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT);
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB);
         INSERT INTO topics VALUES (1, '/joint_states', 'std_msgs/msg/String', 'cdr');",
    );
    assert!(
        e.contains("std_msgs/msg/String") && e.contains("JointState"),
        "{e}"
    );
    let e = make(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT);
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB);",
    );
    assert!(e.contains(&name) && e.contains("not found"), "{e}");
}

/// A sqlite3 bag whose `.db3` is on a read-only medium reads (opened immutable, no journal
/// files created beside it).
#[cfg(unix)]
#[test]
fn db3_in_a_read_only_directory_reads_without_writing() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let ro = dir.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    let msgs = recording(None);
    write_db3(&ro.join("s.db3"), &msgs[..3000]);
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    let r = read_dwells(
        &ro.join("s.db3"),
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
        false,
    );
    let listing: Vec<_> = std::fs::read_dir(&ro)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
    let r = r.unwrap();
    assert!(r.dwells.len() >= 20, "{}", r.dwells.len());
    assert_eq!(listing.len(), 1, "{listing:?}");
}

/// Regression (issue 23): a data `file:` that is a directory without `metadata.yaml` was read
/// as a CSV ("Is a directory"); it is refused naming the directory and the missing
/// `metadata.yaml`, as data and as the recording of `robot: {from_bag: ...}`.
#[test]
fn a_directory_without_metadata_is_named_with_the_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    copy_robots(dir.path());
    std::fs::create_dir(dir.path().join("session")).unwrap();
    std::fs::write(dir.path().join("session/part_0.mcap"), b"").unwrap();
    for (name, robot) in [
        ("data.yaml", "{dh: ur10e.dh.yaml}"),
        ("from_bag.yaml", "{from_bag: /robot_description}"),
    ] {
        let cfg = run_config(dir.path(), name, robot, "session");
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
            .arg("check")
            .arg(&cfg)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(
            err.contains("session: a directory without metadata.yaml")
                && err.contains("session/metadata.yaml")
                && !err.contains("Is a directory"),
            "{name}: {err}"
        );
    }
}
