//! `gazegate eval`: score a detector on a labelled split, as Ultralytics `val` does.
//!
//! Loader (validation mode: letterbox only, letterboxes recorded) -> detector (the Burn model
//! with `--weights`, ONNX Runtime with `--model`) -> the shared
//! post-processing (`gazegate_infer::Postprocessor`, validation thresholds) -> the shared metrics
//! (`gazegate_infer::metrics::DetectionMetrics`, the same code the trainer's validation calls).
//! Prints the paper's table (per class P, R, F1 and their macro average at the confidence that
//! maximizes the mean F1) with mAP50 / mAP50-95, and writes `metrics.json` plus the PNG plots.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use burn::prelude::*;
use gazegate_dataset::{Batch, DataConfig, Letterbox, Loader, LoaderConfig, Mosaic, Split};
use gazegate_infer::metrics::{ApConvention, DetectionMetrics, MetricsReport, batch_ground_truth};
use gazegate_infer::{Detector, HeadShape, PostprocessConfig, Postprocessor, SessionConfig};
use gazegate_models::{YoloV9, default_device, describe, read_checkpoint};
use serde::Serialize;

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
    /// Burn checkpoint: native safetensors (from `gazegate train`) or an Ultralytics / official
    /// .pt.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The dataset's data.yaml.
    #[arg(long)]
    data: PathBuf,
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
    /// Folder for metrics.json and the plots (created; existing files of the same names are
    /// replaced).
    #[arg(long, default_value = "runs/eval")]
    out: PathBuf,
}

/// A model that maps a batch of letterboxed images to the detection head output.
trait EvalModel {
    /// What it is, for the report.
    fn describe(&self) -> String;
    /// Number of classes it predicts.
    fn classes(&self) -> usize;
    /// Its class names, when the file carries them.
    fn names(&self) -> Option<&[String]>;
    /// `[N, 3, H, W]` RGB in [0, 1] -> `[N, 4 + nc, A]` row-major and its per-image shape.
    fn run(&mut self, images: &[f32], shape: [usize; 4]) -> anyhow::Result<(Vec<f32>, HeadShape)>;
    /// The `[h, w]` window of the loader's square input it runs on, when its input is a
    /// rectangle (an `export --imgsz H,W` model); `None` runs the whole square.
    fn window(&self) -> Option<[usize; 2]> {
        None
    }
}

/// Whether each image's picture lies inside the centred `[h, w]` window of the `s` x `s`
/// letterboxed input (then the window is exactly that rectangle's own letterbox).
fn check_fits_window(
    letterboxes: &[Letterbox],
    sources: &[PathBuf],
    s: usize,
    [h, w]: [usize; 2],
) -> anyhow::Result<()> {
    let (oy, ox) = (((s - h) / 2) as f32, ((s - w) / 2) as f32);
    for (lb, src) in letterboxes.iter().zip(sources) {
        let inside = lb.pad_x >= ox
            && lb.pad_x + lb.new_width as f32 <= ox + w as f32
            && lb.pad_y >= oy
            && lb.pad_y + lb.new_height as f32 <= oy + h as f32;
        if !inside {
            bail!(
                "{}: a {}x{} image does not fit the model's {w}x{h} input (its letterbox in {s}x{s} reaches outside the centred {w}x{h}); evaluate on frames of the aspect ratio the model was exported for",
                src.display(),
                lb.orig_width,
                lb.orig_height
            );
        }
    }
    Ok(())
}

/// The Burn YOLOv9, fused, on the default device.
struct BurnDetector {
    model: YoloV9,
    device: Device,
    name: String,
    names: Option<Vec<String>>,
    trained_imgsz: Option<u32>,
}

impl BurnDetector {
    fn load(path: &Path) -> anyhow::Result<Self> {
        let device = default_device();
        let ckpt = read_checkpoint(path)?;
        let (model, _report) = YoloV9::from_checkpoint(&ckpt, None, &device)?;
        let name = format!("{} from {}", describe(model.config()), path.display());
        // The inference form: BatchNorm folded and RepConvN merged (Ultralytics fuses for val).
        let (names, trained_imgsz) = ckpt
            .meta
            .map_or((None, None), |m| (Some(m.names), Some(m.imgsz)));
        Ok(Self {
            model: model.fuse(),
            device,
            name,
            names,
            trained_imgsz,
        })
    }
}

impl EvalModel for BurnDetector {
    fn describe(&self) -> String {
        self.name.clone()
    }

    fn classes(&self) -> usize {
        self.model.nc()
    }

    fn names(&self) -> Option<&[String]> {
        // Those `gazegate train` wrote; imported checkpoints carry none.
        self.names.as_deref()
    }

    fn run(&mut self, images: &[f32], shape: [usize; 4]) -> anyhow::Result<(Vec<f32>, HeadShape)> {
        YoloV9::check_input(shape)?;
        let x = Tensor::<1>::from_floats(images, &self.device).reshape(shape);
        let y = self.model.valid().forward(x);
        let (_, head) = HeadShape::from_dims(&y.dims())?;
        let values = y
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("model output: {e:?}"))?;
        Ok((values, head))
    }
}

/// An ONNX detection model in ONNX Runtime (the `infer` crate's session).
struct OnnxDetector {
    detector: Detector,
}

impl EvalModel for OnnxDetector {
    fn describe(&self) -> String {
        let info = self.detector.info();
        format!(
            "ONNX {} ({} classes, input {}x{})",
            info.path.display(),
            info.classes,
            info.imgsz[1],
            info.imgsz[0]
        )
    }

    fn classes(&self) -> usize {
        self.detector.info().classes
    }

    fn names(&self) -> Option<&[String]> {
        let names = &self.detector.info().metadata.names;
        (!names.is_empty()).then_some(names.as_slice())
    }

    fn run(&mut self, images: &[f32], shape: [usize; 4]) -> anyhow::Result<(Vec<f32>, HeadShape)> {
        let [n, _, s, _] = shape;
        let Some([h, w]) = self.window() else {
            let (values, dims) = self.detector.run_raw(images, n)?;
            return Ok((values, HeadShape::from_dims(&dims)?.1));
        };
        // A rectangular model (`export --imgsz H,W`): the loader letterboxes into s x s with s
        // the long side, and the centred H x W window of that square is exactly the rectangle's
        // own letterbox, the same picture with the same rounding of the padding, shifted by a
        // whole number of pixels, whenever the picture lies inside the window (the caller
        // checks it, [`check_fits_window`]). The boxes come back shifted by the window's offset
        // into the square's coordinates.
        let (oy, ox) = ((s - h) / 2, (s - w) / 2);
        let mut window = Vec::with_capacity(n * 3 * h * w);
        for plane in images.chunks_exact(s * s) {
            for row in plane.chunks_exact(s).skip(oy).take(h) {
                window.extend_from_slice(&row[ox..ox + w]);
            }
        }
        let (mut values, dims) = self.detector.run_raw(&window, n)?;
        let (_, head) = HeadShape::from_dims(&dims)?;
        for image in values.chunks_exact_mut((4 + head.classes) * head.anchors) {
            image[..head.anchors]
                .iter_mut()
                .for_each(|cx| *cx += ox as f32);
            image[head.anchors..2 * head.anchors]
                .iter_mut()
                .for_each(|cy| *cy += oy as f32);
        }
        Ok((values, head))
    }

    fn window(&self) -> Option<[usize; 2]> {
        let [h, w] = self.detector.info().imgsz;
        (h != w).then_some([h, w])
    }
}

/// Open the model the arguments name; returns it with the square input size to letterbox to
/// (a rectangular ONNX model's long side: [`OnnxDetector::run`] takes its window of the square).
fn open_model(args: &EvalArgs) -> anyhow::Result<(Box<dyn EvalModel>, PathBuf, u32)> {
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
        return Ok((Box::new(OnnxDetector { detector }), path.clone(), imgsz));
    }
    let path = args
        .weights
        .as_ref()
        .expect("clap requires --model or --weights");
    let detector = BurnDetector::load(path)?;
    let imgsz = args.imgsz.or(detector.trained_imgsz).unwrap_or(640);
    Ok((Box::new(detector), path.clone(), imgsz))
}

/// Milliseconds per image of each stage, like Ultralytics' speed line.
#[derive(Debug, Default, Serialize)]
struct Speed {
    /// Decoding, letterboxing and batching (waiting on the loader thread).
    load_ms: f64,
    /// The forward pass.
    inference_ms: f64,
    /// Confidence filter, NMS and un-letterboxing.
    postprocess_ms: f64,
}

/// What `--json` prints and `metrics.json` holds.
#[derive(Debug, Serialize)]
struct EvalOutput<'a> {
    model: String,
    data: &'a Path,
    split: String,
    imgsz: u32,
    postprocess: PostprocessConfig,
    skipped_images: Vec<String>,
    speed_ms_per_image: Speed,
    metrics: &'a MetricsReport,
}

/// Run `gazegate eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    if let Some(imgsz) = args.imgsz
        && (imgsz == 0 || !imgsz.is_multiple_of(32))
    {
        bail!("--imgsz {imgsz}: must be a positive multiple of 32 (the largest stride)");
    }
    ensure!(args.batch > 0, "--batch must be at least 1");
    let post = PostprocessConfig::validation()
        .with_conf(args.conf)
        .with_iou(args.iou);
    let post = PostprocessConfig {
        max_det: args.max_det,
        ..post
    };
    let mut postprocessor = Postprocessor::new(post)?;

    let data = DataConfig::load(&args.data)?;
    let (mut detector, model_path, imgsz) = open_model(&args)?;
    check_classes(&data, detector.as_ref(), &model_path)?;

    let config = LoaderConfig {
        imgsz,
        batch_size: args.batch,
        shuffle: false,
        augment: None,
        ..LoaderConfig::default()
    };
    let (loader, skipped) = Loader::from_split(&data, args.split, config)?;
    for p in &skipped {
        eprintln!("warning: skipped {}", p);
    }
    let convention = match args.ap_convention {
        ConventionArg::Current => ApConvention::ReachedRecall,
        ConventionArg::Legacy => ApConvention::Legacy,
        ConventionArg::Coco => ApConvention::Coco,
    };
    let mut metrics = DetectionMetrics::new(data.names.clone()).with_convention(convention);

    let bar = if args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(loader.len() as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} images {per_sec} {eta}")
            .expect("valid template"),
    );
    let (mut load, mut infer, mut postprocess) = (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let mut predictions = String::new();
    let mut coco = gazegate_infer::coco::CocoExport::new(&data.names);
    let mut waited = Instant::now();
    for batch in loader.epoch(0, Mosaic::Off) {
        let batch = batch?;
        load += waited.elapsed();
        let letterboxes = letterboxes(&batch)?;
        if let Some(window) = detector.window() {
            check_fits_window(&letterboxes, &batch.sources, batch.shape[2], window)?;
        }
        let started = Instant::now();
        let (head, shape) = detector.run(&batch.images, batch.shape)?;
        infer += started.elapsed();
        let started = Instant::now();
        let detections =
            postprocessor.run_batch(&head, batch.shape[0], shape, Some(&letterboxes))?;
        postprocess += started.elapsed();
        for (i, dets) in detections.iter().enumerate() {
            metrics
                .add(dets, &batch_ground_truth(&batch, i))
                .with_context(|| batch.sources[i].display().to_string())?;
            if args.save_json {
                let size = batch
                    .letterboxes
                    .get(i)
                    .and_then(Option::as_ref)
                    .map_or((batch.shape[3] as u32, batch.shape[2] as u32), |l| {
                        (l.orig_width, l.orig_height)
                    });
                coco.add(
                    &batch.sources[i].display().to_string(),
                    size,
                    &batch_ground_truth(&batch, i),
                    dets,
                );
            }
            if args.save_predictions {
                let line = serde_json::json!({ "file": batch.sources[i], "detections": gazegate_server::detections_to_json(dets, &data.names) });
                predictions.push_str(&line.to_string());
                predictions.push('\n');
            }
        }
        bar.inc(batch.shape[0] as u64);
        waited = Instant::now();
    }
    bar.finish_and_clear();
    let report = metrics.finish();
    let per_image = |d: Duration| d.as_secs_f64() * 1000.0 / report.images.max(1) as f64;
    let output = EvalOutput {
        model: detector.describe(),
        data: &args.data,
        split: args.split.to_string(),
        imgsz,
        postprocess: *postprocessor.config(),
        skipped_images: skipped.iter().map(|p| p.to_string()).collect(),
        speed_ms_per_image: Speed {
            load_ms: per_image(load),
            inference_ms: per_image(infer),
            postprocess_ms: per_image(postprocess),
        },
        metrics: &report,
    };
    let json = serde_json::to_string_pretty(&output)?;
    gazegate_report::write_atomic(args.out.join("metrics.json"), &json)?;
    if args.save_json {
        gazegate_report::write_atomic(
            args.out.join("instances.json"),
            serde_json::to_string(&coco.instances_json())?,
        )?;
        gazegate_report::write_atomic(
            args.out.join("predictions.coco.json"),
            serde_json::to_string(coco.results())?,
        )?;
    }
    let plots = gazegate_infer::plots::write_plots(&report, &args.out)?;
    if args.save_predictions {
        gazegate_report::write_atomic(args.out.join("predictions.jsonl"), &predictions)?;
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{}", table(&output));
        println!(
            "wrote metrics.json and {} plots to {}",
            plots.len(),
            args.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// A dataset must name exactly the classes the model predicts (by count, and by name when the
/// model file carries names).
fn check_classes(
    data: &DataConfig,
    detector: &dyn EvalModel,
    model_path: &Path,
) -> anyhow::Result<()> {
    if data.nc() != detector.classes() {
        bail!(
            "{}: the dataset has {} classes ({}) but the model {} predicts {}",
            data.yaml.display(),
            data.nc(),
            data.names.join(", "),
            model_path.display(),
            detector.classes()
        );
    }
    if let Some(names) = detector.names()
        && names != data.names.as_slice()
    {
        bail!(
            "{}: the dataset's class names ({}) differ from the model {}'s ({})",
            data.yaml.display(),
            data.names.join(", "),
            model_path.display(),
            names.join(", ")
        );
    }
    Ok(())
}

/// The batch's letterboxes; the validation loader records one per image.
fn letterboxes(batch: &Batch) -> anyhow::Result<Vec<Letterbox>> {
    batch
        .letterboxes
        .iter()
        .zip(&batch.sources)
        .map(|(lb, src)| {
            lb.with_context(|| {
                format!(
                    "{}: the loader gave no letterbox (not a validation batch)",
                    src.display()
                )
            })
        })
        .collect()
}

/// The paper's table plus the mAP columns.
fn table(out: &EvalOutput<'_>) -> String {
    use std::fmt::Write;
    let r = out.metrics;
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
