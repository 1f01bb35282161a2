//! The YOLOv9 detector, built from one layer table for every size variant.
//!
//! Paper: arXiv 2402.13616. Rows are the Ultralytics layer lists
//! `ultralytics/cfg/models/v9/yolov9{t,s,m,c}.yaml` (8.2.103 … 8.4.190), which for t and s equal
//! the official `WongKinYiu/yolov9 models/detect/gelan-{t,s}.yaml` backbone and neck; only the head
//! differs ([`HeadFlavour`]). All four variants share one topology (same `from` indices, head at
//! layer 22), so the table has one `from` column and one block column per variant.

use burn::config::Config;
use burn::module::Module;
use burn::prelude::*;
use burn::store::ModuleSnapshot;

use crate::blocks::{
    AConv, AConvConfig, ADown, ADownConfig, Conv, ConvConfig, Elan1, Elan1Config, RepNcspElan4,
    RepNcspElan4Config, SppElan, SppElanConfig, cat_channels, upsample_nearest2,
};
use crate::error::Error;
use crate::head::{Decoded, Detect, DetectConfig, HeadFlavour, HeadMaps};

/// The size variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// yolov9-t / gelan-t (2.1 M parameters with the Ultralytics head).
    T,
    /// yolov9-s / gelan-s (7.3 M).
    S,
    /// yolov9-m (20.2 M; AConv downsampling, RepNCSPELAN4 with one bottleneck).
    M,
    /// yolov9-c (25.6 M; ADown downsampling).
    C,
}

impl Variant {
    /// All variants, smallest first.
    pub const ALL: [Variant; 4] = [Variant::T, Variant::S, Variant::M, Variant::C];

    /// The letter used on the command line and in file names.
    pub fn letter(self) -> &'static str {
        match self {
            Variant::T => "t",
            Variant::S => "s",
            Variant::M => "m",
            Variant::C => "c",
        }
    }

    fn column(self) -> usize {
        self as usize
    }
}

impl std::str::FromStr for Variant {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        Variant::ALL
            .into_iter()
            .find(|v| v.letter() == s.trim_start_matches("yolov9").trim_start_matches('-'))
            .ok_or_else(|| Error::UnknownVariant {
                name: s.to_string(),
            })
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "yolov9{}", self.letter())
    }
}

/// One cell of the layer table: a block and its yaml arguments (c2 first, as in the yaml).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Spec {
    /// `Conv [c2, k, s]`.
    Conv(usize, usize, usize),
    /// `AConv [c2]`.
    AConv(usize),
    /// `ADown [c2]`.
    ADown(usize),
    /// `ELAN1 [c2, c3, c4]`.
    Elan1(usize, usize, usize),
    /// `RepNCSPELAN4 [c2, c3, c4, n]`.
    RepNcspElan4(usize, usize, usize, usize),
    /// `SPPELAN [c2, c3]`.
    SppElan(usize, usize),
    /// `nn.Upsample [None, 2, 'nearest']`.
    Upsample,
    /// `Concat [1]`.
    Concat,
    /// `Detect [nc]` / `DDetect [nc]`.
    Detect,
}

impl std::fmt::Display for Spec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Spec::Conv(c2, k, s) => write!(f, "Conv [{c2}, {k}, {s}]"),
            Spec::AConv(c2) => write!(f, "AConv [{c2}]"),
            Spec::ADown(c2) => write!(f, "ADown [{c2}]"),
            Spec::Elan1(c2, c3, c4) => write!(f, "ELAN1 [{c2}, {c3}, {c4}]"),
            Spec::RepNcspElan4(c2, c3, c4, n) => write!(f, "RepNCSPELAN4 [{c2}, {c3}, {c4}, {n}]"),
            Spec::SppElan(c2, c3) => write!(f, "SPPELAN [{c2}, {c3}]"),
            Spec::Upsample => write!(f, "Upsample [None, 2, nearest]"),
            Spec::Concat => write!(f, "Concat [1]"),
            Spec::Detect => write!(f, "Detect [nc]"),
        }
    }
}

use Spec::{
    AConv as AC, ADown as AD, Concat as Cat, Conv as Cv, Detect as Det, Elan1 as E1,
    RepNcspElan4 as R4, SppElan as Spp, Upsample as Up,
};

/// The layer table: `from` (−1 = previous layer) and the block of each variant, columns t, s, m, c.
/// Sources: ultralytics 8.4.190 `cfg/models/v9/yolov9{t,s,m,c}.yaml` (read from the wheel; the
/// m yaml's `AConv [180]` becomes 184 through `make_divisible(c2, 8)`, as in Ultralytics'
/// parser). Parameter counts of the built networks are tested against the yaml headers.
#[rustfmt::skip]
pub const LAYERS: [(&[i32], [Spec; 4]); 23] = [
    //  from          t                       s                        m                         c
    (&[-1],        [Cv(16, 3, 2),          Cv(32, 3, 2),            Cv(32, 3, 2),             Cv(64, 3, 2)]),           // 0  P1/2
    (&[-1],        [Cv(32, 3, 2),          Cv(64, 3, 2),            Cv(64, 3, 2),             Cv(128, 3, 2)]),          // 1  P2/4
    (&[-1],        [E1(32, 32, 16),        E1(64, 64, 32),          R4(128, 128, 64, 1),      R4(256, 128, 64, 1)]),    // 2
    (&[-1],        [AC(64),                AC(128),                 AC(240),                  AD(256)]),                // 3  P3/8
    (&[-1],        [R4(64, 64, 32, 3),     R4(128, 128, 64, 3),     R4(240, 240, 120, 1),     R4(512, 256, 128, 1)]),   // 4
    (&[-1],        [AC(96),                AC(192),                 AC(360),                  AD(512)]),                // 5  P4/16
    (&[-1],        [R4(96, 96, 48, 3),     R4(192, 192, 96, 3),     R4(360, 360, 180, 1),     R4(512, 512, 256, 1)]),   // 6
    (&[-1],        [AC(128),               AC(256),                 AC(480),                  AD(512)]),                // 7  P5/32
    (&[-1],        [R4(128, 128, 64, 3),   R4(256, 256, 128, 3),    R4(480, 480, 240, 1),     R4(512, 512, 256, 1)]),   // 8
    (&[-1],        [Spp(128, 64),          Spp(256, 128),           Spp(480, 240),            Spp(512, 256)]),          // 9
    (&[-1],        [Up,                    Up,                      Up,                       Up]),                     // 10
    (&[-1, 6],     [Cat,                   Cat,                     Cat,                      Cat]),                    // 11 cat backbone P4
    (&[-1],        [R4(96, 96, 48, 3),     R4(192, 192, 96, 3),     R4(360, 360, 180, 1),     R4(512, 512, 256, 1)]),   // 12
    (&[-1],        [Up,                    Up,                      Up,                       Up]),                     // 13
    (&[-1, 4],     [Cat,                   Cat,                     Cat,                      Cat]),                    // 14 cat backbone P3
    (&[-1],        [R4(64, 64, 32, 3),     R4(128, 128, 64, 3),     R4(240, 240, 120, 1),     R4(256, 256, 128, 1)]),   // 15 P3 out
    (&[-1],        [AC(48),                AC(96),                  AC(184),                  AD(256)]),                // 16
    (&[-1, 12],    [Cat,                   Cat,                     Cat,                      Cat]),                    // 17 cat head P4
    (&[-1],        [R4(96, 96, 48, 3),     R4(192, 192, 96, 3),     R4(360, 360, 180, 1),     R4(512, 512, 256, 1)]),   // 18 P4 out
    (&[-1],        [AC(64),                AC(128),                 AC(240),                  AD(512)]),                // 19
    (&[-1, 9],     [Cat,                   Cat,                     Cat,                      Cat]),                    // 20 cat head P5
    (&[-1],        [R4(128, 128, 64, 3),   R4(256, 256, 128, 3),    R4(480, 480, 240, 1),     R4(512, 512, 256, 1)]),   // 21 P5 out
    (&[15, 18, 21], [Det,                  Det,                     Det,                      Det]),                    // 22 head
];

/// Index of the head in the table (checkpoint prefix `model.22.`).
pub const HEAD_INDEX: usize = 22;

/// What to build: variant, classes, head flavour. Saved as JSON with native checkpoints.
#[derive(Config, Debug, PartialEq)]
pub struct YoloV9Config {
    /// Size variant.
    pub variant: Variant,
    /// Number of classes (80 for the COCO checkpoints).
    #[config(default = 80)]
    pub nc: usize,
    /// Head flavour: Ultralytics `Detect` (default) or the official `DDetect`.
    #[config(default = "HeadFlavour::Detect")]
    pub head: HeadFlavour,
}

impl YoloV9Config {
    /// Ultralytics `yolov9t.yaml` with `nc` classes.
    pub fn ultralytics_t(nc: usize) -> Self {
        Self::new(Variant::T).with_nc(nc)
    }

    /// Official `gelan-t.yaml` (= `yolov9-t-converted`) with `nc` classes: same table rows,
    /// `DDetect`.
    pub fn gelan_t(nc: usize) -> Self {
        Self::new(Variant::T)
            .with_nc(nc)
            .with_head(HeadFlavour::DDetect)
    }

    /// Build the network with fresh (PyTorch-default) weights and the head's bias priors.
    pub fn init(&self, device: &Device) -> YoloV9 {
        let col = self.variant.column();
        let mut ch: Vec<usize> = Vec::with_capacity(LAYERS.len());
        let mut model = Vec::with_capacity(LAYERS.len());
        let mut graph = Vec::with_capacity(LAYERS.len());
        for (i, (from, specs)) in LAYERS.iter().enumerate() {
            let input = |f: i32| {
                if f < 0 {
                    if i == 0 { 3 } else { ch[i - 1] }
                } else {
                    ch[f as usize]
                }
            };
            let c1 = input(from[0]);
            let (layer, c_out) = match specs[col] {
                Spec::Conv(c2, k, s) => {
                    let c2 = make_divisible(c2);
                    (
                        Layer::Conv(ConvConfig::new(c1, c2).with_k(k).with_s(s).init(device)),
                        c2,
                    )
                }
                Spec::AConv(c2) => (
                    Layer::AConv(AConvConfig::new(c1, make_divisible(c2)).init(device)),
                    make_divisible(c2),
                ),
                Spec::ADown(c2) => (
                    Layer::ADown(ADownConfig::new(c1, make_divisible(c2)).init(device)),
                    make_divisible(c2),
                ),
                Spec::Elan1(c2, c3, c4) => {
                    let c2 = make_divisible(c2);
                    (
                        Layer::Elan1(Elan1Config::new(c1, c2, c3, c4).init(device)),
                        c2,
                    )
                }
                Spec::RepNcspElan4(c2, c3, c4, n) => {
                    let c2 = make_divisible(c2);
                    (
                        Layer::RepNcspElan4(
                            RepNcspElan4Config::new(c1, c2, c3, c4, n).init(device),
                        ),
                        c2,
                    )
                }
                Spec::SppElan(c2, c3) => {
                    let c2 = make_divisible(c2);
                    (
                        Layer::SppElan(SppElanConfig::new(c1, c2, c3).init(device)),
                        c2,
                    )
                }
                Spec::Upsample => (Layer::Upsample(2), c1),
                Spec::Concat => (Layer::Concat(1), from.iter().map(|&f| input(f)).sum()),
                Spec::Detect => {
                    let levels = [input(from[0]), input(from[1]), input(from[2])];
                    (
                        Layer::Detect(DetectConfig::new(self.head, levels, self.nc).init(device)),
                        0,
                    )
                }
            };
            ch.push(c_out);
            model.push(layer);
            graph.push(from.to_vec());
        }
        YoloV9 {
            model,
            graph,
            config: self.clone(),
        }
    }
}

/// Ultralytics `make_divisible(c2 · width_multiple, 8)` with width multiple 1.0.
fn make_divisible(c: usize) -> usize {
    c.div_ceil(8) * 8
}

/// One layer of the network (the PyTorch `nn.Sequential` element `model.N`).
// A few dozen of these exist per network; boxing would only add indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Layer {
    /// [`Conv`].
    Conv(Conv),
    /// [`AConv`].
    AConv(AConv),
    /// [`ADown`].
    ADown(ADown),
    /// [`Elan1`].
    Elan1(Elan1),
    /// [`RepNcspElan4`].
    RepNcspElan4(RepNcspElan4),
    /// [`SppElan`].
    SppElan(SppElan),
    /// Nearest upsample by the given factor (no parameters).
    Upsample(usize),
    /// Concatenation along the given dimension (no parameters).
    Concat(usize),
    /// The detection head.
    Detect(Detect),
}

impl Layer {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Layer::Conv(m) => m.forward(x),
            Layer::AConv(m) => m.forward(x),
            Layer::ADown(m) => m.forward(x),
            Layer::Elan1(m) => m.forward(x),
            Layer::RepNcspElan4(m) => m.forward(x),
            Layer::SppElan(m) => m.forward(x),
            Layer::Upsample(_) => upsample_nearest2(x),
            Layer::Concat(_) | Layer::Detect(_) => x,
        }
    }

    fn fuse(self) -> Self {
        match self {
            Layer::Conv(m) => Layer::Conv(m.fuse()),
            Layer::AConv(m) => Layer::AConv(m.fuse()),
            Layer::ADown(m) => Layer::ADown(m.fuse()),
            Layer::Elan1(m) => Layer::Elan1(m.fuse()),
            Layer::RepNcspElan4(m) => Layer::RepNcspElan4(m.fuse()),
            Layer::SppElan(m) => Layer::SppElan(m.fuse()),
            Layer::Detect(m) => Layer::Detect(m.fuse()),
            other => other,
        }
    }

    fn out_hw(&self, hw: [usize; 2]) -> [usize; 2] {
        match self {
            Layer::Conv(m) => m.out_hw(hw),
            Layer::AConv(m) => m.out_hw(hw),
            Layer::ADown(m) => m.out_hw(hw),
            Layer::Upsample(f) => hw.map(|d| d * f),
            _ => hw,
        }
    }

    fn macs(&self, hw: [usize; 2]) -> u64 {
        match self {
            Layer::Conv(m) => m.macs(hw),
            Layer::AConv(m) => m.macs(hw),
            Layer::ADown(m) => m.macs(hw),
            Layer::Elan1(m) => m.macs(hw),
            Layer::RepNcspElan4(m) => m.macs(hw),
            Layer::SppElan(m) => m.macs(hw),
            Layer::Upsample(_) | Layer::Concat(_) | Layer::Detect(_) => 0,
        }
    }
}

/// Every output of one forward pass.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// Neck outputs of layers 15, 18, 21 (P3, P4, P5) that feed the head.
    pub neck: [Tensor<4>; 3],
    /// The head's raw per-level maps (training form).
    pub maps: HeadMaps,
    /// Decoded predictions and logits (inference form).
    pub decoded: Decoded,
}

/// One row of [`YoloV9::layer_table`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct LayerInfo {
    /// Layer index (`model.N`).
    pub index: usize,
    /// Input layers (−1 = previous).
    pub from: Vec<i32>,
    /// Block and yaml arguments.
    pub block: String,
    /// Trainable-form parameters (BatchNorm running statistics excluded).
    pub params: usize,
    /// Output `[channels, height, width]`; for the head `[4 + nc, 1, anchors]` (the decoded
    /// output).
    pub out: [usize; 3],
    /// Giga floating-point operations (2 × multiply-accumulates of the convolutions).
    pub gflops: f64,
}

/// YOLOv9: layer list `model` (paths `model.N.…`, as in the PyTorch state dict) plus its graph.
#[derive(Module, Debug)]
pub struct YoloV9 {
    /// The layers, indexed as in the yaml.
    pub model: Vec<Layer>,
    #[module(skip)]
    graph: Vec<Vec<i32>>,
    #[module(skip)]
    config: YoloV9Config,
}

/// Names of BatchNorm running statistics (state, not trainable parameters).
fn is_running_stat(path: &str) -> bool {
    path.ends_with(".running_mean") || path.ends_with(".running_var")
}

/// Number of trainable-form parameter values in a module (BatchNorm running statistics are
/// buffers in PyTorch and are not counted, matching `sum(p.numel() for p in model.parameters())`).
pub fn count_params<M: ModuleSnapshot>(module: &M) -> usize {
    module
        .collect(None, None, true)
        .iter()
        .filter(|t| !is_running_stat(&t.name))
        .map(|t| t.shape.iter().product::<usize>())
        .sum()
}

impl YoloV9 {
    /// The configuration it was built from.
    pub fn config(&self) -> &YoloV9Config {
        &self.config
    }

    /// Number of classes.
    pub fn nc(&self) -> usize {
        self.config.nc
    }

    /// Input layers of each layer (−1 = previous), as in the yaml's `from` column.
    pub(crate) fn graph(&self) -> &[Vec<i32>] {
        &self.graph
    }

    /// The detection head.
    pub fn head(&self) -> &Detect {
        match &self.model[HEAD_INDEX] {
            Layer::Detect(d) => d,
            _ => unreachable!("layer 22 is the head in every variant"),
        }
    }

    pub(crate) fn head_mut(&mut self) -> &mut Detect {
        match &mut self.model[HEAD_INDEX] {
            Layer::Detect(d) => d,
            _ => unreachable!("layer 22 is the head in every variant"),
        }
    }

    /// Trainable-form parameter count (see [`count_params`]).
    pub fn param_count(&self) -> usize {
        count_params(self)
    }

    /// Check an input shape: `[B, 3, H, W]` with H and W positive multiples of 32 (the largest
    /// stride).
    pub fn check_input(dims: [usize; 4]) -> Result<(), Error> {
        let [b, c, h, w] = dims;
        if b == 0 || c != 3 || h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
            return Err(Error::InputShape {
                found: dims.to_vec(),
            });
        }
        Ok(())
    }

    /// Run the network and return every output.
    ///
    /// ```text
    /// P3, P4, P5 = backbone+neck(x);  maps_i = cat[box_i, cls_i];  decoded = decode(maps)
    /// ```
    /// # Shapes
    /// `x = [B, 3, H, W]`, RGB in [0, 1] → neck `[B, c, H/8, W/8]` …, maps `[B, 64 + nc, H/s,
    /// W/s]`, decoded output `[B, 4 + nc, A]`.
    ///
    /// # Panics
    /// If `x` is not `[B, 3, H, W]` with H, W multiples of 32 (use [`YoloV9::check_input`] first
    /// for untrusted shapes).
    pub fn forward_all(&self, x: Tensor<4>) -> Outputs {
        let neck = self.forward_neck(x);
        let maps = self.head().forward_maps(neck.clone());
        let decoded = self.head().decode(&maps);
        Outputs {
            neck,
            maps,
            decoded,
        }
    }

    /// The raw per-level head maps (what the training loss consumes).
    ///
    /// # Shapes
    /// `[B, 3, H, W]` → three `[B, 64, H/s, W/s]` and three `[B, nc, H/s, W/s]` for s = 8, 16,
    /// 32.
    pub fn forward_train(&self, x: Tensor<4>) -> HeadMaps {
        self.head().forward_maps(self.forward_neck(x))
    }

    /// Decoded predictions, the exported graph's `output0`.
    ///
    /// # Shapes
    /// `[B, 3, H, W]` → `[B, 4 + nc, A]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<3> {
        self.forward_all(x).decoded.output
    }

    /// Backbone and neck: the P3, P4, P5 maps (outputs of layers 15, 18, 21).
    pub fn forward_neck(&self, x: Tensor<4>) -> [Tensor<4>; 3] {
        if let Err(e) = Self::check_input(x.dims()) {
            panic!("{e}");
        }
        let mut saved: Vec<Option<Tensor<4>>> = vec![None; self.model.len()];
        let needed: Vec<bool> = (0..self.model.len())
            .map(|i| self.graph.iter().any(|from| from.contains(&(i as i32))))
            .collect();
        let mut x = x;
        for (i, layer) in self.model.iter().enumerate() {
            let from = &self.graph[i];
            let fetch = |f: i32, x: &Tensor<4>| {
                if f < 0 {
                    x.clone()
                } else {
                    saved[f as usize].clone().expect("saved output")
                }
            };
            match layer {
                Layer::Detect(_) => {
                    return [fetch(from[0], &x), fetch(from[1], &x), fetch(from[2], &x)];
                }
                Layer::Concat(1) => x = cat_channels(from.iter().map(|&f| fetch(f, &x)).collect()),
                Layer::Concat(dim) => {
                    x = Tensor::cat(from.iter().map(|&f| fetch(f, &x)).collect(), *dim)
                }
                other => x = other.forward(x),
            }
            if needed[i] {
                saved[i] = Some(x.clone());
            }
        }
        unreachable!("the table ends with the head")
    }

    /// The inference form: every BatchNorm folded, every RepConvN merged. Parameter names become
    /// those of a fused Ultralytics model (`conv.weight` + `conv.bias`).
    pub fn fuse(self) -> Self {
        YoloV9 {
            model: self.model.into_iter().map(Layer::fuse).collect(),
            ..self
        }
    }

    /// The layer table for an `imgsz × imgsz` input: parameters, output shape and GFLOPs per layer.
    pub fn layer_table(&self, imgsz: usize) -> Vec<LayerInfo> {
        let col = self.config.variant.column();
        let mut hw: Vec<[usize; 2]> = Vec::with_capacity(self.model.len());
        let mut ch: Vec<usize> = Vec::with_capacity(self.model.len());
        let mut rows = Vec::with_capacity(self.model.len());
        for (i, layer) in self.model.iter().enumerate() {
            let from = &self.graph[i];
            let src = |f: i32| {
                if f < 0 {
                    i.checked_sub(1)
                } else {
                    Some(f as usize)
                }
            };
            let in_hw = src(from[0]).map_or([imgsz, imgsz], |j| hw[j]);
            let in_ch = src(from[0]).map_or(3, |j| ch[j]);
            let (out_hw, out_ch, macs) = match layer {
                Layer::Detect(d) => {
                    let hws = [0, 1, 2].map(|k| hw[from[k] as usize]);
                    let anchors = hws.iter().map(|[h, w]| h * w).sum();
                    ([1, anchors], 4 + d.nc(), d.macs(hws))
                }
                Layer::Concat(_) => (
                    in_hw,
                    from.iter().map(|&f| src(f).map_or(3, |j| ch[j])).sum(),
                    0,
                ),
                other => {
                    let out = other.out_hw(in_hw);
                    let c = match LAYERS[i].1[col] {
                        Spec::Upsample => in_ch,
                        Spec::Conv(c2, ..)
                        | Spec::AConv(c2)
                        | Spec::ADown(c2)
                        | Spec::Elan1(c2, ..)
                        | Spec::RepNcspElan4(c2, ..)
                        | Spec::SppElan(c2, _) => make_divisible(c2),
                        _ => in_ch,
                    };
                    (out, c, other.macs(in_hw))
                }
            };
            hw.push(out_hw);
            ch.push(out_ch);
            let block = match (layer, LAYERS[i].1[col]) {
                (Layer::Detect(_), _) => match self.config.head {
                    HeadFlavour::Detect => format!("Detect [{}]", self.config.nc),
                    HeadFlavour::DDetect => format!("DDetect [{}]", self.config.nc),
                },
                (_, spec) => spec.to_string(),
            };
            rows.push(LayerInfo {
                index: i,
                from: from.clone(),
                block,
                params: count_params(layer),
                out: [out_ch, out_hw[0], out_hw[1]],
                gflops: 2.0 * macs as f64 / 1e9,
            });
        }
        rows
    }
}
