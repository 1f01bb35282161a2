//! A recorded session streamed through the gate service (`gazegate replay`, and the demo's live
//! stage): Tobii Pro Glasses 3, Pupil Labs, or gazegate's own `dataset record` / `dataset synth`
//! folders (read by `gazegate_recording`), sent over gRPC `StreamFrames` at the recording's own
//! frame and gaze rates, with one decision per frame back.
//!
//! - [`stream`]: the sender (frames and gaze batches on the recording's clock) and the
//!   [`Timeline`] of decisions it collects.
//! - [`timeline`]: that timeline as CSV and as a figure.
//! - [`annotate`]: annotated copies of the frames (JPEGs, or an MP4 with `video`).
//!
//! The recording folder is only read: [`check_outside`] refuses an output inside it.
#![deny(missing_docs)]

pub mod annotate;
mod error;
pub mod stream;
pub mod timeline;

use std::path::Path;

pub use error::{Error, Result};
pub use stream::{StreamOptions, Timeline, TimelineRow, stream, stream_async};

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
