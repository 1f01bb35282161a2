//! Training throughput measurement for `gazegate bench train`: full training steps (forward,
//! loss with assignment, backward, optimizer step, EMA update) on loader batches, excluding
//! validation and checkpointing.

use std::path::Path;
use std::time::Instant;

use burn::prelude::*;
use gazegate_dataset::Mosaic;

use crate::error::Result;
use crate::trainer::{Silent, TrainConfig, Trainer};

/// Images per second of `steps` training steps after `warmup` untimed ones, once per repeat.
/// The run folder is created under `scratch`.
pub fn train_throughput(
    config: TrainConfig,
    scratch: &Path,
    device: Device,
    warmup: usize,
    steps: usize,
    repeats: usize,
) -> Result<Vec<f64>> {
    let mut trainer = Trainer::new(config, scratch.join("bench-run"), device, &mut Silent)?;
    let loader = trainer.train_loader().clone();
    let nb = loader.batches_per_epoch();
    // Batches prepared up front: the figure is the training step, not the loader.
    let needed = (warmup + steps).min(nb);
    let batches: Vec<_> = loader
        .epoch(0, Mosaic::On)
        .take(needed)
        .collect::<std::result::Result<_, _>>()?;
    let mut rates = Vec::with_capacity(repeats);
    let mut b = 0usize;
    for r in 0..repeats {
        for batch in batches.iter().take(warmup) {
            if r == 0 {
                trainer.train_batch(batch, 0, b)?;
                b += 1;
            }
        }
        let t = Instant::now();
        let mut images = 0;
        for i in 0..steps {
            let batch = &batches[(warmup + i) % batches.len()];
            trainer.train_batch(batch, 0, b)?;
            b += 1;
            images += batch.shape[0];
        }
        rates.push(images as f64 / t.elapsed().as_secs_f64());
    }
    Ok(rates)
}

/// The held-out mAP50 of each epoch of a training run (its validation on the EMA weights).
struct EpochMap50(Vec<f64>);

impl crate::trainer::Progress for EpochMap50 {
    fn epoch_end(&mut self, row: &crate::EpochRow) {
        self.0.push(row.metrics.map50);
    }
}

/// How fast fine-tuning converges: `config` (its data, epochs and recipe) trained once from
/// each of `starts`, each run in its own folder under `scratch`; returns per start its name and
/// the validation mAP50 after every epoch.
pub fn convergence(
    config: &TrainConfig,
    starts: &[(String, crate::trainer::Start)],
    scratch: &Path,
    device: &Device,
) -> Result<Vec<(String, Vec<f64>)>> {
    let mut out = Vec::new();
    for (name, start) in starts {
        let mut run = config.clone();
        run.start = start.clone();
        let mut rows = EpochMap50(Vec::new());
        let dir = scratch.join(format!("run-{}", out.len()));
        let mut trainer = Trainer::new(run, dir, device.clone(), &mut rows)?;
        trainer.run(&std::sync::atomic::AtomicBool::new(false), &mut rows)?;
        out.push((name.clone(), rows.0));
    }
    Ok(out)
}
