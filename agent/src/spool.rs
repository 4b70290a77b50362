//! The agent's spool: finished run reports on disk until an aggregator acknowledges them, and
//! a checkpoint of the run in progress so that a crash loses no run.
//!
//! Each report is one file `<run_id>.json`, written to a temporary name, flushed to disk
//! (`fsync`), renamed into place, and the directory flushed too: a report is either wholly
//! there or not at all. The checkpoint `active.json` is written the same way.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use fleet_proto::report::RunReport;

use fleet_core::runs::ActiveRun;

const ACTIVE: &str = "active.json";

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
}

/// A spool directory.
#[derive(Debug, Clone)]
pub struct Spool {
    dir: PathBuf,
}

/// What [`Spool::reports`] found.
#[derive(Debug, Default)]
pub struct SpoolContents {
    pub reports: Vec<RunReport>,
    /// Files that could not be read back (moved aside as `*.corrupt`), with the reason.
    pub corrupt: Vec<(PathBuf, String)>,
}

impl Spool {
    /// Opens (creating it if needed) the spool at `dir`.
    pub fn open(dir: impl Into<PathBuf>) -> Result<Spool, SpoolError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(|source| SpoolError::Io {
            path: dir.clone(),
            source,
        })?;
        Ok(Spool { dir })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn io(&self, path: &Path) -> impl FnOnce(std::io::Error) -> SpoolError {
        let path = path.to_owned();
        move |source| SpoolError::Io { path, source }
    }

    /// Writes `bytes` to `name` atomically and durably.
    fn write_atomic(&self, name: &str, bytes: &[u8]) -> Result<(), SpoolError> {
        let path = self.dir.join(name);
        let tmp = self.dir.join(format!(".{name}.tmp"));
        let mut f = File::create(&tmp).map_err(self.io(&tmp))?;
        f.write_all(bytes).map_err(self.io(&tmp))?;
        f.sync_all().map_err(self.io(&tmp))?;
        drop(f);
        fs::rename(&tmp, &path).map_err(self.io(&path))?;
        // Make the rename itself durable.
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(self.io(&self.dir))?;
        Ok(())
    }

    fn report_path(&self, run_id: &str) -> PathBuf {
        self.dir.join(format!("{run_id}.json"))
    }

    /// Stores a finished report; it stays until [`remove`](Self::remove).
    pub fn put(&self, report: &RunReport) -> Result<(), SpoolError> {
        let path = self.report_path(&report.run_id);
        let bytes = serde_json::to_vec(report).map_err(|source| SpoolError::Encode {
            path: path.clone(),
            source,
        })?;
        self.write_atomic(&format!("{}.json", report.run_id), &bytes)
    }

    /// Removes an acknowledged report. Returns whether it was there.
    pub fn remove(&self, run_id: &str) -> Result<bool, SpoolError> {
        let path = self.report_path(run_id);
        match fs::remove_file(&path) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
            Err(source) => Err(SpoolError::Io { path, source }),
        }
    }

    /// Whether the report of `run_id` is in the spool.
    pub fn contains(&self, run_id: &str) -> bool {
        self.report_path(run_id).is_file()
    }

    /// Every report in the spool, oldest run first. A file that does not read back as a
    /// report is moved aside (`<name>.corrupt`) and listed, never fatal.
    pub fn reports(&self) -> Result<SpoolContents, SpoolError> {
        let mut out = SpoolContents::default();
        let entries = fs::read_dir(&self.dir).map_err(self.io(&self.dir))?;
        for entry in entries {
            let entry = entry.map_err(self.io(&self.dir))?;
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if name == ACTIVE || name.starts_with('.') || !name.ends_with(".json") {
                continue;
            }
            let parsed = fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<RunReport>(&b).map_err(|e| e.to_string()));
            match parsed {
                Ok(r) => out.reports.push(r),
                Err(why) => {
                    let aside = path.with_extension("json.corrupt");
                    let _ = fs::rename(&path, &aside);
                    out.corrupt.push((path, why));
                }
            }
        }
        out.reports.sort_by(|a, b| {
            a.started_at
                .total_cmp(&b.started_at)
                .then(a.run_id.cmp(&b.run_id))
        });
        Ok(out)
    }

    /// Checkpoints the run in progress.
    pub fn save_active(&self, run: &ActiveRun) -> Result<(), SpoolError> {
        let path = self.dir.join(ACTIVE);
        let bytes =
            serde_json::to_vec(run).map_err(|source| SpoolError::Encode { path, source })?;
        self.write_atomic(ACTIVE, &bytes)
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
