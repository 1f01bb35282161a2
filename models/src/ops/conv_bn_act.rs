//! Convolution + training-mode BatchNorm + activation as **one** autodiff operation on
//! `Autodiff<Flex>`, with a hand-written backward.
//!
//! Burn's own graph for `silu(bn(conv(x)))` has a conv node, a BatchNorm node built from
//! generic swap/reduce/broadcast ops, a sigmoid node (scalar single-threaded `exp`, run again in
//! the backward) and a multiply node; its weight gradient goes through Burn's generic fallback,
//! a convolution of the batch-swapped input with the output gradient as kernel (30–40% of a
//! step, `shared/design/burn-vs-torch-cpu.md`). Here:
//!
//! - forward: the convolution as cache-blocked GEMMs ([`conv_forward`]), then one
//!   channel-parallel pass for the batch statistics and one fused normalise + SiLU pass
//!   ([`super::kernels`]);
//! - backward: one fused pass for `act'` and the BatchNorm gradient (γ, β and the conv output);
//!   the **input gradient** as cache-blocked GEMMs and a vectorised col2im, `dX = col2im(Wᵀ · dY)`,
//!   instead of Flex's transposed convolution; the **weight gradient as a GEMM**,
//!   `dW = Σₙ dYₙ · colsₙᵀ`, instead of Burn's generic fallback. For a 1×1 stride-1 conv the
//!   columns are the input itself, so both are plain matrix products.
//!
//! Saved for the backward: the input, the weight and the conv output (all alive anyway in
//! Burn's graph) and four per-channel vectors.

use std::mem::MaybeUninit;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use rayon::prelude::*;

use super::buffer::{as_uninit, max_leaf, par_buffer, par_written, with_scratch};
use super::flex::{Images, as_image_blocks, contiguous, dims4, slice, to_vec};
use super::kernels::{self, Act, Affine, ConvGeom, Nchw};

type Ad = Autodiff<Flex>;

/// Output of [`conv_bn_act`]: the activation, and the batch statistics that the caller folds
/// into the BatchNorm's running estimates (detached, on the input's device).
#[derive(Debug)]
pub struct ConvBnActOutput {
    /// `act(BN(W ∗ x))`, `[N, c_out, H', W']`.
    pub output: Tensor<4>,
    /// Batch mean per output channel.
    pub mean: Tensor<1>,
    /// Biased batch variance per output channel.
    pub variance: Tensor<1>,
}

/// The convolution's hyper-parameters (square kernel from the weight, symmetric padding).
#[derive(Debug, Clone, Copy)]
pub struct ConvSpec {
    /// Stride.
    pub stride: usize,
    /// Padding on every side.
    pub padding: usize,
}

/// `act(BN_train(conv(x, weight)))` as one graph node, when the tensors live on `Autodiff<Flex>`
/// (without gradient checkpointing) in `f32` and the convolution is ungrouped. Otherwise returns
/// `None` and the caller takes the plain Burn path.
pub fn conv_bn_act(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    gamma: &Tensor<1>,
    beta: &Tensor<1>,
    spec: ConvSpec,
    epsilon: f64,
    act: Act,
) -> Option<ConvBnActOutput> {
    let device = x.device();
    let (geom, c_out) = geometry(x, weight, spec)?;
    let x = x.clone().try_into_primitive::<Ad>().ok()?;
    let weight = weight.clone().try_into_primitive::<Ad>().ok()?;
    let gamma = gamma.clone().try_into_primitive::<Ad>().ok()?;
    let beta = beta.clone().try_into_primitive::<Ad>().ok()?;
    let (x_in, y) = convolve(x.primitive(), weight.primitive(), geom, c_out);
    let [n, _, ho, wo] = dims4(&y);
    let shape = Nchw::of(dims4(&y));
    let y_s = slice(&y);
    let (mean, var) = kernels::channel_stats(y_s, shape);
    let affine = Affine::new(
        mean.clone(),
        &var,
        to_vec(gamma.primitive()),
        to_vec(beta.primitive()),
        epsilon,
    );
    let z = kernels::bn_act_forward(y_s, shape, &affine, act);
    let z = FlexTensor::from_data(TensorData::new(z, [n, c_out, ho, wo]));

    let state = State {
        x: x_in,
        weight: weight.primitive().clone(),
        y,
        affine,
        act,
        geom,
    };
    let out = match ConvBnActOp
        .prepare::<NoCheckpointing>([x.node(), weight.node(), gamma.node(), beta.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(state, z),
        OpsKind::UnTracked(prep) => prep.finish(z),
    };
    Some(ConvBnActOutput {
        output: Tensor::from_primitive::<Ad>(out),
        mean: Tensor::from_data(TensorData::new(mean, [c_out]), &device),
        variance: Tensor::from_data(TensorData::new(var, [c_out]), &device),
    })
}

/// The start of both training ops: `x` as image blocks (kept for the backward) and
/// `y = W ∗ x`.
pub(crate) fn convolve(
    x: &FlexTensor,
    weight: &FlexTensor,
    geom: ConvGeom,
    c_out: usize,
) -> (FlexTensor, FlexTensor) {
    let x_in = as_image_blocks(x.clone());
    let y = conv_forward(&x_in, weight, geom, c_out);
    (x_in, y)
}

/// The convolution's geometry and output channels, when both tensors are `f32` and the weight
/// is a square kernel over all of `x`'s channels (ungrouped); `None` otherwise.
pub(crate) fn geometry(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    spec: ConvSpec,
) -> Option<(ConvGeom, usize)> {
    if x.dtype() != burn::tensor::DType::F32 || weight.dtype() != burn::tensor::DType::F32 {
        return None;
    }
    let [_, c_in, h, w] = x.dims();
    let [c_out, w_in, kh, kw] = weight.dims();
    if w_in != c_in || kh != kw {
        return None;
    }
    let geom = ConvGeom {
        c: c_in,
        h,
        w,
        k: kh,
        s: spec.stride,
        p: spec.padding,
    };
    Some((geom, c_out))
}

#[derive(Debug)]
struct ConvBnActOp;

#[derive(Debug, Clone)]
struct State {
    x: FlexTensor,
    weight: FlexTensor,
    y: FlexTensor,
    affine: Affine,
    act: Act,
    geom: ConvGeom,
}

impl Backward<Flex, 4> for ConvBnActOp {
    type State = State;

    fn backward(self, ops: Ops<State, 4>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_gamma, node_beta] = ops.parents;
        let dz = contiguous(grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let [n, c_out, ho, wo] = dims4(&s.y);
        let shape = Nchw::of(dims4(&s.y));
        let (dy, dgamma, dbeta) =
            kernels::bn_act_backward(slice(&s.y), slice(&dz), shape, &s.affine, s.act);
        drop(dz);
        let dy = FlexTensor::from_data(TensorData::new(dy, [n, c_out, ho, wo]));
        if let Some(node) = node_gamma {
            grads.register::<Flex>(
                node.id,
                FlexTensor::from_data(TensorData::new(dgamma, [c_out])),
            );
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(
                node.id,
                FlexTensor::from_data(TensorData::new(dbeta, [c_out])),
            );
        }
        let nodes = [node_x.map(|n| n.id), node_w.map(|n| n.id)];
        register_conv_grads(grads, nodes, (&s.x, &s.weight), &dy, s.geom);
    }
}

/// Registers the convolution's input and weight gradients (`dX`, `dW`) for those of
/// `[x, weight]` that are tracked, given the output gradient `dy`.
pub(crate) fn register_conv_grads(
    grads: &mut Gradients,
    [node_x, node_w]: [Option<NodeId>; 2],
    (x, weight): (&FlexTensor, &FlexTensor),
    dy: &FlexTensor,
    geom: ConvGeom,
) {
    let [n, c_out, _, _] = dims4(dy);
    let dw = || node_w.map(|id| (id, weight_grad(x, dy, geom, c_out)));
    let dx = || node_x.map(|id| (id, input_grad(weight, dy, geom, n, c_out)));
    // Side by side on the pool: the two share no data, and the last image of one overlaps the
    // other's work instead of leaving a thread idle at the end of each.
    let (dw, dx) = rayon::join(dw, dx);
    for (id, grad) in dw.into_iter().chain(dx) {
        grads.register::<Flex>(id, grad);
    }
}

/// `dW[o, (c·k + ky)·k + kx] = Σₙ Σₚ dY[n, o, p] · cols[n, (c·k + ky)·k + kx, p]`.
///
/// The images go in fixed groups of [`IMAGES_PER_PARTIAL`], each group a task (in parallel
/// when there are at least as many images as threads) that builds its columns a band of output
/// rows at a time (≈1 MiB, so they stay in cache) and accumulates `cols_band · dY_bandᵀ` into
/// the group's own `dWᵀ` with one GEMM per band. The groups' results are then added in group
/// order and transposed in one parallel pass, so the sum depends neither on the scheduling nor
/// on the thread count. `dWᵀ` rather than `dW` because the GEMM packs its left operand by
/// gathering along the spatial axis: that way it gathers `dY` (`c_out` rows) instead of the
/// columns (`9·c_in` rows of a 3×3 conv). A 1×1 stride-1 conv needs no columns: its input is
/// already `cols`.
pub fn weight_grad(x: &FlexTensor, dy: &FlexTensor, g: ConvGeom, c_out: usize) -> FlexTensor {
    let x = as_image_blocks(x.clone());
    let dy = contiguous(dy.clone());
    let n = dims4(&x)[0];
    let (ho, wo) = g.out_hw();
    let (hwo, ckk) = (ho * wo, g.c * g.k * g.k);
    let (xs, dys) = (Images::of(&x).expect("image blocks"), slice(&dy));
    let one_by_one = g.is_pointwise();
    let band = g.band_rows();
    let (images_in_parallel, parallelism) = image_parallelism(n);
    // dst dWᵀ [ckk × c_out] row-major; lhs = cols band (r, p) at r·t + p (or x: r·HW + p);
    // rhs = dY bandᵀ: element (p, o) at o·HW' + oy0·W' + p.
    let accumulate = |b: usize, dwt: &mut [f32], cols: &mut [f32], add: bool| {
        let xb = xs.image(b);
        let dyb = &dys[b * c_out * hwo..][..c_out * hwo];
        if one_by_one {
            let (lhs, rhs) = (Mat::new(xb, hwo, 1), Mat::new(dyb, 1, hwo));
            gemm_into(dwt, c_out, lhs, rhs, [ckk, c_out, hwo], add, parallelism);
            return;
        }
        for oy0 in (0..ho).step_by(band) {
            let t = band.min(ho - oy0) * wo;
            kernels::im2col_rows(xb, g, oy0, band.min(ho - oy0), &mut cols[..ckk * t]);
            let (lhs, rhs) = (Mat::new(cols, t, 1), Mat::new(&dyb[oy0 * wo..], 1, hwo));
            gemm_into(
                dwt,
                c_out,
                lhs,
                rhs,
                [ckk, c_out, t],
                add || oy0 > 0,
                parallelism,
            );
        }
    };
    let per_group = |group: usize| -> Vec<f32> {
        let mut dwt = vec![0f32; ckk * c_out];
        let cols_len = if one_by_one { 0 } else { ckk * band * wo };
        with_scratch(cols_len, |cols| {
            let first = group * IMAGES_PER_PARTIAL;
            for b in first..n.min(first + IMAGES_PER_PARTIAL) {
                accumulate(b, &mut dwt, cols, b > first);
            }
        });
        dwt
    };
    let groups = n.div_ceil(IMAGES_PER_PARTIAL);
    let partial: Vec<Vec<f32>> = if images_in_parallel {
        (0..groups)
            .into_par_iter()
            .with_max_len(max_leaf(groups))
            .map(per_group)
            .collect()
    } else {
        (0..groups).map(per_group).collect()
    };
    let dw = sum_transposed(partial, ckk, c_out);
    FlexTensor::from_data(TensorData::new(dw, [c_out, g.c, g.k, g.k]))
}

/// Images whose weight gradients share one partial sum in [`weight_grad`]: fewer partials to
/// add on one thread, still enough groups to keep two threads busy over a batch of 8.
const IMAGES_PER_PARTIAL: usize = 2;

/// `Σᵢ partialᵢᵀ` for `[rows × cols]` row-major partials, added in order, as `[cols × rows]`.
/// The sum runs along memory into the first partial, then one tiled transpose: reading each
/// partial transposed (a stride of `cols` per element) cost more than a small layer's GEMMs.
fn sum_transposed(mut partial: Vec<Vec<f32>>, rows: usize, cols: usize) -> Vec<f32> {
    let (first, rest) = partial.split_first_mut().expect("at least one image group");
    if !rest.is_empty() {
        let chunks = first.len().div_ceil(SUM_CHUNK);
        first
            .par_chunks_mut(SUM_CHUNK)
            .with_max_len(max_leaf(chunks))
            .enumerate()
            .for_each(|(i, acc)| {
                for p in rest.iter() {
                    for (a, &v) in acc.iter_mut().zip(&p[i * SUM_CHUNK..]) {
                        *a += v;
                    }
                }
            });
    }
    transpose(first, rows, cols)
}

/// Elements per task of the partial sums in [`sum_transposed`].
const SUM_CHUNK: usize = 1 << 14;

/// `[rows × cols]` row-major as `[cols × rows]`, a tile of 16 output rows per task (16 write
/// streams, each read of `src` along a row).
fn transpose(src: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    const TILE: usize = 16;
    let tile = |t: usize, block: &mut [MaybeUninit<f32>]| {
        let c0 = t * TILE;
        for r in 0..rows {
            for (j, &v) in src[r * cols + c0..][..block.len() / rows]
                .iter()
                .enumerate()
            {
                block[j * rows + r].write(v);
            }
        }
    };
    // SAFETY: a block holds `cn` whole output rows, and the loops write each of their `rows`
    // elements.
    unsafe { par_written(rows * cols, TILE * rows, true, tile) }
}

/// `y = W ∗ x` (no bias) as cache-blocked GEMMs, per image in parallel like [`weight_grad`]:
/// `y[:, band] = W · cols_band` written straight into the output rows (a 1×1 stride-1 conv is
/// `y = W · x`). Replaces Flex's convolution, which zero-fills and re-tiles its buffers.
pub fn conv_forward(x: &FlexTensor, weight: &FlexTensor, g: ConvGeom, c_out: usize) -> FlexTensor {
    let x = as_image_blocks(x.clone());
    let weight = contiguous(weight.clone());
    let n = dims4(&x)[0];
    let (ho, wo) = g.out_hw();
    let (hwo, ckk) = (ho * wo, g.c * g.k * g.k);
    let (xs, ws) = (Images::of(&x).expect("image blocks"), slice(&weight));
    let one_by_one = g.is_pointwise();
    let band = g.band_rows();
    let (images_in_parallel, parallelism) = image_parallelism(n);
    let per_image = |b: usize, yb: &mut [MaybeUninit<f32>]| {
        let xb = xs.image(b);
        let w = Mat::new(ws, ckk, 1);
        if one_by_one {
            gemm_write(
                yb,
                hwo,
                w,
                Mat::new(xb, hwo, 1),
                [c_out, hwo, ckk],
                parallelism,
            );
            return;
        }
        with_scratch(ckk * band * wo, |cols| {
            for oy0 in (0..ho).step_by(band) {
                let rows = band.min(ho - oy0);
                let t = rows * wo;
                kernels::im2col_rows(xb, g, oy0, rows, &mut cols[..ckk * t]);
                gemm_write(
                    &mut yb[oy0 * wo..],
                    hwo,
                    w,
                    Mat::new(&cols[..ckk * t], t, 1),
                    [c_out, t, ckk],
                    parallelism,
                );
            }
        })
    };
    // SAFETY: the band GEMMs write every row of every output channel of the image.
    let y = unsafe { par_written(n * c_out * hwo, c_out * hwo, images_in_parallel, per_image) };
    FlexTensor::from_data(TensorData::new(y, [n, c_out, ho, wo]))
}

/// `dX = col2im(Wᵀ · dY)`, each image as its own task (like [`weight_grad`]). For a 1×1 stride-1
/// conv that is one GEMM per image, `dXₙ = Wᵀ · dYₙ`, straight into the output. Otherwise a band
/// of output rows at a time, `dcols_band = Wᵀ · dY_band` into a cache-sized buffer, then
/// scatter-added onto the image's input gradient. Replaces Flex's transposed convolution (whose
/// scatter is a scalar generic loop) and, for 1×1, its batched matmul (which zero-fills and
/// copies its output on the calling thread).
pub fn input_grad(
    weight: &FlexTensor,
    dy: &FlexTensor,
    g: ConvGeom,
    n: usize,
    c_out: usize,
) -> FlexTensor {
    let (ho, wo) = g.out_hw();
    let (hwo, ckk) = (ho * wo, g.c * g.k * g.k);
    let weight = contiguous(weight.clone());
    let dy = contiguous(dy.clone());
    let (ws, dys) = (slice(&weight), slice(&dy));
    let x_len = g.c * g.h * g.w;
    let band = g.band_rows();
    let (images_in_parallel, parallelism) = image_parallelism(n);
    // Wᵀ: element (r, o) at o·ckk + r.
    let wt = Mat::new(ws, 1, ckk);
    if g.is_pointwise() {
        let per_image = |b: usize, dxb: &mut [MaybeUninit<f32>]| {
            let dyb = Mat::new(&dys[b * c_out * hwo..][..c_out * hwo], hwo, 1);
            gemm_write(dxb, hwo, wt, dyb, [ckk, hwo, c_out], parallelism);
        };
        // SAFETY: the GEMM writes the whole `[c_in, H·W]` block of the image.
        let dx = unsafe { par_written(n * x_len, x_len, images_in_parallel, per_image) };
        return FlexTensor::from_data(TensorData::new(dx, [n, g.c, g.h, g.w]));
    }
    let per_image = |b: usize, dxb: &mut [f32]| {
        let dyb = &dys[b * c_out * hwo..][..c_out * hwo];
        with_scratch(ckk * band * wo, |cols| {
            for oy0 in (0..ho).step_by(band) {
                let rows = band.min(ho - oy0);
                let t = rows * wo;
                // dst [ckk × t] row-major; dY band: element (o, p) at o·HW' + oy0·W' + p.
                // SAFETY: `gemm_write` writes initialised values only.
                gemm_write(
                    unsafe { as_uninit(&mut cols[..ckk * t]) },
                    t,
                    wt,
                    Mat::new(&dyb[oy0 * wo..], hwo, 1),
                    [ckk, t, c_out],
                    parallelism,
                );
                kernels::col2im_rows(&mut cols[..ckk * t], g, oy0, rows, dxb);
            }
        })
    };
    let dx = par_buffer(n * x_len, x_len, images_in_parallel, per_image);
    FlexTensor::from_data(TensorData::new(dx, [n, g.c, g.h, g.w]))
}

/// How a batch of `n` images uses the threads: with at least as many images as threads, one
/// image per task and each GEMM single-threaded; with fewer, the images in turn and the GEMM
/// itself multi-threaded.
fn image_parallelism(n: usize) -> (bool, gemm::Parallelism) {
    let images_in_parallel = n >= rayon::current_num_threads();
    (
        images_in_parallel,
        if images_in_parallel {
            gemm::Parallelism::None
        } else {
            gemm::Parallelism::Rayon(0)
        },
    )
}

/// A GEMM operand: element `(i, j)` at `data[i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    fn new(data: &'a [f32], rs: usize, cs: usize) -> Self {
        Mat { data, rs, cs }
    }

    /// Whether a `rows × cols` matrix with these strides fits in `data`.
    fn covers(&self, rows: usize, cols: usize) -> bool {
        self.data.len() >= reach(self.rs, self.cs, rows, cols)
    }
}

/// Elements spanned by a `rows × cols` matrix with row stride `rs` and column stride `cs`.
fn reach(rs: usize, cs: usize, rows: usize, cols: usize) -> usize {
    (rows - 1) * rs + (cols - 1) * cs + 1
}

/// `dst[m×n] = lhs[m×k] · rhs[k×n]` (`+=` when `add`), `dst` rows `dst_rs` apart (unit column
/// stride).
#[allow(clippy::too_many_arguments)]
fn gemm_into(
    dst: &mut [f32],
    dst_rs: usize,
    lhs: Mat,
    rhs: Mat,
    [m, n, k]: [usize; 3],
    add: bool,
    parallelism: gemm::Parallelism,
) {
    // SAFETY: `dst` is a separate, initialised buffer; `gemm_raw` checks that it is long enough.
    unsafe {
        gemm_raw(
            dst.as_mut_ptr(),
            dst.len(),
            dst_rs,
            lhs,
            rhs,
            [m, n, k],
            add,
            parallelism,
        )
    }
}

/// [`gemm_into`] without `add`, into a buffer that may be uninitialised: it writes every element
/// of the `m × n` block.
fn gemm_write(
    dst: &mut [MaybeUninit<f32>],
    dst_rs: usize,
    lhs: Mat,
    rhs: Mat,
    [m, n, k]: [usize; 3],
    parallelism: gemm::Parallelism,
) {
    // The `gemm` crate's main path never reads `dst` when told not to add; its small-matrix and
    // vector paths may load it first, so give those initialised memory.
    if m * n <= 256 || k <= 2 || m <= 1 || n <= 1 {
        for r in 0..m {
            dst[r * dst_rs..][..n].fill(MaybeUninit::new(0.0));
        }
    }
    // SAFETY: `dst` is a separate buffer (its length checked by `gemm_raw`); the main path writes
    // without reading, and the others see zeros.
    unsafe {
        gemm_raw(
            dst.as_mut_ptr().cast(),
            dst.len(),
            dst_rs,
            lhs,
            rhs,
            [m, n, k],
            false,
            parallelism,
        )
    }
}

/// The GEMM on a raw `dst` of `dst_len` floats (checked to cover the block).
///
/// # Safety
/// `dst` must be valid for writes of `dst_len` floats (and, with `add`, reads of initialised
/// ones), and must not overlap the operands.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw(
    dst: *mut f32,
    dst_len: usize,
    dst_rs: usize,
    lhs: Mat,
    rhs: Mat,
    [m, n, k]: [usize; 3],
    add: bool,
    parallelism: gemm::Parallelism,
) {
    assert!(
        dst_len >= reach(dst_rs, 1, m, n) && lhs.covers(m, k) && rhs.covers(k, n),
        "gemm: operand too short"
    );
    // SAFETY: the bounds above cover every operand element the strides reach; the caller
    // vouches for `dst`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            add,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// The weight gradient is the same to the bit whatever the thread count: its partial sums
    /// follow fixed groups of images, not the scheduling.
    #[test]
    fn weight_gradient_does_not_depend_on_the_thread_count() {
        let g = ConvGeom {
            c: 3,
            h: 7,
            w: 6,
            k: 3,
            s: 1,
            p: 1,
        };
        let device = Device::flex();
        let flex = |t: Tensor<4>| t.try_into_primitive::<Flex>().expect("plain Flex");
        let x = Tensor::<4>::random([5, 3, 7, 6], Distribution::Normal(0.0, 1.0), &device);
        let dy = Tensor::<4>::random([5, 4, 7, 6], Distribution::Normal(0.0, 1.0), &device);
        let (x, dy) = (flex(x), flex(dy));
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            to_vec(&pool.install(|| weight_grad(&x, &dy, g, 4)))
        };
        let one = on(1);
        assert_eq!(one.len(), 4 * 3 * 9);
        for threads in [2, 3, 4] {
            assert_eq!(on(threads), one, "{threads} threads");
        }
    }

    /// Partials added in order and transposed, across sum chunks and a partial last tile.
    #[test]
    fn sum_transposed_adds_in_order_and_transposes() {
        let (rows, cols) = (301, 70);
        assert!(rows * cols > SUM_CHUNK && !cols.is_multiple_of(16));
        let partial: Vec<Vec<f32>> = (0..3)
            .map(|p| {
                (0..rows * cols)
                    .map(|i| ((i * 7 + p * 13) % 29) as f32 * 0.1)
                    .collect()
            })
            .collect();
        let mut want = vec![0f32; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                want[c * rows + r] = partial.iter().fold(0.0, |acc, p| acc + p[r * cols + c]);
            }
        }
        assert_eq!(sum_transposed(partial, rows, cols), want);
    }
}
