//! Scene video: [`VideoReader`] decodes a file's video track into RGB frames with their
//! presentation times. H.264 in MP4 / MOV (the glasses' own format) is read by the built-in
//! [`crate::h264`] reader in every build; a build with the `video` feature hands every other file
//! to FFmpeg. [`H264Writer`] writes H.264 MP4s in every build; FFmpeg's [`VideoWriter`] (MPEG-4
//! part 2 or x264) comes with the feature.

use std::path::Path;

pub use crate::decoded::DecodedFrame;
use crate::error::Result;
use crate::h264::H264Reader;
pub use crate::h264::H264Writer;

#[cfg(feature = "video")]
pub use crate::ffmpeg::{DEMUXERS, VideoCodec, VideoWriter};

/// Which decoder reads a video.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoder {
    /// The built-in H.264 / MP4 reader.
    Builtin,
    /// FFmpeg (the `video` feature).
    Ffmpeg,
}

/// Frames of a video file in presentation order.
pub struct VideoReader {
    inner: Inner,
}

enum Inner {
    Builtin(Box<H264Reader>),
    #[cfg(feature = "video")]
    Ffmpeg(Box<crate::ffmpeg::VideoReader>),
}

impl VideoReader {
    /// Open `path`: H.264 in MP4 / MOV with the built-in reader, anything else with FFmpeg
    /// when this build has it, else an error saying what the file is and how to read it.
    pub fn open(path: &Path) -> Result<Self> {
        std::fs::metadata(path).map_err(crate::error::io(path))?;
        let why = match H264Reader::open(path) {
            Ok(Ok(reader)) => {
                return Ok(Self {
                    inner: Inner::Builtin(Box::new(reader)),
                });
            }
            Ok(Err(unsupported)) => unsupported.0,
            // A damaged MP4 may still open in FFmpeg, which tolerates more.
            #[cfg(feature = "video")]
            Err(_) => String::new(),
            #[cfg(not(feature = "video"))]
            Err(e) => return Err(e),
        };
        Self::fallback(path, why)
    }

    #[cfg(feature = "video")]
    fn fallback(path: &Path, _why: String) -> Result<Self> {
        Ok(Self {
            inner: Inner::Ffmpeg(Box::new(crate::ffmpeg::VideoReader::open(path)?)),
        })
    }

    #[cfg(not(feature = "video"))]
    fn fallback(path: &Path, why: String) -> Result<Self> {
        Err(crate::error::Error::VideoSupport {
            path: path.to_path_buf(),
            reason: why,
        })
    }

    /// The decoder reading it.
    pub fn decoder(&self) -> Decoder {
        match &self.inner {
            Inner::Builtin(_) => Decoder::Builtin,
            #[cfg(feature = "video")]
            Inner::Ffmpeg(_) => Decoder::Ffmpeg,
        }
    }

    /// The file.
    pub fn path(&self) -> &Path {
        match &self.inner {
            Inner::Builtin(r) => r.path(),
            #[cfg(feature = "video")]
            Inner::Ffmpeg(r) => r.path(),
        }
    }
}

/// `path` through FFmpeg whatever it holds (for comparisons with the built-in reader).
#[cfg(feature = "video")]
pub fn ffmpeg_reader(path: &Path) -> Result<VideoReader> {
    Ok(VideoReader {
        inner: Inner::Ffmpeg(Box::new(crate::ffmpeg::VideoReader::open(path)?)),
    })
}

impl Iterator for VideoReader {
    type Item = Result<DecodedFrame>;

    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.inner {
            Inner::Builtin(r) => r.next(),
            #[cfg(feature = "video")]
            Inner::Ffmpeg(r) => r.next(),
        }
    }
}
