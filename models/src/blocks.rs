//! The YOLOv9 building blocks (paper: Wang, Yeh, Liao, "YOLOv9: Learning What You Want to Learn
//! Using Programmable Gradient Information", arXiv 2402.13616).
//!
//! Reference code followed: `ultralytics/nn/modules/{conv,block}.py` (8.2.103 … 8.4.190) and
//! `WongKinYiu/yolov9 models/common.py` (HEAD 5b1ea9a); see `shared/design/yolov9.md` §2.
//! Field names are the PyTorch attribute names (`conv`, `bn`, `cv1`, `m`, `conv1`, …), so a
//! checkpoint's state-dict keys are this module tree's paths. The one rename, BatchNorm
//! `weight`/`bias` → Burn's `gamma`/`beta`, happens in [`crate::weights`].
//!
//! Every block has a `fuse` that returns the inference form (BatchNorm folded into the
//! convolution, RepConvN's two branches merged); the math is in [`crate::fuse`].

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::silu;
use burn::tensor::module::{avg_pool2d, max_pool2d};
use burn::tensor::ops::{AvgPoolOptions, MaxPoolOptions};

use crate::{fuse, ops};

/// Activation after a [`Conv`]'s BatchNorm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Activation {
    /// `x · sigmoid(x)`, the YOLOv9 default (`Conv.default_act = nn.SiLU()`).
    Silu,
    /// No activation (`act=False`: the two branches inside RepConvN).
    Identity,
}

/// SiLU through [`ops::silu`] on Flex (training and inference), Burn's own elsewhere.
fn fast_silu(x: Tensor<4>) -> Tensor<4> {
    match ops::enabled().then(|| ops::silu(&x)).flatten() {
        Some(y) => y,
        None => silu(x),
    }
}

/// `cat(parts, 1)` through [`ops::cat_channels`] on Flex (training and inference), Burn's own
/// elsewhere.
pub(crate) fn cat_channels(parts: Vec<Tensor<4>>) -> Tensor<4> {
    match ops::enabled().then(|| ops::cat_channels(&parts)).flatten() {
        Some(y) => y,
        None => Tensor::cat(parts, 1),
    }
}

/// Multiply-accumulate count of a convolution (what FLOP counters report as MACs).
pub(crate) fn conv_macs(conv: &Conv2d, out_hw: [usize; 2]) -> u64 {
    let [c_out, c_in_per_group, kh, kw] = conv.weight.dims();
    (c_out * c_in_per_group * kh * kw * out_hw[0] * out_hw[1]) as u64
}

/// Output size of a `k×k` convolution with stride `s` and padding `k/2`.
pub(crate) fn conv_out(hw: [usize; 2], k: usize, s: usize) -> [usize; 2] {
    hw.map(|d| (d + 2 * (k / 2) - k) / s + 1)
}

/// The fast ops' form of a convolution, when they are on and it has one: ungrouped, undilated,
/// square stride, and "same" padding (`k / 2` on every side; none for a 1×1).
pub(crate) fn ops_spec(conv: &Conv2d) -> Option<ops::ConvSpec> {
    let p = conv.kernel_size[0] / 2;
    let same = conv.padding == PaddingConfig2d::Explicit(p, p, p, p)
        || (p == 0 && conv.padding == PaddingConfig2d::Valid);
    if !ops::enabled()
        || conv.groups != 1
        || conv.dilation != [1, 1]
        || conv.stride[0] != conv.stride[1]
        || !same
    {
        return None;
    }
    Some(ops::ConvSpec {
        stride: conv.stride[0],
        padding: p,
    })
}

/// Configuration of [`Conv`]: `Conv2d(c1, c2, k, s, padding k/2, groups g, bias=False)` →
/// `BatchNorm2d(c2)` → activation.
#[derive(Config, Debug)]
pub struct ConvConfig {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
    /// Kernel size (square).
    #[config(default = 1)]
    pub k: usize,
    /// Stride.
    #[config(default = 1)]
    pub s: usize,
    /// Channel groups.
    #[config(default = 1)]
    pub g: usize,
    /// Activation after the BatchNorm.
    #[config(default = "Activation::Silu")]
    pub act: Activation,
    /// BatchNorm epsilon: Ultralytics/official `initialize_weights` set `eps = 1e-3`.
    #[config(default = 1e-3)]
    pub bn_eps: f64,
    /// BatchNorm momentum (PyTorch convention, weight of the new batch): `initialize_weights`
    /// sets `momentum = 0.03`.
    #[config(default = 0.03)]
    pub bn_momentum: f64,
}

impl ConvConfig {
    /// Build the block with PyTorch-default initialisation (Kaiming-uniform, a = √5).
    pub fn init(&self, device: &Device) -> Conv {
        let p = self.k / 2;
        let conv = Conv2dConfig::new([self.c1, self.c2], [self.k, self.k])
            .with_stride([self.s, self.s])
            .with_groups(self.g)
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_bias(false)
            .init(device);
        let bn = BatchNormConfig::new(self.c2)
            .with_epsilon(self.bn_eps)
            .with_momentum(self.bn_momentum)
            .init(device);
        Conv {
            conv,
            bn: Some(bn),
            act: self.act,
        }
    }
}

/// `Conv` (both repositories): convolution, BatchNorm, SiLU. After [`Conv::fuse`] the BatchNorm
/// is folded into the convolution's weight and bias (`bn` is `None`), as Ultralytics'
/// `fuse_conv_and_bn` does, so fused keys are `conv.weight` / `conv.bias`.
#[derive(Module, Debug)]
pub struct Conv {
    /// The convolution (`conv.weight`, and `conv.bias` once fused).
    pub conv: Conv2d,
    /// The BatchNorm (`bn.*`); `None` once fused.
    pub bn: Option<BatchNorm>,
    #[module(skip)]
    act: Activation,
}

impl Conv {
    /// ```text
    /// y = act(BN(W ∗ x))
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H', W']` with `H' = (H + 2⌊k/2⌋ − k)/s + 1`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        if let Some(y) = self.forward_fused(&x).or_else(|| self.forward_eval(&x)) {
            return y;
        }
        let y = self.conv.forward(x);
        let y = match &self.bn {
            Some(bn) => bn.forward(y),
            None => y,
        };
        match self.act {
            Activation::Silu => silu(y),
            Activation::Identity => y,
        }
    }

    /// The training path through [`ops::conv_bn_act`] (one graph node, hand-written backward),
    /// when it applies: fast ops on, BatchNorm present and training on an autodiff device, an
    /// ungrouped undilated convolution. Updates the running statistics exactly as Burn's
    /// `BatchNorm::forward_train` does (momentum-weighted, biased batch variance).
    fn forward_fused(&self, x: &Tensor<4>) -> Option<Tensor<4>> {
        let bn = self.bn.as_ref()?;
        let conv = &self.conv;
        if !x.device().is_autodiff() || !bn.training.is_enabled() || conv.bias.is_some() {
            return None;
        }
        let (spec, act) = self.ops_form()?;
        let out = ops::conv_bn_act(
            x,
            &conv.weight.val(),
            &bn.gamma.val(),
            &bn.beta.val(),
            spec,
            bn.epsilon,
            act,
        )?;
        let device = x.device();
        let m = bn.momentum;
        let mean = bn
            .running_mean
            .value_sync()
            .to_device(&device)
            .mul_scalar(1.0 - m)
            .add(out.mean.detach().mul_scalar(m));
        let var = bn
            .running_var
            .value_sync()
            .to_device(&device)
            .mul_scalar(1.0 - m)
            .add(out.variance.detach().mul_scalar(m));
        bn.running_mean.update(mean.detach());
        bn.running_var.update(var.detach());
        Some(out.output)
    }

    /// The inference path through [`ops::conv_affine_act`] (validation, `eval`), when it applies:
    /// fast ops on, a plain device (Burn's BatchNorm then uses its running statistics), a
    /// BatchNorm or a folded bias (not both), an ungrouped undilated convolution.
    fn forward_eval(&self, x: &Tensor<4>) -> Option<Tensor<4>> {
        if x.device().is_autodiff() {
            return None;
        }
        let (spec, act) = self.ops_form()?;
        let conv = &self.conv;
        let weight = conv.weight.val();
        match (&self.bn, &conv.bias) {
            (Some(bn), None) => {
                let (gamma, beta) = (bn.gamma.val(), bn.beta.val());
                let (mean, var) = (bn.running_mean.value(), bn.running_var.value());
                let affine = ops::EvalAffine::BatchNorm {
                    gamma: &gamma,
                    beta: &beta,
                    mean: &mean,
                    var: &var,
                    epsilon: bn.epsilon,
                };
                ops::conv_affine_act(x, &weight, affine, spec, act)
            }
            (None, Some(bias)) => {
                let bias = bias.val();
                ops::conv_affine_act(x, &weight, ops::EvalAffine::Bias(&bias), spec, act)
            }
            _ => None,
        }
    }

    /// This block's convolution and activation as `gazegate_models::ops` takes them, when the
    /// fast ops are on and the convolution is one they implement: ungrouped, undilated, square
    /// stride, padding `k/2` on every side.
    fn ops_form(&self) -> Option<(ops::ConvSpec, ops::Act)> {
        let act = match self.act {
            Activation::Silu => ops::Act::Silu,
            Activation::Identity => ops::Act::Identity,
        };
        Some((ops_spec(&self.conv)?, act))
    }

    /// The activation after the BatchNorm.
    pub fn activation(&self) -> Activation {
        self.act
    }

    /// The inference form: BatchNorm folded into the convolution.
    pub fn fuse(self) -> Self {
        match self.bn {
            None => self,
            Some(bn) => Conv {
                conv: fuse::fold_batch_norm(self.conv, &bn),
                bn: None,
                act: self.act,
            },
        }
    }

    pub(crate) fn out_hw(&self, hw: [usize; 2]) -> [usize; 2] {
        conv_out(hw, self.conv.kernel_size[0], self.conv.stride[0])
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        conv_macs(&self.conv, self.out_hw(hw))
    }
}

/// `RepConvN` (official) / `RepConv` (Ultralytics, `bn=False`): a 3×3 and a 1×1 Conv+BN without
/// activation, summed, then SiLU. No identity branch. [`RepConvN::fuse`] merges both into one 3×3
/// convolution with bias stored as `conv` (the name RepConv's own `fuse_convs` gives it).
#[derive(Module, Debug)]
pub struct RepConvN {
    /// 3×3 branch (`conv1.conv.weight`, `conv1.bn.*`); `None` once fused.
    pub conv1: Option<Conv>,
    /// 1×1 branch (`conv2.*`); `None` once fused.
    pub conv2: Option<Conv>,
    /// The merged 3×3 convolution with bias, present only when fused.
    pub conv: Option<Conv2d>,
}

/// Configuration of [`RepConvN`]; [`RepConvNConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct RepConvNConfig {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
}

impl RepConvNConfig {
    /// Build `RepConvN(c1, c2, k=3, s=1, p=1)`.
    pub fn init(&self, device: &Device) -> RepConvN {
        let &Self { c1, c2 } = self;
        let branch = |k| {
            ConvConfig::new(c1, c2)
                .with_k(k)
                .with_act(Activation::Identity)
                .init(device)
        };
        RepConvN {
            conv1: Some(branch(3)),
            conv2: Some(branch(1)),
            conv: None,
        }
    }
}

impl RepConvN {
    /// ```text
    /// y = SiLU(BN1(W3 ∗ x) + BN2(W1 ∗ x))        (unfused)
    /// y = SiLU(W ∗ x + b)                          (fused)
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match (&self.conv, &self.conv1, &self.conv2) {
            (Some(conv), _, _) => silu(conv.forward(x)),
            (None, Some(a), Some(b)) => fast_silu(a.forward(x.clone()) + b.forward(x)),
            _ => unreachable!("RepConvN holds either both branches or the fused conv"),
        }
    }

    /// The inference form: one 3×3 convolution with bias.
    pub fn fuse(self) -> Self {
        match (self.conv1, self.conv2) {
            (Some(a), Some(b)) => {
                let merged = fuse::merge_rep_branches(a.fuse().conv, b.fuse().conv);
                RepConvN {
                    conv1: None,
                    conv2: None,
                    conv: Some(merged),
                }
            }
            (conv1, conv2) => RepConvN {
                conv1,
                conv2,
                conv: self.conv,
            },
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        match (&self.conv, &self.conv1, &self.conv2) {
            (Some(conv), _, _) => conv_macs(conv, hw),
            (None, Some(a), Some(b)) => a.macs(hw) + b.macs(hw),
            _ => 0,
        }
    }
}

/// `RepNBottleneck(c, c, shortcut=True, e=1.0)` / Ultralytics `RepBottleneck`:
/// `x + cv2(cv1(x))` with `cv1` a [`RepConvN`] and `cv2` a 3×3 [`Conv`].
#[derive(Module, Debug)]
pub struct RepNBottleneck {
    /// The RepConvN.
    pub cv1: RepConvN,
    /// The 3×3 Conv.
    pub cv2: Conv,
}

/// Configuration of [`RepNBottleneck`]; [`RepNBottleneckConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct RepNBottleneckConfig {
    /// Channels in and out.
    pub c: usize,
}

impl RepNBottleneckConfig {
    /// Build the bottleneck on `c` channels (residual always on, since c1 == c2).
    pub fn init(&self, device: &Device) -> RepNBottleneck {
        let &Self { c } = self;
        RepNBottleneck {
            cv1: RepConvNConfig::new(c, c).init(device),
            cv2: ConvConfig::new(c, c).with_k(3).init(device),
        }
    }
}

impl RepNBottleneck {
    /// ```text
    /// y = x + cv2(cv1(x))
    /// ```
    /// # Shapes
    /// `[N, c, H, W]` → `[N, c, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        x.clone() + self.cv2.forward(self.cv1.forward(x))
    }

    pub(crate) fn fuse(self) -> Self {
        RepNBottleneck {
            cv1: self.cv1.fuse(),
            cv2: self.cv2.fuse(),
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        self.cv1.macs(hw) + self.cv2.macs(hw)
    }
}

/// `RepNCSP(c1, c2, n)` / Ultralytics `RepCSP`: a CSP block with hidden width `h = c2/2`.
#[derive(Module, Debug)]
pub struct RepNCsp {
    /// 1×1 Conv c1 → h, feeding the bottlenecks.
    pub cv1: Conv,
    /// 1×1 Conv c1 → h, the bypass.
    pub cv2: Conv,
    /// 1×1 Conv 2h → c2 over `cat[m(cv1(x)), cv2(x)]`.
    pub cv3: Conv,
    /// `n` bottlenecks on `h` channels.
    pub m: Vec<RepNBottleneck>,
}

/// Configuration of [`RepNCsp`]; [`RepNCspConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct RepNCspConfig {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
    /// RepNBottlenecks in each RepNCSP.
    pub n: usize,
}

impl RepNCspConfig {
    /// Build `RepNCSP(c1, c2, n)`.
    pub fn init(&self, device: &Device) -> RepNCsp {
        let &Self { c1, c2, n } = self;
        let h = c2 / 2;
        RepNCsp {
            cv1: ConvConfig::new(c1, h).init(device),
            cv2: ConvConfig::new(c1, h).init(device),
            cv3: ConvConfig::new(2 * h, c2).init(device),
            m: (0..n)
                .map(|_| RepNBottleneckConfig::new(h).init(device))
                .collect(),
        }
    }
}

impl RepNCsp {
    /// ```text
    /// y = cv3(cat[m_n(…m_1(cv1(x))), cv2(x)])
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let a = self
            .m
            .iter()
            .fold(self.cv1.forward(x.clone()), |y, b| b.forward(y));
        self.cv3.forward(cat_channels(vec![a, self.cv2.forward(x)]))
    }

    pub(crate) fn fuse(self) -> Self {
        RepNCsp {
            cv1: self.cv1.fuse(),
            cv2: self.cv2.fuse(),
            cv3: self.cv3.fuse(),
            m: self.m.into_iter().map(RepNBottleneck::fuse).collect(),
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        self.cv1.macs(hw)
            + self.cv2.macs(hw)
            + self.cv3.macs(hw)
            + self.m.iter().map(|b| b.macs(hw)).sum::<u64>()
    }
}

/// One element of RepNCSPELAN4's `cv2` / `cv3` sequentials: index 0 is a [`RepNCsp`], index 1 a
/// 3×3 [`Conv`]. An enum in a `Vec` keeps the PyTorch `nn.Sequential` indices (`cv2.0.*`,
/// `cv2.1.*`) as the module paths (the variant name is skipped in paths).
// A few dozen of these exist per network; boxing would only add indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum ElanStage {
    /// `cv2.0` / `cv3.0`.
    Csp(RepNCsp),
    /// `cv2.1` / `cv3.1`.
    Conv(Conv),
}

impl ElanStage {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            ElanStage::Csp(m) => m.forward(x),
            ElanStage::Conv(m) => m.forward(x),
        }
    }

    pub(crate) fn fuse(self) -> Self {
        match self {
            ElanStage::Csp(m) => ElanStage::Csp(m.fuse()),
            ElanStage::Conv(m) => ElanStage::Conv(m.fuse()),
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        match self {
            ElanStage::Csp(m) => m.macs(hw),
            ElanStage::Conv(m) => m.macs(hw),
        }
    }
}

fn elan_stage(c_in: usize, c: usize, n: usize, device: &Device) -> Vec<ElanStage> {
    vec![
        ElanStage::Csp(RepNCspConfig::new(c_in, c, n).init(device)),
        ElanStage::Conv(ConvConfig::new(c, c).with_k(3).init(device)),
    ]
}

/// `RepNCSPELAN4(c1, c2, c3, c4, n)`: GELAN block with RepNCSP stages.
#[derive(Module, Debug)]
pub struct RepNcspElan4 {
    /// 1×1 Conv c1 → c3, split into halves a, b.
    pub cv1: Conv,
    /// `[RepNCSP(c3/2 → c4, n), Conv3×3(c4)]` on b.
    pub cv2: Vec<ElanStage>,
    /// `[RepNCSP(c4 → c4, n), Conv3×3(c4)]` on the previous output.
    pub cv3: Vec<ElanStage>,
    /// 1×1 Conv (c3 + 2·c4) → c2 over `cat[a, b, c, d]`.
    pub cv4: Conv,
}

/// Configuration of [`RepNcspElan4`]; [`RepNcspElan4Config::init`] builds it.
#[derive(Config, Debug)]
pub struct RepNcspElan4Config {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
    /// Hidden channels (`c3` of the PyTorch signature).
    pub c3: usize,
    /// Channels of each ELAN stage (`c4`).
    pub c4: usize,
    /// RepNBottlenecks in each RepNCSP.
    pub n: usize,
}

impl RepNcspElan4Config {
    /// Build `RepNCSPELAN4(c1, c2, c3, c4, n)`.
    pub fn init(&self, device: &Device) -> RepNcspElan4 {
        let &Self { c1, c2, c3, c4, n } = self;
        RepNcspElan4 {
            cv1: ConvConfig::new(c1, c3).init(device),
            cv2: elan_stage(c3 / 2, c4, n, device),
            cv3: elan_stage(c4, c4, n, device),
            cv4: ConvConfig::new(c3 + 2 * c4, c2).init(device),
        }
    }
}

impl RepNcspElan4 {
    /// ```text
    /// a, b = split(cv1(x));  c = cv2(b);  d = cv3(c);  y = cv4(cat[a, b, c, d])
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = self.cv1.forward(x).chunk(2, 1);
        let c = self.cv2.iter().fold(y[1].clone(), |t, s| s.forward(t));
        let d = self.cv3.iter().fold(c.clone(), |t, s| s.forward(t));
        y.extend([c, d]);
        self.cv4.forward(cat_channels(y))
    }

    pub(crate) fn fuse(self) -> Self {
        RepNcspElan4 {
            cv1: self.cv1.fuse(),
            cv2: self.cv2.into_iter().map(ElanStage::fuse).collect(),
            cv3: self.cv3.into_iter().map(ElanStage::fuse).collect(),
            cv4: self.cv4.fuse(),
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        self.cv1.macs(hw)
            + self
                .cv2
                .iter()
                .chain(&self.cv3)
                .map(|s| s.macs(hw))
                .sum::<u64>()
            + self.cv4.macs(hw)
    }
}

/// `ELAN1(c1, c2, c3, c4)`: the plain-Conv ELAN used at layer 2 of t and s.
#[derive(Module, Debug)]
pub struct Elan1 {
    /// 1×1 Conv c1 → c3, split into halves a, b.
    pub cv1: Conv,
    /// 3×3 Conv c3/2 → c4 on b.
    pub cv2: Conv,
    /// 3×3 Conv c4 → c4.
    pub cv3: Conv,
    /// 1×1 Conv (c3 + 2·c4) → c2.
    pub cv4: Conv,
}

/// Configuration of [`Elan1`]; [`Elan1Config::init`] builds it.
#[derive(Config, Debug)]
pub struct Elan1Config {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
    /// Hidden channels (`c3` of the PyTorch signature).
    pub c3: usize,
    /// Channels of each ELAN stage (`c4`).
    pub c4: usize,
}

impl Elan1Config {
    /// Build `ELAN1(c1, c2, c3, c4)`.
    pub fn init(&self, device: &Device) -> Elan1 {
        let &Self { c1, c2, c3, c4 } = self;
        Elan1 {
            cv1: ConvConfig::new(c1, c3).init(device),
            cv2: ConvConfig::new(c3 / 2, c4).with_k(3).init(device),
            cv3: ConvConfig::new(c4, c4).with_k(3).init(device),
            cv4: ConvConfig::new(c3 + 2 * c4, c2).init(device),
        }
    }
}

impl Elan1 {
    /// ```text
    /// a, b = split(cv1(x));  c = cv2(b);  d = cv3(c);  y = cv4(cat[a, b, c, d])
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = self.cv1.forward(x).chunk(2, 1);
        let c = self.cv2.forward(y[1].clone());
        let d = self.cv3.forward(c.clone());
        y.extend([c, d]);
        self.cv4.forward(cat_channels(y))
    }

    pub(crate) fn fuse(self) -> Self {
        Elan1 {
            cv1: self.cv1.fuse(),
            cv2: self.cv2.fuse(),
            cv3: self.cv3.fuse(),
            cv4: self.cv4.fuse(),
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        self.cv1.macs(hw) + self.cv2.macs(hw) + self.cv3.macs(hw) + self.cv4.macs(hw)
    }
}

/// `avg_pool2d(x, 2, 1, 0, ceil_mode=False, count_include_pad=True)`: the smoothing step of
/// AConv and ADown (H → H − 1); through [`ops::avg_pool_2x2_s1`] on Flex.
fn smooth(x: Tensor<4>) -> Tensor<4> {
    match ops::enabled().then(|| ops::avg_pool_2x2_s1(&x)).flatten() {
        Some(y) => y,
        None => avg_pool2d(x, AvgPoolOptions::new([2, 2]).with_stride([1, 1])),
    }
}

/// `AConv(c1, c2)`: 2×2 average pool (stride 1), then a 3×3 stride-2 Conv. The downsample of t/s/m.
#[derive(Module, Debug)]
pub struct AConv {
    /// 3×3 stride-2 Conv (padding 1).
    pub cv1: Conv,
}

/// Configuration of [`AConv`]; [`AConvConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct AConvConfig {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
}

impl AConvConfig {
    /// Build `AConv(c1, c2)`.
    pub fn init(&self, device: &Device) -> AConv {
        let &Self { c1, c2 } = self;
        AConv {
            cv1: ConvConfig::new(c1, c2).with_k(3).with_s(2).init(device),
        }
    }
}

impl AConv {
    /// ```text
    /// y = cv1(avgpool_{2×2, s1}(x))
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H/2, W/2]` (H, W even).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.cv1.forward(smooth(x))
    }

    pub(crate) fn fuse(self) -> Self {
        AConv {
            cv1: self.cv1.fuse(),
        }
    }

    pub(crate) fn out_hw(&self, hw: [usize; 2]) -> [usize; 2] {
        self.cv1.out_hw(hw.map(|d| d - 1))
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        self.cv1.macs(hw.map(|d| d - 1))
    }
}

/// `ADown(c1, c2)`: the downsample of yolov9-c/e. After the 2×2 average pool, one half of the
/// channels takes a 3×3 stride-2 Conv, the other a 3×3 stride-2 max pool and a 1×1 Conv.
#[derive(Module, Debug)]
pub struct ADown {
    /// 3×3 stride-2 Conv c1/2 → c2/2.
    pub cv1: Conv,
    /// 1×1 Conv c1/2 → c2/2 after the max pool.
    pub cv2: Conv,
}

/// Configuration of [`ADown`]; [`ADownConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct ADownConfig {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
}

impl ADownConfig {
    /// Build `ADown(c1, c2)`.
    pub fn init(&self, device: &Device) -> ADown {
        let &Self { c1, c2 } = self;
        ADown {
            cv1: ConvConfig::new(c1 / 2, c2 / 2)
                .with_k(3)
                .with_s(2)
                .init(device),
            cv2: ConvConfig::new(c1 / 2, c2 / 2).init(device),
        }
    }
}

impl ADown {
    /// ```text
    /// x1, x2 = split(avgpool_{2×2, s1}(x));  y = cat[cv1(x1), cv2(maxpool_{3×3, s2, p1}(x2))]
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H/2, W/2]` (H, W even).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut halves = smooth(x).chunk(2, 1);
        let x2 = halves.pop().expect("two halves");
        let x1 = halves.pop().expect("two halves");
        let x2 = max_pool(x2, ops::Window { k: 3, stride: 2 });
        cat_channels(vec![self.cv1.forward(x1), self.cv2.forward(x2)])
    }

    pub(crate) fn fuse(self) -> Self {
        ADown {
            cv1: self.cv1.fuse(),
            cv2: self.cv2.fuse(),
        }
    }

    pub(crate) fn out_hw(&self, hw: [usize; 2]) -> [usize; 2] {
        self.cv1.out_hw(hw.map(|d| d - 1))
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        let out = self.out_hw(hw);
        self.cv1.macs(hw.map(|d| d - 1)) + self.cv2.macs(out)
    }
}

/// `SPPELAN(c1, c2, c3)`: spatial pyramid pooling as three chained 5×5 max pools.
#[derive(Module, Debug)]
pub struct SppElan {
    /// 1×1 Conv c1 → c3.
    pub cv1: Conv,
    /// 1×1 Conv 4·c3 → c2 over `cat[y0, y1, y2, y3]`.
    pub cv5: Conv,
}

/// Configuration of [`SppElan`]; [`SppElanConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct SppElanConfig {
    /// Input channels.
    pub c1: usize,
    /// Output channels.
    pub c2: usize,
    /// Hidden channels (`c3` of the PyTorch signature).
    pub c3: usize,
}

impl SppElanConfig {
    /// Build `SPPELAN(c1, c2, c3)` (pool kernel 5).
    pub fn init(&self, device: &Device) -> SppElan {
        let &Self { c1, c2, c3 } = self;
        SppElan {
            cv1: ConvConfig::new(c1, c3).init(device),
            cv5: ConvConfig::new(4 * c3, c2).init(device),
        }
    }
}

impl SppElan {
    /// ```text
    /// y0 = cv1(x);  y_{i+1} = maxpool_{5×5, s1, p2}(y_i);  y = cv5(cat[y0, y1, y2, y3])
    /// ```
    /// # Shapes
    /// `[N, c1, H, W]` → `[N, c2, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut ys = vec![self.cv1.forward(x)];
        for _ in 0..3 {
            let next = max_pool(
                ys.last().expect("y0").clone(),
                ops::Window { k: 5, stride: 1 },
            );
            ys.push(next);
        }
        self.cv5.forward(cat_channels(ys))
    }

    pub(crate) fn fuse(self) -> Self {
        SppElan {
            cv1: self.cv1.fuse(),
            cv5: self.cv5.fuse(),
        }
    }

    pub(crate) fn macs(&self, hw: [usize; 2]) -> u64 {
        self.cv1.macs(hw) + self.cv5.macs(hw)
    }
}

/// `max_pool2d(x, k, s, k/2)` (odd `k`, padded with −∞), through [`ops::max_pool`] on Flex.
fn max_pool(x: Tensor<4>, window: ops::Window) -> Tensor<4> {
    if let Some(y) = ops::enabled().then(|| ops::max_pool(&x, window)).flatten() {
        return y;
    }
    let (k, s) = (window.k, window.stride);
    max_pool2d(
        x,
        MaxPoolOptions::new([k, k])
            .with_stride([s, s])
            .with_padding([k / 2, k / 2]),
    )
}

/// Nearest-neighbour ×2 upsampling (`nn.Upsample(None, 2, 'nearest')`): pixel replication,
/// through [`ops::upsample_nearest2`] on Flex.
///
/// # Shapes
/// `[N, C, H, W]` → `[N, C, 2H, 2W]`.
pub fn upsample_nearest2(x: Tensor<4>) -> Tensor<4> {
    if let Some(y) = ops::enabled().then(|| ops::upsample_nearest2(&x)).flatten() {
        return y;
    }
    let [n, c, h, w] = x.dims();
    x.reshape([n, c, h, 1, w, 1])
        .expand([n, c, h, 2, w, 2])
        .reshape([n, c, 2 * h, 2 * w])
}
