//! Recovery of an archive file that a crash left unfinished (no summary, no closing magic):
//! every record of its complete chunks, and everything before them, rewritten into a valid
//! indexed MCAP in place.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use fleet_proto::archive::{RECOVERED, RECOVERED_DAMAGE};
use mcap::records::{MessageHeader, Metadata};

use super::read::each_record;
use super::{write_options, ArchiveError, Recovered};

/// Rewrites a file that a crash left unfinished into a valid indexed MCAP holding every
/// record of its complete chunks and everything before them: schemas, channels, messages (same
/// times), metadata (the `session` settings) and attachments, plus a `recovered` metadata
/// record saying what broke. In place: the new file is written beside it, `fsync`ed, renamed
/// over it, and the folder is `fsync`ed.
pub fn recover(path: &Path) -> Result<Recovered, ArchiveError> {
    use mcap::records::Record;

    let io = ArchiveError::io(path);
    // Fail early on a missing file, before creating anything beside it.
    File::open(path).map_err(&io)?;
    let tmp = path.with_extension("mcap.recovering");
    let tmp_io = ArchiveError::io(&tmp);
    let out = File::create(&tmp).map_err(&tmp_io)?;
    let mut writer = write_options()
        .create(out)
        .map_err(ArchiveError::mcap(&tmp))?;
    let werr = ArchiveError::mcap;
    // Old ids to new ones.
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0;
    let damage = each_record(path, |record| {
        match record {
            Record::Schema { header, data } => {
                let id = writer
                    .add_schema(&header.name, &header.encoding, &data)
                    .map_err(werr(&tmp))?;
                schemas.insert(header.id, id);
            }
            Record::Channel(ch) => {
                // A channel whose schema never appeared keeps no schema (id 0).
                let schema = schemas.get(&ch.schema_id).copied().unwrap_or(0);
                let id = writer
                    .add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata)
                    .map_err(werr(&tmp))?;
                channels.insert(ch.id, id);
            }
            Record::Message { header, data } => {
                let Some(&channel_id) = channels.get(&header.channel_id) else {
                    return Ok(Some(format!(
                        "a message on channel {} that was never declared",
                        header.channel_id
                    )));
                };
                let header = MessageHeader {
                    channel_id,
                    ..header
                };
                writer
                    .write_to_known_channel(&header, &data)
                    .map_err(werr(&tmp))?;
                messages += 1;
            }
            Record::Metadata(m) => writer.write_metadata(&m).map_err(werr(&tmp))?,
            Record::Attachment { header, data, .. } => writer
                .attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(werr(&tmp))?,
            // The rest is index and summary, rebuilt by the writer.
            _ => {}
        }
        Ok(None)
    })?;
    writer
        .write_metadata(&Metadata {
            name: RECOVERED.into(),
            metadata: BTreeMap::from([(
                RECOVERED_DAMAGE.to_owned(),
                damage.clone().unwrap_or_else(|| "none".into()),
            )]),
        })
        .map_err(werr(&tmp))?;
    writer.finish().map_err(werr(&tmp))?;
    drop(writer);
    File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(&tmp_io)?;
    std::fs::rename(&tmp, path).map_err(&io)?;
    // Make the rename itself durable.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(ArchiveError::io(dir))?;
    }
    Ok(Recovered { messages, damage })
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
        archive.samples(batch("bot1", "r1", 0, 10));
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
        assert_eq!(r.messages, 11);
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
            archive.samples(batch("bot1", &format!("r{k}"), 0, 20));
            std::thread::sleep(Duration::from_millis(60));
        }
        let files = archive.finish(None).unwrap();
        let bytes = std::fs::read(&files[0]).unwrap();
        for cut in [bytes.len() / 3, bytes.len() / 2, bytes.len() - 20] {
            let path = dir.path().join(format!("cut{cut}.mcap"));
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let r = recover(&path).unwrap();
            assert!(
                r.messages <= 100 && r.messages % 20 == 0,
                "whole chunks only: {r:?}"
            );
            let c = read_archive(&path).unwrap();
            assert_eq!(c.error, None);
            assert_eq!(c.records.len() as u64, r.messages);
        }
        // Garbage is an error or an empty recovery, never a panic.
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"not an mcap at all").unwrap();
        let _ = recover(&junk);
        let _ = read_archive(&junk);
    }
}
