//! The whole yolov9-t training step through `gazegate_models::ops` (fused conv + BN + SiLU,
//! fast SiLU) against Burn's plain operations: same weights, same input, same loss. The head
//! maps, the input gradient, a first-layer weight gradient and the BatchNorm running statistics
//! after the step must agree to 3e-3 of each tensor's largest magnitude ([`TOLERANCE`]).
//!
//! One test in its own binary, because it flips the process-wide `ops::set_enabled` switch.

use burn::module::Module;
use burn::prelude::*;
use burn::tensor::Distribution;
use gazegate_models::{Layer, YoloV9, YoloV9Config, ops};

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec().expect("f32 tensor")
}

/// The step is ill-conditioned in float32: ~25 training-mode BatchNorms, the deepest normalising
/// over only N·H·W = 32 values per channel here. Measured on this test: scaling the input by
/// (1 + 1e-6) moves Burn's own plain-path input gradient by 4.8e-4 and the layer-0 weight
/// gradient by 7.2e-4 of their largest magnitude (head maps 7e-5). The fused path differs from
/// the plain one by the same order (sums in another order), so the bound is 3e-3; a wrong
/// gradient or statistic is off by orders of magnitude more.
const TOLERANCE: f32 = 3e-3;

fn assert_close(name: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    eprintln!(
        "{name}: max |diff| {worst:.3e}, relative {:.3e}",
        worst / scale
    );
    assert!(
        worst <= TOLERANCE * scale,
        "{name}: max |diff| {worst} vs largest magnitude {scale}"
    );
}

struct Step {
    maps: Vec<Vec<f32>>,
    dx: Vec<f32>,
    dw0: Vec<f32>,
    running_mean0: Vec<f32>,
    running_var0: Vec<f32>,
}

/// A fixed weight per output element, so the loss gradient is not uniform.
fn loss_weights(dims: [usize; 4], device: &Device) -> Tensor<4> {
    let n: usize = dims.iter().product();
    let w: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 2001) as f32 / 1000.0 - 1.0)
        .collect();
    Tensor::from_data(TensorData::new(w, dims), device)
}

fn step(model: &YoloV9, x: &Tensor<4>, fused: bool) -> Step {
    ops::set_enabled(fused);
    let maps = model.forward_train(x.clone()).levels();
    let loss = maps
        .iter()
        .map(|m| (m.clone() * loss_weights(m.dims(), &x.device())).sum())
        .reduce(|a, b| a + b)
        .expect("three levels");
    let grads = loss.backward();
    let Layer::Conv(first) = &model.model[0] else {
        panic!("layer 0 of yolov9-t is a Conv")
    };
    let bn = first.bn.as_ref().expect("unfused model has BatchNorm");
    Step {
        maps: maps.into_iter().map(|m| values(m.detach())).collect(),
        dx: values(x.grad(&grads).expect("input gradient")),
        dw0: values(
            first
                .conv
                .weight
                .val()
                .grad(&grads)
                .expect("layer-0 weight gradient"),
        ),
        running_mean0: values(bn.running_mean.value_sync()),
        running_var0: values(bn.running_var.value_sync()),
    }
}

#[test]
fn fused_training_step_matches_burns_plain_operations() {
    let device = Device::flex().autodiff();
    // Seeded (`GAZEGATE_OPS_SEED` tries another draw). Unseeded, the draw decided the result:
    // on the AMD EPYC of 2026-12-16 one CI run failed with an input-gradient difference of
    // 5.9e-3, and seeds 1-8 gave 5e-4 to 1.3e-2 (2 of 8 over the bound). The error is Burn's
    // plain float32 path's, not the fused one's: against the same step in float64 (the model
    // cast to F64, a one-off check), seed 5's input gradient is off by 6.1e-4 fused and 1.27e-2
    // plain, and seed 1's by 2.1e-4 fused and 7.5e-4 plain (layer-0 weight gradient alike). So
    // the bound holds the fused path to the plain one, the less accurate of the two; seed 1 is
    // a middling draw (8.5e-4 / 1.0e-3 apart), not the best one.
    device.seed(
        std::env::var("GAZEGATE_OPS_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1),
    );
    let config = YoloV9Config::ultralytics_t(3);
    let plain_model = config.init(&device);
    let fused_model = config
        .init(&device)
        .load_record(plain_model.clone().into_record());
    let x = Tensor::<4>::random([2, 3, 128, 128], Distribution::Uniform(0.0, 1.0), &device)
        .require_grad();

    let fused = step(&fused_model, &x, true);
    let plain = step(&plain_model, &x, false);
    ops::set_enabled(true);

    for (i, (f, p)) in fused.maps.iter().zip(&plain.maps).enumerate() {
        assert_close(&format!("head map {i}"), f, p);
    }
    assert_close("input gradient", &fused.dx, &plain.dx);
    assert_close("layer-0 weight gradient", &fused.dw0, &plain.dw0);
    assert_close(
        "layer-0 running mean",
        &fused.running_mean0,
        &plain.running_mean0,
    );
    assert_close(
        "layer-0 running variance",
        &fused.running_var0,
        &plain.running_var0,
    );
}
