//! Nearest-neighbour 2× upsampling (`nn.Upsample(scale_factor=2)`) as one autodiff operation on
//! `Autodiff<Flex>`, and the same pass on plain Flex: every input row written twice, each value
//! twice, planes in parallel; the backward sums each 2×2 block of the output gradient.
//!
//! Why: Burn's broadcast form (reshape, expand, reshape) materialises the expanded view with a
//! strided copy on the calling thread, and its backward is a generic reduction.

use std::mem::MaybeUninit;

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::buffer::par_written;
use super::flex::{contiguous, dims4, slice};
use super::node::one_input_node;

/// `out[y][x] = x[⌊y/2⌋][⌊x/2⌋]` as one node when `x` is `f32` on Flex (with or without
/// autodiff); `None` otherwise.
///
/// # Shapes
/// `[N, C, H, W]` → `[N, C, 2H, 2W]`.
pub fn upsample_nearest2(x: &Tensor<4>) -> Option<Tensor<4>> {
    one_input_node(x, UpsampleOp, forward, |input| dims4(&input))
}

fn forward(input: &FlexTensor) -> FlexTensor {
    let [n, c, h, w] = dims4(input);
    let xs = slice(input);
    let plane = 4 * h * w;
    let run = |i: usize, o: &mut [MaybeUninit<f32>]| up_plane(&xs[i * h * w..][..h * w], w, o);
    // SAFETY: `up_plane` writes all of its output plane.
    let out = unsafe { par_written(n * c * plane, plane, true, run) };
    FlexTensor::from_data(TensorData::new(out, [n, c, 2 * h, 2 * w]))
}

/// One plane, `p` (`h × w`) → all of `out` (`2h × 2w`).
fn up_plane(p: &[f32], w: usize, out: &mut [MaybeUninit<f32>]) {
    assert_eq!(out.len(), 4 * p.len(), "up_plane: lengths");
    for (row, pair) in p.chunks_exact(w).zip(out.chunks_exact_mut(4 * w)) {
        let (top, bottom) = pair.split_at_mut(2 * w);
        for (o, &v) in top.chunks_exact_mut(2).zip(row) {
            o[0].write(v);
            o[1].write(v);
        }
        bottom.copy_from_slice(top);
    }
}

/// The adjoint of [`up_plane`]: `g` (`2h × 2w`) → all of `dx` (`h × w`).
fn down_plane(g: &[f32], w: usize, dx: &mut [MaybeUninit<f32>]) {
    assert_eq!(g.len(), 4 * dx.len(), "down_plane: lengths");
    for (d, pair) in dx.chunks_exact_mut(w).zip(g.chunks_exact(4 * w)) {
        let (top, bottom) = pair.split_at(2 * w);
        for ((o, t), b) in d
            .iter_mut()
            .zip(top.chunks_exact(2))
            .zip(bottom.chunks_exact(2))
        {
            o.write((t[0] + t[1]) + (b[0] + b[1]));
        }
    }
}

#[derive(Debug)]
struct UpsampleOp;

impl Backward<Flex, 1> for UpsampleOp {
    /// The input's `[N, C, H, W]`.
    type State = [usize; 4];

    fn backward(self, ops: Ops<[usize; 4], 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let g = contiguous(grads.consume::<Flex>(&ops.node));
        let Some(node) = node_x else { return };
        let [n, c, h, w] = ops.state;
        let gs = slice(&g);
        let run = |i: usize, d: &mut [MaybeUninit<f32>]| {
            down_plane(&gs[i * 4 * h * w..][..4 * h * w], w, d)
        };
        // SAFETY: `down_plane` writes all of its output plane.
        let dx = unsafe { par_written(n * c * h * w, h * w, true, run) };
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(dx, [n, c, h, w])),
        );
    }
}
