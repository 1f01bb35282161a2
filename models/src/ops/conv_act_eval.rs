//! A `Conv` block in inference mode on plain `Flex` (validation, `eval`): the training path's
//! GEMM convolution and one vectorised per-channel pass for the BatchNorm's running statistics
//! (or a fused convolution's bias) and SiLU. Burn's own chain for it is a convolution, a
//! BatchNorm from broadcast ops and a sigmoid through a scalar single-threaded libm `exp`;
//! validation took a fifth of a training epoch that way.

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::conv_bn_act::{ConvSpec, conv_forward, geometry};
use super::flex::{as_image_blocks, dims4, slice, to_vec};
use super::kernels::{self, Act, Affine, Nchw};

/// The per-channel affine map after the convolution.
#[derive(Debug, Clone, Copy)]
pub enum EvalAffine<'a> {
    /// BatchNorm in inference mode: `γ · (y − running_mean) / √(running_var + ε) + β`.
    BatchNorm {
        /// `γ`.
        gamma: &'a Tensor<1>,
        /// `β`.
        beta: &'a Tensor<1>,
        /// Running mean.
        mean: &'a Tensor<1>,
        /// Running (unbiased) variance.
        var: &'a Tensor<1>,
        /// ε.
        epsilon: f64,
    },
    /// A fused convolution's bias: `y + b`.
    Bias(&'a Tensor<1>),
}

/// `act(affine(conv(x, weight)))` when `x` lives on plain `Flex` (no autodiff) in `f32` and the
/// convolution is ungrouped with a square kernel; `None` otherwise (the caller takes Burn's ops).
pub fn conv_affine_act(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    affine: EvalAffine<'_>,
    spec: ConvSpec,
    act: Act,
) -> Option<Tensor<4>> {
    if x.device().is_autodiff() {
        return None;
    }
    let (geom, c_out) = geometry(x, weight, spec)?;
    let x = as_image_blocks(x.clone().try_into_primitive::<Flex>().ok()?);
    let w = weight.clone().try_into_primitive::<Flex>().ok()?;
    let y = conv_forward(&x, &w, geom, c_out);
    let [n, _, ho, wo] = dims4(&y);
    let affine = match affine {
        EvalAffine::BatchNorm {
            gamma,
            beta,
            mean,
            var,
            epsilon,
        } => Affine::new(host(mean)?, &host(var)?, host(gamma)?, host(beta)?, epsilon),
        EvalAffine::Bias(bias) => Affine::bias(host(bias)?),
    };
    let ys = slice(&y);
    let shape = Nchw::of(dims4(&y));
    let z = kernels::bn_act_forward(ys, shape, &affine, act);
    Some(Tensor::from_primitive::<Flex>(FlexTensor::from_data(
        TensorData::new(z, [n, c_out, ho, wo]),
    )))
}

/// A per-channel vector on the host, `None` unless it is an `f32` Flex tensor.
fn host(t: &Tensor<1>) -> Option<Vec<f32>> {
    if t.dtype() != burn::tensor::DType::F32 {
        return None;
    }
    Some(to_vec(&t.clone().try_into_primitive::<Flex>().ok()?))
}
