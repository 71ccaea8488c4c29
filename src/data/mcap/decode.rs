//! Message decoding of the joint and label topics: ROS 2 CDR (XCDR1, decoded by hand:
//! `sensor_msgs/msg/JointState`, `std_msgs/msg/String`, `std_msgs/msg/Int32`) and JSON.

use std::ops::Range;

/// What is wrong with a CDR buffer.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum CdrError {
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

/// A decoded `geometry_msgs/msg/PoseStamped` (or `PointStamped`: no orientation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PoseMsg {
    /// `header.stamp` in ns since the epoch, `None` when it is zero (not set).
    pub(super) stamp_ns: Option<u64>,
    /// `pose.position` (or `point`).
    pub(super) position: [f64; 3],
    /// `pose.orientation` as `x, y, z, w` (`None` for a point).
    pub(super) orientation: Option<[f64; 4]>,
}

/// The stamp of a header in ns (`None` for a zero or negative stamp).
fn stamp(sec: i64, nanosec: u64) -> Option<u64> {
    (sec > 0 || (sec == 0 && nanosec > 0)).then(|| {
        (sec as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(nanosec)
    })
}

/// Decode a CDR `geometry_msgs/msg/PoseStamped` (`orientation`) or `PointStamped`: the
/// header (`stamp.sec`, `stamp.nanosec`, `frame_id`), then `float64` x, y, z (aligned to 8
/// bytes after the header's string) and, for a pose, the quaternion x, y, z, w.
pub(super) fn decode_pose_cdr(data: &[u8], orientation: bool) -> Result<PoseMsg, CdrError> {
    let mut c = Cdr::new(data)?;
    let sec = c.i32("header.stamp.sec")?;
    let nanosec = c.u32("header.stamp.nanosec")?;
    c.string("header.frame_id")?;
    let mut f = |field: &'static str| -> Result<f64, CdrError> {
        c.align(8);
        let b = c.take(8, field)?;
        Ok(c.f64_from(b))
    };
    let (px, py, pz) = if orientation {
        ("pose.position.x", "pose.position.y", "pose.position.z")
    } else {
        ("point.x", "point.y", "point.z")
    };
    let position = [f(px)?, f(py)?, f(pz)?];
    let orientation = if orientation {
        Some([
            f("pose.orientation.x")?,
            f("pose.orientation.y")?,
            f("pose.orientation.z")?,
            f("pose.orientation.w")?,
        ])
    } else {
        None
    };
    Ok(PoseMsg {
        stamp_ns: stamp(i64::from(sec), u64::from(nanosec)),
        position,
        orientation,
    })
}

/// Why a JSON pose or point cannot be decoded.
#[derive(Debug, thiserror::Error)]
pub(super) enum PoseJsonError {
    /// Not JSON.
    #[error("invalid JSON: {0}")]
    Json(serde_json::Error),
    /// A field is missing.
    #[error("the JSON object has no `{0}`")]
    Missing(String),
    /// A field is not a number.
    #[error("`{path}` is not a number: {value}")]
    NotNumber {
        /// The field.
        path: String,
        /// What it holds.
        value: String,
    },
}

/// Decode a JSON `PoseStamped` (`{"header": {"stamp": {"sec", "nanosec"}}, "pose":
/// {"position": {x, y, z}, "orientation": {x, y, z, w}}}`) or `PointStamped` (`"point"` in
/// place of `"pose"`); the header is optional.
pub(super) fn decode_pose_json(data: &[u8], orientation: bool) -> Result<PoseMsg, PoseJsonError> {
    let v: serde_json::Value = serde_json::from_slice(data).map_err(PoseJsonError::Json)?;
    let num = |v: &serde_json::Value, path: &str| -> Result<f64, PoseJsonError> {
        let mut at = v;
        for k in path.split('.') {
            at = at
                .get(k)
                .ok_or_else(|| PoseJsonError::Missing(path.to_string()))?;
        }
        at.as_f64().ok_or_else(|| PoseJsonError::NotNumber {
            path: path.to_string(),
            value: at.to_string(),
        })
    };
    let (position, orientation) = if orientation {
        let q = ["x", "y", "z", "w"].map(|k| num(&v, &format!("pose.orientation.{k}")));
        let [x, y, z, w] = q;
        (
            ["x", "y", "z"].map(|k| num(&v, &format!("pose.position.{k}"))),
            Some([x?, y?, z?, w?]),
        )
    } else {
        (
            ["x", "y", "z"].map(|k| num(&v, &format!("point.{k}"))),
            None,
        )
    };
    let [x, y, z] = position;
    let int = |k: &str| {
        (v.get("header").and_then(|h| h.get("stamp")))
            .and_then(|s| s.get(k))
            .and_then(serde_json::Value::as_i64)
    };
    let stamp_ns = match (int("sec"), int("nanosec").or_else(|| int("nsec"))) {
        (Some(s), Some(n)) => stamp(s, u64::try_from(n).unwrap_or(0)),
        (Some(s), None) => stamp(s, 0),
        _ => None,
    };
    Ok(PoseMsg {
        stamp_ns,
        position: [x?, y?, z?],
        orientation,
    })
}

/// A decoded `sensor_msgs/msg/JointState`, reusing its buffers between messages. Names are byte
/// ranges into the message data.
#[derive(Debug, Default)]
pub(super) struct JointStateCdr {
    pub(super) names: Vec<Range<usize>>,
    pub(super) position: Vec<f64>,
    pub(super) velocity_len: usize,
    pub(super) effort_len: usize,
}

/// Decode a CDR `sensor_msgs/msg/JointState` into `out`.
pub(super) fn decode_joint_state_cdr(data: &[u8], out: &mut JointStateCdr) -> Result<(), CdrError> {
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
pub(super) struct JointStateJson {
    pub(super) name: Vec<String>,
    pub(super) position: Vec<f64>,
    #[serde(default)]
    pub(super) velocity: Vec<f64>,
    #[serde(default)]
    pub(super) effort: Vec<f64>,
}

/// How label messages are decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum LabelKind {
    CdrString,
    CdrInt32,
    Json,
}

/// Why a label message cannot be decoded.
#[derive(Debug, thiserror::Error)]
pub(super) enum LabelError {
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

pub(super) fn decode_label(kind: LabelKind, data: &[u8]) -> Result<String, LabelError> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
