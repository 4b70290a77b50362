//! The archive's writer: the [`Archive`] handle, and the thread behind its bounded queue that
//! writes the session's files, rotates them by size and age, closes a chunk and `fsync`s at
//! least every flush interval, tells each report's sender once it is on disk, and records the
//! failure that stops it.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use fleet_proto::archive as layout;
use fleet_proto::report::{Record, RunReport, SampleBatch};
use fleet_proto::schema::schema_of;
use fleet_proto::stats::FleetStats;
use mcap::records::{MessageHeader, Metadata};

use super::{
    lock_folder, write_options, ArchiveConfig, ArchiveCounters, ArchiveError, DurableFn,
    FolderLock, LiveRecord, NotDurable,
};

/// A report's durability callback, called exactly once: with `Ok` once the report is on disk,
/// or with an error. Dropped uncalled (the writer failed, its queue was discarded), it says so.
struct Durable(Option<DurableFn>);

impl Durable {
    fn done(mut self, result: Result<(), NotDurable>) {
        if let Some(f) = self.0.take() {
            f(result);
        }
    }
}

impl Drop for Durable {
    fn drop(&mut self) {
        if let Some(f) = self.0.take() {
            f(Err(NotDurable::Stopped));
        }
    }
}

/// The writer thread: it returns the files it wrote.
type WriterThread = std::thread::JoinHandle<Result<Vec<PathBuf>, ArchiveError>>;

/// The channels of a robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Topic {
    Report,
    Records,
    Conflicts,
}

enum Cmd {
    /// A report; on the conflicts channel if the flag says so.
    Report(Box<RunReport>, Durable, bool),
    Samples(SampleBatch),
    Finish(Option<Box<FleetStats>>),
}

/// The handle to a running archive.
pub struct Archive {
    tx: flume::Sender<Cmd>,
    counters: Arc<ArchiveCounters>,
    thread: std::sync::Mutex<Option<WriterThread>>,
}

impl Archive {
    /// Locks the archive folder ([`lock_folder`]) and starts the writer thread; the first
    /// file is created at once.
    pub fn start(config: ArchiveConfig) -> Result<Archive, ArchiveError> {
        let lock = lock_folder(&config.dir)?;
        Archive::start_locked(config, lock)
    }

    /// Starts the writer thread in a folder already locked (by `lock`, which the writer holds
    /// until it ends); the first file is created at once.
    pub fn start_locked(config: ArchiveConfig, lock: FolderLock) -> Result<Archive, ArchiveError> {
        std::fs::create_dir_all(&config.dir).map_err(ArchiveError::io(&config.dir))?;
        let counters = Arc::new(ArchiveCounters::default());
        let (tx, rx) = flume::bounded(config.capacity);
        let mut writer = SessionWriter::new(config, counters.clone(), lock)?;
        let thread = std::thread::Builder::new()
            .name("archive".into())
            .spawn(move || writer.run(rx))
            .map_err(ArchiveError::io(std::path::Path::new("archive thread")))?;
        Ok(Archive {
            tx,
            counters,
            thread: std::sync::Mutex::new(Some(thread)),
        })
    }

    pub fn counters(&self) -> &ArchiveCounters {
        &self.counters
    }

    /// Why the writer failed, if it did. After a failure every report is refused (queued ones
    /// are told through their callbacks) and nothing more is written.
    pub fn failure(&self) -> Option<Arc<ArchiveError>> {
        self.counters.failure.lock().ok().and_then(|f| f.clone())
    }

    /// Queues a report (waiting, measured, if the queue is full); `durable` fires once it is
    /// on disk, or with the error that kept it off. If the report cannot even be queued, the
    /// error is returned and `durable` is not called.
    pub fn report(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError> {
        self.queue_report(report, durable, false)
    }

    /// Queues a report of a run already archived that came again with other content, for the
    /// robot's conflicts channel; as [`Archive::report`] otherwise.
    pub fn conflict(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError> {
        self.queue_report(report, durable, true)
    }

    fn queue_report(
        &self,
        report: RunReport,
        durable: DurableFn,
        conflict: bool,
    ) -> Result<(), ArchiveError> {
        let cmd = Cmd::Report(Box::new(report), Durable(Some(durable)), conflict);
        let refused = match self.tx.try_send(cmd) {
            Ok(()) => return Ok(()),
            Err(flume::TrySendError::Full(cmd)) => {
                let start = Instant::now();
                let r = self.tx.send(cmd);
                self.counters.waits.fetch_add(1, Ordering::Relaxed);
                self.counters
                    .wait_micros
                    .fetch_add(start.elapsed().as_micros() as u64, Ordering::Relaxed);
                match r {
                    Ok(()) => return Ok(()),
                    Err(flume::SendError(cmd)) => cmd,
                }
            }
            Err(flume::TrySendError::Disconnected(cmd)) => cmd,
        };
        // Not queued: the caller hears it from the error, not from the callback.
        if let Cmd::Report(_, mut durable, _) = refused {
            durable.0.take();
        }
        Err(match self.failure() {
            Some(why) => ArchiveError::Failed(why),
            None => ArchiveError::Stopped,
        })
    }

    /// Queues live records; if the queue is full they are dropped and counted (the report
    /// of the run still gets through). Returns whether they were queued.
    pub fn samples(&self, batch: SampleBatch) -> bool {
        let n = batch.records.len() as u64;
        match self.tx.try_send(Cmd::Samples(batch)) {
            Ok(()) => true,
            Err(_) => {
                self.counters
                    .records_dropped
                    .fetch_add(n, Ordering::Relaxed);
                false
            }
        }
    }

    /// Finishes the session: the statistics as metadata, the last file's summary. Returns
    /// the files written.
    pub fn finish(&self, stats: Option<FleetStats>) -> Result<Vec<PathBuf>, ArchiveError> {
        let _ = self.tx.send(Cmd::Finish(stats.map(Box::new)));
        let thread = self.thread.lock().ok().and_then(|mut t| t.take());
        match thread {
            Some(t) => t.join().unwrap_or(Err(ArchiveError::Stopped)),
            None => Ok(Vec::new()),
        }
    }
}

struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<File>,
    sync: File,
    opened: Instant,
    /// Channel ids by robot and topic, each declared with its first message.
    channels: BTreeMap<(String, Topic), u16>,
    /// The robots with a channel in this file.
    robots: std::collections::BTreeSet<String>,
    schemas: (u16, u16),
}

struct SessionWriter {
    config: ArchiveConfig,
    /// The archive folder's lock, held while the writer lives.
    _lock: FolderLock,
    counters: Arc<ArchiveCounters>,
    file: Option<OpenFile>,
    index: u32,
    files: Vec<PathBuf>,
    /// Durability callbacks of reports written since the last flush.
    waiting: Vec<Durable>,
    last_flush: Instant,
    dirty: bool,
    sequence: u32,
    /// The message being written, its buffer reused.
    message: Vec<u8>,
}

/// The fields a batch's records share in their messages, as JSON: `{"robot":…,"run_id":…,
/// "seq":…` (no closing brace), the start of each [`LiveRecord`] of the batch.
fn shared_fields(batch: &SampleBatch) -> Result<Vec<u8>, ArchiveError> {
    #[derive(serde::Serialize)]
    struct Shared<'a> {
        robot: &'a str,
        run_id: &'a str,
        seq: u64,
    }
    let mut json = serde_json::to_vec(&Shared {
        robot: &batch.robot,
        run_id: &batch.run_id,
        seq: batch.seq,
    })
    .map_err(encoding_error)?;
    // The closing brace: the record's fields follow.
    json.pop();
    Ok(json)
}

/// Writes the message of one live record to `out` (cleared first): byte for byte
/// `serde_json::to_vec` of its [`LiveRecord`] (whose record is flattened into it), from the
/// batch's [`shared_fields`] and the record's own JSON object, whose opening brace becomes the
/// comma after `seq`. No copy of the robot's or the run's name, no allocation once `out` is
/// large enough.
fn encode_record(shared: &[u8], record: &Record, out: &mut Vec<u8>) -> Result<(), ArchiveError> {
    out.clear();
    out.extend_from_slice(shared);
    serde_json::to_writer(&mut *out, record).map_err(encoding_error)?;
    // `Record` serialises as a non-empty JSON object: `{"t":…}`.
    if let Some(brace) = out.get_mut(shared.len()) {
        *brace = b',';
    }
    Ok(())
}

/// A message that JSON cannot encode (unreachable for the archive's types).
fn encoding_error(source: serde_json::Error) -> ArchiveError {
    ArchiveError::Json {
        path: PathBuf::from("live record"),
        source,
    }
}

impl SessionWriter {
    fn new(
        config: ArchiveConfig,
        counters: Arc<ArchiveCounters>,
        lock: FolderLock,
    ) -> Result<SessionWriter, ArchiveError> {
        let mut w = SessionWriter {
            config,
            _lock: lock,
            counters,
            file: None,
            index: 0,
            files: Vec::new(),
            waiting: Vec::new(),
            last_flush: Instant::now(),
            dirty: false,
            sequence: 0,
            message: Vec::new(),
        };
        w.open()?;
        Ok(w)
    }

    fn open(&mut self) -> Result<(), ArchiveError> {
        // Never overwrite: a session name met again (a restart within the same second)
        // continues its numbering after the files already there.
        let (path, file) = loop {
            self.index += 1;
            let path = self
                .config
                .dir
                .join(format!("{}-{:03}.mcap", self.config.session, self.index));
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(file) => break (path, file),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(source) => return Err(ArchiveError::Io { path, source }),
            }
        };
        // Make the new file's name durable.
        if let Ok(d) = File::open(&self.config.dir) {
            let _ = d.sync_all();
        }
        let sync = file.try_clone().map_err(ArchiveError::io(&path))?;
        let mut writer = write_options()
            .create(file)
            .map_err(ArchiveError::mcap(&path))?;
        let report_schema = serde_json::to_vec(&schema_of::<RunReport>()).unwrap_or_default();
        let record_schema = serde_json::to_vec(&schema_of::<LiveRecord>()).unwrap_or_default();
        let schemas = (
            writer
                .add_schema(
                    layout::REPORT_SCHEMA,
                    layout::SCHEMA_ENCODING,
                    &report_schema,
                )
                .map_err(ArchiveError::mcap(&path))?,
            writer
                .add_schema(
                    layout::RECORD_SCHEMA,
                    layout::SCHEMA_ENCODING,
                    &record_schema,
                )
                .map_err(ArchiveError::mcap(&path))?,
        );
        let mut settings = self.config.settings.clone();
        settings.insert(layout::SESSION_NAME.into(), self.config.session.clone());
        settings.insert(layout::FILE_INDEX.into(), self.index.to_string());
        writer
            .write_metadata(&Metadata {
                name: layout::SESSION.into(),
                metadata: settings,
            })
            .map_err(ArchiveError::mcap(&path))?;
        self.counters.files.fetch_add(1, Ordering::Relaxed);
        self.files.push(path.clone());
        self.file = Some(OpenFile {
            path,
            writer,
            sync,
            opened: Instant::now(),
            channels: BTreeMap::new(),
            robots: std::collections::BTreeSet::new(),
            schemas,
        });
        Ok(())
    }

    /// The id of a robot's channel, declared now if it is its first message.
    fn channel(file: &mut OpenFile, robot: &str, topic: Topic) -> Result<u16, ArchiveError> {
        let key = (robot.to_owned(), topic);
        if let Some(&c) = file.channels.get(&key) {
            return Ok(c);
        }
        let meta = BTreeMap::from([("robot".to_owned(), robot.to_owned())]);
        let (schema, name) = match topic {
            Topic::Report => (file.schemas.0, layout::report_topic(robot)),
            Topic::Records => (file.schemas.1, layout::records_topic(robot)),
            Topic::Conflicts => (file.schemas.0, layout::conflicts_topic(robot)),
        };
        let id = file
            .writer
            .add_channel(schema, &name, layout::MESSAGE_ENCODING, &meta)
            .map_err(ArchiveError::mcap(&file.path))?;
        file.channels.insert(key, id);
        file.robots.insert(robot.to_owned());
        Ok(id)
    }

    fn write(&mut self, channel: u16, time: f64, data: &[u8]) -> Result<(), ArchiveError> {
        let Some(file) = self.file.as_mut() else {
            return Err(ArchiveError::Stopped);
        };
        self.sequence = self.sequence.wrapping_add(1);
        let ns = if time.is_finite() && time > 0.0 {
            (time * 1e9) as u64
        } else {
            0
        };
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        file.writer
            .write_to_known_channel(&header, data)
            .map_err(ArchiveError::mcap(&file.path))?;
        self.dirty = true;
        Ok(())
    }

    /// Starts a new file if `robot` is new to this one and it holds channels for as many robots
    /// as a file may: channel ids never run out.
    fn make_room(&mut self, robot: &str) -> Result<(), ArchiveError> {
        let full = self.file.as_ref().is_some_and(|f| {
            f.robots.len() >= self.config.max_robots_per_file.clamp(1, 16384)
                && !f.robots.contains(robot)
        });
        if full {
            self.close()?;
            self.open()?;
        }
        Ok(())
    }

    fn handle(&mut self, cmd: Cmd) -> Result<bool, ArchiveError> {
        if let Cmd::Report(report, ..) = &cmd {
            self.make_room(&report.robot)?;
        } else if let Cmd::Samples(batch) = &cmd {
            self.make_room(&batch.robot)?;
        }
        match cmd {
            Cmd::Report(report, durable, conflict) => {
                let Some(file) = self.file.as_mut() else {
                    durable.done(Err(NotDurable::Closed));
                    return Ok(true);
                };
                let topic = if conflict {
                    Topic::Conflicts
                } else {
                    Topic::Report
                };
                let channel = Self::channel(file, &report.robot, topic)?;
                let json = serde_json::to_vec(&*report).map_err(|source| ArchiveError::Json {
                    path: file.path.clone(),
                    source,
                })?;
                // On the agent's wall clock when it has one: runs in the order they happened,
                // whatever the robot's clock did between them.
                self.write(channel, report.ended_wall.unwrap_or(report.ended_at), &json)?;
                self.counters
                    .reports_written
                    .fetch_add(1, Ordering::Relaxed);
                self.waiting.push(durable);
            }
            Cmd::Samples(batch) => {
                let Some(file) = self.file.as_mut() else {
                    return Ok(true);
                };
                let channel = Self::channel(file, &batch.robot, Topic::Records)?;
                let n = batch.records.len() as u64;
                // One buffer for every message: taken out while the writer borrows `self`.
                let mut message = std::mem::take(&mut self.message);
                let encoded = (|| {
                    let shared = shared_fields(&batch)?;
                    for s in &batch.records {
                        encode_record(&shared, s, &mut message)?;
                        self.write(channel, s.t + batch.wall_offset.unwrap_or(0.0), &message)?;
                    }
                    Ok(())
                })();
                self.message = message;
                encoded?;
                self.counters
                    .records_written
                    .fetch_add(n, Ordering::Relaxed);
            }
            Cmd::Finish(stats) => {
                if let (Some(stats), Some(file)) = (stats, self.file.as_mut()) {
                    let json = serde_json::to_string(&stats).unwrap_or_default();
                    file.writer
                        .write_metadata(&Metadata {
                            name: layout::FLEET_STATS.into(),
                            metadata: BTreeMap::from([(layout::FLEET_STATS_JSON.to_owned(), json)]),
                        })
                        .map_err(ArchiveError::mcap(&file.path))?;
                }
                self.close()?;
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Closes the current chunk, writes it out, `fsync`s, then tells the waiting reports.
    fn flush(&mut self) -> Result<(), ArchiveError> {
        self.last_flush = Instant::now();
        if !self.dirty {
            return Ok(());
        }
        if let Some(file) = self.file.as_mut() {
            file.writer
                .flush()
                .map_err(ArchiveError::mcap(&file.path))?;
            file.sync
                .sync_data()
                .map_err(ArchiveError::io(&file.path))?;
        }
        self.dirty = false;
        for durable in self.waiting.drain(..) {
            durable.done(Ok(()));
        }
        Ok(())
    }

    fn close(&mut self) -> Result<(), ArchiveError> {
        self.flush()?;
        if let Some(mut file) = self.file.take() {
            file.writer
                .finish()
                .map_err(ArchiveError::mcap(&file.path))?;
            drop(file.writer);
            file.sync.sync_all().map_err(ArchiveError::io(&file.path))?;
        }
        Ok(())
    }

    fn rotate_if_due(&mut self) -> Result<(), ArchiveError> {
        let due = match &self.file {
            Some(f) => {
                let size = f.sync.metadata().map(|m| m.len()).unwrap_or(0);
                size >= self.config.max_bytes || f.opened.elapsed() >= self.config.max_duration
            }
            None => false,
        };
        if due {
            self.close()?;
            self.open()?;
        }
        Ok(())
    }

    /// Writes until finished. On an error, the reports written since the last flush are told
    /// they are not durable, the failure is recorded for [`Archive::failure`], and the queue is
    /// dropped (each queued report's callback then says the archive stopped).
    fn run(&mut self, rx: flume::Receiver<Cmd>) -> Result<Vec<PathBuf>, ArchiveError> {
        let failure = match self.write_all(&rx) {
            Ok(files) => return Ok(files),
            Err(e) => Arc::new(e),
        };
        tracing::error!("{failure}: the archive stops; reports are no longer acknowledged");
        if let Ok(mut f) = self.counters.failure.lock() {
            *f = Some(failure.clone());
        }
        for durable in self.waiting.drain(..) {
            durable.done(Err(NotDurable::WriteFailed(failure.clone())));
        }
        Err(ArchiveError::Writer(failure))
    }

    fn write_all(&mut self, rx: &flume::Receiver<Cmd>) -> Result<Vec<PathBuf>, ArchiveError> {
        loop {
            let deadline = self.last_flush + self.config.flush_interval;
            match rx.recv_deadline(deadline) {
                Ok(cmd) => {
                    if !self.handle(cmd)? {
                        return Ok(self.files.clone());
                    }
                }
                Err(flume::RecvTimeoutError::Timeout) => {}
                Err(flume::RecvTimeoutError::Disconnected) => {
                    self.close()?;
                    return Ok(self.files.clone());
                }
            }
            if self.last_flush.elapsed() >= self.config.flush_interval {
                self.flush()?;
                self.rotate_if_due()?;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::archive::{is_finished, read_archive};
    use crate::testutil::{batch, report};

    #[test]
    fn reports_and_records_read_back_with_their_schemas_and_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "s")).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        archive.samples(batch("bot1", "r1", 0, 5));
        archive
            .report(report("bot1", "r1"), Box::new(move |r| tx.send(r).unwrap()))
            .unwrap();
        archive.samples(batch("bot2", "r2", 0, 3));
        assert_eq!(rx.recv_timeout(Duration::from_secs(5)).unwrap(), Ok(()));
        let files = archive.finish(None).unwrap();
        assert_eq!(files.len(), 1);
        let c = read_archive(&files[0]).unwrap();
        assert_eq!(c.error, None);
        assert_eq!(c.reports, vec![report("bot1", "r1")]);
        assert_eq!(c.records.len(), 8);
        assert!(is_finished(&files[0]).unwrap());
        // The encodings any MCAP reader needs.
        let bytes = std::fs::read(&files[0]).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
        assert!(
            topics.contains(&"/bot1/report".to_owned())
                && topics.contains(&"/bot2/records".to_owned())
        );
        for c in summary.channels.values() {
            assert_eq!(c.message_encoding, "json");
            assert_eq!(c.schema.as_ref().unwrap().encoding, "jsonschema");
        }
    }

    #[test]
    fn a_conflicting_report_is_kept_beside_the_first_and_both_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "conflict")).unwrap();
        let first = report("bot1", "r1");
        let mut other = report("bot1", "r1");
        other.reason = "another version".into();
        let (tx, rx) = std::sync::mpsc::channel();
        let tx2 = tx.clone();
        archive
            .report(first.clone(), Box::new(move |r| tx.send(r).unwrap()))
            .unwrap();
        archive
            .conflict(other.clone(), Box::new(move |r| tx2.send(r).unwrap()))
            .unwrap();
        for _ in 0..2 {
            assert_eq!(rx.recv_timeout(Duration::from_secs(5)).unwrap(), Ok(()));
        }
        let files = archive.finish(None).unwrap();
        let c = read_archive(&files[0]).unwrap();
        assert_eq!(c.error, None);
        assert_eq!(c.reports, vec![first]);
        assert_eq!(c.conflicts, vec![other]);
        let bytes = std::fs::read(&files[0]).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let mut topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
        topics.sort();
        // Only the channels used are declared.
        assert_eq!(topics, ["/bot1/conflicts", "/bot1/report"]);
    }

    #[test]
    fn a_report_the_archive_cannot_take_is_an_error_and_its_callback_stays_silent() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "closed")).unwrap();
        archive.finish(None).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let err = archive
            .report(report("bot1", "r1"), Box::new(move |r| tx.send(r).unwrap()))
            .unwrap_err();
        assert!(matches!(err, ArchiveError::Stopped), "{err}");
        assert!(rx.recv_timeout(Duration::from_millis(100)).is_err());
        assert!(archive.failure().is_none());
    }

    #[test]
    fn a_dropped_durability_callback_reports_that_the_report_is_not_on_disk() {
        let (tx, rx) = std::sync::mpsc::channel();
        drop(Durable(Some(Box::new(move |r| tx.send(r).unwrap()))));
        let r = rx.recv().unwrap();
        assert!(r
            .unwrap_err()
            .to_string()
            .contains("stopped before the report was on disk"));
    }

    #[test]
    fn new_robots_past_a_files_share_start_a_new_file_and_the_archive_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = ArchiveConfig::new(dir.path(), "names");
        config.max_robots_per_file = 100;
        let archive = Archive::start(config).unwrap();
        // Made-up robot names, each with live records and a report.
        let (tx, rx) = std::sync::mpsc::channel();
        for k in 0..1000 {
            let robot = format!("forged{k}");
            assert!(archive.samples(batch(&robot, "r", 0, 1)));
            let tx = tx.clone();
            archive
                .report(report(&robot, "r"), Box::new(move |r| tx.send(r).unwrap()))
                .unwrap();
        }
        for _ in 0..1000 {
            assert_eq!(rx.recv_timeout(Duration::from_secs(20)).unwrap(), Ok(()));
        }
        assert!(archive.failure().is_none());
        let files = archive.finish(None).unwrap();
        assert_eq!(files.len(), 10, "{files:?}");
        let (mut reports, mut records) = (0, 0);
        for f in &files {
            let bytes = std::fs::read(f).unwrap();
            let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
            assert!(summary.channels.len() <= 200);
            let c = read_archive(f).unwrap();
            (reports, records) = (reports + c.reports.len(), records + c.records.len());
        }
        assert_eq!((reports, records), (1000, 1000));
    }

    #[test]
    fn live_record_messages_are_the_json_of_their_live_records_byte_for_byte() {
        let records = [
            Record {
                people: Vec::new(),
                t: 1_800_000_000.123456,
                x: -3.5e-7,
                y: 12.0,
                theta: std::f64::consts::PI,
                v: 0.0,
                omega: -0.0,
                d: None,
                c: Some(1e-300),
            },
            Record {
                people: Vec::new(),
                t: 0.1,
                x: f64::NAN,
                y: f64::INFINITY,
                theta: f64::NEG_INFINITY,
                v: f64::MAX,
                omega: f64::MIN_POSITIVE,
                d: Some(0.8),
                c: None,
            },
        ];
        for (robot, run_id, seq) in [
            ("bot1", "r1", 0),
            ("a \"quoted\" \\ robot\n", "ü-run-\u{1}", u64::MAX),
            ("", "", 7),
        ] {
            let batch = SampleBatch {
                robot: robot.into(),
                run_id: run_id.into(),
                seq,
                records: records.to_vec(),
                dropped: 0,
                wall_offset: None,
            };
            let shared = shared_fields(&batch).unwrap();
            let mut out = vec![b'x'; 3];
            for r in &records {
                encode_record(&shared, r, &mut out).unwrap();
                let want = serde_json::to_vec(&LiveRecord {
                    robot: robot.into(),
                    run_id: run_id.into(),
                    seq,
                    record: r.clone(),
                })
                .unwrap();
                assert_eq!(
                    String::from_utf8_lossy(&out),
                    String::from_utf8_lossy(&want)
                );
            }
        }
    }

    #[test]
    fn files_rotate_by_size() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = ArchiveConfig::new(dir.path(), "rot");
        config.max_bytes = 2000;
        config.flush_interval = Duration::from_millis(10);
        let archive = Archive::start(config).unwrap();
        for k in 0..6 {
            archive.samples(batch("bot1", &format!("r{k}"), 0, 50));
            std::thread::sleep(Duration::from_millis(40));
        }
        let files = archive.finish(None).unwrap();
        assert!(files.len() >= 2, "{files:?}");
        let total: usize = files
            .iter()
            .map(|f| read_archive(f).unwrap().records.len())
            .sum();
        assert_eq!(total, 300);
        assert!(files.iter().all(|f| is_finished(f).unwrap()));
    }
}
