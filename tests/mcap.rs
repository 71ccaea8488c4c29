//! Integration tests of `kincal::data::mcap`: synthetic recordings written here with the mcap
//! crate's writer (hand-encoded CDR, independent of the importer), error cases, the shared ROS 2
//! recording (reported ignored when absent) and the result MCAP.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use kincal::data::mcap::{
    DwellOptions, McapError, SeriesPoints, cluster_series, read_dwells, write_result_mcap,
};
use mcap::records::MessageHeader;

const DH_NAMES: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];
/// Publishing order of the synthetic driver: `PUBLISH[k]` is the DH index of published joint k.
const PUBLISH: [usize; 6] = [4, 0, 2, 5, 1, 3];

fn names() -> Vec<String> {
    DH_NAMES.iter().map(|s| s.to_string()).collect()
}

// ----- a small independent CDR encoder -----

struct CdrOut {
    buf: Vec<u8>,
    le: bool,
}

impl CdrOut {
    fn new(le: bool) -> Self {
        CdrOut {
            buf: vec![0, if le { 1 } else { 0 }, 0, 0],
            le,
        }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        let b = if self.le {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        };
        self.buf.extend_from_slice(&b);
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        let b = if self.le {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        };
        self.buf.extend_from_slice(&b);
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    fn f64s(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        for &x in v {
            self.f64(x);
        }
    }
}

fn joint_state_cdr(
    stamp_ns: u64,
    names: &[&str],
    pos: &[f64],
    vel: &[f64],
    eff: &[f64],
) -> Vec<u8> {
    let mut c = CdrOut::new(true);
    c.u32((stamp_ns / 1_000_000_000) as u32);
    c.u32((stamp_ns % 1_000_000_000) as u32);
    c.string("base_link");
    c.u32(names.len() as u32);
    for n in names {
        c.string(n);
    }
    c.f64s(pos);
    c.f64s(vel);
    c.f64s(eff);
    c.buf
}

fn string_cdr(s: &str) -> Vec<u8> {
    let mut c = CdrOut::new(true);
    c.string(s);
    c.buf
}

fn int32_cdr(v: i32) -> Vec<u8> {
    let mut c = CdrOut::new(true);
    c.u32(v as u32);
    c.buf
}

// ----- the synthetic session -----

/// Dwell poses (DH order, rad).
fn poses() -> [[f64; 6]; 3] {
    [
        [0.8, -2.5, 3.9, -0.45, -0.6, -2.0],
        [0.5, -2.2, 3.5, -0.9, -1.1, 0.7],
        [1.1, -2.7, 4.2, 0.2, -0.4, 1.5],
    ]
}

/// (start, end) of each true dwell, s after the first message.
const DWELLS: [(f64, f64); 3] = [(0.0, 1.5), (2.5, 4.5), (5.7, 6.9)];
const T0: u64 = 1_700_000_000_000_000_000;
const RATE: f64 = 125.0;
const NOISE: f64 = 2e-6;

/// Deterministic pseudo-random numbers in [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// Joint vector at time t (s): dwells joined by quintic moves, the last dwell followed by a move
/// back to the first pose that runs to the end of the recording.
fn trajectory(t: f64) -> [f64; 6] {
    let p = poses();
    let targets = [p[0], p[1], p[2], p[0]];
    let ends = [DWELLS[0].1, DWELLS[1].1, DWELLS[2].1];
    let starts = [DWELLS[1].0, DWELLS[2].0, DWELLS[2].1 + 1.0];
    for k in 0..3 {
        if t <= ends[k] && (k == 0 || t >= starts[k - 1]) {
            return targets[k];
        }
        if t > ends[k] && t < starts[k] {
            let s = (t - ends[k]) / (starts[k] - ends[k]);
            let h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
            let mut q = [0.0; 6];
            for j in 0..6 {
                q[j] = targets[k][j] + h * (targets[k + 1][j] - targets[k][j]);
            }
            return q;
        }
    }
    targets[3]
}

const DURATION: f64 = 7.6;

#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    Cdr,
    Json,
}

#[derive(Clone, Copy)]
enum Labels {
    None,
    String,
    Int32,
}

struct Fixture {
    encoding: Encoding,
    labels: Labels,
    /// Message index whose position array loses its last value.
    short_position_at: Option<usize>,
    compression: bool,
}

impl Default for Fixture {
    fn default() -> Self {
        Fixture {
            encoding: Encoding::Cdr,
            labels: Labels::None,
            short_position_at: None,
            compression: true,
        }
    }
}

fn write_fixture(path: &Path, fx: &Fixture, traj: &dyn Fn(f64) -> [f64; 6], duration: f64) {
    write_fixture_part(path, fx, traj, duration, 0..usize::MAX);
}

/// The messages with index in `part` of the recording [`write_fixture`] writes (one file of a
/// split bag).
fn write_fixture_part(
    path: &Path,
    fx: &Fixture,
    traj: &dyn Fn(f64) -> [f64; 6],
    duration: f64,
    part: std::ops::Range<usize>,
) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let opts = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(Some(16 * 1024))
        .compression(if fx.compression {
            Some(mcap::Compression::Zstd)
        } else {
            None
        });
    let mut w = opts.create(f).unwrap();
    let meta = BTreeMap::new();
    let joints = match fx.encoding {
        Encoding::Cdr => {
            let s = w
                .add_schema("sensor_msgs/msg/JointState", "ros2msg", b"# (schema text)")
                .unwrap();
            w.add_channel(s, "/joint_states", "cdr", &meta).unwrap()
        }
        Encoding::Json => {
            let s = w
                .add_schema(
                    "sensor_msgs/msg/JointState",
                    "jsonschema",
                    br#"{"type":"object"}"#,
                )
                .unwrap();
            w.add_channel(s, "/joint_states", "json", &meta).unwrap()
        }
    };
    let text_schema = w
        .add_schema("std_msgs/msg/String", "ros2msg", b"string data")
        .unwrap();
    let rosout = w
        .add_channel(text_schema, "/rosout_text", "cdr", &meta)
        .unwrap();
    let label = match fx.labels {
        Labels::None => None,
        Labels::String => Some(
            w.add_channel(text_schema, "/pose_label", "cdr", &meta)
                .unwrap(),
        ),
        Labels::Int32 => {
            let s = w
                .add_schema("std_msgs/msg/Int32", "ros2msg", b"int32 data")
                .unwrap();
            Some(w.add_channel(s, "/pose_label", "cdr", &meta).unwrap())
        }
    };
    let mut rng = Lcg(42);
    let n = (duration * RATE) as usize;
    let publish_names: Vec<&str> = PUBLISH.iter().map(|&k| DH_NAMES[k]).collect();
    let mut next_label = 0;
    for i in 0..n {
        let t = i as f64 / RATE;
        let ns = T0 + (t * 1e9).round() as u64;
        if !part.contains(&i) {
            // The noise of the skipped message, so every part continues the same sequence.
            for _ in 0..6 {
                rng.next();
            }
            if label.is_some() && next_label < 3 && t >= (DWELLS[next_label].0 - 0.3).max(0.0) {
                next_label += 1;
            }
            continue;
        }
        // A label 0.3 s before each dwell starts (the first at the first message).
        if let Some(ch) = label
            && next_label < 3
            && t >= (DWELLS[next_label].0 - 0.3).max(0.0)
        {
            let data = match fx.labels {
                Labels::Int32 => int32_cdr(10 + next_label as i32),
                _ => string_cdr(&format!("point-{next_label}")),
            };
            let h = MessageHeader {
                channel_id: ch,
                sequence: next_label as u32,
                log_time: ns,
                publish_time: ns,
            };
            w.write_to_known_channel(&h, &data).unwrap();
            next_label += 1;
        }
        let q = traj(t);
        let mut pos: Vec<f64> = PUBLISH.iter().map(|&k| q[k] + NOISE * rng.next()).collect();
        if fx.short_position_at == Some(i) {
            pos.pop();
        }
        let vel = vec![0.0; 6];
        let data = match fx.encoding {
            Encoding::Cdr => joint_state_cdr(ns, &publish_names, &pos, &vel, &[]),
            Encoding::Json => serde_json::to_vec(&serde_json::json!({
                "header": {"stamp": {"sec": ns / 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": ""},
                "name": publish_names, "position": pos, "velocity": vel, "effort": []
            }))
            .unwrap(),
        };
        let h = MessageHeader {
            channel_id: joints,
            sequence: i as u32,
            log_time: ns,
            publish_time: ns,
        };
        w.write_to_known_channel(&h, &data).unwrap();
        if i % 12 == 0 {
            let data = string_cdr(&format!("log line {i}"));
            let h = MessageHeader {
                channel_id: rosout,
                sequence: i as u32,
                log_time: ns,
                publish_time: ns,
            };
            w.write_to_known_channel(&h, &data).unwrap();
        }
    }
    w.finish().unwrap();
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn fixture(dir: &Path, name: &str, fx: &Fixture) -> PathBuf {
    let p = dir.join(name);
    write_fixture(&p, fx, &trajectory, DURATION);
    p
}

fn check_three_dwells(path: &Path, label_topic: Option<&str>) -> Vec<Option<String>> {
    let imp = read_dwells(
        path,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        label_topic,
        false,
    )
    .unwrap();
    assert_eq!(imp.topic, "/joint_states");
    assert_eq!(imp.messages, (DURATION * RATE) as u64);
    assert_eq!(imp.dwells.len(), 3, "{:?}", imp.dwells);
    let base = T0 as f64 * 1e-9;
    for (k, d) in imp.dwells.iter().enumerate() {
        let (s, e) = DWELLS[k];
        // The speed window (±50 ms) and the slow ends of the quintic moves shift the detected
        // boundaries inwards by a few tens of ms.
        assert!(
            (d.start - base - s).abs() < 0.12,
            "dwell {k} start {}",
            d.start - base
        );
        assert!(
            (d.end - base - e).abs() < 0.12,
            "dwell {k} end {}",
            d.end - base
        );
        let expected_samples = ((d.end - d.start - 2.0 * 0.1) * RATE).round() as i64;
        assert!(
            (d.samples as i64 - expected_samples).abs() <= 2,
            "dwell {k}: {} samples",
            d.samples
        );
        for j in 0..6 {
            let err = (d.q[j] - poses()[k][j]).abs();
            assert!(err < 1e-6, "dwell {k} joint {j}: error {err}");
        }
    }
    imp.dwells.iter().map(|d| d.label.clone()).collect()
}

#[test]
fn cdr_recording_with_shuffled_joints_gives_three_dwells() {
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let labels = check_three_dwells(&p, None);
    assert_eq!(labels, vec![None, None, None]);
}

#[test]
fn uncompressed_chunks_read_the_same() {
    let dir = tmp();
    let p = fixture(
        dir.path(),
        "s.mcap",
        &Fixture {
            compression: false,
            ..Default::default()
        },
    );
    check_three_dwells(&p, None);
}

#[test]
fn json_recording_gives_three_dwells() {
    let dir = tmp();
    let p = fixture(
        dir.path(),
        "j.mcap",
        &Fixture {
            encoding: Encoding::Json,
            ..Default::default()
        },
    );
    check_three_dwells(&p, None);
}

#[test]
fn string_labels_are_attached_to_dwells() {
    let dir = tmp();
    let p = fixture(
        dir.path(),
        "l.mcap",
        &Fixture {
            labels: Labels::String,
            ..Default::default()
        },
    );
    let labels = check_three_dwells(&p, Some("/pose_label"));
    assert_eq!(
        labels,
        vec![
            Some("point-0".into()),
            Some("point-1".into()),
            Some("point-2".into())
        ]
    );
}

#[test]
fn int32_labels_are_attached_to_dwells() {
    let dir = tmp();
    let p = fixture(
        dir.path(),
        "l.mcap",
        &Fixture {
            labels: Labels::Int32,
            ..Default::default()
        },
    );
    let labels = check_three_dwells(&p, Some("/pose_label"));
    assert_eq!(
        labels,
        vec![Some("10".into()), Some("11".into()), Some("12".into())]
    );
}

fn err_of(
    path: &Path,
    topic: &str,
    joints: &[String],
    opts: &DwellOptions,
    label: Option<&str>,
) -> (McapError, String) {
    let e = read_dwells(path, topic, joints, opts, label, false).expect_err("must fail");
    let msg = e.to_string();
    eprintln!("error: {msg}");
    assert!(
        msg.contains(&path.display().to_string()),
        "message does not name the file: {msg}"
    );
    (e, msg)
}

#[test]
fn truncated_file_is_an_error_at_every_cut() {
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.mcap");
    for frac in [0.1, 0.5, 0.9, 0.999] {
        let n = (bytes.len() as f64 * frac) as usize;
        std::fs::write(&cut, &bytes[..n]).unwrap();
        let (e, msg) = err_of(
            &cut,
            "/joint_states",
            &names(),
            &DwellOptions::default(),
            None,
        );
        assert!(
            matches!(e, McapError::Truncated { .. }),
            "cut at {n}: {msg}"
        );
        assert!(msg.contains("truncated"), "{msg}");
    }
    // Only the magic.
    std::fs::write(&cut, &bytes[..8]).unwrap();
    let (e, _) = err_of(
        &cut,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
    );
    assert!(matches!(e, McapError::Truncated { .. }));
}

#[test]
fn non_mcap_files_are_rejected() {
    let dir = tmp();
    for (name, content) in [
        ("a.csv", &b"q1,q2\n0.1,0.2\n"[..]),
        ("empty.mcap", &b""[..]),
        ("short.mcap", &b"\x89MC"[..]),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, content).unwrap();
        let (e, msg) = err_of(
            &p,
            "/joint_states",
            &names(),
            &DwellOptions::default(),
            None,
        );
        assert!(matches!(e, McapError::NotMcap { .. }), "{msg}");
        assert!(msg.contains("not an MCAP file"), "{msg}");
    }
    let (e, msg) = err_of(
        Path::new("/nonexistent/x.mcap"),
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
    );
    assert!(matches!(e, McapError::Io { .. }), "{msg}");
}

#[test]
fn mismatched_array_lengths_name_the_message() {
    let dir = tmp();
    let p = fixture(
        dir.path(),
        "m.mcap",
        &Fixture {
            short_position_at: Some(300),
            ..Default::default()
        },
    );
    let (e, msg) = err_of(
        &p,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
    );
    match e {
        McapError::LengthMismatch {
            index,
            len,
            names,
            ref field,
            time,
            ..
        } => {
            assert_eq!((index, len, names, field.as_str()), (300, 5, 6, "position"));
            assert!((time - (T0 as f64 * 1e-9 + 300.0 / RATE)).abs() < 1e-6);
        }
        other => panic!("{other}"),
    }
    assert!(
        msg.contains("message 300") && msg.contains("`position` has 5 values"),
        "{msg}"
    );
}

#[test]
fn missing_joint_is_named() {
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let mut joints = names();
    joints.push("gripper_joint".into());
    let (e, msg) = err_of(&p, "/joint_states", &joints, &DwellOptions::default(), None);
    assert!(
        matches!(e, McapError::MissingJoint { ref joint, index: 0, .. } if joint == "gripper_joint"),
        "{msg}"
    );
    assert!(
        msg.contains("`gripper_joint`") && msg.contains("`wrist_2_joint`"),
        "{msg}"
    );
}

#[test]
fn topic_not_found_lists_the_topics() {
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let (e, msg) = err_of(&p, "/joint_state", &names(), &DwellOptions::default(), None);
    assert!(matches!(e, McapError::TopicNotFound { .. }), "{msg}");
    assert!(
        msg.contains("`/joint_state`")
            && msg.contains("`/joint_states`")
            && msg.contains("`/rosout_text`"),
        "{msg}"
    );
    // A missing label topic too.
    let (e, msg) = err_of(
        &p,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        Some("/labels"),
    );
    assert!(
        matches!(e, McapError::TopicNotFound { ref topic, .. } if topic == "/labels"),
        "{msg}"
    );
}

#[test]
fn rosout_text_works_as_a_string_label_topic() {
    // `/rosout_text` is a std_msgs/msg/String topic, so it is a valid (if odd) label topic.
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let imp = read_dwells(
        &p,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        Some("/rosout_text"),
        false,
    )
    .unwrap();
    assert_eq!(imp.dwells.len(), 3);
    assert!(imp.dwells.iter().all(|d| {
        d.label
            .as_deref()
            .is_some_and(|l| l.starts_with("log line "))
    }));
}

#[test]
fn unsupported_encoding_and_schema_are_named() {
    let dir = tmp();
    let p = dir.path().join("proto.mcap");
    {
        let mut w =
            mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
        let s = w
            .add_schema("sensor_msgs.JointState", "protobuf", b"")
            .unwrap();
        let c = w
            .add_channel(s, "/joint_states", "protobuf", &BTreeMap::new())
            .unwrap();
        let h = MessageHeader {
            channel_id: c,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&h, b"\x01\x02").unwrap();
        w.finish().unwrap();
    }
    let (e, msg) = err_of(
        &p,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
    );
    assert!(matches!(e, McapError::UnsupportedEncoding { .. }), "{msg}");
    assert!(
        msg.contains("`protobuf`") && msg.contains("/joint_states"),
        "{msg}"
    );

    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let (e, msg) = err_of(&p, "/rosout_text", &names(), &DwellOptions::default(), None);
    assert!(matches!(e, McapError::UnexpectedSchema { .. }), "{msg}");
    assert!(
        msg.contains("std_msgs/msg/String") && msg.contains("sensor_msgs/msg/JointState"),
        "{msg}"
    );
}

#[test]
fn no_dwell_error_says_which_threshold_to_relax() {
    let dir = tmp();
    let p = dir.path().join("moving.mcap");
    // Always moving: joint 0 at 0.05 rad/s, with a slower 0.02 rad/s stretch in the middle.
    let traj = |t: f64| {
        let mut q = poses()[0];
        q[0] += if t < 1.0 {
            0.05 * t
        } else if t < 2.0 {
            0.05 + 0.02 * (t - 1.0)
        } else {
            0.07 + 0.05 * (t - 2.0)
        };
        q
    };
    write_fixture(&p, &Fixture::default(), &traj, 3.0);
    let (e, msg) = err_of(
        &p,
        "/joint_states",
        &names(),
        &DwellOptions::default(),
        None,
    );
    match e {
        McapError::NoDwell {
            quietest_peak,
            longest_still,
            ..
        } => {
            assert!((quietest_peak - 0.02).abs() < 1e-3, "{quietest_peak}");
            assert_eq!(longest_still, 0.0);
        }
        other => panic!("{other}"),
    }
    assert!(
        msg.contains("speed_threshold = 0.01") && msg.contains("min_duration = 0.5"),
        "{msg}"
    );
    assert!(msg.contains("Raise speed_threshold above 2.0"), "{msg}");
    // Relaxing as advised finds the slow stretch.
    let opts = DwellOptions {
        speed_threshold: 0.025,
        ..Default::default()
    };
    let imp = read_dwells(&p, "/joint_states", &names(), &opts, None, false).unwrap();
    assert_eq!(imp.dwells.len(), 1);
    assert!((imp.dwells[0].q[0] - (poses()[0][0] + 0.06)).abs() < 2e-3);
}

#[test]
fn invalid_options_are_rejected() {
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    for opts in [
        DwellOptions {
            speed_threshold: 0.0,
            ..Default::default()
        },
        DwellOptions {
            min_duration: f64::NAN,
            ..Default::default()
        },
        DwellOptions {
            trim: 0.3,
            ..Default::default()
        },
    ] {
        let (e, _) = err_of(&p, "/joint_states", &names(), &opts, None);
        assert!(matches!(e, McapError::InvalidOptions { .. }));
    }
    let dup = vec!["elbow_joint".to_string(), "elbow_joint".to_string()];
    let (_, msg) = err_of(&p, "/joint_states", &dup, &DwellOptions::default(), None);
    assert!(msg.contains("`elbow_joint` is listed twice"), "{msg}");
}

#[test]
fn a_subset_of_joints_in_any_order_is_matched_by_name() {
    let dir = tmp();
    let p = fixture(dir.path(), "s.mcap", &Fixture::default());
    let joints = vec![
        "wrist_3_joint".to_string(),
        "shoulder_pan_joint".to_string(),
    ];
    let imp = read_dwells(
        &p,
        "/joint_states",
        &joints,
        &DwellOptions::default(),
        None,
        true,
    )
    .unwrap();
    assert_eq!(imp.dwells.len(), 3);
    for (k, d) in imp.dwells.iter().enumerate() {
        assert!((d.q[0] - poses()[k][5]).abs() < 1e-6 && (d.q[1] - poses()[k][0]).abs() < 1e-6);
    }
}

// ----- the shared ROS 2 recording -----

const UR10E_NOMINAL: &str = "
name: ur10e
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: shoulder_pan_joint, theta: 0, d: 180.7, a: 0, alpha: 90}
  - {name: shoulder_lift_joint, theta: 0, d: 0, a: -612.7, alpha: 0}
  - {name: elbow_joint, theta: 0, d: 0, a: -571.5, alpha: 0}
  - {name: wrist_1_joint, theta: 0, d: 174.1, a: 0, alpha: 90}
  - {name: wrist_2_joint, theta: 0, d: 119.8, a: 0, alpha: -90}
  - {name: wrist_3_joint, theta: 0, d: 116.5, a: 0, alpha: 0}
tool: {xyz: [2, -3, 150]}
";

#[derive(serde::Deserialize)]
struct Truth {
    series: Vec<usize>,
    q: Vec<Vec<f64>>,
    names: Vec<String>,
}

#[test]
#[cfg_attr(
    not(kincal_shared_ros2),
    ignore = "needs ../shared/data/ros2 beside the project"
)]
fn shared_ros2_recording_gives_36_dwells_matching_the_truth() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = root.join("../shared/data/ros2/ur10e-probe-session.mcap");
    let truth_path = root.join("../shared/data/ros2/ur10e-probe-session.mcap.truth.json");
    // ignored without the recording (build.rs); run anyway, its absence fails: never a silent pass
    assert!(
        path.is_file() && truth_path.is_file(),
        "{} or its truth file not found (reference data is not in a user's clone): this test cannot run",
        path.display()
    );
    let truth: Truth =
        serde_json::from_str(&std::fs::read_to_string(&truth_path).unwrap()).unwrap();
    let imp = read_dwells(
        &path,
        "/joint_states",
        &truth.names,
        &DwellOptions::default(),
        None,
        false,
    )
    .unwrap();
    assert_eq!(imp.dwells.len(), 36);
    assert_eq!(truth.q.len(), 36);
    let mut worst = 0.0f64;
    for (d, t) in imp.dwells.iter().zip(&truth.q) {
        for (a, b) in d.q.iter().zip(t) {
            worst = worst.max((a - b).abs());
        }
        assert!(d.end - d.start >= 0.5 && d.samples > 40, "{d:?}");
    }
    let durations: Vec<f64> = imp.dwells.iter().map(|d| d.end - d.start).collect();
    eprintln!(
        "shared recording: {} messages, 36 dwells of {:.2}-{:.2} s, max joint error {worst:.3e} rad",
        imp.messages,
        durations.iter().cloned().fold(f64::INFINITY, f64::min),
        durations.iter().cloned().fold(0.0, f64::max),
    );
    assert!(worst < 1e-5, "max joint error {worst}");

    let chain = kincal::model::DhModel::parse(UR10E_NOMINAL, "ur10e-nominal")
        .unwrap()
        .to_chain();
    assert_eq!(chain.joint_names(), truth.names);
    let points: Vec<[f64; 3]> = imp
        .dwells
        .iter()
        .map(|d| {
            let p = chain.tool_point(&d.q);
            [p.x, p.y, p.z]
        })
        .collect();
    let series = cluster_series(&points, 0.02);
    let mut sizes = vec![0; series.iter().max().unwrap() + 1];
    for &s in &series {
        sizes[s] += 1;
    }
    assert_eq!(sizes, vec![12, 12, 12]);
    assert_eq!(series, truth.series);
}

// ----- the result MCAP -----

#[test]
fn result_mcap_has_the_expected_channels_and_entities() {
    let dir = tmp();
    let out = dir.path().join("result.mcap");
    std::fs::write(&out, b"old content").unwrap();
    let series: Vec<SeriesPoints> = (0..3)
        .map(|i| SeriesPoints {
            name: format!("point-{i}"),
            nominal: (0..12)
                .map(|k| [0.7 + 0.1 * i as f64, 0.001 * k as f64, 0.05])
                .collect(),
            calibrated: (0..12)
                .map(|k| [0.7 + 0.1 * i as f64, 0.0001 * k as f64, 0.05])
                .collect(),
        })
        .collect();
    write_result_mcap(&out, &series).unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers,
        vec![std::ffi::OsString::from("result.mcap")],
        "temporary file left behind"
    );

    let bytes = std::fs::read(&out).unwrap();
    let mut by_topic = BTreeMap::new();
    for m in mcap::io::MessageReader::new(Cursor::new(&bytes)) {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        let _: serde_json::Value = serde_json::from_slice(&schema.data).expect("schema is JSON");
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        by_topic.insert(m.channel.topic.clone(), (schema.name.clone(), v));
    }
    assert_eq!(
        by_topic.keys().collect::<Vec<_>>(),
        ["/kincal/cloud", "/kincal/points"]
    );
    let (schema, scene) = &by_topic["/kincal/points"];
    assert_eq!(schema, "foxglove.SceneUpdate");
    let entities = scene["entities"].as_array().unwrap();
    assert_eq!(entities.len(), 4, "3 series and the legend");
    let legend = &entities[3];
    assert_eq!(legend["id"], "legend");
    let text = legend["texts"][0]["text"].as_str().unwrap();
    assert!(
        text.contains("nominal") && text.contains("calibrated"),
        "{text}"
    );
    for (i, e) in entities[..3].iter().enumerate() {
        // Spheres scaled to the spread: calibrated points 0.1 mm apart, RMS spread 0.345 mm.
        let d = e["spheres"][0]["size"]["x"].as_f64().unwrap();
        assert!(
            (d - 0.5 * 0.0001 * (143.0f64 / 12.0).sqrt()).abs() < 1e-12,
            "diameter {d}"
        );
        assert!(
            e["timestamp"]["sec"].as_u64().unwrap() > 1_600_000_000,
            "wall-clock time"
        );
        assert_eq!(e["id"], format!("point-{i}"));
        assert_eq!(e["frame_id"], "base_link");
        let spheres = e["spheres"].as_array().unwrap();
        assert_eq!(spheres.len(), 24);
        assert_eq!(
            spheres[13]["pose"]["position"]["y"].as_f64().unwrap(),
            0.0001
        );
        assert_ne!(
            spheres[0]["color"], spheres[12]["color"],
            "nominal and calibrated colours differ"
        );
    }
    let (schema, cloud) = &by_topic["/kincal/cloud"];
    assert_eq!(schema, "foxglove.PointCloud");
    assert_eq!(cloud["point_stride"], 32);
    let data = cloud["data"].as_str().unwrap();
    assert_eq!(
        data.len(),
        (72 * 32usize).div_ceil(3) * 4,
        "72 points of 32 bytes, base64"
    );
}

#[test]
fn result_mcap_failures_leave_nothing_behind() {
    let dir = tmp();
    let out = dir.path().join("result.mcap");
    std::fs::write(&out, b"previous result").unwrap();
    let bad = vec![SeriesPoints {
        name: "s".into(),
        nominal: vec![[0.0, f64::NAN, 0.0]],
        calibrated: vec![],
    }];
    let e = write_result_mcap(&out, &bad).unwrap_err();
    assert!(matches!(e, McapError::InvalidPoint { index: 0, .. }), "{e}");
    assert!(e.to_string().contains("result.mcap") && e.to_string().contains("series `s`"));
    assert_eq!(std::fs::read(&out).unwrap(), b"previous result");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    let e = write_result_mcap(&dir.path().join("missing/result.mcap"), &[]).unwrap_err();
    assert!(
        matches!(e, McapError::WriteIo { .. }) && e.to_string().contains("missing/result.mcap"),
        "{e}"
    );
}

/// A flipped byte is either reported or provably harmless (outside what the import uses, e.g.
/// in a message index or a chunk's time range): never a silently different result.
#[test]
fn flipped_bytes_are_errors_or_harmless() {
    let dir = tmp();
    let p = fixture(
        dir.path(),
        "s.mcap",
        &Fixture {
            compression: false,
            ..Default::default()
        },
    );
    let read = |p: &Path| {
        read_dwells(
            p,
            "/joint_states",
            &names(),
            &DwellOptions::default(),
            None,
            false,
        )
    };
    let good = read(&p).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let bad = dir.path().join("bad.mcap");
    let (mut crc_errors, mut other_errors, mut harmless) = (0, 0, 0);
    for k in 0..200 {
        let at = 8 + k * (bytes.len() - 16) / 200;
        let mut b = bytes.clone();
        b[at] ^= 0x10;
        std::fs::write(&bad, &b).unwrap();
        match read(&bad) {
            Ok(imp) => {
                assert_eq!(imp, good, "flip at byte {at} changed the result silently");
                harmless += 1;
            }
            Err(e) if e.to_string().contains("CRC") => crc_errors += 1,
            Err(_) => other_errors += 1,
        }
    }
    eprintln!("{crc_errors} CRC errors, {other_errors} other errors, {harmless} harmless");
    // Flips that make a message undecodable are reported by the decoder before the chunk ends.
    assert!(
        crc_errors >= 20 && other_errors >= 20,
        "{crc_errors} CRC errors, {other_errors} others"
    );
}

/// A rosbag2 directory split into 3 MCAP files (cuts inside the recording, one just after a
/// dwell starts) reads as the single file: the same dwells bit for bit, and a config whose
/// `file:` is the directory gives the same poses.
#[test]
fn split_bag_directory_reads_as_the_single_file() {
    let dir = tmp();
    let single = fixture(dir.path(), "whole.mcap", &Fixture::default());
    let bag = dir.path().join("bag");
    std::fs::create_dir(&bag).unwrap();
    let n = (DURATION * RATE) as usize;
    let cuts = [0, n / 3, 2 * n / 3, n];
    let mut meta = String::from(
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n  relative_file_paths:\n",
    );
    for k in 0..3 {
        let name = format!("bag_{k}.mcap");
        write_fixture_part(
            &bag.join(&name),
            &Fixture::default(),
            &trajectory,
            DURATION,
            cuts[k]..cuts[k + 1],
        );
        meta.push_str(&format!("    - {name}\n"));
    }
    std::fs::write(bag.join("metadata.yaml"), &meta).unwrap();
    let files = kincal::data::bag::bag_files(&bag).unwrap();
    assert_eq!(files.len(), 3);
    let opts = DwellOptions::default();
    let a = read_dwells(&single, "/joint_states", &names(), &opts, None, false).unwrap();
    let b = kincal::data::mcap::read_dwells_files(
        "bag",
        &files,
        "/joint_states",
        &names(),
        &opts,
        None,
        false,
    )
    .unwrap();
    assert_eq!(a.messages, b.messages);
    assert_eq!(a.dwells.len(), 3);
    assert_eq!(a.dwells.len(), b.dwells.len());
    for (x, y) in a.dwells.iter().zip(&b.dwells) {
        assert_eq!(x.q, y.q);
        assert_eq!((x.start, x.end, x.samples), (y.start, y.end, y.samples));
    }
    // Through a run config: `file:` the directory.
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    let cfg = |file: &str| {
        format!(
            "robot: {{dh: ur10e.dh.yaml}}\nunits: {{length: mm, angle: deg}}\ntool: {{xyz: [0, 0, 150]}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: s, type: probe-point, file: {file}, cluster_distance: 10}}\n"
        )
    };
    let poses = |file: &str| {
        let p = dir.path().join(format!("{}.yaml", file.replace('.', "_")));
        std::fs::write(&p, cfg(file)).unwrap();
        let run = kincal::calibrate::prepare(&p, None).unwrap();
        (run.problem.instances[0].q.clone(), run.source_time_ns)
    };
    let (whole, t_whole) = poses("whole.mcap");
    let (split, t_split) = poses("bag");
    assert_eq!(whole, split);
    // result.mcap's time: the end of the last dwell of the source recording.
    let last_end = a.dwells.last().unwrap().end;
    assert!(last_end > T0 as f64 * 1e-9 + 6.0);
    assert_eq!(t_whole, Some((last_end * 1e9).round() as u64));
    assert_eq!(t_whole, t_split);
    // Hostile metadata: a path out of the directory, other storage.
    std::fs::write(
        bag.join("metadata.yaml"),
        meta.replace("bag_0.mcap", "../whole.mcap"),
    )
    .unwrap();
    let e = kincal::data::bag::bag_files(&bag).unwrap_err().to_string();
    assert!(
        e.contains("metadata.yaml") && e.contains("relative_file_paths[0]"),
        "{e}"
    );
    std::fs::write(
        bag.join("metadata.yaml"),
        meta.replace("storage_identifier: mcap", "storage_identifier: rosbag_v2"),
    )
    .unwrap();
    let e = kincal::data::bag::bag_files(&bag).unwrap_err().to_string();
    assert!(
        e.contains("rosbag_v2") && e.contains("mcap and sqlite3"),
        "{e}"
    );
    std::fs::remove_file(bag.join("metadata.yaml")).unwrap();
    let e = kincal::data::bag::bag_files(&bag).unwrap_err().to_string();
    assert!(e.contains("without metadata.yaml"), "{e}");
}

/// `write_result_mcap_at` puts every message at the given log time (the source recording's),
/// and the file carries a `kincal` metadata record naming the colours.
#[test]
fn result_mcap_at_a_given_time_with_a_legend_record() {
    let dir = tmp();
    let out = dir.path().join("result.mcap");
    let series = vec![SeriesPoints {
        name: "p".into(),
        nominal: vec![[0.5, 0.0, 0.1], [0.51, 0.0, 0.1]],
        calibrated: vec![[0.5, 0.0, 0.1], [0.5, 0.001, 0.1]],
    }];
    kincal::data::mcap::write_result_mcap_at(&out, &series, T0 + 123).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let mut n = 0;
    for m in mcap::io::MessageReader::new(Cursor::new(&bytes)) {
        let m = m.unwrap();
        assert_eq!(m.log_time, T0 + 123);
        n += 1;
    }
    assert_eq!(n, 2);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let idx = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == "kincal")
        .expect("metadata record");
    let meta = mcap::read::metadata(&bytes, idx).unwrap();
    assert_eq!(meta.metadata["nominal_color"], "blue");
    assert_eq!(meta.metadata["calibrated_color"], "orange");
    // Spread 0.5 mm (RMS) -> 0.25 mm spheres.
    assert!((kincal::data::mcap::sphere_diameter(&series[0]) - 0.00025).abs() < 1e-12);
}
