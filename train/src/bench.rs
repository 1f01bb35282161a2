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
