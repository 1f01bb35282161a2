//! A video written under a hidden temporary name beside its destination and renamed into place
//! only when whole, as `gazegate_report::AtomicFile` does for smaller files (an encoder writes
//! through its own file handle, so it cannot use that type).

use std::path::{Path, PathBuf};

use crate::error::Result;

/// The temporary name `dest` is written under (its folder created).
pub(crate) fn partial_path(dest: &Path) -> Result<PathBuf> {
    if let Some(parent) = dest.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(crate::error::io(parent))?;
    }
    let name = dest
        .file_name()
        .map_or_else(|| "video".into(), |n| n.to_string_lossy().into_owned());
    Ok(dest.with_file_name(format!(".{name}.partial-{}.mp4", std::process::id())))
}

/// Move the finished `tmp` to `dest`: whole on disk before the rename, and the rename on disk
/// after it.
pub(crate) fn commit(tmp: &Path, dest: &Path) -> Result<()> {
    std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .map_err(crate::error::io(tmp))?;
    std::fs::rename(tmp, dest).map_err(crate::error::io(dest))?;
    let folder = dest
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    gazegate_report::sync_folder(folder).map_err(crate::error::io(folder))
}
