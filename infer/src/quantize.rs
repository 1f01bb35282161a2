//! Post-training static INT8 quantization of an ONNX detection model, in the QDQ format that
//! ONNX Runtime fuses into integer kernels (`QLinearConv`, `QLinearMul`, ...).
//!
//! What is quantized, following ONNX Runtime's own `quantize_static` defaults (QDQ, per-channel
//! weights, uint8 activations, MinMax calibration):
//! - every activation of the network's trunk: the image input and the outputs of the ops in
//!   [`QUANTIZED_OPS`], one `QuantizeLinear` / `DequantizeLinear` pair each, uint8 with a zero
//!   point, scale and zero point from the minimum and maximum seen over the calibration images;
//! - the weights of each convolution whose input and output are both quantized: int8,
//!   symmetric, one scale per output channel, in 7 bits ([`WEIGHT_QMAX`], `quantize_static`'s
//!   `reduce_range`); its bias int32 at the scale input x weight.
//!
//! - each 2 x 2, stride 1 average pool of the trunk (YOLOv9's `ADown` smoothing) becomes a
//!   depthwise 2 x 2 convolution of int8 weights 64 at scale 1/256 (exactly 0.25): the same
//!   mean, run by ONNX Runtime's integer depthwise kernel instead of `QLinearAveragePool`, which
//!   dequantizes, pools in float and quantizes again. The int8 model is 10 % faster for it
//!   (17.9 against 16.1 ms at 256x320 on one thread of an AMD EPYC, 2026-12-16).
//!
//! What stays float: the decoding tail, found by walking back from the output through every op
//! that is not a biased convolution. Those ops mix quantities of unlike range (box distances in
//! pixels next to class probabilities in `[0, 1]`, concatenated into one tensor), which one
//! uint8 scale cannot carry: quantizing them zeroed every score in a trial run. The walk stops at
//! the head's last (biased) convolutions, whose inputs are quantized and outputs kept float. A
//! convolution without bias on the way (Ultralytics' DFL projection) is part of the tail.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use image::RgbImage;
use onnx_ir::{GraphProto, Message, ModelProto, NodeProto, TensorProto, ValueInfoProto};
use ort::value::TensorRef;

use crate::session::{self, SessionConfig};
use crate::{Error, Optimization, preprocess};

/// Ops whose outputs are quantized when they lie in the trunk: those ONNX Runtime has integer
/// (QLinear* or int8 data-movement) kernels for.
pub const QUANTIZED_OPS: [&str; 11] = [
    "Conv",
    "Sigmoid",
    "Mul",
    "Add",
    "Concat",
    "MaxPool",
    "AveragePool",
    "Resize",
    "Split",
    "Relu",
    "LeakyRelu",
];

/// The largest weight magnitude, 64: 7-bit weights (ONNX Runtime's `reduce_range`). On x86
/// CPUs without VNNI, ONNX Runtime's uint8 x int8 kernels add pairs of products in 16 bits
/// (`vpmaddubsw`), which saturate when 2 x 255 x |w| exceeds 32767; with |w| <= 64 no pair can.
/// With full 8-bit weights the shipped checkpoint's mAP50 fell from 0.959 (float32) to 0.902 on
/// an AVX2-only AMD EPYC, and 7 bits gave 0.961 (the `tests/quantize.rs` scenes, 2026-12-16);
/// VNNI CPUs, which add in 32 bits, run either alike. A file must give the same answers on
/// whatever machine serves it, so every export uses 7 bits.
pub const WEIGHT_QMAX: f32 = 64.0;

/// `TensorProto.DataType` values (onnx.proto).
const FLOAT: i32 = 1;
const UINT8: i32 = 2;
const INT8: i32 = 3;
const INT32: i32 = 6;

/// What [`quantize`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantizeReport {
    /// Activations given a quantize / dequantize pair.
    pub activations: usize,
    /// Convolutions with int8 weights.
    pub convs: usize,
    /// Nodes of the float decoding tail.
    pub float_tail: usize,
    /// Average pools run as depthwise int8 convolutions.
    pub pools: usize,
    /// Images the ranges were measured on.
    pub calibration_images: usize,
}

/// An activation's uint8 quantization: real = scale x (q - zero_point).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Affine {
    scale: f32,
    zero_point: u8,
}

impl Affine {
    /// ONNX Runtime's `compute_scale_zp` for uint8: the range widened to include 0, so that 0
    /// (padding) is exact.
    fn of_range(min: f32, max: f32) -> Self {
        let (lo, hi) = (min.min(0.0), max.max(0.0));
        if hi - lo <= f32::EPSILON {
            return Self {
                scale: 1.0,
                zero_point: 0,
            };
        }
        let scale = (hi - lo) / 255.0;
        Self {
            scale,
            zero_point: (-lo / scale).round().clamp(0.0, 255.0) as u8,
        }
    }
}

/// Per-output-channel symmetric int8 weights within [`WEIGHT_QMAX`]: (values, one scale per
/// channel).
fn quantize_weights(values: &[f32], channels: usize) -> (Vec<i8>, Vec<f32>) {
    let per = values.len() / channels.max(1);
    let mut q = Vec::with_capacity(values.len());
    let mut scales = Vec::with_capacity(channels);
    for c in values.chunks(per.max(1)) {
        let absmax = c.iter().fold(0f32, |m, v| m.max(v.abs()));
        let s = if absmax > 0.0 {
            absmax / WEIGHT_QMAX
        } else {
            1.0
        };
        scales.push(s);
        q.extend(
            c.iter()
                .map(|v| (v / s).round().clamp(-WEIGHT_QMAX, WEIGHT_QMAX) as i8),
        );
    }
    (q, scales)
}

fn tensor(name: &str, dims: &[i64], data_type: i32, raw: Vec<u8>) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.into();
    t.dims = dims.to_vec();
    t.data_type = data_type;
    t.raw_data = raw.into();
    t
}

fn f32s(name: &str, dims: &[i64], v: &[f32]) -> TensorProto {
    tensor(
        name,
        dims,
        FLOAT,
        v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    )
}

/// The float values of an initializer (raw little-endian or `float_data`).
fn float_values(t: &TensorProto) -> Option<Vec<f32>> {
    if t.data_type != FLOAT {
        return None;
    }
    if !t.raw_data.is_empty() {
        return Some(
            t.raw_data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        );
    }
    Some(t.float_data.clone())
}

fn node(op: &str, name: &str, inputs: &[&str], output: &str, axis: Option<i64>) -> NodeProto {
    let mut n = NodeProto::new();
    n.op_type = op.into();
    n.name = name.into();
    n.input = inputs.iter().map(|s| s.to_string()).collect();
    n.output = vec![output.to_string()];
    if let Some(axis) = axis {
        n.attribute.push(int_attr("axis", axis));
    }
    n
}

/// The graph's structure: which node makes each tensor, and the names of initializers.
struct Structure {
    producer: HashMap<String, usize>,
    initializers: HashSet<String>,
}

impl Structure {
    fn of(g: &GraphProto) -> Self {
        let mut producer = HashMap::new();
        for (i, n) in g.node.iter().enumerate() {
            for o in &n.output {
                producer.insert(o.clone(), i);
            }
        }
        Self {
            producer,
            initializers: g.initializer.iter().map(|t| t.name.clone()).collect(),
        }
    }

    /// Nodes of the decoding tail, and the biased convolutions where the walk stopped.
    fn tail(&self, g: &GraphProto, output: &str) -> (HashSet<usize>, HashSet<usize>) {
        let (mut tail, mut heads) = (HashSet::new(), HashSet::new());
        let mut stack: Vec<usize> = self.producer.get(output).copied().into_iter().collect();
        while let Some(i) = stack.pop() {
            let n = &g.node[i];
            if n.op_type == "Conv" && n.input.len() >= 3 && !n.input[2].is_empty() {
                heads.insert(i);
                continue;
            }
            if !tail.insert(i) {
                continue;
            }
            for input in &n.input {
                if let Some(&p) = self.producer.get(input) {
                    stack.push(p);
                }
            }
        }
        (tail, heads)
    }
}

/// Widen `name`'s running (min, max) by `values` (non-finite values are ignored).
fn widen(ranges: &mut HashMap<String, (f32, f32)>, name: &str, values: &[f32]) {
    let e = ranges
        .entry(name.to_string())
        .or_insert((f32::INFINITY, f32::NEG_INFINITY));
    for &v in values.iter().filter(|v| v.is_finite()) {
        e.0 = e.0.min(v);
        e.1 = e.1.max(v);
    }
}

/// The model with every tensor in `tensors` also a graph output (float, shape unstated), so
/// that one run reports their values.
fn with_outputs(model: &ModelProto, tensors: &[String]) -> Result<Vec<u8>, String> {
    let mut m = model.clone();
    let g = m.graph.mut_or_insert_default();
    for t in tensors {
        let mut info = ValueInfoProto::new();
        info.name = t.clone();
        info.type_
            .mut_or_insert_default()
            .mut_tensor_type()
            .elem_type = FLOAT;
        g.output.push(info);
    }
    m.write_to_bytes().map_err(|e| e.to_string())
}

/// Ranges of `activations` (the image input first) over `calibration`: one run per image, or
/// per fixed batch, of `model` with every activation as an output.
struct Calibration<'a> {
    path: &'a Path,
    input: &'a str,
    /// The input's `(w, h)`.
    size: (u32, u32),
    batch: usize,
}

/// What calibration measured of each activation.
struct Measured {
    /// Its uint8 quantization.
    affine: HashMap<String, Affine>,
    /// Its channels (dimension 1).
    channels: HashMap<String, i64>,
}

impl Calibration<'_> {
    fn run(
        &self,
        model: &ModelProto,
        activations: &[String],
        images: &[RgbImage],
        config: SessionConfig,
    ) -> Result<Measured, Error> {
        let probe = with_outputs(model, &activations[1..]).map_err(|e| Error::Model {
            path: self.path.to_path_buf(),
            reason: format!("building the calibration model: {e}"),
        })?;
        let mut session = session::build(
            &probe,
            self.path,
            SessionConfig {
                optimization: Optimization::Basic,
                ..config
            },
        )?;
        let run_err = |e: ort::Error| Error::Inference {
            path: self.path.to_path_buf(),
            reason: format!("calibration run: {e}"),
        };
        let mut ranges: HashMap<String, (f32, f32)> = HashMap::new();
        let mut channels = HashMap::new();
        for chunk in images.chunks(self.batch) {
            let mut batch = chunk.to_vec();
            // A fixed batch larger than what is left: repeat the last image.
            while batch.len() < self.batch {
                batch.push(batch[batch.len() - 1].clone());
            }
            let (input, _) = preprocess::prepare_batch(&batch, self.size);
            widen(&mut ranges, self.input, &input);
            let shape = [
                self.batch as i64,
                3,
                i64::from(self.size.1),
                i64::from(self.size.0),
            ];
            let t = TensorRef::from_array_view((shape, &input[..])).map_err(run_err)?;
            let outputs = session
                .run(ort::inputs![self.input => t])
                .map_err(run_err)?;
            for name in &activations[1..] {
                let (shape, values) = outputs[name.as_str()]
                    .try_extract_tensor::<f32>()
                    .map_err(run_err)?;
                widen(&mut ranges, name, values);
                if let Some(&c) = shape.get(1) {
                    channels.insert(name.clone(), c);
                }
            }
        }
        Ok(Measured {
            affine: ranges
                .into_iter()
                .map(|(k, (lo, hi))| (k, Affine::of_range(lo, hi)))
                .collect(),
            channels,
        })
    }
}

/// Whether `n` is a 2 x 2, stride 1, unpadded average pool (`ceil_mode` 0), which a depthwise
/// convolution computes exactly.
fn is_smoothing_pool(n: &NodeProto) -> bool {
    let ints = |key: &str| {
        n.attribute
            .iter()
            .find(|a| a.name == key)
            .map(|a| a.ints.clone())
    };
    let int = |key: &str| {
        n.attribute
            .iter()
            .find(|a| a.name == key)
            .map_or(0, |a| a.i)
    };
    n.op_type == "AveragePool"
        && n.input.len() == 1
        && ints("kernel_shape").as_deref() == Some(&[2, 2][..])
        && ints("strides").is_none_or(|s| s == [1, 1])
        && ints("pads").is_none_or(|p| p.iter().all(|&v| v == 0))
        && n.attribute.iter().all(|a| {
            a.name != "auto_pad" || a.s.is_empty() || &a.s[..] == b"NOTSET" || &a.s[..] == b"VALID"
        })
        && int("ceil_mode") == 0
}

fn int_attr(name: &str, v: i64) -> onnx_ir::AttributeProto {
    let mut a = onnx_ir::AttributeProto::new();
    a.name = name.into();
    a.type_ = onnx_ir::AttributeType::INT.into();
    a.i = v;
    a
}

fn ints_attr(name: &str, v: &[i64]) -> onnx_ir::AttributeProto {
    let mut a = onnx_ir::AttributeProto::new();
    a.name = name.into();
    a.type_ = onnx_ir::AttributeType::INTS.into();
    a.ints = v.to_vec();
    a
}

/// The nodes and initializers of the rewritten graph, built in graph order.
#[derive(Default)]
struct Rewrite {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    /// Float initializers replaced by quantized ones.
    replaced: HashSet<String>,
}

impl Rewrite {
    /// `name` through QuantizeLinear then DequantizeLinear, read by its consumers as `<name>.dq`.
    fn qdq(&mut self, name: &str, a: Affine) {
        let (s, z, q) = (
            format!("{name}.scale"),
            format!("{name}.zero_point"),
            format!("{name}.q"),
        );
        self.initializers.push(f32s(&s, &[], &[a.scale]));
        self.initializers
            .push(tensor(&z, &[], UINT8, vec![a.zero_point]));
        self.nodes.push(node(
            "QuantizeLinear",
            &format!("{name}.quantize"),
            &[name, &s, &z],
            &q,
            None,
        ));
        self.nodes.push(node(
            "DequantizeLinear",
            &format!("{name}.dequantize"),
            &[&q, &s, &z],
            &format!("{name}.dq"),
            None,
        ));
    }

    /// The float initializer `name` replaced by `stored` (its quantized values) with one scale
    /// and zero point per output channel (axis 0), read through a DequantizeLinear as
    /// `<name>.dq`.
    fn dequantized(
        &mut self,
        name: &str,
        stored: TensorProto,
        scales: &[f32],
        zero_point: TensorProto,
    ) -> String {
        let s = format!("{name}.scale");
        let dq = format!("{name}.dq");
        let inputs = [stored.name.clone(), s.clone(), zero_point.name.clone()];
        self.initializers
            .extend([stored, f32s(&s, &[scales.len() as i64], scales), zero_point]);
        self.nodes.push(node(
            "DequantizeLinear",
            &format!("{name}.dequantize"),
            &inputs.each_ref().map(String::as_str),
            &dq,
            Some(0),
        ));
        self.replaced.insert(name.to_string());
        dq
    }

    /// Average pool `n` (2 x 2, stride 1, over `channels` channels) as the depthwise convolution
    /// that computes the same mean: int8 weights 64 at scale 1/256, no bias.
    fn pool_as_depthwise_conv(&mut self, n: &mut NodeProto, channels: i64) {
        let w = format!("{}.weight", n.name);
        let c = channels.max(1) as usize;
        let stored = tensor(
            &format!("{w}.int8"),
            &[channels, 1, 2, 2],
            INT8,
            vec![64; 4 * c],
        );
        let (s, z, dq) = (
            format!("{w}.scale"),
            format!("{w}.zero_point"),
            format!("{w}.dq"),
        );
        self.initializers.extend([
            stored,
            f32s(&s, &[], &[0.25 / 64.0]),
            tensor(&z, &[], INT8, vec![0]),
        ]);
        self.nodes.push(node(
            "DequantizeLinear",
            &format!("{w}.dequantize"),
            &[&format!("{w}.int8"), &s, &z],
            &dq,
            None,
        ));
        n.op_type = "Conv".into();
        n.input = vec![n.input[0].clone(), dq];
        n.attribute = vec![
            int_attr("group", channels),
            ints_attr("kernel_shape", &[2, 2]),
            ints_attr("strides", &[1, 1]),
            ints_attr("pads", &[0; 4]),
        ];
    }

    /// Int8 weights and an int32 bias for convolution `n`, whose input has scale `x_scale`;
    /// false (the conv left as it is) when its weight is not a float initializer of its own.
    fn conv(
        &mut self,
        n: &mut NodeProto,
        x_scale: f32,
        initializers: &HashMap<&str, &TensorProto>,
        uses: &HashMap<String, usize>,
    ) -> bool {
        let own = |name: &str| uses.get(name) == Some(&1);
        let Some((w, values)) = initializers
            .get(n.input[1].as_str())
            .filter(|_| own(&n.input[1]))
            .and_then(|w| Some((*w, float_values(w)?)))
        else {
            return false;
        };
        let channels = w.dims.first().copied().unwrap_or(1).max(1) as usize;
        let (q, scales) = quantize_weights(&values, channels);
        let c = channels as i64;
        let w_name = n.input[1].clone();
        let stored = tensor(
            &format!("{w_name}.int8"),
            &w.dims,
            INT8,
            q.iter().map(|v| *v as u8).collect(),
        );
        n.input[1] = self.dequantized(
            &w_name,
            stored,
            &scales,
            tensor(
                &format!("{w_name}.zero_point"),
                &[c],
                INT8,
                vec![0; channels],
            ),
        );
        let bias = n
            .input
            .get(2)
            .filter(|b| !b.is_empty() && own(b))
            .and_then(|b| float_values(initializers.get(b.as_str())?));
        if let Some(bias) = bias.filter(|b| b.len() == channels) {
            // The integer kernel adds the bias to the int32 accumulator, at scale x * w.
            let bs: Vec<f32> = scales.iter().map(|s| s * x_scale).collect();
            let bytes = bias
                .iter()
                .zip(&bs)
                .flat_map(|(v, s)| ((v / s).round() as i32).to_le_bytes())
                .collect();
            let b_name = n.input[2].clone();
            let stored = tensor(&format!("{b_name}.int32"), &[c], INT32, bytes);
            n.input[2] = self.dequantized(
                &b_name,
                stored,
                &bs,
                tensor(
                    &format!("{b_name}.zero_point"),
                    &[c],
                    INT32,
                    vec![0; 4 * channels],
                ),
            );
        }
        true
    }
}

/// Quantize the float32 ONNX detection model `bytes` (`path` names it in errors), measuring
/// activation ranges on `calibration` (decoded images, letterboxed to the model's input as
/// every caller does). Returns the new model's bytes.
///
/// # Errors
/// [`Error::Model`] for bytes that are not an ONNX model, a model that is not float32 with one `[N,
/// 3, H, W]` image input of fixed H and W, or no calibration images; ONNX Runtime's errors while
/// calibrating.
pub fn quantize(
    bytes: &[u8],
    path: &Path,
    calibration: &[RgbImage],
    config: SessionConfig,
) -> Result<(Vec<u8>, QuantizeReport), Error> {
    let bad = |reason: String| Error::Model {
        path: path.to_path_buf(),
        reason,
    };
    if calibration.is_empty() {
        return Err(bad("no calibration images".into()));
    }
    let mut model =
        ModelProto::parse_from_bytes(bytes).map_err(|e| bad(format!("not an ONNX model: {e}")))?;
    let g = model
        .graph
        .as_ref()
        .ok_or_else(|| bad("the model has no graph".into()))?;
    let s = Structure::of(g);
    let image_input = g
        .input
        .iter()
        .find(|i| !s.initializers.contains(&i.name))
        .ok_or_else(|| bad("no image input".into()))?;
    let input_type = image_input.type_.tensor_type().elem_type;
    if input_type != FLOAT {
        return Err(bad(format!(
            "input {} is of ONNX type {input_type}, not float32: quantize a float32 export (without --half)",
            image_input.name
        )));
    }
    let input_name = image_input.name.clone();
    let dims = image_input
        .type_
        .tensor_type()
        .shape
        .dim
        .iter()
        .map(|d| d.dim_value())
        .collect::<Vec<_>>();
    let size = match dims[..] {
        [_, 3, h, w] if h > 0 && w > 0 => (w as u32, h as u32),
        _ => {
            return Err(bad(format!(
                "input {input_name} has shape {dims:?}; quantizing needs an [N, 3, H, W] input of fixed H and W"
            )));
        }
    };
    let output = g
        .output
        .first()
        .ok_or_else(|| bad("no outputs".into()))?
        .name
        .clone();
    let (tail, heads) = s.tail(g, &output);

    // The activations to quantize, in graph order.
    let mut activations = vec![input_name.clone()];
    for (i, n) in g.node.iter().enumerate() {
        if !tail.contains(&i) && !heads.contains(&i) && QUANTIZED_OPS.contains(&n.op_type.as_str())
        {
            activations.extend(n.output.iter().filter(|o| !o.is_empty()).cloned());
        }
    }
    let calib = Calibration {
        path,
        input: &input_name,
        size,
        batch: dims[0].max(1) as usize,
    };
    let Measured { affine, channels } = calib.run(&model, &activations, calibration, config)?;

    // The rewrite: a Q/DQ pair after each activation's producer; consumers read the DQ output.
    let g = model.graph.mut_or_insert_default();
    let mut uses: HashMap<String, usize> = HashMap::new();
    for i in g.node.iter().flat_map(|n| &n.input) {
        *uses.entry(i.clone()).or_default() += 1;
    }
    let old_nodes = std::mem::take(&mut g.node);
    let initializers: HashMap<&str, &TensorProto> =
        g.initializer.iter().map(|t| (t.name.as_str(), t)).collect();
    let mut out = Rewrite::default();
    out.qdq(&input_name, affine[&input_name]);
    let (mut convs, mut pools) = (0, 0);
    for mut n in old_nodes {
        let quantized_out = n.output.first().is_some_and(|o| affine.contains_key(o));
        if quantized_out
            && is_smoothing_pool(&n)
            && affine.contains_key(&n.input[0])
            && let Some(&c) = channels.get(&n.input[0])
        {
            out.pool_as_depthwise_conv(&mut n, c);
            pools += 1;
        }
        if n.op_type == "Conv"
            && quantized_out
            && n.input.len() >= 2
            && let Some(x) = affine.get(&n.input[0])
            && out.conv(&mut n, x.scale, &initializers, &uses)
        {
            convs += 1;
        }
        for input in n
            .input
            .iter_mut()
            .filter(|i| affine.contains_key(i.as_str()))
        {
            *input = format!("{input}.dq");
        }
        let quantized: Vec<String> = n
            .output
            .iter()
            .filter(|o| affine.contains_key(*o))
            .cloned()
            .collect();
        out.nodes.push(n);
        for o in quantized {
            out.qdq(&o, affine[&o]);
        }
    }
    drop(initializers);
    g.node = out.nodes;
    g.initializer.retain(|t| !out.replaced.contains(&t.name));
    g.initializer.extend(out.initializers);
    let report = QuantizeReport {
        activations: activations.len(),
        convs,
        float_tail: tail.len() + heads.len(),
        pools,
        calibration_images: calibration.len(),
    };
    model.metadata_props.push(Default::default());
    let entry = model.metadata_props.last_mut().expect("just pushed");
    entry.key = "quantization".into();
    entry.value = format!(
        "int8 static QDQ (gazegate): uint8 per-tensor activations (min/max over {} images), 7-bit int8 per-channel weights; {} activations, {} convs, {} average pools as depthwise convs; decoding tail float",
        report.calibration_images, report.activations, report.convs, report.pools
    );
    let bytes = model
        .write_to_bytes()
        .map_err(|e| bad(format!("writing the quantized model: {e}")))?;
    Ok((bytes, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_include_zero_and_map_it_exactly() {
        let a = Affine::of_range(0.0, 1.0);
        assert_eq!(a.zero_point, 0);
        assert!((a.scale - 1.0 / 255.0).abs() < 1e-9);
        let b = Affine::of_range(-0.3, 5.1);
        assert!((b.scale * 255.0 - 5.4).abs() < 1e-5);
        assert_eq!(b.zero_point, (0.3f32 / b.scale).round() as u8);
        // a positive-only range still starts at 0 (SiLU outputs, the image)
        assert_eq!(Affine::of_range(2.0, 4.0).zero_point, 0);
        assert_eq!(
            Affine::of_range(0.0, 0.0),
            Affine {
                scale: 1.0,
                zero_point: 0
            },
            "an all-zero tensor keeps a usable scale"
        );
    }

    #[test]
    fn weights_are_symmetric_per_output_channel() {
        // two channels of three values: absmax 2.56 and 0.128, at 7 bits
        let (q, s) = quantize_weights(&[2.56, -1.28, 0.0, 0.128, 0.064, -0.128], 2);
        assert_eq!(s.len(), 2);
        assert!(
            (s[0] - 0.04).abs() < 1e-7 && (s[1] - 0.002).abs() < 1e-8,
            "{s:?}"
        );
        assert_eq!(q, vec![64, -32, 0, 64, 32, -64]);
        // No pair of uint8 x weight products overflows a 16-bit sum (the non-VNNI kernels').
        assert!(
            2 * 255 * i32::from(q.iter().map(|v| v.unsigned_abs()).max().unwrap())
                <= i32::from(i16::MAX)
        );
        let (q0, s0) = quantize_weights(&[0.0, 0.0], 1);
        assert_eq!(
            (q0, s0),
            (vec![0, 0], vec![1.0]),
            "an all-zero channel keeps a usable scale"
        );
    }
}
