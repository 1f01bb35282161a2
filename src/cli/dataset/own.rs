//! `gazegate dataset extract | split | merge`: from a lab's own recordings to a dataset to train
//! on (the worked example is in docs/dataset.md).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, ValueEnum};
use gazegate_dataset::{MergeConfig, SplitBy, SplitConfig, merge_datasets, split_dataset};
use gazegate_recording::extract::{ExtractOptions, extract};

/// `gazegate dataset extract`.
#[derive(Debug, Args)]
pub struct ExtractArgs {
    /// The recording folder (Tobii Glasses 3, Pupil Labs export, `dataset record`, `dataset synth`).
    pub recording: PathBuf,
    /// New folder for the frames (`images/`, an empty `labels/`, `gaze.csv`, `data.yaml`).
    #[arg(long)]
    pub out: PathBuf,
    /// At most one frame per this many seconds (0: every frame).
    #[arg(long, default_value_t = 0.5, conflicts_with = "fps")]
    pub every_s: f64,
    /// At most this many frames per second (instead of --every-s).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Keep only frames whose gaze is valid: a sample within the pairing tolerance, inside the
    /// frame (the frames the gate would judge).
    #[arg(long, alias = "around-gaze")]
    pub valid_gaze: bool,
    /// Skip near-duplicates: a frame whose mean grey-level difference from the last kept one
    /// (32 x 24 thumbnails, in [0, 1]) is below this. 0.01 drops a still camera's repeats.
    #[arg(long)]
    pub dedup: Option<f64>,
    /// Frame / gaze pairing tolerance in milliseconds (the service's default).
    #[arg(long, default_value_t = 20.0)]
    pub sync_tolerance_ms: f64,
    /// Frame rate of a recording without frame times (`dataset synth`).
    #[arg(long, default_value_t = 25.0)]
    pub untimed_fps: f64,
    /// Class names for the new data.yaml.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "box-grasped,box-not-grasped"
    )]
    pub names: Vec<String>,
}

/// What stays together in `dataset split`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SplitByArg {
    /// All frames of one recording (named by `dataset extract`).
    Recording,
    /// All images of one folder (one subject or session per folder).
    Folder,
    /// Each image alone (frames of one session then leak across the split).
    Image,
}

/// `gazegate dataset split`.
#[derive(Debug, Args)]
pub struct SplitArgs {
    /// The dataset's data.yaml or its folder.
    pub data: PathBuf,
    /// Share of the images for validation.
    #[arg(long, default_value_t = 0.2)]
    pub val: f64,
    /// What stays together on one side.
    #[arg(long, value_enum, default_value = "recording")]
    pub by: SplitByArg,
    /// Seed of the shuffle.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `gazegate dataset merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The datasets (data.yaml files or their folders), two or more.
    #[arg(required = true, num_args = 2..)]
    pub data: Vec<PathBuf>,
    /// New folder for the merged dataset.
    #[arg(long)]
    pub out: PathBuf,
    /// Rename a class before matching: `OLD=NEW` (repeatable).
    #[arg(long = "map", value_parser = parse_mapping)]
    pub map: Vec<(String, String)>,
    /// Append class names the first dataset lacks instead of refusing them.
    #[arg(long)]
    pub add_classes: bool,
}

fn parse_mapping(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((old, new)) if !old.trim().is_empty() && !new.trim().is_empty() => {
            Ok((old.trim().to_string(), new.trim().to_string()))
        }
        _ => Err(format!("`{s}`: give OLD=NEW")),
    }
}

/// Run `dataset extract`.
pub fn run_extract(args: ExtractArgs) -> anyhow::Result<ExitCode> {
    let open = gazegate_recording::OpenOptions {
        untimed_fps: args.untimed_fps,
    };
    let recording = gazegate_recording::open_with(&args.recording, &open)?;
    gazegate_recording::check_outside(&args.recording, &args.out, "--out")?;
    let every_s = match args.fps {
        Some(fps) if fps.is_finite() && fps > 0.0 => 1.0 / fps,
        Some(fps) => anyhow::bail!("--fps {fps}: give a positive rate"),
        None => args.every_s,
    };
    let options = ExtractOptions {
        every_s,
        valid_gaze_only: args.valid_gaze,
        min_difference: args.dedup,
        tolerance_s: args.sync_tolerance_ms / 1e3,
        ..ExtractOptions::default()
    };
    let bar = indicatif::ProgressBar::new(recording.frame_count().unwrap_or(0) as u64);
    let summary = extract(&recording, &args.out, &options, &|n| {
        bar.set_position(n as u64)
    })?;
    bar.finish_and_clear();
    let yaml = args.out.join("data.yaml");
    gazegate_dataset::write_data_yaml(&yaml, &args.out, "images", "images", &args.names)?;
    println!(
        "extracted {} of {} frames of a {} recording into {} ({} near-duplicates and {} without a valid gaze skipped)",
        summary.extracted,
        summary.frames_read,
        recording.layout.name(),
        args.out.display(),
        summary.duplicates,
        summary.without_gaze,
    );
    println!("{}", next_steps(&args.out));
    Ok(ExitCode::SUCCESS)
}

/// What to do with a new extract: pre-label, correct, then merge it with the other sessions'
/// extracts before splitting (one session alone is one group, which `split --by recording`
/// refuses: every frame of it would sit on one side).
fn next_steps(out: &std::path::Path) -> String {
    let out = out.display();
    format!(
        "next: pre-label with `gazegate predict {out}/images --weights yolov9t-synth-dr --save-txt {out}/labels`, correct the labels, then merge this extract with your other sessions' (`gazegate dataset merge {out} OTHER... --out lab`) and split them by recording (`gazegate dataset split lab`)"
    )
}

/// Run `dataset split`.
pub fn run_split(args: SplitArgs) -> anyhow::Result<ExitCode> {
    let config = SplitConfig {
        val: args.val,
        by: match args.by {
            SplitByArg::Recording => SplitBy::Recording,
            SplitByArg::Folder => SplitBy::Folder,
            SplitByArg::Image => SplitBy::Image,
        },
        seed: args.seed,
    };
    let outcome = split_dataset(&args.data, &config)?;
    let ((ti, tg), (vi, vg)) = (outcome.train, outcome.val);
    println!(
        "train: {ti} images ({tg} groups), val: {vi} images ({vg} groups); wrote {} (train with `gazegate train {}`)",
        outcome.yaml.display(),
        outcome.yaml.display()
    );
    let share = vi as f64 / (ti + vi).max(1) as f64;
    if (share - args.val).abs() > 0.05 && args.by != SplitByArg::Image {
        let what = match args.by {
            SplitByArg::Recording => "recordings",
            _ => "folders",
        };
        println!(
            "note: val holds {:.0} % of the images, not the {:.0} % asked: {what} stay whole, so with {} of them the share moves in steps of one ({vg} of {} went to val); more sessions give a closer split",
            100.0 * share,
            100.0 * args.val,
            tg + vg,
            tg + vg
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Run `dataset merge`.
pub fn run_merge(args: MergeArgs) -> anyhow::Result<ExitCode> {
    let config = MergeConfig {
        map: args.map.into_iter().collect(),
        add_classes: args.add_classes,
    };
    let outcome = merge_datasets(&args.data, &args.out, &config)?;
    let [train, val, test] = outcome.images;
    println!(
        "merged {} datasets into {}: {train} train, {val} val, {test} test images ({} renamed for clashing names), classes {}",
        args.data.len(),
        outcome.yaml.display(),
        outcome.renamed,
        outcome.names.join(", ")
    );
    if outcome.gaze_rows > 0 {
        println!(
            "gaze.csv: {} rows of the inputs' gaze files, images renamed as merged",
            outcome.gaze_rows
        );
    }
    Ok(ExitCode::SUCCESS)
}
