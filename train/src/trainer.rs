//! The training loop (Ultralytics `engine/trainer.py::BaseTrainer._do_train`, yolov9.md §6):
//! warmup and decay per iteration, gradient accumulation to the nominal batch, EMA after every
//! optimizer step, validation on the EMA weights after every epoch, `last` / `best` checkpoints
//! with the full state, early stopping, and an exact resume.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::prelude::*;
use gazegate_dataset::{
    AugmentConfig, Batch, Cache, DataConfig, Loader, LoaderConfig, Mosaic, Split,
};
use gazegate_models::export::Precision;
use gazegate_models::pool::{KeepAwake, WAIT_POLICY_VAR, WaitPolicy};
use gazegate_models::{CheckpointMeta, Variant, YoloV9, YoloV9Config, describe, read_checkpoint};

use crate::ema::{Ema, EmaConfig, restore, snapshot};
use crate::error::{Error, Result};
use crate::init::init_model;
use crate::loss::{LossConfig, LossParts};
use crate::optim::{
    Grads, Optimizer, OptimizerChoice, OptimizerKind, StepParams, grads_from_host, grads_to_host,
    resolve,
};
use crate::profile::StepTimes;
use crate::results::EpochRow;
use crate::schedule::{Schedule, ScheduleConfig};
use crate::state::{CheckpointPaths, Counters, STATE_VERSION, TrainState};
use crate::val::{ValConfig, validate};

/// Where the starting weights come from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Start {
    /// Fresh weights of this variant.
    Scratch(Variant),
    /// Any checkpoint `gazegate_models` reads; a different class count re-initialises the class
    /// branch.
    Weights(PathBuf),
}

/// Everything a run is configured by (saved as `args.json`). Defaults are Ultralytics'
/// `default.yaml` (yolov9.md §6.1).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// The data.yaml.
    pub data: PathBuf,
    /// Starting weights.
    pub start: Start,
    /// Expected class count (checked against the data set when given).
    pub nc: Option<usize>,
    /// Epochs.
    pub epochs: usize,
    /// Images per batch.
    pub batch: usize,
    /// Square input size, a multiple of 32.
    pub imgsz: u32,
    /// Optimizer choice.
    pub optimizer: OptimizerChoice,
    /// Learning-rate and warmup schedule (lr0, lrf, decay, warmup, momentum, nbs).
    pub schedule: ScheduleConfig,
    /// Weight decay before the nominal-batch scaling (5e-4).
    pub weight_decay: f64,
    /// Global gradient-norm limit (10).
    pub max_grad_norm: f64,
    /// Mosaic off for this many final epochs (10).
    pub close_mosaic: usize,
    /// Freeze the first N layers.
    pub freeze: usize,
    /// Stop after this many epochs without a better fitness (100).
    pub patience: usize,
    /// Seed of the weights, the shuffling and every augmentation.
    pub seed: u64,
    /// Loader worker threads.
    pub workers: usize,
    /// Augmentation.
    pub augment: AugmentConfig,
    /// Image cache.
    pub cache: Cache,
    /// Loss gains and assigner.
    pub loss: LossConfig,
    /// EMA.
    pub ema: EmaConfig,
    /// Validation thresholds.
    pub val: ValConfig,
}

impl TrainConfig {
    /// Ultralytics defaults for a data set, from scratch with yolov9-t.
    pub fn new(data: impl Into<PathBuf>) -> Self {
        Self {
            data: data.into(),
            start: Start::Scratch(Variant::T),
            nc: None,
            epochs: 100,
            batch: 16,
            imgsz: 640,
            optimizer: OptimizerChoice::Auto,
            schedule: ScheduleConfig::default(),
            weight_decay: 5e-4,
            max_grad_norm: 10.0,
            close_mosaic: 10,
            freeze: 0,
            patience: 100,
            seed: 0,
            workers: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2)
                .min(8),
            augment: AugmentConfig::default(),
            cache: Cache::None,
            loss: LossConfig::default(),
            ema: EmaConfig::default(),
            val: ValConfig::default(),
        }
    }

    /// Reject settings that cannot train.
    pub fn check(&self) -> Result<()> {
        let invalid = |name, message: String| Err(Error::Invalid { name, message });
        if self.imgsz < 32 || !self.imgsz.is_multiple_of(32) {
            return invalid(
                "imgsz",
                format!(
                    "{} is not a positive multiple of 32 (the largest stride)",
                    self.imgsz
                ),
            );
        }
        if self.batch == 0 {
            return invalid("batch", "must be at least 1".into());
        }
        if self.epochs == 0 {
            return invalid("epochs", "must be at least 1".into());
        }
        if self.schedule.lr0.is_nan() || self.schedule.lr0 <= 0.0 {
            return invalid("lr0", format!("{} must be positive", self.schedule.lr0));
        }
        let a = &self.augment;
        for (name, gain) in [("hsv_h", a.hsv_h), ("hsv_s", a.hsv_s), ("hsv_v", a.hsv_v)] {
            if !(0.0..=1.0).contains(&gain) {
                return invalid(name, format!("{gain} is not a gain fraction in [0, 1]"));
            }
        }
        for (name, p) in [
            ("fliplr", a.fliplr),
            ("mosaic", a.mosaic),
            ("grayscale", a.grayscale),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return invalid(name, format!("{p} is not a probability in [0, 1]"));
            }
        }
        if self.freeze > gazegate_models::HEAD_INDEX {
            return invalid(
                "freeze",
                format!(
                    "{} would freeze the head (at most {} layers)",
                    self.freeze,
                    gazegate_models::HEAD_INDEX
                ),
            );
        }
        Ok(())
    }
}

/// Progress of one batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchProgress {
    /// Epoch, 0-based.
    pub epoch: usize,
    /// Epochs in the run.
    pub epochs: usize,
    /// Batch within the epoch, 0-based.
    pub batch: usize,
    /// Batches per epoch.
    pub batches: usize,
    /// Mean loss parts over the epoch so far.
    pub mean: LossParts,
    /// This batch's total loss (gains and batch factor applied): what resume checks.
    pub total: f32,
    /// Ground-truth boxes in this batch.
    pub instances: usize,
    /// Positive anchors in this batch.
    pub positives: usize,
    /// Images per second over the epoch so far.
    pub images_per_s: f64,
    /// Estimated seconds left in this epoch.
    pub eta_s: f64,
}

/// What one training batch gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchLoss {
    /// Total loss (gains and batch factor applied).
    pub total: f32,
    /// The logged parts.
    pub parts: LossParts,
    /// Ground-truth boxes.
    pub instances: usize,
    /// Positive anchors.
    pub positives: usize,
}

/// Why the loop stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// All epochs ran.
    Finished,
    /// No better fitness for `patience` epochs.
    EarlyStopped,
    /// Asked to stop (Ctrl-C); the state is saved after the last finished batch.
    Interrupted,
}

/// What the caller gets back.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Why it stopped.
    pub outcome: Outcome,
    /// Finished epochs.
    pub epochs_done: usize,
    /// Best fitness and its epoch.
    pub best: Option<(f64, usize)>,
    /// The last row.
    pub last: Option<EpochRow>,
    /// The run folder.
    pub dir: PathBuf,
}

/// Events reported during training. Libraries never print: the CLI renders these.
pub trait Progress {
    /// Something worth telling (model built, checkpoint loaded, optimizer chosen …).
    fn message(&mut self, _text: &str) {}
    /// An epoch starts (at `first_batch` when resuming inside it).
    fn epoch_start(&mut self, _epoch: usize, _epochs: usize, _batches: usize, _first_batch: usize) {
    }
    /// A batch finished.
    fn batch(&mut self, _p: &BatchProgress) {}
    /// Validation runs.
    fn validating(&mut self, _epoch: usize) {}
    /// An epoch finished and was saved.
    fn epoch_end(&mut self, _row: &EpochRow) {}
}

/// A [`Progress`] that reports nothing.
pub struct Silent;

impl Progress for Silent {}

/// A run folder `project/name`, `project/name2`, … (Ultralytics' `increment_path`).
pub fn next_run_dir(project: &Path, name: &str) -> PathBuf {
    let first = project.join(name);
    if !first.exists() {
        return first;
    }
    (2..)
        .map(|i| project.join(format!("{name}{i}")))
        .find(|p| !p.exists())
        .expect("an unused name")
}

/// The training run: model, optimizer, EMA, loaders and counters.
pub struct Trainer {
    config: TrainConfig,
    dir: PathBuf,
    device: Device,
    train_device: Device,
    names: Vec<String>,
    model: YoloV9,
    ema: Ema,
    optimizer: Optimizer,
    pending: Option<Grads>,
    schedule: Schedule,
    train_loader: Loader,
    val_loader: Loader,
    counters: Counters,
    elapsed_before: f64,
    profile: StepTimes,
    wait_policy: WaitPolicy,
}

/// What `Trainer::new` and `Trainer::resume` gather before the trainer is assembled.
struct Parts {
    config: TrainConfig,
    dir: PathBuf,
    device: Device,
    train_device: Device,
    data: DataConfig,
    model: YoloV9,
    state: Option<TrainState>,
    wait_policy: WaitPolicy,
}

/// The process's wait policy, checked before a run folder is touched.
fn wait_policy() -> Result<WaitPolicy> {
    WaitPolicy::from_env().map_err(|e| Error::Invalid {
        name: WAIT_POLICY_VAR,
        message: e.to_string(),
    })
}

fn io_err(path: &Path, e: std::io::Error) -> Error {
    Error::State {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl Trainer {
    /// Prepare a new run in `dir` (created; `args.json` written). Every input is checked here,
    /// before any training: the image size, the data set and its class count, the checkpoint.
    pub fn new(
        mut config: TrainConfig,
        dir: PathBuf,
        device: Device,
        progress: &mut dyn Progress,
    ) -> Result<Self> {
        config.check()?;
        let wait_policy = wait_policy()?;
        // The decay runs over the run's epochs; say so in args.json rather than the default's 100.
        config.schedule.epochs = config.epochs;
        let data = DataConfig::load(&config.data)?;
        let nc = data.nc();
        if let Some(want) = config.nc
            && want != nc
        {
            return Err(Error::Dataset {
                data: config.data.clone(),
                message: format!(
                    "has {nc} classes ({}) but --nc is {want}",
                    data.names.join(", ")
                ),
            });
        }
        let train_device = device.clone().autodiff();
        let model = match &config.start {
            Start::Scratch(variant) => {
                let c = YoloV9Config::new(*variant).with_nc(nc);
                let m = init_model(&c, &train_device, Some(config.seed));
                progress.message(&format!(
                    "from scratch: {} ({} parameters)",
                    describe(&c),
                    m.param_count()
                ));
                m
            }
            Start::Weights(path) => {
                let ckpt = read_checkpoint(path)?;
                let base = ckpt.infer_config().ok_or_else(|| Error::Invalid {
                    name: "weights",
                    message: format!("{}: its tensors do not describe a YOLOv9", path.display()),
                })?;
                let c = base.clone().with_nc(nc);
                // Seeded: a re-initialised class branch is repeatable too.
                let mut m = init_model(&c, &train_device, Some(config.seed));
                let report = m.load_checkpoint(&ckpt)?;
                let note = if report.reinitialized.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; class branch re-initialised ({} tensors: checkpoint nc {} → data set nc {nc})",
                        report.reinitialized.len(),
                        base.nc
                    )
                };
                progress.message(&format!(
                    "weights {}: {} tensors loaded into {}{note}",
                    path.display(),
                    report.applied.len(),
                    describe(&c)
                ));
                m
            }
        };
        std::fs::create_dir_all(dir.join("weights")).map_err(|e| io_err(&dir, e))?;
        let args = serde_json::to_string_pretty(&config).expect("config serializes");
        gazegate_report::write_atomic(dir.join("args.json"), args)?;
        let parts = Parts {
            config,
            dir,
            device,
            train_device,
            data,
            model,
            state: None,
            wait_policy,
        };
        Self::assemble(parts, progress)
    }

    /// Continue the run in `dir` from `weights/last.state.safetensors`, exactly where it
    /// stopped. The folder's `args.json` gives the configuration; the state must describe the
    /// same network and data set size.
    pub fn resume(dir: PathBuf, device: Device, progress: &mut dyn Progress) -> Result<Self> {
        let wait_policy = wait_policy()?;
        let bad = |message: String| Error::Resume {
            dir: dir.clone(),
            message,
        };
        let args_path = dir.join("args.json");
        let text = std::fs::read_to_string(&args_path).map_err(|e| {
            bad(format!(
                "no readable args.json ({e}): not a gazegate train run folder"
            ))
        })?;
        let config: TrainConfig =
            serde_json::from_str(&text).map_err(|e| bad(format!("args.json: {e}")))?;
        config.check()?;
        let paths = CheckpointPaths::new(&dir, "last");
        if !paths.state.exists() {
            return Err(bad(format!(
                "{} is missing: the run never finished an epoch or was not started by gazegate train",
                paths.state.display()
            )));
        }
        let state = TrainState::load(&paths.state)?;
        let data = DataConfig::load(&config.data)?;
        let expected_model = match &config.start {
            Start::Scratch(v) => Some(YoloV9Config::new(*v).with_nc(data.nc())),
            Start::Weights(_) => None,
        };
        if state.counters.model.nc != data.nc() {
            return Err(bad(format!(
                "the checkpoint has {} classes but {} has {}",
                state.counters.model.nc,
                config.data.display(),
                data.nc()
            )));
        }
        if let Some(m) = expected_model
            && m != state.counters.model
        {
            return Err(bad(format!(
                "the checkpoint is {} but args.json asks for {}: the state comes from another model",
                describe(&state.counters.model),
                describe(&m)
            )));
        }
        let train_device = device.clone().autodiff();
        let mut model = init_model(&state.counters.model, &train_device, None);
        let applied = restore(&mut model, &state.model);
        let expected = snapshot(&model).len();
        if applied != expected || state.model.len() != expected {
            return Err(bad(format!(
                "the checkpoint holds {} tensors of which {applied} fit {} ({expected} expected): it comes from another model",
                state.model.len(),
                describe(&state.counters.model)
            )));
        }
        progress.message(&format!(
            "resuming {} at epoch {}, batch {}",
            dir.display(),
            state.counters.epoch + 1,
            state.counters.batch
        ));
        let parts = Parts {
            config,
            dir,
            device,
            train_device,
            data,
            model,
            state: Some(state),
            wait_policy,
        };
        Self::assemble(parts, progress)
    }

    /// The loaders, optimizer, schedule and EMA around `parts` (fresh, or as `state` left them).
    fn assemble(parts: Parts, progress: &mut dyn Progress) -> Result<Self> {
        let Parts {
            config,
            dir,
            device,
            train_device,
            data,
            model,
            state,
            wait_policy,
        } = parts;
        let loader_config = |augment: Option<AugmentConfig>, shuffle: bool| LoaderConfig {
            imgsz: config.imgsz,
            batch_size: config.batch,
            shuffle,
            seed: config.seed,
            workers: config.workers.max(1),
            prefetch: 2,
            augment,
            cache: config.cache,
        };
        let (train_loader, skipped) = Loader::from_split(
            &data,
            Split::Train,
            loader_config(Some(config.augment.clone()), true),
        )?;
        let (val_loader, val_skipped) =
            Loader::from_split(&data, Split::Val, loader_config(None, false))?;
        // Each by name, as `eval` names them: a bad label must not vanish silently.
        for (split, list) in [("train", &skipped), ("val", &val_skipped)] {
            for p in list.iter() {
                progress.message(&format!("warning: {split}: skipped {p}"));
            }
        }
        let nb = train_loader.batches_per_epoch();
        let resolved = match &state {
            Some(s) => s.counters.optimizer,
            None => resolve(
                config.optimizer,
                config.schedule.lr0,
                config.schedule.momentum,
                config.schedule.warmup_bias_lr,
                data.nc(),
                train_loader.len(),
                config.batch,
                config.epochs,
            ),
        };
        let schedule = Schedule {
            config: ScheduleConfig {
                lr0: resolved.lr0,
                warmup_bias_lr: resolved.warmup_bias_lr,
                epochs: config.epochs,
                ..config.schedule
            },
            batches_per_epoch: nb,
            batch_size: config.batch,
        };
        let accumulate_n = schedule.nominal_accumulate();
        let weight_decay = config.weight_decay * (config.batch * accumulate_n) as f64
            / config.schedule.nominal_batch as f64;
        let mut optimizer = Optimizer::new(
            resolved.kind,
            weight_decay,
            resolved.momentum,
            config.freeze,
            config.max_grad_norm,
        );
        let mut ema = Ema::new(&model, config.ema);
        let (counters, pending, elapsed_before) = match state {
            Some(s) => {
                if s.counters.batches_per_epoch != nb {
                    return Err(Error::Resume {
                        dir: dir.clone(),
                        message: format!(
                            "the data set now gives {nb} batches per epoch, the run had {}",
                            s.counters.batches_per_epoch
                        ),
                    });
                }
                optimizer.load_state(s.counters.optimizer_steps, s.optim);
                ema.load(s.ema, s.counters.ema_updates)
                    .map_err(|message| Error::Resume {
                        dir: dir.clone(),
                        message,
                    })?;
                let pending =
                    (!s.pending.is_empty()).then(|| grads_from_host(&model, &s.pending, &device));
                let elapsed = s.counters.rows.last().map_or(0.0, |r| r.time);
                (s.counters, pending, elapsed)
            }
            None => {
                let kind = match resolved.kind {
                    OptimizerKind::Sgd => "SGD (Nesterov)",
                    OptimizerKind::AdamW => "AdamW",
                };
                progress.message(&format!(
                    "optimizer: {kind} lr0={} momentum={} weight_decay={weight_decay:.6} (nominal batch {}, accumulate {accumulate_n}); {} train / {} val images, {nb} batches per epoch",
                    resolved.lr0, resolved.momentum, config.schedule.nominal_batch, train_loader.len(), val_loader.len()
                ));
                let counters = Counters {
                    version: STATE_VERSION,
                    model: model.config().clone(),
                    epoch: 0,
                    batch: 0,
                    batches_per_epoch: nb,
                    last_opt_step: -1,
                    optimizer_steps: 0,
                    ema_updates: 0,
                    optimizer: resolved,
                    epoch_loss_sum: LossParts::default(),
                    epoch_loss_batches: 0,
                    best_fitness: None,
                    epochs_without_improvement: 0,
                    rows: Vec::new(),
                };
                (counters, None, 0.0)
            }
        };
        let names = data.names.clone();
        Ok(Self {
            config,
            dir,
            device,
            train_device,
            names,
            model,
            ema,
            optimizer,
            pending,
            schedule,
            train_loader,
            val_loader,
            counters,
            elapsed_before,
            profile: StepTimes::default(),
            wait_policy,
        })
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// Counters so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The model being trained (raw weights).
    pub fn model(&self) -> &YoloV9 {
        &self.model
    }

    fn batch_tensor(&self, batch: &Batch) -> Tensor<4> {
        Tensor::<4>::from_data(
            TensorData::new(batch.images.clone(), batch.shape),
            &self.train_device,
        )
    }

    fn state(&self) -> TrainState {
        TrainState {
            counters: self.counters.clone(),
            model: snapshot(&self.model),
            ema: self.ema.tensors.clone(),
            optim: self.optimizer.state(),
            pending: self
                .pending
                .as_ref()
                .map(|g| grads_to_host(&self.model, g))
                .unwrap_or_default(),
        }
    }

    fn save(&self, name: &str) -> Result<()> {
        let paths = CheckpointPaths::new(&self.dir, name);
        // The state first: `--resume` reads only it, so it is complete whenever it exists.
        self.state().save(&paths.state)?;
        // The weights carry the dataset's names and the training size: `export`, `predict`
        // and `eval` read them (as Ultralytics' `names` and `imgsz`).
        let meta = CheckpointMeta {
            names: self.names.clone(),
            imgsz: self.config.imgsz,
        };
        self.ema
            .model(self.model.config(), &self.device)
            .save_with_meta(&paths.model, Precision::F32, &meta)?;
        Ok(())
    }

    /// Train until the last epoch, early stopping, or `stop` becoming true (checked after every
    /// batch; the state is then saved and the run can be resumed).
    pub fn run(&mut self, stop: &AtomicBool, progress: &mut dyn Progress) -> Result<Summary> {
        let started = Instant::now();
        let epochs = self.config.epochs;
        while self.counters.epoch < epochs {
            let epoch = self.counters.epoch;
            if self.train_epoch(epoch, stop, progress)? {
                return Ok(self.summary(Outcome::Interrupted));
            }
            progress.validating(epoch);
            let (row, improved) = self.score_epoch(epoch, started)?;
            self.checkpoint_epoch(row, improved)?;
            progress.epoch_end(&row);
            let more = self.counters.epoch < epochs;
            if more && self.counters.epochs_without_improvement >= self.config.patience {
                return Ok(self.summary(Outcome::EarlyStopped));
            }
            if more && stop.load(Ordering::SeqCst) {
                return Ok(self.summary(Outcome::Interrupted));
            }
        }
        Ok(self.summary(Outcome::Finished))
    }

    /// The batches of `epoch` from where the counters stand; true when `stop` ended it early
    /// (after `last` was saved mid-epoch).
    fn train_epoch(
        &mut self,
        epoch: usize,
        stop: &AtomicBool,
        progress: &mut dyn Progress,
    ) -> Result<bool> {
        let (nb, epochs) = (self.counters.batches_per_epoch, self.config.epochs);
        let mosaic = if epoch + self.config.close_mosaic >= epochs {
            Mosaic::Off
        } else {
            Mosaic::On
        };
        let first = self.counters.batch;
        progress.epoch_start(epoch, epochs, nb, first);
        let epoch_started = Instant::now();
        let mut images_seen = 0usize;
        let batches = self.train_loader.epoch_from(epoch as u64, first, mosaic);
        let mut waited = Instant::now();
        for (offset, batch) in batches.enumerate() {
            let batch = batch?;
            self.profile.loader_s += waited.elapsed().as_secs_f64();
            let b = first + offset;
            let step = self.train_batch(&batch, epoch, b)?;
            self.count_batch(step.parts, b);
            images_seen += batch.shape[0];
            let rate = images_seen as f64 / epoch_started.elapsed().as_secs_f64().max(1e-9);
            let left = (self.train_loader.len()).saturating_sub((b + 1) * self.config.batch);
            progress.batch(&BatchProgress {
                epoch,
                epochs,
                batch: b,
                batches: nb,
                mean: self.mean_loss(),
                total: step.total,
                instances: step.instances,
                positives: step.positives,
                images_per_s: rate,
                eta_s: left as f64 / rate.max(1e-9),
            });
            if stop.load(Ordering::SeqCst) && b + 1 < nb {
                self.save("last")?;
                return Ok(true);
            }
            waited = Instant::now();
        }
        Ok(false)
    }

    /// Add batch `b`'s loss parts to the epoch's running sums.
    fn count_batch(&mut self, p: LossParts, b: usize) {
        let sum = &mut self.counters.epoch_loss_sum;
        sum.box_loss += p.box_loss;
        sum.cls_loss += p.cls_loss;
        sum.dfl_loss += p.dfl_loss;
        self.counters.epoch_loss_batches += 1;
        self.counters.batch = b + 1;
    }

    /// Validate the EMA weights after `epoch`: its `results.csv` row, and whether its fitness
    /// (0.1 mAP50 + 0.9 mAP50-95) is the best so far (the early-stopping counters follow).
    fn score_epoch(&mut self, epoch: usize, started: Instant) -> Result<(EpochRow, bool)> {
        let nb = self.counters.batches_per_epoch;
        let t = Instant::now();
        let ema_model = self.ema.model(self.model.config(), &self.device);
        let metrics = validate(
            &ema_model,
            &self.val_loader,
            &self.names,
            &self.config.loss,
            &self.config.val,
        )?;
        self.profile.validation_s += t.elapsed().as_secs_f64();
        let last = self
            .schedule
            .at(epoch, (nb * (epoch + 1)).saturating_sub(1));
        let fitness = 0.1 * metrics.map50 + 0.9 * metrics.map50_95;
        let row = EpochRow {
            epoch: epoch + 1,
            time: self.elapsed_before + started.elapsed().as_secs_f64(),
            train: self.mean_loss(),
            metrics,
            lr: [last.bias_lr, last.weight_lr, last.weight_lr],
            fitness,
        };
        let improved = self.counters.best_fitness.is_none_or(|(f, _)| fitness > f);
        if improved {
            self.counters.best_fitness = Some((fitness, epoch + 1));
            self.counters.epochs_without_improvement = 0;
        } else {
            self.counters.epochs_without_improvement += 1;
        }
        Ok((row, improved))
    }

    /// Record the finished epoch and write `last` (and `best` when it improved) and the results
    /// files, so a crash from here on resumes at the next epoch.
    fn checkpoint_epoch(&mut self, row: EpochRow, improved: bool) -> Result<()> {
        self.counters.rows.push(row);
        self.counters.epoch = row.epoch;
        self.counters.batch = 0;
        self.counters.epoch_loss_sum = LossParts::default();
        self.counters.epoch_loss_batches = 0;
        self.save("last")?;
        if improved {
            self.save("best")?;
        }
        crate::results::write(&self.dir, &self.counters.rows)
    }

    /// One training batch of `epoch` at position `b`: forward, loss, backward, accumulate, and
    /// an optimizer step plus EMA update when the accumulation window is full.
    pub fn train_batch(&mut self, batch: &Batch, epoch: usize, b: usize) -> Result<BatchLoss> {
        // On a worker of rayon's pool (in place when already on one), so that the graph's
        // serial work and the ops' parallel loops share the pool's threads instead of a third
        // thread waking them: 1.12x the images/s of a 320 epoch on 2 cores. The other workers
        // poll through the step instead of parking between loops (`KeepAwake`, 1.06x).
        // Here rather than in `run`, so that `bench train`'s steps keep freed memory too.
        crate::memory::retain_freed_memory();
        rayon::scope(|_| {
            let _awake = KeepAwake::with_policy(self.wait_policy);
            self.run_batch(batch, epoch, b)
        })
    }

    fn run_batch(&mut self, batch: &Batch, epoch: usize, b: usize) -> Result<BatchLoss> {
        let ni = b + self.counters.batches_per_epoch * epoch;
        let settings = self.schedule.at(epoch, ni);
        let input_hw = [batch.shape[2], batch.shape[3]];
        let t = Instant::now();
        let maps = self.model.forward_train(self.batch_tensor(batch));
        self.profile.forward_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let out = self.config.loss.compute(&maps, &batch.targets, input_hw);
        let p = out.parts;
        if !(p.box_loss.is_finite() && p.cls_loss.is_finite() && p.dfl_loss.is_finite()) {
            return Err(Error::NonFinite {
                epoch,
                batch: b,
                box_loss: p.box_loss,
                cls_loss: p.cls_loss,
                dfl_loss: p.dfl_loss,
            });
        }
        let total = out
            .total
            .clone()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32")[0];
        self.profile.loss_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let grads = Grads::from_backward(out.total.backward(), &self.model);
        self.pending = Some(match self.pending.take() {
            Some(acc) => acc.accumulate(grads),
            None => grads,
        });
        self.profile.backward_s += t.elapsed().as_secs_f64();
        if ni as i64 - self.counters.last_opt_step >= settings.accumulate as i64 {
            let grads = self.pending.take().expect("just accumulated");
            let model = self.model.clone();
            let params = StepParams {
                bias_lr: settings.bias_lr,
                weight_lr: settings.weight_lr,
                momentum: settings.momentum,
            };
            let t = Instant::now();
            let (model, _) = self.optimizer.step(model, grads, params);
            self.model = model;
            self.profile.optimizer_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            self.ema.update(&self.model);
            self.profile.ema_s += t.elapsed().as_secs_f64();
            self.counters.last_opt_step = ni as i64;
            self.counters.optimizer_steps = self.optimizer.steps;
            self.counters.ema_updates = self.ema.updates;
        }
        self.profile.batch_done(batch.shape[0]);
        Ok(BatchLoss {
            total,
            parts: p,
            instances: out.instances,
            positives: out.positives,
        })
    }

    /// Where this run's time went so far, phase by phase (`train --profile`).
    pub fn step_times(&self) -> StepTimes {
        self.profile
    }

    /// The training loader (for benchmarks driving [`Trainer::train_batch`] directly).
    pub fn train_loader(&self) -> &Loader {
        &self.train_loader
    }

    fn mean_loss(&self) -> LossParts {
        let n = self.counters.epoch_loss_batches.max(1) as f32;
        let s = self.counters.epoch_loss_sum;
        LossParts {
            box_loss: s.box_loss / n,
            cls_loss: s.cls_loss / n,
            dfl_loss: s.dfl_loss / n,
        }
    }

    fn summary(&self, outcome: Outcome) -> Summary {
        Summary {
            outcome,
            epochs_done: self.counters.epoch,
            best: self.counters.best_fitness,
            last: self.counters.rows.last().copied(),
            dir: self.dir.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn augmentation_gains_out_of_range_are_named() {
        let mut c = TrainConfig::new("data.yaml");
        assert!(c.check().is_ok());
        c.augment.hsv_h = 1.5;
        let err = c.check().unwrap_err().to_string();
        assert!(err.contains("hsv_h") && err.contains("1.5"), "{err}");
        c.augment.hsv_h = 0.5;
        c.augment.fliplr = f32::NAN;
        let err = c.check().unwrap_err().to_string();
        assert!(err.contains("fliplr"), "{err}");
    }
}
