//! Outputs never go into a recording folder: a recording is the user's source data.

use std::path::Path;

use crate::error::{Error, Result};

/// Refuse an output path `out` (the flag `what` named it) inside the recording folder
/// `recording`: the recording is the user's source data.
pub fn check_outside(recording: &Path, out: &Path, what: &str) -> Result<()> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    let rec = recording.canonicalize().map_err(io(recording))?;
    let absolute = std::path::absolute(out).map_err(io(out))?;
    // The nearest existing ancestor, resolved, then the rest of the path as given.
    let mut existing = absolute.as_path();
    let mut rest = Vec::new();
    while !existing.exists() {
        match (existing.parent(), existing.file_name()) {
            (Some(p), Some(name)) => {
                rest.push(name.to_owned());
                existing = p;
            }
            _ => break,
        }
    }
    let mut resolved = existing
        .canonicalize()
        .unwrap_or_else(|_| existing.to_path_buf());
    resolved.extend(rest.iter().rev());
    if resolved.starts_with(&rec) {
        return Err(Error::InsideRecording {
            what: what.to_string(),
            out: out.to_path_buf(),
            recording: recording.to_path_buf(),
        });
    }
    Ok(())
}
