//! Re-parameterisation for inference: BatchNorm folded into the preceding convolution, and
//! RepConvN's 3×3 + 1×1 branches merged into a single 3×3 convolution.
//!
//! Reference: Ultralytics `utils/torch_utils.py::fuse_conv_and_bn` and
//! `nn/modules/conv.py::RepConv.get_equivalent_kernel_bias` (same math as the official
//! `RepConvN.fuse_convs`); RepVGG (Ding et al., arXiv 2101.03697) §3.3 for the branch merge.
//! Both are exact in real arithmetic; in f32 the outputs move by float rounding only (tested in
//! `tests/fuse.rs`).

use burn::module::Param;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::ops::PadMode;

/// Fold an inference-mode BatchNorm into the convolution before it.
///
/// ```text
/// BN(W ∗ x + b) = γ (W ∗ x + b − μ) / √(σ² + ε) + β
///               = (s·W) ∗ x + (β + s·(b − μ)),     s = γ / √(σ² + ε)   (per output channel)
/// ```
/// The returned convolution has a bias; its weight keeps shape `[c_out, c_in/g, k, k]`.
pub fn fold_batch_norm(conv: Conv2d, bn: &BatchNorm) -> Conv2d {
    let weight = conv.weight.val();
    let [c_out, _, _, _] = weight.dims();
    let device = weight.device();
    let gamma = bn.gamma.val();
    let beta = bn.beta.val();
    let mean = bn.running_mean.value();
    let var = bn.running_var.value();
    let scale = gamma / (var + bn.epsilon).sqrt();
    let bias = conv
        .bias
        .as_ref()
        .map(|b| b.val())
        .unwrap_or_else(|| Tensor::zeros([c_out], &device));
    let new_weight = weight * scale.clone().reshape([c_out, 1, 1, 1]);
    let new_bias = beta + scale * (bias - mean);
    Conv2d {
        weight: Param::from_tensor(new_weight),
        bias: Some(Param::from_tensor(new_bias)),
        ..conv
    }
}

/// Merge RepConvN's two already-folded branches, a 3×3 and a 1×1 convolution with biases and the
/// same stride, into one 3×3 convolution.
///
/// ```text
/// W3 ∗ x + b3 + W1 ∗ x + b1 = (W3 + pad₁(W1)) ∗ x + (b3 + b1)
/// ```
/// where `pad₁` zero-pads the 1×1 kernel to 3×3 (kernel at the centre); the 1×1 branch uses
/// padding 0 and the 3×3 padding 1, so both read the same input pixel at the centre tap.
pub fn merge_rep_branches(k3: Conv2d, k1: Conv2d) -> Conv2d {
    let w1 = k1.weight.val().pad((1, 1, 1, 1), PadMode::Constant(0.0));
    let weight = k3.weight.val() + w1;
    let bias = match (&k3.bias, &k1.bias) {
        (Some(a), Some(b)) => a.val() + b.val(),
        _ => panic!("merge_rep_branches expects both branches folded (with bias)"),
    };
    Conv2d {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(bias)),
        ..k3
    }
}
