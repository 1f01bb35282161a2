//! The detector seam: one trait for every way of running a YOLO detection model.
//!
//! [`Detect`] is implemented for ONNX Runtime by [`Detector`](crate::Detector) here and for the
//! Burn model by `gazegate_train::BurnDetector`; `gazegate eval`, `gazegate predict` and the
//! service's scheduler all take a `Box<dyn Detect>`. A model only has to produce the raw head;
//! letterboxing and post-processing are shared (the [`Detect::detect`] default), so every
//! runtime gives the same boxes for the same head.

use std::collections::BTreeMap;

use image::RgbImage;

use crate::error::Error;
use crate::postprocess::{Detection, HeadShape, PostprocessConfig, Postprocessor};
use crate::{Letterbox, preprocess};

/// What a model says about itself (the service's `GET /v1/models`).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMeta {
    /// Name (file stem of the model).
    pub name: String,
    /// Input size: the long side (the side of a square input).
    pub imgsz: u32,
    /// Input `(width, height)`: what frames are letterboxed to.
    pub input_size: (u32, u32),
    /// Class names by id (`class<i>` where the model file carries none).
    pub names: Vec<String>,
    /// Whether `names` came from the model file (false: `class<i>` placeholders).
    pub named: bool,
    /// Largest stride.
    pub stride: u32,
    /// All metadata properties.
    pub metadata: BTreeMap<String, String>,
}

impl ModelMeta {
    /// The metadata of a square model of `imgsz` with `classes` classes and no names of its own.
    pub fn square(name: impl Into<String>, imgsz: u32, classes: usize) -> Self {
        Self {
            name: name.into(),
            imgsz,
            input_size: (imgsz, imgsz),
            names: (0..classes).map(|c| format!("class{c}")).collect(),
            named: false,
            stride: 32,
            metadata: BTreeMap::new(),
        }
    }

    /// The metadata of a square model of `imgsz` whose file names its classes.
    pub fn square_named<S: Into<String>>(
        name: impl Into<String>,
        imgsz: u32,
        names: impl IntoIterator<Item = S>,
    ) -> Self {
        Self {
            names: names.into_iter().map(Into::into).collect(),
            named: true,
            ..Self::square(name, imgsz, 0)
        }
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.names.len()
    }
}

/// Whether a detector that runs elsewhere (a remote inference server) can take frames now.
pub trait Readiness: Send + Sync {
    /// `Ok` when it can, else why not.
    fn check(&self) -> Result<(), String>;
}

/// A batch object detector.
pub trait Detect: Send + 'static {
    /// The model's description.
    fn meta(&self) -> ModelMeta;

    /// The readiness of the server a remote detector calls; `None` for a model in this process,
    /// ready once loaded. Copies of one remote model share one.
    fn readiness(&self) -> Option<std::sync::Arc<dyn Readiness>> {
        None
    }

    /// One line saying what runs, for reports.
    fn describe(&self) -> String {
        let m = self.meta();
        format!(
            "{} ({} classes, input {}x{})",
            m.name,
            m.classes(),
            m.input_size.0,
            m.input_size.1
        )
    }

    /// The raw head `[n, 4 + nc, A]` (flattened, with its shape) of `n` images already
    /// letterboxed to [`ModelMeta::input_size`]: NCHW RGB in [0, 1].
    fn head(&mut self, input: &[f32], n: usize) -> Result<(Vec<f32>, HeadShape), Error>;

    /// Detections of images prepared as for [`Detect::head`], in each original image's pixels.
    fn detect_prepared(
        &mut self,
        input: &[f32],
        letterboxes: &[Letterbox],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        let n = letterboxes.len();
        let (head, shape) = self.head(input, n)?;
        Postprocessor::new(*post)?.run_batch(&head, n, shape, Some(letterboxes))
    }

    /// Detections of decoded images, in each image's own pixels, after `post`'s confidence
    /// filter, NMS and `max_det`.
    fn detect(
        &mut self,
        images: &[RgbImage],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        let (input, letterboxes) = preprocess::prepare_batch(images, self.meta().input_size);
        self.detect_prepared(&input, &letterboxes, post)
    }
}
