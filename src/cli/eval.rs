//! `gazegate eval`: score a detector on a labelled split, as Ultralytics `val` does.
//!
//! The arguments pick the detector (the Burn model with `--weights`, ONNX Runtime with
//! `--model`) and the thresholds; `gazegate_train::eval::evaluate` does the work (the same
//! metrics code the trainer's validation calls). Prints the paper's table (per class P, R, F1
//! and their macro average at the confidence that maximizes the mean F1) with mAP50 /
//! mAP50-95, and writes `metrics.json` plus the PNG plots.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, ensure};
use gazegate_dataset::{DataConfig, Split};
use gazegate_infer::metrics::ApConvention;
use gazegate_infer::{Detect, Detector, PostprocessConfig, Postprocessor, SessionConfig};
use gazegate_train::BurnDetector;
use gazegate_train::eval::{EvalOptions, EvalReport, evaluate};

/// AP convention on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ConventionArg {
    /// Ultralytics 8.4: no precision credit beyond the highest recall reached.
    Current,
    /// Ultralytics up to 8.3 and the official YOLOv9 repository.
    Legacy,
    /// pycocotools' COCOeval: its matching and its 101-step mean precision.
    Coco,
}

/// Arguments of `gazegate eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// ONNX detection model run by ONNX Runtime (ours from `gazegate export`, or an Ultralytics
    /// YOLOv8/9/11 export).
    #[arg(long, conflicts_with = "weights", required_unless_present = "weights")]
    model: Option<PathBuf>,
    /// Burn checkpoint: native safetensors (from `gazegate train`), an Ultralytics / official
    /// .pt, or the name of one the binary carries (`gazegate model info` lists them).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The dataset's data.yaml or its folder.
    #[arg(value_name = "DATA", required_unless_present = "data")]
    data_pos: Option<PathBuf>,
    /// The same as DATA, as flag (Ultralytics' `data=`).
    #[arg(long, value_name = "DATA", conflicts_with = "data_pos")]
    data: Option<PathBuf>,
    /// Split to score.
    #[arg(long, default_value = "val")]
    split: Split,
    /// Square input size, a multiple of 32 (default: the ONNX model's; for --weights the size it
    /// was trained at, else 640).
    #[arg(long)]
    imgsz: Option<u32>,
    /// Images per forward pass.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// ONNX Runtime threads (--model).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// NMS confidence threshold (Ultralytics val: 0.001, so the PR curve reaches low confidence).
    #[arg(long, default_value_t = 0.001)]
    conf: f32,
    /// NMS IoU threshold (Ultralytics val: 0.7).
    #[arg(long, default_value_t = 0.7)]
    iou: f32,
    /// Detections kept per image (Ultralytics: 300).
    #[arg(long, default_value_t = 300)]
    max_det: usize,
    /// How AP treats recall beyond the highest reached.
    #[arg(long, value_enum, default_value = "current")]
    ap_convention: ConventionArg,
    /// Also write every image's detections (original pixels) to predictions.jsonl in --out.
    #[arg(long)]
    save_predictions: bool,
    /// Also write COCO JSON in --out: the split's ground truth (instances.json) and the
    /// detections (predictions.coco.json: `[x, y, w, h]`, `image_id`, `category_id`, `score`),
    /// for pycocotools, CVAT or Label Studio.
    #[arg(long)]
    save_json: bool,
    /// Print the full result as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Folder for metrics.json and the plots (created; files of the same names in it are
    /// replaced). Default: a new numbered folder `--project/--name`, `exp`, `exp2`, ...
    #[arg(long)]
    out: Option<PathBuf>,
    /// Parent folder of the numbered run folders.
    #[arg(long, default_value = "runs/eval", conflicts_with = "out")]
    project: PathBuf,
    /// Run name (exp, exp2, … when taken).
    #[arg(long, default_value = "exp", conflicts_with = "out")]
    name: String,
}

impl EvalArgs {
    fn data(&self) -> &std::path::Path {
        self.data
            .as_deref()
            .or(self.data_pos.as_deref())
            .expect("clap requires DATA or --data")
    }
}

/// Open the model the arguments name; returns it with the square input size to letterbox to
/// (a rectangular ONNX model's long side: the evaluation runs its window of the square).
fn open_model(args: &EvalArgs) -> anyhow::Result<(Box<dyn Detect>, u32)> {
    if let Some(path) = &args.model {
        let config = SessionConfig {
            intra_threads: args.threads.max(1),
            ..SessionConfig::default()
        };
        let detector = Detector::open(path, config)?;
        let imgsz = detector.imgsz();
        if let Some(asked) = args.imgsz
            && asked != imgsz
        {
            let [h, w] = detector.info().imgsz;
            bail!(
                "--imgsz {asked}: the model {} was exported for {w}x{h}",
                path.display()
            );
        }
        return Ok((Box::new(detector), imgsz));
    }
    let path = args
        .weights
        .as_ref()
        .expect("clap requires --model or --weights");
    let detector = BurnDetector::load(&super::pretrained::resolve(path)?, args.imgsz, &[])?;
    let imgsz = detector.meta().imgsz;
    Ok((Box::new(detector), imgsz))
}

/// Run `gazegate eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    if let Some(imgsz) = args.imgsz {
        super::imgsz::check("--imgsz", imgsz as usize)?;
    }
    ensure!(args.batch > 0, "--batch must be at least 1");
    let post = PostprocessConfig {
        max_det: args.max_det,
        ..PostprocessConfig::validation()
            .with_conf(args.conf)
            .with_iou(args.iou)
    };
    Postprocessor::new(post)?;
    // The dataset is read before the model is opened, so a bad data.yaml is named first.
    DataConfig::load(args.data())?;
    let (mut detector, imgsz) = open_model(&args)?;
    let options = EvalOptions {
        split: args.split,
        imgsz,
        batch: args.batch,
        post,
        convention: match args.ap_convention {
            ConventionArg::Current => ApConvention::ReachedRecall,
            ConventionArg::Legacy => ApConvention::Legacy,
            ConventionArg::Coco => ApConvention::Coco,
        },
        coco: args.save_json,
        predictions: args.save_predictions,
    };
    let bar = if args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(0)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} images {per_sec} {eta}")
            .expect("valid template"),
    );
    let mut progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let model = args
        .model
        .as_ref()
        .or(args.weights.as_ref())
        .expect("clap requires one");
    let evaluation = evaluate(
        detector.as_mut(),
        model,
        args.data(),
        &options,
        &mut progress,
    )?;
    bar.finish_and_clear();
    for p in &evaluation.report.skipped_images {
        eprintln!("warning: skipped {p}");
    }
    // Named once the scoring worked: a failed run leaves no empty numbered folder.
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| gazegate_train::next_run_dir(&args.project, &args.name));
    let plots = evaluation.write(&out)?;
    if args.save_predictions {
        let names = &evaluation.report.metrics.names;
        let mut lines = String::new();
        for (file, dets) in &evaluation.predictions {
            let dets = gazegate_server::detections_to_json(dets, names);
            lines.push_str(&serde_json::json!({ "file": file, "detections": dets }).to_string());
            lines.push('\n');
        }
        gazegate_report::write_atomic(out.join("predictions.jsonl"), &lines)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&evaluation.report)?);
    } else {
        print!("{}", table(&evaluation.report));
        println!(
            "wrote metrics.json and {} plots to {}",
            plots.len(),
            out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The paper's table plus the mAP columns.
pub(crate) fn table(out: &EvalReport) -> String {
    use std::fmt::Write;
    let r = &out.metrics;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} on {} ({} split): {} images, {} instances",
        out.model,
        out.data.display(),
        out.split,
        r.images,
        r.instances
    );
    let _ = writeln!(
        s,
        "confidence maximizing the mean F1: {:.3}",
        r.best_confidence
    );
    let width = r
        .names
        .iter()
        .map(|n| n.chars().count())
        .max()
        .unwrap_or(0)
        .max("macro average".len());
    let _ = writeln!(
        s,
        "{:<width$}  {:>7} {:>9}  {:>6} {:>6} {:>6}  {:>6} {:>9}",
        "class", "images", "instances", "P", "R", "F1", "mAP50", "mAP50-95"
    );
    for c in &r.classes {
        let _ = writeln!(
            s,
            "{:<width$}  {:>7} {:>9}  {:>6.3} {:>6.3} {:>6.3}  {:>6.3} {:>9.3}",
            c.name, c.images, c.instances, c.precision, c.recall, c.f1, c.ap50, c.ap50_95
        );
    }
    let m = &r.mean;
    let _ = writeln!(
        s,
        "{:<width$}  {:>7} {:>9}  {:>6.3} {:>6.3} {:>6.3}  {:>6.3} {:>9.3}",
        "macro average", r.images, r.instances, m.precision, m.recall, m.f1, m.map50, m.map50_95
    );
    for &c in &r.classes_without_labels {
        let _ = writeln!(
            s,
            "{:<width$}  no labels in this split: left out of the averages",
            r.names[c]
        );
    }
    let sp = &out.speed_ms_per_image;
    let _ = writeln!(
        s,
        "speed per image: {:.1} ms loading, {:.1} ms inference, {:.2} ms post-processing",
        sp.load_ms, sp.inference_ms, sp.postprocess_ms
    );
    s
}
