//! One-input operations in Burn's graph: the shared wrapper of [`super::silu`],
//! [`super::upsample_nearest2`], [`super::avg_pool_2x2_s1`] and [`super::max_pool`].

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
    one_input_node_with(x, op, contiguous, forward, state)
}

/// [`one_input_node`] with `prepare` instead of `contiguous` making the input's layout one that
/// `forward` reads.
pub(crate) fn one_input_node_with<const D: usize, O: Backward<Flex, 1>>(
    x: &Tensor<D>,
    op: O,
    prepare: fn(FlexTensor) -> FlexTensor,
    forward: impl FnOnce(&FlexTensor) -> FlexTensor,
    state: impl FnOnce(FlexTensor) -> O::State,
) -> Option<Tensor<D>> {
    if x.dtype() != burn::tensor::DType::F32 {
        return None;
    }
    if !x.device().is_autodiff() {
        let input = prepare(x.clone().try_into_primitive::<Flex>().ok()?);
        return Some(Tensor::from_primitive::<Flex>(forward(&input)));
    }
    let x = x.clone().try_into_primitive::<Autodiff<Flex>>().ok()?;
    let input = prepare(x.primitive().clone());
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
