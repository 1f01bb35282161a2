//! A detector made slower than the frame rate on purpose: the real model, each run padded to a
//! fixed duration (`gazegate bench live`'s 1.5x and 3x the frame period, and the tests that
//! make a session fall behind its frames). The detections are the model's own.

use std::time::{Duration, Instant};

use gazegate_infer::{Detect, Detection, Error, HeadShape, ModelMeta, PostprocessConfig};
use image::RgbImage;

/// `inner`, each detector run taking at least `per_run` (it sleeps out the rest). The
/// scheduler's [`Detect::detect`] and the raw [`Detect::head`] are padded; `detect_prepared`
/// is the trait's own, through the padded head.
pub struct SlowedDetector {
    inner: Box<dyn Detect>,
    per_run: Duration,
}

impl SlowedDetector {
    /// `inner`, slowed to `per_run` a run.
    pub fn new(inner: Box<dyn Detect>, per_run: Duration) -> Self {
        Self { inner, per_run }
    }

    /// Every instance of `instances` slowed to `per_run`.
    pub fn all(instances: Vec<Box<dyn Detect>>, per_run: Duration) -> Vec<Box<dyn Detect>> {
        instances
            .into_iter()
            .map(|d| Box::new(Self::new(d, per_run)) as Box<dyn Detect>)
            .collect()
    }
}

/// `run`, then sleep until `per_run` has passed since it started.
fn pad<T>(per_run: Duration, run: impl FnOnce() -> T) -> T {
    let t0 = Instant::now();
    let out = run();
    std::thread::sleep(per_run.saturating_sub(t0.elapsed()));
    out
}

impl Detect for SlowedDetector {
    fn meta(&self) -> ModelMeta {
        self.inner.meta()
    }

    fn readiness(&self) -> Option<std::sync::Arc<dyn gazegate_infer::Readiness>> {
        self.inner.readiness()
    }

    fn describe(&self) -> String {
        format!(
            "{}, slowed to {} ms a run",
            self.inner.describe(),
            self.per_run.as_millis()
        )
    }

    fn head(&mut self, input: &[f32], n: usize) -> Result<(Vec<f32>, HeadShape), Error> {
        let inner = &mut self.inner;
        pad(self.per_run, || inner.head(input, n))
    }

    fn detect(
        &mut self,
        images: &[RgbImage],
        post: &PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        let inner = &mut self.inner;
        pad(self.per_run, || inner.detect(images, post))
    }
}
