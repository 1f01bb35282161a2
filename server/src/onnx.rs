//! The ONNX Runtime copies of one model that `gazegate serve` runs: the inference crate's
//! [`Detector`] (letterbox, `session.run`, confidence filter, class-aware NMS, un-letterbox),
//! one session per scheduler instance. Its detections are the gate's (the same type).

use std::path::Path;

use gazegate_infer::{Detect, Detector};

use crate::config::DetectorSettings;
use crate::error::{Error, Result};

/// `settings.instances` copies of `path`, each its own session with `settings.intra_threads`
/// threads: what [`Server::start`](crate::Server::start) serves.
pub fn onnx_instances(path: &Path, settings: &DetectorSettings) -> Result<Vec<Box<dyn Detect>>> {
    // One read of the file for all the sessions.
    let bytes = std::fs::read(path).map_err(|source| {
        let e = gazegate_infer::Error::Io {
            path: path.to_path_buf(),
            source,
        };
        Error::Detector(e.to_string())
    })?;
    (0..settings.instances.max(1))
        .map(|_| {
            Detector::from_bytes(&bytes, path, settings.session())
                .map(|d| Box::new(d) as Box<dyn Detect>)
                .map_err(|e| Error::Detector(e.to_string()))
        })
        .collect()
}
