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
    /// Checkpoint (native safetensors, or an Ultralytics / official PyTorch .pt or safetensors),
    /// or the name of one the binary carries (`gazegate model info` lists them).
    #[arg(long)]
    pub weights: PathBuf,
    /// Input size in pixels, multiples of 32: one value for a square input, or H,W for a
    /// rectangle (Ultralytics' `imgsz=(h, w)`; 256,320 fits 4:3 frames at 320, 192,320 16:9).
    /// Default: the size the checkpoint was trained at, else 640.
    #[arg(long, value_delimiter = ',', num_args = 1)]
    pub imgsz: Vec<usize>,
    /// A symbolic batch axis (any batch size at run time) instead of a fixed one.
    #[arg(long)]
    pub dynamic: bool,
    /// Fixed batch size (without --dynamic).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// FP16 weights, input and output (for GPU execution providers; CPUs run FP32 faster).
    #[arg(long)]
    pub half: bool,
    /// Class names, comma-separated, in class order (default: those of --data, else the
    /// checkpoint's own from training, else class0, class1, ...).
    #[arg(long, value_delimiter = ',')]
    pub names: Vec<String>,
    /// Output file (default: the weights path with the extension .onnx, or -int8.onnx).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// INT8 post-training quantization (QDQ: int8 weights, uint8 activations) for CPUs;
    /// activation ranges are calibrated through ONNX Runtime on images of --data.
    #[arg(long, requires = "data", conflicts_with = "half")]
    pub int8: bool,
    /// The dataset whose images calibrate --int8 (its train split; its names when --names is not
    /// given).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Calibration images at most, spread evenly over the split (Ultralytics' int8 export uses
    /// a dataloader's worth).
    #[arg(long, default_value_t = 64)]
    pub calib_images: usize,
    /// Also write a Triton Inference Server model repository here: `DIR/<name>/config.pbtxt`
    /// (from the exported graph) and `DIR/<name>/1/model.onnx` (see docs/deploy.md).
    #[arg(long, conflicts_with = "int8")]
    pub triton: Option<PathBuf>,
    /// The model's name in the Triton repository.
    #[arg(long, default_value = "gazegate")]
    pub triton_name: String,
    /// Also write a Seldon MLServer model folder here: `DIR/<name>/model-settings.json` (its
    /// tensors from the exported graph), `model.onnx` and the ONNX Runtime runtime it names
    /// (see docs/deploy.md).
    #[arg(long, conflicts_with = "int8")]
    pub mlserver: Option<PathBuf>,
    /// The model's name in the MLServer folder.
    #[arg(long, default_value = "gazegate")]
    pub mlserver_name: String,
}

/// Run `gazegate export`.
pub fn run(args: ExportArgs) -> anyhow::Result<ExitCode> {
    let default_out = if args.int8 {
        format!("{}-int8.onnx", args.weights.with_extension("").display())
    } else {
        args.weights.with_extension("onnx").display().to_string()
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(default_out));
    if out == args.weights {
        anyhow::bail!(
            "--out {} is the weights file itself; choose another name",
            out.display()
        );
    }
    let ckpt = read_checkpoint(super::pretrained::resolve(&args.weights)?)?;
    let trained = ckpt.meta.clone();
    let imgsz = match args.imgsz[..] {
        [] => [trained.as_ref().map_or(640, |m| m.imgsz as usize); 2],
        [s] => [s, s],
        [h, w] => [h, w],
        _ => anyhow::bail!(
            "--imgsz {:?}: give one size (square) or two, H,W",
            args.imgsz
        ),
    };
    let (model, _report) = YoloV9::from_checkpoint(&ckpt, None, &default_device())?;
    let what = describe(model.config());
    let data = args
        .data
        .as_ref()
        .map(gazegate_dataset::DataConfig::load)
        .transpose()?;
    let names = match (&data, trained, args.names.is_empty()) {
        (_, _, false) => args.names.iter().map(|n| n.trim().to_string()).collect(),
        (Some(d), _, true) => d.names.clone(),
        (None, Some(m), true) => m.names,
        (None, None, true) => vec![],
    };
    let config = ExportConfig::new(imgsz[0])
        .with_imgsz(imgsz)
        .with_batch(if args.dynamic {
            Batch::Dynamic
        } else {
            Batch::Static(args.batch)
        })
        .with_precision(if args.half {
            Precision::F16
        } else {
            Precision::F32
        })
        .with_names(names);
    let onnx = model
        .to_onnx(&config)
        .with_context(|| format!("exporting {}", args.weights.display()))?;
    let mut size = onnx.bytes.len();
    match &data {
        Some(data) if args.int8 => {
            let images = calibration_images(data, args.calib_images)?;
            super::predict::ensure_onnxruntime()?;
            let session = gazegate_infer::SessionConfig {
                intra_threads: 2,
                ..Default::default()
            };
            let (bytes, report) =
                gazegate_infer::quantize::quantize(&onnx.bytes, &out, &images, session)?;
            gazegate_report::write_atomic(&out, &bytes)?;
            size = bytes.len();
            println!(
                "int8: {} activations and {} convolutions quantized, {} average pools as depthwise convolutions ({} tail nodes kept float), calibrated on {} images of {}",
                report.activations,
                report.convs,
                report.pools,
                report.float_tail,
                report.calibration_images,
                data.yaml.display()
            );
        }
        _ => onnx.save(&out)?,
    }
    if let Some(repo) = &args.triton {
        let config = gazegate_models::export::triton::TritonConfig::new(&args.triton_name);
        let dir = gazegate_models::export::triton::write_triton_repo(repo, &onnx, &config)?;
        println!("triton: {}", dir.join("config.pbtxt").display());
    }
    if let Some(repo) = &args.mlserver {
        let dir = gazegate_models::export::mlserver::write_mlserver_repo(
            repo,
            &onnx,
            &args.mlserver_name,
        )?;
        println!("mlserver: {}", dir.join("model-settings.json").display());
    }
    print_summary(&what, &out, size, &onnx);
    Ok(ExitCode::SUCCESS)
}

/// What was exported, in one line, and its class names.
pub(crate) fn print_summary(
    what: &str,
    out: &std::path::Path,
    size: usize,
    onnx: &gazegate_models::export::OnnxModel,
) {
    let [n, rows, anchors] = onnx.output_shape;
    let batch = if n == 0 {
        "batch".to_string()
    } else {
        n.to_string()
    };
    let [h, w] = onnx.metadata.imgsz;
    println!(
        "{what} -> {} ({:.1} MiB, {} nodes, opset {}): images [{batch}, 3, {h}, {w}] -> output0 [{batch}, {rows}, {anchors}]",
        out.display(),
        size as f64 / (1024.0 * 1024.0),
        onnx.nodes,
        gazegate_models::export::OPSET,
    );
    println!(
        "names: {}",
        gazegate_models::export::python_names(&onnx.metadata.names)
    );
}

/// Up to `n` decoded images spread evenly over the train split of `data` (the validation split
/// when there is no train image): calibrating on the split the metrics are not taken on.
fn calibration_images(
    data: &gazegate_dataset::DataConfig,
    n: usize,
) -> anyhow::Result<Vec<image::RgbImage>> {
    use gazegate_dataset::Split;
    anyhow::ensure!(n > 0, "--calib-images must be at least 1");
    let mut files = Vec::new();
    for split in [Split::Train, Split::Val] {
        files = gazegate_dataset::image_files(data.split(split).unwrap_or_default())?;
        if !files.is_empty() {
            break;
        }
    }
    anyhow::ensure!(
        !files.is_empty(),
        "{}: no images in its train or val split to calibrate --int8 on",
        data.yaml.display()
    );
    let step = (files.len() as f64 / n as f64).max(1.0);
    let picked: Vec<_> = (0..n.min(files.len()))
        .map(|i| &files[(i as f64 * step) as usize])
        .collect();
    picked
        .into_iter()
        .map(|p| gazegate_infer::preprocess::decode(p).map_err(anyhow::Error::from))
        .collect()
}
