//! Visiting a recording: the messages of the wanted topics of an MCAP file, streamed with
//! the `mcap` crate's sans-io reader from fixed-size reads (bounded memory, CRCs checked), or
//! of a rosbag2 `.db3` file (told by its magic bytes) through [`crate::db3`].

use std::collections::BTreeSet;
use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::error::McapError;

/// Bytes requested from the file per read while streaming an MCAP.
pub const READ_SIZE: usize = 256 * 1024;

/// Smallest record-length limit given to the reader, bytes (see [`crate::mcap::read_dwells`]).
const MIN_RECORD_LIMIT: u64 = 256 * 1024 * 1024;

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
