//! Reading archive files back: their reports and live records ([`read_archive`]), their
//! metadata records ([`read_metadata`]), whether a file was finished ([`is_finished`]), the
//! files of a folder ([`files_in`]); and the record stream that recovery reads too. Readers
//! refuse records longer than [`RECORD_LIMIT`], and a damaged file gives what precedes the
//! damage.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use fleet_proto::archive::{CONFLICTS_SUFFIX, RECORDS_SUFFIX, RECORD_LIMIT, REPORT_SUFFIX};
use mcap::sans_io::LinearReaderOptions;

use super::{ArchiveContents, ArchiveError};

/// A message reader that refuses absurd record lengths.
fn reader<R: std::io::Read>(source: R) -> mcap::io::MessageReader<R> {
    let options = LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT);
    mcap::io::MessageReader::new_with_options(source, options)
}

/// Reads an archive file back, message by message; a damaged file gives what precedes the
/// damage and says what broke.
pub fn read_archive(path: &Path) -> Result<ArchiveContents, ArchiveError> {
    let file = File::open(path).map_err(ArchiveError::io(path))?;
    let mut out = ArchiveContents::default();
    for message in reader(std::io::BufReader::new(file)) {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                out.error = Some(e.to_string());
                break;
            }
        };
        let topic = &message.channel.topic;
        if topic.ends_with(REPORT_SUFFIX) {
            match serde_json::from_slice(&message.data) {
                Ok(r) => out.reports.push(r),
                Err(_) => out.other_messages += 1,
            }
        } else if topic.ends_with(CONFLICTS_SUFFIX) {
            match serde_json::from_slice(&message.data) {
                Ok(r) => out.conflicts.push(r),
                Err(_) => out.other_messages += 1,
            }
        } else if topic.ends_with(RECORDS_SUFFIX) {
            match serde_json::from_slice(&message.data) {
                Ok(r) => out.records.push(r),
                Err(_) => out.other_messages += 1,
            }
        } else {
            out.other_messages += 1;
        }
    }
    Ok(out)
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
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT),
    );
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
