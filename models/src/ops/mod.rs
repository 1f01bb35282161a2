//! Fast training operations for the CPU (Burn Flex): our own kernels with hand-written
//! backward passes, registered in Burn's autodiff graph through its extension points
//! (`Tensor::try_into_primitive::<Autodiff<Flex>>`, the `Backward` trait).
//!
//! - [`conv_bn_act`]: convolution + training BatchNorm + SiLU (or none) as one node; weight
//!   gradient as a GEMM.
//! - [`silu`]: SiLU as one node, vectorised and multi-threaded.
//! - [`avg_pool_2x2_s1`]: AConv/ADown's 2×2 stride-1 average pool as one node.
//! - [`kernels`]: the slice loops both use.
//!
//! They apply only on the training path (`Autodiff<Flex>`, `f32`, BatchNorm in training mode,
//! ungrouped convolutions); everything else, inference included, takes Burn's own operations.
//! [`set_enabled`] (or `GAZEGATE_PLAIN_OPS=1` in the environment) switches them off, so the
//! benchmark can alternate both paths in one process and a suspect result can be cross-checked.

pub mod conv_bn_act;
pub mod kernels;
pub mod silu;
pub mod smooth;

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU8, Ordering};

pub use conv_bn_act::{ConvBnActOutput, ConvSpec, conv_bn_act};
pub use kernels::Act;
pub use silu::silu;
pub use smooth::avg_pool_2x2_s1;

/// 0 = not decided yet (read the environment), 1 = on, 2 = off.
static STATE: AtomicU8 = AtomicU8::new(0);
static FROM_ENV: OnceLock<bool> = OnceLock::new();

/// Whether the fast operations are used where they apply. On unless `GAZEGATE_PLAIN_OPS` is set
/// to something other than `0`, or [`set_enabled`] turned them off.
pub fn enabled() -> bool {
    match STATE.load(Ordering::Relaxed) {
        1 => true,
        2 => false,
        _ => {
            *FROM_ENV.get_or_init(|| std::env::var("GAZEGATE_PLAIN_OPS").map_or(true, |v| v == "0"))
        }
    }
}

/// Use (`true`) or bypass (`false`) the fast operations from now on, process-wide.
pub fn set_enabled(on: bool) {
    STATE.store(if on { 1 } else { 2 }, Ordering::Relaxed);
}

#[cfg(test)]
mod tests {
    //! Each fast operation against the plain Burn composition it replaces, forward and every
    //! gradient, on the autodiff Flex device. Tolerance: 1e-4 relative to the largest magnitude
    //! of the compared tensor (float32 sums taken in a different order).
    use burn::module::Param;
    use burn::nn::conv::Conv2dConfig;
    use burn::nn::{BatchNormConfig, PaddingConfig2d};
    use burn::prelude::*;
    use burn::tensor::Distribution;
    use burn::tensor::activation;

    use super::*;

    fn close(name: &str, got: Tensor<4>, want: Tensor<4>) {
        let g: Vec<f32> = got.into_data().try_to_vec().expect("f32");
        let w: Vec<f32> = want.into_data().try_to_vec().expect("f32");
        assert_eq!(g.len(), w.len(), "{name}: length");
        let scale = w.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        let worst = g
            .iter()
            .zip(&w)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst <= 1e-4 * scale,
            "{name}: max |diff| {worst} vs scale {scale}"
        );
    }

    fn as4(t: Tensor<1>) -> Tensor<4> {
        let n = t.dims()[0];
        t.reshape([1, 1, 1, n])
    }

    /// Runs `act(BN(conv(x)))` both ways with the same weights and a loss that weighs every
    /// output differently, then compares outputs, batch statistics and the gradients of x, W, γ, β.
    fn check_block(
        c_in: usize,
        c_out: usize,
        k: usize,
        s: usize,
        hw: [usize; 2],
        act: Act,
        strided_input: bool,
    ) {
        let device = Device::flex().autodiff();
        let p = k / 2;
        let conv = Conv2dConfig::new([c_in, c_out], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_bias(false)
            .init(&device);
        let mut bn = BatchNormConfig::new(c_out).with_epsilon(1e-3).init(&device);
        bn.gamma = Param::from_tensor(Tensor::random(
            [c_out],
            Distribution::Uniform(0.5, 1.5),
            &device,
        ));
        bn.beta = Param::from_tensor(Tensor::random(
            [c_out],
            Distribution::Uniform(-0.5, 0.5),
            &device,
        ));
        let base = Tensor::<4>::random(
            [3, if strided_input { 2 * c_in } else { c_in }, hw[0], hw[1]],
            Distribution::Normal(0.0, 1.0),
            &device,
        );
        let x_full = base.require_grad();
        // A channel slice of a bigger map is a non-contiguous view, as after `chunk`.
        // Each path gets its own view, so the two graphs share only leaves.
        let view = || {
            if strided_input {
                x_full.clone().narrow(1, c_in, c_in)
            } else {
                x_full.clone()
            }
        };

        let fast = conv_bn_act(
            &view(),
            &conv.weight.val(),
            &bn.gamma.val(),
            &bn.beta.val(),
            ConvSpec {
                stride: s,
                padding: p,
            },
            1e-3,
            act,
        )
        .expect("fast path applies on Autodiff<Flex>");
        let out_dims = fast.output.dims();
        let wts = Tensor::<4>::random(out_dims, Distribution::Uniform(-1.0, 1.0), &device);

        let y = conv.forward(view());
        let plain_bn =
            burn::tensor::module::batch_norm_train(y, bn.gamma.val(), bn.beta.val(), 1e-3);
        let plain = match act {
            Act::Silu => activation::silu(plain_bn.output),
            Act::Identity => plain_bn.output,
        };
        close("mean", as4(fast.mean.clone()), as4(plain_bn.mean.detach()));
        close(
            "variance",
            as4(fast.variance.clone()),
            as4(plain_bn.variance.detach()),
        );

        let g_fast = (fast.output.clone() * wts.clone()).sum().backward();
        let fast_grads = (
            x_full.grad(&g_fast).unwrap(),
            conv.weight.val().grad(&g_fast).unwrap(),
            bn.gamma.val().grad(&g_fast).unwrap(),
            bn.beta.val().grad(&g_fast).unwrap(),
        );
        let g_plain = (plain.clone() * wts).sum().backward();
        let plain_grads = (
            x_full.grad(&g_plain).unwrap(),
            conv.weight.val().grad(&g_plain).unwrap(),
            bn.gamma.val().grad(&g_plain).unwrap(),
            bn.beta.val().grad(&g_plain).unwrap(),
        );

        close("output", fast.output.detach(), plain.detach());
        close("dx", fast_grads.0, plain_grads.0);
        close("dW", fast_grads.1, plain_grads.1);
        close("dgamma", as4(fast_grads.2), as4(plain_grads.2));
        close("dbeta", as4(fast_grads.3), as4(plain_grads.3));
    }

    #[test]
    fn conv3x3_bn_silu_matches_burn() {
        check_block(5, 7, 3, 1, [9, 11], Act::Silu, false);
    }

    #[test]
    fn conv3x3_stride2_bn_silu_matches_burn() {
        check_block(4, 6, 3, 2, [10, 7], Act::Silu, false);
    }

    #[test]
    fn conv1x1_bn_silu_matches_burn_on_a_channel_slice() {
        check_block(6, 5, 1, 1, [8, 8], Act::Silu, true);
    }

    #[test]
    fn conv3x3_bn_identity_matches_burn_on_a_channel_slice() {
        check_block(3, 4, 3, 1, [6, 5], Act::Identity, true);
    }

    #[test]
    fn silu_matches_burn_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let x = (Tensor::<4>::random([2, 3, 7, 9], Distribution::Normal(0.0, 3.0), &device))
            .require_grad();
        let wts = Tensor::<4>::random([2, 3, 7, 9], Distribution::Uniform(-1.0, 1.0), &device);
        let fast = silu(&x).expect("fast path applies on Autodiff<Flex>");
        let plain = activation::silu(x.clone());
        close("silu", fast.clone().detach(), plain.clone().detach());
        let gf = (fast * wts.clone()).sum().backward();
        let gp = (plain * wts).sum().backward();
        close("silu dx", x.grad(&gf).unwrap(), x.grad(&gp).unwrap());
    }

    #[test]
    fn smoothing_pool_matches_burn_forward_and_gradient() {
        use burn::tensor::module::avg_pool2d;
        use burn::tensor::ops::AvgPoolOptions;
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::random([2, 3, 7, 10], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let wts = Tensor::<4>::random([2, 3, 6, 9], Distribution::Uniform(-1.0, 1.0), &device);
        let fast = avg_pool_2x2_s1(&x).expect("fast path applies on Autodiff<Flex>");
        let plain = avg_pool2d(x.clone(), AvgPoolOptions::new([2, 2]).with_stride([1, 1]));
        close("smooth", fast.clone().detach(), plain.clone().detach());
        let gf = (fast * wts.clone()).sum().backward();
        let gp = (plain * wts).sum().backward();
        close("smooth dx", x.grad(&gf).unwrap(), x.grad(&gp).unwrap());
    }

    #[test]
    fn plain_devices_are_left_to_burn() {
        let device = Device::flex();
        let x = Tensor::<4>::ones([1, 2, 4, 4], &device);
        assert!(silu(&x).is_none(), "no autodiff graph: Burn's own op");
        let w = Tensor::<4>::ones([3, 2, 1, 1], &device);
        let g = Tensor::<1>::ones([3], &device);
        assert!(
            conv_bn_act(
                &x,
                &w,
                &g,
                &g,
                ConvSpec {
                    stride: 1,
                    padding: 0
                },
                1e-3,
                Act::Silu
            )
            .is_none()
        );
    }
}
