//! The data of several targets and 6D poses (issue 25): the CSV columns `target`, `pose`
//! (alias `group`), `qx, qy, qz, qw`, `roll, pitch, yaw` (serial and parallel parses alike,
//! every header and row error naming file and line), the grouping of rows into robot poses and
//! the repeated-shots warning, the millimetre check, and measured poses and points from an MCAP
//! recording averaged over the dwells (a synthetic recording with a known truth, written here
//! with the mcap crate and a hand-written CDR encoder independent of the importer).

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::common::{UR10E_DH, dh};
use kincal::data::csv::{CsvOptions, JointData, Parallel, load_csv_with};
use kincal::data::mcap::{MeasuredKind, read_window_means};
use kincal::kinematics::KinematicModel;
use kincal::simulate::Rng;
use mcap::records::MessageHeader;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

fn names(n: usize) -> Vec<String> {
    (1..=n).map(|i| format!("j{i}")).collect()
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn load(text: &str, opts: &CsvOptions) -> Result<JointData, String> {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "d.csv", text);
    load_csv_with(&p, &names(2), &[], opts, Parallel::Never).map_err(|e| e.to_string())
}

// ----- CSV columns -----

#[test]
fn orientation_and_label_columns_land_in_the_table_in_si() {
    let opts = CsvOptions {
        angle_unit: PI / 180.0,
        length_unit: 1e-3,
        ..Default::default()
    };
    let text = "j1,j2,x,y,z,qw,qx,qy,qz,yaw,pitch,roll,target,group,note\n\
                90,0,1,2,3,1,0,0,0,90,-45,180,A,p1,n\n\
                90,0,4,5,6,0,1,0,0,0,0,0,B,p1,n\n";
    let d = load(text, &opts).unwrap();
    let c = &d.table.columns;
    assert_eq!(c["x"], vec![0.001, 0.004]);
    assert_eq!(
        (c["qw"].clone(), c["qx"].clone()),
        (vec![1.0, 0.0], vec![0.0, 1.0])
    );
    assert_eq!(c["yaw"][0], PI / 2.0);
    assert_eq!(c["pitch"][0], -PI / 4.0);
    assert_eq!(c["roll"][0], PI);
    assert_eq!(d.table.label("target").unwrap(), &vec!["A", "B"]);
    // `group` is the `pose` column under another name
    assert_eq!(d.table.label("pose").unwrap(), &vec!["p1", "p1"]);
    assert!(d.table.label("group").is_none());
    // the ignored-columns warning names the column and lists the new ones
    assert_eq!(d.warnings.len(), 1, "{:?}", d.warnings);
    let w = &d.warnings[0];
    assert!(
        w.contains("d.csv:1: ignoring column(s) `note`")
            && w.contains("target, pose, group, qx, qy, qz, qw, roll, pitch, yaw"),
        "{w}"
    );
    // without the columns: none in the table (probe data as before)
    let d = load("j1,j2\n1,2\n", &opts).unwrap();
    assert!(d.table.columns.is_empty() && d.table.labels.is_empty());
}

#[test]
fn header_errors_name_the_file_line_and_missing_columns() {
    let o = CsvOptions::default();
    let cases = [
        (
            "# c\nj1,j2,qx,qy\n",
            "d.csv:2: header: columns `qx`, `qy`, `qz`, `qw` go together; missing `qz`, `qw`",
        ),
        (
            "j1,j2,yaw\n",
            "d.csv:1: header: columns `roll`, `pitch`, `yaw` go together; missing `roll`, `pitch`",
        ),
        (
            "j1,j2,pose,group\n",
            "d.csv:1: header: columns `pose` and `group` are the same",
        ),
        (
            "j1,j2,target,target\n",
            "d.csv:1: column `target` appears more than once",
        ),
    ];
    for (text, want) in cases {
        let e = load(&format!("{text}1,2,3,4\n"), &o).unwrap_err();
        assert!(e.contains(want), "{text:?}: {e}");
    }
}

#[test]
fn bad_values_name_file_line_and_column() {
    let o = CsvOptions::default();
    let head = "j1,j2,x,y,z,qx,qy,qz,qw,target,pose\n";
    let good = "0,0,1,1,1,0,0,0,1,A,p\n";
    let cases = [
        (
            "0,0,1,1,1,0,0,0,nan,A,p\n",
            "d.csv:3: column `qw`: `nan` is not a finite number",
        ),
        (
            "0,0,1,1,1,0,inf,0,1,A,p\n",
            "d.csv:3: column `qy`: `inf` is not a finite number",
        ),
        (
            "0,0,1,1,1,0,0,0,w,A,p\n",
            "d.csv:3: column `qw`: `w` is not a number",
        ),
        (
            "0,0,1,1,1,0,0,0,1, ,p\n",
            "d.csv:3: column `target`: the label is empty",
        ),
        (
            "0,0,1,1,1,0,0,0,1,A,\n",
            "d.csv:3: column `pose`: the label is empty",
        ),
    ];
    for (row, want) in cases {
        let e = load(&format!("{head}{good}{row}"), &o).unwrap_err();
        assert!(e.contains(want), "{row:?}: {e}");
        // skipped with a warning where the block says so
        let skip = CsvOptions {
            skip_invalid: true,
            ..Default::default()
        };
        let d = load(&format!("{head}{good}{row}{good}"), &skip).unwrap();
        assert_eq!(d.table.rows, 2);
        assert_eq!(d.table.label("target").unwrap().len(), 2);
        assert_eq!(d.table.columns["qw"].len(), 2);
        assert!(d.warnings[0].contains(want), "{:?}", d.warnings);
    }
    let d = load(&format!("{head}{good}"), &o).unwrap();
    assert_eq!(d.table.columns["qw"], vec![1.0]);
}

/// Rows with every new column: labels of several lengths and characters, quoted fields when
/// `quotes`, comments and blank lines.
fn generated(rows: usize, seed: u64, quotes: bool) -> String {
    let mut rng = Rng::new(seed);
    let mut s = String::from("# generated\nqw,pose,j2,x,target,y,z,qx,qy,qz,j1,roll,pitch,yaw\n");
    for r in 0..rows {
        if r % 17 == 5 {
            s.push_str("\n# a comment\n");
        }
        let pose = format!("pose-{}", r / 3);
        let target = ["A", "Bé", "target C"][r % 3];
        let target = if quotes && r % 5 == 0 {
            format!("\"{target}\"")
        } else {
            target.to_string()
        };
        let v: Vec<f64> = (0..12).map(|_| rng.range(-3.0, 3.0)).collect();
        let _ = writeln!(
            s,
            "{},{pose},{},{},{target},{},{},{},{},{},{},{},{},{}",
            v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11]
        );
    }
    s
}

#[test]
fn serial_and_parallel_parses_give_the_same_labels_and_bits() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CsvOptions {
        angle_unit: PI / 180.0,
        length_unit: 1e-3,
        ..Default::default()
    };
    let settings = [
        Parallel::Auto,
        Parallel::ChunkBytes(1),
        Parallel::ChunkBytes(37),
        Parallel::ChunkBytes(700),
        Parallel::Split {
            window: 1,
            chunk: 0,
        },
        Parallel::Split {
            window: 7,
            chunk: 3,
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
    for (seed, quotes) in [(1, false), (2, true)] {
        let p = write(dir.path(), "g.csv", &generated(200, seed, quotes));
        let seq = load_csv_with(&p, &names(2), &[], &opts, Parallel::Never).unwrap();
        assert_eq!(seq.table.rows, 200);
        assert_eq!(seq.table.label("pose").unwrap().labels().len(), 67);
        assert_eq!(seq.table.label("target").unwrap().get(4), Some("Bé"));
        assert_eq!(seq.table.label("target").unwrap().get(2), Some("target C"));
        assert_eq!(seq.table.columns.len(), 10);
        let bits = |d: &JointData| -> Vec<u64> {
            let mut v: Vec<u64> = d.q.as_flat().iter().map(|x| x.to_bits()).collect();
            for c in d.table.columns.values() {
                v.extend(c.iter().map(|x| x.to_bits()));
            }
            v
        };
        for s in settings {
            let par = load_csv_with(&p, &names(2), &[], &opts, s).unwrap();
            assert_eq!(par, seq, "{s:?}");
            assert_eq!(bits(&par), bits(&seq), "{s:?}");
            assert_eq!(par.table.labels, seq.table.labels, "{s:?}");
            assert_eq!(par.table.origin.to_strings(), seq.table.origin.to_strings());
        }
        // the first error in file order, whatever the split
        let mut text = generated(200, seed, quotes);
        text.push_str("nan,p,0,0,A,0,0,0,0,0,0,0,0,0\n");
        let bad = write(dir.path(), "b.csv", &text);
        let want = load_csv_with(&bad, &names(2), &[], &opts, Parallel::Never)
            .unwrap_err()
            .to_string();
        assert!(
            want.contains("b.csv:") && want.contains("column `qw`"),
            "{want}"
        );
        for s in settings {
            let e = load_csv_with(&bad, &names(2), &[], &opts, s).unwrap_err();
            assert_eq!(e.to_string(), want, "{s:?}");
        }
    }
}

// ----- poses of tracker data, through the host -----

fn ur10e() -> KinematicModel {
    KinematicModel::from_dh(&dh(UR10E_DH))
}

const TCP: [f64; 3] = [0.002, -0.003, 0.15];

fn tracker_frame() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(2.1, -0.8, -0.3),
        UnitQuaternion::from_euler_angles(0.012, -0.021, 2.3),
    )
}

/// The target point (m, tracker frame) of the nominal UR10e with [`TCP`] at `q`.
fn target_point(model: &KinematicModel, q: &[f64]) -> Vector3<f64> {
    let mut p = model.params.nominals();
    for c in 0..3 {
        p[model.tool_params[c]] = TCP[c];
    }
    let tip = model.prepare(&p).pose(q).position;
    (tracker_frame() * Point3::from(tip)).coords
}

fn config(dir: &Path, block: &str) -> PathBuf {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = format!(
        "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {block}\nsolver: {{method: lm, max_iterations: 100}}\noutput: {{dir: out}}\n"
    );
    write(dir, "run.yaml", &cfg)
}

/// `poses` random poses of the UR10e, `shots` rows each (the same joints), the target in
/// `scale` units per metre, with a `pose` column when `pose_column`.
fn tracker_csv(poses: usize, shots: usize, scale: f64, pose_column: bool) -> String {
    let model = ur10e();
    let mut rng = Rng::new(5);
    let mut s = model.joint_names.join(",");
    s.push_str(if pose_column {
        ",x,y,z,pose\n"
    } else {
        ",x,y,z\n"
    });
    for k in 0..poses {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        let m = target_point(&model, &q) * scale;
        for _ in 0..shots {
            for v in &q {
                let _ = write!(s, "{v:e},");
            }
            let _ = write!(s, "{:e},{:e},{:e}", m.x, m.y, m.z);
            if pose_column {
                let _ = write!(s, ",P{k}");
            }
            s.push('\n');
        }
    }
    s
}

fn prepare(dir: &Path, block: &str) -> Result<kincal::calibrate::Run, String> {
    kincal::calibrate::prepare(&config(dir, block), None).map_err(|e| e.to_string())
}

/// The error of a run that must not prepare.
fn refused(dir: &Path, block: &str) -> String {
    match prepare(dir, block) {
        Ok(_) => panic!("{block}: prepared"),
        Err(e) => e,
    }
}

#[test]
fn repeated_shots_of_one_pose_are_told_once_with_the_first_example() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "t.csv", &tracker_csv(12, 10, 1e3, false));
    let run = prepare(
        dir.path(),
        "{name: t, type: tracker, file: t.csv, length_unit: mm}",
    )
    .unwrap();
    let file = dir.path().join("t.csv").display().to_string();
    let want = format!(
        "measurement `t`: 12 poses have repeated shots of one target (e.g. {file}:2-11): averaged into one measurement each"
    );
    let said: Vec<&String> = run
        .warnings
        .iter()
        .filter(|w| w.contains("repeated shots"))
        .collect();
    assert_eq!(said, vec![&want], "{:?}", run.warnings);
    // one shot per pose: nothing said
    write(dir.path(), "t.csv", &tracker_csv(12, 1, 1e3, false));
    let run = prepare(
        dir.path(),
        "{name: t, type: tracker, file: t.csv, length_unit: mm}",
    )
    .unwrap();
    assert!(
        !run.warnings.iter().any(|w| w.contains("repeated")),
        "{:?}",
        run.warnings
    );
    // a pose column groups as well; rows of one pose at other joints are refused
    let mut text = tracker_csv(12, 3, 1e3, true);
    write(dir.path(), "t.csv", &text);
    let run = prepare(
        dir.path(),
        "{name: t, type: tracker, file: t.csv, length_unit: mm}",
    )
    .unwrap();
    assert!(
        run.warnings
            .iter()
            .any(|w| w.contains("12 poses have repeated")),
        "{:?}",
        run.warnings
    );
    // line 38: the pose P0 of lines 2-4 again, with other joints
    let line3 = text.lines().nth(2).unwrap().to_string();
    let other = line3.replacen(line3.split(',').next().unwrap(), "0.5", 1);
    text.push_str(&other);
    text.push('\n');
    write(dir.path(), "t.csv", &text);
    let e = refused(
        dir.path(),
        "{name: t, type: tracker, file: t.csv, length_unit: mm}",
    );
    assert!(
        e.contains(&format!(
            "{file}:38: pose `P0`: joint `shoulder_pan_joint` differs by"
        )) && e.contains(&format!("first row at {file}:2")),
        "{e}"
    );
}

#[test]
fn other_types_are_not_grouped() {
    // probe-point rows of one series at the same joints: no pose label, nothing said
    let dir = tempfile::tempdir().unwrap();
    let model = ur10e();
    let mut s = format!("series,{}\n", model.joint_names.join(","));
    let mut rng = Rng::new(9);
    for k in 0..24 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.5, 2.5)).collect();
        for _ in 0..2 {
            let _ = writeln!(
                s,
                "p{},{}",
                k % 3,
                q.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            );
        }
    }
    write(dir.path(), "p.csv", &s);
    let run = prepare(dir.path(), "{name: p, type: probe-point, file: p.csv}").unwrap();
    assert!(
        !run.warnings.iter().any(|w| w.contains("repeated")),
        "{:?}",
        run.warnings
    );
}

#[test]
fn millimetres_read_as_metres_are_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "t.csv", &tracker_csv(12, 1, 1e3, false));
    let e = refused(dir.path(), "{name: t, type: tracker, file: t.csv}");
    let file = dir.path().join("t.csv").display().to_string();
    assert!(
        e.contains("measurements[0].length_unit")
            && e.contains(&format!("`{file}`"))
            && e.contains("add `length_unit: mm`"),
        "{e}"
    );
    // the median of this cell is about 2.3 m: metres pass, and so does an explicit unit
    let d: Vec<f64> = tracker_csv(12, 1, 1.0, false)
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').skip(6).map(|x| x.parse().unwrap()).collect();
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
        })
        .collect();
    assert!(d.iter().all(|&d| d > 1.0 && d < 4.0), "{d:?}");
    write(dir.path(), "t.csv", &tracker_csv(12, 1, 1.0, false));
    prepare(dir.path(), "{name: t, type: tracker, file: t.csv}").unwrap();
    write(dir.path(), "t.csv", &tracker_csv(12, 1, 1e3, false));
    prepare(
        dir.path(),
        "{name: t, type: tracker, file: t.csv, length_unit: m}",
    )
    .unwrap();
}

// ----- MCAP: measured poses and points over the dwells -----

/// A little-endian CDR encoder (also used by tests/mcap_pose.rs).
pub(crate) struct CdrOut(pub(crate) Vec<u8>);

impl CdrOut {
    pub(crate) fn new() -> Self {
        CdrOut(vec![0, 1, 0, 0])
    }
    pub(crate) fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0x55);
        }
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f64(&mut self, v: f64) {
        self.align(8);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }
    pub(crate) fn header(&mut self, stamp_ns: u64, frame: &str) {
        self.u32((stamp_ns / 1_000_000_000) as u32);
        self.u32((stamp_ns % 1_000_000_000) as u32);
        self.string(frame);
    }
}

pub(crate) const T0: u64 = 1_700_000_000_000_000_000;
/// Dwell k is still from `k * PERIOD` to `k * PERIOD + STILL` s, then moves to the next.
const PERIOD: f64 = 2.5;
const STILL: f64 = 1.5;
const DWELLS: usize = 6;
/// The dwell whose poses the mocap lost.
const LOST: usize = 4;
const POS_NOISE: f64 = 0.05e-3;
const ROT_NOISE: f64 = 0.2e-3;

fn dwell_q() -> Vec<Vec<f64>> {
    let mut rng = Rng::new(77);
    (0..DWELLS)
        .map(|_| (0..6).map(|_| rng.range(-2.0, 2.0)).collect())
        .collect()
}

fn joints_at(t: f64, qs: &[Vec<f64>]) -> Vec<f64> {
    let k = ((t / PERIOD) as usize).min(DWELLS - 1);
    let s = ((t - k as f64 * PERIOD - STILL) / (PERIOD - STILL)).clamp(0.0, 1.0);
    let next = &qs[(k + 1).min(DWELLS - 1)];
    (0..6)
        .map(|j| qs[k][j] + s * (next[j] - qs[k][j]))
        .collect()
}

/// The true pose of dwell k (a body somewhere in a 2 m cell).
fn true_pose(k: usize) -> Isometry3<f64> {
    let mut rng = Rng::new(100 + k as u64);
    Isometry3::from_parts(
        Translation3::new(
            rng.range(-2.0, 2.0),
            rng.range(-2.0, 2.0),
            rng.range(0.0, 2.0),
        ),
        UnitQuaternion::from_euler_angles(
            rng.range(-3.0, 3.0),
            rng.range(-1.4, 1.4),
            rng.range(-3.0, 3.0),
        ),
    )
}

#[derive(Clone, Copy, PartialEq)]
enum Stamp {
    /// `header.stamp` = the true time, log times 300 ms later (a mocap's latency, longer than
    /// the trim: log times would put samples of the move before a dwell into its mean).
    Header,
    /// `header.stamp` zero: the log time is the sample's time.
    Zero,
}

/// A recording: joint states at 100 Hz (CDR), and on `/body` the pose (`PoseStamped`) or on
/// `/target` the TCP point (`PointStamped`) at 50 Hz, with noise; during the moves the body
/// is reported 10 mm and 0.1 rad away from its dwell pose (so a sample of a move in a mean
/// shows), and the quaternion's sign flips every other sample. Dwell [`LOST`] has no pose.
fn recording(path: &Path, kind: MeasuredKind, stamp: Stamp, json: bool) {
    let model = ur10e();
    let qs = dwell_q();
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(Some(8 * 1024))
        .create(f)
        .unwrap();
    let meta = BTreeMap::new();
    let js = w
        .add_schema("sensor_msgs/msg/JointState", "ros2msg", b"#")
        .unwrap();
    let joints = w.add_channel(js, "/joint_states", "cdr", &meta).unwrap();
    let (schema, topic) = match kind {
        MeasuredKind::Pose => ("geometry_msgs/msg/PoseStamped", "/body"),
        MeasuredKind::Point => ("geometry_msgs/msg/PointStamped", "/target"),
    };
    let body = if json {
        let s = w.add_schema(schema, "jsonschema", b"{}").unwrap();
        w.add_channel(s, topic, "json", &meta).unwrap()
    } else {
        let s = w.add_schema(schema, "ros2msg", b"#").unwrap();
        w.add_channel(s, topic, "cdr", &meta).unwrap()
    };
    let mut rng = Rng::new(3);
    let end = DWELLS as f64 * PERIOD - (PERIOD - STILL);
    let (mut seq, mut flip) = (0u32, false);
    for i in 0..(end * 100.0) as usize {
        let t = i as f64 / 100.0;
        let ns = T0 + (t * 1e9).round() as u64;
        let q = joints_at(t, &qs);
        let mut c = CdrOut::new();
        c.header(ns, "");
        c.u32(6);
        model.joint_names.iter().for_each(|n| c.string(n));
        c.u32(6);
        q.iter().for_each(|&v| c.f64(v + 2e-6 * rng.normal()));
        c.u32(0);
        c.u32(0);
        let h = MessageHeader {
            channel_id: joints,
            sequence: i as u32,
            log_time: ns,
            publish_time: ns,
        };
        w.write_to_known_channel(&h, &c.0).unwrap();
        if i % 2 != 0 {
            continue;
        }
        let k = ((t / PERIOD) as usize).min(DWELLS - 1);
        if k == LOST && t - k as f64 * PERIOD < STILL + 0.2 {
            continue;
        }
        let moving = t - k as f64 * PERIOD > STILL - 1e-9;
        let mut truth = match kind {
            MeasuredKind::Pose => true_pose(k),
            MeasuredKind::Point => Isometry3::translation(0.0, 0.0, 0.0),
        };
        if kind == MeasuredKind::Point {
            truth.translation.vector = target_point(&model, &q);
        }
        if moving {
            truth = Isometry3::from_parts(
                Translation3::new(0.01, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0),
            ) * truth;
        }
        let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let p = truth.translation.vector + noise * POS_NOISE;
        let d = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * ROT_NOISE;
        let r = (truth.rotation * UnitQuaternion::from_scaled_axis(d)).into_inner();
        flip = !flip;
        let s = if flip { -1.0 } else { 1.0 };
        let (qx, qy, qz, qw) = (s * r.i, s * r.j, s * r.k, s * r.w);
        let (stamp_ns, log) = match stamp {
            Stamp::Header => (ns, ns + 300_000_000),
            Stamp::Zero => (0, ns),
        };
        let data = match (json, kind) {
            (true, MeasuredKind::Pose) => format!(
                r#"{{"header": {{"stamp": {{"sec": {}, "nanosec": {}}}, "frame_id": "mocap"}}, "pose": {{"position": {{"x": {:e}, "y": {:e}, "z": {:e}}}, "orientation": {{"x": {qx:e}, "y": {qy:e}, "z": {qz:e}, "w": {qw:e}}}}}}}"#,
                stamp_ns / 1_000_000_000, stamp_ns % 1_000_000_000, p.x, p.y, p.z
            )
            .into_bytes(),
            (true, MeasuredKind::Point) => format!(
                r#"{{"header": {{"stamp": {{"sec": {}, "nanosec": {}}}}}, "point": {{"x": {:e}, "y": {:e}, "z": {:e}}}}}"#,
                stamp_ns / 1_000_000_000, stamp_ns % 1_000_000_000, p.x, p.y, p.z
            )
            .into_bytes(),
            (false, _) => {
                let mut c = CdrOut::new();
                c.header(stamp_ns, "tracker");
                [p.x, p.y, p.z].into_iter().for_each(|v| c.f64(v));
                if kind == MeasuredKind::Pose {
                    [qx, qy, qz, qw].into_iter().for_each(|v| c.f64(v));
                }
                c.0
            }
        };
        let h = MessageHeader {
            channel_id: body,
            sequence: seq,
            log_time: log,
            publish_time: log,
        };
        seq += 1;
        w.write_to_known_channel(&h, &data).unwrap();
    }
    w.finish().unwrap();
}

/// The dwell windows of a recording (`[start + trim, end - trim]`, as the host averages).
fn windows(path: &Path) -> Vec<(f64, f64)> {
    let opts = kincal::data::mcap::DwellOptions::default();
    let names = ur10e().joint_names.clone();
    let imp =
        kincal::data::mcap::read_dwells(path, "/joint_states", &names, &opts, None, false).unwrap();
    imp.dwells
        .iter()
        .map(|d| (d.start + opts.trim, d.end - opts.trim))
        .collect()
}

#[test]
fn pose_means_over_the_dwells_recover_the_truth_within_the_noise() {
    let dir = tempfile::tempdir().unwrap();
    for (stamp, json) in [
        (Stamp::Header, false),
        (Stamp::Zero, false),
        (Stamp::Header, true),
    ] {
        let path = dir.path().join("rec.mcap");
        recording(&path, MeasuredKind::Pose, stamp, json);
        let w = windows(&path);
        assert_eq!(w.len(), DWELLS);
        let name = path.display().to_string();
        let means = read_window_means(
            &name,
            std::slice::from_ref(&path),
            "/body",
            MeasuredKind::Pose,
            &w,
            false,
        )
        .unwrap();
        for (k, m) in means.iter().enumerate() {
            if k == LOST {
                assert!(m.is_none(), "{m:?}");
                continue;
            }
            let m = m.unwrap();
            // the trimmed window of a 1.5 s dwell at 50 Hz: about 60 samples (a move's
            // sample, 10 mm off, would shift the mean by more than 0.15 mm)
            assert!((55..=70).contains(&m.samples), "dwell {k}: {}", m.samples);
            let n = m.samples as f64;
            let truth = true_pose(k);
            let dp = (Vector3::from(m.position) - truth.translation.vector).norm();
            // the norm of a 3D mean of n samples of sigma s: ~ s sqrt(3 / n); 4x as the bound
            let bound_p = 4.0 * POS_NOISE * (3.0 / n).sqrt();
            assert!(dp < bound_p, "dwell {k}: {dp:e} m > {bound_p:e}");
            let [x, y, z, qw] = m.orientation.unwrap();
            assert!(qw >= 0.0 && ((x * x + y * y + z * z + qw * qw).sqrt() - 1.0).abs() < 1e-12);
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, x, y, z));
            let da = q.angle_to(&truth.rotation);
            let bound_r = 4.0 * ROT_NOISE * (3.0 / n).sqrt();
            assert!(da < bound_r, "dwell {k}: {da:e} rad > {bound_r:e}");
        }
    }
    // errors name the file and the topic
    let path = dir.path().join("rec.mcap");
    recording(&path, MeasuredKind::Pose, Stamp::Header, false);
    let name = path.display().to_string();
    let w = windows(&path);
    let e = read_window_means(
        &name,
        std::slice::from_ref(&path),
        "/nope",
        MeasuredKind::Pose,
        &w,
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains(&name) && e.contains("`/nope` not found") && e.contains("`/body`"),
        "{e}"
    );
    let e = read_window_means(
        &name,
        std::slice::from_ref(&path),
        "/body",
        MeasuredKind::Point,
        &w,
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains(
            "carries `geometry_msgs/msg/PoseStamped`, expected `geometry_msgs/msg/PointStamped`"
        ),
        "{e}"
    );
}

#[test]
fn tracker_points_from_a_recording_reach_the_tracker_at_the_noise_level() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    recording(&path, MeasuredKind::Point, Stamp::Header, false);
    let block = "{name: t, type: tracker, file: rec.mcap, point_topic: /target}";
    let run = prepare(dir.path(), block).unwrap();
    // the lost dwell is skipped with a warning naming its time
    let rows = run.origins[0].len();
    assert_eq!(rows, DWELLS - 1);
    let skipped: Vec<&String> = run
        .warnings
        .iter()
        .filter(|w| w.contains("dwell skipped"))
        .collect();
    assert_eq!(skipped.len(), 1, "{:?}", run.warnings);
    let start = (T0 as f64 * 1e-9) + LOST as f64 * PERIOD;
    assert!(
        skipped[0].contains("topic `/target`: no sample in the dwell")
            && skipped[0].contains(&format!("dwell {}.", start.floor() as u64)),
        "{}",
        skipped[0]
    );
    assert!(
        run.origins[0]
            .get(0)
            .unwrap()
            .to_string()
            .contains("of `/target`")
    );
    // at the closed-form start of the tracker frame on the true (nominal) robot, the residuals
    // are the noise of the means: sigma / sqrt(~60 samples) per component, ~0.006 mm; a move's
    // sample in a mean or a wrong column would make them millimetres. Bound: 4x.
    let x = run.problem.params.values();
    let mut r = vec![0.0; run.problem.n_residuals];
    run.problem.evaluate(&x, &mut r, None).unwrap();
    let rms = (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt();
    let bound = 4.0 * POS_NOISE / 55f64.sqrt();
    assert!(rms < bound, "{rms:e} m > {bound:e}");
    // the keys go with their types and with recordings
    let e = refused(
        dir.path(),
        "{name: t, type: tracker, file: rec.mcap, pose_topic: /target}",
    );
    assert!(
        e.contains("measurements[0].pose_topic: is for `type: pose` blocks, not `tracker`"),
        "{e}"
    );
    write(dir.path(), "t.csv", &tracker_csv(6, 1, 1.0, false));
    let e = refused(
        dir.path(),
        "{name: t, type: tracker, file: t.csv, point_topic: /target}",
    );
    assert!(
        e.contains("measurements[0].point_topic") && e.contains("is not a recording"),
        "{e}"
    );
}
