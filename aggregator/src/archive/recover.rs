//! Recovery of an archive file that a crash left unfinished (no summary, no closing magic),
//! or that was damaged: every record of its intact chunks, and every intact record between
//! them, rewritten into a valid indexed MCAP in place.
//!
//! The original stays as it is until the recovered copy is durable: the copy is written under
//! a temporary name, `fsync`ed with its folder, then renamed over the original, and the folder
//! `fsync`ed again. A damaged record (a corrupt chunk, a length that runs past the end, bytes
//! that are no record) does not end the recovery: the file is scanned forward for the next
//! intact chunk (a chunk opcode whose record parses, decompresses and matches its CRC), and
//! recovery goes on from there. A file that does not begin as an MCAP does is an error, never
//! an empty archive; one that ends inside its magic (a crash right after creating it) recovers
//! empty.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use fleet_proto::archive::{RECORD_LIMIT, RECOVERED, RECOVERED_DAMAGE};
use mcap::records::{op, MessageHeader, Metadata, Record};

use super::{write_options, ArchiveError, Recovered};

/// Rewrites a file that a crash left unfinished, or that was damaged, into a valid indexed
/// MCAP holding every intact record: schemas, channels, messages (same times), metadata (the
/// `session` settings) and attachments, plus a `recovered` metadata record saying what broke.
/// In place, keeping the original until the copy is durable (see the module's documentation).
/// The file is read into memory (archive files are rotated at `max_bytes`).
pub fn recover(path: &Path) -> Result<Recovered, ArchiveError> {
    let io = ArchiveError::io(path);
    let bytes = std::fs::read(path).map_err(&io)?;
    let magic = mcap::MAGIC;
    let starts_as_mcap = if bytes.len() >= magic.len() {
        bytes[..magic.len()] == magic[..]
    } else {
        magic.starts_with(&bytes)
    };
    if !starts_as_mcap {
        return Err(ArchiveError::NotMcap {
            path: path.to_owned(),
        });
    }
    let tmp = path.with_extension("mcap.recovering");
    let result = rewrite(&bytes, &tmp).and_then(|recovered| {
        let tmp_io = ArchiveError::io(&tmp);
        File::open(&tmp)
            .and_then(|f| f.sync_all())
            .map_err(&tmp_io)?;
        sync_folder(path)?;
        std::fs::rename(&tmp, path).map_err(&io)?;
        // Make the rename itself durable.
        sync_folder(path)?;
        Ok(recovered)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `fsync`s the folder holding `path`.
fn sync_folder(path: &Path) -> Result<(), ArchiveError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(ArchiveError::io(dir))?;
    }
    Ok(())
}

/// Writes the intact records of `bytes` (an MCAP file's) to a new file at `tmp`.
fn rewrite(bytes: &[u8], tmp: &Path) -> Result<Recovered, ArchiveError> {
    let out = File::create(tmp).map_err(ArchiveError::io(tmp))?;
    let mut writer = write_options()
        .create(out)
        .map_err(ArchiveError::mcap(tmp))?;
    let werr = ArchiveError::mcap;
    // Old ids to new ones.
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0;
    let mut orphans = 0u64;
    let mut damage = scan(bytes, |record| {
        match record {
            Record::Schema { header, data } => {
                let id = writer
                    .add_schema(&header.name, &header.encoding, &data)
                    .map_err(werr(tmp))?;
                schemas.insert(header.id, id);
            }
            Record::Channel(ch) => {
                // A channel whose schema never appeared keeps no schema (id 0).
                let schema = schemas.get(&ch.schema_id).copied().unwrap_or(0);
                let id = writer
                    .add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata)
                    .map_err(werr(tmp))?;
                channels.insert(ch.id, id);
            }
            Record::Message { header, data } => {
                // A message whose channel was declared in a damaged chunk is lost.
                let Some(&channel_id) = channels.get(&header.channel_id) else {
                    orphans += 1;
                    return Ok(());
                };
                let header = MessageHeader {
                    channel_id,
                    ..header
                };
                writer
                    .write_to_known_channel(&header, &data)
                    .map_err(werr(tmp))?;
                messages += 1;
            }
            Record::Metadata(m) => writer.write_metadata(&m).map_err(werr(tmp))?,
            Record::Attachment { header, data, .. } => writer
                .attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(werr(tmp))?,
            // The rest is index and summary, rebuilt by the writer.
            _ => {}
        }
        Ok(())
    })?;
    if orphans > 0 {
        damage.push(format!(
            "{orphans} messages on channels declared in damaged records"
        ));
    }
    let damage = (!damage.is_empty()).then(|| damage.join("; "));
    writer
        .write_metadata(&Metadata {
            name: RECOVERED.into(),
            metadata: BTreeMap::from([(
                RECOVERED_DAMAGE.to_owned(),
                damage.clone().unwrap_or_else(|| "none".into()),
            )]),
        })
        .map_err(werr(tmp))?;
    writer.finish().map_err(werr(tmp))?;
    Ok(Recovered { messages, damage })
}

/// The records of the data section of an MCAP file's `bytes` (after its magic), chunks opened
/// (each checked against its size and CRC), each to `f`, until the data section's end, whose
/// CRC of the data section is checked too. Damage is skipped to the next intact chunk.
/// Returns what was damaged or missing, each with its byte offset.
pub(super) fn scan(
    bytes: &[u8],
    mut f: impl FnMut(Record<'_>) -> Result<(), ArchiveError>,
) -> Result<Vec<String>, ArchiveError> {
    let mut damage = Vec::new();
    let mut pos = mcap::MAGIC.len().min(bytes.len());
    loop {
        if pos >= bytes.len() {
            damage.push(format!("the file ends at byte {pos} without its summary"));
            return Ok(damage);
        }
        let why = match frame(bytes, pos) {
            Ok((op::DATA_END, body, _)) => {
                // The CRC of every byte before the data end record (0: not computed).
                let saved = body
                    .get(..4)
                    .and_then(|b| <[u8; 4]>::try_from(b).ok())
                    .map_or(0, u32::from_le_bytes);
                if saved != 0 && crc32fast::hash(&bytes[..pos]) != saved {
                    damage.push(format!(
                        "the data section's CRC does not match (its end at byte {pos})"
                    ));
                }
                return Ok(damage);
            }
            Ok((op::CHUNK, body, next)) => match open_chunk(body) {
                Ok(inner) => match chunk_records(&inner) {
                    Ok(records) => {
                        for record in records {
                            f(record)?;
                        }
                        pos = next;
                        continue;
                    }
                    Err(why) => why,
                },
                Err(why) => why,
            },
            Ok((opcode, body, next)) => match mcap::parse_record(opcode, body) {
                Ok(record) => {
                    f(record)?;
                    pos = next;
                    continue;
                }
                Err(e) => format!("record {opcode:#04x}: {e}"),
            },
            Err(why) => why,
        };
        match next_chunk(bytes, pos + 1) {
            Some(next) => {
                damage.push(format!(
                    "damaged at byte {pos} ({why}), skipped to the chunk at byte {next}"
                ));
                pos = next;
            }
            None => {
                damage.push(format!(
                    "damaged at byte {pos} ({why}), nothing intact after"
                ));
                return Ok(damage);
            }
        }
    }
}

/// The record at `pos`: its opcode, body and where the next one starts. Only the opcodes of
/// the MCAP specification, and lengths within the file and [`RECORD_LIMIT`], are records.
pub(super) fn frame(bytes: &[u8], pos: usize) -> Result<(u8, &[u8], usize), String> {
    let head = bytes
        .get(pos..pos + 9)
        .ok_or_else(|| "a record cut short".to_owned())?;
    let opcode = head[0];
    if !(op::HEADER..=op::DATA_END).contains(&opcode) {
        return Err(format!("no record has opcode {opcode:#04x}"));
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&head[1..9]);
    let len = u64::from_le_bytes(len);
    let body = usize::try_from(len)
        .ok()
        .filter(|&l| l <= RECORD_LIMIT)
        .and_then(|l| bytes.get(pos + 9..(pos + 9).checked_add(l)?))
        .ok_or_else(|| format!("a record of {len} bytes runs past the end"))?;
    Ok((opcode, body, pos + 9 + body.len()))
}

/// A chunk record's body, decompressed and checked against its size and CRC.
fn open_chunk(body: &[u8]) -> Result<Vec<u8>, String> {
    let Record::Chunk { header, data } =
        mcap::parse_record(op::CHUNK, body).map_err(|e| format!("chunk: {e}"))?
    else {
        return Err("not a chunk".into());
    };
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|&s| s <= RECORD_LIMIT)
        .ok_or_else(|| format!("a chunk of {} bytes", header.uncompressed_size))?;
    let inner = match header.compression.as_str() {
        "" => data.into_owned(),
        "zstd" => zstd::bulk::decompress(&data, size).map_err(|e| format!("chunk: zstd: {e}"))?,
        other => return Err(format!("chunk compression {other:?}")),
    };
    if inner.len() != size {
        return Err(format!("chunk of {} bytes, {size} announced", inner.len()));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&inner) != header.uncompressed_crc {
        return Err("chunk CRC mismatch".into());
    }
    Ok(inner)
}

/// The records of a chunk, all of them intact (schemas, channels, messages) or an error.
fn chunk_records(inner: &[u8]) -> Result<Vec<Record<'_>>, String> {
    let mut records = Vec::new();
    let mut pos = 0;
    while pos < inner.len() {
        let (opcode, body, next) = frame(inner, pos).map_err(|e| format!("in a chunk: {e}"))?;
        if ![op::SCHEMA, op::CHANNEL, op::MESSAGE].contains(&opcode) {
            return Err(format!("record {opcode:#04x} in a chunk"));
        }
        let record = mcap::parse_record(opcode, body).map_err(|e| format!("in a chunk: {e}"))?;
        records.push(record);
        pos = next;
    }
    Ok(records)
}

/// Where the next intact chunk starts, at or after `from`.
fn next_chunk(bytes: &[u8], from: usize) -> Option<usize> {
    let mut at = from;
    while let Some(k) = bytes.get(at..)?.iter().position(|&b| b == op::CHUNK) {
        let q = at + k;
        if let Ok((_, body, _)) = frame(bytes, q) {
            if open_chunk(body).is_ok_and(|inner| chunk_records(&inner).is_ok()) {
                return Some(q);
            }
        }
        at = q + 1;
    }
    None
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::archive::{is_finished, read_archive, read_metadata, Archive, ArchiveConfig};
    use crate::testutil::{batch, report};

    #[test]
    fn a_report_is_durable_before_the_file_is_finished_and_survives_a_crash() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "crash")).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        archive.samples(&batch("bot1", "r1", 0, 10));
        archive
            .report(report("bot1", "r1"), Box::new(move |r| tx.send(r).unwrap()))
            .unwrap();
        assert_eq!(rx.recv_timeout(Duration::from_secs(5)).unwrap(), Ok(()));
        // Copy the file as a crash would leave it: no summary, no closing magic.
        let path = dir.path().join("crash-001.mcap");
        let copy = dir.path().join("copy.mcap");
        std::fs::copy(&path, &copy).unwrap();
        assert!(!is_finished(&copy).unwrap());
        let r = recover(&copy).unwrap();
        // The map's placement, the batch, its pose, the report, the run's path.
        assert_eq!(r.messages, 5);
        assert!(is_finished(&copy).unwrap());
        let c = read_archive(&copy).unwrap();
        assert_eq!(c.error, None);
        assert_eq!(c.reports.len(), 1);
        assert_eq!(c.records.len(), 10);
        // The session's settings survive, and the recovery says what broke.
        let metadata = read_metadata(&copy).unwrap();
        assert_eq!(
            metadata,
            read_metadata(&path)
                .unwrap()
                .into_iter()
                .chain([("recovered".to_owned(), metadata["recovered"].clone(),)])
                .collect()
        );
        assert_eq!(metadata["session"]["session"], "crash");
        assert_eq!(metadata["session"]["file_index"], "1");
        assert_ne!(metadata["recovered"]["damage"], "none");
        assert!(!dir.path().join("copy.mcap.recovering").exists());
        drop(archive);
    }

    #[test]
    fn a_truncated_file_is_recovered_up_to_its_last_complete_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = ArchiveConfig::new(dir.path(), "cut");
        config.flush_interval = Duration::from_millis(20);
        let archive = Archive::start(config).unwrap();
        for k in 0..5 {
            archive.samples(&batch("bot1", &format!("r{k}"), 0, 20));
            std::thread::sleep(Duration::from_millis(60));
        }
        let files = archive.finish(None).unwrap();
        let bytes = std::fs::read(&files[0]).unwrap();
        for cut in [bytes.len() / 3, bytes.len() / 2, bytes.len() - 20] {
            let path = dir.path().join(format!("cut{cut}.mcap"));
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let r = recover(&path).unwrap();
            let c = read_archive(&path).unwrap();
            assert_eq!(c.error, None);
            // Whole chunks only: a chunk holds a batch of 20 and its pose (the first, the
            // map's placement too).
            let batches = c.records.len() as u64 / 20;
            assert!(
                c.records.len() <= 100
                    && c.records.len().is_multiple_of(20)
                    && r.messages == 2 * batches + u64::from(batches > 0),
                "whole chunks only: {r:?}, {} records",
                c.records.len()
            );
        }
        // Garbage is an error or an empty recovery, never a panic.
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"not an mcap at all").unwrap();
        let _ = recover(&junk);
        let _ = read_archive(&junk);
    }

    /// An MCAP file as the archive writes it, five chunks of 20 live records each (run `r<k>`
    /// in chunk k + 1), and where each chunk record starts.
    fn five_chunks(path: &Path) -> (Vec<u8>, Vec<usize>) {
        use fleet_proto::archive as layout;
        use fleet_proto::schema::schema_of;
        let mut writer = write_options().create(File::create(path).unwrap()).unwrap();
        let schema = serde_json::to_vec(&schema_of::<crate::archive::LiveRecord>()).unwrap();
        let schema = writer
            .add_schema(layout::RECORD_SCHEMA, layout::SCHEMA_ENCODING, &schema)
            .unwrap();
        let channel = writer
            .add_channel(
                schema,
                &layout::records_topic("bot1"),
                layout::MESSAGE_ENCODING,
                &BTreeMap::new(),
            )
            .unwrap();
        let mut sequence = 0;
        for k in 0..5u64 {
            let b = batch("bot1", &format!("r{k}"), k, 20);
            for record in b.records {
                sequence += 1;
                let live = crate::archive::LiveRecord {
                    robot: b.robot.clone(),
                    run_id: b.run_id.clone(),
                    seq: b.seq,
                    record,
                };
                let header = MessageHeader {
                    channel_id: channel,
                    sequence,
                    log_time: sequence as u64,
                    publish_time: sequence as u64,
                };
                writer
                    .write_to_known_channel(&header, &serde_json::to_vec(&live).unwrap())
                    .unwrap();
            }
            writer.flush().unwrap();
        }
        writer.finish().unwrap();
        drop(writer);
        let bytes = std::fs::read(path).unwrap();
        let mut chunks = Vec::new();
        let mut pos = mcap::MAGIC.len();
        while let Ok((opcode, _, next)) = frame(&bytes, pos) {
            if opcode == op::CHUNK {
                chunks.push(pos);
            }
            pos = next;
        }
        assert_eq!(chunks.len(), 5, "one chunk a batch");
        (bytes, chunks)
    }

    fn runs_of(path: &Path) -> Vec<String> {
        let c = read_archive(path).unwrap();
        assert_eq!(c.error, None);
        let mut runs: Vec<String> = c.records.into_iter().map(|r| r.run_id).collect();
        runs.dedup();
        runs
    }

    #[test]
    fn a_damaged_chunk_is_skipped_and_the_chunks_after_it_recovered() {
        let dir = tempfile::tempdir().unwrap();
        let (bytes, chunks) = five_chunks(&dir.path().join("five.mcap"));
        let second = chunks[1]..chunks[2];
        type Damage<'a> = Box<dyn Fn(&mut Vec<u8>) + 'a>;
        let damages: [(&str, Damage); 3] = [
            // Bytes flipped in the middle of the second chunk's data.
            (
                "data",
                Box::new(|b: &mut Vec<u8>| {
                    let mid = (second.start + second.end) / 2;
                    b[mid..mid + 32].iter_mut().for_each(|x| *x ^= 0x5a);
                }),
            ),
            // Its opcode and length overwritten: the file is scanned for the next chunk.
            (
                "header",
                Box::new(|b: &mut Vec<u8>| b[second.start..second.start + 9].fill(0xab)),
            ),
            // Zeroed from the middle of the chunk, and the file cut before its summary, as a
            // crash leaves it.
            (
                "zeroed, unfinished",
                Box::new(|b: &mut Vec<u8>| {
                    let mid = (second.start + second.end) / 2;
                    b[mid..second.end].fill(0);
                    let end = chunks[4]
                        + 9
                        + u64::from_le_bytes(b[chunks[4] + 1..chunks[4] + 9].try_into().unwrap())
                            as usize;
                    b.truncate(end);
                }),
            ),
        ];
        for (what, damage) in damages {
            let path = dir.path().join(format!("{what}.mcap"));
            let mut damaged = bytes.clone();
            damage(&mut damaged);
            std::fs::write(&path, &damaged).unwrap();
            let r = recover(&path).unwrap();
            assert_eq!(r.messages, 80, "{what}: chunks 1, 3, 4, 5: {r:?}");
            assert!(
                r.damage.as_deref().unwrap_or_default().contains("skipped"),
                "{what}: {r:?}"
            );
            assert!(is_finished(&path).unwrap());
            assert_eq!(runs_of(&path), ["r0", "r2", "r3", "r4"], "{what}");
        }
        // Undamaged, finished: everything, nothing broke.
        let path = dir.path().join("whole.mcap");
        std::fs::write(&path, &bytes).unwrap();
        let r = recover(&path).unwrap();
        assert_eq!((r.messages, r.damage), (100, None));
    }

    #[test]
    fn a_file_that_is_not_mcap_is_an_error_and_stays_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("random.mcap");
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        let junk: Vec<u8> = (0..4096)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        std::fs::write(&path, &junk).unwrap();
        let err = recover(&path).unwrap_err();
        assert!(matches!(err, ArchiveError::NotMcap { .. }), "{err}");
        assert!(err.to_string().contains("random.mcap"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), junk, "left as it was");
        assert!(!dir.path().join("random.mcap.recovering").exists());
        // A file cut inside its magic (a crash right after creating it) recovers empty.
        let path = dir.path().join("new.mcap");
        std::fs::write(&path, &mcap::MAGIC[..5]).unwrap();
        assert_eq!(recover(&path).unwrap().messages, 0);
    }
}
