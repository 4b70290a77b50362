//! The MCAP archive of evaluation sessions.
//!
//! A writer on its own thread, fed by a bounded queue: the Zenoh side never waits on the disk,
//! and when the queue is full the wait is measured (reports) or the live records are dropped
//! and counted (never silently). The queue is bounded in messages and, for live records, in
//! bytes ([`ArchiveConfig::queued_bytes`]). The file layout is [`fleet_proto::archive`]'s: per
//! robot, `/<robot>/report` (one [`RunReport`] a message, JSON with its JSON Schema),
//! `/<robot>/records` (one `fleet_eval_msgs/msg/RecordBatch` a message, the CDR bytes the
//! agent sent), `/<robot>/conflicts` (reports of known runs with other content, kept so that
//! acknowledging them loses nothing), and the scene Foxglove draws ([`scene`]): the pose of
//! each batch, each run's path, the maps and where they lie. Log times are the aggregator's
//! clock of receipt. The session's settings are a metadata record `session`; the fleet
//! statistics at the end, a metadata record `fleet_stats` (the JSON under the key `json`).
//!
//! What can be built from a batch (its pose message, its run's path) is built on the sender's
//! thread; the writer's thread, the archive's one serial step, only files messages and
//! compresses chunks (zstd, on its own thread: [`write_options`]).
//!
//! Chunks are zstd-compressed and closed at least every `flush_interval` (1 s), then the file
//! is `fsync`ed: a `kill -9` loses at most the last interval of live records. A report's
//! durability callback fires only after the chunk holding it is on disk, so reports are
//! acknowledged to agents only once archived. Files rotate by size and by age. A file that a
//! crash left without its summary is recovered ([`recover`]) into a valid indexed MCAP holding
//! every message of its complete chunks.
//!
//! - `write.rs`: the [`Archive`] handle and its writer thread: files, rotation, chunk flush and
//!   `fsync`, durability callbacks, failure.
//! - `read.rs`: reading files back ([`read_archive`], [`read_metadata`], [`is_finished`],
//!   [`files_in`]).
//! - `scene.rs`: the messages Foxglove's 3D panel draws, and the runs in progress.
//! - `recover.rs`: rewriting a file a crash left unfinished, or damaged ([`recover`]).
//! - `lock.rs`: one aggregator per archive folder ([`lock_folder`], [`FolderLock`]): a second
//!   one would write beside the first and, recovering its live file at start, replace it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::sync::Arc;
use std::time::Duration;

use fleet_proto::report::RunReport;

mod lock;
mod read;
mod recover;
pub mod scene;
mod write;

pub use fleet_proto::archive::LiveRecord;
pub use lock::{lock_folder, FolderLock};
pub use read::{files_in, is_finished, read_archive, read_metadata};
pub use recover::recover;
pub use write::Archive;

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
    /// Another process holds the archive folder's lock.
    #[error(
        "archive folder {dir} is in use by another aggregator{}: one aggregator per archive folder",
        .holder.as_ref().map(|h| format!(" ({h})")).unwrap_or_default()
    )]
    Locked {
        dir: PathBuf,
        holder: Option<String>,
    },
    /// A file that does not begin as an MCAP file does: not recovered, not read as empty.
    #[error("archive {path}: not an MCAP file")]
    NotMcap { path: PathBuf },
    #[error("the archive's writer thread has stopped")]
    Stopped,
    /// A report offered after the writer failed.
    #[error("the archive failed earlier: {0}")]
    Failed(Arc<ArchiveError>),
    /// The writer's failure as its thread ended with it, shared with the counters and the
    /// reports it kept off the disk.
    #[error(transparent)]
    Writer(Arc<ArchiveError>),
}

impl ArchiveError {
    /// The error of an MCAP operation on the file at `path`.
    fn mcap(path: &Path) -> impl FnOnce(mcap::McapError) -> ArchiveError + '_ {
        move |source| ArchiveError::Mcap {
            path: path.to_owned(),
            source,
        }
    }

    /// The error of a file operation on `path`.
    fn io(path: &Path) -> impl Fn(std::io::Error) -> ArchiveError + '_ {
        move |source| ArchiveError::Io {
            path: path.to_owned(),
            source,
        }
    }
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

/// Why a report is not on disk, and never will be from this archive. Cloneable: the writer's
/// failure is shared by every report it kept off the disk.
#[derive(Debug, Clone, thiserror::Error)]
pub enum NotDurable {
    /// The writer stopped (it failed, its queue was discarded) before the report was written.
    #[error("the archive stopped before the report was on disk")]
    Stopped,
    /// The report reached the writer after its last file was closed.
    #[error("the archive is closed")]
    Closed,
    /// The report was written, but the file failed before it was flushed and `fsync`ed.
    #[error("not on disk: {0}")]
    WriteFailed(Arc<ArchiveError>),
    /// The archive did not take the report at all (its writer had stopped or failed).
    #[error(transparent)]
    Refused(Arc<ArchiveError>),
}

/// Two reasons are equal when they are the same variant with the same failure (the very same
/// error, shared).
impl PartialEq for NotDurable {
    fn eq(&self, other: &NotDurable) -> bool {
        match (self, other) {
            (NotDurable::Stopped, NotDurable::Stopped)
            | (NotDurable::Closed, NotDurable::Closed) => true,
            (NotDurable::WriteFailed(a), NotDurable::WriteFailed(b))
            | (NotDurable::Refused(a), NotDurable::Refused(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}

/// What a report's sender is told once the report is on disk, or why it never will be.
pub type DurableFn = Box<dyn FnOnce(Result<(), NotDurable>) + Send>;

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
    /// Bytes of live records that may wait for the writer: past it, batches are dropped and
    /// counted (reports still wait for room). Batches are up to a few MiB each, so a count of
    /// messages alone would not bound the memory they take.
    pub queued_bytes: usize,
    /// Robots a file holds channels for (up to five each, of the 65 535 ids an MCAP file
    /// has; at most 12 000); a new robot past this starts a new file, so that no number of
    /// robot names stops the archive.
    pub max_robots_per_file: usize,
    /// The maps folder ([`crate::maps`]) whose grids the archive writes for the maps the runs
    /// name; without one, maps are placed but drawn without their grids.
    pub maps: Option<PathBuf>,
}

impl ArchiveConfig {
    /// Defaults: 256 MiB or 1 hour a file, chunks closed every second, 65536 messages queued,
    /// 32 MiB of them live records (a tenth of a second of records at the archive's full rate,
    /// minutes of a hundred robots').
    pub fn new(dir: impl Into<PathBuf>, session: impl Into<String>) -> ArchiveConfig {
        ArchiveConfig {
            dir: dir.into(),
            session: session.into(),
            settings: BTreeMap::new(),
            max_bytes: 256 << 20,
            max_duration: Duration::from_secs(3600),
            flush_interval: Duration::from_secs(1),
            capacity: 65536,
            queued_bytes: 32 << 20,
            max_robots_per_file: 8192,
            maps: None,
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
    pub failure: std::sync::Mutex<Option<Arc<ArchiveError>>>,
}

/// What an archive file holds.
#[derive(Debug, Default)]
pub struct ArchiveContents {
    pub reports: Vec<RunReport>,
    /// Reports of runs already archived that came again with other content.
    pub conflicts: Vec<RunReport>,
    pub records: Vec<LiveRecord>,
    /// Messages that were not reports or records of this archive.
    pub other_messages: u64,
    /// What was damaged or missing, each with its byte offset in the file (a chunk whose CRC
    /// does not match, a truncated file, a summary that does not match); the rest was read.
    /// `None`: the file is intact.
    pub error: Option<String>,
    /// How many damaged or missing parts `error` names.
    pub damaged: u64,
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    pub messages: u64,
    /// Why the original stopped where it did.
    pub damage: Option<String>,
}

/// The settings of every MCAP writer of the archive, the session writer's and recovery's:
/// profile, library, zstd chunks compressed on the writer's own thread.
///
/// The `mcap` crate's default hands each chunk to zstd worker threads, then waits for them
/// when the chunk closes: the writer and the workers take turns, never overlap, and the
/// hand-offs cost more than the workers save. On the writer's thread, the other cores stay
/// with the collectors that feed it (2.0x the rate on a 2-core machine, docs/benchmarks.md).
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .profile(fleet_proto::archive::PROFILE)
        .library(concat!("fleet-aggregator ", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
}
