//! Max pooling with a centred odd window (`max_pool2d(x, k, s, k/2)`: ADown's 3×3 stride 2,
//! SPPELAN's 5×5 stride 1) as one autodiff operation on `Autodiff<Flex>`, and the same pass on
//! plain Flex. Separable: a row pass takes each row's maximum over the window's columns, a column
//! pass the maximum of those over the window's rows, keeping the winner's position; the backward
//! adds each output gradient onto that position. Planes in parallel, channel slices read in place.
//!
//! Why: Flex's generic pooling (a 3-D window loop with a NaN test per element, forward and
//! backward) was about 5 % of a yolov9-t training step.

use std::cell::Cell;
use std::mem::MaybeUninit;

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::buffer::{par_buffer, par_written_pair};
use super::flex::{Images, as_image_blocks, contiguous, dims4, slice};
use super::node::one_input_node_with;

/// A square window of odd side `k`, `stride` apart, padded by `k / 2` (with −∞) on each side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// The window's side (odd).
    pub k: usize,
    /// The step between windows, in inputs.
    pub stride: usize,
}

impl Window {
    /// The output length along an axis of `n` inputs: `(n + 2·⌊k/2⌋ − k) / stride + 1`.
    pub fn out_len(self, n: usize) -> usize {
        (n + 2 * (self.k / 2) - self.k) / self.stride + 1
    }

    /// The inputs `[lo, hi)` of output `o` along an axis of `n` (never empty: the padding is
    /// at most half the window).
    fn span(self, o: usize, n: usize) -> (usize, usize) {
        let start = (o * self.stride) as isize - (self.k / 2) as isize;
        let lo = start.max(0) as usize;
        let hi = ((start + self.k as isize) as usize).min(n);
        (lo, hi)
    }
}

/// `max_pool2d(x, [k, k], [s, s], [k/2, k/2])` as one node when `x` is `f32` on Flex (with or
/// without autodiff), `k` is odd and `s ≥ 1`; `None` otherwise. Ties go to the first position in
/// row-major order and a NaN wins its window, as in PyTorch.
///
/// # Shapes
/// `[N, C, H, W]` → `[N, C, (H − 1)/s + 1, (W − 1)/s + 1]`.
pub fn max_pool(x: &Tensor<4>, window: Window) -> Option<Tensor<4>> {
    let [_, _, h, w] = x.dims();
    if window.k.is_multiple_of(2) || window.stride == 0 || u32::try_from(h * w).is_err() {
        return None;
    }
    // The forward's winner positions, handed to the backward's state.
    let winners = Cell::new(Vec::new());
    let forward = |input: &FlexTensor| {
        let (out, at) = forward(input, window);
        winners.set(at);
        out
    };
    let state = |input: FlexTensor| State {
        dims: dims4(&input),
        window,
        winners: winners.take(),
    };
    one_input_node_with(x, MaxPoolOp, as_image_blocks, forward, state)
}

/// The pooled tensor and, per output, the position of its winner within the input plane.
fn forward(input: &FlexTensor, window: Window) -> (FlexTensor, Vec<u32>) {
    let [n, c, h, w] = dims4(input);
    let images = Images::of(input).expect("as_image_blocks made image blocks");
    let (ho, wo) = (window.out_len(h), window.out_len(w));
    let (plane, len) = (ho * wo, n * c * ho * wo);
    let pool = |i: usize, o: &mut [MaybeUninit<f32>], a: &mut [MaybeUninit<u32>]| {
        let src = &images.image(i / c)[(i % c) * h * w..][..h * w];
        pool_plane(src, [h, w], window, o, a);
    };
    // SAFETY: `pool_plane` writes all of both of its pieces.
    let (out, at) = unsafe { par_written_pair([len, plane], [len, plane], pool) };
    let out = FlexTensor::from_data(TensorData::new(out, [n, c, ho, wo]));
    (out, at)
}

/// One plane `p` (`h × w`): writes all of `out` and `at` (`ho × wo`), the maxima and their
/// positions `y·w + x` in `p`.
pub fn pool_plane(
    p: &[f32],
    [h, w]: [usize; 2],
    window: Window,
    out: &mut [MaybeUninit<f32>],
    at: &mut [MaybeUninit<u32>],
) {
    let (ho, wo) = (window.out_len(h), window.out_len(w));
    assert!(
        p.len() == h * w && out.len() == ho * wo && at.len() == ho * wo,
        "pool_plane: lengths"
    );
    // Row pass: each input row's maximum over every output column's window, and its column.
    let mut row_max = vec![0f32; h * wo];
    let mut row_at = vec![0u32; h * wo];
    for y in 0..h {
        let row = &p[y * w..][..w];
        for ox in 0..wo {
            let (lo, hi) = window.span(ox, w);
            let (mut m, mut a) = (row[lo], lo);
            for (x, &v) in row.iter().enumerate().take(hi).skip(lo + 1) {
                if v > m || v.is_nan() {
                    (m, a) = (v, x);
                }
            }
            row_max[y * wo + ox] = m;
            row_at[y * wo + ox] = (y * w + a) as u32;
        }
    }
    // Column pass over the row maxima, rows in order so that ties keep the earlier row.
    let (mut m, mut best) = (vec![0f32; wo], vec![0u32; wo]);
    for oy in 0..ho {
        let (lo, hi) = window.span(oy, h);
        let (o, a) = (&mut out[oy * wo..][..wo], &mut at[oy * wo..][..wo]);
        m.copy_from_slice(&row_max[lo * wo..][..wo]);
        best.copy_from_slice(&row_at[lo * wo..][..wo]);
        for y in lo + 1..hi {
            let (vs, ps) = (&row_max[y * wo..][..wo], &row_at[y * wo..][..wo]);
            for x in 0..wo {
                if vs[x] > m[x] || vs[x].is_nan() {
                    (m[x], best[x]) = (vs[x], ps[x]);
                }
            }
        }
        for x in 0..wo {
            o[x].write(m[x]);
            a[x].write(best[x]);
        }
    }
}

#[derive(Debug)]
struct MaxPoolOp;

#[derive(Debug, Clone)]
struct State {
    /// The input's `[N, C, H, W]`.
    dims: [usize; 4],
    window: Window,
    winners: Vec<u32>,
}

impl Backward<Flex, 1> for MaxPoolOp {
    type State = State;

    fn backward(self, ops: Ops<State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let g = contiguous(grads.consume::<Flex>(&ops.node));
        let Some(node) = node_x else { return };
        let State {
            dims: [n, c, h, w],
            window,
            winners,
        } = ops.state;
        let plane = window.out_len(h) * window.out_len(w);
        let gs = slice(&g);
        let dx = par_buffer(n * c * h * w, h * w, true, |i, d| {
            let at = &winners[i * plane..][..plane];
            for (&v, &a) in gs[i * plane..][..plane].iter().zip(at) {
                d[a as usize] += v;
            }
        });
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(dx, [n, c, h, w])),
        );
    }
}
