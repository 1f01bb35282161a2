//! SiLU as one autodiff operation on `Autodiff<Flex>`: vectorised, multi-threaded forward and a
//! fused backward (`dx = dz · s · (1 + x·(1 − s))`), instead of Burn's `x · sigmoid(x)` (a
//! scalar single-threaded `exp` loop, a multiply node, and the sigmoid recomputed in the
//! backward). Used where the activation is not fused into [`super::conv_bn_act`]: after the sum
//! of RepConvN's two branches.

use std::mem::MaybeUninit;

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::buffer::par_written;
use super::flex::{contiguous, slice};
use super::kernels;
use super::node::one_input_node;

/// Elements per parallel work item: large enough to amortise scheduling, small enough to split
/// a feature map across both cores.
const CHUNK: usize = 1 << 14;

/// `x · sigmoid(x)` as one node when `x` lives on `Autodiff<Flex>` in `f32`, or the same
/// vectorised pass on plain `Flex` (inference); `None` otherwise.
pub fn silu<const D: usize>(x: &Tensor<D>) -> Option<Tensor<D>> {
    one_input_node(x, SiluOp, forward, |input| input)
}

/// `silu` of a contiguous tensor, chunks in parallel.
fn forward(input: &FlexTensor) -> FlexTensor {
    let xs = slice(input);
    let run =
        |i: usize, o: &mut [MaybeUninit<f32>]| kernels::silu_slice(&xs[i * CHUNK..][..o.len()], o);
    // SAFETY: `silu_slice` writes all of its output.
    let z = unsafe { par_written(xs.len(), CHUNK, true, run) };
    FlexTensor::from_data(TensorData::new(z, input.layout().shape().clone()))
}

#[derive(Debug)]
struct SiluOp;

impl Backward<Flex, 1> for SiluOp {
    type State = FlexTensor;

    fn backward(
        self,
        ops: Ops<FlexTensor, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x] = ops.parents;
        let dz = contiguous(grads.consume::<Flex>(&ops.node));
        let Some(node) = node_x else { return };
        let x = ops.state;
        let (xs, gs) = (slice(&x), slice(&dz));
        let run = |i: usize, o: &mut [MaybeUninit<f32>]| {
            let at = i * CHUNK..i * CHUNK + o.len();
            kernels::silu_backward_slice(&xs[at.clone()], &gs[at], o)
        };
        // SAFETY: `silu_backward_slice` writes all of its output.
        let dx = unsafe { par_written(xs.len(), CHUNK, true, run) };
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(dx, x.layout().shape().clone())),
        );
    }
}
