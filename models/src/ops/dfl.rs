//! The box decoder's expectation over the distribution bins (DFL, Li et al. 2020): per side of
//! each anchor, `E = Σ_k k · softmax(logits)_k`, as one operation on Flex with its backward
//! `dlogits_k = p_k · (k − E) · dE`; sides in parallel, anchors in vector lanes.
//!
//! Why: the loss decodes every anchor's box each step (8 × 64 × 2100 logits at 320 px), and
//! Burn's softmax composition (max, subtract, a scalar `exp`, sum, divide, then as many backward
//! passes) ran on one thread while the other waited: about 3 % of a training step.

use std::cell::Cell;
use std::mem::MaybeUninit;

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::buffer::{par_written, par_written_pair};
use super::flex::{Images, as_image_blocks, contiguous, dims4, slice};
use super::kernels;
use super::node::one_input_node_with;

/// `Σ_k k · softmax_k(logits[b, s·bins + k, i])` for every image `b`, side `s` and anchor `i`,
/// when `logits` is `f32` on Flex (with or without autodiff); `None` otherwise.
///
/// # Shapes
/// `[B, S·bins, A]` → `[B, S, A]`.
pub fn dfl_expectation(logits: &Tensor<3>, bins: usize) -> Option<Tensor<3>> {
    let [b, c, a] = logits.dims();
    if bins == 0 || c % bins != 0 || a == 0 {
        return None;
    }
    let sides = c / bins;
    // The softmax and the expectation, kept for the backward.
    let kept = Cell::new(None);
    let forward = |input: &FlexTensor| {
        let (e, p) = forward(input, bins);
        kept.set(Some((p, e.clone())));
        e
    };
    let state = |_input: FlexTensor| {
        let (p, e) = kept.take().expect("forward ran first");
        State {
            dims: [b, sides, bins, a],
            p,
            e,
        }
    };
    // A trailing unit axis makes the (possibly channel-sliced) input a 4-D image-block view.
    let x = logits.clone().reshape([b, c, a, 1]);
    let e = one_input_node_with(&x, DflOp, as_image_blocks, forward, state)?;
    Some(e.reshape([b, sides, a]))
}

/// `(E [B, S, A, 1], p [B·S·bins·A])` of `[B, S·bins, A, 1]` image blocks.
fn forward(input: &FlexTensor, bins: usize) -> (FlexTensor, Vec<f32>) {
    let [b, c, a, _] = dims4(input);
    let images = Images::of(input).expect("as_image_blocks made image blocks");
    let sides = c / bins;
    let side = |i: usize, p: &mut [MaybeUninit<f32>], e: &mut [MaybeUninit<f32>]| {
        let logits = &images.image(i / sides)[(i % sides) * bins * a..][..bins * a];
        kernels::dfl_forward_side(logits, bins, p, e);
    };
    // SAFETY: `dfl_forward_side` writes all of both of its pieces.
    let (p, e) = unsafe { par_written_pair([b * c * a, bins * a], [b * sides * a, a], side) };
    let e = FlexTensor::from_data(TensorData::new(e, [b, sides, a, 1]));
    (e, p)
}

#[derive(Debug)]
struct DflOp;

#[derive(Debug, Clone)]
struct State {
    /// `[B, S, bins, A]`.
    dims: [usize; 4],
    /// The forward's softmax, `[B, S, bins, A]`.
    p: Vec<f32>,
    /// The forward's output, `[B, S, A, 1]`.
    e: FlexTensor,
}

impl Backward<Flex, 1> for DflOp {
    type State = State;

    fn backward(self, ops: Ops<State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dz = contiguous(grads.consume::<Flex>(&ops.node));
        let Some(node) = node_x else { return };
        let State {
            dims: [b, sides, bins, a],
            p,
            e,
        } = ops.state;
        let (g, e) = (slice(&dz), slice(&e));
        let side = bins * a;
        let run = |i: usize, out: &mut [MaybeUninit<f32>]| {
            let at = i * a..(i + 1) * a;
            kernels::dfl_backward_side(&p[i * side..][..side], &e[at.clone()], &g[at], bins, out);
        };
        // SAFETY: `dfl_backward_side` writes all of its piece.
        let dl = unsafe { par_written(b * sides * side, side, true, run) };
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(dl, [b, sides * bins, a, 1])),
        );
    }
}
