//! `gazegate model`: inspect the YOLOv9 networks and checkpoints.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use gazegate_models::export::Precision;
use gazegate_models::{
    HeadFlavour, Variant, YoloV9, YoloV9Config, default_device, describe, read_checkpoint,
};

/// Subcommands of `gazegate model`.
#[derive(Debug, clap::Subcommand)]
pub enum ModelCommand {
    /// Layer table, parameter count and GFLOPs; with --weights, the checkpoint load report.
    Info(InfoArgs),
    /// Rewrite any checkpoint the model can import as a native safetensors checkpoint (same
    /// names, the configuration as metadata), optionally in half precision.
    Convert(ConvertArgs),
    /// Average fine-tunes of one start into one model (a uniform model soup): the recipe for a
    /// new look trains three seeds and serves their soup (docs/transfer.md).
    Soup(SoupArgs),
}

/// Head flavour on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum HeadArg {
    /// Ultralytics `Detect` (yolov9t.pt, yolov9s.pt).
    Detect,
    /// Official `DDetect` (gelan-t.pt, yolov9-t-converted.pt).
    Ddetect,
}

/// Arguments of `gazegate model info`.
#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// Size variant: t, s, m or c. With --weights and no --variant, the checkpoint's shapes decide.
    #[arg(long)]
    variant: Option<Variant>,
    /// Checkpoint to load (safetensors, an Ultralytics / official PyTorch .pt, or the name of
    /// one the binary carries, listed below the table).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Number of classes (default: the checkpoint's, else 80). A value different from the
    /// checkpoint's loads everything but the class branch.
    #[arg(long)]
    nc: Option<usize>,
    /// Head flavour (default: the checkpoint's, else Ultralytics Detect).
    #[arg(long, value_enum)]
    head: Option<HeadArg>,
    /// Square input size for output shapes and GFLOPs (a multiple of 32).
    #[arg(long, default_value_t = 640)]
    imgsz: usize,
    /// Print the table and report as JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `gazegate model convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// Checkpoint to read (safetensors, an Ultralytics / official PyTorch .pt, or the name of
    /// one the binary carries).
    #[arg(long)]
    weights: PathBuf,
    /// Native checkpoint to write (atomically).
    #[arg(long)]
    out: PathBuf,
    /// Store the float tensors as f16 (half the size; loading casts back to f32).
    #[arg(long)]
    half: bool,
    /// Class names to record in the checkpoint, comma-separated in class order (as `train`
    /// records the dataset's; needs --imgsz when the checkpoint carries none).
    #[arg(long, value_delimiter = ',')]
    names: Vec<String>,
    /// The training size to record in the checkpoint.
    #[arg(long)]
    imgsz: Option<u32>,
}

/// Arguments of `gazegate model soup`.
#[derive(Debug, clap::Args)]
pub struct SoupArgs {
    /// The checkpoints to average, comma-separated or repeated: fine-tunes of one start (the
    /// same network and classes).
    #[arg(long, value_delimiter = ',', required = true)]
    weights: Vec<PathBuf>,
    /// Native checkpoint to write (atomically), with the first checkpoint's names and size.
    #[arg(long)]
    out: PathBuf,
    /// Store the float tensors as f16.
    #[arg(long)]
    half: bool,
}

/// Run `gazegate model …`.
pub fn run(cmd: ModelCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        ModelCommand::Info(args) => info(args),
        ModelCommand::Convert(args) => convert(args),
        ModelCommand::Soup(args) => soup(args),
    }
}

fn info(args: InfoArgs) -> anyhow::Result<ExitCode> {
    super::imgsz::check("--imgsz", args.imgsz)?;
    let device = default_device();
    let ckpt = match &args.weights {
        Some(path) => Some(read_checkpoint(super::pretrained::resolve(path)?)?),
        None => None,
    };
    let inferred = ckpt.as_ref().and_then(|c| c.infer_config());
    let variant = args
        .variant
        .or(inferred.as_ref().map(|c| c.variant))
        .unwrap_or(Variant::T);
    let nc = args.nc.or(inferred.as_ref().map(|c| c.nc)).unwrap_or(80);
    let head = match args.head {
        Some(HeadArg::Detect) => HeadFlavour::Detect,
        Some(HeadArg::Ddetect) => HeadFlavour::DDetect,
        None => inferred.as_ref().map_or(HeadFlavour::Detect, |c| c.head),
    };
    let config = YoloV9Config::new(variant).with_nc(nc).with_head(head);
    let mut model: YoloV9 = config.init(&device);
    let report = match (&ckpt, &args.weights) {
        (Some(c), Some(_)) => Some(model.load_checkpoint(c)?),
        _ => None,
    };
    let table = model.layer_table(args.imgsz);
    let params = model.param_count();
    let gflops: f64 = table.iter().map(|r| r.gflops).sum();
    if args.json {
        let json = serde_json::json!({
            "model": describe(&config),
            "config": config,
            "imgsz": args.imgsz,
            "params": params,
            "gflops": gflops,
            "layers": table,
            "load_report": report,
            "embedded_checkpoints": super::pretrained::EMBEDDED.iter().map(|e| serde_json::json!({
                "name": e.name,
                "about": e.about,
                "bytes": e.bytes.len(),
                "train_default": e.name == super::pretrained::RECOMMENDED,
            })).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&json)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:>4}  {:<12} {:>10}  {:<34} {:>16} {:>8}",
        "idx", "from", "params", "block", "output", "GFLOPs"
    );
    for r in &table {
        let from = r
            .from
            .iter()
            .map(i32::to_string)
            .collect::<Vec<_>>()
            .join(",");
        let out = format!("{}x{}x{}", r.out[0], r.out[1], r.out[2]);
        println!(
            "{:>4}  {:<12} {:>10}  {:<34} {:>16} {:>8.3}",
            r.index,
            from,
            group(r.params),
            r.block,
            out,
            r.gflops
        );
    }
    println!(
        "{}: {} parameters, {:.2} GFLOPs at {}x{}",
        describe(&config),
        group(params),
        gflops,
        args.imgsz,
        args.imgsz
    );
    if let (Some(report), Some(c)) = (&report, &ckpt) {
        let entry = c
            .entry
            .as_deref()
            .map(|e| format!(", entry '{e}'"))
            .unwrap_or_default();
        println!("\nweights {} ({:?}{entry}):", c.path.display(), c.format);
        println!("{report}");
    }
    println!("\ncheckpoints this gazegate carries (give the name to any --weights):");
    let width = super::pretrained::EMBEDDED
        .iter()
        .map(|e| e.name.len())
        .max();
    for e in &super::pretrained::EMBEDDED {
        let default = if e.name == super::pretrained::RECOMMENDED {
            " (`train`'s default start)"
        } else {
            ""
        };
        println!(
            "  {:<w$} {}{default}",
            e.name,
            e.about,
            w = width.unwrap_or(0)
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn convert(args: ConvertArgs) -> anyhow::Result<ExitCode> {
    let ckpt = read_checkpoint(super::pretrained::resolve(&args.weights)?)?;
    let (model, report) = YoloV9::from_checkpoint(&ckpt, None, &default_device())?;
    if !report.is_exact() {
        bail!(
            "{}: not every tensor maps onto {}: {}",
            args.weights.display(),
            describe(model.config()),
            report.mismatch_summary()
        );
    }
    let precision = precision_of(args.half);
    // A trained checkpoint's names and size travel with it; the flags set or replace them.
    let meta = match (ckpt.meta.clone(), args.names.is_empty(), args.imgsz) {
        (meta, true, None) => meta,
        (meta, _, imgsz) => {
            let names = if args.names.is_empty() {
                meta.as_ref().map(|m| m.names.clone()).unwrap_or_default()
            } else {
                args.names.iter().map(|n| n.trim().to_string()).collect()
            };
            let Some(imgsz) = imgsz.or(meta.as_ref().map(|m| m.imgsz)) else {
                bail!(
                    "--names: give --imgsz too ({} records no training size)",
                    args.weights.display()
                );
            };
            if names.len() != model.nc() {
                bail!(
                    "--names: {} names for a model of {} classes",
                    names.len(),
                    model.nc()
                );
            }
            super::imgsz::check("--imgsz", imgsz as usize)?;
            Some(gazegate_models::CheckpointMeta { names, imgsz })
        }
    };
    match &meta {
        Some(meta) => model.save_with_meta(&args.out, precision, meta)?,
        None => model.save_as(&args.out, precision)?,
    }
    let bytes = std::fs::metadata(&args.out)?.len();
    println!(
        "wrote {} ({}, {} parameters, {precision:?}, {:.1} MB)",
        args.out.display(),
        describe(model.config()),
        group(model.param_count()),
        bytes as f64 / 1e6
    );
    Ok(ExitCode::SUCCESS)
}

fn soup(args: SoupArgs) -> anyhow::Result<ExitCode> {
    let ingredients = args
        .weights
        .iter()
        .map(|w| Ok(read_checkpoint(super::pretrained::resolve(w)?)?))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let precision = precision_of(args.half);
    let model = gazegate_models::write_soup(&ingredients, &args.out, precision)?;
    println!(
        "wrote {} (the mean of {} checkpoints of {}, {precision:?})",
        args.out.display(),
        ingredients.len(),
        describe(model.config()),
    );
    Ok(ExitCode::SUCCESS)
}

/// The precision `--half` asks for.
fn precision_of(half: bool) -> Precision {
    if half { Precision::F16 } else { Precision::F32 }
}

/// 2128720 → "2,128,720".
fn group(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}
