//! The YOLOv9 detection head: per-level box (DFL) and class branches, anchor points and the
//! decoding to `[B, 4 + nc, A]`.
//!
//! Reference code: Ultralytics `nn/modules/head.py::Detect` (legacy head, as built from
//! `yolov9*.yaml`) and the official `models/yolo.py::DDetect`; `ultralytics/utils/tal.py`
//! (`make_anchors`, `dist2bbox`); `shared/design/yolov9.md` §3.

use burn::config::Config;
use burn::module::Param;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, softmax};

use crate::blocks::{Conv, ConvConfig, cat_channels, conv_macs, ops_spec};
use crate::ops;

/// Number of DFL bins per box side (`reg_max = 16`, both repositories).
pub const REG_MAX: usize = 16;

/// Strides of the three levels P3, P4, P5 (both repositories compute them with a dummy forward
/// and get 8, 16, 32; they are not stored in checkpoints).
pub const STRIDES: [usize; 3] = [8, 16, 32];

/// Which head the checkpoint family uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeadFlavour {
    /// Ultralytics `Detect` (legacy): box tower `c2 = max(16, ch0/4, 4·reg_max)`, class tower
    /// `c3 = max(ch0, min(nc, 100))`, no groups. The head of `yolov9t.pt` / `yolov9s.pt`.
    Detect,
    /// Official `DDetect` (WongKinYiu/yolov9): `c2 = make_divisible(max(ch0/4, 4·reg_max, 16), 4)`,
    /// `c3 = max(ch0, min(2·nc, 128))`, and the box tower's second 3×3 and last 1×1 convs in 4
    /// groups (one per box side). The head of `gelan-*.pt` / `yolov9-*-converted.pt`.
    DDetect,
}

impl HeadFlavour {
    /// `(c2, c3, box_groups)`: box-tower width, class-tower width and the box tower's groups for
    /// P3 width `ch0` and `nc` classes (yolov9.md §3.1).
    pub fn widths(self, ch0: usize, nc: usize) -> (usize, usize, usize) {
        match self {
            HeadFlavour::Detect => ((ch0 / 4).max(4 * REG_MAX).max(16), ch0.max(nc.min(100)), 1),
            HeadFlavour::DDetect => {
                let c2 = (ch0 / 4).max(4 * REG_MAX).max(16).div_ceil(4) * 4;
                (c2, ch0.max((2 * nc).min(128)), 4)
            }
        }
    }
}

/// One element of a head branch's `nn.Sequential`: indices 0 and 1 are [`Conv`] blocks, index 2
/// the plain output `Conv2d` with bias (`cv2.i.2.weight`, `cv2.i.2.bias`).
// A few dozen of these exist per network; boxing would only add indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum HeadStage {
    /// `cv*.i.0`, `cv*.i.1`.
    Conv(Conv),
    /// `cv*.i.2`.
    Out(Conv2d),
}

impl HeadStage {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            HeadStage::Conv(m) => m.forward(x),
            HeadStage::Out(m) => out_forward_fused(m, &x).unwrap_or_else(|| m.forward(x)),
        }
    }

    fn fuse(self) -> Self {
        match self {
            HeadStage::Conv(m) => HeadStage::Conv(m.fuse()),
            out => out,
        }
    }

    fn macs(&self, hw: [usize; 2]) -> u64 {
        match self {
            HeadStage::Conv(m) => m.macs(hw),
            HeadStage::Out(m) => conv_macs(m, hw),
        }
    }
}

/// The output conv in training, through [`ops::conv_bias`] (one graph node, the GEMM
/// gradients) when it applies: fast ops on, an autodiff device, a bias.
fn out_forward_fused(conv: &Conv2d, x: &Tensor<4>) -> Option<Tensor<4>> {
    if !x.device().is_autodiff() {
        return None;
    }
    let bias = conv.bias.as_ref()?.val();
    ops::conv_bias(x, &conv.weight.val(), &bias, ops_spec(conv)?)
}

fn branch(
    c_in: usize,
    width: usize,
    groups: usize,
    c_out: usize,
    device: &Device,
) -> Vec<HeadStage> {
    vec![
        HeadStage::Conv(ConvConfig::new(c_in, width).with_k(3).init(device)),
        HeadStage::Conv(
            ConvConfig::new(width, width)
                .with_k(3)
                .with_g(groups)
                .init(device),
        ),
        HeadStage::Out(
            Conv2dConfig::new([width, c_out], [1, 1])
                .with_groups(groups)
                .with_padding(PaddingConfig2d::Valid)
                .init(device),
        ),
    ]
}

/// The `DFL` module: a fixed 1×1 convolution 16 → 1 whose weight is `[0, 1, …, 15]`, i.e. the
/// expectation of the softmax distribution over bins. Kept as a (frozen) parameter because
/// checkpoints carry it (`dfl.conv.weight`, shape `[1, 16, 1, 1]`).
#[derive(Module, Debug)]
pub struct Dfl {
    /// The fixed projection.
    pub conv: Conv2d,
}

impl Dfl {
    /// Build the block.
    fn new(device: &Device) -> Self {
        let mut conv = Conv2dConfig::new([REG_MAX, 1], [1, 1])
            .with_bias(false)
            .init(device);
        let weight = bins(device).reshape([1, REG_MAX, 1, 1]);
        conv.weight = Param::from_tensor(weight).set_require_grad(false);
        Dfl { conv }
    }

    /// ```text
    /// d_side = Σ_k k · softmax_k(logits_side)
    /// ```
    /// # Shapes
    /// `[B, 4·16, A]` (side-major: channel = side·16 + bin) → `[B, 4, A]` in grid units.
    pub fn forward(&self, box_logits: Tensor<3>) -> Tensor<3> {
        expectation(box_logits, self.conv.weight.val().reshape([REG_MAX]))
    }
}

/// `[0, 1, …, REG_MAX − 1]`: the DFL projection.
fn bins(device: &Device) -> Tensor<1> {
    let bins: Vec<f32> = (0..REG_MAX).map(|k| k as f32).collect();
    Tensor::<1>::from_floats(bins.as_slice(), device)
}

/// `Σ_k w_k · softmax_k(logits_side)` for each side, with Burn's operations.
fn expectation(box_logits: Tensor<3>, w: Tensor<1>) -> Tensor<3> {
    let [b, _, a] = box_logits.dims();
    let p = softmax(box_logits.reshape([b, 4, REG_MAX, a]), 2);
    (p * w.reshape([1, 1, REG_MAX, 1]))
        .sum_dim(2)
        .reshape([b, 4, a])
}

/// [`Dfl::forward`] without the module (the loss's box decode): `Σ_k k · softmax_k` over each
/// side's bins, through [`ops::dfl_expectation`] on Flex.
///
/// # Shapes
/// `[B, 4·16, A]` → `[B, 4, A]` in grid units.
pub fn expected_distances(box_logits: Tensor<3>) -> Tensor<3> {
    if let Some(d) = ops::enabled()
        .then(|| ops::dfl_expectation(&box_logits, REG_MAX))
        .flatten()
    {
        return d;
    }
    let device = box_logits.device();
    expectation(box_logits, bins(&device))
}

/// The detection head (`Detect` or `DDetect`) over the three levels P3, P4, P5.
#[derive(Module, Debug)]
pub struct Detect {
    /// Box branches, one per level: `[Conv3×3, Conv3×3, Conv2d 1×1 → 64]`.
    pub cv2: Vec<Vec<HeadStage>>,
    /// Class branches, one per level: `[Conv3×3, Conv3×3, Conv2d 1×1 → nc]`.
    pub cv3: Vec<Vec<HeadStage>>,
    /// The fixed DFL projection.
    pub dfl: Dfl,
    nc: usize,
}

/// The head's raw per-level maps, as training losses take them: the box and class branches'
/// outputs, kept apart (the loss and the decoder flatten each on its own, so the Ultralytics
/// `cat[box, cls]` of a level is only built where asked for, by [`HeadMaps::levels`]).
#[derive(Debug, Clone)]
pub struct HeadMaps {
    /// `[B, 4·16, H_i, W_i]` DFL logits for P3, P4, P5.
    pub boxes: Vec<Tensor<4>>,
    /// `[B, nc, H_i, W_i]` class logits for P3, P4, P5.
    pub classes: Vec<Tensor<4>>,
}

impl HeadMaps {
    /// `[B, 4·16 + nc, H_i, W_i]` per level: DFL logits then class logits (Ultralytics' `Detect`
    /// training output).
    pub fn levels(&self) -> Vec<Tensor<4>> {
        self.boxes
            .iter()
            .zip(&self.classes)
            .map(|(b, c)| cat_channels(vec![b.clone(), c.clone()]))
            .collect()
    }

    /// Each level's `[H_i, W_i]`.
    pub fn shapes(&self) -> Vec<[usize; 2]> {
        self.boxes
            .iter()
            .map(|m| {
                let [_, _, h, w] = m.dims();
                [h, w]
            })
            .collect()
    }

    /// `([B, 64, A], [B, nc, A])`: the box and class logits of all levels end to end along the
    /// anchors (A = Σ H_i·W_i, each level row-major).
    pub fn flat(&self) -> (Tensor<3>, Tensor<3>) {
        (flatten(&self.boxes), flatten(&self.classes))
    }
}

/// `cat([m.flatten(2) for m in levels], 2)`, through [`ops::flatten_levels`] on Flex.
fn flatten(levels: &[Tensor<4>]) -> Tensor<3> {
    if let Some(t) = ops::enabled()
        .then(|| ops::flatten_levels(levels))
        .flatten()
    {
        return t;
    }
    let flat = levels
        .iter()
        .map(|m| {
            let [b, c, h, w] = m.dims();
            m.clone().reshape([b, c, h * w])
        })
        .collect();
    Tensor::cat(flat, 2)
}

/// Decoded predictions (what the exported ONNX graph returns as `output0`, plus the logits).
#[derive(Debug, Clone)]
pub struct Decoded {
    /// `[B, 4 + nc, A]`: rows 0–3 box centre x, y, width, height in input pixels, then sigmoid
    /// class scores. A = Σ H_i·W_i, levels P3, P4, P5 in order, each row-major.
    pub output: Tensor<3>,
    /// `[B, 64, A]` raw DFL logits (4 sides × 16 bins).
    pub box_logits: Tensor<3>,
    /// `[B, nc, A]` class logits (before the sigmoid).
    pub cls_logits: Tensor<3>,
}

/// Configuration of [`Detect`]; [`DetectConfig::init`] builds it.
#[derive(Config, Debug)]
pub struct DetectConfig {
    /// Ultralytics `Detect` or the official `DDetect`.
    pub flavour: HeadFlavour,
    /// Input channels of P3, P4, P5.
    pub ch: [usize; 3],
    /// Classes.
    pub nc: usize,
}

impl DetectConfig {
    /// Build the head for input channels `ch` (P3, P4, P5) and `nc` classes.
    pub fn init(&self, device: &Device) -> Detect {
        let &Self { flavour, ch, nc } = self;
        let (c2, c3, groups) = flavour.widths(ch[0], nc);
        let mut head = Detect {
            cv2: ch
                .iter()
                .map(|&x| branch(x, c2, groups, 4 * REG_MAX, device))
                .collect(),
            cv3: ch.iter().map(|&x| branch(x, c3, 1, nc, device)).collect(),
            dfl: Dfl::new(device),
            nc,
        };
        head.init_box_bias();
        head.init_class_bias();
        head
    }
}

impl Detect {
    /// Number of classes.
    pub fn nc(&self) -> usize {
        self.nc
    }

    fn set_out_bias(stages: &mut [HeadStage], value: f32) {
        if let Some(HeadStage::Out(conv)) = stages.last_mut()
            && let Some(bias) = conv.bias.take()
        {
            let dims = bias.dims();
            let device = bias.device();
            conv.bias = Some(Param::from_tensor(Tensor::full(dims, value, &device)));
        }
    }

    /// Box output bias = 1.0 (`Detect.bias_init`, official and Ultralytics 8.2/8.3).
    fn init_box_bias(&mut self) {
        for stages in &mut self.cv2 {
            Self::set_out_bias(stages, 1.0);
        }
    }

    /// The standard class-bias prior of `Detect.bias_init`: about 5 objects per 640² image,
    /// `b = ln(5 / nc / (640 / s)²)` for stride s (−11.54, −10.15, −8.76 for nc = 80).
    pub fn init_class_bias(&mut self) {
        let nc = self.nc as f64;
        for (stages, s) in self.cv3.iter_mut().zip(STRIDES) {
            let prior = (5.0 / nc / (640.0 / s as f64).powi(2)).ln();
            Self::set_out_bias(stages, prior as f32);
        }
    }

    /// ```text
    /// box_i = cv2_i(x_i);  cls_i = cv3_i(x_i)
    /// ```
    /// # Shapes
    /// `x_i = [B, ch_i, H_i, W_i]` → `[B, 64, H_i, W_i]` and `[B, nc, H_i, W_i]`.
    pub fn forward_maps(&self, xs: [Tensor<4>; 3]) -> HeadMaps {
        let (mut boxes, mut classes) = (Vec::new(), Vec::new());
        for (x, (b, c)) in xs.into_iter().zip(self.cv2.iter().zip(&self.cv3)) {
            boxes.push(b.iter().fold(x.clone(), |t, s| s.forward(t)));
            classes.push(c.iter().fold(x, |t, s| s.forward(t)));
        }
        HeadMaps { boxes, classes }
    }

    /// Decode the raw maps: DFL expectation, anchor points (cell centres), `dist2bbox` to xywh,
    /// times the stride, and sigmoid class scores.
    ///
    /// ```text
    /// (l, t, r, b) = DFL(box);  x1y1 = p − (l, t);  x2y2 = p + (r, b)
    /// xywh = ((x1y1 + x2y2)/2, x2y2 − x1y1) · stride;   scores = σ(cls)
    /// ```
    /// # Shapes
    /// levels `[B, 64, H_i, W_i]` and `[B, nc, H_i, W_i]` → output `[B, 4 + nc, A]`, A = Σ H_i W_i.
    pub fn decode(&self, maps: &HeadMaps) -> Decoded {
        let device = maps.boxes[0].device();
        let (box_logits, cls_logits) = maps.flat();
        let shapes = maps.shapes();
        let (points, strides) = anchors(&shapes, &device);
        let dist = self.dfl.forward(box_logits.clone());
        let mut sides = dist.chunk(2, 1);
        let rb = sides.pop().expect("rb");
        let lt = sides.pop().expect("lt");
        let x1y1 = points.clone() - lt;
        let x2y2 = points + rb;
        let centre = (x1y1.clone() + x2y2.clone()) / 2.0;
        let size = x2y2 - x1y1;
        let xywh = Tensor::cat(vec![centre, size], 1) * strides;
        let output = Tensor::cat(vec![xywh, sigmoid(cls_logits.clone())], 1);
        Decoded {
            output,
            box_logits,
            cls_logits,
        }
    }

    pub(crate) fn fuse(self) -> Self {
        Detect {
            cv2: self
                .cv2
                .into_iter()
                .map(|v| v.into_iter().map(HeadStage::fuse).collect())
                .collect(),
            cv3: self
                .cv3
                .into_iter()
                .map(|v| v.into_iter().map(HeadStage::fuse).collect())
                .collect(),
            ..self
        }
    }

    pub(crate) fn macs(&self, hws: [[usize; 2]; 3]) -> u64 {
        self.cv2
            .iter()
            .chain(&self.cv3)
            .zip(hws.iter().chain(&hws))
            .map(|(stages, &hw)| stages.iter().map(|s| s.macs(hw)).sum::<u64>())
            .sum()
    }
}

/// Anchor points (`make_anchors`, offset 0.5) and their strides for levels of the given sizes.
///
/// # Shapes
/// → points `[1, 2, A]` (x, y in grid units of their level), strides `[1, 1, A]`.
pub fn anchors(shapes: &[[usize; 2]], device: &Device) -> (Tensor<3>, Tensor<3>) {
    let total: usize = shapes.iter().map(|[h, w]| h * w).sum();
    let (xs, ss) = anchor_values(shapes);
    let points = Tensor::<1>::from_floats(xs.as_slice(), device).reshape([1, 2, total]);
    let strides = Tensor::<1>::from_floats(ss.as_slice(), device).reshape([1, 1, total]);
    (points, strides)
}

/// Anchor points `[2, A]` (x row then y row, grid units, cell centres) and strides `[A]` of the
/// levels `shapes` (`[h, w]` each) as plain values: what [`anchors`] puts in tensors and the ONNX
/// writer stores as constants.
pub(crate) fn anchor_values(shapes: &[[usize; 2]]) -> (Vec<f32>, Vec<f32>) {
    let total: usize = shapes.iter().map(|[h, w]| h * w).sum();
    let mut xs = Vec::with_capacity(2 * total);
    let mut ys = Vec::with_capacity(total);
    let mut ss = Vec::with_capacity(total);
    for (&[h, w], stride) in shapes.iter().zip(STRIDES) {
        for y in 0..h {
            for x in 0..w {
                xs.push(x as f32 + 0.5);
                ys.push(y as f32 + 0.5);
                ss.push(stride as f32);
            }
        }
    }
    xs.extend(ys);
    (xs, ss)
}
