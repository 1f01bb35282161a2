//! What a finished run leaves in its folder besides the weights, as Ultralytics' trainer does at
//! its end: `best` validated once more ([`crate::eval`]: `metrics.json`, the PR / F1 / P / R
//! curves and both confusion matrices) and labelled batches to look at (`train_batch0-2.png`:
//! what the loader fed the network, augmentation included; `val_batch0_labels.png` and
//! `val_batch0_pred.png`: the first validation images with their labels and with `best`'s
//! detections at confidence 0.25).

use std::path::{Path, PathBuf};

use gazegate_dataset::{
    DataConfig, Loader, LoaderConfig, Mosaic, Split, draw_box, write_grid, write_preview,
};
use gazegate_infer::{Detect, PostprocessConfig};

use crate::detector::BurnDetector;
use crate::error::Result;
use crate::eval::{EvalOptions, Evaluation, evaluate};
use crate::trainer::TrainConfig;

/// Images per labelled batch picture.
const BATCH_IMAGES: usize = 16;

/// What [`finish_run`] wrote and found.
#[derive(Debug)]
pub struct FinalReport {
    /// `best` on the val split.
    pub evaluation: Evaluation,
    /// Every file written, in the order written.
    pub files: Vec<PathBuf>,
}

/// Validate `dir/weights/best.safetensors` on the run's val split and write the plots and the
/// labelled batches into `dir`.
pub fn finish_run(dir: &Path, config: &TrainConfig) -> Result<FinalReport> {
    let best = dir.join("weights/best.safetensors");
    let mut detector = BurnDetector::load(&best, Some(config.imgsz), &[])?;
    let options = EvalOptions::validation(Split::Val, config.imgsz);
    let evaluation = evaluate(&mut detector, &best, &config.data, &options, &mut |_, _| {})?;
    let mut files = evaluation.write(dir)?;
    files.insert(0, dir.join("metrics.json"));
    let data = DataConfig::load(&config.data)?;
    let loader = |split: Split, augment| {
        let loader_config = LoaderConfig {
            imgsz: config.imgsz,
            batch_size: BATCH_IMAGES,
            shuffle: augment,
            seed: config.seed,
            augment: augment.then(|| config.augment.clone()),
            ..LoaderConfig::default()
        };
        Loader::from_split(&data, split, loader_config).map(|(l, _)| l)
    };
    let train = loader(Split::Train, true)?;
    for epoch in 0..3u64 {
        let out = dir.join(format!("train_batch{epoch}.png"));
        write_preview(&train, &data.names, BATCH_IMAGES, epoch, Mosaic::On, &out)?;
        files.push(out);
    }
    let val = loader(Split::Val, false)?;
    let labels = dir.join("val_batch0_labels.png");
    write_preview(&val, &data.names, BATCH_IMAGES, 0, Mosaic::Off, &labels)?;
    files.push(labels);
    let predicted = dir.join("val_batch0_pred.png");
    write_predictions(&mut detector, &val, &data.names, &predicted)?;
    files.push(predicted);
    Ok(FinalReport { evaluation, files })
}

/// The first validation images (letterboxed, as validation sees them) with the detector's boxes
/// of confidence 0.25 or more, labelled with class and confidence.
fn write_predictions(
    detector: &mut dyn Detect,
    val: &Loader,
    names: &[String],
    out: &Path,
) -> Result<()> {
    let count = BATCH_IMAGES.min(val.len());
    let mut pictures = Vec::with_capacity(count);
    let post = PostprocessConfig::default();
    for p in 0..count {
        let sample = val.sample(0, p, Mosaic::Off)?;
        let dets = detector.detect(std::slice::from_ref(&sample.image), &post)?;
        let mut img = sample.image;
        for d in dets.iter().flatten() {
            let name = names.get(d.class).map_or("?", String::as_str);
            draw_box(&mut img, d.bbox, d.class, &format!("{name} {:.2}", d.score));
        }
        pictures.push(img);
    }
    if !pictures.is_empty() {
        write_grid(&pictures, out)?;
    }
    Ok(())
}
