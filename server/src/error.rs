//! The server crate's error type.

use std::path::PathBuf;

/// Errors of the gaze-gate service library.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A gate or server parameter is out of range.
    #[error("invalid {name}: {message}")]
    Config {
        /// The parameter.
        name: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A configuration file could not be read or parsed.
    #[error("{path}: {message}", path = path.display())]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The detector failed.
    #[error("detector: {0}")]
    Detector(String),
    /// An image could not be decoded.
    #[error("image: {0}")]
    Image(String),
    /// No such session.
    #[error("unknown session {0:?}")]
    UnknownSession(String),
    /// The session table is full.
    #[error("too many sessions (at most {max})")]
    TooManySessions {
        /// The limit.
        max: usize,
    },
    /// The inference queue is full.
    #[error("overloaded: the inference queue is full ({capacity} frames)")]
    Overloaded {
        /// Queue capacity.
        capacity: usize,
    },
    /// A request waited too long.
    #[error("timed out after {ms} ms")]
    Timeout {
        /// The limit.
        ms: u64,
    },
    /// The server is shutting down.
    #[error("shutting down")]
    ShuttingDown,
    /// Binding or serving failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
