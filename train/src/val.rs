//! Validation after each epoch (Ultralytics `DetectionValidator`, yolov9.md §7): the EMA network
//! on the inference device, letterboxed validation images, NMS at conf 0.001 / IoU 0.7 with
//! multi-label candidates, then the matching and 101-point AP of `gazegate_infer::metrics` — the
//! same code `gazegate eval` runs. The validation loss is computed on the same forward pass.

use burn::prelude::*;
use gazegate_dataset::{Letterbox, Loader, Mosaic};
use gazegate_infer::metrics::{DetectionMetrics, batch_ground_truth};
use gazegate_infer::{HeadShape, PostprocessConfig, Postprocessor};
use gazegate_models::YoloV9;

use crate::error::Result;
use crate::loss::{LossConfig, LossParts};

/// Validation thresholds (Ultralytics val: conf 0.001, IoU 0.7, max_det 300).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValConfig {
    /// Confidence threshold.
    pub conf: f32,
    /// NMS IoU threshold.
    pub iou: f32,
    /// Detections kept per image.
    pub max_det: usize,
}

impl Default for ValConfig {
    fn default() -> Self {
        Self {
            conf: 0.001,
            iou: 0.7,
            max_det: 300,
        }
    }
}

/// Validation results of one epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValMetrics {
    /// Mean precision at the best-F1 confidence.
    pub precision: f64,
    /// Mean recall there.
    pub recall: f64,
    /// mAP at IoU 0.5.
    pub map50: f64,
    /// mAP over IoU 0.5:0.95.
    pub map50_95: f64,
    /// Mean validation loss parts.
    pub loss: LossParts,
    /// Images validated.
    pub images: usize,
    /// Ground-truth instances.
    pub instances: usize,
}

/// Validate `model` (on an inference device) over every batch of `loader` (a validation loader:
/// no augmentation, letterboxes recorded).
pub fn validate(
    model: &YoloV9,
    loader: &Loader,
    names: &[String],
    loss: &LossConfig,
    config: &ValConfig,
) -> Result<ValMetrics> {
    let device = model
        .devices()
        .into_iter()
        .next()
        .unwrap_or_else(gazegate_models::default_device);
    let mut post = Postprocessor::new(PostprocessConfig {
        max_det: config.max_det,
        ..PostprocessConfig::validation()
            .with_conf(config.conf)
            .with_iou(config.iou)
    })?;
    let mut metrics = DetectionMetrics::new(names.to_vec());
    let mut sum = LossParts::default();
    let mut batches = 0usize;
    for batch in loader.epoch(0, Mosaic::Off) {
        let batch = batch?;
        let x = Tensor::<4>::from_data(TensorData::new(batch.images.clone(), batch.shape), &device);
        let out = model.forward_all(x);
        let l = loss
            .compute(&out.maps, &batch.targets, [batch.shape[2], batch.shape[3]])
            .parts;
        sum.box_loss += l.box_loss;
        sum.cls_loss += l.cls_loss;
        sum.dfl_loss += l.dfl_loss;
        batches += 1;
        let dims = out.decoded.output.dims();
        let head = out
            .decoded
            .output
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32 output");
        let (n, shape) = HeadShape::from_dims(&dims)?;
        let letterboxes: Option<Vec<Letterbox>> = batch.letterboxes.iter().copied().collect();
        let detections = post.run_batch(&head, n, shape, letterboxes.as_deref())?;
        for (i, dets) in detections.iter().enumerate() {
            metrics.add(dets, &batch_ground_truth(&batch, i))?;
        }
    }
    let report = metrics.finish();
    let k = batches.max(1) as f32;
    Ok(ValMetrics {
        precision: report.mean.precision,
        recall: report.mean.recall,
        map50: report.mean.map50,
        map50_95: report.mean.map50_95,
        loss: LossParts {
            box_loss: sum.box_loss / k,
            cls_loss: sum.cls_loss / k,
            dfl_loss: sum.dfl_loss / k,
        },
        images: report.images,
        instances: report.instances,
    })
}
