//! Errors of a replay, each naming the input or the step concerned.

use std::path::PathBuf;

/// What can go wrong while replaying a recording or writing its outputs.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The recording could not be read.
    #[error(transparent)]
    Recording(#[from] gazegate_recording::Error),
    /// An output folder could not be prepared.
    #[error(transparent)]
    Dataset(#[from] gazegate_dataset::Error),
    /// An output could not be written.
    #[error(transparent)]
    Report(#[from] gazegate_report::Error),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The service could not be reached.
    #[error("connecting to {url}: {source}")]
    Connect {
        /// Its gRPC URL.
        url: String,
        /// The transport's error.
        #[source]
        source: tonic::transport::Error,
    },
    /// The service answered a call with an error.
    #[error("{what}: {code:?}: {message}")]
    Rpc {
        /// The call or the frame.
        what: String,
        /// The gRPC status code.
        code: tonic::Code,
        /// The status message.
        message: String,
    },
    /// One frame could not be prepared.
    #[error("frame {index}: {message}")]
    Frame {
        /// The frame's index.
        index: usize,
        /// Why.
        message: String,
    },
    /// The stream ended other than as it should.
    #[error("{0}")]
    Stream(String),
}

impl Error {
    /// A gRPC status of the call `what`.
    pub(crate) fn rpc(what: impl Into<String>, status: &tonic::Status) -> Self {
        Self::Rpc {
            what: what.into(),
            code: status.code(),
            message: status.message().to_string(),
        }
    }
}

/// A replay's result.
pub type Result<T, E = Error> = std::result::Result<T, E>;
