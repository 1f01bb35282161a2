//! `gazegate demo`: the main job on built-in synthetic data (SPEC section 8). It runs every stage
//! that exists so far and says what it is doing while it runs:
//! synthetic scenes -> check -> stats -> loader preview. Training, evaluation, export, the gate
//! service and the controller simulation join this chain as they land.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use gazegate_dataset::{
    AugmentConfig, DataConfig, ImageCheck, Loader, LoaderConfig, Mosaic, Split, SynthConfig, check_dataset,
    size_histogram_text, summary_table, synthesize, write_preview,
};
use indicatif::{ProgressBar, ProgressStyle};

/// Marks a folder as the demo's own, so a rerun may replace it (and nothing else).
const MARKER: &str = ".gazegate-demo";

/// Arguments of `gazegate demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Folder for everything the demo writes (replaced on a rerun; a foreign non-empty folder is refused).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// A smaller, faster run.
    #[arg(long)]
    pub quick: bool,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Run the demo.
pub fn run(args: DemoArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    prepare_out(&args.out)?;
    let images = if args.quick { 150 } else { 600 };
    let data_dir = args.out.join("data");

    stage(1, "synthesizing egocentric pick-and-place scenes");
    let bar = ProgressBar::new(images as u64).with_style(
        ProgressStyle::with_template("      {bar:40} {pos}/{len} images {per_sec}").expect("valid template"),
    );
    let synth = synthesize(
        &SynthConfig { images, seed: args.seed, width: 640, height: 480, ..Default::default() },
        &data_dir,
        &|done| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    println!(
        "      {} images ({} train, {} val), {} grasped and {} not-grasped boxes, gaze on a box in {} frames",
        synth.images, synth.train_images, synth.val_images, synth.boxes_per_class[0], synth.boxes_per_class[1], synth.gaze_on_box
    );

    stage(2, "checking the dataset (every image decoded, every label line parsed)");
    let data = DataConfig::load(data_dir.join("data.yaml"))?;
    let report = check_dataset(&data, ImageCheck::Decode)?;
    let check_text = crate::cli::dataset::check_text(&report);
    gazegate_report::write_atomic(args.out.join("check.txt"), &check_text)?;
    print_indented(&summary_table(&report));
    println!("      {} errors, {} warnings", report.errors(), report.warnings());
    if report.errors() > 0 {
        bail!("the synthetic dataset has errors: see {}", args.out.join("check.txt").display());
    }

    stage(3, "dataset statistics");
    print_indented(&size_histogram_text(&report));

    stage(4, "loader preview (mosaic + affine + HSV + flip, as training sees it)");
    let config = LoaderConfig { imgsz: 320, batch_size: 16, seed: args.seed, augment: Some(AugmentConfig::default()), ..Default::default() };
    let (loader, _) = Loader::from_split(&data, Split::Train, config)?;
    let preview = args.out.join("preview.png");
    write_preview(&loader, &data.names, 16, 0, Mosaic::On, &preview).context("writing the preview")?;
    println!("      wrote {}", preview.display());

    println!("\ndone in {:.1} s; everything is in {}", started.elapsed().as_secs_f64(), args.out.display());
    Ok(ExitCode::SUCCESS)
}

fn stage(n: usize, what: &str) {
    println!("[{n}] {what}");
}

fn print_indented(text: &str) {
    for line in text.lines() {
        println!("      {line}");
    }
}

/// Make `out` an empty folder the demo owns.
fn prepare_out(out: &Path) -> anyhow::Result<()> {
    if out.exists() {
        let foreign = std::fs::read_dir(out)?.next().is_some() && !out.join(MARKER).exists();
        if foreign {
            bail!("{} exists and was not written by the demo; choose another --out", out.display());
        }
        std::fs::remove_dir_all(out).with_context(|| format!("clearing the previous demo output {}", out.display()))?;
    }
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join(MARKER), "written by `gazegate demo`; the next run replaces this folder\n")?;
    Ok(())
}
