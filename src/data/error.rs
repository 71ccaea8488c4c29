//! The error of recording import and export (MCAP and rosbag2 `.db3`), shared by
//! [`crate::mcap`] and [`crate::db3`].

use std::io;

/// Errors of MCAP import and export. Every message names the file, and the topic, joint,
/// message or threshold concerned.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    /// The file cannot be opened or read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// File.
        file: String,
        /// Cause.
        source: io::Error,
    },
    /// The file does not start with the MCAP magic.
    #[error(
        "{file}: not an MCAP file (it does not start with the MCAP magic bytes \\x89MCAP0\\r\\n)"
    )]
    NotMcap {
        /// File.
        file: String,
    },
    /// The file ends in the middle of a record or before its footer.
    #[error(
        "{file}: truncated MCAP file: it ends in the middle of a record or before the footer, \
         after {offset} bytes (was the recording interrupted? `mcap recover` can repair it)"
    )]
    Truncated {
        /// File.
        file: String,
        /// Bytes read when the end was reached.
        offset: u64,
    },
    /// The MCAP structure is invalid (bad record, CRC mismatch, unknown compression...).
    #[error("{file}: invalid MCAP data (within the first {offset} bytes): {source}")]
    Corrupt {
        /// File.
        file: String,
        /// Bytes read when the problem was found.
        offset: u64,
        /// What the mcap reader reported.
        source: mcap::McapError,
    },
    /// No channel has the requested topic.
    #[error("{file}: topic `{topic}` not found; topics in the file: {}", list(.topics))]
    TopicNotFound {
        /// File.
        file: String,
        /// Requested topic.
        topic: String,
        /// Topics present in the file.
        topics: Vec<String>,
    },
    /// The topic exists but has no messages.
    #[error("{file}: topic `{topic}` has no messages")]
    NoMessages {
        /// File.
        file: String,
        /// Topic.
        topic: String,
    },
    /// The topic's message encoding is not supported.
    #[error(
        "{file}: topic `{topic}` has message encoding `{encoding}` (schema `{schema}`); \
         supported encodings: `cdr` (ROS 2) and `json`"
    )]
    UnsupportedEncoding {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Message encoding of the channel.
        encoding: String,
        /// Schema name of the channel (empty if none).
        schema: String,
    },
    /// The topic carries another message type than expected.
    #[error("{file}: topic `{topic}` carries `{schema}`, expected {expected}")]
    UnexpectedSchema {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Schema name found.
        schema: String,
        /// What was expected.
        expected: String,
    },
    /// A message cannot be decoded (truncated CDR, bad JSON...).
    #[error(
        "{file}: topic `{topic}`, message {index} (log time {time:.6} s): cannot decode: {reason}"
    )]
    Decode {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Index of the message on its topic, from 0.
        index: u64,
        /// Log time of the message, s.
        time: f64,
        /// What is wrong.
        reason: String,
    },
    /// A requested joint is not named in a message.
    #[error(
        "{file}: topic `{topic}`, message {index} (log time {time:.6} s): joint `{joint}` is \
         missing; the message names {}", list(.names)
    )]
    MissingJoint {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// The missing joint.
        joint: String,
        /// Index of the message on its topic, from 0.
        index: u64,
        /// Log time of the message, s.
        time: f64,
        /// Joint names in the message.
        names: Vec<String>,
    },
    /// An array of a message has a different length from `name`.
    #[error(
        "{file}: topic `{topic}`, message {index} (log time {time:.6} s): `{field}` has {len} \
         values but `name` has {names}"
    )]
    LengthMismatch {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Index of the message on its topic, from 0.
        index: u64,
        /// Log time of the message, s.
        time: f64,
        /// `position`, `velocity` or `effort`.
        field: String,
        /// Its length.
        len: usize,
        /// Length of `name`.
        names: usize,
    },
    /// A joint position is NaN or infinite.
    #[error(
        "{file}: topic `{topic}`, message {index} (log time {time:.6} s): position of joint `{joint}` is {value}"
    )]
    NonFinite {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Index of the message on its topic, from 0.
        index: u64,
        /// Log time of the message, s.
        time: f64,
        /// Joint.
        joint: String,
        /// The value.
        value: f64,
    },
    /// Log times on the joint topic go backwards.
    #[error(
        "{file}: topic `{topic}`, message {index}: log time {time:.6} s is before the previous \
         message's {previous:.6} s; the importer needs the topic in log-time order (rewrite the \
         file sorted by log time)"
    )]
    TimeBackwards {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Index of the message on its topic, from 0.
        index: u64,
        /// Its log time, s.
        time: f64,
        /// Log time of the previous message, s.
        previous: f64,
    },
    /// No stationary interval satisfies the options.
    #[error(
        "{file}: topic `{topic}`: no dwell found in {messages} messages spanning {span:.3} s \
         (a dwell needs the joint speed below speed_threshold = {speed_threshold} rad/s for at \
         least min_duration = {min_duration} s). {}",
        no_dwell_advice(*.speed_threshold, *.min_duration, *.trim, *.quietest_peak, *.longest_still, *.min_speed, *.too_short_after_trim)
    )]
    NoDwell {
        /// File.
        file: String,
        /// Topic.
        topic: String,
        /// Messages on the topic.
        messages: u64,
        /// Time from first to last message, s.
        span: f64,
        /// The threshold used, rad/s.
        speed_threshold: f64,
        /// The minimum duration used, s.
        min_duration: f64,
        /// The trim used, s.
        trim: f64,
        /// Lowest peak speed over any stretch of `min_duration`, rad/s (infinite if the
        /// recording is shorter than `min_duration`).
        quietest_peak: f64,
        /// Longest stretch below the threshold, s.
        longest_still: f64,
        /// Lowest speed seen at any sample, rad/s.
        min_speed: f64,
        /// Stationary intervals long enough but left with no sample after trimming.
        too_short_after_trim: usize,
    },
    /// The options or joint names cannot be used.
    #[error("{file}: invalid import options: {reason}")]
    InvalidOptions {
        /// File.
        file: String,
        /// What is wrong.
        reason: String,
    },
    /// A point to export is NaN or infinite.
    #[error("{file}: series `{series}`: {kind} point {index} is not finite: {point:?}")]
    InvalidPoint {
        /// File.
        file: String,
        /// Series name.
        series: String,
        /// `nominal` or `calibrated`.
        kind: String,
        /// Index of the point in its list.
        index: usize,
        /// The point.
        point: [f64; 3],
    },
    /// A rosbag2 sqlite3 file (`.db3`) cannot be read: not a database, corrupt, missing
    /// tables or columns, an invalid row.
    #[error("{file}: rosbag2 sqlite3 storage (.db3): {message}")]
    Db3 {
        /// File.
        file: String,
        /// What is wrong (what SQLite reported, or the table, column and row at fault).
        message: String,
    },
    /// Writing the result file failed.
    #[error("{file}: cannot write: {source}")]
    WriteIo {
        /// File.
        file: String,
        /// Cause.
        source: io::Error,
    },
    /// The MCAP writer failed.
    #[error("{file}: cannot write MCAP: {source}")]
    Write {
        /// File.
        file: String,
        /// What the mcap writer reported.
        source: mcap::McapError,
    },
}

fn list(items: &[String]) -> String {
    if items.is_empty() {
        "(none)".to_string()
    } else {
        items
            .iter()
            .map(|s| format!("`{s}`"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

pub(crate) fn no_dwell_advice(
    threshold: f64,
    min_duration: f64,
    trim: f64,
    quietest_peak: f64,
    longest_still: f64,
    min_speed: f64,
    too_short_after_trim: usize,
) -> String {
    if too_short_after_trim > 0 {
        return format!(
            "{too_short_after_trim} stationary interval(s) were long enough but kept no sample after \
             trimming trim = {trim} s at both ends (the sample rate is too low): lower trim or raise \
             min_duration"
        );
    }
    if !quietest_peak.is_finite() {
        return format!(
            "The recording is shorter than min_duration (lowest speed seen {min_speed:.3e} rad/s): \
             lower min_duration"
        );
    }
    let mut s = format!(
        "Speeds seen: the quietest {min_duration} s stretch peaked at {quietest_peak:.3e} rad/s and \
         the lowest speed was {min_speed:.3e} rad/s; the longest stretch below the threshold lasted \
         {longest_still:.3} s."
    );
    if quietest_peak >= threshold {
        s.push_str(&format!(
            " Raise speed_threshold above {quietest_peak:.3e} rad/s"
        ));
        if longest_still > 0.0 {
            s.push_str(&format!(
                " or lower min_duration below {longest_still:.3} s"
            ));
        }
        s.push('.');
    }
    s
}
