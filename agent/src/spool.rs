//! The agent's spool: finished run reports on disk until an aggregator acknowledges them, and
//! a checkpoint of the run in progress so that a crash loses no run.
//!
//! Each report is one file `<run_id>.json`, written to a temporary name, flushed to disk
//! (`fsync`), renamed into place, and the directory flushed too: a report is either wholly
//! there or not at all. The checkpoint `active.json` is written the same way when a run
//! starts; its updates (every second) are written and renamed into place without the flushes:
//! an agent that crashes finds the latest (the kernel holds it), a machine that loses power an
//! earlier one or the first, never a torn one (a rename replaces the file whole).
//!
//! The spool keeps an index of the reports it holds, in memory, keyed by run id: loaded from
//! the directory when it opens, extended by [`Spool::put`] once a report is durable. Readers
//! ([`Spool::reports`], [`Spool::contains`]) never touch the disk, and [`Spool::remove`]
//! deletes only a file of that index: a run id from the network is looked up, never made
//! into a path.
//!
//! Beside a report, its run's live records: `<run_id>.records`, the run's batches as JSON
//! Lines, appended a second's worth at a time (the agent hands them over with the checkpoint;
//! the file stays open while the run lasts) and flushed to disk before the report is stored, so
//! that an aggregator that was not listening during the run gets the trajectory with the
//! report. They go with the report's acknowledgement. What the agent keeps of them is bounded
//! by the node ([`crate::node::MAX_SPOOLED_BYTES_PER_RUN`]); a file is read back up to
//! [`MAX_RECORDS_FILE_BYTES`].

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};

use fleet_proto::report::{RunReport, SampleBatch};

use fleet_core::runs::ActiveRun;

const ACTIVE: &str = "active.json";

/// The folder, inside the spool, of the reports waiting for their reference path.
const HELD: &str = "held";

/// The largest live records file read back, bytes (the node keeps 100 000 records a run, about
/// 10 MB).
pub const MAX_RECORDS_FILE_BYTES: u64 = 64 << 20;

/// Why the spool could not do its job.
#[derive(Debug, thiserror::Error)]
pub enum SpoolError {
    #[error("spool {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("spool {path}: cannot encode: {source}")]
    Encode {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("spool {dir}: run id {run_id:?} cannot name a spool file")]
    RunId { dir: PathBuf, run_id: String },
}

/// A report the spool holds, and its file.
#[derive(Debug, Clone)]
struct Entry {
    report: RunReport,
    file: PathBuf,
}

/// A spool directory and the index of its reports. Clones share the index.
#[derive(Debug, Clone)]
pub struct Spool {
    dir: PathBuf,
    index: Arc<Mutex<BTreeMap<String, Entry>>>,
    set_aside: Arc<Vec<(PathBuf, String)>>,
    /// The records file appended to last and its run id, kept open for the next batch of
    /// the run (a batch every quarter of a second) until the run's records are flushed.
    appending: Arc<Mutex<Option<(String, File)>>>,
}

/// Whether `run_id` can name a report file of the spool: one key chunk (no `/`, no
/// whitespace, none of `* $ ? # @`), no `\`, not starting with `.` (no `..`, no temporary
/// file), and not the checkpoint's name.
pub fn is_file_name(run_id: &str) -> bool {
    fleet_proto::keys::check_chunk("run id", run_id).is_ok()
        && !run_id.starts_with('.')
        && !run_id.contains(['\\', '\0'])
        && format!("{run_id}.json") != ACTIVE
}

impl Spool {
    /// Opens (creating it if needed) the spool at `dir` and reads the reports it holds. A
    /// file that does not read back as a report is moved aside (`<name>.corrupt`) and listed
    /// in [`set_aside`](Self::set_aside), never fatal.
    pub fn open(dir: impl Into<PathBuf>) -> Result<Spool, SpoolError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(|source| SpoolError::Io {
            path: dir.clone(),
            source,
        })?;
        let io = |source| SpoolError::Io {
            path: dir.clone(),
            source,
        };
        let mut index = BTreeMap::new();
        let mut set_aside = Vec::new();
        for entry in fs::read_dir(&dir).map_err(io)? {
            let entry = entry.map_err(io)?;
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if name == ACTIVE || name.starts_with('.') || !name.ends_with(".json") {
                continue;
            }
            if !entry.file_type().is_ok_and(|t| t.is_file()) {
                continue;
            }
            let parsed = fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<RunReport>(&b).map_err(|e| e.to_string()));
            match parsed {
                Ok(report) => {
                    index.insert(report.run_id.clone(), Entry { report, file: path });
                }
                Err(why) => {
                    let aside = path.with_extension("json.corrupt");
                    let _ = fs::rename(&path, &aside);
                    set_aside.push((path, why));
                }
            }
        }
        Ok(Spool {
            dir,
            index: Arc::new(Mutex::new(index)),
            set_aside: Arc::new(set_aside),
            appending: Arc::default(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The files [`open`](Self::open) found unreadable and moved aside, with the reason.
    pub fn set_aside(&self) -> &[(PathBuf, String)] {
        &self.set_aside
    }

    fn index(&self) -> MutexGuard<'_, BTreeMap<String, Entry>> {
        // The index holds no invariant a panic elsewhere could break half way.
        self.index.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn io(&self, path: &Path) -> impl FnOnce(std::io::Error) -> SpoolError {
        let path = path.to_owned();
        move |source| SpoolError::Io { path, source }
    }

    /// Writes `bytes` to `name` atomically and durably.
    fn write_atomic(&self, name: &str, bytes: &[u8]) -> Result<PathBuf, SpoolError> {
        self.write_atomic_in(&self.dir, name, bytes)
    }

    /// Writes `bytes` to `name` in `dir` atomically and durably.
    fn write_atomic_in(&self, dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf, SpoolError> {
        self.replace_in(dir, name, bytes, true)
    }

    /// Writes `bytes` to `name` in `dir` atomically: to a temporary name, then renamed over
    /// it; with `durable`, the file and the directory flushed to disk too.
    fn replace_in(
        &self,
        dir: &Path,
        name: &str,
        bytes: &[u8],
        durable: bool,
    ) -> Result<PathBuf, SpoolError> {
        let path = dir.join(name);
        let tmp = dir.join(format!(".{name}.tmp"));
        let mut f = File::create(&tmp).map_err(self.io(&tmp))?;
        f.write_all(bytes).map_err(self.io(&tmp))?;
        if durable {
            f.sync_all().map_err(self.io(&tmp))?;
        }
        drop(f);
        fs::rename(&tmp, &path).map_err(self.io(&path))?;
        if durable {
            // Make the rename itself durable.
            File::open(dir)
                .and_then(|d| d.sync_all())
                .map_err(self.io(dir))?;
        }
        Ok(path)
    }

    /// The file name of `report` (its run id must be one, see [`is_file_name`]) and its bytes,
    /// for a file in `dir`.
    fn encode(&self, dir: &Path, report: &RunReport) -> Result<(String, Vec<u8>), SpoolError> {
        let run_id = &report.run_id;
        if !is_file_name(run_id) {
            return Err(SpoolError::RunId {
                dir: self.dir.clone(),
                run_id: run_id.clone(),
            });
        }
        let name = format!("{run_id}.json");
        let bytes = serde_json::to_vec(report).map_err(|source| SpoolError::Encode {
            path: dir.join(&name),
            source,
        })?;
        Ok((name, bytes))
    }

    /// Keeps a report that waits for its reference path in `held/`, beside the spool (not
    /// in its index: nobody is offered it), until [`put`](Self::put) stores its final form
    /// or [`release`](Self::release) drops it.
    pub fn hold(&self, report: &RunReport) -> Result<(), SpoolError> {
        let dir = self.dir.join(HELD);
        let (name, bytes) = self.encode(&dir, report)?;
        fs::create_dir_all(&dir).map_err(self.io(&dir))?;
        self.write_atomic_in(&dir, &name, &bytes).map(|_| ())
    }

    /// Drops the held copy of `run_id`'s report, if there is one.
    pub fn release(&self, run_id: &str) -> Result<(), SpoolError> {
        if !is_file_name(run_id) {
            return Ok(());
        }
        let path = self.dir.join(HELD).join(format!("{run_id}.json"));
        match fs::remove_file(&path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(source) => Err(SpoolError::Io { path, source }),
        }
    }

    /// The reports a previous agent held (see [`hold`](Self::hold)); an unreadable one is
    /// moved aside (`<name>.corrupt`) and its error returned beside them.
    pub fn held(&self) -> (Vec<RunReport>, Vec<String>) {
        let dir = self.dir.join(HELD);
        let (mut reports, mut errors) = (Vec::new(), Vec::new());
        let Ok(entries) = fs::read_dir(&dir) else {
            return (reports, errors);
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || !name.ends_with(".json") {
                continue;
            }
            let parsed = fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<RunReport>(&b).map_err(|e| e.to_string()));
            match parsed {
                Ok(report) if is_file_name(&report.run_id) => reports.push(report),
                Ok(report) => errors.push(format!(
                    "{}: run id {:?} cannot name a spool file",
                    path.display(),
                    report.run_id
                )),
                Err(why) => {
                    let _ = fs::rename(&path, path.with_extension("json.corrupt"));
                    errors.push(format!("{}: unreadable held report: {why}", path.display()));
                }
            }
        }
        reports.sort_by(|a, b| {
            a.ended_at
                .total_cmp(&b.ended_at)
                .then(a.run_id.cmp(&b.run_id))
        });
        (reports, errors)
    }

    /// Stores a finished report durably; it stays until [`remove`](Self::remove). Its run id
    /// must be a file name (see [`is_file_name`]).
    pub fn put(&self, report: &RunReport) -> Result<(), SpoolError> {
        let run_id = &report.run_id;
        let (name, bytes) = self.encode(&self.dir, report)?;
        let file = self.write_atomic(&name, &bytes)?;
        // Its final form is stored: a copy held while it waited is only left over.
        if let Err(e) = self.release(run_id) {
            tracing::warn!("{e}");
        }
        self.index().insert(
            run_id.clone(),
            Entry {
                report: report.clone(),
                file,
            },
        );
        Ok(())
    }

    /// The live records file of `run_id`, if it can name one.
    fn records_path(&self, run_id: &str) -> Option<PathBuf> {
        is_file_name(run_id).then(|| self.dir.join(format!("{run_id}.records")))
    }

    /// The size of a run's live records file, bytes (0 without one).
    pub fn records_bytes(&self, run_id: &str) -> u64 {
        self.records_path(run_id)
            .and_then(|path| fs::metadata(path).ok())
            .map_or(0, |m| m.len())
    }

    /// Appends batches of live records of one run to its records file, in one write
    /// (flushed to disk by [`sync_records`](Self::sync_records), before the report is
    /// stored). Batches of another run than the first's are refused.
    pub fn append_records(&self, batches: &[SampleBatch]) -> Result<(), SpoolError> {
        let Some(batch) = batches.first() else {
            return Ok(());
        };
        let Some(path) = self.records_path(&batch.run_id) else {
            return Err(SpoolError::RunId {
                dir: self.dir.clone(),
                run_id: batch.run_id.clone(),
            });
        };
        if let Some(other) = batches.iter().find(|b| b.run_id != batch.run_id) {
            return Err(SpoolError::RunId {
                dir: self.dir.clone(),
                run_id: other.run_id.clone(),
            });
        }
        let mut line = Vec::new();
        for b in batches {
            serde_json::to_writer(&mut line, b).map_err(|source| SpoolError::Encode {
                path: path.clone(),
                source,
            })?;
            line.push(b'\n');
        }
        let mut appending = self.appending();
        if appending.as_ref().is_none_or(|(id, _)| *id != batch.run_id) {
            *appending = None;
            let f = fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(self.io(&path))?;
            *appending = Some((batch.run_id.clone(), f));
        }
        let Some((_, f)) = appending.as_mut() else {
            return Ok(());
        };
        let written = f.write_all(&line).map_err(self.io(&path));
        if written.is_err() {
            // Opened again for the next batch.
            *appending = None;
        }
        written
    }

    /// The records file kept open for appending, if any.
    fn appending(&self) -> MutexGuard<'_, Option<(String, File)>> {
        self.appending.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Lets go of `run_id`'s records file if it is the one kept open.
    fn stop_appending(&self, run_id: &str) {
        let mut appending = self.appending();
        if appending.as_ref().is_some_and(|(id, _)| id == run_id) {
            *appending = None;
        }
    }

    /// Flushes `run_id`'s live records to disk, if it has any (its run has ended: the file
    /// is no longer kept open).
    pub fn sync_records(&self, run_id: &str) -> Result<(), SpoolError> {
        self.stop_appending(run_id);
        let Some(path) = self.records_path(run_id) else {
            return Ok(());
        };
        match File::open(&path) {
            Ok(f) => f.sync_all().map_err(self.io(&path)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(source) => Err(SpoolError::Io { path, source }),
        }
    }

    /// The live records kept with `run_id`'s report, in the order they were published, and
    /// how many lines did not read back as a batch of that run (a line cut short by a crash):
    /// skipped. Nothing beyond [`MAX_RECORDS_FILE_BYTES`] is read.
    pub fn records(&self, run_id: &str) -> Result<(Vec<SampleBatch>, usize), SpoolError> {
        let Some(path) = self.records_path(run_id) else {
            return Ok((Vec::new(), 0));
        };
        let file = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), 0)),
            Err(source) => return Err(SpoolError::Io { path, source }),
        };
        let mut bytes = Vec::new();
        use std::io::Read;
        file.take(MAX_RECORDS_FILE_BYTES)
            .read_to_end(&mut bytes)
            .map_err(self.io(&path))?;
        let (mut batches, mut bad) = (Vec::new(), 0);
        for line in bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
            match serde_json::from_slice::<SampleBatch>(line) {
                Ok(b) if b.run_id == run_id => batches.push(b),
                _ => bad += 1,
            }
        }
        Ok((batches, bad))
    }

    /// Removes an acknowledged report: the file of the index's entry for `run_id`, if the
    /// index has one (nothing else is ever deleted), and its live records. Returns whether it
    /// was there.
    pub fn remove(&self, run_id: &str) -> Result<bool, SpoolError> {
        let Some(entry) = self.index().remove(run_id) else {
            return Ok(false);
        };
        self.stop_appending(&entry.report.run_id);
        if let Some(path) = self.records_path(&entry.report.run_id) {
            match fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => tracing::warn!("{}: {e}", path.display()),
            }
        }
        match fs::remove_file(&entry.file) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(true),
            Err(source) => {
                let path = entry.file.clone();
                // Still on disk: still spooled.
                self.index().insert(run_id.to_owned(), entry);
                Err(SpoolError::Io { path, source })
            }
        }
    }

    /// Whether the report of `run_id` is in the spool.
    pub fn contains(&self, run_id: &str) -> bool {
        self.index().contains_key(run_id)
    }

    /// How many reports the spool holds.
    pub fn len(&self) -> usize {
        self.index().len()
    }

    /// Whether the spool holds no report.
    pub fn is_empty(&self) -> bool {
        self.index().is_empty()
    }

    /// Every report in the spool, oldest run first, from the index (no disk access).
    pub fn reports(&self) -> Vec<RunReport> {
        let mut reports: Vec<RunReport> = self.index().values().map(|e| e.report.clone()).collect();
        reports.sort_by(|a, b| {
            a.started_at
                .total_cmp(&b.started_at)
                .then(a.run_id.cmp(&b.run_id))
        });
        reports
    }

    /// Checkpoints the run in progress, durably (flushed to disk) or only atomically (see
    /// the module doc: the first checkpoint of a run durably, its updates not).
    pub fn save_active(&self, run: &ActiveRun, durable: bool) -> Result<(), SpoolError> {
        let path = self.dir.join(ACTIVE);
        let bytes =
            serde_json::to_vec(run).map_err(|source| SpoolError::Encode { path, source })?;
        self.replace_in(&self.dir, ACTIVE, &bytes, durable)
            .map(|_| ())
    }

    /// Removes the checkpoint (the run ended and its report is stored).
    pub fn clear_active(&self) -> Result<(), SpoolError> {
        let path = self.dir.join(ACTIVE);
        match fs::remove_file(&path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(source) => Err(SpoolError::Io { path, source }),
        }
    }

    /// The checkpoint a previous agent left, if any: a run that a crash interrupted. An
    /// unreadable checkpoint is moved aside and reported as an error string.
    pub fn take_active(&self) -> Result<Option<ActiveRun>, String> {
        let path = self.dir.join(ACTIVE);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(format!("{}: {e}", path.display())),
        };
        match serde_json::from_slice::<ActiveRun>(&bytes) {
            Ok(run) => Ok(Some(run)),
            Err(e) => {
                let _ = fs::rename(&path, path.with_extension("json.corrupt"));
                Err(format!("{}: unreadable checkpoint: {e}", path.display()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::BTreeSet;

    /// Every file under `dir`, recursively.
    fn files(dir: &Path) -> BTreeSet<PathBuf> {
        let mut out = BTreeSet::new();
        let mut todo = vec![dir.to_owned()];
        while let Some(d) = todo.pop() {
            for e in fs::read_dir(&d).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    todo.push(p);
                } else {
                    out.insert(p);
                }
            }
        }
        out
    }

    /// A run in progress of `bot` with `dwa`, just started.
    fn active_run(run_id: &str) -> ActiveRun {
        let engine = fleet_core::metrics::MetricsEngine::new(0.5).unwrap();
        ActiveRun::new(run_id, "bot", "dwa", engine, 0.0)
    }

    /// A spool inside `root`, with two reports, a checkpoint, a stray file and a folder, and
    /// files beside the spool.
    fn world(root: &Path) -> Spool {
        fs::write(root.join("outside.json"), b"{}").unwrap();
        fs::write(root.join("secret"), b"x").unwrap();
        let spool = Spool::open(root.join("spool")).unwrap();
        for id in ["run-1", "run-2"] {
            spool
                .put(&RunReport::builder("bot", id, "dwa").build())
                .unwrap();
        }
        spool.save_active(&active_run("run-3"), true).unwrap();
        fs::write(spool.dir().join("notes.txt"), b"x").unwrap();
        fs::create_dir_all(spool.dir().join("sub")).unwrap();
        fs::write(spool.dir().join("sub/inner.json"), b"{}").unwrap();
        spool
    }

    /// Stands for the absolute path of the file beside the spool, without `.json`.
    const ABSOLUTE: &str = "<absolute>";

    /// Run ids an attacker would try, and any string.
    fn run_id() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<String>(),
            "[a-z./\\\\-]{0,12}",
            Just("active".to_owned()),
            Just("../outside".to_owned()),
            Just("../secret".to_owned()),
            Just("sub/inner".to_owned()),
            Just("notes".to_owned()),
            Just(".active.json".to_owned()),
            Just(ABSOLUTE.to_owned()),
            Just("run-1".to_owned()),
            Just("run-2".to_owned()),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn remove_deletes_only_a_listed_report(ids in proptest::collection::vec(run_id(), 1..6)) {
            let root = tempfile::tempdir().unwrap();
            let spool = world(root.path());
            let abs = root.path().join("outside").to_string_lossy().into_owned();
            for id in ids {
                let id = if id == ABSOLUTE { abs.clone() } else { id };
                let listed: BTreeSet<String> =
                    spool.reports().into_iter().map(|r| r.run_id).collect();
                let before = files(root.path());
                let removed = spool.remove(&id).unwrap();
                let after = files(root.path());
                let gone: Vec<_> = before.difference(&after).cloned().collect();
                prop_assert_eq!(removed, listed.contains(&id), "{:?}", id);
                if removed {
                    prop_assert_eq!(gone, vec![spool.dir().join(format!("{id}.json"))]);
                    prop_assert!(!spool.reports().iter().any(|r| r.run_id == id));
                } else {
                    prop_assert!(gone.is_empty(), "{:?} deleted {:?}", id, gone);
                }
                prop_assert!(after.contains(&spool.dir().join(ACTIVE)));
            }
        }
    }

    #[test]
    fn the_index_is_loaded_at_open_and_corrupt_files_are_set_aside() {
        let root = tempfile::tempdir().unwrap();
        let spool = world(root.path());
        fs::write(spool.dir().join("broken.json"), b"{not json").unwrap();
        let again = Spool::open(spool.dir()).unwrap();
        let ids: Vec<String> = again.reports().into_iter().map(|r| r.run_id).collect();
        assert_eq!(ids, ["run-1", "run-2"]);
        assert_eq!(again.set_aside().len(), 1);
        assert!(spool.dir().join("broken.json.corrupt").exists());
        assert!(again.contains("run-1") && !again.contains("active"));
    }

    /// Batches go to their own run's file in order, whichever run came before, and a run's
    /// file kept open for appending goes with the run's acknowledgement.
    #[test]
    fn live_records_are_appended_to_their_runs_file() {
        let root = tempfile::tempdir().unwrap();
        let spool = Spool::open(root.path().join("spool")).unwrap();
        let batch = |run_id: &str, seq: u64| SampleBatch {
            robot: "bot".into(),
            run_id: run_id.into(),
            map: None,
            seq,
            records: Vec::new(),
            dropped: 0,
            wall_offset: None,
        };
        let seqs = |run_id: &str| {
            let (batches, bad) = spool.records(run_id).unwrap();
            assert_eq!(bad, 0);
            batches.iter().map(|b| b.seq).collect::<Vec<_>>()
        };
        spool
            .append_records(&[batch("run-a", 0), batch("run-a", 1)])
            .unwrap();
        for (run_id, seq) in [("run-b", 0), ("run-a", 2)] {
            spool.append_records(&[batch(run_id, seq)]).unwrap();
        }
        // A run's batches only, and none of them written otherwise.
        let mixed = spool.append_records(&[batch("run-b", 1), batch("run-a", 9)]);
        assert!(matches!(mixed, Err(SpoolError::RunId { .. })), "{mixed:?}");
        assert_eq!(seqs("run-a"), [0, 1, 2]);
        assert_eq!(seqs("run-b"), [0]);
        // Flushed when the run's report is stored; a later batch is still kept.
        spool.sync_records("run-a").unwrap();
        spool.append_records(&[batch("run-a", 3)]).unwrap();
        assert_eq!(seqs("run-a"), [0, 1, 2, 3]);
        assert!(spool.records_bytes("run-a") > 0);
        // The acknowledgement removes the file, and a clone of the spool appends to it no
        // more: a batch after it starts a new file.
        spool
            .put(&RunReport::builder("bot", "run-a", "dwa").build())
            .unwrap();
        let clone = spool.clone();
        assert!(spool.remove("run-a").unwrap());
        assert_eq!(spool.records_bytes("run-a"), 0);
        clone.append_records(&[batch("run-a", 4)]).unwrap();
        assert_eq!(seqs("run-a"), [4]);
        let refused = spool.append_records(&[batch("../x", 0)]);
        assert!(
            matches!(refused, Err(SpoolError::RunId { .. })),
            "{refused:?}"
        );
    }

    #[test]
    fn a_checkpoint_update_replaces_the_checkpoint_whole() {
        let root = tempfile::tempdir().unwrap();
        let spool = Spool::open(root.path().join("spool")).unwrap();
        let mut run = active_run("run-7");
        spool.save_active(&run, true).unwrap();
        run.seq = 41;
        spool.save_active(&run, false).unwrap();
        // One file, the update's, and no temporary left beside it.
        assert_eq!(files(root.path()), [spool.dir().join(ACTIVE)].into());
        let back = spool.take_active().unwrap().unwrap();
        assert_eq!((back.run_id.as_str(), back.seq), ("run-7", 41));
    }

    #[test]
    fn a_run_id_that_is_no_file_name_is_not_stored() {
        let root = tempfile::tempdir().unwrap();
        let spool = Spool::open(root.path().join("spool")).unwrap();
        for id in ["../x", "active", "", ".hidden", "a/b", "a\\b"] {
            let report = RunReport::builder("bot", id, "dwa").build();
            assert!(
                matches!(spool.put(&report), Err(SpoolError::RunId { .. })),
                "{id:?}"
            );
        }
        assert_eq!(files(root.path()).len(), 0);
    }

    #[test]
    fn a_held_report_survives_a_restart_outside_the_index_until_stored() {
        let root = tempfile::tempdir().unwrap();
        let spool = Spool::open(root.path().join("spool")).unwrap();
        let waiting = RunReport::builder("bot", "run-w", "dwa").build();
        let other = RunReport::builder("bot", "run-o", "dwa").build();
        spool.hold(&waiting).unwrap();
        spool.hold(&other).unwrap();
        fs::write(spool.dir().join(HELD).join("bad.json"), b"{").unwrap();
        // Not offered to anyone: not in the index, before or after a restart.
        let again = Spool::open(spool.dir()).unwrap();
        assert!(again.is_empty());
        let (held, errors) = again.held();
        let ids: Vec<&str> = held.iter().map(|r| r.run_id.as_str()).collect();
        assert_eq!(ids, ["run-o", "run-w"]);
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(spool.dir().join(HELD).join("bad.json.corrupt").exists());
        // Its final form stored: the held copy goes; a release drops the other.
        again.put(&waiting).unwrap();
        again.release("run-o").unwrap();
        again.release("../escape").unwrap();
        assert!(again.held().0.is_empty());
        assert_eq!(again.len(), 1);
        // A run id that is no file name is not held either.
        let bad = RunReport::builder("bot", "../x", "dwa").build();
        assert!(matches!(again.hold(&bad), Err(SpoolError::RunId { .. })));
    }
}
