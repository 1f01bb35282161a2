//! [`Detect`] for ONNX Runtime: the inference crate's [`Detector`] (letterbox, `session.run`,
//! confidence filter, class-aware NMS, un-letterbox) with the service's post-processing
//! settings. Its detections are the gate's (the same type), so they pass through unconverted.

use std::path::Path;

use gazegate_infer::{Detector, PostprocessConfig, SessionConfig};
use image::RgbImage;

use crate::config::DetectorSettings;
use crate::detect::{Detect, ModelMeta};
use crate::error::{Error, Result};
use crate::gate::Detection;

/// An ONNX detection model served through ONNX Runtime.
#[derive(Debug)]
pub struct OrtDetector {
    detector: Detector,
    post: PostprocessConfig,
    meta: ModelMeta,
}

impl OrtDetector {
    /// Open `path` (our `gazegate export` or an Ultralytics detection export).
    pub fn open(path: &Path, session: SessionConfig, post: PostprocessConfig) -> Result<Self> {
        let bytes = read(path)?;
        Self::from_bytes(&bytes, path, session, post)
    }

    /// A model from its `bytes` (`path` names it).
    fn from_bytes(
        bytes: &[u8],
        path: &Path,
        session: SessionConfig,
        post: PostprocessConfig,
    ) -> Result<Self> {
        let detector = Detector::from_bytes(bytes, path, session)
            .map_err(|e| Error::Detector(e.to_string()))?;
        let info = detector.info();
        let meta = ModelMeta {
            name: path
                .file_stem()
                .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned()),
            imgsz: detector.imgsz(),
            input_size: detector.input_size(),
            names: (0..info.classes).map(|c| info.class_name(c)).collect(),
            stride: info.metadata.stride.unwrap_or(32) as u32,
            metadata: info.metadata.raw.clone(),
        };
        Ok(Self {
            detector,
            post,
            meta,
        })
    }

    /// `settings.instances` copies of `path`, each its own session with
    /// `settings.intra_threads` threads: what [`Server::start`](crate::Server::start) serves.
    pub fn instances(path: &Path, settings: &DetectorSettings) -> Result<Vec<Box<dyn Detect>>> {
        // One read of the file for all the sessions.
        let bytes = read(path)?;
        (0..settings.instances.max(1))
            .map(|_| {
                Self::from_bytes(&bytes, path, settings.session(), settings.postprocess())
                    .map(|d| Box::new(d) as Box<dyn Detect>)
            })
            .collect()
    }
}

/// The model file's bytes; a failure reads as [`Detector::open`]'s would.
fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| {
        Error::Detector(
            gazegate_infer::Error::Io {
                path: path.to_path_buf(),
                source,
            }
            .to_string(),
        )
    })
}

impl Detect for OrtDetector {
    fn meta(&self) -> ModelMeta {
        self.meta.clone()
    }

    fn detect(&mut self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>> {
        self.detector
            .detect(images, &self.post)
            .map_err(|e| Error::Detector(e.to_string()))
    }
}
