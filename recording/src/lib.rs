//! Eye-tracker recordings read for replay through the gaze gate: gaze samples with their
//! timestamps and scene frames with theirs, from any of the layouts gazegate knows.
//!
//! [`open`] looks at a folder's marker files and reads it as
//! - a **Tobii Pro Glasses 3** recording (`recording.g3`, `scenevideo.mp4`, `gazedata.gz`;
//!   [`tobii`]),
//! - a **Pupil Labs** export (`world_timestamps.csv` with `gaze.csv` from Pupil Cloud / Neon or
//!   `gaze_positions.csv` from Pupil Player, and the scene video; [`pupil`]),
//! - a `gazegate dataset record` recording (`frames.csv`, `frames/`, `gaze.csv` with `t_s`;
//!   [`record`]),
//! - a `gazegate dataset synth` folder (`gaze.csv` with an `image` column, one gaze per frame;
//!   [`synth`]).
//!
//! Gaze is read whole (a sample is a few bytes; an hour at 100 Hz is 360 000 of them); frames are
//! decoded one at a time by [`Recording::frames`], so an hour of 1080p video is never in memory.
//! Scene video is H.264 in MP4 / MOV, decoded in every build by the bundled OpenH264 ([`h264`]);
//! a build with the `video` feature reads other codecs through FFmpeg, and without it such a
//! video is refused with [`Error::VideoSupport`] ([`video`]). Nothing here writes into a recording: [`extract`] samples its frames
//! into a new dataset folder for labelling, and [`check_outside`] refuses an output inside it.
//! [`truth`] reads when the wearer held a carton (annotations, Pupil events, recorded phases),
//! for scoring a gate timeline against it.
#![deny(missing_docs)]

mod decoded;
mod error;
pub mod extract;
#[cfg(feature = "video")]
mod ffmpeg;
pub mod format;
pub mod h264;
mod inside;
mod jpeg;
mod outside;
pub mod pairing;
mod partial;
pub mod pupil;
pub mod record;
pub mod synth;
mod table;
pub mod tobii;
pub mod truth;
pub mod video;

use std::path::{Path, PathBuf};

pub use error::{Error, Result};
pub use jpeg::encode_jpeg;
pub use outside::check_outside;

/// How a recording expresses gaze points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GazeUnits {
    /// Fractions of the scene frame, origin top-left (Tobii `gaze2d`).
    Normalized,
    /// Scene pixels, origin top-left (Pupil Cloud / Neon).
    Pixels,
}

/// One gaze sample on the recording's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeSample {
    /// Seconds; 0 is the recording's first scene frame where the format says so (Pupil Labs),
    /// else the tracker's own origin (Tobii: the recording start).
    pub t_s: f64,
    /// The point in the recording's [`GazeUnits`], `None` for a missing sample (Tobii's empty
    /// `data`, a Pupil blink or an unworn headset, low confidence, an empty CSV field).
    pub point: Option<(f64, f64)>,
}

/// The layouts [`open`] recognises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Tobii Pro Glasses 3 recording folder.
    TobiiGlasses3,
    /// Pupil Cloud / Neon timeseries export (`gaze.csv`, nanoseconds, pixels).
    PupilCloud,
    /// Pupil Player (Core) export (`gaze_positions.csv`, seconds, normalised bottom-left).
    PupilPlayer,
    /// `gazegate dataset record`.
    DatasetRecord,
    /// `gazegate dataset synth`.
    DatasetSynth,
}

impl Layout {
    /// A short human name.
    pub fn name(self) -> &'static str {
        match self {
            Self::TobiiGlasses3 => "Tobii Pro Glasses 3",
            Self::PupilCloud => "Pupil Labs (Cloud / Neon export)",
            Self::PupilPlayer => "Pupil Labs (Pupil Player export)",
            Self::DatasetRecord => "gazegate dataset record",
            Self::DatasetSynth => "gazegate dataset synth",
        }
    }
}

/// Where a recording's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameSource {
    /// One image file per frame, with its time.
    Images(Vec<(f64, PathBuf)>),
    /// A scene video. Frame times are `times[i]` when given (Pupil's `world_timestamps.csv`),
    /// else the video's own presentation timestamps (Tobii).
    Video {
        /// The video file.
        path: PathBuf,
        /// Per-frame times, in frame order, and the file they came from.
        times: Option<(Vec<f64>, PathBuf)>,
    },
}

/// One decoded scene frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// 0-based index in the recording.
    pub index: usize,
    /// Seconds on the same clock as the gaze samples.
    pub t_s: f64,
    /// The pixels.
    pub image: image::RgbImage,
    /// The image file, for image-folder recordings (its bytes can be sent as they are).
    pub file: Option<PathBuf>,
}

/// A recording: its gaze samples, read whole, and its frames, decoded on demand.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The folder.
    pub dir: PathBuf,
    /// What it was read as.
    pub layout: Layout,
    /// Units of the gaze points.
    pub units: GazeUnits,
    /// Gaze samples in time order (ties keep file order).
    pub gaze: Vec<GazeSample>,
    /// Scene size in pixels when the recording states it (`recording.g3` resolution).
    pub scene_size: Option<(u32, u32)>,
    /// The frames.
    pub frames: FrameSource,
}

/// Options for [`open_with`].
#[derive(Debug, Clone, PartialEq)]
pub struct OpenOptions {
    /// Frame rate of a layout without frame times (`dataset synth`): frame `i` is at `i / fps`.
    pub untimed_fps: f64,
}

impl Default for OpenOptions {
    /// 25 fps (Tobii Pro Glasses 3's scene camera).
    fn default() -> Self {
        Self { untimed_fps: 25.0 }
    }
}

/// Marker files in detection order, with the layout reader each selects.
const MARKERS: [&str; 4] = [
    tobii::RECORDING_G3,
    pupil::WORLD_TIMESTAMPS,
    record::FRAMES_CSV,
    synth::GAZE_CSV,
];

/// Detect a folder's layout and read it (defaults of [`OpenOptions`]).
pub fn open(dir: impl AsRef<Path>) -> Result<Recording> {
    open_with(dir, &OpenOptions::default())
}

/// Detect a folder's layout and read it.
pub fn open_with(dir: impl AsRef<Path>, options: &OpenOptions) -> Result<Recording> {
    let dir = dir.as_ref();
    let has = |name: &str| dir.join(name).is_file();
    if has(tobii::RECORDING_G3) {
        tobii::read(dir)
    } else if has(pupil::WORLD_TIMESTAMPS) {
        pupil::read(dir)
    } else if has(record::FRAMES_CSV) {
        record::read(dir)
    } else if has(synth::GAZE_CSV) {
        synth::read(dir, options.untimed_fps)
    } else {
        Err(Error::NotARecording {
            dir: dir.to_path_buf(),
            looked_for: MARKERS.iter().map(|m| dir.join(m)).collect(),
        })
    }
}

impl Recording {
    /// Frames in the recording, when known without decoding (image folders, Pupil exports).
    pub fn frame_count(&self) -> Option<usize> {
        match &self.frames {
            FrameSource::Images(v) => Some(v.len()),
            FrameSource::Video {
                times: Some((t, _)),
                ..
            } => Some(t.len()),
            FrameSource::Video { times: None, .. } => None,
        }
    }

    /// The scene video, if the frames come from one.
    pub fn video(&self) -> Option<&Path> {
        match &self.frames {
            FrameSource::Video { path, .. } => Some(path),
            FrameSource::Images(_) => None,
        }
    }

    /// A name for frame `index`: its image file relative to the folder, or `VIDEO#index`.
    pub fn frame_name(&self, index: usize) -> String {
        match &self.frames {
            FrameSource::Images(v) => v.get(index).map_or_else(String::new, |(_, p)| {
                p.strip_prefix(&self.dir).unwrap_or(p).display().to_string()
            }),
            FrameSource::Video { path, .. } => {
                format!(
                    "{}#{index}",
                    path.file_name()
                        .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
                )
            }
        }
    }

    /// The frames in order, decoded one at a time. Fails at once for a video this build cannot
    /// decode.
    pub fn frames(&self) -> Result<Frames> {
        let inner = match &self.frames {
            FrameSource::Images(v) => FramesInner::Images {
                list: v.clone(),
                next: 0,
            },
            FrameSource::Video { path, times } => video_frames(path, times.clone())?,
        };
        Ok(Frames { inner })
    }
}

fn video_frames(path: &Path, times: Option<(Vec<f64>, PathBuf)>) -> Result<FramesInner> {
    Ok(FramesInner::Video {
        reader: Box::new(video::VideoReader::open(path)?),
        times,
        next: 0,
    })
}

/// The frames of a recording, in order ([`Recording::frames`]).
pub struct Frames {
    inner: FramesInner,
}

enum FramesInner {
    Images {
        list: Vec<(f64, PathBuf)>,
        next: usize,
    },
    Video {
        reader: Box<video::VideoReader>,
        times: Option<(Vec<f64>, PathBuf)>,
        next: usize,
    },
}

impl Iterator for Frames {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.inner {
            FramesInner::Images { list, next } => {
                let (t_s, path) = list.get(*next)?.clone();
                let index = *next;
                *next += 1;
                Some(load_image(&path).map(|image| Frame {
                    index,
                    t_s,
                    image,
                    file: Some(path),
                }))
            }
            FramesInner::Video {
                reader,
                times,
                next,
            } => {
                let decoded = match reader.next()? {
                    Ok(d) => d,
                    Err(e) => return Some(Err(e)),
                };
                let index = *next;
                *next += 1;
                let t_s = match times {
                    None => decoded.t_s,
                    Some((t, file)) => match t.get(index) {
                        Some(&t) => t,
                        None => {
                            return Some(Err(Error::Invalid {
                                path: reader.path().to_path_buf(),
                                message: format!(
                                    "has more frames than {} has rows ({})",
                                    file.display(),
                                    t.len()
                                ),
                            }));
                        }
                    },
                };
                Some(Ok(Frame {
                    index,
                    t_s,
                    image: decoded.image,
                    file: None,
                }))
            }
        }
    }
}

/// A frame image file at most: 256 MiB, far past any encoded frame.
const FRAME_FILE_BOUND: gazegate_report::bounded::FileBound =
    gazegate_report::bounded::FileBound::of(256 << 20);

fn load_image(path: &Path) -> Result<image::RgbImage> {
    let bytes = gazegate_report::bounded::read(path, FRAME_FILE_BOUND).map_err(error::io(path))?;
    image::load_from_memory(&bytes)
        .map(|i| i.to_rgb8())
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}

/// Sort samples by time, keeping file order for equal times (a stable sort).
pub(crate) fn sort_by_time(samples: &mut [GazeSample]) {
    samples.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_with_no_marker_names_every_file_looked_for() {
        let dir = tempfile::tempdir().unwrap();
        let err = open(dir.path()).unwrap_err().to_string();
        for m in MARKERS {
            assert!(
                err.contains(&dir.path().join(m).display().to_string()),
                "{err}"
            );
        }
        let err = open(dir.path().join("nowhere")).unwrap_err().to_string();
        assert!(err.contains("nowhere/gaze.csv"), "{err}");
    }

    #[cfg(not(feature = "video"))]
    #[test]
    fn without_the_feature_a_video_recording_says_how_to_build() {
        let dir = tempfile::tempdir().unwrap();
        tobii::tests::write_tobii_files(
            dir.path(),
            &[r#"{"type":"gaze","timestamp":0.0,"data":{}}"#],
        );
        let rec = open(dir.path()).unwrap();
        assert_eq!(rec.layout, Layout::TobiiGlasses3);
        let err = rec.frames().err().unwrap().to_string();
        assert!(
            err.contains("--features video") && err.contains("scenevideo.mp4"),
            "{err}"
        );
    }
}
