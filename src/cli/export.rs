//! `gazegate export`: a checkpoint as an ONNX file (fused, opset 17, decoding inside, Ultralytics
//! metadata), written atomically.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use gazegate_models::export::{Batch, ExportConfig, Precision};
use gazegate_models::{YoloV9, default_device, describe, read_checkpoint};

/// Arguments of `gazegate export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Checkpoint (native safetensors, or an Ultralytics / official PyTorch .pt or safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Square input size in pixels, a multiple of 32.
    #[arg(long, default_value_t = 640)]
    pub imgsz: usize,
    /// A symbolic batch axis (any batch size at run time) instead of a fixed one.
    #[arg(long)]
    pub dynamic: bool,
    /// Fixed batch size (without --dynamic).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// FP16 weights, input and output (for GPU execution providers; CPUs run FP32 faster).
    #[arg(long)]
    pub half: bool,
    /// Class names, comma-separated, in class order (default class0, class1, ...).
    #[arg(long, value_delimiter = ',')]
    pub names: Vec<String>,
    /// Output file (default: the weights path with the extension .onnx).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Run `gazegate export`.
pub fn run(args: ExportArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| args.weights.with_extension("onnx"));
    if out == args.weights {
        anyhow::bail!("--out {} is the weights file itself; choose another name", out.display());
    }
    let ckpt = read_checkpoint(&args.weights)?;
    let (model, _report) = YoloV9::from_checkpoint(&ckpt, None, &default_device())?;
    let what = describe(model.config());
    let config = ExportConfig::new(args.imgsz)
        .with_batch(if args.dynamic { Batch::Dynamic } else { Batch::Static(args.batch) })
        .with_precision(if args.half { Precision::F16 } else { Precision::F32 })
        .with_names(args.names.iter().map(|n| n.trim().to_string()).collect());
    let onnx = model.to_onnx(&config).with_context(|| format!("exporting {}", args.weights.display()))?;
    onnx.save(&out)?;
    let [n, rows, anchors] = onnx.output_shape;
    let batch = if n == 0 { "batch".to_string() } else { n.to_string() };
    println!(
        "{what} -> {} ({:.1} MiB, {} nodes, opset {}): images [{batch}, 3, {}, {}] -> output0 [{batch}, {rows}, {anchors}]",
        out.display(),
        onnx.bytes.len() as f64 / (1024.0 * 1024.0),
        onnx.nodes,
        gazegate_models::export::OPSET,
        args.imgsz,
        args.imgsz
    );
    println!("names: {}", gazegate_models::export::python_names(&onnx.metadata.names));
    Ok(ExitCode::SUCCESS)
}
