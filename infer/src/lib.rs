//! Detection inference for gazegate.
//!
//! SPEC: "Export and inference" (issue 5). Layout follows Ultralytics' split:
//! - `postprocess`: raw head output `[4 + nc, A]` -> confidence filter, class-aware NMS,
//!   `max_det`, un-letterbox to original pixels. Pure; shared by every caller (ONNX Runtime,
//!   the Burn model, the trainer's validation).
//! - `metrics`: matching, 101-point AP, P / R / F1, confusion matrix. Pure; the one metric code
//!   used by `gazegate train` and `gazegate eval`.
//! - [`detect`]: [`Detect`], the one detector trait (ONNX Runtime here, Burn in `train`, the
//!   service's scheduler and `eval` / `predict` take it).
//! - [`session`]: [`Detector`], an ONNX Runtime session (through `ort`, dynamic loading) for YOLO
//!   detection models, ours and Ultralytics' (`output0` `[N, 4 + nc, A]`), with their metadata
//!   ([`metadata`]); `Send + Sync` for the gate service.
//! - [`preprocess`]: decode (EXIF), letterbox with the loader's own code, RGB, /255, NCHW.
//! - [`prefetch`]: [`prefetch::DecodeAhead`], decoding the next images on a thread of its own.
//! - [`quantize`]: post-training static INT8 quantization (QDQ) calibrated through ONNX Runtime.
//! - [`coco`]: an evaluation's ground truth and detections as COCO instances / results JSON.
//! - [`versus`]: ONNX files of the same weights side by side in one process (`bench infer --vs`).
//! - [`runtime`]: where the ONNX Runtime library comes from (`ORT_DYLIB_PATH`, the project cache
//!   filled by `scripts/onnxruntime`) and its installation from the PyPI wheel.
#![deny(missing_docs)]

pub mod bench;
pub mod coco;
pub mod detect;
mod error;
pub mod metadata;
pub mod metrics;
pub mod plots;
pub mod postprocess;
pub mod prefetch;
pub mod preprocess;
pub mod quantize;
pub mod runtime;
pub mod session;
pub mod versus;

pub use detect::{Detect, ModelMeta, Readiness};
pub use error::Error;
pub use gazegate_dataset::{Letterbox, XyxyPx};
pub use metadata::ModelMetadata;
pub use postprocess::{
    Detection, HeadShape, LabelMode, NmsClasses, PostprocessConfig, Postprocessor, iou, postprocess,
};
pub use session::{
    Detector, InputBatch, ModelInfo, Optimization, Provider, SessionConfig, StageTimes,
};
