//! `gazegate predict`: detect objects in images with an ONNX model (ONNX Runtime) or a checkpoint
//! (the Burn model, for parity checks); one JSON line per image, optionally annotated copies.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use gazegate_infer::{Detect, Detection, Detector, PostprocessConfig, SessionConfig};
use gazegate_train::BurnDetector;
use image::RgbImage;
use serde_json::json;

/// Arguments of `gazegate predict`.
#[derive(Debug, clap::Args)]
pub struct PredictArgs {
    /// Images, folders (searched recursively) or glob patterns (`'frames/*.jpg'`).
    #[arg(required = true)]
    pub sources: Vec<String>,
    /// ONNX detection model (ours or Ultralytics' YOLOv8/9/11 export).
    #[arg(long, conflicts_with = "weights", required_unless_present = "weights")]
    pub model: Option<PathBuf>,
    /// A checkpoint run by the Burn model instead of ONNX Runtime (same output).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Class names for --weights, comma-separated (default: the checkpoint's from training;
    /// ONNX models carry their own).
    #[arg(long, value_delimiter = ',')]
    pub names: Vec<String>,
    /// Confidence threshold.
    #[arg(long, default_value_t = 0.25)]
    pub conf: f32,
    /// NMS IoU threshold.
    #[arg(long, default_value_t = 0.7)]
    pub iou: f32,
    /// At most this many detections per image.
    #[arg(long, default_value_t = 300)]
    pub max_det: usize,
    /// Square input size (default: the ONNX model's; 640 for --weights).
    #[arg(long)]
    pub imgsz: Option<u32>,
    /// Images per inference run (a dynamic-batch model takes them at once).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// ONNX Runtime threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Write annotated copies of the images into this folder.
    #[arg(long)]
    pub save: Option<PathBuf>,
}

/// Run `gazegate predict`.
pub fn run(args: PredictArgs) -> anyhow::Result<ExitCode> {
    let files = expand_sources(&args.sources)?;
    if files.is_empty() {
        bail!("no images found in {}", args.sources.join(" "));
    }
    let mut engine: Box<dyn Detect> = match (&args.model, &args.weights) {
        (Some(model), _) => {
            ensure_onnxruntime()?;
            let config = SessionConfig {
                intra_threads: args.threads,
                ..Default::default()
            };
            let detector = Detector::open(model, config)?;
            if let Some(s) = args.imgsz
                && s != detector.imgsz()
            {
                bail!(
                    "--imgsz {s}: {} was exported for {:?}; re-export it for another size",
                    model.display(),
                    detector.info().imgsz
                );
            }
            Box::new(detector)
        }
        // A trained checkpoint knows its size and names; the flags override them.
        (None, Some(weights)) => Box::new(BurnDetector::load(weights, args.imgsz, &args.names)?),
        (None, None) => bail!("give --model M.onnx or --weights W"),
    };
    let meta = engine.meta();
    let post = PostprocessConfig {
        max_det: args.max_det,
        ..PostprocessConfig::default()
    }
    .with_conf(args.conf)
    .with_iou(args.iou);
    if let Some(dir) = &args.save {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut failed = 0usize;
    // Decoding and letterboxing run a batch or two ahead on their own thread, overlapping
    // inference.
    let batch = args.batch.max(1);
    let total = files.len();
    let mut decoded =
        gazegate_infer::prefetch::DecodeAhead::letterboxed(files, 2 * batch, meta.input_size);
    loop {
        let (mut images, mut paths, mut input, mut letterboxes) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut taken = 0;
        for d in decoded.by_ref().take(batch) {
            taken += 1;
            match (d.image, d.input) {
                (Ok(img), Some((values, letterbox))) => {
                    images.push(img);
                    paths.push(d.path);
                    input.extend_from_slice(&values);
                    letterboxes.push(letterbox);
                }
                (Err(e), _) => {
                    eprintln!("error: {e}");
                    failed += 1;
                }
                (Ok(_), None) => {
                    unreachable!("a letterboxed DecodeAhead prepares every image it decodes")
                }
            }
        }
        if taken == 0 {
            break;
        }
        if images.is_empty() {
            continue;
        }
        let detections = engine.detect_prepared(&input, &letterboxes, &post)?;
        for ((path, img), dets) in paths.iter().zip(&images).zip(&detections) {
            let line = json!({
                "file": path.display().to_string(),
                "width": img.width(),
                "height": img.height(),
                "detections": gazegate_server::detections_to_json(dets, &meta.names),
            });
            writeln!(out, "{line}")?;
            if let Some(dir) = &args.save {
                save_annotated(dir, path, img, dets, &meta.names)?;
            }
        }
    }
    out.flush()?;
    if failed > 0 {
        eprintln!("{failed} of {total} images could not be read");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// Files, folders (recursive, image extensions only, sorted) and glob patterns.
fn expand_sources(sources: &[String]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for s in sources {
        let path = Path::new(s);
        if path.is_dir() {
            let mut found: Vec<PathBuf> = walkdir::WalkDir::new(path)
                .follow_links(true)
                .into_iter()
                .filter_map(Result::ok)
                .filter(|e| e.file_type().is_file() && gazegate_dataset::is_image_path(e.path()))
                .map(|e| e.into_path())
                .collect();
            found.sort();
            files.extend(found);
        } else if path.exists() {
            files.push(path.to_path_buf());
        } else if s.contains(['*', '?', '[']) {
            let mut found: Vec<PathBuf> = glob::glob(s)
                .with_context(|| format!("bad glob pattern {s:?}"))?
                .filter_map(Result::ok)
                .filter(|p| p.is_file())
                .collect();
            if found.is_empty() {
                bail!("{s}: the pattern matches no file");
            }
            found.sort();
            files.extend(found);
        } else {
            bail!("{s}: no such file or folder");
        }
    }
    Ok(files)
}

fn save_annotated(
    dir: &Path,
    path: &Path,
    img: &RgbImage,
    dets: &[Detection],
    names: &[String],
) -> anyhow::Result<()> {
    let mut canvas = img.clone();
    for d in dets {
        gazegate_dataset::draw_box(
            &mut canvas,
            d.bbox,
            d.class,
            &format!("{} {:.2}", names[d.class], d.score),
        );
    }
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "image".into());
    let dest = dir.join(format!("{name}.jpg"));
    if std::path::absolute(&dest)? == std::path::absolute(path)? {
        bail!(
            "--save {}: would overwrite the input {}",
            dir.display(),
            path.display()
        );
    }
    let mut bytes = Vec::new();
    canvas.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Jpeg,
    )?;
    gazegate_report::write_atomic(&dest, bytes)?;
    Ok(())
}

/// Make sure the ONNX Runtime library is there: `ORT_DYLIB_PATH` or the project cache, and when
/// neither, install the pinned PyPI wheel into the cache (as `scripts/onnxruntime` does), so
/// `predict`, `bench infer` and the demo work on a fresh machine.
pub fn ensure_onnxruntime() -> anyhow::Result<PathBuf> {
    use gazegate_infer::runtime;
    match runtime::locate() {
        Ok(source) => Ok(source.path().to_path_buf()),
        Err(e) if std::env::var_os(runtime::DYLIB_ENV).is_some_and(|v| !v.is_empty()) => {
            Err(e.into())
        }
        Err(_) => {
            eprintln!(
                "installing onnxruntime {} from PyPI into {} ...",
                runtime::ORT_VERSION,
                runtime::cache_dir().display()
            );
            Ok(runtime::install()?)
        }
    }
}
