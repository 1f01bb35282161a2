//! YOLOv9 in Burn, loading the released checkpoints by name and matching them number for number.
//!
//! SPEC: "Models" (issue 3). Paper: Wang, Yeh, Liao, *YOLOv9: Learning What You Want to Learn
//! Using Programmable Gradient Information*, arXiv 2402.13616. Reference code: Ultralytics
//! (`nn/modules/{conv,block,head}.py`, `cfg/models/v9/*.yaml`) and WongKinYiu/yolov9
//! (`models/common.py`, `models/yolo.py`); details in `shared/design/yolov9.md`.
//!
//! - [`YoloV9Config`] → [`YoloV9`]: variants t, s, m, c from one layer table ([`LAYERS`]), with the
//!   Ultralytics `Detect` head or the official `DDetect` ([`HeadFlavour`]).
//! - [`YoloV9::forward`] gives `[B, 4 + nc, A]` (xywh in input pixels, sigmoid scores);
//!   [`YoloV9::forward_train`] the raw per-level maps; [`YoloV9::forward_all`] both plus the neck.
//! - [`read_checkpoint`] + [`YoloV9::load_checkpoint`]: safetensors or PyTorch `.pt` (FP16 widened),
//!   with a [`LoadReport`]; [`YoloV9::save`] / [`YoloV9::load`]: native safetensors + config.
//! - [`soup`]: the mean of several fine-tunes of one start, one model at inference.
//! - [`YoloV9::fuse`]: BatchNorm folded, RepConvN merged (inference form).
//! - [`YoloV9::to_onnx`] ([`export`]): the fused model as an ONNX graph (opset 17, `images` →
//!   `output0`, decoding inside, Ultralytics metadata).
//! - [`bench`]: CPU backend throughput measurement.
//! - [`ops`]: fused training operations for Flex (conv + BN + SiLU with a hand-written backward).
//! - [`pool`]: keeping the rayon pool's workers polling through a training step.
//!
//! ```no_run
//! use burn::prelude::*;
//! use gazegate_models::{YoloV9Config, read_checkpoint};
//!
//! let device = Device::flex();
//! let mut model = YoloV9Config::ultralytics_t(80).init(&device);
//! let report = model.load_checkpoint(&read_checkpoint("yolov9t.pt")?)?;
//! assert!(report.is_exact());
//! let y = model.valid().forward(Tensor::zeros([1, 3, 320, 320], &device)); // [1, 84, 2100]
//! # Ok::<(), gazegate_models::Error>(())
//! ```
#![deny(missing_docs)]

pub mod bench;
mod blocks;
mod error;
pub mod export;
pub mod fuse;
mod head;
mod load_report;
mod model;
pub mod ops;
pub mod pool;
mod precision;
mod soup;
mod weights;

pub use blocks::{
    AConv, AConvConfig, ADown, ADownConfig, Activation, Conv, ConvConfig, Elan1, Elan1Config,
    ElanStage, RepConvN, RepConvNConfig, RepNBottleneck, RepNBottleneckConfig, RepNCsp,
    RepNCspConfig, RepNcspElan4, RepNcspElan4Config, SppElan, SppElanConfig, upsample_nearest2,
};
pub use error::Error;
pub use head::{
    Decoded, Detect, DetectConfig, Dfl, HeadFlavour, HeadMaps, HeadStage, REG_MAX, STRIDES,
    anchors, expected_distances,
};
pub use model::{
    HEAD_INDEX, LAYERS, Layer, LayerInfo, Outputs, Spec, Variant, YoloV9, YoloV9Config,
    count_params,
};
pub use soup::{soup, write_soup};
pub use weights::{
    CONFIG_METADATA_KEY, Checkpoint, CheckpointFormat, CheckpointMeta, IMGSZ_METADATA_KEY,
    LoadReport, NAMES_METADATA_KEY, ShapeMismatch, describe, read_checkpoint, state_dict_shapes,
};

/// The default device for this crate's CPU work: Flex (SIMD + rayon), measured fastest of the
/// CPU backends that build here (see `benches/backends.rs` and `notes/models-readme.md`).
pub fn default_device() -> burn::prelude::Device {
    burn::prelude::Device::flex()
}
