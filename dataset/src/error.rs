//! The dataset crate's one error type. Every variant names the input it is about.

use std::path::PathBuf;

/// What went wrong, and with which file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Reading or writing a file or folder failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A YAML file could not be parsed at all.
    #[error("{}: not valid YAML: {message}", path.display())]
    Yaml {
        /// The YAML file.
        path: PathBuf,
        /// The parser's reason.
        message: String,
    },
    /// A key of a dataset YAML is missing or has the wrong form.
    #[error("{}: key `{key}`: {message}", path.display())]
    Key {
        /// The YAML file.
        path: PathBuf,
        /// The offending key.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// A JSON file could not be parsed or has the wrong shape.
    #[error("{}: {message}", path.display())]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An image could not be decoded or encoded.
    #[error("{}: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The codec's reason.
        message: String,
    },
    /// A file names a path outside the folder it must stay in (absolute, `..`, or through a
    /// symbolic link).
    #[error("{}: names `{named}`, which {reason} {}", file.display(), folder.display())]
    OutsideFolder {
        /// The file that names the path.
        file: PathBuf,
        /// The path as the file gives it.
        named: String,
        /// The folder it must stay in.
        folder: PathBuf,
        /// How it leaves the folder (ends in "outside" or similar, followed by the folder).
        reason: &'static str,
    },
    /// A data set (or one split of it) holds no usable image.
    #[error("{what}: no usable images")]
    NoImages {
        /// Which data set or split.
        what: String,
    },
    /// A label line that cannot be carried over (merge).
    #[error("{}:{line}: {message}", path.display())]
    Label {
        /// The label file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A setting is out of its range.
    #[error("invalid {name}: {message}")]
    Invalid {
        /// The setting.
        name: &'static str,
        /// Why it is rejected.
        message: String,
    },
}

/// Shorthand for this crate's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Attach a path to an I/O error (`.map_err(io(path))`).
pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}

/// A failed report-crate write: its I/O error keeps its path, anything else names the output.
impl From<gazegate_report::Error> for Error {
    fn from(e: gazegate_report::Error) -> Self {
        match e {
            gazegate_report::Error::Io { path, source } => Error::Io { path, source },
            other => Error::Invalid {
                name: "output",
                message: other.to_string(),
            },
        }
    }
}
