//! Where a training run's time goes (`gazegate train --profile`): the trainer's own wall-clock
//! spans around each phase of a step, the loader wait and the validation. Reading the loss
//! total back after the loss is computed is the sync point that makes the spans honest.

use std::fmt::Write as _;

/// Batches at the start of a run whose time the steady rate leaves out: the first batches pay for
/// allocator growth and cold caches.
pub const WARMUP_BATCHES: usize = 2;

/// Seconds spent in each phase, summed over the run so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StepTimes {
    /// Waiting for the loader's next batch.
    pub loader_s: f64,
    /// The network's forward pass in training mode.
    pub forward_s: f64,
    /// Task-aligned assignment and the loss (and reading its total back).
    pub loss_s: f64,
    /// The backward pass and the gradient accumulation.
    pub backward_s: f64,
    /// The optimizer step (on accumulation boundaries).
    pub optimizer_s: f64,
    /// The EMA update (with the optimizer step).
    pub ema_s: f64,
    /// Validation at the end of each epoch.
    pub validation_s: f64,
    /// Batches trained.
    pub batches: usize,
    /// Images trained.
    pub images: usize,
    /// Training seconds (every phase but validation) of the first [`WARMUP_BATCHES`] batches.
    pub warmup_s: f64,
    /// Images of the first [`WARMUP_BATCHES`] batches.
    pub warmup_images: usize,
}

impl StepTimes {
    /// Each phase: its name and seconds.
    pub fn phases(&self) -> [(&'static str, f64); 7] {
        [
            ("loader wait", self.loader_s),
            ("forward", self.forward_s),
            ("assignment + loss", self.loss_s),
            ("backward", self.backward_s),
            ("optimizer", self.optimizer_s),
            ("EMA", self.ema_s),
            ("validation", self.validation_s),
        ]
    }

    /// Counts a trained batch of `images` (after its optimizer step and EMA update, if any).
    pub fn batch_done(&mut self, images: usize) {
        self.batches += 1;
        self.images += images;
        if self.batches == WARMUP_BATCHES {
            self.warmup_s = self.training_s();
            self.warmup_images = self.images;
        }
    }

    /// Seconds of every phase but validation.
    pub fn training_s(&self) -> f64 {
        self.phases().iter().map(|(_, s)| s).sum::<f64>() - self.validation_s
    }

    /// Training images per second after the first [`WARMUP_BATCHES`] batches; `None` before
    /// there are any.
    pub fn steady_images_per_s(&self) -> Option<f64> {
        let s = self.training_s() - self.warmup_s;
        (self.batches > WARMUP_BATCHES && s > 0.0)
            .then(|| (self.images - self.warmup_images) as f64 / s)
    }

    /// A text table: seconds, milliseconds per batch and share of the total for each phase, then
    /// the steady training rate.
    pub fn table(&self) -> String {
        let total: f64 = self.phases().iter().map(|(_, s)| s).sum();
        let per = |s: f64| 1e3 * s / self.batches.max(1) as f64;
        let mut out = format!(
            "{:<18} {:>9} {:>12} {:>6}\n",
            "phase", "total s", "ms / batch", "share"
        );
        for (name, s) in self.phases() {
            let share = 100.0 * s / total.max(1e-12);
            let _ = writeln!(out, "{name:<18} {s:>9.2} {:>12.1} {share:>5.1}%", per(s));
        }
        let _ = writeln!(
            out,
            "{:<18} {total:>9.2} {:>12.1} ({} batches, {} images)",
            "all",
            per(total),
            self.batches,
            self.images
        );
        if let Some(rate) = self.steady_images_per_s() {
            let _ = writeln!(
                out,
                "steady {rate:.2} images/s of training after the first {WARMUP_BATCHES} batches"
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_steady_rate_leaves_the_first_batches_out() {
        let mut t = StepTimes::default();
        for (forward, validation) in [(5.0, 0.0), (3.0, 0.0), (1.0, 9.0), (1.0, 0.0)] {
            t.forward_s += forward;
            t.validation_s += validation;
            if t.batches < WARMUP_BATCHES {
                assert_eq!(t.steady_images_per_s(), None);
            }
            t.batch_done(8);
        }
        // Batches 3 and 4: 16 images in 2 s of training; validation does not count.
        assert_eq!(t.steady_images_per_s(), Some(8.0));
        assert_eq!((t.warmup_s, t.warmup_images, t.images), (8.0, 16, 32));
    }

    #[test]
    fn the_table_gives_each_phase_its_share_and_time_per_batch() {
        let t = StepTimes {
            loader_s: 1.0,
            forward_s: 3.0,
            loss_s: 1.0,
            backward_s: 4.0,
            optimizer_s: 0.5,
            ema_s: 0.5,
            validation_s: 0.0,
            batches: 10,
            images: 80,
            warmup_s: 2.0,
            warmup_images: 16,
        };
        let table = t.table();
        assert!(
            table.contains("steady 8.00 images/s of training after the first 2 batches"),
            "{table}"
        );
        assert!(
            table.contains("forward                 3.00        300.0  30.0%"),
            "{table}"
        );
        assert!(
            table.contains("all                    10.00       1000.0 (10 batches, 80 images)"),
            "{table}"
        );
    }
}
