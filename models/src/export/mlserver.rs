//! A Seldon MLServer model folder for an export (`gazegate export --mlserver DIR`):
//! `DIR/<name>/model-settings.json`, `DIR/<name>/model.onnx` and the small runtime
//! (`gazegate_runtime.py`, ONNX Runtime on the CPU) that the settings name. The tensors in the
//! settings, which MLServer reports as the model's metadata, are written from the export itself,
//! so they cannot disagree with the graph; `gazegate serve --detector oip://...` checks them
//! against the ONNX file at start.

use std::path::{Path, PathBuf};

use super::{OnnxModel, Precision};
use crate::error::Error;

/// The runtime MLServer imports (`gazegate_runtime.GazegateOnnx`).
pub const RUNTIME: &str = include_str!("mlserver_runtime.py");

/// `model-settings.json` for `onnx` served as `name`.
pub fn model_settings(onnx: &OnnxModel, name: &str) -> serde_json::Value {
    let [h, w] = onnx.metadata.imgsz;
    let [n, rows, anchors] = onnx.output_shape;
    // -1 is the protocol's "any size"; a dynamic-batch export has N = 0.
    let batch = if n == 0 { -1 } else { n as i64 };
    let datatype = match onnx.precision {
        Precision::F16 => "FP16",
        Precision::F32 => "FP32",
    };
    serde_json::json!({
        "name": name,
        "implementation": "gazegate_runtime.GazegateOnnx",
        "parameters": { "uri": "./model.onnx" },
        "inputs": [{ "name": "images", "datatype": datatype, "shape": [batch, 3, h, w] }],
        "outputs": [{ "name": "output0", "datatype": datatype, "shape": [batch, rows, anchors] }],
    })
}

/// Write `onnx` as the MLServer model `name` into `repo`; returns the model's folder. An
/// existing model folder of that name is refused.
pub fn write_mlserver_repo(repo: &Path, onnx: &OnnxModel, name: &str) -> Result<PathBuf, Error> {
    let dir = repo.join(name);
    if dir.exists() {
        return Err(Error::Export {
            reason: format!(
                "{}: the model folder already holds a model `{name}`; choose another --mlserver-name",
                repo.display()
            ),
        });
    }
    let settings = serde_json::to_string_pretty(&model_settings(onnx, name))
        .expect("a JSON value always serialises");
    gazegate_report::write_atomic(dir.join("model.onnx"), &onnx.bytes)?;
    gazegate_report::write_atomic(dir.join("gazegate_runtime.py"), RUNTIME)?;
    gazegate_report::write_atomic(dir.join("model-settings.json"), settings)?;
    Ok(dir)
}
