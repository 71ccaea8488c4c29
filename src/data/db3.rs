//! rosbag2's sqlite3 storage (`.db3`, the default of ROS 2 releases before Iron): the tables
//! `topics(id, name, type, serialization_format, ...)` and `messages(id, topic_id, timestamp,
//! data)`, read with the bundled SQLite of `rusqlite`. Payloads are the same CDR messages as in
//! an MCAP recording, so [`crate::mcap`] decodes them alike (same dwell detection, same
//! series grouping).
//!
//! The file is opened read-only; without a `-wal` file beside it, as immutable (no locks, no
//! journal files created, so a bag on a read-only medium reads). Messages of the wanted topics
//! come in `ORDER BY timestamp, id` (rosbag2's own read order). A message longer than
//! [`MAX_MESSAGE_BYTES`] is an error before its bytes are loaded; corrupt or truncated files
//! are errors from SQLite's own checks (`PRAGMA cell_size_check`), never a crash.

use std::collections::BTreeSet;
use std::path::Path;

use rusqlite::{Connection, OpenFlags, types::ValueRef};

use crate::error::McapError;

/// Largest message payload read from a `.db3`, bytes.
pub const MAX_MESSAGE_BYTES: i64 = 64 * 1024 * 1024;

fn uri_of(path: &Path) -> Option<String> {
    let s = path.to_str()?;
    let mut uri = String::from("file:");
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"/._-~".contains(&b) {
            uri.push(b as char);
        } else {
            uri.push_str(&format!("%{b:02X}"));
        }
    }
    uri.push_str("?immutable=1");
    Some(uri)
}

fn open(path: &Path) -> rusqlite::Result<Connection> {
    let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX;
    let mut wal = path.as_os_str().to_owned();
    wal.push("-wal");
    match uri_of(path) {
        Some(uri) if !Path::new(&wal).exists() => {
            Connection::open_with_flags(uri, flags | OpenFlags::SQLITE_OPEN_URI)
        }
        _ => Connection::open_with_flags(path, flags),
    }
}

/// A database file shorter than its header says (an interrupted copy or recording) is refused
/// before SQLite reads it: SQLite zero-fills a short last page, which could drop messages
/// silently. Without a `-wal` file, the file must hold whole pages, and at least the page
/// count of the header when that count is valid (its change counter matches).
fn check_size(path: &Path) -> Result<(), SizeError> {
    use std::io::Read;
    let mut wal = path.as_os_str().to_owned();
    wal.push("-wal");
    if Path::new(&wal).exists() {
        return Ok(());
    }
    let mut f = std::fs::File::open(path).map_err(SizeError::Read)?;
    let len = f.metadata().map_err(SizeError::Read)?.len();
    let mut h = [0u8; 100];
    if len < h.len() as u64 {
        return Err(SizeError::ShorterThanHeader { len });
    }
    f.read_exact(&mut h).map_err(SizeError::Read)?;
    let be32 = |o: usize| u32::from_be_bytes([h[o], h[o + 1], h[o + 2], h[o + 3]]);
    let page = match u16::from_be_bytes([h[16], h[17]]) {
        1 => 65536u64,
        p if p >= 512 && p.is_power_of_two() => p as u64,
        p => return Err(SizeError::PageSize(p)),
    };
    if len % page != 0 {
        return Err(SizeError::PartialPage { len, page });
    }
    let pages = be32(28) as u64;
    if pages != 0 && be32(24) == be32(92) && len < pages * page {
        return Err(SizeError::FewerPages { len, pages, page });
    }
    Ok(())
}

/// Why [`check_size`] refuses a database file (the caller names the file).
#[derive(Debug, thiserror::Error)]
enum SizeError {
    /// The file cannot be opened or read.
    #[error("cannot read: {0}")]
    Read(std::io::Error),
    /// Shorter than SQLite's 100-byte header.
    #[error(
        "truncated database file: {len} bytes, shorter than the 100-byte header{}",
        INTERRUPTED
    )]
    ShorterThanHeader {
        /// File length, bytes.
        len: u64,
    },
    /// The header's page size is not a power of two in 512..=65536.
    #[error("not a valid SQLite database (page size {0} in its header)")]
    PageSize(u16),
    /// The file does not hold whole pages.
    #[error(
        "truncated database file: {len} bytes is not a whole number of {page}-byte pages{}",
        INTERRUPTED
    )]
    PartialPage {
        /// File length, bytes.
        len: u64,
        /// Page size, bytes.
        page: u64,
    },
    /// Shorter than the (valid) page count of the header.
    #[error(
        "truncated database file: {len} bytes, but its header counts {pages} pages of {page} \
         bytes{}",
        INTERRUPTED
    )]
    FewerPages {
        /// File length, bytes.
        len: u64,
        /// Page count of the header.
        pages: u64,
        /// Page size, bytes.
        page: u64,
    },
}

/// The end of every "truncated database file" message.
const INTERRUPTED: &str = " (was the recording or the copy interrupted?)";

/// Visit the messages of a `.db3` file: see [`crate::mcap`]'s `visit_file` (same
/// contract: `role_of(file, topic, serialization_format, type)` per `topics` row,
/// `on_message(role, timestamp_ns, data)` per wanted message in time order, `false` stops).
pub(crate) fn visit_db3<R: Copy>(
    path: &Path,
    topics: &mut BTreeSet<String>,
    mut role_of: impl FnMut(&str, &str, &str, &str) -> Result<Option<R>, McapError>,
    mut on_message: impl FnMut(R, u64, &[u8]) -> Result<bool, McapError>,
) -> Result<(), McapError> {
    let file = path.display().to_string();
    let err = |message: String| McapError::Db3 {
        file: file.clone(),
        message,
    };
    let sql = |what: &str, e: rusqlite::Error| err(format!("{what}: {e}"));
    check_size(path).map_err(|e| err(e.to_string()))?;
    let conn = open(path).map_err(|e| sql("cannot open", e))?;
    conn.execute_batch("PRAGMA query_only = ON; PRAGMA cell_size_check = ON;")
        .map_err(|e| sql("cannot read", e))?;
    // The tables rosbag2 writes, with the columns read here.
    for (table, columns) in [
        (
            "topics",
            &["id", "name", "type", "serialization_format"][..],
        ),
        ("messages", &["id", "topic_id", "timestamp", "data"][..]),
    ] {
        let mut stmt = conn
            .prepare("SELECT name FROM pragma_table_info(?1)")
            .map_err(|e| sql("cannot read the schema", e))?;
        let have: Vec<String> = stmt
            .query_map([table], |r| r.get::<_, String>(0))
            .and_then(|rows| rows.collect())
            .map_err(|e| sql("cannot read the schema", e))?;
        if have.is_empty() {
            return Err(err(format!(
                "no table `{table}`: not a rosbag2 sqlite3 bag (it needs tables `topics` and `messages`)"
            )));
        }
        if let Some(c) = columns.iter().find(|c| !have.iter().any(|h| h == *c)) {
            return Err(err(format!(
                "table `{table}` has no column `{c}` (columns: {})",
                kincal_model::input::shorten(&have.join(", "))
            )));
        }
    }
    // Topics.
    let mut wanted: Vec<(i64, R)> = Vec::new();
    {
        let mut stmt = conn
            .prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")
            .map_err(|e| sql("cannot read table `topics`", e))?;
        let mut rows = stmt
            .query([])
            .map_err(|e| sql("cannot read table `topics`", e))?;
        while let Some(row) = rows
            .next()
            .map_err(|e| sql("cannot read table `topics`", e))?
        {
            let text = |i: usize, col: &str| -> Result<String, McapError> {
                match row.get_ref(i) {
                    Ok(ValueRef::Text(t)) => Ok(String::from_utf8_lossy(t).into_owned()),
                    Ok(other) => Err(err(format!(
                        "table `topics`: column `{col}` is {:?}, expected text",
                        other.data_type()
                    ))),
                    Err(e) => Err(sql("cannot read table `topics`", e)),
                }
            };
            let id = match row.get_ref(0) {
                Ok(ValueRef::Integer(i)) => i,
                Ok(other) => {
                    return Err(err(format!(
                        "table `topics`: column `id` is {:?}, expected an integer",
                        other.data_type()
                    )));
                }
                Err(e) => return Err(sql("cannot read table `topics`", e)),
            };
            let name = text(1, "name")?;
            let ty = text(2, "type")?;
            let format = text(3, "serialization_format")?;
            topics.insert(name.clone());
            if let Some(role) = role_of(&file, &name, &format, &ty)? {
                wanted.push((id, role));
            }
        }
    }
    if wanted.is_empty() {
        return Ok(());
    }
    let ids: Vec<String> = wanted.iter().map(|(id, _)| id.to_string()).collect();
    let query = format!(
        "SELECT id, topic_id, timestamp, length(data), \
         CASE WHEN length(data) <= {MAX_MESSAGE_BYTES} THEN data END \
         FROM messages WHERE topic_id IN ({}) ORDER BY timestamp, id",
        ids.join(",")
    );
    let mut stmt = conn
        .prepare(&query)
        .map_err(|e| sql("cannot read table `messages`", e))?;
    let mut rows = stmt
        .query([])
        .map_err(|e| sql("cannot read table `messages`", e))?;
    while let Some(row) = rows
        .next()
        .map_err(|e| sql("cannot read table `messages`", e))?
    {
        let int = |i: usize| match row.get_ref(i) {
            Ok(ValueRef::Integer(v)) => Ok(Some(v)),
            Ok(ValueRef::Null) => Ok(None),
            Ok(_) => Ok(None),
            Err(e) => Err(sql("cannot read table `messages`", e)),
        };
        let id = int(0)?.unwrap_or(-1);
        let at = |what: String| err(format!("table `messages`, message id {id}: {what}"));
        let topic_id = int(1)?.ok_or_else(|| at("`topic_id` is not an integer".into()))?;
        let timestamp = int(2)?
            .and_then(|t| u64::try_from(t).ok())
            .ok_or_else(|| at("`timestamp` is not a non-negative integer (ns)".into()))?;
        let len = int(3)?.ok_or_else(|| at("`data` is empty (NULL)".into()))?;
        if len > MAX_MESSAGE_BYTES {
            return Err(at(format!(
                "`data` has {len} bytes, more than the limit of {MAX_MESSAGE_BYTES} bytes for one message"
            )));
        }
        let data: &[u8] = match row.get_ref(4) {
            Ok(ValueRef::Blob(b)) | Ok(ValueRef::Text(b)) => b,
            Ok(_) => return Err(at("`data` is not a blob".into())),
            Err(e) => return Err(sql("cannot read table `messages`", e)),
        };
        let Some(&(_, role)) = wanted.iter().find(|(t, _)| *t == topic_id) else {
            continue;
        };
        if !on_message(role, timestamp, data)? {
            return Ok(());
        }
    }
    Ok(())
}
