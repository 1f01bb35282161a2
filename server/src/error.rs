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
    /// A frame declares more pixels than the server decodes (read from its header, before any
    /// decoding).
    #[error("image_too_large: the {format} image declares {width} x {height} = {pixels} pixels, more than max_image_pixels = {max}", pixels = pixels(.width, .height))]
    ImageTooLarge {
        /// `PNG` or `JPEG`.
        format: &'static str,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// The limit, pixels.
        max: u64,
    },
    /// A gaze batch holds more samples than one request may carry.
    #[error(
        "too_many_samples: {count} gaze samples in one request, more than max_gaze_per_request = {max}"
    )]
    TooManySamples {
        /// Samples sent.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// A session already has as many decision subscribers as it may.
    #[error("session {session:?} already has {max} subscribers (sessions.max_subscribers)")]
    TooManySubscribers {
        /// The session.
        session: String,
        /// The limit.
        max: usize,
    },
    /// A frame's decoding, letterboxing or inference panicked; the instance lives on.
    #[error("internal: {0} panicked (the frame was dropped; the model instance serves on)")]
    Panicked(String),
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

fn pixels(width: &u32, height: &u32) -> u64 {
    u64::from(*width) * u64::from(*height)
}

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
