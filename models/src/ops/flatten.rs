//! The head's per-level maps laid end to end along the anchors (`cat([m.flatten(2) for m in
//! maps], 2)`) as one operation on Flex: image by image on the pool, with a backward that hands
//! each level its slice of the gradient as a contiguous tensor.
//!
//! Why: Burn's reshape + `cat` copies on the calling thread, and its backward gives each level a
//! strided view that the reshape's backward copies again there: with the channel split that
//! followed it, about 2 % of a training step on one thread.

use std::mem::MaybeUninit;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;

use super::buffer::par_written;
use super::flex::{RowView, as_row_view, contiguous, slice};

type Ad = Autodiff<Flex>;

/// `[N, C, Hᵢ, Wᵢ]` for each of three levels → `[N, C, Σ Hᵢ·Wᵢ]`, levels in order, each
/// row-major; when all are `f32` on Flex and agree on `N` and `C`; `None` otherwise.
pub fn flatten_levels(levels: &[Tensor<4>]) -> Option<Tensor<3>> {
    let [n, c, _, _] = levels.first()?.dims();
    let agree = levels.len() == 3
        && levels.iter().all(|l| {
            let [ln, lc, _, _] = l.dims();
            l.dtype() == burn::tensor::DType::F32 && [ln, lc] == [n, c]
        });
    if !agree {
        return None;
    }
    if !levels[0].device().is_autodiff() {
        let flex: Vec<FlexTensor> = levels
            .iter()
            .map(|l| l.clone().try_into_primitive::<Flex>().ok())
            .collect::<Option<_>>()?;
        return Some(Tensor::from_primitive::<Flex>(forward(&flex)));
    }
    let ad: Vec<_> = levels
        .iter()
        .map(|l| l.clone().try_into_primitive::<Ad>().ok())
        .collect::<Option<_>>()?;
    let flex: Vec<FlexTensor> = ad.iter().map(|t| t.primitive().clone()).collect();
    let out = forward(&flex);
    let nodes = std::array::from_fn(|i| ad[i].node());
    let dims: [[usize; 4]; 3] = std::array::from_fn(|i| levels[i].dims());
    let out = match FlattenOp
        .prepare::<NoCheckpointing>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(dims, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Some(Tensor::from_primitive::<Ad>(out))
}

/// The flattened levels, one image per work item.
fn forward(levels: &[FlexTensor]) -> FlexTensor {
    let owned: Vec<FlexTensor> = levels.iter().map(|l| as_row_view(l.clone())).collect();
    let views: Vec<RowView> = owned
        .iter()
        .map(|l| RowView::of(l).expect("row view of a contiguous f32 tensor"))
        .collect();
    let [n, c, _, _] = views[0].dims;
    let planes: Vec<usize> = views.iter().map(|v| v.dims[2] * v.dims[3]).collect();
    let a: usize = planes.iter().sum();
    let copy = |b: usize, out: &mut [MaybeUninit<f32>]| {
        for (ci, row) in out.chunks_exact_mut(a).enumerate() {
            let mut at = 0;
            for (v, &hw) in views.iter().zip(&planes) {
                v.copy_channels(b, ci, &mut row[at..][..hw]);
                at += hw;
            }
        }
    };
    // SAFETY: the levels' planes add up to each row, and `copy_channels` writes all of each.
    let data = unsafe { par_written(n * c * a, c * a, true, copy) };
    FlexTensor::from_data(TensorData::new(data, [n, c, a]))
}

#[derive(Debug)]
struct FlattenOp;

impl Backward<Flex, 3> for FlattenOp {
    /// Each level's `[N, C, H, W]`.
    type State = [[usize; 4]; 3];

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dz = contiguous(grads.consume::<Flex>(&ops.node));
        let g = slice(&dz);
        let a: usize = ops.state.iter().map(|d| d[2] * d[3]).sum();
        let mut at = 0;
        for (parent, [n, c, h, w]) in ops.parents.into_iter().zip(ops.state) {
            let hw = h * w;
            if let Some(node) = parent {
                let copy = |b: usize, out: &mut [MaybeUninit<f32>]| {
                    for (ci, plane) in out.chunks_exact_mut(hw).enumerate() {
                        plane.write_copy_of_slice(&g[(b * c + ci) * a + at..][..hw]);
                    }
                };
                // SAFETY: `copy` writes every plane of the image.
                let data = unsafe { par_written(n * c * hw, c * hw, true, copy) };
                grads.register::<Flex>(
                    node.id,
                    FlexTensor::from_data(TensorData::new(data, [n, c, h, w])),
                );
            }
            at += hw;
        }
    }
}
