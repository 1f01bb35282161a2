//! `gazegate dataset ...`: check, stats, synth, record, import-coco, preview, and (in `own`)
//! extract, split, merge.

mod own;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use gazegate_dataset::{
    AugmentConfig, CheckReport, DataConfig, ImageCheck, Loader, LoaderConfig, Mosaic, Split,
    check_dataset, import_coco, size_histogram_text, summary_table, write_preview,
};
use gazegate_synth::{SynthConfig, synthesize};

/// Dataset subcommands.
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// List every problem of a YOLO dataset (`file:line: reason`) and count images and boxes per
    /// class; exits 1 when there are errors. Never modifies the dataset.
    Check(CheckArgs),
    /// Images, boxes and boxes per class per split, and a box-size histogram.
    Stats(StatsArgs),
    /// Write synthetic egocentric pick-and-place scenes (YOLO layout plus gaze.csv).
    Synth(SynthArgs),
    /// Write a synthetic eye-tracker recording of one pick-and-place task (frames at 25 fps, gaze
    /// at 50 Hz, per-frame ground truth), timed like the controller's simulated stooping task.
    Record(RecordArgs),
    /// Convert a COCO instances JSON into the YOLO layout.
    ImportCoco(ImportCocoArgs),
    /// A PNG grid of loader output (augmented, boxes and class names drawn).
    Preview(PreviewArgs),
    /// Sample a recording's frames (Tobii, Pupil Labs, `dataset record`) into a YOLO layout to
    /// label, with each frame's gaze; file names carry the recording and the frame time.
    Extract(own::ExtractArgs),
    /// A train / val split that keeps every frame of one recording (or folder) on one side.
    Split(own::SplitArgs),
    /// Merge datasets into a new one, classes matched by name (`--map OLD=NEW` to rename).
    Merge(own::MergeArgs),
}

/// `gazegate dataset check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The dataset's `data.yaml`.
    pub data: PathBuf,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `gazegate dataset stats`.
#[derive(Debug, Args)]
pub struct StatsArgs {
    /// The dataset's `data.yaml`.
    pub data: PathBuf,
    /// Print the counts as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `gazegate dataset synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// New folder for the dataset (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 200)]
    pub images: usize,
    /// Seed: the same seed gives byte-identical output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frame size as `W,H`.
    #[arg(long, default_value = "640,480", value_parser = parse_size)]
    pub imgsz: (u32, u32),
    /// Fraction of the images that go to the val split (the last ones).
    #[arg(long, default_value_t = 0.2)]
    pub val_fraction: f32,
    /// Domain randomisation: the same scene draws restyled (lighting, white balance, noise,
    /// blur, JPEG quality, boards, tapes, skin tones, gloves, camera height, a turn of the head)
    /// far beyond the renderer's own range. `held-out` draws other colours under a stronger
    /// colour cast, a look the wide style never shows (for transfer benchmarks).
    #[arg(long, value_name = "STYLE", num_args = 0..=1, default_missing_value = "wide")]
    pub randomize: Option<RandomStyle>,
    /// With --randomize: the share of images restyled, in (0, 1], spread evenly; the others keep
    /// the renderer's look.
    #[arg(long, default_value_t = 1.0, requires = "randomize")]
    pub randomize_share: f32,
    /// Which scenes: `random` (whatever the generator draws) or `recording` (as the phases of a
    /// pick-and-place recording show them: the carton within reach eyed, reached for or just
    /// let go, held and looked at, held while looking away; the gate's hard cases).
    #[arg(long, value_enum, default_value = "random")]
    pub mix: Mix,
    /// A test look, different from the renderer in kind, for measuring how a checkpoint
    /// transfers (docs/transfer.md): `workshop` (textured floors, light through blinds, mitten
    /// gloves) or `lens` (a wide lens's barrel distortion and colour fringes, half the
    /// resolution, defocus, heavy JPEG; boxes and gaze move with the picture).
    #[arg(long, value_enum, conflicts_with = "randomize")]
    pub look: Option<Look>,
}

/// The test looks of `--look` (`gazegate_synth::looks::TestLook`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Look {
    /// Other materials, light and hands.
    Workshop,
    /// Other optics.
    Lens,
}

impl From<Look> for gazegate_synth::looks::TestLook {
    fn from(look: Look) -> Self {
        match look {
            Look::Workshop => Self::Workshop,
            Look::Lens => Self::Lens,
        }
    }
}

/// The scene mixes of `dataset synth --mix`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mix {
    /// Whatever the scene generator draws.
    Random,
    /// The scenes of a recording's phases.
    Recording,
}

/// The styles of `dataset synth --randomize`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RandomStyle {
    /// The pretraining style.
    Wide,
    /// Colours and casts the wide style never shows.
    HeldOut,
    /// The wide style with gloves of any colour.
    WideGloves,
    /// Gloves of any colour on grimy floors and walls under shadows cast across the picture.
    WideSurfaces,
}

impl From<RandomStyle> for gazegate_synth::randomize::Style {
    fn from(style: RandomStyle) -> Self {
        match style {
            RandomStyle::Wide => Self::Wide,
            RandomStyle::HeldOut => Self::HeldOut,
            RandomStyle::WideGloves => Self::WideGloves,
            RandomStyle::WideSurfaces => Self::WideSurfaces,
        }
    }
}

/// `gazegate dataset record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// New folder for the recording (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed: the same seed gives byte-identical output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frame size as `W,H`.
    #[arg(long, default_value = "320,240", value_parser = parse_size)]
    pub imgsz: (u32, u32),
    /// Scene camera rate.
    #[arg(long, default_value_t = 25.0)]
    pub fps: f64,
    /// Gaze sampling rate.
    #[arg(long, default_value_t = 50.0)]
    pub gaze_hz: f64,
    /// How long the wearer fixates the carton before the grasp and after putting it down, s
    /// (the default task).
    #[arg(long, default_value_t = 0.8, conflicts_with = "task")]
    pub eye_s: f64,
    /// A variation of the task with timings drawn from --seed, as the gate benchmark records
    /// them (`bench gate`), instead of the simulator's stooping task's timeline.
    #[arg(long, value_enum)]
    pub task: Option<RecordTask>,
    /// Domain randomisation of every scene (no head turn): `wide`, or `held-out`.
    #[arg(long, value_name = "STYLE", num_args = 0..=1, default_missing_value = "wide")]
    pub randomize: Option<RandomStyle>,
    /// A test look of every frame (see `dataset synth --look`); one lens for the whole recording.
    #[arg(long, value_enum, conflicts_with = "randomize")]
    pub look: Option<Look>,
}

/// The tasks of `dataset record --task` (`gazegate_synth::recording::TaskKind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RecordTask {
    /// Look around, eye a carton, hold it, eye it where it was put down, look around.
    PickAndPlace,
    /// The hands reach for the carton before the grasp and linger by it after the release.
    Reach,
    /// The gaze leaves the held carton before the release.
    GazeLeaves,
    /// The carton stays in view after the release, the hands beside it at first.
    PutDownInView,
    /// Two cartons handled one after the other, a second one always in view.
    TwoCartons,
}

impl From<RecordTask> for gazegate_synth::recording::TaskKind {
    fn from(task: RecordTask) -> Self {
        use gazegate_synth::recording::TaskKind as K;
        match task {
            RecordTask::PickAndPlace => K::PickAndPlace,
            RecordTask::Reach => K::Reach,
            RecordTask::GazeLeaves => K::GazeLeaves,
            RecordTask::PutDownInView => K::PutDownInView,
            RecordTask::TwoCartons => K::TwoCartons,
        }
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let parts: Vec<&str> = s.split([',', 'x']).collect();
    match parts.as_slice() {
        [w, h] => match (w.trim().parse(), h.trim().parse()) {
            (Ok(w), Ok(h)) => Ok((w, h)),
            _ => Err(format!("`{s}` is not W,H in pixels")),
        },
        [one] => one
            .trim()
            .parse()
            .map(|v| (v, v))
            .map_err(|_| format!("`{s}` is not W,H in pixels")),
        _ => Err(format!("`{s}` is not W,H in pixels")),
    }
}

/// `gazegate dataset import-coco`.
#[derive(Debug, Args)]
pub struct ImportCocoArgs {
    /// COCO instances JSON (`images`, `annotations`, `categories`).
    #[arg(long)]
    pub json: PathBuf,
    /// Folder the JSON's `file_name`s are relative to.
    #[arg(long)]
    pub images: PathBuf,
    /// New folder for the YOLO dataset (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Split the images go into.
    #[arg(long, default_value = "train")]
    pub split: Split,
}

/// `gazegate dataset preview`.
#[derive(Debug, Args)]
pub struct PreviewArgs {
    /// The dataset's `data.yaml`.
    pub data: PathBuf,
    /// PNG file to write.
    #[arg(long, default_value = "preview.png")]
    pub out: PathBuf,
    /// Which split to preview.
    #[arg(long, default_value = "train")]
    pub split: Split,
    /// Model input size (a multiple of 32).
    #[arg(long, default_value_t = 320)]
    pub imgsz: u32,
    /// Number of samples in the grid.
    #[arg(long, default_value_t = 16)]
    pub count: usize,
    /// Seed of the augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Show the non-mosaic path (as in the last epochs of training).
    #[arg(long)]
    pub no_mosaic: bool,
    /// Show validation samples (letterbox only, no augmentation).
    #[arg(long)]
    pub no_augment: bool,
}

/// Run a dataset subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DatasetCommand::Check(args) => check(args),
        DatasetCommand::Stats(args) => stats(args),
        DatasetCommand::Synth(args) => synth(args),
        DatasetCommand::Record(args) => record(args),
        DatasetCommand::ImportCoco(args) => import(args),
        DatasetCommand::Preview(args) => preview(args),
        DatasetCommand::Extract(args) => own::run_extract(args),
        DatasetCommand::Split(args) => own::run_split(args),
        DatasetCommand::Merge(args) => own::run_merge(args),
    }
}

fn check(args: CheckArgs) -> anyhow::Result<ExitCode> {
    let data = DataConfig::load(&args.data)?;
    let report = check_dataset(&data, ImageCheck::Decode)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", check_text(&report));
    }
    Ok(if report.errors() > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// The human form of a check report: every problem, the counts, the verdict.
pub fn check_text(report: &CheckReport) -> String {
    let mut out = String::new();
    for p in &report.problems {
        out.push_str(&format!("{p}\n"));
    }
    if !report.problems.is_empty() {
        out.push('\n');
    }
    out.push_str(&summary_table(report));
    let total = report.total();
    out.push_str(&format!(
        "\n{} errors, {} warnings; {} of {} images usable, {} background\n",
        report.errors(),
        report.warnings(),
        total.usable_images,
        total.images,
        total.background_images
    ));
    out
}

fn stats(args: StatsArgs) -> anyhow::Result<ExitCode> {
    let data = DataConfig::load(&args.data)?;
    let report = check_dataset(&data, ImageCheck::Skip)?;
    if args.json {
        #[derive(serde::Serialize)]
        struct Stats<'a> {
            names: &'a [String],
            splits: &'a [gazegate_dataset::SplitSummary],
            total: gazegate_dataset::SplitSummary,
            size_bin_edges: &'a [f32],
        }
        let stats = Stats {
            names: &report.names,
            splits: &report.splits,
            total: report.total(),
            size_bin_edges: &gazegate_dataset::SIZE_BIN_EDGES,
        };
        println!("{}", serde_json::to_string_pretty(&stats)?);
    } else {
        print!(
            "{}\n{}",
            summary_table(&report),
            size_histogram_text(&report)
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn synth(args: SynthArgs) -> anyhow::Result<ExitCode> {
    let config = SynthConfig {
        images: args.images,
        seed: args.seed,
        width: args.imgsz.0,
        height: args.imgsz.1,
        val_fraction: args.val_fraction,
        randomize: args.randomize.map(Into::into),
        randomize_share: args.randomize_share,
        mix: match args.mix {
            Mix::Random => gazegate_synth::SceneMix::Random,
            Mix::Recording => gazegate_synth::SceneMix::Recording,
        },
        look: args.look.map(Into::into),
        ..Default::default()
    };
    let bar = indicatif::ProgressBar::new(args.images as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} images {per_sec} {eta}")
            .expect("valid template"),
    );
    let started = std::time::Instant::now();
    let summary = synthesize(&config, &args.out, &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    println!(
        "wrote {} images ({} train, {} val, {} background) to {} in {:.1} s",
        summary.images,
        summary.train_images,
        summary.val_images,
        summary.background_images,
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    println!(
        "boxes: {} box-grasped, {} box-not-grasped; gaze on a box in {} images (gaze.csv)",
        summary.boxes_per_class[0], summary.boxes_per_class[1], summary.gaze_on_box
    );
    Ok(ExitCode::SUCCESS)
}

fn record(args: RecordArgs) -> anyhow::Result<ExitCode> {
    let style = args.randomize.map(Into::into);
    let mut config = match args.task {
        Some(task) => gazegate_synth::recording::Task {
            kind: task.into(),
            seed: args.seed,
            style,
            look: args.look.map(Into::into),
        }
        .recording(),
        None => stoop_recording(args.eye_s),
    };
    config.seed = args.seed;
    config.style = style;
    config.look = args.look.map(Into::into);
    (config.width, config.height) = args.imgsz;
    config.fps = args.fps;
    config.gaze_hz = args.gaze_hz;
    record_with(&config, &args.out)?;
    Ok(ExitCode::SUCCESS)
}

/// A pick-and-place recording on the simulator's stooping task's timeline (grasp, release and
/// end at the task's times), eyeing the carton `eye_s` before the grasp and after the release.
pub(crate) fn stoop_recording(eye_s: f64) -> gazegate_synth::recording::RecordingConfig {
    let events = gazegate_controller::StoopTask::default().events();
    gazegate_synth::recording::RecordingConfig::pick_and_place(
        events.grasp_s,
        events.release_s,
        events.end_s,
        eye_s,
    )
}

/// Record `config` into `out` with a progress bar, and say what was written.
pub(crate) fn record_with(
    config: &gazegate_synth::recording::RecordingConfig,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let total = (config.duration_s() * config.fps) as u64;
    let bar = indicatif::ProgressBar::new(total).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} {eta}")
            .expect("valid template"),
    );
    let summary =
        gazegate_synth::recording::record(config, out, &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let holds: Vec<String> = config
        .holds()
        .iter()
        .map(|(g, r)| format!("grasp at {g:.2} s, release at {r:.2} s"))
        .collect();
    println!(
        "wrote {} frames and {} gaze samples ({} lost) over {:.1} s to {}: {}",
        summary.frames,
        summary.gaze_samples,
        summary.gaze_lost,
        config.duration_s(),
        out.display(),
        holds.join("; ")
    );
    Ok(())
}

fn import(args: ImportCocoArgs) -> anyhow::Result<ExitCode> {
    let done = import_coco(&args.json, &args.images, &args.out, args.split)?;
    println!(
        "imported {} images, {} boxes in {} classes into {} ({} crowd and {} empty annotations skipped)",
        done.images,
        done.boxes,
        done.categories.len(),
        args.out.display(),
        done.skipped_crowd,
        done.skipped_empty
    );
    for c in &done.categories {
        println!(
            "  COCO category {} -> class {} ({})",
            c.coco_id, c.class, c.name
        );
    }
    println!(
        "wrote {} and {}",
        done.data_yaml.display(),
        args.out.join("category_map.json").display()
    );
    Ok(ExitCode::SUCCESS)
}

fn preview(args: PreviewArgs) -> anyhow::Result<ExitCode> {
    let data = DataConfig::load(&args.data)?;
    let config = LoaderConfig {
        imgsz: args.imgsz,
        batch_size: args.count.max(1),
        shuffle: true,
        seed: args.seed,
        augment: (!args.no_augment).then(AugmentConfig::default),
        ..Default::default()
    };
    let (loader, skipped) = Loader::from_split(&data, args.split, config)?;
    for p in &skipped {
        eprintln!("skipped: {p}");
    }
    let mosaic = if args.no_mosaic {
        Mosaic::Off
    } else {
        Mosaic::On
    };
    let n = write_preview(&loader, &data.names, args.count, 0, mosaic, &args.out)
        .with_context(|| format!("writing the preview {}", args.out.display()))?;
    println!(
        "wrote {} ({n} samples at {}x{})",
        args.out.display(),
        args.imgsz,
        args.imgsz
    );
    Ok(ExitCode::SUCCESS)
}
