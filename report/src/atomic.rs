//! A file appears whole or not at all: written under a temporary name in the destination's
//! folder, flushed, renamed into place, and the folder itself flushed so the rename survives a
//! power cut. Temporary files that a killed process left behind are removed by the next writer.

use std::collections::HashSet;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};

use crate::{Error, Result};

/// A file being written under a temporary name (`.NAME.PID.tmp`) next to its destination;
/// [`AtomicFile::commit`] flushes it to disk and renames it into place. Dropped without commit,
/// the temporary file is removed and the destination is untouched.
pub struct AtomicFile {
    file: Option<File>,
    tmp: PathBuf,
    dest: PathBuf,
}

impl AtomicFile {
    /// Start writing `dest` (parent folders are created).
    pub fn create(dest: impl AsRef<Path>) -> Result<Self> {
        let dest = dest.as_ref().to_path_buf();
        let io_err = |source| Error::Io {
            path: dest.clone(),
            source,
        };
        let parent = folder_of(&dest);
        std::fs::create_dir_all(&parent).map_err(io_err)?;
        remove_stale_temps_once(&parent);
        let name = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // The pid keeps two processes writing the same destination from sharing a temp file.
        let tmp = dest.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp).map_err(|source| Error::Io {
            path: tmp.clone(),
            source,
        })?;
        Ok(Self {
            file: Some(file),
            tmp,
            dest,
        })
    }

    /// Flush to disk, move into place, and flush the folder so the new name is on disk too.
    pub fn commit(mut self) -> Result<()> {
        let file = self.file.take().expect("file present until commit");
        file.sync_all().map_err(|source| Error::Io {
            path: self.tmp.clone(),
            source,
        })?;
        drop(file);
        std::fs::rename(&self.tmp, &self.dest).map_err(|source| Error::Io {
            path: self.dest.clone(),
            source,
        })?;
        let folder = folder_of(&self.dest);
        sync_folder(&folder).map_err(|source| Error::Io {
            path: folder,
            source,
        })
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file
            .as_mut()
            .expect("file present until commit")
            .write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file
            .as_mut()
            .expect("file present until commit")
            .flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Write `bytes` to `dest` atomically.
pub fn write_atomic(dest: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> Result<()> {
    let dest = dest.as_ref();
    let mut file = AtomicFile::create(dest)?;
    file.write_all(bytes.as_ref()).map_err(|source| Error::Io {
        path: dest.to_path_buf(),
        source,
    })?;
    file.commit()
}

fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Flush `folder`'s entries to disk, after a rename into it. A rename is an entry in the folder:
/// without this a power cut can bring back the old file (ext4, xfs). Folders cannot be opened
/// for flushing on Windows, where NTFS journals the rename itself.
pub fn sync_folder(folder: &Path) -> io::Result<()> {
    if cfg!(unix) {
        File::open(folder)?.sync_all()?;
    }
    Ok(())
}

/// Each folder is swept once per process: a folder of many labels is not listed per write.
fn remove_stale_temps_once(folder: &Path) {
    static SWEPT: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);
    let key = std::fs::canonicalize(folder).unwrap_or_else(|_| folder.to_path_buf());
    let first = SWEPT
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .get_or_insert_with(HashSet::new)
        .insert(key);
    if first {
        remove_stale_temps(folder);
    }
}

/// Remove the `.NAME.PID.tmp` files of processes that no longer run (a run killed mid-write),
/// and return how many went. Best effort: a file that cannot be removed is left.
pub fn remove_stale_temps(folder: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(temp_owner) else {
            continue;
        };
        if pid != std::process::id()
            && !process_alive(pid)
            && std::fs::remove_file(entry.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// The process id in a temporary file's name `.NAME.PID.tmp`.
fn temp_owner(file_name: &str) -> Option<u32> {
    let rest = file_name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (name, pid) = rest.rsplit_once('.')?;
    if name.is_empty() || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` runs. Where this cannot be told (no `/proc`), say yes: leaving a
/// stale file is harmless, removing a live writer's file is not.
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.join("self").exists() || proc.join(pid.to_string()).exists()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_uncommitted_atomic_file_leaves_the_old_content() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("a.txt");
        write_atomic(&dest, "old").unwrap();
        {
            let mut f = AtomicFile::create(&dest).unwrap();
            f.write_all(b"new, half written").unwrap();
            // dropped without commit, as when a job is interrupted
        }
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "old");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "temp file removed"
        );
        write_atomic(&dest, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "new");
    }

    /// A pid no process has: above every running one, below the kernel's limit.
    fn dead_pid() -> u32 {
        (4_000_000..4_194_304)
            .find(|p| !Path::new(&format!("/proc/{p}")).exists())
            .unwrap()
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn a_killed_writers_temp_file_is_removed_by_the_next_write_and_a_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let dead = dir
            .path()
            .join(format!(".last.safetensors.{}.tmp", dead_pid()));
        let live = dir.path().join(".last.safetensors.1.tmp"); // pid 1 always runs
        let unrelated = dir.path().join(".last.safetensors.x1.tmp");
        for f in [&dead, &live, &unrelated] {
            std::fs::write(f, "half a checkpoint").unwrap();
        }
        write_atomic(dir.path().join("best.safetensors"), "whole").unwrap();
        assert!(!dead.exists(), "the dead writer's temp file is swept");
        assert!(
            live.exists() && unrelated.exists(),
            "a live writer's file and a foreign name stay"
        );
        // Swept once per folder and process: a second stale file waits for the next run.
        let later = dir.path().join(format!(".x.{}.tmp", dead_pid()));
        std::fs::write(&later, "").unwrap();
        write_atomic(dir.path().join("best.safetensors"), "again").unwrap();
        assert!(later.exists());
        assert_eq!(remove_stale_temps(dir.path()), 1);
    }

    #[test]
    fn temp_names_parse_to_their_owner() {
        assert_eq!(temp_owner(".last.safetensors.4242.tmp"), Some(4242));
        assert_eq!(temp_owner(".a.1.tmp"), Some(1));
        for not in [
            "last.1.tmp",
            "..1.tmp",
            ".a..tmp",
            ".a.1a.tmp",
            ".a.1.tmpx",
            ".a.99999999999.tmp",
        ] {
            assert_eq!(temp_owner(not), None, "{not}");
        }
    }

    #[test]
    fn a_file_in_the_current_folder_commits() {
        // A bare file name has an empty parent: the folder flushed is ".".
        assert_eq!(folder_of(Path::new("a.txt")), PathBuf::from("."));
        assert_eq!(folder_of(Path::new("/x/a.txt")), PathBuf::from("/x"));
    }
}
