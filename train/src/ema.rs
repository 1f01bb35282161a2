//! Model EMA (Ultralytics `utils/torch_utils.py::ModelEMA`, yolov9.md §6.4): an exponential
//! moving average of every floating state entry — weights *and* BatchNorm running statistics —
//! updated once per optimizer step, with a decay that ramps up from 0:
//!
//! ```text
//! d(u) = decay · (1 − exp(−u / tau)),   ema = d·ema + (1 − d)·model     (decay 0.9999, tau 2000)
//! ```
//! Kept as host `f32` arrays by tensor name (a copy of a few million floats per step is small
//! next to a training step), materialised into a network for validation and saving.

use burn::prelude::*;
use burn::store::{ModuleSnapshot, bridge};
use gazegate_models::{YoloV9, YoloV9Config};
use rayon::prelude::*;

/// EMA settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EmaConfig {
    /// Asymptotic decay (0.9999).
    pub decay: f64,
    /// Ramp time constant in updates (2000).
    pub tau: f64,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self {
            decay: 0.9999,
            tau: 2000.0,
        }
    }
}

/// The averaged state.
#[derive(Debug, Clone)]
pub struct Ema {
    /// Settings.
    pub config: EmaConfig,
    /// Updates so far.
    pub updates: u64,
    /// `(name, shape, values)` in the module's collection order.
    pub tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
}

/// Every floating tensor of a module (parameters and running statistics), by Burn path.
pub fn snapshot<M: ModuleSnapshot>(module: &M) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    module
        .collect(None, None, false)
        .iter()
        .map(|t| {
            let data = bridge::to_data(t)
                .expect("module tensors are readable")
                .convert::<f32>();
            (
                t.name.clone(),
                data.shape().to_vec(),
                data.try_into_vec::<f32>().expect("f32"),
            )
        })
        .collect()
}

/// Overwrite a module's tensors with host values taken by [`snapshot`].
pub fn restore<M: ModuleSnapshot>(
    module: &mut M,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
) -> usize {
    let packs = tensors
        .iter()
        .map(|(name, shape, values)| {
            bridge::from_data(
                TensorData::new(values.clone(), shape.clone()),
                name.clone(),
                None,
            )
        })
        .collect();
    module.apply(packs, None, None, false).applied.len()
}

impl Ema {
    /// Start from the model's current state with 0 updates.
    pub fn new(model: &YoloV9, config: EmaConfig) -> Self {
        Self {
            config,
            updates: 0,
            tensors: snapshot(model),
        }
    }

    /// Take saved averages (any order) and their update count; every tensor of the network must
    /// be present with its shape, else the name of the first that is not.
    pub fn load(
        &mut self,
        saved: Vec<(String, Vec<usize>, Vec<f32>)>,
        updates: u64,
    ) -> Result<(), String> {
        let mut by_name: std::collections::HashMap<String, (Vec<usize>, Vec<f32>)> =
            saved.into_iter().map(|(n, s, v)| (n, (s, v))).collect();
        for (name, shape, values) in &mut self.tensors {
            match by_name.remove(name.as_str()) {
                Some((s, v)) if &s == shape => *values = v,
                Some((s, _)) => {
                    return Err(format!(
                        "EMA tensor {name} has shape {s:?}, the network {shape:?}"
                    ));
                }
                None => return Err(format!("EMA tensor {name} is missing")),
            }
        }
        self.updates = updates;
        Ok(())
    }

    /// The decay used by update number `u` (1-based).
    pub fn decay_at(&self, u: u64) -> f64 {
        self.config.decay * (1.0 - (-(u as f64) / self.config.tau).exp())
    }

    /// One update from the model's current state.
    pub fn update(&mut self, model: &YoloV9) {
        self.updates += 1;
        let d = self.decay_at(self.updates) as f32;
        let current = snapshot(model);
        // Tensors in parallel: over a thousand of them, one pass each.
        self.tensors
            .par_iter_mut()
            .zip(current.par_iter())
            .for_each(|((name, _, ema), (cur_name, _, cur))| {
                debug_assert_eq!(name, cur_name);
                for (e, &m) in ema.iter_mut().zip(cur) {
                    *e = d * *e + (1.0 - d) * m;
                }
            });
    }

    /// A network with the averaged weights, on `device` (inference device for validation).
    pub fn model(&self, config: &YoloV9Config, device: &Device) -> YoloV9 {
        let mut model = crate::init::init_model(config, device, None);
        restore(&mut model, &self.tensors);
        model
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_decay_ramps_from_zero_and_the_average_moves_towards_the_model() {
        let device = Device::flex();
        let a = YoloV9Config::ultralytics_t(2).init(&device);
        let mut ema = Ema::new(&a, EmaConfig::default());
        // d(1) = 0.9999·(1 − e^{−1/2000}) = 0.9999 · 4.99875e-4 = 4.99825e-4
        assert!((ema.decay_at(1) - 4.99825e-4).abs() < 1e-9);
        assert!((ema.decay_at(100_000) - 0.9999).abs() < 1e-9);
        let b = YoloV9Config::ultralytics_t(2).init(&device);
        let (a0, b0) = (snapshot(&a)[0].2[0], snapshot(&b)[0].2[0]);
        ema.update(&b);
        let d = ema.decay_at(1) as f32;
        let got = ema.tensors[0].2[0];
        assert!((got - (d * a0 + (1.0 - d) * b0)).abs() < 1e-6);
        // running statistics are averaged too
        assert!(
            ema.tensors
                .iter()
                .any(|(n, _, _)| n.ends_with("running_var"))
        );
        // materialised network holds the averaged values
        let m = ema.model(a.config(), &device);
        assert_eq!(snapshot(&m)[0].2[0], got);
    }
}
