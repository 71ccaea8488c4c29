//! Measured poses (or points) of a recording averaged over time windows, the dwells of the
//! joint topic ([`read_window_means`]).

use std::collections::BTreeSet;
use std::path::PathBuf;

use crate::error::McapError;
use crate::mcap::decode::{PoseMsg, decode_pose_cdr, decode_pose_json};
use crate::mcap::visit::visit_file;

/// Schema name of ROS 2 stamped poses.
pub const POSE_STAMPED_SCHEMA: &str = "geometry_msgs/msg/PoseStamped";

/// Schema name of ROS 2 stamped points.
pub const POINT_STAMPED_SCHEMA: &str = "geometry_msgs/msg/PointStamped";

/// What a measurement topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasuredKind {
    /// `geometry_msgs/msg/PoseStamped`: position and orientation.
    Pose,
    /// `geometry_msgs/msg/PointStamped`: a position.
    Point,
}

/// The mean of the samples of one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanPose {
    /// Mean position, in the message's unit (m for ROS).
    pub position: [f64; 3],
    /// Mean orientation `x, y, z, w` (unit norm, `w >= 0`), for [`MeasuredKind::Pose`]: the
    /// samples' unit quaternions sign-aligned with the window's first one, summed and
    /// normalised (the chordal mean).
    pub orientation: Option<[f64; 4]>,
    /// Samples averaged.
    pub samples: usize,
}

/// The sums of one window.
#[derive(Debug, Clone, Copy, Default)]
struct Sum {
    p: [f64; 3],
    q: [f64; 4],
    first: Option<[f64; 4]>,
    n: usize,
}

/// Per window `[start, end]` (s since the epoch, sorted, not overlapping), the mean of the
/// samples of `topic` whose time lies inside it (`None` for a window without a sample). The
/// time of a sample is its `header.stamp` when set (non-zero), else its log time. The storage
/// files `paths` are read in order (MCAP or `.db3`); `name` names the recording in errors that
/// concern it as a whole.
///
/// Errors (naming the file and topic): the topic is absent (listing the topics present), has
/// no messages, carries another type than `kind`'s (CDR) or another encoding than `cdr` or
/// `json`; a message cannot be decoded; a value is not finite; a quaternion has norm 0.
pub fn read_window_means(
    name: &str,
    paths: &[PathBuf],
    topic: &str,
    kind: MeasuredKind,
    windows: &[(f64, f64)],
    progress: bool,
) -> Result<Vec<Option<MeanPose>>, McapError> {
    let mut topics = BTreeSet::new();
    let mut seen = false;
    let mut index: u64 = 0;
    let mut sums = vec![Sum::default(); windows.len()];
    for path in paths {
        let file = path.display().to_string();
        visit_file(
            path,
            progress,
            &mut topics,
            |file, t, encoding, schema| {
                if t != topic {
                    return Ok(None);
                }
                seen = true;
                role(file, topic, kind, encoding, schema).map(Some)
            },
            |json, log_time, payload| {
                let time = log_time as f64 * 1e-9;
                let decode_err = |reason: String| McapError::Decode {
                    file: file.clone(),
                    topic: topic.to_string(),
                    index,
                    time,
                    reason,
                };
                let with_q = kind == MeasuredKind::Pose;
                let msg = if json {
                    decode_pose_json(payload, with_q).map_err(|e| decode_err(e.to_string()))?
                } else {
                    decode_pose_cdr(payload, with_q).map_err(|e| decode_err(e.to_string()))?
                };
                let msg = checked(msg).map_err(|e| decode_err(e.to_string()))?;
                index += 1;
                let t = msg.stamp_ns.map_or(time, |s| s as f64 * 1e-9);
                let k = windows.partition_point(|w| w.1 < t);
                if let Some(w) = windows.get(k)
                    && w.0 <= t
                {
                    add(&mut sums[k], &msg);
                }
                Ok(true)
            },
        )?;
    }
    if !seen {
        return Err(McapError::TopicNotFound {
            file: name.to_string(),
            topic: topic.to_string(),
            topics: topics.into_iter().collect(),
        });
    }
    if index == 0 {
        return Err(McapError::NoMessages {
            file: name.to_string(),
            topic: topic.to_string(),
        });
    }
    Ok(sums.iter().map(mean).collect())
}

/// The role of the measurement topic: `true` for JSON, `false` for CDR of `kind`'s schema.
fn role(
    file: &str,
    topic: &str,
    kind: MeasuredKind,
    encoding: &str,
    schema: &str,
) -> Result<bool, McapError> {
    let want = match kind {
        MeasuredKind::Pose => POSE_STAMPED_SCHEMA,
        MeasuredKind::Point => POINT_STAMPED_SCHEMA,
    };
    match encoding {
        "cdr" if schema == want => Ok(false),
        "cdr" => Err(McapError::UnexpectedSchema {
            file: file.to_string(),
            topic: topic.to_string(),
            schema: schema.to_string(),
            expected: format!("`{want}`"),
        }),
        "json" => Ok(true),
        other => Err(McapError::UnsupportedEncoding {
            file: file.to_string(),
            topic: topic.to_string(),
            encoding: other.to_string(),
            schema: schema.to_string(),
        }),
    }
}

/// Why a decoded sample cannot be used.
#[derive(Debug, thiserror::Error)]
enum SampleError {
    /// A value is NaN or infinite.
    #[error("{field} is {value}")]
    NonFinite { field: String, value: f64 },
    /// The quaternion is (nearly) zero.
    #[error("orientation ({}, {}, {}, {}) has norm {norm:e}: not a rotation", .q[0], .q[1], .q[2], .q[3])]
    ZeroNorm { q: [f64; 4], norm: f64 },
}

/// The message with its quaternion normalised, or why it cannot be used.
fn checked(mut msg: PoseMsg) -> Result<PoseMsg, SampleError> {
    if let Some(i) = msg.position.iter().position(|v| !v.is_finite()) {
        return Err(SampleError::NonFinite {
            field: format!("position {}", ["x", "y", "z"][i]),
            value: msg.position[i],
        });
    }
    if let Some(q) = &mut msg.orientation {
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite {
                field: format!("orientation {}", ["x", "y", "z", "w"][i]),
                value: q[i],
            });
        }
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm < 1e-9 {
            return Err(SampleError::ZeroNorm { q: *q, norm });
        }
        q.iter_mut().for_each(|v| *v /= norm);
    }
    Ok(msg)
}

fn add(s: &mut Sum, msg: &PoseMsg) {
    for (a, b) in s.p.iter_mut().zip(msg.position) {
        *a += b;
    }
    if let Some(q) = msg.orientation {
        let r = *s.first.get_or_insert(q);
        let sign = if (0..4).map(|i| q[i] * r[i]).sum::<f64>() < 0.0 {
            -1.0
        } else {
            1.0
        };
        for (a, b) in s.q.iter_mut().zip(q) {
            *a += sign * b;
        }
    }
    s.n += 1;
}

fn mean(s: &Sum) -> Option<MeanPose> {
    if s.n == 0 {
        return None;
    }
    let n = s.n as f64;
    let orientation = s.first.map(|_| {
        let norm = s.q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let sign = if s.q[3] < 0.0 { -1.0 } else { 1.0 };
        s.q.map(|v| sign * v / norm)
    });
    Some(MeanPose {
        position: s.p.map(|v| v / n),
        orientation,
        samples: s.n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_mean_aligns_signs_and_normalises() {
        let mut s = Sum::default();
        // a rotation of 0.2 rad about z written with both signs, scattered by +-0.01 rad
        let q = |a: f64| [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()];
        for (a, sign) in [(0.19, 1.0), (0.21, -1.0), (0.2, -1.0)] {
            let m = PoseMsg {
                stamp_ns: None,
                position: [1.0, 2.0, a],
                orientation: Some(q(a).map(|v| sign * v)),
            };
            add(&mut s, &checked(m).unwrap());
        }
        let m = mean(&s).unwrap();
        let want = q(0.2);
        for i in 0..4 {
            // the chordal mean of three angles symmetric about 0.2: exactly 0.2 up to rounding
            assert!((m.orientation.unwrap()[i] - want[i]).abs() < 1e-12, "{m:?}");
        }
        assert!((m.position[2] - 0.2).abs() < 1e-15 && m.samples == 3);
        assert!(mean(&Sum::default()).is_none());
    }

    #[test]
    fn bad_samples_are_refused() {
        let m = |p: [f64; 3], q: [f64; 4]| PoseMsg {
            stamp_ns: None,
            position: p,
            orientation: Some(q),
        };
        let e = checked(m([0.0; 3], [0.0; 4])).unwrap_err().to_string();
        assert!(e.contains("norm 0e0"), "{e}");
        let e = checked(m([0.0, f64::NAN, 0.0], [0.0, 0.0, 0.0, 1.0]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("position y is NaN"), "{e}");
        let e = checked(m([0.0; 3], [0.0, 0.0, f64::INFINITY, 1.0]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("orientation z is inf"), "{e}");
        let q = checked(m([0.0; 3], [0.0, 0.0, 0.0, 2.0])).unwrap();
        assert_eq!(q.orientation, Some([0.0, 0.0, 0.0, 1.0]));
    }
}
