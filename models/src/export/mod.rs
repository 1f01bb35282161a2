//! ONNX export of the fused YOLOv9: our own graph writer, walking the same module tree that
//! [`YoloV9::forward`] runs, node for node.
//!
//! Why our own writer: Burn's exporter (burn-onnx 0.22) cannot lower `softmax` or a transpose and
//! loses a dynamic batch axis at any slice (`shared/design/rust-ecosystem.md` §1.7), and it cannot
//! name the graph's inputs and outputs or write `metadata_props`. The protobuf types come from
//! `onnx-ir` (see the root `Cargo.toml`); this module decides every node.
//!
//! The graph follows Ultralytics' `model.export(format="onnx")` of a fused model
//! (`shared/design/yolov9.md` §8): opset 17, input `images` `[N, 3, H, W]`, output `output0`
//! `[N, 4 + nc, A]` with DFL (softmax over the 16 bins, then the fixed 1×1 convolution with
//! weights 0…15), anchor points, `dist2bbox` and the stride multiply inside the graph; NMS
//! outside. SiLU is `Sigmoid` + `Mul` (opset 17 has no SiLU). H and W are fixed at export time
//! (the anchor points are constants); N is fixed or, with [`Batch::Dynamic`], a symbolic `batch`
//! axis (every `Reshape` copies the batch dimension with a 0, so no `Shape` ops are needed).
//!
//! Metadata follows Ultralytics' convention (one `metadata_props` entry per key, the value
//! Python's `str()` of it: `names` = `{0: 'box-grasped', 1: 'box-not-grasped'}`, `imgsz` =
//! `[640, 640]`, …), so consumers of Ultralytics' files read ours.

mod graph;
mod metadata;
pub mod mlserver;
pub mod triton;

use std::path::Path;

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::prelude::*;

pub use metadata::{Metadata, python_names};

use crate::blocks::{
    AConv, ADown, Activation, Conv, Elan1, ElanStage, RepConvN, RepNBottleneck, RepNCsp,
    RepNcspElan4, SppElan,
};
use crate::error::Error;
use crate::head::{Detect, HeadStage, REG_MAX, STRIDES, anchor_values};
use crate::model::{HEAD_INDEX, Layer, YoloV9};
use graph::{Attr, Graph, Precision as GraphPrecision};

/// The ONNX operator set the graph is written for (what Ultralytics writes for torch 1.13–2.3).
pub const OPSET: i64 = 17;

/// Batch dimension of the exported input and output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Batch {
    /// A fixed batch size.
    Static(usize),
    /// A symbolic `batch` axis: any batch size at run time.
    Dynamic,
}

pub use crate::precision::Precision;

/// What to export.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportConfig {
    /// Input height and width in pixels, multiples of 32.
    pub imgsz: [usize; 2],
    /// Batch dimension.
    pub batch: Batch,
    /// Number format.
    pub precision: Precision,
    /// Class names, index = class id; empty means `class0`, `class1`, …
    pub names: Vec<String>,
    /// A line for the `description` metadata entry; `None` describes the model.
    pub description: Option<String>,
}

impl ExportConfig {
    /// A square `imgsz` export, batch 1, f32, default names.
    pub fn new(imgsz: usize) -> Self {
        Self {
            imgsz: [imgsz, imgsz],
            batch: Batch::Static(1),
            precision: Precision::F32,
            names: Vec::new(),
            description: None,
        }
    }

    /// With an input of `[height, width]` (Ultralytics' `imgsz=(h, w)`): a rectangle that fits
    /// the camera's aspect ratio letterboxes its frames with less padding, fewer pixels to run.
    pub fn with_imgsz(self, imgsz: [usize; 2]) -> Self {
        Self { imgsz, ..self }
    }

    /// With a batch dimension.
    pub fn with_batch(self, batch: Batch) -> Self {
        Self { batch, ..self }
    }

    /// With a number format.
    pub fn with_precision(self, precision: Precision) -> Self {
        Self { precision, ..self }
    }

    /// With class names.
    pub fn with_names(self, names: Vec<String>) -> Self {
        Self { names, ..self }
    }
}

/// The serialised ONNX model.
#[derive(Debug, Clone)]
pub struct OnnxModel {
    /// The `ModelProto` bytes.
    pub bytes: Vec<u8>,
    /// What was written into `metadata_props`.
    pub metadata: Metadata,
    /// Number of graph nodes.
    pub nodes: usize,
    /// Output shape `[N, 4 + nc, A]` (N = 0 for a dynamic batch).
    pub output_shape: [usize; 3],
    /// The number format of its input, weights and output.
    pub precision: Precision,
}

impl OnnxModel {
    /// Write the file atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), Error> {
        gazegate_report::write_atomic(path.as_ref(), &self.bytes)?;
        Ok(())
    }
}

impl YoloV9 {
    /// The model as an ONNX graph (fused first: BatchNorms folded, RepConvN merged).
    ///
    /// # Errors
    /// [`Error::Export`] for an input size that is not a positive multiple of 32, or names whose
    /// count differs from the model's classes.
    pub fn to_onnx(self, config: &ExportConfig) -> Result<OnnxModel, Error> {
        let [h, w] = config.imgsz;
        let bad = |reason: String| Error::Export { reason };
        if h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
            return Err(bad(format!(
                "image size {h}x{w}: height and width must be positive multiples of 32 (the largest stride)"
            )));
        }
        if let Batch::Static(0) = config.batch {
            return Err(bad("batch size 0".into()));
        }
        let nc = self.nc();
        if !config.names.is_empty() && config.names.len() != nc {
            return Err(bad(format!(
                "{} class names given for a model with {nc} classes",
                config.names.len()
            )));
        }
        let model = self.fuse();
        let names = if config.names.is_empty() {
            (0..nc).map(|i| format!("class{i}")).collect()
        } else {
            config.names.clone()
        };
        let metadata = Metadata::new(&model, config, names);
        let precision = match config.precision {
            Precision::F32 => GraphPrecision::F32,
            Precision::F16 => GraphPrecision::F16,
        };
        let batch = match config.batch {
            Batch::Static(n) => Some(n),
            Batch::Dynamic => None,
        };
        let mut g = Graph::new(precision);
        let images = g.input("images", batch, [3, h, w]);
        let out = ModelWriter {
            model: &model,
            g: &mut g,
        }
        .write(images, [h, w]);
        let anchors: usize = STRIDES.iter().map(|s| (h / s) * (w / s)).sum();
        g.output(&out, "output0", batch, [4 + nc, anchors]);
        let nodes = g.node_count();
        let bytes = g.finish(OPSET, &metadata.entries(), "output0")?;
        Ok(OnnxModel {
            bytes,
            metadata,
            nodes,
            output_shape: [batch.unwrap_or(0), 4 + nc, anchors],
            precision: config.precision,
        })
    }
}

/// Walks the fused module tree, emitting nodes; names follow the state-dict paths.
struct ModelWriter<'a> {
    model: &'a YoloV9,
    g: &'a mut Graph,
}

impl ModelWriter<'_> {
    fn write(&mut self, images: String, hw: [usize; 2]) -> String {
        let mut saved: Vec<Option<String>> = vec![None; self.model.model.len()];
        let mut x = images;
        for (i, layer) in self.model.model.iter().enumerate() {
            let from = &self.model.graph()[i];
            let fetch = |f: i32, x: &String| {
                if f < 0 {
                    x.clone()
                } else {
                    saved[f as usize].clone().expect("layer output saved")
                }
            };
            let p = format!("model.{i}");
            x = match layer {
                Layer::Conv(m) => self.conv(&p, m, x),
                Layer::AConv(m) => self.aconv(&p, m, x),
                Layer::ADown(m) => self.adown(&p, m, x),
                Layer::Elan1(m) => self.elan1(&p, m, x),
                Layer::RepNcspElan4(m) => self.elan4(&p, m, x),
                Layer::SppElan(m) => self.sppelan(&p, m, x),
                Layer::Upsample(_) => self.upsample(&p, x),
                Layer::Concat(_) => {
                    let inputs: Vec<String> = from.iter().map(|&f| fetch(f, &x)).collect();
                    self.g.node(
                        "Concat",
                        &format!("{p}.concat"),
                        &inputs,
                        vec![Attr::Int("axis", 1)],
                    )
                }
                Layer::Detect(d) => {
                    debug_assert_eq!(i, HEAD_INDEX);
                    let levels = [fetch(from[0], &x), fetch(from[1], &x), fetch(from[2], &x)];
                    return self.detect(&p, d, levels, hw);
                }
            };
            saved[i] = Some(x.clone());
        }
        unreachable!("the layer table ends with the head")
    }

    /// A convolution with its (fused) bias.
    fn conv2d(&mut self, p: &str, conv: &Conv2d, x: String) -> String {
        let weight = conv.weight.val();
        let dims = weight.dims();
        let w = self
            .g
            .weight(&format!("{p}.weight"), &dims, tensor_values(weight));
        let mut inputs = vec![x, w];
        if let Some(b) = &conv.bias {
            let b = b.val();
            inputs.push(
                self.g
                    .weight(&format!("{p}.bias"), &b.dims(), tensor_values(b)),
            );
        }
        self.g.node("Conv", p, &inputs, conv_attrs(conv))
    }

    fn silu(&mut self, p: &str, x: String) -> String {
        let s = self.g.node(
            "Sigmoid",
            &format!("{p}.sigmoid"),
            std::slice::from_ref(&x),
            vec![],
        );
        self.g.node("Mul", &format!("{p}.silu"), &[x, s], vec![])
    }

    /// [`Conv`]: the fused convolution, then SiLU or nothing.
    fn conv(&mut self, p: &str, m: &Conv, x: String) -> String {
        assert!(m.bn.is_none(), "the exporter runs on the fused model");
        let y = self.conv2d(&format!("{p}.conv"), &m.conv, x);
        match m.activation() {
            Activation::Silu => self.silu(p, y),
            Activation::Identity => y,
        }
    }

    fn repconv(&mut self, p: &str, m: &RepConvN, x: String) -> String {
        let conv = m
            .conv
            .as_ref()
            .expect("the exporter runs on the fused model");
        let y = self.conv2d(&format!("{p}.conv"), conv, x);
        self.silu(p, y)
    }

    fn bottleneck(&mut self, p: &str, m: &RepNBottleneck, x: String) -> String {
        let a = self.repconv(&format!("{p}.cv1"), &m.cv1, x.clone());
        let b = self.conv(&format!("{p}.cv2"), &m.cv2, a);
        self.g.node("Add", &format!("{p}.add"), &[x, b], vec![])
    }

    fn csp(&mut self, p: &str, m: &RepNCsp, x: String) -> String {
        let mut a = self.conv(&format!("{p}.cv1"), &m.cv1, x.clone());
        for (j, b) in m.m.iter().enumerate() {
            a = self.bottleneck(&format!("{p}.m.{j}"), b, a);
        }
        let c = self.conv(&format!("{p}.cv2"), &m.cv2, x);
        self.pointwise_over_halves(&format!("{p}.cv3"), &m.cv3, [a, c])
    }

    /// A 1x1 [`Conv`] over `concat(a, b)` (two equal halves) as the sum of one convolution over
    /// each: `W [a; b] = W_a a + W_b b`. ONNX Runtime folds the Add into the second convolution,
    /// and no Concat is left: RepNCSP's halves of 24 channels (yolov9-t's 96-channel stages)
    /// are not a multiple of the NCHWc block, so their Concat ran in plain NCHW with three
    /// reorders around it; the whole model was 1.5 % faster in CPU time (docs/inference.md).
    fn pointwise_over_halves(&mut self, p: &str, m: &Conv, [a, b]: [String; 2]) -> String {
        assert!(m.bn.is_none(), "the exporter runs on the fused model");
        let weight = m.conv.weight.val();
        let [out, inp, kh, kw] = weight.dims();
        assert_eq!([kh, kw], [1, 1], "{p}: a pointwise convolution");
        let w = tensor_values(weight);
        let half = inp / 2;
        // The bias goes to the second half; the first gets zeros, so that every convolution of
        // the trunk has a bias (what `gazegate_infer::quantize` takes for the trunk's end).
        let bias = match &m.conv.bias {
            Some(b) => tensor_values(b.val()),
            None => vec![0.0; out],
        };
        let mut part = |j: usize, x: String, with_bias: bool| {
            let name = format!("{p}.conv.in{j}");
            let values: Vec<f32> = (0..out)
                .flat_map(|o| w[o * inp + j * half..o * inp + (j + 1) * half].to_vec())
                .collect();
            let bias = if with_bias {
                bias.clone()
            } else {
                vec![0.0; out]
            };
            let inputs = vec![
                x,
                self.g
                    .weight(&format!("{name}.weight"), &[out, half, 1, 1], values),
                self.g.weight(&format!("{name}.bias"), &[out], bias),
            ];
            self.g.node("Conv", &name, &inputs, conv_attrs(&m.conv))
        };
        let ya = part(0, a, false);
        let yb = part(1, b, true);
        let y = self
            .g
            .node("Add", &format!("{p}.conv.sum"), &[ya, yb], vec![]);
        match m.activation() {
            Activation::Silu => self.silu(p, y),
            Activation::Identity => y,
        }
    }

    fn stages(&mut self, p: &str, stages: &[ElanStage], x: String) -> String {
        stages.iter().enumerate().fold(x, |t, (j, s)| match s {
            ElanStage::Csp(m) => self.csp(&format!("{p}.{j}"), m, t),
            ElanStage::Conv(m) => self.conv(&format!("{p}.{j}"), m, t),
        })
    }

    /// Split along channels into two equal halves (`chunk(2, 1)`).
    fn halves(&mut self, p: &str, x: String, channels: usize) -> (String, String) {
        let half = channels as i64 / 2;
        let sizes = self
            .g
            .const_i64(&format!("{p}.split_sizes"), &[2], &[half, half]);
        let outs = self.g.node_multi(
            "Split",
            &format!("{p}.split"),
            &[x, sizes],
            2,
            vec![Attr::Int("axis", 1)],
        );
        (outs[0].clone(), outs[1].clone())
    }

    /// `cv1(x).chunk(2, 1)` of the ELAN blocks as two convolutions, each with half of `cv1`'s
    /// output channels (and SiLU): the same values as one convolution and a `Split`, but ONNX
    /// Runtime's NCHWc layout has no `Split`, so a split block left it for plain NCHW and back
    /// (a `ReorderOutput` before, a `ReorderInput` after, and again around the block's `Concat`):
    /// 40 of the 64 reorders of yolov9-t at 320 (docs/inference.md, "Where the time goes").
    fn conv_halves(&mut self, p: &str, m: &Conv, x: String) -> (String, String) {
        assert!(m.bn.is_none(), "the exporter runs on the fused model");
        let weight = m.conv.weight.val();
        let dims = weight.dims();
        let half = dims[0] / 2;
        let w = tensor_values(weight);
        let bias = m.conv.bias.as_ref().map(|b| tensor_values(b.val()));
        let per = w.len() / dims[0];
        let mut part = |j: usize, x: String| {
            let name = format!("{p}.conv.half{j}");
            let wn = self.g.weight(
                &format!("{name}.weight"),
                &[half, dims[1], dims[2], dims[3]],
                w[j * half * per..(j + 1) * half * per].to_vec(),
            );
            let mut inputs = vec![x, wn];
            if let Some(b) = &bias {
                inputs.push(self.g.weight(
                    &format!("{name}.bias"),
                    &[half],
                    b[j * half..(j + 1) * half].to_vec(),
                ));
            }
            let y = self.g.node("Conv", &name, &inputs, conv_attrs(&m.conv));
            match m.activation() {
                Activation::Silu => self.silu(&format!("{p}.half{j}"), y),
                Activation::Identity => y,
            }
        };
        let a = part(0, x.clone());
        let b = part(1, x);
        (a, b)
    }

    fn elan4(&mut self, p: &str, m: &RepNcspElan4, x: String) -> String {
        let (a, b) = self.conv_halves(&format!("{p}.cv1"), &m.cv1, x);
        let c = self.stages(&format!("{p}.cv2"), &m.cv2, b.clone());
        let d = self.stages(&format!("{p}.cv3"), &m.cv3, c.clone());
        let cat = self.g.node(
            "Concat",
            &format!("{p}.concat"),
            &[a, b, c, d],
            vec![Attr::Int("axis", 1)],
        );
        self.conv(&format!("{p}.cv4"), &m.cv4, cat)
    }

    fn elan1(&mut self, p: &str, m: &Elan1, x: String) -> String {
        let (a, b) = self.conv_halves(&format!("{p}.cv1"), &m.cv1, x);
        let c = self.conv(&format!("{p}.cv2"), &m.cv2, b.clone());
        let d = self.conv(&format!("{p}.cv3"), &m.cv3, c.clone());
        let cat = self.g.node(
            "Concat",
            &format!("{p}.concat"),
            &[a, b, c, d],
            vec![Attr::Int("axis", 1)],
        );
        self.conv(&format!("{p}.cv4"), &m.cv4, cat)
    }

    /// `avg_pool2d(x, 2, 1, 0)`: no padding, so `count_include_pad` does not matter.
    fn smooth(&mut self, p: &str, x: String) -> String {
        self.g.node(
            "AveragePool",
            &format!("{p}.avgpool"),
            &[x],
            vec![
                Attr::Ints("kernel_shape", vec![2, 2]),
                Attr::Ints("strides", vec![1, 1]),
                Attr::Ints("pads", vec![0, 0, 0, 0]),
            ],
        )
    }

    fn max_pool(&mut self, name: &str, x: String, k: i64, s: i64, pad: i64) -> String {
        self.g.node(
            "MaxPool",
            name,
            &[x],
            vec![
                Attr::Ints("kernel_shape", vec![k, k]),
                Attr::Ints("strides", vec![s, s]),
                Attr::Ints("pads", vec![pad; 4]),
            ],
        )
    }

    fn aconv(&mut self, p: &str, m: &AConv, x: String) -> String {
        let y = self.smooth(p, x);
        self.conv(&format!("{p}.cv1"), &m.cv1, y)
    }

    fn adown(&mut self, p: &str, m: &ADown, x: String) -> String {
        let y = self.smooth(p, x);
        let channels = 2 * m.cv1.conv.weight.dims()[1];
        let (x1, x2) = self.halves(p, y, channels);
        let a = self.conv(&format!("{p}.cv1"), &m.cv1, x1);
        let pooled = self.max_pool(&format!("{p}.maxpool"), x2, 3, 2, 1);
        let b = self.conv(&format!("{p}.cv2"), &m.cv2, pooled);
        self.g.node(
            "Concat",
            &format!("{p}.concat"),
            &[a, b],
            vec![Attr::Int("axis", 1)],
        )
    }

    fn sppelan(&mut self, p: &str, m: &SppElan, x: String) -> String {
        let mut ys = vec![self.conv(&format!("{p}.cv1"), &m.cv1, x)];
        for j in 0..3 {
            let prev = ys.last().expect("y0").clone();
            ys.push(self.max_pool(&format!("{p}.m.{j}"), prev, 5, 1, 2));
        }
        let cat = self.g.node(
            "Concat",
            &format!("{p}.concat"),
            &ys,
            vec![Attr::Int("axis", 1)],
        );
        self.conv(&format!("{p}.cv5"), &m.cv5, cat)
    }

    /// Nearest ×2: with `asymmetric` coordinates and `floor` rounding, output pixel (y, x) reads
    /// input (⌊y/2⌋, ⌊x/2⌋), exactly the pixel replication of `upsample_nearest2`.
    fn upsample(&mut self, p: &str, x: String) -> String {
        let scales = self
            .g
            .const_f32(&format!("{p}.scales"), &[4], &[1.0, 1.0, 2.0, 2.0]);
        self.g.node(
            "Resize",
            &format!("{p}.resize"),
            &[x, String::new(), scales],
            vec![
                Attr::Str("mode", "nearest"),
                Attr::Str("coordinate_transformation_mode", "asymmetric"),
                Attr::Str("nearest_mode", "floor"),
            ],
        )
    }

    fn branch(&mut self, p: &str, stages: &[HeadStage], x: String) -> String {
        stages.iter().enumerate().fold(x, |t, (j, s)| match s {
            HeadStage::Conv(m) => self.conv(&format!("{p}.{j}"), m, t),
            HeadStage::Out(c) => self.conv2d(&format!("{p}.{j}"), c, t),
        })
    }

    /// The head, as [`Detect::forward_maps`] then [`Detect::decode`].
    fn detect(&mut self, p: &str, d: &Detect, levels: [String; 3], hw: [usize; 2]) -> String {
        let nc = d.nc();
        // The box and class maps of the three levels, each flattened and joined along the
        // anchors on its own: the same tensors as Ultralytics' concat of [box, cls] per level,
        // flatten, join and split, without the round trip through one [N, 64 + nc, A] tensor.
        let mut boxes = Vec::with_capacity(3);
        let mut classes = Vec::with_capacity(3);
        for (i, x) in levels.into_iter().enumerate() {
            boxes.push(self.branch(&format!("{p}.cv2.{i}"), &d.cv2[i], x.clone()));
            classes.push(self.branch(&format!("{p}.cv3.{i}"), &d.cv3[i], x));
        }
        let box_logits = self.flat_levels(&format!("{p}.box"), boxes, 4 * REG_MAX);
        let cls_logits = self.flat_levels(&format!("{p}.cls"), classes, nc);

        // DFL: [N, 64, A] -> [N, 4, 16, A] -> bins last [N, 4, A, 16] -> softmax over the bins
        // -> MatMul with the projection's 16 weights -> [N, 4, A, 1] -> [N, 4, A]. The softmax
        // runs over the last axis because ONNX Runtime's softmax over any other axis transposes
        // internally: over axis 1 it was 8% of the whole model at 320 (docs/inference.md,
        // "Export").
        let dfl = format!("{p}.dfl");
        let bins_shape = self.g.const_i64(
            &format!("{dfl}.bins_shape"),
            &[4],
            &[0, 4, REG_MAX as i64, -1],
        );
        let bins = self.g.node(
            "Reshape",
            &format!("{dfl}.bins"),
            &[box_logits, bins_shape],
            vec![],
        );
        let bins = self.g.node(
            "Transpose",
            &format!("{dfl}.transpose"),
            &[bins],
            vec![Attr::Ints("perm", vec![0, 1, 3, 2])],
        );
        let probs = self.g.node(
            "Softmax",
            &format!("{dfl}.softmax"),
            &[bins],
            vec![Attr::Int("axis", 3)],
        );
        let projection = self.g.weight(
            &format!("{dfl}.projection"),
            &[REG_MAX, 1],
            tensor_values(d.dfl.conv.weight.val()),
        );
        let expect = self.g.node(
            "MatMul",
            &format!("{dfl}.expect"),
            &[probs, projection],
            vec![],
        );
        let dist_shape = self
            .g
            .const_i64(&format!("{dfl}.dist_shape"), &[3], &[0, 4, -1]);
        let dist = self.g.node(
            "Reshape",
            &format!("{dfl}.dist"),
            &[expect, dist_shape],
            vec![],
        );
        let xywh = self.dist2bbox(p, dist, hw);
        let scores = self
            .g
            .node("Sigmoid", &format!("{p}.scores"), &[cls_logits], vec![]);
        self.g.node(
            "Concat",
            &format!("{p}.output"),
            &[xywh, scores],
            vec![Attr::Int("axis", 1)],
        )
    }

    /// Each level's `[N, rows, H, W]` map flattened to `[N, rows, H W]`, joined along the anchors.
    fn flat_levels(&mut self, p: &str, maps: Vec<String>, rows: usize) -> String {
        let shape = self
            .g
            .const_i64(&format!("{p}.flat_shape"), &[3], &[0, rows as i64, -1]);
        let flat: Vec<String> = maps
            .into_iter()
            .enumerate()
            .map(|(i, m)| {
                self.g.node(
                    "Reshape",
                    &format!("{p}.level{i}.flatten"),
                    &[m, shape.clone()],
                    vec![],
                )
            })
            .collect();
        self.g.node(
            "Concat",
            &format!("{p}.levels"),
            &flat,
            vec![Attr::Int("axis", 2)],
        )
    }

    /// `dist2bbox` then the stride multiply, as one linear map of the four distances
    /// `(l, t, r, b)` per anchor: `cx = a_x + (r - l) / 2`, `cy = a_y + (b - t) / 2`, `w = l + r`,
    /// `h = t + b`, times the anchor's stride. A `[4, 4]` MatMul, a Mul by the strides and an Add
    /// of the anchor points in pixels, instead of Ultralytics' Split, Sub, Add, Add, Div, Sub,
    /// Concat and Mul (the same values to float rounding: the parity tests hold it to 1e-4).
    fn dist2bbox(&mut self, p: &str, dist: String, hw: [usize; 2]) -> String {
        let shapes: Vec<[usize; 2]> = STRIDES.iter().map(|s| [hw[0] / s, hw[1] / s]).collect();
        let (points, strides) = anchor_values(&shapes);
        let a = points.len() / 2;
        // rows cx, cy, w, h; columns l, t, r, b
        #[rustfmt::skip]
        let to_xywh = [
            -0.5, 0.0, 0.5, 0.0,
            0.0, -0.5, 0.0, 0.5,
            1.0, 0.0, 1.0, 0.0,
            0.0, 1.0, 0.0, 1.0,
        ];
        let to_xywh = self.g.constant(&format!("{p}.to_xywh"), &[4, 4], &to_xywh);
        // anchor points in pixels, zero for the size rows
        let mut offset = vec![0.0f32; 4 * a];
        for k in 0..a {
            offset[k] = points[k] * strides[k];
            offset[a + k] = points[a + k] * strides[k];
        }
        let offset = self
            .g
            .constant(&format!("{p}.anchor_px"), &[1, 4, a], &offset);
        let strides = self
            .g
            .constant(&format!("{p}.strides"), &[1, 1, a], &strides);
        let grid = self.g.node(
            "MatMul",
            &format!("{p}.xywh_grid"),
            &[to_xywh, dist],
            vec![],
        );
        let px = self
            .g
            .node("Mul", &format!("{p}.xywh_px"), &[grid, strides], vec![]);
        self.g
            .node("Add", &format!("{p}.xywh"), &[px, offset], vec![])
    }
}

/// The attributes of an ONNX `Conv` doing what `conv` does.
fn conv_attrs(conv: &Conv2d) -> Vec<Attr> {
    let [kh, kw] = conv.kernel_size;
    let (top, left, bottom, right) = match conv.padding {
        PaddingConfig2d::Valid => (0, 0, 0, 0),
        PaddingConfig2d::Explicit(t, l, b, r) => (t, l, b, r),
        // odd kernels at stride 1, the only `Same` convolutions in these networks
        PaddingConfig2d::Same => (kh / 2, kw / 2, kh / 2, kw / 2),
    };
    let ints = |v: &[usize]| v.iter().map(|&u| u as i64).collect::<Vec<_>>();
    vec![
        Attr::Ints("kernel_shape", ints(&[kh, kw])),
        Attr::Ints("strides", ints(&conv.stride)),
        Attr::Ints("dilations", ints(&conv.dilation)),
        Attr::Ints("pads", ints(&[top, left, bottom, right])),
        Attr::Int("group", conv.groups as i64),
    ]
}

fn tensor_values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 after convert")
}
