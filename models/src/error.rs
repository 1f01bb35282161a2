//! The crate's error type.

use std::path::PathBuf;

use crate::load_report::LoadReport;

/// What went wrong building, loading, saving or running a model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The file is neither a safetensors nor a PyTorch checkpoint.
    #[error("{}: not a checkpoint: {reason}", path.display())]
    NotACheckpoint {
        /// The file.
        path: PathBuf,
        /// Why it was not recognised.
        reason: String,
    },
    /// The file looks like a checkpoint but could not be decoded (truncated, corrupt).
    #[error("{}: unreadable {format} checkpoint: {reason}", path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The format it claimed to be.
        format: &'static str,
        /// The reader's message.
        reason: String,
    },
    /// The checkpoint's tensors do not fit the requested network.
    #[error("{}: checkpoint does not match {expected}: {}", path.display(), report.mismatch_summary())]
    CheckpointMismatch {
        /// The file.
        path: PathBuf,
        /// The network that was requested (variant, nc, head).
        expected: String,
        /// Which keys are missing, unused or of the wrong shape.
        report: Box<LoadReport>,
    },
    /// A variant name that is not t, s, m or c.
    #[error("unknown YOLOv9 variant {name:?} (expected t, s, m or c)")]
    UnknownVariant {
        /// What was given.
        name: String,
    },
    /// An input tensor of the wrong shape.
    #[error(
        "input shape {found:?}: expected [B, 3, H, W] with B ≥ 1 and H, W positive multiples of 32"
    )]
    InputShape {
        /// The shape given.
        found: Vec<usize>,
    },
    /// A native checkpoint's embedded model configuration could not be read.
    #[error("{}: bad model configuration: {reason}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        reason: String,
    },
    /// Serialising a checkpoint failed.
    #[error("{}: cannot save: {reason}", path.display())]
    Save {
        /// The destination.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The model cannot be exported as asked (input size, names, serialisation).
    #[error("ONNX export: {reason}")]
    Export {
        /// Why.
        reason: String,
    },
    /// Checkpoints that cannot be averaged into a soup (none, or of different networks).
    #[error("model soup: {}{reason}", path.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default())]
    Soup {
        /// The checkpoint that differs from the first, if one does.
        path: Option<PathBuf>,
        /// What differs.
        reason: String,
    },
    /// Writing an output file failed.
    #[error(transparent)]
    Write(#[from] gazegate_report::Error),
}
