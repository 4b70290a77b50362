//! Reading archive files back: their reports and live records ([`read_archive`]), their
//! metadata records ([`read_metadata`]), whether a file was finished ([`is_finished`]), the
//! files of a folder ([`files_in`]); and the record stream that recovery reads too. Readers
//! refuse records longer than [`RECORD_LIMIT`] and check every CRC of the file (each chunk's,
//! the data section's, the summary's): [`read_archive`] reads what survives damage and says
//! where it was; [`read_metadata`] gives what precedes the first damage.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use fleet_proto::archive::{
    LiveRecord, CONFLICTS_SUFFIX, MAPS_PREFIX, PATH_SUFFIX, POSE_SUFFIX, RECORDS_SUFFIX,
    RECORD_LIMIT, REPORT_SUFFIX, TF_STATIC_TOPIC,
};
use mcap::sans_io::LinearReaderOptions;

use super::{ArchiveContents, ArchiveError};

/// The options of every streaming reader of archive files: absurd record lengths refused,
/// and every CRC MCAP offers checked (each chunk's, the data section's, the summary's).
fn reader_options() -> LinearReaderOptions {
    LinearReaderOptions::default()
        .with_record_length_limit(RECORD_LIMIT)
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
}

/// Reads an archive file back, message by message, checking everything MCAP lets a reader
/// check: each chunk against its size and CRC, the data section's CRC, the summary's CRC, and
/// the count of messages the summary's statistics give. A damaged part (a chunk, a record) is
/// skipped to the next intact chunk, and the rest is read: `error` says each damage with its
/// byte offset, `damaged` counts them. Channels are taken from the summary too when it is
/// intact, so that messages after a damaged chunk that declared their channel are still read.
/// A file that does not begin as an MCAP does is an error.
pub fn read_archive(path: &Path) -> Result<ArchiveContents, ArchiveError> {
    let bytes = std::fs::read(path).map_err(ArchiveError::io(path))?;
    let magic = mcap::MAGIC;
    let mut out = ArchiveContents::default();
    if !bytes.starts_with(magic) {
        if magic.starts_with(&bytes) {
            // A crash right after the file was created.
            out.error = Some(format!(
                "the file ends at byte {} inside its magic",
                bytes.len()
            ));
            out.damaged = 1;
            return Ok(out);
        }
        return Err(ArchiveError::NotMcap {
            path: path.to_owned(),
        });
    }
    let summary = summary(&bytes);
    let mut damage: Vec<String> = summary.damage.into_iter().collect();
    let mut topics: BTreeMap<u16, String> = summary.channels;
    let (mut messages, mut orphans) = (0u64, 0u64);
    damage.extend(super::recover::scan(&bytes, |record| {
        match record {
            mcap::records::Record::Channel(ch) => {
                topics.insert(ch.id, ch.topic);
            }
            mcap::records::Record::Message { header, data } => {
                let Some(topic) = topics.get(&header.channel_id) else {
                    orphans += 1;
                    return Ok(());
                };
                messages += 1;
                out.take(topic, &data);
            }
            _ => {}
        }
        Ok(())
    })?);
    if orphans > 0 {
        damage.push(format!(
            "{orphans} messages on channels declared in damaged records"
        ));
    }
    if let Some(count) = summary.message_count {
        if messages < count {
            damage.push(format!(
                "{} of the {count} messages the summary counts are missing",
                count - messages
            ));
        }
    }
    out.damaged = damage.len() as u64;
    out.error = (!damage.is_empty()).then(|| damage.join("; "));
    Ok(out)
}

impl ArchiveContents {
    /// One message of `topic`, to the reports, conflicts or records it is. A records
    /// message is a batch in CDR (its encapsulation header starts with a zero byte) or, in
    /// archives of the first format, one record as JSON (an object). The poses, paths, maps
    /// and placements are for viewers: passed over.
    fn take(&mut self, topic: &str, data: &[u8]) {
        let taken = if topic.ends_with(REPORT_SUFFIX) {
            serde_json::from_slice(data)
                .map(|r| self.reports.push(r))
                .is_ok()
        } else if topic.ends_with(CONFLICTS_SUFFIX) {
            serde_json::from_slice(data)
                .map(|r| self.conflicts.push(r))
                .is_ok()
        } else if topic.ends_with(RECORDS_SUFFIX) {
            if data.first() == Some(&0) {
                match fleet_proto::record_batch::decode(data) {
                    Ok(b) => {
                        let (robot, run_id, seq) = (b.robot, b.run_id, b.seq);
                        self.records
                            .extend(b.records.into_iter().map(|record| LiveRecord {
                                robot: robot.clone(),
                                run_id: run_id.clone(),
                                seq,
                                record,
                            }));
                        true
                    }
                    Err(_) => false,
                }
            } else {
                serde_json::from_slice(data)
                    .map(|r| self.records.push(r))
                    .is_ok()
            }
        } else {
            topic.ends_with(POSE_SUFFIX)
                || topic.ends_with(PATH_SUFFIX)
                || topic.starts_with(MAPS_PREFIX)
                || topic == TF_STATIC_TOPIC
        };
        if !taken {
            self.other_messages += 1;
        }
    }
}

/// What a finished file's summary says, when it is intact.
#[derive(Default)]
struct Summary {
    /// Topics by channel id.
    channels: BTreeMap<u16, String>,
    /// Messages in the file, by its statistics record.
    message_count: Option<u64>,
    /// Why the summary was not used.
    damage: Option<String>,
}

/// The summary of a finished MCAP file's `bytes`, checked against its CRC; nothing for an
/// unfinished file (the data section's scan says it is cut short).
fn summary(bytes: &[u8]) -> Summary {
    use mcap::records::{op, Record};
    // The footer: opcode, length 20, summary start, summary offset start, summary CRC.
    const FOOTER: usize = 1 + 8 + 20;
    let magic = mcap::MAGIC.len();
    let mut out = Summary::default();
    if bytes.len() < 2 * magic + FOOTER || !bytes.ends_with(mcap::MAGIC) {
        return out;
    }
    let at = bytes.len() - magic - FOOTER;
    let u64_at = |p: usize| {
        bytes
            .get(p..p + 8)
            .and_then(|b| <[u8; 8]>::try_from(b).ok())
            .map_or(0, u64::from_le_bytes)
    };
    if bytes[at] != op::FOOTER || u64_at(at + 1) != 20 {
        out.damage = Some(format!("no footer record at byte {at}"));
        return out;
    }
    let start = u64_at(at + 9);
    let saved = bytes
        .get(at + 25..at + 29)
        .and_then(|b| <[u8; 4]>::try_from(b).ok())
        .map_or(0, u32::from_le_bytes);
    let Some(start) = usize::try_from(start)
        .ok()
        .filter(|&s| s >= magic && s <= at)
    else {
        if start != 0 {
            out.damage = Some(format!(
                "the footer at byte {at} gives a summary at byte {start}, outside the file"
            ));
        }
        return out;
    };
    if saved != 0 && crc32fast::hash(&bytes[start..at + 25]) != saved {
        out.damage = Some(format!(
            "the summary's CRC does not match (the summary at byte {start})"
        ));
        return out;
    }
    let mut pos = start;
    while pos < at {
        let Ok((opcode, body, next)) = super::recover::frame(bytes, pos) else {
            out.damage = Some(format!("the summary is damaged at byte {pos}"));
            break;
        };
        match mcap::parse_record(opcode, body) {
            Ok(Record::Channel(ch)) => {
                out.channels.insert(ch.id, ch.topic.clone());
            }
            Ok(Record::Statistics(s)) => out.message_count = Some(s.message_count),
            _ => {}
        }
        pos = next;
    }
    out
}

/// Whether a file ends as a finished MCAP does (its closing magic).
pub fn is_finished(path: &Path) -> Result<bool, ArchiveError> {
    use std::io::{Read, Seek, SeekFrom};
    let io = ArchiveError::io(path);
    let mut file = File::open(path).map_err(&io)?;
    let len = file.metadata().map_err(&io)?.len();
    if len < 2 * mcap::MAGIC.len() as u64 {
        return Ok(false);
    }
    let mut tail = [0u8; mcap::MAGIC.len()];
    file.seek(SeekFrom::End(-(mcap::MAGIC.len() as i64)))
        .and_then(|_| file.read_exact(&mut tail))
        .map_err(&io)?;
    Ok(tail == mcap::MAGIC)
}

/// The MCAP files in `dir`, in name order.
pub fn files_in(dir: &Path) -> Result<Vec<PathBuf>, ArchiveError> {
    let mut files: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(entries) => entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(ArchiveError::io(dir)(e)),
    };
    files.sort();
    Ok(files)
}

/// Streams every record of the MCAP file at `path` to `f`, chunks decompressed, until the end,
/// the first damage (a truncated or corrupt record), or `f` returning `Some(why)`. Returns why
/// it stopped early, if it did.
pub(super) fn each_record(
    path: &Path,
    mut f: impl FnMut(mcap::records::Record<'_>) -> Result<Option<String>, ArchiveError>,
) -> Result<Option<String>, ArchiveError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader};
    use std::io::Read;

    let io = ArchiveError::io(path);
    let mut input = std::io::BufReader::new(File::open(path).map_err(&io)?);
    let mut reader = LinearReader::new_with_options(reader_options());
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = loop {
                    match input.read(reader.insert(need)) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(io(e)),
                    }
                };
                reader.notify_read(read);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => return Ok(Some(e.to_string())),
                };
                if let Some(why) = f(record)? {
                    return Ok(Some(why));
                }
            }
            Err(e) => return Ok(Some(e.to_string())),
        }
    }
    Ok(None)
}

/// The metadata records of an archive file by name (`session`, `fleet_stats`, `recovered`),
/// read front to back, so an unfinished file gives those before its damage too.
pub fn read_metadata(
    path: &Path,
) -> Result<BTreeMap<String, BTreeMap<String, String>>, ArchiveError> {
    let mut out = BTreeMap::new();
    each_record(path, |record| {
        if let mcap::records::Record::Metadata(m) = record {
            out.insert(m.name, m.metadata);
        }
        Ok(None)
    })?;
    Ok(out)
}
