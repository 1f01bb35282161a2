//! The 2×2 stride-1 average pool of AConv / ADown (`avg_pool2d(x, 2, 1, 0)`, H → H − 1) as one
//! autodiff operation on `Autodiff<Flex>`, and the same pass on plain Flex: each output row is
//! the mean of two neighbouring input rows and columns, a branch-free loop that vectorises,
//! planes in parallel; the backward adds a quarter of each output gradient onto its four inputs.
//! Flex's generic pooling (a 3-D window loop, forward and backward) was 5–7 % of a yolov9-t
//! training step, and in validation 4–5 % of the epoch.

use std::mem::MaybeUninit;

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::buffer::{par_buffer, par_written};
use super::flex::{contiguous, dims4, slice};
use super::node::one_input_node;

/// `avg_pool2d(x, kernel 2, stride 1, no padding)` as one node when `x` is `f32` on Flex (with
/// or without autodiff) and at least 2×2; `None` otherwise.
///
/// # Shapes
/// `[N, C, H, W]` → `[N, C, H − 1, W − 1]`.
pub fn avg_pool_2x2_s1(x: &Tensor<4>) -> Option<Tensor<4>> {
    let [_, _, h, w] = x.dims();
    if h < 2 || w < 2 {
        return None;
    }
    one_input_node(x, SmoothOp, forward, |input| dims4(&input))
}

fn forward(input: &FlexTensor) -> FlexTensor {
    let [n, c, h, w] = dims4(input);
    let xs = slice(input);
    let run =
        |i: usize, o: &mut [MaybeUninit<f32>]| forward_plane(&xs[i * h * w..][..h * w], h, w, o);
    let plane = (h - 1) * (w - 1);
    // SAFETY: `forward_plane` writes all of its output plane.
    let out = unsafe { par_written(n * c * plane, plane, true, run) };
    FlexTensor::from_data(TensorData::new(out, [n, c, h - 1, w - 1]))
}

/// One plane: `out[y][x] = ((p[y][x] + p[y][x+1]) + (p[y+1][x] + p[y+1][x+1])) · ¼`, writing
/// all of `out` (`(h−1) × (w−1)`).
pub fn forward_plane(p: &[f32], h: usize, w: usize, out: &mut [MaybeUninit<f32>]) {
    assert!(
        p.len() == h * w && out.len() == (h - 1) * (w - 1),
        "forward_plane: lengths"
    );
    for y in 0..h - 1 {
        let (r0, r1) = (&p[y * w..][..w], &p[(y + 1) * w..][..w]);
        let o = &mut out[y * (w - 1)..][..w - 1];
        for x in 0..w - 1 {
            o[x].write(((r0[x] + r0[x + 1]) + (r1[x] + r1[x + 1])) * 0.25);
        }
    }
}

/// The adjoint of [`forward_plane`]: adds onto `dx` (`h × w`, passed zeroed) from `g`
/// (`(h−1) × (w−1)`).
pub fn backward_plane(g: &[f32], h: usize, w: usize, dx: &mut [f32]) {
    for y in 0..h - 1 {
        let gr = &g[y * (w - 1)..][..w - 1];
        for dy in 0..2 {
            let row = &mut dx[(y + dy) * w..][..w];
            for (d, &v) in row[..w - 1].iter_mut().zip(gr) {
                *d += v * 0.25;
            }
            for (d, &v) in row[1..].iter_mut().zip(gr) {
                *d += v * 0.25;
            }
        }
    }
}

#[derive(Debug)]
struct SmoothOp;

impl Backward<Flex, 1> for SmoothOp {
    type State = [usize; 4];

    fn backward(
        self,
        ops: Ops<[usize; 4], 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x] = ops.parents;
        let g = contiguous(grads.consume::<Flex>(&ops.node));
        let Some(node) = node_x else { return };
        let [n, c, h, w] = ops.state;
        let gs = slice(&g);
        let plane = (h - 1) * (w - 1);
        let dx = par_buffer(n * c * h * w, h * w, true, |i, d| {
            backward_plane(&gs[i * plane..][..plane], h, w, d)
        });
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(dx, [n, c, h, w])),
        );
    }
}
