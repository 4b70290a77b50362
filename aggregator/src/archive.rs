//! The MCAP archive of evaluation sessions.
//!
//! A writer on its own thread, fed by a bounded channel: the Zenoh side never waits on the
//! disk, and when the channel is full the wait is measured (reports) or the live records are
//! dropped and counted (never silently). Per robot, two channels: `/<robot>/report` (one
//! [`RunReport`] a message, log time = its end) and `/<robot>/records` (one [`LiveRecord`] a
//! message, log time = the record's time), schema encoding `jsonschema` (the schemas of
//! `fleet-proto`), message encoding `json`, so that any MCAP reader (Foxglove) plots every
//! field. The session's settings are a metadata record `session`; the fleet statistics at the
//! end, a metadata record `fleet_stats` (the JSON under the key `json`).
//!
//! Chunks are zstd-compressed and closed at least every `flush_interval` (1 s), then the file
//! is `fsync`ed: a `kill -9` loses at most the last interval of live records. A report's
//! durability callback fires only after the chunk holding it is on disk, so reports are
//! acknowledged to agents only once archived. Files rotate by size and by age. A file that a
//! crash left without its summary is recovered ([`recover`]) into a valid indexed MCAP holding
//! every message of its complete chunks.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_proto::report::{RunReport, Record, SampleBatch};
use fleet_proto::schema::schema_of;
use fleet_proto::stats::FleetStats;
use mcap::records::{MessageHeader, Metadata};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The longest record a reader accepts: a corrupt length field must be an error, not an
/// allocation of exabytes.
const RECORD_LIMIT: usize = 256 << 20;

/// A message reader that refuses absurd record lengths.
fn reader<R: std::io::Read>(source: R) -> mcap::io::MessageReader<R> {
    let options =
        mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT);
    mcap::io::MessageReader::new_with_options(source, options)
}

/// The MCAP magic that ends a finished file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// One live record in the archive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LiveRecord {
    pub robot: String,
    pub run_id: String,
    /// The batch it came in.
    pub seq: u64,
    /// The fields of an MRPB log line, as the agent published them.
    #[serde(flatten)]
    pub record: Record,
}

/// Why the archive failed.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    #[error("archive {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("archive {path}: {}", with_causes(.source))]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("archive {path}: cannot encode: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("the archive's writer thread has stopped")]
    Stopped,
    #[error("the archive failed earlier: {0}")]
    Failed(String),
}

/// An error and its causes on one line ("I/O error ...: File too large"): an MCAP error alone
/// does not say which I/O error it wraps.
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        cause = c.source();
    }
    text
}

/// How to archive.
#[derive(Debug, Clone)]
pub struct ArchiveConfig {
    pub dir: PathBuf,
    /// The session's name, the start of every file name.
    pub session: String,
    /// The session's settings, written as the `session` metadata record of every file.
    pub settings: BTreeMap<String, String>,
    /// Start a new file past this size, bytes.
    pub max_bytes: u64,
    /// Start a new file past this age.
    pub max_duration: Duration,
    /// Close the chunk and `fsync` at least this often.
    pub flush_interval: Duration,
    /// Messages that may wait for the writer.
    pub capacity: usize,
}

impl ArchiveConfig {
    /// Defaults: 256 MiB or 1 hour a file, chunks closed every second, 65536 messages queued.
    pub fn new(dir: impl Into<PathBuf>, session: impl Into<String>) -> ArchiveConfig {
        ArchiveConfig {
            dir: dir.into(),
            session: session.into(),
            settings: BTreeMap::new(),
            max_bytes: 256 << 20,
            max_duration: Duration::from_secs(3600),
            flush_interval: Duration::from_secs(1),
            capacity: 65536,
        }
    }
}

/// What the archive counted.
#[derive(Debug, Default)]
pub struct ArchiveCounters {
    pub reports_written: AtomicU64,
    pub records_written: AtomicU64,
    /// Live records dropped because the writer could not keep up.
    pub records_dropped: AtomicU64,
    /// Times a sender found the queue full and waited.
    pub waits: AtomicU64,
    /// Total time senders waited, microseconds.
    pub wait_micros: AtomicU64,
    pub files: AtomicU64,
    /// Why the writer stopped, if it failed (a full disk, say); nothing is archived after.
    pub failure: std::sync::Mutex<Option<String>>,
}

/// What a report's sender is told once the report is on disk, or why it never will be.
pub type DurableFn = Box<dyn FnOnce(Result<(), String>) + Send>;

/// A report's durability callback, called exactly once: with `Ok` once the report is on disk,
/// or with an error. Dropped uncalled (the writer failed, its queue was discarded), it says so.
struct Durable(Option<DurableFn>);

impl Durable {
    fn done(mut self, result: Result<(), String>) {
        if let Some(f) = self.0.take() {
            f(result);
        }
    }
}

impl Drop for Durable {
    fn drop(&mut self) {
        if let Some(f) = self.0.take() {
            f(Err(
                "the archive stopped before the report was on disk".into()
            ));
        }
    }
}

/// The writer thread: it returns the files it wrote.
type WriterThread = std::thread::JoinHandle<Result<Vec<PathBuf>, ArchiveError>>;

enum Cmd {
    Report(Box<RunReport>, Durable),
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
    /// Starts the writer thread; the first file is created at once.
    pub fn start(config: ArchiveConfig) -> Result<Archive, ArchiveError> {
        std::fs::create_dir_all(&config.dir).map_err(|source| ArchiveError::Io {
            path: config.dir.clone(),
            source,
        })?;
        let counters = Arc::new(ArchiveCounters::default());
        let (tx, rx) = flume::bounded(config.capacity);
        let mut writer = SessionWriter::new(config, counters.clone())?;
        let thread = std::thread::Builder::new()
            .name("archive".into())
            .spawn(move || writer.run(rx))
            .map_err(|source| ArchiveError::Io {
                path: PathBuf::from("archive thread"),
                source,
            })?;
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
    pub fn failure(&self) -> Option<String> {
        self.counters.failure.lock().ok().and_then(|f| f.clone())
    }

    /// Queues a report (waiting, measured, if the queue is full); `durable` fires once it is
    /// on disk, or with the error that kept it off. If the report cannot even be queued, the
    /// error is returned and `durable` is not called.
    pub fn report(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError> {
        let cmd = Cmd::Report(Box::new(report), Durable(Some(durable)));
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
        if let Cmd::Report(_, mut durable) = refused {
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
    /// Schema ids and channel ids by robot: (report, records).
    channels: BTreeMap<String, (u16, u16)>,
    schemas: (u16, u16),
}

struct SessionWriter {
    config: ArchiveConfig,
    counters: Arc<ArchiveCounters>,
    file: Option<OpenFile>,
    index: u32,
    files: Vec<PathBuf>,
    /// Durability callbacks of reports written since the last flush.
    waiting: Vec<Durable>,
    last_flush: Instant,
    dirty: bool,
    sequence: u32,
}

impl SessionWriter {
    fn new(
        config: ArchiveConfig,
        counters: Arc<ArchiveCounters>,
    ) -> Result<SessionWriter, ArchiveError> {
        let mut w = SessionWriter {
            config,
            counters,
            file: None,
            index: 0,
            files: Vec::new(),
            waiting: Vec::new(),
            last_flush: Instant::now(),
            dirty: false,
            sequence: 0,
        };
        w.open()?;
        Ok(w)
    }

    fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> ArchiveError + '_ {
        move |source| ArchiveError::Mcap {
            path: path.to_owned(),
            source,
        }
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
        let sync = file.try_clone().map_err(|source| ArchiveError::Io {
            path: path.clone(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .profile("fleet-eval")
            .library(concat!("fleet-aggregator ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .create(file)
            .map_err(Self::mcap_err(&path))?;
        let report_schema = serde_json::to_vec(&schema_of::<RunReport>()).unwrap_or_default();
        let record_schema = serde_json::to_vec(&schema_of::<LiveRecord>()).unwrap_or_default();
        let schemas = (
            writer
                .add_schema("fleet_eval.RunReport", "jsonschema", &report_schema)
                .map_err(Self::mcap_err(&path))?,
            writer
                .add_schema("fleet_eval.LiveRecord", "jsonschema", &record_schema)
                .map_err(Self::mcap_err(&path))?,
        );
        let mut settings = self.config.settings.clone();
        settings.insert("session".into(), self.config.session.clone());
        settings.insert("file_index".into(), self.index.to_string());
        writer
            .write_metadata(&Metadata {
                name: "session".into(),
                metadata: settings,
            })
            .map_err(Self::mcap_err(&path))?;
        self.counters.files.fetch_add(1, Ordering::Relaxed);
        self.files.push(path.clone());
        self.file = Some(OpenFile {
            path,
            writer,
            sync,
            opened: Instant::now(),
            channels: BTreeMap::new(),
            schemas,
        });
        Ok(())
    }

    fn channels(file: &mut OpenFile, robot: &str) -> Result<(u16, u16), ArchiveError> {
        if let Some(&c) = file.channels.get(robot) {
            return Ok(c);
        }
        let meta = BTreeMap::from([("robot".to_owned(), robot.to_owned())]);
        let report = file
            .writer
            .add_channel(file.schemas.0, &format!("/{robot}/report"), "json", &meta)
            .map_err(Self::mcap_err(&file.path))?;
        let records = file
            .writer
            .add_channel(file.schemas.1, &format!("/{robot}/records"), "json", &meta)
            .map_err(Self::mcap_err(&file.path))?;
        file.channels.insert(robot.to_owned(), (report, records));
        Ok((report, records))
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
            .map_err(Self::mcap_err(&file.path))?;
        self.dirty = true;
        Ok(())
    }

    fn handle(&mut self, cmd: Cmd) -> Result<bool, ArchiveError> {
        match cmd {
            Cmd::Report(report, durable) => {
                let Some(file) = self.file.as_mut() else {
                    durable.done(Err("the archive is closed".into()));
                    return Ok(true);
                };
                let (channel, _) = Self::channels(file, &report.robot)?;
                let json = serde_json::to_vec(&*report).map_err(|source| ArchiveError::Json {
                    path: file.path.clone(),
                    source,
                })?;
                self.write(channel, report.ended_at, &json)?;
                self.counters
                    .reports_written
                    .fetch_add(1, Ordering::Relaxed);
                self.waiting.push(durable);
            }
            Cmd::Samples(batch) => {
                let Some(file) = self.file.as_mut() else {
                    return Ok(true);
                };
                let (_, channel) = Self::channels(file, &batch.robot)?;
                let n = batch.records.len() as u64;
                for s in batch.records {
                    let record = LiveRecord {
                        robot: batch.robot.clone(),
                        run_id: batch.run_id.clone(),
                        seq: batch.seq,
                        record: s,
                    };
                    let json = serde_json::to_vec(&record).unwrap_or_default();
                    self.write(channel, s.t, &json)?;
                }
                self.counters
                    .records_written
                    .fetch_add(n, Ordering::Relaxed);
            }
            Cmd::Finish(stats) => {
                if let (Some(stats), Some(file)) = (stats, self.file.as_mut()) {
                    let json = serde_json::to_string(&stats).unwrap_or_default();
                    file.writer
                        .write_metadata(&Metadata {
                            name: "fleet_stats".into(),
                            metadata: BTreeMap::from([("json".to_owned(), json)]),
                        })
                        .map_err(Self::mcap_err(&file.path))?;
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
            file.writer.flush().map_err(Self::mcap_err(&file.path))?;
            file.sync.sync_data().map_err(|source| ArchiveError::Io {
                path: file.path.clone(),
                source,
            })?;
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
            file.writer.finish().map_err(Self::mcap_err(&file.path))?;
            drop(file.writer);
            file.sync.sync_all().map_err(|source| ArchiveError::Io {
                path: file.path.clone(),
                source,
            })?;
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
        let result = self.write_all(&rx);
        if let Err(e) = &result {
            tracing::error!("{e}: the archive stops; reports are no longer acknowledged");
            if let Ok(mut f) = self.counters.failure.lock() {
                *f = Some(e.to_string());
            }
            for durable in self.waiting.drain(..) {
                durable.done(Err(format!("not on disk: {e}")));
            }
        }
        result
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

/// What an archive file holds.
#[derive(Debug, Default)]
pub struct ArchiveContents {
    pub reports: Vec<RunReport>,
    pub records: Vec<LiveRecord>,
    /// Messages that were not reports or records of this archive.
    pub other_messages: u64,
    /// Why reading stopped before the end, if it did (a truncated file).
    pub error: Option<String>,
}

/// Reads an archive file back, message by message; a damaged file gives what precedes the
/// damage and says what broke.
pub fn read_archive(path: &Path) -> Result<ArchiveContents, ArchiveError> {
    let file = File::open(path).map_err(|source| ArchiveError::Io {
        path: path.to_owned(),
        source,
    })?;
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
        if topic.ends_with("/report") {
            match serde_json::from_slice(&message.data) {
                Ok(r) => out.reports.push(r),
                Err(_) => out.other_messages += 1,
            }
        } else if topic.ends_with("/records") {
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
    let io = |source| ArchiveError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if len < 2 * MAGIC.len() as u64 {
        return Ok(false);
    }
    let mut tail = [0u8; MAGIC.len()];
    file.seek(SeekFrom::End(-(MAGIC.len() as i64)))
        .and_then(|_| file.read_exact(&mut tail))
        .map_err(io)?;
    Ok(tail == MAGIC)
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
        Err(source) => {
            return Err(ArchiveError::Io {
                path: dir.to_owned(),
                source,
            })
        }
    };
    files.sort();
    Ok(files)
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    pub messages: u64,
    /// Why the original stopped where it did.
    pub damage: Option<String>,
}

/// Streams every record of the MCAP file at `path` to `f`, chunks decompressed, until the end,
/// the first damage (a truncated or corrupt record), or `f` returning `Some(why)`. Returns why
/// it stopped early, if it did.
fn each_record(
    path: &Path,
    mut f: impl FnMut(mcap::records::Record<'_>) -> Result<Option<String>, ArchiveError>,
) -> Result<Option<String>, ArchiveError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    use std::io::Read;

    let io = |source| ArchiveError::Io {
        path: path.to_owned(),
        source,
    };
    let mut input = std::io::BufReader::new(File::open(path).map_err(io)?);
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

/// Rewrites a file that a crash left unfinished into a valid indexed MCAP holding every
/// record of its complete chunks and everything before them: schemas, channels, messages (same
/// times), metadata (the `session` settings) and attachments, plus a `recovered` metadata
/// record saying what broke. In place: the new file is written beside it, `fsync`ed, renamed
/// over it, and the folder is `fsync`ed.
pub fn recover(path: &Path) -> Result<Recovered, ArchiveError> {
    use mcap::records::Record;

    let io = |source| ArchiveError::Io {
        path: path.to_owned(),
        source,
    };
    // Fail early on a missing file, before creating anything beside it.
    File::open(path).map_err(io)?;
    let tmp = path.with_extension("mcap.recovering");
    let tmp_io = |source| ArchiveError::Io {
        path: tmp.clone(),
        source,
    };
    let out = File::create(&tmp).map_err(tmp_io)?;
    let mut writer = mcap::WriteOptions::new()
        .profile("fleet-eval")
        .library(concat!("fleet-aggregator ", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .create(out)
        .map_err(SessionWriter::mcap_err(&tmp))?;
    let werr = SessionWriter::mcap_err;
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
            name: "recovered".into(),
            metadata: BTreeMap::from([(
                "damage".to_owned(),
                damage.clone().unwrap_or_else(|| "none".into()),
            )]),
        })
        .map_err(werr(&tmp))?;
    writer.finish().map_err(werr(&tmp))?;
    drop(writer);
    File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(tmp_io)?;
    std::fs::rename(&tmp, path).map_err(io)?;
    // Make the rename itself durable.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|source| ArchiveError::Io {
                path: dir.to_owned(),
                source,
            })?;
    }
    Ok(Recovered { messages, damage })
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::metrics::Metrics;
    use fleet_proto::report::{Outcome, Pose2D, RejectionCounts, Record};

    fn report(robot: &str, run: &str) -> RunReport {
        RunReport {
            robot: robot.into(),
            planner: "dwa".into(),
            run_id: run.into(),
            map: None,
            start: None,
            goal: Pose2D::default(),
            outcome: Outcome::Reached,
            reason: String::new(),
            started_at: 100.0,
            ended_at: 110.0,
            records: 2,
            rejected_records: 0,
            rejections: RejectionCounts::default(),
            rejected_messages: Default::default(),
            samples_dropped: 0,
            d_safe: 0.5,
            metrics: Metrics::default(),
            agent: String::new(),
        }
    }

    fn batch(robot: &str, run: &str, n: usize) -> SampleBatch {
        SampleBatch {
            robot: robot.into(),
            run_id: run.into(),
            seq: 0,
            records: (0..n)
                .map(|k| Record {
                    t: 100.0 + k as f64,
                    x: k as f64,
                    y: 0.0,
                    theta: 0.0,
                    v: 0.5,
                    omega: 0.0,
                    d: Some(1.0),
                    c: None,
                })
                .collect(),
            dropped: 0,
        }
    }

    #[test]
    fn reports_and_records_read_back_with_their_schemas_and_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "s")).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        archive.samples(batch("bot1", "r1", 5));
        archive
            .report(report("bot1", "r1"), Box::new(move |r| tx.send(r).unwrap()))
            .unwrap();
        archive.samples(batch("bot2", "r2", 3));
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
    fn a_report_is_durable_before_the_file_is_finished_and_survives_a_crash() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "crash")).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        archive.samples(batch("bot1", "r1", 10));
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
        assert_eq!(archive.failure(), None);
    }

    #[test]
    fn a_dropped_durability_callback_reports_that_the_report_is_not_on_disk() {
        let (tx, rx) = std::sync::mpsc::channel();
        drop(Durable(Some(Box::new(move |r| tx.send(r).unwrap()))));
        let r = rx.recv().unwrap();
        assert!(r
            .unwrap_err()
            .contains("stopped before the report was on disk"));
    }

    #[test]
    fn a_truncated_file_is_recovered_up_to_its_last_complete_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = ArchiveConfig::new(dir.path(), "cut");
        config.flush_interval = Duration::from_millis(20);
        let archive = Archive::start(config).unwrap();
        for k in 0..5 {
            archive.samples(batch("bot1", &format!("r{k}"), 20));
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

    #[test]
    fn files_rotate_by_size() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = ArchiveConfig::new(dir.path(), "rot");
        config.max_bytes = 2000;
        config.flush_interval = Duration::from_millis(10);
        let archive = Archive::start(config).unwrap();
        for k in 0..6 {
            archive.samples(batch("bot1", &format!("r{k}"), 50));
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
