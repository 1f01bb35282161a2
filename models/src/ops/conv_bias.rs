//! A convolution with a bias and no activation (the detection head's output convs) as one
//! autodiff operation on `Autodiff<Flex>`, with a hand-written backward.
//!
//! Burn's graph for `Conv2d` with a bias goes through Flex's convolution, its transposed
//! convolution for the input gradient and the generic weight-gradient fallback, each run on the
//! calling thread for the head's small maps while the pool waits. Here the forward and both
//! gradients are [`conv_bn_act`](super::conv_bn_act)'s GEMMs, and the bias gradient is
//! `db[o] = Σₙ Σₚ dY[n, o, p]`, summed per channel in image order.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use rayon::prelude::*;

use super::conv_bn_act::{ConvSpec, convolve, geometry, register_conv_grads};
use super::flex::{contiguous, dims4, slice, to_vec};
use super::kernels::{self, Act, Affine, ConvGeom, Nchw};

type Ad = Autodiff<Flex>;

/// `conv(x, weight) + bias` as one graph node, when the tensors live on `Autodiff<Flex>`
/// (without gradient checkpointing) in `f32` and the convolution is ungrouped. Otherwise returns
/// `None` and the caller takes the plain Burn path.
pub fn conv_bias(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    bias: &Tensor<1>,
    spec: ConvSpec,
) -> Option<Tensor<4>> {
    let (geom, c_out) = geometry(x, weight, spec)?;
    let x = x.clone().try_into_primitive::<Ad>().ok()?;
    let weight = weight.clone().try_into_primitive::<Ad>().ok()?;
    let bias = bias.clone().try_into_primitive::<Ad>().ok()?;
    let (x_in, y) = convolve(x.primitive(), weight.primitive(), geom, c_out);
    let [n, _, ho, wo] = dims4(&y);
    let shape = Nchw::of(dims4(&y));
    let affine = Affine::bias(to_vec(bias.primitive()));
    let z = kernels::bn_act_forward(slice(&y), shape, &affine, Act::Identity);
    drop(y);
    let y = FlexTensor::from_data(TensorData::new(z, [n, c_out, ho, wo]));
    let state = State {
        x: x_in,
        weight: weight.primitive().clone(),
        geom,
    };
    let out = match ConvBiasOp
        .prepare::<NoCheckpointing>([x.node(), weight.node(), bias.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(state, y),
        OpsKind::UnTracked(prep) => prep.finish(y),
    };
    Some(Tensor::from_primitive::<Ad>(out))
}

/// `db[o] = Σₙ Σₚ dY[n, o, p]`: each channel's runs summed in image order.
fn bias_grad(dy: &[f32], shape: Nchw) -> Vec<f32> {
    (0..shape.c)
        .into_par_iter()
        .map(|o| kernels::channel_sum(dy, shape, o) as f32)
        .collect()
}

#[derive(Debug)]
struct ConvBiasOp;

#[derive(Debug, Clone)]
struct State {
    x: FlexTensor,
    weight: FlexTensor,
    geom: ConvGeom,
}

impl Backward<Flex, 3> for ConvBiasOp {
    type State = State;

    fn backward(self, ops: Ops<State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy = contiguous(grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        if let Some(node) = node_b {
            let shape = Nchw::of(dims4(&dy));
            let db = bias_grad(slice(&dy), shape);
            grads.register::<Flex>(
                node.id,
                FlexTensor::from_data(TensorData::new(db, [shape.c])),
            );
        }
        let nodes = [node_x.map(|n| n.id), node_w.map(|n| n.id)];
        register_conv_grads(grads, nodes, (&s.x, &s.weight), &dy, s.geom);
    }
}
