//! Fast training operations for the CPU (Burn Flex): our own kernels with hand-written
//! backward passes, registered in Burn's autodiff graph through its extension points
//! (`Tensor::try_into_primitive::<Autodiff<Flex>>`, the `Backward` trait).
//!
//! - [`conv_bn_act`]: convolution + training BatchNorm + SiLU (or none) as one node; weight
//!   gradient as a GEMM.
//! - [`conv_bias`]: a convolution with a bias (the head's output convs) as one node, with the
//!   same GEMMs.
//! - [`conv_act_eval`]: the same convolution with BatchNorm's running statistics (or a fused
//!   bias) and SiLU, for inference on plain Flex (validation, `eval`).
//! - [`silu`]: SiLU as one node, vectorised and multi-threaded.
//! - [`avg_pool_2x2_s1`]: AConv/ADown's 2×2 stride-1 average pool as one node.
//! - [`max_pool`]: ADown's and SPPELAN's max pools as one node.
//! - [`dfl_expectation`]: the box decoder's expectation over the DFL bins, for the loss.
//! - [`flatten_levels`]: the head's three levels end to end along the anchors.
//! - [`cat_channels`] and [`upsample_nearest2`]: the neck's copies, on the pool.
//! - [`kernels`]: the slice loops both use; `buffer`: their output buffers, zeroed on the pool;
//!   `flex`: their view of Flex tensors.
//!
//! They apply on Flex in `f32` with ungrouped convolutions: the training path on
//! `Autodiff<Flex>` with BatchNorm in training mode, and inference on plain Flex; other backends
//! take Burn's own operations.
//! [`set_enabled`] (or `GAZEGATE_PLAIN_OPS=1` in the environment) switches them off, so the
//! benchmark can alternate both paths in one process and a suspect result can be cross-checked.

mod buffer;
pub mod concat;
pub mod conv_act_eval;
pub mod conv_bias;
pub mod conv_bn_act;
pub mod dfl;
pub mod flatten;
mod flex;
pub mod kernels;
pub mod max_pool;
mod node;
pub mod silu;
pub mod smooth;
pub mod upsample;

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU8, Ordering};

pub use concat::cat_channels;
pub use conv_act_eval::{EvalAffine, conv_affine_act};
pub use conv_bias::conv_bias;
pub use conv_bn_act::{ConvBnActOutput, ConvSpec, conv_bn_act};
pub use dfl::dfl_expectation;
pub use flatten::flatten_levels;
pub use kernels::Act;
pub use max_pool::{Window, max_pool};
pub use silu::silu;
pub use smooth::avg_pool_2x2_s1;
pub use upsample::upsample_nearest2;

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

    /// `fast` against `plain` (both functions of `x`), forward and `x`'s gradient through the
    /// weighted sum `Σ y · wts`.
    fn close_with_grad(
        name: &str,
        x: &Tensor<4>,
        fast: Tensor<4>,
        plain: Tensor<4>,
        wts: Tensor<4>,
    ) {
        close(name, fast.clone().detach(), plain.clone().detach());
        let gf = (fast * wts.clone()).sum().backward();
        let gp = (plain * wts).sum().backward();
        close(
            &format!("{name} dx"),
            x.grad(&gf).unwrap(),
            x.grad(&gp).unwrap(),
        );
    }

    fn as4(t: Tensor<1>) -> Tensor<4> {
        let n = t.dims()[0];
        t.reshape([1, 1, 1, n])
    }

    /// A batch of 3 random maps, `c_in` channels (twice that when the op is to read a channel
    /// slice of it), tracked for its gradient.
    fn input_leaf(c_in: usize, hw: [usize; 2], strided: bool, device: &Device) -> Tensor<4> {
        let c = if strided { 2 * c_in } else { c_in };
        Tensor::<4>::random([3, c, hw[0], hw[1]], Distribution::Normal(0.0, 1.0), device)
            .require_grad()
    }

    /// The op's input: the leaf itself, or its second half of channels, a non-contiguous view as
    /// after `chunk`. Each path takes its own view, so the two graphs share only leaves.
    fn input_view(leaf: &Tensor<4>, c_in: usize, strided: bool) -> Tensor<4> {
        if strided {
            leaf.clone().narrow(1, c_in, c_in)
        } else {
            leaf.clone()
        }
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
        let x_full = input_leaf(c_in, hw, strided_input, &device);
        let view = || input_view(&x_full, c_in, strided_input);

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

    /// The inference path against Burn's conv → BatchNorm (running statistics) → SiLU on plain
    /// Flex, and against a biased convolution (a fused block), for a 3×3 stride-2 conv on a
    /// channel slice and a 1×1 conv.
    fn check_eval(c_in: usize, c_out: usize, k: usize, s: usize, act: Act) {
        let device = Device::flex();
        let p = k / 2;
        let config = Conv2dConfig::new([c_in, c_out], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p));
        let conv = config.clone().with_bias(false).init(&device);
        let biased = config.with_bias(true).init(&device);
        let mut bn = BatchNormConfig::new(c_out).with_epsilon(1e-3).init(&device);
        let uniform = |lo, hi| Tensor::<1>::random([c_out], Distribution::Uniform(lo, hi), &device);
        bn.gamma = Param::from_tensor(uniform(0.5, 1.5));
        bn.beta = Param::from_tensor(uniform(-0.5, 0.5));
        bn.running_mean = burn::module::RunningState::new(uniform(-0.3, 0.3));
        bn.running_var = burn::module::RunningState::new(uniform(0.5, 2.0));
        let x = Tensor::<4>::random(
            [2, 2 * c_in, 9, 10],
            Distribution::Normal(0.0, 1.0),
            &device,
        )
        .narrow(1, c_in, c_in);
        let spec = ConvSpec {
            stride: s,
            padding: p,
        };
        let act_plain = |y: Tensor<4>| match act {
            Act::Silu => activation::silu(y),
            Act::Identity => y,
        };

        let (gamma, beta) = (bn.gamma.val(), bn.beta.val());
        let (mean, var) = (bn.running_mean.value(), bn.running_var.value());
        let affine = EvalAffine::BatchNorm {
            gamma: &gamma,
            beta: &beta,
            mean: &mean,
            var: &var,
            epsilon: 1e-3,
        };
        let fast = conv_affine_act(&x, &conv.weight.val(), affine, spec, act)
            .expect("the inference path applies on plain Flex");
        close("bn", fast, act_plain(bn.forward(conv.forward(x.clone()))));

        let bias = biased.bias.as_ref().expect("biased conv").val();
        let fast = conv_affine_act(&x, &biased.weight.val(), EvalAffine::Bias(&bias), spec, act)
            .expect("the inference path applies on plain Flex");
        close("bias", fast, act_plain(biased.forward(x)));
    }

    #[test]
    fn inference_conv_matches_burn() {
        check_eval(4, 6, 3, 2, Act::Silu);
        check_eval(5, 3, 1, 1, Act::Identity);
    }

    #[test]
    fn inference_path_is_left_to_burn_on_autodiff() {
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::zeros([1, 2, 4, 4], &device);
        let w = Tensor::<4>::zeros([3, 2, 1, 1], &device);
        let b = Tensor::<1>::zeros([3], &device);
        let spec = ConvSpec {
            stride: 1,
            padding: 0,
        };
        assert!(conv_affine_act(&x, &w, EvalAffine::Bias(&b), spec, Act::Silu).is_none());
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
        close_with_grad("silu", &x, fast, plain, wts);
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
        close_with_grad("smooth", &x, fast, plain, wts);
    }

    /// Both of the model's windows, on a channel slice and whole, odd and even sizes, against
    /// Burn's `max_pool2d`; then ties, −∞ and NaN against PyTorch's rule.
    #[test]
    fn max_pool_matches_burn_forward_and_gradient() {
        use burn::tensor::module::max_pool2d;
        use burn::tensor::ops::MaxPoolOptions;
        let device = Device::flex().autodiff();
        for (k, s, hw, strided) in [
            (3, 2, [9, 10], true),
            (3, 2, [8, 7], false),
            (5, 1, [6, 9], true),
            (5, 1, [3, 2], false),
        ] {
            let x = input_leaf(4, hw, strided, &device);
            let window = Window { k, stride: s };
            let [ho, wo] = hw.map(|d| window.out_len(d));
            let wts =
                Tensor::<4>::random([3, 4, ho, wo], Distribution::Uniform(-1.0, 1.0), &device);
            let fast = max_pool(&input_view(&x, 4, strided), window).expect("applies on Flex");
            let options = MaxPoolOptions::new([k, k])
                .with_stride([s, s])
                .with_padding([k / 2, k / 2]);
            let plain = max_pool2d(input_view(&x, 4, strided), options);
            close_with_grad(
                &format!("max_pool {k}x{k}/{s} {hw:?}"),
                &x,
                fast,
                plain,
                wts,
            );
        }
    }

    #[test]
    fn dfl_expectation_matches_burn_on_a_channel_slice_forward_and_gradient() {
        use burn::tensor::activation::softmax;
        let device = Device::flex().autodiff();
        let (b, sides, bins, a) = (3, 4, 16, 70);
        // Logits with two extra channels after the box part, as the head's output has them.
        let x = Tensor::<3>::random(
            [b, sides * bins + 2, a],
            Distribution::Normal(0.0, 2.0),
            &device,
        )
        .require_grad();
        let wts = Tensor::<3>::random([b, sides, a], Distribution::Uniform(-1.0, 1.0), &device);
        let part = || x.clone().narrow(1, 0, sides * bins);
        let fast = dfl_expectation(&part(), bins).expect("applies on Flex");
        let k = Tensor::<1>::from_floats(
            (0..bins).map(|k| k as f32).collect::<Vec<_>>().as_slice(),
            &device,
        )
        .reshape([1, 1, bins, 1]);
        let plain = (softmax(part().reshape([b, sides, bins, a]), 2) * k)
            .sum_dim(2)
            .reshape([b, sides, a]);
        close(
            "dfl",
            as4_3(fast.clone().detach()),
            as4_3(plain.clone().detach()),
        );
        let gf = (fast * wts.clone()).sum().backward();
        let gp = (plain * wts).sum().backward();
        close(
            "dfl dx",
            as4_3(x.grad(&gf).unwrap()),
            as4_3(x.grad(&gp).unwrap()),
        );
    }

    #[test]
    fn flatten_levels_matches_burn_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let leaf = |h: usize, w: usize| {
            Tensor::<4>::random([2, 5, h, w], Distribution::Normal(0.0, 1.0), &device)
                .require_grad()
        };
        let levels = [leaf(6, 7), leaf(3, 4), leaf(2, 2)];
        // The middle level is also used elsewhere, so its gradient is a sum.
        let run = |fast: bool| {
            let parts: Vec<Tensor<4>> = levels.iter().map(|l| l.clone() * 1.5).collect();
            let flat = if fast {
                flatten_levels(&parts).expect("applies on Flex")
            } else {
                let flat = parts.iter().map(|m| {
                    let [b, c, h, w] = m.dims();
                    m.clone().reshape([b, c, h * w])
                });
                Tensor::cat(flat.collect(), 2)
            };
            let wts = Tensor::<3>::from_data(
                TensorData::new(
                    (0..2 * 5 * 58)
                        .map(|i| (i % 11) as f32 - 5.0)
                        .collect::<Vec<_>>(),
                    [2, 5, 58],
                ),
                &device,
            );
            let loss = (flat.clone() * wts).sum() + parts[1].clone().sum();
            (flat.detach(), loss.backward())
        };
        let ((yf, gf), (yp, gp)) = (run(true), run(false));
        close("flatten", as4_3(yf), as4_3(yp));
        for (i, l) in levels.iter().enumerate() {
            close(
                &format!("flatten d level {i}"),
                l.grad(&gf).unwrap(),
                l.grad(&gp).unwrap(),
            );
        }
    }

    fn as4_3(t: Tensor<3>) -> Tensor<4> {
        let [a, b, c] = t.dims();
        t.reshape([1, a, b, c])
    }

    /// Inference (validation, `eval`) takes the same pools on plain Flex.
    #[test]
    fn pools_match_burn_on_plain_flex() {
        use burn::tensor::module::{avg_pool2d, max_pool2d};
        use burn::tensor::ops::{AvgPoolOptions, MaxPoolOptions};
        let device = Device::flex();
        let x = Tensor::<4>::random([2, 6, 9, 8], Distribution::Normal(0.0, 1.0), &device);
        let half = x.clone().narrow(1, 3, 3);
        let fast = max_pool(&half, Window { k: 3, stride: 2 }).expect("applies on plain Flex");
        let options = MaxPoolOptions::new([3, 3])
            .with_stride([2, 2])
            .with_padding([1, 1]);
        close("max_pool plain", fast, max_pool2d(half, options));
        let fast = avg_pool_2x2_s1(&x).expect("applies on plain Flex");
        let plain = avg_pool2d(x, AvgPoolOptions::new([2, 2]).with_stride([1, 1]));
        close("smooth plain", fast, plain);
    }

    #[test]
    fn max_pool_keeps_the_first_tie_and_lets_nan_win() {
        use std::mem::MaybeUninit;
        let window = Window { k: 3, stride: 1 };
        let (inf, nan) = (f32::NEG_INFINITY, f32::NAN);
        // 2×3 plane: a tie of 5s (positions 1 and 3), −∞ alone in a window's corner, a NaN.
        let p = [inf, 5.0, inf, 5.0, inf, nan];
        let mut out = [MaybeUninit::new(0f32); 6];
        let mut at = [MaybeUninit::new(0u32); 6];
        max_pool::pool_plane(&p, [2, 3], window, &mut out, &mut at);
        // SAFETY: pool_plane wrote every element (they also started initialised).
        let (out, at) = unsafe { (out.map(|v| v.assume_init()), at.map(|v| v.assume_init())) };
        // Outputs whose window holds position 5 take the NaN; the others the first 5.
        assert_eq!([out[0], out[3]], [5.0, 5.0]);
        assert!([1, 2, 4, 5].iter().all(|&i| out[i].is_nan()), "{out:?}");
        assert_eq!(at, [1, 5, 5, 1, 5, 5]);
    }

    #[test]
    fn channel_concatenation_matches_burn_on_views_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::random([3, 6, 5, 7], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let t = Tensor::<4>::random([3, 2, 7, 5], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        // chunk's halves are channel views, the swapped tensor is not a row view at all; the
        // last part gets a second consumer so its gradient is a sum. Each run builds its own
        // graph (Burn's tape is consumed by one backward).
        let wts = Tensor::<4>::random([3, 8, 5, 7], Distribution::Uniform(-1.0, 1.0), &device);
        let run = |fast: bool| {
            let halves = (x.clone() * 2.0).chunk(2, 1);
            let parts = vec![
                halves[1].clone(),
                t.clone().swap_dims(2, 3),
                halves[0].clone(),
            ];
            let y = if fast {
                cat_channels(&parts).expect("fast path applies on Autodiff<Flex>")
            } else {
                Tensor::cat(parts, 1)
            };
            let grads = ((y.clone() * wts.clone()).sum() + halves[0].clone().sum()).backward();
            (y.detach(), grads)
        };
        let ((fast, gf), (plain, gp)) = (run(true), run(false));
        close("cat", fast, plain);
        close("cat dx", x.grad(&gf).unwrap(), x.grad(&gp).unwrap());
        close("cat dt", t.grad(&gf).unwrap(), t.grad(&gp).unwrap());

        let plain_flex = Tensor::<4>::random([2, 4, 3, 3], Distribution::Default, &Device::flex());
        let views = plain_flex.clone().chunk(2, 1);
        close(
            "cat on plain Flex",
            cat_channels(&[views[1].clone(), views[0].clone()]).expect("plain Flex"),
            Tensor::cat(vec![views[1].clone(), views[0].clone()], 1),
        );
        let other = Tensor::<4>::zeros([2, 4, 3, 2], &Device::flex());
        assert!(
            cat_channels(&[plain_flex, other]).is_none(),
            "parts of different widths are left to Burn"
        );
    }

    /// `conv(x) + b` both ways (the head's 1×1 output conv, and a 3×3 stride-2 one on a channel
    /// slice), comparing the output and the gradients of x, W and b.
    fn check_conv_bias(c_in: usize, c_out: usize, k: usize, s: usize, strided_input: bool) {
        let device = Device::flex().autodiff();
        let p = k / 2;
        let padding = if p == 0 {
            PaddingConfig2d::Valid
        } else {
            PaddingConfig2d::Explicit(p, p, p, p)
        };
        let conv = Conv2dConfig::new([c_in, c_out], [k, k])
            .with_stride([s, s])
            .with_padding(padding)
            .init(&device);
        let x_full = input_leaf(c_in, [9, 8], strided_input, &device);
        let view = || input_view(&x_full, c_in, strided_input);
        let bias = conv.bias.as_ref().expect("biased").val();
        let spec = ConvSpec {
            stride: s,
            padding: p,
        };
        let fast = conv_bias(&view(), &conv.weight.val(), &bias, spec)
            .expect("fast path applies on Autodiff<Flex>");
        let plain = conv.forward(view());
        let wts = Tensor::<4>::random(plain.dims(), Distribution::Uniform(-1.0, 1.0), &device);
        let gf = (fast.clone() * wts.clone()).sum().backward();
        let gp = (plain.clone() * wts).sum().backward();
        close("output", fast.detach(), plain.detach());
        close("dx", x_full.grad(&gf).unwrap(), x_full.grad(&gp).unwrap());
        let dw = |g| conv.weight.val().grad(g).unwrap();
        close("dW", dw(&gf), dw(&gp));
        close(
            "db",
            as4(bias.grad(&gf).unwrap()),
            as4(bias.grad(&gp).unwrap()),
        );
    }

    #[test]
    fn conv_with_bias_matches_burn_forward_and_gradients() {
        check_conv_bias(6, 5, 1, 1, false);
        check_conv_bias(4, 3, 3, 2, true);
    }

    #[test]
    fn nearest_upsampling_matches_burn_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::random([2, 3, 4, 5], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let wts = Tensor::<4>::random([2, 3, 8, 10], Distribution::Uniform(-1.0, 1.0), &device);
        let fast = upsample_nearest2(&x).expect("fast path applies on Autodiff<Flex>");
        let plain = x
            .clone()
            .reshape([2, 3, 4, 1, 5, 1])
            .expand([2, 3, 4, 2, 5, 2])
            .reshape([2, 3, 8, 10]);
        close_with_grad("upsample", &x, fast, plain, wts);
    }

    #[test]
    fn silu_on_plain_flex_matches_burn() {
        let device = Device::flex();
        let x = Tensor::<4>::random([2, 3, 7, 9], Distribution::Normal(0.0, 3.0), &device);
        let fast = silu(&x).expect("the inference pass applies on plain Flex");
        close("silu", fast, activation::silu(x));
    }

    #[test]
    fn plain_devices_are_left_to_burn() {
        let device = Device::flex();
        let x = Tensor::<4>::ones([1, 2, 4, 4], &device);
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
