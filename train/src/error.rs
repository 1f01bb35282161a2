//! Errors of the training library.

use std::path::PathBuf;

/// What went wrong before or during training, with the input concerned.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A setting is out of range or inconsistent with another.
    #[error("{name}: {message}")]
    Invalid {
        /// The setting (flag) name.
        name: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// The dataset and the model disagree.
    #[error("{}: {message}", data.display())]
    Dataset {
        /// The data.yaml.
        data: PathBuf,
        /// The disagreement.
        message: String,
    },
    /// A resume folder cannot be resumed.
    #[error("resume {}: {message}", dir.display())]
    Resume {
        /// The run folder.
        dir: PathBuf,
        /// Why not.
        message: String,
    },
    /// A training-state file is unreadable or inconsistent.
    #[error("{}: {message}", path.display())]
    State {
        /// The file.
        path: PathBuf,
        /// The problem.
        message: String,
    },
    /// Loading data failed.
    #[error(transparent)]
    Data(#[from] gazegate_dataset::Error),
    /// Building or loading the model failed.
    #[error(transparent)]
    Model(#[from] gazegate_models::Error),
    /// Post-processing or metrics failed.
    #[error(transparent)]
    Metrics(#[from] gazegate_infer::Error),
    /// Writing an output failed.
    #[error(transparent)]
    Report(#[from] gazegate_report::Error),
    /// The loss became NaN or infinite.
    #[error(
        "the loss is not finite at epoch {epoch}, batch {batch} (box {box_loss}, cls {cls_loss}, dfl {dfl_loss}); lower --lr0 or check the labels"
    )]
    NonFinite {
        /// Epoch (0-based).
        epoch: usize,
        /// Batch within the epoch.
        batch: usize,
        /// Box part.
        box_loss: f32,
        /// Class part.
        cls_loss: f32,
        /// DFL part.
        dfl_loss: f32,
    },
}

/// Shorthand.
pub type Result<T, E = Error> = std::result::Result<T, E>;
