//! The controller crate's one error enum (style habit 3).

use std::path::PathBuf;

/// What went wrong in the controller library, with the input it concerns.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A parameter or profile value is outside its allowed range.
    #[error("gazegate-controller: {what} = {value} is outside [{min}, {max}]")]
    OutOfBounds {
        /// The field, as `section.field_unit`.
        what: &'static str,
        /// The value found.
        value: f64,
        /// Smallest allowed value.
        min: f64,
        /// Largest allowed value.
        max: f64,
    },
    /// Two parameters contradict each other.
    #[error("gazegate-controller: {what}: {message}")]
    Inconsistent {
        /// The fields involved.
        what: &'static str,
        /// Why they do not fit together.
        message: String,
    },
    /// Reading or writing a file failed.
    #[error("gazegate-controller: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A JSON file (profile, parameters) did not parse.
    #[error("gazegate-controller: {}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's reason (it names line and column).
        source: serde_json::Error,
    },
    /// A data file (encoder log) has a bad row.
    #[error("gazegate-controller: {}:{line}: {message}", path.display())]
    Data {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The problem.
        message: String,
    },
    /// Calibration could not find the bend/stand cycles it needs.
    #[error("gazegate-controller: calibration from {}: {message}", path.display())]
    Calibration {
        /// The encoder log.
        path: PathBuf,
        /// Why the log is not usable.
        message: String,
    },
    /// The profile lacks something a command needs.
    #[error("gazegate-controller: profile {}: {message}", path.display())]
    Profile {
        /// The profile file (or `<built-in>`).
        path: PathBuf,
        /// What is missing.
        message: String,
    },
    /// The user's assistance cannot fit the device's torque limit (refused at start).
    #[error(
        "gazegate-controller: the profile's assistance does not fit the torque limit: {message}"
    )]
    AssistanceOverLimit {
        /// The term, the angle, both torques and the gamma that would fit.
        message: String,
    },
    /// The plant (simulator or transport) failed.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// Writing an output file or plot failed.
    #[error(transparent)]
    Report(#[from] gazegate_report::Error),
}

/// Errors of an [`crate::Exoskeleton`] implementation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlantError {
    /// No valid state packet came back within the reply timeout (one missed exchange).
    #[error("gazegate-controller: board {addr}: no reply within {timeout_ms} ms")]
    Timeout {
        /// The board address.
        addr: String,
        /// The reply timeout.
        timeout_ms: u64,
    },
    /// Too many consecutive exchanges failed: the link is considered down.
    #[error("gazegate-controller: board {addr}: link lost after {missed} missed replies")]
    LinkLost {
        /// The board address.
        addr: String,
        /// Consecutive misses.
        missed: u32,
    },
    /// A socket operation failed.
    #[error("gazegate-controller: board {addr}: {source}")]
    Io {
        /// The board address.
        addr: String,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A device address could not be understood.
    #[error("gazegate-controller: device {device:?}: {message}")]
    BadDevice {
        /// The device string as given.
        device: String,
        /// Why it is not usable.
        message: String,
    },
}

/// Shorthand for this crate's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;
