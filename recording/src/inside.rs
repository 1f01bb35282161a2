//! Paths that a recording's files name (`recording.g3`'s video and gaze files, `frames.csv`'s
//! and `gaze.csv`'s images) stay inside the recording folder: a recording is untrusted input,
//! and an absolute or `../` path would make replay read any file on the machine.

use std::path::{Path, PathBuf};

use gazegate_report::paths::join_inside;

use crate::error::{Error, Result};

/// The layout's own file `name` in `dir` (a default name, not one a file gives), refused as
/// [`Error::LinkOutside`] when a link leads it out of the folder: explicitly named files were
/// checked, default ones were followed anywhere.
pub(crate) fn own_file(dir: &Path, name: &str) -> Result<PathBuf> {
    join_inside(dir, name).map_err(|_| Error::LinkOutside {
        path: dir.join(name),
        folder: dir.to_path_buf(),
    })
}

/// [`join_inside`], a refusal reported as [`Error::OutsideFolder`] of `file` (at `line`).
pub(crate) fn named_inside(
    dir: &Path,
    name: &str,
    file: &Path,
    line: Option<usize>,
) -> Result<PathBuf> {
    join_inside(dir, name).map_err(|reason| Error::OutsideFolder {
        file: file.to_path_buf(),
        line,
        named: name.to_string(),
        folder: dir.to_path_buf(),
        reason,
    })
}
