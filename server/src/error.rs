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
    /// The remote inference server the detector calls is unreachable or failed the call.
    #[error("{0}")]
    DetectorUnavailable(String),
    /// The remote inference server did not answer in time.
    #[error("{0}")]
    DetectorTimeout(String),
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
    /// A frame or gaze time too far from the session's clock: one sample at t = 1e300 would
    /// otherwise push every real sample out of the gaze buffer.
    #[error(
        "timestamp_out_of_window: {what} {t} s lies outside [{low}, {high}] s, the session's clock (its newest time, {newest} s, and the time since) give or take sessions.max_clock_jump_s = {window} s",
        t = seconds(.t), low = seconds(.low), high = seconds(.high), newest = seconds(.newest)
    )]
    TimestampOutOfWindow {
        /// `timestamp_s` of a frame, or `gaze sample t_s`.
        what: &'static str,
        /// The time refused, seconds on the glasses' clock.
        t: f64,
        /// The earliest time accepted now.
        low: f64,
        /// The latest time accepted now.
        high: f64,
        /// The newest time the session has accepted.
        newest: f64,
        /// `sessions.max_clock_jump_s`.
        window: f64,
    },
    /// A frame or gaze time no glasses' clock gives: checked on every time, a session's first
    /// included (which would otherwise set its clock at 1e300 and refuse every real time after).
    #[error(
        "timestamp_out_of_range: {what} {t:e} s is further than {max:e} s from 0, more than any glasses' clock reads (Unix time is some 1.8e9 s)"
    )]
    TimestampOutOfRange {
        /// `timestamp_s` of a frame, or `gaze sample t_s`.
        what: &'static str,
        /// The time refused.
        t: f64,
        /// [`crate::session::MAX_TIMESTAMP_S`].
        max: f64,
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
    /// The scheduler would start the frame's inference too late (its `max_frame_age_ms`); the
    /// session answers it as dropped ([`crate::core::FrameAnswer::Dropped`]).
    #[error("frame_dropped: the frame was dropped unanswered: {0}")]
    FrameDropped(crate::pacing::DropReason),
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

/// A time for a message: to the millisecond, or in exponent form when far out (1e300 has 301
/// digits).
fn seconds(t: &f64) -> String {
    if t.abs() < 1e9 {
        format!("{t:.3}")
    } else {
        format!("{t:e}")
    }
}

fn pixels(width: &u32, height: &u32) -> u64 {
    u64::from(*width) * u64::from(*height)
}

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A detector's error as the service reports it: a remote server's outage or deadline keeps
    /// its kind (503 / 504), anything else is the detector's own failure (500).
    pub fn from_detector(e: gazegate_infer::Error) -> Self {
        match e {
            gazegate_infer::Error::Unavailable { .. } => Self::DetectorUnavailable(e.to_string()),
            gazegate_infer::Error::DeadlineExceeded { .. } => Self::DetectorTimeout(e.to_string()),
            e => Self::Detector(e.to_string()),
        }
    }

    /// A copy of a detector error for each frame of the batch it failed (`None` for another
    /// kind of error).
    pub(crate) fn detector_copy(&self) -> Option<Self> {
        match self {
            Self::Detector(m) => Some(Self::Detector(m.clone())),
            Self::DetectorUnavailable(m) => Some(Self::DetectorUnavailable(m.clone())),
            Self::DetectorTimeout(m) => Some(Self::DetectorTimeout(m.clone())),
            Self::Panicked(m) => Some(Self::Panicked(m.clone())),
            _ => None,
        }
    }
}
