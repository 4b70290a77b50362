//! The archive's writer: the [`Archive`] handle, and the thread behind its bounded queue that
//! writes the session's files, rotates them by size and age, closes a chunk and `fsync`s at
//! least every flush interval, tells each report's sender once it is on disk, and records the
//! failure that stops it. Live records are written as their batches came, one message a batch
//! in CDR ([`fleet_proto::record_batch`]), with the poses, paths, maps and placements of
//! [`super::scene`] beside them; every message's log time is its wall-clock time of receipt.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Instant, SystemTime};

use fleet_core::map::OccupancyGrid;
use fleet_proto::archive as layout;
use fleet_proto::definitions;
use fleet_proto::record_batch;
use fleet_proto::report::{RunReport, SampleBatch};
use fleet_proto::schema::schema_of;
use fleet_proto::stats::FleetStats;
use mcap::records::{MessageHeader, Metadata};

use super::scene::{self, Placements, Trails};
use super::{
    lock_folder, write_options, ArchiveConfig, ArchiveCounters, ArchiveError, DurableFn,
    FolderLock, NotDurable,
};

/// The most map names whose grids the writer keeps (loaded or found missing); a map named
/// past it is drawn without its grid.
const MAX_GRIDS: usize = 256;

/// Now on the wall clock, nanoseconds since the Unix epoch.
fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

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

/// A flushed file to `fsync`, with the reports whose chunks it holds.
struct SyncJob {
    file: Arc<File>,
    path: PathBuf,
    waiting: Vec<Durable>,
}

/// `fsync`s off the writer's thread: the writer hands each flushed file over with the reports
/// it holds and goes on writing (an `fsync` of a second's chunks takes milliseconds to tens of
/// them, which the writer spent waiting); their callbacks fire once the file is on disk. A sync
/// that fails fails the archive: the writer stops at its next flush.
struct Syncer {
    tx: Option<flume::Sender<SyncJob>>,
    thread: Option<std::thread::JoinHandle<()>>,
    failure: Arc<std::sync::Mutex<Option<Arc<ArchiveError>>>>,
}

impl Syncer {
    fn start() -> Result<Syncer, ArchiveError> {
        // Two flushes in flight at most: a slower disk slows the writer, never the memory.
        let (tx, rx) = flume::bounded::<SyncJob>(2);
        let failure = Arc::new(std::sync::Mutex::new(None));
        let failed = failure.clone();
        let thread = std::thread::Builder::new()
            .name("archive-sync".into())
            .spawn(move || {
                for job in rx.iter() {
                    match job.file.sync_data() {
                        Ok(()) => job.waiting.into_iter().for_each(|d| d.done(Ok(()))),
                        Err(source) => {
                            let e = Arc::new(ArchiveError::Io {
                                path: job.path,
                                source,
                            });
                            for d in job.waiting {
                                d.done(Err(NotDurable::WriteFailed(e.clone())));
                            }
                            if let Ok(mut f) = failed.lock() {
                                f.get_or_insert(e);
                            }
                        }
                    }
                }
            })
            .map_err(ArchiveError::io(Path::new("archive sync thread")))?;
        Ok(Syncer {
            tx: Some(tx),
            thread: Some(thread),
            failure,
        })
    }

    /// Why a sync failed, if one did.
    fn failed(&self) -> Option<Arc<ArchiveError>> {
        self.failure.lock().ok().and_then(|f| f.clone())
    }

    /// Hands a flushed file over (waiting while two are being synced).
    fn sync(&self, job: SyncJob) -> Result<(), ArchiveError> {
        match &self.tx {
            Some(tx) => tx.send(job).map_err(|_| ArchiveError::Stopped),
            None => Err(ArchiveError::Stopped),
        }
    }

    /// Waits for every file handed over to be synced; the first failure, if any.
    fn wait(&mut self) -> Result<(), ArchiveError> {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        match self.failed() {
            Some(f) => Err(ArchiveError::Writer(f)),
            None => Ok(()),
        }
    }
}

/// The writer thread: it returns the files it wrote.
type WriterThread = std::thread::JoinHandle<Result<Vec<PathBuf>, ArchiveError>>;

/// The buffer between the MCAP writer and its file, bytes: a chunk's message indexes are many
/// small records, written in one call instead of one each.
const FILE_BUFFER: usize = 1 << 20;

/// How many channels a robot may have.
const TOPICS: usize = 5;

/// The channels of a robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Topic {
    Report,
    Records,
    Conflicts,
    Pose,
    Path,
}

/// A batch of live records for the archive: its CDR as it came (the writer reads its robot and
/// map from the header) and its newest pose's message. What can be built from a batch is built
/// on the sender's thread: the writer's thread is the archive's one serial step, it only writes.
struct Batch {
    pose: Option<Vec<u8>>,
    records: u64,
    cdr: Vec<u8>,
}

impl Batch {
    /// What it counts for in [`ArchiveConfig::queued_bytes`].
    fn bytes(&self) -> usize {
        self.cdr.len() + self.pose.as_ref().map_or(0, Vec::len)
    }
}

/// A run's path, built when its report came.
struct RunPath {
    map: Option<String>,
    cdr: Vec<u8>,
}

enum Cmd {
    /// A report, received at the time given; on the conflicts channel if the flag says so;
    /// with its run's path if its records came.
    Report(Box<RunReport>, Durable, bool, u64, Option<Box<RunPath>>),
    Samples(Batch, u64),
    Finish(Option<Box<FleetStats>>),
}

/// The handle to a running archive.
pub struct Archive {
    tx: flume::Sender<Cmd>,
    counters: Arc<ArchiveCounters>,
    /// The runs in progress, their poses taken from the batches queued.
    trails: std::sync::Mutex<Trails>,
    /// Bytes of the batches queued, and how many may be.
    queued: Arc<AtomicUsize>,
    queued_bytes: usize,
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
        let queued = Arc::new(AtomicUsize::new(0));
        let queued_bytes = config.queued_bytes;
        let mut writer = SessionWriter::new(config, counters.clone(), queued.clone(), lock)?;
        let thread = std::thread::Builder::new()
            .name("archive".into())
            .spawn(move || writer.run(rx))
            .map_err(ArchiveError::io(std::path::Path::new("archive thread")))?;
        Ok(Archive {
            tx,
            counters,
            trails: std::sync::Mutex::new(Trails::default()),
            queued,
            queued_bytes,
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
        let ns = now_ns();
        let path = if conflict {
            None
        } else {
            self.run_path(&report, ns)
        };
        let cmd = Cmd::Report(Box::new(report), Durable(Some(durable)), conflict, ns, path);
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
        if let Cmd::Report(_, mut durable, ..) = refused {
            durable.0.take();
        }
        Err(match self.failure() {
            Some(why) => ArchiveError::Failed(why),
            None => ArchiveError::Stopped,
        })
    }

    /// The path of the reported run, taken out of the runs in progress, if its poses came,
    /// in the frame of its map.
    fn run_path(&self, report: &RunReport, ns: u64) -> Option<Box<RunPath>> {
        let trail = self
            .trails
            .lock()
            .ok()?
            .end_run(&report.robot, &report.run_id)?;
        let map = report.map.clone().or_else(|| trail.map.clone());
        Some(Box::new(RunPath {
            cdr: scene::path_message(&trail, map.as_deref(), ns),
            map,
        }))
    }

    /// Queues live records, encoded here ([`record_batch::encode`]); as
    /// [`Archive::encoded_samples`] otherwise.
    pub fn samples(&self, batch: &SampleBatch) -> bool {
        match record_batch::encode(batch) {
            Ok(cdr) => self.encoded_samples(batch, cdr),
            Err(_) => {
                let n = batch.records.len() as u64;
                self.counters
                    .records_dropped
                    .fetch_add(n, Ordering::Relaxed);
                false
            }
        }
    }

    /// Queues live records, `cdr` being `batch` as [`record_batch::encode`] gives it (the
    /// bytes an agent sent), written as they are; if the queue is full (in messages, or in
    /// [`ArchiveConfig::queued_bytes`]) they are dropped and counted (the report of the run
    /// still gets through). Returns whether they were queued.
    pub fn encoded_samples(&self, batch: &SampleBatch, cdr: Vec<u8>) -> bool {
        let n = batch.records.len() as u64;
        let ns = now_ns();
        let b = Batch {
            pose: scene::pose_message(batch, ns),
            records: n,
            cdr,
        };
        let bytes = b.bytes();
        let room = self.queued.fetch_add(bytes, Ordering::AcqRel) + bytes <= self.queued_bytes;
        if !room || self.tx.try_send(Cmd::Samples(b, ns)).is_err() {
            self.queued.fetch_sub(bytes, Ordering::AcqRel);
            self.counters
                .records_dropped
                .fetch_add(n, Ordering::Relaxed);
            return false;
        }
        // The path holds the poses of the records archived, and only theirs.
        if let Ok(mut trails) = self.trails.lock() {
            trails.batch(batch);
        }
        true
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
    writer: mcap::Writer<BufWriter<File>>,
    /// The file's own handle, for `fsync` and its size.
    sync: Arc<File>,
    opened: Instant,
    /// Channel ids by robot, by topic, each declared with its first message.
    channels: HashMap<String, [Option<u16>; TOPICS]>,
    schemas: Schemas,
    /// The maps whose placement, and grid if there is one, this file holds; and whether it
    /// holds the unknown map's placement.
    maps: BTreeSet<String>,
    unknown_map: bool,
    /// The channels of the maps' grids, and of their placements.
    map_channels: BTreeMap<String, u16>,
    tf_channel: Option<u16>,
}

/// The schema ids of a file.
#[derive(Clone, Copy)]
struct Schemas {
    report: u16,
    records: u16,
    pose: u16,
    path: u16,
    map: u16,
    tf: u16,
}

struct SessionWriter {
    config: ArchiveConfig,
    /// Bytes of the batches queued ([`Archive::encoded_samples`]); the writer takes off each
    /// one's once written.
    queued: Arc<AtomicUsize>,
    /// The archive folder's lock, held while the writer lives.
    _lock: FolderLock,
    counters: Arc<ArchiveCounters>,
    file: Option<OpenFile>,
    index: u32,
    files: Vec<PathBuf>,
    /// Durability callbacks of reports written since the last flush.
    waiting: Vec<Durable>,
    syncer: Syncer,
    last_flush: Instant,
    dirty: bool,
    sequence: u32,
    /// The latest log time written, ns: log times never decrease.
    last_ns: u64,
    placements: Placements,
    /// The grids of the maps named so far (`None`: not in the maps folder, or no folder).
    grids: BTreeMap<String, Option<Arc<OccupancyGrid>>>,
}

impl SessionWriter {
    fn new(
        config: ArchiveConfig,
        counters: Arc<ArchiveCounters>,
        queued: Arc<AtomicUsize>,
        lock: FolderLock,
    ) -> Result<SessionWriter, ArchiveError> {
        let mut w = SessionWriter {
            config,
            queued,
            _lock: lock,
            counters,
            file: None,
            index: 0,
            files: Vec::new(),
            waiting: Vec::new(),
            syncer: Syncer::start()?,
            last_flush: Instant::now(),
            dirty: false,
            sequence: 0,
            last_ns: 0,
            placements: Placements::default(),
            grids: BTreeMap::new(),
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
        let sync = Arc::new(file.try_clone().map_err(ArchiveError::io(&path))?);
        let mut writer = write_options()
            .create(BufWriter::with_capacity(FILE_BUFFER, file))
            .map_err(ArchiveError::mcap(&path))?;
        let report_schema = serde_json::to_vec(&schema_of::<RunReport>()).unwrap_or_default();
        let mut schema = |name: &str, encoding: &str, data: &[u8]| {
            writer
                .add_schema(name, encoding, data)
                .map_err(ArchiveError::mcap(&path))
        };
        let ros2 = layout::ROS2MSG;
        let schemas = Schemas {
            report: schema(
                layout::REPORT_SCHEMA,
                layout::SCHEMA_ENCODING,
                &report_schema,
            )?,
            records: schema(
                layout::RECORD_BATCH_SCHEMA,
                ros2,
                record_batch::DEFINITION.as_bytes(),
            )?,
            pose: schema(
                layout::POSE_SCHEMA,
                ros2,
                definitions::pose_stamped().as_bytes(),
            )?,
            path: schema(layout::PATH_SCHEMA, ros2, definitions::path().as_bytes())?,
            map: schema(
                layout::MAP_SCHEMA,
                ros2,
                definitions::occupancy_grid().as_bytes(),
            )?,
            tf: schema(
                layout::TF_SCHEMA,
                ros2,
                definitions::tf_message().as_bytes(),
            )?,
        };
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
            channels: HashMap::new(),
            schemas,
            maps: BTreeSet::new(),
            unknown_map: false,
            map_channels: BTreeMap::new(),
            tf_channel: None,
        });
        Ok(())
    }

    /// The id of a robot's channel, declared now if it is its first message.
    fn channel(file: &mut OpenFile, robot: &str, topic: Topic) -> Result<u16, ArchiveError> {
        if let Some(Some(c)) = file.channels.get(robot).map(|ids| ids[topic as usize]) {
            return Ok(c);
        }
        let meta = BTreeMap::from([("robot".to_owned(), robot.to_owned())]);
        let s = file.schemas;
        let (json, cdr) = (layout::MESSAGE_ENCODING, layout::CDR);
        let (schema, name, encoding) = match topic {
            Topic::Report => (s.report, layout::report_topic(robot), json),
            Topic::Records => (s.records, layout::records_topic(robot), cdr),
            Topic::Conflicts => (s.report, layout::conflicts_topic(robot), json),
            Topic::Pose => (s.pose, layout::pose_topic(robot), cdr),
            Topic::Path => (s.path, layout::path_topic(robot), cdr),
        };
        let id = file
            .writer
            .add_channel(schema, &name, encoding, &meta)
            .map_err(ArchiveError::mcap(&file.path))?;
        file.channels.entry(robot.to_owned()).or_default()[topic as usize] = Some(id);
        Ok(id)
    }

    /// The ids of a robot's records and pose channels, in one lookup once both are declared.
    fn channel_pair(file: &mut OpenFile, robot: &str) -> Result<(u16, u16), ArchiveError> {
        if let Some(ids) = file.channels.get(robot) {
            if let (Some(r), Some(p)) = (ids[Topic::Records as usize], ids[Topic::Pose as usize]) {
                return Ok((r, p));
            }
        }
        Ok((
            Self::channel(file, robot, Topic::Records)?,
            Self::channel(file, robot, Topic::Pose)?,
        ))
    }

    /// Writes a message received at `ns` (later if an earlier message was written later:
    /// log times never decrease).
    fn write(&mut self, channel: u16, ns: u64, data: &[u8]) -> Result<(), ArchiveError> {
        let Some(file) = self.file.as_mut() else {
            return Err(ArchiveError::Stopped);
        };
        self.sequence = self.sequence.wrapping_add(1);
        let ns = ns.max(self.last_ns);
        self.last_ns = ns;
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
            f.channels.len() >= self.config.max_robots_per_file.clamp(1, 12_000)
                && !f.channels.contains_key(robot)
        });
        if full {
            self.close()?;
            self.open()?;
        }
        Ok(())
    }

    /// The grid of `map`, loaded from the maps folder the first time it is named.
    fn grid(&mut self, map: &str) -> Option<Arc<OccupancyGrid>> {
        if let Some(g) = self.grids.get(map) {
            return g.clone();
        }
        if self.grids.len() >= MAX_GRIDS {
            return None;
        }
        let grid = match self
            .config
            .maps
            .as_deref()
            .and_then(|d| crate::maps::load(d, map))
        {
            Some(Ok(grid)) => Some(Arc::new(grid)),
            Some(Err(e)) => {
                tracing::warn!("map {map:?} is archived without its grid: {e}");
                None
            }
            None => None,
        };
        self.grids.insert(map.to_owned(), grid.clone());
        grid
    }

    /// Writes `map`'s placement in the world frame, and its grid if it has one, unless this
    /// file holds them already.
    fn write_map(&mut self, map: Option<&str>, ns: u64) -> Result<(), ArchiveError> {
        let held = |f: &OpenFile| match map {
            Some(m) => f.maps.contains(m),
            None => f.unknown_map,
        };
        if self.file.as_ref().is_none_or(held) {
            return Ok(());
        }
        let grid = map.and_then(|m| self.grid(m));
        let x = self.placements.place(map, grid.as_deref());
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        match map {
            Some(m) => {
                file.maps.insert(m.to_owned());
            }
            None => file.unknown_map = true,
        }
        let tf = match file.tf_channel {
            Some(c) => c,
            None => {
                let c = file
                    .writer
                    .add_channel(
                        file.schemas.tf,
                        layout::TF_STATIC_TOPIC,
                        layout::CDR,
                        &BTreeMap::new(),
                    )
                    .map_err(ArchiveError::mcap(&file.path))?;
                file.tf_channel = Some(c);
                c
            }
        };
        let grid_channel = match (map, &grid) {
            (Some(m), Some(_)) => Some(
                file.writer
                    .add_channel(
                        file.schemas.map,
                        &layout::map_topic(m),
                        layout::CDR,
                        &BTreeMap::from([("map".to_owned(), m.to_owned())]),
                    )
                    .map_err(ArchiveError::mcap(&file.path))?,
            ),
            _ => None,
        };
        if let (Some(m), Some(c)) = (map, grid_channel) {
            file.map_channels.insert(m.to_owned(), c);
        }
        self.write(tf, ns, &scene::placement_message(map, x, ns))?;
        if let (Some(m), Some(c), Some(g)) = (map, grid_channel, &grid) {
            self.write(c, ns, &scene::grid_message(m, g, ns))?;
        }
        Ok(())
    }

    fn handle(&mut self, cmd: Cmd) -> Result<bool, ArchiveError> {
        match cmd {
            Cmd::Report(report, durable, conflict, ns, path) => {
                self.make_room(&report.robot)?;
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
                // On the aggregator's clock: runs in the order they came, whatever the
                // robot's clock did between them.
                self.write(channel, ns, &json)?;
                self.counters
                    .reports_written
                    .fetch_add(1, Ordering::Relaxed);
                self.waiting.push(durable);
                if let Some(path) = path {
                    self.write_path(&report.robot, &path, ns)?;
                }
            }
            Cmd::Samples(batch, ns) => {
                let written = self.samples(&batch, ns);
                self.queued.fetch_sub(batch.bytes(), Ordering::AcqRel);
                written?;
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

    /// Writes a batch and its pose, on the robot's channels, with the batch's map if this file
    /// does not hold it yet.
    fn samples(&mut self, batch: &Batch, ns: u64) -> Result<(), ArchiveError> {
        // The sender encoded it or checked it whole: a header that does not read is the
        // archive's own error, counted, never written.
        let Ok(header) = record_batch::header(&batch.cdr) else {
            self.counters
                .records_dropped
                .fetch_add(batch.records, Ordering::Relaxed);
            return Ok(());
        };
        self.make_room(header.robot)?;
        self.write_map(header.map, ns)?;
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        let (records, pose) = Self::channel_pair(file, header.robot)?;
        self.write(records, ns, &batch.cdr)?;
        if let Some(p) = &batch.pose {
            self.write(pose, ns, p)?;
        }
        self.counters
            .records_written
            .fetch_add(batch.records, Ordering::Relaxed);
        Ok(())
    }

    /// Writes a run's path, with its map if this file does not hold it yet.
    fn write_path(&mut self, robot: &str, path: &RunPath, ns: u64) -> Result<(), ArchiveError> {
        self.write_map(path.map.as_deref(), ns)?;
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        let channel = Self::channel(file, robot, Topic::Path)?;
        self.write(channel, ns, &path.cdr)
    }

    /// Closes the current chunk and writes it out, then hands the file to the [`Syncer`] with
    /// the waiting reports, told once it is `fsync`ed. Fails if an earlier sync did.
    fn flush(&mut self) -> Result<(), ArchiveError> {
        self.last_flush = Instant::now();
        if let Some(f) = self.syncer.failed() {
            return Err(ArchiveError::Writer(f));
        }
        if !self.dirty {
            return Ok(());
        }
        if let Some(file) = self.file.as_mut() {
            file.writer
                .flush()
                .map_err(ArchiveError::mcap(&file.path))?;
            self.syncer.sync(SyncJob {
                file: file.sync.clone(),
                path: file.path.clone(),
                waiting: std::mem::take(&mut self.waiting),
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
            file.writer
                .finish()
                .map_err(ArchiveError::mcap(&file.path))?;
            file.writer
                .into_inner()
                .flush()
                .map_err(ArchiveError::io(&file.path))?;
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
        let written = self.write_all(&rx);
        // Every file handed over synced, every callback told, before the files are returned.
        let synced = self.syncer.wait();
        let failure = match written.and_then(|files| synced.map(|()| files)) {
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
                    // What else waits, taken under one lock of the queue rather than one each:
                    // the senders lock it for every batch.
                    for cmd in rx.drain() {
                        if !self.handle(cmd)? {
                            return Ok(self.files.clone());
                        }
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
        archive.samples(&batch("bot1", "r1", 0, 5));
        archive
            .report(report("bot1", "r1"), Box::new(move |r| tx.send(r).unwrap()))
            .unwrap();
        archive.samples(&batch("bot2", "r2", 0, 3));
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
            let schema = c.schema.as_ref().unwrap();
            if c.topic.ends_with("/report") {
                assert_eq!(c.message_encoding, "json");
                assert_eq!(schema.encoding, "jsonschema");
            } else {
                assert_eq!(c.message_encoding, "cdr", "{}", c.topic);
                assert_eq!(schema.encoding, "ros2msg", "{}", c.topic);
            }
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
            assert!(archive.samples(&batch(&robot, "r", 0, 1)));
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
            // At most five channels for each of 100 robots, and the placements'.
            assert!(summary.channels.len() <= 501, "{}", summary.channels.len());
            let c = read_archive(f).unwrap();
            (reports, records) = (reports + c.reports.len(), records + c.records.len());
        }
        assert_eq!((reports, records), (1000, 1000));
    }

    /// A batch is written as it came, one message; the scene's messages beside it, log times
    /// the wall clock of receipt, never decreasing.
    #[test]
    fn a_batch_is_one_message_of_its_bytes_with_its_pose_and_the_runs_path_at_its_end() {
        let dir = tempfile::tempdir().unwrap();
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "cdr")).unwrap();
        let before = now_ns();
        let mut b0 = batch("bot1", "r1", 0, 4);
        b0.map = Some("office02".into());
        let mut b1 = batch("bot1", "r1", 1, 3);
        b1.map = b0.map.clone();
        let sent = record_batch::encode(&b0).unwrap();
        assert!(archive.encoded_samples(&b0, sent.clone()));
        assert!(archive.samples(&b1));
        assert_eq!(report_on_disk(&archive, report("bot1", "r1")), Ok(()));
        let files = archive.finish(None).unwrap();
        let after = now_ns();
        let bytes = std::fs::read(&files[0]).unwrap();
        let mut seen: Vec<(String, u64, Vec<u8>)> = Vec::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            seen.push((m.channel.topic.clone(), m.log_time, m.data.to_vec()));
        }
        let topics: Vec<&str> = seen.iter().map(|(t, ..)| t.as_str()).collect();
        assert_eq!(
            topics,
            [
                "/tf_static",
                "/bot1/records",
                "/bot1/pose",
                "/bot1/records",
                "/bot1/pose",
                "/bot1/report",
                "/bot1/path",
            ]
        );
        assert_eq!(seen[1].2, sent);
        assert_eq!(record_batch::decode(&seen[3].2).unwrap(), b1);
        assert!(seen.windows(2).all(|w| w[0].1 <= w[1].1));
        assert!(seen[0].1 >= before && seen[6].1 <= after);
        // The path: the run's seven poses, in the frame of the batches' map.
        let path: fleet_proto::ros::Path = fleet_proto::ros::decode(&seen[6].2).unwrap();
        assert_eq!(path.header.frame_id, "map/office02");
        let xs: Vec<f64> = path.poses.iter().map(|p| p.pose.position.x).collect();
        assert_eq!(xs, [0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0]);
        let pose: fleet_proto::ros::PoseStamped = fleet_proto::ros::decode(&seen[2].2).unwrap();
        assert_eq!(pose.pose.position.x, 3.0);
        // Without a maps folder the map is placed but has no grid.
        let tf: fleet_proto::ros::TFMessage = fleet_proto::ros::decode(&seen[0].2).unwrap();
        assert_eq!(tf.transforms[0].child_frame_id, "map/office02");
        assert_eq!(tf.transforms[0].header.frame_id, "world");
        let c = read_archive(&files[0]).unwrap();
        assert_eq!((c.records.len(), c.other_messages), (7, 0));
    }

    /// Queues `r` and waits for its durability callback.
    fn report_on_disk(archive: &Archive, r: RunReport) -> Result<(), NotDurable> {
        let (tx, rx) = std::sync::mpsc::channel();
        archive
            .report(r, Box::new(move |result| tx.send(result).unwrap()))
            .unwrap();
        rx.recv_timeout(Duration::from_secs(5)).unwrap()
    }

    /// An archive in `dir` whose queue has room for `room(bytes of a batch)` bytes of live
    /// records, with a batch of four records and its CDR.
    fn archive_with_room(
        dir: &std::path::Path,
        room: impl Fn(usize) -> usize,
    ) -> (Archive, SampleBatch, Vec<u8>) {
        let b = batch("bot1", "r1", 0, 4);
        let cdr = record_batch::encode(&b).unwrap();
        let mut config = ArchiveConfig::new(dir, "bytes");
        config.queued_bytes = room(cdr.len());
        (Archive::start(config).unwrap(), b, cdr)
    }

    #[test]
    fn live_records_past_the_queues_bytes_are_dropped_and_counted_and_the_report_still_comes() {
        let dir = tempfile::tempdir().unwrap();
        // Room for the batch, not for its pose as well.
        let (archive, b, cdr) = archive_with_room(dir.path(), |batch| batch);
        assert!(!archive.encoded_samples(&b, cdr.clone()));
        assert!(!archive.samples(&b));
        assert_eq!(
            archive.counters().records_dropped.load(Ordering::Relaxed),
            8
        );
        assert_eq!(report_on_disk(&archive, report("bot1", "r1")), Ok(()));
        let files = archive.finish(None).unwrap();
        let c = read_archive(&files[0]).unwrap();
        // The report, without a path: the path holds only records that were archived.
        assert_eq!(
            (c.reports.len(), c.records.len(), c.other_messages),
            (1, 0, 0)
        );
        assert_eq!(
            archive.counters().records_written.load(Ordering::Relaxed),
            0
        );
    }

    #[test]
    fn the_queues_bytes_come_back_as_batches_are_written() {
        let dir = tempfile::tempdir().unwrap();
        // Room for about two batches with their poses at a time.
        let (archive, b, cdr) = archive_with_room(dir.path(), |batch| 2 * batch + 400);
        let mut queued = 0;
        for _ in 0..200 {
            while !archive.encoded_samples(&b, cdr.clone()) {
                std::thread::yield_now();
            }
            queued += 1;
        }
        let files = archive.finish(None).unwrap();
        assert_eq!(queued, 200);
        assert_eq!(read_archive(&files[0]).unwrap().records.len(), 800);
        assert_eq!(archive.queued.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn files_rotate_by_size() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = ArchiveConfig::new(dir.path(), "rot");
        config.max_bytes = 2000;
        config.flush_interval = Duration::from_millis(10);
        let archive = Archive::start(config).unwrap();
        for k in 0..6 {
            archive.samples(&batch("bot1", &format!("r{k}"), 0, 50));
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
