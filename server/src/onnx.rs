//! The copies of one model that `gazegate serve` runs: the inference crate's ONNX Runtime
//! [`Detector`] (letterbox, `session.run`, confidence filter, class-aware NMS, un-letterbox),
//! one session per scheduler instance, or calls to the remote server of `detector.remote`.
//! Their detections are the gate's (the same type).

use std::path::Path;

use gazegate_infer::{Detect, Detector};

use crate::config::DetectorSettings;
use crate::error::{Error, Result};

/// The model's copies `settings` asks for: [`onnx_instances`] of `path`, or, with
/// `settings.remote`, [`oip_instances`](crate::oip_instances) checked against `path`'s metadata.
/// Must be called inside a Tokio runtime (which carries the remote calls).
pub async fn detector_instances(
    path: &Path,
    settings: &DetectorSettings,
) -> Result<Vec<Box<dyn Detect>>> {
    let Some(remote) = &settings.remote else {
        return onnx_instances(path, settings);
    };
    let local = Detector::open(path, settings.session())
        .map_err(|e| Error::Detector(e.to_string()))?
        .meta();
    crate::oip_instances(remote, local, settings.instances).await
}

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
