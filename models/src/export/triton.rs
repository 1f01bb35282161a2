//! A Triton Inference Server model repository for an export (`gazegate export --triton DIR`):
//! `DIR/<name>/config.pbtxt` and `DIR/<name>/1/model.onnx`, the layout Triton, and KServe's
//! Triton runtime, load. The configuration is written from the export itself (tensor names,
//! shapes, batch), so it cannot disagree with the model.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{OnnxModel, Precision};
use crate::error::Error;

/// How Triton should run the model.
#[derive(Debug, Clone, PartialEq)]
pub struct TritonConfig {
    /// The model's name in the repository (and in inference requests).
    pub name: String,
    /// Model copies per device (Triton's `instance_group.count`).
    pub instances: usize,
    /// Largest batch Triton's dynamic batcher forms (a dynamic-batch export only).
    pub max_batch: usize,
    /// Longest a request waits for a batch, microseconds.
    pub max_queue_delay_us: u64,
    /// `KIND_CPU` or `KIND_GPU`.
    pub gpu: bool,
}

impl TritonConfig {
    /// 2 CPU instances and batches of up to 8 frames waiting at most 2 ms (the service's own
    /// scheduler defaults).
    pub fn new(name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            instances: 2,
            max_batch: 8,
            max_queue_delay_us: 2000,
            gpu: false,
        }
    }
}

/// Triton's `config.pbtxt` for `onnx` (input `images`, output `output0`).
pub fn triton_config(onnx: &OnnxModel, config: &TritonConfig) -> String {
    let m = &onnx.metadata;
    let [h, w] = m.imgsz;
    let [n, rows, anchors] = onnx.output_shape;
    let dynamic = n == 0;
    let data_type = match onnx.precision {
        Precision::F16 => "TYPE_FP16",
        Precision::F32 => "TYPE_FP32",
    };
    // Triton leaves the batch dimension out of `dims` when it batches; a fixed batch stays in.
    let (max_batch, input, output) = if dynamic {
        (
            config.max_batch,
            format!("3, {h}, {w}"),
            format!("{rows}, {anchors}"),
        )
    } else {
        (
            0,
            format!("{n}, 3, {h}, {w}"),
            format!("{n}, {rows}, {anchors}"),
        )
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Written by gazegate export --triton from the exported graph."
    );
    let _ = writeln!(s, "name: \"{}\"", config.name);
    let _ = writeln!(s, "platform: \"onnxruntime_onnx\"");
    let _ = writeln!(s, "max_batch_size: {max_batch}");
    let _ = writeln!(
        s,
        "input [\n  {{ name: \"images\" data_type: {data_type} dims: [ {input} ] }}\n]"
    );
    let _ = writeln!(
        s,
        "output [\n  {{ name: \"output0\" data_type: {data_type} dims: [ {output} ] }}\n]"
    );
    let kind = if config.gpu { "KIND_GPU" } else { "KIND_CPU" };
    let _ = writeln!(
        s,
        "instance_group [ {{ count: {} kind: {kind} }} ]",
        config.instances.max(1)
    );
    if dynamic {
        let _ = writeln!(
            s,
            "dynamic_batching {{ max_queue_delay_microseconds: {} }}",
            config.max_queue_delay_us
        );
    }
    for (key, value) in [
        ("gazegate.names", m.names.join(",")),
        ("gazegate.stride", m.stride.to_string()),
        ("gazegate.imgsz", format!("{h},{w}")),
    ] {
        let _ = writeln!(
            s,
            "parameters {{ key: \"{key}\" value: {{ string_value: \"{value}\" }} }}"
        );
    }
    s
}

/// Write `onnx` as version 1 of `config.name` into the repository `repo`; returns the model's
/// folder. An existing model folder of that name is refused.
pub fn write_triton_repo(
    repo: &Path,
    onnx: &OnnxModel,
    config: &TritonConfig,
) -> Result<PathBuf, Error> {
    let dir = repo.join(&config.name);
    if dir.exists() {
        return Err(Error::Export {
            reason: format!(
                "{}: the model repository already holds a model `{}`; choose another --triton-name",
                repo.display(),
                config.name
            ),
        });
    }
    gazegate_report::write_atomic(dir.join("1").join("model.onnx"), &onnx.bytes)?;
    gazegate_report::write_atomic(dir.join("config.pbtxt"), triton_config(onnx, config))?;
    Ok(dir)
}
