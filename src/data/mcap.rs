//! MCAP import (ROS 2 joint states → stationary dwells) and MCAP export of calibrated points.
//!
//! # Import: [`read_dwells`]
//!
//! The same for rosbag2's sqlite3 storage: a `.db3` file (told by its magic bytes) is read
//! through [`crate::db3`], message by message in time order, and decoded alike.
//!
//! The file is streamed with the `mcap` crate's sans-io [`LinearReader`] fed from fixed-size
//! reads ([`READ_SIZE`] bytes), so memory stays bounded by the largest chunk record plus a small
//! window of samples, whatever the file size. Records of other topics are skipped without
//! decoding. Chunk CRCs and the data-section CRC are checked when the file has them (a
//! mismatch is an error naming the file).
//!
//! Supported messages on the joint topic:
//! - message encoding `cdr`, schema `sensor_msgs/msg/JointState` (schema encoding `ros2msg`):
//!   XCDR1 with its 4-byte encapsulation header (little or big endian), decoded by hand
//!   (`header`, `name[]`, `position[]`, `velocity[]`, `effort[]`);
//! - message encoding `json`: an object with `name` and `position` arrays (`velocity` and
//!   `effort` optional), as written by Foxglove and `mcap-ros2-support`'s JSON mode.
//!
//! Joints are matched by name, so the driver's publishing order does not matter; joints the
//! caller did not ask for are ignored. Every message must name every requested joint, and its
//! `position` array (and `velocity`/`effort` unless empty) must have as many values as `name`.
//!
//! **Time base.** All times are MCAP *log times*, in seconds. Messages on the joint topic must
//! be in non-decreasing log-time order (as written by rosbag2 and the `mcap` tools).
//!
//! **Dwell detection.** The joint speed at each sample is a central difference of the
//! positions over a window of ±[`speed_half_window`] (±50 ms by default, at least one
//! neighbour on each side), maximised over joints: with encoder noise of 2e-6 rad this gives
//! an apparent speed of about 3e-5 rad/s, far below the default threshold, and the velocity
//! field of the messages is never used. The positions first go through a 3-sample median
//! filter per joint, so a single corrupt sample cannot split a dwell. A dwell is a maximal
//! run of samples whose speed is below [`DwellOptions::speed_threshold`] that lasts at least [`DwellOptions::min_duration`]
//! (last minus first sample time). Its joint vector is the mean of the samples at least
//! [`DwellOptions::trim`] away from both ends of the run (the slow tails of the moves and the
//! window smear are cut off); a run that keeps no sample after trimming is not a dwell.
//!
//! **Labels.** With a label topic (`std_msgs/msg/String` or `std_msgs/msg/Int32` in CDR, or a
//! JSON object with a `data` field), [`Dwell::label`] is the latest label whose log time is at
//! or before the middle of the dwell's averaged samples (`None` for a dwell before the first
//! label).
//!
//! # Export: [`write_result_mcap`]
//!
//! Writes a Foxglove-ready MCAP (JSON message encoding, `jsonschema` schemas, zstd chunks),
//! every point in the robot base frame `base_link`, metres, every message at the run's wall-clock
//! time ([`write_result_mcap_at`] takes another, e.g. the source recording's), a metadata record
//! `kincal` naming the colours:
//! - `/kincal/points`, schema `foxglove.SceneUpdate`: one entity per series, `id` = series
//!   name, with one sphere per nominal point (blue), one per calibrated point (orange),
//!   of a diameter scaled to the series' spread ([`sphere_diameter`], at most
//!   [`SPHERE_DIAMETER`]), a text label with the series name at the centroid of its calibrated
//!   points, and an entity `legend` saying which colour is nominal and which calibrated;
//! - `/kincal/cloud`, schema `foxglove.PointCloud`: all points in one cloud, stride 32 bytes:
//!   `x`, `y`, `z` (FLOAT64 at offsets 0, 8, 16), `series` (UINT32 at 24: index in the
//!   `series` slice), `calibrated` (UINT32 at 28: 0 nominal, 1 calibrated); colour by either
//!   field in Foxglove's 3D panel.
//!
//! The file is written to a temporary file in the target directory and renamed over the target
//! only when complete, so a failure never leaves a half-written file.

use std::collections::{BTreeSet, VecDeque};
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::ops::Range;
use std::path::Path;

use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// Bytes requested from the file per read while streaming an MCAP.
pub const READ_SIZE: usize = 256 * 1024;

/// Smallest record-length limit given to the reader, bytes (see [`read_dwells`]).
const MIN_RECORD_LIMIT: u64 = 256 * 1024 * 1024;

/// Largest diameter of the spheres written by [`write_result_mcap`], m.
pub const SPHERE_DIAMETER: f64 = 0.004;

/// Smallest diameter of the spheres written by [`write_result_mcap`], m.
pub const SPHERE_DIAMETER_MIN: f64 = 0.0001;

/// Sphere diameter for a series: half the RMS distance of its points (calibrated, else
/// nominal) from their centroid, within [`SPHERE_DIAMETER_MIN`]..[`SPHERE_DIAMETER`], so a
/// cluster of 1 mm is not hidden under 4 mm spheres.
pub fn sphere_diameter(s: &SeriesPoints) -> f64 {
    let pts = if s.calibrated.is_empty() {
        &s.nominal
    } else {
        &s.calibrated
    };
    if pts.len() < 2 {
        return SPHERE_DIAMETER;
    }
    let k = pts.len() as f64;
    let c: Vec<f64> = (0..3)
        .map(|i| pts.iter().map(|p| p[i]).sum::<f64>() / k)
        .collect();
    let ms = pts
        .iter()
        .map(|p| (0..3).map(|i| (p[i] - c[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / k;
    (0.5 * ms.sqrt()).clamp(SPHERE_DIAMETER_MIN, SPHERE_DIAMETER)
}

/// What the colours of `result.mcap` mean (metadata and legend text).
pub const LEGEND: &str = "blue spheres: tool points of the nominal model; orange spheres: tool points of the calibrated model";

/// Schema name of ROS 2 joint states.
const JOINT_STATE_SCHEMA: &str = "sensor_msgs/msg/JointState";

/// How stationary dwells are found in a joint-state stream (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DwellOptions {
    /// Largest joint speed still counted as stationary, rad/s (m/s for prismatic joints).
    /// Default 0.01.
    pub speed_threshold: f64,
    /// Shortest stationary interval that is a dwell, s. Default 0.5.
    pub min_duration: f64,
    /// Time cut at both ends of a dwell before averaging, s. Default 0.1. Must be less than
    /// half of `min_duration`.
    pub trim: f64,
}

impl Default for DwellOptions {
    fn default() -> Self {
        DwellOptions {
            speed_threshold: 0.01,
            min_duration: 0.5,
            trim: 0.1,
        }
    }
}

/// Half width of the central-difference window used for the joint speed, s:
/// `min(0.05, min_duration / 4)`.
pub fn speed_half_window(opts: &DwellOptions) -> f64 {
    (0.05f64).min(opts.min_duration / 4.0)
}

/// One stationary interval of the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Dwell {
    /// Log time of the first stationary sample of the interval, s.
    pub start: f64,
    /// Log time of the last stationary sample of the interval, s.
    pub end: f64,
    /// Number of samples averaged into `q` (those in `[start + trim, end - trim]`).
    pub samples: usize,
    /// Mean joint vector, in the caller's joint order (rad, or m for prismatic joints).
    pub q: Vec<f64>,
    /// The label active at the dwell (see the module documentation), if a label topic was given.
    pub label: Option<String>,
}

/// What [`read_dwells`] found in a file.
#[derive(Debug, Clone, PartialEq)]
pub struct McapImport {
    /// Dwells in time order.
    pub dwells: Vec<Dwell>,
    /// Number of messages decoded on the joint topic.
    pub messages: u64,
    /// The joint topic.
    pub topic: String,
}

/// The points of one series, for [`write_result_mcap`].
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesPoints {
    /// Series name (entity id in Foxglove).
    pub name: String,
    /// Tool points from the nominal model, base frame, m.
    pub nominal: Vec<[f64; 3]>,
    /// Tool points from the calibrated model, base frame, m.
    pub calibrated: Vec<[f64; 3]>,
}

pub use crate::error::McapError;

// ---------------------------------------------------------------------------------------------
// CDR (XCDR1) decoding

/// What is wrong with a CDR buffer.
#[derive(Debug, Clone, PartialEq)]
enum CdrError {
    /// Shorter than the encapsulation header.
    NoHeader(usize),
    /// Encapsulation other than plain XCDR1.
    Representation(u16),
    /// A field runs past the end of the buffer.
    Truncated {
        field: &'static str,
        offset: usize,
        need: usize,
        len: usize,
    },
    /// A sequence claims more elements than the buffer can hold.
    TooManyElements {
        field: &'static str,
        count: usize,
        offset: usize,
    },
}

impl std::fmt::Display for CdrError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CdrError::NoHeader(len) => {
                write!(
                    f,
                    "CDR message of {len} bytes is shorter than the 4-byte encapsulation header"
                )
            }
            CdrError::Representation(id) => write!(
                f,
                "unsupported CDR representation 0x{id:04x} (supported: 0x0000 CDR big endian, 0x0001 CDR little endian)"
            ),
            CdrError::Truncated {
                field,
                offset,
                need,
                len,
            } => write!(
                f,
                "truncated CDR: field `{field}` needs {need} bytes at offset {offset} but the message has {len}"
            ),
            CdrError::TooManyElements {
                field,
                count,
                offset,
            } => write!(
                f,
                "corrupt CDR: sequence `{field}` at offset {offset} claims {count} elements, more than the message holds"
            ),
        }
    }
}

/// A cursor over an XCDR1 buffer. Alignment is relative to the end of the encapsulation header.
struct Cdr<'a> {
    data: &'a [u8],
    pos: usize,
    le: bool,
}

impl<'a> Cdr<'a> {
    fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        if data.len() < 4 {
            return Err(CdrError::NoHeader(data.len()));
        }
        let le = match u16::from_be_bytes([data[0], data[1]]) {
            0x0000 => false,
            0x0001 => true,
            other => return Err(CdrError::Representation(other)),
        };
        Ok(Cdr { data, pos: 4, le })
    }

    fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        match self.pos.checked_add(n) {
            Some(end) if end <= self.data.len() => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            _ => Err(CdrError::Truncated {
                field,
                offset: self.pos,
                need: n,
                len: self.data.len(),
            }),
        }
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.align(4);
        let b: [u8; 4] = self.take(4, field)?.try_into().expect("4 bytes");
        Ok(if self.le {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(field)? as i32)
    }

    fn f64_from(&self, b: &[u8]) -> f64 {
        let b: [u8; 8] = b.try_into().expect("8 bytes");
        if self.le {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        }
    }

    /// A string: u32 length (including the terminating NUL), then the bytes. Returns the byte
    /// range without the NUL.
    fn string(&mut self, field: &'static str) -> Result<Range<usize>, CdrError> {
        let len = self.u32(field)? as usize;
        let start = self.pos;
        let bytes = self.take(len, field)?;
        let end = if bytes.last() == Some(&0) {
            start + len - 1
        } else {
            start + len
        };
        Ok(start..end)
    }

    /// Sequence length, checked against the bytes left (`min_size` bytes per element).
    fn seq_len(&mut self, field: &'static str, min_size: usize) -> Result<usize, CdrError> {
        let count = self.u32(field)? as usize;
        if count.saturating_mul(min_size) > self.remaining() {
            return Err(CdrError::TooManyElements {
                field,
                count,
                offset: self.pos - 4,
            });
        }
        Ok(count)
    }

    /// A `float64[]` appended to `out`; returns its length.
    fn f64_seq(
        &mut self,
        field: &'static str,
        out: Option<&mut Vec<f64>>,
    ) -> Result<usize, CdrError> {
        let count = self.seq_len(field, 8)?;
        if count == 0 {
            return Ok(0);
        }
        self.align(8);
        let bytes = self.take(count * 8, field)?;
        if let Some(out) = out {
            out.extend(bytes.chunks_exact(8).map(|b| self.f64_from(b)));
        }
        Ok(count)
    }
}

/// A decoded `sensor_msgs/msg/JointState`, reusing its buffers between messages. Names are byte
/// ranges into the message data.
#[derive(Debug, Default)]
struct JointStateCdr {
    names: Vec<Range<usize>>,
    position: Vec<f64>,
    velocity_len: usize,
    effort_len: usize,
}

/// Decode a CDR `sensor_msgs/msg/JointState` into `out`.
fn decode_joint_state_cdr(data: &[u8], out: &mut JointStateCdr) -> Result<(), CdrError> {
    out.names.clear();
    out.position.clear();
    let mut c = Cdr::new(data)?;
    c.i32("header.stamp.sec")?;
    c.u32("header.stamp.nanosec")?;
    c.string("header.frame_id")?;
    let n = c.seq_len("name", 4)?;
    for _ in 0..n {
        let r = c.string("name")?;
        out.names.push(r);
    }
    c.f64_seq("position", Some(&mut out.position))?;
    out.velocity_len = c.f64_seq("velocity", None)?;
    out.effort_len = c.f64_seq("effort", None)?;
    Ok(())
}

/// A JSON `sensor_msgs/msg/JointState`.
#[derive(Debug, serde::Deserialize)]
struct JointStateJson {
    name: Vec<String>,
    position: Vec<f64>,
    #[serde(default)]
    velocity: Vec<f64>,
    #[serde(default)]
    effort: Vec<f64>,
}

/// How label messages are decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
enum LabelKind {
    CdrString,
    CdrInt32,
    Json,
}

/// Why a label message cannot be decoded.
#[derive(Debug, thiserror::Error)]
enum LabelError {
    /// CDR that does not hold a `std_msgs` `String`/`Int32`.
    #[error("{0}")]
    Cdr(CdrError),
    /// Not JSON.
    #[error("invalid JSON: {0}")]
    Json(serde_json::Error),
    /// A JSON object without a `data` field (or with `data: null`).
    #[error("the JSON object has no `data` field")]
    NoData,
}

fn decode_label(kind: LabelKind, data: &[u8]) -> Result<String, LabelError> {
    match kind {
        LabelKind::CdrString => {
            let mut c = Cdr::new(data).map_err(LabelError::Cdr)?;
            let r = c.string("data").map_err(LabelError::Cdr)?;
            Ok(String::from_utf8_lossy(&data[r]).into_owned())
        }
        LabelKind::CdrInt32 => {
            let mut c = Cdr::new(data).map_err(LabelError::Cdr)?;
            Ok(c.i32("data").map_err(LabelError::Cdr)?.to_string())
        }
        LabelKind::Json => {
            let v: serde_json::Value = serde_json::from_slice(data).map_err(LabelError::Json)?;
            match v.get("data") {
                Some(serde_json::Value::String(s)) => Ok(s.clone()),
                Some(serde_json::Value::Null) | None => Err(LabelError::NoData),
                Some(other) => Ok(other.to_string()),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Dwell detection

/// Samples (time + joint vector) in a FIFO without per-sample allocation.
#[derive(Debug, Default)]
struct Ring {
    n: usize,
    t: VecDeque<f64>,
    q: VecDeque<f64>,
}

impl Ring {
    fn new(n: usize) -> Self {
        Ring {
            n,
            t: VecDeque::new(),
            q: VecDeque::new(),
        }
    }
    fn len(&self) -> usize {
        self.t.len()
    }
    fn push(&mut self, t: f64, q: &[f64]) {
        self.t.push_back(t);
        self.q.extend(q.iter().copied());
    }
    fn pop_front(&mut self) {
        self.t.pop_front();
        self.q.drain(..self.n);
    }
    fn t(&self, i: usize) -> f64 {
        self.t[i]
    }
    fn q(&self, i: usize, j: usize) -> f64 {
        self.q[i * self.n + j]
    }
    fn clear(&mut self) {
        self.t.clear();
        self.q.clear();
    }
}

/// A stationary run being accumulated.
#[derive(Debug)]
struct Candidate {
    start: f64,
    last: f64,
    /// Samples past `start + trim` not yet known to be `trim` before the end.
    pending: Ring,
    reference: Vec<f64>,
    sum: Vec<f64>,
    count: usize,
    first_avg: f64,
    last_avg: f64,
}

/// A finished dwell in relative time.
#[derive(Debug, Clone, PartialEq)]
struct RawDwell {
    start: f64,
    end: f64,
    /// Middle of the averaged samples.
    mid: f64,
    samples: usize,
    q: Vec<f64>,
}

/// Streaming dwell detector (see the module documentation).
#[derive(Debug)]
struct Detector {
    n: usize,
    threshold: f64,
    min_duration: f64,
    trim: f64,
    half_window: f64,
    /// Samples around the next one to evaluate.
    win: Ring,
    /// Index in `win` of the next sample to evaluate.
    center: usize,
    last_speed: Option<f64>,
    /// Reused buffer for the sample being evaluated.
    scratch: Vec<f64>,
    candidate: Option<Candidate>,
    spare: Option<Candidate>,
    dwells: Vec<RawDwell>,
    // Statistics for the no-dwell error.
    first_t: Option<f64>,
    last_t: f64,
    recent_t: VecDeque<f64>,
    peak: VecDeque<(f64, f64)>,
    quietest_peak: f64,
    longest_still: f64,
    min_speed: f64,
    too_short_after_trim: usize,
    /// The last raw samples (time, joints) for the 3-sample median filter, oldest first.
    raw: VecDeque<(f64, Vec<f64>)>,
    /// Reused buffer of the median sample.
    median: Vec<f64>,
}

impl Detector {
    fn new(n: usize, opts: &DwellOptions) -> Self {
        Detector {
            n,
            threshold: opts.speed_threshold,
            min_duration: opts.min_duration,
            trim: opts.trim,
            half_window: speed_half_window(opts),
            win: Ring::new(n),
            center: 0,
            last_speed: None,
            scratch: Vec::new(),
            candidate: None,
            spare: None,
            dwells: Vec::new(),
            first_t: None,
            last_t: 0.0,
            recent_t: VecDeque::new(),
            peak: VecDeque::new(),
            quietest_peak: f64::INFINITY,
            longest_still: 0.0,
            min_speed: f64::INFINITY,
            too_short_after_trim: 0,
            raw: VecDeque::with_capacity(3),
            median: Vec::new(),
        }
    }

    /// Add a raw sample; times must be non-decreasing. Each joint goes through a 3-sample
    /// median filter first (the first and last samples pass unchanged), so one corrupt
    /// sample (a flipped bit, an encoder glitch) neither splits a dwell nor shifts its mean.
    fn push(&mut self, t: f64, q: &[f64]) {
        debug_assert_eq!(q.len(), self.n);
        let mut buf = if self.raw.len() == 3 {
            self.raw.pop_front().map(|(_, b)| b).unwrap_or_default()
        } else {
            Vec::with_capacity(self.n)
        };
        buf.clear();
        buf.extend_from_slice(q);
        self.raw.push_back((t, buf));
        match self.raw.len() {
            1 => self.push_filtered(t, q),
            3 => {
                let mut m = std::mem::take(&mut self.median);
                m.clear();
                let (a, b, c) = (&self.raw[0].1, &self.raw[1].1, &self.raw[2].1);
                m.extend((0..self.n).map(|j| median3(a[j], b[j], c[j])));
                let tm = self.raw[1].0;
                self.push_filtered(tm, &m);
                self.median = m;
            }
            _ => {}
        }
    }

    /// Add a filtered sample.
    fn push_filtered(&mut self, t: f64, q: &[f64]) {
        debug_assert_eq!(q.len(), self.n);
        self.first_t.get_or_insert(t);
        self.last_t = t;
        self.win.push(t, q);
        while self.center + 1 < self.win.len() && t > self.win.t(self.center) + self.half_window {
            self.evaluate();
        }
    }

    /// Evaluate all remaining samples and close the last run.
    fn finish(&mut self) {
        // The last raw sample (not yet passed on unless it was the only one).
        if self.raw.len() >= 2
            && let Some((t, q)) = self.raw.pop_back()
        {
            self.push_filtered(t, &q);
        }
        self.raw.clear();
        while self.center < self.win.len() {
            self.evaluate();
        }
        self.close();
    }

    /// Speed of the sample at `center`, then hand it to the run logic.
    fn evaluate(&mut self) {
        let c = self.center;
        let w = &self.win;
        let tc = w.t(c);
        let mut l = 0;
        while l < c && w.t(l) < tc - self.half_window {
            l += 1;
        }
        if l == c && c > 0 {
            l = c - 1;
        }
        // The last sample within +half_window (at least the next one); scanning from the newest
        // sample is O(1) while streaming, as `push` evaluates as soon as a sample passes it.
        let mut r = w.len() - 1;
        while r > c + 1 && w.t(r) > tc + self.half_window {
            r -= 1;
        }
        let dt = w.t(r) - w.t(l);
        let speed = if r > l && dt > 0.0 {
            let mut m = 0.0f64;
            for j in 0..self.n {
                m = m.max((w.q(r, j) - w.q(l, j)).abs());
            }
            m / dt
        } else {
            self.last_speed.unwrap_or(f64::INFINITY)
        };
        self.last_speed = Some(speed);
        let mut q = std::mem::take(&mut self.scratch);
        q.clear();
        q.extend((0..self.n).map(|j| self.win.q(c, j)));
        self.feed(tc, &q, speed);
        self.scratch = q;
        self.center += 1;
        // Drop context no longer needed by later samples.
        while self.center >= 2
            && self.center < self.win.len()
            && self.win.t(0) < self.win.t(self.center) - self.half_window
        {
            self.win.pop_front();
            self.center -= 1;
        }
    }

    fn feed(&mut self, t: f64, q: &[f64], speed: f64) {
        self.statistics(t, speed);
        if speed < self.threshold {
            if self.candidate.is_none() {
                let mut cand = self.spare.take().unwrap_or_else(|| Candidate {
                    start: 0.0,
                    last: 0.0,
                    pending: Ring::new(self.n),
                    reference: Vec::new(),
                    sum: vec![0.0; self.n],
                    count: 0,
                    first_avg: 0.0,
                    last_avg: 0.0,
                });
                cand.start = t;
                cand.last = t;
                cand.pending.clear();
                cand.reference.clear();
                cand.sum.iter_mut().for_each(|s| *s = 0.0);
                cand.count = 0;
                self.candidate = Some(cand);
            }
            let trim = self.trim;
            let cand = self.candidate.as_mut().expect("candidate just set");
            cand.last = t;
            if t >= cand.start + trim {
                cand.pending.push(t, q);
            }
            while cand.pending.len() > 0 && cand.pending.t(0) <= t - trim {
                let tt = cand.pending.t(0);
                if cand.count == 0 {
                    cand.reference
                        .extend((0..cand.pending.n).map(|j| cand.pending.q(0, j)));
                    cand.first_avg = tt;
                }
                for j in 0..cand.pending.n {
                    cand.sum[j] += cand.pending.q(0, j) - cand.reference[j];
                }
                cand.count += 1;
                cand.last_avg = tt;
                cand.pending.pop_front();
            }
        } else {
            self.close();
        }
    }

    /// Close the current stationary run, keeping it if it is a dwell.
    fn close(&mut self) {
        let Some(cand) = self.candidate.take() else {
            return;
        };
        let duration = cand.last - cand.start;
        self.longest_still = self.longest_still.max(duration);
        if duration >= self.min_duration {
            if cand.count == 0 {
                self.too_short_after_trim += 1;
            } else {
                let k = cand.count as f64;
                let q = cand
                    .reference
                    .iter()
                    .zip(&cand.sum)
                    .map(|(r, s)| r + s / k)
                    .collect();
                self.dwells.push(RawDwell {
                    start: cand.start,
                    end: cand.last,
                    mid: 0.5 * (cand.first_avg + cand.last_avg),
                    samples: cand.count,
                    q,
                });
            }
        }
        self.spare = Some(cand);
    }

    /// Track the speeds seen, for the no-dwell error: lowest speed and lowest peak speed over
    /// any stretch of `min_duration` (sliding maximum with a monotonic queue).
    fn statistics(&mut self, t: f64, speed: f64) {
        self.min_speed = self.min_speed.min(speed);
        let d = self.min_duration;
        self.recent_t.push_back(t);
        while self.recent_t.len() >= 2 && self.recent_t[1] <= t - d {
            self.recent_t.pop_front();
        }
        while self.peak.back().is_some_and(|&(_, s)| s <= speed) {
            self.peak.pop_back();
        }
        self.peak.push_back((t, speed));
        let window_start = self.recent_t[0];
        while self.peak.front().is_some_and(|&(tt, _)| tt < window_start) {
            self.peak.pop_front();
        }
        if window_start <= t - d
            && let Some(&(_, s)) = self.peak.front()
        {
            self.quietest_peak = self.quietest_peak.min(s);
        }
    }

    /// Earliest time a future dwell's averaged samples can have.
    fn earliest_future(&self) -> f64 {
        match &self.candidate {
            Some(c) => c.start,
            None => {
                if self.win.len() > 0 {
                    self.win.t(0)
                } else {
                    self.last_t
                }
            }
        }
    }
}

/// The median of three numbers.
fn median3(a: f64, b: f64, c: f64) -> f64 {
    a.max(b).min(a.min(b).max(c))
}

// ---------------------------------------------------------------------------------------------
// Reading

/// Decoding role of a channel.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    JointCdr,
    JointJson,
    Label(LabelKind),
}

/// Maps message name lists to the caller's joint order, caching the last list.
#[derive(Debug, Default)]
struct JointMatcher {
    cached: Vec<Vec<u8>>,
    perm: Vec<usize>,
    valid: bool,
}

impl JointMatcher {
    /// `perm[j]` = index in the message of the caller's joint `j`, or the missing joint's index.
    fn map<'n>(
        &mut self,
        joint_names: &[String],
        names: impl ExactSizeIterator<Item = &'n [u8]> + Clone,
    ) -> Result<&[usize], usize> {
        let same = self.valid
            && names.len() == self.cached.len()
            && names
                .clone()
                .zip(&self.cached)
                .all(|(a, b)| a == b.as_slice());
        if !same {
            self.valid = false;
            self.cached.clear();
            self.cached.extend(names.map(|n| n.to_vec()));
            self.perm.clear();
            for (j, want) in joint_names.iter().enumerate() {
                match self
                    .cached
                    .iter()
                    .position(|n| n.as_slice() == want.as_bytes())
                {
                    Some(i) => self.perm.push(i),
                    None => return Err(j),
                }
            }
            self.valid = true;
        }
        Ok(&self.perm)
    }
}

/// State of one import.
struct Import<'a> {
    file: String,
    topic: &'a str,
    label_topic: Option<&'a str>,
    joint_names: &'a [String],
    detector: Detector,
    matcher: JointMatcher,
    cdr: JointStateCdr,
    q: Vec<f64>,
    messages: u64,
    t0: Option<u64>,
    previous: u64,
    label_messages: u64,
    /// (log time ns, label), time-ordered as read, consecutive duplicates collapsed.
    labels: VecDeque<(u64, String)>,
    /// Label of each finished dwell.
    dwell_labels: Vec<Option<String>>,
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl Import<'_> {
    fn joint_message(&mut self, role: Role, log_time: u64, data: &[u8]) -> Result<(), McapError> {
        let index = self.messages;
        self.messages += 1;
        let time = secs(log_time);
        let t0 = *self.t0.get_or_insert(log_time);
        if index > 0 && log_time < self.previous {
            return Err(McapError::TimeBackwards {
                file: self.file.clone(),
                topic: self.topic.to_string(),
                index,
                time,
                previous: secs(self.previous),
            });
        }
        self.previous = log_time;
        let decode_err = |reason: String| McapError::Decode {
            file: self.file.clone(),
            topic: self.topic.to_string(),
            index,
            time,
            reason,
        };
        let json;
        let (perm, position, velocity_len, effort_len, names_len) = match role {
            Role::JointCdr => {
                decode_joint_state_cdr(data, &mut self.cdr)
                    .map_err(|e| decode_err(e.to_string()))?;
                let names = self.cdr.names.iter().map(|r| &data[r.clone()]);
                let perm = self.matcher.map(self.joint_names, names);
                (
                    perm,
                    &self.cdr.position,
                    self.cdr.velocity_len,
                    self.cdr.effort_len,
                    self.cdr.names.len(),
                )
            }
            _ => {
                json = serde_json::from_slice::<JointStateJson>(data)
                    .map_err(|e| decode_err(format!("invalid JSON JointState: {e}")))?;
                let perm = self
                    .matcher
                    .map(self.joint_names, json.name.iter().map(|n| n.as_bytes()));
                (
                    perm,
                    &json.position,
                    json.velocity.len(),
                    json.effort.len(),
                    json.name.len(),
                )
            }
        };
        let perm = match perm {
            Ok(p) => p,
            Err(j) => {
                return Err(McapError::MissingJoint {
                    file: self.file.clone(),
                    topic: self.topic.to_string(),
                    joint: self.joint_names[j].clone(),
                    index,
                    time,
                    names: self
                        .matcher
                        .cached
                        .iter()
                        .map(|n| String::from_utf8_lossy(n).into_owned())
                        .collect(),
                });
            }
        };
        for (field, len, required) in [
            ("position", position.len(), true),
            ("velocity", velocity_len, false),
            ("effort", effort_len, false),
        ] {
            if len != names_len && (required || len != 0) {
                return Err(McapError::LengthMismatch {
                    file: self.file.clone(),
                    topic: self.topic.to_string(),
                    index,
                    time,
                    field: field.to_string(),
                    len,
                    names: names_len,
                });
            }
        }
        self.q.clear();
        for (j, &i) in perm.iter().enumerate() {
            let v = position[i];
            if !v.is_finite() {
                return Err(McapError::NonFinite {
                    file: self.file.clone(),
                    topic: self.topic.to_string(),
                    index,
                    time,
                    joint: self.joint_names[j].clone(),
                    value: v,
                });
            }
            self.q.push(v);
        }
        let before = self.detector.dwells.len();
        self.detector.push((log_time - t0) as f64 * 1e-9, &self.q);
        self.label_new_dwells(before);
        Ok(())
    }

    fn label_message(
        &mut self,
        kind: LabelKind,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), McapError> {
        let index = self.label_messages;
        self.label_messages += 1;
        let label = decode_label(kind, data).map_err(|reason| McapError::Decode {
            file: self.file.clone(),
            topic: self.label_topic.unwrap_or_default().to_string(),
            index,
            time: secs(log_time),
            reason: reason.to_string(),
        })?;
        if self.labels.back().is_none_or(|(_, l)| *l != label) {
            self.labels.push_back((log_time, label));
        }
        if self.labels.len() > 4096
            && let Some(t0) = self.t0
        {
            let safe = t0 + (self.detector.earliest_future().max(0.0) * 1e9) as u64;
            self.prune_labels(safe);
        }
        Ok(())
    }

    /// Drop labels that can no longer be the latest label at or before any time >= `t`.
    fn prune_labels(&mut self, t: u64) {
        while self.labels.len() >= 2 && self.labels[1].0 <= t {
            self.labels.pop_front();
        }
    }

    fn label_new_dwells(&mut self, before: usize) {
        if self.label_topic.is_none() {
            return;
        }
        let t0 = self.t0.unwrap_or(0);
        for k in before..self.detector.dwells.len() {
            let mid = t0 + (self.detector.dwells[k].mid.max(0.0) * 1e9).round() as u64;
            self.prune_labels(mid);
            let label = self
                .labels
                .front()
                .filter(|(t, _)| *t <= mid)
                .map(|(_, l)| l.clone());
            self.dwell_labels.push(label);
        }
    }
}

/// Clears the progress bar however the import ends.
struct ClearOnDrop(Option<indicatif::ProgressBar>);

impl Drop for ClearOnDrop {
    fn drop(&mut self) {
        if let Some(bar) = &self.0 {
            bar.finish_and_clear();
        }
    }
}

fn read_fully(f: &mut File, buf: &mut [u8]) -> io::Result<usize> {
    let mut done = 0;
    while done < buf.len() {
        match f.read(&mut buf[done..]) {
            Ok(0) => break,
            Ok(n) => done += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(done)
}

fn read_some(f: &mut File, buf: &mut [u8]) -> io::Result<usize> {
    loop {
        match f.read(buf) {
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            other => return other,
        }
    }
}

fn check_options(
    file: &str,
    joint_names: &[String],
    opts: &DwellOptions,
    topic: &str,
    label: Option<&str>,
) -> Result<(), McapError> {
    let bad = |reason: String| {
        Err(McapError::InvalidOptions {
            file: file.to_string(),
            reason,
        })
    };
    if !(opts.speed_threshold.is_finite() && opts.speed_threshold > 0.0) {
        return bad(format!(
            "speed_threshold = {} must be a positive number (rad/s)",
            opts.speed_threshold
        ));
    }
    if !(opts.min_duration.is_finite() && opts.min_duration > 0.0) {
        return bad(format!(
            "min_duration = {} must be a positive number (s)",
            opts.min_duration
        ));
    }
    if !(opts.trim.is_finite() && opts.trim >= 0.0) {
        return bad(format!(
            "trim = {} must be a non-negative number (s)",
            opts.trim
        ));
    }
    if 2.0 * opts.trim >= opts.min_duration {
        return bad(format!(
            "trim = {} s at both ends leaves nothing of a min_duration = {} s dwell: trim must be less than min_duration / 2",
            opts.trim, opts.min_duration
        ));
    }
    if joint_names.is_empty() {
        return bad("no joint names given".to_string());
    }
    for (i, n) in joint_names.iter().enumerate() {
        if joint_names[..i].contains(n) {
            return bad(format!("joint `{n}` is listed twice"));
        }
    }
    if label == Some(topic) {
        return bad(format!("the label topic `{topic}` is the joint topic"));
    }
    Ok(())
}

/// Read the joint states of `topic` from the MCAP file at `path` and return its stationary
/// dwells, each with the mean joint vector in the order of `joint_names`.
///
/// `label_topic`, if given, labels each dwell (see the module documentation). With `progress`,
/// an `indicatif` bar of the bytes read is drawn on stderr (hidden when stderr is not a
/// terminal). The file is streamed with bounded memory.
///
/// Errors (all naming the file): unreadable or non-MCAP file, truncated or corrupt MCAP, topic
/// not found (listing the topics present) or without messages, unsupported encoding or
/// schema, undecodable message, missing joint, mismatched array lengths, non-finite position,
/// log time going backwards, no dwell (saying which thresholds to relax), invalid options.
pub fn read_dwells(
    path: &Path,
    topic: &str,
    joint_names: &[String],
    opts: &DwellOptions,
    label_topic: Option<&str>,
    progress: bool,
) -> Result<McapImport, McapError> {
    read_dwells_files(
        &path.display().to_string(),
        &[path.to_path_buf()],
        topic,
        joint_names,
        opts,
        label_topic,
        progress,
    )
}

/// [`read_dwells`] over several MCAP files read in order as one recording (the files of a
/// split rosbag2 recording): dwells may span files, log times must not go backwards across
/// them. `name` names the recording in errors that concern it as a whole (no topic, no dwell);
/// errors inside a file name that file.
pub fn read_dwells_files(
    name: &str,
    paths: &[std::path::PathBuf],
    topic: &str,
    joint_names: &[String],
    opts: &DwellOptions,
    label_topic: Option<&str>,
    progress: bool,
) -> Result<McapImport, McapError> {
    let file = name.to_string();
    check_options(&file, joint_names, opts, topic, label_topic)?;
    let mut import = Import {
        file: file.clone(),
        topic,
        label_topic,
        joint_names,
        detector: Detector::new(joint_names.len(), opts),
        matcher: JointMatcher::default(),
        cdr: JointStateCdr::default(),
        q: Vec::with_capacity(joint_names.len()),
        messages: 0,
        t0: None,
        previous: 0,
        label_messages: 0,
        labels: VecDeque::new(),
        dwell_labels: Vec::new(),
    };
    let mut topics: BTreeSet<String> = BTreeSet::new();
    let (mut joint_seen, mut label_seen) = (false, false);
    for path in paths {
        import.file = path.display().to_string();
        visit_file(
            path,
            progress,
            &mut topics,
            |file, t, encoding, schema| {
                if t == topic {
                    joint_seen = true;
                    joint_role(file, topic, encoding, schema).map(Some)
                } else if Some(t) == label_topic {
                    label_seen = true;
                    label_role(file, t, encoding, schema).map(Some)
                } else {
                    Ok(None)
                }
            },
            |role, log_time, payload| {
                match role {
                    Role::JointCdr | Role::JointJson => {
                        import.joint_message(role, log_time, payload)?
                    }
                    Role::Label(kind) => import.label_message(kind, log_time, payload)?,
                }
                Ok(true)
            },
        )?;
    }
    let file = name.to_string();
    let topic_list = || topics.iter().cloned().collect::<Vec<_>>();
    if !joint_seen {
        return Err(McapError::TopicNotFound {
            file,
            topic: topic.to_string(),
            topics: topic_list(),
        });
    }
    if let Some(lt) = label_topic {
        if !label_seen {
            return Err(McapError::TopicNotFound {
                file,
                topic: lt.to_string(),
                topics: topic_list(),
            });
        }
        if import.label_messages == 0 {
            return Err(McapError::NoMessages {
                file,
                topic: lt.to_string(),
            });
        }
    }
    if import.messages == 0 {
        return Err(McapError::NoMessages {
            file,
            topic: topic.to_string(),
        });
    }
    let before = import.detector.dwells.len();
    import.detector.finish();
    import.label_new_dwells(before);
    let t0 = import.t0.unwrap_or(0);
    let det = &import.detector;
    if det.dwells.is_empty() {
        return Err(McapError::NoDwell {
            file,
            topic: topic.to_string(),
            messages: import.messages,
            span: det.last_t - det.first_t.unwrap_or(0.0),
            speed_threshold: opts.speed_threshold,
            min_duration: opts.min_duration,
            trim: opts.trim,
            quietest_peak: det.quietest_peak,
            longest_still: det.longest_still,
            min_speed: det.min_speed,
            too_short_after_trim: det.too_short_after_trim,
        });
    }
    let base = secs(t0);
    let mut labels = import.dwell_labels.into_iter();
    let dwells = import
        .detector
        .dwells
        .into_iter()
        .map(|d| Dwell {
            start: base + d.start,
            end: base + d.end,
            samples: d.samples,
            q: d.q,
            label: labels.next().flatten(),
        })
        .collect();
    Ok(McapImport {
        dwells,
        messages: import.messages,
        topic: topic.to_string(),
    })
}

/// The first message on `topic` of a recording (the storage files `paths` in order, MCAP or
/// `.db3`; `name` names the recording), a `std_msgs/msg/String` in CDR or a JSON object with a
/// string `data` field: e.g. the URDF a `robot_state_publisher` latches on
/// `/robot_description`. Reading stops at that message.
///
/// Errors (naming the recording or file): the topic is absent (listing the topics present),
/// has no messages, or carries another type; the message cannot be decoded.
pub fn read_first_string(
    name: &str,
    paths: &[std::path::PathBuf],
    topic: &str,
) -> Result<String, McapError> {
    let mut topics = BTreeSet::new();
    let mut seen = false;
    let mut found: Option<Result<String, McapError>> = None;
    for path in paths {
        let file = path.display().to_string();
        visit_file(
            path,
            false,
            &mut topics,
            |file, t, encoding, schema| {
                if t != topic {
                    return Ok(None);
                }
                seen = true;
                match (encoding, schema) {
                    ("cdr", "std_msgs/msg/String") => Ok(Some(LabelKind::CdrString)),
                    ("json", _) => Ok(Some(LabelKind::Json)),
                    ("cdr", _) => Err(McapError::UnexpectedSchema {
                        file: file.to_string(),
                        topic: topic.to_string(),
                        schema: schema.to_string(),
                        expected: "`std_msgs/msg/String`".to_string(),
                    }),
                    (other, _) => Err(McapError::UnsupportedEncoding {
                        file: file.to_string(),
                        topic: topic.to_string(),
                        encoding: other.to_string(),
                        schema: schema.to_string(),
                    }),
                }
            },
            |kind, log_time, payload| {
                found = Some(
                    decode_label(kind, payload).map_err(|reason| McapError::Decode {
                        file: file.clone(),
                        topic: topic.to_string(),
                        index: 0,
                        time: secs(log_time),
                        reason: reason.to_string(),
                    }),
                );
                Ok(false)
            },
        )?;
        if let Some(r) = found {
            return r;
        }
    }
    if !seen {
        return Err(McapError::TopicNotFound {
            file: name.to_string(),
            topic: topic.to_string(),
            topics: topics.into_iter().collect(),
        });
    }
    Err(McapError::NoMessages {
        file: name.to_string(),
        topic: topic.to_string(),
    })
}

/// The first bytes of an SQLite database (rosbag2's `sqlite3` storage, `.db3`).
pub const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

/// Does the file at `path` start with the SQLite magic (a `.db3` bag file)?
pub fn is_sqlite_file(path: &Path) -> bool {
    let mut head = [0u8; 16];
    File::open(path)
        .and_then(|mut f| read_fully(&mut f, &mut head))
        .is_ok_and(|n| n == head.len() && &head == SQLITE_MAGIC)
}

/// Stream the messages of one storage file of a recording, MCAP or rosbag2 sqlite3 (`.db3`,
/// told apart by the file's magic bytes), in log-time order.
///
/// `role_of(file, topic, message_encoding, schema_name)` decides for every topic (MCAP channel,
/// `.db3` `topics` row) whether its messages are wanted (`Some(role)`); `on_message(role,
/// log_time_ns, payload)` gets each wanted message and returns `false` to stop reading. Every
/// topic name is added to `topics`. Errors name the file.
pub(crate) fn visit_file<R: Copy>(
    path: &Path,
    progress: bool,
    topics: &mut BTreeSet<String>,
    role_of: impl FnMut(&str, &str, &str, &str) -> Result<Option<R>, McapError>,
    on_message: impl FnMut(R, u64, &[u8]) -> Result<bool, McapError>,
) -> Result<(), McapError> {
    kincal_model::input::check_not_special(path).map_err(|source| McapError::Io {
        file: path.display().to_string(),
        source,
    })?;
    if is_sqlite_file(path) {
        crate::db3::visit_db3(path, topics, role_of, on_message)
    } else {
        visit_mcap(path, progress, topics, role_of, on_message)
    }
}

/// [`visit_file`] for an MCAP file: streamed with bounded memory, chunk and data-section CRCs
/// checked.
fn visit_mcap<R: Copy>(
    path: &Path,
    progress: bool,
    topics: &mut BTreeSet<String>,
    mut role_of: impl FnMut(&str, &str, &str, &str) -> Result<Option<R>, McapError>,
    mut on_message: impl FnMut(R, u64, &[u8]) -> Result<bool, McapError>,
) -> Result<(), McapError> {
    let file = path.display().to_string();
    let io_err = |source| McapError::Io {
        file: file.clone(),
        source,
    };
    let mut f = File::open(path).map_err(io_err)?;
    let file_len = f.metadata().map_err(io_err)?.len();

    let mut magic = [0u8; 8];
    let got = read_fully(&mut f, &mut magic).map_err(io_err)?;
    if got < magic.len() || magic != mcap::MAGIC {
        return Err(McapError::NotMcap { file });
    }
    // No record can be longer than the file, nor (inside a compressed chunk) absurdly longer:
    // the limit turns a corrupt length into an error instead of a huge allocation.
    let record_limit =
        usize::try_from(file_len.saturating_mul(8).max(MIN_RECORD_LIMIT)).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_record_length_limit(record_limit),
    );
    reader.insert(magic.len()).copy_from_slice(&magic);
    reader.notify_read(magic.len());
    let mut offset = magic.len() as u64;

    let bar = ClearOnDrop(progress.then(|| {
        let bar = indicatif::ProgressBar::new(file_len);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{msg} [{bar:40}] {bytes}/{total_bytes} ({bytes_per_sec}, {eta})",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message(
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
        bar
    }));

    // Schema id -> (name, encoding); channel id -> role (`Some(None)`: a known channel whose
    // messages are not wanted).
    let mut schemas: Vec<Option<(String, String)>> = Vec::new();
    let mut roles: Vec<Option<Option<R>>> = Vec::new();
    let mut past_data_end = false;
    let corrupt = |offset: u64, source: mcap::McapError| match source {
        mcap::McapError::UnexpectedEof => McapError::Truncated {
            file: file.clone(),
            offset,
        },
        source => McapError::Corrupt {
            file: file.clone(),
            offset,
            source,
        },
    };

    while let Some(event) = reader.next_event() {
        match event.map_err(|e| corrupt(offset, e))? {
            LinearReadEvent::ReadRequest(need) => {
                let left = file_len.saturating_sub(offset);
                if need as u64 > left {
                    // The record claims bytes past the end of the file.
                    return Err(McapError::Truncated {
                        file,
                        offset: file_len,
                    });
                }
                let want = need
                    .max(READ_SIZE)
                    .min(usize::try_from(left).unwrap_or(usize::MAX))
                    .max(1);
                let n = read_some(&mut f, reader.insert(want)).map_err(io_err)?;
                reader.notify_read(n);
                offset += n as u64;
                if let Some(bar) = &bar.0 {
                    bar.set_position(offset);
                }
            }
            LinearReadEvent::Record { opcode, data } => match opcode {
                op::MESSAGE if !past_data_end => {
                    if data.len() < 22 {
                        return Err(corrupt(offset, mcap::McapError::UnexpectedEoc));
                    }
                    let channel = u16::from_le_bytes([data[0], data[1]]);
                    let sequence = u32::from_le_bytes(data[2..6].try_into().expect("4 bytes"));
                    let log_time = u64::from_le_bytes(data[6..14].try_into().expect("8 bytes"));
                    let payload = &data[22..];
                    let Some(role) = roles.get(channel as usize).copied().flatten() else {
                        return Err(corrupt(
                            offset,
                            mcap::McapError::UnknownChannel(sequence, channel),
                        ));
                    };
                    if let Some(role) = role
                        && !on_message(role, log_time, payload)?
                    {
                        return Ok(());
                    }
                }
                op::SCHEMA | op::CHANNEL => {
                    let record =
                        mcap::parse_record(opcode, data).map_err(|e| corrupt(offset, e))?;
                    match record {
                        mcap::records::Record::Schema { header, .. } => {
                            let id = header.id as usize;
                            if schemas.len() <= id {
                                schemas.resize(id + 1, None);
                            }
                            schemas[id] = Some((header.name, header.encoding));
                        }
                        mcap::records::Record::Channel(ch) => {
                            topics.insert(ch.topic.clone());
                            if past_data_end {
                                continue;
                            }
                            let schema = schemas
                                .get(ch.schema_id as usize)
                                .and_then(|s| s.as_ref())
                                .map(|(n, _)| n.clone())
                                .unwrap_or_default();
                            let role = role_of(&file, &ch.topic, &ch.message_encoding, &schema)?;
                            let id = ch.id as usize;
                            if roles.len() <= id {
                                roles.resize(id + 1, None);
                            }
                            roles[id] = Some(role);
                        }
                        _ => {}
                    }
                }
                op::DATA_END => past_data_end = true,
                _ => {}
            },
        }
    }
    drop(bar);
    Ok(())
}

fn joint_role(file: &str, topic: &str, encoding: &str, schema: &str) -> Result<Role, McapError> {
    match encoding {
        "cdr" => {
            if schema == JOINT_STATE_SCHEMA {
                Ok(Role::JointCdr)
            } else {
                Err(McapError::UnexpectedSchema {
                    file: file.to_string(),
                    topic: topic.to_string(),
                    schema: schema.to_string(),
                    expected: format!("`{JOINT_STATE_SCHEMA}`"),
                })
            }
        }
        "json" => Ok(Role::JointJson),
        other => Err(McapError::UnsupportedEncoding {
            file: file.to_string(),
            topic: topic.to_string(),
            encoding: other.to_string(),
            schema: schema.to_string(),
        }),
    }
}

fn label_role(file: &str, topic: &str, encoding: &str, schema: &str) -> Result<Role, McapError> {
    match encoding {
        "cdr" => match schema {
            "std_msgs/msg/String" => Ok(Role::Label(LabelKind::CdrString)),
            "std_msgs/msg/Int32" => Ok(Role::Label(LabelKind::CdrInt32)),
            _ => Err(McapError::UnexpectedSchema {
                file: file.to_string(),
                topic: topic.to_string(),
                schema: schema.to_string(),
                expected: "`std_msgs/msg/String` or `std_msgs/msg/Int32` for a label topic"
                    .to_string(),
            }),
        },
        "json" => Ok(Role::Label(LabelKind::Json)),
        other => Err(McapError::UnsupportedEncoding {
            file: file.to_string(),
            topic: topic.to_string(),
            encoding: other.to_string(),
            schema: schema.to_string(),
        }),
    }
}

// ---------------------------------------------------------------------------------------------
// Series clustering

/// Group dwells into series by their nominal tool points: single-linkage clustering, two
/// points are linked when they are at most `threshold` metres apart. Returns the series index
/// of every point, series numbered in order of first appearance. A point with a non-finite
/// coordinate is linked to nothing and forms its own series.
pub fn cluster_series(points: &[[f64; 3]], threshold: f64) -> Vec<usize> {
    let n = points.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let t2 = threshold * threshold;
    for i in 0..n {
        for j in (i + 1)..n {
            let d2: f64 = (0..3).map(|k| (points[i][k] - points[j][k]).powi(2)).sum();
            if d2 <= t2 {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                if a != b {
                    // The earlier point stays the root, so roots are first appearances.
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
    }
    let mut label = vec![usize::MAX; n];
    let mut next = 0;
    (0..n)
        .map(|i| {
            let r = root(&mut parent, i);
            if label[r] == usize::MAX {
                label[r] = next;
                next += 1;
            }
            label[r]
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Writing

/// JSON schema of the parts of `foxglove.SceneUpdate` that [`write_result_mcap`] writes.
fn scene_update_schema() -> serde_json::Value {
    use serde_json::json;
    let num = json!({"type": "number"});
    let vec3 = json!({"type": "object", "title": "foxglove.Vector3",
        "properties": {"x": num, "y": num, "z": num}, "required": ["x", "y", "z"]});
    let quat = json!({"type": "object", "title": "foxglove.Quaternion",
        "properties": {"x": num, "y": num, "z": num, "w": num}, "required": ["x", "y", "z", "w"]});
    let pose = json!({"type": "object", "title": "foxglove.Pose",
        "properties": {"position": vec3, "orientation": quat}, "required": ["position", "orientation"]});
    let color = json!({"type": "object", "title": "foxglove.Color",
        "properties": {"r": num, "g": num, "b": num, "a": num}, "required": ["r", "g", "b", "a"]});
    let time = json!({"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let duration = json!({"type": "object", "title": "duration",
        "properties": {"sec": {"type": "integer"},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let sphere = json!({"type": "object", "title": "foxglove.SpherePrimitive",
        "properties": {"pose": pose, "size": vec3, "color": color}, "required": ["pose", "size", "color"]});
    let text = json!({"type": "object", "title": "foxglove.TextPrimitive",
        "properties": {"pose": pose, "billboard": {"type": "boolean"}, "font_size": num,
                       "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}},
        "required": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"]});
    let kv = json!({"type": "object", "title": "foxglove.KeyValuePair",
        "properties": {"key": {"type": "string"}, "value": {"type": "string"}}, "required": ["key", "value"]});
    let any_array = json!({"type": "array", "items": {"type": "object"}});
    let entity = json!({"type": "object", "title": "foxglove.SceneEntity",
    "properties": {
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": duration, "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": kv},
        "arrows": any_array, "cubes": any_array,
        "spheres": {"type": "array", "items": sphere},
        "cylinders": any_array, "lines": any_array, "triangles": any_array,
        "texts": {"type": "array", "items": text},
        "models": any_array
    }});
    json!({
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene (subset written by kincal)",
        "type": "object",
        "properties": {
            "deletions": any_array,
            "entities": {"type": "array", "items": entity}
        }
    })
}

/// JSON schema of `foxglove.PointCloud`.
fn point_cloud_schema() -> serde_json::Value {
    use serde_json::json;
    let num = json!({"type": "number"});
    let vec3 = json!({"type": "object", "properties": {"x": num, "y": num, "z": num}, "required": ["x", "y", "z"]});
    let quat = json!({"type": "object",
        "properties": {"x": num, "y": num, "z": num, "w": num}, "required": ["x", "y", "z", "w"]});
    json!({
        "title": "foxglove.PointCloud",
        "description": "A collection of N-dimensional points",
        "type": "object",
        "properties": {
            "timestamp": {"type": "object", "title": "time",
                "properties": {"sec": {"type": "integer", "minimum": 0},
                               "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}},
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": vec3, "orientation": quat},
                     "required": ["position", "orientation"]},
            "point_stride": {"type": "integer", "minimum": 0},
            "fields": {"type": "array", "items": {"type": "object",
                "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                               "type": {"type": "integer", "minimum": 0, "maximum": 8}},
                "required": ["name", "offset", "type"]}},
            "data": {"type": "string", "contentEncoding": "base64"}
        },
        "required": ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"]
    })
}

/// Standard base64 with padding.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let v = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= c.len() {
                out.push(A[((v >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Frame of every exported point.
const FRAME: &str = "base_link";
const NOMINAL_COLOR: [f64; 4] = [0.2, 0.45, 1.0, 1.0];
const CALIBRATED_COLOR: [f64; 4] = [1.0, 0.55, 0.1, 1.0];

fn scene_update(series: &[SeriesPoints], log_time_ns: u64) -> serde_json::Value {
    use serde_json::json;
    let zero = json!({"sec": 0, "nsec": 0});
    let stamp = json!({"sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000});
    let identity = json!({"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0});
    let color = |c: [f64; 4]| json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]});
    let sphere = |p: &[f64; 3], c: [f64; 4], d: f64| {
        json!({
            "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": identity},
            "size": {"x": d, "y": d, "z": d},
            "color": color(c)
        })
    };
    let entities: Vec<_> = series
        .iter()
        .map(|s| {
            let d = sphere_diameter(s);
            let mut spheres: Vec<_> = s
                .nominal
                .iter()
                .map(|p| sphere(p, NOMINAL_COLOR, d))
                .collect();
            spheres.extend(s.calibrated.iter().map(|p| sphere(p, CALIBRATED_COLOR, d)));
            let pts = if s.calibrated.is_empty() {
                &s.nominal
            } else {
                &s.calibrated
            };
            let mut texts = Vec::new();
            if !pts.is_empty() {
                let k = pts.len() as f64;
                let c: Vec<f64> = (0..3)
                    .map(|i| pts.iter().map(|p| p[i]).sum::<f64>() / k)
                    .collect();
                texts.push(json!({
                    "pose": {"position": {"x": c[0], "y": c[1], "z": c[2] + 2.0 * d},
                             "orientation": identity},
                    "billboard": true, "font_size": 14.0, "scale_invariant": true,
                    "color": color([1.0, 1.0, 1.0, 1.0]), "text": s.name
                }));
            }
            json!({
                "timestamp": stamp, "frame_id": FRAME, "id": s.name, "lifetime": zero,
                "frame_locked": false,
                "metadata": [
                    {"key": "nominal_points", "value": s.nominal.len().to_string()},
                    {"key": "calibrated_points", "value": s.calibrated.len().to_string()}
                ],
                "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": [],
                "triangles": [], "texts": texts, "models": []
            })
        })
        .collect();
    let mut entities = entities;
    // The legend, above the highest point.
    let top = series
        .iter()
        .flat_map(|s| s.nominal.iter().chain(&s.calibrated))
        .fold(None::<[f64; 3]>, |m, p| match m {
            Some(m) if m[2] >= p[2] => Some(m),
            _ => Some(*p),
        })
        .unwrap_or([0.0; 3]);
    entities.push(json!({
        "timestamp": stamp, "frame_id": FRAME, "id": "legend", "lifetime": zero,
        "frame_locked": false,
        "metadata": [
            {"key": "nominal_color", "value": "blue"},
            {"key": "calibrated_color", "value": "orange"}
        ],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
        "texts": [{
            "pose": {"position": {"x": top[0], "y": top[1], "z": top[2] + 0.05}, "orientation": identity},
            "billboard": true, "font_size": 14.0, "scale_invariant": true,
            "color": color([1.0, 1.0, 1.0, 1.0]), "text": LEGEND
        }],
        "models": []
    }));
    json!({"deletions": [], "entities": entities})
}

fn point_cloud(series: &[SeriesPoints], log_time_ns: u64) -> serde_json::Value {
    use serde_json::json;
    let mut data = Vec::new();
    for (i, s) in series.iter().enumerate() {
        for (kind, pts) in [(0u32, &s.nominal), (1u32, &s.calibrated)] {
            for p in pts {
                for v in p {
                    data.extend_from_slice(&v.to_le_bytes());
                }
                data.extend_from_slice(&(i as u32).to_le_bytes());
                data.extend_from_slice(&kind.to_le_bytes());
            }
        }
    }
    json!({
        "timestamp": {"sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
        "frame_id": FRAME,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "point_stride": 32,
        "fields": [
            {"name": "x", "offset": 0, "type": 8},
            {"name": "y", "offset": 8, "type": 8},
            {"name": "z", "offset": 16, "type": 8},
            {"name": "series", "offset": 24, "type": 5},
            {"name": "calibrated", "offset": 28, "type": 5}
        ],
        "data": base64(&data)
    })
}

/// Write the nominal and calibrated tool points of each series to a Foxglove-ready MCAP at
/// `path` (channels and layout in the module documentation), atomically: through a temporary
/// file in the same directory renamed over `path` when complete.
pub fn write_result_mcap(path: &Path, series: &[SeriesPoints]) -> Result<(), McapError> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(1);
    write_result_mcap_at(path, series, now.max(1))
}

/// [`write_result_mcap`] with every message (and entity timestamp) at `log_time_ns` (ns since
/// the Unix epoch).
pub fn write_result_mcap_at(
    path: &Path,
    series: &[SeriesPoints],
    log_time_ns: u64,
) -> Result<(), McapError> {
    let file = path.display().to_string();
    for s in series {
        for (kind, pts) in [("nominal", &s.nominal), ("calibrated", &s.calibrated)] {
            if let Some((index, p)) = pts
                .iter()
                .enumerate()
                .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
            {
                return Err(McapError::InvalidPoint {
                    file,
                    series: s.name.clone(),
                    kind: kind.to_string(),
                    index,
                    point: *p,
                });
            }
        }
    }
    let io_err = |source| McapError::WriteIo {
        file: file.clone(),
        source,
    };
    let mcap_err = |source| McapError::Write {
        file: file.clone(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    // mode 0666 minus the umask, like any file a user's program creates
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let tmp = builder.tempfile_in(dir).map_err(io_err)?;
    {
        let out = BufWriter::new(tmp.as_file());
        let mut w = mcap::WriteOptions::new()
            .library(format!("kincal {}", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(mcap_err)?;
        let scene_schema =
            serde_json::to_vec(&scene_update_schema()).expect("JSON value serialises");
        let cloud_schema =
            serde_json::to_vec(&point_cloud_schema()).expect("JSON value serialises");
        let s1 = w
            .add_schema("foxglove.SceneUpdate", "jsonschema", &scene_schema)
            .map_err(mcap_err)?;
        let s2 = w
            .add_schema("foxglove.PointCloud", "jsonschema", &cloud_schema)
            .map_err(mcap_err)?;
        let meta = std::collections::BTreeMap::new();
        let c1 = w
            .add_channel(s1, "/kincal/points", "json", &meta)
            .map_err(mcap_err)?;
        let c2 = w
            .add_channel(s2, "/kincal/cloud", "json", &meta)
            .map_err(mcap_err)?;
        let mut legend = std::collections::BTreeMap::new();
        legend.insert("legend".to_string(), LEGEND.to_string());
        legend.insert("nominal_color".to_string(), "blue".to_string());
        legend.insert("calibrated_color".to_string(), "orange".to_string());
        w.write_metadata(&mcap::records::Metadata {
            name: "kincal".into(),
            metadata: legend,
        })
        .map_err(mcap_err)?;
        for (channel_id, msg) in [
            (c1, scene_update(series, log_time_ns)),
            (c2, point_cloud(series, log_time_ns)),
        ] {
            let data = serde_json::to_vec(&msg).expect("JSON value serialises");
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: 0,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            };
            w.write_to_known_channel(&header, &data).map_err(mcap_err)?;
        }
        w.finish().map_err(mcap_err)?;
        let mut out = w.into_inner();
        out.flush().map_err(io_err)?;
    }
    tmp.as_file().sync_all().map_err(io_err)?;
    tmp.persist(path).map_err(|e| io_err(e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::no_dwell_advice;

    /// Minimal XCDR1 writer for the tests.
    struct Out {
        b: Vec<u8>,
        le: bool,
    }
    impl Out {
        fn new(le: bool) -> Self {
            Out {
                b: vec![0, le as u8, 0, 0],
                le,
            }
        }
        fn pad(&mut self, n: usize) {
            while !(self.b.len() - 4).is_multiple_of(n) {
                self.b.push(0xAA); // padding content must not matter
            }
        }
        fn u32(&mut self, v: u32) {
            self.pad(4);
            self.b.extend(if self.le {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
        fn f64(&mut self, v: f64) {
            self.pad(8);
            self.b.extend(if self.le {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
        fn str(&mut self, s: &str) {
            self.u32(s.len() as u32 + 1);
            self.b.extend(s.as_bytes());
            self.b.push(0);
        }
        fn f64s(&mut self, v: &[f64]) {
            self.u32(v.len() as u32);
            v.iter().for_each(|&x| self.f64(x));
        }
    }

    fn joint_state(
        le: bool,
        frame: &str,
        names: &[&str],
        pos: &[f64],
        vel: &[f64],
        eff: &[f64],
    ) -> Vec<u8> {
        let mut o = Out::new(le);
        o.u32(1_700_000_000);
        o.u32(123_456_789);
        o.str(frame);
        o.u32(names.len() as u32);
        names.iter().for_each(|n| o.str(n));
        o.f64s(pos);
        o.f64s(vel);
        o.f64s(eff);
        o.b
    }

    fn decode(data: &[u8]) -> Result<(Vec<String>, Vec<f64>, usize, usize), CdrError> {
        let mut js = JointStateCdr::default();
        decode_joint_state_cdr(data, &mut js)?;
        let names = js
            .names
            .iter()
            .map(|r| String::from_utf8(data[r.clone()].to_vec()).unwrap())
            .collect();
        Ok((names, js.position, js.velocity_len, js.effort_len))
    }

    #[test]
    fn cdr_joint_state_decodes_in_both_byte_orders_and_any_padding() {
        // Frame ids of 0..8 characters move every later field through all alignments.
        for le in [true, false] {
            for frame in [
                "",
                "a",
                "ab",
                "abc",
                "abcd",
                "abcde",
                "base_link",
                "tool0_frame",
            ] {
                let data = joint_state(
                    le,
                    frame,
                    &["j_b", "j_a", "elbow"],
                    &[0.5, -1.25, 3.0],
                    &[0.1, 0.2, 0.3],
                    &[],
                );
                let (names, pos, nv, ne) = decode(&data).unwrap();
                assert_eq!(names, ["j_b", "j_a", "elbow"]);
                assert_eq!(pos, [0.5, -1.25, 3.0]);
                assert_eq!((nv, ne), (3, 0));
            }
        }
    }

    #[test]
    fn cdr_truncation_at_every_length_is_an_error_never_a_panic() {
        let data = joint_state(
            true,
            "base",
            &["shoulder_pan_joint", "elbow_joint"],
            &[1.0, 2.0],
            &[0.0, 0.0],
            &[0.0, 0.0],
        );
        assert!(decode(&data).is_ok());
        for n in 0..data.len() {
            let e = decode(&data[..n]).expect_err("truncated");
            if n >= 4 {
                assert!(
                    matches!(
                        e,
                        CdrError::Truncated { .. } | CdrError::TooManyElements { .. }
                    ),
                    "{n}: {e}"
                );
                assert!(e.to_string().contains("CDR"));
            }
        }
    }

    #[test]
    fn cdr_garbage_is_rejected() {
        assert_eq!(decode(&[0, 1]).unwrap_err(), CdrError::NoHeader(2));
        let mut data = joint_state(true, "", &["a"], &[1.0], &[], &[]);
        data[1] = 0x07; // XCDR2
        assert_eq!(decode(&data).unwrap_err(), CdrError::Representation(7));
        assert!(decode(&data).unwrap_err().to_string().contains("0x0007"));
        // A name count of 2^32-1 must not allocate or loop forever.
        let mut o = Out::new(true);
        o.u32(0);
        o.u32(0);
        o.str("");
        o.u32(u32::MAX);
        assert!(matches!(
            decode(&o.b).unwrap_err(),
            CdrError::TooManyElements { field: "name", .. }
        ));
        // A string length past the end.
        let mut o = Out::new(true);
        o.u32(0);
        o.u32(0);
        o.u32(1000);
        assert!(matches!(
            decode(&o.b).unwrap_err(),
            CdrError::Truncated {
                field: "header.frame_id",
                ..
            }
        ));
        // Random bytes never panic.
        let mut x = 12345u64;
        for len in 0..400 {
            let bytes: Vec<u8> = (0..len)
                .map(|i| {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    if i == 0 {
                        0
                    } else if i == 1 {
                        1
                    } else {
                        (x >> 56) as u8
                    }
                })
                .collect();
            let _ = decode(&bytes);
        }
    }

    #[test]
    fn labels_decode_from_cdr_and_json() {
        let mut o = Out::new(true);
        o.str("hole_1");
        assert_eq!(decode_label(LabelKind::CdrString, &o.b).unwrap(), "hole_1");
        let mut o = Out::new(false);
        o.u32((-7i32) as u32);
        assert_eq!(decode_label(LabelKind::CdrInt32, &o.b).unwrap(), "-7");
        assert_eq!(
            decode_label(LabelKind::Json, br#"{"data": "p2"}"#).unwrap(),
            "p2"
        );
        assert_eq!(
            decode_label(LabelKind::Json, br#"{"data": 3}"#).unwrap(),
            "3"
        );
        assert!(
            decode_label(LabelKind::Json, br#"{"x": 3}"#)
                .unwrap_err()
                .to_string()
                .contains("`data`")
        );
        assert!(decode_label(LabelKind::CdrString, &[0, 1, 0, 0, 9]).is_err());
    }

    #[test]
    fn matcher_maps_by_name_and_reports_the_missing_joint() {
        let want: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
        let mut m = JointMatcher::default();
        let msg: [&[u8]; 4] = [b"c", b"x", b"a", b"b"];
        assert_eq!(m.map(&want, msg.iter().copied()).unwrap(), &[2, 3, 0]);
        assert_eq!(m.map(&want, msg.iter().copied()).unwrap(), &[2, 3, 0]);
        let msg: [&[u8]; 2] = [b"b", b"a"];
        assert_eq!(m.map(&want, msg.iter().copied()).unwrap_err(), 2);
        // The failed list is not cached as valid.
        assert_eq!(m.map(&want, msg.iter().copied()).unwrap_err(), 2);
    }

    /// Run the detector over `(t, q)` samples.
    fn detect(samples: &[(f64, Vec<f64>)], opts: &DwellOptions) -> Detector {
        let mut d = Detector::new(samples[0].1.len(), opts);
        for (t, q) in samples {
            d.push(*t, q);
        }
        d.finish();
        d
    }

    fn noisy(t: f64, k: u64, q: f64) -> f64 {
        // Deterministic ±2e-6 noise.
        let h = (t.to_bits() ^ k).wrapping_mul(0x9E3779B97F4A7C15);
        q + 2e-6 * ((h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0)
    }

    #[test]
    fn detector_finds_dwells_at_both_ends_and_averages_after_trimming() {
        // 0-1 s still at 0, 1-2 s ramp to 1 rad (1 rad/s), 2-3 s still at 1 (to the end).
        let samples: Vec<_> = (0..375)
            .map(|i| {
                let t = i as f64 / 125.0;
                let q = if t < 1.0 {
                    0.0
                } else if t < 2.0 {
                    t - 1.0
                } else {
                    1.0
                };
                (t, vec![noisy(t, 1, q), noisy(t, 2, -q)])
            })
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert_eq!(d.dwells.len(), 2, "{:?}", d.dwells);
        let (a, b) = (&d.dwells[0], &d.dwells[1]);
        assert_eq!(a.start, 0.0);
        // The ±50 ms speed window smears the ramp start by up to 50 ms.
        assert!(a.end > 0.94 && a.end < 1.0, "{}", a.end);
        assert!(b.start > 2.0 && b.start < 2.06, "{}", b.start);
        assert!((b.end - 2.992).abs() < 1e-9);
        for dw in [a, b] {
            let expected = ((dw.end - dw.start - 0.2) * 125.0).round() as usize + 1;
            assert!(
                dw.samples.abs_diff(expected) <= 1,
                "{} vs {expected}",
                dw.samples
            );
        }
        assert!(a.q[0].abs() < 1e-6 && a.q[1].abs() < 1e-6);
        assert!((b.q[0] - 1.0).abs() < 1e-6 && (b.q[1] + 1.0).abs() < 1e-6);
    }

    #[test]
    fn detector_ignores_short_pauses_and_reports_speeds() {
        // Moving at 0.1 rad/s with a 0.3 s pause: no dwell with min_duration 0.5.
        let samples: Vec<_> = (0..500)
            .map(|i| {
                let t = i as f64 / 125.0;
                let q = if t < 2.0 {
                    0.1 * t
                } else if t < 2.3 {
                    0.2
                } else {
                    0.2 + 0.1 * (t - 2.3)
                };
                (t, vec![q])
            })
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert!(d.dwells.is_empty());
        assert!(
            d.longest_still > 0.15 && d.longest_still < 0.3,
            "{}",
            d.longest_still
        );
        assert!((d.quietest_peak - 0.1).abs() < 1e-9, "{}", d.quietest_peak);
        assert!(d.min_speed < 1e-12);
        // Accepted with a shorter min_duration.
        let opts = DwellOptions {
            min_duration: 0.2,
            trim: 0.05,
            ..Default::default()
        };
        let d = detect(&samples, &opts);
        assert_eq!(d.dwells.len(), 1);
        assert!((d.dwells[0].q[0] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn detector_handles_low_rates_and_repeated_timestamps() {
        // 2 Hz: a 3 s dwell keeps samples after trimming 0.1 s.
        let samples: Vec<_> = (0..12)
            .map(|i| {
                (
                    i as f64 * 0.5,
                    vec![if i < 7 { 1.0 } else { 1.0 + i as f64 }],
                )
            })
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert_eq!(d.dwells.len(), 1);
        assert_eq!(d.dwells[0].q, vec![1.0]);
        // Duplicated timestamps do not break a dwell.
        let samples: Vec<_> = (0..200)
            .map(|i| ((i / 2) as f64 / 125.0, vec![0.3]))
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert_eq!(d.dwells.len(), 1);
        // A single sample is no dwell.
        let d = detect(&[(0.0, vec![0.0])], &DwellOptions::default());
        assert!(d.dwells.is_empty());
    }

    #[test]
    fn cluster_series_links_within_threshold_in_order_of_appearance() {
        let p = [
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [1.005, 0.0, 0.0],
            [0.0, 0.009, 0.0],
            [0.0, 0.018, 0.0],
            [5.0, 5.0, 5.0],
        ];
        // Single linkage chains [1] - [3] - [4] (9 mm steps) at 1 cm.
        assert_eq!(cluster_series(&p, 0.01), vec![0, 1, 0, 1, 1, 2]);
        assert_eq!(cluster_series(&p, 0.001), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(cluster_series(&p, 100.0), vec![0; 6]);
        assert!(cluster_series(&[], 0.01).is_empty());
        assert_eq!(
            cluster_series(&[[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]], 0.01),
            vec![0, 1, 1]
        );
    }

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (a, b) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(a.as_bytes()), b);
        }
        assert_eq!(base64(&[0xff, 0xfe, 0x00]), "//4A");
    }

    #[test]
    fn no_dwell_advice_names_the_thresholds() {
        let s = no_dwell_advice(0.01, 0.5, 0.1, 0.02, 0.3, 1e-5, 0);
        assert!(
            s.contains("Raise speed_threshold above 2.000e-2")
                && s.contains("lower min_duration below 0.300"),
            "{s}"
        );
        let s = no_dwell_advice(0.01, 0.5, 0.1, f64::INFINITY, 0.0, 1e-5, 0);
        assert!(s.contains("shorter than min_duration"), "{s}");
        let s = no_dwell_advice(0.01, 0.5, 0.2, 0.001, 3.0, 1e-5, 2);
        assert!(s.contains("lower trim"), "{s}");
    }
}
