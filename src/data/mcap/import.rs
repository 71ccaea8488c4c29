//! Importing a recording: joint states (and labels) of the chosen topics matched by joint
//! name and turned into stationary dwells ([`read_dwells`], [`read_dwells_files`]), or the
//! first string of a topic ([`read_first_string`]).

use std::collections::{BTreeSet, VecDeque};
use std::path::Path;

use crate::error::McapError;
use crate::mcap::decode::{
    JointStateCdr, JointStateJson, LabelKind, decode_joint_state_cdr, decode_label,
};
use crate::mcap::dwell::{Detector, Dwell, DwellOptions};
use crate::mcap::visit::visit_file;

/// Schema name of ROS 2 joint states.
const JOINT_STATE_SCHEMA: &str = "sensor_msgs/msg/JointState";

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
