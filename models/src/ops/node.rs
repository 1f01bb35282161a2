//! One-input operations in Burn's graph: the shared wrapper of [`super::silu`] and
//! [`super::upsample_nearest2`].

use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::ops::{Backward, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;

use super::flex::contiguous;

/// `forward` of `x`'s data (made contiguous) when `x` is `f32` on Flex. On `Autodiff<Flex>` the
/// result is a node of `op` whose backward gets `state(input)`; on plain Flex it is the bare
/// result. `None` for other dtypes and backends.
pub(crate) fn one_input_node<const D: usize, O: Backward<Flex, 1>>(
    x: &Tensor<D>,
    op: O,
    forward: impl FnOnce(&FlexTensor) -> FlexTensor,
    state: impl FnOnce(FlexTensor) -> O::State,
) -> Option<Tensor<D>> {
    if x.dtype() != burn::tensor::DType::F32 {
        return None;
    }
    if !x.device().is_autodiff() {
        let input = contiguous(x.clone().try_into_primitive::<Flex>().ok()?);
        return Some(Tensor::from_primitive::<Flex>(forward(&input)));
    }
    let x = x.clone().try_into_primitive::<Autodiff<Flex>>().ok()?;
    let input = contiguous(x.primitive().clone());
    let out = forward(&input);
    let node = match op
        .prepare::<NoCheckpointing>([x.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(state(input), out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Some(Tensor::from_primitive::<Autodiff<Flex>>(node))
}
