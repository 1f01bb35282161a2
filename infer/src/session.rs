//! ONNX Runtime sessions for YOLO detection models: ours (`gazegate export`) and Ultralytics'
//! (YOLOv8/9/11 `output0` `[N, 4 + nc, A]`).
//!
//! A [`Detector`] opens a model file, reads its metadata (Ultralytics' `names`, `stride`,
//! `imgsz`, `task`, `batch`), checks that the output is a detection head, and runs
//! decode → letterbox → infer → post-process for a batch of images. It is `Send + Sync`: the
//! session sits behind a `Mutex` (ORT's `run` takes `&mut`), so one detector serves a tokio
//! service from `spawn_blocking` tasks.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use image::RgbImage;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorRef, ValueType};

use crate::detect::{Detect, ModelMeta};
use crate::metadata::{ModelMetadata, parse_metadata};
use crate::postprocess::{Detection, HeadShape, PostprocessConfig, Postprocessor};
use crate::preprocess;
use crate::{Error, runtime};

/// Graph optimisation level (ONNX Runtime's `GraphOptimizationLevel`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Optimization {
    /// None.
    Disable,
    /// Constant folding and redundant-node removal.
    Basic,
    /// Plus node fusions (Conv + activation, …).
    Extended,
    /// Everything, including layout optimisations (the default).
    #[default]
    All,
}

/// Where the graph runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Provider {
    /// ONNX Runtime's CPU provider (the pip `onnxruntime` wheel has only this one).
    #[default]
    Cpu,
    /// NVIDIA CUDA (feature `cuda`; needs an ONNX Runtime built with it, e.g. `onnxruntime-gpu`).
    #[cfg(feature = "cuda")]
    Cuda,
    /// NVIDIA TensorRT (feature `tensorrt`), with CUDA as the fallback for unsupported nodes.
    #[cfg(feature = "tensorrt")]
    TensorRt,
}

/// Session settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionConfig {
    /// Threads inside one operator (`intra_op_num_threads`).
    pub intra_threads: usize,
    /// Whether idle ORT threads spin waiting for work. Off by default: spinning burns cores
    /// that a shared 2-core machine needs for decoding and for the other processes.
    pub spinning: bool,
    /// Graph optimisation level.
    pub optimization: Optimization,
    /// Execution provider.
    pub provider: Provider,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            intra_threads: 2,
            spinning: false,
            optimization: Optimization::All,
            provider: Provider::Cpu,
        }
    }
}

/// The batch dimension of the model's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum InputBatch {
    /// Exported for exactly this many images per run.
    Fixed(usize),
    /// Any number per run.
    Dynamic,
}

/// What a detection model takes and gives, from its graph and metadata.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelInfo {
    /// The model file.
    pub path: PathBuf,
    /// Input tensor name (`images`).
    pub input: String,
    /// Output tensor name (`output0`).
    pub output: String,
    /// Input batch dimension.
    pub batch: InputBatch,
    /// Input `[height, width]` (from the graph, else the metadata's `imgsz`).
    pub imgsz: [usize; 2],
    /// Number of classes (output rows − 4).
    pub classes: usize,
    /// Anchors per image for `imgsz`, when the graph states it.
    pub anchors: Option<usize>,
    /// Metadata read from `metadata_props` (names, stride, task, …).
    pub metadata: ModelMetadata,
}

impl ModelInfo {
    /// The name of a class (`class<i>` when the model has no names).
    pub fn class_name(&self, class: usize) -> String {
        self.metadata
            .names
            .get(class)
            .cloned()
            .unwrap_or_else(|| format!("class{class}"))
    }
}

/// Time spent in each stage of [`Detector::detect_timed`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Letterbox and NCHW conversion.
    pub letterbox: Duration,
    /// `session.run`.
    pub infer: Duration,
    /// Confidence filter, NMS, un-letterbox.
    pub postprocess: Duration,
}

/// A detection model in ONNX Runtime.
pub struct Detector {
    session: Mutex<Session>,
    info: ModelInfo,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

fn ort_err(path: &Path) -> impl Fn(String) -> Error + '_ {
    move |reason| Error::Model {
        path: path.to_path_buf(),
        reason,
    }
}

impl Detector {
    /// Open a model file.
    ///
    /// # Errors
    /// [`Error::OnnxRuntimeMissing`] when the library is not provisioned, [`Error::Model`] for a
    /// missing or unreadable file or one whose input is not `[N, 3, H, W]` float, and
    /// [`Error::NotADetectionModel`] when its output is not `[N, 4 + nc, A]`.
    pub fn open(path: impl AsRef<Path>, config: SessionConfig) -> Result<Self, Error> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path, config)
    }

    /// Open a model from its bytes (`path` names it in errors and in [`ModelInfo`]).
    pub fn from_bytes(bytes: &[u8], path: &Path, config: SessionConfig) -> Result<Self, Error> {
        let session = build(bytes, path, config)?;
        let info = inspect(&session, path)?;
        Ok(Self {
            session: Mutex::new(session),
            info,
        })
    }

    /// What the model takes and gives.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The input's long side (its `imgsz` when square).
    pub fn imgsz(&self) -> u32 {
        self.info.imgsz[0].max(self.info.imgsz[1]) as u32
    }

    /// The input's `(width, height)`, what images are letterboxed to. A rectangular input
    /// (`export --imgsz H,W`, Ultralytics' `imgsz=(h, w)`) fitted to the camera's aspect ratio
    /// runs fewer pixels than the square one: 320x256 is 0.8 of 320x320, for the same 320x240
    /// of a 4:3 frame.
    pub fn input_size(&self) -> (u32, u32) {
        let [h, w] = self.info.imgsz;
        (w as u32, h as u32)
    }

    /// Run the graph on `n` images already in NCHW `[n, 3, H, W]`; returns the raw head
    /// `[n, 4 + nc, A]` flattened, with its dimensions. Splits or pads to the model's fixed
    /// batch when it has one.
    pub fn run_raw(&self, input: &[f32], n: usize) -> Result<(Vec<f32>, [usize; 3]), Error> {
        let [h, w] = self.info.imgsz;
        let per_image = 3 * h * w;
        if input.len() != n * per_image {
            return Err(Error::InputSize {
                expected: n * per_image,
                got: input.len(),
            });
        }
        let chunk = match self.info.batch {
            InputBatch::Fixed(b) => b,
            InputBatch::Dynamic => n.max(1),
        };
        let mut out = Vec::new();
        let mut dims = [0usize; 3];
        let mut session = self.session.lock().unwrap_or_else(|p| p.into_inner());
        for start in (0..n).step_by(chunk) {
            let take = chunk.min(n - start);
            let slice = &input[start * per_image..(start + take) * per_image];
            let padded;
            let data: &[f32] = if take < chunk {
                // a fixed-batch model: fill the batch with zeros, drop their outputs
                let mut v = slice.to_vec();
                v.resize(chunk * per_image, 0.0);
                padded = v;
                &padded
            } else {
                slice
            };
            let shape = [chunk as i64, 3, h as i64, w as i64];
            let tensor =
                TensorRef::from_array_view((shape, data)).map_err(|e| Error::Inference {
                    path: self.info.path.clone(),
                    reason: e.to_string(),
                })?;
            let outputs = session
                .run(ort::inputs![self.info.input.as_str() => tensor])
                .map_err(|e| Error::Inference {
                    path: self.info.path.clone(),
                    reason: e.to_string(),
                })?;
            let (shape, values) = outputs[self.info.output.as_str()]
                .try_extract_tensor::<f32>()
                .map_err(|e| Error::Inference {
                    path: self.info.path.clone(),
                    reason: e.to_string(),
                })?;
            let d: Vec<usize> = shape.iter().map(|&v| v.max(0) as usize).collect();
            let (_, head) = HeadShape::from_dims(&d).map_err(|_| Error::NotADetectionModel {
                path: self.info.path.clone(),
                reason: format!("output {:?} at run time", d),
            })?;
            out.extend_from_slice(&values[..take * head.len()]);
            dims = [0, 4 + head.classes, head.anchors];
        }
        dims[0] = n;
        Ok((out, dims))
    }

    /// Detect objects in decoded images; boxes in each image's own pixels.
    pub fn detect(
        &self,
        images: &[RgbImage],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        Ok(self.detect_timed(images, post)?.0)
    }

    /// [`Detector::detect`] with the time of each stage.
    pub fn detect_timed(
        &self,
        images: &[RgbImage],
        post: &PostprocessConfig,
    ) -> Result<(Vec<Vec<Detection>>, StageTimes), Error> {
        let t = Instant::now();
        let (input, letterboxes) = self.prepare(images);
        let letterbox = t.elapsed();
        let (detections, infer, postprocess) = self.run_prepared(&input, &letterboxes, post)?;
        Ok((
            detections,
            StageTimes {
                letterbox,
                infer,
                postprocess,
            },
        ))
    }

    /// Detect objects in images already prepared: `input` is [`Detector::prepare`]'s (or
    /// [`preprocess::prepare_batch`]'s at [`Detector::input_size`]) NCHW values of
    /// `letterboxes.len()` images.
    pub fn detect_prepared(
        &self,
        input: &[f32],
        letterboxes: &[gazegate_dataset::Letterbox],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        Ok(self.run_prepared(input, letterboxes, post)?.0)
    }

    /// [`Detector::detect_prepared`] with the time of its stages (`letterbox` is zero).
    pub fn detect_prepared_timed(
        &self,
        input: &[f32],
        letterboxes: &[gazegate_dataset::Letterbox],
        post: &PostprocessConfig,
    ) -> Result<(Vec<Vec<Detection>>, StageTimes), Error> {
        let (detections, infer, postprocess) = self.run_prepared(input, letterboxes, post)?;
        Ok((
            detections,
            StageTimes {
                letterbox: Duration::ZERO,
                infer,
                postprocess,
            },
        ))
    }

    fn run_prepared(
        &self,
        input: &[f32],
        letterboxes: &[gazegate_dataset::Letterbox],
        post: &PostprocessConfig,
    ) -> Result<(Vec<Vec<Detection>>, Duration, Duration), Error> {
        let n = letterboxes.len();
        let t = Instant::now();
        let (head, dims) = self.run_raw(input, n)?;
        let infer = t.elapsed();
        let t = Instant::now();
        let mut post = Postprocessor::new(*post)?;
        let shape = HeadShape {
            classes: dims[1] - 4,
            anchors: dims[2],
        };
        let detections = post.run_batch(&head, n, shape, Some(letterboxes))?;
        Ok((detections, infer, t.elapsed()))
    }

    /// The NCHW input and letterboxes of decoded images, letterboxed to [`Detector::input_size`].
    pub fn prepare(&self, images: &[RgbImage]) -> (Vec<f32>, Vec<gazegate_dataset::Letterbox>) {
        preprocess::prepare_batch(images, self.input_size())
    }

    /// What the model says about itself, as the [`Detect`] trait reports it.
    pub fn meta(&self) -> ModelMeta {
        let info = &self.info;
        ModelMeta {
            name: info
                .path
                .file_stem()
                .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned()),
            imgsz: self.imgsz(),
            input_size: self.input_size(),
            names: (0..info.classes).map(|c| info.class_name(c)).collect(),
            named: !info.metadata.names.is_empty(),
            stride: info.metadata.stride.unwrap_or(32) as u32,
            metadata: info.metadata.raw.clone(),
        }
    }
}

impl Detect for Detector {
    fn meta(&self) -> ModelMeta {
        Detector::meta(self)
    }

    fn describe(&self) -> String {
        let info = &self.info;
        format!(
            "ONNX {} ({} classes, input {}x{})",
            info.path.display(),
            info.classes,
            info.imgsz[1],
            info.imgsz[0]
        )
    }

    fn head(&mut self, input: &[f32], n: usize) -> Result<(Vec<f32>, HeadShape), Error> {
        let (values, dims) = self.run_raw(input, n)?;
        Ok((values, HeadShape::from_dims(&dims)?.1))
    }

    fn detect_prepared(
        &mut self,
        input: &[f32],
        letterboxes: &[gazegate_dataset::Letterbox],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        Detector::detect_prepared(self, input, letterboxes, post)
    }

    fn detect(
        &mut self,
        images: &[RgbImage],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        Detector::detect(self, images, post)
    }
}

/// An ONNX Runtime session over model `bytes` with `config` (`path` names it in errors).
pub(crate) fn build(bytes: &[u8], path: &Path, config: SessionConfig) -> Result<Session, Error> {
    let env = runtime::environment()?;
    let err = ort_err(path);
    let level = match config.optimization {
        Optimization::Disable => GraphOptimizationLevel::Disable,
        Optimization::Basic => GraphOptimizationLevel::Level1,
        Optimization::Extended => GraphOptimizationLevel::Level2,
        Optimization::All => GraphOptimizationLevel::Level3,
    };
    let builder = Session::builder(env).map_err(|e| err(e.to_string()))?;
    let builder = builder
        .with_optimization_level(level)
        .map_err(|e| err(e.to_string()))?;
    let builder = builder
        .with_intra_threads(config.intra_threads.max(1))
        .map_err(|e| err(e.to_string()))?;
    let builder = builder
        .with_intra_op_spinning(config.spinning)
        .map_err(|e| err(e.to_string()))?;
    let builder = builder
        .with_inter_op_spinning(false)
        .map_err(|e| err(e.to_string()))?;
    let mut builder = register_provider(builder, config.provider).map_err(&err)?;
    builder
        .commit_from_memory(bytes)
        .map_err(|e| err(format!("not a loadable ONNX model: {e}")))
}

fn register_provider(
    builder: ort::session::builder::SessionBuilder,
    provider: Provider,
) -> Result<ort::session::builder::SessionBuilder, String> {
    match provider {
        Provider::Cpu => Ok(builder),
        #[cfg(feature = "cuda")]
        Provider::Cuda => builder
            .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
            .map_err(|e| format!("registering CUDA: {e}")),
        #[cfg(feature = "tensorrt")]
        Provider::TensorRt => builder
            .with_execution_providers([
                ort::ep::TensorRT::default().build().error_on_failure(),
                ort::ep::CUDA::default().build(),
            ])
            .map_err(|e| format!("registering TensorRT: {e}")),
    }
}

/// Read input/output layout and metadata, refusing anything that is not a YOLO detector.
fn inspect(session: &Session, path: &Path) -> Result<ModelInfo, Error> {
    let not_det = |reason: String| Error::NotADetectionModel {
        path: path.to_path_buf(),
        reason,
    };
    let [input] = session.inputs() else {
        return Err(not_det(format!(
            "{} inputs, expected one image input",
            session.inputs().len()
        )));
    };
    let Some(output) = session.outputs().first() else {
        return Err(not_det("no outputs".into()));
    };
    let in_dims = tensor_dims(input.dtype())
        .ok_or_else(|| not_det(format!("input {} is not a float tensor", input.name())))?;
    let [b, c, h, w] = in_dims[..] else {
        return Err(not_det(format!(
            "input {} has shape {in_dims:?}, expected [N, 3, H, W]",
            input.name()
        )));
    };
    if c != 3 {
        return Err(not_det(format!(
            "input {} has {c} channels, expected 3",
            input.name()
        )));
    }
    let out_dims = tensor_dims(output.dtype())
        .ok_or_else(|| not_det(format!("output {} is not a float tensor", output.name())))?;
    let [_, rows, anchors] = out_dims[..] else {
        return Err(not_det(format!(
            "output {} has shape {out_dims:?}, expected a detection head [N, 4 + nc, A]",
            output.name()
        )));
    };
    if (0..=4).contains(&rows) {
        return Err(not_det(format!(
            "output {} has {rows} rows, expected 4 box rows plus at least one class",
            output.name()
        )));
    }
    let md = session.metadata().map_err(|e| Error::Model {
        path: path.to_path_buf(),
        reason: format!("reading metadata: {e}"),
    })?;
    let mut props = Vec::new();
    if let Ok(keys) = md.custom_keys() {
        for k in keys {
            if let Some(v) = md.custom(&k) {
                props.push((k, v));
            }
        }
    }
    let metadata = parse_metadata(&props).map_err(|reason| Error::Model {
        path: path.to_path_buf(),
        reason,
    })?;
    if let Some(task) = &metadata.task
        && task != "detect"
    {
        return Err(not_det(format!("metadata task is '{task}', not 'detect'")));
    }
    let imgsz = match (h, w, metadata.imgsz) {
        (h, w, _) if h > 0 && w > 0 => [h as usize, w as usize],
        (_, _, Some(sz)) => sz,
        _ => {
            return Err(not_det(
                "the input height and width are dynamic and the metadata has no imgsz".into(),
            ));
        }
    };
    let classes = if rows > 4 {
        rows as usize - 4
    } else if !metadata.names.is_empty() {
        metadata.names.len()
    } else {
        return Err(not_det(
            "the number of output rows is dynamic and the metadata has no names".into(),
        ));
    };
    if !metadata.names.is_empty() && metadata.names.len() != classes {
        return Err(not_det(format!(
            "{} output rows mean {classes} classes, but the metadata names {}",
            rows,
            metadata.names.len()
        )));
    }
    Ok(ModelInfo {
        path: path.to_path_buf(),
        input: input.name().to_string(),
        output: output.name().to_string(),
        batch: if b > 0 {
            InputBatch::Fixed(b as usize)
        } else {
            InputBatch::Dynamic
        },
        imgsz,
        classes,
        anchors: (anchors > 0).then_some(anchors as usize),
        metadata,
    })
}

/// Dimensions of a float32 tensor outlet (−1 for dynamic axes); `None` for anything else.
fn tensor_dims(t: &ValueType) -> Option<Vec<i64>> {
    match t {
        ValueType::Tensor {
            ty: ort::value::TensorElementType::Float32,
            shape,
            ..
        } => Some(shape.to_vec()),
        _ => None,
    }
}
