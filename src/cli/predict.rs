//! `gazegate predict`: detect objects in images, recordings or videos with an ONNX model (ONNX
//! Runtime) or a checkpoint (the Burn model, for parity checks); one JSON line per image, and
//! on request annotated copies, YOLO label files and a COCO file (pre-labels for review).

mod outputs;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use gazegate_infer::{Detect, Detector, PostprocessConfig, SessionConfig};
use gazegate_train::BurnDetector;
use image::RgbImage;
use outputs::{Named, Outputs};

/// Arguments of `gazegate predict`.
#[derive(Debug, clap::Args)]
pub struct PredictArgs {
    /// Images, folders (searched recursively), glob patterns (`'frames/*.jpg'`), recording
    /// folders (Tobii Glasses 3, Pupil Labs, `dataset record`) or video files (H.264 MP4 / MOV;
    /// other codecs with `--features video`); a frame is named `<recording>__t<seconds>` as
    /// `dataset extract` names it.
    #[arg(required = true)]
    pub sources: Vec<String>,
    /// ONNX detection model (ours or Ultralytics' YOLOv8/9/11 export).
    #[arg(long, conflicts_with = "weights", required_unless_present = "weights")]
    pub model: Option<PathBuf>,
    /// A checkpoint run by the Burn model instead of ONNX Runtime (same output), or the name of
    /// one the binary carries (`gazegate model info` lists them).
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
    /// Write annotated copies of the images into this folder; without one, into a new numbered
    /// folder `--project/--name` (`runs/predict/exp`, `exp2`, ...; Ultralytics' `save`).
    #[arg(long, value_name = "DIR", num_args = 0..=1)]
    pub save: Option<Option<PathBuf>>,
    /// Parent folder of the numbered folders of a bare --save.
    #[arg(long, default_value = "runs/predict")]
    pub project: PathBuf,
    /// Name of the numbered folder of a bare --save (exp, exp2, … when taken).
    #[arg(long, default_value = "exp")]
    pub name: String,
    /// Write YOLO label files (`class cx cy w h`, normalised; Ultralytics' `save_txt`) into this
    /// folder, one `<image stem>.txt` per image, for review in CVAT or Label Studio. An existing
    /// label file is never overwritten.
    #[arg(long)]
    pub save_txt: Option<PathBuf>,
    /// With --save-txt: each line ends with the confidence (Ultralytics' `save_conf`).
    #[arg(long, requires = "save_txt")]
    pub save_conf: bool,
    /// Write the detections as a COCO instances file (images, annotations with `score`,
    /// categories), which CVAT and Label Studio import as pre-labels.
    #[arg(long)]
    pub save_json: Option<PathBuf>,
}

/// Run `gazegate predict`.
pub fn run(args: PredictArgs) -> anyhow::Result<ExitCode> {
    let (files, frame_sources) = expand_sources(&args.sources)?;
    if files.is_empty() && frame_sources.is_empty() {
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
        (None, Some(weights)) => {
            let weights = super::pretrained::resolve(weights)?;
            Box::new(BurnDetector::load(&weights, args.imgsz, &args.names)?)
        }
        (None, None) => bail!("give --model M.onnx or --weights W"),
    };
    let meta = engine.meta();
    let post = PostprocessConfig {
        max_det: args.max_det,
        ..PostprocessConfig::default()
    }
    .with_conf(args.conf)
    .with_iou(args.iou);
    if args.save_conf {
        eprintln!(
            "note: --save-conf appends each box's confidence as a sixth field; `dataset check` and `train` read five, so correct these pre-labels in a labelling tool (which drops it) or strip the field before training"
        );
    }
    let save = args
        .save
        .clone()
        .map(|dir| dir.unwrap_or_else(|| gazegate_train::next_run_dir(&args.project, &args.name)));
    let total = files.len()
        + frame_sources
            .iter()
            .map(FrameSource::frame_count)
            .sum::<usize>();
    let mut outputs = Outputs::new(&args, &meta.names, save, total as u64)?;
    let started = std::time::Instant::now();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let batch = args.batch.max(1);
    let total = files.len();
    let failed = predict_files(engine.as_mut(), files, batch, &post, &mut outputs, &mut out)?;
    for source in &frame_sources {
        predict_frames(
            engine.as_mut(),
            source,
            batch,
            &post,
            &mut outputs,
            &mut out,
        )?;
    }
    out.flush()?;
    let summary = outputs.finish(started.elapsed().as_secs_f64())?;
    eprintln!("{summary}");
    if failed > 0 {
        eprintln!("{failed} of {total} images could not be read");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// Image files, decoded and letterboxed a batch or two ahead on their own thread (overlapping
/// inference); returns how many could not be read.
fn predict_files(
    engine: &mut dyn Detect,
    files: Vec<PathBuf>,
    batch: usize,
    post: &PostprocessConfig,
    outputs: &mut Outputs,
    out: &mut impl Write,
) -> anyhow::Result<usize> {
    let mut failed = 0;
    let size = engine.meta().input_size;
    let mut decoded = gazegate_infer::prefetch::DecodeAhead::letterboxed(files, 2 * batch, size);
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
            return Ok(failed);
        }
        if images.is_empty() {
            continue;
        }
        let detections = engine.detect_prepared(&input, &letterboxes, post)?;
        for ((path, img), dets) in paths.iter().zip(&images).zip(&detections) {
            outputs.emit(out, &Named::file(path), img, dets)?;
        }
    }
}

/// A recording's (or a video's) frames in order, in batches, each named as `dataset extract`
/// names it.
fn predict_frames(
    engine: &mut dyn Detect,
    source: &FrameSource,
    batch: usize,
    post: &PostprocessConfig,
    outputs: &mut Outputs,
    out: &mut impl Write,
) -> anyhow::Result<()> {
    let (name, frames): (String, TimedFrames) = match source {
        FrameSource::Recording(r) => (
            gazegate_recording::extract::recording_name(r),
            Box::new(r.frames()?.map(|f| f.map(|f| (f.t_s, f.image)))),
        ),
        FrameSource::Video(path) => (video_name(path), video_frames(path)?),
    };
    let mut frames = frames.peekable();
    while frames.peek().is_some() {
        let chunk: Vec<(f64, RgbImage)> = frames.by_ref().take(batch).collect::<Result<_, _>>()?;
        let (times, images): (Vec<f64>, Vec<RgbImage>) = chunk.into_iter().unzip();
        let detections = engine.detect(&images, post)?;
        for ((t_s, img), dets) in times.iter().zip(&images).zip(&detections) {
            outputs.emit(out, &Named::frame(&name, *t_s), img, dets)?;
        }
    }
    Ok(())
}

/// A video file's name for its frames: its stem, made file-safe.
fn video_name(path: &Path) -> String {
    let stem = path
        .file_stem()
        .map_or_else(|| "video".into(), |s| s.to_string_lossy().into_owned());
    gazegate_recording::extract::file_safe(&stem)
}

fn video_frames(path: &Path) -> anyhow::Result<TimedFrames> {
    let reader = gazegate_recording::video::VideoReader::open(path)?;
    Ok(Box::new(reader.map(|f| f.map(|f| (f.t_s, f.image)))))
}

/// Timed frames in order.
type TimedFrames = Box<dyn Iterator<Item = gazegate_recording::Result<(f64, RgbImage)>>>;

/// A source of decoded frames rather than image files.
enum FrameSource {
    /// A recording folder (not a `dataset synth` folder, which is an image folder).
    Recording(gazegate_recording::Recording),
    /// A video file.
    Video(PathBuf),
}

impl FrameSource {
    /// Frames, when known without decoding (0 otherwise).
    fn frame_count(&self) -> usize {
        match self {
            Self::Recording(r) => r.frame_count().unwrap_or(0),
            Self::Video(_) => 0,
        }
    }
}

/// Video files by extension.
const VIDEO_EXTENSIONS: [&str; 5] = ["mp4", "mkv", "avi", "mov", "webm"];

/// Files, folders (recursive, image extensions only, sorted), glob patterns, and the recordings
/// and videos among them.
fn expand_sources(sources: &[String]) -> anyhow::Result<(Vec<PathBuf>, Vec<FrameSource>)> {
    use gazegate_recording::Layout;
    let mut files = Vec::new();
    let mut frames = Vec::new();
    for s in sources {
        let path = Path::new(s);
        let is_video = path.is_file()
            && path
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| VIDEO_EXTENSIONS.iter().any(|v| v.eq_ignore_ascii_case(e)));
        if is_video {
            frames.push(FrameSource::Video(path.to_path_buf()));
            continue;
        }
        if path.is_dir()
            && let Ok(r) = gazegate_recording::open(path)
            && r.layout != Layout::DatasetSynth
        {
            frames.push(FrameSource::Recording(r));
            continue;
        }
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
    Ok((files, frames))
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
