//! What the server crate's integration tests share: detectors that answer without a model (the
//! tests are about what the service does with its input, not about detection).

#![allow(dead_code)] // each test file uses some of it

use gazegate_server::gate::XyxyPx;
use gazegate_server::{Detect, Detection, ModelMeta};

/// Answers every frame with no detection.
pub struct FindsNothing;

/// Answers every frame with one `box-grasped` (class 0) covering it, at score 0.9: gaze
/// anywhere on the frame is a grasp.
pub struct FindsAGraspedBox;

fn meta(name: &str) -> ModelMeta {
    ModelMeta {
        name: name.into(),
        imgsz: 64,
        input_size: (64, 64),
        names: vec!["box-grasped".into(), "box-not-grasped".into()],
        named: true,
        stride: 32,
        metadata: Default::default(),
    }
}

type Answer = Result<Vec<Vec<Detection>>, gazegate_infer::Error>;

impl Detect for FindsNothing {
    fn meta(&self) -> ModelMeta {
        meta("finds-nothing")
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
    ) -> Answer {
        Ok(vec![vec![]; images.len()])
    }
}

impl Detect for FindsAGraspedBox {
    fn meta(&self) -> ModelMeta {
        meta("finds-a-grasped-box")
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
    ) -> Answer {
        Ok(images
            .iter()
            .map(|i| {
                let (x2, y2) = (i.width() as f32, i.height() as f32);
                vec![Detection {
                    bbox: XyxyPx {
                        x1: 0.0,
                        y1: 0.0,
                        x2,
                        y2,
                    },
                    score: 0.9,
                    class: 0,
                }]
            })
            .collect())
    }
}
