//! Convolution + training-mode BatchNorm + activation as **one** autodiff operation on
//! `Autodiff<Flex>`, with a hand-written backward.
//!
//! Burn's own graph for `silu(bn(conv(x)))` has a conv node, a BatchNorm node built from
//! generic swap/reduce/broadcast ops, a sigmoid node (scalar single-threaded `exp`, run again in
//! the backward) and a multiply node; its weight gradient goes through Burn's generic fallback,
//! a convolution of the batch-swapped input with the output gradient as kernel (30–40% of a
//! step, `shared/design/burn-vs-torch-cpu.md`). Here:
//!
//! - forward: Flex's native convolution, then one channel-parallel pass for the batch
//!   statistics and one fused normalise + SiLU pass ([`super::kernels`]);
//! - backward: one fused pass for `act'` and the BatchNorm gradient (γ, β and the conv output);
//!   the **input gradient** as a GEMM and a vectorised col2im, `dX = col2im(Wᵀ · dY)`, instead
//!   of Flex's transposed convolution (scalar scatter); the **weight gradient as a GEMM**,
//!   `dW = Σₙ dYₙ · colsₙᵀ`, instead of Burn's generic fallback. For a 1×1 stride-1 conv the
//!   columns are the input itself, so both are plain matrix products.
//!
//! Saved for the backward: the input, the weight and the conv output (all alive anyway in
//! Burn's graph) and four per-channel vectors.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{FloatTensorOps, ModuleOps};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::ops::ConvOptions;

use super::kernels::{self, Act, Affine, ConvGeom, Nchw};

type Ad = Autodiff<Flex>;

/// Output of [`conv_bn_act`]: the activation, and the batch statistics that the caller folds
/// into the BatchNorm's running estimates (detached, on the input's device).
#[derive(Debug)]
pub struct ConvBnActOutput {
    /// `act(BN(W ∗ x))`, `[N, c_out, H', W']`.
    pub output: Tensor<4>,
    /// Batch mean per output channel.
    pub mean: Tensor<1>,
    /// Biased batch variance per output channel.
    pub variance: Tensor<1>,
}

/// The convolution's hyper-parameters (square kernel from the weight, symmetric padding).
#[derive(Debug, Clone, Copy)]
pub struct ConvSpec {
    /// Stride.
    pub stride: usize,
    /// Padding on every side.
    pub padding: usize,
}

/// `act(BN_train(conv(x, weight)))` as one graph node, when the tensors live on `Autodiff<Flex>`
/// (without gradient checkpointing) in `f32` and the convolution is ungrouped. Otherwise returns
/// `None` and the caller takes the plain Burn path.
pub fn conv_bn_act(x: &Tensor<4>, weight: &Tensor<4>, gamma: &Tensor<1>, beta: &Tensor<1>, spec: ConvSpec, epsilon: f64, act: Act) -> Option<ConvBnActOutput> {
    let device = x.device();
    if x.dtype() != burn::tensor::DType::F32 || weight.dtype() != burn::tensor::DType::F32 {
        return None;
    }
    let [_, c_in, _, _] = x.dims();
    let [_, w_in, kh, kw] = weight.dims();
    if w_in != c_in || kh != kw {
        return None;
    }
    let x = x.clone().try_into_primitive::<Ad>().ok()?;
    let weight = weight.clone().try_into_primitive::<Ad>().ok()?;
    let gamma = gamma.clone().try_into_primitive::<Ad>().ok()?;
    let beta = beta.clone().try_into_primitive::<Ad>().ok()?;

    let options = ConvOptions::new([spec.stride; 2], [spec.padding; 2], [1, 1], 1);
    let x_in = contiguous(x.primitive().clone());
    let y = contiguous(Flex::conv2d(x_in.clone(), weight.primitive().clone(), None, options));
    let [n, c_out, ho, wo] = dims4(&y);
    let shape = Nchw { n, c: c_out, hw: ho * wo };
    let y_s = slice(&y);
    let (mean, var) = kernels::channel_stats(y_s, shape);
    let affine = Affine::new(mean.clone(), &var, to_vec(gamma.primitive()), to_vec(beta.primitive()), epsilon);
    let mut z = vec![0f32; y_s.len()];
    kernels::bn_act_forward(y_s, shape, &affine, act, &mut z);
    let z = FlexTensor::from_data(TensorData::new(z, [n, c_out, ho, wo]));

    let geom = ConvGeom { c: c_in, h: dims4(&x_in)[2], w: dims4(&x_in)[3], k: kh, s: spec.stride, p: spec.padding };
    let state = State { x: x_in, weight: weight.primitive().clone(), y, affine, act, geom };
    let out = match ConvBnActOp.prepare::<NoCheckpointing>([x.node(), weight.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish(state, z),
        OpsKind::UnTracked(prep) => prep.finish(z),
    };
    Some(ConvBnActOutput {
        output: Tensor::from_primitive::<Ad>(out),
        mean: Tensor::from_data(TensorData::new(mean, [c_out]), &device),
        variance: Tensor::from_data(TensorData::new(var, [c_out]), &device),
    })
}

#[derive(Debug)]
struct ConvBnActOp;

#[derive(Debug, Clone)]
struct State {
    x: FlexTensor,
    weight: FlexTensor,
    y: FlexTensor,
    affine: Affine,
    act: Act,
    geom: ConvGeom,
}

impl Backward<Flex, 4> for ConvBnActOp {
    type State = State;

    fn backward(self, ops: Ops<State, 4>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_gamma, node_beta] = ops.parents;
        let dz = contiguous(grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let [n, c_out, ho, wo] = dims4(&s.y);
        let shape = Nchw { n, c: c_out, hw: ho * wo };
        let mut dy = vec![0f32; shape.n * shape.c * shape.hw];
        let (dgamma, dbeta) = kernels::bn_act_backward(slice(&s.y), slice(&dz), shape, &s.affine, s.act, &mut dy);
        drop(dz);
        let dy = FlexTensor::from_data(TensorData::new(dy, [n, c_out, ho, wo]));
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dgamma, [c_out])));
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dbeta, [c_out])));
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, weight_grad(&s.x, &dy, s.geom, c_out));
        }
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, input_grad(&s.weight, &dy, s.geom, n, c_out));
        }
    }
}

/// `dW[o, (c·k + ky)·k + kx] = Σₙ Σₚ dY[n, o, p] · cols[n, (c·k + ky)·k + kx, p]`: one batched GEMM
/// over the images, then a sum over the batch.
pub(crate) fn weight_grad(x: &FlexTensor, dy: &FlexTensor, g: ConvGeom, c_out: usize) -> FlexTensor {
    let n = dims4(x)[0];
    let (ho, wo) = g.out_hw();
    let ckk = g.c * g.k * g.k;
    let cols = if g.k == 1 && g.s == 1 && g.p == 0 {
        Flex::float_reshape(x.clone(), [n, g.c, ho * wo].into())
    } else {
        let per_image = g.c * g.h * g.w;
        let xs = slice(x);
        let mut cols = vec![0f32; n * ckk * ho * wo];
        for (b, out) in cols.chunks_mut(ckk * ho * wo).enumerate() {
            kernels::im2col_t(&xs[b * per_image..][..per_image], g, out);
        }
        FlexTensor::from_data(TensorData::new(cols, [n, ckk, ho * wo]))
    };
    let dy = Flex::float_reshape(dy.clone(), [n, c_out, ho * wo].into());
    let per_image = Flex::float_matmul(dy, Flex::float_swap_dims(cols, 1, 2));
    let summed = Flex::float_sum_dim(per_image, 0);
    Flex::float_reshape(summed, [c_out, g.c, g.k, g.k].into())
}

/// `dX = col2im(Wᵀ · dY)`: one GEMM broadcast over the images, then the scatter-add of the
/// columns back onto the input planes (for a 1×1 stride-1 conv the product is `dX` itself).
/// Replaces Flex's transposed convolution, whose scatter is a scalar generic loop.
pub(crate) fn input_grad(weight: &FlexTensor, dy: &FlexTensor, g: ConvGeom, n: usize, c_out: usize) -> FlexTensor {
    let (ho, wo) = g.out_hw();
    let ckk = g.c * g.k * g.k;
    let wt = Flex::float_swap_dims(Flex::float_reshape(weight.clone(), [1, c_out, ckk].into()), 1, 2);
    let dy = Flex::float_reshape(dy.clone(), [n, c_out, ho * wo].into());
    let dcols = Flex::float_matmul(wt, dy);
    if g.k == 1 && g.s == 1 && g.p == 0 {
        return Flex::float_reshape(dcols, [n, g.c, g.h, g.w].into());
    }
    let dcols = contiguous(dcols);
    let mut dx = vec![0f32; n * g.c * g.h * g.w];
    kernels::col2im_t(slice(&dcols), g, &mut dx);
    FlexTensor::from_data(TensorData::new(dx, [n, g.c, g.h, g.w]))
}

pub(crate) fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() { t } else { t.to_contiguous() }
}

pub(crate) fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("contiguous f32 tensor")
}

fn to_vec(t: &FlexTensor) -> Vec<f32> {
    contiguous(t.clone()).as_slice::<f32>().expect("contiguous f32 tensor").to_vec()
}

pub(crate) fn dims4(t: &FlexTensor) -> [usize; 4] {
    let s = t.layout().shape();
    [s[0], s[1], s[2], s[3]]
}
