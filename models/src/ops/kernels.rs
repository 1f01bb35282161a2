//! Slice kernels behind [`super::conv_bn_act`] and [`super::silu`]: a vectorisable `exp`, SiLU and
//! its derivative, per-channel BatchNorm statistics, the fused BatchNorm + activation forward and
//! backward, and the im2col gather / col2im scatter around the convolution GEMMs.
//!
//! Why hand-written: Burn Flex 0.22.1 computes `exp`/`sigmoid` with a scalar, single-threaded
//! libm loop (15–35× PyTorch, `shared/design/burn-vs-torch-cpu.md`), and training-mode BatchNorm
//! from generic reductions over swapped copies. Here every loop is branch-free over contiguous
//! memory so LLVM vectorises it, and the callers split the work per channel across rayon.
//!
//! Determinism: sums use a fixed number of lanes and a fixed combine order, and the per-channel
//! split does not depend on how rayon schedules the work, so results are bit-identical run to
//! run (the trainer's resume test relies on it).

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::buffer::{par_written, par_written_with};

/// Lanes of the partial sums: enough independent accumulators for 512-bit vectors.
const LANES: usize = 16;

/// `e^x` for `f32`, good to about 2 ulp on the range where the result is a normal number
/// (inputs are clamped to `[-87, 88.3]`, so it never returns 0, infinity or a denormal).
/// Written without branches or libm calls so that loops over it vectorise.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that k·ln2 is exact in the high part (Cody–Waite reduction).
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5·2^23: adding it rounds to an integer and leaves that integer in the low mantissa bits.
    const SHIFTER: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.3);
    let t = x * LOG2E + SHIFTER;
    // Wrapping integer ops: the clamp keeps them in range, and a checked op (debug builds) would
    // put a panic branch in the loop and stop it vectorising.
    let k_bits = (t.to_bits() as i32).wrapping_sub(SHIFTER.to_bits() as i32);
    let k = t - SHIFTER;
    let r = (x - k * LN2_HI) - k * LN2_LO; // |r| <= ln2 / 2
    // Taylor polynomial to degree 7: truncation error < 3e-9 relative on |r| <= 0.347.
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits((k_bits.wrapping_add(127) << 23) as u32)
}

/// `1 / (1 + e^-x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `x · sigmoid(x)`.
#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x * sigmoid(x)
}

/// `d silu / dx = s · (1 + x · (1 − s))` with `s = sigmoid(x)`.
#[inline(always)]
pub fn silu_grad(x: f32) -> f32 {
    let s = sigmoid(x);
    s * (1.0 + x * (1.0 - s))
}

/// Runs `body` compiled for AVX-512 or AVX2 when the CPU has it (the default target is SSE2, 4
/// lanes; AVX-512 is 16), else the portable build of the same code. All use the same IEEE
/// operations in the same order (no FMA contraction), so they give identical bits.
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])* $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn inner($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) $(-> $ret)? { inner($($arg),*) }
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? { inner($($arg),*) }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU supports AVX2, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            inner($($arg),*)
        }
    };
}

multiversion! {
    /// `out[i] = silu(x[i])`, writing all of `out` (which must have `x`'s length).
    pub fn silu_slice(x: &[f32], out: &mut [MaybeUninit<f32>]) {
        assert_eq!(out.len(), x.len(), "silu_slice: lengths");
        for (o, &v) in out.iter_mut().zip(x) {
            o.write(silu(v));
        }
    }
}

multiversion! {
    /// `out[i] = grad[i] · silu'(x[i])`, writing all of `out` (all three of one length).
    pub fn silu_backward_slice(x: &[f32], grad: &[f32], out: &mut [MaybeUninit<f32>]) {
        assert!(out.len() == x.len() && grad.len() == x.len(), "silu_backward_slice: lengths");
        for ((o, &v), &g) in out.iter_mut().zip(x).zip(grad) {
            o.write(g * silu_grad(v));
        }
    }
}

/// Sum of `f(v)` over a slice with [`LANES`] partial sums combined in a fixed order.
#[inline(always)]
fn lane_sum(xs: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    let mut acc = [0f32; LANES];
    let chunks = xs.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for j in 0..LANES {
            acc[j] += f(c[j]);
        }
    }
    let mut total: f64 = acc.iter().map(|&a| a as f64).sum();
    for &v in tail {
        total += f(v) as f64;
    }
    total
}

/// A per-channel view of an NCHW buffer: channel `c` is `n` runs of `hw` values, `channels · hw`
/// apart.
#[derive(Debug, Clone, Copy)]
pub struct Nchw {
    /// Batch size.
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Spatial size `H · W`.
    pub hw: usize,
}

impl Nchw {
    /// The shape of a `[N, C, H, W]` tensor.
    pub fn of([n, c, h, w]: [usize; 4]) -> Self {
        Nchw { n, c, hw: h * w }
    }

    fn runs<'a>(&self, data: &'a [f32], ch: usize) -> impl Iterator<Item = &'a [f32]> + 'a {
        let (c, hw) = (self.c, self.hw);
        (0..self.n).map(move |b| &data[(b * c + ch) * hw..][..hw])
    }

    /// Values per channel (`N · H · W`).
    pub fn per_channel(&self) -> usize {
        self.n * self.hw
    }
}

/// Batch mean and biased variance of each channel (two passes, so no cancellation), as
/// BatchNorm's training mode uses them.
pub fn channel_stats(y: &[f32], shape: Nchw) -> (Vec<f32>, Vec<f32>) {
    let m = shape.per_channel() as f64;
    let stats: Vec<(f32, f32)> = (0..shape.c)
        .into_par_iter()
        .map(|ch| {
            let mean = channel_sum(y, shape, ch) / m;
            let mean32 = mean as f32;
            let var = shape
                .runs(y, ch)
                .map(|r| stats_sq_dev(r, mean32))
                .sum::<f64>()
                / m;
            (mean32, var as f32)
        })
        .collect();
    stats.into_iter().unzip()
}

/// `Σ y` over channel `ch` of every image, the images in order (BatchNorm's mean, a bias
/// gradient).
pub fn channel_sum(y: &[f32], shape: Nchw, ch: usize) -> f64 {
    shape.runs(y, ch).map(stats_sum).sum()
}

multiversion! {
    fn stats_sum(r: &[f32]) -> f64 {
        lane_sum(r, |v| v)
    }
}

multiversion! {
    fn stats_sq_dev(r: &[f32], mean: f32) -> f64 {
        lane_sum(r, |v| (v - mean) * (v - mean))
    }
}

/// The activation fused after the BatchNorm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// `x · sigmoid(x)`.
    Silu,
    /// None.
    Identity,
}

/// One channel of an [`Affine`].
#[derive(Debug, Clone, Copy)]
struct Channel {
    mean: f32,
    inv_std: f32,
    gamma: f32,
    beta: f32,
}

/// Per-channel affine form of a training BatchNorm: `b = y · scale + shift`, with
/// `scale = γ / √(var + ε)` and `shift = β − mean · scale`.
#[derive(Debug, Clone)]
pub struct Affine {
    /// `1 / √(var + ε)` per channel.
    pub inv_std: Vec<f32>,
    /// Batch mean per channel.
    pub mean: Vec<f32>,
    /// `γ` per channel.
    pub gamma: Vec<f32>,
    /// `β` per channel.
    pub beta: Vec<f32>,
}

impl Affine {
    /// From the batch statistics and the BatchNorm parameters.
    pub fn new(mean: Vec<f32>, var: &[f32], gamma: Vec<f32>, beta: Vec<f32>, eps: f64) -> Self {
        let inv_std = var
            .iter()
            .map(|&v| (1.0 / (v as f64 + eps).sqrt()) as f32)
            .collect();
        Affine {
            inv_std,
            mean,
            gamma,
            beta,
        }
    }

    /// Channel `ch`'s four numbers.
    fn channel(&self, ch: usize) -> Channel {
        Channel {
            mean: self.mean[ch],
            inv_std: self.inv_std[ch],
            gamma: self.gamma[ch],
            beta: self.beta[ch],
        }
    }

    /// A bias alone, `b = y + bias` (a convolution with a bias and no BatchNorm).
    pub fn bias(bias: Vec<f32>) -> Self {
        let c = bias.len();
        Affine {
            inv_std: vec![1.0; c],
            mean: vec![0.0; c],
            gamma: vec![1.0; c],
            beta: bias,
        }
    }
}

multiversion! {
    /// Writes all of `out` (which has `y`'s length).
    fn bn_act_run(y: &[f32], out: &mut [MaybeUninit<f32>], mean: f32, inv_std: f32, gamma: f32, beta: f32, silu_on: bool) {
        assert_eq!(out.len(), y.len(), "bn_act_run: lengths");
        if silu_on {
            for (o, &v) in out.iter_mut().zip(y) {
                o.write(silu((v - mean) * inv_std * gamma + beta));
            }
        } else {
            for (o, &v) in out.iter_mut().zip(y) {
                o.write((v - mean) * inv_std * gamma + beta);
            }
        }
    }
}

/// `act(γ · (y − mean) / √(var + ε) + β)`, channel-parallel, in a new buffer of `y`'s length.
pub fn bn_act_forward(y: &[f32], shape: Nchw, affine: &Affine, act: Act) -> Vec<f32> {
    let hw = shape.hw;
    // Work items are (image, channel) runs, each a contiguous `hw` block, in NCHW order.
    let run = |i: usize, o: &mut [MaybeUninit<f32>]| {
        let ch = i % shape.c;
        bn_act_run(
            &y[i * hw..][..o.len()],
            o,
            affine.mean[ch],
            affine.inv_std[ch],
            affine.gamma[ch],
            affine.beta[ch],
            act == Act::Silu,
        );
    };
    // SAFETY: `bn_act_run` writes all of its output run.
    unsafe { par_written(y.len(), hw, true, run) }
}

multiversion! {
    /// First backward pass over one run: `g = dz · act'(b)` written to all of `g_out` (the
    /// three have one length), returning the run's `(Σ g, Σ g·x̂)`, each with [`LANES`]
    /// partial sums as [`lane_sum`] takes them, so no second pass reads `g` back.
    fn bn_act_grad_run(y: &[f32], dz: &[f32], g_out: &mut [MaybeUninit<f32>], ch: Channel, silu_on: bool) -> (f64, f64) {
        assert!(g_out.len() == y.len() && dz.len() == y.len(), "bn_act_grad_run: lengths");
        let xhat = |v: f32| (v - ch.mean) * ch.inv_std;
        if silu_on {
            grad_run_sums(y, dz, g_out, xhat, |v, d| d * silu_grad(xhat(v) * ch.gamma + ch.beta))
        } else {
            grad_run_sums(y, dz, g_out, xhat, |_, d| d)
        }
    }
}

/// The loop of [`bn_act_grad_run`] for one activation's `grad(y, dz)`.
#[inline(always)]
fn grad_run_sums(
    y: &[f32],
    dz: &[f32],
    g_out: &mut [MaybeUninit<f32>],
    xhat: impl Fn(f32) -> f32,
    grad: impl Fn(f32, f32) -> f32,
) -> (f64, f64) {
    let (mut acc_g, mut acc_gx) = ([0f32; LANES], [0f32; LANES]);
    let n = y.len() / LANES * LANES;
    let body = g_out[..n]
        .chunks_exact_mut(LANES)
        .zip(y[..n].chunks_exact(LANES));
    for ((go, yc), dc) in body.zip(dz[..n].chunks_exact(LANES)) {
        for j in 0..LANES {
            let g = grad(yc[j], dc[j]);
            go[j].write(g);
            acc_g[j] += g;
            acc_gx[j] += g * xhat(yc[j]);
        }
    }
    let mut sg: f64 = acc_g.iter().map(|&a| a as f64).sum();
    let mut sgx: f64 = acc_gx.iter().map(|&a| a as f64).sum();
    for ((go, &v), &d) in g_out[n..].iter_mut().zip(&y[n..]).zip(&dz[n..]) {
        let g = grad(v, d);
        go.write(g);
        sg += g as f64;
        sgx += (g * xhat(v)) as f64;
    }
    (sg, sgx)
}

multiversion! {
    fn bn_dx_run(y: &[f32], g: &mut [f32], mean: f32, inv_std: f32, k: f32, mean_g: f32, mean_gx: f32) {
        for (gv, &v) in g.iter_mut().zip(y) {
            let xhat = (v - mean) * inv_std;
            *gv = k * ((*gv - mean_g) - xhat * mean_gx);
        }
    }
}

/// Gradients of `z = act(BN_train(y))` given `dz`: returns `(dy, dγ, dβ)`, `dy` with `y`'s
/// length.
///
/// ```text
/// g   = dz · act'(b),  x̂ = (y − mean)·inv_std
/// dβ  = Σ g,  dγ = Σ g·x̂
/// dy  = γ·inv_std · (g − mean(g) − x̂ · mean(g·x̂))
/// ```
pub fn bn_act_backward(
    y: &[f32],
    dz: &[f32],
    shape: Nchw,
    affine: &Affine,
    act: Act,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let hw = shape.hw;
    let c = shape.c;
    assert_eq!(dz.len(), y.len(), "bn_act_backward: lengths");
    // Pass 1 (parallel over runs): g = dz · act'(b), and each run's Σg and Σg·x̂.
    let pass1 = |i: usize, g: &mut [MaybeUninit<f32>]| {
        let (yr, dr) = (&y[i * hw..][..g.len()], &dz[i * hw..][..g.len()]);
        bn_act_grad_run(yr, dr, g, affine.channel(i % c), act == Act::Silu)
    };
    // SAFETY: `bn_act_grad_run` writes all of `g`.
    let (mut dy, run_sums) = unsafe { par_written_with(y.len(), hw, true, pass1) };
    // Per-channel sums, the images in order.
    let m = shape.per_channel() as f64;
    let sums: Vec<(f64, f64)> = (0..c)
        .map(|ch| {
            let runs = (0..shape.n).map(|b| run_sums[b * c + ch]);
            runs.fold((0f64, 0f64), |(sg, sgx), (g, gx)| (sg + g, sgx + gx))
        })
        .collect();
    // Pass 2: dy from g.
    dy.par_chunks_mut(hw)
        .zip(y.par_chunks(hw))
        .enumerate()
        .for_each(|(i, (g, yr))| {
            let ch = i % c;
            let (sg, sgx) = sums[ch];
            let k = affine.gamma[ch] * affine.inv_std[ch];
            bn_dx_run(
                yr,
                g,
                affine.mean[ch],
                affine.inv_std[ch],
                k,
                (sg / m) as f32,
                (sgx / m) as f32,
            );
        });
    let dgamma = sums.iter().map(|s| s.1 as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (dy, dgamma, dbeta)
}

/// Geometry of a square-kernel 2-D convolution with symmetric padding.
#[derive(Debug, Clone, Copy)]
pub struct ConvGeom {
    /// Input channels.
    pub c: usize,
    /// Input height and width.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub s: usize,
    /// Padding on each side.
    pub p: usize,
}

impl ConvGeom {
    /// Output height and width.
    pub fn out_hw(&self) -> (usize, usize) {
        (
            (self.h + 2 * self.p - self.k) / self.s + 1,
            (self.w + 2 * self.p - self.k) / self.s + 1,
        )
    }

    /// A stride-1 conv whose output has the input's size (`2p + 1 = k`, as YOLOv9's 3×3 convs
    /// with padding 1), at least `k` columns wide: each tap is the whole plane shifted.
    pub fn is_same(&self) -> bool {
        self.s == 1 && 2 * self.p + 1 == self.k && self.w >= self.k
    }

    /// A 1×1 stride-1 unpadded conv, whose input already is its column matrix (no im2col).
    pub fn is_pointwise(&self) -> bool {
        self.k == 1 && self.s == 1 && self.p == 0
    }

    /// Output rows per im2col band: about 1 MiB of f32 columns, so a band's columns stay in
    /// cache between building them and the GEMM that reads them.
    pub fn band_rows(&self) -> usize {
        let (ho, wo) = self.out_hw();
        ((1usize << 18) / (self.c * self.k * self.k * wo).max(1)).clamp(1, ho.max(1))
    }
}

/// One output row of one kernel tap, as im2col and col2im see it.
struct Segment {
    /// `(ci·k + ky)·k + kx`: the row of the column matrix.
    tap: usize,
    /// Input channel.
    ci: usize,
    /// Output row within the band.
    r: usize,
    /// The input row it reads, `None` when it lies in the padding.
    iy: Option<usize>,
    /// Output columns `[lo, hi)` whose input column lies inside the image…
    lo: usize,
    hi: usize,
    /// …and the input column of output column `lo` (meaningful when `lo < hi`).
    first: usize,
}

/// Runs `$body` for every (tap, band row) pair of output rows `oy0 .. oy0 + rows`, in
/// column-matrix order, with `$sg` bound to its [`Segment`]; `continue` goes on to the next.
/// A macro rather than a function taking a closure: the closure was compiled apart from the
/// AVX-512 build of its caller, for the baseline CPU.
macro_rules! for_each_segment {
    ($g:expr, $oy0:expr, $rows:expr, |$sg:ident| $body:block) => {{
        let (g, oy0, rows): (ConvGeom, usize, usize) = ($g, $oy0, $rows);
        let (_, wo) = g.out_hw();
        for ci in 0..g.c {
            for ky in 0..g.k {
                for kx in 0..g.k {
                    let (lo, hi) = valid_cols(g, kx, wo);
                    let first = if lo < hi { lo * g.s + kx - g.p } else { 0 };
                    for r in 0..rows {
                        let iy = ((oy0 + r) * g.s + ky) as isize - g.p as isize;
                        let iy = (iy >= 0 && iy < g.h as isize).then_some(iy as usize);
                        let $sg = Segment {
                            tap: (ci * g.k + ky) * g.k + kx,
                            ci,
                            r,
                            iy,
                            lo,
                            hi,
                            first,
                        };
                        $body
                    }
                }
            }
        }
    }};
}

multiversion! {
    /// im2col of output rows `oy0 .. oy0 + rows` of one image, transposed and sequential (callers
    /// parallelise over images): `cols[(ci·k + ky)·k + kx][(oy − oy0)·W' + ox] =
    /// x[ci][oy·s − p + ky][ox·s − p + kx]` (0 outside the image), so that the weight gradient is
    /// `dY · colsᵀ` in the weight's own `[c_out, c_in, k, k]` order, and a band of columns stays in
    /// cache for the GEMM that consumes it.
    pub fn im2col_rows(x: &[f32], g: ConvGeom, oy0: usize, rows: usize, cols: &mut [f32]) {
        if g.is_same() {
            return im2col_same(x, g, oy0, rows, cols);
        }
        let (_, wo) = g.out_hw();
        let t = rows * wo;
        for_each_segment!(g, oy0, rows, |sg| {
            let d = &mut cols[sg.tap * t + sg.r * wo..][..wo];
            let Some(iy) = sg.iy else {
                d.fill(0.0);
                continue;
            };
            d[..sg.lo].fill(0.0);
            d[sg.hi..].fill(0.0);
            let src = &x[(sg.ci * g.h + iy) * g.w..][..g.w];
            let d = &mut d[sg.lo..sg.hi];
            match g.s {
                1 => d.copy_from_slice(&src[sg.first..][..d.len()]),
                // Whole pairs, so that the loop vectorises as a de-interleave, and the last alone
                // (its pair may run past the row).
                2 if !d.is_empty() => {
                    let (last, body) = d.split_last_mut().expect("not empty");
                    for (v, pair) in body.iter_mut().zip(src[sg.first..].chunks_exact(2)) {
                        *v = pair[0];
                    }
                    *last = src[sg.first + 2 * body.len()];
                }
                s => {
                    for (v, &x) in d.iter_mut().zip(src[sg.first..].iter().step_by(s)) {
                        *v = x;
                    }
                }
            }
        });
    }
}

multiversion! {
    /// The adjoint of [`im2col_rows`]: adds a band of columns (output rows `oy0 .. oy0 + rows`,
    /// layout `[C·k·k, rows·W']`) onto one image's input gradient `dx` (`[C, H, W]`), sequentially.
    /// `cols` is scratch: the entries that stand for padding may be zeroed on the way.
    pub fn col2im_rows(cols: &mut [f32], g: ConvGeom, oy0: usize, rows: usize, dx: &mut [f32]) {
        if g.is_same() {
            return col2im_same(cols, g, oy0, rows, dx);
        }
        let (_, wo) = g.out_hw();
        let t = rows * wo;
        for_each_segment!(g, oy0, rows, |sg| {
            let Some(iy) = sg.iy.filter(|_| sg.lo < sg.hi) else {
                continue;
            };
            let src = &cols[sg.tap * t + sg.r * wo..][sg.lo..sg.hi];
            let dst = &mut dx[(sg.ci * g.h + iy) * g.w..][..g.w];
            match g.s {
                1 => {
                    for (d, &v) in dst[sg.first..][..src.len()].iter_mut().zip(src) {
                        *d += v;
                    }
                }
                // As in im2col: whole pairs, then the last alone.
                2 => {
                    let (last, body) = src.split_last().expect("lo < hi");
                    for (pair, &v) in dst[sg.first..].chunks_exact_mut(2).zip(body) {
                        pair[0] += v;
                    }
                    dst[sg.first + 2 * body.len()] += *last;
                }
                s => {
                    for (j, &v) in src.iter().enumerate() {
                        dst[sg.first + j * s] += v;
                    }
                }
            }
        });
    }
}

/// The band rows `[lo, hi)` whose input row `oy0 + r + ky − p` lies inside the image (stride 1).
#[inline(always)]
fn inside_rows(g: ConvGeom, oy0: usize, rows: usize, ky: usize) -> (usize, usize) {
    let lo = (g.p.saturating_sub(ky)).saturating_sub(oy0).min(rows);
    let hi = (g.h + g.p)
        .saturating_sub(ky)
        .saturating_sub(oy0)
        .min(rows)
        .max(lo);
    (lo, hi)
}

/// One tap of a "same" convolution over a band: its row of the column matrix, its input
/// channel, the band rows `[lo, hi)` whose input row lies inside the image, where their input
/// starts in the channel's plane (that of the band's element `lo·W`, less `left`; meaningful
/// when `lo < hi`), and the columns at each row's left and right edges that read padding
/// (`p − kx` and `kx − p`).
#[derive(Debug, Clone, Copy)]
struct SameTap {
    row: usize,
    ci: usize,
    lo: usize,
    hi: usize,
    src: usize,
    left: usize,
    right: usize,
}

impl SameTap {
    /// Sets the edge columns of `rows` (whole rows of `w`) to zero: strided stores, since at
    /// most `p` columns a side are touched.
    #[inline(always)]
    fn zero_edges(&self, rows: &mut [f32], w: usize) {
        for j in (0..self.left).chain(w - self.right..w) {
            for v in rows[j..].iter_mut().step_by(w) {
                *v = 0.0;
            }
        }
    }
}

/// Runs `$body` for every tap of output rows `oy0 .. oy0 + rows` of a same convolution, in
/// column-matrix order, with `$tap` bound to its [`SameTap`] (what [`for_each_segment!`] is to
/// the general path).
macro_rules! for_each_same_tap {
    ($g:expr, $oy0:expr, $rows:expr, |$tap:ident| $body:block) => {{
        let (g, oy0, rows): (ConvGeom, usize, usize) = ($g, $oy0, $rows);
        for ci in 0..g.c {
            for ky in 0..g.k {
                let (lo, hi) = inside_rows(g, oy0, rows, ky);
                // Element j of band row `lo` reads element first + j + kx − p of the plane.
                let first = if lo < hi {
                    (oy0 + lo + ky - g.p) * g.w
                } else {
                    0
                };
                for kx in 0..g.k {
                    let (left, right) = (g.p.saturating_sub(kx), kx.saturating_sub(g.p));
                    let $tap = SameTap {
                        row: (ci * g.k + ky) * g.k + kx,
                        ci,
                        lo,
                        hi,
                        src: first + left + kx - g.p,
                        left,
                        right,
                    };
                    $body
                }
            }
        }
    }};
}

/// im2col of a stride-1 "same" convolution ([`ConvGeom::is_same`]) a tap at a time: the tap's
/// band is the channel's plane shifted by `(ky − p, kx − p)`, so one contiguous copy, then the
/// columns that wrapped in from the neighbouring row are zeroed. The general path makes a
/// call per output row, which at 10-80 px wide rows costs more than the copy itself.
#[inline(always)]
fn im2col_same(x: &[f32], g: ConvGeom, oy0: usize, rows: usize, cols: &mut [f32]) {
    let (w, t) = (g.w, rows * g.w);
    for_each_same_tap!(g, oy0, rows, |tap| {
        let d = &mut cols[tap.row * t..][..t];
        d[..tap.lo * w].fill(0.0);
        d[tap.hi * w..].fill(0.0);
        if tap.lo == tap.hi {
            continue;
        }
        let plane = &x[tap.ci * g.h * w..][..g.h * w];
        let d = &mut d[tap.lo * w..tap.hi * w];
        let n = d.len() - tap.left - tap.right;
        d[tap.left..][..n].copy_from_slice(&plane[tap.src..][..n]);
        tap.zero_edges(d, w);
    });
}

/// The adjoint of [`im2col_same`]: each tap's band, its padding columns zeroed first, is added
/// onto the shifted plane in one pass (the zeroed entries add nothing where they wrap).
#[inline(always)]
fn col2im_same(cols: &mut [f32], g: ConvGeom, oy0: usize, rows: usize, dx: &mut [f32]) {
    let (w, t) = (g.w, rows * g.w);
    for_each_same_tap!(g, oy0, rows, |tap| {
        if tap.lo == tap.hi {
            continue;
        }
        let plane = &mut dx[tap.ci * g.h * w..][..g.h * w];
        let c = &mut cols[tap.row * t..][tap.lo * w..tap.hi * w];
        tap.zero_edges(c, w);
        let n = c.len() - tap.left - tap.right;
        for (d, &v) in plane[tap.src..][..n].iter_mut().zip(&c[tap.left..][..n]) {
            *d += v;
        }
    });
}

/// The output columns `[lo, hi)` whose input column `ox·s + kx − p` lies inside the image.
#[inline(always)]
fn valid_cols(g: ConvGeom, kx: usize, wo: usize) -> (usize, usize) {
    // ox·s + kx ≥ p  ⇔  ox ≥ ⌈(p − kx)/s⌉;   ox·s + kx − p < w  ⇔  ox < ⌈(w + p − kx)/s⌉.
    let lo = g.p.saturating_sub(kx).div_ceil(g.s).min(wo);
    let hi = (g.w + g.p).saturating_sub(kx).div_ceil(g.s).min(wo).max(lo);
    (lo, hi)
}

/// Anchors per step of the DFL loops: their running values stay in registers.
const DFL_STEP: usize = 64;

multiversion! {
    /// The DFL expectation of one side of one image: `logits` holds `bins` rows of `a` anchors
    /// (`bins × a`, row-major). Writes all of `p` (the softmax over the rows, `bins × a`) and of
    /// `e` (`Σ_k k·p_k`, `a`).
    pub fn dfl_forward_side(
        logits: &[f32],
        bins: usize,
        p: &mut [MaybeUninit<f32>],
        e: &mut [MaybeUninit<f32>],
    ) {
        let a = e.len();
        assert!(logits.len() == bins * a && p.len() == bins * a, "dfl_forward_side: lengths");
        for i0 in (0..a).step_by(DFL_STEP) {
            let n = DFL_STEP.min(a - i0);
            let (mut max, mut sum, mut num) = ([f32::MIN; DFL_STEP], [0f32; DFL_STEP], [0f32; DFL_STEP]);
            for k in 0..bins {
                for (m, &v) in max[..n].iter_mut().zip(&logits[k * a + i0..][..n]) {
                    *m = m.max(v);
                }
            }
            for k in 0..bins {
                let row = &logits[k * a + i0..][..n];
                let out = &mut p[k * a + i0..][..n];
                for j in 0..n {
                    let x = exp(row[j] - max[j]);
                    out[j].write(x);
                    sum[j] += x;
                    num[j] += k as f32 * x;
                }
            }
            let inv: [f32; DFL_STEP] = std::array::from_fn(|j| 1.0 / sum[j]);
            for k in 0..bins {
                for (q, &s) in p[k * a + i0..][..n].iter_mut().zip(&inv) {
                    // SAFETY: written in the loop above.
                    let v = unsafe { q.assume_init() };
                    q.write(v * s);
                }
            }
            for j in 0..n {
                e[i0 + j].write(num[j] * inv[j]);
            }
        }
    }
}

multiversion! {
    /// The adjoint of [`dfl_forward_side`]: `dlogits_k = p_k · (k − e) · g`, writing all of `dl`
    /// (`bins × a`) from `p` (`bins × a`), `e` and `g` (`a`).
    pub fn dfl_backward_side(
        p: &[f32],
        e: &[f32],
        g: &[f32],
        bins: usize,
        dl: &mut [MaybeUninit<f32>],
    ) {
        let a = e.len();
        assert!(
            p.len() == bins * a && g.len() == a && dl.len() == bins * a,
            "dfl_backward_side: lengths"
        );
        for k in 0..bins {
            let (pk, out) = (&p[k * a..][..a], &mut dl[k * a..][..a]);
            for j in 0..a {
                out[j].write(pk[j] * (k as f32 - e[j]) * g[j]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-30)
    }

    #[test]
    fn exp_matches_libm_to_a_few_ulp() {
        let mut worst = 0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let got = exp(x) as f64;
            let want = (x as f64).exp();
            worst = worst.max(rel(got, want));
            x += 0.0137;
        }
        assert!(worst < 4e-7, "worst relative error {worst}");
        assert!(
            exp(-1000.0) > 0.0 && exp(1000.0).is_finite(),
            "clamped at both ends"
        );
    }

    #[test]
    fn silu_and_its_gradient_match_f64() {
        for i in -4000..4000 {
            let x = i as f32 * 0.01;
            let s = 1.0 / (1.0 + (-(x as f64)).exp());
            let want = x as f64 * s;
            assert!(
                (silu(x) as f64 - want).abs() <= 1e-6 * want.abs().max(1e-3),
                "silu({x})"
            );
            let want_g = s * (1.0 + x as f64 * (1.0 - s));
            assert!((silu_grad(x) as f64 - want_g).abs() <= 1e-6, "silu'({x})");
        }
        let xs: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.03).collect();
        let mut out = vec![MaybeUninit::uninit(); xs.len()];
        silu_slice(&xs, &mut out);
        // SAFETY: silu_slice wrote every element.
        let out: Vec<f32> = out
            .into_iter()
            .map(|o| unsafe { o.assume_init() })
            .collect();
        assert!(
            xs.iter().zip(&out).all(|(&x, &o)| o == silu(x)),
            "slice form equals scalar form bit for bit"
        );
    }

    /// Strided, same, pointwise and wide-kernel geometries, and planes as narrow as the kernel
    /// (the general path) or one row high: `(c, h, w, k, s, p)`.
    fn geometries() -> Vec<ConvGeom> {
        [
            (2, 5, 4, 3, 2, 1),
            (2, 6, 7, 3, 2, 1),
            (2, 5, 4, 3, 1, 1),
            (3, 6, 5, 3, 1, 1),
            (3, 6, 3, 3, 1, 1),
            (2, 1, 3, 3, 1, 1),
            (1, 4, 2, 3, 1, 1),
            (2, 7, 6, 5, 1, 2),
            (2, 4, 4, 1, 1, 0),
        ]
        .into_iter()
        .map(|(c, h, w, k, s, p)| ConvGeom { c, h, w, k, s, p })
        .collect()
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col_band_by_band() {
        // <im2col(x), c> = <x, col2im(c)> for any x and c, whatever the band split.
        for g in geometries() {
            let (ho, wo) = g.out_hw();
            let ckk = g.c * g.k * g.k;
            let x: Vec<f32> = (0..g.c * g.h * g.w)
                .map(|i| ((i * 37) % 11) as f32 - 5.0)
                .collect();
            let c: Vec<f32> = (0..ckk * ho * wo)
                .map(|i| ((i * 53) % 13) as f32 - 6.0)
                .collect();
            for band in [1, 2, ho] {
                let (mut lhs, mut back) = (0f64, vec![0f32; x.len()]);
                for oy0 in (0..ho).step_by(band) {
                    let rows = band.min(ho - oy0);
                    let mut cols = vec![f32::NAN; ckk * rows * wo];
                    im2col_rows(&x, g, oy0, rows, &mut cols);
                    let mut c_band: Vec<f32> = (0..ckk)
                        .flat_map(|r| c[r * ho * wo + oy0 * wo..][..rows * wo].to_vec())
                        .collect();
                    lhs += cols
                        .iter()
                        .zip(&c_band)
                        .map(|(a, b)| (a * b) as f64)
                        .sum::<f64>();
                    col2im_rows(&mut c_band, g, oy0, rows, &mut back);
                }
                let rhs: f64 = x.iter().zip(&back).map(|(a, b)| (a * b) as f64).sum();
                assert_eq!(lhs, rhs, "{g:?} band {band}");
            }
        }
    }

    #[test]
    fn channel_stats_are_mean_and_biased_variance() {
        let shape = Nchw { n: 2, c: 3, hw: 37 };
        let y: Vec<f32> = (0..2 * 3 * 37)
            .map(|i| ((i * 7919) % 101) as f32 * 0.1 - 3.0)
            .collect();
        let (mean, var) = channel_stats(&y, shape);
        for ch in 0..3 {
            let vals: Vec<f64> = (0..2)
                .flat_map(|b| y[(b * 3 + ch) * 37..][..37].iter().map(|&v| v as f64))
                .collect();
            let m = vals.iter().sum::<f64>() / vals.len() as f64;
            let v = vals.iter().map(|x| (x - m).powi(2)).sum::<f64>() / vals.len() as f64;
            assert!(
                (mean[ch] as f64 - m).abs() < 1e-5 && rel(var[ch] as f64, v) < 1e-5,
                "channel {ch}"
            );
        }
    }

    #[test]
    fn im2col_gathers_padded_strided_patches() {
        for g in geometries() {
            let (ho, _) = g.out_hw();
            for band in [1, 2, 3, ho] {
                check_im2col(g, band.min(ho));
            }
        }
    }

    /// im2col a band of `band` output rows at a time against its definition, element by element.
    fn check_im2col(g: ConvGeom, band: usize) {
        let x: Vec<f32> = (0..g.c * g.h * g.w).map(|i| i as f32 + 1.0).collect();
        let (ho, wo) = g.out_hw();
        let ckk = g.c * g.k * g.k;
        let mut cols = vec![f32::NAN; ckk * ho * wo];
        for oy0 in (0..ho).step_by(band) {
            let rows = band.min(ho - oy0);
            let mut part = vec![f32::NAN; ckk * rows * wo];
            im2col_rows(&x, g, oy0, rows, &mut part);
            for r in 0..ckk {
                cols[r * ho * wo + oy0 * wo..][..rows * wo]
                    .copy_from_slice(&part[r * rows * wo..][..rows * wo]);
            }
        }
        for ci in 0..g.c {
            for ky in 0..g.k {
                for kx in 0..g.k {
                    for oy in 0..ho {
                        for ox in 0..wo {
                            let (iy, ix) = (
                                (oy * g.s + ky) as isize - g.p as isize,
                                (ox * g.s + kx) as isize - g.p as isize,
                            );
                            let inside =
                                (0..g.h as isize).contains(&iy) && (0..g.w as isize).contains(&ix);
                            let want = if inside {
                                x[ci * g.h * g.w + iy as usize * g.w + ix as usize]
                            } else {
                                0.0
                            };
                            assert_eq!(
                                cols[((ci * g.k + ky) * g.k + kx) * ho * wo + oy * wo + ox],
                                want,
                                "{g:?} band {band} c{ci} k{ky}{kx} o{oy},{ox}"
                            );
                        }
                    }
                }
            }
        }
    }
}
