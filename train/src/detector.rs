//! [`Detect`] for the Burn YOLOv9: a checkpoint's model in its inference form (BatchNorm
//! folded, RepConvN merged, as Ultralytics fuses for `val`), beside the trainer's validation.
//! `gazegate eval --weights` and `gazegate predict --weights` run it.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use gazegate_infer::{Detect, HeadShape, ModelMeta};
use gazegate_models::{YoloV9, default_device, describe, read_checkpoint};

use crate::error::{Error, Result};

/// A checkpoint's YOLOv9 on the default device.
pub struct BurnDetector {
    model: YoloV9,
    device: Device,
    path: PathBuf,
    meta: ModelMeta,
    description: String,
    trained_imgsz: Option<u32>,
}

impl std::fmt::Debug for BurnDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BurnDetector")
            .field("model", &self.description)
            .finish()
    }
}

impl BurnDetector {
    /// Load a checkpoint (ours or an Ultralytics `.pt` / safetensors). `imgsz` overrides the
    /// size it was trained at (640 when it carries none); non-empty `names` override its class
    /// names.
    pub fn load(path: &Path, imgsz: Option<u32>, names: &[String]) -> Result<Self> {
        let device = default_device();
        let ckpt = read_checkpoint(path)?;
        let (model, _report) = YoloV9::from_checkpoint(&ckpt, None, &device)?;
        let trained_imgsz = ckpt.meta.as_ref().map(|m| m.imgsz);
        let imgsz = imgsz.or(trained_imgsz).unwrap_or(640);
        if imgsz == 0 || !imgsz.is_multiple_of(32) {
            return Err(Error::Invalid {
                name: "imgsz",
                message: format!("{imgsz}: must be a positive multiple of 32 (the largest stride)"),
            });
        }
        let nc = model.nc();
        let mut meta = ModelMeta::square(
            path.file_stem()
                .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned()),
            imgsz,
            nc,
        );
        if !names.is_empty() {
            if names.len() != nc {
                return Err(Error::Invalid {
                    name: "names",
                    message: format!("{} names given for a model with {nc} classes", names.len()),
                });
            }
            meta.names = names.to_vec();
            meta.named = true;
        } else if let Some(m) = ckpt.meta {
            // Those `gazegate train` wrote; imported checkpoints carry none.
            meta.names = m.names;
            meta.named = true;
        }
        let description = format!("{} from {}", describe(model.config()), path.display());
        Ok(Self {
            model: model.fuse().valid(),
            device,
            path: path.to_path_buf(),
            meta,
            description,
            trained_imgsz,
        })
    }

    /// The size the checkpoint was trained at, when it says.
    pub fn trained_imgsz(&self) -> Option<u32> {
        self.trained_imgsz
    }
}

impl Detect for BurnDetector {
    fn meta(&self) -> ModelMeta {
        self.meta.clone()
    }

    fn describe(&self) -> String {
        self.description.clone()
    }

    fn head(
        &mut self,
        input: &[f32],
        n: usize,
    ) -> std::result::Result<(Vec<f32>, HeadShape), gazegate_infer::Error> {
        let (w, h) = self.meta.input_size;
        let shape = [n, 3, h as usize, w as usize];
        let failed = |reason: String| gazegate_infer::Error::Inference {
            path: self.path.clone(),
            reason,
        };
        YoloV9::check_input(shape).map_err(|e| failed(e.to_string()))?;
        let x = Tensor::<4>::from_data(TensorData::new(input.to_vec(), shape), &self.device);
        let y = self.model.forward(x);
        let (_, head) = HeadShape::from_dims(&y.dims())?;
        let values = y
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| failed(format!("model output: {e:?}")))?;
        Ok((values, head))
    }
}
