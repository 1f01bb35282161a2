//! Shared helpers for the integration tests: fixture paths and tensor comparison.
#![allow(dead_code)]

use std::path::PathBuf;

use burn::prelude::*;

/// `tests/fixtures/yolov9t` of the workspace: the Ultralytics 8.4.190 yolov9t fixture
/// (see its README: random BatchNorm statistics, seed 7, nc = 80).
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/yolov9t")
        .join(name)
}

/// Values of a tensor as f32.
pub fn values<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 data")
}

/// `max |a − b|` and `max |b|`.
pub fn max_diff(actual: &[f32], expected: &[f32]) -> (f32, f32) {
    assert_eq!(actual.len(), expected.len(), "element counts differ");
    let diff = actual
        .iter()
        .zip(expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    let range = expected.iter().map(|b| b.abs()).fold(0.0f32, f32::max);
    (diff, range)
}

/// Assert `max |a − b| ≤ rel · max |b|`, printing the numbers on failure.
pub fn assert_close(name: &str, actual: &[f32], expected: &[f32], rel: f32) {
    let (diff, range) = max_diff(actual, expected);
    assert!(range > 0.0, "{name}: reference is all zeros");
    eprintln!(
        "{name}: max |diff| {diff:e}, range {range:e}, relative {:e}",
        diff / range
    );
    assert!(
        diff <= rel * range,
        "{name}: max |diff| {diff:e} > {rel:e} × range {range:e}"
    );
}
