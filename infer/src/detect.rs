//! The detector seam: what the scheduler needs from a model.
//!
//! [`Detect`] is implemented for ONNX Runtime by the inference crate's session; the scheduler
//! owns one detector on its worker thread and calls it with batches of decoded frames. Unit
//! tests of the scheduler and the HTTP/gRPC layers use a test double.

use std::collections::BTreeMap;

use image::RgbImage;

use crate::error::Result;
use crate::gate::Detection;

/// What a served model says about itself (`GET /v1/models`).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMeta {
    /// Name (file stem of the model).
    pub name: String,
    /// Input size: the long side (the side of a square input).
    pub imgsz: u32,
    /// Input `(width, height)`: what frames are letterboxed to.
    pub input_size: (u32, u32),
    /// Class names by id.
    pub names: Vec<String>,
    /// Largest stride.
    pub stride: u32,
    /// All metadata properties.
    pub metadata: BTreeMap<String, String>,
}

/// A batch object detector.
pub trait Detect: Send + 'static {
    /// The model's description.
    fn meta(&self) -> ModelMeta;

    /// Detections for each image, in pixels of that image, after NMS.
    fn detect(&mut self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>>;
}
