//! Learning-rate and momentum schedule: warmup over the first iterations, then a per-epoch
//! linear or cosine decay to `lr0 · lrf` (Ultralytics `engine/trainer.py::_setup_scheduler` and
//! the warmup block of `_do_train`; yolov9.md §6.3).
//!
//! ```text
//! linear: lf(e) = (1 − e/E)·(1 − lrf) + lrf
//! cosine: lf(e) = ((1 − cos(eπ/E))/2)·(lrf − 1) + 1
//! warmup (ni ≤ nw = max(round(warmup_epochs · batches), 100)), linear in ni over [0, nw]:
//!   bias lr  warmup_bias_lr → lr0·lf(e);  other lr  0 → lr0·lf(e)
//!   momentum warmup_momentum → momentum;  accumulate 1 → nbs/batch
//! ```

/// Shape of the per-epoch decay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decay {
    /// Straight line from 1 to `lrf` (Ultralytics default).
    Linear,
    /// Half cosine from 1 to `lrf` (`cos_lr=True`).
    Cosine,
}

/// Schedule settings (Ultralytics `default.yaml`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScheduleConfig {
    /// Initial learning rate (`lr0 = 0.01`).
    pub lr0: f64,
    /// Final learning rate as a fraction of `lr0` (`lrf = 0.01`).
    pub lrf: f64,
    /// Decay shape.
    pub decay: Decay,
    /// Training epochs.
    pub epochs: usize,
    /// Warmup length in epochs (`warmup_epochs = 3.0`); 0 disables warmup.
    pub warmup_epochs: f64,
    /// Fewest warmup iterations (100 in both repositories).
    pub min_warmup_iters: usize,
    /// Momentum at the start of warmup (`warmup_momentum = 0.8`).
    pub warmup_momentum: f64,
    /// Momentum after warmup (`momentum = 0.937`; for AdamW it is β1 and is not warmed up).
    pub momentum: f64,
    /// Bias learning rate at the start of warmup (`warmup_bias_lr = 0.1`).
    pub warmup_bias_lr: f64,
    /// Nominal batch size (`nbs = 64`).
    pub nominal_batch: usize,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            lr0: 0.01,
            lrf: 0.01,
            decay: Decay::Linear,
            epochs: 100,
            warmup_epochs: 3.0,
            min_warmup_iters: 100,
            warmup_momentum: 0.8,
            momentum: 0.937,
            warmup_bias_lr: 0.1,
            nominal_batch: 64,
        }
    }
}

/// What one iteration uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSettings {
    /// Learning rate of the bias group.
    pub bias_lr: f64,
    /// Learning rate of the weight groups (conv weights, BatchNorm weights).
    pub weight_lr: f64,
    /// SGD momentum.
    pub momentum: f64,
    /// Batches accumulated per optimizer step.
    pub accumulate: usize,
}

/// The schedule for a given batch size and epoch length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Settings.
    pub config: ScheduleConfig,
    /// Batches per epoch.
    pub batches_per_epoch: usize,
    /// Images per batch.
    pub batch_size: usize,
}

impl Schedule {
    /// The decay factor `lf(epoch)`.
    pub fn lf(&self, epoch: usize) -> f64 {
        let (e, n, lrf) = (
            epoch as f64,
            self.config.epochs.max(1) as f64,
            self.config.lrf,
        );
        match self.config.decay {
            Decay::Linear => (1.0 - e / n) * (1.0 - lrf) + lrf,
            Decay::Cosine => {
                ((1.0 - (e * std::f64::consts::PI / n).cos()) / 2.0) * (lrf - 1.0) + 1.0
            }
        }
    }

    /// Batches per optimizer step after warmup: `max(round(nbs / batch), 1)`.
    pub fn nominal_accumulate(&self) -> usize {
        ((self.config.nominal_batch as f64 / self.batch_size as f64).round() as usize).max(1)
    }

    /// Warmup iterations `nw`, or `None` without warmup.
    pub fn warmup_iters(&self) -> Option<usize> {
        (self.config.warmup_epochs > 0.0).then(|| {
            ((self.config.warmup_epochs * self.batches_per_epoch as f64).round() as usize)
                .max(self.config.min_warmup_iters)
        })
    }

    /// Settings for global iteration `ni` (batches since the start) in `epoch`.
    pub fn at(&self, epoch: usize, ni: usize) -> StepSettings {
        let target = self.config.lr0 * self.lf(epoch);
        let accumulate = self.nominal_accumulate();
        match self.warmup_iters() {
            Some(nw) if ni <= nw => {
                let f = ni as f64 / nw as f64;
                let lerp = |a: f64, b: f64| a + (b - a) * f;
                StepSettings {
                    bias_lr: lerp(self.config.warmup_bias_lr, target),
                    weight_lr: lerp(0.0, target),
                    momentum: lerp(self.config.warmup_momentum, self.config.momentum),
                    // np.interp(...).round(): round half to even, as numpy does
                    accumulate: (lerp(
                        1.0,
                        self.config.nominal_batch as f64 / self.batch_size as f64,
                    )
                    .round_ties_even() as usize)
                        .max(1),
                }
            }
            _ => StepSettings {
                bias_lr: target,
                weight_lr: target,
                momentum: self.config.momentum,
                accumulate,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schedule(decay: Decay) -> Schedule {
        Schedule {
            config: ScheduleConfig {
                epochs: 10,
                decay,
                ..Default::default()
            },
            batches_per_epoch: 20,
            batch_size: 16,
        }
    }

    #[test]
    fn decay_runs_from_one_to_lrf() {
        let lin = schedule(Decay::Linear);
        // (1 − 5/10)·0.99 + 0.01 = 0.505
        assert!(
            (lin.lf(0) - 1.0).abs() < 1e-12
                && (lin.lf(5) - 0.505).abs() < 1e-12
                && (lin.lf(10) - 0.01).abs() < 1e-12
        );
        let cos = schedule(Decay::Cosine);
        // ((1 − cos(π/2))/2)·(0.01 − 1) + 1 = 0.505 at the midpoint too; lf(2.5 of 10) differs.
        assert!((cos.lf(5) - 0.505).abs() < 1e-12 && (cos.lf(10) - 0.01).abs() < 1e-12);
        // e = 2: (1 − cos(0.2π))/2 = 0.0954915 → 1 − 0.99·0.0954915 = 0.905463
        assert!((cos.lf(2) - 0.905463).abs() < 1e-6);
    }

    #[test]
    fn warmup_lasts_max_of_three_epochs_and_100_iterations_and_interpolates_linearly() {
        let s = schedule(Decay::Linear);
        // 3 × 20 = 60 < 100 → nw = 100.
        assert_eq!(s.warmup_iters(), Some(100));
        let start = s.at(0, 0);
        assert_eq!(
            (
                start.bias_lr,
                start.weight_lr,
                start.momentum,
                start.accumulate
            ),
            (0.1, 0.0, 0.8, 1)
        );
        // Halfway (ni = 50, epoch 2: lf = 0.802): bias 0.1 + (0.00802 − 0.1)/2 = 0.05401,
        // weights 0.00401, momentum 0.8685, accumulate round(1 + (4 − 1)/2) = round(2.5) = 2.
        let mid = s.at(2, 50);
        assert!(
            (mid.bias_lr - 0.05401).abs() < 1e-9 && (mid.weight_lr - 0.00401).abs() < 1e-9,
            "{mid:?}"
        );
        assert!((mid.momentum - 0.8685).abs() < 1e-12);
        assert_eq!(mid.accumulate, 2);
        // After warmup: lr0·lf, momentum 0.937, accumulate 64/16 = 4.
        let after = s.at(6, 200);
        assert!((after.weight_lr - 0.01 * (0.4 * 0.99 + 0.01)).abs() < 1e-12);
        assert_eq!((after.momentum, after.accumulate), (0.937, 4));
    }
}
