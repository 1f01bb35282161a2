//! Fused (BatchNorm folded, RepConvN merged) vs unfused outputs.
//!
//! Tolerance: 1e-4 of each output's maximum absolute value (the bound); fusion is exact
//! in real arithmetic, so only float rounding separates them.

mod common;

use burn::prelude::*;
use common::{assert_close, fixture, values};
use gazegate_models::{YoloV9Config, read_checkpoint};

#[test]
fn fused_and_unfused_yolov9t_agree_within_1e_4() {
    let device = Device::flex();
    let mut model = YoloV9Config::ultralytics_t(80).init(&device);
    model
        .load_checkpoint(&read_checkpoint(fixture("yolov9t.safetensors")).unwrap())
        .unwrap();
    let model = model.valid();
    // A deterministic 128×128 pattern in [0, 1] (small, to keep the test fast).
    let pixels: Vec<f32> = (0..3 * 128 * 128)
        .map(|i| ((i * 7919) % 1000) as f32 / 999.0)
        .collect();
    let x = Tensor::<1>::from_floats(pixels.as_slice(), &device).reshape([1, 3, 128, 128]);
    let unfused = model.forward_all(x.clone());
    let fused_model = model.fuse();
    let fused = fused_model.forward_all(x);
    for (i, (a, b)) in fused
        .maps
        .levels()
        .iter()
        .zip(&unfused.maps.levels())
        .enumerate()
    {
        assert_close(&format!("level {i}"), &values(a), &values(b), 1e-4);
    }
    assert_close(
        "output",
        &values(&fused.decoded.output),
        &values(&unfused.decoded.output),
        1e-4,
    );
    // Fused: no BatchNorm left, RepConvN is one conv with bias (Ultralytics fused names).
    let shapes = gazegate_models::state_dict_shapes(&fused_model);
    assert!(!shapes.keys().any(|k| k.contains(".bn.")));
    assert_eq!(shapes["model.4.cv2.0.m.0.cv1.conv.weight"], [16, 16, 3, 3]);
    assert_eq!(shapes["model.4.cv2.0.m.0.cv1.conv.bias"], [16]);
    assert_eq!(fused_model.param_count(), 2_094_000); // yolov9.md §1.5: fused Ultralytics yolov9t
}

#[test]
fn fusing_the_grouped_official_head_keeps_its_outputs() {
    // gelan-t's DDetect box tower has groups = 4; fresh weights, a 64×64 input.
    let device = Device::flex();
    let model = YoloV9Config::gelan_t(80).init(&device).valid();
    let pixels: Vec<f32> = (0..3 * 64 * 64)
        .map(|i| ((i * 104_729) % 997) as f32 / 996.0)
        .collect();
    let x = Tensor::<1>::from_floats(pixels.as_slice(), &device).reshape([1, 3, 64, 64]);
    let unfused = model.forward_all(x.clone());
    let fused = model.fuse().forward_all(x);
    for (i, (a, b)) in fused
        .maps
        .levels()
        .iter()
        .zip(&unfused.maps.levels())
        .enumerate()
    {
        assert_close(&format!("level {i}"), &values(a), &values(b), 1e-4);
    }
}
