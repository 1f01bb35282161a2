//! What can go wrong reading a recording, always with the file (and line) it concerns.

use std::path::PathBuf;

/// A recording could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file system operation failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The folder holds none of the files that mark a known layout.
    #[error("{}: not a recording folder: found none of {}", dir.display(), looked_for.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    NotARecording {
        /// The folder.
        dir: PathBuf,
        /// The marker files looked for, in detection order.
        looked_for: Vec<PathBuf>,
    },
    /// A data file has a bad line (1-based; a CSV header is line 1).
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A file names a path outside the recording folder (absolute, `..`, or through a symbolic
    /// link); `line` for a CSV row.
    #[error("{}{}: names `{named}`, which {reason} {}", file.display(), line.map_or_else(String::new, |l| format!(":{l}")), folder.display())]
    OutsideFolder {
        /// The file that names the path.
        file: PathBuf,
        /// Its line, for a CSV.
        line: Option<usize>,
        /// The path as the file gives it.
        named: String,
        /// The recording folder.
        folder: PathBuf,
        /// How it leaves the folder (a phrase that reads before the folder).
        reason: &'static str,
    },
    /// One of a layout's own files (`gazedata.gz`, `gaze.csv`, `world.mp4`, ...) is a symbolic
    /// link that leads out of the recording folder.
    #[error("{}: a symbolic link leading out of the recording folder {} (only files inside it are read)", path.display(), folder.display())]
    LinkOutside {
        /// The file as the layout names it.
        path: PathBuf,
        /// The recording folder.
        folder: PathBuf,
    },
    /// A line is longer than a reader accepts (a file without line breaks, or not the format).
    #[error("{}:{line}: line longer than {limit} bytes", path.display())]
    LineTooLong {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// The longest line accepted.
        limit: usize,
    },
    /// A compressed file decompresses to more than a reader accepts (a gzip bomb, or far longer
    /// than any recording).
    #[error("{}: decompresses to more than {limit} bytes; refused", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The most bytes accepted.
        limit: u64,
    },
    /// A file holds more samples than any recording (a small file of very short lines).
    #[error("{}: more than {limit} gaze samples; refused", path.display())]
    TooManySamples {
        /// The file.
        path: PathBuf,
        /// The most samples accepted.
        limit: usize,
    },
    /// A file is wrong as a whole (no rows, a missing part, counts that disagree).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An output would be written inside the recording folder.
    #[error(
        "{what} {} lies inside the recording folder {}; recordings are never written into, choose another place",
        out.display(),
        recording.display()
    )]
    InsideRecording {
        /// The flag that named it.
        what: String,
        /// The output.
        out: PathBuf,
        /// The recording folder.
        recording: PathBuf,
    },
    /// An output could not be written.
    #[error(transparent)]
    Report(#[from] gazegate_report::Error),
    /// An image could not be decoded or encoded.
    #[error("{}: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's reason.
        message: String,
    },
    /// The scene video is one this build cannot decode (not H.264 in MP4 / MOV, and no FFmpeg).
    #[error(
        "{}: {reason}; this gazegate reads H.264 scene video in MP4 / MOV (Tobii Pro Glasses 3, Pupil Labs), and a build with `--features video` reads other codecs and containers through FFmpeg (needs libavcodec-dev, libavformat-dev, libavutil-dev, libswscale-dev, libclang-dev and pkg-config)",
        path.display()
    )]
    VideoSupport {
        /// The video file.
        path: PathBuf,
        /// What the file is instead.
        reason: String,
    },
    /// A video could not be read or written.
    #[error("{}: {message}", path.display())]
    Video {
        /// The video file.
        path: PathBuf,
        /// The decoder's, encoder's or container's reason.
        message: String,
    },
}

/// Shorthand for this crate's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// A closure mapping an I/O error on `path` to [`Error::Io`].
pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A [`Error::Parse`] at `path:line`.
pub(crate) fn parse(path: &std::path::Path, line: usize, message: impl Into<String>) -> Error {
    Error::Parse {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}
