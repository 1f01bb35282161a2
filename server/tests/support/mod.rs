//! What the server crate's integration tests share: a detector that finds nothing (the tests are
//! about what the service does with its input, not about detection).

use gazegate_server::{Detect, Detection, ModelMeta};

/// Answers every frame with no detection.
pub struct FindsNothing;

impl Detect for FindsNothing {
    fn meta(&self) -> ModelMeta {
        let names = vec!["box-grasped".into(), "box-not-grasped".into()];
        ModelMeta {
            name: "finds-nothing".into(),
            imgsz: 64,
            input_size: (64, 64),
            names,
            named: true,
            stride: 32,
            metadata: Default::default(),
        }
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
        Ok(vec![vec![]; images.len()])
    }
}
