//! What the server crate's integration tests share: detectors that answer without a model (the
//! tests are about what the service does with its input, not about detection).

#![allow(dead_code)] // each test file uses some of it

use gazegate_server::gate::XyxyPx;
use gazegate_server::{Detect, Detection, ModelMeta};

/// A detector with a fixed answer for every frame.
pub enum Canned {
    /// No detection.
    Nothing,
    /// One `box-grasped` (class 0) covering the frame, at score 0.9: gaze anywhere on the
    /// frame is a grasp.
    AGraspedBox,
}

/// The detector most tests use.
pub const FINDS_NOTHING: Canned = Canned::Nothing;

impl Detect for Canned {
    fn meta(&self) -> ModelMeta {
        ModelMeta::square_named("canned", 64, ["box-grasped", "box-not-grasped"])
    }

    fn head(
        &mut self,
        _: &[f32],
        _: usize,
    ) -> Result<(Vec<f32>, gazegate_infer::HeadShape), gazegate_infer::Error> {
        unreachable!("the double answers whole frames (detect)")
    }

    fn detect(
        &mut self,
        images: &[image::RgbImage],
        _: &gazegate_server::PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, gazegate_infer::Error> {
        Ok(images
            .iter()
            .map(|i| match self {
                Canned::Nothing => vec![],
                Canned::AGraspedBox => vec![Detection {
                    bbox: XyxyPx {
                        x1: 0.0,
                        y1: 0.0,
                        x2: i.width() as f32,
                        y2: i.height() as f32,
                    },
                    score: 0.9,
                    class: 0,
                }],
            })
            .collect())
    }
}
