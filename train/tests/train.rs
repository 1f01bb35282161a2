//! End-to-end training on tiny synthetic scenes (imgsz 64, a dozen images): the loss falls, the
//! assigner finds positives, resume reproduces the uninterrupted run, bad input is refused.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use burn::prelude::Device;
use gazegate_dataset::AugmentConfig;
use gazegate_synth::{SynthConfig, synthesize};
use gazegate_train::optim::OptimizerChoice;
use gazegate_train::{
    BatchProgress, Error, Outcome, Progress, Silent, Start, TrainConfig, Trainer,
};

/// 16 synthetic 96×72 scenes, 12 train / 4 val.
fn tiny_data(root: &Path) -> PathBuf {
    let out = root.join("synth");
    let config = SynthConfig {
        images: 16,
        seed: 3,
        width: 96,
        height: 72,
        val_fraction: 0.25,
        jpeg_quality: 90,
        ..Default::default()
    };
    synthesize(&config, &out, &|_| {}).unwrap();
    out.join("data.yaml")
}

/// imgsz 64, batch 4 (3 batches per epoch), one worker.
fn tiny_config(data: PathBuf, epochs: usize) -> TrainConfig {
    let mut c = TrainConfig::new(data);
    c.imgsz = 64;
    c.batch = 4;
    c.epochs = epochs;
    c.workers = 1;
    c.close_mosaic = 1;
    c
}

/// Records every batch's total loss and positives; asks to stop after `stop_after` batches.
struct Recorder<'a> {
    totals: Vec<(usize, usize, f32)>,
    positives: usize,
    stop_after: Option<usize>,
    stop: &'a AtomicBool,
}

impl Progress for Recorder<'_> {
    fn batch(&mut self, p: &BatchProgress) {
        self.totals.push((p.epoch, p.batch, p.total));
        self.positives += p.positives;
        if self.stop_after.is_some_and(|n| self.totals.len() >= n) {
            self.stop.store(true, Ordering::SeqCst);
        }
    }
}

fn recorder(stop: &AtomicBool, stop_after: Option<usize>) -> Recorder<'_> {
    Recorder {
        totals: Vec::new(),
        positives: 0,
        stop_after,
        stop,
    }
}

#[test]
fn training_reduces_the_loss_and_the_assigner_finds_positives() {
    let dir = tempfile::tempdir().unwrap();
    let data = tiny_data(dir.path());
    // 8 epochs × 3 batches = 24 steps; AdamW at 2e-3 without warmup so the few steps count;
    // no mosaic and mild augmentation so the same scenes are seen again.
    let mut config = tiny_config(data, 8);
    config.optimizer = OptimizerChoice::AdamW;
    config.schedule.lr0 = 0.002;
    config.schedule.warmup_epochs = 0.0;
    config.schedule.nominal_batch = 4;
    config.close_mosaic = 8;
    config.augment = AugmentConfig {
        scale: 0.1,
        translate: 0.05,
        ..AugmentConfig::default()
    };
    let stop = AtomicBool::new(false);
    let mut rec = recorder(&stop, None);
    let mut trainer =
        Trainer::new(config, dir.path().join("run"), Device::flex(), &mut Silent).unwrap();
    let summary = trainer.run(&stop, &mut rec).unwrap();
    assert_eq!(summary.outcome, Outcome::Finished);
    assert_eq!(rec.totals.len(), 24);
    assert!(rec.positives > 0, "the assigner found no positive anchor");
    let mean = |s: &[(usize, usize, f32)]| s.iter().map(|t| t.2).sum::<f32>() / s.len() as f32;
    let (first, last) = (mean(&rec.totals[..3]), mean(&rec.totals[21..]));
    assert!(
        last < 0.8 * first,
        "loss did not fall: first epoch {first}, last epoch {last}"
    );
    // The run folder has what Ultralytics' has.
    let run = dir.path().join("run");
    for f in [
        "args.json",
        "results.csv",
        "results.json",
        "results.png",
        "weights/last.safetensors",
        "weights/last.state.safetensors",
        "weights/best.safetensors",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(run.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 9, "header + 8 epochs:\n{csv}");
    // The EMA checkpoint is an ordinary model checkpoint.
    let (model, report) =
        gazegate_models::YoloV9::load(run.join("weights/best.safetensors"), &Device::flex())
            .unwrap();
    assert!(report.is_exact() && model.nc() == 2);
}

#[test]
fn resuming_mid_accumulation_gives_the_same_next_losses_as_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let data = tiny_data(dir.path());
    // nbs 8 with batch 4: two batches per optimizer step, so stopping after the first batch
    // leaves an unfinished accumulation that the state must carry. SGD keeps momentum buffers.
    let mut config = tiny_config(data, 2);
    config.optimizer = OptimizerChoice::Sgd;
    config.schedule.warmup_epochs = 0.0;
    config.schedule.nominal_batch = 8;
    let stop = AtomicBool::new(false);
    let mut full = recorder(&stop, None);
    Trainer::new(
        config.clone(),
        dir.path().join("a"),
        Device::flex(),
        &mut Silent,
    )
    .unwrap()
    .run(&stop, &mut full)
    .unwrap();
    assert_eq!(full.totals.len(), 6);

    // Run b stops after 1 batch (mid-accumulation) and is resumed from its folder.
    let mut part = recorder(&stop, Some(1));
    let out = Trainer::new(
        config.clone(),
        dir.path().join("b"),
        Device::flex(),
        &mut Silent,
    )
    .unwrap()
    .run(&stop, &mut part)
    .unwrap();
    assert_eq!(out.outcome, Outcome::Interrupted);
    stop.store(false, Ordering::SeqCst);
    let mut rest = recorder(&stop, None);
    let summary = Trainer::resume(dir.path().join("b"), Device::flex(), &mut Silent)
        .unwrap()
        .run(&stop, &mut rest)
        .unwrap();
    assert_eq!(summary.outcome, Outcome::Finished);
    let resumed: Vec<_> = part.totals.iter().chain(&rest.totals).copied().collect();
    assert_eq!(resumed.len(), 6);
    // Exact: the same kernels on the same data in the same process give bit-identical losses.
    for (a, b) in full.totals.iter().zip(&resumed) {
        assert_eq!((a.0, a.1), (b.0, b.1));
        assert!(
            a.2 == b.2,
            "epoch {} batch {}: {} vs {}",
            a.0,
            a.1,
            a.2,
            b.2
        );
    }
    let rows = |d: &str| {
        std::fs::read_to_string(dir.path().join(d).join("results.csv"))
            .unwrap()
            .lines()
            .count()
    };
    assert_eq!(rows("b"), rows("a"));
}

#[test]
fn bad_input_is_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let data = tiny_data(dir.path());
    let mut odd = tiny_config(data.clone(), 1);
    odd.imgsz = 100;
    let e = Trainer::new(odd, dir.path().join("x"), Device::flex(), &mut Silent)
        .err()
        .unwrap();
    assert!(matches!(e, Error::Invalid { name: "imgsz", .. }), "{e}");
    assert!(
        e.to_string()
            .contains("100 is not a positive multiple of 32"),
        "{e}"
    );

    let mut nc = tiny_config(data.clone(), 1);
    nc.nc = Some(5);
    let e = Trainer::new(nc, dir.path().join("y"), Device::flex(), &mut Silent)
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("has 2 classes") && e.to_string().contains("--nc is 5"),
        "{e}"
    );
    assert!(
        !dir.path().join("y").exists(),
        "nothing written before the checks pass"
    );

    let e = Trainer::resume(dir.path().join("nowhere"), Device::flex(), &mut Silent)
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("not a gazegate train run folder"),
        "{e}"
    );

    // A run folder whose state comes from another model: train one epoch of yolov9-t, then
    // point its args.json at yolov9-s.
    let stop = AtomicBool::new(false);
    let run = dir.path().join("t");
    Trainer::new(
        tiny_config(data, 2),
        run.clone(),
        Device::flex(),
        &mut Silent,
    )
    .unwrap()
    .run(&stop, &mut recorder(&stop, Some(3)))
    .unwrap();
    let args = std::fs::read_to_string(run.join("args.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&args).unwrap();
    v["start"] = serde_json::to_value(Start::Scratch(gazegate_models::Variant::S)).unwrap();
    std::fs::write(run.join("args.json"), v.to_string()).unwrap();
    let e = Trainer::resume(run, Device::flex(), &mut Silent)
        .err()
        .unwrap();
    assert!(e.to_string().contains("another model"), "{e}");
}

#[test]
fn the_convergence_benchmark_scores_every_epoch_of_every_start() {
    let dir = tempfile::tempdir().unwrap();
    let data = tiny_data(dir.path());
    let config = tiny_config(data, 2);
    let starts = [
        (
            "scratch-t".to_string(),
            Start::Scratch(gazegate_models::Variant::T),
        ),
        (
            "scratch-t-again".to_string(),
            Start::Scratch(gazegate_models::Variant::T),
        ),
    ];
    let device = gazegate_models::default_device();
    let runs = gazegate_train::bench::convergence(&config, &starts, dir.path(), &device).unwrap();
    let names: Vec<&str> = runs.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["scratch-t", "scratch-t-again"]);
    for (name, map50) in &runs {
        assert_eq!(map50.len(), 2, "{name}: one mAP50 per epoch");
        assert!(
            map50.iter().all(|m| (0.0..=1.0).contains(m)),
            "{name}: {map50:?}"
        );
    }
    // Each start trains in a folder of its own.
    assert!(dir.path().join("run-0").is_dir() && dir.path().join("run-1").is_dir());
}
