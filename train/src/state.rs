//! The training state written with every `last` / `best` checkpoint: raw and EMA weights
//! (BatchNorm statistics included), optimizer buffers, an unfinished gradient accumulation, and
//! the counters (epoch, batch, iteration, optimizer and EMA steps, best fitness, results rows).
//!
//! One safetensors file (`<name>.state.safetensors`), tensors under `model/`, `ema/`, `optim/`
//! and `pending/`, counters as JSON metadata; written atomically, so a kill at any moment leaves
//! either the previous complete file or the new one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use gazegate_models::YoloV9Config;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{Error, Result};
use crate::loss::LossParts;
use crate::optim::Resolved;

/// Metadata key of the counters.
pub const STATE_KEY: &str = "gazegate.train_state";

/// Version of the state layout.
pub const STATE_VERSION: u32 = 1;

/// Counters and bookkeeping of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Layout version.
    pub version: u32,
    /// The network trained.
    pub model: YoloV9Config,
    /// Epoch to run next (0-based).
    pub epoch: usize,
    /// Batch of that epoch to run next (0 at an epoch boundary).
    pub batch: usize,
    /// Batches per epoch when saved (resume refuses a data set of another size).
    pub batches_per_epoch: usize,
    /// Index of the last batch that ended in an optimizer step (−1 before the first).
    pub last_opt_step: i64,
    /// Optimizer steps.
    pub optimizer_steps: u64,
    /// EMA updates.
    pub ema_updates: u64,
    /// The optimizer actually used.
    pub optimizer: Resolved,
    /// Sums of the loss parts over the unfinished epoch's batches, and their count.
    pub epoch_loss_sum: LossParts,
    /// Batches summed in `epoch_loss_sum`.
    pub epoch_loss_batches: usize,
    /// Best fitness so far and its epoch (1-based).
    pub best_fitness: Option<(f64, usize)>,
    /// Finished epochs in a row without a better fitness.
    pub epochs_without_improvement: usize,
    /// One row per finished epoch.
    pub rows: Vec<crate::results::EpochRow>,
}

/// Named tensors of one kind.
pub type Named = Vec<(String, Vec<usize>, Vec<f32>)>;

/// Everything needed to continue a run exactly.
#[derive(Debug, Clone)]
pub struct TrainState {
    /// Counters.
    pub counters: Counters,
    /// Raw model tensors (Burn paths).
    pub model: Named,
    /// EMA tensors (Burn paths).
    pub ema: Named,
    /// Optimizer buffers (`<path>.m`, `<path>.v`).
    pub optim: Vec<(String, Vec<f32>)>,
    /// Unfinished gradient accumulation by parameter path.
    pub pending: Vec<(String, Vec<f32>)>,
}

fn bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl TrainState {
    /// Serialize and write atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let err = |message: String| Error::State {
            path: path.to_path_buf(),
            message,
        };
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (prefix, named) in [("model", &self.model), ("ema", &self.ema)] {
            for (name, shape, values) in named {
                owned.push((format!("{prefix}/{name}"), shape.clone(), bytes(values)));
            }
        }
        for (prefix, flat) in [("optim", &self.optim), ("pending", &self.pending)] {
            for (name, values) in flat {
                owned.push((
                    format!("{prefix}/{name}"),
                    vec![values.len()],
                    bytes(values),
                ));
            }
        }
        let views: Vec<(String, TensorView<'_>)> = owned
            .iter()
            .map(|(n, s, b)| {
                TensorView::new(Dtype::F32, s.clone(), b)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| err(e.to_string()))
            })
            .collect::<Result<_>>()?;
        let meta = HashMap::from([(
            STATE_KEY.to_string(),
            serde_json::to_string(&self.counters).map_err(|e| err(e.to_string()))?,
        )]);
        let data = safetensors::serialize(views, Some(meta)).map_err(|e| err(e.to_string()))?;
        gazegate_report::write_atomic(path, data)?;
        Ok(())
    }

    /// Read a state file.
    pub fn load(path: &Path) -> Result<Self> {
        let err = |message: String| Error::State {
            path: path.to_path_buf(),
            message,
        };
        let data = std::fs::read(path).map_err(|e| err(e.to_string()))?;
        let (_, meta) = SafeTensors::read_metadata(&data)
            .map_err(|e| err(format!("not a training state: {e}")))?;
        let text = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(STATE_KEY))
            .ok_or_else(|| err(format!("no `{STATE_KEY}` metadata: not a gazegate training state (a plain model checkpoint?)")))?;
        let counters: Counters = serde_json::from_str(text)
            .map_err(|e| err(format!("bad training-state metadata: {e}")))?;
        if counters.version != STATE_VERSION {
            return Err(err(format!(
                "state version {} (this build reads {STATE_VERSION})",
                counters.version
            )));
        }
        let st = SafeTensors::deserialize(&data).map_err(|e| err(e.to_string()))?;
        let mut state = TrainState {
            counters,
            model: Vec::new(),
            ema: Vec::new(),
            optim: Vec::new(),
            pending: Vec::new(),
        };
        let mut entries: Vec<(String, TensorView<'_>)> = st.tensors();
        // Deterministic order: by name within each kind (restore matches by name anyway).
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        for (name, view) in entries {
            if view.dtype() != Dtype::F32 {
                return Err(err(format!(
                    "tensor {name} is {:?}, expected F32",
                    view.dtype()
                )));
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            let shape = view.shape().to_vec();
            match name.split_once('/') {
                Some(("model", n)) => state.model.push((n.to_string(), shape, values)),
                Some(("ema", n)) => state.ema.push((n.to_string(), shape, values)),
                Some(("optim", n)) => state.optim.push((n.to_string(), values)),
                Some(("pending", n)) => state.pending.push((n.to_string(), values)),
                _ => return Err(err(format!("unexpected tensor {name}"))),
            }
        }
        Ok(state)
    }
}

/// The files of one checkpoint in a run's `weights/` folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckpointPaths {
    /// EMA weights as a native model checkpoint (what `--weights`, `export` and `predict` take).
    pub model: PathBuf,
    /// The full training state (what `--resume` reads).
    pub state: PathBuf,
}

impl CheckpointPaths {
    /// `weights/<name>.safetensors` and `weights/<name>.state.safetensors`.
    pub fn new(run: &Path, name: &str) -> Self {
        let dir = run.join("weights");
        Self {
            model: dir.join(format!("{name}.safetensors")),
            state: dir.join(format!("{name}.state.safetensors")),
        }
    }
}
