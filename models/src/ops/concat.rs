//! Concatenation along the channels (`torch.cat(xs, 1)`) as one autodiff operation on
//! `Autodiff<Flex>`, and the same copy on plain Flex: image by image on the pool, reading
//! channel-slice views (`chunk`'s halves) in place. The backward hands each part its channels
//! of the output gradient as a contiguous tensor, also copied on the pool.
//!
//! Why: Burn's `cat` copies on the calling thread, and its backward gives each part a strided
//! view that the next operation copies again on that thread; at 640 px the concatenations of
//! ELAN blocks were a fifth of the trainer's single-threaded time (`perf`, issue 23).

use std::mem::MaybeUninit;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;

use super::buffer::par_written;
use super::flex::{RowView, as_row_view};

type Ad = Autodiff<Flex>;

/// `cat(parts, 1)` when every part is an `f32` tensor on Flex (2 to 4 parts on `Autodiff<Flex>`)
/// and the parts agree on every dimension but the channels; `None` otherwise (the caller takes
/// Burn's `cat`).
///
/// # Shapes
/// `[N, Cᵢ, H, W]` → `[N, ΣCᵢ, H, W]`.
pub fn cat_channels(parts: &[Tensor<4>]) -> Option<Tensor<4>> {
    let first = parts.first()?;
    let [n, _, h, w] = first.dims();
    let agree = parts.iter().all(|p| {
        let [pn, _, ph, pw] = p.dims();
        p.dtype() == burn::tensor::DType::F32 && [pn, ph, pw] == [n, h, w]
    });
    if !agree {
        return None;
    }
    if !first.device().is_autodiff() {
        let flex: Vec<FlexTensor> = parts
            .iter()
            .map(|p| p.clone().try_into_primitive::<Flex>().ok())
            .collect::<Option<_>>()?;
        return Some(Tensor::from_primitive::<Flex>(forward(&flex)));
    }
    match parts.len() {
        2 => tracked::<2>(parts),
        3 => tracked::<3>(parts),
        4 => tracked::<4>(parts),
        _ => None,
    }
}

fn tracked<const P: usize>(parts: &[Tensor<4>]) -> Option<Tensor<4>> {
    let ad: Vec<_> = parts
        .iter()
        .map(|p| p.clone().try_into_primitive::<Ad>().ok())
        .collect::<Option<_>>()?;
    let flex: Vec<FlexTensor> = ad.iter().map(|t| t.primitive().clone()).collect();
    let out = forward(&flex);
    let channels: [usize; P] = std::array::from_fn(|i| parts[i].dims()[1]);
    let nodes = std::array::from_fn(|i| ad[i].node());
    let out = match CatOp::<P>
        .prepare::<NoCheckpointing>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(channels, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Some(Tensor::from_primitive::<Ad>(out))
}

/// The concatenation, one image per work item.
fn forward(parts: &[FlexTensor]) -> FlexTensor {
    // Parts that are not row views (rare: transposed tensors) are made contiguous first.
    let owned: Vec<FlexTensor> = parts.iter().map(|p| as_row_view(p.clone())).collect();
    let views: Vec<RowView> = owned
        .iter()
        .map(|p| RowView::of(p).expect("row view of a contiguous f32 tensor"))
        .collect();
    let [n, _, h, w] = views[0].dims;
    let c_total: usize = views.iter().map(|v| v.dims[1]).sum();
    let image = c_total * h * w;
    let copy = |b: usize, out: &mut [MaybeUninit<f32>]| {
        let mut at = 0;
        for v in &views {
            let len = v.dims[1] * h * w;
            v.copy_channels(b, 0, &mut out[at..][..len]);
            at += len;
        }
    };
    // SAFETY: the parts' channels add up to the image, and `copy_channels` writes all of each.
    let data = unsafe { par_written(n * image, image, true, copy) };
    FlexTensor::from_data(TensorData::new(data, [n, c_total, h, w]))
}

#[derive(Debug)]
struct CatOp<const P: usize>;

impl<const P: usize> Backward<Flex, P> for CatOp<P> {
    /// Channels of each part.
    type State = [usize; P];

    fn backward(self, ops: Ops<[usize; P], P>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dz = grads.consume::<Flex>(&ops.node);
        let dz = as_row_view(dz);
        let view = RowView::of(&dz).expect("row view of a contiguous f32 tensor");
        let [n, _, h, w] = view.dims;
        let mut c0 = 0;
        for (parent, c) in ops.parents.into_iter().zip(ops.state) {
            if let Some(node) = parent {
                let image = c * h * w;
                let copy = |b: usize, out: &mut [MaybeUninit<f32>]| view.copy_channels(b, c0, out);
                // SAFETY: `copy_channels` writes all of its `c·h·w` output.
                let data = unsafe { par_written(n * image, image, true, copy) };
                grads.register::<Flex>(
                    node.id,
                    FlexTensor::from_data(TensorData::new(data, [n, c, h, w])),
                );
            }
            c0 += c;
        }
    }
}
