//! One aggregator per archive folder: an advisory lock on a file in the folder
//! ([`fleet_proto::archive::LOCK_FILE`]), held for as long as the [`FolderLock`] lives (the
//! operating system releases it when the process ends, however it ends). The file names its
//! holder (`pid <n> on <host>`), so that a second aggregator's error says who has the folder.
//! Startup recovery runs only under the lock: it never touches another aggregator's live file.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use fs4::FileExt;

use super::ArchiveError;

/// The archive folder's lock, held until dropped.
#[derive(Debug)]
pub struct FolderLock {
    dir: PathBuf,
    _file: File,
}

impl FolderLock {
    /// The folder locked.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Locks the archive folder `dir` (created if missing) for this process, or says which
/// process holds it ([`ArchiveError::Locked`]).
pub fn lock_folder(dir: &Path) -> Result<FolderLock, ArchiveError> {
    std::fs::create_dir_all(dir).map_err(ArchiveError::io(dir))?;
    let path = dir.join(fleet_proto::archive::LOCK_FILE);
    let io = ArchiveError::io(&path);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(&io)?;
    match FileExt::try_lock(&file) {
        Ok(()) => {}
        Err(fs4::TryLockError::WouldBlock) => {
            let mut text = String::new();
            let _ = file.read_to_string(&mut text);
            let holder = Some(text.trim().to_owned()).filter(|t| !t.is_empty());
            return Err(ArchiveError::Locked {
                dir: dir.to_owned(),
                holder,
            });
        }
        Err(fs4::TryLockError::Error(e)) => return Err(io(e)),
    }
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| format!(" on {}", h.trim()))
        .unwrap_or_default();
    file.set_len(0)
        .and_then(|()| file.rewind())
        .and_then(|()| writeln!(file, "pid {}{host}", std::process::id()))
        .and_then(|()| file.sync_data())
        .map_err(&io)?;
    Ok(FolderLock {
        dir: dir.to_owned(),
        _file: file,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_locked_folder_names_its_holder_until_the_lock_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let lock = lock_folder(dir.path()).unwrap();
        assert_eq!(lock.dir(), dir.path());
        let err = lock_folder(dir.path()).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(&dir.path().display().to_string())
                && text.contains(&format!("pid {}", std::process::id())),
            "{text}"
        );
        drop(lock);
        lock_folder(dir.path()).unwrap();
    }
}
