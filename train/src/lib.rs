//! Training YOLOv9 in Burn with the Ultralytics recipe (SPEC "Training", issue 4).
//!
//! - [`loss`]: task-aligned assignment, CIoU + DFL box loss, BCE on soft targets (yolov9.md §5).
//! - [`optim`], [`schedule`], [`ema`]: SGD (Nesterov) / AdamW over three parameter groups with
//!   nominal-batch gradient accumulation, global-norm clipping, warmup then linear or cosine
//!   decay, and the model EMA (yolov9.md §6).
//! - [`memory`]: glibc told to keep freed memory for the next step.
//! - [`trainer`]: the loop — per-epoch validation on the EMA weights, results files, atomic
//!   `last`/`best` checkpoints with the full training state, exact resume, early stopping.
//!
//! - [`BurnDetector`]: the Burn model behind the one detector trait (`gazegate_infer::Detect`),
//!   for `eval --weights` and `predict --weights`; [`eval`]: Ultralytics' `val` over a split.
//!
//! Libraries never print: progress goes through [`trainer::Progress`].
#![deny(missing_docs)]

pub mod bench;
mod detector;
pub mod ema;
mod error;
pub mod eval;
pub mod finish;
mod init;
pub mod loss;
pub mod memory;
pub mod optim;
pub mod profile;
pub mod results;
pub mod schedule;
pub mod state;
pub mod trainer;
pub mod val;

pub use detector::BurnDetector;
pub use error::{Error, Result};
pub use results::EpochRow;
pub use trainer::{
    BatchLoss, BatchProgress, Outcome, Progress, Silent, Start, Summary, TrainConfig, Trainer,
    next_run_dir,
};
