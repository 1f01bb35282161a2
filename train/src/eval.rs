//! Scoring a detector on a labelled split, as Ultralytics `val` does (`gazegate eval`).
//!
//! Loader (validation mode: letterbox only, letterboxes recorded) -> any [`Detect`] (the Burn
//! model or ONNX Runtime) -> the shared post-processing at validation thresholds -> the shared
//! metrics ([`DetectionMetrics`], the code the trainer's validation calls).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use gazegate_dataset::{Batch, DataConfig, Letterbox, Loader, LoaderConfig, Mosaic, Split};
use gazegate_infer::coco::CocoExport;
use gazegate_infer::metrics::{ApConvention, DetectionMetrics, MetricsReport, batch_ground_truth};
use gazegate_infer::{Detect, Detection, HeadShape, ModelMeta, PostprocessConfig, Postprocessor};
use serde::Serialize;

use crate::error::{Error, Result};

/// What to score and how.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The split to score.
    pub split: Split,
    /// The square size the loader letterboxes to (a rectangular model runs its centred window).
    pub imgsz: u32,
    /// Images per forward pass.
    pub batch: usize,
    /// Confidence, NMS and `max_det` (Ultralytics val: conf 0.001, IoU 0.7, 300).
    pub post: PostprocessConfig,
    /// How AP treats recall beyond the highest reached.
    pub convention: ApConvention,
    /// Keep the split's ground truth and the detections for COCO's files.
    pub coco: bool,
    /// Keep every image's detections.
    pub predictions: bool,
}

impl EvalOptions {
    /// Ultralytics `val`'s settings on `split` at `imgsz`: batch 8, conf 0.001, IoU 0.7, 300
    /// detections per image, multi-label, AP over the recall reached; nothing kept.
    pub fn validation(split: Split, imgsz: u32) -> Self {
        Self {
            split,
            imgsz,
            batch: 8,
            post: PostprocessConfig::validation(),
            convention: ApConvention::ReachedRecall,
            coco: false,
            predictions: false,
        }
    }
}

/// Milliseconds per image of each stage, like Ultralytics' speed line.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Speed {
    /// Decoding, letterboxing and batching (waiting on the loader thread).
    pub load_ms: f64,
    /// The forward pass.
    pub inference_ms: f64,
    /// Confidence filter, NMS and un-letterboxing.
    pub postprocess_ms: f64,
}

/// What `eval --json` prints and `metrics.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// What ran.
    pub model: String,
    /// The data.yaml.
    pub data: PathBuf,
    /// The split scored.
    pub split: String,
    /// The loader's square size.
    pub imgsz: u32,
    /// The post-processing used.
    pub postprocess: PostprocessConfig,
    /// Images the loader could not read.
    pub skipped_images: Vec<String>,
    /// Time per image.
    pub speed_ms_per_image: Speed,
    /// The scores.
    pub metrics: MetricsReport,
}

/// A report plus what the options asked to keep.
#[derive(Debug)]
pub struct Evaluation {
    /// The scores and timings.
    pub report: EvalReport,
    /// Ground truth and detections in COCO's form (with [`EvalOptions::coco`]).
    pub coco: Option<CocoExport>,
    /// Each image's file and detections in its own pixels (with [`EvalOptions::predictions`]).
    pub predictions: Vec<(PathBuf, Vec<Detection>)>,
}

/// Score `detector` (read from the file `model`, which errors name) on `options.split` of the
/// dataset `data_yaml`; `progress` hears the number of images done after each batch.
pub fn evaluate(
    detector: &mut dyn Detect,
    model: &Path,
    data_yaml: &Path,
    options: &EvalOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Evaluation> {
    let data = DataConfig::load(data_yaml)?;
    let meta = detector.meta();
    check_classes(&data, &meta, model)?;
    let mut postprocessor = Postprocessor::new(options.post)?;
    let config = LoaderConfig {
        imgsz: options.imgsz,
        batch_size: options.batch,
        shuffle: false,
        augment: None,
        ..LoaderConfig::default()
    };
    let (loader, skipped) = Loader::from_split(&data, options.split, config)?;
    let total = loader.len();
    let mut metrics = DetectionMetrics::new(data.names.clone()).with_convention(options.convention);
    let mut coco = options.coco.then(|| CocoExport::new(&data.names));
    let mut predictions = Vec::new();
    let (mut load, mut infer, mut post) = (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let (mut done, mut waited) = (0, Instant::now());
    for batch in loader.epoch(0, Mosaic::Off) {
        let batch = batch?;
        load += waited.elapsed();
        let letterboxes = letterboxes(&batch)?;
        let started = Instant::now();
        let (head, shape) = windowed_head(detector, &meta, &batch, &letterboxes)?;
        infer += started.elapsed();
        let started = Instant::now();
        let detections =
            postprocessor.run_batch(&head, batch.shape[0], shape, Some(&letterboxes))?;
        post += started.elapsed();
        for (i, dets) in detections.into_iter().enumerate() {
            let truth = batch_ground_truth(&batch, i);
            metrics
                .add(&dets, &truth)
                .map_err(|e| image_error(&batch.sources[i], e))?;
            if let Some(coco) = &mut coco {
                let lb = &letterboxes[i];
                let name = batch.sources[i].display().to_string();
                coco.add(&name, (lb.orig_width, lb.orig_height), &truth, &dets);
            }
            if options.predictions {
                predictions.push((batch.sources[i].clone(), dets));
            }
        }
        done += batch.shape[0];
        progress(done, total);
        waited = Instant::now();
    }
    let metrics = metrics.finish();
    let per_image = |d: Duration| d.as_secs_f64() * 1000.0 / metrics.images.max(1) as f64;
    let report = EvalReport {
        model: detector.describe(),
        data: data_yaml.to_path_buf(),
        split: options.split.to_string(),
        imgsz: options.imgsz,
        postprocess: *postprocessor.config(),
        skipped_images: skipped.iter().map(|p| p.to_string()).collect(),
        speed_ms_per_image: Speed {
            load_ms: per_image(load),
            inference_ms: per_image(infer),
            postprocess_ms: per_image(post),
        },
        metrics,
    };
    Ok(Evaluation {
        report,
        coco,
        predictions,
    })
}

/// A metrics error about one image, naming it.
fn image_error(source: &Path, e: gazegate_infer::Error) -> Error {
    Error::State {
        path: source.to_path_buf(),
        message: e.to_string(),
    }
}

/// A dataset must name exactly the classes the model predicts (by count, and by name when the
/// model file carries names).
fn check_classes(data: &DataConfig, meta: &ModelMeta, model: &Path) -> Result<()> {
    let model = model.display();
    let dataset = |message: String| Error::Dataset {
        data: data.yaml.clone(),
        message,
    };
    if data.nc() != meta.classes() {
        return Err(dataset(format!(
            "the dataset has {} classes ({}) but the model {model} predicts {}",
            data.nc(),
            data.names.join(", "),
            meta.classes()
        )));
    }
    if meta.named && meta.names != data.names {
        return Err(dataset(format!(
            "the dataset's class names ({}) differ from the model {model}'s ({})",
            data.names.join(", "),
            meta.names.join(", ")
        )));
    }
    Ok(())
}

/// The batch's letterboxes; the validation loader records one per image.
fn letterboxes(batch: &Batch) -> Result<Vec<Letterbox>> {
    batch
        .letterboxes
        .iter()
        .zip(&batch.sources)
        .map(|(lb, src)| {
            lb.ok_or_else(|| Error::State {
                path: src.clone(),
                message: "the loader gave no letterbox (not a validation batch)".into(),
            })
        })
        .collect()
}

/// The head of a batch letterboxed into the loader's `s` x `s` square. A rectangular model
/// (`export --imgsz H,W`) runs the centred H x W window of that square, which is exactly the
/// rectangle's own letterbox (the same picture and padding rounding, shifted by whole pixels)
/// whenever each picture lies inside the window; its boxes come back shifted into the square.
fn windowed_head(
    detector: &mut dyn Detect,
    meta: &ModelMeta,
    batch: &Batch,
    letterboxes: &[Letterbox],
) -> Result<(Vec<f32>, HeadShape)> {
    let [n, _, s, _] = batch.shape;
    let (w, h) = (meta.input_size.0 as usize, meta.input_size.1 as usize);
    if (w, h) == (s, s) {
        return Ok(detector.head(&batch.images, n)?);
    }
    check_fits_window(letterboxes, &batch.sources, s, [h, w])?;
    let (oy, ox) = ((s - h) / 2, (s - w) / 2);
    let mut window = Vec::with_capacity(n * 3 * h * w);
    for plane in batch.images.chunks_exact(s * s) {
        for row in plane.chunks_exact(s).skip(oy).take(h) {
            window.extend_from_slice(&row[ox..ox + w]);
        }
    }
    let (mut values, head) = detector.head(&window, n)?;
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

/// Whether each image's picture lies inside the centred `[h, w]` window of the `s` x `s`
/// letterboxed input.
fn check_fits_window(
    letterboxes: &[Letterbox],
    sources: &[PathBuf],
    s: usize,
    [h, w]: [usize; 2],
) -> Result<()> {
    let (oy, ox) = (((s - h) / 2) as f32, ((s - w) / 2) as f32);
    for (lb, src) in letterboxes.iter().zip(sources) {
        let inside = lb.pad_x >= ox
            && lb.pad_x + lb.new_width as f32 <= ox + w as f32
            && lb.pad_y >= oy
            && lb.pad_y + lb.new_height as f32 <= oy + h as f32;
        if !inside {
            return Err(Error::State {
                path: src.clone(),
                message: format!(
                    "a {}x{} image does not fit the model's {w}x{h} input (its letterbox in {s}x{s} reaches outside the centred {w}x{h}); evaluate on frames of the aspect ratio the model was exported for",
                    lb.orig_width, lb.orig_height
                ),
            });
        }
    }
    Ok(())
}

impl Evaluation {
    /// Write `metrics.json`, the plots and (when kept) COCO's `instances.json` and
    /// `predictions.coco.json` into `out`; returns the plots written.
    pub fn write(&self, out: &Path) -> Result<Vec<PathBuf>> {
        write_json(&out.join("metrics.json"), &self.report, true)?;
        if let Some(coco) = &self.coco {
            write_json(&out.join("instances.json"), &coco.instances_json(), false)?;
            write_json(&out.join("predictions.coco.json"), coco.results(), false)?;
        }
        Ok(gazegate_infer::plots::write_plots(
            &self.report.metrics,
            out,
        )?)
    }
}

/// `value` as JSON into `path`, atomically.
fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T, pretty: bool) -> Result<()> {
    let text = if pretty {
        serde_json::to_string_pretty(value)
    } else {
        serde_json::to_string(value)
    };
    let text = text.map_err(|e| Error::State {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok(gazegate_report::write_atomic(path, text)?)
}
