//! Throughput and memory of `kincal::data::mcap::read_dwells` on a large synthetic recording.
//!
//! `cargo bench --bench mcap_import` writes a ROS 2 MCAP of `KINCAL_BENCH_MCAP_MB` megabytes
//! (default 64; `KINCAL_BENCH_MCAP_MB=1100` for the > 1 GB case) of 125 Hz
//! `sensor_msgs/msg/JointState` CDR messages (6 joints, shuffled names, dwells of 2 s between
//! 1 s moves, 2e-6 rad noise, uncompressed chunks) into a temporary directory, then measures the
//! import in messages/s and prints the peak RSS of the import (VmHWM, reset after generating).
//! Without `--bench` (e.g. `cargo test --benches`) it runs once on a 2 MB file.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode, Throughput};
use kincal::data::mcap::{DwellOptions, read_dwells};
use mcap::records::MessageHeader;

const NAMES: [&str; 6] = [
    "wrist_2_joint",
    "shoulder_pan_joint",
    "elbow_joint",
    "wrist_3_joint",
    "shoulder_lift_joint",
    "wrist_1_joint",
];
const RATE: f64 = 125.0;
const DWELL: f64 = 2.0;
const MOVE: f64 = 1.0;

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

/// A little-endian CDR JointState template; returns it with the offsets of the stamp and of the
/// position array, so messages are made by patching bytes.
fn template() -> (Vec<u8>, usize, usize) {
    let mut b = vec![0u8, 1, 0, 0];
    let align = |b: &mut Vec<u8>, n: usize| {
        while !(b.len() - 4).is_multiple_of(n) {
            b.push(0);
        }
    };
    let u32 = |b: &mut Vec<u8>, v: u32| {
        align(b, 4);
        b.extend(v.to_le_bytes());
    };
    let stamp = b.len();
    u32(&mut b, 0);
    u32(&mut b, 0);
    let string = |b: &mut Vec<u8>, s: &str| {
        u32(b, s.len() as u32 + 1);
        b.extend(s.as_bytes());
        b.push(0);
    };
    string(&mut b, "base_link");
    u32(&mut b, 6);
    for n in NAMES {
        string(&mut b, n);
    }
    let mut pos = 0;
    for k in 0..3 {
        u32(&mut b, 6);
        align(&mut b, 8);
        if k == 0 {
            pos = b.len();
        }
        b.extend([0u8; 48]);
    }
    (b, stamp, pos)
}

/// Write about `mb` megabytes; returns (messages, dwells).
fn generate(path: &Path, mb: f64) -> (u64, usize) {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(None)
        .create(BufWriter::with_capacity(
            1 << 20,
            std::fs::File::create(path).unwrap(),
        ))
        .unwrap();
    let meta = BTreeMap::new();
    let s = w
        .add_schema("sensor_msgs/msg/JointState", "ros2msg", b"")
        .unwrap();
    let ch = w.add_channel(s, "/joint_states", "cdr", &meta).unwrap();
    let (mut msg, stamp_at, pos_at) = template();
    // Record + message-index bytes per message.
    let per_message = (msg.len() + 31 + 16) as f64;
    let n = (mb * 1e6 / per_message) as u64;
    let mut rng = Lcg(7);
    let cycle = DWELL + MOVE;
    let mut from = [0.0f64; 6];
    let mut to = [0.0f64; 6];
    to.iter_mut().for_each(|v| *v = rng.next());
    let mut cycle_index = u64::MAX;
    let t0: u64 = 1_700_000_000_000_000_000;
    for i in 0..n {
        let t = i as f64 / RATE;
        let c = (t / cycle) as u64;
        if c != cycle_index {
            cycle_index = c;
            from = to;
            to.iter_mut().for_each(|v| *v = rng.next());
        }
        let phase = t - c as f64 * cycle;
        let h = if phase < DWELL {
            0.0
        } else {
            let s = (phase - DWELL) / MOVE;
            s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        };
        let ns = t0 + (t * 1e9) as u64;
        msg[stamp_at..stamp_at + 4].copy_from_slice(&((ns / 1_000_000_000) as u32).to_le_bytes());
        msg[stamp_at + 4..stamp_at + 8]
            .copy_from_slice(&((ns % 1_000_000_000) as u32).to_le_bytes());
        for j in 0..6 {
            let q = from[j] + h * (to[j] - from[j]) + 2e-6 * rng.next();
            msg[pos_at + 8 * j..pos_at + 8 * j + 8].copy_from_slice(&q.to_le_bytes());
        }
        let header = MessageHeader {
            channel_id: ch,
            sequence: i as u32,
            log_time: ns,
            publish_time: ns,
        };
        w.write_to_known_channel(&header, &msg).unwrap();
    }
    w.finish().unwrap();
    let dwells = ((n as f64 / RATE) / cycle).ceil() as usize;
    (n, dwells)
}

fn status(key: &str) -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .map(|l| l.trim().to_string())
        })
        .unwrap_or_else(|| format!("{key} unavailable"))
}

fn main() {
    let bench_mode = std::env::args().any(|a| a == "--bench");
    let mb: f64 = if bench_mode {
        std::env::var("KINCAL_BENCH_MCAP_MB")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(64.0)
    } else {
        2.0
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.mcap");
    let started = Instant::now();
    let (messages, expected_dwells) = generate(&path, mb);
    let size = std::fs::metadata(&path).unwrap().len();
    println!(
        "generated {} ({size} bytes, {:.1} MB, {messages} messages) in {:.2} s; {}",
        path.display(),
        size as f64 / 1e6,
        started.elapsed().as_secs_f64(),
        status("VmHWM")
    );
    // Reset the peak RSS so it measures the import only (Linux >= 4.0).
    let _ = std::fs::write("/proc/self/clear_refs", "5");

    let names: Vec<String> = [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let opts = DwellOptions::default();
    let run = || read_dwells(&path, "/joint_states", &names, &opts, None, false).unwrap();

    let started = Instant::now();
    let imp = run();
    let secs = started.elapsed().as_secs_f64();
    assert_eq!(imp.messages, messages);
    assert!(
        imp.dwells.len().abs_diff(expected_dwells) <= 1,
        "{} dwells, expected {expected_dwells}",
        imp.dwells.len()
    );
    println!(
        "read_dwells (one timed run): {:.3} s, {:.2} M messages/s, {:.0} MB/s, {} dwells; peak RSS of the import {}",
        secs,
        messages as f64 / secs / 1e6,
        size as f64 / secs / 1e6,
        imp.dwells.len(),
        status("VmHWM")
    );
    if !bench_mode {
        return;
    }

    let mut c = Criterion::default().configure_from_args();
    {
        let mut g = c.benchmark_group("mcap_import");
        g.sampling_mode(SamplingMode::Flat)
            .sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(if mb > 200.0 { 30 } else { 10 }))
            .throughput(Throughput::Elements(messages));
        g.bench_function(format!("read_dwells_{:.0}MB", size as f64 / 1e6), |b| {
            b.iter(|| run().dwells.len())
        });
        g.finish();
    }
    c.final_summary();
    println!(
        "peak RSS over all imports: {} (file {size} bytes)",
        status("VmHWM")
    );
}
