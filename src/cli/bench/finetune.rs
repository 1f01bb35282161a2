//! `gazegate bench finetune`: how a checkpoint transfers to footage that looks unlike the
//! renderer in kind (`gazegate_synth::looks`), as a user would plan with it: zero-shot, then
//! fine-tuned on 10, 25, 50 and 100 labelled frames of the look, from the checkpoint recommended
//! for a new look (`yolov9t-gate-surfaces`, its runs named `recommended`: the soup of three
//! seeds' fine-tunes, `model soup`) and from random weights. Each model is scored per frame
//! (macro F1 at the best-F1 confidence, mAP50, on 100 held-out frames of the look) and per
//! recording (the gate through the service in process on recordings of the look, clean or not
//! by the gate benchmark's rule).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use gazegate_dataset::Split;
use gazegate_infer::{Detector, SessionConfig};
use gazegate_replay::StreamOptions;
use gazegate_replay::score::{self, CleanRule};
use gazegate_report::bench::{Measurement, Spread, params};
use gazegate_synth::looks::TestLook;
use gazegate_synth::recording::benchmark_tasks;
use gazegate_synth::{SceneMix, SynthConfig, synthesize};
use gazegate_train::Start;
use serde_json::json;

use super::gate::{cases, record_missing};
use crate::cli::gate_eval::{score_all, served_timelines};

/// The seed of each look's frames (reserved: no other set draws 4100).
const FRAMES_SEED: u64 = 4100;
/// The first seed of each look's recordings (reserved: 3000 to 3999).
const RECORDINGS_SEED: u64 = 3000;
/// Held-out frames per look.
const VAL_FRAMES: usize = 100;

/// Settings of `gazegate bench finetune`.
#[derive(Debug, Clone, Args)]
pub struct FinetuneBenchArgs {
    /// finetune: the test looks, in order (`lens` is the look kept out of every decision).
    #[arg(long, value_delimiter = ',', default_value = "workshop,lens")]
    pub finetune_looks: Vec<crate::cli::dataset::Look>,
    /// finetune: labelled frames to fine-tune on, one run per count and start.
    #[arg(long, value_delimiter = ',', default_value = "10,25,50,100")]
    pub finetune_frames: Vec<usize>,
    /// finetune: epochs of each fine-tune (20: the new-look recipe of docs/transfer.md).
    #[arg(long, default_value_t = 20)]
    pub finetune_epochs: usize,
    /// finetune: recordings of each look the gate is scored on.
    #[arg(long, default_value_t = 10)]
    pub finetune_recordings: usize,
    /// finetune: the training input size (320: the frames' width and the size they are served
    /// at; the new-look recipe).
    #[arg(long, default_value_t = 320)]
    pub finetune_imgsz: u32,
    /// finetune: the size each detector is exported, evaluated and served at (320: as the
    /// recommended checkpoint is served, a quarter above its training size; docs/gate.md).
    #[arg(long, default_value_t = 320)]
    pub finetune_serve_imgsz: u32,
    /// finetune: the nominal batch of each fine-tune (`train --nbs`): gradients are accumulated
    /// over `nbs / 8` batches of 8 before a step, so Ultralytics' 64 gives 50 frames one step an
    /// epoch; 8, the new-look recipe, a step per batch.
    #[arg(long, default_value_t = 8)]
    pub finetune_nbs: usize,
    /// finetune: the checkpoint to start from and score zero-shot (a path, or the name of one
    /// the binary carries): by default the start recommended for a new look.
    #[arg(long, default_value = crate::cli::pretrained::NEW_LOOK)]
    pub finetune_weights: PathBuf,
    /// finetune: seeds fine-tuned from the checkpoint per frame count, scored as their uniform
    /// soup (`model soup`; 3: the new-look recipe); 1 scores the one fine-tune. Runs from
    /// random weights are one seed: fine-tunes of different random starts do not average.
    #[arg(long, default_value_t = 3)]
    pub finetune_soup: u64,
}

/// Run the curve; one measurement per look, start, frame count and score.
pub fn run(args: &FinetuneBenchArgs) -> anyhow::Result<Vec<Measurement>> {
    anyhow::ensure!(
        args.finetune_frames.iter().all(|&n| (1..=400).contains(&n)),
        "--finetune-frames: each count must be 1 to 400"
    );
    anyhow::ensure!(
        args.finetune_epochs >= 1,
        "--finetune-epochs must be at least 1"
    );
    anyhow::ensure!(
        (1..=16).contains(&args.finetune_soup),
        "--finetune-soup {}: must be 1 to 16 seeds",
        args.finetune_soup
    );
    anyhow::ensure!(
        (1..=1024).contains(&args.finetune_nbs),
        "--finetune-nbs {}: must be 1 to 1024",
        args.finetune_nbs
    );
    for (flag, size) in [
        ("--finetune-imgsz", args.finetune_imgsz),
        ("--finetune-serve-imgsz", args.finetune_serve_imgsz),
    ] {
        crate::cli::imgsz::check(flag, size as usize)?;
        anyhow::ensure!(size <= 1280, "{flag} {size}: must be at most 1280");
    }
    let tmp = tempfile::tempdir()?;
    let checkpoint = args.finetune_weights.as_path();
    let pretrained = crate::cli::pretrained::resolve_flag("--finetune-weights", checkpoint)?;
    let most = args.finetune_frames.iter().copied().max().unwrap_or(0);
    let mut out = Vec::new();
    for &look in &args.finetune_looks {
        let look: TestLook = look.into();
        let dir = tmp.path().join(look.name());
        let pool = dir.join("pool");
        synthesize(&frames(look, most), &pool, &|_| {})?;
        let tasks: Vec<_> = benchmark_tasks(args.finetune_recordings, RECORDINGS_SEED, None)
            .into_iter()
            .map(|mut t| {
                (t.style, t.look) = (None, Some(look));
                t
            })
            .collect();
        let recordings = dir.join("recordings");
        record_missing(&tasks, &recordings)?;
        let cases = cases(&tasks, &recordings)?;
        // (start, labelled frames, seeds averaged, checkpoint); zero-shot trains no seed.
        let mut runs: Vec<(&str, usize, u64, PathBuf)> =
            vec![("recommended", 0, 0, pretrained.clone())];
        for &n in &args.finetune_frames {
            let data = subset(&pool, &dir.join(format!("data-{n}")), n)?;
            for (start, from, seeds) in [
                (
                    "recommended",
                    Start::Weights(pretrained.clone()),
                    args.finetune_soup,
                ),
                ("scratch", Start::Scratch(gazegate_models::Variant::T), 1),
            ] {
                let run_dir = dir.join(format!("run-{start}-{n}"));
                println!("finetune/{}: {n} frames from {start}", look.name());
                let best = fine_tune_soup(args, &data, &from, seeds, &run_dir)?;
                runs.push((start, n, seeds, best));
            }
        }
        for (start, n, seeds, weights) in runs {
            let scratch = dir.join(format!("score-{start}-{n}"));
            let scores = score(args, &weights, &pool, &cases, &scratch)?;
            for (what, unit, value) in scores {
                let p = params(json!({
                    "look": look.name(), "start": start, "train_frames": n,
                    "val_frames": VAL_FRAMES, "recordings": cases.len(),
                    "epochs": if n == 0 { 0 } else { args.finetune_epochs },
                    "imgsz": args.finetune_imgsz, "serve_imgsz": args.finetune_serve_imgsz,
                    "batch": 8, "nbs": args.finetune_nbs, "model": "yolov9-t",
                    "soup": seeds,
                    "weights": checkpoint.display().to_string(),
                }));
                let m = Measurement {
                    name: format!("finetune/{}/{start}/frames{n}/{what}", look.name()),
                    unit: unit.into(),
                    spread: Spread::of(&[value]),
                    params: p,
                };
                println!("{m}");
                out.push(m);
            }
        }
    }
    Ok(out)
}

/// `train` labelled frames then [`VAL_FRAMES`] held-out ones of `look`, 320x240, scenes as a
/// recording's phases show them (the gate's hard cases).
fn frames(look: TestLook, train: usize) -> SynthConfig {
    let images = train + VAL_FRAMES;
    SynthConfig {
        images,
        seed: FRAMES_SEED,
        width: 320,
        height: 240,
        val_fraction: VAL_FRAMES as f32 / images as f32,
        mix: SceneMix::Recording,
        look: Some(look),
        ..Default::default()
    }
}

/// A data set of the pool's first `n` training frames and all its held-out ones (hard links,
/// or copies where links fail), with its own `data.yaml`.
fn subset(pool: &Path, out: &Path, n: usize) -> anyhow::Result<PathBuf> {
    let mut stems: Vec<PathBuf> = std::fs::read_dir(pool.join("images/train"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    stems.sort();
    anyhow::ensure!(stems.len() >= n, "the pool has only {} frames", stems.len());
    for split in ["train", "val"] {
        std::fs::create_dir_all(out.join("images").join(split))?;
        std::fs::create_dir_all(out.join("labels").join(split))?;
    }
    let link = |from: &Path, to: &Path| {
        std::fs::hard_link(from, to)
            .or_else(|_| std::fs::copy(from, to).map(drop))
            .with_context(|| format!("linking {}", from.display()))
    };
    let vals: Vec<PathBuf> = std::fs::read_dir(pool.join("images/val"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    let picked = stems.iter().take(n).map(|p| ("train", p));
    for (split, image) in picked.chain(vals.iter().map(|p| ("val", p))) {
        let name = image.file_name().context("an image file")?;
        link(image, &out.join("images").join(split).join(name))?;
        let label = Path::new(name).with_extension("txt");
        link(
            &pool.join("labels").join(split).join(&label),
            &out.join("labels").join(split).join(&label),
        )?;
    }
    let yaml = out.join("data.yaml");
    let names = gazegate_synth::SYNTH_NAMES.map(String::from);
    gazegate_dataset::write_data_yaml(&yaml, out, "images/train", "images/val", &names)?;
    Ok(yaml)
}

/// Fine-tune from `start` on `data` with seeds 0 to `seeds - 1`; returns the best checkpoint of
/// the one seed or the soup of every seed's best.
fn fine_tune_soup(
    args: &FinetuneBenchArgs,
    data: &Path,
    start: &Start,
    seeds: u64,
    dir: &Path,
) -> anyhow::Result<PathBuf> {
    let bests = (0..seeds)
        .map(|seed| {
            fine_tune(
                args,
                data,
                start.clone(),
                seed,
                &dir.join(format!("seed-{seed}")),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if let [one] = bests.as_slice() {
        return Ok(one.clone());
    }
    let ingredients = bests
        .iter()
        .map(gazegate_models::read_checkpoint)
        .collect::<Result<Vec<_>, _>>()?;
    let soup = dir.join("soup.safetensors");
    let f32 = gazegate_models::export::Precision::F32;
    gazegate_models::write_soup(&ingredients, &soup, f32)?;
    Ok(soup)
}

/// Fine-tune from `start` on `data` with the fine-tuning recipe's defaults; returns the best
/// checkpoint.
fn fine_tune(
    args: &FinetuneBenchArgs,
    data: &Path,
    start: Start,
    seed: u64,
    dir: &Path,
) -> anyhow::Result<PathBuf> {
    let mut train = gazegate_train::TrainConfig::new(data);
    (train.epochs, train.imgsz, train.batch) = (args.finetune_epochs, args.finetune_imgsz, 8);
    train.seed = seed;
    train.schedule.nominal_batch = args.finetune_nbs;
    train.workers = rayon::current_num_threads();
    let device = gazegate_models::default_device();
    gazegate_train::bench::convergence(&train, &[(String::new(), start)], dir, &device)?;
    let best = dir.join("run-0/weights/best.safetensors");
    anyhow::ensure!(best.is_file(), "no best checkpoint in {}", dir.display());
    Ok(best)
}

/// Macro F1 and mAP50 on the pool's held-out frames, and the share of clean recordings.
fn score(
    args: &FinetuneBenchArgs,
    weights: &Path,
    pool: &Path,
    cases: &[crate::cli::gate_eval::Case],
    scratch: &Path,
) -> anyhow::Result<Vec<(&'static str, &'static str, f64)>> {
    std::fs::create_dir_all(scratch)?;
    let imgsz = args.finetune_serve_imgsz as usize;
    let onnx = crate::cli::served::onnx_model(weights, imgsz, scratch)?;
    let mut detector = Detector::open(&onnx, SessionConfig::default())?;
    let options = gazegate_train::eval::EvalOptions::validation(Split::Val, imgsz as u32);
    let eval = gazegate_train::eval::evaluate(
        &mut detector,
        &onnx,
        &pool.join("data.yaml"),
        &options,
        &mut |_, _| {},
    )?;
    let mean = &eval.report.metrics.mean;
    let timelines = served_timelines(&onnx, cases, &StreamOptions::default(), 2)?;
    let scores = score_all(cases, &timelines, CleanRule::default(), scratch, false)?;
    let a = score::aggregate(&scores);
    Ok(vec![
        ("f1", "macro F1", mean.f1),
        ("map50", "mAP50", mean.map50),
        ("gate_clean", "clean recordings", a.clean as f64),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_subset_takes_the_first_frames_and_every_held_out_one_and_loads_as_a_data_set() {
        let dir = tempfile::tempdir().unwrap();
        let mut config = frames(TestLook::Workshop, 6);
        config.images = 10;
        config.val_fraction = 0.4;
        (config.width, config.height) = (96, 72);
        synthesize(&config, &dir.path().join("pool"), &|_| {}).unwrap();
        let yaml = subset(&dir.path().join("pool"), &dir.path().join("sub"), 3).unwrap();
        let count = |split: &str| {
            std::fs::read_dir(dir.path().join("sub/images").join(split))
                .unwrap()
                .count()
        };
        assert_eq!((count("train"), count("val")), (3, 4));
        let data = gazegate_dataset::DataConfig::load(&yaml).unwrap();
        assert_eq!(data.names, gazegate_synth::SYNTH_NAMES);
        assert!(
            dir.path()
                .join("sub/labels/train/synth_000002.txt")
                .is_file()
        );
        let err = subset(&dir.path().join("pool"), &dir.path().join("big"), 7).unwrap_err();
        assert!(err.to_string().contains("only 6 frames"), "{err}");
    }
}
